"""`structvpr generate`: traversals of one world under a list of conditions.

    from simworld.generate import GenerateConfig, main
    main(GenerateConfig(world="tiny", conditions=["summer-sun", "night"], frames=100,
                        resolution=(320, 240), out="out/tiny", workers=2))
    main(GenerateConfig(conditions=[], randomize=8, randomization="wide", ...))  # drawn conditions

Each traversal is one drive of the route (or `distance` metres of it) by the simulated
vehicle, its lane offset, speed and stops drawn from the traversal's seed, rendered in stereo
and written through `simworld.traversal` in the RobotCar layout. Traversals render in
parallel processes or as Ray tasks (core.parallel; one EGL renderer each); a killed run,
or a killed worker whose task Ray retries, resumes where it stopped. A traversal longer than
`segment_frames` renders in segments, a job each, joined into the same files (render_segment,
join_segments).
"""

import dataclasses
import functools
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from core import config as _config
from core.errors import ConfigError, DataError, WriteError
from core.files import write_text

from . import __version__
from . import conditions as C
from . import randomize as Rz
from . import recipe as Rc


@dataclasses.dataclass
class GenerateConfig:
    world: str = "tiny"  # recipe path or name in scenes/worlds
    conditions: list[str] = dataclasses.field(default_factory=lambda: ["summer-sun", "winter-snow"])
    out: str = "out/dataset"
    frames: int | None = _config.ranged(
        None, 1, _config.COUNT_MAX
    )  # frames per traversal, spread over `distance`
    # or: metres between frames (default 1.0); at most COUNT_MAX frames over the longest distance
    spacing: float | None = _config.ranged(None, 0.01, 1e4)
    # metres driven (default: one lap of the route)
    distance: float | None = _config.ranged(None, 0.0, 1e5, open_lo=True)
    resolution: tuple[int, int] = _config.ranged((1280, 960), 16, 8192)  # RobotCar's Bumblebee XB3
    # traversal seeds (lane, speed, stops, noise); world seed is the recipe's
    seed: int = _config.ranged(0, 0, _config.SEED_MAX)
    # and this many traversals with conditions drawn from `randomization`
    randomize: int = _config.ranged(0, 0, 10**4)
    randomization: str = "default"  # a spec in scenes/randomize or a TOML path (simworld.randomize)
    workers: int = _config.ranged(1, 1, _config.WORKERS_MAX)
    ray: str = ""  # a Ray cluster's address, or "auto" (local); "": local processes
    # a longer traversal renders in segments of this many frames, a job each (0: whole)
    segment_frames: int = _config.ranged(2000, 0, _config.COUNT_MAX)
    depth: bool = True  # ground-truth depth and transient masks under sim/
    contact_sheet: bool = True
    quiet: bool = False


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


SEGMENTS = (
    ".segments"  # <traversal>/.segments/<first>-<end>/: segments rendered apart, until joined
)


def _open(recipe_path, cfg, job, world, path):
    """(writer of the traversal, or of a segment of it, at `path` (resumed where it exists),
    condition, drive plan) of one job."""
    from .render import BASELINE, HFOV_DEG, intrinsics
    from .traversal import Traversal
    from .vehicle import CAMERA_HEIGHT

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
    w = Traversal.create(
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
    from core import frames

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
            if (
                i < start
            ):  # resume, or a later segment: the drive is deterministic, skip what was written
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


def render_traversal(recipe_path, cfg, job, world=None, progress=None):
    """Drives and renders one traversal; resumes a partial one. Returns its summary."""
    from . import world as W

    world = world or W.build(Rc.load(recipe_path))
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


def _remove_segments(cfg, job):
    import shutil

    shutil.rmtree(Path(cfg.out) / job.name / SEGMENTS, ignore_errors=True)


def segments(cfg, frames):
    """The frame ranges [(first, end)] a traversal of `frames` frames is rendered in, each a job;
    None: it is rendered whole (not longer than cfg.segment_frames, or segment_frames 0)."""
    n = cfg.segment_frames
    if not n or frames <= n:
        return None
    return [(a, min(a + n, frames)) for a in range(0, frames, n)]


def _segment_path(cfg, job, first, end):
    return Path(cfg.out) / job.name / SEGMENTS / f"{first:07d}-{end:07d}"


def render_segment(recipe_path, cfg, job, first, end, world=None, progress=None):
    """Renders frames [first, end) of a traversal into their own segment folder (a traversal
    being written, resumed where it exists) for join_segments. Returns a summary: frames
    rendered now, `resumed_at` the frames found written already."""
    from . import world as W
    from .traversal import JOURNAL, read_journal

    path = Path(cfg.out) / job.name
    label = f"{job.name}[{first}:{end}]"
    summary = dict(
        name=job.name, label=label, condition=job.condition, frames=end - first, seconds=0.0
    )
    joined = len(read_journal(path)) if (path / JOURNAL).exists() else 0
    part = _segment_path(cfg, job, first, end)
    written = len(read_journal(part))
    if (
        joined >= end or written >= end - first
    ):  # joined already, or rendered (and maybe half-joined)
        return dict(summary, resumed_at=end - first)
    world = world or W.build(Rc.load(recipe_path))
    w, cond, dp = _open(recipe_path, cfg, job, world, part)
    summary["resumed_at"] = w.num_frames
    t = time.time()
    _render_frames(world, cfg, job, cond, dp, w, first, end, progress, label)
    summary["seconds"] = time.time() - t
    return summary


def join_segments(recipe_path, cfg, job, ranges, world):
    """Moves the frames of the rendered segments, in order, into the traversal through its writer
    (the files are those one process would have written); then removes the segment folders and
    completes the traversal. Resumes a join that was interrupted."""
    from .traversal import read_journal

    w, _, _ = _open(recipe_path, cfg, job, world, Path(cfg.out) / job.name)
    if not w.complete:
        for first, end in ranges:
            if w.num_frames >= end:
                continue
            part = _segment_path(cfg, job, first, end)
            frames = read_journal(part)
            if len(frames) < end - first:
                raise DataError(
                    part, f"segment not rendered ({len(frames)} of {end - first} frames)"
                )
            for i, (ts, pose) in enumerate(frames, first):
                if i >= w.num_frames:  # frames before were joined by an interrupted join
                    w.adopt(part, ts, pose)
    _remove_segments(cfg, job)
    w.close()


def _segments_done(cfg, job, ranges):
    """Whether every segment of a traversal is rendered (or joined already)."""
    from .traversal import JOURNAL, read_journal

    path = Path(cfg.out) / job.name
    if not (path / JOURNAL).exists() and (path / "stereo.timestamps").exists():
        return True
    joined = len(read_journal(path))
    return all(
        joined >= end or len(read_journal(_segment_path(cfg, job, first, end))) >= end - first
        for first, end in ranges
    )


@functools.lru_cache(maxsize=1)
def _world(recipe_path, mtime_ns):
    """The world of a recipe, built once per process (a worker renders several traversals);
    the file's time in the key, so that an edited recipe is built again."""
    from . import world as W

    return W.build(Rc.load(recipe_path))


def _cached_world(recipe_path):
    return _world(recipe_path, Path(recipe_path).stat().st_mtime_ns)


def _render_job(job):
    """One traversal, or one segment of it, as core.parallel.run_jobs runs it (in this
    process, a worker process or a Ray task): job = (recipe path, GenerateConfig, Job) or
    (recipe path, GenerateConfig, Job, first, end)."""
    recipe_path, cfg, j, *segment = job
    progress = None if cfg.quiet else _progress_log()
    if segment:
        return render_segment(recipe_path, cfg, j, *segment, _cached_world(recipe_path), progress)
    return render_traversal(recipe_path, cfg, j, _cached_world(recipe_path), progress)


def _progress_log():
    """A progress callback that prints a line per tenth of a traversal."""
    last = {}

    def progress(name, i, n, secs):
        if i == n or i - last.get(name, 0) >= max(1, n // 10):
            last[name] = i
            print(
                f"  {name}: {i}/{n} frames, {i / max(secs, 1e-9):.1f} pairs/s",
                file=sys.stderr,
                flush=True,
            )

    return progress


def main(config=None, **overrides):
    """Generates the dataset of `config` (a GenerateConfig, a TOML path or None for defaults,
    updated by keyword overrides). Returns a summary dict; writes `<out>/world.toml`, the
    traversals and `<out>/contact_sheet.png`."""
    cfg = config if isinstance(config, GenerateConfig) else _config.load(GenerateConfig, config)
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    _check(cfg)
    recipe_path = Rc.resolve(cfg.world)
    recipe = Rc.load(recipe_path)
    out = Path(cfg.out)
    jobs = plan(cfg)
    _write_world(out, recipe)
    log = (lambda *a: None) if cfg.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    log(f"generate: world {recipe.name} ({recipe_path}), {len(jobs)} traversals -> {out}")
    t0 = time.time()
    from core.parallel import run_jobs

    from .traversal import JOURNAL

    done = [
        j
        for j in jobs
        if (out / j.name / "stereo.timestamps").exists() and not (out / j.name / JOURNAL).exists()
    ]
    todo = [j for j in jobs if j not in done]
    results = [_complete(out / j.name, cfg, j) for j in done]
    tasks, labels, split = [], [], {}
    for j in todo:
        ranges = (
            segments(cfg, cfg.frames or drive_plan(_cached_world(recipe_path), cfg, j)["frames"])
            if cfg.segment_frames
            else None
        )
        if ranges:
            split[j.name] = (j, ranges)
            tasks += [(recipe_path, cfg, j, a, b) for a, b in ranges]
            labels += [f"{j.name}[{a}:{b}]" for a, b in ranges]
        else:
            tasks.append((recipe_path, cfg, j))
            labels.append(j.name)
    if split:
        log(
            f"generate: {len(split)} traversal(s) longer than {cfg.segment_frames} frames rendered in "
            f"segments: {len(tasks)} jobs"
        )
    try:
        rendered = run_jobs(
            _render_job,
            tasks,
            workers=max(1, cfg.workers),
            labels=labels,
            ray=cfg.ray or None,
        )
    finally:  # the traversals whose segments are all rendered, even when another job failed
        for name, (j, ranges) in split.items():
            if _segments_done(cfg, j, ranges):
                join_segments(recipe_path, cfg, j, ranges, _cached_world(recipe_path))
    results += [r for r in rendered if "label" not in r]
    for name, (j, ranges) in split.items():
        parts = [r for r in rendered if r.get("label") and r["name"] == name]
        results.append(
            dict(
                name=name,
                condition=j.condition,
                frames=sum(r["frames"] for r in parts),
                resumed_at=sum(r["resumed_at"] for r in parts),
                seconds=sum(r["seconds"] for r in parts),
            )
        )
    order = [j.name for j in jobs]
    results.sort(key=lambda r: order.index(r["name"]))
    summary = dict(
        dataset=str(out),
        world=recipe.name,
        traversals=results,
        seconds=time.time() - t0,
        frames=sum(r["frames"] for r in results),
    )
    if cfg.contact_sheet:
        summary["contact_sheet"] = str(contact_sheet(out, [j.name for j in jobs]))
    log(
        f"generate: wrote {len(results)} traversals, {summary['frames']} stereo frames in "
        f"{summary['seconds']:.1f} s to {out}"
    )
    for r in results:
        log(
            f"  {r['name']}  {r['condition']:<20} {r['frames']} frames"
            + {-1: " (already complete)", 0: ""}.get(
                r["resumed_at"], f" (resumed at frame {r['resumed_at']})"
            )
        )
    if cfg.contact_sheet:
        log(f"  contact sheet: {summary['contact_sheet']}")
    return summary


def _complete(path, cfg, job):
    """Summary of a traversal finished by an earlier run, after checking it has these settings."""
    from .traversal import Traversal

    t = Traversal.open(path)
    meta = t.sim_meta
    same = (
        meta.get("traversal_seed") == job.seed
        and meta.get("condition", {}).get("name") == job.condition
        and tuple(t.image_size) == tuple(cfg.resolution)
        and (cfg.frames is None or len(t) == cfg.frames)
    )
    if not same:
        raise DataError(
            path / "sim" / "meta.json",
            "this traversal was generated with other settings (seed, "
            "condition, resolution or frames); use another --out",
        )
    return dict(name=job.name, condition=job.condition, frames=len(t), resumed_at=-1, seconds=0.0)


def _check(cfg):
    _config.validate(cfg, "generate")  # the command line builds it in code
    w, h = cfg.resolution
    if w % 2 or h % 2:
        raise ConfigError(f"resolution {w}x{h}: width and height must be even (Bayer mosaic)")
    if cfg.frames is not None and cfg.spacing is not None:
        raise ConfigError("give frames or spacing, not both")
    if not cfg.conditions and not cfg.randomize:
        raise ConfigError("no conditions given (and none to draw: randomize is 0)")


def _write_world(out, recipe):
    """`<out>/world.toml`: the recipe as generated from (every key, defaults included) and the
    generator version. A dataset holds one world: a different recipe is refused."""
    text = f"# generated by simworld {__version__}\n" + _config.dumps_toml(
        dict(_config.to_dict(recipe), generator={"version": __version__})
    )
    path = out / "world.toml"
    if path.exists() and path.read_text() != text:
        raise DataError(
            path,
            "this dataset was generated from a different world recipe (or generator "
            "version); use another --out",
        )
    write_text(path, text)


def contact_sheet(out, names, places=6, thumb_width=240):
    """A PNG grid: a row per traversal, a column per place (the frames nearest to evenly spaced
    positions of the first traversal), so a person sees the same places under every condition."""
    import cv2

    from .traversal import Traversal

    trs = [Traversal.open(Path(out) / n) for n in names]
    ref = trs[0].poses[:, :3, 3]
    picks = np.linspace(0, len(ref) - 1, min(places, len(ref))).round().astype(int)
    W, H = trs[0].image_size
    th = int(thumb_width * H / W)
    label_w = 200
    rows = []
    for t in trs:
        P = t.poses[:, :3, 3]
        cells = []
        for p in picks:
            i = int(np.argmin(np.linalg.norm(P - ref[p], axis=1)))
            cells.append(cv2.resize(t.image(i), (thumb_width, th), interpolation=cv2.INTER_AREA))
        label = np.full((th, label_w, 3), 255, np.uint8)
        cond = t.sim_meta.get("condition", {}).get("name", "") if t.has_sim else ""
        cv2.putText(
            label,
            t.name,
            (6, th // 2 - 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        cv2.putText(
            label,
            cond,
            (6, th // 2 + 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (0, 0, 160),
            1,
            cv2.LINE_AA,
        )
        rows.append(np.concatenate([label] + cells, 1))
    sheet = np.concatenate(rows, 0)
    path = Path(out) / "contact_sheet.png"
    from core.files import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):  # it raises nothing
            raise WriteError(
                path, "the PNG encoder could not write it (disk full or a file-size limit?)"
            )
    return path
