"""Closed-loop simulation tests: items (a)-(e) of "Closed loop, exact controller model,
...", the decoupled dynamics (18) along the simulated motion, and the same on the Panda.

Common setup of every run:
- continuous-time control: ``Simulator(continuous=True)``, the controller at every RK4 stage;
- exact controller model: the controller gets the plant object itself, nonlinear drag off
  (``VehicleModel.eelume(nonlinear_drag=False)``; the Panda is dry: no hydrodynamics at all);
- no disturbance (but the constant end-effector force of (e)); ``actuation="direct"``: tau is
  applied as is, no allocation, no saturation;
- away from singularities: every test asserts that cond(Jbar) and sigma_min(Jbar_i) stay bounded.

Robots: the Eelume (14 DoF: end-effector position 3 > orientation 3 > joints 8) and
example-robot-data's Panda, fingers locked (7 DoF: tcp position 3 > orientation 3 > joint 3).

Gains are "inertia-shaped": K_i = k_i Mbar_i(q_ref), D_i = d_i Mbar_i(q_ref) (q_ref: reference
configuration, at rest), so that near q_ref each closed loop (38)/(40) has the rates of the scalar
s^2 + d s + k whatever the robot and the task units. Level 1 is the same in every run, and stiff: a
force f leaking into it would show as |x~1| ~ |f| / (432 Mbar_1), 1e-4 m per N on the Eelume. The
lower levels get one of two very different sets ("whatever the lower levels' gains"):
"overdamped" (zeta 1.15, real rates) and "underdamped" (zeta 0.5, level 3 2.4x stiffer, 2-4x
larger lambda). K_S,i = KAPPA lambda_min(Mbar_i(q_ref)) I, so that the slope of the smoothed sign,
K_S / (eps Mbar) <= KAPPA / eps = 50 1/s, is resolved by RK4 at the paper's eps = 0.01 (the
paper's K_S = 20 would need dt < 0.15 ms).

Scenarios (each simulation runs once per session, cached):
- "priority": task 1 starts at zero error and tracks a quintic move, the lower tasks start far
  from their references: (a), (d);
- "transient": every task starts with an error, constant references: (b), (c), (18);
- "compliance": at rest at the reference, a constant force F at the end-effector: (e).

Numerical error model (measured while writing these tests; the tolerances rest on it). The logged
states are RK4 samples. An identity that holds exactly in continuous time, checked with a 7-point
central difference (error h^6/140 |y^(7)|) of the logged samples, shows two residuals:
(i) FD truncation, largest in the first ~0.1 s, where the fast modes of every level are excited
(it grows 5-60x when the FD step is doubled), and (ii) the RK4 "modified-equation" error of the
logged trajectory, independent of the FD step and scaling as dt^4 (measured: 16.8x smaller when dt
goes from 10 to 5 ms). (ii) is also why task 1 "at zero error" shows 1e-8 .. 3e-7 m and not 0: the
integration error of the lower levels' motion (test_strict_priority_error_is_integration_error).
Every closed-loop mode stays inside RK4's stability region with margin (``_assert_resolved``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
import scipy.optimize as so

from controllers import (
    ConstantReference,
    LevelGains,
    ProjectorChain,
    QuinticReference,
    TaskPriorityController,
)
from eelume.model.vehicle import VehicleModel
from eelume.sim.simulator import Simulator
from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

LAWS = ("impedance", "sliding", "sliding_mode")
ROBOTS = ("eelume", "panda")
LOWER_SETS = ("overdamped", "underdamped")
EPS = 0.01  # paper's sgn(s) ~ s / (|s| + eps)
KAPPA = 0.5  # K_S,i = KAPPA lambda_min(Mbar_i(q_ref)): K_S/(eps Mbar) <= KAPPA/EPS = 50 1/s

# (d_i, k_i, lambda_i) of the inertia-shaped gains (module docstring). Level 1, the same in every
# run: impedance rates 12 and 36 1/s, sliding 18.8 and 33.2 1/s.
LEVEL1 = (48.0, 432.0, 4.0)
LOWER = {
    # zeta 1.15: level 2 impedance rates 6, 18 (sliding 9.4, 16.6), level 3 3, 9 (sliding 4.7, 8.3)
    "overdamped": ((24.0, 108.0, 2.0), (12.0, 27.0, 1.0)),
    # zeta 0.5: level 2 omega 10, level 3 omega 8 (2.4x stiffer), lambda 4. With zeta 0.3 the
    # impedance law's level 2 swings so hard that its top-down term (-gamma_3) throws the Eelume's
    # joints 2.9 rad away, and they have not converged after 2 s (task 1 still stays < 1e-6 m).
    "underdamped": ((10.0, 100.0, 4.0), (8.0, 64.0, 4.0)),
}

RESOLVED = 1.5  # max closed-loop rate * dt (RK4 is stable to 2.78), see _assert_resolved
DT = 0.005  # [s] RK4 step of "priority" and "transient" (see _assert_resolved)
DT_COMPLIANCE = 0.01  # [s] the compliance runs move slowly (|v| < 0.3)
T_PRIORITY = 2.0  # [s]; task 1 moves during the first half
T_TRANSIENT = 1.0  # [s]; level 1 reaches ~1e-7 of its initial error
T_COMPLIANCE = 1.5  # [s]; level 1's slowest rate is 12 1/s: e^(-18) of the transient is left


# ---------------------------------------------------------------------------------------- robots
@dataclass(frozen=True)
class Robot:
    name: str
    plant: VehicleModel
    stack: TaskStack
    frame: str  # end-effector frame of tasks 1 and 2
    q_ref: np.ndarray
    x_ref: tuple[np.ndarray, ...]  # task values at q_ref (the constant references)
    Mbar0: tuple[np.ndarray, ...]  # Mbar_i(q_ref, 0)
    q_priority: np.ndarray  # "priority": lower tasks far from x_ref
    move: np.ndarray  # "priority": task-1 displacement [m]
    q_transient: np.ndarray  # "transient": every task off
    force: np.ndarray  # "compliance": world-frame force at the end-effector [N]


def _stack(model: pin.Model, frame: str, R_ref: np.ndarray, joints: JointTask) -> TaskStack:
    return TaskStack(
        model,
        [
            FramePositionTask(frame, name="position"),
            FrameOrientationRPYTask(frame, R_ref=R_ref, name="orientation"),
            joints,
        ],
        build="function",
    )


def _chain(plant, stack, q, v=None) -> ProjectorChain:
    v = np.zeros(plant.nv) if v is None else v
    terms, state = plant.terms(q, v), stack.evaluate(q, v)
    return ProjectorChain(terms.M, terms.C, terms.D_L, state.J, state.Jdot, v)


def _finish(name, plant, stack, frame, q_ref, q_priority, move, q_transient, force) -> Robot:
    x_ref = tuple(np.array(x) for x in stack.evaluate(q_ref, np.zeros(plant.nv)).x)
    Mbar0 = tuple(0.5 * (B + B.T) for B in _chain(plant, stack, q_ref).Mbar_blocks)
    return Robot(
        name, plant, stack, frame, q_ref, x_ref, Mbar0, q_priority, move, q_transient, force
    )


def _eelume() -> Robot:
    plant = VehicleModel.eelume(nonlinear_drag=False)
    m = plant.model
    q_ref = pin.neutral(m)
    q_ref[7:] = np.where(np.arange(8) % 2 == 1, np.pi / 4, 0.0)  # y-joints 45 deg, z-joints 0
    data = m.createData()
    pin.framesForwardKinematics(m, data, q_ref)
    R_ref = data.oMf[m.getFrameId("end_effector")].rotation.copy()
    stack = _stack(m, "end_effector", R_ref, JointTask.all_joints(m))
    # priority: base moved and turned by ~0.3 rad, joints off by 15-20 deg
    q_pri = q_ref.copy()
    q_pri[:3] += [0.3, -0.2, 0.25]
    q_pri[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.15, 0.25)).coeffs()
    q_pri[7:] += np.deg2rad([20, -15, -20, 15, 15, -20, -15, 20])
    # transient: moderate errors (0.16 m, 0.19 rad, 0.15 rad); with level 1's fast gains the study's
    # 0.25 m offsets drive the joints beyond 10 rad/s and the arm into a singularity.
    q_tr = q_ref.copy()
    q_tr[:3] += [0.05, -0.04, 0.03]
    q_tr[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.03, -0.02, 0.04)).coeffs()
    q_tr[7:] += np.deg2rad([3, -3, 3, 3, -3, 3, -3, 3])
    return _finish(
        "eelume",
        plant,
        stack,
        "end_effector",
        q_ref,
        q_pri,
        np.array([0.1, -0.05, 0.05]),
        q_tr,
        np.array([60.0, -40.0, 50.0]),
    )


def _panda() -> Robot:
    import example_robot_data as erd

    full = erd.load("panda").model
    fingers = [full.getJointId(f"panda_finger_joint{i}") for i in (1, 2)]
    model = pin.buildReducedModel(full, fingers, pin.neutral(full))
    plant = VehicleModel(model, None, name="panda")  # dry, fixed base: M, C, g, joint motors
    frame = "panda_hand_tcp"
    q_ref = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
    data = model.createData()
    fid = model.getFrameId(frame)
    pin.framesForwardKinematics(model, data, q_ref)
    p_ref, R_ref = data.oMf[fid].translation.copy(), data.oMf[fid].rotation.copy()
    stack = _stack(model, frame, R_ref, JointTask(["panda_joint3"], name="joint3"))
    # priority: joint 3 off by 25 deg and joint 7 by -40 deg, then the tcp brought back to p_ref by
    # Gauss-Newton on joints 1, 2, 4 (orientation error 0.6 rad, joint-3 error 0.44 rad). Perturbing
    # the other wrist joints as well turns the light axis of Mbar_2 (eigenvalues 0.004-0.5) away
    # from that of Mbar_2(q_ref), and the gains shaped at q_ref become stiff (rates > 500 1/s).
    q_pri = q_ref + np.deg2rad([0, 0, 25, 0, 0, 0, -40])
    free = np.array([0, 1, 3])
    for _ in range(30):
        pin.framesForwardKinematics(model, data, q_pri)
        e = data.oMf[fid].translation - p_ref
        J = pin.computeFrameJacobian(model, data, q_pri, fid, pin.LOCAL_WORLD_ALIGNED)[:3, free]
        q_pri[free] -= np.linalg.lstsq(J, e, rcond=None)[0]
    assert np.linalg.norm(e) < 1e-12
    # transient: small enough that the gains shaped at q_ref stay resolvable (the Panda's
    # orientation Mbar_2 has eigenvalues 0.004-0.5 and turns quickly with the wrist)
    q_tr = q_ref + np.deg2rad([5, -5, 8, 5, -8, 5, 5])
    return _finish(
        "panda",
        plant,
        stack,
        frame,
        q_ref,
        q_pri,
        np.array([0.05, -0.04, 0.03]),
        q_tr,
        np.array([10.0, -8.0, 6.0]),
    )


@functools.cache
def robot(name: str) -> Robot:
    return {"eelume": _eelume, "panda": _panda}[name]()


def _shaped(Mbar0: np.ndarray, d: float, k: float, lam: float) -> LevelGains:
    return LevelGains(
        K=k * Mbar0, D=d * Mbar0, Lambda=lam, K_S=KAPPA * float(np.linalg.eigvalsh(Mbar0)[0])
    )


def gains(rb: Robot, lower: str) -> list[LevelGains]:
    shapes = (LEVEL1, *LOWER[lower])
    return [_shaped(M, *p) for M, p in zip(rb.Mbar0, shapes, strict=True)]


# ---------------------------------------------------------------------------------- simulation
class LoggingController(TaskPriorityController):
    """The controller under test, whose per-step diagnostics also carry the chain it used
    (Mbar, mu, delta, Jbar^-1, v = Jbar zeta) for the checks of (c), (b) and (18)."""

    def diagnostics(self) -> dict[str, np.ndarray]:
        diag = super().diagnostics()
        if self.chain is not None:
            for key in ("Mbar", "mu", "delta", "Jbar_inv", "v"):
                diag[f"chain_{key}"] = np.array(getattr(self.chain, key), copy=True)
        return diag


@dataclass
class Run:
    robot: Robot
    law: str
    dt: float
    controller: LoggingController
    gains: list[LevelGains]  # as validated by the controller (K_S as a diagonal vector)
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    diag: dict[str, np.ndarray]
    wall: float

    def x_tilde(self, level: int) -> np.ndarray:
        return self.diag[f"x_tilde_{level}"]

    def err(self, level: int) -> np.ndarray:
        return np.linalg.norm(self.x_tilde(level), axis=1)

    def block(self, key: str, i: int) -> np.ndarray:
        """Block (i, i) (1-based level) of the logged chain matrix ``key`` per sample."""
        sl = self.robot.stack.slices[i - 1]
        return self.diag[f"chain_{key}"][:, sl, sl]


def end_effector_force(rb: Robot, F: np.ndarray):
    """tau_ext(t, q, v) = J_1^T F: a world-frame force F at the end-effector origin, applied as
    the LOCAL wrench [R^T F; 0] through ``link_wrench_generalized``: J_LOCAL^T [R^T F; 0] =
    J_LWA,lin^T F, and J_LWA,lin is the position task's J_1."""
    model = rb.plant.model
    data = model.createData()
    fid = model.getFrameId(rb.frame)

    def tau_ext(t, q, v):
        pin.framesForwardKinematics(model, data, q)
        wrench = np.concatenate([data.oMf[fid].rotation.T @ F, np.zeros(3)])
        return rb.plant.link_wrench_generalized(rb.frame, wrench, q)

    return tau_ext


@functools.cache
def simulate(
    name: str, scenario: str, law: str, lower: str = "overdamped", dt: float | None = None
) -> Run:
    rb = robot(name)
    step = dt if dt is not None else (DT_COMPLIANCE if scenario == "compliance" else DT)
    tau_ext = None
    refs: list = [ConstantReference(x) for x in rb.x_ref]
    if scenario == "priority":
        q0, duration = rb.q_priority, T_PRIORITY
        p0 = rb.stack.evaluate(q0, np.zeros(rb.plant.nv)).x[0].copy()
        refs[0] = QuinticReference(p0, p0 + rb.move, 0.0, 0.5 * T_PRIORITY)
    elif scenario == "transient":
        q0, duration = rb.q_transient, T_TRANSIENT
    elif scenario == "compliance":
        q0, duration = rb.q_ref, T_COMPLIANCE
        tau_ext = end_effector_force(rb, rb.force)
    else:
        raise ValueError(scenario)
    if scenario == "priority" and step != DT:
        duration = 1.0  # only the integration-error check runs at another dt
    ctl = LoggingController(
        rb.plant, rb.stack, gains(rb, lower), refs, law=law, eps=EPS, backend="numpy"
    )
    sim = Simulator(rb.plant, ctl, dt=step, continuous=True, actuation="direct", tau_ext=tau_ext)
    start = time.perf_counter()
    res = sim.run(q0, np.zeros(rb.plant.nv), duration)
    wall = time.perf_counter() - start
    return Run(
        rb,
        law,
        step,
        ctl,
        ctl.law.gains,
        res.t,
        res.q,
        res.v,
        res.tau_applied,
        res.diagnostics,
        wall,
    )


def checked(run: Run) -> Run:
    """Preconditions of every closed-loop check (not cached with the run, so that a failure is
    reported by every test that uses the run)."""
    _assert_regular(run)
    _assert_resolved(run)
    return run


def _assert_regular(run: Run) -> None:
    """Away from singularities (Assumption 4): the simulated motion keeps cond(Jbar) and every
    sigma_min(Jbar_i) bounded (initial values: cond 45-55 on the Eelume, 20 on the Panda)."""
    assert run.diag["cond_Jbar"].max() < 100.0
    assert run.diag["sigma_min"].min() > 0.1


def _assert_resolved(run: Run) -> None:
    """The step resolves every closed-loop mode along the motion: the fastest rate
    max eig(Mbar_i^-1 (D_i + delta_ii [+ K_S,i / eps])) times dt stays below RESOLVED = 1.5
    (RK4 is stable to 2.78). Such a mode is a heavily damped one: at 1.5 RK4 damps it by 0.27 per
    step (exact: 0.22). The gains are shaped at q_ref; far from it they are stiffer (measured:
    up to 254 1/s, i.e. 1.27 at dt = 5 ms, Panda "priority"; 0.33-0.87 in "transient")."""
    worst = 0.0
    for i, g in enumerate(run.gains, start=1):
        Mbar, delta = run.block("Mbar", i), run.block("delta", i)
        damp = g.D + (np.diag(g.K_S) / EPS if run.law == "sliding_mode" else 0.0)
        rates = np.linalg.eigvals(np.linalg.solve(Mbar, delta + damp)).real
        worst = max(worst, float(rates.max()))
    assert worst * run.dt < RESOLVED, f"fastest closed-loop rate {worst:.0f} 1/s, dt {run.dt}"


def ddt7(y: np.ndarray, h: float) -> np.ndarray:
    """7-point central difference along axis 0, for samples 3 .. N-4 (error h^6/140 y^(7))."""
    return (-y[:-6] + 9 * y[1:-5] - 45 * y[2:-4] + 45 * y[4:-2] - 9 * y[5:-1] + y[6:]) / (60 * h)


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Per-sample matrix-vector product."""
    return np.einsum("nij,nj->ni", A, x)


def _amax(x: np.ndarray) -> float:
    return float(np.abs(x).max())


# --------------------------------------------------------------------------- (a) strict priority
@pytest.mark.parametrize("lower", LOWER_SETS)
@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("name", ROBOTS)
def test_strict_priority(name, law, lower):
    """(a) Task 1 starts at zero error and tracks a quintic move; the lower tasks start from large
    errors (Eelume 0.45 rad and 0.87 rad, Panda 0.6 rad and 0.44 rad) and converge; task 1 never
    leaves 1e-6 m. In continuous time its error is exactly 0 (its closed loop is homogeneous); what
    remains is RK4 error of the lower levels' motion, measured 8e-9 .. 2.6e-7 m at dt = 5 ms."""
    run = checked(simulate(name, "priority", law, lower))
    e1, e2, e3 = run.err(1), run.err(2), run.err(3)
    assert e1[0] < 1e-12
    assert e2[0] > 0.3 and e3[0] > 0.3  # large initial errors [rad]
    print(
        f"\n{name} {law} {lower}: max|x~1| = {e1.max():.2e} m; |x~2| {e2[0]:.2f} -> {e2[-1]:.1e}, "
        f"|x~3| {e3[0]:.2f} -> {e3[-1]:.1e} rad; max cond(Jbar) {run.diag['cond_Jbar'].max():.0f}; "
        f"wall {run.wall:.1f} s"
    )
    assert e1.max() < 1e-6
    # the lower levels converge: at least 20x below their initial errors after 2 s (measured
    # final / initial: 3e-8 .. 2.5e-2, the largest for Eelume impedance underdamped, level 3)
    assert e2[-1] < 0.05 * e2[0] and e3[-1] < 0.05 * e3[0]
    # while task 1 was moving, not holding still
    assert np.allclose(run.diag["x_d_1"][-1] - run.diag["x_d_1"][0], run.robot.move, atol=1e-12)


def test_strict_priority_error_is_integration_error():
    """The ~1e-7 m left in task 1 by (a) is RK4 error, not a leak of the lower levels: halving dt
    divides it by ~16 (fourth order; measured 16.6). Eelume, "sliding", underdamped lower gains
    (the worst case of (a)), over the first second."""
    coarse = checked(simulate("eelume", "priority", "sliding", "underdamped"))
    fine = checked(simulate("eelume", "priority", "sliding", "underdamped", dt=DT / 2))
    e_coarse = coarse.err(1)[coarse.t <= 1.0 + 1e-9].max()
    e_fine = fine.err(1).max()
    print(f"\nmax|x~1| over [0, 1] s: dt {DT}: {e_coarse:.2e} m, dt {DT / 2}: {e_fine:.2e} m")
    assert e_coarse / e_fine > 10.0


# ----------------------------------------------------------- (b) Lyapunov function of "sliding"
@pytest.mark.parametrize("lower", LOWER_SETS)
@pytest.mark.parametrize("name", ROBOTS)
def test_sliding_lyapunov(name, lower):
    """(b) "sliding", every level starting with an error: V_1 (41) never increases, and its
    numerical derivative equals (43) -s1^T (D1 + delta11) s1 - x~1^T Lambda1 K1 x~1 along the
    motion (delta11 logged from the controller's chain, chain.delta_block(0, 0))."""
    run = checked(simulate(name, "transient", "sliding", lower))
    g = run.gains[0]
    V = run.diag["V_1"]
    s, xt = run.diag["s_1"], run.x_tilde(1)
    # Monotone down to 1e-10 V(0) (errors ~1e-5 of the initial ones): below, V_1 reaches the
    # integration floor of (a) and its one-step changes are RK4 noise (increases were seen at
    # V ~ 1e-13 V(0) with lower gains of zeta 0.3).
    above = V[:-1] > 1e-10 * V[0]
    increase = np.diff(V)[above]
    assert above.sum() > 50
    assert increase.max() < 0.0
    Vdot_43 = -np.einsum("ni,nij,nj->n", s, g.D + run.block("delta", 1), s)
    Vdot_43 -= g.Lambda * np.einsum("ni,ij,nj->n", xt, g.K, xt)
    Vdot_fd = ddt7(V, run.dt)
    mismatch = _amax(Vdot_fd - Vdot_43[3:-3]) / _amax(Vdot_43)
    # |delta11 s1^2|: what dropping delta11 from (43) would change (Eelume; zero on the dry Panda)
    delta_part = _amax(np.einsum("ni,nij,nj->n", s, run.block("delta", 1), s)) / _amax(Vdot_43)
    print(
        f"\n{name} {lower}: V_1 {V[0]:.2e} -> {V[-1]:.1e}, max dV {increase.max():.1e}; "
        f"|dV/dt - (43)| / max|(43)| = {mismatch:.1e} (delta11 term: {delta_part:.1e})"
    )
    # measured 2.5e-4 (Eelume), 7e-4 (Panda), in the first ~30 ms (FD of the fast transient)
    assert mismatch < 2e-3


# ------------------------------------------------------------- (c) task 1's closed loop (38) / (40)
@pytest.mark.parametrize("lower", LOWER_SETS)
@pytest.mark.parametrize("law", ["impedance", "sliding"])
@pytest.mark.parametrize("name", ROBOTS)
def test_task1_closed_loop(name, law, lower):
    """(c) Along the simulated motion (every level starting with an error), task 1 obeys
    (38) Mbar1 x~1'' + (mu11 + delta11 + D1) x~1' + K1 x~1 = 0 for "impedance",
    (40) Mbar1 s1' + (mu11 + delta11 + D1) s1 + K1 x~1 = 0 for "sliding",
    whatever the lower levels' gains. Derivatives: 7-point FD of the logged x~1' / s1."""
    run = checked(simulate(name, "transient", law, lower))
    g = run.gains[0]
    z = run.diag["x_tilde_dot_1" if law == "impedance" else "s_1"]
    n = slice(3, -3)
    Mbar, mu, delta = run.block("Mbar", 1)[n], run.block("mu", 1)[n], run.block("delta", 1)[n]
    inertia = _mv(Mbar, ddt7(z, run.dt))
    damping = _mv(mu + delta + g.D, z[n])
    stiffness = run.x_tilde(1)[n] @ g.K.T
    residual = inertia + damping + stiffness
    scale = max(_amax(inertia), _amax(damping), _amax(stiffness))
    ratio = _amax(residual) / scale
    mu_term, delta_term = _amax(_mv(mu, z[n])), _amax(_mv(delta, z[n]))
    print(
        f"\n{name} {law} {lower}: max|residual| {_amax(residual):.2e} N; / max term ({scale:.0f} N)"
        f" = {ratio:.1e}; max|mu11 z| {mu_term:.1f} N, max|delta11 z| {delta_term:.2f} N"
    )
    # measured 7e-5 .. 2e-4 (FD of the first 30 ms and RK4 error, see the module docstring)
    assert ratio < 1e-3
    # resolution: the residual is far below the smallest physical terms of the loop, so a missing or
    # wrong mu11 (measured max|mu11 z| 4-120 N) or delta11 (Eelume: 2 N) would be caught
    assert _amax(residual) < 0.02 * mu_term
    if name == "eelume":
        assert _amax(residual) < 0.2 * delta_term


@pytest.mark.parametrize("law", ["impedance", "sliding"])
@pytest.mark.parametrize("name", ROBOTS)
def test_level2_closed_loop_while_task1_moves(name, law):
    """(c) for level 2, and what (d) rests on: in the "priority" runs task 1 tracks its move with
    zero error, so the top-down term -gamma_2(x~1', x~1'') left by the feedforward gamma_2 of the
    DESIRED task-1 motion (23)-(24) vanishes and level 2 obeys its own closed loop (38)/(40) while
    task 1 moves (the move excites gamma_2 by up to its max below). Same check as for task 1."""
    run = checked(simulate(name, "priority", law, "overdamped"))
    g = run.gains[1]
    z = run.diag["x_tilde_dot_2" if law == "impedance" else "s_2"]
    n = slice(3, -3)
    Mbar, mu, delta = run.block("Mbar", 2)[n], run.block("mu", 2)[n], run.block("delta", 2)[n]
    inertia = _mv(Mbar, ddt7(z, run.dt))
    damping = _mv(mu + delta + g.D, z[n])
    stiffness = run.x_tilde(2)[n] @ g.K.T
    residual = inertia + damping + stiffness
    scale = max(_amax(inertia), _amax(damping), _amax(stiffness))
    ratio = _amax(residual) / scale
    feedforward = _amax(run.diag["gamma_d_2"])
    # during the move, after the first 0.1 s (where the FD error (i) of the fast modes sits)
    moving = (run.t[n] >= 0.1) & (run.t[n] <= 0.5 * T_PRIORITY)
    during = _amax(residual[moving])
    print(
        f"\n{name} {law}: level 2 max|residual| {_amax(residual):.2e}; / max term ({scale:.1f}) = "
        f"{ratio:.1e}; during the move after 0.1 s {during:.1e}, max|gamma_d_2| {feedforward:.2f}"
    )
    # measured 2e-5 .. 8e-4 (Panda: FD of its stiff orientation modes in the first 20 ms)
    assert ratio < 2e-3
    # measured 2e-4 (Eelume), 1e-5 (Panda) against gamma_d_2 of 11 and 0.8: a wrong or missing
    # feedforward would leave a residual of the order of gamma_d_2
    assert during < 1e-3 * feedforward


# ------------------------------------------------------ (18) decoupled dynamics along the motion
@pytest.mark.parametrize("lower", LOWER_SETS)
@pytest.mark.parametrize("name", ROBOTS)
def test_decoupled_dynamics_along_motion(name, lower):
    """(18) Mbar vdot + (mu + delta) v = Jbar^-T (tau - g) along the simulated motion
    ("sliding", every level starting with an error; no tau_ext, no d_N), vdot from a 7-point FD of
    the logged v = Jbar zeta, tau the applied torques and g the plant's at the logged states."""
    run = checked(simulate(name, "transient", "sliding", lower))
    plant = run.robot.plant
    g = np.array([plant.terms(q, v).g for q, v in zip(run.q, run.v, strict=True)])
    n = slice(3, -3)
    d = run.diag
    vbar = d["chain_v"]
    inertia = _mv(d["chain_Mbar"][n], ddt7(vbar, run.dt))
    coupling = _mv(d["chain_mu"][n] + d["chain_delta"][n], vbar[n])
    rhs = np.einsum("nji,nj->ni", d["chain_Jbar_inv"][n], (run.tau - g)[n])
    residual = inertia + coupling - rhs
    ratio = _amax(residual) / _amax(rhs)
    delta_part = _amax(_mv(d["chain_delta"][n], vbar[n]))
    print(
        f"\n{name} {lower}: max|residual| {_amax(residual):.2e}; / max|Jbar^-T (tau - g)| "
        f"({_amax(rhs):.0f}) = {ratio:.1e}; max|(mu+delta) v| {_amax(coupling):.0f}, "
        f"max|delta v| {delta_part:.1f}"
    )
    # measured 6e-5 .. 4.3e-4, at t < 30 ms (FD of the initial transient)
    assert ratio < 2e-3
    # resolution: far below the velocity terms (Eelume: also below the damping part delta v alone)
    assert _amax(residual) < 0.02 * _amax(coupling)
    if name == "eelume":
        assert _amax(residual) < 0.1 * delta_part


# ------------------------------------------------ (d) exponential convergence of the lower levels
def _level_loop(run: Run, level: int) -> tuple[float, float]:
    """Level ``level``'s closed loop linearized at the final (near-resting) state, mu_ii ~ 0 there:
    (38) for impedance; (40) with x~' = -Lambda x~ + s for sliding, plus the slope K_S/eps of the
    smoothed sign at s = 0 for sliding_mode. Returns (sigma, c): sigma = real part of its slowest
    eigenvalue; c = the decay rate of V_i guaranteed by (43), -dV/dt >= s^T (D + delta) s +
    x~^T Lambda K x~ >= c V, i.e. c = 2 min(lambda_min(Mbar^-1 (D + delta)), lambda) (sliding laws;
    the K_S sgn term of sliding_mode only adds to -dV/dt)."""
    rb, g = run.robot, run.gains[level - 1]
    ch = _chain(rb.plant, rb.stack, run.q[-1], run.v[-1])
    sl = rb.stack.slices[level - 1]
    Mbar, delta = ch.Mbar_blocks[level - 1], ch.delta[sl, sl]
    m = Mbar.shape[0]
    Z, eye = np.zeros((m, m)), np.eye(m)
    Minv = np.linalg.inv(Mbar)
    if run.law == "impedance":
        A = np.block([[Z, eye], [-Minv @ g.K, -Minv @ (delta + g.D)]])
        return float(np.linalg.eigvals(A).real.max()), float("nan")
    damp = delta + g.D + (np.diag(g.K_S) / EPS if run.law == "sliding_mode" else 0.0)
    A = np.block([[-g.Lambda * eye, eye], [-Minv @ g.K, -Minv @ damp]])
    H = 0.5 * (g.D + delta + (g.D + delta).T)
    c = 2 * min(float(np.linalg.eigvals(np.linalg.solve(Mbar, H)).real.min()), g.Lambda)
    return float(np.linalg.eigvals(A).real.max()), c


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("name", ROBOTS)
def test_lower_levels_converge_exponentially(name, law):
    """(d) In the "priority" runs (overdamped lower gains) level 1 is converged from the start (a);
    level 2 and then level 3 decay exponentially once the levels above have converged. Window of
    level i: after task 1's move (t >= 1 s), once every higher lower level's V_j stays below 1e-6 of
    its maximum, while V_i > 1e-20 max V_i. Over it, log V_i is fitted by a line:
    - impedance, sliding: its slope is 2 sigma_i (slowest eigenvalue of level i's linearized loop)
      within 10 % and log V_i stays within 0.2 of the line (an exponential);
    - sliding (again) and sliding_mode: V_i(t) <= V_i(t_a) exp(-c_i (t - t_a)) with c_i the rate
      guaranteed by (43); sliding_mode's loop is linear only for |s_i| << eps (it reaches its
      asymptotic rate after the 2 s simulated), so that is its check, with a fitted slope <= -c_i.
    """
    run = checked(simulate(name, "priority", law, "overdamped"))
    for level in (2, 3):
        V = run.diag[f"V_{level}"]
        ok = run.t >= 0.5 * T_PRIORITY
        for above in range(2, level):
            Vj = run.diag[f"V_{above}"]
            ok &= np.maximum.accumulate(Vj[::-1])[::-1] < 1e-6 * Vj.max()
        ok &= V > 1e-20 * V.max()
        t, logV = run.t[ok], np.log(V[ok])
        assert t.size and t[-1] - t[0] >= 0.5, f"level {level}: window [{t[:1]}, {t[-1:]}] s"
        slope, icpt = np.polyfit(t, logV, 1)
        wiggle = _amax(logV - (slope * t + icpt))
        sigma, c = _level_loop(run, level)
        bound = "" if law == "impedance" else f", (43) bound {-c:.2f}"
        print(
            f"\n{name} {law} level {level}: window [{t[0]:.2f}, {t[-1]:.2f}] s, V_{level} "
            f"{V[ok][0]:.1e} -> {V[ok][-1]:.1e}; log-slope {slope:.2f} 1/s (predicted 2 sigma "
            f"{2 * sigma:.2f}{bound}), max deviation from the line {wiggle:.3f}"
        )
        assert slope < 0
        if law != "sliding_mode":
            # measured within 4 %; deviation <= 0.15, from the faster mode still present at the
            # window start (Eelume level 3 of "sliding": 4.7 vs 8.3 1/s)
            assert slope == pytest.approx(2 * sigma, rel=0.1)
            assert wiggle < 0.2
        if law != "impedance":
            assert slope <= -c
            assert np.all(logV - logV[0] <= -c * (t - t[0]) + 1e-9)


# ------------------------------------------------------------------------------ (e) compliance
def _sliding_mode_displacement(K, H, lam, K_S, F, guess):
    """Steady state of (33) under F: K x + H lam x + K_S sgn_eps(lam x) = F, H = D1 + delta11."""

    def f(x):
        s = lam * x
        return K @ x + H @ s + K_S * s / (np.abs(s) + EPS) - F

    x, _, ok, msg = so.fsolve(f, guess, xtol=1e-14, full_output=True)
    # 1: converged to xtol; 3: "no further improvement" = at machine precision -- accepted only
    # with a residual at rounding level
    assert ok in (1, 3), msg
    assert np.abs(f(x)).max() <= 1e-12 * max(1.0, np.abs(F).max()), msg
    return x


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("name", ROBOTS)
def test_compliance(name, law):
    """(e) A constant world force F at the end-effector (tau_ext = J1^T F, which enters level 1 as
    exactly F and the other levels as 0) displaces task 1 at steady state by K1^-1 F for
    "impedance" (38), by (K1 + (D1 + delta11) Lambda1)^-1 F for "sliding" (40), and for
    "sliding_mode" by the solution x of K1 x + (D1 + delta11) Lambda1 x + K_S sgn_eps(Lambda1 x) = F
    (its smoothed sign adds stiffness). delta11 at the final state, from the plant's D_L."""
    run = checked(simulate(name, "compliance", law))
    rb, g = run.robot, run.gains[0]
    ch = _chain(rb.plant, rb.stack, run.q[-1], run.v[-1])
    F = rb.force
    # the force enters the decoupled dynamics (18) as [F; 0; 0]
    F_levels = ch.Jbar_inv.T @ end_effector_force(rb, F)(0.0, run.q[-1], run.v[-1])
    assert np.allclose(F_levels[:3], F, rtol=0, atol=1e-10 * np.abs(F).max())
    assert np.abs(F_levels[3:]).max() < 1e-10 * np.abs(F).max()
    # delta11 = (Jbar^-1)_1^T D_L (Jbar^-1)_1 (17), from the plant's D_L, and the chain's agrees
    J1inv = ch.Jbar_inv_blocks[0]
    delta11 = J1inv.T @ rb.plant.terms(run.q[-1], run.v[-1]).D_L @ J1inv
    assert np.allclose(ch.delta_block(0, 0), delta11, rtol=0, atol=1e-12 * max(1.0, _amax(delta11)))
    H = g.D + delta11
    predicted = {
        "impedance": np.linalg.solve(g.K, F),
        "sliding": np.linalg.solve(g.K + H * g.Lambda, F),
    }
    predicted["sliding_mode"] = _sliding_mode_displacement(
        g.K, H, g.Lambda, g.K_S, F, predicted["sliding"]
    )
    x = run.x_tilde(1)[-1]
    # steady: task 1 at rest, its error unchanged over the last 0.2 s to 1e-6 of its size
    assert _amax(run.diag["x_tilde_dot_1"][-1]) < 1e-6 * _amax(x)
    late = run.t >= run.t[-1] - 0.2
    assert _amax(run.x_tilde(1)[late] - x) < 1e-6 * _amax(x)
    errors = {k: np.linalg.norm(x - p) / np.linalg.norm(p) for k, p in predicted.items()}
    print(
        f"\n{name} {law}: x~1 = {np.array2string(x, precision=5)} m, |x~1| "
        f"{np.linalg.norm(x):.4f} m; relative distance to the prediction of"
        + "".join(f" {k}: {e:.1e}" for k, e in errors.items())
    )
    # the issue asks 1 %; measured 2e-8 .. 4e-7 (the transient left after T is e^(-18))
    assert errors[law] < 1e-5
    # and the three predictions are told apart by far more than that (measured >= 4 % apart)
    others = [e for k, e in errors.items() if k != law]
    assert min(others) > 1e-2
    if law == "sliding_mode":
        # the smoothed sign stiffens the sliding loop: a smaller displacement, same direction
        assert np.linalg.norm(x) < np.linalg.norm(predicted["sliding"])
        assert x @ predicted["sliding"] > 0.99 * np.linalg.norm(x) * np.linalg.norm(
            predicted["sliding"]
        )
