"""`structvpr evaluate` and `export-set`: the eval stage."""

from core.config import load
from eval.config import PRESETS, EvalConfig, load_config
from eval.export_set import FORMATS, PARTS, ExportSetConfig
from eval.export_set import main as export_set_main

from .options import (
    add_config,
    add_models,
    add_precision,
    add_quiet,
    add_ray,
    add_source,
    add_trust_run,
    add_workers,
    choices,
    default,
    shown,
)


def register(sub):
    _register_evaluate(sub)
    _register_export_set(sub)


def _register_evaluate(sub):
    p = sub.add_parser(
        "evaluate",
        help="the paper's protocol, baselines and report",
        description="Evaluate descriptors as in the paper (Sec. IV-V): every unique pair of test "
        "traversals (query x database), exhaustive-matching mAP and Recall@N for every "
        "run (and the appearance / structure stages of staged runs) and the baselines "
        "NetVLAD, DenseVLAD, SeqSLAM and Multi-Process Fusion; grid-kind and dimension "
        "studies, timings. Writes REPORT/report.md, metrics.json and figures/. With "
        "--images DATASET instead of --data: an image set in the VPR-Bench layout "
        "(query/, ref/, ground_truth_new.npy): the appearance descriptor of each run "
        "and the image baselines, Recall@1/5/10, VPR-Bench's AP, PR curves, encoding "
        "times. --study sim-to-real compares runs given by role (ROLE=RUN).",
    )
    _add_inputs(p)
    _add_protocol(p)
    _add_images(p)
    add_workers(
        p,
        "traversals whose descriptors are computed",
        None,
        shown_default=default(EvalConfig, "workers"),
    )
    add_ray(p, "the missing descriptors", "the runs and the data")
    add_trust_run(p)
    p.set_defaults(func=_evaluate)


def _add_inputs(p):
    """What is evaluated (runs), on what (a dataset or an image set), and where to."""
    p.add_argument(
        "--run",
        action="append",
        default=[],
        metavar="[ROLE=]RUN",
        help="run folder (from `structvpr train`), or a folder of runs; repeat to "
        "compare several (e.g. the four fusions); none: baselines only. For "
        "--study: ROLE=RUN with ROLE sim, other-mix, real or mixed (repeat a role "
        "for several seeds)",
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--data", help="dataset folder (traversals of one world)")
    where.add_argument(
        "--images",
        metavar="DATASET",
        help="an image set in the VPR-Bench layout: DATASET/query/*, DATASET/ref/* "
        "(jpg or png, name order = index order), DATASET/ground_truth_new.npy",
    )
    p.add_argument("--out", required=True, metavar="REPORT", help="report folder")
    add_models(p)


def _add_protocol(p):
    """The settings of the protocol: config, baselines, part, pairs, precision, study."""
    presets = ", ".join(sorted(q.stem for q in PRESETS.glob("*.toml")))
    add_config(
        p,
        EvalConfig,
        " (baseline parameters in [netvlad], [densevlad], [seqslam], [mpf] tables), or a "
        f"preset name: {presets} (default: the paper's settings)",
    )
    p.add_argument(
        "--baselines",
        help=f"comma-separated subset of {','.join(default(EvalConfig, 'baselines'))}, or "
        "'none' (default: all)",
    )
    p.add_argument("--part", help=f"split part to evaluate (default {default(EvalConfig, 'part')})")
    p.add_argument("--max-pairs", type=int, help="evaluate only the first N pairs (0 = all)")
    add_precision(p, default(EvalConfig, "precision"), who="our networks and the CNN baselines: ")
    p.add_argument(
        "--study",
        choices=["sim-to-real"],
        help="sim-to-real: runs by role (sim, other-mix, real, mixed; sim runs also at "
        "their initial random weights) against each other and the baselines, "
        "differences marked where they exceed the spread over seeds",
    )


def _add_images(p):
    """What only --images reads: the fitting images and whether the sets are sequences."""
    p.add_argument(
        "--fit",
        metavar="FOLDER",
        help="--images: what NetVLAD and DenseVLAD are fitted on: a VPR-Bench set (its "
        "ref/ images) or a dataset of traversals (with poses: NetVLAD trains on "
        "them); default: the evaluated set's own reference images, unsupervised",
    )
    p.add_argument(
        "--sequence",
        choices=["auto", "yes", "no"],
        help="--images: are the query and reference sets sequences (SeqSLAM and "
        "Multi-Process Fusion run only then)? auto: the set's sequence.json, else the table "
        "of known VPR-Bench sets, else a test of the images' order (default "
        f"{default(EvalConfig, 'sequence')})",
    )


def _evaluate(args):
    from eval.evaluate import evaluate_main  # here: `structvpr --help` does not load faiss

    baselines = None
    if args.baselines is not None:
        baselines = [] if args.baselines == "none" else [b for b in args.baselines.split(",") if b]
    config = load_config(
        args.config,
        {
            "runs": args.run or None,
            "data": args.data,
            "out": args.out,
            "models": args.models,
            "images": args.images,
            "study": args.study,
            "fit": args.fit,
            "sequence": args.sequence,
            "baselines": baselines,
            "part": args.part,
            "max_pairs": args.max_pairs,
            "precision": args.precision,
            "workers": args.workers,
            "ray": args.ray,
        },
    )
    evaluate_main(config, trust_run=args.trust_run)
    print(f"report: {args.out}/report.md")


def _register_export_set(sub):
    p = sub.add_parser(
        "export-set",
        help="a query x database pair of traversals as other VPR tools' test sets",
        description="Writes a pair of a dataset's traversals (query x database; 'all' for every "
        "pair, each in its own folder DIR/QUERY__DATABASE/) as the test set of another tool, "
        "with the ground truth from the poses: positives are the database frames within "
        "--positive metres (horizontally, UTM northing and easting). vprbench: query/, ref/, "
        "ground_truth_new.npy (`structvpr evaluate --images`, VPR-Bench); vpr-methods: "
        "queries/ and database/ named @UTM_east@UTM_north@...@.jpg (VPR-methods-"
        "evaluation); hloc: images, queries_with_intrinsics.txt, pairs-query-gt.txt and a "
        "COLMAP model of the database images at their poses; pointnetvlad: submaps of the "
        "reconstruction (4096 points, ground removed, in [-1, 1]) as .bin with "
        "pointcloud_locations CSVs and the evaluation pickles (PointNetVLAD, MinkLoc3D).",
    )
    p.add_argument("data", help="dataset folder (traversals of one world)")
    p.add_argument(
        "--format", choices=FORMATS, help=choices(FORMATS, default(ExportSetConfig, "format"))
    )
    p.add_argument(
        "--query",
        required=True,
        help="query traversal: its folder name or its condition (e.g. night), or all",
    )
    p.add_argument("--database", required=True, help="database traversal, likewise, or all")
    p.add_argument(
        "--part",
        choices=PARTS,
        help="split part (the dataset's split.toml, else the default split): "
        + choices(
            dict.fromkeys(PARTS, "") | {"all": "every frame"}, default(ExportSetConfig, "part")
        ),
    )
    p.add_argument(
        "--positive",
        type=float,
        metavar="METRES",
        help=f"positive radius (default {shown(default(ExportSetConfig, 'positive_m'))})",
    )
    _add_images_of_set(p)
    _add_submaps_of_set(p)
    add_models(p)
    add_config(p, ExportSetConfig)
    p.add_argument("--out", required=True, metavar="DIR", help="the export's folder")
    add_quiet(p)
    p.set_defaults(func=_export_set)


def _add_images_of_set(p):
    """How the images of an exported set are cut and sized."""
    p.add_argument(
        "--size",
        type=int,
        nargs=2,
        metavar=("W", "H"),
        help="images resized to W x H after the crop (default: as recorded)",
    )
    p.add_argument(
        "--crop",
        metavar="ROWS|none|CONFIG",
        help="hood rows cut off the bottom of the images: a number, none, or a training "
        "preset, TOML file or run folder whose data.crop_bottom is taken (paper: 160; "
        f"default {default(ExportSetConfig, 'crop')})",
    )


def _add_submaps_of_set(p):
    """The submaps of a pointnetvlad export."""
    add_source(p, ExportSetConfig, "pointnetvlad: what is cut into submaps")
    p.add_argument(
        "--spacing",
        type=float,
        metavar="METRES",
        help="pointnetvlad: travel between submaps (default "
        f"{shown(default(ExportSetConfig, 'spacing_m'))}, as its test sets)",
    )
    p.add_argument(
        "--points",
        type=int,
        help=f"pointnetvlad: points per submap (default {default(ExportSetConfig, 'points')})",
    )
    p.add_argument(
        "--seed", type=int, help="pointnetvlad: seed of the ground fit and the downsampling"
    )


def _export_set(args):
    config = load(
        ExportSetConfig,
        args.config,
        dict(
            data=args.data,
            format=args.format,
            query=args.query,
            database=args.database,
            part=args.part,
            positive_m=args.positive,
            size=args.size,
            crop=args.crop,
            source=args.source,
            spacing_m=args.spacing,
            points=args.points,
            seed=args.seed,
            models=args.models,
            out=args.out,
            quiet=args.quiet,
        ),
    )
    for folder in export_set_main(config):
        print(folder)
