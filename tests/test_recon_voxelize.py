"""core.voxels against hand-computed grids: box frame, each grid kind, yaw and gravity alignment."""

import math

import numpy as np
import pytest

from core.frames import T_VEHICLE_CAMERA, build_se3
from core.voxels import voxelize, voxelize_sparse

BOX = (40.0, 40.0, 20.0)
SHAPE = (96, 96, 48)
DX = 40.0 / 96  # metres per voxel, the same on all three axes here
CAM = np.array([100.0, 50.0, -2.0])


def camera(yaw=0.0, pitch=0.0, roll=0.0, at=CAM):
    """A camera on a vehicle at `at` with the vehicle's roll, pitch, yaw (NED world)."""
    return build_se3([*at, roll, pitch, yaw]) @ T_VEHICLE_CAMERA


def centre(i, j, k):
    """Box-frame coordinates of the centre of voxel (i, j, k)."""
    return np.array([-20 + (i + 0.5) * DX, -20 + (j + 0.5) * DX, -10 + (k + 0.5) * DX])


def test_point_on_a_voxel_centre_sets_that_voxel_only():
    p = CAM + centre(50, 10, 30)  # heading north: box axes are the world's
    for kind in ("bo", "so", "ptc"):
        g = voxelize(p[None], camera(), kind, BOX, SHAPE)
        assert g.shape == SHAPE and g.dtype == np.float32
        assert g[50, 10, 30] == pytest.approx(1.0, abs=1e-6), kind
        assert g.sum() == pytest.approx(1.0, abs=1e-5), kind


def test_soft_occupancy_between_centres_is_trilinear():
    # halfway from centre (50,10,30) to (51,10,30) in x, a quarter of the way to (.,11,.) in y,
    # on the centre plane in z
    p = CAM + centre(50, 10, 30) + np.array([0.5, 0.25, 0.0]) * DX
    g = voxelize(p[None], camera(), "so", BOX, SHAPE)
    expected = {
        (50, 10, 30): 0.5 * 0.75,
        (51, 10, 30): 0.5 * 0.75,
        (50, 11, 30): 0.5 * 0.25,
        (51, 11, 30): 0.5 * 0.25,
    }
    for ijk, w in expected.items():
        assert g[ijk] == pytest.approx(w, abs=1e-5)
    assert np.count_nonzero(g > 1e-6) == 4
    assert g.sum() == pytest.approx(1.0, abs=1e-5)
    # bo and ptc do not spread: half a voxel past the centre of 50 in x is the lower edge of 51
    assert np.argwhere(voxelize(p[None], camera(), "bo", BOX, SHAPE)).tolist() == [[51, 10, 30]]


def test_counts_per_kind():
    a, b = CAM + centre(10, 20, 5), CAM + centre(80, 70, 40)
    jitter = np.array([[0.1, -0.1, 0.05], [-0.1, 0.1, 0.0], [0.0, 0.0, -0.1]]) * DX
    pts = np.vstack([a + jitter, b[None]])
    ptc = voxelize(pts, camera(), "ptc", BOX, SHAPE)
    bo = voxelize(pts, camera(), "bo", BOX, SHAPE)
    so = voxelize(pts, camera(), "so", BOX, SHAPE)
    assert ptc[10, 20, 5] == 3 and ptc[80, 70, 40] == 1 and ptc.sum() == 4
    assert bo[10, 20, 5] == 1 and bo[80, 70, 40] == 1 and bo.sum() == 2
    assert so.sum() == pytest.approx(4.0, abs=1e-5)  # interior points keep their whole weight


def test_points_outside_the_box_are_dropped():
    out = CAM + np.array([[20.01, 0, 0], [0, -20.01, 0], [0, 0, 10.01], [-25, 3, 1]])
    for kind in ("bo", "so", "ptc"):
        assert voxelize(out, camera(), kind, BOX, SHAPE).sum() == 0
    assert voxelize(np.zeros((0, 3)), camera(), "so").sum() == 0


def test_box_follows_the_heading_and_gravity_not_pitch_or_roll():
    east = CAM + np.array([0.0, 5.0, 0.0])  # 5 m east of the camera
    north = CAM + np.array([3.0, 0.0, 0.0])  # 3 m north
    up = CAM + np.array([0.0, 0.0, -2.0])  # 2 m above (z is down)
    g = voxelize(np.vstack([east, north, up]), camera(yaw=math.pi / 2), "ptc", BOX, SHAPE)
    ijk = lambda x, y, z: (int((x + 20) / DX), int((y + 20) / DX), int((z + 10) / DX))
    # facing east: east is ahead (+x), north is to the left (-y), up is -z
    for cell in (ijk(5, 0, 0), ijk(0, -3, 0), ijk(0, 0, -2)):
        assert g[cell] == 1
    # pitching and rolling the camera does not tilt the box
    tilted = voxelize(
        np.vstack([east, north, up]), camera(math.pi / 2, pitch=0.2, roll=-0.1), "ptc"
    )
    assert np.array_equal(g, tilted)


def test_sparse_matches_dense():
    rng = np.random.default_rng(3)
    pts = CAM + rng.uniform(-22, 22, (2000, 3))
    pose = camera(yaw=0.7)
    for kind in ("bo", "so", "ptc"):
        idx, val = voxelize_sparse(pts, pose, kind)
        dense = voxelize(pts, pose, kind)
        assert np.all(np.diff(idx) > 0) and np.all(val > 0)
        assert np.array_equal(np.flatnonzero(dense), idx)
        assert np.allclose(dense.ravel()[idx], val)


def test_bad_arguments():
    with pytest.raises(ValueError, match="kind"):
        voxelize(np.zeros((1, 3)), camera(), "occ")
    with pytest.raises(ValueError, match="box"):
        voxelize(np.zeros((1, 3)), camera(), "bo", box=(40, 0, 20))
