"""The scores of a traversal evaluation: each source's distances on every traversal pair, its AP
and Recall@N there (pair_metrics) and their means (average), and the curves the report draws."""

import logging
import time

import numpy as np

from .metrics import (
    NoTrueMatches,
    average_precision,
    ground_truth,
    pairwise_distances,
    pr_curve,
    recall_at_n,
)
from .sources import frame_images

logger = logging.getLogger(__name__)


def pair_metrics(distances, gt, ns):
    """{ap, recall: {N: r}, queries, queries_with_match, status} of one traversal pair; status
    'no true matches' (and no numbers) when no query has a true match."""
    row = {
        "queries": int(distances.shape[0]),
        "database_frames": int(distances.shape[1]),
        "queries_with_match": int(gt.positives.any(1).sum()),
        "status": "ok",
        "ap": None,
        "recall": None,
    }
    try:
        row["recall"] = {str(n): r for n, r in recall_at_n(distances, gt.positives, ns).items()}
    except NoTrueMatches:
        row["status"] = "no true matches"
        return row
    try:
        row["ap"] = average_precision(distances, gt.should_match, gt.should_not_match)
    except NoTrueMatches:
        row["status"] = "no should-match pair"
    return row


def average(rows):
    """The mean AP and Recall@N over the pairs with true matches, and how many had none."""
    ok = [r for r in rows if r["status"] == "ok"]
    out = {"pairs": len(ok), "pairs_without_matches": len(rows) - len(ok)}
    if ok:
        out["ap"] = float(np.mean([r["ap"] for r in ok]))
        out["recall"] = {n: float(np.mean([r["recall"][n] for r in ok])) for n in ok[0]["recall"]}
    return out


class _ImageCache:
    """The images of (traversal, frames), read once for every sequence method."""

    def __init__(self):
        self.images = {}

    def __call__(self, t, frames):
        key = (t.name, tuple(int(i) for i in frames))
        if key not in self.images:
            self.images[key] = frame_images(t, frames)
        return self.images[key]


def score_sources(sources, pairs, by_name, frames_of, config):
    """({source name: its entry in metrics.json's "methods"}, curves for the report): every
    source on every pair (query, database); curves holds each pair's PR curve per source, the
    first pair's top-1 matches (the retrieval figure) and the first source's distances there."""
    results, curves, images = {}, {}, _ImageCache()
    for src in sources:
        t0 = time.perf_counter()
        rows = []
        for q, db in pairs:
            tq, tdb = by_name[q], by_name[db]
            d, fq, fdb = _distances(src, tq, tdb, frames_of[q], frames_of[db], images)
            gt = ground_truth(tq.poses[fq], tdb.poses[fdb])
            rows.append({"query": q, "database": db, **pair_metrics(d, gt, config.recall_ns)})
            if rows[-1]["status"] == "ok":
                _add_curves(curves, src, (q, db) == pairs[0], q, db, d, gt, fq, fdb)
        if hasattr(src.meta.get("baseline"), "choice"):  # the CNN baselines' precision
            src.meta["precision"] = src.meta["baseline"].choice.as_dict()
        results[src.name] = {
            "kind": src.kind,
            "metric": src.metric,
            "meta": _jsonable_meta(src.meta),
            "pairs": rows,
            "mean": average(rows),
        }
        mean = _shown_mean(results[src.name]["mean"])
        logger.info(f"{src.name}: {mean} ({time.perf_counter() - t0:.1f} s)")
    return results, curves


def _add_curves(curves, src, first_pair, q, db, d, gt, fq, fdb):
    p, r, _ = pr_curve(d, gt.should_match, gt.should_not_match)
    curves[(src.name, q, db)] = (p, r)
    if first_pair and src.kind != "sequence":  # for the retrieval figure
        curves[("top1", src.name, q, db)] = (fq, fdb, d.argmin(1), gt.positives)
    if first_pair and "distances" not in curves:  # the first method's matrix
        curves["distances"] = (src.name, q, db, d, gt.positives)


def _distances(src, tq, tdb, fq, fdb, images):
    """(distances, query frames, database frames) of `src` on a pair: a sequence method on its
    spaced frames (features computed once a traversal), the others on the test frames."""
    if src.kind == "sequence":
        fq, fdb = src.frames[tq.name], src.frames[tdb.name]
        b, feats = src.meta["baseline"], src.meta.setdefault("features", {})
        for t, f in ((tq, fq), (tdb, fdb)):
            if t.name not in feats:
                feats[t.name] = b.features(images(t, f))
        return b.distances_from_features(feats[tq.name], feats[tdb.name]), fq, fdb
    return (
        pairwise_distances(
            src.descriptors[tq.name][fq], src.descriptors[tdb.name][fdb], src.metric
        ),
        fq,
        fdb,
    )


def _jsonable_meta(meta):
    return {k: v for k, v in meta.items() if k not in ("baseline", "raw", "train_raw", "features")}


def _shown_mean(m):
    if not m["pairs"]:
        return "no pair with true matches"
    return f"mAP {m['ap']:.3f}, Recall@1 {100 * m['recall']['1']:.1f} % over {m['pairs']} pairs"
