"""The simulator's logs: one preallocated array per logged quantity, at a selectable rate.

A run of N steps has step samples k = 0..N (t_k = k dt). With ``every = m`` (the logging
period m dt) the log keeps the samples k = 0, m, 2m, ..., N (N a multiple of m), each the
instantaneous value at t_k, and for the quantities in ``enveloped`` (the state's velocity and
the actuator signals) also the smallest and the largest value over the samples of its
*interval* [k, k + m) -- so a signal that oscillates faster than the logging rate keeps the band
it covers (a period-2 thrust limit cycle is not decimated into a constant). The
saturation flags keep, per interval, the number of steps in which an actuator was saturated, so
the saturated fraction of a decimated run is exact. The last sample's interval is [N, N + 1).
With m = 1 the samples are every step and there are no intervals.

Quantities: the ``base`` columns (fixed shapes, given up front: q, v, tau_cmd, ...) and the
controller's diagnostics. The first diagnostics sample written fixes their names, shapes and
dtypes; every later sample must have the same names (a controller whose diagnostics change
their keys mid-run gets a clear error, never a silently misaligned log). ``diagnostics`` selects
the logged ones by name (None: all; an unknown name is an error at the first sample, listing the
known ones). Rows are written one step at a time (the step-by-step loop) or as blocks of steps
(the compiled closed loop of :mod:`eelume.sim._fused`), always in order.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np

from eelume.errors import ParameterError

__all__ = ["ENVELOPED", "RunLog"]

#: Quantities whose per-interval min and max are kept when the log is decimated.
ENVELOPED: tuple[str, ...] = ("v", "tau_cmd", "tau_applied", "u_cmd", "u")
#: Steps staged before they are reduced into the decimated log (a multiple of ``every``).
_STAGE_ROWS = 4096

Shapes = Mapping[str, tuple[tuple[int, ...], Any]]


class RunLog:
    """The logs of a run of ``n_steps`` steps, one sample every ``every`` steps (module doc).

    ``base``: name -> (shape, dtype) of the quantities logged at every sample (the boolean
    ``saturated`` gets interval counts); ``diagnostics``: the diagnostics to keep (None: all);
    ``reserve(nbytes)`` is called with the bytes the arrays will take before they are allocated
    (once for the base quantities, once for the diagnostics: the simulator's memory limit)."""

    def __init__(
        self,
        n_steps: int,
        every: int,
        base: Shapes,
        reserve: Callable[[int], None],
        diagnostics: Collection[str] | None = None,
    ) -> None:
        if every < 1 or n_steps % every:
            raise ParameterError(
                f"the logging period ({every} steps) must divide the run's {n_steps} steps"
            )
        self.n_steps, self.every = n_steps, every
        self.n_samples = n_steps // every + 1
        self._reserve = reserve
        self._select = None if diagnostics is None else frozenset(diagnostics)
        self._stage_rows = every * max(1, _STAGE_ROWS // every) if every > 1 else 0
        self.columns: dict[str, np.ndarray] = {}  # the samples: base and diagnostics
        self.low: dict[str, np.ndarray] = {}  # per-interval min / max of ENVELOPED
        self.high: dict[str, np.ndarray] = {}
        self.counts: dict[str, np.ndarray] = {}  # per interval: "steps", "saturated_steps"
        self._stage: dict[str, np.ndarray] = {}
        self._diag_names: tuple[str, ...] | None = None
        self._base = 0  # first step in the stage (a multiple of every)
        self._fill = 0  # steps in the stage
        self.rows = 0  # steps written
        self._add(base, diagnostics=False)

    # ------------------------------------------------------------------ allocation
    def _add(self, shapes: Shapes, *, diagnostics: bool) -> None:
        shapes = {name: (tuple(s), np.dtype(dt)) for name, (s, dt) in shapes.items()}
        n, m = self.n_samples, self.every
        size = 0
        for name, (shape, dt) in shapes.items():
            width = int(np.prod(shape)) * dt.itemsize
            size += n * width + self._stage_rows * width
            if m > 1 and not diagnostics and name in ENVELOPED:
                size += 2 * n * width
        if not diagnostics:  # the time stamps, and the interval counts
            size += n * 8 + (2 * n * 8 if m > 1 else 0)
        self._reserve(size)
        for name, (shape, dt) in shapes.items():
            self.columns[name] = np.zeros((n, *shape), dtype=dt)
            if m > 1:
                self._stage[name] = np.zeros((self._stage_rows, *shape), dtype=dt)
                if not diagnostics and name in ENVELOPED:
                    self.low[name] = np.zeros((n, *shape), dtype=dt)
                    self.high[name] = np.zeros((n, *shape), dtype=dt)
        if m > 1 and not diagnostics:
            self.counts = {
                "steps": np.zeros(n, dtype=np.int64),
                "saturated_steps": np.zeros(n, dtype=np.int64),
            }

    def _diagnostics(self, diag: Mapping[str, np.ndarray], t: float, block: bool) -> dict:
        """The selected diagnostics of a sample (or block); allocates on the first one."""
        if self._diag_names is None:
            if self._select is not None:
                unknown = sorted(self._select - set(diag))
                if unknown:
                    raise ParameterError(
                        f"log_diagnostics names {unknown}, which the controller does not give "
                        f"(its diagnostics: {sorted(diag)})"
                    )
            names = tuple(k for k in diag if self._select is None or k in self._select)
            values = {k: np.asarray(diag[k]) for k in names}
            # integers are logged as floats: a later sample may carry a fraction
            shapes = {
                k: (a.shape[1:] if block else a.shape, float if a.dtype.kind in "iu" else a.dtype)
                for k, a in values.items()
            }
            self._add(shapes, diagnostics=True)
            self._diag_names = names
            self._all_names = frozenset(diag)
        elif diag.keys() != self._all_names:
            first = set(self._all_names)
            raise ParameterError(
                f"the controller's diagnostics changed their quantities at t = {t:.6f} s: new "
                f"{sorted(set(diag) - first)}, missing {sorted(first - set(diag))} (the "
                "simulator logs the quantities of the first sample at every sample)"
            )
        return {k: diag[k] for k in self._diag_names}

    # ------------------------------------------------------------------ writing
    def write(
        self, k: int, values: Mapping[str, Any], diag: Mapping[str, np.ndarray], t: float
    ) -> None:
        """Step ``k`` (= the steps written so far; at time t [s], for error messages)."""
        diag = self._diagnostics(diag, t, block=False)
        if self.every == 1:
            cols = self.columns
            for name, value in values.items():
                cols[name][k] = value
            for name, value in diag.items():
                a = np.asarray(value)
                column = cols[name]
                if a.shape != column.shape[1:]:
                    self._shape_error(name, a.shape, t)
                column[k] = a
        else:
            i = self._fill
            for name, value in values.items():
                self._stage[name][i] = value
            for name, value in diag.items():
                a = np.asarray(value)
                stage = self._stage[name]
                if a.shape != stage.shape[1:]:
                    self._shape_error(name, a.shape, t)
                stage[i] = a
            self._fill += 1
            if self._fill == self._stage_rows:
                self._flush()
        self.rows = k + 1

    def write_block(
        self,
        k0: int,
        values: Mapping[str, np.ndarray],
        diag: Mapping[str, np.ndarray],
        t: float,
    ) -> None:
        """Steps k0 .. k0 + rows - 1 (``values[name]``, ``diag[name]``: ``(rows, *shape)``)."""
        diag = self._diagnostics(diag, t, block=True)
        rows = len(next(iter(values.values())))
        if self.every == 1:
            for name, a in (*values.items(), *diag.items()):
                self.columns[name][k0 : k0 + rows] = a
        else:
            done = 0
            while done < rows:
                take = min(rows - done, self._stage_rows - self._fill)
                i = self._fill
                for name, a in (*values.items(), *diag.items()):
                    self._stage[name][i : i + take] = a[done : done + take]
                self._fill += take
                done += take
                if self._fill == self._stage_rows:
                    self._flush()
        self.rows = k0 + rows

    def _shape_error(self, name: str, shape: tuple[int, ...], t: float) -> None:
        raise ParameterError(
            f"the controller's diagnostic {name!r} changed its shape at t = {t:.6f} s: "
            f"{shape}, the first sample's {self.columns[name].shape[1:]}"
        )

    def _flush(self) -> None:
        """Reduce the staged steps into samples and interval envelopes."""
        n = self._fill
        if not n:
            return
        m = self.every
        starts = np.arange(0, n, m)
        j0 = self._base // m
        out = slice(j0, j0 + len(starts))
        for name, stage in self._stage.items():
            self.columns[name][out] = stage[:n:m]
            if name in self.low:
                self.low[name][out] = np.minimum.reduceat(stage[:n], starts, axis=0)
                self.high[name][out] = np.maximum.reduceat(stage[:n], starts, axis=0)
        self.counts["steps"][out] = np.diff(np.append(starts, n))
        if "saturated" in self._stage:
            hit = self._stage["saturated"][:n].reshape(n, -1).any(axis=1)
            self.counts["saturated_steps"][out] = np.add.reduceat(hit, starts)
        self._base += n
        self._fill = 0

    # ------------------------------------------------------------------ reading
    def samples(self) -> int:
        """Logged samples so far (the samples of the steps written)."""
        return -(-self.rows // self.every)

    def arrays(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Copies of the samples written: (base, diagnostics, intervals), intervals keyed
        ``min/NAME``, ``max/NAME``, ``steps``, ``saturated_steps`` (empty when every = 1)."""
        if self.every > 1:
            self._flush()
        n = self.samples()
        diag_names = set(self._diag_names or ())
        base = {k: a[:n].copy() for k, a in self.columns.items() if k not in diag_names}
        diag = {k: a[:n].copy() for k, a in self.columns.items() if k in diag_names}
        intervals: dict[str, np.ndarray] = {}
        if self.every > 1:
            for name in self.low:
                intervals[f"min/{name}"] = self.low[name][:n].copy()
                intervals[f"max/{name}"] = self.high[name][:n].copy()
            intervals.update({k: a[:n].copy() for k, a in self.counts.items()})
        return base, diag, intervals
