"""The sim-to-real study: runs compared by role, several seeds per role, each role against `sim`
by a paired bootstrap over the units and seeds (eval.statistics). A mode of both evaluations (`evaluate --images ... --study
sim-to-real`, and `evaluate --data ... --study sim-to-real` on real RobotCar traversals).

Roles are given with the runs, `ROLE=RUN` (`--run sim=runs/sim-s0 --run sim=runs/sim-s1 ...`):

    sim          trained on synthetic traversals (required; one run per seed)
    random-init  added by the evaluation for every `sim` run: the same network rebuilt from the
                 run's model_kwargs after torch.manual_seed(run seed), i.e. the weights training
                 started from, without any training
    other-mix    trained on a different synthetic condition mix
    real         trained on real traversals (RobotCar)
    mixed        synthetic pre-training, then real fine-tuning
    (any other name is accepted and listed after these)

Each baseline is a role of its own with one deterministic run (spread 0).
"""

import re
from pathlib import Path

import numpy as np

from core.errors import ConfigError

from . import statistics as S

STUDIES = ("sim-to-real",)
ROLES = ("sim", "random-init", "other-mix", "real", "mixed")
_ROLE = re.compile(r"^([A-Za-z][A-Za-z0-9_-]*)=(.+)$")


def parse_runs(entries):
    """[(role or None, path)] from `--run` values `RUN` or `ROLE=RUN` (an existing path that
    happens to contain '=' stays a path)."""
    out = []
    for e in entries:
        m = _ROLE.match(str(e))
        if m and not Path(e).exists():
            if m.group(1) == "random-init":
                raise ConfigError(
                    "--run random-init=...: the random-init rows are built from the "
                    "sim runs, not given"
                )
            out.append((m.group(1), m.group(2)))
        else:
            out.append((None, str(e)))
    return out


def check(study, roles):
    """ConfigError unless the roles fit `study` (one of STUDIES, EvalConfig.study checks)."""
    if not study:
        return
    if "sim" not in roles:
        raise ConfigError(
            "--study sim-to-real needs at least one run given as sim=RUN (trained on "
            "synthetic traversals); other roles: other-mix=RUN, real=RUN, mixed=RUN"
        )
    if None in roles:
        raise ConfigError(
            "--study sim-to-real: give every run a role (ROLE=RUN, e.g. sim=RUN, "
            "other-mix=RUN, real=RUN, mixed=RUN)"
        )


def random_init_model(model_kwargs, seed):
    """The network `learning.train` starts a stage from: torch.manual_seed(seed), then
    build_model(**model_kwargs); torch's global random state is left as it was."""
    import torch

    from learning import build_model

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return build_model(**model_kwargs).eval()


def _stats(values):
    v = np.asarray([x for x in values if x is not None], np.float64)
    if not len(v):
        return {"mean": None, "spread": None, "min": None, "max": None}
    return {
        "mean": float(v.mean()),
        "spread": float(v.max() - v.min()),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def _scores(mine, key):
    """A role's rows as an eval.statistics score {"": {seed: {unit: value}}} of `key` ("r1",
    or "ap" per traversal pair); a deterministic role has the seed None; seeds that repeat in a
    role are told apart (their runs then pair with no other role's)."""
    out, seen = {}, {}
    for r in mine:
        seed = None if r.get("deterministic") else r.get("seed")
        seen[seed] = seen.get(seed, 0) + 1
        out[seed if seen[seed] == 1 else f"{seed}#{seen[seed]}"] = r["units"][key]
    return {"": out}


def _best(mine):
    """A role's rows as compare_ap's input {seed: (best distance, correct) per query}."""
    return {(None if r.get("deterministic") else r.get("seed")): r["units"]["best"] for r in mine}


def _entry(c):
    return {
        "difference": S.finite(c.difference),
        "low": S.finite(c.low),
        "high": S.finite(c.high),
        "verdict": c.verdict,
        "seeds": c.seeds,
        "units": c.units,
    }


def summarise(rows):
    """rows: [{"role", "name", "seed", "recall@1", "ap", "deterministic", "units"}] (one per
    evaluated run or baseline; units: {"r1": {unit: recall@1}} and either "ap": {unit: AP} (the
    traversal protocol's pairs) or "best": (distance, correct) of each query's best match (an
    image set, whose AP is a set-level figure). Returns the study: per role n, seeds, mean and
    spread (max - min over its runs) of Recall@1 and AP; per role, `sim` minus that role with its
    95 % paired bootstrap interval over the units and seeds, and the verdict of "sim beats it"
    (eval.statistics)."""
    order = list(ROLES) + sorted(
        {r["role"] for r in rows if r["role"] not in ROLES and not r.get("deterministic")}
    )
    order += [r["role"] for r in rows if r.get("deterministic")]
    roles, by_role = {}, {}
    for role in order:
        mine = [r for r in rows if r["role"] == role]
        if not mine or role in roles:
            continue
        by_role[role] = mine
        roles[role] = {
            "n": len(mine),
            "runs": [r["name"] for r in mine],
            "seeds": [r.get("seed") for r in mine],
            "deterministic": bool(mine[0].get("deterministic")),
            "recall@1": _stats(r["recall@1"] for r in mine),
            "ap": _stats(r["ap"] for r in mine),
        }
    comparisons = []
    sim = by_role.get("sim")
    for role, mine in by_role.items():
        if role == "sim" or sim is None:
            continue
        r1 = S.compare(_scores(sim, "r1"), _scores(mine, "r1"))
        ap = (
            S.compare_ap(_best(sim), _best(mine))
            if "best" in sim[0]["units"]
            else S.compare(_scores(sim, "ap"), _scores(mine, "ap"))
        )
        comparisons.append({"role": role, "recall@1": _entry(r1), "ap": _entry(ap)})
    duplicated = sorted(
        r
        for r, s in roles.items()
        if len([x for x in s["seeds"] if x is not None])
        != len({x for x in s["seeds"] if x is not None})
    )
    return {
        "study": "sim-to-real",
        "roles": roles,
        "against_sim": comparisons,
        "roles_with_repeated_seeds": duplicated,
        "statistics": {
            "resamples": S.RESAMPLES,
            "level": S.LEVEL,
            "min_seeds": S.MIN_SEEDS,
            "seed": S.SEED,
        },
    }


def markdown(study, table):
    """The study's section of report.md (`table` is eval.report's markdown table writer)."""

    def pct(x):
        return "-" if x is None else f"{100 * x:.1f}"

    def num(x):
        return "-" if x is None else f"{x:.3f}"

    out = [
        "## Sim-to-real study\n",
        "Runs by role: `sim` trained on synthetic traversals; `random-init` the same networks "
        "with the weights their training started from (rebuilt from each sim run's model_kwargs "
        "and seed, no training); `other-mix` trained on another synthetic condition mix; `real` "
        "trained on real traversals; `mixed` synthetic pre-training then real fine-tuning; each "
        "baseline one deterministic row. Mean over the runs of a role, and the spread (max - min) "
        "over them (seeds).\n",
    ]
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
    out.append(
        table(["role", "runs", "seeds", "R@1 % mean", "R@1 spread", "AP mean", "AP spread"], rows)
    )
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
    if rows:
        st = study["statistics"]
        out.append(
            f"Sim minus each role (Recall@1 in points, AP), with the {100 * st['level']:.0f} % interval "
            f"of a paired bootstrap ({st['resamples']} resamples, seeded) over the units (queries of "
            'an image set, traversal pairs) and the seeds; the verdict is that of "sim beats it": holds '
            "when the interval lies above 0, does not hold when below, not shown otherwise or with "
            f"fewer than {st['min_seeds']} seeds:\n\n"
            + table(
                [
                    "role",
                    "R@1: sim − role",
                    "sim beats it (R@1)",
                    "AP: sim − role",
                    "sim beats it (AP)",
                ],
                rows,
            )
        )
    few = [
        r
        for r, s in study["roles"].items()
        if not s["deterministic"] and s["n"] < study["statistics"]["min_seeds"]
    ]
    if few:
        out.append(
            f"Fewer than {study['statistics']['min_seeds']} seeds for: {', '.join(few)}; no verdict "
            "against them is shown.\n"
        )
    if study["roles_with_repeated_seeds"]:
        out.append(
            "Runs sharing a seed within a role: "
            + ", ".join(study["roles_with_repeated_seeds"])
            + " (their spread is not a spread over seeds).\n"
        )
    return "\n".join(out)
