"""Shared fixtures. `tiny_dataset`: a small simulated dataset for every stage's tests;
`small_benchmark`: every stage's files of one small pipeline run.

Each is made once per test session (and reused by later sessions while the code it depends on and
the settings are unchanged), shared by pytest-xdist workers through a file lock in a cache folder
beside the session's base temp folder.
"""

import contextlib
import fcntl
import hashlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# The tiny world, three conditions (sorted by date: autumn-sun, night, summer-sun), 40 frames
# 1 m apart over the same 40 m of road, 320x240, with GT depth and transient masks.
TINY = dict(
    world="tiny",
    conditions=["summer-sun", "autumn-sun", "night"],
    frames=40,
    distance=40.0,
    resolution=(320, 240),
    seed=0,
    workers=2,
)


def _code_hash(settings, packages=("simworld",)):
    h = hashlib.sha256(repr(sorted(settings.items())).encode())
    code = sorted(
        p for pkg in packages for p in (REPO / pkg).rglob("*") if p.suffix in (".py", ".toml")
    )
    for p in code + sorted((REPO / "scenes").rglob("*.toml")):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _cached(tmp_path_factory, name, key, build, folder):
    """<cache>/<folder>, made (once) by build(<cache>/<folder>)."""
    cache = tmp_path_factory.getbasetemp().parent / f"structvpr-{name}-{key}"
    cache.mkdir(parents=True, exist_ok=True)
    done = cache / "DONE"
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # other workers wait here while one builds
        try:
            if not done.exists():
                build(cache / folder)
                done.write_text("ok\n")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return cache / folder


def cached_dataset(tmp_path_factory, name, **settings):
    """Generates (once) the dataset of `settings` (GenerateConfig fields) and returns its folder."""
    from simworld.generate import GenerateConfig, main

    return _cached(
        tmp_path_factory,
        name,
        _code_hash(settings),
        lambda out: main(GenerateConfig(out=str(out), quiet=True, **settings)),
        "dataset",
    )


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Path of a dataset folder: `<dir>/world.toml`, three traversals (autumn-sun, night,
    summer-sun; open with `simworld.traversal.open_dataset(dir)`), each 40 stereo frames of
    320x240 one metre apart along the same 40 m of the tiny world's route, with sim/ depth,
    masks and meta. Read-only: tests must not write into it."""
    return cached_dataset(tmp_path_factory, "tiny", **TINY)


# The tiny benchmark cut down to what every stage writes, fast: two traversals of 16 frames, one
# appearance run of 4 iterations on 32x24 images, one seed, no baselines (fp32: an `auto` choice
# would be timed).
SMALL_BENCHMARK = f"""extends = "{REPO / "scenes" / "benchmarks" / "tiny.toml"}"
name = "small"
seeds = [0]
workers = 1

[data]
distance = 16.0
conditions = ["summer-sun", "night"]

[split]
train = [0.0, 0.6]
val = [0.6, 0.7]
test = [0.7, 1.0]
gap_m = 1.0

[train]
precision = "fp32"
checkpoint_every = 2
val_every = 2
log_every = 2
appearance = {{iterations = 4, batch_size = 6, lr = 0.001}}
pairs = {{positive_m = 3.0, negative_m = 6.0}}
data = {{image_size = [32, 24]}}

[[runs]]
name = "appearance"
modality = "appearance"

[eval]
baselines = []
dims = [8]
"""


@pytest.fixture(scope="session")
def small_benchmark(tmp_path_factory):
    """Path of a finished `structvpr benchmark` of SMALL_BENCHMARK (its recipe: `<dir>.toml`), run
    in `<dir>` with relative paths (--out .), so that the same command run from a copy of the
    folder writes the same bytes: data/ (two traversals, 2015-06-16-12-30-00 summer-sun and
    2014-12-10-22-30-00 night, each with recon/stereo-dso/ and
    grids/bo_b40x40x20_s16x16x8_n10_stereo-dso.npz),
    runs/appearance-s0/ (with descriptors/), eval/seed-0/, report/. Read-only."""

    def build(out):
        from structvpr import benchmark

        out.mkdir()
        out.with_suffix(".toml").write_text(SMALL_BENCHMARK)
        with contextlib.chdir(out):
            benchmark.main(str(out.with_suffix(".toml")), ".")

    key = _code_hash(
        {"recipe": SMALL_BENCHMARK}, ("simworld", "recon", "learning", "eval", "structvpr")
    )
    return _cached(tmp_path_factory, "small-benchmark", key, build, "benchmark")


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread per test: tests run two at a time (pytest -n 2) on two cores, where two
    threads each spin against each other and run several times slower."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
