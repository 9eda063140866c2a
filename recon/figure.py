"""Pictures of a reconstruction: a few submaps (each frame's image beside the top and side views of
its grid), and the trajectory against the reference poses with its drift."""

import numpy as np

from core import plots


def pick_frames(grids, count=4):
    """Up to `count` frames spread over the traversal, non-empty ones where there are any."""
    full = np.flatnonzero(~grids.empty)
    pool = full if len(full) else np.arange(len(grids))
    return pool[np.linspace(0, len(pool) - 1, min(count, len(pool))).astype(int)]


def save_submaps_png(traversal, grids, path, frames=None):
    frames = pick_frames(grids) if frames is None else np.asarray(frames)
    X, Y, Z = grids.spec.box
    fig, axes = plots.pyplot().subplots(
        len(frames),
        3,
        figsize=(13, 3.2 * len(frames)),
        squeeze=False,
        gridspec_kw=dict(width_ratios=[4 / 3, 1, 1]),
    )
    dense = grids.dense(frames)
    for row, (i, g) in enumerate(zip(frames, dense)):
        ax = axes[row]
        ax[0].imshow(traversal.image(int(i), "left"))
        ax[0].set_title(
            f"frame {i}  ({grids.timestamps[i]})" + ("  empty grid" if grids.empty[i] else "")
        )
        # top view: forward (x) up, right (y) to the right;
        # side view: forward to the right, down (z) down
        occ = g > 0  # occupied voxels along the view axis: structure, not point density
        ax[1].imshow(
            np.sqrt(occ.sum(axis=2))[::-1],
            cmap="magma",
            extent=(-Y / 2, Y / 2, -X / 2, X / 2),
            aspect="equal",
        )
        ax[1].set_title("top view (x forward, y right)")
        ax[1].set_xlabel("y [m]")
        ax[1].set_ylabel("x [m]")
        ax[2].imshow(
            np.sqrt(occ.sum(axis=1)).T,
            cmap="magma",
            extent=(-X / 2, X / 2, Z / 2, -Z / 2),
            aspect="equal",
        )
        ax[2].set_title("side view (z down)")
        ax[2].set_xlabel("x [m]")
        ax[2].set_ylabel("z [m]")
        for a in ax:
            a.tick_params(labelsize=7)
        ax[0].axis("off")
    fig.suptitle(f"{traversal.name}: {grids.spec.name}")
    fig.tight_layout()
    return plots.save(fig, path, dpi=80)


def save_trajectory_png(traversal, rec, report, path):
    """The estimated trajectory against the traversal's poses from above (east right, north up),
    the frames where tracking was lost marked on the reference, and the position error against
    the distance travelled (the drift)."""
    n = len(rec.timestamps)
    ref, est, valid = traversal.poses[:n, :3, 3], rec.poses[:, :3, 3], rec.valid
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    error = np.linalg.norm(est - ref, axis=1)
    label = "ground truth" if traversal.has_sim else "traversal poses"
    fig, (top, drift) = plots.pyplot().subplots(1, 2, figsize=(11, 4.5))
    top.plot(ref[:, 1], ref[:, 0], color="0.3", lw=2, label=label)
    # NaN between tracked runs: a lost stretch is a gap, not a straight line across it
    top.plot(
        np.where(valid, est[:, 1], np.nan),
        np.where(valid, est[:, 0], np.nan),
        color="tab:blue",
        lw=1.2,
        label=f"{report['backend']} estimate",
    )
    drift.plot(travelled, np.where(valid, error, np.nan), color="tab:blue")
    if (~valid).any():
        top.plot(
            ref[~valid, 1],
            ref[~valid, 0],
            "x",
            color="tab:red",
            ms=7,
            mew=2,
            zorder=3,
            label=f"lost ({int((~valid).sum())} frames)",
        )
        for d in travelled[~valid]:
            drift.axvline(d, color="tab:red", alpha=0.25, lw=1)
    top.plot(ref[0, 1], ref[0, 0], "o", color="0.3", label="start")
    top.set(xlabel="east [m]", ylabel="north [m]", title=f"{traversal.name}: from above")
    top.set_aspect("equal", adjustable="datalim")  # a straight drive keeps a readable box
    top.legend(fontsize=7)
    traj = report.get("trajectory") or {}
    summary = "" if traj.get("ate_m") is None else f"ATE {traj['ate_m']:.3f} m"
    if traj.get("relative_drift") is not None:
        summary += (
            f", drift {100 * traj['relative_drift']:.2f} % over {traj['drift_distance_m']:.0f} m"
        )
    drift.set(
        xlabel="distance travelled [m]",
        ylabel=f"position error against the {label} [m]",
        title=summary or "position error",
        ylim=(0, None),
    )
    fig.tight_layout()
    return plots.save(fig, path, dpi=90)
