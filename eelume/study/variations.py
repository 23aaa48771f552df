"""What a robustness study varies beyond the paper's scenario: three optional tables.

``[plant]`` -- the true vehicle differs from its description::

    drag_scale = 1.0             # factor on every nonlinear drag coefficient, [0, 10]
    current_speed_m_s = 0.0      # constant ocean current, world frame [m/s], [0, 5]
    current_heading_deg = 0.0    # its direction in the world x-y plane, from +x towards +y
    current_elevation_deg = 0.0  # its angle above the x-y plane (+ up), [-90, 90]

  The plant's hydrodynamics then act on the relative velocity nu_r,k = nu_k - [R_k^T v_c; 0]
  of every link (``VehicleModel``, module doc; both backends). The controller's model never
  sees the current (it is not measured) nor the drag error.

``[model_errors]`` -- per-term errors of the controller's model, on top of
``controller_model.inertia_scale`` (which scales M and C as a whole)::

    rigid_body_inertia_scale = 1.0  # M_RB, C_RB and the joint armature, [0.1, 10]
    added_mass_scale = 1.0          # M_A, C_A (and the added-mass part of tau_current), [0, 10]
    linear_damping_scale = 1.0      # D_L, [0, 10]

  so that the controller uses M = s (r M_RB + a M_A), C = s (r C_RB + a C_A), D_L = d D_L
  (s = inertia_scale, r, a, d the factors above).

``[disturbance]`` -- a generalized force added in the plant, eq. (1)'s tau_ext (Theorem 3)::

    generalized_force = [...]    # nv numbers [N, N m]: base force and moment in the body frame
                                 # (as zeta), then joint torques
    amplitude = [...]            # optional, nv numbers: a bounded time-varying part
    frequency_Hz = 0.0           # of the sinusoid, [0, 1000]
    scale = 1.0                  # factor on both, [-1e6, 1e6] (what a sweep over L varies)

  tau_d(t) = scale (generalized_force + amplitude sin(2 pi f t)).

Every key is optional within its table; every error names the file and the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eelume.errors import ScenarioError
from eelume.model.hydro_params import scale_hydrodynamics
from eelume.model.vehicle import VehicleModel
from eelume.toml_reader import TomlReader

__all__ = [
    "Disturbance",
    "ModelErrors",
    "PlantVariation",
    "controller_model",
    "parse_disturbance",
    "parse_model_errors",
    "parse_plant",
    "plant_model",
]

TABLES = ("plant", "model_errors", "disturbance")


@dataclass(frozen=True)
class PlantVariation:
    """The ``[plant]`` table: drag coefficient factor and a constant ocean current."""

    drag_scale: float = 1.0
    current_speed: float = 0.0  # m/s
    current_heading: float = 0.0  # rad, from world +x towards +y
    current_elevation: float = 0.0  # rad, above the world x-y plane

    @property
    def current(self) -> tuple[float, float, float]:
        """v_c in the world frame [m/s]."""
        c, h, e = self.current_speed, self.current_heading, self.current_elevation
        return (c * math.cos(e) * math.cos(h), c * math.cos(e) * math.sin(h), c * math.sin(e))


@dataclass(frozen=True)
class ModelErrors:
    """The ``[model_errors]`` table: factors on the controller model's terms."""

    rigid_body_inertia_scale: float = 1.0
    added_mass_scale: float = 1.0
    linear_damping_scale: float = 1.0


@dataclass(frozen=True)
class Disturbance:
    """The ``[disturbance]`` table: tau_d(t) = scale (force + amplitude sin(2 pi f t)) [N, N m]."""

    force: np.ndarray
    amplitude: np.ndarray
    frequency: float = 0.0  # Hz
    scale: float = 1.0

    def at(self, t: float) -> np.ndarray:
        """tau_d(t) (nv,)."""
        if self.frequency == 0.0 or not np.any(self.amplitude):
            return self.scale * self.force
        return self.scale * (
            self.force + self.amplitude * math.sin(2 * math.pi * self.frequency * t)
        )

    def callback(self) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray]:
        """tau_ext(t, q, v) for :class:`~eelume.sim.simulator.Simulator`."""
        return lambda t, q, v: self.at(t)

    @property
    def active(self) -> bool:
        """False if tau_d is zero at all times (then the plant gets no external force)."""
        return bool(self.scale != 0.0 and (np.any(self.force) or np.any(self.amplitude)))


#: the keys of the optional [plant] table -> their (low, high) range
_PLANT_RANGES = {
    "drag_scale": (0.0, 10.0),
    "current_speed_m_s": (0.0, 5.0),
    "current_heading_deg": (-360.0, 360.0),
    "current_elevation_deg": (-90.0, 90.0),
}
#: the keys of the optional [model_errors] table -> their (low, high) range
_MODEL_ERRORS_RANGES = {
    "rigid_body_inertia_scale": (0.1, 10.0),
    "added_mass_scale": (0.0, 10.0),
    "linear_damping_scale": (0.0, 10.0),
}


def _numbers(
    r: TomlReader, doc: dict, table: str, ranges: dict[str, tuple[float, float]]
) -> dict[str, float]:
    """The numbers of the optional table ``table`` of ``doc`` by key, each within its
    (low, high) of ``ranges`` (the only keys allowed); {} when the table is absent."""
    if table not in doc:
        return {}
    tbl = r.table(doc, table)
    r.no_unknown(tbl, set(ranges), table)
    return {
        key: r.number(tbl, key, f"{table}.{key}", low=low, high=high)
        for key, (low, high) in ranges.items()
        if key in tbl
    }


def parse_plant(r: TomlReader, doc: dict) -> PlantVariation:
    """The optional ``[plant]`` table (module doc)."""
    values = _numbers(r, doc, "plant", _PLANT_RANGES)
    return PlantVariation(
        drag_scale=values.get("drag_scale", 1.0),
        current_speed=values.get("current_speed_m_s", 0.0),
        current_heading=math.radians(values.get("current_heading_deg", 0.0)),
        current_elevation=math.radians(values.get("current_elevation_deg", 0.0)),
    )


def parse_model_errors(r: TomlReader, doc: dict) -> ModelErrors:
    """The optional ``[model_errors]`` table (module doc)."""
    return ModelErrors(**_numbers(r, doc, "model_errors", _MODEL_ERRORS_RANGES))


def parse_disturbance(r: TomlReader, doc: dict, nv: int) -> Disturbance | None:
    """The optional ``[disturbance]`` table (module doc); ``nv``: the robot's velocity size."""
    if "disturbance" not in doc:
        return None
    tbl = r.table(doc, "disturbance")
    r.no_unknown(tbl, {"generalized_force", "amplitude", "frequency_Hz", "scale"}, "disturbance")
    force = r.vector(tbl, "generalized_force", nv, "disturbance.generalized_force")
    amplitude = (
        r.vector(tbl, "amplitude", nv, "disturbance.amplitude")
        if "amplitude" in tbl
        else np.zeros(nv)
    )
    frequency = (
        r.number(tbl, "frequency_Hz", "disturbance.frequency_Hz", low=0.0, high=1000.0)
        if "frequency_Hz" in tbl
        else 0.0
    )
    if np.any(amplitude) and frequency == 0.0:
        raise r.fail("key 'disturbance.amplitude' needs 'disturbance.frequency_Hz' > 0")
    scale = (
        r.number(tbl, "scale", "disturbance.scale", low=-1e6, high=1e6) if "scale" in tbl else 1.0
    )
    if np.max(np.abs(scale * (np.abs(force) + np.abs(amplitude))), initial=0.0) > 1e6:
        raise r.fail("[disturbance]: |scale * (generalized_force + amplitude)| exceeds 1e6 N")
    return Disturbance(force=force, amplitude=amplitude, frequency=frequency, scale=scale)


def plant_model(nominal: VehicleModel, variation: PlantVariation) -> VehicleModel:
    """The true plant: ``nominal`` with its drag coefficients scaled and the current set."""
    if variation == PlantVariation():
        return nominal
    hydro = nominal.hydro
    if hydro is None:
        raise ScenarioError(
            f"[plant]: the robot {nominal.name!r} has no hydrodynamic parameters to vary"
        )
    hydro = scale_hydrodynamics(hydro, nonlinear_drag=variation.drag_scale)
    return nominal.replace(hydro=hydro.with_fluid(current=variation.current))


def controller_model(
    nominal: VehicleModel, inertia_scale: float, nonlinear_drag: bool, errors: ModelErrors
) -> VehicleModel:
    """The controller's model of ``nominal`` (no current, nominal drag): M = s (r M_RB + a M_A),
    C likewise, D_L scaled by d (module doc)."""
    e = errors
    if e == ModelErrors():
        return nominal.replace(inertia_scale=inertia_scale, nonlinear_drag=nonlinear_drag)
    hydro = nominal.hydro
    if hydro is None:
        raise ScenarioError(
            f"[model_errors]: the robot {nominal.name!r} has no hydrodynamic parameters"
        )
    r = e.rigid_body_inertia_scale
    hydro = scale_hydrodynamics(
        hydro, added_mass=e.added_mass_scale / r, linear_damping=e.linear_damping_scale
    )
    return nominal.replace(
        hydro=hydro, inertia_scale=inertia_scale * r, nonlinear_drag=nonlinear_drag
    )
