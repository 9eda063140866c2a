"""DIR/report/ of the sim-to-real study (sim2real_run): report.md and results.json, from the
stored evaluations alone (DIR/eval/<set>/*/metrics.json and distances.npz), so that
`--report-only` writes the same report again; its markdown is sim2real_tables'.

Tables: one a metric (Recall@1, Recall@5, AP), a row per variant, the random initialisation
(one row where every variant starts from the same networks, else one a variant) and each
baseline, a column per real set; a cell is the mean ± spread (max − min) over the seeds, a
baseline's its one value (deterministic). Verdicts: per set and variant, the variant against
its random-init and against each baseline, by eval.sim_to_real.summarise: a paired bootstrap
over the set's queries and the seeds (eval.statistics; AP recomputed on each resample's
queries, as compare_ap does).
"""

import json
import logging
from pathlib import Path

from core.errors import DataError
from core.files import read_npz, write_text
from eval import sim_to_real
from eval import statistics as S

from .jobs import read_json
from .sim2real import BASELINES, runs
from .sim2real_tables import METRICS, markdown

logger = logging.getLogger(__name__)


def write(r, out, sets):
    """Writes DIR/report/report.md and results.json; returns the path of report.md."""
    out, rep = Path(out), Path(out) / "report"
    labels = {x.folder.name: x.label for x in runs(r, out)}
    evals = {s.name: _read(out, s, r) for s in sets}
    times = read_json(out / "times.json") or {}
    results = {
        "recipe": r.name,
        "sets": {s.name: _set_info(s, evals[s.name]) for s in sets},
        "methods": _rows(r, evals, labels),
        "verdicts": {s.name: _verdicts(r, s, evals[s.name], labels) for s in sets},
        "statistics": _statistics(),
        "machines": (read_json(out / "machine.json") or {}).get("machines", []),
        # the steps that made the results (writing a report again is none of them)
        "seconds": {k: v for k, v in times.items() if k != "report"},
    }
    rep.mkdir(parents=True, exist_ok=True)
    write_text(rep / "results.json", json.dumps(results, indent=1) + "\n")
    write_text(rep / "report.md", "\n".join(markdown(r, results)))
    logger.info(f"sim2real: wrote {rep / 'report.md'}")
    return rep / "report.md"


def _read(out, image_set, r):
    """{name: (metrics.json, distances.npz)} of a set's evaluations (the variants', BASELINES)."""
    found = {}
    for name in [v.name for v in r.variants] + [BASELINES]:
        folder = out / "eval" / image_set.name / name
        path = folder / "metrics.json"
        try:
            metrics = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise DataError(path, f"unreadable evaluation: {e}") from None
        distances = read_npz(folder / "distances.npz", "distance file")
        shape = image_set.positives.shape
        bad = [n for n, d in distances.items() if d.shape != shape]
        if bad:
            raise DataError(
                folder / "distances.npz",
                f"{bad[0]}: distances of shape {distances[bad[0]].shape}, but {image_set.root} "
                f"has {shape[0]} queries x {shape[1]} references: the set changed since; run the "
                "study again (without --report-only)",
            )
        found[name] = (metrics, distances)
    return found


def _methods(evals, name, role, labels):
    """{label: the metrics.json entry} of a variant's evaluation's methods of `role` that ran."""
    return {
        labels.get(Path(m["meta"]["run"]).name, m["meta"]["run"]): m
        for m in evals[name][0]["methods"].values()
        if m["kind"] == "ours" and m["meta"].get("role") == role and m["status"] == "ok"
    }


def _values(per_set):
    """{set: {metric: {label: value}}} of {set: {label: metrics.json entry}}."""
    return {
        s: {k: {str(lab): m[k] for lab, m in ms.items()} for k, _, _ in METRICS}
        for s, ms in per_set.items()
    }


def _rows(r, evals, labels):
    """{row: {"kind", "sets": {set: {metric: {label: value}}}}}: the variants, random-init
    (merged where every variant's is the same), the baselines."""
    rows, inits = {}, {}
    for v in r.variants:
        per = {s: _methods(e, v.name, "sim", labels) for s, e in evals.items()}
        rows[v.name] = {"kind": "variant", "sets": _values(per)}
        per = {s: _methods(e, v.name, "random-init", labels) for s, e in evals.items()}
        inits[v.name] = _values(per)
    same = all(x == next(iter(inits.values())) for x in inits.values())
    for v, values in inits.items():
        rows["random-init" if same else f"random-init ({v})"] = {
            "kind": "random-init",
            "sets": values,
        }
        if same:
            break
    for s, e in evals.items():
        for name, m in e[BASELINES][0]["methods"].items():
            row = rows.setdefault(name, {"kind": "baseline", "sets": {}})
            if m["status"] == "ok":
                row["sets"][s] = {k: {"": m[k]} for k, _, _ in METRICS}
    return rows


def _verdicts(r, image_set, evals, labels):
    """{variant: [{"against", "recall@1", "ap"}]}: each variant against its random-init and each
    baseline on one set (eval.sim_to_real.summarise's comparisons, the variant in the role sim)."""
    out = {}
    for v in r.variants:
        rows = [
            *_study_rows(evals[v.name], "sim", image_set, labels),
            *_study_rows(evals[v.name], "random-init", image_set, labels),
            *_study_rows(evals[BASELINES], None, image_set, labels),
        ]
        out[v.name] = [
            {"against": c["role"], "recall@1": c["recall@1"], "ap": c["ap"]}
            for c in sim_to_real.summarise(rows)["against_sim"]
        ]
    return out


def _study_rows(evaluation, role, image_set, labels):
    """summarise's rows of one evaluation's methods that ran: ours of `role` (seeded by their
    runs' labels), or every baseline (role None), with their units on the set's queries."""
    from eval.images import query_units  # here: `structvpr --help` does not load faiss

    metrics, distances = evaluation
    rows = []
    for name, m in metrics["methods"].items():
        if m["status"] != "ok" or (role is not None and m["meta"].get("role") != role):
            continue
        label = labels.get(Path(m["meta"]["run"]).name) if role is not None else None
        units = query_units(distances[name], image_set.positives)
        rows.append(sim_to_real.row(name, m["kind"], role, label, m["recall@1"], m["ap"], units))
    return rows


def _set_info(image_set, evals):
    """A set's sizes, whether it is a sequence, what the baselines were fitted on and which of
    them did not run (and why)."""
    metrics = evals[BASELINES][0]
    methods = metrics["methods"].values()
    return {
        "queries": len(image_set.query_paths),
        "queries_with_match": int(image_set.has_match.sum()),
        "references": len(image_set.ref_paths),
        "sequence": metrics["sequence"]["used"],
        "fitted_on": sorted({m["meta"]["fitted_on"] for m in methods if "fitted_on" in m["meta"]}),
        "not_run": {n: m["status"] for n, m in metrics["methods"].items() if m["status"] != "ok"},
    }


def _statistics():
    return {
        "resamples": S.RESAMPLES,
        "level": S.LEVEL,
        "min_seeds": S.MIN_SEEDS,
        "seed": S.SEED,
        "units": "the queries of each set (Recall@1: those with a true match)",
        "ap": "recomputed on each resample's queries (eval.statistics.compare_ap)",
    }
