"""Speed and accuracy of the recon stage: frames/s of each backend at 640x480 and grids/s of
voxelization (96x96x48, all three kinds), printed as tables.

    .venv/bin/python bench/bench_recon.py [--frames 60] [--out DIR] [--backends stereo-dso,...]

Renders one traversal of the default world in clear daylight (simworld.generate, 0.5 m between
frames) into DIR unless it is there already, reconstructs it with each backend (quality against
the ground truth included), then voxelizes real submaps of the stereo-dso reconstruction.
"""

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.voxels import voxelize, voxelize_sparse  # noqa: E402
from recon import ReconstructConfig, reconstruct_main  # noqa: E402
from recon.cloud import Reconstruction  # noqa: E402
from recon.grids import submap_windows  # noqa: E402
from recon.reconstruct import output_dir  # noqa: E402


def traversal(out, frames):
    from simworld.generate import GenerateConfig, main

    data = Path(out) / f"default-640-{frames}"
    if not (data / "DONE").exists():
        main(
            GenerateConfig(
                world="default",
                conditions=["summer-sun"],
                frames=frames,
                distance=frames * 0.5,
                resolution=(640, 480),
                out=str(data),
                quiet=True,
            )
        )
        (data / "DONE").write_text("ok\n")
    return next(p for p in sorted(data.iterdir()) if (p / "stereo.timestamps").exists())


def _num(v):
    return float("nan") if v is None else v


def bench_backends(path, backends, frames):
    rows = []
    for backend in backends:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = reconstruct_main(
                ReconstructConfig(
                    traversal=str(path), backend=backend, frames=frames, overwrite=True, quiet=True
                )
            )
        acc, traj = r.get("accuracy", {}), r["trajectory"]
        rows.append(
            (
                backend,
                r["frames_per_second"],
                r["points_per_frame"],
                r["tracked_frames"],
                r["frames"],
                acc.get("median_relative_error_within_20m", float("nan")),
                acc.get("median_error_m", float("nan")),
                _num(traj.get("relative_drift")),
                _num(traj.get("ate_m")),
            )
        )
    print(
        "| backend | frames/s | points/frame | tracked | median error within 20 m (% of depth) | "
        "median error (m) | drift over 10 m | ATE (m) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for b, fps, ppf, tr, n, rel, med, drift, ate in rows:
        print(
            f"| {b} | {fps:.2f} | {ppf:.0f} | {tr}/{n} | {100 * rel:.2f} | {med:.3f} | "
            f"{100 * drift:.2f} % | {ate:.3f} |"
        )


def bench_voxelize(path, repeats=3):
    rec = Reconstruction.load(output_dir(path, "stereo-dso"))
    windows = submap_windows(rec.keyframes, len(rec.timestamps), 10)
    subs = [(rec.points_between(*w), rec.poses[i]) for i, w in enumerate(windows) if w is not None]
    npts = np.mean([len(p) for p, _ in subs])
    print(
        f"\nvoxelization: {len(subs)} real submaps of {npts:.0f} points (N = 10 keyframes), "
        f"box 40x40x20 m, 96x96x48, best of {repeats}"
    )
    print("| kind | dense grids/s (recon.voxelize) | sparse grids/s (voxelize_sparse, as stored) |")
    print("|---|---|---|")
    for kind in ("bo", "so", "ptc"):
        best = []
        for fn in (voxelize, voxelize_sparse):
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                for pts, pose in subs:
                    fn(pts, pose, kind)
                times.append(time.perf_counter() - t0)
            best.append(len(subs) / min(times))
        print(f"| {kind} | {best[0]:.0f} | {best[1]:.0f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "structvpr-bench-recon"))
    ap.add_argument("--backends", default="stereo-dso,colmap-known,colmap-sfm")
    args = ap.parse_args()
    path = traversal(args.out, args.frames)
    print(f"traversal {path} ({args.frames} frames of 640x480, 0.5 m apart)\n")
    bench_backends(path, args.backends.split(","), args.frames)
    bench_voxelize(path)


if __name__ == "__main__":
    main()
