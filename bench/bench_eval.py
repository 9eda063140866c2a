"""Speed of the evaluation metrics and baselines; prints a table (BENCHMARKS.md, eval section).

    .venv/bin/python bench/bench_eval.py [--quick]

The metric budget (issue 6): distances and AP for one 2000 x 2000 pair in under a second, so
that 45 pairs of 2000-frame traversals are not dominated by the metric code.
"""

import argparse
import platform
import time

import numpy as np


def _best(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def metrics_rows(n, dims):
    from core.frames import T_VEHICLE_CAMERA, build_se3
    from eval.metrics import (
        average_precision,
        ground_truth,
        nearest,
        pairwise_distances,
        recall_at_n,
    )

    rng = np.random.default_rng(0)
    # two drives along the same 1 km road, 0.5 m apart: realistic should / should-not masks
    x = np.arange(n) * 0.5
    poses_q = np.stack([build_se3([v, 0, 0, 0, 0, 0]) @ T_VEHICLE_CAMERA for v in x])
    poses_d = np.stack([build_se3([v + 0.2, 0.5, 0, 0, 0, 0]) @ T_VEHICLE_CAMERA for v in x])
    rows = []
    t0 = time.perf_counter()
    gt = ground_truth(poses_q, poses_d)
    rows.append((f"ground truth from poses, {n} x {n}", time.perf_counter() - t0))
    for d in dims:
        q = rng.standard_normal((n, d)).astype(np.float32)
        db = q + rng.standard_normal((n, d)).astype(np.float32)
        rows.append(
            (f"L1 distance matrix {n} x {n} x {d}", _best(lambda: pairwise_distances(q, db, "l1")))
        )
        dist = pairwise_distances(q, db, "l1")
        rows.append(
            (
                f"AP (exhaustive, {gt.should_match.sum() + gt.should_not_match.sum()} kept pairs)",
                _best(lambda: average_precision(dist, gt.should_match, gt.should_not_match)),
            )
        )
        rows.append(
            ("Recall@1,5,10 from the matrix", _best(lambda: recall_at_n(dist, gt.positives)))
        )
        rows.append(
            (
                f"one pair total (L1 matrix + AP + Recall), D={d}",
                _best(
                    lambda: (
                        average_precision(
                            m := pairwise_distances(q, db, "l1"),
                            gt.should_match,
                            gt.should_not_match,
                        ),
                        recall_at_n(m, gt.positives),
                    )
                ),
            )
        )
        rows.append((f"faiss exact 10-NN, L1, D={d}", _best(lambda: nearest(q, db, 10, "l1"))))
    return rows


def seqslam_rows(n):
    """SeqSLAM from preprocessed 64 x 32 columns: the part that grows with n^2 and ds."""
    from eval.baselines.seqslam import SeqSLAM

    rng = np.random.default_rng(0)
    a = rng.integers(119, 136, (2048, n)).astype(np.float32)
    b = rng.integers(119, 136, (2048, n)).astype(np.float32)
    rows = []
    for ds in (40, 80):
        s = SeqSLAM(ds=ds)
        rows.append(
            (
                f"SeqSLAM distances {n} x {n}, ds {ds} (difference matrix, contrast, trajectories)",
                _best(lambda: s.distances_from_features(a, b), 1),
            )
        )
    return rows


def baseline_rows(n_images, size):
    from eval import baselines

    rng = np.random.default_rng(0)
    h, w = size
    base = rng.integers(0, 255, (h // 8, w // 8 + n_images, 3), dtype=np.uint8)
    import cv2

    big = cv2.resize(base, (base.shape[1] * 8, h), interpolation=cv2.INTER_CUBIC)
    ims = [big[:, 8 * i : 8 * i + w].copy() for i in range(n_images)]
    rows = []
    cfgs = {
        "seqslam": {"ds": 10},
        "densevlad": {"vocabulary": 64, "pca_dim": None},
        "netvlad": {"image_size": (240, 320), "pca_dim": None, "iterations": 0, "num_clusters": 16},
        "mpf": {},
    }
    for name, cfg in cfgs.items():
        b = baselines.get(name, **cfg)
        t0 = time.perf_counter()
        b.fit(ims)
        fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        b.distances(ims, ims)
        rows.append(
            (
                f"{name}: fit {n_images} images / distances {n_images} x {n_images} ({w}x{h})",
                fit,
                time.perf_counter() - t0,
            )
        )
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    args = ap.parse_args()
    import torch

    print(
        f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"numpy {np.__version__}"
    )
    n = 500 if args.quick else 2000
    print("\n| metric step | seconds |\n|---|---|")
    for name, s in metrics_rows(n, (128, 256, 512)) + seqslam_rows(n):
        print(f"| {name} | {s:.3f} |")
    print("\n| baseline | fit s | distances s |\n|---|---|---|")
    for name, fit, dist in baseline_rows(10 if args.quick else 40, (240, 320)):
        print(f"| {name} | {fit:.1f} | {dist:.1f} |")


if __name__ == "__main__":
    main()
