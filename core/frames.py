"""Frames, rotations, pixel coordinates and units: the one module that owns them; every other
module calls it.

Conventions (DESIGN.md):
- world: local north-east-down metres on a UTM grid (x north, y east, z down); a traversal
  records the UTM coordinates of the world origin (`origin`, northing/easting/down);
- vehicle: RobotCar's (x forward, y right, z down); the stereo camera defines it;
- camera: OpenCV's (x right, y down, z forward);
- Euler angles: RobotCar's `build_se3_transform`, R = Rz(yaw) @ Ry(pitch) @ Rx(roll), radians;
- pixels: the traversal's K has pixel centres at +0.5 (COLMAP's); array-index coordinates
  (`index_intrinsics`) have them at integers;
- poses: 4x4 float64 frame-to-world ("camera-to-world"); timestamps: int64 microseconds;
- quaternions: (w, x, y, z), unit norm, w >= 0.
"""

import math

import cv2
import numpy as np

US_PER_S = 1_000_000

# OpenCV camera axes expressed in the vehicle frame: camera x = vehicle y (right), camera y =
# vehicle z (down), camera z = vehicle x (forward). This is the SDK's G_camera_image.
T_VEHICLE_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def euler_to_so3(roll, pitch, yaw):
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll), as RobotCar's SDK builds it."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def so3_to_euler(R):
    """Inverse of euler_to_so3: (roll, pitch, yaw) with pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=np.float64)
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    if abs(R[2, 0]) > 1.0 - 1e-12:  # gimbal lock: roll and yaw share one axis; put it all in yaw
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def build_se3(xyzrpy):
    """4x4 pose from (x, y, z, roll, pitch, yaw), RobotCar's `build_se3_transform`."""
    x, y, z, roll, pitch, yaw = (float(v) for v in xyzrpy)
    T = np.eye(4)
    T[:3, :3] = euler_to_so3(roll, pitch, yaw)
    T[:3, 3] = (x, y, z)
    return T


def se3_to_xyzrpy(T):
    T = np.asarray(T, dtype=np.float64)
    return (*T[:3, 3].tolist(), *so3_to_euler(T[:3, :3]))


def invert_se3(T):
    """Inverse of one pose or a stack (..., 4, 4) of rigid transforms."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Ti = np.zeros_like(T)
    Ti[..., :3, :3] = np.swapaxes(R, -1, -2)
    Ti[..., :3, 3] = -np.einsum("...ji,...j->...i", R, T[..., :3, 3])
    Ti[..., 3, 3] = 1.0
    return Ti


def exp_se3(xi):
    """The rigid motion (4x4) of a small step xi = (translation, rotation vector), as the
    alignments of recon apply their updates."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[3:6])[0]
    T[:3, 3] = xi[:3]
    return T


def make_rigid(T):
    """T with its rotation projected back onto SO(3) (the nearest rotation, by SVD). Poses chained
    frame after frame drift off SO(3) by rounding; `invert_se3` is exact only for rigid ones."""
    T = np.asarray(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def rotation_angle_deg(R):
    """Angle of a rotation matrix, in degrees (0..180)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def so3_to_quaternion(R):
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quaternion_to_so3(q):
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0, q1, fraction):
    """Spherical linear interpolation between unit quaternions, fraction in [0, 1], along the
    shorter arc."""
    q0, q1 = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 1.0 - 1e-12:  # nearly equal: the linear formula is exact to rounding
        q = q0 + fraction * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(dot)
    s = math.sin(theta)
    return (math.sin((1.0 - fraction) * theta) * q0 + math.sin(fraction * theta) * q1) / s


def interpolate_poses(sample_times, sample_poses, query_times, outside="error", source="poses"):
    """Poses at `query_times` from poses sampled at `sample_times`: translation linear, rotation
    slerped, with the real fraction (t - t0) / (t1 - t0). Inputs are not modified.

    Query times outside the sampled range raise ValueError naming `source` (outside="error") or
    take the first/last pose (outside="clamp"). Repeated sample times are refused because they
    make the fraction 0/0.
    """
    t = np.asarray(sample_times, dtype=np.int64)
    P = np.asarray(sample_poses, dtype=np.float64)
    q = np.asarray(query_times, dtype=np.int64)
    if len(t) == 0:
        raise ValueError(f"{source}: no pose samples to interpolate")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(
            f"{source}: pose timestamps not strictly increasing at sample {i + 1} "
            f"({t[i]} then {t[i + 1]})"
        )
    if len(q) and (q.min() < t[0] or q.max() > t[-1]):
        if outside != "clamp":
            bad = q[(q < t[0]) | (q > t[-1])]
            raise ValueError(
                f"{source}: {len(bad)} requested time(s) outside the recorded range "
                f"[{t[0]}, {t[-1]}] us, e.g. {bad[0]}"
            )
        q = np.clip(q, t[0], t[-1])
    out = np.empty((len(q), 4, 4))
    hi = np.searchsorted(t, q, side="left")
    for k, (tq, i1) in enumerate(zip(q, hi)):
        if t[i1] == tq:  # on a sample: exact, no rounding through quaternions
            out[k] = P[i1]
            continue
        i0 = i1 - 1
        f = (tq - t[i0]) / (t[i1] - t[i0])
        out[k] = np.eye(4)
        out[k, :3, :3] = quaternion_to_so3(
            slerp(so3_to_quaternion(P[i0, :3, :3]), so3_to_quaternion(P[i1, :3, :3]), f)
        )
        out[k, :3, 3] = (1.0 - f) * P[i0, :3, 3] + f * P[i1, :3, 3]
    return out


def camera_heading(poses):
    """Heading (radians, clockwise from north, in (-pi, pi]) of the optical axis of camera
    poses (..., 4, 4) projected on the horizontal plane of the NED world."""
    z = np.asarray(poses)[..., :3, 2]
    return np.arctan2(z[..., 1], z[..., 0])


def yaw_frame(pose):
    """A gravity-aligned frame at the camera: origin at the camera centre, z down along gravity,
    x along the camera's heading, y to its right (the frame of submaps and voxel grids)."""
    psi = float(camera_heading(pose))
    T = np.eye(4)
    T[:3, :3] = euler_to_so3(0.0, 0.0, psi)
    T[:3, 3] = np.asarray(pose)[:3, 3]
    return T


def index_intrinsics(K, level=0):
    """Intrinsics for array-index pixel coordinates at a pyramid level. The traversal's K puts
    pixel centres at +0.5 (COLMAP's convention); pyrDown's pixel j sits on pixel 2j of the level
    below (its kernel is centred there), so index coordinates halve."""
    s = 2.0**level
    Kl = np.array(K, dtype=np.float64)
    Kl[0, 0] /= s
    Kl[1, 1] /= s
    Kl[0, 2] = (K[0, 2] - 0.5) / s
    Kl[1, 2] = (K[1, 2] - 0.5) / s
    return Kl


def backproject(K, xy, depth):
    """Camera-frame points (N, 3) of pixels (x, y) at depths z."""
    x = (xy[:, 0] - K[0, 2]) / K[0, 0]
    y = (xy[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * depth, y * depth, depth], axis=1)


def position_distances(poses_a, poses_b):
    """(Na x Nb) metric distances between the centres of two stacks of poses."""
    from scipy.spatial.distance import cdist

    return cdist(np.asarray(poses_a)[:, :3, 3], np.asarray(poses_b)[:, :3, 3])


def heading_difference_deg(heading_a, heading_b):
    """Absolute difference in degrees, in [0, 180], of headings in (-pi, pi] (broadcast)."""
    d = np.abs(np.asarray(heading_a) - np.asarray(heading_b))
    return np.degrees(np.minimum(d, 2 * np.pi - d))


def heading_differences_deg(poses_a, poses_b):
    """(Na x Nb) absolute heading differences of two stacks of camera poses, in degrees."""
    return heading_difference_deg(
        camera_heading(poses_a)[:, None], camera_heading(poses_b)[None, :]
    )


def world_to_utm(xyz, origin):
    """UTM (northing, easting, down) of world positions (..., 3) (local north-east-down metres)
    about a traversal's `origin` (its UTM northing, easting, down)."""
    return np.asarray(xyz, dtype=np.float64) + np.asarray(origin, dtype=np.float64)


# --- UTM (WGS84), for the latitude/longitude columns of ins.csv --------------------------------
_A, _F = 6378137.0, 1 / 298.257223563
_K0, _E0 = 0.9996, 500000.0
_N = _F / (2 - _F)
_AA = _A / (1 + _N) * (1 + _N**2 / 4 + _N**4 / 64)
_ALPHA = (
    _N / 2 - 2 * _N**2 / 3 + 5 * _N**3 / 16,
    13 * _N**2 / 48 - 3 * _N**3 / 5,
    61 * _N**3 / 240,
)
_BETA = (_N / 2 - 2 * _N**2 / 3 + 37 * _N**3 / 96, _N**2 / 48 + _N**3 / 15, 17 * _N**3 / 480)
_DELTA = (2 * _N - 2 * _N**2 / 3 - 2 * _N**3, 7 * _N**2 / 3 - 8 * _N**3 / 5, 56 * _N**3 / 15)


def _zone(utm_zone):
    number, letter = int(str(utm_zone)[:-1]), str(utm_zone)[-1].upper()
    return number, letter >= "N"


def utm_to_latlon(northing, easting, utm_zone="30U"):
    """Latitude and longitude (degrees) of a UTM position (Krueger series to third order,
    about a millimetre within a zone)."""
    number, north = _zone(utm_zone)
    xi = (northing - (0.0 if north else 10_000_000.0)) / (_K0 * _AA)
    eta = (easting - _E0) / (_K0 * _AA)
    xi_p = xi - sum(
        b * math.sin(2 * j * xi) * math.cosh(2 * j * eta) for j, b in enumerate(_BETA, 1)
    )
    eta_p = eta - sum(
        b * math.cos(2 * j * xi) * math.sinh(2 * j * eta) for j, b in enumerate(_BETA, 1)
    )
    chi = math.asin(math.sin(xi_p) / math.cosh(eta_p))
    lat = chi + sum(d * math.sin(2 * j * chi) for j, d in enumerate(_DELTA, 1))
    lon0 = math.radians(6 * number - 183)
    lon = lon0 + math.atan2(math.sinh(eta_p), math.cos(xi_p))
    return math.degrees(lat), math.degrees(lon)


def latlon_to_utm(lat, lon, utm_zone="30U"):
    """(northing, easting) of a latitude/longitude in degrees, in the given zone."""
    number, north = _zone(utm_zone)
    phi, lam = math.radians(lat), math.radians(lon) - math.radians(6 * number - 183)
    c = 2 * math.sqrt(_N) / (1 + _N)
    t = math.sinh(math.atanh(math.sin(phi)) - c * math.atanh(c * math.sin(phi)))
    xi_p, eta_p = math.atan2(t, math.cos(lam)), math.atanh(math.sin(lam) / math.sqrt(1 + t * t))
    xi = xi_p + sum(
        a * math.sin(2 * j * xi_p) * math.cosh(2 * j * eta_p) for j, a in enumerate(_ALPHA, 1)
    )
    eta = eta_p + sum(
        a * math.cos(2 * j * xi_p) * math.sinh(2 * j * eta_p) for j, a in enumerate(_ALPHA, 1)
    )
    return _K0 * _AA * xi + (0.0 if north else 10_000_000.0), _E0 + _K0 * _AA * eta
