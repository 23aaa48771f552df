"""The hand-written C of an exported library: header, wrapper, test program, Makefile, README.

:mod:`eelume.export.library` generates the CasADi part (``<prefix>_casadi.c``: the control sample
and, for ``saturation="priority"``, the saturated step) and calls the functions of this module
with a :class:`LibrarySpec` for the rest. Every text is C99 (or make / Markdown) with the
sizes, offsets and names of the export written in as constants; nothing here allocates memory
inside the step, and the step has no loop whose count depends on data (its loops run over the
``#define`` sizes).

Placeholders: ``@p@`` the prefix (C identifiers), ``@P@`` the same upper-case (macros).
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass

import numpy as np

from eelume.parameters import ParameterLayout

__all__ = [
    "STATES_FORMAT",
    "STATUS",
    "TIMING_BEGIN",
    "TIMING_END",
    "LibrarySpec",
    "c_identifier",
    "header",
    "makefile",
    "readme",
    "test_program",
    "wrapper",
]

#: The markers of the timing section of an export's README.md (:func:`readme`).
TIMING_BEGIN, TIMING_END = "<!-- timing -->", "<!-- /timing -->"

#: The first word of a recorded-states file (``<prefix>_states.txt``) and its version.
STATES_FORMAT = "eelume-tpic-states 1"

#: The status bits of ``<prefix>_step`` (name, value, meaning): 0 is ok; a step may set
#: several (a saturated step where Assumption 4 is flagged returns 3).
STATUS: tuple[tuple[str, int, str], ...] = (
    ("OK", 0, "the command is the controller's, within the limits"),
    (
        "SATURATED",
        1,
        "an actuator was at its limit: u_out is the saturated command of the scenario's mode",
    ),
    (
        "ASSUMPTION4",
        2,
        "the fast Assumption-4 test (Cholesky pivots of Jbar_i Jbar_i^T - sigma_lim^2 I and of "
        "Jbar Jbar^T - (|Jbar|_F / cond_lim)^2 I) did not pass: near a singular configuration; "
        "u_out is still the computed, finite command (the caller's policy decides)",
    ),
    (
        "STATE_REJECTED",
        4,
        "t, q or v not finite, or a quaternion (or (cos, sin) pair) of q off unit norm by "
        "more than the tolerance; u_out and diagnostics are zero, nothing was computed",
    ),
    (
        "PARAMS_REJECTED",
        8,
        "the parameter block is NULL or its version, size or hash is not this library's; "
        "u_out and diagnostics are zero",
    ),
    (
        "NUMERICAL",
        16,
        "a non-finite intermediate or output (e.g. a NaN parameter), a rank-deficient actuator "
        "matrix (Cholesky pivot ratio below 1e-12) or inconsistent levels: the compiled step "
        "cannot decide (the Python toolkit redoes such a step in NumPy); u_out and diagnostics "
        "are zero",
    ),
)


def c_identifier(name: str) -> str:
    """``name`` with every character that is not a letter, digit or underscore replaced by an
    underscore (and a leading digit prefixed): a C identifier."""
    out = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name)
    return f"_{out}" if out[:1].isdigit() else out


@dataclass(frozen=True)
class LibrarySpec:
    """Everything the hand-written C needs to know about one export (sizes, offsets, names).

    ``block``: (name, start, stop) of the parts of the step's output block (tau, u, u_sat,
    tau_applied, saturated, residual, diagnostics, levels); ``diagnostics``: (key, start, stop)
    of the controller's diagnostics inside the block (offsets in the block); ``checks``: the
    names of the step's checks output in order; ``unit_norm``: (start, stop, joint) of q's
    unit-norm blocks; ``work``: (sz_arg, sz_res, sz_iw, sz_w) of each CasADi function;
    ``limits``: the exported limits of every actuator; ``limit_names``: the actuators with a
    finite limit, in the order of the block ``allocation.limits``; ``allocation_offset``: the
    first index of the allocation's numbers (``allocation.w_inv_sqrt``, then
    ``allocation.limits``) in the parameter vector."""

    prefix: str
    scenario: str
    source: str
    law: str
    robot: str
    saturation: str
    nq: int
    nv: int
    n_u: int
    n_levels: int
    task_names: tuple[str, ...]
    task_dims: tuple[int, ...]
    actuator_names: tuple[str, ...]
    limits: tuple[float, ...]
    limit_names: tuple[str, ...]
    allocation_offset: int
    layout: ParameterLayout
    values: tuple[float, ...]
    params_hash: str
    n_block: int
    block: tuple[tuple[str, int, int], ...]
    diagnostics: tuple[tuple[str, int, int], ...]
    checks: tuple[str, ...]
    unit_norm: tuple[tuple[int, int, str], ...]
    unit_norm_tol: float
    n_factor: int
    n_packed: int
    work: dict[str, tuple[int, int, int, int]]
    control_period: float

    @property
    def priority(self) -> bool:
        """Whether the exported saturation mode is "priority" (a second generated step)."""
        return self.saturation == "priority"

    @property
    def n_p(self) -> int:
        """The length of the parameter vector p of the exported step."""
        return self.layout.size

    def offset(self, part: str) -> int:
        """Where the part ``part`` of the step's output block starts."""
        return next(a for name, a, _ in self.block if name == part)


def _sub(text: str, spec: LibrarySpec) -> str:
    return text.replace("@p@", spec.prefix).replace("@P@", spec.prefix.upper())


def _double(x: float) -> str:
    """A C double literal that reads back to exactly ``x`` (17 significant digits)."""
    text = repr(float(x))
    if text in ("inf", "-inf", "nan"):
        raise ValueError(f"no C literal for {x}")
    return text if any(ch in text for ch in ".e") else text + ".0"


def _entries(shape: tuple[int, ...], support: tuple[int, ...]) -> str:
    """Which entries of a block of ``shape`` its symbols are, for the header's comments."""
    if len(shape) < 2:
        if len(support) == int(np.prod(shape, dtype=int)):
            return "all entries"
        return "entries " + ", ".join(str(k) for k in support)
    cols = shape[1]
    return "entries (row,col) " + " ".join(f"({k // cols},{k % cols})" for k in support)


def _field_names(spec: LibrarySpec) -> list[str]:
    names = [c_identifier(b.name) for b in spec.layout.blocks]
    if len(set(names)) != len(names):
        seen: dict[str, int] = {}
        out = []
        for n in names:
            seen[n] = seen.get(n, 0) + 1
            out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
        return out
    return names


def _work_sizes(spec: LibrarySpec) -> tuple[int, int, int, int]:
    sizes = list(spec.work.values())
    return tuple(max(1, *(s[k] for s in sizes)) for k in range(4))  # type: ignore[return-value]


# --------------------------------------------------------------------------- header
def header(spec: LibrarySpec) -> str:
    """``<prefix>.h``: the documented API (sizes, parameter block, workspace, status, step).

    Over 80 lines: the header's text in file order, one template (split, the C file would be
    read in pieces)."""
    P = spec.prefix.upper()
    arg, res, iw, w = _work_sizes(spec)
    fields = _field_names(spec)
    lines = []
    for name, block in zip(fields, spec.layout.blocks, strict=True):
        shape = "x".join(str(s) for s in block.shape) or "scalar"
        sym = ", symmetric (upper triangle)" if block.symmetric else ""
        about = f"{block.name}: {shape}{sym}; {_entries(block.shape, block.support)}"
        if block.name == "allocation.limits":
            about += " [N | N m], of " + ", ".join(spec.limit_names)
        elif block.name == "allocation.w_inv_sqrt":
            about += " (1 / sqrt(weight) of each actuator, in u's order)"
        comment = textwrap.wrap(about, width=90)
        lines.append("    /* " + "\n     * ".join(comment) + " */")
        lines.append(f"    double {name}[{block.size}];")
    field_text = "\n".join(lines)
    statuses = "\n".join(f"#define {P}_{name} {value} /* {text} */" for name, value, text in STATUS)
    blocks = "\n".join(
        f"#define {P}_OUT_{c_identifier(name).upper()} {a} /* .. {b}: {name} */"
        for name, a, b in spec.block
    )
    diag = "\n".join(
        f"#define {P}_DIAG_{c_identifier(key).upper()} {a} /* size {b - a} */"
        for key, a, b in spec.diagnostics
    )
    offsets = "\n".join(
        f"#define {P}_P_{name.upper()} {b.offset} /* {b.name}: {b.size} entries */"
        for name, b in zip(fields, spec.layout.blocks, strict=True)
    )
    tasks = ", ".join(f"{n} ({m})" for n, m in zip(spec.task_names, spec.task_dims, strict=True))
    actuators = ", ".join(
        f"{n} {lim:g}" for n, lim in zip(spec.actuator_names, spec.limits, strict=True)
    )
    text = f"""\
/* @p@.h -- the control sample of the task-priority controller (eelume-tpic export).
 *
 * Scenario {spec.scenario!r} ({spec.source}), robot {spec.robot}, law {spec.law!r},
 * saturation {spec.saturation!r}. Tasks in priority order (dimension): {tasks}.
 * Actuators (exported limit, N | N m): {actuators}.
 *
 * One call of @p@_step is one control sample: the state checks, the controller step
 * (19)-(20) of the paper for this law with its traced references x_d(t), the allocation
 * u = B(q)^+ tau and the saturation of the scenario. C99; no allocation, no global state,
 * re-entrant (one workspace per thread). See README.md beside this file.
 *
 * Conventions (docs/model.md): q = Pinocchio's configuration ({spec.nq}): base position in the
 * world frame (z up) [m], base quaternion (x, y, z, w) (scalar last), joint angles [rad]
 * (a continuous joint as (cos, sin)); v = zeta ({spec.nv}): base twist in the BASE frame
 * (body-fixed: linear [m/s] then angular [rad/s]), joint rates [rad/s]; u = [thrusts (N);
 * joint torques (N m)]; tau = B(q) u [N | N m].
 */
#ifndef {P}_H
#define {P}_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

/* ---- sizes */
#define {P}_NQ {spec.nq} /* configuration q */
#define {P}_NV {spec.nv} /* velocity v = zeta, and tau */
#define {P}_NU {spec.n_u} /* actuator commands u */
#define {P}_NP {spec.n_p} /* numbers in the parameter block */
#define {P}_NLEVELS {spec.n_levels} /* [tau_g, tau_level_1 .. r] */
#define {P}_NOUT {spec.n_block} /* diagnostics_out (may be NULL) */
#define {P}_CONTROL_PERIOD {_double(spec.control_period)} /* s, of the scenario */

/* ---- status bits returned by @p@_step (0 = ok; several may be set) */
{statuses}
#define {P}_UNUSABLE ({P}_STATE_REJECTED | {P}_PARAMS_REJECTED | {P}_NUMERICAL)

/* ---- the parameter block: the numbers of the compiled step (gains, eps, Assumption-4
 * thresholds, the controller model's masses, inertias, added mass, damping), the parameter
 * vector p of the toolkit ("Numbers are data", eelume.parameters) with its layout names, then
 * the allocation's (from {P}_P_ALLOCATION_W_INV_SQRT): the weights' W^-1/2 and the finite
 * actuator limits [N | N m] (allocation_limits: retune a thrust limit there, no new export).
 * A matrix block holds its nonzero entries only (the zeros are structural: setting one nonzero
 * needs a new export); a symmetric one its upper triangle. Which actuators have a finite limit
 * is structural. A limit or weight must stay > 0 (@p@_params_check tests it). */
#define {P}_PARAMS_VERSION 1u
#define {P}_PARAMS_HASH 0x{spec.params_hash}ull /* layout and generated code */
{offsets}

typedef struct {{
{field_text}
}} @p@_param_fields;

typedef struct {{
    uint32_t version; /* {P}_PARAMS_VERSION */
    uint32_t size;    /* {P}_NP */
    uint64_t hash;    /* {P}_PARAMS_HASH */
    union {{
        @p@_param_fields f; /* by name */
        double p[{P}_NP];   /* as the vector p */
    }} values;
}} @p@_params;

/* one entry of @p@_param_table: a block of the parameter vector */
typedef struct {{
    const char* name;  /* the toolkit's layout name, e.g. "gains.ee_position.K" */
    int offset;        /* first index in values.p */
    int size;          /* entries in values.p */
    int rows, cols;    /* the number's shape (scalar: 1 x 1) */
    int symmetric;     /* 1: the entries are the upper triangle of a symmetric matrix */
}} @p@_param_info;

extern const @p@_param_info @p@_param_table[];
extern const int @p@_param_count;

/* the exported numbers (the scenario's) with the version, size and hash fields */
void @p@_params_init(@p@_params* params);
/* {P}_OK, or {P}_PARAMS_REJECTED for a wrong version, size, hash, a non-finite number or an
 * allocation number (weight's W^-1/2, limit) that is not positive */
int @p@_params_check(const @p@_params* params);

/* ---- the workspace: owned by the caller (static, stack or heap), one per thread; the step
 * keeps nothing in it between calls */
typedef struct {{
    const double* arg[{arg}];
    double* res[{res}];
    long long iw[{iw}];
    double w[{w}];
    double flags[2];
    double out[{P}_NOUT];
    double checks[{len(spec.checks)}];
    double B_T[{P}_NU * {P}_NV];
    double factor[{max(1, spec.n_factor)}];
    double packed[{max(1, spec.n_packed)}];
}} @p@_work;

/* ---- the step
 * t: time since the start of the references [s]; q ({P}_NQ), v ({P}_NV): the measured state;
 * u_out ({P}_NU): the command to send [N | N m]; diagnostics_out ({P}_NOUT, or NULL): the
 * offsets below. Returns the status bits above; with any of {P}_UNUSABLE set, u_out is zero. */
int @p@_step(const @p@_params* params, @p@_work* work, double t, const double* q,
    const double* v, double* u_out, double* diagnostics_out);

/* ---- diagnostics_out: parts of the output block */
{blocks}
/* ---- diagnostics_out: the controller's diagnostics (offsets in diagnostics_out) */
{diag}

#ifdef __cplusplus
}}
#endif

#endif /* {P}_H */
"""
    return _sub(text, spec)


# --------------------------------------------------------------------------- wrapper
def wrapper(spec: LibrarySpec) -> str:
    """``<prefix>.c``: the parameter table and defaults, the checks and the step.

    Over 80 lines: the C file's text in file order, one template (split, the C file would be
    read in pieces)."""
    fields = _field_names(spec)
    table = []
    for name, b in zip(fields, spec.layout.blocks, strict=True):
        rows = b.shape[0] if len(b.shape) >= 1 else 1
        cols = b.shape[1] if len(b.shape) == 2 else 1
        table.append(
            f'    {{"{b.name}", {b.offset}, {b.size}, {rows}, {cols}, {int(b.symmetric)}}}, '
            f"/* {name} */"
        )
    values = textwrap.fill(
        ", ".join(_double(x) for x in spec.values),
        width=96,
        initial_indent="    ",
        subsequent_indent="    ",
    )
    norms = "\n".join(
        f"    if (!unit_norm(q + {lo}, {hi - lo})) return 0; /* {joint} */"
        for lo, hi, joint in spec.unit_norm
    )
    checks = {name: k for k, name in enumerate(spec.checks)}
    P = spec.prefix.upper()
    o_usat, o_app = spec.offset("u_sat"), spec.offset("tau_applied")
    o_sat, o_lev = spec.offset("saturated"), spec.offset("levels")
    if spec.priority:
        priority = f"""\
    if (saturated) {{ /* the priority-preserving saturation of the allocator */
        /* the whole arg / res arrays: the generated code uses them beyond its inputs */
        arg[0] = work->B_T;
        arg[1] = work->out + {o_lev}; /* [tau_g, tau_level_1 .. r] */
        arg[2] = work->factor;
        arg[3] = params->values.p + {spec.allocation_offset}; /* the allocation's numbers */
        res[0] = work->packed;
        if (@p@_priority(arg, res, work->iw, work->w, 0) != 0
            || work->packed[{spec.n_packed - 1}] != 1.0) {{ /* u_sat not finite */
            return unusable(u_out, diagnostics_out, {P}_NUMERICAL);
        }}
        copy(work->packed, {spec.n_u}, work->out + {o_usat}); /* u_sat */
        copy(work->packed + {spec.n_u}, {spec.nv}, work->out + {o_app}); /* B u_sat */
    }}
"""
    else:
        priority = ""
    res_factor = "    res[4] = work->factor;\n" if spec.priority else ""
    text = f"""\
/* @p@.c -- the hand-written part of the exported control sample (eelume-tpic export): the
 * parameter block, the state checks and the step around the generated @p@_casadi.c. */
#include "@p@.h"
#include "@p@_casadi.h"

#include <math.h>
#include <stddef.h>

typedef char @p@_params_are_packed[(sizeof(@p@_param_fields) == {P}_NP * sizeof(double)) ? 1 : -1];

const @p@_param_info @p@_param_table[] = {{
{chr(10).join(table)}
}};
const int @p@_param_count = {len(fields)};

static const double exported_values[{P}_NP] = {{
{values}
}};

void @p@_params_init(@p@_params* params) {{
    int k;
    params->version = {P}_PARAMS_VERSION;
    params->size = {P}_NP;
    params->hash = {P}_PARAMS_HASH;
    for (k = 0; k < {P}_NP; ++k) params->values.p[k] = exported_values[k];
}}

static int header_ok(const @p@_params* params) {{
    return params != NULL && params->version == {P}_PARAMS_VERSION && params->size == {P}_NP
        && params->hash == {P}_PARAMS_HASH;
}}

int @p@_params_check(const @p@_params* params) {{
    int k;
    if (!header_ok(params)) return {P}_PARAMS_REJECTED;
    for (k = 0; k < {P}_NP; ++k) {{
        if (!isfinite(params->values.p[k])) return {P}_PARAMS_REJECTED;
    }}
    for (k = {spec.allocation_offset}; k < {P}_NP; ++k) {{ /* allocation: W^-1/2, limits > 0 */
        if (!(params->values.p[k] > 0.0)) return {P}_PARAMS_REJECTED;
    }}
    return {P}_OK;
}}

static void copy(const double* x, int n, double* y) {{
    int k;
    for (k = 0; k < n; ++k) y[k] = x[k];
}}

static int unusable(double* u_out, double* diagnostics_out, int status) {{
    int k;
    if (u_out != NULL) for (k = 0; k < {P}_NU; ++k) u_out[k] = 0.0;
    if (diagnostics_out != NULL) for (k = 0; k < {P}_NOUT; ++k) diagnostics_out[k] = 0.0;
    return status;
}}

static int finite(const double* x, int n) {{
    int k;
    for (k = 0; k < n; ++k) {{
        if (!isfinite(x[k])) return 0;
    }}
    return 1;
}}

/* |norm - 1| <= {spec.unit_norm_tol!r} (the task stack's unit_norm_tol) */
static int unit_norm(const double* x, int n) {{
    double s = 0.0;
    int k;
    for (k = 0; k < n; ++k) s += x[k] * x[k];
    return fabs(sqrt(s) - 1.0) <= {_double(spec.unit_norm_tol)};
}}

static int state_ok(double t, const double* q, const double* v) {{
    if (!isfinite(t) || !finite(q, {P}_NQ) || !finite(v, {P}_NV)) return 0;
{norms}
    return 1;
}}

int @p@_step(const @p@_params* params, @p@_work* work, double t, const double* q,
    const double* v, double* u_out, double* diagnostics_out) {{
    const double** arg;
    double** res;
    int status = {P}_OK, saturated = 0, k;
    if (!header_ok(params)) return unusable(u_out, diagnostics_out, {P}_PARAMS_REJECTED);
    if (work == NULL || q == NULL || v == NULL || u_out == NULL || !state_ok(t, q, v)) {{
        return unusable(u_out, diagnostics_out, {P}_STATE_REJECTED);
    }}
    arg = work->arg;
    res = work->res;
    arg[0] = q;
    arg[1] = v;
    arg[2] = &t;
    arg[3] = params->values.p;
    res[0] = work->flags;
    res[1] = work->out;
    res[2] = work->checks;
    res[3] = work->B_T;
{res_factor}    if (@p@_sample(arg, res, work->iw, work->w, 0) != 0) {{
        return unusable(u_out, diagnostics_out, {P}_NUMERICAL);
    }}
    if (work->checks[{checks["unit_norm"]}] != 1.0) {{
        return unusable(u_out, diagnostics_out, {P}_STATE_REJECTED);
    }}
    if (work->checks[{checks["finite"]}] != 1.0 || work->checks[{checks["allocation"]}] != 1.0) {{
        return unusable(u_out, diagnostics_out, {P}_NUMERICAL);
    }}
    if (work->checks[{checks["assumption4"]}] != 1.0) status |= {P}_ASSUMPTION4;
    for (k = 0; k < {P}_NU; ++k) saturated |= work->out[{o_sat} + k] > 0.5;
    if (saturated) status |= {P}_SATURATED;
{priority}    copy(work->out + {o_usat}, {P}_NU, u_out);
    if (diagnostics_out != NULL) copy(work->out, {P}_NOUT, diagnostics_out);
    return status;
}}
"""
    return _sub(text, spec)


# --------------------------------------------------------------------------- test program
def test_program(spec: LibrarySpec) -> str:
    """``<prefix>_test.c``: replay of the recorded states (1e-12), timing, bad input.

    Over 80 lines: the test program's text in file order, one template (split, the C file
    would be read in pieces)."""
    P = spec.prefix.upper()
    o_tau = spec.offset("tau")
    a4 = next(b for b in spec.layout.blocks if b.name == "singularity.sigma_min_squared")
    quat = spec.unit_norm[0][0] if spec.unit_norm else -1
    text = f"""\
/* @p@_test.c -- the exported library against the Python controller, timed, and fed bad input.
 *
 *   ./@p@_test @p@_states.txt [tolerance=1e-12] [repetitions=20]
 *
 * 1. every recorded state: u_out and tau (diagnostics) against the Python toolkit's u and tau,
 *    relative max |c - python| / max(max |python|, 1e-300) per sample, and the SATURATED bit;
 * 2. the step timed over the recorded states (repetitions passes, clock_gettime per call):
 *    median, p99, p99.9, max (and min) in microseconds;
 * 3. bad input: NaN in q, v, t, a non-unit quaternion, a parameter block of the wrong
 *    version, size or hash, a NaN parameter, a zero allocation number (limit or weight), an
 *    Assumption-4 violation (sigma_lim above every singular value): the documented status
 *    and finite outputs, never a crash or a NaN.
 * Exit code 0 when all pass. Lines starting with "RESULT" are for tools (tests/test_export.py).
 */
#define _POSIX_C_SOURCE 199309L
#include "@p@.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct {{
    double t, q[{P}_NQ], v[{P}_NV], u[{P}_NU], tau[{P}_NV];
    int saturated;
}} record;

static int failures = 0;

static double now_us(void) {{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e6 * (double)ts.tv_sec + 1e-3 * (double)ts.tv_nsec;
}}

static int cmp(const void* a, const void* b) {{
    double x = *(const double*)a, y = *(const double*)b;
    return (x > y) - (x < y);
}}

static double rel(const double* c, const double* py, int n) {{
    double err = 0.0, scale = 1e-300;
    int k;
    for (k = 0; k < n; ++k) {{
        double d = fabs(c[k] - py[k]);
        if (!(d <= err)) err = d; /* NaN propagates */
        if (fabs(py[k]) > scale) scale = fabs(py[k]);
    }}
    return err / scale;
}}

static int all_finite(const double* x, int n) {{
    int k;
    for (k = 0; k < n; ++k) if (!isfinite(x[k])) return 0;
    return 1;
}}

static int read_doubles(FILE* f, double* x, int n) {{
    int k;
    for (k = 0; k < n; ++k) if (fscanf(f, "%lf", &x[k]) != 1) return 0;
    return 1;
}}

static record* read_states(const char* path, int* n) {{
    FILE* f = fopen(path, "r");
    char magic[64];
    int version, count, nq, nv, nu, k;
    record* r;
    if (f == NULL) {{ perror(path); return NULL; }}
    if (fscanf(f, "%63s %d %d %d %d %d", magic, &version, &count, &nq, &nv, &nu) != 6
        || strcmp(magic, "eelume-tpic-states") != 0 || version != 1 || nq != {P}_NQ
        || nv != {P}_NV || nu != {P}_NU || count < 1) {{
        fprintf(stderr, "%s: not a states file of this library (%s %d, sizes %d %d %d)\\n",
            path, magic, version, nq, nv, nu);
        fclose(f);
        return NULL;
    }}
    r = (record*)malloc(sizeof(record) * (size_t)count);
    for (k = 0; r != NULL && k < count; ++k) {{
        double sat;
        if (fscanf(f, "%lf", &r[k].t) != 1 || !read_doubles(f, r[k].q, {P}_NQ)
            || !read_doubles(f, r[k].v, {P}_NV) || !read_doubles(f, r[k].u, {P}_NU)
            || !read_doubles(f, r[k].tau, {P}_NV) || fscanf(f, "%lf", &sat) != 1) {{
            fprintf(stderr, "%s: sample %d unreadable\\n", path, k);
            free(r);
            r = NULL;
            break;
        }}
        r[k].saturated = sat > 0.5;
    }}
    fclose(f);
    *n = count;
    return r;
}}

static void expect(const char* what, int status, int wanted_bits, int unwanted_bits,
    const double* u, const double* out) {{
    int ok = (status & wanted_bits) == wanted_bits && (status & unwanted_bits) == 0
        && all_finite(u, {P}_NU) && all_finite(out, {P}_NOUT);
    printf("RESULT bad_input %s status %d %s\\n", what, status, ok ? "ok" : "FAILED");
    if (!ok) ++failures;
}}

static void bad_input(const record* r, @p@_work* work) {{
    @p@_params params, bad;
    double q[{P}_NQ], v[{P}_NV], u[{P}_NU];
    static double out[{P}_NOUT];
    int k;
    @p@_params_init(&params);
    memcpy(q, r->q, sizeof q);
    memcpy(v, r->v, sizeof v);
    q[0] = NAN;
    expect("nan_q", @p@_step(&params, work, r->t, q, v, u, out), {P}_STATE_REJECTED, 0, u, out);
    q[0] = r->q[0];
    v[{spec.nv - 1}] = NAN;
    expect("nan_v", @p@_step(&params, work, r->t, q, v, u, out), {P}_STATE_REJECTED, 0, u, out);
    v[{spec.nv - 1}] = INFINITY;
    expect("inf_v", @p@_step(&params, work, r->t, q, v, u, out), {P}_STATE_REJECTED, 0, u, out);
    v[{spec.nv - 1}] = r->v[{spec.nv - 1}];
    expect("nan_t", @p@_step(&params, work, NAN, q, v, u, out), {P}_STATE_REJECTED, 0, u, out);
    if ({quat} >= 0) {{
        for (k = 0; k < 4; ++k) q[{quat} + k] *= 1.01;
        expect("non_unit_quaternion", @p@_step(&params, work, r->t, q, v, u, out),
            {P}_STATE_REJECTED, 0, u, out);
        memcpy(q, r->q, sizeof q);
    }}
    bad = params;
    bad.version += 1;
    expect("params_version", @p@_step(&bad, work, r->t, q, v, u, out), {P}_PARAMS_REJECTED, 0, u,
        out);
    bad = params;
    bad.size -= 1;
    expect("params_size", @p@_step(&bad, work, r->t, q, v, u, out), {P}_PARAMS_REJECTED, 0, u, out);
    bad = params;
    bad.hash ^= 1u;
    expect("params_hash", @p@_step(&bad, work, r->t, q, v, u, out), {P}_PARAMS_REJECTED, 0, u, out);
    expect("params_null", @p@_step(NULL, work, r->t, q, v, u, out), {P}_PARAMS_REJECTED, 0, u, out);
    bad = params;
    bad.values.p[0] = NAN;
    k = @p@_params_check(&bad);
    printf("RESULT bad_input params_check_nan status %d %s\\n", k,
        k == {P}_PARAMS_REJECTED ? "ok" : "FAILED");
    if (k != {P}_PARAMS_REJECTED) ++failures;
    expect("params_nan", @p@_step(&bad, work, r->t, q, v, u, out), {P}_NUMERICAL, 0, u, out);
    bad = params;
    bad.values.p[{P}_NP - 1] = 0.0; /* the last allocation number (a limit or W^-1/2) */
    k = @p@_params_check(&bad);
    printf("RESULT bad_input params_check_allocation status %d %s\\n", k,
        k == {P}_PARAMS_REJECTED ? "ok" : "FAILED");
    if (k != {P}_PARAMS_REJECTED) ++failures;
    /* Assumption 4: sigma_lim above every singular value of Jbar_i (the fast test's threshold
     * sigma_min_squared raised to 1e12) must be flagged; the command stays finite */
    bad = params;
    bad.values.p[{P}_P_{c_identifier(a4.name).upper()}] = 1e12;
    expect("assumption4", @p@_step(&bad, work, r->t, q, v, u, out), {P}_ASSUMPTION4,
        {P}_UNUSABLE, u, out);
}}

int main(int argc, char** argv) {{
    @p@_params params;
    static @p@_work work;
    static double out[{P}_NOUT];
    double u[{P}_NU], tol = argc > 2 ? atof(argv[2]) : 1e-12, worst_u = 0.0, worst_tau = 0.0;
    double *times, total = 0.0;
    int reps = argc > 3 ? atoi(argv[3]) : 20, n = 0, k, rep, worst_u_at = 0, worst_tau_at = 0;
    int n_sat = 0, status_mismatch = 0, unusable = 0, flagged = 0;
    record* r;
    if (argc < 2) {{
        fprintf(stderr, "usage: %s STATES_FILE [tolerance] [repetitions]\\n", argv[0]);
        return 2;
    }}
    r = read_states(argv[1], &n);
    if (r == NULL) return 2;
    @p@_params_init(&params);
    if (@p@_params_check(&params) != {P}_OK) {{
        fprintf(stderr, "the exported parameter block does not pass its own check\\n");
        return 1;
    }}
    for (k = 0; k < n; ++k) {{ /* 1. bit-compatibility */
        int status = @p@_step(&params, &work, r[k].t, r[k].q, r[k].v, u, out);
        double eu = rel(u, r[k].u, {P}_NU), et = rel(out + {o_tau}, r[k].tau, {P}_NV);
        if (status & {P}_UNUSABLE) ++unusable;
        if (status & {P}_ASSUMPTION4) ++flagged;
        if (((status & {P}_SATURATED) != 0) != r[k].saturated) ++status_mismatch;
        n_sat += r[k].saturated;
        if (!(eu <= worst_u)) {{ worst_u = eu; worst_u_at = k; }}
        if (!(et <= worst_tau)) {{ worst_tau = et; worst_tau_at = k; }}
    }}
    printf("RESULT samples %d saturated %d unusable %d assumption4 %d status_mismatch %d\\n",
        n, n_sat, unusable, flagged, status_mismatch);
    printf("RESULT max_rel_u %.3e at %d max_rel_tau %.3e at %d tolerance %.1e\\n", worst_u,
        worst_u_at, worst_tau, worst_tau_at, tol);
    if (!(worst_u <= tol) || !(worst_tau <= tol) || status_mismatch || unusable) ++failures;
    times = (double*)malloc(sizeof(double) * (size_t)n * (size_t)reps); /* 2. timing */
    if (times == NULL) return 2;
    for (rep = 0; rep < reps; ++rep) {{
        for (k = 0; k < n; ++k) {{
            double t0 = now_us();
            @p@_step(&params, &work, r[k].t, r[k].q, r[k].v, u, out);
            times[rep * n + k] = now_us() - t0;
            total += u[0];
        }}
    }}
    qsort(times, (size_t)n * (size_t)reps, sizeof(double), cmp);
    {{
        size_t m = (size_t)n * (size_t)reps;
        printf("RESULT timing_us median %.3f p99 %.3f p99.9 %.3f max %.3f min %.3f calls %lu\\n",
            times[m / 2], times[(size_t)(0.99 * (double)(m - 1))],
            times[(size_t)(0.999 * (double)(m - 1))], times[m - 1], times[0], (unsigned long)m);
    }}
    if (!isfinite(total)) ++failures;
    bad_input(&r[0], &work); /* 3. bad input */
    printf("RESULT %s\\n", failures ? "FAILED" : "PASSED");
    free(times);
    free(r);
    return failures ? 1 : 0;
}}
"""
    return _sub(text, spec)


# --------------------------------------------------------------------------- Makefile
def makefile(spec: LibrarySpec) -> str:
    """``Makefile``: static and shared library and the test program, with the C compiler."""
    text = """\
# The exported control sample: `make` builds lib@p@.a, lib@p@.so and @p@_test with the C
# compiler alone (no Python, no CasADi); `make check` runs the test program on the recorded
# states. OPT: the optimisation flags (default -O2 -march=native; never -ffast-math: the
# checks of the step rely on IEEE NaN and infinity). -fno-semantic-interposition lets the
# compiler inline CasADi's helpers (casadi_sq, casadi_fabs: external functions, which -fPIC
# code otherwise calls, each call spilling the live floating-point registers).
OPT ?= -O2 -march=native
CFLAGS ?= $(OPT) -std=c99 -fPIC -fno-semantic-interposition
WARN ?= -Wall -Wextra
LDLIBS ?= -lm

all: lib@p@.a lib@p@.so @p@_test

@p@_casadi.o: @p@_casadi.c @p@_casadi.h
\t$(CC) $(CFLAGS) -c -o $@ @p@_casadi.c

@p@.o: @p@.c @p@.h @p@_casadi.h
\t$(CC) $(CFLAGS) $(WARN) -c -o $@ @p@.c

lib@p@.a: @p@.o @p@_casadi.o
\t$(AR) rcs $@ @p@.o @p@_casadi.o

lib@p@.so: @p@.o @p@_casadi.o
\t$(CC) $(CFLAGS) -shared -o $@ @p@.o @p@_casadi.o $(LDLIBS)

@p@_test: @p@_test.c @p@.h lib@p@.a
\t$(CC) $(CFLAGS) $(WARN) -o $@ @p@_test.c lib@p@.a $(LDLIBS)

check: @p@_test
\t./@p@_test @p@_states.txt

clean:
\trm -f @p@.o @p@_casadi.o lib@p@.a lib@p@.so @p@_test

.PHONY: all check clean
"""
    return _sub(text, spec)


# --------------------------------------------------------------------------- README
def readme(spec: LibrarySpec, n_samples: int, n_saturated: int, timing: str = "") -> str:
    """``README.md`` of the export directory; ``timing``: a measured table to include.

    Over 80 lines: the README's text in file order, one template."""
    P = spec.prefix.upper()
    status = "\n".join(
        f"| `{P}_{name}` | {value} | {text.replace('|', chr(92) + '|')} |"
        for name, value, text in STATUS
    )
    tasks = "\n".join(
        f"{k + 1}. `{n}` ({m} rows)"
        for k, (n, m) in enumerate(zip(spec.task_names, spec.task_dims, strict=True))
    )
    actuators = ", ".join(
        f"`{n}` {lim:g}" for n, lim in zip(spec.actuator_names, spec.limits, strict=True)
    )
    blocks = "\n".join(
        f"| `{P}_OUT_{c_identifier(name).upper()}` | {a} | {b - a} |" for name, a, b in spec.block
    )
    timing = timing or (
        "Not measured at export: run `make check` (it prints the median, p99, p99.9 and max "
        "of the step in microseconds over the recorded states), or export with `--verify`."
    )
    text = f"""\
# `@p@`: the task-priority controller of `{spec.scenario}` as a C library

Exported by `eelume export` from `{spec.source}` (robot `{spec.robot}`, law `{spec.law}`,
saturation `{spec.saturation}`). One call of `@p@_step` is one control sample of the
simulation: the state checks, the controller step (19)-(20) of the paper with its traced
references, the allocation u = B(q)^+ tau and the saturation. The C is generated by CasADi
(`@p@_casadi.c`: standalone, no CasADi headers or runtime) plus the hand-written wrapper
`@p@.c` / `@p@.h`. Build with the C compiler alone:

```
make            # lib@p@.a, lib@p@.so, @p@_test (OPT="-O2 -march=native" by default)
make check      # replays @p@_states.txt: u and tau against the Python controller (1e-12)
```

## Inputs and outputs

```c
@p@_params params;          /* the numbers (gains, model), versioned */
static @p@_work work;       /* caller-owned workspace: no allocation inside the step */
@p@_params_init(&params);   /* the exported numbers; change fields by name, e.g.
                                 params.values.f.gains_{c_identifier(spec.task_names[0])}_K[0] */
int status = @p@_step(&params, &work, t, q, v, u, diagnostics_or_NULL);
```

* `t` [s]: time since the start of the references (the scenario's trajectory: tasks
  {", ".join(f"`{n}`" for n in spec.task_names)} in priority order:

{textwrap.indent(tasks, "  ")}

* `q` ({spec.nq}): Pinocchio's configuration (docs/model.md): base position in the world frame
  (z up) [m], base attitude as a unit quaternion stored (x, y, z, w) (scalar last), then the
  joint angles [rad] in model order (a continuous joint as (cos, sin)). A quaternion whose norm
  is off 1 by more than {spec.unit_norm_tol:g} is rejected.
* `v` ({spec.nv}) = the paper's zeta: the base twist in the BASE frame (body-fixed, LOCAL:
  linear [m/s] then angular [rad/s]), then the joint rates [rad/s].
* `u` ({spec.n_u}): the actuator commands to send, thrusters first [N] then joint torques
  [N m]: {actuators} (the exported limits: the parameter block's field
  `allocation_limits`, one entry per actuator with a finite limit, retunes them).
* `diagnostics_out` ({P}_NOUT doubles, may be NULL): the step's output block,

| offset macro | offset | size |
|---|---|---|
{blocks}

  and the controller's diagnostics (`{P}_DIAG_*`: x_d, x~, x~dot, s, F, gamma_d, V per level,
  tau_g, tau_level_i), offsets in the header.

The parameter block holds {spec.n_p} numbers: the toolkit's parameter vector p ("Numbers are
data") with its layout names (`@p@_param_table`: name, offset, size, shape), the fields
`version` = `{P}_PARAMS_VERSION`, `size` = `{P}_NP` and `hash` = `{P}_PARAMS_HASH` (a digest of
the layout and the generated code: a block made for another export is refused). A matrix block
holds its nonzero entries (its zeros are structural; a nonzero there needs a new export), a
symmetric one its upper triangle. `@p@_params_check` also refuses a non-finite number. The
last blocks are the allocation's: `allocation_w_inv_sqrt` ({spec.n_u}: 1 / sqrt(weight) of
each actuator) and `allocation_limits` [N | N m] (the actuators with a finite limit:
{", ".join(f"`{n}`" for n in spec.limit_names)}); `@p@_params_check` refuses one that is not
positive.

## Calling it at the control rate

Call `@p@_step` once per control period ({spec.control_period * 1e3:g} ms in the scenario),
with the latest measured state, and send `u` (zero-order hold until the next sample). The step
keeps no state between calls (the references are functions of t), so a missed sample needs no
recovery. One workspace per thread; the parameter block may be shared read-only.

## Status

`@p@_step` returns status bits (0 = ok; several may be set):

| status | value | meaning |
|---|---|---|
{status}

With any of `{P}_UNUSABLE` (state, parameters, numerical) u_out is zero: hold the previous
command or stop; never send it as a command of the controller.

## Verification and timing

`@p@_states.txt` holds {n_samples} states of a study run of this scenario from its start
({n_saturated} of them saturated) with the Python controller's u and tau; `make check` replays
them (relative error per sample max |c - python| / max |python|, tolerance 1e-12), times the
step over them and feeds it bad input (NaN and infinite states, a non-unit quaternion, a
parameter block of the wrong version, size or hash, a NaN parameter, an Assumption-4
violation): each a status, never a crash or a NaN.

No allocation and no data-dependent loop counts inside the step: the generated code and the
wrapper call no allocator (no malloc, calloc, realloc or free) and have no `while` or `goto`;
their `for` loops run over the sizes of this header (tests/test_export.py greps for these).
The saturated step of "priority" takes branches (which level is scaled), each of fixed length.

{TIMING_BEGIN}
{timing.strip()}
{TIMING_END}
"""
    return _sub(text, spec)
