"""us per controller step vs degrees of freedom: this project's fast path, its NumPy reference,
the Pinocchio floor (and PlaCo, where its venv exists), interleaved in one run per size.

    python benchmarks/peers/dof.py --json benchmarks/runs/peers-dof-run1.json   # + dof.png
    python benchmarks/peers/dof.py --plot benchmarks/runs/peers-dof-run1.json   # re-plot only

Snakes: ``eelume.model.snake.eelume_like(n)``, n = 8, 16, 32, 64 joints (nv = n + 6), set up as
``eelume bench`` does (``snake_setup``: tasks end-effector position > orientation > joints, law
sliding, 64 seeded states). Subjects per size (coordinator.py's protocol, one worker per
environment, blocks of 50 calls in turn):

* ``fast``: this project's compiled backend as ``eelume bench`` times the snakes
  (``whole_step=False``: model terms and tasks in one generated C call, the reorganised chain in
  NumPy), command + allocation;
* ``reference``: the NumPy backend (the oracle), command + allocation;
* ``pinocchio_floor``: crba + Coriolis matrix + joint Jacobians and their time variation + the
  end-effector J and Jdot (rigid body, no hydrodynamics, no control);
* ``placo``: PlaCo's DynamicsSolver step (base actuated), if its venv exists (else NOT RUN).

Counts are kept small for the shared 2-core machine (default 500 timed calls per subject and
size after 50 warm-up calls; ``--calls`` to change).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from coordinator import (
    PeerError,
    Subject,
    meta,
    placo_worker,
    project_worker,
    run,
    snake_scene,
    write_json,
)

HERE = Path(__file__).resolve().parent
SIZES = (8, 16, 32, 64)
SERIES = {  # subject -> (label, marker)
    "reference": ("this project, NumPy reference", "s-"),
    "fast": ("this project, fast path (compiled terms + tasks, NumPy chain)", "o-"),
    "placo": ("PlaCo DynamicsSolver (rigid body QP)", "^-"),
    "pinocchio_floor": ("Pinocchio floor (M, C, J, Jdot)", "v-"),
}


def specs(placo_python: Path | None = None):
    project = [
        Subject("fast", "tpic", {"backend": "compiled", "whole_step": False}),
        Subject("reference", "tpic", {"backend": "numpy"}),
        Subject("pinocchio_floor", "floor"),
    ]
    return [project_worker(project), placo_worker([Subject("placo", "placo")], placo_python)]


def measure(
    sizes, calls: int, block: int, warmup: int, placo_python=None, log=print, partial=None
) -> dict:
    """One interleaved run per size; ``partial(result)`` (if given) after each size."""
    rows = []
    not_run: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            scene = snake_scene(n, Path(tmp) / f"snake{n}")
            res = run(specs(placo_python), scene, calls=calls, block=block, warmup=warmup, log=log)
            not_run.update(res["not_run"])
            row = {
                "n_joints": n,
                "dof": n + 6,
                "us": {name: s["us"] for name, s in res["subjects"].items()},
                "build_s": {name: s["build_s"] for name, s in res["subjects"].items()},
                "probe_check": res["probe_check"],
            }
            rows.append(row)
            if partial is not None:
                partial({"rows": rows, "not_run": not_run, "complete": False})
            log(
                f"n = {n} (nv {n + 6}): "
                + ", ".join(f"{k} {v['median']:.0f} us" for k, v in row["us"].items())
            )
    return {"rows": rows, "not_run": not_run, "complete": True}


def slope(dof: np.ndarray, y: np.ndarray, last: int = 3) -> float:
    """Log-log slope of a least-squares fit over the ``last`` largest sizes."""
    if len(dof) < 2:
        return float("nan")
    k = min(last, len(dof))
    return float(np.polyfit(np.log(dof[-k:]), np.log(y[-k:]), 1)[0])


EELUME_POINTS = {  # subject of a coordinator.py run -> (label, marker), drawn at nv = 14
    "tpic_sliding_mode": ("this project on the Eelume, whole step compiled (sliding mode)", "D"),
    "placo": ("PlaCo on the Eelume", "x"),
}


def plot(result: dict, out: Path, eelume: dict | None = None) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = result["rows"]
    dof = np.array([r["dof"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    slopes = {}
    for name, (label, style) in SERIES.items():
        if not all(name in r["us"] for r in rows):
            continue
        med = np.array([r["us"][name]["median"] for r in rows])
        p95 = np.array([r["us"][name]["p95"] for r in rows])
        lo = np.array([r["us"][name]["min"] for r in rows])
        slopes[name] = slope(dof, med)
        (line,) = ax.loglog(
            dof, med, style, label=f"{label}; log-log slope {slopes[name]:.2f} (3 largest)"
        )
        # what the data does: min .. p95 of the timed calls around the median
        ax.fill_between(dof, lo, p95, color=line.get_color(), alpha=0.15, lw=0)
    if eelume is not None:  # the Eelume itself (nv = 14) from a coordinator.py run
        for name, (label, marker) in EELUME_POINTS.items():
            if name in eelume.get("subjects", {}):
                u = eelume["subjects"][name]["us"]
                ax.loglog(
                    [14], [u["median"]], marker, color="k", label=f"{label}: {u['median']:.0f} us"
                )
    ax.set_xlabel("degrees of freedom nv (Eelume-like snake, n joints: nv = n + 6)")
    ax.set_ylabel("us per step (median; band: min .. p95)")
    meta_ = result.get("meta", {})
    ax.set_title(
        f"Step cost vs DoF, one interleaved run per size ({meta_.get('calls', '?')} calls)",
        fontsize=9,
    )
    ax.set_xticks(dof, [f"{int(d)}" for d in dof])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return slopes


def main(argv: list[str] | None = None) -> int:
    from harness import scaling_options  # benchmarks/ (the coordinator puts it on sys.path)

    p = scaling_options(__doc__, figure=HERE / "dof.png", sizes=SIZES, calls=500)
    p.add_argument("--block", type=int, default=50)
    p.add_argument("--placo-python", type=Path)
    p.add_argument(
        "--eelume",
        type=Path,
        metavar="PEERS.json",
        help="add the Eelume points of a coordinator.py run",
    )
    args = p.parse_args(argv)
    if args.plot:
        result = json.loads(args.plot.read_text())
    else:
        info = meta()
        info.update({"calls": args.calls, "block": args.block, "warmup": args.warmup})
        # the sizes done so far, under another name (a long compile may be interrupted)
        partial_path = args.json.with_suffix(".partial.json") if args.json else None

        def partial(res: dict) -> None:
            if partial_path is not None:
                write_json(partial_path, {**res, "meta": info})

        try:
            result = measure(
                args.sizes,
                args.calls,
                args.block,
                args.warmup,
                args.placo_python,
                log=lambda s: print(s, file=sys.stderr, flush=True),
                partial=partial,
            )
        except PeerError as exc:
            print(f"peers dof: error: {exc}", file=sys.stderr)
            return 2
        info["load_average_end"] = list(os.getloadavg())
        result["meta"] = info
    eelume = json.loads(args.eelume.read_text()) if args.eelume else None
    slopes = plot(result, args.out, eelume)
    result["slopes_last3"] = slopes
    for r in result["rows"]:
        print(
            f"n = {r['n_joints']:3d} nv = {r['dof']:3d}: "
            + ", ".join(f"{k} {v['median']:.1f}" for k, v in r["us"].items())
            + " (us, median)"
        )
    print(
        "log-log slopes over the three largest sizes: "
        + ", ".join(f"{k} {v:.2f}" for k, v in slopes.items())
    )
    if result["not_run"]:
        print(
            "NOT RUN: " + "; ".join(f"{k}: {v}" for k, v in result["not_run"].items()),
            file=sys.stderr,
        )
    if args.json and not args.plot:
        write_json(args.json, result)
        args.json.with_suffix(".partial.json").unlink(missing_ok=True)
        print(f"wrote {args.json} and {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
