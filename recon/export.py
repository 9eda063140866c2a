"""`structvpr export TRAVERSAL --what points|trajectory|model|grids`: a traversal's reconstruction,
trajectory and grids in the formats that the field's tools read. Everything is in the traversal's
world frame (local north-east-down metres about `Traversal.origin`).

- points: binary little-endian PLY (MeshLab, CloudCompare, Open3D): x, y, z (double), red, green,
  blue (the pixel the point falls on in its keyframe's left image; grey where it falls outside)
  and keyframe (int: frame index of the keyframe that observed it). All points, or with `frame`
  the points of that frame's submap: its last `keyframes` keyframes, inside the box at its camera.
- trajectory: est.txt (the tracked frames) and, for a simulated traversal, gt.txt, in TUM
  (`timestamp tx ty tz qx qy qz qw`, seconds) or KITTI format (the 3x4 pose row-major, a line;
  KITTI has no times, so both files list the tracked frames row for row):
  `evo_ape tum gt.txt est.txt`.
- model: the keyframes and their points as a COLMAP model written by pycolmap (binary or text),
  for COLMAP's GUI and hloc: one PINHOLE camera, an image per tracked keyframe named like its file
  in stereo/left (<timestamp>.png), each point observed once, by its keyframe.
- grids: the centres of the non-zero voxels of one frame's grid as PLY (x, y, z, value).

The writers of these formats: recon.export_formats.
"""

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from core.config import COUNT_MAX, choice, ranged, validate, within
from core.errors import ConfigError
from core.voxels import (
    BOX_RANGE,
    DEFAULT_BOX,
    KEYFRAMES_RANGE,
    GridSpec,
    to_box_frame,
    voxel_centres,
)
from simworld.traversal import Traversal

from .cloud import Reconstruction
from .export_formats import point_colours, write_colmap_model, write_ply, write_trajectories
from .grids import load_grids, submap_windows
from .reconstruct import output_dir
from .submaps import load_source

FORMATS = {
    "points": ("ply",),
    "trajectory": ("tum", "kitti"),
    "model": ("bin", "txt"),
    "grids": ("ply",),
}
logger = logging.getLogger(__name__)


@dataclasses.dataclass
class ExportConfig:
    traversal: str = ""
    models: str = ""  # real RobotCar: the SDK's models/ folder
    what: str = choice("points", *FORMATS)
    format: str = ""  # one of FORMATS[what]; "" the first
    source: str = "stereo-dso"  # the reconstruction (a backend) to export, or "gt"
    # points: only this frame's submap (-1: all); grids: the frame
    frame: int = ranged(-1, -1, COUNT_MAX)
    keyframes: int = within(10, KEYFRAMES_RANGE)  # points of a submap: its last N keyframes
    # points of a submap: the box at the camera
    box: tuple[float, float, float] = within(DEFAULT_BOX, BOX_RANGE)
    grid: str = ""  # grids: spec name (default: the one grid file of `source`)
    out: str = ""  # the file (ply) or folder; default TRAVERSAL/export/...
    quiet: bool = False


def main(config):
    """Writes one export of a traversal; returns the paths written."""
    validate(config, "export")  # a config built in code, as loading checks one
    fmt = config.format or FORMATS[config.what][0]
    if fmt not in FORMATS[config.what]:
        raise ConfigError(
            f"{config.what} are written as {' | '.join(FORMATS[config.what])}, not {fmt!r}"
        )
    if not config.traversal:
        raise ConfigError("no traversal given")
    t = Traversal.open(config.traversal, models=config.models or None)
    start = time.perf_counter()
    if config.what == "grids":
        paths = [export_grid(t, config)]
    else:
        rec = load_source(t, config.source)
        if config.what == "points":
            paths = [export_points(t, rec, config)]
        elif config.what == "trajectory":
            out = Path(config.out or t.path / "export" / f"{config.source}-{fmt}")
            paths = write_trajectories(t, rec, out, fmt)
        else:
            out = Path(config.out or t.path / "export" / f"{config.source}-colmap-{fmt}")
            paths = [write_colmap_model(t, rec, out, binary=fmt == "bin")]
    _say(config)(
        f"export {config.what}: wrote {', '.join(map(str, paths))} in "
        f"{time.perf_counter() - start:.2f} s"
    )
    return paths


def _say(config):
    """How an export reports its progress: at INFO, or DEBUG when the config asks for quiet."""
    return logger.debug if config.quiet else logger.info


def _frame_comment(t):
    origin = "unknown" if t.origin is None else " ".join(f"{v:.3f}" for v in t.origin)
    return f"world frame: north-east-down metres about UTM (northing easting down) {origin}"


def export_points(t, rec, config):
    xyz, keyframe = rec.xyz, rec.keyframe
    name = config.source
    if config.frame >= 0:
        if config.frame >= len(rec.timestamps):
            raise ConfigError(
                f"frame {config.frame} out of range: {t.path} has {len(rec.timestamps)} "
                f"reconstructed frames"
            )
        window = submap_windows(rec.keyframes, len(rec.timestamps), config.keyframes)[config.frame]
        keep = np.zeros(len(xyz), bool)
        if window is not None and rec.valid[config.frame]:
            keep = (keyframe >= window[0]) & (keyframe <= window[1])
            half = np.asarray(config.box) / 2  # [-half, half), as core.voxels bins them
            local = to_box_frame(xyz[keep], rec.poses[config.frame])
            keep[keep] = np.all((local >= -half) & (local < half), axis=1)
        else:
            _say(config)(
                f"export: frame {config.frame} has no submap (before the first keyframe or not "
                f"tracked)"
            )
        xyz, keyframe = xyz[keep], keyframe[keep]
        name += f"_frame{config.frame}"
    out = Path(config.out or t.path / "export" / f"{name}.ply")
    rgb = point_colours(t, rec, xyz, keyframe)
    return write_ply(
        out,
        dict(
            x=xyz[:, 0],
            y=xyz[:, 1],
            z=xyz[:, 2],
            red=rgb[:, 0],
            green=rgb[:, 1],
            blue=rgb[:, 2],
            keyframe=keyframe.astype(np.int32),
        ),
        [f"structvpr {config.source} points of {t.path.name}", _frame_comment(t)],
    )


def export_grid(t, config):
    if config.frame < 0:
        raise ConfigError("export grids: which frame? give frame (--frame I)")
    spec = config.grid or _only_grid(t, config.source)
    grids = load_grids(t.path, spec)
    if config.frame >= len(grids):
        raise ConfigError(f"frame {config.frame} out of range: {grids.path} has {len(grids)} grids")
    source = grids.spec.source
    poses = t.poses if source == "gt" else Reconstruction.load(output_dir(t.path, source)).poses
    index, value = grids.sparse(config.frame)
    if grids.empty[config.frame]:
        _say(config)(f"export: frame {config.frame} has an empty grid")
    xyz = voxel_centres(index, poses[config.frame], grids.spec.box, grids.spec.shape)
    out = Path(config.out or t.path / "export" / f"{grids.spec.name}_frame{config.frame}.ply")
    return write_ply(
        out,
        dict(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], value=value.astype(np.float32)),
        [
            f"structvpr grid {grids.spec.name} of {t.path.name}, frame {config.frame}: "
            f"non-zero voxel centres",
            _frame_comment(t),
        ],
    )


def _only_grid(t, source):
    names = sorted(p.stem for p in (t.path / "grids").glob("*.npz"))
    ours = [n for n in names if _spec_source(n) == source]
    if len(ours) != 1:
        raise ConfigError(
            f"{t.path / 'grids'}: {len(ours)} grid files of source {source!r}; name one "
            f"with --grid ({', '.join(names) or 'none there: run `structvpr voxelize` first'})"
        )
    return ours[0]


def _spec_source(name):
    try:
        return GridSpec.from_name(name).source
    except ValueError:
        return None
