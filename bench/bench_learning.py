"""Speed of the learning stage: ms per descriptor (batch 1 and batched) for the appearance,
structure and composite networks at the paper and cpu-small sizes, against VGG16 + NetVLAD on
the same image; training samples per second and the share of training time spent mining.

    .venv/bin/python bench/bench_learning.py [--quick] [--grids GRIDFILE.npz] [--threads N]

Our networks run through learning.descriptor_fn, what `structvpr describe` runs: fp32, or bf16
(bfloat16 autocast + channels-last layouts; oneDNN uses AMX where the CPU has it), each dense or
"sparse" (learning.sparse: the structure branch's first two layers on the occupied voxels only,
exact); --compile adds torch.compile'd bf16 variants of both. NetVLAD (eval.baselines) runs
fp32, fp32 channels-last and bf16 channels-last. Every variant runs once per round and the best
round counts, so load from other jobs hits all alike. Grids are synthetic streets (ground, two
facades, poles) unless --grids points at a real recon grid file (its middle non-empty frame is
used at the paper size); dense convolution time does not depend on the content, sparse does.
"""

import argparse
import contextlib
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning import build_model  # noqa: E402
from learning.config import load_config  # noqa: E402
from learning.descriptors import descriptor_fn  # noqa: E402
from learning.precision import detect  # noqa: E402

SIZES = {  # (W, H) image after the hood crop and downscaling, grid (X, Y, Z)
    "paper": ((640, 400), (96, 96, 48)),
    "cpu-small": ((96, 72), (32, 32, 16)),
}


def street_grid(shape, rng):
    """Binary occupancy of a semi-dense street: ground plane, two facades, a few poles."""
    X, Y, Z = shape
    g = np.zeros(shape, np.float32)
    ground = int(Z * 0.6)
    g[:, :, ground] = rng.random((X, Y)) < 0.25
    for y in (int(Y * 0.2), int(Y * 0.8)):
        g[:, y, :ground] = rng.random((X, ground)) < 0.35
    for _ in range(6):
        x, y = rng.integers(0, X), rng.integers(Y // 4, 3 * Y // 4)
        g[x, y, ground // 2 : ground] = 1
    return g


def interleaved(fns, repeats):
    """Best time of each callable (ms) over `repeats` rounds that run every callable once, so
    that load from other jobs on a shared machine hits all of them alike (first round: warm-up)."""
    best = {k: float("inf") for k in fns}
    for r in range(repeats + 1):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            if r:
                best[k] = min(best[k], 1000 * (time.perf_counter() - t0))
    return best


# Our variants go through learning.descriptor_fn (what `describe` runs): (precision, sparse).
OURS = {
    "fp32": ("fp32", False),
    "fp32 sparse": ("fp32", True),
    "bf16": ("bf16", False),
    "bf16 sparse": ("bf16", True),
}
COMPILED = {"bf16 compiled": ("bf16", False), "bf16 sparse compiled": ("bf16", True)}


def netvlad_fn(channels_last, bf16, compiled=False):
    from eval.baselines.netvlad import NetVLADNet

    torch.manual_seed(0)
    net = NetVLADNet().eval()
    if channels_last:
        net.to(memory_format=torch.channels_last)
    if compiled:
        net = torch.compile(net)

    def fn(images):
        amp = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.inference_mode(), amp:
            x = images.contiguous(memory_format=torch.channels_last) if channels_last else images
            return net(x).float()

    return fn


def descriptor_rows(size, batch, repeats, grid_example, compile_):
    (w, h), gshape = SIZES[size]
    rng = np.random.default_rng(0)
    img = {n: torch.rand(n, 3, h, w) - 0.5 for n in (1, batch)}
    g1 = (
        grid_example
        if grid_example is not None and tuple(grid_example.shape) == gshape
        else street_grid(gshape, rng)
    )
    grid = {n: torch.from_numpy(np.stack([g1] * n)) for n in (1, batch)}
    fns = {}
    for name in ("appearance", "structure", "composite"):
        for vname, (precision, sparse) in {**OURS, **(COMPILED if compile_ else {})}.items():
            if sparse and name == "appearance":
                continue
            torch.manual_seed(0)
            model = build_model(name).eval()
            fn = descriptor_fn(model, "cpu", precision, sparse, compile="compiled" in vname)
            for n in (1, batch):
                fns[(name, vname, n)] = lambda fn=fn, n=n, name=name: fn(
                    img[n] if name != "structure" else None,
                    grid[n] if name != "appearance" else None,
                )
    for vname, cl, bf16, comp in (
        ("fp32", False, False, False),
        ("fp32 channels-last", True, False, False),
        ("bf16 channels-last", True, True, False),
    ) + ((("bf16 compiled", True, True, True),) if compile_ else ()):
        fn = netvlad_fn(cl, bf16, comp)
        for n in (1, batch):
            fns[("VGG16 + NetVLAD", vname, n)] = lambda fn=fn, n=n: fn(img[n])
    best = interleaved(fns, repeats)
    rows = []
    for (name, vname, n), t in best.items():
        if n == 1:
            rows.append((size, name, vname, t, best[(name, vname, batch)] / batch))
    return rows


def training_rows(iterations, precision):
    """A short cpu-small run (all three stages) on toy places of cpu-small size, in `precision`
    (auto: what learning.precision picks here)."""
    from learning import checkpoint
    from learning.toy import toy_samples
    from learning.train import train_samples

    cfg = load_config("cpu-small", {"threads": torch.get_num_threads(), "precision": precision})
    for stage in ("appearance", "structure", "composite"):
        getattr(cfg, stage).iterations = iterations
    cfg.checkpoint_every = cfg.val_every = 10**9  # time training, not checkpoints
    (w, h), gshape = SIZES["cpu-small"]
    train = toy_samples(
        traversals=3, length_m=150, image_size=(w, h), grid_shape=gshape, px_per_m=4, seed=0
    )
    run = Path(tempfile.mkdtemp(prefix="bench_learning_"))
    try:
        train_samples(cfg, train, None, run)
        rows = []
        for stage in ("appearance", "structure", "composite"):
            st = checkpoint.load(run / stage / "last.pt")["state"]
            items = getattr(cfg, stage).batch_size
            rows.append(
                (
                    stage,
                    cfg.resolved_precision[stage]["precision"],
                    st["train_s"] / st["it"],
                    2 * items * st["it"] / st["train_s"],
                    st["mining_s"] / st["train_s"],
                )
            )
        return rows
    finally:
        shutil.rmtree(run, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="cpu-small size only, fewer repeats")
    ap.add_argument(
        "--compile", action="store_true", help="also time torch.compile (slow to build)"
    )
    ap.add_argument("--grids", help="a recon grid file (.npz) to take a real paper-size grid from")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--train-iterations", type=int, default=40)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default: all cores)")
    ap.add_argument(
        "--precision",
        choices=["auto", "fp32", "bf16"],
        default="auto",
        help="of the training rows (the descriptor rows time both)",
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    example = None
    if args.grids:
        from recon.grids import GridSet

        gs = GridSet(args.grids)
        full = np.flatnonzero(~gs.empty)
        i = int(full[len(full) // 2])
        example = gs.dense([i])[0]
        print(f"grid from {args.grids} frame {i}: {100 * (example > 0).mean():.2f} % occupied")
    print(
        f"machine: {platform.machine()}, {torch.get_num_threads()} threads, "
        f"torch {torch.__version__}, "
        f"oneDNN {torch.backends.mkldnn.is_available()}; {detect('cpu').why}"
    )
    rows = []
    for size in ["cpu-small"] if args.quick else ["cpu-small", "paper"]:
        rows += descriptor_rows(
            size,
            args.batch,
            2 if args.quick else 3,
            example if size == "paper" else None,
            args.compile,
        )
    print(f"\n| size | network | variant | batch 1 (ms) | batch {args.batch} (ms/descriptor) |")
    print("| --- | --- | --- | ---: | ---: |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {r[4]:.1f} |")
    print("\nspeed-up of the composite descriptor over VGG16 + NetVLAD (batch 1):")
    for size in sorted({r[0] for r in rows}):
        nv = {r[2]: r[3] for r in rows if r[0] == size and r[1].startswith("VGG")}
        co = {r[2]: r[3] for r in rows if r[0] == size and r[1] == "composite"}
        for v in co:
            same = nv[
                "bf16 compiled"
                if "compiled" in v
                else "bf16 channels-last"
                if v.startswith("bf16")
                else "fp32"
            ]
            print(
                f"  {size}: composite {v} {co[v]:.1f} ms: {nv['fp32'] / co[v]:.1f}x NetVLAD fp32, "
                f"{same / co[v]:.1f}x NetVLAD at the same precision, "
                f"{min(nv.values()) / co[v]:.1f}x the fastest NetVLAD"
            )
    print(
        f"\ntraining (cpu-small preset, {args.train_iterations} iterations a stage, toy data, "
        f"precision {args.precision}):"
    )
    print("| stage | precision | s / iteration | samples / s | mining share |")
    print("| --- | --- | ---: | ---: | ---: |")
    for stage, prec, s_it, sps, share in training_rows(args.train_iterations, args.precision):
        print(f"| {stage} | {prec} | {s_it:.2f} | {sps:.0f} | {100 * share:.0f} % |")


if __name__ == "__main__":
    main()
