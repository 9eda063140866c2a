"""Evaluation on an image set in the VPR-Bench layout (eval.vprbench): queries against
references, beside the traversal protocol (eval.evaluate) and written in the same report
format (eval.report_images).

    eval.evaluate_main({"images": DATASET, "runs": [RUN, ...], "out": REPORT})   # or:
    eval.images.evaluate_images(config)      config: an EvalConfig with `images` set

Methods: the appearance descriptor of each run (an appearance run's model, the appearance branch
of a composite run's model; images resized to the run's data.image_size, no hood crop; grey
images repeated to three channels; L1 distances) and the image baselines: NetVLAD, DenseVLAD
(fitted on `fit`: by default a sample of the set's own reference images, unsupervised, or the
images of another VPR-Bench set or traversal dataset), and the sequence methods SeqSLAM and
Multi-Process Fusion, only where the query and reference sets are sequences
(eval.image_sequences). A baseline that cannot handle the images reports why in its row; the
others still run (eval.image_methods).

Metrics (VPR-Bench): Recall@N over the queries with a true match; AP = the area under the
precision-recall curve of each query's best match (label: the match is true; score: its
distance), by the trapezoid, as VPR-Bench's `auc(recall, precision)`; the encoding time per
image (descriptor or features, not reading the file). Each method's (queries x references)
distances are kept in REPORT/distances.npz, by its name, for analyses beyond the report (the
sim-to-real benchmark's statistics are computed from them).
"""

import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from core.errors import ConfigError, DataError
from core.files import write_npz
from core.log import log_to

from . import report_images, sim_to_real
from .config import as_config
from .image_methods import Images, baseline_rows, run_rows
from .image_sequences import sequence_decision
from .metrics import NoTrueMatches, best_match_ap, best_match_pr, recall_at_n
from .runs import distinct_names, runs_with_roles
from .vprbench import open_image_set

logger = logging.getLogger(__name__)


def evaluate_images(config, trust_run=False):
    """Evaluates the runs and baselines of `config` (an EvalConfig, or a dict of its keys) on
    the image set config.images; writes REPORT/report.md, metrics.json and figures/ (and
    REPORT/log.txt) and returns the metrics dict. trust_run=True also reads runs whose files
    hold pickled objects (an older structvpr's; learning.checkpoint)."""
    config = as_config(config)
    if not config.images or not config.out:
        raise ConfigError("evaluate: images and out are required")
    with log_to(config.out):
        return _evaluate(config, trust_run)


def _evaluate(config, trust_run):
    config.recall_ns = sorted(set(config.recall_ns) | {1, 5, 10})
    t_start = time.perf_counter()
    image_set = open_image_set(config.images)
    if not image_set.has_match.any():
        raise DataError(image_set.root / "ground_truth_new.npy", "no query has a true match")
    runs = runs_with_roles(config)
    images = Images(image_set)
    sequence = sequence_decision(config, image_set, images)
    logger.info(
        f"{image_set.name}: {len(image_set.query_paths)} queries "
        f"({int(image_set.has_match.sum())} with a true match), {len(image_set.ref_paths)} "
        f"references; sequences: {'yes' if sequence['used'] else 'no'} ({sequence['why']})"
    )
    rows = run_rows(runs, config, images, trust_run)
    rows += baseline_rows(config, images, sequence)
    if not rows:
        raise ConfigError("evaluate: nothing to evaluate (no run and no baseline)")
    names = distinct_names([r["name"] for r in rows], [r["meta"].get("run") for r in rows])
    for row, name in zip(rows, names):
        row["name"] = name
    methods, curves, units = _score(rows, image_set, config)
    metrics = {
        "config": asdict(config),
        "images": str(image_set.root),
        "dataset": image_set.name,
        "queries": len(image_set.query_paths),
        "references": len(image_set.ref_paths),
        "queries_with_match": int(image_set.has_match.sum()),
        "ground_truth_rows": image_set.rows,
        "sequence": sequence,
        "methods": methods,
    }
    if config.study:
        metrics["study"] = sim_to_real.summarise(sim_to_real.query_rows(methods, units))
    metrics["seconds"] = time.perf_counter() - t_start
    # before metrics.json, the mark of a finished evaluation
    write_npz(
        Path(config.out) / "distances.npz",
        **{r["name"]: r["distances"] for r in rows if r["distances"] is not None},
    )
    report_images.write(config, metrics, curves, image_set)
    return metrics


def _score(rows, image_set, config):
    """({name: its entry in metrics.json's "methods"}, curves for the report, the sim-to-real
    study's units of each method that ran)."""
    methods, curves, units = {}, {}, {}
    for row in rows:
        entry = {
            "kind": row["kind"],
            "metric": row["metric"],
            "status": row["status"],
            "meta": row["meta"],
            "encode_ms": row["encode_ms"],
        }
        if row["distances"] is not None:
            d = row["distances"]
            entry.update(set_metrics(d, image_set.positives, config.recall_ns))
            try:
                p, rc, _ = best_match_pr(d, image_set.positives)
                curves[(row["name"], "query", "ref")] = (p[::-1], rc[::-1])
            except NoTrueMatches:
                pass
            curves[("top1", row["name"])] = d.argmin(1)
            units[row["name"]] = query_units(d, image_set.positives)
            logger.info(
                f"{row['name']}: Recall@1 {100 * entry['recall@1']:.1f} %, AP {entry['ap']:.3f}, "
                f"{row['encode_ms']:.1f} ms per image"
            )
        methods[row["name"]] = entry
    return methods, curves, units


def set_metrics(distances, positives, ns=(1, 5, 10)):
    """{recall@N..., ap, queries_with_match, best_match_correct} of a (Q x R) distance matrix
    against the ground truth; AP is 0 when no query's best match is right."""
    out = {f"recall@{n}": r for n, r in recall_at_n(distances, positives, ns).items()}
    try:
        out["ap"] = best_match_ap(distances, positives)
    except NoTrueMatches:
        out["ap"] = 0.0
    out["best_match_correct"] = int(_best_matches(distances, positives)[1].sum())
    return out


def _best_matches(distances, positives):
    """(each query's best-match distance, whether that match is true: finite and a positive)."""
    d = np.asarray(distances)
    best = d.argmin(1)
    rows = np.arange(len(d))
    return d[rows, best], positives[rows, best] & np.isfinite(d[rows, best])


def query_units(distances, positives):
    """The study's units of one method on an image set: each query's Recall@1 (queries with a
    true match) and its best match's distance and correctness (for the set-level AP)."""
    best, correct = _best_matches(distances, positives)
    return {
        "r1": {int(i): float(correct[i]) for i in np.flatnonzero(positives.any(1))},
        "best": (best, correct),
    }
