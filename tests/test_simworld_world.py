"""The permanent world from a recipe: seeded, merged per material, aliasing under control."""

import dataclasses

import numpy as np

from simworld import conditions as C
from simworld import recipe
from simworld import scene as S
from simworld import world as W
from simworld.route import Route


def merged(world, condition="summer-sun"):
    common, _, _ = S.compose(world, C.get(condition), 0)
    return {m: b.merged() for m, b in common.items()}


def test_same_seed_same_world_other_seed_other_world():
    r = recipe.load("tiny")
    a, b = merged(W.build(r)), merged(W.build(r))
    assert a.keys() == b.keys()
    for m in a:
        assert all(np.array_equal(x, y) for x, y in zip(a[m], b[m]))
    c = merged(W.build(dataclasses.replace(r, seed=r.seed + 1)))
    assert not np.array_equal(a["facade"][0], c["facade"][0])


def test_world_is_a_handful_of_materials_with_every_kind_of_thing():
    world = W.build(recipe.load("tiny"))
    m = merged(world)
    assert len(m) <= 13  # one draw call per material
    for name in (
        "asphalt",
        "paving",
        "facade",
        "foliage",
        "bark",
        "paint",
        "metal",
        "lamp",
        "car",
        "glass",
        "roof",
    ):
        assert name in m and len(m[name][4]) > 0
    kinds = {p.key.split(":")[0] for p in world.parts}
    assert kinds == {"static", "building", "car", "leaves"}
    assert {t["kind"] for t in world.trees} == {"deciduous", "conifer"}
    assert len(world.lamps) > 5 and len(world.buildings) > 20
    h = [b["storeys"] for b in world.buildings]
    assert min(h) < max(h)  # varied heights
    for mat in m.values():  # texture coordinates and normals are sane
        assert np.isfinite(mat[0]).all() and np.allclose(
            np.linalg.norm(mat[1], axis=1), 1, atol=1e-3
        )


def test_facade_designs_dial_aliasing():
    r = recipe.load("tiny")
    same = dataclasses.replace(r, buildings=dataclasses.replace(r.buildings, facade_designs=1))
    varied = dataclasses.replace(
        r, buildings=dataclasses.replace(r.buildings, facade_designs=24, repeat_probability=0)
    )
    assert {b["design"] for b in W.build(same).buildings} == {0}
    assert len({b["design"] for b in W.build(varied).buildings}) > 12


def test_default_route_is_long_and_tiny_is_short():
    for name, lo, hi in (("default", 2000, 4000), ("tiny", 200, 800)):
        r = recipe.load(name)
        xs = [i * r.roads.block_size[0] for i in range(r.roads.blocks[0] + 1)]
        ys = [j * r.roads.block_size[1] for j in range(r.roads.blocks[1] + 1)]
        route = Route(
            [(xs[a], ys[b]) for a, b in r.roads.route], r.roads.lane_width / 2, r.roads.turn_radius
        )
        assert lo < route.length < hi


def test_conditions_compose_and_carry_the_sun():
    c = C.get("winter-snow+night")
    assert c.snow_cover > 0 and c.night and set(c.tags) >= {"snow", "night", "winter"}
    noon = C.get("summer-sun")
    az, el = noon.sun()
    assert np.degrees(el) > 55 and 150 < np.degrees(az) < 210  # Oxford in June at noon: high, south
    az, el = C.get("dawn").sun()
    assert 0 < np.degrees(el) < 12 and 45 < np.degrees(az) < 135  # low in the east
    assert (
        C.folder_name(noon) == "2015-06-16-12-30-00"
        and C.folder_name(noon, 1) == "2015-06-23-12-30-00"
    )
