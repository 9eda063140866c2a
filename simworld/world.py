"""The permanent world of one recipe: streets, blocks, buildings, vegetation, furniture, parked
cars; built with trimesh into per-material buffers (`geometry.MeshSet`).

Everything is drawn from `numpy.random.default_rng(recipe.seed)` in a fixed order, so one seed
gives one world whatever the condition. What a condition may change (a car that moved, a
building replaced, leaves that fell) is kept as separate keyed parts; `compose` merges the
parts a condition keeps.
"""

import dataclasses

import numpy as np

from . import geometry as G
from . import textures as T
from .route import Route, left_of

STOREY = T.BAY_M[1]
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


@dataclasses.dataclass
class Part:
    key: str  # "static", "car:<slot>", "building:<i>", "leaves:<tree>:<clump>"
    meshes: G.MeshSet


@dataclasses.dataclass
class World:
    recipe: object
    route_corners: np.ndarray  # (n, 2) north, east of the route's grid nodes
    parts: list  # Part
    textures: dict  # material -> HxWx3 uint8 (absent: untextured)
    lamps: np.ndarray  # (n, 3) lamp head positions (NED)
    car_slots: list  # (x, y, yaw) parking places; parked ones are parts "car:<i>"
    buildings: list  # dict(x, y, yaw, width, depth, height, design) per "building:<i>"
    trees: list  # dict(x, y, kind) per tree
    road_half_width: float
    extent: tuple  # (xmin, xmax, ymin, ymax) of the built area
    facade_rects: list  # atlas uv rects per facade design (textures.facade_atlas)
    facade_windows: np.ndarray  # window rectangles in the atlas (lit at night)

    def route(self, offset=0.0):
        """The drive's path: the left lane's centre plus `offset` metres to the left."""
        r = self.recipe.roads
        return Route(self.route_corners, r.lane_width / 2 + offset, r.turn_radius)


def build(recipe):
    rng = np.random.default_rng(recipe.seed)
    rr, rb = recipe.roads, recipe.buildings
    nx, ny = rr.blocks
    bx, by = rr.block_size
    R = rr.lane_width + rr.parking_width  # half width of a street
    S = rr.sidewalk_width
    h0 = rr.curb_height
    ring = max(rb.depth[1] + S + rb.setback[1] + 4.0, 24.0)  # outer blocks round the grid

    textures = {
        "asphalt": T.asphalt(rng),
        "paving": T.paving(rng),
        "concrete": T.concrete(rng),
        "grass": T.grass(rng),
        "bark": T.bark(rng),
        "foliage": T.foliage(rng),
        "roof": T.roof(rng),
    }
    atlas, rects, windows = T.facade_atlas(rng, rb.facade_designs, rb.tile_px)
    textures["facade"] = atlas

    static = G.MeshSet()
    parts = []
    xs = [i * bx for i in range(nx + 1)]
    ys = [j * by for j in range(ny + 1)]
    ext = (-ring - R, nx * bx + ring + R, -ring - R, ny * by + ring + R)
    # the road: one asphalt plane under everything (blocks stand on it)
    x0, x1, y0, y1 = ext
    G.quad(
        static,
        "asphalt",
        (x0, y0, 0),
        (x1, y0, 0),
        (x1, y1, 0),
        (x0, y1, 0),
        uv=np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]) / T.ASPHALT_TILE_M,
        outward=G.UP,
    )

    # blocks: every grid cell, plus four outer blocks round the grid that close its streets
    X, Y = nx * bx, ny * by
    blocks = [
        (
            xs[i] + R,
            xs[i + 1] - R,
            ys[j] + R,
            ys[j + 1] - R,
            dict(n=False, s=False, e=False, w=False),
        )
        for i in range(nx)
        for j in range(ny)
    ]
    blocks += [
        (X + R, X + ring, -ring, Y + ring, dict(n=True, s=False, e=True, w=True)),
        (-ring, -R, -ring, Y + ring, dict(n=False, s=True, e=True, w=True)),
        (-R, X + R, -ring, -R, dict(n=True, s=True, e=False, w=True)),
        (-R, X + R, Y + R, Y + ring, dict(n=True, s=True, e=True, w=False)),
    ]  # outer: sides facing away

    buildings, trees, lamps, slots = [], [], [], []
    prev_design = 0
    for ax0, ax1, ay0, ay1, outer in blocks:
        cx, cy = (ax0 + ax1) / 2, (ay0 + ay1) / 2
        # raised block: paving top, concrete curb faces; grass inside the sidewalk ring
        G.box(static, "concrete", (cx, cy, 0), (ax1 - ax0, ay1 - ay0, h0), top=False, tile=2.0)
        G.quad(
            static,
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
        gx0, gx1, gy0, gy1 = ax0 + S, ax1 - S, ay0 + S, ay1 - S
        if gx1 > gx0 and gy1 > gy0:
            G.quad(
                static,
                "grass",
                (gx0, gy0, -h0 - 0.01),
                (gx1, gy0, -h0 - 0.01),
                (gx1, gy1, -h0 - 0.01),
                (gx0, gy1, -h0 - 0.01),
                uv=[(gx0 / 3, gy0 / 3), (gx1 / 3, gy0 / 3), (gx1 / 3, gy1 / 3), (gx0 / 3, gy1 / 3)],
                outward=G.UP,
            )
        # each side: (start, end, inward normal) along the curb, counter-clockwise
        sides = {
            "s": (np.array([ax0, ay0]), np.array([ax0, ay1]), np.array([1.0, 0.0])),
            "n": (np.array([ax1, ay1]), np.array([ax1, ay0]), np.array([-1.0, 0.0])),
            "w": (np.array([ax1, ay0]), np.array([ax0, ay0]), np.array([0.0, 1.0])),
            "e": (np.array([ax0, ay1]), np.array([ax1, ay1]), np.array([0.0, -1.0])),
        }
        for name, (a, b, inward) in sides.items():
            if outer[name]:
                continue
            L = np.linalg.norm(b - a)
            along = (b - a) / L
            short = name in ("w", "e")
            margin = (S + rb.depth[1] + rb.setback[1]) if short else S
            # buildings
            t = margin
            while t < L - margin - rb.width[0]:
                w = min(rng.uniform(*rb.width), L - margin - t)
                if rng.random() < rb.gap_probability:
                    t += rng.uniform(3.0, 8.0)
                    continue
                d = rng.uniform(*rb.depth)
                sb = rng.uniform(*rb.setback)
                n = int(rng.integers(rb.storeys[0], rb.storeys[1] + 1))
                design = (
                    prev_design
                    if rng.random() < rb.repeat_probability
                    else int(rng.integers(0, rb.facade_designs))
                )
                prev_design = design
                front = a + along * (t + w / 2) + inward * (S + sb)
                centre = front + inward * d / 2
                yaw = float(
                    np.arctan2(-inward[1], -inward[0])
                )  # building x axis points out to the street
                buildings.append(
                    dict(
                        x=centre[0],
                        y=centre[1],
                        yaw=yaw,
                        width=w,
                        depth=d,
                        height=n * STOREY + h0,
                        storeys=n,
                        design=design,
                        seed=int(rng.integers(1 << 31)),
                    )
                )
                if rng.random() < recipe.vegetation.hedge_probability and sb > 1.2:
                    hp = front - inward * 0.5
                    G.box(
                        static,
                        "foliage",
                        (hp[0], hp[1], -h0),
                        (0.7, w * 0.8, rng.uniform(0.8, 1.4)),
                        yaw=yaw,
                        colour=(0.35, 0.55, 0.25),
                        tile=1.5,
                    )
                t += w
            # street furniture on the sidewalk, beside the curb
            curb = lambda s, off: a + along * s + inward * off
            s_lamp = rng.uniform(4, recipe.furniture.lamp_spacing)
            for s in np.arange(s_lamp, L - 4, recipe.furniture.lamp_spacing):
                p = curb(s, 0.5)
                lamps.append(_lamp(static, p, -inward, h0))
                if rng.random() < recipe.furniture.sign_probability:
                    _sign(static, rng, curb(s + 2.0, 0.4), h0)
            for s in np.arange(rng.uniform(6, 12), L - 6, recipe.vegetation.tree_spacing):
                s = s + rng.uniform(-2, 2)
                p = curb(s, 1.2)
                kind = (
                    "conifer" if rng.random() < recipe.vegetation.conifer_fraction else "deciduous"
                )
                trees.append(dict(x=p[0], y=p[1], kind=kind))
                _tree(static, parts, rng, p, kind, h0, len(trees) - 1)
                if rng.random() < recipe.furniture.bench_probability:
                    _bench(static, curb(s + 3.0, 1.5), along, h0)
                if rng.random() < recipe.furniture.bin_probability:
                    _bin(static, curb(s - 2.5, 0.6), h0)
            # parking slots in the street's outer lane, clear of the corners
            for s in np.arange(8.0, L - 8.0, recipe.cars.slot_length):
                p = a + along * (s + recipe.cars.slot_length / 2) - inward * (rr.parking_width / 2)
                slots.append((float(p[0]), float(p[1]), float(np.arctan2(along[1], along[0]))))

    for i, b in enumerate(buildings):
        ms = G.MeshSet()
        _building(ms, b, rects[b["design"]], h0)
        parts.append(Part(f"building:{i}", ms))

    for i, (x, y, yaw) in enumerate(slots):
        if rng.random() < recipe.cars.parked_density:
            ms = G.MeshSet()
            car(ms, x, y, yaw, CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))])
            parts.append(Part(f"car:{i}", ms))

    _markings(static, rng, rr, xs, ys, R)
    corners = np.array([(xs[a], ys[b]) for a, b in rr.route], np.float64)
    # traffic lights and bus stops where the route passes
    for xc, yc in corners:
        for sx, sy in ((1, 1), (-1, -1)):
            _traffic_light(static, (xc + sx * (R + 0.6), yc + sy * (R + 0.6)), h0)
    for k in range(recipe.furniture.bus_stops):
        a, b = corners[k % len(corners)], corners[(k + 1) % len(corners)]
        mid = (a + b) / 2 + rng.uniform(-0.2, 0.2) * (b - a)
        hd = np.arctan2(*(b - a)[::-1])
        p = mid + left_of(hd) * (R + 1.6)
        _bus_stop(static, p, hd, h0)
    parts.insert(0, Part("static", static))
    return World(
        recipe,
        corners,
        parts,
        textures,
        np.array(lamps),
        slots,
        buildings,
        trees,
        R,
        ext,
        rects,
        windows,
    )


# ---- components ------------------------------------------------------------------------------


def _building(ms, b, rect, h0):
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
        bays = max(1, int(round(width / T.BAY_M[0])))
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


def _tree(static, parts, rng, p, kind, h0, idx):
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
        return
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
        parts.append(Part(f"leaves:{idx}:{k}:{rng.random():.4f}", ms))


def _lamp(ms, p, out, h0):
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


def _sign(ms, rng, p, h0):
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


def _bench(ms, p, along, h0):
    yaw = float(np.arctan2(along[1], along[0]))
    G.box(
        ms, "metal", (p[0], p[1], -h0 - 0.42), (1.8, 0.45, 0.06), yaw=yaw, colour=(0.45, 0.3, 0.18)
    )
    G.box(ms, "metal", (p[0], p[1], -h0), (1.6, 0.4, 0.42), yaw=yaw, colour=(0.15, 0.15, 0.15))


def _bin(ms, p, h0):
    G.trimesh_part(
        ms,
        "metal",
        G.shape("cylinder", radius=0.28, height=0.9, sections=8),
        G.translate(p[0], p[1], h0 + 0.45),
        colour=(0.1, 0.25, 0.12),
    )


def _traffic_light(ms, p, h0):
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


def _bus_stop(ms, p, hd, h0):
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


def _markings(ms, rng, rr, xs, ys, R):
    """Centre dashes, parking-lane lines, stop lines and some zebra crossings on every street."""
    white = (0.92, 0.92, 0.9)
    z = -0.012

    def strip(p, q, w):
        d = (q - p) / np.linalg.norm(q - p)
        n = np.array([-d[1], d[0]]) * w / 2
        G.quad(
            ms,
            "paint",
            (*(p + n), z),
            (*(q + n), z),
            (*(q - n), z),
            (*(p - n), z),
            white,
            outward=G.UP,
        )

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
            strip(a + d * s, a + d * min(s + 3.0, L - R - 3), 0.12)
        for side in (-1, 1):
            strip(
                a + d * (R + 1) + n * side * rr.lane_width,
                b - d * (R + 1) + n * side * rr.lane_width,
                0.1,
            )
        # stop lines across the incoming (left-hand) lane at each end
        for e, v in ((a + d * (R + 1.5), -d), (b - d * (R + 1.5), d)):
            strip(e, e + np.array([v[1], -v[0]]) * rr.lane_width, 0.35)
        for e, dd in ((a, d), (b, -d)):
            if rng.random() < rr.zebra_probability:
                for k in np.arange(-R + 0.5, R - 0.4, 1.0):
                    p = e + dd * (R + 3.5) + np.array([-dd[1], dd[0]]) * k
                    strip(p, p + dd * 2.5, 0.5)
