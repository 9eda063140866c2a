"""What a dataset holds: its traversals in order (`plan`), and each one's drive (`drive_plan`).

A traversal (`Job`) is a condition, a repeat, a folder name and a seed; its drive is the lane
offset, speed, stops, start and frame spacing. All are drawn from the seeds of
`simworld.generate.GenerateConfig`: the same settings plan the same dataset."""

import dataclasses
import zlib

import numpy as np

from core.errors import ConfigError

from . import conditions as C
from . import randomize as Rz


@dataclasses.dataclass
class Job:
    condition: str
    repeat: int  # n-th traversal of the same condition: a week later
    name: str
    seed: int


def plan(cfg):
    """The traversals to write: (condition, repeat, folder name, seed), in order: `conditions`,
    then `randomize` conditions drawn from `randomization` (from `seed`: the same draws again)."""
    specs = list(cfg.conditions)
    if cfg.randomize:
        rnd = Rz.load(cfg.randomization)
        if rnd.worlds or rnd.world_seeds is not None:
            raise ConfigError(
                f"{rnd.source}: worlds and world_seeds randomise the gymnasium environment only; "
                "a dataset holds one world (--world)"
            )
        rng = np.random.default_rng([cfg.seed, zlib.crc32(b"randomize")])
        specs += [rnd.draw_condition(rng) for _ in range(cfg.randomize)]
    jobs = []
    for spec in specs:
        cond = C.get(spec)
        k = 0  # a repeated condition (or one with the same date and time) drives a week later
        while any(j.name == C.folder_name(cond, k) for j in jobs):
            k += 1
        jobs.append(
            Job(spec, k, C.folder_name(cond, k), zlib.crc32(f"{cfg.seed}:{spec}:{k}".encode()))
        )
    return jobs


def drive_plan(world, cfg, job):
    """Lane offset, speed, stops, start and frame spacing of one traversal (from its seed)."""
    rng = np.random.default_rng([job.seed, 3])
    route0 = world.route()
    distance = cfg.distance if cfg.distance is not None else route0.length
    if cfg.frames is not None:
        n, spacing = cfg.frames, distance / cfg.frames
    else:
        spacing = cfg.spacing or 1.0
        n = int(distance / spacing)
    if n < 1:
        raise ConfigError(f"no frames: distance {distance} m with spacing {spacing} m")
    # stops at the route's corners (traffic lights), each with a coin flip and a wait
    corners_s = [route0.project(c)[0] - world.road_half_width - 2.0 for c in world.route_corners]
    stops = [
        (float(s % route0.length), float(rng.uniform(2, 8)))
        for s in corners_s
        if rng.random() < 0.5
    ]
    stops = [(s, w) for s, w in stops if 5.0 < s < distance]
    return dict(
        lane_offset=float(rng.uniform(-0.4, 0.4)),
        speed=float(rng.uniform(6.0, 10.0)),
        start=float(rng.uniform(0.0, 1.5)),
        stops=stops,
        frames=n,
        spacing=float(spacing),
    )
