"""Long snakes: us per controller step vs the number of joints n for the
structured chain on the compiled backend (``backend="compiled", projectors="structured"``,
controllers._compiled_chain: ``compiled_structured``), on the NumPy backend
(``projectors="structured"``, controllers._chain: ``structured``), both with the model's
``composite_terms`` (compiled by default: ``--structured-model``), and the NumPy reference (the
literal chain), interleaved in one run.

    python benchmarks/long_snakes.py --json benchmarks/runs/long-snakes-run5.json  # + .png
    python benchmarks/long_snakes.py --plot benchmarks/runs/long-snakes-run5.json  # re-plot

Scenes: ``harness.snake_setup(n)`` (Eelume-like snake, tasks end-effector
position > orientation > joints, law sliding; the controller model's M, C, D_L, g of the
reference as ``eelume bench`` builds them: compiled, or ``--reference-model numpy``), 64 seeded
states (seed 4, times in [0, 10] s). Per size: the three steps are timed call by call
(``controller.command``, no allocation) in blocks of 50, after a warm-up; the structured steps
are split into their model terms (``composite_terms``), the tasks (``stack.evaluate``) and the
rest (chain, law, checks), the terms and tasks timed alone on the same states. tau of each is
compared with the reference's on every state (``max_rel_diff``). The fitted log-log slope of
the median over all sizes is reported against n (joints) and nv.

BLAS single-threaded (OPENBLAS_NUM_THREADS=1 is set before NumPy is imported).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SIZES = (8, 16, 24, 32, 48, 64)


def slope(x, y) -> float:
    """Least-squares log-log slope of y against x."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def time_interleaved(fns: dict, n: int, warmup: int, block: int = 50) -> dict:
    """Per-call wall time and CPU time of this process [us] of each fn(i), interleaved in
    blocks (as ``harness.time_calls``); CPU time is less sensitive to the other
    processes of a loaded machine (it does not count the time spent waiting for a core)."""
    for fn in fns.values():
        for i in range(warmup):
            fn(i)
    wall = {k: np.empty(n) for k in fns}
    cpu = {k: np.empty(n) for k in fns}
    clock, pclock = time.perf_counter_ns, time.process_time_ns
    for start in range(0, n, block):
        for name, fn in fns.items():
            w, c = wall[name], cpu[name]
            for i in range(start, min(n, start + block)):
                t0, c0 = clock(), pclock()
                fn(i)
                c[i] = pclock() - c0
                w[i] = clock() - t0
    return {k: (wall[k] / 1e3, cpu[k] / 1e3) for k in fns}


def measure_size(
    n: int,
    directory: Path,
    calls: int,
    warmup: int,
    reference_model: str,
    structured_model: str = "compiled",
) -> dict:
    """One size: both steps interleaved, the structured step's phases, tau compared."""
    from harness import _states, snake_setup, stats, time_calls

    t0 = time.perf_counter()
    plant, ref, q0 = snake_setup(n, directory, model_backend=reference_model)
    # the structured step's controller model: its composite terms compiled (one generated
    # function whose code grows like n) or Pinocchio + NumPy
    fast = ref.replace(projectors="structured", model=ref.model.replace(backend=structured_model))
    states = _states(plant.model, q0, 64, 4, 10.0)
    for t, q, v in states[:1]:  # builds the compiled terms (on a cold cache)
        fast.command(t, q, v)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    comp = fast.replace(backend="compiled")  # the structured step compiled (same model)
    build_compiled = time.perf_counter() - t0
    worst = {"structured": 0.0, "compiled_structured": 0.0}
    for t, q, v in states:
        a = ref.command(t, q, v)
        for name, c in (("structured", fast), ("compiled_structured", comp)):
            b = c.command(t, q, v)
            worst[name] = max(worst[name], float(np.abs(a - b).max() / np.abs(a).max()))
    k = len(states)

    def step(c):
        def f(i):
            t, q, v = states[i % k]
            return c.command(t, q, v)

        return f

    subjects = {
        "compiled_structured": step(comp),
        "structured": step(fast),
        "reference": step(ref),
    }
    times = time_interleaved(subjects, calls, warmup)
    res = {
        name: {**stats(w), "min": float(w.min()), "cpu_median": float(np.median(c))}
        for name, (w, c) in times.items()
    }
    vm, stack = fast.model, fast.stack
    phases = time_calls(
        {
            "terms": lambda i: vm.composite_terms(states[i % k][1], states[i % k][2]),
            "tasks": lambda i: stack.evaluate(states[i % k][1], states[i % k][2]),
        },
        max(calls // 4, 50),
        warmup,
    )
    ph = {name: float(np.median(arr)) for name, arr in phases.items()}
    ph["chain_law_checks"] = res["structured"]["median"] - ph["terms"] - ph["tasks"]
    ph_c = {**ph, "chain_law_checks": res["compiled_structured"]["median"] - ph["terms"]}
    ph_c["chain_law_checks"] -= ph["tasks"]
    pre, post = comp._step.symbolic
    ref_us = res["reference"]
    return {
        "n_joints": n,
        "dof": plant.nv,
        "us": res,
        "structured_phases_us": ph,
        "compiled_structured_phases_us": ph_c,
        "ratio": ref_us["median"] / res["compiled_structured"]["median"],
        "ratio_cpu": ref_us["cpu_median"] / res["compiled_structured"]["cpu_median"],
        "ratio_structured": ref_us["median"] / res["structured"]["median"],
        "ratio_structured_cpu": ref_us["cpu_median"] / res["structured"]["cpu_median"],
        "max_rel_diff": max(worst.values()),
        "max_rel_diff_by_subject": worst,
        "fallbacks": fast.fallbacks + comp.fallbacks,
        "setup_s": build,
        "compiled_structured_build_s": build_compiled,
        "compiled_structured_instructions": [pre.n_instructions(), post.n_instructions()],
        "structured_model": structured_model,
    }


def measure(
    sizes,
    calls: int,
    warmup: int,
    reference_model: str,
    log=print,
    structured_model: str = "compiled",
) -> dict:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            row = measure_size(
                n, Path(tmp) / f"snake{n}", calls, warmup, reference_model, structured_model
            )
            rows.append(row)
            us = row["us"]
            log(
                f"n = {n} (nv {row['dof']}): compiled structured "
                f"{us['compiled_structured']['median']:.0f} us, structured "
                f"{us['structured']['median']:.0f} us, reference {us['reference']['median']:.0f} "
                f"us, ratio {row['ratio']:.1f} (CPU time {row['ratio_cpu']:.1f}; NumPy "
                f"structured {row['ratio_structured']:.1f}), max rel diff "
                f"{row['max_rel_diff']:.1e}, phases {row['compiled_structured_phases_us']}"
            )
    n_j = [r["n_joints"] for r in rows]
    nv = [r["dof"] for r in rows]
    fits = {}
    for s in rows[0]["us"]:
        for key in ("median", "cpu_median"):
            y = [r["us"][s][key] for r in rows]
            if len(rows) > 1:
                fits[f"{s}_{key}"] = {"vs_n_joints": slope(n_j, y), "vs_nv": slope(nv, y)}
    return {"rows": rows, "slopes": fits}


def plot(result: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = result["rows"]
    n = np.array([r["n_joints"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    model = rows[0].get("structured_model", "numpy")
    labels = {
        "reference": ("NumPy reference (literal projector chain)", "s-"),
        "structured": (f'numpy, projectors="structured" (composite terms, {model} model)', "o-"),
        "compiled_structured": ('compiled, projectors="structured" (same model)', "^-"),
    }
    for name, (label, style) in labels.items():
        if name not in rows[0]["us"]:  # runs before the compiled structured step
            continue
        med = np.array([r["us"][name]["median"] for r in rows])
        lo = np.array([r["us"][name]["min"] for r in rows])
        p95 = np.array([r["us"][name]["p95"] for r in rows])
        k = slope(n, med) if len(n) > 1 else float("nan")
        (line,) = ax.loglog(n, med, style, label=f"{label}; log-log slope {k:.2f}")
        ax.fill_between(n, lo, p95, color=line.get_color(), alpha=0.15, lw=0)  # min .. p95
        if all("cpu_median" in r["us"][name] for r in rows):
            cpu = np.array([r["us"][name]["cpu_median"] for r in rows])
            ax.loglog(n, cpu, "--", color=line.get_color(), lw=0.9, label=f"{name}, CPU time")
    fastest = "compiled_structured" if "compiled_structured" in rows[0]["us"] else "structured"
    y_last = rows[-1]["us"][fastest]["median"]
    for p, style in ((2, ":"), (3, "--")):
        ax.loglog(n, y_last * (n / n[-1]) ** p, "k" + style, lw=0.8, label=f"O(n^{p})")
    last = rows[-1]
    ax.set_title(
        f"Controller step vs joints (median, band min..p95); n = {int(n[-1])}: "
        f"{fastest.replace('_', ' ')} {last['ratio']:.1f}x the reference "
        f"(CPU {last.get('ratio_cpu', float('nan')):.1f}x)",
        fontsize=7.5,
    )
    ax.set_xlabel("joints n (Eelume-like snake, nv = n + 6)")
    ax.set_ylabel("controller.command, us per step")
    ax.set_xticks(n, [f"{int(x)}" for x in n])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.14), frameon=False)
    fig.tight_layout()
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=130)
    plt.close(fig)
    tmp.replace(out)
    return out


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)  # never a half-written result


def main(argv: list[str] | None = None) -> int:
    from harness import scaling_options

    p = scaling_options(__doc__, figure=HERE / "long_snakes.png", sizes=SIZES, calls=1000)
    p.add_argument(
        "--reference-model",
        choices=("compiled", "numpy"),
        default="compiled",
        help="the controller model's backend for the reference (compiled: as eelume bench; "
        "numpy: Pinocchio + NumPy, nothing to build)",
    )
    p.add_argument(
        "--structured-model",
        choices=("compiled", "numpy"),
        default="compiled",
        help="the controller model's backend for the structured step (compiled: its "
        "composite_terms as one generated function of O(n) code, ~0.5 min to build at n = 64; "
        "numpy: Pinocchio + NumPy)",
    )
    args = p.parse_args(argv)
    if args.plot:
        result = json.loads(args.plot.read_text())
    else:
        import subprocess

        started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
        result = measure(
            args.sizes,
            args.calls,
            args.warmup,
            args.reference_model,
            log=lambda s: print(s, file=sys.stderr),
            structured_model=args.structured_model,
        )
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True
        ).stdout.strip()
        result["meta"] = {
            "started": started,
            "commit": commit,
            "calls": args.calls,
            "warmup": args.warmup,
            "reference_model": args.reference_model,
            "structured_model": args.structured_model,
            "load_average_end": list(os.getloadavg()),
        }
        if args.json:
            write_json(args.json, result)
    print(json.dumps(result.get("slopes", {}), indent=1))
    print(plot(result, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
