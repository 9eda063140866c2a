"""What one condition makes of the world: the parts it keeps, removes and adds, and its surface
textures (snow, wet asphalt, fallen leaves). No OpenGL here.

The permanent world is `world.parts`; a condition may remove some (leaves in winter, a car
that drove off, a building replaced) and add its own (roadworks, scaffolding, cars parked
elsewhere). Anything removed or added is transient: the renderer masks it by comparing depth
with the permanent world.
"""

import zlib

import cv2
import numpy as np

from . import geometry as G
from . import textures as T
from .components import CAR_COLOURS, building, car
from .facades import lit_windows

# foliage colour by season: (young, old) tints, a clump's random u picks between them
LEAF_COLOURS = {
    "spring": ((0.55, 0.80, 0.35), (0.40, 0.65, 0.28)),
    "summer": ((0.30, 0.52, 0.20), (0.22, 0.42, 0.16)),
    "autumn": ((0.85, 0.45, 0.10), (0.70, 0.22, 0.08)),
    "winter": ((0.35, 0.30, 0.22), (0.35, 0.30, 0.22)),
}
LEAVES_KEPT = {"spring": 0.9, "summer": 1.0, "autumn": 0.6, "winter": 0.0}


def condition_rng(world, condition, seed, salt=""):
    """Randomness of one traversal: from the world's seed, the traversal seed and the condition."""
    return np.random.default_rng(
        [world.recipe.seed, int(seed), zlib.crc32((condition.name + salt).encode())]
    )


def compose(world, condition, seed):
    """(common, base_only, added): MeshSets of what is in both the permanent world and this
    condition, of what only the permanent world has, and of what only this condition has."""
    rng = condition_rng(world, condition, seed, "structure")
    common, base_only, added = G.MeshSet(), G.MeshSet(), G.MeshSet()
    st = condition.structural
    present = {int(p.key.split(":")[1]) for p in world.parts if p.key.startswith("car:")}
    flip = {i for i in range(len(world.car_slots)) if rng.random() < st.moved_cars}
    near = _route_near(world)
    roadworks = _roadworks(world, rng, st.roadworks, added, near)
    flip -= roadworks["slots"]
    removed_cars = (flip & present) | (roadworks["slots"] & present)
    for i in sorted(flip - present):
        x, y, yaw = world.car_slots[i]
        car(
            added,
            x,
            y,
            yaw + (np.pi if rng.random() < 0.3 else 0.0),
            CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))],
        )
    candidates = [i for i, b in enumerate(world.buildings) if near(b["x"], b["y"], 30.0)]
    rng.shuffle(candidates)
    replaced = set(candidates[: st.replaced_buildings])
    for i in replaced:
        b = dict(world.buildings[i])
        b.update(
            storeys=max(1, b["storeys"] + int(rng.choice([-2, -1, 2, 3]))),
            design=int(rng.integers(world.recipe.buildings.facade_designs)),
            seed=int(rng.integers(1 << 31)),
        )
        b["depth"] *= rng.uniform(0.7, 1.0)
        building(added, b, world.facade_rects[b["design"]], world.recipe.roads.curb_height)
    for i in candidates[st.replaced_buildings : st.replaced_buildings + st.scaffolding]:
        _scaffold(added, world.buildings[i], world.recipe.roads.curb_height)
    kept_leaves = LEAVES_KEPT[condition.season]
    lo, hi = (np.array(c) for c in LEAF_COLOURS[condition.season])
    for part in world.parts:
        kind, _, rest = part.key.partition(":")
        gone = (kind == "car" and int(rest) in removed_cars) or (
            kind == "building" and int(rest) in replaced
        )
        if kind == "leaves":
            u = float(rest.split(":")[-1])
            gone = u >= kept_leaves  # the same clumps fall first in every autumn traversal
            part = _recoloured(part.meshes, lo + (hi - lo) * ((u * 7.31) % 1.0))
        else:
            part = part.meshes
        (base_only if gone else common).extend(part)
    return common, base_only, added


def _recoloured(ms, rgb):
    out = G.MeshSet()
    for mat, buf in ms.items():
        for pos, nrm, uv, col, tri in buf.chunks:
            c = np.empty_like(col)
            c[:, :3], c[:, 3] = rgb, 1.0
            out[mat].add(pos, nrm, uv, c, tri)
    return out


def _route_near(world):
    route = world.route()

    def near(x, y, dist):
        return bool(np.min(np.hypot(route.xy[::8, 0] - x, route.xy[::8, 1] - y)) < dist)

    return near


def _roadworks(world, rng, count, ms, near):
    """Barriers, cones and a fenced pit in the parking lane beside the route; returns the
    parking slots they occupy."""
    slots = set()
    cands = [i for i, (x, y, _) in enumerate(world.car_slots) if near(x, y, 6.0)]
    rng.shuffle(cands)
    for i in cands[:count]:
        x, y, yaw = world.car_slots[i]
        c, s = np.cos(yaw), np.sin(yaw)
        G.box(
            ms, "concrete", (x, y, -0.01), (5.0, 1.8, 0.4), yaw=yaw, colour=(0.55, 0.45, 0.35)
        )  # spoil heap
        for a in (-1, 1):
            for b in (-1, 1):
                px, py = x + a * 2.8 * c - b * 1.1 * s, y + a * 2.8 * s + b * 1.1 * c
                G.trimesh_part(
                    ms,
                    "paint",
                    G.shape("cone", radius=0.18, height=0.7, sections=8),
                    G.translate(px, py, 0.0),
                    colour=(1.0, 0.45, 0.05),
                )
            bx, by = x + a * 2.9 * c, y + a * 2.9 * s
            G.box(ms, "paint", (bx, by, -0.6), (0.08, 2.2, 0.35), yaw=yaw, colour=(0.95, 0.1, 0.1))
        for b in (-1, 1):
            G.box(
                ms,
                "paint",
                (x - b * 1.15 * s, y + b * 1.15 * c, -0.6),
                (5.6, 0.08, 0.35),
                yaw=yaw,
                colour=(0.95, 0.95, 0.95),
            )
        slots |= {j for j, (u, v, _) in enumerate(world.car_slots) if np.hypot(u - x, v - y) < 7.0}
    return {"slots": slots}


def _scaffold(ms, b, h0):
    """Poles and planks in front of a building's street face, and a sheet over part of it."""
    c, s = np.cos(b["yaw"]), np.sin(b["yaw"])
    fx, fy = np.array([c, s]), np.array([-s, c])
    front = np.array([b["x"], b["y"]]) + fx * (b["depth"] / 2 + 1.0)
    H = b["height"] + 1.0
    for k in np.arange(-b["width"] / 2, b["width"] / 2 + 0.1, 2.5):
        for off in (0.0, 0.9):
            p = front + fy * k + fx * off
            G.trimesh_part(
                ms,
                "metal",
                G.shape("cylinder", radius=0.04, height=H, sections=5),
                G.translate(p[0], p[1], h0 + H / 2),
                colour=(0.6, 0.6, 0.62),
            )
    for lvl in np.arange(2.0, H, 2.0):
        p = front + fx * 0.45
        G.box(
            ms,
            "concrete",
            (p[0], p[1], -h0 - lvl),
            (1.0, b["width"], 0.06),
            yaw=b["yaw"],
            colour=(0.75, 0.6, 0.4),
        )
    p = front + fx * 1.0
    G.box(
        ms,
        "paint",
        (p[0], p[1], -h0 - H * 0.5),
        (0.02, b["width"] * 0.6, H * 0.45),
        yaw=b["yaw"],
        colour=(0.2, 0.35, 0.7),
    )


def textures(world, condition):
    """Surface textures under this condition (copies of the world's where the weather changes
    them)."""
    rng = np.random.default_rng([world.recipe.seed, zlib.crc32(condition.name.encode()), 11])
    tex = dict(world.textures)
    if condition.season == "autumn":
        for m in ("paving", "grass"):
            tex[m] = _scatter_leaves(rng, tex[m], 0.35 if m == "grass" else 0.12)
    if condition.rain > 0:
        w = 1.0 - 0.45 * condition.rain
        tex["asphalt"] = (tex["asphalt"].astype(np.float32) * w).astype(np.uint8)
        tex["paving"] = (tex["paving"].astype(np.float32) * (1.0 - 0.25 * condition.rain)).astype(
            np.uint8
        )
    if condition.lamps_on() and condition.sun()[1] < 0:  # after sunset some windows are lit
        tex["facade"] = lit_windows(rng, tex["facade"], world.facade_windows, 0.3)
    if condition.snow_cover > 0:
        for m, k in (
            ("asphalt", 0.75),
            ("paving", 0.95),
            ("grass", 1.0),
            ("roof", 1.0),
            ("concrete", 0.6),
        ):
            tex[m] = _snow(rng, tex[m], condition.snow_cover * k, tracks=m == "asphalt")
    return tex


def _scatter_leaves(rng, img, density):
    h, w = img.shape[:2]
    out = img.copy()
    n = int(density * h * w / 60)
    xy = rng.integers(0, [w, h], (n, 2))
    cols = np.array([[200, 110, 30], [170, 60, 20], [215, 170, 50], [120, 70, 30]])[
        rng.integers(0, 4, n)
    ] * rng.uniform(0.7, 1.1, (n, 1))
    for (x, y), col, r in zip(xy, cols, rng.integers(2, 5, n)):
        cv2.ellipse(
            out,
            (int(x), int(y)),
            (int(r), int(max(1, r // 2))),
            float(rng.uniform(0, 180)),
            0,
            360,
            col.tolist(),
            -1,
        )
    return out


def _snow(rng, img, amount, tracks=False):
    h, w = img.shape[:2]
    n = T.value_noise(rng, h, w, 5)
    cover = np.clip(amount * (0.75 + 0.5 * n), 0, 1)
    if tracks:  # tyre tracks run along the road texture's u axis
        rows = np.arange(h)[:, None]
        for c in (0.3, 0.45, 0.8, 0.95):
            cover *= 1 - 0.55 * np.exp(-((rows / h - c) ** 2) / 0.002)
    snow = 235 + 15 * T.value_noise(rng, h, w, 20, 2) + rng.normal(0, 4, (h, w))
    out = img.astype(np.float32) * (1 - cover[..., None]) + (snow * cover)[..., None] * np.array(
        [0.97, 0.98, 1.0]
    )
    return np.clip(out, 0, 255).astype(np.uint8)
