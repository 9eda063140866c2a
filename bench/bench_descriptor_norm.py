"""What the learned descriptor's normalisation does to retrieval; prints a table (BENCHMARKS.md,
"descriptor whitening").

    .venv/bin/python bench/bench_descriptor_norm.py RUN DATA [--stage appearance|structure]
                                                    [--train-frames 60]

The run's raw descriptors (describe(..., whiten=False)) of the test frames, and of up to
--train-frames training frames a traversal to fit on, compared over every test pair of the
protocol (Recall@1, mAP) as they are (L1, the paper's), L2-normalised, centred on the training
mean, and PCA-whitened (learning.whitening: full dimension, with and without its eigenvalue
floor, and reduced). "hub" is the share of the queries that the most-returned database frame
takes as its nearest neighbour (averaged over pairs): a hub-ridden descriptor returns the same
few frames for many queries.
"""

import argparse
import itertools
import platform
import tempfile
from pathlib import Path

import numpy as np


def cpu_model():
    for line in (
        Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").is_file() else []
    ):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.machine()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("data")
    ap.add_argument("--stage", choices=["appearance", "structure"])
    ap.add_argument("--train-frames", type=int, default=60)
    args = ap.parse_args()

    from eval.config import load_config
    from eval.metrics import ground_truth, pairwise_distances
    from eval.runs import fitting_frames, part_frames, read_split
    from eval.scoring import pair_metrics
    from learning import describe
    from learning.pca import PCA
    from learning.whitening import SHRINK
    from simworld.traversal import open_dataset

    run = Path(args.run)
    split = read_split(run)
    trs = [t for t in open_dataset(args.data) if t.name in split]
    test = [part_frames(t, split, "test") for t in trs]
    train = fitting_frames(
        load_config(None, {"train_frames": args.train_frames}),
        [part_frames(t, split, "train") for t in trs],
    )
    tmp = Path(tempfile.mkdtemp())
    desc, fit = {}, []
    for t, fq, ft in zip(trs, test, train):
        frames = np.union1d(fq, ft)
        _, d = describe(
            run,
            t,
            stage=args.stage,
            out=tmp / f"{t.name}.npz",
            frames=frames,
            whiten=False,
        )
        pos = {int(f): i for i, f in enumerate(frames)}
        desc[t.name] = d[[pos[int(f)] for f in fq]]
        fit.append(d[[pos[int(f)] for f in ft]])
    fit = np.concatenate(fit)
    by = {t.name: (t, f) for t, f in zip(trs, test)}
    pairs = list(itertools.combinations([t.name for t, f in zip(trs, test) if len(f)], 2))

    def evaluate(tf, metric="l1"):
        r1, aps, hub = [], [], []
        for q, db in pairs:
            (tq, fq), (tdb, fdb) = by[q], by[db]
            d = pairwise_distances(tf(desc[q]), tf(desc[db]), metric)
            m = pair_metrics(d, ground_truth(tq.poses[fq], tdb.poses[fdb]), [1])
            if m["status"] == "ok":
                r1.append(m["recall"]["1"])
                aps.append(m["ap"])
            hub.append(np.bincount(d.argmin(1), minlength=d.shape[1]).max() / d.shape[0])
        return 100 * np.mean(r1), np.mean(aps), np.mean(hub)

    dim = fit.shape[1]
    mean = fit.mean(0)
    rows = [
        ("raw, L1 (the paper's)", lambda x: x, "l1"),
        ("L2-normalised, L1", lambda x: x / np.linalg.norm(x, axis=1, keepdims=True), "l1"),
        ("centred on the training mean, L1", lambda x: x - mean, "l1"),
    ]
    full = min(dim, len(fit) - 1)
    for shrink in (0.0, SHRINK):
        p = PCA(full, whiten=True, shrink=shrink).fit(fit)
        rows.append((f"PCA-whitened to {full}, floor {shrink:g}, L1", p.transform, "l1"))
    for k in (16, 64):
        if k < full:
            p = PCA(k, whiten=True, shrink=SHRINK).fit(fit)
            rows.append((f"PCA-whitened to {k}, floor {SHRINK:g}, L1", p.transform, "l1"))
    print(
        f"# {cpu_model()}; run {run} ({args.stage or 'final model'}), "
        f"{dim} dimensions, {len(pairs)} test pairs, fitted on {len(fit)} training frames"
    )
    print("| descriptor | Recall@1 [%] | mAP | hub |")
    print("|---|---|---|---|")
    for name, tf, metric in rows:
        r1, m, h = evaluate(tf, metric)
        print(f"| {name} | {r1:.1f} | {m:.3f} | {h:.2f} |")


if __name__ == "__main__":
    main()
