"""State (the Taichi fields), time step, the explicit step loop and the energy balance.

Central difference (LS-DYNA style): a_n = (f_ext - f_int)/m, v_{n+1/2} from v_{n-1/2} with
mass-proportional damping treated by the mid-point rule, x_{n+1} = x_n + dt v_{n+1/2}.

Loop structure (see shared/reference/performance-notes.md): on the CPU a kernel launch costs more than a
step of a leaf-spring mesh, so small meshes run many steps inside ONE kernel with a serial outer loop
(``fused``); large meshes and GPUs launch a parallel element kernel and a parallel node kernel per step
(``parallel``). Both use the same functions and give the same numbers. Element forces go to a per-element
buffer and nodes gather them through a CSR incidence list, so no floating-point atomics are needed.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import hex8, loads as loads_mod
from .config import Material, Solver
from .mesh import check_mesh

FUSED_MAX_ELEMENTS = 20000   # above this a step outweighs two parallel launches on the CPU


class InstabilityError(RuntimeError):
    """A run went unstable; ``step`` and ``time`` say when, the message why."""

    def __init__(self, message, step, time):
        super().__init__(message)
        self.step, self.time = step, time


@dataclass(frozen=True)
class TimeStep:
    dt: float              # the step used (s)
    dt_critical: float     # min over elements of L_c / c, before mass scaling (s)
    dt_stable: float       # safety * critical step after mass scaling (s)
    element: int           # element that sets dt_critical
    added_mass: float      # kg added by mass scaling
    added_mass_percent: float


def critical_time_step(geo, material):
    """Element critical steps L_c / c with L_c = V / A_max (LS-DYNA solid elements)."""
    return geo["lc"] / material.wave_speed


def plan_time_step(geo, material, solver):
    """Time step, mass scaling (LS-DYNA DT2MS idea) and the added mass; refuses unstable requests."""
    dt_e = critical_time_step(geo, material)
    e_min = int(np.argmin(dt_e))
    dt_crit = float(dt_e[e_min])
    scale = np.ones(len(dt_e))
    if solver.mass_scaling_dt is not None:
        # density factor that brings each element's safe step up to the target (c ~ rho^-1/2)
        scale = np.maximum(1.0, (solver.mass_scaling_dt / (solver.dt_safety * dt_e)) ** 2)
    dt_stable = float(solver.dt_safety * np.min(dt_e * np.sqrt(scale)))
    dt = dt_stable if solver.dt is None else solver.dt
    if dt > dt_stable * (1 + 1e-12):
        raise ValueError(f"Solver.dt={dt:.4g} s is above the stable step {dt_stable:.4g} s "
                         f"({solver.dt_safety} x critical {dt_crit:.4g} s, set by element {e_min}); "
                         f"use a smaller dt or mass scaling (Solver.mass_scaling_dt)")
    base = geo["node_mass"].sum()
    added = float(((scale - 1.0) * geo["node_mass"].sum(axis=1)).sum())
    return TimeStep(dt, dt_crit, dt_stable, e_min, added, 100.0 * added / base), scale


def _csr_incidence(hexes, n_nodes):
    flat = hexes.ravel()
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(n_nodes + 1, np.int32)
    np.add.at(ptr, flat + 1, 1)
    return np.cumsum(ptr).astype(np.int32), order.astype(np.int32)


class State:
    """Owns the Taichi fields of one model: mesh geometry, nodal state, loads and energy accumulators."""

    def __init__(self, mesh, material=Material(), loads=(), solver=Solver(), loop=None):
        import taichi_leaf
        if not taichi_leaf.is_initialised():
            raise RuntimeError("call taichi_leaf.init(arch=...) before building a State")
        check_mesh(mesh.points, mesh.hexes)
        self.mesh, self.material, self.solver = mesh, material, solver
        pts = np.asarray(mesh.points, float)
        hexes = np.asarray(mesh.hexes, np.int32)
        geo = hex8.element_geometry(pts[hexes], material)
        self.ts, rho_scale = plan_time_step(geo, material, solver)
        self.dt = self.ts.dt
        spec = loads_mod.compile_loads(mesh, loads)
        self.loads = loads
        node_mass = np.zeros(len(pts))
        np.add.at(node_mass, hexes.ravel(), (geo["node_mass"] * rho_scale[:, None]).ravel())
        self.node_mass = node_mass
        self.physical_mass = float(geo["node_mass"].sum())

        ne, nn = len(hexes), len(pts)
        self.n_elements, self.n_nodes = ne, nn
        arch_cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        self.loop = loop or ("fused" if arch_cpu and ne <= FUSED_MAX_ELEMENTS else "parallel")
        if self.loop not in ("fused", "parallel"):
            raise ValueError(f"loop={self.loop!r}: use 'fused' or 'parallel'")

        f64, vec3 = ti.f64, ti.types.vector(3, ti.f64)
        self.conn = ti.field(ti.i32, shape=(ne, 8))
        self.bgrad = ti.Vector.field(3, f64, shape=(ne, 8))
        self.gam = ti.Vector.field(4, f64, shape=(ne, 8))
        self.fe = ti.Vector.field(3, f64, shape=(ne, 8))
        self.vol = ti.field(f64, shape=ne)
        self.R0 = ti.Matrix.field(3, 3, f64, shape=ne)
        self.hg = ti.Vector.field(9, f64, shape=ne)
        self.lam_mu = ti.Vector.field(2, f64, shape=ne)
        self.w_int = ti.field(f64, shape=ne)
        self.w_hg = ti.field(f64, shape=ne)
        self.sigma = ti.Matrix.field(3, 3, f64, shape=ne)
        self.inc_ptr = ti.field(ti.i32, shape=nn + 1)
        self.inc = ti.field(ti.i32, shape=8 * ne)
        self.X = vec3.field(shape=nn)
        self.x = vec3.field(shape=nn)
        self.v = vec3.field(shape=nn)
        self.m = ti.field(f64, shape=nn)
        self.bc_kind = ti.Vector.field(3, ti.i32, shape=nn)
        self.bc_curve = ti.Vector.field(3, ti.i32, shape=nn)
        self.bc_scale = vec3.field(shape=nn)
        self.load_curve = ti.Vector.field(3, ti.i32, shape=nn)
        self.load_scale = vec3.field(shape=nn)
        # per-node work accumulators (no atomics in the step loop): external, prescribed-motion, damping
        self.w_node = vec3.field(shape=nn)
        self.gravity = vec3.field(shape=())
        self.gravity_curve = ti.field(ti.i32, shape=())
        tables = [c.table() for c in spec["curves"]] or [(0.0, 1.0, np.zeros(2))]
        n_tab = max(len(t[2]) for t in tables)
        self.curve_tab = ti.field(f64, shape=(len(tables), n_tab))
        self.curve_meta = ti.Vector.field(3, f64, shape=len(tables))   # t0, dt_table, n points
        self.bad_element = ti.field(ti.i32, shape=())
        self.sums = ti.field(f64, shape=8)   # energy reductions, see _sample

        self.conn.from_numpy(hexes)
        self.bgrad.from_numpy(geo["bgrad"])
        self.gam.from_numpy(geo["gamma"])
        self.vol.from_numpy(geo["vol"])
        self.R0.from_numpy(geo["R0"])
        self.hg.from_numpy(geo["hg"])
        self.lam_mu.from_numpy(np.tile([material.lam, material.mu], (ne, 1)))
        ptr, inc = _csr_incidence(hexes, nn)
        self.inc_ptr.from_numpy(ptr)
        self.inc.from_numpy(inc)
        self.X.from_numpy(pts)
        self.x.from_numpy(pts)
        self.v.fill(0.0)
        self.m.from_numpy(node_mass)
        for name in ("bc_kind", "bc_curve", "bc_scale", "load_curve", "load_scale"):
            getattr(self, name).from_numpy(spec[name])
        self.gravity[None] = spec["gravity"].tolist()
        self.gravity_curve[None] = spec["gravity_curve"]
        tab = np.zeros((len(tables), n_tab))
        meta = np.zeros((len(tables), 3))
        for k, (t0, dtab, vals) in enumerate(tables):
            tab[k, :len(vals)] = vals
            meta[k] = (t0, dtab, len(vals))
        self.curve_tab.from_numpy(tab)
        self.curve_meta.from_numpy(meta)
        self.bad_element[None] = -1
        self.w_node.fill(0.0)
        self.time = 0.0
        self.step = 0
        self.energy0 = None
        self._started = False

    # ---------------------------------------------------------------- user-facing accessors
    def positions(self):
        return self.x.to_numpy()

    def displacements(self):
        return self.x.to_numpy() - self.mesh.points

    def velocities(self):
        return self.v.to_numpy()

    def set_velocities(self, v):
        """Set the velocities at the current time (before the first step: the initial velocities)."""
        self.v.from_numpy(np.asarray(v, float).reshape(self.n_nodes, 3))
        self._started = self.step > 0

    def set_positions(self, x):
        self.x.from_numpy(np.asarray(x, float).reshape(self.n_nodes, 3))
        self._started = self.step > 0

    def _start(self):
        """Central-difference start: store v_{-1/2} = v_0 - dt/2 a_0 so the first step gives v_{1/2}."""
        if not self._started:
            _forces_parallel(self)
            _half_step_back(self, self.time, self.dt)
            self._started = True

    def internal_forces(self):
        """Assembled internal nodal forces (n, 3) at the current positions."""
        _forces_parallel(self)
        fe = self.fe.to_numpy()
        f = np.zeros((self.n_nodes, 3))
        np.add.at(f, self.mesh.hexes.ravel(), fe.reshape(-1, 3))
        return f

    def element_results(self):
        """Per element: (strain energy of the constant part, hourglass energy, Cauchy stress (3, 3))."""
        _eval_elements(self)
        return self.w_int.to_numpy(), self.w_hg.to_numpy(), self.sigma.to_numpy()

    def energies(self):
        """Energy terms at the current time (J) and the balance error, as a dict."""
        self._start()
        _sample(self, self.time, self.dt, self.solver.damping_alpha)
        s = self.sums.to_numpy()
        e = dict(time_s=self.time, step=self.step, kinetic_J=s[0], internal_J=s[1], hourglass_J=s[2],
                 damping_J=s[5], external_work_J=s[3] + s[4])
        total = e["kinetic_J"] + e["internal_J"] + e["hourglass_J"] + e["damping_J"]
        if self.energy0 is None:
            self.energy0 = total
        e["balance_error_J"] = total - self.energy0 - e["external_work_J"]
        return e

    # ---------------------------------------------------------------- stepping
    def advance(self, n_steps, damping_alpha=None):
        """Advance n_steps time steps. Raises InstabilityError if an element inverts."""
        alpha = self.solver.damping_alpha if damping_alpha is None else damping_alpha
        if n_steps <= 0:
            return
        self._start()
        if self.loop == "fused":
            _run_fused(self, n_steps, self.time, self.dt, alpha)
        else:
            for k in range(n_steps):
                _forces_parallel(self)
                _update_parallel(self, self.time + k * self.dt, self.dt, alpha)
        self.step += n_steps
        self.time += n_steps * self.dt
        bad = self.bad_element[None]
        if bad >= 0:
            self.bad_element[None] = -1
            raise InstabilityError(
                f"element {bad} inverted (det F <= 0) within steps {self.step - n_steps}..{self.step} "
                f"(t <= {self.time:.6g} s): likely causes are a load or prescribed motion too violent for the "
                f"mesh, hourglass modes running away, or a time step too large (dt = {self.dt:.4g} s, stable "
                f"{self.ts.dt_stable:.4g} s)", self.step, self.time)


# -------------------------------------------------------------------- kernels

@ti.func
def curve_value(st: ti.template(), cid, t):
    """Scale factor of curve ``cid`` at time t (1 if cid < 0): linear interpolation of its table."""
    val = 1.0
    if cid >= 0:
        meta = st.curve_meta[cid]
        n = ti.cast(meta[2], ti.i32)
        s = (t - meta[0]) / meta[1]
        if s <= 0.0:
            val = st.curve_tab[cid, 0]
        elif s >= n - 1:
            val = st.curve_tab[cid, n - 1]
        else:
            k = ti.min(ti.cast(ti.floor(s), ti.i32), n - 2)
            w = s - k
            val = (1.0 - w) * st.curve_tab[cid, k] + w * st.curve_tab[cid, k + 1]
    return val


@ti.func
def node_force(st: ti.template(), i):
    f = ti.Vector.zero(ti.f64, 3)
    for k in range(st.inc_ptr[i], st.inc_ptr[i + 1]):
        j = st.inc[k]
        f += st.fe[j // 8, j % 8]
    return f


@ti.func
def external_force(st: ti.template(), i, t):
    g = st.gravity[None] * curve_value(st, st.gravity_curve[None], t)
    f = st.m[i] * g
    for c in ti.static(range(3)):
        f[c] += st.load_scale[i][c] * curve_value(st, st.load_curve[i][c], t)
    return f


@ti.func
def node_update(st: ti.template(), i, t, dt, alpha):
    """Central-difference update of node i from time t to t + dt, with the work it implies."""
    fint = node_force(st, i)
    fext = external_force(st, i, t)
    m = st.m[i]
    h = 0.5 * alpha * dt
    w = st.w_node[i]
    for c in ti.static(range(3)):
        vo = st.v[i][c]
        vn = 0.0
        kind = st.bc_kind[i][c]
        if kind == 0:
            vn = ((1.0 - h) * vo + dt * (fext[c] - fint[c]) / m) / (1.0 + h)
        elif kind == 1:
            xn = st.X[i][c] + st.bc_scale[i][c] * curve_value(st, st.bc_curve[i][c], t + dt)
            vn = (xn - st.x[i][c]) / dt
        else:
            vn = st.bc_scale[i][c] * curve_value(st, st.bc_curve[i][c], t + 0.5 * dt)
        vbar = 0.5 * (vo + vn)
        w[0] += fext[c] * vbar * dt
        w[2] += alpha * m * vbar * vbar * dt
        if kind != 0:   # work of the reaction that enforces the prescribed motion
            w[1] += (m * (vn - vo) / dt + fint[c] - fext[c] + alpha * m * vbar) * vbar * dt
        st.v[i][c] = vn
        st.x[i][c] += dt * vn
    st.w_node[i] = w


@ti.func
def element_forces_checked(st: ti.template(), e):
    if hex8.element_force(st, e) <= 0.0:
        st.bad_element[None] = e


@ti.kernel
def _run_fused(st: ti.template(), n_steps: ti.i32, t0: ti.f64, dt: ti.f64, alpha: ti.f64):
    ti.loop_config(serialize=True)
    for s in range(n_steps):
        t = t0 + s * dt
        for e in range(st.conn.shape[0]):
            element_forces_checked(st, e)
        for i in range(st.x.shape[0]):
            node_update(st, i, t, dt, alpha)


@ti.kernel
def _forces_parallel(st: ti.template()):
    for e in range(st.conn.shape[0]):
        element_forces_checked(st, e)


@ti.kernel
def _update_parallel(st: ti.template(), t: ti.f64, dt: ti.f64, alpha: ti.f64):
    for i in range(st.x.shape[0]):
        node_update(st, i, t, dt, alpha)


@ti.kernel
def _half_step_back(st: ti.template(), t: ti.f64, dt: ti.f64):
    for i in range(st.x.shape[0]):
        a = (external_force(st, i, t) - node_force(st, i)) / st.m[i]
        for c in ti.static(range(3)):
            if st.bc_kind[i][c] == 0:
                st.v[i][c] -= 0.5 * dt * a[c]


@ti.kernel
def _eval_elements(st: ti.template()):
    for e in range(st.conn.shape[0]):
        w_int, w_hg, sigma = hex8.element_energy(st, e)
        st.w_int[e], st.w_hg[e], st.sigma[e] = w_int, w_hg, sigma


@ti.kernel
def _sample(st: ti.template(), t: ti.f64, dt: ti.f64, alpha: ti.f64):
    """sums = [KE, W_int, W_hg, W_ext, W_prescribed, W_damp, u.f_int, u.M.u] at time t."""
    for k in range(8):
        st.sums[k] = 0.0
    for e in range(st.conn.shape[0]):
        hex8.element_force(st, e)
        w_int, w_hg, sigma = hex8.element_energy(st, e)
        st.sums[1] += w_int
        st.sums[2] += w_hg
    for i in range(st.x.shape[0]):
        fint = node_force(st, i)
        m = st.m[i]
        v = st.v[i]
        # full-step velocity v_n = v_{n-1/2} + dt/2 a_n on free components
        a = (external_force(st, i, t) - fint) / m - alpha * v
        for c in ti.static(range(3)):
            if st.bc_kind[i][c] == 0:
                v[c] += 0.5 * dt * a[c]
        st.sums[0] += 0.5 * m * v.dot(v)
        st.sums[3] += st.w_node[i][0]
        st.sums[4] += st.w_node[i][1]
        st.sums[5] += st.w_node[i][2]
        u = st.x[i] - st.X[i]
        st.sums[6] += u.dot(fint)
        st.sums[7] += m * u.dot(u)
