"""The sim-to-real study's section of report.md (eval.sim_to_real.summarise's study), in the
reports of both evaluations."""

from .report_tables import num, pct, table

INTRO = (
    "## Sim-to-real study\n",
    "Runs by role: `sim` trained on synthetic traversals; `random-init` the same networks "
    "with the weights their training started from (rebuilt from each sim run's model_kwargs "
    "and seed, no training); `other-mix` trained on another synthetic condition mix; `real` "
    "trained on real traversals; `mixed` synthetic pre-training then real fine-tuning; each "
    "baseline one deterministic row. Mean over the runs of a role, and the spread (max - min) "
    "over them (seeds).\n",
)


def section(study):
    """The markdown of the study: its roles, sim against each of them, and what limits them."""
    out = [*INTRO, _roles(study)]
    against = _against_sim(study)
    if against:
        out.append(against)
    return "\n".join(out + _caveats(study))


def _roles(study):
    rows = []
    for role, s in study["roles"].items():
        r1, ap = s["recall@1"], s["ap"]
        seeds = "deterministic" if s["deterministic"] else ", ".join(str(x) for x in s["seeds"])
        rows.append(
            [
                role,
                s["n"],
                seeds,
                pct(r1["mean"]),
                "-" if s["n"] < 2 else pct(r1["spread"]),
                num(ap["mean"]),
                "-" if s["n"] < 2 else num(ap["spread"]),
            ]
        )
    header = ["role", "runs", "seeds", "R@1 % mean", "R@1 spread", "AP mean", "AP spread"]
    return table(header, rows)


def _against_sim(study):
    """The table of sim minus each role with its interval and verdict ("" without a role)."""
    rows = []
    for c in study["against_sim"]:
        cells = [c["role"]]
        for key, scale, digits in (("recall@1", 100, 1), ("ap", 1, 3)):
            v = c[key]
            if v["difference"] is None:
                cells += ["-", v["verdict"]]
                continue
            f = f"{{:+.{digits}f}}"
            cells.append(
                f"{f.format(scale * v['difference'])} [{f.format(scale * v['low'])}, "
                f"{f.format(scale * v['high'])}]"
            )
            cells.append(v["verdict"])
        rows.append(cells)
    if not rows:
        return ""
    st = study["statistics"]
    header = ["role", "R@1: sim − role", "sim beats it (R@1)"]
    header += ["AP: sim − role", "sim beats it (AP)"]
    return (
        f"Sim minus each role (Recall@1 in points, AP), with the {100 * st['level']:.0f} % "
        f"interval of a paired bootstrap ({st['resamples']} resamples, seeded) over the units "
        '(queries of an image set, traversal pairs) and the seeds; the verdict is that of "sim '
        'beats it": holds when the interval lies above 0, does not hold when below, not shown '
        f"otherwise or with fewer than {st['min_seeds']} seeds:\n\n" + table(header, rows)
    )


def _caveats(study):
    out = []
    few = [
        r
        for r, s in study["roles"].items()
        if not s["deterministic"] and s["n"] < study["statistics"]["min_seeds"]
    ]
    if few:
        out.append(
            f"Fewer than {study['statistics']['min_seeds']} seeds for: {', '.join(few)}; no "
            "verdict against them is shown.\n"
        )
    if study["roles_with_repeated_seeds"]:
        out.append(
            "Runs sharing a seed within a role: "
            + ", ".join(study["roles_with_repeated_seeds"])
            + " (their spread is not a spread over seeds).\n"
        )
    return out
