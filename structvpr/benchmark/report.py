"""DIR/report/ of a benchmark: the evaluations of every world and seed brought together.

A method's score is its Recall@1 and AP on each traversal pair, per world and seed (scores).
Tables give the mean over the worlds (each world's mean over its seeds and pairs) with the
spread of the runs' means (sample standard deviation over worlds x seeds), and each world beside
the pool (tables). Every finding of the paper is a paired comparison on the same pairs and seeds
and says holds / does not hold / not shown by its interval alone (findings).
"""

import json
import logging
from pathlib import Path

from core.files import write_text
from eval import statistics as S
from simworld.traversal import open_dataset

from .findings import findings
from .recipe import worlds
from .scores import collect, only, pairs_of, summary, world_name
from .tables import dimension_summary, header, sections, table

logger = logging.getLogger(__name__)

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


def write(recipe, out):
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
    found = findings(rows, dims, recon, names, recipe.backend)
    md = header(recipe, recon, first, pairs, labels)
    md.append("## The paper's findings\n")
    md += [f"- **{verdict}**: {claim}. {figs}." for claim, verdict, figs in found]
    md += sections(rows, dims, recon, names, pairs, labels, rep)
    if times:
        md.append("\n## Time\n")
        md.append(
            table(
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
            c: {str(d): v for d, v in pts.items()} for c, pts in dimension_summary(dims).items()
        },
        "reconstruction": {world_name(*n): q for n, q in recon.items()},
        "seconds": times,
    }
    write_text(rep / "results.json", json.dumps(results, indent=1) + "\n")
    write_text(rep / "report.md", "\n".join(md) + "\n")
    logger.info(f"benchmark: wrote {rep / 'report.md'}")
    return rep / "report.md"


def _method_results(row, labels):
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
            world_name(w, f"{q} {db}"): {
                "recall@1": summary(only(row["r1"], (w, q, db))),
                "ap": summary(only(row["ap"], (w, q, db))),
            }
            for w, q, db in pairs_of(row["r1"])
        },
    }


def reconstruction_quality(data, backend):
    """Per traversal: condition, frames, frames tracked without a loss, error and drift."""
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
