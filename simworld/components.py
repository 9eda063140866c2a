"""The meshes of the world's things, each added to a `geometry.MeshSet`: buildings, trees,
street furniture and parked cars (the streets themselves are `simworld.streets`). World frame:
north-east-down metres, the road at z = 0 and the raised blocks' tops at -h0 (the curb height).
Where a thing draws random numbers it draws them from the generator it is given, in a fixed
order.
"""

import numpy as np

from . import geometry as G
from .facades import BAY_M

STOREY = BAY_M[1]
CAR_COLOURS = (
    np.array(
        [
            [200, 200, 205],
            [30, 30, 35],
            [150, 20, 25],
            [30, 60, 140],
            [120, 125, 130],
            [235, 235, 230],
            [40, 90, 60],
            [180, 150, 60],
        ],
        np.float32,
    )
    / 255
)


def building(ms, b, rect, h0):
    """A box of storeys; every face a grid of atlas bays (ground floor tile below, upper tiles
    above, the two upper variants chosen per bay)."""
    rng = np.random.default_rng(b["seed"])
    c, s = np.cos(b["yaw"]), np.sin(b["yaw"])
    fx, fy = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    o = np.array([b["x"], b["y"], -h0])
    L, W, n = b["depth"], b["width"], b["storeys"]
    corner = lambda a, bb: o + a * L / 2 * fx + bb * W / 2 * fy
    faces = [
        ((1, -1), (1, 1), fx),
        ((1, 1), (-1, 1), fy),
        ((-1, 1), (-1, -1), -fx),
        ((-1, -1), (1, -1), -fy),
    ]
    for fi, ((a0, b0), (a1, b1), nrm) in enumerate(faces):
        p0, p1 = corner(a0, b0), corner(a1, b1)
        width = np.linalg.norm(p1 - p0)
        bays = max(1, int(round(width / BAY_M[0])))
        for r in range(n):
            for k in range(bays):
                q0 = p0 + (p1 - p0) * k / bays
                q1 = p0 + (p1 - p0) * (k + 1) / bays
                z0, z1 = -r * STOREY, -(r + 1) * STOREY
                tile = rect[0] if (r == 0 and fi == 0) else rect[1 + int(rng.integers(2))]
                u0, vt, u1, vb = tile
                G.quad(
                    ms,
                    "facade",
                    q0 + [0, 0, z0],
                    q1 + [0, 0, z0],
                    q1 + [0, 0, z1],
                    q0 + [0, 0, z1],
                    uv=[(u0, vb), (u1, vb), (u1, vt), (u0, vt)],
                    outward=nrm,
                )
    top = -n * STOREY
    G.quad(
        ms,
        "roof",
        corner(-1, -1) + [0, 0, top],
        corner(1, -1) + [0, 0, top],
        corner(1, 1) + [0, 0, top],
        corner(-1, 1) + [0, 0, top],
        outward=G.UP,
        uv=[(0, 0), (L / 5, 0), (L / 5, W / 5), (0, W / 5)],
    )


def tree(static, rng, p, kind, h0):
    """A trunk and its crown at p: a conifer's cones go into `static`; a deciduous tree's three
    leaf clumps are returned apart, [(u, MeshSet)], u in [0, 1) drawn per clump (the order in
    which clumps fall: seasons keep or drop each one)."""
    x, y = p
    trunk_h = rng.uniform(2.2, 3.5)
    G.trimesh_part(
        static,
        "bark",
        G.shape("cylinder", radius=0.16, height=trunk_h * 1.3, sections=5),
        G.translate(x, y, h0 + trunk_h * 0.65),
        uv_scale=1.0,
    )
    if kind == "conifer":
        for k in range(3):
            r = 1.8 - 0.45 * k
            G.trimesh_part(
                static,
                "foliage",
                G.shape("cone", radius=r, height=2.8, sections=7),
                G.translate(x, y, h0 + trunk_h * 0.6 + k * 1.5),
                colour=(0.25, 0.42, 0.25),
                uv_scale=2.0,
            )
        return []
    clumps = []
    for k in range(3):
        off = rng.normal(0, 0.6, 2)
        r = rng.uniform(1.2, 1.9)
        ms = G.MeshSet()
        G.trimesh_part(
            ms,
            "foliage",
            G.shape("icosphere", subdivisions=0, radius=1.0),
            G.translate(
                x + off[0], y + off[1], h0 + trunk_h + r * 0.7 + k * 0.5, scale=(r, r, r * 0.85)
            ),
            uv_scale=2.0,
        )
        clumps.append((rng.random(), ms))
    return clumps


def lamp(ms, p, out, h0):
    x, y = p
    G.trimesh_part(
        ms,
        "metal",
        G.shape("cylinder", radius=0.08, height=6.0, sections=6),
        G.translate(x, y, h0 + 3.0),
        colour=(0.25, 0.27, 0.28),
    )
    head = np.array([x, y]) + out[:2] * 1.2
    G.box(
        ms,
        "metal",
        (x + out[0] * 0.6, y + out[1] * 0.6, -h0 - 5.9),
        (1.3 if abs(out[0]) else 0.08, 0.08 if abs(out[0]) else 1.3, 0.08),
        colour=(0.25, 0.27, 0.28),
    )
    G.box(
        ms,
        "lamp",
        (head[0], head[1], -h0 - 5.75),
        (0.5, 0.5, 0.22),
        colour=(1.0, 0.95, 0.8),
        bottom=True,
    )
    return (head[0], head[1], -h0 - 5.7)


def sign(ms, rng, p, h0):
    x, y = p
    G.trimesh_part(
        ms,
        "metal",
        G.shape("cylinder", radius=0.04, height=2.6, sections=6),
        G.translate(x, y, h0 + 1.3),
        colour=(0.6, 0.6, 0.6),
    )
    colour = [(0.8, 0.1, 0.1), (0.1, 0.2, 0.7), (0.95, 0.95, 0.95), (0.95, 0.75, 0.1)][
        int(rng.integers(4))
    ]
    G.box(
        ms,
        "paint",
        (x, y, -h0 - 2.1),
        (0.05, 0.6, 0.6),
        yaw=float(rng.uniform(0, np.pi)),
        colour=colour,
    )


def bench(ms, p, along, h0):
    yaw = float(np.arctan2(along[1], along[0]))
    G.box(
        ms, "metal", (p[0], p[1], -h0 - 0.42), (1.8, 0.45, 0.06), yaw=yaw, colour=(0.45, 0.3, 0.18)
    )
    G.box(ms, "metal", (p[0], p[1], -h0), (1.6, 0.4, 0.42), yaw=yaw, colour=(0.15, 0.15, 0.15))


def litter_bin(ms, p, h0):
    G.trimesh_part(
        ms,
        "metal",
        G.shape("cylinder", radius=0.28, height=0.9, sections=8),
        G.translate(p[0], p[1], h0 + 0.45),
        colour=(0.1, 0.25, 0.12),
    )


def traffic_light(ms, p, h0):
    x, y = p
    G.trimesh_part(
        ms,
        "metal",
        G.shape("cylinder", radius=0.07, height=3.4, sections=6),
        G.translate(x, y, h0 + 1.7),
        colour=(0.12, 0.12, 0.12),
    )
    G.box(ms, "metal", (x, y, -h0 - 2.4), (0.35, 0.35, 1.0), colour=(0.1, 0.1, 0.1))
    for k, col in enumerate([(1, 0.1, 0.1), (1, 0.7, 0.1), (0.1, 1, 0.3)]):
        G.box(ms, "lamp", (x, y, -h0 - 3.1 + k * 0.3), (0.4, 0.4, 0.2), colour=col)


def bus_stop(ms, p, hd, h0):
    x, y = p
    G.box(ms, "metal", (x, y, -h0 - 2.4), (3.5, 1.5, 0.1), yaw=hd, colour=(0.3, 0.3, 0.32))
    back = np.array([x, y]) - np.array([np.sin(hd), -np.cos(hd)]) * 0.7
    G.box(
        ms,
        "glass",
        (back[0], back[1], -h0 - 0.2),
        (3.4, 0.04, 2.2),
        yaw=hd,
        colour=(0.45, 0.55, 0.6),
    )
    G.box(
        ms, "paint", (x, y, -h0 - 1.8), (0.04, 0.9, 0.9), yaw=hd + np.pi / 2, colour=(0.9, 0.8, 0.1)
    )


def car(ms, x, y, yaw, colour):
    """A parked car: body, cabin (windows), four wheels. Base on the road (z = 0)."""
    G.box(ms, "car", (x, y, -0.3), (4.3, 1.8, 0.75), yaw=yaw, colour=colour)
    G.box(
        ms,
        "glass",
        (x - 0.2 * np.cos(yaw), y - 0.2 * np.sin(yaw), -1.05),
        (2.3, 1.62, 0.55),
        yaw=yaw,
        colour=(0.15, 0.18, 0.22),
    )
    c, s = np.cos(yaw), np.sin(yaw)
    for a in (-1.35, 1.35):  # wheels as boxes: a car is 40 triangles, not 400
        for b in (-0.8, 0.8):
            G.box(
                ms,
                "metal",
                (x + a * c - b * s, y + a * s + b * c, 0.0),
                (0.64, 0.22, 0.64),
                yaw=yaw,
                colour=(0.05, 0.05, 0.05),
            )
