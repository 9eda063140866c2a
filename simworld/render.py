"""The stereo rig rendered offscreen with pyrender through EGL: colour, ground-truth depth and
transient masks for both cameras, then the camera and weather effects in numpy.

One renderer per process (EGL contexts do not share well). Depth is rendered without MSAA:
under MSAA pyrender resolves depth from sample 0, biased by a third of a pixel (STACK.md).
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

from . import scene as S  # noqa: E402

_gl_msaa = _pr.glRenderbufferStorageMultisample
_pr.glRenderbufferStorageMultisample = lambda target, samples, *a: _gl_msaa(target, 0, *a)

HFOV_DEG = 66.0
BASELINE = 0.24
ZNEAR, ZFAR = 0.25, 400.0
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# material -> (roughness, metallic); textured where the world (or condition) has a texture
MATERIALS = {
    "asphalt": (0.95, 0.0), "paving": (0.9, 0.0), "concrete": (0.9, 0.0), "grass": (1.0, 0.0),
    "bark": (1.0, 0.0), "foliage": (0.9, 0.0), "roof": (0.9, 0.0), "facade": (0.75, 0.0),
    "paint": (0.6, 0.0), "metal": (0.5, 0.3), "car": (0.35, 0.4), "glass": (0.15, 0.6), "lamp": (0.5, 0.0),
}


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

    def __init__(self, world, condition, width, height, seed=0, baseline=BASELINE):
        self.world, self.condition, self.seed = world, condition, seed
        self.W, self.H = int(width), int(height)
        self.K = intrinsics(self.W, self.H)
        self.T_lr = T_left_right(baseline)
        self.look = _Look(condition)
        self.scene = pyrender.Scene(bg_color=(0, 0, 0, 0), ambient_light=self.look.ambient)
        common, base_only, added = S.compose(world, condition, seed)
        tex = S.textures(world, condition, seed)
        self.materials = {m: self._material(m, tex.get(m)) for m in MATERIALS}
        self.common = [self._add(m, b) for m, b in common.items() if b]
        self.base_only = [self._add(m, b) for m, b in base_only.items() if b]
        self.added = [self._add(m, b) for m, b in added.items() if b]
        for n in self.base_only:
            n.mesh.is_visible = False
        fx = self.K[0, 0]
        self.cam_node = self.scene.add(pyrender.IntrinsicsCamera(fx, fx, self.W / 2, self.H / 2, ZNEAR, ZFAR))
        self._lights()
        self.renderer = pyrender.OffscreenRenderer(self.W, self.H)
        self.post = Post(self, condition, seed)

    @property
    def draw_calls(self):
        return len(self.common) + len(self.added)

    def _material(self, name, texture):
        rough, metal = MATERIALS[name]
        kw = {}
        if texture is not None:
            kw["baseColorTexture"] = pyrender.Texture(source=texture, source_channels="RGB")
        if name == "lamp" and self.condition.lamps_on():
            kw["emissiveFactor"] = (1.0, 0.92, 0.75)
        return pyrender.MetallicRoughnessMaterial(roughnessFactor=rough, metallicFactor=metal, doubleSided=False, **kw)

    def _add(self, material, buf):
        pos, nrm, uv, col, tri = buf.merged()
        mat = self.materials[material]
        prim = pyrender.Primitive(positions=pos, normals=nrm, color_0=col, indices=tri, material=mat,
                                  texcoord_0=uv if mat.baseColorTexture is not None else None)
        return self.scene.add(pyrender.Mesh([prim]))

    def _lights(self):
        lk = self.look
        if lk.sun_intensity > 0:
            self.scene.add(pyrender.DirectionalLight(color=lk.sun_colour, intensity=lk.sun_intensity),
                           pose=_look_along(-lk.sun_dir))
        if lk.sky_intensity > 0:  # overcast / skylight from above
            self.scene.add(pyrender.DirectionalLight(color=lk.sky_colour, intensity=lk.sky_intensity),
                           pose=_look_along(np.array([0.2, 0.1, 1.0])))
        self.lamp_nodes = []
        if self.condition.lamps_on() and len(self.world.lamps):
            for _ in range(3):
                self.lamp_nodes.append(self.scene.add(pyrender.PointLight(color=(1.0, 0.85, 0.6), intensity=60.0)))
        self.head_nodes = []
        if self.condition.headlights_on():
            for _ in range(2):
                self.head_nodes.append(self.scene.add(pyrender.SpotLight(color=(1.0, 0.97, 0.9), intensity=180.0,
                                                                         innerConeAngle=0.15, outerConeAngle=0.45)))

    def _place_lights(self, T_wl):
        if self.lamp_nodes:  # the nearest lamps ahead of the camera carry the lights
            c = T_wl[:3, 3]
            fwd = T_wl[:3, 2]
            rel = self.world.lamps - c
            ahead = rel @ fwd > -5.0
            d = np.linalg.norm(rel, axis=1) + np.where(ahead, 0.0, 1e6)
            for node, i in zip(self.lamp_nodes, np.argsort(d)):
                P = np.eye(4)
                P[:3, 3] = self.world.lamps[i] + [0, 0, 0.3]
                self.scene.set_pose(node, P)
        for node, side in zip(self.head_nodes, (-0.8, 0.8)):
            P = T_wl @ np.array([[1, 0, 0, side + 0.12], [0, 1, 0, 0.8], [0, 0, 1, 0.5], [0, 0, 0, 1.0]])
            tilt = np.array([[1, 0, 0, 0], [0, math.cos(0.08), -math.sin(0.08), 0], [0, math.sin(0.08), math.cos(0.08), 0], [0, 0, 0, 1]])
            self.scene.set_pose(node, P @ tilt @ GL_FROM_CV)

    def render(self, T_world_left, frame=0, speed=0.0, yaw_rate=0.0):
        """Both cameras at a left-camera pose: dict of left/right RGB uint8, depth float32 metres
        (0 = nothing), transient masks (bool)."""
        self._place_lights(T_world_left)
        out = {}
        for cam, T in (("left", T_world_left), ("right", T_world_left @ self.T_lr)):
            self.scene.set_pose(self.cam_node, T @ GL_FROM_CV)
            colour, depth = self.renderer.render(self.scene)
            mask = np.zeros(depth.shape, bool)
            if self.base_only or self.added:
                mask = self._transient(depth)
            rgb, extra = self.post.apply(colour, depth, T, cam, frame, speed, yaw_rate)
            out[cam], out[f"depth_{cam}"], out[f"mask_{cam}"] = rgb, depth, mask | extra
        return out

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
        return np.abs(base - depth) > 0.01 + 0.002 * np.maximum(base, depth)

    def close(self):
        self.renderer.delete()


def _look_along(direction):
    """A pose whose -z axis points along `direction` (pyrender lights shine along -z)."""
    z = -np.asarray(direction, float) / np.linalg.norm(direction)
    x = np.cross([0.3, 0.7, 0.1], z)
    x /= np.linalg.norm(x)
    P = np.eye(4)
    P[:3, 0], P[:3, 1], P[:3, 2] = x, np.cross(z, x), z
    return P


class _Look:
    """Sun, sky and ambient light from a condition."""

    def __init__(self, c):
        az, el = c.sun()
        self.sun_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])  # towards the sun
        self.elevation = el
        day = float(np.clip((el + math.radians(6)) / math.radians(16), 0.0, 1.0))  # 0 at night, 1 by 10 deg up
        warm = float(np.clip(1.0 - el / math.radians(25), 0.0, 1.0))
        self.sun_colour = (1.0, 1.0 - 0.25 * warm, 1.0 - 0.55 * warm)
        overcast = c.sky == "overcast"
        self.sun_intensity = 0.0 if (overcast or el <= 0) else 3.2 * day
        self.sky_colour = (0.9, 0.93, 1.0)
        self.sky_intensity = (1.6 if overcast else 0.5) * day
        amb = (0.55 if overcast else 0.38) * day + 0.015
        self.ambient = (amb * 0.95, amb * 0.97, amb * 1.05)
        # sky gradient (horizon, zenith) in linear-ish display units
        if day < 0.05:
            self.sky = ((0.05, 0.05, 0.08), (0.01, 0.01, 0.03))
        elif overcast:
            self.sky = ((0.78, 0.79, 0.8), (0.62, 0.64, 0.67))
        else:
            self.sky = ((0.75 + 0.2 * warm, 0.82 - 0.1 * warm, 0.92 - 0.35 * warm), (0.35, 0.55, 0.9))
        self.sky = tuple(tuple(v * max(day, 0.08) ** 0.5 for v in col) for col in self.sky)


class Post:
    """Camera and weather effects on a rendered frame: sky, wet-road sheen, fog, flakes and
    streaks (drawn in 3D, so both cameras agree; masked as transient), flare, motion blur,
    exposure and noise. All randomness from (seed, frame, camera)."""

    def __init__(self, r, condition, seed):
        self.c, self.look, self.K = condition, r.look, r.K
        self.W, self.H = r.W, r.H
        self.seed = seed
        u, v = np.meshgrid(np.arange(self.W) + 0.5, np.arange(self.H) + 0.5)
        self.rays = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u)],
                             -1).astype(np.float32)
        rng = np.random.default_rng([seed, 99])
        self.noise = rng.normal(0, 1, (self.H * 2, self.W * 2, 3)).astype(np.float32)
        self.offsets = {"left": np.zeros(3), "right": r.T_lr[:3, 3]}

    def apply(self, colour, depth, T, cam, frame, speed, yaw_rate):
        c = self.c
        img = colour.astype(np.float32) / 255.0
        sky = depth == 0
        R = T[:3, :3]
        up = -(self.rays @ R.T)[..., 2] / np.linalg.norm(self.rays, axis=-1)  # sine of ray elevation
        hor, zen = (np.array(v, np.float32) for v in self.look.sky)
        grad = np.clip(up, 0, 1)[..., None] ** 0.6
        img[sky] = (hor + (zen - hor) * grad)[sky]
        if c.rain > 0:
            img = self._sheen(img, depth, up)
        if c.fog > 0:
            k = 0.1 * c.fog
            fog_col = np.array(self.look.sky[0], np.float32)
            t = np.where(sky, 0.0, np.exp(-k * depth))[..., None]
            img = img * t + fog_col * (1 - t)
        extra = np.zeros(depth.shape, bool)
        rng = np.random.default_rng([self.seed, frame, 7])  # same for both cameras: the same 3D flakes
        if c.snowfall > 0 or c.rain > 0:
            extra = self._particles(img, depth, cam, rng)
        if c.flare and self.look.sun_intensity > 0:
            img = self._flare(img, R, depth)
        if c.motion_blur > 0 and (speed > 0.5 or abs(yaw_rate) > 0.05):
            img = self._blur(img, c.motion_blur * speed, c.motion_blur * yaw_rate)
        img *= 2.0 ** c.exposure
        if c.noise > 0:
            nr = np.random.default_rng([self.seed, frame, 1 if cam == "left" else 2])
            y0, x0 = nr.integers(0, self.H), nr.integers(0, self.W)
            n = self.noise[y0:y0 + self.H, x0:x0 + self.W]
            img += n * (c.noise * (0.5 + np.sqrt(np.clip(img, 0, 1))))
        return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), extra

    def _sheen(self, img, depth, up):
        """Wet road: the scene mirrored about the horizon, blended in where the ray hits the ground."""
        ground = (up < -0.01) & (depth > 0)
        v = np.arange(self.H)[:, None]
        horizon = self.K[1, 2]
        mirror = np.clip((2 * horizon - v).astype(int), 0, self.H - 1)
        refl = cv2.GaussianBlur(img, (0, 0), 2.0)[mirror[:, 0]]
        w = (0.45 * self.c.rain) * np.clip(1.0 + up * 6, 0.2, 1.0)  # stronger at grazing angles (Fresnel)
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
        yy, xx = np.mgrid[0:self.H, 0:self.W].astype(np.float32)
        r2 = ((xx - u) ** 2 + (yy - v) ** 2) / (0.25 * self.W) ** 2
        glow = vis * (cosang - 0.3) / 0.7 * (0.9 * np.exp(-r2 * 2.0) + 0.25 * np.exp(-r2 * 0.2))
        img = img + glow[..., None] * np.array([1.0, 0.95, 0.8], np.float32)
        cx, cy = self.K[0, 2], self.K[1, 2]
        for k, (t, rad) in enumerate(((-0.4, 0.05), (-0.8, 0.09), (0.5, 0.03))):  # ghosts through the centre
            gx, gy = cx + (u - cx) * t, cy + (v - cy) * t
            g = np.exp(-(((xx - gx) ** 2 + (yy - gy) ** 2) / (rad * self.W) ** 2) ** 2)
            img = img + 0.12 * vis * g[..., None] * np.array([0.6, 0.9, 1.0] if k % 2 else [1.0, 0.8, 0.5], np.float32)
        return img

    def _blur(self, img, metres, radians):
        """Forward motion as a zoom blur about the centre, turning as a horizontal smear."""
        acc = np.zeros_like(img)
        steps = 4
        for i in range(steps):
            f = i / (steps - 1) - 0.5
            zoom = 1.0 + metres * f / 12.0
            shift = self.K[0, 0] * radians * f
            M = np.array([[zoom, 0, (1 - zoom) * self.K[0, 2] + shift], [0, zoom, (1 - zoom) * self.K[1, 2]]])
            acc += cv2.warpAffine(img, M, (self.W, self.H), borderMode=cv2.BORDER_REFLECT)
        return acc / steps
