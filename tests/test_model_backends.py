"""The model's two backends agree with the NumPy oracle: the symbolic (CasADi) dynamics and
``VehicleModel(backend="compiled")`` give every term of eq. (1) as ``backend="numpy"`` does, and
``Allocator``'s two backends give the same :class:`~eelume.model.Allocation`."""

from __future__ import annotations

import pickle

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from support import numpy_drag, random_state

from eelume.errors import CodegenError, ParameterError, ShapeError
from eelume.model import BACKENDS, Allocator, VehicleModel
from eelume.model._compiled import SymbolicDynamics
from eelume.model._compiled_allocation import MIN_PIVOT_RATIO

NAMES = ("M", "C", "D_L", "d_N", "g", "tau_current", "B")
FIELDS = (*NAMES, "M_RB", "C_RB", "link_twists", "bias")


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """The NumPy oracle the compiled paths are checked against."""
    return eelume.replace(backend="numpy")


@pytest.fixture(scope="module")
def bluevolta(bluevolta: VehicleModel) -> VehicleModel:
    return bluevolta.replace(backend="numpy")


def _function(vm: VehicleModel):
    """The symbolic terms of ``vm`` as a function of (q, v), its numbers as the parameter p."""
    t = vm.symbolic().terms
    f = ca.Function("terms", [t.q, t.v, t.p], [ca.densify(getattr(t, k)) for k in NAMES])
    p = vm.parameter_vector()
    return lambda q, v: f(q, v, p)


def _check(vm: VehicleModel, seed: int, count: int = 4, tol: float = 1e-10) -> None:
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


# ----------------------------------------------------------------------------- symbolic terms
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


def _panda(**options) -> VehicleModel:
    import example_robot_data as erd

    m = erd.load("panda").model
    m.armature[:] = 0.1
    return VehicleModel(m, None, name="panda", **options)


def test_dry_model_with_armature():
    _check(_panda(backend="numpy"), 6)


def test_symbolic_is_public_and_cached(eelume):
    """``VehicleModel.symbolic()``: the SymbolicDynamics of the model, built once, on either
    backend; its terms take SX q, v."""
    sd = eelume.symbolic()
    assert isinstance(sd, SymbolicDynamics) and eelume.symbolic() is sd
    t = sd.terms
    assert isinstance(t.q, ca.SX) and t.q.shape == (eelume.nq, 1) and t.v.shape == (eelume.nv, 1)
    for name in ("M", "C", "D_L", "g"):
        assert getattr(t, name).shape[0] == eelume.nv
    # one per structure: the numbers are the parameter p (tests/test_numbers_are_data.py)
    assert eelume.replace(inertia_scale=1.3).symbolic() is sd
    assert eelume.replace(nonlinear_drag=False).symbolic() is not sd


# ----------------------------------------------------------------------------- compiled backend
def _compare(vm: VehicleModel, seed: int, count: int, build: str, tol: float = 1e-10) -> None:
    """Every field of terms, zeta_dot, forward and inverse dynamics and B of the compiled
    backend against the NumPy oracle ``vm``."""
    fast = vm.replace(backend="compiled", build=build)
    assert fast.backend == "compiled" and vm.backend == "numpy"
    rng = np.random.default_rng(seed)
    for k in range(count):
        q, v = random_state(vm.model, rng)
        if k == 0:
            v = np.zeros(vm.nv)
        ref, got = vm.terms(q, v), fast.terms(q, v)
        for name in FIELDS:
            a, b = np.asarray(getattr(got, name)), np.asarray(getattr(ref, name))
            assert a.shape == b.shape, name
            scale = max(1.0, float(np.abs(b).max(initial=0.0)))
            err = float(np.abs(a - b).max(initial=0.0))
            assert err <= tol * scale, f"{vm.name} {name}: error {err:.3e} (scale {scale:.3e})"
        assert np.array_equal(got.q, q) and np.array_equal(got.v, v)
        u = rng.uniform(-30, 30, vm.n_u)
        tau_ext = rng.uniform(-1, 1, vm.nv)
        a_ref = vm.forward_dynamics(q, v, ref.B @ u, tau_ext, terms=ref)
        scale = max(1.0, float(np.abs(a_ref).max()))
        for a in (
            fast.zeta_dot(q, v, u, tau_ext),
            fast.forward_dynamics(q, v, ref.B @ u, tau_ext),
            fast.forward_dynamics(q, v, ref.B @ u, tau_ext, terms=got),
            vm.zeta_dot(q, v, u, tau_ext),
        ):
            assert np.abs(a - a_ref).max() <= tol * scale
        assert np.abs(fast.actuator_matrix(q) - ref.B).max() <= tol
        assert np.abs(vm.actuator_matrix(q) - ref.B).max() <= tol
        tau = vm.inverse_dynamics(q, v, a_ref, tau_ext)
        assert np.abs(fast.inverse_dynamics(q, v, a_ref, tau_ext) - tau).max() <= tol * max(
            1.0, float(np.abs(tau).max())
        )


def test_compiled_backend_equals_numpy_on_random_states(eelume):
    """The default backend (generated C code) on 20 random states of the Eelume."""
    _compare(eelume, 10, 20, "auto")


def test_compiled_backend_variants(eelume, bluevolta):
    """The controller model, a current, general hydrodynamics and a dry arm with armature
    (CasADi's virtual machine: the same expression graph as the generated code)."""
    _compare(eelume.replace(inertia_scale=1.1, nonlinear_drag=False), 11, 3, "function")
    _compare(eelume.replace(hydro=eelume.hydro.with_fluid(current=(0.3, -0.2, 0.1))), 12, 3,
             "function")  # fmt: skip
    _compare(bluevolta, 13, 3, "function")
    _compare(_panda(backend="numpy"), 14, 3, "function")


def test_backend_is_resolved_and_validated(eelume):
    assert BACKENDS == ("compiled", "numpy")
    assert VehicleModel.eelume().backend == "compiled"  # the default
    assert VehicleModel.eelume(backend="numpy").backend == "numpy"
    model = eelume.replace(inertia_scale=1.1)
    assert model.backend == "numpy" and model.replace(backend="compiled").backend == "compiled"
    assert "backend='numpy'" in repr(eelume)
    with pytest.raises(ParameterError, match="VehicleModel: backend must be one of 'compiled', "):
        VehicleModel.eelume(backend="casadi")
    with pytest.raises(ParameterError, match="VehicleModel: backend"):
        eelume.replace(backend=None)
    with pytest.raises(CodegenError, match="VehicleModel: build must be one of auto, "):
        VehicleModel.eelume(build="fast")
    with pytest.raises(ParameterError, match="Allocator: backend must be one of"):
        Allocator(eelume.actuator_limits, backend="lstsq")
    with pytest.raises(CodegenError, match="Allocator: build must be one of"):
        Allocator(eelume.actuator_limits, build="gcc")


def test_compiled_backend_validates_inputs(eelume):
    fast = eelume.replace(backend="compiled", build="function")
    q, v = fast.neutral(), np.zeros(fast.nv)
    with pytest.raises(ShapeError, match="expected configuration"):
        fast.terms(q[:14], v)
    with pytest.raises(ShapeError, match="expected actuator commands"):
        fast.zeta_dot(q, v, np.zeros(3))
    with pytest.raises(ShapeError, match="generalized force"):
        fast.forward_dynamics(q, v, np.zeros(3))


def test_pickled_model_rebuilds_its_backend(eelume):
    fast = eelume.replace(backend="compiled", build="function")
    q, v = fast.neutral(), np.full(fast.nv, 0.1)
    expected = fast.terms(q, v).M
    copy = pickle.loads(pickle.dumps(fast))
    assert copy.backend == "compiled" and np.array_equal(copy.terms(q, v).M, expected)


# ----------------------------------------------------------------------------- allocator
def _same_allocation(a, b, tol: float = 1e-10) -> None:
    scale = max(1.0, float(np.abs(a.u).max()))
    assert np.abs(a.u - b.u).max() <= tol * scale
    assert np.abs(a.u_sat - b.u_sat).max() <= tol * scale
    assert np.abs(a.tau_applied - b.tau_applied).max() <= tol * scale
    assert np.array_equal(a.saturated, b.saturated)
    assert abs(a.residual - b.residual) <= tol * scale


@pytest.mark.parametrize("saturation", ["clip", "scale"])
def test_allocator_backends_agree(eelume, saturation):
    """20 random states, feasible and saturating commands, plain and weighted."""
    rng = np.random.default_rng(20)
    weights = rng.uniform(0.5, 2.0, eelume.n_u)
    for w in (None, weights):
        ref = Allocator(
            eelume.actuator_limits, w, eelume.actuator_names, saturation=saturation,
            backend="numpy",
        )  # fmt: skip
        fast = ref.replace(backend="compiled")
        assert fast.backend == "compiled" and fast.names == ref.names
        saturating = 0
        for _ in range(20):
            q, v = random_state(eelume.model, rng)
            B = eelume.terms(q, v).B
            tau = B @ rng.uniform(-100, 100, eelume.n_u)
            a, b = ref.allocate(B, tau), fast.allocate(B, tau)
            _same_allocation(a, b)
            saturating += a.any_saturated
            assert np.abs(fast.solve(B, tau) - ref.solve(B, tau)).max() <= 1e-10 * max(
                1.0, float(np.abs(a.u).max())
            )
        assert saturating > 0  # the saturation branch is exercised


def test_compiled_allocator_falls_back_to_lstsq(eelume):
    """Where the Cholesky pivot test fails (rank-deficient B) or nv > n_u, the compiled backend
    returns lstsq's allocation (the documented fallback)."""
    ref = Allocator(eelume.actuator_limits, backend="numpy")
    fast = ref.replace(backend="compiled", build="function")
    rng = np.random.default_rng(21)
    q, v = random_state(eelume.model, rng)
    B0 = eelume.terms(q, v).B
    for perturbation in (0.0, 1e-8):  # singular (a zero pivot), nearly singular (a tiny one)
        B = B0.copy()
        B[3] = B[4] * (1.0 + perturbation)  # two (nearly) equal rows: Bw Bw^T (nearly) singular
        tau = B @ rng.uniform(-5, 5, eelume.n_u)
        _same_allocation(ref.allocate(B, tau), fast.allocate(B, tau))
        assert fast._compiled is not None and fast._compiled.allocate(B, tau) is None  # fell back
    f = fast._compiled._function(eelume.nv)
    f.args[0][:] = B.ravel()
    f.args[1][:] = tau
    f()
    u, piv = f.res[0], f.res[5]
    assert np.all(np.isfinite(u)) and piv.min() <= MIN_PIVOT_RATIO * piv.max()  # the pivot test
    tall = np.vstack([B, B[:8]])  # nv = 22 > n_u = 15
    tau_tall = tall @ rng.uniform(-5, 5, eelume.n_u)
    _same_allocation(ref.allocate(tall, tau_tall), fast.allocate(tall, tau_tall))
    with pytest.raises(ShapeError, match="allocation: B must be"):
        fast.allocate(B[:, :3], tau)


def test_compiled_crossflow_drag_equals_numpy_near_the_kink():
    """The compiled crossflow drag (eelume.model._compiled._drag_wrench: moments of |v_c| walked
    from the split x_s, |v_c|^2 a quadratic in the node) equals the NumPy oracle
    (cylinder_nonlinear_drag: |v_c| at each node) to 1e-13 of the wrench's scale, on random
    twists and where the quadratic form could cancel: zero crossflow inside the link (the kink),
    at either end, just outside it, pure translation, pure rotation and nearly pure translation."""
    from eelume.model._compiled import _drag_wrench
    from eelume.model.hydro_params import SlenderCylinder
    from eelume.model.hydrodynamics import crossflow_gauss_points
    from eelume.model.vehicle import CROSSFLOW_POINTS

    rho, cyl = 1000.0, SlenderCylinder(length=0.8, radius=0.09)
    nodes, weights = crossflow_gauss_points(CROSSFLOW_POINTS)
    nu_s = ca.SX.sym("nu", 6)
    coef = ca.DM(
        [
            -0.5 * rho * np.pi * cyl.radius**2 * cyl.drag_surge,
            -0.5 * rho * np.pi * cyl.length * cyl.radius**4 * cyl.drag_roll,
            rho * cyl.radius * cyl.drag_cross,
            cyl.length,
        ]
    )  # the link's drag parameter (eelume.model._compiled.model_parameters)
    f = ca.Function("drag", [nu_s], [_drag_wrench(cyl, coef, nu_s, nodes, weights)])
    rng = np.random.default_rng(7)
    cases = [rng.standard_normal(6) for _ in range(200)]
    for x0 in (0.0, 0.4, 0.8, 1e-9, 0.8 - 1e-9, -0.3, 1.1):  # v_c(x0) = 0: rotation about x0
        for q, r in ((0.5, 0.75), (0.0, 1.0), (1.0, 0.0), (1e-7, 2e-7)):
            cases.append(np.array([0.1, -x0 * r, x0 * q, 0.2, q, r]))
    cases += [
        np.array([0.3, 0.4, -0.2, 0, 0, 0]),  # pure translation
        np.array([0.0, 0.0, 0.0, 0.1, 0.3, -0.4]),  # rotation about the proximal end
        np.array([0.0, 0.4, -0.2, 0, 1e-12, 1e-12]),  # nearly pure translation
        np.zeros(6),
    ]
    for nu in cases:
        expected = numpy_drag(cyl, nu, rho)
        value = np.asarray(f(nu)).ravel()
        assert np.all(np.isfinite(value)), nu
        scale = max(1e-300, float(np.abs(expected).max()))
        err = float(np.abs(value - expected).max())
        assert err <= 1e-13 * scale, f"nu {nu}: error {err:.3e} (scale {scale:.3e})"
