"""Export (PLY, TUM, KITTI, COLMAP models) read back by the target format's own readers (trimesh for
PLY, evo for TUM and KITTI, pycolmap for COLMAP models), and colmap-import of a COLMAP model made
with pycolmap from a traversal, with the errors of a model that does not match the traversal."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import trimesh
from evo.core import metrics, sync
from evo.tools import file_interface
from scipy.spatial import cKDTree

from core.errors import DataError
from core.frames import euler_to_so3, invert_se3
from core.voxels import voxelize_sparse
from recon import ReconstructConfig, VoxelizeConfig, load_grids, reconstruct_main, voxelize_main
from recon.cloud import Reconstruction
from recon.export import ExportConfig
from recon.export import main as export_main
from recon.export_formats import project
from recon.grids import submap_windows
from recon.gt import gt_reconstruction
from recon.reconstruct import output_dir
from simworld.traversal import Traversal
from structvpr.cli import main as cli

N = 12


def _copy(tiny_dataset, dest, which=-1):
    """A writable copy of a traversal (sorted by date: autumn-sun, night, summer-sun)."""
    src = sorted(p for p in tiny_dataset.iterdir() if (p / "stereo.timestamps").is_file())[which]
    return Path(
        shutil.copytree(
            src, dest / src.name, ignore=shutil.ignore_patterns("recon", "grids", "export")
        )
    )


@pytest.fixture(scope="module")
def summer(tiny_dataset, tmp_path_factory):
    """Summer-sun, 12 frames reconstructed by stereo-dso and voxelized."""
    path = _copy(tiny_dataset, tmp_path_factory.mktemp("export"))
    report = reconstruct_main(ReconstructConfig(traversal=str(path), frames=N, quiet=True))
    voxelize_main(VoxelizeConfig(traversal=str(path), preview=False, quiet=True))
    return path, report, Reconstruction.load(output_dir(path, "stereo-dso"))


def _export(path, **kw):
    return export_main(ExportConfig(traversal=str(path), quiet=True, **kw))


def _matching(a, b, atol):
    """Index into b of each point of a, asserting that a and b are the same points within atol."""
    d, j = cKDTree(b).query(a)
    assert len(a) == len(b) and d.max() <= atol and len(np.unique(j)) == len(b)
    return j


def _ply(path):
    """The vertex table of a PLY as trimesh reads it."""
    cloud = trimesh.load(path)
    return np.asarray(cloud.vertices), cloud.metadata["_ply_raw"]["vertex"]["data"]


def test_points_ply_round_trip(summer):
    path, _, rec = summer
    (out,) = _export(path)
    xyz, v = _ply(out)
    assert np.array_equal(xyz, rec.xyz) and np.array_equal(v["keyframe"], rec.keyframe)
    t = Traversal.open(path)
    # colour: the pixel each point falls on in its keyframe's image (stereo-dso picked it there)
    k = int(rec.keyframes[3])
    sel = np.flatnonzero(rec.keyframe == k)
    uv, _ = project(t.intrinsics("left"), rec.poses[k], rec.xyz[sel])
    px = t.image(k)[np.floor(uv[:, 1]).astype(int), np.floor(uv[:, 0]).astype(int)]
    assert np.array_equal(np.stack([v["red"], v["green"], v["blue"]], 1)[sel], px)

    # one submap: its keyframes, inside its box; the grid of its points is the frame's grid
    (sub,) = _export(path, frame=8, out=str(path / "sub.ply"))
    sxyz, sv = _ply(sub)
    first, last = submap_windows(rec.keyframes, len(rec.timestamps), 10)[8]
    assert 0 < len(sxyz) < len(xyz) and np.all((sv["keyframe"] >= first) & (sv["keyframe"] <= last))
    grids = load_grids(path, "bo_b40x40x20_s96x96x48_n10_stereo-dso")
    index, _ = voxelize_sparse(sxyz, rec.poses[8], "bo")
    assert np.array_equal(index, grids.sparse(8)[0])

    # the simulator's ground-truth structure, for comparison
    (gt,) = _export(path, source="gt")
    assert np.array_equal(_ply(gt)[0], gt_reconstruction(t).xyz)


def test_trajectories_read_by_evo(summer):
    path, report, rec = summer
    est, gt = _export(path, what="trajectory")
    assert [est.name, gt.name] == ["est.txt", "gt.txt"]
    e, g = file_interface.read_tum_trajectory_file(est), file_interface.read_tum_trajectory_file(gt)
    assert np.allclose(e.timestamps, rec.timestamps[rec.valid] / 1e6, rtol=0, atol=1e-6)
    assert np.allclose(np.stack(e.poses_se3), rec.poses[rec.valid], atol=1e-8)
    assert np.allclose(np.stack(g.poses_se3), Traversal.open(path).poses[:N], atol=1e-8)
    # what `evo_ape tum gt.txt est.txt` computes is the report's unaligned ATE
    g, e = sync.associate_trajectories(g, e)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((g, e))
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(
        report["trajectory"]["ate_m"], abs=1e-6
    )

    est, gt = _export(path, what="trajectory", format="kitti")
    e, g = file_interface.read_kitti_poses_file(est), file_interface.read_kitti_poses_file(gt)
    assert np.allclose(np.stack(e.poses_se3), rec.poses[rec.valid], atol=1e-8)
    assert np.allclose(np.stack(g.poses_se3), Traversal.open(path).poses[:N][rec.valid], atol=1e-8)


def _has_colour(img, rgb, tol=12):
    return bool((np.abs(img.astype(int) - rgb[::-1]).max(axis=2) <= tol).sum() > 20)  # BGR


def test_reconstruct_draws_its_trajectory(summer, tmp_path):
    from recon.figure import save_trajectory_png

    path, report, rec = summer
    img = cv2.imread(str(output_dir(path, "stereo-dso") / "trajectory.png"))
    assert img is not None and img.shape[0] >= 300 and img.shape[1] >= 700
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # not a blank canvas
    tab_blue, tab_red = (31, 119, 180), (214, 39, 40)
    assert _has_colour(img, tab_blue) and not _has_colour(
        img, tab_red
    )  # the estimate; nothing lost
    valid = rec.valid.copy()
    valid[5:8] = False
    lost = Reconstruction(rec.xyz, rec.keyframe, rec.timestamps, rec.poses, valid, rec.keyframes)
    img = cv2.imread(
        str(save_trajectory_png(Traversal.open(path), lost, report, tmp_path / "t.png"))
    )
    assert _has_colour(img, tab_red)  # lost frames marked


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_colmap_model_round_trip(summer, fmt):
    path, _, rec = summer
    (out,) = _export(path, what="model", format=fmt)
    t = Traversal.open(path)
    model = pycolmap.Reconstruction(str(out))
    K = t.intrinsics("left")
    (cam,) = model.cameras.values()
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == t.image_size
    assert np.allclose(cam.params, [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    keyframes = [int(k) for k in rec.keyframes if rec.valid[k]]
    by_name = {im.name: im for im in model.images.values()}
    assert sorted(by_name) == sorted(t.image_path(k).name for k in keyframes)
    for k in keyframes:
        im = by_name[t.image_path(k).name]
        pose = invert_se3(np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]))
        assert np.allclose(pose, rec.poses[k], atol=1e-9)
    points = list(model.points3D.values())
    _matching(np.array([p.xyz for p in points]), rec.xyz, 1e-9)
    # each point's one observation is its projection in its keyframe: reprojection error 0
    assert max(p.error for p in points) < 1e-6

    # and back: colmap-import of the exported model is the same reconstruction, fitted by a
    # Sim(3) to the traversal's poses (which stereo-dso's drift from a little)
    report = reconstruct_main(
        ReconstructConfig(
            traversal=str(path),
            frames=N,
            backend="colmap-import",
            model=str(out),
            overwrite=True,
            quiet=True,
        )
    )
    back = Reconstruction.load(output_dir(path, "colmap-import"))
    a = report["alignment"]
    sR, tr = a["scale"] * np.array(a["rotation"]), np.array(a["translation"])
    assert abs(a["scale"] - 1) < 0.05 and a["residual_rms_m"] < 0.1
    assert np.allclose(
        back.poses[keyframes][:, :3, 3], rec.poses[keyframes][:, :3, 3] @ sR.T + tr, atol=1e-6
    )
    _matching(back.xyz, rec.xyz @ sR.T + tr, 1e-6)


def test_grid_ply_holds_the_voxel_centres(summer):
    path, _, rec = summer
    (out,) = _export(path, what="grids", frame=8)
    xyz, v = _ply(out)
    grids = load_grids(path, "bo_b40x40x20_s96x96x48_n10_stereo-dso")
    index, value = grids.sparse(8)
    assert len(xyz) == len(index) > 0 and np.array_equal(v["value"], value)
    # every centre falls back into its own voxel
    assert np.array_equal(voxelize_sparse(xyz, rec.poses[8], "bo")[0], index)


def test_export_errors(summer, tmp_path, capsys):
    path, _, _ = summer
    assert cli(["export", str(path), "--what", "grids", "--quiet"]) == 2
    assert "--frame" in capsys.readouterr().err
    assert cli(["export", str(path), "--what", "trajectory", "--format", "ply", "--quiet"]) == 2
    assert "tum | kitti" in capsys.readouterr().err
    assert cli(["export", str(path), "--source", "colmap-sfm", "--quiet"]) == 2
    assert "structvpr reconstruct" in capsys.readouterr().err
    assert cli(["export", str(path), "--what", "model", "--out", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out.splitlines()  # progress, then the paths written
    assert out[-1] == str(tmp_path / "m") and out[0].startswith("export model: wrote")


# --- colmap-import ----------------------------------------------------------------------------

S0_SCALE = 0.25


def _sim3():
    """The model's frame: a quarter of the size, turned and moved (model = S0 world)."""
    S = np.eye(4)
    S[:3, :3] = S0_SCALE * euler_to_so3(0.3, -0.2, 2.0)
    S[:3, 3] = (100.0, -20.0, 5.0)
    return S


def make_model(t, n, folder, name):
    """A COLMAP model written by pycolmap of the first n frames of `t`: the ground-truth structure
    and poses in the frame of `_sim3()`, each point observed by its keyframe and the next frame,
    images named by `name(frame index)`."""
    gt = gt_reconstruction(t, frames=n)
    S = _sim3()
    K = t.intrinsics("left")
    w, h = t.image_size
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(
        pycolmap.Camera(
            model="PINHOLE",
            width=w,
            height=h,
            params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            camera_id=1,
        )
    )
    tracks = [pycolmap.Track() for _ in gt.xyz]
    for i in range(n):
        ids = np.flatnonzero((gt.keyframe == i) | (gt.keyframe == i - 1))
        uv, z = project(K, t.poses[i], gt.xyz[ids])
        keep = (z > 0) & np.all((uv >= 0) & (uv < [w, h]), axis=1)
        pose = S @ t.poses[i]
        pose[:3, :3] /= S0_SCALE
        model.add_image_with_trivial_frame(
            pycolmap.Image(name=name(i), keypoints=uv[keep], camera_id=1, image_id=i + 1),
            pycolmap.Rigid3d(invert_se3(pose)[:3, :4]),
        )
        for j, p in enumerate(ids[keep]):
            tracks[p].add_element(i + 1, j)
    for X, track in zip(gt.xyz @ S[:3, :3].T + S[:3, 3], tracks):
        if track.length():
            model.add_point3D(X, track, np.array([200, 100, 50], np.uint8))
    folder.mkdir(parents=True)
    model.write(str(folder))
    return folder, gt


@pytest.mark.parametrize("naming", ["timestamp", "frame"])
def test_colmap_import_brings_a_model_into_the_traversal_frame(tiny_dataset, tmp_path, naming):
    path = _copy(tiny_dataset, tmp_path)
    t = Traversal.open(path)
    name = (
        (lambda i: f"seq/left/{t.timestamps[i]}.png")
        if naming == "timestamp"
        else (lambda i: f"{i:06d}.png")
    )
    model, gt = make_model(t, N, tmp_path / "model", name)
    assert (
        cli(
            [
                "reconstruct",
                str(path),
                "--backend",
                "colmap-import",
                "--model",
                str(model),
                "--frames",
                str(N),
                "--quiet",
            ]
        )
        == 0
    )
    report = reconstruct_main(
        ReconstructConfig(
            traversal=str(path), backend="colmap-import", model=str(model), frames=N, quiet=True
        )
    )
    a = report["alignment"]
    assert a["matched_images"] == N and a["unmatched_images"] == 0 and a["registered_frames"] == N
    assert a["scale"] == pytest.approx(1 / S0_SCALE, rel=1e-9) and a["residual_rms_m"] < 1e-6
    assert report["trajectory"]["ate_m"] < 1e-6 and report["accuracy"]["median_error_m"] < 1e-3
    rec = Reconstruction.load(output_dir(path, "colmap-import"))
    # every point back where it was, owned by the keyframe that saw it first
    match = _matching(rec.xyz, gt.xyz, 1e-6)
    assert np.array_equal(rec.keyframe, gt.keyframe[match])
    voxelize_main(
        VoxelizeConfig(traversal=str(path), source="colmap-import", preview=False, quiet=True)
    )
    grids = load_grids(path, "bo_b40x40x20_s96x96x48_n10_colmap-import")
    assert len(grids) == N and not grids.empty.any()


def test_colmap_import_refuses_a_model_of_other_images(tiny_dataset, tmp_path, capsys):
    path = _copy(tiny_dataset, tmp_path / "summer")
    other = Traversal.open(_copy(tiny_dataset, tmp_path / "night", which=1))
    model, _ = make_model(
        other, N, tmp_path / "night-model", lambda i: f"{other.timestamps[i]}.png"
    )
    with pytest.raises(
        DataError, match=r"0 of its 12 images .* 12 match no frame, e.g. \d+\.png"
    ) as e:
        reconstruct_main(
            ReconstructConfig(
                traversal=str(path), backend="colmap-import", model=str(model), frames=N, quiet=True
            )
        )
    assert e.value.path == str(model)
    assert not (output_dir(path, "colmap-import") / "report.json").exists()
    assert cli(["reconstruct", str(path), "--backend", "colmap-import", "--quiet"]) == 2
    assert "--model" in capsys.readouterr().err
    assert (
        cli(
            [
                "reconstruct",
                str(path),
                "--backend",
                "colmap-import",
                "--model",
                str(tmp_path / "none"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "not a readable COLMAP model" in capsys.readouterr().err
    # a model with some images of no frame: those are left out, with a warning
    t = Traversal.open(path)
    mixed, _ = make_model(
        t, N, tmp_path / "mixed", lambda i: f"{t.timestamps[i]}.png" if i < 8 else f"x{i}.png"
    )
    with pytest.warns(UserWarning, match="4 image"):
        report = reconstruct_main(
            ReconstructConfig(
                traversal=str(path), backend="colmap-import", model=str(mixed), frames=N, quiet=True
            )
        )
    assert report["alignment"]["unmatched_images"] == 4 and report["tracked_frames"] == 8
    # two images of one frame
    twice, _ = make_model(
        t, N, tmp_path / "twice", lambda i: f"{t.timestamps[i]}.png" if i else "000001.png"
    )
    with pytest.raises(DataError, match=r"images '.*\.png' and '.*\.png' both name frame 1"):
        reconstruct_main(
            ReconstructConfig(
                traversal=str(path), backend="colmap-import", model=str(twice), frames=N, quiet=True
            )
        )
