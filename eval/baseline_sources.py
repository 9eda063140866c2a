"""The baselines' sources of a traversal evaluation (eval.sources.Source). NetVLAD and DenseVLAD
are fitted on the training frames and run on the test frames, one core.parallel job per
traversal; the sequence methods (SeqSLAM at each length, Multi-Process Fusion) see the test
frames spaced `spacing_m` apart and are scored per pair (eval.scoring)."""

import copy
import logging
import time
from functools import cached_property

import numpy as np

from core.errors import DataError
from core.parallel import run_jobs

from . import baselines as baseline_registry
from .runs import spaced
from .sources import Source, frame_images

logger = logging.getLogger(__name__)

LABELS = {"netvlad": "NetVLAD", "densevlad": "DenseVLAD"}


class _FittingSet:
    """The training frames' images and poses, loaded once for every baseline fitted on them."""

    def __init__(self, traversals, train_frames):
        self.frames = [(t, f) for t, f in zip(traversals, train_frames) if len(f)]

    @cached_property
    def images_and_poses(self):
        return [frame_images(t, f) for t, f in self.frames], [t.poses[f] for t, f in self.frames]


def baseline_sources(config, traversals, train_frames, test_frames):
    """Fit the configured baselines on the training frames and describe the test frames (for
    the sequence baselines: keep the 0.5 m-spaced test images; they score per pair)."""
    configured = baseline_registry.configured(config)
    out, fitting = [], _FittingSet(traversals, train_frames)
    for name, params in configured:
        if name in LABELS:
            out.append(_descriptor_source(config, name, params, fitting, traversals, test_frames))
        else:
            out += _sequence_sources(config, name, params)
    for src in out:
        if src.kind == "sequence":
            _sequence_frames(config, src, traversals, test_frames)
    return out


def _descriptor_source(config, name, params, fitting, traversals, test_frames):
    """NetVLAD or DenseVLAD fitted on the training frames, with descriptors of the test frames
    (NetVLAD's raw vectors kept in meta for the dimension study)."""
    if not fitting.frames:
        raise DataError(config.data, f"{name}: no training frames to fit it on")
    t0 = time.perf_counter()
    b = baseline_registry.get(name, **params)
    ims, poses = fitting.images_and_poses
    b.fit(ims, poses)
    logger.info(
        f"{name}: fitted on {sum(map(len, ims))} training images in "
        f"{time.perf_counter() - t0:.0f} s"
    )
    meta = {
        "params": params,
        "pretrained": getattr(b, "pretrained", False),
        "baseline": b,
        "raw": {},
        "train_raw": getattr(b, "train_raw", None),
    }
    src = Source(LABELS[name], "baseline", b.metric, meta)
    described = [(t, f) for t, f in zip(traversals, test_frames) if len(f)]
    for (t, f), d in zip(described, _describe_baseline(config, name, b, described)):
        raw = d if name == "netvlad" else None  # NetVLAD's jobs give the raw vectors
        final = d if raw is None or b.pca is None else b.pca.transform(raw)
        src.descriptors[t.name] = np.full((len(t), final.shape[1]), np.nan, np.float32)
        src.descriptors[t.name][f] = final  # only test frames are ever read
        if raw is not None:
            src.meta["raw"][t.name] = raw
    return src


def _sequence_sources(config, name, params):
    """The sources of a sequence method: SeqSLAM at each of config.seqslam_lengths, or MPF."""
    out = []
    for ds in config.seqslam_lengths if name == "seqslam" else [None]:
        p = {**params, **({"ds": ds} if ds else {})}
        label = f"SeqSLAM {ds * config.spacing_m:g} m" if ds else "Multi-Process Fusion"
        src = Source(label, "sequence", name, {"params": p})
        src.meta["baseline"] = baseline_registry.get(name, **p)
        out.append(src)
    return out


def _sequence_frames(config, src, traversals, test_frames):
    """The spaced test frames of a sequence source; MPF's features of them computed here when
    jobs go to other processes (else per pair, as needed)."""
    for t, f in zip(traversals, test_frames):
        src.frames[t.name] = spaced(t.poses, f, config.spacing_m)
    if src.metric == "mpf" and _distributed(config):
        described = [(t, src.frames[t.name]) for t in traversals if len(src.frames[t.name])]
        feats = _describe_baseline(config, "mpf", src.meta["baseline"], described)
        src.meta["features"] = {t.name: x for (t, _), x in zip(described, feats)}


def _distributed(config):
    """Whether jobs go to other processes (worker processes or Ray tasks)."""
    return bool(config.ray) or config.workers != 1


def _describe_baseline(config, name, b, described):
    """What a fitted baseline computes on the frames of each traversal of `described` [(traversal,
    frames)] (_baseline_job), one job per traversal, through core.parallel.run_jobs in
    config.workers processes or on config.ray: the baseline sent once to each worker, without
    what only fitting used (NetVLAD's training vectors), its precision decided here first so
    that every job runs the same one."""
    if not described:
        return []
    if _distributed(config):
        if hasattr(b, "choice"):
            b.choice  # noqa: B018 (decided once, here, and shipped)
        if getattr(b, "train_raw", None) is not None:
            b = copy.copy(b)
            b.train_raw = None
    return run_jobs(
        _baseline_job,
        [(name, t, f) for t, f in described],
        workers=config.workers,
        labels=[f"{name} {t.name}" for t, _ in described],
        ray=config.ray or None,
        shared=b,
    )


def _baseline_job(b, job):
    """(core.parallel job) a fitted baseline on the frames of one traversal: NetVLAD's raw
    vectors (the protocol keeps them for the dimension study), DenseVLAD's final descriptors, MPF's
    features of its four processes."""
    name, t, frames = job
    images = frame_images(t, frames)
    if name == "mpf":
        return b.features(images)
    raw = b.raw_descriptors(images)
    return raw if name == "netvlad" or b.pca is None else b.pca.transform(raw)
