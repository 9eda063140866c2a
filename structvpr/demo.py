"""`structvpr demo`: the whole pipeline on the embedded tiny world, small enough for a laptop.

generate (simworld) -> reconstruct + voxelize every traversal (recon) -> train (learning) ->
evaluate (eval), through structvpr.pipeline, so the demo resumes where it stopped: run it again
after an interruption and finished work is kept. OUT/log.txt keeps the log of every run.
"""

import dataclasses
import logging
from pathlib import Path

from core import config as _config
from core import log
from core.config import SEED_MAX, WORKERS_MAX, choice, range_of, ranged, within
from core.parallel import cores
from core.voxels import KEYFRAMES_RANGE, KINDS, SHAPE_RANGE
from eval.config import load_config as load_eval_config
from learning.config import load_config as load_train_config
from recon.reconstruct import BACKENDS
from simworld.generate import GenerateConfig

from . import pipeline

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class DemoConfig:
    out: str = "out/demo"
    world: str = "tiny"  # scenes/worlds/tiny.toml
    # repeated drives of one route under changing appearance (and one structural change); four,
    # so that two worker processes take two each (a fifth left one core idle for its whole run)
    conditions: list[str] = dataclasses.field(
        default_factory=lambda: ["summer-sun", "winter-snow", "dusk", "summer-overcast+moved-cars"]
    )
    # metres between frames (stereo VO wants small steps)
    spacing: float = within(1.0, range_of(GenerateConfig, "spacing"))
    # metres driven, of the 440 m loop (the whole lap: 80 % more rendering, reconstruction and
    # evaluation)
    distance: float = within(240.0, range_of(GenerateConfig, "distance"))
    resolution: tuple[int, int] = within((320, 240), range_of(GenerateConfig, "resolution"))
    # processes for generate / reconstruct / voxelize (0: one per core)
    workers: int = ranged(0, 0, WORKERS_MAX)
    seed: int = ranged(0, 0, SEED_MAX)
    backend: str = choice("stereo-dso", *BACKENDS)  # reconstruction behind the voxel grids
    grid: str = choice("bo", *KINDS)
    # coarser than the benchmark's 32x32x16: the 3D branch's cost goes with the voxel count
    grid_shape: tuple[int, int, int] = within((24, 24, 12), SHAPE_RANGE)
    keyframes: int = within(10, KEYFRAMES_RANGE)
    train_preset: str = "cpu-small"
    # keys over the preset (whichever train_preset names), table by table: sized so that the demo
    # takes under 10 minutes on 2 cores without native bf16 (AVX2 only), where every network
    # trains in fp32. `train = {}` in a --config file keeps a preset as it is.
    train: dict = dataclasses.field(
        default_factory=lambda: {
            "appearance": {"iterations": 80, "batch_size": 9},
            "structure": {"iterations": 60, "batch_size": 9},
            "composite": {"iterations": 30, "batch_size": 9},
        }
    )
    eval_preset: str = "cpu-small"


def main(config=None, trust_run=False):
    """Runs the demo; returns the path of the report. trust_run=True also reads a run of an
    older structvpr in the folder (learning.checkpoint)."""
    cfg = config if isinstance(config, DemoConfig) else _config.load(DemoConfig, config)
    out = Path(cfg.out)
    data, run, report = out / "data", out / "run", out / "report"
    # loaded first: a bad key of theirs fails now, not after generating and reconstructing
    train_cfg = load_train_config(cfg.train_preset, cfg.train)
    eval_cfg = load_eval_config(
        cfg.eval_preset, {"runs": [str(run)], "data": str(data), "out": str(report)}
    )
    steps = pipeline.Steps("demo")
    with log.log_to(out):
        traversals = steps.run("generate", pipeline.generate, _generate_config(cfg, data))
        steps.run("reconstruct + voxelize", _reconstruct_and_voxelize, cfg, traversals)
        if not pipeline.trained(run):  # resume=True continues a cut run, or starts one
            steps.run("train", pipeline.train, train_cfg, data, run, trust_run)
        steps.run("evaluate", pipeline.evaluate, eval_cfg, trust_run)
        logger.info(steps.summary())
        logger.info(f"demo: dataset {data}, model {run}, report {report / 'report.md'}")
    return report / "report.md"


def _generate_config(cfg, data):
    return GenerateConfig(
        world=cfg.world,
        conditions=list(cfg.conditions),
        out=str(data),
        spacing=cfg.spacing,
        distance=cfg.distance,
        resolution=tuple(cfg.resolution),
        seed=cfg.seed,
        workers=cfg.workers or cores(),
    )


def _reconstruct_and_voxelize(cfg, traversals):
    """Every traversal at once, one per worker process."""
    names = [t.name for t in traversals]
    pipeline.reconstruct(traversals, names, cfg.backend, cfg.workers)
    grid = dict(
        kind=cfg.grid, source=cfg.backend, shape=tuple(cfg.grid_shape), keyframes=cfg.keyframes
    )
    pipeline.voxelize(traversals, names, [grid], cfg.workers)
