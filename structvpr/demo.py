"""`structvpr demo`: the whole pipeline on the embedded tiny world, small enough for a laptop."""
from structvpr.errors import NotBuiltYet


def register(sub):
    p = sub.add_parser("demo", help="run the whole pipeline on the embedded tiny world",
                       description="generate -> reconstruct -> voxelize -> train -> evaluate "
                                   "on scenes/worlds/tiny.toml")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.set_defaults(func=main_cli)


def main_cli(args):
    raise NotBuiltYet("the demo needs every stage; see the README for what works now")
