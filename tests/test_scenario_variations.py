"""The scenario keys a robustness sweep varies: [plant] (drag error, ocean
current), [model_errors] (per-term errors of the controller's model), [disturbance]; their
physics (the current against a hand computation on both model backends, each model error on
its own term) and their validation (errors naming the key)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from eelume.errors import ScenarioError
from eelume.model.hydro_params import (
    FluidParameters,
    HydroParameters,
    SlenderCylinder,
    link_from_cylinder,
    scale_hydrodynamics,
)
from eelume.model.vehicle import VehicleModel
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup
from eelume.study.variations import ModelErrors, controller_model

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

RHO, LENGTH, RADIUS = 1000.0, 2.0, 0.1
CYLINDER = SlenderCylinder(
    length=LENGTH,
    radius=RADIUS,
    drag_surge=0.3,
    drag_cross=0.7,
    linear_drag=0.2,
    linear_surge_ratio=0.15,
)


def _cylinder_vehicle(current: tuple[float, float, float], backend: str) -> VehicleModel:
    """One floating slender cylinder, link frame = base frame at its proximal end."""
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    model.appendBodyToJoint(
        joint,
        pin.Inertia(50.0, np.array([1.0, 0, 0]), np.diag([0.5, 17.0, 17.0])),
        pin.SE3.Identity(),
    )
    model.addBodyFrame("body", joint, pin.SE3.Identity(), 0)
    link = link_from_cylinder("body", CYLINDER, RHO)
    hydro = HydroParameters(FluidParameters(density=RHO, current=current), {"body": link})
    return VehicleModel(model, hydro, backend=backend)


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 30.0])
def test_current_force_on_a_cylinder_at_rest_by_hand(backend: str, heading_deg: float) -> None:
    """A cylinder along world x at rest in a current U (heading h from +x towards +y) feels,
    with v_r = -v_c (body frame = world frame): surge 1/2 rho pi r^2 Cd_s |U_x| U_x + k s U_x;
    sway c l |U_y| U_y + k U_y and yaw moment about the proximal end c l^2/2 |U_y| U_y +
    k l/2 U_y (crossflow drag c = rho r Cd_c, linear k = rho r l Cd_lin, s the surge ratio).
    The added mass adds only the Munk moment of C_A(nu_r) nu_r, zero for flow along or across
    the axis (M_A nu_r parallel to nu_r), written out for the oblique heading."""
    speed = 0.4
    h = math.radians(heading_deg)
    ux, uy = speed * math.cos(h), speed * math.sin(h)
    with_current = _cylinder_vehicle((ux, uy, 0.0), backend)
    still = _cylinder_vehicle((0.0, 0.0, 0.0), backend)
    q, v = still.neutral(), np.zeros(6)
    force = still.terms(q, v).bias - with_current.terms(q, v).bias  # the current's push
    c = RHO * RADIUS * CYLINDER.drag_cross
    k = RHO * RADIUS * LENGTH * CYLINDER.linear_drag
    surge = 0.5 * RHO * math.pi * RADIUS**2 * CYLINDER.drag_surge * abs(ux) * ux
    expected = np.array(
        [
            surge + k * CYLINDER.linear_surge_ratio * ux,
            c * LENGTH * abs(uy) * uy + k * uy,
            0.0,
            0.0,
            0.0,
            c * LENGTH**2 / 2 * abs(uy) * uy + k * LENGTH / 2 * uy,
        ]
    )
    if heading_deg == 30.0:
        # oblique flow: the Munk moment of the added mass, C_A(nu_r) nu_r, is not zero; by hand
        # a = M_A nu_r with nu_r = -[ux, uy, 0]: a1 = -[m11 ux, m22 uy, 0],
        # a2 = -[0, 0, m62 uy]; (C_A nu_r)_ang = -a1 x v_r - a2 x w_r = -a1 x v_r
        MA = CYLINDER.added_mass(RHO)
        v_r = -np.array([ux, uy, 0.0])
        a1 = MA[:3, :3] @ v_r
        munk = -np.cross(a1, v_r)  # the C_A(nu_r) nu_r moment; it enters h, so pushes -munk
        expected[3:] -= munk
    np.testing.assert_allclose(force, expected, rtol=1e-9, atol=1e-12)
    # and the current changes nothing when the cylinder drifts with it (relative velocity 0)
    drift = np.array([ux, uy, 0.0, 0.0, 0.0, 0.0])
    t_c, t_0 = with_current.terms(q, drift), still.terms(q, np.zeros(6))
    residual = t_c.D_L @ drift + t_c.d_N - t_c.tau_current + (t_c.C - t_c.C_RB) @ drift
    np.testing.assert_allclose(residual, t_0.d_N, atol=1e-10)


def _scenario(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(DEFAULT_SCENARIO.read_text(encoding="utf-8") + "\n" + extra, encoding="utf-8")
    return path


def test_plant_table_sets_current_and_drag_of_the_plant_only(tmp_path: Path) -> None:
    sc = load_scenario(
        _scenario(
            tmp_path,
            "[plant]\ndrag_scale = 1.5\ncurrent_speed_m_s = 0.2\ncurrent_heading_deg = 90.0\n"
            "current_elevation_deg = 30.0\n",
        )
    )
    setup = build_setup(sc)
    plant_current = np.array(setup.plant.hydro.fluid.current)
    np.testing.assert_allclose(
        plant_current, 0.2 * np.array([0.0, math.cos(math.pi / 6), 0.5]), atol=1e-15
    )
    assert setup.controller_model.hydro.fluid.current == (0.0, 0.0, 0.0)
    nominal = build_setup(load_scenario()).plant
    for name, link in setup.plant.hydro.links.items():
        assert link.shape.drag_cross == pytest.approx(
            1.5 * nominal.hydro.links[name].shape.drag_cross
        )
        np.testing.assert_array_equal(link.added_mass, nominal.hydro.links[name].added_mass)
    # the controller's model keeps the nominal drag coefficients
    for name, link in setup.controller_model.hydro.links.items():
        assert link.shape.drag_cross == nominal.hydro.links[name].shape.drag_cross


def test_drag_scale_scales_d_N_linearly(eelume: VehicleModel) -> None:
    rng = np.random.default_rng(3)
    q = pin.randomConfiguration(eelume.model, -np.ones(eelume.nq), np.ones(eelume.nq))
    v = rng.normal(size=eelume.nv)
    model = eelume.replace(backend="numpy")
    scaled = model.replace(hydro=scale_hydrodynamics(model.hydro, nonlinear_drag=1.7))
    t0, t1 = model.terms(q, v), scaled.terms(q, v)
    np.testing.assert_allclose(t1.d_N, 1.7 * t0.d_N, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(t1.M, t0.M)
    np.testing.assert_array_equal(t1.D_L, t0.D_L)


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_model_errors_scale_each_term_separately(eelume: VehicleModel, backend: str) -> None:
    """M = s (r M_RB + a M_A), C = s (r C_RB + a C_A), D_L = d D_L, d_N, g unchanged."""
    rng = np.random.default_rng(5)
    nominal = eelume.replace(backend=backend)
    q = pin.randomConfiguration(nominal.model, -np.ones(nominal.nq), np.ones(nominal.nq))
    v = rng.normal(size=nominal.nv)
    s, r, a, d = 1.1, 1.3, 0.6, 1.8
    ctrl = controller_model(nominal, s, True, ModelErrors(r, a, d))
    t, t0 = ctrl.terms(q, v), nominal.terms(q, v)
    M_A, C_A = t0.M - t0.M_RB, t0.C - t0.C_RB
    tol = {"rtol": 1e-10, "atol": 1e-9}
    np.testing.assert_allclose(t.M, s * (r * t0.M_RB + a * M_A), **tol)
    np.testing.assert_allclose(t.C, s * (r * t0.C_RB + a * C_A), **tol)
    np.testing.assert_allclose(t.D_L, d * t0.D_L, **tol)
    np.testing.assert_allclose(t.d_N, t0.d_N, **tol)
    np.testing.assert_allclose(t.g, t0.g, **tol)


def test_scenario_model_errors_reach_the_controller_model(tmp_path: Path) -> None:
    sc = load_scenario(
        _scenario(
            tmp_path,
            "[model_errors]\nrigid_body_inertia_scale = 2.0\nadded_mass_scale = 0.5\n"
            "linear_damping_scale = 0.0\n",
        )
    )
    setup = build_setup(sc)
    assert setup.controller_model.inertia_scale == pytest.approx(1.1 * 2.0)
    for name, link in setup.controller_model.hydro.links.items():
        ref = setup.plant.hydro.links[name]
        np.testing.assert_allclose(link.added_mass, ref.added_mass * 0.5 / 2.0)
        assert not np.any(link.linear_damping)


def test_disturbance_table(tmp_path: Path) -> None:
    force = [1.0, 2.0] + [0.0] * 12
    amp = [0.0] * 6 + [0.5] + [0.0] * 7
    sc = load_scenario(
        _scenario(
            tmp_path,
            f"[disturbance]\ngeneralized_force = {force}\namplitude = {amp}\n"
            "frequency_Hz = 0.25\nscale = 2.0\n",
        )
    )
    d = sc.disturbance
    assert d is not None
    np.testing.assert_allclose(d.at(1.0), 2.0 * (np.array(force) + np.array(amp)))
    np.testing.assert_allclose(d.at(0.0), 2.0 * np.array(force))
    assert load_scenario().disturbance is None


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("[plant]\ncurrent_speed = 0.2\n", "unknown key(s) ['current_speed'] in [plant]"),
        ("[plant]\ncurrent_speed_m_s = -0.1\n", "'plant.current_speed_m_s' = -0.1 is outside"),
        ("[plant]\ndrag_scale = 'big'\n", "'plant.drag_scale' must be a number"),
        ("[plant]\ncurrent_heading_deg = 400.0\n", "'plant.current_heading_deg' = 400.0"),
        ("[model_errors]\nadded_mass_scale = 11.0\n", "'model_errors.added_mass_scale'"),
        ("[model_errors]\nrigid_body_inertia_scale = 0.0\n", "rigid_body_inertia_scale' = 0.0"),
        ("[model_errors]\ninertia = 1.0\n", "unknown key(s) ['inertia'] in [model_errors]"),
        ("[disturbance]\nscale = 1.0\n", "missing key 'disturbance.generalized_force'"),
        (
            "[disturbance]\ngeneralized_force = [1.0, 2.0]\n",
            "'disturbance.generalized_force' must be 14",
        ),
        (
            f"[disturbance]\ngeneralized_force = {[0.0] * 14}\namplitude = {[1.0] * 14}\n",
            "'disturbance.amplitude' needs 'disturbance.frequency_Hz' > 0",
        ),
        ("plant = 3\n", "key 'plant' must be a table"),
    ],
)
def test_bad_variation_keys_name_the_key(tmp_path: Path, extra: str, needle: str) -> None:
    text = DEFAULT_SCENARIO.read_text(encoding="utf-8")
    if extra.startswith("plant ="):  # a top-level key must come before the first table
        text = extra + text
    else:
        text = text + "\n" + extra
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    tomllib.loads(text)  # valid TOML: the scenario loader must be what refuses it
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert needle in str(err.value)
    assert str(path) in str(err.value)
