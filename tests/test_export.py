"""``eelume export``: the exported C library reproduces the Python controller and handles bad input.

Each export (the paper's study under its three laws, the BlueVolta intervention, the paper's
scenario with ``saturation="priority"``) is built with ``make`` from its directory alone and its
test program replays >= 1,000 recorded control samples from the scenario's start (the saturated
start included): u and tau equal the Python toolkit's (``Actuation.command``) to 1e-12 relative,
every bad input gives its documented status with finite outputs. The libraries are built at -O0
(the cheapest build: 2.6 s for the paper's step against 6.5 s at -O1; like -O1 and -O2 under
``-std=c99`` it forms no fused multiply-add, so the replay is as exact; the timing of
docs/export.md is measured at -O2); the Python side reuses the compiled libraries of the disk
cache.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.codegen import find_compiler
from eelume.errors import ParameterError, ScenarioError
from eelume.export import MIN_SAMPLES, export_library, verify_library
from eelume.export.c_sources import STATES_FORMAT, STATUS
from eelume.export.library import load_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

SCENARIOS = Path(__file__).resolve().parent.parent / "eelume" / "study" / "scenarios"
CASES = [
    ("paper.toml", "impedance"),
    ("paper.toml", "sliding"),
    ("paper.toml", "sliding_mode"),
    ("bluevolta_intervention.toml", "sliding"),  # saturated in its first milliseconds
    ("paper_actuators_priority.toml", "impedance"),
]
BITS = {name: value for name, value, _ in STATUS}
#: the status each bad input of the test program must give (Assumption 4: with a saturated
#: first sample, SATURATED too)
EXPECTED = {
    "nan_q": BITS["STATE_REJECTED"],
    "nan_v": BITS["STATE_REJECTED"],
    "inf_v": BITS["STATE_REJECTED"],
    "nan_t": BITS["STATE_REJECTED"],
    "non_unit_quaternion": BITS["STATE_REJECTED"],
    "params_version": BITS["PARAMS_REJECTED"],
    "params_size": BITS["PARAMS_REJECTED"],
    "params_hash": BITS["PARAMS_REJECTED"],
    "params_null": BITS["PARAMS_REJECTED"],
    "params_check_nan": BITS["PARAMS_REJECTED"],
    "params_check_allocation": BITS["PARAMS_REJECTED"],
    "params_nan": BITS["NUMERICAL"],
}
OPT = "-O0"

needs_compiler = pytest.mark.skipif(
    shutil.which("make") is None or (shutil.which("cc") is None and shutil.which("gcc") is None),
    reason="needs make and a C compiler",
)


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0][:-5]}-{c[1]}")
def exported(request, tmp_path_factory):
    """(the export, its verification, the build directory) of one case; the paper's impedance
    export runs through the command line."""
    scenario, law = request.param
    out = tmp_path_factory.mktemp("export") / "lib"
    build = tmp_path_factory.mktemp("build")
    source = SCENARIOS / scenario
    if (scenario, law) == CASES[0]:
        assert main(["export", str(source), "--law", law, "--out", str(out)]) == 0
        prefix = f"tpic_{law}"
    else:
        lib = export_library(source, law, out, prefix=f"x_{law}")
        prefix = lib.prefix
    report = verify_library(out, optimisation=OPT, build_dir=build)
    return scenario, law, prefix, out, report, build


@needs_compiler
def test_export_reproduces_python_to_1e12(exported):
    scenario, _, prefix, out, report, _ = exported
    assert report.passed, report.output
    assert report.samples >= MIN_SAMPLES
    assert report.max_rel_u <= 1e-12
    assert report.max_rel_tau <= 1e-12
    assert report.saturated > 0, "the recorded run must include the saturated start"
    t = report.timing_us
    assert 0 < t["median"] <= t["p99"] <= t["p99.9"] <= t["max"]
    # the states file: the run from t = 0 at the scenario's initial state, read independently
    lines = (out / f"{prefix}_states.txt").read_text().splitlines()
    head = lines[0].split()
    assert " ".join(head[:2]) == STATES_FORMAT and int(head[2]) == len(lines) - 1
    nq, nv, n_u = (int(x) for x in head[3:6])
    first = np.array(lines[1].split(), dtype=float)
    setup = load_setup(SCENARIOS / scenario)
    assert first[0] == 0.0
    np.testing.assert_array_equal(first[1 : 1 + nq], setup.q0)
    assert first.size == 1 + nq + nv + n_u + nv + 1


@needs_compiler
def test_export_bad_input_statuses(exported):
    _, _, _, _, report, _ = exported
    for case, status in EXPECTED.items():
        assert report.bad_input[case] == (status, True), case
    status, ok = report.bad_input["assumption4"]
    assert ok and status & BITS["ASSUMPTION4"]
    assert not status & (BITS["STATE_REJECTED"] | BITS["PARAMS_REJECTED"] | BITS["NUMERICAL"])


@needs_compiler
def test_export_test_program_detects_a_difference(exported):
    """The 1e-12 comparison can fail: a recorded u changed by 1e-9 relative is reported."""
    _, _, prefix, out, _, build = exported
    lines = (out / f"{prefix}_states.txt").read_text().splitlines()
    head = lines[0].split()
    nq, nv = int(head[3]), int(head[4])
    row = lines[10].split()
    k = 1 + nq + nv  # u[0] of sample 9
    row[k] = repr(float(row[k]) * (1 + 1e-9) + 1e-9)
    lines[10] = " ".join(row)
    tampered = build / "tampered.txt"
    tampered.write_text("\n".join(lines) + "\n")
    proc = subprocess.run(
        [str(build / f"{prefix}_test"), str(tampered), "1e-12", "1"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert re.search(r"max_rel_u \S+ at 9 ", proc.stdout), proc.stdout


@needs_compiler
@pytest.mark.skipif(shutil.which("objdump") is None, reason="needs objdump")
def test_export_inlines_casadi_helpers(exported, tmp_path):
    """The Makefile's CFLAGS let the compiler inline CasADi's one-line helpers (casadi_sq,
    casadi_fabs) into the -fPIC step, which would otherwise call them, each call spilling the
    live registers (docs/export.md, "Where the time goes"): the export's own helper
    definitions and a caller, compiled with those CFLAGS at -O2, call neither (libm's sin, an
    external function, stays a call: the check sees calls)."""
    _, _, prefix, out, _, _ = exported
    code = (out / f"{prefix}_casadi.c").read_text()
    cflags = re.search(r"^CFLAGS \?= (.*)$", (out / "Makefile").read_text(), re.M)
    assert cflags is not None
    probe = tmp_path / "probe.c"
    probe.write_text(
        code[: code.index("static int casadi_f0(")]
        + "double probe(double x) { return casadi_sq(x) + casadi_fabs(x) + sin(x); }\n"
    )
    flags = cflags.group(1).replace("$(OPT)", "-O2").split()
    compiler = find_compiler()
    assert compiler is not None
    obj = tmp_path / "probe.o"
    subprocess.run([compiler, *flags, "-c", "-o", str(obj), str(probe)], check=True)
    dump = subprocess.run(
        ["objdump", "-dr", str(obj)], capture_output=True, text=True, check=True
    ).stdout
    assert re.search(r"R_\w+\s+sin\b", dump), dump
    assert not re.search(rf"R_\w+\s+{prefix}_casadi_(sq|fabs)\b", dump), dump


@needs_compiler
def _functions(code: str) -> list[tuple[str, str]]:
    """(text, name) of every top-level ``casadi_*`` function definition of generated C, each
    cut at its matching closing brace (a one-line body ends on its own line)."""
    out = []
    for m in re.finditer(r"\n\w[\w\s\*]*?\b(casadi_\w+)\([^)]*\)\s*\{", code):
        depth, k = 1, m.end()
        while depth:
            depth += {"{": 1, "}": -1}.get(code[k], 0)
            k += 1
        out.append((code[m.start() : k], m.group(1)))
    return out


def test_export_sources_are_standalone(exported):
    """No CasADi or Python header, no allocation, no while/goto in the step's code; the loops
    of the generated code are CasADi's helpers, called with literal sizes."""
    _, _, prefix, out, _, _ = exported
    allowed = {"math.h", "stdint.h", "stddef.h", "stdio.h", "stdlib.h", "string.h", "time.h"}
    allowed |= {f"{prefix}.h", f"{prefix}_casadi.h"}
    for name in (f"{prefix}_casadi.c", f"{prefix}.c", f"{prefix}.h", f"{prefix}_test.c"):
        text = (out / name).read_text()
        included = set(re.findall(r'#include\s*[<"]([^>"]+)[>"]', text))
        assert included <= allowed, (name, included - allowed)
    for name in (f"{prefix}_casadi.c", f"{prefix}.c"):
        code = re.sub(r"/\*.*?\*/", "", (out / name).read_text(), flags=re.S)
        for word in ("malloc", "calloc", "realloc", "free", "while", "goto", "alloca"):
            assert re.search(rf"\b{word}\b", code) is None, (name, word)
    # the wrapper's loops run to a size macro, a literal, or the n of a static helper that is
    # called with one
    wrapper = re.sub(r"/\*.*?\*/", "", (out / f"{prefix}.c").read_text(), flags=re.S)
    for bound in re.findall(r"for \(k = 0; k < ([^;]+);", wrapper):
        assert re.fullmatch(r"[A-Z][A-Z0-9_]*|\d+|n", bound), bound
    for helper in ("copy", "finite", "unit_norm"):
        for call in re.findall(rf"\b{helper}\(([^;{{]*?)\)[;)\s]", wrapper):
            if call.startswith(("const", "double")):
                continue  # the definition
            size = call.split(",")[1].strip()
            assert re.fullmatch(r"[A-Z][A-Z0-9_]*|\d+", size), (helper, call)
    generated = (out / f"{prefix}_casadi.c").read_text()
    # every for loop of the generated code is in a helper (casadi_copy, casadi_fill, ...)
    # whose count is an argument; every call of a helper passes a literal count
    bodies = _functions(generated)
    helpers = {name for body, name in bodies if re.search(r"\bfor\s*\(", body)}
    loops = len(re.findall(r"\bfor\s*\(", generated))
    in_helpers = sum(
        len(re.findall(r"\bfor\s*\(", body)) for body, name in bodies if name in helpers
    )
    assert loops == in_helpers
    for helper in helpers:
        for call in re.findall(rf"\b{helper}\(([^;]*)\);", generated):
            args = [a.strip() for a in call.split(",")]
            assert any(re.fullmatch(r"\d+", a) for a in args), (helper, call)


RETUNE_C = r"""
#include "@p@.h"
#include <stdio.h>
#include <stdlib.h>
/* argv[1]: the factor of the first argv[2] entries of allocation_limits; then on stdin lines
 * of t, q, v; prints the status and u of each, all digits */
int main(int argc, char** argv) {
    @p@_params params;
    static @p@_work work;
    double t, q[@P@_NQ], v[@P@_NV], u[@P@_NU];
    int k, status;
    if (argc < 3) return 2;
    @p@_params_init(&params);
    for (k = 0; k < atoi(argv[2]); ++k) params.values.f.allocation_limits[k] *= atof(argv[1]);
    if (@p@_params_check(&params) != @P@_OK) return 3;
    while (scanf("%lf", &t) == 1) {
        for (k = 0; k < @P@_NQ; ++k) if (scanf("%lf", &q[k]) != 1) return 4;
        for (k = 0; k < @P@_NV; ++k) if (scanf("%lf", &v[k]) != 1) return 4;
        status = @p@_step(&params, &work, t, q, v, u, NULL);
        printf("%d", status);
        for (k = 0; k < @P@_NU; ++k) printf(" %.17g", u[k]);
        printf("\n");
    }
    return 0;
}
"""


@needs_compiler
def test_retuned_thrust_limit_in_the_parameter_block(exported):
    """The thrust limits are fields of the exported parameter block: the library with them
    lowered (``params.values.f.allocation_limits``, no new export) gives the u of the Python
    toolkit's Actuation with an allocator of those limits, to 1e-12 relative, on recorded
    states from the saturated start on; and that u differs from the exported limits' u."""
    from controllers.actuation import Actuation
    from eelume.study.runner import simulator

    scenario, law, prefix, out, _, build = exported
    setup = load_setup(SCENARIOS / scenario)
    sim = simulator(setup, law)
    plant, alloc = setup.plant, sim.allocator
    n_thr = len(plant.thruster_names)
    assert alloc.finite_limit_names[:n_thr] == plant.thruster_names
    lines = (out / f"{prefix}_states.txt").read_text().splitlines()[1:]
    nq, nv, n_u = plant.nq, plant.nv, plant.n_u
    rows = [np.array(line.split(), dtype=float) for line in lines[:400:4]]
    # low enough that some recorded thrust exceeds it, whatever the scenario's own limits
    thrust = max(float(np.abs(r[1 + nq + nv : 1 + nq + nv + n_thr]).max()) for r in rows)
    factor = min(0.55, 0.5 * thrust / float(alloc.limits[:n_thr].max()))
    limits = alloc.limits.copy()
    limits[:n_thr] *= factor
    source = build / "retune.c"
    source.write_text(RETUNE_C.replace("@p@", prefix).replace("@P@", prefix.upper()))
    exe = build / "retune"
    cmd = ["cc", "-std=c99", OPT, f"-I{build}", "-o", str(exe), str(source)]
    subprocess.run([*cmd, str(build / f"lib{prefix}.a"), "-lm"], check=True)
    stdin = "\n".join(" ".join(repr(float(x)) for x in r[: 1 + nq + nv]) for r in rows)
    run = subprocess.run(
        [str(exe), repr(factor), str(n_thr)], input=stdin, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    c_out = [np.array(line.split(), dtype=float) for line in run.stdout.splitlines()]
    assert len(c_out) == len(rows)
    act = Actuation(sim.controller, alloc.replace(limits=limits), fused=True)
    differ = 0
    for r, c in zip(rows, c_out, strict=True):
        t, q, v = float(r[0]), r[1 : 1 + nq], r[1 + nq : 1 + nq + nv]
        u = act.command(t, q, v, plant.actuator_matrix(q))
        assert not int(c[0]) & (BITS["STATE_REJECTED"] | BITS["PARAMS_REJECTED"])
        assert np.abs(c[1:] - u).max() <= 1e-12 * max(float(np.abs(u).max()), 1e-300)
        assert np.all(np.abs(c[1:]) <= limits * (1 + 1e-12))
        u_exported = r[1 + nq + nv : 1 + nq + nv + n_u]
        differ += not np.allclose(c[1:], u_exported, rtol=1e-9, atol=0.0)
    assert differ > 0, "the lowered thrust limit changed no command"


def test_export_refuses_bad_arguments(tmp_path):
    paper = SCENARIOS / "paper.toml"
    with pytest.raises(ParameterError, match="law must be one of"):
        export_library(paper, "pid", tmp_path / "a")
    with pytest.raises(ParameterError, match="samples must be an integer >= 1000"):
        export_library(paper, "impedance", tmp_path / "b", samples=999)
    with pytest.raises(ParameterError, match="prefix must be a lower-case C identifier"):
        export_library(paper, "impedance", tmp_path / "c", prefix="9lives")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(ParameterError, match="not an empty directory"):
        export_library(paper, "impedance", tmp_path / "full")
    with pytest.raises(ScenarioError, match="no scenario file"):
        export_library(tmp_path / "missing.toml", "impedance", tmp_path / "d")
    with pytest.raises(ParameterError, match="not an export directory"):
        verify_library(tmp_path)


def test_step_layout_names_the_parameter_vector():
    """The layout of the exported parameter block: the controller's blocks at their offsets
    hold the scenario's gains, eps and the Assumption-4 thresholds; every block tiles p."""
    setup = load_setup(SCENARIOS / "paper.toml")
    ctl = setup.controller("sliding_mode")
    fusion = ctl.fusion()
    layout, p = fusion.parameter_layout, fusion.parameters
    assert layout is not None and p is not None
    ends = [b.offset + b.size for b in layout.blocks]
    assert [b.offset for b in layout.blocks] == [0, *ends[:-1]] and ends[-1] == p.size
    block = {b.name: p[b.offset : b.offset + b.size] for b in layout.blocks}
    gains = setup.scenario.gains
    for task in setup.scenario.tasks.order:
        # K and D are diagonal: their symbols are the diagonal of the upper triangle
        np.testing.assert_array_equal(block[f"gains.{task}.K"], gains[task].K)
        np.testing.assert_array_equal(block[f"gains.{task}.D"], gains[task].D)
        np.testing.assert_array_equal(block[f"gains.{task}.K_S"], gains[task].K_S)
    assert block["law.eps"][0] == setup.scenario.controller.sign_epsilon
    policy = ctl.policy
    assert block["singularity.sigma_min_squared"][0] == policy.min_singular_value**2
    assert block["singularity.inverse_condition_squared"][0] == policy.max_condition**-2.0
    model = ctl.model.symbolic().params.layout
    assert layout.blocks[: len(model.blocks)] == model.blocks
    np.testing.assert_array_equal(p[: model.size], ctl.model.parameter_vector())


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_docs_cpp_sketch_compiles_and_runs(exported):
    """docs/export.md's C++ control-loop sketch builds against the paper's impedance export
    (C++17) and one sample of it runs (a state at the origin: a status, no crash)."""
    scenario, law, prefix, _, _, build = exported
    if (scenario, law) != CASES[0]:
        pytest.skip("the sketch is written for the paper's impedance export")
    docs = (Path(__file__).resolve().parent.parent / "docs" / "export.md").read_text()
    match = re.search(r"```cpp\n(.*?)```", docs, re.S)
    assert match is not None
    main_cpp = (
        "int main() { TpicController c; double q[TPIC_IMPEDANCE_NQ] = {0}; q[6] = 1.0;\n"
        "  double v[TPIC_IMPEDANCE_NV] = {0}; c.on_state(q, v); c.on_timer(); return 0; }\n"
    )
    source = build / "sketch.cpp"
    source.write_text(match.group(1) + main_cpp)
    cmd = ["g++", "-std=c++17", "-Wall", "-Werror", f"-I{build}", "-o", str(build / "sketch")]
    cmd += [str(source), str(build / f"lib{prefix}.a"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert subprocess.run([str(build / "sketch")], check=False).returncode == 0


def test_write_timing_fills_the_readme_section(tmp_path):
    """`eelume export --verify` puts the measured table between the README's timing markers
    and keeps the rest of the file."""
    from eelume.export import Verification, write_timing
    from eelume.export.c_sources import TIMING_BEGIN, TIMING_END

    (tmp_path / "README.md").write_text(
        f"# x\n\nbefore\n{TIMING_BEGIN}\nold\n{TIMING_END}\nafter\n"
    )
    timing = {"median": 1.5, "p99": 2.0, "p99.9": 3.0, "max": 40.0, "min": 1.25, "calls": 20.0}
    report = Verification(0.0, 0.0, 10, 2, timing, {}, True, "-O2", "")
    write_timing(tmp_path, report)
    text = (tmp_path / "README.md").read_text()
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{TIMING_END}\nafter\n")
    assert "old" not in text and "| 1.50 | 2.00 | 3.00 | 40.0 | 1.25 |" in text
    assert 'OPT="-O2"' in text
    (tmp_path / "README.md").write_text("# no section\n")
    with pytest.raises(ParameterError, match="no timing section"):
        write_timing(tmp_path, report)
