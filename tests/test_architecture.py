"""The layers (docs/architecture.md): a package imports only the packages below it, and no two
modules import each other, directly or around a longer cycle. Every import counts, also one
inside a function, a relative one, and `importlib.import_module("name")` with a literal name."""

import ast
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

# LAYERS: bottom to top; each package may import the ones before it, structvpr any of them.
from generated_docs import LAYERS, modules  # noqa: E402  (scripts/ is not a package)


@dataclass(frozen=True)
class Import:
    """An import of module `target` by module `source`, at `path`:`line`."""

    source: str
    target: str
    path: Path
    line: int

    def __str__(self):
        return f"{self.path.relative_to(REPO)}:{self.line}: {self.source} imports {self.target}"


def _package_of(module, path):
    """The package a relative import in `module` starts from."""
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _absolute(node, module, path):
    """The module name of an ImportFrom, relative levels resolved."""
    if not node.level:
        return node.module
    base = _package_of(module, path).split(".")
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _literal_import(node):
    """The name given to importlib.import_module("...") or __import__("...") (None: not one)."""
    if not isinstance(node, ast.Call) or not node.args:
        return None
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
    arg = node.args[0]
    if name in ("import_module", "__import__") and isinstance(arg, ast.Constant):
        return arg.value if isinstance(arg.value, str) else None
    return None


class Graph:
    """The imports between the modules of the layered packages."""

    def __init__(self):
        self.files = modules(mains=True)
        self.trees = {m: ast.parse(p.read_text(), str(p)) for m, p in self.files.items()}
        self.reexports = {m: self._reexports(m) for m in self.files}
        self.imports = [i for m in self.files for i in self._imports_of(m)]

    def _reexports(self, module):
        """{name: submodule} for the names a package's __init__ takes from its own submodules,
        so that `from package import name` is an import of that submodule: `from .sub import
        name`, or lazily, a module `__getattr__` beside a dict {"name": "sub"}."""
        if self.files[module].name != "__init__.py":
            return {}
        out, body = {}, self.trees[module].body
        lazy = any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in body)
        for node in body:
            if isinstance(node, ast.ImportFrom):
                source = _absolute(node, module, self.files[module])
                if source and source.startswith(module + ".") and source in self.files:
                    out.update({a.asname or a.name: source for a in node.names})
            elif lazy and isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
                out.update(self._lazy_names(module, node.value))
        return out

    def _lazy_names(self, package, table):
        """{name: package.sub} of a dict literal {"name": "sub"} whose values name submodules."""
        pairs = [
            (k.value, f"{package}.{v.value}")
            for k, v in zip(table.keys, table.values)
            if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)
        ]
        return dict(pairs) if pairs and all(sub in self.files for _, sub in pairs) else {}

    def _resolve(self, package, name):
        """What `from package import name` imports: a submodule, the submodule that defines a
        re-exported name, or the package itself."""
        if f"{package}.{name}" in self.files:
            return f"{package}.{name}"
        seen = set()
        while name in self.reexports.get(package, {}) and package not in seen:
            seen.add(package)
            package = self.reexports[package][name]
        return package

    def _imports_of(self, module):
        path = self.files[module]
        for node in ast.walk(self.trees[module]):
            for target in self._targets(node, module, path):
                if target.split(".")[0] in LAYERS:
                    yield Import(module, target, path, node.lineno)

    def _targets(self, node, module, path):
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        if isinstance(node, ast.ImportFrom):
            source = _absolute(node, module, path)
            if source not in self.files:
                return [source]
            return [self._resolve(source, a.name) for a in node.names if a.name != "*"] or [source]
        literal = _literal_import(node)
        return [literal] if literal else []

    def edges(self):
        """{source: {target: first Import}} between known modules, self-imports left out."""
        out = {m: {} for m in self.files}
        for i in self.imports:
            if i.target in self.files and i.target != i.source:
                out[i.source].setdefault(i.target, i)
        return out


@pytest.fixture(scope="module")
def graph():
    return Graph()


def strongly_connected(edges):
    """Tarjan's strongly connected components of {node: {successor: ...}}, iteratively."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            nxt = next(successors, None)
            if nxt is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    components.append(_pop_component(stack, on_stack, node))
            elif nxt not in index:
                index[nxt] = low[nxt] = len(index)
                stack.append(nxt)
                on_stack.add(nxt)
                work.append((nxt, iter(sorted(edges[nxt]))))
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
    return components


def _pop_component(stack, on_stack, root):
    """The component of `root`: the stack's nodes down to `root`, taken off it."""
    component = set(stack[stack.index(root) :])
    del stack[stack.index(root) :]
    on_stack -= component
    return component


def cycle_in(component, edges):
    """One cycle through the smallest module of `component`, as the Imports along it."""
    start = min(component)
    paths, seen = [[start]], {start}
    while paths:
        path = paths.pop(0)
        for nxt in sorted(edges[path[-1]]):
            if nxt == start:
                hops = path + [start]
                return [edges[a][b] for a, b in zip(hops, hops[1:])]
            if nxt in component and nxt not in seen:
                seen.add(nxt)
                paths.append(path + [nxt])
    raise AssertionError(f"no cycle in {component}")


def test_the_graph_sees_every_module_and_import(graph):
    """A guard on the parser itself: the packages are found and their imports resolved."""
    assert {m.split(".")[0] for m in graph.files} == set(LAYERS)
    assert any(i.target.startswith("core.") for i in graph.imports)
    assert all(i.line > 0 for i in graph.imports)


@pytest.mark.parametrize("package", LAYERS)
def test_a_package_imports_only_the_layers_below_it(graph, package):
    allowed = set(LAYERS[: LAYERS.index(package) + 1])
    wrong = sorted(
        {
            str(i)
            for i in graph.imports
            if i.source.split(".")[0] == package and i.target.split(".")[0] not in allowed
        }
    )
    assert not wrong, (
        f"{package} may import only {', '.join(sorted(allowed))}; these import a later layer:\n"
        + "\n".join(wrong)
    )


def test_no_import_cycle_between_modules(graph):
    edges = graph.edges()
    cycles = [c for c in strongly_connected(edges) if len(c) > 1]
    report = [
        f"cycle among {', '.join(sorted(c))}:\n  " + "\n  ".join(map(str, cycle_in(c, edges)))
        for c in sorted(cycles, key=min)
    ]
    assert not cycles, "import cycles:\n" + "\n".join(report)


def test_every_import_of_a_layered_module_names_one_that_exists(graph):
    """An import of a module that is not there (moved, renamed) fails here with its line,
    rather than at the first run that reaches it inside a function."""
    missing = sorted({str(i) for i in graph.imports if i.target not in graph.files})
    assert not missing, "imports of modules that do not exist:\n" + "\n".join(missing)


def test_the_module_table_of_docs_architecture_md_is_current():
    import module_table

    text = module_table.DOC.read_text()
    assert module_table.render(text) == text, (
        "docs/architecture.md: the module table is out of date: run "
        ".venv/bin/python scripts/module_table.py"
    )


def test_the_files_docs_architecture_md_shows_are_the_code_s():
    """Every file name of the section "On disk" (those without a placeholder) is in the code."""
    doc = (REPO / "docs" / "architecture.md").read_text().split("\n## On disk", 1)[1]
    doc = re.sub(r"\]\([^)]*\)", "]", doc)  # links to other guides are not files on disk
    names = set(
        re.findall(
            r"[\w.-]+\.(?:json|toml|npz|npy|png|csv|yaml|txt|pt|md|pickle|timestamps)\b", doc
        )
    )
    code = "\n".join(p.read_text() for p in modules(mains=True).values())
    assert len(names) > 30
    missing = sorted(n for n in names if n not in code)
    assert not missing, f"docs/architecture.md names files no module writes or reads: {missing}"
