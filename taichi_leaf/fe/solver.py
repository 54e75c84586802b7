"""State (the Taichi fields), time step, the explicit step loop and the energy balance.

Central difference (LS-DYNA style): a_n = (f_ext - f_int)/m, v_{n+1/2} from v_{n-1/2} with
mass-proportional damping treated by the mid-point rule, x_{n+1} = x_n + dt v_{n+1/2}.

Loop structure (see shared/reference/performance-notes.md): on the CPU a kernel launch costs more than a
step of a leaf-spring mesh, so small meshes run many steps inside ONE kernel with a serial outer loop
(``fused``); large meshes and GPUs launch a parallel element kernel and a parallel node kernel per step
(``parallel``). Both use the same functions and give the same numbers to round-off. Serial loops and GPUs
scatter element forces straight into the nodes; a parallel CPU loop splits the elements into contiguous parts
(PARTS_PER_THREAD a thread), each scattering with plain adds (CPU floating-point atomics cost ~1.6x), the nodes
an earlier part owns into extra force rows that the node update adds (``assembly_parts``).
"""

import math
import sys
import warnings
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import contact as contact_mod
from . import hex8, launch, mass_scaling
from . import loads as loads_mod
from .config import Material, Solver
from .contact import cell_id, cell_of, contact_energy, contact_force, contact_gap, search_slave, segment_centroid
from .mass_scaling import FMAX
from .mesh import check_mesh

N_SUMS = 17                  # energy and residual reductions, see _sample
# above this a CPU with two or more threads runs the parallel loop: at 10,648 elements its two threads made
# 1.11x the fused loop's one, at 97,336 1.66x (benchmarks/threads.py); one thread keeps the fused loop (0.63x, 0.86x)
FUSED_MAX_ELEMENTS = 10000
DEFAULT_VTU_EVERY = 10       # energy samples between VTU steps (2000 steps at the default energy_every)
# steps the parallel loop takes in one launch on a GPU, where every launch costs ~0.15 ms of Python (fe.launch)
# and a leaf spring's step far less on the device; a CPU's parallel loop takes 1 (a step of its >1e4 elements
# costs ~10x the launch, and each step more in a launch is another copy of the step to compile)
GPU_STEPS_PER_LAUNCH = 10


class InstabilityError(RuntimeError):
    """A run went unstable; ``step`` and ``time`` say when, the message why."""

    def __init__(self, message, step, time):
        super().__init__(message)
        self.step, self.time = step, time


@dataclass(frozen=True)
class TimeStep:
    dt: float              # the step used (s)
    dt_critical: float     # min over elements of 2 / omega_max, before mass scaling (s)
    dt_stable: float       # safety * critical step after mass scaling (s)
    element: int           # element that sets dt_critical
    added_mass: float      # kg added by mass scaling
    added_mass_percent: float
    dt_lsdyna: float       # LS-DYNA's estimate min(V / A_max) / c, for comparison (s)
    fibre: dict = None     # fibre mass scaling (mass_scaling.plan_fibre_scaling without the arrays), or None


def critical_time_step(geo, material, node_mass):
    """Element critical steps 2 / omega_max with the element lumped masses ``node_mass`` (m, 8).

    LS-DYNA's L_c / c (L_c = V / A_max) equals this for flat elements, but a one-point cube's volumetric
    mode is sqrt((3 lam + 2 mu)/(lam + 2 mu)) = 1.36x faster than L_c / c says, which made meshes one
    element thick unstable at 0.9 L_c / c; the eigenvalue bound is safe there too.
    """
    return 2.0 / hex8.element_max_frequency(dict(geo, node_mass=node_mass), material)


def plan_time_step(geo, material, solver):
    """Time step, mass scaling (LS-DYNA DT2MS idea) and the added mass; refuses unstable requests."""
    dt_e = critical_time_step(geo, material, geo["node_mass"])
    e_min = int(np.argmin(dt_e))
    dt_crit = float(dt_e[e_min])
    scale = np.ones(len(dt_e))
    if solver.mass_scaling_dt is not None:
        # density factor that brings each element's safe step up to the target (omega ~ rho^-1/2)
        scale = np.maximum(1.0, (solver.mass_scaling_dt / (solver.dt_safety * dt_e)) ** 2)
    dt_stable = float(solver.dt_safety * np.min(dt_e * np.sqrt(scale)))
    dt = dt_stable if solver.dt is None else solver.dt
    if dt > dt_stable * (1 + 1e-12):
        raise ValueError(f"Solver.dt={dt:.4g} s is above the stable step {dt_stable:.4g} s "
                         f"({solver.dt_safety} x critical {dt_crit:.4g} s, set by element {e_min}); "
                         f"use a smaller dt or mass scaling (Solver.mass_scaling_dt)")
    base = geo["node_mass"].sum()
    added = float(((scale - 1.0) * geo["node_mass"].sum(axis=1)).sum())
    lsdyna = float(np.min(geo["lc"]) / material.wave_speed)
    return TimeStep(dt, dt_crit, dt_stable, e_min, added, 100.0 * added / base, lsdyna), scale


PART_GRAIN = 512     # Taichi's CPU backend hands a thread at least 512 consecutive iterations of a parallel loop
# parts of the elements per thread of a parallel CPU loop: with one part a thread, a thread that wakes late (or
# shares its core) leaves its whole part to the other, a step at one thread's speed (measured: whole runs at
# 22-30 ms a step against 12 ms at 1e5 elements on 2 threads); with 4 the other thread takes what is left
PARTS_PER_THREAD = 4


def assembly_parts(hexes, n_nodes, parts):
    """Force rows of P = ``parts`` threads scattering element forces at once without atomics.

    Part p holds the elements p ne // P .. (p + 1) ne // P - 1 (element_pass). A node's row is written by the
    lowest part touching it; every other part touching it writes an extra row of its own, n_nodes + k.
    Returns (tgt (ne, 8): each element corner's row, ptr (n_nodes + 1) and rows: per node its extra rows
    (CSR), the number of rows). Summation order is fixed: deterministic whatever the threads do."""
    ne = len(hexes)
    bounds = np.arange(parts + 1) * ne // parts
    part = np.repeat(np.searchsorted(bounds, np.arange(ne), side="right") - 1, 8)
    node = hexes.ravel().astype(np.int64)
    pairs = np.unique(node * parts + part)
    p_node = pairs // parts
    first = np.ones(len(pairs), bool)
    first[1:] = p_node[1:] != p_node[:-1]           # pairs are sorted by node, then part: the owner first
    extra = ~first
    row = np.where(first, p_node, n_nodes + np.cumsum(extra) - 1)
    tgt = row[np.searchsorted(pairs, node * parts + part)].reshape(ne, 8)
    ptr = np.zeros(n_nodes + 1, np.int64)
    np.add.at(ptr, p_node[extra] + 1, 1)
    return (tgt.astype(np.int32), np.cumsum(ptr).astype(np.int32),
            np.asarray(row[extra], np.int32) if extra.any() else np.zeros(1, np.int32), n_nodes + int(extra.sum()))


def _numpy_dtype(dtype):
    return np.int32 if getattr(dtype, "dtype", dtype) == ti.i32 else np.float64


def fibre_one_minus_qh(m, beta, free, n):
    """1 - (beta / n) sum_free 1 / (m + beta), written without cancellation for large beta:
    (n - n_free) / n + sum_free m / (m + beta) / n (the Sherman-Morrison denominator of a fibre)."""
    return (n - np.sum(free)) / n + np.sum(np.where(free, m / (m + beta), 0.0)) / n


class StatePack:
    """The arrays of a State as one Taichi argument pack: kernels compile once per process, not per State.

    (Taichi compiles a kernel anew for every distinct field it touches; ndarrays in an argpack are
    arguments, so a new model of any size reuses the compiled kernels and the offline cache.)
    """

    vec3, ivec3 = ti.types.vector(3, ti.f64), ti.types.vector(3, ti.i32)
    members = dict(
        # per element one vector / matrix (not 2-D arrays): its entries lie at fixed offsets from one address
        conn=(ti.types.vector(8, ti.i32), 1), bgrad=(ti.types.matrix(8, 3, ti.f64), 1),
        hc=(ti.types.matrix(4, 3, ti.f64), 1), vol=(ti.f64, 1),
        R0=(ti.types.matrix(3, 3, ti.f64), 1), hg=(ti.types.vector(9, ti.f64), 1),
        hk=(ti.types.vector(15, ti.f64), 1),
        # w_el[2]: running peak of the surface von Mises ([0], [1] free since element_results reads
        # stress.element_rows; the shape kept: saved stages and checkpoints hold it)
        lam_mu=(ti.types.vector(2, ti.f64), 1), w_el=(vec3, 1),
        # force rows (nodes, then the extra rows of parts: assembly_parts), each element corner's row and
        # each node's extra rows (CSR)
        tgt=(ti.types.vector(8, ti.i32), 1), inc_ptr=(ti.i32, 1),
        inc=(ti.i32, 1), X=(vec3, 1), x=(vec3, 1), v=(vec3, 1), m=(ti.f64, 1), f=(vec3, 1),
        bc_kind=(ivec3, 1), bc_curve=(ivec3, 1), bc_scale=(vec3, 1), load_curve=(ivec3, 1),
        load_scale=(vec3, 1), w_node=(vec3, 1), curve_tab=(ti.f64, 2), curve_meta=(vec3, 1),
        alarms=(ti.i32, 1), sums=(ti.f64, 1),
        # contact: master segments, slave nodes and their state, the bucket grid
        seg_nodes=(ti.types.vector(4, ti.i32), 1), seg_set=(ti.i32, 1), seg_eps=(ti.f64, 1),
        sl_node=(ti.i32, 1), sl_target=(ti.i32, 1), sl_pair=(ti.i32, 1), sl_area=(ti.f64, 1),
        pair_par=(ti.types.vector(5, ti.f64), 1), sl_seg=(ti.i32, 1), sl_xi=(ti.types.vector(2, ti.f64), 1),
        sl_ft=(vec3, 1), sl_fn=(ti.f64, 1), sl_gap=(ti.f64, 1), sl_state=(ti.i32, 1),
        sl_work=(ti.types.vector(2, ti.f64), 1), sl_n=(vec3, 1), sl_w=(ti.f64, 1), grid_start=(ti.i32, 1), grid_segs=(ti.i32, 1), grid_cursor=(ti.i32, 1),
        # through-thickness fibres (node ids, -1 padded), their (beta_x, beta_y, beta_z, linked body + 1, 1 if
        # free: State._free_fibres, _mark_traced_fibres) and their M*^-1 (fibre_solve)
        fib=(ti.types.vector(FMAX, ti.i32), 1), fib_par=(ti.types.vector(5, ti.f64), 1),
        fib_inv=(ti.types.matrix(FMAX + 1, 3, ti.f64), 1),
        # rigid bodies (loads.RigidBody), their linked nodes, spring-dampers and work accumulators
        # (few members: x64 kernels take at most 64 argument elements)
        rb_par=(ti.types.vector(5, ti.f64), 1), rb=(vec3, 1), link=(ti.types.vector(2, ti.i32), 1),
        sd=(ti.types.vector(5, ti.f64), 1),
        # rows the step loop records (State.set_trace), their hot-spot elements, the running peak of the
        # surface von Mises stress of every element
        trace=(ti.f64, 2), trace_el=(ti.i32, 1), trace_grp=(ti.i32, 1))
    # curve_ids = (gravity curve, road curve); the contact search radius is the grid cell (few scalars:
    # every argument counts against the 64 of an x64 kernel)
    scalars = dict(gravity=vec3, curve_ids=ti.types.vector(2, ti.i32), grid_origin=vec3, grid_cell=ti.f64,
                   grid_dims=ivec3)
    type = ti.types.argpack(**scalars, **{k: ti.types.ndarray(dtype=d, ndim=n) for k, (d, n) in members.items()})

    @classmethod
    def make(cls, arrays, **scalars):
        vals = {k: ti.Vector(list(v)) if np.ndim(v) else v for k, v in scalars.items()}
        return cls.type(**vals, **arrays)


Pack = StatePack.type
# Load, curve, contact-pair parameter (friction, penalty) and rigid-body arrays: built for each State from
# its own loads and pairs, never taken over by continue_from (rigid bodies start at rest where they are).
# Fibres and their scaling (fib, fib_par) belong to each State's solver and links, too; so do the trace and
# the force rows and their assembly (their sizes are the loop structure's: a parallel State may go on from a fused one).
_ASSEMBLY_ARRAYS = {"f", "tgt", "inc_ptr", "inc"}
# Built with every State, neither taken over nor in checkpoints: the elements' hourglass coefficients
# (hex8.hourglass_coefficients of hg, from its mesh and material) and the alarms, transient flags read and
# cleared after every advance ([0]: an inverted element or -1, [1]: contact nodes found pressed in after a skip).
_DERIVED_ARRAYS = {"hk", "alarms"}
_LOAD_ARRAYS = {"bc_kind", "bc_curve", "bc_scale", "load_curve", "load_scale", "curve_tab", "curve_meta",
                "pair_par", "rb_par", "rb", "link", "sd", "fib", "fib_par", "fib_inv", "trace", "trace_el",
                "trace_grp"} | _ASSEMBLY_ARRAYS | _DERIVED_ARRAYS
# not in checkpoints: inputs the loads rebuild, the trace rows, and the force rows (zero between steps) with their
# assembly, whose size is the thread count's (a checkpoint resumes on a machine with other cores)
_SCRATCH_ARRAYS = {"curve_tab", "trace", "trace_el", "trace_grp"} | _ASSEMBLY_ARRAYS | _DERIVED_ARRAYS


class State:
    """Owns the Taichi fields of one model: mesh geometry, nodal state, loads and energy accumulators."""

    def __init__(self, mesh, material=Material(), loads=(), solver=Solver(), contact=(), loop=None,
                 resolve_penetration=False, penetration_tol=None, steps_per_launch=None):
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
        threads = ti.lang.impl.current_cfg().cpu_max_num_threads
        self.loop = loop or ("fused" if arch_cpu and (ne <= FUSED_MAX_ELEMENTS or threads == 1) else "parallel")
        if self.loop not in ("fused", "parallel"):
            raise ValueError(f"loop={self.loop!r}: use 'fused' or 'parallel'")
        # scatter: 1 (serial loop or GPU atomics) or the number of parts of a parallel CPU loop (element_pass)
        self.scatter = PARTS_PER_THREAD * threads if self.loop == "parallel" and arch_cpu else 1
        # steps of the parallel loop in one launch (_step_parallel; where a search or a trace row falls inside, one)
        if steps_per_launch is None:
            steps_per_launch = 1 if arch_cpu else GPU_STEPS_PER_LAUNCH
        if not (isinstance(steps_per_launch, (int, float, np.integer)) and math.isfinite(steps_per_launch)
                and int(steps_per_launch) == steps_per_launch and steps_per_launch >= 1):
            raise ValueError(f"steps_per_launch={steps_per_launch!r}: must be a whole number >= 1")
        self.steps_per_launch = int(steps_per_launch)

        tables = [c.table() for c in spec["curves"]] or [(0.0, 1.0, np.zeros(2))]
        n_tab = max(len(t[2]) for t in tables)
        tab = np.zeros((len(tables), n_tab))
        meta = np.zeros((len(tables), 3))   # t0, dt_table, number of points
        for k, (t0, dtab, vals) in enumerate(tables):
            tab[k, :len(vals)] = vals
            meta[k] = (t0, dtab, len(vals))
        if self.scatter >= 2:
            tgt, ptr, inc, n_rows = assembly_parts(hexes, nn, self.scatter)
        else:
            tgt, ptr, inc, n_rows = np.zeros((1, 8)), np.zeros(1), np.zeros(1), nn    # placeholders: unread
        zeros3 = np.zeros((nn, 3))
        data = dict(
            conn=hexes, bgrad=geo["bgrad"], hc=geo["hc"], vol=geo["vol"], R0=geo["R0"], hg=geo["hg"],
            hk=hex8.hourglass_coefficients(geo["hg"]),
            lam_mu=np.tile([material.lam, material.mu], (ne, 1)),
            w_el=np.zeros((ne, 3)),
            tgt=tgt, inc_ptr=ptr, inc=inc, X=pts, x=pts, v=zeros3, m=node_mass, f=np.zeros((n_rows, 3)),
            bc_kind=spec["bc_kind"], bc_curve=spec["bc_curve"], bc_scale=spec["bc_scale"],
            load_curve=spec["load_curve"], load_scale=spec["load_scale"],
            # per-node work: external, prescribed motion, damping (no atomics in the loop; only their sums are
            # read, and a free fibre keeps its nodes' in its first node's row: fibre_update_free)
            w_node=zeros3,
            curve_tab=tab, curve_meta=meta, alarms=np.array([-1, 0]),
            sums=np.zeros(N_SUMS + 3))   # + rigid-body work accumulators (see bodies_step)
        nb = len(spec["rb_par"])
        linked = spec["link_body"] >= 0
        m_tot = spec["rb_par"][:, 0] + np.bincount(spec["link_body"][linked], node_mass[spec["link_node"][linked]],
                                                   minlength=nb)
        self.body_names = spec["body_names"]
        # rb_par = (own mass, force, component, force curve, inertia); rb = (u, v, force); link = (node,
        # body); sd = (end a, end b, k, c, preload)
        data.update(rb_par=np.column_stack([spec["rb_par"], spec["rb_curve"], np.where(m_tot > 0, m_tot, 1.0)]),
                    rb=np.zeros((nb, 3)), link=np.column_stack([spec["link_node"], spec["link_body"]]),
                    sd=np.column_stack([spec["sd_ends"], spec["sd_par"]]), trace=np.zeros((1, 3 + 2 * nb)), trace_el=np.zeros(1), trace_grp=np.full(nn, -1))
        self.contact = list(contact)
        cdata = contact_mod.compile_contact(mesh, self.contact, material, geo["vol"]) or contact_mod.empty_contact()
        self.contact_data = cdata
        ns, nseg = len(cdata["sl_node"]), len(cdata["seg_nodes"])
        ncell = int(np.prod(cdata["grid_dims"]))
        data.update({k: cdata[k] for k in ("seg_nodes", "seg_set", "seg_eps", "sl_node", "sl_target", "sl_pair",
                                           "sl_area", "pair_par")})
        data.update(sl_seg=np.full(ns, -1), sl_xi=np.zeros((ns, 2)), sl_ft=np.zeros((ns, 3)), sl_fn=np.zeros(ns),
                    sl_gap=np.zeros(ns), sl_n=np.zeros((ns, 3)), sl_w=np.zeros(ns), sl_state=np.zeros(ns),
                    sl_work=np.zeros((ns, 2)),
                    grid_start=np.zeros(ncell + 1), grid_segs=np.zeros(nseg), grid_cursor=np.zeros(ncell))
        data.update(self._fibres(pts, hexes, geo, material, node_mass, spec, data["rb_par"],
                                 None if not self.contact else cdata))
        data["pair_par"] = data["pair_par"].copy()
        data["pair_par"][:, 4] = 1.0 / (solver.contact_skip_speed * self.dt)    # steps a metre of gap (open_state)
        self.arrays = {}
        for name, (dtype, ndim) in StatePack.members.items():
            arr = ti.ndarray(dtype, np.shape(data[name])[:ndim])
            arr.from_numpy(np.ascontiguousarray(data[name], dtype=_numpy_dtype(dtype)))
            self.arrays[name] = arr
            setattr(self, name, arr)
        self._pack_scalars = dict(gravity=spec["gravity"],
                                  curve_ids=[int(spec["gravity_curve"]), int(spec["road_curve"])],
                                  grid_origin=cdata["grid_origin"], grid_cell=float(cdata["grid_cell"]),
                                  grid_dims=[int(d) for d in cdata["grid_dims"]])
        self._fib_free = data["fib_par"][:, 4].copy()     # before traces: _mark_traced_fibres
        self._make_pack()
        self.trace_every, self.trace_max, self._trace_n, self.trace_layout = 0, 0, 0, (0, -1)
        self.resolve_penetration = resolve_penetration
        self.penetration_tol = penetration_tol
        self.time = 0.0
        self.step = 0
        self.energy0 = None
        self._started = False

    def _fibres(self, pts, hexes, geo, material, node_mass, spec, rb_par, cdata):
        """fib / fib_par arrays: one-node fibres (a lumped mass), or with Solver.fibre_scaling_dt the
        through-thickness fibres and the measured step (mass_scaling); rb_par's inertias take the fibres of
        the linked nodes (their Schur complement, see body_forces)."""
        target = self.solver.fibre_scaling_dt
        self.fw = 1       # nodes per fibre the kernels unroll (a compile-time width: padding costs time)
        if target is None:
            fib = np.full((len(pts), FMAX), -1, np.int32)
            fib[:, 0] = np.arange(len(pts))
            return self._free_fibres(fib, np.zeros((len(pts), 4)), node_mass, spec)
        zeta = float(cdata["pair_par"][:, 3].max()) if cdata is not None else 0.0
        plan = mass_scaling.plan_fibre_scaling(pts, hexes, geo, material, node_mass, cdata, zeta, target,
                                               self.solver.dt_safety, fit=self.solver.fibre_scaling_fit)
        target = plan["target"]
        fib, beta = plan.pop("fib"), plan.pop("beta")
        self.fw = int((fib >= 0).sum(axis=1).max())
        par = np.column_stack([beta, np.zeros(len(fib))])
        kind, body = spec["bc_kind"], spec["bc_curve"]
        for f in np.where(((fib >= 0).sum(axis=1) > 1))[0]:
            ids = fib[f][fib[f] >= 0]
            linked = np.where(kind[ids] == 3)
            if not len(linked[0]):
                continue
            bodies = set(body[ids][linked].tolist())
            b = bodies.pop()
            c = int(rb_par[b, 2])
            L = kind[ids, c] == 3
            if bodies or not L.any() or len(linked[0]) != L.sum():
                raise ValueError(f"fibre mass scaling: the nodes {ids.tolist()} of one fibre are linked to more "
                                 f"than one rigid body or component")
            par[f, 3] = b + 1
            m, bc, n = node_mass[ids], beta[f, c], len(ids)
            q, free = bc / n, kind[ids, c] == 0
            one_minus_qh = fibre_one_minus_qh(m, bc, free, n)
            nl = L.sum()
            rb_par[b, 4] += nl * bc - q * nl ** 2 - q * nl ** 2 * (1.0 - one_minus_qh) / one_minus_qh
        self.ts = TimeStep(target, self.ts.dt_critical, plan["dt_stable"], self.ts.element, 0.0, 0.0,
                           self.ts.dt_lsdyna, plan)
        self.dt = target
        return self._free_fibres(fib, par, node_mass, spec)

    @staticmethod
    def _free_fibres(fib, par, node_mass, spec):
        """fib, fib_par with its free flag, fib_inv: every fibre's M*_c^-1 r = inv (r + c_c (sum(inv r) + s_c))
        over its free nodes (Sherman-Morrison of diag(m + beta_c) - beta_c / n 1 1^T with the held, driven and
        linked nodes' accelerations summing to s_c; fibre_solve): inv = 1 / (m + beta_c) in a free node's rows
        (0 in the others'), c_c = beta_c / (sum_free m inv + n_not_free) in row FMAX, so that no update divides.
        A fibre whose nodes are free in every component and carry no nodal load (gravity aside) is free: it
        takes fibre_update_free, which also spares the general update's branches on the nodes' kinds."""
        real = fib >= 0
        ids = np.where(real, fib, 0)
        m = np.where(real, node_mass[ids], 0.0)
        held = real[:, :, None] & (spec["bc_kind"][ids] != 0)                               # (fibres, FMAX, 3)
        loaded = real[:, :, None] & (spec["load_scale"][ids] != 0)
        free = ~(held | loaded).any(axis=(1, 2)) & (~real | (m > 0)).all(axis=1)
        inv = np.zeros(fib.shape + (3,))
        solve = real[:, :, None] & ~held & (m[:, :, None] > 0)
        inv[solve] = 1.0 / (m[:, :, None] + par[:, None, :3])[solve]
        den = (m[:, :, None] * inv).sum(axis=1) + held.sum(axis=1)
        c = np.divide(par[:, :3], den, out=np.zeros_like(den), where=den > 0)
        return dict(fib=fib, fib_par=np.column_stack([par, free.astype(float)]),
                    fib_inv=np.concatenate([inv, c[:, None, :]], axis=1))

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

    def continue_from(self, src):
        """Take over the nodal, element and contact state of ``src`` (same mesh and contact pairs, other
        loads): a later stage goes on where an earlier one stopped, stick forces included. Energy sums
        are copied too; this State's balance is referred to its first energy sample."""
        for name in StatePack.members:
            if name not in _LOAD_ARRAYS:
                self.arrays[name].from_numpy(src.arrays[name].to_numpy())
        self._started = True      # src's velocities are already the half-step ones of the central difference
        self.energy0 = None
        self.energies()

    def checkpoint(self):
        """(scalars, arrays) from which ``restore`` continues exactly: every array but the curve tables (inputs
        the loads rebuild, up to 400001 points each) and the trace rows (read after each advance; the node groups'
        open window is kept), the step counters and the time step (a measured one,
        Solver.fibre_scaling_fit, may differ in its last digits when planned again)."""
        arrays = {name: arr.to_numpy() for name, arr in self.arrays.items() if name not in _SCRATCH_ARRAYS}
        arrays["trace_window"] = self.trace.to_numpy()[-1]      # the node groups' sums of the open window
        return dict(time=self.time, step=self.step, energy0=self.energy0, dt=self.dt), arrays

    def restore(self, scalars, arrays):
        """Continue from a ``checkpoint`` of a State built the same way (mesh, loads, solver, contact)."""
        for name, arr in self.arrays.items():
            if name in _SCRATCH_ARRAYS:
                continue
            want = arr.to_numpy().shape
            if name not in arrays or arrays[name].shape != want:
                raise ValueError(f"checkpoint array {name!r} is {arrays[name].shape if name in arrays else 'missing'}, "
                                 f"this State needs {want}")
            arr.from_numpy(arrays[name])
        self.time, self.step, self.energy0 = float(scalars["time"]), int(scalars["step"]), scalars["energy0"]
        self.dt = float(scalars["dt"])
        self._started = True
        self._mark_traced_fibres()      # fib_par's free flags follow this State's trace, not the checkpointed one
        trace = self.trace.to_numpy()
        if arrays.get("trace_window", np.empty(0)).shape == trace[-1].shape:
            trace[-1] = arrays["trace_window"]
        else:       # a trace set up otherwise than the checkpointed one: its window opens here
            trace[-1] = 0.0
            trace[-1, 0] = self.step
        self.trace.from_numpy(trace)

    def _make_pack(self):
        """The State's arrays and scalars as one argument pack (anew when an array is replaced), and the
        prepared launches of the kernels with it (fe.launch: ~0.12-0.23 ms a launch instead of Taichi's 0.6-1.0)."""
        self.pack = StatePack.make(self.arrays, **self._pack_scalars)
        self.launch = launch.Launcher(self.pack)

    def _start(self):
        """Central-difference start: store v_{-1/2} = v_0 - dt/2 a_0 so the first step gives v_{1/2}."""
        if not self._started:
            if self.contact:
                self.launch(_search_parallel, self.scatter)
                self._check_initial_penetration()
            self.launch(_forces, self.scatter, ti.Vector([self.dt, 0.0]))
            self.launch(_half_step_back, self.scatter, self.fw, ti.Vector([self.time, self.dt]))
            self._started = True
            self.energy0 = None
            self.energies()   # the reference total energy of the balance

    def _check_initial_penetration(self):
        """Warn (naming node, pair and depth) about slave nodes that start inside a master surface;
        with resolve_penetration=True move them onto it (reference and current position)."""
        self.launch(_contact_gaps, self.scatter)
        gap = self.sl_gap.to_numpy()
        nodes = self.contact_data["sl_node"]
        tol = self.penetration_tol
        if tol is None:   # default: 1 % of the smallest element size next to contact
            tol = 0.01 * float(np.cbrt(self.vol.to_numpy().min()))
        bad = np.where(gap < -tol)[0]
        if not len(bad):
            return
        worst = bad[np.argmin(gap[bad])]
        pair = self.contact[self.contact_data["sl_pair"][worst]]
        msg = (f"{len(bad)} contact nodes start inside their master surface beyond {tol:.3g} m; deepest: node "
               f"{nodes[worst]} at {self.mesh.points[nodes[worst]].round(6).tolist()} m, {-gap[worst]:.4g} m deep "
               f"(pair {pair.a!r} / {pair.b!r})")
        if not self.resolve_penetration:
            warnings.warn(msg + "; pass resolve_penetration=True to move them onto the surface", stacklevel=3)
            return
        x = self.x.to_numpy()
        normals = self.sl_n.to_numpy()
        for k in bad:
            x[nodes[k]] -= gap[k] * normals[k]
        self.x.from_numpy(x)
        self.X.from_numpy(x)
        self.mesh.points = x.copy()
        warnings.warn(msg + "; moved onto the surface", stacklevel=3)

    def contact_results(self):
        """Contact state per slave entry (node, pair, passes, gap, fn, ft, normal, state 0 open / 1 stick /
        2 slip, friction_J), the nodal contact ``pressure`` (n,), and per pair the total contact force on
        body ``a`` (N, 3-vector) and its friction energy (J)."""
        if not self.contact:
            return None
        cd = self.contact_data
        r = dict(node=cd["sl_node"], pair=cd["sl_pair"], passes=cd["sl_pass"], gap=self.sl_gap.to_numpy(),
                 fn=self.sl_fn.to_numpy(), ft=self.sl_ft.to_numpy(), normal=self.sl_n.to_numpy(),
                 state=np.maximum(self.sl_state.to_numpy(), 0),  # < 0: open, not projected (open_state)
                 friction_J=self.sl_work.to_numpy()[:, 0])
        # pressure = every normal contact force the node feels, as slave and as master (shape-weighted
        # share of the slaves on its faces), over its tributary area: p for a uniformly pressed surface
        seg = self.sl_seg.to_numpy()
        xi, eta = self.sl_xi.to_numpy().T
        on = (seg >= 0) & (r["fn"] > 0)
        force = np.zeros(self.n_nodes)
        np.add.at(force, r["node"][on], r["fn"][on])
        shape = 0.25 * np.column_stack([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta),
                                        (1 - xi) * (1 + eta)])
        np.add.at(force, cd["seg_nodes"][seg[on]].ravel(), (shape[on] * r["fn"][on, None]).ravel())
        area = cd["node_area"]
        r["pressure"] = np.divide(force, area, out=np.zeros_like(force), where=area > 0)
        total = r["fn"][:, None] * r["normal"] + r["ft"] * (r["state"] > 0)[:, None]
        sign = np.where(r["passes"] == 0, 1.0, -1.0)[:, None]    # pass 1 acts on b's nodes: minus on a
        r["force_on_a"] = [np.sum((sign * total)[r["pair"] == p], axis=0) for p in range(len(self.contact))]
        r["friction_J_pair"] = [float(r["friction_J"][r["pair"] == p].sum()) for p in range(len(self.contact))]
        return r

    def bodies(self):
        """Per RigidBody name: displacement u (m, from this State's start), half-step velocity v (m/s) and
        acceleration a (m/s^2, total force / inertia at the last step)."""
        u, v, f = self.rb.to_numpy().T
        a = f / self.rb_par.to_numpy()[:, 4]
        return {n: dict(u=float(u[j]), v=float(v[j]), a=float(a[j])) for j, n in enumerate(self.body_names)}

    def set_trace(self, every, max_steps, elements=(), nodes=None):
        """Record a row after every step whose number is a multiple of ``every``, inside the step loop, in
        advances of up to ``max_steps`` steps (``trace_rows`` reads the last advance's, ``trace_fields`` names
        them): step, time, friction work, u and v of every rigid body (as ``bodies``), then per element of
        ``elements`` its surface sigma_xx and von Mises, top then bottom (``hex8.SURFACE_HOT``); with elements,
        every row also raises the running peak of every element's surface von Mises (``stress_peak``). With
        ``nodes`` (a list of disjoint node-id groups, may be empty) each row is also an energy sample
        (``energies``' sums), the momentum (sum of m v) and per group its reaction (as ``reaction``) and the sum
        of its nodes' positions, both at the row's state and as means over the steps since the previous row (the
        forces and positions every step used: a box-car anti-aliasing filter, as a load cell's, against the
        contact's kHz chatter that point samples alias). (Sampling from Python, a few launches and host copies a
        sample, cost as much as 50 steps of a road run and 100 of a small stand.)"""
        if int(every) != every or every < 1 or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"set_trace(every={every!r}, max_steps={max_steps!r}): two integers >= 1")
        elements = np.asarray(elements, np.int32).ravel()
        if len(elements) and not (elements.min() >= 0 and elements.max() < self.n_elements):
            raise ValueError(f"set_trace elements {elements.tolist()}: the mesh has elements 0..{self.n_elements - 1}")
        grp = np.full(self.n_nodes, -1, np.int32)
        for g, ids in enumerate([np.asarray(n, np.int64).ravel() for n in nodes or ()]):
            if len(ids) and not (ids.min() >= 0 and ids.max() < self.n_nodes):
                raise ValueError(f"set_trace nodes[{g}]: node ids outside 0..{self.n_nodes - 1}")
            if (grp[ids] >= 0).any() or len(np.unique(ids)) < len(ids):
                raise ValueError(f"set_trace nodes[{g}]: a node twice, or in two groups")
            grp[ids] = g
        groups = -1 if nodes is None else len(nodes)
        rows = int(max_steps) // int(every) + 3        # + the row of trace_now and the groups' window sums
        # (a State without rigid bodies has one idle row in its body array: its columns are traced too)
        width = 3 + 2 * self.rb.shape[0] + 4 * len(elements) + (0 if groups < 0 else N_SUMS + 7 + 12 * groups)
        self.arrays["trace"] = self.trace = ti.ndarray(ti.f64, (rows, width))
        init = np.zeros((rows, width))
        init[-1, 0] = self.step     # the last row sums the groups over the window of steps that starts now
        self.trace.from_numpy(init)
        self.arrays["trace_el"] = self.trace_el = ti.ndarray(ti.i32, max(1, len(elements)))
        self.trace_el.from_numpy(np.concatenate([elements, np.zeros(1 - min(1, len(elements)), np.int32)]))
        self.trace_grp.from_numpy(grp)
        self._mark_traced_fibres()
        self._make_pack()
        self.trace_every, self.trace_max, self._trace_n = int(every), int(max_steps), 0
        self.trace_layout = (len(elements), groups)

    def _mark_traced_fibres(self):
        """The free flag of fib_par: free fibres (_free_fibres) with a node in a traced group take the general
        update, which sums the groups (trace_group_sums), so that the free one needs no test of every node."""
        fib, grp = self.fib.to_numpy(), self.trace_grp.to_numpy()
        traced = ((fib >= 0) & (grp[np.where(fib >= 0, fib, 0)] >= 0)).any(axis=1)
        par = self.fib_par.to_numpy()
        par[:, 4] = np.where(traced, 0.0, self._fib_free)
        self.fib_par.from_numpy(par)

    def trace_fields(self, rows):
        """Named columns of trace rows (``set_trace``): step, time_s, friction_J, bodies {name: (u, v)}, hot
        (rows, elements, 4) and, with node groups, energies (``energy_terms``), momentum (rows, 3), reaction
        and position_sum (rows, groups, 3) at the row's state, and their means over the row's window
        (reaction_mean, position_sum_mean: the forces at the start of each of its window_steps steps, the
        positions they were taken at, centred at window_time_s; a row without a window, trace_now's at the
        start, repeats its state's)."""
        rows = np.atleast_2d(rows)
        n_hot, groups = self.trace_layout
        nb = self.rb.shape[0]
        c = 3 + 2 * nb + 4 * n_hot
        out = dict(step=np.round(rows[:, 0]).astype(np.int64), time_s=rows[:, 1], friction_J=rows[:, 2],
                   bodies={n: (rows[:, 3 + 2 * j], rows[:, 4 + 2 * j]) for j, n in enumerate(self.body_names)},
                   hot=rows[:, 3 + 2 * nb:c].reshape(len(rows), n_hot, 4))
        if groups >= 0:
            g = rows[:, c + N_SUMS + 7:].reshape(len(rows), groups, 12)
            steps = rows[:, c + N_SUMS + 6]
            out.update(energies=energy_terms(rows[:, c:c + N_SUMS + 3]), momentum=rows[:, c + N_SUMS + 3:c + N_SUMS + 6],
                       reaction=g[:, :, :3], position_sum=g[:, :, 3:6], window_steps=np.round(steps).astype(np.int64),
                       window_time_s=rows[:, 1] - np.where(steps > 0, 0.5 * (steps + 1), 0.0) * self.dt, reaction_mean=g[:, :, 6:9],
                       position_sum_mean=g[:, :, 9:])
        return out

    def trace_rows(self):
        """(rows, columns) array of the rows the last ``advance`` recorded (``set_trace``)."""
        return self.trace.to_numpy()[:self._trace_n]

    def stress_peak(self):
        """Per element the running peak (Pa) of its surface von Mises over the trace rows (``set_trace``)."""
        return self.w_el.to_numpy()[:, 2]

    def set_stress_peak(self, peak):
        """Start the running peaks of ``stress_peak`` at ``peak`` (ne,) Pa."""
        w = self.w_el.to_numpy()
        w[:, 2] = peak
        self.w_el.from_numpy(w)

    def trace_now(self):
        """The trace row of the current state (``set_trace``'s columns)."""
        self._start()
        last = self.trace.shape[0] - 2     # (the last row is the groups' window sums)
        if self.loop == "fused":
            self._fused(0, self.solver.damping_alpha, 0, now_row=last)
        else:
            self.launch(_trace_now, self.scatter, self.fw, self._trace_par(last, self.step, self.time))
        return self.trace.to_numpy()[last]

    def _trace_par(self, row, step, t):
        return ti.Vector([row, step, t, self.dt, self.solver.damping_alpha, *self.trace_layout], ti.f64)

    def _fused(self, n_steps, alpha, trace_every, now_row=None):
        """The fused loop (_run_fused): n_steps steps, trace rows every trace_every (0: none), then with
        ``now_row`` trace row now_row of the state reached (-1: an energy sample)."""
        self.launch(_run_fused, self.scatter, self.fw, ti.Vector(
            [self.time, self.dt, alpha, n_steps, self.step, self.solver.contact_search_every, trace_every,
             *self.trace_layout, float(now_row is not None), -1 if now_row is None else now_row], ti.f64))

    def contact_pressure(self):
        """Nodal contact pressure (Pa), zero away from contact (the VTU point field)."""
        return self.contact_results()["pressure"] if self.contact else np.zeros(self.n_nodes)

    def reaction(self, nodes):
        """Force (N, 3-vector) the supports or prescribed motions exert on node set ``nodes``: internal and
        contact forces minus external loads on those nodes (quasi-static: inertia neglected)."""
        ids = self.mesh.node_set(nodes)
        f = self.internal_forces()
        self.launch(_node_external, self.scatter, self.time)
        f_ext = self.f.to_numpy()[:self.n_nodes]
        self.launch(_clear_forces, self.scatter)   # scatter mode expects a zero buffer before the next element loop
        return (f - f_ext)[ids].sum(axis=0)

    def internal_forces(self):
        """Assembled internal (element + contact) nodal forces (n, 3) at the current positions."""
        self.launch(_forces, self.scatter, ti.Vector([self.dt, 1.0]))
        f = self.f.to_numpy()[:self.n_nodes]
        self.launch(_clear_forces, self.scatter)   # scatter mode expects a zero buffer before the next element loop
        return f

    def element_results(self):
        """Per element: (strain energy of the constant part, hourglass energy, Cauchy stress (3, 3))."""
        from .stress import CAUCHY, ENERGIES, element_rows
        r = element_rows(self)
        return r[:, ENERGIES], r[:, ENERGIES + 1], r[:, CAUCHY:CAUCHY + 9].reshape(-1, 3, 3)

    def energies(self):
        """Energy terms at the current time (J) and the balance error, as a dict."""
        self._start()
        if self.loop == "fused":
            self._fused(0, self.solver.damping_alpha, 0, now_row=-1)
        else:    # (a parallel loop at the kernel's top level: in the fused loop's it would run on one thread)
            self.launch(_sample, self.scatter, self.fw, ti.Vector([self.time, self.dt, self.solver.damping_alpha]))
        e = dict(time_s=self.time, step=self.step, **{k: float(v) for k, v in energy_terms(self.sums.to_numpy()).items()})
        total = sum(e[k] for k in ("kinetic_J", "internal_J", "hourglass_J", "contact_J", "friction_J",
                                   "damping_J", "vehicle_spring_J"))
        if self.energy0 is None:   # (work done before, e.g. by an earlier stage's loads, is not this State's)
            self.energy0 = total - e["external_work_J"]
        e["balance_error_J"] = total - self.energy0 - e["external_work_J"]
        return e

    # ---------------------------------------------------------------- stepping
    def advance(self, n_steps, damping_alpha=None):
        """Advance n_steps time steps. Raises InstabilityError if an element inverts."""
        alpha = self.solver.damping_alpha if damping_alpha is None else damping_alpha
        if n_steps <= 0:
            return
        self._start()
        every, trace = self.solver.contact_search_every, self.trace_every
        if trace and n_steps > self.trace_max:
            raise ValueError(f"advance({n_steps}): set_trace made room for advances of up to {self.trace_max} steps")
        if self.loop == "fused":
            self._fused(n_steps, alpha, trace)
        else:
            ks = self.steps_per_launch     # a launch of ks steps starts at a multiple of ks, so that no search or
            # trace row (every, trace: multiples of ks) falls inside it
            blocks = ks > 1 and (not self.contact or every % ks == 0) and (not trace or trace % ks == 0)
            k = 0
            while k < n_steps:
                t, s = self.time + k * self.dt, self.step + k
                if self.contact and s % every == 0:
                    self.launch(_search_parallel, self.scatter)
                n = ks if blocks and s % ks == 0 and k + ks <= n_steps else 1
                self.launch(_step_parallel, self.scatter, self.fw, n, ti.Vector([t, self.dt, alpha]))
                k += n
                if trace and (s + n) % trace == 0:
                    self.launch(_trace_now, self.scatter, self.fw, self._trace_par(
                        (s + n) // trace - self.step // trace - 1, s + n, t + n * self.dt))
        self._trace_n = (self.step + n_steps) // trace - self.step // trace if trace else 0
        self.step += n_steps
        self.time += n_steps * self.dt
        alarms = self.alarms.to_numpy()
        if alarms[0] >= 0 or alarms[1] > 0:
            self.alarms.from_numpy(np.array([-1, 0]))       # read: cleared for the next advance
        if alarms[1] > 0:
            warnings.warn(f"{alarms[1]} contact node(s) pressed into their segment after a skip within steps "
                          f"{self.step - n_steps}..{self.step} (t <= {self.time:.6g} s): they closed faster than "
                          f"Solver.contact_skip_speed = {self.solver.contact_skip_speed:g} m/s (open_state); raise it",
                          RuntimeWarning)
        bad = int(alarms[0])
        if bad >= 0:
            raise InstabilityError(
                f"element {bad} inverted (det F <= 0) within steps {self.step - n_steps}..{self.step} "
                f"(t <= {self.time:.6g} s): likely causes are a load or prescribed motion too violent for the "
                f"mesh, hourglass modes running away, or a time step too large (dt = {self.dt:.4g} s, stable "
                f"{self.ts.dt_stable:.4g} s)", self.step, self.time)


def energy_terms(s):
    """Energy terms (J) from the sums of an energy sample (_sample's, the last axis: one sample or many)."""
    s = np.asarray(s)
    return dict(kinetic_J=s[..., 0] + s[..., 13], internal_J=s[..., 1], hourglass_J=s[..., 2], contact_J=s[..., 8],
                friction_J=s[..., 9], damping_J=s[..., 5] + s[..., 10] + s[..., 15], vehicle_spring_J=s[..., 14],
                external_work_J=s[..., 3] + s[..., 4] + s[..., 16])


ENERGY_COLUMNS = ("time_s", "step", "kinetic_J", "internal_J", "hourglass_J", "contact_J", "friction_J",
                  "damping_J", "vehicle_spring_J", "external_work_J", "balance_error_J")


def element_stress(st):
    """(Voigt stress (ne, 6): xx, yy, zz, yz, xz, xy in Pa, von Mises (ne,) in Pa) at the element centres."""
    from ..io import von_mises
    _, _, sigma = st.element_results()
    s6 = sigma[:, [0, 1, 2, 1, 0, 0], [0, 1, 2, 2, 2, 1]]
    return s6, von_mises(s6)


def result_fields(st):
    """Point and cell data of the current state for the VTU writer (names and units: README)."""
    from ..io import nodal_average
    s6, vm = element_stress(st)
    point = dict(displacement=st.displacements(), velocity=st.velocities(),
                 von_mises_nodal=nodal_average(st.mesh.hexes, st.n_nodes, vm, st.vol.to_numpy()))
    if st.contact:
        r = st.contact_results()
        state = np.zeros(st.n_nodes, np.int32)
        np.maximum.at(state, r["node"], r["state"])
        shear = np.zeros(st.n_nodes)
        area = st.contact_data["node_area"]
        np.add.at(shear, r["node"], np.linalg.norm(r["ft"], axis=1) * (r["state"] > 0))
        point.update(contact_pressure=r["pressure"], contact_state=state,
                     contact_shear=np.divide(shear, area, out=np.zeros_like(shear), where=area > 0))
    cell = dict(von_mises=vm, stress=s6)
    from .stress import surface_fields  # top/bottom-face stresses (hex8.surface_stress)
    surface_point, surface_cell = surface_fields(st)
    point.update(surface_point)
    cell.update(surface_cell)
    for name, values in st.mesh.cell_data.items():   # e.g. leaf_id, also as point data (leaves share no nodes)
        cell[name] = np.asarray(values)
        nodal = np.zeros(st.n_nodes, dtype=cell[name].dtype)
        nodal[st.mesh.hexes.ravel()] = np.repeat(cell[name], 8)
        point[name] = nodal
    return point, cell


def run(st, duration, out_dir=None, vtu_every=None, progress=True, on_sample=None, label="run", checkpoints=None,
        resume=None):
    """Advance ``duration`` seconds in chunks of Solver.energy_every steps.

    Every chunk: an energy sample (appended to ``out_dir/energy.csv``), the instability checks and
    ``on_sample(st, energies)``; every ``vtu_every`` samples (and at the end) a VTU step under
    ``out_dir/vtu`` with its .pvd index; with ``checkpoints`` (a ``checkpoint.Checkpoints``) a checkpoint
    when one is due and when the run stops early. SIGINT or SIGTERM stop the run cleanly after the current
    chunk (``interrupt.deferred``) with everything written so far kept. ``resume`` (a
    ``checkpoint.Resume``): go on from it, the State restored (the caller restores its own records).
    Progress bar: simulated time and ETA. Returns (status, last energies), status 'done' or 'interrupted';
    an unstable run raises InstabilityError after closing its files.
    """
    from tqdm import tqdm

    from .. import interrupt
    from ..io import CSVAppender, VTUSeries

    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration={duration!r}: must be > 0 s")
    loop = dict(done=0, samples=0, peak=0.0, energy_csv=None, vtu=[])
    if resume is not None:
        st.restore(*resume.part("state"))
        loop = resume.part("loop")[0]
    n_total = int(round(duration / st.dt))      # (after a restore: the checkpoint's time step)
    chunk = st.solver.energy_every
    csv = vtu = None
    if out_dir is not None:
        import pathlib
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv = CSVAppender(out / "energy.csv", ENERGY_COLUMNS, at=loop["energy_csv"])
        if vtu_every:
            vtu = VTUSeries(out / "vtu", st.mesh.points, st.mesh.hexes, entries=loop["vtu"])
    bar = tqdm(total=n_total, initial=loop["done"], desc=label, unit="step", disable=not progress,
               dynamic_ncols=True, mininterval=1.0)
    status, done, samples, peak = "done", loop["done"], loop["samples"], loop["peak"]

    def write_checkpoint():
        checkpoints.write(state=st.checkpoint(), loop=(dict(
            total=n_total, done=done, samples=samples, peak=peak, energy_csv=csv.tell() if csv else None,
            vtu=vtu.entries if vtu else []), {}))

    # a resumed State goes straight on: an energy sample moves its contact projections (warm starts)
    e = st.energies() if resume is None else None
    with interrupt.deferred():
        try:
            if resume is None:
                if csv:
                    csv.append({k: e[k] for k in ENERGY_COLUMNS})
                if vtu:
                    vtu.write(st.time, *result_fields(st))
            while done < n_total and interrupt.requested is None:
                n = min(chunk, n_total - done)
                st.advance(n)
                done += n
                samples += 1
                e = st.energies()
                peak = max(peak, e["kinetic_J"] + e["internal_J"] + e["hourglass_J"], abs(e["external_work_J"]))
                _check_stable(st, e, peak)
                if csv:
                    csv.append({k: e[k] for k in ENERGY_COLUMNS})
                if vtu and (samples % vtu_every == 0 or done == n_total):
                    vtu.write(st.time, *result_fields(st))
                if on_sample:
                    on_sample(st, e)
                bar.update(n)
                bar.set_postfix_str(f"t = {st.time:.4g} of {duration:.4g} s", refresh=False)
                if checkpoints and checkpoints.due():
                    write_checkpoint()
            if done < n_total:
                status = "interrupted"
                if checkpoints:
                    write_checkpoint()
        finally:
            bar.close()
            if csv:
                csv.close()
            if vtu:
                vtu.close()
    e = e or st.energies()
    if status == "interrupted":
        print(f"{label}: stopped at step {st.step}, t = {st.time:.6g} s; output so far is kept"
              + (f", checkpoint {checkpoints.path}" if checkpoints else ""), file=sys.stderr)
    return status, e


def _check_stable(st, e, peak):
    """Stop on non-finite energy or energy created without input (balance error > +5 % of the peak)."""
    when = f"at step {st.step}, t = {st.time:.6g} s"
    if not all(math.isfinite(e[k]) for k in ("kinetic_J", "internal_J", "hourglass_J")):
        raise InstabilityError(f"non-finite energy {when}: the time step (dt = {st.dt:.4g} s, stable "
                               f"{st.ts.dt_stable:.4g} s) or a runaway load is the likely cause", st.step, st.time)
    strain = e["internal_J"] + e["hourglass_J"]
    if peak > 0 and e["balance_error_J"] > 0.05 * peak:
        hg = e["hourglass_J"] / strain if strain > 0 else 0.0
        raise InstabilityError(
            f"energy grows without input {when}: balance error {e['balance_error_J']:.4g} J is "
            f"{e['balance_error_J'] / peak:.1%} of the peak energy; likely causes: the time step (dt = {st.dt:.4g} s, "
            f"stable {st.ts.dt_stable:.4g} s), contact penetration (contact energy {e['contact_J']:.3g} J) or "
            f"hourglass modes (hourglass energy {hg:.0%} of the strain energy; expected ~1/n^2 with n elements "
            f"through a thickness)", st.step, st.time)


def relax(st, tol=1e-8, max_steps=2_000_000, chunk=None, on_sample=None, force_tol=1e-5):
    """Dynamic relaxation to static equilibrium (Underwood's adaptive mass-proportional damping).

    Damping alpha = 2 omega, omega^2 the Rayleigh quotient u.f_int / u.M.u of the current displacement
    (critical damping of the mode it resembles, the lowest one for a static deflection). Stops when the
    kinetic energy is below ``tol`` times the strain energy AND the out-of-balance force on the free
    components is below ``force_tol`` times the internal force (RMS; an overdamped creep has little
    kinetic energy long before it is in balance), after the last load curve has ended. Returns the last
    energy sample with ``residual_kinetic_ratio`` and ``residual_force_ratio``; raises RuntimeError if it
    has not converged within ``max_steps``.
    """
    chunk = chunk or st.solver.energy_every
    t_loads = max([c.times[-1] for c in loads_mod.compile_loads(st.mesh, st.loads)["curves"]] + [0.0])
    alpha, done = 0.0, 0
    while done < max_steps:
        st.advance(chunk, damping_alpha=alpha)
        done += chunk
        e = st.energies()
        if on_sample:
            on_sample(st, e)
        s = st.sums.to_numpy()
        if s[7] > 0 and s[6] > 0:
            alpha = 2.0 * math.sqrt(s[6] / s[7])
        strain = e["internal_J"] + e["hourglass_J"] + e["contact_J"]
        ke_ratio = e["kinetic_J"] / strain if strain > 0 else math.inf
        f_ratio = math.sqrt(s[11] / s[12]) if s[12] > 0 else math.inf
        if st.time > t_loads and ke_ratio < tol and f_ratio < force_tol and done > 2 * chunk:
            e["residual_kinetic_ratio"], e["residual_force_ratio"] = ke_ratio, f_ratio
            return e
    raise RuntimeError(f"relax: no equilibrium after {done} steps (t = {st.time:.4g} s): kinetic / strain "
                       f"energy = {ke_ratio:.3g} (tol {tol:g}), out-of-balance / internal force = {f_ratio:.3g} "
                       f"(tol {force_tol:g})")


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
def gathered_force(st: ti.template(), scatter: ti.template(), i):
    """Assembled internal + contact force of node i: its force row plus its extra rows (assembly_parts)."""
    fi = st.f[i]
    if ti.static(scatter >= 2):
        for k in range(st.inc_ptr[i], st.inc_ptr[i + 1]):
            fi += st.f[st.inc[k]]
    return fi


@ti.func
def node_force(st: ti.template(), scatter: ti.template(), i):
    """gathered_force of node i; clears its rows for the next step."""
    fi = gathered_force(st, scatter, i)
    st.f[i] = ti.Vector.zero(ti.f64, 3)
    if ti.static(scatter >= 2):
        for k in range(st.inc_ptr[i], st.inc_ptr[i + 1]):
            st.f[st.inc[k]] = ti.Vector.zero(ti.f64, 3)
    return fi


@ti.func
def component(vec, c):
    """vec[c] for a run-time component index c."""
    out = 0.0
    for d in ti.static(range(3)):
        if d == c:
            out = vec[d]
    return out


@ti.func
def body_own_force(st: ti.template(), b, t):
    """Gravity on body b's own mass plus its force curve (N, along its component)."""
    par = st.rb_par[b]
    g = component(st.gravity, ti.cast(par[2], ti.i32)) * curve_value(st, st.curve_ids[0], t)
    return par[0] * g + par[1] * curve_value(st, ti.cast(par[3], ti.i32), t)


@ti.func
def end_motion(st: ti.template(), end, t, dt):
    """(u, v) of a spring-damper end: a body (half-step v), the road (v over the last step) or ground."""
    u, v = 0.0, 0.0
    if end >= 0:
        u, v = st.rb[end][0], st.rb[end][1]
    elif end == -2 and st.curve_ids[1] >= 0:
        u = curve_value(st, st.curve_ids[1], t)
        v = (u - curve_value(st, st.curve_ids[1], t - dt)) / dt
    return u, v


@ti.func
def spring_damper(st: ti.template(), s, t, dt):
    """(P, v_a, v_b, end a, end b) of spring-damper s: compression P = preload - k (u_b - u_a) - c (v_b - v_a)."""
    sd = st.sd[s]
    a, b = ti.cast(sd[0], ti.i32), ti.cast(sd[1], ti.i32)
    ua, va = end_motion(st, a, t, dt)
    ub, vb = end_motion(st, b, t, dt)
    return sd[4] - sd[2] * (ub - ua) - sd[3] * (vb - va), va, vb, a, b, ub - ua


@ti.func
def body_forces(st: ti.template(), scatter: ti.template(), fw: ti.template(), t, dt, commit):
    """Net force on every rigid body at time t into rb[:, 2]: its linked nodes' external minus internal
    forces, its own forces and the spring-dampers. commit = 1 (in a step) accumulates their work in
    sums[N_SUMS:]: spring-damper dissipation, road input."""
    ti.loop_config(serialize=True)   # a few bodies / links: a thread-pool dispatch costs more
    for b in range(st.rb.shape[0]):
        st.rb[b][2] = body_own_force(st, b, t)
    ti.loop_config(serialize=True)   # a few bodies / links: a thread-pool dispatch costs more
    for k in range(st.link.shape[0]):
        i, b = st.link[k][0], st.link[k][1]
        if b >= 0:
            f = external_force(st, i, t) - gathered_force(st, scatter, i)
            st.rb[b][2] += component(f, ti.cast(st.rb_par[b][2], ti.i32))
    if ti.static(fw > 1):    # one-node fibres add nothing to a body beyond their node's force (the links')
        for f in range(st.fib.shape[0]):
            b, force = fibre_body_force(st, scatter, fw, f, t, dt)
            if b >= 0:
                st.rb[b][2] += force
    ti.loop_config(serialize=True)   # a few bodies / links: a thread-pool dispatch costs more
    for s in range(st.sd.shape[0]):
        P, va, vb, a, b, _ = spring_damper(st, s, t, dt)
        if b >= 0:
            st.rb[b][2] += P
        if a >= 0:
            st.rb[a][2] -= P
        if commit:
            st.sums[N_SUMS + 0] += st.sd[s][3] * (vb - va) ** 2 * dt
            if a == -2:
                st.sums[N_SUMS + 1] += P * va * dt
            if b == -2:
                st.sums[N_SUMS + 1] -= P * vb * dt


@ti.func
def bodies_step(st: ti.template(), scatter: ti.template(), fw: ti.template(), t, dt, alpha):
    """Rigid bodies from t to t + dt: body_forces, then the central-difference update (the linked nodes
    take the new velocity in fibre_update); body damping and own-force work into sums[N_SUMS:]."""
    body_forces(st, scatter, fw, t, dt, 1)
    h = 0.5 * alpha * dt
    ti.loop_config(serialize=True)   # a few bodies / links: a thread-pool dispatch costs more
    for b in range(st.rb.shape[0]):
        vo = st.rb[b][1]
        vn = ((1.0 - h) * vo + dt * st.rb[b][2] / st.rb_par[b][4]) / (1.0 + h)
        vbar = 0.5 * (vo + vn)
        st.sums[N_SUMS + 0] += alpha * st.rb_par[b][0] * vbar * vbar * dt
        st.sums[N_SUMS + 2] += body_own_force(st, b, t) * vbar * dt
        st.rb[b][1] = vn
        st.rb[b][0] += dt * vn


@ti.func
def gravity_at(st: ti.template(), t):
    """The Gravity load's acceleration at time t (its g times its curve)."""
    return st.gravity * curve_value(st, st.curve_ids[0], t)


@ti.func
def external_force(st: ti.template(), i, t):
    fi = st.m[i] * gravity_at(st, t)
    for c in ti.static(range(3)):
        fi[c] += st.load_scale[i][c] * curve_value(st, st.load_curve[i][c], t)
    return fi


@ti.func
def prescribed_velocity(st: ti.template(), i, c, t, dt):
    """v_{n+1/2} of component c of node i, held or driven (bc kind 1: displacement curve, 2: velocity)."""
    vn = 0.0
    if st.bc_kind[i][c] == 1:
        xn = st.X[i][c] + st.bc_scale[i][c] * curve_value(st, st.bc_curve[i][c], t + dt)
        vn = (xn - st.x[i][c]) / dt
    else:
        vn = st.bc_scale[i][c] * curve_value(st, st.bc_curve[i][c], t + 0.5 * dt)
    return vn


@ti.func
def fibre_solve(r, inv, c, s_c, fw: ti.template()):
    """Accelerations of the free nodes of a fibre's component c: (m_k + beta) a_k - beta / n sum_all a = r_k,
    given the sum s_c of the other nodes' accelerations, from the fibre's M*^-1 (fib_inv, State._free_fibres:
    inv = 1 / (m + beta) on the free nodes, 0 on the others): a = inv (r + c_c (sum(inv r) + s_c)). With
    beta = 0 this is a = r / m."""
    g = 0.0
    for a in ti.static(range(fw)):
        g += inv[a, c] * r[a]
    acc = ti.Vector.zero(ti.f64, fw)
    for a in ti.static(range(fw)):
        acc[a] = inv[a, c] * (r[a] + inv[FMAX, c] * (g + s_c))
    return acc


@ti.func
def fibre_forces(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, clear: ti.template()):
    """Node ids, count, masses, f_ext - f_int (fw x 3) and f_ext of fibre f's nodes at time t
    (clear: take the forces with node_force, which empties the scatter buffer, else gathered_force)."""
    ids = st.fib[f]
    n = 0
    m = ti.Vector.zero(ti.f64, fw)
    r = ti.Matrix.zero(ti.f64, fw, 3)
    fx = ti.Matrix.zero(ti.f64, fw, 3)
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            n += 1
            m[a] = st.m[i]
            fe = external_force(st, i, t)
            fi = ti.Vector.zero(ti.f64, 3)
            if ti.static(clear):
                fi = node_force(st, scatter, i)
            else:
                fi = gathered_force(st, scatter, i)
            for c in ti.static(range(3)):
                r[a, c] = fe[c] - fi[c]
                fx[a, c] = fe[c]
    return ids, n, m, r, fx


@ti.func
def trace_group_sums(st: ti.template(), fw: ti.template(), ids, r):
    """The traced node groups' window sums (set_trace) of a fibre's nodes before their update: the
    reactions f_int - f_ext (r = f_ext - f_int) and the positions."""
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            g = st.trace_grp[i]
            if g >= 0:
                acc = st.trace.shape[0] - 1
                for c in ti.static(range(3)):
                    st.trace[acc, 1 + 6 * g + c] -= r[a, c]
                    st.trace[acc, 4 + 6 * g + c] += st.x[i][c]


@ti.func
def move_fibre_nodes(st: ti.template(), fw: ti.template(), ids, Vn, dt):
    """A fibre's new velocities Vn (fw x 3) into v, and x += dt v, with plain adds: a node is one fibre's
    (+= in a parallel loop would be three atomics: 0.9x the whole parallel step at 1e5 elements)."""
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            vi = ti.Vector([Vn[a, 0], Vn[a, 1], Vn[a, 2]])
            st.v[i] = vi
            st.x[i] = st.x[i] + dt * vi


@ti.func
def fibre_update(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, dt, alpha, fg):
    """Central-difference update of fibre f's nodes from t to t + dt: fibre_update_free for a fibre whose
    nodes are all free and unloaded (State._free_fibres), else fibre_update_general. fg = gravity_at(st, t),
    which a serial caller takes once a step (the compiler cannot hoist the curve's lookup past the stores)."""
    if st.fib_par[f][4] > 0.0:
        fibre_update_free(st, scatter, fw, f, t, dt, alpha, fg)
    else:
        fibre_update_general(st, scatter, fw, f, t, dt, alpha)


@ti.func
def fibre_update_free(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, dt, alpha, fg):
    """fibre_update_general's update of a free, unloaded and untraced fibre (State._free_fibres,
    State._mark_traced_fibres), with its M*^-1 taken from fib_inv: per component a = inv (r + c sum(inv r)),
    no divisions and no branches on the nodes' kinds. The fibre's work goes into its first node's external
    (and damping) accumulator, as only their sums are read: fewer stores, each of which makes the compiler
    reload the arrays' addresses (it cannot rule out aliasing)."""
    ids, inv = st.fib[f], st.fib_inv[f]
    h = 0.5 * alpha * dt
    c_v, c_a = (1.0 - h) / (1.0 + h), dt / (1.0 + h)
    r, fx, Vo = ti.Matrix.zero(ti.f64, fw, 3), ti.Matrix.zero(ti.f64, fw, 3), ti.Matrix.zero(ti.f64, fw, 3)
    m = ti.Vector.zero(ti.f64, fw)
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            m[a] = st.m[i]
            fi, vi = node_force(st, scatter, i), st.v[i]
            for c in ti.static(range(3)):
                fx[a, c] = m[a] * fg[c]
                r[a, c] = fx[a, c] - fi[c]
                Vo[a, c] = vi[c]
    Vn = ti.Matrix.zero(ti.f64, fw, 3)
    w_ext = 0.0
    for c in ti.static(range(3)):
        s = 0.0
        for a in ti.static(range(fw)):      # padding slots: inv = r = 0
            s += inv[a, c] * r[a, c]
        for a in ti.static(range(fw)):
            Vn[a, c] = c_v * Vo[a, c] + c_a * inv[a, c] * (r[a, c] + inv[FMAX, c] * s)
            w_ext += fx[a, c] * (Vo[a, c] + Vn[a, c])
    move_fibre_nodes(st, fw, ids, Vn, dt)
    i0 = ids[0]
    st.w_node[i0][0] = st.w_node[i0][0] + 0.5 * dt * w_ext
    if alpha > 0.0:    # the damping's dissipation alpha vbar^T M* vbar (padding: m = vbar = 0)
        w_damp = 0.0
        n = 0
        for a in ti.static(range(fw)):
            if ids[a] >= 0:
                n += 1
        for c in ti.static(range(3)):
            qd, qs = 0.0, 0.0
            for a in ti.static(range(fw)):
                vbar = 0.5 * (Vo[a, c] + Vn[a, c])
                qd += (m[a] + st.fib_par[f][c]) * vbar * vbar
                qs += vbar
            w_damp += alpha * (qd - st.fib_par[f][c] / n * qs * qs) * dt
        st.w_node[i0][2] = st.w_node[i0][2] + w_damp


@ti.func
def fibre_update_general(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, dt, alpha):
    """Central-difference update of fibre f's nodes from t to t + dt, with the work it implies.

    Per component c the fibre's mass is M*_c = diag(m + beta_c) - beta_c / n 1 1^T (mass_scaling; a
    one-node fibre or beta = 0 is the lumped mass). Held and driven components follow their curves,
    linked ones their rigid body (advanced by bodies_step); the free ones take the undamped
    accelerations a = M*^-1 (f_ext - f_int) given the others' (fibre_solve) and the mid-point damping
    update v_{n+1/2} = ((1 - h) v + dt a) / (1 + h), h = alpha dt / 2: damping alpha M* v, dissipating
    alpha vbar^T M* vbar over the free and linked nodes.
    """
    ids, n, m, r, fx = fibre_forces(st, scatter, fw, f, t, True)
    trace_group_sums(st, fw, ids, r)
    # the nodes' velocities and bc kinds are read at once and the new velocities written at the end: an
    # access after a store reloads the array's address (the compiler cannot rule out aliasing)
    Vo, Vn = ti.Matrix.zero(ti.f64, fw, 3), ti.Matrix.zero(ti.f64, fw, 3)
    K = ti.Matrix.zero(ti.i32, fw, 3)
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            vi, ki = st.v[i], st.bc_kind[i]
            for c in ti.static(range(3)):
                Vo[a, c], K[a, c] = vi[c], ki[c]
    par, inv = st.fib_par[f], st.fib_inv[f]
    h = 0.5 * alpha * dt
    # step constants (hoisted out of the fibre loop by the compiler): products, not divisions, per node
    idt, c_v, c_a = 1.0 / dt, (1.0 - h) / (1.0 + h), dt / (1.0 + h)
    W = ti.Matrix.zero(ti.f64, fw, 3)        # per node: external, prescribed-motion and damping work
    for c in ti.static(range(3)):
        beta = par[c]
        q = beta / n
        vo = ti.Vector.zero(ti.f64, fw)
        vn = ti.Vector.zero(ti.f64, fw)
        rc = ti.Vector.zero(ti.f64, fw)
        kind = ti.Vector.zero(ti.i32, fw)
        free = ti.Vector.zero(ti.i32, fw)
        s_c = 0.0
        for a in ti.static(range(fw)):
            i = ids[a]
            if i >= 0:
                vo[a] = Vo[a, c]
                rc[a] = r[a, c]
                kind[a] = K[a, c]
                if kind[a] == 0:
                    free[a] = 1
                elif kind[a] == 3:     # the body's undamped acceleration (bodies_step solved with it)
                    b = st.bc_curve[i][c]
                    vn[a] = st.rb[b][1]
                    s_c += st.rb[b][2] / st.rb_par[b][4]
                else:
                    vn[a] = prescribed_velocity(st, i, c, t, dt)
                    s_c += (vn[a] - vo[a]) * idt
        acc = fibre_solve(rc, inv, c, s_c, fw)
        s_all = 0.0
        for a in ti.static(range(fw)):
            if free[a]:
                vn[a] = c_v * vo[a] + c_a * acc[a]
            s_all += (vn[a] - vo[a]) * idt
        qd, qs = 0.0, 0.0
        for a in ti.static(range(fw)):
            i = ids[a]
            if i >= 0:
                vbar = 0.5 * (vo[a] + vn[a])
                W[a, 0] += fx[a, c] * vbar * dt
                if kind[a] == 1 or kind[a] == 2:   # work of the reaction that enforces the prescribed motion
                    # (a link's reaction is internal to the node + body system: the body's balance holds it)
                    react = (m[a] + beta) * (vn[a] - vo[a]) * idt - q * s_all - rc[a]
                    W[a, 1] += (react + alpha * m[a] * vbar) * vbar * dt
                    W[a, 2] += alpha * m[a] * vbar * vbar * dt
                else:
                    qd += (m[a] + beta) * vbar * vbar
                    qs += vbar
                Vn[a, c] = vn[a]
        W[0, 2] += alpha * (qd - q * qs * qs) * dt
    move_fibre_nodes(st, fw, ids, Vn, dt)
    for a in ti.static(range(fw)):
        i = ids[a]
        if i >= 0:
            st.w_node[i] = st.w_node[i] + ti.Vector([W[a, 0], W[a, 1], W[a, 2]])   # plain adds, as below


@ti.func
def fibre_kinetic(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, dt, alpha, back: ti.template()):
    """Fibre f at time t: with back, store v_{-1/2} = v_0 - dt/2 a_0 on the free components (the
    central-difference start; the other nodes' accelerations taken as 0); else return its kinetic energy
    1/2 v^T M* v with the full-step velocities v_n = v_{n-1/2} + dt/2 (a_n - alpha v) on free components."""
    ids, n, m, r, fx = fibre_forces(st, scatter, fw, f, t, back)
    par, inv = st.fib_par[f], st.fib_inv[f]
    ke = 0.0
    for c in ti.static(range(3)):
        beta = par[c]
        v = ti.Vector.zero(ti.f64, fw)
        rc = ti.Vector.zero(ti.f64, fw)
        free = ti.Vector.zero(ti.i32, fw)
        for a in ti.static(range(fw)):
            i = ids[a]
            if i >= 0:
                v[a] = st.v[i][c]
                rc[a] = r[a, c]
                if st.bc_kind[i][c] == 0:
                    free[a] = 1
        acc = fibre_solve(rc, inv, c, 0.0, fw)
        qd, qs = 0.0, 0.0
        for a in ti.static(range(fw)):
            i = ids[a]
            if i >= 0:
                if ti.static(back):
                    if free[a]:
                        st.v[i][c] -= 0.5 * dt * acc[a]
                else:
                    if free[a]:
                        v[a] += 0.5 * dt * (acc[a] - alpha * v[a])
                    qd += (m[a] + beta) * v[a] * v[a]
                    qs += v[a]
        ke += 0.5 * (qd - beta / n * qs * qs)
    return ke


@ti.func
def fibre_body_force(st: ti.template(), scatter: ti.template(), fw: ti.template(), f, t, dt):
    """(body, force) that fibre f's free and driven nodes add to the rigid body its linked nodes follow:
    beta / n n_L (S_P + G) / (1 - qH) = n_L c (S_P + G) (Schur complement of the fibre's M*, G = sum_free r /
    (m + beta), S_P the driven nodes' accelerations, c = beta / (n (1 - qH)) from fib_inv; the matching inertia
    is in rb_par, see State._fibres)."""
    b = ti.cast(st.fib_par[f][3], ti.i32) - 1
    force = 0.0
    if b >= 0:
        ids, n, m, r, fx = fibre_forces(st, scatter, fw, f, t, False)
        inv = st.fib_inv[f]
        for c in ti.static(range(3)):
            if c == ti.cast(st.rb_par[b][2], ti.i32):
                g, s_p, n_l = 0.0, 0.0, 0
                for a in ti.static(range(fw)):
                    i = ids[a]
                    if i >= 0:
                        kind = st.bc_kind[i][c]
                        g += inv[a, c] * r[a, c]          # (inv = 0 on the held, driven and linked nodes)
                        if kind == 3:
                            n_l += 1
                        elif kind != 0:
                            s_p += (prescribed_velocity(st, i, c, t, dt) - st.v[i][c]) / dt
                force = n_l * inv[FMAX, c] * (s_p + g)
    return b, force


@ti.func
def element_force_at(st: ti.template(), scatter: ti.template(), checked: ti.template(), energy: ti.template(), e):
    """Element e's forces (element_pass); checked: flag it if inverted; energy: add its strain and hourglass
    energies to sums[1], sums[2] (an energy sample)."""
    det, wi, wh = hex8.element_force(st, e, scatter)
    if ti.static(checked):
        if det <= 0.0:
            st.alarms[0] = e
    if ti.static(energy):
        st.sums[1] += wi
        st.sums[2] += wh


@ti.func
def contact_search(st: ti.template()):
    """Bucket-sort the master segments into the grid (counting sort), then search every slave node."""
    for c in range(st.grid_cursor.shape[0]):
        st.grid_cursor[c] = 0
    for s in range(st.seg_nodes.shape[0]):
        ti.atomic_add(st.grid_cursor[cell_id(st, cell_of(st, segment_centroid(st, s)))], 1)
    ti.loop_config(serialize=True)
    for c in range(st.grid_cursor.shape[0]):
        if c == 0:
            st.grid_start[0] = 0
        st.grid_start[c + 1] = st.grid_start[c] + st.grid_cursor[c]
        st.grid_cursor[c] = st.grid_start[c]
    for s in range(st.seg_nodes.shape[0]):
        j = ti.atomic_add(st.grid_cursor[cell_id(st, cell_of(st, segment_centroid(st, s)))], 1)
        st.grid_segs[j] = s
    for k in range(st.sl_node.shape[0]):
        search_slave(st, k)


@ti.func
def trace_row(st: ti.template(), scatter: ti.template(), fw: ti.template(), row, step, t, dt, alpha, n_hot, groups):
    """Trace row ``row`` (State.set_trace) after step ``step`` at time t: n_hot hot-spot elements, and with
    groups >= 0 an energy sample with the momentum and the node groups' reactions and position sums. Row -1:
    the energy sample alone, into st.sums (State.energies; one call site of sample_sums: each copy costs
    seconds of Taichi's front end and compile in every process)."""
    nb = st.rb.shape[0]
    if row >= 0:
        st.trace[row, 0] = ti.cast(step, ti.f64)
        st.trace[row, 1] = t
        w = 0.0
        ti.loop_config(serialize=True)          # one summation order: the row is deterministic
        for k in range(st.sl_work.shape[0]):
            w += st.sl_work[k][0]
        st.trace[row, 2] = w
        ti.loop_config(serialize=True)
        for b in range(nb):
            st.trace[row, 3 + 2 * b] = st.rb[b][0]
            st.trace[row, 4 + 2 * b] = st.rb[b][1]
        if n_hot > 0:
            ne = st.conn.shape[0]
            ti.loop_config(serialize=True)      # every element's peak, then the hot spots: one copy of the element
            for k in range(ne + n_hot):
                e = k
                if k >= ne:
                    e = st.trace_el[k - ne]
                s = hex8.surface_stress(st, e)
                if k < ne:
                    st.w_el[e][2] = ti.max(st.w_el[e][2], s[12], s[13])
                else:
                    for c in ti.static(range(4)):
                        st.trace[row, 3 + 2 * nb + 4 * (k - ne) + c] = s[hex8.SURFACE_HOT[c]]
    if row < 0 or groups >= 0:
        c0 = 3 + 2 * nb + 4 * n_hot
        if row >= 0:
            ti.loop_config(serialize=True)
            for k in range(N_SUMS + 7 + 12 * groups):
                st.trace[row, c0 + k] = 0.0
        sample_sums(st, scatter, fw, t, dt, alpha, row, c0 + N_SUMS + 3)
        if row >= 0:
            ti.loop_config(serialize=True)
            for k in range(N_SUMS + 3):
                st.trace[row, c0 + k] = st.sums[k]
            acc = st.trace.shape[0] - 1
            n_win = step - ti.cast(st.trace[acc, 0], ti.i32)
            st.trace[row, c0 + N_SUMS + 6] = ti.cast(n_win, ti.f64)
            ti.loop_config(serialize=True)
            for k in range(6 * groups):
                g, c = k // 6, k % 6
                mean = st.trace[row, c0 + N_SUMS + 7 + 12 * g + c]      # no window: the state's own
                if n_win > 0:
                    mean = st.trace[acc, 1 + k] / n_win
                st.trace[row, c0 + N_SUMS + 13 + 12 * g + c] = mean
                st.trace[acc, 1 + k] = 0.0
            st.trace[acc, 0] = ti.cast(step, ti.f64)


@ti.kernel
def _trace_now(st: Pack, scatter: ti.template(), fw: ti.template(), par: ti.types.vector(7, ti.f64)):
    """par = row, step, t, dt, alpha, hot-spot elements, node groups (State._trace_par)."""
    trace_row(st, scatter, fw, ti.cast(par[0], ti.i32), ti.cast(par[1], ti.i32), par[2], par[3], par[4],
              ti.cast(par[5], ti.i32), ti.cast(par[6], ti.i32))


@ti.kernel
def _run_fused(st: Pack, scatter: ti.template(), fw: ti.template(), par: ti.types.vector(11, ti.f64)):
    """par = t0, dt, alpha, n_steps, step0, search_every, trace_every (0: none), the trace's hot-spot elements
    and node groups (State.trace_layout), now (1: after the steps, trace row par[10] of the state they end at,
    or with row -1 an energy sample; 0: none), that row; the counts exact in f64 (one vector: an x64 kernel
    takes at most 64 argument slots, an array or a vector one each, and the pack has most of them). The row
    of ``now`` shares the step loop's call of trace_row: the fused loop then needs no kernel of its own for
    trace_now and energies, whose copies of the element and the energy sample would each cost seconds of
    Taichi's front end in every process and of compiling on an empty cache."""
    t0, dt, alpha = par[0], par[1], par[2]
    n_steps, step0, search_every, trace_every = (ti.cast(par[3], ti.i32), ti.cast(par[4], ti.i32),
                                                 ti.cast(par[5], ti.i32), ti.cast(par[6], ti.i32))
    n_hot, groups = ti.cast(par[7], ti.i32), ti.cast(par[8], ti.i32)
    now, now_row = ti.cast(par[9], ti.i32), ti.cast(par[10], ti.i32)
    ti.loop_config(serialize=True)
    for s in range(n_steps + now):
        t = t0 + s * dt
        row, step, t_row, traced = now_row, step0 + n_steps, t, s == n_steps    # the pass after the steps
        if s < n_steps:
            element_pass(st, scatter, True, False)
            if (step0 + s) % search_every == 0:
                contact_search(st)
            for k in range(st.sl_node.shape[0]):
                contact_force(st, k, dt, 1)
            bodies_step(st, scatter, fw, t, dt, alpha)
            fg = gravity_at(st, t)
            for f in range(st.fib.shape[0]):
                fibre_update(st, scatter, fw, f, t, dt, alpha, fg)
            step, t_row, traced = step0 + s + 1, t + dt, False
            if trace_every > 0:
                traced = (step0 + s + 1) % trace_every == 0
                row = (step0 + s + 1) // trace_every - step0 // trace_every - 1
        if traced:
            trace_row(st, scatter, fw, row, step, t_row, dt, alpha, n_hot, groups)


@ti.func
def element_pass(st: ti.template(), scatter: ti.template(), checked: ti.template(), energy: ti.template()):
    """Every element's forces into the force rows (checked: an inverted element is flagged for the step
    loop; energy: the energies summed, element_force_at), a parallel loop where called at a kernel's top
    level: over the elements (scatter = 1), or over P = scatter contiguous parts (assembly_parts), each one
    iteration in PART_GRAIN so that Taichi gives the parts to different threads."""
    if ti.static(scatter >= 2):
        ne = st.conn.shape[0]
        for t in range(scatter * PART_GRAIN):
            if t % PART_GRAIN == 0:
                p = t // PART_GRAIN
                for e in range(p * ne // scatter, (p + 1) * ne // scatter):
                    element_force_at(st, scatter, checked, energy, e)
    else:
        for e in range(st.conn.shape[0]):
            element_force_at(st, scatter, checked, energy, e)


@ti.func
def all_forces(st: ti.template(), scatter: ti.template(), dt, commit):
    """Element (inverted ones flagged) and contact forces, two parallel loops where called at a kernel's top
    level."""
    element_pass(st, scatter, True, False)
    for k in range(st.sl_node.shape[0]):
        contact_force(st, k, dt, commit)


@ti.kernel
def _forces(st: Pack, scatter: ti.template(), par: ti.types.vector(2, ti.f64)):
    """Element and contact forces at the current state (contact not committed), par = dt, gather: 0 leaves
    them in the scatter buffer (the central-difference start), 1 puts every node's assembled force into its
    row st.f[i] (State.internal_forces; a serial loop, as it is inside a branch). One kernel for both: each
    copy of the element costs a process seconds of Taichi's front end and of compiling on an empty cache."""
    all_forces(st, scatter, par[0], 0)
    if par[1] > 0.0:
        for i in range(st.x.shape[0]):
            st.f[i] = node_force(st, scatter, i)


@ti.kernel
def _contact_gaps(st: Pack, scatter: ti.template()):
    for k in range(st.sl_node.shape[0]):
        contact_gap(st, k)


@ti.kernel
def _search_parallel(st: Pack, scatter: ti.template()):
    contact_search(st)


@ti.kernel
def _step_parallel(st: Pack, scatter: ti.template(), fw: ti.template(), n: ti.template(),
                   tda: ti.types.vector(3, ti.f64)):
    """n steps of the parallel loop from t = tda[0] (dt, damping alpha) in one launch: every loop at the
    kernel's top level is a parallel task of its own, run in order (per step: element and contact forces, the
    rigid bodies, the nodes). A launch with the State's pack costs ~0.1-0.2 ms of Python prepared (fe.launch),
    ~0.6 through Taichi's call; each step more in a launch is another copy of the step to compile."""
    for k in ti.static(range(n)):
        t = tda[0] + k * tda[1]
        all_forces(st, scatter, tda[1], 1)
        bodies_step(st, scatter, fw, t, tda[1], tda[2])
        for f in range(st.fib.shape[0]):
            fibre_update(st, scatter, fw, f, t, tda[1], tda[2], gravity_at(st, t))


@ti.kernel
def _clear_forces(st: Pack, scatter: ti.template()):
    """Zero the nodal force buffer (ndarray.fill would build a new kernel at every call, ~10 ms)."""
    for i in range(st.f.shape[0]):
        st.f[i] = ti.Vector.zero(ti.f64, 3)


@ti.kernel
def _node_external(st: Pack, scatter: ti.template(), t: ti.f64):
    for i in range(st.x.shape[0]):
        st.f[i] = external_force(st, i, t)


@ti.kernel
def _half_step_back(st: Pack, scatter: ti.template(), fw: ti.template(), td: ti.types.vector(2, ti.f64)):
    for f in range(st.fib.shape[0]):
        fibre_kinetic(st, scatter, fw, f, td[0], td[1], 0.0, True)


@ti.func
def sample_sums(st: ti.template(), scatter: ti.template(), fw: ti.template(), t, dt, alpha, row, cm):
    """sums = [KE, W_int, W_hg, W_ext, W_prescribed, W_damp, u.f_int, u.M.u, W_contact (stored),
    W_friction, W_contact_damping, |out-of-balance force|^2 on free components, |f_int|^2, rigid-body
    kinetic energy (own masses), spring-damper stored energy, their dissipation, their input work]; with
    row >= 0 also into trace row ``row`` from column cm: the momentum sum m v, then per node group
    (trace_grp) its reaction f_int - f_ext and the sum of its positions (12 columns a group)."""
    for k in range(N_SUMS):
        st.sums[k] = 0.0
    element_pass(st, scatter, False, True)      # forces and sums[1], sums[2] (the strain energies)
    for k in range(st.sl_node.shape[0]):
        contact_force(st, k, dt, 0)
        st.sums[8] += contact_energy(st, k)
        st.sums[9] += st.sl_work[k][0]
        st.sums[10] += st.sl_work[k][1]
    body_forces(st, scatter, fw, t, dt, 0)   # before the node loop clears the scatter buffer
    for f in range(st.fib.shape[0]):
        st.sums[0] += fibre_kinetic(st, scatter, fw, f, t, dt, alpha, False)
    for i in range(st.x.shape[0]):
        fint = node_force(st, scatter, i)
        mi = st.m[i]
        fext = external_force(st, i, t)
        for c in ti.static(range(3)):
            if st.bc_kind[i][c] == 0:
                st.sums[11] += (fext[c] - fint[c]) ** 2
        st.sums[12] += fint.dot(fint)
        st.sums[3] += st.w_node[i][0]
        st.sums[4] += st.w_node[i][1]
        st.sums[5] += st.w_node[i][2]
        u = st.x[i] - st.X[i]
        st.sums[6] += u.dot(fint)
        st.sums[7] += mi * u.dot(u)
        if row >= 0:
            g = st.trace_grp[i]
            for c in ti.static(range(3)):
                st.trace[row, cm + c] += mi * st.v[i][c]
                if g >= 0:
                    st.trace[row, cm + 4 + 12 * g + c] += fint[c] - fext[c]
                    st.trace[row, cm + 7 + 12 * g + c] += st.x[i][c]
    for b in range(st.rb.shape[0]):   # full-step velocity v_n = v_{n-1/2} + dt/2 a_n, as for the nodes
        vb = st.rb[b][1] + 0.5 * dt * (st.rb[b][2] / st.rb_par[b][4] - alpha * st.rb[b][1])
        st.sums[13] += 0.5 * st.rb_par[b][0] * vb ** 2
        st.sums[11] += st.rb[b][2] ** 2      # a body's net force is out of balance too
    for s in range(st.sd.shape[0]):
        _, _, _, _, _, d = spring_damper(st, s, t, dt)
        st.sums[14] += 0.5 * st.sd[s][2] * d ** 2 - st.sd[s][4] * d
    st.sums[15] += st.sums[N_SUMS]
    st.sums[16] += st.sums[N_SUMS + 1] + st.sums[N_SUMS + 2]


@ti.kernel
def _sample(st: Pack, scatter: ti.template(), fw: ti.template(), tda: ti.types.vector(3, ti.f64)):
    """The energy sample (sample_sums) at time, step, damping = tda."""
    sample_sums(st, scatter, fw, tda[0], tda[1], tda[2], -1, 0)
