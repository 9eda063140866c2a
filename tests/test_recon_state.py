"""stereo-dso's checkpoint (recon.stereo_dso_state): the arrays of progress.npz keep the names,
order and dtypes of the first format, and read back through a saved file to the same arrays."""

import numpy as np

from recon.stereo_dso_state import Checkpoint, SavedKeyframe

# progress.npz as recon.reconstruct has always written it, after its settings and seconds
KEYS = [
    "done",
    "poses",
    "valid",
    "kf_indices",
    "retired_index",
    "retired_count",
    "retired_xyz",
    "window_index",
    "window_count",
    "window_xy",
    "window_depth",
    "window_sigma",
    "window_followers",
    "window_refined",
    "window_affine",
    "affine",
    "last_valid",
    "events",
]


def _checkpoint(window=True, retired=True):
    rng = np.random.default_rng(0)
    saved = [
        SavedKeyframe(7, rng.random((5, 2)), rng.random(5), rng.random(5), [8, 9], False, (1.1, 2)),
        SavedKeyframe(9, rng.random((3, 2)), rng.random(3), rng.random(3), [], True, (0.9, -1.0)),
    ]
    poses = np.tile(np.eye(4), (10, 1, 1))
    event = dict(frame=3, timestamp=30, event="tracking lost", detail="x")
    return Checkpoint(
        done=10,
        poses=poses,
        valid=np.arange(10) > 1,
        kf_indices=[0, 4, 7, 9],
        retired={4: rng.random((4, 3)), 0: rng.random((2, 3))} if retired else {},
        window=saved if window else [],
        affine=(1.05, -0.5),
        last_valid=9,
        events=[event],
    )


def _same(a, b):
    assert list(a) == list(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), k


def test_the_arrays_keep_the_first_format():
    st = _checkpoint().to_arrays()
    assert list(st) == KEYS
    assert st["retired_index"].tolist() == [0, 4] and st["retired_count"].tolist() == [2, 4]
    assert st["window_count"].dtype == np.int64 and st["window_xy"].shape == (8, 2)
    assert str(st["window_followers"]) == "[[8, 9], []]"
    assert st["window_affine"].dtype == np.float64 and st["window_affine"].shape == (2, 2)
    empty = _checkpoint(window=False, retired=False).to_arrays()
    assert empty["retired_xyz"].shape == (0, 3) and empty["window_xy"].shape == (0, 2)
    assert empty["window_depth"].shape == (0,) and empty["window_affine"].shape == (0, 2)


def test_a_saved_checkpoint_reads_back_to_the_same_arrays(tmp_path):
    for cp in (_checkpoint(), _checkpoint(window=False, retired=False)):
        st = cp.to_arrays()
        np.savez(tmp_path / "progress.npz", settings=np.array("{}"), seconds=1.5, **st)
        with np.load(tmp_path / "progress.npz") as f:
            back = Checkpoint.from_arrays(f)
        _same(back.to_arrays(), st)
        assert back.last_valid == 9 and [k.followers for k in back.window] == [
            k.followers for k in cp.window
        ]
    none = _checkpoint()
    none.last_valid = None
    assert Checkpoint.from_arrays(none.to_arrays()).last_valid is None
