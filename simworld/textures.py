"""Procedural textures (numpy, seeded): fine, non-repeating detail so that features can be tracked.

Every texture is an HxWx3 uint8 RGB array made from one `numpy.random.Generator`; the same seed
gives the same bytes. Here the ground, trees and roofs, and the noise they are made of; the
facades' atlas is `simworld.facades`.
"""

import cv2
import numpy as np


def value_noise(rng, h, w, cells, octaves=4):
    """Fractal value noise in [0, 1]: random grids of growing resolution, upsampled and summed.
    Periodic (the grids wrap round), so repeating textures show no seams."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        c = int(
            2 ** round(np.log2(max(2.0, cells * 2**o)))
        )  # a power of two divides the texture size
        grid = np.pad(rng.random((c, c), dtype=np.float32), 2, mode="wrap")
        sy, sx = h / c, w / c
        big = cv2.resize(
            grid,
            (int(round(sx * (c + 4))), int(round(sy * (c + 4)))),
            interpolation=cv2.INTER_CUBIC,
        )
        oy, ox = int(round(2 * sy)), int(round(2 * sx))
        out += amp * big[oy : oy + h, ox : ox + w]
        total += amp
        amp *= 0.5
    return np.clip(out / total, 0.0, 1.0)


def finish(rgb):
    """Float pixels clipped to uint8."""
    return np.clip(rgb, 0, 255).astype(np.uint8)


def speckle(rng, h, w, density, size=1):
    """Sparse bright/dark dots (aggregate, grit): the corner-rich detail trackers lock onto."""
    s = (rng.random((h // size, w // size)) < density).astype(np.float32)
    s *= rng.choice([-1.0, 1.0], size=s.shape).astype(np.float32)
    return cv2.resize(s, (w, h), interpolation=cv2.INTER_NEAREST)


# metres one asphalt texture covers: long enough that its cracks do not look tiled
ASPHALT_TILE_M = 8.0


def asphalt(rng, px=1024):
    n = value_noise(rng, px, px, 12)
    g = 70 + 35 * n + 40 * speckle(rng, px, px, 0.06) + rng.normal(0, 6, (px, px))
    # a few tar-sealed cracks
    img = np.repeat(g[..., None], 3, 2)
    for _ in range(10):
        pts = np.cumsum(rng.normal(0, 6, (12, 2)), 0) + rng.random(2) * px
        cv2.polylines(img, [pts.astype(np.int32)], False, (35, 35, 38), 2)
    return finish(img * np.array([1.0, 1.0, 1.04]))


def paving(rng, px=512, slabs=4):
    """Square paving slabs (px covers `slabs` slabs a side) with joints and per-slab tone."""
    base = 150 + 25 * value_noise(rng, px, px, 8) + rng.normal(0, 7, (px, px))
    tone = rng.normal(0, 10, (slabs, slabs)).astype(np.float32)
    base += cv2.resize(tone, (px, px), interpolation=cv2.INTER_NEAREST)
    base += 25 * speckle(rng, px, px, 0.03)
    step = px // slabs
    base[::step, :] = 95
    base[:, ::step] = 95
    img = np.stack([base * 1.02, base, base * 0.94], -1)
    return finish(img)


def concrete(rng, px=256):
    g = (
        165
        + 30 * value_noise(rng, px, px, 5)
        + rng.normal(0, 8, (px, px))
        + 20 * speckle(rng, px, px, 0.04)
    )
    return finish(np.stack([g, g, g * 0.97], -1))


def grass(rng, px=512):
    n = value_noise(rng, px, px, 6)
    blades = rng.normal(0, 1, (px, px)).astype(np.float32)
    blades = cv2.GaussianBlur(blades, (1, 7), 0) * 40
    r = 55 + 40 * n + 0.4 * blades
    g = 105 + 55 * n + blades
    b = 40 + 20 * n
    return finish(np.stack([r, g, b], -1))


def bark(rng, px=256):
    n = rng.normal(0, 1, (px, px)).astype(np.float32)
    streak = cv2.GaussianBlur(n, (1, 31), 0) * 120 + value_noise(rng, px, px, 4) * 40
    g = 60 + streak
    return finish(np.stack([g * 1.1, g * 0.85, g * 0.65], -1))


def foliage(rng, px=256):
    """Grey leaf clumps; the season tints them (vertex colour multiplies the texture)."""
    n = value_noise(rng, px, px, 10, octaves=3)
    leaves = (rng.random((px // 2, px // 2)) < 0.5).astype(np.float32)
    leaves = cv2.resize(leaves, (px, px), interpolation=cv2.INTER_NEAREST)
    g = 120 + 100 * n + 50 * leaves - 25 + rng.normal(0, 10, (px, px))
    return finish(np.repeat(g[..., None], 3, 2))


def roof(rng, px=256):
    g = 90 + 40 * value_noise(rng, px, px, 6) + rng.normal(0, 8, (px, px))
    return finish(np.stack([g * 1.05, g * 0.95, g * 0.9], -1))
