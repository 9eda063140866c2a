"""stereo-dso per condition and settings: drift, step-length error and losses, printed as a table.

    .venv/bin/python bench/bench_stereo_dso.py DATASET [--traversals NAME,...] [--frames 0:720]
        [--variant LABEL:key=value,key=value ...] [--gt-depth]

Runs stereo-dso in memory (nothing is written) on frames FIRST:LAST of each traversal of a dataset
(a benchmark's DIR/data, say), starting at the traversal's pose at FIRST, once with the default
StereoDSOConfig and once per --variant. Per traversal and variant: drift over 10 m (as in the
reconstruction report) and over 100 m (where the heading's error shows), step-length error (the
estimated minus the true forward motion between consecutive frames, summed, as % of the
distance: errors in variables show up here as a negative number), the SE(3)-aligned ATE (heading
drift shows here), frames with a tracking loss, frames left without a pose (untracked: drift and
ATE are over the others only), and frames/s (one BLAS thread, as in the pipeline's workers).
With --gt-depth every run is repeated with the keyframes' depths taken from the simulator (where
stereo found one), which leaves the alignment's own errors.
"""

import argparse
import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault(
    "OPENBLAS_NUM_THREADS", "1"
)  # as the pipeline's workers; set before numpy loads
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.frames import invert_se3  # noqa: E402
from recon.quality import trajectory_errors  # noqa: E402
from recon.stereo_dso import StereoDSO  # noqa: E402
from recon.stereo_dso_config import StereoDSOConfig  # noqa: E402
from simworld.traversal import Traversal  # noqa: E402


def parse_variant(text):
    label, _, settings = text.partition(":")
    fields = {f.name: f for f in dataclasses.fields(StereoDSOConfig)}
    kw = {}
    for item in filter(None, settings.split(",")):
        key, value = item.split("=")
        kind = type(fields[key].default)
        kw[key] = value in ("1", "true") if kind is bool else kind(value)
    return label, kw


class GTDepthStereoDSO(StereoDSO):
    """stereo-dso with the simulator's depth at every keyframe pixel that stereo gave one."""

    def _stereo_depth(self, i, left, right, xy):
        z, sigma = super()._stereo_depth(i, left, right, xy)
        xi = xy.astype(np.intp)
        gt = self.t.depth(i)[xi[:, 1], xi[:, 0]].astype(np.float64)
        return np.where(np.isfinite(z) & (gt > 0), gt, np.nan), sigma


def run(t, first, last, config, gt_depth=False):
    vo = (GTDepthStereoDSO if gt_depth else StereoDSO)(t, config)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(first, last):
            vo.process(i)
        vo.finish()
    seconds = time.perf_counter() - start
    rec = vo.reconstruction(last)
    valid = rec.valid.copy()
    valid[:first] = False
    ref = t.poses[:last]
    traj = trajectory_errors(rec.poses, ref, valid)
    long = trajectory_errors(rec.poses, ref, valid, drift_distance=100.0)["relative_drift"]
    along, distance = 0.0, 0.0
    for i in range(first + 1, last):
        if valid[i] and valid[i - 1]:
            est = invert_se3(rec.poses[i - 1]) @ rec.poses[i]
            true = invert_se3(ref[i - 1]) @ ref[i]
            step = np.linalg.norm(true[:3, 3])
            along += (est[:3, 3] - true[:3, 3]) @ true[:3, 3] / max(step, 1e-9)
            distance += step
    lost = len({e["frame"] for e in vo.events if e["event"] == "tracking lost"})
    untracked = int(np.count_nonzero(~valid[first:last]))
    return (
        traj["relative_drift"],
        long,
        along / max(distance, 1e-9),
        traj["ate_aligned_m"],
        lost,
        untracked,
        (last - first) / seconds,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--traversals", default="", help="folder names, comma-separated (default: all)")
    ap.add_argument("--frames", default="0:720", help="FIRST:LAST")
    ap.add_argument("--variant", action="append", default=[], help="LABEL:key=value,key=value")
    ap.add_argument(
        "--gt-depth", action="store_true", help="also run each variant on the simulator's depths"
    )
    args = ap.parse_args(argv)
    first, last = (int(v) for v in args.frames.split(":"))
    names = [n for n in args.traversals.split(",") if n]
    folders = [
        p
        for p in sorted(Path(args.dataset).iterdir())
        if (p / "stereo.timestamps").exists() and (not names or p.name in names)
    ]
    variants = [("default", {}, False)] + [(*parse_variant(v), False) for v in args.variant]
    if args.gt_depth:
        variants += [(label + " + GT depth", kw, True) for label, kw, _ in variants]
    print(f"stereo-dso on frames {first}-{last} of each traversal")
    print(
        "| traversal | condition | variant | drift over 10 m [%] | over 100 m [%] "
        "| step-length error [%] "
        "| ATE aligned [m] | lost | untracked | frames/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for folder in folders:
        t = Traversal.open(folder)
        condition = t.sim_meta["condition"]["name"] if t.has_sim else ""
        for label, kw, gt_depth in variants:
            drift, long, along, ate, lost, untracked, fps = run(
                t, first, min(last, len(t)), StereoDSOConfig(**kw), gt_depth
            )
            long = "-" if long is None else f"{100 * long:.2f}"
            print(
                f"| {folder.name} | {condition} | {label} | {100 * drift:.2f} | {long} | "
                f"{100 * along:+.2f} | "
                f"{ate:.2f} | {lost} | {untracked} | {fps:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
