"""DIR/report/ of a benchmark: the evaluations of every seed brought together.

Every learned row is a mean over the seeds with its spread (the sample standard deviation);
a finding of the paper counts as holding only where the difference exceeds the spread (the sum
of the two rows' standard deviations), as not holding where it is reversed by more than that,
and as not shown in between.
"""
import json
from pathlib import Path

import numpy as np

from structvpr.benchmark import shape_text
from structvpr.files import write_text

# Table III's columns, then the upper bound; rows not listed (other runs) follow
COLUMNS = ["concat", "weighted", "linear", "mlp", "appearance", "structure-bo", "NetVLAD",
           "Multi-Process Fusion", "DenseVLAD"]
SINGLE_IMAGE_BASELINES = ["NetVLAD", "DenseVLAD"]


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


def collect(recipe, out):
    """{key: {"seeds": [...], "ap": [..], "r1": [..], "pairs": {(world, q, db): {"ap": [..], "r1": [..]}}}},
    the dimension study {curve: {dim: {"ap": [..], "r1": [..]}}} and the seeds' metrics."""
    from structvpr.benchmark import worlds
    rows, dims, per_seed = {}, {}, {}
    for w, seed in [(w, s) for w in worlds(recipe, out) for s in recipe.seeds]:
        path = w.root / "eval" / f"seed-{seed}" / "metrics.json"
        m = json.loads(path.read_text())
        per_seed[(w.label, seed)] = m
        for name, res in m["methods"].items():
            key = method_key(name, res, recipe.runs)
            row = rows.setdefault(key, {"seeds": [], "ap": [], "r1": [], "pairs": {}, "kind": res["kind"]})
            if res["mean"]["pairs"] == 0:
                continue
            row["seeds"].append(seed)
            row["ap"].append(res["mean"]["ap"])
            row["r1"].append(res["mean"]["recall"]["1"])
            for p in res["pairs"]:
                if p["status"] == "ok":
                    cell = row["pairs"].setdefault((w.label, p["query"], p["database"]), {"ap": [], "r1": []})
                    cell["ap"].append(p["ap"])
                    cell["r1"].append(p["recall"]["1"])
        for curve, pts in m.get("dim_study", {}).items():
            for d, v in pts.items():
                if v.get("ap") is not None:
                    c = dims.setdefault(curve, {}).setdefault(int(d), {"ap": [], "r1": []})
                    c["ap"].append(v["ap"])
                    c["r1"].append(v["recall@1"])
    return rows, dims, per_seed


def stat(values):
    """(mean, spread): the sample standard deviation over seeds (0 for one value)."""
    v = np.asarray(values, float)
    if not len(v):
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def compare(a, b):
    """'holds' if mean a exceeds mean b by more than the two spreads, 'does not hold' if b
    exceeds a by more than that, else 'not shown (within the spread)'."""
    (ma, sa), (mb, sb) = stat(a), stat(b)
    if ma is None or mb is None:
        return "not measured"
    if ma - mb > sa + sb:
        return "holds"
    if mb - ma > sa + sb:
        return "does not hold"
    return "not shown (within the spread)"


def _fmt(values, pct=True):
    m, s = stat(values)
    if m is None:
        return "-"
    k = 100 if pct else 1
    return f"{k * m:.1f} ± {k * s:.1f}" if pct else f"{m:.3f} ± {s:.3f}"


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out) + "\n"


def findings(rows, dims, recon, names):
    """The paper's findings, one (claim, verdict, figures) each."""
    out = []

    def r1(k):
        return rows.get(k, {}).get("r1", [])

    def ap(k):
        return rows.get(k, {}).get("ap", [])

    grids = [g for g in ("bo", "so", "ptc") if f"structure-{g}" in rows]
    if len(grids) > 1:
        v = [compare(ap("structure-bo"), ap(f"structure-{g}")) for g in grids if g != "bo"]
        verdict = "holds" if all(x == "holds" for x in v) else "does not hold" if "does not hold" in v else \
            "not shown (within the spread)"
        out.append(("binary occupancy is the best grid (paper mAP: bo 0.905, so 0.741, ptc 0.756)", verdict,
                    ", ".join(f"{g} mAP {_fmt(ap(f'structure-{g}'), False)}" for g in grids)))
    fusions = [f for f in ("concat", "weighted", "linear", "mlp") if f in rows]
    for f in fusions:
        v = [compare(r1(f), r1(s)) for s in ("appearance", "structure-bo")]
        verdict = "holds" if v == ["holds", "holds"] else "does not hold" if "does not hold" in v else \
            "not shown (within the spread)"
        out.append((f"{f} beats both single modalities (paper R@1: concat 98.0, appearance 94.2, structure 93.9)",
                    verdict, f"R@1 {f} {_fmt(r1(f))}, appearance {_fmt(r1('appearance'))}, "
                             f"structure {_fmt(r1('structure-bo'))}"))
    if len(fusions) > 1:
        v = [compare(r1("concat"), r1(f)) for f in fusions if f != "concat"]
        verdict = "holds" if all(x == "holds" for x in v) else "does not hold" if "does not hold" in v else \
            "not shown (within the spread)"
        out.append(("concatenation is the best fusion", verdict,
                    ", ".join(f"{f} {_fmt(r1(f))}" for f in fusions)))
    baselines = [b for b in names if rows[b]["kind"] != "ours"]
    for b in baselines:
        out.append((f"concat beats {b} (paper R@1: NetVLAD 90.0, MPF 89.3, DenseVLAD 83.1, SeqSLAM 73.1)",
                    compare(r1("concat"), r1(b)), f"R@1 concat {_fmt(r1('concat'))}, {b} {_fmt(r1(b))}"))
    single = [b for b in SINGLE_IMAGE_BASELINES if b in rows]
    if single:
        best = max(single, key=lambda b: stat(r1(b))[0] or 0)
        v = compare(r1("concat"), r1(best))
        out.append((f"concat is at least as good as the best single-image baseline ({best}) in Recall@1",
                    "holds" if v != "does not hold" else v, f"R@1 concat {_fmt(r1('concat'))}, {best} {_fmt(r1(best))}"))
    if "concat" in rows:
        others = [k for k in ("appearance", "structure-bo") if k in rows] + baselines
        pairs = rows["concat"]["pairs"]

        def pair_r1(k, p):
            return stat(rows[k]["pairs"].get(p, {"r1": []})["r1"])[0] or 0

        # who beats it where, and against the single-image methods alone: what makes it lose
        beaten_by = {}
        for p in pairs:
            best = max(others, key=lambda o: pair_r1(o, p), default=None)
            if best is not None and pair_r1(best, p) > pair_r1("concat", p):
                beaten_by[best] = beaten_by.get(best, 0) + 1
        wins = len(pairs) - sum(beaten_by.values())
        single_image = [o for o in others if o in ("appearance", "structure-bo", *SINGLE_IMAGE_BASELINES)]
        figures = f"best or tied on {wins} of {len(pairs)} pairs"
        if beaten_by:
            figures += "; the best on the others: " + ", ".join(
                f"{o} {n}" for o, n in sorted(beaten_by.items(), key=lambda kv: (-kv[1], kv[0])))
        if single_image:
            figures += "; best of the single-image methods ({}) on {}".format(
                ", ".join(single_image), sum(pair_r1("concat", p) >= max(pair_r1(o, p) for o in single_image)
                                             for p in pairs))
        out.append(("the composite (concat) wins on every traversal pair (R@1, against the single modalities "
                    "and the baselines)", "holds" if wins == len(pairs) else "does not hold", figures))
    lin, nv = dims.get("ours linear", {}), dims.get("NetVLAD PCA", {})
    common = sorted(set(lin) & set(nv))
    if len(common) > 1:
        def gain(d, key):
            return stat(lin[d][key])[0] / stat(nv[d][key])[0] - 1
        lo, hi = common[0], common[-1]
        # an advantage must be there to grow: ahead of NetVLAD at the smallest dimension
        verdict = "holds" if gain(lo, "ap") > max(gain(hi, "ap"), 0.0) else "does not hold"
        out.append(("the composite's advantage over NetVLAD grows as dim_f shrinks (paper at 64: +90.5 % mAP, "
                    "+23.6 % R@1)", verdict,
                    f"linear against NetVLAD + PCA: {lo} dims {100 * gain(lo, 'ap'):+.1f} % mAP, "
                    f"{100 * gain(lo, 'r1'):+.1f} % R@1; {hi} dims {100 * gain(hi, 'ap'):+.1f} % mAP, "
                    f"{100 * gain(hi, 'r1'):+.1f} % R@1"))
    if "appearance" in rows and rows["appearance"]["pairs"]:
        pairs = rows["appearance"]["pairs"]
        worst = min(pairs, key=lambda p: stat(pairs[p]["r1"])[0])
        m = stat(pairs[worst]["r1"])[0]
        out.append(("the benchmark is hard: appearance-only R@1 on the hardest pair well below 90 %",
                    "holds" if m < 0.9 else "does not hold", f"{_fmt(pairs[worst]['r1'])} % on "
                    f"{_pair_label(worst, recon)}"))
    if recon:
        bad = [n for n, q in recon.items() if q["tracked_fraction"] < 0.95 or (q["drift"] or 1) >= 0.02]
        out.append(("stereo-dso keeps tracking under every condition (>= 95 % of frames tracked without a "
                    "loss, drift < 2 %)", "holds" if not bad else "does not hold",
                    "fails on " + ", ".join(recon[n]["condition"] for n in bad) if bad else "every condition"))
    return out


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
        out[t.name] = {"condition": t.sim_meta.get("condition", {}).get("name", t.name),
                       "frames": rep["frames"], "tracked_fraction": 1 - lost / max(rep["frames"], 1),
                       "lost": lost, "error_20m": acc.get("median_relative_error_within_20m"),
                       "drift": traj.get("relative_drift"), "ate_aligned_m": traj.get("ate_aligned_m"),
                       "points_per_frame": rep.get("points_per_frame")}
    return out


def _pair_label(pair, recon):
    world, *names = pair
    text = " × ".join(recon.get((world, n), {}).get("condition", n) for n in names)
    return f"{world}: {text}" if world else text


def write(recipe, out, log=print):
    out = Path(out)
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    rows, dims, per_seed = collect(recipe, out)
    from structvpr.benchmark import worlds
    recon = {}
    for w in worlds(recipe, out):
        recon.update({(w.label, n): q for n, q in reconstruction_quality(w.root / "data", recipe.backend).items()})
    names = [c for c in COLUMNS if c in rows] + [k for k in rows if k not in COLUMNS]
    first = next(iter(per_seed.values()))
    pairs = list(dict.fromkeys((w, *p) for (w, _), m in per_seed.items() for p in m["pairs"]))
    times = json.loads((out / "times.json").read_text()) if (out / "times.json").is_file() else {}
    md = [f"# Benchmark `{recipe.name}`\n",
          f"World `{recipe.data.world}`, {len(recon) or len(first['traversals'])} traversals at "
          f"{recipe.data.spacing:g} m, {recipe.data.resolution[0]}x{recipe.data.resolution[1]}, "
          f"reconstruction {recipe.backend}, grids {shape_text(recipe.grids.shape)} over "
          f"{recipe.grids.box[0]:g}x{recipe.grids.box[1]:g}x{recipe.grids.box[2]:g} m"
          + own_shapes(recipe) + f"; training preset `{recipe.train_preset}`; seeds "
          f"{', '.join(map(str, recipe.seeds))}. Test part: "
          + ", ".join(f"{first['frames'][n]}" for n in first["traversals"]) + " frames a traversal, "
          f"{len(pairs)} pairs. Figures are mean ± spread (sample standard deviation) over the seeds; "
          "SeqSLAM is deterministic (spread 0). Per seed: `eval/seed-<seed>/report.md`.\n"]
    md.append("## The paper's findings\n")
    found = findings(rows, dims, recon, names)
    md += [f"- **{verdict}**: {claim}. {figs}." for claim, verdict, figs in found]
    md.append("\n## Average over the pairs (Table III, last row)\n")
    md.append(_table(["method", "Recall@1 [%]", "mAP", "seeds"],
                     [[k, _fmt(rows[k]["r1"]), _fmt(rows[k]["ap"], False), len(rows[k]["seeds"])] for k in names]))
    cols = [k for k in names if rows[k]["pairs"]]
    for what, pct, title in (("r1", True, "Recall@1 [%]"), ("ap", False, "mAP")):
        md.append(f"\n## {title} per traversal pair (Table III)\n")
        md.append(_table(["query × database"] + cols,
                         [[_pair_label(p, recon)] + [_fmt(rows[k]["pairs"].get(p, {what: []})[what], pct)
                                                     for k in cols] for p in pairs]))
    md.append("\n## Grid kinds (Table II: structure only)\n")
    md.append(_table(["grid", "mAP", "Recall@1 [%]"],
                     [[k.removeprefix("structure-"), _fmt(rows[k]["ap"], False), _fmt(rows[k]["r1"])]
                      for k in names if k.startswith("structure-")]))
    if dims:    # a recipe without the dimension study (eval dims = []) has no section
        md.append("\n## Descriptor dimension (Fig. 4)\n")
        all_dims = sorted({d for c in dims.values() for d in c})
        md.append(_table(["curve"] + [f"{d}: mAP / R@1" for d in all_dims],
                         [[c] + [f"{_fmt(pts[d]['ap'], False)} / {_fmt(pts[d]['r1'])}" if d in pts else "-"
                                 for d in all_dims] for c, pts in dims.items()]))
        from eval.report import plot_dims
        if plot_dims({c: {d: {"ap": stat(v["ap"]), "recall@1": stat(v["r1"])} for d, v in pts.items()}
                      for c, pts in dims.items()}, rep / "dimension.png"):
            md.append("![dimension study](dimension.png)\n")
    md.append("\n## Reconstruction quality per condition\n")
    md.append(_table(["traversal", "condition", "frames", "tracked without a loss [%]", "median error within 20 m [%]",
                      "drift over 10 m [%]", "ATE aligned [m]", "points/frame"],
                     [[_world_name(*n), q["condition"], q["frames"], f"{100 * q['tracked_fraction']:.1f}",
                       _pct(q["error_20m"]), _pct(q["drift"]), _num(q["ate_aligned_m"]), _num0(q["points_per_frame"])]
                      for n, q in recon.items()]))
    if times:
        md.append("\n## Time\n")
        md.append(_table(["step", "seconds"], [[k, f"{v:.0f}"] for k, v in times.items()]
                         + [["total", f"{sum(times.values()):.0f}"]]))
    results = {"findings": [{"claim": c, "verdict": v, "figures": f} for c, v, f in found],
               "methods": {k: {"seeds": rows[k]["seeds"], "recall@1": stat(rows[k]["r1"]), "ap": stat(rows[k]["ap"]),
                               "pairs": {f"{q} {db}": {"recall@1": stat(v["r1"]), "ap": stat(v["ap"])}
                                         for (_, q, db), v in rows[k]["pairs"].items()}} for k in names},
               "dimension": {c: {str(d): {"ap": stat(v["ap"]), "recall@1": stat(v["r1"])} for d, v in pts.items()}
                             for c, pts in dims.items()},
               "reconstruction": {_world_name(*n): q for n, q in recon.items()}, "seconds": times}
    write_text(rep / "results.json", json.dumps(results, indent=1) + "\n")
    write_text(rep / "report.md", "\n".join(md) + "\n")
    log(f"benchmark: wrote {rep / 'report.md'}")
    return rep / "report.md"


def _world_name(world, name):
    return f"{world}/{name}" if world else name


def _pct(x):
    return "-" if x is None else f"{100 * x:.2f}"


def _num(x):
    return "-" if x is None else f"{x:.2f}"


def _num0(x):
    return "-" if x is None else f"{x:.0f}"
