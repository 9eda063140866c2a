"""`structvpr train` and `describe`: the learning stage."""

from learning.config import TrainConfig, load_config
from learning.descriptors import STAGES, describe
from learning.train import train_main

from .options import add_device, add_models, add_precision, add_trust_run, default


def register(sub):
    _register_train(sub)
    _register_describe(sub)


def _register_train(sub):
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
        "default %(default)s",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out (same sampler, optimizer and RNG state)",
    )
    add_device(p, f"the config's; {default(TrainConfig, 'device')} = cuda if present")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads (default: the config's; 1 is fastest on a busy shared CPU)",
    )
    add_precision(p, f"the config's; the presets' {default(TrainConfig, 'precision')}")
    p.add_argument(
        "--init",
        metavar="RUN",
        help="fine-tune: start every stage from that run's weights (e.g. trained on "
        "synthetic traversals, then trained here on real ones)",
    )
    add_models(p)
    add_trust_run(p)
    p.set_defaults(func=_train)


def _register_describe(sub):
    p = sub.add_parser(
        "describe",
        help="descriptors of every frame of a traversal",
        description="Write RUN/descriptors/<traversal>[.<stage>].npz (timestamps int64, "
        "descriptors float32 N x D) with the model of a trained run.",
    )
    p.add_argument("--run", required=True, help="run folder written by `structvpr train`")
    p.add_argument("traversal", nargs="+", help="traversal folder(s)")
    p.add_argument(
        "--stage",
        choices=STAGES,
        help="a staged run's branch trained alone (default: the final model)",
    )
    p.add_argument(
        "--batch",
        type=int,
        default=default(describe, "batch"),
        help="frames per forward pass (default %(default)s)",
    )
    add_device(p, "cuda when available")
    add_precision(p, default(describe, "precision"), default(describe, "precision"))
    p.add_argument(
        "--sparse",
        action="store_true",
        help="run the structure branch's first layers on the occupied voxels only (the "
        "same numbers; faster only for grids well under 1 %% occupied)",
    )
    p.add_argument(
        "--compile",
        action="store_true",
        help="torch.compile the branches (tens of seconds once; 2x faster appearance in bf16)",
    )
    add_models(p)
    add_trust_run(p)
    p.set_defaults(func=_describe)


def _train(args):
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
