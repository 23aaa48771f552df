"""The documentation says what the code is: every dotted name in backticks in README.md and
docs/*.md imports (or is an attribute that exists), README's and docs/extending.md's Python
blocks run as written, and every command in README.md, docs/*.md and docs/results/**/README.md
is known to tests/doc_commands.py, which runs it on a short variant or says why it is long.
"""

from __future__ import annotations

import importlib
import inspect
import json
import os
import pkgutil
import re
import shlex
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from doc_commands import COMMANDS, Help, Long, Run

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RESULT_READMES = sorted((ROOT / "docs" / "results").rglob("README.md"))
FIRST_PARTY = ("eelume", "tasks", "controllers")
# Names of other libraries the pages cite, by the name the pages use.
ALIASES = {"pin": "pinocchio"}
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
SPAN = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")
DOTTED = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+")
NOT_A_NAME = re.compile(
    r"\.(md|py|toml|png|svg|json|npz|h5|urdf|txt|parquet|ipynb|cff|html|sh|so|a|c|h|xml|typed)$"
)


def _prose(path: Path) -> str:
    """The page without its fenced blocks."""
    return FENCE.sub("", path.read_text(encoding="utf-8"))


def dotted_names() -> Iterator[tuple[str, str]]:
    """(page, name) of every span that is a dotted name (a call's arguments dropped)."""
    for page in PAGES:
        for span in SPAN.findall(_prose(page)):
            text = span.strip().split("(")[0]
            if DOTTED.fullmatch(text) and not NOT_A_NAME.search(text):
                yield str(page.relative_to(ROOT)), text


def _short_names() -> dict[str, list[object]]:
    """Every public module of the first-party packages and every public attribute of them, by
    its last name: what a page may cite without its package (``ProjectorChain.N``)."""
    index: dict[str, list[object]] = {}
    for top in FIRST_PARTY:
        package = importlib.import_module(top)
        modules = [package]
        for info in pkgutil.walk_packages(package.__path__, f"{top}."):
            if info.name.rsplit(".", 1)[-1].startswith("__"):
                continue
            modules.append(importlib.import_module(info.name))
        for module in modules:
            index.setdefault(module.__name__.rsplit(".", 1)[-1], []).append(module)
            for attr, value in vars(module).items():
                if not attr.startswith("__") and isinstance(value, type):
                    index.setdefault(attr, []).append(value)
    return index


def _instance_attribute(cls: type, name: str) -> bool:
    """``name`` is assigned to ``self`` in the source of ``cls`` or a base (an attribute every
    instance has), or declared in a class body's annotations (a dataclass field)."""
    for base in cls.__mro__:
        if name in getattr(base, "__annotations__", {}):
            return True
        try:
            source = inspect.getsource(base)
        except (OSError, TypeError):
            continue
        if re.search(rf"\bself\.{re.escape(name)}\s*(:[^=]*)?=[^=]", source):
            return True
    return False


def _attribute_chain(obj: object, parts: list[str]) -> bool:
    for k, part in enumerate(parts):
        if hasattr(obj, part):
            obj = getattr(obj, part)
        elif isinstance(obj, type) and _instance_attribute(obj, part):
            return k == len(parts) - 1  # its type is not known from the class alone
        else:
            return False
    return True


def resolve(name: str, index: dict[str, list[object]]) -> bool:
    """True if ``name`` is a module, or an attribute path from one or from a short name."""
    parts = name.split(".")
    head = ALIASES.get(parts[0], parts[0])
    for k in range(len(parts), 0, -1):  # the longest importable module prefix
        module_name = ".".join([head, *parts[1:k]])
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        return _attribute_chain(module, parts[k:])
    return any(_attribute_chain(obj, parts[1:]) for obj in index.get(parts[0], []))


def test_dotted_names_in_backticks_resolve() -> None:
    index = _short_names()
    names = sorted(set(dotted_names()))
    assert len(names) > 100  # the pages cite the code throughout
    missing = [f"{page}: `{name}`" for page, name in names if not resolve(name, index)]
    assert not missing, "names that do not import:\n" + "\n".join(missing)


def test_the_resolver_can_fail() -> None:
    index = _short_names()
    assert resolve("eelume.sim.simulator.Simulator", index)
    assert resolve("ProjectorChain.Gamma", index)
    assert not resolve("eelume.sim.simulator.NoSuchThing", index)
    assert not resolve("ProjectorChain.no_such_attribute", index)
    assert not resolve("no_such_module.thing", index)


# ----------------------------------------------------------------------------- snippets
def python_blocks(path: Path) -> list[str]:
    return [
        body for lang, body in FENCE.findall(path.read_text(encoding="utf-8")) if lang == "python"
    ]


def _run_python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=1200
    )


@pytest.mark.slow
@pytest.mark.parametrize("page", ["README.md", "docs/extending.md"])
def test_python_blocks_run_as_written(page: str, tmp_path: Path) -> None:
    """Each block runs alone, in a fresh interpreter, from an empty directory."""
    blocks = python_blocks(ROOT / page)
    assert blocks, page
    for k, code in enumerate(blocks):
        run = _run_python(code, tmp_path)
        assert run.returncode == 0, f"{page}, python block {k + 1}:\n{run.stderr[-3000:]}"


# ----------------------------------------------------------------------------- commands
COMMAND_START = re.compile(r"^(eelume(\s|$)|python3? |pytest|pip |sphinx-build |bash |sh |dask )")


def documented_commands() -> Iterator[tuple[str, str]]:
    """(page, command) of every shell line of a ``bash`` block and every span that starts with a
    command, in README.md, docs/*.md and docs/results/**/README.md."""
    for page in [*PAGES, *RESULT_READMES]:
        where = str(page.relative_to(ROOT))
        for lang, body in FENCE.findall(page.read_text(encoding="utf-8")):
            if lang in ("bash", "sh", "shell", "console"):
                for line in body.splitlines():
                    line = line.split("  #")[0].strip()
                    if line:
                        yield where, line
        for span in SPAN.findall(_prose(page)):
            if COMMAND_START.match(span.strip()):
                yield where, span.strip()


def test_every_documented_command_is_known() -> None:
    """A command added to a page needs its entry in tests/doc_commands.py (a short variant that
    runs, its synopsis checked against ``--help``, or the reason it is long)."""
    found = sorted({command for _, command in documented_commands()})
    unknown = [c for c in found if c not in COMMANDS]
    assert not unknown, "commands without an entry in tests/doc_commands.py:\n" + "\n".join(unknown)
    stale = sorted(set(COMMANDS) - set(found))
    assert not stale, "entries of tests/doc_commands.py no page shows:\n" + "\n".join(stale)
    for command, how in COMMANDS.items():
        if isinstance(how, Long):
            assert len(how.reason) > 20, command


def _argv(command: str, tmp: Path) -> list[str]:
    return [a.replace("TMP", str(tmp)) for a in shlex.split(command)]


def _eelume(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "eelume.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )


def _run(command: str, tmp: Path) -> subprocess.CompletedProcess:
    argv = _argv(command, tmp)
    if argv[0] == "eelume":
        return _eelume(argv[1:], tmp)
    if argv[0] in ("python", "python3"):
        argv[0] = sys.executable
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)


OPTION = re.compile(r"(?<![\w-])(--[a-z][\w-]*|-[a-zA-Z])\b")


@pytest.mark.slow
@pytest.mark.parametrize(
    "command", sorted(c for c, h in COMMANDS.items() if not isinstance(h, Long))
)
def test_documented_command_runs(command: str, tmp_path: Path) -> None:
    """A command runs as its short variant says (exit 0), in a temporary output directory; a
    synopsis's ``--help`` exits 0 and lists every option the synopsis shows."""
    how = COMMANDS[command]
    if isinstance(how, Help):
        run = _run(how.help, tmp_path)
        assert run.returncode == 0, run.stderr[-3000:]
        for option in OPTION.findall(command.split(" ", 2)[-1] if " " in command else ""):
            assert option in run.stdout, f"{command}: {option} is not in `{how.help}`"
        return
    assert isinstance(how, Run)
    for step in how.steps:
        run = _run(step, tmp_path)
        assert run.returncode == how.returncode, (
            f"{step}:\n{run.stdout[-2000:]}\n{run.stderr[-3000:]}"
        )


# ----------------------------------------------------------------------------- cited paths
REPO_PATH = re.compile(
    r"(?<![\w/.~-])(?:eelume|tasks|controllers|urdf|benchmarks|examples|notebooks|tests)/[\w./*-]*\w"
)


def cited_paths() -> Iterator[tuple[str, str]]:
    """(file, path) of every repository path the pages and the notebooks cite (README.md and
    docs/ are also checked for docs/ paths by tests/test_packaging.py)."""
    sources = [*PAGES, *RESULT_READMES, *sorted((ROOT / "notebooks").glob("*.ipynb"))]
    for source in sources:
        text = source.read_text(encoding="utf-8")
        if source.suffix == ".ipynb":
            cells = json.loads(text)["cells"]
            text = "\n".join("".join(cell["source"]) for cell in cells)
        for match in REPO_PATH.finditer(text):
            path = match.group(0).rstrip(".")
            if not re.search(r"\b[A-Z]{3,}\b", path):  # not a placeholder (runs/NAME.json)
                yield str(source.relative_to(ROOT)), path


def test_cited_repository_paths_exist() -> None:
    cited = sorted(set(cited_paths()))
    assert any(p == "eelume/study/scenarios/paper.toml" for _, p in cited)
    missing = [
        f"{where}: {path}"
        for where, path in cited
        if not (list(ROOT.glob(path)) if "*" in path else (ROOT / path).exists())
    ]
    assert not missing, "cited paths that do not exist:\n" + "\n".join(missing)
