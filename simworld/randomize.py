"""Domain randomisation: conditions (and worlds) drawn per episode or per traversal from a spec,
`scenes/randomize/<name>.toml` (`default`, `wide`) or your own TOML file.

    spec = load("wide")       # a name, a TOML path, a dict or a Randomization
    spec.draw_condition(rng)  # "dusk+season=winter+date=2015-01-12+time=17:03:21+fog=0.312"

A drawn condition is a condition spec (`simworld.conditions.get`): a preset from `conditions`
with the drawn keys set inline, so the string alone reproduces it (`--conditions`,
`reset(options={"condition": ...})`). A range replaces the preset's value of that key.
"""

import dataclasses
import datetime as dt
from pathlib import Path

from core import config as _config
from core.errors import ConfigError

from . import conditions as C
from . import recipe as Rc

SPECS = Rc.REPO / "scenes" / "randomize"
# the first day of each season and its length in days (RobotCar drove in 2014 and 2015)
SEASON_DAYS = {
    "spring": ("2015-03-01", 92),
    "summer": ("2015-06-01", 92),
    "autumn": ("2014-09-01", 91),
    "winter": ("2014-12-01", 90),
}
RANGES = (
    "rain",
    "snowfall",
    "snow_cover",
    "fog",
    "exposure",
    "noise",
    "motion_blur",
    "roadworks",
    "moved_cars",
    "scaffolding",
    "replaced_buildings",
)
STRUCTURAL = ("roadworks", "moved_cars", "scaffolding", "replaced_buildings")
COUNTS = ("roadworks", "scaffolding", "replaced_buildings")


def _span(key):
    """A [low, high] field of a condition key (None: the preset's value), both within its range."""
    r = _config.range_of(C.Structural if key in STRUCTURAL else C.Condition, key)
    return _config.within(None, dataclasses.replace(r, ordered=True))


@dataclasses.dataclass
class Randomization:
    # presets to draw from (empty: the env's)
    conditions: list[str] = dataclasses.field(default_factory=list)
    seasons: list[str] = _config.choice([], *C.SEASONS)  # draw a season and a date in it
    time: tuple[str, str] | None = None  # local solar time, uniform in [from, to] (HH:MM:SS)
    sky: list[str] = _config.choice([], *C.SKIES)
    # [low, high], uniform; missing: the preset's value
    rain: tuple[float, float] | None = _span("rain")
    snowfall: tuple[float, float] | None = _span("snowfall")
    snow_cover: tuple[float, float] | None = _span("snow_cover")
    fog: tuple[float, float] | None = _span("fog")
    exposure: tuple[float, float] | None = _span("exposure")
    noise: tuple[float, float] | None = _span("noise")
    motion_blur: tuple[float, float] | None = _span("motion_blur")
    # structural change: counts [low, high] inclusive, moved_cars a fraction
    roadworks: tuple[int, int] | None = _span("roadworks")
    moved_cars: tuple[float, float] | None = _span("moved_cars")
    scaffolding: tuple[int, int] | None = _span("scaffolding")
    replaced_buildings: tuple[int, int] | None = _span("replaced_buildings")
    # the world (gymnasium environment only: a dataset holds one world)
    # recipes (paths or names) to draw from
    worlds: list[str] = dataclasses.field(default_factory=list)
    # the recipe's seed, uniform in [low, high] (a new seed: a build, seconds)
    world_seeds: tuple[int, int] | None = _config.ranged(None, 0, _config.SEED_MAX, ordered=True)
    source: str = ""  # where it came from, for messages (set by load)

    def __post_init__(self):
        where = self.source or "randomization"
        for spec in self.conditions:
            C.get(spec)
        if self.time is not None:
            try:
                a, b = (_seconds(t) for t in self.time)
            except ValueError:
                raise ConfigError(
                    f"{where}: time {list(self.time)} must be two times HH:MM:SS"
                ) from None
            if a > b:
                raise ConfigError(
                    f"{where}: time {list(self.time)}: the first is later than the second"
                )
        for w in self.worlds:
            Rc.load(w)

    def draw_condition(self, rng, fallback=()):
        """A condition spec: a preset drawn from `conditions` (or `fallback`), the ranges drawn
        on top."""
        bases = self.conditions or list(fallback)
        if not bases:
            raise ConfigError(f"{self.source or 'randomization'}: no conditions to draw from")
        parts = [bases[int(rng.integers(len(bases)))]]
        if self.seasons:
            season = self.seasons[int(rng.integers(len(self.seasons)))]
            first, days = SEASON_DAYS[season]
            date = dt.date.fromisoformat(first) + dt.timedelta(days=int(rng.integers(days)))
            parts += [f"season={season}", f"date={date}"]
        if self.time is not None:
            s = int(rng.integers(_seconds(self.time[0]), _seconds(self.time[1]) + 1))
            parts.append(f"time={s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}")
        if self.sky:
            parts.append(f"sky={self.sky[int(rng.integers(len(self.sky)))]}")
        for key in RANGES:
            r = getattr(self, key)
            if r is None:
                continue
            name = f"structural.{key}" if key in STRUCTURAL else key
            if key in COUNTS:
                parts.append(f"{name}={int(rng.integers(r[0], r[1] + 1))}")
            else:  # three decimals: the spec string stays short and is exactly the value used
                parts.append(f"{name}={round(float(rng.uniform(r[0], r[1])), 3):g}")
        return "+".join(parts)

    def draw_world(self, rng, fallback=()):
        """(recipe path or name, seed or None for the recipe's own)."""
        worlds = self.worlds or list(fallback)
        world = worlds[int(rng.integers(len(worlds)))]
        seed = (
            None
            if self.world_seeds is None
            else int(rng.integers(self.world_seeds[0], self.world_seeds[1] + 1))
        )
        return world, seed


def _seconds(hms):
    t = dt.time.fromisoformat(hms)
    return t.hour * 3600 + t.minute * 60 + t.second


def resolve(spec):
    """A spec path, or a bare name of one in scenes/randomize ("default", "wide")."""
    p = Path(spec)
    if not p.exists() and not p.suffix and (SPECS / f"{spec}.toml").exists():
        p = SPECS / f"{spec}.toml"
    return p


def load(spec):
    """A Randomization from a name in scenes/randomize, a TOML path, a dict of its keys, or
    itself."""
    if isinstance(spec, Randomization):
        return spec
    if isinstance(spec, dict):
        return _config.from_dict(Randomization, spec, "randomization")
    path = resolve(spec)
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in SPECS.glob("*.toml")))
        raise ConfigError(f"{path}: randomization not found (a TOML file, or one of: {known})")
    return _config.load(Randomization, path, {"source": str(path)})
