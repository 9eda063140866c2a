"""Place-recognition metrics of the paper (Sec. IV-B): exhaustive pairwise matching (AP over
should / should-not pairs) and nearest-neighbour retrieval (Recall@N), plus the distance
matrices and exact nearest-neighbour search they run on.

Conventions: `distances` is (queries x database), smaller is closer; +inf means "never
retrieved / never matched" (the sequence baselines use it for places they cannot score); NaN
is always an error. AP follows `sklearn.metrics.average_precision_score` on the kept pairs:
AP = sum_n (R_n - R_{n-1}) P_n, not interpolated, tied distances form one threshold.
"""

from collections import namedtuple

import faiss
import numpy as np

from core.errors import EvalError
from core.frames import heading_differences_deg, position_distances


class NoTrueMatches(EvalError):
    """No query has a true match (e.g. two traversals on routes that do not overlap): the
    metric is undefined, and the report says so instead of printing 0 or NaN."""


GroundTruth = namedtuple("GroundTruth", "should_match should_not_match positives")
GroundTruth.__doc__ = """Boolean (queries x database) masks: `should_match` (< 5 m and < 30 deg
heading), `should_not_match` (> 20 m), `positives` for Recall@N (< 20 m)."""

_METRICS = {"l1": faiss.METRIC_L1, "l2": faiss.METRIC_L2}


def ground_truth(
    query_poses, database_poses, match_m=5.0, match_heading_deg=30.0, no_match_m=20.0, recall_m=20.0
):
    """Ground truth of a traversal pair from camera-to-world poses (N x 4 x 4), paper Sec. IV-B:
    should match < `match_m` apart and < `match_heading_deg` heading difference, should not
    match > `no_match_m` apart (between: ignored), Recall@N positive < `recall_m`."""
    dist = position_distances(query_poses, database_poses)
    heading = heading_differences_deg(query_poses, database_poses)
    return GroundTruth(
        should_match=(dist < match_m) & (heading < match_heading_deg),
        should_not_match=dist > no_match_m,
        positives=dist < recall_m,
    )


def _descriptors(x, name):
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.ndim != 2:
        raise EvalError(f"{name}: expected an (N x D) descriptor array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise EvalError(
            f"{name}: {np.count_nonzero(~np.isfinite(x).all(1))} descriptor(s) contain NaN or inf"
        )
    return x


def _pair(query, database, metric):
    q, db = _descriptors(query, "query descriptors"), _descriptors(database, "database descriptors")
    if q.shape[1] != db.shape[1]:
        raise EvalError(f"descriptor dimensions differ: query {q.shape[1]}, database {db.shape[1]}")
    if metric not in _METRICS:
        raise EvalError(f"unknown metric {metric!r}; known: {', '.join(_METRICS)}")
    return q, db


def pairwise_distances(query, database, metric="l1", chunk=4096):
    """(Q x B) float32 L1 or L2 (not squared) distances, computed `chunk` queries at a time
    with faiss' SIMD kernels (2000 x 2000 x 256 in ~0.05 s here)."""
    q, db = _pair(query, database, metric)
    out = np.empty((len(q), len(db)), np.float32)
    for i in range(0, len(q), chunk):
        d = faiss.pairwise_distances(q[i : i + chunk], db, _METRICS[metric])
        out[i : i + chunk] = np.sqrt(np.maximum(d, 0)) if metric == "l2" else d
    return out


def nearest(query, database, k, metric="l1"):
    """Exact k nearest database entries of each query: (distances, indices), both (Q x k),
    closest first. For databases too large for a full distance matrix."""
    q, db = _pair(query, database, metric)
    k = min(int(k), len(db))
    index = (
        faiss.IndexFlatL2(q.shape[1])
        if metric == "l2"
        else faiss.IndexFlat(q.shape[1], faiss.METRIC_L1)
    )
    index.add(db)
    d, i = index.search(q, k)
    return (np.sqrt(np.maximum(d, 0)) if metric == "l2" else d), i


def _check_matrix(distances, *masks):
    d = np.asarray(distances)
    if d.ndim != 2:
        raise EvalError(f"distances: expected a (queries x database) matrix, got shape {d.shape}")
    if np.isnan(d).any():
        raise EvalError(f"distances: {np.count_nonzero(np.isnan(d))} entries are NaN")
    out = [d]
    for name, m in masks:
        m = np.asarray(m, dtype=bool)
        if m.shape != d.shape:
            raise EvalError(f"{name}: shape {m.shape} does not match distances {d.shape}")
        out.append(m)
    return out


def recall_at_n(distances, positives, ns=(1, 5, 10)):
    """{N: fraction of queries with a positive among their N nearest}. Queries without any
    positive are left out (paper Sec. IV-B); raises NoTrueMatches when none is left. Ties in
    distance are broken by database index (as a stable sort or faiss would); entries at +inf
    are never retrieved."""
    d, pos = _check_matrix(distances, ("positives", positives))
    keep = pos.any(1)
    if not keep.any():
        raise NoTrueMatches("no query has a true match in the database")
    d, pos = d[keep], pos[keep]
    # Rank of the first positive in the stable order: all entries strictly closer, plus equal
    # ones with a smaller index than the earliest closest positive.
    dp = np.where(pos, d, np.inf).min(1)
    first = np.argmax(pos & (d == dp[:, None]), axis=1)
    before = (d < dp[:, None]).sum(1) + (
        (d == dp[:, None]) & (np.arange(d.shape[1]) < first[:, None])
    ).sum(1)
    found = np.isfinite(dp)
    return {int(n): float(np.mean(found & (before < n))) for n in ns}


def recall_from_neighbors(neighbors, positives, ns=(1, 5, 10)):
    """Recall@N from ranked neighbour indices (Q x K, closest first, -1 = none, as `nearest`
    returns); `positives` is the (Q x B) mask. Same rules as `recall_at_n`."""
    nb = np.asarray(neighbors)
    pos = np.asarray(positives, dtype=bool)
    if nb.ndim != 2 or pos.ndim != 2 or len(nb) != len(pos):
        raise EvalError(f"neighbors {nb.shape} and positives {pos.shape} do not agree")
    if max(ns) > nb.shape[1]:
        raise EvalError(f"Recall@{max(ns)} needs {max(ns)} neighbours, got {nb.shape[1]}")
    keep = pos.any(1)
    if not keep.any():
        raise NoTrueMatches("no query has a true match in the database")
    nb, pos = nb[keep], pos[keep]
    hit = np.take_along_axis(pos, np.maximum(nb, 0), 1) & (nb >= 0)
    return {int(n): float(hit[:, :n].any(1).mean()) for n in ns}


def _pr_points(distances, should_match, should_not_match):
    d, sm, snm = _check_matrix(
        distances, ("should_match", should_match), ("should_not_match", should_not_match)
    )
    if (sm & snm).any():
        raise EvalError(
            f"{np.count_nonzero(sm & snm)} pairs are both should-match and should-not-match"
        )
    pos = np.sort(d[sm], axis=None)
    if pos.size == 0:
        raise NoTrueMatches("no pair should match")
    neg = np.sort(d[snm], axis=None)
    # One threshold per distinct positive distance: only there does recall change, and ties
    # (equal distances) enter together, as in sklearn.
    thr, count = np.unique(pos, return_counts=True)
    tp = np.cumsum(count)
    fp = np.searchsorted(neg, thr, side="right")
    return thr, count, tp / (tp + fp), tp / pos.size


def average_precision(distances, should_match, should_not_match):
    """AP of exhaustive pairwise matching: a pair is matched when its distance is <= the
    threshold, swept over all distances; pairs in neither mask are ignored. Equal to
    sklearn's average_precision_score(y, -d) on the kept pairs. Raises NoTrueMatches when no
    pair should match."""
    _, count, precision, _ = _pr_points(distances, should_match, should_not_match)
    return float(np.sum(count * precision) / np.sum(count))


def pr_curve(distances, should_match, should_not_match):
    """(precision, recall, thresholds) at every threshold where recall changes, recall
    increasing, for plotting (the corners of the step curve whose area is the AP)."""
    thr, _, precision, recall = _pr_points(distances, should_match, should_not_match)
    return precision, recall, thr


def best_match_pr(distances, positives):
    """VPR-Bench's precision-recall (`performance_comparison.py`): one sample per query, its
    best (nearest) database entry; label = that entry is a true match, score = minus its
    distance. Queries without a true match count (always as wrong matches); a query whose row
    is all +inf is never matched. Returns (precision, recall, thresholds) as sklearn's
    precision_recall_curve gives them (recall decreasing to the final point P=1, R=0; the
    thresholds are distances, the loosest first); recall's denominator is the number of queries
    whose best match is right. Raises NoTrueMatches when no query's best match is right (recall
    undefined)."""
    d, pos = _check_matrix(distances, ("positives", positives))
    best = np.argmin(d, axis=1)  # ties: the smallest index, as np.argmax in VPR-Bench
    dist = d[np.arange(len(d)), best]
    keep = np.isfinite(dist)
    label, dist = pos[np.arange(len(d)), best][keep], dist[keep]
    if not label.any():
        raise NoTrueMatches("no query's best match is a true match")
    order = np.argsort(dist, kind="stable")
    dist, label = dist[order], label[order]
    last = np.r_[np.flatnonzero(np.diff(dist)), len(dist) - 1]  # tied distances: one threshold
    tp = np.cumsum(label)[last]
    fp = (last + 1) - tp
    precision, recall = tp / (tp + fp), tp / tp[-1]
    # as sklearn >= 1.x: every threshold, the loosest first, then the point (P=1, R=0)
    return np.r_[precision[::-1], 1.0], np.r_[recall[::-1], 0.0], dist[last][::-1]


def best_match_ap(distances, positives):
    """VPR-Bench's AUC-PR: sklearn.metrics.auc(recall, precision) (the trapezoid) of
    best_match_pr. Not sklearn's average_precision_score (the step sum `average_precision`
    uses): on the same scores the two can differ widely."""
    precision, recall, _ = best_match_pr(distances, positives)
    return float(-np.trapezoid(precision, recall))
