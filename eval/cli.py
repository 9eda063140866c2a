"""Command line of the eval stage (registered by structvpr.cli)."""
from structvpr.errors import NotBuiltYet


def register(sub):
    p = sub.add_parser("evaluate", help="the paper's protocol, baselines and report", description="the paper's protocol, baselines and report")
    p.add_argument("--run", required=True, help='run folder')
    p.add_argument("--data", required=True, help='dataset folder')
    p.add_argument("--out", required=True, help='report folder')
    p.set_defaults(func=_not_built)


def _not_built(args):
    raise NotBuiltYet("the eval stage is not implemented yet")
