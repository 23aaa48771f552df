"""No function of the runtime packages (eelume/, controllers/, tasks/) is longer than
:data:`MAX_LINES` lines without a reason in its docstring: a sentence that starts with
``Over 80 lines:`` (e.g. a C template written in file order, one graph whose parts only make
sense together)."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNTIME = ("eelume", "tasks", "controllers")
MAX_LINES = 80
REASON = "Over 80 lines:"
# Explicit, visible exceptions: (file, qualified name) -> why it still stands. An entry is a
# split waiting to be done, not a permission; a stale entry (the function split, or its reason
# written in its docstring) fails the test.
KNOWN_LONG: dict[tuple[str, str], str] = {}


def long_functions(tree: ast.Module) -> Iterator[tuple[str, int, bool]]:
    """(qualified name, lines, has a reason) of every function of ``tree`` over MAX_LINES."""

    def walk(node: ast.AST, prefix: str) -> Iterator[tuple[str, int, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    lines = (child.end_lineno or child.lineno) - child.lineno + 1
                    if lines > MAX_LINES:
                        yield name, lines, REASON in (ast.get_docstring(child) or "")
                yield from walk(child, name + ".")
            else:
                yield from walk(child, prefix)

    yield from walk(tree, "")


def _runtime_long_functions() -> dict[tuple[str, str], tuple[int, bool]]:
    found = {}
    for package in RUNTIME:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for name, lines, reasoned in long_functions(tree):
                found[(path.relative_to(ROOT).as_posix(), name)] = (lines, reasoned)
    return found


def test_no_long_function_without_a_reason() -> None:
    found = _runtime_long_functions()
    unreasoned = sorted(
        f"{file}: {name} ({lines} lines)"
        for (file, name), (lines, reasoned) in found.items()
        if not reasoned and (file, name) not in KNOWN_LONG
    )
    assert not unreasoned, (
        f"functions over {MAX_LINES} lines: split them, or say why in their docstring "
        f"({REASON!r} ...):\n" + "\n".join(unreasoned)
    )
    stale = sorted(
        f"{file}: {name}"
        for file, name in KNOWN_LONG
        if (file, name) not in found or found[(file, name)][1]
    )
    assert not stale, f"KNOWN_LONG entries that no longer hold: {stale}"


def test_the_finder_reports_a_long_function_and_its_reason() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    source = (
        f"class A:\n    def short(self):\n        pass\n\n    def long(self):\n{body}\n\n"
        f'def reasoned():\n    """{REASON} a template."""\n{body}\n'
    )
    source = source.replace("\n    x", "\n        x", MAX_LINES)  # the method's body
    found = list(long_functions(ast.parse(source)))
    assert found == [("A.long", MAX_LINES + 1, False), ("reasoned", MAX_LINES + 2, True)]
