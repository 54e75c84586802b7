"""Surface-to-surface penalty contact with Coulomb friction (stick phase + return mapping).

* Search: the master segments are bucket-sorted by centroid into a uniform grid whose cell is at least
  a segment's diagonal plus the search margin, so a slave node finds every candidate in its own and the
  26 neighbouring cells: cost linear in the number of faces. Re-done every ``search_every`` steps; in
  between each slave node re-projects onto the segment it found (leaves slide far less than a segment).
* Normal: node-to-segment penalty, both passes for a symmetric pair. LS-DYNA's segment stiffness
  k = f K A^2 / V (SOFT = 0) is used per unit area, eps = f K A / V, times the slave node's tributary area:
  the same as LS-DYNA in the interior of a regular mesh, consistent at edges and across non-matching
  meshes (the contact patch test needs it). Optional viscous damping in % of critical.
* Friction: an elastic tangential spring (stiffness = the normal one) with return mapping onto the
  Coulomb cone, mu from the paper's eq. (2); mu_s < mu_k works as well as mu_s >= mu_k.
* Energy: stored (normal + tangential spring) energy is recoverable; friction and contact damping
  dissipation are accumulated per slave node; both enter the energy balance.
"""

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import taichi as ti

from .mesh import HEX_FACES

TABLE2 = Path(__file__).parents[1] / "data" / "paper_table2_friction.csv"


def friction_coefficient(mu_s, mu_k, gamma, v_rel):
    """mu = mu_k + (mu_s - mu_k) exp(-gamma v_rel): paper eq. (2) (LS-DYNA FS, FD, DC)."""
    return mu_k + (mu_s - mu_k) * np.exp(-gamma * np.abs(v_rel))


@dataclass(frozen=True)
class Friction:
    """Friction law of eq. (2): static mu_s, kinetic mu_k, decay gamma (s/m); sigmas kept for studies."""

    mu_s: float = 0.0
    mu_k: float = None
    gamma: float = 0.0
    sigma_mu_s: float = 0.0
    sigma_mu_k: float = 0.0
    name: str = "custom"

    def __post_init__(self):
        if self.mu_k is None:
            object.__setattr__(self, "mu_k", self.mu_s)
        for key in ("mu_s", "mu_k", "gamma"):
            val = getattr(self, key)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"Friction.{key}={val!r}: must be a finite number >= 0")

    def mu(self, v_rel):
        return friction_coefficient(self.mu_s, self.mu_k, self.gamma, v_rel)


# The paper gives no decay coefficient; its stand measured no speed effect between 0.05 and 0.35 mm/s.
# gamma = 20 s/m puts the half-way point (gamma v = 0.7) at 35 mm/s, a typical leaf sliding speed on the
# road, so the static value acts at reversals and the kinetic one while the leaves slide.
DEFAULT_GAMMA = 20.0
RIM_FADE = 0.1   # fade length of the penalty beyond a master surface's edge, in segment sizes


def friction_presets():
    """The paper's Table 2 surface conditions: name -> Friction (with standard deviations)."""
    out = {}
    with open(TABLE2, newline="") as fh:
        for row in csv.DictReader(fh):
            out[row["surface_condition"]] = Friction(
                mu_s=float(row["mu_static"]), mu_k=float(row["mu_kinetic"]), gamma=DEFAULT_GAMMA,
                sigma_mu_s=float(row["sigma_mu_static"]), sigma_mu_k=float(row["sigma_mu_kinetic"]),
                name=row["surface_condition"])
    return out


def friction_preset(name, gamma=None):
    presets = friction_presets()
    if name not in presets:
        raise ValueError(f"unknown friction preset {name!r}; choose one of {', '.join(presets)}")
    f = presets[name]
    if gamma is not None:
        f = Friction(f.mu_s, f.mu_k, gamma, f.sigma_mu_s, f.sigma_mu_k, f.name)
    return f


@dataclass(frozen=True)
class ContactPair:
    """Contact between face sets ``a`` and ``b`` (both passes unless symmetric=False: a's nodes on b).

    penalty_scale: LS-DYNA SLSFAC (0.1); damping_percent: viscous damping in % of critical (VDC).
    """

    a: str
    b: str
    friction: Friction = field(default_factory=Friction)
    penalty_scale: float = 0.1
    damping_percent: float = 0.0
    symmetric: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.penalty_scale) and self.penalty_scale > 0):
            raise ValueError(f"ContactPair.penalty_scale={self.penalty_scale!r}: must be > 0")
        if not (math.isfinite(self.damping_percent) and 0 <= self.damping_percent <= 100):
            raise ValueError(f"ContactPair.damping_percent={self.damping_percent!r}: must lie in [0, 100]")


def _face_owner(hexes, faces, set_name):
    """Element owning each quad of ``faces`` (matched on the sorted node ids)."""
    owner = {}
    for e, h in enumerate(hexes):
        for f in HEX_FACES:
            owner[tuple(sorted(h[f]))] = e
    out = np.empty(len(faces), np.int32)
    for k, q in enumerate(faces):
        key = tuple(sorted(q))
        if key not in owner:
            raise ValueError(f"face set {set_name!r}: face {k} {list(q)} is not a face of any element")
        out[k] = owner[key]
    return out


def _quad_areas(points, faces):
    p = points[faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1]), axis=1)


def _tributary_area(points, faces):
    """Per node of the mesh: a quarter of the area of each face of ``faces`` it belongs to."""
    area = np.zeros(len(points))
    np.add.at(area, faces.ravel(), np.repeat(_quad_areas(points, faces) / 4, 4))
    return area


def compile_contact(mesh, pairs, material, vol):
    """Arrays for the kernels from ContactPair objects; errors name the pair and the face set."""
    points = np.asarray(mesh.points, float)
    node_area = np.zeros(len(points))   # tributary area on the contact surfaces, for the pressure
    seen = set()
    seg_nodes, seg_set, seg_eps, sl_node, sl_target, sl_pair, sl_area, sl_pass = [], [], [], [], [], [], [], []
    params, diag = [], 0.0
    n_sets = 0
    for p, pair in enumerate(pairs):
        try:
            fa, fb = np.asarray(mesh.face_set(pair.a)), np.asarray(mesh.face_set(pair.b))
        except KeyError as err:
            raise ValueError(f"contact pair {p} ({pair.a!r} / {pair.b!r}): {err.args[0]}") from None
        for name, faces in ((pair.a, fa), (pair.b, fb)):
            if name not in seen:
                seen.add(name)
                node_area += _tributary_area(points, faces)
        fr = pair.friction
        # (mu_s, mu_k, gamma, damping fraction, 1 / (closing bound per step)): the State sets the last, from
        # which an open node's projections are skipped (open_state)
        params.append((fr.mu_s, fr.mu_k, fr.gamma, pair.damping_percent / 100.0, 0.0))
        passes = [(fa, fb, pair.b), (fb, fa, pair.a)] if pair.symmetric else [(fa, fb, pair.b)]
        for pass_id, (slave_faces, master_faces, master_name) in enumerate(passes):
            owner = _face_owner(mesh.hexes, master_faces, master_name)
            area = _quad_areas(points, master_faces)
            seg_nodes.append(master_faces)
            seg_set.append(np.full(len(master_faces), n_sets, np.int32))
            seg_eps.append(pair.penalty_scale * material.bulk * area / vol[owner])
            pm = points[master_faces]
            diag = max(diag, np.linalg.norm(pm[:, 2] - pm[:, 0], axis=1).max(),
                       np.linalg.norm(pm[:, 3] - pm[:, 1], axis=1).max())
            nodes = np.unique(slave_faces)
            trib = _tributary_area(points, slave_faces)
            sl_node.append(nodes)
            sl_target.append(np.full(len(nodes), n_sets, np.int32))
            sl_pair.append(np.full(len(nodes), p, np.int32))
            sl_area.append(trib[nodes])
            sl_pass.append(np.full(len(nodes), pass_id, np.int32))
            n_sets += 1
    if not pairs:
        return None
    seg_nodes = np.concatenate(seg_nodes).astype(np.int32)
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell = 1.5 * diag
    margin = 0.5 * (hi - lo) + 2 * cell     # room for the model to move before positions clamp
    origin = lo - margin
    dims = np.maximum(1, np.ceil((hi - lo + 2 * margin) / cell)).astype(int)
    return dict(seg_nodes=seg_nodes, seg_set=np.concatenate(seg_set), seg_eps=np.concatenate(seg_eps),
                sl_node=np.concatenate(sl_node).astype(np.int32), sl_target=np.concatenate(sl_target),
                sl_pair=np.concatenate(sl_pair), sl_area=np.concatenate(sl_area), sl_pass=np.concatenate(sl_pass),
                pair_par=np.array(params, float), node_area=node_area, grid_origin=origin, grid_cell=cell,
                grid_dims=dims)


def empty_contact():
    """Placeholder arrays (one inactive entry) so models without contact share the kernels."""
    return dict(seg_nodes=np.zeros((1, 4), np.int32), seg_set=np.full(1, -1, np.int32), seg_eps=np.zeros(1),
                sl_node=np.zeros(1, np.int32), sl_target=np.full(1, -2, np.int32), sl_pair=np.zeros(1, np.int32),
                sl_area=np.zeros(1), sl_pass=np.zeros(1, np.int32), pair_par=np.zeros((1, 5)), node_area=None,
                grid_origin=np.zeros(3), grid_cell=1.0, grid_dims=np.ones(3, int))


# -------------------------------------------------------------------- Taichi

@ti.func
def quad_point(st: ti.template(), s, xi, eta):
    """Position, tangents and shape values of segment s at (xi, eta)."""
    N = ti.Vector([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta), (1 - xi) * (1 + eta)]) * 0.25
    dxi = ti.Vector([-(1 - eta), (1 - eta), (1 + eta), -(1 + eta)]) * 0.25
    deta = ti.Vector([-(1 - xi), -(1 + xi), (1 + xi), (1 - xi)]) * 0.25
    p = ti.Vector.zero(ti.f64, 3)
    t1 = ti.Vector.zero(ti.f64, 3)
    t2 = ti.Vector.zero(ti.f64, 3)
    for a in ti.static(range(4)):
        xa = st.x[st.seg_nodes[s][a]]
        p += N[a] * xa
        t1 += dxi[a] * xa
        t2 += deta[a] * xa
    return p, t1, t2, N


@ti.func
def project(st: ti.template(), s, xs, xi, eta, iterations):
    """Closest point of bilinear segment s to xs: Gauss-Newton in (xi, eta) from the given start, clamped
    to the segment. Returns (xi, eta, position, tangents, shape values) of the point found."""
    for _ in range(iterations):
        p, t1, t2, N = quad_point(st, s, xi, eta)
        r = xs - p
        a11, a12, a22 = t1.dot(t1), t1.dot(t2), t2.dot(t2)
        b1, b2 = t1.dot(r), t2.dot(r)
        det = a11 * a22 - a12 * a12
        if det > 0:
            xi = ti.min(1.0, ti.max(-1.0, xi + (a22 * b1 - a12 * b2) / det))
            eta = ti.min(1.0, ti.max(-1.0, eta + (a11 * b2 - a12 * b1) / det))
    p, t1, t2, N = quad_point(st, s, xi, eta)
    return xi, eta, p, t1, t2, N


@ti.func
def cell_of(st: ti.template(), p):
    c = ti.cast(ti.floor((p - st.grid_origin) / st.grid_cell), ti.i32)
    return ti.max(0, ti.min(c, st.grid_dims - 1))


@ti.func
def cell_id(st: ti.template(), c):
    return (c[2] * st.grid_dims[1] + c[1]) * st.grid_dims[0] + c[0]


@ti.func
def segment_centroid(st: ti.template(), s):
    c = ti.Vector.zero(ti.f64, 3)
    for a in ti.static(range(4)):
        c += 0.25 * st.x[st.seg_nodes[s][a]]
    return c


@ti.func
def beyond_ball(st: ti.template(), s, xs, d):
    """True if every point of segment s is farther than d from xs: the segment lies in the ball about its
    centroid c through its farthest node (a point of it is a convex combination of its nodes), so no point
    is nearer than |xs - c| - r. The search then skips its projection (0.6x the search's time), which
    could not have won (a margin of 1e-9 keeps round-off from deciding)."""
    c = segment_centroid(st, s)
    r2 = 0.0
    for a in ti.static(range(4)):
        r2 = ti.max(r2, (st.x[st.seg_nodes[s][a]] - c).norm_sqr())
    return (xs - c).norm() - ti.sqrt(r2) > d * (1.0 + 1e-9)


@ti.func
def nearer_segment(st: ti.template(), s, xs, best, best_d, best_xi, best_eta):
    """(segment, distance, xi, eta) of the search's best so far, or of segment s where its closest point to
    xs is nearer (projected from its centre; not at all where beyond_ball rules it out)."""
    if not beyond_ball(st, s, xs, best_d):
        xi, eta, p, t1, t2, N = project(st, s, xs, 0.0, 0.0, 4)
        d = (xs - p).norm()
        if d < best_d:
            best, best_d, best_xi, best_eta = s, d, xi, eta
    return best, best_d, best_xi, best_eta


@ti.func
def search_slave(st: ti.template(), k):
    """Nearest segment of slave k's target set within the search radius (or -1), by the grid."""
    xs = st.x[st.sl_node[k]]
    c0 = cell_of(st, xs)
    best, best_d, best_xi, best_eta = -1, st.grid_cell, 0.0, 0.0   # search radius: one grid cell
    cur = st.sl_seg[k]
    if cur >= 0:     # the segment of the last search first: its distance lets beyond_ball pass over the rest
        # (~0.6x the search's time; of segments at the same distance, a node on a shared edge keeps its own)
        best, best_d, best_xi, best_eta = nearer_segment(st, cur, xs, best, best_d, best_xi, best_eta)
    for nb in range(27):   # a run-time loop: unrolling it would make the kernel very slow to compile
        c = c0 + ti.Vector([nb % 3 - 1, (nb // 3) % 3 - 1, nb // 9 - 1])
        if (c >= 0).all() and (c < st.grid_dims).all():
            cid = cell_id(st, c)
            for j in range(st.grid_start[cid], st.grid_start[cid + 1]):
                s = st.grid_segs[j]
                if st.seg_set[s] == st.sl_target[k] and s != cur:
                    best, best_d, best_xi, best_eta = nearer_segment(st, s, xs, best, best_d, best_xi, best_eta)
    # the stick force is kept when the node passes to a neighbouring segment (it is reset only when the
    # contact opens): nodes on shared edges switch segments between searches
    st.sl_seg[k] = best
    st.sl_xi[k] = ti.Vector([best_xi, best_eta])
    # a node open by more than it can close in the next steps skips their projections (open_state)
    skipping = st.sl_state[k] < -1
    st.sl_state[k] = 0
    if best >= 0:
        p, t1, t2, N = quad_point(st, best, best_xi, best_eta)
        g = (xs - p).dot(t1.cross(t2).normalized())
        if skipping and g < 0.0 and ti.abs(best_xi) < 1.0 and ti.abs(best_eta) < 1.0:
            ti.atomic_add(st.alarms[1], 1)    # pressed in during a skip the search ends (contact_force)
        st.sl_state[k] = open_state(g, st.pair_par[st.sl_pair[k]][4])
        if st.sl_state[k] < 0:
            st.sl_gap[k] = g
            st.sl_fn[k] = 0.0
            st.sl_ft[k] = ti.Vector.zero(ti.f64, 3)


@ti.func
def open_state(d, steps_per_m):
    """sl_state of a node open by d: -n for the n >= 2 steps after this one in which it stays open (it closes
    by at most Solver.contact_skip_speed x dt = 1 / steps_per_m a step, so n < d steps_per_m, one step of
    margin), else 0.

    A node in sl_state -n is left alone n - 1 steps (open for sure: no force, no projection); at -1 it is
    projected again, with three Gauss-Newton iterations (its warm start is n steps old)."""
    n = ti.cast(ti.min(d * steps_per_m, 1.0e9), ti.i32) - 1
    return ti.select(n >= 2, -n, 0)


@ti.func
def contact_frame(st: ti.template(), k, commit, stale):
    """Projection of slave k on its segment (one Gauss-Newton iteration from the last step's point, three
    if ``stale``: from a point several steps old): (gap, normal, shape values, ...); gap > 0 when apart.

    Beyond the master surface's edge the closest point sits on the rim, off by ``o`` sideways; there the
    penalty fades smoothly, w = (1 - (o / delta)^2)^2 (delta = RIM_FADE x the segment size), and the
    potential 1/2 w k g^2 adds the sideways force -1/2 k g^2 dw/do. Without the fade a node crossing the
    rim while pressed would drop (or gain) its contact energy at once; with a kink in w nodes sitting on
    the rim chatter. Returns (gap, normal, shape values, w, -dw/do times the sideways unit vector, the
    distance the node must close before it can touch: max(normal gap, o - delta)); beyond the fade the gap
    is +inf.
    """
    s = st.sl_seg[k]
    xs = st.x[st.sl_node[k]]
    # warm start from the last step's point on the same segment: nodes move ~1e-4 of a segment per step,
    # where Gauss-Newton converges quadratically, so one iteration is enough (a second cost 30 % of the
    # contact force; the search does 4 iterations from the centre)
    xi0 = st.sl_xi[k]
    if stale:
        xi1, eta1, _p, _t1, _t2, _N = project(st, s, xs, xi0[0], xi0[1], 2)
        xi0 = ti.Vector([xi1, eta1])
    xi, eta, p, t1, t2, N = project(st, s, xs, xi0[0], xi0[1], 1)
    if commit:      # an evaluation at the current state leaves the warm start of the next step alone
        st.sl_xi[k] = ti.Vector([xi, eta])
    n = t1.cross(t2).normalized()
    g = (xs - p).dot(n)
    w, apart = 1.0, g
    dw = ti.Vector.zero(ti.f64, 3)   # -dw/do along the sideways direction
    # inside the segment the closest point is the foot of the normal: w = 1 (the sideways offset o there is
    # the iteration's residual, up to ~1e-8 m: 1 - w ~ 1e-12); the fade's square roots and divisions only
    # where the point was clamped to the rim (0.83x the contact forces' time)
    if ti.abs(xi) >= 1.0 or ti.abs(eta) >= 1.0:
        side = (xs - p) - g * n
        o = side.norm()
        delta = RIM_FADE * (t1.norm() + t2.norm())
        r = ti.min(o / delta, 1.0)
        w = (1.0 - r * r) ** 2
        if o > 0.0:
            dw = (4.0 * r * (1.0 - r * r) / delta) * side / o
        apart = ti.max(g, o - delta)
        if r >= 1.0:
            g = 1.0e30
    st.sl_gap[k] = g
    st.sl_n[k] = n
    st.sl_w[k] = w
    return g, n, N, w, dw, apart


@ti.func
def contact_gap(st: ti.template(), k):
    st.sl_gap[k] = 1.0e30
    if st.sl_seg[k] >= 0:
        contact_frame(st, k, 1, 0)


@ti.func
def contact_force(st: ti.template(), k, dt, commit):
    """Penalty + friction force of slave k on its segment, added to st.f (atomics: nodes are shared).

    commit = 1 in the step loop (the stick force, friction and damping work advance); 0 for an
    evaluation at the current state (start, energy sample) that must leave the history alone.
    A node open by more than it can close in the next steps (sl_state < 0, open_state) is left alone
    until then.
    """
    s = st.sl_seg[k]
    fn = 0.0
    old = st.sl_state[k]
    state = 0
    if old <= -2 or (old == -1 and commit == 0):
        state = old + commit
    elif s >= 0:
        i = st.sl_node[k]
        g, n, N, w, dw, apart = contact_frame(st, k, commit, old == -1)
        if old == -1 and g < 0.0:       # pressed in at the end of a skip: it closed faster than the bound
            ti.atomic_add(st.alarms[1], 1)
        if g < 0.0:
            par = st.pair_par[st.sl_pair[k]]
            kn = w * st.seg_eps[s] * st.sl_area[k]
            vm = ti.Vector.zero(ti.f64, 3)
            for a in ti.static(range(4)):
                vm += N[a] * st.v[st.seg_nodes[s][a]]
            vrel = st.v[i] - vm
            vn = vrel.dot(n)
            fn = -kn * g
            if par[3] > 0.0:   # viscous damping, a fraction of critical for the two masses on the spring
                mm = 0.0
                for a in ti.static(range(4)):
                    mm += N[a] * st.m[st.seg_nodes[s][a]]
                meff = st.m[i] * mm / (st.m[i] + mm)
                fd = -par[3] * 2.0 * ti.sqrt(kn * meff) * vn
                fd = ti.max(fd, -fn)   # damping may not pull the surfaces together
                fn += fd
                if commit:
                    st.sl_work[k][1] += -fd * vn * dt
            vt = vrel - vn * n
            ft_old = st.sl_ft[k]
            ft = ft_old - ft_old.dot(n) * n
            if ft.norm() > 0.0:   # rotate the stick force into the current tangent plane
                ft *= ft_old.norm() / ft.norm()
            ft_trial = ft - kn * dt * vt
            f_trial = ft_trial.norm()
            # mu(v) lies between mu_s and mu_k: a trial force within the lower of the two sticks whatever mu
            # is, and needs no exp (most closed nodes stick)
            limit = ti.min(par[0], par[1]) * (-kn * g)
            if f_trial > limit:
                limit = (par[1] + (par[0] - par[1]) * ti.exp(-par[2] * vt.norm())) * (-kn * g)
            state = 1
            if f_trial > limit:
                ft = ft_trial * (limit / f_trial)
                state = 2
                if commit:   # slip increment (|trial| - limit) / k against the force: dissipated
                    st.sl_work[k][0] += (f_trial - limit) / kn * limit
            else:
                ft = ft_trial
            if commit:
                st.sl_ft[k] = ft
            k0 = st.seg_eps[s] * st.sl_area[k]
            fs = fn * n + ft + (0.5 * k0 * g * g) * dw
            # st.f holds internal forces (a = (f_ext - f) / m): the push on the slave enters with a minus
            ti.atomic_add(st.f[i], -fs)
            for a in ti.static(range(4)):
                ti.atomic_add(st.f[st.seg_nodes[s][a]], N[a] * fs)
        elif commit:
            st.sl_ft[k] = ti.Vector.zero(ti.f64, 3)
            state = open_state(apart, st.pair_par[st.sl_pair[k]][4])
    else:
        st.sl_gap[k] = 1.0e30
    st.sl_fn[k] = fn
    st.sl_state[k] = state


@ti.func
def contact_energy(st: ti.template(), k):
    """Recoverable energy of slave k's penalty springs: normal 1/2 k g^2 + tangential 1/2 |ft|^2 / k."""
    w = 0.0
    s = st.sl_seg[k]
    if s >= 0 and st.sl_gap[k] < 0.0:
        kn = st.sl_w[k] * st.seg_eps[s] * st.sl_area[k]
        w = 0.5 * kn * st.sl_gap[k] ** 2 + 0.5 * st.sl_ft[k].dot(st.sl_ft[k]) / kn
    return w
