"""Quality of a reconstruction against the simulator's ground truth (and the traversal's poses).

- Point accuracy: each point is taken into the camera of the keyframe that observed it (with that
  keyframe's estimated pose, so drift is measured separately) and compared along its viewing ray
  with the ground-truth surface there (the nearest of the GT depths at the pixel and its 8
  neighbours): distance to the GT surface, absolute and relative to depth.
- Trajectory: ATE as evo's APE (translation RMSE, unaligned and SE(3)-aligned with Umeyama), RPE
  as evo's (translation RMSE of relative poses between consecutive frames), and drift: the
  translation error of relative poses over `drift_distance` metres of path, as a fraction of it.
"""

import numpy as np

from core.frames import index_intrinsics, invert_se3


def point_accuracy(traversal, rec, near=20.0):
    K = index_intrinsics(traversal.intrinsics("left"))
    w, h = traversal.image_size
    errors, depths = [], []
    no_gt = 0
    for k in rec.keyframes:
        X = rec.points_between(k, k)
        if len(X) == 0:
            continue
        Xc = (X - rec.poses[k][:3, 3]) @ rec.poses[k][:3, :3]
        z = Xc[:, 2]
        front = z > 1e-3
        u = np.round(K[0, 0] * Xc[:, 0] / np.where(front, z, 1) + K[0, 2]).astype(int)
        v = np.round(K[1, 1] * Xc[:, 1] / np.where(front, z, 1) + K[1, 2]).astype(int)
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        # the GT surface near the ray: the closest of the 3x3 GT depths around the pixel, so
        # that a point on a silhouette is compared with the surface it belongs to
        depth = traversal.depth(int(k))
        gt = np.zeros(len(X), np.float32)
        best = np.full(len(X), np.inf)
        for dv in (-1, 0, 1):
            for du in (-1, 0, 1):
                uu, vv = np.clip(u + du, 0, w - 1), np.clip(v + dv, 0, h - 1)
                g = np.where(inside, depth[np.where(inside, vv, 0), np.where(inside, uu, 0)], 0)
                better = (g > 0) & (np.abs(g - z) < best)
                gt[better], best[better] = g[better], np.abs(g - z)[better]
        have = gt > 0
        no_gt += int((~have).sum())
        ray = np.linalg.norm(Xc[have] / z[have, None], axis=1)
        errors.append(np.abs(z[have] - gt[have]) * ray)
        depths.append(gt[have])
    if not errors:
        return dict(points=0, points_without_gt=no_gt)
    e, d = np.concatenate(errors), np.concatenate(depths)
    rel = e / d
    close = d <= near
    out = dict(
        points=int(len(e) + no_gt),
        points_without_gt=no_gt,
        median_error_m=float(np.median(e)),
        p90_error_m=float(np.percentile(e, 90)),
        median_relative_error=float(np.median(rel)),
        p90_relative_error=float(np.percentile(rel, 90)),
    )
    if close.any():
        out.update(
            {
                f"median_error_m_within_{near:g}m": float(np.median(e[close])),
                f"median_relative_error_within_{near:g}m": float(np.median(rel[close])),
                f"p90_relative_error_within_{near:g}m": float(np.percentile(rel[close], 90)),
            }
        )
    return out


def umeyama_se3(src, dst):
    """R, t minimising |R src + t - dst|^2 (rigid, no scale) for (N, 3) point sets."""
    ms, md = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((dst - md).T @ (src - ms))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    return R, md - R @ ms


def trajectory_errors(est, ref, valid, drift_distance=10.0):
    est, ref = est[valid], ref[valid]
    if len(est) < 2:
        return dict(frames=int(len(est)))
    pe, pr = est[:, :3, 3], ref[:, :3, 3]
    ate = float(np.sqrt(np.mean(np.sum((pe - pr) ** 2, 1))))
    R, t = umeyama_se3(pe, pr)
    ate_aligned = float(np.sqrt(np.mean(np.sum((pe @ R.T + t - pr) ** 2, 1))))
    rel_e = invert_se3(est[:-1]) @ est[1:]
    rel_r = invert_se3(ref[:-1]) @ ref[1:]
    rpe = float(np.sqrt(np.mean(np.sum((rel_e[:, :3, 3] - rel_r[:, :3, 3]) ** 2, 1))))
    path = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pr, axis=0), axis=1))])
    length = float(path[-1])
    dist = min(drift_distance, length)
    drifts = []
    if dist > 0:
        for i in range(len(est)):
            j = int(np.searchsorted(path, path[i] + dist))
            if j >= len(est):
                break
            de = invert_se3(est[i]) @ est[j]
            dr = invert_se3(ref[i]) @ ref[j]
            drifts.append(np.linalg.norm(de[:3, 3] - dr[:3, 3]) / (path[j] - path[i]))
    return dict(
        frames=int(len(est)),
        path_length_m=length,
        ate_m=ate,
        ate_aligned_m=ate_aligned,
        rpe_m=rpe,
        drift_distance_m=dist,
        relative_drift=float(np.mean(drifts)) if drifts else None,
    )


def summary_lines(report):
    """Human-readable lines of a report.json."""
    lines = [
        f"{report['backend']} on {report['traversal']}: {report['frames']} frames, "
        f"{report['keyframes']} keyframes, {report['points']} points "
        f"({report['points_per_frame']:.0f} per frame), {report['seconds']:.1f} s "
        f"({report['frames_per_second']:.2f} frames/s)"
    ]
    tracked = report.get("tracked_frames")
    if tracked is not None:
        counts = report.get("event_counts") or {}
        lines.append(
            f"  tracked {tracked}/{report['frames']} frames; events: "
            + (", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "none")
        )
        lost = counts.get("tracking lost", 0) + counts.get("unusable", 0)
        if lost > 0.1 * report["frames"]:
            lines.append(
                f"  warning: tracking was lost or impossible at {lost} of {report['frames']} "
                f"frames; treat these points and poses with care (report.json lists the frames)"
            )
    acc = report.get("accuracy")
    if acc and acc.get("median_error_m") is not None:
        line = (
            f"  points vs GT depth: median {acc['median_error_m']:.3f} m, "
            f"p90 {acc['p90_error_m']:.3f} m, "
            f"median {100 * acc['median_relative_error']:.2f} % of depth"
        )
        if "median_relative_error_within_20m" in acc:
            line += f" ({100 * acc['median_relative_error_within_20m']:.2f} % within 20 m)"
        lines.append(line)
    traj = report.get("trajectory")
    if traj and traj.get("ate_m") is not None:
        drift = traj.get("relative_drift")
        lines.append(
            f"  poses: ATE {traj['ate_m']:.3f} m (aligned {traj['ate_aligned_m']:.3f} m), "
            f"RPE {traj['rpe_m']:.3f} m/frame, drift "
            + (
                f"{100 * drift:.2f} % over {traj['drift_distance_m']:.1f} m"
                if drift is not None
                else "n/a"
            )
        )
    return lines
