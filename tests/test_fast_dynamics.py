"""The symbolic (CasADi) dynamics equal the NumPy VehicleModel (eq. (1), every term)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from eelume.model._compiled import SymbolicDynamics

NAMES = ("M", "C", "D_L", "d_N", "g", "tau_current", "B")


def _function(vm) -> ca.Function:
    t = SymbolicDynamics(vm).terms
    return ca.Function("terms", [t.q, t.v], [ca.densify(getattr(t, k)) for k in NAMES])


def _check(vm, seed: int, count: int = 4, tol: float = 1e-10) -> None:
    f = _function(vm)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = pin.integrate(vm.model, pin.neutral(vm.model), rng.uniform(-1.5, 1.5, vm.nv))
        v = rng.uniform(-1, 1, vm.nv)
        ref = vm.terms(q, v)
        for name, value in zip(NAMES, f(q, v), strict=True):
            expected = np.asarray(getattr(ref, name)).reshape(np.asarray(value).shape)
            scale = max(1.0, float(np.abs(expected).max()))
            err = float(np.abs(np.asarray(value) - expected).max())
            assert err <= tol * scale, f"{vm.name} {name}: error {err:.3e} (scale {scale:.3e})"


def test_eelume_plant_terms(eelume):
    _check(eelume, 0)


def test_eelume_controller_model_terms(eelume):
    """The study's controller model: inertia x 1.1 (M and C), no d_N."""
    _check(eelume.replace(inertia_scale=1.1, nonlinear_drag=False), 1)


def test_eelume_with_current_and_ablations(eelume):
    current = eelume.replace(hydro=eelume.hydro.with_fluid(current=(0.3, -0.2, 0.1)))
    _check(current, 2)
    _check(current.replace(linear_damping=False), 3, count=2)
    _check(eelume.replace(hydrodynamics=False), 4, count=2)


def test_bluevolta_general_added_mass_buoyancy_and_frames(bluevolta):
    """Full 6x6 added mass and damping, quadratic drag, CoB != CoG (g != 0), link frames
    offset from their joints, a prismatic gripper."""
    _check(bluevolta, 5)
    g = _function(bluevolta)(pin.neutral(bluevolta.model), np.zeros(bluevolta.nv))[4]
    assert float(np.abs(np.asarray(g)).max()) > 1e-3  # the gravity test is not vacuous


def test_dry_model_with_armature():
    import example_robot_data as erd

    from eelume.model.vehicle import VehicleModel

    m = erd.load("panda").model
    m.armature[:] = 0.1
    _check(VehicleModel(m, None, name="panda"), 6)
