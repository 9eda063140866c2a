"""Losses on the L1 distance between descriptors (Section III-B).

Pair losses take distances d and labels y (+1 should match, -1 should not):
  margin       l(alpha + y (d - m))            (Wu et al., the paper's choice)
  contrastive  y=+1: d^2 / 2,  y=-1: l(m - d)^2 / 2          (Hadsell et al.)
The triplet loss takes (anchor-positive, anchor-negative) distances: l(d_ap - d_an + m).
"""

import torch

LOSSES = ("margin", "contrastive", "triplet")


def l1_distance(a, b):
    return (a - b).abs().sum(dim=-1)


def pair_loss(kind, d, y, alpha, m):
    if kind == "margin":
        return torch.relu(alpha + y * (d - m))
    if kind == "contrastive":
        return torch.where(y > 0, 0.5 * d**2, 0.5 * torch.relu(m - d) ** 2)
    raise ValueError(f"{kind!r} is not a pair loss")


def triplet_loss(d_ap, d_an, m):
    return torch.relu(d_ap - d_an + m)


def item_losses(kind, desc, items, alpha, m):
    """Per-item losses of a batch. `desc` holds the descriptors of the batch's unique samples;
    `items` (n, 3) int indexes into it: (i, j, y) for pair losses, (anchor, pos, neg) for
    triplet."""
    a, b, c = items[:, 0], items[:, 1], items[:, 2]
    if kind == "triplet":
        return triplet_loss(l1_distance(desc[a], desc[b]), l1_distance(desc[a], desc[c]), m)
    return pair_loss(kind, l1_distance(desc[a], desc[b]), c.to(desc.dtype), alpha, m)
