"""One drive ("traversal") on disk in the Oxford RobotCar layout: the writer the simulator uses
and the reader every later stage uses, for synthetic and real RobotCar traversals alike.

    t = Traversal.open("dataset/2014-12-09-13-21-02", models="robotcar-sdk/models")
    t.timestamps, t.poses            # int64 us; N x 4 x 4 left camera (OpenCV) -> world (NED m)
    t.image(0, "left")               # H x W x 3 uint8 RGB, demosaiced (and undistorted for real data)

    w = Traversal.create("dataset/2020-06-21-12-00-00", K=K, image_size=(640, 480), origin=...)
    w.append(timestamp_us, pose, left_rgb, right_rgb, depth=(dl, dr))
    t = w.close()

Layout (DESIGN.md "The traversal on disk"): stereo.timestamps, stereo/{left,right}/<us>.png
(Bayer GBRG), gps/ins.csv, vo/vo.csv, tags.yaml, models/ (SDK text format, with
models/extrinsics/), sim/ (meta.json, depth/{left,right}/<us>.png in uint16 millimetres,
masks/<name>/{left,right}/<us>.png). Importing this module does not import the simulator.
"""

import csv
import dataclasses
import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import yaml

from core import frames
from core.errors import DataError, WriteError
from core.files import remove_temporaries, write_bytes, write_json, write_text

CAMERAS = ("left", "right")
# The SDK's camera model for each stereo folder (python/camera_model.py).
MODEL_NAMES = {"left": "stereo_wide_left", "right": "stereo_wide_right"}
XB3_WIDE_BASELINE = 0.24  # metres, Bumblebee XB3 outer pair
INS_COLUMNS = [
    "timestamp",
    "ins_status",
    "latitude",
    "longitude",
    "altitude",
    "northing",
    "easting",
    "down",
    "utm_zone",
    "velocity_north",
    "velocity_east",
    "velocity_down",
    "roll",
    "pitch",
    "yaw",
]
VO_COLUMNS = ["source_timestamp", "destination_timestamp", "x", "y", "z", "roll", "pitch", "yaw"]
DEPTH_SCALE = 1000.0  # sim depth PNGs hold millimetres; 0 = no surface or beyond 65.535 m
JOURNAL = ".journal.csv"  # present while a traversal is being written
ORIGIN_GRID = 100_000.0  # default world origin: the 100 km UTM square of the first pose


# --- images ------------------------------------------------------------------------------------


def mosaic_gbrg(rgb):
    """The Bayer GBRG mosaic the Bumblebee XB3 records: rows G B G B... / R G R G..."""
    rgb = np.asarray(rgb)
    m = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    m[0::2, 0::2] = rgb[0::2, 0::2, 1]
    m[0::2, 1::2] = rgb[0::2, 1::2, 2]
    m[1::2, 0::2] = rgb[1::2, 0::2, 0]
    m[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return m


# OpenCV names Bayer codes by the second row: GBRG is COLOR_BayerGR2RGB. "bilinear" is what the
# RobotCar SDK does; "vng" (variable number of gradients) gave recon.stereo_dso's stereo less
# biased disparities on the simulator's renders
DEMOSAIC = {"bilinear": cv2.COLOR_BayerGR2RGB, "vng": cv2.COLOR_BayerGR2RGB_VNG}


def demosaic_gbrg(mosaic, method="bilinear"):
    if method not in DEMOSAIC:
        raise ValueError(f"demosaic {method!r} is none of {sorted(DEMOSAIC)}")
    return cv2.cvtColor(mosaic, DEMOSAIC[method])


def _num(v):
    """A float as text that reads back to the same double."""
    return repr(float(v))


def _encode_png(path, array):
    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise DataError(path, "could not encode PNG")
    write_bytes(path, buf.tobytes())


def _read_text(path):
    """The text of a file; a DataError naming it where it is not UTF-8 (a damaged file)."""
    try:
        return Path(path).read_text()
    except UnicodeDecodeError as e:
        raise DataError(path, f"not a text file (byte {e.start} is not UTF-8)") from None


def _int64(text):
    """int(text), refused (ValueError) beyond the int64 that every array of timestamps holds."""
    value = int(text)
    if not -(2**63) <= value < 2**63:
        raise ValueError(f"{text!r} is out of range")
    return value


def _read_png(path, flags=cv2.IMREAD_UNCHANGED):
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "image missing")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DataError(path, "unreadable or corrupt image")
    return img


# --- the SDK's text formats -----------------------------------------------------------------------


@dataclasses.dataclass
class CameraModel:
    """A camera model of the SDK: intrinsics and G_camera_image (OpenCV image frame -> the
    x-forward camera frame, which for the stereo camera is the vehicle frame)."""

    fx: float
    fy: float
    cx: float
    cy: float
    G_camera_image: np.ndarray
    lut: np.ndarray | None = None  # N x 2 (x, y) source pixel of each undistorted pixel

    @property
    def K(self):
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def read(cls, models_dir, name):
        path = Path(models_dir) / f"{name}.txt"
        if not path.is_file():
            raise DataError(
                path, f"camera model {name!r} not found (give the SDK's models/ folder)"
            )
        rows = [line.split() for line in _read_text(path).splitlines() if line.strip()]
        try:
            if len(rows) < 5 or len(rows[0]) != 4 or any(len(r) != 4 for r in rows[1:5]):
                raise ValueError("expected 'fx fy cx cy' then a 4x4 G_camera_image")
            fx, fy, cx, cy = (float(v) for v in rows[0])
            G = np.array([[float(v) for v in r] for r in rows[1:5]])
        except ValueError as e:
            raise DataError(path, f"unknown or malformed camera model: {e}") from None
        if not np.all(np.isfinite(G)) or not all(map(math.isfinite, (fx, fy, cx, cy))):
            raise DataError(path, "camera model holds non-finite values")
        model = cls(fx, fy, cx, cy, G)
        lut_path = Path(models_dir) / f"{name}_distortion_lut.bin"
        if lut_path.is_file():
            lut = np.fromfile(lut_path, dtype=np.float64)
            if lut.size % 2:
                raise DataError(lut_path, "distortion LUT has an odd number of values")
            model.lut = lut.reshape(2, lut.size // 2).T
        return model

    def write(self, models_dir, name):
        lines = [" ".join(map(_num, (self.fx, self.fy, self.cx, self.cy)))]
        lines += [" ".join(map(_num, row)) for row in self.G_camera_image]
        write_text(Path(models_dir) / f"{name}.txt", "\n".join(lines) + "\n")

    def undistort(self, rgb, path):
        if self.lut is None:
            return rgb
        h, w = rgb.shape[:2]
        if self.lut.shape[0] != h * w:
            raise DataError(
                path, f"image is {w}x{h} but the distortion LUT has {self.lut.shape[0]} entries"
            )
        map_x = self.lut[:, 0].reshape(h, w).astype(np.float32)
        map_y = self.lut[:, 1].reshape(h, w).astype(np.float32)
        return cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def read_extrinsic(path):
    """extrinsics/<sensor>.txt: one line 'x y z roll pitch yaw' -> 4x4 (sensor -> vehicle)."""
    path = Path(path)
    values = _read_text(path).split()
    try:
        if len(values) != 6:
            raise ValueError(f"expected 6 numbers 'x y z roll pitch yaw', got {len(values)}")
        return frames.build_se3([float(v) for v in values])
    except ValueError as e:
        raise DataError(path, str(e), line=1) from None


def _read_csv(path, columns, parse, exact_header=True):
    """Rows of a RobotCar CSV with a header, each turned into a tuple by `parse(row)`; every
    malformed line is an error naming the file and the line. exact_header=False checks only
    the first name and the number of columns (rtk.csv's names are not documented)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file missing")
    out = []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader, None)
            if header is None:
                raise DataError(path, "empty file (no header)", line=1)
            names = [h.strip() for h in header[: len(columns)]]
            if len(header) < len(columns) or (
                names != columns if exact_header else names[0] != columns[0]
            ):
                raise DataError(
                    path, f"unexpected header; expected columns {','.join(columns)}", line=1
                )
            for row in reader:
                line = reader.line_num
                if not row:
                    continue
                if len(row) < len(columns):
                    raise DataError(
                        path, f"truncated row: {len(row)} of {len(columns)} columns", line=line
                    )
                try:
                    out.append(parse(row))
                except ValueError as e:
                    raise DataError(path, f"malformed value: {e}", line=line) from None
                if not all(math.isfinite(v) for v in out[-1][1:] if isinstance(v, float)):
                    raise DataError(path, "NaN or infinite value in a pose", line=line)
        except (UnicodeDecodeError, csv.Error) as e:  # a damaged file: bytes that are not text
            raise DataError(path, f"not a CSV text file: {e}", line=reader.line_num + 1) from None
    if not out:
        raise DataError(path, "no data rows")
    return out


def _parse_ins(row):
    return (
        _int64(row[0]),
        float(row[5]),
        float(row[6]),
        float(row[7]),
        float(row[12]),
        float(row[13]),
        float(row[14]),
    )


def _parse_rtk(row):
    # rtk.csv: northing/easting/down in columns 4:7, roll/pitch/yaw in 11:14 (ROBOTCAR.md §4).
    return (
        _int64(row[0]),
        float(row[4]),
        float(row[5]),
        float(row[6]),
        float(row[11]),
        float(row[12]),
        float(row[13]),
    )


def _parse_vo(row):
    return (_int64(row[0]), _int64(row[1]), *(float(v) for v in row[2:8]))


RTK_COLUMNS = [
    "timestamp",
    "latitude",
    "longitude",
    "altitude",
    "northing",
    "easting",
    "down",
    "utm_zone",
    "velocity_north",
    "velocity_east",
    "velocity_down",
    "roll",
    "pitch",
    "yaw",
]


# --- the traversal ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Frame:
    traversal: "Traversal"
    index: int
    timestamp: int
    pose: np.ndarray

    def image(self, camera="left"):
        return self.traversal.image(self.index, camera)


class Traversal:
    """A traversal read from disk. Poses are the left camera's (OpenCV axes) in the world frame:
    local north-east-down metres whose origin is `origin` (UTM northing, easting, down)."""

    def __init__(
        self, path, models=None, extrinsics=None, pose_source="ins", origin=None, outside="error"
    ):
        self.path = Path(path)
        self.name = self.path.name
        if not self.path.is_dir():
            raise DataError(self.path, "traversal folder not found")
        if (self.path / JOURNAL).exists():
            raise DataError(
                self.path,
                "incomplete traversal (interrupted while being written); "
                "run the command that wrote it again to resume",
            )
        self.sim_meta = self._read_sim_meta()
        self.has_sim = bool(self.sim_meta)
        self._models_dir = Path(models) if models else self.path / "models"
        if not self._models_dir.is_dir():
            raise DataError(
                self._models_dir,
                "no camera models: a real RobotCar traversal needs "
                "the SDK's models/ folder (models=... / --models)",
            )
        self._models = {c: CameraModel.read(self._models_dir, MODEL_NAMES[c]) for c in CAMERAS}
        self._extr_dir = self._find_extrinsics(extrinsics)
        self.timestamps = self._read_timestamps()
        self.tags = self._read_tags()
        if origin is None:
            origin = self.sim_meta.get("origin")
        self.origin = None if origin is None else np.asarray(origin, dtype=np.float64)
        self._outside = outside  # image times outside the pose record: "error" or "clamp"
        self.poses = self._read_poses(pose_source)

    def _read_sim_meta(self):
        path = self.path / "sim" / "meta.json"
        if not path.is_file():
            return {}
        try:
            meta = json.loads(_read_text(path))
        except json.JSONDecodeError as e:
            raise DataError(path, f"not valid JSON: {e}") from None
        if not isinstance(meta, dict):
            raise DataError(path, f"expected a JSON object, got {type(meta).__name__}")
        size, origin = meta.get("image_size"), meta.get("origin")
        if size is not None and not (
            isinstance(size, list)
            and len(size) == 2
            and all(isinstance(v, int) and v > 0 for v in size)
        ):
            raise DataError(path, f"image_size: expected [width, height], got {size!r:.60}")
        if origin is not None and not (
            isinstance(origin, list)
            and len(origin) == 3
            and all(isinstance(v, (int, float)) and math.isfinite(v) for v in origin)
        ):
            raise DataError(path, f"origin: expected three finite numbers, got {origin!r:.60}")
        return meta

    @classmethod
    def open(cls, path, models=None, **kw):
        """Reads a traversal; `models` is the SDK's models/ folder for real RobotCar data."""
        return cls(path, models, **kw)

    @staticmethod
    def create(path, **kw):
        """A TraversalWriter for a new traversal (or, with resume=True, an interrupted one)."""
        return TraversalWriter(path, **kw)

    # -- reading ---------------------------------------------------------------------------------
    def __len__(self):
        return len(self.timestamps)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i):
        return Frame(self, i, int(self.timestamps[i]), self.poses[i])

    def __repr__(self):
        return f"Traversal({str(self.path)!r}, {len(self)} frames)"

    def image_path(self, i, camera="left"):
        self._check_camera(camera)
        return self.path / "stereo" / camera / f"{int(self.timestamps[i])}.png"

    def image_version(self, i, camera="left"):
        """What image(i, camera) is made from: the file (path, modification time, size) and the
        camera models' folder; equal versions give equal images (for caches of them)."""
        path = self.image_path(i, camera)
        st = path.stat()
        return str(path), st.st_mtime_ns, st.st_size, str(self._models_dir)

    def image(self, i, camera="left", demosaic="bilinear"):
        """H x W x 3 uint8 RGB: demosaiced from the GBRG mosaic (or read as colour) by `demosaic`
        (a key of DEMOSAIC), then undistorted when the models folder has the SDK's LUT."""
        path = self.image_path(i, camera)
        img = _read_png(path)
        if img.ndim == 2:
            rgb = demosaic_gbrg(img, demosaic)
        elif img.ndim == 3 and img.shape[2] == 3:
            rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            raise DataError(path, f"unexpected image layout {img.shape}, {img.dtype}")
        if rgb.dtype != np.uint8:
            raise DataError(path, f"expected 8-bit pixels, got {rgb.dtype}")
        self._check_size(path, rgb)
        return self._models[camera].undistort(rgb, path)

    def intrinsics(self, camera="left"):
        self._check_camera(camera)
        return self._models[camera].K

    @property
    def image_size(self):
        """(width, height) of the images: the simulator's record of them, else the first left
        image's."""
        if not hasattr(self, "_size"):
            size = self.sim_meta.get("image_size")
            if size is None:
                h, w = _read_png(self.image_path(0)).shape[:2]
                size = (w, h)
            self._size = tuple(size)
        return self._size

    def _check_size(self, path, image):
        """A file of another size (a damaged or replaced one) would pass for a frame otherwise."""
        (w, h), (width, height) = image.shape[1::-1], self.image_size
        if (w, h) != (width, height):
            raise DataError(path, f"image is {w}x{h}, the traversal's are {width}x{height}")

    @property
    def T_left_right(self):
        """Right camera (OpenCV axes) -> left camera (OpenCV axes)."""
        Gl, Gr = self._models["left"].G_camera_image, self._models["right"].G_camera_image
        T = frames.invert_se3(Gl) @ Gr
        if np.allclose(T[:3, 3], 0.0):  # the SDK's models share one origin: use the XB3 baseline
            T[:3, 3] = (XB3_WIDE_BASELINE, 0.0, 0.0)
        return T

    @property
    def baseline(self):
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    def depth(self, i, camera="left"):
        """Ground-truth depth (metres along the optical axis, float32, 0 = none); sim only."""
        path = self._sim_file("depth", camera, i)
        d = _read_png(path)
        if d.dtype != np.uint16 or d.ndim != 2:
            raise DataError(
                path, f"depth must be a 16-bit single-channel PNG, got {d.dtype} {d.shape}"
            )
        self._check_size(path, d)
        return d.astype(np.float32) / DEPTH_SCALE

    def mask(self, i, camera="left", name="transient"):
        """A ground-truth mask (e.g. transient objects: snowflakes, moved cars); sim only."""
        return _read_png(self._sim_file(f"masks/{name}", camera, i)) > 0

    def _sim_file(self, kind, camera, i):
        self._check_camera(camera)
        if not self.has_sim:
            raise DataError(
                self.path, f"no sim/ folder: {kind} exists only for simulated traversals"
            )
        return self.path / "sim" / kind / camera / f"{int(self.timestamps[i])}.png"

    def _check_camera(self, camera):
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")

    # -- parsing ---------------------------------------------------------------------------------
    def _find_extrinsics(self, extrinsics):
        if extrinsics:
            if not Path(extrinsics).is_dir():
                raise DataError(extrinsics, "extrinsics folder not found")
            return Path(extrinsics)
        for d in (self._models_dir / "extrinsics", self._models_dir.parent / "extrinsics"):
            if d.is_dir():
                return d
        return None

    def _extrinsic(self, sensor):
        """sensor -> vehicle; identity when no extrinsics were given (the pose source is then
        taken to sit at the stereo camera)."""
        if self._extr_dir is None or not (self._extr_dir / f"{sensor}.txt").is_file():
            return np.eye(4)
        return read_extrinsic(self._extr_dir / f"{sensor}.txt")

    def _read_timestamps(self):
        path = self.path / "stereo.timestamps"
        if not path.is_file():
            raise DataError(path, "file missing (not a traversal folder?)")
        ts = []
        for n, line in enumerate(_read_text(path).splitlines(), 1):
            if not line.strip():
                continue
            tok = line.split()
            try:
                if len(tok) != 2:
                    raise ValueError(f"expected '<unix_us> <chunk>', got {line!r}")
                ts.append(_int64(tok[0]))
                int(tok[1])
            except ValueError as e:
                raise DataError(path, f"malformed line: {e}", line=n) from None
            if len(ts) > 1 and ts[-1] <= ts[-2]:
                raise DataError(path, "timestamps not strictly increasing", line=n)
        if not ts:
            raise DataError(path, "no frames")
        ts = np.array(ts, dtype=np.int64)
        for camera in CAMERAS:
            folder = self.path / "stereo" / camera
            if not folder.is_dir():
                raise DataError(folder, "image folder missing")
            present = {
                int(f[:-4]) for f in os.listdir(folder) if f.endswith(".png") and f[:-4].isdigit()
            }
            missing = [t for t in ts if t not in present]
            if missing:
                raise DataError(
                    folder,
                    f"{len(missing)} image(s) listed in {path.name} are missing, "
                    f"first {missing[0]}.png (an extracted chunk missing?)",
                )
        return ts

    def _read_tags(self):
        path = self.path / "tags.yaml"
        if not path.is_file():
            return []
        try:
            tags = yaml.safe_load(_read_text(path)) or []
        except yaml.YAMLError as e:
            raise DataError(path, f"not valid YAML: {e}") from None
        if not isinstance(tags, list):
            raise DataError(path, "expected a YAML list of tags")
        return [str(t) for t in tags]

    def _read_poses(self, pose_source):
        if pose_source in ("ins", "rtk"):
            G_world_vehicle = self._absolute_poses(pose_source)
        elif pose_source == "vo":
            G_world_vehicle = self._vo_poses()
        else:
            raise ValueError(f"pose_source must be ins, rtk or vo, got {pose_source!r}")
        G_vehicle_cam = self._extrinsic("stereo") @ self._models["left"].G_camera_image
        return G_world_vehicle @ G_vehicle_cam

    def _absolute_poses(self, source):
        if source == "ins":
            path = self.path / "gps" / "ins.csv"
            rows = _read_csv(path, INS_COLUMNS, _parse_ins)
        else:
            path = next(
                (p for p in (self.path / "rtk.csv", self.path / "gps" / "rtk.csv") if p.is_file()),
                self.path / "rtk.csv",
            )
            rows = _read_csv(path, RTK_COLUMNS, _parse_rtk, exact_header=False)
        rows = np.array(rows, dtype=object)
        t = rows[:, 0].astype(np.int64)
        v = rows[:, 1:].astype(np.float64)
        if self.origin is None:
            self.origin = np.array(
                [
                    math.floor(v[0, 0] / ORIGIN_GRID) * ORIGIN_GRID,
                    math.floor(v[0, 1] / ORIGIN_GRID) * ORIGIN_GRID,
                    0.0,
                ]
            )
        v[:, :3] -= self.origin
        keep = np.concatenate([[True], np.diff(t) > 0])  # repeated samples would divide 0 by 0
        if np.any(np.diff(t[keep]) < 0):
            i = int(np.argmax(np.diff(t) < 0))
            raise DataError(path, "timestamps go backwards", line=i + 3)
        P = np.stack([frames.build_se3(r) for r in v[keep]])
        try:
            G_world_sensor = frames.interpolate_poses(
                t[keep], P, self.timestamps, self._outside, source=str(path)
            )
        except ValueError as e:
            raise DataError(path, f"{e} (stereo.timestamps needs poses there)") from None
        # RTK solutions are of the INS as well (the SDK chains both through extrinsics/ins.txt)
        return G_world_sensor @ frames.invert_se3(self._extrinsic("ins"))

    def _vo_poses(self):
        """Relative VO poses chained (abs = abs_prev @ rel, indexed by source time), anchored at
        the INS pose of the first frame when ins.csv is there, else at the identity."""
        path = self.path / "vo" / "vo.csv"
        rows = _read_csv(path, VO_COLUMNS, _parse_vo)
        t = [rows[0][1]]
        P = [np.eye(4)]
        for src, dst, *xyzrpy in rows:
            t.append(src)
            P.append(P[-1] @ frames.build_se3(xyzrpy))
        try:
            rel = frames.interpolate_poses(
                t, np.stack(P), self.timestamps, self._outside, source=str(path)
            )
        except ValueError as e:
            raise DataError(path, str(e)) from None
        rel = frames.invert_se3(rel[0]) @ rel
        anchor = np.eye(4)
        if (self.path / "gps" / "ins.csv").is_file():
            anchor = self._absolute_poses("ins")[0]
        elif self.origin is None:
            self.origin = np.zeros(3)
        return anchor @ rel


def open_dataset(path, models=None, **kw):
    """Every traversal folder of a dataset (sorted by name), read with one shared world origin
    so that poses of different traversals compare directly."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(path, "dataset folder not found")
    folders = sorted(
        p
        for p in path.iterdir()
        if p.is_dir() and ((p / "stereo.timestamps").exists() or (p / JOURNAL).exists())
    )
    if not folders:
        raise DataError(path, "no traversals (folders with stereo.timestamps) in the dataset")
    first = Traversal.open(folders[0], models, **kw)
    kw["origin"] = first.origin
    return [first] + [Traversal.open(f, models, **kw) for f in folders[1:]]


# --- writing ------------------------------------------------------------------------------------


def read_journal(folder):
    """[(timestamp, pose)] of the whole lines of the journal of a traversal being written in
    `folder` (empty where it has none), up to a line cut short by an interruption."""
    path = Path(folder) / JOURNAL
    out = []
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        values = line.split()
        if len(values) != 17:  # a line cut short by the interruption
            break
        out.append((int(values[0]), np.array([float(v) for v in values[1:]]).reshape(4, 4)))
    return out


class TraversalWriter:
    """Appends frames to a traversal being written. Every file is written atomically and each
    frame is recorded in a journal after its files, so an interrupted writer resumes at the
    first frame it had not finished; `close()` writes the index files and removes the journal."""

    def __init__(
        self,
        path,
        K,
        image_size,
        baseline=XB3_WIDE_BASELINE,
        tags=(),
        origin=(0.0, 0.0, 0.0),
        utm_zone="30U",
        sim_meta=None,
        resume=False,
        bayer=True,
    ):
        self.path = Path(path)
        self.image_size = tuple(int(v) for v in image_size)
        self.origin = np.asarray(origin, dtype=np.float64)
        self.utm_zone = utm_zone
        self.bayer = bayer
        self.timestamps, self.poses = [], []
        self.complete = (self.path / "stereo.timestamps").exists() and not (
            self.path / JOURNAL
        ).exists()
        exists = self.complete or (self.path / JOURNAL).exists()
        if exists and not resume:
            raise DataError(self.path, "traversal already exists (resume=True to continue it)")
        K = np.asarray(K, dtype=np.float64)
        G_left = frames.T_VEHICLE_CAMERA
        G_right = G_left.copy()
        G_right[:3, 3] = (0.0, baseline, 0.0)  # the right camera sits `baseline` to the right
        models = {
            "left": CameraModel(K[0, 0], K[1, 1], K[0, 2], K[1, 2], G_left),
            "right": CameraModel(K[0, 0], K[1, 1], K[0, 2], K[1, 2], G_right),
        }
        meta = dict(sim_meta) if sim_meta is not None else None
        if meta is not None:
            meta.update(
                origin=self.origin.tolist(),
                utm_zone=utm_zone,
                image_size=list(self.image_size),
                K=K.tolist(),
                baseline=float(baseline),
                depth_scale=DEPTH_SCALE,
            )
        if exists:
            self._check_same(models, meta)
            self._load_progress()
            return
        self.path.mkdir(parents=True, exist_ok=True)
        write_text(self.path / JOURNAL, "")
        for cam, model in models.items():
            model.write(self.path / "models", MODEL_NAMES[cam])
        for sensor in ("stereo", "ins"):  # the simulator's INS sits at the stereo camera
            write_text(self.path / "models" / "extrinsics" / f"{sensor}.txt", "0 0 0 0 0 0\n")
        write_text(self.path / "tags.yaml", yaml.safe_dump(list(tags), default_flow_style=False))
        if meta is not None:
            write_json(self.path / "sim" / "meta.json", meta)

    def _check_same(self, models, meta):
        for cam, model in models.items():
            old = CameraModel.read(self.path / "models", MODEL_NAMES[cam])
            if not (
                np.allclose(old.K, model.K)
                and np.allclose(old.G_camera_image, model.G_camera_image)
            ):
                raise DataError(self.path / "models", f"resuming with a different {cam} camera")
        old_meta = self.path / "sim" / "meta.json"
        if (
            meta is not None
            and old_meta.is_file()
            and json.loads(old_meta.read_text()) != json.loads(json.dumps(meta))
        ):
            raise DataError(old_meta, "resuming with different simulation settings")

    def _load_progress(self):
        if self.complete:
            t = Traversal.open(self.path, origin=self.origin)
            self.timestamps, self.poses = list(t.timestamps), list(t.poses)
            return
        remove_temporaries(self.path)  # files a killed writer had not finished
        for ts, pose in read_journal(self.path):
            if not all((self.path / "stereo" / c / f"{ts}.png").is_file() for c in CAMERAS):
                break
            self.timestamps.append(ts)
            self.poses.append(pose)
        # rewrite the journal without a torn tail
        write_text(
            self.path / JOURNAL,
            "".join(self._journal_line(t, p) for t, p in zip(self.timestamps, self.poses)),
        )

    @property
    def num_frames(self):
        return len(self.timestamps)

    @staticmethod
    def _journal_line(ts, pose):
        return f"{ts} " + " ".join(map(_num, np.asarray(pose).ravel())) + "\n"

    def append(self, timestamp, pose, left, right, depth=None, masks=None):
        """One stereo frame: pose = left camera (OpenCV) -> world (local NED), images H x W x 3
        uint8 RGB, depth = (left, right) metres, masks = {name: (left, right)} booleans."""
        if self.complete:
            raise DataError(self.path, "traversal is complete; nothing more can be appended")
        timestamp = int(timestamp)
        if self.timestamps and timestamp <= self.timestamps[-1]:
            raise ValueError(f"timestamps must increase: {timestamp} after {self.timestamps[-1]}")
        pose = np.asarray(pose, dtype=np.float64)
        R = pose[:3, :3]
        if (
            pose.shape != (4, 4)
            or not np.all(np.isfinite(pose))
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            or np.linalg.det(R) < 0
        ):
            raise ValueError(f"frame {timestamp}: pose is not a finite rigid transform")
        w, h = self.image_size
        for cam, img in zip(CAMERAS, (left, right)):
            if img.shape != (h, w, 3) or img.dtype != np.uint8:
                raise ValueError(
                    f"frame {timestamp}: {cam} image is {img.shape} {img.dtype}, "
                    f"expected ({h}, {w}, 3) uint8"
                )
            px = mosaic_gbrg(img) if self.bayer else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
            _encode_png(self.path / "stereo" / cam / f"{timestamp}.png", px)
        if depth is not None:
            for cam, d in zip(CAMERAS, depth):
                d = np.asarray(d, dtype=np.float64) * DEPTH_SCALE
                d = np.where(np.isfinite(d) & (d < 65535.5), np.round(d), 0).astype(np.uint16)
                _encode_png(self.path / "sim" / "depth" / cam / f"{timestamp}.png", d)
        for name, pair in (masks or {}).items():
            for cam, m in zip(CAMERAS, pair):
                _encode_png(
                    self.path / "sim" / "masks" / name / cam / f"{timestamp}.png",
                    np.asarray(m, dtype=bool).astype(np.uint8) * 255,
                )
        self._record(timestamp, pose)

    def adopt(self, part, timestamp, pose):
        """Appends a frame that another writer of the same settings wrote into the folder `part`
        (a segment of this traversal rendered apart, simworld.generate): its files are moved
        here, not encoded again, so the frame is byte for byte what `append` would have written.
        A frame interrupted half-moved is adopted again: files already here are not looked for."""
        if self.complete:
            raise DataError(self.path, "traversal is complete; nothing more can be appended")
        timestamp, part = int(timestamp), Path(part)
        if self.timestamps and timestamp <= self.timestamps[-1]:
            raise ValueError(f"timestamps must increase: {timestamp} after {self.timestamps[-1]}")
        folders = [Path("stereo") / c for c in CAMERAS]
        folders += [
            Path("sim", "depth", c) for c in CAMERAS if (part / "sim" / "depth" / c).is_dir()
        ]
        if (part / "sim" / "masks").is_dir():
            folders += [
                Path("sim", "masks", m.name, c)
                for m in sorted((part / "sim" / "masks").iterdir())
                if m.is_dir()
                for c in CAMERAS
            ]
        for folder in folders:
            src, dst = part / folder / f"{timestamp}.png", self.path / folder / f"{timestamp}.png"
            if src.is_file():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
            elif not dst.is_file():
                raise DataError(src, "frame file missing from the segment")
        self._record(timestamp, np.asarray(pose, dtype=np.float64))

    def _record(self, timestamp, pose):
        """The frame's line in the journal, after its files: from then on it counts as written."""
        try:
            with open(self.path / JOURNAL, "a") as f:
                f.write(self._journal_line(timestamp, pose))
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:  # a line cut short is dropped on resume (read_journal)
            raise WriteError(self.path / JOURNAL, e.strerror or str(e)) from None
        self.timestamps.append(timestamp)
        self.poses.append(pose)

    def close(self):
        """Writes stereo.timestamps, gps/ins.csv and vo/vo.csv, ends the journal, and returns
        the traversal opened for reading."""
        if not self.complete:
            if not self.timestamps:
                raise DataError(self.path, "no frames were appended")
            self._write_index()
            os.unlink(self.path / JOURNAL)
            self.complete = True
        return Traversal.open(self.path, origin=self.origin)

    def _write_index(self):
        t = np.array(self.timestamps, dtype=np.int64)
        # vehicle poses: the INS of the simulator sits at the stereo camera (extrinsics are zero)
        V = np.stack(self.poses) @ frames.invert_se3(frames.T_VEHICLE_CAMERA)
        pos = V[:, :3, 3]
        if len(t) > 1:
            vel = np.gradient(pos, t / frames.US_PER_S, axis=0)
        else:
            vel = np.zeros_like(pos)
        ins = [",".join(INS_COLUMNS)]
        for ts, Vi, vi in zip(t, V, vel):
            x, y, z, roll, pitch, yaw = frames.se3_to_xyzrpy(Vi)
            north, east, down = frames.world_to_utm((x, y, z), self.origin)
            lat, lon = frames.utm_to_latlon(north, east, self.utm_zone)
            ins.append(
                ",".join(
                    [
                        str(ts),
                        "INS_SOLUTION_GOOD",
                        *map(_num, (lat, lon, -down, north, east, down)),
                        self.utm_zone,
                        *map(_num, vi),
                        *map(_num, (roll, pitch, yaw)),
                    ]
                )
            )
        vo = [",".join(VO_COLUMNS)]
        for i in range(1, len(t)):  # source = the newer frame, expressed in the previous one
            rel = frames.invert_se3(V[i - 1]) @ V[i]
            vo.append(",".join([str(t[i]), str(t[i - 1]), *map(_num, frames.se3_to_xyzrpy(rel))]))
        write_text(self.path / "gps" / "ins.csv", "\n".join(ins) + "\n")
        write_text(self.path / "vo" / "vo.csv", "\n".join(vo) + "\n")
        write_text(self.path / "stereo.timestamps", "".join(f"{ts} 1\n" for ts in t))
