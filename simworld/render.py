"""The stereo rig rendered offscreen with pyrender through EGL: colour, ground-truth depth and
transient masks for both cameras, then the camera and weather effects in numpy.

Any number of renderers per process, each with its own EGL context on the shared display.
Depth is rendered without MSAA: under MSAA pyrender resolves depth from sample 0, biased by a
third of a pixel (STACK.md).
"""

import math
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # before the first OpenGL import

import cv2
import numpy as np

if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses np.infty (gone in NumPy 2)
    np.infty = np.inf

import pyrender  # noqa: E402
import pyrender.renderer as _pr  # noqa: E402

from core.errors import StructVPRError  # noqa: E402

from . import scene as S  # noqa: E402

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


_GL = {"live": 0, "forked": False}  # EGL contexts this process holds; forked with some live


def gl_contexts():
    """How many EGL contexts (one per renderer) this process holds; at 0 the display is terminated."""
    return _GL["live"]


def _shared_display_contexts():
    """Every OffscreenRenderer has its own EGL context, but all of them live on the one default
    display, and pyrender's delete() ends with eglTerminate(display): closing one renderer
    invalidated every other one in the process (EGL_BAD_DISPLAY on their next eglMakeCurrent).
    Count the live contexts and terminate the display only with the last one; a context being
    destroyed is released first so that its memory goes now, not at the next make-current.
    A process forked while contexts were live inherits llvmpipe without its threads and hangs
    in its first EGL call: refuse instead."""
    import ctypes

    from OpenGL import EGL
    from pyrender.platforms import egl

    init = egl.EGLPlatform.init_context

    def address(ctx):  # PyOpenGL's opaque pointers compare by identity, not by address
        return ctypes.cast(ctx, ctypes.c_void_p).value

    def init_context(self):
        if _GL["forked"]:
            raise StructVPRError(
                "this process was forked while its parent held EGL contexts (live simulator renderers), "
                "and offscreen rendering cannot continue in a forked copy of them: start worker processes "
                "with 'spawn' or 'forkserver' (AsyncVectorEnv(..., context=\"spawn\"), "
                'multiprocessing.get_context("spawn")), or before the first renderer'
            )
        init(self)
        _GL["live"] += 1

    def delete_context(self):
        if self._egl_display is None:
            return
        if self._egl_context is not None:
            if address(EGL.eglGetCurrentContext()) == address(self._egl_context):
                EGL.eglMakeCurrent(
                    self._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT
                )
            EGL.eglDestroyContext(self._egl_display, self._egl_context)
            self._egl_context = None
            _GL["live"] -= 1
        if _GL["live"] == 0:
            EGL.eglTerminate(self._egl_display)
        self._egl_display = None

    egl.EGLPlatform.init_context, egl.EGLPlatform.delete_context = init_context, delete_context
    os.register_at_fork(after_in_child=lambda: _GL.update(forked=_GL["live"] > 0))


if os.environ["PYOPENGL_PLATFORM"] == "egl":
    _shared_display_contexts()

HFOV_DEG = 66.0
BASELINE = 0.24
ZNEAR, ZFAR = 0.25, 400.0
SUN_DISTANCE, SHADOW_HALF_WIDTH = (
    2000.0,
    45.0,
)  # the shadow map covers 90 m across, ahead of the car
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# Lighting is baked into vertex colours and rendered FLAT (texture x vertex colour): llvmpipe
# runs pyrender's PBR shader about 4x slower than the flat one (STACK.md measures the rest).
# Night light (lamps, headlights) is deferred to numpy on depth. The alpha channel tags
# surfaces for the effects: 1 plain, TAG_WET road (rain sheen), TAG_LAMP emissive, 0 sky.
MATERIALS = (
    "asphalt",
    "paving",
    "concrete",
    "grass",
    "bark",
    "foliage",
    "roof",
    "facade",
    "paint",
    "metal",
    "car",
    "glass",
    "lamp",
)
TAG_WET, TAG_LAMP = 0.8, 0.4
TAGS = {"asphalt": TAG_WET, "paving": TAG_WET, "lamp": TAG_LAMP}
FLAGS = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA
SNOW_ON_TOP = ("foliage", "car", "metal", "paint", "glass", "bark")  # the others get snowy textures


def intrinsics(width, height, hfov_deg=HFOV_DEG):
    f = width / 2 / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def T_left_right(baseline=BASELINE):
    """Right camera -> left camera: the right one sits `baseline` along the left camera's x."""
    T = np.eye(4)
    T[0, 3] = baseline
    return T


class StereoRenderer:
    """Renders a world under one condition from left-camera poses (OpenCV, camera -> world NED)."""

    def __init__(self, world, condition, width, height, seed=0, baseline=BASELINE, gl=None):
        self.world, self.condition, self.seed = world, condition, seed
        self.W, self.H = int(width), int(height)
        self.K = intrinsics(self.W, self.H)
        self.T_lr = T_left_right(baseline)
        self.look = _Look(condition)
        self.shadows = self.look.sun > 0 and condition.rain == 0  # rain needs the alpha tags
        self.scene = pyrender.Scene(bg_color=(0, 0, 0, 0))
        common, base_only, added = S.compose(world, condition, seed)
        tex = S.textures(world, condition)
        self.materials = {
            m: pyrender.MetallicRoughnessMaterial(
                baseColorTexture=pyrender.Texture(
                    source=tex[m], source_channels="RGBA" if tex[m].shape[2] == 4 else "RGB"
                )
                if m in tex
                else None
            )
            for m in MATERIALS
        }
        self.common = [self._add(m, b) for m, b in common.items() if b]
        self.base_only = [self._add(m, b) for m, b in base_only.items() if b]
        self.added = [self._add(m, b) for m, b in added.items() if b]
        for n in self.base_only:
            n.mesh.is_visible = False
        fx = self.K[0, 0]
        self.cam_node = self.scene.add(
            pyrender.IntrinsicsCamera(fx, fx, self.W / 2, self.H / 2, ZNEAR, ZFAR)
        )
        if self.shadows:  # the sun's camera: far away along the sun, nearly parallel rays
            f = self.W / 2 * SUN_DISTANCE / SHADOW_HALF_WIDTH
            self.sun_K = np.array([[f, 0, self.W / 2], [0, f, self.H / 2], [0, 0, 1.0]])
            self.sun_node = self.scene.add(
                pyrender.IntrinsicsCamera(
                    f, f, self.W / 2, self.H / 2, SUN_DISTANCE - 300.0, SUN_DISTANCE + 300.0
                )
            )
        # an OffscreenRenderer may be handed on (the gym environment keeps its own across resets)
        self.renderer = gl or pyrender.OffscreenRenderer(self.W, self.H)
        self.post = Post(self, condition, seed)

    @property
    def draw_calls(self):
        return len(self.common) + len(self.added)

    def _add(self, material, buf):
        pos, nrm, uv, col, tri = buf.merged()
        col = col.copy()
        if self.condition.snow_cover > 0 and material in SNOW_ON_TOP:  # snow on what faces up
            k = self.condition.snow_cover * np.clip((-nrm[:, 2:3] - 0.5) / 0.3, 0, 1)
            col[:, :3] = col[:, :3] * (1 - k) + 0.95 * k
        if material == "lamp":
            col[:, :3] *= self.look.lamp_light
            col[:, 3] = TAGS[material]
        else:
            light, sun_share = self.look.vertex_light(nrm)
            col[:, :3] *= light
            # with sun shadows the alpha channel carries the sun's share of each surface's light
            col[:, 3] = sun_share if self.shadows else TAGS.get(material, 1.0)
        mat = self.materials[material]
        prim = pyrender.Primitive(
            positions=pos,
            normals=nrm,
            color_0=col,
            indices=tri,
            material=mat,
            texcoord_0=uv if mat.baseColorTexture is not None else None,
        )
        return self.scene.add(
            pyrender.Mesh([prim]), name=f"{len(self.scene.mesh_nodes):04d} {material}"
        )

    def render(self, T_world_left, frame=0, speed=0.0, yaw_rate=0.0):
        """Both cameras at a left-camera pose: dict of left/right RGB uint8, depth float32 metres
        (0 = nothing), transient masks (bool)."""
        out = {}
        shadow = self._shadow_map(T_world_left) if self.shadows else None
        for cam, T in (("left", T_world_left), ("right", T_world_left @ self.T_lr)):
            self.scene.set_pose(self.cam_node, T @ GL_FROM_CV)
            colour, depth = self.renderer.render(self.scene, flags=FLAGS)
            mask = np.zeros(depth.shape, bool)
            if self.base_only or self.added:
                mask = self._transient(depth)
            rgb, extra = self.post.apply(colour, depth, T, cam, frame, speed, yaw_rate, shadow)
            out[cam], out[f"depth_{cam}"], out[f"mask_{cam}"] = rgb, depth, mask | extra
        return out

    def _shadow_map(self, T_wl):
        """Depth seen from the sun over the ground ahead of the car (one per stereo pair):
        (sun camera pose OpenCV -> world, depth)."""
        ahead = T_wl[:3, 3] + T_wl[:3, 2] * (SHADOW_HALF_WIDTH * 0.6)
        ahead[2] = 0.0
        z = -self.look.sun_dir
        x = np.cross([0.0, 0.0, -1.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0, 0])
        S = np.eye(4)
        S[:3, 0], S[:3, 1], S[:3, 2] = x, np.cross(z, x), z
        S[:3, 3] = ahead - z * SUN_DISTANCE
        self.scene.main_camera_node = self.sun_node
        self.scene.set_pose(self.sun_node, S @ GL_FROM_CV)
        depth = self.renderer.render(self.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
        self.scene.main_camera_node = self.cam_node
        return S, depth

    def _transient(self, depth):
        """Pixels whose depth differs from the permanent world's (rendered depth-only)."""
        for n in self.added:
            n.mesh.is_visible = False
        for n in self.base_only:
            n.mesh.is_visible = True
        base = self.renderer.render(self.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
        for n in self.added:
            n.mesh.is_visible = True
        for n in self.base_only:
            n.mesh.is_visible = False
        return np.abs(base - depth) > 1e-6 * (
            1.0 + np.maximum(base, depth)
        )  # the same surface gives the same bits

    def close(self):
        self.renderer.delete()


class _Look:
    """Sun, sky and ambient light of a condition; baked per vertex (day) or deferred (night)."""

    def __init__(self, c):
        az, el = c.sun()
        self.sun_dir = np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)]
        )  # towards the sun
        day = float(
            np.clip((el + math.radians(6)) / math.radians(16), 0.0, 1.0)
        )  # 0 at night, 1 by 10 deg up
        warm = float(np.clip(1.0 - el / math.radians(25), 0.0, 1.0))
        overcast = c.sky == "overcast"
        self.sun = 0.0 if (overcast or el <= 0) else 0.62 * day
        self.sun_colour = np.array([1.0, 1.0 - 0.22 * warm, 1.0 - 0.5 * warm])
        self.sky_light = (0.5 if overcast else 0.18) * day
        self.ambient = (0.42 if overcast else 0.3) * day
        self.deferred = day < 0.35  # dusk and night: lamps and headlights light the scene
        self.night_ambient = 0.04 + 0.3 * day
        self.lamps = c.lamps_on()
        self.headlights = c.headlights_on()
        self.lamp_light = (
            np.array([1.0, 0.95, 0.85]) if self.lamps else np.array([0.35, 0.35, 0.35])
        )
        if day < 0.05:
            self.sky = ((0.05, 0.05, 0.08), (0.01, 0.01, 0.03))
        elif overcast:
            self.sky = ((0.8, 0.81, 0.82), (0.64, 0.66, 0.69))
        else:
            self.sky = (
                (0.75 + 0.2 * warm, 0.82 - 0.1 * warm, 0.92 - 0.35 * warm),
                (0.35, 0.55, 0.9),
            )
        self.sky = tuple(tuple(v * max(day, 0.08) ** 0.5 for v in col) for col in self.sky)

    def vertex_light(self, normals):
        """Light reaching each vertex (RGB factor on the albedo: ambient, sky from above, sun)
        and the sun's share of it (what a shadow takes away)."""
        if self.deferred:
            return np.ones((len(normals), 3), np.float32), np.zeros(len(normals), np.float32)
        up = -normals[:, 2:3]
        sun = self.sun * np.clip(normals @ self.sun_dir, 0.0, None)[:, None]
        L = self.ambient + self.sky_light * (0.6 + 0.4 * up)
        share = (sun / (L + sun + 1e-6))[:, 0]
        return np.clip(L + sun * self.sun_colour, 0.0, 1.0).astype(np.float32), share.astype(
            np.float32
        )


class Post:
    """Camera and weather effects on a rendered frame: sky, wet-road sheen, fog, flakes and
    streaks (drawn in 3D, so both cameras agree; masked as transient), flare, motion blur,
    exposure and noise. All randomness from (seed, frame, camera)."""

    def __init__(self, r, condition, seed):
        self.c, self.look, self.K = condition, r.look, r.K
        self.W, self.H = r.W, r.H
        self.seed = seed
        u, v = np.meshgrid(np.arange(self.W) + 0.5, np.arange(self.H) + 0.5)
        self.rays = np.stack(
            [(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u)],
            -1,
        ).astype(np.float32)
        rng = np.random.default_rng([seed, 99])
        self.noise = rng.normal(0, 1, (self.H * 2, self.W * 2, 3)).astype(np.float32)
        self.unit_rays = self.rays / np.linalg.norm(self.rays, axis=-1, keepdims=True)
        yy, xx = np.mgrid[0 : self.H // 4, 0 : self.W // 4].astype(np.float32) * 4 + 1.5
        self.grid4 = (xx, yy)  # quarter-resolution pixel centres (flare)
        self.offsets = {"left": np.zeros(3), "right": r.T_lr[:3, 3]}
        self.lamps = r.world.lamps
        self.sun_K = getattr(r, "sun_K", None)

    def apply(self, rgba, depth, T, cam, frame, speed, yaw_rate, shadow=None):
        c = self.c
        img = rgba[..., :3].astype(np.float32) / 255.0
        tag = rgba[..., 3]
        sky = depth == 0
        R = T[:3, :3]
        up = self.unit_rays @ (-R[2, :]).astype(np.float32)  # sine of each ray's elevation
        if self.look.deferred:
            img = self._night(img, depth, tag, T, cam)
        if shadow is not None:
            img *= (
                1.0
                - self._shadowed(depth, T, shadow)[..., None]
                * (tag.astype(np.float32) / 255.0)[..., None]
            )
        hor, zen = (np.array(v, np.float32) for v in self.look.sky)
        img[sky] = hor + (zen - hor) * np.clip(up[sky], 0, 1)[:, None] ** 0.6
        if c.rain > 0:
            img = self._sheen(img, tag == round(255 * TAG_WET), up)
        if c.fog > 0:
            k = 0.1 * c.fog
            fog_col = np.array(self.look.sky[0], np.float32)
            t = np.where(sky, 0.0, np.exp(-k * depth))[..., None]
            img = img * t + fog_col * (1 - t)
        extra = np.zeros(depth.shape, bool)
        rng = np.random.default_rng(
            [self.seed, frame, 7]
        )  # same for both cameras: the same 3D flakes
        if c.snowfall > 0 or c.rain > 0:
            extra = self._particles(img, depth, cam, rng)
        if c.flare and self.look.sun > 0:
            img = self._flare(img, R, depth)
        if c.motion_blur > 0 and (speed > 0.5 or abs(yaw_rate) > 0.05):
            img = self._blur(img, c.motion_blur * speed, c.motion_blur * yaw_rate)
        img *= 2.0**c.exposure
        if c.noise > 0:
            nr = np.random.default_rng([self.seed, frame, 1 if cam == "left" else 2])
            y0, x0 = nr.integers(0, self.H), nr.integers(0, self.W)
            n = self.noise[y0 : y0 + self.H, x0 : x0 + self.W]
            img += n * (c.noise * (0.5 + img))  # read noise plus a shot-noise-like part
        img *= 255.0
        img += 0.5
        return np.clip(img, 0, 255, out=img).astype(np.uint8), extra

    def _night(self, img, depth, tag, T, cam):
        """Deferred lighting on the albedo: ambient, street lamps and headlights (Lambert with
        1/d^2 falloff, normals from depth), at every pixel: lighting computed on a coarser grid
        and upsampled has edges (at silhouettes, where the grid's depth and normals straddle two
        surfaces) that stay put in the image while the scene moves, which pulls visual odometry
        towards standing still (stereo-dso's steps came out 1-3 % short at night); lamps
        themselves glow."""
        lk = self.look
        P = self.rays * depth[..., None]  # camera frame
        n = np.cross(np.gradient(P, axis=0), np.gradient(P, axis=1)).reshape(-1, 3)
        P = P.reshape(-1, 3)
        # float32 and einsum (no BLAS: the same bytes with any thread count), three times faster
        n /= np.sqrt(np.einsum("ij,ij->i", n, n))[:, None] + np.float32(1e-9)
        n *= np.where(np.einsum("ij,ij->i", n, P) > 0, np.float32(-1), np.float32(1))[
            :, None
        ]  # towards the camera
        E = np.full(P.shape, lk.night_ambient, np.float32)
        Rt, t = T[:3, :3].T, T[:3, 3]
        sources = []
        if lk.lamps and len(self.lamps):
            near = np.argsort(np.linalg.norm(self.lamps - t, axis=1))[:4]
            sources += [
                ((self.lamps[i] - t) @ Rt.T, 22.0, np.array([1.0, 0.8, 0.55]), None) for i in near
            ]
        if lk.headlights:
            base = -self.offsets[
                cam
            ]  # headlights sit on the car, below and ahead of the left camera
            for x in (-0.65, 0.85):
                sources.append(
                    (
                        base + [x, 0.8, 0.8],
                        35.0,
                        np.array([0.95, 0.95, 1.0]),
                        np.array([0, 0.1, 1.0]),
                    )
                )
        for pos, power, col, axis in sources:
            L = np.asarray(pos, np.float32) - P
            dist2 = np.einsum("ij,ij->i", L, L)
            inv = 1 / np.sqrt(dist2 + np.float32(1e-9))
            f = np.float32(power) * np.maximum(np.einsum("ij,ij->i", n, L) * inv, 0) / (dist2 + 1)
            if axis is not None:  # spot cone
                a = (axis / np.linalg.norm(axis)).astype(np.float32)
                f *= np.clip(
                    (-np.einsum("ij,j->i", L, a) * inv - np.float32(0.85)) / np.float32(0.1), 0, 1
                )
            E += f[:, None] * col.astype(np.float32)
        lamp = tag == round(255 * TAG_LAMP)
        out = img * E.reshape(img.shape)
        if lamp.any():  # glowing lamp heads with a halo (blurred at quarter resolution)
            out[lamp] = img[lamp]
            h, w = self.H // 4, self.W // 4
            small = (
                cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                * cv2.resize(lamp.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)[
                    ..., None
                ]
            )
            out += 1.5 * cv2.resize(
                cv2.GaussianBlur(small, (0, 0), 1.0),
                (self.W, self.H),
                interpolation=cv2.INTER_LINEAR,
            )
        return out

    def _shadowed(self, depth, T, shadow):
        """1 where the sun is blocked, computed at half resolution (soft edges) from the sun's
        depth map: each pixel's world point projected into the sun camera."""
        S, sun_depth = shadow
        h, w = self.H // 2, self.W // 2
        d = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        P = self.rays[::2, ::2][:h, :w] * d[..., None]
        Pw = P @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32)
        Ps = (Pw - S[:3, 3].astype(np.float32)) @ S[:3, :3].astype(np.float32)
        K = self.sun_K
        u = (K[0, 0] * Ps[..., 0] / Ps[..., 2] + K[0, 2]).astype(np.int32)
        v = (K[1, 1] * Ps[..., 1] / Ps[..., 2] + K[1, 2]).astype(np.int32)
        inside = (u >= 0) & (u < self.W) & (v >= 0) & (v < self.H) & (d > 0)
        occluder = sun_depth[np.clip(v, 0, self.H - 1), np.clip(u, 0, self.W - 1)]
        texel = 2 * SHADOW_HALF_WIDTH / self.W
        lit_depth = np.where(occluder > 0, occluder, np.inf)
        s = (inside & (Ps[..., 2] > lit_depth + 0.1 + 2.5 * texel)).astype(np.float32)
        return cv2.resize(s, (self.W, self.H), interpolation=cv2.INTER_LINEAR)

    def _sheen(self, img, wet, up):
        """Wet road: the scene mirrored about the horizon, blended in on wet surfaces."""
        ground = wet & (up < 0)
        v = np.arange(self.H)[:, None]
        horizon = self.K[1, 2]
        mirror = np.clip((2 * horizon - v).astype(int), 0, self.H - 1)
        refl = cv2.GaussianBlur(img, (0, 0), 2.0)[mirror[:, 0]]
        w = (0.45 * self.c.rain) * np.clip(
            1.0 + up * 6, 0.2, 1.0
        )  # stronger at grazing angles (Fresnel)
        w = np.where(ground, w, 0.0)[..., None]
        return img * (1 - w) + refl * w

    def _particles(self, img, depth, cam, rng):
        """Snowflakes or rain streaks: random 3D points near the camera, projected and drawn where
        they are in front of the scene. Returns their mask."""
        n = int(1500 * max(self.c.snowfall, self.c.rain))
        # around the rig, in the left camera's frame: the right camera sees the same flakes
        pts = rng.uniform([-8, -5, 0.6], [8, 3, 16], (n, 3))
        fall = np.array([0.02, 0.6 if self.c.rain > 0 else 0.05, 0.0])
        mask = np.zeros(depth.shape, np.uint8)
        p = pts - self.offsets[cam]  # the flakes live in the left camera's frame
        z = p[:, 2]
        u = self.K[0, 0] * p[:, 0] / z + self.K[0, 2]
        v = self.K[1, 1] * p[:, 1] / z + self.K[1, 2]
        ok = (u >= 0) & (u < self.W) & (v >= 0) & (v < self.H)
        for ui, vi, zi in zip(u[ok], v[ok], z[ok]):
            d = depth[int(vi), int(ui)]
            if d and d < zi:
                continue
            if self.c.rain > 0:
                L = self.K[1, 1] * fall[1] / zi * 0.5
                cv2.line(mask, (int(ui), int(vi)), (int(ui + 0.05 * L), int(vi + L)), 1, 1)
            else:
                cv2.circle(mask, (int(ui), int(vi)), max(1, int(self.K[0, 0] * 0.012 / zi)), 1, -1)
        m = mask.astype(bool)
        img[m] = img[m] * 0.4 + (0.75 if self.c.rain > 0 else 0.95) * 0.6
        return m

    def _flare(self, img, R, depth):
        s = R.T @ self.look.sun_dir  # sun direction in the camera frame
        cosang = s[2]
        if cosang < 0.3:
            return img
        u = self.K[0, 0] * s[0] / s[2] + self.K[0, 2]
        v = self.K[1, 1] * s[1] / s[2] + self.K[1, 2]
        vis = 1.0
        if 0 <= u < self.W and 0 <= v < self.H and depth[int(v), int(u)] > 0:
            vis = 0.25  # the sun is behind something: only a faint veil
        xx, yy = self.grid4  # smooth: computed at quarter resolution
        r2 = ((xx - u) ** 2 + (yy - v) ** 2) / (0.25 * self.W) ** 2
        glow = vis * (cosang - 0.3) / 0.7 * (0.9 * np.exp(-r2 * 2.0) + 0.25 * np.exp(-r2 * 0.2))
        add = glow[..., None] * np.array([1.0, 0.95, 0.8], np.float32)
        cx, cy = self.K[0, 2], self.K[1, 2]
        for k, (t, rad) in enumerate(
            ((-0.4, 0.05), (-0.8, 0.09), (0.5, 0.03))
        ):  # ghosts through the centre
            gx, gy = cx + (u - cx) * t, cy + (v - cy) * t
            g = np.exp(-((((xx - gx) ** 2 + (yy - gy) ** 2) / (rad * self.W) ** 2) ** 2))
            add += (
                0.12
                * vis
                * g[..., None]
                * np.array([0.6, 0.9, 1.0] if k % 2 else [1.0, 0.8, 0.5], np.float32)
            )
        return img + cv2.resize(add, (self.W, self.H), interpolation=cv2.INTER_LINEAR)

    def _blur(self, img, metres, radians):
        """Forward motion as a zoom blur about the centre, turning as a horizontal smear."""
        acc = np.zeros_like(img)
        steps = 3
        for i in range(steps):
            f = i / (steps - 1) - 0.5
            zoom = 1.0 + metres * f / 12.0
            shift = self.K[0, 0] * radians * f
            M = np.array(
                [[zoom, 0, (1 - zoom) * self.K[0, 2] + shift], [0, zoom, (1 - zoom) * self.K[1, 2]]]
            )
            acc += cv2.warpAffine(img, M, (self.W, self.H), borderMode=cv2.BORDER_REFLECT)
        return acc / steps
