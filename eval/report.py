"""REPORT/report.md, metrics.json and the PNG figures of an evaluation (see eval.protocol)."""

import json
from pathlib import Path

import numpy as np

from core import plots
from core.files import write_text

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


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def _num(x):
    return "-" if x is None else f"{x:.3f}"


def _cell(row, what):
    if row["status"] != "ok":
        return row["status"]
    return _num(row["ap"]) if what == "ap" else _pct(row["recall"]["1"])


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out) + "\n"


def write(config, metrics, curves, traversals, log=print):
    out = Path(config.out)
    figs = out / "figures"
    (figs / "pr").mkdir(parents=True, exist_ok=True)
    methods = metrics["methods"]
    names = list(methods)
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
    nv = methods.get("NetVLAD")
    if nv is not None:
        md.append(
            "NetVLAD: "
            + (
                "weights from the user-supplied checkpoint, conv5 fine-tuned."
                if nv["meta"].get("pretrained")
                else "no pretrained weights can be downloaded here, so its VGG16 starts from "
                "a random (Kaiming) initialisation and is trained on our training "
                "traversals only; pass `netvlad.weights` (a pytorch-NetVlad Pitts30k "
                "checkpoint.pth.tar) for the paper's off-the-shelf variant."
            )
            + "\n"
        )

    md.append("## Averages over all pairs\n")
    ns = [str(n) for n in config.recall_ns]
    rows = []
    for n in names:
        m = methods[n]["mean"]
        rows.append(
            [
                n,
                methods[n]["metric"],
                _num(m.get("ap")),
                *[_pct(m.get("recall", {}).get(k)) for k in ns],
                f"{m['pairs']}"
                + (
                    f" (+{m['pairs_without_matches']} without true matches)"
                    if m["pairs_without_matches"]
                    else ""
                ),
            ]
        )
    md.append(_table(["descriptor", "distance", "mAP", *[f"R@{k} %" for k in ns], "pairs"], rows))

    for what, title in (("recall", "Recall@1 [%] per pair"), ("ap", "AP per pair")):
        md.append(f"## {title}\n")
        rows = []
        for k, (q, db) in enumerate(metrics["pairs"]):
            rows.append([f"{q} x {db}"] + [_cell(methods[n]["pairs"][k], what) for n in names])
        md.append(_table(["query x database", *names], rows))

    if "study" in metrics:
        from . import study as study_mod

        md.append(study_mod.markdown(metrics["study"], _table))

    md.append("## Grid kind and depth (structure-only descriptors, Table II)\n")
    gs = metrics["grid_study"]
    if gs:
        kinds = ["bo", "so", "ptc"]
        rows = [
            [d]
            + [_num(gs[d].get(g, {}).get("ap")) for g in kinds]
            + [_pct(gs[d].get(g, {}).get("recall@1")) for g in kinds]
            for d in sorted(gs, key=int)
        ]
        md.append(
            _table(["d_S", *[f"mAP {g}" for g in kinds], *[f"R@1 % {g}" for g in kinds]], rows)
        )
    else:
        md.append("No structure-only run or stage was given.\n")

    md.append("## Descriptor dimension (Fig. 4)\n")
    ds = metrics["dim_study"]
    rows = []
    for variant, pts in ds.items():
        for d in sorted(pts, key=int):
            p = pts[d]
            rows.append(
                [
                    variant,
                    d,
                    p.get("skipped") or _num(p.get("ap")),
                    "" if "skipped" in p else _pct(p.get("recall@1")),
                ]
            )
    md.append(
        _table(["variant", "dim_f", "mAP", "R@1 %"], rows) if rows else "No variant to compare.\n"
    )
    if _plot_dims(ds, figs / "dim_study.png"):
        md.append("![mAP and Recall@1 against dim_f](figures/dim_study.png)\n")

    md.append("## Timings (Table IV)\n")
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
    md.append(
        f"Milliseconds per descriptor on this machine ({tm['device']}).\n\n"
        + _table(["descriptor", "precision", "batch 1", "batched"], rows)
    )
    chosen = [
        [name, r["meta"]["precision"]["precision"], r["meta"]["precision"]["reason"]]
        for name, r in metrics["methods"].items()
        if "precision" in r["meta"]
    ]
    if chosen:
        md.append(
            f"Precision ({metrics['config']['precision']} asked for):\n\n"
            + _table(["method", "precision", "why"], chosen)
        )

    md.append("## Precision-recall curves per pair\n")
    pr_files = []
    for q, db in metrics["pairs"]:
        path = figs / "pr" / f"{q}__{db}.png"
        if _plot_pr(curves, names, q, db, path):
            pr_files.append(path)
    for p in pr_files:
        md.append(f"![PR {p.stem}](figures/pr/{p.name})\n")

    if "distances" in curves:
        name, q, db, _, _ = curves["distances"]
        _plot_distances(*curves["distances"], figs / "distances.png")
        md.append("## Distances of one pair\n")
        md.append(
            f"{name}'s distances between every query of {q} (rows) and every database frame of {db} "
            "(columns), darker = closer, beside the ground truth (frames < 20 m apart, the "
            "Recall@N positives), which is outlined on the distances too.\n\n"
            "![distances](figures/distances.png)\n"
        )

    if _plot_retrieval(config, curves, names, metrics["pairs"], traversals, figs / "retrieval.png"):
        md.append("## Retrieved places\n")
        md.append(
            "Queries of the first pair (left column) and the top-1 database frame of each "
            "descriptor: green = within 20 m, red = wrong.\n\n![retrieval](figures/retrieval.png)\n"
        )

    _write_report(out, md, metrics)
    figures = len(pr_files) + 2 + ("distances" in curves)
    log(f"wrote {out / 'report.md'}, {out / 'metrics.json'} and {figures} figures")


def _write_report(out, md, metrics):
    write_text(out / "report.md", "\n".join(md))
    write_text(out / "metrics.json", json.dumps(metrics, indent=1, default=_json_default) + "\n")


def _json_default(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _plot_pr(curves, names, q, db, path):
    plt = plots.pyplot()
    have = [n for n in names if (n, q, db) in curves]
    if not have:
        return False
    fig, ax = plt.subplots(figsize=(5, 4))
    for n in have:
        p, r = curves[(n, q, db)]
        ax.step(np.r_[0, r], np.r_[p[0], p], where="post", label=n)
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title=f"{q} x {db}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    plots.save(fig, path)
    return True


def _plot_dims(study, path):
    return plot_dims(
        {
            v: {
                int(d): {"ap": (p["ap"], None), "recall@1": (p["recall@1"], None)}
                for d, p in s.items()
                if "skipped" not in p and p.get("ap") is not None
            }
            for v, s in study.items()
        },
        path,
    )


def plot_dims(curves, path):
    """Fig. 4: mAP and Recall@1 against the dimension; curves = {name: {dim: {"ap": (mean,
    spread or None), "recall@1": (mean, spread or None)}}} (spreads drawn as error bars)."""
    curves = {v: s for v, s in curves.items() if s}
    if not curves:
        return False
    plt = plots.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for v, s in curves.items():
        d = sorted(s)
        for ax, key, k in ((axes[0], "ap", 1), (axes[1], "recall@1", 100)):
            spread = [s[x][key][1] for x in d]
            ax.errorbar(
                d,
                [k * s[x][key][0] for x in d],
                fmt="o-",
                capsize=3,
                label=v,
                yerr=None if None in spread else [k * e for e in spread],
            )
    dims = sorted({d for s in curves.values() for d in s})
    for ax, label in zip(axes, ("mAP", "Recall@1 [%]")):
        ax.set(xlabel="dim_f", ylabel=label, xscale="log")
        ax.set_xticks(dims, [str(d) for d in dims])
        ax.minorticks_off()
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    plots.save(fig, path)
    return True


def _plot_distances(name, q, db, distances, positives, path):
    """The (queries x database) distance matrix as an image with the ground truth's outline, and
    the ground truth beside it."""
    plt = plots.pyplot()
    d = np.ma.masked_invalid(distances)  # +inf: places a sequence method cannot score
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharex=True, sharey=True)
    im = axes[0].imshow(d, cmap="viridis", interpolation="nearest", aspect="auto")
    if min(positives.shape) > 1 and 0 < positives.sum() < positives.size:  # contour needs an edge
        axes[0].contour(positives, levels=[0.5], colors="red", linewidths=0.8)
    fig.colorbar(im, ax=axes[0], shrink=0.8, label="distance")
    axes[1].imshow(positives, cmap="Greys", interpolation="nearest", aspect="auto", vmin=0, vmax=1)
    axes[0].set(
        title=f"{name}: distances (red: ground truth)",
        xlabel=f"database frame of {db}",
        ylabel=f"query of {q}",
    )
    axes[1].set(title="ground truth: < 20 m apart (black)", xlabel=f"database frame of {db}")
    fig.tight_layout()
    plots.save(fig, path)


def _plot_retrieval(config, curves, names, pairs, traversals, path):
    q, db = pairs[0]
    have = [n for n in names if ("top1", n, q, db) in curves]
    if not have or config.figure_queries <= 0:
        return False
    plt = plots.pyplot()
    fq = curves[("top1", have[0], q, db)][0]
    rows = np.unique(np.linspace(0, len(fq) - 1, config.figure_queries).astype(int))
    fig, axes = plt.subplots(
        len(rows), 1 + len(have), figsize=(2.2 * (1 + len(have)), 1.8 * len(rows)), squeeze=False
    )
    for i, k in enumerate(rows):
        axes[i, 0].imshow(traversals[q].image(int(fq[k])))
        axes[i, 0].set_title(f"query {q}[{fq[k]}]", fontsize=6)
        for j, n in enumerate(have, 1):
            _, fdb, top1, pos = curves[("top1", n, q, db)]
            ok = bool(pos[k, top1[k]])
            metres = np.linalg.norm(
                traversals[q].poses[fq[k], :3, 3] - traversals[db].poses[fdb[top1[k]], :3, 3]
            )
            ax = axes[i, j]
            ax.imshow(traversals[db].image(int(fdb[top1[k]])))
            for side in ax.spines.values():
                side.set(color="green" if ok else "red", linewidth=4)
            ax.set_title(
                f"{n}: {'right' if ok else 'wrong'}, {metres:.1f} m",
                fontsize=6,
                color="green" if ok else "red",
            )
    _save_grid(fig, axes, path)
    return True


def _save_grid(fig, axes, path):
    """A figure of image tiles, without ticks, saved and closed."""
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    plots.save(fig, path)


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


def write_images(config, metrics, curves, image_set, log=print):
    """REPORT/report.md, metrics.json and figures/ of an image-set evaluation (eval.images)."""
    from . import study as study_mod

    out = Path(config.out)
    figs = out / "figures"
    (figs / "pr").mkdir(parents=True, exist_ok=True)
    methods = metrics["methods"]
    seq = metrics["sequence"]
    md = [
        "# Place recognition evaluation on an image set\n",
        f"Image set `{metrics['images']}` (VPR-Bench layout): {metrics['queries']} queries, "
        f"{metrics['queries_with_match']} of them with a true match, {metrics['references']} "
        f"references. Sequences (SeqSLAM, Multi-Process Fusion run only on them): "
        f"{'yes' if seq['used'] else 'no'} ({seq['why']}). Evaluation took {metrics['seconds']:.0f} s.\n",
        IMAGE_NOTES,
    ]
    fitted = {m["meta"].get("fitted_on") for m in methods.values() if m["meta"].get("fitted_on")}
    if fitted:
        md.append(
            f"NetVLAD and DenseVLAD were fitted on {fitted.pop()}"
            + (
                ": the references are seen, not their labels; pass `--fit` another set or "
                "traversals to keep the evaluated set out of fitting."
                if not config.fit
                else "."
            )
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

    md.append("## Results\n")
    rows = []
    for name, m in methods.items():
        if m["status"] != "ok":
            rows.append([name, m["metric"], "-", "-", "-", "-", "-", m["status"]])
            continue
        rows.append(
            [
                name,
                m["metric"],
                _pct(m["recall@1"]),
                _pct(m["recall@5"]),
                _pct(m["recall@10"]),
                _num(m["ap"]),
                "-" if m["encode_ms"] is None else f"{m['encode_ms']:.1f}",
                m["meta"].get("descriptor") or m["meta"].get("note") or "",
            ]
        )
    md.append(
        _table(["method", "distance", "R@1 %", "R@5 %", "R@10 %", "AP", "ms / image", "note"], rows)
    )
    chosen = [
        [n, m["meta"]["precision"]["precision"], m["meta"]["precision"]["reason"]]
        for n, m in methods.items()
        if "precision" in m["meta"]
    ]
    if chosen:
        md.append(
            f"Precision ({config.precision} asked for):\n\n"
            + _table(["method", "precision", "why"], chosen)
        )
    if "study" in metrics:
        md.append(study_mod.markdown(metrics["study"], _table))

    names = list(methods)
    md.append("## Precision-recall curves\n")
    if _plot_pr_lines(curves, names, figs / "pr" / "query__ref.png", image_set.name):
        md.append("![PR](figures/pr/query__ref.png)\n")
    else:
        md.append("No method has a query whose best match is right.\n")
    if _plot_image_retrieval(config, curves, names, image_set, figs / "retrieval.png"):
        md.append("## Retrieved places\n")
        md.append(
            "Queries (left column) and the best reference of each method: green = in the "
            "query's ground truth, red = wrong.\n\n![retrieval](figures/retrieval.png)\n"
        )
    _write_report(out, md, metrics)
    log(f"wrote {out / 'report.md'}, {out / 'metrics.json'} and figures/")


def _plot_pr_lines(curves, names, path, title):
    """Precision against recall joined by straight lines: the curve whose trapezoid area is
    VPR-Bench's AP."""
    have = [n for n in names if (n, "query", "ref") in curves]
    if not have:
        return False
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))
    for n in have:
        p, r = curves[(n, "query", "ref")]
        ax.plot(r, p, label=n)
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title=title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    plots.save(fig, path)
    return True


def _plot_image_retrieval(config, curves, names, image_set, path):
    have = [n for n in names if ("top1", n) in curves]
    queries = np.flatnonzero(image_set.has_match)
    if not have or config.figure_queries <= 0 or not len(queries):
        return False
    plt = plots.pyplot()
    rows = queries[np.unique(np.linspace(0, len(queries) - 1, config.figure_queries).astype(int))]
    fig, axes = plt.subplots(
        len(rows), 1 + len(have), figsize=(2.2 * (1 + len(have)), 1.8 * len(rows)), squeeze=False
    )
    for i, q in enumerate(rows):
        axes[i, 0].imshow(image_set.query_image(int(q)))
        axes[i, 0].set_title(f"query {q}", fontsize=6)
        for j, n in enumerate(have, 1):
            r = int(curves[("top1", n)][q])
            ok = bool(image_set.positives[q, r])
            ax = axes[i, j]
            ax.imshow(image_set.ref_image(r))
            for side in ax.spines.values():
                side.set(color="green" if ok else "red", linewidth=4)
            ax.set_title(f"{n}: ref {r}", fontsize=6, color="green" if ok else "red")
    _save_grid(fig, axes, path)
    return True
