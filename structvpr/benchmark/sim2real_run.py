"""Running the sim-to-real study (`structvpr benchmark sim2real --real FOLDER --out DIR`): its
datasets generated, its variants trained with every seed, each run, its random initialisation
and the image baselines scored on every real image set, then the report (sim2real_report); or
the report alone again from the stored evaluations (rebuild_report). The steps go through
structvpr.pipeline, each timed into DIR/times.json and logged to DIR/log.txt.

DIR/recipe.toml                 the recipe as resolved (a rerun with another one is refused)
DIR/machine.json                the CPUs it ran on
DIR/data/<digest>/              a dataset (data.toml: its data recipe; inputs.json: generated)
DIR/runs/<variant>-s<seed>/     the training runs (-w<world>- between with several worlds)
DIR/eval/<set>/<variant>/       eval.images' report of a variant's runs and their random-init
DIR/eval/<set>/baselines/       eval.images' report of the image baselines
DIR/report/                     report.md, results.json

A finished step is skipped on a rerun (a dataset by its inputs.json, a run by its model.pt, an
evaluation by its inputs.json: the models' and the image set's digests), so that a killed study
run again goes on where it stopped, and a finished one only writes its report again.
"""

import dataclasses
import hashlib
import json
import logging
import os
import platform
from pathlib import Path

from core import config as _config
from core import log
from core.errors import ConfigError, DataError
from core.files import write_json, write_text
from core.parallel import cores, run_jobs
from simworld.generate import GenerateConfig

from .. import pipeline
from .jobs import digest, read_json, train_job, world_recipe
from .recipe import outcome
from .sim2real import (
    BASELINES,
    Sim2RealRecipe,
    dataset_worlds,
    datasets,
    eval_config,
    image_sets,
    load,
    runs,
    train_config,
)
from .sim2real_report import write as write_report

logger = logging.getLogger(__name__)


def main(recipe, out, real, overrides=None, trust_run=False):
    """Runs (or resumes) the study of `recipe` scored on the image sets in folder `real`;
    returns the path of DIR/report/report.md. trust_run=True also reads runs whose files hold
    pickled objects (an older structvpr's; learning.checkpoint)."""
    r = recipe if isinstance(recipe, Sim2RealRecipe) else load(recipe, overrides)
    if not real:
        raise ConfigError(f"{r.name}: a sim2real recipe needs --real FOLDER (of image sets)")
    sets = image_sets(real)  # checked now, before an hour of training
    out = Path(out)
    _refuse_another(r, out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "recipe.toml", _config.dumps_toml(dataclasses.asdict(r)))
    with log.log_to(out):
        _note_machine(out, r.workers or cores())
        return _run(r, out, sets, trust_run)


def _refuse_another(r, out):
    if (out / "recipe.toml").is_file() and outcome(load(out / "recipe.toml")) != outcome(r):
        raise DataError(
            out / "recipe.toml",
            "this folder holds a study of another recipe; use another --out (or delete it)",
        )


def cpu_name():
    """The CPU's model name (/proc/cpuinfo), else what platform knows of it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _note_machine(out, workers):
    """DIR/machine.json: each CPU the study ran on (a resumed study may run on another)."""
    here = {"cpu": cpu_name(), "cores": os.cpu_count(), "workers": workers}
    seen = (read_json(out / "machine.json") or {}).get("machines", [])
    if here not in seen:
        write_json(out / "machine.json", {"machines": seen + [here]})


def _run(r, out, sets, trust_run):
    workers = r.workers or cores()
    data = datasets(r, out)
    steps = pipeline.Steps(
        f"sim2real {r.name}",
        total=sum(len(dataset_worlds(d, f)) for f, d in data.items())
        + 1
        + len(sets) * (len(r.variants) + 1)
        + 1,  # the datasets' worlds, training, each set's evaluations, the report
        times=read_json(out / "times.json") or {},
        times_file=out / "times.json",
    )
    for folder, d in data.items():
        _generate(steps, r, folder, d, workers)
    _train(steps, r, out, workers, trust_run)
    for s in sets:
        _evaluate(steps, r, out, s, workers, trust_run)
    report = steps.run("report", write_report, r, out, sets)
    logger.info(steps.summary())
    logger.info(f"sim2real {r.name}: report {report}")
    return report


def _generate(steps, r, folder, d, workers):
    """A dataset's traversals (each world's) and split.toml, where not generated before."""
    write_text(folder / "data.toml", _config.dumps_toml({"data": dataclasses.asdict(d)}))
    for w, data in dataset_worlds(d, folder):
        gen = GenerateConfig(
            world=world_recipe(d.world, w),
            conditions=list(d.conditions),
            out=str(data),
            spacing=d.spacing,
            distance=d.distance,
            resolution=tuple(d.resolution),
            seed=w.drive_seed,
            randomize=d.randomize,
            randomization=d.randomization,
            workers=workers,
            ray=r.ray,
            depth=False,  # appearance runs read images and poses only
        )
        # what the traversals are made of: not where they go nor where they run
        inputs = {
            **{
                k: v
                for k, v in dataclasses.asdict(gen).items()
                if k not in ("world", "out", "workers", "ray")
            },
            "world": d.world,
            "world_seed": w.world_seed,
        }
        n = len(d.conditions) + d.randomize
        name = f"generate {folder.name}" + (f" {w.label}" if w.label else "") + f" ({n} drives)"
        if read_json(data / "inputs.json") == as_json(inputs):
            steps.skip(name, f"done before ({data})")
            continue
        steps.run(name, pipeline.generate, gen)
        write_text(data / "split.toml", _config.dumps_toml({"split": dataclasses.asdict(r.split)}))
        write_json(data / "inputs.json", inputs)


def _train(steps, r, out, workers, trust_run):
    """Every variant x seed (x world) not trained yet, the longest first, a job each."""
    every = runs(r, out)
    todo = [x for x in every if not pipeline.trained(x.folder)]
    worlds = len({x.world_seed for x in every})
    name = f"train {len(r.variants)} variants x {len(r.seeds)} seeds" + (
        f" x {worlds} worlds" if worlds > 1 else ""
    )
    if not todo:
        steps.skip(name, "done before")
        return
    configs = [train_config(r, x.variant, x.seed) for x in todo]
    order = sorted(range(len(todo)), key=lambda k: -configs[k].appearance.iterations)
    jobs = [(configs[k], str(todo[k].data), str(todo[k].folder), trust_run) for k in order]
    labels = [todo[k].folder.name for k in order]
    steps.run(
        name,
        run_jobs,
        train_job,
        jobs,
        workers=r.train_workers or workers,
        labels=labels,
        ray=r.ray or None,
    )


def as_json(value):
    """`value` as JSON reads it back (tuples as lists): what a stored inputs.json compares to."""
    return json.loads(json.dumps(value))


def set_digest(image_set):
    """sha256 over an image set's ground truth and its images' names and sizes."""
    h = hashlib.sha256((image_set.root / "ground_truth_new.npy").read_bytes())
    for p in image_set.query_paths + image_set.ref_paths:
        h.update(f"{p.parent.name}/{p.name}:{p.stat().st_size}\n".encode())
    return h.hexdigest()


def eval_folder(out, image_set, name):
    """DIR/eval/<set>/<name>: a variant's evaluation on a set, or the baselines' (BASELINES)."""
    return Path(out) / "eval" / image_set.name / name


def _evaluate(steps, r, out, image_set, workers, trust_run):
    """A set's evaluations: each variant's runs with their random-init (eval.sim_to_real's
    study), then the baselines; each where not done before from the same models and images."""
    images = set_digest(image_set)
    every = runs(r, out)
    for v in r.variants:
        mine = [x.folder for x in every if x.variant.name == v.name]
        keys = {"runs": [f"sim={p}" for p in mine], "study": "sim-to-real", "baselines": []}
        inputs = {"models": {p.name: digest([p / "model.pt"]) for p in mine}, "images": images}
        _evaluate_one(steps, r, out, image_set, v.name, keys, inputs, workers, trust_run)
    keys = {"runs": [], "study": ""}
    inputs = {"baselines": dataclasses.asdict(eval_config(r, {})), "images": images}
    _evaluate_one(steps, r, out, image_set, BASELINES, keys, inputs, workers, trust_run)


def _evaluate_one(steps, r, out, image_set, name, keys, inputs, workers, trust_run):
    target = eval_folder(out, image_set, name)
    step = f"evaluate {image_set.name}: {name}"
    done = (target / "metrics.json").is_file() and (target / "distances.npz").is_file()
    if done and read_json(target / "inputs.json") == as_json(inputs):
        steps.skip(step, f"done before ({target})")
        return
    ecfg = eval_config(
        r, {**keys, "images": str(image_set.root), "out": str(target), "workers": workers}
    )
    steps.run(step, pipeline.evaluate_images, ecfg, trust_run)
    write_json(target / "inputs.json", inputs)


def rebuild_report(recipe, out, real, overrides=None):
    """Writes DIR/report/ again from the stored evaluations of a finished study folder on the
    sets in `real`, running no step; returns the path of its report.md."""
    out = Path(out)
    if not (out / "recipe.toml").is_file():
        raise DataError(out / "recipe.toml", "no study in this folder (its recipe.toml is missing)")
    stored = load(out / "recipe.toml")
    r = recipe if isinstance(recipe, Sim2RealRecipe) else load(recipe, overrides)
    if outcome(stored) != outcome(r):
        raise DataError(
            out / "recipe.toml", f"this folder holds a study of another recipe than {r.name}"
        )
    if not real:
        raise ConfigError(f"{r.name}: --report-only of a sim2real recipe needs --real FOLDER")
    sets = image_sets(real)
    missing = [
        eval_folder(out, s, name) / "metrics.json"
        for s in sets
        for name in [v.name for v in stored.variants] + [BASELINES]
        if not (eval_folder(out, s, name) / "metrics.json").is_file()
    ]
    if missing:
        raise DataError(
            missing[0],
            f"not evaluated yet ({len(missing)} evaluations missing): run the study without "
            "--report-only to finish it",
        )
    with log.log_to(out):
        return write_report(stored, out, sets)
