"""REPORT/report.md, metrics.json and figures/ of an image-set evaluation (eval.images), in the
format of the traversal evaluation's (eval.report)."""

import logging
from pathlib import Path

from . import report_figures as F
from .report_sim_to_real import section as sim_to_real_section
from .report_tables import num, pct, precision_rows, table, write_report

logger = logging.getLogger(__name__)

IMAGE_NOTES = """\
Definitions (VPR-Bench's, `performance_comparison.py`). Recall@N: a query is correct when one
of its N nearest references is in its ground-truth list; queries without a true match (an
empty list or [-1]) are left out. AP: one sample per query, its best (nearest) reference,
labelled true when that reference is in the query's list (queries without a true match are
always false), scored by its distance; precision-recall over the thresholds (recall's
denominator: the queries whose best match is true) and AP = the area under it by the
trapezoid, as VPR-Bench's `auc(recall, precision)`. This is not the traversal protocol's
exhaustive-pairs AP (sklearn's step sum): the two definitions can differ by up to a factor of 2
on the same scores. Distances: L1 for our descriptors, L2 for NetVLAD and DenseVLAD, each
sequence method its own score. Encoding: milliseconds per image for the descriptor (or the
sequence method's features), image decoding not included.
"""


FITTED_ON_ITSELF = (
    ": the references are seen, not their labels; pass `--fit` another set or "
    "traversals to keep the evaluated set out of fitting."
)


def write(config, metrics, curves, image_set):
    """The report of `metrics` (eval.images'), with the figures of `curves`, in config.out."""
    out = Path(config.out)
    figs = out / "figures"
    (figs / "pr").mkdir(parents=True, exist_ok=True)
    methods = metrics["methods"]
    md = _intro(config, metrics) + _results(config, methods)
    if "study" in metrics:
        md.append(sim_to_real_section(metrics["study"]))
    names = list(methods)
    md.append("## Precision-recall curves\n")
    if F.plot_pr_lines(curves, names, figs / "pr" / "query__ref.png", image_set.name):
        md.append("![PR](figures/pr/query__ref.png)\n")
    else:
        md.append("No method has a query whose best match is right.\n")
    if F.plot_image_retrieval(config, curves, names, image_set, figs / "retrieval.png"):
        md.append("## Retrieved places\n")
        md.append(
            "Queries (left column) and the best reference of each method: green = in the "
            "query's ground truth, red = wrong.\n\n![retrieval](figures/retrieval.png)\n"
        )
    write_report(out, md, metrics)
    logger.info(f"wrote {out / 'report.md'}, {out / 'metrics.json'} and figures/")


def _intro(config, metrics):
    methods, seq = metrics["methods"], metrics["sequence"]
    md = [
        "# Place recognition evaluation on an image set\n",
        f"Image set `{metrics['images']}` (VPR-Bench layout): {metrics['queries']} queries, "
        f"{metrics['queries_with_match']} of them with a true match, {metrics['references']} "
        f"references. Sequences (SeqSLAM, Multi-Process Fusion run only on them): "
        f"{'yes' if seq['used'] else 'no'} ({seq['why']}). "
        f"Evaluation took {metrics['seconds']:.0f} s.\n",
        IMAGE_NOTES,
    ]
    fitted = {m["meta"].get("fitted_on") for m in methods.values() if m["meta"].get("fitted_on")}
    if fitted:
        md.append(
            f"NetVLAD and DenseVLAD were fitted on {fitted.pop()}"
            + ("." if config.fit else FITTED_ON_ITSELF)
            + " Without a user-supplied checkpoint (`netvlad.weights`) NetVLAD's VGG16 starts "
            "from a random initialisation.\n"
        )
    ours = [m for m in methods.values() if m["kind"] == "ours" and "image_size" in m["meta"]]
    if ours:
        md.append(
            "Our runs see each image resized to the size the run was trained on ("
            + ", ".join(sorted({"x".join(map(str, m["meta"]["image_size"])) for m in ours}))
            + "), without a hood crop; grey images repeated to three channels.\n"
        )
    return md


def _results(config, methods):
    rows = []
    for name, m in methods.items():
        if m["status"] != "ok":
            rows.append([name, m["metric"], "-", "-", "-", "-", "-", m["status"]])
            continue
        rows.append(
            [
                name,
                m["metric"],
                pct(m["recall@1"]),
                pct(m["recall@5"]),
                pct(m["recall@10"]),
                num(m["ap"]),
                "-" if m["encode_ms"] is None else f"{m['encode_ms']:.1f}",
                m["meta"].get("descriptor") or m["meta"].get("note") or "",
            ]
        )
    header = ["method", "distance", "R@1 %", "R@5 %", "R@10 %", "AP", "ms / image", "note"]
    md = ["## Results\n", table(header, rows)]
    chosen = precision_rows(methods)
    if chosen:
        md.append(
            f"Precision ({config.precision} asked for):\n\n"
            + table(["method", "precision", "why"], chosen)
        )
    return md
