"""The compiled backend of :class:`eelume.sim.integrator.RKMK4`: a whole RKMK4 step as ONE call.

:class:`CompiledPlantStep` traces the scheme it is given -- the integrator's one
:func:`eelume.sim.integrator.rkmk4_step` (passed in, so that this module does not import the
integrator that imports it) -- with CasADi MX: the stage configurations are
:func:`symbolic_integrate` (q_k, theta), the tangent rates :func:`symbolic_tangent_rate`
(theta, v) and the accelerations the model's symbolic zeta_dot = M^-1 (B u + tau - h) of
eq. (1) (``SymbolicDynamics.call_zeta_dot``), with the actuator commands u and the generalized
force tau held over the step (zero-order hold).
The one compiled function returns (q_{k+1}, v_{k+1}, B(q_{k+1})) so that the next allocation
needs no other call. The step is one MX function calling the SX dynamics four times, so the
generated C code holds the dynamics once.

The Lie-group parts are symbolic too: the free-flyer's integrate is q_0 exp6(theta) (position
p_0 + R_0 V(w) rho, quaternion q_0 (x) exp(w / 2), first-order renormalised as Pinocchio does)
and its dIntegrate_dv is the right Jacobian of exp6, obtained by differentiating that map
(:func:`eelume.symbolic_linalg.exp6`). Revolute / prismatic joints add theta.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from eelume.codegen import BufferedFunction, memo
from eelume.errors import ModelFileError
from eelume.library_index import LazyLibrary
from eelume.model.vehicle import VehicleModel
from eelume.parameters import type_identity
from eelume.symbolic_linalg import exp6, quat_mul, quat_to_rotation, solve3

__all__ = [
    "CompiledPlantStep",
    "compiled_plant_step",
    "symbolic_integrate",
    "symbolic_tangent_rate",
]

Scheme = Callable[..., tuple[Any, Any]]
"""``scheme(integrate, tangent_rate, acceleration, q, v, dt) -> (q_next, v_next)``."""


def _joint_kinds(model: pin.Model) -> list[tuple[int, int, str]]:
    """(idx_q, idx_v, "ff" | "rub" | "add") per joint: free flyer, unbounded revolute
    ((cos, sin) pair), or a joint whose configuration adds theta."""
    out = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        kind = jm.shortname()
        if kind == "JointModelFreeFlyer":
            out.append((jm.idx_q, jm.idx_v, "ff"))
        elif kind.startswith("JointModelRUB"):
            out.append((jm.idx_q, jm.idx_v, "rub"))
        elif kind.startswith(("JointModelR", "JointModelP")):
            out.append((jm.idx_q, jm.idx_v, "add"))
        else:
            raise ModelFileError(
                f"compiled RKMK4 step: joint {model.names[j]!r} has the unsupported type {kind}"
            )
    return out


def symbolic_integrate(model: pin.Model, q0: ca.SX, theta: ca.SX) -> ca.SX:
    """pin.integrate(model, q0, theta) as SX."""
    parts = []
    for iq, iv, kind in _joint_kinds(model):
        if kind == "ff":
            p0, quat0 = q0[iq : iq + 3], q0[iq + 3 : iq + 7]
            t, dq = exp6(theta[iv : iv + 6])
            R0 = quat_to_rotation(quat0[0], quat0[1], quat0[2], quat0[3])
            quat = quat_mul(quat0, dq)
            quat = ca.if_else(ca.dot(quat, quat0) < 0, -quat, quat)
            quat = quat * (3 - ca.dot(quat, quat)) / 2
            parts += [(iq, p0 + ca.mtimes(R0, t)), (iq + 3, quat)]
        elif kind == "rub":
            c, s, th = q0[iq], q0[iq + 1], theta[iv]
            out = ca.vertcat(c * ca.cos(th) - s * ca.sin(th), s * ca.cos(th) + c * ca.sin(th))
            parts.append((iq, out * (3 - ca.dot(out, out)) / 2))
        else:
            parts.append((iq, q0[iq] + theta[iv]))
    q = ca.SX.zeros(q0.shape[0], 1)
    for iq, expr in parts:
        q[iq : iq + expr.shape[0]] = expr
    return q


def symbolic_tangent_rate(model: pin.Model, theta: ca.SX, v: ca.SX) -> ca.SX:
    """dIntegrate_dv(q0, theta)^-1 v as SX (:meth:`PinocchioLieGroup.tangent_rate
    <eelume.sim.integrator.PinocchioLieGroup.tangent_rate>`; independent of q0)."""
    out = ca.SX(v)
    for _iq, iv, kind in _joint_kinds(model):
        if kind != "ff":
            continue
        th = ca.SX.sym("th", 6)
        t, quat = exp6(th)
        R = quat_to_rotation(quat[0], quat[1], quat[2], quat[3])
        conj = ca.vertcat(-quat[0], -quat[1], -quat[2], quat[3])
        dq = ca.jacobian(quat, th[3:6])  # 4 x 3
        A3 = ca.horzcat(*[2 * quat_mul(conj, dq[:, k])[0:3] for k in range(3)])
        top = ca.mtimes(R.T, ca.jacobian(t, th))  # 3 x 6
        f = ca.Function("jr", [th], [top[:, 0:3], top[:, 3:6], A3])
        A, Q, A3e = f(theta[iv : iv + 6])
        vl, vw = v[iv : iv + 3], v[iv + 3 : iv + 6]
        rw = solve3(A3e, vw)
        rl = solve3(A, vl - ca.mtimes(Q, rw))
        out[iv : iv + 3] = rl
        out[iv + 3 : iv + 6] = rw
    return out


class CompiledPlantStep:
    """The RKMK4 step of a compiled-backend ``plant`` as one compiled call (module doc).

    ``step(q, v, u, tau, dt) -> (q_next, v_next, B(q_next))`` with u (n_u,) and tau (nv,) held
    (None: zero); ``actuator_matrix(q)``. ``scheme``: the integrator's
    :func:`~eelume.sim.integrator.rkmk4_step`, traced once. Built with the plant's ``build``;
    the build used is :attr:`build`. Obtain it with :func:`compiled_plant_step` (one per plant
    object). Not re-entrant.
    """

    def __init__(self, plant: VehicleModel, scheme: Scheme) -> None:
        self.nq, self.nv, self.n_u = plant.nq, plant.nv, plant.n_u
        key = ("RKMK4", plant.structure(), plant.build, *type_identity(scheme))
        self._key = key
        self._plant = weakref.ref(plant)  # plant -> this step is a weak map (_STEPS)
        self._scheme = scheme
        # the libraries of this structure, found without a trace where a process compiled them
        self._step_library = LazyLibrary(
            lambda link: [self.symbolic["step"]], plant.build, what="RKMK4", key=key
        )
        self._B_library = LazyLibrary(
            lambda link: [self._traced_plant().symbolic().functions()["actuator_matrix"]],
            plant.build,
            what="actuator matrix",
            key=("actuator matrix", plant.structure(), plant.build),
        )
        #: the plant's numbers, the step's input ``p`` (written once)
        self.parameters = plant.parameter_vector()
        self._step_call: BufferedFunction | None = None
        self._B_call: BufferedFunction | None = None

    @property
    def build(self) -> str:
        """The build used ("codegen", "jit", "function"; compiled now if not yet)."""
        return self._step_library.get().build

    @property
    def symbolic(self) -> dict[str, ca.Function]:
        """The traced step: ``"step"`` (q, v, u, tau, dt, p) -> (q_next, v_next, B_T_next),
        ``"integrate"``, ``"tangent_rate"`` (traced on first use, once per structure)."""
        return memo(self._key, lambda: self._make(self._traced_plant(), self._scheme))

    def _traced_plant(self) -> VehicleModel:
        plant = self._plant()
        if plant is None:  # pragma: no cover - the plant holds this step (_STEPS)
            raise ModelFileError("the plant of this RKMK4 step no longer exists")
        return plant

    def _calls(self) -> tuple[BufferedFunction, BufferedFunction]:
        """The step and B(q) on this object's buffers, each compiled on first use (a fused
        closed loop traces ``symbolic`` into its own library and needs only B(q0), a small
        library of its own)."""
        if self._step_call is None:
            self._step_call = BufferedFunction(self._step_library.get().function)
            self._step_call.args[5][:] = self.parameters
        return self._step_call, self._B()

    def _B(self) -> BufferedFunction:
        if self._B_call is None:
            self._B_call = BufferedFunction(self._B_library.get().function)
        return self._B_call

    @staticmethod
    def _make(plant: VehicleModel, scheme: Scheme) -> dict[str, ca.Function]:
        nq, nv, n_w = plant.nq, plant.nv, max(plant.n_u, 1)
        pm = plant.model
        sd = plant.symbolic()
        q0s, ths, vs = ca.SX.sym("q0", nq), ca.SX.sym("th", nv), ca.SX.sym("v", nv)
        integ = ca.Function("integrate", [q0s, ths], [symbolic_integrate(pm, q0s, ths)])
        rate = ca.Function("tangent_rate", [ths, vs], [symbolic_tangent_rate(pm, ths, vs)])
        symbolic = {"integrate": integ, "tangent_rate": rate}
        q, v = ca.MX.sym("q", nq), ca.MX.sym("v", nv)
        u, tau, dt = ca.MX.sym("u", n_w), ca.MX.sym("tau", nv), ca.MX.sym("dt")
        p = ca.MX.sym("p", sd.params.layout.size)
        q_next, v_next = scheme(
            lambda q0, theta: integ(q0, theta),
            lambda q0, theta, vel: rate(theta, vel),
            lambda s, qs, vs_: sd.call_zeta_dot(qs, vs_, u, tau, p),
            q,
            v,
            dt,
        )
        B_fun = sd.functions()["actuator_matrix"]
        step = ca.Function(
            "rkmk4_step",
            [q, v, u, tau, dt, p],
            [q_next, v_next, B_fun(q_next)],
            ["q", "v", "u", "tau", "dt", "p"],
            ["q_next", "v_next", "B_T_next"],
        )
        symbolic["step"] = step
        return symbolic

    def step(
        self,
        q: np.ndarray,
        v: np.ndarray,
        u: np.ndarray | None,
        tau: np.ndarray | None,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One RKMK4 step with u and tau held: (q_next, v_next, B(q_next)) as fresh arrays."""
        f = self._calls()[0]
        a = f.args
        a[0][:] = q
        a[1][:] = v
        a[2][:] = 0.0 if u is None or not self.n_u else u  # (one zero entry without actuators)
        a[3][:] = 0.0 if tau is None else tau
        a[4][0] = dt
        f()
        B = f.res[2].reshape(self.nv, -1)[:, : self.n_u].copy()
        return f.res[0].copy(), f.res[1].copy(), B

    def actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q) (nv, n_u)."""
        f = self._B()
        f.args[0][:] = q
        f()
        return f.res[0].reshape(self.nv, -1)[:, : self.n_u].copy()


_STEPS: weakref.WeakKeyDictionary[VehicleModel, CompiledPlantStep] = weakref.WeakKeyDictionary()


def compiled_plant_step(plant: VehicleModel, scheme: Scheme) -> CompiledPlantStep:
    """The :class:`CompiledPlantStep` of ``plant`` and ``scheme``, built once per plant object (then
    shared by every integrator and simulator of it)."""
    step = _STEPS.get(plant)
    if step is None:
        step = _STEPS[plant] = CompiledPlantStep(plant, scheme)
    return step
