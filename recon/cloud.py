"""What every backend writes to `<traversal>/recon/<backend>/`: points with their observing
keyframe, estimated poses per frame, and a quality report.

    points.npz   xyz (P, 3) float64 world metres (float32 would lose millimetres 100 km from
                 the origin); keyframe (P,) int32 frame index of the keyframe that observed
                 each point, ascending
    poses.npz    timestamps (F,) int64 us; poses (F, 4, 4) float64 camera-to-world; valid (F,) bool
                 (False where tracking was lost); keyframes (K,) int32 frame indices, ascending
    report.json  quality report (recon.quality)
"""

import dataclasses
import json
from pathlib import Path

import numpy as np

from core.errors import DataError
from core.files import read_npz, write_json, write_npz


@dataclasses.dataclass
class Reconstruction:
    xyz: np.ndarray
    keyframe: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray
    valid: np.ndarray
    keyframes: np.ndarray

    def __post_init__(self):
        self.xyz = np.asarray(self.xyz, np.float64).reshape(-1, 3)
        self.keyframe = np.asarray(self.keyframe, np.int32).ravel()
        order = np.argsort(self.keyframe, kind="stable")
        self.xyz, self.keyframe = self.xyz[order], self.keyframe[order]
        self.timestamps = np.asarray(self.timestamps, np.int64)
        self.poses = np.asarray(self.poses, np.float64).reshape(-1, 4, 4)
        self.valid = np.asarray(self.valid, bool)
        self.keyframes = np.unique(np.asarray(self.keyframes, np.int32))
        n = len(self.timestamps)
        if len(self.poses) != n or len(self.valid) != n or len(self.xyz) != len(self.keyframe):
            raise ValueError("reconstruction arrays disagree in length")

    def points_between(self, first, last):
        """World points observed by keyframes with frame index in [first, last]."""
        lo = np.searchsorted(self.keyframe, first, side="left")
        hi = np.searchsorted(self.keyframe, last, side="right")
        return self.xyz[lo:hi]

    def save(self, folder, report):
        """Writes points, poses and report atomically; report.json last, as the completion mark."""
        folder = Path(folder)
        write_npz(folder / "points.npz", xyz=self.xyz, keyframe=self.keyframe)
        write_npz(
            folder / "poses.npz",
            timestamps=self.timestamps,
            poses=self.poses,
            valid=self.valid,
            keyframes=self.keyframes,
        )
        write_json(folder / "report.json", report)

    @classmethod
    def load(cls, folder):
        folder = Path(folder)
        if not (folder / "report.json").exists():
            raise DataError(
                folder,
                "no finished reconstruction here (report.json missing); "
                "run `structvpr reconstruct` first",
            )
        points, poses = folder / "points.npz", folder / "poses.npz"
        p = read_npz(points, "points file", xyz=("fi", (None, 3)), keyframe=("iu", (None,)))
        q = read_npz(
            poses,
            "poses file",
            timestamps=("iu", (None,)),
            poses=("f", (None, 4, 4)),
            valid=("b", (None,)),
            keyframes=("iu", (None,)),
        )
        n = len(q["timestamps"])
        _check(points, len(p["keyframe"]) == len(p["xyz"]), "xyz and keyframe differ in length")
        _check(points, np.isfinite(p["xyz"]).all(), "NaN or infinite points")
        _check(
            points,
            ((p["keyframe"] >= 0) & (p["keyframe"] < n)).all(),
            f"a keyframe outside 0..{n - 1}",
        )
        _check(
            poses,
            len(q["poses"]) == n and len(q["valid"]) == n,
            "poses, valid and timestamps differ in length",
        )
        _check(poses, (np.diff(q["timestamps"]) > 0).all(), "timestamps not increasing")
        _check(
            poses,
            np.isfinite(q["poses"][q["valid"]]).all(),
            "NaN or infinite poses of tracked frames",
        )
        _check(
            poses,
            ((q["keyframes"] >= 0) & (q["keyframes"] < n)).all(),
            f"a keyframe outside 0..{n - 1}",
        )
        return cls(p["xyz"], p["keyframe"], q["timestamps"], q["poses"], q["valid"], q["keyframes"])


def _check(path, ok, problem):
    if not ok:
        raise DataError(path, problem)


def load_report(folder):
    path = Path(folder) / "report.json"
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as e:  # ValueError: bad JSON, or bytes that are not text
        raise DataError(path, f"unreadable report: {e}") from None
    if not isinstance(report, dict):
        raise DataError(path, f"not a report: a JSON {type(report).__name__}, not an object")
    return report
