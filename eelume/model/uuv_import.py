"""uuv_simulator / DAVE hydrodynamics in: ``eelume import-uuv FILE -o SIDECAR``.

Takes the published files unchanged: a xacro source (``.xacro``, or any file with xacro
elements or ``${...}`` / ``$(...)`` outside its comments) is expanded with the ``xacro`` package,
``$(find PKG)`` resolved from ``package_paths`` (``--package-path``;
:mod:`eelume.model.uuv_xacro`) and ``$(arg NAME)`` from ``xacro_args`` (``--xacro-arg
NAME:=VALUE``, as ``roslaunch`` passes them; else the file's defaults); an expanded URDF or
an SDF file is read as it is. A URDF whose thruster joints are continuous, whose sensor mounts
are zero-range revolute joints or whose thrusters are point masses on fixed joints (uuv's own
snippets) is prepared for Pinocchio
(:func:`~eelume.model.uuv_xacro.prepare_urdf`, every edit noted) and written beside the sidecar;
the sidecar then names that URDF.

Reads the Gazebo plugin blocks and writes the sidecar of :mod:`eelume.model.hydro_params`
(``model = "matrices"`` links):

* the underwater-object plugin (``filename`` containing ``underwater_object``, uuv_simulator's
  ``libuuv_underwater_object_ros_plugin.so``, also used by DAVE): ``<fluid_density>`` and per
  ``<link name=...>``: ``<volume>``, ``<center_of_buoyancy>``, ``<neutrally_buoyant>`` and
  ``<hydrodynamic_model>`` of ``<type>`` ``fossen`` (``<added_mass>`` 36 numbers,
  ``<linear_damping>`` and ``<quadratic_damping>`` 6 or 36), ``sphere`` (``<radius>``),
  ``cylinder`` (``<radius>``, ``<length>``, ``<axis>`` i | j | k) or ``box`` (``<length>``,
  ``<width>``, ``<height>``, ``<cd>``), each with uuv_simulator's own formulas
  (``HydrodynamicModel.cc``: the shape models start from the fossen elements and overwrite
  their diagonal entries);
* the thruster plugins (``filename`` containing ``thruster``): ``<linkName>``,
  ``<jointName>`` (its ``<axis>`` is the thrust direction in the thruster link's frame),
  ``<thrustMin>`` / ``<thrustMax>`` (optional, as in uuv; a missing one is taken as
  ``default_thrust_limit``, with a warning: see below), ``<gain>``.

Frame and sign conventions. uuv_simulator (>= 0.6) evaluates the model in the link frame with
y and z flipped ("NED convention": ``ToNEDConvention`` negates y, z of the linear and the
angular velocity, and the forces are flipped back), with SNAME-signed damping: the force is
-D nu with D = -DLin - diag(DNonLin_ii |nu_i|). The sidecar works in the URDF link frame
(x, y, z of the link) with positive damping. With T = diag(1, -1, -1, 1, -1, -1):

    M_A = T Ma T,   D_L = -T DLin T,   d_i = -DNonLin_ii,   CoB and volume unchanged

(the CoB is a point of the link frame in both). Diagonal entries keep their values; a coupling
entry (i, j) changes sign when exactly one of i, j is in {v, w, q, r}. uuv_simulator uses only
the diagonal of a 36-number quadratic damping, and so does the sidecar (noted in its comments).
Published matrices are often not exactly symmetric in their last digit (RexROV's added mass:
10.774 vs 10.775); asymmetry up to ``symmetry_tolerance`` of the largest entry is removed,
(A + A^T) / 2, and noted; more is an error (the sidecar holds symmetric matrices).

Not representable, hence errors: a nonzero ``<linear_damping_forward_speed>`` (DAVE's and
uuv's D_fs: uuv adds u D_fs nu to the damping force, u the forward speed; that couples the
forward speed with every axis and changes sign with u, while the sidecar's damping is
D_L nu + diag(d) |nu| nu: no choice of D_L and d reproduces it), a thruster axis
other than the link's +x (the sidecar's thrusters push along their frame's +x), a negative
thruster gain. uuv_simulator evaluates the velocity at the link origin and applies the force at
the link's centre of mass (Gazebo's ``AddRelativeForce``); the sidecar applies both at the link
origin: where a link's ``<inertial>`` origin is not its frame origin the importer says so.
The shape models' formulas are uuv_simulator's; uuv_simulator >= 0.6 writes the sphere's and
the box's drag into a vector its damping matrix no longer reads (``quadDampCoef`` vs
``DNonLin``), so it simulates them without that drag: the importer keeps the drag uuv's code
computes (0.5 rho Cd A). A ``neutrally_buoyant`` link gets V = m / rho with the CoB at its
centre of mass (uuv's ``SetNeutrallyBuoyant``: buoyancy cancels gravity). The thrust limit is
the smallest min(thrustMax, -thrustMin) of the thrusters (the sidecar has one symmetric
limit). uuv's thruster plugin leaves a missing ``<thrustMin>`` / ``<thrustMax>`` unbounded, the
sidecar needs a finite limit: a missing one is ``default_thrust_limit`` (``--thrust-limit``;
default :data:`DEFAULT_THRUST_LIMIT`, 2000 N, the ``max_thrust`` of uuv_simulator's thruster
manager for the RexROV, uuv_thruster_manager/config/rexrov/thruster_manager.yaml), said so in a
warning and in the sidecar; thruster dynamics (``<dynamics>``) are not modelled
and are noted.

Every error about the description is a :class:`~eelume.errors.ModelFileError` naming the file
and the element; a bad ``default_thrust_limit`` is a :class:`~eelume.errors.ParameterError`, an
output that cannot be written an :class:`~eelume.errors.OutputError` naming it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eelume.errors import ModelFileError, ParameterError
from eelume.model.hydro_params import LinkHydrodynamics, MatrixDrag
from eelume.model.sidecar_writer import MatrixLink, sidecar_toml
from eelume.model.uuv_xacro import expand_xacro, is_xacro, prepare_urdf
from eelume.outputs import check_output, write_text_atomic

__all__ = ["DEFAULT_THRUST_LIMIT", "NED_FLIP", "UuvImport", "import_uuv", "read_uuv"]

NED_FLIP = np.diag([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
"""T of the module doc: uuv_simulator's ``ToNEDConvention`` on a twist or a wrench."""

SYMMETRY_TOLERANCE = 1e-3

DEFAULT_THRUST_LIMIT = 2000.0
"""N: the limit taken for a missing ``<thrustMin>`` / ``<thrustMax>`` (module doc)."""


@dataclass
class UuvImport:
    """What :func:`read_uuv` found: the sidecar's contents, the notes and warnings about the
    conversion, and ``urdf_text``: the prepared URDF when the source was expanded from xacro or
    edited (:func:`~eelume.model.uuv_xacro.prepare_urdf`), else None (the source loads as it
    is). ``urdf``: the URDF the sidecar names (set by :func:`import_uuv` when it writes one)."""

    source: Path
    density: float
    links: dict[str, MatrixLink]
    thrusters: list[str]
    thrust_limit: float
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    urdf_text: str | None = None
    urdf: Path | None = None

    def toml(self) -> str:
        """The sidecar text."""
        urdf = self.urdf or self.source
        header = [
            f"Hydrodynamic and actuator parameters imported from {self.source.name} by",
            "`eelume import-uuv` (uuv_simulator / DAVE plugin blocks; conventions:",
            "eelume/model/uuv_import.py): M_A = T Ma T, D_L = -T DLin T, d = -diag(DNonLin),",
            "T = diag(1, -1, -1, 1, -1, -1). Units: SI.",
            *(f"Warning: {w}" for w in self.warnings),
            *self.notes,
        ]
        thrust_note = "min over the thrusters of min(thrustMax, -thrustMin)"
        if self.warnings:
            thrust_note += "; a missing one: the default, see the warning above"
        return sidecar_toml(
            header=header,
            urdf=urdf.name,
            density=self.density,
            gravity=9.81,
            thrust_limit=self.thrust_limit,
            thrusters=self.thrusters,
            links=self.links,
            density_note="(<fluid_density>)",
            thrust_note=thrust_note,
        )


class _Reader:
    """Parsing helpers whose errors name the file and the element."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, message: str) -> ModelFileError:
        return ModelFileError(f"{self.path}: {where}: {message}")

    def numbers(self, el: ET.Element, where: str, sizes: tuple[int, ...]) -> np.ndarray:
        text = (el.text or "").split()
        try:
            values = np.array([float(x) for x in text])
        except ValueError as exc:
            raise self.fail(where, f"must hold numbers separated by spaces ({exc})") from exc
        if values.size not in sizes or not np.all(np.isfinite(values)):
            raise self.fail(
                where,
                f"expected {' or '.join(map(str, sizes))} finite numbers, got {values.size}: "
                f"{' '.join(text)[:80]!r}",
            )
        return values

    def scalar(self, parent: ET.Element, tag: str, where: str, default: float | None) -> float:
        el = parent.find(tag)
        if el is None:
            if default is None:
                raise self.fail(where, f"<{tag}> is missing")
            return default
        return float(self.numbers(el, f"{where} <{tag}>", (1,))[0])


def read_uuv(
    path: str | Path,
    *,
    package_paths: Sequence[str | Path] = (),
    xacro_args: Mapping[str, str] | None = None,
    default_thrust_limit: float = DEFAULT_THRUST_LIMIT,
    symmetry_tolerance: float = SYMMETRY_TOLERANCE,
) -> UuvImport:
    """Parse the plugin blocks of ``path`` (module doc) into a :class:`UuvImport`, expanding a
    xacro source first (``package_paths``: :func:`~eelume.model.uuv_xacro.find_packages`;
    ``xacro_args``: the values of its ``<xacro:arg>``);
    ``default_thrust_limit`` [N]: a missing ``<thrustMin>`` / ``<thrustMax>``."""
    if not (math.isfinite(default_thrust_limit) and default_thrust_limit > 0):
        raise ParameterError(
            f"default thrust limit (--thrust-limit) must be a finite number > 0 N, got "
            f"{default_thrust_limit}"
        )
    path = Path(path)
    notes: list[str] = []
    root, expanded = _parse_description(path, package_paths, xacro_args, notes)
    r = _Reader(path)
    inertials = _inertials(root)
    joints = {j.get("name"): j for j in root.iter("joint")}
    hydro_plugins, thruster_plugins = [], []
    for plugin in root.iter("plugin"):
        filename = plugin.get("filename", "")
        if "underwater_object" in filename:
            hydro_plugins.append(plugin)
        elif "thruster" in filename:
            thruster_plugins.append(plugin)
    if not hydro_plugins:
        raise ModelFileError(
            f"{path}: no underwater-object plugin (<plugin filename='..underwater_object..'>)"
        )
    density, links = _hydro_links(r, hydro_plugins, inertials, symmetry_tolerance, notes)
    thrusters, limits, thruster_joints, unbounded = [], [], [], []
    for plugin in thruster_plugins:
        name, joint_name, limit, missing = _thruster(r, plugin, joints, default_thrust_limit)
        thrusters.append(name)
        limits.append(limit)
        thruster_joints.append(joint_name)
        if missing:
            unbounded.append(name if len(missing) == 2 else f"{name} ({missing[0]})")
    if len(set(thrusters)) != len(thrusters):
        raise ModelFileError(f"{path}: a thruster link is named by two thruster plugins")
    lagged = [
        p.findtext("linkName", "").strip()
        for p in thruster_plugins
        if p.find("dynamics") is not None
    ]
    if lagged:
        notes.append(f"Thruster <dynamics> not modelled (thrust = command): {', '.join(lagged)}.")
    thrust_limit = min(limits) if limits else math.inf
    warnings = []
    if unbounded:
        warnings.append(
            f"{len(unbounded)} thrusters without <thrustMin>/<thrustMax> (uuv_simulator leaves "
            f"them unbounded): taken as {default_thrust_limit:g} N (--thrust-limit; the default "
            "is uuv's RexROV thruster manager's max_thrust); give the real limit: "
            + ", ".join(unbounded)
            + "."
        )
    if not thrusters:
        notes.append("No thruster plugin found: no thrusters.")
    urdf_text = _prepared_urdf(root, path, [j for j in thruster_joints if j], expanded, notes)
    return UuvImport(
        path, density, links, thrusters, thrust_limit, notes, warnings, urdf_text=urdf_text
    )


def _parse_description(
    path: Path,
    package_paths: Sequence[str | Path],
    xacro_args: Mapping[str, str] | None,
    notes: list[str],
) -> tuple[ET.Element, bool]:
    """(root element, expanded by xacro?) of the description at ``path``; ModelFileError for a
    missing file or XML that is not well formed (before or after xacro)."""
    if not path.is_file():
        raise ModelFileError(f"uuv_simulator description not found: {path}")
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelFileError(f"{path} is not well-formed XML: {exc}") from exc
    expanded = path.suffix == ".xacro" or is_xacro(root)
    if expanded:
        text = expand_xacro(path, package_paths, xacro_args)
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ModelFileError(f"{path}: xacro's output is not well-formed XML: {exc}") from exc
        if is_xacro(root):
            raise ModelFileError(f"{path}: xacro's output still holds xacro elements or ${{...}}")
        notes.append(f"Expanded from {path.name} with xacro.")
    return root, expanded


def _hydro_links(
    r: _Reader,
    plugins: list[ET.Element],
    inertials: dict[str, tuple[float, np.ndarray]],
    symmetry_tolerance: float,
    notes: list[str],
) -> tuple[float, dict[str, MatrixLink]]:
    """(fluid density [kg/m^3], the sidecar's links by name) of the underwater-object
    ``plugins`` (:func:`_link` per ``<link>``; a link named twice is an error)."""
    links: dict[str, MatrixLink] = {}
    density = math.nan
    for plugin in plugins:
        where = f"<plugin name={plugin.get('name')!r}>"
        density = r.scalar(plugin, "fluid_density", where, None)
        if not density > 0:
            raise r.fail(f"{where} <fluid_density>", f"must be > 0 kg/m^3, got {density}")
        for link_el in plugin.findall("link"):
            name = link_el.get("name")
            lw = f"{where} <link name={name!r}>"
            if not name:
                raise r.fail(f"{where} <link>", "a link needs a name attribute")
            if name in links:
                raise r.fail(lw, "given twice")
            link = _PluginLink(link_el, lw, name, density, inertials, notes)
            links[name] = _link(r, link, symmetry_tolerance)
    return density, links


def _prepared_urdf(
    root: ET.Element, path: Path, thruster_joints: list[str], expanded: bool, notes: list[str]
) -> str | None:
    """The URDF prepared for Pinocchio (:func:`~eelume.model.uuv_xacro.prepare_urdf`), or None
    where the source needs no change; ModelFileError for a xacro source that is no URDF."""
    if root.tag == "robot":
        changed = prepare_urdf(root, thruster_joints, notes)
        if changed or expanded:
            ET.indent(root, space="  ")
            return (
                '<?xml version="1.0"?>\n'
                f"<!-- prepared by eelume import-uuv from {path.name} (notes: the sidecar) -->\n"
                + ET.tostring(root, encoding="unicode")
                + "\n"
            )
        return None
    if expanded:
        raise ModelFileError(
            f"{path}: xacro's output is no URDF (root <{root.tag}>), and only a URDF is "
            "prepared for the toolkit; for the sidecar alone, expand it to a file "
            f"(`xacro {path.name} > model.sdf`) and import that"
        )
    return None


def import_uuv(
    path: str | Path,
    out: str | Path,
    *,
    urdf_out: str | Path | None = None,
    package_paths: Sequence[str | Path] = (),
    xacro_args: Mapping[str, str] | None = None,
    default_thrust_limit: float = DEFAULT_THRUST_LIMIT,
    symmetry_tolerance: float = SYMMETRY_TOLERANCE,
) -> UuvImport:
    """:func:`read_uuv` and write the sidecar to ``out`` (written whole: a temporary file
    renamed); returns what was imported. Every output is checked first
    (:func:`eelume.outputs.check_output`: never an input file, never in a finished run
    directory, its directory must exist): OutputError otherwise. When the source needed
    preparing (``UuvImport.urdf_text``), the prepared URDF is written to ``urdf_out``
    (default: beside ``out``, ``NAME.urdf`` for ``NAME.hydro.toml``; ``NAME.imported.urdf`` if
    that is the source itself) and the sidecar names it; the source is never written."""
    out = check_output(out, inputs=[path], option="-o")
    result = read_uuv(
        path,
        package_paths=package_paths,
        xacro_args=xacro_args,
        default_thrust_limit=default_thrust_limit,
        symmetry_tolerance=symmetry_tolerance,
    )
    if result.urdf_text is not None:
        target = Path(urdf_out) if urdf_out is not None else _urdf_beside(out, result.source)
        target = check_output(target, inputs=[path, out], option="--urdf")
        write_text_atomic(target, result.urdf_text)
        result.urdf = target
    write_text_atomic(out, result.toml())
    return result


def _urdf_beside(out: Path, source: Path) -> Path:
    stem = out.name.removesuffix(".toml").removesuffix(".hydro")
    target = out.with_name(stem + ".urdf")
    if target.resolve() == source.resolve():
        target = out.with_name(stem + ".imported.urdf")
    return target


def _inertials(root: ET.Element) -> dict[str, tuple[float, np.ndarray]]:
    """link name -> (mass, CoG in the link frame) from URDF ``<inertial>`` (``<mass
    value>``, ``<origin xyz>``) or SDF (``<mass>``, ``<pose>``)."""
    out = {}
    for link in root.iter("link"):
        inertial = link.find("inertial")
        name = link.get("name")
        if inertial is None or not name:
            continue
        mass_el = inertial.find("mass")
        if mass_el is None:
            continue
        try:
            mass = float(mass_el.get("value", mass_el.text or "nan"))
            origin = inertial.find("origin")
            pose = inertial.find("pose")
            if origin is not None:
                cog = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()])
            elif pose is not None:
                cog = np.array([float(x) for x in (pose.text or "0 0 0").split()[:3]])
            else:
                cog = np.zeros(3)
        except ValueError:
            continue  # a malformed inertial is the URDF checker's business
        out[name] = (mass, cog)
    return out


def _matrix(
    r: _Reader, values: np.ndarray, where: str, tolerance: float, notes: list[str], name: str
) -> np.ndarray:
    m = values.reshape(6, 6) if values.size == 36 else np.diag(values)
    gap = float(np.abs(m - m.T).max())
    scale = max(float(np.abs(m).max()), 1e-300)
    if gap > tolerance * scale:
        raise r.fail(
            where,
            f"not symmetric (max |A - A^T| = {gap:.4g}, above {tolerance:g} of its largest "
            "entry); the sidecar holds symmetric matrices",
        )
    if gap > 0:
        notes.append(f"{name}: {where.split()[-1]} symmetrized, max |A - A^T| = {gap:.4g}.")
    return 0.5 * (m + m.T)


@dataclass(frozen=True)
class _PluginLink:
    """One ``<link>`` element ``el`` of an underwater-object plugin, as it is read: ``where`` it
    stands (for the errors), the link's ``name``, the plugin's fluid density ``rho``
    [kg/m^3], the URDF links' (mass, CoG) ``inertials`` and the import's ``notes``."""

    el: ET.Element
    where: str
    name: str
    rho: float
    inertials: dict[str, tuple[float, np.ndarray]]
    notes: list[str]


def _link(r: _Reader, link: _PluginLink, tolerance: float) -> MatrixLink:
    """The sidecar link of one plugin ``<link>``: its Fossen, shape and buoyancy terms
    converted from uuv_simulator's NED / SNAME conventions (module doc) and validated."""
    where, name, rho = link.where, link.name, link.rho
    model = link.el.find("hydrodynamic_model")
    if model is None:
        raise r.fail(where, "<hydrodynamic_model> is missing")
    mw = f"{where} <hydrodynamic_model>"
    type_el = model.find("type")
    kind = (type_el.text or "").strip() if type_el is not None else ""
    if kind not in ("fossen", "sphere", "cylinder", "box"):
        raise r.fail(
            f"{mw} <type>", f"must be fossen, sphere, cylinder or box, got {kind or 'nothing'!r}"
        )
    Ma, DLin, DNonLin = _fossen_terms(r, model, mw, name, tolerance, link.notes)
    _shape_terms(r, model, mw, kind, rho, Ma, DNonLin)
    volume, cob = _buoyancy(r, link)
    T = NED_FLIP
    added = T @ Ma @ T
    linear = -(T @ DLin @ T)
    quad = -DNonLin
    try:
        LinkHydrodynamics(
            name,
            volume,
            np.asarray(cob, dtype=float),
            added,
            linear,
            MatrixDrag(added, linear, quad),
        )
    except ParameterError as exc:
        raise r.fail(mw, f"after conversion: {exc}") from exc
    if np.any(quad < 0):
        raise r.fail(f"{mw} <quadratic_damping>", "SNAME-signed coefficients must be <= 0")
    return MatrixLink(
        volume=float(volume),
        cob=np.asarray(cob, dtype=float),
        added_mass=added,
        linear_damping=linear,
        quadratic_damping=quad,
        note=f"uuv_simulator {kind} model of link {name!r}",
    )


def _fossen_terms(
    r: _Reader, model: ET.Element, mw: str, name: str, tolerance: float, notes: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ma, DLin (6 x 6), DNonLin (6,)) of a ``<hydrodynamic_model>``'s Fossen elements, in
    uuv_simulator's frame and signs (every shape model starts from them); a forward-speed
    damping is refused (not representable in the sidecar)."""
    Ma = np.zeros((6, 6))
    DLin = np.zeros((6, 6))
    DNonLin = np.zeros(6)
    for tag, sizes in (("added_mass", (36,)), ("linear_damping", (6, 36))):
        found = model.find(tag)
        if found is not None:
            tw = f"{mw} <{tag}>"
            m = _matrix(r, r.numbers(found, tw, sizes), tw, tolerance, notes, name)
            if tag == "added_mass":
                Ma = m
            else:
                DLin = m
    quad_el = model.find("quadratic_damping")
    if quad_el is not None:
        values = r.numbers(quad_el, f"{mw} <quadratic_damping>", (6, 36))
        if values.size == 36:
            full = values.reshape(6, 6)
            DNonLin = np.diag(full).copy()
            if np.any(full - np.diag(DNonLin)):
                notes.append(
                    f"{name}: off-diagonal quadratic damping dropped (uuv_simulator uses only "
                    "the diagonal)."
                )
        else:
            DNonLin = values
    forward = model.find("linear_damping_forward_speed")
    if forward is not None:
        tag = f"{mw} <linear_damping_forward_speed>"
        if np.any(r.numbers(forward, tag, (6, 36))):
            raise r.fail(
                tag,
                "not representable: uuv adds u D_fs nu (u the forward speed) to the damping "
                "force, coupling u with every axis and changing sign with u; the sidecar's "
                "damping is D_L nu + diag(d) |nu| nu. Fold it into <linear_damping> at your "
                "cruise speed (DLin + u0 D_fs) and remove it",
            )
    return Ma, DLin, DNonLin


def _shape_terms(
    r: _Reader,
    model: ET.Element,
    mw: str,
    kind: str,
    rho: float,
    Ma: np.ndarray,
    DNonLin: np.ndarray,
) -> None:
    """Add a sphere's, cylinder's or box's added mass and quadratic drag (uuv_simulator's
    formulas, fluid density ``rho`` [kg/m^3]) to ``Ma`` and ``DNonLin``, in place."""
    if kind == "sphere":
        radius = _positive(r, model, "radius", mw)
        Ma[[0, 1, 2], [0, 1, 2]] = 2.0 / 3.0 * rho * math.pi * radius**3
        DNonLin[:3] = -0.5 * rho * 0.5 * math.pi * radius**2  # Cd = 0.5 (subcritical)
    elif kind == "cylinder":
        _cylinder(r, model, mw, rho, Ma, DNonLin)
    elif kind == "box":
        length = _positive(r, model, "length", mw)
        width = _positive(r, model, "width", mw)
        height = _positive(r, model, "height", mw)
        cd = r.scalar(model, "cd", mw, 1.0)
        DNonLin[:3] = -0.5 * cd * rho * np.array([width * height, length * height, width * length])


def _buoyancy(r: _Reader, link: _PluginLink) -> tuple[float, np.ndarray]:
    """(displaced volume [m^3], centre of buoyancy [m], link frame) of one ``<link>``: from
    ``<volume>`` and ``<center_of_buoyancy>``, or V = m / rho at the CoG where it is
    ``<neutrally_buoyant>``."""
    el, where, name, rho, notes = link.el, link.where, link.name, link.rho, link.notes
    mass, cog = link.inertials.get(name, (math.nan, np.zeros(3)))
    neutral_el = el.find("neutrally_buoyant")
    neutral = neutral_el is not None and (neutral_el.text or "").strip().lower() in ("1", "true")
    if neutral:
        if not mass > 0:
            raise r.fail(f"{where} <neutrally_buoyant>", f"needs the mass of link {name!r}")
        volume, cob = mass / rho, cog
        notes.append(f"{name}: neutrally buoyant, V = m / rho = {volume:.6g} m^3, CoB = CoG.")
    else:
        volume = r.scalar(el, "volume", where, None)
        cob_el = el.find("center_of_buoyancy")
        cob = (
            r.numbers(cob_el, f"{where} <center_of_buoyancy>", (3,))
            if cob_el is not None
            else np.zeros(3)
        )
        if not volume >= 0:
            raise r.fail(f"{where} <volume>", f"must be >= 0 m^3, got {volume}")
    if np.any(cog):
        notes.append(
            f"{name}: CoG {cog.tolist()} m is not the link origin; uuv applies the force at the "
            "CoG, the sidecar at the origin."
        )
    return volume, cob


def _positive(r: _Reader, model: ET.Element, tag: str, where: str) -> float:
    value = r.scalar(model, tag, where, None)
    if not value > 0:
        raise r.fail(f"{where} <{tag}>", f"must be > 0 m, got {value}")
    return value


def _cylinder(
    r: _Reader, model: ET.Element, where: str, rho: float, Ma: np.ndarray, DNonLin: np.ndarray
) -> None:
    """uuv_simulator's HMCylinder (its formulas, including the axial added mass rho pi r^2)."""
    radius = _positive(r, model, "radius", where)
    length = _positive(r, model, "length", where)
    axis_el = model.find("axis")
    axis = (axis_el.text or "").strip() if axis_el is not None else ""
    if axis not in ("i", "j", "k"):
        raise r.fail(f"{where} <axis>", f"must be i, j or k, got {axis or 'nothing'!r}")
    ratio = length / (2 * radius)
    cd_circ = 0.91 if ratio <= 1 else 0.85 if ratio <= 2 else 0.87 if ratio <= 4 else 0.99
    cd_length = (
        0.63
        if ratio <= 1
        else 0.68
        if ratio <= 2
        else 0.74
        if ratio <= 5
        else 0.82
        if ratio <= 10
        else 0.98
    )
    ma_length = rho * math.pi * radius**2 * length
    ma_circ = rho * math.pi * radius**2
    ma_torque = rho * math.pi * radius**2 * length**3 / 12
    d_circ = -0.5 * cd_circ * math.pi * radius**2 * rho
    d_length = -0.5 * cd_length * radius * length * rho
    a = "ijk".index(axis)
    for i in range(3):
        Ma[i, i] = ma_circ if i == a else ma_length
        DNonLin[i] = d_circ if i == a else d_length
        if i != a:
            Ma[3 + i, 3 + i] = ma_torque


def _thruster(
    r: _Reader, plugin: ET.Element, joints: dict[str | None, ET.Element], default: float
) -> tuple[str, str, float, list[str]]:
    """(link, joint name or "", the symmetric limit min(thrustMax, -thrustMin), the limit
    tags missing)."""
    where = f"<plugin name={plugin.get('name')!r}>"
    link_el = plugin.find("linkName")
    link = (link_el.text or "").strip() if link_el is not None else ""
    if not link:
        raise r.fail(f"{where} <linkName>", "missing: the thruster link")
    gain = r.scalar(plugin, "gain", where, 1.0)
    if not gain > 0:
        raise r.fail(
            f"{where} <gain>", f"must be > 0 (a reversed thruster: flip its frame), got {gain}"
        )
    lo = r.scalar(plugin, "thrustMin", where, -default)
    hi = r.scalar(plugin, "thrustMax", where, default)
    missing = [tag for tag in ("thrustMin", "thrustMax") if plugin.find(tag) is None]
    if not (lo < 0 < hi):
        raise r.fail(where, f"needs thrustMin < 0 < thrustMax, got {lo}, {hi}")
    joint_el = plugin.find("jointName")
    joint_name = (joint_el.text or "").strip() if joint_el is not None else ""
    if joint_name:
        joint = joints.get(joint_name)
        if joint is None:
            raise r.fail(f"{where} <jointName>", f"no joint {joint_name!r} in the file")
        axis_el = joint.find("axis")
        raw = axis_el.get("xyz") if axis_el is not None else None
        if raw is None and axis_el is not None:  # SDF: <axis><xyz>..</xyz></axis>
            xyz = axis_el.find("xyz")
            raw = xyz.text if xyz is not None else None
        try:
            axis = np.array([float(x) for x in (raw or "1 0 0").split()])
        except ValueError as exc:
            raise r.fail(
                f"<joint name={joint_name!r}> <axis>", f"xyz must be 3 numbers, got {raw!r}"
            ) from exc
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
        finite = math.isfinite(norm) and norm > 0  # (an inf or NaN entry: no unit axis)
        if not finite or not np.allclose(axis / norm, [1, 0, 0], atol=1e-9):
            raise r.fail(
                f"<joint name={joint_name!r}> <axis>",
                f"thrust axis {axis.tolist()}: the sidecar's thrusters push along their frame's "
                "+x; rotate the thruster link so that its x is the thrust axis",
            )
    return link, joint_name, min(hi, -lo), missing
