"""Ray as the second executor of core.parallel: on a local cluster of two worker processes,
generate, reconstruct and voxelize write the same files, byte for byte, as one local process; a
worker killed mid-traversal is retried and the dataset still comes out whole and identical; a
failing job reports its own error."""

import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from core.log import LOG_FILE  # noqa: E402
from core.parallel import RAY_OBJECT_STORE  # noqa: E402
from simworld.traversal import JOURNAL  # noqa: E402
from structvpr.cli import main as cli  # noqa: E402

GEN = [
    "generate",
    "--world",
    "tiny",
    "--conditions",
    "summer-sun,night",
    "--frames",
    "30",
    "--distance",
    "30",
    "--resolution",
    "160x120",
    "--no-contact-sheet",
]


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of two CPUs on loopback; run_jobs uses the connection it finds."""
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        object_store_memory=RAY_OBJECT_STORE,
        logging_level="warning",
    )
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The dataset generated in this process, the plain way."""
    out = tmp_path_factory.mktemp("local") / "data"
    assert cli([*GEN, "--out", str(out)]) == 0
    return out


def _tree(root):
    """{path: bytes} of the files below root, but for logs (they have the times of the runs)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != LOG_FILE
    }


def _assert_same(a, b):
    ta, tb = _tree(a), _tree(b)
    assert ta.keys() == tb.keys()
    for key in ta:
        assert ta[key] == tb[key], key


def test_ray_gives_the_same_dataset_byte_for_byte(cluster, reference, tmp_path):
    out = tmp_path / "data"
    assert cli([*GEN, "--out", str(out), "--ray", "auto"]) == 0
    _assert_same(reference, out)
    assert len(_tree(out)) > 2 * 4 * 30  # left, right, depth x2, masks per frame

    local, distributed = tmp_path / "local", tmp_path / "ray"
    for d in (local, distributed):
        shutil.copytree(reference, d)
    grid = ["--shape", "16", "16", "8", "--no-preview", "--quiet"]
    assert cli(["reconstruct", str(local), "--workers", "1", "--frames", "8", "--quiet"]) == 0
    assert cli(["voxelize", str(local), "--workers", "1", *grid]) == 0
    assert cli(["reconstruct", str(distributed), "--ray", "auto", "--frames", "8", "--quiet"]) == 0
    assert (
        cli(["voxelize", str(distributed), "--ray", "auto", "--segment-frames", "3", *grid]) == 0
    )  # 3 a traversal
    for t in sorted(p.name for p in local.iterdir() if p.is_dir()):
        for sub in ("recon", "grids"):
            a, b = _tree(local / t / sub), _tree(distributed / t / sub)
            npz = [k for k in a if k.endswith(".npz")]
            assert len(npz) == (2 if sub == "recon" else 1)  # points and poses | one grid set
            for k in npz:
                assert a[k] == b[k], (t, k)


def test_segments_of_a_traversal_on_ray_give_the_same_dataset(cluster, reference, tmp_path):
    out = tmp_path / "data"
    assert (
        cli([*GEN, "--out", str(out), "--ray", "auto", "--segment-frames", "8"]) == 0
    )  # 4 segments a traversal
    assert not list(out.rglob(".segments"))
    _assert_same(reference, out)


def test_an_interrupted_segment_and_an_interrupted_join_resume_to_the_same_files(
    tmp_path, monkeypatch
):
    from simworld import generate as G
    from simworld import render_jobs
    from simworld.traversal import TraversalWriter, read_journal

    small = dict(
        world="tiny",
        conditions=["summer-sun"],
        frames=20,
        distance=20.0,
        resolution=(96, 72),
        quiet=True,
        contact_sheet=False,
    )
    G.main(G.GenerateConfig(out=str(tmp_path / "whole"), segment_frames=0, **small))
    cfg = G.GenerateConfig(
        out=str(tmp_path / "split"), segment_frames=6, **small
    )  # 0-6, 6-12, 12-18, 18-20
    job = G.plan(cfg)[0]

    def interrupt(label, i, n, secs):
        if i == 3:
            raise KeyboardInterrupt

    G._write_world(tmp_path / "split", G.Rc.load("tiny"))
    with pytest.raises(KeyboardInterrupt):  # a segment killed after 3 of its frames
        render_jobs.render_segment(G.Rc.resolve("tiny"), cfg, job, 6, 12, progress=interrupt)
    adopt, calls = TraversalWriter.adopt, []

    def adopt_then_interrupt(self, *args):
        calls.append(args)
        if len(calls) == 9:
            raise KeyboardInterrupt
        return adopt(self, *args)

    monkeypatch.setattr(TraversalWriter, "adopt", adopt_then_interrupt)
    with pytest.raises(KeyboardInterrupt):  # the segments rendered (one resumed), the join killed
        G.main(cfg)
    monkeypatch.undo()
    path = tmp_path / "split" / job.name
    assert len(read_journal(path)) == 8 and len(list((path / render_jobs.SEGMENTS).iterdir())) == 4
    summary = G.main(cfg)
    assert summary["traversals"][0]["resumed_at"] == 20  # nothing rendered again
    assert not (path / render_jobs.SEGMENTS).exists()
    _assert_same(tmp_path / "whole", tmp_path / "split")


def test_voxelize_in_segments_gives_the_same_grids(cluster, reference, tmp_path, capsys):
    whole, split = tmp_path / "whole", tmp_path / "split"
    for d in (whole, split):
        shutil.copytree(reference, d)
    grid = [
        "--source",
        "gt",
        "--grid",
        "so",
        "--shape",
        "16",
        "16",
        "8",
        "--keyframes",
        "4",
        "--no-preview",
    ]
    assert cli(["voxelize", str(whole), "--workers", "1", "--segment-frames", "0", *grid]) == 0
    capsys.readouterr()
    assert (
        cli(["voxelize", str(split), "--ray", "auto", "--segment-frames", "8", *grid]) == 0
    )  # 4 a traversal
    assert capsys.readouterr().out.count("[24:30]] done") == 2  # the job lines: progress
    for t in sorted(p.name for p in whole.iterdir() if p.is_dir()):
        a, b = _tree(whole / t / "grids"), _tree(split / t / "grids")
        assert a.keys() == b.keys() and len(a) == 1  # the grid file, no parts left
        assert a == b, t


def _descendants(pid):
    """Process ids below `pid` (the Ray processes this test's cluster started)."""
    children = {}
    for d in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            return f.read()
    except OSError:
        return ""


def test_a_worker_killed_mid_traversal_is_retried_and_nothing_is_lost(
    cluster, reference, tmp_path, capsys
):
    out = tmp_path / "data"
    killed = {}

    def kill_one_busy_worker():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            # both traversals half-written: whichever worker dies, its traversal is
            counts = [len(j.read_text().splitlines()) for j in out.glob(f"*/{JOURNAL}")]
            busy = [p for p in _descendants(os.getpid()) if _cmdline(p).startswith("ray::_ray_job")]
            if len(counts) == 2 and all(5 <= n < 25 for n in counts) and busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.update(pid=busy[0], frames=counts)
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_busy_worker)
    killer.start()
    try:
        assert cli([*GEN, "--out", str(out), "--ray", "auto"]) == 0
    finally:
        killer.join()
    assert killed, "no worker was caught mid-traversal"
    assert not list(out.rglob(".*.tmp*"))  # nor the temporary files of a killed writer
    assert "(resumed at frame" in capsys.readouterr().out  # the retry went on from the journal
    _assert_same(reference, out)  # every frame once: none lost, none duplicated


def test_a_worker_killed_mid_segment_is_retried_and_nothing_is_lost(
    cluster, reference, tmp_path, capsys
):
    from simworld.render_jobs import SEGMENTS

    out = tmp_path / "data"
    killed = {}

    def kill_one_busy_worker():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            # two segments half-written: whichever worker dies, its segment is
            counts = [
                len(j.read_text().splitlines()) for j in out.glob(f"*/{SEGMENTS}/*/{JOURNAL}")
            ]
            busy = [p for p in _descendants(os.getpid()) if _cmdline(p).startswith("ray::_ray_job")]
            if sum(1 <= n < 14 for n in counts) == 2 and busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.update(pid=busy[0], frames=counts)
            time.sleep(0.01)  # a 15-frame segment takes well under a second: look often

    killer = threading.Thread(target=kill_one_busy_worker)
    killer.start()
    try:  # 2 segments of 15 frames a traversal, 4 jobs on 2 CPUs
        assert cli([*GEN, "--out", str(out), "--ray", "auto", "--segment-frames", "15"]) == 0
    finally:
        killer.join()
    assert killed, "no worker was caught mid-segment"
    assert not list(out.rglob(".*.tmp*")) and not list(out.rglob(SEGMENTS))
    assert (
        "(resumed at frame" in capsys.readouterr().out
    )  # the retried segment went on from its journal
    _assert_same(reference, out)


def test_a_failing_job_reports_its_own_error(cluster, reference, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(reference, data)
    travs = sorted(p for p in data.iterdir() if p.is_dir())
    bad = travs[0] / "stereo" / "left"
    for p in sorted(bad.iterdir())[2:4]:
        p.write_bytes(b"not a png")
    assert cli(["reconstruct", str(data), "--ray", "auto", "--frames", "6", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "error" in err and "RayTaskError" not in err
    assert (travs[1] / "recon" / "stereo-dso" / "report.json").is_file()
    assert not (travs[0] / "recon" / "stereo-dso" / "report.json").exists()


def test_evaluate_describes_on_ray_as_locally(cluster, reference, tmp_path):
    from eval.config import EvalConfig
    from eval.sources import run_sources
    from learning.config import StageConfig, TrainConfig
    from learning.toy import toy_samples
    from learning.train import train_samples
    from simworld.traversal import open_dataset

    cfg = TrainConfig(
        modality="appearance", staged=False, precision="fp32", appearance=StageConfig(2, 6, 1e-3)
    )
    train_samples(cfg, toy_samples(traversals=2, length_m=40), None, tmp_path / "local")
    shutil.copytree(tmp_path / "local", tmp_path / "ray")
    travs = open_dataset(reference)
    test = {t.name: np.arange(len(t) // 2, len(t)) for t in travs}
    train = {t.name: np.arange(len(t) // 2) for t in travs}
    a = run_sources([tmp_path / "local"], travs, EvalConfig(precision="fp32"), test, train)
    b = run_sources(
        [tmp_path / "ray"], travs, EvalConfig(precision="fp32", ray="auto"), test, train
    )
    assert a[0].descriptors.keys() == b[0].descriptors.keys() == {t.name for t in travs}
    for name in a[0].descriptors:
        assert (tmp_path / "local" / "descriptors" / f"{name}.npz").read_bytes() == (
            tmp_path / "ray" / "descriptors" / f"{name}.npz"
        ).read_bytes()


# the fitted baselines, small: a few seconds to fit on 2 x 15 images of 160x120
BASELINES = dict(
    netvlad=dict(
        image_size=(48, 64), num_clusters=8, pca_dim=8, iterations=0, kmeans_descriptors=2000
    ),
    densevlad=dict(
        max_side=160, bin_sizes=(4, 6), step=4, vocabulary=8, pca_dim=8, kmeans_descriptors=4000
    ),
    mpf=dict(cnn_size=(64, 64), hog_size=(64, 128)),
)


def test_baselines_describe_in_workers_and_on_ray_as_in_the_driver(cluster, reference):
    from eval.baseline_sources import baseline_sources
    from eval.config import EvalConfig
    from eval.sources import frame_images
    from simworld.traversal import open_dataset

    travs = open_dataset(reference)
    train, test = [np.arange(0, len(t), 2) for t in travs], [np.arange(1, len(t), 2) for t in travs]

    def sources(**kw):
        cfg = EvalConfig(
            baselines=["netvlad", "densevlad", "mpf"], precision="fp32", **BASELINES, **kw
        )
        return {s.name: s for s in baseline_sources(cfg, travs, train, test)}

    driver = (
        sources()
    )  # workers=1: described in this process, MPF's features when a pair needs them
    for other in (sources(workers=2), sources(ray="auto")):
        for name in ("NetVLAD", "DenseVLAD"):
            for t in travs:
                np.testing.assert_allclose(
                    other[name].descriptors[t.name],
                    driver[name].descriptors[t.name],
                    rtol=1e-5,
                    atol=1e-6,
                )
        for t in travs:
            np.testing.assert_allclose(
                other["NetVLAD"].meta["raw"][t.name],
                driver["NetVLAD"].meta["raw"][t.name],
                rtol=1e-5,
                atol=1e-6,
            )
            mpf = driver["Multi-Process Fusion"]
            want = mpf.meta["baseline"].features(frame_images(t, mpf.frames[t.name]))
            got = other["Multi-Process Fusion"].meta["features"][t.name]
            assert want.keys() == got.keys()
            for k in want:
                np.testing.assert_allclose(got[k], want[k], rtol=1e-5, atol=1e-6)


def test_ray_without_ray_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    assert cli([*GEN, "--out", str(tmp_path / "d"), "--ray", "auto"]) == 2
    assert "pip install 'structvpr[distributed]'" in capsys.readouterr().err


def test_an_unreachable_cluster_is_a_clear_error(reference):
    # in a fresh process: this one may be connected to the test cluster, which run_jobs would use
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "structvpr.cli",
            "reconstruct",
            str(reference),
            "--ray",
            "127.0.0.1:1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--ray 127.0.0.1:1: cannot reach a Ray cluster" in r.stderr
