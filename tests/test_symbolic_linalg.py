"""eelume.symbolic_linalg against NumPy: the Cholesky factor, its solves, inverse and pivots,
and the QR solve, on seeded random matrices; the definiteness test on indefinite, singular
and NaN input, also compiled as C without C99's ``fmin``; one division per column."""

from __future__ import annotations

import collections
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from eelume.symbolic_linalg import cholesky_factor, cholesky_solve, inv_spd, min_pivot, solve_qr

RNG = np.random.default_rng(20261225)


def _spd(n: int, cond: float) -> np.ndarray:
    U, _ = np.linalg.qr(RNG.standard_normal((n, n)))
    return U @ np.diag(np.logspace(0, -np.log10(cond), n)) @ U.T


def _matrix(n: int, cond: float) -> np.ndarray:
    U, _ = np.linalg.qr(RNG.standard_normal((n, n)))
    V, _ = np.linalg.qr(RNG.standard_normal((n, n)))
    return U @ np.diag(np.logspace(0, -np.log10(cond), n)) @ V.T


def _ops(f: ca.Function) -> collections.Counter:
    return collections.Counter(f.instruction_id(k) for k in range(f.n_instructions()))


def _min_pivot_function(n: int) -> ca.Function:
    A = ca.SX.sym("A", n, n)
    return ca.Function("min_pivot_fn", [A], [min_pivot(A)])


@pytest.mark.parametrize("n", [1, 3, 8, 14])
def test_cholesky_solve_inverse_and_pivots_equal_numpy(n: int) -> None:
    """cond(A) = 1e4: the solve and the inverse to 1e-11 relative (cond * eps ~ 2e-12), the
    pivots L_jj^2 to 1e-12; one division (an OP_INV) per column and no other."""
    A_, b_ = ca.SX.sym("A", n, n), ca.SX.sym("b", n, 3)
    _, r, d = cholesky_factor(A_)
    f = ca.Function(
        "f",
        [A_, b_],
        [cholesky_solve(A_, b_), inv_spd(A_), ca.vertcat(*d), ca.vertcat(*r)],
    )
    for _ in range(5):
        A, b = _spd(n, 1e4), RNG.standard_normal((n, 3))
        x, X, piv, rec = (np.array(o) for o in f(A, b))
        x_ref = np.linalg.solve(A, b)
        assert np.abs(x - x_ref).max() <= 1e-11 * np.abs(x_ref).max()
        X_ref = np.linalg.inv(A)
        assert np.abs(X - X_ref).max() <= 1e-11 * np.abs(X_ref).max()
        Lc = np.linalg.cholesky(A)
        np.testing.assert_allclose(piv.ravel(), np.diag(Lc) ** 2, rtol=1e-12)
        np.testing.assert_allclose(rec.ravel(), 1 / np.diag(Lc), rtol=1e-12)
    for g in (cholesky_solve(A_, b_), inv_spd(A_)):
        ops = _ops(ca.Function("g", [A_, b_], [g]))
        assert ops[ca.OP_DIV] == 0 and ops[ca.OP_INV] == n


def test_min_pivot_is_positive_exactly_for_positive_definite_matrices() -> None:
    f = _min_pivot_function(6)
    for _ in range(20):
        A = _spd(6, 1e3)
        assert float(f(A)) == pytest.approx(float(np.diag(np.linalg.cholesky(A)).min() ** 2))
        # one negative eigenvalue: indefinite, and the smallest pivot says so (finite, <= 0)
        w, U = np.linalg.eigh(A)
        w[RNG.integers(6)] = -0.1
        value = float(f(U @ np.diag(w) @ U.T))
        assert value <= 0.0 and not np.isnan(value)
    # an exact zero pivot (positive semidefinite) and a negative first pivot
    assert float(f(np.diag([1.0, 0.0, 1.0, 2.0, 1.0, 1.0]))) <= 0.0
    assert float(f(np.diag([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0]))) == -1.0
    assert np.isnan(float(f(np.full((6, 6), np.nan))))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")
@pytest.mark.parametrize("std", ["c89", "c99"])
def test_min_pivot_compiled_with_and_without_c99_fmin(tmp_path: Path, std: str) -> None:
    """CasADi's C falls back to ``x < y ? x : y`` for fmin before C99: the pivots after a
    negative one are NaN, and the test must still see the negative pivot."""
    f = _min_pivot_function(4)
    cg = ca.CodeGenerator("min_pivot_lib.c")
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    lib = tmp_path / "min_pivot_lib.so"
    subprocess.run(
        ["gcc", f"-std={std}", "-O1", "-fPIC", "-shared", "-o", str(lib), "min_pivot_lib.c", "-lm"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    compiled = ca.external("min_pivot_fn", str(lib))
    assert float(compiled(np.diag([1.0, -1.0, 1.0, 1.0]))) == -1.0
    assert float(compiled(np.diag([1.0, 2.0, 3.0, 4.0]))) == 1.0


@pytest.mark.parametrize(("n", "cond"), [(2, 1e6), (3, 1e6), (3, 1e10), (6, 1e6), (6, 10.0)])
def test_solve_qr_error_grows_with_cond_not_its_square(n: int, cond: float) -> None:
    """A^-1 B by modified Gram-Schmidt to within 200 cond eps of the exact solution (the
    median of 10 seeded cases was ~0.1 cond eps), with no division but one per column."""
    A_, B_ = ca.SX.sym("A", n, n), ca.SX.sym("B", n, 4)
    f = ca.Function("f", [A_, B_], [solve_qr(A_, B_)])
    for _ in range(10):
        A, x = _matrix(n, cond), RNG.standard_normal((n, 4))
        err = np.abs(np.array(f(A, A @ x)) - x).max() / np.abs(x).max()
        assert err <= 200 * cond * np.finfo(float).eps
    ops = _ops(f)
    assert ops[ca.OP_DIV] == 0 and ops[ca.OP_INV] == n
