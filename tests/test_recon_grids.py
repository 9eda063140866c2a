"""Submap windows, sparse grid storage and the loader, on hand-made reconstructions."""

import numpy as np
import pytest

from core.errors import DataError
from core.frames import T_VEHICLE_CAMERA, build_se3
from core.voxels import GridSpec, voxelize
from recon.cloud import Reconstruction
from recon.grids import build_grids, grid_path, load_grids, save_grids, submap_windows


def camera(x=0.0, yaw=0.0):
    return build_se3([x, 0.0, -1.5, 0.0, 0.0, yaw]) @ T_VEHICLE_CAMERA


def test_spec_name_is_stable_and_round_trips():
    spec = GridSpec()
    assert spec.name == "bo_b40x40x20_s96x96x48_n10_stereo-dso"
    other = GridSpec("so", (30, 30, 12.5), (64, 64, 32), 3, "gt")
    assert other.name == "so_b30x30x12.5_s64x64x32_n3_gt"
    assert GridSpec.from_name(other.name) == other
    with pytest.raises(ValueError):
        GridSpec.from_name("bo_40x40")
    with pytest.raises(ValueError):
        GridSpec(kind="occ")


def test_submap_windows_take_the_last_n_keyframes_up_to_the_frame():
    w = submap_windows([2, 5, 9], 11, 2)
    assert w[0] is None and w[1] is None  # before the first keyframe
    assert w[2] == (2, 2) and w[4] == (2, 2)
    assert w[5] == (2, 5) and w[8] == (2, 5)
    assert w[9] == (5, 9) and w[10] == (5, 9)  # keyframe 2 has left the window


def _rec(valid=None):
    """Keyframes 0, 3, 7 of 10 frames, each observing one point 3, 6, 9 m ahead of the start."""
    n = 10
    poses = np.stack([camera() for _ in range(n)])
    pts = np.array([[3.0, 0, -1.5], [6.0, 0, -1.5], [9.0, 0, -1.5]])
    return Reconstruction(
        pts,
        [0, 3, 7],
        np.arange(n) * 1000,
        poses,
        np.ones(n, bool) if valid is None else valid,
        [0, 3, 7],
    ), pts


def test_grids_hold_the_points_of_the_keyframe_window():
    rec, pts = _rec()
    spec = GridSpec("ptc", keyframes=2)
    offsets, index, _, empty = build_grids(rec, spec)
    cell = lambda p: np.ravel_multi_index(
        tuple(np.argwhere(voxelize(p[None], camera(), "ptc"))[0]), spec.shape
    )
    grid_of = lambda i: set(index[offsets[i] : offsets[i + 1]].tolist())
    assert grid_of(0) == {cell(pts[0])}
    assert grid_of(5) == {cell(pts[0]), cell(pts[1])}
    assert grid_of(8) == {cell(pts[1]), cell(pts[2])}  # keyframe 0 dropped with N = 2
    assert not empty.any()


def test_lost_frames_and_boxes_without_points_are_empty_and_flagged():
    valid = np.ones(10, bool)
    valid[4] = False
    rec, _ = _rec(valid)
    rec.poses[6] = camera(x=500.0)  # far away from every point
    _, _, _, empty = build_grids(rec, GridSpec("bo"))
    assert empty.tolist() == [i in (4, 6) for i in range(10)]


def test_saved_grids_load_back_dense(tmp_path):
    rng = np.random.default_rng(0)
    n = 6
    poses = np.stack([camera(x=2.0 * i, yaw=0.1 * i) for i in range(n)])
    pts = rng.uniform([-5, -15, -8], [40, 15, 1], (3000, 3))
    owner = rng.integers(0, n, 3000)
    rec = Reconstruction(
        pts, owner, 10**15 + np.arange(n) * 62500, poses, np.ones(n, bool), np.arange(n)
    )
    spec = GridSpec("so", keyframes=3, source="unit")
    save_grids(grid_path(tmp_path, spec), spec, rec.timestamps, *build_grids(rec, spec))
    g = load_grids(tmp_path, spec.name)
    assert g.spec == spec and len(g) == n
    assert g.timestamps.dtype == np.int64 and g.timestamps.tolist() == rec.timestamps.tolist()
    assert g.empty.dtype == bool
    dense = g.dense([4, 1])
    assert dense.shape == (2, 96, 96, 48) and dense.dtype == np.float32
    # frame 4: keyframes 2, 3, 4
    expected = voxelize(pts[(owner >= 2) & (owner <= 4)], poses[4], "so")
    assert np.allclose(dense[0], expected, atol=1e-6)
    with pytest.raises(IndexError):
        g.dense([n])


def test_missing_or_corrupt_grid_files_are_data_errors(tmp_path):
    with pytest.raises(DataError, match="voxelize"):
        load_grids(tmp_path, GridSpec())
    path = grid_path(tmp_path, GridSpec())
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a zip file")
    with pytest.raises(DataError, match="unreadable"):
        load_grids(tmp_path, GridSpec())
