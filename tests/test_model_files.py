"""Strict model files: every malformed number or key of a URDF or of its hydrodynamic sidecar is a
ModelFileError naming the file, the element (link, joint, table) and the attribute (key).

Each case writes a mutated copy of the shipped urdf/eelume.urdf or urdf/eelume.hydro.toml into
tmp_path. A hypothesis fuzz of random mutations of both checks that loading only ever raises an
EelumeError (or loads).
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import example_robot_data as erd
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import bluevolta_hydro, text_mutations

from eelume.errors import EelumeError, ModelFileError
from eelume.model import robot
from eelume.model.hydro_params import load_hydro_parameters
from eelume.model.robot import EELUME_HYDRO, EELUME_URDF, load_eelume_model, load_urdf_model
from eelume.model.vehicle import VehicleModel

URDF = EELUME_URDF.read_text()
HYDRO = EELUME_HYDRO.read_text()

MASS_1 = '<mass value="15.77707830632794"/>'
INERTIA_1 = (
    '<inertia ixx="0.06389716714062815" ixy="0" ixz="0" iyy="0.5373409919830191" iyz="0" '
    'izz="0.5373409919830191"/>'
)
JOINT_1 = '<joint name="joint_1" type="revolute">'
ORIGIN_J1 = '<origin xyz="0.62 0.0 0.0" rpy="0 0 0"/>'
AXIS_J1 = '<axis xyz="0 0 1"/>'
LIMIT = (
    '<limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="16.0" velocity="2.0"/>'
)


def _mutated(tmp_path: Path, text: str, old: str, new: str, name: str) -> Path:
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def _urdf(tmp_path: Path, old: str, new: str) -> Path:
    return _mutated(tmp_path, URDF, old, new, "robot.urdf")


def _hydro(tmp_path: Path, old: str, new: str) -> Path:
    return _mutated(tmp_path, HYDRO, old, new, "robot.hydro.toml")


def _rejects(path: Path, *fragments: str) -> str:
    """Loading ``path`` raises ModelFileError whose message contains every fragment."""
    loader = load_hydro_parameters if path.suffix == ".toml" else load_urdf_model
    with pytest.raises(ModelFileError) as info:
        loader(path)
    message = str(info.value)
    assert path.name in message
    for fragment in fragments:
        assert fragment in message, message
    return message


# ---------------------------------------------------------------------------- URDF: inertials
@pytest.mark.parametrize("token", ["inf", "nan", "abc", "-1", "1_5", "", "1e999"])
def test_urdf_mass_must_be_finite_positive(tmp_path, token: str) -> None:
    path = _urdf(tmp_path, MASS_1, f'<mass value="{token}"/>')
    _rejects(path, "link 'link_1' <inertial><mass>", f"value={token!r}", "finite positive number")


def test_urdf_massless_link_must_have_zero_inertia(tmp_path) -> None:
    path = _urdf(tmp_path, MASS_1, '<mass value="0"/>')
    _rejects(path, "link 'link_1' <inertial><inertia>", "massless link (mass 0)")


@pytest.mark.parametrize("token", ["nan", "abc", "inf", "1e999"])
def test_urdf_inertia_entries_must_be_finite_numbers(tmp_path, token: str) -> None:
    path = _urdf(tmp_path, 'ixx="0.06389716714062815"', f'ixx="{token}"')
    _rejects(path, "link 'link_1' <inertial><inertia>", f"ixx={token!r}", "finite number")


def test_urdf_inertia_entry_missing(tmp_path) -> None:
    path = _urdf(tmp_path, ' iyz="0"', "")
    _rejects(path, "link 'link_1' <inertial><inertia>", "iyz=missing")


def test_urdf_negative_moment_of_inertia(tmp_path) -> None:
    path = _urdf(tmp_path, 'ixx="0.06389716714062815"', 'ixx="-0.06"')
    _rejects(path, "link 'link_1' <inertial><inertia>", "ixx='-0.06'", "positive")


def test_urdf_inertia_triangle_inequality(tmp_path) -> None:
    path = _urdf(tmp_path, 'ixx="0.06389716714062815"', 'ixx="1.5"')
    _rejects(path, "link 'link_1' <inertial><inertia>", "ixx='1.5'", "triangle inequality")


def test_urdf_inertia_tensor_must_be_positive_definite(tmp_path) -> None:
    path = _urdf(tmp_path, 'ixy="0"', 'ixy="0.3"')
    _rejects(path, "link 'link_1' <inertial><inertia>", "ixy=0.3", "positive definite")


def test_urdf_inertia_principal_moments_triangle_inequality(tmp_path) -> None:
    """Positive-definite with valid diagonal, but no rigid body: the products make the principal
    moments violate the triangle inequality."""
    old = INERTIA_1
    new = '<inertia ixx="1.0" ixy="0.9" ixz="0" iyy="1.0" iyz="0" izz="1.0"/>'  # 0.1, 1, 1.9
    _rejects(_urdf(tmp_path, old, new), "link 'link_1' <inertial><inertia>", "triangle")


def test_urdf_inertia_triangle_tolerance(tmp_path) -> None:
    """Rounded data at the edge of the triangle inequality (a thin disc) loads."""
    new = '<inertia ixx="0.5" ixy="0" ixz="0" iyy="0.25" iyz="0" izz="0.2499999"/>'
    model = load_urdf_model(_urdf(tmp_path, INERTIA_1, new))
    assert model.inertias[1].inertia[0, 0] == 0.5


@pytest.mark.parametrize(
    ("tag", "message"), [("mass", "<mass value=...>"), ("inertia", "<inertia")]
)
def test_urdf_inertial_without_mass_or_inertia(tmp_path, tag: str, message: str) -> None:
    old = MASS_1 if tag == "mass" else INERTIA_1
    _rejects(_urdf(tmp_path, old, ""), "link 'link_1' <inertial>", message)


# ---------------------------------------------------------------------------- URDF: origins
@pytest.mark.parametrize(
    ("old", "new", "where", "attr"),
    [
        (ORIGIN_J1, '<origin xyz="nan 0.0 0.0" rpy="0 0 0"/>', "joint 'joint_1' <origin>", "xyz"),
        (
            ORIGIN_J1,
            '<origin xyz="0.62 0.0 0.0" rpy="0 inf 0"/>',
            "joint 'joint_1' <origin>",
            "rpy",
        ),
        (ORIGIN_J1, '<origin xyz="0.62 0.0" rpy="0 0 0"/>', "joint 'joint_1' <origin>", "xyz"),
        (
            '<origin xyz="0.31 0.0 0.0" rpy="0 0 0"/>',
            '<origin xyz="abc 0.0 0.0" rpy="0 0 0"/>',
            "link 'link_1' <inertial><origin>",
            "xyz",
        ),
        (
            '<origin xyz="0.31 0.0 0.0" rpy="0 1.5707963267948966 0"/>',
            '<origin xyz="0.31 0.0 0.0" rpy="0 -inf 0"/>',
            "link 'link_1' <visual><origin>",
            "rpy",
        ),
    ],
)
def test_urdf_origins_must_be_finite(tmp_path, old: str, new: str, where: str, attr: str) -> None:
    _rejects(_urdf(tmp_path, old, new), where, f"{attr}=", "3 finite numbers")


@pytest.mark.parametrize(
    ("new", "fragments"),
    [
        (
            '<cylinder radius="nan" length="0.62"/>',
            ("<visual><geometry><cylinder>", "radius='nan'"),
        ),
        ('<cylinder radius="0.09"/>', ("<visual><geometry><cylinder>", "length=missing")),
        ('<box size="1 -1 1"/>', ("<visual><geometry><box>", "size='1 -1 1'", ">= 0")),
        ('<capsule radius="0.09" length="0.62"/>', ("<visual><geometry>", "found <capsule>")),
        ("<mesh/>", ("<visual><geometry><mesh>", "filename=missing")),
    ],
)
def test_urdf_geometry_numbers(tmp_path, new: str, fragments: tuple[str, ...]) -> None:
    """urdfdom drops a visual or collision whose shape it cannot read: named here instead."""
    path = _urdf(tmp_path, '<cylinder radius="0.09" length="0.62"/>', new)
    _rejects(path, "link 'link_1'", *fragments)


def test_urdf_material_color(tmp_path) -> None:
    path = _urdf(tmp_path, 'rgba="0.95 0.75 0.1 1"', 'rgba="0.95 0.75 x 1"')
    _rejects(path, "link 'link_1' <visual><material><color>", "rgba='0.95 0.75 x 1'")


# ---------------------------------------------------------------------------- URDF: joints
def test_urdf_zero_axis(tmp_path) -> None:
    path = _urdf(tmp_path, AXIS_J1, '<axis xyz="0 0 0"/>')
    _rejects(path, "joint 'joint_1' <axis>", "xyz='0 0 0'", "non-zero")


@pytest.mark.parametrize("token", ["0 0 x", "0 1", "0 0 nan", "0 0 1 0"])
def test_urdf_axis_must_be_three_finite_numbers(tmp_path, token: str) -> None:
    path = _urdf(tmp_path, AXIS_J1, f'<axis xyz="{token}"/>')
    _rejects(path, "joint 'joint_1' <axis>", f"xyz={token!r}", "3 finite numbers")


def test_urdf_axis_without_xyz(tmp_path) -> None:
    _rejects(_urdf(tmp_path, AXIS_J1, "<axis/>"), "joint 'joint_1' <axis>", "xyz=missing")


def test_urdf_non_unit_axis_is_normalized(tmp_path) -> None:
    model = load_urdf_model(_urdf(tmp_path, AXIS_J1, '<axis xyz="0 0 2"/>'))
    assert np.allclose(model.joints[2].extract().axis, [0, 0, 1])


def test_urdf_limits_must_be_ordered(tmp_path) -> None:
    path = _urdf(tmp_path, 'lower="-1.5707963267948966"', 'lower="2"')
    _rejects(path, "joint 'joint_1' <limit>", "lower='2'", "lower must be <= upper")


@pytest.mark.parametrize(
    ("old", "new", "attr"),
    [
        ('effort="16.0"', 'effort="inf"', "effort='inf'"),
        ('effort="16.0"', 'effort="-16"', "effort='-16'"),
        ('velocity="2.0"', 'velocity="nan"', "velocity='nan'"),
        ('velocity="2.0"', "", "velocity=missing"),
        ('upper="1.5707963267948966"', 'upper="abc"', "upper='abc'"),
    ],
)
def test_urdf_limit_numbers(tmp_path, old: str, new: str, attr: str) -> None:
    _rejects(_urdf(tmp_path, old, new), "joint 'joint_1' <limit>", attr)


def test_urdf_revolute_joint_needs_limits(tmp_path) -> None:
    path = _urdf(tmp_path, LIMIT, "")
    _rejects(path, "joint 'joint_1'", "revolute joint needs a <limit")


def test_urdf_dynamics_numbers(tmp_path) -> None:
    path = _urdf(tmp_path, LIMIT, LIMIT + '<dynamics damping="-0.1"/>')
    _rejects(path, "joint 'joint_1' <dynamics>", "damping='-0.1'", ">= 0")


@pytest.mark.parametrize("kind", ["planar", "floating", "hinge"])
def test_urdf_unsupported_joint_type(tmp_path, kind: str) -> None:
    path = _urdf(tmp_path, JOINT_1, f'<joint name="joint_1" type="{kind}">')
    message = _rejects(path, "joint 'joint_1'", f"type={kind!r}", "unsupported joint type")
    assert "'revolute', 'continuous', 'prismatic', 'fixed'" in message


def test_urdf_continuous_joint_is_modelled(tmp_path) -> None:
    """Continuous joints are supported (the bluevolta arm has three): Pinocchio's RUB joint,
    q = (cos, sin), nv = 1, actuated like a revolute joint; the vehicle dynamics run."""
    urdf = _urdf(tmp_path, JOINT_1, '<joint name="joint_1" type="continuous">')
    vehicle = VehicleModel.from_urdf(urdf, EELUME_HYDRO, backend="numpy")
    assert (vehicle.nq, vehicle.nv) == (16, 14)
    assert vehicle.model.joints[2].shortname() == "JointModelRUBZ"
    assert "joint_1" in vehicle.actuator_names
    q = vehicle.neutral()
    q[7:9] = np.cos(0.3), np.sin(0.3)
    assert np.all(np.isfinite(vehicle.forward_dynamics(q, np.zeros(14), np.zeros(14))))


# ---------------------------------------------------------------------------- URDF: structure
def test_urdf_duplicate_names(tmp_path) -> None:
    _rejects(_urdf(tmp_path, '<link name="link_2">', '<link name="link_1">'), "link 'link_1'")
    path = _urdf(tmp_path, '<joint name="joint_2"', '<joint name="joint_1"')
    _rejects(path, "joint 'joint_1'", "used by another <joint>")


def test_urdf_joint_names_missing_link(tmp_path) -> None:
    path = _urdf(tmp_path, '<child link="link_2"/>', '<child link="link_twenty"/>')
    _rejects(path, "joint 'joint_1' <child>", "link='link_twenty'", "names no <link>")


def test_urdf_links_form_one_tree(tmp_path) -> None:
    path = _urdf(tmp_path, '<child link="thruster_1"/>', '<child link="link_5"/>')
    _rejects(path, "<child> link='link_5'", "already the child of joint 'joint_4'")
    loop = _urdf(tmp_path, '<parent link="link_1"/>', '<parent link="link_9"/>')
    _rejects(loop, "<robot>", "not connected to the root link 'link_1'", "loop")
    selfloop = _urdf(tmp_path, '<child link="link_2"/>', '<child link="link_1"/>')
    _rejects(selfloop, "<robot>", "links ['link_1'] are not connected", "loop")
    spare = _urdf(
        tmp_path, '<link name="thruster_1"/>', '<link name="thruster_1"/><link name="x"/>'
    )
    _rejects(spare, "<robot>", "one root link, found roots ['link_1', 'x']")


def test_urdf_robot_needs_a_name(tmp_path) -> None:
    _rejects(_urdf(tmp_path, '<robot name="eelume">', "<robot>"), "<robot> name=missing")


def test_urdf_joint_without_name(tmp_path) -> None:
    _rejects(_urdf(tmp_path, JOINT_1, '<joint type="revolute">'), "<joint> element", "no name")


def test_pinocchio_failure_names_file_and_urdfdom_message(tmp_path) -> None:
    """What only urdfdom rejects (a tab inside an axis, which XML turns into a space for us) is
    a ModelFileError with the file and urdfdom's first message."""
    path = _urdf(tmp_path, AXIS_J1, '<axis xyz="0\t0 1"/>')
    _rejects(path, "Pinocchio could not load URDF file", "(urdfdom: Malformed axis element")


def test_urdfdom_errors_on_a_successful_load_are_rejected(tmp_path, monkeypatch) -> None:
    """urdfdom drops what it cannot parse and goes on; a load with an urdfdom error is refused."""
    real = pin.buildModelFromUrdf

    def dropping(*args):
        os.write(2, b"Error:   Could not parse inertial element for Link [link_1]\n")
        return real(*args)

    monkeypatch.setattr(robot.pin, "buildModelFromUrdf", dropping)
    _rejects(_urdf(tmp_path, "", ""), "urdfdom reported", "Could not parse inertial element")


def test_urdf_not_utf8_is_a_model_file_error(tmp_path) -> None:
    path = tmp_path / "robot.urdf"
    path.write_bytes(URDF.replace("do not edit", "ne pas \xe9diter").encode("latin-1"))
    _rejects(path, "is not well-formed XML")


# ---------------------------------------------------------------------------- the robots we load
def test_shipped_and_example_robots_load() -> None:
    eelume = load_eelume_model()
    assert (eelume.nq, eelume.nv) == (15, 14)
    for name in ("panda", "bluevolta_bravo7_gripper"):
        loaded = erd.load(name)
        reference = loaded.model
        floating = reference.joints[1].shortname() == "JointModelFreeFlyer"
        model = load_urdf_model(loaded.urdf, floating=floating)
        assert (model.nq, model.nv, model.names.tolist()) == (
            reference.nq,
            reference.nv,
            reference.names.tolist(),
        )
        masses = [model.inertias[j].mass for j in range(model.njoints)]
        assert masses == pytest.approx([reference.inertias[j].mass for j in range(model.njoints)])


def test_bluevolta_vehicle_from_its_urdf() -> None:
    """The floating UVMS of the tests, with its continuous joints, through the strict loader."""
    model = load_urdf_model(erd.load("bluevolta_bravo7_gripper").urdf, floating=True)
    vehicle = VehicleModel(model, bluevolta_hydro(model), backend="numpy")
    q, v = vehicle.neutral(), np.zeros(vehicle.nv)
    assert np.all(np.isfinite(vehicle.forward_dynamics(q, v, np.zeros(vehicle.nv))))


# ---------------------------------------------------------------------------- the sidecar
UNKNOWN_KEYS = [  # (old, new, the unknown key, its table, one of the valid keys listed)
    ('urdf = "eelume.urdf"\n', 'urdf = "eelume.urdf"\nurfd = "x"\n', "urfd", "top level", "links"),
    ("density = 1000.0", "density = 1000.0\ncurent = [0.1, 0, 0]", "curent", "fluid", "current"),
    (
        "thrust_limit = 60.0",
        "thrust_limit = 60.0\nthrusts = 1",
        "thrusts",
        "actuators",
        "thrusters",
    ),
    ("radius = 0.09  # m\n", "radius = 0.09\nradios = 1.0\n", "radios", "links.link_1", "radius"),
    (
        "[links.link_1]",
        "[thrusters]\nlimit = 1\n\n[links.link_1]",
        "thrusters",
        "top level",
        "fluid",
    ),
    ("[links.link_1]", "[fluid.extra]\na = 1\n\n[links.link_1]", "extra", "fluid", "density"),
]


@pytest.mark.parametrize(("old", "new", "unknown", "where", "valid"), UNKNOWN_KEYS)
def test_sidecar_unknown_keys_at_every_level(
    tmp_path, old: str, new: str, unknown: str, where: str, valid: str
) -> None:
    message = _rejects(_hydro(tmp_path, old, new), f"unknown key(s) [{unknown!r}] in [{where}]")
    assert re.search(rf"expected \[.*'{valid}'.*\]", message), message


def _with_matrix_link(tmp_path: Path, extra: str = "", entry: str = "0.0") -> Path:
    start = HYDRO.index("[links.link_9]")
    rows = [[0.5 if i == j else 0.0 for j in range(6)] for i in range(6)]
    rows[0][1] = entry  # type: ignore[call-overload]
    matrix = "[" + ", ".join("[" + ", ".join(str(x) for x in row) + "]" for row in rows) + "]"
    table = (
        "[links.link_9]\n"
        'model = "matrices"\n'
        "volume = 0.0094\n"
        "center_of_buoyancy = [0.185, 0.0, 0.0]\n"
        f"added_mass = {matrix}\n"
        f"linear_damping = {matrix}\n"
        f"quadratic_damping = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n{extra}"
    )
    path = tmp_path / "matrices.hydro.toml"
    path.write_text(HYDRO[:start] + table)
    return path


def test_sidecar_matrices_link(tmp_path) -> None:
    hydro = load_hydro_parameters(_with_matrix_link(tmp_path))
    assert hydro.links["link_9"].added_mass[0, 0] == 0.5
    path = _with_matrix_link(tmp_path, extra="added_mas = 1\n")
    _rejects(path, "unknown key(s) ['added_mas'] in [links.link_9]", "'added_mass'")


@pytest.mark.parametrize("entry", ['"0.0"', "true", "nan", "inf", "[0.0]"])
def test_sidecar_matrix_entries_must_be_numbers(tmp_path, entry: str) -> None:
    path = _with_matrix_link(tmp_path, entry=entry)
    _rejects(path, "key 'links.link_9.added_mass' row 1, column 2 must be a finite number")


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("current = [0.0, 0.0, 0.0]", 'current = [0.0, "0", 0.0]', "fluid.current"),
        ("thrust_limit = 60.0", 'thrust_limit = "60"', "actuators.thrust_limit"),
        ("length = 0.62  # m", "length = 1" + "0" * 400, "links.link_1.length"),
        ('urdf = "eelume.urdf"', "urdf = 3", "urdf"),
        ("density = 1000.0", "density = true", "fluid.density"),
    ],
)
def test_sidecar_strings_where_numbers_are_expected(tmp_path, old: str, new: str, key: str) -> None:
    _rejects(_hydro(tmp_path, old, new), f"key '{key}' must be")


def test_sidecar_not_utf8(tmp_path) -> None:
    path = tmp_path / "latin.hydro.toml"
    path.write_bytes(HYDRO.replace("(fresh water", "(eau douce \xe0 1000").encode("latin-1"))
    _rejects(path, "not UTF-8", "byte 0xe0 at line 11")


@pytest.mark.parametrize(
    ("old", "new", "position"),
    [
        ("density = 1000.0", "density = 1000.0.0", "line 11"),
        ("gravity = 9.81", "gravity = 9.81\ndensity = 1025.0", "line 13"),  # duplicate key
        ("[fluid]", "[fluid", "line 10"),
    ],
)
def test_sidecar_syntax_errors_give_the_position(tmp_path, old: str, new: str, position: str):
    _rejects(_hydro(tmp_path, old, new), "not valid TOML", position)


def test_sidecar_table_of_wrong_type(tmp_path) -> None:
    start, end = HYDRO.index("[fluid]"), HYDRO.index("[actuators]")
    path = tmp_path / "robot.hydro.toml"
    path.write_text(HYDRO[:start] + "fluid = 3\n" + HYDRO[end:])
    _rejects(path, "key 'fluid' must be a table")


def test_sidecar_thruster_listed_twice(tmp_path) -> None:
    path = _hydro(tmp_path, '"thruster_2"', '"thruster_1"')
    _rejects(path, "key 'actuators.thrusters' lists ['thruster_1'] more than once")


def test_sidecar_numbers_out_of_range(tmp_path) -> None:
    path = _hydro(tmp_path, "radius = 0.09  # m", "radius = 1e200")
    _rejects(path, "[links.link_1]")


def test_sidecar_unreadable(tmp_path) -> None:
    path = tmp_path / "dir.hydro.toml"
    path.mkdir()
    with pytest.raises(ModelFileError, match="not found"):
        load_hydro_parameters(path)


# ---------------------------------------------------------------------------- fuzz
@st.composite
def mutations(draw: st.DrawFn) -> tuple[str, str]:
    """(which file, its mutated text): drop a line, change a number, duplicate a line/attribute."""
    which = draw(st.sampled_from(["urdf", "hydro"]))
    return which, draw(text_mutations(URDF if which == "urdf" else HYDRO, xml=which == "urdf"))


@settings(max_examples=60, deadline=None)
@given(mutations())
def test_fuzz_mutated_model_files_load_or_raise_eelume_errors(mutation: tuple[str, str]) -> None:
    which, text = mutation
    with tempfile.TemporaryDirectory() as tmp:
        urdf, hydro = Path(tmp) / "robot.urdf", Path(tmp) / "robot.hydro.toml"
        urdf.write_text(text if which == "urdf" else URDF, encoding="utf-8")
        hydro.write_text(text if which == "hydro" else HYDRO, encoding="utf-8")
        try:
            vehicle = VehicleModel.from_urdf(urdf, hydro, backend="numpy")
        except EelumeError:
            return
        assert vehicle.nv >= 6
