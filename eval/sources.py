"""The descriptor sources a traversal evaluation scores (Source), and those of our runs
(run_sources). Our runs' descriptors are read from RUN/descriptors/ or computed where missing,
in one round of core.parallel jobs; also the order of the methods in the tables and their names
there. The baselines' sources are eval.baseline_sources'."""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from core.errors import DataError
from core.parallel import run_jobs
from learning import checkpoint, describe
from learning.config import load_config as load_train_config
from learning.descriptors import inference_precision, load_model, read_descriptors

from .runs import distinct_names, run_label


@dataclass
class Source:
    """One descriptor (or baseline) evaluated on every pair."""

    name: str
    kind: str  # "ours" | "baseline" | "sequence"
    metric: str  # l1 | l2 | the sequence baseline's own
    meta: dict = field(default_factory=dict)
    descriptors: dict = field(default_factory=dict)  # traversal name -> (N_frames x D), all frames
    frames: dict = field(default_factory=dict)  # traversal name -> frames it has, for sequence ones


@dataclass
class _Planned:
    """A run's source (a run and stage) before its descriptors are read."""

    source: Source
    paths: dict  # traversal name -> its descriptor file
    needed: dict  # traversal name -> the frames read
    missing: list  # the traversals whose file must be (re)computed first


def frame_images(traversal, frames):
    """The images of `frames` of a traversal."""
    return [traversal.image(int(i)) for i in frames]


def run_sources(runs, traversals, config, test, train):
    """Descriptor sources of the runs: each one's final model, plus the appearance- and
    structure-only branches of a staged composite run, on the frames the protocol reads (test:
    name -> frames; the final model also on `train`, for the dimension study's PCA). Descriptors
    from RUN/descriptors/ (learning.describe writes them), computed where missing or short of
    those frames, in config.precision (meta["precision"]: the choice and its reason, made also
    where every file was there already, so that an evaluation resumed after a stop reports as
    an uninterrupted one; absent for a run without model.pt), all in one round of jobs (the
    workers start once, not once a run). Frames not described are NaN."""
    planned = []
    for run in map(Path, runs):
        cfg = load_train_config(run / "config.toml")
        stages = [None]
        if cfg.modality == "composite" and cfg.staged:
            stages += [s for s in ("appearance", "structure") if (run / s / "best.pt").is_file()]
        planned += [_plan(run, cfg, stage, traversals, config, test, train) for stage in stages]
    _describe_missing(planned, config)
    for p in planned:
        _read(p, traversals)
    return [p.source for p in planned]


def _plan(run, cfg, stage, traversals, config, test, train):
    """The source of one run and stage, its files, the frames it needs and which files lack them;
    its precision decided where the run has a model."""
    modality = stage or cfg.modality
    meta = {
        "run": str(run),
        "stage": stage,
        "modality": modality,
        "fusion": cfg.fusion if modality == "composite" else None,
        "dim_f": cfg.dim_f,
        "grid": cfg.data.grid if modality != "appearance" else None,
        "depth_s": cfg.depth_s if modality != "appearance" else None,
    }
    suffix = f".{stage}" if stage else ""
    paths = {t.name: run / "descriptors" / f"{t.name}{suffix}.npz" for t in traversals}
    needed = {
        t.name: np.union1d(test[t.name], train[t.name]) if stage is None else test[t.name]
        for t in traversals
    }
    has_model = (run / "model.pt").is_file()  # else only the files are there to read
    missing = [
        t
        for t in traversals
        if len(needed[t.name])
        and has_model
        and not (paths[t.name].is_file() and _covers(paths[t.name], t.timestamps[needed[t.name]]))
    ]
    if has_model and any(len(f) for f in needed.values()):
        meta["precision"] = _run_precision(run, stage, config).as_dict()
    return _Planned(Source(run_label(cfg, stage), "ours", "l1", meta), paths, needed, missing)


def _run_precision(run, stage, config):
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, ck = load_model(run, stage, device)
    return inference_precision(model, ck, config.precision, device, config.describe_batch)


def _describe_missing(planned, config):
    """Computes every missing descriptor file of `planned` (_describe_job), in one round of jobs."""
    jobs, labels = [], []
    for p in planned:
        meta = p.source.meta
        run, stage = Path(meta["run"]), meta["stage"]
        for t in p.missing:
            jobs.append(
                (
                    str(run),
                    str(t.path),
                    stage,
                    str(p.paths[t.name]),
                    config.describe_batch,
                    meta["precision"]["precision"],
                    config.models or None,
                    p.needed[t.name].tolist(),
                    checkpoint.trusted(),
                )
            )
            labels.append(f"{run.name}{f'.{stage}' if stage else ''} {t.name}")
    if jobs:
        run_jobs(_describe_job, jobs, workers=config.workers, labels=labels, ray=config.ray or None)


def _describe_job(job):
    """RUN/descriptors/<traversal>.npz of one traversal (a core.parallel job)."""
    run, traversal, stage, out, batch, precision, models, frames, trust_run = job
    describe(
        run,
        traversal,
        stage=stage,
        out=out,
        batch=batch,
        precision=precision,
        models=models,
        frames=frames,
        trust_run=trust_run,
    )


def _read(planned, traversals):
    """Fills the source's descriptors from its files, every file of one dimension."""
    src = planned.source
    for t in traversals:
        if not len(planned.needed[t.name]):
            continue
        path = planned.paths[t.name]
        ts, desc = read_descriptors(path)
        src.descriptors[t.name] = _align(path, ts, desc, t, planned.needed[t.name])
        first = next(iter(src.descriptors.values()))
        if src.descriptors[t.name].shape[1] != first.shape[1]:
            raise DataError(
                path,
                f"descriptors of {src.descriptors[t.name].shape[1]} dimensions, but "
                f"{first.shape[1]} for {traversals[0].name} of the same run",
            )


def _covers(path, timestamps):
    """Whether the descriptor file holds every one of `timestamps` (else it is computed again)."""
    return np.isin(timestamps, read_descriptors(path)[0]).all()


def _align(path, ts, desc, traversal, frames):
    """(len(traversal), D) descriptors in frame order: those of `frames` from the file (each must
    be there), NaN for the others."""
    ts, desc = np.asarray(ts, np.int64), np.asarray(desc)
    if desc.ndim != 2 or len(desc) != len(ts):
        raise DataError(path, f"{len(ts)} timestamps but descriptors of shape {desc.shape}")
    where = {int(t): i for i, t in enumerate(ts)}
    wanted = traversal.timestamps[frames]
    missing = [int(t) for t in wanted if int(t) not in where]
    if missing:
        raise DataError(
            path,
            f"no descriptor for {len(missing)} of {len(wanted)} frames of "
            f"{traversal.name} (first missing timestamp {missing[0]}); delete the "
            "file to recompute it",
        )
    d = np.full((len(traversal), desc.shape[1]), np.nan, np.float32)
    d[frames] = desc[[where[int(t)] for t in wanted]]
    if not np.isfinite(d[frames]).all():
        raise DataError(path, "descriptors contain NaN or inf")
    return d


# Columns as the paper's Table III: our fusions, single modalities, then the baselines.
_ORDER = [
    "concat",
    "weighted",
    "linear",
    "mlp",
    "appearance",
    "structure",
    "NetVLAD",
    "Multi-Process Fusion",
    "DenseVLAD",
    "SeqSLAM",
]


def table_order(src):
    """The sort key of a source: its column in the paper's Table III (others last)."""
    if src.kind == "ours":
        modality = src.meta.get("modality")
        key = src.meta.get("fusion") if modality == "composite" else modality
    else:
        key = src.name.split(" ")[0] if src.name.startswith("SeqSLAM") else src.name
    return _ORDER.index(key) if key in _ORDER else len(_ORDER)


def name_apart(sources):
    """Renames sources sharing a name by their run folder (eval.runs.distinct_names)."""
    names = distinct_names([s.name for s in sources], [s.meta.get("run") for s in sources])
    for s, name in zip(sources, names):
        s.name = name
