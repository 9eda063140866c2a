"""The RobotCar SDK's text formats: camera models (models/<name>.txt, with the distortion LUT
beside), extrinsics (extrinsics/<sensor>.txt) and the CSV files of poses (gps/ins.csv, rtk.csv,
vo/vo.csv), each read with checks that name the file and the line of what is wrong."""

import csv
import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np

from core import frames
from core.errors import DataError
from core.files import write_text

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
RTK_COLUMNS = [c for c in INS_COLUMNS if c != "ins_status"]  # rtk.csv: the same, unflagged


def num(v):
    """A float as text that reads back to the same double."""
    return repr(float(v))


def read_text(path):
    """The text of a file; a DataError naming it where it is not UTF-8 (a damaged file)."""
    try:
        return Path(path).read_text()
    except UnicodeDecodeError as e:
        raise DataError(path, f"not a text file (byte {e.start} is not UTF-8)") from None


def int64(text):
    """int(text), refused (ValueError) beyond the int64 that every array of timestamps holds."""
    value = int(text)
    if not -(2**63) <= value < 2**63:
        raise ValueError(f"{text!r} is out of range")
    return value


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
        rows = [line.split() for line in read_text(path).splitlines() if line.strip()]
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
        lines = [" ".join(map(num, (self.fx, self.fy, self.cx, self.cy)))]
        lines += [" ".join(map(num, row)) for row in self.G_camera_image]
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
    values = read_text(path).split()
    try:
        if len(values) != 6:
            raise ValueError(f"expected 6 numbers 'x y z roll pitch yaw', got {len(values)}")
        return frames.build_se3([float(v) for v in values])
    except ValueError as e:
        raise DataError(path, str(e), line=1) from None


def read_csv(path, columns, parse, exact_header=True):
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


def parse_ins(row):
    return (
        int64(row[0]),
        float(row[5]),
        float(row[6]),
        float(row[7]),
        float(row[12]),
        float(row[13]),
        float(row[14]),
    )


def parse_rtk(row):
    # rtk.csv: northing/easting/down in columns 4:7, roll/pitch/yaw in 11:14 (ROBOTCAR.md §4).
    return (
        int64(row[0]),
        float(row[4]),
        float(row[5]),
        float(row[6]),
        float(row[11]),
        float(row[12]),
        float(row[13]),
    )


def parse_vo(row):
    return (int64(row[0]), int64(row[1]), *(float(v) for v in row[2:8]))
