"""Time of each `structvpr export` (and of colmap-import of the exported COLMAP model) on a demo
traversal: the tiny world's whole route under summer-sun, 1 m between frames, 320x240, as `make
demo` renders it, reconstructed by stereo-dso and voxelized with the demo's grids; printed as a
table.

    .venv/bin/python bench/bench_export.py [--traversal T] [--out DIR] [--repeats 3]

Without --traversal, renders that traversal into DIR (once) and reconstructs it there.
"""

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from recon import ReconstructConfig, VoxelizeConfig, reconstruct_main, voxelize_main  # noqa: E402
from recon.cloud import Reconstruction  # noqa: E402
from recon.export import ExportConfig  # noqa: E402
from recon.export import main as export_main  # noqa: E402
from recon.reconstruct import output_dir  # noqa: E402
from structvpr.demo import DemoConfig  # noqa: E402

DEMO = DemoConfig()


def demo_traversal(out):
    from simworld.generate import GenerateConfig, main

    data = Path(out) / "demo-summer-sun"
    if not (data / "DONE").exists():
        main(
            GenerateConfig(
                world=DEMO.world,
                conditions=["summer-sun"],
                spacing=DEMO.spacing,
                resolution=DEMO.resolution,
                seed=DEMO.seed,
                out=str(data),
                quiet=True,
            )
        )
        (data / "DONE").write_text("ok\n")
    return next(p for p in sorted(data.iterdir()) if (p / "stereo.timestamps").exists())


def best_of(repeats, fn):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traversal", help="a reconstructed traversal (default: render the demo's)")
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "structvpr-bench"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    path = Path(args.traversal) if args.traversal else demo_traversal(args.out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reconstruct_main(ReconstructConfig(traversal=str(path), backend=DEMO.backend, quiet=True))
    grid = voxelize_main(
        VoxelizeConfig(
            traversal=str(path),
            kind=DEMO.grid,
            shape=DEMO.grid_shape,
            keyframes=DEMO.keyframes,
            source=DEMO.backend,
            preview=False,
            quiet=True,
        )
    )
    rec = Reconstruction.load(output_dir(path, DEMO.backend))
    middle = len(rec.timestamps) // 2
    print(
        f"{path}: {len(rec.timestamps)} frames, {len(rec.keyframes)} keyframes, "
        f"{len(rec.xyz)} points"
    )
    cases = [
        ("points (all)", dict(what="points")),
        ("points (one submap)", dict(what="points", frame=middle)),
        ("trajectory tum", dict(what="trajectory", format="tum")),
        ("trajectory kitti", dict(what="trajectory", format="kitti")),
        ("model bin", dict(what="model", format="bin")),
        ("model txt", dict(what="model", format="txt")),
        ("grid (one frame)", dict(what="grids", frame=middle, grid=grid.stem)),
    ]
    rows = []
    for label, kw in cases:
        seconds, paths = best_of(
            args.repeats,
            lambda: export_main(
                ExportConfig(traversal=str(path), source=DEMO.backend, quiet=True, **kw)
            ),
        )
        size = sum(f.stat().st_size for p in paths for f in ([p] if p.is_file() else p.iterdir()))
        rows.append((label, seconds, size))
    model = path / "export" / f"{DEMO.backend}-colmap-bin"
    with warnings.catch_warnings():  # the drift of stereo-dso over the loop: "poor model"
        warnings.simplefilter("ignore")
        seconds, _ = best_of(
            args.repeats,
            lambda: reconstruct_main(
                ReconstructConfig(
                    traversal=str(path),
                    backend="colmap-import",
                    model=str(model),
                    overwrite=True,
                    quiet=True,
                )
            ),
        )
    rows.append(("reconstruct --backend colmap-import (the model bin)", seconds, None))
    print(f"\nbest of {args.repeats}")
    print("| export | seconds | size (MB) |")
    print("|---|---|---|")
    for label, seconds, size in rows:
        print(f"| {label} | {seconds:.3f} | {'' if size is None else f'{size / 1e6:.2f}'} |")


if __name__ == "__main__":
    main()
