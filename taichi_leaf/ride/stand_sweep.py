"""Amplitude-dependent stiffness and damping of a spring on the stand (issue 12 item 2).

Stand cycles (``stages.stand_test``) at one frequency and offset over a range of amplitudes for each
friction, from one frictionless preload: first-harmonic (dynamic) stiffness, loss factor, loop area and
the slope right after a reversal, beside the spring's frictionless beam-theory rates and the bonded-stack
bound; the amplitude at which the stack breaks loose; and a random-input case, the stand driven by the
spring deflection of the paper's vehicle (``linear_model``, Table 3) on an ISO 8608 road.
A multi-leaf spring is known to be far stiffer at sub-millimetre amplitudes than its nominal rate: the
leaves stick until the interleaf shear reaches mu N (Cebon, Vehicle System Dynamics 15, 1986; Fancher
et al., UMTRI 1980).
"""

import math
import time
from pathlib import Path

import numpy as np

from ..fe.contact import Friction, friction_preset
from ..leafspring.spring import rate_stepped_stack

AMPLITUDES = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
FRICTIONS = ("none", "graphite_grease", "dry_clean", "rusty_dry")
COLUMNS = ("friction", "amplitude_m", "dynamic_stiffness_N_m", "loss_factor", "loop_area_J", "reversal_stiffness_N_m",
           "secant_stiffness_N_m", "friction_J_cycle", "inertial_ratio", "wall_s")
RANDOM_COLUMNS = ("friction", "road_class", "deflection_rms_m", "deflection_peak_m", "equivalent_stiffness_N_m",
                  "sine_stiffness_at_peak_N_m", "friction_power_W", "wall_s")


def friction_of(name):
    """A Table 2 preset by name, or "none" (mu = 0)."""
    return Friction(0.0) if name == "none" else friction_preset(name)


def road_deflection(road_class="A", speed=20.0, duration=2.0, seed=1, fs=1000.0, skip=1.0):
    """(time_s, deflection_m): spring deflection (axle minus body, compression > 0) of the paper's vehicle
    (linear_model: Table 3, frictionless spring rate) on an ISO 8608 road; the first ``skip`` s (the start
    from rest) left out."""
    from . import linear_model
    from .road import Road

    r = linear_model.road_response(Road(road_class, speed, duration + skip, seed, fs))
    keep = r["time_s"] >= skip - 1e-12
    return r["time_s"][keep] - r["time_s"][keep][0], (r["z_axle"] - r["z_body"])[keep]


def break_loose(amplitudes, stiffness, stiffness_free):
    """Amplitude (m) at which the dynamic stiffness has fallen half-way from its smallest-amplitude value
    to the frictionless one (linear in log amplitude between the sweep's points); None if it stays above."""
    a, k = np.asarray(amplitudes, float), np.asarray(stiffness, float)
    order = np.argsort(a)
    a, k = a[order], k[order]
    mid = 0.5 * (k[0] + stiffness_free)
    for i in range(1, len(a)):
        if k[i] <= mid:
            s = (k[i - 1] - mid) / (k[i - 1] - k[i])
            return float(math.exp(math.log(a[i - 1]) + s * (math.log(a[i]) - math.log(a[i - 1]))))
    return None


def _interp_log(x, xs, ys):
    """ys at x, linear in log xs (clamped to the ends)."""
    order = np.argsort(xs)
    return float(np.interp(math.log(x), np.log(np.asarray(xs, float)[order]), np.asarray(ys, float)[order]))


def sweep(pre, amplitudes=AMPLITUDES, frictions=FRICTIONS, frequency=2.0, cycles=2, offset=0.01, random_s=2.0,
          road_class="A", seed=1, progress=True, cases=None, random_frictions=None, out=None):
    """Stand cycles of ``pre`` (a frictionless ``stages.Preloaded``) for every friction and amplitude, the
    last of ``cycles`` measured, and with ``random_s`` > 0 a random-input run per friction (``road_deflection``
    of that many seconds about the same offset, ramp and fade-in of half a cycle each). Returns dict(rows
    (COLUMNS), random (RANDOM_COLUMNS),
    references: rate_stepped_stack_N_m / rate_tip_contact_N_m (frictionless beam theory), rate_bonded_N_m,
    frictionless_dynamic_N_m (the mu = 0 run of the largest amplitude),
    breakaway: friction -> dict(amplitude_m (``break_loose``), small_over_free: stiffness at the smallest
    amplitude over the frictionless one, small_over_bonded). cases: (friction, amplitude) pairs instead of
    every friction at every amplitude; random_frictions: those of the random runs (default ``frictions``);
    out: a folder that ``write`` refreshes after every run (an interrupted sweep keeps what it did)."""
    from tqdm import tqdm

    from ..leafspring.stages import stand_random, stand_test

    spring = pre.spring
    cases = list(cases or [(f, a) for f in frictions for a in amplitudes])
    frictions = tuple(dict.fromkeys(f for f, _ in cases))
    random_frictions = frictions if random_frictions is None else tuple(random_frictions)
    rows, random_rows = [], []
    settings = dict(spring=spring.name, elements=pre.state.n_elements, dt_s=pre.state.dt, frequency_hz=frequency,
                    cycles=cycles, offset_m=offset, random_s=random_s, road_class=road_class, seed=seed)
    with tqdm(total=len(cases) + (len(random_frictions) if random_s else 0), desc="stand sweep", unit="run",
              disable=not progress) as bar:
        for name, a in cases:
            r = stand_test(pre, a, frequency, cycles=cycles, offset=offset, friction=friction_of(name),
                           keep_history=False)
            if r["status"] != "done":
                raise KeyboardInterrupt
            rows.append(dict(friction=name, amplitude_m=a, **{k: r[k] for k in COLUMNS[2:]}))
            bar.set_postfix_str(f"{name} +-{1e3 * a:g} mm")
            bar.update()
            if out is not None:
                write(_summary(spring, rows, random_rows, frictions, settings), out)
        if random_s:
            t, d = road_deflection(road_class, duration=random_s, seed=seed)
            for name in random_frictions:
                r = stand_random(pre, t, d, offset=offset, friction=friction_of(name), t_ramp=0.5 / frequency,
                                 fade_s=0.5 / frequency)
                mine = [x for x in rows if x["friction"] == name]
                random_rows.append(dict(
                    friction=name, road_class=road_class, **{k: r[k] for k in RANDOM_COLUMNS[2:5]},
                    sine_stiffness_at_peak_N_m=_interp_log(r["deflection_peak_m"], [x["amplitude_m"] for x in mine],
                                                           [x["dynamic_stiffness_N_m"] for x in mine]),
                    friction_power_W=r["friction_power_W"], wall_s=r["wall_s"]))
                bar.update()
                if out is not None:
                    write(_summary(spring, rows, random_rows, frictions, settings), out)
    return _summary(spring, rows, random_rows, frictions, settings)


def _summary(spring, rows, random_rows, frictions, settings):
    """sweep's result from its rows: references and break-loose amplitudes."""
    from ..leafspring.stages import rate_tip_contact

    refs = dict(rate_stepped_stack_N_m=float(rate_stepped_stack(spring)),
                rate_tip_contact_N_m=float(rate_tip_contact(spring)),
                rate_bonded_N_m=float(rate_stepped_stack(spring, bonded=True)))
    # the frictionless stiffness from the mu = 0 run of the largest amplitude: its force stands highest above
    # the ringing that the ramp leaves (friction damps it, mu = 0 hardly), beam theory without such a run
    free = sorted((x for x in rows if x["friction"] == "none"), key=lambda x: x["amplitude_m"])
    k_free = free[-1]["dynamic_stiffness_N_m"] if free else refs["rate_stepped_stack_N_m"]
    refs["frictionless_dynamic_N_m"] = k_free if free else None
    breakaway = {}
    for name in frictions:
        mine = sorted((x for x in rows if x["friction"] == name), key=lambda x: x["amplitude_m"])
        if name == "none" or not mine:
            continue
        k = [x["dynamic_stiffness_N_m"] for x in mine]
        breakaway[name] = dict(amplitude_m=break_loose([x["amplitude_m"] for x in mine], k, k_free),
                               small_over_free=k[0] / k_free, small_over_bonded=k[0] / refs["rate_bonded_N_m"])
    return dict(rows=rows, random=random_rows, references=refs, breakaway=breakaway, settings=dict(settings))


def _write_table(path, rows, columns):
    """CSV with a header; numbers in repr precision, None as an empty field."""
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r[c] is None else repr(float(r[c])) if not isinstance(r[c], str) else r[c]
                        for c in columns])


def write(result, out):
    """sweep.csv, random.csv (if any) and sweep.json (references, break-loose amplitudes, settings) in ``out``."""
    from ..files import write_json

    out = Path(out)
    _write_table(out / "sweep.csv", result["rows"], COLUMNS)
    if result["random"]:
        _write_table(out / "random.csv", result["random"], RANDOM_COLUMNS)
    write_json(out / "sweep.json", {k: v for k, v in result.items() if k not in ("rows", "random")})
    return out


def run_sweep(spring, out, mesh=None, scaling="auto", progress=True, **kw):
    """The frictionless preload of ``spring`` (a Spring; ``mesh``: other divisions, keys of study.ROAD_MESH)
    with ``stages.quasi_static_solver(scaling)``, then ``sweep`` (keywords), written to ``out``."""
    from ..leafspring.stages import preload, quasi_static_solver
    from .study import remesh

    spring = spring if mesh is None else remesh(spring, mesh)
    t0 = time.perf_counter()
    pre = preload(spring, solver=quasi_static_solver(scaling))
    result = sweep(pre, progress=progress, out=out, **kw)
    result["settings"].update(scaling=scaling, mesh=mesh, preload_wall_s=pre.report["wall_s"],
                              wall_s=time.perf_counter() - t0)
    write(result, out)
    return result
