"""Matplotlib for the figures of every stage: the Agg backend (no display needed, imported only when
a figure is drawn: `structvpr --help` must not load matplotlib) and PNGs written atomically."""

from pathlib import Path

from .files import atomic_path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path, dpi=100):
    """Writes `fig` as a PNG at `path` (atomically) and closes it; returns the path."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    pyplot().close(fig)
    return Path(path)
