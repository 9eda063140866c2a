"""Configs are dataclasses with defaults, loaded from TOML; nested dataclasses are TOML tables.
A field declares its valid values beside its default: `ranged` (numbers, element by element in
lists) or `choice` (a fixed set); loading checks them after the types."""

import dataclasses
import math
import tomllib
import typing
from pathlib import Path

from .errors import ConfigError

# Upper bounds keep an absurd value from hanging a run or exhausting memory; they are far above
# any useful setting, not tuning: counts (iterations, frames, samples) at most COUNT_MAX,
# processes and threads WORKERS_MAX, seeds 32-bit (faiss and OpenCV take C ints).
COUNT_MAX = 10**7
WORKERS_MAX = 1024
SEED_MAX = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class Range:
    """Valid numbers: lo <= v <= hi (lo < v where open_lo), finite. A list or tuple is checked
    element by element, and in increasing order where `ordered`."""

    lo: float
    hi: float
    open_lo: bool = False
    ordered: bool = False

    def admits(self, v):
        return (
            math.isfinite(v)
            and (v > self.lo or (v == self.lo and not self.open_lo))
            and v <= self.hi
        )

    def check(self, value, where):
        """ConfigError naming `where`, the value and the range unless every number of `value` (a
        number, or a list or tuple of them) is admitted."""
        numbers = _numbers(value)
        unordered = self.ordered and any(a > b for a, b in zip(numbers, numbers[1:]))
        if all(map(self.admits, numbers)) and not unordered:
            return
        kind = (
            "an integer"
            if isinstance(self.lo, int) and all(isinstance(v, int) for v in numbers)
            else "a number"
        )
        each = "each " if isinstance(value, (list, tuple)) else ""
        bounds = f"{'(' if self.open_lo else '['}{_number(self.lo)}, {_number(self.hi)}]"
        order = ", in increasing order" if self.ordered else ""
        raise ConfigError(
            f"{where}: {_shown(value)} is out of range: {each}{kind} in {bounds}{order}"
        )


def _number(v):
    return str(v) if isinstance(v, int) else f"{v:g}"


def ranged(default, lo, hi, *, open_lo=False, ordered=False):
    """A dataclass field of numbers (or lists or tuples of them) within [lo, hi] (see Range)."""
    return within(default, Range(lo, hi, open_lo, ordered))


def within(default, rng):
    """A dataclass field whose numbers are within Range `rng` (one shared by several keys)."""
    return _field(default, range=rng)


def choice(default, *options):
    """A dataclass field whose value (or each element of its list) is one of `options`."""
    return _field(default, choice=tuple(options))


def _field(default, **metadata):
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def range_of(cls, name):
    """The Range a field of dataclass `cls` declares (None: none)."""
    return next(f for f in dataclasses.fields(cls) if f.name == name).metadata.get("range")


def validate(config, source="config"):
    """Checks a config built in code (not loaded) against what its fields declare, as loading
    does."""
    for f in dataclasses.fields(config):
        value, where = getattr(config, f.name), f"{source}.{f.name}"
        if dataclasses.is_dataclass(value):
            validate(value, where)
        elif isinstance(value, list) and value and all(dataclasses.is_dataclass(v) for v in value):
            for i, v in enumerate(value):
                validate(v, f"{where}[{i}]")
        else:
            _declared(f, value, where)


def _declared(f, value, where):
    """ConfigError unless `value` of field `f` is finite and within what the field declares."""
    rng, options = f.metadata.get("range"), f.metadata.get("choice")
    if options is not None:
        for v in _leaves(value):
            if v not in options:
                known = ", ".join(str(o) or '""' for o in options)
                raise ConfigError(f"{where}: {v!r} is not one of {known}")
    if rng is not None:
        rng.check(value, where)
    elif not all(map(math.isfinite, _numbers(value))):
        raise ConfigError(f"{where}: {_shown(value)} is not a finite number")


def _numbers(value):
    return [v for v in _leaves(value) if isinstance(v, (int, float)) and not isinstance(v, bool)]


def _leaves(value):
    if isinstance(value, (list, tuple)):
        for v in value:
            yield from _leaves(v)
    elif value is not None and not isinstance(value, dict):
        yield value


def _shown(value):
    """A value as TOML writes it (tuples as lists)."""
    return [_shown(v) for v in value] if isinstance(value, (list, tuple)) else value


def from_dict(cls, data, source="config"):
    """Builds dataclass `cls` from a dict, recursing into nested dataclass fields. Unknown keys,
    values of the wrong type, non-finite numbers and values outside what a field declares
    (`ranged`, `choice`) are errors that name `source` and the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
            f"known: {', '.join(fields)}"
        )
    kwargs = {}
    for name, value in data.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind):
            kwargs[name] = from_dict(kind, value, f"{source}.{name}")
        else:
            kwargs[name] = _check(kind, value, f"{source}.{name}")
            _declared(fields[name], kwargs[name], f"{source}.{name}")
    return cls(**kwargs)


def _check(kind, value, where):
    origin = typing.get_origin(kind)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(kind)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check(args[0], v, where) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_check(a, v, where) for a, v in zip(args, value))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        (arg,) = typing.get_args(kind) or (typing.Any,)
        if dataclasses.is_dataclass(arg):  # a TOML array of tables
            return [from_dict(arg, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return [_check(arg, v, where) for v in value]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        for arg in typing.get_args(kind):
            if arg is type(None) and value is None:
                return None
            try:
                return _check(arg, value, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: {value!r} is not a {kind}")
    if kind in (int, float, str, bool):
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ConfigError(f"{where}: expected {kind.__name__}, got {value!r}")
    return value


def load(cls, path=None, overrides=None):
    """Defaults of `cls`, updated from the TOML file at `path` (if any), then from `overrides`
    (a dict, e.g. from command-line flags, merged table by table; None values are skipped).
    A file's `extends = "other.toml"` (a path beside it) puts that file's keys under its own,
    table by table; lists, [[arrays]] of tables included, it replaces whole."""
    data = read(Path(path)) if path is not None else {}
    data = merged(data, {k: v for k, v in (overrides or {}).items() if v is not None})
    return from_dict(cls, data, str(path) if path else cls.__name__)


def read(path, _seen=()):
    """The tables of the TOML file at `path`, with what it `extends` under them."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:  # UnicodeDecodeError: a damaged file
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends: expected a file name, got {base!r}")
    seen = _seen + (path.resolve(),)
    base = path.parent / base
    if base.resolve() in seen:
        raise ConfigError(f"{path}: extends {base.name}, which extends it again")
    if not base.is_file():
        raise ConfigError(f"{path}: extends {base}, which does not exist")
    return merged(read(base, seen), data)


def merged(base, over):
    """`over` on top of `base`, table by table: {"appearance": {"iterations": 100}} changes that
    key and keeps the table's others."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(config):
    return dataclasses.asdict(config)


def dumps_toml(data, _prefix=""):
    """A TOML writer for what configs hold: tables of scalars, lists of scalars, nested tables.
    None values are left out (TOML has no null; loading gives the field's default again)."""
    lines, tables, arrays = [], [], []
    for key, value in data.items():
        if value is None:
            continue
        if isinstance(value, dict):
            tables.append((key, value))
        elif isinstance(value, (list, tuple)) and value and all(isinstance(v, dict) for v in value):
            arrays.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{_prefix}{key}"
        out += f"\n[{name}]\n" + dumps_toml(value, name + ".")
    for key, items in arrays:  # arrays of tables, after the tables (TOML scoping)
        name = f"{_prefix}{key}"
        for item in items:
            out += f"\n[[{name}]]\n" + dumps_toml(item, name + ".")
    return out


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        raise ConfigError("TOML has no null; leave the key out")
    raise ConfigError(f"cannot write {type(v).__name__} to TOML")
