"""Training curves as a PNG (TensorBoard gets the same scalars)."""

import numpy as np

from core import plots


def plot(path, history, title):
    """history: list of dicts with 'it' and any of loss, val_recall1, val_loss, k, n,
    zero_fraction."""
    fig, axes = plots.pyplot().subplots(1, 3, figsize=(13, 3.6))

    def series(key):
        pts = [(h["it"], h[key]) for h in history if h.get(key) is not None]
        return np.array(pts).T if pts else (np.zeros(0), np.zeros(0))

    axes[0].plot(*series("loss"), label="train loss")
    axes[0].plot(*series("val_loss"), "o-", label="val loss")
    axes[1].plot(*series("val_recall1"), "o-", label="val recall@1")
    axes[1].set_ylim(0, 1)
    axes[2].plot(*series("zero_fraction"), label="zero-loss fraction (mined)")
    ax = axes[2].twinx()
    ax.plot(*series("k"), "g--", label="k")
    ax.plot(*series("n"), "r:", label="n")
    ax.legend(loc="upper right", fontsize=7)
    for a in axes:
        a.set_xlabel("iteration")
        a.legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    plots.save(fig, path, dpi=90)
