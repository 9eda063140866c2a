"""Steps per second of the gymnasium environment `simworld/StreetDrive-v0` (physics, stereo
render, camera effects) on the tiny world, at a few resolutions, with and without the depth
and GT voxel observations, alone and as a SyncVectorEnv of two.

    .venv/bin/python bench/bench_env.py [--steps 60] [--resolutions 160x120,320x240] \
        [--condition summer-sun]

Prints a table: resolution, observations, environments, reset seconds, median ms per step,
steps per second (summed over the vector's environments).
"""

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402
from gymnasium.vector import SyncVectorEnv  # noqa: E402

import simworld  # noqa: E402,F401  (registers simworld/StreetDrive-v0)


def run(make, n_envs, steps):
    env = make() if n_envs == 1 else SyncVectorEnv([make] * n_envs)
    action = (
        np.array([0.0, 0.5], np.float32)
        if n_envs == 1
        else np.tile([0.0, 0.5], (n_envs, 1)).astype(np.float32)
    )
    t0 = time.perf_counter()
    env.reset(seed=0, options=None if n_envs > 1 else {"start": 20.0})
    reset_s = time.perf_counter() - t0
    for _ in range(3):  # warm-up: uploads, shader compilation
        env.step(action)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        env.step(action)
        times.append(time.perf_counter() - t0)
    env.close()
    ms = 1000 * float(np.median(times))
    return reset_s, ms, 1000.0 * n_envs / ms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--resolutions", default="160x120,320x240")
    ap.add_argument("--condition", default="summer-sun")
    args = ap.parse_args(argv)
    cases = [
        ("colour", {}, 1),
        ("colour+depth", {"depth": True}, 1),
        ("colour+depth+voxels", {"depth": True, "voxels": "bo"}, 1),
        ("colour", {}, 2),
    ]
    # the world is built once per process: keep its build out of the first reset
    run(
        functools.partial(gym.make, "simworld/StreetDrive-v0", world="tiny", resolution=(64, 48)),
        1,
        3,
    )
    print(
        f"{'resolution':>10} {'observations':<20} {'envs':>4} {'reset s':>7} "
        f"{'ms/step':>8} {'steps/s':>7}"
    )
    for res in args.resolutions.split(","):
        w, h = (int(v) for v in res.split("x"))
        for label, kw, n in cases:
            make = functools.partial(
                gym.make,
                "simworld/StreetDrive-v0",
                world="tiny",
                condition=args.condition,
                resolution=(w, h),
                **kw,
            )
            reset_s, ms, sps = run(make, n, args.steps)
            print(f"{res:>10} {label:<20} {n:>4} {reset_s:7.2f} {ms:8.1f} {sps:7.1f}", flush=True)


if __name__ == "__main__":
    main()
