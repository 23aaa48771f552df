"""Sweep specifications (TOML, format ``eelume-sweep/1``): which scenario, which parameters, how
many samples. :mod:`eelume.study.sweep` runs them.

::

    format = "eelume-sweep/1"
    kind = "sweep"              # the study kind (eelume.study.kinds); eelume sweep needs it
    name = "robustness"         # an identifier: the default output is results/sweeps/<name>
    scenario = "paper"          # the built-in paper scenario, or a path (of kind "paper")
    laws = ["impedance", "sliding", "sliding_mode"]   # optional: default the scenario's laws
    samples = 24                # optional with grids only (default: the grid's size)
    seed = 1                    # of the random distributions
    tolerance_m = 0.01          # success: max end-effector error after the transient below it
    timeseries = [0]            # optional: samples whose full time series are saved
    optimisation = "fast"       # optional: "default" or "fast" (the fused closed loop and the
                                # Theorem 3 check compiled at -O2: runs ~1/4 faster, a first
                                # compile per law ~5x longer; rounding differs from "default")

    [set]                       # scenario keys set in every sample
    "simulation.duration_s" = 20.0

    [parameters."controller_model.inertia_scale"]
    grid = [0.5, 1.0, 2.0]
    [parameters."plant.current_speed_m_s"]
    distribution = "uniform"    # or "normal" (mean, std), "log_uniform" (low, high > 0)
    low = 0.0
    high = 0.3

A parameter (and a ``[set]`` key) is a scenario key written as its dotted path,
``table.key``; ``table.key[i]`` sets entry i of a list, ``table.key[:]`` every entry (e.g.
``gains.ee_position.K_S[:]``). Optional tables (``[plant]``, ``[model_errors]``,
``[disturbance]``, ``[sensing]``) are created when a path names them.

Sampling, deterministic and independent of the order in which samples run: sample i takes grid
point i mod G of the Cartesian product of the grids (G points, the first parameter varying
slowest) and draws every random parameter from ``numpy.random.default_rng([seed, i])``, in the
order the parameters are written. Every sample's scenario is built and validated when the spec
is loaded, so a bad value fails before anything runs, with an error naming the spec's key.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.actuation import FAST_FLAGS
from eelume.errors import ScenarioError
from eelume.study.kinds import check_kind
from eelume.study.scenario import DEFAULT_SCENARIO, LAWS, Scenario, parse_scenario
from eelume.toml_reader import TomlReader

__all__ = ["FORMAT", "OPTIMISATIONS", "Parameter", "SweepSpec", "load_sweep_spec"]

FORMAT = "eelume-sweep/1"
#: The ``optimisation`` key's choices: the compiler flags of the runs' fused closed loop and
#: Theorem 3 check (None: the project's default, -O1; "fast": -O2, controllers.actuation).
OPTIMISATIONS: dict[str, tuple[str, ...] | None] = {"default": None, "fast": FAST_FLAGS}
#: a top-level ``kind = "..."`` line of a scenario file (left out of :attr:`SweepSpec.hash`)
_KIND_LINE = re.compile(r'^kind\s*=\s*"[^"\n]*"[ \t]*\n', re.MULTILINE)
DISTRIBUTIONS: dict[str, tuple[str, str]] = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "log_uniform": ("low", "high"),
}
MAX_SAMPLES = 1_000_000
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]{0,63}")
_PATH = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)+)(?:\[(\d+|:)\])?$")


@dataclass(frozen=True)
class Parameter:
    """One swept scenario key: a grid of values or a random distribution."""

    path: str
    grid: tuple[float, ...] | None = None
    distribution: str | None = None
    arguments: tuple[float, float] = (0.0, 0.0)

    def draw(self, rng: np.random.Generator) -> float:
        """One draw of this parameter's distribution from ``rng``."""
        a, b = self.arguments
        if self.distribution == "uniform":
            return float(rng.uniform(a, b))
        if self.distribution == "normal":
            return float(rng.normal(a, b))
        return float(math.exp(rng.uniform(math.log(a), math.log(b))))  # log_uniform


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep specification (module doc)."""

    source: str
    name: str
    scenario_path: Path
    scenario_text: str
    laws: tuple[str, ...]
    samples: int
    seed: int
    tolerance: float
    timeseries: tuple[int, ...]
    fixed: dict[str, Any]
    parameters: tuple[Parameter, ...]
    base_doc: dict = field(repr=False, compare=False, default_factory=dict)
    optimisation: str = "default"

    @property
    def flags(self) -> tuple[str, ...] | None:
        """The compiler's optimisation flags of the runs' fused loop and Theorem 3 check (None:
        the project's default, :func:`eelume.codegen.default_flags`)."""
        return OPTIMISATIONS[self.optimisation]

    @property
    def hash(self) -> str:
        """SHA-256 of everything that decides the results: the parsed spec and the base
        scenario's text (not the code version) without its ``kind`` line (the study that
        reads the file, not a number of its runs)."""
        payload = {
            "name": self.name,
            "scenario": _KIND_LINE.sub("", self.scenario_text, count=1),
            "laws": self.laws,
            "samples": self.samples,
            "seed": self.seed,
            "tolerance": self.tolerance,
            "fixed": self.fixed,
            "parameters": [p.__dict__ for p in self.parameters],
        }
        if self.optimisation != "default":  # rounding: the default keeps the hashes it had
            payload["optimisation"] = self.optimisation
        text = json.dumps(payload, sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def grid_points(self) -> list[tuple[float, ...]]:
        """The Cartesian product of the grid parameters' values."""
        grids = [p.grid for p in self.parameters if p.grid is not None]
        return list(itertools.product(*grids)) if grids else [()]

    def _grid_point(self, index: int) -> tuple[float, ...]:
        """Entry ``index mod G`` of :attr:`grid_points`, without building the product (the
        first parameter varies slowest)."""
        grids = [p.grid for p in self.parameters if p.grid is not None]
        rest = index % math.prod(len(g) for g in grids)
        point = []
        for g in reversed(grids):
            rest, i = divmod(rest, len(g))
            point.append(g[i])
        return tuple(reversed(point))

    def values(self, index: int) -> dict[str, float]:
        """The parameter values of sample ``index`` (module doc: deterministic)."""
        if not 0 <= index < self.samples:
            raise ScenarioError(f"{self.source}: sample {index} outside [0, {self.samples})")
        point = iter(self._grid_point(index))
        rng = np.random.default_rng([self.seed, index])
        out = {}
        for p in self.parameters:
            out[p.path] = float(next(point)) if p.grid is not None else p.draw(rng)
        return out

    def scenario(self, index: int) -> Scenario:
        """The validated scenario of sample ``index``, restricted to the spec's laws."""
        doc = copy.deepcopy(self.base_doc)
        for path, value in self.fixed.items():
            _assign(doc, path, value, self.source, "set")
        values = self.values(index)
        for path, value in values.items():
            _assign(doc, path, value, self.source, f'parameters."{path}"')
        doc.setdefault("controller", {})["laws"] = list(self.laws)
        label = (
            f"{self.source}: sample {index} ({_describe(values)}) of scenario {self.scenario_path}"
        )
        reader = TomlReader.from_document(doc, self.scenario_path, ScenarioError, label)
        return parse_scenario(reader)


def _describe(values: dict[str, float]) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in values.items()) or "no parameters"


def _assign(doc: dict, path: str, value: Any, source: str, where: str) -> None:
    """Set the scenario key ``path`` (module doc: ``a.b``, ``a.b[i]``, ``a.b[:]``) in ``doc``."""
    match = _PATH.match(path)
    if match is None:
        raise ScenarioError(
            f"{source}: [{where}]: {path!r} is no scenario key path (table.key, table.key[i] or "
            "table.key[:])"
        )
    if isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
        value = int(value)  # a whole number reaches integer keys (e.g. sensing.delay_samples)
    keys, index = match.group(1).split("."), match.group(2)
    tbl = doc
    for k, key in enumerate(keys[:-1]):
        nxt = tbl.setdefault(key, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(
                f"{source}: [{where}]: {'.'.join(keys[: k + 1])!r} is a value, not a table"
            )
        tbl = nxt
    last = keys[-1]
    if index is None:
        tbl[last] = value
        return
    current = tbl.get(last)
    if not isinstance(current, list):
        raise ScenarioError(
            f"{source}: [{where}]: {match.group(1)!r} is not a list in the scenario, so "
            f"{path!r} cannot index it"
        )
    if index == ":":
        tbl[last] = [value] * len(current)
        return
    i = int(index)
    if i >= len(current):
        raise ScenarioError(
            f"{source}: [{where}]: index {i} outside the {len(current)} entries of "
            f"{match.group(1)!r}"
        )
    tbl[last] = [*current[:i], value, *current[i + 1 :]]


def _parameter(r: TomlReader, path: str, tbl: Any) -> Parameter:
    where = f'parameters."{path}"'
    if not isinstance(tbl, dict):
        raise r.fail(f"[{where}] must be a table with 'grid' or 'distribution', got {tbl!r}")
    if "grid" in tbl:
        r.no_unknown(tbl, {"grid"}, where)
        grid = r.get(tbl, "grid", list, f"{where}.grid")
        if not grid:
            raise r.fail(f"key '{where}.grid' is empty: give at least one value")
        values = r.vector(tbl, "grid", len(grid), f"{where}.grid")
        return Parameter(path, grid=tuple(float(x) for x in values))
    if "distribution" not in tbl:
        raise r.fail(
            f"[{where}] needs 'grid' or 'distribution' ({sorted(DISTRIBUTIONS)}); a scenario "
            'key is written quoted, [parameters."table.key"]'
        )
    dist = r.get(tbl, "distribution", str, f"{where}.distribution")
    if dist not in DISTRIBUTIONS:
        raise r.fail(
            f"key '{where}.distribution' must be one of {sorted(DISTRIBUTIONS)}, got {dist!r}"
        )
    names = DISTRIBUTIONS[dist]
    r.no_unknown(tbl, {"distribution", *names}, where)
    a, b = (r.get(tbl, n, float, f"{where}.{n}") for n in names)
    if dist == "normal" and not b > 0:
        raise r.fail(f"key '{where}.std' must be > 0, got {b}")
    if dist != "normal" and not a < b:
        raise r.fail(f"[{where}]: an empty range: low = {a} must be below high = {b}")
    if dist == "log_uniform" and not a > 0:
        raise r.fail(f"key '{where}.low' of a log-uniform distribution must be > 0, got {a}")
    return Parameter(path, distribution=dist, arguments=(a, b))


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec, and build and validate the scenario of every sample (module doc)."""
    r = TomlReader(Path(path), ScenarioError, "sweep spec")
    doc = r.doc
    r.no_unknown(
        doc,
        {
            "format",
            "kind",
            "name",
            "description",
            "scenario",
            "laws",
            "samples",
            "seed",
            "tolerance_m",
            "timeseries",
            "optimisation",
            "set",
            "parameters",
        },
        "top level",
    )
    if r.get(doc, "format", str) != FORMAT:
        raise r.fail(f"key 'format' must be {FORMAT!r}")
    check_kind(r, ("sweep",))
    name = _read_name(r)
    if "description" in doc:
        r.get(doc, "description", str)
    scenario_path = _read_scenario_path(r)
    laws = _read_laws(r)
    seed = r.get(doc, "seed", int) if "seed" in doc else 0
    if isinstance(seed, bool) or seed < 0:
        raise r.fail(f"key 'seed' must be an integer >= 0, got {seed!r}")
    tolerance = (
        r.number(doc, "tolerance_m", "tolerance_m", low=1e-9, high=100.0)
        if "tolerance_m" in doc
        else 0.01
    )
    fixed, parameters = _read_parameters(r)
    samples = _read_samples(r, parameters)
    timeseries = tuple(r.get(doc, "timeseries", list)) if "timeseries" in doc else ()
    bad = [
        i
        for i in timeseries
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < samples
    ]
    if bad:
        raise r.fail(f"key 'timeseries' must list sample indices in [0, {samples}), got {bad}")
    optimisation = r.get(doc, "optimisation", str) if "optimisation" in doc else "default"
    if optimisation not in OPTIMISATIONS:
        raise r.fail(
            f"key 'optimisation' must be one of {list(OPTIMISATIONS)}, got {optimisation!r}"
        )
    base = TomlReader(scenario_path, ScenarioError, "scenario")
    check_kind(base, ("paper",))  # a sweep samples the paper study
    base_laws = laws if laws is not None else parse_scenario(base).controller.laws
    spec = SweepSpec(
        source=str(r.path),
        name=name,
        scenario_path=scenario_path,
        scenario_text=scenario_path.read_text(encoding="utf-8"),
        laws=base_laws,
        samples=samples,
        seed=seed,
        tolerance=tolerance,
        timeseries=timeseries,
        fixed=dict(fixed),
        parameters=parameters,
        base_doc=base.doc,
        optimisation=optimisation,
    )
    for i in range(samples):  # every sample's scenario is valid before anything runs
        spec.scenario(i)
    return spec


def _read_name(r: TomlReader) -> str:
    """The key ``name``: an identifier (it names results/sweeps/<name>)."""
    name = r.get(r.doc, "name", str)
    if not _NAME.fullmatch(name):
        raise r.fail(
            f"key 'name' must be an identifier (letters, digits, '_' and '-', starting with a "
            f"letter or '_', at most 64 characters; it names results/sweeps/<name>), got {name!r}"
        )
    return name


def _read_scenario_path(r: TomlReader) -> Path:
    """The base scenario's file: the key ``scenario``, "paper" (the default) or a path."""
    scenario = r.get(r.doc, "scenario", str) if "scenario" in r.doc else "paper"
    scenario_path = (
        DEFAULT_SCENARIO if scenario == "paper" else r.file_path(r.doc, "scenario", "scenario")
    )
    if not scenario_path.is_file():
        raise r.fail(f"key 'scenario': no scenario file at {scenario_path}")
    return scenario_path


def _read_laws(r: TomlReader) -> tuple[str, ...] | None:
    """The key ``laws``: distinct registered laws; None without it (the scenario's laws)."""
    if "laws" not in r.doc:
        return None
    laws = tuple(r.get(r.doc, "laws", list))
    if (
        not laws
        or any(not isinstance(law, str) or law not in LAWS for law in laws)
        or len(set(laws)) != len(laws)
    ):
        raise r.fail(f"key 'laws' must list distinct laws from {list(LAWS)}, got {list(laws)}")
    return laws


def _read_parameters(r: TomlReader) -> tuple[dict[str, Any], tuple[Parameter, ...]]:
    """The tables ``[set]`` and ``[parameters]``: no key in both, at most
    :data:`MAX_SAMPLES` grid points."""
    fixed = r.table(r.doc, "set") if "set" in r.doc else {}
    params_t = r.table(r.doc, "parameters") if "parameters" in r.doc else {}
    parameters = tuple(_parameter(r, p, tbl) for p, tbl in params_t.items())
    for p in parameters:
        if p.path in fixed:
            raise r.fail(f"{p.path!r} is both in [set] and in [parameters]")
    n_grid = _grid_size(parameters)
    if n_grid > MAX_SAMPLES:
        raise r.fail(
            f"the grids of [parameters] have {n_grid} points together, more than {MAX_SAMPLES}"
        )
    return fixed, parameters


def _grid_size(parameters: tuple[Parameter, ...]) -> int:
    """The number of points of the Cartesian product of the grid parameters."""
    return math.prod(len(p.grid) for p in parameters if p.grid is not None)


def _read_samples(r: TomlReader, parameters: tuple[Parameter, ...]) -> int:
    """The key ``samples``: required with a random parameter, else the grid's size by
    default."""
    if "samples" in r.doc:
        samples = r.get(r.doc, "samples", int)
        if isinstance(samples, bool) or not 1 <= samples <= MAX_SAMPLES:
            raise r.fail(f"key 'samples' must be an integer in [1, {MAX_SAMPLES}], got {samples!r}")
        return samples
    if any(p.distribution is not None for p in parameters):
        raise r.fail("key 'samples' is required when a parameter has a random distribution")
    return _grid_size(parameters)
