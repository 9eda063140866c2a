"""Ground-truth place relations between samples (Section IV of the paper, DESIGN.md):
should match if < 5 m apart and < 30 deg of heading apart, should not match if > 20 m apart;
pairs in between are ignored. Distances and headings come from core.frames."""

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core import frames
from core.config import ranged


@dataclass
class PairConfig:
    positive_m: float = ranged(5.0, 0.0, 1000.0, open_lo=True)  # wider: quadratically many pairs
    positive_deg: float = ranged(30.0, 0.0, 180.0, open_lo=True)
    negative_m: float = ranged(20.0, 0.0, 1e5)
    # Positives only between different traversals: the network has to learn invariance to
    # appearance change, not to match a frame with its neighbour in the same drive.
    cross_traversal_positives: bool = True


class PairIndex:
    """Relations between the samples of one split. `groups` (N,) says which traversal a sample
    comes from. Positives are precomputed (KD-tree); negatives are drawn by rejection."""

    def __init__(self, poses, groups, config=None):
        config = self.config = config if config is not None else PairConfig()
        poses = np.asarray(poses, dtype=np.float64)
        self.positions = poses[:, :3, 3]
        self.headings = frames.camera_heading(poses)
        self.groups = np.asarray(groups)
        n = len(poses)
        pairs = cKDTree(self.positions).query_pairs(config.positive_m, output_type="ndarray")
        pairs = pairs.reshape(-1, 2)
        keep = self._heading_ok(pairs[:, 0], pairs[:, 1])
        if config.cross_traversal_positives and len(np.unique(self.groups)) > 1:
            keep &= self.groups[pairs[:, 0]] != self.groups[pairs[:, 1]]
        pairs = pairs[keep]
        both = np.concatenate([pairs, pairs[:, ::-1]])
        both = both[np.lexsort((both[:, 1], both[:, 0]))]
        self._pos_start = np.searchsorted(both[:, 0], np.arange(n + 1))
        self._pos_partner = both[:, 1]
        self.anchors = np.flatnonzero(np.diff(self._pos_start) > 0)  # samples with a positive
        self.num_positive_pairs = len(pairs)

    def __len__(self):
        return len(self.positions)

    def _heading_ok(self, i, j):
        return (
            frames.heading_difference_deg(self.headings[i], self.headings[j])
            < self.config.positive_deg
        )

    def labels(self, i, j):
        """+1 should match, -1 should not, 0 ignored, for index arrays i, j (broadcast)."""
        i, j = np.broadcast_arrays(np.asarray(i), np.asarray(j))
        d = np.linalg.norm(self.positions[i] - self.positions[j], axis=-1)
        pos = (d < self.config.positive_m) & self._heading_ok(i, j) & (i != j)
        if self.config.cross_traversal_positives and len(np.unique(self.groups)) > 1:
            pos &= self.groups[i] != self.groups[j]
        return np.where(pos, 1, np.where(d > self.config.negative_m, -1, 0)).astype(np.int64)

    def positive_partner(self, rng, i):
        """One random positive of each sample in `i` (each must be in `anchors`)."""
        i = np.asarray(i)
        lo, hi = self._pos_start[i], self._pos_start[i + 1]
        return self._pos_partner[lo + (rng.random(len(i)) * (hi - lo)).astype(np.int64)]

    def random_positives(self, rng, count):
        a = self.anchors[rng.integers(0, len(self.anchors), count)]
        return np.stack([a, self.positive_partner(rng, a)], axis=1)

    def random_negatives(self, rng, count):
        """`count` random (i, j) pairs > negative_m apart; draws until enough are found."""
        out = np.empty((0, 2), np.int64)
        n = len(self)
        for _ in range(1000):
            i, j = rng.integers(0, n, (2, 2 * count + 8))
            ok = self.labels(i, j) < 0
            out = np.concatenate([out, np.stack([i[ok], j[ok]], axis=1)])
            if len(out) >= count:
                return out[:count]
        raise ValueError(
            "no pair of samples is farther apart than "
            f"{self.config.negative_m} m: the split is too small for negatives"
        )
