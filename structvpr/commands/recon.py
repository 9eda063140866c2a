"""`structvpr reconstruct`, `voxelize` and `export`: the recon stage on traversals."""

import dataclasses
from pathlib import Path

from core.config import load
from core.errors import DataError
from core.parallel import run_jobs
from core.voxels import KINDS
from recon.export import FORMATS, ExportConfig
from recon.export import main as export_main
from recon.reconstruct import BACKENDS, ReconstructConfig
from recon.reconstruct import main as reconstruct_main
from recon.submaps import VoxelizeConfig
from recon.voxelize_jobs import voxelize_all

from .options import (
    add_config,
    add_models,
    add_quiet,
    add_ray,
    add_segment_frames,
    add_source,
    add_workers,
    choices,
    default,
    shown,
)

BACKEND_TEXT = {
    "stereo-dso": "native semi-dense stereo VO",
    "colmap-known": "SIFT + triangulation with the traversal's poses",
    "colmap-sfm": "incremental mapping, Sim(3)-aligned",
    "dso-external": "an installed stereo DSO binary",
    "colmap-import": "an existing COLMAP model of the left images, --model",
}
GRID_TEXT = {"bo": "binary occupancy", "so": "soft occupancy (trilinear)", "ptc": "point count"}


def register(sub):
    _register_reconstruct(sub)
    _register_voxelize(sub)
    _register_export(sub)


def _add_traversals(p):
    p.add_argument(
        "traversal", nargs="+", help="traversal folder(s), or a dataset folder of traversals"
    )


def _add_submap(p, config, prefix=""):
    """--keyframes and --box: the points of the last N keyframes in a box at the camera."""
    p.add_argument(
        "--keyframes",
        type=int,
        help=f"{prefix}keyframes per submap (default {default(config, 'keyframes')})",
    )
    p.add_argument(
        "--box",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help=f"{prefix}box of a submap in metres, forward x right x down (default "
        f"{shown(default(config, 'box'))})",
    )


def _register_reconstruct(sub):
    p = sub.add_parser(
        "reconstruct",
        help="point cloud and poses of traversals",
        description="Point cloud and poses of each traversal, written to "
        "TRAVERSAL/recon/BACKEND/ (points.npz, poses.npz, report.json with "
        "accuracy against the simulator's ground truth). A finished run is "
        "kept; an interrupted one resumes. Several traversals run in "
        "parallel processes (--workers) or on a Ray cluster (--ray).",
    )
    _add_traversals(p)
    add_workers(p, "traversals reconstructed", 0, note="the threads are shared out among them")
    add_ray(p, "the traversals", "they")
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        help=choices(BACKEND_TEXT, default(ReconstructConfig, "backend")),
    )
    add_config(p, ReconstructConfig, " ([stereo_dso], [colmap] tables)")
    p.add_argument("--frames", type=int, help="use only the first N frames")
    add_models(p)
    p.add_argument("--dso-binary", help="dso-external: the executable (default $DSO_BINARY)")
    p.add_argument(
        "--model",
        help="colmap-import: folder of a COLMAP model (cameras, images, points3D "
        ".bin or .txt) whose images are named <timestamp>.png as in stereo/left "
        "or <frame>.png; brought into the traversal's frame by a Sim(3) (--overwrite after "
        "changing the model)",
    )
    p.add_argument(
        "--overwrite", action="store_true", default=None, help="redo a finished reconstruction"
    )
    add_quiet(p)
    p.set_defaults(func=_reconstruct)


def _register_voxelize(sub):
    p = sub.add_parser(
        "voxelize",
        help="one voxel grid per frame of traversals",
        description="One voxel grid per frame: the points of the last N keyframes in "
        "a box at the camera (z along gravity, x along its heading), "
        "written sparse to TRAVERSAL/grids/<spec>.npz with a PNG of a few "
        "submaps. Empty submaps are valid and flagged.",
    )
    _add_traversals(p)
    add_workers(p, "traversals voxelized", 0)
    add_ray(p, "the traversals", "they")
    p.add_argument(
        "--grid", choices=KINDS, help=choices(GRID_TEXT, default(VoxelizeConfig, "kind"))
    )
    _add_submap(p, VoxelizeConfig)
    p.add_argument(
        "--shape",
        type=int,
        nargs=3,
        metavar=("NX", "NY", "NZ"),
        help=f"voxels per axis (default {shown(default(VoxelizeConfig, 'shape'))})",
    )
    add_source(p, VoxelizeConfig, "what to voxelize")
    add_models(p)
    add_config(p, VoxelizeConfig)
    add_segment_frames(p, VoxelizeConfig, "voxelize", "the one grid file")
    p.add_argument("--overwrite", action="store_true", default=None, help="redo existing grids")
    p.add_argument(
        "--no-preview",
        dest="preview",
        action="store_false",
        default=None,
        help="do not write the PNG of submaps",
    )
    add_quiet(p)
    p.set_defaults(func=_voxelize)


def _register_export(sub):
    p = sub.add_parser(
        "export",
        help="reconstruction, trajectory, COLMAP model or grid in other tools' formats",
        description="Writes a traversal's reconstruction for other tools, in its world frame "
        "(local north-east-down metres): points as binary PLY (x y z, colour from "
        "the keyframe's image, keyframe) for MeshLab, CloudCompare or Open3D; the "
        "trajectory in TUM or KITTI format (est.txt and, for a simulated traversal, "
        "gt.txt: `evo_ape tum gt.txt est.txt`); the keyframes and points as a "
        "COLMAP model (COLMAP's GUI, hloc); one frame's grid as a PLY of voxel "
        "centres. Prints the paths written.",
    )
    p.add_argument("traversal", help="traversal folder")
    p.add_argument(
        "--what",
        choices=tuple(FORMATS),
        help=choices(tuple(FORMATS), default(ExportConfig, "what")),
    )
    # the first format of each kind is its default (recon.export)
    p.add_argument(
        "--format",
        help="; ".join(
            f"{what}: {choices(fs, fs[0]) if len(fs) > 1 else fs[0]}"
            for what, fs in FORMATS.items()
        ),
    )
    add_source(p, ExportConfig, "what to export")
    p.add_argument(
        "--frame",
        type=int,
        help="points: only the submap of this frame; grids: the frame "
        "whose grid to write (required)",
    )
    _add_submap(p, ExportConfig, "points with --frame: ")
    p.add_argument(
        "--grid",
        help=f"grids: spec name, e.g. {VoxelizeConfig().spec().name} (default: the one grid "
        "file of --source)",
    )
    p.add_argument(
        "--out", help="file (ply) or folder (trajectory, model); default TRAVERSAL/export/..."
    )
    add_models(p)
    add_config(p, ExportConfig)
    add_quiet(p)
    p.set_defaults(func=_export)


def traversal_dirs(paths):
    """The traversal folders among `paths`, a dataset folder standing for the traversals in it."""
    out = []
    for p in map(Path, paths):
        if (p / "stereo.timestamps").is_file():
            out.append(p)
        elif p.is_dir() and (
            inside := sorted(q for q in p.iterdir() if (q / "stereo.timestamps").is_file())
        ):
            out += inside
        else:
            raise DataError(p, "not a traversal (no stereo.timestamps) nor a folder of traversals")
    return out


def for_each(config, paths):
    """One copy of `config` per traversal folder of `paths`, and their labels."""
    dirs = traversal_dirs(paths)
    return [dataclasses.replace(config, traversal=str(d)) for d in dirs], [d.name for d in dirs]


def _reconstruct(args):
    cfg = load(
        ReconstructConfig,
        args.config,
        dict(
            models=args.models,
            backend=args.backend,
            frames=args.frames,
            dso_binary=args.dso_binary,
            model=args.model,
            overwrite=args.overwrite,
            quiet=args.quiet,
        ),
    )
    jobs, labels = for_each(cfg, args.traversal)
    run_jobs(reconstruct_main, jobs, workers=args.workers, labels=labels, ray=args.ray)


def _voxelize(args):
    cfg = load(
        VoxelizeConfig,
        args.config,
        dict(
            models=args.models,
            kind=args.grid,
            box=args.box,
            shape=args.shape,
            keyframes=args.keyframes,
            source=args.source,
            overwrite=args.overwrite,
            preview=args.preview,
            quiet=args.quiet,
            segment_frames=args.segment_frames,
        ),
    )
    jobs, labels = for_each(cfg, args.traversal)
    for path in voxelize_all(jobs, workers=args.workers, labels=labels, ray=args.ray):
        print(path)


def _export(args):
    cfg = load(
        ExportConfig,
        args.config,
        dict(
            traversal=args.traversal,
            models=args.models,
            what=args.what,
            format=args.format,
            source=args.source,
            frame=args.frame,
            keyframes=args.keyframes,
            box=args.box,
            grid=args.grid,
            out=args.out,
            quiet=args.quiet,
        ),
    )
    for path in export_main(cfg):
        print(path)
