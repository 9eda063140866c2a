"""Submaps and their voxel grids, one per frame, stored sparse: `<traversal>/grids/<spec>.npz`.

A frame's submap holds the points observed over the N keyframes up to and including the frame
(the paper's "N preceding keyframes, ending with the frame associated with this submap") that fall
into the box at the frame's camera. The camera pose is the reconstruction's own estimate, in the
frame its points live in. A frame with no points in its box, before the first keyframe, or whose
tracking was lost gets an empty grid, flagged in `empty`; that is valid, not an error.

File contents: timestamps (F,) int64, empty (F,) bool, offsets (F+1,) int64 into index/value,
index (M,) int32 flat C-order voxel indices, value (M,) float32, spec (JSON of the
core.voxels.GridSpec). A traversal voxelized in segments keeps each segment's grids in
grids/.parts/<spec>/ until they are joined into its grid file (recon.voxelize_jobs).
"""

import contextlib
import json
import shutil
from pathlib import Path

import numpy as np

from core.errors import DataError
from core.files import read_npz, write_npz
from core.voxels import GridSpec, voxelize_sparse

PARTS = ".parts"  # grids/.parts/<spec>/<first>-<end>.npz: a segment's grids, until joined


def submap_windows(keyframes, num_frames, n):
    """For each frame, the (first, last) frame indices of its N keyframes, or None before the
    first."""
    keyframes = np.asarray(keyframes)
    out = []
    for i in range(num_frames):
        j = int(np.searchsorted(keyframes, i, side="right"))
        out.append(None if j == 0 else (int(keyframes[max(0, j - n)]), int(keyframes[j - 1])))
    return out


def build_grids(rec, spec, first=0, end=None):
    """Sparse grids of frames [first, end) (default: every frame) of a Reconstruction:
    (offsets, index, value, empty)."""
    end = len(rec.timestamps) if end is None else end
    windows = submap_windows(rec.keyframes, end, spec.keyframes)
    index, value, empty = [], [], np.zeros(end - first, bool)
    for k, i in enumerate(range(first, end)):
        idx, val = np.zeros(0, np.int32), np.zeros(0, np.float32)
        if windows[i] is not None and rec.valid[i]:
            idx, val = voxelize_sparse(
                rec.points_between(*windows[i]), rec.poses[i], spec.kind, spec.box, spec.shape
            )
        empty[k] = len(idx) == 0
        index.append(idx)
        value.append(val)
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in index])]).astype(np.int64)
    return offsets, np.concatenate(index), np.concatenate(value), empty


def grid_path(traversal_dir, spec):
    return Path(traversal_dir) / "grids" / f"{spec.name}.npz"


def part_path(traversal_dir, spec, first, end):
    """Where the grids of frames [first, end), voxelized as a segment of their own, wait to be
    joined: grids/.parts/<spec>/<first>-<end>.npz."""
    return grid_path(traversal_dir, spec).parent / PARTS / spec.name / f"{first:07d}-{end:07d}.npz"


def remove_parts(traversal_dir, spec):
    """The segments' part files of a spec, and grids/.parts once no spec has parts left."""
    folder = part_path(traversal_dir, spec, 0, 0).parent
    shutil.rmtree(folder, ignore_errors=True)
    with contextlib.suppress(OSError):
        folder.parent.rmdir()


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
    "GridSet",
    "load_grids",
    "build_grids",
    "save_grids",
    "grid_path",
    "part_path",
    "remove_parts",
    "submap_windows",
]
