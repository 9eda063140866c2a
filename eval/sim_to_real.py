"""The sim-to-real study: runs compared by role, several seeds per role, each role against `sim`
by a paired bootstrap over the units and seeds (eval.statistics). A mode of both evaluations
(`evaluate --images ... --study sim-to-real`, and `evaluate --data ... --study sim-to-real` on
real RobotCar traversals); its section of report.md is eval.report_sim_to_real's.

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

import dataclasses
import logging
import re
import shutil
from pathlib import Path

import numpy as np
import torch

from core.config import dumps_toml
from core.errors import ConfigError
from core.files import write_text
from learning import build_model, checkpoint
from learning.config import load_config as load_train_config

from . import statistics as S

logger = logging.getLogger(__name__)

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
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return build_model(**model_kwargs).eval()


def random_init_runs(runs, roles, folder):
    """A run folder in `folder` per `sim` run of `runs` holding that network at the weights its
    training started from (random_init_model from the final model's model_kwargs and the run's
    seed; config.toml unstaged, split.json copied), given the role random-init in `roles`.
    Descriptors are computed into it like for any run."""
    out = []
    for r in [r for r in runs if roles.get(r) == "sim"]:
        cfg = load_train_config(r / "config.toml")
        ck = checkpoint.load(r / "model.pt", keys=("model", "model_kwargs"))
        target = folder / r.name
        state = {
            **{
                k: v
                for k, v in ck.items()
                if k not in ("optimizer", "rng", "torch_rng", "state", "whitening")
            },
            "model": random_init_model(ck["model_kwargs"], cfg.seed).state_dict(),
            "random_init_of": str(r),
        }
        old = (target / "model.pt").read_bytes() if (target / "model.pt").is_file() else None
        checkpoint.save(target / "model.pt", state)  # same state, same bytes
        if old != (target / "model.pt").read_bytes():
            shutil.rmtree(target / "descriptors", ignore_errors=True)  # of another network
        write_text(
            target / "config.toml",
            dumps_toml(dataclasses.asdict(dataclasses.replace(cfg, staged=False))),
        )
        shutil.copyfile(r / "split.json", target / "split.json")
        roles[target] = "random-init"
        logger.info(f"random-init: {target} (the initial weights of {r}, seed {cfg.seed})")
        out.append(target)
    return out


def row(name, kind, role, seed, recall1, ap, units):
    """The row summarise() takes of one evaluated method: ours by its role (None: not in the
    study), every baseline a deterministic role of its own."""
    if kind == "ours":
        if not role:
            return None
        return {
            "role": role,
            "name": name,
            "seed": seed,
            "recall@1": recall1,
            "ap": ap,
            "units": units,
        }
    return {
        "role": name,
        "name": name,
        "recall@1": recall1,
        "ap": ap,
        "deterministic": True,
        "units": units,
    }


def pair_rows(methods, runs):
    """The rows of a traversal evaluation's methods (eval.evaluate), whose units are the
    traversal pairs (Recall@1 and AP of each)."""
    seeds = {str(r): load_train_config(r / "config.toml").seed for r in runs}
    rows = []
    for name, m in methods.items():
        mean, ok = m["mean"], [p for p in m["pairs"] if p["status"] == "ok"]
        units = {
            "r1": {(p["query"], p["database"]): p["recall"]["1"] for p in ok},
            "ap": {(p["query"], p["database"]): p["ap"] for p in ok},
        }
        seed = seeds.get(m["meta"].get("run"))
        recall1 = mean.get("recall", {}).get("1")
        rows.append(
            row(name, m["kind"], m["meta"].get("role"), seed, recall1, mean.get("ap"), units)
        )
    return [r for r in rows if r is not None]


def query_rows(methods, units):
    """The rows of an image-set evaluation's methods that ran (eval.images), with their units
    (eval.images.query_units: the queries)."""
    rows = [
        row(
            name,
            m["kind"],
            m["meta"].get("role"),
            m["meta"].get("seed"),
            m["recall@1"],
            m["ap"],
            units[name],
        )
        for name, m in methods.items()
        if m.get("recall@1") is not None
    ]
    return [r for r in rows if r is not None]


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
