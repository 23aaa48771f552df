"""The ``eelume`` command line.

* ``eelume paper``: the paper's simulation study (Section VI) for the three control laws
  (``--format zarr``: its result files as ``.zarr.zip`` instead of the compact ``.npz``; as
  ``eelume run``);
* ``eelume replay RESULT``: play a saved simulation in meshcat, or export it as HTML;
* ``eelume convert RESULT [OUT]``: a result in another format (the studies' compact ``.npz``
  to Zarr ``.zarr.zip`` or HDF5 ``.h5``, labelled arrays with units that zarr, xarray or h5py
  open, or back);
* ``eelume bench [--json FILE] [--quick]``: the benchmarks of benchmarks/README.md (the
  harness benchmarks/harness.py of a source checkout);
* ``eelume info``: a summary of the Eelume model;
* ``eelume check URDF_OR_NAME [SIDECAR]``: the model doctor (exit 1 when a check fails);
* ``eelume import-uuv FILE -o SIDECAR``: uuv_simulator / DAVE plugin blocks to a sidecar;
* ``eelume run SCENARIO``: the study of any scenario file, chosen by its ``kind`` key
  (eelume.study.registry: paper, stack, interaction, docking, actuators);
* ``eelume sweep SPEC.toml [--out DIR] [--scheduler ADDRESS] [--workers N] [--dashboard
  HOST:PORT] [--executor dask|processes|serial]``: a Monte-Carlo sweep, on Dask by default
  (exit code 1 when some samples failed or diverged).
* ``eelume export SCENARIO --law LAW --out DIR [--prefix P] [--samples N] [--verify]``: the
  scenario's control sample as a standalone C library (eelume.export, docs/export.md; exit code
  1 when ``--verify`` finds a failure).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from eelume import __version__
from eelume.errors import EelumeError, ParameterError

__all__ = ["main"]


def share_percent(fraction: float) -> str:
    """``fraction`` (of the samples, in [0, 1]) as a percentage that never hides a non-zero
    share: ``"0.0 %"`` only for zero, two significant digits below 0.1 % (``"0.02 %"``),
    ``"<0.01 %"`` below that, ``">99.9 %"`` for a share that would round to 100 % without
    being all."""
    p = 100.0 * fraction
    if p == 0.0 or p >= 0.1:
        text = f"{p:.1f} %"
        return ">99.9 %" if text == "100.0 %" and p < 100.0 else text
    return "<0.01 %" if p < 0.01 else f"{p:.2g} %"


def _paper(args: argparse.Namespace) -> int:
    """``eelume paper``: the paper study (kind "paper"), the committed scenario by default."""
    from eelume.study.kinds import read_kind
    from eelume.study.paper import PaperStudy

    if args.scenario is not None:
        kind = read_kind(args.scenario)
        if kind != "paper":
            raise ParameterError(
                f"--scenario {args.scenario}: the file's kind is {kind!r}, not 'paper' (eelume "
                f"paper runs the paper study): run it with `eelume run {args.scenario}`"
            )
    return _run_study(PaperStudy.load(args.scenario), args)


def _run(args: argparse.Namespace) -> int:
    """``eelume run FILE``: the study of any scenario file, by its ``kind``."""
    from eelume.study.registry import load_study

    return _run_study(load_study(args.file), args)


#: the options of `eelume paper` / `eelume run` that only some kinds of study take
_LAW_KINDS = (
    "paper",
    "stack",
    "actuators",
)  # the others run the variants of their [interaction] table


def _run_study(study: Any, args: argparse.Namespace) -> int:
    """Apply the command line to ``study``, run it (:func:`eelume.study.study.run_study`) and
    print its summary."""
    from eelume.study.study import FORMATS, run_study

    where = f"{study.scenario.source} is a study of kind {study.kind!r}"
    if args.laws and study.kind not in _LAW_KINDS:
        raise ParameterError(
            f"{where}: --laws does not apply (its variants are [interaction].variants)"
        )
    if args.sampled_only and study.kind != "paper":
        raise ParameterError(f"{where}: --sampled-only applies to the paper study only")
    if args.meshcat and not study.replays():
        raise ParameterError(f"{where}: it writes no replays (--meshcat)")
    if args.processes is not None and args.processes < 1:
        raise ParameterError(f"--processes must be a positive integer, got {args.processes}")
    if study.kind == "paper":
        study.continuous_study = not args.sampled_only
    study = study.with_overrides(
        duration=args.duration,
        dt=args.dt,
        laws=None if args.laws is None else tuple(args.laws.split(",")),
        continuous=True if args.continuous else None,
        control_period=args.control_period,
    )
    sc, out = study.scenario, Path(args.out)
    names = ", ".join(v.name for v in study.variants() if v.group != "continuous")
    print(
        f"eelume {args.command}: {study.kind} study {sc.name!r} ({sc.source}), "
        f"{sc.simulation.duration:g} s at dt = {1e3 * sc.simulation.dt:g} ms, {names} -> {out}/",
        file=sys.stderr,
    )
    metrics = run_study(
        study,
        out,
        executor="processes" if args.processes is not None else None,
        processes=args.processes,
        backend=args.backend,
        meshcat=args.meshcat,
        format=args.format,
    )
    for line in _SUMMARIES[study.kind](study, metrics):
        print(line)
    html = ", <name>.html (meshcat replays, offline)" if args.meshcat else ""
    files = _FILES[study.kind].replace(".npz", FORMATS[args.format])
    print(f"wrote {out}/metrics.json, report.md, {files}{html}, manifest.json")
    return 0


def _run_options(parser: argparse.ArgumentParser, *, out: str) -> None:
    """The options of ``eelume paper`` and ``eelume run``, which both run one study
    (:func:`_run_study`); ``out``: the default output directory."""
    parser.add_argument("--duration", type=float, help="simulated time [s]")
    parser.add_argument("--dt", type=float, help="RK4 step [s]")
    parser.add_argument(
        "--control-period",
        type=float,
        help="controller sampling period [s], a multiple of the step",
    )
    parser.add_argument("--out", default=out, help="output directory")
    parser.add_argument(
        "--backend",
        choices=("compiled", "numpy"),
        default="compiled",
        help="how the controller and the plant compute: compiled (default, generated C) or "
        "numpy (the readable NumPy + Pinocchio oracle)",
    )
    parser.add_argument(
        "--format",
        choices=("npz", "zarr"),
        default="npz",
        help="result files: npz (default, the compact format of this package) or zarr "
        "(.zarr.zip: labelled arrays that zarr and xarray open without it; the zarr extra)",
    )
    parser.add_argument(
        "--laws",
        "--law",
        dest="laws",
        help="comma-separated laws, e.g. impedance,sliding,sliding_mode (default: the "
        "scenario's; paper, stack and actuator studies)",
    )
    parser.add_argument(
        "--continuous",
        action="store_true",
        help="evaluate the controller at every RK4 stage (no zero-order hold)",
    )
    parser.add_argument(
        "--sampled-only",
        action="store_true",
        help="skip the scenario's [continuous_study] (the laws in continuous time; paper studies)",
    )
    parser.add_argument(
        "--processes",
        type=int,
        help="run the variants in this many worker processes (default: the paper study one "
        "per core, or one per run if that finishes earlier, eelume.study.study.worker_count; "
        "the other studies one after the other)",
    )
    parser.add_argument(
        "--meshcat",
        action="store_true",
        help="after the run, a self-contained HTML meshcat replay of every variant (paper, "
        "interaction and docking studies)",
    )


def _paper_lines(study: Any, metrics: dict[str, Any]) -> list[str]:
    studies = [("", metrics["laws"])]
    if "continuous" in metrics:
        studies.append((" (continuous time)", metrics["continuous"]["laws"]))
    lines = []
    for label, law, m in ((label, law, m) for label, laws in studies for law, m in laws.items()):
        t = m["tasks"]
        when = "after the transient" if m.get("transient_over", True) else "at the last sample"
        lines.append(
            f"{law:>13}: {when} max |x~1| = "
            f"{1e3 * t['ee_position']['max_after_transient']:.2f} mm, RMS |x~2| = "
            f"{1e3 * t['ee_orientation']['rms_after_transient']:.2f} mrad, RMS |x~3| = "
            f"{1e3 * t['joints']['rms_after_transient']:.2f} mrad; max thrust "
            f"{m['max_thrust_N']:.1f} N, saturated {share_percent(m['saturated_fraction'])} "
            f"({m['wall_time_s']:.0f} s){label}"
        )
    return lines


def _stack_lines(study: Any, metrics: dict[str, Any]) -> list[str]:
    lines = []
    for law, m in metrics["laws"].items():
        when = "after the transient" if m.get("transient_over", True) else "at the last sample"
        errors = ", ".join(
            f"{name} {t['max_after_transient']:.3g}" for name, t in m["tasks"].items()
        )
        lines.append(
            f"{law:>13}: {when} max |x~| = {errors} (m | rad); max thrust "
            f"{m['max_thrust_N']:.1f} N, saturated {share_percent(m['saturated_fraction'])} "
            f"({m['wall_time_s']:.0f} s)"
        )
    return lines


def _interaction_lines(study: Any, metrics: dict[str, Any]) -> list[str]:
    order = study.scenario.tasks.order
    return [
        f"{variant:>20}: push force {m['push_force_N']:.3f} N (predicted "
        f"{m['push_force_predicted_N']:.3f} N), contact losses "
        f"{m['contact_losses_before_retract']}, max |x~{len(order)}| in contact "
        f"{m['lower_task_errors'][order[-1]]['max_in_contact']:.2e}"
        for variant, m in metrics["variants"].items()
    ]


def _docking_lines(study: Any, metrics: dict[str, Any]) -> list[str]:
    import numpy as np

    return [
        f"{variant:>20}: preload force {np.linalg.norm(m['preload']['force_N']):.3f} N "
        f"(predicted {np.linalg.norm(m['preload']['force_predicted_N']):.3f} N), max change "
        f"in the move {m['move']['max_force_change_N']:.3f} N"
        for variant, m in metrics["variants"].items()
    ]


#: what `eelume paper` / `eelume run` print per kind of study, and the files it names
def _actuator_lines(study: Any, metrics: dict[str, Any]) -> list[str]:
    lines = []
    for label, run in metrics["runs"].items():
        for law, m in run["laws"].items():
            kept = f"lost at {m['diverged_at_s']:.1f} s" if m["diverged"] else "kept"
            e1 = m["tasks"]["ee_position"]["max_0.2_2s"]
            peak = "-" if e1 is None else f"{1e3 * e1:.1f} mm"
            lines.append(f"  {label:>16} {law:<13} max x~1 0.2-2 s {peak}, top task {kept}")
    return lines


_SUMMARIES: dict[str, Callable[[Any, dict[str, Any]], list[str]]] = {
    "actuators": _actuator_lines,
    "paper": _paper_lines,
    "stack": _stack_lines,
    "interaction": _interaction_lines,
    "docking": _docking_lines,
}
_FILES = {
    "actuators": "saturation, lag, sensing, propeller figures (.png, .svg), <label>-<law>.npz",
    "paper": "fig2-4 (.png, .svg), <law>.npz (and -continuous)",
    "stack": "fig3-4 (.png, .svg), <law>.npz",
    "interaction": "contact_force, lower_tasks (.png, .svg), <variant>.npz",
    "docking": "dock_wrench, lower_tasks (.png, .svg), <variant>.npz",
}


def _convert(args: argparse.Namespace) -> int:
    """``eelume convert RESULT [OUT]``: a result file in the other format (module doc)."""
    from eelume.outputs import check_output
    from eelume.sim.result import ZARR_SUFFIX, SimulationResult, result_stem, result_suffix

    source = Path(args.result)
    other = ".npz" if result_suffix(source) == ZARR_SUFFIX else ZARR_SUFFIX
    # default: here, not beside the input (a finished run directory is never written into)
    target = Path(args.out) if args.out is not None else Path(result_stem(source) + other)
    if target.exists() and not args.force:
        raise ParameterError(f"OUT {target} exists (--force replaces it)")
    check_output(target, inputs=[source], option="OUT")
    path = SimulationResult.load(source).save(target, precision=args.precision)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) from {source}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from eelume.outputs import check_output
    from eelume.study.rundir import MANIFEST, verify
    from eelume.viz.viewer import replay

    result = Path(args.result)
    if args.html and (args.host is not None or args.zmq_url is not None):
        raise ParameterError("--host and --zmq-url are for a live replay: --html starts no server")
    if args.zmq_url is not None and args.host is not None:
        raise ParameterError("--host is the address of the server replay starts: no --zmq-url")
    if args.html:  # never the result itself (any link to it), never into a finished run
        check_output(args.html, inputs=[result], option="--html", create_parents=True)
    if (result.parent / MANIFEST).is_file() or (result.parent / "metrics.json").is_file():
        for problem in verify(result.parent):  # a run directory of eelume paper
            print(f"eelume replay: warning: {problem}", file=sys.stderr)
    if args.html:
        print(f"wrote {replay(Path(args.result), html=Path(args.html))}")
        return 0
    host = {} if args.host is None else {"host": args.host}
    viewer = replay(Path(args.result), zmq_url=args.zmq_url, open=args.open, **host)
    print(f"meshcat replay of {args.result} at {viewer.url()}; Ctrl-C to stop", file=sys.stderr)
    try:
        viewer.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from eelume.extras import require_extra

    require_extra("sweep", "eelume sweep")
    from eelume.study.kinds import read_kind
    from eelume.study.sweep import run_sweep
    from eelume.study.sweep_spec import load_sweep_spec

    kind = read_kind(args.spec)
    if kind != "sweep":
        raise ParameterError(
            f"{args.spec}: the file's kind is {kind!r}, not 'sweep': run it with "
            f"`eelume run {args.spec}`"
        )

    spec = load_sweep_spec(args.spec)
    out = Path(args.out) if args.out else Path("results") / "sweeps" / spec.name
    dashboard = {} if args.dashboard is None else {"dashboard": args.dashboard}
    s = run_sweep(
        spec,
        out,
        scheduler=args.scheduler,
        workers=args.workers,
        executor=args.executor,
        **dashboard,
    )
    print(
        f"eelume sweep: {out}: {s.ok} ok, {s.diverged} diverged, {s.failed} failed of "
        f"{s.total} runs ({s.computed} computed now, {s.skipped} already there) in "
        f"{s.wall_time_s:.0f} s"
    )
    if s.complete:
        from eelume.study.robustness import write_maps

        for path in write_maps(spec, out):
            print(f"wrote {path}")
    return 0 if s.ok == s.total else 1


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


def _check(args: argparse.Namespace) -> int:
    import math

    from eelume.errors import ModelFileError
    from eelume.model.doctor import MAX_SAMPLES, check_model

    pose = None
    if args.pose is not None:
        try:
            degrees = [float(x) for x in args.pose.split(",") if x.strip()]
        except ValueError as exc:
            raise ParameterError(
                f"--pose must be comma-separated joint angles in degrees: {exc}"
            ) from exc
        if not all(math.isfinite(x) for x in degrees):
            raise ParameterError(f"--pose: joint angles must be finite degrees, got {args.pose!r}")
        pose = [math.radians(x) for x in degrees]
    if not 1 <= args.samples <= MAX_SAMPLES:
        raise ParameterError(
            f"--samples must be an integer in [1, {MAX_SAMPLES}], got {args.samples}"
        )
    if args.seed < 0:
        raise ParameterError(f"--seed must be an integer >= 0, got {args.seed}")
    if not args.buoyancy_tolerance >= 0:  # NaN too
        raise ParameterError(
            f"--buoyancy-tolerance must be a number >= 0 (the largest accepted |B/W - 1|), got "
            f"{args.buoyancy_tolerance}"
        )
    try:
        report = check_model(
            args.robot,
            args.sidecar,
            pose=pose,
            samples=args.samples,
            seed=args.seed,
            buoyancy_tolerance=args.buoyancy_tolerance,
        )
    except (ParameterError, ModelFileError) as exc:
        if str(exc).startswith("pose: "):  # the angles do not fit the model: name the option
            raise ParameterError(f"--pose {args.pose}: {str(exc)[6:]}") from exc
        raise
    print(report.table())
    for failure in report.failures:
        print(f"eelume check: FAIL {failure.name}: {failure.reason}", file=sys.stderr)
    return 0 if report.ok else 1


def _import_uuv(args: argparse.Namespace) -> int:
    from eelume.model.uuv_import import import_uuv

    result = import_uuv(
        args.file,
        args.out,
        urdf_out=args.urdf,
        package_paths=args.package_path or (),
        xacro_args=_xacro_args(args.xacro_arg or ()),
        **({} if args.thrust_limit is None else {"default_thrust_limit": args.thrust_limit}),
    )
    for warning in result.warnings:
        print(f"eelume import-uuv: warning: {warning}", file=sys.stderr)
    for note in result.notes:
        print(f"eelume import-uuv: note: {note}", file=sys.stderr)
    urdf = result.urdf or args.file
    if result.urdf is not None:
        print(f"wrote {result.urdf}: the prepared URDF (the notes say what changed)")
    print(
        f"wrote {args.out}: {len(result.links)} links, {len(result.thrusters)} thrusters "
        f"(check it: eelume check {urdf} {args.out})"
    )
    return 0


def _xacro_args(pairs: list[str] | tuple[str, ...]) -> dict[str, str]:
    """``NAME:=VALUE`` pairs (roslaunch's form) as a mapping."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition(":=")
        if not sep or not name:
            raise ParameterError(f"--xacro-arg {pair!r}: expected NAME:=VALUE")
        out[name] = value
    return out


def _export(args: argparse.Namespace) -> int:
    from eelume.export import export_library, verify_library, write_timing

    lib = export_library(args.file, args.law, args.out, prefix=args.prefix, samples=args.samples)
    print(
        f"eelume export: {lib.scenario!r} law {lib.law!r} ({lib.saturation}) -> {lib.directory}/ "
        f"(prefix {lib.prefix}, nq {lib.nq}, nv {lib.nv}, n_u {lib.n_u}, {lib.n_p} parameters; "
        f"{lib.n_samples} recorded states, {lib.n_saturated} saturated)"
    )
    if not args.verify:
        print(f"build and check it: make -C {lib.directory} check")
        return 0
    report = verify_library(lib.directory, optimisation=args.opt)
    write_timing(lib.directory, report)
    t = report.timing_us
    print(
        f"make check (OPT={args.opt}): max relative error u {report.max_rel_u:.2e}, tau "
        f"{report.max_rel_tau:.2e}; step median {t['median']:.2f} us, p99 {t['p99']:.2f}, "
        f"p99.9 {t['p99.9']:.2f}, max {t['max']:.1f}; bad input "
        f"{sum(ok for _, ok in report.bad_input.values())}/{len(report.bad_input)} as documented: "
        f"{'PASSED' if report.passed else 'FAILED'}"
    )
    return 0 if report.passed else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eelume", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of an unexpected error"
    )
    talk = parser.add_mutually_exclusive_group()
    talk.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="also the debug lines (logger eelume at DEBUG): every traced structure, fallbacks",
    )
    talk.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress display and no phase lines; warnings and errors only",
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {__version__} (eelume-tpic)",
        help="print the installed version (eelume.__version__) and exit",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_paper(sub)
    _add_convert(sub)
    _add_replay(sub)
    _add_bench(sub)
    _add_sweep(sub)
    _add_info(sub)
    _add_check(sub)
    _add_import_uuv(sub)
    _add_run(sub)
    _add_export(sub)
    return parser


def _add_study_command(
    sub: Any, name: str, summary: str, source: tuple[str, str], out: str, func: Any
) -> None:
    """A subcommand that runs one study: its input (``source``: the argument's name or flag
    and help), the run options (:func:`_run_options`, output by default in ``out``) and the
    function it calls."""
    p = sub.add_parser(name, help=summary)
    p.add_argument(source[0], help=source[1])
    _run_options(p, out=out)
    p.set_defaults(func=func)


def _add_paper(sub: Any) -> None:
    """The ``eelume paper`` subcommand."""
    _add_study_command(
        sub,
        "paper",
        "the paper's simulation study (Section VI)",
        (
            "--scenario",
            "a scenario TOML file of kind 'paper' (default: the paper's study; other kinds: "
            "eelume run FILE)",
        ),
        "results/paper",
        _paper,
    )


def _add_convert(sub: Any) -> None:
    """The ``eelume convert`` subcommand."""
    c = sub.add_parser(
        "convert",
        help="a result file in another format: the studies' compact .npz to Zarr (.zarr.zip, "
        "the default: labelled arrays with units for zarr and xarray, as compact) or HDF5 (.h5, "
        "for h5py, HDFView, MATLAB; 5x larger), or back",
    )
    c.add_argument("result", help="a result file (.npz, .zarr.zip or .h5) written by a simulation")
    c.add_argument(
        "out",
        nargs="?",
        help="the file to write, its suffix the format (default: RESULT's name as .zarr.zip, "
        "or as .npz for a .zarr.zip RESULT; here)",
    )
    c.add_argument(
        "--precision",
        choices=("compact", "full"),
        default="compact",
        help="compact: t, q, v float64 and the rest float32 (as the studies save); full: every "
        "array at its logged dtype",
    )
    c.add_argument("--force", action="store_true", help="replace an existing OUT")
    c.set_defaults(func=_convert)


def _add_replay(sub: Any) -> None:
    """The ``eelume replay`` subcommand."""
    r = sub.add_parser("replay", help="replay a saved simulation result in meshcat")
    r.add_argument(
        "result", help="a result file (.npz, or a converted .h5) written by a simulation"
    )
    r.add_argument("--html", help="write a self-contained HTML replay instead of serving it")
    r.add_argument("--zmq-url", help="an already running meshcat server (default: start one)")
    r.add_argument("--open", action="store_true", help="open the replay in the web browser")
    r.add_argument(
        "--host",
        help="address the started meshcat server's web page listens on (default 127.0.0.1: "
        "this machine only; 0.0.0.0 opens it to the network)",
    )
    r.set_defaults(func=_replay)


def _add_bench(sub: Any) -> None:
    """The ``eelume bench`` subcommand."""
    # `eelume bench ...` is handed to the harness of benchmarks/ whole (_bench, main below)
    sub.add_parser(
        "bench",
        help="controller, plant and study benchmarks of a source checkout (eelume bench --help)",
    )


def _add_sweep(sub: Any) -> None:
    """The ``eelume sweep`` subcommand."""
    w = sub.add_parser("sweep", help="a Monte-Carlo sweep of the study on Dask")
    w.add_argument("spec", help="sweep spec TOML file (e.g. eelume/sweeps/robustness.toml)")
    w.add_argument("--out", help="output directory (default results/sweeps/<name>)")
    w.add_argument("--scheduler", help="address of a running Dask scheduler (tcp://host:8786)")
    w.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    w.add_argument(
        "--dashboard",
        metavar="HOST:PORT",
        help="where the local cluster's Dask dashboard listens (default 127.0.0.1, any free "
        "port: this machine only; 0.0.0.0:8787 opens it to the network)",
    )
    w.add_argument(
        "--executor",
        choices=("dask", "processes", "serial"),
        default="dask",
        help="where the samples run (eelume.study.study.execute): dask (default), processes "
        "(--workers local processes, no cluster) or serial (this process)",
    )
    w.set_defaults(func=_sweep)


def _add_info(sub: Any) -> None:
    """The ``eelume info`` subcommand."""
    i = sub.add_parser("info", help="summary of the Eelume model")
    i.set_defaults(func=_info)


def _add_check(sub: Any) -> None:
    """The ``eelume check`` subcommand."""
    c = sub.add_parser("check", help="the model doctor: is a robot description sane?")
    c.add_argument("robot", help="a URDF file or a named robot (eelume, bluevolta_bravo7_gripper)")
    c.add_argument(
        "sidecar",
        nargs="?",
        help="hydrodynamic sidecar (default: the shipped one or <stem>.hydro.toml beside the URDF)",
    )
    c.add_argument(
        "--pose", help="joint angles [deg], comma-separated: a second pose for the thruster check"
    )
    c.add_argument("--samples", type=int, default=5, help="random states for M and Mdot - 2C")
    c.add_argument("--seed", type=int, default=0, help="seed of the random states")
    c.add_argument(
        "--buoyancy-tolerance",
        type=float,
        default=0.05,
        help="largest accepted |B/W - 1| (default 0.05)",
    )
    c.set_defaults(func=_check)


def _add_import_uuv(sub: Any) -> None:
    """The ``eelume import-uuv`` subcommand."""
    u = sub.add_parser(
        "import-uuv", help="uuv_simulator / DAVE hydrodynamic and thruster plugins -> sidecar"
    )
    u.add_argument(
        "file", help="a .xacro, URDF or SDF description with the Gazebo plugin blocks, unchanged"
    )
    u.add_argument("-o", "--out", required=True, help="the sidecar to write (.hydro.toml)")
    u.add_argument(
        "--package-path",
        action="append",
        metavar="DIR|PKG=DIR",
        help="where $(find PKG) of a xacro file looks: a directory searched for package.xml "
        "(as ROS_PACKAGE_PATH), or PKG=DIR; repeatable (default: $ROS_PACKAGE_PATH)",
    )
    u.add_argument(
        "--xacro-arg",
        action="append",
        metavar="NAME:=VALUE",
        help="the value of a <xacro:arg> of a xacro file (e.g. namespace:=rov); repeatable",
    )
    u.add_argument(
        "--urdf",
        help="where to write the prepared URDF when the source is xacro or needs edits "
        "(default: beside the sidecar, NAME.urdf)",
    )
    u.add_argument(
        "--thrust-limit",
        type=float,
        help="N, for thrusters without <thrustMin>/<thrustMax> (default 2000, the max_thrust "
        "of uuv_simulator's RexROV thruster manager)",
    )
    u.set_defaults(func=_import_uuv)


def _add_run(sub: Any) -> None:
    """The ``eelume run`` subcommand."""
    _add_study_command(
        sub,
        "run",
        "run the study of a scenario file, chosen by its kind",
        (
            "file",
            "scenario TOML file (eelume/study/scenarios/*.toml or yours); its key 'kind' "
            "names the study: paper, stack, interaction, docking or actuators",
        ),
        "results/run",
        _run,
    )


def _add_export(sub: Any) -> None:
    """The ``eelume export`` subcommand."""
    x = sub.add_parser("export", help="a scenario's control sample as a standalone C library")
    x.add_argument("file", help="scenario TOML file (paper format or a [stack] file)")
    x.add_argument("--law", required=True, help="impedance, sliding, sliding_mode or yours")
    x.add_argument("--out", required=True, help="the directory to write (new or empty)")
    x.add_argument("--prefix", help="prefix of every C name (default tpic_<law>)")
    x.add_argument("--samples", type=int, default=1000, help="recorded control samples (>= 1000)")
    x.add_argument(
        "--verify",
        action="store_true",
        help="build a copy with make and run its test program (1e-12, timing, bad input)",
    )
    x.add_argument("--opt", default="-O2 -march=native", help="OPT of make for --verify")
    x.set_defaults(func=_export)


def _terminate_cleanly() -> Callable[[], None]:
    """SIGTERM ends the command like Ctrl-C: the with-blocks and finally clauses run, so that
    worker processes are terminated, a staged run directory is removed and a meshcat server is
    closed (the default action would kill this process alone). The request is also recorded
    (:mod:`eelume.interrupt`), so that the next loop ends the command where Python dropped the
    exception (raised inside a finalizer). Main thread only; returns the function that
    restores the previous handler and forgets the request."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    from eelume import interrupt

    def handler(signum: int, frame: object) -> None:
        interrupt.request(f"signal {signum}")  # raised again by the loops if this one is lost
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)

    def restore() -> None:
        signal.signal(signal.SIGTERM, previous)
        interrupt.clear()

    return restore


class _StderrHandler(logging.StreamHandler):
    """A log handler writing to whatever ``sys.stderr`` is at each record: the progress
    display (:mod:`eelume.progress`, rich) redirects stderr while it is live, so a log line is
    printed above it instead of through it."""

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr  # not setStream: it would flush the previous stream first
        super().emit(record)


def configure_output(*, verbose: bool = False, quiet: bool = False) -> None:
    """What the command says on stderr: the logger ``eelume`` at INFO (its phase lines, with
    their time of day; :mod:`eelume.progress`), at DEBUG with ``verbose``, at WARNING and no
    progress display with ``quiet``. One handler (a second call replaces it); :func:`main`
    removes it again (:func:`reset_output`) when the command ends."""
    from eelume import progress

    reset_output()
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", datefmt="%H:%M:%S"))
    logger = logging.getLogger("eelume")
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)
    progress.set_mode("off" if quiet else "auto")


def reset_output() -> None:
    """Undo :func:`configure_output`: no handler of the command on the logger ``eelume``, its
    level unset, the progress display ``"auto"``."""
    from eelume import progress

    logger = logging.getLogger("eelume")
    for old in [h for h in logger.handlers if isinstance(h, _StderrHandler)]:
        logger.removeHandler(old)
    logger.setLevel(logging.NOTSET)
    progress.set_mode("auto")


#: Where ``eelume bench`` looks for its harness first: benchmarks/ of the source checkout this
#: package runs from (an editable install); the benchmarks are not part of the installed package.
BENCH_HARNESS = Path(__file__).resolve().parent.parent / "benchmarks" / "harness.py"


def bench_harness(cwd: Path | None = None) -> Path | None:
    """benchmarks/harness.py of a source checkout (a directory with a pyproject.toml beside
    it): the one this package runs from (:data:`BENCH_HARNESS`), else the one of the current
    directory or of its nearest parent that has one (a checkout installed with ``pip install
    .``), else None."""
    here = (cwd or Path.cwd()).resolve()
    for path in (BENCH_HARNESS, *(d / "benchmarks" / "harness.py" for d in (here, *here.parents))):
        if path.is_file() and (path.parent.parent / "pyproject.toml").is_file():
            return path
    return None


def _bench(argv: list[str]) -> int:
    """``eelume bench ARGS``: ``main(ARGS)`` of the benchmark harness, benchmarks/harness.py of
    the source checkout (:func:`bench_harness`; loaded by path: benchmark code is no part of the
    runtime packages), or exit code 2 saying where the benchmarks are (an installed wheel has no
    benchmarks/ beside a pyproject.toml)."""
    import importlib.util

    path = bench_harness()
    if path is None:
        print(
            "eelume bench: error: the benchmarks ship with the source checkout, not with the "
            f"installed package (no {BENCH_HARNESS}, and none in this directory or above it): "
            "clone the repository and run `eelume bench` (or `python benchmarks/run.py`) in it",
            file=sys.stderr,
        )
        return 2
    spec = importlib.util.spec_from_file_location("harness", path)
    assert spec is not None and spec.loader is not None
    harness = importlib.util.module_from_spec(spec)
    sys.modules["harness"] = harness  # the name the benchmark scripts import it by
    spec.loader.exec_module(harness)
    return harness.main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:
        return _bench(argv[1:])
    args = build_parser().parse_args(argv)
    configure_output(verbose=args.verbose, quiet=args.quiet)
    restore = _terminate_cleanly()
    try:
        status = args.func(args)
        from eelume import interrupt

        interrupt.check()  # a SIGTERM whose exception Python dropped after the last loop
        return status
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
        reset_output()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
