"""Hydrodynamic and actuator parameters of a vehicle-manipulator system (the URDF's sidecar).

A sidecar TOML file next to the URDF (``urdf/eelume.hydro.toml``) is the single source of
truth for everything Pinocchio's URDF cannot hold: fluid, buoyancy, added mass, damping,
thrusters. Format ``eelume-hydro/1``::

    format = "eelume-hydro/1"
    [fluid]      density [kg/m^3] > 0, gravity [m/s^2] > 0, current [m/s] (world frame, 3)
    [actuators]  thrust_limit [N] > 0, thrusters = [frame names] (thrust along frame +x)
    [actuators.dynamics]  (optional) thruster_time_constant [s] >= 0, thruster_rate_limit
                 [N/s] > 0, joint_time_constant [s] >= 0, joint_rate_limit [N m/s] > 0
                 (eelume.model.actuator_dynamics; a key left out: no lag / no rate limit)
    [actuators.dynamics.propeller]  (optional) thrust_coefficient [N/(rev/s)^2] >= 0,
                 dead_band [rev/s] >= 0, speed_rate_limit [rev/s^2] > 0: the thrust-propeller
                 speed map T = k_T |n| n (used when a simulation switches it on)
    [links.NAME] model = "slender_cylinder" | "matrices", volume [m^3] >= 0,
                 center_of_buoyancy [m] (3, link frame)
      slender_cylinder: length, radius [m] > 0; added_mass_coefficient, surge_added_mass_ratio,
                 drag_surge, drag_roll, drag_cross, linear_drag, linear_surge_ratio,
                 linear_roll_ratio (dimensionless, >= 0)  -- the formulas of docs/model.md
      matrices:  added_mass (6x6, symmetric PSD, [kg, kg m, kg m^2]), linear_damping (6x6,
                 symmetric PSD), quadratic_damping (6, >= 0): force = -diag(d) |nu| nu

All 6-vectors and matrices are about the link frame origin, ordered [u v w p q r] (LOCAL).
The top level may also name the URDF it belongs to (``urdf = "eelume.urdf"``, documentation).
Unknown keys are rejected at every level, with the valid ones listed; every error (missing
file, non-UTF-8 text, TOML syntax with its line and column, wrong type, out of range) is a
:class:`~eelume.errors.ModelFileError` naming the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import ModelFileError, ParameterError
from eelume.model.actuator_dynamics import ActuatorDynamicsParameters
from eelume.toml_reader import TomlReader

__all__ = [
    "FORMAT",
    "FluidParameters",
    "HydroParameters",
    "LinkHydrodynamics",
    "MatrixDrag",
    "SlenderCylinder",
    "load_hydro_parameters",
    "scale_hydrodynamics",
]

FORMAT = "eelume-hydro/1"


@dataclass(frozen=True)
class FluidParameters:
    """Fluid properties: density rho [kg/m^3], gravity g [m/s^2], world-frame current [m/s]."""

    density: float = 1000.0
    gravity: float = 9.81
    current: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _require(self.density > 0, f"fluid density must be > 0 kg/m^3, got {self.density}")
        _require(self.gravity > 0, f"gravity must be > 0 m/s^2, got {self.gravity}")
        _require(
            len(self.current) == 3 and all(math.isfinite(c) for c in self.current),
            f"ocean current must be 3 finite numbers [m/s], got {self.current}",
        )


def _coefficient(default: float) -> Any:
    """A dimensionless coefficient of :class:`SlenderCylinder` (a finite number >= 0, checked
    by its ``__post_init__``) with its ``default``."""
    return field(default=default, metadata={"coefficient": True})


@dataclass(frozen=True)
class SlenderCylinder:
    """Strip-theory slender cylinder of docs/model.md (link frame at the proximal end)."""

    length: float
    radius: float
    added_mass_coefficient: float = _coefficient(1.0)
    surge_added_mass_ratio: float = _coefficient(0.2)
    drag_surge: float = _coefficient(0.2)
    drag_roll: float = _coefficient(0.1)
    drag_cross: float = _coefficient(0.5)
    linear_drag: float = _coefficient(0.1)
    linear_surge_ratio: float = _coefficient(0.1)
    linear_roll_ratio: float = _coefficient(0.1)

    def __post_init__(self) -> None:
        _require(self.length > 0, f"cylinder length must be > 0 m, got {self.length}")
        _require(self.radius > 0, f"cylinder radius must be > 0 m, got {self.radius}")
        for f in fields(self):
            if f.metadata.get("coefficient"):
                value = getattr(self, f.name)
                _require(value >= 0 and math.isfinite(value), f"{f.name} must be >= 0, got {value}")

    def added_mass(self, rho: float) -> np.ndarray:
        """M_A [kg, kg m, kg m^2] about the proximal end (docs/model.md, strip theory)."""
        l, ca = self.length, self.added_mass_coefficient
        c = rho * math.pi * self.radius**2 * ca
        m = np.zeros((6, 6))
        m[0, 0] = self.surge_added_mass_ratio * l
        m[1, 1] = m[2, 2] = l
        m[1, 5] = m[5, 1] = l**2 / 2
        m[2, 4] = m[4, 2] = -(l**2) / 2
        m[4, 4] = m[5, 5] = l**3 / 3
        return c * m

    def linear_damping(self, rho: float) -> np.ndarray:
        """D_L [N s/m, N s, N m s] about the proximal end; k = rho r l Cd_lin (1 m/s)."""
        l, r = self.length, self.radius
        k = rho * r * l * self.linear_drag
        d = np.zeros((6, 6))
        d[0, 0] = self.linear_surge_ratio
        d[1, 1] = d[2, 2] = 1.0
        d[3, 3] = self.linear_roll_ratio * r**2
        d[1, 5] = d[5, 1] = l / 2
        d[2, 4] = d[4, 2] = -l / 2
        d[4, 4] = d[5, 5] = l**2 / 3
        return k * d


@dataclass(frozen=True)
class MatrixDrag:
    """Explicit hydrodynamic matrices for a link of any shape (about the link origin)."""

    added_mass: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray


@dataclass(frozen=True)
class LinkHydrodynamics:
    """Hydrodynamic parameters of one link (Pinocchio frame ``name``), LOCAL frame [u v w p q r].

    ``volume`` [m^3] and ``center_of_buoyancy`` [m] give the buoyancy rho g V; ``added_mass``
    and ``linear_damping`` are 6x6 about the link origin; ``shape`` holds what the nonlinear
    drag d_N needs (a :class:`SlenderCylinder` or a :class:`MatrixDrag`).
    """

    name: str
    volume: float
    center_of_buoyancy: np.ndarray
    added_mass: np.ndarray
    linear_damping: np.ndarray
    shape: SlenderCylinder | MatrixDrag

    def __post_init__(self) -> None:
        where = f"link {self.name!r}"
        _require(self.volume >= 0, f"{where}: volume must be >= 0 m^3, got {self.volume}")
        _check_vector(self.center_of_buoyancy, 3, f"{where}: center_of_buoyancy [m]")
        for label, mat in (
            ("added_mass", self.added_mass),
            ("linear_damping", self.linear_damping),
        ):
            _check_symmetric_psd(mat, f"{where}: {label}")


@dataclass(frozen=True)
class HydroParameters:
    """Everything of the sidecar file: fluid, per-link hydrodynamics, thrusters."""

    fluid: FluidParameters
    links: dict[str, LinkHydrodynamics]
    thrusters: tuple[str, ...] = ()
    thrust_limit: float = math.inf
    source: str = "<python>"
    extra: dict[str, Any] = field(default_factory=dict)
    #: [actuators.dynamics]: lag and rate limits (None: the file gives none)
    actuator_dynamics: ActuatorDynamicsParameters | None = None

    def __post_init__(self) -> None:
        _require(self.thrust_limit > 0, f"thrust_limit must be > 0 N, got {self.thrust_limit}")

    def with_fluid(self, **changes: Any) -> HydroParameters:
        """A copy with fluid properties changed (e.g. ``current=(0.2, 0, 0)``)."""
        fluid = FluidParameters(**{**self.fluid.__dict__, **changes})
        return HydroParameters(
            fluid,
            self.links,
            self.thrusters,
            self.thrust_limit,
            self.source,
            self.extra,
            self.actuator_dynamics,
        )


def scale_hydrodynamics(
    hydro: HydroParameters,
    *,
    added_mass: float = 1.0,
    linear_damping: float = 1.0,
    nonlinear_drag: float = 1.0,
) -> HydroParameters:
    """A copy with every link's added mass M_A,k, linear damping D_L,k and nonlinear drag
    coefficients (slender cylinder: Cd_surge, Cd_roll, Cd_cross; matrices: the quadratic
    damping d) multiplied by the given factors (>= 0, dimensionless): model errors of a
    controller's model, or a plant whose drag differs from its description."""
    for name, factor in (
        ("added_mass", added_mass),
        ("linear_damping", linear_damping),
        ("nonlinear_drag", nonlinear_drag),
    ):
        _require(
            math.isfinite(factor) and factor >= 0,
            f"scale_hydrodynamics: {name} must be a finite factor >= 0, got {factor}",
        )
    links = {}
    for name, link in hydro.links.items():
        shape: SlenderCylinder | MatrixDrag
        if isinstance(link.shape, SlenderCylinder):
            shape = replace(
                link.shape,
                drag_surge=link.shape.drag_surge * nonlinear_drag,
                drag_roll=link.shape.drag_roll * nonlinear_drag,
                drag_cross=link.shape.drag_cross * nonlinear_drag,
            )
        else:
            shape = MatrixDrag(
                link.shape.added_mass * added_mass,
                link.shape.linear_damping * linear_damping,
                link.shape.quadratic_damping * nonlinear_drag,
            )
        links[name] = replace(
            link,
            added_mass=link.added_mass * added_mass,
            linear_damping=link.linear_damping * linear_damping,
            shape=shape,
        )
    return HydroParameters(
        hydro.fluid, links, hydro.thrusters, hydro.thrust_limit, hydro.source, hydro.extra
    )


def link_from_cylinder(
    name: str,
    cylinder: SlenderCylinder,
    rho: float,
    *,
    volume: float | None = None,
    center_of_buoyancy: np.ndarray | None = None,
) -> LinkHydrodynamics:
    """Per-link parameters of a slender cylinder: V = pi r^2 l, CoB at l/2 unless given."""
    vol = math.pi * cylinder.radius**2 * cylinder.length if volume is None else volume
    cob = (
        np.array([cylinder.length / 2, 0.0, 0.0])
        if center_of_buoyancy is None
        else np.asarray(center_of_buoyancy, dtype=float)
    )
    return LinkHydrodynamics(
        name, vol, cob, cylinder.added_mass(rho), cylinder.linear_damping(rho), cylinder
    )


def load_hydro_parameters(path: str | Path) -> HydroParameters:
    """Read and validate a sidecar file; every error names the file and the key."""
    reader = TomlReader(Path(path), ModelFileError, "hydrodynamic parameter file")
    doc = reader.doc
    reader.no_unknown(doc, _TOP_LEVEL, "top level")
    fmt = reader.get(doc, "format", str)
    if fmt != FORMAT:
        raise reader.fail(f"key 'format' must be {FORMAT!r}, got {fmt!r}")
    if "urdf" in doc:
        reader.get(doc, "urdf", str)  # the URDF this file belongs to (documentation only)
    fl = reader.table(doc, "fluid")
    reader.no_unknown(fl, _FLUID, "fluid")
    try:
        fluid = FluidParameters(
            density=reader.get(fl, "density", float, "fluid.density"),
            gravity=reader.get(fl, "gravity", float, "fluid.gravity"),
            current=tuple(reader.vector(fl, "current", 3, "fluid.current")),
        )
    except ParameterError as exc:
        raise reader.fail(f"[fluid]: {exc}") from exc
    act = reader.table(doc, "actuators")
    reader.no_unknown(act, _ACTUATORS, "actuators")
    thrusters = reader.get(act, "thrusters", list, "actuators.thrusters")
    if not all(isinstance(t, str) for t in thrusters):
        raise reader.fail("key 'actuators.thrusters' must be a list of frame names")
    repeated = sorted({t for t in thrusters if thrusters.count(t) > 1})
    if repeated:
        raise reader.fail(f"key 'actuators.thrusters' lists {repeated} more than once")
    thrust_limit = reader.get(act, "thrust_limit", float, "actuators.thrust_limit")
    if not thrust_limit > 0:
        raise reader.fail("key 'actuators.thrust_limit' must be > 0 N")
    dynamics = _actuator_dynamics(reader, act) if "dynamics" in act else None
    links = {}
    for name, tbl in reader.table(doc, "links").items():
        key = f"links.{name}"
        if not isinstance(tbl, dict):
            raise reader.fail(f"[{key}] must be a table")
        try:
            links[name] = _link(reader, name, tbl, fluid.density, key)
        except ParameterError as exc:
            raise reader.fail(f"[{key}]: {exc}") from exc
        except OverflowError as exc:  # e.g. radius**2 of a radius of 1e200 m
            raise reader.fail(f"[{key}]: numbers out of range ({exc})") from exc
    return HydroParameters(
        fluid,
        links,
        tuple(thrusters),
        thrust_limit,
        str(reader.path),
        actuator_dynamics=dynamics,
    )


def _actuator_dynamics(reader: TomlReader, act: dict) -> ActuatorDynamicsParameters:
    """The optional [actuators.dynamics] table (every key optional: no lag, no rate limit)."""
    tbl = reader.table(act, "dynamics", "actuators.dynamics")
    reader.no_unknown(tbl, _DYNAMICS | {"propeller"}, "actuators.dynamics")
    values = {
        key: reader.get(tbl, key, float, f"actuators.dynamics.{key}")
        for key in tbl
        if key != "propeller"
    }
    if "propeller" in tbl:  # the thrust-propeller speed map (used when a simulation asks)
        prop = reader.table(tbl, "propeller", "actuators.dynamics.propeller")
        reader.no_unknown(prop, set(_PROPELLER), "actuators.dynamics.propeller")
        for key in prop:
            values[_PROPELLER[key]] = reader.get(
                prop, key, float, f"actuators.dynamics.propeller.{key}"
            )
    try:
        return ActuatorDynamicsParameters(**values, source=str(reader.path))
    except ParameterError as exc:
        raise reader.fail(f"[actuators.dynamics]: {exc}") from exc


_TOP_LEVEL = {"format", "urdf", "fluid", "actuators", "links"}
_FLUID = set(FluidParameters.__dataclass_fields__)
_ACTUATORS = {"thrust_limit", "thrusters", "dynamics"}
_DYNAMICS = {
    "thruster_time_constant",
    "thruster_rate_limit",
    "joint_time_constant",
    "joint_rate_limit",
}
#: [actuators.dynamics.propeller] key -> ActuatorDynamicsParameters field
_PROPELLER = {
    "thrust_coefficient": "propeller_thrust_coefficient",
    "dead_band": "propeller_dead_band",
    "speed_rate_limit": "propeller_speed_rate_limit",
}
_COMMON = {"model", "volume", "center_of_buoyancy"}


def _link(r: TomlReader, name: str, tbl: dict, rho: float, key: str) -> LinkHydrodynamics:
    model = r.get(tbl, "model", str, f"{key}.model")
    volume = r.get(tbl, "volume", float, f"{key}.volume")
    cob = r.vector(tbl, "center_of_buoyancy", 3, f"{key}.center_of_buoyancy")
    if model == "slender_cylinder":
        names = list(SlenderCylinder.__dataclass_fields__)
        r.no_unknown(tbl, _COMMON | set(names), key)
        cyl = SlenderCylinder(**{n: r.get(tbl, n, float, f"{key}.{n}") for n in names})
        return link_from_cylinder(name, cyl, rho, volume=volume, center_of_buoyancy=cob)
    if model == "matrices":
        r.no_unknown(tbl, _COMMON | {"added_mass", "linear_damping", "quadratic_damping"}, key)
        ma = r.matrix(tbl, "added_mass", 6, f"{key}.added_mass")
        dl = r.matrix(tbl, "linear_damping", 6, f"{key}.linear_damping")
        dq = r.vector(tbl, "quadratic_damping", 6, f"{key}.quadratic_damping")
        if np.any(dq < 0):
            raise ParameterError(f"quadratic_damping must be >= 0, got {dq.tolist()}")
        return LinkHydrodynamics(name, volume, cob, ma, dl, MatrixDrag(ma, dl, dq))
    raise r.fail(f"key '{key}.model' must be 'slender_cylinder' or 'matrices', got {model!r}")


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ParameterError(message)


def _check_vector(value: np.ndarray, n: int, what: str) -> None:
    arr = np.asarray(value)
    _require(
        arr.shape == (n,) and bool(np.all(np.isfinite(arr))), f"{what} must be {n} finite numbers"
    )


def _check_symmetric_psd(mat: np.ndarray, what: str) -> None:
    arr = np.asarray(mat)
    _require(arr.shape == (6, 6), f"{what} must be 6x6, got shape {arr.shape}")
    _require(bool(np.all(np.isfinite(arr))), f"{what} has non-finite entries")
    scale = max(1.0, float(np.abs(arr).max()))
    _require(bool(np.allclose(arr, arr.T, atol=1e-12 * scale)), f"{what} must be symmetric")
    eig = np.linalg.eigvalsh((arr + arr.T) / 2)
    _require(eig.min() >= -1e-12 * scale, f"{what} must be positive semidefinite")
