"""`structvpr generate`: traversals of one world under a list of conditions (simworld)."""

import argparse

from core.errors import ConfigError
from simworld.generate import GenerateConfig
from simworld.generate import main as generate_main

from .options import add_ray, add_segment_frames, add_workers, default, shown


def _resolution(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}"
        ) from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(
            f"resolution {text}: width and height must be even and >= 16 (Bayer)"
        )
    return (w, h)


def register(sub):
    p = sub.add_parser(
        "generate",
        help="render traversals of one world under a list of conditions",
        description="Drive the route of a procedural world once per condition and write each "
        "drive as a RobotCar-layout traversal (stereo images, INS/VO poses, tags; GT depth, "
        "transient masks and meta under sim/). Resumable: run the same command again after a "
        "kill. Writes <out>/world.toml and <out>/contact_sheet.png.",
        epilog="Condition presets live in scenes/conditions.toml; compose them with '+', e.g. "
        "winter-snow+night. Repeat a preset to get another traversal of it a week later. "
        "Randomisation specs live in scenes/randomize.",
    )
    _add_what(p)
    _add_drive(p)
    add_workers(
        p, "traversals (or segments) rendered", default(GenerateConfig, "workers"), per_core=False
    )
    add_ray(p, "the traversals (or their segments)", "--out", default(GenerateConfig, "ray"))
    add_segment_frames(
        p,
        GenerateConfig,
        "render",
        "the same files as one process writes",
        default(GenerateConfig, "segment_frames"),
    )
    p.add_argument("--no-depth", action="store_true", help="skip ground-truth depth and masks")
    p.add_argument("--no-contact-sheet", action="store_true", help="skip the contact sheet")
    p.set_defaults(func=_generate)


def _add_what(p):
    """Which world, under which conditions, into which folder."""
    p.add_argument(
        "--world",
        required=True,
        help="world recipe, e.g. scenes/worlds/tiny.toml (or a name: tiny, default)",
    )
    p.add_argument(
        "--conditions",
        default="",
        help="comma-separated condition presets from scenes/conditions.toml, e.g. "
        "summer-sun,night,winter-snow (keys set inline: night+fog=0.4)",
    )
    p.add_argument(
        "--randomize",
        type=int,
        default=default(GenerateConfig, "randomize"),
        metavar="N",
        help="and N traversals with conditions drawn from --randomization (domain "
        "randomisation; the same --seed draws the same conditions)",
    )
    p.add_argument(
        "--randomization",
        default=default(GenerateConfig, "randomization"),
        metavar="SPEC",
        help="what --randomize draws from: a spec in scenes/randomize (default, wide) or a TOML "
        "file (presets, ranges of season, time, sky, weather, camera and structural change)",
    )
    p.add_argument("--out", required=True, help="dataset folder (one world per folder)")


def _add_drive(p):
    """How far, how often and how finely each traversal is recorded."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--frames", type=int, help="frames per traversal, evenly spaced over the distance driven"
    )
    # simworld.generate drives 1 m between frames where neither --frames nor --spacing is given
    g.add_argument("--spacing", type=float, help="metres between frames (default 1.0)")
    p.add_argument("--distance", type=float, help="metres to drive (default: one lap of the route)")
    resolution = default(GenerateConfig, "resolution")
    p.add_argument(
        "--resolution",
        type=_resolution,
        default=resolution,
        help=f"WIDTHxHEIGHT (default {shown(resolution).replace(' ', 'x')} as RobotCar; "
        "320x240 is quick)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=default(GenerateConfig, "seed"),
        help="seed of the drives (lane offset, speed, stops, noise); the world's own seed is "
        "in its recipe (default %(default)s)",
    )


def _generate(args):
    conds = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if not conds and args.randomize <= 0:
        raise ConfigError("--conditions: give at least one condition preset, or --randomize N")
    generate_main(
        GenerateConfig(
            world=args.world,
            conditions=conds,
            randomize=args.randomize,
            randomization=args.randomization,
            out=args.out,
            frames=args.frames,
            spacing=args.spacing,
            distance=args.distance,
            resolution=args.resolution,
            seed=args.seed,
            workers=args.workers,
            ray=args.ray,
            segment_frames=args.segment_frames,
            depth=not args.no_depth,
            contact_sheet=not args.no_contact_sheet,
        )
    )
