"""Ground-truth pairs, the randomized hard miner, balanced batches and the geographic split."""

import numpy as np
import pytest
import torch

from core import frames
from learning.config import SplitConfig
from learning.losses import pair_loss
from learning.mining import HardMiner, MiningConfig, compose_batch
from learning.pairs import PairIndex
from learning.split import assign


def road(xs, yaw_deg=0.0, traversal=0):
    """Camera poses driving north along x, heading `yaw_deg`."""
    return np.stack(
        [
            frames.build_se3((x, 0.0, -1.5, 0, 0, np.radians(yaw_deg))) @ frames.T_VEHICLE_CAMERA
            for x in xs
        ]
    )


def two_drives(xs):
    poses = np.concatenate([road(xs), road(xs + 0.5)])
    return poses, np.repeat([0, 1], len(xs))


def test_pair_labels_follow_distance_heading_and_traversal():
    poses = np.concatenate([road([0.0, 30.0]), road([4.0]), road([0.5], yaw_deg=45), road([10.0])])
    groups = np.array([0, 0, 1, 1, 1])
    p = PairIndex(poses, groups)
    L = p.labels(np.arange(5)[:, None], np.arange(5)[None, :])
    assert L[0, 2] == 1  # 4 m, same heading, other traversal
    assert L[0, 3] == 0  # 0.5 m but 45 deg: neither
    assert L[0, 1] == -1  # 30 m
    assert L[0, 4] == 0  # 10 m: between 5 and 20, ignored
    assert L[0, 0] == 0
    assert p.num_positive_pairs == 1 and set(p.anchors) == {0, 2}
    same = PairIndex(poses[:3], np.zeros(3, int))  # one traversal: positives within it
    assert same.labels(0, 2) == 1


def hand_made(n_places=4):
    """4 places 40 m apart, two traversals; descriptors chosen so that one positive pair is far
    apart (hard positive) and one negative pair is close (hard negative)."""
    xs = np.arange(n_places) * 40.0
    poses, groups = two_drives(xs)
    desc = torch.zeros(len(poses), 4)
    desc[:n_places, 0] = torch.arange(n_places) * 10.0  # traversal 0: far apart
    desc[n_places:, 0] = torch.arange(n_places) * 10.0  # traversal 1: same as its place
    desc[n_places + 2, 0] = 20.0 + 2.5  # place 2 of traversal 1 drifts a little: a hard positive
    desc[n_places + 3, 0] = 0.0 + 0.2  # place 3 of traversal 1 looks like place 0: hard negatives
    #                                     with samples 0 and 4, and the hardest positive with 3
    return PairIndex(poses, groups), desc


def test_miner_keeps_the_highest_loss_pairs():
    pairs, desc = hand_made()
    miner = HardMiner(MiningConfig(k_start=8, n_start=8, k_growth=1.0))
    miner.mine(
        np.random.default_rng(0), pairs, lambda idx: desc[torch.as_tensor(idx)], "margin", 0.3, 1.0
    )
    # k = all 8 anchors, so the k^2 candidates are every (sample, other) pair with a label:
    # compute every loss by brute force and compare.
    i, j = np.nonzero(pairs.labels(np.arange(8)[:, None], np.arange(8)[None, :]) != 0)
    y = pairs.labels(i, j)
    d = (desc[i] - desc[j]).abs().sum(1)
    loss = pair_loss("margin", d, torch.from_numpy(y).float(), 0.3, 1.0).numpy()
    top = sorted(loss, reverse=True)[:8]
    got = [
        float(
            pair_loss("margin", (desc[a] - desc[b]).abs().sum(), torch.tensor(float(c)), 0.3, 1.0)
        )
        for a, b, c in miner.pool
    ]
    assert np.allclose(sorted(got, reverse=True), top)
    unordered = {frozenset((int(a), int(b))) for a, b, _ in miner.pool}
    assert unordered == {frozenset((3, 7)), frozenset((2, 6)), frozenset((0, 7)), frozenset((4, 7))}
    assert [int(c) for c in miner.pool[:, 2]] == [1, 1, 1, 1, -1, -1, -1, -1]  # hardest first
    assert {frozenset(map(int, r[:2])) for r in miner.pool[:2]} == {frozenset((3, 7))}
    assert miner.until_next == 8  # next round in n iterations


def test_k_grows_and_n_shrinks_when_the_kept_pairs_have_zero_loss():
    pairs, desc = hand_made()
    cfg = MiningConfig(
        k_start=8, k_max=12, k_growth=1.25, n_start=16, n_min=3, n_decay=0.5, zero_fraction_max=0.25
    )
    miner = HardMiner(cfg)
    rng = np.random.default_rng(0)
    describe = lambda idx: desc[torch.as_tensor(idx)]  # noqa: E731
    stats = miner.mine(rng, pairs, describe, "margin", 0.3, 1.0)
    # Only 8 of the candidates have a loss; 16 kept -> 8 zeros -> n halves. k grows.
    assert stats["n"] == 16 and stats["zero_fraction_kept"] == pytest.approx(8 / 16)
    assert miner.n == 8 and miner.k == 10
    miner.mine(rng, pairs, describe, "margin", 0.3, 1.0)
    assert miner.k == 12  # capped at k_max
    perfect = desc.clone()
    perfect[:, 0] = torch.arange(8) % 4 * 10.0  # every loss zero: n halves each round to n_min
    ns = []
    for _ in range(3):
        miner.mine(rng, pairs, lambda idx: perfect[torch.as_tensor(idx)], "margin", 0.3, 1.0)
        ns.append(miner.n)
    assert ns == [4, 3, 3] and miner.last["zero_fraction"] == 1.0
    easy = HardMiner(MiningConfig(k_start=8, n_start=8, k_growth=1.0))
    easy.mine(rng, pairs, describe, "margin", 0.3, 1.0)
    assert easy.n == 8  # the kept pairs all had a loss: n stays
    assert stats["zero_fraction"] == pytest.approx(
        1 - 8 / np.count_nonzero(pairs.labels(np.arange(8)[:, None], np.arange(8)[None, :]))
    )


def test_batch_is_one_third_hard_one_third_positive_one_third_negative():
    xs = np.arange(0, 200, 1.0)
    poses, groups = two_drives(xs)
    pairs = PairIndex(poses, groups)
    miner = HardMiner(MiningConfig(k_start=32, n_start=10))
    rng = np.random.default_rng(1)
    desc = torch.randn(len(poses), 8)
    miner.mine(rng, pairs, lambda idx: desc[torch.as_tensor(idx)], "margin", 0.3, 1.0)
    pool = {tuple(r) for r in miner.pool.tolist()}
    for _ in range(5):
        b = compose_batch(rng, pairs, miner, 12, "margin")
        assert b.shape == (12, 3)
        assert all(tuple(r) in pool for r in b[:4].tolist())
        assert (b[4:8, 2] == 1).all() and (pairs.labels(b[4:8, 0], b[4:8, 1]) == 1).all()
        assert (b[8:, 2] == -1).all() and (pairs.labels(b[8:, 0], b[8:, 1]) == -1).all()
        dist = np.linalg.norm(poses[b[8:, 0], :3, 3] - poses[b[8:, 1], :3, 3], axis=1)
        assert (dist > 20).all()
    t = compose_batch(rng, pairs, None, 9, "triplet")  # triplets: anchor, positive, negative
    assert (pairs.labels(t[:, 0], t[:, 1]) == 1).all() and (
        pairs.labels(t[:, 0], t[:, 2]) == -1
    ).all()


def test_split_is_geographically_disjoint():
    xs = np.arange(0, 500, 1.0)
    positions = [road(xs)[:, :3, 3], road(xs[::-1] + 0.3)[:, :3, 3]]  # second drive the other way
    labels = assign(positions, SplitConfig(gap_m=20))
    allpos, alllab = np.concatenate(positions), np.concatenate(labels)
    counts = {p: int((alllab == p).sum()) for p in ("train", "val", "test", "gap")}
    assert counts["train"] > counts["val"] > 100 and counts["test"] > 100
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        d = np.linalg.norm(allpos[alllab == a][:, None] - allpos[alllab == b][None], axis=2)
        assert d.min() > 20
    # The same place gets the same part in both drives.
    assert labels[0][100] == labels[1][len(xs) - 1 - 100] == "train"


def test_split_of_a_loop_drops_the_seam():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    loop = np.stack([100 * np.cos(t), 100 * np.sin(t), np.zeros_like(t)], 1)
    lab = assign([loop], SplitConfig())[0]
    d = np.linalg.norm(loop[lab == "train"][:, None] - loop[lab == "test"][None], axis=2)
    assert d.min() > 20  # the end of the loop (test) meets its start (train)
