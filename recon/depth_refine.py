"""Temporal-stereo refinement of a keyframe's point depths (DSO's inverse-depth update with poses
held fixed): each point's inverse depth minimises the mean-free photometric error of a 3x3 pattern
between the keyframe and every frame tracked while it was the newest keyframe, plus a prior that
holds it to its static-stereo estimate (within that disparity's accuracy), so that points whose
gradient runs along the motion keep their stereo depth; afterwards each point's accuracy is the
posterior's. Points whose error stays large (occlusions, mismatches) are dropped."""

import cv2
import numpy as np

from .dso_images import gradients
from .pixels import sample


def inverse_depth_prior(sigma_px, fb, photometric_sigma):
    """Weight of an inverse depth's prior, in squared grey levels per unit inverse depth squared,
    for a disparity accurate to `sigma_px` pixels (sigma_rho = sigma_px / (f b)), so that it adds
    to photometric terms of `photometric_sigma` grey levels of noise."""
    return (photometric_sigma * fb / sigma_px) ** 2


PATTERN = np.stack(np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]), axis=-1).reshape(-1, 2)


def refine_keyframe(kf, frames, baseline, config, iterations=4):
    views = [(image, T_cw @ kf.pose) for index, image, T_cw in frames if index != kf.index]
    K = kf.K
    n = len(kf.xy)
    if n == 0 or not views:
        return
    pix = kf.xy[:, None, :] + PATTERN[None]  # (N, 9, 2)
    ref = sample(kf.image, np.clip(pix.reshape(-1, 2), 0, np.array(kf.image.shape[::-1]) - 2.001))
    ref = ref.reshape(n, -1)
    ref -= ref.mean(1, keepdims=True)
    rays = np.stack(
        [
            (pix[..., 0] - K[0, 2]) / K[0, 0],
            (pix[..., 1] - K[1, 2]) / K[1, 1],
            np.ones(pix.shape[:2]),
        ],
        axis=-1,
    )  # (N, 9, 3)
    rho = rho0 = 1.0 / kf.depth
    fb = K[0, 0] * baseline
    prior = inverse_depth_prior(kf.sigma, fb, config.photometric_sigma)
    # (image, x gradient, y gradient): smoothed for the first iterations (a wider basin), then sharp
    blurred = [cv2.GaussianBlur(img, (5, 5), 1.0) for img, _ in views]
    smooth = [(img, *gradients(img)) for img in blurred]
    sharp = [(img, *gradients(img)) for img, _ in views]
    for it in range(iterations):
        H = prior.copy()
        g = prior * (rho - rho0)
        cost = np.zeros(n)
        count = np.zeros(n)
        for v, (_, T) in enumerate(views):
            r, J, ok = _residuals(
                smooth[v] if it < iterations // 2 else sharp[v], T, K, rays, rho, ref
            )
            H += np.where(ok, (J * J).mean(1), 0)
            g += np.where(ok, (J * r).mean(1), 0)
            cost += np.where(ok, (r * r).mean(1), 0)
            count += ok
        step = -g / H
        rho = np.clip(rho + np.clip(step, -0.5 * rho, 0.5 * rho), 1.0 / config.max_depth, 10.0)
    rms = np.sqrt(cost / np.maximum(count, 1))
    keep = (count >= 1) & (rms < config.max_point_rmse) & np.isfinite(rho)
    kf.xy, kf.depth = kf.xy[keep], 1.0 / rho[keep]
    kf.sigma = (
        config.photometric_sigma * fb / np.sqrt(H[keep])
    )  # the posterior's, in disparity pixels
    kf.refs = [r[keep] for r in kf.refs]
    kf.gain = kf.gain[keep]


def _residuals(view, T, K, rays, rho, ref):
    """Mean-free pattern residuals (N, 9), their derivative by inverse depth, and which points
    land inside the image in this view (image, x and y gradient images)."""
    image, grad_x, grad_y = view
    R, t = T[:3, :3], T[:3, 3]
    X = (rays @ R.T) / rho[:, None, None] + t  # (N, 9, 3)
    z = X[..., 2]
    h, w = image.shape
    zs = np.where(z > 0.1, z, 1.0)
    u = K[0, 0] * X[..., 0] / zs + K[0, 2]
    v = K[1, 1] * X[..., 1] / zs + K[1, 2]
    ok = ((z > 0.1) & (u >= 1) & (u < w - 2) & (v >= 1) & (v < h - 2)).all(1)
    u = np.where(ok[:, None], u, 2.0)
    v = np.where(ok[:, None], v, 2.0)
    uv = np.stack([u, v], -1).reshape(-1, 2)
    intensity = sample(image, uv).reshape(u.shape)
    gx = sample(grad_x, uv).reshape(u.shape)
    gy = sample(grad_y, uv).reshape(u.shape)
    r = (intensity - intensity.mean(1, keepdims=True)) - ref
    # d X / d rho = -R ray / rho^2; chain through the projection
    dX = -(rays @ R.T) / (rho[:, None, None] ** 2)
    du = K[0, 0] * (dX[..., 0] * zs - X[..., 0] * dX[..., 2]) / zs**2
    dv = K[1, 1] * (dX[..., 1] * zs - X[..., 1] * dX[..., 2]) / zs**2
    J = gx * du + gy * dv
    J = J - J.mean(1, keepdims=True)
    return r, J, ok
