"""docs/config.md is what scripts/config_reference.py makes of the config dataclasses today, and
the generator finds every config the steps load and reads the comments beside their fields."""

import dataclasses
import importlib
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

import config_reference  # noqa: E402  (scripts/ is not a package)


@pytest.fixture(scope="module")
def configs():
    return config_reference.discover()


def test_docs_config_md_is_current(configs):
    assert config_reference.OUT.read_text() == config_reference.render(configs), (
        "docs/config.md is out of date: run .venv/bin/python scripts/config_reference.py"
    )


def test_the_configs_of_every_step_are_found(configs):
    names = {c.__qualname__ for c in configs}
    # The config of each pipeline step, the world recipe, the chains and the exports, by name
    # (wherever they live now), and the nested tables of one of them.
    steps = {"GenerateConfig", "ReconstructConfig", "VoxelizeConfig", "TrainConfig", "EvalConfig"}
    others = {"WorldRecipe", "DemoConfig", "BenchmarkRecipe", "ExportConfig", "ExportSetConfig"}
    assert steps | others <= names, f"not found: {sorted((steps | others) - names)}"
    train = next(c for c in configs if c.__qualname__ == "TrainConfig")
    nested = {type(getattr(train(), f.name)) for f in dataclasses.fields(train)}
    assert {t for t in nested if dataclasses.is_dataclass(t)} <= set(configs)


def test_the_public_configs_are_the_ones_found(configs):
    """The configs the packages export (recon.ReconstructConfig, learning.TrainConfig, ...)."""
    public = [("recon", "ReconstructConfig"), ("learning", "TrainConfig"), ("eval", "EvalConfig")]
    for package, name in public:
        assert getattr(importlib.import_module(package), name) in configs


def test_every_field_of_a_config_has_a_row(configs):
    text = config_reference.render(configs)
    for cls in configs:
        section = text.split(f"\n### {cls.__qualname__}\n", 1)[1].split("\n### ", 1)[0]
        for f in dataclasses.fields(cls):
            assert f"| `{f.name}` |" in section, f"{cls.__qualname__}.{f.name}"


SAMPLE = '''
import dataclasses

from core.config import choice, ranged


@dataclasses.dataclass
class Sample:
    """A sample config."""

    # the comment above
    # on two lines
    above: int = ranged(3, 0, 10)
    after: str = choice("a", "a", "b|c")  # the comment after
    #                                       and its continuation
    spread: tuple[float, float] = ranged(
        (0.0, 1.0), 0.0, 1.0, ordered=True
    )  # after a field on several lines
    bare: float | None = None
    documented: list[int] = dataclasses.field(default_factory=lambda: [1, 2])
    """an attribute docstring"""
'''


@pytest.fixture
def sample(tmp_path, monkeypatch):
    (tmp_path / "sample_config.py").write_text(SAMPLE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield importlib.import_module("sample_config").Sample
    sys.modules.pop("sample_config", None)


def test_comments_above_after_and_below_a_field_are_its_description(sample):
    notes = config_reference.FieldNotes(sample)
    assert notes.of("above") == "the comment above on two lines"
    assert notes.of("after") == "the comment after and its continuation"
    assert notes.of("spread") == "after a field on several lines"
    assert notes.of("bare") == ""
    assert notes.of("documented") == "an attribute docstring"


def test_a_row_shows_type_default_and_valid_values(sample):
    notes = config_reference.FieldNotes(sample)
    rows = {f.name: config_reference._row(sample, f, notes) for f in dataclasses.fields(sample)}
    assert rows["above"].startswith("| `above` | `int` | `3` | `[0, 10]` |")
    assert '| `"a"` | `"a", "b\\|c"` |' in rows["after"]
    assert "| `[0.0, 1.0]` | `[0, 1], increasing` |" in rows["spread"]
    assert "| `float \\| None` | (unset) |  |" in rows["bare"]
    assert "| `[1, 2]` |  | an attribute docstring |" in rows["documented"]


def test_check_says_when_the_file_is_out_of_date(tmp_path, capsys):
    path = tmp_path / "config.md"
    path.write_text("old\n")
    assert config_reference.write_or_check(path, "new\n", True, "the script") == 1
    assert "out of date" in capsys.readouterr().err
    assert path.read_text() == "old\n"
    assert config_reference.write_or_check(path, "new\n", False, "the script") == 0
    assert config_reference.write_or_check(path, "new\n", True, "the script") == 0
