"""Long snakes: ``projectors="structured"`` (controllers._chain) is the SAME controller as the
literal chain (controllers._numpy, ``projectors="dense"``): tau and every diagnostic to 1e-8
(relative) on seeded states for the three laws at n = 8, 16, 32 joints; its level quantities
(Mbar_i, mu_ii + delta_ii, B_i, Bdot_i, sigma_min_i, cond(Jbar)) equal the ProjectorChain's;
dynamic consistency and strict priority of the levels' torques; the same Assumption-4 errors and
warnings (a flagged step is redone by the literal chain); clear errors for what it cannot take.

The scenes compile nothing (NumPy model terms, the task stack on CasADi's virtual machine).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from controllers import SingularityPolicy, SingularityWarning
from controllers.controller import STRUCTURED_MIN_NV
from controllers.projectors import ProjectorChain
from eelume.errors import ControllerError, SingularityError

# the benchmark scenes live with the harness in benchmarks/ (benchmarks/harness.py)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from harness import _states, snake_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

RTOL = 1e-8  # relative to the largest entry; both paths agree to ~1e-13 (rounding only)
SIZES = (8, 16, 32)
LAWS = ("impedance", "sliding", "sliding_mode")


@pytest.fixture(scope="module", params=SIZES)
def scene(request, tmp_path_factory):
    n = request.param
    plant, ref, q0 = snake_setup(
        n, tmp_path_factory.mktemp(f"snake{n}"), model_backend="numpy", build="function"
    )
    states = _states(plant.model, q0, 3, 11 + n, 10.0)
    return ref, states


def _pair(ref, law: str, backend: str = "numpy", **changes):
    """(the literal chain, the structured step on ``backend``) of the same configuration
    (the compiled one on CasADi's virtual machine: tests/test_compiled_long_snake.py)."""
    if law == "sliding_mode":  # the sliding-mode gain K_S on every level
        changes["gains"] = [
            {"K": g.K, "D": g.D, "lambda": 0.4, "K_S": np.full(len(g.K), 2.0)}
            for g in ref.law.gains
        ]
    dense = ref.replace(law=law, **changes)
    extra = {"backend": "compiled", "build": "function"} if backend == "compiled" else {}
    return dense, dense.replace(projectors="structured", **extra)


def _close(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))


def _assert_composite_equals_terms(vm, composite_model, seed: int) -> None:
    """``composite_model.composite_terms`` equals ``vm.terms`` on 3 seeded random states: M, C,
    D_L to 1e-12 (relative, _close) and g to 1e-13 of |M|."""
    import pinocchio as pin

    rng = np.random.default_rng(seed)
    for _ in range(3):
        q = pin.integrate(vm.model, vm.neutral(), 0.3 * rng.normal(size=vm.nv))
        v = rng.normal(size=vm.nv)
        T = vm.terms(q, v)
        M, C, D, g = composite_model.composite_terms(q, v)
        for want, got in ((T.M, M), (T.C, C), (T.D_L, D)):
            assert _close(want, got) < 1e-12
        assert np.abs(T.g - g).max() < 1e-13 * np.abs(T.M).max()


def assert_same_step(dense, fast, t, q, v) -> None:
    """tau and every diagnostic of the two controllers at (t, q, v) equal to RTOL (the same
    keys; tau_g on the scale of tau: g ~ 0 by neutral buoyancy, its difference is rounding)."""
    tau_d = dense.command(t, q, v)
    assert _close(tau_d, fast.command(t, q, v)) < RTOL
    dd, ds = dense.diagnostics(), fast.diagnostics()
    assert set(dd) == set(ds)
    for key in dd:
        if key == "tau_g":
            assert np.abs(dd[key] - ds[key]).max() < RTOL * np.abs(tau_d).max()
        else:
            assert _close(dd[key], ds[key]) < RTOL, key


def four_level_scene(tmp_path):
    """(the literal-chain controller, 3 seeded states) of a stack with two joint levels: EE
    position > EE orientation > joints 1-4 > joints 5-10 of a 10-joint snake (p = 10 higher
    rows: the free-flyer and joints 1-4 are I_B; two levels k < r with B_k)."""
    from tasks import JointTask, TaskStack

    plant, ref, q0 = snake_setup(10, tmp_path, model_backend="numpy", build="function")
    m = plant.model
    joints = [m.names[j] for j in range(2, m.njoints)]
    tasks = [
        *ref.stack.tasks[:2],
        JointTask(joints[:4], name="j1"),
        JointTask(joints[4:], name="j2"),
    ]
    stack = TaskStack(m, tasks, build="function")
    gains = [{"K": np.full(d, 10.0), "D": np.full(d, 5.0), "lambda": 0.4} for d in (3, 3, 4, 6)]
    refs = [*ref.references[:2], q0[7:11], q0[11:]]
    dense = ref.replace(stack=stack, gains=gains, references=refs)
    return dense, _states(m, q0, 3, 3, 10.0)


@pytest.mark.parametrize("law", LAWS)
def test_tau_and_diagnostics_equal_the_literal_chain(scene, law):
    ref, states = scene
    dense, fast = _pair(ref, law)
    assert (dense.projectors, fast.projectors) == ("dense", "structured")
    for t, q, v in states:
        assert_same_step(dense, fast, t, q, v)
    assert fast.fallbacks == 0


def test_feedforward_off_equals_the_literal_chain(scene):
    ref, states = scene
    dense, fast = _pair(ref, "sliding", feedforward="off")
    for t, q, v in states:
        assert _close(dense.command(t, q, v), fast.command(t, q, v)) < RTOL


def test_level_quantities_equal_the_projector_chain(scene):
    ref, states = scene
    _, fast = _pair(ref, "sliding")
    step = fast._step
    for t, q, v in states[:2]:
        fast.command(t, q, v)  # fixes the selector
        T, S = ref.model.terms(q, v), ref.stack.evaluate(q, v)
        chain = ProjectorChain(T.M, T.C, T.D_L, S.J, S.Jdot, v, policy=ref.policy)
        levels, sigma_min, cond = step._chain(T.M, T.C, T.D_L, list(S.J), list(S.Jdot), v)
        out = {key: [getattr(lv, key) for lv in levels] for key in ("Mbar", "h", "B", "Bdot")}
        out.update(sigma_min=sigma_min, cond=cond)
        for k in range(ref.r):
            h_kk = chain.mu_block(k, k) + chain.delta_block(k, k)
            assert _close(chain.Mbar_blocks[k], out["Mbar"][k]) < RTOL
            assert _close(h_kk, out["h"][k]) < RTOL
            if k:
                assert _close(chain.B[k], out["B"][k]) < RTOL
                assert _close(chain.Bdot[k], out["Bdot"][k]) < RTOL
        assert _close(chain.singular_values_min, out["sigma_min"]) < 1e-9
        assert abs(chain.cond - out["cond"]) / chain.cond < 1e-9


def test_dynamic_consistency_and_strict_priority(scene):
    """J_j M^-1 tau_level_i = 0 for every higher level j < i: a level's torque never
    accelerates the tasks above it (N_i^T of (11); Jbar_i M^-1 Jbar_j^T = 0)."""
    ref, states = scene
    _, fast = _pair(ref, "sliding_mode")
    for t, q, v in states:
        fast.command(t, q, v)
        diag = fast.diagnostics()
        T, S = ref.model.terms(q, v), ref.stack.evaluate(q, v)
        for i in range(1, ref.r):
            acc = np.linalg.solve(T.M, diag[f"tau_level_{i + 1}"])
            scale = np.linalg.norm(np.linalg.solve(T.M, diag[f"tau_level_{i + 1}"]))
            for j in range(i):
                assert np.linalg.norm(S.J[j] @ acc) <= 1e-10 * scale * np.linalg.norm(S.J[j])


@pytest.mark.parametrize("backend", ("numpy", "compiled"))
def test_assumption4_flags_are_decided_by_the_literal_chain(scene, backend):
    """On both backends' structured steps: the literal chain's error, warning and tau for a
    flagged step (counted in ``fallbacks``), nothing flagged with action="ignore"."""
    ref, states = scene
    t, q, v = states[0]
    strict = SingularityPolicy(min_singular_value=5.0)  # every state violates it
    dense, fast = _pair(ref, "sliding", backend, singularity=strict)
    with pytest.raises(SingularityError) as e_dense:
        dense.command(t, q, v)
    with pytest.raises(SingularityError) as e_fast:
        fast.command(t, q, v)
    assert str(e_fast.value) == str(e_dense.value) and fast.fallbacks == 1
    warn = SingularityPolicy(action="warn", min_singular_value=5.0)
    dense, fast = _pair(ref, "sliding", backend, singularity=warn)
    with pytest.warns(SingularityWarning):
        tau_d = dense.command(t, q, v)
    with pytest.warns(SingularityWarning):
        tau_s = fast.command(t, q, v)
    assert np.array_equal(tau_d, tau_s) and fast.fallbacks == 1
    assert fast.chain is not None and set(fast.diagnostics()) == set(dense.diagnostics())
    with warnings.catch_warnings():
        warnings.simplefilter("error", SingularityWarning)
        ignore = SingularityPolicy(action="ignore", min_singular_value=5.0)
        dense, fast = _pair(ref, "sliding", backend, singularity=ignore)
        assert _close(dense.command(t, q, v), fast.command(t, q, v)) < RTOL
        assert fast.fallbacks == 0


REMARK4_RTOL = 1e-10  # both chains agree to ~1e-13 (rounding only)


def assert_remark4_equals_the_literal_chain(ref, states, backend: str) -> None:
    """Remark 4 on the structured chain (``backend``'s evaluator): with a measured tau^_ext
    (seeded, ~10 N) removed from the non-compliant levels (a), for the default compliant set
    (the top level) and for the top and last levels, and feedforward "desired" and "actual"
    (b, the higher levels' actual motion in gamma_i), tau and every diagnostic (f_ext_hat_i
    among them) equal the literal chain's to REMARK4_RTOL (relative to the largest entry)."""
    from controllers import ExternalForceFeedback

    tau_ext = 10.0 * np.random.default_rng(41).normal(size=ref.nv)
    for compliant in (None, (ref.names[0], ref.names[-1])):
        fb = ExternalForceFeedback(lambda t, q, v: tau_ext, compliant=compliant)
        for feedforward in ("desired", "actual"):
            dense, fast = _pair(ref, "sliding", backend, force_feedback=fb, feedforward=feedforward)
            assert fast.projectors == "structured"
            for t, q, v in states:
                tau_d = dense.command(t, q, v)
                assert _close(tau_d, fast.command(t, q, v)) < REMARK4_RTOL
                dd, ds = dense.diagnostics(), fast.diagnostics()
                assert set(dd) == set(ds) and "f_ext_hat_1" in ds
                for key in dd:
                    scale = np.abs(tau_d).max() if key == "tau_g" else None
                    if scale is None:
                        assert _close(dd[key], ds[key]) < REMARK4_RTOL, key
                    else:  # g ~ 0 by neutral buoyancy: on the scale of tau
                        assert np.abs(dd[key] - ds[key]).max() < REMARK4_RTOL * scale
            assert fast.fallbacks == 0


def test_remark4_equals_the_literal_chain(scene):
    ref, states = scene
    assert_remark4_equals_the_literal_chain(ref, states, "numpy")


def test_clear_errors_and_auto(scene):
    ref, _ = scene
    with pytest.raises(ControllerError, match="projectors must be one of"):
        ref.replace(projectors="fast")
    with pytest.raises(ControllerError, match="whole_step=False"):
        ref.replace(projectors="structured", backend="compiled", whole_step=False)
    auto = ref.replace(projectors="auto")
    assert auto.projectors == ("structured" if ref.nv >= STRUCTURED_MIN_NV else "dense")


def test_the_selector_is_checked_on_every_step(scene):
    """After the first step fixes S, a last-level Jacobian that is not exactly S (a changed
    one, a stray non-zero entry) or a Jdot_r != 0 is refused (the per-step check)."""
    ref, states = scene
    _, fast = _pair(ref, "sliding")
    t, q, v = states[0]
    fast.command(t, q, v)
    step = fast._step
    S = step._S.copy()
    Z = np.zeros_like(S)
    step._selector(S, Z)  # the same selector passes
    scaled = S.copy()
    scaled[0, step._iJ[0]] = 0.5
    stray = S.copy()
    stray[-1, 0] = 1e-300
    for bad in (scaled, stray):
        with pytest.raises(ControllerError, match="changed"):
            step._selector(bad, Z)
    Zd = Z.copy()
    Zd[1, 2] = 1e-300
    with pytest.raises(ControllerError, match="Jdot != 0"):
        step._selector(S, Zd)


def test_four_levels_equal_the_literal_chain(tmp_path):
    """The 4-level stack (four_level_scene): tau and every diagnostic equal to the literal
    chain."""
    dense, states = four_level_scene(tmp_path)
    fast = dense.replace(projectors="structured")
    for t, q, v in states:
        assert_same_step(dense, fast, t, q, v)
    assert fast.fallbacks == 0


def test_last_level_must_be_a_joint_selector(tmp_path):
    from tasks import FrameOrientationRPYTask, FramePositionTask, TaskStack

    plant, ref, q0 = snake_setup(8, tmp_path, model_backend="numpy", build="function")
    stack = TaskStack(
        plant.model,
        [
            ref.stack.tasks[-1],  # the joints on top, the end effector below
            FramePositionTask("end_effector", name="ee_position"),
            FrameOrientationRPYTask("end_effector", name="ee_orientation"),
        ],
        build="function",
    )
    gains = [{"K": np.ones(m), "D": np.ones(m), "lambda": 0.4} for m in (8, 3, 3)]
    refs = [q0[7:], np.zeros(3), np.zeros(3)]
    with pytest.raises(ControllerError, match="not a JointTask"):
        ref.replace(stack=stack, gains=gains, references=refs, projectors="structured")


@pytest.mark.parametrize("n", SIZES)
def test_composite_terms_equal_the_model_terms(n, tmp_path):
    """eelume.model.composite: M, C, D_L, g in O(n^2) == VehicleModel.terms (NumPy backend),
    for the full plant (nonlinear drag on) and the controller model, on seeded states."""
    plant, ref, q0 = snake_setup(n, tmp_path, model_backend="numpy", build="function")
    for vm in (plant, ref.model):
        for _, q, v in _states(plant.model, q0, 3, 5 + n, 10.0):
            T = vm.terms(q, v)
            M, C, D, g = vm.composite_terms(q, v)
            scale = np.abs(T.M).max()  # g is ~0 (neutral buoyancy): compare on M's scale
            for want, got in ((T.M, M), (T.C, C), (T.D_L, D)):
                assert _close(want, got) < 1e-12
            assert np.abs(T.g - g).max() < 1e-13 * scale


@pytest.mark.parametrize("method", ("mapped", "unrolled"))
@pytest.mark.parametrize("n", (8, 16))
def test_compiled_composite_terms_equal_the_model_terms(n, method, tmp_path):
    """VehicleModel(backend="compiled").composite_terms (the per-joint recursion as one
    generated function, eelume.model.composite.CompiledCompositeTerms; here on CasADi's virtual
    machine, build="function") == VehicleModel.terms of the NumPy backend, for the plant
    (nonlinear drag on: not part of M, C, D_L, g) and the controller model (inertia_scale 1.1)."""
    from eelume.model.composite import CompiledCompositeTerms, MappedCompositeTerms

    plant, ref, q0 = snake_setup(n, tmp_path, model_backend="numpy", build="function")
    kind = MappedCompositeTerms if method == "mapped" else CompiledCompositeTerms
    for vm in (plant, ref.model):
        vc = vm.replace(backend="compiled", build="function")
        assert vc.composite_terms(q0, np.zeros(vm.nv))[0].shape == (vm.nv, vm.nv)
        assert vc._composite.method == "mapped"  # the default for a free-flyer + revolute chain
        vc._composite = kind(vc)
        assert vc._composite.method == method
        for _, q, v in _states(plant.model, q0, 3, 7 + n, 10.0):
            T = vm.terms(q, v)
            M, C, D, g = vc.composite_terms(q, v)
            scale = np.abs(T.M).max()
            for want, got in ((T.M, M), (T.C, C), (T.D_L, D)):
                assert _close(want, got) < 1e-12
            assert np.abs(T.g - g).max() < 1e-13 * scale
        # fresh arrays: a later call does not change what an earlier one returned
        _, q, v = _states(plant.model, q0, 1, 1, 10.0)[0]
        first = [x.copy() for x in vc.composite_terms(q, v)]
        again = vc.composite_terms(q, v)
        vc.composite_terms(q0, np.zeros(vm.nv))
        assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))


@pytest.mark.parametrize("method", ("mapped", "unrolled"))
def test_compiled_composite_terms_of_the_eelume_with_armature(method):
    """The Eelume (its own URDF, free-flyer + 8 joints) with a joint armature (Pinocchio's CRBA
    adds it to M; so does the compiled composite)."""
    from eelume.model.composite import CompiledCompositeTerms, MappedCompositeTerms
    from eelume.model.vehicle import VehicleModel

    vm = VehicleModel.eelume(backend="numpy")
    vm.model.armature[6:] = 0.05
    vc = vm.replace(backend="compiled", build="function")
    kind = MappedCompositeTerms if method == "mapped" else CompiledCompositeTerms
    vc._composite = kind(vc)
    _assert_composite_equals_terms(vm, vc, seed=5)


def test_mapped_composite_terms_say_what_they_cannot_take():
    """A chain that is not free-flyer + axis-aligned revolute joints: the unrolled recursion
    is chosen (compiled_composite_terms), and MappedCompositeTerms refuses it by name."""
    import pinocchio as pin

    from eelume.errors import ParameterError
    from eelume.model.composite import (
        CompiledCompositeTerms,
        MappedCompositeTerms,
        compiled_composite_terms,
        mapped_support,
    )
    from eelume.model.vehicle import VehicleModel

    m = pin.Model()
    ff = m.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    m.appendBodyToJoint(ff, pin.Inertia.Random(), pin.SE3.Identity())
    j = m.addJoint(ff, pin.JointModelPX(), pin.SE3.Random(), "slide")
    m.appendBodyToJoint(j, pin.Inertia.Random(), pin.SE3.Identity())
    vm = VehicleModel(m, backend="compiled", build="function")
    assert "not an axis-aligned revolute joint" in str(mapped_support(vm))
    with pytest.raises(ParameterError, match="'slide'"):
        MappedCompositeTerms(vm)
    ct = compiled_composite_terms(vm)
    assert type(ct) is CompiledCompositeTerms and ct.method == "unrolled"
    rng = np.random.default_rng(1)
    q = pin.integrate(m, pin.neutral(m), rng.normal(size=m.nv))
    v = rng.normal(size=m.nv)
    T = vm.replace(backend="numpy").terms(q, v)
    for want, got in zip((T.M, T.C, T.D_L), ct.terms(q, v)[:3], strict=True):
        assert _close(want, got) < 1e-12


@pytest.mark.parametrize("law", LAWS)
def test_structured_chain_with_compiled_composite_terms(tmp_path, law):
    """The fast path of benchmarks/long_snakes.py (projectors="structured", the controller
    model's composite terms compiled) == the literal chain with the NumPy model, every law."""
    plant, ref, q0 = snake_setup(8, tmp_path, model_backend="numpy", build="function")
    dense, _ = _pair(ref, law)
    fast = dense.replace(
        projectors="structured", model=ref.model.replace(backend="compiled", build="function")
    )
    for t, q, v in _states(plant.model, q0, 3, 2, 10.0):
        assert _close(dense.command(t, q, v), fast.command(t, q, v)) < RTOL
    assert fast.fallbacks == 0


def test_composite_terms_of_the_eelume():
    from eelume.model.vehicle import VehicleModel

    vm = VehicleModel.eelume(backend="numpy")
    _assert_composite_equals_terms(vm, vm, seed=3)


def test_benchmark_script_measures_plots_and_fits(tmp_path):
    """benchmarks/long_snakes.py: the smallest snake (6 joints) measured for real (both steps
    agree, nothing falls back), and the plot and the fitted slopes of a synthetic run."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "long_snakes.py"
    spec = importlib.util.spec_from_file_location("long_snakes", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    row = mod.measure_size(
        6,
        tmp_path / "snake6",
        calls=20,
        warmup=2,
        reference_model="numpy",
        structured_model="numpy",
    )
    assert row["structured_model"] == "numpy"
    assert row["dof"] == 12 and row["fallbacks"] == 0 and row["max_rel_diff"] < RTOL
    assert set(row["us"]) == {"compiled_structured", "structured", "reference"}
    assert row["ratio"] > 0 and row["ratio_structured"] > 0
    rows = []
    for n in (8, 16, 32, 64):
        us = {
            name: {"median": c * n**p, "p95": 2 * c * n**p, "min": 0.5 * c * n**p}
            for name, c, p in (
                ("compiled_structured", 0.5, 2.0),
                ("structured", 1.0, 2.0),
                ("reference", 3.0, 3.0),
            )
        }
        rows.append({"n_joints": n, "dof": n + 6, "us": us, "ratio": 3.0 * n})
    out = tmp_path / "long.png"
    mod.plot({"rows": rows}, out)
    assert out.stat().st_size > 1000
    assert mod.slope([8, 16, 32, 64], [r["us"]["compiled_structured"]["median"] for r in rows]) == (
        pytest.approx(2.0)
    )


def test_composite_terms_refuse_a_model_with_branches():
    import pinocchio as pin

    from eelume.errors import ParameterError
    from eelume.model.vehicle import VehicleModel

    vm = VehicleModel(pin.buildSampleModelHumanoid(), backend="numpy")  # legs, arms: branches
    with pytest.raises(ParameterError, match="has branches"):
        vm.composite_terms(vm.neutral(), np.zeros(vm.nv))
