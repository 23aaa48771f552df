"""The task stack: an ordered priority list of tasks evaluated in one compiled CasADi call.

``TaskStack(model, tasks)`` checks sum m_i = nv (paper Assumption 2), builds the symbolic
kinematics once, differentiates every task (x_i, J_i, Jdot_i, Jdot_i zeta; paper eq. (4)-(6),
see :mod:`tasks.derivatives`) and compiles ONE casadi.Function of (q, zeta) for all of them.
``stack.evaluate(q, v)`` returns a :class:`StackState`.

Conventions: q is Pinocchio's configuration (free-flyer: world position, quaternion x, y, z, w);
v = zeta is Pinocchio's velocity (free-flyer: body-fixed = LOCAL twist [v; w], then joint
rates). J_i maps zeta to x_dot_i; positions are world coordinates, so J_i of a position task
is the linear part of Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import casadi as ca
import numpy as np
import pinocchio as pin

from eelume.codegen import DEFAULT_FLAGS, Compiled, compile_functions
from eelume.errors import ShapeError, StateError, TaskError
from tasks.base import Task
from tasks.kinematics import SymbolicKinematics

__all__ = ["StackState", "TaskStack"]

#: Tolerance on | |quaternion| - 1 | and | cos^2 + sin^2 - 1 | in evaluate(); normalise q
#: (pin.normalize) after integrating if it drifts.
UNIT_NORM_TOL = 1e-6


@dataclass(frozen=True)
class StackState:
    """All task quantities of one (q, zeta), in priority order.

    ``x[i]`` (m_i,), ``J[i]`` (m_i, nv), ``Jdot[i]`` (m_i, nv), ``Jdot_v[i]`` (m_i,) for task i;
    ``x_all`` (sum m_i,), ``J_all`` / ``Jdot_all`` (sum m_i, nv), ``Jdot_v_all`` (sum m_i,) are
    the same stacked (``J_all`` = J^aug_r of the paper). The per-task arrays are views of the
    stacked ones (read-only).
    """

    x: list[np.ndarray]
    J: list[np.ndarray]
    Jdot: list[np.ndarray]
    Jdot_v: list[np.ndarray]
    x_all: np.ndarray
    J_all: np.ndarray
    Jdot_all: np.ndarray
    Jdot_v_all: np.ndarray


class TaskStack:
    """Ordered priority list of tasks (index 0 = highest priority, paper level 1).

    Args:
        model: ``pin.Model`` of the robot.
        tasks: the tasks in priority order; names must be unique.
        require_full_rank_dims: check sum m_i == nv (paper Assumption 2); TaskError listing
            every task's name and size otherwise.
        build: "auto" (default: generated C code if a compiler works, else plain function,
            logged), "function", "codegen" or "jit"; see :mod:`eelume.codegen`.
        flags: C compiler flags of the codegen/jit builds (None:
            :func:`eelume.codegen.default_flags`).
        unit_norm_tol: tolerance of :meth:`evaluate` on the norm of quaternions and (cos, sin)
            pairs.

    :meth:`evaluate` reuses preallocated input/output buffers: a stack is not re-entrant (use
    one stack per thread).
    """

    def __init__(
        self,
        model: pin.Model,
        tasks: Sequence[Task],
        require_full_rank_dims: bool = True,
        *,
        build: str = "auto",
        flags: tuple[str, ...] | None = DEFAULT_FLAGS,
        unit_norm_tol: float = UNIT_NORM_TOL,
    ) -> None:
        if not isinstance(model, pin.Model):
            raise TaskError(
                f"TaskStack: model must be a pinocchio.Model, got {type(model).__name__}"
            )
        tasks = list(tasks)
        if not tasks:
            raise TaskError("TaskStack: the task list is empty")
        for k, t in enumerate(tasks):
            if not isinstance(t, Task):
                raise TaskError(
                    f"TaskStack: element {k} of tasks is a {type(t).__name__}, not a Task"
                )
        names = [t.name for t in tasks]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise TaskError(f"TaskStack: task names must be unique, repeated: {dup}")
        dims = [t.dim for t in tasks]
        listing = ", ".join(f"{t.name} ({t.dim})" for t in tasks)
        if require_full_rank_dims and sum(dims) != model.nv:
            raise TaskError(
                f"TaskStack: the task dimensions sum to {sum(dims)} but the model has nv = "
                f"{model.nv} (paper Assumption 2 needs sum m_i = nv); tasks: {listing}"
            )
        if not unit_norm_tol > 0:
            raise TaskError(f"TaskStack: unit_norm_tol must be > 0, got {unit_norm_tol!r}")
        self.unit_norm_tol = float(unit_norm_tol)
        self.model = model
        self.tasks: list[Task] = tasks
        self.names: list[str] = names
        self.dims: list[int] = dims
        offsets = np.cumsum([0, *dims])
        self.slices: list[slice] = [slice(int(a), int(b)) for a, b in itertools.pairwise(offsets)]
        self.dim = int(offsets[-1])
        self.nq, self.nv = int(model.nq), int(model.nv)

        self.kinematics = kin = SymbolicKinematics(model)
        parts = [t.derivatives(kin) for t in tasks]
        x = ca.vertcat(*[p.x for p in parts])
        J = ca.vertcat(*[p.J for p in parts])
        Jdot = ca.vertcat(*[p.Jdot for p in parts])
        Jdot_v = ca.vertcat(*[p.Jdot_v for p in parts])
        # J and Jdot are returned transposed: CasADi is column-major, so the (nv x M) buffer is
        # exactly the row-major (M x nv) numpy array.
        self.symbolic = ca.Function(
            "task_stack",
            [kin.q, kin.v],
            [ca.densify(x), ca.densify(J.T), ca.densify(Jdot.T), ca.densify(Jdot_v)],
            ["q", "v"],
            ["x", "J_T", "Jdot_T", "Jdot_v"],
        )
        self._compiled: Compiled = compile_functions(self.symbolic, build, flags, what="TaskStack")
        self._unit_blocks = _unit_norm_blocks(model)
        self._setup_buffer()

    # ------------------------------------------------------------------ info
    @property
    def build(self) -> str:
        """The build in use ("function", "codegen" or "jit"), see :mod:`eelume.codegen`."""
        return self._compiled.build

    @property
    def fallback_reason(self) -> str:
        """Why "auto" fell back to the plain function ("" if it did not)."""
        return self._compiled.fallback_reason

    @property
    def function(self) -> ca.Function:
        """The evaluated casadi.Function (q, v) -> (x, J^T, Jdot^T, Jdot_v)."""
        return self._compiled.function

    def structure(self) -> str:
        """A digest of the stack's symbolic function (its serialised expression graph): two
        stacks with the same digest compute the same x, J, Jdot, so compiled controllers share
        their code (:mod:`controllers.parameters`)."""
        key = self.__dict__.get("_structure")
        if key is None:
            digest = hashlib.sha256(self.symbolic.serialize().encode()).hexdigest()[:24]
            key = self._structure = digest
        return key

    def __repr__(self) -> str:
        listing = ", ".join(f"{n} ({d})" for n, d in zip(self.names, self.dims, strict=True))
        return f"TaskStack([{listing}], nv={self.nv}, build={self.build!r})"

    # ------------------------------------------------------------------ evaluation
    def _setup_buffer(self) -> None:
        M, nv = self.dim, self.nv
        self._q_in = np.zeros(self.nq)
        self._v_in = np.zeros(nv)
        # one flat output block [x | J | Jdot | Jdot_v] so that a state costs a single copy
        self._flat = np.zeros(2 * M + 2 * M * nv)
        self._out = self._views(self._flat)
        self._buffer: Any = None  # casadi.FunctionBuffer (its stubs want a size argument)
        self._call: Callable[[], None] | None = None
        try:
            buf, call = cast(Any, self.function.buffer())
            buf.set_arg(0, self._q_in.data)
            buf.set_arg(1, self._v_in.data)
            for k, arr in enumerate(self._out):
                buf.set_res(k, arr.data)
            self._buffer, self._call = buf, call
        except (AttributeError, NotImplementedError, RuntimeError, TypeError):
            self._buffer, self._call = None, None

    def _views(self, flat: np.ndarray) -> tuple[np.ndarray, ...]:
        M, nv = self.dim, self.nv
        a, b, c = M, M + M * nv, M + 2 * M * nv
        return flat[:a], flat[a:b].reshape(M, nv), flat[b:c].reshape(M, nv), flat[c:]

    def _raw(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Evaluate into a fresh flat array [x | J (row-major) | Jdot | Jdot_v]."""
        if self._call is not None:
            self._q_in[:] = q
            self._v_in[:] = v
            self._call()
            return self._flat.copy()
        res = self.function(q, v)
        x, JT, JdT, Jdv = (np.asarray(r, dtype=float) for r in res)
        return np.concatenate([x.ravel(), JT.ravel("F"), JdT.ravel("F"), Jdv.ravel()])

    def evaluate(self, q: np.ndarray, v: np.ndarray) -> StackState:
        """x, J, Jdot and Jdot zeta of every task at configuration q (nq,) and velocity v (nv,).

        ShapeError for wrong shapes; StateError for non-finite entries or a quaternion /
        (cos, sin) pair whose norm is off 1 by more than ``unit_norm_tol``. The returned
        arrays are fresh (read-only) copies, later calls do not overwrite them.
        """
        q, v = self.check_state(q, v)
        flat = self._raw(q, v)
        flat.flags.writeable = False
        x_all, J_all, Jdot_all, Jdot_v_all = self._views(flat)
        sl = self.slices
        return StackState(
            x=[x_all[s] for s in sl],
            J=[J_all[s] for s in sl],
            Jdot=[Jdot_all[s] for s in sl],
            Jdot_v=[Jdot_v_all[s] for s in sl],
            x_all=x_all,
            J_all=J_all,
            Jdot_all=Jdot_all,
            Jdot_v_all=Jdot_v_all,
        )

    def check_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) as float arrays, checked as :meth:`evaluate` checks them: ShapeError for wrong
        shapes; StateError for non-finite entries or a quaternion / (cos, sin) pair whose norm
        is off 1 by more than ``unit_norm_tol``. Every backend of the controller calls it."""
        q = self._check_vector(q, self.nq, "q")
        v = self._check_vector(v, self.nv, "v")
        self.check_unit_norms(q)
        return q, v

    @property
    def unit_norm_blocks(self) -> tuple[tuple[int, int, str], ...]:
        """(start, stop, joint name) of every block of q that :meth:`check_unit_norms` checks
        (quaternions, (cos, sin) pairs), e.g. for a compiled caller that folds the check in."""
        return tuple(self._unit_blocks)

    def check_unit_norms(self, q: np.ndarray) -> None:
        """StateError if a quaternion / (cos, sin) pair of q (a float array of shape (nq,))
        has a norm off 1 by more than ``unit_norm_tol`` (the last check of
        :meth:`check_state`, for callers that have checked shape and finiteness)."""
        for lo, hi, jname in self._unit_blocks:
            block = q[lo:hi]
            norm = math.sqrt(float(block @ block))
            if abs(norm - 1.0) > self.unit_norm_tol:
                raise StateError(
                    f"TaskStack.evaluate: q[{lo}:{hi}] of joint {jname!r} must have unit norm "
                    f"(tolerance {self.unit_norm_tol:g}), got {norm:.12g}; normalise q "
                    f"(pin.normalize)"
                )

    def errors(self, x: Sequence[np.ndarray], x_d: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Per-task errors x~_i = task_i.error(x_i, x_d_i) in physical units."""
        if len(x) != len(self.tasks) or len(x_d) != len(self.tasks):
            raise ShapeError(
                f"TaskStack.errors: need {len(self.tasks)} task values and desired values, "
                f"got {len(x)} and {len(x_d)}"
            )
        return [t.error(a, b) for t, a, b in zip(self.tasks, x, x_d, strict=True)]

    @staticmethod
    def _check_vector(value: object, n: int, what: str) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"TaskStack.evaluate: {what} must be a float array ({n},)") from exc
        if arr.shape != (n,):
            raise ShapeError(f"TaskStack.evaluate: {what} must have shape ({n},), got {arr.shape}")
        finite = np.isfinite(arr)
        if not finite.all():
            bad = np.flatnonzero(~finite).tolist()
            raise StateError(f"TaskStack.evaluate: {what} has non-finite entries at {bad}")
        return arr


def _unit_norm_blocks(model: pin.Model) -> list[tuple[int, int, str]]:
    blocks = []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        kind = joint.shortname()
        if kind == "JointModelFreeFlyer":
            blocks.append((joint.idx_q + 3, joint.idx_q + 7, model.names[jid]))
        elif kind.startswith("JointModelRUB"):
            blocks.append((joint.idx_q, joint.idx_q + 2, model.names[jid]))
    return blocks
