"""The markdown of a benchmark's report: its header and its tables (Table III per pair and on
average, Table II's grid kinds, Fig. 4's dimension study, the reconstruction per condition)."""

from eval import statistics as S
from eval.report_figures import plot_dims

from .recipe import shape_text
from .scores import only, pair_label, summary, world_name


def table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out) + "\n"


def fmt(score, pct=True):
    """'mean ± spread' of a score, in percent or as a fraction; '-' when unscored."""
    m, s = summary(score)
    if m is None:
        return "-"
    return f"{100 * m:.1f} ± {100 * s:.1f}" if pct else f"{m:.3f} ± {s:.3f}"


def own_shapes(recipe):
    """The runs on grids of their own shape, for the header: " (concat-32: 32x32x16, ...)"."""
    own = [f"{x.name}: {shape_text(x.grid_shape)}" for x in recipe.runs if x.grid_shape]
    return f" ({', '.join(own)})" if own else ""


def header(recipe, recon, first, pairs, labels):
    d = recipe.data
    world_text = f"World `{d.world}`" + (
        f" under world seeds {', '.join(map(str, d.world_seeds))} (drive seeds "
        f"{', '.join(map(str, d.drive_seeds or [d.seed] * len(d.world_seeds)))})"
        if d.world_seeds
        else ""
    )
    return [
        f"# Benchmark `{recipe.name}`\n",
        f"{world_text}, {len(recon) or len(first['traversals'])} traversals at {d.spacing:g} m, "
        f"{d.resolution[0]}x{d.resolution[1]}, reconstruction {recipe.backend}, grids "
        f"{shape_text(recipe.grids.shape)} over {recipe.grids.box[0]:g}x{recipe.grids.box[1]:g}x"
        f"{recipe.grids.box[2]:g} m"
        + own_shapes(recipe)
        + f"; training preset `{recipe.train_preset}`; seeds "
        f"{', '.join(map(str, recipe.seeds))}"
        + (f" in each of {len(labels)} worlds" if len(labels) > 1 else "")
        + ". Test part: "
        + ", ".join(f"{first['frames'][n]}" for n in first["traversals"])
        + f" frames a traversal, {len(pairs)} pairs. Tables: mean over the worlds (each world's "
        "mean over its seeds and pairs) ± the spread (sample standard deviation of the runs' "
        "means over worlds x seeds); SeqSLAM is deterministic. Findings: the paired difference "
        f"of the means with its 95 % interval (a bootstrap of {S.RESAMPLES} resamples, seeded, "
        "drawing worlds, then seeds and traversal pairs within each world); a finding with fewer "
        f"than {S.MIN_SEEDS} seeds a world is not shown whatever its interval. Per world and "
        "seed: `eval/seed-<seed>/report.md`"
        + (" in each `world-<seed>/`" if len(labels) > 1 else "")
        + ".\n",
    ]


def sections(rows, dims, recon, names, pairs, labels, rep):
    """Every table of the report after its findings; the dimension figure written to `rep`."""
    return (
        averages(rows, names, labels)
        + per_pair(rows, names, pairs, recon)
        + grid_kinds(rows, names)
        + dimension(dims, rep)
        + reconstruction(recon)
    )


def averages(rows, names, labels):
    md = ["\n## Average over the pairs (Table III, last row)\n"]
    split = len(labels) > 1
    head = ["method", "Recall@1 [%]", "mAP", "runs"] + [
        f"{w}: {m}" for w in labels if split for m in ("Recall@1 [%]", "mAP")
    ]
    body = [
        [k, fmt(rows[k]["r1"]), fmt(rows[k]["ap"], False), len(rows[k]["seeds"])]
        + [
            x
            for w in labels
            if split
            for x in (
                fmt(S.per_world(rows[k]["r1"]).get(w, {})),
                fmt(S.per_world(rows[k]["ap"]).get(w, {}), False),
            )
        ]
        for k in names
    ]
    md.append(table(head, body))
    empty = [
        f"{k} ({', '.join(world_name(w, f'seed {s}', ' ') for w, s in rows[k]['empty'])})"
        for k in names
        if rows[k]["empty"]
    ]
    if empty:
        md.append("Runs that scored no pair (left out of their rows): " + "; ".join(empty) + ".\n")
    return md


def per_pair(rows, names, pairs, recon):
    md = []
    cols = [k for k in names if rows[k]["r1"]]
    for what, pct, title in (("r1", True, "Recall@1 [%]"), ("ap", False, "mAP")):
        md.append(f"\n## {title} per traversal pair (Table III)\n")
        body = [
            [pair_label(p, recon)] + [fmt(only(rows[k][what], p), pct) for k in cols] for p in pairs
        ]
        md.append(table(["query × database"] + cols, body))
    return md


def grid_kinds(rows, names):
    body = [
        [k.removeprefix("structure-"), fmt(rows[k]["ap"], False), fmt(rows[k]["r1"])]
        for k in names
        if k.startswith("structure-")
    ]
    return [
        "\n## Grid kinds (Table II: structure only)\n",
        table(["grid", "mAP", "Recall@1 [%]"], body),
    ]


def dimension(dims, rep):
    """The dimension study's table and figure; nothing for a recipe without it (eval dims = [])."""
    if not dims:
        return []
    md = ["\n## Descriptor dimension (Fig. 4)\n"]
    all_dims = sorted({d for c in dims.values() for d in c})
    body = [
        [c]
        + [
            f"{fmt(pts[d]['ap'], False)} / {fmt(pts[d]['r1'])}" if d in pts else "-"
            for d in all_dims
        ]
        for c, pts in dims.items()
    ]
    md.append(table(["curve"] + [f"{d}: mAP / R@1" for d in all_dims], body))
    if plot_dims(dimension_summary(dims), rep / "dimension.png"):
        md.append("![dimension study](dimension.png)\n")
    return md


def dimension_summary(dims):
    """{curve: {dim: {"ap", "recall@1": (mean, spread)}}} of the dimension study."""
    return {
        c: {d: {"ap": summary(v["ap"]), "recall@1": summary(v["r1"])} for d, v in pts.items()}
        for c, pts in dims.items()
    }


def reconstruction(recon):
    head = [
        "traversal",
        "condition",
        "frames",
        "tracked without a loss [%]",
        "median error within 20 m [%]",
        "drift over 10 m [%]",
        "ATE aligned [m]",
        "points/frame",
    ]
    body = [
        [
            world_name(*n),
            q["condition"],
            q["frames"],
            f"{100 * q['tracked_fraction']:.1f}",
            _pct(q["error_20m"]),
            _pct(q["drift"]),
            _num(q["ate_aligned_m"], 2),
            _num(q["points_per_frame"], 0),
        ]
        for n, q in recon.items()
    ]
    return ["\n## Reconstruction quality per condition\n", table(head, body)]


def _pct(x):
    return "-" if x is None else f"{100 * x:.2f}"


def _num(x, digits):
    return "-" if x is None else f"{x:.{digits}f}"
