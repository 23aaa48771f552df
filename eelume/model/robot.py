"""Loading robot descriptions into Pinocchio models, with clear errors.

The Eelume URDF (``urdf/eelume.urdf``, installed as ``eelume.urdf``) is loaded with a
``JointModelFreeFlyer`` root: nq = 15, nv = 14, q = [p (world, m), quaternion (x, y, z, w),
theta (rad)], v = zeta = [body-fixed linear (m/s), body-fixed angular (rad/s), theta_dot (rad/s)]
exactly as in the paper (eq. 3).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pinocchio as pin

from eelume.errors import ModelFileError

__all__ = [
    "DESCRIPTION_DIR",
    "EELUME_HYDRO",
    "EELUME_URDF",
    "load_eelume_model",
    "load_urdf_model",
]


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
    ``floating=False`` gives a fixed-base model. Raises :class:`ModelFileError` naming the file
    (and the XML element where it can) if the file is missing or malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"URDF file not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelFileError(f"URDF file {path} is not well-formed XML: {exc}") from exc
    if root.tag != "robot":
        raise ModelFileError(f"URDF file {path}: root element must be <robot>, got <{root.tag}>")
    for link in root.iter("link"):
        if not link.get("name"):
            raise ModelFileError(f"URDF file {path}: a <link> element has no name attribute")
        mass = link.find("inertial/mass")
        if mass is not None:
            _positive_attr(path, f"link {link.get('name')!r} <inertial><mass>", mass, "value")
    for joint in root.iter("joint"):
        name = joint.get("name")
        for tag in ("parent", "child"):
            el = joint.find(tag)
            if el is None or not el.get("link"):
                raise ModelFileError(f"URDF file {path}: joint {name!r} has no <{tag} link=...>")
    try:
        if floating:
            return pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        return pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise ModelFileError(f"Pinocchio could not load URDF file {path}: {exc}") from exc


def _positive_attr(path: Path, where: str, element: ET.Element, attr: str) -> float:
    raw = element.get(attr)
    try:
        value = float(raw) if raw is not None else float("nan")
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise ModelFileError(f"URDF file {path}: {where} {attr}={raw!r} must be a positive number")
    return value


def load_eelume_model() -> pin.Model:
    """The Eelume AIAUV of docs/model.md with a free-flyer root (nq = 15, nv = 14)."""
    return load_urdf_model(EELUME_URDF, floating=True)
