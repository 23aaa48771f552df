"""The BlueVolta + Bravo 7 shipped as a named robot: its sidecar against the sources and
formulas of eelume/model/bluevolta.py (docs/model.md, "BlueVolta + Bravo 7")."""

from __future__ import annotations

import math
import re

import numpy as np
import pinocchio as pin
import pytest

from eelume.model import bluevolta
from eelume.model.doctor import check_model
from eelume.model.hydro_params import load_hydro_parameters
from eelume.model.robot import DESCRIPTION_DIR
from eelume.model.robots import NAMED_ROBOTS, describe, load_vehicle
from eelume.toml_reader import tomllib  # tomli on Python 3.10

NAME = "bluevolta_bravo7_gripper"
SIDECAR = DESCRIPTION_DIR / f"{NAME}.hydro.toml"


_NUMBER = re.compile(r"-?\d+\.\d*(?:e[-+]?\d+)?|-?\d+e[-+]?\d+")


def _same(a: object, b: object, path: str = "") -> None:
    """a == b, floats to 1e-12 relative (the generator's sums of the URDF's masses round in the
    last digit differently across NumPy / Pinocchio builds)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15), (path, a, b)  # type: ignore[arg-type]
    else:
        assert a == b, path


def test_committed_sidecar_is_the_generator_output() -> None:
    """The shipped sidecar is what ``bluevolta.hydro_toml()`` writes: the same text (comments,
    keys, layout) and the same numbers to 1e-12."""
    committed, generated = SIDECAR.read_text(), bluevolta.hydro_toml()
    assert _NUMBER.sub("#", committed) == _NUMBER.sub("#", generated)
    _same(tomllib.loads(committed), tomllib.loads(generated))


def test_named_robot_resolves_to_example_robot_data_and_the_shipped_sidecar() -> None:
    assert NAME in NAMED_ROBOTS
    urdf, hydro = describe(NAME)
    assert urdf.name == f"{NAME}.urdf" and "example-robot-data" in str(urdf)
    assert hydro == SIDECAR
    model = load_vehicle(NAME, backend="numpy")
    assert (model.nq, model.nv, model.n_u) == (18, 14, 15)
    assert model.thruster_names == tuple(
        sorted(
            f"Thruster_{n}"
            for n in (
                "BOTTOM_BL",
                "BOTTOM_BR",
                "BOTTOM_FL",
                "BOTTOM_FR",
                "TOP_B",
                "TOP_FL",
                "TOP_FR",
            )
        )
    )


def test_vehicle_numbers_are_the_scaled_bluerov2_heavy() -> None:
    hydro = load_hydro_parameters(SIDECAR)
    vehicle = hydro.links["bluevolta_base_link"]
    lam = (vehicle.volume / 0.0134) ** (1 / 3)
    ratio = 1025.0 / 1000.0
    # base x = sway (Y), y = surge (X), z = heave (Z); rotations x = pitch, y = roll, z = yaw
    expected = ratio * np.array(
        [
            7.12 * lam**3,
            6.36 * lam**3,
            18.68 * lam**3,
            0.135 * lam**5,
            0.189 * lam**5,
            0.222 * lam**5,
        ]
    )
    assert np.allclose(np.diag(vehicle.added_mass), expected, rtol=1e-13)
    assert np.allclose(
        np.diag(vehicle.linear_damping)[[1, 2, 3]],
        ratio * np.array([13.7 * lam**2.5, 33.0 * lam**2.5, 0.8 * lam**4.5]),
        rtol=1e-13,
    )
    assert np.allclose(
        vehicle.shape.quadratic_damping,  # type: ignore[union-attr]
        ratio
        * np.array(
            [217 * lam**2, 141 * lam**2, 190 * lam**2, 0.47 * lam**5, 1.19 * lam**5, 1.5 * lam**5]
        ),
        rtol=1e-13,
    )
    # the sidecar's numbers have 12 significant digits (eelume.model.sidecar_writer.DIGITS)
    assert vehicle.center_of_buoyancy == pytest.approx([0, 0, 0.01 * lam], rel=1e-11, abs=1e-15)
    assert lam == pytest.approx(2.455, abs=1e-3)


def test_whole_system_is_half_a_percent_positively_buoyant() -> None:
    model = load_vehicle(NAME, backend="numpy")
    hydro = model.hydro
    assert hydro is not None
    volume = sum(link.volume for link in hydro.links.values())
    mass = sum(model.model.inertias[j].mass for j in range(1, model.model.njoints))
    assert 1025.0 * volume / mass == pytest.approx(1.005, rel=1e-11)  # 12 digits written
    # at rest, level: the net vertical force is the 0.5 % excess buoyancy, upwards
    g = model.terms(model.neutral(), np.zeros(model.nv)).g
    assert -g[2] == pytest.approx(0.005 * mass * 9.81, rel=1e-9)


@pytest.mark.parametrize(
    ("frame", "radius"), [("link3", 0.04), ("link6", 0.04), ("bravo_finger1_link", 0.02)]
)
def test_arm_links_are_slender_cylinders_along_the_next_joint(frame: str, radius: float) -> None:
    """Strip theory: a translation across the axis has added mass rho pi r^2 l, along it
    0.2 rho pi r^2 l; a rotation about a transverse axis through the proximal end
    rho pi r^2 l^3 / 3 (docs/model.md), whatever the link frame's orientation."""
    model = load_vehicle(NAME, backend="numpy")
    assert model.hydro is not None
    link = model.hydro.links[frame]
    pm = model.model
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, pin.neutral(pm))
    axis = 2 * link.center_of_buoyancy
    l = float(np.linalg.norm(axis))
    a = axis / l
    ends = {"link3": "link4", "link6": "link7"}
    if frame in ends:
        tip = data.oMf[pm.getFrameId(frame)].actInv(
            data.oMf[pm.getFrameId(ends[frame])].translation
        )
        assert np.allclose(axis, tip, atol=1e-15)
    else:
        assert l == pytest.approx(0.14)
    c = 1025.0 * math.pi * radius**2
    n = np.cross(a, [0.3, 0.5, 0.7])
    n /= np.linalg.norm(n)
    M = link.added_mass
    assert np.concatenate([n, 0 * n]) @ M @ np.concatenate([n, 0 * n]) == pytest.approx(c * l)
    assert np.concatenate([a, 0 * a]) @ M @ np.concatenate([a, 0 * a]) == pytest.approx(0.2 * c * l)
    assert np.concatenate([0 * n, n]) @ M @ np.concatenate([0 * n, n]) == pytest.approx(
        c * l**3 / 3
    )
    assert link.volume == pytest.approx(math.pi * radius**2 * l, rel=1e-14)


def test_bluevolta_passes_the_model_doctor() -> None:
    report = check_model(NAME)
    assert report.ok, report.table()
    thrusters = report.row("thrusters (neutral)")
    assert "rank 6" in thrusters.value and "sigma_min 0.494" in thrusters.value
    assert "B/W = 1.0050" in report.row("weight vs buoyancy").value
