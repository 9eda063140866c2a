"""`structvpr info TRAVERSAL`: read a traversal (synthetic or real RobotCar) and summarise it;
a quick check that a download or a generated drive is complete and readable."""

import numpy as np

from core import frames
from simworld.traversal import Traversal

from .options import add_models, default


def register(sub):
    p = sub.add_parser(
        "info",
        help="check and summarise a traversal folder",
        description="Reads a traversal through the same reader every stage uses "
        "and prints frames, duration, route length, cameras and tags.",
    )
    p.add_argument("traversal", help="traversal folder (RobotCar layout)")
    add_models(p)
    p.add_argument("--extrinsics", help="the RobotCar SDK's extrinsics/ folder")
    p.add_argument(
        "--poses",
        default=default(summarise, "pose_source"),
        choices=["ins", "rtk", "vo"],
        help="pose source (default %(default)s)",
    )
    p.add_argument("--check-images", action="store_true", help="decode every image as well")
    p.set_defaults(func=_info)


def summarise(path, models=None, extrinsics=None, pose_source="ins", check_images=False):
    """{name, frames, duration_s, length_m, image_size, ...} of the traversal at `path`, each
    image decoded as well where `check_images`."""
    t = Traversal.open(path, models, extrinsics=extrinsics, pose_source=pose_source)
    if check_images:
        for i in range(len(t)):
            for camera in ("left", "right"):
                t.image(i, camera)
    steps = np.linalg.norm(np.diff(t.poses[:, :3, 3], axis=0), axis=1)
    return {
        "name": t.name,
        "frames": len(t),
        "duration_s": float(t.timestamps[-1] - t.timestamps[0]) / frames.US_PER_S,
        "length_m": float(steps.sum()),
        "image_size": t.image_size,
        "fx": float(t.intrinsics()[0, 0]),
        "baseline_m": t.baseline,
        "tags": t.tags,
        "simulated": t.has_sim,
        "origin_utm": t.origin.tolist(),
    }


def _info(args):
    summary = summarise(args.traversal, args.models, args.extrinsics, args.poses, args.check_images)
    for key, value in summary.items():
        print(f"{key:>12}: {value}")
