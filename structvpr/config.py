"""Configs are dataclasses with defaults, loaded from TOML; nested dataclasses are TOML tables."""
import dataclasses
import tomllib
import typing
from pathlib import Path

from .errors import ConfigError


def from_dict(cls, data, source="config"):
    """Builds dataclass `cls` from a dict, recursing into nested dataclass fields. Unknown keys
    and values of the wrong type are errors that name `source` and the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
                          f"known: {', '.join(fields)}")
    kwargs = {}
    for name, value in data.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind):
            kwargs[name] = from_dict(kind, value, f"{source}.{name}")
        else:
            kwargs[name] = _check(kind, value, f"{source}.{name}")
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
        if dataclasses.is_dataclass(arg):            # a TOML array of tables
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
    except tomllib.TOMLDecodeError as e:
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
    for key, items in arrays:           # arrays of tables, after the tables (TOML scoping)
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
