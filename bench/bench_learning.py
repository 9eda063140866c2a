"""Speed of the learning stage: ms per descriptor (batch 1 and batched) for the appearance,
structure and composite networks at the paper and cpu-small sizes, against VGG16 + NetVLAD on
the same image; training samples per second and the share of training time spent mining.

    .venv/bin/python bench/bench_learning.py [--quick] [--grids GRIDFILE.npz]

Variants: fp32 (plain), fp32 channels-last, bf16 autocast + channels-last (oneDNN uses AMX where
the CPU has it), "sparse" (learning.sparse: the structure branch's first two layers on the
occupied voxels only, exact), and torch.compile of the bf16 variant when --compile is given. Grids are
synthetic streets (ground, two facades, poles; ~1 % occupied like the recon grids) unless
--grids points at a real grid file (the first frame with points is used); dense convolution
time does not depend on the content.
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
from learning.sparse import SparseStructure  # noqa: E402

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
        g[x, y, ground // 2:ground] = 1
    return g


def ms(fn, items, repeats):
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1000 * best / items


def variants(compile_):
    """(name, channels-last, bf16 autocast, sparse structure layers 1-2)"""
    out = [("fp32", False, False, False), ("fp32 channels-last", True, False, False),
           ("bf16 channels-last", True, True, False), ("fp32 sparse", False, False, True),
           ("bf16 channels-last sparse", True, True, True)]
    return out + ([("bf16 channels-last compiled", True, True, False)] if compile_ else [])


def prepare(model, channels_last, compiled):
    if channels_last:
        for branch in (getattr(model, "appearance", None), getattr(model, "encoder", None)):
            if branch is not None:
                branch.to(memory_format=torch.channels_last)
    return torch.compile(model) if compiled else model


def descriptor_rows(size, batch, repeats, compile_, grid_example):
    (w, h), gshape = SIZES[size]
    rng = np.random.default_rng(0)
    img = {n: torch.rand(n, 3, h, w) - 0.5 for n in (1, batch)}
    if grid_example is not None and tuple(grid_example.shape) == gshape:
        g1 = grid_example
    else:
        g1 = street_grid(gshape, rng)
    grid = {n: torch.from_numpy(np.stack([g1] * n)) for n in (1, batch)}
    rows = []
    from eval.baselines.netvlad import NetVLADNet
    nets = {"appearance": lambda: build_model("appearance"), "structure": lambda: build_model("structure"),
            "composite (concat)": lambda: build_model("composite"), "VGG16 + NetVLAD": lambda: NetVLADNet()}
    for name, make in nets.items():
        for vname, cl, bf16, sparse in variants(compile_):
            netvlad = name.startswith("VGG")
            if sparse and (netvlad or name == "appearance"):
                continue
            torch.manual_seed(0)
            model = prepare(make().eval(), cl, "compiled" in vname)
            structure = SparseStructure(model.structure) if sparse else getattr(model, "structure", None)

            def run(n):
                x = img[n].contiguous(memory_format=torch.channels_last) if cl else img[n]
                if netvlad:
                    return model(x)
                return model.fuse(model.appearance(x) if name != "structure" else None,
                                  structure(grid[n]) if name != "appearance" else None)
            amp = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
            with torch.inference_mode(), amp:
                b1 = ms(lambda: run(1), 1, repeats)
                bn = ms(lambda: run(batch), batch, max(1, repeats // 2))
            rows.append((size, name, vname, b1, bn))
            print(f"  {size:9s} {name:20s} {vname:28s} {b1:8.1f} {bn:8.1f}", flush=True)
    return rows


def training_rows(iterations):
    """A short cpu-small run (all three stages) on toy places of cpu-small size."""
    from learning.toy import toy_samples
    from learning.train import train_samples
    from learning import checkpoint
    cfg = load_config("cpu-small", {"threads": torch.get_num_threads()})
    for stage in ("appearance", "structure", "composite"):
        getattr(cfg, stage).iterations = iterations
    cfg.checkpoint_every = cfg.val_every = 10 ** 9  # time training, not checkpoints
    (w, h), gshape = SIZES["cpu-small"]
    train = toy_samples(traversals=3, length_m=150, image_size=(w, h), grid_shape=gshape,
                        px_per_m=4, seed=0)
    run = Path(tempfile.mkdtemp(prefix="bench_learning_"))
    try:
        train_samples(cfg, train, None, run, log=lambda *a: None)
        rows = []
        for stage in ("appearance", "structure", "composite"):
            st = checkpoint.load(run / stage / "last.pt")["state"]
            items = getattr(cfg, stage).batch_size
            rows.append((stage, st["train_s"] / st["it"], 2 * items * st["it"] / st["train_s"],
                         st["mining_s"] / st["train_s"]))
        return rows
    finally:
        shutil.rmtree(run, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="cpu-small size only, fewer repeats")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile (slow to build)")
    ap.add_argument("--grids", help="a recon grid file (.npz) to take a real paper-size grid from")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--train-iterations", type=int, default=40)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default: all cores)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    example = None
    if args.grids:
        from recon.grids import GridSet
        gs = GridSet(args.grids)
        i = int(np.flatnonzero(~gs.empty)[len(np.flatnonzero(~gs.empty)) // 2])
        example = gs.dense([i])[0]
        print(f"grid from {args.grids} frame {i}: {100 * (example > 0).mean():.2f} % occupied")
    print(f"machine: {platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}, "
          f"oneDNN {torch.backends.mkldnn.is_available()}")
    print("ms per descriptor:  size      network              variant                      batch-1  "
          f"batch-{args.batch}")
    rows = []
    for size in (["cpu-small"] if args.quick else ["cpu-small", "paper"]):
        rows += descriptor_rows(size, args.batch, 2 if args.quick else 3, args.compile,
                                example if size == "paper" else None)
    print("\n| size | network | variant | batch 1 (ms) | batch %d (ms/descriptor) |" % args.batch)
    print("| --- | --- | --- | ---: | ---: |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {r[4]:.1f} |")
    print("\nspeed-up of the composite descriptor over VGG16 + NetVLAD (batch 1):")
    for size in sorted({r[0] for r in rows}):
        nv = {r[2]: r[3] for r in rows if r[0] == size and r[1].startswith("VGG")}
        co = {r[2]: r[3] for r in rows if r[0] == size and r[1].startswith("composite")}
        best_nv = min(nv.values())
        for v in co:
            same = nv.get(v.removesuffix(" sparse"))
            print(f"  {size}: composite {v} {co[v]:.1f} ms: {nv['fp32'] / co[v]:.1f}x NetVLAD fp32, "
                  f"{same / co[v]:.1f}x NetVLAD {v.removesuffix(' sparse')}, "
                  f"{best_nv / co[v]:.1f}x the fastest NetVLAD")
    print(f"\ntraining (cpu-small preset, {args.train_iterations} iterations a stage, toy data):")
    print("| stage | s / iteration | samples / s | mining share |")
    print("| --- | ---: | ---: | ---: |")
    for stage, s_it, sps, share in training_rows(args.train_iterations):
        print(f"| {stage} | {s_it:.2f} | {sps:.0f} | {100 * share:.0f} % |")


if __name__ == "__main__":
    main()
