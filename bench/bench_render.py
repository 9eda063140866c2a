"""Stereo pairs per second of the simworld renderer (colour + GT depth for both cameras, and
the transient-mask pass where a condition has one), on the default world, along its route.

    .venv/bin/python bench/bench_render.py [--world default] [--frames 30] \
        [--conditions summer-sun,autumn,night]

Prints a table: condition, resolution, draw calls, triangles, median ms per pair, pairs/s,
and the share spent in OpenGL (render + read-back) versus the numpy post-processing.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core import frames  # noqa: E402
from simworld import conditions as C  # noqa: E402
from simworld import recipe  # noqa: E402
from simworld import world as W  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="default")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--conditions", default="summer-sun,autumn,night")
    ap.add_argument("--resolutions", default="640x480,1280x960")
    args = ap.parse_args(argv)
    from simworld.render import StereoRenderer

    t = time.time()
    world = W.build(recipe.load(args.world))
    route = world.route()
    print(
        f"world {args.world}: built in {time.time() - t:.1f} s, route {route.length:.0f} m, "
        f"{len(world.buildings)} buildings, {len(world.trees)} trees"
    )
    poses = []
    for k in range(args.frames):
        xy, h = route.at(15.0 + k * route.length / args.frames)
        poses.append(frames.build_se3([xy[0], xy[1], -1.5, 0, 0, h]) @ frames.T_VEHICLE_CAMERA)
    print(
        f"{'condition':<14} {'resolution':>10} {'draws':>5} {'triangles':>9} {'ms/pair':>8} "
        f"{'pairs/s':>7} {'GL %':>5}"
    )
    for res in args.resolutions.split(","):
        w, h = (int(v) for v in res.split("x"))
        for name in args.conditions.split(","):
            r = StereoRenderer(world, C.get(name), w, h, seed=0)
            tris = sum(len(p.indices) for n in r.common + r.added for p in n.mesh.primitives)
            gl = [0.0]
            render = r.renderer.render

            def timed(*a, **kw):
                t0 = time.perf_counter()
                out = render(*a, **kw)
                gl[0] += time.perf_counter() - t0
                return out

            r.renderer.render = timed
            r.render(poses[0])  # warm-up: uploads, shader compilation
            times, gl_times = [], []
            for i, T in enumerate(poses):
                gl[0] = 0.0
                t0 = time.perf_counter()
                r.render(T, frame=i, speed=8.0)
                times.append(time.perf_counter() - t0)
                gl_times.append(gl[0])
            r.close()
            med = float(np.median(times))
            print(
                f"{name:<14} {res:>10} {r.draw_calls:>5} {tris:>9} {med * 1e3:>8.1f} "
                f"{1 / med:>7.1f} "
                f"{100 * np.sum(gl_times) / np.sum(times):>5.0f}"
            )


if __name__ == "__main__":
    main()
