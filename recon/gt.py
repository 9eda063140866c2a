"""The ground-truth structure of a simulated traversal as a Reconstruction (grid source "gt"): the
simulator's depth back-projected with the ground-truth poses at keyframes chosen by distance and
turn, on a regular pixel lattice (so that it does not depend on the light or the weather), with
transient objects (masks/transient) left out. The upper bound for sim-to-real studies."""

import numpy as np

from core.errors import DataError
from core.frames import backproject, index_intrinsics, rotation_angle_deg

from .cloud import Reconstruction


def select_keyframes(poses, distance, angle_deg):
    """Frame indices: the first, then each frame that moved `distance` metres or turned `angle_deg`
    from the previous keyframe."""
    keep = [0]
    for i in range(1, len(poses)):
        last = poses[keep[-1]]
        moved = np.linalg.norm(poses[i][:3, 3] - last[:3, 3])
        R = last[:3, :3].T @ poses[i][:3, :3]
        turned = rotation_angle_deg(R)
        if moved >= distance or turned >= angle_deg:
            keep.append(i)
    return np.array(keep)


def gt_reconstruction(
    t, frames=None, stride=8, keyframe_distance=1.0, keyframe_angle=5.0, max_depth=40.0
):
    if not t.has_sim:
        raise DataError(
            t.path, "no sim/ folder: ground-truth structure exists only for simulated traversals"
        )
    n = len(t) if frames is None else frames
    K = index_intrinsics(t.intrinsics("left"))
    w, h = t.image_size
    u, v = np.meshgrid(np.arange(stride // 2, w, stride), np.arange(stride // 2, h, stride))
    u, v = u.ravel(), v.ravel()
    xy = np.stack([u, v], axis=1).astype(np.float64)
    xyz, owner = [], []
    keyframes = select_keyframes(t.poses[:n], keyframe_distance, keyframe_angle)
    for k in keyframes:
        z = t.depth(int(k))[v, u].astype(np.float64)
        ok = (z > 0) & (z <= max_depth)
        try:
            ok &= ~t.mask(int(k), "left", "transient")[v, u]
        except DataError:
            pass  # no transient mask written for this traversal
        P = t.poses[k]
        pts = backproject(K, xy[ok], z[ok]) @ P[:3, :3].T + P[:3, 3]
        xyz.append(pts)
        owner.append(np.full(len(pts), k))
    return Reconstruction(
        np.concatenate(xyz),
        np.concatenate(owner),
        t.timestamps[:n],
        t.poses[:n],
        np.ones(n, bool),
        keyframes,
    )
