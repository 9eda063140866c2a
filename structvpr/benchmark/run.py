"""Running a benchmark: every stage of its recipe in order through structvpr.pipeline, each step
timed into DIR/times.json and logged to DIR/log.txt, then its report; or the report alone again
from the stored metrics (rebuild_report)."""

import dataclasses
import logging
from pathlib import Path

from core import config as _config
from core import log
from core.errors import DataError
from core.files import write_json, write_text
from core.parallel import cores, run_jobs
from simworld.generate import GenerateConfig

from .. import pipeline
from .jobs import eval_config, read_json, train_job, train_jobs, waves, world_label, world_recipe
from .recipe import BenchmarkRecipe, grid_specs, load_recipe, outcome, shape_text, worlds
from .report import write as write_report

logger = logging.getLogger(__name__)


def main(recipe, out, overrides=None, trust_run=False):
    """Runs (or resumes) the benchmark; returns the path of DIR/report/report.md. trust_run=True
    also reads runs whose files hold pickled objects (an older structvpr's; learning.checkpoint)."""
    r = recipe if isinstance(recipe, BenchmarkRecipe) else load_recipe(recipe, overrides)
    out = Path(out)
    if (out / "recipe.toml").is_file() and outcome(load_recipe(out / "recipe.toml")) != outcome(r):
        raise DataError(
            out / "recipe.toml",
            "this folder holds a benchmark of another recipe; use another --out (or delete it)",
        )
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "recipe.toml", _config.dumps_toml(dataclasses.asdict(r)))
    with log.log_to(out):
        return _run(r, out, trust_run)


def _run(r, out, trust_run):
    workers = r.workers or cores()
    ws = worlds(r, out)
    steps = pipeline.Steps(
        f"benchmark {r.name}",
        total=len(ws) * (1 + len(r.seeds))
        + 4,  # generate a world, 3 stages, evaluate a seed, report
        times=read_json(out / "times.json") or {},
        times_file=out / "times.json",
    )
    traversals, labels = _generate(steps, r, ws, workers)
    steps.run(
        f"reconstruct ({r.backend})",
        pipeline.reconstruct,
        traversals,
        labels,
        r.backend,
        workers,
        ray=r.ray or None,
        quiet=True,
    )
    _voxelize(steps, r, traversals, labels, workers)
    steps.run(
        f"train {len(r.runs)} runs x {len(r.seeds)} seeds"
        + (f" x {len(ws)} worlds" if len(ws) > 1 else ""),
        _train,
        r,
        ws,
        workers,
        trust_run,
    )
    _evaluate(steps, r, ws, workers, trust_run)
    report = steps.run("report", write_report, r, out)
    logger.info(steps.summary())
    logger.info(f"benchmark {r.name}: report {report}")
    return report


def _in(world, step):
    """A step's name, prefixed with its world where there are several."""
    return f"{world.label}: {step}" if world.label else step


def _generate(steps, r, ws, workers):
    """Every world's traversals and split.toml; (the traversals, their labels in the log)."""
    d = r.data
    traversals, labels = [], []
    for w in ws:
        data = w.root / "data"
        gen = GenerateConfig(
            world=world_recipe(d.world, w),
            conditions=list(d.conditions),
            randomize=d.randomize,
            randomization=d.randomization,
            out=str(data),
            spacing=d.spacing,
            distance=d.distance,
            resolution=tuple(d.resolution),
            seed=w.drive_seed,
            workers=workers,
            ray=r.ray,
        )
        found = steps.run(
            _in(w, f"generate {len(d.conditions)} traversals of {d.world}"), pipeline.generate, gen
        )
        write_text(data / "split.toml", _config.dumps_toml({"split": dataclasses.asdict(r.split)}))
        traversals += found
        labels += [world_label(w, t.name) for t in found]
    return traversals, labels


def _voxelize(steps, r, traversals, labels, workers):
    specs = grid_specs(r)
    # named as before for the recipe's own shape (times.json keeps the step names)
    kinds = [
        ("gt" if s.source == "gt" else s.kind)
        + ("" if s.shape == tuple(r.grids.shape) else " " + shape_text(s.shape))
        for s in specs
    ]
    steps.run(
        f"voxelize ({', '.join(kinds)})",
        pipeline.voxelize,
        traversals,
        labels,
        [dataclasses.asdict(s) for s in specs],
        workers,
        ray=r.ray or None,
        preview=False,
        quiet=True,
    )


def _train(r, ws, workers, trust_run):
    """Every run x seed x world, wave by wave (a run on another's branches after that run)."""
    for wave in waves(r.runs):
        jobs, labels = train_jobs(r, wave, ws, trust_run)
        run_jobs(
            train_job, jobs, workers=r.train_workers or workers, labels=labels, ray=r.ray or None
        )


def _evaluate(steps, r, ws, workers, trust_run):
    """Each world's runs of each seed, where not evaluated before from the same models."""
    for w in ws:
        for seed in r.seeds:
            ecfg, inputs = eval_config(r, w, seed, workers)
            target = Path(ecfg.out)
            name = _in(w, f"evaluate seed {seed}")
            if (target / "metrics.json").is_file() and read_json(target / "inputs.json") == inputs:
                steps.skip(name, f"done before ({target})")
                continue
            steps.run(name, pipeline.evaluate, ecfg, trust_run)
            write_json(target / "inputs.json", inputs)


def rebuild_report(recipe, out, overrides=None):
    """Writes DIR/report/ again from the stored metrics of a finished (or cut) benchmark folder,
    with this version's statistics, running no stage; returns the path of its report.md."""
    out = Path(out)
    if not (out / "recipe.toml").is_file():
        raise DataError(
            out / "recipe.toml", "no benchmark in this folder (its recipe.toml is missing)"
        )
    stored = load_recipe(out / "recipe.toml")
    r = recipe if isinstance(recipe, BenchmarkRecipe) else load_recipe(recipe, overrides)
    if outcome(stored) != outcome(r):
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
    with log.log_to(out):
        return write_report(stored, out)
