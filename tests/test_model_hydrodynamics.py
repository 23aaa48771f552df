"""Per-link hydrodynamics against docs/model.md's closed forms, and restoring forces."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import quad
from support import numpy_drag

from eelume.model.hydro_params import SlenderCylinder, link_from_cylinder
from eelume.model.hydrodynamics import coriolis_6
from eelume.model.vehicle import VehicleModel


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """These tests check the physics on the NumPy backend, the readable oracle."""
    return eelume.replace(backend="numpy")


RHO = 1000.0
LINK5 = SlenderCylinder(length=0.80, radius=0.09)


def _drag(cyl: SlenderCylinder, nu: np.ndarray) -> np.ndarray:
    return numpy_drag(cyl, nu, RHO)


def test_added_mass_of_the_0_80_m_link() -> None:
    """docs/model.md: Y_vdot = Z_wdot = 20.36 kg, N_rdot = M_qdot = 4.34 kg m^2 (rounded there)."""
    ma = LINK5.added_mass(RHO)
    c = RHO * math.pi * 0.09**2
    assert ma[1, 1] == pytest.approx(20.36, abs=5e-3)
    assert ma[2, 2] == ma[1, 1]
    assert ma[5, 5] == pytest.approx(4.34, abs=5e-3)
    assert ma[4, 4] == ma[5, 5]
    assert ma[0, 0] == pytest.approx(0.2 * c * 0.8, rel=1e-14)
    assert ma[3, 3] == 0.0
    assert ma[1, 5] == pytest.approx(c * 0.8**2 / 2, rel=1e-14)
    assert ma[2, 4] == pytest.approx(-c * 0.8**2 / 2, rel=1e-14)
    assert np.array_equal(ma, ma.T)


def test_linear_damping_of_the_0_80_m_link() -> None:
    """docs/model.md: k = rho r l Cd_lin = 7.2 N s/m for the 0.80 m link."""
    d = LINK5.linear_damping(RHO)
    k = 7.2
    assert d[1, 1] == pytest.approx(k, rel=1e-14)
    assert d[0, 0] == pytest.approx(0.1 * k, rel=1e-14)
    assert d[3, 3] == pytest.approx(k * 0.1 * 0.09**2, rel=1e-14)
    assert d[5, 5] == pytest.approx(k * 0.8**2 / 3, rel=1e-14)
    assert d[1, 5] == pytest.approx(k * 0.4, rel=1e-14)
    assert np.linalg.eigvalsh(d).min() > 0


@pytest.mark.parametrize("v", [0.3, -1.2, 2.0])
def test_crossflow_in_pure_translation(v: float) -> None:
    """Y = -1/2 rho D Cd l |v| v exactly (D = 2r); no moment about the CoP beyond l/2 Y."""
    f = _drag(LINK5, np.array([0, v, 0, 0, 0, 0.0]))
    expected = -0.5 * RHO * 0.18 * 0.5 * 0.8 * abs(v) * v
    assert f[1] == pytest.approx(expected, rel=1e-13)
    assert f[5] == pytest.approx(0.4 * expected, rel=1e-13)  # resultant at mid-length
    assert f[0] == f[2] == f[3] == f[4] == 0.0


def test_surge_and_roll_quadratic_drag() -> None:
    """docs/model.md: 1/2 rho pi r^2 Cd_surge = 2.545 N/(m/s)^2; roll 1/2 rho pi l r^4 Cd_roll."""
    f = _drag(LINK5, np.array([1.5, 0, 0, -2.0, 0, 0.0]))
    assert f[0] == pytest.approx(-2.5447 * 1.5**2, rel=1e-4)
    assert f[3] == pytest.approx(0.5 * RHO * math.pi * 0.8 * 0.09**4 * 0.1 * 4.0, rel=1e-13)


def test_crossflow_against_adaptive_quadrature() -> None:
    """Random twists, including rotation about a point inside the link (kink of s(x)):
    Gauss-Legendre on the split integral agrees with scipy's adaptive quad to 1e-7 relative
    (measured worst case 3e-8 with 16 points, see eelume.model.vehicle.CROSSFLOW_POINTS)."""
    rng = np.random.default_rng(0)
    c = RHO * 0.09 * 0.5
    l = 0.8
    cases = [rng.standard_normal(6) for _ in range(100)]
    cases.append(np.array([0, -0.3, 0.2, 0, 0.5, 0.75]))  # zero crossflow at x = 0.4 m
    for nu in cases:
        refs = [
            -c * quad(_integrand(nu, kind), 0, l, points=[0.4], epsabs=1e-13)[0] for kind in "yzmn"
        ]
        f = _drag(LINK5, nu)
        scale = max(1.0, np.abs(refs).max())
        assert np.allclose(f[[1, 2, 4, 5]], refs, rtol=0, atol=1e-7 * scale)


def _integrand(nu: np.ndarray, kind: str):
    """Crossflow integrands of docs/model.md (Y, Z, M, N), as functions of x along the link."""
    _, v, w, _, q, r = nu

    def f(x: float) -> float:
        s = math.hypot(v + x * r, w - x * q)
        return {
            "y": s * (v + x * r),
            "z": s * (w - x * q),
            "m": s * (x * q - w) * x,
            "n": s * (v + x * r) * x,
        }[kind]

    return f


def test_fossen_coriolis_is_skew_and_matches_cross_product() -> None:
    rng = np.random.default_rng(1)
    ma = LINK5.added_mass(RHO)[None]
    for _ in range(20):
        nu = rng.standard_normal(6)
        C = coriolis_6(ma, nu[None])[0]
        assert np.array_equal(C, -C.T)
        a = ma[0] @ nu
        expected = np.concatenate(
            [np.cross(nu[3:], a[:3]), np.cross(nu[:3], a[:3]) + np.cross(nu[3:], a[3:])]
        )
        assert np.allclose(C @ nu, expected, rtol=0, atol=1e-12)


def _variant(eelume: VehicleModel, *, cob_dz: float = 0.0, volume_factor: float = 1.0):
    links = {}
    for name, link in eelume.hydro.links.items():
        links[name] = link_from_cylinder(
            name,
            link.shape,
            RHO,
            volume=volume_factor * link.volume,
            center_of_buoyancy=link.center_of_buoyancy + np.array([0, 0, cob_dz]),
        )
    hydro = type(eelume.hydro)(
        eelume.hydro.fluid, links, eelume.hydro.thrusters, eelume.hydro.thrust_limit
    )
    return eelume.replace(hydro=hydro)


@pytest.mark.parametrize("roll", [0.3, -1.0, 2.5])
def test_restoring_moment_with_cog_below_cob(eelume: VehicleModel, roll: float) -> None:
    """CoG 0.02 m below CoB on every link: rolling the straight vehicle by phi gives the
    righting moment -W * 0.02 * sin(phi) about the body x axis (W = total weight) and no
    other generalized force."""
    model = _variant(eelume, cob_dz=0.02)
    q = model.neutral()
    q[3:7] = pin.Quaternion(pin.utils.rpyToMatrix(roll, 0, 0)).coeffs()
    g = model.terms(q, np.zeros(model.nv)).g
    weight = sum(i.mass for i in model.model.inertias) * 9.81
    expected = np.zeros(model.nv)
    expected[3] = weight * 0.02 * math.sin(roll)  # g is on the left of eq. (1)
    assert np.allclose(g, expected, rtol=0, atol=1e-10)


def test_positive_buoyancy_lifts(eelume: VehicleModel) -> None:
    """5 % more volume than weight: net upward force 0.05 W, g = -0.05 W e_z (body = world)."""
    model = _variant(eelume, volume_factor=1.05)
    g = model.terms(model.neutral(), np.zeros(model.nv)).g
    weight = sum(i.mass for i in model.model.inertias) * 9.81
    assert g[2] == pytest.approx(-0.05 * weight, rel=1e-12)
    assert np.abs(g[[0, 1]]).max() < 1e-10
