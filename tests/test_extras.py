"""The optional dependencies: ``pip install .`` is enough for ``eelume paper`` (every module of the
runtime packages but the meshcat viewer imports with the extras' modules absent), and a missing
extra is reported by :func:`eelume.extras.require_extra` as a MissingExtraError naming the module,
what needs it and the extra to install (absence simulated through ``sys.modules``)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from eelume.errors import EelumeError, MissingExtraError
from eelume.extras import EXTRAS, require_extra

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("extra", sorted(EXTRAS))
def test_a_missing_module_names_the_extra(monkeypatch: pytest.MonkeyPatch, extra: str) -> None:
    require_extra(extra, "the test")  # every module imported (and cached) before any is hidden
    for module in EXTRAS[extra]:
        with monkeypatch.context() as patch:
            patch.setitem(sys.modules, module, None)  # "import module" now fails
            with pytest.raises(MissingExtraError) as info:
                require_extra(extra, "the command under test")
        message = str(info.value)
        assert f"optional module '{module}'" in message
        assert "the command under test" in message
        assert f"pip install 'eelume-tpic[{extra}]'" in message
        assert isinstance(info.value, EelumeError) and isinstance(info.value, ImportError)
        with monkeypatch.context() as patch:
            patch.setitem(sys.modules, module, None)
            with pytest.raises(MissingExtraError, match=f"optional module '{module}'"):
                require_extra(extra, "x", (module,))
    require_extra(extra, "the test")  # nothing left broken


def test_installed_extras_pass() -> None:
    for extra in EXTRAS:
        require_extra(extra, "the test")  # the test extra installs every one


def test_a_module_outside_the_extra_is_a_programming_error() -> None:
    with pytest.raises(KeyError, match="numpy"):
        require_extra("sweep", "x", ("numpy",))
    with pytest.raises(KeyError):
        require_extra("no-such-extra", "x")


def test_the_viewer_says_which_extra_is_missing() -> None:
    """Importing eelume.viz.viewer without meshcat fails with the extra named (in a fresh
    interpreter, since the viewer is imported once per process)."""
    code = textwrap.dedent(
        """
        import sys
        sys.modules["meshcat"] = None
        from eelume.errors import MissingExtraError
        try:
            import eelume.viz.viewer
        except MissingExtraError as exc:
            print("MISSING:", exc)
        """
    )
    out = _run(code)
    assert "MISSING:" in out and "pip install 'eelume-tpic[viz]'" in out and "'meshcat'" in out


BLOCKER = """
import importlib, pkgutil, sys
BLOCK = set(sys.argv[1].split(","))
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r}")
        return None
sys.meta_path.insert(0, Blocker())
for name in [m for m in list(sys.modules) if m.split(".")[0] in BLOCK]:
    del sys.modules[name]
import eelume, tasks, controllers
for pkg in (eelume, tasks, controllers):
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        try:
            importlib.import_module(m.name)
        except Exception as exc:
            print("FAILED", m.name, type(exc).__name__, exc)
"""


def test_the_core_install_imports_everything_but_the_viewer() -> None:
    """With every module of every extra absent, all runtime modules import (``eelume paper`` and
    the study, the sweep spec, the CLI) except eelume.viz.viewer, which names its extra."""
    blocked = ",".join(m for modules in EXTRAS.values() for m in modules) + ",bokeh"
    out = subprocess.run(
        [sys.executable, "-c", BLOCKER, blocked],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
        timeout=300,
    ).stdout
    failed = [line for line in out.splitlines() if line.startswith("FAILED")]
    assert len(failed) == 1, failed
    assert failed[0].startswith("FAILED eelume.viz.viewer MissingExtraError"), failed
    assert "eelume-tpic[viz]" in failed[0]


def _run(code: str) -> str:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
        timeout=300,
    ).stdout


def test_eelume_sweep_and_the_results_reader_name_the_sweep_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``eelume sweep`` without Dask, and reading a sweep's results without pyarrow: the error
    names the extra, not a bare ModuleNotFoundError."""
    from eelume.cli import main
    from eelume.study.sweep import read_results

    with monkeypatch.context() as patch:
        patch.setitem(sys.modules, "dask", None)
        assert main(["sweep", str(ROOT / "eelume" / "sweeps" / "robustness.toml")]) != 0
    err = capsys.readouterr().err
    assert "eelume sweep needs the optional module 'dask'" in err
    assert "pip install 'eelume-tpic[sweep]'" in err
    with monkeypatch.context() as patch:
        patch.setitem(sys.modules, "pyarrow", None)
        with pytest.raises(MissingExtraError, match="'pyarrow'.*eelume-tpic\\[sweep\\]"):
            read_results(tmp_path)
