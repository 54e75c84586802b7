"""The parametric spring: TOML validation, the free-leaf mesh and its sets, beam-theory rates, CLI."""

import math
from pathlib import Path

import meshio
import numpy as np
import pytest

from taichi_leaf.cli import main
from taichi_leaf.fe import hex8
from taichi_leaf.fe import mesh as hexmesh
from taichi_leaf.leafspring import spring as sp

MESHES = Path(__file__).resolve().parents[1] / "meshes"
SPRINGS = ["default_7leaf", "small_2leaf", "small_3leaf"]


@pytest.fixture(scope="module", params=SPRINGS)
def built(request):
    s = sp.load_spring(MESHES / f"{request.param}.toml")
    return s, sp.build_mesh(s)


def leaf_dict(length, radius=3.0, t=0.012, b=0.09):
    return {"length": length, "thickness": t, "width": b, "free_radius": radius}


def reference_spring(step=0.2):
    """The reference README's plausible geometry: 7 leaves 90 x 12 mm, 1.6 m main leaf, 120 mm clamp."""
    return sp.spring_from_dict({"clamp": {"length": 0.12},
                                "leaf": [leaf_dict(1.6 - step * k) for k in range(7)]})


def arc_coordinates(leaf, z_centre, points):
    """Arc length s (mid-surface, from the centre) and distance from the centre of curvature."""
    c = z_centre + leaf.free_radius
    r = np.hypot(points[:, 0], c - points[:, 2])
    return leaf.free_radius * np.arctan2(points[:, 0], c - points[:, 2]), r


def test_default_spring_mass_is_the_papers():
    s = sp.load_spring(MESHES / "default_7leaf.toml")
    assert len(s.leaves) == 7
    assert sp.spring_mass(s) == pytest.approx(58.3, rel=0.03)
    assert sp.spring_mass(s) == pytest.approx(58.3, rel=0.002)      # as documented: 58.28 kg


def test_mesh_is_valid_and_has_the_named_sets(built):
    s, m = built
    n = len(s.leaves)
    hexmesh.check_mesh(m.points, m.hexes)
    expected = {"clamp", "clamp_top", "clamp_bottom", "eye_front", "eye_rear"}
    expected |= {f"leaf_{k}" for k in range(1, n + 1)} | {f"clamp_{k}" for k in range(1, n + 1)}
    assert set(m.node_sets) == expected
    assert set(m.face_sets) == ({f"leaf_{k}_{side}" for k in range(1, n + 1) for side in ("top", "bottom")}
                                | {"clamp_top", "clamp_bottom"})
    assert all(len(v) for v in m.node_sets.values()) and all(len(v) for v in m.face_sets.values())
    leaf_id = m.cell_data["leaf_id"]
    assert leaf_id.shape == (m.n_elements,) and set(leaf_id) == set(range(1, n + 1))
    # Separate bodies: the leaf node sets partition the nodes and each element uses its own leaf's nodes.
    owner = np.zeros(m.n_nodes, dtype=int)
    for k in range(1, n + 1):
        assert (owner[m.node_sets[f"leaf_{k}"]] == 0).all()
        owner[m.node_sets[f"leaf_{k}"]] = k
    assert (owner > 0).all()
    assert (owner[m.hexes] == leaf_id[:, None]).all()
    # Eyes: the main leaf's two end faces.
    main = s.leaves[0]
    for name, sign in (("eye_front", -1), ("eye_rear", 1)):
        ids = m.node_sets[name]
        assert len(ids) == (s.n_width + 1) * (s.n_thickness + 1) and (owner[ids] == 1).all()
        z1 = sp.stack_heights(s)[0]
        s_arc, _ = arc_coordinates(main, z1, m.points[ids])
        np.testing.assert_allclose(s_arc, sign * main.length / 2, atol=1e-12)


def test_mesh_volume_matches_the_spring_mass(built):
    s, m = built
    xe = m.points[m.hexes]
    volume = sum(np.linalg.det(hex8.jacobians(xe, g)).sum() for g in hex8.GAUSS2)
    # Straight element edges cut the arcs' chords: a tiny loss, below 0.05 %.
    assert volume * s.material.rho == pytest.approx(sp.spring_mass(s), rel=5e-4)


def test_face_sets_are_outward_top_up_bottom_down(built):
    s, m = built
    owner = {tuple(sorted(h[f])): e for e, h in enumerate(m.hexes) for f in hexmesh.HEX_FACES}
    centroids = m.points[m.hexes].mean(axis=1)
    for name, faces in m.face_sets.items():
        p = m.points[faces]
        normal = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])     # right-handed over the CCW quad
        centre = p.mean(axis=1)
        elements = [owner[tuple(sorted(f))] for f in faces]         # each face is a face of an element
        assert (np.einsum("ij,ij->i", normal, centre - centroids[elements]) > 0).all(), name
        assert (np.sign(normal[:, 2]) == (1 if name.endswith("top") else -1)).all(), name
        at_centre = np.abs(centre[:, 0]) < s.element_length
        unit = normal[at_centre] / np.linalg.norm(normal[at_centre], axis=1, keepdims=True)
        assert np.abs(unit[:, 2]).min() > 0.999, name


def test_clamp_sets_cover_exactly_the_clamp_length(built):
    s, m = built
    c = s.clamp_length
    all_clamp = []
    for k, (leaf, zc) in enumerate(zip(s.leaves, sp.stack_heights(s)), 1):
        ids = m.node_sets[f"leaf_{k}"]
        s_arc, _ = arc_coordinates(leaf, zc, m.points[ids])
        inside = ids[np.abs(s_arc) <= c / 2 + 1e-9]
        assert set(m.node_sets[f"clamp_{k}"]) == set(inside)
        # Element boundaries at the clamp edges: nodes at s = +-c/2 exactly.
        assert np.isclose(np.abs(s_arc), c / 2, atol=1e-12).sum() == 2 * (s.n_width + 1) * (s.n_thickness + 1)
        all_clamp.extend(inside)
    assert set(m.node_sets["clamp"]) == set(all_clamp)
    top, bottom = s.leaves[0], s.leaves[-1]
    z = sp.stack_heights(s)
    _, r = arc_coordinates(top, z[0], m.points[m.node_sets["clamp_top"]])
    np.testing.assert_allclose(r, top.free_radius - top.thickness / 2, rtol=1e-12)
    _, r = arc_coordinates(bottom, z[-1], m.points[m.node_sets["clamp_bottom"]])
    np.testing.assert_allclose(r, bottom.free_radius + bottom.thickness / 2, rtol=1e-12)
    assert set(m.face_sets["clamp_top"].ravel()) == set(m.node_sets["clamp_top"])
    assert set(m.face_sets["clamp_bottom"].ravel()) == set(m.node_sets["clamp_bottom"])


def test_free_leaves_lie_on_their_circles_and_stack_without_overlap(built):
    s, m = built
    z = sp.stack_heights(s)
    assert z[0] == pytest.approx(-s.leaves[0].thickness / 2)          # main leaf top at z = 0 at the centre
    for k, (leaf, zc) in enumerate(zip(s.leaves, z), 1):
        p = m.points[m.node_sets[f"leaf_{k}"]]
        _, r = arc_coordinates(leaf, zc, p)
        assert r.min() == pytest.approx(leaf.free_radius - leaf.thickness / 2, rel=1e-12)
        assert r.max() == pytest.approx(leaf.free_radius + leaf.thickness / 2, rel=1e-12)
        np.testing.assert_allclose(r[np.isin(m.node_sets[f"leaf_{k}"], m.face_sets[f"leaf_{k}_top"])],
                                   leaf.free_radius - leaf.thickness / 2, rtol=1e-12)
    for k in range(1, len(s.leaves)):
        above, leaf = s.leaves[k - 1], s.leaves[k]
        top_nodes = m.points[np.unique(m.face_sets[f"leaf_{k + 1}_top"])]
        gap = sp.surface_height(above, z[k - 1], -above.thickness / 2, top_nodes[:, 0]) - top_nodes[:, 2]
        assert gap.min() == pytest.approx(0.0, abs=1e-12)              # touching, never overlapping
        # Lower leaves are more curved here: they touch at their tips, the nip opens at the centre.
        assert leaf.free_radius < above.free_radius
        assert np.abs(top_nodes[np.argmin(gap), 0]) > 0.9 * leaf.length / 2
        assert sp.centre_gaps(s)[k - 1] > 0


def test_flatter_lower_leaf_touches_at_the_centre():
    s = sp.spring_from_dict({"clamp": {"length": 0.1},
                             "leaf": [leaf_dict(1.0, radius=2.0), leaf_dict(0.6, radius=math.inf)]})
    assert sp.centre_gaps(s) == [pytest.approx(0.0, abs=1e-15)]
    m = sp.build_mesh(s)
    p = m.points[m.node_sets["leaf_2"]]
    assert np.ptp(p[:, 2]) == pytest.approx(0.012)                   # the flat leaf is flat


def test_clearance_lowers_the_lower_leaf_tips():
    """clearance c: leaf 2's arc height drops by c, so the free centre gap (nip) g0 becomes g0 - c; for
    c > g0 the leaves touch at the centre and the tips are ~c - g0 apart (2 % of c: the lowered arc
    also moves the tips along x a little)."""
    s = sp.load_spring(MESHES / "stand_small.toml")
    g0 = sp.centre_gaps(s)[0]
    for c in (0.5 * g0, 1.5 * g0):
        t = sp.spring_from_dict({"spring": {"clearance": c}, "clamp": {"length": s.clamp_length},
                                 "mesh": {"element_length": s.element_length, "through_thickness": 2,
                                          "across_width": 1},
                                 "leaf": [{"length": l.length, "thickness": l.thickness, "width": l.width,
                                           "free_radius": l.free_radius} for l in s.leaves]})
        upper, lower = sp.free_leaves(t)
        assert upper == s.leaves[0] and lower.length == s.leaves[1].length
        assert lower.arc_height == pytest.approx(s.leaves[1].arc_height - c, rel=1e-9)
        assert sp.centre_gaps(t)[0] == pytest.approx(max(g0 - c, 0.0), abs=0.01 * c)
        m = sp.build_mesh(t)
        p2 = m.points[m.face_set("leaf_2_top").ravel()]
        tip = p2[np.argmax(p2[:, 0])]                       # a mesh node on leaf 2's top arc, at its end
        z_above = sp.surface_height(upper, sp.stack_heights(t)[0], -upper.thickness / 2, tip[0])
        assert z_above - tip[2] == pytest.approx(max(c - g0, 0.0), abs=0.02 * c)
    with pytest.raises(sp.SpringError, match="clearance.*reverse camber"):
        sp.spring_from_dict({"spring": {"clearance": 0.01}, "clamp": {"length": 0.04},
                             "leaf": [leaf_dict(0.3, 1.0), leaf_dict(0.18, 0.75)]})
    with pytest.raises(sp.SpringError, match="clearance"):
        sp.spring_from_dict({"spring": {"clearance": -1e-3}, "clamp": {"length": 0.04},
                             "leaf": [leaf_dict(0.3, 1.0), leaf_dict(0.18, 0.75)]})


def test_arc_height_radius_round_trip():
    for length, radius in ((1.6, 5.5), (0.2, 0.2), (0.5, 100.0), (1.0, 1.0 / (2 * sp.MAX_HALF_ANGLE))):
        h = sp.arc_height(radius, length)
        assert sp.radius_from_arc_height(h, length) == pytest.approx(radius, rel=1e-10)
    assert sp.arc_height(4.0, 1.6) == pytest.approx(4.0 * (1 - math.cos(0.2)))
    assert sp.radius_from_arc_height(0.0, 1.0) == math.inf and sp.arc_height(math.inf, 1.0) == 0.0
    with pytest.raises(ValueError, match="arc height"):
        sp.radius_from_arc_height(0.3, 1.0)
    three = sp.load_spring(MESHES / "small_3leaf.toml")
    assert three.leaves[2].arc_height == pytest.approx(0.006, rel=1e-12)


def test_beam_theory_rates_of_the_reference_geometry():
    s = reference_spring()
    assert sp.spring_mass(s) == pytest.approx(59.35, abs=0.01)                # README: ~59 kg
    assert sp.rate_triangular_plate(s) == pytest.approx(182e3, rel=0.005)
    assert sp.rate_stepped_stack(s) == pytest.approx(212e3, rel=0.005)
    assert sp.rate_stepped_stack(s, bonded=True) == pytest.approx(3400e3, rel=0.01)   # 3418 kN/m


def test_beam_theory_closed_forms():
    E, b, t, c = 2.03e11, 0.09, 0.012, 0.12
    one = sp.spring_from_dict({"clamp": {"length": c}, "leaf": [leaf_dict(1.0)]})
    L, EI = (1.0 - c) / 2, E * b * t ** 3 / 12
    # Two cantilevers with tip load P/2: k = 6 EI / L^3.
    assert sp.rate_stepped_stack(one) == pytest.approx(6 * EI / L ** 3, rel=1e-12)
    assert sp.rate_stepped_stack(one, bonded=True) == pytest.approx(6 * EI / L ** 3, rel=1e-12)
    two = sp.spring_from_dict({"clamp": {"length": c}, "leaf": [leaf_dict(1.0), leaf_dict(1.0)]})
    assert sp.rate_stepped_stack(two) == pytest.approx(2 * 6 * EI / L ** 3, rel=1e-12)          # 2 x
    assert sp.rate_stepped_stack(two, bonded=True) == pytest.approx(8 * 6 * EI / L ** 3, rel=1e-12)  # 8 x
    # Many leaves in equal steps approach the triangular plate.
    n = 200
    steps = sp.spring_from_dict({"clamp": {"length": c},
                                 "leaf": [leaf_dict(c + 2 * L * (n - k) / n, radius=10.0) for k in range(n)]})
    assert sp.rate_stepped_stack(steps) == pytest.approx(sp.rate_triangular_plate(steps), rel=0.02)


def write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = """[spring]
name = "t"

[clamp]
length = 0.06

[[leaf]]
length = 0.5
thickness = 0.008
width = 0.04
free_radius = 1.5

[[leaf]]
length = 0.3
thickness = 0.008
width = 0.04
free_radius = 1.2
"""


def line_of(text, needle, occurrence=1):
    lines = [no for no, line in enumerate(text.splitlines(), 1) if needle in line]
    return lines[occurrence - 1]


@pytest.mark.parametrize("old, new, occurrence, expect", [
    ("thickness = 0.008", "thickness = -0.008", 2, ["leaf 2", "thickness", "must be > 0"]),
    ("width = 0.04", "width = \"wide\"", 1, ["leaf 1", "width", "must be a number"]),
    ("length = 0.3", "length = 0.6", 1, ["leaf 2", "length", "longer than leaf 1"]),
    ("free_radius = 1.2", "free_radius = 0.05", 1, ["leaf 2", "free_radius", "too small for the length"]),
    ("free_radius = 1.2", "free_radius = 1.2\nfree_arc_height = 0.01", 1, ["leaf 2", "exactly one"]),
    ("free_radius = 1.5", "free_arc_height = 0.4", 1, ["leaf 1", "free_arc_height", "must lie in"]),
    ("width = 0.04", "widht = 0.04", 2, ["leaf 2", "widht", "unknown key"]),
    ("length = 0.06", "lenght = 0.06", 1, ["[clamp]", "lenght", "unknown key"]),
    ("length = 0.5", "length = 0.05", 1, ["leaf 1", "length", "exceed the clamp length"]),
    # non-positive sizes, a clamp longer than the shortest (lowest) leaf, a typo in [spring]
    ("length = 0.06", "length = 0.0", 1, ["[clamp]", "length", "must be > 0"]),
    ("width = 0.04", "width = 0", 1, ["leaf 1", "width", "must be > 0"]),
    ("length = 0.5", "length = -0.5", 1, ["leaf 1", "length", "must be > 0"]),
    ("free_radius = 1.5", "free_radius = 0", 1, ["leaf 1", "free_radius", "must be > 0"]),
    ("length = 0.3", "length = 0.05", 1, ["leaf 2", "length", "exceed the clamp length 0.06"]),
    ('name = "t"', 'nmae = "t"', 1, ["[spring]", "nmae", "unknown key"]),
    # leaf proportions: a leaf is a thin strip laid flat
    ("thickness = 0.008", "thickness = 1.0", 1, ["leaf 1", "thickness", "too thick for the span 0.22 m", "<= 0.044 m"]),
    ("thickness = 0.008", "thickness = 0.04", 2, ["leaf 2", "thickness", "not below the width 0.04 m"]),
])
def test_toml_errors_name_file_line_leaf_and_parameter(tmp_path, old, new, occurrence, expect):
    parts = GOOD.split(old)
    text = old.join(parts[:occurrence]) + new + old.join(parts[occurrence:])
    _check_error(tmp_path, text, expect, line_of(text, new.splitlines()[-1]))


def _check_error(tmp_path, text, expect, line):
    """load_spring of ``text`` fails naming the file, line ``line`` and every string of ``expect``."""
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as err:
        sp.load_spring(path)
    msg = str(err.value)
    assert str(path) in msg and all(e in msg for e in expect), msg
    assert f"line {line}:" in msg, msg


@pytest.mark.parametrize("table, expect", [
    ("[mesh]\nelement_lenght = 0.02", ["[mesh]", "element_lenght", "unknown key"]),
    ("[mesh]\nelement_length = 0.0", ["[mesh]", "element_length", "must be > 0"]),
    ("[mesh]\nacross_width = -3", ["[mesh]", "across_width", "integer >= 1"]),
    ("[material]\nYoung = 2e11", ["[material]", "Young", "unknown key"]),
    ("[material]\nE = -2e11", ["[material]", "E", "must be > 0"]),
    ("[material]\nrho = 0", ["[material]", "rho", "must be > 0"]),
    ('[eyes]\nmodle = "end_face"', ["[eyes]", "modle", "unknown key"]),
])
def test_toml_errors_in_optional_tables_name_file_line_and_key(tmp_path, table, expect):
    text = GOOD + "\n" + table + "\n"
    _check_error(tmp_path, text, expect, len(text.splitlines()))


def test_a_lower_leaf_of_another_width_is_warned_about(tmp_path):
    path = write(tmp_path, GOOD.replace("width = 0.04\nfree_radius = 1.2", "width = 0.05\nfree_radius = 1.2"))
    with pytest.warns(sp.SpringWarning, match="leaf 2: width 0.05 m differs from the main leaf's 0.04 m"):
        sp.load_spring(path)


def test_toml_missing_and_unknown_tables_and_syntax(tmp_path):
    with pytest.raises(ValueError, match=r"\[clamp\]: length: missing"):
        sp.load_spring(write(tmp_path, GOOD.replace("length = 0.06", "")))
    with pytest.raises(ValueError, match=r"leaf 1: thickness: missing"):
        sp.load_spring(write(tmp_path, GOOD.replace("thickness = 0.008", "", 1)))
    with pytest.raises(ValueError, match=r"clamps: unknown table"):
        sp.load_spring(write(tmp_path, GOOD.replace("[clamp]", "[clamps]")))
    with pytest.raises(ValueError, match=r"\[eyes\]: model: 'rolled'"):
        sp.load_spring(write(tmp_path, GOOD + '\n[eyes]\nmodel = "rolled"\n'))
    with pytest.raises(ValueError, match=r"\[mesh\]: through_thickness: 0 must be an integer"):
        sp.load_spring(write(tmp_path, GOOD + "\n[mesh]\nthrough_thickness = 0\n"))
    with pytest.raises(ValueError, match=r"\[material\]: nu"):
        sp.load_spring(write(tmp_path, GOOD + "\n[material]\nnu = 0.6\n"))
    with pytest.raises(ValueError, match=r"bad.toml: invalid TOML"):
        sp.load_spring(write(tmp_path, GOOD + "\n[[leaf]\n"))
    with pytest.raises(ValueError, match=r"at least one \[\[leaf\]\]"):
        sp.load_spring(write(tmp_path, GOOD.split("[[leaf]]")[0]))


def test_cli_mesh_writes_a_readable_vtu(tmp_path, capsys):
    out = tmp_path / "small.vtu"
    assert main(["mesh", str(MESHES / "small_2leaf.toml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2 leaves" in printed and "kN/m" in printed and "mass" in printed
    m = meshio.read(out)
    s = sp.load_spring(MESHES / "small_2leaf.toml")
    built = sp.build_mesh(s)
    np.testing.assert_allclose(m.points, built.points)
    assert m.cells[0].type == "hexahedron" and (m.cells[0].data == built.hexes).all()
    assert (m.cell_data["leaf_id"][0] == built.cell_data["leaf_id"]).all()
    assert main(["mesh", str(write(tmp_path, GOOD.replace("0.008", "-1", 1)))]) == 2


def test_committed_default_mesh_is_up_to_date():
    m = meshio.read(MESHES / "default_7leaf.vtu")
    built = sp.build_mesh(sp.load_spring(MESHES / "default_7leaf.toml"))
    np.testing.assert_allclose(m.points, built.points, atol=1e-12)
    assert (m.cells[0].data == built.hexes).all()
    assert (MESHES / "default_7leaf.vtu").stat().st_size < 5e6
