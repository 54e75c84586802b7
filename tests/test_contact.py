"""Contact and friction against the friction law, Coulomb mechanics, a patch test and the energy balance."""

import math
import warnings

import numpy as np
import pytest

from taichi_leaf.fe import contact, loads
from taichi_leaf.fe import mesh as meshmod
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.contact import ContactPair, Friction, friction_coefficient, friction_presets
from taichi_leaf.fe.solver import State, relax, run
from taichi_leaf.leafspring.stages import stand_motion

MAT = Material()
N = 100.0                      # normal load on the block, N


def block_on_plane(block_div=(3, 3, 1), plane_div=(6, 3, 1)):
    plane = meshmod.box_mesh(0.06, 0.03, 0.005, *plane_div, origin=(0, 0, -0.005))
    block = meshmod.box_mesh(0.02, 0.02, 0.005, *block_div, origin=(0.01, 0.005, 0.0))
    return meshmod.merge(plane=plane, block=block)


def contact_ratio(st):
    """|friction| / normal force summed over the slave nodes in contact."""
    r = st.contact_results()
    c = r["fn"] > 0
    return np.linalg.norm(r["ft"][c], axis=1).sum() / r["fn"][c].sum()


def test_friction_law_is_eq_2_for_both_orderings_of_mu_s_and_mu_k():
    for mu_s, mu_k in ((0.36, 0.31), (0.119, 0.120)):
        g = 20.0
        assert friction_coefficient(mu_s, mu_k, g, 0.0) == pytest.approx(mu_s)
        assert friction_coefficient(mu_s, mu_k, g, 0.7 / g) == pytest.approx(mu_k + (mu_s - mu_k) * math.exp(-0.7))
        assert friction_coefficient(mu_s, mu_k, g, 1e3) == pytest.approx(mu_k)
    presets = friction_presets()
    assert set(presets) == {"dry_clean", "graphite_grease", "rusty_dry"}
    assert presets["graphite_grease"].mu_s < presets["graphite_grease"].mu_k
    assert presets["rusty_dry"].sigma_mu_s == pytest.approx(0.0438)


@pytest.mark.parametrize("friction", [Friction(0.3, 0.15, gamma=20.0), Friction(0.119, 0.2, gamma=20.0)],
                         ids=["mu_s>mu_k", "mu_s<mu_k"])
def test_block_dragged_over_plane_gives_mu_of_v(friction):
    """A block pressed by N and dragged at speed v over a fixed plane: F_t / F_n = mu(v) within 1 %."""
    m = block_on_plane()
    t_load, t_drag = 0.002, 0.001
    for v in np.array([0.02, 0.5, 1.0, 2.0, 5.0]) / friction.gamma:       # 0 .. 5 / gamma
        drag = loads.Curve((0, t_load, t_load + t_drag, 1.0), (0, 0, 1, 1))
        bc = [loads.Fixed("plane"), loads.NodalForce("block.z1", (0, 0, -N), loads.Curve.smooth_ramp(t_load)),
              loads.Velocity("block", "x", drag, scale=v), loads.Fixed("block", "y")]
        st = State(m, MAT, bc, Solver(energy_every=100),
                   contact=[ContactPair("block.z0", "plane.z1", friction, damping_percent=20)])
        ratios, errors = [], []

        def sample(st, e):
            if st.time > t_load + t_drag + 5e-4:
                ratios.append(contact_ratio(st))
            errors.append(abs(e["balance_error_J"]))

        status, e = run(st, 0.005, progress=False, on_sample=sample)
        assert np.mean(ratios) == pytest.approx(friction.mu(v), rel=0.01)
        assert np.max(errors) < 0.01 * e["external_work_J"]         # energy balance with sliding
        assert e["friction_J"] > 0.9 * e["external_work_J"]         # the drag work goes into friction


def test_ramped_tangential_load_starts_slip_at_mu_s_times_n():
    m = block_on_plane()
    fr = Friction(0.3, 0.2, gamma=50.0)
    t_load, t_ramp = 0.002, 0.01
    push = loads.Curve((0, t_load, t_load + t_ramp), (0, 0, 0.5 * N))   # reaches 0.5 N > mu_s N
    bc = [loads.Fixed("plane"), loads.NodalForce("block.z1", (0, 0, -N), loads.Curve.smooth_ramp(t_load)),
          loads.NodalForce("block", (1.0, 0, 0), push), loads.Fixed("block", "y")]
    st = State(m, MAT, bc, Solver(energy_every=20),
               contact=[ContactPair("block.z0", "plane.z1", fr, damping_percent=20)])
    block = m.node_sets["block"]
    hist = []
    run(st, t_load + t_ramp, progress=False,
        on_sample=lambda st, e: hist.append((st.time, st.velocities()[block, 0].mean())))
    t, vx = np.array(hist).T
    slip = t[np.argmax(vx > 1e-3)]             # the block starts to move (1 mm/s) when the stick breaks
    f_slip = push(slip)
    print(f"\nslip at F = {f_slip:.2f} N, mu_s N = {fr.mu_s * N:.2f} N")
    assert f_slip == pytest.approx(fr.mu_s * N, rel=0.02)


@pytest.mark.parametrize("tan_theta", [0.3, 0.6])
def test_block_on_incline_sticks_or_slides_with_coulomb_acceleration(tan_theta):
    """Gravity tilted by theta: stick when tan(theta) < mu_s, else a = g (sin - mu_k cos)."""
    m = block_on_plane()
    fr = Friction(0.4, 0.3, gamma=1000.0)
    theta, g = math.atan(tan_theta), 9.81
    ramp = loads.Curve.smooth_ramp(0.002)
    bc = [loads.Fixed("plane"), loads.Gravity((g * math.sin(theta), 0, -g * math.cos(theta)), ramp),
          loads.NodalForce("block.z1", (0, 0, 0), None), loads.Fixed("block", "y")]
    st = State(m, MAT, bc, Solver(energy_every=100, mass_scaling_dt=None),
               contact=[ContactPair("block.z0", "plane.z1", fr, damping_percent=20)])
    block = m.node_sets["block"]
    hist = []
    run(st, 0.012, progress=False,
        on_sample=lambda st, e: hist.append((st.time, st.velocities()[block, 0].mean())))
    t, vx = np.array(hist).T
    late = t > 0.006
    if tan_theta < fr.mu_s:
        assert np.abs(vx[late]).max() < 1e-4                    # stuck (m/s)
    else:
        a = np.polyfit(t[late], vx[late], 1)[0]
        expect = g * (math.sin(theta) - fr.mu_k * math.cos(theta))
        print(f"\nincline tan {tan_theta}: a = {a:.4f} m/s^2, Coulomb {expect:.4f} m/s^2")
        assert a == pytest.approx(expect, rel=0.02)


def test_contact_patch_test_non_matching_meshes_uniform_pressure():
    """Two stacked blocks, 3x3 on 4x4 faces, uniform pressure on top: contact pressure uniform within 2 %.

    One pass (the coarse block's nodes on the fine block) with a soft penalty (SLSFAC 0.01): the slave
    forces are then consistent with a uniform traction. With SLSFAC 0.1 the error is ~9 %, and the
    symmetric two-pass form does not pass (node-to-segment's known limit, Taylor & Papadopoulos 1991).
    """
    lower = meshmod.box_mesh(0.02, 0.02, 0.006, 4, 4, 2, origin=(0, 0, -0.006))
    upper = meshmod.box_mesh(0.02, 0.02, 0.006, 3, 3, 2)
    m = meshmod.merge(lower=lower, upper=upper)
    p = 1e6
    top = m.face_sets["upper.z1"]
    pts = m.points[top]
    area = 0.5 * np.linalg.norm(np.cross(pts[:, 2] - pts[:, 0], pts[:, 3] - pts[:, 1]), axis=1)
    bc = [loads.Fixed("lower.z0", "z"), loads.Fixed("lower.x0", "x"), loads.Fixed("lower.y0", "y"),
          loads.Fixed("upper.x0", "x"), loads.Fixed("upper.y0", "y")]
    # consistent nodal loads of a uniform pressure: a quarter of each face to each of its nodes
    for k, face in enumerate(top):
        name = f"top_{k}"
        m.node_sets[name] = face
        bc.append(loads.NodalForce(name, (0, 0, -p * area[k]), loads.Curve.smooth_ramp(0.001)))
    pair = ContactPair("upper.z0", "lower.z1", penalty_scale=0.01, symmetric=False)
    st = State(m, MAT, bc, Solver(energy_every=200), contact=[pair])
    e = relax(st, tol=1e-10)
    assert e["residual_force_ratio"] < 1e-5
    pressure = st.contact_results()["pressure"][np.unique(m.face_sets["upper.z0"])]
    print(f"\npatch test pressure / applied: {pressure.min() / p:.4f} .. {pressure.max() / p:.4f}")
    assert len(pressure) == 16
    assert np.abs(pressure / p - 1).max() < 0.02


def test_elastic_impact_creates_no_energy():
    """A frictionless elastic block dropped on a plane bounces off: total energy kept within 1 %."""
    m = block_on_plane()
    m.points[m.node_sets["block"], 2] += 1e-5
    for symmetric in (True, False):
        st = State(m, MAT, [loads.Fixed("plane.z0")], Solver(energy_every=100),
                   contact=[ContactPair("block.z0", "plane.z1", symmetric=symmetric)])
        v = np.zeros((m.n_nodes, 3))
        v[m.node_sets["block"]] = (0.5, 0, -1.0)
        st.set_velocities(v)
        e0 = st.energies()
        status, e = run(st, 0.002, progress=False)
        assert e["contact_J"] == 0.0                        # it has bounced off
        assert abs(e["balance_error_J"]) < 0.01 * e0["kinetic_J"]
        assert e["balance_error_J"] < 1e-3 * e0["kinetic_J"]   # above all: none created


def test_bad_contact_input_is_named():
    m = block_on_plane()
    with pytest.raises(ValueError, match="Friction.mu_s"):
        Friction(mu_s=-0.1)
    with pytest.raises(ValueError, match="Friction.gamma"):
        Friction(mu_s=0.1, gamma=-1)
    with pytest.raises(ValueError, match="contact pair 0 .*unknown face set 'block.top'.*block.z0"):
        State(m, MAT, contact=[ContactPair("block.top", "plane.z1")])
    m.points[m.node_sets["block"], 2] -= 2e-4                   # the block starts 0.2 mm inside the plane
    st = State(m, MAT, [loads.Fixed("plane")], contact=[ContactPair("block.z0", "plane.z1")])
    with pytest.warns(UserWarning, match=r"start inside their master surface.*node \d+ at .* deep"):
        st.energies()
    st = State(m, MAT, [loads.Fixed("plane")], contact=[ContactPair("block.z0", "plane.z1", symmetric=False)],
               resolve_penetration=True)
    with pytest.warns(UserWarning, match="moved onto the surface"):
        st.energies()
    assert st.sl_gap.to_numpy()[st.contact_results()["fn"] >= 0].min() > -1e-12


def two_leaves(length, nx, stacked=True):
    """Identical straight leaves (t = 10 mm, b = 20 mm) stacked, bottom one on a pin and a roller at its
    ends, the top one loaded at the centre of its top face."""
    t, b = 0.01, 0.02
    parts = dict(top=meshmod.box_mesh(length, b, t, nx, 1, 2))
    if stacked:
        parts["bot"] = meshmod.box_mesh(length, b, t, nx, 1, 2, origin=(0, 0, -t))
    m = meshmod.merge(**parts)
    p = m.points
    low = m.node_sets["bot" if stacked else "top"]
    bottom = low[np.isclose(p[low, 2], p[low, 2].min())]
    up = m.node_sets["top"]
    top = up[np.isclose(p[up, 2], p[up, 2].max())]
    m.node_sets.update(pin=bottom[np.isclose(p[bottom, 0], 0)], roller=bottom[np.isclose(p[bottom, 0], length)],
                       load=top[np.isclose(p[top, 0], length / 2)])
    bc = [loads.Fixed("pin", "xz"), loads.Fixed("roller", "z"), loads.Fixed("top", "y")]
    if stacked:
        bc.append(loads.Fixed("bot", "y"))
    return m, bc


def three_point_stiffness(mu=None, P=100.0, t_ramp=0.05):
    m, bc = two_leaves(0.4, 40, stacked=mu is not None)    # L/t = 40
    bc.append(loads.NodalForce("load", (0, 0, -P), loads.Curve.smooth_ramp(t_ramp)))
    contact = [] if mu is None else [ContactPair("bot.z1", "top.z0", Friction(mu_s=mu), symmetric=False)]
    st = State(m, MAT, bc, Solver(energy_every=500), contact=contact)
    e = relax(st, tol=1e-9)
    return P / -st.displacements()[m.node_sets["load"], 2].mean(), e["friction_J"] / e["external_work_J"]


@pytest.fixture(scope="module")
def single_leaf_stiffness():
    return three_point_stiffness()[0]


def test_two_frictionless_leaves_are_twice_as_stiff(single_leaf_stiffness):
    ratio = three_point_stiffness(0.0)[0] / single_leaf_stiffness
    print(f"\nfrictionless stack / single leaf: {ratio:.4f} (theory 2)")
    assert ratio == pytest.approx(2.0, rel=0.03)


def test_leaves_locked_at_their_ends_follow_two_layer_beam_theory(single_leaf_stiffness):
    """No slip where the leaves press (ends, centre), free sliding elsewhere: 4.57 x one leaf.

    The ends need a friction force ~15 x their normal force on average; node by node the demand is
    higher next to the end, and mu = 20 lets those nodes slip early in the loading (2.9 x here), so the
    lock is made with mu = 1000. The stuck state depends on the loading path: a node that leaves contact
    and touches again sticks where it lands, so the ringing of a fast ramp locks in a different state
    (0.05 s: 4.24..4.40, changing with round-off of the transient); over 0.2 s the loading is quasi-static
    (4.75; 0.5 s: 4.79, a little above theory: some nodes between ends and centre stay stuck).
    """
    k, slip_share = three_point_stiffness(20.0)
    print(f"\nmu = 20: stack / single leaf {k / single_leaf_stiffness:.3f}, friction energy "
          f"{slip_share:.2%} of the work: the ends slipped")
    assert slip_share > 0.01
    k, slip_share = three_point_stiffness(1000.0, t_ramp=0.2)
    ratio = k / single_leaf_stiffness
    print(f"locked ends stack / single leaf: {ratio:.4f} (theory 4.57, bonded 8), friction energy "
          f"{slip_share:.2e} of the work")
    assert slip_share < 1e-5                      # no slip: the ends are locked
    assert ratio == pytest.approx(4.57, rel=0.05)


def test_hysteresis_loop_area_grows_with_mu_and_equals_friction_energy():
    """Displacement cycles of the centre: loop area ~0 without friction, grows with mu, = friction energy.

    The loop area is the clamp's work over the cycle integrated every step (external_work_J): the
    trapezoid of the sampled record aliases the force's kHz ringing (printed only). The motion
    (stages.stand_motion) keeps the velocity continuous where the ramp meets the sine: a kink there rang
    the frictionless leaves at 3.5 and 11 kHz, undamped, and the cycle did not close (sampled area 23 %
    of the mu = 0.1 loop, exact work off by 0.6 %, set by that ringing's phase at the cycle's ends).
    """
    m, bc = two_leaves(0.2, 20)
    T, amp, offset = 0.02, 0.2e-3, 0.4e-3                 # cycle period 12 x the first bending period
    motion, t_ramp = stand_motion(amp, 1 / T, 2, offset)
    bc.append(loads.Displacement("load", "z", motion, scale=-1.0))
    loops, unclosed = {}, {}
    for mu in (0.0, 0.1, 0.3):
        st = State(m, MAT, bc, Solver(energy_every=50), contact=[ContactPair("bot.z1", "top.z0", Friction(mu))])
        h = []
        run(st, t_ramp + 2 * T, progress=False, on_sample=lambda st, e: h.append(
            (-st.displacements()[m.node_sets["load"], 2].mean(), -st.reaction("load")[2], e["external_work_J"],
             e["friction_J"], e["kinetic_J"] + e["internal_J"] + e["hourglass_J"] + e["contact_J"], st.time)))
        h = np.array(h)
        last = h[h[:, 5] >= t_ramp + T - 1e-12]               # the second, steady cycle
        loops[mu], friction, unclosed[mu] = last[-1, 2:5] - last[0, 2:5]
        print(f"\nmu {mu}: loop area {loops[mu]:.4e} J (sampled record {np.trapezoid(last[:, 1], last[:, 0]):.4e}), "
              f"friction energy of the cycle {friction:.4e} J, kinetic + stored energy change {unclosed[mu]:.2e} J")
        if mu > 0:
            assert loops[mu] == pytest.approx(friction, rel=0.02)
    assert max(map(abs, unclosed.values())) < 0.005 * loops[0.1]       # every cycle closes: no ringing left
    assert abs(loops[0.0]) < 0.01 * loops[0.1] < loops[0.1] < loops[0.3]


def _closest_on_quads(points, quads, xs, iters=8, signed=False):
    """Brute force: distance from each point xs to each bilinear quad (clamped Gauss-Newton), (n, m); with
    ``signed`` how far each point is from touching the nearest quad, (n,): its gap (> 0 on the side the
    normal points to) or, beside the quad beyond the penalty's rim fade, the sideways distance to the fade."""
    P = points[quads]                                            # (m, 4, 3)
    xi = np.zeros((len(xs), len(quads)))
    eta = np.zeros_like(xi)
    for _ in range(iters):
        N = 0.25 * np.stack([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta), (1 - xi) * (1 + eta)], -1)
        dxi = 0.25 * np.stack([-(1 - eta), 1 - eta, 1 + eta, -(1 + eta)], -1)
        deta = 0.25 * np.stack([-(1 - xi), -(1 + xi), 1 + xi, 1 - xi], -1)
        p = np.einsum("nma,mai->nmi", N, P)
        t1 = np.einsum("nma,mai->nmi", dxi, P)
        t2 = np.einsum("nma,mai->nmi", deta, P)
        r = xs[:, None] - p
        a11, a12, a22 = (t1 * t1).sum(-1), (t1 * t2).sum(-1), (t2 * t2).sum(-1)
        b1, b2 = (t1 * r).sum(-1), (t2 * r).sum(-1)
        det = a11 * a22 - a12 ** 2
        xi = np.clip(xi + (a22 * b1 - a12 * b2) / det, -1, 1)
        eta = np.clip(eta + (a11 * b2 - a12 * b1) / det, -1, 1)
    N = 0.25 * np.stack([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta), (1 - xi) * (1 + eta)], -1)
    d = xs[:, None] - np.einsum("nma,mai->nmi", N, P)
    if not signed:
        return np.linalg.norm(d, axis=-1)
    nearest = np.argmin(np.linalg.norm(d, axis=-1), axis=1)
    rows = np.arange(len(xs))
    xi, eta, d = xi[rows, nearest], eta[rows, nearest], d[rows, nearest]
    P = P[nearest]
    t1 = np.einsum("na,nai->ni", 0.25 * np.stack([-(1 - eta), 1 - eta, 1 + eta, -(1 + eta)], -1), P)
    t2 = np.einsum("na,nai->ni", 0.25 * np.stack([-(1 - xi), -(1 + xi), 1 + xi, 1 - xi], -1), P)
    n = np.cross(t1, t2)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    g = (d * n).sum(-1)
    # beside the surface beyond the rim fade (contact_frame) no force acts: as open as a positive gap
    o = np.linalg.norm(d - g[:, None] * n, axis=-1)
    size = np.linalg.norm(t1, axis=-1) + np.linalg.norm(t2, axis=-1)
    return np.maximum(g, o - contact.RIM_FADE * size)


def test_grid_search_finds_the_nearest_segment_like_brute_force():
    """General surface-to-surface search on a wavy, tilted, non-matching pair of surfaces."""
    lower = meshmod.box_mesh(0.08, 0.06, 0.004, 8, 6, 1, origin=(0, 0, -0.004))
    upper = meshmod.box_mesh(0.05, 0.04, 0.004, 7, 5, 1, origin=(0.013, 0.011, 0.0))
    for part in (lower, upper):                                   # a gentle wave keeps both surfaces close
        part.points[:, 2] += 0.002 * np.sin(part.points[:, 0] * 60) * np.cos(part.points[:, 1] * 40)
    m = meshmod.merge(lower=lower, upper=upper)
    m.points[m.node_sets["upper"], 2] += 1e-4
    st = State(m, MAT, [loads.Fixed("lower")], contact=[ContactPair("upper.z0", "lower.z1")])
    st.energies()                                                 # runs the first search
    cd = st.contact_data
    seg = st.sl_seg.to_numpy()
    pts = st.positions()
    assert (seg >= 0).sum() > 0.8 * len(seg)
    for target in (0, 1):                                         # both passes
        k = np.where((cd["sl_target"] == target) & (seg >= 0))[0]
        own = np.where(cd["seg_set"] == target)[0]
        d = _closest_on_quads(pts, cd["seg_nodes"][own], pts[cd["sl_node"][k]])
        found = _closest_on_quads(pts, cd["seg_nodes"][seg[k]], pts[cd["sl_node"][k]])[np.arange(len(k)), np.arange(len(k))]
        assert np.allclose(found, d.min(axis=1), rtol=1e-9, atol=1e-12)
        none = np.where((cd["sl_target"] == target) & (seg < 0))[0]   # nothing within the search radius
        if len(none):
            far = _closest_on_quads(pts, cd["seg_nodes"][own], pts[cd["sl_node"][none]])
            assert far.min() >= cd["grid_cell"] * (1 - 1e-12)   # the search radius is one grid cell


@pytest.mark.parametrize("skip_speed", [math.inf, 5.0, 0.02])
def test_warm_started_projection_follows_the_closest_point_while_sliding(skip_speed):
    """Between searches every step projects a slave on its segment by one Gauss-Newton iteration from the
    last step's point (contact_frame): a node moves ~1e-4 of a segment per step, where the iteration
    converges quadratically (with no iteration this test fails). The upper wavy surface slides rigidly at 5 m/s (3.6e-4 of a 10 mm segment per
    step) over the fixed lower one for 1,500 steps with a search every 50: the gaps then equal the converged
    closest-point distances (numpy, 8 iterations from the centre) to round-off (1e-12 m against gaps of
    1e-4 m: the in-plane error of the point, ~1e-7 of a segment, enters the distance only squared).

    contact_skip_speed: inf projects every node every step. 5 m/s (the default; the waves close at up to
    ~0.6 m/s) skips open nodes (open_state): every skipped node is open against the numpy closest point
    of the whole master surface, and the nodes projected after a skip (three iterations from a warm start
    up to 50 steps old) are exact as well. 0.02 m/s, below the closing speed, must be caught skipping
    nodes that have pressed into the surface: the check can fail; and advance must warn about them (the
    alarm where a skip ends, at the node's next projection or the search), where the faster bounds never
    warn."""
    lower = meshmod.box_mesh(0.08, 0.06, 0.004, 8, 6, 1, origin=(0, 0, -0.004))
    upper = meshmod.box_mesh(0.05, 0.04, 0.004, 7, 5, 1, origin=(0.013, 0.011, 0.0))
    for part in (lower, upper):
        part.points[:, 2] += 0.002 * np.sin(part.points[:, 0] * 60) * np.cos(part.points[:, 1] * 40)
    m = meshmod.merge(lower=lower, upper=upper)
    slide = loads.Curve((0.0, 1.0), (1.0, 1.0))
    st = State(m, MAT, [loads.Fixed("lower"), loads.Velocity("upper", "x", slide, scale=5.0),
                        loads.Fixed("upper", "yz")], Solver(contact_search_every=50, contact_skip_speed=skip_speed),
               contact=[ContactPair("upper.z0", "lower.z1")])
    cd = st.contact_data
    closest_gap, skips, alarms = np.inf, 0, 0
    for _ in range(50):                  # 30 steps at a time: every phase of the search interval
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            st.advance(30)
        alarms += sum("Solver.contact_skip_speed" in str(w.message) for w in caught)
        seg, state, pts = st.sl_seg.to_numpy(), st.sl_state.to_numpy(), st.positions()
        skipped = np.where((seg >= 0) & (state < 0))[0]
        skips += len(skipped)
        for t in np.unique(cd["sl_target"][skipped]):      # per pass: against its master surface
            on = skipped[cd["sl_target"][skipped] == t]
            closest_gap = min(closest_gap, _closest_on_quads(pts, cd["seg_nodes"][cd["seg_set"] == t],
                                                             pts[cd["sl_node"][on]], signed=True).min())
    print(f'skip_speed {skip_speed}: closest gap of a skipped node {closest_gap:.3g} m, skipped share {skips / (50 * len(seg)):.2f}')
    if skip_speed == math.inf:
        assert skips == 0
    elif skip_speed > 0.6:
        assert skips > 0.3 * 50 * len(seg) and closest_gap > 0.0           # many skipped, each open for sure
    else:
        assert closest_gap < -1e-6                                          # pressed in, unseen by the step
        assert alarms > 0                                                   # but seen where the skip ends
        return
    assert alarms == 0
    st.energies()                        # evaluates the contacts at this state from the stored points
    seg, gap, state, pts = st.sl_seg.to_numpy(), st.sl_gap.to_numpy(), st.sl_state.to_numpy(), st.positions()
    # projected this step and inside its segment (beyond a rim the gap is the normal part of the distance
    # only, and the rim fade w = (1 - (o / delta)^2)^2 falls by ~1e-2 there; inside, w = 1)
    k = np.where((seg >= 0) & (state >= 0) & (st.sl_w.to_numpy() > 1.0 - 1e-6))[0]
    assert len(k) > (0.3 if skip_speed == math.inf else 0.1) * len(seg)
    exact = _closest_on_quads(pts, cd["seg_nodes"][seg[k]], pts[cd["sl_node"][k]])[np.arange(len(k)), np.arange(len(k))]
    assert np.abs(gap[k]).max() > 1e-5                                      # the surfaces part and press
    assert np.allclose(np.abs(gap[k]), exact, rtol=1e-9, atol=1e-12)
