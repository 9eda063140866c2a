"""Throughput against the number of workers: generate and reconstruct in local processes and on
a local Ray cluster (core.parallel), and training in torchrun processes (gloo), as tables.

    .venv/bin/python bench/bench_parallel.py [--traversals 4] [--frames 24] [--workers 1,2] \
        [--out DIR]

Renders --traversals traversals of the tiny world (160x120) with each executor and worker count
into fresh folders, then reconstructs (stereo-dso) the first dataset's traversals the same ways.
Wall times include starting the workers (spawned interpreters; for Ray, the cluster). Training:
the structure branch on toy places, global batch 48, one CPU thread a process; seconds per
iteration from the run's own clock (no start-up).
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.parallel import run_jobs  # noqa: E402
from recon import ReconstructConfig, reconstruct_main  # noqa: E402
from simworld.generate import GenerateConfig  # noqa: E402
from simworld.generate import main as generate  # noqa: E402
from structvpr.commands.recon import for_each  # noqa: E402

TRAIN_ITERATIONS = 20

CONDITIONS = [
    "summer-sun",
    "night",
    "winter-snow",
    "autumn-sun",
    "dawn",
    "summer-overcast",
    "rain",
    "dusk",
]


def train(run):
    """One rank of the training benchmark (this script under torchrun)."""
    from learning.config import StageConfig, TrainConfig
    from learning.mining import MiningConfig
    from learning.toy import toy_samples
    from learning.train import train_samples

    cfg = TrainConfig(
        modality="structure",
        optimizer="sgd",
        precision="fp32",
        threads=1,
        log_every=10,
        val_every=10**6,
        checkpoint_every=TRAIN_ITERATIONS,
        mining=MiningConfig(k_start=32),
        structure=StageConfig(TRAIN_ITERATIONS, 48, 0.1),
    )
    train_samples(cfg, toy_samples(traversals=3, length_m=60, seed=0), None, run)


def train_seconds_per_iteration(out, processes):
    from learning import checkpoint

    run = out / f"train-{processes}"
    shutil.rmtree(run, ignore_errors=True)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            str(processes),
            __file__,
            "--train-rank",
            str(run),
        ],
        check=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
    )
    st = checkpoint.load(run / "structure" / "last.pt")["state"]
    return st["train_s"] / st["it"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traversals", type=int, default=4)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--out", help="scratch folder (default: a temporary one, removed)")
    ap.add_argument("--train-rank", metavar="RUN", help=argparse.SUPPRESS)  # a torchrun process
    args = ap.parse_args()
    if args.train_rank:
        return train(args.train_rank)
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-parallel-"))
    counts = [int(w) for w in args.workers.split(",")]
    runs = [(name, w, ray) for name, ray in (("processes", ""), ("ray", "auto")) for w in counts]
    rows, first = [], None
    for name, w, ray in runs:
        data = out / f"gen-{name}-{w}"
        shutil.rmtree(data, ignore_errors=True)
        cfg = GenerateConfig(
            world="tiny",
            conditions=CONDITIONS[: args.traversals],
            frames=args.frames,
            distance=float(args.frames),
            resolution=(160, 120),
            workers=w,
            ray=ray,
            out=str(data),
            contact_sheet=False,
            quiet=True,
        )
        t = time.perf_counter()
        generate(cfg)
        gen_s = time.perf_counter() - t
        first = first or data
        work = out / f"rec-{name}-{w}"
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(first, work)
        jobs, labels = for_each(ReconstructConfig(quiet=True), [work])
        t = time.perf_counter()
        run_jobs(reconstruct_main, jobs, workers=w, labels=labels, ray=ray or None)
        rec_s = time.perf_counter() - t
        n = args.traversals * args.frames
        rows.append((name, w, gen_s, n / gen_s, rec_s, n / rec_s))
    trains = [(w, train_seconds_per_iteration(out, w)) for w in counts]
    if not args.out:
        shutil.rmtree(out)
    print(f"{args.traversals} traversals x {args.frames} frames, tiny world, 160x120")
    print("| executor | workers | generate s | stereo pairs/s | reconstruct s | frames/s |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, w, gs, gr, rs, rr in rows:
        print(f"| {name} | {w} | {gs:.1f} | {gr:.1f} | {rs:.1f} | {rr:.1f} |")
    print(
        "\ntraining (torchrun, gloo): structure branch, toy places, global batch 48, "
        f"{TRAIN_ITERATIONS} iterations"
    )
    print("| processes | s/iteration | pairs/s |")
    print("| --- | --- | --- |")
    for w, spi in trains:
        print(f"| {w} | {spi:.2f} | {48 / spi:.0f} |")


if __name__ == "__main__":
    main()
