"""Voxelizing many traversals at once (`voxelize_all`, core.parallel: worker processes or Ray
tasks), a traversal longer than its config's segment_frames in segments, a job each: each
segment's grids go to a part file (recon.grids.part_path) and, once all are there, are joined
into the traversal's grid file, byte for byte what recon.submaps.main writes."""

import inspect
import shutil
from pathlib import Path

import numpy as np

from core.errors import ConfigError, DataError
from core.files import read_npz
from core.log import log_to
from core.parallel import run_jobs

from .grids import build_grids, grid_path, part_path, remove_parts, save_grids
from .gt import gt_reconstruction, select_keyframes
from .reconstruct import output_dir
from .submaps import finish, load_source, main, newer, open_source


def segments(config):
    """The frame ranges [(first, end)] whose grids voxelize_segment computes apart, or None: the
    traversal is voxelized whole (main), being up to date, not longer than
    config.segment_frames, or segment_frames 0."""
    n = config.segment_frames
    if n < 0:
        raise ConfigError(f"voxelize: segment_frames must be >= 0 (0: whole traversals), got {n}")
    if not n:
        return None
    t, spec, path, source_file = open_source(config)
    if not config.overwrite and newer(path, source_file):
        return None
    if config.source == "gt":
        frames = len(t)
    else:
        frames = len(
            read_npz(
                output_dir(t.path, config.source) / "poses.npz",
                "poses file",
                timestamps=("iu", (None,)),
            )["timestamps"]
        )
    if frames <= n:
        return None
    if config.overwrite:  # parts of an earlier run are not reused either
        shutil.rmtree(part_path(t.path, spec, 0, 0).parent, ignore_errors=True)
    return [(a, min(a + n, frames)) for a in range(0, frames, n)]


def voxelize_segment(config, first, end):
    """Writes the grids of frames [first, end) of a traversal to their part file (kept where a
    killed run left it newer than the source); returns its path."""
    t, spec, path, source_file = open_source(config)
    part = part_path(t.path, spec, first, end)
    if newer(part, source_file):
        return part
    with log_to(path.parent):
        if config.source == "gt":
            rec = _gt_for_frames(t, config, spec, first, end)
        else:
            rec = load_source(t, config.source)
        if end > len(rec.timestamps):
            raise DataError(
                part.parent,
                f"frames {first}..{end} asked for, the source has {len(rec.timestamps)}",
            )
        offsets, index, value, empty = build_grids(rec, spec, first, end)
        save_grids(part, spec, rec.timestamps[first:end], offsets, index, value, empty)
    return part


class _DepthFrom:
    """A simulated traversal whose depth (and masks) before keyframe `k0` read as empty: the
    ground-truth structure of the frames from there on, without back-projecting every keyframe
    before them."""

    def __init__(self, t, k0):
        self._t, self._k0 = t, k0

    def __getattr__(self, name):
        return getattr(self._t, name)

    def depth(self, i, camera="left"):
        if i < self._k0:
            w, h = self._t.image_size
            return np.zeros((h, w), np.float32)
        return self._t.depth(i, camera)

    def mask(self, i, camera="left", name="transient"):
        if i < self._k0:
            w, h = self._t.image_size
            return np.zeros((h, w), bool)
        return self._t.mask(i, camera, name)


def _gt_for_frames(t, config, spec, first, end):
    """The ground-truth Reconstruction of frames [0, end) with the points of the keyframes the
    submaps of frames [first, end) read (keyframes are chosen greedily from frame 0, so those of
    the first `end` frames are the whole traversal's)."""
    angle = (
        inspect.signature(gt_reconstruction).parameters["keyframe_angle"].default
    )  # as load_source
    keyframes = select_keyframes(t.poses[:end], config.gt_keyframe_distance, angle)
    j = int(np.searchsorted(keyframes, first, side="right"))
    k0 = int(keyframes[max(0, j - spec.keyframes)])
    return load_source(
        _DepthFrom(t, k0),
        "gt",
        frames=end,
        stride=config.gt_stride,
        keyframe_distance=config.gt_keyframe_distance,
    )


def join_segments(config, ranges):
    """The grid file of a traversal from the part files of its segments, byte for byte what main
    writes; the parts are then removed. Returns the grid file's path."""
    t, spec, path, _ = open_source(config)
    with log_to(path.parent):
        offsets, timestamps, index, value, empty = _read_parts(t, spec, ranges)
        save_grids(path, spec, timestamps, offsets, index, value, empty)
        remove_parts(t.path, spec)
        finish(config, t, spec, path, empty, index)
    return path


def _read_parts(t, spec, ranges):
    """(offsets, timestamps, index, value, empty) of the part files of `ranges`, concatenated."""
    arrays = {k: [] for k in ("timestamps", "empty", "offsets", "index", "value")}
    base = 0
    for first, end in ranges:
        part = part_path(t.path, spec, first, end)
        f = read_npz(part, "grid part", **{k: ("biuf", (None,)) for k in arrays})
        for k in arrays:
            arrays[k].append(f[k])
        arrays["offsets"][-1] = arrays["offsets"][-1][1:] + base
        base += len(arrays["index"][-1])
    offsets = np.concatenate([np.zeros(1, np.int64)] + arrays["offsets"]).astype(np.int64)
    joined = {k: np.concatenate(arrays[k]) for k in ("timestamps", "index", "value", "empty")}
    return offsets, joined["timestamps"], joined["index"], joined["value"], joined["empty"]


def _job(job):
    """One core.parallel job: (config,) a whole traversal, (config, first, end) a segment."""
    return main(job[0]) if len(job) == 1 else voxelize_segment(*job)


def voxelize_all(configs, workers=0, labels=None, ray=None):
    """main over many traversals (core.parallel.run_jobs: worker processes or Ray tasks),
    those longer than their config's segment_frames in segments, a job each, joined into the one
    grid file; returns the grid paths in the order of `configs`."""
    configs = list(configs)
    labels = list(labels) if labels is not None else [Path(c.traversal).name for c in configs]
    jobs, job_labels, split = [], [], {}
    for k, (c, label) in enumerate(zip(configs, labels)):
        ranges = segments(c)
        if ranges:
            split[k] = ranges
            jobs += [(c, a, b) for a, b in ranges]
            job_labels += [f"{label}[{a}:{b}]" for a, b in ranges]
        else:
            jobs.append((c,))
            job_labels.append(label)
    try:
        results = run_jobs(_job, jobs, workers=workers, labels=job_labels, ray=ray)
    finally:  # the traversals whose parts are all there, even when another job failed
        for k, ranges in split.items():
            t, spec, _, source_file = open_source(configs[k])
            if all(newer(part_path(t.path, spec, a, b), source_file) for a, b in ranges):
                join_segments(configs[k], ranges)
    whole = iter(r for job, r in zip(jobs, results) if len(job) == 1)
    return [
        grid_path(Path(c.traversal), c.spec()) if k in split else next(whole)
        for k, c in enumerate(configs)
    ]
