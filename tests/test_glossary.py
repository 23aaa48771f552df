"""The glossary of docs/architecture.md is kept by the code: one word, one meaning.

- the glossary defines each term once, the terms the code base relies on among them, and every
  dotted name in its "in the code" column imports (the resolver of tests/test_docs.py, which
  checks every dotted name of every page; this file adds the glossary's own terms);
- *backend* has the two values "compiled" and "numpy" only: every ``BACKENDS`` constant, every
  ``backend=`` string (an argument, a default) and every comparison of a ``backend`` with a
  string, anywhere in the runtime packages, read with :mod:`ast`;
- distinct classes have distinct names across the runtime packages;
- a private module (``_name``) is imported only from inside its own package;
- every module of tasks/, eelume/model/ and eelume/viz/ (and the package ``eelume``) curates an
  ``__all__`` whose entries all exist;
- the layer picture and the layer table of docs/architecture.md name each package in the layer
  tests/test_architecture.py puts it in, and name every layer.
"""

from __future__ import annotations

import ast
import importlib
import re
import sys
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_architecture import GRAPH, LAYERS, MODULES, layer_of
from test_docs import SPAN, _short_names, resolve

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"
RUNTIME = ("eelume", "tasks", "controllers")
BACKEND_VALUES = ("compiled", "numpy")
# Packages whose every module curates __all__ (the packages of the glossary's renames).
CURATED = ("eelume", "tasks", "eelume.model", "eelume.viz")
# Terms the code base uses that the glossary must define.
REQUIRED_TERMS = {
    "backend",
    "build",
    "reference",
    "scenario",
    "study",
    "run",
    "sweep",
    "sample",
    "chain",
    "level",
    "law",
    "task",
    "stack",
}
# Explicit, visible exceptions to "distinct classes have distinct names": class name -> the
# modules that define it and why it is still there. An entry is a rename waiting to be done,
# not a permission; a stale entry (the duplicate gone) fails the test.
KNOWN_DUPLICATE_CLASSES: dict[str, tuple[tuple[str, ...], str]] = {}
# Explicit, visible exceptions to "private modules are not imported across packages":
# (importer, private module) -> what replaces it. A stale entry fails the test.
KNOWN_PRIVATE_IMPORTS: dict[tuple[str, str], str] = {}


# ----------------------------------------------------------------------------- the page
def _section(title: str) -> str:
    text = ARCHITECTURE.read_text(encoding="utf-8")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def _table_rows(text: str) -> Iterator[list[str]]:
    """The cells of every body row of the Markdown tables in ``text`` (header rows skipped)."""
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if not line.startswith("|") or re.fullmatch(r"\|(-+\|)+", line):
            continue
        if k + 1 < len(lines) and re.fullmatch(r"\|(-+\|)+", lines[k + 1]):
            continue  # a header
        yield [cell.strip() for cell in line.strip("|").split("|")]


def glossary_terms() -> list[str]:
    """Every term the glossary defines (a row's first cell; "a, b" defines two)."""
    terms = []
    for row in _table_rows(_section("Glossary")):
        name = re.sub(r"\s*\(.*?\)", "", row[0])  # "step (controller)" -> "step"
        terms += [t.strip() for t in name.split(",")]
    return terms


def test_the_glossary_defines_each_term_once() -> None:
    terms = glossary_terms()
    assert len(terms) >= 30, terms
    twice = sorted({t for t in terms if terms.count(t) > 1})
    assert not twice, f"terms defined twice: {twice}"
    missing = REQUIRED_TERMS - set(terms)
    assert not missing, f"terms the code uses that the glossary does not define: {missing}"


def test_the_glossary_names_code_that_exists() -> None:
    index = _short_names()
    names, paths = [], []
    for row in _table_rows(_section("Glossary")):
        for span in SPAN.findall(row[-1]):
            text = span.strip().split("(")[0].split("=")[0]
            if "/" in text:
                paths.append(text)
            elif "." in text:
                names.append(text)
    assert len(names) >= 40, names
    assert not [n for n in names if not resolve(n, index)], "glossary names that do not import"
    assert not [p for p in paths if not (ROOT / p).exists()], "glossary paths that do not exist"


# ----------------------------------------------------------------------------- backend
def _runtime_trees() -> Iterator[tuple[str, ast.Module]]:
    for module, path in MODULES.items():
        if module.split(".")[0] in RUNTIME:
            yield module, ast.parse(path.read_text(encoding="utf-8"))


def _names_backend(node: ast.expr) -> bool:
    name = node.id if isinstance(node, ast.Name) else getattr(node, "attr", "")
    return name == "backend" or name.endswith("_backend")


def backend_strings(tree: ast.Module) -> Iterator[tuple[int, str]]:
    """(line, value) of every string the module gives a backend: ``BACKENDS = (...)`` entries,
    ``backend="..."`` keywords, defaults of ``backend`` parameters, and the strings a
    ``backend`` is compared with (``==``, ``!=``, ``in``)."""

    def strings(node: ast.AST) -> Iterator[tuple[int, str]]:
        for sub in ast.walk(node):
            if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                yield sub.lineno, sub.value

    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if node.value is not None and any(getattr(t, "id", "") == "BACKENDS" for t in targets):
                yield from strings(node.value)
        elif isinstance(node, ast.keyword) and node.arg == "backend":
            if isinstance(node.value, ast.Constant):
                yield from strings(node.value)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args
            positional = args.posonlyargs + args.args
            pairs = list(
                zip(positional[len(positional) - len(args.defaults) :], args.defaults, strict=True)
            )
            pairs += [
                (a, d)
                for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)
                if d is not None
            ]
            for arg, default in pairs:
                if arg.arg == "backend" and isinstance(default, ast.Constant):
                    yield from strings(default)
        elif isinstance(node, ast.Compare) and _names_backend(node.left):
            for op, right in zip(node.ops, node.comparators, strict=True):
                if isinstance(op, (ast.Eq, ast.NotEq, ast.In, ast.NotIn)):
                    yield from strings(right)


def test_backend_means_compiled_or_numpy_only() -> None:
    found, wrong = 0, []
    for module, tree in _runtime_trees():
        for line, value in backend_strings(tree):
            found += 1
            if value not in BACKEND_VALUES:
                wrong.append(f"{module}:{line}: backend {value!r}")
    assert found >= 20, found  # the scan sees the code's backends
    assert not wrong, "a backend is 'compiled' or 'numpy':\n" + "\n".join(wrong)


def test_the_backend_scan_can_fail() -> None:
    tree = ast.parse(
        "BACKENDS = ('compiled', 'reference')\n"
        "def f(backend='fast'):\n"
        "    g(backend='numpy')\n"
        "    return self.backend == 'oracle'\n"
    )
    values = sorted(v for _, v in backend_strings(tree))
    assert values == ["compiled", "fast", "numpy", "oracle", "reference"]
    assert importlib.import_module("eelume.model").BACKENDS == BACKEND_VALUES


# ----------------------------------------------------------------------------- class names
def defined_classes() -> dict[str, list[str]]:
    """Public class name -> the runtime modules whose top level defines a class of that name."""
    out: dict[str, list[str]] = {}
    for module, tree in _runtime_trees():
        for node in tree.body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                out.setdefault(node.name, []).append(module)
    return out


def test_distinct_classes_have_distinct_names() -> None:
    classes = defined_classes()
    assert len(classes) > 100  # the scan sees the code base
    twice = {name: sorted(mods) for name, mods in classes.items() if len(mods) > 1}
    unexplained = {n: m for n, m in twice.items() if n not in KNOWN_DUPLICATE_CLASSES}
    assert not unexplained, f"one name, several classes: {unexplained}"
    stale = [
        name
        for name, (modules, _) in KNOWN_DUPLICATE_CLASSES.items()
        if twice.get(name) != sorted(modules)
    ]
    assert not stale, f"KNOWN_DUPLICATE_CLASSES entries that no longer hold: {stale}"


# ----------------------------------------------------------------------------- __all__
def _bound_names(tree: ast.Module) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return names


def _all_of(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        if any(getattr(t, "id", "") == "__all__" for t in targets):
            value = node.value  # type: ignore[union-attr]
            return [e.value for e in getattr(value, "elts", [])]
    return None


def curated_modules() -> list[str]:
    return sorted(
        m
        for m in MODULES
        if m in CURATED or any(m.startswith(p + ".") for p in CURATED if p != "eelume")
    )


def test_every_module_of_the_renamed_packages_curates_all() -> None:
    modules = curated_modules()
    assert "eelume.viz.viewer.scene" in modules and "tasks.base" in modules
    problems = []
    for module in modules:
        tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
        names = _all_of(tree)
        if names is None:
            problems.append(f"{module}: no __all__")
            continue
        if len(set(names)) != len(names):
            problems.append(f"{module}: __all__ lists a name twice")
        unbound = sorted(set(names) - _bound_names(tree))
        if unbound:
            problems.append(f"{module}: __all__ names {unbound}, which the module does not bind")
    assert not problems, "\n".join(problems)


# ----------------------------------------------------------------------------- layers
def layer_table() -> list[tuple[str, list[str]]]:
    """(layer, the modules its row names) of every row of the table under "## Layers"."""
    rows = []
    for row in _table_rows(_section("Layers")):
        if len(row) == 3:
            rows.append((row[0], [s.strip() for s in SPAN.findall(row[1])]))
    return rows


def test_the_layer_table_matches_the_architecture_test() -> None:
    names = [name for name, _ in LAYERS]
    rows = layer_table()
    assert {layer for layer, _ in rows} == set(names)
    wrong = [
        f"{module} is in layer {names[layer_of(module) or 0]!r}, the page says {layer!r}"
        for layer, modules in rows
        for module in modules
        if module in MODULES and layer_of(module) is not None and names[layer_of(module)] != layer
    ]
    unknown = [m for _, modules in rows for m in modules if m not in MODULES]
    assert not wrong, "\n".join(wrong)
    assert not unknown, f"the layer table names modules that do not exist: {unknown}"
    listed = {m for _, modules in rows for m in modules}
    prefixes = {p for _, group in LAYERS for p in group if p != "eelume"}
    assert not prefixes - listed, f"layers' packages the table leaves out: {prefixes - listed}"


# ----------------------------------------------------------------------------- private modules
def private_imports() -> dict[tuple[str, str], int]:
    """(importer, private module) -> line, for every import of a private module from outside
    the package that holds it (TYPE_CHECKING imports included: naming a type is depending)."""
    out = {}
    for importer, edges in GRAPH.items():
        for target, line in edges.items():
            last = target.rsplit(".", 1)[-1]
            if not last.startswith("_") or last.startswith("__"):
                continue
            package = target.rpartition(".")[0]
            if importer != package and not importer.startswith(package + "."):
                out[importer, target] = line
    return out


def test_private_modules_stay_inside_their_package() -> None:
    found = private_imports()
    unexplained = [
        f"{importer} (line {line}) imports {private}"
        for (importer, private), line in sorted(found.items())
        if (importer, private) not in KNOWN_PRIVATE_IMPORTS
    ]
    assert not unexplained, "private modules imported across packages:\n" + "\n".join(unexplained)
    stale = [key for key in KNOWN_PRIVATE_IMPORTS if key not in found]
    assert not stale, f"KNOWN_PRIVATE_IMPORTS entries that no longer hold: {stale}"
    index = _short_names()  # the public names that replace them exist
    assert all(resolve(name, index) for name in KNOWN_PRIVATE_IMPORTS.values())


def layer_picture() -> list[tuple[str, list[str]]]:
    """(layer, the modules its lines name) of the picture (the first fenced block under
    "## Layers"): a line that starts with a layer's name opens that layer; every path in it
    (``eelume/sim/``, ``eelume/errors.py``, ``tasks/``, ``eelume.urdf``) names a module."""
    block = _section("Layers").split("```")[1]
    names = [name for name, _ in LAYERS]
    rows: list[tuple[str, list[str]]] = []
    path = re.compile(r"(?<![\w.`/])((?:eelume|tasks|controllers)(?:/\w+)*(?:/|\.py)|eelume\.urdf)")
    for line in block.splitlines():
        head = line.split()[0] if line.strip() else ""
        if head in names:
            rows.append((head, []))
        for token in path.findall(line):
            module = token.removesuffix(".py").rstrip("/").replace("/", ".")
            rows[-1][1].append(module.removesuffix(".__init__"))
    return rows


def test_the_layer_picture_matches_the_architecture_test() -> None:
    names = [name for name, _ in LAYERS]
    rows = layer_picture()
    assert [layer for layer, _ in rows] == names[::-1]  # top first
    wrong = [
        f"{module}: the picture says {layer!r}"
        for layer, modules in rows
        for module in modules
        if module not in MODULES or names[layer_of(module) or 0] != layer
    ]
    assert not wrong, "\n".join(wrong)
    shown = {m for _, modules in rows for m in modules}
    prefixes = {p for _, group in LAYERS for p in group}
    assert not prefixes - shown, f"layers' modules the picture leaves out: {prefixes - shown}"
