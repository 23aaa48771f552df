"""The terms of the model's eq. (1) for the Eelume at one state.

    M(q) zeta_dot + C(q, zeta) zeta + D_L zeta + d_N + g(q) = B u + tau_ext

Prints the mass matrix (rigid body + added mass), the Coriolis, damping, restoring and
thruster terms at a bent pose, moving forward with every joint turning, and checks two
properties the controller relies on: M is symmetric positive definite and Mdot - 2C is
skew-symmetric.

Run: ``python examples/model_terms.py``
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from eelume.model import VehicleModel


def main() -> None:
    np.set_printoptions(precision=3, suppress=True, linewidth=110)
    plant = VehicleModel.eelume()  # full hydrodynamics (added mass, drag, buoyancy)
    print(f"{plant.name}: nq = {plant.nq}, nv = {plant.nv}, actuators {plant.n_u}")

    q = plant.neutral()  # straight, base at the origin: q = [p, quaternion (x, y, z, w), theta]
    q[7:] = np.radians([0, 20, 0, -20, 0, 20, 0, -20])  # bend the joints
    v = np.zeros(plant.nv)  # v = zeta: body-fixed base twist, then joint rates
    v[0] = 0.5  # 0.5 m/s forward
    v[6:] = 0.2  # every joint at 0.2 rad/s
    terms = plant.terms(q, v)  # every term of eq. (1) in one pass

    M = terms.M
    print("M (base block, body-fixed [v; w]), rigid body + added mass:")
    print(M[:6, :6])
    print(f"surge mass: rigid body {terms.M_RB[0, 0]:.2f} kg, with added mass {M[0, 0]:.2f} kg")
    print("C zeta   =", terms.C @ v)
    print("D_L zeta =", terms.D_L @ v)
    print("d_N      =", terms.d_N)
    print("g        =", terms.g, "(gravity and buoyancy)")
    print(f"B: {terms.B.shape[0]} x {terms.B.shape[1]} ({len(plant.thruster_names)} thrusters)")

    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0, "M must be SPD"
    # Mdot - 2C is skew-symmetric: Mdot by a central difference along the motion
    h = 1e-6
    Mdot = (
        plant.terms(pin.integrate(plant.model, q, h * v), v).M
        - plant.terms(pin.integrate(plant.model, q, -h * v), v).M
    ) / (2 * h)
    S = Mdot - 2 * terms.C
    skew = np.abs(S + S.T).max() / max(np.abs(Mdot).max(), np.abs(terms.C).max())
    print(f"M SPD: smallest eigenvalue {np.linalg.eigvalsh(M).min():.3g}; ", end="")
    print(f"max |S + S^T| / max(|Mdot|, |C|) = {skew:.1e} (S = Mdot - 2C)")
    assert skew < 1e-5, skew


if __name__ == "__main__":
    main()
