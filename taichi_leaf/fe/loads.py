"""Boundary conditions and loads on named node sets, and the time curves that scale them.

Curves are piecewise linear in time and hold their last value after the end. Inside the kernels each
curve is a uniformly resampled table (O(1) lookup per node and step), fine enough that linear
interpolation of the table is within 1e-6 of the curve for smooth histories.
"""

from dataclasses import dataclass

import numpy as np

_COMPONENTS = {"x": 0, "y": 1, "z": 2}
TABLE_POINTS = 400001      # most points of a curve's table in the kernels (a longer curve is sampled coarser)


@dataclass(frozen=True)
class Curve:
    """A scalar history f(t) given by points (times increasing, values)."""

    times: tuple
    values: tuple

    def __post_init__(self):
        t, v = np.asarray(self.times, float), np.asarray(self.values, float)
        if t.ndim != 1 or t.shape != v.shape or len(t) < 1:
            raise ValueError(f"Curve: times and values must be 1-D of equal length >= 1, got {t.shape}, {v.shape}")
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise ValueError("Curve: times and values must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"Curve: times must increase strictly, not at index {int(np.argmin(np.diff(t)))}")

    def __call__(self, t):
        return np.interp(t, self.times, self.values)

    @staticmethod
    def ramp(t_ramp, hold=1.0):
        """0 at t = 0 rising linearly to ``hold`` at ``t_ramp``, then constant."""
        return Curve((0.0, float(t_ramp)), (0.0, float(hold)))

    @staticmethod
    def smooth_ramp(t_ramp, n=64):
        """0 -> 1 over t_ramp with zero slope at both ends, (1 - cos(pi t / t_ramp)) / 2."""
        t = np.linspace(0, t_ramp, n)
        return Curve(tuple(t), tuple(0.5 * (1 - np.cos(np.pi * t / t_ramp))))

    @staticmethod
    def sine(amplitude, frequency, cycles, offset=0.0, points_per_cycle=256):
        """offset + amplitude sin(2 pi f t) for ``cycles`` cycles."""
        t = np.linspace(0, cycles / frequency, int(cycles * points_per_cycle) + 1)
        return Curve(tuple(t), tuple(offset + amplitude * np.sin(2 * np.pi * frequency * t)))

    def table(self, n_max=TABLE_POINTS):
        """(t0, dt_table, values) of a uniform resampling for the kernels."""
        t = np.asarray(self.times)
        if len(t) == 1:
            return 0.0, 1.0, np.array([self.values[0], self.values[0]])
        n = min(n_max, max(2, int(np.ceil((t[-1] - t[0]) / np.diff(t).min())) * 8 + 1))
        grid = np.linspace(t[0], t[-1], n)
        return t[0], grid[1] - grid[0], self(grid)


def _components(spec, where):
    comps = []
    for ch in spec:
        if ch not in _COMPONENTS:
            raise ValueError(f"{where}: components={spec!r}: use letters from 'xyz'")
        comps.append(_COMPONENTS[ch])
    if not comps:
        raise ValueError(f"{where}: components must name at least one of 'xyz'")
    return comps


@dataclass(frozen=True)
class Fixed:
    """Displacement held at zero on ``components`` of node set ``nodes``."""

    nodes: str
    components: str = "xyz"


@dataclass(frozen=True)
class Displacement:
    """Prescribed displacement u_c(t) = scale * curve(t) on ``components`` of ``nodes``."""

    nodes: str
    components: str
    curve: Curve
    scale: float = 1.0


@dataclass(frozen=True)
class Velocity(Displacement):
    """Prescribed velocity v_c(t) = scale * curve(t) on ``components`` of ``nodes``."""


@dataclass(frozen=True)
class NodalForce:
    """Force ``total`` (N, 3-vector) times curve(t), shared equally by the nodes of ``nodes``."""

    nodes: str
    total: tuple
    curve: Curve = None


@dataclass(frozen=True)
class Gravity:
    """Body force m * g * curve(t) on every node (the added mass of mass scaling included)."""

    g: tuple = (0.0, 0.0, -9.81)
    curve: Curve = None


@dataclass(frozen=True)
class RigidBody:
    """A point mass moving along ``component`` that carries the nodes of the sets ``nodes`` with it in that
    component (a rigid link: the spring clamp on the axle, the eyes on the body). The body's own mass
    feels Gravity; ``force`` (N) times ``curve`` (t) acts on it too. Its inertia is its own mass plus
    that of its linked nodes."""

    name: str
    mass: float = 0.0
    nodes: tuple = ()
    component: str = "z"
    force: float = 0.0
    curve: Curve = None


@dataclass(frozen=True)
class SpringDamper:
    """Linear spring + dashpot from end ``a`` to end ``b`` (RigidBody names, 'ground' or 'road'), along
    the bodies' component: compression force P = preload - k (u_b - u_a) - c (v_b - v_a), +P on b and
    -P on a (u: displacement from the State's start). A tyre is road -> axle with preload = the weight
    it carries."""

    a: str
    b: str
    k: float = 0.0
    c: float = 0.0
    preload: float = 0.0


@dataclass(frozen=True)
class RoadInput:
    """Displacement history (m, from the State's start) of the 'road' end of SpringDampers."""

    curve: Curve


FREE, DISPLACEMENT, VELOCITY, LINKED = 0, 1, 2, 3
GROUND, ROAD = -1, -2


def compile_loads(mesh, loads):
    """Turn BC/load objects into per-node arrays for the kernels.

    Returns dict with bc_kind, bc_curve, bc_scale, load_curve, load_scale (n, 3), gravity (3,),
    gravity_curve, the rigid-body arrays (``_compile_bodies``) and the list of Curves. A node component
    given two different conditions, or a force and a prescribed motion with different curves on one node
    component, is an error. A LINKED component stores its body's index in bc_curve.
    """
    n = mesh.n_nodes
    bc_kind = np.zeros((n, 3), np.int32)
    bc_curve = np.full((n, 3), -1, np.int32)
    bc_scale = np.zeros((n, 3))
    load_curve = np.full((n, 3), -1, np.int32)
    load_scale = np.zeros((n, 3))
    curves, gravity, gravity_curve = [], np.zeros(3), -1
    owner = {}

    def curve_id(curve):   # equal curves share one table, so loads on one node can share a curve
        if curve is None:
            return -1
        if curve not in curves:
            curves.append(curve)
        return curves.index(curve)

    bodies = [b for b in loads if isinstance(b, RigidBody)]
    for k, item in enumerate(loads):
        where = f"loads[{k}] ({type(item).__name__})"
        if isinstance(item, (RigidBody, SpringDamper, RoadInput)):
            continue
        if isinstance(item, Gravity):
            g = np.asarray(item.g, float)
            if g.shape != (3,) or not np.isfinite(g).all():
                raise ValueError(f"{where}: g={item.g!r} must be 3 finite numbers (m/s^2)")
            gravity, gravity_curve = g, curve_id(item.curve)
            continue
        try:
            ids = np.asarray(mesh.node_set(item.nodes))
        except KeyError as err:
            raise ValueError(f"{where}: {err.args[0]}") from None
        if isinstance(item, NodalForce):
            f = np.asarray(item.total, float)
            if f.shape != (3,) or not np.isfinite(f).all():
                raise ValueError(f"{where}: total={item.total!r} must be 3 finite numbers (N)")
            cid = curve_id(item.curve)
            clash = (load_curve[ids] != -1) & (load_curve[ids] != cid) & (f != 0)
            if clash.any():
                raise ValueError(f"{where}: node {ids[np.argwhere(clash)[0][0]]} already carries a force with "
                                 f"another curve")
            load_scale[ids] += f / len(ids)
            load_curve[ids] = np.where(f != 0, cid, load_curve[ids])
            continue
        kind = {Fixed: DISPLACEMENT, Displacement: DISPLACEMENT, Velocity: VELOCITY}.get(type(item))
        if kind is None:
            raise ValueError(f"{where}: unknown load type {type(item).__name__}")
        cid = -1 if isinstance(item, Fixed) else curve_id(item.curve)
        scale = 0.0 if isinstance(item, Fixed) else float(item.scale)
        for c in _components(item.components, where):
            for i in ids:
                if (i, c) in owner:
                    raise ValueError(f"{where}: node {i} component {'xyz'[c]} is already constrained by "
                                     f"{owner[(i, c)]}")
                owner[(i, c)] = where
            bc_kind[ids, c], bc_curve[ids, c], bc_scale[ids, c] = kind, cid, scale
    spec = dict(bc_kind=bc_kind, bc_curve=bc_curve, bc_scale=bc_scale, load_curve=load_curve,
                load_scale=load_scale, gravity=gravity, gravity_curve=gravity_curve, curves=curves)
    spec.update(_compile_bodies(mesh, loads, bodies, owner, spec, curve_id))
    return spec


def _compile_bodies(mesh, loads, bodies, owner, spec, curve_id):
    """Arrays of the rigid bodies, their links and spring-dampers (one dummy entry each when there are
    none: kernels need non-empty arrays). rb_par = (own mass, force, component), rb_curve = force
    curve; link_node / link_body; sd_ends (a, b: body index, GROUND or ROAD), sd_par = (k, c, preload)."""
    names = [b.name for b in bodies]
    if len(set(names)) != len(names) or {"ground", "road"} & set(names):
        raise ValueError(f"RigidBody names {names!r} must be unique and not 'ground' or 'road'")
    rb_par, rb_curve, link_node, link_body = [], [], [], []
    for j, b in enumerate(bodies):
        where = f"RigidBody {b.name!r}"
        for name in ("mass", "force"):
            if not np.isfinite(getattr(b, name)):
                raise ValueError(f"{where}: {name}={getattr(b, name)!r} must be finite")
        if b.mass < 0:
            raise ValueError(f"{where}: mass={b.mass!r} must be >= 0 kg")
        if len(b.component) != 1:
            raise ValueError(f"{where}: component={b.component!r} must be one of 'x', 'y', 'z'")
        (c,) = _components(b.component, where)
        rb_par.append((b.mass, b.force, c))
        rb_curve.append(curve_id(b.curve))
        for set_name in (b.nodes,) if isinstance(b.nodes, str) else b.nodes:
            try:
                ids = np.asarray(mesh.node_set(set_name))
            except KeyError as err:
                raise ValueError(f"{where}: {err.args[0]}") from None
            for i in ids:
                if (i, c) in owner:
                    raise ValueError(f"{where}: node {i} component {'xyz'[c]} is already constrained by "
                                     f"{owner[(i, c)]}")
                owner[(i, c)] = where
            spec["bc_kind"][ids, c], spec["bc_curve"][ids, c] = LINKED, j
            link_node += list(ids)
            link_body += [j] * len(ids)
        if b.mass == 0 and j not in link_body:
            raise ValueError(f"{where}: a body without mass needs linked nodes")
    ends = {"ground": GROUND, "road": ROAD, **{n: j for j, n in enumerate(names)}}
    sd_ends, sd_par = [], []
    for item in loads:
        if isinstance(item, SpringDamper):
            where = f"SpringDamper {item.a!r} -> {item.b!r}"
            for end in (item.a, item.b):
                if end not in ends:
                    raise ValueError(f"{where}: unknown end {end!r}; bodies: {names}, or 'ground', 'road'")
            for name in ("k", "c"):
                if not (np.isfinite(getattr(item, name)) and getattr(item, name) >= 0):
                    raise ValueError(f"{where}: {name}={getattr(item, name)!r} must be finite and >= 0")
            if not np.isfinite(item.preload):
                raise ValueError(f"{where}: preload={item.preload!r} must be finite (N)")
            sd_ends.append((ends[item.a], ends[item.b]))
            sd_par.append((item.k, item.c, item.preload))
    roads = [item for item in loads if isinstance(item, RoadInput)]
    if len(roads) > 1:
        raise ValueError("give at most one RoadInput")
    road_curve = curve_id(roads[0].curve) if roads else -1
    if road_curve < 0 and any(ROAD in e for e in sd_ends):
        raise ValueError("a SpringDamper ends on 'road' but no RoadInput is given")
    return dict(rb_par=np.array(rb_par or [(0.0, 0.0, 2)], float), rb_curve=np.array(rb_curve or [-1], np.int32),
                link_node=np.array(link_node or [0], np.int32), link_body=np.array(link_body or [-1], np.int32),
                sd_ends=np.array(sd_ends or [(GROUND, GROUND)], np.int32), sd_par=np.array(sd_par or [(0.0, 0.0, 0.0)]),
                road_curve=road_curve, body_names=names)
