"""Voxel grids of a point cloud in a box at a camera: binary occupancy, soft occupancy, point
count; and `GridSpec`, what a grid holds (kind, box, shape, keyframes per submap, source) and its
stable file name. Shared by recon (which stores a grid per frame) and simworld's environment
(which observes one).

The box is centred at the camera centre in the gravity-aligned frame of `core.frames.yaw_frame`
(x along the camera's heading, y to its right, z down along gravity). Grid index (i, j, k) covers
box-frame coordinates [-X/2 + i*dx, -X/2 + (i+1)*dx) and likewise for y and z: i grows forward,
j to the right, k downward (k = 0 is the top of the box).
"""

import dataclasses
import json
import re

import numpy as np

from core.config import Range
from core.frames import yaw_frame

KINDS = ("bo", "so", "ptc")
DEFAULT_BOX = (40.0, 40.0, 20.0)
DEFAULT_SHAPE = (96, 96, 48)
# what configs may ask for (recon.submaps, recon.export, the benchmark and the demo)
BOX_RANGE = Range(0.0, 1000.0, open_lo=True)  # metres
SHAPE_RANGE = Range(1, 1024)  # voxels per axis: flat indices are int32
KEYFRAMES_RANGE = Range(1, 10**4)  # keyframes per submap
_NAME = re.compile(r"^(bo|so|ptc)_b([\d.]+)x([\d.]+)x([\d.]+)_s(\d+)x(\d+)x(\d+)_n(\d+)_([\w.-]+)$")


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """What a grid holds; `name` is its stable file stem, e.g.
    bo_b40x40x20_s96x96x48_n10_stereo-dso."""

    kind: str = "bo"
    box: tuple[float, float, float] = DEFAULT_BOX
    shape: tuple[int, int, int] = DEFAULT_SHAPE
    keyframes: int = 10
    source: str = "stereo-dso"

    def __post_init__(self):
        object.__setattr__(self, "box", tuple(float(b) for b in self.box))
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        if self.kind not in KINDS:
            raise ValueError(f"grid kind {self.kind!r} is not one of {', '.join(KINDS)}")
        if len(self.box) != 3 or min(self.box) <= 0 or len(self.shape) != 3 or min(self.shape) < 1:
            raise ValueError(f"bad box {self.box} or shape {self.shape}")
        if self.keyframes < 1:
            raise ValueError(f"keyframes must be >= 1, got {self.keyframes}")
        if not re.fullmatch(r"[\w.-]+", self.source):
            raise ValueError(f"source {self.source!r} must be a backend name or 'gt'")

    @property
    def name(self):
        b = "x".join(f"{v:g}" for v in self.box)
        s = "x".join(str(v) for v in self.shape)
        return f"{self.kind}_b{b}_s{s}_n{self.keyframes}_{self.source}"

    @classmethod
    def from_name(cls, name):
        m = _NAME.match(name)
        if not m:
            raise ValueError(
                f"{name!r} is not a grid spec name like bo_b40x40x20_s96x96x48_n10_stereo-dso"
            )
        g = m.groups()
        return cls(
            g[0], tuple(float(v) for v in g[1:4]), tuple(int(v) for v in g[4:7]), int(g[7]), g[8]
        )

    def to_json(self):
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


def _check(kind, box, shape):
    if kind not in KINDS:
        raise ValueError(f"grid kind {kind!r} is not one of {', '.join(KINDS)}")
    box = np.asarray(box, dtype=np.float64)
    shape = tuple(int(s) for s in shape)
    if box.shape != (3,) or np.any(box <= 0):
        raise ValueError(f"box must be three positive sizes in metres, got {box.tolist()}")
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"shape must be three positive voxel counts, got {shape}")
    return box, shape


def to_box_frame(points, camera_pose):
    """Points (N, 3) in the world frame -> the gravity-aligned box frame of `camera_pose`."""
    T = yaw_frame(camera_pose)
    return (np.asarray(points, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]


def voxel_centres(index, camera_pose, box=DEFAULT_BOX, shape=DEFAULT_SHAPE):
    """World positions (N, 3) of the centres of voxels given by flat C-order indices: the inverse
    of the binning below (voxel i spans [i, i+1) in grid coordinates)."""
    box, shape = np.asarray(box, dtype=np.float64), tuple(int(s) for s in shape)
    cell = np.stack(np.unravel_index(np.asarray(index, dtype=np.int64), shape), axis=1)
    T = yaw_frame(camera_pose)
    return ((cell + 0.5) * (box / shape) - box / 2) @ T[:3, :3].T + T[:3, 3]


def _contributions(points, camera_pose, kind, box, shape):
    """Flat C-order voxel indices that the points fall into, with a weight each (None: 1.0)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    # Continuous grid coordinates: voxel i spans [i, i+1), its centre is at i + 0.5.
    g = (to_box_frame(pts, camera_pose) + box / 2) * (np.asarray(shape) / box)
    g = g[_inside(g, shape)]
    if kind in ("bo", "ptc"):
        return _flat(g.astype(np.int64), shape), None
    # Soft occupancy: weight 1.0 per point, split trilinearly over the 8 surrounding voxel centres;
    # the share of a centre outside the grid (points in the outer half-voxel) is dropped.
    c = (g.astype(np.float32) - np.float32(0.5)).T  # (3, N); box-local, so float32 is exact enough
    base = np.floor(c)
    frac = c - base
    lower = base.astype(np.int32)
    size = np.array(shape, np.int32)[:, None]
    # per axis: the two neighbouring centres and their weights (0 where outside the grid)
    w = np.empty((3, 2, c.shape[1]), np.float32)
    np.subtract(1, frac, out=w[:, 0])
    w[:, 1] = frac
    w[:, 0][lower < 0] = 0
    w[:, 1][lower + 1 >= size] = 0
    idx = np.empty((3, 2, c.shape[1]), np.int32)
    np.maximum(lower, 0, out=idx[:, 0])
    np.minimum(lower + 1, size - 1, out=idx[:, 1])
    (ix, iy, iz), (wx, wy, wz) = idx, w
    flat = (ix[:, None, None] * shape[1] + iy[None, :, None]) * shape[2] + iz[None, None, :]
    w = wx[:, None, None] * wy[None, :, None] * wz[None, None, :]
    return flat.ravel(), w.ravel()  # zero weights included: harmless to a sum


def _inside(g, shape):
    return (
        (g[:, 0] >= 0)
        & (g[:, 0] < shape[0])
        & (g[:, 1] >= 0)
        & (g[:, 1] < shape[1])
        & (g[:, 2] >= 0)
        & (g[:, 2] < shape[2])
    )


def _flat(cell, shape):
    return (cell[:, 0] * shape[1] + cell[:, 1]) * shape[2] + cell[:, 2]


def voxelize_sparse(points, camera_pose, kind="bo", box=DEFAULT_BOX, shape=DEFAULT_SHAPE):
    """The non-zero voxels of `voxelize` as (flat C-order indices int32, ascending; values
    float32)."""
    box, shape = _check(kind, box, shape)
    flat, w = _contributions(points, camera_pose, kind, box, shape)
    if kind == "so":
        # 8 contributions a point: a full-size sum beats sorting them
        acc = np.bincount(flat, weights=w, minlength=int(np.prod(shape)))
        idx = np.flatnonzero(acc)
        values = acc[idx]
    else:
        idx, values = np.unique(flat, return_counts=True)
        if kind == "bo":
            values = np.ones(len(idx))
    return idx.astype(np.int32), values.astype(np.float32)


def densify(index, values, shape):
    """Dense float32 grid of `shape` from flat indices and values."""
    grid = np.zeros(int(np.prod(shape)), np.float32)
    grid[index] = values
    return grid.reshape(shape)


def voxelize(points, camera_pose, kind="bo", box=DEFAULT_BOX, shape=DEFAULT_SHAPE):
    """Dense float32 voxel grid `shape` of the world points (N, 3) that fall into the box of size
    `box` (metres, forward x right x down) centred at the camera of `camera_pose` (4x4 camera-to-
    world), aligned with gravity and the camera's heading.

    kind: "bo" 1 where a voxel holds a point; "ptc" the number of points in a voxel; "so" each
    point's weight 1.0 spread trilinearly over its 8 nearest voxel centres.
    """
    box, shape = _check(kind, box, shape)
    if kind != "so":
        return densify(*voxelize_sparse(points, camera_pose, kind, box, shape), shape)
    flat, w = _contributions(points, camera_pose, kind, box, shape)
    return (
        np.bincount(flat, weights=w, minlength=int(np.prod(shape)))
        .astype(np.float32)
        .reshape(shape)
    )
