"""recon: from stereo image sequences to point clouds, submaps and voxel grids.

recon.reconstruct_main(ReconstructConfig(traversal=..., backend="stereo-dso"))
recon.voxelize_main(VoxelizeConfig(traversal=..., kind="bo", source="stereo-dso"))
grids = recon.load_grids(traversal_dir, "bo_b40x40x20_s96x96x48_n10_stereo-dso")
recon.voxelize(points, camera_pose, kind="bo")      # your own cloud -> dense grid
recon.export_main(ExportConfig(traversal=..., what="points"))  # PLY, TUM/KITTI, COLMAP model

voxelize, voxelize_sparse and GridSpec live in core.voxels (simworld's environment uses them
too); they stay importable from recon, where users have always found them.
"""

from core.voxels import GridSpec, voxelize, voxelize_sparse

from .export import ExportConfig
from .export import main as export_main
from .grids import GridSet, load_grids
from .reconstruct import BACKENDS, ReconstructConfig
from .reconstruct import main as reconstruct_main
from .submaps import VoxelizeConfig
from .submaps import main as voxelize_main
from .voxelize_jobs import voxelize_all

__all__ = [
    "voxelize",
    "voxelize_sparse",
    "GridSpec",
    "GridSet",
    "load_grids",
    "ReconstructConfig",
    "reconstruct_main",
    "VoxelizeConfig",
    "voxelize_main",
    "voxelize_all",
    "BACKENDS",
    "ExportConfig",
    "export_main",
]
