"""Generator of the hydrodynamic and actuator sidecar of example-robot-data's
``bluevolta_bravo7_gripper`` (``urdf/bluevolta_bravo7_gripper.hydro.toml``).

The committed sidecar is the output of ``python -m eelume.model.bluevolta`` (a test checks that
it has not drifted). Every number is derived here, from the URDF's kinematics and the sources
below; docs/model.md ("BlueVolta + Bravo 7") restates the formulas.

Vehicle (frame ``bluevolta_base_link``: origin at the vehicle's CoG, x starboard, y forward --
the arm reaches out along +y, the hull is 1.51 m long in y --, z up):

* source vehicle: the BlueROV2 Heavy as identified by Wu (2018, "6-DoF modelling and control
  of a remotely operated vehicle", Flinders University) and published in von Benzon et al. (2022,
  "An open-source benchmark simulator: control of a BlueROV2 underwater robot", J. Mar. Sci.
  Eng. 10, 1898, Table 1): displaced volume V_ref = 0.0134 m^3 in fresh water (rho_ref =
  1000 kg/m^3); CoB 0.01 m above the CoG; added mass [X_u', Y_v', Z_w', K_p', M_q', N_r'] =
  [6.36, 7.12, 18.68 kg, 0.189, 0.135, 0.222 kg m^2]; linear damping [13.7, 0, 33.0 N s/m,
  0, 0.8, 0 N m s]; quadratic damping [141, 217, 190 N s^2/m^2, 1.19, 0.47, 1.5 N m s^2];
  body axes x forward, y starboard, z down;
* scaled to the BlueVolta by geometric similarity with lambda = (V / V_ref)^(1/3) and the density
  ratio rho / rho_ref (Froude similarity, U ~ lambda^(1/2)): added mass lambda^3 (translation),
  lambda^5 (rotation); quadratic damping lambda^2, lambda^5; linear damping lambda^2.5,
  lambda^4.5; CoB - CoG lambda. The BlueVolta's hull (0.89 x 1.51 x 0.68 m, the bounding box of
  its mesh) is 1.55 x 3.3 x 2.7 times the BlueROV2 Heavy's (0.575 x 0.457 x 0.254 m): geometric
  mean 2.4, against lambda = 2.45 from the volumes;
* axes: base [x, y, z] = BlueROV2 [sway, surge, heave], base rotations [x, y, z] = BlueROV2
  [pitch, roll, yaw] (diagonal matrices: signs do not matter);
* volume: the whole system 0.5 % positively buoyant in the neutral pose (a trimmed ROV),
  V = 1.005 m_total / rho - V_arm.

Arm (Bravo 7) and gripper: every moving link is a slender cylinder of docs/model.md (strip
theory, Ca = 1, the Eelume's default coefficients) from its frame origin to the next joint
(link7: to the jaws, fingers: their 0.14 m collision boxes); radius 0.04 m for the arm (the
URDF's force/torque-sensor cylinder) and 0.02 m for the fingers. The cylinder's matrices (about
its proximal end, x along its axis) are rotated into the link frame, M_L = X^T M_C X with X the
6x6 rotation of twists; the quadratic drag is the diagonal projection sum_j R_ij^2 c_j of the
cylinder's axial, crossflow and rotational coefficients c_j (an approximation: d_N enters only
the plant, Assumption 1). Short links (l/r ~ 2) are not slender: the strip-theory numbers are
an order of magnitude, stated as such.

Thrusters: the URDF's seven ``Thruster_*`` links, thrust along each frame's +x axis (the two
horizontal groups lie in the base's x-y plane, the three top thrusters within 13 degrees of
vertical; the 6x7 thruster matrix has full rank, smallest singular value 0.49 at rest).
Thrust limit 100 N: an ASSUMPTION (the URDF carries no thruster data). Joint torque limits are
the URDF's ``<limit effort=...>`` (9 N m for joints 2, 3, 5; the continuous joints 1, 4, 6 have
none in the URDF and stay unlimited; 10 N m for the fingers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from eelume.model.hydro_params import SlenderCylinder
from eelume.model.robot import load_urdf_model
from eelume.model.robots import example_robot_data_urdf
from eelume.model.sidecar_writer import MatrixLink, sidecar_toml, vector

__all__ = [
    "ARM_CYLINDERS",
    "BLUEROV2_HEAVY",
    "BlueROV2Heavy",
    "arm_link",
    "hydro_toml",
    "vehicle_link",
]

NAME = "bluevolta_bravo7_gripper"
DENSITY = 1025.0  # kg/m^3, seawater
GRAVITY = 9.81
BUOYANCY_MARGIN = 0.005  # the whole system 0.5 % positively buoyant
THRUST_LIMIT = 100.0  # N, assumption (module doc)
ARM_RADIUS = 0.04  # m, the URDF's force_torque_sensor cylinder
FINGER_RADIUS = 0.02  # m, ~ the fingers' 0.04 x 0.045 m collision boxes
FINGER_LENGTH = 0.14  # m, the fingers' collision boxes
VEHICLE_FRAME = "bluevolta_base_link"


@dataclass(frozen=True)
class BlueROV2Heavy:
    """The source vehicle of the Froude scaling (module doc): the BlueROV2 Heavy (von Benzon
    et al. 2022, Table 1; Wu 2018), body axes [u v w p q r]."""

    volume: float = 0.0134  # m^3
    density: float = 1000.0  # kg/m^3
    cob_above_cog: float = 0.01  # m
    added_mass: tuple[float, ...] = (6.36, 7.12, 18.68, 0.189, 0.135, 0.222)
    linear_damping: tuple[float, ...] = (13.7, 0.0, 33.0, 0.0, 0.8, 0.0)
    quadratic_damping: tuple[float, ...] = (141.0, 217.0, 190.0, 1.19, 0.47, 1.5)


BLUEROV2_HEAVY = BlueROV2Heavy()
#: base axis i takes the source vehicle's axis _AXES[i]: [sway, surge, heave, pitch, roll, yaw]
_AXES = (1, 0, 2, 4, 3, 5)
#: Froude-similarity exponents of lambda (translation, rotation)
EXPONENTS = {
    "added_mass": (3.0, 5.0),
    "linear_damping": (2.5, 4.5),
    "quadratic_damping": (2.0, 5.0),
}
#: (link frame, frame where its cylinder ends or "" for a finger, radius): arm and gripper
ARM_CYLINDERS: tuple[tuple[str, str, float], ...] = (
    ("link1", "link2", ARM_RADIUS),
    ("link2", "link3", ARM_RADIUS),
    ("link3", "link4", ARM_RADIUS),
    ("link4", "link5", ARM_RADIUS),
    ("link5", "link6", ARM_RADIUS),
    ("link6", "link7", ARM_RADIUS),
    ("link7", "bravo_finger_jaws_base_link", ARM_RADIUS),
    ("bravo_finger1_link", "", FINGER_RADIUS),
    ("bravo_finger2_link", "", FINGER_RADIUS),
)


def _cylinder_axes(axis: np.ndarray) -> np.ndarray:
    """A rotation whose first column is ``axis`` (the cylinder's x)."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    b = np.cross(a, helper)
    b /= np.linalg.norm(b)
    return np.column_stack([a, b, np.cross(a, b)])


def arm_link(model: pin.Model, data: pin.Data, frame: str, end: str, radius: float) -> MatrixLink:
    """The slender cylinder of one arm link, in its link frame (module doc); ``data`` holds
    the frame placements of the neutral pose."""
    placement = data.oMf[model.getFrameId(frame)]
    if end:
        tip = placement.actInv(data.oMf[model.getFrameId(end)].translation)
    else:
        tip = np.array([FINGER_LENGTH, 0.0, 0.0])  # the fingers extend along their x
    length = float(np.linalg.norm(tip))
    cyl = SlenderCylinder(length=length, radius=radius)
    R = _cylinder_axes(tip)
    X = pin.SE3(R, np.zeros(3)).toActionMatrixInverse()  # twist: link frame -> cylinder frame
    added = X.T @ cyl.added_mass(DENSITY) @ X
    damping = X.T @ cyl.linear_damping(DENSITY) @ X
    rho, r, l = DENSITY, radius, length
    cross = rho * r * cyl.drag_cross * l  # crossflow force [N s^2/m^2]
    c_trans = np.array([0.5 * rho * math.pi * r**2 * cyl.drag_surge, cross, cross])
    turn = rho * r * cyl.drag_cross * l**4 / 4  # crossflow moment about the proximal end
    c_rot = np.array([0.5 * rho * math.pi * l * r**4 * cyl.drag_roll, turn, turn])
    axis = np.round(R[:, 0], 4) + 0.0
    return MatrixLink(
        volume=math.pi * r**2 * l,
        cob=_clean(tip / 2),
        added_mass=_clean(0.5 * (added + added.T)),
        linear_damping=_clean(0.5 * (damping + damping.T)),
        quadratic_damping=np.concatenate([(R**2) @ c_trans, (R**2) @ c_rot]),
        note=f"slender cylinder l = {l:.4f} m, r = {r} m from the origin along {vector(axis)}",
    )


def vehicle_link(arm_volume: float, total_mass: float) -> tuple[MatrixLink, float]:
    """The vehicle's parameters in the base frame and lambda (module doc)."""
    ref = BLUEROV2_HEAVY
    volume = (1 + BUOYANCY_MARGIN) * total_mass / DENSITY - arm_volume
    lam = (volume / ref.volume) ** (1 / 3)
    ratio = DENSITY / ref.density

    def scaled(key: str) -> np.ndarray:
        values = getattr(ref, key)
        e_trans, e_rot = EXPONENTS[key]
        return np.array(
            [ratio * values[_AXES[i]] * lam ** (e_trans if i < 3 else e_rot) for i in range(6)]
        )

    spec = MatrixLink(
        volume=volume,
        cob=np.array([0.0, 0.0, lam * ref.cob_above_cog]),
        added_mass=np.diag(scaled("added_mass")),
        linear_damping=np.diag(scaled("linear_damping")),
        quadratic_damping=scaled("quadratic_damping"),
        note=(
            "x starboard, y forward, z up; diagonal = BlueROV2 Heavy [Y, X, Z, M, K, N] * "
            "rho/1000 * lambda^k,\nk = 3 | 5 (added mass), 2.5 | 4.5 (linear), 2 | 5 "
            "(quadratic); volume 1.005 m_total / rho - V_arm;\nCoB lambda * 0.01 m above "
            "the CoG"
        ),
    )
    return spec, lam


def _clean(m: np.ndarray) -> np.ndarray:
    """Rounding residue of the rotation (below 1e-14 of the largest entry) set to zero."""
    return np.where(np.abs(m) > 1e-14 * np.abs(m).max(), m, 0.0)


def hydro_toml(urdf: Path | None = None) -> str:
    """The sidecar text (format of :mod:`eelume.model.hydro_params`) from the URDF
    (default: example-robot-data's installed ``bluevolta_bravo7_gripper.urdf``)."""
    model = load_urdf_model(urdf or example_robot_data_urdf(NAME), floating=True)
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    arm = {frame: arm_link(model, data, frame, end, r) for frame, end, r in ARM_CYLINDERS}
    arm_volume = sum(p.volume for p in arm.values())
    total_mass = sum(model.inertias[j].mass for j in range(1, model.njoints))
    vehicle, lam = vehicle_link(arm_volume, total_mass)
    thrusters = sorted(
        f.name
        for f in model.frames
        if f.name.startswith("Thruster_") and f.type == pin.FrameType.BODY
    )
    links = {VEHICLE_FRAME: vehicle, **arm}
    return sidecar_toml(
        header=[
            f"Hydrodynamic and actuator parameters of example-robot-data's {NAME}.urdf;",
            "generated by `python -m eelume.model.bluevolta` (sources, formulas and assumptions:",
            "that module's docstring and docs/model.md, 'BlueVolta + Bravo 7'). Units: SI.",
            "Vehicle: the BlueROV2 Heavy identification of Wu (2018) / von Benzon et al. (2022,",
            "J. Mar. Sci. Eng. 10, 1898, Table 1) scaled by geometric (Froude) similarity,",
            f"lambda = (V / 0.0134 m^3)^(1/3) = {lam:.4f}; arm links: slender cylinders.",
            f"Total mass {total_mass:.3f} kg (URDF); 0.5 % positively buoyant at rest.",
            "Thrusters: the URDF's thruster links. Thrust limit: an assumption (the URDF has no",
            "thruster data). The continuous joints 1, 4, 6 have no effort limit in the URDF.",
        ],
        urdf=f"{NAME}.urdf",
        density=DENSITY,
        gravity=GRAVITY,
        thrust_limit=THRUST_LIMIT,
        thrusters=thrusters,
        links=links,
        density_note="(seawater)",
        thrust_note="assumption",
    )


if __name__ == "__main__":  # pragma: no cover - developer tool
    import sys

    default = Path(__file__).resolve().parents[2] / "urdf" / f"{NAME}.hydro.toml"
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else default
    target.write_text(hydro_toml())
    print(target)
