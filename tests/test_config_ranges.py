"""Every numeric and enum key of every config declares its valid values beside its default, and
loading checks them: zero, negative, NaN, infinite and absurdly large values are either within
the declared range (accepted) or a ConfigError naming the key, the value and the range; never
another exception. `structvpr train` stops on such a setting with exit 2 before training."""

import ast
import dataclasses
import math
import re
import typing
from pathlib import Path

import pytest

from core.config import from_dict, load, validate
from core.errors import ConfigError
from eval.baselines.densevlad import DenseVLADConfig
from eval.baselines.mpf import MPFConfig
from eval.baselines.netvlad import NetVLADConfig
from eval.baselines.seqslam import SeqSLAMConfig
from eval.config import EvalConfig
from eval.export_set import ExportSetConfig
from learning.config import SplitConfig, TrainConfig
from recon.export import ExportConfig
from recon.reconstruct import ReconstructConfig
from recon.submaps import VoxelizeConfig
from simworld.conditions import Condition
from simworld.generate import GenerateConfig
from simworld.randomize import Randomization
from simworld.recipe import WorldRecipe
from structvpr.benchmark import BenchmarkRecipe, Sim2RealRecipe
from structvpr.cli import main as cli
from structvpr.demo import DemoConfig

REPO = Path(__file__).resolve().parent.parent
# what loads from TOML or the command line; the nested tables are reached from these
CONFIGS = [
    TrainConfig,
    SplitConfig,
    EvalConfig,
    NetVLADConfig,
    DenseVLADConfig,
    SeqSLAMConfig,
    MPFConfig,
    GenerateConfig,
    WorldRecipe,
    Randomization,
    Condition,
    ReconstructConfig,
    VoxelizeConfig,
    ExportConfig,
    ExportSetConfig,
    BenchmarkRecipe,
    Sim2RealRecipe,
    DemoConfig,
]
# dataclasses that are records built by code, never loaded: no ranges
RECORDS = {
    "CameraModel",
    "Frame",
    "Part",
    "World",
    "Job",
    "Reconstruction",
    "Keyframe",
    "SavedKeyframe",
    "Checkpoint",
    "GridSpec",
    "Capability",
    "Choice",
    "Ranks",
    "Source",
    "ImageSet",
    "Comparison",
    "Range",
    "_Inputs",
    "_Planned",
}
INTS = [0, -1, 10**12, math.nan, math.inf]  # NaN and inf are floats: the wrong type here
FLOATS = [0.0, -1.0, math.nan, math.inf, 1e12]


def _bare(kind):
    """`kind` without `| None`."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    return (
        args[0]
        if typing.get_origin(kind) in (typing.Union, type(int | None)) and len(args) == 1
        else kind
    )


def _leaf(kind):
    """int or float where `kind` holds numbers (alone, or in lists and tuples), else None."""
    kind = _bare(kind)
    if kind in (int, float):
        return kind
    if typing.get_origin(kind) in (tuple, list):
        leaves = {_leaf(a) for a in typing.get_args(kind) if a is not Ellipsis}
        return leaves.pop() if len(leaves) == 1 else None
    return None


def _probe(kind, default, v):
    """A value of `kind` shaped like `default` (one element where it is empty), every number v."""
    kind = _bare(kind)
    if kind in (int, float):
        return v
    args = typing.get_args(kind)
    if typing.get_origin(kind) is tuple and Ellipsis not in args:
        return [_probe(a, None, v) for a in args]
    return [_probe(args[0], None, v) for _ in range(len(default) if default else 1)]


def _table(kind):
    """(the dataclass, whether an [[array]] of it) a field of type `kind` holds; else (None,
    False)."""
    inner = (
        typing.get_args(kind)[0]
        if typing.get_origin(kind) is list and typing.get_args(kind)
        else None
    )
    if dataclasses.is_dataclass(kind):
        return kind, False
    return (inner, True) if dataclasses.is_dataclass(inner) else (None, False)


def _fields(cls, path=()):
    """(path of keys, field, type) of every field of `cls`, nested tables and [[arrays]] too."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        table, array = _table(hints[f.name])
        if table is not None:
            yield from _fields(table, path + ((f.name, 0) if array else (f.name,)))
        else:
            yield path + (f.name,), f, hints[f.name]


def _classes(cls):
    """`cls` and the dataclasses of its nested tables."""
    yield cls
    for kind in typing.get_type_hints(cls).values():
        if _table(kind)[0] is not None:
            yield from _classes(_table(kind)[0])


def _default(f):
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _nest(path, value):
    """{"a": {"b": value}} for path ("a", "b"); an int in the path is an [[array]] of one table."""
    out = value
    for key in reversed(path):
        out = [out] if isinstance(key, int) else {key: out}
    return out


def _key(path):
    return "cfg" + "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path)


NUMERIC = [
    (cls, path, f, kind)
    for cls in CONFIGS
    for path, f, kind in _fields(cls)
    if _leaf(kind) and "choice" not in f.metadata
]
ENUMS = [(cls, path, f) for cls in CONFIGS for path, f, _ in _fields(cls) if "choice" in f.metadata]


@pytest.mark.parametrize(
    "cls, path, f, kind", NUMERIC, ids=[f"{c.__name__}:{_key(p)}" for c, p, _, _ in NUMERIC]
)
def test_every_numeric_key_accepts_its_range_and_names_itself_outside_it(cls, path, f, kind):
    rng = f.metadata.get("range")
    assert rng is not None, f"{cls.__name__}.{_key(path)}: a numeric key without a declared range"
    leaf = _leaf(kind)
    for v in INTS if leaf is int else FLOATS:
        value = _probe(kind, _default(f), v)
        try:
            from_dict(cls, _nest(path, value), "cfg")
        except ConfigError as e:
            assert f"{_key(path)}: " in str(e), str(e)
            assert not (isinstance(v, leaf) and rng.admits(v)), (
                f"{_key(path)} = {value} refused: {e}"
            )
        else:
            assert isinstance(v, leaf) and rng.admits(v), f"{_key(path)} = {value} accepted"


@pytest.mark.parametrize(
    "cls, path, f", ENUMS, ids=[f"{c.__name__}:{_key(p)}" for c, p, _ in ENUMS]
)
def test_every_enum_key_refuses_a_value_not_among_its_own(cls, path, f):
    options = f.metadata["choice"]
    bad = -7 if all(isinstance(o, int) for o in options) else "nonsense"
    value = [bad] if isinstance(_default(f), list) else bad
    with pytest.raises(ConfigError, match=re.escape(f"{_key(path)}: {bad!r} is not one of")):
        from_dict(cls, _nest(path, value), "cfg")


def test_every_default_is_within_its_declaration():
    for cls in CONFIGS:
        validate(cls(), cls.__name__)


def test_every_dataclass_is_a_config_with_ranges_or_a_record():
    reached = {c.__name__ for cls in CONFIGS for c in _classes(cls)}
    found = set()
    for package in ("simworld", "recon", "learning", "eval", "structvpr"):
        for file in (REPO / package).rglob("*.py"):
            for node in ast.walk(ast.parse(file.read_text())):
                if isinstance(node, ast.ClassDef) and any(
                    "dataclass" in ast.unparse(d) for d in node.decorator_list
                ):
                    found.add(node.name)
    assert found - reached - RECORDS == set(), (
        "new dataclasses: configs need ranges, records go in RECORDS"
    )


def test_toml_nan_and_inf_are_refused_naming_the_key(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text("alpha = nan\n")
    with pytest.raises(
        ConfigError, match=r"cfg.toml.alpha: nan is out of range: a number in \(0, 1000\]"
    ):
        load(TrainConfig, path)
    path.write_text("[split]\ntrain = [0.0, inf]\n")
    with pytest.raises(
        ConfigError, match=r"split.train: \[0.0, inf\] is out of range: each a number in \[0, 1\]"
    ):
        load(TrainConfig, path)
    path.write_text("[split]\nval = [0.8, 0.6]\n")  # a part must run forward along the route
    with pytest.raises(ConfigError, match="split.val: .* in increasing order"):
        load(TrainConfig, path)


def test_a_config_built_in_code_is_checked_as_a_loaded_one():
    with pytest.raises(
        ConfigError, match=r"train.appearance.iterations: -5 is out of range: an integer in \[0, "
    ):
        validate(
            TrainConfig(appearance=dataclasses.replace(TrainConfig().appearance, iterations=-5)),
            "train",
        )
    with pytest.raises(ConfigError, match="generate.frames: 0 is out of range"):
        from simworld.generate import main

        main(GenerateConfig(frames=0))


@pytest.mark.parametrize(
    "table, key, value, message",
    [
        (
            "appearance",
            "iterations",
            "-5",
            r"appearance.iterations: -5 is out of range: an integer in \[0, 10000000\]",
        ),
        ("", "val_every", "0", r"val_every: 0 is out of range: an integer in \[1, 10000000\]"),
        (
            "data",
            "image_size",
            "[0, 48]",
            r"data.image_size: \[0, 48\] is out of range: each an integer in \[8, 4096\]",
        ),
        ("appearance", "lr", "-1.0", r"appearance.lr: -1.0 is out of range: a number in \(0, 10\]"),
        ("", "alpha", "-0.3", r"alpha: -0.3 is out of range: a number in \(0, 1000\]"),
    ],
)
def test_train_refuses_nonsense_settings_before_training(
    tmp_path, capsys, table, key, value, message
):
    cfg = tmp_path / "cfg.toml"
    head = 'modality = "appearance"\n'
    cfg.write_text(head + (f"{key} = {value}\n" if not table else f"[{table}]\n{key} = {value}\n"))
    run = tmp_path / "run"
    assert (
        cli(["train", "--data", str(tmp_path / "data"), "--out", str(run), "--config", str(cfg)])
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("structvpr train: error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(rf"cfg.toml.{message}", err), err
    assert not run.exists()  # refused at load: nothing trained, nothing written


def test_a_baseline_setting_out_of_range_stops_evaluate_at_load(tmp_path):
    from eval.config import load_config

    for table, key, value in (
        ("densevlad", "vocabulary", 0),
        ("netvlad", "iterations", -1),
        ("seqslam", "vmin", float("nan")),
        ("mpf", "r_window", 10**12),
    ):
        with pytest.raises(ConfigError, match=f"{table}.{key}: .* out of range"):
            load_config("cpu-small", {table: {key: value}})
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(None, {"mpf": {"no_such_key": 1}})
