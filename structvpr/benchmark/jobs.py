"""The jobs of a benchmark beyond the pipeline's own: a world recipe under its seed, the training
runs in waves and longest first, each run trained again when what it was made from changed, and
each seed's evaluation config with what it evaluates."""

import dataclasses
import hashlib
import json
import logging
import shutil
from pathlib import Path

from core import config as _config
from core.files import write_json, write_text
from eval.config import load_config as load_eval_config
from learning.config import stages_of
from simworld import recipe as world_recipes

from .. import pipeline
from .recipe import run_dir, shape_of, train_config

logger = logging.getLogger(__name__)


def world_recipe(name, world):
    """The world recipe a World is generated from: `name` (a world recipe's name or path), or a
    copy of it under the World's seed written to its folder (generate reads recipes from files)."""
    if world.world_seed is None:
        return name
    w = world_recipes.load(name)
    w.seed = world.world_seed
    path = world.root / "world.toml"
    world.root.mkdir(parents=True, exist_ok=True)
    write_text(path, _config.dumps_toml(dataclasses.asdict(w)))
    return str(path)


def world_label(world, name):
    """A traversal's or run's name in the log: prefixed with its world where there are several."""
    return f"{world.label}/{name}" if world.label else name


def waves(runs):
    """The runs in waves of independent ones: a run reusing another's branches trains in a wave
    after that run's (runs name only runs listed before them, see load_recipe)."""
    depth = {}
    for x in runs:
        depth[x.name] = depth[x.branches_from] + 1 if x.branches_from else 0
    return [[x for x in runs if depth[x.name] == d] for d in range(max(depth.values()) + 1)]


def own_iterations(recipe, run, cfg):
    """Iterations of the stages a run trains itself: a run on another's branches reuses its
    appearance stage and, on the same grid, its structure stage (an estimate for the order of
    the jobs; learning.reuse.reused_branches decides)."""
    src = next((x for x in recipe.runs if x.name == run.branches_from), None)
    same_grid = src is not None and (src.grid, shape_of(recipe, src)) == (
        run.grid,
        shape_of(recipe, run),
    )
    reused = set() if src is None else {"appearance"} | ({"structure"} if same_grid else set())
    return sum(getattr(cfg, stage).iterations for stage in stages_of(cfg) if stage not in reused)


def train_jobs(recipe, wave, worlds, trust_run):
    """(jobs of train_job, their labels) of one wave in every world and seed, the longest first:
    the workers then finish a wave together instead of one of them training the wave's last
    long run alone (the order does not change any result)."""
    cases = [(w, x, s) for w in worlds for s in recipe.seeds for x in wave]
    configs = [train_config(recipe, x, s, w.root) for w, x, s in cases]
    order = sorted(
        range(len(cases)), key=lambda k: -own_iterations(recipe, cases[k][1], configs[k])
    )
    jobs, labels = [], []
    for k in order:
        w, x, s = cases[k]
        jobs.append((configs[k], str(w.root / "data"), str(run_dir(w.root, x, s)), trust_run))
        labels.append(world_label(w, run_dir(w.root, x, s).name))
    return jobs, labels


def digest(paths):
    """sha256 over the files' names and bytes: what a run or an evaluation was made from."""
    h = hashlib.sha256()
    for p in paths:
        h.update(Path(p).name.encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def read_json(path):
    """The JSON of a file, None where it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _run_inputs(cfg, data):
    """The grid files a run reads and the model it takes its branches from (their digests)."""
    inputs = {"grids": digest(sorted(Path(data).glob(f"*/grids/{cfg.data.grid}.npz")))}
    if cfg.branches_from:
        inputs["branches_from"] = digest([Path(cfg.branches_from) / "model.pt"])
    return inputs


def train_job(job):
    """One training run (a core.parallel job): resumes a cut one, skips a finished one, and
    trains again from the start one whose grids or reused branches changed since (run/inputs.json;
    a run without that record is of an older benchmark and is trained again too)."""
    cfg, data, run, trust_run = job
    run = Path(run)
    inputs = _run_inputs(cfg, data)
    if run.exists() and read_json(run / "inputs.json") != inputs:
        logger.info(
            f"{run}: its grids or reused branches changed since it was trained (or it has no "
            f"inputs.json): training it again from the start"
        )
        shutil.rmtree(run)
    if not pipeline.trained(run):
        run.mkdir(parents=True, exist_ok=True)
        write_json(run / "inputs.json", inputs)
    return pipeline.train(cfg, data, run, trust_run)


def eval_config(r, w, seed, workers):
    """evaluate's config for one world's runs of one seed, and what it evaluates (the models'
    digests: an evaluation of the same models is not done again)."""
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
    return ecfg, {"models": {p.name: digest([p / "model.pt"]) for p in runs}}
