"""Where the frames of an export lie (UTM, from the traversal's origin and poses) and which
database frames are a query's positives, as VPR-methods-evaluation and PointNetVLAD count them
(horizontal distance)."""

from scipy.spatial.distance import cdist

from core.errors import DataError
from core.frames import world_to_utm


def utm(t, frames):
    """(N, 3) UTM northing, easting, down of the left camera at `frames`."""
    if t.origin is None:
        raise DataError(t.path, "no world origin: the UTM positions of its frames are unknown")
    return world_to_utm(t.poses[frames, :3, 3], t.origin)


def positives(utm_query, utm_database, radius):
    """(Q x D) bool: database positions within `radius` metres of each query's, horizontally."""
    return cdist(utm_query[:, :2], utm_database[:, :2]) <= radius
