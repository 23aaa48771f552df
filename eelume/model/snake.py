"""Generator of Eelume-like snake robot descriptions (URDF + hydrodynamic sidecar).

The committed ``urdf/eelume.urdf`` and ``urdf/eelume.hydro.toml`` are the output of
``python -m eelume.model.snake`` for :data:`EELUME` (a test checks they have not drifted). The same
generator builds the longer snakes of the scaling benchmarks. All numbers are SI and follow
``docs/model.md``:

* link k is a solid cylinder of length l_k and radius r, frame origin at its proximal end and
  x along the body; mass = rho * pi * r^2 * l (neutrally buoyant), CoG = CoB = (l/2, 0, 0);
  inertia about the CoG Ixx = m r^2 / 2, Iyy = Izz = m (3 r^2 + l^2) / 12;
* joint j joins link j to link j+1 at x = l_j of link j, axis z or y;
* thrusters are fixed frames whose x axis is the thrust direction; ``end_effector`` is the tip
  of the last link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import cast

import numpy as np

from eelume.model.hydro_params import SlenderCylinder

__all__ = ["EELUME", "SnakeSpec", "Thruster", "eelume_like", "hydro_toml", "urdf_xml"]


@dataclass(frozen=True)
class Thruster:
    """A thruster fixed to a link: position [m] and unit thrust direction in the link frame."""

    link: int  # 1-based link index
    position: tuple[float, float, float]
    direction: tuple[float, float, float]


@dataclass(frozen=True)
class SnakeSpec:
    """Everything that defines an Eelume-like snake. Units: m, kg, rad, N, N m."""

    name: str
    lengths: tuple[float, ...]
    joint_axes: tuple[str, ...]
    thrusters: tuple[Thruster, ...]
    radius: float = 0.09
    density: float = 1000.0
    gravity: float = 9.81
    joint_limit: float = math.pi / 2  # assumption, docs/model.md gives none
    joint_effort: float = 16.0
    # URDF requires one; not used by the controller; the joint motors' no-load speed with
    # joint_speed_limits (eelume.model.actuator_dynamics; an assumption, the source gives none)
    joint_velocity: float = 2.0
    thrust_limit: float = 60.0
    # [actuators.dynamics] of the sidecar (eelume.model.actuator_dynamics), or None for none:
    # thruster time constant [s], thruster rate limit [N/s], joint-motor time constant [s],
    # joint-motor torque rate limit [N m/s]
    actuator_dynamics: tuple[float, float, float, float] | None = None
    # [actuators.dynamics.propeller] (written with actuator_dynamics), or None for none:
    # thrust coefficient k_T [N/(rev/s)^2], dead band n_0 [rev/s], speed rate limit [rev/s^2]
    propeller: tuple[float, float, float] | None = None
    # strip-theory and drag coefficients of every link (docs/model.md); defaults: SlenderCylinder's
    coefficients: dict[str, float] = field(default_factory=lambda: _default_coefficients())
    sources: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if len(self.joint_axes) != len(self.lengths) - 1:
            raise ValueError(
                f"SnakeSpec {self.name!r}: {len(self.lengths)} links need "
                f"{len(self.lengths) - 1} joint axes, got {len(self.joint_axes)}"
            )
        bad = [a for a in self.joint_axes if a not in ("y", "z")]
        if bad:
            raise ValueError(f"SnakeSpec {self.name!r}: joint axes must be 'y' or 'z', got {bad}")

    def mass(self, k: int) -> float:
        """Mass of link k (1-based) [kg]: rho * pi * r^2 * l_k."""
        return self.density * math.pi * self.radius**2 * self.lengths[k - 1]


COEFFICIENT_NOTES = {
    "added_mass_coefficient": "Ca, 2-D inviscid",
    "surge_added_mass_ratio": "alpha",
    "drag_surge": "Cd, quadratic surge",
    "drag_roll": "Cd, quadratic roll",
    "drag_cross": "Cd, crossflow",
    "linear_drag": "Cd_lin, times 1 m/s",
    "linear_surge_ratio": "beta",
    "linear_roll_ratio": "gamma",
}
"""The dimensionless coefficients of a slender-cylinder link, with the sidecar's comments."""


def _default_coefficients() -> dict[str, float]:
    return {
        f.name: cast(float, f.default)
        for f in fields(SlenderCylinder)
        if f.name in COEFFICIENT_NOTES
    }


EELUME = SnakeSpec(
    name="eelume",
    lengths=(0.62, 0.10, 0.59, 0.10, 0.80, 0.10, 0.59, 0.10, 0.37),
    joint_axes=("z", "y", "z", "y", "z", "y", "z", "y"),
    thrusters=(
        Thruster(3, (0.24, 0.0, 0.0), (0.0, 0.0, 1.0)),
        Thruster(3, (0.35, 0.0, 0.0), (0.0, 1.0, 0.0)),
        Thruster(5, (0.24, 0.0, 0.0), (0.0, 0.0, 1.0)),
        Thruster(5, (0.53, 0.15, 0.0), (1.0, 0.0, 0.0)),
        Thruster(5, (0.53, -0.15, 0.0), (1.0, 0.0, 0.0)),
        Thruster(7, (0.24, 0.10, 0.0), (0.0, 1.0, 0.0)),
        Thruster(7, (0.35, 0.10, 0.0), (0.0, 0.0, 1.0)),
    ),
    sources=(
        "Parameters: docs/model.md (public NTNU AIAUV simulator configuration, 9 links, "
        "8 joints, 7 thrusters), converted to parallel link frames.",
        "Thrust limit 60 N and joint torque limit 16 N m: the paper, Section VI.",
        "Joint position limits +-pi/2: an assumption (the source gives none).",
    ),
    actuator_dynamics=(0.2, 300.0, 0.02, 200.0),
    propeller=(0.024, 5.0, 250.0),
)


def eelume_like(n_joints: int) -> SnakeSpec:
    """An Eelume-like snake with ``n_joints`` joints (alternating z, y) for scaling studies.

    The link pattern repeats Eelume's (long link, 0.10 m joint module); thrusters are Eelume's
    seven, on links 3, 5 and 7 (so ``n_joints >= 6``).
    """
    if n_joints < 6:
        raise ValueError(
            f"eelume_like: n_joints must be >= 6 (thrusters on link 7), got {n_joints}"
        )
    pattern = (0.59, 0.10, 0.80, 0.10)
    lengths = [0.62, 0.10] + [pattern[i % 4] for i in range(n_joints - 2)] + [0.37]
    axes = tuple("z" if j % 2 == 0 else "y" for j in range(n_joints))
    return SnakeSpec(
        name=f"snake{n_joints}", lengths=tuple(lengths), joint_axes=axes, thrusters=EELUME.thrusters
    )


def _rpy_from_x_to(direction: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw of the smallest rotation that maps e_x to the unit ``direction``."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    ex = np.array([1.0, 0.0, 0.0])
    axis = np.cross(ex, d)
    s, c = np.linalg.norm(axis), float(ex @ d)
    if s < 1e-12:
        rot = np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
    else:
        k = axis / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * K + (1 - c) * K @ K
    pitch = math.atan2(-rot[2, 0], math.hypot(rot[0, 0], rot[1, 0]))
    roll = math.atan2(rot[2, 1], rot[2, 2])
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return (_clean(roll), _clean(pitch), _clean(yaw))


def _clean(x: float) -> float:
    return 0.0 if abs(x) < 1e-15 else x


def _f(x: float) -> str:
    return repr(float(x))


def _vec(v: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(x) for x in v)


def urdf_xml(spec: SnakeSpec) -> str:
    """The URDF text of ``spec`` (root link ``link_1``; load it with a free-flyer root)."""
    r = spec.radius
    out = [
        '<?xml version="1.0"?>',
        f"<!-- {spec.name}: generated by `python -m eelume.model.snake`; do not edit by hand.",
        "     Hydrodynamic and actuator parameters: the sidecar "
        f"{spec.name}.hydro.toml. Units: SI. -->",
        f'<robot name="{spec.name}">',
    ]
    for k, length in enumerate(spec.lengths, start=1):
        m = spec.mass(k)
        ixx = m * r**2 / 2
        iyy = m * (3 * r**2 + length**2) / 12
        out += [
            f'  <link name="link_{k}">',
            "    <inertial>",
            f'      <origin xyz="{_vec((length / 2, 0, 0))}" rpy="0 0 0"/>',
            f'      <mass value="{_f(m)}"/>',
            f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" '
            f'izz="{_f(iyy)}"/>',
            "    </inertial>",
        ]
        for tag in ("visual", "collision"):
            out += [
                f"    <{tag}>",
                f'      <origin xyz="{_vec((length / 2, 0, 0))}" rpy="0 {_f(math.pi / 2)} 0"/>',
                f'      <geometry><cylinder radius="{_f(r)}" length="{_f(length)}"/></geometry>',
            ]
            if tag == "visual":
                shade = "0.95 0.75 0.1 1" if k % 2 else "0.2 0.2 0.2 1"
                out.append(
                    f'      <material name="shade_{k % 2}"><color rgba="{shade}"/></material>'
                )
            out.append(f"    </{tag}>")
        out.append("  </link>")
    for j, axis in enumerate(spec.joint_axes, start=1):
        ax = "0 0 1" if axis == "z" else "0 1 0"
        out += [
            f'  <joint name="joint_{j}" type="revolute">',
            f'    <parent link="link_{j}"/>',
            f'    <child link="link_{j + 1}"/>',
            f'    <origin xyz="{_vec((spec.lengths[j - 1], 0, 0))}" rpy="0 0 0"/>',
            f'    <axis xyz="{ax}"/>',
            f'    <limit lower="{_f(-spec.joint_limit)}" upper="{_f(spec.joint_limit)}" '
            f'effort="{_f(spec.joint_effort)}" velocity="{_f(spec.joint_velocity)}"/>',
            "  </joint>",
        ]
    for t, th in enumerate(spec.thrusters, start=1):
        out += [
            f'  <link name="thruster_{t}"/>',
            f'  <joint name="thruster_{t}_joint" type="fixed">',
            f'    <parent link="link_{th.link}"/>',
            f'    <child link="thruster_{t}"/>',
            f'    <origin xyz="{_vec(th.position)}" '
            f'rpy="{_vec(_rpy_from_x_to(np.array(th.direction)))}"/>',
            "  </joint>",
        ]
    n = len(spec.lengths)
    out += [
        '  <link name="end_effector"/>',
        '  <joint name="end_effector_joint" type="fixed">',
        f'    <parent link="link_{n}"/>',
        '    <child link="end_effector"/>',
        f'    <origin xyz="{_vec((spec.lengths[-1], 0, 0))}" rpy="0 0 0"/>',
        "  </joint>",
        "</robot>",
        "",
    ]
    return "\n".join(out)


def hydro_toml(spec: SnakeSpec) -> str:
    """The hydrodynamic/actuator sidecar of ``spec`` (format: ``eelume.model.hydro_params``)."""
    r = spec.radius
    out = [
        f"# Hydrodynamic and actuator parameters of {spec.name}.urdf; generated by",
        "# `python -m eelume.model.snake`. Units: SI (m, kg, s, N).",
        "# Format: eelume/model/hydro_params.py.",
    ]
    out += [f"# {s}" for s in spec.sources]
    out += [
        'format = "eelume-hydro/1"',
        f'urdf = "{spec.name}.urdf"',
        "",
        "[fluid]",
        f"density = {_f(spec.density)}  # kg/m^3 (fresh water; 1025 for seawater)",
        f"gravity = {_f(spec.gravity)}  # m/s^2, along -z of the world",
        "current = [0.0, 0.0, 0.0]  # m/s, constant ocean current in the world frame",
        "",
        "[actuators]",
        f"thrust_limit = {_f(spec.thrust_limit)}  # N, |thrust| of every thruster",
        "# frame names; a thruster pushes along its frame's +x axis. Joint torque limits are the",
        "# URDF <limit effort=...> of the joints.",
        "thrusters = ["
        + ", ".join(f'"thruster_{t}"' for t in range(1, len(spec.thrusters) + 1))
        + "]",
        "",
    ]
    if spec.actuator_dynamics is not None:
        tt, tr, jt, jr = spec.actuator_dynamics
        out += [
            "[actuators.dynamics]",
            "# First-order lag and rate limit of every actuator (eelume/model/",
            "# actuator_dynamics.py); used only when a simulation switches them on (the paper's",
            "# study neglects them). Sources: assumptions of the typical order, not Eelume data",
            "# (neither the paper nor docs/model.md's source gives any): the thruster lag of ROV",
            "# thrusters is 0.1-0.3 s (Yoerger, Cooke, Slotine, IEEE J. Oceanic Eng. 15(3), 1990;",
            "# Healey et al., IEEE J. Oceanic Eng. 20(4), 1995); 300 N/s reverses 60 N in 0.4 s;",
            "# the joint motors (electric, geared) are taken ten times faster.",
            f"thruster_time_constant = {_f(tt)}  # s, first-order lag of the thrust",
            f"thruster_rate_limit = {_f(tr)}  # N/s, |d thrust / dt|",
            f"joint_time_constant = {_f(jt)}  # s, first-order lag of the joint torque",
            f"joint_rate_limit = {_f(jr)}  # N m/s, |d torque / dt|",
            "",
        ]
    if spec.actuator_dynamics is not None and spec.propeller is not None:
        k_t, n_0, r_n = spec.propeller
        out += [
            "[actuators.dynamics.propeller]",
            "# Thrust-propeller speed map T = k_T |n| n with a dead-band |n| < n_0 giving no",
            "# thrust, n in rev/s (eelume/model/actuator_dynamics.py); used only when a",
            "# simulation switches it on (propeller_map). Not Eelume data (none is published):",
            "# k_T = rho D^4 K_T(J = 0) (Fossen, Handbook of Marine Craft Hydrodynamics and",
            "# Motion Control, 2011) with an assumed propeller of D = 0.1 m and bollard",
            "# K_T = 0.24, so 60 N at 50 rev/s (3000 rpm); dead-band 10 % of that speed; the",
            "# speed rate limit reverses -50 to 50 rev/s in 0.4 s, as 300 N/s reverses the thrust.",
            f"thrust_coefficient = {_f(k_t)}  # N/(rev/s)^2, k_T",
            f"dead_band = {_f(n_0)}  # rev/s, n_0 (thrust T_0 = k_T n_0^2 = 0.6 N)",
            f"speed_rate_limit = {_f(r_n)}  # rev/s^2, |dn/dt|",
            "",
        ]
    for k, length in enumerate(spec.lengths, start=1):
        volume = math.pi * r**2 * length
        out += [
            f"[links.link_{k}]",
            'model = "slender_cylinder"',
            f"length = {_f(length)}  # m",
            f"radius = {_f(r)}  # m",
            f"volume = {_f(volume)}  # m^3, pi r^2 l",
            f"center_of_buoyancy = [{_f(length / 2)}, 0.0, 0.0]  # m, link frame",
            *(
                f"{name} = {_f(spec.coefficients[name])}  # {note}"
                for name, note in COEFFICIENT_NOTES.items()
            ),
            "",
        ]
    return "\n".join(out)


def write(spec: SnakeSpec, directory: Path) -> tuple[Path, Path]:
    """Write ``<name>.urdf`` and ``<name>.hydro.toml`` into ``directory``; return both paths."""
    directory.mkdir(parents=True, exist_ok=True)
    urdf_path = directory / f"{spec.name}.urdf"
    toml_path = directory / f"{spec.name}.hydro.toml"
    urdf_path.write_text(urdf_xml(spec))
    toml_path.write_text(hydro_toml(spec))
    return urdf_path, toml_path


if __name__ == "__main__":  # pragma: no cover - developer tool
    import sys

    default = Path(__file__).resolve().parents[2] / "urdf"
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else default
    for p in write(EELUME, target):
        print(p)
