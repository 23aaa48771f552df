"""The one module of symbolic (CasADi SX) linear algebra and Lie-group maps of the compiled paths.

Everything is written out entry by entry, so that generated C code is straight-line (no
LAPACK calls, no pivoting branches) and the derivatives CasADi takes of it stay exact:

* :func:`cholesky_factor`, :func:`cholesky_solve`, :func:`forward_substitute`,
  :func:`inv_spd` -- unpivoted Cholesky A = L L^T of a symmetric positive definite matrix (one
  division per column: the other entries are multiplied by 1 / L_jj), its pivots, solves and
  the (symmetric) inverse; :func:`dot` of two lists;
* :func:`min_pivot` -- the smallest pivot d_j = L_jj^2 of the Cholesky factorisation (> 0 iff A
  is positive definite): the cheap definiteness test of the compiled Assumption-4 checks (the
  allocation's test reads the pivots of its own factorisation);
* :func:`solve_qr` -- a square solve by QR (modified Gram-Schmidt); :func:`solve3` -- a 3x3
  solve by the adjugate;
* :func:`motion_cross`, :func:`motion_world` -- the spatial motion cross product and the
  placement's action on motions;
* :func:`skew`, :func:`quat_mul`, :func:`quat_to_rotation`, :func:`exp6` -- the SO(3)/SE(3)
  maps of Pinocchio's conventions: quaternions stored (x, y, z, w), motions [v; w].
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca

__all__ = [
    "cholesky_factor",
    "cholesky_solve",
    "dot",
    "exp6",
    "exp_coefficients",
    "forward_substitute",
    "inv_spd",
    "min_pivot",
    "motion_cross",
    "motion_world",
    "positive_reciprocal",
    "quat_mul",
    "quat_to_rotation",
    "skew",
    "solve3",
    "solve_qr",
]

#: theta^2 below which the exp-map coefficients use their Taylor series.
EXP_SERIES_THRESHOLD = 1e-4


def skew(a: ca.SX) -> ca.SX:
    """3x3 cross-product matrix S(a), S(a) b = a x b."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def motion_cross(v: ca.SX) -> ca.SX:
    """6x6 matrix of m -> v x m for a motion v = [lin; ang]."""
    Sw, Sl = skew(v[3:6]), skew(v[0:3])
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Sw, Sl), ca.horzcat(Z, Sw))


def motion_world(R: ca.SX, p: ca.SX) -> ca.SX:
    """oX (6x6) of the placement (R, p): local motion [v; w] -> world [R v + p x R w; R w]."""
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(R, ca.mtimes(skew(p), R)), ca.horzcat(Z, R))


def positive_reciprocal(x: ca.SX) -> ca.SX:
    """1 / x of an SX x >= 0 (or NaN), as a node that a product keeps: CasADi rewrites
    s * (1 / x) to s / x on construction, one division per use; |1 / x| is the same number
    (1 / x >= 0; NaN stays NaN) and costs one AND, so that a column scaled by it takes one
    division and a multiplication per entry."""
    return ca.fabs(1 / x)


def cholesky_factor(A: ca.SX) -> tuple[list[list], list, list]:
    """(L, r, d) of the unpivoted Cholesky factorisation A = L L^T of a symmetric positive
    definite SX matrix, written out entry by entry: L lower (a list of lists, None above the
    diagonal), r_j = 1 / L_jj (each column is scaled by one multiplication per entry, one
    division per column) and the pivots d_j = L_jj^2 before the square root (those of
    A = L D L^T: all > 0 iff A is positive definite; after a pivot < 0 the later ones are NaN,
    after a pivot 0 they are -inf or NaN)."""
    n = A.shape[0]
    L: list[list] = [[None] * n for _ in range(n)]
    r: list = [None] * n
    d: list = [None] * n
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d[j] = s
        L[j][j] = ca.sqrt(s)
        r[j] = positive_reciprocal(L[j][j])
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * r[j]
    return L, r, d


def cholesky_solve(
    A: ca.SX, b: ca.SX, factor: tuple[list[list], list, list] | None = None
) -> ca.SX:
    """A^-1 b for a symmetric positive definite SX matrix A by an unpivoted Cholesky A = L L^T
    written out (as a Cholesky solve with SciPy, up to rounding); ``factor``:
    :func:`cholesky_factor` of A where the caller has it (its pivots, say), else computed."""
    n = A.shape[0]
    L, r, _ = cholesky_factor(A) if factor is None else factor
    cols = []
    for c in range(b.shape[1]):
        y = forward_substitute(L, r, [b[i, c] for i in range(n)])
        cols.append(ca.vertcat(*_back_substitute(lambda i, k: L[k][i], y, r)))
    return ca.horzcat(*cols)


def forward_substitute(L: list[list], r: list, b: list) -> list:
    """L^-1 b for a lower triangular L (a list of lists, as :func:`cholesky_factor` gives it)
    and the reciprocals r_i = 1 / L_ii of its diagonal; b and the result are lists."""
    y: list = []
    for i in range(len(b)):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y.append(s * r[i])
    return y


def _back_substitute(U: Callable[[int, int], Any], y: list, r: list) -> list:
    """x with U x = y for an upper triangular U given by its entries U(i, k), k > i, and the
    reciprocals r_i = 1 / U_ii of its diagonal."""
    n = len(y)
    x: list = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - U(i, k) * x[k]
        x[i] = s * r[i]
    return x


def inv_spd(A: ca.SX) -> ca.SX:
    """Inverse of a symmetric positive definite SX matrix by Cholesky, symmetric by
    construction (X = L^-T L^-1 with L^-1 written out; A is symmetrised first)."""
    n = A.shape[0]
    L, r, _ = cholesky_factor(0.5 * (A + A.T))
    Li: list[list] = [[0] * n for _ in range(n)]
    for j in range(n):
        Li[j][j] = r[j]
        for i in range(j + 1, n):
            s = 0
            for k in range(j, i):
                s = s - L[i][k] * Li[k][j]
            Li[i][j] = s * r[i]
    X = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i + 1):
            s = 0
            for k in range(i, n):
                s = s + Li[k][i] * Li[k][j]
            X[i, j] = s
            X[j, i] = s
    return X


def min_pivot(A: ca.SX) -> ca.SX:
    """The smallest pivot of :func:`cholesky_factor` of a symmetric SX matrix: > 0 iff A is
    positive definite. Where it is not, the first pivot <= 0 is exact and the later ones NaN
    (or -inf after a pivot 0), which ``fmin`` passes over, so the smallest is <= 0 (NaN where
    the first pivot is). Each ``fmin`` takes the new pivot first: C compiled before C99 has no
    ``fmin``, and CasADi's fallback ``x < y ? x : y`` then keeps the earlier finite value."""
    d = cholesky_factor(A)[2]
    out = d[0]
    for x in d[1:]:
        out = ca.fmin(x, out)
    return out


def solve_qr(A: ca.SX, B: ca.SX) -> ca.SX:
    """A^-1 B for a square invertible SX matrix A by its QR factorisation A = Q R (modified
    Gram-Schmidt, R with a positive diagonal), x = R^-1 y: one division per column of A
    (:func:`positive_reciprocal` of R_jj), no pivoting branch. y = Q^T B is formed as the
    factorisation treats A's columns, one projection after the other on what is left of each
    column of B (the error then grows with cond(A), not with cond(A)^2 as with the final Q)."""
    n = A.shape[0]
    cols = [[A[i, j] for i in range(n)] for j in range(n)]
    Q: list[list] = []
    R: list[list] = [[None] * n for _ in range(n)]
    r: list = [None] * n
    for j in range(n):
        v = cols[j]
        for k, q in enumerate(Q):  # v minus its components along the earlier columns (MGS)
            R[k][j] = dot(q, v)
            v = [vi - R[k][j] * qi for vi, qi in zip(v, q, strict=True)]
        r[j] = positive_reciprocal(ca.sqrt(dot(v, v)))
        Q.append([vi * r[j] for vi in v])
    out = []
    for c in range(B.shape[1]):
        b = [B[i, c] for i in range(n)]
        y: list = []
        for q in Q:
            y.append(dot(q, b))
            b = [bi - y[-1] * qi for bi, qi in zip(b, q, strict=True)]
        out.append(ca.vertcat(*_back_substitute(lambda i, k: R[i][k], y, r)))
    return ca.horzcat(*out)


def dot(a: list, b: list) -> ca.SX:
    """sum_i a_i b_i of two lists of SX (or numbers), summed in order."""
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        out = out + x * y
    return out


def solve3(A: ca.SX, b: ca.SX) -> ca.SX:
    """A^-1 b for a 3x3 SX matrix by the adjugate (for A near the identity)."""
    c0, c1, c2 = A[:, 0], A[:, 1], A[:, 2]
    r0, r1, r2 = ca.cross(c1, c2), ca.cross(c2, c0), ca.cross(c0, c1)
    det = ca.dot(c0, r0)
    return ca.vertcat(ca.dot(r0, b), ca.dot(r1, b), ca.dot(r2, b)) / det


def quat_mul(a: ca.SX, b: ca.SX) -> ca.SX:
    """Hamilton product of quaternions stored (x, y, z, w)."""
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_to_rotation(x: ca.SX, y: ca.SX, z: ca.SX, w: ca.SX) -> ca.SX:
    """Rotation matrix of the unit quaternion (x, y, z, w), Eigen's formula (as Pinocchio)."""
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def exp_coefficients(w: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """sin(t/2)/t, cos(t/2), (1 - cos t)/t^2, (t - sin t)/t^3 for t = |w|, series near 0
    (the exact branch never sees t = 0, so derivatives stay finite)."""
    t2 = ca.dot(w, w)
    small = t2 < EXP_SERIES_THRESHOLD
    t2s = ca.if_else(small, 1.0, t2)
    t = ca.sqrt(t2s)
    sh = ca.if_else(small, 0.5 - t2 / 48 + t2 * t2 / 3840, ca.sin(t / 2) / t)
    ch = ca.if_else(small, 1 - t2 / 8 + t2 * t2 / 384, ca.cos(t / 2))
    a = ca.if_else(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - ca.cos(t)) / t2s)
    b = ca.if_else(small, 1.0 / 6 - t2 / 120 + t2 * t2 / 5040, (t - ca.sin(t)) / (t2s * t))
    return sh, ch, a, b


def exp6(theta: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(translation (3), quaternion (4)) of the SE(3) exponential of the motion [rho; w]."""
    rho, w = theta[0:3], theta[3:6]
    sh, ch, a, b = exp_coefficients(w)
    wxr = ca.cross(w, rho)
    t = rho + a * wxr + b * ca.cross(w, wxr)
    return t, ca.vertcat(sh * w, ch)
