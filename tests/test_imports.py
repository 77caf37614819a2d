"""The import graph of the package has no circles: arrows only point one way.

The graph is read from the source (ast), so it holds every import a module can make: top-level
ones, the lazy ones inside functions (which close a circle just as well, only later) and the
type-only ones under `if TYPE_CHECKING:`. An arrow goes to the module named, or, for
`from package import name`, to the submodule when `name` is one.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "hsastudy"

# Circles still open, each named, to be closed by the helper who owns it. Strict: once a circle
# is gone this test says so, and its line here must go too.
KNOWN_CIRCLES: list[frozenset[str]] = []


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """module -> the package's modules it imports (anywhere in its source)."""
    paths = {module_name(p, package): p for p in sorted(package.rglob("*.py"))}
    root = package.name
    graph: dict[str, set[str]] = {name: set() for name in paths}
    for name, path in paths.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the module's own package upward
                    base = name.split(".")
                    base = base[: len(base) - node.level + (1 if is_package else 0)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                targets = [
                    f"{module}.{a.name}" if f"{module}.{a.name}" in paths else module
                    for a in node.names
                ]
            else:
                continue
            for target in targets:
                while target and target not in paths:  # `import a.b.c` of a package's name
                    target = target.rpartition(".")[0]
                if target.split(".")[0] == root and target != name:
                    graph[name].add(target)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """The graph's strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_checker_finds_a_circle_lazy_relative_and_type_only(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from pkg.sub import b\n")  # lazy
    (pkg / "sub" / "b.py").write_text("from .. import c\n")  # relative, to a module
    (pkg / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pkg.a\n"
    )
    (pkg / "d.py").write_text("import pkg.sub.b\nfrom pkg import sub\n")  # outside the circle
    graph = import_graph(pkg)
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.c"}
    assert graph["pkg.d"] == {"pkg.sub.b", "pkg.sub"}
    assert strongly_connected(graph) == [{"pkg.a", "pkg.sub.b", "pkg.c"}]


def test_no_import_circles():
    graph = import_graph()
    assert len(graph) > 60 and "hsastudy.study.protocol" in graph  # the whole package is read
    circles = [frozenset(c) for c in strongly_connected(graph)]
    assert [sorted(c) for c in circles if c not in KNOWN_CIRCLES] == []
    gone = [sorted(c) for c in KNOWN_CIRCLES if c not in circles]
    assert gone == [], "closed now: remove it from KNOWN_CIRCLES"


def test_no_module_imports_a_module_that_imports_it():
    graph = import_graph()
    known = {frozenset(pair) for c in KNOWN_CIRCLES for pair in _pairs(c)}
    both_ways = {
        frozenset((a, b)) for a, targets in graph.items() for b in targets if a in graph[b]
    }
    assert sorted(sorted(p) for p in both_ways - known) == []


def _pairs(modules: frozenset[str]):
    items = sorted(modules)
    return [(a, b) for i, a in enumerate(items) for b in items[i + 1 :]]
