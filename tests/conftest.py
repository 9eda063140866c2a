"""Shared fixtures. `tiny_dataset`: a small simulated dataset for every stage's tests.

The dataset is generated once per test session (and reused by later sessions while simworld's
code and the settings are unchanged), shared by pytest-xdist workers through a file lock in a
cache folder beside the session's base temp folder.
"""
import fcntl
import hashlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# The tiny world, three conditions (sorted by date: autumn-sun, night, summer-sun), 40 frames
# 1 m apart over the same 40 m of road, 320x240, with GT depth and transient masks.
TINY = dict(world="tiny", conditions=["summer-sun", "autumn-sun", "night"], frames=40, distance=40.0,
            resolution=(320, 240), seed=0, workers=2)


def _code_hash(settings):
    h = hashlib.sha256(repr(sorted(settings.items())).encode())
    for p in sorted((REPO / "simworld").glob("*.py")) + sorted((REPO / "scenes").rglob("*.toml")):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def cached_dataset(tmp_path_factory, name, **settings):
    """Generates (once) the dataset of `settings` (GenerateConfig fields) and returns its folder."""
    from simworld.generate import GenerateConfig, main
    cache = tmp_path_factory.getbasetemp().parent / f"structvpr-{name}-{_code_hash(settings)}"
    cache.mkdir(parents=True, exist_ok=True)
    done = cache / "DONE"
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # other workers wait here while one generates
        try:
            if not done.exists():
                main(GenerateConfig(out=str(cache / "dataset"), quiet=True, **settings))
                done.write_text("ok\n")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return cache / "dataset"


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Path of a dataset folder: `<dir>/world.toml`, three traversals (autumn-sun, night,
    summer-sun; open with `simworld.traversal.open_dataset(dir)`), each 40 stereo frames of
    320x240 one metre apart along the same 40 m of the tiny world's route, with sim/ depth,
    masks and meta. Read-only: tests must not write into it."""
    return cached_dataset(tmp_path_factory, "tiny", **TINY)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread per test: tests run two at a time (pytest -n 2) on two cores, where two
    threads each spin against each other and run several times slower."""
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
