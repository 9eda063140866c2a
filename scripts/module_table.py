"""Writes the table of modules in docs/architecture.md (between its two markers): every module
of the layered packages with the first sentence of its docstring, read with `ast` (nothing is
imported).

    .venv/bin/python scripts/module_table.py          # rewrite the table
    .venv/bin/python scripts/module_table.py --check  # exit 1 if it is out of date
"""

import argparse
import ast
import sys

from generated_docs import REPO, first_sentence, modules, write_or_check

DOC = REPO / "docs" / "architecture.md"
BEGIN = "<!-- modules: written by scripts/module_table.py from the docstrings -->"
END = "<!-- end of modules -->"


def table():
    """The Markdown table of every module, bottom layer first."""
    rows = ["| module | what it holds |", "| --- | --- |"]
    for path in modules().values():
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        what = first_sentence(doc).replace("|", "\\|")
        rows.append(f"| `{path.relative_to(REPO).as_posix()}` | {what} |")
    return "\n".join(rows)


def render(text):
    """`text` (docs/architecture.md) with the table between the markers replaced."""
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{DOC.relative_to(REPO)}: the markers {BEGIN} and {END} are missing")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table()}\n{END}{tail}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the table is out of date")
    args = p.parse_args(argv)
    return write_or_check(DOC, render(DOC.read_text()), args.check, "scripts/module_table.py")


if __name__ == "__main__":
    sys.exit(main())
