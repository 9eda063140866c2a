"""The permanent world of one recipe: streets, blocks, buildings, vegetation, furniture, parked
cars; built with trimesh into per-material buffers (`geometry.MeshSet`), the streets made by
`simworld.streets` and the things on them by `simworld.components`.

Everything is drawn from `numpy.random.default_rng(recipe.seed)` in a fixed order (textures,
then block by block and side by side: buildings, lamps, trees, parking slots; then parked cars,
markings, bus stops), so one seed gives one world whatever the condition. What a condition may
change (a car that moved, a building replaced, leaves that fell) is kept as separate keyed
parts; `scene.compose` merges the parts a condition keeps.
"""

import dataclasses
from typing import NamedTuple

import numpy as np

from . import components as P
from . import facades as F
from . import geometry as G
from . import streets
from . import textures as T
from .route import Route, left_of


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
    facade_rects: list  # atlas uv rects per facade design (facades.facade_atlas)
    facade_windows: np.ndarray  # window rectangles in the atlas (lit at night)

    def route(self, offset=0.0):
        """The drive's path: the left lane's centre plus `offset` metres to the left."""
        r = self.recipe.roads
        return Route(self.route_corners, r.lane_width / 2 + offset, r.turn_radius)


def build(recipe):
    """The World of `recipe`: its steps in the order they draw random numbers."""
    b = _Builder(recipe)
    textures, rects, windows = _textures(b.rng, recipe.buildings)
    streets.road(b.static, b.extent)
    for block in b.blocks():
        b.block(*block)
    b.building_parts(rects)
    b.parked_cars()
    streets.markings(b.static, b.rng, recipe.roads, b.xs, b.ys, b.R)
    corners = np.array([(b.xs[i], b.ys[j]) for i, j in recipe.roads.route], np.float64)
    b.traffic_lights(corners)
    b.bus_stops(corners)
    return World(
        recipe,
        corners,
        [Part("static", b.static)] + b.parts,
        textures,
        np.array(b.lamps),
        b.slots,
        b.buildings,
        b.trees,
        b.R,
        b.extent,
        rects,
        windows,
    )


def _textures(rng, rb):
    """(material -> texture, facade tile rects, facade windows), the first draws of a world."""
    textures = {
        "asphalt": T.asphalt(rng),
        "paving": T.paving(rng),
        "concrete": T.concrete(rng),
        "grass": T.grass(rng),
        "bark": T.bark(rng),
        "foliage": T.foliage(rng),
        "roof": T.roof(rng),
    }
    atlas, rects, windows = F.facade_atlas(rng, rb.facade_designs, rb.tile_px)
    textures["facade"] = atlas
    return textures, rects, windows


class _Side(NamedTuple):
    """One side of a block along its curb: from `a`, `along` for `length` metres, `inward`
    pointing into the block."""

    a: np.ndarray
    along: np.ndarray
    inward: np.ndarray
    length: float

    def at(self, s, off):
        """The point `s` metres along the curb and `off` metres into the block."""
        return self.a + self.along * s + self.inward * off


class _Builder:
    """One build: the random generator (drawn from in a fixed order), the static meshes, and
    the buildings, trees, lamps, parking slots and separate parts placed so far."""

    def __init__(self, recipe):
        self.recipe = recipe
        self.rng = np.random.default_rng(recipe.seed)
        rr, rb = recipe.roads, recipe.buildings
        nx, ny = rr.blocks
        bx, by = rr.block_size
        self.R = rr.lane_width + rr.parking_width  # half width of a street
        self.S = rr.sidewalk_width
        self.h0 = rr.curb_height
        self.ring = max(rb.depth[1] + self.S + rb.setback[1] + 4.0, 24.0)  # outer blocks
        self.xs = [i * bx for i in range(nx + 1)]
        self.ys = [j * by for j in range(ny + 1)]
        R, ring = self.R, self.ring
        self.extent = (-ring - R, nx * bx + ring + R, -ring - R, ny * by + ring + R)
        self.static = G.MeshSet()
        self.parts = []
        self.buildings, self.trees, self.lamps, self.slots = [], [], [], []
        self.prev_design = 0

    def blocks(self):
        """(x0, x1, y0, y1, outer sides) of every grid cell, plus four outer blocks round the
        grid that close its streets (their sides facing away are outer: left empty)."""
        nx, ny = self.recipe.roads.blocks
        xs, ys, R, ring = self.xs, self.ys, self.R, self.ring
        X, Y = xs[-1], ys[-1]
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
        return blocks + [
            (X + R, X + ring, -ring, Y + ring, dict(n=True, s=False, e=True, w=True)),
            (-ring, -R, -ring, Y + ring, dict(n=False, s=True, e=True, w=True)),
            (-R, X + R, -ring, -R, dict(n=True, s=True, e=False, w=True)),
            (-R, X + R, Y + R, Y + ring, dict(n=True, s=True, e=True, w=False)),
        ]

    def block(self, ax0, ax1, ay0, ay1, outer):
        """A raised block and, along each of its inner sides, buildings, furniture, trees and
        parking slots."""
        streets.block(self.static, ax0, ax1, ay0, ay1, self.h0, self.S)
        rb = self.recipe.buildings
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
            side = _Side(a, (b - a) / L, inward, L)
            short = name in ("w", "e")
            self._buildings_along(side, (self.S + rb.depth[1] + rb.setback[1]) if short else self.S)
            self._lamps_along(side)
            self._trees_along(side)
            self._slots_along(side)

    def _buildings_along(self, side, margin):
        """A row of buildings set back from the sidewalk, with gaps, some with a hedge."""
        rb, rng, L = self.recipe.buildings, self.rng, side.length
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
                self.prev_design
                if rng.random() < rb.repeat_probability
                else int(rng.integers(0, rb.facade_designs))
            )
            self.prev_design = design
            front = side.at(t + w / 2, self.S + sb)
            centre = front + side.inward * d / 2
            # the building's x axis points out to the street
            yaw = float(np.arctan2(-side.inward[1], -side.inward[0]))
            self.buildings.append(
                dict(
                    x=centre[0],
                    y=centre[1],
                    yaw=yaw,
                    width=w,
                    depth=d,
                    height=n * P.STOREY + self.h0,
                    storeys=n,
                    design=design,
                    seed=int(rng.integers(1 << 31)),
                )
            )
            if rng.random() < self.recipe.vegetation.hedge_probability and sb > 1.2:
                hp = front - side.inward * 0.5
                G.box(
                    self.static,
                    "foliage",
                    (hp[0], hp[1], -self.h0),
                    (0.7, w * 0.8, rng.uniform(0.8, 1.4)),
                    yaw=yaw,
                    colour=(0.35, 0.55, 0.25),
                    tile=1.5,
                )
            t += w

    def _lamps_along(self, side):
        """Street lamps on the sidewalk beside the curb, some with a sign."""
        rf, rng = self.recipe.furniture, self.rng
        s_lamp = rng.uniform(4, rf.lamp_spacing)
        for s in np.arange(s_lamp, side.length - 4, rf.lamp_spacing):
            self.lamps.append(P.lamp(self.static, side.at(s, 0.5), -side.inward, self.h0))
            if rng.random() < rf.sign_probability:
                P.sign(self.static, rng, side.at(s + 2.0, 0.4), self.h0)

    def _trees_along(self, side):
        """Trees beside the curb, some with a bench or a bin beside; a deciduous tree's leaf
        clumps are parts of their own ("leaves:<tree>:<clump>:<u>")."""
        rv, rf, rng = self.recipe.vegetation, self.recipe.furniture, self.rng
        for s in np.arange(rng.uniform(6, 12), side.length - 6, rv.tree_spacing):
            s = s + rng.uniform(-2, 2)
            p = side.at(s, 1.2)
            kind = "conifer" if rng.random() < rv.conifer_fraction else "deciduous"
            self.trees.append(dict(x=p[0], y=p[1], kind=kind))
            idx = len(self.trees) - 1
            for k, (u, ms) in enumerate(P.tree(self.static, rng, p, kind, self.h0)):
                self.parts.append(Part(f"leaves:{idx}:{k}:{u:.4f}", ms))
            if rng.random() < rf.bench_probability:
                P.bench(self.static, side.at(s + 3.0, 1.5), side.along, self.h0)
            if rng.random() < rf.bin_probability:
                P.litter_bin(self.static, side.at(s - 2.5, 0.6), self.h0)

    def _slots_along(self, side):
        """Parking slots in the street's outer lane, clear of the corners."""
        rc, a, along = self.recipe.cars, side.a, side.along
        for s in np.arange(8.0, side.length - 8.0, rc.slot_length):
            p = (
                a
                + along * (s + rc.slot_length / 2)
                - side.inward * (self.recipe.roads.parking_width / 2)
            )
            self.slots.append((float(p[0]), float(p[1]), float(np.arctan2(along[1], along[0]))))

    def building_parts(self, rects):
        for i, b in enumerate(self.buildings):
            ms = G.MeshSet()
            P.building(ms, b, rects[b["design"]], self.h0)
            self.parts.append(Part(f"building:{i}", ms))

    def parked_cars(self):
        rng = self.rng
        for i, (x, y, yaw) in enumerate(self.slots):
            if rng.random() < self.recipe.cars.parked_density:
                ms = G.MeshSet()
                P.car(ms, x, y, yaw, P.CAR_COLOURS[int(rng.integers(len(P.CAR_COLOURS)))])
                self.parts.append(Part(f"car:{i}", ms))

    def traffic_lights(self, corners):
        """A pair at every corner of the route."""
        R = self.R
        for xc, yc in corners:
            for sx, sy in ((1, 1), (-1, -1)):
                P.traffic_light(self.static, (xc + sx * (R + 0.6), yc + sy * (R + 0.6)), self.h0)

    def bus_stops(self, corners):
        """Bus stops beside the route, about half way along its streets."""
        for k in range(self.recipe.furniture.bus_stops):
            a, b = corners[k % len(corners)], corners[(k + 1) % len(corners)]
            mid = (a + b) / 2 + self.rng.uniform(-0.2, 0.2) * (b - a)
            hd = np.arctan2(*(b - a)[::-1])
            p = mid + left_of(hd) * (self.R + 1.6)
            P.bus_stop(self.static, p, hd, self.h0)
