"""The PNG figures of both reports (eval.report, eval.report_images): precision-recall curves,
the dimension study (Fig. 4), one pair's distance matrix and the retrieved places. The plot_*
functions save their figure and (but plot_distances) return whether there was anything to draw."""

import numpy as np

from core import plots


def plot_pr(curves, names, q, db, path):
    """The step curves of precision against recall of the methods `names` on pair q x db."""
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


def plot_dim_study(study, path):
    """plot_dims of an evaluation's dimension study (eval.descriptor_studies.dim_study)."""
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


def plot_distances(name, q, db, distances, positives, path):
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


def plot_retrieval(config, curves, names, pairs, traversals, path):
    """Queries of the first pair and the top-1 database frame of each method, framed green
    (within 20 m) or red."""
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


def plot_pr_lines(curves, names, path, title):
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


def plot_image_retrieval(config, curves, names, image_set, path):
    """Queries of an image set and the best reference of each method, framed green (in the
    query's ground truth) or red."""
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
