"""The model doctor (``eelume check URDF_OR_NAME [SIDECAR]``): is a description sane?

:func:`check_model` loads a URDF (or a named robot, :mod:`eelume.model.robots`) with its
hydrodynamic sidecar and returns a :class:`DoctorReport`: one row per check, each ``ok``,
``warn`` (worth a look, not wrong) or ``FAIL`` (the model cannot be simulated or controlled
as it is), with the measured value and the reason. The checks:

* ``load``: the URDF (:func:`eelume.model.robot.check_urdf`) and the sidecar
  (:func:`eelume.model.hydro_params.load_hydro_parameters`: a non-PSD 6x6 added-mass or damping
  matrix fails here, naming the link); on a failure nothing else is checked;
* ``mass``, ``volume``: totals [kg], [m^3];
* ``weight vs buoyancy``: B / W = rho V / m; FAIL when |B / W - 1| > ``buoyancy_tolerance``;
* ``CoG vs CoB``: at the neutral pose, in the world frame [m]: horizontal offset (a static
  roll/pitch moment) and whether the CoB is above the CoG (warn if not: statically unstable);
* ``hydrodynamic links``: a body with mass but no ``[links.NAME]`` table FAILs; a sidecar
  table naming no frame FAILs; massless frames without parameters (thruster frames, sensors)
  are listed as fine;
* ``M SPD``: the smallest eigenvalue of M(q) (rigid body + added mass) over random states,
  FAIL if not > 1e-12 of the largest (a massless moving body without added mass);
* ``Mdot - 2C skew``: max |S + S^T| / max(|Mdot|, |C|) with S = Mdot - 2C, Mdot by central
  differences on the manifold (``pin.integrate``, step 1e-6) along random velocities; FAIL
  above 1e-6 (a correct model gives ~1e-9, the differencing error);
* ``thrusters``: the rank and the smallest singular value of the base block B[:6, :n_t] of the
  thruster matrix (LOCAL base frame, N -> [N, N m]) at the neutral pose and at ``pose``, and per
  base direction e_i the largest |tau_i| of a pure base force along e_i per unit thrust norm,
  1 / ||B^+ e_i||; FAIL if a floating base's rank is below 6, warn if sigma_min < 0.05
  (the Eelume's start pose of the paper's study: 0.025);
* ``joint limits``, ``actuator limits``: position limits of the 1-DoF joints, effort limits
  (warn: unlimited), the thrust limit.

The numbers come from the NumPy backend of :class:`~eelume.model.vehicle.VehicleModel` (no
code generation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from eelume.errors import EelumeError, ModelFileError, ParameterError
from eelume.model.hydro_params import HydroParameters, load_hydro_parameters
from eelume.model.robot import load_urdf_model
from eelume.model.robots import describe
from eelume.model.vehicle import VehicleModel

__all__ = ["BASE_DIRECTIONS", "DoctorCheck", "DoctorReport", "check_model", "pose_configuration"]

BASE_DIRECTIONS = ("x", "y", "z", "roll", "pitch", "yaw")
SKEW_TOLERANCE = 1e-6
SPD_TOLERANCE = 1e-12
FD_STEP = 1e-6
MAX_SAMPLES = 10_000  # random states of the M and Mdot - 2C checks
ILL_CONDITIONED = 0.05  # sigma_min of the base thruster block [N or N m per N]: warn below


@dataclass(frozen=True)
class DoctorCheck:
    """One row of the doctor's table: ``status`` is "ok", "warn" or "FAIL"."""

    name: str
    status: str
    value: str
    reason: str = ""


@dataclass
class DoctorReport:
    """The result of :func:`check_model`: the rows in order, and what was loaded."""

    urdf: str
    sidecar: str
    checks: list[DoctorCheck] = field(default_factory=list)

    @property
    def failures(self) -> list[DoctorCheck]:
        """The checks that failed."""
        return [c for c in self.checks if c.status == "FAIL"]

    @property
    def ok(self) -> bool:
        """True if no check failed."""
        return not self.failures

    def add(self, name: str, status: str, value: str, reason: str = "") -> None:
        """Record one check."""
        self.checks.append(DoctorCheck(name, status, value, reason))

    def row(self, name: str) -> DoctorCheck:
        """The (first) row called ``name``; KeyError if there is none."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def table(self) -> str:
        """The report as a fixed-width text table (one line per check, reasons indented)."""
        width = max([len(c.name) for c in self.checks] + [5])
        lines = [f"model doctor: {self.urdf}", f"      sidecar: {self.sidecar}", ""]
        lines.append(f"{'check':<{width}}  status  value")
        lines.append(f"{'-' * width}  ------  -----")
        for c in self.checks:
            lines.append(f"{c.name:<{width}}  {c.status:<6}  {c.value}")
            if c.reason:
                lines.append(f"{'':<{width}}          -> {c.reason}")
        n = len(self.failures)
        lines.append("")
        lines.append("result: OK" if n == 0 else f"result: {n} check(s) FAILED")
        return "\n".join(lines)


def pose_configuration(model: pin.Model, joint_angles: Sequence[float]) -> np.ndarray:
    """q with the base at the origin (identity attitude) and the joints at ``joint_angles``
    [rad], one per joint velocity after the base: q = integrate(neutral, [0_6; angles]) (a
    continuous joint gets (cos, sin) of its angle)."""
    floating = model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer"
    n_base = 6 if floating else 0
    angles = np.asarray(joint_angles, dtype=float)
    if angles.shape != (model.nv - n_base,):
        raise ModelFileError(
            f"pose: model {model.name!r} has {model.nv - n_base} joint velocities, "
            f"got {angles.size} angles"
        )
    if not np.all(np.isfinite(angles)):
        bad = np.flatnonzero(~np.isfinite(angles)).tolist()
        raise ParameterError(f"pose: joint angle(s) at indices {bad} are not finite: {angles}")
    v = np.concatenate([np.zeros(n_base), angles])
    q = pin.integrate(model, pin.neutral(model), v)
    for j in range(2 if floating else 1, model.njoints):
        i, lo, hi = model.idx_qs[j], model.lowerPositionLimit, model.upperPositionLimit
        if model.nqs[j] == 1 and not lo[i] - 1e-9 <= q[i] <= hi[i] + 1e-9:
            raise ParameterError(
                f"pose: joint {model.names[j]!r} at {q[i]:.6g} rad ({math.degrees(q[i]):.6g} deg) "
                f"is outside its limits [{lo[i]:.6g}, {hi[i]:.6g}] rad ([{math.degrees(lo[i]):.4g}"
                f", {math.degrees(hi[i]):.4g}] deg)"
            )
    return q


def check_model(
    urdf_or_name: str | Path,
    sidecar: str | Path | None = None,
    *,
    pose: Sequence[float] | None = None,
    samples: int = 5,
    seed: int = 0,
    buoyancy_tolerance: float = 0.05,
) -> DoctorReport:
    """Run every check of the module doc; ``pose``: joint angles [rad] of the second pose of
    the thruster check (:func:`pose_configuration`: finite, within the joint limits);
    ``samples`` random states (at most :data:`MAX_SAMPLES`, seeded by ``seed`` >= 0) for M
    and Mdot - 2C. ParameterError for an argument out of range (before any check)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise ParameterError(f"samples must be an integer in [1, {MAX_SAMPLES}], got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    if not (isinstance(buoyancy_tolerance, (int, float)) and buoyancy_tolerance >= 0):
        raise ParameterError(
            f"buoyancy_tolerance must be a number >= 0 (the largest accepted |B/W - 1|), got "
            f"{buoyancy_tolerance!r}"
        )
    report = DoctorReport(str(urdf_or_name), "" if sidecar is None else str(sidecar))
    try:
        urdf, hydro_path = describe(urdf_or_name, sidecar)
        report.urdf, report.sidecar = str(urdf), str(hydro_path)
        model = load_urdf_model(urdf, floating=True)
        hydro = load_hydro_parameters(hydro_path)
    except EelumeError as exc:
        report.add("load", "FAIL", "not loaded", str(exc))
        return report
    report.add("load", "ok", f"nq = {model.nq}, nv = {model.nv}, {len(hydro.links)} links")
    q_pose = None if pose is None else pose_configuration(model, pose)  # ParameterError
    _mass_and_buoyancy(report, model, hydro, buoyancy_tolerance)
    if not _coverage(report, model, hydro):
        return report
    try:
        vehicle = VehicleModel(model, hydro, backend="numpy")
    except EelumeError as exc:
        report.add("model", "FAIL", "not built", str(exc))
        return report
    rng = np.random.default_rng(seed)
    states = [_random_state(model, rng) for _ in range(samples)]
    _spd(report, vehicle, states)
    _skew(report, vehicle, states)
    _thrusters(report, vehicle, q_pose)
    _limits(report, vehicle, hydro)
    return report


# ------------------------------------------------------------------------------ the checks
def _mass_and_buoyancy(
    report: DoctorReport, model: pin.Model, hydro: HydroParameters, tolerance: float
) -> None:
    mass = sum(model.inertias[j].mass for j in range(1, model.njoints))
    volume = sum(link.volume for link in hydro.links.values())
    rho, g = hydro.fluid.density, hydro.fluid.gravity
    report.add("mass", "ok" if mass > 0 else "FAIL", f"{mass:.4g} kg", "" if mass > 0 else "0 kg")
    report.add("volume", "ok", f"{volume:.4g} m^3 (rho = {rho:g} kg/m^3)")
    weight, buoyancy = mass * g, rho * volume * g
    ratio = buoyancy / weight if weight > 0 else math.inf
    bad = not abs(ratio - 1) <= tolerance
    report.add(
        "weight vs buoyancy",
        "FAIL" if bad else "ok",
        f"W = {weight:.4g} N, B = {buoyancy:.4g} N, B/W = {ratio:.4f}",
        f"|B/W - 1| = {abs(ratio - 1):.3g} exceeds the tolerance {tolerance:g} (the vehicle "
        "sinks or surfaces; check the volumes, the masses and the density)"
        if bad
        else "",
    )
    data = model.createData()
    q = pin.neutral(model)
    pin.centerOfMass(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    cog = data.com[0]
    if volume > 0:
        cob = sum(
            link.volume * (data.oMf[model.getFrameId(name)].act(link.center_of_buoyancy))
            for name, link in hydro.links.items()
            if model.existFrame(name)
        ) / max(volume, 1e-300)
        offset = cob - cog
        horizontal = float(np.linalg.norm(offset[:2]))
        above = offset[2] > 1e-9
        report.add(
            "CoG vs CoB",
            "ok" if above else "warn",
            f"CoB - CoG = [{offset[0]:+.4f}, {offset[1]:+.4f}, {offset[2]:+.4f}] m (world, "
            f"neutral pose): {1e3 * horizontal:.1f} mm horizontal",
            ""
            if above
            else (
                "the CoB coincides with the CoG: no restoring moment in roll/pitch"
                if offset[2] > -1e-9
                else "the CoB is below the CoG: statically unstable in roll/pitch"
            ),
        )


def _coverage(report: DoctorReport, model: pin.Model, hydro: HydroParameters) -> bool:
    """Rows for the links with and without parameters; False if one FAILs."""
    unknown = [name for name in hydro.links if not model.existFrame(name)]
    covered = {
        model.frames[model.getFrameId(n)].parentJoint for n in hydro.links if n not in unknown
    }
    missing: list[str] = []
    massless: list[str] = []
    for j in range(1, model.njoints):
        bodies = [
            f.name for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY
        ]
        if j in covered:
            continue
        (missing if model.inertias[j].mass > 0 else massless).append(
            f"{model.names[j]} ({', '.join(bodies)}, {model.inertias[j].mass:.4g} kg)"
        )
    without = sorted(
        f.name for f in model.frames if f.type == pin.FrameType.BODY and f.name not in hydro.links
    )
    ok = not (unknown or missing)
    reasons = []
    if missing:
        reasons.append(f"bodies with mass but no [links.NAME] table: {'; '.join(missing)}")
    if unknown:
        reasons.append(f"sidecar tables naming no frame of the model: {unknown}")
    if massless:
        reasons.append(f"massless moving bodies without parameters: {'; '.join(massless)}")
    report.add(
        "hydrodynamic links",
        "ok" if ok and not massless else ("warn" if ok else "FAIL"),
        f"{len(hydro.links) - len(unknown)} with parameters; {len(without)} frames without "
        f"(fixed to a covered body: {', '.join(without[:4])}{', ...' if len(without) > 4 else ''})",
        "; ".join(reasons),
    )
    return ok


def _random_state(model: pin.Model, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """q = integrate(neutral, w) for a random w (base within ~1 m, any attitude), 1-DoF joints
    clipped into their limits; v of unit scale."""
    q = pin.integrate(model, pin.neutral(model), rng.uniform(-np.pi, np.pi, model.nv))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq == 1:
            i = joint.idx_q
            q[i] = np.clip(q[i], model.lowerPositionLimit[i], model.upperPositionLimit[i])
    return q, rng.standard_normal(model.nv)


def _spd(report: DoctorReport, vehicle: VehicleModel, states: list) -> None:
    worst, scale = math.inf, 0.0
    for q, v in states:
        eig = np.linalg.eigvalsh(vehicle.terms(q, v).M)
        worst, scale = min(worst, float(eig[0])), max(scale, float(eig[-1]))
    bad = not worst > SPD_TOLERANCE * scale
    report.add(
        "M SPD",
        "FAIL" if bad else "ok",
        f"eigenvalues in [{worst:.3g}, {scale:.3g}] over {len(states)} random states",
        "M is not positive definite: a moving body without mass or added mass (give every "
        "moving link a [links.NAME] table), or a wrong inertia"
        if bad
        else "",
    )


def _skew(report: DoctorReport, vehicle: VehicleModel, states: list) -> None:
    model, worst = vehicle.model, 0.0
    for q, v in states:
        t = vehicle.terms(q, v)
        plus = vehicle.terms(pin.integrate(model, q, FD_STEP * v), v).M
        minus = vehicle.terms(pin.integrate(model, q, -FD_STEP * v), v).M
        M_dot = (plus - minus) / (2 * FD_STEP)
        S = M_dot - 2 * t.C
        scale = max(float(np.abs(M_dot).max()), float(np.abs(t.C).max()), 1e-300)
        worst = max(worst, float(np.abs(S + S.T).max()) / scale)
    bad = not worst <= SKEW_TOLERANCE
    report.add(
        "Mdot - 2C skew",
        "FAIL" if bad else "ok",
        f"max |S + S^T| / max(|Mdot|, |C|) = {worst:.2g} over {len(states)} random states",
        f"above {SKEW_TOLERANCE:g}: C is not consistent with M (passivity lost)" if bad else "",
    )


def _thrusters(report: DoctorReport, vehicle: VehicleModel, q_pose: np.ndarray | None) -> None:
    n_t = len(vehicle.thruster_names)
    poses = [("neutral", vehicle.neutral())]
    if q_pose is not None:
        poses.append(("pose", q_pose))
    for label, q in poses:
        name = f"thrusters ({label})"
        if not vehicle.floating:
            report.add(name, "ok", "fixed base: no base block")
            continue
        B = vehicle.actuator_matrix(q)[:6, :n_t]
        sv = np.linalg.svd(B, compute_uv=False) if n_t else np.zeros(1)
        rank = int(np.sum(sv > 1e-9 * max(float(sv.max()), 1e-300))) if n_t else 0
        authority = _authority(B)
        per_dir = ", ".join(f"{d} {a:.3g}" for d, a in zip(BASE_DIRECTIONS, authority, strict=True))
        bad = rank < 6
        ill = not bad and float(sv.min()) < ILL_CONDITIONED
        missing = [d for d, a in zip(BASE_DIRECTIONS, authority, strict=True) if a < 1e-9]
        report.add(
            name,
            "FAIL" if bad else ("warn" if ill else "ok"),
            f"{n_t} thrusters, rank {rank}, sigma_min {float(sv.min()):.3g}; per direction "
            f"1/||B+ e_i||: {per_dir}",
            f"rank {rank} < 6: the thrusters cannot produce every base force; missing "
            f"directions: {missing}"
            if bad
            else (
                f"sigma_min < {ILL_CONDITIONED:g}: ill-conditioned (clipped thrusts turn tau "
                "away from the command)"
                if ill
                else ""
            ),
        )


def _authority(B: np.ndarray) -> np.ndarray:
    """Per base direction e_i: the largest tau_i of a pure force along e_i per unit thrust
    norm, 1 / ||B^+ e_i|| (0 where e_i is not in the range of B)."""
    out = np.zeros(6)
    if B.size == 0:
        return out
    pinv = np.linalg.pinv(B, rcond=1e-9)
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1.0
        u = pinv @ e
        if np.linalg.norm(B @ u - e) < 1e-6:
            out[i] = 1.0 / float(np.linalg.norm(u))
    return out


def _limits(report: DoctorReport, vehicle: VehicleModel, hydro: HydroParameters) -> None:
    model = vehicle.model
    rows, unlimited = [], []
    for j in range(2 if vehicle.floating else 1, model.njoints):
        joint = model.joints[j]
        effort = float(model.effortLimit[joint.idx_v])
        if joint.nq == 1:
            lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
            rows.append(f"{model.names[j]} [{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg")
        else:
            rows.append(f"{model.names[j]} continuous")
        if not math.isfinite(effort):
            unlimited.append(model.names[j])
    report.add("joint limits", "ok", "; ".join(rows) if rows else "no joints")
    efforts = [float(x) for x in vehicle.actuator_limits[len(vehicle.thruster_names) :]]
    report.add(
        "actuator limits",
        "warn" if unlimited else "ok",
        f"thrust {hydro.thrust_limit:g} N; "
        + (
            "joint efforts "
            + ", ".join("inf" if not math.isfinite(e) else f"{e:g}" for e in efforts)
            + " N m"
            if efforts
            else "no joint motors"
        ),
        f"joints without an effort limit (URDF <limit effort>): {unlimited}" if unlimited else "",
    )
