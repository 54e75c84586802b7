"""Command line: ``taichi-leaf COMMAND ...`` (see ``taichi-leaf -h``).

The Taichi backend is chosen here and only here (``--arch``), for the commands that run kernels.
"""

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path

from . import interrupt
from .checkpoint import EVERY_S
from .files import dumps_json, out_dir, out_file, read_toml, write_json

MESHES = Path(__file__).resolve().parents[1] / "meshes"
SWEEPS = ("study", "uncertainty", "sensitivity")       # the commands that run a sweep (taichi_leaf.ride.sweep)


def _init(args):
    """Taichi on --arch; returns the backend's name."""
    import taichi_leaf
    return taichi_leaf.init(arch=args.arch)


def cmd_demo(args):
    """Cantilever demo: a steel strip L/t = 40 with a smoothly ramped tip load, VTU + energy CSV."""
    import numpy as np

    from .fe import loads, mesh
    from .fe.config import Material, Solver
    from .fe.solver import State, relax, result_fields
    from .io import VTUSeries, write_csv

    out = out_dir(args.out, args.overwrite)
    backend = _init(args)
    L, t, b, P = 0.4, 0.01, 0.01, args.load
    mat = Material()
    m = mesh.box_mesh(L, b, t, 20 * args.nz, 1, args.nz)
    st = State(m, mat, [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, P))], Solver(energy_every=500))
    print(f"demo: cantilever {L} x {b} x {t} m, {m.n_elements} hex8 ({args.nz} through the thickness), "
          f"dt = {st.dt:.3g} s, arch {backend}")
    history = []
    with VTUSeries(out / "vtu", m.points, m.hexes) as vtu:
        vtu.write(0.0, *result_fields(st))

        def sample(st, e):
            history.append(e)
            if len(history) % 20 == 0:
                vtu.write(st.time, *result_fields(st))

        e = relax(st, tol=1e-9, on_sample=sample)
        vtu.write(st.time, *result_fields(st))
    cols = {k: np.array([h[k] for h in history]) for k in history[0] if k != "residual_kinetic_ratio"}
    write_csv(out / "energy.csv", cols)
    I = b * t ** 3 / 12
    theory = P * L ** 3 / (3 * mat.E * I)
    tip = st.displacements()[m.node_sets["x1"], 2].mean()
    summary = dict(tip_deflection_m=tip, euler_bernoulli_m=theory, error=tip / theory - 1,
                   residual_kinetic_ratio=e["residual_kinetic_ratio"], steps=st.step, out=str(out))
    print(dumps_json(summary))
    print(f"ParaView: open {out / 'vtu' / 'results.pvd'}; figure: taichi-leaf render {out} --out fig.png")
    return 0


def _run_kind(path):
    """[run] kind of a run file (None if unreadable: load_run then reports what is wrong)."""
    try:
        run = read_toml(path).get("run")
    except ValueError:
        return None
    return run.get("kind") if isinstance(run, dict) else None


def _sweep_out(args, inputs):
    """The out folder of a sweep command: with --resume the folder as it is (its sweep.json is checked), else
    an empty one (``out_dir``)."""
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the sweep in --out, --overwrite would clear it: give one of them")
    return Path(args.out) if args.resume else out_dir(args.out, args.overwrite, inputs=inputs)


def _where(args):
    return f"the Dask cluster at {args.scheduler}" if args.scheduler else \
        f"{args.jobs or os.cpu_count()} local worker processes"


def _road_sweep(args, check=None):
    """``check()`` (the command's own checks), the out folder made (``_sweep_out``); (frictions, classes, keyword
    arguments) of the road options that study, uncertainty and sensitivity share."""
    if check is not None:
        check()
    _sweep_out(args, [args.spring])
    return args.frictions.split(","), args.classes.split(","), dict(
        duration=args.duration if args.duration is not None else 2.5 if args.quick else 20.0, fade=args.fade,
        skip=args.skip, mass_scaling_dt=args.mass_scaling_dt,
        fibre_scaling_dt=None if args.unscaled else args.fibre_scaling_dt or "auto", arch=args.arch, jobs=args.jobs,
        scheduler=args.scheduler, resume=args.resume)


def cmd_study(args):
    """The paper's Table 5: 3 surface conditions x 3 road classes at 20 m/s, a sweep on a Dask cluster."""
    from .ride.study import study

    frictions, classes, kw = _road_sweep(args)
    print(f"study: {args.spring}, {len(frictions)} x {len(classes)} x {args.seeds} seed(s) cases, {kw['duration']} s "
          f"of road each at 20 m/s, seeds {args.seed}..{args.seed + args.seeds - 1}, on {_where(args)}; files in "
          f"{args.out}", flush=True)
    rows = study(args.spring, args.out, seed=args.seed, seeds=args.seeds, frictions=frictions, classes=classes, **kw)
    print(Path(args.out, "table5.md").read_text())
    print(Path(args.out, "paired.md").read_text())
    rtf = sorted(r["real_time_factor"] for r in rows)
    print(f"real-time factor of the road runs: median {rtf[len(rtf) // 2]:.3f} (min {rtf[0]:.3f}, max {rtf[-1]:.3f})")
    try:
        from .viz.stress_maps import stress_maps
        from .viz.study import figures
    except ImportError as e:
        print(f"figures skipped: {e} (pip install 'taichi-leaf[viz]')")
        return 0
    made = figures(args.out) + stress_maps(args.out)
    print("figures: " + ", ".join(str(p) for p in made))
    short = json.loads(next(Path(args.out, "cases").glob("*/report.json")).read_text())["comfort"]["skipped"]
    if "third_octave_below_hz" in short:
        print(f"fig10: {short['third_octave_below_hz']}; a longer --duration adds them")
    if not any(p.name.startswith("fig10") for p in made):
        print("fig10 (one-third octaves) skipped: see cases/*/report.json comfort.skipped")
    return 0


def cmd_uncertainty(args):
    """Friction uncertainty to comfort: Table 2's scatter of mu_s, mu_k through the FE model to A(8) and T bands."""
    from .ride.uncertainty import uncertainty

    surfaces, classes, kw = _road_sweep(args)
    print(f"uncertainty: {args.spring}, {len(surfaces)} surface(s) x {args.samples} Sobol points x {len(classes)} "
          f"class(es), {kw['duration']} s of road seed {args.seed} each, order-{args.order} chaos, on {_where(args)}; "
          f"files in {args.out}", flush=True)
    uncertainty(args.spring, args.out, args.samples, args.order, surfaces, classes, args.seed, **kw)
    print(Path(args.out, "uncertainty.md").read_text())
    return _figure("uncertainty", "uncertainty_figure", args.out)


def _figure(module, name, folder):
    """Print the path of the figure taichi_leaf.viz.<module>.<name>(folder) writes; without matplotlib, why not."""
    import importlib

    try:
        make = getattr(importlib.import_module(f".viz.{module}", __package__), name)
    except ImportError as e:
        print(f"figure skipped: {e} (pip install 'taichi-leaf[viz]')")
        return 0
    print(f"figure: {make(folder)}")
    return 0


def cmd_sensitivity(args):
    """What carries the friction effect: one-at-a-time sensitivity of the rusty vs graphite A(8) and T differences."""
    from .ride.sensitivity import factors, sensitivity

    known = factors()
    names = args.factors.split(",")
    levels = {n: [t for t in getattr(args, known[n].option[2:].replace("-", "_")).split(",") if t] if n in known else []
              for n in names}
    _, classes, kw = _road_sweep(args, check=lambda: _check_sensitivity(args, levels))
    print(f"sensitivity: {args.spring}, factors {', '.join(names)}, classes {', '.join(classes)}, {kw['duration']} s of "
          f"road seeds {args.seed}..{args.seed + args.seeds - 1}, on {_where(args)}; files in {args.out}", flush=True)
    sensitivity(args.spring, args.out, levels, classes, args.seed, seeds=args.seeds, **kw)
    print(Path(args.out, "sensitivity.md").read_text())
    return _figure("sensitivity", "tornado_figure", args.out)


def _check_sensitivity(args, levels):
    """The factors and levels checked against the spring before the out folder is made."""
    from .leafspring.spring import load_spring
    from .ride.sensitivity import plan
    from .ride.study import ROAD_MESH, remesh

    plan(levels, remesh(load_spring(args.spring), ROAD_MESH), ROAD_MESH)


def _run_out(args, path, inputs):
    """The out folder of `run`: with --resume the folder as it is (its checkpoint is checked later), else
    an empty one (``out_dir``)."""
    if not args.resume:
        return out_dir(path, args.overwrite, inputs=inputs)
    if args.overwrite:
        raise ValueError("--resume continues the run in --out, --overwrite would clear it: give one of them")
    return Path(path)


def _stopped(report, out, simulated_s):
    """Exit of a run stopped by SIGINT / SIGTERM: what it reached, how to go on; 128 + the signal number."""
    print(f"stopped by {report['signal']} at t = {simulated_s:.6g} s; report, records and checkpoint in {out} "
          f"(taichi-leaf run RUN_FILE --out {out} --resume goes on)", file=sys.stderr)
    return 128 + interrupt.requested


def cmd_stand_sweep(args):
    """Amplitude sweep on the stand: dynamic stiffness, loss factor, loop area vs amplitude per friction."""
    from .leafspring.experiment import step_estimate
    from .leafspring.spring import load_spring
    from .ride.stand_sweep import friction_of, run_sweep
    from .ride.study import ROAD_MESH, remesh

    frictions = args.frictions.split(",")
    for name in frictions:
        try:
            friction_of(name)
        except ValueError as e:
            raise ValueError(f"--frictions: {e}") from None
    spring = load_spring(args.spring)
    dt = step_estimate(spring if args.mesh == "file" else remesh(spring, ROAD_MESH))
    if args.frequency * 200 * dt > 1:
        raise ValueError(f"--frequency {args.frequency:g}: a cycle must span 200 time steps of about {dt:.2g} s")
    out = out_dir(args.out, args.overwrite, inputs=[args.spring])
    _init(args)
    print(f"stand-sweep: {spring.name} ({args.mesh} mesh, scaling {args.scaling}), {len(frictions)} frictions x "
          f"{len(args.amplitudes)} amplitudes at {args.frequency:g} Hz about {args.offset:g} m, {args.cycles} cycles"
          + (f", class {args.road_class} road deflection {args.random_s:g} s" if args.random_s else "")
          + f"; files in {out}", flush=True)
    r = run_sweep(spring, out, mesh=ROAD_MESH if args.mesh == "study" else None, scaling=args.scaling,
                  amplitudes=tuple(args.amplitudes), frictions=tuple(frictions), frequency=args.frequency,
                  cycles=args.cycles, offset=args.offset, random_s=args.random_s, road_class=args.road_class,
                  seed=args.seed)
    for x in r["rows"]:
        print(f"  {x['friction']:>16} +-{1e3 * x['amplitude_m']:<6g} mm: dynamic "
              f"{x['dynamic_stiffness_N_m'] / 1e3:8.1f} kN/m, "
              f"loss factor {x['loss_factor']:.3f}, loop {x['loop_area_J']:.4g} J")
    for name, b in r["breakaway"].items():
        a = b["amplitude_m"]
        print(f"  {name}: breaks loose at {'> range' if a is None else f'{1e3 * a:.3g} mm'}; smallest amplitude "
              f"{b['small_over_free']:.2f} x frictionless, {b['small_over_bonded']:.2f} x bonded")
    return _figure("stand_sweep", "figure", out)


def cmd_run(args):
    """Run a simulation described by a run file (stand test, or road run: preload, static load, road)."""
    from .leafspring.experiment import load_run, run_stand
    from .ride import budget
    from .ride.study import load_road_run, run_road

    if _run_kind(args.run_file) == "road":
        cfg = load_road_run(args.run_file)      # checked before any kernel runs
        budget.road_estimate(cfg, args.out or cfg["out"])
        out = _run_out(args, args.out or cfg["out"], [args.run_file])
        _init(args)
        rep = run_road(cfg, out=out, resume=args.resume, checkpoint_every=args.checkpoint_every)
        if rep["status"] != "done":
            return _stopped(rep, out, rep["simulated_s"])
        c = rep["comfort"]
        print(f"{cfg['spring'].name}, friction {rep['friction']}, class {cfg['road'].road_class} at "
              f"{cfg['road'].speed} m/s for {rep['simulated_s']:.3g} s: A(8) {c['A8_m_s2']:.3f} m/s^2, T "
              f"{c['T_percent']:.1f} %, E {c['E_dB']:.1f} dB; static deflection "
              f"{rep['static']['static_deflection_m'] * 1e3:.1f} mm; real-time factor {rep['real_time_factor']:.3f}; "
              f"files in {out}")
        return 0
    cfg = load_run(args.run_file, kinds=("stand", "road"))       # checked before any kernel runs
    budget.stand_estimate(cfg, args.out or cfg["out"])
    out = _run_out(args, args.out or cfg["out"], [args.run_file, *filter(None, [cfg["state"]])])
    _init(args)
    report = run_stand(cfg, out=out, resume=args.resume, checkpoint_every=args.checkpoint_every)
    s = report["stand"]
    if report["status"] != "done":
        return _stopped(report, out, s["simulated_s"])
    print(f"{cfg['spring'].name}, friction {report['friction']}: preload clamp force "
          f"{report['preload']['clamp_force_N']:.4g} N; last cycle loop area {s['loop_area_J']:.4g} J "
          f"(friction {s['friction_J_cycle']:.4g} J), secant {s['secant_stiffness_N_m']:.4g} N/m, "
          f"dynamic {s['dynamic_stiffness_N_m']:.4g} N/m; files in {out}")
    return 0


def cmd_bench(args):
    with interrupt.immediate():      # a stopped benchmark has nothing to report: Ctrl-C ends it at once
        return _bench(args)


def _bench(args):
    from .bench import run_benchmark

    _init(args)
    if args.stand:
        from .bench import stand_benchmark
        r = stand_benchmark(args.spring, frequency=args.frequency, amplitude=args.amplitude, offset=args.offset,
                            simulated_s=args.simulated_s, state=args.state)
        print(dumps_json(r) if args.json else "\n".join(
            f"stand {r['spring']}: {r['elements']} hex8, {r['frequency_hz']:g} Hz, {r['part_of_run']}, scaling "
            f"{x['scaling']}: dt {x['dt_s']:.4g} s, added mass {x['added_mass_kg']:.3g} kg "
            f"({x['added_mass_percent']:.0f} %): {x['wall_s_per_simulated_s']:.4g} s wall per simulated s "
            f"({x['speedup']:.2f} x the first), {x['wall_s']:.1f} s; preload {x['preload_wall_s']:.1f} s" + (
                "" if x["loop_area_J"] is None else
                f"; loop area {x['loop_area_J']:.4g} J ({x['loop_area_change_percent']:+.2f} %), dynamic stiffness "
                f"{x['dynamic_stiffness_N_m']:.4g} N/m ({x['dynamic_stiffness_change_percent']:+.2f} %), inertial "
                f"force {100 * x['inertial_ratio']:.2f} % of the clamp force") for x in r["runs"]))
        return 0
    if args.road:
        from .bench import road_benchmark
        r = road_benchmark(args.spring, duration=args.simulated_s or 2.0, mass_scaling_dt=args.mass_scaling_dt,
                           fibre_scaling_dt=args.fibre_scaling_dt, profile=args.profile, state=args.state)
        print(dumps_json(r) if args.json else "\n".join(
            f"road {r['spring']} ({r['elements']} hex8), {r['road']}, scaling {x['scaling']}: dt "
            f"{x['dt_s']:.3g} s, added mass {x['added_mass_kg']:.3g} kg ({x['added_mass_percent']:.0f} %), real-time "
            f"factor {x['real_time_factor']:.4f} ({x['rtf_ratio_to_unscaled']:.2f} x unscaled"
            f"{'; loaded spring from the saved state' if x['loaded_reused'] else ''}), "
            f"{x['element_cycles_per_s'] / 1e6:.2f} M element-cycles/s; change: A(8) {x['A8_change_percent']:+.2f} %, "
            f"T {x['T_percent_change_percent']:+.2f} %, RMS axle / body / seat {x['rms_axle_m_s2_change_percent']:+.2f} / "
            f"{x['rms_body_m_s2_change_percent']:+.2f} / {x['rms_seat_m_s2_change_percent']:+.2f} %, VDV "
            f"{x['VDV_run_m_s1_75_change_percent']:+.2f} %" + (
                "\n  per step: " + ", ".join(f"{k} {1e6 * v:.1f} us" for k, v in x["profile"]["parts"].items())
                + f", other {1e6 * x['profile']['other_s']:.1f} us; step {1e6 * x['profile']['step_s']:.1f} us"
                if "profile" in x else "") for x in r["runs"]))
        return 0
    if args.contact:
        from .bench import contact_scaling, spring_contact_share
        res = dict(contact_scaling=contact_scaling(tuple(args.sizes)),
                   spring=spring_contact_share(args.spring))
        print(dumps_json(res) if args.json else
              "\n".join([f"{r['faces']:7d} faces: contact {1e3 * r['contact_s_per_step']:.3f} ms/step "
                          f"({r['contact_share']:.0%} of the step, {r['loop']})" for r in res["contact_scaling"]["rows"]]
                         + [f"scaling exponent {res['contact_scaling']['scaling_exponent']:.3f}",
                            f"{res['spring']['spring']}: contact {res['spring']['contact_share']:.0%} of a step"]))
        return 0
    res = run_benchmark(sizes=args.sizes, repeats=args.repeats, vtu_samples=args.vtu_samples)
    if args.json:
        print(dumps_json(res))
    else:
        print(f"arch {res['arch']}, {res['cpu_count']} CPUs")
        print(f"{'elements':>9} {'taichi Mcyc/s':>14} {'loop':>9} {'numpy Mcyc/s':>13} {'ratio':>7}")
        for r in res["results"]:
            print(f"{r['elements']:9d} {r['taichi_cycles_per_s'] / 1e6:14.2f} {r['taichi_best_loop']:>9} "
                  f"{r['numpy_cycles_per_s'] / 1e6:13.3f} {r['ratio_taichi_over_numpy']:7.1f}")
        io = res["vtu_output"]
        print(f"VTU output every {io['steps_between_vtu']} steps, {io['elements']} elements: "
              f"+{io['vtu_overhead_percent']:.1f} % wall time")
    return 0


def cmd_road(args):
    from .ride.budget import road_profile_estimate
    from .ride.road import Road, write_road_csv

    road = Road(road_class=args.road_class, speed=args.speed, duration=args.duration, seed=args.seed, fs=args.fs)
    road_profile_estimate(road, args.out)
    t, x, z = road.profile()
    write_road_csv(out_file(args.out, "road CSV"), t, x, z)
    print(f"{args.out}: ISO 8608 class {args.road_class}, {args.speed} m/s, {args.duration} s, seed {args.seed}, "
          f"{len(t)} samples, RMS elevation {1000 * float((z ** 2).mean()) ** 0.5:.2f} mm")
    return 0


def cmd_comfort(args):
    from .ride.comfort import comfort_metrics, read_signals_csv

    sig = read_signals_csv(args.signals)
    res = comfort_metrics(sig["time_s"], sig.get("acc_axle"), sig.get("acc_body"), sig.get("acc_seat"),
                          exposure_h=args.exposure_h)
    if args.json:
        print(dumps_json(res))
    else:
        for k, v in res.items():
            if k != "third_octave":
                print(f"{k}: {v}")
    return 0


def cmd_fatigue(args):
    """Fatigue life of a road run's hot spots (stress.csv): rainflow, mean-stress correction, S-N curve, Miner;
    on a study folder the table of every case's worst hot spot."""
    from .files import write_json
    from .leafspring.spring import load_spring
    from .ride.fatigue import run_fatigue, study_fatigue

    curve = load_spring(args.spring).fatigue if args.spring else None
    if (Path(args.run_dir) / "cases").is_dir():
        study_fatigue(args.run_dir, curve, args.exposure_h)
        print((Path(args.run_dir) / "fatigue_table.md").read_text(), end="")
        print(f"{Path(args.run_dir) / 'fatigue_table.csv'}, fatigue_table.md")
        return 0
    r = run_fatigue(args.run_dir, curve, args.element or None, args.exposure_h)
    write_json(Path(args.run_dir) / "fatigue.json", r)     # an infinite life (no damage) is written as null
    if args.json:
        print(dumps_json(r))
        return 0
    print(f"{args.run_dir}: S-N curve sigma_f' = {r['sn_curve']['strength_coefficient'] / 1e6:.1f} MPa, "
          f"b = -{r['sn_curve']['exponent']}, mean stress {r['sn_curve']['mean_stress']}; record "
          f"{r['t_from_s']:.2f}..{r['t_to_s']:.2f} s at {r['speed_m_s']} m/s")
    print(f"{'element':>8} {'face':>6} {'leaf':>4} {'x m':>7} {'cycles':>8} {'damage/h':>10} {'life h':>10} {'life km':>10}")
    for s in r["spots"]:
        print(f"{s['element']:>8} {s['face']:>6} {s.get('leaf', '-'):>4} {s.get('x_m', float('nan')):>7.3f} "
              f"{s['cycles']:>8.1f} {s['damage_per_hour']:>10.3g} {s['life_h']:>10.3g} {s['life_km']:>10.3g}")
    print(f"worst: element {r['worst']['element']} {r['worst']['face']}, life {r['worst']['life_km']:.3g} km; "
          f"{Path(args.run_dir) / 'fatigue.json'}")
    return 0


def cmd_render(args):
    """Off-screen figure of one step of a run's VTU series (pyvista; pip install 'taichi-leaf[viz]')."""
    from .viz.render import render

    drawn = render(args.run_dir, field=args.field, out=out_file(args.out, "figure"), step=args.step,
                   exaggeration_z=args.exaggeration, warp=args.warp, view=args.view, cmap=args.cmap)
    lo, hi = drawn["data_range"]
    print(f"{drawn['out']}: {args.field} step {drawn['step']} t={drawn['time']:.6g} s, "
          f"range {lo:.4g} .. {hi:.4g} {drawn['unit']}")
    return 0


def _param(text):
    name, sep, value = text.partition("=")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=NUMBER") from None


def cmd_synth(args):
    """Synthetic measurement (twin experiment): a run file's model with effects on, noise, sensor low-pass."""
    from .diagnosis.diagnose import synthesize
    from .diagnosis.effects import effect

    effects = {name: {} for name in args.effect}
    for key, value in args.param:       # NAME=V goes to the one effect with that parameter
        owners = [n for n in effects if key in {p.name for p in effect(n).params}]
        if len(owners) != 1:
            raise ValueError(f"--param {key}: {'no' if not owners else 'more than one'} --effect has this "
                             f"parameter ({', '.join(f'{n}: {[p.name for p in effect(n).params]}' for n in effects)})")
        effects[owners[0]][key] = value
    out_dir(args.out, args.overwrite, inputs=[args.run_file])
    _init(args)
    out, _ = synthesize(args.run_file, args.out, effects, noise=args.noise, lowpass_hz=args.lowpass,
                        sample_rate=args.sample_rate, seed=args.seed, runs=args.stand_run or None, repeats=args.repeats)
    several = bool(args.stand_run) or args.repeats > 1
    print(f"{out}: experiment.toml, {'record folders' if several else 'data.csv'}, truth.json "
          f"({effects or 'baseline'}, noise {args.noise})")
    return 0


def _stand_run(text):
    """--stand-run AMPLITUDE_M:FREQUENCY_HZ[:CYCLES] of synth."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        a, f = float(parts[0]), float(parts[1])
        cycles = int(parts[2]) if len(parts) == 3 else None
        if not (a > 0 and f > 0 and (cycles is None or cycles >= 1)):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"--stand-run {text!r}: expected AMPLITUDE_M:FREQUENCY_HZ[:CYCLES], "
                                         f"numbers > 0") from None
    return dict(amplitude=a, frequency=f, offset=a, **({} if cycles is None else dict(cycles=cycles)))


def cmd_diagnose(args):
    """Diagnose a measured folder (experiment.toml + data.csv): the missing effect, calibrated, held out."""
    from .diagnosis.diagnose import diagnose, load_experiment

    exp = load_experiment(args.measured)          # checked before any kernel runs
    out_dir(args.out, args.overwrite, inputs=[args.measured])
    _init(args)
    r = diagnose(exp, args.out, jobs=args.jobs)
    fr = r["forward_runs"]
    floor = f"{r['noise_floor']['nrmse']:.4f} ({r['noise_floor']['method']})" if r["noise_floor"] else "not estimated"
    print(f"effect: {r['effect']} {r['parameters']}; gap {r['gap_before']:.4f} -> {r['gap_after']:.4f} "
          f"(held out {r['gap_holdout_before']:.4f} -> {r['gap_holdout_after']:.4f}), noise floor {floor}; "
          + (f"{fr['road_runs']} road runs, {fr['static_loads']} static loads" if exp.kind == "road" else
             f"{fr['stand_runs']} stand runs") + f", {fr['preloads']} preloads, {r['wall_s']:.0f} s; report in {args.out}")
    for line in (r["missing"], r["transient"], r["indistinct"] and "cannot separate " + " and ".join(r["indistinct"]["effects"])):
        if line:
            print(line)
    return 0


def cmd_mesh(args):
    """Mesh a spring TOML to VTU and print its summary (leaves, elements, nodes, mass, beam-theory rates)."""
    from .leafspring.spring import build_mesh, load_spring, summary, write_vtu

    spring = load_spring(args.spring)
    m = build_mesh(spring)
    out = out_file(args.out or Path(args.spring).with_suffix(".vtu"), "mesh VTU")
    write_vtu(m, out)
    s = summary(spring, m)
    print(f"{out}: spring {s['name']!r}, {s['leaves']} leaves, {s['elements']} hex8, {s['nodes']} nodes, "
          f"mass {s['mass_kg']:.2f} kg")
    print(f"beam-theory rates: triangular plate {s['rate_triangular_plate_N_m'] / 1e3:.1f} kN/m, stepped stack "
          f"frictionless {s['rate_stepped_frictionless_N_m'] / 1e3:.1f} kN/m, bonded "
          f"{s['rate_stepped_bonded_N_m'] / 1e3:.0f} kN/m")
    print("free-state centre gaps (nip) below leaves 1..n-1: "
          + (", ".join(f"{1e3 * g:.2f}" for g in s["centre_gaps_m"]) or "none") + " mm")
    return 0


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows each option's default, except None and False (not given)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def _number(kind=float, positive=True):
    """argparse type: a finite number of ``kind``, > 0 (``positive``) or >= 0."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
            raise argparse.ArgumentTypeError(f"{text!r}: must be {'> 0' if positive else '>= 0'}")
        return value
    return parse


def sweep_options(p):
    """--jobs, --scheduler, --resume of the commands that run a sweep (taichi_leaf.ride.sweep)."""
    p.add_argument("--jobs", type=_number(int), default=None,
                   help="local Dask worker processes, one thread each (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="send the sweep to the Dask cluster at ADDRESS (e.g. tcp://host:8786) instead of a "
                        "local one; its workers need taichi-leaf and, for the case folders, the --out path")
    p.add_argument("--resume", action="store_true",
                   help="run only the cases --out has no result of (results/), for the same sweep definition "
                        "(sweep.json; another one is refused)")


def build_parser():
    ap = argparse.ArgumentParser(prog="taichi-leaf", formatter_class=_Help, description="Explicit FE of multi-leaf "
                                 "springs with interleaf friction, suspension coupling and whole-body vibration.")
    ap.add_argument("--arch", default="cpu", choices=("cpu", "gpu", "cuda", "vulkan"),
                    help="Taichi backend (float64); gpu: CUDA, else Vulkan; a GPU arch the machine lacks is refused")
    sub = ap.add_subparsers(dest="command", required=True)

    def command(name, summary, description=None):
        return sub.add_parser(name, help=summary, description=description or summary, formatter_class=_Help)

    def overwrite(p):
        p.add_argument("--overwrite", action="store_true", help="clear a non-empty --out folder first "
                       "(without it a non-empty folder is refused: old files would mix with the new)")

    def road_options(p, name):
        """Options of the commands that sweep road runs of a spring (study, uncertainty)."""
        p.add_argument("--spring", default=str(MESHES / "default_7leaf.toml"),
                       help="spring file (schema: meshes/default_7leaf.toml)")
        p.add_argument("--out", default=f"runs/{name}", help="output folder")
        overwrite(p)
        p.add_argument("--quick", action="store_true", help="short road sections (2.5 s) for a first look")
        p.add_argument("--duration", type=_number(), default=None, help="s of road per case (default 20, --quick 2.5)")
        sweep_options(p)
        p.add_argument("--fade", type=_number(positive=False), default=0.5, help="s, road fade-in")
        p.add_argument("--skip", type=_number(positive=False), default=None,
                       help="s left out of the metrics (default fade + 0.5)")
        p.add_argument("--classes", default="A,B,C", help="ISO 8608 road classes A..H, comma-separated")
        p.add_argument("--fibre-scaling-dt", type=_number(), default=None,
                       help="s: fibre mass scaling of the leaves to this time step (no mass added; in-plane modes "
                            "below 200 Hz within 1 %%); default 5e-6 s or what the spring allows")
        p.add_argument("--unscaled", action="store_true", help="no mass scaling (the unscaled step, ~2.8x slower)")
        p.add_argument("--mass-scaling-dt", type=_number(), default=None,
                       help="s: conventional mass scaling up to this time step instead (added mass reported)")

    p = command("demo", cmd_demo.__doc__)
    p.add_argument("--out", default="runs/demo", help="output folder")
    overwrite(p)
    p.add_argument("--nz", type=_number(int), default=2, help="elements through the thickness")
    p.add_argument("--load", type=float, default=-20.0, help="tip load in N (z)")
    p.set_defaults(func=cmd_demo)

    p = command("run", cmd_run.__doc__, cmd_run.__doc__ + " Run file schemas: taichi_leaf/leafspring/experiment.py (stand; "
                "example meshes/stand_small_run.toml), taichi_leaf/ride/study.py (road; meshes/road_default_run.toml).")
    p.add_argument("run_file", help="run file (TOML)")
    p.add_argument("--out", default=None, help="output folder (default: [run] out of the file)")
    overwrite(p)
    p.add_argument("--resume", action="store_true", help="go on from the checkpoint in --out of a run that was "
                   "stopped or killed (the same run file): the result equals an uninterrupted run's")
    p.add_argument("--checkpoint-every", type=_number(), default=EVERY_S,
                   help="s of wall time between checkpoints (a kill loses at most this much work)")
    p.set_defaults(func=cmd_run)

    p = command("stand-sweep", cmd_stand_sweep.__doc__, cmd_stand_sweep.__doc__ + " From one frictionless preload; "
                "the stack's lock-up at small amplitudes against the frictionless rate and the bonded bound, and a "
                "random-input run driven by the vehicle's spring deflection on a road. Writes sweep.csv, random.csv, "
                "sweep.json, fig_stand_sweep.png.")
    p.add_argument("--spring", default=str(MESHES / "default_7leaf.toml"), help="spring file")
    p.add_argument("--mesh", choices=("study", "file"), default="study",
                   help="the road runs' study mesh (study.ROAD_MESH) or the spring file's own")
    p.add_argument("--scaling", default="auto", choices=("auto", "none"), help="fibre mass scaling of the stages")
    p.add_argument("--amplitudes", type=_number(), nargs="+", default=[1e-4, 3e-4, 1e-3, 3e-3, 1e-2], help="m")
    p.add_argument("--frictions", default="none,graphite_grease,dry_clean,rusty_dry",
                   help="Table 2 presets or none (mu = 0), comma-separated")
    p.add_argument("--frequency", type=_number(), default=2.0, help="Hz")
    p.add_argument("--cycles", type=_number(int), default=2, help="cycles per run, the last measured")
    p.add_argument("--offset", type=_number(positive=False), default=0.01, help="m, mean clamp displacement")
    p.add_argument("--random-s", type=_number(positive=False), default=2.0,
                   help="s of road-deflection input per friction (0: none)")
    p.add_argument("--road-class", default="A", choices=tuple("ABCDEFGH"), help="ISO 8608 class of that road")
    p.add_argument("--seed", type=_number(int, positive=False), default=1, help="road seed")
    p.add_argument("--out", default="runs/stand_sweep", help="output folder")
    overwrite(p)
    p.set_defaults(func=cmd_stand_sweep)

    p = command("study", cmd_study.__doc__)
    road_options(p, "study")
    p.add_argument("--seed0", "--seed", dest="seed", type=_number(int, positive=False), default=1,
                   help="first road seed (the roads are seeds seed0 .. seed0 + N - 1)")
    p.add_argument("--seeds", type=_number(int), default=1,
                   help="N road realisations, the same for every friction (common random numbers): Table 5 "
                        "with mean and 95 %% interval per cell, paired.csv / .md: paired friction differences")
    p.add_argument("--frictions", default="dry_clean,rusty_dry,graphite_grease", help="Table 2 presets, comma-separated")
    p.set_defaults(func=cmd_study)

    p = command("uncertainty", cmd_uncertainty.__doc__, cmd_uncertainty.__doc__ + " Per surface N Sobol points of "
                "independent normal mu_s, mu_k (Table 2 means and sigmas), each a friction with its own preload, "
                "static load and roads (one road seed for all); an order-P polynomial chaos fitted to them gives "
                "mean, std and the 95 %% band (taichi_leaf/ride/uncertainty.py). Writes uncertainty.csv / .md, "
                "overlaps.csv, sweep.csv (the sampled mu), fig_uncertainty.png.")
    road_options(p, "uncertainty")
    p.add_argument("--samples", type=_number(int), default=6,
                   help="design points per surface (at least the expansion's terms: 3 for order 1, 6 for order 2)")
    p.add_argument("--order", type=_number(int), default=1, help="total order of the polynomial chaos in (mu_s, mu_k)")
    p.add_argument("--seed", type=_number(int, positive=False), default=1, help="the road seed of every point")
    p.add_argument("--frictions", default="dry_clean,rusty_dry,graphite_grease",
                   help="Table 2 presets (with their sigmas), comma-separated")
    p.set_defaults(func=cmd_uncertainty)

    p = command("sensitivity", cmd_sensitivity.__doc__, cmd_sensitivity.__doc__ + " Each factor moves one modelling "
                "choice to each of its levels, everything else as the study runs it; both surfaces on the same roads; "
                "the effect of a level is its paired difference minus the baseline's, in percentage points, per road "
                "and with several seeds its mean and 95 %% interval (taichi_leaf/ride/sensitivity.py). Writes "
                "sensitivity.csv / .md, sweep.csv, fig_tornado.png.")
    road_options(p, "sensitivity")
    p.set_defaults(classes="A,C", frictions="rusty_dry,graphite_grease")
    p.add_argument("--seed0", "--seed", dest="seed", type=_number(int, positive=False), default=1,
                   help="first road seed (every case runs seeds seed0 .. seed0 + N - 1)")
    p.add_argument("--seeds", type=_number(int), default=1,
                   help="N road realisations, the same for every level and the baseline: effects with 95 %% intervals")
    p.add_argument("--factors", default="gamma,penalty_scale,damping_percent,clearance,element_length,T_definition",
                   help="factors to vary, comma-separated, run in this order (element_length, a finer mesh, is the "
                        "costliest; mesh, with --meshes, more so)")
    p.add_argument("--gamma", default="0,100", help="s/m, friction decay of eq. (2) (baseline 20)")
    p.add_argument("--penalty-scale", default="0.025,0.4", help="contact penalty scale, > 0 (baseline 0.1)")
    p.add_argument("--damping-percent", default="0,20", help="contact damping, %% of critical, 0..100 (baseline 10)")
    p.add_argument("--clearance", default="0.0005", help="m, leaf nip: lower leaves' tips lowered (baseline 0)")
    p.add_argument("--element-length", default="0.045", help="m, element length along the leaves (baseline: the "
                   "study mesh's 0.06)")
    p.add_argument("--meshes", default="file", help="the spring's discretisation (baseline study: study.ROAD_MESH): "
                   "file (the spring file's own [mesh]), width3 (three elements across the width: four contact nodes "
                   "across each leaf tip)")
    p.add_argument("--t-definitions", default="seat_axle,lowpass_20hz,wk_weighted",
                   help="T measured otherwise, from the baseline's signals (no runs): seat_axle (RMS seat / axle), "
                        "lowpass_20hz (both 20 Hz low-passed), wk_weighted (both Wk-weighted); baseline body_axle")
    p.set_defaults(func=cmd_sensitivity)

    p = command("bench", "element-cycles/s of the kernels against the numpy baseline; or --contact, --stand, --road")
    p.add_argument("--sizes", type=_number(int), nargs="+", default=[1000, 10000, 100000],
                   help="elements (with --contact: interface faces)")
    p.add_argument("--repeats", type=_number(int), default=5, help="timed repeats per size (median)")
    p.add_argument("--vtu-samples", type=_number(int), default=60,
                   help="length of the VTU-overhead run, in energy samples (200 steps each)")
    p.add_argument("--contact", action="store_true",
                   help="contact benchmark instead: two plates with SIZES interface faces, and a spring")
    p.add_argument("--spring", default=str(MESHES / "default_7leaf.toml"), help="spring file of --contact, --stand, --road")
    p.add_argument("--stand", action="store_true", help="stand test instead: ramp and one cycle of SPRING (+-5 mm "
                   "about 10 mm, dry_clean), unscaled and fibre-scaled (the default): wall s, loop area, stiffness")
    p.add_argument("--road", action="store_true", help="road run instead: real-time factor on SPRING (study mesh), "
                   "--simulated-s of road (default 2): unscaled, fibre-scaled (study default or "
                   "--fibre-scaling-dt) and, with --mass-scaling-dt, mass-scaled, on the same road")
    p.add_argument("--mass-scaling-dt", type=_number(), default=None, help="s, for --road")
    p.add_argument("--fibre-scaling-dt", type=_number(), default=None,
                   help="s, for --road: fibre mass scaling target (default: the study's, 5e-6 s)")
    p.add_argument("--profile", action="store_true",
                   help="with --road: per-step profile (elements / contact / search / bodies / nodes)")
    p.add_argument("--frequency", type=_number(), default=2.0, help="stand frequency, Hz")
    p.add_argument("--amplitude", type=_number(), default=0.005, help="stand amplitude, m")
    p.add_argument("--offset", type=_number(positive=False), default=0.01, help="stand mean clamp displacement, m")
    p.add_argument("--simulated-s", type=_number(), default=None,
                   help="time measured (--stand default: ramp and one cycle; --road default 2 s)")
    p.add_argument("--state", default=None, help="--stand: saved unscaled preload (.npz) to reuse, or to write if "
                   "missing (the scaled one beside it: PRE.auto.npz); --road: the same for the unscaled run's loaded "
                   "spring, preload and static vehicle load (the scaled ones beside it: LOADED.fibre.npz, "
                   "LOADED.mass.npz)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=cmd_bench)

    p = command("road", "ISO 8608 road profile to CSV (time_s, x_m, road_m)")
    p.add_argument("--class", dest="road_class", default="B", choices=tuple("ABCDEFGH"), help="ISO 8608 class")
    p.add_argument("--speed", type=_number(), default=20.0, help="m/s")
    p.add_argument("--duration", type=_number(), default=10.0, help="s")
    p.add_argument("--seed", type=_number(int, positive=False), default=1, help="random phases")
    p.add_argument("--fs", type=_number(), default=1000.0, help="sampling rate, Hz")
    p.add_argument("--out", default="road.csv", help="CSV file to write")
    p.set_defaults(func=cmd_road)

    p = command("comfort", "ISO 2631-1 metrics of a CSV: time_s (s, uniform, fs >= 160 Hz), acc_axle, acc_body, "
                "acc_seat (m/s^2, any of them; README 'Comfort metrics')")
    p.add_argument("signals", help="CSV file")
    p.add_argument("--exposure-h", type=_number(), default=8.0, help="daily exposure time, hours")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=cmd_comfort)

    p = command("synth", cmd_synth.__doc__)
    p.add_argument("run_file", help="run file or experiment.toml (stand), or road run file: the model and the "
                   "excitation (road: the drive, README 'Road records')")
    p.add_argument("--effect", action="append", default=[], help="effect switched on (taichi_leaf.diagnosis.effects; "
                   "repeat for several); default none")
    p.add_argument("--param", type=_param, action="append", default=[], help="NAME=VALUE of the effect")
    p.add_argument("--noise", type=_number(positive=False), default=0.0,
                   help="white noise std, fraction of each channel's range")
    p.add_argument("--lowpass", type=_number(), default=None, help="sensor low-pass, Hz (default: the file's)")
    p.add_argument("--sample-rate", type=_number(), default=None,
                   help="Hz (default: the file's, else 50 per cycle)")
    p.add_argument("--seed", type=_number(int, positive=False), default=0, help="noise seed")
    p.add_argument("--stand-run", type=_stand_run, action="append", default=[], help="AMPLITUDE_M:FREQUENCY_HZ"
                   "[:CYCLES] (offset = amplitude): a record of this stand run instead of the file's (repeat for "
                   "several: an experiment of several records)")
    p.add_argument("--repeats", type=_number(int), default=1, help="records per stand run (their spread is the "
                   "diagnosis' noise floor)")
    p.add_argument("--out", required=True, help="folder to write (measured-data format, README 'Diagnosis')")
    overwrite(p)
    p.set_defaults(func=cmd_synth)

    p = command("diagnose", cmd_diagnose.__doc__, cmd_diagnose.__doc__ + " Measured-data format: README "
                "'Diagnosis' (example meshes/diagnose_small_run.toml).")
    p.add_argument("measured", help="folder with experiment.toml and data.csv")
    p.add_argument("--out", required=True, help="folder for report.json, report.md, figures")
    p.add_argument("--jobs", type=_number(int), default=1,
                   help="processes calibrating a step's candidates side by side (e.g. the cores)")
    overwrite(p)
    p.set_defaults(func=cmd_diagnose)

    p = command("mesh", cmd_mesh.__doc__)
    p.add_argument("spring", help="spring file (TOML; schema: meshes/default_7leaf.toml, every key commented)")
    p.add_argument("--out", help="VTU file (default: the TOML's name with .vtu)")
    p.set_defaults(func=cmd_mesh)

    p = sub.add_parser("fatigue", help=cmd_fatigue.__doc__)
    p.add_argument("run_dir", help="road run folder (stress.csv, report.json), or a study folder (cases/)")
    p.add_argument("--spring", default=None, help="spring TOML whose [fatigue] S-N curve to use (default: the run's)")
    p.add_argument("--element", type=int, action="append", default=[], help="hot-spot element (repeat; default all)")
    p.add_argument("--exposure-h", type=float, default=8.0, help="hours of driving for the damage figure")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_fatigue)

    p = command("render", cmd_render.__doc__)
    p.add_argument("run_dir", help="run folder (its vtu/ series), a VTU folder, its results.pvd or one .vtu")
    p.add_argument("--field", default="von_mises", help="point or cell field of the VTU files (README 'Outputs')")
    p.add_argument("--out", default="fig.png", help="PNG file to write")
    p.add_argument("--step", type=int, default=None,
                   help="step index (negative from the end); default: the step where the field peaks")
    p.add_argument("--exaggeration", type=float, default=1.0, help="vertical (z) scale of the drawing")
    p.add_argument("--warp", type=float, default=1.0, help="displacement scale, 0 = reference")
    p.add_argument("--view", choices=("iso", "side", "top"), default="iso", help="camera direction")
    p.add_argument("--cmap", default="turbo", help="matplotlib colour map")
    p.set_defaults(func=cmd_render)
    return ap


def _warning(message, *where, **kw):
    print(f"taichi-leaf: warning: {message}", file=sys.stderr)


def main(argv=None):
    with warnings.catch_warnings():
        warnings.showwarning = _warning     # one line on stderr, not Python's file:line format
        return _main(argv)


def _main(argv):
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:        # --help (0) or a usage error (2): returned like every other outcome
        return e.code
    from .fe.solver import InstabilityError
    interrupt.raise_on_sigterm()
    try:
        return args.func(args)
    except KeyboardInterrupt as e:      # e.g. while the kernels compile or a preload relaxes
        sig = interrupt.signal_number(e)
        out = Path(args.out) if args.command in ("demo", "synth", "diagnose") else None    # (run, study report)
        if out is not None and out.is_dir():
            write_json(out / "report.json", dict(command=args.command, status="interrupted", signal=sig.name))
        print(f"taichi-leaf {args.command}: interrupted ({sig.name})", file=sys.stderr)
        if getattr(args, "resume", None) is not None and args.command in SWEEPS:
            print(f"the finished cases are in {Path(args.out) / 'results'}; the same command with --resume runs "
                  f"the others", file=sys.stderr)
        return 128 + sig
    except (ValueError, OSError, KeyError) as e:
        print(f"taichi-leaf {args.command}: error: {e}", file=sys.stderr)
        return 2
    except InstabilityError as e:
        print(f"taichi-leaf {args.command}: unstable: {e}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
