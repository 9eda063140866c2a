"""The facade atlas (numpy, seeded): every building's bays in one texture, so that all of them are
one draw call. How many distinct designs the atlas holds is what dials perceptual aliasing up
or down; at night some of its windows are lit (`lit_windows`).
"""

import cv2
import numpy as np

from .textures import finish, speckle, value_noise

BAY_M = (3.0, 3.2)  # one atlas tile = one bay: width x storey height in metres
WALLS = ("brick", "plaster", "stone", "panel", "glass")
_BRICK_COLOURS = np.array(
    [[150, 70, 50], [170, 95, 65], [120, 60, 45], [185, 150, 110], [110, 85, 70]], np.float32
)
_PLASTER_COLOURS = np.array(
    [[225, 215, 190], [200, 200, 195], [230, 200, 160], [190, 205, 215], [215, 180, 170]],
    np.float32,
)


def _wall(rng, kind, h, w, colour):
    n = value_noise(rng, h, w, 6)
    if kind == "brick":
        img = np.empty((h, w, 3), np.float32)
        bh, bw = max(4, h // 42), max(8, w // 13)  # ~7.5 cm courses, ~23 cm bricks
        for r0 in range(0, h, bh):
            off = (r0 // bh) % 2 * (bw // 2)
            for c0 in range(-off, w, bw):
                c = colour * (0.8 + 0.35 * rng.random()) + rng.normal(0, 8, 3)
                img[r0 : r0 + bh, max(0, c0) : c0 + bw] = c
            img[r0 : r0 + 1, :] = 200  # mortar joint
        img += (n[..., None] - 0.5) * 40 + rng.normal(0, 6, (h, w, 1))
        # vertical joints
        for r0 in range(0, h, bh):
            off = (r0 // bh) % 2 * (bw // 2)
            img[r0 : r0 + bh, (np.arange(-off, w, bw) % w)] = 200
        return img
    if kind == "stone":
        img = np.empty((h, w, 3), np.float32)
        bh, bw = max(8, h // 10), max(16, w // 5)
        for r0 in range(0, h, bh):
            off = rng.integers(0, bw)
            for c0 in range(-off, w, bw):
                img[r0 : r0 + bh, max(0, c0) : c0 + bw] = colour * (0.85 + 0.25 * rng.random())
            img[r0 : r0 + 2, :] = colour * 0.6
        img += (n[..., None] - 0.5) * 50 + rng.normal(0, 9, (h, w, 1))
        return img
    if kind == "panel":
        img = colour * (0.9 + 0.2 * n[..., None]) + rng.normal(0, 5, (h, w, 1))
        img[:, :: max(8, w // 3)] *= 0.6
        img[:: max(8, h // 2), :] *= 0.6
        return img
    if kind == "glass":
        sky = np.linspace(1.2, 0.7, h, dtype=np.float32)[:, None, None]
        img = colour * sky * (0.8 + 0.4 * value_noise(rng, h, w, 3)[..., None])
        img[:, :: max(8, w // 4)] = 60
        img[:: max(8, h // 2), :] = 60
        return img
    # plaster: smooth with stains and grit
    stains = value_noise(rng, h, w, 3, octaves=2)
    return (
        colour * (0.85 + 0.25 * n[..., None])
        - 30 * (stains[..., None] > 0.7)
        + rng.normal(0, 5, (h, w, 1))
        + 18 * speckle(rng, h, w, 0.02)[..., None]
    )


def _window(rng, img, x0, y0, x1, y1, frame):
    """A window with a frame, muntins and a unique interior (curtains, reflections, objects)."""
    cv2.rectangle(img, (x0 - 3, y0 - 3), (x1 + 3, y1 + 3), frame, -1)
    h, w = y1 - y0, x1 - x0
    inner = 25 + 50 * value_noise(rng, h, w, 2, octaves=2)[..., None] * np.array([0.8, 0.9, 1.1])
    if rng.random() < 0.5:  # curtain
        cw = int(w * rng.uniform(0.2, 0.5))
        col = rng.uniform(80, 230, 3)
        inner[:, :cw] = (
            col * (0.7 + 0.3 * np.sin(np.arange(cw) * rng.uniform(0.5, 1.5)))[None, :, None]
        )
    for _ in range(rng.integers(0, 4)):  # interior blobs
        cx, cy = rng.integers(0, w), rng.integers(0, h)
        cv2.circle(
            inner,
            (int(cx), int(cy)),
            int(rng.integers(2, max(3, w // 4))),
            rng.uniform(20, 200, 3).tolist(),
            -1,
        )
    refl = np.clip(
        np.linspace(-1, 1, w)[None, :] * rng.uniform(-1, 1) + rng.uniform(-0.3, 0.3), 0, 1
    )
    inner += refl[..., None] * 70
    img[y0:y1, x0:x1] = inner
    if rng.random() < 0.7:  # muntins
        cv2.line(img, ((x0 + x1) // 2, y0), ((x0 + x1) // 2, y1), frame, 2)
        if rng.random() < 0.5:
            cv2.line(img, (x0, (y0 + y1) // 2), (x1, (y0 + y1) // 2), frame, 2)
    img[y1 + 3 : y1 + 7, x0 - 6 : x1 + 6] = np.array(frame) * 0.8  # sill


def _tile(rng, px, kind, colour, ground, style):
    """One bay: wall, and a window (upper storeys) or a door / shop front (ground floor).
    Returns the image and its window rectangles (x0, y0, x1, y1), which may light up at night."""
    h, w = px, int(px * BAY_M[0] / BAY_M[1])
    img = _wall(rng, kind, h, w, colour).astype(np.float32)
    windows = []
    frame = tuple(float(v) for v in style["frame"])
    if ground and style["shop"]:
        cv2.rectangle(
            img, (0, int(h * 0.05)), (w, int(h * 0.22)), tuple(float(v) for v in style["sign"]), -1
        )
        for _ in range(int(rng.integers(3, 8))):  # lettering
            x = int(rng.integers(4, w - 12))
            cv2.rectangle(
                img,
                (x, int(h * 0.09)),
                (x + int(rng.integers(4, 12)), int(h * 0.18)),
                (250, 250, 240),
                -1,
            )
        windows.append((int(w * 0.06), int(h * 0.3), int(w * 0.94), int(h * 0.97)))
        _window(rng, img, *windows[-1], frame)
    elif ground and rng.random() < 0.5:  # door
        x0, x1 = int(w * 0.3), int(w * 0.7)
        cv2.rectangle(img, (x0 - 4, int(h * 0.25) - 4), (x1 + 4, h), frame, -1)
        door = np.array(style["door"], np.float32) * (
            0.7 + 0.3 * value_noise(rng, h - int(h * 0.25), x1 - x0, 3)[..., None]
        )
        img[int(h * 0.25) : h, x0:x1] = door
        cv2.circle(img, (x1 - 8, int(h * 0.62)), 3, (220, 200, 120), -1)
    else:
        ww, wh = style["window"]
        x0, x1 = int(w * (0.5 - ww / 2)), int(w * (0.5 + ww / 2))
        y0 = int(h * (0.55 - wh / 2))
        windows.append((x0, y0, x1, int(h * (0.55 + wh / 2))))
        _window(rng, img, *windows[-1], frame)
    # a storey band at the bottom edge and fine grime so no two bays are pixel-identical
    img[h - max(2, h // 40) :, :] *= 0.8
    img += rng.normal(0, 4, img.shape)
    return finish(img), windows


def facade_atlas(rng, designs, tile_px=256):
    """An atlas of `designs` facade designs; each design is a (ground, upper, upper-variant) tile
    triple. Returns (atlas image, tile rects, windows) with rects[d] = 3 x (u_left, v_top, u_right,
    v_bottom) and windows an (n, 4) array of window rectangles x0, y0, x1, y1 in atlas pixels."""
    tw = int(tile_px * BAY_M[0] / BAY_M[1])
    n = designs * 3
    cols = int(np.ceil(np.sqrt(n * tile_px / tw)))
    rows = int(np.ceil(n / cols))
    W, H = cols * tw, rows * tile_px
    atlas = np.zeros((H, W, 3), np.uint8)
    rects, windows = [], []
    for d in range(designs):
        kind = WALLS[int(rng.integers(0, len(WALLS)))]
        colour = (_BRICK_COLOURS if kind in ("brick", "stone") else _PLASTER_COLOURS)[
            int(rng.integers(0, 5))
        ]
        if kind == "glass":
            colour = np.array([90, 120, 140], np.float32)
        style = {
            "frame": rng.uniform(30, 240, 3)
            if rng.random() < 0.4
            else np.full(3, rng.uniform(200, 250)),
            "door": rng.uniform(30, 150, 3),
            "sign": rng.uniform(20, 200, 3),
            "shop": bool(rng.random() < 0.5),
            "window": (rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.6)),
        }
        trio = []
        for k in range(3):
            i = d * 3 + k
            r, c = divmod(i, cols)
            img, wins = _tile(rng, tile_px, kind, colour, k == 0, style)
            atlas[r * tile_px : (r + 1) * tile_px, c * tw : (c + 1) * tw] = img
            windows += [
                (x0 + c * tw, y0 + r * tile_px, x1 + c * tw, y1 + r * tile_px)
                for x0, y0, x1, y1 in wins
            ]
            inset = 2.0  # keep bilinear filtering inside the tile
            # (u_left, v_top, u_right, v_bottom); v = image row / H (pyrender uploads rows as-is)
            trio.append(
                (
                    (c * tw + inset) / W,
                    (r * tile_px + inset) / H,
                    ((c + 1) * tw - inset) / W,
                    ((r + 1) * tile_px - inset) / H,
                )
            )
        rects.append(trio)
    return atlas, rects, np.array(windows, np.int32).reshape(-1, 4)


def lit_windows(rng, atlas, windows, fraction):
    """The atlas at night: RGBA, with `fraction` of the windows lit from inside (warm light
    through the curtains) and tagged emissive in alpha (see lighting.TAG_LAMP)."""
    out = np.dstack([atlas, np.full(atlas.shape[:2], 255, np.uint8)])
    for x0, y0, x1, y1 in windows[rng.random(len(windows)) < fraction]:
        inner = out[y0:y1, x0:x1, :3].astype(np.float32)
        warm = np.array([255, 205, 130], np.float32) * rng.uniform(0.75, 1.0)
        out[y0:y1, x0:x1, :3] = finish(0.35 * inner + 0.75 * warm)
        out[y0:y1, x0:x1, 3] = 102  # 0.4 * 255
    return out
