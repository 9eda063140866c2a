"""The jobs of `structvpr generate`: one traversal, or one segment of it, driven by the simulated
vehicle, rendered in stereo and written through `simworld.traversal`, as core.parallel runs it
(in this process, a worker process or a Ray task). A job resumes a traversal or segment that a
killed run left half-written; a traversal longer than `segment_frames` renders in segments, a
job each, joined afterwards into the same files one process would have written."""

import dataclasses
import functools
import logging
import shutil
import time
from pathlib import Path

from core import frames
from core.errors import DataError

from . import __version__
from . import conditions as C
from . import recipe as Rc
from .camera import BASELINE, CAMERA_HEIGHT, HFOV_DEG, intrinsics
from .plan import drive_plan
from .traversal import JOURNAL, TraversalWriter, read_journal

logger = logging.getLogger(__name__)

# <traversal>/.segments/<first>-<end>/: segments rendered apart, until joined
SEGMENTS = ".segments"


def render_job(job):
    """One traversal, or one segment of it, as core.parallel.run_jobs runs it: job = (recipe
    path, GenerateConfig, Job) or (recipe path, GenerateConfig, Job, first, end)."""
    recipe_path, cfg, j, *segment = job
    progress = None if cfg.quiet else _Progress()
    if segment:
        return render_segment(recipe_path, cfg, j, *segment, cached_world(recipe_path), progress)
    return render_traversal(recipe_path, cfg, j, cached_world(recipe_path), progress)


def render_traversal(recipe_path, cfg, job, world=None, progress=None):
    """Drives and renders one traversal; resumes a partial one. Returns its summary."""
    world = world or cached_world(recipe_path)
    w, cond, dp = _open(recipe_path, cfg, job, world, Path(cfg.out) / job.name)
    done = w.num_frames
    summary = dict(name=job.name, condition=job.condition, frames=dp["frames"], resumed_at=done)
    if done >= dp["frames"] or w.complete:
        w.close()
        summary["seconds"] = 0.0
        return summary
    t = time.time()
    _render_frames(world, cfg, job, cond, dp, w, 0, dp["frames"], progress, job.name)
    w.close()
    _remove_segments(cfg, job)  # of an earlier run in segments, rendered whole now
    summary["seconds"] = time.time() - t
    return summary


def segments(cfg, count):
    """The frame ranges [(first, end)] a traversal of `count` frames is rendered in, each a job;
    None: it is rendered whole (not longer than cfg.segment_frames, or segment_frames 0)."""
    n = cfg.segment_frames
    if not n or count <= n:
        return None
    return [(a, min(a + n, count)) for a in range(0, count, n)]


def render_segment(recipe_path, cfg, job, first, end, world=None, progress=None):
    """Renders frames [first, end) of a traversal into their own segment folder (a traversal
    being written, resumed where it exists) for join_segments. Returns a summary: frames
    rendered now, `resumed_at` the frames found written already."""
    path = Path(cfg.out) / job.name
    label = f"{job.name}[{first}:{end}]"
    summary = dict(
        name=job.name, label=label, condition=job.condition, frames=end - first, seconds=0.0
    )
    joined = len(read_journal(path)) if (path / JOURNAL).exists() else 0
    part = _segment_path(cfg, job, first, end)
    written = len(read_journal(part))
    if joined >= end or written >= end - first:  # joined already, or rendered (maybe half-joined)
        return dict(summary, resumed_at=end - first)
    world = world or cached_world(recipe_path)
    w, cond, dp = _open(recipe_path, cfg, job, world, part)
    summary["resumed_at"] = w.num_frames
    t = time.time()
    _render_frames(world, cfg, job, cond, dp, w, first, end, progress, label)
    summary["seconds"] = time.time() - t
    return summary


def segments_done(cfg, job, ranges):
    """Whether every segment of a traversal is rendered (or joined already)."""
    path = Path(cfg.out) / job.name
    if not (path / JOURNAL).exists() and (path / "stereo.timestamps").exists():
        return True
    joined = len(read_journal(path))
    return all(
        joined >= end or len(read_journal(_segment_path(cfg, job, first, end))) >= end - first
        for first, end in ranges
    )


def join_segments(recipe_path, cfg, job, ranges, world):
    """Moves the frames of the rendered segments, in order, into the traversal through its writer
    (the files are those one process would have written); then removes the segment folders and
    completes the traversal. Resumes a join that was interrupted."""
    w, _, _ = _open(recipe_path, cfg, job, world, Path(cfg.out) / job.name)
    if not w.complete:
        for first, end in ranges:
            if w.num_frames >= end:
                continue
            part = _segment_path(cfg, job, first, end)
            rendered = read_journal(part)
            if len(rendered) < end - first:
                raise DataError(
                    part, f"segment not rendered ({len(rendered)} of {end - first} frames)"
                )
            for i, (ts, pose) in enumerate(rendered, first):
                if i >= w.num_frames:  # frames before were joined by an interrupted join
                    w.adopt(part, ts, pose)
    _remove_segments(cfg, job)
    w.close()


def cached_world(recipe_path):
    """The world of a recipe, built once per process (a worker renders several traversals)."""
    return _world(recipe_path, Path(recipe_path).stat().st_mtime_ns)


@functools.lru_cache(maxsize=1)
def _world(recipe_path, mtime_ns):
    """The file's time in the key, so that an edited recipe is built again."""
    from . import world as W  # trimesh takes seconds to import: not for the config alone

    return W.build(Rc.load(recipe_path))


def _open(recipe_path, cfg, job, world, path):
    """(writer of the traversal, or of a segment of it, at `path` (resumed where it exists),
    condition, drive plan) of one job."""
    recipe = Rc.load(recipe_path)
    cond = C.get(job.condition)
    dp = drive_plan(world, cfg, job)
    width, height = cfg.resolution
    meta = dict(
        generator=f"simworld {__version__}",
        world=recipe.name,
        world_seed=recipe.seed,
        traversal_seed=job.seed,
        condition=dataclasses.asdict(cond),
        drive=dp,
        hfov_deg=HFOV_DEG,
        camera_height=CAMERA_HEIGHT,
    )
    w = TraversalWriter(
        path,
        K=intrinsics(width, height),
        image_size=(width, height),
        baseline=BASELINE,
        tags=cond.tags,
        origin=recipe.origin,
        utm_zone=recipe.utm_zone,
        sim_meta=meta,
        resume=True,
    )
    return w, cond, dp


def _render_frames(world, cfg, job, cond, dp, w, first, end, progress, label):
    """Drives the traversal from its start and renders frames [first + what `w` holds, end) into
    `w`: the drive before them is simulated without rendering (it is deterministic, and cheap
    beside rendering), so a frame's pose is the same whichever segment renders it."""
    # the renderer (EGL) and the physics (pybullet) load in the process that renders
    from .render import StereoRenderer
    from .vehicle import Vehicle

    start = first + w.num_frames
    if start >= end:
        return
    t0_us = int(C.start_time(cond, job.repeat).timestamp()) * frames.US_PER_S
    width, height = cfg.resolution
    vehicle = Vehicle(world.route(dp["lane_offset"]), dp["start"], dp["speed"], dp["stops"])
    renderer = StereoRenderer(world, cond, width, height, seed=job.seed)
    t = time.time()
    try:
        for i, (ts, T, v, yaw_rate, _) in enumerate(vehicle.drive(dp["frames"], dp["spacing"])):
            if i >= end:
                break
            if i < start:  # resume, or a later segment: the drive is deterministic, skip it
                continue
            out = renderer.render(T, frame=i, speed=v, yaw_rate=yaw_rate)
            w.append(
                t0_us + int(round(ts * frames.US_PER_S)),
                T,
                out["left"],
                out["right"],
                depth=(out["depth_left"], out["depth_right"]) if cfg.depth else None,
                masks={"transient": (out["mask_left"], out["mask_right"])} if cfg.depth else None,
            )
            if progress:
                progress(label, i + 1 - first, end - first, time.time() - t)
    finally:
        renderer.close()
        vehicle.close()


def _segment_path(cfg, job, first, end):
    return Path(cfg.out) / job.name / SEGMENTS / f"{first:07d}-{end:07d}"


def _remove_segments(cfg, job):
    shutil.rmtree(Path(cfg.out) / job.name / SEGMENTS, ignore_errors=True)


class _Progress:
    """A progress callback (label, frames done, frames, seconds) that logs a line per tenth of
    a traversal."""

    def __init__(self):
        self.last = {}

    def __call__(self, name, i, n, secs):
        if i == n or i - self.last.get(name, 0) >= max(1, n // 10):
            self.last[name] = i
            logger.info(f"  {name}: {i}/{n} frames, {i / max(secs, 1e-9):.1f} pairs/s")
