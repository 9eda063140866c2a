"""recon: from stereo image sequences to point clouds, submaps and voxel grids.

recon.reconstruct_main(ReconstructConfig(traversal=..., backend="stereo-dso"))
recon.voxelize_main(VoxelizeConfig(traversal=..., kind="bo", source="stereo-dso"))
grids = recon.load_grids(traversal_dir, "bo_b40x40x20_s96x96x48_n10_stereo-dso")
recon.voxelize(points, camera_pose, kind="bo")      # your own cloud -> dense grid
recon.export_main(ExportConfig(traversal=..., what="points"))  # PLY, TUM/KITTI, COLMAP model
"""

from .export import ExportConfig
from .export import main as export_main
from .grids import GridSet, GridSpec, load_grids
from .reconstruct import BACKENDS, ReconstructConfig
from .reconstruct import main as reconstruct_main
from .submaps import VoxelizeConfig, voxelize_all
from .submaps import main as voxelize_main
from .voxelize import voxelize, voxelize_sparse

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
