"""The files `structvpr export` writes (recon.export), in the formats other tools read: binary
PLY of coloured points or voxel centres, trajectories in TUM or KITTI format, and COLMAP models
written by pycolmap (imported only where a model is written: the other formats must not need
it). A folder is replaced whole (`replace_dir`), so that a reader never sees half of one."""

import logging
import os
import shutil
from pathlib import Path

import numpy as np

from core.files import write_bytes, write_text
from core.frames import US_PER_S, invert_se3, so3_to_quaternion

logger = logging.getLogger(__name__)

GREY = 128  # the colour of a point outside its keyframe's image
_PLY_TYPES = {"float64": "double", "float32": "float", "uint8": "uchar", "int32": "int"}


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


def add_colmap_image(model, image_id, name, pose, keypoints=None):
    """Image `image_id` of camera 1 at `pose` (camera-to-world, OpenCV axes) with its keypoints
    (N, 2), none by default."""
    import pycolmap

    keypoints = np.zeros((0, 2)) if keypoints is None else keypoints

    model.add_image_with_trivial_frame(
        pycolmap.Image(name=name, keypoints=keypoints, camera_id=1, image_id=image_id),
        pycolmap.Rigid3d(invert_se3(pose)[:3, :4]),
    )


def write_colmap_model(t, rec, out, binary=True):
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
        logger.info(
            f"export model: {dropped} point(s) behind their keyframe's camera or of an untracked "
            f"one left out"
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
