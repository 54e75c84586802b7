"""Structural verification of the explicit solver: beam theory, frequency, energy, time step, BCs, errors."""

import math

import numpy as np
import pytest

from taichi_leaf import io
from taichi_leaf.fe import loads, solver
from taichi_leaf.fe import mesh as meshmod
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.solver import InstabilityError, State, assembly_parts, relax, run

MAT = Material()
L, T, B = 0.4, 0.01, 0.01          # cantilever L/t = 40, steel
P = -20.0                          # N at the tip: deflection ~L/400, geometric nonlinearity negligible


def timoshenko_tip(P):
    """Tip deflection of an end-loaded cantilever, Timoshenko beam theory (shear factor of Cowper)."""
    I = B * T ** 3 / 12
    kappa = 10 * (1 + MAT.nu) / (12 + 11 * MAT.nu)
    return P * L ** 3 / (3 * MAT.E * I) + P * L / (kappa * MAT.mu * B * T)


def cantilever(nz, nx_per_nz=20):
    m = meshmod.box_mesh(L, B, T, nx_per_nz * nz, 1, nz)
    return m, [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, P))]


@pytest.fixture(scope="module")
def static_cantilevers():
    out = {}
    for nz in (1, 2, 4):
        m, bc = cantilever(nz)
        st = State(m, MAT, bc, Solver(energy_every=500))
        e = relax(st, tol=1e-10)
        tip = st.displacements()[m.node_sets["x1"], 2].mean()
        out[nz] = dict(err=tip / timoshenko_tip(P) - 1, e=e)
    print("\ncantilever L/t=40 tip deflection error vs Timoshenko (elements through thickness: error):")
    for nz, r in out.items():
        share = r["e"]["hourglass_J"] / (r["e"]["internal_J"] + r["e"]["hourglass_J"])
        print(f"  {nz}: {r['err']:+.3%}   hourglass share {share:.4f} (theory {1 / nz ** 2:.4f})")
    return out


def test_cantilever_tip_deflection_against_timoshenko(static_cantilevers):
    # 2 % with two elements through the thickness (the bar); every mesh, h-refined at a fixed
    # aspect ratio, stays within 1.5 %: the remainder is the built-in end's local stiffening, not locking.
    assert abs(static_cantilevers[2]["err"]) < 0.02
    for r in static_cantilevers.values():
        assert abs(r["err"]) < 0.015


def test_hourglass_energy_share_follows_assumed_strain_theory(static_cantilevers):
    """The centroid misses the linear strain through each element: share 1/n^2 with n elements."""
    for nz, r in static_cantilevers.items():
        e = r["e"]
        share = e["hourglass_J"] / (e["internal_J"] + e["hourglass_J"])
        assert share == pytest.approx(1 / nz ** 2, rel=0.1)
        assert abs(e["balance_error_J"]) < 1e-3 * e["external_work_J"]   # static balance: W = 2 U (+ damping)


def test_first_bending_frequency_and_energy_conservation():
    m, _ = cantilever(2)
    st = State(m, MAT, [loads.Fixed("x0")], Solver(energy_every=50))
    beta = 1.8751040687
    x = m.points[:, 0] / L     # Euler-Bernoulli first mode shape as initial velocity
    phi = np.cosh(beta * x) - np.cos(beta * x) - 0.734095514 * (np.sinh(beta * x) - np.sin(beta * x))
    v = np.zeros((m.n_nodes, 3))
    v[:, 2] = 0.05 * phi / phi.max()
    st.set_velocities(v)
    f_eb = beta ** 2 / (2 * np.pi * L ** 2) * math.sqrt(MAT.E * B * T ** 3 / 12 / (MAT.rho * B * T))
    tip = m.node_sets["x1"]
    times, w, totals = [], [], []

    def sample(st, e):
        times.append(st.time)
        w.append(st.displacements()[tip, 2].mean())
        totals.append(e["kinetic_J"] + e["internal_J"] + e["hourglass_J"])

    run(st, 3.2 / f_eb, progress=False, on_sample=sample)
    assert st.step > 10_000
    t, w = np.array(times), np.array(w)
    up = np.where((w[:-1] < 0) & (w[1:] >= 0))[0]          # upward zero crossings, interpolated
    tc = t[up] - w[up] * (t[up + 1] - t[up]) / (w[up + 1] - w[up])
    f = (len(tc) - 1) / (tc[-1] - tc[0])
    print(f"\nfirst bending frequency {f:.3f} Hz, Euler-Bernoulli {f_eb:.3f} Hz ({f / f_eb - 1:+.3%})")
    assert f == pytest.approx(f_eb, rel=0.02)
    totals = np.array(totals)
    assert np.abs(totals - totals[0]).max() < 0.005 * totals.max()


def test_mass_proportional_damping_decay_and_energy():
    m, _ = cantilever(1)
    alpha = 30.0
    st = State(m, MAT, [loads.Fixed("x0")], Solver(damping_alpha=alpha, energy_every=100))
    v = np.zeros((m.n_nodes, 3))
    v[:, 2] = 0.05 * (m.points[:, 0] / L) ** 2
    st.set_velocities(v)
    e0 = st.energies()
    status, e = run(st, 0.1, progress=False)
    total = e["kinetic_J"] + e["internal_J"] + e["hourglass_J"]
    # every mode decays as exp(-alpha t / 2) in amplitude, so the energy as exp(-alpha t) (+- a phase)
    assert total == pytest.approx(e0["kinetic_J"] * math.exp(-alpha * 0.1), rel=0.1)
    assert abs(e["balance_error_J"]) < 0.01 * e0["kinetic_J"]
    assert e["damping_J"] == pytest.approx(e0["kinetic_J"] - total, rel=0.01)


def test_energy_balance_with_gravity_force_and_prescribed_motion(tmp_path):
    m, _ = cantilever(1)
    ramp = loads.Curve.smooth_ramp(0.01)
    bc = [loads.Fixed("x0"), loads.Gravity((0, 0, -9.81), ramp),
          loads.Displacement("x1", "z", ramp, scale=-1e-3), loads.NodalForce("x1", (5.0, 0, 0), ramp)]
    st = State(m, MAT, bc, Solver(energy_every=100))
    status, e = run(st, 0.02, out_dir=tmp_path, progress=False)
    hist = io.read_csv(tmp_path / "energy.csv")
    peak = np.max(hist["kinetic_J"] + hist["internal_J"] + hist["hourglass_J"])
    assert status == "done" and hist["time_s"][-1] == pytest.approx(0.02, rel=1e-3)
    assert np.abs(hist["balance_error_J"]).max() < 0.01 * peak
    assert np.allclose(st.displacements()[m.node_sets["x1"], 2], -1e-3, atol=1e-12)


def power_iteration_omega_max(st, iters=300, seed=0):
    """Highest frequency of the assembled linearised system, M^-1 K by power iteration on the kernels."""
    x0 = st.mesh.points
    free = st.bc_kind.to_numpy() == 0
    m = st.node_mass[:, None]
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(x0.shape) * free
    lam, eps = 0.0, 1e-9 * np.ptp(x0)
    for _ in range(iters):
        u /= np.linalg.norm(u)
        st.set_positions(x0 + eps * u)
        fp = st.internal_forces()
        st.set_positions(x0 - eps * u)
        ku = (fp - st.internal_forces()) / (2 * eps)
        w = ku / m * free
        lam = np.sum(u * w)
        u = w
    st.set_positions(x0)
    return math.sqrt(lam)


@pytest.mark.parametrize("dims, div", [((0.1, 0.01, 0.01), (10, 1, 1)),     # one element thick, cubes
                                       ((0.1, 0.04, 0.006), (10, 3, 2)),    # flat leaf-like elements
                                       ((0.03, 0.02, 0.01), (3, 3, 3))])    # block
def test_critical_step_is_safe_and_not_wasteful(dims, div):
    m = meshmod.box_mesh(*dims, *div)
    st = State(m, MAT)
    dt_exact = 2 / power_iteration_omega_max(st)
    print(f"\n{div}: element bound {st.ts.dt_critical:.4g} s, assembled 2/omega_max {dt_exact:.4g} s, "
          f"LS-DYNA L_c/c {st.ts.dt_lsdyna:.4g} s")
    assert st.ts.dt_critical <= dt_exact * (1 + 1e-6)
    assert st.ts.dt_critical >= 0.6 * dt_exact
    assert st.dt == pytest.approx(0.9 * st.ts.dt_critical)


def test_requested_step_above_stable_is_refused_and_mass_scaling_reports_added_mass():
    m = meshmod.box_mesh(0.1, 0.01, 0.004, 10, 1, 2)
    st = State(m, MAT)
    with pytest.raises(ValueError, match="Solver.dt=.*above the stable step"):
        State(m, MAT, solver=Solver(dt=2 * st.dt))
    target = 3 * st.dt
    ms = State(m, MAT, solver=Solver(mass_scaling_dt=target))
    assert ms.dt == pytest.approx(target)
    # uniform mesh: every element's density grows by (target / dt)^2
    assert ms.ts.added_mass == pytest.approx(st.physical_mass * 8, rel=1e-9)
    assert ms.ts.added_mass_percent == pytest.approx(800, rel=1e-9)
    assert ms.node_mass.sum() == pytest.approx(9 * st.physical_mass, rel=1e-12)


def test_unstable_run_stops_with_step_time_and_cause_and_keeps_output(tmp_path):
    m, _ = cantilever(1)
    crush = [loads.Fixed("x0"), loads.NodalForce("x1", (0, 0, -5e7), loads.Curve.ramp(0.005))]   # inverts the tip
    st = State(m, MAT, crush, Solver(energy_every=50))
    with pytest.raises(InstabilityError, match=r"element \d+ inverted .*steps \d+\.\.\d+ \(t <= .* s\)") as err:
        run(st, 0.01, out_dir=tmp_path, vtu_every=1, progress=False)
    assert err.value.step > 0 and err.value.time > 0
    hist = io.read_csv(tmp_path / "energy.csv")
    assert len(hist["time_s"]) >= 2 and hist["time_s"][-1] < err.value.time
    steps = io.read_series(tmp_path / "vtu")
    assert len(steps) == len(hist["time_s"])       # every sample before the failure has its VTU step


def test_bad_load_inputs_are_named():
    m = meshmod.box_mesh(0.01, 0.01, 0.01, 2, 1, 1)
    with pytest.raises(ValueError, match="loads\\[1\\].*node 0 component z is already constrained"):
        State(m, MAT, [loads.Fixed("x0"), loads.Displacement("x0", "z", loads.Curve.ramp(1.0))])
    with pytest.raises(ValueError, match="components='w'"):
        State(m, MAT, [loads.Fixed("x0", "w")])
    with pytest.raises(ValueError, match="Curve: times must increase"):
        loads.Curve((0, 1, 1), (0, 1, 2))
    with pytest.raises(ValueError, match="Solver.damping_alpha"):
        Solver(damping_alpha=-1)


def test_prescribed_velocity_moves_the_set_exactly_and_balances_energy():
    m, _ = cantilever(1)
    v_z = -0.02                                            # m/s, constant after a linear start
    start = loads.Curve((0.0, 0.002, 1.0), (0.0, 1.0, 1.0))
    st = State(m, MAT, [loads.Fixed("x0"), loads.Velocity("x1", "z", start, scale=v_z)], Solver(energy_every=100))
    status, e = run(st, 0.01, progress=False)
    expect = v_z * (st.time - 0.001)                       # integral of the velocity history to the last step
    # To 1 % of one step's motion: the ramp's kink inside a step and the round-off of the 0.4 m coordinates
    # over 8,000 steps leave ~2e-13 m; a step too many or too few is |v| dt = 2.5e-8 m.
    assert np.abs(st.displacements()[m.node_sets["x1"], 2] - expect).max() < 0.01 * abs(v_z) * st.dt
    assert abs(e["balance_error_J"]) < 0.01 * e["external_work_J"]


def _block_with_tip_load():
    """An 8x4x2 block with a fixed end and a tip load: the loops' and assemblies' comparison case."""
    return (meshmod.box_mesh(0.08, 0.04, 0.02, 8, 4, 2),
            [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, -500.0))])


def test_parallel_loop_gives_the_fused_loops_numbers_on_a_block(monkeypatch):
    """The parallel loop's assembly (contiguous parts of the elements run by the threads, the nodes an earlier part
    owns in extra rows) against the fused loop's element-order scatter: a 8x4x2 block, fixed end, tip load,
    300 steps; equal to round-off, with the default parts (PARTS_PER_THREAD a thread) and with 5."""
    import taichi as ti

    m, bc = _block_with_tip_load()
    u = {}
    cfg = ti.lang.impl.current_cfg()
    for loop, parts in (("fused", None), ("parallel", None), ("parallel", 5)):
        if parts:   # the State takes its parts from the thread count: 5 parts on this machine's threads
            monkeypatch.setattr(cfg, "cpu_max_num_threads", 1)
            monkeypatch.setattr(solver, "PARTS_PER_THREAD", parts)
        st = State(m, Material(), bc, Solver(), loop=loop)
        assert st.scatter == (solver.PARTS_PER_THREAD * cfg.cpu_max_num_threads if loop == "parallel" else 1)
        st.advance(300)
        u[loop, parts] = st.displacements()
    # the loops add each node's element forces in other orders (~1e-16 relative per step); displacements
    # (~1e-7 m here) are differences of positions (~0.1 m): 1e-12 of the positions is ~1e-5 of the motion
    fused = u["fused", None]
    assert np.abs(fused).max() > 1e-9
    for key in (("parallel", None), ("parallel", 5)):
        assert np.abs(u[key] - fused).max() < 1e-12 * np.abs(m.points).max(), key


def test_a_parallel_loops_checkpoint_resumes_with_other_parts(monkeypatch):
    """A checkpoint holds no force rows (zero between steps) nor their assembly, whose size is the thread
    count's: one taken with the default parts resumes with 5 parts (another machine's cores) and ends where the
    uninterrupted run ends, to round-off (1e-12 of the positions, as the loops' test)."""
    import taichi as ti

    m, bc = _block_with_tip_load()
    a = State(m, Material(), bc, Solver(), loop="parallel")
    a.advance(100)
    scalars, arrays = a.checkpoint()
    a.advance(100)
    monkeypatch.setattr(ti.lang.impl.current_cfg(), "cpu_max_num_threads", 1)
    monkeypatch.setattr(solver, "PARTS_PER_THREAD", 5)
    b = State(m, Material(), bc, Solver(), loop="parallel")
    assert b.scatter == 5 and b.f.shape != a.f.shape
    b.restore(scalars, arrays)
    b.advance(100)
    assert np.abs(a.displacements()).max() > 1e-9
    assert np.abs(b.positions() - a.positions()).max() < 1e-12 * np.abs(m.points).max()


@pytest.mark.parametrize("parts", [2, 3, 16])
def test_assembly_parts_add_every_element_force_once_and_no_row_is_shared_by_two_parts(parts):
    """assembly_parts against np.add.at: element forces scattered into the rows (tgt) and each node's extra
    rows added give the assembled nodal forces exactly (integers), and every row is written by one part only
    (what lets the parts run on threads with plain adds); 16 parts on 20 elements share a node among up to 7."""
    m = meshmod.box_mesh(0.05, 0.02, 0.01, 5, 2, 2)
    hexes, nn = np.asarray(m.hexes), len(m.points)
    tgt, ptr, rows, n_rows = assembly_parts(hexes, nn, parts)
    rng = np.random.default_rng(parts)
    fe = rng.integers(-1000, 1000, size=(len(hexes), 8)).astype(float)
    want = np.zeros(nn)
    np.add.at(want, hexes.ravel(), fe.ravel())
    f = np.zeros(n_rows)
    np.add.at(f, tgt.ravel(), fe.ravel())
    got = f[:nn] + np.array([f[rows[ptr[i]:ptr[i + 1]]].sum() for i in range(nn)])
    assert np.array_equal(got, want)
    bounds = np.arange(parts + 1) * len(hexes) // parts       # the kernel's part bounds p ne // P
    part = np.repeat(np.searchsorted(bounds, np.arange(len(hexes)), side="right") - 1, 8)
    writers = {}
    for r, p in zip(tgt.ravel(), part):
        writers.setdefault(r, set()).add(p)
    assert all(len(w) == 1 for w in writers.values())
    assert n_rows == len(writers) and sorted(writers) == list(range(n_rows))
    assert np.diff(ptr).max() == (6 if parts == 16 else 1)     # extra rows of the node most shared
