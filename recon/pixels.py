"""Image helpers shared by the backends: grey levels, pyramids, gradient-based pixel selection
(edges included, not only corners, as DSO selects them) and bilinear sampling. Pixel coordinates
and back-projection are core.frames' (index_intrinsics, backproject)."""

import cv2
import numpy as np


def grey(rgb):
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def pyramid(image, levels):
    out = [image]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def gradient_magnitude(image):
    smooth = cv2.GaussianBlur(image, (3, 3), 0)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3) / 8
    return np.sqrt(gx * gx + gy * gy)


def select_pixels(image, cell=6, block=32, threshold=7.0, border=8):
    """(N, 2) float pixel coordinates (x, y): in each cell x cell square, the pixel of largest
    gradient if it exceeds the median gradient of its block x block region by `threshold` grey
    levels (DSO's adaptive threshold). Textureless or black images give few or no pixels."""
    g = gradient_magnitude(image)
    h, w = g.shape
    bh, bw = -(-h // block), -(-w // block)
    pad = np.pad(g, ((0, bh * block - h), (0, bw * block - w)), mode="edge")
    med = np.median(
        pad.reshape(bh, block, bw, block).transpose(0, 2, 1, 3).reshape(bh, bw, -1), axis=2
    )
    thr = (
        cv2.resize(med, (bw * block, bh * block), interpolation=cv2.INTER_NEAREST)[:h, :w]
        + threshold
    )
    score = np.where(g > thr, g, 0.0)
    score[:border], score[-border:], score[:, :border], score[:, -border:] = 0, 0, 0, 0
    ch, cw = h // cell, w // cell
    cells = (
        score[: ch * cell, : cw * cell]
        .reshape(ch, cell, cw, cell)
        .transpose(0, 2, 1, 3)
        .reshape(ch, cw, -1)
    )
    best = cells.argmax(axis=2)
    keep = np.take_along_axis(cells, best[..., None], axis=2)[..., 0] > 0
    cy, cx = np.nonzero(keep)
    b = best[cy, cx]
    return np.stack([cx * cell + b % cell, cy * cell + b // cell], axis=1).astype(np.float64)


def sample(image, xy):
    """Bilinear samples of a float image at (N, 2) pixel coordinates (x, y): (N,) of a
    single-channel image, (N, C) of an (H, W, C) one; coordinates must lie in [0, w-1) x
    [0, h-1)."""
    x, y = xy[:, 0], xy[:, 1]
    x0, y0 = np.floor(x).astype(np.intp), np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    w = image.shape[1]
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
        flat = image.reshape(-1, image.shape[2])
    else:
        flat = image.ravel()
    i = y0 * w + x0
    top = flat[i] * (1 - fx) + flat[i + 1] * fx
    bottom = flat[i + w] * (1 - fx) + flat[i + w + 1] * fx
    return top * (1 - fy) + bottom * fy
