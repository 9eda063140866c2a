"""`colmap-import`: an existing COLMAP reconstruction of a traversal's left images (made by COLMAP,
hloc, or any tool that writes COLMAP models) as the traversal's reconstruction, so that voxelize
and everything after it run on it.

Images are matched to frames by file name, folders and extension aside: the traversal's own
`<timestamp>.png` (stereo/left) or colmap-known's `<frame>.png` (six digits). The model is brought
into the traversal's world frame by the Sim(3) that colmap-sfm fits (recon.colmap.align: rotation
from the camera rotations, scale and translation from the camera centres), reported in
report.json with its residual. Every point that a matched image observes is kept: the model's
own tool has filtered them already.
"""

import logging
import re
import struct
import warnings
from pathlib import Path, PurePosixPath

import numpy as np

from core.errors import DataError

from .colmap import align, collect

logger = logging.getLogger(__name__)

MIN_MATCHED = 3  # registered images matched to frames, for a well-posed Sim(3)
_FRAME_NAME = re.compile(r"\d{6}")


def match_frames(names, timestamps):
    """({name: frame index}, [names that match no frame]) for a model's image names."""
    by_stamp = {str(int(ts)): i for i, ts in enumerate(timestamps)}
    frames, unmatched = {}, []
    for name in names:
        stem = PurePosixPath(name.replace("\\", "/")).stem
        i = by_stamp.get(stem)
        if i is None and _FRAME_NAME.fullmatch(stem) and int(stem) < len(timestamps):
            i = int(stem)
        if i is None:
            unmatched.append(name)
        else:
            frames[name] = i
    return frames, unmatched


def import_colmap(t, n, model, max_residual):
    """(Reconstruction, events, alignment report) of the COLMAP model at `model` for the first n
    frames of traversal `t`; a model that matches too few frames is a DataError."""
    rec = read_model(model)
    names = sorted(im.name for im in rec.images.values())
    used, unmatched = _frames_used(model, names, t, n)
    registered = sum(1 for im in rec.images.values() if im.has_pose and im.name in used)
    if registered < MIN_MATCHED:
        raise DataError(
            model,
            f"{registered} of its {len(names)} images are registered and match one of "
            f"the {n} frames of {t.path} (by file name: <timestamp>.png as in "
            f"stereo/left, or <frame>.png); {len(unmatched)} match no frame, e.g. "
            f"{', '.join(unmatched[:5]) or '-'}; at least {MIN_MATCHED} are needed",
        )
    residual, poses, valid, S = align(rec, t, n, used.get)
    scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
    alignment = dict(
        model=str(model),
        images=len(names),
        matched_images=len(used),
        unmatched_images=len(unmatched),
        unmatched_examples=unmatched[:10],
        registered_frames=int(valid.sum()),
        scale=scale,
        rotation=(S[:3, :3] / scale).tolist(),
        translation=S[:3, 3].tolist(),
        residual_rms_m=residual,
    )
    logger.info(
        f"colmap-import: {model}: {len(used)} of {len(names)} images matched to frames, "
        f"{int(valid.sum())}/{n} frames registered; Sim(3) scale {scale:.4g}, {residual:.3f} m RMS "
        f"from the traversal's poses"
    )
    events = _events(t, model, unmatched, residual, max_residual, valid)
    return collect(rec, t, n, poses, valid, used.get, S), events, alignment


def read_model(model):
    """The pycolmap.Reconstruction in folder `model`, its binary files checked first; an
    unreadable one is a DataError."""
    import pycolmap  # imported here: the other backends must not need it

    check_binary_model(model)
    try:
        return pycolmap.Reconstruction(str(model))
    except (ValueError, IndexError, RuntimeError, MemoryError) as e:  # COLMAP's checks, its words
        # which file is at fault COLMAP does not say: they disagree with each other
        files = sorted(p.name for p in Path(model).glob("*") if p.suffix in (".bin", ".txt"))
        raise DataError(
            model,
            f"not a readable COLMAP model (cameras, images, points3D as .bin or "
            f".txt; here {', '.join(files) or 'none'}): {e}",
        ) from None


def _frames_used(model, names, t, n):
    """({image name: frame} of the images matched to the first n frames, [unmatched names]); two
    images of one frame are a DataError."""
    frames, unmatched = match_frames(names, t.timestamps)
    seen = {}
    for name, i in frames.items():
        if i in seen:
            raise DataError(
                model, f"images {seen[i]!r} and {name!r} both name frame {i} of {t.path}"
            )
        seen[i] = name
    return {name: i for name, i in frames.items() if i < n}, unmatched


def _events(t, model, unmatched, residual, max_residual, valid):
    """The report's events of an import (unmatched images and a poor fit also warned about)."""
    events = []
    if unmatched:
        detail = f"{len(unmatched)} image(s) match no frame, left out: {', '.join(unmatched[:5])}"
        events.append(dict(frame=-1, timestamp=-1, event="unmatched images", detail=detail))
        warnings.warn(f"{model}: {detail}", stacklevel=3)
    if residual > max_residual:
        detail = (
            f"the model lies {residual:.2f} m (RMS) from the traversal's poses after the Sim(3) fit"
        )
        events.append(dict(frame=-1, timestamp=-1, event="poor model", detail=detail))
        warnings.warn(f"{model}: {detail}", stacklevel=3)
    for i in np.flatnonzero(~valid):
        events.append(
            dict(
                frame=int(i),
                timestamp=int(t.timestamps[i]),
                event="unregistered",
                detail="no registered image of this frame in the model",
            )
        )
    return events


# -- the layout of a binary model ------------------------------------------------------------------


def check_binary_model(model):
    """Reads the .bin files of a COLMAP model through for their layout: the counts they hold must
    account for every byte. pycolmap's reader trusts them, and a truncated or damaged file sends it
    past its end, where it reads zeros: it then accepts the file, fails anywhere, or allocates
    without bound. A DataError names the file."""
    for name, walk in (
        ("rigs.bin", _walk_rigs),
        ("cameras.bin", _walk_cameras),
        ("frames.bin", _walk_frames),
        ("images.bin", _walk_images),
        ("points3D.bin", _walk_points3d),
    ):
        path = Path(model) / name
        if not path.is_file():
            continue
        data = _Bytes(path.read_bytes())
        try:
            for _ in range(data.take("Q")[0]):
                walk(data)
        except ValueError as e:
            raise DataError(path, f"not a COLMAP {name}: {e}") from None
        if data.at != len(data.data):
            raise DataError(
                path, f"not a COLMAP {name}: {len(data.data) - data.at} bytes after its last record"
            )


class _Bytes:
    def __init__(self, data):
        self.data, self.at = data, 0

    def take(self, fmt):
        try:
            values = struct.unpack_from("<" + fmt, self.data, self.at)
        except struct.error:
            raise ValueError(f"it ends inside a record (byte {self.at})") from None
        self.at += struct.calcsize("<" + fmt)
        return values

    def skip(self, size):
        if self.at + size > len(self.data):
            raise ValueError(f"it ends inside a record (byte {self.at}, {size} more to come)")
        self.at += size

    def name(self):
        end = self.data.find(b"\0", self.at)
        if end < 0:
            raise ValueError(f"an image name runs to its end (byte {self.at})")
        self.at = end + 1


def _walk_rigs(b):
    _, sensors = b.take("II")
    b.skip(8 * min(sensors, 1))  # the reference sensor: type, id
    for _ in range(max(sensors - 1, 0)):
        has_pose = b.take("iIB")[2]
        b.skip(56 * bool(has_pose))  # sensor_from_rig: quaternion, translation


def _walk_cameras(b):
    import pycolmap

    _, model_id, _, _ = b.take("IiQQ")
    try:
        params = len(
            pycolmap.Camera.create_from_model_id(
                1, pycolmap.CameraModelId(model_id), 1.0, 1, 1
            ).params
        )
    except (ValueError, TypeError):
        raise ValueError(f"unknown camera model {model_id} (byte {b.at - 24})") from None
    b.skip(8 * params)


def _walk_frames(b):
    data_ids = b.take("II7dI")[-1]
    b.skip(16 * data_ids)  # sensor type, sensor id, data id


def _walk_images(b):
    b.take("I7dI")  # id, quaternion, translation, camera
    b.name()
    b.skip(24 * b.take("Q")[0])  # x, y, point3D id of each keypoint


def _walk_points3d(b):
    b.skip(8 + 24 + 3 + 8)  # id, xyz, colour, error
    b.skip(8 * b.take("Q")[0])  # image id, keypoint index of each observation
