"""Per-link hydrodynamic forces, batched over links (docs/model.md).

Every function works on K links at once: body twists ``nu`` of shape (K, 6), ordered
[u v w p q r] in each link's LOCAL frame about its origin (m/s, rad/s). Forces are wrenches
[f; m] in the same frame (N, N m). The generalized forces follow by J_k^T (J_k: the LOCAL frame
Jacobian of link k), which :mod:`eelume.model.vehicle` assembles.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "coriolis_6",
    "crossflow_gauss_points",
    "cylinder_nonlinear_drag",
    "quadratic_drag",
    "skew",
]


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrices S(a) with S(a) b = a x b, for a of shape (..., 3)."""
    s = np.zeros((*a.shape[:-1], 3, 3))
    s[..., 0, 1], s[..., 0, 2] = -a[..., 2], a[..., 1]
    s[..., 1, 0], s[..., 1, 2] = a[..., 2], -a[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -a[..., 1], a[..., 0]
    return s


def coriolis_6(mass: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Fossen's skew-symmetric Coriolis matrix of a 6x6 inertia (rigid body or added mass).

    With a = M nu = [a1; a2]: C(nu) = [[0, -S(a1)], [-S(a1), -S(a2)]], so that
    C(nu) nu = -ad_nu^T M nu (the force cross product nu x* M nu) and C(nu) = -C(nu)^T.
    ``mass``: (K, 6, 6); ``nu``: (K, 6); returns (K, 6, 6).
    """
    a = np.einsum("kij,kj->ki", mass, nu)
    s1, s2 = skew(a[:, :3]), skew(a[:, 3:])
    c = np.zeros((nu.shape[0], 6, 6))
    c[:, :3, 3:] = -s1
    c[:, 3:, :3] = -s1
    c[:, 3:, 3:] = -s2
    return c


def crossflow_gauss_points(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (n points, exact for degree 2n - 1)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return (x + 1) / 2, w / 2


def cylinder_nonlinear_drag(
    nu: np.ndarray,
    length: np.ndarray,
    radius: np.ndarray,
    cd_surge: np.ndarray,
    cd_roll: np.ndarray,
    cd_cross: np.ndarray,
    rho: float,
    nodes: np.ndarray,
    weights: np.ndarray,
) -> np.ndarray:
    """Nonlinear drag wrench ON K slender cylinders (docs/model.md, "Nonlinear part"), (K, 6).

    surge X = -1/2 rho pi r^2 Cd_surge |u| u; roll K = -1/2 rho pi l r^4 Cd_roll |p| p;
    crossflow with s(x) = sqrt((v + x r)^2 + (w - x q)^2), x in [0, l] from the proximal end:
    Y = -c INT s (v + x r), Z = -c INT s (w - x q), M = -c INT s (x q - w) x,
    N = -c INT s (v + x r) x, c = rho r Cd_cross [N s^2/m^4].
    s(x)^2 is a quadratic in x whose minimum may fall inside the link, where s has a kink
    when the local crossflow vanishes; the integral is split there and each smooth piece is
    integrated by Gauss-Legendre (``nodes``, ``weights`` on [0, 1]).
    """
    u, v, w, p, q, r = (nu[:, i] for i in range(6))
    out = np.zeros_like(nu)
    out[:, 0] = -0.5 * rho * np.pi * radius**2 * cd_surge * np.abs(u) * u
    out[:, 3] = -0.5 * rho * np.pi * length * radius**4 * cd_roll * np.abs(p) * p
    # split point: argmin of (v + x r)^2 + (w - x q)^2 on [0, l]
    a2 = r * r + q * q
    with np.errstate(divide="ignore", invalid="ignore"):
        x_min = np.where(a2 > 0, -(v * r - w * q) / np.where(a2 > 0, a2, 1.0), 0.0)
    x_split = np.clip(x_min, 0.0, length)
    # two pieces [0, x_split] and [x_split, l]: nodes (K, 2n), weights scaled by piece length
    lo = np.stack([np.zeros_like(length), x_split], axis=1)  # (K, 2)
    hi = np.stack([x_split, length], axis=1)
    span = hi - lo
    x = (lo[:, :, None] + span[:, :, None] * nodes[None, None, :]).reshape(len(nu), -1)
    wx = (span[:, :, None] * weights[None, None, :]).reshape(len(nu), -1)
    vy = v[:, None] + x * r[:, None]
    vz = w[:, None] - x * q[:, None]
    s = np.sqrt(vy * vy + vz * vz)
    c = rho * radius * cd_cross
    fy = np.sum(wx * s * vy, axis=1)
    fz = np.sum(wx * s * vz, axis=1)
    out[:, 1] = -c * fy
    out[:, 2] = -c * fz
    out[:, 4] = c * np.sum(wx * s * vz * x, axis=1)
    out[:, 5] = -c * np.sum(wx * s * vy * x, axis=1)
    return out


def quadratic_drag(coefficients: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Diagonal quadratic drag wrench ON K links: -diag(d) |nu| nu, (K, 6)."""
    return -coefficients * np.abs(nu) * nu
