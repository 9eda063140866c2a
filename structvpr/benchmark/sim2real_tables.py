"""The markdown of the sim-to-real study's report (sim2real_report), from its results alone:
the header (the variants, the sets, how cells and verdicts are made, the machine and the
time), a table a metric, the verdicts per set, the baselines that did not run and the time."""

import json

from eval import statistics as S

from .sim2real import BASELINES, variant_data
from .tables import table

METRICS = (
    ("recall@1", "Recall@1 [%]", 100.0),
    ("recall@5", "Recall@5 [%]", 100.0),
    ("ap", "AP", 1.0),
)


def markdown(r, results):
    """The parts of report.md (to be joined by newlines)."""
    sets = list(results["sets"])
    md = header(r, results)
    for key, title, scale in METRICS:
        md += [
            f"## {title}\n",
            table(["method", *sets], cells(results["methods"], sets, key, scale)),
        ]
    md += verdict_sections(r, sets, results["verdicts"])
    lines = [
        f"- {name} on {s}: {why}"
        for s, info in results["sets"].items()
        for name, why in info["not_run"].items()
    ]
    if lines:
        md += ["Baselines that did not run:\n", "\n".join(lines) + "\n"]
    times = results["seconds"]
    rows = [[k, f"{v:.0f}"] for k, v in times.items()] + [["total", f"{sum(times.values()):.0f}"]]
    return md + ["## Time\n", table(["step", "seconds"], rows)]


def cells(rows, sets, key, scale):
    """The table rows of metric `key`: 'mean ± spread' a cell, a baseline's value alone."""
    digits = 1 if scale == 100.0 else 3
    out = []
    for name, row in rows.items():
        line = [name]
        for s in sets:
            v = list(row["sets"].get(s, {}).get(key, {}).values())
            if not v:
                line.append("-")
            elif row["kind"] == "baseline":
                line.append(f"{scale * v[0]:.{digits}f}")
            else:
                mean, spread = sum(v) / len(v), max(v) - min(v)
                line.append(f"{scale * mean:.{digits}f} ± {scale * spread:.{digits}f}")
        out.append(line)
    return out


def interval(c, scale, digits):
    """'+2.2 [-1.1, +5.4]': a comparison's difference and interval (scale 100: points)."""
    if c["difference"] is None:
        return "-"
    f = f"{{:+.{digits}f}}"
    return (
        f"{f.format(scale * c['difference'])} [{f.format(scale * c['low'])}, "
        f"{f.format(scale * c['high'])}]"
    )


def verdict_sections(r, sets, verdicts):
    md = [
        "## Verdicts\n",
        "Each variant against its random initialisation and each baseline, per set: the "
        f"variant minus the other (Recall@1 in points, AP) with its {100 * S.LEVEL:.0f} % "
        'interval, and whether "the variant beats it" holds, does not hold or is not shown.\n',
    ]
    head = ["variant", "against", "R@1: variant − other", "beats it (R@1)"]
    head += ["AP: variant − other", "beats it (AP)"]
    for s in sets:
        body = [
            [
                v,
                c["against"],
                interval(c["recall@1"], 100.0, 1),
                c["recall@1"]["verdict"],
                interval(c["ap"], 1.0, 3),
                c["ap"]["verdict"],
            ]
            for v, cs in verdicts[s].items()
            for c in cs
        ]
        md += [f"### {s}\n", table(head, body)]
        md.append(
            "Each run's scores: "
            + ", ".join(f"`eval/{s}/{v.name}/report.md`" for v in r.variants)
            + f"; the baselines' `eval/{s}/{BASELINES}/report.md`.\n"
        )
    return md


def data_text(r, v):
    """A variant's line in the header: its data and its own training keys."""
    d = variant_data(r, v)
    drawn = f" and {d.randomize} drawn from `{d.randomization}`" if d.randomize else ""
    conditions = ", ".join(d.conditions) or "none"
    worlds = f" under world seeds {', '.join(map(str, d.world_seeds))}" if d.world_seeds else ""
    distance = "a lap" if d.distance is None else f"{d.distance:g} m"
    train = f"; its training keys {json.dumps(v.train)}" if v.train else ""
    return (
        f"- `{v.name}`: world `{d.world}`{worlds}, conditions {conditions}{drawn}; {distance} "
        f"at {d.spacing:g} m, {d.resolution[0]}x{d.resolution[1]}{train}"
    )


def header(r, results):
    sets = results["sets"]
    info = [
        [
            n,
            s["queries"],
            s["queries_with_match"],
            s["references"],
            "yes" if s["sequence"] else "no",
        ]
        for n, s in sets.items()
    ]
    fitted = sorted({f for s in sets.values() for f in s["fitted_on"]})
    machines = results["machines"]
    ran_on = "; ".join(f"{m['cpu']} ({m['cores']} cores, {m['workers']} workers)" for m in machines)
    total = sum(results["seconds"].values())
    return [
        f"# Sim-to-real study `{r.name}`\n",
        "Appearance descriptors trained on generated traversals only (training preset "
        f"`{r.train_preset}`, seeds {', '.join(map(str, r.seeds))}), scored on real image sets "
        "(VPR-Bench layout) beside the networks they started from (random-init: rebuilt from "
        "each run's seed, no training) and the image baselines. The variants:\n",
        "\n".join(data_text(r, v) for v in r.variants) + "\n",
        table(["set", "queries", "with a true match", "references", "sequences"], info),
        "Recall@N over the queries with a true match; AP is VPR-Bench's, of each query's best "
        "match (eval.images). Cells: the mean ± the spread (max − min) over the seeds; the "
        "baselines are deterministic (one value)"
        + (f"; NetVLAD and DenseVLAD fitted on {'; '.join(fitted)}" if fitted else "")
        + ". SeqSLAM and Multi-Process Fusion run only on sets of sequences.\n",
        f"Verdicts: a paired bootstrap (eval.statistics) of {S.RESAMPLES} resamples (seeded), "
        "each drawing the set's queries with replacement and the seeds (a run and its "
        "random-init drawn together); Recall@1 is the mean over the drawn queries with a true "
        "match, AP is recomputed on the drawn queries (compare_ap); the "
        f"{100 * S.LEVEL:.0f} % percentile interval decides: holds above 0, does not hold "
        f"below, not shown otherwise, and not shown (N seeds) with fewer than {S.MIN_SEEDS} "
        "seeds whatever the interval.\n",
        f"Ran on {ran_on or 'an unrecorded machine'}; total time {total:.0f} s "
        f"({total / 60:.1f} min), the sum of the steps in the last table.\n",
    ]
