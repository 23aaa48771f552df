"""Typed access to TOML documents with errors naming the file and the full key.

Used by the hydrodynamic sidecar (:mod:`eelume.model.hydro_params`, errors: ModelFileError) and the
scenario files (:mod:`eelume.study.scenario`, errors: ScenarioError).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import EelumeError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["TomlReader"]


class TomlReader:
    """Reads one TOML file; every failure raises ``error`` with the file and the key."""

    def __init__(self, path: Path, error: type[EelumeError], what: str) -> None:
        self.path, self.error = Path(path), error
        if not self.path.is_file():
            raise error(f"{what} not found: {self.path}")
        try:
            self.doc = tomllib.loads(self.path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise error(f"{self.path}: not valid TOML: {exc}") from exc

    def fail(self, message: str) -> EelumeError:
        return self.error(f"{self.path}: {message}")

    def table(self, parent: dict, key: str, full: str | None = None) -> dict:
        tbl = parent.get(key)
        if not isinstance(tbl, dict):
            raise self.fail(f"missing table [{full or key}]")
        return tbl

    def get(self, tbl: dict, key: str, kind: type, full: str | None = None) -> Any:
        full = full or key
        if key not in tbl:
            raise self.fail(f"missing key '{full}'")
        value = tbl[key]
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(f"key '{full}' must be a number, got {value!r}")
            if not math.isfinite(value):
                raise self.fail(f"key '{full}' must be finite, got {value!r}")
            return float(value)
        if not isinstance(value, kind):
            raise self.fail(f"key '{full}' must be a {kind.__name__}, got {value!r}")
        return value

    def number(self, tbl: dict, key: str, full: str, *, low: float, high: float) -> float:
        """A number in [low, high] (use the range to catch wrong units)."""
        value = self.get(tbl, key, float, full)
        if not low <= value <= high:
            raise self.fail(f"key '{full}' = {value} is outside [{low}, {high}]")
        return value

    def vector(self, tbl: dict, key: str, n: int, full: str) -> np.ndarray:
        value = self.get(tbl, key, list, full)
        if len(value) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in value
        ):
            raise self.fail(f"key '{full}' must be {n} finite numbers, got {value!r}")
        return np.array(value, dtype=float)

    def matrix(self, tbl: dict, key: str, n: int, full: str) -> np.ndarray:
        rows = self.get(tbl, key, list, full)
        if len(rows) != n or not all(isinstance(row, list) and len(row) == n for row in rows):
            raise self.fail(f"key '{full}' must be a {n}x{n} list of lists")
        return np.array(rows, dtype=float)

    def no_unknown(self, tbl: dict, known: set[str], where: str) -> None:
        unknown = sorted(set(tbl) - known)
        if unknown:
            raise self.fail(f"unknown key(s) {unknown} in [{where}]; expected {sorted(known)}")
