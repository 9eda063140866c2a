"""Writes docs/config.md, the reference of every config users load from TOML, from the code.

A config is a dataclass of the layered packages that core.config loads (`config.load(Cls, ...)`,
`from_dict(Cls, ...)`) or whose fields declare valid values (`ranged`, `within`, `choice`), and
every dataclass nested in one (a TOML table). Each gets a table: key, type, default, valid values
and the comment beside or above the field in the source.

    .venv/bin/python scripts/config_reference.py          # rewrite docs/config.md
    .venv/bin/python scripts/config_reference.py --check  # exit 1 if it is out of date
"""

import argparse
import ast
import dataclasses
import functools
import importlib
import io
import sys
import tokenize
import typing
from pathlib import Path

from generated_docs import REPO, first_sentence, modules, summary, write_or_check

OUT = REPO / "docs" / "config.md"

HEADER = """# Configuration reference

Every setting a TOML config file (or a `--config` file, a preset, a benchmark recipe) can hold,
generated from the config dataclasses by `scripts/config_reference.py`; do not edit by hand
(`scripts/config_reference.py --check` tells when it is out of date). A key left out takes its
default; a nested dataclass is a TOML table (`[name]`), a list of them an array of tables
(`[[name]]`). Loading rejects unknown keys, wrong types, non-finite numbers and values outside
the valid range or choices, naming the file and the key. Numbers are checked element by element
in lists. "(unset)": no value unless given, the step then works out its own (see the key's note).
"""


def _declares(cls):
    return any({"range", "choice"} & set(f.metadata) for f in dataclasses.fields(cls))


def _loaded(module, tree):
    """The dataclasses `module` hands to core.config's load or from_dict by name."""
    from core import config

    loaders = {config.load, config.from_dict}
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Name)):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
            fn = getattr(getattr(module, f.value.id, None), f.attr, None)
        else:
            fn = getattr(module, getattr(f, "id", ""), None)
        cls = getattr(module, node.args[0].id, None)
        if fn in loaders and dataclasses.is_dataclass(cls) and isinstance(cls, type):
            found.append(cls)
    return found


def _nested(cls):
    """The dataclasses among the field types of `cls` (alone or as list elements)."""
    for hint in typing.get_type_hints(cls).values():
        for t in (hint, *typing.get_args(hint)):
            if dataclasses.is_dataclass(t) and isinstance(t, type):
                yield t


def discover():
    """Every config class, in the order of modules() and then of the source."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    found = set()
    for name, path in modules().items():
        module = importlib.import_module(name)
        found.update(_loaded(module, ast.parse(path.read_text())))
        found.update(
            v
            for v in vars(module).values()
            if isinstance(v, type)
            and dataclasses.is_dataclass(v)
            and v.__module__ == name
            and _declares(v)
        )
    todo = list(found)
    while todo:
        for t in _nested(todo.pop()):
            if t not in found:
                found.add(t)
                todo.append(t)
    order = {name: i for i, name in enumerate(modules())}
    return sorted(found, key=lambda c: (order.get(c.__module__, len(order)), _class_node(c).lineno))


@functools.cache
def _tree(path):
    return ast.parse(Path(path).read_text())


def _class_node(cls):
    tree = _tree(sys.modules[cls.__module__].__file__)
    return next(
        n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == cls.__qualname__
    )


def _text(comment):
    return comment.lstrip("#").strip()


class FieldNotes:
    """The comment of each field of one class in its source: the comment lines right above the
    field, the comment at its end (with the more deeply indented comment lines after it that
    continue it: their text starts right of the field's own comments), and a string right below
    it (an attribute docstring)."""

    def __init__(self, cls):
        path = Path(sys.modules[cls.__module__].__file__)
        source = path.read_text()
        self.lines = source.splitlines()
        self.comments = {  # line: (column of the comment's text, the text)
            t.start[0]: (t.start[1] + len(t.string) - len(t.string.lstrip("# ")), _text(t.string))
            for t in tokenize.generate_tokens(io.StringIO(source).readline)
            if t.type == tokenize.COMMENT
        }
        self.body = _class_node(cls).body

    def _own_line(self, line):
        """The comment of `line` where the line holds nothing else (None: not such a line)."""
        if line in self.comments and self.lines[line - 1].strip().startswith("#"):
            return self.comments[line]
        return None

    def _above(self, node):
        out, line = [], node.lineno - 1
        while (c := self._own_line(line)) is not None and c[0] <= node.col_offset + 2:
            out.insert(0, c[1])
            line -= 1
        return out

    def _after(self, node):
        out = [c for n in range(node.lineno, node.end_lineno + 1) if (c := self.comments.get(n))]
        out = [text for _, text in out]
        line = node.end_lineno + 1
        while (c := self._own_line(line)) is not None and c[0] > node.col_offset + 2:
            out.append(c[1])
            line += 1
        return out

    def of(self, name):
        """The comment text of field `name` ("" where it has none)."""
        for i, node in enumerate(self.body):
            if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", None) == name:
                notes = self._above(node) + self._after(node)
                following = self.body[i + 1] if i + 1 < len(self.body) else None
                if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant):
                    notes.append(" ".join(str(following.value.value).split()))
                return " ".join(n for n in notes if n)
        return ""

    def annotation(self, name):
        for node in self.body:
            if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", None) == name:
                return ast.unparse(node.annotation)
        return ""


def _value(v):
    """A value as a TOML file writes it."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(map(_value, v)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _number(v):
    return str(v) if isinstance(v, int) else f"{v:g}"


def _valid(f):
    """The valid values field `f` declares ("" where none)."""
    rng, options = f.metadata.get("range"), f.metadata.get("choice")
    if options is not None:
        return ", ".join(map(_value, dict.fromkeys(options)))
    if rng is None:
        return ""
    bounds = f"{'(' if rng.open_lo else '['}{_number(rng.lo)}, {_number(rng.hi)}]"
    return bounds + (", increasing" if rng.ordered else "")


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _shown_default(default):
    if default is dataclasses.MISSING:
        return "(required)"
    return "(unset)" if default is None else _code(_value(default))


def _cell(text):
    return text.replace("|", "\\|")


def _code(text):
    return f"`{text}`" if text else ""


def _row(cls, f, notes):
    """One table row: key, type, default, valid values, description."""
    hint = typing.get_type_hints(cls)[f.name]
    default = _default(f)
    if dataclasses.is_dataclass(hint):
        kind, shown = f"table `[{f.name}]`", ""
    elif any(dataclasses.is_dataclass(t) for t in typing.get_args(hint)):
        kind, shown = f"array of tables `[[{f.name}]]`", ""
    else:
        kind = _code(notes.annotation(f.name))
        shown = _shown_default(default)
    cells = [_code(f.name), kind, shown, _code(_valid(f)), notes.of(f.name)]
    return "| " + " | ".join(map(_cell, cells)) + " |"


def _parents(configs):
    """{config: [(parent, field name)]}: where each nested config is a table."""
    out = {}
    for parent in configs:
        hints = typing.get_type_hints(parent)
        for f in dataclasses.fields(parent):
            for t in (hints[f.name], *typing.get_args(hints[f.name])):
                if t in configs:
                    out.setdefault(t, []).append((parent, f.name))
    return out


def _name(cls):
    return f"{cls.__module__}.{cls.__qualname__}"


def _section(cls, parents):
    """The heading, where it sits in TOML, docstring and table of one config class."""
    out = [f"### {cls.__qualname__}", ""]
    where = [f"`[{name}]` of `{_name(p)}`" for p, name in parents.get(cls, [])]
    if where:
        out += ["The table " + ", ".join(where) + ".", ""]
    if cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "("):  # not the generated one
        out += [summary(cls.__doc__), ""]
    notes = FieldNotes(cls)
    out += ["| key | type | default | valid | what |", "| --- | --- | --- | --- | --- |"]
    out += [_row(cls, f, notes) for f in dataclasses.fields(cls)]
    return out + [""]


def render(configs=None):
    """The text of docs/config.md."""
    configs = discover() if configs is None else configs
    parents = _parents(configs)
    out = [HEADER]
    for module in dict.fromkeys(c.__module__ for c in configs):
        out += [f"## {module}", ""]
        intro = first_sentence(sys.modules[module].__doc__)
        out += [intro, ""] if intro else []
        for cls in (c for c in configs if c.__module__ == module):
            out += _section(cls, parents)
    return "\n".join(out).rstrip("\n") + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if docs/config.md is out of date")
    args = p.parse_args(argv)
    return write_or_check(OUT, render(), args.check, "scripts/config_reference.py")


if __name__ == "__main__":
    sys.exit(main())
