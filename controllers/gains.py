"""Per-level controller gains and their validation (paper Section IV, Tables I-II).

One :class:`LevelGains` per priority level i, in the task stack's order:

- ``K``  stiffness K_i (m_i x m_i), symmetric positive definite  (26), (28), (33)
  [N/m for position rows, N m/rad for angle rows, in the task's force units]
- ``D``  damping D_i (m_i x m_i), symmetric positive definite     (26), (28), (33) [N s/m, ...]
- ``Lambda``  sliding-variable gain Lambda_i = lambda_i I, lambda_i > 0  (29)-(30) [1/s];
  required by ``"sliding"`` and ``"sliding_mode"``, optional for ``"impedance"`` (only used there
  to report s_i and V_i).
- ``K_S``  sliding-mode gain K_S,i, diagonal with positive entries (33) [task force units];
  required by ``"sliding_mode"``.

Convenient input forms: a scalar c means c I, a 1-D array means diag(array), a 2-D array is taken
as the matrix itself. ``Lambda`` may be the scalar lambda_i or lambda_i I. A mapping with the keys
``K``, ``D``, ``Lambda`` (or ``lambda``), ``K_S`` is accepted in place of a LevelGains.
Everything invalid raises :class:`~eelume.errors.ControllerError` naming the level and the gain.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from eelume.errors import ControllerError
from eelume.parameters import finite_real

__all__ = ["LevelGains", "validate_gains"]

_SYM_TOL = 1e-10  # relative asymmetry tolerated in K_i, D_i (round-off of user-built matrices)


@dataclass(frozen=True)
class LevelGains:
    """Gains of one priority level (raw input, or the normalized result of validation)."""

    K: Any
    D: Any
    Lambda: Any = None
    K_S: Any = None

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], *, label: str = "level") -> LevelGains:
        """The gains of one level from a scenario's table (keys K, D, Lambda or lambda, K_S)."""
        allowed = {"K", "D", "Lambda", "lambda", "K_S"}
        unknown = set(mapping) - allowed
        if unknown:
            raise ControllerError(
                f"{label}: unknown gain name(s) {sorted(unknown)}; expected {sorted(allowed)}"
            )
        for key in ("K", "D"):
            if key not in mapping:
                raise ControllerError(f"{label}: gain {key} is missing")
        if "Lambda" in mapping and "lambda" in mapping:
            raise ControllerError(f"{label}: give either Lambda or lambda, not both")
        lam = mapping.get("Lambda", mapping.get("lambda"))
        return cls(K=mapping["K"], D=mapping["D"], Lambda=lam, K_S=mapping.get("K_S"))


_T = TypeVar("_T")


def _as_array(value: Any, label: str, gain: str) -> np.ndarray:
    return finite_real(value, f"{label}: gain {gain}", ControllerError)


def _square(value: Any, dim: int, label: str, gain: str) -> np.ndarray:
    """Scalar -> c I, vector -> diag, matrix -> itself; shape (dim, dim) enforced."""
    arr = _as_array(value, label, gain)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(dim)
    elif arr.ndim == 1:
        if arr.shape != (dim,):
            raise ControllerError(
                f"{label}: gain {gain} given as a diagonal must have {dim} entries, got {arr.size}"
            )
        arr = np.diag(arr)
    if arr.shape != (dim, dim):
        raise ControllerError(f"{label}: gain {gain} must be ({dim}, {dim}), got {arr.shape}")
    return arr


def _spd(value: Any, dim: int, label: str, gain: str) -> np.ndarray:
    A = _square(value, dim, label, gain)
    scale = max(1.0, float(np.abs(A).max()))
    if np.abs(A - A.T).max() > _SYM_TOL * scale:
        raise ControllerError(f"{label}: gain {gain} must be symmetric, got\n{A}")
    A = 0.5 * (A + A.T)
    eig_min = float(np.linalg.eigvalsh(A)[0])
    if not eig_min > 0:
        raise ControllerError(
            f"{label}: gain {gain} must be positive definite; "
            f"its smallest eigenvalue is {eig_min:g}"
        )
    return A


def _lambda(value: Any, dim: int, label: str) -> float:
    arr = _as_array(value, label, "Lambda")
    if arr.ndim == 0:
        lam = float(arr)
    else:
        M = _square(arr, dim, label, "Lambda")
        lam = float(M[0, 0])
        if not np.allclose(M, lam * np.eye(dim), rtol=0, atol=1e-12 * max(1.0, abs(lam))):
            raise ControllerError(
                f"{label}: gain Lambda must be lambda*I (paper Theorem 2: Lambda_i = lambda_i I), "
                f"got\n{M}"
            )
    if not lam > 0:
        raise ControllerError(f"{label}: gain Lambda = lambda*I needs lambda > 0, got {lam:g}")
    return lam


def _diag_positive(value: Any, dim: int, label: str) -> np.ndarray:
    arr = _square(value, dim, label, "K_S")
    diag = np.diag(arr).copy()
    if np.any(arr - np.diag(diag)):
        raise ControllerError(f"{label}: gain K_S must be diagonal, got\n{arr}")
    if not np.all(diag > 0):
        raise ControllerError(f"{label}: gain K_S must have positive diagonal entries, got {diag}")
    return diag


def _optional(
    value: Any, check: Callable[[Any, int, str], _T], dim: int, label: str, missing: str | None
) -> _T | None:
    """An optional gain of one level: ``check(value, dim, label)``, or None when it is not
    given; ControllerError with the message ``missing`` when it is not given but the law needs
    it (``missing`` None: the law does without)."""
    if value is None:
        if missing is not None:
            raise ControllerError(missing)
        return None
    return check(value, dim, label)


def validate_gains(
    gains: Sequence[LevelGains | Mapping[str, Any]] | Mapping[str, LevelGains | Mapping[str, Any]],
    dims: Sequence[int],
    names: Sequence[str],
    *,
    law: str,
    need_lambda: bool,
    need_sliding_gain: bool,
) -> list[LevelGains]:
    """Check and normalize the gains of every level.

    ``gains``: one entry per level in priority order, or a mapping task name -> entry.
    Returns LevelGains with ``K``, ``D`` as (m_i, m_i) SPD arrays, ``Lambda`` as the float
    lambda_i (or None), ``K_S`` as the (m_i,) diagonal (or None).
    """
    r = len(dims)
    if isinstance(gains, Mapping):
        unknown = [key for key in gains if key not in names]
        missing = [name for name in names if name not in gains]
        if unknown or missing:
            raise ControllerError(
                f"gains by task name: unknown {unknown}, missing {missing}; tasks are {list(names)}"
            )
        entries = [gains[name] for name in names]
    else:
        entries = list(gains)
        if len(entries) != r:
            raise ControllerError(
                f"got gains for {len(entries)} levels, the task stack has {r} levels {list(names)}"
            )
    out = []
    for k, (entry, dim, name) in enumerate(zip(entries, dims, names, strict=True)):
        label = f"level {k + 1} ({name!r})"
        if isinstance(entry, Mapping):
            entry = LevelGains.from_mapping(entry, label=label)
        elif not isinstance(entry, LevelGains):
            raise ControllerError(
                f"{label}: gains must be a LevelGains or a mapping, got {type(entry).__name__}"
            )
        K = _spd(entry.K, dim, label, "K")
        D = _spd(entry.D, dim, label, "D")
        needs = f"{label}: law {law!r} needs the"
        lam = _optional(
            entry.Lambda,
            _lambda,
            dim,
            label,
            f"{needs} sliding gain Lambda" if need_lambda else None,
        )
        K_S = _optional(
            entry.K_S,
            _diag_positive,
            dim,
            label,
            f"{needs} sliding-mode gain K_S" if need_sliding_gain else None,
        )
        out.append(LevelGains(K=K, D=D, Lambda=lam, K_S=K_S))
    return out
