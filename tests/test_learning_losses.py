"""The losses of Section III-B against values worked out by hand, on the L1 distance between
descriptors; l is the hinge max(0, x)."""

import pytest
import torch

from learning.losses import item_losses, l1_distance, pair_loss, triplet_loss

# L1 distances: d(0, 1) = 0.75, d(0, 2) = 2, d(0, 3) = 0.5, d(1, 2) = 1.75, d(1, 3) = 0.75
DESC = torch.tensor([[0.0, 0.0], [0.5, -0.25], [1.0, 1.0], [0.25, 0.25]])
ALPHA, M = 0.3, 1.0


def test_l1_distance():
    assert l1_distance(DESC[[0, 0, 0, 1, 1]], DESC[[1, 2, 3, 2, 3]]).tolist() == [
        0.75,
        2.0,
        0.5,
        1.75,
        0.75,
    ]


def test_margin_loss_hand_computed():
    # l(alpha + y (d - m)), (i, j, y) a row
    items = torch.tensor([[0, 1, 1], [0, 1, -1], [0, 2, 1], [0, 2, -1], [0, 3, 1], [1, 2, -1]])
    want = [
        0.3 + (0.75 - 1),  # a match just inside m: alpha - 0.25
        0.3 - (0.75 - 1),  # a non-match closer than m: alpha + 0.25
        0.3 + (2 - 1),  # a match far apart
        0.0,  # 0.3 - 1: a non-match beyond m + alpha costs nothing
        0.0,  # 0.3 - 0.5: a match closer than m - alpha costs nothing
        0.0,
    ]  # 0.3 - 0.75
    assert item_losses("margin", DESC, items, ALPHA, M).tolist() == pytest.approx(want)
    d, y = torch.tensor([0.75, 0.75]), torch.tensor([1.0, -1.0])
    assert pair_loss("margin", d, y, ALPHA, M).tolist() == pytest.approx([0.05, 0.55])
    assert pair_loss("margin", d, y, 0.0, 0.5).tolist() == pytest.approx(
        [0.25, 0.0]
    )  # alpha and m apart


def test_contrastive_loss_hand_computed():
    # y = +1: d^2 / 2; y = -1: l(m - d)^2 / 2
    items = torch.tensor([[0, 1, 1], [0, 1, -1], [0, 2, 1], [0, 2, -1], [0, 3, -1]])
    want = [0.75**2 / 2, 0.25**2 / 2, 2.0, 0.0, 0.5**2 / 2]
    assert item_losses("contrastive", DESC, items, ALPHA, M).tolist() == pytest.approx(want)


def test_triplet_loss_hand_computed():
    # (anchor, positive, negative): l(d_ap - d_an + m)
    items = torch.tensor([[0, 1, 2], [0, 2, 1], [3, 0, 1], [1, 3, 2]])
    want = [
        0.0,  # 0.75 - 2 + 1 < 0: the negative is m further than the positive
        2 - 0.75 + 1,
        0.5 - 0.75 + 1,  # the negative further, but by less than m
        0.75 - 1.75 + 1,
    ]  # exactly m further: the hinge's corner
    assert item_losses("triplet", DESC, items, ALPHA, M).tolist() == pytest.approx(want)
    assert triplet_loss(torch.tensor([1.0]), torch.tensor([0.5]), 0.2).tolist() == pytest.approx(
        [0.7]
    )


def test_triplet_is_not_a_pair_loss():
    with pytest.raises(ValueError, match="not a pair loss"):
        pair_loss("triplet", torch.zeros(1), torch.ones(1), ALPHA, M)
