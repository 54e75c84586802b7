"""The paper's plane front suspension with the FE leaf spring (paper Fig. 3, Table 3).

Rigid bodies (``loads.RigidBody``, vertical): the axle with wheels carries the spring's clamp stations
(the U-bolt seats), the body carries both eye pins (the front pin and the shackle, as rollers in z: the
centre bolt holds x, see ``stages``), the seat with the driver sits on the body through k_s, c_s; the
damper c acts between axle and body, the tyre k_t, c_t between the road and the axle. The spring's own
mass, its modes, contact and friction come from the FE model: no mass split is assumed.

Stages: 1 ``stages.preload`` (the clamp closes the centre gaps), 2 ``static_load`` (gravity and the
vehicle's weight, body held: the static equilibrium), 3 ``road_run`` (the body released onto the spring,
the road under the tyre). Stage 3 starts in equilibrium: the tyre's preload is the total weight, the
seat spring's the seat's weight, and the eye reactions of stage 2 equal the weight of body and seat.
"""

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal

from ..fe import loads as L
from ..fe.contact import Friction
from ..fe.solver import State, element_stress, relax, run
from ..fe.stress import Recorder, surface_von_mises
from ..files import write_json
from ..io import nodal_average
from ..leafspring.stages import StageMismatch, leaf_contacts, read_meta_npz, stage_content, stage_from, write_meta_npz
from .comfort import comfort_metrics
from .linear_model import GRAVITY, Vehicle

SIGNAL_COLUMNS = ("time_s", "road_m", "z_axle", "z_body", "z_seat", "acc_axle", "acc_body", "acc_seat",
                  "spring_force_N", "friction_J")


def _clamp_sets(mesh):
    return tuple(sorted(n for n in mesh.node_sets if n.startswith(("clamp_top@", "clamp_bottom@"))))


def _bolt():
    return [L.Fixed("bolt", "x"), L.Fixed("bolt_y", "y")]


def spring_weight(st):
    """Weight (N) of the FE spring as gravity sees it (the added mass of mass scaling included)."""
    return GRAVITY * float(st.node_mass.sum())


@dataclass
class Loaded:
    """Stage 2 result: the State in static equilibrium under the vehicle, its report, what stage 3 needs."""

    state: State
    report: dict
    preloaded: object
    vehicle: Vehicle
    friction: object


def static_load(pre, vehicle=Vehicle(), friction=None, t_ramp=None, tol=1e-7, force_tol=1e-5,
                max_steps=4_000_000):
    """Stage 2: gravity and the vehicle's weight on the preloaded spring, relaxed to static equilibrium.

    The body is held (eye pins fixed in z); the axle is a massless plate on the clamp stations pushed up
    by the tyre's static force less the axle's weight, g (m_spring + m_body + m_seat), both ramped in
    smoothly over t_ramp (default: that of the preload). Report: static deflection (axle travel),
    eye reaction (= the weight of body and seat at equilibrium), the eye force the preload left
    (its clamp closes the gaps with the eyes held), the secant rate between the two, residuals, the peak
    von Mises stress at the element centres and on the leaf surfaces (peak_surface_stress) and where it
    is (leaf, x), wall time.
    """
    friction = pre.friction if friction is None else friction
    t_ramp = t_ramp or pre.report["t_ramp_s"]
    st, w_spring, lift = _static_state(pre, vehicle, friction, t_ramp)
    st.continue_from(pre.state)
    eye0 = _eye_force(st)
    t0 = time.perf_counter()
    e = relax(st, tol=tol, force_tol=force_tol, max_steps=max_steps)
    eye = _eye_force(st)
    report = dict(static_deflection_m=st.bodies()["axle"]["u"], eye_reaction_N=eye,
                  body_and_seat_weight_N=GRAVITY * (vehicle.body_mass + vehicle.seat_and_driver_mass),
                  spring_weight_N=w_spring, axle_lift_N=lift, t_ramp_s=t_ramp,
                  preload_eye_force_N=eye0, secant_rate_N_m=(eye - eye0) / st.bodies()["axle"]["u"],
                  residual_kinetic_ratio=e["residual_kinetic_ratio"],
                  residual_force_ratio=e["residual_force_ratio"], steps=st.step, wall_s=time.perf_counter() - t0,
                  peak_stress=peak_stress(st, pre.spring),
                  peak_surface_stress=peak_stress(st, pre.spring, surface_von_mises(st)))
    return Loaded(st, report, pre, vehicle, friction)


def _static_state(pre, vehicle, friction, t_ramp):
    """The State ``static_load`` relaxes, not yet run, with the spring's weight and the axle's lift (N)."""
    mesh = pre.state.mesh
    ramp = L.Curve.smooth_ramp(t_ramp)
    w_spring = spring_weight(pre.state)
    lift = w_spring + GRAVITY * (vehicle.body_mass + vehicle.seat_and_driver_mass)
    loads = _bolt() + [L.Fixed("eye_front_pin", "z"), L.Fixed("eye_rear_pin", "z"),
                       L.RigidBody("axle", 0.0, _clamp_sets(mesh), "z", force=lift, curve=ramp),
                       L.Gravity(curve=ramp)]
    st = State(mesh, pre.spring.material, loads, pre.solver,
               contact=leaf_contacts(pre.spring, friction, **pre.contact_kw))
    return st, w_spring, lift


def loaded_content(loaded):
    """(meta, arrays) of a ``Loaded``: its preload (``stages.stage_content``), the static State's checkpoint,
    report, vehicle and friction. ``loaded_from`` rebuilds it."""
    pre_meta, pre_arrays = stage_content(loaded.preloaded)
    scalars, arrays = loaded.state.checkpoint()
    meta = dict(preload=pre_meta, state=scalars, report=loaded.report, vehicle=dataclasses.asdict(loaded.vehicle),
                friction=dataclasses.asdict(loaded.friction))
    return meta, {**{f"preload.{k}": a for k, a in pre_arrays.items()}, **{f"static.{k}": a for k, a in arrays.items()}}


def loaded_from(meta, arrays, path, spring=None, friction=None, solver=None, vehicle=None):
    """The ``Loaded`` of ``loaded_content``'s (meta, arrays); ``path`` names the file in errors. With ``spring``
    / ``friction`` / ``solver`` / ``vehicle`` given, it must have been made with them: else StageMismatch,
    naming ``path`` and what differs."""
    saved_vehicle, saved_friction = Vehicle(**meta["vehicle"]), Friction(**meta["friction"])
    if vehicle is not None and vehicle != saved_vehicle:
        diff = [k for k, v in dataclasses.asdict(vehicle).items() if meta["vehicle"].get(k) != v]
        raise StageMismatch(f"{path}: saved with another vehicle (differs in: {', '.join(diff)})")
    if friction is not None and friction != saved_friction:
        raise StageMismatch(f"{path}: saved with friction {saved_friction}, not {friction}")
    pre = stage_from(meta["preload"], {k[8:]: a for k, a in arrays.items() if k.startswith("preload.")}, path,
                     spring=spring, solver=solver)
    st = _static_state(pre, saved_vehicle, saved_friction, meta["report"]["t_ramp_s"])[0]
    st.restore(meta["state"], {k[7:]: a for k, a in arrays.items() if k.startswith("static.")})
    return Loaded(st, meta["report"], pre, saved_vehicle, saved_friction)


def save_loaded(loaded, path):
    """Write a ``Loaded`` (preload and static vehicle load) to one .npz (``loaded_content``); ``load_loaded``
    rebuilds it. Returns the path."""
    return write_meta_npz(path, *loaded_content(loaded))


def load_loaded(path, **expected):
    """The ``Loaded`` saved by ``save_loaded`` at ``path``; ``expected``: spring, friction, solver, vehicle it
    must have been made with (``loaded_from``; StageMismatch if not). ValueError if it is no such file."""
    what = "a saved loaded spring (.npz from save_loaded)"
    meta, arrays = read_meta_npz(path, what)
    missing = [k for k in ("preload", "state", "report", "vehicle", "friction") if k not in meta]
    if missing:
        raise ValueError(f"{path}: not {what}: no {', '.join(missing)}")
    return loaded_from(meta, arrays, Path(path), **expected)


def _eye_force(st):
    """Downward force (N) of the eye pins on the spring (the body's weight at the static equilibrium)."""
    return float(-(st.reaction("eye_front_pin")[2] + st.reaction("eye_rear_pin")[2]))


def peak_stress(st, spring, vm=None):
    """Where the von Mises (H-M-H) stress ``vm`` per element (default: at the element centres) is highest:
    value (Pa), leaf (1 = main), x (m) and x relative to half the leaf's length (0 = centre), plus the
    peak of every leaf."""
    vm = element_stress(st)[1] if vm is None else vm
    leaf = np.asarray(st.mesh.cell_data["leaf_id"])
    xc = st.mesh.points[st.mesh.hexes].mean(axis=1)[:, 0]
    per_leaf = []
    for k in range(1, len(spring.leaves) + 1):
        sel = np.where(leaf == k)[0]
        e = sel[np.argmax(vm[sel])]
        per_leaf.append(dict(leaf=k, von_mises_Pa=float(vm[e]), x_m=float(xc[e]),
                             x_rel=float(abs(xc[e]) / (spring.leaves[k - 1].length / 2))))
    top = max(per_leaf, key=lambda d: d["von_mises_Pa"])
    nodal = nodal_average(st.mesh.hexes, st.n_nodes, vm, st.vol.to_numpy())
    return dict(top, per_leaf=per_leaf, nodal_max_Pa=float(nodal.max()))


ROAD_TABLE_HZ = 10000.0
ENERGY_SAMPLES = 10      # signal samples at fs between a road run's energy samples (checks, energy.csv, VTU)


def road_curve(road, fade=0.5):
    """The road under the tyre as a load Curve (m, from its start), faded in over ``fade`` s with a smooth
    ramp (a step in elevation or slope would kick the axle). The profile is sampled at ROAD_TABLE_HZ (the
    same harmonics and phases as at road.fs): the tyre damper sees the slope of the piecewise-linear table,
    whose steps at 1 kHz put broadband force noise on the axle. Returns (Curve, time_s, road_m)."""
    time_s, _, z = dataclasses.replace(road, fs=max(road.fs, ROAD_TABLE_HZ)).profile()
    if not 0 <= fade < road.duration:
        raise ValueError(f"fade={fade!r}: must lie in [0, road duration {road.duration} s)")
    w = np.ones_like(time_s) if fade == 0 else np.clip(time_s / fade, 0, 1)
    w = 0.5 * (1 - np.cos(np.pi * w))
    w[time_s >= fade] = 1.0
    z = (z - z[0]) * w
    return L.Curve(tuple(time_s), tuple(z)), time_s, z


def road_loads(loaded, curve):
    """Stage 3 loads: axle, body and seat bodies, gravity, tyre, damper, seat suspension, road."""
    v = loaded.vehicle
    mesh = loaded.state.mesh
    w_total = spring_weight(loaded.state) + GRAVITY * (v.axle_mass_with_wheels + v.body_mass + v.seat_and_driver_mass)
    return _bolt() + [
        L.RigidBody("axle", v.axle_mass_with_wheels, _clamp_sets(mesh), "z"),
        L.RigidBody("body", v.body_mass, ("eye_front_pin", "eye_rear_pin"), "z"),
        L.RigidBody("seat", v.seat_and_driver_mass, (), "z"),
        L.Gravity(),
        L.SpringDamper("road", "axle", v.tyre_radial_stiffness_kt, v.tyre_damping_ct, preload=w_total),
        L.SpringDamper("axle", "body", 0.0, v.suspension_damping_c),
        L.SpringDamper("body", "seat", v.seat_stiffness_ks, v.seat_damping_cs,
                       preload=GRAVITY * v.seat_and_driver_mass),
        L.RoadInput(curve)]


def _acceleration(time_s, velocity, decimate):
    """Mean acceleration over each sample interval (difference of velocities), then ``decimate`` x
    down-sampled with a zero-phase anti-alias filter: the spring's own modes (hundreds of Hz) must not
    alias into the 0.5-80 Hz comfort band."""
    a = np.diff(velocity) / np.diff(time_s)
    t = 0.5 * (time_s[1:] + time_s[:-1])
    if decimate > 1:
        a = signal.decimate(a, decimate, ftype="fir", zero_phase=True)
        t = t[::decimate][:len(a)]
    return t, a


class SignalRecord:
    """signals.csv as the run goes: the bodies' samples at fs * oversample (rows of time, z and v of axle,
    body and seat, friction energy) become SIGNAL_COLUMNS at fs in blocks of BLOCK rows, each computed with
    enough samples on both sides (the anti-alias filter's half length and the spring force's central
    difference) that it equals the whole record's; only the first block and the last (``close``) see the
    record's ends. Memory: one block, whatever the duration. Without ``path`` the columns stay in memory."""

    BLOCK = 1024

    def __init__(self, loaded, curve, decimate, path=None, header=None, at=None):
        from ..io import CSVAppender
        self.loaded, self.curve, self.dec = loaded, curve, decimate
        self.margin = 10 + 1      # outputs: scipy's FIR decimate filters over +-10 of them, the difference 1 more
        self.rows, self.r0, self.emitted = [], 0, 0
        self.csv = CSVAppender(path, SIGNAL_COLUMNS, header, at=at) if path else None
        self.blocks = []

    def append(self, row):
        self.rows.append(row)
        if len(self.rows) >= self.dec * (self.BLOCK + 2 * self.margin) + 2:
            self._emit(final=False)

    def _emit(self, final):
        h = np.array(self.rows)
        t = h[:, 0]
        ta, acc = zip(*(_acceleration(t, h[:, j], self.dec) for j in (4, 5, 6)))
        ts = ta[0]
        z = {name: np.interp(ts, t, h[:, j]) for name, j in (("z_axle", 1), ("z_body", 2), ("z_seat", 3))}
        sig = dict(time_s=ts, road_m=self.curve(ts), **z, acc_axle=acc[0], acc_body=acc[1], acc_seat=acc[2],
                   friction_J=np.interp(ts, t, h[:, 7]))
        sig["spring_force_N"] = _spring_force(self.loaded, sig)
        k0 = self.r0 // self.dec          # output index of the block's first value
        # the last output whose filter window (up to sample dec * k + 10 dec) and whose neighbour lie in the block
        end = len(ts) if final else (self.r0 + len(h) - 2 - 10 * self.dec) // self.dec - k0
        block = np.column_stack([sig[c] for c in SIGNAL_COLUMNS])[self.emitted - k0:end]
        if self.csv:
            self.csv.extend(block)
        else:
            self.blocks.append(block)
        self.emitted = k0 + end
        self.r0 = self.dec * (self.emitted - self.margin)
        del self.rows[:self.r0 - k0 * self.dec]

    def checkpoint(self):
        return (dict(csv=self.csv.tell() if self.csv else None, r0=self.r0, emitted=self.emitted),
                dict(rows=np.array(self.rows).reshape(-1, 8)))

    def restore(self, meta, arrays):
        self.rows = [tuple(r) for r in arrays["rows"]]
        self.r0, self.emitted = meta["r0"], meta["emitted"]

    def close(self):
        """The record's end: the rest of the rows."""
        if len(self.rows) > 1:
            self._emit(final=True)
            self.rows = []
        if self.csv:
            self.csv.close()

    def columns(self):
        """{column: array} of the whole record (read back from the CSV)."""
        from ..io import read_csv
        if self.csv:
            return read_csv(self.csv.path)
        rows = np.concatenate(self.blocks) if self.blocks else np.empty((0, len(SIGNAL_COLUMNS)))
        return dict(zip(SIGNAL_COLUMNS, rows.T))


def _recorder_part(recorder):
    """Checkpoint part of a stress Recorder: its rows so far (the running peak map is the State's)."""
    return dict(times=recorder.times), dict(hist=np.array(recorder.hist).reshape(len(recorder.hist), len(recorder.spots), 4))


def _restore_recorder(recorder, meta, arrays):
    recorder.hist = list(arrays["hist"])
    recorder.times = list(meta["times"])


def road_run(loaded, road, friction=None, out_dir=None, fs=1000.0, oversample=4, fade=0.5, t_skip=None,
             vtu_every=None, progress=True, label="road", exposure_h=8.0, on_sample=None, hot_spots=(),
             checkpoints=None, resume=None):
    """Stage 3: the vehicle on the road (a ``road.Road``) from the static equilibrium of ``loaded``.

    Velocities of axle, body and seat are sampled at fs * oversample; accelerations are their
    differences, anti-alias filtered down to fs. Comfort metrics (ISO 2631-1, ``comfort_metrics``) skip
    the first t_skip s (default: the fade-in plus 0.5 s). Writes into ``out_dir`` (if given):
    signals.csv (SIGNAL_COLUMNS at fs) and energy.csv (every ENERGY_SAMPLES / fs s) as the run goes
    (``SignalRecord``), vtu/ (every ``vtu_every`` energy samples) and report.json; on_sample(st, energies) is
    called at every energy sample. The bodies and the hot spots are sampled inside the step loop
    (``State.set_trace``). Surface stresses (``stress.Recorder``): per leaf the element of highest surface von
    Mises under the static load, and the ``hot_spots`` named, sampled at fs into stress.csv, the peak map of
    the run (from samples at fs * oversample) in stress_peak/ (report 'stress'); the spring's S-N curve goes into the report ('sn_curve') for
    ``taichi-leaf fatigue``. checkpoints / resume: see ``solver.run`` (signals and stresses are part of
    them). A run stopped by SIGINT / SIGTERM has status 'interrupted' and no comfort metrics (its files
    end where it stopped). Returns the report dict (with the signals under 'signals').
    """
    friction = loaded.friction if friction is None else friction
    pre = loaded.preloaded
    curve, _, _ = road_curve(road, fade)
    t_skip = fade + 0.5 if t_skip is None else t_skip
    if not 0 <= t_skip <= road.duration - 1.0:
        raise ValueError(f"t_skip={t_skip!r} s leaves under 1 s of the {road.duration} s road for the metrics")
    every = max(1, int(round(1.0 / (fs * oversample * loaded.state.dt))))
    dec = int(oversample)
    # bodies and hot spots are traced every `every` steps inside the step loop, energies sampled between
    solver = dataclasses.replace(pre.solver, damping_alpha=0.0, energy_every=every * dec * ENERGY_SAMPLES)
    st = State(loaded.state.mesh, pre.spring.material, road_loads(loaded, curve), solver,
               contact=leaf_contacts(pre.spring, friction, **pre.contact_kw))
    st.continue_from(loaded.state)
    recorder = Recorder(st, hot_spots)
    st.set_trace(every, every * dec * ENERGY_SAMPLES, elements=recorder.elements)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    signals = SignalRecord(loaded, curve, dec, out / "signals.csv" if out else None,
                           f"road run {label}: z from static equilibrium (m, up), accelerations m/s^2, spring "
                           f"force on the body (N)", at=resume.part("signals")[0]["csv"] if resume else None)
    if resume is not None:
        signals.restore(*resume.part("signals"))
        _restore_recorder(recorder, *resume.part("stress"))
    if checkpoints:
        checkpoints.parts.update(signals=signals.checkpoint, stress=lambda: _recorder_part(recorder))

    def sample(st, e, rows=None):
        rows = st.trace_rows() if rows is None else rows
        f = st.trace_fields(rows)
        b = [f["bodies"][n] for n in ("axle", "body", "seat")]
        for r in zip(f["time_s"], *(u for u, v in b), *(v for u, v in b), f["friction_J"]):
            signals.append(r)
        recorder.sample(rows[f["step"] % (every * dec) == 0])   # stresses at fs
        if on_sample:
            on_sample(st, e)

    if resume is None:
        sample(st, st.energies(), st.trace_now()[None])
    t0 = time.perf_counter()
    try:
        status, e = run(st, road.duration, out_dir=out, vtu_every=vtu_every, progress=progress, on_sample=sample,
                        label=label, checkpoints=checkpoints, resume=resume)
    finally:
        signals.close()
    wall = time.perf_counter() - t0
    sig = signals.columns()
    keep = sig["time_s"] >= t_skip
    metrics = None if status != "done" else comfort_metrics(
        sig["time_s"][keep], sig["acc_axle"][keep], sig["acc_body"][keep], sig["acc_seat"][keep], exposure_h=exposure_h)
    report = dict(status=status, simulated_s=float(st.time), wall_s=wall, real_time_factor=float(st.time / wall),
                  dt_s=st.dt, steps=st.step, elements=st.n_elements, added_mass_kg=st.ts.added_mass,
                  added_mass_percent=float(st.ts.added_mass_percent), friction=friction.name,
                  road=dict(road_class=road.road_class, speed_m_s=road.speed, duration_s=road.duration,
                            seed=road.seed, fade_s=fade), t_skip_s=t_skip, friction_J=float(e["friction_J"]),
                  balance_error_J=float(e["balance_error_J"]), comfort=metrics, static=loaded.report,
                  stress=recorder.report(out), sn_curve=dataclasses.asdict(pre.spring.fatigue))
    if out is not None:
        write_json(out / "report.json", report)
    report["signals"] = sig
    return report


def _spring_force(loaded, sig):
    """Force (N) of the spring on the body from the body's equation of motion (damper and seat forces
    from the sampled motions)."""
    v = loaded.vehicle
    seat_travel = sig["z_seat"] - sig["z_body"]
    seat = (GRAVITY * v.seat_and_driver_mass - v.seat_stiffness_ks * seat_travel
            - v.seat_damping_cs * np.gradient(seat_travel, sig["time_s"]))      # compression force of the seat
    damper = v.suspension_damping_c * np.gradient(sig["z_body"] - sig["z_axle"], sig["time_s"])
    return v.body_mass * (sig["acc_body"] + GRAVITY) + seat + damper
