"""pyrender made fit for this simulator: EGL, depth without MSAA, a stable draw order, and any
number of renderers per process.

EGL is selected as the platform before anything imports OpenGL. Depth is rendered without MSAA:
under MSAA pyrender resolves depth from sample 0, biased by a third of a pixel (STACK.md). The
draw order does not change from run to run. Each renderer has its own EGL context on the one
shared display. Import this module before pyrender: `simworld.render` does.
"""

import ctypes
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # before the first OpenGL import

import numpy as np  # noqa: E402

if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses np.infty (gone in NumPy 2)
    np.infty = np.inf

import pyrender.renderer as _pr  # noqa: E402

from core.errors import StructVPRError  # noqa: E402

_gl_msaa = _pr.glRenderbufferStorageMultisample
_pr.glRenderbufferStorageMultisample = lambda target, samples, *a: _gl_msaa(target, 0, *a)


def _mesh_nodes_in_order(renderer, scene):
    """pyrender's draw order (solid meshes, then transparent ones, each far to near) but with
    ties in the order the meshes were added (their names), not in the iteration order of a set
    of nodes, i.e. by memory address: our merged meshes all sit at the origin, so every mesh
    ties, and where surfaces are coplanar (markings on the road) the depth test picked another
    winner from one run to the next. (With sun shadows the alpha channel makes meshes count as
    transparent, so both lists need it.)"""
    cam = scene.get_pose(scene.main_camera_node)[:3, 3]
    nodes = sorted(scene.mesh_nodes, key=lambda n: n.name or "")
    nodes.sort(key=lambda n: -np.linalg.norm(scene.get_pose(n)[:3, 3] - cam))  # stable
    return [n for n in nodes if not n.mesh.is_transparent] + [
        n for n in nodes if n.mesh.is_transparent
    ]


_pr.Renderer._sorted_mesh_nodes = _mesh_nodes_in_order


# Every OffscreenRenderer has its own EGL context, but all of them live on the one default
# display, and pyrender's delete() ends with eglTerminate(display): closing one renderer
# invalidated every other one in the process (EGL_BAD_DISPLAY on their next eglMakeCurrent).
# So the live contexts are counted and the display terminated only with the last one; a
# context being destroyed is released first so that its memory goes now, not at the next
# make-current. A process forked while contexts were live inherits llvmpipe without its
# threads and hangs in its first EGL call: it is refused instead.
_GL = {"live": 0, "forked": False}  # EGL contexts this process holds; forked with some live


def gl_contexts():
    """How many EGL contexts (one per renderer) this process holds; at 0 the display is
    terminated."""
    return _GL["live"]


def _address(ctx):
    """PyOpenGL's opaque pointers compare by identity, not by address."""
    return ctypes.cast(ctx, ctypes.c_void_p).value


def _init_context(self):
    if _GL["forked"]:
        raise StructVPRError(
            "this process was forked while its parent held EGL contexts (live simulator "
            "renderers), and offscreen rendering cannot continue in a forked copy of them: start "
            "worker processes with 'spawn' or 'forkserver' (AsyncVectorEnv(..., "
            'context="spawn"), multiprocessing.get_context("spawn")), or before the first '
            "renderer"
        )
    _pyrender_init_context(self)
    _GL["live"] += 1


def _delete_context(self):
    if self._egl_display is None:
        return
    if self._egl_context is not None:
        if _address(EGL.eglGetCurrentContext()) == _address(self._egl_context):
            EGL.eglMakeCurrent(
                self._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT
            )
        EGL.eglDestroyContext(self._egl_display, self._egl_context)
        self._egl_context = None
        _GL["live"] -= 1
    if _GL["live"] == 0:
        EGL.eglTerminate(self._egl_display)
    self._egl_display = None


def _after_fork_in_child():
    _GL["forked"] = _GL["live"] > 0


if os.environ["PYOPENGL_PLATFORM"] == "egl":  # another platform, chosen by the user, as it is
    from OpenGL import EGL
    from pyrender.platforms import egl

    _pyrender_init_context = egl.EGLPlatform.init_context
    egl.EGLPlatform.init_context = _init_context
    egl.EGLPlatform.delete_context = _delete_context
    os.register_at_fork(after_in_child=_after_fork_in_child)
