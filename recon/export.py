"""`structvpr export TRAVERSAL --what points|trajectory|model|grids`: a traversal's reconstruction,
trajectory and grids in the formats that the field's tools read. Everything is in the traversal's
world frame (local north-east-down metres about `Traversal.origin`).

- points: binary little-endian PLY (MeshLab, CloudCompare, Open3D): x, y, z (double), red, green,
  blue (the pixel the point falls on in its keyframe's left image; grey where it falls outside)
  and keyframe (int: frame index of the keyframe that observed it). All points, or with `frame`
  the points of that frame's submap: its last `keyframes` keyframes, inside the box at its camera.
- trajectory: est.txt (the tracked frames) and, for a simulated traversal, gt.txt, in TUM
  (`timestamp tx ty tz qx qy qz qw`, seconds) or KITTI format (the 3x4 pose row-major, a line;
  KITTI has no times, so both files list the tracked frames row for row): `evo_ape tum gt.txt est.txt`.
- model: the keyframes and their points as a COLMAP model written by pycolmap (binary or text),
  for COLMAP's GUI and hloc: one PINHOLE camera, an image per tracked keyframe named like its file
  in stereo/left (<timestamp>.png), each point observed once, by its keyframe.
- grids: the centres of the non-zero voxels of one frame's grid as PLY (x, y, z, value).
"""

import dataclasses
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from core.config import COUNT_MAX, choice, ranged, validate, within
from core.errors import ConfigError
from core.files import write_bytes, write_text
from core.frames import US_PER_S, invert_se3, so3_to_quaternion
from simworld.traversal import Traversal

from .cloud import Reconstruction
from .grids import GridSpec, load_grids, submap_windows
from .reconstruct import output_dir
from .submaps import load_source
from .voxelize import BOX_RANGE, DEFAULT_BOX, KEYFRAMES_RANGE, to_box_frame, voxel_centres

FORMATS = {
    "points": ("ply",),
    "trajectory": ("tum", "kitti"),
    "model": ("bin", "txt"),
    "grids": ("ply",),
}
GREY = 128
_PLY_TYPES = {"float64": "double", "float32": "float", "uint8": "uchar", "int32": "int"}


@dataclasses.dataclass
class ExportConfig:
    traversal: str = ""
    models: str = ""  # real RobotCar: the SDK's models/ folder
    what: str = choice("points", *FORMATS)
    format: str = ""  # one of FORMATS[what]; "" the first
    source: str = "stereo-dso"  # the reconstruction (a backend) to export, or "gt"
    frame: int = ranged(
        -1, -1, COUNT_MAX
    )  # points: only this frame's submap (-1: all); grids: the frame
    keyframes: int = within(10, KEYFRAMES_RANGE)  # points of a submap: its last N keyframes
    box: tuple[float, float, float] = within(
        DEFAULT_BOX, BOX_RANGE
    )  # points of a submap: the box at the camera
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
    log = (lambda m: None) if config.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    start = time.perf_counter()
    if config.what == "grids":
        paths = [export_grid(t, config, log)]
    else:
        rec = load_source(t, config.source)
        if config.what == "points":
            paths = [export_points(t, rec, config, log)]
        elif config.what == "trajectory":
            out = Path(config.out or t.path / "export" / f"{config.source}-{fmt}")
            paths = write_trajectories(t, rec, out, fmt)
        else:
            out = Path(config.out or t.path / "export" / f"{config.source}-colmap-{fmt}")
            paths = [write_colmap_model(t, rec, out, binary=fmt == "bin", log=log)]
    log(
        f"export {config.what}: wrote {', '.join(map(str, paths))} in {time.perf_counter() - start:.2f} s"
    )
    return paths


def project(K, pose, xyz):
    """COLMAP pixel coordinates (N, 2) of world points in a camera (pixel centres at +0.5, as the
    traversal's K has them) and their depths."""
    Xc = (xyz - pose[:3, 3]) @ pose[:3, :3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = Xc[:, :2] / z[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


def point_colours(t, rec, xyz, keyframe):
    """RGB (N, 3) uint8 of each point at its pixel in its keyframe's left image; grey outside."""
    K = t.intrinsics("left")
    w, h = t.image_size
    rgb = np.full((len(xyz), 3), GREY, np.uint8)
    for k in np.unique(keyframe):
        sel = np.flatnonzero(keyframe == k)
        uv, z = project(K, rec.poses[k], xyz[sel])
        ok = z > 0
        u = np.floor(np.where(ok, uv[:, 0], -1)).astype(np.int64)  # pixel i spans [i, i+1)
        v = np.floor(np.where(ok, uv[:, 1], -1)).astype(np.int64)
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        rgb[sel[ok]] = t.image(int(k), "left")[v[ok], u[ok]]
    return rgb


def write_ply(path, columns, comments=()):
    """Binary little-endian PLY of one vertex element with `columns` (name -> 1-D array) as its
    properties, in order, written atomically."""
    n = len(next(iter(columns.values())))
    dtype = np.dtype([(name, np.dtype(a.dtype).newbyteorder("<")) for name, a in columns.items()])
    data = np.empty(n, dtype)
    for name, a in columns.items():
        data[name] = a
    header = [
        "ply",
        "format binary_little_endian 1.0",
        *(f"comment {c}" for c in comments),
        f"element vertex {n}",
        *(f"property {_PLY_TYPES[a.dtype.name]} {name}" for name, a in columns.items()),
        "end_header",
    ]
    write_bytes(path, ("\n".join(header) + "\n").encode() + data.tobytes())
    return Path(path)


def _frame_comment(t):
    origin = "unknown" if t.origin is None else " ".join(f"{v:.3f}" for v in t.origin)
    return f"world frame: north-east-down metres about UTM (northing easting down) {origin}"


def export_points(t, rec, config, log):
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
            half = np.asarray(config.box) / 2  # [-half, half), as recon.voxelize bins them
            local = to_box_frame(xyz[keep], rec.poses[config.frame])
            keep[keep] = np.all((local >= -half) & (local < half), axis=1)
        else:
            log(
                f"export: frame {config.frame} has no submap (before the first keyframe or not tracked)"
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


def tum_lines(timestamps, poses):
    """`timestamp tx ty tz qx qy qz qw` lines (seconds; Hamilton quaternion, w last)."""
    lines = []
    for ts, P in zip(np.asarray(timestamps, np.int64), poses):
        w, x, y, z = so3_to_quaternion(P[:3, :3])
        values = " ".join(f"{v:.9f}" for v in (*P[:3, 3], x, y, z, w))
        lines.append(f"{ts // US_PER_S}.{ts % US_PER_S:06d} {values}")
    return lines


def kitti_lines(poses):
    """The first three rows of each 4x4 pose, row-major, a line."""
    return [" ".join(f"{v:.9f}" for v in P[:3].ravel()) for P in poses]


def write_trajectories(t, rec, out, fmt):
    """est.txt of the tracked frames and, for a simulated traversal, gt.txt, in folder `out`."""
    valid, n = rec.valid, len(rec.timestamps)
    trajectories = {"est.txt": (rec.timestamps[valid], rec.poses[valid])}
    if t.has_sim:  # only the simulator's poses are ground truth; a real traversal's are INS
        # TUM is matched by time: every frame; KITTI row by row: the tracked frames
        gt = np.ones(n, bool) if fmt == "tum" else valid
        trajectories["gt.txt"] = (t.timestamps[:n][gt], t.poses[:n][gt])
    paths = []
    for name, (times, poses) in trajectories.items():
        lines = tum_lines(times, poses) if fmt == "tum" else kitti_lines(poses)
        write_text(out / name, "".join(line + "\n" for line in lines))
        paths.append(out / name)
    return paths


def colmap_model(K, size):
    """An empty pycolmap.Reconstruction with one PINHOLE camera (id 1): intrinsics K (pixel centres
    at +0.5, COLMAP's convention) for images of size (w, h)."""
    import pycolmap  # imported here: the other exports must not need it

    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(
        pycolmap.Camera(
            model="PINHOLE",
            width=size[0],
            height=size[1],
            params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            camera_id=1,
        )
    )
    return model


def add_colmap_image(model, image_id, name, pose, keypoints=np.zeros((0, 2))):
    """Image `image_id` of camera 1 at `pose` (camera-to-world, OpenCV axes) with its keypoints."""
    import pycolmap

    model.add_image_with_trivial_frame(
        pycolmap.Image(name=name, keypoints=keypoints, camera_id=1, image_id=image_id),
        pycolmap.Rigid3d(invert_se3(pose)[:3, :4]),
    )


def write_colmap_model(t, rec, out, binary=True, log=print):
    """The tracked keyframes and their points as a COLMAP model in folder `out`."""
    import pycolmap

    K = t.intrinsics("left")
    model = colmap_model(K, t.image_size)
    colours = point_colours(t, rec, rec.xyz, rec.keyframe)
    dropped = 0
    for image_id, k in enumerate((k for k in rec.keyframes if rec.valid[k]), 1):
        lo, hi = np.searchsorted(rec.keyframe, [k, k + 1])
        uv, z = project(K, rec.poses[k], rec.xyz[lo:hi])
        front = np.flatnonzero(z > 0)  # an observation needs a pixel
        dropped += hi - lo - len(front)
        add_colmap_image(model, image_id, t.image_path(int(k)).name, rec.poses[k], uv[front])
        for j, p in enumerate(front):
            track = pycolmap.Track()
            track.add_element(image_id, j)
            model.add_point3D(rec.xyz[lo + p], track, colours[lo + p])
    if dropped:
        log(
            f"export model: {dropped} point(s) behind their keyframe's camera or of an untracked one left out"
        )
    replace_dir(out, model.write_binary if binary else model.write_text)
    return out


def replace_dir(out, write):
    """write(folder) into a new folder beside `out`, then swapped in for it: a reader never sees
    half a model."""
    tmp, old = (out.with_name(f".{out.name}.{os.getpid()}.{end}") for end in ("tmp", "old"))
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)  # not mkdtemp: its mode 0700 would stay on the model's folder
    try:
        write(str(tmp))
        if out.exists():
            os.rename(out, old)
        os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)


def export_grid(t, config, log):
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
        log(f"export: frame {config.frame} has an empty grid")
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
