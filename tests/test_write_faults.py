"""Faults while writing (issue 30, part 3): each command run with a file-size limit (RLIMIT_FSIZE,
as `ulimit -f` sets it) stops at the write that crosses it with a one-line error naming the file and
exit status 1, leaves no half-written file at any final name, and the same command run again without
the limit resumes to the bytes of a clean run: generate, reconstruct, voxelize, train, evaluate and
benchmark, against the files of `small_benchmark` (a clean run of every stage). And a full disk
(ENOSPC on a small tmpfs, where this machine lets the tests mount one)."""

import dataclasses
import hashlib
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.config import dumps_toml
from structvpr import benchmark
from structvpr.benchmark import jobs as bench_jobs
from structvpr.benchmark import recipe as bench_recipe
from structvpr.cli import main as cli

SUMMER, NIGHT = "data/2015-06-16-12-30-00", "data/2014-12-10-22-30-00"
RUN = "runs/appearance-s0"
GRID = "grids/bo_b40x40x20_s16x16x8_n10_stereo-dso.npz"

# What differs from one run of a command to the next however it went: timings and logs.
TIMING_KEYS = {
    "seconds",
    "frames_per_second",
    "timings",
}  # recon report.json, metrics.json, results.json
VOLATILE = (
    re.compile(r"(^|/)tb/"),  # TensorBoard events: wall times; host and pid in the names
    re.compile(r"(^|/)last\.pt$"),  # a stage's resume state: its train_s and mining_s timers
    re.compile(r"^times\.json$"),  # the benchmark's step times
    re.compile(r"(^|/)log\.txt$"),  # a folder's log (core.log.log_to): times of day
)


def limited(argv, cwd, limit):
    """`structvpr argv` in a process whose files cannot grow past `limit` bytes: the write that
    would cross it fails with EFBIG (Python ignores SIGXFSZ, so it is an OSError, not a kill)."""
    return subprocess.run(
        [sys.executable, "-m", "structvpr.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)),
    )


def _drop_timings(x):
    if isinstance(x, dict):
        return {k: _drop_timings(v) for k, v in x.items() if k not in TIMING_KEYS}
    return [_drop_timings(v) for v in x] if isinstance(x, list) else x


def content(path):
    """What of a file two clean runs agree on: JSON without its timings, a markdown report without
    its numbers (metrics.json holds them, compared) and without the benchmark's table of step
    times (from times.json, which has the steps of every run in the folder), everything else
    byte for byte."""
    if path.suffix == ".json":
        return json.dumps(_drop_timings(json.loads(path.read_text())), sort_keys=True)
    if path.suffix == ".md":
        text = re.sub(r"\d+(\.\d+)?", "#", path.read_text())
        return re.sub(r"(?m)^\| [^|]+ \| # \|\n", "", text)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(root, under=("",), leave_out=()):
    """{path relative to root: content} of the files below root/<under>, volatile ones left out."""
    out = {}
    for part in under:
        for p in sorted((root / part).rglob("*")):
            rel = p.relative_to(root).as_posix()
            if (
                p.is_file()
                and not any(v.search(rel) for v in VOLATILE)
                and not any(x in rel for x in leave_out)
            ):
                out[rel] = content(p)
    return out


def whole(path):
    """Whether a file written part way through a run reads back complete (a truncated one does
    not: zip and PNG readers check their lengths and CRCs)."""
    if path.suffix == ".npz":
        with np.load(path) as f:
            return all(f[k] is not None for k in f.files)
    if path.suffix == ".pt":
        import torch

        return isinstance(torch.load(path, weights_only=False), dict)
    if path.suffix == ".png":
        return cv2.imread(str(path)) is not None
    if path.suffix == ".json":
        return json.loads(path.read_text()) is not None
    if path.suffix == ".toml":
        return tomllib.loads(path.read_text()) is not None
    return False


def assert_stopped_cleanly(proc, command, work, reference, failing):
    """The command stopped with one line naming the file it could not write, and every file it
    left is whole: no temporary file is left, and each is as in the clean run or reads back whole
    (a checkpoint or figure of a run cut before the end)."""
    err = proc.stderr
    assert proc.returncode == 1 and "Traceback" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert (
        last.startswith(f"structvpr {command}: error: ")
        and failing in last
        and "could not write it" in last
    ), last
    assert not list(work.rglob(".*.tmp*")), list(work.rglob(".*.tmp*"))
    ref = snapshot(reference)
    for rel, c in snapshot(work).items():
        assert c == ref.get(rel) or whole(work / rel), f"{rel} was left half-written"


def copy(bench, dest, ignore=()):
    """A writable copy of the clean benchmark's folder without the files of `ignore` (patterns)."""
    return Path(shutil.copytree(bench, dest, ignore=shutil.ignore_patterns(*ignore)))


def test_generate(small_benchmark, tmp_path, monkeypatch):
    # summer-sun is there from an earlier run; night is rendered, then the contact sheet does
    # not fit
    copy(
        small_benchmark / "data",
        tmp_path / "data",
        [Path(NIGHT).name, "contact_sheet.png", "recon", "grids", "split.toml"],
    )
    argv = [
        "generate",
        "--world",
        "tiny",
        "--conditions",
        "summer-sun,night",
        "--spacing",
        "1",
        "--distance",
        "16",
        "--resolution",
        "160x120",
        "--workers",
        "1",
        "--out",
        "data",
    ]
    ref = snapshot(
        small_benchmark, ["data"], leave_out=["/recon/", "/grids/", "split.toml"]
    )  # generate's files
    sheet = small_benchmark / "data" / "contact_sheet.png"
    others = max((small_benchmark / k).stat().st_size for k in ref if k != "data/contact_sheet.png")
    assert (
        others < sheet.stat().st_size // 2
    )  # so the limit stops it at the contact sheet, the last file
    proc = limited(argv, tmp_path, sheet.stat().st_size // 2)
    assert_stopped_cleanly(proc, "generate", tmp_path, small_benchmark, "data/contact_sheet.png")
    assert not (tmp_path / "data" / "contact_sheet.png").exists()
    monkeypatch.chdir(tmp_path)
    assert cli(argv) == 0
    assert snapshot(tmp_path) == ref


def test_reconstruct_resumes_from_its_checkpoint(small_benchmark, tmp_path, monkeypatch):
    work = copy(small_benchmark / SUMMER, tmp_path / SUMMER, ["recon", "grids"]).parent.parent
    (tmp_path / "every5.toml").write_text("checkpoint_every = 5\n")
    argv = ["reconstruct", SUMMER, "--config", "every5.toml"]
    points = small_benchmark / SUMMER / "recon" / "stereo-dso" / "points.npz"
    # at most one frame's points short of the final cloud: a later checkpoint, or the final points
    proc = limited(argv, work, points.stat().st_size - 1)
    assert_stopped_cleanly(
        proc, "reconstruct", work, small_benchmark, f"{SUMMER}/recon/stereo-dso/"
    )
    assert (
        work / SUMMER / "recon" / "stereo-dso" / "progress.npz"
    ).is_file()  # a checkpoint to resume from
    assert not (
        work / SUMMER / "recon" / "stereo-dso" / "report.json"
    ).exists()  # not marked finished
    monkeypatch.chdir(work)
    assert cli(argv + ["--quiet"]) == 0
    assert snapshot(work, [SUMMER]) == snapshot(small_benchmark, [SUMMER], leave_out=["/grids/"])


def test_voxelize_writes_the_picture_it_was_stopped_before(small_benchmark, tmp_path, monkeypatch):
    work = copy(small_benchmark / SUMMER, tmp_path / SUMMER, ["grids"]).parent.parent
    argv = ["voxelize", SUMMER, "--shape", "16", "16", "8"]
    grid = small_benchmark / SUMMER / GRID
    proc = limited(
        argv, work, 16 * grid.stat().st_size
    )  # the grids fit, the picture of them does not
    assert_stopped_cleanly(proc, "voxelize", work, small_benchmark, f"{SUMMER}/{GRID[:-4]}.png")
    monkeypatch.chdir(work)
    assert cli(argv) == 0  # the grids are up to date: only the picture is drawn
    assert (work / SUMMER / GRID).read_bytes() == grid.read_bytes()
    clean = copy(small_benchmark / SUMMER, tmp_path / "clean" / SUMMER, ["grids"]).parent.parent
    monkeypatch.chdir(clean)
    assert cli(argv) == 0
    png = f"{SUMMER}/{GRID[:-4]}.png"
    assert (work / png).read_bytes() == (clean / png).read_bytes()


def test_train_resumes(small_benchmark, tmp_path, monkeypatch):
    work = copy(small_benchmark, tmp_path / "bench", ["runs", "eval", "report"])
    recipe = benchmark.load_recipe(small_benchmark.with_suffix(".toml"))
    cfg = bench_recipe.train_config(recipe, recipe.runs[0], 0, Path("."))
    (work / "train.toml").write_text(
        dumps_toml(dataclasses.asdict(cfg))
    )  # the benchmark's run, by hand
    argv = ["train", "--data", "data", "--out", RUN, "--config", "train.toml"]
    ref = small_benchmark / RUN / "appearance"
    best, last = (ref / "best.pt").stat().st_size, (ref / "last.pt").stat().st_size
    proc = limited(
        argv, work, (best + last) // 2
    )  # best.pt fits, last.pt (with Adam's state) does not
    assert_stopped_cleanly(proc, "train", work, small_benchmark, f"{RUN}/appearance/last.pt")
    assert "run it again with --resume to continue" in proc.stderr
    monkeypatch.chdir(work)
    assert cli(argv + ["--resume"]) == 0
    # inputs.json is the benchmark's record of the run, descriptors/ its evaluation's
    assert snapshot(work, [RUN]) == snapshot(
        small_benchmark, [RUN], leave_out=["inputs.json", "descriptors/"]
    )


def test_evaluate_resumes(small_benchmark, tmp_path, monkeypatch):
    work = copy(small_benchmark, tmp_path / "bench", ["descriptors", "eval", "report"])
    monkeypatch.chdir(work)
    recipe = benchmark.load_recipe(small_benchmark.with_suffix(".toml"))
    ecfg, _ = bench_jobs.eval_config(recipe, bench_recipe.worlds(recipe, Path("."))[0], 0, 1)
    (work / "eval.toml").write_text(dumps_toml(dataclasses.asdict(ecfg)))
    argv = [
        "evaluate",
        "--run",
        RUN,
        "--data",
        "data",
        "--out",
        "eval/seed-0",
        "--config",
        "eval.toml",
    ]
    figure = small_benchmark / "eval" / "seed-0" / "figures" / "retrieval.png"
    descriptors = max(p.stat().st_size for p in (small_benchmark / RUN / "descriptors").iterdir())
    assert descriptors < figure.stat().st_size // 2
    proc = limited(
        argv, work, figure.stat().st_size // 2
    )  # the descriptors fit, the figure does not
    assert_stopped_cleanly(
        proc, "evaluate", work, small_benchmark, "eval/seed-0/figures/retrieval.png"
    )
    assert not (
        work / "eval" / "seed-0" / "metrics.json"
    ).exists()  # written last, as the mark of a finished report
    assert cli(argv) == 0
    # inputs.json: the benchmark's record of what it evaluated
    assert snapshot(work, ["eval", f"{RUN}/descriptors"]) == snapshot(
        small_benchmark, ["eval", f"{RUN}/descriptors"], leave_out=["inputs.json"]
    )


def test_benchmark_resumes(small_benchmark, tmp_path, monkeypatch):
    work = copy(small_benchmark, tmp_path / "bench", ["eval", "report"])
    argv = ["benchmark", str(small_benchmark.with_suffix(".toml")), "--out", "."]
    sheet = "data/contact_sheet.png"  # drawn again on every run, before the stages that are done
    proc = limited(argv, work, (small_benchmark / sheet).stat().st_size // 2)
    assert_stopped_cleanly(proc, "benchmark", work, small_benchmark, sheet)
    assert (work / sheet).read_bytes() == (
        small_benchmark / sheet
    ).read_bytes()  # the good one kept
    monkeypatch.chdir(work)
    assert cli(argv) == 0
    assert snapshot(work) == snapshot(small_benchmark)


def test_a_full_disk(small_benchmark, tmp_path, monkeypatch, capsys):
    """The same on a file system that is full (ENOSPC, not a per-file limit): a tmpfs with room
    for the traversal and its grids but not the picture of them, then made larger."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(disk)], capture_output=True
    ).returncode:
        pytest.skip(
            "cannot mount a tmpfs here (needs root); the file-size limit tests cover the rest"
        )
    try:
        work = copy(small_benchmark / SUMMER, disk / SUMMER, ["grids"]).parent.parent
        st = os.statvfs(disk)
        used = (st.f_blocks - st.f_bfree) * st.f_frsize
        subprocess.run(
            ["mount", "-o", f"remount,size={used + 16 * 1024}", str(disk)], check=True
        )  # the grids' room
        argv = ["voxelize", SUMMER, "--shape", "16", "16", "8"]
        monkeypatch.chdir(work)
        assert cli(argv) == 1
        png = work / SUMMER / f"{GRID[:-4]}.png"
        assert (
            f"{png.relative_to(work)}: could not write it: No space left on device"
            in capsys.readouterr().err
        )
        assert not png.exists() and not list(work.rglob(".*.tmp*"))
        assert (work / SUMMER / GRID).read_bytes() == (small_benchmark / SUMMER / GRID).read_bytes()
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        assert cli(argv) == 0
        assert whole(png)
    finally:
        monkeypatch.chdir(tmp_path)
        subprocess.run(["umount", str(disk)], check=True)
