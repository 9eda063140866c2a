"""DIR/report/ of a benchmark: the evaluations of every world and seed brought together.

A method's score is its Recall@1 and AP on each traversal pair, per world and seed. Tables give
the mean over the worlds (each world's mean over its seeds and pairs) with the spread of the
runs' means (sample standard deviation over worlds x seeds), and each world beside the pool.
Every finding of the paper is a paired comparison on the same pairs and seeds (eval.statistics:
the difference with its 95 % bootstrap interval, over worlds, seeds and pairs) and says
holds / does not hold / not shown by that interval alone.
"""

import json
from pathlib import Path

import numpy as np

from core.files import write_text
from eval import statistics as S
from structvpr.benchmark import shape_text, worlds

# Table III's columns, then the upper bound; rows not listed (other runs) follow
COLUMNS = [
    "concat",
    "weighted",
    "linear",
    "mlp",
    "appearance",
    "structure-bo",
    "NetVLAD",
    "Multi-Process Fusion",
    "DenseVLAD",
]
SINGLE_IMAGE_BASELINES = ["NetVLAD", "DenseVLAD"]
FUSIONS = ("concat", "weighted", "linear", "mlp")
NON_INFERIORITY_MARGIN = 0.02  # of Recall@1: "at least as good" means "not worse by 2 points"
HARD = 0.8  # "well below 90 %": the interval's upper end 10 points below
PAPER_R1 = "paper R@1: NetVLAD 90.0, MPF 89.3, DenseVLAD 83.1, SeqSLAM 73.1"


def own_shapes(recipe):
    """The runs on grids of their own shape, for the report's header: " (concat-32: 32x32x16, ...)"."""
    own = [f"{x.name}: {shape_text(x.grid_shape)}" for x in recipe.runs if x.grid_shape]
    return f" ({', '.join(own)})" if own else ""


def method_key(name, result, runs):
    """The row of a metrics.json method across seeds: the recipe's run name, its branch stages
    as appearance / structure-<grid>[-<its own grid shape>], a baseline by its name."""
    meta = result["meta"]
    if result["kind"] != "ours":
        return name
    run = Path(meta["run"]).name.rsplit("-s", 1)[0]
    stage = meta.get("stage")
    if stage is None:
        return run
    if stage == "appearance":
        return "appearance" if run == runs[0].name else f"{run} appearance"
    r = next((r for r in runs if r.name == run), None)
    own_shape = f"-{shape_text(r.grid_shape)}" if r is not None and r.grid_shape else ""
    return f"structure-{r.grid if r is not None else 'bo'}{own_shape}"


def _new_row(kind):
    return {"kind": kind, "r1": {}, "ap": {}, "seeds": [], "empty": []}


def collect(recipe, out):
    """rows {key: {"kind", "r1" / "ap": {world: {seed: {(world, query, db): value}}}, "seeds":
    [(world, seed)] that scored, "empty": [(world, seed)] that scored no pair}}, the dimension
    study {curve: {dim: {"ap" / "r1": {world: {seed: {"mean": value}}}}}} and each world's and
    seed's metrics.json {(world, seed): metrics}."""
    rows, dims, per_seed = {}, {}, {}
    for w, seed in [(w, s) for w in worlds(recipe, out) for s in recipe.seeds]:
        m = json.loads((w.root / "eval" / f"seed-{seed}" / "metrics.json").read_text())
        per_seed[(w.label, seed)] = m
        for name, res in m["methods"].items():
            row = rows.setdefault(method_key(name, res, recipe.runs), _new_row(res["kind"]))
            ok = [p for p in res["pairs"] if p["status"] == "ok"]
            if not ok:  # said in the report, never silently dropped
                row["empty"].append((w.label, seed))
                continue
            row["seeds"].append((w.label, seed))
            for key, get in (("r1", lambda p: p["recall"]["1"]), ("ap", lambda p: p["ap"])):
                row[key].setdefault(w.label, {})[seed] = {
                    (w.label, p["query"], p["database"]): get(p) for p in ok
                }
        for curve, pts in m.get("dim_study", {}).items():
            for d, v in pts.items():
                if v.get("ap") is not None:
                    c = dims.setdefault(curve, {}).setdefault(int(d), {"ap": {}, "r1": {}})
                    c["ap"].setdefault(w.label, {})[seed] = {"mean": v["ap"]}
                    c["r1"].setdefault(w.label, {})[seed] = {"mean": v["recall@1"]}
    return rows, dims, per_seed


def run_means(score):
    """Each (world, seed) run's mean over its pairs."""
    return [
        float(np.mean(list(cells.values())))
        for by_seed in score.values()
        for cells in by_seed.values()
    ]


def summary(score):
    """(mean, spread): the mean over worlds of each world's mean over seeds and pairs, and the
    sample standard deviation of the runs' means (0 for one run); (None, None) when unscored."""
    means = run_means(score)
    if not means:
        return None, None
    pooled = np.mean(
        [
            np.mean([v for cells in by_seed.values() for v in cells.values()])
            for by_seed in score.values()
        ]
    )
    return float(pooled), float(np.std(means, ddof=1)) if len(means) > 1 else 0.0


def _fmt(score, pct=True):
    m, s = summary(score)
    if m is None:
        return "-"
    return f"{100 * m:.1f} ± {100 * s:.1f}" if pct else f"{m:.3f} ± {s:.3f}"


def _diff(c, pct=True):
    return c.text() if pct else c.text(scale=1.0, digits=3, unit="")


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _score(rows, key, metric):
    return rows.get(key, {}).get(metric, {})


def _versus(rows, a, b, metric="r1", margin=0.0):
    """(Comparison of a - b in `metric`, its figures text)."""
    c = S.compare(_score(rows, a, metric), _score(rows, b, metric), margin)
    return c, f"{a} − {b} {_diff(c, metric == 'r1')} {'R@1' if metric == 'r1' else 'mAP'}"


def _all_against(rows, a, others, metric):
    parts = [_versus(rows, a, b, metric) for b in others]
    return S.all_of([c.verdict for c, _ in parts]), "; ".join(t for _, t in parts)


def findings(rows, dims, recon, names, backend="stereo-dso"):
    """The paper's findings, one (claim, verdict, figures) each."""
    out = []
    grids = [g for g in ("bo", "so", "ptc") if f"structure-{g}" in rows]
    if len(grids) > 1:
        v, figs = _all_against(
            rows, "structure-bo", [f"structure-{g}" for g in grids if g != "bo"], "ap"
        )
        out.append(
            (
                "binary occupancy is the best grid (paper mAP: bo 0.905, so 0.741, ptc 0.756)",
                v,
                figs,
            )
        )
    fusions = [f for f in FUSIONS if f in rows]
    for f in fusions:
        v, figs = _all_against(rows, f, ["appearance", "structure-bo"], "r1")
        out.append(
            (
                f"{f} beats both single modalities (paper R@1: concat 98.0, appearance 94.2, "
                "structure 93.9)",
                v,
                figs,
            )
        )
    if len(fusions) > 1:
        v, figs = _all_against(rows, "concat", [f for f in fusions if f != "concat"], "r1")
        out.append(("concatenation is the best fusion", v, figs))
    baselines = [b for b in names if rows[b]["kind"] != "ours"]
    for b in baselines:
        c, figs = _versus(rows, "concat", b, "r1")
        out.append(
            (
                f"concat beats {b} ({PAPER_R1})",
                c.verdict,
                f"{figs}; {_versus(rows, 'concat', b, 'ap')[1]}",
            )
        )
    single = [b for b in SINGLE_IMAGE_BASELINES if b in rows]
    if single and "concat" in rows:
        best = max(single, key=lambda b: summary(rows[b]["r1"])[0] or 0)  # the best by its mean
        c, figs = _versus(rows, "concat", best, "r1", NON_INFERIORITY_MARGIN)
        out.append(
            (
                f"concat is at least as good as the best single-image baseline ({best}) in Recall@1, "
                f"but for a margin of {100 * NON_INFERIORITY_MARGIN:.0f} points (non-inferiority)",
                c.verdict,
                figs,
            )
        )
    out.append(every_pair(rows, baselines))
    out += dimension(dims)
    out += hard(rows, recon)
    if recon:
        out.append(reconstruction(recon, backend))
    return [f for f in out if f is not None]


def every_pair(rows, baselines):
    """ "concat wins on every traversal pair": on each pair, concat against every other method
    (paired over the seeds of that pair's world), each beyond its interval."""
    claim = "the composite (concat) wins on every traversal pair (R@1, against the single modalities and the baselines)"
    others = [k for k in ("appearance", "structure-bo") if k in rows] + baselines
    if "concat" not in rows:
        return None
    pairs = sorted(
        {
            p
            for by_seed in rows["concat"]["r1"].values()
            for cells in by_seed.values()
            for p in cells
        }
    )
    if not pairs or not others:
        return (
            claim,
            S.NOT_MEASURED,
            "no pairs scored" if not pairs else "no other method to compare",
        )
    ahead, behind, verdicts = 0, {}, []
    for p in pairs:
        cs = {o: S.compare(*(_only(rows[k]["r1"], p) for k in ("concat", o))) for o in others}
        cs = {o: c for o, c in cs.items() if c.verdict != S.NOT_MEASURED}  # o did not score p
        verdicts.append(S.all_of([c.verdict for c in cs.values()]))
        ahead += verdicts[-1] == S.HOLDS
        for o, c in cs.items():
            if c.verdict == S.NOT_HOLDS:
                behind[o] = behind.get(o, 0) + 1
    lost = sum(v == S.NOT_HOLDS for v in verdicts)
    figures = (
        f"ahead of every other method beyond the interval on {ahead} of {len(pairs)} pairs, behind one "
        f"on {lost}, undecided on {len(pairs) - ahead - lost}"
    )
    if behind:
        figures += "; ahead of concat beyond the interval: " + ", ".join(
            f"{o} on {n}" for o, n in sorted(behind.items(), key=lambda kv: (-kv[1], kv[0]))
        )
    return claim, S.all_of(verdicts), figures


def _only(score, pair):
    """The part of a score on one pair."""
    out = {
        w: {s: {pair: cells[pair]} for s, cells in by_seed.items() if pair in cells}
        for w, by_seed in score.items()
    }
    return {w: by_seed for w, by_seed in out.items() if by_seed}


def dimension(dims):
    """ "The composite's advantage over NetVLAD grows as dim_f shrinks": its relative mAP gain at
    the smallest dimension is positive and larger than at the largest, each by its interval."""
    lin, nv = dims.get("ours linear", {}), dims.get("NetVLAD PCA", {})
    common = sorted(set(lin) & set(nv))
    if len(common) < 2:
        return []
    lo, hi = common[0], common[-1]

    def gain(d, key):  # resampled and point relative gains; the same seed: the same draws
        ra, rb, pa, pb, ws = S.resampled_means(lin[d][key], nv[d][key])
        return ra / rb - 1, pa / pb - 1, min(w.seeds for w in ws)

    if any(S.resampled_means(lin[d]["ap"], nv[d]["ap"]) is None for d in (lo, hi)):
        return []
    (g_lo, p_lo, seeds), (g_hi, p_hi, _) = gain(lo, "ap"), gain(hi, "ap")
    v_lead = S.decide(*S.interval(g_lo), seeds)
    v_grow = S.decide(*S.interval(g_lo - g_hi), seeds)
    r1_lo, r1_hi = gain(lo, "r1")[1], gain(hi, "r1")[1]
    low, high = S.interval(g_lo - g_hi)
    return [
        (
            "the composite's advantage over NetVLAD grows as dim_f shrinks (paper at 64: +90.5 % mAP, "
            "+23.6 % R@1)",
            S.all_of([v_lead, v_grow]),
            f"linear against NetVLAD + PCA: {lo} dims {100 * p_lo:+.1f} % mAP, {100 * r1_lo:+.1f} % R@1; "
            f"{hi} dims {100 * p_hi:+.1f} % mAP, {100 * r1_hi:+.1f} % R@1; gain at {lo} minus gain at {hi} "
            f"{100 * (p_lo - p_hi):+.1f} % [{100 * low:+.1f}, {100 * high:+.1f}]",
        )
    ]


def hard(rows, recon):
    """ "The benchmark is hard": appearance-only R@1 on its hardest pair (by the mean) well below
    90 %, i.e. the interval's upper end below HARD."""
    score = rows.get("appearance", {}).get("r1", {})
    pairs = {p for by_seed in score.values() for cells in by_seed.values() for p in cells}
    if not pairs:
        return []
    worst = min(sorted(pairs), key=lambda p: summary(_only(score, p))[0])
    m, low, high = S.mean_and_interval(_only(score, worst))
    seeds = min(len(by_seed) for by_seed in _only(score, worst).values())
    verdict = S.decide(HARD - high, HARD - low, seeds)  # holds: high < HARD
    return [
        (
            "the benchmark is hard: appearance-only R@1 on the hardest pair well below 90 % (its interval "
            f"below {100 * HARD:.0f} %)",
            verdict,
            f"{100 * m:.1f} % [{100 * low:.1f}, {100 * high:.1f}] on {_pair_label(worst, recon)}",
        )
    ]


def reconstruction(recon, backend):
    """ "<backend> keeps tracking under every condition": measured, not a statistic (one
    reconstruction a traversal); a drift that was not measured is a failure, 0.0 is not."""
    bad = [
        n
        for n, q in recon.items()
        if q["tracked_fraction"] < 0.95 or q["drift"] is None or q["drift"] >= 0.02
    ]
    return (
        f"{backend} keeps tracking under every condition (>= 95 % of frames tracked without a loss, drift "
        "< 2 %)",
        S.HOLDS if not bad else S.NOT_HOLDS,
        "fails on " + ", ".join(_world_name(n[0], recon[n]["condition"]) for n in bad)
        if bad
        else "every condition",
    )


def reconstruction_quality(data, backend):
    """Per traversal: condition, frames, frames tracked without a loss, error and drift."""
    from simworld.traversal import open_dataset

    out = {}
    for t in open_dataset(data):
        path = Path(t.path) / "recon" / backend / "report.json"
        if not path.is_file():
            continue
        rep = json.loads(path.read_text())
        ev = rep.get("event_counts") or {}
        lost = ev.get("tracking lost", 0) + ev.get("unusable", 0)
        acc, traj = rep.get("accuracy") or {}, rep.get("trajectory") or {}
        out[t.name] = {
            "condition": t.sim_meta.get("condition", {}).get("name", t.name),
            "frames": rep["frames"],
            "tracked_fraction": 1 - lost / max(rep["frames"], 1),
            "lost": lost,
            "error_20m": acc.get("median_relative_error_within_20m"),
            "drift": traj.get("relative_drift"),
            "ate_aligned_m": traj.get("ate_aligned_m"),
            "points_per_frame": rep.get("points_per_frame"),
        }
    return out


def _pair_label(pair, recon):
    world, *names = pair
    return _world_name(
        world, " × ".join(recon.get((world, n), {}).get("condition", n) for n in names), ": "
    )


def _world_name(world, name, sep="/"):
    return f"{world}{sep}{name}" if world else name


def _header(recipe, recon, first, pairs, labels):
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
        + f" frames a traversal, {len(pairs)} pairs. Tables: mean over the worlds (each world's mean over its "
        "seeds and pairs) ± the spread (sample standard deviation of the runs' means over worlds x seeds); "
        "SeqSLAM is deterministic. Findings: the paired difference of the means with its 95 % interval "
        f"(a bootstrap of {S.RESAMPLES} resamples, seeded, drawing worlds, then seeds and traversal pairs "
        f"within each world); a finding with fewer than {S.MIN_SEEDS} seeds a world is not shown whatever "
        "its interval. Per world and seed: `eval/seed-<seed>/report.md`"
        + (" in each `world-<seed>/`" if len(labels) > 1 else "")
        + ".\n",
    ]


def _sections(rows, dims, recon, names, pairs, labels, rep):
    md = ["\n## Average over the pairs (Table III, last row)\n"]
    split = len(labels) > 1
    header = ["method", "Recall@1 [%]", "mAP", "runs"] + [
        f"{w}: {m}" for w in labels if split for m in ("Recall@1 [%]", "mAP")
    ]
    md.append(
        _table(
            header,
            [
                [k, _fmt(rows[k]["r1"]), _fmt(rows[k]["ap"], False), len(rows[k]["seeds"])]
                + [
                    x
                    for w in labels
                    if split
                    for x in (
                        _fmt(S.per_world(rows[k]["r1"]).get(w, {})),
                        _fmt(S.per_world(rows[k]["ap"]).get(w, {}), False),
                    )
                ]
                for k in names
            ],
        )
    )
    empty = [
        f"{k} ({', '.join(_world_name(w, f'seed {s}', ' ') for w, s in rows[k]['empty'])})"
        for k in names
        if rows[k]["empty"]
    ]
    if empty:
        md.append("Runs that scored no pair (left out of their rows): " + "; ".join(empty) + ".\n")
    cols = [k for k in names if rows[k]["r1"]]
    for what, pct, title in (("r1", True, "Recall@1 [%]"), ("ap", False, "mAP")):
        md.append(f"\n## {title} per traversal pair (Table III)\n")
        md.append(
            _table(
                ["query × database"] + cols,
                [
                    [_pair_label(p, recon)] + [_fmt(_only(rows[k][what], p), pct) for k in cols]
                    for p in pairs
                ],
            )
        )
    md.append("\n## Grid kinds (Table II: structure only)\n")
    md.append(
        _table(
            ["grid", "mAP", "Recall@1 [%]"],
            [
                [k.removeprefix("structure-"), _fmt(rows[k]["ap"], False), _fmt(rows[k]["r1"])]
                for k in names
                if k.startswith("structure-")
            ],
        )
    )
    if dims:  # a recipe without the dimension study (eval dims = []) has no section
        md.append("\n## Descriptor dimension (Fig. 4)\n")
        all_dims = sorted({d for c in dims.values() for d in c})
        md.append(
            _table(
                ["curve"] + [f"{d}: mAP / R@1" for d in all_dims],
                [
                    [c]
                    + [
                        f"{_fmt(pts[d]['ap'], False)} / {_fmt(pts[d]['r1'])}" if d in pts else "-"
                        for d in all_dims
                    ]
                    for c, pts in dims.items()
                ],
            )
        )
        from eval.report import plot_dims

        if plot_dims(
            {
                c: {
                    d: {"ap": summary(v["ap"]), "recall@1": summary(v["r1"])}
                    for d, v in pts.items()
                }
                for c, pts in dims.items()
            },
            rep / "dimension.png",
        ):
            md.append("![dimension study](dimension.png)\n")
    md.append("\n## Reconstruction quality per condition\n")
    md.append(
        _table(
            [
                "traversal",
                "condition",
                "frames",
                "tracked without a loss [%]",
                "median error within 20 m [%]",
                "drift over 10 m [%]",
                "ATE aligned [m]",
                "points/frame",
            ],
            [
                [
                    _world_name(*n),
                    q["condition"],
                    q["frames"],
                    f"{100 * q['tracked_fraction']:.1f}",
                    _pct(q["error_20m"]),
                    _pct(q["drift"]),
                    _num(q["ate_aligned_m"]),
                    _num0(q["points_per_frame"]),
                ]
                for n, q in recon.items()
            ],
        )
    )
    return md


def write(recipe, out, log=print):
    """Writes DIR/report/report.md and results.json from the stored metrics of every world and
    seed (nothing is trained or evaluated: a finished folder's report can be rebuilt)."""
    out = Path(out)
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    rows, dims, per_seed = collect(recipe, out)
    labels = [w.label for w in worlds(recipe, out)]
    recon = {
        (w.label, n): q
        for w in worlds(recipe, out)
        for n, q in reconstruction_quality(w.root / "data", recipe.backend).items()
    }
    names = [c for c in COLUMNS if c in rows] + [k for k in rows if k not in COLUMNS]
    first = next(iter(per_seed.values()))
    pairs = list(dict.fromkeys((w, *p) for (w, _), m in per_seed.items() for p in m["pairs"]))
    times = json.loads((out / "times.json").read_text()) if (out / "times.json").is_file() else {}
    md = _header(recipe, recon, first, pairs, labels)
    md.append("## The paper's findings\n")
    found = findings(rows, dims, recon, names, recipe.backend)
    md += [f"- **{verdict}**: {claim}. {figs}." for claim, verdict, figs in found]
    md += _sections(rows, dims, recon, names, pairs, labels, rep)
    if times:
        md.append("\n## Time\n")
        md.append(
            _table(
                ["step", "seconds"],
                [[k, f"{v:.0f}"] for k, v in times.items()]
                + [["total", f"{sum(times.values()):.0f}"]],
            )
        )
    results = {
        "findings": [{"claim": c, "verdict": v, "figures": f} for c, v, f in found],
        "statistics": {
            "resamples": S.RESAMPLES,
            "level": S.LEVEL,
            "min_seeds": S.MIN_SEEDS,
            "seed": S.SEED,
            "units": "traversal pairs",
            "worlds": labels,
        },
        "methods": {k: _method_results(rows[k], labels) for k in names},
        "dimension": {
            c: {
                str(d): {"ap": summary(v["ap"]), "recall@1": summary(v["r1"])}
                for d, v in pts.items()
            }
            for c, pts in dims.items()
        },
        "reconstruction": {_world_name(*n): q for n, q in recon.items()},
        "seconds": times,
    }
    write_text(rep / "results.json", json.dumps(results, indent=1) + "\n")
    write_text(rep / "report.md", "\n".join(md) + "\n")
    log(f"benchmark: wrote {rep / 'report.md'}")
    return rep / "report.md"


def _method_results(row, labels):
    pairs = sorted(
        {p for by_seed in row["r1"].values() for cells in by_seed.values() for p in cells}
    )
    return {
        "seeds": [s for _, s in row["seeds"]]
        if labels == [""]
        else [list(x) for x in row["seeds"]],
        "recall@1": summary(row["r1"]),
        "ap": summary(row["ap"]),
        "worlds": {
            w: {
                "recall@1": summary(S.per_world(row["r1"]).get(w, {})),
                "ap": summary(S.per_world(row["ap"]).get(w, {})),
            }
            for w in labels
            if w
        },
        "pairs": {
            _world_name(w, f"{q} {db}"): {
                "recall@1": summary(_only(row["r1"], (w, q, db))),
                "ap": summary(_only(row["ap"], (w, q, db))),
            }
            for w, q, db in pairs
        },
    }


def _pct(x):
    return "-" if x is None else f"{100 * x:.2f}"


def _num(x):
    return "-" if x is None else f"{x:.2f}"


def _num0(x):
    return "-" if x is None else f"{x:.0f}"
