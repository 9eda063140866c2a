"""The sim-to-real study's recipe (`kind = "sim2real"`, scenes/benchmarks/sim2real*.toml): its
dataclasses, how it loads, and what follows from it alone: the datasets, the runs and the real
image sets it is scored on.

    structvpr benchmark sim2real --real FOLDER --out DIR

Its variants are the rows of the study: appearance descriptors trained on generated traversals
only, each once per seed. A variant's `data` keys change the recipe's [data] for it alone, and
variants with the same data share one dataset: DIR/data/<digest>/, named by a digest of the
data recipe (several worlds: DIR/data/<digest>/world-<seed>/, each with its world.toml and
data/). Appearance runs read images and ground-truth poses only: the datasets are neither
reconstructed nor voxelized. FOLDER holds the real image sets, each a subfolder in the VPR-Bench
layout (eval.vprbench). Running it is structvpr.benchmark.sim2real_run's.
"""

import dataclasses
import hashlib
import json
import re
from pathlib import Path
from typing import NamedTuple

from core import config as _config
from core.config import SEED_MAX, WORKERS_MAX, choice, range_of, ranged, within
from core.errors import ConfigError, DataError
from eval.config import load_config as load_eval_config
from eval.vprbench import GROUND_TRUTH, open_image_set
from learning.config import SplitConfig, TrainConfig

from .recipe import DataRecipe, check_data, data_worlds, recipe_kind, resolve, train_preset

BASELINES = "baselines"  # DIR/eval/<set>/baselines/: the image baselines' evaluation
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclasses.dataclass
class Variant:
    """One row of the study, trained once per seed."""

    name: str = "sim"  # its runs are DIR/runs/<name>-s<seed>
    train: dict = dataclasses.field(default_factory=dict)  # TrainConfig keys over the recipe's
    # DataRecipe keys over the recipe's [data]: other data is a dataset of its own
    data: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Sim2RealRecipe:
    kind: str = choice("sim2real", "sim2real")  # what makes a recipe this study's
    name: str = "sim2real"
    data: DataRecipe = dataclasses.field(default_factory=DataRecipe)
    # of the synthetic route (its test part is unused: the study tests on the real sets)
    split: SplitConfig = dataclasses.field(default_factory=SplitConfig)
    train_preset: str = "cpu-small"  # learning/presets/<name>.toml, or a path
    train: dict = dataclasses.field(default_factory=dict)  # keys of TrainConfig over the preset
    variants: list[Variant] = dataclasses.field(default_factory=lambda: [Variant()])
    seeds: list[int] = ranged([0, 1, 2], 0, SEED_MAX)  # every variant's runs, one a seed
    # the image baselines' settings: eval/presets/<name>.toml, a path, or "": the paper's
    eval_preset: str = "cpu-small"
    eval: dict = dataclasses.field(default_factory=dict)  # keys of EvalConfig over the preset
    workers: int = ranged(0, 0, WORKERS_MAX)  # processes (0: one per core)
    # torch threads of each training process
    threads: int = within(1, range_of(TrainConfig, "threads"))
    # training runs at once (0: `workers`; 1 on one GPU)
    train_workers: int = ranged(0, 0, WORKERS_MAX)
    ray: str = ""  # a Ray cluster ("auto": a local one) for generate's and training's tasks


class Run(NamedTuple):
    """One training run of the study: its variant, world, seed, folder and dataset folder;
    `label` tells its seed apart in the statistics (the world too where there are several)."""

    variant: Variant
    world_seed: int | None
    seed: int
    folder: Path
    data: Path

    @property
    def label(self):
        return str(self.seed) if self.world_seed is None else f"{self.world_seed}:{self.seed}"


def load(recipe, overrides=None):
    """The Sim2RealRecipe of a name or path, checked, with every variant's data and training
    config and the baselines' evaluation config built once: a bad key fails now, not after
    an hour of training."""
    if recipe_kind(recipe) != "sim2real":
        raise ConfigError(f'{recipe}: not a sim2real recipe (kind = "sim2real")')
    r = _config.load(Sim2RealRecipe, resolve(recipe), overrides)
    names = [v.name for v in r.variants]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"{recipe}: variants need unique names, got {names}")
    for n in names:
        if not _NAME.match(n) or n in (BASELINES, "random-init"):
            raise ConfigError(
                f"{recipe}: variant name {n!r}: letters, digits, '.', '_' and '-' only, "
                f"and not {BASELINES!r} or 'random-init'"
            )
    if not r.seeds or len(set(r.seeds)) != len(r.seeds):
        raise ConfigError(f"{recipe}: seeds {r.seeds} must be a non-empty list of distinct seeds")
    for v in r.variants:
        check_data(variant_data(r, v), f"{recipe}: variant {v.name}")
        train_config(r, v, r.seeds[0])
    eval_config(r, {})
    return r


def variant_data(r, v):
    """The DataRecipe of a variant: the recipe's [data] with the variant's `data` keys."""
    merged = _config.merged(dataclasses.asdict(r.data), v.data)
    return _config.from_dict(DataRecipe, merged, f"{r.name}: variant {v.name}: data")


def data_digest(d):
    """The name of a DataRecipe's dataset folder: 12 hex digits of a digest of its keys."""
    text = json.dumps(dataclasses.asdict(d), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def datasets(r, out):
    """{folder: DataRecipe} of every dataset of the recipe, once each, in the variants' order."""
    found = {}
    for v in r.variants:
        d = variant_data(r, v)
        found.setdefault(Path(out) / "data" / data_digest(d), d)
    return found


def dataset_worlds(d, folder):
    """[(World, its dataset folder)] of a DataRecipe's dataset in `folder`: the folder itself
    for one world, else world-<seed>/data/ beside that world's world.toml."""
    ws = data_worlds(d, folder)
    return [(w, w.root if w.world_seed is None else w.root / "data") for w in ws]


def runs(r, out):
    """Every Run of the recipe: variant by variant, then world, then seed."""
    out, found = Path(out), []
    for v in r.variants:
        folder = Path(out) / "data" / data_digest(variant_data(r, v))
        for w, data in dataset_worlds(variant_data(r, v), folder):
            for s in r.seeds:
                name = v.name + ("" if w.world_seed is None else f"-w{w.world_seed}")
                found.append(Run(v, w.world_seed, s, out / "runs" / f"{name}-s{s}", data))
    return found


def train_config(r, v, seed):
    """The TrainConfig of a variant's run of `seed`: the preset, then the recipe's [train], then
    the variant's `train` keys, table by table; always an appearance-only run (an image set has
    no voxel grids)."""
    for where, keys in (("train", r.train), (f"variant {v.name}: train", v.train)):
        if keys.get("modality", "appearance") != "appearance":
            raise ConfigError(
                f"{r.name}: {where}.modality = {keys['modality']!r}: the study trains "
                "appearance runs only (its real image sets have no voxel grids)"
            )
    keys = _config.merged(_config.merged(train_preset(r.train_preset), r.train), v.train)
    keys = {**keys, "seed": seed, "threads": r.threads, "modality": "appearance"}
    return _config.from_dict(TrainConfig, keys, f"{r.name}: variant {v.name}")


def eval_config(r, keys):
    """An EvalConfig of the recipe's evaluation settings with `keys` (an image set's)."""
    return load_eval_config(r.eval_preset or None, {**r.eval, **keys})


def image_sets(folder):
    """The real image sets in FOLDER, sorted by name: every subfolder holding a VPR-Bench ground
    truth, each opened (checked) now, so that a broken one stops the study before training."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(folder, "--real: no such folder (a folder of VPR-Bench image sets)")
    roots = sorted(p for p in folder.iterdir() if (p / GROUND_TRUTH).is_file())
    if not roots:
        hint = (
            " (it is one set itself: give the folder above it)"
            if (folder / GROUND_TRUTH).is_file()
            else ""
        )
        raise DataError(
            folder,
            "no image set here: --real takes a folder whose subfolders are VPR-Bench sets "
            f"(query/, ref/, {GROUND_TRUTH}){hint}",
        )
    sets = [open_image_set(p) for p in roots]
    for s in sets:
        if not s.has_match.any():
            raise DataError(s.root / GROUND_TRUTH, "no query has a true match")
    return sets
