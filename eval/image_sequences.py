"""Whether the query and reference sets of an image set are sequences (sequence_decision), so
that the sequence methods (SeqSLAM, Multi-Process Fusion) run on them. Decided by the
`sequence` setting, else the set's sequence.json, else the table of known VPR-Bench sets, else
a test of the images' order (order_ratio); never by the ground truth alone, whose query i <->
reference i holds for unrelated places too."""

import cv2
import numpy as np

from .baselines.images import gray
from .vprbench import SEQUENCE_FILE, known_set

# Content test: sequences where the median distance between consecutive images is below this
# share of the median between random ones. Measured: drives 0.32-0.49 (Corridor, GardensPoint),
# unrelated places 0.88 (ESSEX3IN1); Nordland's every 100th frame, 0.89, is too sparse to show
# its order, and the table of known sets names it.
ORDER_RATIO = 0.6


def order_ratio(images, which, pairs=200, seed=0):
    """Median distance between consecutive images of "query" or "ref" over the median between
    random pairs of them (two or more apart), on 16x12 grey thumbnails normalised to zero mean
    and unit variance (mean absolute difference); up to `pairs` consecutive pairs evenly spread.
    Low for a drive (neighbours overlap), about 1 for unrelated places; None below 10 images."""
    n = images.count(which)
    if n < 10:
        return None
    starts = np.unique(np.linspace(0, n - 2, min(pairs, n - 1)).astype(int))
    idx = np.unique(np.concatenate([starts, starts + 1]))
    t = np.stack(
        [
            cv2.resize(gray(im), (16, 12), interpolation=cv2.INTER_AREA).ravel()
            for im in images.get(which, idx)
        ]
    ).astype(np.float64)
    t = (t - t.mean(1, keepdims=True)) / np.maximum(t.std(1, keepdims=True), 1e-6)
    at = {int(i): k for k, i in enumerate(idx)}
    consecutive = [np.abs(t[at[i]] - t[at[i + 1]]).mean() for i in starts]
    a, b = np.random.default_rng(seed).choice(len(idx), (2, 4 * len(starts)))
    apart = np.abs(idx[a] - idx[b]) > 1
    others = np.median(np.abs(t[a[apart]] - t[b[apart]]).mean(1)) if apart.any() else 0.0
    return float(np.median(consecutive) / others) if others > 0 else None


def sequence_decision(config, image_set, images):
    """Whether the query and reference sets are sequences (SeqSLAM and Multi-Process Fusion
    run only then) and the rule that decided: {"used", "rule", "why", "setting"}, and the
    content test's "order_ratio" {query, ref} where it decided."""
    out = {"setting": config.sequence}
    yes_no = {True: "yes", False: "no"}
    if config.sequence != "auto":
        return {
            **out,
            "used": config.sequence == "yes",
            "rule": "setting",
            "why": f"sequence = {config.sequence}",
        }
    if image_set.sequence is not None:
        m = image_set.sequence
        return {
            **out,
            "used": m["query"] and m["ref"],
            "rule": "metadata",
            "why": f"{SEQUENCE_FILE}: query {yes_no[m['query']]}, ref {yes_no[m['ref']]}",
        }
    known = known_set(image_set.name)
    if known:
        return {**out, "used": known[1], "rule": "known set", "why": f"known set {known[0]}"}
    ratio = {w: order_ratio(images, w) for w in ("query", "ref")}
    used = all(r is not None and r < ORDER_RATIO for r in ratio.values())
    shown = ", ".join(
        f"{w} {'too few images' if r is None else f'{r:.2f}'}" for w, r in ratio.items()
    )
    return {
        **out,
        "used": used,
        "rule": "content test",
        "order_ratio": ratio,
        "why": f"content test: consecutive / random image distance {shown}, "
        f"{'both' if used else 'not both'} below {ORDER_RATIO}",
    }
