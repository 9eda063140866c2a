"""A picture of a few submaps: each frame's image beside the top and side views of its grid."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from structvpr.files import atomic_path  # noqa: E402


def pick_frames(grids, count=4):
    """Up to `count` frames spread over the traversal, non-empty ones where there are any."""
    full = np.flatnonzero(~grids.empty)
    pool = full if len(full) else np.arange(len(grids))
    return pool[np.linspace(0, len(pool) - 1, min(count, len(pool))).astype(int)]


def save_submaps_png(traversal, grids, path, frames=None):
    frames = pick_frames(grids) if frames is None else np.asarray(frames)
    X, Y, Z = grids.spec.box
    fig, axes = plt.subplots(len(frames), 3, figsize=(13, 3.2 * len(frames)), squeeze=False,
                             gridspec_kw=dict(width_ratios=[4 / 3, 1, 1]))
    dense = grids.dense(frames)
    for row, (i, g) in enumerate(zip(frames, dense)):
        ax = axes[row]
        ax[0].imshow(traversal.image(int(i), "left"))
        ax[0].set_title(f"frame {i}  ({grids.timestamps[i]})" + ("  empty grid" if grids.empty[i] else ""))
        # top view: forward (x) up, right (y) to the right; side view: forward to the right, down (z) down
        occ = g > 0  # occupied voxels along the view axis: structure, not point density
        ax[1].imshow(np.sqrt(occ.sum(axis=2))[::-1], cmap="magma", extent=(-Y / 2, Y / 2, -X / 2, X / 2),
                     aspect="equal")
        ax[1].set_title("top view (x forward, y right)")
        ax[1].set_xlabel("y [m]")
        ax[1].set_ylabel("x [m]")
        ax[2].imshow(np.sqrt(occ.sum(axis=1)).T, cmap="magma", extent=(-X / 2, X / 2, Z / 2, -Z / 2), aspect="equal")
        ax[2].set_title("side view (z down)")
        ax[2].set_xlabel("x [m]")
        ax[2].set_ylabel("z [m]")
        for a in ax:
            a.tick_params(labelsize=7)
        ax[0].axis("off")
    fig.suptitle(f"{traversal.name}: {grids.spec.name}")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
    return path
