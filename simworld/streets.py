"""The streets of a world, added to a `geometry.MeshSet`: the asphalt under everything, the
raised blocks between the streets (concrete curbs, paving, grass) and the road markings. World
frame: north-east-down metres, the road at z = 0 and the blocks' tops at -h0 (the curb
height)."""

import numpy as np

from . import geometry as G
from .textures import ASPHALT_TILE_M


def road(ms, extent):
    """One asphalt plane over `extent` (x0, x1, y0, y1), under everything: the blocks stand
    on it."""
    x0, x1, y0, y1 = extent
    G.quad(
        ms,
        "asphalt",
        (x0, y0, 0),
        (x1, y0, 0),
        (x1, y1, 0),
        (x0, y1, 0),
        uv=np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]) / ASPHALT_TILE_M,
        outward=G.UP,
    )


def block(ms, ax0, ax1, ay0, ay1, h0, sidewalk):
    """A raised block: paving on top, concrete curb faces, grass inside the sidewalk ring."""
    cx, cy = (ax0 + ax1) / 2, (ay0 + ay1) / 2
    G.box(ms, "concrete", (cx, cy, 0), (ax1 - ax0, ay1 - ay0, h0), top=False, tile=2.0)
    G.quad(
        ms,
        "paving",
        (ax0, ay0, -h0),
        (ax1, ay0, -h0),
        (ax1, ay1, -h0),
        (ax0, ay1, -h0),
        uv=[
            (ax0 / 2.4, ay0 / 2.4),
            (ax1 / 2.4, ay0 / 2.4),
            (ax1 / 2.4, ay1 / 2.4),
            (ax0 / 2.4, ay1 / 2.4),
        ],
        outward=G.UP,
    )
    S = sidewalk
    gx0, gx1, gy0, gy1 = ax0 + S, ax1 - S, ay0 + S, ay1 - S
    if gx1 > gx0 and gy1 > gy0:
        G.quad(
            ms,
            "grass",
            (gx0, gy0, -h0 - 0.01),
            (gx1, gy0, -h0 - 0.01),
            (gx1, gy1, -h0 - 0.01),
            (gx0, gy1, -h0 - 0.01),
            uv=[(gx0 / 3, gy0 / 3), (gx1 / 3, gy0 / 3), (gx1 / 3, gy1 / 3), (gx0 / 3, gy1 / 3)],
            outward=G.UP,
        )


def markings(ms, rng, rr, xs, ys, R):
    """Centre dashes, parking-lane lines, stop lines and some zebra crossings on every street
    of the grid (lines xs, ys; half width R); draws a zebra's coin flip per street end."""
    streets = [
        (np.array([xs[i], ys[j]]), np.array([xs[i + 1], ys[j]]))
        for i in range(len(xs) - 1)
        for j in range(len(ys))
    ]
    streets += [
        (np.array([xs[i], ys[j]]), np.array([xs[i], ys[j + 1]]))
        for i in range(len(xs))
        for j in range(len(ys) - 1)
    ]
    for a, b in streets:
        L = np.linalg.norm(b - a)
        d = (b - a) / L
        n = np.array([-d[1], d[0]])
        for s in np.arange(R + 3, L - R - 3, 9.0):
            _strip(ms, a + d * s, a + d * min(s + 3.0, L - R - 3), 0.12)
        for side in (-1, 1):
            _strip(
                ms,
                a + d * (R + 1) + n * side * rr.lane_width,
                b - d * (R + 1) + n * side * rr.lane_width,
                0.1,
            )
        # stop lines across the incoming (left-hand) lane at each end
        for e, v in ((a + d * (R + 1.5), -d), (b - d * (R + 1.5), d)):
            _strip(ms, e, e + np.array([v[1], -v[0]]) * rr.lane_width, 0.35)
        for e, dd in ((a, d), (b, -d)):
            if rng.random() < rr.zebra_probability:
                for k in np.arange(-R + 0.5, R - 0.4, 1.0):
                    p = e + dd * (R + 3.5) + np.array([-dd[1], dd[0]]) * k
                    _strip(ms, p, p + dd * 2.5, 0.5)


def _strip(ms, p, q, w):
    """A painted line `w` metres wide from p to q, just above the road."""
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]]) * w / 2
    z = -0.012
    G.quad(
        ms,
        "paint",
        (*(p + n), z),
        (*(q + n), z),
        (*(q - n), z),
        (*(p - n), z),
        (0.92, 0.92, 0.9),
        outward=G.UP,
    )
