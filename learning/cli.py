"""Command line of the learning stage (registered by structvpr.cli)."""
from structvpr.errors import NotBuiltYet


def register(sub):
    p = sub.add_parser("train", help="train a descriptor", description="train a descriptor")
    p.add_argument("--data", required=True, help='dataset folder')
    p.add_argument("--out", required=True, help='run folder')
    p.set_defaults(func=_not_built)


def _not_built(args):
    raise NotBuiltYet("the learning stage is not implemented yet")
