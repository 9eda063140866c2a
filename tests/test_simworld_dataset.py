"""The shared tiny dataset as every later stage reads it."""
import numpy as np

from simworld.traversal import open_dataset


def test_tiny_dataset_layout(tiny_dataset):
    trs = open_dataset(tiny_dataset)
    assert [t.sim_meta["condition"]["name"] for t in trs] == ["autumn-sun", "night", "summer-sun"]
    assert (tiny_dataset / "world.toml").is_file() and (tiny_dataset / "contact_sheet.png").is_file()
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
