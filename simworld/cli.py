"""Command line of the simworld stage (registered by structvpr.cli)."""
from structvpr.errors import NotBuiltYet


def register(sub):
    p = sub.add_parser("generate", help="render traversals of one world under a list of conditions", description="render traversals of one world under a list of conditions")
    p.add_argument("--world", required=True, help='world recipe, e.g. scenes/worlds/tiny.toml')
    p.add_argument("--conditions", required=True, help='comma-separated condition presets from scenes/conditions.toml')
    p.add_argument("--out", required=True, help='dataset folder')
    p.set_defaults(func=_not_built)


def _not_built(args):
    raise NotBuiltYet("the simworld stage is not implemented yet")
