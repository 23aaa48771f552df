"""The compiled composite terms of long snakes and the Eelume's compiled model code, before/after
in one run: ``python benchmarks/composite_terms.py [--sizes 8 32 64] [--n N] [--json OUT]
[--base BASE [--rounds R]]``.

Measured in one process, for each snake of ``snake_setup(n)`` (the controller model: inertia
scale 1.1, no nonlinear drag) on the compiled backend (``VehicleModel.composite_terms``, the
default build; :class:`eelume.model.composite.MappedCompositeTerms` at these sizes):

* ``terms/<n>``: ``composite_terms(q, v)`` (us, medians of ``--n`` calls on 64 seeded states);
* ``call/<n>``: its generated per-joint call alone (inputs written, outputs in the buffers);
* ``assembly/<n>``: the difference, the O(n^2) NumPy assembly (medians of the two);
* ``instructions/<n>``: ``n_instructions()`` of the generated function and of each SX function
  it calls (the per-joint blocks of the map);
* ``eelume/<function>``: ``n_instructions()`` of the Eelume's compiled model functions
  (``SymbolicDynamics.functions()`` of the plant and of the controller model, the controller
  model's M, C, D_L, g alone, and the paper study's whole compiled controller step, impedance
  law), as recorded in benchmarks/runs/composite-terms-*.json.

The two timed subjects are interleaved in blocks (harness.time_calls). ``--base
BASE``: ``--rounds`` rounds alternating a process on BASE's code (an older commit, e.g. ``git
worktree add ../base <commit>``) and one on this tree's (benchmarks/_alternate.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _alternate import alternate, check_root

SIZES = (8, 32, 64)


def eelume_instructions() -> dict[str, int]:
    """n_instructions of the Eelume's compiled model functions (module doc)."""
    import casadi as ca

    from eelume.model.vehicle import VehicleModel

    plant = VehicleModel.eelume(backend="numpy")
    out: dict[str, int] = {}
    for label, vm in (("plant", plant), ("controller", plant.replace(inertia_scale=1.1))):
        if label == "controller":
            vm = vm.replace(nonlinear_drag=False)
        sd = vm.symbolic()
        for name, f in sd.functions().items():
            if name != "chol_solve":
                out[f"eelume/{label}/{name}"] = int(f.n_instructions())
        t = sd.terms
        mcdg = ca.Function(
            "mcdg", [t.q, t.v, t.p], ca.cse([ca.densify(x) for x in (t.M, t.C, t.D_L, t.g)])
        )
        out[f"eelume/{label}/M_C_DL_g"] = int(mcdg.n_instructions())
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    ctl = build_setup(load_scenario()).controller("impedance", backend="compiled", build="function")
    out["eelume/controller_step/impedance"] = int(ctl._step.symbolic.n_instructions())
    return out


def measure(sizes: tuple[int, ...], n: int) -> dict:
    from harness import _states, snake_setup, time_calls

    from eelume.model.composite import CompiledCompositeTerms

    built: list = []  # the symbolic function of each build (its instructions are counted)
    bind = CompiledCompositeTerms._bind

    def keep(self, f, p):
        built.append(f)
        bind(self, f, p)

    CompiledCompositeTerms._bind = keep
    try:
        out: dict = {"root": check_root(), "load_average": os.getloadavg()[0]}
        out.update(eelume_instructions())
        for size in sizes:
            with tempfile.TemporaryDirectory() as tmp:
                plant, ref, q0 = snake_setup(
                    size, Path(tmp), model_backend="numpy", build="function"
                )
                vc = ref.model.replace(backend="compiled")
                vc.composite_terms(q0, np.zeros(vc.nv))
                ct = vc._composite
                f = built[-1]
                out[f"instructions/{size}"] = {
                    "top": int(f.n_instructions()),
                    **{
                        g.name(): int(g.n_instructions())
                        for g in f.find_functions()
                        if g.is_a("SXFunction") or g.is_a("MXFunction")
                    },
                }
                out[f"method/{size}"] = ct.method
                states = _states(plant.model, q0, 64, 3 + size, 10.0)
                k = len(states)
                call = ct._call

                def terms(i: int, ct=ct, states=states, k=k) -> None:
                    ct.terms(states[i % k][1], states[i % k][2])

                def raw(i: int, call=call, states=states, k=k) -> None:
                    call.args[0][:] = states[i % k][1]
                    call.args[1][:] = states[i % k][2]
                    call()

                times = time_calls({"terms": terms, "call": raw}, n, max(n // 10, 1))
                med = {name: float(np.median(x)) for name, x in times.items()}
                out[f"terms/{size}"] = round(med["terms"], 2)
                out[f"call/{size}"] = round(med["call"], 2)
                out[f"assembly/{size}"] = round(med["terms"] - med["call"], 2)
    finally:
        CompiledCompositeTerms._bind = bind
    out["load_average_end"] = os.getloadavg()[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--n", type=int, default=4000, help="timed calls per subject and size")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--base", type=Path, default=None, help="a tree of an older commit")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    if a.base is None:
        res = measure(tuple(a.sizes), a.n)
        print(json.dumps(res, indent=1))
        if a.json:
            a.json.write_text(json.dumps(res, indent=1) + "\n")
        return
    args = ["--n", str(a.n), "--sizes", *map(str, a.sizes)]
    runs = alternate(Path(__file__).resolve(), a.base, a.rounds, args)
    keys = [k for k in runs["this"][0] if k.split("/")[0] in ("terms", "call", "assembly")]
    summary = {}
    for key in keys:
        b = [r[key] for r in runs["base"]]
        t = [r[key] for r in runs["this"]]
        summary[key] = {
            "base": b,
            "this": t,
            "ratio_of_medians": round(float(np.median(t) / np.median(b)), 3),
        }
        print(f"{key:14s} base {b}  this {t}  ratio {summary[key]['ratio_of_medians']}")
    for key in runs["this"][0]:
        if key.startswith(("instructions/", "eelume/")):
            print(f"{key}: base {runs['base'][0].get(key)}  this {runs['this'][0][key]}")
    if a.json:
        a.json.write_text(json.dumps({"summary": summary, "runs": runs}, indent=1) + "\n")


if __name__ == "__main__":
    main()
