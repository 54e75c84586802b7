"""Analysis stages of a leaf spring: preload (stage 1, paper section 3.2), static rate, test stand.

Supports (all stages, so a later stage can start from the state an earlier one left):

* the centre bolt: the nodes of every leaf in the centre plane x = 0 are fixed in x and y (it locates
  the leaves along and across the spring; without it a frictionless lower leaf has no x stiffness);
* the eyes: the pin lines of 'eye_front' and 'eye_rear' (see ``spring_mesh``) are held in z
  (rollers). With the bolt fixing x this is the pin + roller stand up to a rigid x translation: under
  a vertical clamp load the pin's x reaction is zero, so forces, stresses and contact are the same;
* the clamp (U-bolts / axle seat): 'clamp_top' (main leaf top within the clamp) and 'clamp_bottom'
  (lowest leaf bottom within the clamp) are prescribed in z.

Preload closes the centre gaps (``spring.centre_gaps``): 'clamp_top' moves down by ``split`` of the
total gap and 'clamp_bottom' up by the rest over a smooth ramp, then both hold and ``solver.relax``
finds the quasi-static equilibrium. The stand test and the static rate start a new State from the
preloaded one (``State.continue_from``: positions, velocities, contact and friction state) whose clamp
curves start at the preload closure and add the stand motion: deflection = upward clamp motion (the
axle pushing the spring towards flat), force = net upward force of the clamp on the spring.
``save_stage`` / ``load_stage`` keep a preloaded state in one .npz for later runs.
"""

import hashlib
import json
import math
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .. import io as io_mod
from ..fe import loads as L
from ..fe.config import Material, Solver
from ..fe.contact import ContactPair, Friction
from ..fe.solver import _LOAD_ARRAYS, DEFAULT_VTU_EVERY, State, StatePack, relax, run
from .spring import (
    Leaf,
    SNCurve,
    Spring,
    build_mesh,
    centre_gaps,
    rate_stepped_stack,
    rate_triangular_plate,
    spring_mass,
    surface_height,
)

SAMPLES_PER_CYCLE = 200      # stand record points per cycle (each a whole number of time steps apart)
STAND_CHUNK = 10             # record points per energy sample of a stand run (checks, energy.csv, VTU)
STAND_VTU_EVERY = max(1, DEFAULT_VTU_EVERY // STAND_CHUNK)     # energy samples per VTU step: 20 a cycle
# Quasi-static stages' fibre mass scaling (mass_scaling): this target or what the spring allows
# (Solver.fibre_scaling_fit); default spring: file mesh 2.0 us (unscaled 0.90), study mesh 5.0 us (1.81).
QUASI_STATIC_FIBRE_DT = 5.0e-6
SCALINGS = ("auto", "none")


def quasi_static_solver(scaling="auto"):
    """Solver of the preload, static rate and stand stages (energy samples every 200 steps in the preload).

    scaling "auto": fibre mass scaling to QUASI_STATIC_FIBRE_DT or what the spring allows; "none": the
    lumped mass; a number: fibre scaling to that step (s), refused if the spring cannot reach it.
    Conventional (added) mass is not used: at a fixed stand frequency it raises the inertial force by the
    mass factor (stand_small at 20 Hz, mass x 8.5: 5.4 % of the clamp force against 0.61 %), and a dynamic
    relaxation needs as many steps with it as without (every frequency falls alike)."""
    if scaling == "none":
        return Solver(energy_every=200)
    if scaling == "auto":
        return Solver(energy_every=200, fibre_scaling_dt=QUASI_STATIC_FIBRE_DT, fibre_scaling_fit=True)
    if isinstance(scaling, bool) or not isinstance(scaling, (int, float)) or not scaling > 0:
        raise ValueError(f"scaling={scaling!r}: use 'auto', 'none' or a fibre-scaled step in s (> 0)")
    return Solver(energy_every=200, fibre_scaling_dt=float(scaling))


@dataclass
class Preloaded:
    """The result of ``preload``: the relaxed State, its report and what a later stage needs."""

    state: State
    report: dict
    spring: object
    friction: Friction
    closure_top: float         # z displacement of 'clamp_top' at the end of the preload (m, down < 0)
    closure_bottom: float      # z displacement of 'clamp_bottom' (m, up > 0)
    contact_kw: dict = field(default_factory=dict)
    solver: Solver = None
    plates: dict = None        # clamp station set -> z displacement at the end of the preload (m)


def spring_mesh(spring):
    """build_mesh plus the node sets 'bolt' (centre plane x = 0, all leaves), 'bolt_y' (its nodes nearest
    the centre line y = 0), 'eye_front_pin' / 'eye_rear_pin' (the eye end face's node line nearest the
    leaf's mid-surface: a pin axis; holding the whole end face, which the arc tilts, would also hold its
    rotation) and, per station along the clamp, 'clamp_top@i' / 'clamp_bottom@i'."""
    mesh = build_mesh(spring)
    p = mesh.points
    h = spring.element_length
    bolt = np.where(np.abs(p[:, 0]) < 1e-6 * h)[0]
    if len(bolt) == 0:
        raise ValueError(f"spring {spring.name!r}: no mesh nodes in the centre plane x = 0")
    ay = np.abs(p[bolt, 1])
    mesh.node_sets["bolt"] = bolt
    mesh.node_sets["bolt_y"] = bolt[ay <= ay.min() + 1e-9 * spring.leaves[0].width]
    for eye in ("eye_front", "eye_rear"):
        ids = mesh.node_sets[eye]
        q = p[ids][:, [0, 2]] - p[ids][:, [0, 2]].mean(axis=0)
        axis = np.linalg.svd(q, full_matrices=False)[2][0]      # across the thickness, in the x-z plane
        d = np.abs(q @ axis)
        pin = d <= d.min() + 1e-6 * spring.leaves[0].thickness
        if spring.n_thickness % 2:   # no node line on the mid-surface: the upper of the two nearest lines
            z = p[ids, 2]
            pin &= z >= z[pin].max() - 1e-6 * spring.leaves[0].thickness
        mesh.node_sets[f"{eye}_pin"] = ids[pin]
    for side in ("clamp_top", "clamp_bottom"):
        ids = mesh.node_sets[side]
        xs = np.round(p[ids, 0] / h, 6)
        for i, x in enumerate(np.unique(xs)):
            mesh.node_sets[f"{side}@{i}"] = ids[xs == x]
    return mesh


def clamp_plates(spring, mesh, closure_top, closure_bottom):
    """Per clamp station (set name -> z displacement) of the clamp seats at the end of the preload.

    The top seat follows the main leaf's free top surface moved down by ``closure_top``; the bottom seat
    is that surface offset by the stack thickness (concentric), moved so that at x = 0 the lowest leaf's
    bottom rises by ``closure_bottom``: every leaf in the clamp is bent onto the main leaf's curvature,
    as the centre bolt does. (Moving each clamp surface rigidly would squeeze the leaves through their
    thickness by the difference of their curvatures: ~0.1 mm over a 60 mm clamp, hundreds of kN.)
    """
    p = mesh.points
    top = spring.leaves[0]
    depth = top.thickness / 2 + sum(l.thickness for l in spring.leaves[1:])
    out = {}
    ids = mesh.node_sets["clamp_bottom"]
    z_bot0 = p[ids[np.argmin(np.abs(p[ids, 0]))], 2]
    shift = z_bot0 + closure_bottom - surface_height(top, -top.thickness / 2, -depth, 0.0)
    for side in ("clamp_top", "clamp_bottom"):
        k = 0
        while f"{side}@{k}" in mesh.node_sets:
            name = f"{side}@{k}"
            sel = mesh.node_sets[name]
            if side == "clamp_top":
                out[name] = float(closure_top)
            else:
                x = p[sel, 0].mean()
                out[name] = float(surface_height(top, -top.thickness / 2, -depth, x) + shift - p[sel, 2].mean())
            k += 1
    return out


def leaf_contacts(spring, friction, damping_percent=10.0, penalty_scale=0.1):
    """One contact pass per leaf pair: the lower (shorter) leaf's top on the bottom of the leaf above."""
    return [ContactPair(f"leaf_{k + 1}_top", f"leaf_{k}_bottom", friction, penalty_scale=penalty_scale,
                        damping_percent=damping_percent, symmetric=False)
            for k in range(1, len(spring.leaves))]


def _cantilever(x, p):
    """Deflection at x of a unit-EI cantilever (fixed at 0) under a unit load at p."""
    return x * x * (3 * p - x) / 6 if x <= p else p * p * (3 * x - p) / 6


def rate_tip_contact(spring):
    """Beam theory of a frictionless stack whose leaves touch only at the tips of the lower leaves (N/m).

    Each half of each leaf is a cantilever from the clamp edge (length l_k = (length_k - clamp) / 2);
    leaf 1 carries the eye load at l_1, leaf k+1 pushes leaf k at its tip l_{k+1}, and the two deflect
    alike there. rate_stepped_stack instead lets every leaf follow one curvature over the overlap
    (contact everywhere), which is stiffer: 357 against 331 kN/m for meshes/small_2leaf.toml.
    """
    n = len(spring.leaves)
    l = [(leaf.length - spring.clamp_length) / 2 for leaf in spring.leaves]
    EI = [spring.material.E * leaf.width * leaf.thickness ** 3 / 12 for leaf in spring.leaves]

    def w(k, x, q):            # deflection of leaf k at x: eye load 1 on leaf 0, contact forces q
        loads = [(1.0, l[0])] if k == 0 else []
        if k < n - 1:
            loads.append((-q[k], l[k + 1]))
        if k > 0:
            loads.append((q[k - 1], l[k]))
        return sum(P * _cantilever(x, p) for P, p in loads) / EI[k]

    if n > 1:   # compatibility at every lower tip, linear in q: solve with unit columns
        def residual(q):
            return np.array([w(k, l[k + 1], q) - w(k + 1, l[k + 1], q) for k in range(n - 1)])
        r0 = residual(np.zeros(n - 1))
        A = np.column_stack([residual(np.eye(n - 1)[j]) - r0 for j in range(n - 1)])
        q = np.linalg.solve(A, -r0)
    else:
        q = np.zeros(0)
    return 2.0 / w(0, l[0], q)   # clamp force 2 (a unit load at each eye) over the eye deflection


def first_mode_estimate(spring):
    """Rough first vertical frequency on the stand (Hz): beam-theory rate and half the spring's mass."""
    return math.sqrt(rate_stepped_stack(spring) / (0.5 * spring_mass(spring))) / (2 * math.pi)


def _supports():
    return [L.Fixed("bolt", "x"), L.Fixed("bolt_y", "y"), L.Fixed("eye_front_pin", "z"), L.Fixed("eye_rear_pin", "z")]


def _clamp_loads(plates, closure_curve, motion=None):
    """Prescribed z of every clamp station: its plate displacement times closure_curve (scalar 1 = closed)
    plus the stand motion (a Curve, m, the same for all stations) if given."""
    out = []
    for name, dz in plates.items():
        if motion is None:
            out.append(L.Displacement(name, "z", closure_curve, scale=dz))
        else:
            t = np.asarray(motion.times, float)
            out.append(L.Displacement(name, "z", L.Curve(tuple(t), tuple(dz + np.asarray(motion.values, float)))))
    return out


def clamp_force(st):
    """Net upward force (N) of the clamp on the spring: z reactions of 'clamp_top' and 'clamp_bottom'."""
    return float(st.reaction("clamp_top")[2] + st.reaction("clamp_bottom")[2])


def momentum_z(st):
    """Vertical momentum of the spring (N s): sum of m v_z over the nodes, lumped masses (the fibre scaling's
    added inertia has zero column sums and adds none). Its rate is the net vertical force on the spring,
    zero in quasi-static equilibrium: the force its inertia takes."""
    return float(st.node_mass @ st.velocities()[:, 2])


def tip_pressure(st, spring):
    """Where the interleaf contact force is highest, per leaf pair (k on k+1).

    The slave (lower leaf top) normal forces are summed per station along the leaf (reference x) into a
    line load; reported: x of its peak outside the clamp, the lower leaf's tip x, the peak's distance to
    the nearer tip, and the share of the pair's contact force carried within one element of the tips.
    """
    r = st.contact_results()
    if r is None:
        return []
    X = st.mesh.points
    out = []
    for p in range(len(st.contact)):
        sel = (r["pair"] == p) & (r["fn"] > 0)
        nodes, fn = r["node"][sel], r["fn"][sel]
        k = p + 1
        lower = spring.leaves[k]
        x_all = X[st.mesh.node_sets[f"leaf_{k + 1}"], 0]
        x_tip = float(np.abs(x_all).max())
        xs = np.round(X[nodes, 0], 9)
        stations, inv = np.unique(xs, return_inverse=True)
        line = np.bincount(inv, weights=fn, minlength=len(stations))
        total = float(fn.sum())
        outside = np.abs(stations) > spring.clamp_length / 2 + 1e-9
        if not outside.any() or total <= 0:
            out.append(dict(pair=f"{k}/{k + 1}", x_peak_m=None, x_tip_m=x_tip, total_N=total))
            continue
        i = np.argmax(np.where(outside, line, -np.inf))
        near_tip = np.abs(stations) >= x_tip - spring.element_length * 1.01
        out.append(dict(pair=f"{k}/{k + 1}", x_peak_m=float(stations[i]), x_tip_m=x_tip,
                        peak_to_tip_m=float(x_tip - abs(stations[i])), peak_force_N=float(line[i]),
                        total_N=total, tip_share=float(line[near_tip].sum() / total),
                        clamp_share=float(line[~outside].sum() / total),
                        peak_pressure_Pa=float(r["pressure"][nodes].max()), lower_leaf_length_m=lower.length))
    return out


def preload(spring, friction=None, split=0.5, t_ramp=None, solver=None, damping_percent=10.0,
            penalty_scale=0.1, tol=1e-7, force_tol=1e-5, max_steps=2_000_000):
    """Stage 1: close the centre gaps with the clamp and relax to quasi-static equilibrium.

    split: share of the total centre gap closed by 'clamp_top' moving down (the rest by 'clamp_bottom'
    moving up). friction: interleaf friction (default frictionless). t_ramp: closing time (s), default
    3 periods of the estimated first mode. tol: residual kinetic energy / strain energy that relax must
    reach (the issue asks < 1e-6).
    Returns ``Preloaded`` (state, report, ...); report keys: residual_kinetic_ratio,
    residual_force_ratio, strain_energy_J, clamp_force_N (z reaction on 'clamp_top', the bolt's pull,
    positive = pressing the stack together), net_clamp_force_N, centre_gap_m, steps, simulated_s,
    wall_s, dt_s, contact (tip_pressure per leaf pair).
    """
    if not 0 <= split <= 1:
        raise ValueError(f"split={split!r}: must lie in [0, 1]")
    solver = solver or Solver(energy_every=200)
    friction = Friction(0.0) if friction is None else friction
    gap = float(sum(centre_gaps(spring)))
    t_ramp = t_ramp or 3.0 / first_mode_estimate(spring)
    mesh = spring_mesh(spring)
    ckw = dict(damping_percent=damping_percent, penalty_scale=penalty_scale)
    top, bottom = -split * gap, (1 - split) * gap
    plates = clamp_plates(spring, mesh, top, bottom)
    st = _preload_state(spring, mesh, plates, friction, ckw, solver, t_ramp)
    t0 = time.perf_counter()
    e = relax(st, tol=tol, max_steps=max_steps, force_tol=force_tol)
    wall = time.perf_counter() - t0
    strain = e["internal_J"] + e["hourglass_J"] + e["contact_J"]
    report = dict(residual_kinetic_ratio=e["residual_kinetic_ratio"], residual_force_ratio=e["residual_force_ratio"],
                  strain_energy_J=strain, kinetic_J=e["kinetic_J"],
                  clamp_force_N=float(-st.reaction("clamp_top")[2]), net_clamp_force_N=clamp_force(st),
                  centre_gap_m=gap, closure_top_m=top, closure_bottom_m=bottom, steps=st.step,
                  simulated_s=st.time, wall_s=wall, dt_s=st.dt, t_ramp_s=t_ramp, elements=st.n_elements,
                  contact=tip_pressure(st, spring))
    return Preloaded(st, report, spring, friction, top, bottom, ckw, solver, plates)


def _continue(pre, top_motion, friction=None, solver=None):
    """A State that goes on from ``pre``: clamp curves = preload closure + top_motion (same for both)."""
    friction = pre.friction if friction is None else friction
    st = State(pre.state.mesh, pre.spring.material, _supports() + _clamp_loads(pre.plates, None, top_motion),
               solver or pre.solver,
               contact=leaf_contacts(pre.spring, friction, **pre.contact_kw))
    st.continue_from(pre.state)
    return st


STAGE_FORMAT = "taichi_leaf.stage/1"


class StageMismatch(ValueError):
    """A saved stage that does not belong to the spring, friction or mesh it is asked for."""


def saved_or_made(path, load, make, save):
    """(object, note): ``load(path)`` if the file exists and fits, else ``make()`` (then written with
    ``save(object, path)``); path None: made, nothing read or written. note: dict(path, reused) and, when
    made, why (a file that does not fit, a StageMismatch, also warns)."""
    why = "no state file given" if path is None else "not there yet"
    if path is not None and Path(path).exists():
        try:
            return load(path), dict(path=str(path), reused=True)
        except StageMismatch as e:
            why = f"not reused: {e}"
            warnings.warn(f"{e}: made anew and saved there")
    made = make()
    if path is not None:
        save(made, path)
    return made, dict(path=None if path is None else str(path), reused=False, note=why)


def mesh_hash(mesh):
    """SHA-256 of a mesh's reference points and connectivity: a saved state fits only the same mesh."""
    h = hashlib.sha256(np.ascontiguousarray(mesh.points, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.hexes, np.int64).tobytes())
    return h.hexdigest()


def _preload_state(spring, mesh, plates, friction, contact_kw, solver, t_ramp, loop=None):
    """The State ``preload`` builds (clamp seats closing over a smooth ramp of t_ramp), not yet run."""
    loads = _supports() + _clamp_loads(plates, L.Curve.smooth_ramp(t_ramp))
    return State(mesh, spring.material, loads, solver, contact=leaf_contacts(spring, friction, **contact_kw),
                 loop=loop)


def stage_content(pre):
    """(meta, arrays) of a ``Preloaded``: the State's state arrays (all but the load and pair parameters,
    as ``State.continue_from`` takes them over) and JSON-able metadata (spring, friction, closures, plates,
    contact and solver settings, report, mesh hash). ``stage_from`` rebuilds it."""
    st = pre.state
    meta = dict(format=STAGE_FORMAT, spring=asdict(pre.spring), friction=asdict(pre.friction),
                closure_top=pre.closure_top, closure_bottom=pre.closure_bottom, plates=pre.plates,
                contact_kw=pre.contact_kw, solver=asdict(pre.solver), report=pre.report, loop=st.loop,
                mesh_hash=mesh_hash(st.mesh), elements=st.n_elements, nodes=st.n_nodes, time_s=st.time,
                step=st.step)
    return meta, {name: st.arrays[name].to_numpy() for name in StatePack.members if name not in _LOAD_ARRAYS}


def write_meta_npz(path, meta, arrays):
    """One compressed .npz at ``path``: ``meta`` as JSON under 'meta', beside the named ``arrays``. Returns the
    path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:      # a file object: np.savez would append .npz to another suffix
        np.savez_compressed(fh, meta=np.array(json.dumps(meta, default=float)), **arrays)
    return path


def read_meta_npz(path, what):
    """(meta, arrays) of a ``write_meta_npz`` file; ValueError naming ``path`` as not ``what`` if it is none."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"])), {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: not {what}: {e}") from None


def save_stage(pre, path):
    """Write a ``Preloaded`` to one .npz (``stage_content``); ``load_stage`` rebuilds it. Returns the path."""
    meta, arrays = stage_content(pre)
    return write_meta_npz(path, meta, {f"state/{k}": a for k, a in arrays.items()})


def load_stage(path, spring=None, friction=None, solver=None):
    """Rebuild a ``Preloaded`` saved by ``save_stage`` (``stage_from``). Raises ValueError if the file is
    not a stage file."""
    path = Path(path)
    meta, arrays = read_meta_npz(path, "a saved stage (.npz from save_stage)")
    data = {k.split("/", 1)[1]: a for k, a in arrays.items() if k.startswith("state/")}
    if meta.get("format") != STAGE_FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {STAGE_FORMAT!r}")
    return stage_from(meta, data, path, spring, friction, solver)


def stage_from(meta, data, path, spring=None, friction=None, solver=None):
    """The ``Preloaded`` of ``stage_content``'s (meta, arrays): the State rebuilt from the saved spring
    and settings, its state arrays restored. The mesh built now must hash as the saved one. With
    ``spring`` / ``friction`` / ``solver`` given, the stage must have been saved with them. Raises StageMismatch
    (names ``path`` and what differs)."""
    sd = dict(meta["spring"])
    saved_spring = Spring(**{**sd, "leaves": tuple(Leaf(**leaf) for leaf in sd["leaves"]),
                             "material": Material(**sd["material"]), "fatigue": SNCurve(**sd.get("fatigue", {}))})
    saved_friction = Friction(**meta["friction"])
    if spring is not None and spring != saved_spring:
        diff = [k for k in sd if getattr(spring, k) != getattr(saved_spring, k)]
        raise StageMismatch(f"{path}: saved for spring {saved_spring.name!r}, not for {spring.name!r} "
                            f"(differs in: {', '.join(diff)})")
    if friction is not None and friction != saved_friction:
        raise StageMismatch(f"{path}: saved with friction {saved_friction}, not {friction}")
    if solver is not None and asdict(solver) != meta["solver"]:
        diff = [k for k, v in asdict(solver).items() if meta["solver"].get(k) != v]
        raise StageMismatch(f"{path}: saved with other solver settings (differs in: {', '.join(diff)})")
    mesh = spring_mesh(saved_spring)
    if mesh_hash(mesh) != meta["mesh_hash"]:
        raise StageMismatch(f"{path}: the mesh of spring {saved_spring.name!r} built now ({mesh.n_elements} hex8, "
                            f"{mesh.n_nodes} nodes) differs from the saved one ({meta['elements']} hex8, "
                            f"{meta['nodes']} nodes): the file predates a change of the mesh; run the preload again")
    solver = Solver(**meta["solver"])
    st = _preload_state(saved_spring, mesh, meta["plates"], saved_friction, meta["contact_kw"], solver,
                        meta["report"]["t_ramp_s"], loop=meta["loop"])
    for name in StatePack.members:
        if name in _LOAD_ARRAYS:
            continue
        want = st.arrays[name].to_numpy().shape
        if name not in data or data[name].shape != want:
            got = data[name].shape if name in data else "missing"
            raise StageMismatch(f"{path}: state array {name!r} is {got}, this State needs {want}")
    # continue_from reads ``src.arrays[name].to_numpy()``: the saved arrays in that shape.
    st.continue_from(SimpleNamespace(arrays={k: SimpleNamespace(to_numpy=lambda a=a: a) for k, a in data.items()}))
    st.time, st.step = float(meta["time_s"]), int(meta["step"])
    return Preloaded(st, meta["report"], saved_spring, saved_friction, meta["closure_top"], meta["closure_bottom"],
                     meta["contact_kw"], solver, meta["plates"])


def static_rate(pre, delta=None, t_ramp=None, tol=1e-7, force_tol=1e-5, friction=None):
    """Static rate (N/m) from the preloaded state: the clamp moved up by ``delta`` (default 1 % of the
    span's beam-theory deflection scale: 0.2 mm per 100 mm of span), relaxed; rate = force change /
    delta. friction: the interleaf friction while the clamp moves (default: the preload's). Returns dict
    rate_N_m, rate_stepped_stack_N_m, rate_ratio (to it), rate_tip_contact_N_m, rate_ratio_tip_contact,
    rate_bonded_N_m (bonded stepped stack: the bound for full stick), rate_triangular_plate_N_m, delta_m,
    force_before_N, force_after_N, wall_s."""
    spring = pre.spring
    delta = delta or 2e-3 * spring.span
    t_ramp = t_ramp or 3.0 / first_mode_estimate(spring)
    ramp = L.Curve.smooth_ramp(t_ramp)
    st = _continue(pre, L.Curve(ramp.times, tuple(delta * np.asarray(ramp.values))), friction)
    f0 = clamp_force(st)
    t0 = time.perf_counter()
    e = relax(st, tol=tol, force_tol=force_tol)
    k = (clamp_force(st) - f0) / delta
    kb, kt = rate_stepped_stack(spring), rate_tip_contact(spring)
    return dict(rate_N_m=k, rate_stepped_stack_N_m=kb, rate_ratio=k / kb, rate_tip_contact_N_m=kt,
                rate_bonded_N_m=float(rate_stepped_stack(spring, bonded=True)),
                rate_ratio_tip_contact=k / kt, rate_triangular_plate_N_m=rate_triangular_plate(spring),
                delta_m=delta, force_before_N=f0,
                force_after_N=clamp_force(st), residual_kinetic_ratio=e["residual_kinetic_ratio"],
                wall_s=time.perf_counter() - t0)


def stand_motion(amplitude, frequency, cycles, offset=0.0, t_ramp=None, points_per_cycle=256):
    """Clamp motion (m, up): a smooth ramp from 0 to offset - amplitude over t_ramp, then
    offset - amplitude cos(2 pi f (t - t_ramp)) = offset + amplitude sin(2 pi f (t - t_ramp) - pi/2) for
    ``cycles`` cycles. Starting the sine at its low point keeps the velocity continuous at the switch
    (a kink there would ring the spring's first mode). Returns (Curve, t_ramp)."""
    t_ramp = t_ramp if t_ramp is not None else 0.5 / frequency
    if not t_ramp > 0:
        raise ValueError(f"t_ramp={t_ramp!r}: must be > 0 s")
    n_r = max(16, int(points_per_cycle * t_ramp * frequency))
    tr = np.linspace(0.0, t_ramp, n_r + 1)
    ts = np.linspace(0.0, cycles / frequency, int(cycles * points_per_cycle) + 1)[1:]
    t = np.concatenate([tr, t_ramp + ts])
    d = np.concatenate([(offset - amplitude) * 0.5 * (1 - np.cos(np.pi * tr / t_ramp)),
                        offset - amplitude * np.cos(2 * np.pi * frequency * ts)])
    return L.Curve(tuple(t), tuple(d)), t_ramp


def _check_stand(amplitude, frequency, cycles):
    if not (amplitude > 0 and frequency > 0 and cycles >= 1):
        raise ValueError(f"amplitude={amplitude!r}, frequency={frequency!r}, cycles={cycles!r}: must be > 0, > 0, >= 1")


class StandRecord:
    """The stand record, one row per sample (ROW), taken in the step loop (``State.set_trace`` with the clamp
    nodes as a group: ``trace`` sets it up for ``every`` steps in advances of up to ``max_steps``). Streamed to
    ``csv`` (force_deflection.csv: deflection_m, force_N, time_s) if given; kept in memory only the rows from
    ``last_from`` on (the last cycle: loop area, stiffness), the peak strain energy and, with ``keep``, the
    whole history (the diagnosis fits it): memory independent of the number of cycles. ``record(st, e)``
    takes the rows of the last advance (run's on_sample)."""

    ROW = ("time_s", "deflection_m", "force_N", "friction_J", "damping_J", "strain_J", "kinetic_J", "external_work_J",
           "momentum_z_Ns")

    def __init__(self, st, every, max_steps, last_from, csv=None, keep=False):
        clamp = np.unique(np.concatenate([st.mesh.node_sets["clamp_top"], st.mesh.node_sets["clamp_bottom"]]))
        st.set_trace(every, max_steps, nodes=[clamp])
        self.n, self.z0 = len(clamp), st.positions()[clamp, 2].mean()
        self.last_from, self.csv = last_from, csv
        self.last, self.history = [], [] if keep else None
        self.strain_max = -math.inf

    def rows(self, st, rows):
        """ROW tuples of trace rows: deflection = the clamp nodes' mean z from the start, force = their
        z reaction (net upward clamp force, ``clamp_force``), both means over the sample interval at its
        centre time (``State.trace_fields``: a load cell's box-car anti-aliasing; point samples alias the
        contact's kHz chatter into the loop), the energies and momentum (``momentum_z``) at the row's end."""
        f = st.trace_fields(rows)
        e = f["energies"]
        return np.column_stack([f["window_time_s"], f["position_sum_mean"][:, 0, 2] / self.n - self.z0,
                                f["reaction_mean"][:, 0, 2],
                                e["friction_J"], e["damping_J"], e["internal_J"] + e["hourglass_J"] + e["contact_J"],
                                e["kinetic_J"], e["external_work_J"], f["momentum"][:, 2]])

    def start(self, st):
        """Take the first row: the state now (``State.trace_now``; no window yet)."""
        self(st, rows=st.trace_now()[None])

    def __call__(self, st, e=None, rows=None):
        for row in map(tuple, self.rows(st, st.trace_rows() if rows is None else rows)):
            if self.csv:
                self.csv.append((row[1], row[2], row[0]))
            if self.history is not None:
                self.history.append(row)
            if row[0] >= self.last_from:
                self.last.append(row)
            self.strain_max = max(self.strain_max, row[5])

    def checkpoint(self):
        arrays = dict(last=np.array(self.last).reshape(-1, len(self.ROW)))
        if self.history is not None:
            arrays["history"] = np.array(self.history).reshape(-1, len(self.ROW))
        return dict(csv=self.csv.tell() if self.csv else None, strain_max=self.strain_max), arrays

    def restore(self, meta, arrays):
        self.last = [tuple(r) for r in arrays["last"]]
        if self.history is not None:
            self.history = [tuple(r) for r in arrays["history"]]
        self.strain_max = meta["strain_max"]


STAND_CSV = ("deflection_m", "force_N", "time_s")


def stand_state(pre, amplitude, frequency, cycles=2, offset=0.0, friction=None, t_ramp=None,
                samples_per_cycle=SAMPLES_PER_CYCLE, damping_alpha=0.0, csv=None, keep_history=True, resume=None):
    """The State of a stand run from ``pre`` (arguments: ``stand_test``) and its record.

    Returns (state, duration_s, t_ramp_s, sample_every, history, record): ``record(st, e)`` samples (a
    ``StandRecord`` streaming to ``csv``; its first row, t = 0, is taken here, or with ``resume`` its rows
    so far are restored); history: its rows (list) with ``keep_history``, else None.
    """
    _check_stand(amplitude, frequency, cycles)
    motion, t_ramp = stand_motion(amplitude, frequency, cycles, offset, t_ramp)
    dt = pre.state.dt
    if frequency * samples_per_cycle * dt > 1:
        raise ValueError(f"frequency={frequency!r} Hz: a cycle must span samples_per_cycle={samples_per_cycle} time "
                         f"steps of {dt:.3g} s: at most {1 / (samples_per_cycle * dt):.4g} Hz")
    every = max(1, int(round(1.0 / (frequency * samples_per_cycle * dt))))
    solver = replace(pre.solver, damping_alpha=damping_alpha, energy_every=every * STAND_CHUNK)
    st = _continue(pre, motion, friction, solver)
    duration = t_ramp + cycles / frequency
    # the last cycle's rows from its first: rows are every * dt apart, their (window) times (every + 1) dt / 2
    # before the step they end at
    record = StandRecord(st, every, every * STAND_CHUNK, duration - 1.0 / frequency - (every + 0.5) * dt, csv,
                         keep_history)
    if resume is None:
        record.start(st)
    else:
        record.restore(*resume.part("stand"))
    return st, duration, t_ramp, every, record.history, record


def reversal_stiffness(d, f, share=0.05, cutoff=20.0):
    """Slope (N/m) of the loop right after its reversals, from one closed cycle sampled uniformly (d, f).
    The force is first low-passed at ``cutoff`` times the cycle frequency (4th-order Butterworth, zero
    phase, the cycle repeated periodically around itself): the record (interval means) still carries the
    stack's ringing, which a local slope over a few samples would follow (frictionless stand_small at
    +-0.1 mm: within 0.1 % of the dynamic stiffness filtered, 0.1-0.6 % unfiltered). Then a
    least-squares line through each branch's samples within ``share`` of the stroke from its turning
    point (the top reversal's descending branch, the bottom one's ascending); the mean of the two. With
    friction it is the stuck stack's tangent before the leaves slip again; without, the rate itself."""
    from scipy.signal import butter, sosfiltfilt

    d, f = np.asarray(d, float)[:-1], np.asarray(f, float)[:-1]    # the last row repeats the first phase
    n = len(d)
    if 2 * cutoff < n:        # (a record too coarse to low-pass is taken as it is)
        f = sosfiltfilt(butter(4, 2 * cutoff / n, output="sos"), np.tile(f, 3))[n:2 * n]
    stroke = np.ptp(d)
    slopes = []
    for turn, sign in ((int(np.argmax(d)), 1.0), (int(np.argmin(d)), -1.0)):
        idx = (turn + np.arange(n)) % n
        k = 0
        while k + 1 < n and sign * (d[turn] - d[idx[k + 1]]) <= share * stroke:
            k += 1
        if k >= 3:            # 200 samples per cycle give ~14 within 5 %
            slopes.append(np.polyfit(d[idx[:k + 1]], f[idx[:k + 1]], 1)[0])
    return float(np.mean(slopes)) if slopes else None


def _last_cycle(rows, amplitude, frequency, t_ramp):
    """Loop area, energies and stiffness of the last cycle's record rows (StandRecord.ROW, array)."""
    t, d, f = rows[:, 0], rows[:, 1], rows[:, 2]
    w = 2 * np.pi * frequency * (t - t_ramp) - np.pi / 2          # phase of the clamp motion's sine
    A = np.column_stack([np.ones_like(w), np.sin(w), np.cos(w)])
    c = np.linalg.lstsq(A, f, rcond=None)[0]
    cp = np.linalg.lstsq(A, rows[:, 8], rcond=None)[0]      # momentum, smooth: no chatter aliased
    force_amplitude = math.hypot(c[1], c[2])
    inertial = 2 * np.pi * frequency * math.hypot(cp[1], cp[2])   # first harmonic of its rate
    return dict(loop_area_J=float(rows[-1, 7] - rows[0, 7]), loop_area_sampled_J=float(np.trapezoid(f, d)),
                friction_J_cycle=float(rows[-1, 3] - rows[0, 3]), damping_J_cycle=float(rows[-1, 4] - rows[0, 4]),
                secant_stiffness_N_m=float(np.ptp(f) / np.ptp(d)),
                dynamic_stiffness_N_m=float(math.hypot(c[1], c[2]) / amplitude),
                loss_angle_deg=float(math.degrees(math.atan2(c[2], c[1]))), loss_factor=float(c[2] / c[1]),
                reversal_stiffness_N_m=reversal_stiffness(d, f), kinetic_max_last_J=float(rows[:, 6].max()),
                force_amplitude_N=float(force_amplitude), force_peak_N=float(np.abs(f).max()),
                inertial_amplitude_N=float(inertial), inertial_ratio=float(inertial / force_amplitude))


def stand_test(pre, amplitude, frequency, cycles=2, offset=0.0, friction=None, t_ramp=None, out_dir=None,
               samples_per_cycle=SAMPLES_PER_CYCLE, damping_alpha=0.0, keep_history=True, progress=False,
               checkpoints=None, resume=None, **preload_kw):
    """Test stand: eyes on the stand, the clamp moved up (``stand_motion``: smooth ramp over t_ramp,
    default half a cycle, then offset + amplitude sin for ``cycles`` cycles), from the preloaded state.
    damping_alpha: mass-proportional damping (1/s) during the stand run, 0 = none; its dissipation is in
    damping_J_cycle with the contact damping's.

    pre: a ``Preloaded`` (from ``preload``) or a Spring (preloaded first with ``preload_kw``).
    friction: the interleaf friction of the stand run (default: the preload's).
    out_dir: streams force_deflection.csv (deflection_m, force_N, time_s), energy.csv and vtu/ into it as
    the run goes. keep_history: keep the whole record in memory (returned as 'history'); without it memory
    does not grow with the cycles. checkpoints / resume: see ``solver.run`` (the record is part of them).
    A run stopped by SIGINT / SIGTERM returns status 'interrupted' with the last-cycle values None.
    Returns dict: status, loop_area_J (last cycle: the integral of clamp force over deflection taken every
    step, i.e. the run's external work, as the stand has no other loads), loop_area_sampled_J
    (np.trapezoid of the record: with mu_s > mu_k the clamp force chatters near 50 kHz, +-15 % of its
    range; the record's interval means (``StandRecord``) do not alias it, point samples were 1 to 10 % off),
    friction_J_cycle, damping_J_cycle (contact and mass damping), secant_stiffness_N_m (force range /
    deflection range of the record, last cycle), dynamic_stiffness_N_m
    (first harmonic of force / amplitude, a least-squares fit: robust), loss_angle_deg, loss_factor (its
    tangent), reversal_stiffness_N_m (``reversal_stiffness``), force_amplitude_N, inertial_amplitude_N and
    inertial_ratio (first harmonic of the momentum's rate, and over the force's), wall_s,
    simulated_s (reached), duration_s, steps, dt_s, history (arrays, or None).
    """
    _check_stand(amplitude, frequency, cycles)      # before a preload that may take minutes
    if not isinstance(pre, Preloaded):
        pre = preload(pre, friction=friction if friction is not None else Friction(0.0), **preload_kw)
    csv = None
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        csv = io_mod.CSVAppender(Path(out_dir) / "force_deflection.csv", STAND_CSV, at=resume.part("stand")[0]["csv"]
                                 if resume else None, header_comment=(
            f"stand test {pre.spring.name}: amplitude {amplitude} m, frequency {frequency} Hz, cycles {cycles}, "
            f"offset {offset} m; deflection = clamp up from the preloaded state, force = net upward clamp force"))
    try:
        st, duration, t_ramp, every, _, record = stand_state(pre, amplitude, frequency, cycles, offset, friction,
                                                            t_ramp, samples_per_cycle, damping_alpha, csv,
                                                            keep_history, resume)
        if checkpoints:
            checkpoints.parts["stand"] = record.checkpoint
        t0 = time.perf_counter()
        status, _ = run(st, duration, out_dir=out_dir, vtu_every=STAND_VTU_EVERY if out_dir else None,
                        progress=progress, on_sample=record, label="stand", checkpoints=checkpoints, resume=resume)
        wall = time.perf_counter() - t0
    finally:
        if csv:
            csv.close()
    last = dict.fromkeys(("loop_area_J", "loop_area_sampled_J", "friction_J_cycle", "damping_J_cycle",
                          "secant_stiffness_N_m", "dynamic_stiffness_N_m", "loss_angle_deg", "loss_factor",
                          "reversal_stiffness_N_m", "kinetic_max_last_J", "force_amplitude_N", "force_peak_N",
                          "inertial_amplitude_N", "inertial_ratio"))
    if status == "done":
        last = _last_cycle(np.array(record.last), amplitude, frequency, t_ramp)
    h = None if record.history is None else np.array(record.history)
    return dict(status=status, **last, strain_energy_max_J=record.strain_max, wall_s=wall, simulated_s=st.time,
                duration_s=duration, steps=st.step, dt_s=st.dt, sample_every=every,
                history=None if h is None else dict(time_s=h[:, 0], deflection_m=h[:, 1], force_N=h[:, 2],
                                                    friction_J=h[:, 3], external_work_J=h[:, 7]),
                state=st, preload=pre)


def stand_random(pre, time_s, deflection_m, offset=0.0, friction=None, t_ramp=0.25, fade_s=0.25, sample_hz=1000.0,
                 progress=False):
    """The stand driven by a measured or simulated deflection history (e.g. a road run's spring deflection):
    clamp motion = a smooth ramp to ``offset`` over t_ramp, then offset + the deflection about its mean,
    faded in over ``fade_s`` (raised cosine: no jump in position or velocity). Measured after the fade-in:
    equivalent stiffness k_eq = cov(F, d) / var(d) (the least-squares line through the force-deflection
    cloud), the RMS and peak deflection about the mean, the friction power (J/s) and the clamp's work rate.
    Returns dict with those, samples, simulated_s, wall_s, dt_s."""
    t, d = np.asarray(time_s, float), np.asarray(deflection_m, float)
    if t.ndim != 1 or t.shape != d.shape or len(t) < 3 or not np.all(np.diff(t) > 0):
        raise ValueError("time_s / deflection_m: two 1-D arrays of one length (>= 3), times increasing")
    t = t - t[0]
    if not 0 <= fade_s < t[-1]:
        raise ValueError(f"fade_s={fade_s!r}: must lie in [0, {t[-1]:.4g}) s (the deflection history's length)")
    fade = np.where(t < fade_s, 0.5 * (1 - np.cos(np.pi * t / max(fade_s, 1e-300))), 1.0)
    tr = np.linspace(0.0, t_ramp, max(16, int(t_ramp * sample_hz)) + 1)
    motion = L.Curve(tuple(np.concatenate([tr, t_ramp + t[1:]])),
                     tuple(np.concatenate([offset * 0.5 * (1 - np.cos(np.pi * tr / t_ramp)),
                                           offset + (fade * (d - d.mean()))[1:]])))
    dt = pre.state.dt
    every = max(1, int(round(1.0 / (sample_hz * dt))))
    st = _continue(pre, motion, friction, replace(pre.solver, damping_alpha=0.0, energy_every=every * STAND_CHUNK))
    record = StandRecord(st, every, every * STAND_CHUNK, t_ramp + fade_s)
    record.start(st)
    t0 = time.perf_counter()
    run(st, t_ramp + t[-1], progress=progress, on_sample=record, label="stand random")
    rows = np.array(record.last)
    span = rows[-1, 0] - rows[0, 0]
    dd, ff = rows[:, 1] - rows[:, 1].mean(), rows[:, 2] - rows[:, 2].mean()
    return dict(equivalent_stiffness_N_m=float(dd @ ff / (dd @ dd)), deflection_rms_m=float(np.sqrt(np.mean(dd ** 2))),
                deflection_peak_m=float(np.abs(dd).max()), friction_power_W=float((rows[-1, 3] - rows[0, 3]) / span),
                clamp_power_W=float((rows[-1, 7] - rows[0, 7]) / span), samples=len(rows), measured_s=float(span),
                simulated_s=st.time, wall_s=time.perf_counter() - t0, dt_s=st.dt)
