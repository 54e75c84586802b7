"""Road runs from run files and the paper's Table 5 study (3 surface conditions x 3 road classes).

A road run file (``taichi-leaf run ROAD.toml``)::

    [run]
    kind = "road"
    spring = "default_7leaf.toml"    # relative to this file
    friction = "rusty_dry"           # a Table 2 preset, "none", or {mu_s, mu_k, gamma}
    out = "runs/road"

    [road]
    class = "A"                      # ISO 8608 A..H
    speed = 20.0                     # m/s
    duration = 20.0                  # s
    seed = 1
    fade = 0.5                       # s, smooth fade-in of the road
    skip = 1.0                       # s, left out of the comfort metrics (default fade + 0.5)

    [mesh]                           # optional: the spring's discretisation for this run (default ROAD_MESH)
    element_length = 0.06
    through_thickness = 1
    across_width = 1

    [stress]                         # optional: elements whose surface stress is recorded besides the
    hot_spots = [12, 40]             # per-leaf peaks of the static load (stress.csv, taichi-leaf fatigue)

    [vehicle]                        # optional: Table 3 values to change (linear_model.Vehicle fields)
    body_mass = 1500.0

    [solver]                         # optional
    fibre_scaling_dt = 5.0e-6        # s: fibre mass scaling (no mass added; default "auto": 5e-6 s or what
                                     # the spring allows; false = off)
    mass_scaling_dt = 2.5e-6         # s, instead: density raised where an element's stable step is below
                                     # (added mass reported; it also adds weight)

The study runs every (friction, class, seed) case as a sweep (taichi_leaf.ride.sweep, Dask): each friction's
preload and static load are done once, a setup task that its roads, classes x seeds, start from (the same
road seeds for every friction: common random numbers, taichi_leaf.ride.study_stats).
"""

import dataclasses
import hashlib
import os
import time
from pathlib import Path

import numpy as np

from .. import interrupt
from ..checkpoint import EVERY_S, Checkpoints, Resume, fingerprint
from ..files import write_json
from .linear_model import Vehicle
from .road import Road

PAPER_TABLE5 = Path(__file__).parents[1] / "data" / "paper_table5_results.csv"
FRICTIONS = ("dry_clean", "rusty_dry", "graphite_grease")
CLASSES = ("A", "B", "C")
SPEED = 20.0
# The study's discretisation of the default spring: ~60 mm elements, one through the thickness (the hex8
# bends right with one), one across the width: 122 hex8. 60 mm puts one element on each half of the 120 mm
# clamp: 50 mm gave 30 mm clamp elements, whose stretch along the leaf capped the fibre-scaled step at
# 3.7 us. ROAD_FIBRE_DT: the fibre mass scaling of this mesh (mass_scaling; unscaled 1.8 us, the measured
# limit with every fibre frozen 5.15 us, set by the contact penalty and six 41 mm tip elements (README);
# in-plane modes below 200 Hz move < 0.7 %). The 1,740-element file mesh costs ~10x more per simulated second (README, road-run figures).
ROAD_MESH = {"element_length": 0.06, "through_thickness": 1, "across_width": 1}
ROAD_FIBRE_DT = 5.0e-6
# Bound (m/s) on the speed at which an open contact node of a road run closes on its segment
# (Solver.contact_skip_speed; the default 5 m/s is for any model): the default spring's open nodes closed at
# up to 0.071 m/s on class C roads (10 ms samples, three frictions), 7x below. A node found pressed in after a
# skip makes State.advance warn (the bound was too low); 0.5 instead of 5 m/s skips 50 of the 116 projections
# a step.
ROAD_SKIP_SPEED = 0.5
_MESH_FIELDS = {"element_length": "element_length", "through_thickness": "n_thickness", "across_width": "n_width"}
ROAD_KEYS = {"class", "speed", "duration", "seed", "fade", "skip"}


def remesh(spring, mesh, where="[mesh]"):
    """The spring with other mesh divisions (keys of ROAD_MESH); the Spring checks the values."""
    unknown = set(mesh) - set(_MESH_FIELDS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(_MESH_FIELDS)}")
    return dataclasses.replace(spring, **{_MESH_FIELDS[k]: v for k, v in mesh.items()})


ROAD_TABLES = {"road": ROAD_KEYS, "mesh": set(_MESH_FIELDS), "solver": {"mass_scaling_dt", "fibre_scaling_dt"},
               "vehicle": {f.name for f in dataclasses.fields(Vehicle)}, "stress": {"hot_spots"}}
MEASURED_ROAD_KEYS = {"speed", "fade", "skip"}     # a road record's [road]: its road is its data


def load_road_run(path):
    """Read and check a road run file (module docstring); errors name the file and key."""
    from ..leafspring.experiment import load_run

    path = Path(path)
    cfg = load_run(path, extra=ROAD_TABLES, kinds=("road",))
    return road_settings(path, cfg)


def road_settings(path, cfg, measured=False):
    """The road tables of a run file (``experiment.load_run``'s cfg of kind 'road'): cfg with road (a Road;
    ``measured``: None, the road being a record's road_m column and [road] only MEASURED_ROAD_KEYS), fade,
    skip, speed, vehicle, spring (remeshed), solver, hot_spots. Errors name the file and key."""
    from ..leafspring.experiment import integer, number

    tables = cfg["tables"]
    road = tables.get("road", {}) if measured else tables.get("road") or _fail(path, "missing table [road]")
    if measured and set(road) - MEASURED_ROAD_KEYS:
        _fail(path, f"[road] {sorted(set(road) - MEASURED_ROAD_KEYS)[0]!r}: a road record's road is its data's "
                    f"road_m column; its [road] has only {', '.join(sorted(MEASURED_ROAD_KEYS))}")
    speed = number(path, "[road] speed", road.get("speed", SPEED), "m/s", positive=True)
    r = None
    if not measured:
        duration = number(path, "[road] duration", road.get("duration", 20.0), "s", positive=True)
        seed = integer(path, "[road] seed", road.get("seed", 1), 0)
        try:
            r = Road(road.get("class", "A"), speed, duration, seed)
        except (TypeError, ValueError) as e:
            _fail(path, f"[road]: {e}")
    fade = number(path, "[road] fade", road.get("fade", 0.5), "s", nonnegative=True)
    skip = road.get("skip")
    if skip is not None:
        skip = number(path, "[road] skip", skip, "s", nonnegative=True)
    try:
        vehicle = Vehicle(**tables.get("vehicle", {}))
        spring = remesh(cfg["spring"], tables.get("mesh", {}))
        solver = road_solver(*run_scaling(tables))
    except (TypeError, ValueError) as e:
        _fail(path, f"[vehicle] / [mesh] / [solver]: {e}")
    spots = tables.get("stress", {}).get("hot_spots", [])
    if not isinstance(spots, list):
        _fail(path, f"[stress] hot_spots = {spots!r}: must be a list of element numbers")
    spots = [integer(path, f"[stress] hot_spots[{k}]", e, 0) for k, e in enumerate(spots)]
    return dict(cfg, road=r, fade=fade, skip=skip, speed=speed, vehicle=vehicle, spring=spring, solver=solver,
                hot_spots=spots)


def run_scaling(tables):
    """(mass_scaling_dt, fibre_scaling_dt) of a road run file: [solver] values; by default "auto" (fibre
    scaling to ROAD_FIBRE_DT or what the spring allows) unless mass_scaling_dt; fibre_scaling_dt = false: off."""
    sol = tables.get("solver", {})
    mass = sol.get("mass_scaling_dt")
    fibre = sol.get("fibre_scaling_dt", None if mass is not None else "auto")
    return mass, (None if fibre is False else fibre)


def road_solver(mass_scaling_dt=None, fibre_scaling_dt=None):
    """Solver of the three road-run stages (energy samples every 200 steps in the preload and static load).
    fibre_scaling_dt "auto": ROAD_FIBRE_DT, lowered to what the spring allows (Solver.fibre_scaling_fit).
    Contact search every 50 steps: leaves sliding at 1 m/s move 0.25 mm in 50 steps of 5 us, against
    60 mm segments (in between every slave re-projects onto its segment). Open contact nodes skip their
    projections as if they closed at up to ROAD_SKIP_SPEED (Solver.contact_skip_speed)."""
    from ..fe.config import Solver
    auto = fibre_scaling_dt == "auto"
    return Solver(energy_every=200, mass_scaling_dt=mass_scaling_dt,
                  fibre_scaling_dt=ROAD_FIBRE_DT if auto else fibre_scaling_dt, fibre_scaling_fit=auto,
                  contact_search_every=50, contact_skip_speed=ROAD_SKIP_SPEED)


def _fail(path, msg):
    raise ValueError(f"{path}: {msg}")


def static_vehicle(spring, friction, vehicle, solver, **contact):
    """Stages 1 and 2 of a road run: the preload (with ``solver``; ``contact``: damping_percent, penalty_scale
    of stages.preload, its defaults if not given; the later stages keep them), then the static vehicle load."""
    from ..leafspring.stages import preload
    from .vehicle import static_load

    return static_load(preload(spring, friction=friction, solver=solver, **contact), vehicle)


def static_vehicle_saved(spring, friction, vehicle, solver, path):
    """``static_vehicle`` of ``spring`` with ``solver``, from the file ``path`` (.npz, ``vehicle.save_loaded``)
    if it was saved with them, else computed (and saved there; path None: neither). Returns (Loaded, note:
    stages.saved_or_made)."""
    from ..leafspring.stages import saved_or_made
    from .vehicle import load_loaded, save_loaded

    return saved_or_made(path, lambda p: load_loaded(p, spring=spring, friction=friction, solver=solver,
                                                     vehicle=vehicle),
                         lambda: static_vehicle(spring, friction, vehicle, solver), save_loaded)


def run_road(cfg, out=None, progress=True, on_sample=None, resume=False, checkpoint_every=EVERY_S):
    """Preload, static load (with ``resume``: the checkpoint's), road: the three stages of one road run
    file; records streamed into the out folder, a checkpoint every ``checkpoint_every`` s of wall time,
    report.json however the run ends (``experiment.reporting``). Returns the report (without the signals)."""
    from ..leafspring.experiment import reporting
    from .vehicle import loaded_content, loaded_from, road_run

    out = Path(out or cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    report = dict(spring=cfg["spring"].name, stage="preload and static load")
    with reporting(out / "report.json", report):
        checkpoints = Checkpoints(out, fingerprint(cfg), checkpoint_every)
        back = Resume(out, checkpoints.fingerprint) if resume else None
        loaded = (loaded_from(*back.part("base"), back.path) if back else
                  static_vehicle(cfg["spring"], cfg["friction"], cfg["vehicle"], cfg["solver"]))
        base = loaded_content(loaded)
        checkpoints.parts["base"] = lambda: base
        report.update(stage="road", preload=loaded.preloaded.report)
        rep = road_run(loaded, cfg["road"], out_dir=out, fade=cfg["fade"], t_skip=cfg["skip"], progress=progress,
                       label=f"{cfg['friction'].name} {cfg['road'].road_class}", on_sample=on_sample,
                       hot_spots=cfg.get("hot_spots", ()), checkpoints=checkpoints, resume=back)
        report.update({k: v for k, v in rep.items() if k != "signals"})
    if report["status"] == "done":
        checkpoints.remove()
    return report


# ------------------------------------------------------------------------------------- the study

RMS_KEYS = ("rms_axle_m_s2", "rms_body_m_s2", "rms_seat_m_s2")
PROGRESS_S = 0.05       # s of simulated road between a case's progress reports


def _loaded(p):
    """Sweep setup of road cases: preload and static load of the spring with one friction, as
    ``vehicle.loaded_content`` (meta, arrays) that every road of that friction starts from. Optional keys (a
    modelling variant, taichi_leaf.ride.sensitivity): clearance (m, Spring.clearance), contact (static_vehicle)."""
    from ..fe.contact import Friction
    from ..leafspring.spring import load_spring
    from .vehicle import loaded_content

    spring = remesh(load_spring(p["spring"]), p["mesh"])
    if "clearance" in p:
        spring = dataclasses.replace(spring, clearance=p["clearance"])
    return loaded_content(static_vehicle(spring, Friction(**p["friction"]), Vehicle(), road_solver(*p["scaling"]),
                                         **p.get("contact", {})))


def _road_case(p, base, progress, folder):
    """Sweep case: one road (class, seed) from the loaded state ``base``; its files in ``folder``. Returns the
    row: the case's tags, comfort metrics, cost and stage figures."""
    from .vehicle import loaded_from, road_run

    loaded = loaded_from(*base, "the sweep's setup")
    last = [0.0]

    def tick(st, e):
        if st.time - last[0] >= PROGRESS_S:
            progress(st.time - last[0])
            last[0] = st.time

    case = Path(folder).name
    rep = road_run(loaded, Road(p["road_class"], SPEED, p["duration"], p["seed"]), out_dir=folder, fade=p["fade"],
                   t_skip=p["skip"], progress=False, label=case, on_sample=tick)
    if rep["status"] != "done":
        raise RuntimeError(f"case {case}: road run {rep['status']} at t = {rep['simulated_s']:.6g} s")
    c, pre = rep["comfort"], loaded.preloaded
    return dict(**p["tags"], road_class=p["road_class"], seed=p["seed"], case=case,
                **{k: c[k] for k in RMS_KEYS}, A8_m_s2=c["A8_m_s2"], T_percent=c["T_percent"], E_dB=c["E_dB"],
                E_dB_paper_convention=c["E_dB_paper_convention"], VDV_daily_m_s1_75=c["VDV_daily_m_s1_75"],
                wall_s=rep["wall_s"], real_time_factor=rep["real_time_factor"], dt_s=rep["dt_s"],
                friction_J=rep["friction_J"], added_mass_kg=rep["added_mass_kg"],
                static_deflection_m=loaded.report["static_deflection_m"], preload_wall_s=pre.report["wall_s"],
                static_wall_s=loaded.report["wall_s"])


def road_sweep(name, spring_path, frictions, classes, seeds, duration, mesh=None, fade=0.5, skip=None,
               scaling=(None, "auto"), arch="cpu", tags=None, variants=None):
    """A ``sweep.Sweep`` of road runs: for every friction of ``frictions`` (case-name prefix -> Friction) one
    setup (preload and static load, ``_loaded``) and from it every class x seed road (``_road_case``). Case keys
    <prefix>_<class>, with several seeds <prefix>_<class>_s<seed>. ``tags`` (prefix -> dict) go into each row
    (default: surface_condition = the prefix). ``variants`` (prefix -> dict): setup keys that replace or add to
    the prefix's (mesh, clearance, contact: ``_loaded``). Cost: simulated road s."""
    from .sweep import Case, Sweep

    spring_path = Path(spring_path).resolve()
    mesh = ROAD_MESH if mesh is None else mesh
    tags = tags or {k: dict(surface_condition=k) for k in frictions}
    variants = variants or {}
    setups = {k: {**dict(spring=str(spring_path), mesh=mesh, friction=dataclasses.asdict(f), scaling=list(scaling)),
                  **variants.get(k, {})}
              for k, f in frictions.items()}
    cases = tuple(Case(f"{k}_{c}" + (f"_s{s}" if len(seeds) > 1 else ""),
                       dict(road_class=c, seed=s, duration=duration, fade=fade, skip=skip, tags=tags[k]), k, duration)
                  for k in frictions for c in classes for s in seeds)
    definition = dict(spring=str(spring_path), spring_sha256=hashlib.sha256(spring_path.read_bytes()).hexdigest(),
                      speed_m_s=SPEED, vehicle=dataclasses.asdict(Vehicle()))
    return Sweep(name, _road_case, cases, definition, _loaded, setups, arch, unit="s")


def paper_table5():
    """{(surface_condition, road_class): (A8 m/s^2, T %, E dB as printed)} from the paper's Table 5."""
    rows = np.genfromtxt(PAPER_TABLE5, delimiter=",", names=True, dtype=None, encoding="utf-8")
    return {(r["surface_condition"], r["road_class"]): (float(r["A8_m_per_s2"]), float(r["T_percent"]),
                                                        float(r["E_dB_as_printed"])) for r in rows}


def check_roads(spring_path, out, duration, fade, skip, classes, cases, jobs, mesh, scaling, seed=1, setups=None):
    """The checks of a road sweep before anything starts: classes, fade / skip against the duration, the
    scaling values and the size of the files and memory (budget.road_estimate: ``cases`` road runs from
    ``setups`` preloads, ``jobs`` at a time). Returns the skip (s)."""
    from ..leafspring.spring import load_spring
    from .budget import road_estimate

    for c in classes:
        Road(c, SPEED, duration, seed)
    skip_s = fade + 0.5 if skip is None else skip
    if not (0 <= fade < duration and 0 <= skip_s <= duration - 1.0):
        raise ValueError(f"fade={fade!r} s, skip={skip_s!r} s: need 0 <= fade < duration and skip <= duration - 1 s "
                         f"(duration {duration} s)")
    road_estimate(dict(spring=remesh(load_spring(spring_path), mesh), solver=road_solver(*scaling)), out, duration,
                  cases, jobs, key="--duration", setups=setups)
    return skip_s


def study(spring_path, out, duration=20.0, seed=1, jobs=None, arch="cpu", mesh=None, fade=0.5, skip=None,
          frictions=FRICTIONS, classes=CLASSES, mass_scaling_dt=None, fibre_scaling_dt="auto", progress=True,
          seeds=1, scheduler=None, resume=False, on_result=None):
    """The paper's Table 5: every friction x road class at 20 m/s, as a sweep (taichi_leaf.ride.sweep: a LocalCluster
    of ``jobs`` processes, default one per core, or the Dask cluster at ``scheduler``; ``resume`` runs only the
    cases the out folder has no result of). Each friction's preload and static load are done once (a setup
    task its roads start from).

    Every friction runs on the same ``seeds`` road realisations, seeds seed .. seed + seeds - 1 (common random
    numbers): Table 5 gives the mean and 95 % interval over them, paired.csv the paired friction differences.

    Fibre mass scaling to ``fibre_scaling_dt`` (default "auto": ROAD_FIBRE_DT or what the spring allows;
    None = unscaled), or conventional mass scaling with ``mass_scaling_dt`` instead.

    Writes out/cases/<friction>_<class>/ (with several seeds <friction>_<class>_s<seed>/; signals.csv,
    energy.csv, report.json), out/results/, sweep.json, sweep.csv (taichi_leaf.ride.sweep), out/table5.csv and
    out/table5.md (ours beside the paper's, with differences), out/paired.csv and out/paired.md
    (taichi_leaf.ride.study_stats), out/fatigue_table.csv / .md (each case's worst hot spot, taichi_leaf.ride.fatigue),
    out/study.json and the figures (taichi_leaf.viz.study). Returns the list of result rows.
    """
    from ..fe.contact import friction_preset
    from . import sweep

    if not duration > 0:
        raise ValueError(f"duration={duration!r} s: must be > 0")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds={seeds!r}: the number of road seeds must be an integer >= 1")
    road_seeds = tuple(range(seed, seed + seeds))
    presets = {f: friction_preset(f) for f in frictions}      # unknown names fail here, before anything starts
    mesh = ROAD_MESH if mesh is None else mesh
    scaling = (mass_scaling_dt, None if mass_scaling_dt else fibre_scaling_dt)
    n = len(frictions) * len(classes) * seeds
    skip_s = check_roads(spring_path, out, duration, fade, skip, classes, n,
                         min(n, 1 if scheduler else jobs or os.cpu_count()), mesh, scaling, seed, len(frictions))
    sw = road_sweep("study", spring_path, presets, classes, road_seeds, duration, mesh, fade, skip_s, scaling, arch)
    summary = dict(spring=str(spring_path), mesh=mesh, duration_s=duration, mass_scaling_dt=scaling[0],
                   fibre_scaling_dt=scaling[1], seed=seed, seeds=list(road_seeds), speed_m_s=SPEED, jobs=jobs,
                   scheduler=scheduler)
    out = Path(out)
    t0 = time.perf_counter()
    try:
        rows = sweep.run(sw, out, scheduler, jobs, resume, progress, on_result)
    except KeyboardInterrupt as e:
        done = sorted(p.stem for p in (out / sweep.RESULTS).glob("*.json"))
        write_json(out / "study.json", dict(summary, status="interrupted", signal=interrupt.signal_number(e).name,
                                            wall_s=time.perf_counter() - t0, cases_done=done))
        raise
    write_tables(rows, out)
    from .fatigue import study_fatigue
    study_fatigue(out)                           # fatigue_table.csv / .md beside Table 5
    write_json(out / "study.json", dict(summary, status="done", wall_s=time.perf_counter() - t0, rows=rows))
    return rows


def write_tables(rows, out):
    """table5.csv / .md (per cell the mean over the seeds and its 95 % interval, beside the paper's Table 5) and
    paired.csv / .md (paired friction differences): taichi_leaf.ride.study_stats. Returns the Table 5 rows."""
    from .study_stats import write_tables as write

    return write(rows, Path(out), paper_table5())[0]

