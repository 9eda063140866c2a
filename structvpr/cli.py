"""`structvpr <command>`: one thin layer over each stage's `main`.

Each module of structvpr/commands registers its own subcommands (`register(subparsers)`); this
file puts them together, dispatches, and turns errors into one line and an exit status.
"""

import argparse
import os
import sys
from importlib.metadata import version

# OpenMP threads waiting for work spin by default; on a CPU shared with other jobs (two cores,
# several processes) they steal the time of the threads doing the work: training ran 1.5-2.5x
# slower (BENCHMARKS.md). Set before torch loads OpenMP; a value the user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from core import log
from core.errors import StructVPRError, WriteError, one_line_warnings

from .commands import benchmark, demo, evaluate, generate, info, learning, recon

COMMANDS = [info, generate, recon, learning, evaluate, demo, benchmark]  # in pipeline order


def build_parser():
    parser = argparse.ArgumentParser(
        prog="structvpr",
        description="Appearance-change datasets on demand and place-recognition descriptors "
        "with structural cues. Pipeline: generate -> reconstruct -> voxelize -> "
        "train -> evaluate; `demo` runs all of them on the embedded tiny world.",
    )
    parser.add_argument("--version", action="version", version=f"structvpr {version('structvpr')}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    log.configure(quiet=getattr(args, "quiet", False))
    try:
        with one_line_warnings():
            return args.func(args) or 0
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
