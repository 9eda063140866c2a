"""REPORT/report.md, metrics.json and the PNG figures of a traversal evaluation (eval.evaluate);
an image set's report is eval.report_images'."""

import logging
from pathlib import Path

from . import report_figures as F
from .report_sim_to_real import section as sim_to_real_section
from .report_tables import num, pct, precision_rows, table, write_report

logger = logging.getLogger(__name__)

NOTES = """\
Definitions. mAP: exhaustive pairwise matching of every query frame against every database
frame; pairs < 5 m apart and < 30 deg of heading should match, pairs > 20 m apart should not,
pairs in between are ignored; AP is sklearn's `average_precision_score` (sum of precision
times recall increments, not interpolated, tied distances one threshold) on the kept pairs,
averaged over the traversal pairs. Recall@N: a query is correct when one of its N nearest
database frames is < 20 m away; queries without any database frame < 20 m are left out.
Distances: L1 for our descriptors, L2 for NetVLAD and DenseVLAD, each sequence method its own
score. The sequence methods (SeqSLAM, Multi-Process Fusion) run on the test frames subsampled
every {spacing} m of travelled distance; SeqSLAM cannot score the first and last ds/2 frames
of a traversal, which count as failures. A pair where no query has a true match is shown as
'no true matches' and left out of the averages.
"""

NETVLAD_PRETRAINED = "weights from the user-supplied checkpoint, conv5 fine-tuned."
NETVLAD_FROM_SCRATCH = (
    "no pretrained weights can be downloaded here, so its VGG16 starts from "
    "a random (Kaiming) initialisation and is trained on our training "
    "traversals only; pass `netvlad.weights` (a pytorch-NetVlad Pitts30k "
    "checkpoint.pth.tar) for the paper's off-the-shelf variant."
)


def write(config, metrics, curves, traversals):
    """The report of `metrics` (eval.evaluate's), with the figures of `curves` (eval.scoring's)
    and the images of `traversals` ({name: Traversal}), in config.out."""
    out = Path(config.out)
    figs = out / "figures"
    (figs / "pr").mkdir(parents=True, exist_ok=True)
    names = list(metrics["methods"])
    md = _intro(config, metrics) + _averages(config, metrics) + _per_pair(metrics)
    if "study" in metrics:
        md.append(sim_to_real_section(metrics["study"]))
    md += _grid_study(metrics) + _dim_study(metrics, figs) + _timings(metrics)
    md.append("## Precision-recall curves per pair\n")
    pr_files = []
    for q, db in metrics["pairs"]:
        path = figs / "pr" / f"{q}__{db}.png"
        if F.plot_pr(curves, names, q, db, path):
            pr_files.append(path)
    for p in pr_files:
        md.append(f"![PR {p.stem}](figures/pr/{p.name})\n")
    md += _distances(curves, figs)
    if F.plot_retrieval(
        config, curves, names, metrics["pairs"], traversals, figs / "retrieval.png"
    ):
        md.append("## Retrieved places\n")
        md.append(
            "Queries of the first pair (left column) and the top-1 database frame of each "
            "descriptor: green = within 20 m, red = wrong.\n\n![retrieval](figures/retrieval.png)\n"
        )
    write_report(out, md, metrics)
    figures = len(pr_files) + 2 + ("distances" in curves)
    logger.info(f"wrote {out / 'report.md'}, {out / 'metrics.json'} and {figures} figures")


def _intro(config, metrics):
    md = [
        "# Place recognition evaluation\n",
        f"Dataset `{config.data}`: {len(metrics['traversals'])} {config.part} traversals "
        "("
        + ", ".join(f"{n} ({metrics['frames'][n]} frames)" for n in metrics["traversals"])
        + "), "
        f"{len(metrics['pairs'])} unique pairs (query x database). "
        f"Evaluation took {metrics['seconds']:.0f} s.\n",
        NOTES.format(spacing=config.spacing_m),
    ]
    nv = metrics["methods"].get("NetVLAD")
    if nv is not None:
        pretrained = nv["meta"].get("pretrained")
        md.append(f"NetVLAD: {NETVLAD_PRETRAINED if pretrained else NETVLAD_FROM_SCRATCH}\n")
    return md


def _averages(config, metrics):
    methods = metrics["methods"]
    ns = [str(n) for n in config.recall_ns]
    rows = []
    for n, method in methods.items():
        m = method["mean"]
        without = m["pairs_without_matches"]
        rows.append(
            [
                n,
                method["metric"],
                num(m.get("ap")),
                *[pct(m.get("recall", {}).get(k)) for k in ns],
                f"{m['pairs']}" + (f" (+{without} without true matches)" if without else ""),
            ]
        )
    header = ["descriptor", "distance", "mAP", *[f"R@{k} %" for k in ns], "pairs"]
    return ["## Averages over all pairs\n", table(header, rows)]


def _cell(row, what):
    if row["status"] != "ok":
        return row["status"]
    return num(row["ap"]) if what == "ap" else pct(row["recall"]["1"])


def _per_pair(metrics):
    methods = metrics["methods"]
    md = []
    for what, title in (("recall", "Recall@1 [%] per pair"), ("ap", "AP per pair")):
        md.append(f"## {title}\n")
        rows = []
        for k, (q, db) in enumerate(metrics["pairs"]):
            rows.append([f"{q} x {db}"] + [_cell(m["pairs"][k], what) for m in methods.values()])
        md.append(table(["query x database", *methods], rows))
    return md


def _grid_study(metrics):
    md = ["## Grid kind and depth (structure-only descriptors, Table II)\n"]
    gs = metrics["grid_study"]
    if not gs:
        return md + ["No structure-only run or stage was given.\n"]
    kinds = ["bo", "so", "ptc"]
    rows = [
        [d]
        + [num(gs[d].get(g, {}).get("ap")) for g in kinds]
        + [pct(gs[d].get(g, {}).get("recall@1")) for g in kinds]
        for d in sorted(gs, key=int)
    ]
    header = ["d_S", *[f"mAP {g}" for g in kinds], *[f"R@1 % {g}" for g in kinds]]
    return md + [table(header, rows)]


def _dim_study(metrics, figs):
    md = ["## Descriptor dimension (Fig. 4)\n"]
    ds = metrics["dim_study"]
    rows = []
    for variant, pts in ds.items():
        for d in sorted(pts, key=int):
            p = pts[d]
            rows.append(
                [
                    variant,
                    d,
                    p.get("skipped") or num(p.get("ap")),
                    "" if "skipped" in p else pct(p.get("recall@1")),
                ]
            )
    md.append(
        table(["variant", "dim_f", "mAP", "R@1 %"], rows) if rows else "No variant to compare.\n"
    )
    if F.plot_dim_study(ds, figs / "dim_study.png"):
        md.append("![mAP and Recall@1 against dim_f](figures/dim_study.png)\n")
    return md


def _timings(metrics):
    tm = metrics["timings"]
    rows = [
        [
            r["descriptor"],
            r.get("precision", "-"),
            f"{r['batch1_ms']:.1f}" if "batch1_ms" in r else r.get("note", "-"),
            f"{r['batched_ms']:.1f} (batch {r['batch']})" if "batched_ms" in r else "-",
        ]
        for r in tm["rows"]
    ]
    md = [
        "## Timings (Table IV)\n",
        f"Milliseconds per descriptor on this machine ({tm['device']}).\n\n"
        + table(["descriptor", "precision", "batch 1", "batched"], rows),
    ]
    chosen = precision_rows(metrics["methods"])
    if chosen:
        md.append(
            f"Precision ({metrics['config']['precision']} asked for):\n\n"
            + table(["method", "precision", "why"], chosen)
        )
    return md


def _distances(curves, figs):
    if "distances" not in curves:
        return []
    name, q, db, _, _ = curves["distances"]
    F.plot_distances(*curves["distances"], figs / "distances.png")
    return [
        "## Distances of one pair\n",
        f"{name}'s distances between every query of {q} (rows) and every database frame of "
        f"{db} (columns), darker = closer, beside the ground truth (frames < 20 m apart, the "
        "Recall@N positives), which is outlined on the distances too.\n\n"
        "![distances](figures/distances.png)\n",
    ]
