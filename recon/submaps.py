"""`structvpr voxelize TRAVERSAL --grid bo|so|ptc`: one voxel grid per frame from a finished
reconstruction (or the simulator's ground truth, source "gt"), stored sparse in
`<traversal>/grids/<spec>.npz` (recon.grids), with a PNG of a few submaps beside it."""

import contextlib
import dataclasses
import inspect
import shutil
import sys
from pathlib import Path

import numpy as np

from core.config import COUNT_MAX, choice, ranged, within
from core.errors import ConfigError, DataError
from core.files import read_npz
from simworld.traversal import Traversal

from .cloud import Reconstruction
from .grids import GridSpec, build_grids, grid_path, load_grids, save_grids, submap_windows
from .gt import gt_reconstruction, select_keyframes
from .reconstruct import output_dir
from .voxelize import (
    BOX_RANGE,
    DEFAULT_BOX,
    DEFAULT_SHAPE,
    KEYFRAMES_RANGE,
    KINDS,
    SHAPE_RANGE,
    voxelize_sparse,
)


@dataclasses.dataclass
class VoxelizeConfig:
    traversal: str = ""
    models: str = ""  # real RobotCar: the SDK's models/ folder
    kind: str = choice("bo", *KINDS)
    box: tuple[float, float, float] = within(DEFAULT_BOX, BOX_RANGE)
    shape: tuple[int, int, int] = within(DEFAULT_SHAPE, SHAPE_RANGE)
    keyframes: int = within(
        10, KEYFRAMES_RANGE
    )  # N: the submap holds the points of the last N keyframes
    source: str = "stereo-dso"  # a backend's reconstruction, or "gt"
    overwrite: bool = False
    preview: bool = True  # write <spec>.png beside the grids
    gt_stride: int = ranged(8, 1, 1024)  # source gt: pixel lattice step (not in the spec name:
    gt_keyframe_distance: float = ranged(
        1.0, 0.0, 1000.0
    )  # overwrite=True after changing these two)
    # voxelize_all: a longer traversal in segments of this many frames, a job each (0: whole)
    segment_frames: int = ranged(2000, 0, COUNT_MAX)
    quiet: bool = False

    def spec(self):
        try:
            return GridSpec(self.kind, self.box, self.shape, self.keyframes, self.source)
        except ValueError as e:
            raise ConfigError(f"voxelize: {e}") from None


def _open(config):
    """(traversal, spec, grid path, the file whose time the grids must not predate) of a config."""
    if not config.traversal:
        raise ConfigError("no traversal given")
    spec = config.spec()
    t = Traversal.open(config.traversal, models=config.models or None)
    if config.source == "gt":
        if not t.has_sim:
            raise DataError(t.path, "no sim/ folder: source 'gt' needs a simulated traversal")
        source_file = t.path / "sim" / "meta.json"
    else:
        source_file = output_dir(t.path, config.source) / "report.json"
        if not source_file.exists():
            raise DataError(
                output_dir(t.path, config.source),
                f"no finished {config.source} reconstruction; run "
                f"`structvpr reconstruct {t.path} --backend {config.source}` first",
            )
    return t, spec, grid_path(t.path, spec), source_file


def _newer(path, source_file):
    return path.exists() and path.stat().st_mtime >= source_file.stat().st_mtime


def _logger(config):
    return (lambda m: None) if config.quiet else (lambda m: print(m, file=sys.stderr, flush=True))


def main(config):
    """Writes the grids of one traversal; returns the path of the grid file."""
    t, spec, path, source_file = _open(config)
    log = _logger(config)
    if not config.overwrite and _newer(path, source_file):
        log(f"{path}: up to date (overwrite=True to redo)")
        if not path.with_suffix(".png").exists():  # a run stopped between the grids and it
            _preview(config, t, spec, path, log)
        return path
    rec = load_source(
        t, config.source, stride=config.gt_stride, keyframe_distance=config.gt_keyframe_distance
    )
    offsets, index, value, empty = build_grids(rec, spec)
    save_grids(path, spec, rec.timestamps, offsets, index, value, empty)
    _remove_parts(t.path, spec)  # of an earlier run in segments, voxelized whole now
    _finish(config, t, spec, path, empty, index, log)
    return path


def _remove_parts(traversal_dir, spec):
    folder = _part_path(traversal_dir, spec, 0, 0).parent
    shutil.rmtree(folder, ignore_errors=True)
    with contextlib.suppress(OSError):  # grids/.parts once no spec has parts left
        folder.parent.rmdir()


def _finish(config, t, spec, path, empty, index, log):
    n = len(empty)
    if empty.any():
        first = [int(i) for i in empty.nonzero()[0][:5]]
        log(
            f"voxelize: {int(empty.sum())} of {n} frames have an empty submap (flagged in "
            f"`empty`), e.g. frames {first}"
        )
    log(f"wrote {path}: {n} grids, {len(index) / max(n, 1):.0f} non-zero voxels per grid")
    _preview(config, t, spec, path, log)


def _preview(config, t, spec, path, log):
    if config.preview:
        from .figure import save_submaps_png  # matplotlib only when a picture is wanted

        png = save_submaps_png(t, load_grids(t.path, spec), path.with_suffix(".png"))
        log(f"wrote {png}")


# -- segments of a traversal as separate jobs -----------------------------------------------------

PARTS = ".parts"  # grids/.parts/<spec>/<first>-<end>.npz: a segment's grids, until joined


def _part_path(traversal_dir, spec, first, end):
    return grid_path(traversal_dir, spec).parent / PARTS / spec.name / f"{first:07d}-{end:07d}.npz"


def segments(config):
    """The frame ranges [(first, end)] whose grids voxelize_segment computes apart, or None: the
    traversal is voxelized whole (main), being up to date, not longer than
    config.segment_frames, or segment_frames 0."""
    n = config.segment_frames
    if n < 0:
        raise ConfigError(f"voxelize: segment_frames must be >= 0 (0: whole traversals), got {n}")
    if not n:
        return None
    t, spec, path, source_file = _open(config)
    if not config.overwrite and _newer(path, source_file):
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
        shutil.rmtree(_part_path(t.path, spec, 0, 0).parent, ignore_errors=True)
    return [(a, min(a + n, frames)) for a in range(0, frames, n)]


def voxelize_segment(config, first, end):
    """Writes the grids of frames [first, end) of a traversal to their part file (kept where a
    killed run left it newer than the source); returns its path."""
    t, spec, _, source_file = _open(config)
    part = _part_path(t.path, spec, first, end)
    if _newer(part, source_file):
        return part
    if config.source == "gt":
        rec = _gt_for_frames(t, config, spec, first, end)
    else:
        rec = load_source(t, config.source)
    if end > len(rec.timestamps):
        raise DataError(
            part.parent, f"frames {first}..{end} asked for, the source has {len(rec.timestamps)}"
        )
    windows = submap_windows(rec.keyframes, end, spec.keyframes)
    index, value, empty = [], [], np.zeros(end - first, bool)
    for k, i in enumerate(range(first, end)):  # as recon.grids.build_grids, frames first..end-1
        idx, val = np.zeros(0, np.int32), np.zeros(0, np.float32)
        if windows[i] is not None and rec.valid[i]:
            idx, val = voxelize_sparse(
                rec.points_between(*windows[i]), rec.poses[i], spec.kind, spec.box, spec.shape
            )
        empty[k] = len(idx) == 0
        index.append(idx)
        value.append(val)
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in index])]).astype(np.int64)
    save_grids(
        part,
        spec,
        rec.timestamps[first:end],
        offsets,
        np.concatenate(index),
        np.concatenate(value),
        empty,
    )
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
    t, spec, path, _ = _open(config)
    arrays = {k: [] for k in ("timestamps", "empty", "offsets", "index", "value")}
    base = 0
    for first, end in ranges:
        part = _part_path(t.path, spec, first, end)
        f = read_npz(part, "grid part", **{k: ("biuf", (None,)) for k in arrays})
        for k in arrays:
            arrays[k].append(f[k])
        arrays["offsets"][-1] = arrays["offsets"][-1][1:] + base
        base += len(arrays["index"][-1])
    offsets = np.concatenate([np.zeros(1, np.int64)] + arrays["offsets"]).astype(np.int64)
    index, empty = np.concatenate(arrays["index"]), np.concatenate(arrays["empty"])
    save_grids(
        path,
        spec,
        np.concatenate(arrays["timestamps"]),
        offsets,
        index,
        np.concatenate(arrays["value"]),
        empty,
    )
    _remove_parts(t.path, spec)
    _finish(config, t, spec, path, empty, index, _logger(config))
    return path


def _job(job):
    """One core.parallel job: (config,) a whole traversal, (config, first, end) a segment."""
    return main(job[0]) if len(job) == 1 else voxelize_segment(*job)


def voxelize_all(configs, workers=0, labels=None, ray=None, log=None):
    """main over many traversals (core.parallel.run_jobs: worker processes or Ray tasks),
    those longer than their config's segment_frames in segments, a job each, joined into the one
    grid file; returns the grid paths in the order of `configs`."""
    from core.parallel import run_jobs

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
            t, spec, _, source_file = _open(configs[k])
            if all(_newer(_part_path(t.path, spec, a, b), source_file) for a, b in ranges):
                join_segments(configs[k], ranges)
    whole = iter(r for job, r in zip(jobs, results) if len(job) == 1)
    return [
        grid_path(Path(c.traversal), c.spec()) if k in split else next(whole)
        for k, c in enumerate(configs)
    ]


def load_source(t, source, **gt_options):
    """The finished Reconstruction of backend `source` of traversal `t`, or for "gt" the
    simulator's ground-truth structure (recon.gt.gt_reconstruction with `gt_options`)."""
    if source == "gt":
        return gt_reconstruction(t, **gt_options)
    rec = Reconstruction.load(output_dir(t.path, source))
    if (
        len(rec.timestamps) > len(t)
        or (rec.timestamps != t.timestamps[: len(rec.timestamps)]).any()
    ):
        raise DataError(
            output_dir(t.path, source) / "poses.npz",
            "frame timestamps differ from the traversal's; reconstruct it again",
        )
    return rec
