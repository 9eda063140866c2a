"""Randomized hard mining and the balanced batch (Section III-B).

Every n iterations the miner draws k anchors and one random positive of each (the two "sides"),
describes the 2k samples without gradients, evaluates the loss of all k^2 (anchor, other) pairs
from the k x k L1 distance matrix (labels from the ground truth; ignored pairs skipped) and keeps
the n hardest in a pool. k grows by `k_growth` every round up to `k_max`; when more than
`zero_fraction_max` of the kept n have zero loss, n shrinks by `n_decay` (down to `n_min`), so
mining happens more often when hard pairs become rare. Each batch is one third hard items drawn
from the pool, one third random positives and one third random negatives.

Items are (i, j, y) sample-index pairs for pair losses and (anchor, positive, negative) triplets
for the triplet loss (then the "random positive" and "random negative" thirds are both random
triplets).
"""

from dataclasses import dataclass

import numpy as np
import torch

from core.config import ranged

from .losses import pair_loss, triplet_loss


@dataclass
class MiningConfig:
    enabled: bool = True
    k_start: int = ranged(32, 1, 4096)  # a round's distances are k x k
    k_max: int = ranged(256, 1, 4096)
    k_growth: float = ranged(1.2, 1.0, 100.0)
    n_start: int = ranged(64, 1, 10**6)
    n_min: int = ranged(4, 1, 10**6)
    n_decay: float = ranged(0.5, 0.0, 1.0, open_lo=True)
    zero_fraction_max: float = ranged(0.25, 0.0, 1.0)


class HardMiner:
    def __init__(self, config: MiningConfig):
        self.config = config
        self.k, self.n = config.k_start, config.n_start
        self.until_next = 0
        self.pool = np.zeros((0, 3), np.int64)
        self._order, self._next = np.zeros(0, np.int64), 0
        self.last = {}  # statistics of the last round, for the log

    def due(self):
        return self.until_next <= 0

    def tick(self):
        self.until_next -= 1

    def mine(self, rng, pairs, describe, loss, alpha, m):
        """One round: `describe(indices) -> (len, D) tensor` (no gradients needed)."""
        c = self.config
        anchors = pairs.anchors[
            rng.choice(len(pairs.anchors), self.k, replace=self.k > len(pairs.anchors))
        ]
        others = pairs.positive_partner(rng, anchors)
        unique, inv = np.unique(np.concatenate([anchors, others]), return_inverse=True)
        with torch.no_grad():
            desc = describe(unique).float()
        da, db = desc[inv[: self.k]], desc[inv[self.k :]]
        dist = torch.cdist(da, db, p=1)
        labels = pairs.labels(anchors[:, None], others[None, :])
        items, losses = self._candidates(anchors, others, dist, labels, loss, alpha, m)
        keep = np.argsort(-losses, kind="stable")[: self.n]
        self.pool = items[keep]
        self._order, self._next = rng.permutation(len(self.pool)), 0
        zero_all = float(np.mean(losses <= 0)) if len(losses) else 1.0
        zero_kept = float(np.mean(losses[keep] <= 0)) if len(keep) else 1.0
        self.last = {
            "k": self.k,
            "n": self.n,
            "zero_fraction": zero_all,
            "zero_fraction_kept": zero_kept,
            "candidates": len(losses),
            "hardest_loss": float(losses[keep[0]]) if len(keep) else 0.0,
        }
        if zero_kept > c.zero_fraction_max:
            self.n = max(c.n_min, int(self.n * c.n_decay))
        self.k = min(c.k_max, max(self.k + 1, int(round(self.k * c.k_growth))))
        self.until_next = self.n
        return self.last

    @staticmethod
    def _candidates(anchors, others, dist, labels, loss, alpha, m):
        if loss == "triplet":
            # (anchor_i, positive other_i, negative other_j): needs y_ii = +1 and y_ij = -1.
            ii, jj = np.nonzero((labels < 0) & (np.diag(labels) > 0)[:, None])
            d = dist.numpy()
            losses = triplet_loss(torch.from_numpy(d[ii, ii]), torch.from_numpy(d[ii, jj]), m)
            items = np.stack([anchors[ii], others[ii], others[jj]], axis=1)
        else:
            ii, jj = np.nonzero(labels != 0)
            y = torch.from_numpy(labels[ii, jj]).float()
            losses = pair_loss(loss, dist[torch.from_numpy(ii), torch.from_numpy(jj)], y, alpha, m)
            items = np.stack([anchors[ii], others[jj], labels[ii, jj]], axis=1)
        return items.astype(np.int64), losses.numpy().astype(np.float64)

    def take(self, rng, count):
        """`count` items from the pool, cycling through it in a random order."""
        if len(self.pool) == 0:
            return self.pool
        out = []
        while len(out) < count:
            if self._next >= len(self._order):
                self._order, self._next = rng.permutation(len(self.pool)), 0
            out.append(self.pool[self._order[self._next]])
            self._next += 1
        return np.stack(out)

    def state_dict(self):
        # arrays as tensors: a checkpoint of plain data and tensors loads with weights_only
        return {
            "k": self.k,
            "n": self.n,
            "until_next": self.until_next,
            "pool": torch.from_numpy(self.pool),
            "order": torch.from_numpy(self._order),
            "next": self._next,
            "last": self.last,
        }

    def load_state_dict(self, s):
        """From state_dict(), or an older run's (numpy arrays)."""
        self.k, self.n, self.until_next = s["k"], s["n"], s["until_next"]
        self.pool, self._order = np.asarray(s["pool"], np.int64), np.asarray(s["order"], np.int64)
        self._next, self.last = s["next"], s["last"]


def random_items(rng, pairs, count, kind, loss):
    """`count` random items: positives (kind="pos") or negatives (kind="neg"), as (i, j, y);
    for the triplet loss both kinds are random (anchor, positive, negative) triplets."""
    if loss == "triplet":
        ap = pairs.random_positives(rng, count)
        neg = np.empty(count, np.int64)
        for t in range(count):  # a negative of this anchor, by rejection
            for _ in range(1000):
                j = rng.integers(0, len(pairs))
                if pairs.labels(ap[t, 0], j) < 0:
                    neg[t] = j
                    break
            else:
                raise ValueError("no negative found for an anchor")
        return np.concatenate([ap, neg[:, None]], axis=1)
    ij = pairs.random_positives(rng, count) if kind == "pos" else pairs.random_negatives(rng, count)
    y = np.full((count, 1), 1 if kind == "pos" else -1, np.int64)
    return np.concatenate([ij, y], axis=1)


def compose_batch(rng, pairs, miner, batch_size, loss):
    """A balanced batch of `batch_size` items (a multiple of 3): hard | random pos | random neg.
    Without hard items (mining off, or an empty pool) the hard third is random too."""
    third = batch_size // 3
    hard = miner.take(rng, third) if miner is not None else np.zeros((0, 3), np.int64)
    rest = third - len(hard)
    parts = [
        hard,
        random_items(rng, pairs, third + (rest + 1) // 2, "pos", loss),
        random_items(rng, pairs, third + rest // 2, "neg", loss),
    ]
    return np.concatenate(parts).astype(np.int64)
