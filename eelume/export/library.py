"""``eelume export``: the control sample of a scenario as a standalone C library.

:func:`export_library` turns a scenario file (the paper's format or a ``[stack]`` file) and a
law into a directory that builds with the C compiler alone:

* ``<prefix>_casadi.c`` / ``.h`` -- CasADi's C code generation (standalone: no CasADi headers or
  runtime) of ``<prefix>_sample(q, v, t, p) -> (flags, out, checks, B_T[, factor])``: the plant's
  actuator matrix B(q) (the thrusters' LOCAL frame Jacobians), then the SAME graph the Python
  toolkit compiles for one sample, :class:`controllers.actuation.Actuation` (the controller step
  (19)-(20) with its traced references, the allocation and the saturation of the scenario), and
  its checks one by one (``Actuation.checks``); for ``saturation="priority"`` also
  ``<prefix>_priority(B_T, levels, factor, p_allocation)``, the allocator's
  priority-preserving step (p_allocation: the allocation's part of p);
* ``<prefix>.h`` / ``<prefix>.c`` -- the hand-written API (:mod:`eelume.export.c_sources`):
  the versioned parameter block (the step's parameter vector p, :func:`controllers._compiled`'s
  ``step_layout``, then the allocation's numbers, ``Allocator.parameter_layout``: the weights'
  W^-1/2 and the finite actuator limits; the layout names as fields), the caller-owned
  workspace, the state checks and ``<prefix>_step`` with its status bits;
* ``<prefix>_states.txt`` -- recorded states of a study run of the scenario from its start (the
  saturated start included) with the Python controller's u and tau at each
  (``Actuation.command``);
* ``<prefix>_test.c``, ``Makefile``, ``README.md``.

:func:`verify_library` builds a copy of the directory with ``make`` and runs the test program
(bit-compatibility to 1e-12, timing, bad input) and returns what it printed, parsed;
:func:`write_timing` puts its timing table into the export's README.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from controllers import TaskPriorityController
from controllers.actuation import Actuation
from controllers.laws import LAWS
from eelume.codegen import find_compiler
from eelume.errors import CodegenError, ParameterError, ScenarioError
from eelume.export import c_sources
from eelume.export.c_sources import STATES_FORMAT, TIMING_BEGIN, TIMING_END, LibrarySpec
from eelume.model.actuators import Allocator
from eelume.parameters import ParameterLayout
from eelume.study.setup import StudySetup

#: The fewest recorded control samples of an export (the bit-compatibility replay).
MIN_SAMPLES = 1000

_PREFIX = re.compile(r"[a-z][a-z0-9_]{0,40}")


@dataclass(frozen=True)
class ExportedLibrary:
    """What :func:`export_library` wrote: the directory, the prefix, the files (names in the
    directory) and the sizes; ``n_samples`` recorded states, ``n_saturated`` of them saturated,
    ``python_fallbacks`` of them computed by the Python toolkit's readable composition (its
    fused call did not accept them)."""

    directory: Path
    prefix: str
    law: str
    scenario: str
    saturation: str
    files: tuple[str, ...]
    nq: int
    nv: int
    n_u: int
    n_p: int
    n_samples: int
    n_saturated: int
    python_fallbacks: int


@dataclass(frozen=True)
class Verification:
    """The test program's findings (:func:`verify_library`): the largest relative errors of u
    and tau over the recorded states, the step's timing [us], each bad input's status and
    whether it passed, the flags it was built with, and its whole output."""

    max_rel_u: float
    max_rel_tau: float
    samples: int
    saturated: int
    timing_us: dict[str, float]
    bad_input: dict[str, tuple[int, bool]]
    passed: bool
    flags: str
    output: str = field(repr=False)

    def timing_table(self) -> str:
        """The timing as a Markdown table (with the flags and the machine)."""
        t = self.timing_us
        return (
            f'Measured by `make check` (OPT="{self.flags}", {os.cpu_count()} cores, '
            f"{_cpu_name()}), {int(t['calls'])} calls over the {self.samples} recorded states:\n\n"
            "| median (us) | p99 (us) | p99.9 (us) | max (us) | min (us) |\n"
            "|---|---|---|---|---|\n"
            f"| {t['median']:.2f} | {t['p99']:.2f} | {t['p99.9']:.2f} | {t['max']:.1f} "
            f"| {t['min']:.2f} |\n"
        )


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


# --------------------------------------------------------------------------- the study
def load_setup(path: str | Path) -> StudySetup:
    """The :class:`~eelume.study.setup.StudySetup` of a scenario file: that of its study, by
    the file's ``kind`` (:func:`eelume.study.registry.load_study`)."""
    from eelume.study.registry import load_study

    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"eelume export: no scenario file {str(path)!r}")
    return load_study(path).setup


def export_library(
    source: str | Path,
    law: str,
    out: str | Path,
    *,
    prefix: str | None = None,
    samples: int = MIN_SAMPLES,
) -> ExportedLibrary:
    """Export the control sample of scenario file ``source`` under ``law`` into directory
    ``out`` (module doc); ``prefix``: of every C name (default ``tpic_<law>``); ``samples``:
    recorded control samples (>= :data:`MIN_SAMPLES`)."""
    return export_setup(load_setup(source), law, out, prefix=prefix, samples=samples)


def export_setup(
    setup: StudySetup,
    law: str,
    out: str | Path,
    *,
    prefix: str | None = None,
    samples: int = MIN_SAMPLES,
) -> ExportedLibrary:
    """:func:`export_library` of a built study setup."""
    from eelume.study.runner import simulator

    sc = setup.scenario
    prefix = _checked_options(law, prefix, samples)
    if sc.simulation.continuous:
        raise ScenarioError(
            f"{sc.source}: continuous_control = true evaluates the controller at every RK4 "
            "stage; an exported library runs at a control rate (set it false)"
        )
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ParameterError(f"eelume export: {str(out)!r} exists and is not an empty directory")
    sim = simulator(setup, law)
    allocator = sim.allocator
    if allocator is None:
        raise ScenarioError(f"{sc.source}: the robot has no actuators to allocate to")
    act, layout, parameters = _fused_actuation(sim.controller, allocator)
    functions, sizes = _functions(act, setup, prefix)
    source_c, header_c = _generate(functions, f"{prefix}_casadi")
    states, n_saturated, fallbacks = _record(setup, sim, act, samples)
    # the parameter block: the controller's numbers, then the allocation's
    layout = _joined(layout, allocator.parameter_layout())
    values = np.concatenate([parameters, allocator.parameter_vector()])
    spec = _spec(setup, act, law, prefix, functions, sizes, layout, values, source_c)
    files = {
        f"{prefix}_casadi.c": source_c,
        f"{prefix}_casadi.h": header_c,
        f"{prefix}.h": c_sources.header(spec),
        f"{prefix}.c": c_sources.wrapper(spec),
        f"{prefix}_test.c": c_sources.test_program(spec),
        "Makefile": c_sources.makefile(spec),
        f"{prefix}_states.txt": states,
        "README.md": c_sources.readme(spec, samples, n_saturated),
    }
    _write_directory(out, files)
    return ExportedLibrary(
        directory=out,
        prefix=prefix,
        law=law,
        scenario=sc.name,
        saturation=sc.actuators.saturation,
        files=tuple(files),
        nq=spec.nq,
        nv=spec.nv,
        n_u=spec.n_u,
        n_p=spec.n_p,
        n_samples=samples,
        n_saturated=n_saturated,
        python_fallbacks=fallbacks,
    )


def _checked_options(law: str, prefix: str | None, samples: int) -> str:
    """The library's prefix (default ``tpic_<law>``) after the checks of :func:`export_setup`'s
    options: ParameterError for an unknown law, a prefix that is not a lower-case C identifier
    of at most 41 characters, or fewer than :data:`MIN_SAMPLES` samples."""
    if law not in LAWS:
        raise ParameterError(f"eelume export: law must be one of {sorted(LAWS)}, got {law!r}")
    prefix = prefix if prefix is not None else f"tpic_{law}"
    if not isinstance(prefix, str) or _PREFIX.fullmatch(prefix) is None:
        raise ParameterError(
            f"eelume export: prefix must be a lower-case C identifier of at most 41 characters "
            f"(letters, digits, underscores, starting with a letter), got {prefix!r}"
        )
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < MIN_SAMPLES:
        raise ParameterError(
            f"eelume export: samples must be an integer >= {MIN_SAMPLES}, got {samples!r}"
        )
    return prefix


def _fused_actuation(
    controller: Any, allocator: Allocator
) -> tuple[Actuation, ParameterLayout, np.ndarray]:
    """The fused control sample of the study's simulator (controller + allocation as one
    function), the layout of the controller's numbers and their vector p; CodegenError when the
    controller is not a :class:`TaskPriorityController`, the sample cannot be fused, or the
    step's parameter layout is missing or does not match its parameter vector."""
    if not isinstance(controller, TaskPriorityController):
        raise CodegenError(f"eelume export: the study's controller is {controller!r}")
    act = Actuation(controller, allocator, fused=None)
    if not act.fused:
        raise CodegenError(
            f"eelume export: the control sample cannot be one function: {act.reason}"
        )
    fusion = act.controller.fusion()
    layout = fusion.parameter_layout
    if layout is None or fusion.parameters is None:  # a fused controller has both
        raise CodegenError("eelume export: the controller's step has no parameter layout")
    if layout.size != fusion.parameters.size:
        raise CodegenError(
            f"eelume export: the step's parameter layout has {layout.size} entries, its "
            f"parameter vector {fusion.parameters.size}"
        )
    return act, layout, fusion.parameters


# --------------------------------------------------------------------------- the functions
def _joined(first: ParameterLayout, second: ParameterLayout) -> ParameterLayout:
    """The layout of the vector [p_first; p_second] (``second``'s blocks after ``first``'s)."""
    n = first.size
    moved = tuple(dataclasses.replace(b, offset=b.offset + n) for b in second.blocks)
    return ParameterLayout(first.owner, first.blocks + moved)


def _renamed(f: ca.Function, name: str) -> ca.Function:
    args = [f.mx_in(i) for i in range(f.n_in())]
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def _functions(
    act: Actuation, setup: StudySetup, prefix: str
) -> tuple[list[ca.Function], dict[str, tuple[int, int, int, int]]]:
    """The CasADi functions of the export and their work sizes (sz_arg, sz_res, sz_iw, sz_w)."""
    f = act.symbolic
    nq, nv = act.nq, act.nv
    q, v, t = ca.SX.sym("q", nq), ca.SX.sym("v", nv), ca.SX.sym("t")
    n_ctl = f.size1_in(4)
    # p = [the controller's numbers; the allocation's (W^-1/2, the finite limits)]
    p = ca.SX.sym("p", n_ctl + f.size1_in(5))
    p_ctl, p_alloc = p[:n_ctl], p[n_ctl:]
    # B(q) of the plant (depends on the kinematics only: the thrusters' LOCAL Jacobians)
    (B_T,) = setup.plant.symbolic().functions()["actuator_matrix"].call([q])
    outs = f.call([q, v, t, B_T, p_ctl, p_alloc])
    (checks,) = act.checks.call([q, v, t, B_T, p_ctl, p_alloc])
    results = [outs[0], outs[1], checks, ca.densify(B_T), *outs[2:]]
    names = ["flags", "out", "checks", "B_T", *(["factor"] if len(outs) > 2 else [])]
    sample = ca.Function(
        f"{prefix}_sample", [q, v, t, p], ca.cse(results), ["q", "v", "t", "p"], names
    )
    functions = [sample]
    if act.priority_step is not None:
        functions.append(_renamed(act.priority_step, f"{prefix}_priority"))
    sizes = {
        fn.name(): (int(fn.sz_arg()), int(fn.sz_res()), int(fn.sz_iw()), int(fn.sz_w()))
        for fn in functions
    }
    return functions, sizes


def _generate(functions: list[ca.Function], name: str) -> tuple[str, str]:
    """(C source, header) of CasADi's code generation of ``functions`` into ``name``.c."""
    options: dict[str, Any] = {
        "with_header": True,
        "casadi_int": "long long int",
        "casadi_real": "double",
    }
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", options)
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{name}.c").read_text(), (Path(tmp) / f"{name}.h").read_text()


def _spec(
    setup: StudySetup,
    act: Actuation,
    law: str,
    prefix: str,
    functions: list[ca.Function],
    sizes: dict[str, tuple[int, int, int, int]],
    layout: Any,
    values: np.ndarray,
    source_c: str,
) -> LibrarySpec:
    sc = setup.scenario
    ctl, alloc = act.controller, act.allocator
    digest = hashlib.sha256(
        "\0".join([repr((layout.key(), layout.names)), source_c]).encode()
    ).hexdigest()[:16]
    o = act.block_layout["diagnostics"].start
    fusion = ctl.fusion()
    if fusion.parameters is None:  # checked by the caller's build: a fused step has them
        raise CodegenError(f"{ctl.law_name}: the controller's step has no parameter vector")
    diagnostics = tuple(
        (key, o + a, o + b) for key, a, b, _ in fusion.layout if not key.startswith("V_")
    )
    sample = functions[0]
    n_factor = int(sample.nnz_out(4)) if sample.n_out() > 4 else 0
    n_packed = int(functions[1].nnz_out(0)) if len(functions) > 1 else 0
    plant = setup.plant
    return LibrarySpec(
        prefix=prefix,
        scenario=sc.name,
        source=Path(sc.source).name,
        law=law,
        robot=plant.name,
        saturation=alloc.saturation,
        nq=act.nq,
        nv=act.nv,
        n_u=act.n_u,
        n_levels=act.n_levels,
        task_names=tuple(ctl.names),
        task_dims=tuple(int(m) for m in ctl.dims),
        actuator_names=tuple(plant.actuator_names),
        limits=tuple(float(x) for x in alloc.limits),
        limit_names=alloc.finite_limit_names,
        allocation_offset=int(fusion.parameters.size),
        layout=layout,
        values=tuple(float(x) for x in values),
        params_hash=digest,
        n_block=int(sample.nnz_out(1)),
        block=tuple((name, s.start, s.stop) for name, s in act.block_layout.items()),
        diagnostics=diagnostics,
        checks=act.check_names,
        unit_norm=tuple(ctl.stack.unit_norm_blocks),
        unit_norm_tol=float(ctl.stack.unit_norm_tol),
        n_factor=n_factor,
        n_packed=n_packed,
        work=sizes,
        control_period=float(sc.simulation.control_period),
    )


# --------------------------------------------------------------------------- the recording
def _record(setup: StudySetup, sim: Any, act: Actuation, samples: int) -> tuple[str, int, int]:
    """The states file: ``samples`` logged states of a study run from the scenario's initial
    state, with the Python toolkit's u (``Actuation.command``) and tau at each; returns (text,
    saturated samples, samples the fused Python call handed to the readable composition)."""
    sc = setup.scenario
    period = (
        float(sc.simulation.log_period) if sc.simulation.log_period else float(sc.simulation.dt)
    )
    duration = (samples - 1) * period  # t_0 .. t_N: N + 1 logged states
    result = sim.run(setup.q0, setup.v0, duration, progress=False, label="export")
    if len(result) < samples:
        raise ScenarioError(
            f"{sc.source}: the run logged {len(result)} states, {samples} are needed"
        )
    plant = setup.plant
    fallbacks0 = act.fallbacks
    rows = [f"{STATES_FORMAT} {samples} {act.nq} {act.nv} {act.n_u}"]
    n_sat = 0
    for k in range(samples):
        t = float(result.t[k])
        q, v = np.array(result.q[k], dtype=float), np.array(result.v[k], dtype=float)
        u = np.array(act.command(t, q, v, plant.actuator_matrix(q)), dtype=float)
        tau = np.array(act.tau, dtype=float)
        saturated = bool(np.any(act.allocation().saturated))
        n_sat += saturated
        numbers = [t, *q, *v, *u, *tau, float(saturated)]
        rows.append(" ".join(repr(float(x)) for x in numbers))
    return "\n".join(rows) + "\n", n_sat, act.fallbacks - fallbacks0


def _write_directory(out: Path, files: dict[str, str]) -> None:
    """Every file written under a temporary name in ``out``, then renamed."""
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)


# --------------------------------------------------------------------------- verification
def verify_library(
    directory: str | Path,
    *,
    optimisation: str = "-O2 -march=native",
    repetitions: int = 20,
    tolerance: float = 1e-12,
    build_dir: str | Path | None = None,
    timeout: float = 1800.0,
) -> Verification:
    """Build an export with ``make`` (``OPT=optimisation``) in a copy of ``directory`` (the
    export is never written over; ``build_dir`` to keep the copy) and run its test program;
    CodegenError if there is no C compiler or make, or the build fails. The result says
    whether the program passed; it is not raised."""
    directory = Path(directory)
    prefix = _export_prefix(directory)
    if find_compiler() is None or shutil.which("make") is None:
        raise CodegenError("verify_library: needs a C compiler ($CC, gcc or cc) and make")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(build_dir) if build_dir is not None else Path(tmp) / "build"
        shutil.copytree(directory, work, dirs_exist_ok=True)
        env = dict(os.environ)
        env.pop("CFLAGS", None)
        cmd = ["make", "-s", f"OPT={optimisation}", f"{prefix}_test"]
        proc = subprocess.run(
            cmd, cwd=work, capture_output=True, text=True, check=False, env=env, timeout=timeout
        )
        if proc.returncode != 0:
            raise CodegenError(
                f"verify_library: {' '.join(cmd)} failed in {work}: {proc.stderr[-2000:]}"
            )
        run = subprocess.run(
            [f"./{prefix}_test", f"{prefix}_states.txt", repr(tolerance), str(repetitions)],
            cwd=work,
            capture_output=True,
            text=True,
            check=False,
            timeout=timeout,
        )
    return _parse(run.stdout + run.stderr, run.returncode, optimisation)


def write_timing(directory: str | Path, report: Verification) -> None:
    """Put ``report``'s timing table into the timing section of an export's README.md (the
    export's own file, replaced atomically)."""
    path = Path(directory) / "README.md"
    text = path.read_text()
    a, b = text.find(TIMING_BEGIN), text.find(TIMING_END)
    if a < 0 or b < a:
        raise ParameterError(f"write_timing: {str(path)!r} has no timing section")
    new = text[: a + len(TIMING_BEGIN)] + "\n" + report.timing_table() + text[b:]
    _write_directory(Path(directory), {"README.md": new})


def _export_prefix(directory: Path) -> str:
    found = sorted(directory.glob("*_states.txt"))
    if len(found) != 1:
        raise ParameterError(
            f"verify_library: {str(directory)!r} is not an export directory "
            f"(expected one *_states.txt, found {len(found)})"
        )
    return found[0].name[: -len("_states.txt")]


def _parse(output: str, returncode: int, flags: str) -> Verification:
    """The ``RESULT`` lines of the test program."""
    fields: dict[str, Any] = {"bad_input": {}}
    for line in output.splitlines():
        words = line.split()
        if not words or words[0] != "RESULT" or len(words) < 2:
            continue
        if words[1] == "samples":
            fields["samples"], fields["saturated"] = int(words[2]), int(words[4])
        elif words[1] == "max_rel_u":
            fields["max_rel_u"], fields["max_rel_tau"] = float(words[2]), float(words[6])
        elif words[1] == "timing_us":
            fields["timing_us"] = {words[k]: float(words[k + 1]) for k in range(2, 13, 2)}
        elif words[1] == "bad_input":
            fields["bad_input"][words[2]] = (int(words[4]), words[5] == "ok")
    missing = [k for k in ("samples", "max_rel_u", "timing_us") if k not in fields]
    if missing:
        raise CodegenError(
            f"verify_library: the test program printed no {missing} (exit {returncode}): "
            f"{output[-2000:]}"
        )
    return Verification(
        max_rel_u=fields["max_rel_u"],
        max_rel_tau=fields["max_rel_tau"],
        samples=fields["samples"],
        saturated=fields["saturated"],
        timing_us=fields["timing_us"],
        bad_input=fields["bad_input"],
        passed=returncode == 0 and "RESULT PASSED" in output,
        flags=flags,
        output=output,
    )
