"""`structvpr voxelize TRAVERSAL --grid bo|so|ptc`: one voxel grid per frame from a finished
reconstruction (or the simulator's ground truth, source "gt"), stored sparse in
`<traversal>/grids/<spec>.npz` (recon.grids), with a PNG of a few submaps beside it and a log of
the runs (grids/log.txt). Many traversals, and long ones in segments: recon.voxelize_jobs."""

import dataclasses
import logging

from core.config import COUNT_MAX, choice, ranged, within
from core.errors import ConfigError, DataError
from core.log import log_to
from core.voxels import (
    BOX_RANGE,
    DEFAULT_BOX,
    DEFAULT_SHAPE,
    KEYFRAMES_RANGE,
    KINDS,
    SHAPE_RANGE,
    GridSpec,
)
from simworld.traversal import Traversal

from .cloud import Reconstruction
from .grids import build_grids, grid_path, load_grids, remove_parts, save_grids
from .gt import gt_reconstruction
from .reconstruct import output_dir

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class VoxelizeConfig:
    traversal: str = ""
    models: str = ""  # real RobotCar: the SDK's models/ folder
    kind: str = choice("bo", *KINDS)
    box: tuple[float, float, float] = within(DEFAULT_BOX, BOX_RANGE)
    shape: tuple[int, int, int] = within(DEFAULT_SHAPE, SHAPE_RANGE)
    # N: the submap holds the points of the last N keyframes
    keyframes: int = within(10, KEYFRAMES_RANGE)
    source: str = "stereo-dso"  # a backend's reconstruction, or "gt"
    overwrite: bool = False
    preview: bool = True  # write <spec>.png beside the grids
    # source gt: pixel lattice step and keyframe spacing (not in the spec name: overwrite=True
    # after changing these two)
    gt_stride: int = ranged(8, 1, 1024)
    gt_keyframe_distance: float = ranged(1.0, 0.0, 1000.0)
    # voxelize_all: a longer traversal in segments of this many frames, a job each (0: whole)
    segment_frames: int = ranged(2000, 0, COUNT_MAX)
    quiet: bool = False

    def spec(self):
        try:
            return GridSpec(self.kind, self.box, self.shape, self.keyframes, self.source)
        except ValueError as e:
            raise ConfigError(f"voxelize: {e}") from None


def open_source(config):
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


def newer(path, source_file):
    """Whether `path` exists and was written after `source_file`."""
    return path.exists() and path.stat().st_mtime >= source_file.stat().st_mtime


def _say(config):
    """How a run reports its progress: at INFO, or DEBUG when the config asks for quiet."""
    return logger.debug if config.quiet else logger.info


def main(config):
    """Writes the grids of one traversal; returns the path of the grid file."""
    t, spec, path, source_file = open_source(config)
    with log_to(path.parent):
        if not config.overwrite and newer(path, source_file):
            _say(config)(f"{path}: up to date (overwrite=True to redo)")
            if not path.with_suffix(".png").exists():  # a run stopped between the grids and it
                _preview(config, t, spec, path)
            return path
        rec = load_source(
            t, config.source, stride=config.gt_stride, keyframe_distance=config.gt_keyframe_distance
        )
        offsets, index, value, empty = build_grids(rec, spec)
        save_grids(path, spec, rec.timestamps, offsets, index, value, empty)
        remove_parts(t.path, spec)  # of an earlier run in segments, voxelized whole now
        finish(config, t, spec, path, empty, index)
    return path


def finish(config, t, spec, path, empty, index):
    """Reports a grid file just written (its empty submaps) and draws its preview."""
    n, say = len(empty), _say(config)
    if empty.any():
        first = [int(i) for i in empty.nonzero()[0][:5]]
        say(
            f"voxelize: {int(empty.sum())} of {n} frames have an empty submap (flagged in "
            f"`empty`), e.g. frames {first}"
        )
    say(f"wrote {path}: {n} grids, {len(index) / max(n, 1):.0f} non-zero voxels per grid")
    _preview(config, t, spec, path)


def _preview(config, t, spec, path):
    if config.preview:
        from .figure import save_submaps_png  # matplotlib only when a picture is wanted

        png = save_submaps_png(t, load_grids(t.path, spec), path.with_suffix(".png"))
        _say(config)(f"wrote {png}")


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
