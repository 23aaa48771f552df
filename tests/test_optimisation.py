"""The compiler flags of a sweep's runs (the sweep spec's ``optimisation`` key): "fast" reaches
the fused closed loop's and the Theorem 3 check's builds (and their memo keys, so a default
and a fast library never stand in for each other), the default keeps the spec hashes of the
committed sweeps, and bad values are refused with the key named. The flags are checked where
they are handed to the compiler (no -O2 compile in the suite: its numbers are rounding-level,
measured by benchmarks/sweep_rate.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from controllers.actuation import FAST_FLAGS
from eelume import codegen
from eelume.errors import ParameterError, ScenarioError
from eelume.study.sweep_spec import load_sweep_spec

SPEC = """format = "eelume-sweep/1"
kind = "sweep"
name = "flags"
laws = ["sliding"]
samples = 2
seed = 3
{extra}
[set]
"simulation.duration_s" = 0.2
[parameters."plant.drag_scale"]
distribution = "uniform"
low = 0.5
high = 2.0
"""


def _spec(tmp_path: Path, extra: str = "") -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.format(extra=extra), encoding="utf-8")
    return path


def test_default_keeps_the_hash_and_fast_changes_it(tmp_path: Path) -> None:
    plain = load_sweep_spec(_spec(tmp_path))
    default = load_sweep_spec(_spec(tmp_path, 'optimisation = "default"'))
    fast = load_sweep_spec(_spec(tmp_path, 'optimisation = "fast"'))
    assert plain.flags is None and default.flags is None and fast.flags == FAST_FLAGS
    assert plain.hash == default.hash  # the committed sweeps' hashes are unchanged
    assert fast.hash != plain.hash  # rounding differs: a fast sweep never resumes a default one


@pytest.mark.parametrize("value", ['"O2"', '"-O2"', "2", '""'])
def test_a_bad_optimisation_names_the_key(tmp_path: Path, value: str) -> None:
    with pytest.raises(ScenarioError, match="optimisation"):
        load_sweep_spec(_spec(tmp_path, f"optimisation = {value}"))


@pytest.mark.parametrize("bad", ["O2", ("-O2", "march=native"), (), ("-O2 -g",), (2,)])
def test_check_optimisation_refuses_what_is_not_flags(bad: object) -> None:
    with pytest.raises(ParameterError, match="Simulator optimisation"):
        codegen.check_optimisation(bad, "Simulator optimisation")  # type: ignore[arg-type]


def test_check_optimisation_takes_a_string_or_a_sequence() -> None:
    assert codegen.check_optimisation(None, "x") is None
    assert codegen.check_optimisation("-O2 -march=native", "x") == ("-O2", "-march=native")
    assert codegen.check_optimisation(["-O3"], "x") == ("-O3",)


def test_a_bad_simulator_optimisation_is_refused() -> None:
    from eelume.model.vehicle import VehicleModel
    from eelume.sim.simulator import Simulator

    with pytest.raises(ParameterError, match="Simulator optimisation"):
        Simulator(VehicleModel.eelume(backend="numpy"), None, optimisation="O2")


def test_fast_flags_reach_the_fused_loop_and_the_theorem3_builds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A "fast" sample hands FAST_FLAGS to the compiler for its fused loop and its Theorem 3
    rows, in builds of their own (memo keys with the flags); the two functions are then
    evaluated on CasADi's virtual machine (build "function"), so no -O2 compile runs here."""
    from eelume.sim import _fused
    from eelume.sim import simulator as simulator_module
    from eelume.study import sweep

    monkeypatch.setattr(simulator_module, "FUSE_MIN_STEPS", 100)  # this short run fused too
    monkeypatch.setenv("EELUME_TPIC_STRUCTURE_INDEX", "off")  # every build traced and seen
    seen: list[tuple[str, tuple[str, ...] | None]] = []

    def spy(module):
        real = module.compile_functions

        def compile_functions(functions, build="auto", flags=codegen.DEFAULT_FLAGS, *, what=""):
            seen.append((what, flags))
            return real(functions, "function", flags, what=what)

        monkeypatch.setattr(module, "compile_functions", compile_functions)

    spy(_fused)
    spy(codegen)  # theorem3 imports compile_functions from eelume.codegen when it builds
    codegen.clear_memo()
    try:
        fast = load_sweep_spec(_spec(tmp_path, 'optimisation = "fast"'))
        row = sweep.run_sample(fast, 0, "sliding")
    finally:
        codegen.clear_memo()  # no virtual-machine function stays for the next test
    assert row["status"] == "ok", row["error"]
    wanted = codegen.default_flags(None, FAST_FLAGS)
    assert ("fused closed loop", wanted) in seen
    assert ("theorem3", wanted) in seen
