"""`structvpr demo`: the whole pipeline on the embedded tiny world (structvpr.demo)."""

from core import config as _config

from ..demo import DemoConfig, main
from .options import add_config, add_trust_run, default


def register(sub):
    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on the embedded tiny world",
        description="generate -> reconstruct -> voxelize -> train -> evaluate on "
        "scenes/worlds/tiny.toml, with settings small enough for 2 CPU "
        "cores (under 10 minutes, AVX2 or AMX). Run it again to resume.",
    )
    p.add_argument(
        "--out", default=default(DemoConfig, "out"), help="output folder (default %(default)s)"
    )
    add_config(
        p,
        DemoConfig,
        " (world, conditions, spacing, distance, resolution, workers, backend, grid, train, ...)",
    )
    add_trust_run(p)
    p.set_defaults(func=_demo)


def _demo(args):
    main(_config.load(DemoConfig, args.config, {"out": args.out}), trust_run=args.trust_run)
