"""A six-axis force/torque sensor at a frame (e.g. the end-effector's wrist): the internal wrench
that the robot's distal part puts on its mount.

The sensor at frame S is mounted on the joint j that moves S (``model.frames[S].parentJoint``):
everything that joint moves -- the body of S's link, with the fixed links merged into it, and
every joint and body beyond (Pinocchio's subtree of j) -- is DISTAL. It reports the wrench the
distal part exerts on the proximal side, reduced to S's origin and expressed in S's LOCAL axes
(as a real F/T sensor does):

    W_S = -X_S^*(f_j),   f_j = sum_{k distal} ( s (I_k a_k + v_k x* I_k v_k) - I_k a_g
                                                - w_k - f_c,k - f_t,k )          [N; N m]

f_j the spatial force that joint j transmits from its parent into the subtree (the backward
pass of Pinocchio's RNEA, :func:`pinocchio.rnea` with external forces, in the joint's frame;
X_S^* moves it to S). Per distal body k: v_k, a_k its spatial velocity and acceleration at the
plant's acceleration a = zeta_dot, I_k its rigid-body inertia, s the plant's ``inertia_scale``,
a_g gravity; w_k the hydrostatic and hydrodynamic wrench of its links
(:meth:`~eelume.model.vehicle.VehicleModel.link_wrenches`: buoyancy, added mass, linear
damping, nonlinear drag, current), f_c,k the wrenches of the sensor's contacts on it
(:mod:`eelume.sim.contact`) and f_t,k the thrust of its thrusters. So

    W_S = R_S^T sum_c [f_c; m_c + (p_c - p_S) x f_c]  +  W_distal,

the contacts' wrench at S plus the weight in water, hydrodynamic loads and minus the inertial
forces of the distal links; the joint torques inside the subtree are internal and cancel, the
torque of joint j itself is transmitted (it is part of f_j). :meth:`ForceTorqueSensor.wrench`
computes it at a given acceleration; :meth:`ForceTorqueSensor.contact_wrench` is the first
term alone.

A contact the sensor is to measure must act on the distal part: a sensor whose mount is not on
the path from the root to a contact's link is refused by name (ParameterError). The sensor
measures the contacts it is given: list every contact on the distal part. The generalized
force of the MEASURED wrench,

    tau^_ext = J_S^T W_meas,    J_S the sensor frame's LOCAL Jacobian (6 x nv),

(:meth:`ForceTorqueSensor.generalized_force`, the controller's external-force feedback of
Remark 4, docs/control.md section 10) is J_c^T W_c + J_S^T W_distal: the contacts' exact
generalized force plus that of the distal loads, provided the contacts act on the sensor's own
body; with a joint between S and a contact J_S^T has no component on it, and
:meth:`~ForceTorqueSensor.generalized_force` refuses by name.

The acceleration: the sensor is SAMPLED once per simulation step at the true state, before the
controller is (:class:`~eelume.sim.contact.Interaction`, the simulator's ``tau_ext``, whose
``record`` passes the actuators' input held until then, see :meth:`ForceTorqueSensor.sample`);
a = zeta_dot(q, v) of the plant under that input and the interaction's whole tau_ext, so the
reading at t_k is that of t_k^-, before the command computed at t_k acts (zero-order hold; with
``continuous=True`` control the command of the previous sample; at t = 0, before any command,
zero acceleration unless actuator dynamics give the actuators' state). Every reading the controller
sees is the latest sample (:meth:`ForceTorqueSensor.measure`; zero-order hold).

Measurement model of a sample, per component, seeded (``seed``):

    W_meas = y + bias + n,   n ~ N(0, std^2)   (``force_std`` [N], ``torque_std`` [N m])

    y: first-order low-pass T ydot = W - y of the true wrench, time constant
       T = 1 / (2 pi ``bandwidth``) [s], discretised exactly for the input held between samples
       (zero-order hold): y_k = y_{k-1} + (1 - exp(-(t_k - t_{k-1}) / T)) (W_{k-1} - y_{k-1});
       the sensor is at steady state before its first sample (y_0 = W_0); no bandwidth: y = W.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError, ParameterError, ShapeError
from eelume.model.vehicle import VehicleModel
from eelume.sim.contact import Contact

if TYPE_CHECKING:
    from eelume.sim.simulator import PlantState

__all__ = ["BiasTare", "ForceTorqueSensor", "free_of_plane"]


def _check(name: str, value: Any, unit: str, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))
    if not (ok and math.isfinite(value) and value >= 0 and (not allow_none or value > 0)):
        bound = "> 0" if allow_none else ">= 0"
        raise ParameterError(
            f"ForceTorqueSensor: {name} must be {bound} {unit} (a finite number), got {value!r}"
        )
    return float(value)


def joint_link(model: pin.Model, joint: int) -> str:
    """The name of the link that joint ``joint`` moves (the BODY frame it carries, the first one
    attached directly to the joint if several links are merged into its body)."""
    bodies = [f for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint == joint]
    direct = [f for f in bodies if model.frames[f.parentFrame].type == pin.FrameType.JOINT]
    chosen = direct or bodies
    return chosen[0].name if chosen else model.names[joint]


class ForceTorqueSensor:
    """Six-axis F/T sensor at ``frame`` of ``plant`` measuring ``contacts`` and the distal
    links' loads (module docstring).

    ``bias`` (6,) [N; N m] in the sensor's axes; ``force_std`` [N], ``torque_std`` [N m];
    ``bandwidth`` [Hz] (None: unfiltered); ``seed`` of the noise; ``name`` labels the log
    ``ft_<name>``. Attributes: ``joint`` (the mount, the index of the joint that moves the
    frame), ``link`` (the name of the link that joint moves), ``distal_joints`` (the subtree),
    ``joints_between`` (the joints between the mount and a contact's link).
    """

    def __init__(
        self,
        plant: VehicleModel,
        frame: str,
        contacts: Sequence[Contact],
        *,
        bias: Any = None,
        force_std: float = 0.0,
        torque_std: float = 0.0,
        bandwidth: float | None = None,
        seed: int = 0,
        name: str = "sensor",
    ) -> None:
        if not isinstance(plant, VehicleModel):
            raise ParameterError(
                "ForceTorqueSensor: plant must be an eelume.model.vehicle.VehicleModel (its "
                f"dynamics give the distal links' loads), got {type(plant).__name__}"
            )
        model = plant.model
        if not isinstance(frame, str) or not model.existFrame(frame):
            raise ModelFileError(f"ForceTorqueSensor: model {model.name!r} has no frame {frame!r}")
        self.contacts = list(contacts)
        if not self.contacts or not all(isinstance(c, Contact) for c in self.contacts):
            raise ParameterError(
                "ForceTorqueSensor: contacts must be a non-empty list of eelume.sim.contact."
                f"Contact, got {contacts!r}"
            )
        for c in self.contacts:
            if c.model is not model:
                raise ParameterError(
                    f"ForceTorqueSensor: contact {c.name!r} belongs to another model "
                    f"({c.model.name!r})"
                )
        self.plant, self.model, self.frame, self.name = plant, model, frame, str(name)
        self.frame_id = model.getFrameId(frame)
        self.data = model.createData()
        self.joint = int(model.frames[self.frame_id].parentJoint)
        if self.joint == 0:
            raise ParameterError(
                f"ForceTorqueSensor {self.name!r}: frame {frame!r} is fixed to the world (the "
                f"fixed base of model {model.name!r}): a sensor there would carry the whole "
                "robot's reaction, which is not modelled; mount it on a moving link"
            )
        self.link = joint_link(model, self.joint)
        self.distal_joints = tuple(int(j) for j in model.subtrees[self.joint])
        between: dict[str, list[str]] = {}
        for c in self.contacts:
            jc = int(model.frames[c.frame_id].parentJoint)
            if jc not in self.distal_joints:
                raise ParameterError(
                    f"ForceTorqueSensor {self.name!r} on link {self.link!r} (frame {frame!r}, "
                    f"mounted on joint {model.names[self.joint]!r}) cannot measure contact "
                    f"{c.name!r} on link {joint_link(model, jc)!r} (frame {c.frame!r}): the "
                    "sensor's mount is not on the path from the root to that link, so the "
                    "contact's load does not pass through it"
                )
            path = [int(j) for j in model.supports[jc]]
            between[c.name] = [model.names[j] for j in path[path.index(self.joint) + 1 :]]
        self.joints_between = between
        b = np.zeros(6) if bias is None else np.asarray(bias, dtype=float).reshape(-1)
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise ParameterError(f"ForceTorqueSensor: bias must be 6 finite numbers, got {bias!r}")
        self.bias = b
        std_f = _check("force_std", force_std, "N")
        std_m = _check("torque_std", torque_std, "N m")
        self.std = np.array([std_f] * 3 + [std_m] * 3, dtype=float)
        self.bandwidth = _check("bandwidth", bandwidth, "Hz", allow_none=True)
        self.time_constant = (
            None if self.bandwidth is None else 1.0 / (2.0 * math.pi * self.bandwidth)
        )
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ParameterError(f"ForceTorqueSensor: seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self._setup_distal()
        self.reset()

    def _setup_distal(self) -> None:
        """The RNEA model (inertias scaled by s, gravity by 1/s: its RNEA is s (I a + v x* I v)
        - I a_g) and the distal links and thrusters with their placements in their joints."""
        plant, model = self.plant, self.model
        s = plant.inertia_scale
        rnea = model.copy()
        for j in range(model.njoints):
            inertia = model.inertias[j]
            rnea.inertias[j] = pin.Inertia(s * inertia.mass, inertia.lever, s * inertia.inertia)
        rnea.gravity = pin.Motion(model.gravity.vector / s)
        self._rnea_model, self._rnea_data = rnea, rnea.createData()
        distal = set(self.distal_joints)

        def placed(frame_ids: Sequence[int]) -> list[tuple[int, int, pin.SE3]]:
            out = []
            for k, f in enumerate(frame_ids):
                j = int(model.frames[f].parentJoint)
                if j in distal:
                    out.append((k, j, model.frames[f].placement))
            return out

        self._links = placed(plant.link_frame_ids)
        self._link_indices = [k for k, _, _ in self._links]
        self._thrusters = placed(plant.thruster_frame_ids)
        self._placement = model.frames[self.frame_id].placement  # jMs

    def reset(self) -> None:
        """A fresh run: the generator re-seeded, the filter and the last sample forgotten."""
        self.rng = np.random.default_rng(self.seed)
        self._y: np.ndarray | None = None
        self._w: np.ndarray | None = None
        self._t: float | None = None
        self.last: np.ndarray | None = None

    def contact_wrench(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The sensor's contacts' wrench reduced to its origin, in its LOCAL axes (6,) [N; N m]:
        R_S^T [sum f_c; sum m_c + (p_c - p_S) x f_c] (the first term of the module's W_S)."""
        wrenches, points = [], []
        for c in self.contacts:
            W, _ = c.wrench(t, q, v)  # world axes at the contact frame's origin
            wrenches.append(W)
            points.append(c.data.oMf[c.frame_id].translation)  # (kinematics at q, just run)
        return self.at_sensor(q, wrenches, points)

    def at_sensor(
        self, q: np.ndarray, wrenches: Sequence[np.ndarray], points: Sequence[np.ndarray]
    ) -> np.ndarray:
        """World-axes wrenches [f; m] (6,) acting at world ``points`` (3,) [m], summed and
        reduced to the sensor's origin in its LOCAL axes at q (6,) [N; N m] (e.g. the logged
        ``contact_<name>`` at ``contact_<name>_point``)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        total = pin.Force.Zero()
        for W, p in zip(wrenches, points, strict=True):
            total += pin.Force(W[:3], W[3:] + pin.skew(p) @ W[:3])  # about the world origin
        return self.data.oMf[self.frame_id].actInv(total).vector

    def wrench(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        u: np.ndarray | None = None,
    ) -> np.ndarray:
        """The true reading W_S (6,) [N; N m], S's LOCAL axes (module docstring), at the state
        (q, v) with the plant's acceleration ``a`` (nv,) and the actuator commands ``u`` (n_u,;
        the thrusters' part pushes the distal links; None: no thrust). One RNEA pass."""
        plant, model = self.plant, self.model
        a = np.asarray(a, dtype=float)
        if a.shape != (model.nv,):
            raise ShapeError(
                f"ForceTorqueSensor {self.name!r}: acceleration a of shape {a.shape}, expected "
                f"({model.nv},)"
            )
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        if self._links:
            w = plant.link_wrenches(q, v, a, self._link_indices)
            for row, (_, j, jMf) in enumerate(self._links):
                fext[j] += jMf.act(pin.Force(w[row]))
        if u is not None and self._thrusters:
            u = np.asarray(u, dtype=float)
            if u.shape != (plant.n_u,):
                raise ShapeError(
                    f"ForceTorqueSensor {self.name!r}: actuator commands u of shape {u.shape}, "
                    f"expected ({plant.n_u},)"
                )
            for k, j, jMf in self._thrusters:  # thrust u_k along the thruster frame's x axis
                fext[j] += jMf.act(pin.Force(np.array([u[k], 0.0, 0.0]), np.zeros(3)))
        for c in self.contacts:
            W, _ = c.wrench(t, q, v)  # world axes at the contact frame's origin
            oMc = c.data.oMf[c.frame_id]
            j = model.frames[c.frame_id].parentJoint
            R = oMc.rotation
            fext[j] += model.frames[c.frame_id].placement.act(pin.Force(R.T @ W[:3], R.T @ W[3:]))
        pin.rnea(self._rnea_model, self._rnea_data, q, v, a, fext)
        return -self._placement.actInv(self._rnea_data.f[self.joint]).vector

    def acceleration(self, state: PlantState, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """The plant's zeta_dot (nv,) at ``state`` (its q, v) under the actuator commands
        ``state.u`` (n_u,; allocated, tau = B(q) u) or else the generalized force ``state.tau``
        (nv,; direct actuation; None: zero), and the external generalized force ``tau_ext``
        (nv,; None: none), eq. (1)."""
        plant, q, v, u, tau = self.plant, state.q, state.v, state.u, state.tau
        if u is not None:
            return plant.zeta_dot(q, v, u, tau_ext)
        return plant.forward_dynamics(q, v, np.zeros(plant.nv) if tau is None else tau, tau_ext)

    def sample(self, state: PlantState, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """Take one sample at ``state``: the true (t, q, v) with the actuators' input held
        until t (``state.u`` or ``state.tau``, as :meth:`acceleration`), and the whole external
        generalized force ``tau_ext`` on the robot (for the acceleration): :meth:`wrench` at
        that acceleration, then :meth:`measurement`. Without ``u`` and ``tau`` (the first sample
        of a run, the input before it unknown) the acceleration is taken as zero. Called once
        per simulation step (by :meth:`eelume.sim.contact.Interaction.record`); returns the
        reading (6,)."""
        if state.u is None and state.tau is None:
            a = np.zeros(self.model.nv)
        else:
            a = self.acceleration(state, tau_ext)
        t, q, v = state.t, state.q, state.v
        return self.measurement(t, self.wrench(t, q, v, a, state.u))

    def measurement(self, t: float, w: np.ndarray) -> np.ndarray:
        """The reading of the true wrench ``w`` (6,) sampled at time ``t``: low-pass, bias,
        noise (the module's measurement model); stored as :attr:`last` and returned (6,)."""
        w = np.asarray(w, dtype=float)
        if self._y is None or self._w is None or self.time_constant is None:
            y = w
        else:  # the input held over [t_{k-1}, t_k) is the previous sample's wrench
            elapsed = max(t - (t if self._t is None else self._t), 0.0)
            alpha = 1.0 - math.exp(-elapsed / self.time_constant)
            y = self._y + alpha * (self._w - self._y)
        self._y, self._w, self._t = y, w, float(t)
        noise = self.rng.standard_normal(6) * self.std if self.std.any() else np.zeros(6)
        self.last = y + self.bias + noise
        return self.last.copy()

    def measure(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The measured wrench (6,) a controller sees at (t, q, v): the latest :meth:`sample`
        (zero-order hold; the sensor must have been sampled)."""
        if self.last is None:
            raise ParameterError(
                f"ForceTorqueSensor {self.name!r} has not been sampled: it is sampled by the "
                "simulation, put it in the simulator's tau_ext Interaction(contacts, sensors=[...])"
            )
        return self.last.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J_S (6, nv), the sensor frame's LOCAL Jacobian at q; ParameterError naming the joints
        if one lies between the mount and a contact's link (J_S^T W_S would have no component
        on it: the measured generalized force would be wrong there)."""
        between = {c: j for c, j in self.joints_between.items() if j}
        if between:
            raise ParameterError(
                f"ForceTorqueSensor {self.name!r} on link {self.link!r}: joints {between} lie "
                "between its mount and the contacts' links, where J_S^T W_S has no component; "
                "its measured generalized force would be wrong there (mount the sensor on the "
                "contact's link)"
            )
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)

    def generalized_force(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau^_ext = J_S(q)^T W_meas (nv,) [N, N m], J_S the sensor frame's LOCAL Jacobian:
        the measured external generalized force, for ``controllers.ExternalForceFeedback``."""
        return self.jacobian(q).T @ self.measure(t, q, v)


FreePredicate = Callable[[float, np.ndarray, np.ndarray], bool]


def free_of_plane(
    model: pin.Model, frame: str, point: Any, normal: Any, margin: float
) -> FreePredicate:
    """``free(t, q, v)``: True while the origin of ``frame`` is more than ``margin`` [m] in
    front of the plane through ``point`` with outward ``normal`` (world): the controller's own
    map of a wall says the tool touches nothing (for :class:`BiasTare`)."""
    if not isinstance(frame, str) or not model.existFrame(frame):
        raise ModelFileError(f"free_of_plane: model {model.name!r} has no frame {frame!r}")
    p0 = np.asarray(point, dtype=float).reshape(-1)
    n = np.asarray(normal, dtype=float).reshape(-1)
    if p0.shape != (3,) or n.shape != (3,) or not np.linalg.norm(n) > 0:
        raise ParameterError("free_of_plane: point and normal must be 3-vectors, normal non-zero")
    _check("margin", margin, "m")
    n = n / np.linalg.norm(n)
    fid, data = model.getFrameId(frame), model.createData()

    def free(t: float, q: np.ndarray, v: np.ndarray) -> bool:
        pin.framesForwardKinematics(model, data, q)
        return bool(n @ (data.oMf[fid].translation - p0) > margin)

    return free


class BiasTare:
    """A sensor's constant bias estimated in free motion and removed (the bias-robust source
    of Remark 4 (b), docs/control.md section 10).

    While ``free(t, q, v)`` (the controller's belief that the tool touches nothing, e.g.
    :func:`free_of_plane`) every new measurement (one per distinct, increasing t) enters the
    running mean b^ of the measured wrench, so b^ -> bias + the mean of the distal links' loads
    over those samples (their weight in water, drag and inertia, :class:`ForceTorqueSensor`:
    constant only at rest) + the mean of the noise (zero); in contact b^ is frozen (an
    automatic tare before contact). The corrected wrench is W_meas - b^
    (nothing subtracted before the first free sample). A time that goes back (a new run) starts
    the estimate afresh. :meth:`generalized_force` is ``J_S^T (W_meas - b^)`` [N, N m], the
    source for ``controllers.ExternalForceFeedback``.
    """

    def __init__(self, sensor: ForceTorqueSensor, free: FreePredicate) -> None:
        if not isinstance(sensor, ForceTorqueSensor):
            raise ParameterError(f"BiasTare: sensor must be a ForceTorqueSensor, got {sensor!r}")
        if not callable(free):
            raise ParameterError(
                f"BiasTare: free must be a callable (t, q, v) -> bool, got {free!r}"
            )
        self.sensor, self.free = sensor, free
        self.reset()

    def reset(self) -> None:
        """Forget the estimate."""
        self.estimate = np.zeros(6)
        self.samples = 0
        self._t: float | None = None

    def measure(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The measured wrench minus the bias estimate (6,) [N; N m], the sensor's axes."""
        w = self.sensor.measure(t, q, v)
        if self._t is not None and t < self._t:
            self.reset()
        if (self._t is None or t > self._t) and self.free(t, q, v):
            self.samples += 1
            self.estimate = self.estimate + (w - self.estimate) / self.samples
        if self._t is None or t > self._t:
            self._t = float(t)
        return w - self.estimate

    def generalized_force(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau^_ext = J_S(q)^T (W_meas - b^) (nv,) [N, N m]."""
        return self.sensor.jacobian(q).T @ self.measure(t, q, v)
