"""Rigid bodies, spring-dampers and the road in the solver; stage 2 and the road run (taichi_leaf.ride.vehicle).

Figures are printed with ``-s``.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from taichi_leaf.fe import loads as L
from taichi_leaf.fe import mesh
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.solver import State
from taichi_leaf.leafspring import stages
from taichi_leaf.leafspring.spring import load_spring
from taichi_leaf.ride import linear_model as lm
from taichi_leaf.ride import vehicle
from taichi_leaf.ride.comfort import weighted_rms
from taichi_leaf.ride.road import Road

MESHES = Path(__file__).resolve().parents[1] / "meshes"


def _upward_crossings(t, u):
    """Times where u crosses zero upwards, linearly interpolated between samples."""
    k = np.where((u[:-1] < 0) & (u[1:] >= 0))[0]
    return t[k] - u[k] * (t[k + 1] - t[k]) / (u[k + 1] - u[k])


def test_rigid_body_at_the_end_of_a_bar_oscillates_at_the_exact_frequency():
    """A steel bar (nu = 0: no lateral coupling) fixed at x = 0 carries a 5 kg body at x = L, linked to its
    end face. Exact first mode: beta L tan(beta L) = m_bar / M, omega = beta c. The bar starts in that mode
    shape, so the body's period is the mode's. Tolerance 0.3 %: 40 elements along the bar and central
    differences are ~0.05 % off; the rest is the sampling of the zero crossings."""
    mat = Material(nu=0.0)
    length, a, M = 1.0, 0.02, 5.0
    m = mesh.box_mesh(length, a, a, 40, 1, 1)
    st = State(m, mat, [L.Fixed("x0", "x"), L.Fixed("all", "yz"), L.RigidBody("tip", M, ("x1",), "x")],
               Solver(energy_every=5))
    r = mat.rho * length * a * a / M
    bl = brentq(lambda z: z * math.tan(z) - r, 1e-6, math.pi / 2 - 1e-9)
    period = 2 * math.pi * length / (bl * math.sqrt(mat.E / mat.rho))
    v0 = 0.1
    v = np.zeros((m.n_nodes, 3))
    v[:, 0] = v0 * np.sin(bl * m.points[:, 0] / length) / math.sin(bl)
    st.set_velocities(v)
    rb = st.rb.to_numpy()
    rb[0, 1] = v0
    st.rb.from_numpy(rb)
    e0 = st.energies()
    t, u = [], []
    while st.time < 3.2 * period:
        st.advance(5)
        t.append(st.time)
        u.append(st.bodies()["tip"]["u"])
    zc = _upward_crossings(np.array(t), np.array(u))
    e = st.energies()
    sim = float(np.mean(np.diff(zc)))
    print(f"\nbar + end body: period {sim * 1e3:.5f} ms, exact {period * 1e3:.5f} ms ({sim / period - 1:+.3%}); "
          f"energy balance error {e['balance_error_J'] / e0['kinetic_J']:+.2e} of the initial kinetic energy")
    assert abs(sim / period - 1) < 3e-3
    assert abs(e["balance_error_J"]) < 1e-3 * e0["kinetic_J"]


def test_spring_damper_chain_on_a_road_equals_the_linear_model():
    """The paper's 3-DOF suspension built only from rigid bodies and spring-dampers (leaf spring = a linear
    spring of 212 kN/m) on an ISO 8608 class-C road, against linear_model.simulate (exact matrix
    exponential). The FE part is a fixed dummy block. Seat acceleration within 0.5 % RMS of the signal:
    central differences at dt = 1e-5 s are far more accurate; the rest is the road's 1 ms table."""
    veh = lm.Vehicle(spring_mass=0.0)
    k_leaf = lm.DEFAULT_SPRING_RATE
    block = mesh.box_mesh(0.1, 0.1, 0.1, 1, 1, 1)
    road = Road("C", 20.0, 2.0, seed=3)
    curve, time_s, z_r = vehicle.road_curve(road, fade=0.3)
    time_s, z_r = time_s[::10], z_r[::10]     # 1 kHz for the reference
    g = lm.GRAVITY
    w_total = g * (veh.axle_mass_with_wheels + veh.body_mass + veh.seat_and_driver_mass)
    loads = [L.Fixed("all"), L.Gravity(),
             L.RigidBody("axle", veh.axle_mass_with_wheels), L.RigidBody("body", veh.body_mass),
             L.RigidBody("seat", veh.seat_and_driver_mass),
             L.SpringDamper("road", "axle", veh.tyre_radial_stiffness_kt, veh.tyre_damping_ct, preload=w_total),
             L.SpringDamper("axle", "body", k_leaf, veh.suspension_damping_c,
                            preload=g * (veh.body_mass + veh.seat_and_driver_mass)),
             L.SpringDamper("body", "seat", veh.seat_stiffness_ks, veh.seat_damping_cs,
                            preload=g * veh.seat_and_driver_mass),
             L.RoadInput(curve)]
    st = State(block, Material(), loads, Solver(dt=1e-5))
    t, acc = [], []
    v_prev, n = 0.0, 50
    while st.time < road.duration - 1e-9:
        st.advance(n)
        v = st.bodies()["seat"]["v"]
        t.append(st.time - n * st.dt / 2)
        acc.append((v - v_prev) / (n * st.dt))
        v_prev = v
    ref = lm.simulate(time_s, z_r, veh, k_leaf)
    ref_acc = np.interp(t, time_s, ref["acc_seat"])
    err = np.sqrt(np.mean((np.array(acc) - ref_acc) ** 2)) / np.sqrt(np.mean(ref_acc ** 2))
    e = st.energies()
    print(f"\n3-DOF from rigid bodies vs linear model: seat acceleration RMS error {err:.2e} of its RMS; "
          f"energy balance {e['balance_error_J']:.3g} J of {e['external_work_J']:.4g} J input")
    assert err < 5e-3
    assert abs(e["balance_error_J"]) < 1e-3 * abs(e["external_work_J"])


# --- the FE spring in the vehicle -------------------------------------------------------------------
# The small stand spring with one element through the thickness (dt 1.5 us) and a vehicle scaled to it:
# its rate (~5 MN/m) is 25 x a truck spring's, so masses and stiffnesses are chosen for ~1 mm static
# deflection with the body mode near 16 Hz, inside the comfort band.
TEST_VEHICLE = lm.Vehicle(body_mass=500.0, axle_mass_with_wheels=50.0, spring_mass=0.0, seat_and_driver_mass=50.0,
                          tyre_radial_stiffness_kt=5e6, tyre_damping_ct=2000.0, suspension_damping_c=8000.0,
                          seat_stiffness_ks=2e5, seat_damping_cs=800.0)


@pytest.fixture(scope="module")
def loaded():
    spring = dataclasses.replace(load_spring(MESHES / "stand_small.toml"), n_thickness=1)
    return vehicle.static_load(stages.preload(spring), TEST_VEHICLE)


def test_static_load_carries_body_and_seat(loaded):
    """At equilibrium the eyes carry exactly the weight of body and seat: within 0.2 % (the relaxation's
    residual force criterion, 1e-5 of the internal forces, leaves a few N of the prestressed stack's kN)."""
    r = loaded.report
    print(f"\nstatic load: deflection {r['static_deflection_m'] * 1e3:.4f} mm, eye reaction {r['eye_reaction_N']:.2f} N "
          f"(body + seat {r['body_and_seat_weight_N']:.2f} N), secant rate {r['secant_rate_N_m'] / 1e3:.0f} kN/m, "
          f"kinetic / strain {r['residual_kinetic_ratio']:.2g}; peak von Mises {r['peak_stress']['von_mises_Pa'] / 1e6:.1f} "
          f"MPa in leaf {r['peak_stress']['leaf']} at x = {r['peak_stress']['x_m']:.3f} m")
    assert r["residual_kinetic_ratio"] < 1e-6
    assert abs(r["eye_reaction_N"] / r["body_and_seat_weight_N"] - 1) < 2e-3
    assert r["static_deflection_m"] > 0


def test_static_load_stress_peaks_in_the_centre_of_the_lowest_leaf():
    """Paper Fig. 6: under the static load the highest von Mises stress is in the central part (inner
    third) of the lowest leaf. Two elements through the thickness: the element-centre stress then carries
    the bending stress (at a quarter thickness); with one it would be the mid-surface's, without bending."""
    spring = load_spring(MESHES / "stand_small.toml")
    loaded = vehicle.static_load(stages.preload(spring), TEST_VEHICLE)
    peak = loaded.report["peak_stress"]
    print("\nstatic load, stand_small (2 through the thickness): peak von Mises per leaf " + ", ".join(
        f"leaf {p['leaf']}: {p['von_mises_Pa'] / 1e6:.1f} MPa at x = {p['x_m']:+.3f} m" for p in peak["per_leaf"]))
    assert peak["leaf"] == len(spring.leaves)
    assert peak["x_rel"] < 1 / 3


@pytest.fixture(scope="module")
def road_result(loaded, tmp_path_factory):
    out = tmp_path_factory.mktemp("road")
    rep = vehicle.road_run(loaded, Road("C", 20.0, 3.0, seed=1), out_dir=out, progress=False)
    return rep, out, loaded


def test_frictionless_fe_road_run_agrees_with_the_linear_model(road_result):
    """Friction off: the FE spring in the vehicle against the linear model with the FE spring's static
    (secant) rate and its mass half on the axle, on the same faded-in road: Wk-weighted seat RMS within 5 %
    and transmissibility T within 10 % (the issue's bounds; the FE spring's own modes and the mass split
    are what may differ)."""
    rep, _, loaded = road_result
    sig = rep["signals"]
    spring_mass = loaded.state.physical_mass
    veh = dataclasses.replace(TEST_VEHICLE, spring_mass=spring_mass)
    _, time_s, z_r = vehicle.road_curve(Road("C", 20.0, 3.0, seed=1), fade=0.5)
    ref = lm.simulate(time_s, z_r, veh, loaded.report["secant_rate_N_m"])
    keep = sig["time_s"] >= rep["t_skip_s"]
    fs = 1.0 / np.mean(np.diff(sig["time_s"]))
    aw_fe = weighted_rms(sig["acc_seat"][keep], fs)
    ref_seat = np.interp(sig["time_s"], time_s, ref["acc_seat"])[keep]
    aw_lin = weighted_rms(ref_seat, fs)
    T_fe = rep["comfort"]["T_ratio"]
    T_lin = np.sqrt(np.mean(np.interp(sig["time_s"], time_s, ref["acc_body"])[keep] ** 2)
                    / np.mean(np.interp(sig["time_s"], time_s, ref["acc_axle"])[keep] ** 2))
    print(f"\nFE vs linear (frictionless, class C, 3 s): a_w seat {aw_fe:.4f} vs {aw_lin:.4f} m/s^2 "
          f"({aw_fe / aw_lin - 1:+.2%}), T {T_fe:.4f} vs {T_lin:.4f} ({T_fe / T_lin - 1:+.2%}); "
          f"RTF {rep['real_time_factor']:.3f}, dt {rep['dt_s']:.3g} s")
    assert abs(aw_fe / aw_lin - 1) < 0.05
    assert abs(T_fe / T_lin - 1) < 0.10


def test_road_run_energy_balance_and_outputs(road_result):
    """The coupled run conserves energy: balance error below 0.5 % of the road's and gravity's work; the
    signals CSV reads back with the comfort reader and gives the report's A(8)."""
    from taichi_leaf.ride.comfort import comfort_metrics, read_signals_csv

    rep, out, _ = road_result
    e = np.genfromtxt(out / "energy.csv", delimiter=",", names=True)
    work = np.abs(e["external_work_J"]).max()
    print(f"\nroad run energy: balance error {e['balance_error_J'][-1]:.3g} J of {work:.4g} J work")
    assert abs(e["balance_error_J"]).max() < 5e-3 * work
    cols = read_signals_csv(out / "signals.csv")
    keep = cols["time_s"] >= rep["t_skip_s"]
    again = comfort_metrics(cols["time_s"][keep], cols["acc_axle"][keep], cols["acc_body"][keep], cols["acc_seat"][keep])
    assert again["A8_m_s2"] == pytest.approx(rep["comfort"]["A8_m_s2"], rel=1e-9)


@pytest.mark.parametrize("bad, match", [
    (L.RigidBody("axle", 1.0, ("nope",)), "nope"),
    (L.SpringDamper("axle", "moon", 1.0), "moon"),
    (L.SpringDamper("road", "axle", 1.0), "RoadInput"),
    (L.RigidBody("ground", 1.0), "ground"),
    (L.RigidBody("axle", -1.0), "mass"),
])
def test_bad_vehicle_loads_are_named(bad, match):
    m = mesh.box_mesh(0.1, 0.1, 0.01, 1, 1, 1)
    loads = [L.Fixed("all"), bad] + ([L.RigidBody("axle", 1.0)] if isinstance(bad, L.SpringDamper) else [])
    with pytest.raises(ValueError, match=match):
        State(m, Material(), loads)


def test_cli_road_run_file_and_study(tmp_path):
    """`taichi-leaf run ROAD.toml` and `taichi-leaf study` on the small stand spring (one element through the
    thickness, a light vehicle), short roads: files, table beside the paper's, exit codes; bad input first."""
    import json

    from taichi_leaf.cli import main

    run_file = tmp_path / "road.toml"        # the bundled example, its spring found from tmp_path
    run_file.write_text((MESHES / "stand_small_road_run.toml").read_text().replace(
        'spring = "stand_small.toml"', f'spring = "{(MESHES / "stand_small.toml").as_posix()}"'))
    assert main(["run", str(run_file), "--out", str(tmp_path / "road")]) == 0
    rep = json.loads((tmp_path / "road" / "report.json").read_text())
    assert rep["comfort"]["A8_m_s2"] > 0 and rep["friction_J"] > 0
    bad = tmp_path / "bad.toml"
    bad.write_text(run_file.read_text().replace("class = \"B\"", "class = \"Z\""))
    assert main(["run", str(bad)]) == 2
    bad.write_text(run_file.read_text().replace("[vehicle]", "[vehicel]"))
    assert main(["run", str(bad)]) == 2
    assert main(["study", "--spring", str(MESHES / "stand_small.toml"), "--out", str(tmp_path / "s"),
                 "--frictions", "nonsense", "--classes", "A"]) == 2
    out = tmp_path / "study"
    assert main(["study", "--spring", str(MESHES / "stand_small.toml"), "--out", str(out), "--frictions",
                 "dry_clean", "--classes", "A", "--duration", "1.3", "--fade", "0.1", "--skip", "0.3",
                 "--jobs", "1"]) == 0
    table = (out / "table5.md").read_text()
    assert "| dry_clean | A |" in table and "0.276" in table       # ours beside the paper's 0.276
    for name in ("table5.csv", "study.json", "cases/dry_clean_A/signals.csv", "fig7_displacements.png",
                 "fig9_A8.png"):
        assert (out / name).exists(), name


def test_rigid_bodies_give_the_same_numbers_in_both_loop_structures():
    """The parallel loop (per-step kernels, GPU and large meshes) against the fused one: a bar carrying a
    body on a spring-damper to a moving 'road', 400 steps; equal to round-off of the positions."""
    m = mesh.box_mesh(0.2, 0.02, 0.02, 8, 1, 1)
    road = L.Curve((0.0, 1e-3), (0.0, 1e-4))
    loads = [L.Fixed("x0"), L.RigidBody("tip", 2.0, ("x1",), "x"), L.SpringDamper("road", "tip", 1e6, 50.0),
             L.RoadInput(road)]
    u = {}
    for loop in ("fused", "parallel"):
        st = State(m, Material(), loads, Solver(), loop=loop)
        st.advance(400)
        u[loop] = st.bodies()["tip"]["u"], st.displacements()
    # The loops sum the nodal forces in different orders. Displacements (~2e-7 m) are differences of
    # positions (~0.2 m) that carry the round-off (observed 4e-16 m, ~15 ulps of 0.2 m): the bound is
    # 1e-12 of the positions, still 1e-6 of the motion.
    scale = 1e-12 * np.abs(m.points).max()
    assert abs(u["parallel"][0] - u["fused"][0]) < scale
    assert np.abs(u["parallel"][1] - u["fused"][1]).max() < scale


def test_trace_rows_equal_the_states_sampled_from_python_in_both_loops(loaded):
    """The road run samples bodies, friction work and hot-spot stresses inside the step loop
    (State.set_trace). Against the same State advanced 50 steps at a time and read from Python (bodies(),
    contact_results(), stress.surface_stress: reads that change nothing), on the loaded small spring with
    friction, its axle knocked (0.5 m/s), on a class C road: the same numbers to round-off (the friction
    work is summed in another order), and the running peak is the largest sampled surface von Mises (or the
    start). The same for the parallel loop (GPU, large meshes), whose trace is a kernel of its own."""
    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.fe.stress import surface_stress, surface_von_mises
    curve, _, _ = vehicle.road_curve(Road("C", 20.0, 1.0, seed=3), fade=0.0)
    pre = loaded.preloaded
    every, n, hot = 50, 400, np.array([0, 7, 11], np.int32)

    def road_state(loop):
        st = State(loaded.state.mesh, pre.spring.material, vehicle.road_loads(loaded, curve),
                   dataclasses.replace(pre.solver, damping_alpha=0.0), contact=stages.leaf_contacts(
                       pre.spring, friction_preset("rusty_dry"), **pre.contact_kw), loop=loop)
        st.continue_from(loaded.state)
        rb = st.rb.to_numpy()
        rb[st.body_names.index("axle"), 1] = 0.5      # a knock on the axle: the leaves slide within 400 steps
        st.rb.from_numpy(rb)
        return st

    for loop in ("fused", "parallel"):
        host, st = road_state(loop), road_state(loop)
        start = surface_von_mises(host)
        st.set_trace(every, n, elements=hot)
        st.set_stress_peak(start)
        st.advance(n)
        rows = st.trace_rows()
        ref, peak = [], start.copy()
        for k in range(n // every):
            host.advance(every)
            b, s = host.bodies(), surface_stress(host)
            ref.append([host.step, host.time, host.contact_results()["friction_J"].sum(),
                        *(b[name][q] for name in host.body_names for q in ("u", "v")),
                        *np.column_stack([s["sigma_xx_top"], s["von_mises_top"], s["sigma_xx_bottom"],
                                          s["von_mises_bottom"]])[hot].ravel()])
            peak = np.maximum(peak, surface_von_mises(host, s))
        ref = np.array(ref)
        assert rows.shape == ref.shape and ref[-1, 2] > 0      # friction work done: the sum is tested
        # bodies and friction: the same arithmetic (1e-12 of each column's largest value). Stresses come
        # from displacement gradients: positions (~0.5 m) round off at ~1e-16 of themselves, strains (~1e-3
        # over 60 mm elements) are ~1e-4 m of relative motion, so compiled differently (the step loop's
        # kernel, the stress module's) they agree to ~1e-12 of the stress (observed 2.4e-12): bound 1e-10
        # of the largest.
        scale = np.abs(ref).max(axis=0)
        n_body = 3 + 2 * len(st.body_names)
        scale[n_body:] = 1e2 * scale[n_body:].max()
        assert np.all(np.abs(rows - ref) <= 1e-12 * scale), loop
        assert np.all(np.abs(st.stress_peak() - peak) <= 1e-10 * peak.max()), loop
        assert np.all(np.abs(st.trace_now() - rows[-1]) <= 1e-12 * scale), loop


def test_trace_is_refused_for_advances_longer_than_it_has_room_for(loaded):
    st = State(loaded.state.mesh, loaded.preloaded.spring.material, [L.Fixed("clamp")], Solver())
    with pytest.raises(ValueError, match="set_trace"):
        st.set_trace(0, 10)
    with pytest.raises(ValueError, match="elements"):
        st.set_trace(5, 10, elements=[st.n_elements])
    st.set_trace(5, 10)
    with pytest.raises(ValueError, match="up to 10 steps"):
        st.advance(11)


def test_saved_loaded_spring_is_the_same_state_and_is_checked(loaded, tmp_path):
    """``save_loaded`` / ``load_loaded``: the file holds the loaded spring's State as it was (a copy: every
    array and scalar equal, bit for bit; that its road run is the same is the bench test below), and a file
    made with another friction, vehicle, solver or spring is refused by name."""
    from taichi_leaf.fe.contact import Friction

    path = vehicle.save_loaded(loaded, tmp_path / "loaded.npz")
    back = vehicle.load_loaded(path, spring=loaded.preloaded.spring, friction=loaded.friction,
                               solver=loaded.preloaded.solver, vehicle=TEST_VEHICLE)
    assert back.report == loaded.report and back.vehicle == TEST_VEHICLE
    (s0, a0), (s1, a1) = loaded.state.checkpoint(), back.state.checkpoint()
    assert s0 == s1 and a0.keys() == a1.keys() and all(np.array_equal(a0[k], a1[k]) for k in a0)
    for kw, what in ((dict(friction=Friction(0.3)), "friction"),
                     (dict(vehicle=dataclasses.replace(TEST_VEHICLE, body_mass=1.0)), "vehicle"),
                     (dict(solver=Solver(energy_every=7)), "solver"),
                     (dict(spring=load_spring(MESHES / "stand_small.toml")), "spring")):
        with pytest.raises(stages.StageMismatch, match=rf"{path}.*{what}"):
            vehicle.load_loaded(path, **kw)
    bad = tmp_path / "bad.npz"
    bad.write_text("not a file of save_loaded")
    with pytest.raises(ValueError, match=rf"{bad}: not a saved loaded spring"):
        vehicle.load_loaded(bad)


def test_bench_road_cli_saves_then_reuses_the_loaded_springs(tmp_path, capsys):
    """`taichi-leaf bench --road --state` wiring (no timing asserted): the first call writes the unscaled and
    the fibre-scaled loaded spring, the second reuses both, gives the same metrics and (--profile) the road
    State's per-step profile; too short a road is refused before any preload."""
    import json

    from taichi_leaf.cli import main

    args = ["bench", "--road", "--spring", str(MESHES / "stand_small.toml"), "--simulated-s", "1",
            "--state", str(tmp_path / "loaded.npz"), "--json"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)["runs"]
    assert (tmp_path / "loaded.npz").exists() and (tmp_path / "loaded.fibre.npz").exists()
    assert main(args + ["--profile"]) == 0
    second = json.loads(capsys.readouterr().out)["runs"]
    assert [r["scaling"] for r in second] == ["none", "fibre"]
    for r in second:           # the per-step profile of the road State (fused loop: every part)
        p = r["profile"]
        assert set(p["parts"]) == {"elements", "contact", "search", "bodies", "nodes"} and p["step_s"] > 0
        assert p["other_s"] == pytest.approx(p["step_s"] - sum(p["parts"].values()))
    assert [r["loaded_reused"] for r in first + second] == [False, False, True, True]
    for x, y in zip(first, second):
        assert x["static_deflection_m"] == y["static_deflection_m"]
        assert all(abs(x["comfort"][k] - y["comfort"][k]) <= 1e-12 * abs(x["comfort"][k]) for k in x["comfort"])
    assert main(args[:4] + ["--simulated-s", "0.5"]) == 2
    assert "at least 1 s of road" in capsys.readouterr().err
    assert main(["bench", "--road", "--help"]) == 0 and "--state" in capsys.readouterr().out


def test_step_profile_times_the_parts_of_the_fused_loop_and_the_whole_step_of_the_parallel_one(loaded):
    """``profile.step_profile`` of a road State: every part of the fused loop, the whole step only of the
    parallel one (a GPU's); the State is left as it was."""
    from taichi_leaf.fe.profile import step_profile

    curve, _, _ = vehicle.road_curve(Road("C", 20.0, 1.0, seed=3), fade=0.0)
    pre = loaded.preloaded
    for loop, parts in (("fused", {"elements", "contact", "search", "bodies", "nodes"}), ("parallel", set())):
        st = State(loaded.state.mesh, pre.spring.material, vehicle.road_loads(loaded, curve), pre.solver,
                   contact=stages.leaf_contacts(pre.spring, pre.friction, **pre.contact_kw), loop=loop)
        st.continue_from(loaded.state)
        step0, t0, x0 = st.step, st.time, st.positions()
        p = step_profile(st, steps=20, repeats=1)
        assert set(p["parts"]) == parts and p["step_s"] > 0, loop
        assert (st.step, st.time) == (step0, t0) and np.array_equal(st.positions(), x0), loop   # restored
