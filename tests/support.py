"""Test helpers: random states and test hydrodynamics for example-robot-data's floating UVMS."""

from __future__ import annotations

import functools
import re

import numpy as np
import pinocchio as pin
from hypothesis import strategies as st

from eelume.model.hydro_params import (
    FluidParameters,
    HydroParameters,
    LinkHydrodynamics,
    MatrixDrag,
    SlenderCylinder,
)


def random_state(
    model: pin.Model, rng: np.random.Generator, speed: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """A random configuration and a random velocity of scale ``speed``.

    Free flyer: position within +-2 m, uniformly random attitude; 1-DoF joints uniform within
    their limits (+-pi where unlimited); continuous joints at a uniform angle."""
    q = pin.neutral(model)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        i, kind = joint.idx_q, joint.shortname()
        if kind == "JointModelFreeFlyer":
            q[i : i + 3] = rng.uniform(-2.0, 2.0, 3)
            quat = rng.standard_normal(4)
            q[i + 3 : i + 7] = quat / np.linalg.norm(quat)
        elif kind.startswith("JointModelRUB"):
            angle = rng.uniform(-np.pi, np.pi)
            q[i : i + 2] = np.cos(angle), np.sin(angle)
        elif joint.nq == 1:
            lo = max(model.lowerPositionLimit[i], -np.pi)
            hi = min(model.upperPositionLimit[i], np.pi)
            q[i] = rng.uniform(lo, hi)
        else:
            raise NotImplementedError(f"random_state: joint type {kind}")
    v = speed * rng.standard_normal(model.nv)
    return q, v


def bluevolta_hydro(model: pin.Model, seed: int = 7) -> HydroParameters:
    """Test hydrodynamics for example-robot-data's bluevolta_bravo7_gripper: one link per
    moving body, random SPD added mass and damping, neutral-ish buoyancy. The two gripper
    fingers have no mass in the URDF; their added mass (0.05 kg scale) makes M definite."""
    rng = np.random.default_rng(seed)
    links = {}
    for j in range(1, model.njoints):
        mass = model.inertias[j].mass or 0.05
        frame = next(f for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY)
        a = rng.standard_normal((6, 6))
        added = 0.3 * mass * (a @ a.T / 6 + 0.1 * np.eye(6))
        b = rng.standard_normal((6, 6))
        damping = 2.0 * (b @ b.T / 6 + 0.1 * np.eye(6))
        quad = rng.uniform(0.5, 5.0, 6)
        links[frame.name] = LinkHydrodynamics(
            frame.name,
            volume=0.95 * mass / 1000.0,
            center_of_buoyancy=0.02 * rng.standard_normal(3),
            added_mass=added,
            linear_damping=damping,
            shape=MatrixDrag(added, damping, quad),
        )
    return HydroParameters(FluidParameters(), links, source="<bluevolta test parameters>")


@functools.lru_cache(maxsize=1)
def load_test_models() -> dict[str, pin.Model]:
    """The robots of the task tests: Eelume, panda (fixed base), bluevolta_bravo7_gripper
    (floating UVMS) and :func:`synthetic_model`. Cached; do not modify the models."""
    import example_robot_data as erd

    from eelume.model.robot import load_eelume_model
    from tasks.finite_differences import synthetic_model

    return {
        "eelume": load_eelume_model(),
        "panda": erd.load("panda").model,
        "bluevolta": erd.load("bluevolta_bravo7_gripper").model,
        "synthetic": synthetic_model(),
    }


# ------------------------------------------------------------------- fuzzing of input files
#: Hostile replacements for a number of an input file.
TOKENS = st.one_of(
    st.sampled_from(
        [
            *("nan", "inf", "-inf", "-1", "0", "-0", "1e999", "1e-300", "1e300", "abc", "", "1_0"),
            *("0x10", "true", '"7"', "[1, 2]", "1 2", "  ", "+.5", "5.", "1" + "0" * 400),
        ]
    ),
    st.text(max_size=6),
)
NUMBER = re.compile(r"(?<![\w.])[+-]?\d+(?:\.\d*)?(?:[eE][+-]?\d+)?")


@st.composite
def text_mutations(draw: st.DrawFn, text: str, *, xml: bool = False) -> str:
    """``text`` after 1-3 random mutations: drop a line, replace a number by a hostile token,
    duplicate a line (TOML: a key twice) or, for XML, an attribute."""
    for _ in range(draw(st.integers(1, 3))):
        lines = text.splitlines(keepends=True)
        kind = draw(st.sampled_from(["drop", "number", "number", "duplicate"]))
        if kind == "drop":
            i = draw(st.integers(0, len(lines) - 1))
            text = "".join(lines[:i] + lines[i + 1 :])
        elif kind == "number":
            spans = [m.span() for m in NUMBER.finditer(text)]
            if not spans:
                continue
            a, b = spans[draw(st.integers(0, len(spans) - 1))]
            text = text[:a] + draw(TOKENS) + text[b:]
        else:
            i = draw(st.integers(0, len(lines) - 1))
            line = lines[i]
            attrs = list(re.finditer(r' \w+="[^"]*"', line))
            if xml and attrs:
                m = attrs[draw(st.integers(0, len(attrs) - 1))]
                lines[i] = line[: m.end()] + m.group() + line[m.end() :]
            else:
                lines.insert(i, line)
            text = "".join(lines)
    return text


def numpy_drag(cyl: SlenderCylinder, nu: np.ndarray, rho: float = 1000.0) -> np.ndarray:
    """The NumPy oracle's nonlinear drag wrench ON one slender cylinder at the LOCAL twist nu
    (eelume.model.hydrodynamics.cylinder_nonlinear_drag, the model's Gauss-Legendre points)."""
    from eelume.model.hydrodynamics import crossflow_gauss_points, cylinder_nonlinear_drag
    from eelume.model.vehicle import CROSSFLOW_POINTS

    nodes, weights = crossflow_gauss_points(CROSSFLOW_POINTS)
    return cylinder_nonlinear_drag(
        np.asarray(nu, dtype=float)[None],
        np.array([cyl.length]),
        np.array([cyl.radius]),
        np.array([cyl.drag_surge]),
        np.array([cyl.drag_roll]),
        np.array([cyl.drag_cross]),
        rho,
        nodes,
        weights,
    )[0]
