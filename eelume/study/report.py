"""``report.md``: the paper's four claims about its study (docs/control.md) against what we measure.

Each claim is split into checks with an explicit, numeric criterion; a claim holds when all of
its checks hold. Where a check fails the report says why, from the measured numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Check", "continuous_view", "evaluate_claims", "render_report"]

CHATTER = 1.0  # N per sample: above this a law's applied thrusts chatter
MM_ORDER = 0.01  # m: "errors of the order of millimetres" means below 1 cm after the transient
MUCH_BETTER = 2.0  # "much better": at least a factor of 2
NOTABLY = 1.2  # "notably higher": at least 20 % higher


@dataclass(frozen=True)
class Check:
    """One check of one of the paper's claims: what is measured and whether it holds."""

    claim: int
    text: str
    measured: str
    holds: bool
    why: str = ""


def _t(m: dict, law: str, task: str, key: str) -> float:
    return m["laws"][law]["tasks"][task][key]


IMP, SLI, SMC = "impedance", "sliding", "sliding_mode"  # the paper's alternatives 1, 2 and 3


def _per_task(metrics: dict[str, Any], task: str, key: str) -> dict[str, float]:
    """The metric ``key`` of ``task`` for every law."""
    return {law: _t(metrics, law, task, key) for law in metrics["laws"]}


def _per_law(values: dict[str, Any], text: str, scale: float = 1) -> str:
    """The measured values of a check, ``"<law>: <text>"`` per law, ``text`` a format string
    of the law's value times ``scale``."""
    return ", ".join(f"{law}: {text.format(scale * v)}" for law, v in values.items())


def evaluate_claims(metrics: dict[str, Any]) -> list[Check]:
    """The checks of the four claims, from ``metrics.json`` (all three laws needed): of its
    sampled study, or -- given :func:`continuous_view` -- of its continuous-time study."""
    if set(metrics["laws"]) != {IMP, SLI, SMC}:
        return []
    sampled = not metrics.get("continuous_time", False)
    checks = [
        *_claim1_checks(metrics),
        *_claim2_checks(metrics, sampled),
        *_claim3_checks(metrics),
        _forces_check(metrics),
        _limits_check(metrics, sampled),
    ]
    chatter = _chattering_explanation(metrics) if sampled else ""
    if chatter:
        checks = [
            c if c.holds or c.why or "sliding_mode" not in c.measured else _with_why(c, chatter)
            for c in checks
        ]
    return checks


def _claim1_checks(metrics: dict[str, Any]) -> list[Check]:
    """Claim 1: the main task tracked to millimetres after the transient; alternatives 1 and 2
    oscillate first."""
    worst = _per_task(metrics, "ee_position", "max_after_transient")
    peaks = _per_task(metrics, "ee_position", "local_maxima_transient")
    return [
        Check(
            1,
            "all three laws track the end-effector position to millimetres after the transient",
            _per_law(worst, "max {:.2f} mm", 1e3),
            all(v < MM_ORDER for v in worst.values()),
        ),
        Check(
            1,
            "alternatives 1 and 2 oscillate before settling (more local maxima of the task-1 "
            "error in the transient than alternative 3)",
            _per_law(peaks, "{}"),
            peaks[IMP] > peaks[SMC] and peaks[SLI] > peaks[SMC],
        ),
    ]


def _claim2_checks(metrics: dict[str, Any], sampled: bool) -> list[Check]:
    """Claim 2: task 2 (the end-effector orientation)."""
    start = _per_task(metrics, "ee_orientation", "at_motion_start")
    rms2 = _per_task(metrics, "ee_orientation", "rms_after_transient")
    return [
        Check(
            2,
            "alternative 1 has not removed the initial task-2 error when the motion starts",
            _per_law(start, "{:.2f} mrad at t0", 1e3),
            start[IMP] > start[SLI] and start[IMP] > start[SMC],
        ),
        Check(
            2,
            "alternative 1 keeps fairly large task-2 errors throughout (largest RMS after the "
            "transient)",
            _per_law(rms2, "RMS {:.2f} mrad", 1e3),
            rms2[IMP] > rms2[SLI] and rms2[IMP] > rms2[SMC],
        ),
        Check(
            2,
            "alternative 2 performs better than alternative 3 on task 2 (lower RMS after the "
            "transient)",
            f"sliding {1e3 * rms2[SLI]:.2f} mrad vs sliding_mode {1e3 * rms2[SMC]:.2f} mrad",
            rms2[SLI] < rms2[SMC],
            ""
            if sampled or rms2[SLI] < rms2[SMC]
            else "in continuous time the smoothed sign term of alternative 3 acts as the "
            "high-gain feedback on s_i of the analysis (slope K_S/eps per level) and does not "
            f"chatter, and alternative 3 has the lowest task-2 error ({1e3 * rms2[SMC]:.2f} "
            f"mrad RMS against {1e3 * rms2[SLI]:.2f}); the ordering the paper reports is the "
            "one of the sampled loop, where alternative 3 chatters.",
        ),
    ]


def _claim3_checks(metrics: dict[str, Any]) -> list[Check]:
    """Claim 3: task 3 (the joint angles)."""
    tr3 = _per_task(metrics, "joints", "max_transient")
    rms3 = _per_task(metrics, "joints", "rms_after_transient")
    return [
        Check(
            3,
            f"alternative 3 is much better (>= {MUCH_BETTER:g}x) than 1 and 2 in the task-3 "
            "transient",
            _per_law(tr3, "max {:.1f} mrad", 1e3),
            tr3[IMP] >= MUCH_BETTER * tr3[SMC] and tr3[SLI] >= MUCH_BETTER * tr3[SMC],
        ),
        Check(
            3,
            "alternative 3 is slightly better throughout (lowest task-3 RMS after the transient)",
            _per_law(rms3, "RMS {:.2f} mrad", 1e3),
            rms3[SMC] <= rms3[IMP] and rms3[SMC] <= rms3[SLI],
        ),
    ]


def _forces_check(metrics: dict[str, Any]) -> Check:
    """Claim 4, the forces: alternative 1 applies notably higher forces after the spike."""
    laws = metrics["laws"]
    rms = {law: laws[law]["rms_thrust_after_transient_N"] for law in laws}
    notably = rms[IMP] >= NOTABLY * rms[SLI] and rms[IMP] >= NOTABLY * rms[SMC]
    spread = max(rms.values()) / min(rms.values()) - 1
    return Check(
        4,
        f"after the initial spike alternative 1 applies notably (>= {NOTABLY:g}x) higher "
        "forces than 2 and 3 (RMS thrust after the transient)",
        _per_law(rms, "RMS {:.2f} N"),
        notably,
        ""
        if notably or spread > NOTABLY - 1
        else "after the transient the thrusts are set by the motion itself (drag and "
        "inertia of the 1 m move and the C-shape), which the three laws track alike: their "
        f"RMS thrusts differ by {100 * spread:.0f} % only.",
    )


def _limits_check(metrics: dict[str, Any], sampled: bool) -> Check:
    """Claim 4, the limits: all three laws stay within the actuator limits (commanded
    forces); where they do not, why, from the saturation and the start pose's numerics."""
    laws = metrics["laws"]
    limits = metrics.get("limits", {"thrust_N": 60.0, "joint_torque_Nm": 16.0})
    within = {law: (laws[law]["max_thrust_N"], laws[law]["max_joint_torque_Nm"]) for law in laws}
    ok = all(
        f <= limits["thrust_N"] + 1e-9 and m <= limits["joint_torque_Nm"] + 1e-9
        for f, m in within.values()
    )
    return Check(
        4,
        f"all three stay within the actuator limits ({limits['thrust_N']:g} N, "
        f"{limits['joint_torque_Nm']:g} N m), commanded forces",
        ", ".join(f"{law}: {f:.1f} N / {m:.1f} N m" for law, (f, m) in within.items()),
        ok,
        "" if ok else _saturation_explanation(metrics, sampled),
    )


def _saturation_explanation(metrics: dict[str, Any], sampled: bool) -> str:
    """Why the commanded forces exceed the actuator limits, from the measured numbers."""
    laws = metrics["laws"]
    numerics = metrics.get("numerics", {})
    sat = ", ".join(f"{law} {100 * laws[law]['saturated_fraction']:.1f} %" for law in laws)
    chattering = [law for law, m in laws.items() if m.get("chattering_N_per_step", 0.0) > CHATTER]
    sustained = (
        f" (for {', '.join(chattering)} not a spike: its thrusts chatter after the "
        "transient, so it stays saturated)"
        if chattering
        else ""
    )
    why = (
        "The commanded (allocated, unsaturated) actuator forces exceed the limits in the "
        f"initial spike{sustained}; the allocator saturates them (fraction of saturated "
        f"steps: {sat}). The start pose's thruster matrix is ill-conditioned "
        "(smallest singular value of its base block "
        f"{numerics.get('sigma_min_B_base', 0):.3f}), so the base wrench asked by the "
        "0.25 m offset needs large thrusts."
    )
    rates = numerics.get("sliding_mode_rate_per_s")
    if sampled and rates and max(rates) * metrics["dt_s"] > 2:
        why += (
            " For alternative 3 the smoothed sign term is also stiff: its slope "
            "K_S/(eps lambda_min(Mbar_i)) is "
            + ", ".join(f"{r:.0f}" for r in rates)
            + f" 1/s per level against 2/dt = {2 / metrics['dt_s']:.0f} 1/s of the "
            "sampled loop, so the sampled sliding-mode term chatters."
        )
    return why


def _with_why(c: Check, why: str) -> Check:
    return Check(c.claim, c.text, c.measured, c.holds, why)


def _chattering_explanation(metrics: dict[str, Any]) -> str:
    """Why alternative 3 misbehaves in a sampled loop, from the measured numbers (or "")."""
    laws = metrics["laws"]
    smc = laws.get("sliding_mode", {})
    rates = metrics.get("numerics", {}).get("sliding_mode_rate_per_s", [])
    if smc.get("chattering_N_per_step", 0.0) <= CHATTER or not rates:
        return ""
    others = ", ".join(
        f"{law} {m.get('chattering_N_per_step', 0.0):.3f} N" for law, m in laws.items()
    )
    return (
        "alternative 3 chatters in this sampled loop: after the transient its applied thrusts "
        f"change by {smc['chattering_N_per_step']:.1f} N per sample on average ({others}). "
        "The slope of the smoothed sign term, K_S/(eps lambda_min(Mbar_i)) = "
        + ", ".join(f"{r:.0f}" for r in rates)
        + f" 1/s per level, exceeds the 2/dt = {2 / metrics['dt_s']:.0f} 1/s that a loop "
        f"sampled every {1e3 * metrics['dt_s']:g} ms can follow; the paper's analysis is in "
        "continuous time"
        + (
            " (its column: the same law with the controller at every RK4 stage)."
            if "continuous" in metrics
            else ". Sampled every 0.1 ms the chattering is gone (docs/results/fine/report.md)."
        )
    )


def continuous_view(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` with its continuous-time study in place of the sampled one (the input of
    :func:`evaluate_claims` for the continuous column)."""
    cont = metrics["continuous"]
    return {
        **metrics,
        "laws": cont["laws"],
        "control": cont["control"],
        "continuous_time": True,
    }


def _metric_tables(laws: dict[str, Any]) -> list[str]:
    """The per-task error table and the actuator table of one study's laws."""
    lines = [
        "| law | task | RMS after | max after | final | max in transient |",
        "|---|---|---|---|---|---|",
    ]
    for law, m in laws.items():
        for task, t in m["tasks"].items():
            unit, scale = ("mm", 1e3) if task == "ee_position" else ("mrad", 1e3)
            lines.append(
                f"| {law} | {task} | {scale * t['rms_after_transient']:.3f} {unit} | "
                f"{scale * t['max_after_transient']:.3f} {unit} | {scale * t['final']:.3f} {unit}"
                f" | {scale * t.get('max_transient', float('nan')):.1f} {unit} |"
            )
    lines += [
        "",
        "| law | max thrust (commanded) | max joint torque (commanded) | after transient | "
        "saturated steps | thrust change per 1 ms after transient | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for law, m in laws.items():
        lines.append(
            f"| {law} | {m['max_thrust_N']:.1f} N | {m['max_joint_torque_Nm']:.1f} N m | "
            f"{m['max_thrust_after_transient_N']:.1f} N / "
            f"{m['max_joint_torque_after_transient_Nm']:.1f} N m | "
            f"{100 * m['saturated_fraction']:.1f} % | "
            f"{m.get('chattering_N_per_step', float('nan')):.3f} N | {m['wall_time_s']:.0f} s |"
        )
    return lines


def _continuous_header(metrics: dict[str, Any]) -> list[str]:
    cont = metrics["continuous"]
    steps = ", ".join(
        f"{law} {1e3 * dt:g} ms (fastest rate {max(cont['rates_per_s'][law]):.0f} 1/s)"
        for law, dt in cont["dt_s"].items()
    )
    return [
        "## In continuous time (the paper's analysis)",
        "",
        "The same study with the controller evaluated at every stage of the RK4 scheme (no "
        "sampling, no hold), each law's step chosen for the fastest rate of its closed loop at "
        f"the start, rate x step <= {cont['max_rate_dt']:g} (RK4 is stable up to 2.785): "
        f"{steps}. Logged every {1e3 * cont['log_period_s']:g} ms, with each interval's "
        "min and max of the actuator signals (figures fig3-continuous, fig4-continuous).",
        "",
    ]


def render_report(metrics: dict[str, Any], notes: list[str] | None = None) -> str:
    """Markdown: run parameters, per-law metrics, and the claims table (with a continuous-time
    column when ``metrics`` has the continuous-time study)."""
    continuous = "continuous" in metrics
    lines = [
        f"# Paper study: {metrics['scenario']}",
        "",
        f"Duration {metrics['duration_s']:g} s, RK4 step {1e3 * metrics['dt_s']:g} ms, "
        f"control {metrics.get('control', 'sampled every step, zero-order hold')}"
        + (", and the same in continuous time (below)." if continuous else "."),
        "",
        "## Metrics (errors: Euclidean norm of the task error; after the transient = t >= "
        f"{metrics.get('motion_start_s', 0):g} s)",
        "",
        *(
            [
                f"**The run ends before the transient is over (t = "
                f"{metrics.get('motion_start_s', 0):g} s): every 'after' value below is that of "
                "the last sample.**",
                "",
            ]
            if not all(m.get("transient_over", True) for m in metrics["laws"].values())
            else []
        ),
        *_metric_tables(metrics["laws"]),
    ]
    if continuous:
        lines += ["", *_continuous_header(metrics), *_metric_tables(metrics["continuous"]["laws"])]
    checks = evaluate_claims(metrics)
    cont_checks = evaluate_claims(continuous_view(metrics)) if continuous else []
    if checks:
        lines += ["", "## The paper's claims (docs/control.md, 'What the paper reports')", ""]
        if cont_checks:
            lines += [
                "| claim | check | sampled: measured | holds | continuous time: measured | holds |",
                "|---|---|---|---|---|---|",
            ]
            for c, k in zip(checks, cont_checks, strict=True):
                lines.append(
                    f"| {c.claim} | {c.text} | {c.measured} | {_verdict(c)} | {k.measured} | "
                    f"{_verdict(k)} |"
                )
        else:
            lines += ["| claim | check | measured | holds here |", "|---|---|---|---|"]
            for c in checks:
                lines.append(f"| {c.claim} | {c.text} | {c.measured} | {_verdict(c)} |")
        for label, group in (("", checks), (" in continuous time", cont_checks)):
            failed = [c for c in group if not c.holds]
            if failed:
                lines += ["", f"### Where a check does not hold{label}", ""]
                for c in failed:
                    lines.append(
                        f"- Claim {c.claim}, '{c.text}': {c.why or 'see the measured values.'}"
                    )
    for note in notes or []:
        lines += ["", note]
    return "\n".join(lines) + "\n"


def _verdict(c: Check) -> str:
    return "yes" if c.holds else "**no**"
