"""The scores of a benchmark's evaluations, per method, world, seed and traversal pair.

A score is {world: {seed: {(world, query, database): value}}} (eval.statistics): a method's
Recall@1 or AP on each pair of each world and seed. `collect` reads them from every
eval/seed-<seed>/metrics.json; `summary` pools them into a mean and a spread.
"""

import json
from pathlib import Path

import numpy as np

from .recipe import shape_text, worlds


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
            _add_pairs(row, res, w.label, seed)
        _add_dims(dims, m.get("dim_study", {}), w.label, seed)
    return rows, dims, per_seed


def _add_pairs(row, result, world, seed):
    ok = [p for p in result["pairs"] if p["status"] == "ok"]
    if not ok:  # said in the report, never silently dropped
        row["empty"].append((world, seed))
        return
    row["seeds"].append((world, seed))
    for key, get in (("r1", lambda p: p["recall"]["1"]), ("ap", lambda p: p["ap"])):
        row[key].setdefault(world, {})[seed] = {
            (world, p["query"], p["database"]): get(p) for p in ok
        }


def _add_dims(dims, study, world, seed):
    for curve, pts in study.items():
        for d, v in pts.items():
            if v.get("ap") is not None:
                c = dims.setdefault(curve, {}).setdefault(int(d), {"ap": {}, "r1": {}})
                c["ap"].setdefault(world, {})[seed] = {"mean": v["ap"]}
                c["r1"].setdefault(world, {})[seed] = {"mean": v["recall@1"]}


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


def only(score, pair):
    """The part of a score on one pair."""
    out = {
        w: {s: {pair: cells[pair]} for s, cells in by_seed.items() if pair in cells}
        for w, by_seed in score.items()
    }
    return {w: by_seed for w, by_seed in out.items() if by_seed}


def pairs_of(score):
    """Every pair a score has a value of, sorted."""
    return sorted({p for by_seed in score.values() for cells in by_seed.values() for p in cells})


def world_name(world, name, sep="/"):
    """A name prefixed with its world where there are several (world "": none)."""
    return f"{world}{sep}{name}" if world else name


def pair_label(pair, recon):
    """(world, query, database) as the report names it: by the traversals' conditions."""
    world, *names = pair
    return world_name(
        world, " × ".join(recon.get((world, n), {}).get("condition", n) for n in names), ": "
    )
