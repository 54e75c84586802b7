"""Surface stresses (hex8.surface_stress, taichi_leaf.fe.stress) against beam theory and exact membrane states."""

import json

import numpy as np
import pytest

from taichi_leaf.fe import loads, stress
from taichi_leaf.fe import mesh as meshmod
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.solver import State, relax, result_fields

MAT = Material()
L, T, B = 0.4, 0.01, 0.01          # L/t = 40 strips of steel, as tests/test_solver.py
P = -20.0                          # N: deflections ~L/400, geometric nonlinearity negligible
I = B * T ** 3 / 12
# Beam theory sigma = M c / I is exact for these statically determinate strips away from loads and supports
# (Saint-Venant: local effects decay within ~t); the hex8 bends exactly in each element, so the 3 % of the
# issue is a generous bar. Checked where |M| is large: 0.1 L to 0.8 L of the cantilever, 0.1 L to 0.4 L
# (and mirrored) of the three-point bend.
TOL = 0.03


def _solve(mesh, bc):
    st = State(mesh, MAT, bc, Solver(energy_every=500))
    relax(st, tol=1e-10)
    return st


def _cantilever(nz):
    m = meshmod.box_mesh(L, B, T, 20 * nz, 1, nz)
    return _solve(m, [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, P))])


def _three_point(nz):
    m = meshmod.box_mesh(L, B, T, 20 * nz, 1, nz)
    p = m.points
    m.node_sets["left"] = np.where((p[:, 0] == 0) & (p[:, 2] == 0))[0]
    m.node_sets["right"] = np.where((p[:, 0] == L) & (p[:, 2] == 0))[0]
    m.node_sets["load"] = np.where(np.isclose(p[:, 0], L / 2) & (p[:, 2] == T))[0]
    return _solve(m, [loads.Fixed("left"), loads.Fixed("right", "yz"), loads.NodalForce("load", (0.0, 0.0, P))])


@pytest.fixture(scope="module")
def bent():
    """Static strips: (State, bending moment at the element centres (N m, sagging positive), checked elements)."""
    out = {}
    for nz in (1, 2):
        st = _cantilever(nz)
        x = st.mesh.points[st.mesh.hexes].mean(axis=1)[:, 0]
        out["cantilever", nz] = (st, P * (L - x), (x > 0.1 * L) & (x < 0.8 * L))
        st = _three_point(nz)
        x = st.mesh.points[st.mesh.hexes].mean(axis=1)[:, 0]
        d = np.minimum(x, L - x)
        out["three_point", nz] = (st, -P * d / 2, (d > 0.1 * L) & (d < 0.4 * L))
    return out


@pytest.mark.parametrize("case", ["cantilever", "three_point"])
@pytest.mark.parametrize("nz", [1, 2])
def test_surface_bending_stress_equals_beam_theory(bent, case, nz):
    st, M, check = bent[case, nz]
    s = stress.surface_stress(st)
    z = st.mesh.points[st.mesh.hexes].mean(axis=1)[:, 2]
    top, bottom = check & np.isclose(z, z.max()), check & np.isclose(z, z.min())
    sigma = M * (T / 2) / I                     # tension at the bottom for a sagging moment
    err_top = s["sigma_xx_top"][top] / -sigma[top] - 1
    err_bottom = s["sigma_xx_bottom"][bottom] / sigma[bottom] - 1
    err_vm = s["von_mises_top"][top] / np.abs(sigma[top]) - 1
    print(f"\n{case}, {nz} through: sigma_xx top / bottom / von Mises top vs M c / I: "
          f"{np.abs(err_top).max():.2e} / {np.abs(err_bottom).max():.2e} / {np.abs(err_vm).max():.2e}")
    assert np.abs(err_top).max() < TOL and np.abs(err_bottom).max() < TOL and np.abs(err_vm).max() < TOL


def test_top_is_the_upper_face_whatever_the_node_order(bent):
    """The same bent strip with every element turned over in its numbering (xi, eta, zeta) -> (xi, -eta, -zeta)."""
    st, _, _ = bent["cantilever", 1]
    flipped = meshmod.Mesh(st.mesh.points, st.mesh.hexes[:, [7, 6, 5, 4, 3, 2, 1, 0]])
    st2 = State(flipped, MAT)
    st2.set_positions(st.positions())
    a, b = stress.surface_stress(st), stress.surface_stress(st2)
    for key in ("sigma_xx_top", "sigma_xx_bottom", "von_mises_top", "von_mises_bottom"):
        assert np.allclose(a[key], b[key], rtol=1e-9, atol=1e-6 * np.abs(a[key]).max())
    assert np.array_equal(np.sort(a["faces"], axis=2), np.sort(b["faces"], axis=2))


def test_membrane_state_gives_top_equal_bottom_equal_centre():
    """Any homogeneous deformation (here stretch + shear, rotated, on a distorted mesh) excites no hourglass
    mode (the gamma vectors are orthogonal to linear fields): the surfaces carry the centre stress to round-off."""
    m = meshmod.box_mesh(0.06, 0.03, 0.006, 4, 2, 1)
    rng = np.random.default_rng(3)
    m.points = m.points + 0.002 * rng.uniform(-1, 1, m.points.shape) * [1, 1, 0.5]
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    F = Q @ np.array([[1.001, 0.0004, 0.0], [0.0, 0.9995, 0.0002], [0.0, 0.0, 0.9997]])
    st = State(m, MAT)
    st.set_positions(m.points @ F.T)
    s = stress.surface_stress(st)
    point, cell = result_fields(st)
    scale = np.abs(cell["stress"]).max()
    for side in ("top", "bottom"):
        assert np.abs(s[f"stress_{side}"] - cell["stress"]).max() < 1e-9 * scale
        assert np.abs(s[f"von_mises_{side}"] - cell["von_mises"]).max() < 1e-9 * scale
    assert np.allclose(cell["von_mises_max"], cell["von_mises"], rtol=1e-9)
    assert np.allclose(point["von_mises_surface_nodal"], point["von_mises_nodal"], rtol=1e-9)


def test_vtu_fields_and_nodal_averages(bent):
    """VTU cell and point fields named in the README; the nodal surface average of a 1-through strip is the
    face value where one face holds the node."""
    st, _, _ = bent["cantilever", 1]
    point, cell = result_fields(st)
    for name in ("von_mises_top", "von_mises_bottom", "von_mises_max", "sigma_xx_top", "sigma_xx_bottom"):
        assert cell[name].shape == (st.n_elements,)
    assert cell["stress_top"].shape == cell["stress_bottom"].shape == (st.n_elements, 6)
    assert np.allclose(cell["von_mises_max"], np.maximum(cell["von_mises_top"], cell["von_mises_bottom"]))
    assert "von_mises" in cell and "stress" in cell          # the centre stress is kept
    s = stress.surface_stress(st)
    tip = st.mesh.hexes[-1]                                   # nodes 4-7 of the last element: its top face only
    top_nodes = tip[[5, 6]]                                   # the free end's upper corners: one face each
    assert np.allclose(point["sigma_xx_surface_nodal"][top_nodes], s["sigma_xx_top"][-1])


@pytest.mark.parametrize("thin", ["z", "y"])
def test_twisted_strip_surface_shear_equals_saint_venant(thin):
    """Thin strip (t = 6 mm, b = 36 mm) twisted at theta' = 1e-4 rad/m: the St Venant field of a thin strip,
    u_x = theta' psi, u_y = -theta' x z, u_z = theta' x y (psi = -y z, or +y z when thin across y), is
    trilinear, so the mesh holds it exactly; surface shear G theta' t (Timoshenko & Goodier, thin strip),
    signed by the side, von Mises sqrt(3) times it. Geometric nonlinearity ~ theta' x^2 / t < 2e-4: tolerance 1e-3."""
    t, b, length, rate = 0.006, 0.036, 0.1, 1e-4
    dims = (length, b, t) if thin == "z" else (length, t, b)
    m = meshmod.box_mesh(*dims, 4, 3 if thin == "z" else 1, 1 if thin == "z" else 3,
                         origin=(0.0, -dims[1] / 2, -dims[2] / 2))
    x, y, z = m.points.T
    psi = -y * z if thin == "z" else y * z
    st = State(m, MAT)
    st.set_positions(m.points + rate * np.column_stack([psi, -x * z, x * y]))
    s = stress.surface_stress(st)
    tau = MAT.mu * rate * t
    comp = 5 if thin == "z" else 4                  # Voigt xy on z-faces, xz on y-faces
    sign = -1 if thin == "z" else 1                 # tau_xy = -2 G theta' z; tau_xz = +2 G theta' y
    assert np.allclose(s["stress_top"][:, comp], sign * tau, rtol=1e-3)
    assert np.allclose(s["stress_bottom"][:, comp], -sign * tau, rtol=1e-3)
    assert np.allclose(s["von_mises_top"], np.sqrt(3) * tau, rtol=1e-3)
    assert np.allclose(s["von_mises_bottom"], np.sqrt(3) * tau, rtol=1e-3)


@pytest.fixture(scope="module")
def small_road(tmp_path_factory):
    """The small stand spring (one element through) under tests/test_vehicle.py's scaled vehicle, 1 s of road."""
    import dataclasses
    from pathlib import Path

    from test_vehicle import TEST_VEHICLE

    from taichi_leaf.leafspring import stages
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride import vehicle
    from taichi_leaf.ride.road import Road

    spring = dataclasses.replace(load_spring(Path(__file__).parents[1] / "meshes" / "stand_small.toml"), n_thickness=1)
    loaded = vehicle.static_load(stages.preload(spring), TEST_VEHICLE)
    static = stress.surface_stress(loaded.state)
    with pytest.raises(ValueError, match=r"hot spot element 9999: the mesh has elements 0\.\.\d+"):
        vehicle.road_run(loaded, Road("C", 20.0, 1.0, seed=1), fade=0.1, t_skip=0.0, hot_spots=(9999,))
    out = tmp_path_factory.mktemp("road")
    rep = vehicle.road_run(loaded, Road("C", 20.0, 1.0, seed=1), out_dir=out, progress=False, fade=0.1, t_skip=0.0,
                           hot_spots=(5,))
    return rep, out, loaded, static


def test_road_run_records_hot_spot_histories_and_the_peak_map(small_road):
    """stress.csv at fs: a hot spot per leaf (its highest static surface von Mises) plus the named one; the first
    row is the static state's surface stress; the peak map holds every recorded value and the static one."""
    from taichi_leaf.io import read_csv, read_series, read_step

    rep, out, loaded, static = small_road
    vm = np.maximum(static["von_mises_top"], static["von_mises_bottom"])
    leaf = loaded.state.mesh.cell_data["leaf_id"]
    spots = rep["stress"]["hot_spots"]
    per_leaf = [int(np.where(leaf == k)[0][np.argmax(vm[leaf == k])]) for k in (1, 2)]
    assert [s["element"] for s in spots] == per_leaf + [5]
    h = read_csv(out / "stress.csv")
    assert len(h["time_s"]) == rep["stress"]["samples"] and h["time_s"][-1] > 1.0 - 1e-3
    assert np.allclose(np.diff(h["time_s"]), 1e-3, rtol=0.01)     # fs, to the whole number of steps per sample
    peak = read_step(read_series(out / "stress_peak")[0].path).cell_data["von_mises_peak"][0]
    for s in spots:
        e = s["element"]
        assert h[f"e{e}_top_sxx_MPa"][0] == pytest.approx(static["sigma_xx_top"][e] / 1e6, rel=1e-9)
        assert h[f"e{e}_bottom_vm_MPa"][0] == pytest.approx(static["von_mises_bottom"][e] / 1e6, rel=1e-9)
        recorded = max(h[f"e{e}_top_vm_MPa"].max(), h[f"e{e}_bottom_vm_MPa"].max())
        assert peak[e] / 1e6 >= recorded * (1 - 1e-12) and peak[e] >= vm[e] * (1 - 1e-12)
    assert rep["sn_curve"]["exponent"] == 0.082
    assert loaded.report["peak_surface_stress"]["von_mises_Pa"] == pytest.approx(vm.max(), rel=1e-12)


def test_render_draws_the_surface_stress_maps_in_mpa(small_road, tmp_path):
    """`taichi-leaf render RUN_DIR/stress_peak --field von_mises_peak` (and the static load, contact pressure):
    the figure's range is the file's in MPa."""
    from taichi_leaf.io import read_series, read_step
    from taichi_leaf.viz.render import render

    _, out, _, _ = small_road
    mesh = read_step(read_series(out / "stress_peak")[0].path)
    for field in ("von_mises_peak", "von_mises_static", "contact_pressure"):
        drawn = render(out / "stress_peak", field, out=tmp_path / f"{field}.png", view="side")
        values = mesh.cell_data[field][0] if field in mesh.cell_data else mesh.point_data[field]
        assert drawn["unit"] == "MPa" and drawn["data_range"][1] == pytest.approx(values.max() / 1e6)
        assert (tmp_path / f"{field}.png").stat().st_size > 10_000


def test_run_file_names_hot_spots_and_bad_ones_are_refused(tmp_path):
    """[stress] hot_spots of a road run file reach road_run; a non-list or a non-integer names the key."""
    from pathlib import Path

    from taichi_leaf.ride.study import load_road_run

    spring = (Path(__file__).parents[1] / "meshes" / "stand_small.toml").as_posix()
    run = tmp_path / "road.toml"
    text = f'[run]\nkind = "road"\nspring = "{spring}"\n[road]\nclass = "B"\nduration = 2.0\n[stress]\n'
    run.write_text(text + "hot_spots = [3, 7]\n")
    assert load_road_run(run)["hot_spots"] == [3, 7]
    for bad, match in (("hot_spots = 3", r"\[stress\] hot_spots = 3: must be a list"),
                       ('hot_spots = [1, "a"]', r"\[stress\] hot_spots\[1\] = 'a': must be an integer >= 0"),
                       ("hot_spot = [1]", "hot_spot")):
        run.write_text(text + bad + "\n")
        with pytest.raises(ValueError, match=match):
            load_road_run(run)


def test_study_stress_maps_per_friction(small_road, tmp_path):
    """viz.stress_maps on a study folder: per surface condition the static, road-peak and contact-pressure maps."""
    import shutil

    from taichi_leaf.viz.stress_maps import stress_maps

    _, out, _, _ = small_road
    shutil.copytree(out, tmp_path / "cases" / "some_C")
    made = stress_maps(tmp_path)
    friction = json.loads((out / "report.json").read_text())["friction"]
    assert [p.name for p in made] == [f"stress_{friction}_{n}.png" for n in ("static", "road_peak", "contact_pressure")]
    assert all(p.stat().st_size > 10_000 for p in made)
