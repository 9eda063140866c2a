"""The paper's evaluation protocol (Sec. IV-B, V): every unique pair of test traversals, the
first as queries and the second as database; exhaustive pairwise matching (AP) and Recall@N
for our descriptors (every run and stage found) and the baselines; the grid-kind study, the
dimension study and the timings; then the report.

    eval.evaluate_main(config)     config: an EvalConfig, a TOML path, or a dict of overrides

The test frames are the run's own split (RUN/split.json, learning.split), so evaluation never
sees a frame that training used. The sequence baselines see the test frames subsampled every
`spacing_m` of travelled distance (paper: 0.5 m). An image set (config.images) is evaluated by
eval.images instead. The steps, in order: the runs (eval.runs), their frames, the sources
(eval.sources, eval.baseline_sources), the scores (eval.scoring), the studies
(eval.descriptor_studies, eval.sim_to_real) and timings (eval.timing), the report (eval.report).
"""

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from core.errors import ConfigError, DataError
from core.log import log_to
from learning import checkpoint
from simworld.traversal import open_dataset

from . import report, sim_to_real, timing
from .baseline_sources import baseline_sources
from .config import as_config
from .descriptor_studies import dim_study, grid_study
from .images import evaluate_images
from .runs import fitting_frames, part_frames, runs_with_roles, shared_split, unique_pairs
from .scoring import score_sources
from .sources import name_apart, run_sources, table_order

logger = logging.getLogger(__name__)


def evaluate_main(config, trust_run=False):
    """Runs the protocol and writes REPORT/report.md, metrics.json and figures (and REPORT/log.txt);
    returns the metrics dict. trust_run=True also reads runs whose files hold pickled objects
    (an older structvpr's; learning.checkpoint)."""
    with checkpoint.trusting(trust_run):
        config = as_config(config)
        if config.images:
            if config.data:
                raise ConfigError(
                    "evaluate: give data (traversals) or images (a VPR-Bench set), not both"
                )
            return evaluate_images(config)
        if not config.data or not config.out:
            raise ConfigError("evaluate: data (or images) and out are required")
        with log_to(config.out):
            return _evaluate_traversals(config)


@dataclass
class _Inputs:
    """What the evaluation reads: the runs (and their roles), the traversals and their frames."""

    runs: list  # run folders
    roles: dict  # run folder -> its role in the study (None: none)
    traversals: list
    test: list  # per traversal: its frames of config.part
    train: list  # per traversal: its fitting frames (eval.runs.fitting_frames)
    names: list  # the traversals with test frames
    pairs: list  # (query, database) names

    @property
    def by_name(self):
        return {t.name: t for t in self.traversals}

    @property
    def frames_of(self):
        return {t.name: f for t, f in zip(self.traversals, self.test)}


def _evaluate_traversals(config):
    config.recall_ns = sorted(set(config.recall_ns) | {1})  # Recall@1 is the paper's headline
    t_start = time.perf_counter()
    inputs = _inputs(config)
    by_name, frames_of = inputs.by_name, inputs.frames_of
    sources = _sources(config, inputs)
    results, curves = score_sources(sources, inputs.pairs, by_name, frames_of, config)
    metrics = {
        "config": asdict(config),
        "traversals": inputs.names,
        "pairs": [list(p) for p in inputs.pairs],
        "frames": {n: int(len(frames_of[n])) for n in inputs.names},
        "methods": results,
    }
    metrics["grid_study"] = grid_study(results)
    metrics["dim_study"] = dim_study(
        config, sources, inputs.traversals, inputs.train, inputs.pairs, by_name, frames_of
    )
    metrics["timings"] = timing.timings(config, sources, inputs.traversals, frames_of)
    if config.study:
        metrics["study"] = sim_to_real.summarise(sim_to_real.pair_rows(results, inputs.runs))
    metrics["seconds"] = time.perf_counter() - t_start
    report.write(config, metrics, curves, by_name)
    return metrics


def _inputs(config):
    """The runs (with the study's random-init runs), the traversals, their test and fitting
    frames in the runs' shared split, and the pairs evaluated."""
    given = runs_with_roles(config)
    runs, roles = [r for _, r in given], {r: role for role, r in given}
    traversals = open_dataset(config.data, config.models or None)
    if not traversals:
        raise DataError(config.data, "no traversals in the dataset")
    if config.study:
        runs += sim_to_real.random_init_runs(runs, roles, Path(config.out) / "random-init")
    split, split_path = shared_split(runs, traversals, config)
    test = [part_frames(t, split, config.part, split_path) for t in traversals]
    train = fitting_frames(config, [part_frames(t, split, "train", split_path) for t in traversals])
    names = [t.name for t, f in zip(traversals, test) if len(f)]
    if len(names) < 2:
        raise DataError(
            config.data, f"{len(names)} traversal(s) with {config.part} frames; a pair needs two"
        )
    pairs = unique_pairs(names)
    if config.max_pairs:
        pairs = pairs[: config.max_pairs]
    logger.info(f"{len(names)} {config.part} traversals, {len(pairs)} pairs")
    return _Inputs(runs, roles, traversals, test, train, names, pairs)


def _sources(config, inputs):
    """Our runs' sources (a study's run named by its role) and the baselines', in the order of
    the paper's Table III, each with a name of its own."""
    traversals = inputs.traversals
    train_of = {t.name: f for t, f in zip(traversals, inputs.train)}
    sources = run_sources(inputs.runs, traversals, config, inputs.frames_of, train_of)
    for src in sources:
        role = inputs.roles.get(Path(src.meta["run"]))
        if role and src.meta["stage"] is None:  # the study's row of this run
            src.meta["role"], src.name = role, role
    sources += baseline_sources(config, traversals, inputs.train, inputs.test)
    if not sources:
        raise ConfigError("evaluate: nothing to evaluate (no run and no baseline)")
    sources.sort(key=table_order)
    name_apart(sources)
    return sources
