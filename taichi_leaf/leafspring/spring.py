"""The parametric multi-leaf spring: TOML definition, hex8 mesh of the free leaves, beam-theory rates.

Geometry (SI units): x along the spring (x < 0 towards the front eye), y across the width, z up; the
spring centre is at x = 0 and the main leaf's top surface at the centre at z = 0. Every leaf is a
rectangular strip of length ``length`` (its mid-surface arc length, i.e. its developed, flat length:
for the main leaf the eye-to-eye distance of the flattened spring) bent on its free circular arc,
centre of curvature above (ends up: positive camber). Leaf 1 is the main leaf, leaves 2..n lie below
it, each one no longer than the one above. Eye model ``end_face``: no rolled eye is meshed; the eye
pins act on the end faces of the main leaf (node sets 'eye_front', 'eye_rear').

Stacking: each leaf sits as high as it can without penetrating the leaf above, touching it where the
gap between the two free arcs is smallest. A lower leaf with a smaller free radius (the usual design)
touches at its tips and leaves a gap at the centre (the nip), which the preload stage closes by
pulling the leaves together at the clamp, building the prestress of the paper's stage 1. A flatter
lower leaf touches at the centre.
"""

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from ..fe import mesh as hexmesh
from ..fe.config import Material
from ..files import read_text, tomllib

# Largest half-angle of a free leaf arc, length / (2 radius): far beyond any real spring, and it keeps
# the arc-height -> radius relation one-to-one.
MAX_HALF_ANGLE = math.pi / 3
# Least span (clamp edge to eye) / thickness of any leaf: the spring bends as a beam (at 5 shear adds ~3 %
# to a cantilever's deflection, (E / 4 kappa G) (t / L)^2) as the hex8 mesh and the beam-theory rates assume.
MIN_SLENDERNESS = 5.0


class SpringWarning(UserWarning):
    """A spring parameter that is unusual but can be modelled."""


class SpringError(ValueError):
    """A bad spring parameter; ``table``, ``leaf`` (1-based or None) and ``param`` locate it."""

    def __init__(self, table, param, message, leaf=None):
        self.table, self.param, self.leaf, self.message = table, param, leaf, message
        where = f"leaf {leaf}" if leaf is not None else f"[{table}]"
        super().__init__(f"{where}: {param}: {message}")


def _number(table, param, value, unit, leaf=None, allow_inf=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpringError(table, param, f"{value!r} must be a number ({unit})", leaf)
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise SpringError(table, param, f"{value!r} must be finite ({unit})", leaf)
    return float(value)


def _positive(table, param, value, unit, leaf=None):
    if not _number(table, param, value, unit, leaf) > 0:
        raise SpringError(table, param, f"{value!r} must be > 0 {unit}", leaf)
    return float(value)


def _count(table, param, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SpringError(table, param, f"{value!r} must be an integer >= 1")
    return value


def arc_height(radius, length):
    """Sagitta of a circular arc of the given length: radius (1 - cos(length / (2 radius))); 0 if flat."""
    if math.isinf(radius):
        return 0.0
    return radius * (1 - math.cos(length / (2 * radius)))


def radius_from_arc_height(height, length):
    """The radius of the circular arc of the given length and sagitta (inverse of ``arc_height``).

    Solves height / length = (1 - cos a) / (2 a) for the half-angle a = length / (2 radius) in
    (0, MAX_HALF_ANGLE], where the right side increases with a; height 0 means a flat leaf (inf).
    """
    if height == 0:
        return math.inf
    ratio = height / length
    top = (1 - math.cos(MAX_HALF_ANGLE)) / (2 * MAX_HALF_ANGLE)
    if not 0 < ratio <= top:
        raise ValueError(f"arc height {height!r} m: must lie in [0, {top * length:.4g}] m for an arc of length "
                         f"{length!r} m (half-angle <= {math.degrees(MAX_HALF_ANGLE):.0f} degrees)")
    a = brentq(lambda a: (1 - math.cos(a)) / (2 * a) - ratio, 1e-12, MAX_HALF_ANGLE, xtol=1e-15, rtol=1e-15)
    return length / (2 * a)


@dataclass(frozen=True)
class Leaf:
    """One leaf: length (mid-surface arc length, m), thickness, width (m), free radius (m, inf = flat)."""

    length: float
    thickness: float
    width: float
    free_radius: float

    def __post_init__(self):
        for name in ("length", "thickness", "width"):
            _positive("leaf", name, getattr(self, name), "m")
        r = _number("leaf", "free_radius", self.free_radius, "m", allow_inf=True)
        if not r > 0:
            raise SpringError("leaf", "free_radius", f"{r!r} must be > 0 m (inf for a flat leaf)")
        if self.length / (2 * r) > MAX_HALF_ANGLE:
            raise SpringError("leaf", "free_radius", f"{r!r} m is too small for the length {self.length!r} m: the "
                              f"arc's half-angle length / (2 radius) exceeds {math.degrees(MAX_HALF_ANGLE):.0f} "
                              f"degrees (radius >= {self.length / (2 * MAX_HALF_ANGLE):.4g} m)")
        if r <= self.thickness / 2:
            raise SpringError("leaf", "free_radius", f"{r!r} m must exceed half the thickness "
                              f"({self.thickness / 2!r} m) so the top surface has a positive radius")

    @property
    def curvature(self):
        """1 / free radius (1/m), 0 for a flat leaf."""
        return 1.0 / self.free_radius

    @property
    def arc_height(self):
        """Free arc height (sagitta of the mid-surface) over the leaf's own length, m."""
        return arc_height(self.free_radius, self.length)


# Default S-N curve: 51CrV4 leaf-spring steel, quenched and tempered, rotating bending at R = -1, polished
# specimens: Basquin sigma_a = sigma_f' (2 N)^b with sigma_f' = 2005.68 MPa, b = -0.082 (Gomes et al.,
# Metals 15 (2025) 152, doi:10.3390/met15020152, Basquin fit of the polished series). Shot-peened serial
# leaf springs of heavy trucks reached about the life of such smooth specimens in three-point bend tests
# (doi:10.1111/j.1460-2695.2011.01661.x: "nearly no life improvement due to the manufacturing"), so the
# smooth-specimen curve stands for the shot-peened leaf surface. 2 N = 1e7 reversals: 534 MPa.
DEFAULT_SN_SOURCE = ("51CrV4, rotating bending R = -1, polished: Gomes et al., Metals 15 (2025) 152, "
                     "doi:10.3390/met15020152; shot-peened leaves ~ smooth specimens: doi:10.1111/j.1460-2695.2011.01661.x")
MEAN_STRESS = ("swt", "goodman")


@dataclass(frozen=True)
class SNCurve:
    """Basquin S-N curve of the leaf surface: fully reversed amplitude sigma_a = strength_coefficient (2 N)^-exponent
    (Pa; exponent = -b > 0), the mean-stress correction ('swt': Smith-Watson-Topper, 'goodman': needs
    ultimate_strength, Pa) and where the numbers come from."""

    strength_coefficient: float = 2005.68e6
    exponent: float = 0.082
    mean_stress: str = "swt"
    ultimate_strength: float = None
    source: str = DEFAULT_SN_SOURCE

    def __post_init__(self):
        _positive("fatigue", "strength_coefficient", self.strength_coefficient, "Pa")
        if not 0 < _number("fatigue", "exponent", self.exponent, "1") < 1:
            raise SpringError("fatigue", "exponent", f"{self.exponent!r} must lie in (0, 1): the magnitude of "
                              f"Basquin's b (sigma_a = sigma_f' (2N)^-exponent falls with N; steels 0.05-0.15)")
        if self.mean_stress not in MEAN_STRESS:
            raise SpringError("fatigue", "mean_stress", f"{self.mean_stress!r}: choose one of {', '.join(MEAN_STRESS)}")
        if self.mean_stress == "goodman" and self.ultimate_strength is None:
            raise SpringError("fatigue", "ultimate_strength", "missing: Goodman's correction needs it (Pa)")
        if self.ultimate_strength is not None:
            _positive("fatigue", "ultimate_strength", self.ultimate_strength, "Pa")
        if not isinstance(self.source, str):
            raise SpringError("fatigue", "source", f"{self.source!r} must be a string")

    def cycles(self, amplitude):
        """Cycles to failure N at fully reversed amplitude(s) (Pa): N = (amplitude / sigma_f')^(-1/exponent) / 2."""
        return 0.5 * (np.asarray(amplitude, float) / self.strength_coefficient) ** (-1.0 / self.exponent)


@dataclass(frozen=True)
class Spring:
    """A multi-leaf spring: leaves top (main leaf) to bottom, centre clamp, material, mesh divisions."""

    leaves: tuple
    clamp_length: float
    material: Material = field(default_factory=Material)
    name: str = "spring"
    notes: str = ""
    eye_model: str = "end_face"
    element_length: float = 0.025   # target element length along the leaves, m
    n_thickness: int = 2            # elements through each leaf's thickness
    n_width: int = 3                # elements across the width
    clearance: float = 0.0          # m, each lower leaf's free arc height reduced by this (see free_leaves)
    fatigue: SNCurve = field(default_factory=SNCurve)   # the leaves' S-N curve ([fatigue]; default: DEFAULT_SN_SOURCE)

    def __post_init__(self):
        object.__setattr__(self, "leaves", tuple(self.leaves))
        if not self.leaves:
            raise SpringError("leaf", "leaf", "the spring needs at least one [[leaf]]")
        _positive("clamp", "length", self.clamp_length, "m")
        for name in ("name", "notes"):
            if not isinstance(getattr(self, name), str):
                raise SpringError("spring", name, f"{getattr(self, name)!r} must be a string")
        if self.eye_model != "end_face":
            raise SpringError("eyes", "model", f"{self.eye_model!r}: the only eye model is 'end_face'")
        _positive("mesh", "element_length", self.element_length, "m")
        _count("mesh", "through_thickness", self.n_thickness)
        _count("mesh", "across_width", self.n_width)
        main = self.leaves[0]
        for k, leaf in enumerate(self.leaves, 1):
            if leaf.length <= self.clamp_length:
                raise SpringError("leaf", "length", f"{leaf.length!r} m must exceed the clamp length "
                                  f"{self.clamp_length!r} m", k)
            if leaf.thickness * MIN_SLENDERNESS > self.span:
                raise SpringError("leaf", "thickness", f"{leaf.thickness!r} m is too thick for the span {self.span:.4g} m "
                                  f"(clamp edge to eye): the spring bends as a beam, thickness <= "
                                  f"{self.span / MIN_SLENDERNESS:.4g} m (span / {MIN_SLENDERNESS:g})", k)
            if leaf.thickness >= leaf.width:
                raise SpringError("leaf", "thickness", f"{leaf.thickness!r} m is not below the width "
                                  f"{leaf.width!r} m: a leaf is a strip laid flat", k)
            if leaf.width != main.width:
                warnings.warn(f"leaf {k}: width {leaf.width!r} m differs from the main leaf's {main.width!r} m "
                              f"(leaf springs stack leaves of one width; the contact takes it as given)",
                              SpringWarning, stacklevel=2)
            if k > 1 and leaf.length > self.leaves[k - 2].length:
                raise SpringError("leaf", "length", f"{leaf.length!r} m is longer than leaf {k - 1} above it "
                                  f"({self.leaves[k - 2].length!r} m)", k)
        c = _number("spring", "clearance", self.clearance, "m")
        if c < 0:
            raise SpringError("spring", "clearance", f"{c!r} must be >= 0 m")
        for k, leaf in enumerate(self.leaves[1:], 2):
            if c > leaf.arc_height:
                raise SpringError("spring", "clearance", f"{c!r} m exceeds the free arc height of leaf {k} "
                                  f"({leaf.arc_height:.4g} m): the leaf would need a reverse camber")

    @property
    def span(self):
        """Free length of each half, from the clamp edge to the eye: (main length - clamp) / 2, m."""
        return (self.leaves[0].length - self.clamp_length) / 2


# --- TOML -------------------------------------------------------------------------------------------

_KEYS = {"spring": ({"name", "notes", "clearance"}, set()),
         "material": ({"E", "nu", "rho"}, set()),
         "clamp": (set(), {"length"}),
         "eyes": ({"model"}, set()),
         "mesh": ({"element_length", "through_thickness", "across_width"}, set()),
         "leaf": ({"free_radius", "free_arc_height"}, {"length", "thickness", "width"}),
         "fatigue": ({"mean_stress", "ultimate_strength", "source"}, {"strength_coefficient", "exponent"})}


def _key_line(text, table, index, key):
    """1-based line of ``key = ...`` in the index-th [table] / [[table]] of TOML text (else its header)."""
    current, count, header = None, {}, None
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        m = re.fullmatch(r"\[\[?\s*([\w.-]+)\s*\]\]?", line)
        if m:
            current = m.group(1)
            count[current] = count.get(current, -1) + 1
            if current == table and count[current] == index:
                header = no
        elif current == table and count[current] == index and re.match(rf"{re.escape(key)}\s*=", line):
            return no
    return header


def _check_keys(table, data, leaf=None):
    optional, required = _KEYS[table]
    if not isinstance(data, dict):
        raise SpringError(table, table, f"must be a table, got {data!r}", leaf)
    for key in data:
        if key not in optional | required:
            raise SpringError(table, key, f"unknown key; allowed: {', '.join(sorted(optional | required))}", leaf)
    for key in sorted(required - set(data)):
        raise SpringError(table, key, "missing", leaf)


def _leaf_from_table(d, k):
    _check_keys("leaf", d, k)
    given = [key for key in ("free_radius", "free_arc_height") if key in d]
    if len(given) != 1:
        raise SpringError("leaf", "free_radius", "give exactly one of free_radius and free_arc_height", k)
    length = _positive("leaf", "length", d["length"], "m", k)
    try:
        if given[0] == "free_arc_height":
            h = _number("leaf", "free_arc_height", d["free_arc_height"], "m", k)
            try:
                radius = radius_from_arc_height(h, length)
            except ValueError as e:
                raise SpringError("leaf", "free_arc_height", str(e), k) from None
        else:
            radius = d["free_radius"]
        return Leaf(length=length, thickness=d["thickness"], width=d["width"], free_radius=radius)
    except SpringError as e:
        raise SpringError(e.table, e.param, e.message, k) from None


def spring_from_dict(data, name="spring"):
    """A Spring from the parsed TOML tables (see meshes/default_7leaf.toml for the schema)."""
    for table in data:
        if table not in _KEYS:
            raise SpringError(table, table, f"unknown table; allowed: {', '.join(sorted(_KEYS))}")
    for table in ("spring", "material", "clamp", "eyes", "mesh"):
        if table in data or _KEYS[table][1]:           # tables with required keys are required
            _check_keys(table, data.get(table, {}))
    if "fatigue" in data:                              # optional; its keys then required
        _check_keys("fatigue", data["fatigue"])
    leaves = data.get("leaf", [])
    if not isinstance(leaves, list) or not leaves:
        raise SpringError("leaf", "leaf", "the spring needs at least one [[leaf]] table")
    head, mat, msh = data.get("spring", {}), data.get("material", {}), data.get("mesh", {})
    values = {k: _number("material", k, v, "SI units") for k, v in mat.items()}
    try:
        material = Material(**values)
    except ValueError as e:
        raise SpringError("material", str(e).split("=", 1)[0].replace("Material.", ""), str(e)) from None
    given = {"name": head.get("name", name), "notes": head.get("notes"), "eye_model": data.get("eyes", {}).get("model"),
             "element_length": msh.get("element_length"), "n_thickness": msh.get("through_thickness"),
             "n_width": msh.get("across_width"), "clearance": head.get("clearance"),
             "fatigue": SNCurve(**data["fatigue"]) if "fatigue" in data else None}
    return Spring(leaves=tuple(_leaf_from_table(d, k) for k, d in enumerate(leaves, 1)),
                  clamp_length=data["clamp"]["length"], material=material,
                  **{key: value for key, value in given.items() if value is not None})


def load_spring(path):
    """Read a spring TOML; errors name the file, line, leaf and parameter."""
    path = Path(path)
    text = read_text(path, "spring file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None
    try:
        return spring_from_dict(data, name=path.stem)
    except SpringError as e:
        key = e.param
        if key == "free_radius" and e.leaf and "free_arc_height" in data["leaf"][e.leaf - 1]:
            key = "free_arc_height"
        line = _key_line(text, e.table, (e.leaf or 1) - 1, key)
        raise ValueError(f"{path}{f', line {line}' if line else ''}: {e}") from None


# --- geometry and mesh -------------------------------------------------------------------------------

def arc_points(leaf, z_centre, s, y, zeta):
    """Map leaf parameters to (n, 3) points: s arc length along the mid-surface from the centre, y
    across, zeta up from the mid-surface; z_centre is the mid-surface height at x = 0.

    x = (R - zeta) sin(s/R), z = z_centre + R (1 - cos(s/R)) + zeta cos(s/R), written with sinc so that
    a flat leaf (R = inf) is the same formula.
    """
    k = leaf.curvature
    a = k * s
    x = (1 - k * zeta) * s * np.sinc(a / np.pi)
    z = z_centre + zeta * np.cos(a) + 0.5 * k * s ** 2 * np.sinc(a / (2 * np.pi)) ** 2
    return np.column_stack([x, y, z])


def surface_height(leaf, z_centre, zeta, x):
    """z of the leaf's free surface at offset zeta from the mid-surface, at horizontal position x."""
    k, r = leaf.curvature, 1 - leaf.curvature * zeta       # r = (R - zeta) / R
    return z_centre + zeta + k * x ** 2 / (r + np.sqrt(r ** 2 - (k * x) ** 2))


def _end_x(leaf, zeta):
    return float(arc_points(leaf, 0.0, np.array([leaf.length / 2]), np.zeros(1), np.array([zeta]))[0, 0])


def free_leaves(spring):
    """The leaves as meshed: with ``spring.clearance`` c > 0 every lower leaf's free arc height is reduced
    by c (its tips lowered by c relative to its centre, the length kept). Stacked, a lower leaf then
    touches the leaf above c closer to the centre; once c exceeds the free centre gap (the nip) the
    clamped leaves touch only in the clamp and their tips stay apart until the spring is loaded."""
    if spring.clearance == 0:
        return spring.leaves
    return spring.leaves[:1] + tuple(
        Leaf(leaf.length, leaf.thickness, leaf.width, radius_from_arc_height(leaf.arc_height - spring.clearance,
                                                                              leaf.length))
        for leaf in spring.leaves[1:])


def stack_heights(spring):
    """Mid-surface height at x = 0 of each free leaf, stacked as described in the module docstring.

    The gap between a leaf's top and the leaf above's bottom is monotonic in |x| (two circular arcs),
    so its minimum lies at the centre or at the end of the shorter extent: the leaf is placed there.
    The leaves are those of ``free_leaves`` (clearance applied).
    """
    leaves = free_leaves(spring)
    top = leaves[0]
    heights = [-top.thickness / 2]
    for above, leaf in zip(leaves, leaves[1:]):
        x_end = min(_end_x(leaf, leaf.thickness / 2), _end_x(above, -above.thickness / 2))
        heights.append(float(min(surface_height(above, heights[-1], -above.thickness / 2, x)
                           - surface_height(leaf, 0.0, leaf.thickness / 2, x) for x in (0.0, x_end))))
    return heights


def along_nodes(leaf, spring):
    """Arc-length node positions along a leaf with element boundaries at the clamp edges, and the
    index range (first, last) of the nodes within the clamp."""
    h, c = spring.element_length, spring.clamp_length
    # The 1e-9 keeps a length that is a multiple of h (up to round-off) from getting an extra element.
    n_in = math.ceil(c / 2 / h - 1e-9)
    n_out = math.ceil((leaf.length - c) / 2 / h - 1e-9)
    s = np.concatenate([np.linspace(-leaf.length / 2, -c / 2, n_out + 1),
                        np.linspace(-c / 2, c / 2, 2 * n_in + 1)[1:],
                        np.linspace(c / 2, leaf.length / 2, n_out + 1)[1:]])
    return s, (n_out, n_out + 2 * n_in)


def build_mesh(spring):
    """Structured hex8 mesh of the free leaves (separate bodies, no shared nodes) with named sets.

    Node sets: 'leaf_k', 'clamp_k' (k = 1..n), 'clamp' (all leaves), 'clamp_top' (main leaf top),
    'clamp_bottom' (lowest leaf bottom), 'eye_front' (x < 0 end face of the main leaf), 'eye_rear'.
    Face sets (outward, mesh.HEX_FACES order): 'leaf_k_top', 'leaf_k_bottom', 'clamp_top',
    'clamp_bottom'. Cell data: 'leaf_id' (1..n).
    """
    nz, ny, n = spring.n_thickness, spring.n_width, len(spring.leaves)
    points, hexes, leaf_id, node_sets, face_sets = [], [], [], {}, {}
    offset = 0
    for k, (leaf, zc) in enumerate(zip(free_leaves(spring), stack_heights(spring)), 1):
        s, (c0, c1) = along_nodes(leaf, spring)
        na = len(s) - 1
        # A box on the integer grid of node indices, mapped onto the arc: connectivity and outward faces
        # come from box_mesh, and the map keeps the orientation (d x / d s > 0, d z / d zeta > 0).
        box = hexmesh.box_mesh(na, ny, nz, na, ny, nz)
        i, j, m = np.rint(box.points).astype(int).T
        points.append(arc_points(leaf, zc, s[i], np.linspace(-leaf.width / 2, leaf.width / 2, ny + 1)[j],
                                 np.linspace(-leaf.thickness / 2, leaf.thickness / 2, nz + 1)[m]))
        hexes.append(box.hexes + offset)
        leaf_id.append(np.full(box.n_elements, k, dtype=np.int32))
        in_clamp = (i >= c0) & (i <= c1)
        node_sets[f"leaf_{k}"] = np.arange(len(i)) + offset
        node_sets[f"clamp_{k}"] = np.where(in_clamp)[0] + offset
        face_sets[f"leaf_{k}_top"] = box.face_sets["z1"] + offset
        face_sets[f"leaf_{k}_bottom"] = box.face_sets["z0"] + offset
        if k == 1:
            node_sets["eye_front"] = box.node_sets["x0"] + offset
            node_sets["eye_rear"] = box.node_sets["x1"] + offset
        surfaces = ([("clamp_top", "z1", nz)] if k == 1 else []) + ([("clamp_bottom", "z0", 0)] if k == n else [])
        for name, side, layer in surfaces:
            node_sets[name] = np.where(in_clamp & (m == layer))[0] + offset
            faces = box.face_sets[side]
            face_sets[name] = faces[in_clamp[faces].all(axis=1)] + offset
        offset += len(i)
    node_sets["clamp"] = np.concatenate([node_sets[f"clamp_{k}"] for k in range(1, n + 1)])
    points, hexes = np.concatenate(points), np.concatenate(hexes)
    hexmesh.check_mesh(points, hexes, where=f"spring {spring.name!r}")
    return hexmesh.Mesh(points, hexes, node_sets, face_sets, {"leaf_id": np.concatenate(leaf_id)})


def spring_mass(spring):
    """rho * sum of leaf volumes (length * width * thickness: exact for a leaf bent on a circle)."""
    return spring.material.rho * sum(l.length * l.width * l.thickness for l in spring.leaves)


def write_vtu(mesh, path):
    """The mesh as a VTU file (meshio hexahedron) with leaf_id as cell and point data."""
    import meshio

    node_leaf = np.zeros(mesh.n_nodes, dtype=np.int32)
    node_leaf[mesh.hexes.ravel()] = np.repeat(mesh.cell_data["leaf_id"], 8)
    meshio.write(str(path), meshio.Mesh(mesh.points, [("hexahedron", mesh.hexes)],
                                        point_data={"leaf_id": node_leaf},
                                        cell_data={"leaf_id": [mesh.cell_data["leaf_id"]]}))


# --- beam theory -------------------------------------------------------------------------------------

def rate_triangular_plate(spring):
    """Triangular-plate (SAE HS-788, stiffness factor 1) rate k = E sum(b t^3) / (3 L^3), L = span (N/m)."""
    return spring.material.E * sum(l.width * l.thickness ** 3 for l in spring.leaves) / (3 * spring.span ** 3)


def _stack_inertia(leaves, bonded):
    """Second moment of area of the leaves at a section: sum of their own, or of the bonded stack."""
    if not bonded:
        return sum(l.width * l.thickness ** 3 / 12 for l in leaves)
    top = np.cumsum([0.0] + [l.thickness for l in leaves])
    mid = (top[:-1] + top[1:]) / 2
    area = np.array([l.width * l.thickness for l in leaves])
    centroid = (area * mid).sum() / area.sum()
    return sum(l.width * l.thickness ** 3 / 12 for l in leaves) + (area * (mid - centroid) ** 2).sum()


def rate_stepped_stack(spring, bonded=False):
    """Beam theory of the stepped stack (reference README): halves are cantilevers from the clamp edge
    with tip load P/2, deflection = int_0^L s^2 (P/2) / EI(s) ds; frictionless or bonded (N/m)."""
    L = spring.span
    # Leaf k reaches from the clamp edge to s = L - (length_k - clamp) / 2, s measured from the eye.
    starts = [L - (leaf.length - spring.clamp_length) / 2 for leaf in spring.leaves]
    ends = starts[1:] + [L]
    compliance = 0.0                                    # deflection per unit centre load P
    for k, (s1, s2) in enumerate(zip(starts, ends), 1):
        EI = spring.material.E * _stack_inertia(spring.leaves[:k], bonded)
        compliance += 0.5 * (s2 ** 3 - s1 ** 3) / (3 * EI)
    return 1.0 / compliance


def summary(spring, mesh):
    """Key figures of a spring and its mesh (SI units, rates in N/m)."""
    return {"name": spring.name, "leaves": len(spring.leaves), "elements": mesh.n_elements,
            "nodes": mesh.n_nodes, "mass_kg": spring_mass(spring),
            "rate_triangular_plate_N_m": rate_triangular_plate(spring),
            "rate_stepped_frictionless_N_m": rate_stepped_stack(spring),
            "rate_stepped_bonded_N_m": float(rate_stepped_stack(spring, bonded=True)),
            "free_radii_m": [l.free_radius for l in spring.leaves],
            "centre_gaps_m": centre_gaps(spring)}


def centre_gaps(spring):
    """Free-state gap at x = 0 between each leaf and the one below (the nip the clamp closes), m."""
    z = stack_heights(spring)
    return [float((z[k] - a.thickness / 2) - (z[k + 1] + b.thickness / 2))
            for k, (a, b) in enumerate(zip(spring.leaves, spring.leaves[1:]))]
