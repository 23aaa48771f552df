"""Packaging as the ecosystem expects: the version comes from the installed metadata, the typed
packages carry py.typed, and every third-party module the code imports is declared in
pyproject.toml (runtime packages against ``dependencies``; tests, benchmarks and notebooks
against ``dependencies`` + the ``test`` extra)."""

from __future__ import annotations

import ast
import importlib.metadata as metadata
import json
import re
import runpy
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import eelume

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
RUNTIME_PACKAGES = ("eelume", "tasks", "controllers")
FIRST_PARTY = {*RUNTIME_PACKAGES, "urdf"}
TYPED_PACKAGES = RUNTIME_PACKAGES

# Import name -> the distribution(s) that provide it (any one declared is enough). Import names
# and distribution names differ often enough that this is written out; a third-party import
# missing here fails test_runtime_imports_are_declared with the name to add.
MODULE_TO_DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "scipy": ("scipy",),
    "casadi": ("casadi",),
    "pinocchio": ("pin",),
    "example_robot_data": ("example-robot-data-loaders",),
    "yourdfpy": ("yourdfpy",),
    "meshcat": ("meshcat",),
    "zmq": ("pyzmq",),
    "umsgpack": ("u-msgpack-python",),
    "matplotlib": ("matplotlib",),
    "IPython": ("ipython",),
    "PIL": ("pillow",),
    "tomli": ("tomli",),
    "dask": ("dask",),
    "distributed": ("distributed",),
    "pyarrow": ("pyarrow",),
    "xacro": ("xacro",),
    "h5py": ("h5py",),
    "rich": ("rich",),
    "yaml": ("pyyaml",),
    "pandas": ("pandas",),
    "zarr": ("zarr",),
    "numcodecs": ("numcodecs",),
    "pcodec": ("pcodec",),
    "xarray": ("xarray",),
    # tests, benchmarks, notebooks
    "pytest": ("pytest",),
    "hypothesis": ("hypothesis",),
    "nbclient": ("nbclient",),
    "nbformat": ("nbformat",),
    "psutil": ("psutil",),
}

# Imported modules that come with a declared distribution under a name that depends on its
# version (declaring either name would install a second copy): module -> declared distribution.
# Pinocchio's wheels require coal as "coal-library" (pin 3) or "coal" (pin 4).
PROVIDED_BY_DEPENDENCY: dict[str, str] = {"coal": "pin"}

# Modules imported only by benchmark workers that run in their OWN virtual environment (made by
# benchmarks/peers/setup_venvs.sh, never the project's): module -> (the files allowed to import
# it, the distribution setup_venvs.sh installs). Not project dependencies: PlaCo pins its own
# Pinocchio (pin==3.8.0), which cannot live beside this project's pin.
SEPARATE_ENVIRONMENT: dict[str, tuple[tuple[str, ...], str]] = {
    "placo": (("benchmarks/peers/worker_placo.py",), "placo"),
}

# The packages of the user's design card: they stay declared whatever the code imports today
# (meshcat as the viewer's optional extra).
DESIGN_CARD = ("pin", "example-robot-data", "yourdfpy", "numpy", "casadi", "meshcat")

# The extras that runtime code may import from (each import site checks it, eelume.extras).
RUNTIME_EXTRAS = ("sweep", "viz", "zarr")


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(requirement: str) -> str:
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    assert match, f"unparsable requirement {requirement!r}"
    return normalize(match.group(1))


def declared(*extras: str) -> set[str]:
    """The distributions of the dependencies and of ``extras`` (an extra that includes others,
    ``eelume-tpic[a,b]``, brings theirs)."""
    project = PYPROJECT["project"]
    names = {requirement_name(r) for r in project["dependencies"]}
    for extra in extras:
        for requirement in project["optional-dependencies"][extra]:
            if requirement_name(requirement) == "eelume-tpic":
                included = re.findall(r"\[([^\]]*)\]", requirement)[0].split(",")
                names |= declared(*(e.strip() for e in included))
            else:
                names.add(requirement_name(requirement))
    return names


# ----------------------------------------------------------------------------- imports
def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node of ``tree`` except those inside ``if TYPE_CHECKING:`` (imports for the type
    checker only, which never run)."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and (
            (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
            or (isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING")
        ):
            for other in node.orelse:
                yield other
                yield from _runtime_nodes(other)
            continue
        yield node
        yield from _runtime_nodes(node)


def imported_modules(source: str, filename: str) -> Iterator[tuple[str, int]]:
    """(top-level module, line) of every absolute import in ``source`` (anywhere in the file but
    under ``if TYPE_CHECKING:``), and of ``pytest.importorskip("name")``."""
    for node in _runtime_nodes(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0], node.lineno
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "importorskip"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.args[0].value.split(".")[0], node.lineno


def python_sources(directories: Iterable[str]) -> Iterator[tuple[str, str]]:
    """(display name, source) of every .py file and every notebook code cell."""
    for directory in directories:
        for path in sorted((ROOT / directory).rglob("*.py")):
            yield str(path.relative_to(ROOT)), path.read_text(encoding="utf-8")
        for path in sorted((ROOT / directory).rglob("*.ipynb")):
            cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
            for k, cell in enumerate(cells):
                if cell["cell_type"] == "code":
                    yield f"{path.relative_to(ROOT)}[cell {k}]", "".join(cell["source"])


def local_modules(directories: Iterable[str]) -> set[str]:
    """Modules importable by their bare name from these directories (tests/support.py, ...) and
    their subfolders (scripts that put their own folder on sys.path: benchmarks/peers/)."""
    return {p.stem for d in directories for p in (ROOT / d).rglob("*.py")}


def undeclared(directories: Iterable[str], allowed: set[str]) -> list[str]:
    """Third-party imports of the sources in ``directories`` not covered by ``allowed``."""
    directories = list(directories)
    local = FIRST_PARTY | local_modules(directories)
    problems = []
    for name, source in python_sources(directories):
        for module, line in imported_modules(source, name):
            if module in sys.stdlib_module_names or module in local or module == "__future__":
                continue
            if module in SEPARATE_ENVIRONMENT and name in SEPARATE_ENVIRONMENT[module][0]:
                continue
            if module in PROVIDED_BY_DEPENDENCY:
                if normalize(PROVIDED_BY_DEPENDENCY[module]) not in allowed:
                    problems.append(
                        f"{name}:{line}: imports {module!r}; declare "
                        f"{PROVIDED_BY_DEPENDENCY[module]}"
                    )
            elif module not in MODULE_TO_DISTRIBUTIONS:
                problems.append(
                    f"{name}:{line}: imports {module!r}, unknown to MODULE_TO_DISTRIBUTIONS "
                    "(add its distribution there and to pyproject.toml)"
                )
            elif not {normalize(d) for d in MODULE_TO_DISTRIBUTIONS[module]} & allowed:
                wanted = " or ".join(MODULE_TO_DISTRIBUTIONS[module])
                problems.append(f"{name}:{line}: imports {module!r}; declare {wanted}")
    return problems


def test_imports_are_parsed() -> None:
    source = "import a.b\nfrom c.d import e\nfrom . import f\ndef g():\n    import h\n"
    source += "x = pytest.importorskip('i.j')\n"
    source += "if TYPE_CHECKING:\n    import k\nelse:\n    import m\n"
    source += "if typing.TYPE_CHECKING:\n    from n import o\n"
    assert [m for m, _ in imported_modules(source, "<test>")] == ["a", "c", "h", "i", "m"]


def test_runtime_imports_are_declared() -> None:
    """The runtime packages import only dependencies and the modules of the runtime extras
    (which a core install lacks: tests/test_extras.py checks that only the viewer needs them)."""
    problems = undeclared(RUNTIME_PACKAGES, declared(*RUNTIME_EXTRAS))
    assert not problems, "\n".join(problems)


def test_extras_modules_match_pyproject() -> None:
    """eelume.extras.EXTRAS (what require_extra checks) names, per extra, modules whose
    distributions that extra declares, and no runtime dependency."""
    from eelume.extras import EXTRAS

    assert set(EXTRAS) == set(RUNTIME_EXTRAS)
    for extra, modules in EXTRAS.items():
        in_extra = declared(extra) - declared()
        for module in modules:
            dists = {normalize(d) for d in MODULE_TO_DISTRIBUTIONS[module]}
            assert dists & in_extra, (extra, module, sorted(in_extra))


def test_test_imports_are_declared() -> None:
    problems = undeclared(["tests", "benchmarks", "notebooks", "examples"], declared("test"))
    assert not problems, "\n".join(problems)


def test_separate_environment_modules_are_installed_by_the_venv_script() -> None:
    """Each module of SEPARATE_ENVIRONMENT is installed by setup_venvs.sh (its venv exists for
    it) and is not also a dependency of the project's own environment."""
    script = (ROOT / "benchmarks" / "peers" / "setup_venvs.sh").read_text(encoding="utf-8")
    for module, (files, dist) in SEPARATE_ENVIRONMENT.items():
        assert re.search(rf"pip install[^\n]*\b{re.escape(dist)}\b", script), (module, dist)
        assert normalize(dist) not in declared("test", "dev"), dist
        for f in files:
            assert (ROOT / f).is_file(), f


def test_mapping_names_the_installed_provider() -> None:
    """Each mapped distribution, where installed, really ships the module (catches a wrong
    entry such as ``msgpack`` for ``umsgpack``)."""
    wrong = []
    for module, distributions in MODULE_TO_DISTRIBUTIONS.items():
        installed = {}
        for dist in distributions:
            try:
                installed[dist] = top_level_names(metadata.distribution(dist))
            except metadata.PackageNotFoundError:
                continue
        if installed and not any(module in names for names in installed.values()):
            wrong.append(f"{module}: {installed}")
    assert not wrong, "mapped distributions do not ship the module:\n" + "\n".join(wrong)


def test_modules_provided_by_a_dependency() -> None:
    """The declared distribution of PROVIDED_BY_DEPENDENCY requires one that ships the module."""
    for module, parent in PROVIDED_BY_DEPENDENCY.items():
        assert normalize(parent) in declared(), parent
        try:
            requires = metadata.requires(parent) or []
        except metadata.PackageNotFoundError:
            pytest.skip(f"{parent} not installed")
        providers = []
        for requirement in requires:
            if "extra ==" in requirement:
                continue
            try:
                dist = metadata.distribution(requirement_name(requirement))
            except metadata.PackageNotFoundError:
                continue
            if module in top_level_names(dist):
                providers.append(dist.metadata["Name"])
        assert providers, f"no requirement of {parent} ships {module!r}: {requires}"


def top_level_names(dist: metadata.Distribution) -> set[str]:
    """Top-level importable names among a distribution's files (also below a nested
    site-packages, as in cmeel's wheels for Pinocchio)."""
    names = set()
    for file in dist.files or []:
        parts = file.parts
        if "site-packages" in parts:
            parts = parts[parts.index("site-packages") + 1 :]
        if parts and not parts[0].startswith(".."):
            names.add(parts[0].removesuffix(".py"))
    return names


def test_design_card_packages_kept() -> None:
    runtime = declared(*RUNTIME_EXTRAS)
    missing = [d for d in DESIGN_CARD if normalize(d) not in runtime]
    assert not missing, f"design-card packages missing from dependencies: {missing}"
    assert "pytest" in declared("test") - declared()


def test_extras() -> None:
    """``[test]`` is everything (README's test command runs the whole suite): the test tools
    and every other extra but ``dev``; ``[dev]`` adds to ``[test]``."""
    extras = PYPROJECT["project"]["optional-dependencies"]
    test = {requirement_name(r) for r in extras["test"]}
    assert {"pytest", "hypothesis", "ruff", "mypy", "nbclient", "ipykernel"} <= test
    (self_ref,) = [r for r in extras["test"] if requirement_name(r) == "eelume-tpic"]
    included = set(re.findall(r"\[([^\]]*)\]", self_ref)[0].split(","))
    assert included == set(extras) - {"test", "dev"}, included
    assert {"sweep", "viz", "docs"} <= set(extras)
    assert {"dask", "distributed", "pyarrow", "bokeh"} <= declared("sweep") - declared()
    assert "meshcat" in declared("viz") - declared()
    dev = extras["dev"]
    assert any(requirement_name(r) == "eelume-tpic" and "[test]" in r for r in dev), dev


# ----------------------------------------------------------------------------- metadata
def test_py_typed_markers_shipped() -> None:
    package_data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for package in TYPED_PACKAGES:
        assert (ROOT / package / "py.typed").is_file(), package
        assert "py.typed" in package_data.get(package, []), package


def test_version_from_installed_metadata() -> None:
    try:
        installed = metadata.version("eelume-tpic")
    except metadata.PackageNotFoundError:
        assert eelume.__version__ == "0+unknown"
        return
    assert eelume.__version__ == installed
    # the installed metadata is that of this tree (a stale install would report another number)
    assert installed == PYPROJECT["project"]["version"], "reinstall: pip install -e ."


def test_version_fallback_outside_an_install(monkeypatch: pytest.MonkeyPatch) -> None:
    def not_installed(name: str) -> str:
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", not_installed)
    namespace = runpy.run_path(str(ROOT / "eelume" / "__init__.py"))
    assert namespace["__version__"] == "0+unknown"


# ----------------------------------------------------------------------------- cited documents
CITING = [
    "eelume",
    "tasks",
    "controllers",
    "urdf",
    "tests",
    "notebooks",
    "benchmarks",
    "docs",
    "examples",
]
OUTSIDE = re.compile(r"\b(?:shared/)?(?:CONTROL|MODEL|ARCHITECTURE)\.md\b|\bpaper\.txt\b")
DOC_PATH = re.compile(r"\bdocs/[\w./-]*\w")
MD_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def citing_files() -> Iterator[Path]:
    yield ROOT / "README.md"
    for directory in CITING:
        for path in sorted((ROOT / directory).rglob("*")):
            if path.suffix in {".py", ".md", ".ipynb", ".toml", ".urdf"} and path.is_file():
                yield path


def test_cited_documents_are_in_the_repo() -> None:
    """Docstrings, comments, notebooks and docs cite documents of the repo (docs/), never files
    outside it (the shared notes the project started from), and every cited docs/ path and
    relative Markdown link exists."""
    problems = []
    for path in citing_files():
        if path == Path(__file__).resolve():
            continue
        text = path.read_text(encoding="utf-8")
        where = path.relative_to(ROOT)
        problems += [
            f"{where}: cites {m.group(0)!r} (outside the repo)" for m in OUTSIDE.finditer(text)
        ]
        for match in DOC_PATH.finditer(text):
            cited = match.group(0).rstrip(".")
            if not (ROOT / cited).exists() and not any(ch in cited for ch in "*<{"):
                problems.append(f"{where}: cites {cited}, which does not exist")
        if path.suffix == ".md":
            for link in MD_LINK.findall(text):
                if "://" in link or link.startswith("mailto:"):
                    continue
                if not (path.parent / link).exists():
                    problems.append(f"{where}: links to {link}, which does not exist")
    assert not problems, "\n".join(problems)
