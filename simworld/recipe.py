"""World recipes: `scenes/worlds/*.toml`, loaded into dataclasses with defaults (core.config)."""

import dataclasses
from pathlib import Path

from core import config as _config
from core.config import ranged
from core.errors import ConfigError

REPO = Path(__file__).resolve().parent.parent
WORLDS = REPO / "scenes" / "worlds"


# Lengths in metres. Their lower bounds keep the builder's loops advancing (a building, tree,
# lamp or parking slot every so many metres), the upper ones a world buildable in memory.
@dataclasses.dataclass
class Roads:
    blocks: tuple[int, int] = ranged((2, 1), 1, 20)  # grid of blocks, north x east
    # between street centrelines
    block_size: tuple[float, float] = ranged((80.0, 60.0), 20.0, 1000.0)
    lane_width: float = ranged(3.25, 1.0, 10.0)
    parking_width: float = ranged(2.2, 0.0, 10.0)
    sidewalk_width: float = ranged(3.0, 0.0, 20.0)
    curb_height: float = ranged(0.15, 0.0, 1.0)
    # closed route through grid nodes [north index, east index]; consecutive nodes share a row
    # or column
    route: list[tuple[int, int]] = ranged([(0, 0), (2, 0), (2, 1), (0, 1)], 0, 20)
    turn_radius: float = ranged(9.0, 2.0, 500.0, open_lo=True)  # and under half a block (load)
    zebra_probability: float = ranged(0.4, 0.0, 1.0)


@dataclasses.dataclass
class Buildings:
    storeys: tuple[int, int] = ranged((2, 6), 1, 100, ordered=True)
    width: tuple[float, float] = ranged((8.0, 22.0), 2.0, 500.0, ordered=True)
    depth: tuple[float, float] = ranged((9.0, 16.0), 2.0, 500.0, ordered=True)
    setback: tuple[float, float] = ranged((0.0, 3.0), 0.0, 100.0, ordered=True)
    gap_probability: float = ranged(0.15, 0.0, 1.0)
    # distinct designs in the atlas: fewer means more aliasing (the atlas holds designs x tile_px^2)
    facade_designs: int = ranged(16, 1, 256)
    # a building copies its neighbour's design (terraced rows)
    repeat_probability: float = ranged(0.2, 0.0, 1.0)
    # atlas pixels per storey height (texture detail; smaller tiles fail)
    tile_px: int = ranged(256, 32, 1024)


@dataclasses.dataclass
class Vegetation:
    tree_spacing: float = ranged(16.0, 1.0, 1e4)
    conifer_fraction: float = ranged(0.3, 0.0, 1.0)
    hedge_probability: float = ranged(0.35, 0.0, 1.0)


@dataclasses.dataclass
class Furniture:
    lamp_spacing: float = ranged(28.0, 1.0, 1e4)
    sign_probability: float = ranged(0.3, 0.0, 1.0)
    bus_stops: int = ranged(2, 0, 1000)
    bench_probability: float = ranged(0.15, 0.0, 1.0)
    bin_probability: float = ranged(0.2, 0.0, 1.0)


@dataclasses.dataclass
class Cars:
    parked_density: float = ranged(0.4, 0.0, 1.0)
    slot_length: float = ranged(6.0, 1.0, 100.0)


@dataclasses.dataclass
class WorldRecipe:
    name: str = "tiny"
    seed: int = ranged(7, 0, _config.SEED_MAX)
    # UTM position of world (0, 0, 0): northing, easting, down (Oxford by default)
    origin: tuple[float, float, float] = ranged((5735000.0, 620000.0, 0.0), -1e7, 1e7)
    utm_zone: str = "30U"
    roads: Roads = dataclasses.field(default_factory=Roads)
    buildings: Buildings = dataclasses.field(default_factory=Buildings)
    vegetation: Vegetation = dataclasses.field(default_factory=Vegetation)
    furniture: Furniture = dataclasses.field(default_factory=Furniture)
    cars: Cars = dataclasses.field(default_factory=Cars)
    # written into <dataset>/world.toml ({"version": ...}), so that file loads back as a recipe
    generator: dict = dataclasses.field(default_factory=dict)


def resolve(world):
    """A recipe path, or a bare name of one in scenes/worlds ("tiny", "default")."""
    p = Path(world)
    if not p.exists() and not p.suffix and (WORLDS / f"{world}.toml").exists():
        p = WORLDS / f"{world}.toml"
    return p


def load(world, overrides=None):
    """WorldRecipe from a TOML file (or a name in scenes/worlds); validated."""
    path = resolve(world)
    r = _config.load(WorldRecipe, path, overrides)
    route = r.roads.route
    nx, ny = r.roads.blocks
    for k, (a, b) in enumerate(route):
        if not (0 <= a <= nx and 0 <= b <= ny):
            raise ConfigError(
                f"{path}: roads.route[{k}] = {[a, b]} is outside the grid of {nx}x{ny} blocks"
            )
        a2, b2 = route[(k + 1) % len(route)]
        if (a != a2) == (b != b2):
            raise ConfigError(
                f"{path}: roads.route[{k}] -> [{k + 1}] must move along one street (row or column)"
            )
    if not r.roads.turn_radius < min(r.roads.block_size) / 2 - r.roads.lane_width:
        raise ConfigError(
            f"{path}: roads.turn_radius {r.roads.turn_radius} m does not fit blocks of "
            f"{list(r.roads.block_size)} m"
        )
    if len(route) < 4:
        raise ConfigError(f"{path}: roads.route needs at least 4 nodes (a closed loop)")
    return r
