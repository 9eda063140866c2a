"""The renderer on the tiny world: determinism, what each condition does to the images, the
permanent world under every condition, stereo geometry."""

import dataclasses

import cv2
import numpy as np
import pytest

from core import frames
from simworld import conditions as C
from simworld import recipe
from simworld import world as W
from simworld.camera import T_left_right, intrinsics

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

SIZE = (160, 120)


@pytest.fixture(scope="module")
def tiny():
    return W.build(recipe.load("tiny"))


def pose_at(world, s, offset=0.0):
    xy, h = world.route(offset).at(s)
    return frames.build_se3([xy[0], xy[1], -1.5, 0.0, 0.0, h]) @ frames.T_VEHICLE_CAMERA


def render(world, condition, poses, seed=0, size=SIZE):
    from simworld.render import StereoRenderer

    cond = C.get(condition) if isinstance(condition, str) else condition
    r = StereoRenderer(world, cond, *size, seed=seed)
    try:
        return [r.render(T, frame=i, speed=8.0) for i, T in enumerate(poses)]
    finally:
        r.close()


@pytest.mark.parametrize(
    "condition", ["summer-overcast", "summer-sun"]
)  # sun: meshes count as transparent
def test_draw_order_is_the_order_of_adding(tiny, condition):
    """Merged meshes all sit at the origin, so pyrender's far-to-near sort ties on every one; the
    tie must follow the order of adding, not a set's memory-address order, or coplanar surfaces
    (markings on the road) come out differently from one run to the next."""
    import pyrender.renderer as pr

    from simworld.render import StereoRenderer

    r = StereoRenderer(tiny, C.get(condition), *SIZE)
    try:
        order = [n.name for n in pr.Renderer._sorted_mesh_nodes(r.renderer._renderer, r.scene)]
        added = sorted(n.name for n in r.scene.mesh_nodes)
        assert len(order) == len(added) > 5
        assert order == sorted(
            order,
            key=lambda name: (
                next(n for n in r.scene.mesh_nodes if n.name == name).mesh.is_transparent,
                name,
            ),
        )
    finally:
        r.close()


def test_same_seed_same_pixels_other_seed_other_noise(tiny):
    T = [pose_at(tiny, 12.0)]
    a, b = render(tiny, "summer-sun", T, seed=4)[0], render(tiny, "summer-sun", T, seed=4)[0]
    for k in ("left", "right", "depth_left", "depth_right"):
        assert np.array_equal(a[k], b[k])
    c = render(tiny, "summer-sun", T, seed=5)[0]
    assert not np.array_equal(a["left"], c["left"])  # sensor noise follows the traversal seed
    assert np.array_equal(a["depth_left"], c["depth_left"])


def test_conditions_change_images_in_the_expected_direction(tiny):
    T = [pose_at(tiny, 12.0), pose_at(tiny, 70.0)]
    names = [
        "summer-sun",
        "night",
        "winter-snow",
        "autumn-sun",
        "rain",
        "summer-overcast",
        "fog",
        "summer-overcast+overexposed",
        "summer-overcast+underexposed",
        "winter",
    ]
    out = {n: render(tiny, n, T) for n in names}
    mean = lambda n, k="left": np.mean([o[k].astype(float).mean() for o in out[n]])
    assert mean("night") < 0.5 * mean("summer-sun")
    assert (
        mean("summer-overcast+underexposed")
        < 0.7 * mean("summer-overcast")
        < 0.7 * mean("summer-overcast+overexposed")
    )
    flakes = np.mean([o["mask_left"].mean() for o in out["winter-snow"]])
    assert flakes > 0.005  # falling snow (and the bare trees) are masked as transient
    H, W = SIZE[1], SIZE[0]
    road = (slice(int(H * 0.8), H), slice(int(W * 0.35), int(W * 0.65)))  # the lane ahead
    road_mean = lambda n: np.mean([o["left"][road].astype(float).mean() for o in out[n]])
    assert road_mean("winter-snow") > road_mean("summer-sun") + 40
    assert road_mean("rain") < road_mean("summer-overcast") - 10  # wet asphalt is darker
    # foliage: where winter's bare trees differ from the permanent world, and autumn has leaves
    redness = []
    for n in ("summer-sun", "autumn-sun"):
        r = []
        for o, w, a in zip(out[n], out["winter"], out["autumn-sun"]):
            leaves = w["mask_left"] & ~a["mask_left"]
            rgb = o["left"][leaves].astype(float)
            r.append(np.mean(rgb[:, 0] / (rgb[:, 1] + 1)))
        redness.append(np.mean(r))
    assert redness[1] > redness[0] + 0.4
    # fog washes out what is far away
    far = lambda n: np.mean([o["left"][o["depth_left"] > 25].std() for o in out[n]])
    assert far("fog") < 0.5 * far("summer-overcast")


def test_permanent_world_is_the_same_under_every_condition(tiny):
    T = [pose_at(tiny, s) for s in (12.0, 60.0, 95.0, 150.0, 200.0)]
    base = render(tiny, "summer-sun", T)
    changed = 0
    for name in ("winter-snow+rebuilt", "autumn+roadworks+moved-cars", "night"):
        for a, b in zip(base, render(tiny, name, T)):
            for cam in ("left", "right"):
                outside = ~(a[f"mask_{cam}"] | b[f"mask_{cam}"])
                assert outside.mean() > 0.5
                assert np.abs(a[f"depth_{cam}"] - b[f"depth_{cam}"])[outside].max() < 1e-3
                changed += int((np.abs(a[f"depth_{cam}"] - b[f"depth_{cam}"]) > 0.05).sum())
    assert changed > 0  # structural change and bare trees do change the depth, inside the masks


def test_right_depth_agrees_with_left_through_the_baseline(tiny):
    o = render(tiny, "summer-overcast", [pose_at(tiny, 40.0)])[0]
    K = intrinsics(*SIZE)
    dl, dr = o["depth_left"], o["depth_right"]
    v, u = np.nonzero(dl > 0)
    z = dl[v, u]
    P = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
    Pr = P - T_left_right()[:3, 3]  # into the right camera (same orientation)
    ur = K[0, 0] * Pr[:, 0] / Pr[:, 2] + K[0, 2] - 0.5
    vr = K[1, 1] * Pr[:, 1] / Pr[:, 2] + K[1, 2] - 0.5
    ok = (ur >= 0) & (ur < SIZE[0] - 1) & (vr >= 0) & (vr < SIZE[1] - 1)
    ur, vr, zr = np.round(ur[ok]).astype(int), np.round(vr[ok]).astype(int), Pr[ok, 2]
    seen = dr[vr, ur]
    rel = np.abs(seen - zr) / zr
    assert ok.mean() > 0.8
    assert np.median(rel) < 0.01 and (rel < 0.05).mean() > 0.85  # the rest: occlusions, silhouettes
    # disparity: a point at depth z shifts by f * b / z pixels to the left
    assert np.allclose(np.median((u[ok] - ur) * z[ok] / (K[0, 0] * 0.24)), 1.0, atol=0.05)


def test_vehicle_poses_continuous_and_on_the_road(tiny):
    from simworld.vehicle import Vehicle

    route = tiny.route(0.3)
    v = Vehicle(route, 0.0, speed=9.0, stops=[(100.0, 2.0)])
    try:
        out = list(v.drive(int(route.length / 2.0) - 2, 2.0))
    finally:
        v.close()
    P = np.array([o[1][:3, 3] for o in out])
    step = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert 1.5 < step.min() and step.max() < 2.6
    yaw = np.unwrap(
        [frames.se3_to_xyzrpy(o[1] @ frames.invert_se3(frames.T_VEHICLE_CAMERA))[5] for o in out]
    )
    # a corner turns the car by up to ~27 degrees between two frames 2 m apart (pybullet's contacts,
    # and so the exact line through a corner, differ between CPUs); a flip or a jump would turn it
    # by more, and would disagree with the yaw rate the physics reports between the frames
    dyaw = np.diff(yaw)
    assert np.abs(dyaw).max() < np.radians(40)
    t, w = np.array([o[0] for o in out]), np.array([o[3] for o in out])
    assert np.median(np.abs(dyaw - 0.5 * (w[1:] + w[:-1]) * np.diff(t))) < np.radians(1)
    assert 1.4 * np.pi < abs(yaw[-1] - yaw[0]) < 2.1 * np.pi  # most of a lap: four right turns
    lat = np.array([o[4] for o in out])
    assert (
        np.abs(lat).max() < tiny.recipe.roads.lane_width
    )  # stays on the road, roughly in its lane
    assert np.median(np.abs(lat)) < 0.3
    assert np.ptp(P[:, 2]) < 0.05
    assert np.all(np.diff(t) > 0) and t[-1] > route.length / 9.0 + 2.0  # the stop took time


def test_camera_effects_flare_and_motion_blur(tiny):
    low = C.get("low-sun")
    az, el = low.sun()
    # a camera on the route looking towards the sun (turned on the spot), with and without flare
    xy, _ = tiny.route().at(30.0)
    T = [frames.build_se3([xy[0], xy[1], -1.5, 0.0, 0.0, az]) @ frames.T_VEHICLE_CAMERA]
    glare = render(tiny, low, T)[0]["left"].astype(float)
    plain = render(tiny, dataclasses.replace(low, flare=False), T)[0]["left"].astype(float)
    assert glare.mean() > plain.mean() + 5
    over = C.get("summer-overcast")
    sharp = render(tiny, over, T)[0]["left"]
    blurred = render(tiny, dataclasses.replace(over, motion_blur=0.08), T)[0]["left"]
    lap = lambda im: cv2.Laplacian(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()
    assert lap(blurred) < 0.7 * lap(sharp)
