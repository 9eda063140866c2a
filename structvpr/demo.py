"""`structvpr demo`: the whole pipeline on the embedded tiny world, small enough for a laptop.

generate (simworld) -> reconstruct + voxelize every traversal (recon) -> train (learning) ->
evaluate (eval). Each step is the stage's own `main`, so the demo resumes where it stopped:
run it again after an interruption and finished work is kept.
"""

import dataclasses
import sys
import time
from pathlib import Path

from core import config as _config
from core.config import SEED_MAX, WORKERS_MAX, choice, range_of, ranged, within
from learning.cli import add_trust_run
from recon.reconstruct import BACKENDS
from recon.voxelize import KEYFRAMES_RANGE, KINDS, SHAPE_RANGE
from simworld.generate import GenerateConfig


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
    # metres driven, of the 440 m loop (the whole lap: 80 % more rendering, reconstruction and evaluation)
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


def register(sub):
    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on the embedded tiny world",
        description="generate -> reconstruct -> voxelize -> train -> evaluate on "
        "scenes/worlds/tiny.toml, with settings small enough for 2 CPU "
        "cores (under 10 minutes, AVX2 or AMX). Run it again to resume.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument(
        "--config",
        help="TOML file with DemoConfig keys (world, conditions, spacing, "
        "distance, resolution, workers, backend, grid, train, ...)",
    )
    add_trust_run(p)
    p.set_defaults(func=main_cli)


def main(config=None, log=None, trust_run=False):
    """Runs the demo; returns the path of the report. trust_run=True also reads a run of an
    older structvpr in the folder (learning.checkpoint)."""
    from core.parallel import cores, run_jobs
    from eval import evaluate_main
    from eval.protocol import load_config as load_eval_config
    from learning import train_main
    from learning.config import load_config as load_train_config
    from recon import ReconstructConfig, VoxelizeConfig, reconstruct_main, voxelize_all
    from simworld import generate
    from simworld.traversal import open_dataset

    cfg = config if isinstance(config, DemoConfig) else _config.load(DemoConfig, config)
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    out = Path(cfg.out)
    data, run, report = out / "data", out / "run", out / "report"
    # loaded first: a bad key of theirs fails now, not after generating and reconstructing
    train_cfg = load_train_config(cfg.train_preset, cfg.train)
    eval_cfg = load_eval_config(
        cfg.eval_preset, {"runs": [str(run)], "data": str(data), "out": str(report)}
    )
    times = {}

    def step(name, fn):
        log(f"demo: --- {name} ---")
        t0 = time.perf_counter()
        result = fn()
        times[name] = time.perf_counter() - t0
        return result

    step(
        "generate",
        lambda: generate.main(
            generate.GenerateConfig(
                world=cfg.world,
                conditions=list(cfg.conditions),
                out=str(data),
                spacing=cfg.spacing,
                distance=cfg.distance,
                resolution=tuple(cfg.resolution),
                seed=cfg.seed,
                workers=cfg.workers or cores(),
            )
        ),
    )
    traversals = open_dataset(data)

    def reconstruct_and_voxelize():  # every traversal at once, one per worker process
        names = [t.name for t in traversals]
        run_jobs(
            reconstruct_main,
            [ReconstructConfig(traversal=str(t.path), backend=cfg.backend) for t in traversals],
            workers=cfg.workers,
            labels=names,
        )
        voxelize_all(
            [
                VoxelizeConfig(
                    traversal=str(t.path),
                    kind=cfg.grid,
                    source=cfg.backend,
                    shape=tuple(cfg.grid_shape),
                    keyframes=cfg.keyframes,
                )
                for t in traversals
            ],
            workers=cfg.workers,
            labels=names,
        )

    step("reconstruct + voxelize", reconstruct_and_voxelize)

    if not (run / "model.pt").exists():  # resume=True continues a cut run, or starts one
        step(
            "train",
            lambda: train_main(train_cfg, data, run, resume=True, log=log, trust_run=trust_run),
        )

    step("evaluate", lambda: evaluate_main(eval_cfg, log=log, trust_run=trust_run))
    log("demo: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()))
    log(f"demo: dataset {data}, model {run}, report {report / 'report.md'}")
    return report / "report.md"


def main_cli(args):
    main(_config.load(DemoConfig, args.config, {"out": args.out}), trust_run=args.trust_run)
