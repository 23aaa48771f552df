"""The per-body terms written once (eelume.model._compiled.body_terms) and the composite terms
that map them (eelume.model.composite.MappedCompositeTerms, in the free-flyer root's frame):

* on an Eelume whose link frames are offset and rotated from their joints (the links' added
  mass, damping and centres of buoyancy folded into the joint frames, joint_bodies), on the
  Eelume as it is (gravity and buoyancy one vertical load per joint) and on a dry Eelume with
  a tilted gravity (two load directions; a model with hydrodynamics takes its vertical gravity
  from the fluid), the mapped composite terms and the symbolic dynamics both equal the NumPy
  oracle (M, C, D_L to 1e-12 relative, g to 1e-12 of |M|; SymbolicDynamics to 1e-10, as
  tests/test_model_backends.py);
* the two paths call the ONE body_terms: a perturbed body_terms moves both away from the oracle
  and they still agree with each other (so the oracle tests above can fail, and neither path
  has a private copy of the formulas).

Built on CasADi's virtual machine (build="function"): nothing is compiled.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from eelume.model._compiled import SymbolicDynamics
from eelume.model.vehicle import VehicleModel


def _close(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))


def _states(vm: VehicleModel, seed: int, count: int = 3):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = pin.integrate(vm.model, vm.neutral(), rng.uniform(-1.0, 1.0, vm.nv))
        yield q, rng.uniform(-1.0, 1.0, vm.nv)


def _errors(vm: VehicleModel, seed: int) -> tuple[float, float]:
    """(largest error of the mapped composite terms, of SymbolicDynamics' M, C, D_L, g) against
    the NumPy oracle ``vm.terms``: M, C, D_L relative, g relative to |M|."""
    import casadi as ca

    from eelume.model.composite import MappedCompositeTerms

    mapped = MappedCompositeTerms(vm.replace(backend="compiled", build="function"))
    t = SymbolicDynamics(vm).terms  # a fresh trace
    f = ca.Function("terms", [t.q, t.v, t.p], [ca.densify(x) for x in (t.M, t.C, t.D_L, t.g)])
    p = vm.parameter_vector()

    def sd(q, v):
        return f(q, v, p)

    worst = [0.0, 0.0]
    for q, v in _states(vm, seed):
        T = vm.terms(q, v)
        scale = np.abs(T.M).max()
        for k, got in enumerate((mapped.terms(q, v), [np.asarray(x) for x in sd(q, v)])):
            err = [_close(want, x) for want, x in zip((T.M, T.C, T.D_L), got[:3], strict=True)]
            err.append(float(np.abs(T.g - np.ravel(got[3])).max() / scale))
            worst[k] = max(worst[k], *err)
    return worst[0], worst[1]


def test_offset_link_frames_equal_the_oracle():
    """Every link frame of the Eelume offset and rotated from its joint (seeded placements)."""
    from eelume.model._compiled import joint_bodies

    vm = VehicleModel.eelume(backend="numpy")
    rng = np.random.default_rng(7)
    for fid in vm.link_frame_ids:
        frame = vm.model.frames[fid]
        frame.placement = pin.SE3(pin.exp3(rng.normal(size=3)), 0.1 * rng.normal(size=3))
        vm.model.frames[fid] = frame
    vm = vm.replace()  # the links' data read from the changed frames
    bodies, _ = joint_bodies(vm)
    assert not np.allclose(bodies[1].added_mass, vm._MA[1])  # folded: moved
    mapped, symbolic = _errors(vm, seed=11)
    assert mapped < 1e-12
    assert symbolic < 1e-10


def test_tilted_gravity_is_two_loads_and_equals_the_oracle():
    from eelume.model._compiled import joint_bodies

    model = VehicleModel.eelume().model.copy()
    model.gravity.linear = np.array([1.2, -0.7, -9.7])
    vm = VehicleModel(model, None, backend="numpy")  # dry: the model's own gravity
    bodies, directions = joint_bodies(vm)
    assert len(directions) == 2 and all(len(b.loads) == 2 for b in bodies)
    mapped, symbolic = _errors(vm, seed=14)
    assert mapped < 1e-12
    assert symbolic < 1e-10


def test_vertical_gravity_is_one_load_and_equals_the_oracle():
    from eelume.model._compiled import joint_bodies

    vm = VehicleModel.eelume(backend="numpy")
    bodies, directions = joint_bodies(vm)
    assert len(directions) == 1 and all(len(b.loads) == 1 for b in bodies)
    mapped, symbolic = _errors(vm, seed=12)
    assert mapped < 1e-12
    assert symbolic < 1e-10


def test_one_body_terms_for_both_paths(monkeypatch):
    """Perturb the one implementation: the mapped composite terms and SymbolicDynamics move
    together, away from the oracle."""
    import dataclasses

    import casadi as ca

    from eelume.model import _compiled
    from eelume.model.composite import MappedCompositeTerms

    vm = VehicleModel.eelume(backend="numpy")
    exact = _compiled.body_terms

    def perturbed(*args, **kwargs):
        t = exact(*args, **kwargs)
        return dataclasses.replace(t, B=1.01 * t.B)  # a 1 % error in the Coriolis operator

    monkeypatch.setattr(_compiled, "body_terms", perturbed)
    mapped = MappedCompositeTerms(vm.replace(backend="compiled", build="function"))
    t = SymbolicDynamics(vm).terms  # a fresh trace, with the perturbed body_terms
    sd_C = ca.Function("C", [t.q, t.v, t.p], [ca.densify(t.C)])
    p = vm.parameter_vector()

    def sd(q, v):
        return sd_C(q, v, p)

    for q, v in _states(vm, seed=13, count=2):
        C_oracle = vm.terms(q, v).C
        C_mapped = mapped.terms(q, v)[1]
        C_sd = np.asarray(sd(q, v))
        assert _close(C_oracle, C_mapped) > 1e-4
        assert _close(C_sd, C_mapped) < 1e-12


def test_benchmark_script_measures(tmp_path):
    """benchmarks/composite_terms.py on the smallest snake (6 joints): times, phases and
    instruction counts."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "composite_terms.py"
    sys.path.insert(0, str(path.parent))
    try:
        spec = importlib.util.spec_from_file_location("composite_terms_bench", path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        res = mod.measure((6,), 20)
    finally:
        sys.path.remove(str(path.parent))
    assert res["method/6"] == "mapped"
    assert res["terms/6"] > 0 and res["call/6"] > 0
    assert res["instructions/6"]["composite_down"] > 0
    assert res["eelume/controller/M_C_DL_g"] > 0


def test_generated_library_equals_the_oracle():
    """The mapped composite terms as the C library they are in use (-O3, MAPPED_FLAGS) equal
    the NumPy oracle as the virtual machine's do."""
    from eelume.codegen import find_compiler
    from eelume.model.composite import MAPPED_FLAGS, MappedCompositeTerms

    vm = VehicleModel.eelume(backend="numpy")
    mapped = MappedCompositeTerms(vm.replace(backend="compiled", build="auto"))
    assert mapped.optimisation == MAPPED_FLAGS
    if find_compiler() is not None:
        assert mapped.build == "codegen"
    for q, v in _states(vm, seed=15):
        T = vm.terms(q, v)
        M, C, D, g = mapped.terms(q, v)
        for want, got in ((T.M, M), (T.C, C), (T.D_L, D)):
            assert _close(want, got) < 1e-12
        assert np.abs(T.g - g).max() < 1e-12 * np.abs(T.M).max()
