"""Command line of the recon stage (registered by structvpr.cli)."""

import dataclasses
from pathlib import Path

from core.config import load
from core.errors import DataError

from .export import FORMATS, ExportConfig
from .export import main as export_main
from .reconstruct import BACKENDS, ReconstructConfig
from .reconstruct import main as reconstruct_main
from .submaps import VoxelizeConfig, voxelize_all
from .voxelize import KINDS


def register(sub):
    p = sub.add_parser(
        "reconstruct",
        help="point cloud and poses of traversals",
        description="Point cloud and poses of each traversal, written to "
        "TRAVERSAL/recon/BACKEND/ (points.npz, poses.npz, report.json with "
        "accuracy against the simulator's ground truth). A finished run is "
        "kept; an interrupted one resumes. Several traversals run in "
        "parallel processes (--workers) or on a Ray cluster (--ray).",
    )
    p.add_argument(
        "traversal", nargs="+", help="traversal folder(s), or a dataset folder of traversals"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="traversals reconstructed at once, each in its own process (default: one "
        "per CPU core; the threads are shared out among them)",
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run each traversal as a task on the Ray cluster at ADDRESS (HOST:PORT of `ray "
        "start --head`), or auto: a local cluster of --workers CPUs; the traversals must "
        "be on a path every node sees. Needs: pip install 'structvpr[distributed]'",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        help="stereo-dso (default, native semi-dense stereo VO) | colmap-known (SIFT + "
        "triangulation with the traversal's poses) | colmap-sfm (incremental mapping, "
        "Sim(3)-aligned) | dso-external (an installed stereo DSO binary) | "
        "colmap-import (an existing COLMAP model of the left images, --model)",
    )
    p.add_argument(
        "--config", help="TOML file with ReconstructConfig keys ([stereo_dso], [colmap] tables)"
    )
    p.add_argument("--frames", type=int, help="use only the first N frames")
    p.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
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
    p.add_argument("--quiet", action="store_true", default=None, help="no progress messages")
    p.set_defaults(func=_reconstruct)

    p = sub.add_parser(
        "voxelize",
        help="one voxel grid per frame of traversals",
        description="One voxel grid per frame: the points of the last N keyframes in "
        "a box at the camera (z along gravity, x along its heading), "
        "written sparse to TRAVERSAL/grids/<spec>.npz with a PNG of a few "
        "submaps. Empty submaps are valid and flagged.",
    )
    p.add_argument(
        "traversal", nargs="+", help="traversal folder(s), or a dataset folder of traversals"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="traversals voxelized at once, each in its own process (default: one per core)",
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run each traversal as a task on the Ray cluster at ADDRESS (HOST:PORT of `ray "
        "start --head`), or auto: a local cluster of --workers CPUs; the traversals must "
        "be on a path every node sees. Needs: pip install 'structvpr[distributed]'",
    )
    p.add_argument(
        "--grid",
        choices=KINDS,
        help="bo binary occupancy (default) | so soft occupancy (trilinear) | ptc point count",
    )
    p.add_argument(
        "--box",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="box size in metres, forward x right x down (default 40 40 20)",
    )
    p.add_argument(
        "--shape",
        type=int,
        nargs=3,
        metavar=("NX", "NY", "NZ"),
        help="voxels per axis (default 96 96 48)",
    )
    p.add_argument("--keyframes", type=int, help="N: keyframes per submap (default 10)")
    p.add_argument(
        "--source",
        help="reconstruction backend to read (default stereo-dso) or 'gt' for "
        "the simulator's ground-truth structure",
    )
    p.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
    p.add_argument("--config", help="TOML file with VoxelizeConfig keys")
    p.add_argument(
        "--segment-frames",
        type=int,
        metavar="N",
        help="voxelize a traversal longer than N frames in segments of N frames, each a job (a task "
        "on Ray), joined into the one grid file; 0: whole traversals (default 2000)",
    )
    p.add_argument("--overwrite", action="store_true", default=None, help="redo existing grids")
    p.add_argument(
        "--no-preview",
        dest="preview",
        action="store_false",
        default=None,
        help="do not write the PNG of submaps",
    )
    p.add_argument("--quiet", action="store_true", default=None, help="no progress messages")
    p.set_defaults(func=_voxelize)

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
        "--what", choices=tuple(FORMATS), help="points (default) | trajectory | model | grids"
    )
    p.add_argument(
        "--format",
        help="points, grids: ply; trajectory: tum (default) | kitti; model: bin (default) | txt",
    )
    p.add_argument(
        "--source",
        help="reconstruction backend to export (default stereo-dso), or 'gt' for "
        "the simulator's ground-truth structure",
    )
    p.add_argument(
        "--frame",
        type=int,
        help="points: only the submap of this frame; grids: the frame "
        "whose grid to write (required)",
    )
    p.add_argument("--keyframes", type=int, help="points of a submap: N keyframes (default 10)")
    p.add_argument(
        "--box",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="points of a submap: box size in metres (default 40 40 20)",
    )
    p.add_argument(
        "--grid",
        help="grids: spec name, e.g. bo_b40x40x20_s96x96x48_n10_stereo-dso (default: "
        "the one grid file of --source)",
    )
    p.add_argument(
        "--out", help="file (ply) or folder (trajectory, model); default TRAVERSAL/export/..."
    )
    p.add_argument("--models", help="real RobotCar traversals: the SDK's models/ folder")
    p.add_argument("--config", help="TOML file with ExportConfig keys")
    p.add_argument("--quiet", action="store_true", default=None, help="no progress messages")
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
    from core.parallel import run_jobs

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
