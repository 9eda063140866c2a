"""What both reports (eval.report, eval.report_images) are written with: the numbers as shown,
markdown tables (and the table of precisions chosen), and the files REPORT/report.md and
REPORT/metrics.json."""

import json

import numpy as np

from core.files import write_text


def pct(x):
    """A share as a percentage with one decimal, "-" for None."""
    return "-" if x is None else f"{100 * x:.1f}"


def num(x):
    """A number with three decimals, "-" for None."""
    return "-" if x is None else f"{x:.3f}"


def table(header, rows):
    """A markdown table of `rows` (lists of cells) under `header`."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out) + "\n"


def precision_rows(methods):
    """[method, precision, why] of each method whose precision was chosen (both reports)."""
    return [
        [name, m["meta"]["precision"]["precision"], m["meta"]["precision"]["reason"]]
        for name, m in methods.items()
        if "precision" in m["meta"]
    ]


def write_report(out, md, metrics):
    """out/report.md from the markdown parts `md` and out/metrics.json from `metrics`."""
    write_text(out / "report.md", "\n".join(md))
    write_text(out / "metrics.json", json.dumps(metrics, indent=1, default=_json_default) + "\n")


def _json_default(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
