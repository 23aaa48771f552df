"""The simulator's log of the controller's diagnostics: one preallocated array per quantity.

The first sample written fixes the quantities (names, shapes, dtypes); every later sample must
have the same names (a controller whose diagnostics change their keys mid-run gets a clear error,
never a silently misaligned log). Rows are written one sample at a time (the step-by-step loop) or
as blocks of rows (the compiled closed loop of :mod:`eelume.sim._fused`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from eelume.errors import ParameterError

__all__ = ["DiagnosticsLog"]


class DiagnosticsLog:
    """Diagnostics of ``n_rows`` samples (see the module doc).

    ``reserve(nbytes)`` is called once, with the bytes the arrays will take, before they are
    allocated (the simulator's memory limit)."""

    def __init__(self, n_rows: int, reserve: Callable[[int], None]) -> None:
        self.n_rows = n_rows
        self._reserve = reserve
        self.columns: dict[str, np.ndarray] = {}
        self._allocated = False

    def allocate(self, shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]]) -> None:
        """Allocate one array (n_rows, *shape) per quantity; nothing if already allocated."""
        if self._allocated:
            return
        size = sum(int(np.prod(shape)) * np.dtype(dt).itemsize for shape, dt in shapes.values())
        self._reserve(size)
        self.columns = {
            name: np.empty((self.n_rows, *shape), dtype=dt) for name, (shape, dt) in shapes.items()
        }
        self._allocated = True

    def write(self, k: int, diag: Mapping[str, np.ndarray], t: float) -> None:
        """The diagnostics of sample ``k`` (at time t [s], for the error message)."""
        values = {name: np.asarray(value) for name, value in diag.items()}
        # integers are logged as floats: a later sample may carry a fraction
        self.allocate(
            {
                name: (a.shape, np.dtype(float) if a.dtype.kind in "iu" else a.dtype)
                for name, a in values.items()
            }
        )
        if values.keys() != self.columns.keys():
            self._mismatch(set(values), t)
        for name, a in values.items():
            column = self.columns[name]
            if a.shape != column.shape[1:]:
                raise ParameterError(
                    f"the controller's diagnostic {name!r} changed its shape at t = {t:.6f} s: "
                    f"{a.shape}, the first sample's {column.shape[1:]}"
                )
            column[k] = a

    def write_block(self, k0: int, block: Mapping[str, np.ndarray], t: float) -> None:
        """Rows k0 .. k0 + len - 1 of every quantity (``block[name]``: (rows, *shape))."""
        if block.keys() != self.columns.keys():
            self._mismatch(set(block), t)
        for name, rows in block.items():
            self.columns[name][k0 : k0 + len(rows)] = rows

    def _mismatch(self, names: set[str], t: float) -> None:
        first = set(self.columns)
        raise ParameterError(
            f"the controller's diagnostics changed their quantities at t = {t:.6f} s: new "
            f"{sorted(names - first)}, missing {sorted(first - names)} (the simulator logs the "
            "quantities of the first sample at every sample)"
        )

    def rows(self, n: int) -> dict[str, np.ndarray]:
        """Copies of the first ``n`` rows."""
        return {name: a[:n].copy() for name, a in self.columns.items()}
