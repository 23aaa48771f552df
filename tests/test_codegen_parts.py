"""Compiled parts (eelume.codegen.linked_part): a function compiled once, on its own, and linked
into every library whose graph calls it.

The claims: a graph calling a part gives the same numbers as the graph with the function in it
(bit for bit: the same operations in the same order behind a function call, and -O1 forms no
fused multiply-adds); a second library calling the part compiles only its own code; concurrent
builders of one library compile it once; without generated C the part is the function itself,
and a part that cannot be built falls back (logged) under "auto" and raises under "codegen";
the controller's own step and its sampled and continuous closed loops link one controller part.
"""

from __future__ import annotations

import logging
import threading

import casadi as ca
import numpy as np
import pytest

from eelume import codegen
from eelume.errors import CodegenError
from eelume.model.actuators import Allocator
from eelume.sim._fused import FusedLoop
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _inner() -> ca.Function:
    """A small nonlinear function of (x, p) with shared subexpressions."""
    x, p = ca.SX.sym("x", 4), ca.SX.sym("p", 2)
    y = ca.sin(x) * p[0] + ca.exp(-x * x) * p[1]
    return ca.Function("inner", [x, p], [ca.vertcat(y, ca.sum1(y) / (1 + ca.dot(x, x)))])


def _outer(f: ca.Function, name: str) -> ca.Function:
    """An MX graph calling ``f`` twice, the second time on the first call's output."""
    x, p = ca.MX.sym("x", 4), ca.MX.sym("p", 2)
    y = f(x, p)
    z = f(y[:4] * 0.5 + x, p)
    return ca.Function(name, [x, p], [z * 2.0 - y])


def _values(f: ca.Function, rng: np.random.Generator) -> list[np.ndarray]:
    return [
        np.asarray(f(x, p)).ravel()
        for x, p in ((rng.normal(size=4), rng.normal(size=2)) for _ in range(20))
    ]


def test_a_part_gives_the_same_numbers_and_compiles_once(private_cache):
    inner = _inner()
    inline = codegen.compile_functions([_outer(inner, "outer_inline")], "codegen").function
    part = codegen.linked_part(inner, what="inner")
    assert codegen.called_parts([_outer(part, "probe")]) == (part.name(),)
    runs = codegen.COUNTERS["compiler_runs"]
    linked = codegen.compile_functions([_outer(part, "outer_linked")], "codegen").function
    assert codegen.COUNTERS["compiler_runs"] == runs + 1  # the graph's own code only
    for a, b in zip(
        _values(inline, np.random.default_rng(3)),
        _values(linked, np.random.default_rng(3)),
        strict=True,
    ):
        assert np.array_equal(a, b)
    # the part's object file sits in the cache beside its library; a second part call of the
    # same function is a cache hit, no compiler run
    assert (private_cache / f"{part.name().rsplit('_inner', 1)[0]}.o").is_file()
    again = codegen.linked_part(inner, what="inner")
    assert again.name() == part.name() and codegen.COUNTERS["compiler_runs"] == runs + 1


def test_concurrent_builders_of_one_library_compile_it_once(private_cache):
    f = _inner()
    runs = codegen.COUNTERS["compiler_runs"]
    start = threading.Barrier(3)
    results: list[ca.Function] = []

    def build() -> None:
        start.wait()
        results.append(codegen.compile_functions([f], "codegen").function)

    threads = [threading.Thread(target=build) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert codegen.COUNTERS["compiler_runs"] == runs + 1
    assert len({g.name() for g in results}) == 1


def test_part_linker_without_generated_c_or_without_a_compiler(private_cache, monkeypatch, caplog):
    f = _inner()
    for build in ("function", "jit"):
        assert codegen.part_linker(build)(f, "inner") is f
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    with caplog.at_level(logging.WARNING, logger="eelume.codegen"):
        assert codegen.part_linker("auto")(f, "the inner part") is f
    assert "the inner part" in caplog.text and "compiled into the calling library" in caplog.text
    with pytest.raises(CodegenError, match="compiled part 'the inner part'"):
        codegen.part_linker("codegen")(f, "the inner part")


@pytest.mark.slow
def test_one_controller_step_compiled_for_its_own_call_and_both_loops(private_cache):
    """The controller's own compiled step (``command``), its sampled and its continuous closed
    loop all call one compiled part of the step: compiled once, in an empty cache; the
    continuous loop links the plant's acceleration of eq. (1), the sampled one the plant step."""
    codegen.clear_memo()  # no structure traced before this test: everything compiles here
    setup = build_setup(load_scenario())
    plant, ctl = setup.plant, setup.controller("sliding_mode")
    ctl.command(0.0, setup.q0, setup.v0)
    (step_object,) = private_cache.glob("*.o")  # the step's part, the only one so far
    allocator = Allocator(plant.actuator_limits, names=plant.actuator_names, saturation="scale")
    sampled, continuous = (
        FusedLoop(Simulator(plant, ctl, dt=1e-3, allocator=allocator, continuous=c, loop="fused"))
        for c in (False, True)
    )
    (step,) = (name for name in sampled.parts if name.endswith("_tpic_sliding_mode"))
    assert step.startswith(step_object.stem) and step in continuous.parts
    assert len(sampled.parts) == 3  # the controller step, the allocation, the plant step
    assert any(name.endswith("_zeta_dot") for name in continuous.parts)
    assert not any(name.endswith("_zeta_dot") for name in sampled.parts)
    objects = {o.stem for o in private_cache.glob("*.o")}
    assert {name[: len(step_object.stem)] for name in sampled.parts + continuous.parts} == objects


def _sized(n_terms: int) -> ca.Function:
    """An SX function of about 3 n_terms instructions."""
    x = ca.SX.sym("x", 3)
    y = x
    for k in range(n_terms):
        y = ca.sin(y) * (1.0 + 1e-3 * k)
    return ca.Function(f"sized_{n_terms}", [x], [y])


def test_big_functions_compile_at_og_and_small_ones_keep_o1():
    default = ("-O1", "-fstrict-aliasing", "-march=native", "-fPIC", "-shared")
    small, big = _sized(100), _sized(codegen.BIG_FUNCTION // 6 + 10)
    assert small.n_instructions() <= codegen.BIG_FUNCTION < big.n_instructions()
    assert codegen.level_for([small], default) == default
    assert codegen.level_for([small, big], default)[0] == "-Og"
    assert codegen.level_for([small, big], default)[1:] == default[1:]
    x = ca.MX.sym("x", 3)
    wrapper = ca.Function("wrapper", [x], [big(x) + 1])  # the big function called in MX
    assert codegen.level_for([wrapper], default)[0] == "-Og"
    fast = ("-O2", "-march=native", "-fPIC", "-shared")  # a chosen level is kept
    assert codegen.level_for([big], fast) == fast
