"""Bad input gets a clear error naming the quantity, what was expected, and where."""

from __future__ import annotations

import re

import numpy as np
import pytest

from eelume.errors import ModelFileError, ParameterError, ShapeError, StateError
from eelume.model.actuators import Allocator
from eelume.model.hydro_params import FluidParameters, load_hydro_parameters
from eelume.model.robot import EELUME_HYDRO, EELUME_URDF, load_urdf_model
from eelume.model.vehicle import VehicleModel
from eelume.sim.simulator import Simulator


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """These tests check the physics on the NumPy backend, the readable oracle."""
    return eelume.replace(backend="numpy")


def _hydro_with(tmp_path, old: str, new: str):
    text = EELUME_HYDRO.read_text()
    assert old in text
    path = tmp_path / "bad.hydro.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _urdf_with(tmp_path, old: str, new: str):
    text = EELUME_URDF.read_text()
    assert old in text
    path = tmp_path / "bad.urdf"
    path.write_text(text.replace(old, new, 1))
    return path


def test_missing_urdf(tmp_path) -> None:
    with pytest.raises(ModelFileError, match="URDF file not found: .*nothing.urdf"):
        load_urdf_model(tmp_path / "nothing.urdf")


def test_urdf_not_xml(tmp_path) -> None:
    path = tmp_path / "broken.urdf"
    path.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ModelFileError, match="broken.urdf is not well-formed XML"):
        load_urdf_model(path)


def test_urdf_joint_without_parent(tmp_path) -> None:
    path = _urdf_with(tmp_path, '<parent link="link_3"/>', "")
    with pytest.raises(ModelFileError, match="joint 'joint_3' has no <parent link=...>"):
        load_urdf_model(path)


def test_urdf_negative_mass(tmp_path) -> None:
    path = _urdf_with(tmp_path, '<mass value="15.77707830632794"/>', '<mass value="-1"/>')
    with pytest.raises(ModelFileError, match=r"link 'link_1' <inertial><mass> value='-1'"):
        load_urdf_model(path)


def test_missing_hydro_file(tmp_path) -> None:
    with pytest.raises(ModelFileError, match="hydrodynamic parameter file not found"):
        load_hydro_parameters(tmp_path / "none.toml")


def test_hydro_not_toml(tmp_path) -> None:
    path = tmp_path / "x.toml"
    path.write_text("[fluid\ndensity = 1")
    with pytest.raises(ModelFileError, match="x.toml: not valid TOML"):
        load_hydro_parameters(path)


def test_hydro_missing_key(tmp_path) -> None:
    path = _hydro_with(tmp_path, "radius = 0.09  # m\n", "")
    with pytest.raises(ModelFileError, match=r"missing key 'links.link_1.radius'"):
        load_hydro_parameters(path)


def test_hydro_wrong_type(tmp_path) -> None:
    path = _hydro_with(tmp_path, "density = 1000.0", 'density = "water"')
    with pytest.raises(ModelFileError, match=r"key 'fluid.density' must be a number"):
        load_hydro_parameters(path)


def test_hydro_unknown_key(tmp_path) -> None:
    path = _hydro_with(tmp_path, "radius = 0.09  # m\n", "radius = 0.09\nradios = 1.0\n")
    with pytest.raises(ModelFileError, match=r"unknown key\(s\) \['radios'\] in \[links.link_1\]"):
        load_hydro_parameters(path)


def test_hydro_wrong_shape(tmp_path) -> None:
    path = _hydro_with(
        tmp_path, "center_of_buoyancy = [0.31, 0.0, 0.0]", "center_of_buoyancy = [0.31]"
    )
    with pytest.raises(ModelFileError, match=r"'links.link_1.center_of_buoyancy' must be 3"):
        load_hydro_parameters(path)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("density = 1000.0", "density = 0.0", r"\[fluid\]: fluid density must be > 0 kg/m\^3"),
        ("thrust_limit = 60.0", "thrust_limit = -60.0", "'actuators.thrust_limit' must be > 0 N"),
        (
            "volume = 0.01577707830632794",
            "volume = -0.01",
            r"\[links.link_1\]: link 'link_1': volume must be >= 0 m\^3",
        ),
        ("length = 0.62  # m", "length = 0.0", r"\[links.link_1\]: cylinder length must be > 0 m"),
    ],
)
def test_hydro_non_positive_values(tmp_path, old: str, new: str, message: str) -> None:
    with pytest.raises(ModelFileError, match=message):
        load_hydro_parameters(_hydro_with(tmp_path, old, new))


def test_link_without_hydrodynamic_parameters(tmp_path) -> None:
    text = EELUME_HYDRO.read_text()
    start, end = text.index("[links.link_4]"), text.index("[links.link_5]")
    path = tmp_path / "missing_link.toml"
    path.write_text(text[:start] + text[end:])
    expected = "the body moved by joint 'joint_3' (links ['link_4'], mass 2.545 kg)"
    with pytest.raises(ModelFileError, match=re.escape(expected)):
        VehicleModel.from_urdf(EELUME_URDF, path)


def test_hydro_names_unknown_frame(tmp_path) -> None:
    path = _hydro_with(tmp_path, "[links.link_9]", "[links.tail_fin]")
    with pytest.raises(ModelFileError, match=r"\[links.tail_fin\] names no frame of model"):
        VehicleModel.from_urdf(EELUME_URDF, path)


def test_unknown_thruster_frame(tmp_path) -> None:
    path = _hydro_with(tmp_path, '"thruster_7"]', '"thruster_8"]')
    with pytest.raises(ModelFileError, match="actuators.thrusters names 'thruster_8'"):
        VehicleModel.from_urdf(EELUME_URDF, path)


def test_state_shapes(eelume: VehicleModel) -> None:
    q, v = eelume.neutral(), np.zeros(14)
    with pytest.raises(ShapeError, match=r"q: expected configuration \(nq\) of shape \(15,\)"):
        eelume.terms(q[:14], v)
    with pytest.raises(ShapeError, match=r"v: expected velocity zeta \(nv\) of shape \(14,\)"):
        eelume.terms(q, np.zeros(15))
    with pytest.raises(ShapeError, match=r"tau: expected generalized force \(nv\) of shape"):
        eelume.forward_dynamics(q, v, np.zeros(3))


def test_non_unit_quaternion(eelume: VehicleModel) -> None:
    q = eelume.neutral()
    q[6] = 1.01
    with pytest.raises(StateError, match=r"q\[3:7\] of joint 'root_joint' must have unit norm"):
        eelume.terms(q, np.zeros(14))
    q[6] = 1 + 1e-9  # within tolerance: accepted
    eelume.terms(q, np.zeros(14))


def test_non_finite_state(eelume: VehicleModel) -> None:
    v = np.zeros(14)
    v[9] = np.nan
    with pytest.raises(StateError, match=r"v: non-finite entries at indices \[9\]"):
        eelume.terms(eelume.neutral(), v)


def test_fluid_and_options_validated(eelume: VehicleModel) -> None:
    with pytest.raises(ParameterError, match="fluid density must be > 0"):
        FluidParameters(density=-1.0)
    with pytest.raises(ParameterError, match="inertia_scale must be a positive number"):
        eelume.replace(inertia_scale=0.0)
    with pytest.raises(ParameterError, match=r"unknown option\(s\) \['scale'\]"):
        eelume.replace(scale=1.1)
    with pytest.raises(ParameterError, match="actuator limits must be positive"):
        Allocator(np.array([60.0, 0.0]))


def test_simulator_options_validated(eelume: VehicleModel) -> None:
    with pytest.raises(ParameterError, match="time step dt must be a positive number"):
        Simulator(eelume, dt=0.0)
    with pytest.raises(ParameterError, match="must be a positive integer multiple of dt"):
        Simulator(eelume, dt=1e-3, control_period=2.5e-3)
    with pytest.raises(ParameterError, match="actuation must be 'allocate' or 'direct'"):
        Simulator(eelume, actuation="magic")


def test_controller_returning_nan_is_reported(eelume: VehicleModel) -> None:
    class Broken:
        def command(self, t, q, v):
            return np.full(14, np.nan)

    with pytest.raises(StateError, match=r"controller returned non-finite tau at t = 0.000000 s"):
        Simulator(eelume, Broken()).run(eelume.neutral(), np.zeros(14), 0.01)


def test_diverging_step_is_reported(eelume: VehicleModel) -> None:
    """A rotation increment of 2 pi in one step (a huge body rate) makes dIntegrate singular:
    reported as a diverged simulation, not as a bare LinAlgError."""
    sim = Simulator(eelume, dt=1.0, actuation="direct")
    theta = np.zeros(14)
    theta[3] = 2 * np.pi
    with pytest.raises(StateError, match="simulation diverged: the step's rotation increment"):
        sim.integrator.lie_group.tangent_rate(eelume.neutral(), theta, np.ones(14))
