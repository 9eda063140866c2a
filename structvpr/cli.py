"""`structvpr <command>`: one thin layer over each stage's `main`.

Each stage registers its own subcommands (`<stage>/cli.py: register(subparsers)`), so that
the command line of a stage sits beside its code and this file only dispatches.
"""

import argparse
import importlib
import os
import sys
from importlib.metadata import version

# OpenMP threads waiting for work spin by default; on a CPU shared with other jobs (two cores,
# several processes) they steal the time of the threads doing the work: training ran 1.5-2.5x
# slower (BENCHMARKS.md). Set before torch loads OpenMP; a value the user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from core import log
from core.errors import NotBuiltYet, StructVPRError, WriteError, one_line_warnings

# In pipeline order; each module has register(subparsers).
STAGE_CLIS = [
    "structvpr.info",
    "simworld.cli",
    "recon.cli",
    "learning.cli",
    "eval.cli",
    "structvpr.demo",
    "structvpr.benchmark",
]


def build_parser():
    parser = argparse.ArgumentParser(
        prog="structvpr",
        description="Appearance-change datasets on demand and place-recognition descriptors "
        "with structural cues. Pipeline: generate -> reconstruct -> voxelize -> "
        "train -> evaluate; `demo` runs all of them on the embedded tiny world.",
    )
    parser.add_argument("--version", action="version", version=f"structvpr {version('structvpr')}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name in STAGE_CLIS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    log.configure(quiet=getattr(args, "quiet", False))
    try:
        with one_line_warnings():
            return args.func(args) or 0
    except NotBuiltYet as e:
        print(f"structvpr {args.command}: not built yet: {e}", file=sys.stderr)
        return 3
    except WriteError as e:
        again = (
            "run it again with --resume to continue"
            if args.command == "train"
            else "run it again to resume"
        )
        print(f"structvpr {args.command}: error: {e}; once there is room, {again}", file=sys.stderr)
        return 1
    except OSError as e:  # the system refused something outside core.files (a library's own file)
        print(f"structvpr {args.command}: error: {e}", file=sys.stderr)
        return 1
    except StructVPRError as e:
        print(f"structvpr {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"structvpr {args.command}: interrupted; run it again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
