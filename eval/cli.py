"""Command line of the eval stage (registered by structvpr.cli)."""


def register(sub):
    p = sub.add_parser(
        "evaluate", help="the paper's protocol, baselines and report",
        description="Evaluate descriptors as in the paper (Sec. IV-V): every unique pair of test "
                    "traversals (query x database), exhaustive-matching mAP and Recall@N for every "
                    "run (and the appearance / structure stages of staged runs) and the baselines "
                    "NetVLAD, DenseVLAD, SeqSLAM and Multi-Process Fusion; grid-kind and dimension "
                    "studies, timings. Writes REPORT/report.md, metrics.json and figures/. With "
                    "--images DATASET instead of --data: an image set in the VPR-Bench layout "
                    "(query/, ref/, ground_truth_new.npy): the appearance descriptor of each run "
                    "and the image baselines, Recall@1/5/10, VPR-Bench's AP, PR curves, encoding "
                    "times. --study sim-to-real compares runs given by role (ROLE=RUN).")
    p.add_argument("--run", action="append", default=[], metavar="[ROLE=]RUN",
                   help="run folder (from `structvpr train`), or a folder of runs; repeat to "
                        "compare several (e.g. the four fusions); none: baselines only. For "
                        "--study: ROLE=RUN with ROLE sim, other-mix, real or mixed (repeat a role "
                        "for several seeds)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--data", help="dataset folder (traversals of one world)")
    where.add_argument("--images", metavar="DATASET",
                       help="an image set in the VPR-Bench layout: DATASET/query/*, DATASET/ref/* "
                            "(jpg or png, name order = index order), DATASET/ground_truth_new.npy")
    p.add_argument("--out", required=True, metavar="REPORT", help="report folder")
    p.add_argument("--config", help="TOML file with EvalConfig keys (baseline parameters in "
                                    "[netvlad], [densevlad], [seqslam], [mpf] tables), or a preset "
                                    "name: cpu-small (default: the paper's settings)")
    p.add_argument("--baselines", help="comma-separated subset of netvlad,densevlad,seqslam,mpf, "
                                       "or 'none' (default: all)")
    p.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
    p.add_argument("--part", help="split part to evaluate (default test)")
    p.add_argument("--max-pairs", type=int, help="evaluate only the first N pairs (0 = all)")
    p.add_argument("--precision", choices=["auto", "fp32", "bf16"],
                   help="our networks and the CNN baselines: auto (default) = bf16 where the CPU "
                        "or GPU has it natively (AMX, AVX512_BF16) and it measures faster, else fp32")
    p.add_argument("--study", choices=["sim-to-real"],
                   help="sim-to-real: runs by role (sim, other-mix, real, mixed; sim runs also at "
                        "their initial random weights) against each other and the baselines, "
                        "differences marked where they exceed the spread over seeds")
    p.add_argument("--fit", metavar="FOLDER",
                   help="--images: what NetVLAD and DenseVLAD are fitted on: a VPR-Bench set (its "
                        "ref/ images) or a dataset of traversals (with poses: NetVLAD trains on "
                        "them); default: the evaluated set's own reference images, unsupervised")
    p.add_argument("--sequence", choices=["auto", "yes", "no"],
                   help="--images: are the query and reference sets sequences (SeqSLAM and "
                        "Multi-Process Fusion run only then)? auto (default): the set's "
                        "sequence.json, else the table of known VPR-Bench sets, else a test of "
                        "the images' order")
    p.add_argument("--workers", type=int,
                   help="traversals whose descriptors are computed at once, each in its own process "
                        "(default 1; 0: one per core)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="compute missing descriptors as tasks on the Ray cluster at ADDRESS (HOST:PORT "
                        "of `ray start --head`), or auto: a local cluster of --workers CPUs; run and "
                        "data on a path every node sees. Needs: pip install 'structvpr[distributed]'")
    p.set_defaults(func=main_cli)


def main_cli(args):
    from .protocol import evaluate_main, load_config
    baselines = None
    if args.baselines is not None:
        baselines = [] if args.baselines == "none" else [b for b in args.baselines.split(",") if b]
    config = load_config(args.config, {"runs": args.run or None, "data": args.data, "out": args.out,
                                       "models": args.models, "images": args.images,
                                       "study": args.study, "fit": args.fit, "sequence": args.sequence,
                                       "baselines": baselines, "part": args.part,
                                       "max_pairs": args.max_pairs, "precision": args.precision,
                                       "workers": args.workers, "ray": args.ray})
    evaluate_main(config)
    print(f"report: {args.out}/report.md")
