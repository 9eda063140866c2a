"""Camera and weather effects on a rendered frame, in numpy after OpenGL (`Post`); sun shadows
and night light from the rendered depth."""

import cv2
import numpy as np

from .lighting import SHADOW_HALF_WIDTH, TAG_LAMP, TAG_WET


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
