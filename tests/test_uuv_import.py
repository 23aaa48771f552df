"""eelume import-uuv: uuv_simulator / DAVE plugin blocks to a sidecar, against hand-computed
matrices (tests/data/rexrov_uuv.urdf: the RexROV numbers published with uuv_simulator / DAVE),
malformed blocks named by file and element, and the round trip through eelume check; the
published layout taken unchanged (tests/data/uuv_packages: a xacro package tree written with
the structure of uuv_simulator's RexROV description)."""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from support import text_mutations

from eelume.cli import main
from eelume.errors import ModelFileError
from eelume.model.doctor import check_model
from eelume.model.hydro_params import load_hydro_parameters
from eelume.model.robot import load_urdf_model
from eelume.model.uuv_import import import_uuv, read_uuv
from eelume.model.uuv_xacro import expand_xacro

DATA = Path(__file__).parent / "data"
REXROV = DATA / "rexrov_uuv.urdf"
PACKAGES = DATA / "uuv_packages"
TESTROV = PACKAGES / "uuv_descriptions" / "robots" / "testrov_default.xacro"
BASE = "rexrov/base_link"

# T Ma T by hand: entry (i, j) changes sign when exactly one of i, j is in {v, w, q, r}; the
# published (2, 5) / (5, 2) entries 10.774 / 10.775 are averaged.
EXPECTED_ADDED_MASS = np.array(
    [
        [779.79, 6.8773, 103.32, 8.5426, 165.54, 7.8033],
        [6.8773, 1222.0, 51.29, -409.44, -5.8488, 62.726],
        [103.32, 51.29, 3659.9, -6.1112, -386.42, 10.7745],
        [8.5426, -409.44, -6.1112, 534.9, 10.027, -21.019],
        [165.54, -5.8488, -386.42, 10.027, 842.69, -1.1162],
        [7.8033, 62.726, 10.7745, -21.019, -1.1162, 224.32],
    ]
)
EXPECTED_LINEAR = np.diag([74.82, 69.48, 728.4, 268.8, 309.77, 105.0])
EXPECTED_QUADRATIC = np.array([748.22, 992.53, 1821.01, 672.0, 774.44, 523.27])


def test_rexrov_matrices_after_frame_conversion(tmp_path: Path) -> None:
    out = tmp_path / "rexrov.hydro.toml"
    result = import_uuv(REXROV, out)
    hydro = load_hydro_parameters(out)
    _assert_rexrov_numbers(hydro, BASE)
    assert hydro.fluid.density == 1028.0
    assert hydro.thrusters == tuple(f"rexrov/thruster_{k}" for k in range(8))
    assert hydro.thrust_limit == 240.0  # thruster 0 allows 300 N forward, all 240 N reverse
    assert any("symmetrized" in n for n in result.notes)
    assert any("<dynamics> not modelled" in n for n in result.notes)


def test_round_trip_through_the_model_doctor(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rexrov.hydro.toml"
    assert main(["import-uuv", str(REXROV), "-o", str(out)]) == 0
    assert "1 links, 8 thrusters" in capsys.readouterr().out
    report = check_model(REXROV, out)
    assert report.ok, report.table()
    assert "B/W = 1.0144" in report.row("weight vs buoyancy").value
    assert "rank 6" in report.row("thrusters (neutral)").value
    assert main(["check", str(REXROV), str(out)]) == 0


def _block(body: str, thrusters: str = "") -> str:
    return f"""<robot name="t">
  <link name="b"><inertial><mass value="10"/><origin xyz="0 0 0"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="t0"/>
  <joint name="t0_joint" type="fixed"><parent link="b"/><child link="t0"/>
    <axis xyz="1 0 0"/></joint>
  <gazebo><plugin name="uuv_plugin" filename="libuuv_underwater_object_ros_plugin.so">
    {body}
  </plugin></gazebo>
  {thrusters}
</robot>
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.urdf"
    path.write_text(text)
    return path


def test_sphere_and_cylinder_models_use_uuv_formulas(tmp_path: Path) -> None:
    rho, r, l = 1028.0, 0.1, 0.8
    body = f"""<fluid_density>{rho}</fluid_density>
    <link name="b"><volume>0.01</volume><hydrodynamic_model><type>sphere</type>
      <radius>{r}</radius></hydrodynamic_model></link>"""
    link = read_uuv(_write(tmp_path, _block(body))).links["b"]
    ma = 2 / 3 * rho * math.pi * r**3
    assert np.allclose(np.diag(link.added_mass), [ma, ma, ma, 0, 0, 0], rtol=1e-15, atol=0)
    assert np.allclose(link.quadratic_damping[:3], 0.25 * rho * math.pi * r**2, rtol=1e-15)
    body = f"""<fluid_density>{rho}</fluid_density>
    <link name="b"><volume>0.01</volume><hydrodynamic_model><type>cylinder</type>
      <radius>{r}</radius><length>{l}</length><axis>k</axis></hydrodynamic_model></link>"""
    link = read_uuv(_write(tmp_path, _block(body))).links["b"]
    side = rho * math.pi * r**2 * l
    turn = rho * math.pi * r**2 * l**3 / 12
    expected = [side, side, rho * math.pi * r**2, turn, turn, 0.0]  # uuv: axial rho pi r^2
    assert np.allclose(np.diag(link.added_mass), expected, rtol=1e-15, atol=0)
    # l / 2r = 4: Cd 0.87 on the circle, 0.74 along the length
    cd = [0.74 * r * l, 0.74 * r * l, 0.87 * math.pi * r**2]
    assert np.allclose(link.quadratic_damping[:3], 0.5 * rho * np.array(cd), rtol=1e-15)


GOOD = """<fluid_density>1000</fluid_density>
    <link name="b"><volume>0.01</volume><hydrodynamic_model><type>fossen</type>
      <added_mass>{am}</added_mass>
      <linear_damping>-1 -1 -1 -1 -1 -1</linear_damping>
      <quadratic_damping>-2 -2 -2 -2 -2 -2</quadratic_damping></hydrodynamic_model></link>"""
DIAG = " ".join("1" if i % 7 == 0 else "0" for i in range(36))
THRUSTER = """<gazebo><plugin name="t0_model" filename="libuuv_thruster_ros_plugin.so">
    <linkName>t0</linkName><jointName>t0_joint</jointName><gain>{gain}</gain>
    <thrustMin>-50</thrustMin><thrustMax>50</thrustMax></plugin></gazebo>"""


@pytest.mark.parametrize(
    ("body", "thrusters", "element", "message"),
    [
        (
            GOOD.format(am=DIAG[:-2]),
            "",
            "<link name='b'> <hydrodynamic_model> <added_mass>",
            "expected 36 finite numbers, got 35",
        ),
        (
            GOOD.format(am=DIAG.replace("1", "x", 1)),
            "",
            "<added_mass>",
            "must hold numbers separated by spaces",
        ),
        (
            GOOD.format(am=DIAG).replace("<fluid_density>1000</fluid_density>", ""),
            "",
            "<plugin name='uuv_plugin'>",
            "<fluid_density> is missing",
        ),
        (
            GOOD.format(am=DIAG).replace("fossen", "spheroid"),
            "",
            "<type>",
            "must be fossen, sphere, cylinder or box, got 'spheroid'",
        ),
        (GOOD.format(am=DIAG.replace("0", "0.5", 1)), "", "<added_mass>", "not symmetric"),
        (
            GOOD.format(am=DIAG.replace("1", "-1", 1)),
            "",
            "after conversion",
            "positive semidefinite",
        ),
        (
            GOOD.format(am=DIAG).replace("<volume>0.01</volume>", ""),
            "",
            "<link name='b'>",
            "<volume> is missing",
        ),
        (
            GOOD.format(am=DIAG),
            THRUSTER.format(gain=-1),
            "<plugin name='t0_model'> <gain>",
            "must be > 0",
        ),
        (
            GOOD.format(am=DIAG),
            THRUSTER.format(gain=1).replace(
                "<thrustMax>50</thrustMax>", "<thrustMax>-1</thrustMax>"
            ),
            "<plugin name='t0_model'>",
            "needs thrustMin < 0 < thrustMax, got -50.0, -1.0",
        ),
        (
            GOOD.format(am=DIAG),
            THRUSTER.format(gain=1).replace("t0_joint<", "nope<"),
            "<plugin name='t0_model'> <jointName>",
            "no joint 'nope'",
        ),
    ],
)
def test_malformed_blocks_name_the_file_and_the_element(
    tmp_path: Path, body: str, thrusters: str, element: str, message: str
) -> None:
    path = _write(tmp_path, _block(body, thrusters))
    with pytest.raises(ModelFileError) as info:
        read_uuv(path)
    text = str(info.value)
    assert str(path) in text and element in text and message in text


def test_a_thruster_axis_other_than_x_is_refused(tmp_path: Path) -> None:
    text = _block(GOOD.format(am=DIAG), THRUSTER.format(gain=1)).replace(
        '<axis xyz="1 0 0"/>', '<axis xyz="0 1 0"/>'
    )
    with pytest.raises(ModelFileError, match=r"<joint name='t0_joint'> <axis>: thrust axis"):
        read_uuv(_write(tmp_path, text))


def test_missing_plugin_is_refused(tmp_path: Path) -> None:
    bare = _write(tmp_path, "<robot name='r'><link name='b'/></robot>")
    with pytest.raises(ModelFileError, match="no underwater-object plugin"):
        read_uuv(bare)
    assert main(["import-uuv", str(bare), "-o", str(tmp_path / "o.toml")]) == 2
    assert not (tmp_path / "o.toml").exists()


def test_neutrally_buoyant_link_takes_its_mass_over_rho(tmp_path: Path) -> None:
    body = GOOD.format(am=DIAG).replace(
        "<volume>0.01</volume>", "<neutrally_buoyant>1</neutrally_buoyant>"
    )
    link = read_uuv(_write(tmp_path, _block(body))).links["b"]
    assert link.volume == 10 / 1000
    assert np.allclose(link.quadratic_damping, 2.0) and np.allclose(link.linear_damping, np.eye(6))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text_mutations(REXROV.read_text(), xml=True))
def test_fuzz_mutated_descriptions_import_or_raise_model_file_errors(text: str) -> None:
    """A mutated RexROV description either imports (and the sidecar reads back to the same
    numbers) or raises ModelFileError; never another exception."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rexrov.urdf"
        path.write_text(text)
        try:
            result = import_uuv(path, Path(tmp) / "out.hydro.toml")
        except ModelFileError:
            return
        hydro = load_hydro_parameters(Path(tmp) / "out.hydro.toml")
        for name, link in result.links.items():
            assert np.array_equal(hydro.links[name].added_mass, link.added_mass)


def test_sdf_plugin_blocks_are_read(tmp_path: Path) -> None:
    neutral = GOOD.format(am=DIAG).replace(
        "<volume>0.01</volume>", "<neutrally_buoyant>1</neutrally_buoyant>"
    )
    sdf = f"""<sdf version="1.6"><model name="m">
  <link name="b"><inertial><mass>10</mass><pose>0 0 0.1 0 0 0</pose></inertial></link>
  <link name="t0"/>
  <joint name="t0_joint" type="fixed"><parent>b</parent><child>t0</child>
    <axis><xyz>1 0 0</xyz></axis></joint>
  <plugin name="uuv_plugin" filename="libuuv_underwater_object_ros_plugin.so">
    {neutral}
  </plugin>
  {THRUSTER.format(gain=1).replace("<gazebo>", "").replace("</gazebo>", "")}
</model></sdf>"""
    result = read_uuv(_write(tmp_path, sdf))
    link = result.links["b"]
    assert link.volume == 0.01 and link.cob.tolist() == [0.0, 0.0, 0.1]  # CoB = CoG
    assert any("not the link origin" in n for n in result.notes)
    assert result.thrusters == ["t0"] and result.thrust_limit == 50.0


# ----------------------------------------------------------- published files, unchanged
def _assert_rexrov_numbers(hydro, link_name: str) -> None:
    link = hydro.links[link_name]
    np.testing.assert_allclose(link.added_mass, EXPECTED_ADDED_MASS, rtol=0, atol=1e-12)
    np.testing.assert_allclose(link.linear_damping, EXPECTED_LINEAR, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        link.shape.quadratic_damping,  # type: ignore[union-attr]
        EXPECTED_QUADRATIC,
        rtol=0,
        atol=1e-12,
    )
    assert link.volume == 1.83826
    assert link.center_of_buoyancy.tolist() == [0.0, 0.0, 0.3]


def test_a_xacro_package_tree_imports_unchanged(tmp_path: Path) -> None:
    """The .xacro robot file (includes via $(find PKG), macros, plugin blocks as macro
    parameters, continuous thruster joints with point-mass links, zero-range revolute sensor
    joints, no thrust limits) imports as it is, the numbers exact, and the prepared URDF
    passes the model doctor."""
    before = {p: p.read_bytes() for p in PACKAGES.rglob("*") if p.is_file()}
    out = tmp_path / "testrov.hydro.toml"
    result = import_uuv(TESTROV, out, package_paths=[PACKAGES])
    assert {p: p.read_bytes() for p in PACKAGES.rglob("*") if p.is_file()} == before
    assert result.urdf == tmp_path / "testrov.urdf"
    hydro = load_hydro_parameters(out)
    _assert_rexrov_numbers(hydro, "testrov/base_link")
    assert hydro.fluid.density == 1028.0
    assert hydro.thrusters == tuple(f"testrov/thruster_{k}" for k in range(8))
    assert hydro.thrust_limit == 2000.0  # no <thrustMin>/<thrustMax>: the stated default
    assert 'urdf = "testrov.urdf"' in out.read_text()
    (warning,) = result.warnings
    assert "8 thrusters without <thrustMin>/<thrustMax>" in warning and "2000 N" in warning
    notes = " ".join(result.notes)
    assert "Expanded from testrov_default.xacro with xacro" in notes
    assert "8 thruster joints made fixed" in notes
    assert "3 revolute/prismatic joints with lower = upper (sensor mounts) made fixed" in notes
    assert "8 links on fixed joints" in notes
    report = check_model(result.urdf, out)
    assert report.ok, report.table()
    assert "8 thrusters, rank 6" in report.row("thrusters (neutral)").value
    # the total mass is kept: the base, 8 thrusters of 1 g, sensors of 15 + 15 + 1 g
    assert "1863 kg" in report.row("mass").value
    model = load_urdf_model(result.urdf)
    assert model.nv == 6
    assert abs(sum(i.mass for i in model.inertias) - (1862.87 + 0.008 + 0.031)) < 1e-9


@pytest.mark.parametrize("joint_type", ["continuous", "fixed"])
def test_the_merged_inertia_is_the_sum_of_the_parts(tmp_path: Path, joint_type: str) -> None:
    """A point-mass link on a fixed joint (fixed in the file, or a thruster's continuous joint
    made fixed) gives its mass to the parent: the parent's spatial inertia in the prepared URDF
    is the sum (parallel-axis theorem, by hand)."""
    thruster = THRUSTER.format(gain=1).replace("<thrustMin>-50</thrustMin>", "")
    text = _block(GOOD.format(am=DIAG), thruster)
    text = text.replace(
        '<link name="t0"/>',
        '<link name="t0"><inertial><mass value="2"/><origin xyz="0 0 0"/>'
        '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>',
    ).replace(
        '<joint name="t0_joint" type="fixed">',
        f'<joint name="t0_joint" type="{joint_type}"><origin xyz="0 0 3"/>',
    )
    source = _write(tmp_path, text)
    result = import_uuv(source, tmp_path / "robot.hydro.toml")
    assert result.urdf == tmp_path / "robot.imported.urdf"  # never the source itself
    assert source.read_text() == text
    root = ET.parse(result.urdf).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    assert links["t0"].find("inertial") is None
    inertial = links["b"].find("inertial")
    assert float(inertial.find("mass").get("value")) == 12.0
    com = [float(x) for x in inertial.find("origin").get("xyz").split()]
    assert com == pytest.approx([0, 0, 0.5], abs=1e-15)  # 2 kg at 3 m, 10 kg at 0
    # about the CoM: 1 + 10 * 0.5^2 + 2 * 2.5^2 = 16 in x and y, 1 in z
    tensor = inertial.find("inertia")
    assert float(tensor.get("ixx")) == pytest.approx(16.0, rel=1e-14)
    assert float(tensor.get("iyy")) == pytest.approx(16.0, rel=1e-14)
    assert float(tensor.get("izz")) == pytest.approx(1.0, rel=1e-14)
    assert {j.get("name"): j.get("type") for j in root.iter("joint")} == {"t0_joint": "fixed"}
    # one side given: 50 N from thrustMax, the default for the missing thrustMin
    assert result.thrust_limit == 50.0
    assert "t0 (thrustMin)" in result.warnings[0]
    assert check_model(result.urdf, tmp_path / "robot.hydro.toml").row("load").status == "ok"
    assert any("thruster joints made fixed" in n for n in result.notes) == (
        joint_type == "continuous"
    )


def test_an_expanded_file_with_xacro_text_in_a_comment_is_read_as_it_is(tmp_path: Path) -> None:
    """xacro keeps comments: an expanded file with ``${namespace}`` in a comment is no xacro
    file (it was refused as one)."""
    expanded = read_uuv(TESTROV, package_paths=[PACKAGES]).urdf_text
    assert expanded is not None
    raw = expand_xacro(TESTROV, [PACKAGES])
    assert "${namespace}_test_plugin" in raw  # the commented-out block of testrov_base.xacro
    source = tmp_path / "testrov_expanded.urdf"
    source.write_text(raw)
    result = read_uuv(source)
    assert not any("Expanded" in n for n in result.notes)
    out = tmp_path / "expanded.hydro.toml"
    import_uuv(source, out)
    _assert_rexrov_numbers(load_hydro_parameters(out), "testrov/base_link")
    comment_only = _write(
        tmp_path,
        _block(GOOD.format(am=DIAG)).replace("<gazebo>", "<!-- ${ns} $(arg x) --><gazebo>"),
    )
    assert read_uuv(comment_only).urdf_text is None  # nothing to expand, nothing to edit


def test_xacro_in_a_urdf_named_file_is_expanded(tmp_path: Path) -> None:
    text = (
        _block(GOOD.format(am=DIAG))
        .replace(
            '<robot name="t">',
            '<robot name="t" xmlns:xacro="http://www.ros.org/wiki/xacro">'
            '<xacro:property name="rho" value="1000"/>',
        )
        .replace("<fluid_density>1000</fluid_density>", "<fluid_density>${rho}</fluid_density>")
    )
    result = read_uuv(_write(tmp_path, text))
    assert result.density == 1000.0 and result.urdf_text is not None
    assert "xacro" not in result.urdf_text.split("-->", 1)[1]


def test_package_path_errors_name_the_package_and_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from xacro import substitution_args

    original = substitution_args._eval_find
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    with pytest.raises(ModelFileError) as info:
        read_uuv(TESTROV)  # no package path
    assert substitution_args._eval_find is original  # xacro's resolver restored
    text = str(info.value)
    assert str(TESTROV) in text and "$(find uuv_descriptions)" in text
    assert "--package-path" in text
    with pytest.raises(ModelFileError, match="not a directory"):
        read_uuv(TESTROV, package_paths=[tmp_path / "nope"])
    # PKG=DIR entries, one per package
    explicit = [
        f"uuv_descriptions={PACKAGES / 'uuv_descriptions'}",
        f"uuv_gazebo_ros_plugins={PACKAGES / 'plugins' / 'uuv_gazebo_ros_plugins'}",
        f"uuv_sensor_ros_plugins={PACKAGES / 'plugins' / 'uuv_sensor_ros_plugins'}",
    ]
    assert read_uuv(TESTROV, package_paths=explicit).thrusters[0] == "testrov/thruster_0"
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"{tmp_path}:{PACKAGES}")  # ROS's own variable
    assert read_uuv(TESTROV).thrusters[-1] == "testrov/thruster_7"
    broken = tmp_path / "broken.xacro"
    broken.write_text(
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:nosuchmacro/></robot>'
    )
    with pytest.raises(ModelFileError, match=r"broken.xacro: xacro could not expand it"):
        read_uuv(broken)


def test_cli_imports_a_xacro_file(tmp_path: Path, capsys) -> None:
    out = tmp_path / "testrov.hydro.toml"
    urdf = tmp_path / "prepared.urdf"
    args = ["import-uuv", str(TESTROV), "-o", str(out), "--package-path", str(PACKAGES)]
    assert main([*args, "--urdf", str(urdf), "--thrust-limit", "750"]) == 0
    captured = capsys.readouterr()
    assert f"eelume check {urdf} {out}" in captured.out
    assert "warning: 8 thrusters without <thrustMin>/<thrustMax>" in captured.err
    assert "taken as 750 N" in captured.err
    assert load_hydro_parameters(out).thrust_limit == 750.0
    assert main(["check", str(urdf), str(out)]) == 0


def test_forward_speed_damping_is_refused_with_the_reason(tmp_path: Path) -> None:
    body = GOOD.format(am=DIAG).replace(
        "</hydrodynamic_model>",
        "<linear_damping_forward_speed>-1 0 0 0 0 0</linear_damping_forward_speed>"
        "</hydrodynamic_model>",
    )
    with pytest.raises(ModelFileError) as info:
        read_uuv(_write(tmp_path, _block(body)))
    text = str(info.value)
    assert "<linear_damping_forward_speed>" in text and "u D_fs nu" in text
    assert "D_L nu + diag(d) |nu| nu" in text
    zero = body.replace("-1 0 0 0 0 0", "0 0 0 0 0 0")  # all zero: nothing lost
    assert read_uuv(_write(tmp_path, _block(zero))).links["b"].volume == 0.01


def test_a_bad_default_thrust_limit_is_refused(tmp_path: Path, capsys) -> None:
    args = ["import-uuv", str(REXROV), "-o", str(tmp_path / "o.toml"), "--thrust-limit"]
    assert main([*args, "-1"]) == 2
    assert "--thrust-limit) must be a finite number > 0 N, got -1.0" in capsys.readouterr().err
    assert main([*args, "inf"]) == 2
    assert not (tmp_path / "o.toml").exists()


def test_a_xacro_giving_sdf_is_refused_with_what_to_do(tmp_path: Path) -> None:
    source = tmp_path / "model.sdf.xacro"
    source.write_text(
        '<sdf version="1.6" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:property name="rho" value="1000"/><model name="m">'
        '<plugin name="p" filename="libuuv_underwater_object_ros_plugin.so">'
        "<fluid_density>${rho}</fluid_density></plugin></model></sdf>"
    )
    with pytest.raises(ModelFileError, match=r"xacro's output is no URDF \(root <sdf>\)"):
        read_uuv(source)


def test_xacro_args_as_roslaunch_passes_them(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rov.hydro.toml"
    argv = ["import-uuv", str(TESTROV), "-o", str(out), "--package-path", str(PACKAGES)]
    assert main([*argv, "--xacro-arg", "namespace:=rov", "--xacro-arg", "debug:=1"]) == 0
    hydro = load_hydro_parameters(out)
    _assert_rexrov_numbers(hydro, "rov/base_link")
    assert hydro.thrusters[0] == "rov/thruster_0"
    assert "<debug>1</debug>" in (tmp_path / "rov.urdf").read_text()
    capsys.readouterr()
    assert main([*argv, "--xacro-arg", "namespace=rov"]) == 2
    assert "expected NAME:=VALUE" in capsys.readouterr().err
