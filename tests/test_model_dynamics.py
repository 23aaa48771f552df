"""Properties of the VMS model, eq. (1): M SPD, Mdot - 2C skew, C zeta by an independent
recursion, rigid part against RNEA, damping dissipative, forward/inverse dynamics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from support import random_state

from eelume.model.hydrodynamics import skew
from eelume.model.vehicle import VehicleModel


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """These tests check the physics on the NumPy backend, the readable oracle."""
    return eelume.replace(backend="numpy")


@pytest.fixture(scope="module")
def bluevolta(bluevolta: VehicleModel) -> VehicleModel:
    return bluevolta.replace(backend="numpy")


N_STATES = 50


def _states(model: VehicleModel, seed: int, n: int = N_STATES, speed: float = 1.0):
    rng = np.random.default_rng(seed)
    return [random_state(model.model, rng, speed) for _ in range(n)]


def test_inertia_matrix_symmetric_positive_definite(vehicle: VehicleModel) -> None:
    for q, v in _states(vehicle, 1):
        M = vehicle.terms(q, v).M
        assert np.array_equal(M, M.T)
        # relative to the largest eigenvalue: the smallest must be clearly positive
        eig = np.linalg.eigvalsh(M)
        assert eig.min() > 1e-6 * eig.max()


def test_mdot_minus_2c_is_skew_symmetric(vehicle: VehicleModel) -> None:
    """Mdot by central differences along q(t) = integrate(q, t v): ||S + S^T|| <= 1e-6 ||Mdot||
    with S = Mdot - 2C (FD truncation error ~h^2 = 1e-10 relative, rounding ~1e-10/h)."""
    h = 1e-5
    for q, v in _states(vehicle, 2, n=20):
        terms = vehicle.terms(q, v)
        Mp = vehicle.terms(pin.integrate(vehicle.model, q, h * v), v).M
        Mm = vehicle.terms(pin.integrate(vehicle.model, q, -h * v), v).M
        Mdot = (Mp - Mm) / (2 * h)
        S = Mdot - 2 * terms.C
        assert np.linalg.norm(S + S.T) <= 1e-6 * np.linalg.norm(Mdot)
        # equivalently Mdot = C + C^T
        assert np.linalg.norm(Mdot - terms.C - terms.C.T) <= 1e-6 * np.linalg.norm(Mdot)


def _spatial_ad_T_force(nu: np.ndarray, f: np.ndarray) -> np.ndarray:
    """ad_nu^T f for nu = [v; w], f = [f; m] (Featherstone: -nu x* f)."""
    v, w = nu[:3], nu[3:]
    ad = np.zeros((6, 6))
    ad[:3, :3] = skew(w[None])[0]
    ad[:3, 3:] = skew(v[None])[0]
    ad[3:, 3:] = skew(w[None])[0]
    return ad.T @ f


def _recursive_coriolis(vehicle: VehicleModel, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """C zeta = sum_k J_k^T (M_k Jdot_k zeta - ad_{nu_k}^T M_k nu_k), computed without
    computeCoriolisMatrix nor the model's assembly: rigid bodies per Pinocchio joint (LOCAL
    joint Jacobians, model.inertias), added mass per hydrodynamic link frame."""
    model, data = vehicle.model, model_data(vehicle)
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    pin.updateFramePlacements(model, data)
    out = np.zeros(model.nv)
    for j in range(1, model.njoints):
        J = pin.getJointJacobian(model, data, j, pin.LOCAL)
        dJ = pin.getJointJacobianTimeVariation(model, data, j, pin.LOCAL)
        Mk = model.inertias[j].matrix()
        nu = J @ v
        out += J.T @ (Mk @ dJ @ v - _spatial_ad_T_force(nu, Mk @ nu))
    for name, link in vehicle.hydro.links.items():
        fid = model.getFrameId(name)
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL)
        nu = J @ v
        Mk = link.added_mass
        out += J.T @ (Mk @ dJ @ v - _spatial_ad_T_force(nu, Mk @ nu))
    return out


_DATA: dict[int, pin.Data] = {}


def model_data(vehicle: VehicleModel) -> pin.Data:
    return _DATA.setdefault(id(vehicle), vehicle.model.createData())


def test_coriolis_equals_independent_recursion(vehicle: VehicleModel) -> None:
    """Relative 1e-10: both sides are exact expressions in double precision."""
    for q, v in _states(vehicle, 3):
        terms = vehicle.terms(q, v)
        ref = _recursive_coriolis(vehicle, q, v)
        assert np.linalg.norm(terms.C @ v - ref) <= 1e-10 * max(1.0, np.linalg.norm(ref))


def test_rigid_part_equals_rnea(vehicle: VehicleModel) -> None:
    data = vehicle.model.createData()
    for q, v in _states(vehicle, 4):
        terms = vehicle.terms(q, v)
        rnea = pin.rnea(vehicle.model, data, q, v, np.zeros(vehicle.nv))
        grav = pin.computeGeneralizedGravity(vehicle.model, data, q)
        assert np.allclose(terms.C_RB @ v, rnea - grav, rtol=0, atol=1e-10 * np.abs(rnea).max())
        M_ref = pin.crba(vehicle.model, data, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        assert np.allclose(terms.M_RB, M_ref, rtol=0, atol=1e-12 * np.abs(M_ref).max())


def test_damping_is_dissipative(vehicle: VehicleModel) -> None:
    for q, v in _states(vehicle, 5):
        terms = vehicle.terms(q, v)
        assert v @ terms.D_L @ v > 0
        assert v @ terms.d_N >= 0
        eig = np.linalg.eigvalsh(terms.D_L)
        assert eig.min() >= -1e-12 * eig.max()  # D_L is symmetric PSD as an nv x nv matrix


def test_eelume_is_neutrally_buoyant(eelume: VehicleModel) -> None:
    for q, v in _states(eelume, 6):
        # weight and buoyancy of every link cancel: |g| at rounding level of m g ~ 1e3 N
        assert np.abs(eelume.terms(q, v).g).max() < 1e-10


def test_forward_and_inverse_dynamics_are_inverse(vehicle: VehicleModel) -> None:
    rng = np.random.default_rng(8)
    for q, v in _states(vehicle, 7, n=10):
        tau = 10 * rng.standard_normal(vehicle.nv)
        ext = rng.standard_normal(vehicle.nv)
        a = vehicle.forward_dynamics(q, v, tau, ext)
        back = vehicle.inverse_dynamics(q, v, a, ext)
        assert np.allclose(back, tau, rtol=0, atol=1e-9 * np.abs(tau).max())


def test_inertia_scale_scales_m_and_c_only(eelume: VehicleModel) -> None:
    wrong = eelume.replace(inertia_scale=1.1, nonlinear_drag=False)
    for q, v in _states(eelume, 9, n=5):
        a, b = eelume.terms(q, v), wrong.terms(q, v)
        assert np.allclose(b.M, 1.1 * a.M, rtol=1e-14, atol=0)
        assert np.allclose(b.C, 1.1 * a.C, rtol=1e-14, atol=1e-14)
        assert np.array_equal(b.g, a.g)
        assert np.array_equal(b.D_L, a.D_L)
        assert not b.d_N.any()


def test_added_mass_assembly_matches_frame_sum(eelume: VehicleModel) -> None:
    """M_A = sum J_k^T M_A,k J_k, with J_k from computeFrameJacobian (LOCAL)."""
    model, data = eelume.model, eelume.model.createData()
    for q, v in _states(eelume, 10, n=5):
        terms = eelume.terms(q, v)
        ref = np.zeros((eelume.nv, eelume.nv))
        for name, link in eelume.hydro.links.items():
            J = pin.computeFrameJacobian(model, data, q, model.getFrameId(name), pin.LOCAL)
            ref += J.T @ link.added_mass @ J
        assert np.allclose(terms.M - terms.M_RB, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("speed", [0.1, 1.0])
def test_current_is_relative_velocity(eelume: VehicleModel, speed: float) -> None:
    """A vehicle drifting with the current feels no damping: with v_c in the world frame and
    the base moving at v_c (joints still), D_L zeta + d_N - (damping part of tau_current) = 0."""
    current = np.array([speed, -0.5 * speed, 0.2 * speed])
    drifting = eelume.replace(hydro=eelume.hydro.with_fluid(current=tuple(current)))
    rng = np.random.default_rng(11)
    q, _ = random_state(eelume.model, rng)
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    v = np.zeros(eelume.nv)
    v[:3] = R.T @ current  # body-fixed velocity equal to the current
    terms = drifting.terms(q, v)
    assert np.abs(terms.d_N).max() < 1e-12
    # with zero relative velocity there is no added-mass force beyond M_A nudot either:
    residual = terms.D_L @ v + terms.d_N - terms.tau_current + (terms.C - terms.C_RB) @ v
    assert np.abs(residual).max() < 1e-10
