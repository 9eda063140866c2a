"""Samples (image, voxel grid, pose) of one split, in memory or read from traversals on disk.

A sample set has `poses` (N, 4, 4), `groups` (N,) (which traversal),
`load(indices) -> (images (n, 3, H, W) float32 | None, grids (n, X, Y, Z) float32 | None)` and
`shapes() -> ((3, H, W) | None, (X, Y, Z) | None)` (without loading anything).
"""

import glob
from pathlib import Path

import cv2
import numpy as np
import torch

from core.errors import ConfigError, DataError


def prepare_image(rgb, crop_bottom, size):
    """H x W x 3 uint8 -> 3 x h x w float32 in [-0.5, 0.5]: hood rows cut, resized to
    size=(w, h)."""
    return _normalise(crop_and_resize(rgb, crop_bottom, size))


def crop_and_resize(rgb, crop_bottom, size):
    if crop_bottom >= rgb.shape[0]:  # the config's range cannot know the images' height
        raise ConfigError(
            f"data.crop_bottom {crop_bottom} cuts all {rgb.shape[0]} rows of the image"
        )
    if crop_bottom:
        rgb = rgb[:-crop_bottom]
    w, h = size
    if rgb.shape[1] != w or rgb.shape[0] != h:
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    return rgb


def _normalise(rgb):
    return np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0 - 0.5


# The resized images (uint8) this process has read, by Traversal.image_version, crop and size:
# a worker that trains run after run on one dataset (the benchmark's training waves, 8,000
# images a run) decodes each image once, not once a run (10-15 s a run). Up to CACHE_BYTES.
CACHE_BYTES = 1 << 30
_resized = {}
_resized_bytes = 0


def _traversal_image(traversal, i, crop_bottom, size):
    global _resized_bytes
    try:
        key = (traversal.image_version(i), crop_bottom, tuple(size))
    except OSError:  # a missing file: image() raises the error that names it
        key = None
    rgb = _resized.get(key)
    if rgb is None:
        rgb = crop_and_resize(traversal.image(i), crop_bottom, size)
        if key is not None and _resized_bytes + rgb.nbytes <= CACHE_BYTES:
            _resized[key] = rgb
            _resized_bytes += rgb.nbytes
    return _normalise(rgb)


class MemorySamples:
    """Samples held as arrays: images (N, 3, H, W) float32 or None, grids (N, X, Y, Z) or None."""

    def __init__(self, poses, groups, images=None, grids=None):
        self.poses = np.asarray(poses, dtype=np.float64)
        self.groups = np.asarray(groups)
        self.images = None if images is None else torch.as_tensor(images, dtype=torch.float32)
        self.grids = None if grids is None else torch.as_tensor(grids, dtype=torch.float32)

    def __len__(self):
        return len(self.poses)

    def shapes(self):
        return (
            None if self.images is None else tuple(self.images.shape[1:]),
            None if self.grids is None else tuple(self.grids.shape[1:]),
        )

    def load(self, indices):
        idx = torch.as_tensor(np.asarray(indices), dtype=torch.long)
        return (
            None if self.images is None else self.images[idx],
            None if self.grids is None else self.grids[idx],
        )


def find_grid_spec(traversal_dir, grid):
    """The grid spec name in <traversal>/grids/ that is `grid` or starts with it (one match)."""
    names = sorted(Path(p).stem for p in glob.glob(str(Path(traversal_dir) / "grids" / "*.npz")))
    if grid in names:
        return grid
    hits = [n for n in names if n.startswith(grid)]
    if len(hits) != 1:
        raise DataError(
            Path(traversal_dir) / "grids",
            f"grid {grid!r}: {'no' if not hits else 'several'} matching grid file(s) "
            f"(have: {', '.join(names) or 'none'}); run `structvpr voxelize` or name "
            f"the spec in data.grid",
        )
    return hits[0]


class TraversalSamples:
    """Frames `frames[t]` of each traversal t: images through Traversal.image, grids through
    recon.load_grids. Frames without a grid are an error naming the grid file."""

    def __init__(self, traversals, frames, config, images=True, grids=True, grid_shape=None):
        from recon.grids import load_grids  # here: importing recon takes over a second

        self.config = config
        self.traversals = list(traversals)
        self.frames = [np.asarray(f, dtype=np.int64) for f in frames]
        self.poses = np.concatenate([t.poses[f] for t, f in zip(self.traversals, self.frames)])
        self.groups = np.concatenate([np.full(len(f), g) for g, f in enumerate(self.frames)])
        # (traversal, position in its frame list) of every sample
        self._where = np.concatenate(
            [
                np.stack([np.full(len(f), g), np.arange(len(f))], 1)
                for g, f in enumerate(self.frames)
            ]
        ).astype(np.int64)
        self.use_images, self.grid_sets, self._grid_rows = images, [], []
        if grids:
            for t, f in zip(self.traversals, self.frames):
                gs = load_grids(t.path, find_grid_spec(t.path, config.grid))
                if grid_shape is not None and tuple(gs.spec.shape) != tuple(grid_shape):
                    raise DataError(
                        gs.path,
                        f"grids are {gs.spec.shape}, the model was trained on {tuple(grid_shape)}",
                    )
                if self.grid_sets and gs.spec.shape != self.grid_sets[0].spec.shape:
                    raise DataError(
                        gs.path,
                        f"grids are {gs.spec.shape}, those of "
                        f"{self.grid_sets[0].path} {self.grid_sets[0].spec.shape}",
                    )
                row = {int(ts): r for r, ts in enumerate(gs.timestamps)}
                missing = [int(ts) for ts in t.timestamps[f] if int(ts) not in row]
                if missing:
                    raise DataError(
                        gs.path,
                        f"{len(missing)} frame(s) of {t.name} have no grid, "
                        f"e.g. timestamp {missing[0]}; voxelize it again",
                    )
                self.grid_sets.append(gs)
                self._grid_rows.append(np.array([row[int(ts)] for ts in t.timestamps[f]]))
        self.grid_shape = tuple(self.grid_sets[0].spec.shape) if self.grid_sets else None
        self._cache = None
        if config.preload:
            self._cache = self._read(np.arange(len(self)))

    def __len__(self):
        return len(self.poses)

    def shapes(self):
        w, h = self.config.image_size
        return ((3, h, w) if self.use_images else None), self.grid_shape

    def load(self, indices):
        indices = np.asarray(indices, dtype=np.int64)
        if self._cache is not None:
            return tuple(None if c is None else c[torch.as_tensor(indices)] for c in self._cache)
        return self._read(indices)

    def _read(self, indices):
        images = grids = None
        where = self._where[indices]
        if self.use_images:
            images = (
                torch.from_numpy(
                    np.stack(
                        [
                            _traversal_image(
                                self.traversals[g],
                                int(self.frames[g][f]),
                                self.config.crop_bottom,
                                self.config.image_size,
                            )
                            for g, f in where
                        ]
                    )
                )
                if len(where)
                else None
            )
        if self.grid_sets:
            grids = np.zeros((len(where), *self.grid_shape), np.float32)
            for g in np.unique(where[:, 0]):
                sel = where[:, 0] == g
                grids[sel] = self.grid_sets[g].dense(self._grid_rows[g][where[sel, 1]])
            grids = torch.from_numpy(grids)
        return images, grids
