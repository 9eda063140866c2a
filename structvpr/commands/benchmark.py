"""`structvpr benchmark RECIPE --out DIR`: the whole protocol from one recipe
(structvpr.benchmark); with `--real FOLDER`, a sim2real recipe's study (its sim2real_run)."""

from core.errors import ConfigError

from ..benchmark import main, rebuild_report, recipe_kind, sim2real_run
from .options import add_ray, add_trust_run, add_workers


def register(sub):
    p = sub.add_parser(
        "benchmark",
        help="the synthetic benchmark: the whole protocol from one recipe",
        description="generate -> reconstruct -> voxelize -> train every run with every seed "
        "-> evaluate -> DIR/report/report.md, from a recipe in "
        "scenes/benchmarks (cpu: sized for 90 minutes on 2 idle cores; tiny: minutes; "
        "paper: a GPU job). A sim2real recipe (sim2real, sim2real-large) is the sim-to-real "
        "study instead: descriptors trained on generated data only, scored with their random "
        "initialisation and the image baselines on the real image sets of --real FOLDER. "
        "Resumable: run it again after a kill.",
    )
    p.add_argument(
        "recipe",
        help="a recipe name in scenes/benchmarks (tiny, cpu, paper, sim2real) or a TOML path",
    )
    p.add_argument("--out", required=True, help="benchmark folder")
    p.add_argument(
        "--real",
        metavar="FOLDER",
        help="a sim2real recipe's real image sets: FOLDER's subfolders in the VPR-Bench layout "
        "(query/, ref/, ground_truth_new.npy); required for that kind, refused for the others",
    )
    add_workers(p, "jobs of every stage", None, shown_default="the recipe's")
    add_ray(
        p,
        "the traversals of generate / reconstruct / voxelize, the training runs and the "
        "descriptors of evaluate",
        "the folder",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite DIR/report from the stored metrics of every world and seed, running no "
        "stage (a finished folder's report with this version's statistics)",
    )
    add_trust_run(p)
    p.set_defaults(func=_benchmark)


def _benchmark(args):
    overrides = {"workers": args.workers, "ray": args.ray}
    kind = recipe_kind(args.recipe)
    if kind == "sim2real":
        if not args.real:
            raise ConfigError(
                f"{args.recipe}: a sim2real recipe needs --real FOLDER (a folder of VPR-Bench "
                "image sets)"
            )
        if args.report_only:
            sim2real_run.rebuild_report(args.recipe, args.out, args.real, overrides=overrides)
        else:
            sim2real_run.main(
                args.recipe, args.out, args.real, overrides=overrides, trust_run=args.trust_run
            )
        return 0
    if args.real:
        raise ConfigError(
            f'--real FOLDER is for a sim2real recipe (kind = "sim2real"); {args.recipe} is a '
            f"{kind} recipe"
        )
    if args.report_only:
        rebuild_report(args.recipe, args.out, overrides=overrides)
    else:
        main(args.recipe, args.out, overrides=overrides, trust_run=args.trust_run)
    return 0  # main returns the report's path, which sys.exit would print and exit 1 on
