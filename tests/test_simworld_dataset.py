"""The shared tiny dataset as every later stage reads it."""

import numpy as np

from simworld.traversal import open_dataset


def test_tiny_dataset_layout(tiny_dataset):
    trs = open_dataset(tiny_dataset)
    assert [t.sim_meta["condition"]["name"] for t in trs] == ["autumn-sun", "night", "summer-sun"]
    assert (tiny_dataset / "world.toml").is_file() and (
        tiny_dataset / "contact_sheet.png"
    ).is_file()
    for t in trs:
        assert len(t) == 40 and t.image_size == (320, 240) and t.has_sim
        assert abs(t.baseline - 0.24) < 1e-9
        img, depth = t.image(5), t.depth(5, "right")
        assert img.shape == (240, 320, 3) and depth.shape == (240, 320)
        assert (depth > 0).mean() > 0.5 and depth.max() < 65.6
        assert t.mask(5).dtype == bool
        # the same 40 m of road in every traversal, about 1 m between frames
        steps = np.linalg.norm(np.diff(t.poses[:, :3, 3], axis=0), axis=1)
        assert 0.8 < np.median(steps) < 1.2
    starts = np.array([t.poses[0, :3, 3] for t in trs])
    assert np.ptp(starts, axis=0).max() < 3.0


def test_tiny_dataset_poses_on_the_road_and_masks(tiny_dataset):
    from core.frames import T_VEHICLE_CAMERA, invert_se3, se3_to_xyzrpy
    from simworld import recipe
    from simworld import world as W

    world = W.build(recipe.load(tiny_dataset / "world.toml"))
    route = world.route()
    for t in open_dataset(tiny_dataset):
        V = t.poses @ invert_se3(T_VEHICLE_CAMERA)
        lat = [route.project(p[:2, 3])[1] for p in V]
        assert np.abs(lat).max() < 1.5  # in the left lane, give or take the lane offset
        yaw = np.unwrap([se3_to_xyzrpy(p)[5] for p in V])
        assert np.abs(np.diff(yaw)).max() < np.radians(10)
        assert np.all(np.abs(V[:, 2, 3] + 1.5) < 0.05)  # camera 1.5 m above the road
        transient = np.mean([t.mask(i).mean() for i in range(0, len(t), 5)])
        # leaves that fell (autumn) or are gone (night is in winter) differ from the permanent world
        assert (transient > 0.002) == (t.sim_meta["condition"]["season"] != "summer")
