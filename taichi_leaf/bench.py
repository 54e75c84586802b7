"""Benchmark of the hex8 step: element-cycles per second of the Taichi kernels and of the numpy baseline.

One element-cycle = one element's force update plus the nodal update it implies. Both codes step the same
block (5 mm steel hexes, one end fixed, a tip load) in the same process; figures are medians of repeats,
after a warm-up that keeps kernel compilation out of them.
"""

import math
import statistics
import time
from pathlib import Path

import numpy as np

from .fe import hex8, loads
from .fe import mesh as meshmod
from .fe.config import Material, Solver


def block_for(n_elements):
    """A block of 5 mm hexes with about n_elements elements, 4:2:1 divisions."""
    nz = max(1, round((n_elements / 8) ** (1 / 3)))
    nx, ny = 4 * nz, 2 * nz
    return meshmod.box_mesh(0.005 * nx, 0.005 * ny, 0.005 * nz, nx, ny, nz)


def numpy_step(x, v, hexes, geo, material, mass, dt, fixed):
    """One central-difference step the way a numpy user would write it (vectorised, np.add.at assembly)."""
    fe = hex8.internal_forces(x[hexes], geo, material)[0]
    f = np.zeros_like(x)
    np.add.at(f, hexes.ravel(), fe.reshape(-1, 3))
    v -= dt * f / mass[:, None]
    v[fixed] = 0.0
    x += dt * v


def _median_rate(fn, n_elements, steps, repeats):
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(steps)
        rates.append(n_elements * steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_size(n_elements, loops=("fused", "parallel"), repeats=5, target_s=0.5, numpy_repeats=3):
    from .fe.solver import State

    m = block_for(n_elements)
    ne = m.n_elements
    material = Material()
    bc = [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, -100.0))]
    out = dict(elements=ne, nodes=m.n_nodes)
    for loop in loops:
        st = State(m, material, bc, Solver(), loop=loop)
        st.advance(2)                                   # warm-up: compile / load the kernels
        t0 = time.perf_counter()
        st.advance(3)
        per_step = (time.perf_counter() - t0) / 3
        steps = max(3, int(target_s / max(per_step, 1e-7)))
        out[f"taichi_{loop}_cycles_per_s"] = _median_rate(st.advance, ne, steps, repeats)
    out["taichi_cycles_per_s"] = max(out[f"taichi_{loop}_cycles_per_s"] for loop in loops)
    out["taichi_best_loop"] = max(loops, key=lambda loop: out[f"taichi_{loop}_cycles_per_s"])

    geo = hex8.element_geometry(m.points[m.hexes], material)
    mass = np.zeros(m.n_nodes)
    np.add.at(mass, m.hexes.ravel(), geo["node_mass"].ravel())
    x, v = m.points.copy(), np.zeros_like(m.points)
    fixed = m.node_sets["x0"]
    dt = st.dt
    step = lambda n: [numpy_step(x, v, m.hexes, geo, material, mass, dt, fixed) for _ in range(n)]
    t0 = time.perf_counter()
    step(1)
    steps = max(1, int(target_s / (time.perf_counter() - t0)))
    out["numpy_cycles_per_s"] = _median_rate(step, ne, steps, numpy_repeats)
    out["ratio_taichi_over_numpy"] = out["taichi_cycles_per_s"] / out["numpy_cycles_per_s"]
    return out


def vtu_overhead(n_elements=1000, samples=60, repeats=5):
    """Wall-time cost of VTU output at the default interval: run with and without it, same model.

    The first (untimed) pass compiles the result kernels; the figure is the ratio of medians.
    """
    import tempfile

    from .fe.solver import DEFAULT_VTU_EVERY, State, run

    m = block_for(n_elements)
    bc = [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, -100.0))]
    times = {False: [], True: []}
    for k in range(repeats + 1):
        for with_vtu in (False, True):
            st = State(m, Material(), bc, Solver())
            st.advance(2)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run(st, samples * st.solver.energy_every * st.dt, out_dir=tmp, progress=False,
                    vtu_every=DEFAULT_VTU_EVERY if with_vtu else None)
                if k:
                    times[with_vtu].append(time.perf_counter() - t0)
    base, with_io = statistics.median(times[False]), statistics.median(times[True])
    return dict(elements=m.n_elements, steps_between_vtu=DEFAULT_VTU_EVERY * Solver().energy_every,
                run_s=base, run_with_vtu_s=with_io, vtu_overhead_percent=100 * (with_io / base - 1))


def _step_time(st, steps, repeats=3):
    st.advance(2)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        st.advance(steps)
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times)


def contact_scaling(face_counts=(1000, 10000, 100000), steps=20):
    """Contact time per step (search every Solver.contact_search_every steps + forces) for two stacked
    plates with n faces each on the interface: the same step with and without the contact pair."""
    from .fe.contact import ContactPair, Friction
    from .fe.solver import State

    rows = []
    for n in face_counts:
        k = max(2, round(math.sqrt(n)))
        plate = meshmod.box_mesh(0.005 * k, 0.005 * k, 0.004, k, k, 1)
        upper = meshmod.box_mesh(0.005 * k, 0.005 * k, 0.004, k, k, 1, origin=(0.0011, 0.0013, 0.004))
        m = meshmod.merge(lower=plate, upper=upper)
        bc = [loads.Fixed("lower.z0"), loads.NodalForce("upper.z1", (0.0, 0.0, -10.0 * n))]
        pair = ContactPair("upper.z0", "lower.z1", Friction(0.2))
        with_c = State(m, Material(), bc, Solver(), contact=[pair])
        without = State(m, Material(), bc, Solver(), loop=with_c.loop)
        t_with, t_without = _step_time(with_c, steps), _step_time(without, steps)
        rows.append(dict(faces=k * k, elements=m.n_elements, loop=with_c.loop, step_s=t_with,
                         contact_s_per_step=max(t_with - t_without, 0.0), contact_share=1 - t_without / t_with))
    x = np.log([r["faces"] for r in rows])
    y = np.log([max(r["contact_s_per_step"], 1e-12) for r in rows])
    exponent = float(np.polyfit(x, y, 1)[0]) if len(rows) > 1 else float("nan")
    return dict(rows=rows, scaling_exponent=exponent)


def spring_contact_share(spring_file, steps=200):
    """Share of a step spent in leaf contact for a spring definition (one-pass pairs between leaves)."""
    from .fe.contact import ContactPair, Friction
    from .fe.solver import State
    from .leafspring.spring import build_mesh, load_spring

    spring = load_spring(spring_file)
    m = build_mesh(spring)
    n = len(spring.leaves)
    pairs = [ContactPair(f"leaf_{k + 1}_top", f"leaf_{k}_bottom", Friction(0.15), symmetric=False)
             for k in range(1, n)]
    bc = [loads.Fixed("clamp")]
    with_c = State(m, spring.material, bc, Solver(), contact=pairs)
    without = State(m, spring.material, bc, Solver())
    t_with, t_without = _step_time(with_c, steps), _step_time(without, steps)
    return dict(spring=str(spring_file), elements=m.n_elements, slave_nodes=int(len(with_c.contact_data["sl_node"])),
                step_s=t_with, contact_share=1 - t_without / t_with, loop=with_c.loop)


def run_benchmark(sizes=(1000, 10000, 100000), loops=("fused", "parallel"), repeats=5, vtu_samples=60):
    import platform

    import taichi as ti

    arch = ti.lang.impl.current_cfg().arch
    if arch not in (ti.x64, ti.arm64):
        loops = ("parallel",)   # the fused serial loop is a CPU strategy
    results = [bench_size(n, loops, repeats) for n in sizes]
    return dict(arch=str(arch).split(".")[-1], machine=platform.processor() or platform.machine(),
                cpu_count=__import__("os").cpu_count(), results=results,
                vtu_output=vtu_overhead(samples=vtu_samples, repeats=repeats))


def _state_path(state, k, scaling):
    """File of run k's saved stage: ``state`` itself for the first run, STATE.<scaling>.npz beside it for the
    others (None without a state)."""
    return None if state is None else Path(state) if k == 0 else Path(state).with_suffix(f".{scaling}.npz")


def _stand_preload(spring, solver, state):
    """The frictionless preload of ``spring`` with ``solver``: from ``state`` (.npz) if it was saved with
    them, else computed (and saved there). Returns (Preloaded, note: stages.saved_or_made)."""
    from .fe.contact import Friction
    from .leafspring.stages import load_stage, preload, save_stage, saved_or_made

    return saved_or_made(state, lambda p: load_stage(p, spring=spring, friction=Friction(0.0), solver=solver),
                         lambda: preload(spring, solver=solver), save_stage)


def stand_benchmark(spring_file, frequency=2.0, amplitude=0.005, offset=0.01, friction="dry_clean",
                    simulated_s=None, state=None, scalings=("none", "auto"), mesh=None, warmup_samples=2):
    """The test stand (``stages.stand_test``'s State, sampler and run loop) from the preloaded spring, once
    per scaling (``stages.quasi_static_solver``: default the unscaled model and the default fibre-scaled
    one) on the same stroke: the half-cycle ramp and one cycle, or with ``simulated_s`` only that much of
    the ramp (no loop then). state: a saved preload (.npz) of the first scaling, reused if it matches and
    written otherwise; the others' beside it (``pre.auto.npz``). Each run reports its step, added mass,
    wall time per simulated second, real-time factor, preload wall time and, over a whole cycle, loop
    area, dynamic stiffness and inertial force with their change against the first run. mesh: other mesh
    divisions (keys of study.ROAD_MESH), default the spring file's."""
    from .fe.contact import friction_preset
    from .fe.solver import run
    from .leafspring.spring import load_spring
    from .leafspring.stages import _last_cycle, quasi_static_solver, stand_state
    from .ride.study import remesh

    spring = load_spring(spring_file)
    spring = spring if mesh is None else remesh(spring, mesh)
    rows = []
    for k, scaling in enumerate(scalings):
        path = _state_path(state, k, scaling)
        t0 = time.perf_counter()
        pre, note = _stand_preload(spring, quasi_static_solver(scaling), path)
        preload_total = time.perf_counter() - t0          # with the State's set-up and the fibre planner
        st, duration, t_ramp, every, _, record = stand_state(pre, amplitude, frequency, 1, offset,
                                                             friction_preset(friction), keep_history=False)
        st.advance(warmup_samples * every)            # kernels compiled / loaded outside the timing
        step0, t_start = st.step, st.time
        t0 = time.perf_counter()
        run(st, simulated_s or duration - t_start, progress=False, on_sample=record, label="stand bench")
        wall = time.perf_counter() - t0
        steps, simulated = st.step - step0, st.time - t_start
        ts = st.ts
        cycle = _last_cycle(np.array(record.last), amplitude, frequency, t_ramp) if simulated_s is None else {}
        rows.append(dict(scaling=scaling, dt_s=st.dt, dt_critical_s=ts.dt_critical, dt_stable_s=ts.dt_stable,
                         mass_scaling=st.solver.mass_scaling_dt is not None,
                         fibre_scaling_dt=st.solver.fibre_scaling_dt,
                         added_mass_kg=ts.added_mass, added_mass_percent=float(ts.added_mass_percent),
                         fibre_inertia_kg=ts.fibre["inertia_kg"] if ts.fibre else 0.0, simulated_s=simulated,
                         steps=steps, sample_every=every, wall_s=wall, wall_s_per_simulated_s=wall / simulated,
                         real_time_factor=simulated / wall, steps_per_s=steps / wall,
                         element_cycles_per_s=steps * st.n_elements / wall, cycle_simulated_s=duration,
                         cycle_wall_s_estimate=duration * wall / simulated, preload_wall_s=pre.report["wall_s"],
                         preload_total_s=preload_total,
                         preload_steps=pre.report["steps"], preload_reused=note["reused"],
                         **{key: cycle.get(key) for key in ("loop_area_J", "friction_J_cycle", "dynamic_stiffness_N_m",
                                                            "loss_angle_deg", "force_amplitude_N",
                                                            "inertial_amplitude_N", "inertial_ratio")}))
    base = rows[0]
    for r in rows:
        r["speedup"] = base["wall_s_per_simulated_s"] / r["wall_s_per_simulated_s"]
        for key, name in (("loop_area_J", "loop_area"), ("dynamic_stiffness_N_m", "dynamic_stiffness")):
            r[f"{name}_change_percent"] = None if r[key] is None else 100 * (r[key] / base[key] - 1)
    return dict(spring=str(spring_file), elements=st.n_elements, nodes=st.n_nodes,
                slave_nodes=int(len(st.contact_data["sl_node"])), loop=st.loop, friction=friction,
                frequency_hz=frequency, amplitude_m=amplitude, offset_m=offset,
                part_of_run="ramp and one cycle" if simulated_s is None else "start of the ramp to the low point",
                runs=rows)


# comfort metrics whose change a scaled road run reports (key A8 for A8_m_s2, as the JSON always had)
COMFORT_CHANGES = ("A8_m_s2", "a_w_seat_m_s2", "T_percent", "rms_axle_m_s2", "rms_body_m_s2", "rms_seat_m_s2",
                   "VDV_run_m_s1_75")


def road_benchmark(spring_file, duration=2.0, mass_scaling_dt=None, fibre_scaling_dt=None, road_class="B",
                   friction="dry_clean", mesh=None, seed=1, profile=False, state=None):
    """Real-time factor (simulated s / wall s) of the coupled road run on ``spring_file`` with the study's
    mesh (study.ROAD_MESH unless ``mesh``), Table 3 vehicle, ``duration`` s of road at 20 m/s, run once
    unscaled and once per scaling on the same road: fibre mass scaling (``fibre_scaling_dt``, default the
    road runs' "auto", study.road_solver) and, if given, conventional mass scaling (``mass_scaling_dt``).
    Preload and static load are not timed (kernels compile there). Each scaled run reports its step, added
    mass, real-time factor and the change of every comfort metric against the unscaled run; with ``profile``
    also the per-step profile of the road State (``profile.step_profile``) at the end of the run. ``state``:
    the loaded spring (preload and static load) of the unscaled run (.npz), reused if it matches and written
    if not; the scaled runs' beside it (STATE.fibre.npz, STATE.mass.npz)."""
    from .fe.contact import friction_preset
    from .leafspring.spring import load_spring
    from .ride.linear_model import Vehicle
    from .ride.road import Road
    from .ride.study import ROAD_MESH, SPEED, remesh, road_solver, static_vehicle_saved
    from .ride.vehicle import road_run

    spring = remesh(load_spring(spring_file), ROAD_MESH if mesh is None else mesh)
    road = Road(road_class, SPEED, duration, seed)
    skip = min(1.0, max(0.0, duration - 1.0) / 2)
    if not duration >= 1.0:      # before the preloads: the metrics need 1 s of road
        raise ValueError(f"--simulated-s {duration!r}: a road run needs at least 1 s of road for its metrics")
    fibre = fibre_scaling_dt or "auto"
    cases = [("none", road_solver())] + ([("fibre", road_solver(fibre_scaling_dt=fibre))] if fibre else []) \
        + ([("mass", road_solver(mass_scaling_dt=mass_scaling_dt))] if mass_scaling_dt else [])
    rows = []
    for k, (name, solver) in enumerate(cases):
        path = _state_path(state, k, name)
        loaded, note = static_vehicle_saved(spring, friction_preset(friction), Vehicle(), solver, path)
        grab = {}
        rep = road_run(loaded, road, fade=min(0.5, skip / 2), t_skip=skip, progress=False,
                       on_sample=lambda st, e: grab.setdefault("state", st))
        ts = loaded.state.ts
        rows.append(dict(scaling=name, mass_scaling_dt=solver.mass_scaling_dt, fibre_scaling_dt=solver.fibre_scaling_dt,
                         dt_s=rep["dt_s"], dt_stable_s=ts.dt_stable, added_mass_kg=rep["added_mass_kg"],
                         added_mass_percent=rep["added_mass_percent"],
                         fibre_inertia_kg=ts.fibre["inertia_kg"] if ts.fibre else 0.0,
                         fibre_max_mode_change=ts.fibre["max_mode_change"] if ts.fibre else 0.0,
                         static_deflection_m=loaded.report["static_deflection_m"], loaded_reused=note["reused"],
                         steps=rep["steps"],
                         wall_s=rep["wall_s"], real_time_factor=rep["real_time_factor"],
                         element_cycles_per_s=rep["elements"] * rep["steps"] / rep["wall_s"],
                         comfort={k: rep["comfort"][k] for k in COMFORT_CHANGES}))
        if profile:           # (on a GPU's parallel loop the whole step only)
            from .fe.profile import step_profile
            rows[-1]["profile"] = step_profile(grab["state"])
    base = rows[0]
    for r in rows:
        r["rtf_ratio_to_unscaled"] = r["real_time_factor"] / base["real_time_factor"]
        r["A8_m_s2"] = r["comfort"]["A8_m_s2"]
        for k in COMFORT_CHANGES:
            key = "A8" if k == "A8_m_s2" else k
            r[f"{key}_change_percent"] = 100 * (r["comfort"][k] / base["comfort"][k] - 1)
    return dict(spring=spring.name, elements=rep["elements"], road=f"{road_class} {SPEED} m/s {duration} s",
                friction=friction, runs=rows)
