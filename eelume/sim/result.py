"""Simulation results: the logged time series, saved to and loaded from NPZ files.

Arrays have one row per logged time t_k (k = 0..N): ``q`` (N+1, nq), ``v`` (N+1, nv),
``tau_cmd`` / ``tau_applied`` (N+1, nv) [N, N m], ``u_cmd`` (N+1, n_u) the allocated actuator
commands before saturation and ``u`` after it [N | N m], ``saturated`` (N+1, n_u) bool, and
any controller diagnostics under ``diag/NAME``. ``metadata`` is a JSON-serialisable dict (model,
dt, options, wall time).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import ResultFileError

__all__ = ["SimulationResult"]

_ARRAYS = ("t", "q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")
_FORMAT = "eelume-result/1"


@dataclass
class SimulationResult:
    """Time series of one simulation (see the module doc for shapes and units)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def saturated_fraction(self) -> float:
        """Fraction of logged samples in which at least one actuator saturated."""
        return float(self.saturated.any(axis=1).mean()) if len(self.saturated) else 0.0

    def save(self, path: str | Path) -> Path:
        """Write the result as a compressed NPZ file; returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({f"diag/{k}": v for k, v in self.diagnostics.items()})
        meta = {"format": _FORMAT, **self.metadata}
        arrays["metadata"] = np.array(json.dumps(meta))
        with path.open("wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a file written by :meth:`save`; raises ResultFileError if missing or corrupt."""
        path = Path(path)
        if not path.is_file():
            raise ResultFileError(f"simulation result file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ResultFileError(f"{path}: not a readable result file (NPZ): {exc}") from exc
        missing = [k for k in (*_ARRAYS, "metadata") if k not in data]
        if missing:
            raise ResultFileError(f"{path}: result file lacks the array(s) {missing}")
        try:
            meta = json.loads(str(data.pop("metadata")))
        except json.JSONDecodeError as exc:
            raise ResultFileError(f"{path}: corrupt metadata: {exc}") from exc
        if meta.get("format") != _FORMAT:
            raise ResultFileError(
                f"{path}: metadata format must be {_FORMAT!r}, got {meta.get('format')!r}"
            )
        n = len(data["t"])
        for k in _ARRAYS:
            if len(data[k]) != n:
                raise ResultFileError(f"{path}: array {k!r} has {len(data[k])} rows, t has {n}")
        if n > 1 and not np.all(np.diff(data["t"]) > 0):
            raise ResultFileError(f"{path}: time stamps 't' are not strictly increasing")
        diags = {k[5:]: data.pop(k) for k in list(data) if k.startswith("diag/")}
        meta.pop("format")
        return cls(**{k: data[k] for k in _ARRAYS}, diagnostics=diags, metadata=meta)
