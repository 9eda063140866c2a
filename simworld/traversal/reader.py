"""A traversal read from disk (`Traversal`), synthetic or a real RobotCar one, and a dataset of
them read with one world origin (`open_dataset`)."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from core import frames
from core.errors import DataError

from .images import DEPTH_SCALE, demosaic_gbrg, read_png
from .index import read_sim_meta, read_tags, read_timestamps
from .journal import JOURNAL
from .poses import read_absolute_poses, read_vo_poses
from .sdk import CAMERAS, MODEL_NAMES, XB3_WIDE_BASELINE, CameraModel, read_extrinsic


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
        self.sim_meta = read_sim_meta(self.path)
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
        self.timestamps = read_timestamps(self.path)
        self.tags = read_tags(self.path)
        if origin is None:
            origin = self.sim_meta.get("origin")
        self.origin = None if origin is None else np.asarray(origin, dtype=np.float64)
        self._outside = outside  # image times outside the pose record: "error" or "clamp"
        self.poses = self._read_poses(pose_source)

    @classmethod
    def open(cls, path, models=None, **kw):
        """Reads a traversal; `models` is the SDK's models/ folder for real RobotCar data."""
        return cls(path, models, **kw)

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
        img = read_png(path)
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
                h, w = read_png(self.image_path(0)).shape[:2]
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
        d = read_png(path)
        if d.dtype != np.uint16 or d.ndim != 2:
            raise DataError(
                path, f"depth must be a 16-bit single-channel PNG, got {d.dtype} {d.shape}"
            )
        self._check_size(path, d)
        return d.astype(np.float32) / DEPTH_SCALE

    def mask(self, i, camera="left", name="transient"):
        """A ground-truth mask (e.g. transient objects: snowflakes, moved cars); sim only."""
        return read_png(self._sim_file(f"masks/{name}", camera, i)) > 0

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
        G_world_ins, self.origin = read_absolute_poses(
            self.path, source, self.timestamps, self.origin, self._outside
        )
        # RTK solutions are of the INS as well (the SDK chains both through extrinsics/ins.txt)
        return G_world_ins @ frames.invert_se3(self._extrinsic("ins"))

    def _vo_poses(self):
        """The VO poses, anchored at the INS pose of the first frame when ins.csv is there,
        else at the identity."""
        rel = read_vo_poses(self.path, self.timestamps, self._outside)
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
