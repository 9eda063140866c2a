"""The paper's findings, each a paired comparison on the same pairs and seeds (eval.statistics:
the difference with its 95 % bootstrap interval, over worlds, seeds and pairs) that holds, does
not hold, or is not shown by that interval alone; and one measured without statistics (the
reconstruction keeps tracking)."""

from eval import statistics as S

from .scores import only, pair_label, pairs_of, summary, world_name

SINGLE_IMAGE_BASELINES = ["NetVLAD", "DenseVLAD"]
FUSIONS = ("concat", "weighted", "linear", "mlp")
NON_INFERIORITY_MARGIN = 0.02  # of Recall@1: "at least as good" means "not worse by 2 points"
HARD = 0.8  # "well below 90 %": the interval's upper end 10 points below
PAPER_R1 = "paper R@1: NetVLAD 90.0, MPF 89.3, DenseVLAD 83.1, SeqSLAM 73.1"


def _diff(c, pct=True):
    return c.text() if pct else c.text(scale=1.0, digits=3, unit="")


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
    baselines = [b for b in names if rows[b]["kind"] != "ours"]
    out = grids(rows) + fusions(rows) + against_baselines(rows, baselines)
    out.append(every_pair(rows, baselines))
    out += dimension(dims)
    out += hard(rows, recon)
    if recon:
        out.append(reconstruction(recon, backend))
    return [f for f in out if f is not None]


def grids(rows):
    """ "Binary occupancy is the best grid", where the runs have more than one kind."""
    kinds = [g for g in ("bo", "so", "ptc") if f"structure-{g}" in rows]
    if len(kinds) < 2:
        return []
    v, figs = _all_against(
        rows, "structure-bo", [f"structure-{g}" for g in kinds if g != "bo"], "ap"
    )
    return [
        ("binary occupancy is the best grid (paper mAP: bo 0.905, so 0.741, ptc 0.756)", v, figs)
    ]


def fusions(rows):
    """Each fusion beats both single modalities; concatenation is the best fusion."""
    present = [f for f in FUSIONS if f in rows]
    out = []
    for f in present:
        v, figs = _all_against(rows, f, ["appearance", "structure-bo"], "r1")
        out.append(
            (
                f"{f} beats both single modalities (paper R@1: concat 98.0, appearance 94.2, "
                "structure 93.9)",
                v,
                figs,
            )
        )
    if len(present) > 1:
        v, figs = _all_against(rows, "concat", [f for f in present if f != "concat"], "r1")
        out.append(("concatenation is the best fusion", v, figs))
    return out


def against_baselines(rows, baselines):
    """concat beats each baseline, and is at least as good as the best single-image one."""
    out = []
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
                "concat is at least as good as the best single-image baseline "
                f"({best}) in Recall@1, but for a margin of "
                f"{100 * NON_INFERIORITY_MARGIN:.0f} points (non-inferiority)",
                c.verdict,
                figs,
            )
        )
    return out


def every_pair(rows, baselines):
    """ "concat wins on every traversal pair": on each pair, concat against every other method
    (paired over the seeds of that pair's world), each beyond its interval."""
    claim = (
        "the composite (concat) wins on every traversal pair (R@1, against the single "
        "modalities and the baselines)"
    )
    others = [k for k in ("appearance", "structure-bo") if k in rows] + baselines
    if "concat" not in rows:
        return None
    pairs = pairs_of(rows["concat"]["r1"])
    if not pairs or not others:
        return (
            claim,
            S.NOT_MEASURED,
            "no pairs scored" if not pairs else "no other method to compare",
        )
    ahead, behind, verdicts = 0, {}, []
    for p in pairs:
        cs = {o: S.compare(*(only(rows[k]["r1"], p) for k in ("concat", o))) for o in others}
        cs = {o: c for o, c in cs.items() if c.verdict != S.NOT_MEASURED}  # o did not score p
        verdicts.append(S.all_of([c.verdict for c in cs.values()]))
        ahead += verdicts[-1] == S.HOLDS
        for o, c in cs.items():
            if c.verdict == S.NOT_HOLDS:
                behind[o] = behind.get(o, 0) + 1
    lost = sum(v == S.NOT_HOLDS for v in verdicts)
    figures = (
        f"ahead of every other method beyond the interval on {ahead} of {len(pairs)} pairs, "
        f"behind one on {lost}, undecided on {len(pairs) - ahead - lost}"
    )
    if behind:
        figures += "; ahead of concat beyond the interval: " + ", ".join(
            f"{o} on {n}" for o, n in sorted(behind.items(), key=lambda kv: (-kv[1], kv[0]))
        )
    return claim, S.all_of(verdicts), figures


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
            "the composite's advantage over NetVLAD grows as dim_f shrinks (paper at 64: "
            "+90.5 % mAP, +23.6 % R@1)",
            S.all_of([v_lead, v_grow]),
            f"linear against NetVLAD + PCA: {lo} dims {100 * p_lo:+.1f} % mAP, "
            f"{100 * r1_lo:+.1f} % R@1; {hi} dims {100 * p_hi:+.1f} % mAP, {100 * r1_hi:+.1f} % "
            f"R@1; gain at {lo} minus gain at {hi} {100 * (p_lo - p_hi):+.1f} % "
            f"[{100 * low:+.1f}, {100 * high:+.1f}]",
        )
    ]


def hard(rows, recon):
    """ "The benchmark is hard": appearance-only R@1 on its hardest pair (by the mean) well below
    90 %, i.e. the interval's upper end below HARD."""
    score = rows.get("appearance", {}).get("r1", {})
    pairs = pairs_of(score)
    if not pairs:
        return []
    worst = min(pairs, key=lambda p: summary(only(score, p))[0])
    m, low, high = S.mean_and_interval(only(score, worst))
    seeds = min(len(by_seed) for by_seed in only(score, worst).values())
    verdict = S.decide(HARD - high, HARD - low, seeds)  # holds: high < HARD
    return [
        (
            "the benchmark is hard: appearance-only R@1 on the hardest pair well below 90 % "
            f"(its interval below {100 * HARD:.0f} %)",
            verdict,
            f"{100 * m:.1f} % [{100 * low:.1f}, {100 * high:.1f}] on {pair_label(worst, recon)}",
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
        f"{backend} keeps tracking under every condition (>= 95 % of frames tracked without a "
        "loss, drift < 2 %)",
        S.HOLDS if not bad else S.NOT_HOLDS,
        "fails on " + ", ".join(world_name(n[0], recon[n]["condition"]) for n in bad)
        if bad
        else "every condition",
    )
