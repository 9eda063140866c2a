"""Command line of the recon stage (registered by structvpr.cli)."""
from structvpr.errors import NotBuiltYet


def register(sub):
    p = sub.add_parser("reconstruct", help="point cloud and poses of one traversal", description="point cloud and poses of one traversal")
    p.add_argument("traversal", help='traversal folder')
    p.add_argument("--backend", default='stereo-dso', help='stereo-dso | colmap-known | colmap-sfm | dso-external')
    p.set_defaults(func=_not_built)
    p = sub.add_parser("voxelize", help="one voxel grid per frame of one traversal", description="one voxel grid per frame of one traversal")
    p.add_argument("traversal", help='traversal folder')
    p.add_argument("--grid", default='bo', help='bo | so | ptc')
    p.set_defaults(func=_not_built)


def _not_built(args):
    raise NotBuiltYet("the recon stage is not implemented yet")
