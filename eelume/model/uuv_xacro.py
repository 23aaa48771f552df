"""uuv_simulator / DAVE descriptions as they are published: xacro expansion and the URDF the
toolkit loads.

* :func:`is_xacro` tells a xacro source from an expanded file by its elements, attributes and
  text, never by its comments (an expanded RexROV keeps ``${namespace}`` in a comment).
* :func:`expand_xacro` runs the ``xacro`` package (PyPI, no ROS needed) with ``$(find PKG)``
  resolved from package directories given by the caller (:func:`find_packages`; none given: the
  directories of the environment variable ``ROS_PACKAGE_PATH``) instead of the ROS package
  index, and ``$(arg NAME)`` from the file's ``<xacro:arg default=...>`` or ``args``. The
  resolver is swapped into the ``xacro`` module for the call and restored after it (xacro keeps
  it in module state: one expansion at a time per process).
* :func:`prepare_urdf` makes the edits uuv's descriptions need before Pinocchio can build a
  vehicle model, each reported as a note:

  - the joint of every thruster plugin (``<jointName>``, continuous in uuv: the rotor spins)
    becomes fixed; the toolkit models a thruster as a frame whose thrust is the command;
  - a revolute or prismatic joint with a zero range (``lower == upper``, uuv's sensor mounts)
    becomes fixed;
  - a link on a fixed joint whose inertia tensor is not positive definite (uuv's thrusters:
    1 g with zero moments) gives its mass to its parent: the parent's ``<inertial>`` becomes
    the sum of both (the same lumping Pinocchio does for every fixed joint) and the link stays
    as a massless frame. Links are merged leaves first, so a chain of such links ends in the
    first parent on a moving joint (or the root).

Every error is a :class:`~eelume.errors.ModelFileError` naming the file.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError

__all__ = ["expand_xacro", "find_packages", "is_xacro", "prepare_urdf"]

XACRO_NAMESPACES = ("http://www.ros.org/wiki/xacro", "http://ros.org/wiki/xacro")
_SUBSTITUTION = re.compile(r"\$\{|\$\(")


def is_xacro(root: ET.Element) -> bool:
    """True if the parsed document (comments dropped) has a xacro element, or a ``${...}`` /
    ``$(...)`` substitution in an attribute or a text."""
    for el in root.iter():
        if isinstance(el.tag, str) and any(el.tag.startswith("{" + ns) for ns in XACRO_NAMESPACES):
            return True
        if any(_SUBSTITUTION.search(v) for v in el.attrib.values()):
            return True
        if _SUBSTITUTION.search(el.text or "") or _SUBSTITUTION.search(el.tail or ""):
            return True
    return False


def find_packages(package_paths: Sequence[str | Path]) -> dict[str, Path]:
    """Package name -> directory, from ``package_paths``: each entry ``NAME=DIR`` (that
    package) or ``DIR``, searched as ROS searches ``ROS_PACKAGE_PATH``: every directory below
    it holding a ``package.xml`` is a package named by its ``<name>`` (the search does not
    descend into a package). The first entry naming a package wins."""
    found: dict[str, Path] = {}
    for entry in package_paths:
        text = str(entry)
        name, sep, directory = text.partition("=")
        if sep and name and "/" not in name and os.sep not in name:
            path = Path(directory).expanduser()
            if not path.is_dir():
                raise ModelFileError(f"--package-path {text}: {path} is not a directory")
            found.setdefault(name, path)
            continue
        path = Path(text).expanduser()
        if not path.is_dir():
            raise ModelFileError(f"--package-path {text}: not a directory")
        for package, where in _crawl(path):
            found.setdefault(package, where)
    return found


def _crawl(top: Path) -> Iterator[tuple[str, Path]]:
    for dirpath, dirnames, filenames in os.walk(top):
        here = Path(dirpath)
        if "package.xml" in filenames:
            dirnames[:] = []
            yield _package_name(here), here
        else:
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))


def _package_name(directory: Path) -> str:
    try:
        name = ET.parse(directory / "package.xml").getroot().findtext("name")
    except (ET.ParseError, OSError):
        name = None
    return (name or "").strip() or directory.name


def expand_xacro(
    path: Path,
    package_paths: Sequence[str | Path] = (),
    args: Mapping[str, str] | None = None,
) -> str:
    """The URDF text that ``xacro path`` gives, with ``$(find PKG)`` resolved from
    ``package_paths`` (:func:`find_packages`; empty: ``ROS_PACKAGE_PATH``)."""
    try:
        import xacro
        from xacro import substitution_args
    except ImportError as exc:  # a declared dependency: only a broken install gets here
        raise ModelFileError(
            f"{path}: is a xacro file and the 'xacro' package is not installed "
            "(pip install xacro), or expand it first (`xacro FILE > robot.urdf`)"
        ) from exc
    if not package_paths:
        package_paths = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    packages = find_packages(package_paths)

    def find(pkg: str) -> str:
        if pkg not in packages:
            known = ", ".join(sorted(packages)) or "none"
            raise ModelFileError(
                f"{path}: $(find {pkg}): package {pkg!r} not found on the package path "
                f"(give its directory: --package-path {pkg}=DIR, or a directory above it; "
                f"packages found: {known})"
            )
        return str(packages[pkg].resolve())

    saved = substitution_args._eval_find, substitution_args._eval_dict.get("find")
    substitution_args._eval_find = find
    substitution_args._eval_dict["find"] = find
    log = io.StringIO()
    try:
        with contextlib.redirect_stderr(log):
            doc = xacro.process_file(str(path), mappings=dict(args or {}))
        return doc.toprettyxml(indent="  ")
    except ModelFileError:
        raise
    except Exception as exc:  # xacro raises its own, NameError, SyntaxError, XML errors, ...
        detail = " ".join(log.getvalue().split())[:300]
        raise ModelFileError(
            f"{path}: xacro could not expand it: {exc}" + (f" ({detail})" if detail else "")
        ) from exc
    finally:
        substitution_args._eval_find = saved[0]
        if saved[1] is not None:
            substitution_args._eval_dict["find"] = saved[1]


def prepare_urdf(root: ET.Element, thruster_joints: Sequence[str], notes: list[str]) -> bool:
    """Apply the edits of the module doc to the ``<robot>`` tree ``root`` in place; append one
    note per kind of edit to ``notes``; True if anything changed."""
    joints = root.findall("joint")
    changed = False
    spinning = []
    for joint in joints:
        if joint.get("name") in thruster_joints and joint.get("type") != "fixed":
            spinning.append(f"{joint.get('name')} ({joint.get('type')})")
            joint.set("type", "fixed")
    if spinning:
        notes.append(
            f"{len(spinning)} thruster joints made fixed (the rotor's spin is not modelled; "
            f"thrust acts along the frame's +x): {', '.join(spinning)}."
        )
        changed = True
    mounts = []
    for joint in joints:
        if joint.get("type") in ("revolute", "prismatic") and _zero_range(joint):
            mounts.append(str(joint.get("name")))
            joint.set("type", "fixed")
    if mounts:
        notes.append(
            f"{len(mounts)} revolute/prismatic joints with lower = upper (sensor mounts) made "
            f"fixed: {', '.join(mounts)}."
        )
        changed = True
    merged = _merge_degenerate_inertials(root, joints)
    if merged:
        notes.append(
            f"{len(merged)} links on fixed joints with an inertia tensor that is not positive "
            "definite (point masses) merged into their parents' <inertial> (total mass kept): "
            f"{', '.join(merged)}."
        )
        changed = True
    return changed


def _zero_range(joint: ET.Element) -> bool:
    limit = joint.find("limit")
    if limit is None or limit.get("lower") is None or limit.get("upper") is None:
        return False
    try:
        return float(limit.get("lower", "")) == float(limit.get("upper", ""))
    except ValueError:
        return False


def _floats(text: str | None, n: int) -> np.ndarray | None:
    try:
        values = np.array([float(x) for x in (text or "").split()])
    except ValueError:
        return None
    return values if values.size == n and np.all(np.isfinite(values)) else None


def _origin(el: ET.Element | None) -> pin.SE3 | None:
    """The ``<origin xyz rpy>`` of ``el`` (identity when absent), None if malformed."""
    if el is None:
        return pin.SE3.Identity()
    xyz = _floats(el.get("xyz", "0 0 0"), 3)
    rpy = _floats(el.get("rpy", "0 0 0"), 3)
    if xyz is None or rpy is None:
        return None
    return pin.SE3(pin.rpy.rpyToMatrix(rpy), xyz)


def _inertia(link: ET.Element) -> pin.Inertia | None:
    """The link's spatial inertia in its frame; None without a readable ``<inertial>``."""
    inertial = link.find("inertial")
    if inertial is None:
        return None
    mass_el, tensor_el = inertial.find("mass"), inertial.find("inertia")
    frame = _origin(inertial.find("origin"))
    if mass_el is None or tensor_el is None or frame is None:
        return None
    mass = _floats(mass_el.get("value"), 1)
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    moments = _floats(" ".join(tensor_el.get(k, "x") for k in keys), 6)
    if mass is None or moments is None or mass[0] < 0:
        return None
    ixx, ixy, ixz, iyy, iyz, izz = moments
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return frame.act(pin.Inertia(float(mass[0]), np.zeros(3), tensor))


def _degenerate(link: ET.Element) -> bool:
    inertia = _inertia(link)
    if inertia is None:
        return False
    return bool(inertia.mass == 0 or np.linalg.eigvalsh(inertia.inertia)[0] <= 0)


def _merge_degenerate_inertials(root: ET.Element, joints: list[ET.Element]) -> list[str]:
    links = {link.get("name"): link for link in root.findall("link")}
    parent_joint = {}
    for joint in joints:
        child, parent = joint.find("child"), joint.find("parent")
        if child is not None and parent is not None:
            parent_joint[child.get("link")] = joint
    depth: dict[str | None, int] = {}

    def level(name: str | None, seen: int = 0) -> int:
        if name not in depth:
            joint = parent_joint.get(name)
            parent = joint.find("parent") if joint is not None else None
            if parent is None or seen > len(links):
                depth[name] = 0
            else:
                depth[name] = 1 + level(parent.get("link"), seen + 1)
        return depth[name]

    merged = []
    for name in sorted(links, key=lambda n: -level(n)):  # leaves first
        mount = parent_joint.get(name)
        link = links[name]
        if mount is None or mount.get("type") != "fixed" or not _degenerate(link):
            continue
        parent_el = mount.find("parent")
        parent = links.get(parent_el.get("link") if parent_el is not None else None)
        placement = _origin(mount.find("origin"))
        child = _inertia(link)
        if parent is None or placement is None or child is None:
            continue
        own = _inertia(parent) if parent.find("inertial") is not None else pin.Inertia.Zero()
        if own is None:
            continue
        _write_inertial(parent, own + placement.act(child))
        link.remove(link.find("inertial"))  # type: ignore[arg-type]
        merged.append(str(name))
    return merged


def _write_inertial(link: ET.Element, inertia: pin.Inertia) -> None:
    """Replace the link's ``<inertial>`` by ``inertia`` (origin at the centre of mass, axes of
    the link frame); numbers in repr, which reads back to the same floats."""
    old = link.find("inertial")
    index = list(link).index(old) if old is not None else 0
    if old is not None:
        link.remove(old)
    el = ET.Element("inertial")
    el.text, el.tail = "\n      ", "\n    "
    c = inertia.lever
    ET.SubElement(el, "mass", value=repr(float(inertia.mass))).tail = "\n      "
    ET.SubElement(
        el, "origin", xyz=" ".join(repr(float(x)) for x in c), rpy="0 0 0"
    ).tail = "\n      "
    m = inertia.inertia
    moments = {
        "ixx": m[0, 0],
        "ixy": m[0, 1],
        "ixz": m[0, 2],
        "iyy": m[1, 1],
        "iyz": m[1, 2],
        "izz": m[2, 2],
    }
    ET.SubElement(el, "inertia", {k: repr(float(v)) for k, v in moments.items()}).tail = "\n    "
    link.insert(index, el)
