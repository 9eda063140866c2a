"""The traversal format: write/read round trips, real-RobotCar reading, resume, bad input."""

import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from core import frames
from core.errors import DataError
from simworld.traversal import (
    Traversal,
    TraversalWriter,
    demosaic_gbrg,
    mosaic_gbrg,
    open_dataset,
)

K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
T0 = 1_418_131_262_000_000  # 2014-12-09 13:21:02 UTC
ORIGIN = (5_735_000.0, 620_000.0, 0.0)


def smooth_image(rng, h=120, w=160):
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 4)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def drive_poses(n):
    """A gently curving drive: vehicle poses turned into left-camera poses."""
    return [
        frames.build_se3([100 + 2.0 * i, 50 + 0.1 * i * i, -1.5, 0.01 * i, -0.02, 0.3 + 0.05 * i])
        @ frames.T_VEHICLE_CAMERA
        for i in range(n)
    ]


def write(path, n=5, seed=0, **kw):
    rng = np.random.default_rng(seed)
    w = TraversalWriter(
        path,
        K=K,
        image_size=(160, 120),
        origin=ORIGIN,
        sim_meta={"seed": seed},
        tags=["sun", "summer"],
        **kw,
    )
    images = []
    for i, P in enumerate(drive_poses(n)):
        img = smooth_image(rng)
        depth = np.full((120, 160), 5.0 + i, np.float32)
        w.append(
            T0 + i * 62_500,
            P,
            img,
            img[:, ::-1].copy(),
            depth=(depth, depth * 2),
            masks={"transient": (depth > 5.5, depth > 100)},
        )
        images.append(img)
    return w, images


@pytest.fixture
def traversal(tmp_path):
    w, images = write(tmp_path / "2014-12-09-13-21-02")
    return w.close(), images


def test_round_trip(traversal):
    t, images = traversal
    assert len(t) == 5 and t.timestamps.dtype == np.int64
    np.testing.assert_array_equal(t.timestamps, T0 + np.arange(5) * 62_500)
    np.testing.assert_allclose(t.poses, np.stack(drive_poses(5)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(t.intrinsics("right"), K)
    assert t.baseline == pytest.approx(0.24)
    np.testing.assert_allclose(t.T_left_right[:3, 3], [0.24, 0, 0], atol=1e-12)  # right is +x
    assert t.tags == ["sun", "summer"] and t.has_sim and t.sim_meta["seed"] == 0
    assert t.image_size == (160, 120)
    for i in (0, 4):
        err = np.abs(t.image(i).astype(int) - images[i])[2:-2, 2:-2]
        assert err.mean() < 2.0 and err.max() < 40  # bilinear demosaicing of a smooth image
    assert t.depth(2).dtype == np.float32 and t.depth(2)[0, 0] == pytest.approx(7.0)
    assert t.depth(2, "right")[0, 0] == pytest.approx(14.0)
    assert t.mask(0).sum() == 0 and t.mask(1).all()
    frame = list(t)[3]
    assert frame.index == 3 and frame.timestamp == t.timestamps[3]
    np.testing.assert_array_equal(frame.image("right"), t.image(3, "right"))


def test_vo_poses_agree_with_ins(traversal):
    t, _ = traversal
    vo = Traversal.open(t.path, pose_source="vo")
    np.testing.assert_allclose(vo.poses, t.poses, atol=1e-9)


def test_written_bytes_are_deterministic(tmp_path):
    a, _ = write(tmp_path / "a" / "2014-12-09-13-21-02")
    b, _ = write(tmp_path / "b" / "2014-12-09-13-21-02")
    a, b = a.close(), b.close()
    for rel in [
        "gps/ins.csv",
        "vo/vo.csv",
        "stereo.timestamps",
        f"stereo/left/{T0}.png",
        f"sim/depth/left/{T0}.png",
        "models/stereo_wide_right.txt",
    ]:
        assert (a.path / rel).read_bytes() == (b.path / rel).read_bytes(), rel


@pytest.mark.parametrize("method", ["bilinear", "vng"])
@pytest.mark.parametrize("colour", [(255, 0, 0), (0, 255, 0), (0, 0, 255), (200, 40, 90)])
def test_gbrg_demosaic_keeps_colours(colour, method):
    img = np.zeros((8, 10, 3), np.uint8) + np.array(colour, np.uint8)
    m = mosaic_gbrg(img)
    assert m[0, 0] == colour[1] and m[0, 1] == colour[2] and m[1, 0] == colour[0]  # G B / R G
    np.testing.assert_array_equal(demosaic_gbrg(m, method)[2:-2, 2:-2], img[2:-2, 2:-2])


def test_image_demosaics_by_the_method_asked_for(tmp_path):
    w, _ = write(tmp_path / "2014-12-09-13-21-02")
    t = w.close()
    raw = cv2.imread(str(t.image_path(0)), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(t.image(0), demosaic_gbrg(raw))
    vng = t.image(0, demosaic="vng")
    np.testing.assert_array_equal(vng, demosaic_gbrg(raw, "vng"))
    assert np.abs(vng.astype(int) - t.image(0)).max() > 0
    with pytest.raises(ValueError, match="demosaic 'nearest'"):
        t.image(0, demosaic="nearest")


def test_resume_after_interruption_gives_the_same_traversal(tmp_path):
    whole, _ = write(tmp_path / "whole" / "2014-12-09-13-21-02", n=5)
    whole = whole.close()
    path = tmp_path / "cut" / "2014-12-09-13-21-02"
    w, _ = write(path, n=3)
    del w  # killed before close()
    with open(path / ".journal.csv", "a") as f:
        f.write(f"{T0 + 3 * 62_500} 1.0 2.0")  # a line torn by the kill
    with pytest.raises(DataError, match="incomplete traversal"):
        Traversal.open(path)
    with pytest.raises(DataError, match="already exists"):
        TraversalWriter(path, K=K, image_size=(160, 120), origin=ORIGIN, sim_meta={"seed": 0})
    w = TraversalWriter(
        path,
        K=K,
        image_size=(160, 120),
        origin=ORIGIN,
        sim_meta={"seed": 0},
        tags=["sun", "summer"],
        resume=True,
    )
    assert w.num_frames == 3
    rng = np.random.default_rng(0)
    imgs = [smooth_image(rng) for _ in range(5)]
    for i, P in list(enumerate(drive_poses(5)))[3:]:
        depth = np.full((120, 160), 5.0 + i, np.float32)
        w.append(
            T0 + i * 62_500,
            P,
            imgs[i],
            imgs[i][:, ::-1].copy(),
            depth=(depth, depth * 2),
            masks={"transient": (depth > 5.5, depth > 100)},
        )
    t = w.close()
    for rel in [
        "gps/ins.csv",
        "vo/vo.csv",
        "stereo.timestamps",
        f"stereo/left/{T0 + 4 * 62_500}.png",
    ]:
        assert (t.path / rel).read_bytes() == (whole.path / rel).read_bytes(), rel
    with pytest.raises(DataError, match="different left camera"):
        TraversalWriter(path, K=K * 2, image_size=(160, 120), origin=ORIGIN, resume=True)


def test_writer_refuses_bad_frames(tmp_path):
    w = TraversalWriter(tmp_path / "t", K=K, image_size=(160, 120), origin=ORIGIN)
    img = np.zeros((120, 160, 3), np.uint8)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="not a finite rigid transform"):
        w.append(T0, bad, img, img)
    with pytest.raises(ValueError, match="expected \\(120, 160, 3\\) uint8"):
        w.append(T0, np.eye(4), img[:60], img)
    w.append(T0, np.eye(4), img, img)
    with pytest.raises(ValueError, match="timestamps must increase"):
        w.append(T0, np.eye(4), img, img)


def test_dataset_shares_one_origin(tmp_path):
    write(tmp_path / "2014-12-09-13-21-02")[0].close()
    write(tmp_path / "2015-02-03-08-45-10", seed=1)[0].close()
    ts = open_dataset(tmp_path)
    assert [t.name for t in ts] == ["2014-12-09-13-21-02", "2015-02-03-08-45-10"]
    np.testing.assert_array_equal(ts[0].origin, ts[1].origin)


# --- real RobotCar: no sim/, models and extrinsics from the SDK, INS at 50 Hz ---------------------

SDK_LEFT = "983.044 983.044 643.647 493.379\n0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n"
INS_EXTRINSIC = "-1.7132 0.1181 1.1948 -0.0125 0.0400 0.0050\n"


@pytest.fixture
def real(tmp_path):
    """A RobotCar-shaped traversal as the dataset ships it, with an SDK models/ folder beside."""
    sdk = tmp_path / "sdk"
    (sdk / "models").mkdir(parents=True)
    (sdk / "extrinsics").mkdir()
    (sdk / "models" / "stereo_wide_left.txt").write_text(SDK_LEFT)
    (sdk / "models" / "stereo_wide_right.txt").write_text(SDK_LEFT)
    (sdk / "extrinsics" / "stereo.txt").write_text("0 0 0 0 0 0\n")
    (sdk / "extrinsics" / "ins.txt").write_text(INS_EXTRINSIC)
    trav = tmp_path / "2014-12-09-13-21-02"
    for cam in ("left", "right"):
        (trav / "stereo" / cam).mkdir(parents=True)
    rng = np.random.default_rng(3)
    img = smooth_image(rng, 12, 16)
    image_ts = [T0 + 30_000, T0 + 95_000]
    for ts in image_ts:
        for cam in ("left", "right"):
            cv2.imwrite(str(trav / "stereo" / cam / f"{ts}.png"), mosaic_gbrg(img))
    (trav / "stereo.timestamps").write_text("".join(f"{ts} 1\n" for ts in image_ts))
    (trav / "gps").mkdir()
    lines = [
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
        "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
    ]
    for k in range(6):  # 50 Hz; yaw turns 0.1 rad and the car moves 1 m north per sample
        lines.append(
            f"{T0 + k * 20_000},INS_SOLUTION_GOOD,51.7,-1.25,110.0,{5735100.0 + k},"
            f"620050.0,-110.0,30U,50,0,0,0.0,0.0,{0.1 * k}"
        )
    (trav / "gps" / "ins.csv").write_text("\n".join(lines) + "\n")
    return trav, sdk, img


def expected_camera_pose(ts):
    f = (ts - T0) / 20_000  # real fraction, not the SDK's integer division
    G_world_ins = frames.build_se3(
        [35_100.0 + f, 20_050.0, -110.0, 0, 0, 0.1 * f]
    )  # 100 km-square origin
    G_vehicle_ins = frames.build_se3([float(v) for v in INS_EXTRINSIC.split()])
    return G_world_ins @ np.linalg.inv(G_vehicle_ins) @ frames.T_VEHICLE_CAMERA


def test_real_robotcar_reading(real):
    trav, sdk, img = real
    with pytest.raises(DataError, match="needs the SDK's models/ folder"):
        Traversal.open(trav)
    t = Traversal.open(trav, models=sdk / "models")  # extrinsics found beside models/
    assert not t.has_sim and t.tags == []
    np.testing.assert_allclose(t.origin, [5_700_000.0, 600_000.0, 0.0])
    np.testing.assert_allclose(t.intrinsics()[0], [983.044, 0, 643.647])
    for i, ts in enumerate(t.timestamps):
        np.testing.assert_allclose(t.poses[i], expected_camera_pose(ts), atol=1e-9)
    assert t.baseline == pytest.approx(0.24)  # SDK models share an origin: XB3 wide baseline
    assert np.abs(t.image(0).astype(int) - img)[2:-2, 2:-2].mean() < 4
    np.testing.assert_allclose(
        t.poses, Traversal.open(trav, models=sdk / "models", origin=t.origin).poses
    )


def test_real_robotcar_rtk_poses(real):
    trav, sdk, _ = real
    # rtk.csv: 14 named columns (no ins_status) and 9 more; NED in 4:7, RPY in 11:14
    lines = [
        "timestamp,latitude,longitude,altitude,northing,easting,down,utm_zone,v_n,v_e,v_d,"
        "roll,pitch,yaw," + ",".join(f"x{k}" for k in range(9))
    ]
    for k in range(6):
        lines.append(
            f"{T0 + k * 20_000},51.7,-1.25,110.0,{5735100.0 + k},620050.0,-110.0,30U,50,0,0,"
            f"0.0,0.0,{0.1 * k}," + ",".join("0" for _ in range(9))
        )
    (trav / "rtk.csv").write_text("\n".join(lines) + "\n")
    rtk = Traversal.open(trav, models=sdk / "models", pose_source="rtk")
    ins = Traversal.open(trav, models=sdk / "models")
    np.testing.assert_allclose(rtk.poses, ins.poses, atol=1e-9)


def test_real_robotcar_undistortion_lut(real):
    trav, sdk, img = real
    h, w = img.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    lut = np.stack([xs.ravel() + 1.0, ys.ravel()])  # each output pixel samples one to its right
    lut.astype(np.float64).tofile(sdk / "models" / "stereo_wide_left_distortion_lut.bin")
    t = Traversal.open(trav, models=sdk / "models")
    plain = demosaic_gbrg(mosaic_gbrg(img))
    np.testing.assert_array_equal(t.image(0)[:, :-1], plain[:, 1:])
    assert (t.image(0)[:, -1] == 0).all()
    np.testing.assert_array_equal(t.image(0, "right"), plain)  # no LUT for the right camera


def test_real_robotcar_outside_ins_range(real):
    trav, sdk, _ = real
    (trav / "stereo.timestamps").write_text(f"{T0 + 30_000} 1\n{T0 + 500_000} 1\n")
    for cam in ("left", "right"):
        shutil.copy(
            next((trav / "stereo" / cam).iterdir()), trav / "stereo" / cam / f"{T0 + 500_000}.png"
        )
    with pytest.raises(DataError, match=r"ins.csv: .*outside the recorded range"):
        Traversal.open(trav, models=sdk / "models")
    t = Traversal.open(trav, models=sdk / "models", outside="clamp")
    np.testing.assert_allclose(t.poses[1], expected_camera_pose(T0 + 100_000), atol=1e-9)


# --- bad input: each a DataError naming the file and (where there is one) the line ----------------


def corrupt(t, what):
    p = t.path
    if what == "missing image":
        (p / "stereo" / "right" / f"{t.timestamps[2]}.png").unlink()
        return "stereo/right", "missing, first"
    if what == "timestamps disagree":
        with open(p / "stereo.timestamps", "a") as f:
            f.write(f"{t.timestamps[-1] + 1} 1\n")
        return "stereo/left", "listed in stereo.timestamps are missing"
    if what == "truncated csv":
        text = (p / "gps" / "ins.csv").read_text()
        (p / "gps" / "ins.csv").write_text(text[: text.rindex(",", 0, len(text) - 40)])
        return "ins.csv:6", "truncated row"
    if what == "malformed csv":
        lines = (p / "gps" / "ins.csv").read_text().splitlines()
        cols = lines[2].split(",")
        cols[5] = "5735x00.0"  # northing
        lines[2] = ",".join(cols)
        (p / "gps" / "ins.csv").write_text("\n".join(lines) + "\n")
        return "ins.csv:3", "malformed value"
    if what == "nan pose":
        lines = (p / "gps" / "ins.csv").read_text().splitlines()
        cols = lines[4].split(",")
        cols[14] = "nan"
        lines[4] = ",".join(cols)
        (p / "gps" / "ins.csv").write_text("\n".join(lines) + "\n")
        return "ins.csv:5", "NaN"
    if what == "unknown camera model":
        (p / "models" / "stereo_wide_left.txt").write_text("1 2 3\n")
        return "stereo_wide_left.txt", "unknown or malformed camera model"
    if what == "missing models":
        shutil.rmtree(p / "models")
        return "models", "needs the SDK's models/ folder"
    if what == "bad timestamps line":
        (p / "stereo.timestamps").write_text(f"{t.timestamps[0]}\n")
        return "stereo.timestamps:1", "malformed line"
    raise AssertionError(what)


BAD = [
    "missing image",
    "timestamps disagree",
    "truncated csv",
    "malformed csv",
    "nan pose",
    "unknown camera model",
    "missing models",
    "bad timestamps line",
]


@pytest.mark.parametrize("what", BAD)
def test_bad_input_is_a_clear_error(traversal, what):
    t, _ = traversal
    where, problem = corrupt(t, what)
    with pytest.raises(DataError) as e:
        Traversal.open(t.path)
    assert where in str(e.value) and problem in str(e.value)


def test_corrupt_image_names_the_file(traversal):
    t, _ = traversal
    t.image_path(1).write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DataError, match=rf"{t.timestamps[1]}.png: unreadable or corrupt image"):
        t.image(1)


def test_cli_reports_bad_input_and_exits_non_zero(traversal):
    t, _ = traversal
    ok = subprocess.run(
        [sys.executable, "-m", "structvpr", "info", str(t.path), "--check-images"],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0 and "frames: 5" in ok.stdout
    corrupt(t, "nan pose")
    bad = subprocess.run(
        [sys.executable, "-m", "structvpr", "info", str(t.path)], capture_output=True, text=True
    )
    assert bad.returncode == 2
    assert "ins.csv:5" in bad.stderr and "NaN" in bad.stderr and "Traceback" not in bad.stderr


def test_every_command_has_help(capsys):
    from structvpr.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ["generate", "reconstruct", "voxelize", "train", "evaluate", "demo", "info"]:
        with pytest.raises(SystemExit) as exit_:  # in this process: a new one each takes seconds
            build_parser().parse_args([name, "--help"])
        assert exit_.value.code == 0 and "usage: structvpr " + name in capsys.readouterr().out, name
        assert name in sub.choices
    # and once as a user runs it: `python -m structvpr`
    r = subprocess.run(
        [sys.executable, "-m", "structvpr", "train", "--help"], capture_output=True, text=True
    )
    assert r.returncode == 0 and "usage: structvpr train" in r.stdout
