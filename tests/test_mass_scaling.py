"""Selective (through-thickness fibre) mass scaling: translation, modes, stability limit, bodies, bad input.

Figures are printed with ``-s``.
"""

import math

import numpy as np
import pytest

from taichi_leaf.fe import hex8, mesh
from taichi_leaf.fe import loads as L
from taichi_leaf.fe import mass_scaling as ms
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.solver import InstabilityError, State

MAT = Material()
LEN, WID, THK = 0.8, 0.05, 0.012     # a half leaf: 50 mm elements, one through the thickness


def strip(nx=16, nz=1):
    return mesh.box_mesh(LEN, WID, THK, nx, 1, nz)


def _scaled_step(m, gain):
    """Measured stable step of mesh m scaled with a uniform gain (the planner's own pieces)."""
    geo = hex8.element_geometry(m.points[m.hexes], MAT)
    nm = np.zeros(m.n_nodes)
    np.add.at(nm, m.hexes.ravel(), geo["node_mass"].ravel())
    fib, _ = ms.thickness_fibres(m.points, m.hexes)
    beta = ms.fibre_beta(m.points, fib, nm, gain, ms.shear_ratio(MAT))
    K = ms.stiffness_matrix(m.points, m.hexes, geo, MAT)
    return K, nm, fib, beta


def test_fibres_of_a_strip_and_added_matrix_keeps_mass_and_momentum():
    """Every node lies on one fibre of nz + 1 nodes; 1^T M* = 1^T M (row sums of the added part zero)."""
    for nz in (1, 2):
        m = strip(8, nz)
        K, nm, fib, beta = _scaled_step(m, 4.0)
        n = (fib >= 0).sum(axis=1)
        assert (n == nz + 1).all() and len(np.unique(fib[fib >= 0])) == m.n_nodes
        M = ms.mass_matrix(nm, fib, beta)
        ones = np.zeros(3 * m.n_nodes)
        ones[2::3] = 1.0
        assert np.abs(M @ ones - np.repeat(nm, 3) * ones).max() < 1e-12 * nm.max()
        assert beta[:, 2].min() > 0 and beta[:, 0].max() < beta[:, 2].min()   # along the fibre: the most


def test_gravity_and_rigid_translation_are_exact_under_fibre_scaling():
    """A free strip under gravity with an initial velocity: every node moves as x0 + v0 t + g t^2 / 2, as
    without scaling (the added inertia acts on relative motion only). Tolerance: round-off of 2000 steps."""
    m = strip()
    v0 = np.array([0.3, -0.2, 1.0])
    out = {}
    for sol in (Solver(), Solver(fibre_scaling_dt=3.0e-6)):
        st = State(m, MAT, [L.Gravity()], sol)
        st.set_velocities(np.tile(v0, (m.n_nodes, 1)))
        st.advance(2000)
        t = st.time
        exact = m.points + v0 * t + 0.5 * np.array([0, 0, -9.81]) * t * t
        out[sol.fibre_scaling_dt] = (t, np.abs(st.positions() - exact).max(), st.energies())
    for target, (t, err, e) in out.items():
        print(f"\nfibre_scaling_dt {target}: t = {t:.4g} s, max position error {err:.2e} m, balance "
              f"{e['balance_error_J']:.2e} J of kinetic {e['kinetic_J']:.3g} J")
        assert err < 1e-12 * (1 + np.abs(m.points).max())
        # kinetic energy 1/2 v^T M* v of the translation = that of the lumped mass, exactly
        ke = 0.5 * MAT.rho * LEN * WID * THK * np.sum((v0 + np.array([0, 0, -9.81]) * t) ** 2)
        assert e["kinetic_J"] == pytest.approx(ke, rel=1e-12)
        # the balance's only error is the external work's half-step offset, m g^2 dt t / 2 ~ 1e-6 here
        assert abs(e["balance_error_J"]) < 1e-5 * e["kinetic_J"]


def test_scaled_step_gains_and_keeps_the_low_bending_modes():
    """Cantilever half leaf (L 0.8 m, h 12 mm, 50 mm elements): the measured step grows ~ in-plane size /
    thickness, the bending modes below 200 Hz move by < 1 % (eigen-analysis of K x = w^2 M x with and
    without the added inertia, the same K)."""
    m = strip()
    K, nm, fib, beta = _scaled_step(m, 4.0)
    M0, M1 = ms.mass_matrix(nm), ms.mass_matrix(nm, fib, beta)
    free = np.ones(3 * m.n_nodes, bool)
    x0 = m.node_sets["x0"]
    free[(3 * x0[:, None] + np.arange(3)).ravel()] = False
    f0 = ms.lowest_frequencies(K, M0, free, 8)
    f1 = ms.lowest_frequencies(K, M1, free, 8)
    w0, w1 = ms.max_frequency(K, M0), ms.max_frequency(K, M1)
    band = f0 < 200
    print(f"\nstep gain {w0 / w1:.2f}; modes (Hz) {np.round(f0[band], 2)} change % "
          f"{np.round(100 * (f1[band] / f0[band] - 1), 3)}")
    assert band.sum() >= 3                       # several bending modes, not only the first
    assert np.abs(f1[band] / f0[band] - 1).max() < 0.01
    assert w0 / w1 > 3.0


def test_scaled_state_vibrates_at_the_unscaled_frequency_and_conserves_energy():
    """The kernels with fibre scaling: first bending frequency of the cantilever within 1 % of the unscaled
    run and of Euler-Bernoulli (2 %: the discretisation); >= 1e5 steps with total energy drift < 0.5 %."""
    m = strip(16, 1)
    beta_l = 1.8751040687
    x = m.points[:, 0] / LEN
    phi = np.cosh(beta_l * x) - np.cos(beta_l * x) - 0.734095514 * (np.sinh(beta_l * x) - np.sin(beta_l * x))
    f_eb = beta_l ** 2 / (2 * np.pi * LEN ** 2) * math.sqrt(MAT.E * THK ** 2 / 12 / MAT.rho)
    freq = {}
    for sol in (Solver(energy_every=100), Solver(energy_every=100, fibre_scaling_dt=5.0e-6)):
        st = State(m, MAT, [L.Fixed("x0")], sol)
        v = np.zeros((m.n_nodes, 3))
        v[:, 2] = 0.05 * phi / phi.max()
        st.set_velocities(v)
        tip = m.node_sets["x1"]
        t, w, tot = [], [], []
        n_steps = max(100_000, int(2.2 / f_eb / st.dt))
        while st.step < n_steps:
            st.advance(100)
            e = st.energies()
            t.append(st.time)
            w.append(st.displacements()[tip, 2].mean())
            tot.append(e["kinetic_J"] + e["internal_J"] + e["hourglass_J"])
        t, w, tot = np.array(t), np.array(w), np.array(tot)
        up = np.where((w[:-1] < 0) & (w[1:] >= 0))[0]
        tc = t[up] - w[up] * (t[up + 1] - t[up]) / (w[up + 1] - w[up])
        freq[sol.fibre_scaling_dt] = (len(tc) - 1) / (tc[-1] - tc[0])
        drift = np.abs(tot - tot[0]).max() / tot.max()
        print(f"\nfibre_scaling_dt {sol.fibre_scaling_dt}: dt {st.dt:.3g} s, {st.step} steps, f1 "
              f"{freq[sol.fibre_scaling_dt]:.4f} Hz (Euler-Bernoulli {f_eb:.4f}), energy drift {drift:.2e}")
        assert st.step >= 100_000 and drift < 0.005
    assert freq[5.0e-6] == pytest.approx(freq[None], rel=0.01)
    assert freq[5.0e-6] == pytest.approx(f_eb, rel=0.02)


def test_measured_step_is_the_stability_limit():
    """Run at 0.97 x 2 / omega_max of the scaled model: stable; at 1.05 x: it blows up. The planner's step
    (safety 0.9) is below the limit."""
    m = strip(8, 1)
    st = State(m, MAT, [L.Fixed("x0")], Solver(fibre_scaling_dt=5.0e-6))
    limit = st.ts.fibre["dt_stable"] / st.solver.dt_safety
    assert st.dt <= st.ts.fibre["dt_stable"] < limit
    rng = np.random.default_rng(3)
    kick = 1e-3 * rng.standard_normal((m.n_nodes, 3))
    results = {}
    for factor in (0.97, 1.05):
        st = State(m, MAT, [L.Fixed("x0")], Solver(fibre_scaling_dt=5.0e-6))
        st.dt = factor * limit                    # above the planned step on purpose: probe the limit
        st.set_velocities(kick)
        try:
            st.advance(20_000)
            e = st.energies()
            results[factor] = math.isfinite(e["kinetic_J"]) and e["kinetic_J"] < 1e3
        except InstabilityError:
            results[factor] = False
    print(f"\nmeasured limit {limit:.4g} s: stable at 0.97 x {results[0.97]}, at 1.05 x {results[1.05]}")
    assert results[0.97] and not results[1.05]


def test_body_linked_to_half_of_the_fibres_balances_energy_and_momentum():
    """A strip whose end fibres are linked to a 2 kg body at their TOP nodes only (the body's other side
    free), under gravity, with a spring to the ground: the fibre's Schur complement enters the body's
    equation. Energy balance to 1e-3 of the input (as the lumped model, 7e-5); the body's motion within 1 % of
    the unscaled run."""
    m = strip(8, 1)
    top_end = m.node_sets["x1"][m.points[m.node_sets["x1"], 2] > THK / 2]
    m.node_sets["tip_top"] = top_end
    bc = [L.Fixed("x0"), L.RigidBody("tip", 2.0, ("tip_top",), "z"), L.SpringDamper("ground", "tip", 2e4, 0.0),
          L.Gravity()]
    u = {}
    for sol in (Solver(energy_every=200), Solver(energy_every=200, fibre_scaling_dt=5.0e-6)):
        st = State(m, MAT, bc, sol)
        hist = []
        while st.time < 0.05:
            st.advance(200)
            hist.append(st.bodies()["tip"]["u"])
        e = st.energies()
        u[sol.fibre_scaling_dt] = np.array(hist), st.time
        scale = abs(e["external_work_J"]) + e["kinetic_J"]
        print(f"\nfibre_scaling_dt {sol.fibre_scaling_dt}: body u {hist[-1]:.5g} m, balance "
              f"{e['balance_error_J']:.2e} J of {scale:.3g} J")
        assert abs(e["balance_error_J"]) < 1e-3 * scale
    a, b = u[None][0], u[5.0e-6][0]
    ta, tb = np.linspace(0, u[None][1], len(a) + 1)[1:], np.linspace(0, u[5.0e-6][1], len(b) + 1)[1:]
    assert np.abs(np.interp(tb, ta, a) - b).max() < 0.01 * np.abs(a).max()


def test_free_fibres_step_as_the_general_update_and_the_dense_mass_matrix():
    """The free fibres' update (fib_inv, Sherman-Morrison of M*) against the general fibre update (every fibre
    sent there) and against a dense solve M* a = f_ext - f_int: one damped step of a deformed, moving strip,
    two elements through the thickness (three-node fibres), its x0 end held (those fibres stay general), a
    nodal load on one fibre. Tolerances: round-off, 1e-12 of the largest velocity and work."""
    m = strip(8, 2)
    rng = np.random.default_rng(7)
    x0 = m.points + 2e-5 * rng.standard_normal(m.points.shape)
    v0 = 0.05 * rng.standard_normal(m.points.shape)
    bc = [L.Gravity(), L.Fixed("x0"), L.NodalForce("x1", (0.0, 30.0, -50.0))]
    sol = Solver(fibre_scaling_dt=3.0e-6, damping_alpha=200.0)
    out = {}
    for general in (False, True):
        st = State(m, MAT, bc, sol)
        par = st.fib_par.to_numpy()
        if general:
            par[:, 4] = 0.0
            st.fib_par.from_numpy(par)
        st.set_positions(x0)
        st.set_velocities(v0)
        r = -st.internal_forces() + st.node_mass[:, None] * np.array([0.0, 0.0, -9.81])
        st.advance(1)
        out[general] = st.velocities(), st.w_node.to_numpy(), par[:, 4] > 0, st.fib.to_numpy(), par
    (v, w, free, fib, par), (v_g, w_g, _, _, _) = out[False], out[True]
    assert 0 < free.sum() < len(free)          # both updates in the run
    assert np.abs(v - v_g).max() < 1e-12 * np.abs(v).max()
    # a free fibre's work sits in its first node's row: compare the fibres' sums
    w, w_g = (np.where(fib[:, :, None] >= 0, ww[fib], 0.0).sum(axis=1) for ww in (w, w_g))
    assert np.abs(w - w_g).max() < 1e-12 * np.abs(w).max()
    M = ms.mass_matrix(st.node_mass, fib, par[:, :3]).toarray()
    a = np.linalg.solve(M, r.ravel()).reshape(-1, 3)    # exact for the free fibres: M* is a block per fibre
    h = 0.5 * sol.damping_alpha * st.dt
    expect = ((1 - h) * (v0 - 0.5 * st.dt * a) + st.dt * a) / (1 + h)
    nodes = fib[free][fib[free] >= 0]
    assert np.abs(v[nodes] - expect[nodes]).max() < 1e-12 * np.abs(v).max()


def test_traced_free_fibres_take_the_general_update_and_sum_their_windows():
    """A traced node group of free nodes (State.set_trace) sends its fibres to the general update, which sums
    the groups' window means (the free one does not look): the tip of a falling cantilever, traced every step,
    whose one-step windows hold the previous row's positions and reactions, to round-off: 1e-12 of the largest
    position sum, and of E A for the forces (differences of terms of that size: the hourglass forces are
    stiffness times differences of coordinates; observed 4e-8 N in y, 3e-16 E A). A trace without groups gives
    the fibres back to the free update."""
    m = strip(8, 1)
    st = State(m, MAT, [L.Gravity(), L.Fixed("x0")], Solver(fibre_scaling_dt=3.0e-6))
    fib = st.fib.to_numpy()
    tip = np.isin(fib, m.node_sets["x1"]).any(axis=1)
    free = st.fib_par.to_numpy()[:, 4] > 0
    assert free[tip].all()
    st.set_trace(1, 30, nodes=[m.node_sets["x1"]])
    assert np.array_equal(st.fib_par.to_numpy()[:, 4] > 0, free & ~tip)
    st.advance(30)
    f = st.trace_fields(st.trace_rows())
    assert np.all(f["window_steps"] == 1)
    assert np.abs(f["reaction"][:, 0, 2]).min() > 1.0        # the tip's weight and more: a sum to miss
    for now, mean, scale in (("position_sum", "position_sum_mean", np.abs(f["position_sum"]).max()),
                             ("reaction", "reaction_mean", MAT.E * WID * THK)):
        assert np.abs(f[mean][1:] - f[now][:-1]).max() <= 1e-12 * scale, now
    st.set_trace(1, 30)
    assert np.array_equal(st.fib_par.to_numpy()[:, 4] > 0, free)


def test_unreachable_or_mode_moving_targets_are_refused_or_fitted():
    m = strip(8, 1)
    with pytest.raises(ValueError, match=r"fibre_scaling_dt=.*above what the in-plane mesh"):
        State(m, MAT, [L.Fixed("x0")], Solver(fibre_scaling_dt=1e-4))
    # fitted instead (the road runs' default): the step the model allows, modes within the tolerance
    st = State(m, MAT, [L.Fixed("x0")], Solver(fibre_scaling_dt=1e-4, fibre_scaling_fit=True))
    plan = st.ts.fibre
    assert plan["dt_unscaled"] < st.dt <= 0.97 * plan["dt_limit"] and st.dt <= plan["dt_stable"]
    assert plan["max_mode_change"] <= 0.01
    with pytest.raises(ValueError, match="choose one of mass_scaling_dt"):
        Solver(fibre_scaling_dt=1e-6, mass_scaling_dt=1e-6)
    with pytest.raises(ValueError, match="Solver.fibre_scaling_dt"):
        Solver(fibre_scaling_dt=-1.0)
