"""`structvpr benchmark RECIPE --out DIR`: the paper's whole protocol from one recipe.

A recipe (scenes/benchmarks/<name>.toml, a BenchmarkRecipe) names the world, the traversals
(conditions, drive seed, spacing, resolution), the geographic split, the reconstruction, the
grids, the training preset and the runs, the seeds and the evaluation. The benchmark runs

    generate -> reconstruct -> voxelize (every grid) -> train (every run x seed) -> evaluate (per seed)
    -> DIR/report/report.md (means and spreads over the seeds, the paper's findings one by one)

through each stage's own `main`, so a killed benchmark resumes where it stopped: run the same
command again. Runs whose branches were trained alike by another run (`branches_from`) only
train their compound stage.

DIR/recipe.toml        the recipe as resolved (a rerun with another recipe is refused)
DIR/data/              the dataset (split.toml: the recipe's split)
DIR/runs/<run>-s<seed> the training runs
DIR/eval/seed-<seed>/  evaluate's report for the runs and baselines of one seed
DIR/report/            report.md, results.json, dimension.png

A recipe with several worlds (`[data] world_seeds`) runs all of it once per world, each in
DIR/world-<seed>/ (its world.toml, data/, runs/, eval/); the report pools them.
"""

import dataclasses
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

from core import config as _config
from core.config import SEED_MAX, WORKERS_MAX, choice, range_of, ranged, within
from core.errors import ConfigError, DataError
from core.files import write_json, write_text
from learning.cli import add_trust_run
from learning.config import SplitConfig, TrainConfig
from learning.networks import FUSIONS, MODALITIES
from recon.reconstruct import BACKENDS
from recon.voxelize import BOX_RANGE, KEYFRAMES_RANGE, SHAPE_RANGE
from simworld.generate import GenerateConfig

RECIPES = Path(__file__).resolve().parent.parent / "scenes" / "benchmarks"
GRID_KINDS = ("bo", "so", "ptc")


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
    threads: int = within(
        1, range_of(TrainConfig, "threads")
    )  # torch threads of each training process
    train_workers: int = ranged(
        0, 0, WORKERS_MAX
    )  # training runs at once (0: `workers`; 1 on one GPU)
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


def load_recipe(recipe, overrides=None):
    r = _config.load(BenchmarkRecipe, resolve(recipe), overrides)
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
    d = r.data
    if d.drive_seeds and len(d.drive_seeds) != len(d.world_seeds):
        raise ConfigError(
            f"{recipe}: data.drive_seeds {d.drive_seeds} must give one drive seed per world "
            f"seed {d.world_seeds}"
        )
    if len(set(d.world_seeds)) != len(d.world_seeds):
        raise ConfigError(f"{recipe}: data.world_seeds {d.world_seeds} repeats a world")
    from eval.protocol import load_config as load_eval_config

    for x in r.runs:  # the training and evaluation configs load now, not after hours of generating
        train_config(r, x, r.seeds[0], ".")
    load_eval_config(r.eval_preset or None, r.eval)
    return r


def worlds(recipe, out):
    """The recipe's worlds, in order: one World a world seed, or the recipe's one world in DIR."""
    d, out = recipe.data, Path(out)
    if not d.world_seeds:
        return [World("", out, None, d.seed)]
    drives = d.drive_seeds or [d.seed] * len(d.world_seeds)
    return [World(f"world {w}", out / f"world-{w}", w, s) for w, s in zip(d.world_seeds, drives)]


def world_recipe(recipe, world):
    """The world recipe a World is generated from: the named one, or a copy of it under the
    World's seed written to its folder (generate reads recipes from files)."""
    from simworld import recipe as world_recipes

    if world.world_seed is None:
        return recipe.data.world
    w = world_recipes.load(recipe.data.world)
    w.seed = world.world_seed
    path = world.root / "world.toml"
    world.root.mkdir(parents=True, exist_ok=True)
    write_text(path, _config.dumps_toml(dataclasses.asdict(w)))
    return str(path)


def shape_of(recipe, run):
    """The voxels of a run's grids: its own grid_shape, else the recipe's."""
    return tuple(run.grid_shape or recipe.grids.shape)


def shape_text(shape):
    """A grid shape as the names and reports write it: 32x32x16."""
    return "x".join(map(str, shape))


def grid_spec(recipe, grid, shape):
    """The GridSpec a run of `grid` (bo / so / ptc / gt) at `shape` reads."""
    from recon.grids import GridSpec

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


def train_config(recipe, run, seed, out):
    import tomllib

    from learning.config import TrainConfig, preset_path

    path = Path(recipe.train_preset)
    path = path if path.is_file() else preset_path(recipe.train_preset)
    try:
        preset = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: training preset {recipe.train_preset!r}: {e}") from None
    # the preset, then the recipe's [train], then the run's own keys, table by table
    cfg = _config.from_dict(
        TrainConfig,
        _config.merged(
            _config.merged(preset, recipe.train),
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


def waves(runs):
    """The runs in waves of independent ones: a run reusing another's branches trains in a wave
    after that run's (runs name only runs listed before them, see load_recipe)."""
    depth = {}
    for x in runs:
        depth[x.name] = depth[x.branches_from] + 1 if x.branches_from else 0
    return [[x for x in runs if depth[x.name] == d] for d in range(max(depth.values()) + 1)]


def _own_iterations(recipe, run, cfg):
    """Iterations of the stages a run trains itself: a run on another's branches reuses its
    appearance stage and, on the same grid, its structure stage (an estimate for the order of
    the jobs; learning.train.reused_branches decides)."""
    from learning.train import stages_of

    src = next((x for x in recipe.runs if x.name == run.branches_from), None)
    same_grid = src is not None and (src.grid, shape_of(recipe, src)) == (
        run.grid,
        shape_of(recipe, run),
    )
    reused = set() if src is None else {"appearance"} | ({"structure"} if same_grid else set())
    return sum(getattr(cfg, stage).iterations for stage in stages_of(cfg) if stage not in reused)


def _digest(paths):
    """sha256 over the files' names and bytes: what a run or an evaluation was made from."""
    h = hashlib.sha256()
    for p in paths:
        h.update(Path(p).name.encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _run_inputs(cfg, data):
    """The grid files a run reads and the model it takes its branches from (their digests)."""
    inputs = {"grids": _digest(sorted(Path(data).glob(f"*/grids/{cfg.data.grid}.npz")))}
    if cfg.branches_from:
        inputs["branches_from"] = _digest([Path(cfg.branches_from) / "model.pt"])
    return inputs


def _train_job(job):
    """One training run (a core.parallel job): resumes a cut one, skips a finished one, and
    trains again from the start one whose grids or reused branches changed since (run/inputs.json;
    a run without that record is of an older benchmark and is trained again too)."""
    from learning import train_main

    cfg, data, run, trust_run = job
    run = Path(run)
    inputs = _run_inputs(cfg, data)
    if run.exists() and _read_json(run / "inputs.json") != inputs:
        _log(
            f"{run}: its grids or reused branches changed since it was trained (or it has no "
            f"inputs.json): training it again from the start"
        )
        shutil.rmtree(run)
    if (run / "model.pt").is_file():
        return str(run)
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / "inputs.json", inputs)
    train_main(cfg, data, run, resume=True, log=_log, trust_run=trust_run)
    return str(run)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def rebuild_report(recipe, out, log=None, overrides=None):
    """Writes DIR/report/ again from the stored metrics of a finished (or cut) benchmark folder,
    with this version's statistics, running no stage; returns the path of its report.md."""
    from . import benchmark_report

    out = Path(out)
    if not (out / "recipe.toml").is_file():
        raise DataError(
            out / "recipe.toml", "no benchmark in this folder (its recipe.toml is missing)"
        )
    stored = load_recipe(out / "recipe.toml")
    r = recipe if isinstance(recipe, BenchmarkRecipe) else load_recipe(recipe, overrides)
    if _outcome(stored) != _outcome(r):
        raise DataError(
            out / "recipe.toml", f"this folder holds a benchmark of another recipe than {r.name}"
        )
    missing = [
        str(w.root / "eval" / f"seed-{s}" / "metrics.json")
        for w in worlds(stored, out)
        for s in stored.seeds
        if not (w.root / "eval" / f"seed-{s}" / "metrics.json").is_file()
    ]
    if missing:
        raise DataError(
            missing[0],
            f"not evaluated yet ({len(missing)} world x seed evaluations missing): run "
            "the benchmark without --report-only to finish it",
        )
    return benchmark_report.write(stored, out, log or _log)


def main(recipe, out, log=None, overrides=None, trust_run=False):
    """Runs (or resumes) the benchmark; returns the path of DIR/report/report.md. trust_run=True
    also reads runs whose files hold pickled objects (an older structvpr's; learning.checkpoint)."""
    from core.parallel import cores, run_jobs
    from eval import evaluate_main
    from recon import ReconstructConfig, VoxelizeConfig, reconstruct_main, voxelize_all
    from simworld import generate
    from simworld.traversal import open_dataset

    r = recipe if isinstance(recipe, BenchmarkRecipe) else load_recipe(recipe, overrides)
    log = log or _log
    out = Path(out)
    workers = r.workers or cores()
    text = _config.dumps_toml(dataclasses.asdict(r))
    if (out / "recipe.toml").is_file() and _outcome(load_recipe(out / "recipe.toml")) != _outcome(
        r
    ):
        raise DataError(
            out / "recipe.toml",
            "this folder holds a benchmark of another recipe; use another --out (or delete it)",
        )
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "recipe.toml", text)
    times = _read_json(out / "times.json") or {}
    ws = worlds(r, out)
    total = (
        len(ws) * (1 + len(r.seeds)) + 4
    )  # generate a world, 3 stages, evaluate a seed, the report
    counter = iter(range(1, total + 1))

    def step(name, fn, world=None):
        name = f"{world.label}: {name}" if world is not None and world.label else name
        log(f"benchmark {r.name}: [{next(counter)}/{total}] {name}")
        t0 = time.perf_counter()
        result = fn()
        times[name] = times.get(name, 0.0) + time.perf_counter() - t0
        write_text(out / "times.json", json.dumps(times, indent=1))
        return result

    d = r.data
    for w in ws:
        data = w.root / "data"
        gen = generate.GenerateConfig(
            world=world_recipe(r, w),
            conditions=list(d.conditions),
            out=str(data),
            spacing=d.spacing,
            distance=d.distance,
            resolution=tuple(d.resolution),
            seed=w.drive_seed,
            workers=workers,
            ray=r.ray,
        )
        step(f"generate {len(d.conditions)} traversals of {d.world}", lambda: generate.main(gen), w)
        write_text(data / "split.toml", _config.dumps_toml({"split": dataclasses.asdict(r.split)}))
    traversals = [t for w in ws for t in open_dataset(w.root / "data")]
    labels = [_world_label(w, t.name) for w in ws for t in open_dataset(w.root / "data")]
    step(
        f"reconstruct ({r.backend})",
        lambda: run_jobs(
            reconstruct_main,
            [
                ReconstructConfig(traversal=str(t.path), backend=r.backend, quiet=True)
                for t in traversals
            ],
            workers=workers,
            labels=labels,
            ray=r.ray or None,
        ),
    )
    specs = grid_specs(r)
    vox = [
        VoxelizeConfig(
            traversal=str(t.path),
            kind=s.kind,
            source=s.source,
            box=s.box,
            shape=s.shape,
            keyframes=s.keyframes,
            preview=False,
            quiet=True,
        )
        for s in specs
        for t in traversals
    ]
    # named as before for the recipe's own shape (times.json keeps the step names)
    kinds = [
        ("gt" if s.source == "gt" else s.kind)
        + ("" if s.shape == tuple(r.grids.shape) else " " + shape_text(s.shape))
        for s in specs
    ]
    step(
        f"voxelize ({', '.join(kinds)})",
        lambda: voxelize_all(
            vox,
            workers=workers,
            labels=[f"{c.kind}/{c.source} {lab}" for c, lab in zip(vox, labels * len(specs))],
            log=log,
            ray=r.ray or None,
        ),
    )

    def train_all():
        for wave in waves(r.runs):
            cases = [(w, x, s) for w in ws for s in r.seeds for x in wave]
            configs = [train_config(r, x, s, w.root) for w, x, s in cases]
            # longest first: the workers then finish a wave together instead of one of them
            # training the wave's last long run alone (the order does not change any result)
            order = sorted(
                range(len(cases)), key=lambda k: -_own_iterations(r, cases[k][1], configs[k])
            )
            jobs = [
                (
                    configs[k],
                    str(cases[k][0].root / "data"),
                    str(run_dir(cases[k][0].root, *cases[k][1:])),
                    trust_run,
                )
                for k in order
            ]
            run_jobs(
                _train_job,
                jobs,
                workers=r.train_workers or workers,
                labels=[_world_label(cases[k][0], Path(j[2]).name) for k, j in zip(order, jobs)],
                ray=r.ray or None,
            )

    step(
        f"train {len(r.runs)} runs x {len(r.seeds)} seeds"
        + (f" x {len(ws)} worlds" if len(ws) > 1 else ""),
        train_all,
    )

    for w in ws:
        for seed in r.seeds:
            ecfg, inputs = eval_config(r, w, seed, workers)
            target = Path(ecfg.out)
            if (target / "metrics.json").is_file() and _read_json(target / "inputs.json") == inputs:
                log(
                    f"benchmark {r.name}: [{next(counter)}/{total}] {w.label + ': ' if w.label else ''}"
                    f"evaluate seed {seed}: done before ({target})"
                )
                continue
            step(
                f"evaluate seed {seed}",
                lambda: evaluate_main(ecfg, log=log, trust_run=trust_run),
                w,
            )
            write_json(target / "inputs.json", inputs)
    from . import benchmark_report

    report = step("report", lambda: benchmark_report.write(r, out, log))
    log(f"benchmark {r.name}: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()))
    log(f"benchmark {r.name}: report {report}")
    return report


def _world_label(world, name):
    """A traversal's or run's name in the log: prefixed with its world where there are several."""
    return f"{world.label}/{name}" if world.label else name


def eval_config(r, w, seed, workers):
    """evaluate's config for one world's runs of one seed, and what it evaluates (the models'
    digests: an evaluation of the same models is not done again)."""
    from eval.protocol import load_config as load_eval_config

    runs = [run_dir(w.root, x, seed) for x in r.runs]
    ecfg = load_eval_config(
        r.eval_preset or None,
        {
            **r.eval,
            "runs": [str(p) for p in runs],
            "data": str(w.root / "data"),
            "out": str(w.root / "eval" / f"seed-{seed}"),
            "workers": workers,
            "ray": r.ray,
        },
    )
    for b in ("netvlad", "densevlad", "mpf"):  # the learned / fitted baselines: one per seed
        setattr(ecfg, b, {**getattr(ecfg, b), "seed": seed})
    return ecfg, {"models": {p.name: _digest([p / "model.pt"]) for p in runs}}


def _outcome(recipe):
    """What the results depend on: the recipe but where it runs (workers, Ray)."""
    return {
        k: v
        for k, v in dataclasses.asdict(recipe).items()
        if k not in ("workers", "train_workers", "ray")
    }


def register(sub):
    p = sub.add_parser(
        "benchmark",
        help="the synthetic benchmark: the whole protocol from one recipe",
        description="generate -> reconstruct -> voxelize -> train every run with every seed "
        "-> evaluate -> DIR/report/report.md, from a recipe in "
        "scenes/benchmarks (cpu: sized for 90 minutes on 2 idle cores; tiny: minutes; "
        "paper: a GPU job). Resumable: run it again after a kill.",
    )
    p.add_argument(
        "recipe", help="a recipe name in scenes/benchmarks (tiny, cpu, paper) or a TOML path"
    )
    p.add_argument("--out", required=True, help="benchmark folder")
    p.add_argument(
        "--workers", type=int, help="processes (default: the recipe's; 0 = one per core)"
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the traversals of generate / reconstruct / voxelize, the training runs and "
        "the descriptors of evaluate as tasks on this Ray cluster (or auto: a local one); "
        "the folder must be on a path every node sees",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite DIR/report from the stored metrics of every world and seed, running no stage "
        "(a finished folder's report with this version's statistics)",
    )
    add_trust_run(p)
    p.set_defaults(func=main_cli)


def main_cli(args):
    overrides = {"workers": args.workers, "ray": args.ray}
    if args.report_only:
        rebuild_report(args.recipe, args.out, overrides=overrides)
    else:
        main(args.recipe, args.out, overrides=overrides, trust_run=args.trust_run)
    return 0  # main returns the report's path, which sys.exit would print and exit 1 on
