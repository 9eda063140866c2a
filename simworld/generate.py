"""`structvpr generate`: traversals of one world under a list of conditions.

    from simworld.generate import GenerateConfig, main
    main(GenerateConfig(world="tiny", conditions=["summer-sun", "night"], frames=100,
                        resolution=(320, 240), out="out/tiny", workers=2))
    main(GenerateConfig(conditions=[], randomize=8, randomization="wide", ...))  # drawn conditions

Each traversal is one drive of the route (or `distance` metres of it) by the simulated
vehicle, its lane offset, speed and stops drawn from the traversal's seed (`simworld.plan`),
rendered in stereo and written through `simworld.traversal` in the RobotCar layout (a job of
`simworld.render_jobs` each). Traversals render in parallel processes or as Ray tasks
(core.parallel; one EGL renderer each); a killed run, or a killed worker whose task Ray
retries, resumes where it stopped. A traversal longer than `segment_frames` renders in
segments, a job each, joined into the same files. The dataset folder keeps a log.txt of the
runs that wrote it.
"""

import dataclasses
import logging
import time
from pathlib import Path

from core import config as _config
from core import log
from core.errors import ConfigError, DataError
from core.files import write_text
from core.parallel import run_jobs

from . import __version__
from . import recipe as Rc
from .contact_sheet import contact_sheet
from .plan import drive_plan, plan
from .render_jobs import cached_world, join_segments, render_job, segments, segments_done
from .traversal import JOURNAL, Traversal

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class GenerateConfig:
    world: str = "tiny"  # recipe path or name in scenes/worlds
    conditions: list[str] = dataclasses.field(default_factory=lambda: ["summer-sun", "winter-snow"])
    out: str = "out/dataset"
    # frames per traversal, spread over `distance`
    frames: int | None = _config.ranged(None, 1, _config.COUNT_MAX)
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


def main(config=None, **overrides):
    """Generates the dataset of `config` (a GenerateConfig, a TOML path or None for defaults,
    updated by keyword overrides). Returns a summary dict; writes `<out>/world.toml`, the
    traversals, `<out>/contact_sheet.png` and appends to `<out>/log.txt`."""
    cfg = config if isinstance(config, GenerateConfig) else _config.load(GenerateConfig, config)
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    _check(cfg)
    recipe_path = Rc.resolve(cfg.world)
    recipe = Rc.load(recipe_path)
    out = Path(cfg.out)
    jobs = plan(cfg)
    _write_world(out, recipe)
    say = logger.debug if cfg.quiet else logger.info
    with log.log_to(out):
        say(f"generate: world {recipe.name} ({recipe_path}), {len(jobs)} traversals -> {out}")
        t0 = time.time()
        results = _render(recipe_path, cfg, jobs, say)
        summary = dict(
            dataset=str(out),
            world=recipe.name,
            traversals=results,
            seconds=time.time() - t0,
            frames=sum(r["frames"] for r in results),
        )
        if cfg.contact_sheet:
            summary["contact_sheet"] = str(contact_sheet(out, [j.name for j in jobs]))
        _report(summary, say)
    return summary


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


def _render(recipe_path, cfg, jobs, say):
    """The summaries of every traversal of `jobs`, in order: those an earlier run completed
    (checked), the others rendered now as jobs (whole, or in segments then joined)."""
    out = Path(cfg.out)
    done = [j for j in jobs if _is_complete(out / j.name)]
    results = [_complete(out / j.name, cfg, j) for j in done]
    tasks, labels, split = _tasks(recipe_path, cfg, [j for j in jobs if j not in done])
    if split:
        say(
            f"generate: {len(split)} traversal(s) longer than {cfg.segment_frames} frames "
            f"rendered in segments: {len(tasks)} jobs"
        )
    try:
        rendered = run_jobs(
            render_job, tasks, workers=max(1, cfg.workers), labels=labels, ray=cfg.ray or None
        )
    finally:  # the traversals whose segments are all rendered, even when another job failed
        for j, ranges in split.values():
            if segments_done(cfg, j, ranges):
                join_segments(recipe_path, cfg, j, ranges, cached_world(recipe_path))
    results += [r for r in rendered if "label" not in r]
    for name, (j, _) in split.items():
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
    return sorted(results, key=lambda r: order.index(r["name"]))


def _is_complete(path):
    return (path / "stereo.timestamps").exists() and not (path / JOURNAL).exists()


def _tasks(recipe_path, cfg, todo):
    """(jobs for render_job, their labels, {name: (Job, frame ranges)} of the traversals
    rendered in segments)."""
    tasks, labels, split = [], [], {}
    for j in todo:
        ranges = (
            segments(cfg, cfg.frames or drive_plan(cached_world(recipe_path), cfg, j)["frames"])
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
    return tasks, labels, split


def _complete(path, cfg, job):
    """Summary of a traversal finished by an earlier run, after checking it has these settings."""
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


def _report(summary, say):
    say(
        f"generate: wrote {len(summary['traversals'])} traversals, {summary['frames']} stereo "
        f"frames in {summary['seconds']:.1f} s to {summary['dataset']}"
    )
    for r in summary["traversals"]:
        say(
            f"  {r['name']}  {r['condition']:<20} {r['frames']} frames"
            + {-1: " (already complete)", 0: ""}.get(
                r["resumed_at"], f" (resumed at frame {r['resumed_at']})"
            )
        )
    if "contact_sheet" in summary:
        say(f"  contact sheet: {summary['contact_sheet']}")
