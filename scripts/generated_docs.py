"""What the scripts that write documentation from the code share: the modules they read, the
summary of a docstring, and writing a file or checking that it is current (`--check`)."""

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
LAYERS = ("core", "simworld", "recon", "learning", "eval", "structvpr")


def modules(mains=False):
    """{module name: file} of every module of the layered packages, bottom layer first;
    `__main__` modules only with `mains` (importing one runs it)."""
    out = {}
    for package in LAYERS:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            if mains or parts[-1] != "__main__":
                out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def summary(doc):
    """The first paragraph of a docstring, on one line."""
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def first_sentence(doc):
    """The first sentence of a docstring (up to a full stop before a capitalised word), on one
    line."""
    text = summary(doc)
    end = re.search(r"\.\s+(?=[A-Z][a-z]|[AI]\s)", text)
    return text[: end.start() + 1] if end else text


def write_or_check(path, text, check, how):
    """Writes `text` to `path` (where it differs), or with `check` returns 1 and says to run
    `how` where the file differs from `text`."""
    current = path.read_text() if path.exists() else None
    shown = path.relative_to(REPO) if path.is_relative_to(REPO) else path
    if check:
        if current != text:
            print(f"{shown} is out of date: run {how}", file=sys.stderr)
            return 1
        return 0
    if current != text:
        path.write_text(text)
        print(f"wrote {shown}")
    return 0
