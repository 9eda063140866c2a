"""The writer of a traversal (`TraversalWriter`): the simulator's frames appended one by one,
each file written atomically and each frame journalled after its files, so that an interrupted
writer resumes; `close()` writes the index files."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import yaml

from core import frames
from core.errors import DataError
from core.files import remove_temporaries, write_json, write_text

from .images import DEPTH_SCALE, encode_png, mosaic_gbrg
from .index import write_timestamps
from .journal import JOURNAL, append_journal, journal_line, read_journal
from .poses import write_pose_files
from .reader import Traversal
from .sdk import CAMERAS, MODEL_NAMES, XB3_WIDE_BASELINE, CameraModel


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
            "".join(journal_line(t, p) for t, p in zip(self.timestamps, self.poses)),
        )

    @property
    def num_frames(self):
        return len(self.timestamps)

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
            encode_png(self.path / "stereo" / cam / f"{timestamp}.png", px)
        if depth is not None:
            for cam, d in zip(CAMERAS, depth):
                d = np.asarray(d, dtype=np.float64) * DEPTH_SCALE
                d = np.where(np.isfinite(d) & (d < 65535.5), np.round(d), 0).astype(np.uint16)
                encode_png(self.path / "sim" / "depth" / cam / f"{timestamp}.png", d)
        for name, pair in (masks or {}).items():
            for cam, m in zip(CAMERAS, pair):
                encode_png(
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
        append_journal(self.path, timestamp, pose)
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
        # vehicle poses: the INS of the simulator sits at the stereo camera (extrinsics are zero)
        V = np.stack(self.poses) @ frames.invert_se3(frames.T_VEHICLE_CAMERA)
        write_pose_files(self.path, self.timestamps, V, self.origin, self.utm_zone)
        write_timestamps(self.path, np.array(self.timestamps, dtype=np.int64))
