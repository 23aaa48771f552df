"""The Eelume description (urdf/eelume.urdf + sidecar) against docs/model.md."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from eelume.model import snake
from eelume.model.hydro_params import load_hydro_parameters
from eelume.model.robot import EELUME_HYDRO, EELUME_URDF, load_eelume_model

LENGTHS = [0.62, 0.10, 0.59, 0.10, 0.80, 0.10, 0.59, 0.10, 0.37]
MASSES = [15.777, 2.545, 15.014, 2.545, 20.358, 2.545, 15.014, 2.545, 9.415]  # docs/model.md
JOINT_X = [0.62, 0.72, 1.31, 1.41, 2.21, 2.31, 2.90, 3.00]
THRUSTERS = [  # link, position in link frame, direction (docs/model.md table)
    (3, (0.24, 0, 0), (0, 0, 1)),
    (3, (0.35, 0, 0), (0, 1, 0)),
    (5, (0.24, 0, 0), (0, 0, 1)),
    (5, (0.53, 0.15, 0), (1, 0, 0)),
    (5, (0.53, -0.15, 0), (1, 0, 0)),
    (7, (0.24, 0.10, 0), (0, 1, 0)),
    (7, (0.35, 0.10, 0), (0, 0, 1)),
]


def test_committed_files_are_the_generator_output() -> None:
    assert EELUME_URDF.read_text() == snake.urdf_xml(snake.EELUME)
    assert EELUME_HYDRO.read_text() == snake.hydro_toml(snake.EELUME)


def test_pinocchio_model_dimensions_and_frames() -> None:
    model = load_eelume_model()
    assert (model.nq, model.nv) == (15, 14)
    assert model.joints[1].shortname() == "JointModelFreeFlyer"
    axes = [model.joints[j].shortname() for j in range(2, model.njoints)]
    assert axes == ["JointModelRZ", "JointModelRY"] * 4
    for name in ["end_effector", *(f"thruster_{k}" for k in range(1, 8))]:
        assert model.existFrame(name)
    assert np.allclose(model.effortLimit[6:], 16.0)
    assert np.allclose(model.upperPositionLimit[7:], math.pi / 2)


def test_mass_and_inertia_follow_model_md() -> None:
    model = load_eelume_model()
    masses = [model.inertias[j].mass for j in range(1, model.njoints)]
    assert masses == pytest.approx(MASSES, abs=5e-4)  # docs/model.md rounds to 1 g
    assert sum(masses) == pytest.approx(85.76, abs=5e-3)
    r = 0.09
    for j, (l, m) in enumerate(zip(LENGTHS, masses, strict=True), start=1):
        inertia = model.inertias[j]
        assert m == pytest.approx(1000 * math.pi * r**2 * l, rel=1e-14)  # neutral buoyancy
        assert np.allclose(inertia.lever, [l / 2, 0, 0])
        expected = np.diag([m * r**2 / 2, m * (3 * r**2 + l**2) / 12, m * (3 * r**2 + l**2) / 12])
        assert np.allclose(inertia.inertia, expected, rtol=1e-14, atol=0)


def test_joint_and_frame_placements_on_the_straight_body() -> None:
    model = load_eelume_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    xs = [data.oMi[j].translation[0] for j in range(2, model.njoints)]
    assert xs == pytest.approx(JOINT_X, abs=1e-12)
    ee = data.oMf[model.getFrameId("end_effector")]
    assert np.allclose(ee.translation, [3.37, 0, 0], atol=1e-12)
    starts = np.concatenate([[0.0], np.cumsum(LENGTHS)])
    for k, (link, pos, direction) in enumerate(THRUSTERS, start=1):
        frame = data.oMf[model.getFrameId(f"thruster_{k}")]
        assert np.allclose(frame.translation, np.add(pos, (starts[link - 1], 0, 0)), atol=1e-12)
        assert np.allclose(frame.rotation[:, 0], direction, atol=1e-12)
        assert model.frames[model.getFrameId(f"thruster_{k}")].parentJoint == link


def test_urdf_loads_in_yourdfpy() -> None:
    robot = yourdfpy.URDF.load(str(EELUME_URDF), build_scene_graph=True, load_meshes=False)
    assert robot.validate()
    assert len(robot.actuated_joints) == 8
    assert {"end_effector", "thruster_1", "link_9"} <= set(robot.link_map)
    cyl = robot.link_map["link_5"].visuals[0].geometry.cylinder
    assert (cyl.radius, cyl.length) == (0.09, 0.80)


def test_sidecar_parameters() -> None:
    hydro = load_hydro_parameters(EELUME_HYDRO)
    assert hydro.fluid.density == 1000.0 and hydro.fluid.gravity == 9.81
    assert hydro.thrusters == tuple(f"thruster_{k}" for k in range(1, 8))
    assert hydro.thrust_limit == 60.0
    assert list(hydro.links) == [f"link_{k}" for k in range(1, 10)]
    link5 = hydro.links["link_5"]
    assert link5.volume == pytest.approx(math.pi * 0.09**2 * 0.8, rel=1e-14)
    assert np.allclose(link5.center_of_buoyancy, [0.4, 0, 0])


def test_generator_builds_longer_snakes(tmp_path) -> None:
    spec = snake.eelume_like(16)
    urdf, toml = snake.write(spec, tmp_path)
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    assert model.nv == 6 + 16
    assert len(load_hydro_parameters(toml).links) == 17
