"""Submaps and their voxel grids, one per frame, stored sparse: `<traversal>/grids/<spec>.npz`.

A frame's submap holds the points observed over the N keyframes up to and including the frame
(the paper's "N preceding keyframes, ending with the frame associated with this submap") that fall
into the box at the frame's camera. The camera pose is the reconstruction's own estimate, in the
frame its points live in. A frame with no points in its box, before the first keyframe, or whose
tracking was lost gets an empty grid, flagged in `empty`; that is valid, not an error.

File contents: timestamps (F,) int64, empty (F,) bool, offsets (F+1,) int64 into index/value,
index (M,) int32 flat C-order voxel indices, value (M,) float32, spec (JSON of the GridSpec).
"""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from core.errors import DataError
from core.files import read_npz, write_npz

from .voxelize import DEFAULT_BOX, DEFAULT_SHAPE, KINDS, voxelize_sparse

_NAME = re.compile(r"^(bo|so|ptc)_b([\d.]+)x([\d.]+)x([\d.]+)_s(\d+)x(\d+)x(\d+)_n(\d+)_([\w.-]+)$")


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """What a grid file holds; `name` is its stable file stem, e.g. bo_b40x40x20_s96x96x48_n10_stereo-dso."""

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


def submap_windows(keyframes, num_frames, n):
    """For each frame, the (first, last) frame indices of its N keyframes, or None before the first."""
    keyframes = np.asarray(keyframes)
    out = []
    for i in range(num_frames):
        j = int(np.searchsorted(keyframes, i, side="right"))
        out.append(None if j == 0 else (int(keyframes[max(0, j - n)]), int(keyframes[j - 1])))
    return out


def build_grids(rec, spec):
    """Sparse grids of every frame of a Reconstruction: (offsets, index, value, empty)."""
    index, value, empty = [], [], np.zeros(len(rec.timestamps), bool)
    for i, window in enumerate(submap_windows(rec.keyframes, len(rec.timestamps), spec.keyframes)):
        idx, val = np.zeros(0, np.int32), np.zeros(0, np.float32)
        if window is not None and rec.valid[i]:
            idx, val = voxelize_sparse(
                rec.points_between(*window), rec.poses[i], spec.kind, spec.box, spec.shape
            )
        empty[i] = len(idx) == 0
        index.append(idx)
        value.append(val)
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in index])]).astype(np.int64)
    return offsets, np.concatenate(index), np.concatenate(value), empty


def grid_path(traversal_dir, spec):
    return Path(traversal_dir) / "grids" / f"{spec.name}.npz"


def save_grids(path, spec, timestamps, offsets, index, value, empty):
    write_npz(
        path,
        timestamps=np.asarray(timestamps, np.int64),
        empty=empty,
        offsets=offsets,
        index=index,
        value=value,
        spec=np.array(spec.to_json()),
    )


class GridSet:
    """The grids of one traversal and spec: .timestamps (int64), .spec, .empty (bool per frame),
    .dense(indices) -> float32 (n, X, Y, Z)."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(self.path, "no grids of this spec; run `structvpr voxelize` first")
        f = read_npz(
            self.path,
            "grid file",
            timestamps=("iu", (None,)),
            empty=("b", (None,)),
            offsets=("iu", (None,)),
            index=("iu", (None,)),
            value=("f", (None,)),
            spec=("U", ()),
        )
        self.timestamps, self.empty = f["timestamps"], f["empty"]
        self._offsets, self._index, self._value = f["offsets"], f["index"], f["value"]
        try:
            spec = json.loads(str(f["spec"]))
            self.spec = GridSpec(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}
            )
        except (AttributeError, ValueError, TypeError) as e:  # not JSON, not an object, bad keys
            raise DataError(self.path, f"unreadable grid spec: {e}") from None
        n, voxels = len(self.timestamps), int(np.prod(self.spec.shape))
        if (
            len(self._offsets) != n + 1
            or len(self.empty) != n
            or self._offsets[0] != 0
            or (np.diff(self._offsets.astype(np.int64)) < 0).any()
            or self._offsets[-1] != len(self._index)
            or len(self._value) != len(self._index)
        ):
            raise DataError(self.path, "grid file is inconsistent (offsets do not match the data)")
        if len(self._index) and not (0 <= self._index.min() and self._index.max() < voxels):
            raise DataError(self.path, f"a voxel index outside the {self.spec.shape} grid")
        if not np.isfinite(self._value).all():
            raise DataError(self.path, "NaN or infinite voxel values")

    def __len__(self):
        return len(self.timestamps)

    def sparse(self, i):
        """(flat indices, values) of frame i."""
        lo, hi = self._offsets[i], self._offsets[i + 1]
        return self._index[lo:hi], self._value[lo:hi]

    def dense(self, indices):
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        out = np.zeros((len(indices), int(np.prod(self.spec.shape))), np.float32)
        for row, i in enumerate(indices):
            if not 0 <= i < len(self):
                raise IndexError(f"{self.path}: frame {i} out of range (0..{len(self) - 1})")
            idx, val = self.sparse(i)
            out[row, idx] = val
        return out.reshape(len(indices), *self.spec.shape)


def load_grids(traversal_dir, spec):
    """The grids of a traversal for a GridSpec (or its name)."""
    spec = GridSpec.from_name(spec) if isinstance(spec, str) else spec
    return GridSet(grid_path(traversal_dir, spec))


__all__ = [
    "GridSpec",
    "GridSet",
    "load_grids",
    "build_grids",
    "save_grids",
    "grid_path",
    "submap_windows",
]
