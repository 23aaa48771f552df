"""The vehicle-manipulator model, paper eq. (1), for any URDF system with hydrodynamics.

    M(q) zeta_dot + C(q, zeta) zeta + D_L(q) zeta + d_N(q, zeta) + g(q)
        = tau + tau_ext + tau_current(q, zeta)

* rigid body from Pinocchio: M_RB (CRBA), C_RB (``computeCoriolisMatrix``), gravity;
* hydrodynamics per link k (J_k: LOCAL frame Jacobian of link k, nu_k = J_k zeta = [v; w]):
  M_A = sum J_k^T M_A,k J_k; C_A = sum J_k^T (M_A,k Jdot_k + C_A,k(nu_k) J_k) with Fossen's
  skew-symmetric C_A,k; D_L = sum J_k^T D_L,k J_k; d_N = -sum J_k^T f_N,k(nu_r,k);
  buoyancy rho g V_k at each centre of buoyancy, added to g;
* a constant ocean current v_c (world frame) makes every link move relative to the water,
  nu_r,k = nu_k - [R_k^T v_c; 0]: d_N uses nu_r, and ``tau_current`` collects what the
  current changes in the added-mass and linear-damping forces (zero without current), so that
  M, C and D_L keep their current-free form and properties (Mdot - 2C skew-symmetric);
* M = M_RB + M_A and C = C_RB + C_A, both scaled by ``inertia_scale`` (model error of the
  paper's study; gravity and buoyancy are not scaled).

Units: SI. zeta = Pinocchio's v (body-fixed base twist, then joint rates).

Backends (``VehicleModel(..., backend=...)``, resolved once at construction; results equal to
rounding, tests/test_model_backends.py):

* ``"numpy"``: this module, Pinocchio's algorithms (CRBA, ``computeCoriolisMatrix``, frame
  Jacobians and their time variation) and NumPy for the hydrodynamic layer -- the readable
  oracle the tests check the physics on;
* ``"compiled"`` (default): the same terms rebuilt symbolically
  (:class:`eelume.model._compiled.SymbolicDynamics`, also returned by :meth:`VehicleModel.symbolic`)
  and evaluated as generated C code (:class:`eelume.model._compiled.CompiledDynamics`:
  ``terms``, ``zeta_dot`` and ``forward_dynamics`` are one compiled call each). The library is
  built on first use (~10 s on a cold cache, then loaded from :func:`eelume.codegen.cache_dir`);
  without a C compiler ``build="auto"`` falls back to CasADi's virtual machine, with a logged
  reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pinocchio as pin
from scipy.linalg import cho_factor, cho_solve

from eelume.codegen import BUILDS
from eelume.errors import CodegenError, ModelFileError, ParameterError, ShapeError, StateError
from eelume.model.actuator_dynamics import ActuatorDynamics, ActuatorDynamicsParameters
from eelume.model.hydro_params import (
    HydroParameters,
    LinkHydrodynamics,
    MatrixDrag,
    SlenderCylinder,
    load_hydro_parameters,
)
from eelume.model.hydrodynamics import (
    coriolis_6,
    crossflow_gauss_points,
    cylinder_nonlinear_drag,
    quadratic_drag,
)
from eelume.model.robot import EELUME_HYDRO, EELUME_URDF, load_urdf_model
from eelume.parameters import ParameterLayout, replace_options

if TYPE_CHECKING:
    from eelume.model._compiled import CompiledDynamics, SymbolicDynamics

__all__ = ["BACKENDS", "DynamicsTerms", "VehicleModel", "check_backend", "check_build"]

BACKENDS: tuple[str, ...] = ("compiled", "numpy")
"""How a concept computes: one compiled CasADi function (``"compiled"``, the default) or the
readable NumPy + Pinocchio code (``"numpy"``)."""

QUATERNION_TOLERANCE = 1e-6
"""Largest accepted | ||quaternion|| - 1 | (and of the (cos, sin) pair of continuous joints)."""

CROSSFLOW_POINTS = 16
"""Gauss-Legendre points on each smooth piece of the crossflow integral (see hydrodynamics).
Measured worst relative error over random twists against adaptive quadrature: 7e-7 with 10
points, 3e-8 with 16, 4e-10 with 24 (it concentrates where the crossflow nearly vanishes
inside the link)."""


@dataclass(frozen=True)
class DynamicsTerms:
    """All terms of eq. (1) at one state (q, v), computed in one pass by
    :meth:`VehicleModel.terms`. Shapes: nv x nv matrices, nv vectors; ``B`` is
    nv x n_u (thrusters, then joint motors)."""

    q: np.ndarray
    v: np.ndarray
    M: np.ndarray
    C: np.ndarray
    D_L: np.ndarray
    d_N: np.ndarray
    g: np.ndarray
    tau_current: np.ndarray
    B: np.ndarray
    M_RB: np.ndarray
    C_RB: np.ndarray
    link_twists: np.ndarray  # (K, 6) LOCAL twists of the hydrodynamic links

    @property
    def bias(self) -> np.ndarray:
        """h = C v + D_L v + d_N + g - tau_current, so that M zeta_dot + h = tau + tau_ext."""
        return self.C @ self.v + self.D_L @ self.v + self.d_N + self.g - self.tau_current

    def kinetic_energy(self) -> float:
        """1/2 zeta^T M zeta [J] (rigid body + added mass)."""
        return 0.5 * float(self.v @ self.M @ self.v)


class VehicleModel:
    """A vehicle-manipulator system: a Pinocchio model plus a hydrodynamic layer.

    Parameters
    ----------
    model:
        Pinocchio model (free-flyer root for a floating vehicle, or fixed base).
    hydro:
        Per-link hydrodynamics, fluid and thrusters; ``None`` for a dry system (no
        hydrodynamics, joint motors only).
    inertia_scale:
        Factor on M and C (rigid body and added mass): the study's model error (1.1).
    hydrodynamics, linear_damping, nonlinear_drag:
        Switch the whole hydrodynamic layer, D_L, or d_N off (ablation / controller models).
    backend:
        ``"compiled"`` (default: generated C code, built on first use) or ``"numpy"`` (Pinocchio
        + NumPy, the readable oracle); see the module doc. Same results to rounding.
    build:
        How the compiled backend builds its functions: ``"auto"`` (generated C if a compiler
        works, else CasADi's virtual machine, logged), ``"codegen"``, ``"jit"`` or ``"function"``
        (:func:`eelume.codegen.compile_functions`). Ignored by the NumPy backend.
    """

    def __init__(
        self,
        model: pin.Model,
        hydro: HydroParameters | None = None,
        *,
        inertia_scale: float = 1.0,
        hydrodynamics: bool = True,
        linear_damping: bool = True,
        nonlinear_drag: bool = True,
        name: str | None = None,
        backend: str = "compiled",
        build: str = "auto",
    ) -> None:
        if not (np.isfinite(inertia_scale) and inertia_scale > 0):
            raise ParameterError(f"inertia_scale must be a positive number, got {inertia_scale}")
        self.backend = check_backend(backend, "VehicleModel")
        self.build = check_build(build, "VehicleModel")
        self._symbolic: SymbolicDynamics | None = None
        self._compiled: CompiledDynamics | None = None
        self.model = model
        self.data = model.createData()
        self.hydro = hydro
        self.inertia_scale = float(inertia_scale)
        self.hydrodynamics = bool(hydrodynamics) and hydro is not None
        self.linear_damping = bool(linear_damping)
        self.nonlinear_drag = bool(nonlinear_drag)
        self.name = name or model.name
        self.nq, self.nv = model.nq, model.nv
        if hydro is not None:
            model.gravity = pin.Motion(np.array([0, 0, -hydro.fluid.gravity, 0, 0, 0.0]))
        self._unit_norm_slices = _unit_norm_slices(model)
        self._setup_links(hydro)
        self._setup_actuators(hydro)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        hydro: str | Path | HydroParameters | None = None,
        *,
        floating: bool = True,
        **options: Any,
    ) -> VehicleModel:
        """Load a URDF (free-flyer root when ``floating``) and its hydrodynamic sidecar;
        ``options``: those of the constructor (``backend=``, ``inertia_scale=``, ...)."""
        model = load_urdf_model(urdf, floating=floating)
        if isinstance(hydro, (str, Path)):
            hydro = load_hydro_parameters(hydro)
        return cls(model, hydro, **options)

    @classmethod
    def eelume(cls, **options: Any) -> VehicleModel:
        """The Eelume AIAUV of docs/model.md (``urdf/eelume.urdf`` + sidecar); ``options``:
        those of the constructor (``backend=``, ``inertia_scale=``, ...)."""
        return cls.from_urdf(EELUME_URDF, EELUME_HYDRO, floating=True, **options)

    def replace(self, **changes: Any) -> VehicleModel:
        """A copy with options changed, e.g. ``replace(inertia_scale=1.1, nonlinear_drag=False)``
        (the controller model of the paper's study) or ``replace(backend="numpy")``. ``hydro=``
        swaps the parameters."""
        options: dict[str, Any] = {
            "hydro": self.hydro,
            "inertia_scale": self.inertia_scale,
            "hydrodynamics": self.hydrodynamics,
            "linear_damping": self.linear_damping,
            "nonlinear_drag": self.nonlinear_drag,
            "name": self.name,
            "backend": self.backend,
            "build": self.build,
        }
        options = replace_options(options, changes, "VehicleModel.replace")
        return VehicleModel(self.model.copy(), options.pop("hydro"), **options)

    def _setup_links(self, hydro: HydroParameters | None) -> None:
        model = self.model
        links: list[LinkHydrodynamics] = list(hydro.links.values()) if hydro else []
        source = hydro.source if hydro else "no hydrodynamic parameters"
        frame_names = [f.name for f in model.frames]
        self.link_names = tuple(link.name for link in links)
        self.link_frame_ids = []
        for link in links:
            if not model.existFrame(link.name):
                raise ModelFileError(
                    f"{source}: [links.{link.name}] names no frame of model "
                    f"{model.name!r}; body frames: "
                    f"{[f.name for f in model.frames if f.type == pin.FrameType.BODY]}"
                )
            self.link_frame_ids.append(model.getFrameId(link.name))
        if hydro is not None:
            covered = {model.frames[f].parentJoint for f in self.link_frame_ids}
            for j in range(1, model.njoints):
                if model.inertias[j].mass > 0 and j not in covered:
                    attached = [
                        f.name
                        for f in model.frames
                        if f.parentJoint == j and f.type == pin.FrameType.BODY
                    ]
                    raise ModelFileError(
                        f"{hydro.source}: the body moved by joint {model.names[j]!r} "
                        f"(links {attached}, mass {model.inertias[j].mass:.4g} kg) has no "
                        f"hydrodynamic parameters; add a [links.NAME] table for one of "
                        f"{attached} (all frames: {len(frame_names)})"
                    )
        k = len(links)
        self._MA = np.array([link.added_mass for link in links]).reshape(k, 6, 6)
        self._DL = np.array([link.linear_damping for link in links]).reshape(k, 6, 6)
        self._volume = np.array([link.volume for link in links])
        self._cob = np.array([link.center_of_buoyancy for link in links]).reshape(k, 3)
        cyl = [i for i, link in enumerate(links) if isinstance(link.shape, SlenderCylinder)]
        mat = [i for i, link in enumerate(links) if isinstance(link.shape, MatrixDrag)]
        self._cyl_index = np.array(cyl, dtype=int)
        self._cyl = {
            name: np.array([getattr(links[i].shape, name) for i in cyl])
            for name in ("length", "radius", "drag_surge", "drag_roll", "drag_cross")
        }
        self._mat_index = np.array(mat, dtype=int)
        self._mat_quad = np.array(
            [cast(MatrixDrag, links[i].shape).quadratic_damping for i in mat]
        ).reshape(-1, 6)
        self._gl_nodes, self._gl_weights = crossflow_gauss_points(CROSSFLOW_POINTS)

    def _setup_actuators(self, hydro: HydroParameters | None) -> None:
        model = self.model
        self.thruster_names = tuple(hydro.thrusters) if hydro else ()
        source = hydro.source if hydro else "no hydrodynamic parameters"
        self.thruster_frame_ids = []
        for name in self.thruster_names:
            if not model.existFrame(name):
                raise ModelFileError(
                    f"{source}: actuators.thrusters names {name!r}, which is no frame of "
                    f"model {model.name!r}"
                )
            self.thruster_frame_ids.append(model.getFrameId(name))
        floating = _is_free_flyer(model)
        joints = range(2 if floating else 1, model.njoints)
        self.joint_actuator_names = tuple(model.names[j] for j in joints)
        self.joint_actuator_v = np.array(
            [model.joints[j].idx_v for j in joints if model.joints[j].nv == 1], dtype=int
        )
        if len(self.joint_actuator_v) != len(self.joint_actuator_names):
            raise ModelFileError(
                f"model {model.name!r}: every actuated joint must have one velocity "
                "(revolute or prismatic)"
            )
        thrust = hydro.thrust_limit if hydro else np.inf
        self.actuator_limits = np.concatenate(
            [np.full(len(self.thruster_names), thrust), model.effortLimit[self.joint_actuator_v]]
        )
        self.actuator_names = self.thruster_names + self.joint_actuator_names
        self.n_u = len(self.actuator_names)
        params = hydro.actuator_dynamics if hydro else None
        #: the sidecar's actuator lag and rate limits ([actuators.dynamics]) for the actuators
        #: above, or None; used only when a simulation switches them on (Simulator's
        #: ``actuator_dynamics=``)
        self.actuator_dynamics: ActuatorDynamics | None = (
            self.actuator_dynamics_of(params) if params else None
        )
        self.floating = floating

    def actuator_dynamics_of(self, params: ActuatorDynamicsParameters) -> ActuatorDynamics:
        """The actuator dynamics ``params`` for this model's actuators; the joint motors'
        no-load speeds and stall torques (with ``params.joint_speed_limits``) are the URDF's
        ``<limit velocity=...>`` [rad/s] and the torque limits (``<limit effort=...>``) [N m]."""
        n_t = len(self.thruster_names)
        return params.for_actuators(
            n_t,
            self.actuator_names,
            joint_speed_limit=self.model.velocityLimit[self.joint_actuator_v],
            joint_torque_limit=self.actuator_limits[n_t:],
        )

    # ------------------------------------------------------------------ validation
    def check_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (q, v) as float arrays, or raise ShapeError / StateError."""
        q = _vector(q, self.nq, "q", "configuration (nq)")
        v = _vector(v, self.nv, "v", "velocity zeta (nv)")
        for joint, sl in self._unit_norm_slices:
            norm = math.hypot(*q[sl].tolist())
            if abs(norm - 1.0) > QUATERNION_TOLERANCE:
                raise StateError(
                    f"q[{sl.start}:{sl.stop}] of joint {joint!r} must have unit norm "
                    f"(|norm - 1| <= {QUATERNION_TOLERANCE}), got norm {norm:.9g}"
                )
        return q, v

    def check_tau(self, tau: np.ndarray, what: str = "tau") -> np.ndarray:
        """Return tau as a float (nv,) array, or raise ShapeError / StateError."""
        return _vector(tau, self.nv, what, "generalized force (nv)")

    # ------------------------------------------------------------------ backends
    def symbolic(self) -> SymbolicDynamics:
        """Every term of eq. (1) as CasADi SX of symbolic (q, v) (built once, then cached):
        :class:`eelume.model._compiled.SymbolicDynamics`, whose ``terms`` has the inputs ``q``,
        ``v`` and ``M``, ``C``, ``D_L``, ``d_N``, ``g``, ``tau_current``, ``B``, ``bias``. For
        either backend; the compiled backends (model, controller, RKMK4 step) trace it."""
        if self._symbolic is None:
            from eelume.codegen import memo
            from eelume.model._compiled import SymbolicDynamics

            # traced once per structure: its numbers are the parameter p (parameter_vector)
            self._symbolic = memo(
                ("SymbolicDynamics", self.structure()), lambda: SymbolicDynamics(self)
            )
        return self._symbolic

    def structure(self) -> str:
        """A digest of what the compiled code of this model depends on besides its numbers
        (:func:`eelume.model._compiled.model_structure`): models with the same structure share
        their generated code and differ only in :meth:`parameter_vector`."""
        key = self.__dict__.get("_structure")
        if key is None:
            from eelume.model._compiled import model_structure

            key = self._structure = model_structure(self)
        return key

    def parameter_vector(self) -> np.ndarray:
        """The numbers of this model as the input ``p`` of its compiled functions (the layout of
        ``symbolic().params``; :func:`eelume.model._compiled.model_parameters` names the
        blocks). A fresh array."""
        p = self.__dict__.get("_parameter_vector")
        if p is None:
            from eelume.model._compiled import model_parameters

            blocks = [(name, value) for name, value, _, _ in model_parameters(self)]
            p = self._parameter_vector = self.parameter_layout().vector(blocks)
        return p.copy()

    def parameter_layout(self) -> ParameterLayout:
        """The names, shapes and sparsity of :meth:`parameter_vector` (the layout of
        ``symbolic().params``, collected without tracing)."""
        from eelume.model._compiled import model_layout

        return model_layout(self)

    def _compiled_backend(self) -> CompiledDynamics:
        """The compiled functions (built once per structure; see the module doc)."""
        if self._compiled is None:
            from eelume.model._compiled import CompiledDynamics

            self._compiled = CompiledDynamics(self, self.build)
        return self._compiled

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the symbolic and compiled caches (rebuilt on first use)."""
        state = self.__dict__.copy()
        state["_symbolic"] = state["_compiled"] = None
        for key in ("_composite", "_structure", "_parameter_vector"):
            state.pop(key, None)
        return state

    # ------------------------------------------------------------------ dynamics
    def terms(self, q: np.ndarray, v: np.ndarray) -> DynamicsTerms:
        """Every term of eq. (1) at (q, v) (see the module doc), by the model's backend."""
        q, v = self.check_state(q, v)
        if self.backend == "compiled":
            return DynamicsTerms(q=q, v=v, **self._compiled_backend().terms(q, v))
        return self._numpy_terms(q, v)

    def composite_terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, D_L, g) of :meth:`terms` in O(n^2) by composite 6x6 inertias
        (:mod:`eelume.model.composite`; long chains, the structured controller chain); equal to
        :meth:`terms` to rounding, on either backend (``"compiled"``: the per-joint recursion as
        one generated function, :func:`eelume.model.composite.compiled_composite_terms`;
        ``"numpy"``: Pinocchio + NumPy)."""
        q, v = self.check_state(q, v)
        composite = self.__dict__.get("_composite")
        if composite is None:
            from eelume.model.composite import CompositeTerms, compiled_composite_terms

            make = compiled_composite_terms if self.backend == "compiled" else CompositeTerms
            composite = self._composite = make(self)
        return composite.terms(q, v)

    def _numpy_terms(self, q: np.ndarray, v: np.ndarray) -> DynamicsTerms:
        """The NumPy backend of :meth:`terms`: Pinocchio's algorithms sharing one kinematic
        pass, the hydrodynamic layer summed over the links."""
        model, data = self.model, self.data
        M_rb = pin.crba(model, data, q)
        M_rb = np.triu(M_rb) + np.triu(M_rb, 1).T
        C_rb = pin.computeCoriolisMatrix(model, data, q, v).copy()
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        nv = self.nv
        M_a = np.zeros((nv, nv))
        C_a = np.zeros((nv, nv))
        D_l = np.zeros((nv, nv))
        d_n = np.zeros(nv)
        tau_c = np.zeros(nv)
        k = len(self.link_frame_ids)
        nu = np.zeros((k, 6))
        if k:
            ids = self.link_frame_ids
            J = np.array([pin.getFrameJacobian(model, data, f, pin.LOCAL) for f in ids])
            J_flat_T = J.reshape(6 * k, nv).T  # [J_1^T ... J_K^T]: J_flat_T @ X = sum J_k^T X_k
            R = np.array([data.oMf[f].rotation for f in ids])
            nu = J @ v
            assert self.hydro is not None  # the links come from it
            fluid = self.hydro.fluid
            g -= J_flat_T @ self._buoyancy_wrenches(R).ravel()
            if self.hydrodynamics:
                dJ = np.array(
                    [pin.getFrameJacobianTimeVariation(model, data, f, pin.LOCAL) for f in ids]
                )
                M_a = J_flat_T @ (self._MA @ J).reshape(6 * k, nv)
                M_a = 0.5 * (M_a + M_a.T)  # exact symmetry despite rounding
                C_a = J_flat_T @ (self._MA @ dJ + coriolis_6(self._MA, nu) @ J).reshape(6 * k, nv)
                current = np.asarray(fluid.current)
                v_c = self._current_twists(R)
                nu_r = nu - v_c
                if self.linear_damping:
                    D_l = J_flat_T @ (self._DL @ J).reshape(6 * k, nv)
                    D_l = 0.5 * (D_l + D_l.T)
                    tau_c += J_flat_T @ np.einsum("kab,kb->ka", self._DL, v_c).ravel()
                if self.nonlinear_drag:
                    d_n = -J_flat_T @ self._nonlinear_drag(nu_r).ravel()
                if np.any(current):
                    # M_A nudot_r = M_A (nudot + [w x v_c^b; 0]) and C_A(nu_r) nu_r, minus what
                    # M and C already hold
                    acc = np.zeros((k, 6))
                    acc[:, :3] = np.cross(nu[:, 3:], v_c[:, :3])
                    ca_r = np.einsum("kab,kb->ka", coriolis_6(self._MA, nu_r), nu_r)
                    ca = np.einsum("kab,kb->ka", coriolis_6(self._MA, nu), nu)
                    added = np.einsum("kab,kb->ka", self._MA, acc) + ca_r - ca
                    tau_c -= self.inertia_scale * (J_flat_T @ added.ravel())
        B = self._numpy_actuator_matrix()
        s = self.inertia_scale
        return DynamicsTerms(
            q=q,
            v=v,
            M=s * (M_rb + M_a),
            C=s * (C_rb + C_a),
            D_L=D_l,
            d_N=d_n,
            g=g,
            tau_current=tau_c,
            B=B,
            M_RB=s * M_rb,
            C_RB=s * C_rb,
            link_twists=nu,
        )

    def _numpy_actuator_matrix(self) -> np.ndarray:
        """B from the frame Jacobians already in ``self.data``: a thruster pushing along the x
        axis of its frame adds the column J_t^T e_1; a joint motor selects its velocity."""
        model, data = self.model, self.data
        B = np.zeros((self.nv, self.n_u))
        for col, f in enumerate(self.thruster_frame_ids):
            B[:, col] = pin.getFrameJacobian(model, data, f, pin.LOCAL)[0]
        B[
            self.joint_actuator_v,
            len(self.thruster_frame_ids) + np.arange(len(self.joint_actuator_v)),
        ] = 1.0
        return B

    def actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q) (nv, n_u): tau = B u for the actuator commands u = [thrusts; joint torques]
        (the ``B`` of :meth:`terms`, which depends on q only), by the model's backend."""
        q, _ = self.check_state(q, np.zeros(self.nv))
        if self.backend == "compiled":
            return self._compiled_backend().actuator_matrix(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return self._numpy_actuator_matrix()

    def _buoyancy_wrenches(self, R: np.ndarray, links: Sequence[int] | None = None) -> np.ndarray:
        """Buoyancy ON the hydrodynamic links (K, 6) [N; N m], LOCAL axes about the link
        origins, for their rotations R (K, 3, 3) (world <- link): rho g V upwards at the centre
        of buoyancy, f_b = rho g V R^T e_z, m_b = r_B x f_b; ``links``: the indices (into
        :attr:`link_names`) of R's rows (default: all)."""
        assert self.hydro is not None  # the links come from it
        fluid = self.hydro.fluid
        rows = slice(None) if links is None else list(links)
        f_b = (fluid.density * fluid.gravity * self._volume[rows])[:, None] * R[:, 2, :]
        return np.concatenate([f_b, _cross_rows(self._cob[rows], f_b)], axis=1)

    def _current_twists(self, R: np.ndarray) -> np.ndarray:
        """The ocean current as LOCAL twists of the K links (K, 6): [R_k^T v_c; 0] [m/s]."""
        assert self.hydro is not None  # the links come from it
        v_c = np.zeros((len(R), 6))
        current = np.asarray(self.hydro.fluid.current, dtype=float)
        if np.any(current):
            v_c[:, :3] = np.einsum("kji,j->ki", R, current)  # R_k^T v_c
        return v_c

    def link_wrenches(
        self,
        q: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        links: Sequence[int] | None = None,
    ) -> np.ndarray:
        """The hydrostatic and hydrodynamic wrench ON each hydrodynamic link (K, 6) [N; N m].

        At the state (q, v) moving with the acceleration ``a`` = zeta_dot: [f; m] in the link's
        LOCAL frame about its origin, in the order of :attr:`link_names` (``links``: only those,
        indices into :attr:`link_names`, in that order),

            w_k = w_B,k - s (M_A,k nudot_r,k + C_A,k(nu_r,k) nu_r,k) - D_L,k nu_r,k
                  + f_N,k(nu_r,k),

        nu_k = J_k zeta and nudot_k = J_k a + Jdot_k zeta the link's LOCAL twist and spatial
        acceleration, nu_r = nu - [R^T v_c; 0], nudot_r = nudot + [omega x R^T v_c; 0] (the
        current v_c), w_B the buoyancy (rho g V at the centre of buoyancy), f_N the nonlinear
        drag, s = ``inertia_scale``; the switches (``hydrodynamics``, ``linear_damping``,
        ``nonlinear_drag``) as in :meth:`terms`. sum_k J_k^T w_k is minus the hydrodynamic and
        buoyancy part of eq. (1): M_A a + C_A zeta + D_L zeta + d_N - g_B - tau_current (scaled
        as there); a force sensor's distal loads (:mod:`eelume.sim.force_sensor`). Pinocchio +
        NumPy on either backend."""
        q, v = self.check_state(q, v)
        a = _vector(a, self.nv, "a", "acceleration zeta_dot (nv)")
        chosen = list(range(len(self.link_frame_ids))) if links is None else list(links)
        ids = [self.link_frame_ids[k] for k in chosen]
        if not ids:
            return np.zeros((0, 6))
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        R = np.array([data.oMf[f].rotation for f in ids])
        w = self._buoyancy_wrenches(R, chosen)
        if not self.hydrodynamics:
            return w
        nu = np.array([pin.getFrameVelocity(model, data, f, pin.LOCAL).vector for f in ids])
        nudot = np.array([pin.getFrameAcceleration(model, data, f, pin.LOCAL).vector for f in ids])
        v_c = self._current_twists(R)
        nu_r = nu - v_c
        nudot_r = nudot.copy()
        if np.any(v_c):
            nudot_r[:, :3] += _cross_rows(nu[:, 3:], v_c[:, :3])
        M_A = self._MA[chosen]
        added = np.einsum("kab,kb->ka", M_A, nudot_r) + np.einsum(
            "kab,kb->ka", coriolis_6(M_A, nu_r), nu_r
        )
        w -= self.inertia_scale * added
        if self.linear_damping:
            w -= np.einsum("kab,kb->ka", self._DL[chosen], nu_r)
        if self.nonlinear_drag:
            w += self._nonlinear_drag(nu_r, chosen)
        return w

    def _drag_rows(self, links: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        """For rows ``links`` (indices into :attr:`link_names`): (rows of the slender cylinders,
        their positions among the cylinders, the same for the matrix drags), cached."""
        cache = self.__dict__.setdefault("_drag_rows_cache", {})
        if links not in cache:
            row = {k: r for r, k in enumerate(links)}
            cyl_pos = np.array([i for i, k in enumerate(self._cyl_index) if k in row], dtype=int)
            mat_pos = np.array([i for i, k in enumerate(self._mat_index) if k in row], dtype=int)
            cache[links] = (
                np.array([row[k] for k in self._cyl_index[cyl_pos]], dtype=int),
                cyl_pos,
                np.array([row[k] for k in self._mat_index[mat_pos]], dtype=int),
                mat_pos,
            )
        return cache[links]

    def _nonlinear_drag(self, nu_r: np.ndarray, links: Sequence[int] | None = None) -> np.ndarray:
        """Drag wrenches ON the hydrodynamic links at relative twists nu_r, (K, 6); ``links``:
        the indices (into :attr:`link_names`) of nu_r's rows (default: all K links)."""
        f = np.zeros_like(nu_r)
        if links is None:
            cyl_rows, cyl_pos = self._cyl_index, np.arange(self._cyl_index.size)
            mat_rows, mat_pos = self._mat_index, np.arange(self._mat_index.size)
        else:
            cyl_rows, cyl_pos, mat_rows, mat_pos = self._drag_rows(tuple(links))
        if cyl_rows.size:
            assert self.hydro is not None  # the links come from it
            c = {name: value[cyl_pos] for name, value in self._cyl.items()}
            f[cyl_rows] = cylinder_nonlinear_drag(
                nu_r[cyl_rows],
                c["length"],
                c["radius"],
                c["drag_surge"],
                c["drag_roll"],
                c["drag_cross"],
                self.hydro.fluid.density,
                self._gl_nodes,
                self._gl_weights,
            )
        if mat_rows.size:
            f[mat_rows] = quadratic_drag(self._mat_quad[mat_pos], nu_r[mat_rows])
        return f

    def forward_dynamics(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        tau_ext: np.ndarray | None = None,
        terms: DynamicsTerms | None = None,
    ) -> np.ndarray:
        """zeta_dot = M^-1 (tau + tau_ext - h) (eq. 1).

        ``terms``: the terms at (q, v) if already computed; then M is Cholesky-solved with SciPy
        (either backend). Otherwise the NumPy backend computes the terms and does the same, the
        compiled backend evaluates the whole expression in one call."""
        tau = self.check_tau(tau)
        ext = None if tau_ext is None else self.check_tau(tau_ext, "tau_ext")
        if terms is None and self.backend == "compiled":
            q, v = self.check_state(q, v)
            return self._compiled_backend().zeta_dot(q, v, None, tau if ext is None else tau + ext)
        terms = terms if terms is not None else self.terms(q, v)
        rhs = tau - terms.bias
        if ext is not None:
            rhs = rhs + ext
        return cho_solve(cho_factor(terms.M), rhs)

    def zeta_dot(
        self,
        q: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        tau_ext: np.ndarray | None = None,
    ) -> np.ndarray:
        """zeta_dot = M^-1 (B u + tau_ext - h) for actuator commands u (n_u,) (eq. 1 with
        tau = B(q) u); the compiled backend evaluates it in one call."""
        u = _vector(u, self.n_u, "u", "actuator commands (n_u)")
        ext = None if tau_ext is None else self.check_tau(tau_ext, "tau_ext")
        if self.backend == "compiled":
            q, v = self.check_state(q, v)
            return self._compiled_backend().zeta_dot(q, v, u, ext)
        terms = self.terms(q, v)
        return self.forward_dynamics(q, v, terms.B @ u, ext, terms=terms)

    def inverse_dynamics(
        self,
        q: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        tau_ext: np.ndarray | None = None,
    ) -> np.ndarray:
        """tau = M zeta_dot + h - tau_ext (eq. 1 solved for tau)."""
        terms = self.terms(q, v)
        a = _vector(a, self.nv, "a", "acceleration zeta_dot (nv)")
        tau = terms.M @ a + terms.bias
        if tau_ext is not None:
            tau = tau - self.check_tau(tau_ext, "tau_ext")
        return tau

    def link_wrench_generalized(self, frame: str, wrench: np.ndarray, q: np.ndarray) -> np.ndarray:
        """J^T w for a wrench [f; m] (N, N m) in the LOCAL frame of ``frame`` at configuration q."""
        if not self.model.existFrame(frame):
            raise ModelFileError(f"model {self.model.name!r} has no frame {frame!r}")
        q, _ = self.check_state(q, np.zeros(self.nv))
        w = _vector(wrench, 6, "wrench", "[f; m] in the LOCAL frame")
        fid = self.model.getFrameId(frame)
        J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL)
        return J.T @ w

    def neutral(self) -> np.ndarray:
        """The neutral configuration (base at the origin, identity attitude, joints at 0)."""
        return pin.neutral(self.model)

    def __repr__(self) -> str:
        return (
            f"VehicleModel({self.name!r}, nq={self.nq}, nv={self.nv}, "
            f"links={len(self.link_names)}, thrusters={len(self.thruster_names)}, "
            f"inertia_scale={self.inertia_scale}, backend={self.backend!r})"
        )


def check_backend(backend: object, owner: str) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else a ParameterError naming ``owner``'s
    argument."""
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ParameterError(
            f"{owner}: backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}"
        )
    return backend


def check_build(build: object, owner: str) -> str:
    """``build`` if it is one of :data:`eelume.codegen.BUILDS`, else a CodegenError (as
    :func:`eelume.codegen.compile_functions` raises) naming ``owner``'s argument."""
    if not isinstance(build, str) or build not in BUILDS:
        raise CodegenError(f"{owner}: build must be one of {', '.join(BUILDS)}, got {build!r}")
    return build


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b of (K, 3) arrays (np.cross costs ~10x more for a few rows)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _is_free_flyer(model: pin.Model) -> bool:
    return model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer"


def _unit_norm_slices(model: pin.Model) -> list[tuple[str, slice]]:
    """Configuration entries that must have unit norm: quaternions and (cos, sin) pairs."""
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind == "JointModelFreeFlyer":
            out.append((model.names[j], slice(joint.idx_q + 3, joint.idx_q + 7)))
        elif kind == "JointModelSpherical":
            out.append((model.names[j], slice(joint.idx_q, joint.idx_q + 4)))
        elif kind.startswith("JointModelRUB"):
            out.append((model.names[j], slice(joint.idx_q, joint.idx_q + 2)))
    return out


def _vector(x: np.ndarray, n: int, name: str, what: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":  # complex, strings, objects: never converted silently
        raise StateError(f"{name}: expected real numbers ({what}), got dtype {arr.dtype}")
    arr = arr.astype(float, copy=False)
    if arr.shape != (n,):
        raise ShapeError(f"{name}: expected {what} of shape ({n},), got shape {arr.shape}")
    if not np.isfinite(arr).all():  # (the method: half the time of np.all, in the hot loop)
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise StateError(f"{name}: non-finite entries at indices {bad}")
    return arr
