"""Thruster matrix B(q) by virtual work, and allocation with saturation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from support import random_state

from eelume.model.actuators import Allocator
from eelume.model.vehicle import VehicleModel


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """These tests check the physics on the NumPy backend, the readable oracle."""
    return eelume.replace(backend="numpy")


def test_thruster_columns_equal_virtual_work(eelume: VehicleModel) -> None:
    """Generalized force of thrust f along the thruster's x axis: Q_i = f d_w . dp/dtheta_i,
    with dp/dtheta_i by central differences through pin.integrate (h = 1e-6: truncation
    ~1e-12, rounding ~1e-10; tolerance 1e-8)."""
    model, data = eelume.model, eelume.model.createData()
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(10):
        q, v = random_state(model, rng)
        B = eelume.terms(q, v).B
        for col, fid in enumerate(eelume.thruster_frame_ids):
            pin.framesForwardKinematics(model, data, q)
            d_world = data.oMf[fid].rotation[:, 0].copy()
            Q = np.zeros(model.nv)
            for i in range(model.nv):
                e = np.zeros(model.nv)
                e[i] = h
                pin.framesForwardKinematics(model, data, pin.integrate(model, q, e))
                p_plus = data.oMf[fid].translation.copy()
                pin.framesForwardKinematics(model, data, pin.integrate(model, q, -e))
                p_minus = data.oMf[fid].translation.copy()
                Q[i] = d_world @ (p_plus - p_minus) / (2 * h)
            assert np.allclose(B[:, col], Q, rtol=0, atol=1e-8)


def test_joint_motor_columns_are_selectors(eelume: VehicleModel) -> None:
    B = eelume.terms(eelume.neutral(), np.zeros(eelume.nv)).B
    assert B.shape == (14, 15)
    assert np.array_equal(B[:, 7:], np.vstack([np.zeros((6, 8)), np.eye(8)]))
    assert np.array_equal(eelume.actuator_limits, [60.0] * 7 + [16.0] * 8)


def test_allocation_reproduces_feasible_tau(eelume: VehicleModel) -> None:
    rng = np.random.default_rng(1)
    alloc = Allocator(eelume.actuator_limits, backend="numpy")
    for _ in range(20):
        q, v = random_state(eelume.model, rng)
        B = eelume.terms(q, v).B
        assert np.linalg.matrix_rank(B) == 14  # 7 thrusters span the base wrench here
        tau = B @ rng.uniform(-5, 5, eelume.n_u)
        out = alloc.allocate(B, tau)
        assert not out.any_saturated
        assert np.allclose(out.tau_applied, tau, rtol=0, atol=1e-10)
        assert out.residual < 1e-10


def test_weighted_allocation_prefers_cheap_actuators(eelume: VehicleModel) -> None:
    q = eelume.neutral()
    B = eelume.terms(q, np.zeros(eelume.nv)).B
    tau = B @ np.ones(eelume.n_u)
    plain = Allocator(eelume.actuator_limits, backend="numpy").solve(B, tau)
    w = np.ones(eelume.n_u)
    w[3] = 100.0  # make surge thruster 4 expensive
    weighted = Allocator(eelume.actuator_limits, w, backend="numpy").solve(B, tau)
    assert np.allclose(B @ weighted, tau, atol=1e-10)
    assert abs(weighted[3]) < abs(plain[3])


def test_saturation_is_reported(eelume: VehicleModel) -> None:
    rng = np.random.default_rng(2)
    q, v = random_state(eelume.model, rng)
    B = eelume.terms(q, v).B
    tau = B @ (200 * rng.uniform(-1, 1, eelume.n_u))
    out = Allocator(eelume.actuator_limits, backend="numpy").allocate(B, tau)
    assert out.any_saturated
    assert np.all(np.abs(out.u_sat) <= eelume.actuator_limits)
    assert np.array_equal(out.saturated, np.abs(out.u) > eelume.actuator_limits)
    assert np.allclose(out.tau_applied, B @ out.u_sat)
