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
import re
import warnings
from pathlib import PurePosixPath

import numpy as np

from structvpr.errors import DataError

from .colmap import align, collect

MIN_MATCHED = 3                 # registered images matched to frames, for a well-posed Sim(3)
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


def import_colmap(t, n, model, max_residual, log):
    """(Reconstruction, events, alignment report) of the COLMAP model at `model` for the first n
    frames of traversal `t`; a model that matches too few frames is a DataError."""
    import pycolmap  # imported here: the other backends must not need it
    try:
        rec = pycolmap.Reconstruction(str(model))
    except ValueError as e:
        raise DataError(model, f"not a readable COLMAP model (cameras, images, points3D as .bin or "
                               f".txt): {e}") from None
    names = sorted(im.name for im in rec.images.values())
    frames, unmatched = match_frames(names, t.timestamps)
    seen = {}
    for name, i in frames.items():
        if i in seen:
            raise DataError(model, f"images {seen[i]!r} and {name!r} both name frame {i} of {t.path}")
        seen[i] = name
    used = {name: i for name, i in frames.items() if i < n}
    registered = sum(1 for im in rec.images.values() if im.has_pose and im.name in used)
    if registered < MIN_MATCHED:
        raise DataError(model, f"{registered} of its {len(names)} images are registered and match one of "
                               f"the {n} frames of {t.path} (by file name: <timestamp>.png as in "
                               f"stereo/left, or <frame>.png); {len(unmatched)} match no frame, e.g. "
                               f"{', '.join(unmatched[:5]) or '-'}; at least {MIN_MATCHED} are needed")
    residual, poses, valid, S = align(rec, t, n, used.get)
    scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
    alignment = dict(model=str(model), images=len(names), matched_images=len(used),
                     unmatched_images=len(unmatched), unmatched_examples=unmatched[:10],
                     registered_frames=int(valid.sum()), scale=scale,
                     rotation=(S[:3, :3] / scale).tolist(), translation=S[:3, 3].tolist(),
                     residual_rms_m=residual)
    log(f"colmap-import: {model}: {len(used)} of {len(names)} images matched to frames, "
        f"{int(valid.sum())}/{n} frames registered; Sim(3) scale {scale:.4g}, {residual:.3f} m RMS "
        f"from the traversal's poses")
    events = []
    if unmatched:
        detail = f"{len(unmatched)} image(s) match no frame, left out: {', '.join(unmatched[:5])}"
        events.append(dict(frame=-1, timestamp=-1, event="unmatched images", detail=detail))
        warnings.warn(f"{model}: {detail}", stacklevel=2)
    if residual > max_residual:
        detail = f"the model lies {residual:.2f} m (RMS) from the traversal's poses after the Sim(3) fit"
        events.append(dict(frame=-1, timestamp=-1, event="poor model", detail=detail))
        warnings.warn(f"{model}: {detail}", stacklevel=2)
    for i in np.flatnonzero(~valid):
        events.append(dict(frame=int(i), timestamp=int(t.timestamps[i]), event="unregistered",
                           detail="no registered image of this frame in the model"))
    return collect(rec, t, n, poses, valid, used.get, S), events, alignment
