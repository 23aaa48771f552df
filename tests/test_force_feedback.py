"""External-force feedback, the paper's Remark 4 (docs/control.md section 10).

The Eelume of the study (exact model, continuous control, ideal actuators; the BlueVolta is on
another branch) in contact, its end-effector measured by a wrist force/torque sensor. At states
along the simulated contact, with the plant's TRUE acceleration zeta_dot (forward dynamics with
the applied tau and the contact's tau_ext), each level's closed loop is evaluated:

    (38) impedance: Mbar_i x~ddot_i + (h_i + D_i) x~dot_i + K_i x~_i = [i in C] F_ext,i
    (40) sliding:   Mbar_i s_dot_i + (h_i + D_i) s_i + K_i x~_i   = [i in C] F_ext,i

(h_i = mu_ii + delta_ii, F_ext,i = (Jbar^-T tau_ext)_i (25)) and its residual is compared with the
largest of its terms over the contact. With the feedback, every level below the compliant set C
obeys its UNDISTURBED loop; without it the top-down disturbance (and, for a wrench, the force on
the lower levels) leaves an O(1) residual; the top level obeys its compliant loop either way.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from contact_scenes import scene

from controllers import ExternalForceFeedback
from controllers.references import PiecewiseQuinticReference
from eelume.errors import (
    ControllerError,
    ModelFileError,
    ParameterError,
    ShapeError,
    StateError,
)
from eelume.sim.contact import DockingContact, Interaction, PlaneContact
from eelume.sim.force_sensor import BiasTare, ForceTorqueSensor, free_of_plane
from eelume.sim.simulator import PlantState

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

TASKS = ("ee_position", "ee_orientation", "joints")


def _push(p: np.ndarray):
    """The end-effector reference: 10 cm forward along a quintic in 2 s (the wall is 1 cm ahead)."""
    move = PiecewiseQuinticReference([0.0, 2.0], [p, p + np.array([0.1, 0, 0])])

    def f(t: float) -> tuple:
        s = move.evaluate(t)
        return s.x, s.xdot, s.xddot

    return f


def _loop_residuals(sc, ctl, env, result, law, compliant, every=5):
    """Per level: max |residual| / max |term| of (38)/(40) over the samples in contact."""
    stack, plant = sc.setup.stack, sc.plant
    residual, scale = np.zeros(3), np.zeros(3)
    (name,) = [n for n in result.diagnostics if n.startswith("contact_") and "_point" not in n]
    samples = 0
    for k in range(0, len(result.t), every):
        if not np.abs(result.diagnostics[name][k]).max() > 0:
            continue
        samples += 1
        t, q, v = result.t[k], result.q[k], result.v[k]
        tau = ctl.command(t, q, v)
        diag, chain = ctl.diagnostics(), ctl.chain
        tau_ext = env(t, q, v)
        zeta_dot = plant.forward_dynamics(q, v, tau, tau_ext)
        state = stack.evaluate(q, v)
        for i, task in enumerate(TASKS):
            g = sc.gains(task)
            xddot = state.J[i] @ zeta_dot + state.Jdot[i] @ v
            x_tilde_ddot = xddot - ctl.references[i].evaluate(t).xddot
            xt, xtd = diag[f"x_tilde_{i + 1}"], diag[f"x_tilde_dot_{i + 1}"]
            H = chain.mu_block(i, i) + chain.delta_block(i, i) + np.diag(g.D)
            if law == "impedance":
                z, z_dot = xtd, x_tilde_ddot
            else:
                z, z_dot = xtd + g.lam * xt, x_tilde_ddot + g.lam * xtd
            terms = [chain.Mbar_blocks[i] @ z_dot, H @ z, g.K * xt]
            F_ext = chain.Jbar_inv_blocks[i].T @ tau_ext if compliant[i] else 0.0
            r = sum(terms) - F_ext
            residual[i] = max(residual[i], np.abs(r).max())
            scale[i] = max(scale[i], *(np.abs(x).max() for x in terms))
    assert samples > 20
    return residual / scale


@pytest.mark.parametrize(
    ("law", "feedback"),
    [("impedance", True), ("sliding", True), ("impedance", False)],
)
def test_lower_levels_undisturbed_in_contact(law: str, feedback: bool) -> None:
    """Wall push (frictionless plane, k = 2000 N/m; the robot starts with a random velocity so
    that every level's loop is excited). With the exact external force (the contact's tau_ext,
    what a sensor would measure that carries nothing but the contact; a real wrist sensor also
    measures its distal link's loads, see test_noisy_band_limited_sensor_stays_stable) and
    Remark 4 (a) + (b) (``force_feedback``, ``feedforward="actual"``) levels 2 and 3 obey their
    undisturbed loops to 1e-3 of their largest term (measured 6e-12: the exact model
    makes it an identity up to rounding, asserted at 1e-8); without the feedback (the study's
    feedforward of the DESIRED motion) the residual is O(1) (measured 1.0 and 1.45): the top
    level is pushed off its reference by the wall, and gamma_i of its desired motion is wrong.
    The top level obeys its compliant loop with F_ext,1 in both cases (measured 2e-14: strict
    priority unchanged)."""
    sc = scene()
    p = sc.p_ref
    wall = PlaneContact(
        sc.model, "end_effector", p + np.array([0.01, 0, 0]), [-1, 0, 0], 2e3, 200.0
    )
    env = Interaction([wall])
    options = (
        {"feedforward": "actual", "force_feedback": ExternalForceFeedback(env)} if feedback else {}
    )
    ctl = sc.controller(law, _push(p), backend="numpy", **options)
    v0 = 0.05 * np.random.default_rng(0).standard_normal(sc.plant.nv)
    result = sc.run(ctl, env, 2.5, v0=v0)
    ratio = _loop_residuals(sc, ctl, env, result, law, (True, False, False))
    print(f"\n{law}, feedback {feedback}: residual / largest term per level {ratio}")
    assert ratio[0] < 1e-10
    if feedback:
        assert ratio[1:].max() < 1e-8
    else:
        assert ratio[1:].min() > 0.3


def _last(result):
    return result.q[-1], result.v[-1]


@pytest.mark.parametrize("compliant", [("ee_position",), ("ee_position", "ee_orientation"), None])
def test_wrench_acts_only_on_the_compliant_levels(compliant: tuple[str, ...] | None) -> None:
    """Remark 4 (a): docked to a handle (6-D spring, k = 500 N/m, k_r = 20 N m/rad, the handle 2 cm
    and 0.1 rad off the reference pose) the wrench enters level 1 AND level 2 (F_ext,2 != 0).
    With the feedback only the levels of C feel it: the levels outside C obey their undisturbed
    loops (1e-7; measured <= 2.5e-9), the levels in C their compliant loops with F_ext,i.
    ``None``: feedforward "actual" without (a): the torque disturbs level 2 (O(1))."""
    sc = scene()
    p = sc.p_ref
    handle = pin.SE3(
        sc.setup.R_ref @ pin.exp3(np.array([0.0, 0.1, 0.05])), p + np.array([0.02, 0.01, 0])
    )
    dock = DockingContact(sc.model, "end_effector", handle, 500.0, 100.0, 20.0, 5.0)
    env = Interaction([dock])
    feedback = None if compliant is None else ExternalForceFeedback(env, compliant=compliant)
    ctl = sc.controller(
        "impedance",
        lambda t: (p, np.zeros(3), np.zeros(3)),
        backend="numpy",
        feedforward="actual",
        force_feedback=feedback,
    )
    v0 = 0.05 * np.random.default_rng(1).standard_normal(sc.plant.nv)  # excite every level
    result = sc.run(ctl, env, 1.5, v0=v0)
    in_C = tuple(name in (compliant or ("ee_position",)) for name in TASKS)
    chain = ctl.chain
    assert chain is not None
    F2 = chain.Jbar_inv_blocks[1].T @ env(result.t[-1], *_last(result))
    assert np.abs(F2).max() > 0.1  # the wrench does load level 2
    ratio = _loop_residuals(sc, ctl, env, result, "impedance", in_C)
    print(f"\ncompliant {compliant}: residual / largest term per level {ratio}")
    if compliant is None:
        assert ratio[1] > 0.1
    else:
        assert ratio.max() < 1e-7


def test_noisy_band_limited_sensor_stays_stable() -> None:
    """The same push, a sampled controller (zero-order hold, 4 ms), fed back from: the exact
    contact tau_ext ("exact"); the wrist sensor without noise ("sensor": it also measures
    link_9's weight in water, drag and inertia, up to ~3 N here, which the feedback takes for an
    external force although the controller's model holds them); the sensor with 0.5 N / 0.05 N m
    noise and a 20 Hz bandwidth ("noisy"). The contact stays stable (no divergence, the contact
    force settles to the exact value within 5 %); the price is a lower-level error, reported.
    Measured over 4 s, max |x~_3| after 0.5 s: 2e-3 rad exact, 1.6e-2 sensor, 0.12 noisy; max
    |x~_2|: 1e-4, 4e-3, 8e-3 rad. A sensor BIAS is worse: (b) turns it into a permanent error of
    the predicted accelerations (0.2 N: |x~_3| 2.4 rad after 11 s), so the sensor must be tared
    (docs/control.md section 10)."""
    sc = scene()
    p = sc.p_ref
    runs = {}
    for kind in ("exact", "sensor", "noisy"):
        wall = PlaneContact(
            sc.model, "end_effector", p + np.array([0.01, 0, 0]), [-1, 0, 0], 2e3, 200.0
        )
        kw = (
            {"force_std": 0.5, "torque_std": 0.05, "bandwidth": 20.0, "seed": 1}
            if kind == "noisy"
            else {}
        )
        sensor = ForceTorqueSensor(sc.plant, "end_effector", [wall], **kw)
        env = Interaction([wall], [sensor])
        ctl = sc.controller(
            "impedance",
            _push(p),
            backend="numpy",
            feedforward="actual",
            force_feedback=ExternalForceFeedback(
                env if kind == "exact" else sensor.generalized_force
            ),
        )
        runs[kind] = sc.run(ctl, env, 4.0, continuous=False)
        if kind == "sensor":  # the reading minus the contact's wrench at the sensor
            r = runs[kind]
            at_S = [sensor.contact_wrench(*x) for x in zip(r.t, r.q, r.v, strict=True)]
            distal = np.linalg.norm((r.diagnostics["ft_sensor"] - at_S)[:, :3], axis=1).max()
    F = {k: -r.diagnostics["contact_plane"][-1, 0] for k, r in runs.items()}
    e3 = {k: np.abs(r.diagnostics["x_tilde_3"][r.t > 0.5]).max() for k, r in runs.items()}
    e2 = {k: np.abs(r.diagnostics["x_tilde_2"][r.t > 0.5]).max() for k, r in runs.items()}
    print(
        f"\ncontact force {F}; after 0.5 s max|x~_2| {e2}, max|x~_3| {e3} [rad]; "
        f"the distal link's force up to {distal:.2f} N"
    )
    assert F["exact"] > 1.0
    assert F["noisy"] == pytest.approx(F["exact"], rel=0.05)
    assert F["sensor"] == pytest.approx(F["exact"], rel=0.05)
    assert e3["noisy"] < 0.2 and e2["noisy"] < 0.02  # stable: bounded lower-level errors
    assert e3["exact"] < 5e-3 and e2["exact"] < 5e-4
    assert e3["exact"] < e3["sensor"] < 0.05 and e2["sensor"] < 0.01
    assert 1.0 < distal < 10.0


def test_force_feedback_validation() -> None:
    sc = scene()
    p = sc.p_ref
    wall = PlaneContact(sc.model, "end_effector", p, [-1, 0, 0], 100.0)

    def hold(t: float) -> tuple:
        return p, np.zeros(3), np.zeros(3)

    with pytest.raises(
        ControllerError, match=r"must name at least one task .* unknown: \['gripper'\]"
    ):
        sc.controller(
            "impedance",
            hold,
            backend="numpy",
            force_feedback=ExternalForceFeedback(wall, compliant=["gripper"]),
        )
    with pytest.raises(ControllerError, match="must name at least one task"):
        sc.controller(
            "impedance",
            hold,
            backend="numpy",
            force_feedback=ExternalForceFeedback(wall, compliant=[]),
        )
    with pytest.raises(ControllerError, match="compliant must be a sequence of task names"):
        ExternalForceFeedback(wall, compliant="ee_position")
    with pytest.raises(ControllerError, match="source must be a callable"):
        ExternalForceFeedback(np.zeros(14))  # type: ignore[arg-type]
    with pytest.raises(ControllerError, match="force_feedback must be a controllers.Ext"):
        sc.controller("impedance", hold, backend="numpy", force_feedback=wall)
    with pytest.raises(ControllerError, match="feedforward must be 'desired', 'off' or 'actual'"):
        sc.controller("impedance", hold, backend="numpy", feedforward="measured")
    for backend in ("numpy", "compiled"):  # the same checks on both backends
        bad = sc.controller(
            "impedance",
            hold,
            backend=backend,
            build="function",
            force_feedback=ExternalForceFeedback(lambda t, q, v: np.zeros(3)),
        )
        with pytest.raises(ShapeError, match=r"tau_ext of shape \(3,\), expected \(14,\)"):
            bad.command(0.0, sc.setup.q_ref, np.zeros(14))
        nan = sc.controller(
            "impedance",
            hold,
            backend=backend,
            build="function",
            force_feedback=ExternalForceFeedback(lambda t, q, v: np.full(14, np.nan)),
        )
        with pytest.raises(StateError, match="non-finite tau_ext"):
            nan.command(0.0, sc.setup.q_ref, np.zeros(14))


@pytest.mark.parametrize(
    ("law", "compliant", "feedforward"),
    [
        ("impedance", ("ee_position",), "desired"),  # (a) alone
        ("impedance", ("ee_position", "ee_orientation"), "actual"),  # (a) + (b), |C| = 2
        ("impedance", "none", "actual"),  # (b) alone (no measured force: f^_ext = 0)
        ("sliding", None, "actual"),  # (a) + (b), the default C = {top level}
        ("sliding", ("joints",), "off"),  # a C without the top level
    ],
)
def test_compiled_backend_matches_numpy(law: str, compliant: Any, feedforward: str) -> None:
    """Remark 4 on the compiled backend: tau and every diagnostic (f^_ext,i, gamma_i of the
    actual motion, tau_level_i) equal the NumPy step (the literal projector chain) to 1e-8
    relative on random states, times and measured tau^_ext (N(0, 20^2) N, N m; measured
    <= 3e-12), and the feedback changes tau by O(0.1..1) (the comparison can fail). The compiled
    function is evaluated by CasADi's virtual machine (``build="function"``: the same SX
    function that ``"codegen"`` compiles in ~60 s); ``whole_step=False`` (compiled terms, the
    reorganised chain in NumPy) agrees too."""
    sc = scene()
    p = sc.p_ref
    measured = {"tau": np.zeros(14)}
    fb = (
        None
        if compliant == "none"
        else ExternalForceFeedback(lambda t, q, v: measured["tau"], compliant=compliant)
    )

    def ref(t: float) -> tuple:
        w = np.array([0.3, 0.5, 0.7])
        return p + 0.02 * np.sin(w * t), 0.02 * w * np.cos(w * t), -0.02 * w**2 * np.sin(w * t)

    opts = {"feedforward": feedforward, "force_feedback": fb}
    numpy = sc.controller(law, ref, backend="numpy", **opts)
    plain = sc.controller(law, ref, backend="numpy")  # the study's default: no Remark 4
    compiled = [
        sc.controller(law, ref, build="function", **opts),
        sc.controller(law, ref, build="function", whole_step=False, **opts),
    ]
    rng = np.random.default_rng(15)
    worst, change = 0.0, 0.0
    for _ in range(6):
        q = pin.integrate(sc.model, sc.setup.q_ref, 0.3 * rng.standard_normal(14))
        v = rng.standard_normal(14)
        t = float(rng.uniform(0.0, 5.0))
        measured["tau"] = 20.0 * rng.standard_normal(14)
        tau = numpy.command(t, q, v)
        change = max(change, np.abs(tau - plain.command(t, q, v)).max() / np.abs(tau).max())
        expected = numpy.diagnostics()
        for ctl in compiled:
            worst = max(worst, np.abs(ctl.command(t, q, v) - tau).max() / np.abs(tau).max())
            got = ctl.diagnostics()
            for key, value in expected.items():
                if key.startswith(("sigma_min", "cond")):
                    continue  # checks="fast" does not log them (as without Remark 4)
                scale = max(1.0, float(np.abs(value).max()))
                worst = max(worst, float(np.abs(got[key] - value).max()) / scale)
            assert ctl.fallbacks == 0
    print(f"\n{law} C={compliant} {feedforward}: compiled vs numpy {worst:.1e}, dtau {change:.2f}")
    assert worst < 1e-8
    assert change > 0.05
    reason = compiled[0].fusion().reason  # the measured force keeps the loop in Python
    assert ("force_feedback" in reason) == (fb is not None)
    assert ("f_ext_hat_1" in compiled[0].diagnostics()) == (fb is not None)


def test_bias_tare_removes_a_sensor_bias() -> None:
    """Remark 4 (b) with a BIASED wrist sensor (0.5 N / 0.05 N m bias, 0.1 N / 0.01 N m noise,
    sampled every 4 ms, zero-order hold): untared, the bias becomes a permanent error of the
    predicted accelerations and the joints drift (measured max |x~_3| over the last second of
    3 s: 1.8 rad); :class:`BiasTare` with the controller's map of the wall (free while the tip
    is > 5 mm in front of it) averages what the sensor reads in free motion (96 samples): the
    bias plus the distal link's loads there, which include its inertia while the tip
    accelerates towards the wall (about 1 N along the push). The estimate equals bias + the
    mean of the noise-free reading over those samples to 5 sigma / sqrt(N) of the noise
    (measured 1.6 sigma), and removing it makes |x~_3| 7 times smaller (0.26 rad); the unbiased
    sensor without a tare: 0.018 rad (what the tare took for bias, the approach's inertial load,
    is then an error in contact: tare at rest, not on the move)."""
    sc = scene()
    p = sc.p_ref
    bias = np.array([0.5, -0.5, 0.5, 0.05, -0.05, 0.05])
    point = p + np.array([0.01, 0, 0])
    runs, tares, sensors = {}, {}, {}
    for kind in ("unbiased", "untared", "tared"):
        wall = PlaneContact(sc.model, "end_effector", point, [-1, 0, 0], 2e3, 200.0)
        sensor = ForceTorqueSensor(
            sc.plant,
            "end_effector",
            [wall],
            bias=None if kind == "unbiased" else bias,
            force_std=0.1,
            torque_std=0.01,
            seed=3,
        )
        sensors[kind] = sensor
        source = sensor.generalized_force
        if kind == "tared":
            free = free_of_plane(sc.model, "end_effector", point, [-1, 0, 0], 0.005)
            tares[kind] = BiasTare(sensor, free)
            source = tares[kind].generalized_force
        ctl = sc.controller(
            "impedance",
            _push(p),
            backend="numpy",
            feedforward="actual",
            force_feedback=ExternalForceFeedback(source),
        )
        env = Interaction([wall], [sensor])
        runs[kind] = sc.run(ctl, env, 3.0, continuous=False)
    e3 = {k: np.abs(r.diagnostics["x_tilde_3"][r.t > 2.0]).max() for k, r in runs.items()}
    tare, r, sensor = tares["tared"], runs["tared"], sensors["tared"]
    # the noise-free reading at the free samples: the acceleration under the input held until
    # each (none before t = 0)
    free_k = [k for k in range(len(r.t)) if tare.free(r.t[k], r.q[k], r.v[k])]
    assert len(free_k) == tare.samples
    true = []
    for k in free_k:
        q, v = r.q[k], r.v[k]
        a = (
            sensor.acceleration(
                PlantState(r.t[k], q, v, tau=r.tau_applied[k - 1]), env(r.t[k], q, v)
            )
            if k
            else np.zeros(sc.plant.nv)
        )
        true.append(sensor.wrench(r.t[k], q, v, a))
    loads = np.mean(true, axis=0)
    err = np.abs(tare.estimate - bias - loads)
    print(
        f"\nbias: max|x~_3| over the last second {e3}; {tare.samples} free samples, distal "
        f"loads there {np.round(loads, 3)}, estimate error {err.max():.1e}"
    )
    assert tare.samples > 50 and r.diagnostics["contact_plane"][-1, 0] < -1.0
    assert err[:3].max() < 5 * 0.1 / np.sqrt(tare.samples)  # 5 sigma of the mean
    assert err[3:].max() < 5 * 0.01 / np.sqrt(tare.samples)
    assert np.abs(loads[:3]).max() > 0.5  # what a tare on the move takes for bias
    assert e3["untared"] > 5 * e3["tared"]
    assert e3["unbiased"] < e3["tared"] < 0.5


def test_bias_tare_validation() -> None:
    sc = scene()
    wall = PlaneContact(sc.model, "end_effector", sc.p_ref, [-1, 0, 0], 100.0)
    with pytest.raises(ModelFileError, match="no frame 'gripper'"):
        free_of_plane(sc.model, "gripper", sc.p_ref, [-1, 0, 0], 0.005)
    with pytest.raises(ParameterError, match="normal non-zero"):
        free_of_plane(sc.model, "end_effector", sc.p_ref, [0, 0, 0], 0.005)
    with pytest.raises(ParameterError, match="margin must be >= 0 m"):
        free_of_plane(sc.model, "end_effector", sc.p_ref, [-1, 0, 0], -1.0)
    with pytest.raises(ParameterError, match="sensor must be a ForceTorqueSensor"):
        BiasTare(wall, lambda t, q, v: True)  # type: ignore[arg-type]
    sensor = ForceTorqueSensor(sc.plant, "end_effector", [wall])
    with pytest.raises(ParameterError, match="free must be a callable"):
        BiasTare(sensor, True)  # type: ignore[arg-type]
