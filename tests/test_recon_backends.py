"""Every reconstruction backend on the tiny simulated dataset, measured against its ground truth;
bad input (too few frames, a missing image, black frames, an absent or crashing DSO binary);
resuming; voxelizing the result and the ground-truth structure; stereo-dso's tracker on its own
(pyramid coordinates, the step it estimates from points with noisy depths)."""

import dataclasses
import shutil
import sys
import textwrap
import warnings

import cv2
import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from core.errors import ConfigError, DataError
from core.frames import backproject, exp_se3, index_intrinsics, invert_se3, rotation_angle_deg
from recon import ReconstructConfig, VoxelizeConfig, load_grids, reconstruct_main, voxelize_main
from recon.cloud import Reconstruction
from recon.depth_refine import inverse_depth_prior
from recon.dso_images import (
    horizontal_median,
    horizontal_opening,
    streak_fraction,
    tracking_gain,
    tracking_pyramid,
)
from recon.keyframe import references, to_level, window_points
from recon.pixels import pyramid, sample, select_pixels
from recon.reconstruct import output_dir
from recon.stereo_dso import StereoDSO
from recon.stereo_dso_config import StereoDSOConfig
from recon.tracker import Tracker
from recon.window_ba import adjust_window
from simworld.traversal import Traversal
from structvpr.cli import main as cli


def _by_condition(dataset, name):
    for d in sorted(dataset.iterdir()):
        if (d / "sim" / "meta.json").exists() and Traversal.open(d).sim_meta["condition"][
            "name"
        ] == name:
            return d
    raise LookupError(name)


def copy_traversal(dataset, condition, dest):
    """A writable copy (the shared dataset is read-only for tests)."""
    src = _by_condition(dataset, condition)
    out = dest / src.name
    shutil.copytree(src, out, ignore=shutil.ignore_patterns("recon", "grids"))
    return out


def quiet(**kw):
    return ReconstructConfig(quiet=True, **kw)


def off_rotation(poses):
    """Largest |R^T R - I| of the poses: how far they are from rigid transforms."""
    R = poses[:, :3, :3]
    return float(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max())


@pytest.fixture(scope="module")
def summer(tiny_dataset, tmp_path_factory):
    """The summer-sun traversal reconstructed by stereo-dso (the default backend)."""
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path_factory.mktemp("summer"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = reconstruct_main(quiet(traversal=str(path)))
    return path, report


def test_stereo_dso_meets_its_accuracy_bounds(summer):
    path, report = summer
    assert report["frames"] == 40 and report["tracked_frames"] >= 36
    acc, traj = report["accuracy"], report["trajectory"]
    # measured on this dataset (320x240, 1 m between frames): 1.5 % of depth, 1.1 % drift; at
    # 640x480 and 0.5 m (bench/bench_recon.py) under 1 % and 0.5 %
    assert acc["median_relative_error_within_20m"] < 0.03
    assert acc["p90_relative_error_within_20m"] < 0.25
    assert traj["relative_drift"] < 0.03
    assert traj["ate_aligned_m"] < 0.5
    assert report["points_per_frame"] > 300
    rec = Reconstruction.load(output_dir(path, "stereo-dso"))
    assert len(rec.xyz) == report["points"] and np.all(np.isin(rec.keyframe, rec.keyframes))
    assert rec.timestamps.tolist() == Traversal.open(path).timestamps.tolist()
    # poses stay rigid: chained without re-orthonormalisation their rounding errors grew ~2.4x a
    # frame (3e-7 here after 40 frames, percents after 150, then every frame was "lost")
    assert off_rotation(rec.poses) < 1e-12


def test_finished_reconstruction_is_kept(summer):
    path, report = summer
    again = reconstruct_main(ReconstructConfig(traversal=str(path)))
    assert again == report
    # the folder's log of its runs says so
    last = (output_dir(path, "stereo-dso") / "log.txt").read_text().splitlines()[-1]
    assert "recon.reconstruct INFO" in last and "already reconstructed" in last


def test_voxelize_reconstruction_and_ground_truth(summer):
    path, _ = summer
    p = voxelize_main(VoxelizeConfig(traversal=str(path), kind="bo", quiet=True))
    assert p.exists() and p.with_suffix(".png").exists()
    g = load_grids(path, p.stem)
    assert len(g) == 40 and g.empty.sum() <= 4
    q = voxelize_main(VoxelizeConfig(traversal=str(path), kind="bo", source="gt", quiet=True))
    gt = load_grids(path, q.stem)
    assert not gt.empty.any()
    # the reconstructed structure lies on the true one: most occupied voxels are within one
    # voxel of a ground-truth occupied voxel
    frames = [10, 20, 30]
    est, ref = g.dense(frames) > 0, gt.dense(frames) > 0
    near = np.stack([binary_dilation(r, np.ones((3, 3, 3), bool)) for r in ref])
    assert (est & near).sum() / est.sum() > 0.6


def test_night_is_tracked_or_reported(tiny_dataset, tmp_path):
    path = copy_traversal(tiny_dataset, "night", tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = reconstruct_main(quiet(traversal=str(path), frames=20))
    traj = report["trajectory"]
    # never garbage: what is marked tracked stays close to the truth, the rest is reported
    assert traj["ate_aligned_m"] < 1.0
    assert (
        report["tracked_frames"] + len([e for e in report["events"] if e["event"] == "unusable"])
        >= 20
    )


def test_night_keeps_tracking(tiny_dataset, tmp_path):
    """Dark, noisy frames lit by headlights that move with the car: aligning raw grey levels lost
    tracking at 5 of these 40 frames (8.4 % drift); local contrast normalisation keeps it."""
    path = copy_traversal(tiny_dataset, "night", tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = reconstruct_main(quiet(traversal=str(path)))
    lost = [e["frame"] for e in report["events"] if e["event"] in ("tracking lost", "unusable")]
    assert len(lost) <= 0.05 * report["frames"], lost
    assert report["trajectory"]["relative_drift"] < 0.05
    assert report["accuracy"]["median_relative_error_within_20m"] < 0.03


def test_black_frames_are_reported_by_frame_and_give_empty_grids(tiny_dataset, tmp_path):
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path)
    t = Traversal.open(path)
    for i in range(8, 11):
        for cam in ("left", "right"):
            cv2.imwrite(str(t.image_path(i, cam)), np.zeros((240, 320), np.uint8))
    with pytest.warns(UserWarning, match=r"frame 8 \("):
        report = reconstruct_main(quiet(traversal=str(path), frames=16))
    rec = Reconstruction.load(output_dir(path, "stereo-dso"))
    assert not rec.valid[8:11].any() and rec.valid[:8].all()
    assert {e["frame"] for e in report["events"] if e["event"] == "unusable"} >= {8, 9, 10}
    assert any(e["event"] == "reinitialised" and e["frame"] >= 11 for e in report["events"])
    assert off_rotation(rec.poses[rec.valid]) < 1e-12  # re-anchored poses too
    grids = load_grids(
        path, voxelize_main(VoxelizeConfig(traversal=str(path), quiet=True, preview=False)).stem
    )
    assert grids.empty[8:11].all()


def test_interrupted_stereo_dso_resumes_to_the_same_result(tiny_dataset, tmp_path, monkeypatch):
    a = copy_traversal(tiny_dataset, "summer-sun", tmp_path / "a")
    b = copy_traversal(tiny_dataset, "summer-sun", tmp_path / "b")
    cfg = dict(frames=14, checkpoint_every=6)
    reconstruct_main(quiet(traversal=str(a), **cfg))
    original = StereoDSO.process

    def interrupted(self, i):
        if i == 9:
            raise KeyboardInterrupt
        original(self, i)

    monkeypatch.setattr(StereoDSO, "process", interrupted)
    with pytest.raises(KeyboardInterrupt):
        reconstruct_main(quiet(traversal=str(b), **cfg))
    folder = output_dir(b, "stereo-dso")
    assert (folder / "progress.npz").exists() and not (folder / "report.json").exists()
    monkeypatch.setattr(StereoDSO, "process", original)
    reconstruct_main(quiet(traversal=str(b), **cfg))
    assert not (folder / "progress.npz").exists()
    ra, rb = Reconstruction.load(output_dir(a, "stereo-dso")), Reconstruction.load(folder)
    assert np.allclose(ra.poses, rb.poses, atol=1e-9) and np.allclose(ra.xyz, rb.xyz, atol=1e-5)


def test_too_few_frames_and_missing_images(tiny_dataset, tmp_path):
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path)
    with pytest.raises(DataError, match="at least 2"):
        reconstruct_main(quiet(traversal=str(path), frames=1))
    with pytest.raises(ConfigError, match="stereo_demosaic: 'nearest' is not one of"):
        StereoDSO(Traversal.open(path), StereoDSOConfig(stereo_demosaic="nearest"))
    victim = Traversal.open(path).image_path(5, "right")
    victim.unlink()
    with pytest.raises(DataError, match="missing"):
        reconstruct_main(quiet(traversal=str(path)))


def test_voxelize_without_reconstruction_fails_cleanly(tiny_dataset, tmp_path, capsys):
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path)
    assert cli(["voxelize", str(path), "--source", "colmap-known", "--quiet"]) == 2
    assert "structvpr reconstruct" in capsys.readouterr().err
    assert not (path / "grids").exists()


def test_colmap_known_triangulates_with_the_traversal_poses(tiny_dataset, tmp_path):
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path)
    report = reconstruct_main(quiet(traversal=str(path), backend="colmap-known", frames=12))
    assert report["points"] > 200
    assert report["accuracy"]["median_relative_error_within_20m"] < 0.05
    assert report["trajectory"]["ate_m"] < 1e-6  # its poses are the traversal's


def test_colmap_sfm_is_aligned_to_the_traversal(tiny_dataset, tmp_path):
    path = copy_traversal(tiny_dataset, "summer-sun", tmp_path)
    report = reconstruct_main(quiet(traversal=str(path), backend="colmap-sfm", frames=12))
    assert report["tracked_frames"] >= 8
    assert report["trajectory"]["ate_m"] < 0.5  # after the Sim(3) fit: metric and in place
    # forward motion leaves new points with small triangulation angles: tiny pose errors bias
    # their depth (measured ~20 % here, under 2 % at 640x480 and 0.5 m steps)
    assert report["accuracy"]["median_relative_error_within_20m"] < 0.3


FAKE_DSO = """\
import pathlib, sys
args = dict(a.split("=", 1) for a in sys.argv[1:])
mode = pathlib.Path(args["files"]).parents[4].name  # the test folder above the traversal
out = pathlib.Path(args["output"])
if mode == "crash":
    print("segmentation fault (simulated)", file=sys.stderr)
    sys.exit(139)
frames = sorted(pathlib.Path(args["files"]).glob("*.png"))
poses = [f"{i} 1 0 0 0 0 1 0 0 0 0 1 {0.5 * i}" for i in range(len(frames)) if i != 3]
(out / "poses.txt").write_text("\\n".join(poses) + "\\n")
points = ["0 0 0 5", "0 1 0 6", "2 0 1 8"] + (["1 2 x 4"] if mode == "malformed" else [])
(out / "points.txt").write_text("\\n".join(points) + "\\n")
"""


def test_dso_external_adapter(tiny_dataset, tmp_path, monkeypatch):
    exe = tmp_path / "fake_dso"
    exe.write_text(f"#!{sys.executable}\n" + textwrap.dedent(FAKE_DSO))
    exe.chmod(0o755)
    monkeypatch.delenv("DSO_BINARY", raising=False)
    ok = copy_traversal(tiny_dataset, "summer-sun", tmp_path / "ok")
    with pytest.raises(DataError, match="DSO_BINARY"):
        reconstruct_main(quiet(traversal=str(ok), backend="dso-external", frames=6))
    with pytest.raises(DataError, match="not found"):
        reconstruct_main(
            quiet(
                traversal=str(ok),
                backend="dso-external",
                frames=6,
                dso_binary=str(tmp_path / "nowhere"),
            )
        )
    monkeypatch.setenv("DSO_BINARY", str(exe))
    report = reconstruct_main(quiet(traversal=str(ok), backend="dso-external", frames=6))
    rec = Reconstruction.load(output_dir(ok, "dso-external"))
    assert report["tracked_frames"] == 5 and not rec.valid[3]
    assert [e["frame"] for e in report["events"]] == [3]
    t = Traversal.open(ok)
    # DSO's frame is the first camera's: point (0, 0, 5) lies 5 m along the first optical axis
    assert np.allclose(rec.xyz[0], t.poses[0][:3, :3] @ [0, 0, 5] + t.poses[0][:3, 3], atol=1e-4)
    assert np.allclose(rec.poses[2][:3, 3], t.poses[0][:3, :3] @ [0, 0, 1.0] + t.poses[0][:3, 3])
    crash = copy_traversal(tiny_dataset, "summer-sun", tmp_path / "crash")
    with pytest.raises(DataError, match="status 139.*segmentation fault"):
        reconstruct_main(quiet(traversal=str(crash), backend="dso-external", frames=6))
    assert not (output_dir(crash, "dso-external") / "report.json").exists()
    bad = copy_traversal(tiny_dataset, "summer-sun", tmp_path / "malformed")
    with pytest.raises(DataError, match=r"points.txt:4: malformed"):
        reconstruct_main(quiet(traversal=str(bad), backend="dso-external", frames=6))


def test_voxelize_command_line_options(summer, capsys):
    path, _ = summer
    assert (
        cli(
            [
                "voxelize",
                str(path),
                "--grid",
                "so",
                "--box",
                "30",
                "30",
                "10",
                "--shape",
                "48",
                "48",
                "16",
                "--keyframes",
                "3",
                "--no-preview",
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out.strip()
    assert out.endswith("so_b30x30x10_s48x48x16_n3_stereo-dso.npz")
    g = load_grids(path, "so_b30x30x10_s48x48x16_n3_stereo-dso")
    assert (
        g.dense([20]).shape == (1, 48, 48, 16)
        and not (path / "grids" / (g.spec.name + ".png")).exists()
    )


def test_rain_streaks_are_opened_away_and_dark_lines_and_edges_kept():
    # a street-like image: a gradient, a bright block (edges of every direction), a dark pole one
    # pixel wide, and rain: bright dotted vertical streaks one and two pixels wide
    clean = np.tile(np.linspace(20, 60, 160, dtype=np.float32), (120, 1))
    clean[30:70, 40:90] = 150.0
    clean[10:110, 120] = 5.0
    rng = np.random.default_rng(0)
    rainy = clean.copy()
    for x, y, width in zip(
        rng.integers(2, 156, 60), rng.integers(0, 100, 60), rng.integers(1, 3, 60)
    ):
        rainy[y : y + 15 : 2, x : x + width] += 90.0  # dotted, as the demosaic leaves them
        rainy[y + 1 : y + 15 : 2, x : x + width] += 70.0
    rainy = np.minimum(rainy, 255.0)
    assert (
        streak_fraction(rainy, 3) > StereoDSOConfig().streak_fraction > streak_fraction(clean, 3)
    )  # the pole
    opened = horizontal_opening(rainy, 3)
    assert streak_fraction(opened, 3) < streak_fraction(clean, 3) + 0.001
    # where the streaks were it is as if it had not rained (but beside the block's edges)
    away = np.ones_like(clean, bool)
    away[27:73, 37:93] = False
    assert np.median(np.abs(opened - clean)[away & (rainy != clean)]) < 1.0
    # the dark pole and the block are kept whole; the median took the pole too
    assert np.array_equal(opened[10:110, 120], clean[10:110, 120])
    assert not np.array_equal(horizontal_median(rainy, 3)[10:110, 120], clean[10:110, 120])
    assert np.array_equal(horizontal_opening(clean, 3)[30:70, 40:90], clean[30:70, 40:90])
    assert horizontal_opening(rainy, 1) is rainy


def test_depth_priors_are_weighed_in_the_tracking_images_grey_levels(tiny_dataset):
    # the same texture bright and contrasty on the left, dark and faint on the right: the contrast
    # normalisation lifts the dark half (and its noise) by the gain the depth priors are scaled by
    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.normal(0, 1, (60, 160)).astype(np.float32), (0, 0), 1.0)
    img = np.hstack([120 + 40 * texture[:, :80], 10 + 3 * texture[:, 80:]]).astype(np.float32)
    cfg = StereoDSOConfig()
    xy = np.array([[30.0, 30.0], [130.0, 30.0]])
    bright, dark = tracking_gain(img, xy, cfg)
    assert dark > 2 * bright
    # the gain is what the tracking image's deviation from its neighbourhood is over the raw one's
    lifted = tracking_pyramid(img, cfg)[0] - 128.0
    raw = img - cv2.GaussianBlur(img, (0, 0), cfg.contrast_sigma)
    xi = xy.astype(int)
    assert np.allclose(
        lifted[xi[:, 1], xi[:, 0]], raw[xi[:, 1], xi[:, 0]] * [bright, dark], rtol=1e-4
    )
    assert np.array_equal(
        tracking_gain(img, xy, dataclasses.replace(cfg, contrast_sigma=0)), [1.0, 1.0]
    )
    # on a drive: every window point's tracking prior carries its gain squared, through the
    # keyframes' depth refinement (which drops points) too
    cfg = dataclasses.replace(
        cfg, refine_frames=2, max_points=10**6
    )  # refined in the window, not thinned
    vo = StereoDSO(Traversal.open(_by_condition(tiny_dataset, "summer-sun")), cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(6):
            vo.process(i)
    assert any(kf.refined for kf in vo.keyframes)
    for kf in vo.keyframes:
        assert np.array_equal(kf.gain, tracking_gain(kf.image, kf.xy, cfg))
    prior = window_points(vo.keyframes, vo.K[0, 0] * vo.baseline, vo.cfg)[0][3]
    raw = inverse_depth_prior(
        np.concatenate([kf.sigma for kf in vo.keyframes]),
        vo.K[0, 0] * vo.baseline,
        cfg.photometric_sigma,
    )
    gain = np.concatenate([kf.gain for kf in vo.keyframes])
    assert len(prior) == len(raw) and np.allclose(prior, raw * gain**2)
    assert gain.min() < 1 < gain.max()


def test_pyramid_levels_share_index_coordinates():
    # a ramp survives pyrDown unchanged away from the border, so every level must give back the
    # full-resolution value at a pixel's level coordinates, and a point must project there
    h, w = 240, 320
    ramp = (np.arange(w)[None, :] + 2.0 * np.arange(h)[:, None]).astype(np.float32)
    pyr = pyramid(ramp, 4)
    xy = np.stack(np.meshgrid(np.arange(40.0, 280.0, 7), np.arange(40.0, 200.0, 7)), -1).reshape(
        -1, 2
    )
    K = np.array([[250.0, 0, 160.0], [0, 250.0, 120.0], [0, 0, 1]])
    X = backproject(index_intrinsics(K), xy, np.full(len(xy), 7.0))
    for level, img in enumerate(pyr):
        assert (
            np.abs(
                sample(img, to_level(xy, level)) - ramp[xy[:, 1].astype(int), xy[:, 0].astype(int)]
            ).max()
            < 1e-3
        )
        Kl = index_intrinsics(K, level)
        uv = np.stack(
            [Kl[0, 0] * X[:, 0] / X[:, 2] + Kl[0, 2], Kl[1, 1] * X[:, 1] / X[:, 2] + Kl[1, 2]], 1
        )
        assert np.abs(uv - to_level(xy, level)).max() < 1e-9


def _forward_errors(t, cfg, sigma_px, noise_px, seed=0):
    """Estimated minus true forward step (metres) of frame k+1 against keyframe k, for keyframes
    along the traversal; depths from the simulator with `noise_px` of disparity noise, held to
    within `sigma_px` by the tracker."""
    rng = np.random.default_rng(seed)
    vo = StereoDSO(t, cfg)
    K, fb = vo.K, vo.K[0, 0] * vo.baseline
    errors = []
    for k in range(len(t) - 1):
        left = vo._grey(k)
        xy = select_pixels(left, 3, threshold=cfg.gradient_threshold)
        z = t.depth(k)[xy[:, 1].astype(int), xy[:, 0].astype(int)]
        ok = (z > cfg.min_depth) & (z < cfg.max_depth)
        xy, disparity = xy[ok], fb / z[ok] + rng.normal(0, noise_px, ok.sum())
        keep = disparity > 0.5
        xy, z = xy[keep], fb / disparity[keep]
        pose = t.poses[k]
        rays = backproject(index_intrinsics(K), xy, np.ones(len(xy))) @ pose[:3, :3].T
        points = (
            np.broadcast_to(pose[:3, 3], rays.shape),
            rays,
            1.0 / z,
            np.full(len(z), inverse_depth_prior(sigma_px, fb, cfg.photometric_sigma)),
        )
        refs = references(tracking_pyramid(left, cfg), xy)
        T, _, _ = Tracker(K, cfg).align(
            tracking_pyramid(vo._grey(k + 1), cfg), points, refs, [invert_se3(t.poses[k + 1])]
        )
        true = invert_se3(pose) @ t.poses[k + 1]
        est = invert_se3(pose) @ invert_se3(T)
        step = true[:3, 3] / np.linalg.norm(true[:3, 3])
        errors.append((est[:3, 3] - true[:3, 3]) @ step)
    return np.array(errors)


def test_noisy_depths_do_not_shorten_the_estimated_step(tiny_dataset):
    # Depths taken as exact make direct alignment an errors-in-variables fit: their noise shortens
    # every step it estimates (on the default world at night by 4-9 %, which was most of
    # stereo-dso's drift there). With each inverse depth estimated with the pose, within its
    # accuracy, the step is not shortened (here it comes out up to 2.5 % long instead). 0.7 px
    # of noise makes the effect stand out on the tiny world's short, near views.
    t = Traversal.open(_by_condition(tiny_dataset, "night"))
    cfg = StereoDSOConfig()
    exact = _forward_errors(t, cfg, sigma_px=1e-3, noise_px=0.7).mean()
    joint = _forward_errors(t, cfg, sigma_px=0.7, noise_px=0.7).mean()
    clean = _forward_errors(t, cfg, sigma_px=1e-3, noise_px=0.0).mean()
    print(
        f"mean forward error: exact {exact:+.3f} m, joint {joint:+.3f} m, no noise {clean:+.3f} m"
    )
    assert exact < clean - 0.01
    assert clean - 0.003 < joint < clean + 0.025


def test_a_turn_the_traversal_did_not_make_is_a_loss(tiny_dataset):
    # a frame aligned to a wrong rotation whose position still agrees with the traversal's (3
    # degrees off in a turn, before the check) must count as lost, as a gyro would flag it
    t = Traversal.open(_by_condition(tiny_dataset, "summer-sun"))
    vo = StereoDSO(t)
    for i in range(3):
        vo.process(i)
    truth = (
        vo.poses[2] @ invert_se3(t.poses[2]) @ t.poses[3]
    )  # the traversal's motion, from our frame 2
    good = dict(visible=1000, visible_fraction=1.0, inliers=1.0, rmse=1.0)
    guess = invert_se3(truth)
    assert vo._failure(3, truth, guess, (1.0, 0.0), good) is None
    turned = truth.copy()
    turned[:3, :3] = truth[:3, :3] @ cv2.Rodrigues(np.array([0.0, np.radians(3.0), 0.0]))[0]
    assert "rotation disagrees" in vo._failure(3, turned, guess, (1.0, 0.0), good)


def _true_keyframes(t, vo, count):
    """Keyframes of frames 0..count-1 at their true poses, with the simulator's depths, tight."""
    kfs = []
    for i in range(count):
        kf = vo._make_keyframe(i, vo._grey(i), tracking_pyramid(vo._grey(i), vo.cfg), t.poses[i])
        xi = kf.xy.astype(int)
        depth = t.depth(i)[xi[:, 1], xi[:, 0]].astype(np.float64)
        ok = depth > 0
        kf.xy, kf.depth, kf.refs, kf.gain = (
            kf.xy[ok],
            depth[ok],
            [r[ok] for r in kf.refs],
            kf.gain[ok],
        )
        kf.sigma = np.full(len(kf.xy), 0.05)
        kfs.append(kf)
    return kfs


def _pose_errors(t, kfs, poses):
    return (
        np.array(
            [np.linalg.norm(p[:3, 3] - t.poses[kf.index][:3, 3]) for p, kf in zip(poses, kfs)]
        ),
        np.array(
            [
                rotation_angle_deg(p[:3, :3].T @ t.poses[kf.index][:3, :3])
                for p, kf in zip(poses, kfs)
            ]
        ),
    )


def test_window_adjustment_pulls_perturbed_keyframes_back(tiny_dataset):
    # keyframes with exact depths; all but the oldest (the gauge) moved by 2 cm and turned by 0.2
    # degrees, as tracking errs at night: the joint adjustment of poses and depths takes out the
    # turns and most of the shifts, and from the true poses it stays there
    t = Traversal.open(_by_condition(tiny_dataset, "summer-sun"))
    vo = StereoDSO(t, StereoDSOConfig(window_iterations=10))
    kfs = _true_keyframes(t, vo, 4)
    moved, turned = _pose_errors(t, kfs, adjust_window(kfs, t.baseline, vo.cfg, 10))
    print(f"from the truth: moved {np.round(moved, 4)} m, turned {np.round(turned, 3)} degrees")
    assert moved.max() < 0.01 and turned.max() < 0.05
    rng = np.random.default_rng(0)
    for kf in kfs[1:]:
        xi = rng.normal(size=6)
        xi[:3] *= 0.02 / np.linalg.norm(xi[:3])
        xi[3:] *= np.radians(0.2) / np.linalg.norm(xi[3:])
        kf.pose = kf.pose @ exp_se3(xi)
    poses = adjust_window(kfs, t.baseline, vo.cfg, 10)
    assert np.array_equal(poses[0], kfs[0].pose)
    moved, turned = _pose_errors(t, kfs[1:], poses[1:])
    print(f"from 2 cm and 0.2 degrees off: {np.round(moved, 4)} m, {np.round(turned, 3)} degrees")
    assert turned.max() < 0.1
    assert moved.mean() < 0.0125
