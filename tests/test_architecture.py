"""The layout keeps the architecture of docs/architecture.md: no import cycle between modules, a
lower layer never imports a higher one, and a private module (``_name``) is imported only inside
the package that holds it.

The import graph is read from the source with :mod:`ast` (nothing is imported): every ``import``
statement anywhere in a module (module level and in functions) is an edge to the most specific
first-party module it names; ``from x import y`` is an edge to ``x.y`` when ``x.y`` is a module,
else to ``x``. Importing ``a.b.c`` also runs ``a/__init__`` and ``a/b/__init__``; those implicit
edges are not counted (as in import-linter and pydeps), otherwise every package that re-exports
its modules would be "in a cycle" with them.

Imports under ``if TYPE_CHECKING:`` never run, so they cannot form an import cycle and the cycle
test leaves them out; the layer tests count them (naming a higher layer's type is depending on
that layer: a Protocol in the lower layer is the way out).
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("eelume", "tasks", "controllers")
# The robot descriptions ship as the data package ``eelume.urdf`` (package-dir urdf/).
EXTRA_PACKAGES = {"eelume.urdf": ROOT / "urdf"}

# Layers, lowest first (docs/architecture.md). A module belongs to the layer of the longest
# prefix listed here; a module matching none fails test_every_module_has_a_layer.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    (
        "base",
        (
            "eelume",  # the package __init__ only (exact match, see layer_of)
            "eelume.errors",
            "eelume.extras",
            "eelume.codegen",
            "eelume.library_index",
            "eelume.interrupt",
            "eelume.symbolic_linalg",
            "eelume.toml_reader",
            "eelume.ops",
            "eelume.outputs",
            "eelume.progress",
            "eelume.parameters",
            "eelume.urdf",
        ),
    ),
    ("tasks", ("tasks",)),
    ("model", ("eelume.model",)),
    ("control", ("controllers",)),
    # the simulator's loops run the control sample of controllers.actuation (Actuation): the
    # simulation layer sits above the controller's, which never imports it
    ("sim", ("eelume.sim",)),
    ("study+viz", ("eelume.study", "eelume.viz")),
    ("top", ("eelume.cli", "eelume.export")),
]
# Directories whose code must never be imported by the runtime packages.
NOT_RUNTIME = ("tests", "benchmarks")

# Explicit, visible exceptions to the layer rule: (importer, imported) -> why. Keep it empty; an
# entry here is a known violation waiting for its fix, not a permission.
ALLOWED_UPWARD: dict[tuple[str, str], str] = {}


# ----------------------------------------------------------------------------- the graph
def module_files() -> dict[str, Path]:
    """Module name -> source file, for every module of the first-party packages."""
    roots = {name: ROOT / name for name in PACKAGES} | EXTRA_PACKAGES
    out: dict[str, Path] = {}
    for package, directory in roots.items():
        for path in sorted(directory.rglob("*.py")):
            parts = list(path.relative_to(directory).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([package, *parts])] = path
    return out


MODULES = module_files()


def is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def resolve_relative(module: str, level: int, target: str | None) -> str:
    package = module if is_package(module) else module.rpartition(".")[0]
    for _ in range(level - 1):
        package = package.rpartition(".")[0]
    return f"{package}.{target}" if target else package


def first_party(name: str) -> str | None:
    """The most specific known module that ``name`` is or lies in, or None (third party)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def is_type_checking(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:``."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def import_nodes(
    node: ast.AST, type_only: bool = False
) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement below ``node``, with whether it sits under ``if TYPE_CHECKING``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child, type_only
        elif isinstance(child, ast.If) and is_type_checking(child.test):
            for stmt in child.body:
                yield from import_nodes(ast.Module(body=[stmt], type_ignores=[]), True)
            for stmt in child.orelse:
                yield from import_nodes(ast.Module(body=[stmt], type_ignores=[]), type_only)
        else:
            yield from import_nodes(child, type_only)


def imports_of(module: str, runtime_only: bool = False) -> Iterator[tuple[str, int]]:
    """(imported module name as written/resolved, line) for every import in ``module``
    (``runtime_only``: without those under ``if TYPE_CHECKING``)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"), str(MODULES[module]))
    for node, type_only in import_nodes(tree):
        if runtime_only and type_only:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        else:
            base = resolve_relative(module, node.level, node.module) if node.level else node.module
            assert base is not None
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                yield (candidate if candidate in MODULES else base), node.lineno


def import_graph(runtime_only: bool = False) -> dict[str, dict[str, int]]:
    """module -> {first-party module it imports: first line}; self-edges dropped."""
    graph: dict[str, dict[str, int]] = {}
    for module in MODULES:
        edges: dict[str, int] = {}
        for name, line in imports_of(module, runtime_only):
            target = first_party(name)
            if target is not None and target != module:
                edges.setdefault(target, line)
        graph[module] = edges
    return graph


GRAPH = import_graph()  # every import: the layer tests
RUNTIME_GRAPH = import_graph(runtime_only=True)  # without TYPE_CHECKING imports: the cycle test


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one cycle
    through its members (for the report)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return [one_cycle(graph, set(c)) for c in components]


def one_cycle(graph: dict[str, dict[str, int]], members: set[str]) -> list[str]:
    """A shortest cycle through the first member of a strongly connected component (BFS)."""
    start = min(members)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for succ in sorted(graph[node]):
                if succ not in members:
                    continue
                if succ == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if succ not in parents:
                    parents[succ] = node
                    nxt.append(succ)
        frontier = nxt
    raise AssertionError("not a strongly connected component")


def layer_of(module: str) -> int | None:
    best: tuple[int, int] | None = None  # (prefix length, layer)
    for level, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            exact_only = prefix == "eelume"
            if module == prefix or (not exact_only and module.startswith(prefix + ".")):
                if best is None or len(prefix) > best[0]:
                    best = (len(prefix), level)
    return None if best is None else best[1]


def where(module: str, target: str) -> str:
    return f"{module} -> {target} ({MODULES[module].relative_to(ROOT)}:{GRAPH[module][target]})"


# ----------------------------------------------------------------------------- the tests
def test_graph_is_read() -> None:
    # A sanity check of the parser itself on edges that must be found.
    assert len(MODULES) > 30
    assert "eelume.errors" in GRAPH["eelume.codegen"]  # import inside a module
    assert "tasks.stack" in GRAPH["tasks"]  # from tasks.stack import TaskStack
    assert "eelume.urdf" in GRAPH["eelume.model.robot"]  # from eelume import urdf, in a function
    assert resolve_relative("eelume.model.robot", 2, "errors") == "eelume.errors"
    assert resolve_relative("eelume.model", 1, "vehicle") == "eelume.model.vehicle"


def test_no_import_cycle() -> None:
    cycles = find_cycles(RUNTIME_GRAPH)
    report = []
    for cycle in cycles:
        steps = "\n    ".join(where(a, b) for a, b in itertools.pairwise(cycle))
        report.append(" -> ".join(cycle) + "\n    " + steps)
    assert not cycles, "import cycles:\n" + "\n".join(report)


def test_every_module_has_a_layer() -> None:
    missing = [module for module in MODULES if layer_of(module) is None]
    assert not missing, f"modules without a layer (add them to LAYERS): {missing}"


def test_lower_layers_never_import_higher() -> None:
    violations = []
    used = set()
    for module, edges in GRAPH.items():
        mine = layer_of(module)
        for target in edges:
            theirs = layer_of(target)
            if mine is None or theirs is None or theirs <= mine:
                continue
            if (module, target) in ALLOWED_UPWARD:
                used.add((module, target))
                continue
            violations.append(
                f"{where(module, target)}: layer {LAYERS[mine][0]!r} imports {LAYERS[theirs][0]!r}"
            )
    assert not violations, "lower layer imports higher:\n" + "\n".join(sorted(violations))
    stale = set(ALLOWED_UPWARD) - used
    assert not stale, f"allow-list entries no longer needed (remove them): {sorted(stale)}"


def private_violations(graph: dict[str, dict[str, int]]) -> list[tuple[str, str]]:
    """(importer, imported) for every import of a private module (a name part starting with
    one underscore, e.g. ``eelume.model._compiled``) by a module outside the package that holds
    it (``eelume.sim.simulator`` may import ``eelume.sim._fused``; ``controllers.actuation`` may
    not import ``eelume.model._compiled``)."""
    out = []
    for module, edges in graph.items():
        package = module if module in MODULES and is_package(module) else module.rpartition(".")[0]
        for target in edges:
            parts = target.split(".")
            private = [k for k, part in enumerate(parts) if part.startswith("_")]
            private = [k for k in private if not parts[k].startswith("__")]
            if not private:
                continue
            owner = ".".join(parts[: private[0]])  # the package the private part lies in
            if package != owner and not package.startswith(owner + "."):
                out.append((module, target))
    return out


def test_no_private_module_imported_across_packages() -> None:
    violations = [where(a, b) for a, b in private_violations(GRAPH)]
    assert not violations, "private modules imported across packages:\n" + "\n".join(
        sorted(violations)
    )


def test_private_import_finder_reports_one() -> None:
    graph = {
        "eelume.sim.simulator": {"eelume.sim._fused": 1, "eelume.model._compiled": 2},
        "eelume.model._compiled_priority": {"eelume.model._compiled": 3},
        "controllers.actuation": {"eelume.model.actuators": 4},
    }
    assert private_violations(graph) == [("eelume.sim.simulator", "eelume.model._compiled")]


def test_runtime_packages_never_import_tests_or_benchmarks() -> None:
    violations = []
    for module in MODULES:
        for name, line in imports_of(module):
            if name.split(".")[0] in NOT_RUNTIME:
                violations.append(
                    f"{module} imports {name} ({MODULES[module].relative_to(ROOT)}:{line})"
                )
    assert not violations, "\n".join(violations)


def test_cycle_finder_reports_a_cycle() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1, "d": 1}, "d": {}}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b": 1}, "b": {}}) == []


def test_type_checking_imports_are_recognised() -> None:
    source = (
        "from typing import TYPE_CHECKING\nimport a\nif TYPE_CHECKING:\n    import b\n"
        "else:\n    import c\ndef f():\n    if typing.TYPE_CHECKING:\n        import d\n"
        "    import e\n"
    )
    found = [
        (node.names[0].name, type_only)
        for node, type_only in import_nodes(ast.parse(source))
        if isinstance(node, ast.Import)
    ]
    assert found == [("a", False), ("b", True), ("c", False), ("d", True), ("e", False)]
