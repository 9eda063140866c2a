"""The stereo rig rendered offscreen with pyrender through EGL (`simworld.gl`): colour,
ground-truth depth and transient masks for both cameras, then the camera and weather effects
in numpy (`simworld.post`).

Any number of renderers per process, each with its own EGL context on the shared display.
Depth is rendered without MSAA (see `simworld.gl`).
"""

from . import gl as _gl  # noqa: F401 (first: selects EGL, patches pyrender before it loads)

# isort: split
import numpy as np
import pyrender

from . import scene as S
from .camera import BASELINE, ZFAR, ZNEAR, T_left_right, intrinsics
from .lighting import SHADOW_HALF_WIDTH, SUN_DISTANCE, TAG_LAMP, TAG_WET, Look
from .post import Post

GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# Lighting is baked into vertex colours and rendered FLAT (texture x vertex colour): llvmpipe
# runs pyrender's PBR shader about 4x slower than the flat one (STACK.md measures the rest).
# Night light (lamps, headlights) is deferred to numpy on depth; the alpha channel tags
# surfaces for the effects (simworld.lighting).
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
TAGS = {"asphalt": TAG_WET, "paving": TAG_WET, "lamp": TAG_LAMP}
FLAGS = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA
SNOW_ON_TOP = ("foliage", "car", "metal", "paint", "glass", "bark")  # the others get snowy textures


class StereoRenderer:
    """Renders a world under one condition from left-camera poses (OpenCV, camera -> world NED)."""

    def __init__(self, world, condition, width, height, seed=0, baseline=BASELINE, gl=None):
        self.world, self.condition, self.seed = world, condition, seed
        self.W, self.H = int(width), int(height)
        self.K = intrinsics(self.W, self.H)
        self.T_lr = T_left_right(baseline)
        self.look = Look(condition)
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
