"""The sim-to-real study: runs compared by role, several seeds per role, and which differences
exceed the spread over seeds. A mode of both evaluations (`evaluate --images ... --study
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

from structvpr.errors import ConfigError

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
                raise ConfigError("--run random-init=...: the random-init rows are built from the "
                                  "sim runs, not given")
            out.append((m.group(1), m.group(2)))
        else:
            out.append((None, str(e)))
    return out


def check(study, roles):
    """ConfigError unless `study` is known and the roles fit it."""
    if not study:
        return
    if study not in STUDIES:
        raise ConfigError(f"unknown study {study!r}; known: {', '.join(STUDIES)}")
    if "sim" not in roles:
        raise ConfigError("--study sim-to-real needs at least one run given as sim=RUN (trained on "
                          "synthetic traversals); other roles: other-mix=RUN, real=RUN, mixed=RUN")
    if None in roles:
        raise ConfigError("--study sim-to-real: give every run a role (ROLE=RUN, e.g. sim=RUN, "
                          "other-mix=RUN, real=RUN, mixed=RUN)")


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
    return {"mean": float(v.mean()), "spread": float(v.max() - v.min()), "min": float(v.min()),
            "max": float(v.max())}


def _spread(role, key):
    """A role's spread of `key`: max - min over its runs; 0 for a deterministic baseline;
    None for a single seeded run (unknown)."""
    if role["deterministic"]:
        return 0.0
    return role[key]["spread"] if role["n"] >= 2 else None


def summarise(rows):
    """rows: [{"role", "name", "seed", "recall@1", "ap", "deterministic"}] (one per evaluated
    run or baseline). Returns the study: per role n, seeds, mean and spread (max - min over the
    runs) of Recall@1 and AP; per role against `sim`, the difference of the means and whether it
    exceeds the spread (|difference| > the larger spread of the two roles; undecided when
    neither role has two runs or more)."""
    order = list(ROLES) + sorted({r["role"] for r in rows if r["role"] not in ROLES and
                                  not r.get("deterministic")})
    order += [r["role"] for r in rows if r.get("deterministic")]
    roles = {}
    for role in order:
        mine = [r for r in rows if r["role"] == role]
        if not mine or role in roles:
            continue
        roles[role] = {"n": len(mine), "runs": [r["name"] for r in mine],
                       "seeds": [r.get("seed") for r in mine],
                       "deterministic": bool(mine[0].get("deterministic")),
                       "recall@1": _stats(r["recall@1"] for r in mine), "ap": _stats(r["ap"] for r in mine)}
    comparisons = []
    sim = roles.get("sim")
    for role, s in roles.items():
        if role == "sim" or sim is None:
            continue
        row = {"role": role}
        for key in ("recall@1", "ap"):
            a, b = sim[key], s[key]
            if a["mean"] is None or b["mean"] is None:
                row[key] = {"difference": None, "spread": None, "exceeds": None}
                continue
            known = [_spread(x, key) for x in (sim, s)]
            seeded = any(x["n"] >= 2 and not x["deterministic"] for x in (sim, s))
            spread = max(k for k in known if k is not None) if seeded else None
            diff = b["mean"] - a["mean"]
            row[key] = {"difference": diff, "spread": spread,
                        "exceeds": None if spread is None else bool(abs(diff) > spread)}
        comparisons.append(row)
    duplicated = sorted(r for r, s in roles.items()
                        if len([x for x in s["seeds"] if x is not None]) != len({x for x in s["seeds"] if x is not None}))
    return {"study": "sim-to-real", "roles": roles, "against_sim": comparisons,
            "roles_with_repeated_seeds": duplicated}


def markdown(study, table):
    """The study's section of report.md (`table` is eval.report's markdown table writer)."""
    def pct(x):
        return "-" if x is None else f"{100 * x:.1f}"

    def num(x):
        return "-" if x is None else f"{x:.3f}"

    out = ["## Sim-to-real study\n",
           "Runs by role: `sim` trained on synthetic traversals; `random-init` the same networks "
           "with the weights their training started from (rebuilt from each sim run's model_kwargs "
           "and seed, no training); `other-mix` trained on another synthetic condition mix; `real` "
           "trained on real traversals; `mixed` synthetic pre-training then real fine-tuning; each "
           "baseline one deterministic row. Mean over the runs of a role, and the spread (max - min) "
           "over them (seeds).\n"]
    rows = []
    for role, s in study["roles"].items():
        r1, ap = s["recall@1"], s["ap"]
        seeds = "deterministic" if s["deterministic"] else ", ".join(str(x) for x in s["seeds"])
        rows.append([role, s["n"], seeds, pct(r1["mean"]),
                     "-" if s["n"] < 2 else pct(r1["spread"]), num(ap["mean"]),
                     "-" if s["n"] < 2 else num(ap["spread"])])
    out.append(table(["role", "runs", "seeds", "R@1 % mean", "R@1 spread", "AP mean", "AP spread"], rows))
    rows = []
    for c in study["against_sim"]:
        cells = [c["role"]]
        for key, fmt in (("recall@1", pct), ("ap", num)):
            v = c[key]
            if v["difference"] is None:
                cells += ["-", "-"]
                continue
            sign = "+" if v["difference"] >= 0 else "-"
            cells.append(f"{sign}{fmt(abs(v['difference']))}")
            cells.append("no spread (one run per role)" if v["exceeds"] is None else
                         f"{'yes' if v['exceeds'] else 'no'} (spread {fmt(v['spread'])})")
        rows.append(cells)
    if rows:
        out.append("Against `sim` (role minus sim; a difference exceeds the spread when it is larger "
                   "than the larger max - min over seeds of the two roles):\n\n"
                   + table(["role", "R@1 difference (points)", "exceeds spread", "AP difference",
                            "exceeds spread"], rows))
    few = [r for r, s in study["roles"].items() if not s["deterministic"] and s["n"] < 3]
    if few:
        out.append(f"Fewer than three seeds for: {', '.join(few)}; the spread is a weak guide there.\n")
    if study["roles_with_repeated_seeds"]:
        out.append("Runs sharing a seed within a role: " + ", ".join(study["roles_with_repeated_seeds"])
                   + " (their spread is not a spread over seeds).\n")
    return "\n".join(out)
