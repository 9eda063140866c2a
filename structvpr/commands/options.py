"""The options several commands share, each defined once, and the defaults their help shows.

A default in a help text is read from where it applies (`default`: a config dataclass's field or
a function's parameter), never typed beside it, so that the help follows the code.
"""

import dataclasses
import inspect

from learning.precision import PRECISIONS


def default(owner, name):
    """The default of field `name` of dataclass `owner`, or of parameter `name` of function
    `owner`."""
    if dataclasses.is_dataclass(owner):
        f = next(f for f in dataclasses.fields(owner) if f.name == name)
        return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    return inspect.signature(owner).parameters[name].default


def shown(value):
    """A value as a help text writes it: 40 for 40.0, a tuple as its numbers between spaces."""
    if isinstance(value, (tuple, list)):
        return " ".join(map(shown, value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def choices(described, default_choice):
    """'a (default): what a is | b: what b is | c': the choices of an option, the default marked.
    `described`: {choice: what it is ("": nothing to say)}, or the choices alone."""
    if not isinstance(described, dict):
        described = dict.fromkeys(described, "")
    return " | ".join(
        name + (" (default)" if name == default_choice else "") + (f": {text}" if text else "")
        for name, text in described.items()
    )


def add_config(parser, what, more=""):
    """--config: a TOML file with the keys of `what` (a config dataclass)."""
    parser.add_argument("--config", help=f"TOML file with {what.__name__} keys{more}")


def add_models(parser):
    """--models, on every command that reads traversals (real RobotCar ones need the SDK's)."""
    parser.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")


def add_quiet(parser):
    """--quiet: None when not given, so that a --config file's `quiet` key stands."""
    parser.add_argument("--quiet", action="store_true", default=None, help="no progress messages")


def add_trust_run(parser):
    """--trust-run, on every command that reads run files (learning.checkpoint)."""
    parser.add_argument(
        "--trust-run",
        action="store_true",
        help="also read run files (model.pt, best.pt, last.pt) that hold pickled "
        "Python objects, as runs of older versions do: reading them runs any "
        "code they name, so only for runs whose source you trust",
    )


def add_workers(parser, jobs, default_workers, shown_default=None, per_core=True, note=""):
    """--workers: how many `jobs` run at once, each in its own process (core.parallel); 0 is one
    per core where `per_core`. `shown_default`: the default as the help says it, where the
    option's own default (None) leaves it to a config or recipe."""
    text = shown(default_workers if shown_default is None else shown_default)
    if per_core:
        text = "one per core" if text == "0" else f"{text}; 0: one per core"
    text += f"; {note}" if note else ""
    parser.add_argument(
        "--workers",
        type=int,
        default=default_workers,
        help=f"{jobs} at once, each in its own process (default: {text})",
    )


def add_ray(parser, jobs, where, default_address=None):
    """--ray: `jobs` as tasks on a Ray cluster (core.parallel); `where`: the files every node
    must see."""
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=default_address,
        help=f"run {jobs} as tasks on the Ray cluster at ADDRESS (HOST:PORT of `ray start "
        f"--head`), or auto: a local cluster of --workers CPUs; {where} must be on a path every "
        "node sees. Needs the extra: pip install 'structvpr[distributed]'",
    )


def add_device(parser, shown_default):
    """--device: where the networks run."""
    parser.add_argument("--device", help=f"cpu, cuda, cuda:1 ... (default: {shown_default})")


def add_precision(parser, shown_default, default_precision=None, who=""):
    """--precision of the networks (learning.precision); `who`: what runs in it, where not only
    ours."""
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=default_precision,
        help=f"{who}auto: bf16 where the CPU or GPU has it natively (AMX, AVX512_BF16) and it "
        f"measures faster, else fp32 (default: {shown_default})",
    )


def add_source(parser, config, what):
    """--source: the reconstruction (a backend's) that `what`, or the simulator's structure."""
    parser.add_argument(
        "--source",
        help=f"{what}: a reconstruction backend (default {default(config, 'source')}), or gt "
        "for the simulator's ground-truth structure",
    )


def add_segment_frames(parser, config, verb, joined, default_frames=None):
    """--segment-frames: a long traversal in segments, each a job; `joined`: what they make."""
    parser.add_argument(
        "--segment-frames",
        type=int,
        default=default_frames,
        metavar="N",
        help=f"{verb} a traversal longer than N frames in segments of N frames, each a job (a "
        f"task on Ray), joined into {joined}; 0: whole traversals (default "
        f"{default(config, 'segment_frames')})",
    )
