"""Command line of the learning stage (registered by structvpr.cli)."""


def add_trust_run(parser):
    """--trust-run, on every command that reads run files (learning.checkpoint)."""
    parser.add_argument(
        "--trust-run",
        action="store_true",
        help="also read run files (model.pt, best.pt, last.pt) that hold pickled "
        "Python objects, as runs of older versions do: reading them runs any "
        "code they name, so only for runs whose source you trust",
    )


def register(sub):
    p = sub.add_parser(
        "train",
        help="train a descriptor",
        description="Train the compound descriptor (margin loss, randomized hard mining, staged: "
        "each branch alone, then the compound network) on the traversals of a "
        "dataset, split geographically into train / val / test. Writes RUN/model.pt, "
        "checkpoints, RUN/split.json, TensorBoard logs and PNG curves. Under torchrun "
        "(torchrun --nproc_per_node N -m structvpr.cli train ...) the N processes share "
        "every batch (DistributedDataParallel: one GPU each, or gloo on the CPU) and "
        "rank 0 writes the run.",
    )
    p.add_argument("--data", required=True, help="dataset folder (traversals with voxel grids)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument(
        "--config",
        default="cpu-small",
        help="TOML config or a preset name in learning/presets (cpu-small, paper); "
        "default cpu-small",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out (same sampler, optimizer and RNG state)",
    )
    p.add_argument(
        "--device", help="cpu, cuda, cuda:1 ... (default: the config's, auto = cuda if present)"
    )
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads (default: the config's; 1 is fastest on a busy shared CPU)",
    )
    p.add_argument(
        "--precision",
        choices=["auto", "fp32", "bf16"],
        help="auto (the presets' default): bf16 where the CPU or GPU has it natively "
        "(AMX, AVX512_BF16) and it measures faster, else fp32",
    )
    p.add_argument(
        "--init",
        metavar="RUN",
        help="fine-tune: start every stage from that run's weights (e.g. trained on "
        "synthetic traversals, then trained here on real ones)",
    )
    p.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
    add_trust_run(p)
    p.set_defaults(func=_train)

    d = sub.add_parser(
        "describe",
        help="descriptors of every frame of a traversal",
        description="Write RUN/descriptors/<traversal>[.<stage>].npz (timestamps int64, "
        "descriptors float32 N x D) with the model of a trained run.",
    )
    d.add_argument("--run", required=True, help="run folder written by `structvpr train`")
    d.add_argument("traversal", nargs="+", help="traversal folder(s)")
    d.add_argument(
        "--stage",
        choices=["appearance", "structure", "composite"],
        help="a staged run's branch trained alone (default: the final model)",
    )
    d.add_argument("--batch", type=int, default=16, help="frames per forward pass (default 16)")
    d.add_argument("--device", help="cpu, cuda ... (default cuda when available)")
    d.add_argument(
        "--precision",
        choices=["auto", "fp32", "bf16"],
        default="auto",
        help="auto (default): bf16 where the CPU or GPU has it natively (AMX, "
        "AVX512_BF16) and it measures faster, else fp32",
    )
    d.add_argument(
        "--sparse",
        action="store_true",
        help="run the structure branch's first layers on the occupied voxels only (the "
        "same numbers; faster only for grids well under 1 %% occupied)",
    )
    d.add_argument(
        "--compile",
        action="store_true",
        help="torch.compile the branches (tens of seconds once; 2x faster appearance in bf16)",
    )
    d.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
    add_trust_run(d)
    d.set_defaults(func=_describe)


def _train(args):
    from .config import load_config
    from .train import train_main

    config = load_config(
        args.config,
        {"device": args.device, "seed": args.seed, "threads": args.threads, "init_run": args.init},
    )
    if args.precision:  # the flag wins over the config's precision and bf16 keys
        config.precision, config.bf16 = args.precision, None
    if args.models:
        config.data.models = args.models
    train_main(config, args.data, args.out, resume=args.resume, trust_run=args.trust_run)


def _describe(args):
    from .descriptors import describe

    for t in args.traversal:
        describe(
            args.run,
            t,
            stage=args.stage,
            batch=args.batch,
            device=args.device,
            precision=args.precision,
            sparse=args.sparse,
            compile=args.compile,
            models=args.models,
            trust_run=args.trust_run,
        )
