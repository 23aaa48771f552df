"""The ``eelume`` command line.

* ``eelume paper``: the paper's simulation study (Section VI) for the three control laws;
* ``eelume replay RESULT``: play a saved simulation in meshcat, or export it as HTML;
* ``eelume bench [--json FILE] [--quick]``: the benchmarks of benchmarks/README.md;
* ``eelume info``: a summary of the Eelume model.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from eelume.errors import EelumeError, ParameterError

__all__ = ["main"]


def _paper(args: argparse.Namespace) -> int:
    from eelume.study.paper import run_paper
    from eelume.study.scenario import load_scenario

    sc = load_scenario(args.scenario).with_overrides(
        duration=args.duration,
        dt=args.dt,
        laws=None if args.laws is None else tuple(args.laws.split(",")),
        continuous=True if args.continuous else None,
        control_period=args.control_period,
    )
    if args.processes is not None and args.processes < 1:
        raise ParameterError(f"--processes must be a positive integer, got {args.processes}")
    out = Path(args.out)
    if args.scenario is not None and _interaction(sc, out, args):
        return 0
    print(
        f"eelume paper: scenario {sc.name!r} ({sc.source}), {sc.duration:g} s at dt = "
        f"{1e3 * sc.dt:g} ms, laws {', '.join(sc.laws)} -> {out}/",
        file=sys.stderr,
    )
    backend = "numpy" if args.reference else "compiled"
    metrics = run_paper(sc, out, processes=args.processes, backend=backend, meshcat=args.meshcat)
    for law, m in metrics["laws"].items():
        t = m["tasks"]
        when = "after the transient" if m.get("transient_over", True) else "at the last sample"
        print(
            f"{law:>13}: {when} max |x~1| = "
            f"{1e3 * t['ee_position']['max_after_transient']:.2f} mm, RMS |x~2| = "
            f"{1e3 * t['ee_orientation']['rms_after_transient']:.2f} mrad, RMS |x~3| = "
            f"{1e3 * t['joints']['rms_after_transient']:.2f} mrad; max thrust "
            f"{m['max_thrust_N']:.1f} N, saturated {100 * m['saturated_fraction']:.1f} % "
            f"({m['wall_time_s']:.0f} s)"
        )
    html = ", <law>.html (meshcat replays, offline)" if args.meshcat else ""
    print(
        f"wrote {out}/metrics.json, report.md, fig2-4 (.png, .svg), <law>.npz{html}, manifest.json"
    )
    return 0


def _interaction(sc: Any, out: Path, args: argparse.Namespace) -> bool:
    """A scenario with an ``[interaction]`` table is the interaction study (issue 15): run it
    (eelume.study.interaction) and return True; False for any other scenario."""
    from eelume.study.interaction import load_interaction, run_interaction

    spec = load_interaction(sc.source)
    if spec is None:
        return False
    unused = [
        flag
        for flag, value in (
            ("--laws", args.laws),
            ("--processes", args.processes),
            ("--reference", args.reference),
        )
        if value
    ]
    if unused:
        raise ParameterError(
            f"{sc.source} is an interaction study ([interaction]): {', '.join(unused)} do not "
            "apply (its variants are [interaction].variants, its controller the NumPy backend)"
        )
    print(
        f"eelume paper: interaction scenario {sc.name!r} ({sc.source}), {sc.duration:g} s at "
        f"dt = {1e3 * sc.dt:g} ms, variants {', '.join(spec.variants)} -> {out}/",
        file=sys.stderr,
    )
    metrics = run_interaction(sc, spec, out, meshcat=args.meshcat)
    for variant, m in metrics["variants"].items():
        print(
            f"{variant:>20}: push force {m['push_force_N']:.3f} N (predicted "
            f"{m['push_force_predicted_N']:.3f} N), contact losses "
            f"{m['contact_losses_before_retract']}, max |x~3| in contact "
            f"{m['lower_task_errors']['joints']['max_in_contact']:.2e} rad"
        )
    html = ", <variant>.html (meshcat replays with the contact forces)" if args.meshcat else ""
    print(
        f"wrote {out}/metrics.json, report.md, contact_force, lower_tasks (.png, .svg), "
        f"<variant>.npz{html}, manifest.json"
    )
    return True


def _replay(args: argparse.Namespace) -> int:
    from eelume.errors import OutputError
    from eelume.study.rundir import MANIFEST, verify
    from eelume.viz.viewer import replay

    result = Path(args.result)
    if args.html and Path(args.html).resolve() == result.resolve():
        raise OutputError(f"--html {args.html}: is the result file itself; choose another path")
    if (result.parent / MANIFEST).is_file() or (result.parent / "metrics.json").is_file():
        for problem in verify(result.parent):  # a run directory of eelume paper
            print(f"eelume replay: warning: {problem}", file=sys.stderr)
    if args.html:
        print(f"wrote {replay(Path(args.result), html=Path(args.html))}")
        return 0
    viewer = replay(Path(args.result), zmq_url=args.zmq_url, open=args.open)
    print(f"meshcat replay of {args.result} at {viewer.url()}; Ctrl-C to stop", file=sys.stderr)
    try:
        viewer.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


def _info(args: argparse.Namespace) -> int:
    from eelume.model.vehicle import VehicleModel

    m = VehicleModel.eelume()
    print(m)
    print("links:", ", ".join(m.link_names))
    print(
        "actuators:",
        ", ".join(
            f"{n} (|u| <= {lim:g})"
            for n, lim in zip(m.actuator_names, m.actuator_limits, strict=True)
        ),
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eelume", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of an unexpected error"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="the paper's simulation study (Section VI)")
    p.add_argument("--scenario", help="scenario TOML file (default: the paper's study)")
    p.add_argument("--duration", type=float, help="simulated time [s]")
    p.add_argument("--dt", type=float, help="RK4 step [s]")
    p.add_argument(
        "--control-period",
        type=float,
        help="controller sampling period [s], a multiple of the step",
    )
    p.add_argument("--out", default="results/paper", help="output directory")
    p.add_argument("--laws", help="comma-separated: impedance,sliding,sliding_mode")
    p.add_argument(
        "--continuous",
        action="store_true",
        help="evaluate the controller at every RK4 stage (no zero-order hold)",
    )
    p.add_argument("--processes", type=int, help="worker processes (default: min(laws, cores))")
    p.add_argument(
        "--reference",
        action="store_true",
        help="use the readable NumPy controller and plant instead of the compiled ones",
    )
    p.add_argument(
        "--meshcat",
        action="store_true",
        help="after the run, export a meshcat replay (HTML) of every law",
    )
    p.set_defaults(func=_paper)
    r = sub.add_parser("replay", help="replay a saved simulation result in meshcat")
    r.add_argument("result", help="a result file (.npz) written by a simulation")
    r.add_argument("--html", help="write a self-contained HTML replay instead of serving it")
    r.add_argument("--zmq-url", help="an already running meshcat server (default: start one)")
    r.add_argument("--open", action="store_true", help="open the replay in the web browser")
    r.set_defaults(func=_replay)
    # `eelume bench ...` is handed to eelume.bench.harness.main whole (see main below)
    sub.add_parser("bench", help="controller, plant and study benchmarks (eelume bench --help)")
    i = sub.add_parser("info", help="summary of the Eelume model")
    i.set_defaults(func=_info)
    return parser


def _terminate_cleanly() -> Callable[[], None]:
    """SIGTERM ends the command like Ctrl-C: the with-blocks and finally clauses run, so that
    worker processes are terminated, a staged run directory is removed and a meshcat server is
    closed (the default action would kill this process alone). Main thread only; returns the
    function that restores the previous handler."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)

    def restore() -> None:
        signal.signal(signal.SIGTERM, previous)

    return restore


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:
        from eelume.bench.harness import main as bench_main

        return bench_main(argv[1:])
    args = build_parser().parse_args(argv)
    restore = _terminate_cleanly()
    try:
        return args.func(args)
    except EelumeError as exc:
        print(f"eelume {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"eelume {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug or an unforeseen failure: one line, traceback on --debug
        if args.debug:
            raise
        print(
            f"eelume {args.command}: unexpected error: {type(exc).__name__}: {exc} "
            "(run `eelume --debug ...` for the traceback)",
            file=sys.stderr,
        )
        return 2
    finally:
        restore()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
