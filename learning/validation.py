"""Validation during training: Recall@1 across traversals and the loss of fixed random pairs."""

import numpy as np
import torch

from core import frames

from . import precision
from .distributed import ONE_PROCESS
from .inference import describe_samples
from .losses import pair_loss
from .pairs import PairIndex


class Validator:
    """Recall@1 across traversals (a query's nearest neighbour among the other traversals'
    samples is correct within positive_m) and the mean loss of fixed random pairs."""

    def __init__(self, samples, config, choice="fp32"):
        n = len(samples)
        self.samples, self.config, self.choice = samples, config, choice
        self.idx = np.unique(np.linspace(0, n - 1, min(n, config.val_max_samples)).astype(np.int64))
        self.pairs = PairIndex(samples.poses[self.idx], samples.groups[self.idx], config.pairs)
        self.items = self._fixed_pairs(np.random.default_rng(12345))
        P = samples.poses[self.idx]
        G = samples.groups[self.idx]
        self.geo = frames.position_distances(P, P)
        self.other = G[:, None] != G[None, :]
        self.has_match = (self.other & (self.geo < config.pairs.positive_m)).any(1)

    def _fixed_pairs(self, rng):
        """(i, j, y) of random positive and negative pairs, None where there are none."""
        if not len(self.pairs.anchors):
            return None
        m = min(256, 4 * len(self.idx))
        pos = np.c_[self.pairs.random_positives(rng, m), np.ones(m, np.int64)]
        try:
            neg = np.c_[self.pairs.random_negatives(rng, m), -np.ones(m, np.int64)]
        except ValueError:  # a short validation segment: positives only
            neg = np.zeros((0, 3), np.int64)
        return np.concatenate([pos, neg])

    def __call__(self, model, device, ranks=ONE_PROCESS):
        """{"val_recall1", "val_loss"} of `model` (None where undefined)."""
        desc = describe_samples(
            model,
            self.samples,
            self.idx,
            device,
            amp=precision.autocast(self.choice, device),
            ranks=ranks,
        )
        return {"val_recall1": self._recall1(desc), "val_loss": self._loss(desc)}

    def _recall1(self, desc):
        if not self.has_match.any():
            return None
        d = torch.cdist(desc, desc, p=1).numpy()
        d[~self.other] = np.inf
        nn = d.argmin(1)
        hit = self.geo[np.arange(len(nn)), nn] < self.config.pairs.positive_m
        return float(hit[self.has_match].mean())

    def _loss(self, desc):
        if self.items is None or self.config.loss == "triplet":
            return None
        dd = (desc[self.items[:, 0]] - desc[self.items[:, 1]]).abs().sum(1)
        y = torch.from_numpy(self.items[:, 2]).float()
        return float(pair_loss(self.config.loss, dd, y, self.config.alpha, self.config.m).mean())

    @staticmethod
    def score(v):
        """Larger is better: recall first, then low loss."""
        return (
            v["val_recall1"] if v["val_recall1"] is not None else -1.0,
            -v["val_loss"] if v["val_loss"] is not None else 0.0,
        )
