"""Loading robot descriptions into Pinocchio models, with clear errors.

The Eelume URDF (``urdf/eelume.urdf``, installed as ``eelume.urdf``) is loaded with a
``JointModelFreeFlyer`` root: nq = 15, nv = 14, q = [p (world, m), quaternion (x, y, z, w),
theta (rad)], v = zeta = [body-fixed linear (m/s), body-fixed angular (rad/s), theta_dot (rad/s)]
exactly as in the paper (eq. 3).

Every URDF is checked by :func:`check_urdf` before Pinocchio reads it, because urdfdom (the
parser under Pinocchio) drops a malformed ``<inertial>`` silently (``mass="inf"`` loads as a
massless link) and accepts physically impossible numbers. Every error is a
:class:`~eelume.errors.ModelFileError` naming the file, the element and the attribute.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError

__all__ = [
    "DESCRIPTION_DIR",
    "EELUME_HYDRO",
    "EELUME_URDF",
    "INERTIA_TOLERANCE",
    "SUPPORTED_URDF_JOINT_TYPES",
    "check_urdf",
    "load_eelume_model",
    "load_urdf_model",
]

SUPPORTED_URDF_JOINT_TYPES: tuple[str, ...] = ("revolute", "continuous", "prismatic", "fixed")
"""URDF joint types the toolkit models: revolute and prismatic (nq = nv = 1), continuous
(Pinocchio's RUB joint, q = (cos, sin), nv = 1) and fixed. The vehicle's free-flyer root is not
a URDF joint: ``load_urdf_model(floating=True)`` adds it."""

INERTIA_TOLERANCE = 1e-6
"""Relative tolerance of the triangle inequality of the moments of inertia (rounded CAD data)."""

_MIN_AXIS_NORM = 1e-9
# a number as urdfdom reads one (no 'inf', 'nan', '1_0', hex floats or surrounding text)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
# the shapes of urdfdom and their scalar attributes (box: size, mesh: filename and scale)
_GEOMETRY: dict[str, tuple[str, ...]] = {
    "box": (),
    "cylinder": ("radius", "length"),
    "sphere": ("radius",),
    "mesh": (),
}


def _description_dir() -> Path:
    """Where the robot descriptions live: the installed package ``eelume.urdf`` (the repo's
    top-level ``urdf/``), or ``urdf/`` beside ``eelume/`` when imported from a checkout."""
    try:
        # package-dir maps urdf/ to eelume.urdf: mypy, reading the source tree, cannot see it
        from eelume import urdf as installed  # type: ignore[attr-defined]
    except ImportError:
        source = Path(__file__).resolve().parents[2] / "urdf"
        if (source / "eelume.urdf").is_file():
            return source
        raise ModelFileError(
            f"robot descriptions not found: neither the package 'eelume.urdf' nor {source}"
        ) from None
    return Path(installed.__file__).resolve().parent


DESCRIPTION_DIR = _description_dir()
EELUME_URDF = DESCRIPTION_DIR / "eelume.urdf"
EELUME_HYDRO = DESCRIPTION_DIR / "eelume.hydro.toml"


def load_urdf_model(path: str | Path, *, floating: bool = True) -> pin.Model:
    """Build a Pinocchio model from the URDF at ``path``.

    ``floating=True`` adds a free-flyer root joint named ``root_joint`` (the vehicle base);
    ``floating=False`` gives a fixed-base model. The file is first checked by
    :func:`check_urdf`; raises :class:`ModelFileError` naming the file, the element and the
    attribute if it is missing or malformed, and wraps Pinocchio's own parse failure (with the
    first message of urdfdom, its URDF parser).
    """
    path = Path(path)
    check_urdf(path)
    with _captured_stderr() as captured:
        try:
            if floating:
                model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
            else:
                model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            failure: Exception | None = exc
        else:
            failure = None
    log = captured.text()
    errors = [line.strip() for line in log.splitlines() if line.strip().startswith("Error:")]
    if failure is not None:
        detail = f" (urdfdom: {errors[0][6:].strip()})" if errors else ""
        raise ModelFileError(
            f"Pinocchio could not load URDF file {path}: {failure}{detail}"
        ) from failure
    if errors:  # urdfdom drops what it cannot parse and goes on: never accept that
        raise ModelFileError(
            f"URDF file {path}: urdfdom reported {errors[0][6:].strip()!r} and dropped the "
            "element; fix the file"
        )
    if log:
        sys.stderr.write(log)  # warnings: pass them on
    return model


def load_eelume_model() -> pin.Model:
    """The Eelume AIAUV of docs/model.md with a free-flyer root (nq = 15, nv = 14)."""
    return load_urdf_model(EELUME_URDF, floating=True)


# ---------------------------------------------------------------------------- URDF checks
def check_urdf(path: str | Path) -> ET.Element:
    """Check the URDF at ``path`` before Pinocchio reads it; return its ``<robot>`` element.

    Checked: well-formed XML with a ``<robot>`` root; unique link and joint names; joints of a
    supported type (:data:`SUPPORTED_URDF_JOINT_TYPES`) whose parent and child links exist and
    form one tree; every ``<origin>`` (xyz, rpy) finite; inertials with a finite mass > 0 and a
    finite, positive-definite inertia tensor satisfying the triangle inequality (a massless
    frame: no ``<inertial>``, or mass 0 with zero inertia); non-zero finite joint axes;
    revolute and prismatic joints with a ``<limit>`` of lower <= upper and finite effort and
    velocity >= 0 (a continuous joint ignores lower and upper); finite ``<dynamics>`` damping
    and friction >= 0; visual and collision shapes urdfdom can read (box, cylinder, sphere,
    mesh, sizes >= 0) and colours of 4 numbers in [0, 1]. Raises :class:`ModelFileError`
    naming the file, the element and the attribute.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"URDF file not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelFileError(f"URDF file {path} is not well-formed XML: {exc}") from exc
    except (OSError, ValueError) as exc:  # unreadable, or an unknown declared encoding
        raise ModelFileError(f"URDF file {path} cannot be read: {exc}") from exc
    if root.tag != "robot":
        raise ModelFileError(f"URDF file {path}: root element must be <robot>, got <{root.tag}>")
    _UrdfChecker(path).check(root)
    return root


class _UrdfChecker:
    """The checks of :func:`check_urdf`; ``fail`` builds the message."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, message: str) -> ModelFileError:
        return ModelFileError(f"URDF file {self.path}: {where}: {message}")

    def bad(self, where: str, attr: str, raw: str | None, problem: str) -> ModelFileError:
        shown = "missing" if raw is None else repr(raw)
        return ModelFileError(f"URDF file {self.path}: {where} {attr}={shown}: {problem}")

    # -- numbers
    def number(
        self,
        el: ET.Element,
        attr: str,
        where: str,
        *,
        default: float | None,
        problem: str = "must be a finite number",
    ) -> float:
        raw = el.get(attr)
        if raw is None:
            if default is None:
                raise self.bad(where, attr, raw, "required attribute is missing")
            return default
        text = raw.strip()
        if not _NUMBER.fullmatch(text) or not math.isfinite(float(text)):  # '1e999' overflows
            raise self.bad(where, attr, raw, problem)
        value = float(text)
        return value

    def vector(self, el: ET.Element, attr: str, where: str, *, required: bool) -> np.ndarray:
        raw = el.get(attr)
        if raw is None:
            if required:
                raise self.bad(where, attr, raw, "required attribute is missing")
            return np.zeros(3)
        pieces = [p for p in raw.split(" ") if p]  # urdfdom splits on spaces
        if len(pieces) != 3 or not all(_NUMBER.fullmatch(p) for p in pieces):
            raise self.bad(where, attr, raw, "must be 3 finite numbers separated by spaces")
        value = np.array([float(p) for p in pieces])
        if not np.all(np.isfinite(value)):
            raise self.bad(where, attr, raw, "must be 3 finite numbers separated by spaces")
        return value

    def origin(self, parent: ET.Element, where: str) -> None:
        for origin in parent.findall("origin"):
            for attr in ("xyz", "rpy"):
                self.vector(origin, attr, f"{where}<origin>", required=False)

    def geometry(self, parent: ET.Element, where: str) -> None:
        """The shape urdfdom reads (the first child of ``<geometry>``); it drops a whole
        visual or collision it cannot read."""
        geometry = parent.find("geometry")
        shapes = list(geometry) if geometry is not None else []
        if not shapes or shapes[0].tag not in _GEOMETRY:
            found = f"<{shapes[0].tag}>" if shapes else "nothing"
            raise self.fail(
                f"{where}<geometry>",
                f"must hold one of {['<' + g + '>' for g in _GEOMETRY]}, found {found}",
            )
        el = shapes[0]
        sw = f"{where}<geometry><{el.tag}>"
        for attr in _GEOMETRY[el.tag]:
            if self.number(el, attr, sw, default=None) < 0:
                raise self.bad(sw, attr, el.get(attr), "must be >= 0")
        if el.tag == "box" and np.any(self.vector(el, "size", sw, required=True) < 0):
            raise self.bad(sw, "size", el.get("size"), "must be >= 0")
        if el.tag == "mesh":
            if not el.get("filename"):
                raise self.bad(sw, "filename", el.get("filename"), "a mesh needs a file name")
            self.vector(el, "scale", sw, required=False)

    def material(self, material: ET.Element, where: str) -> None:
        color = material.find("color")
        if color is None:
            return
        raw = color.get("rgba")
        pieces = [p for p in (raw or "").split(" ") if p]
        if len(pieces) != 4 or not all(_NUMBER.fullmatch(p) and 0 <= float(p) <= 1 for p in pieces):
            raise self.bad(f"{where}<color>", "rgba", raw, "must be 4 numbers in [0, 1]")

    # -- the document
    def named(
        self, root: ET.Element, tag: str, found: dict[str, ET.Element]
    ) -> Iterator[tuple[str, ET.Element]]:
        """The ``<tag>`` children of ``root`` with their name attribute, in document order,
        each entered in ``found`` (name -> element) before it is yielded; ModelFileError if one
        has no name or two share one (raised when the loop reaches it)."""
        for el in root.findall(tag):
            name = el.get("name")
            if not name:
                raise self.fail(f"a <{tag}> element", "has no name attribute")
            if name in found:
                raise self.fail(f"{tag} {name!r}", f"the name is used by another <{tag}>")
            found[name] = el
            yield name, el

    def check(self, root: ET.Element) -> None:
        if not root.get("name"):
            raise self.bad("<robot>", "name", root.get("name"), "the robot needs a name")
        for material in root.findall("material"):
            self.material(material, f"<material name={material.get('name')!r}>")
        links: dict[str, ET.Element] = {}
        for name, link in self.named(root, "link", links):
            self.link(name, link)
        parent_of: dict[str, str] = {}
        children: dict[str, list[str]] = {}
        for name, joint in self.named(root, "joint", {}):
            ends = []
            for tag in ("parent", "child"):
                el = joint.find(tag)
                if el is None or not el.get("link"):
                    raise ModelFileError(
                        f"URDF file {self.path}: joint {name!r} has no <{tag} link=...>"
                    )
                target = str(el.get("link"))
                if target not in links:
                    raise self.bad(
                        f"joint {name!r} <{tag}>", "link", target, "names no <link> of the file"
                    )
                ends.append(target)
            parent, child = ends
            if child in parent_of:
                raise self.bad(
                    f"joint {name!r} <child>",
                    "link",
                    child,
                    f"is already the child of joint {parent_of[child]!r} (a link has one parent)",
                )
            parent_of[child] = name
            children.setdefault(parent, []).append(child)
            self.joint(name, joint)
        self.tree(links, parent_of, children)

    def tree(
        self, links: dict[str, ET.Element], parent_of: dict[str, str], children: dict[str, list]
    ) -> None:
        if not links:
            raise self.fail("<robot>", "has no <link>")
        roots = [name for name in links if name not in parent_of]
        if len(roots) != 1:
            raise self.fail(
                "<robot>",
                f"the links must form one tree with one root link, found roots {roots}",
            )
        seen, stack = {roots[0]}, [roots[0]]
        while stack:
            for child in children.get(stack.pop(), []):
                if child not in seen:
                    seen.add(child)
                    stack.append(child)
        if len(seen) != len(links):
            loose = sorted(set(links) - seen)
            raise self.fail(
                "<robot>",
                f"links {loose} are not connected to the root link {roots[0]!r}: their joints "
                "form a loop",
            )

    def link(self, name: str, link: ET.Element) -> None:
        where = f"link {name!r} "
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                self.origin(el, f"{where}<{tag}>")
                self.geometry(el, f"{where}<{tag}>")
                material = el.find("material")
                if tag == "visual" and material is not None:
                    self.material(material, f"{where}<visual><material>")
        inertials = link.findall("inertial")
        if len(inertials) > 1:
            raise self.fail(f"link {name!r}", "has more than one <inertial> element")
        if not inertials:
            return  # a massless frame
        inertial = inertials[0]
        where += "<inertial>"
        self.origin(inertial, where)
        mass_el = inertial.find("mass")
        if mass_el is None:
            raise self.fail(where, "has no <mass value=...> element")
        positive = (
            "mass must be a finite positive number (or 0 with zero inertia: a massless frame)"
        )
        mass = self.number(mass_el, "value", f"{where}<mass>", default=None, problem=positive)
        if not mass >= 0:
            raise self.bad(
                f"{where}<mass>",
                "value",
                mass_el.get("value"),
                positive,
            )
        inertia_el = inertial.find("inertia")
        if inertia_el is None:
            raise self.fail(where, "has no <inertia ixx=... izz=...> element")
        iw = f"{where}<inertia>"
        ixx, ixy, ixz, iyy, iyz, izz = (
            self.number(inertia_el, key, iw, default=None) for key in _INERTIA_KEYS
        )
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        if mass == 0:
            if np.any(tensor != 0):
                raise self.fail(
                    iw,
                    "a massless link (mass 0) must have zero inertia; give it a mass > 0 or "
                    "remove its <inertial> element",
                )
            return
        self.inertia(iw, inertia_el, tensor)

    def inertia(self, where: str, el: ET.Element, tensor: np.ndarray) -> None:
        diagonal = dict(zip(("ixx", "iyy", "izz"), np.diag(tensor), strict=True))
        for key, value in diagonal.items():
            if not value > 0:
                raise self.bad(
                    where, key, el.get(key), "a moment of inertia must be a positive number"
                )
        names = list(diagonal)
        for k, key in enumerate(names):
            others = [names[(k + 1) % 3], names[(k + 2) % 3]]
            total = diagonal[others[0]] + diagonal[others[1]]
            if total < diagonal[key] - INERTIA_TOLERANCE * sum(diagonal.values()):
                raise self.bad(
                    where,
                    key,
                    el.get(key),
                    f"violates the triangle inequality {others[0]} + {others[1]} >= {key} "
                    f"({others[0]} + {others[1]} = {total:.6g}); no rigid body has these moments",
                )
        scale = float(np.trace(tensor))
        eig = np.linalg.eigvalsh(tensor)
        attrs = " ".join(f"{k}={el.get(k)}" for k in _INERTIA_KEYS)
        if not eig[0] > 0:
            raise self.fail(
                f"{where} {attrs}",
                f"the inertia tensor must be positive definite; its principal moments are "
                f"{[float(f'{e:.6g}') for e in eig]} (check the products ixy, ixz, iyz)",
            )
        if eig[0] + eig[1] < eig[2] - INERTIA_TOLERANCE * scale:
            raise self.fail(
                f"{where} {attrs}",
                f"the principal moments {[float(f'{e:.6g}') for e in eig]} violate the triangle "
                "inequality (the two smaller must sum to at least the largest); check the "
                "products ixy, ixz, iyz",
            )

    def joint(self, name: str, joint: ET.Element) -> None:
        where = f"joint {name!r}"
        kind = joint.get("type")
        if kind not in SUPPORTED_URDF_JOINT_TYPES:
            hint = (
                "; the vehicle's free-flyer root is added by load_urdf_model(floating=True), "
                "it is no URDF joint"
                if kind == "floating"
                else ""
            )
            raise self.bad(
                where,
                "type",
                kind,
                f"unsupported joint type; supported: {list(SUPPORTED_URDF_JOINT_TYPES)}{hint}",
            )
        self.origin(joint, f"{where} ")
        if kind != "fixed":
            axis_el = joint.find("axis")
            if axis_el is not None:
                axis = self.vector(axis_el, "xyz", f"{where} <axis>", required=True)
                if not float(np.linalg.norm(axis)) >= _MIN_AXIS_NORM:
                    raise self.bad(
                        f"{where} <axis>", "xyz", axis_el.get("xyz"), "the axis must be non-zero"
                    )
        limit = joint.find("limit")
        if limit is None:
            if kind in ("revolute", "prismatic"):
                raise self.fail(
                    where,
                    f"a {kind} joint needs a <limit lower=... upper=... effort=... "
                    "velocity=...> element",
                )
        elif kind != "fixed":
            lw = f"{where} <limit>"
            lower = self.number(limit, "lower", lw, default=0.0)
            upper = self.number(limit, "upper", lw, default=0.0)
            for attr in ("effort", "velocity"):
                value = self.number(limit, attr, lw, default=None)
                if value < 0:
                    raise self.bad(lw, attr, limit.get(attr), "must be >= 0")
            if kind != "continuous" and lower > upper:
                raise self.bad(
                    lw,
                    "lower",
                    limit.get("lower"),
                    f"lower must be <= upper (upper={limit.get('upper')!r})",
                )
        dynamics = joint.find("dynamics")
        if dynamics is not None:
            for attr in ("damping", "friction"):
                value = self.number(dynamics, attr, f"{where} <dynamics>", default=0.0)
                if value < 0:
                    raise self.bad(f"{where} <dynamics>", attr, dynamics.get(attr), "must be >= 0")


# ---------------------------------------------------------------------------- urdfdom messages
class _Captured:
    def __init__(self) -> None:
        self.data = b""

    def text(self) -> str:
        return self.data.decode("utf-8", "replace")


@contextlib.contextmanager
def _captured_stderr() -> Iterator[_Captured]:
    """Collect what C code (urdfdom's console_bridge) writes to file descriptor 2."""
    captured = _Captured()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr descriptor: nothing to capture
        yield captured
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            sys.stderr.flush()
            os.dup2(tmp.fileno(), 2)
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.data = tmp.read()
