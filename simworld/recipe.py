"""World recipes: `scenes/worlds/*.toml`, loaded into dataclasses with defaults (structvpr.config)."""
import dataclasses
from pathlib import Path

from structvpr import config as _config

REPO = Path(__file__).resolve().parent.parent
WORLDS = REPO / "scenes" / "worlds"


@dataclasses.dataclass
class Roads:
    blocks: tuple[int, int] = (2, 1)              # grid of blocks, north x east
    block_size: tuple[float, float] = (80.0, 60.0)  # metres between street centrelines
    lane_width: float = 3.25
    parking_width: float = 2.2
    sidewalk_width: float = 3.0
    curb_height: float = 0.15
    # closed route through grid nodes [north index, east index]; consecutive nodes share a row or column
    route: list[tuple[int, int]] = dataclasses.field(default_factory=lambda: [(0, 0), (2, 0), (2, 1), (0, 1)])
    turn_radius: float = 9.0
    zebra_probability: float = 0.4


@dataclasses.dataclass
class Buildings:
    storeys: tuple[int, int] = (2, 6)
    width: tuple[float, float] = (8.0, 22.0)
    depth: tuple[float, float] = (9.0, 16.0)
    setback: tuple[float, float] = (0.0, 3.0)
    gap_probability: float = 0.15
    facade_designs: int = 16      # distinct designs in the atlas: fewer means more aliasing
    repeat_probability: float = 0.2  # a building copies its neighbour's design (terraced rows)
    tile_px: int = 256            # atlas pixels per storey height (texture detail)


@dataclasses.dataclass
class Vegetation:
    tree_spacing: float = 16.0
    conifer_fraction: float = 0.3
    hedge_probability: float = 0.35


@dataclasses.dataclass
class Furniture:
    lamp_spacing: float = 28.0
    sign_probability: float = 0.3
    bus_stops: int = 2
    bench_probability: float = 0.15
    bin_probability: float = 0.2


@dataclasses.dataclass
class Cars:
    parked_density: float = 0.4
    slot_length: float = 6.0


@dataclasses.dataclass
class WorldRecipe:
    name: str = "tiny"
    seed: int = 7
    # UTM position of world (0, 0, 0): northing, easting, down (Oxford by default)
    origin: tuple[float, float, float] = (5735000.0, 620000.0, 0.0)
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
    from structvpr.errors import ConfigError
    path = resolve(world)
    r = _config.load(WorldRecipe, path, overrides)
    route = r.roads.route
    nx, ny = r.roads.blocks
    for k, (a, b) in enumerate(route):
        if not (0 <= a <= nx and 0 <= b <= ny):
            raise ConfigError(f"{path}: roads.route[{k}] = {[a, b]} is outside the grid of {nx}x{ny} blocks")
        a2, b2 = route[(k + 1) % len(route)]
        if (a != a2) == (b != b2):
            raise ConfigError(f"{path}: roads.route[{k}] -> [{k + 1}] must move along one street (row or column)")
    if not 2.0 < r.roads.turn_radius < min(r.roads.block_size) / 2 - r.roads.lane_width:
        raise ConfigError(f"{path}: roads.turn_radius {r.roads.turn_radius} m does not fit blocks of "
                          f"{list(r.roads.block_size)} m")
    if len(route) < 4:
        raise ConfigError(f"{path}: roads.route needs at least 4 nodes (a closed loop)")
    return r
