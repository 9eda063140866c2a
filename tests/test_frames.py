"""The frame conventions of core.frames against hand-computed cases, both ways."""

import math

import numpy as np
import pytest

from core import frames

H = math.pi / 2


@pytest.mark.parametrize(
    "rpy, R",
    [
        ((0, 0, H), [[0, -1, 0], [1, 0, 0], [0, 0, 1]]),  # yaw: north -> east
        ((0, H, 0), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]),  # pitch: nose up (z down)
        ((H, 0, 0), [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),  # roll: right wing down
    ],
)
def test_single_axis_rotations(rpy, R):
    np.testing.assert_allclose(frames.euler_to_so3(*rpy), R, atol=1e-15)


def test_euler_order_is_z_y_x():
    # Rz(90) Rx(90) maps the OpenCV camera axes onto the vehicle's: the SDK's G_camera_image.
    np.testing.assert_allclose(
        frames.build_se3([0, 0, 0, H, 0, H]), frames.T_VEHICLE_CAMERA, atol=1e-15
    )
    # Rx(90) Rz(90) would differ; check the composition against explicit products.
    r, p, y = 0.3, -0.2, 1.1
    Rx = frames.euler_to_so3(r, 0, 0)
    Ry = frames.euler_to_so3(0, p, 0)
    Rz = frames.euler_to_so3(0, 0, y)
    np.testing.assert_allclose(frames.euler_to_so3(r, p, y), Rz @ Ry @ Rx, atol=1e-15)


def test_euler_round_trip_and_gimbal_lock():
    rng = np.random.default_rng(1)
    for _ in range(200):
        rpy = rng.uniform([-math.pi, -H + 1e-3, -math.pi], [math.pi, H - 1e-3, math.pi])
        np.testing.assert_allclose(frames.so3_to_euler(frames.euler_to_so3(*rpy)), rpy, atol=1e-9)
    R = frames.euler_to_so3(0.4, H, 0.1)  # roll and yaw share an axis at pitch 90 deg
    np.testing.assert_allclose(frames.euler_to_so3(*frames.so3_to_euler(R)), R, atol=1e-9)


def test_se3_round_trip_and_inverse():
    xyzrpy = (1.0, -2.0, 3.5, 0.1, 0.2, -2.9)
    T = frames.build_se3(xyzrpy)
    np.testing.assert_allclose(frames.se3_to_xyzrpy(T), xyzrpy, atol=1e-12)
    np.testing.assert_allclose(frames.invert_se3(T) @ T, np.eye(4), atol=1e-12)
    stack = np.stack([T, frames.T_VEHICLE_CAMERA])
    np.testing.assert_allclose(
        frames.invert_se3(stack) @ stack, np.stack([np.eye(4)] * 2), atol=1e-12
    )


def test_quaternions():
    q = frames.so3_to_quaternion(frames.euler_to_so3(0, 0, H))
    np.testing.assert_allclose(q, [math.cos(H / 2), 0, 0, math.sin(H / 2)], atol=1e-15)
    q = frames.so3_to_quaternion(frames.euler_to_so3(math.pi, 0, 0))  # the w = 0 branch
    np.testing.assert_allclose(np.abs(q), [0, 1, 0, 0], atol=1e-15)
    rng = np.random.default_rng(2)
    for _ in range(100):
        R = frames.euler_to_so3(*rng.uniform(-3, 3, 3))
        np.testing.assert_allclose(
            frames.quaternion_to_so3(frames.so3_to_quaternion(R)), R, atol=1e-12
        )


def test_slerp_halfway_and_shorter_arc():
    q0 = frames.so3_to_quaternion(np.eye(3))
    q1 = frames.so3_to_quaternion(frames.euler_to_so3(0, 0, H))
    half = frames.quaternion_to_so3(frames.slerp(q0, q1, 0.5))
    np.testing.assert_allclose(half, frames.euler_to_so3(0, 0, H / 2), atol=1e-12)
    # yaw 170 deg to -170 deg goes through 180, not through 0
    a = frames.so3_to_quaternion(frames.euler_to_so3(0, 0, math.radians(170)))
    b = frames.so3_to_quaternion(frames.euler_to_so3(0, 0, math.radians(-170)))
    mid = frames.so3_to_euler(frames.quaternion_to_so3(frames.slerp(a, b, 0.5)))
    assert abs(abs(mid[2]) - math.pi) < 1e-9


def test_interpolation_at_fractional_times():
    t = np.array([1_000_000, 2_000_000])
    P = np.stack([frames.build_se3([0, 0, 0, 0, 0, 0]), frames.build_se3([10, -4, 2, 0, 0, 1.0])])
    P_before = P.copy()
    out = frames.interpolate_poses(t, P, [1_000_000, 1_250_000, 1_900_000, 2_000_000])
    np.testing.assert_array_equal(P, P_before)  # inputs untouched
    np.testing.assert_allclose(out[1], frames.build_se3([2.5, -1, 0.5, 0, 0, 0.25]), atol=1e-12)
    np.testing.assert_allclose(out[2], frames.build_se3([9, -3.6, 1.8, 0, 0, 0.9]), atol=1e-12)
    np.testing.assert_array_equal(out[0], P[0])
    np.testing.assert_array_equal(out[3], P[1])


def test_interpolation_outside_range_refused_or_clamped():
    t = [0, 10]
    P = np.stack([np.eye(4), frames.build_se3([1, 0, 0, 0, 0, 0])])
    with pytest.raises(ValueError, match="outside the recorded range"):
        frames.interpolate_poses(t, P, [11], source="ins.csv")
    np.testing.assert_array_equal(frames.interpolate_poses(t, P, [-5, 11], outside="clamp"), P)
    with pytest.raises(ValueError, match="not strictly increasing"):
        frames.interpolate_poses([0, 0], P, [0])


def test_heading_distance_and_yaw_frame():
    east_cam = (
        frames.build_se3([5, 5, -1, 0, 0, H]) @ frames.T_VEHICLE_CAMERA
    )  # vehicle facing east
    north_cam = frames.T_VEHICLE_CAMERA
    assert frames.camera_heading(east_cam) == pytest.approx(H)
    assert frames.camera_heading(north_cam) == pytest.approx(0.0)
    np.testing.assert_allclose(
        frames.heading_differences_deg(np.stack([east_cam]), np.stack([north_cam])), [[90]]
    )
    np.testing.assert_allclose(
        frames.position_distances(np.stack([east_cam]), np.stack([north_cam])), [[math.sqrt(51)]]
    )
    Y = frames.yaw_frame(east_cam)
    np.testing.assert_allclose(Y[:3, 0], [0, 1, 0], atol=1e-12)  # x along the heading (east)
    np.testing.assert_allclose(Y[:3, 2], [0, 0, 1], atol=1e-12)  # z down along gravity
    np.testing.assert_allclose(Y[:3, 3], [5, 5, -1])


def test_utm():
    assert frames.latlon_to_utm(0.0, -3.0, "30N") == pytest.approx((0.0, 500000.0), abs=1e-6)
    # On the central meridian, northing = k0 * meridian arc; the WGS84 arc to 45 deg: 4984944.38 m.
    n, e = frames.latlon_to_utm(45.0, -3.0, "30T")
    assert n == pytest.approx(0.9996 * 4984944.38, abs=0.05) and e == pytest.approx(500000.0)
    for lat, lon in [(51.7520, -1.2577), (-33.9, 18.4 - 36)]:
        zone = "30U" if lat > 0 else "30H"
        n, e = frames.latlon_to_utm(lat, lon, zone)
        assert frames.utm_to_latlon(n, e, zone) == pytest.approx((lat, lon), abs=1e-8)  # ~1 mm


def test_make_rigid_projects_onto_so3():
    T = frames.build_se3([1, 2, 3, 0.1, -0.2, 0.3])
    bent = T.copy()
    bent[:3, :3] *= 1.01  # a pose scaled off SO(3), as chained rounding leaves it
    bent[0, 1] += 1e-3
    R = frames.make_rigid(bent)[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R, T[:3, :3], atol=2e-3)
    np.testing.assert_array_equal(frames.make_rigid(bent)[:3, 3], T[:3, 3])
    np.testing.assert_allclose(frames.make_rigid(T), T, atol=1e-15)


def test_heading_difference_wraps():
    a = np.radians([170.0, -170.0, 0.0, 90.0])
    b = np.radians([-170.0, 170.0, 180.0, -90.0])
    np.testing.assert_allclose(frames.heading_difference_deg(a, b), [20, 20, 180, 180], atol=1e-9)
