"""Writing sidecar files (format ``eelume-hydro/1`` of :mod:`eelume.model.hydro_params`) with
``model = "matrices"`` links: one writer for the generated BlueVolta sidecar
(:mod:`eelume.model.bluevolta`) and the uuv_simulator importer (:mod:`eelume.model.uuv_import`).

Numbers are written with :data:`DIGITS` significant digits (:func:`number`): far more than any
physical parameter is known to, and few enough that a last-bit difference of the arithmetic that
computed them (another NumPy, libm or BLAS) leaves the text unchanged, so a generated file is
reproducible to the byte (the BlueVolta sidecar is computed with NumPy and Pinocchio from
example-robot-data's URDF).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DIGITS", "TINY", "MatrixLink", "key", "link_toml", "number", "sidecar_toml", "vector"]

#: Significant digits of every number a generator writes (:func:`number`).
DIGITS = 12
#: Magnitudes below this are written as 0.0: a zero computed by cancellation may come out as
#: 1e-17 on another platform; no parameter of these files is that small in SI units.
TINY = 1e-12


@dataclass(frozen=True)
class MatrixLink:
    """One ``[links.NAME]`` table: volume [m^3], CoB [m] (link frame), 6x6 added mass and
    linear damping and 6 quadratic coefficients about the link origin (LOCAL, [u v w p q r]);
    ``note``: comment lines written above the numbers."""

    volume: float
    cob: np.ndarray
    added_mass: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray
    note: str = ""


def number(x: float) -> str:
    """``x`` rounded to :data:`DIGITS` significant digits, as a TOML (and URDF) float.

    Always a float literal (``2.0``, not ``2``); a magnitude below :data:`TINY` and ``-0.0`` are
    written as ``0.0``; ``inf`` and ``nan`` as TOML writes them.
    """
    x = float(x)
    text = "0.0" if abs(x) < TINY else f"{x:.{DIGITS}g}"
    if text.lstrip("-") in ("inf", "nan") or any(c in text for c in ".e"):
        return text
    return text + ".0"


def vector(v: Sequence[float] | np.ndarray) -> str:
    """A TOML array of the numbers, each as :func:`number` writes it."""
    return "[" + ", ".join(number(x) for x in v) + "]"


def key(name: str) -> str:
    """``name`` as a TOML key: bare if it can be, else quoted (e.g. ``"rexrov/base_link"``)."""
    if re.fullmatch(r"[A-Za-z0-9_-]+", name):
        return name
    return _string(name)


def _string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def link_toml(name: str, link: MatrixLink) -> list[str]:
    """The lines of one ``[links.NAME]`` table (``model = "matrices"``)."""
    notes = [f"# {line}" for line in link.note.splitlines()] if link.note else []
    return [
        f"[links.{key(name)}]",
        *notes,
        'model = "matrices"',
        f"volume = {number(link.volume)}  # m^3",
        f"center_of_buoyancy = {vector(link.cob)}  # m, link frame",
        "added_mass = [",
        *("  " + vector(row) + "," for row in link.added_mass),
        "]",
        "linear_damping = [",
        *("  " + vector(row) + "," for row in link.linear_damping),
        "]",
        f"quadratic_damping = {vector(link.quadratic_damping)}",
        "",
    ]


def sidecar_toml(
    *,
    header: Sequence[str],
    urdf: str,
    density: float,
    gravity: float,
    thrust_limit: float,
    thrusters: Sequence[str],
    links: dict[str, MatrixLink],
    density_note: str = "",
    thrust_note: str = "",
) -> str:
    """A whole sidecar: ``header`` comment lines, fluid, actuators, the links in order."""
    out = [f"# {line}" if line else "#" for line in header]
    out += [
        'format = "eelume-hydro/1"',
        f'urdf = "{urdf}"',
        "",
        "[fluid]",
        f"density = {number(density)}  # kg/m^3{' ' + density_note if density_note else ''}",
        f"gravity = {number(gravity)}  # m/s^2, along -z of the world",
        "current = [0.0, 0.0, 0.0]  # m/s, constant ocean current in the world frame",
        "",
        "[actuators]",
        f"thrust_limit = {number(thrust_limit)}  # N, |thrust| of every thruster"
        + (f" ({thrust_note})" if thrust_note else ""),
        "# each thruster pushes along its frame's +x axis. Joint torque limits are the URDF",
        "# <limit effort=...> of the joints.",
        "thrusters = [" + ", ".join(_string(t) for t in thrusters) + "]",
        "",
    ]
    for name, link in links.items():
        out += link_toml(name, link)
    return "\n".join(out)
