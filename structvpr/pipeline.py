"""The steps that `structvpr demo` and `structvpr benchmark` chain: generate -> reconstruct ->
voxelize -> train -> evaluate (traversals, or an image set), each through its stage's own main,
so that a pipeline run again resumes where it stopped (every stage keeps its finished work), and
each logged and timed as it runs (Steps)."""

import json
import logging
import time
from pathlib import Path

from core.files import write_text
from core.parallel import run_jobs
from learning.train import train_main
from recon.reconstruct import ReconstructConfig
from recon.reconstruct import main as reconstruct_main
from recon.submaps import VoxelizeConfig
from recon.voxelize_jobs import voxelize_all
from simworld.generate import main as generate_main
from simworld.traversal import open_dataset

logger = logging.getLogger(__name__)


class Steps:
    """The steps of one pipeline run, each logged as it starts ("<prefix>: [k/total] <name>",
    or "<prefix>: --- <name> ---" without a total) and timed: `times` {name: seconds} adds up a
    step run more than once, and is written to `times_file` (JSON) after each step where given."""

    def __init__(self, prefix, total=None, times=None, times_file=None):
        self.prefix, self.total = prefix, total
        self.times = {} if times is None else times
        self.times_file = times_file
        self.started = 0

    def _head(self, name):
        if self.total is None:
            return f"{self.prefix}: --- {name} ---"
        self.started += 1
        return f"{self.prefix}: [{self.started}/{self.total}] {name}"

    def run(self, name, fn, *args, **kwargs):
        """fn(*args, **kwargs), as the step `name`."""
        logger.info(self._head(name))
        t0 = time.perf_counter()
        result = fn(*args, **kwargs)
        self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
        if self.times_file is not None:
            write_text(self.times_file, json.dumps(self.times, indent=1))
        return result

    def skip(self, name, why):
        """The step `name` found done: logged and counted, not run."""
        logger.info(f"{self._head(name)}: {why}")

    def summary(self):
        """'<prefix>: generate 12 s, ...': the time of every step."""
        return f"{self.prefix}: " + ", ".join(f"{k} {v:.0f} s" for k, v in self.times.items())


def generate(config):
    """The traversals of a GenerateConfig, rendered where they are not yet (open_dataset's)."""
    generate_main(config)
    return open_dataset(config.out)


def reconstruct(traversals, labels, backend, workers, ray=None, quiet=False):
    """Reconstructs every traversal with `backend`, a job each; a finished one is kept."""
    configs = [
        ReconstructConfig(traversal=str(t.path), backend=backend, quiet=quiet) for t in traversals
    ]
    run_jobs(reconstruct_main, configs, workers=workers, labels=labels, ray=ray)


def voxelize(traversals, labels, grids, workers, ray=None, **settings):
    """Every grid of `grids` (dicts of VoxelizeConfig keys: kind, source, box, shape, keyframes)
    of every traversal, a job each; up-to-date grids are kept. `settings`: VoxelizeConfig keys
    of every job (preview, quiet)."""
    configs = [
        VoxelizeConfig(traversal=str(t.path), **grid, **settings)
        for grid in grids
        for t in traversals
    ]
    names = [f"{g['kind']}/{g['source']} {label}" for g in grids for label in labels]
    return voxelize_all(configs, workers=workers, labels=names, ray=ray)


def trained(run):
    """Whether the run folder holds a finished run."""
    return (Path(run) / "model.pt").is_file()


def train(config, data, run, trust_run=False):
    """Trains a run into folder `run` unless it is finished; resumes a cut one, or starts one."""
    if not trained(run):
        train_main(config, data, run, resume=True, trust_run=trust_run)
    return str(run)


def evaluate(config, trust_run=False):
    """evaluate's report of an EvalConfig."""
    from eval.evaluate import evaluate_main  # here: `structvpr --help` does not load faiss

    return evaluate_main(config, trust_run=trust_run)


def evaluate_images(config, trust_run=False):
    """evaluate's report of an EvalConfig on an image set (config.images; eval.images)."""
    from eval.images import evaluate_images  # here: `structvpr --help` does not load faiss

    return evaluate_images(config, trust_run=trust_run)
