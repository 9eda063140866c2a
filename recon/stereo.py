"""Depth at selected pixels of a rectified stereo pair: semi-global matching for the integer
disparity, then a sub-pixel Gauss-Newton refinement of each pixel's disparity on a small patch,
whose curvature gives each disparity's accuracy (image noise over the patch's x gradients); and
how badly left and right patches agree at a disparity (1 - ZNCC), which finds mismatches."""

import cv2
import numpy as np

from .pixels import sample

PATCH = (
    np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), axis=-1)
    .reshape(-1, 2)
    .astype(np.float64)
)


def disparity_map(left, right, max_disparity=128):
    """SGBM disparity (float32 pixels, <= 0 where none) of two grey uint8/float images."""
    num = int(np.ceil(max_disparity / 16) * 16)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num,
        blockSize=5,
        P1=8 * 25,
        P2=32 * 25,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=0,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    # SGBM leaves the `num` leftmost columns without disparity: pad them on, then cut them off
    pad = lambda img: cv2.copyMakeBorder(img.astype(np.uint8), 0, 0, num, 0, cv2.BORDER_REPLICATE)
    d = sgbm.compute(pad(left), pad(right)).astype(np.float32) / 16
    return d[:, num:]


def refine_disparity(left, right, xy, disparity, iterations=6):
    """Sub-pixel disparities at integer pixels xy (N, 2) minimising the squared difference of a
    5x5 patch between left(x) and right(x - d), NaN where it diverges or leaves the image; and
    the sum of squared x gradients of the right patch there (the fit's curvature)."""
    w = left.shape[1]
    gx_right = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=3) / 8
    pts = xy[:, None, :] + PATCH[None]  # (N, 25, 2)
    ref = sample(left, pts.reshape(-1, 2)).reshape(len(xy), -1)
    d = disparity.astype(np.float64).copy()
    ok = np.ones(len(xy), bool)
    for _ in range(iterations):
        q = pts.copy()
        q[..., 0] -= d[:, None]
        inside = (q[..., 0].min(1) >= 0) & (q[..., 0].max(1) < w - 1)
        ok &= inside
        q[~inside] = pts[~inside]  # keep the samples valid; these pixels are dropped anyway
        flat = q.reshape(-1, 2)
        r = sample(right, flat).reshape(len(xy), -1) - ref
        g = sample(gx_right, flat).reshape(len(xy), -1)
        step = (g * r).sum(1) / np.maximum((g * g).sum(1), 1e-6)
        d += np.clip(step, -1, 1)
    ok &= np.abs(d - disparity) < 1.5
    d[~ok] = np.nan
    return d, (g * g).sum(1)


def depth_at(
    left,
    right,
    xy,
    K,
    baseline,
    max_depth=40.0,
    min_depth=1.0,
    max_jump=1.0,
    noise=4.0,
    sigma_floor=0.3,
):
    """Depth (N,) at integer pixels xy of the left image from a rectified pair, NaN where the
    pair gives none or it falls outside [min_depth, max_depth]; and the accuracy of each
    disparity in pixels: `noise` grey levels over the root of the patch's squared x gradients,
    with `sigma_floor` added in quadrature (what noise does not explain: sampling, shading)."""
    xi = xy.astype(np.intp)
    dmap = disparity_map(left, right, K[0, 0] * baseline / min_depth)
    disp = dmap[xi[:, 1], xi[:, 0]]
    # drop occlusion boundaries: where the disparity jumps within the 3x3 neighbourhood the
    # patch straddles two surfaces and neither depth is reliable
    valid = np.where(dmap > 0, dmap, np.nan)
    lo = -cv2.dilate(np.nan_to_num(-valid, nan=-1e6), np.ones((3, 3)))
    hi = cv2.dilate(np.nan_to_num(valid, nan=-1e6), np.ones((3, 3)))
    have = (disp > 0) & ((hi - lo)[xi[:, 1], xi[:, 0]] < max_jump)
    d = np.full(len(xy), np.nan)
    energy = np.zeros(len(xy))
    if have.any():
        d[have], energy[have] = refine_disparity(left, right, xy[have], disp[have])
    with np.errstate(divide="ignore", invalid="ignore"):
        z = K[0, 0] * baseline / d
    z[~((z >= min_depth) & (z <= max_depth))] = np.nan
    sigma = np.sqrt(sigma_floor**2 + noise**2 / np.maximum(energy, 1e-6))
    return z, sigma


def stereo_dissimilarity(left, right, xy, disparity):
    """1 - ZNCC of the 5x5 patches around pixels xy in the left image and xy - (disparity, 0) in
    the right (0: identical up to gain and offset, 1: uncorrelated)."""
    pts = xy[:, None, :] + PATCH[None]
    q = pts.copy()
    q[..., 0] = np.clip(q[..., 0] - disparity[:, None], 0, right.shape[1] - 2.001)
    a = sample(left, pts.reshape(-1, 2)).reshape(len(xy), -1)
    b = sample(right, q.reshape(-1, 2)).reshape(len(xy), -1)
    a = a - a.mean(1, keepdims=True)
    b = b - b.mean(1, keepdims=True)
    return 1.0 - np.sum(a * b, 1) / np.sqrt(np.sum(a * a, 1) * np.sum(b * b, 1) + 1e-6)
