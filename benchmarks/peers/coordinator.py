"""Peer comparison of the controller step, interleaved in ONE run across virtual environments.

    bash benchmarks/peers/setup_venvs.sh                 # once: PlaCo's own venv
    python benchmarks/peers/coordinator.py --json benchmarks/runs/peers-run1.json

The coordinator (this process, in the project's environment) builds the scene -- the Eelume
URDF, 256 seeded states around the study's start pose (benchmarks/harness.py ``_states``,
seed 0, times in [0, 60] s) and the study's references sampled at those times -- and starts
one worker process per environment (protocol.py): this project's (worker_project.py: this
project's controller step with allocation, as ``eelume bench`` times it, and the Pinocchio
floor) and PlaCo's (worker_placo.py, in the venv of setup_venvs.sh). It then asks the
subjects in turn for blocks of timed calls (default 50 calls per block, the order rotated every
block, >= 2000 calls each), so that all see the same machine load, and reports medians, p95
and the ratio of every median to this project's step.

Before timing, every worker reports a probe of state 0 (end-effector position, rigid-body mass
matrix) and the coordinator checks that all environments loaded the same robot and read the
same state (:func:`check_probes`); a disagreement stops the run.

A peer whose venv is absent is NOT skipped silently: the run says so on stderr, in the table
and in the JSON (``not_run``), and exits with status 3 (``--allow-missing`` makes it 0).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
# benchmarks/: the harness's scenes (``from harness import ...``), which the scenes below use
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))
PEERS_ROOT = Path(
    os.environ.get("EELUME_TPIC_PEERS", Path.home() / ".cache" / "eelume_tpic" / "peers")
)
LAWS = ("impedance", "sliding", "sliding_mode")
BASELINE = "tpic_sliding_mode"  # the ratios' denominator in the table (JSON: every tpic law)


class PeerError(RuntimeError):
    """A worker failed (named, with the tail of its stderr)."""


# ----------------------------------------------------------------------------- workers
@dataclass
class Subject:
    name: str
    kind: str
    options: dict = field(default_factory=dict)


@dataclass
class WorkerSpec:
    """One environment: its python, its worker script and the subjects it serves."""

    name: str
    python: Path
    script: Path
    subjects: list[Subject]
    setup_hint: str = ""


class Worker:
    """A running worker process and its request / reply channel."""

    def __init__(self, spec: WorkerSpec, env: dict[str, str] | None = None) -> None:
        self.spec = spec
        self.log = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(
            [str(spec.python), str(spec.script)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env=env,
            cwd=str(HERE),
        )
        hello = self.request({"op": "hello"})
        self.environment = hello["environment"]

    def request(self, msg: dict) -> dict:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            self.proc.stdin.write(json.dumps(msg) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            raise PeerError(
                f"worker {self.spec.name!r} ({self.spec.python}) died during {msg['op']!r}; "
                f"its stderr ends with:\n{self.stderr_tail()}"
            )
        reply = json.loads(line)
        if not reply.get("ok"):
            raise PeerError(
                f"worker {self.spec.name!r}, {msg['op']} {msg.get('subject', '')}: "
                f"{reply.get('error')}\n{reply.get('traceback', '')}"
            )
        return reply

    def stderr_tail(self, chars: int = 3000) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()[-chars:]

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.request({"op": "quit"})
            except PeerError:
                pass
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()


def worker_env() -> dict[str, str]:
    """One BLAS thread in every worker, as ``eelume bench`` runs (benchmarks/README.md)."""
    return dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def project_worker(subjects: list[Subject], name: str = "project") -> WorkerSpec:
    return WorkerSpec(name, Path(sys.executable), HERE / "worker_project.py", subjects)


def placo_python() -> Path:
    return PEERS_ROOT / "placo" / "bin" / "python"


def placo_worker(subjects: list[Subject], python: Path | None = None) -> WorkerSpec:
    return WorkerSpec(
        "placo",
        python or placo_python(),
        HERE / "worker_placo.py",
        subjects,
        setup_hint="bash benchmarks/peers/setup_venvs.sh placo",
    )


def missing_reason(spec: WorkerSpec) -> str | None:
    """Why this environment cannot run (its python is absent), or None."""
    if not spec.python.exists():
        return (
            f"no virtual environment at {spec.python.parent.parent} (python {spec.python} "
            f"absent); create it with `{spec.setup_hint or 'setup_venvs.sh'}`"
        )
    return None


# ----------------------------------------------------------------------------- scenes
def _state_rows(states) -> list[dict]:
    return [{"t": float(t), "q": q.tolist(), "v": v.tolist()} for t, q, v in states]


def _targets(ctrl, states, R_ref, joint_names) -> dict:
    """The references of the controller's tasks sampled at the states' times (for PlaCo)."""
    refs = dict(zip(ctrl.names, ctrl.references, strict=True))
    gains = {
        name: {"kp": float(np.mean(g.K)), "kd": float(np.mean(g.D))}
        for name, g in zip(ctrl.names, ctrl.law.gains, strict=True)
    }

    def sample(name):
        out = []
        for t, _, _ in states:
            s = refs[name].evaluate(t)
            out.append([np.asarray(a, float).ravel().tolist() for a in (s.x, s.xdot, s.xddot)])
        return out

    return {
        "ee_position": sample("ee_position"),
        "joints": sample("joints"),
        "R_ref": np.asarray(R_ref).tolist(),
        "joint_names": joint_names,
        "gains": gains,
    }


def eelume_scene(count: int = 256) -> dict:
    """The paper study's robot, seeded states around its start pose and its references."""
    from harness import _states

    from eelume.model.robot import EELUME_URDF
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario()
    setup = build_setup(sc)
    m = setup.plant.model
    states = _states(m, setup.q0, count, 0, sc.simulation.duration)
    ctrl = setup.controller("sliding_mode", backend="numpy")
    names = [str(m.names[j]) for j in range(2, m.njoints)]
    return {
        "name": "eelume",
        "urdf": str(EELUME_URDF),
        "states": _state_rows(states),
        "targets": _targets(ctrl, states, setup.R_ref, names),
    }


def snake_scene(n_joints: int, directory: Path, count: int = 64) -> dict:
    """An Eelume-like snake of ``eelume.model.snake.eelume_like(n_joints)`` as ``eelume bench``
    times it (``snake_setup``, states seed 4, times in [0, 10] s)."""
    import pinocchio as pin
    from harness import _states, snake_setup

    directory.mkdir(parents=True, exist_ok=True)
    plant, ctrl, q0 = snake_setup(n_joints, directory)
    m = plant.model
    states = _states(m, q0, count, 4, 10.0)
    data = m.createData()
    pin.framesForwardKinematics(m, data, q0)
    R_ref = data.oMf[m.getFrameId("end_effector")].rotation
    names = [str(m.names[j]) for j in range(2, m.njoints)]
    urdf = directory / f"{m.name}.urdf"
    if not urdf.is_file():
        candidates = sorted(directory.glob("*.urdf"))
        if len(candidates) != 1:
            raise PeerError(f"snake n = {n_joints}: cannot find its URDF in {directory}")
        urdf = candidates[0]
    return {
        "name": "snake",
        "n_joints": n_joints,
        "directory": str(directory),
        "urdf": str(urdf),
        "states": _state_rows(states),
        "targets": _targets(ctrl, states, R_ref, names),
    }


# ----------------------------------------------------------------------------- the run
def check_probes(probes: dict[str, dict], tol_position: float = 1e-9, tol_mass: float = 1e-9):
    """All subjects saw the same robot and the same state 0: end-effector positions within
    ``tol_position`` m of each other, rigid-body mass matrices (where reported) within
    ``tol_mass`` relative (both are computed by the same algorithms on the same doubles: the
    differences measured are ~1e-15). Returns the maximal differences; raises PeerError."""
    names = list(probes)
    ee = {n: np.asarray(probes[n]["ee_position"]) for n in names}
    ref = ee[names[0]]
    d_ee = max(float(np.abs(ee[n] - ref).max()) for n in names)
    masses = {n: np.asarray(p["mass_matrix"]) for n, p in probes.items() if p.get("mass_matrix")}
    d_m = 0.0
    if masses:
        first = next(iter(masses.values()))
        scale = float(np.abs(first).max())
        d_m = max(float(np.abs(M - first).max()) / scale for M in masses.values())
    if d_ee > tol_position or d_m > tol_mass:
        raise PeerError(
            "the environments do not agree on state 0 (not the same robot or not the same "
            f"state): end-effector positions differ by {d_ee:.3g} m (tolerance {tol_position}), "
            f"mass matrices by {d_m:.3g} relative (tolerance {tol_mass}); probes: "
            + ", ".join(f"{n}: ee {ee[n].round(12).tolist()}" for n in names)
        )
    return {"ee_position_max_abs_diff_m": d_ee, "mass_matrix_max_rel_diff": d_m}


def stats(ns: Sequence[int]) -> dict[str, float]:
    """The harness's statistics [us] of per-call times ``ns`` [ns], and their minimum."""
    from harness import stats as call_stats

    us = np.asarray(ns, dtype=float) / 1e3
    return {**call_stats(us), "min": float(us.min())}


def run(
    specs: Sequence[WorkerSpec],
    scene: dict,
    *,
    calls: int = 2000,
    block: int = 50,
    warmup: int = 200,
    log=lambda s: print(s, file=sys.stderr, flush=True),
) -> dict:
    """Start one worker per available spec, build every subject on ``scene``, check the
    probes, then time ``calls`` calls of every subject interleaved in blocks of ``block``."""
    if calls < 1 or block < 1:
        raise PeerError(f"calls = {calls} and block = {block} must be >= 1")
    not_run: dict[str, str] = {}
    workers: list[Worker] = []
    out: dict[str, Any] = {"subjects": {}, "not_run": not_run, "environments": {}}
    try:
        for spec in specs:
            reason = missing_reason(spec)
            if reason is not None:
                for s in spec.subjects:
                    not_run[s.name] = reason
                log(f"NOT RUN: {', '.join(s.name for s in spec.subjects)}: {reason}")
                continue
            w = Worker(spec, env=worker_env())
            workers.append(w)
            out["environments"][spec.name] = w.environment
        order: list[tuple[Worker, Subject]] = []
        probes = {}
        for w in workers:
            for s in w.spec.subjects:
                t0 = time.perf_counter()
                rep = w.request(
                    {
                        "op": "setup",
                        "subject": s.name,
                        "kind": s.kind,
                        "scene": scene,
                        "options": s.options,
                    }
                )
                build_s = time.perf_counter() - t0
                out["subjects"][s.name] = {
                    "environment": w.spec.name,
                    "kind": s.kind,
                    "options": s.options,
                    "info": rep["info"],
                    "build_s": build_s,
                }
                probes[s.name] = rep["probe"]
                order.append((w, s))
                log(f"  {s.name} ({w.spec.name}): built in {build_s:.1f} s")
        if not order:
            raise PeerError("no subject could run: " + "; ".join(not_run.values()))
        out["probe_check"] = check_probes(probes)
        for w, s in order:
            w.request({"op": "warmup", "subject": s.name, "calls": warmup})
        samples: dict[str, list[int]] = {s.name: [] for _, s in order}
        blocks = out["blocks"] = []  # (subject, first call, began_ns, ended_ns) in run order
        for b, start in enumerate(range(0, calls, block)):
            count = min(block, calls - start)
            shift = b % len(order)  # rotate who goes first: no fixed position in the cycle
            for w, s in order[shift:] + order[:shift]:
                rep = w.request({"op": "time", "subject": s.name, "start": start, "count": count})
                samples[s.name] += rep["ns"]
                blocks.append((s.name, start, rep["began_ns"], rep["ended_ns"]))
        for name, ns in samples.items():
            out["subjects"][name]["us"] = stats(ns)
    finally:
        for w in workers:
            w.close()
    return out


def ratios(result: dict, baselines: Sequence[str]) -> dict[str, dict[str, float]]:
    """median(subject) / median(baseline) for every subject and every present baseline."""
    subj = result["subjects"]
    out = {}
    for base in baselines:
        if base in subj:
            b = subj[base]["us"]["median"]
            out[base] = {name: s["us"]["median"] / b for name, s in subj.items()}
    return out


def markdown(result: dict, baseline: str = BASELINE) -> str:
    subj = result["subjects"]
    base = subj.get(baseline, {}).get("us", {}).get("median")
    lines = [
        f"| subject | environment | what | median (us) | p95 (us) | / {baseline} |",
        "|---|---|---|---:|---:|---:|",
    ]
    for name, s in subj.items():
        u = s["us"]
        r = f"{u['median'] / base:.2f}" if base else "-"
        lines.append(
            f"| {name} | {s['environment']} | {s['info']['what']} | {u['median']:.1f} | "
            f"{u['p95']:.1f} | {r} |"
        )
    for name, reason in result["not_run"].items():
        lines.append(f"| {name} | NOT RUN | {reason} | - | - | - |")
    return "\n".join(lines)


def default_specs(placo_python_path: Path | None = None, quick: bool = False) -> list[WorkerSpec]:
    laws = ("sliding_mode",) if quick else LAWS
    project = [Subject(f"tpic_{law}", "tpic", {"law": law}) for law in laws]
    project += [Subject(f"tpic_{law}_fused", "tpic", {"law": law, "fused": True}) for law in laws]
    project.append(
        Subject(
            "tpic_sliding_mode_command_only", "tpic", {"law": "sliding_mode", "allocate": False}
        )
    )
    project.append(Subject("pinocchio_floor", "floor"))
    placo = [
        Subject("placo", "placo", {"base": "actuated"}),
        Subject("placo_free_base", "placo", {"base": "free"}),
    ]
    return [project_worker(project), placo_worker(placo, placo_python_path)]


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)  # atomic: never a half-written file under the name


def meta() -> dict:
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        cwd=HERE,
        check=False,
    ).stdout.strip()
    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "commit": commit,
        "cpus": os.cpu_count(),
        "load_average_start": list(os.getloadavg()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", type=Path, help="write the results to this JSON file")
    p.add_argument("--calls", type=int, default=2000, help="timed calls per subject")
    p.add_argument("--block", type=int, default=50, help="calls per interleaved block")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--quick", action="store_true", help="300 calls, one law")
    p.add_argument("--placo-python", type=Path, help=f"default {placo_python()}")
    p.add_argument(
        "--allow-missing",
        action="store_true",
        help="exit 0 even if a peer's venv is absent (it is still reported)",
    )
    args = p.parse_args(argv)
    calls = 300 if args.quick else args.calls
    info = meta()
    info.update({"calls": calls, "block": args.block, "warmup": args.warmup})
    print("building the scene (Eelume, study start pose, 256 seeded states)", file=sys.stderr)
    scene = eelume_scene()
    try:
        res = run(
            default_specs(args.placo_python, args.quick),
            scene,
            calls=calls,
            block=args.block,
            warmup=args.warmup,
        )
    except PeerError as exc:
        print(f"peers: error: {exc}", file=sys.stderr)
        return 2
    info["load_average_end"] = list(os.getloadavg())
    res["meta"] = info
    res["ratios"] = ratios(res, [f"tpic_{law}" for law in LAWS])
    res["scene"] = {"name": scene["name"], "urdf": scene["urdf"], "states": len(scene["states"])}
    print(markdown(res))
    print(
        f"\n{info['date_utc']} UTC, load average {info['load_average_start']} -> "
        f"{info['load_average_end']}, {calls} calls per subject in blocks of {args.block}"
    )
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}", file=sys.stderr)
    if res["not_run"]:
        print(
            "peers NOT RUN: " + "; ".join(f"{k}: {v}" for k, v in res["not_run"].items()),
            file=sys.stderr,
        )
        return 0 if args.allow_missing else 3
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
