"""A benchmark's recipe (scenes/benchmarks/<name>.toml): its dataclasses, how it loads, and what
follows from it alone: its worlds, the grids its runs read, and each run's training config. A
recipe says which kind it is (`kind`: "benchmark", the default, or "sim2real", whose recipe is
structvpr.benchmark.sim2real's)."""

import dataclasses
import tomllib
from pathlib import Path

from core import config as _config
from core.config import SEED_MAX, WORKERS_MAX, choice, range_of, ranged, within
from core.errors import ConfigError
from core.voxels import BOX_RANGE, KEYFRAMES_RANGE, SHAPE_RANGE, GridSpec
from eval.config import load_config as load_eval_config
from learning.config import SplitConfig, TrainConfig, preset_path
from learning.networks import FUSIONS, MODALITIES
from recon.reconstruct import BACKENDS
from simworld.generate import GenerateConfig

RECIPES = Path(__file__).resolve().parent.parent.parent / "scenes" / "benchmarks"
GRID_KINDS = ("bo", "so", "ptc")
KINDS = ("benchmark", "sim2real")


@dataclasses.dataclass
class DataRecipe:
    world: str = "default"
    conditions: list[str] = dataclasses.field(default_factory=lambda: ["summer-sun", "winter-snow"])
    seed: int = ranged(0, 0, SEED_MAX)  # drive seeds: lane offset, speed, stops, noise
    spacing: float = within(1.0, range_of(GenerateConfig, "spacing"))  # metres between frames
    # metres driven (default: one lap of the route)
    distance: float | None = within(None, range_of(GenerateConfig, "distance"))
    resolution: tuple[int, int] = within((320, 240), range_of(GenerateConfig, "resolution"))
    # several worlds: the recipe's world under each of these seeds (buildings, trees, furniture),
    # every stage once per world; [] : the world as its recipe has it, in DIR itself
    world_seeds: list[int] = ranged([], 0, SEED_MAX)
    drive_seeds: list[int] = ranged([], 0, SEED_MAX)  # one per world ([] : `seed`)
    # and this many traversals more, their conditions drawn from `randomization`
    randomize: int = within(0, range_of(GenerateConfig, "randomize"))
    randomization: str = "default"  # a spec in scenes/randomize (default, wide) or a TOML path


@dataclasses.dataclass
class World:
    """One world of a benchmark: its folder (data/, runs/, eval/) and seeds; label "" for the
    one world of a recipe without world_seeds (the folder is DIR)."""

    label: str
    root: Path
    world_seed: int | None
    drive_seed: int


@dataclasses.dataclass
class GridRecipe:
    box: tuple[float, float, float] = within((40.0, 40.0, 20.0), BOX_RANGE)
    shape: tuple[int, int, int] = within((32, 32, 16), SHAPE_RANGE)
    keyframes: int = within(10, KEYFRAMES_RANGE)


@dataclasses.dataclass
class RunRecipe:
    """One training run, trained once per seed. grid: a kind (bo, so, ptc) of the reconstruction's
    grids, or "gt" for binary occupancy of the simulator's structure (the upper bound);
    grid_shape: voxels of its grids where not the recipe's [grids] shape (a resolution study)."""

    name: str = "concat"
    modality: str = choice("composite", *MODALITIES)
    fusion: str = choice("concat", *FUSIONS)
    dim_f: int = within(0, range_of(TrainConfig, "dim_f"))
    grid: str = choice("bo", *GRID_KINDS, "gt")
    grid_shape: tuple[int, ...] = within((), SHAPE_RANGE)  # () : the recipe's
    branches_from: str = ""  # another run of the recipe: reuse its branch stages
    train: dict = dataclasses.field(default_factory=dict)  # TrainConfig keys for this run alone


@dataclasses.dataclass
class BenchmarkRecipe:
    kind: str = choice("benchmark", "benchmark")  # "sim2real": structvpr.benchmark.sim2real's
    name: str = "benchmark"
    data: DataRecipe = dataclasses.field(default_factory=DataRecipe)
    split: SplitConfig = dataclasses.field(default_factory=SplitConfig)
    backend: str = choice("stereo-dso", *BACKENDS)
    grids: GridRecipe = dataclasses.field(default_factory=GridRecipe)
    train_preset: str = "cpu-small"  # learning/presets/<name>.toml, or a path
    train: dict = dataclasses.field(default_factory=dict)  # keys of TrainConfig over the preset
    runs: list[RunRecipe] = dataclasses.field(default_factory=lambda: [RunRecipe()])
    seeds: list[int] = ranged([0, 1, 2], 0, SEED_MAX)
    eval_preset: str = "cpu-small"  # eval/presets/<name>.toml, a path, or "": the paper's
    eval: dict = dataclasses.field(default_factory=dict)  # keys of EvalConfig over the preset
    workers: int = ranged(0, 0, WORKERS_MAX)  # processes (0: one per core)
    # torch threads of each training process
    threads: int = within(1, range_of(TrainConfig, "threads"))
    # training runs at once (0: `workers`; 1 on one GPU)
    train_workers: int = ranged(0, 0, WORKERS_MAX)
    ray: str = ""  # a Ray cluster ("auto": a local one) for every stage's tasks


def resolve(recipe):
    """scenes/benchmarks/<recipe>.toml for a bare name, else the path."""
    p = Path(recipe)
    if not p.exists() and (RECIPES / f"{recipe}.toml").is_file():
        return RECIPES / f"{recipe}.toml"
    if not p.is_file():
        raise ConfigError(
            f"{recipe}: no such benchmark recipe (names: "
            f"{', '.join(sorted(q.stem for q in RECIPES.glob('*.toml')))})"
        )
    return p


def recipe_kind(recipe):
    """The kind a recipe (a name or path) says it is: its `kind` key, "benchmark" without one."""
    path = resolve(recipe)
    kind = _config.read(path).get("kind", "benchmark")
    if kind not in KINDS:
        raise ConfigError(f"{path}.kind: {kind!r} is not one of {', '.join(KINDS)}")
    return kind


def load_recipe(recipe, overrides=None):
    """The BenchmarkRecipe of a name or path, checked, and its training and evaluation configs
    loaded once: a bad key fails now, not after hours of generating."""
    kind = recipe_kind(recipe)
    if kind != "benchmark":
        raise ConfigError(
            f"{recipe}: a {kind} recipe, not a benchmark's: run it as `structvpr benchmark "
            f"{recipe} --real FOLDER --out DIR`"
        )
    r = _config.load(BenchmarkRecipe, resolve(recipe), overrides)
    _check_runs(r, recipe)
    check_data(r.data, recipe)
    for x in r.runs:
        train_config(r, x, r.seeds[0], ".")
    load_eval_config(r.eval_preset or None, r.eval)
    return r


def check_data(d, recipe):
    """ConfigError unless a DataRecipe's world and drive seeds pair up and it has traversals."""
    if d.drive_seeds and len(d.drive_seeds) != len(d.world_seeds):
        raise ConfigError(
            f"{recipe}: data.drive_seeds {d.drive_seeds} must give one drive seed per world "
            f"seed {d.world_seeds}"
        )
    if len(set(d.world_seeds)) != len(d.world_seeds):
        raise ConfigError(f"{recipe}: data.world_seeds {d.world_seeds} repeats a world")
    if not d.conditions and not d.randomize:
        raise ConfigError(f"{recipe}: data.conditions is empty and data.randomize is 0")


def _check_runs(r, recipe):
    names = [x.name for x in r.runs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{recipe}: run names must be unique, got {names}")
    for x in r.runs:
        if x.grid_shape and len(x.grid_shape) != 3:
            raise ConfigError(
                f"{recipe}: run {x.name}: grid_shape {list(x.grid_shape)} is not three voxel counts"
            )
        if x.branches_from and x.branches_from not in names[: names.index(x.name)]:
            raise ConfigError(
                f"{recipe}: run {x.name}: branches_from {x.branches_from!r} must name a run "
                "listed before it"
            )
    if not r.seeds:
        raise ConfigError(f"{recipe}: seeds is empty")


def outcome(recipe):
    """What the results depend on: the recipe but where it runs (workers, Ray)."""
    return {
        k: v
        for k, v in dataclasses.asdict(recipe).items()
        if k not in ("workers", "train_workers", "ray")
    }


def worlds(recipe, out):
    """The recipe's worlds, in order: one World a world seed, or the recipe's one world in DIR."""
    return data_worlds(recipe.data, out)


def data_worlds(d, out):
    """The worlds of a DataRecipe in folder `out`: `out`/world-<seed> a world seed, or `out`."""
    out = Path(out)
    if not d.world_seeds:
        return [World("", out, None, d.seed)]
    drives = d.drive_seeds or [d.seed] * len(d.world_seeds)
    return [World(f"world {w}", out / f"world-{w}", w, s) for w, s in zip(d.world_seeds, drives)]


def shape_of(recipe, run):
    """The voxels of a run's grids: its own grid_shape, else the recipe's."""
    return tuple(run.grid_shape or recipe.grids.shape)


def shape_text(shape):
    """A grid shape as the names and reports write it: 32x32x16."""
    return "x".join(map(str, shape))


def grid_spec(recipe, grid, shape):
    """The GridSpec a run of `grid` (bo / so / ptc / gt) at `shape` reads."""
    g = recipe.grids
    kind, source = ("bo", "gt") if grid == "gt" else (grid, recipe.backend)
    return GridSpec(kind, g.box, tuple(shape), g.keyframes, source)


def grid_specs(recipe):
    """Every grid the recipe's runs read, once each, in the order bo, so, ptc, gt."""
    order = GRID_KINDS + ("gt",)
    wanted = sorted(
        {(x.grid, shape_of(recipe, x)) for x in recipe.runs},
        key=lambda k: (order.index(k[0]), k[1] != tuple(recipe.grids.shape), k[1]),
    )
    return [grid_spec(recipe, kind, shape) for kind, shape in wanted]


def run_dir(out, run, seed):
    return Path(out) / "runs" / f"{run.name}-s{seed}"


def train_preset(name):
    """The keys of a training preset: learning/presets/<name>.toml, or a path."""
    path = Path(name)
    path = path if path.is_file() else preset_path(name)
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: training preset {name!r}: {e}") from None


def train_config(recipe, run, seed, out):
    """The TrainConfig of one run and seed in the world folder `out`: the preset, then the
    recipe's [train], then the run's own keys, table by table."""
    cfg = _config.from_dict(
        TrainConfig,
        _config.merged(
            _config.merged(train_preset(recipe.train_preset), recipe.train),
            {
                **run.train,
                "seed": seed,
                "threads": recipe.threads,
                "modality": run.modality,
                "fusion": run.fusion,
                "dim_f": run.dim_f,
            },
        ),
        f"{recipe.name}: run {run.name}",
    )
    cfg.data.grid = grid_spec(recipe, run.grid, shape_of(recipe, run)).name
    if run.branches_from:
        src = next(r for r in recipe.runs if r.name == run.branches_from)
        cfg.branches_from = str(run_dir(out, src, seed))
    return cfg
