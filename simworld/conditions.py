"""Conditions: named presets in `scenes/conditions.toml`, composable with "+" ("winter+snow+night"),
and keys set inline ("dusk+fog=0.4+structural.roadworks=2"), which is how a randomised condition
(`simworld.randomize`) is written down: its spec alone reproduces it.

A condition fixes the season, the date and time (hence the sun), the sky, the weather, camera
effects and structural changes. It never changes the permanent world: that comes from the
recipe's seed alone. Dates carry the season and times the light, so the RobotCar-style folder
name of a traversal (`YYYY-MM-DD-HH-MM-SS`) says what it shows.
"""

import dataclasses
import datetime as dt
import math
import tomllib
import typing

from core import config as _config
from core.errors import ConfigError

from .recipe import REPO

PRESETS = REPO / "scenes" / "conditions.toml"
SEASONS = ("spring", "summer", "autumn", "winter")
SKIES = ("clear", "overcast")
OXFORD_LAT, OXFORD_LON = 51.75, -1.26


# The ranges of the numeric keys are also what randomisation ranges may span (simworld.randomize).
@dataclasses.dataclass
class Structural:
    roadworks: int = _config.ranged(0, 0, 1000)  # roadworks sites (barriers, cones, a fenced pit)
    # fraction of parking slots whose occupancy flips
    moved_cars: float = _config.ranged(0.0, 0.0, 1.0)
    scaffolding: int = _config.ranged(0, 0, 1000)  # buildings wrapped in scaffolding
    replaced_buildings: int = _config.ranged(0, 0, 1000)  # buildings replaced by a different one


@dataclasses.dataclass
class Condition:
    name: str = "summer-sun"
    season: str = _config.choice("summer", *SEASONS)
    date: str = "2015-06-16"  # YYYY-MM-DD
    time: str = "12:30:00"  # local solar time HH:MM:SS
    sky: str = _config.choice("clear", *SKIES)
    rain: float = _config.ranged(0.0, 0.0, 1.0)  # wet road sheen, streaks
    snowfall: float = _config.ranged(0.0, 0.0, 1.0)  # falling flakes
    snow_cover: float = _config.ranged(0.0, 0.0, 1.0)  # snow on horizontal surfaces
    fog: float = _config.ranged(0.0, 0.0, 1.0)  # 0 none, 1 visibility of about 30 m
    # EV shift of the camera (negative: under-exposed)
    exposure: float = _config.ranged(0.0, -10.0, 10.0)
    # sensor noise standard deviation (0..1 intensity)
    noise: float = _config.ranged(0.01, 0.0, 1.0)
    # shutter time in seconds (blur grows with speed; beyond a second the zoom blur turns the
    # image over)
    motion_blur: float = _config.ranged(0.0, 0.0, 1.0)
    flare: bool = True  # glare and ghosts when the sun is in or near the view
    lamps: str = _config.choice("auto", "auto", "on", "off")  # auto: on when the sun is down
    headlights: str = _config.choice("auto", "auto", "on", "off")
    tags: list[str] = dataclasses.field(default_factory=list)
    structural: Structural = dataclasses.field(default_factory=Structural)

    def __post_init__(self):
        try:
            self.when()
        except ValueError as e:
            raise ConfigError(
                f"condition {self.name}: date/time {self.date} {self.time}: {e}"
            ) from None

    def when(self):
        return dt.datetime.strptime(f"{self.date} {self.time}", "%Y-%m-%d %H:%M:%S")

    def sun(self):
        """(azimuth from north towards east, elevation), radians, at Oxford on the condition's
        date and time."""
        return sun_position(self.when(), OXFORD_LAT)

    @property
    def night(self):
        return self.sun()[1] < math.radians(-4)

    def lamps_on(self):
        return self.lamps == "on" or (self.lamps == "auto" and self.sun()[1] < math.radians(3))

    def headlights_on(self):
        return self.headlights == "on" or (
            self.headlights == "auto" and (self.sun()[1] < math.radians(3) or self.fog > 0.5)
        )


def sun_position(when, lat_deg):
    """Solar azimuth and elevation from the day of year and local solar time (standard
    declination and hour-angle formulas; good to about a degree)."""
    doy = when.timetuple().tm_yday
    decl = math.radians(-23.44) * math.cos(2 * math.pi / 365 * (doy + 10))
    hours = when.hour + when.minute / 60 + when.second / 3600
    ha = math.radians(15 * (hours - 12))
    lat = math.radians(lat_deg)
    sin_el = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    el = math.asin(max(-1, min(1, sin_el)))
    az = math.atan2(
        -math.sin(ha) * math.cos(decl),
        math.cos(lat) * math.sin(decl) - math.sin(lat) * math.cos(decl) * math.cos(ha),
    )
    return az % (2 * math.pi), el


def presets(path=PRESETS):
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: condition presets not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def _merge(a, b):
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def _setting(token, where):
    """{"fog": 0.4} or {"structural": {"roadworks": 2}} from "fog=0.4" / "structural.roadworks=2",
    the value parsed as the key's type."""
    key, _, text = token.partition("=")
    group, _, field = key.rpartition(".")
    cls = {"": Condition, "structural": Structural}.get(group)
    hint = typing.get_type_hints(cls).get(field) if cls else None
    if hint not in (float, int, str, bool) or key == "name":
        known = [
            f.name
            for f in dataclasses.fields(Condition)
            if f.name not in ("name", "tags", "structural")
        ]
        known += [f"structural.{f.name}" for f in dataclasses.fields(Structural)]
        raise ConfigError(
            f"{where}: {key!r} is not a condition key that can be set; known: {', '.join(known)}"
        )
    try:
        value = {"true": True, "false": False}[text] if hint is bool else hint(text)
    except (KeyError, ValueError):
        raise ConfigError(f"{where}: {key}={text!r} is not a {hint.__name__}") from None
    return {group: {field: value}} if group else {field: value}


def implied_tags(c):
    """The tags of IMPLIED_TAGS that a condition's values call for (light, weather, camera,
    structure)."""
    el = math.degrees(c.sun()[1])
    if el < -4:
        light = "night"
    elif el < 6.5:
        light = "dawn" if c.when().hour < 12 else "dusk"
    else:
        light = "sun" if c.sky == "clear" else "overcast"
    st = c.structural
    flags = {
        "rain": c.rain > 0,
        "snow": c.snowfall > 0,
        "fog": c.fog >= 0.3,
        "overexposed": c.exposure >= 0.75,
        "underexposed": c.exposure <= -0.75,
        "roadworks": st.roadworks > 0,
        "scaffolding": st.scaffolding > 0,
        "construction": st.replaced_buildings > 0,
        "autumn": c.season == "autumn",
        "winter": c.season == "winter",
    }
    return [light] + [t for t, on in flags.items() if on]


IMPLIED_TAGS = (
    "sun",
    "overcast",
    "dawn",
    "dusk",
    "night",
    "rain",
    "snow",
    "fog",
    "overexposed",
    "underexposed",
    "roadworks",
    "scaffolding",
    "construction",
    "autumn",
    "winter",
)


def get(spec, path=PRESETS):
    """A Condition from "name" or "name+name+..." (later presets override earlier ones; tags add
    up), where a part "key=value" sets one key ("night+fog=0.5+structural.roadworks=1"); with keys
    set, the tags that values imply (IMPLIED_TAGS) follow the values, not the presets."""
    table = presets(path)
    data, tags, inline = {}, [], False
    for name in spec.split("+"):
        if "=" in name:
            data = _merge(data, _setting(name, f"condition {spec!r}"))
            inline = True
            continue
        if name not in table:
            raise ConfigError(
                f"{path}: no condition preset {name!r}; known: {', '.join(sorted(table))}"
            )
        entry = dict(table[name])
        tags += [t for t in entry.pop("tags", []) if t not in tags]
        data = _merge(data, entry)
    data.update(name=spec, tags=tags)
    c = _config.from_dict(Condition, data, f"{path}[{spec}]")
    if inline:  # a drawn condition: "sun" is wrong once sky=overcast was drawn
        c.tags = [t for t in tags if t not in IMPLIED_TAGS] + implied_tags(c)
    return c


def start_time(condition, repeat=0):
    """When the `repeat`-th drive under a condition starts (UTC): repeats are a week apart, as
    RobotCar's drives were, so the date keeps the season."""
    return (condition.when() + dt.timedelta(days=7 * repeat)).replace(tzinfo=dt.UTC)


def folder_name(condition, repeat=0):
    """RobotCar-style traversal name YYYY-MM-DD-HH-MM-SS."""
    return start_time(condition, repeat).strftime("%Y-%m-%d-%H-%M-%S")
