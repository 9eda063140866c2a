"""Training (Section III-B), a run from start to end: the dataset split, the stages in order
(each one learning.loop), the whitening and model.pt. Margin loss on L1 distances, randomized
hard mining, balanced batches, staged (each branch alone, then the compound network initialised
from them).

Run folder:
  config.toml               the resolved configuration
  split.json                which frames are train / val / test / gap (eval reuses it)
  <stage>/last.pt           every checkpoint_every iterations and at the end (atomic)
  <stage>/best.pt           the best on validation so far (recall@1, then val loss)
  <stage>/curves.png        loss, validation, k, n, zero-loss fraction
  tb/                       TensorBoard scalars
  model.pt                  the final descriptor: the best of the last stage
  log.txt                   the log of every training (and resume) into the folder
Stages: appearance, structure, composite for a staged composite model; otherwise the one modality.
Under torchrun the ranks train one model together (learning.distributed); rank 0 writes the run.
"""

import contextlib
import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch

from core.config import dumps_toml, validate
from core.errors import ConfigError, DataError, StructVPRError
from core.files import write_json, write_text
from core.log import log_to
from simworld.traversal import open_dataset

from . import checkpoint, precision, whitening
from .config import TrainConfig, load_config, model_kwargs, requested_precision, stages_of
from .data import TraversalSamples
from .distributed import is_main_process, ranks
from .loop import train_stage
from .networks import build_model
from .reuse import branch_init, reused_branches
from .split import assign, dataset_split_config, split_table

logger = logging.getLogger(__name__)


def train_main(config, data_dir, run_dir, resume=False, trust_run=False):
    """`structvpr train`: the dataset's traversals, split geographically, then train_samples."""
    config = _checked(config)
    travs = _traversals(config, data_dir)
    split_cfg, source = dataset_split_config(data_dir, config.split)
    labels = assign([t.poses[:, :3, 3] for t in travs], split_cfg)
    run_dir = Path(run_dir)
    _refuse_existing(config, run_dir, resume)  # before split.json is touched
    run_dir.mkdir(parents=True, exist_ok=True)
    with _run_log(run_dir):
        table = split_table(
            [t.name for t in travs], [t.timestamps for t in travs], labels, source, split_cfg
        )
        _write_split(run_dir / "split.json", table, resume)
        sets = _sample_sets(config, travs, labels)
        if sets["train"] is None:
            raise DataError(data_dir, f"the split ({source}) leaves no training samples")
        extra = {
            "grid_shape": sets["train"].grid_shape,
            "grid_spec": sets["train"].grid_sets[0].spec.name if sets["train"].grid_sets else None,
        }
        with checkpoint.trusting(trust_run):
            return _train_stages(config, sets["train"], sets["val"], run_dir, resume, extra)


def train_samples(config, train, val, run_dir, resume=False, extra=None, trust_run=False):
    """All stages on sample sets already built (in memory or from disk); writes RUN/model.pt and
    returns its path. `extra` goes into model.pt (how describe prepares inputs). trust_run=True
    also reads checkpoints holding pickled objects (an older structvpr's: resume, init_run,
    branches_from; learning.checkpoint)."""
    config = _checked(config)
    run_dir = Path(run_dir)
    _refuse_existing(config, run_dir, resume)
    run_dir.mkdir(parents=True, exist_ok=True)
    with _run_log(run_dir), checkpoint.trusting(trust_run):
        return _train_stages(config, train, val, run_dir, resume, extra)


def device_of(config):
    if config.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(config.device)


def _checked(config):
    """The TrainConfig (loaded when a path or preset name), checked as loading checks one."""
    config = config if isinstance(config, TrainConfig) else load_config(config)
    validate(config, "train")  # a config built in code
    for stage in stages_of(config):
        b = getattr(config, stage).batch_size
        if b % 3:
            raise ConfigError(f"{stage}.batch_size must be a positive multiple of 3, got {b}")
    return config


def _refuse_existing(config, run_dir, resume):
    if not resume and any((run_dir / s / "last.pt").exists() for s in stages_of(config)):
        raise StructVPRError(
            f"{run_dir} already holds a training run; pass --resume (resume=True) "
            f"to continue it or choose another --out"
        )


@contextlib.contextmanager
def _run_log(run_dir):
    """Rank 0 (the one process without torchrun) also logs to run_dir/log.txt; the other ranks,
    which would repeat its lines, log only warnings."""
    if is_main_process():
        with log_to(run_dir):
            yield
        return
    disabled = logging.root.manager.disable
    logging.disable(logging.INFO)
    try:
        yield
    finally:
        logging.disable(disabled)


def _train_stages(config, train, val, run_dir, resume, extra):
    """The stages in order, then the whitening and model.pt, in the run folder `run_dir`."""
    rk = ranks(device_of(config))
    try:
        device = rk.device(device_of(config))
        for stage in stages_of(config):
            if getattr(config, stage).batch_size < rk.world:
                raise ConfigError(
                    f"{stage}.batch_size {getattr(config, stage).batch_size} is smaller than "
                    f"the {rk.world} processes it is shared out among"
                )
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        reused = reused_branches(config, run_dir)
        if rk.main:  # timed on one rank: every rank must train in the same precision
            resolve_precision(config, train, run_dir, device, resume, reused)
            write_text(run_dir / "config.toml", dumps_toml(dataclasses.asdict(config)))
        config.resolved_precision = rk.broadcast(config.resolved_precision)
        logger.info(
            f"training on {device} ({torch.get_num_threads()} CPU threads"
            + (f", {rk.world} processes" if rk.world > 1 else "")
            + f"): {len(train)} train "
            f"samples, {0 if val is None else len(val)} val"
        )
        best = {}
        for stage in stages_of(config):
            init = branch_init(best) if stage == "composite" and best else None
            if stage in reused:
                best[stage] = reused[stage]
                continue
            best[stage] = train_stage(stage, config, train, val, run_dir, device, resume, init, rk)
        fitted = whitening.fit_stages(config, best, train, device, rk, reused)
        out = run_dir / "model.pt"
        if rk.main:
            _write_model(out, best[stages_of(config)[-1]], config, extra, fitted)
        rk.barrier()
        return out
    finally:
        rk.close()


def _write_model(out, best, config, extra, fitted):
    """model.pt: the last stage's best checkpoint, with the data settings, `extra` and the
    whitening."""
    final = checkpoint.load(best, keys=("model",))
    checkpoint.save(
        out,
        {**final, "data": dataclasses.asdict(config.data), **(extra or {}), "whitening": fitted},
    )
    logger.info(f"wrote {out}")


def resolve_precision(config, train, run_dir, device, resume=False, reused=None):
    """Fills config.resolved_precision: per stage, the precision asked for (`precision`, or the
    older `bf16` key) and what it resolved to on this device and why (auto: the stage's network
    timed forward + backward on the samples' shapes). A resumed run keeps its earlier choice, so
    that it continues in the precision it started in; a reused branch stage keeps its run's."""
    requested = requested_precision(config)
    earlier = {}
    if resume and (run_dir / "config.toml").is_file():
        earlier = load_config(run_dir / "config.toml").resolved_precision
    if reused:
        earlier.update(load_config(Path(config.branches_from) / "config.toml").resolved_precision)
    shapes = train.shapes()
    for stage in stages_of(config):
        old = earlier.get(stage)
        if old and old.get("requested") == requested:
            config.resolved_precision[stage] = old
            continue
        model = build_model(**model_kwargs(config, stage))
        batch = min(8, 3 * getattr(config, stage).batch_size)
        choice = precision.choose(
            requested,
            device,
            key=("train", stage, shapes, batch),
            probe=precision.training_probe(model, *shapes, device, batch),
        )
        config.resolved_precision[stage] = {"requested": requested, **choice.as_dict()}
    for stage, c in config.resolved_precision.items():
        logger.info(f"[{stage}] precision {c['precision']} ({c['requested']}: {c['reason']})")


def _traversals(config, data_dir):
    """The dataset's traversals that config.data names (all when it names none)."""
    travs = open_dataset(data_dir, config.data.models or None)
    if config.data.traversals:
        names = {t.name for t in travs}
        unknown = sorted(set(config.data.traversals) - names)
        if unknown:
            raise DataError(data_dir, f"no traversal(s) {', '.join(unknown)} in the dataset")
        travs = [t for t in travs if t.name in config.data.traversals]
    if not travs:
        raise DataError(data_dir, "no traversals in the dataset")
    return travs


def _write_split(path, table, resume):
    """split.json (by rank 0); a resumed run's must split the same."""
    if resume and path.is_file() and json.loads(path.read_text()) != json.loads(json.dumps(table)):
        raise DataError(
            path,
            "the dataset now splits differently from this run; resuming would mix "
            "two splits (train into a new --out)",
        )
    if is_main_process():  # one writer under torchrun
        write_json(path, table)


def _sample_sets(config, travs, labels):
    """{"train", "val"}: the TraversalSamples of each part (None where it has no frames)."""
    uses = stages_of(config)
    need_images = any(s in ("appearance", "composite") for s in uses)
    need_grids = any(s in ("structure", "composite") for s in uses)
    sets = {}
    for part in ("train", "val"):
        frames_ = [np.flatnonzero(parts == part) for parts in labels]
        keep = [i for i, f in enumerate(frames_) if len(f)]
        sets[part] = (
            TraversalSamples(
                [travs[i] for i in keep],
                [frames_[i] for i in keep],
                config.data,
                need_images,
                need_grids,
            )
            if keep
            else None
        )
        logger.info(f"{part}: {sum(len(f) for f in frames_)} samples from {len(keep)} traversal(s)")
    return sets
