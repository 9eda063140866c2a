import numpy as np
import pytest
from sklearn.metrics import average_precision_score

from eval.metrics import (
    EvalError,
    NoTrueMatches,
    average_precision,
    ground_truth,
    nearest,
    pairwise_distances,
    pr_curve,
    recall_at_n,
    recall_from_neighbors,
)


def test_ap_matches_sklearn_doc_vectors():
    # sklearn's doc example, scores negated into distances: AP 0.8333 (trapezoid would be 0.7917).
    s = np.array([[0.1, 0.4, 0.35, 0.8]])
    y = np.array([[0, 0, 1, 1]], bool)
    assert average_precision(-s, y, ~y) == pytest.approx(0.833333, abs=1e-6)
    # Ties form one threshold: 0.5333 (a per-sample sweep would give something else).
    s = np.array([[0.9, 0.9, 0.5, 0.5, 0.1]])
    y = np.array([[1, 0, 1, 0, 1]], bool)
    assert average_precision(-s, y, ~y) == pytest.approx(0.533333, abs=1e-6)


def test_ap_ignores_pairs_in_neither_mask():
    d = np.array([[0.1, 0.2, 0.3, 0.4]])
    sm = np.array([[False, False, True, False]])
    snm = np.array([[False, True, False, True]])  # pair 0 (closest, 5-20 m) is ignored
    # Ranked kept pairs: neg(0.2), pos(0.3) -> P = 1/2 at R = 1.
    assert average_precision(d, sm, snm) == pytest.approx(0.5)
    # Counting the ignored pair as a negative would lower it to 1/3.
    assert average_precision(d, sm, ~sm) == pytest.approx(1 / 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ap_random_against_sklearn_with_ties(seed):
    rng = np.random.default_rng(seed)
    d = rng.integers(0, 20, size=(30, 40)).astype(np.float32)  # many ties
    lab = rng.random((30, 40))
    sm, snm = lab < 0.1, lab > 0.4
    keep = sm | snm
    expected = average_precision_score(sm[keep], -d[keep])
    assert average_precision(d, sm, snm) == pytest.approx(expected, abs=1e-9)
    precision, recall, thr = pr_curve(d, sm, snm)
    assert np.all(np.diff(recall) > 0) and recall[-1] == pytest.approx(1.0)
    assert np.all(np.diff(thr) > 0)
    assert np.sum(np.diff(np.r_[0, recall]) * precision) == pytest.approx(expected, abs=1e-9)


def test_ap_bad_input():
    d = np.zeros((2, 2))
    with pytest.raises(NoTrueMatches):
        average_precision(d, np.zeros((2, 2), bool), np.ones((2, 2), bool))
    with pytest.raises(EvalError, match="both"):
        average_precision(d, np.eye(2, dtype=bool), np.ones((2, 2), bool))
    with pytest.raises(EvalError, match="NaN"):
        average_precision(np.full((2, 2), np.nan), np.eye(2, dtype=bool), ~np.eye(2, dtype=bool))
    with pytest.raises(EvalError, match="shape"):
        average_precision(d, np.eye(3, dtype=bool), ~np.eye(3, dtype=bool))


def test_recall_hand_computed():
    d = np.array(
        [
            [0.5, 0.1, 0.9],  # nearest is db 1 (positive)      -> R@1
            [0.1, 0.2, 0.3],  # positive db 2 is third          -> R@3 only
            [0.2, 0.2, 0.9],  # tie: db 0 first by index, positive is db 1 -> R@2
            [0.0, 0.0, 0.0],
        ]
    )  # no positive: left out
    pos = np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 0]], bool)
    assert recall_at_n(d, pos, ns=(1, 2, 3)) == pytest.approx({1: 1 / 3, 2: 2 / 3, 3: 1.0})


def test_recall_inf_is_never_retrieved_and_no_match_raises():
    d = np.array([[np.inf, np.inf]])
    assert recall_at_n(d, np.array([[True, False]]), ns=(1, 2)) == {1: 0.0, 2: 0.0}
    with pytest.raises(NoTrueMatches):
        recall_at_n(np.zeros((3, 3)), np.zeros((3, 3), bool))


def test_distances_and_faiss_search_agree_with_numpy():
    rng = np.random.default_rng(0)
    q, db = rng.standard_normal((37, 16)), rng.standard_normal((53, 16))
    l1 = np.abs(q[:, None] - db[None]).sum(-1)
    l2 = np.sqrt(((q[:, None] - db[None]) ** 2).sum(-1))
    np.testing.assert_allclose(pairwise_distances(q, db, "l1", chunk=10), l1, rtol=1e-5)
    np.testing.assert_allclose(pairwise_distances(q, db, "l2"), l2, rtol=1e-4)
    for metric, full in (("l1", l1), ("l2", l2)):
        dist, idx = nearest(q, db, 5, metric)
        np.testing.assert_array_equal(idx, np.argsort(full, 1)[:, :5])
        np.testing.assert_allclose(dist, np.sort(full, 1)[:, :5], rtol=1e-4)
    pos = full < np.quantile(full, 0.05)
    _, idx = nearest(q, db, 10, "l2")
    assert recall_from_neighbors(idx, pos, (1, 5, 10)) == pytest.approx(
        recall_at_n(l2, pos, (1, 5, 10))
    )


def test_distances_bad_input():
    with pytest.raises(EvalError, match="dimensions differ"):
        pairwise_distances(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(EvalError, match="NaN"):
        pairwise_distances(np.full((2, 3), np.nan), np.zeros((2, 3)))
    with pytest.raises(EvalError, match="metric"):
        pairwise_distances(np.zeros((2, 3)), np.zeros((2, 3)), "cosine")


def test_ground_truth_from_poses():
    from core.frames import T_VEHICLE_CAMERA, build_se3

    def cam(x, y, yaw):  # camera of a vehicle at (x north, y east) with heading yaw
        return build_se3([x, y, 0, 0, 0, yaw]) @ T_VEHICLE_CAMERA

    # Database: every 2 m along north, heading north.
    db = np.stack([cam(2.0 * i, 0, 0) for i in range(20)])
    q = np.stack([cam(10.0, 1.0, 0.0), cam(10.0, 1.0, np.pi)])  # same place, opposite heading
    gt = ground_truth(q, db)
    dist = np.hypot(2.0 * np.arange(20) - 10.0, 1.0)
    np.testing.assert_array_equal(gt.should_match[0], dist < 5)
    assert not gt.should_match[1].any()  # heading 180 deg off
    np.testing.assert_array_equal(gt.should_not_match[1], dist > 20)
    np.testing.assert_array_equal(gt.positives[1], dist < 20)  # recall ignores heading
    assert not (gt.should_match & gt.should_not_match).any()
