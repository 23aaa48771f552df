"""Typed access to TOML documents with errors naming the file and the full key.

A document nested deeper than :data:`MAX_DEPTH` levels is refused when it is read (the parser
and the code walking the document recurse).

Used by the hydrodynamic sidecar (:mod:`eelume.model.hydro_params`, errors: ModelFileError) and the
scenario files (:mod:`eelume.study.scenario`, errors: ScenarioError).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Set
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import EelumeError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MAX_DEPTH", "TomlReader"]

#: Deepest nesting of arrays and tables accepted in a file (a scenario needs 4).
MAX_DEPTH = 32


class TomlReader:
    """Reads one TOML file; every failure raises ``error`` with the file and the key."""

    def __init__(self, path: Path, error: type[EelumeError], what: str) -> None:
        self.path, self.error = Path(path), error
        self.label: str | None = None  # names the source in errors (default: the path)
        if not self.path.is_file():
            raise error(f"{what} not found: {self.path}")
        try:
            data = self.path.read_bytes()
        except OSError as exc:
            raise error(f"{what} {self.path} cannot be read: {exc.strerror or exc}") from exc
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data.count(b"\n", 0, exc.start) + 1
            column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
            raise error(
                f"{self.path}: not valid TOML: not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                f"line {line}, column {column}); TOML files must be UTF-8"
            ) from None
        try:
            self.doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise error(f"{self.path}: not valid TOML: {exc}") from exc
        except RecursionError:
            raise error(
                f"{self.path}: nested deeper than the TOML parser can read (arrays or inline "
                f"tables within each other); at most {MAX_DEPTH} levels are accepted"
            ) from None
        if _depth(self.doc) > MAX_DEPTH:
            raise error(
                f"{self.path}: nested more than {MAX_DEPTH} levels deep (arrays or tables "
                "within each other)"
            )

    @classmethod
    def from_document(
        cls, doc: dict, path: Path, error: type[EelumeError], label: str | None = None
    ) -> TomlReader:
        """A reader of an already parsed (e.g. modified) document that belongs to the file
        ``path`` (relative paths in it resolve against it); errors name ``label`` (default
        the path) as the source."""
        self = cls.__new__(cls)
        self.path, self.error, self.doc = Path(path), error, doc
        self.label = label
        return self

    def fail(self, message: str) -> EelumeError:
        """The reader's error for ``message``, prefixed with the file."""
        return self.error(f"{self.label or self.path}: {message}")

    def table(self, parent: dict, key: str, full: str | None = None) -> dict:
        """The sub-table ``parent[key]`` ({} if absent); an error if it is not a table."""
        tbl = parent.get(key)
        if key in parent and not isinstance(tbl, dict):
            raise self.fail(f"key '{full or key}' must be a table [{full or key}], got {tbl!r}")
        if not isinstance(tbl, dict):
            raise self.fail(f"missing table [{full or key}]")
        return tbl

    def get(self, tbl: dict, key: str, kind: type, full: str | None = None) -> Any:
        """``tbl[key]``, which must exist and be a ``kind``."""
        full = full or key
        if key not in tbl:
            raise self.fail(f"missing key '{full}'")
        value = tbl[key]
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(f"key '{full}' must be a number, got {value!r}")
            if not _is_finite_number(value):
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
        """``tbl[key]`` as n finite numbers."""
        value = self.get(tbl, key, list, full)
        if len(value) != n or not all(_is_finite_number(x) for x in value):
            raise self.fail(f"key '{full}' must be {n} finite numbers, got {value!r}")
        return np.array(value, dtype=float)

    def matrix(self, tbl: dict, key: str, n: int, full: str) -> np.ndarray:
        """``tbl[key]`` as an n x n matrix of finite numbers."""
        rows = self.get(tbl, key, list, full)
        if len(rows) != n or not all(isinstance(row, list) and len(row) == n for row in rows):
            raise self.fail(f"key '{full}' must be a {n}x{n} list of lists")
        for i, row in enumerate(rows):
            for j, x in enumerate(row):
                if not _is_finite_number(x):
                    raise self.fail(
                        f"key '{full}' row {i + 1}, column {j + 1} must be a finite number, "
                        f"got {x!r}"
                    )
        return np.array(rows, dtype=float)

    def file_path(self, tbl: dict, key: str, full: str) -> Path:
        """The path that the string key names, relative to this file's directory, resolved
        (it may not exist); a string that names no path (a NUL byte, a name too long for the
        file system) is refused."""
        value = self.get(tbl, key, str, full)
        if "\0" in value:
            raise self.fail(f"key '{full}' must be a file path, got a string with a NUL byte")
        path = (self.path.parent / value).resolve()
        try:
            path.stat()
        except (FileNotFoundError, NotADirectoryError):
            pass
        except OSError as exc:
            raise self.fail(
                f"key '{full}' is no usable file path ({exc.strerror or exc}): {value[:80]!r}"
            ) from None
        return path

    def no_unknown(self, tbl: dict, known: Set[str], where: str) -> None:
        """Raise if ``tbl`` has a key outside ``known``."""
        unknown = sorted(set(tbl) - known)
        if unknown:
            raise self.fail(f"unknown key(s) {unknown} in [{where}]; expected {sorted(known)}")


def _depth(doc: object) -> int:
    """How deeply lists and dicts nest in ``doc`` (without recursion: any depth is measured)."""
    deepest, stack = 0, [(doc, 0)]
    while stack:
        node, level = stack.pop()
        if isinstance(node, dict):
            node = list(node.values())
        if isinstance(node, list):
            deepest = max(deepest, level + 1)
            if deepest > MAX_DEPTH:
                return deepest
            stack.extend((child, level + 1) for child in node)
    return deepest


def _is_finite_number(x: object) -> bool:
    """An int or float (not a bool, not a string) that is finite as a float."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:  # an integer beyond the float range
        return False
