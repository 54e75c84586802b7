"""Size checks before a run: steps, wall time, files and memory estimated from the settings alone (no kernel
runs), printed, and a run whose files or memory cannot fit on this machine refused with a ValueError that
names the key setting its size (the CLI's exit code 2).

The run loop's own memory does not grow with the duration (records are streamed); what does is the input
curves (a stand's clamp motion, the road under the tyre, as tables of points), the stress Recorder's history
and the post-processing of a road run (signals.csv read back for the comfort metrics). The costs per unit
below were measured on this project's 2-core VM (README, "Interruption, checkpoints and resume"): estimates
to catch the absurd, not timings.
"""

import os
import shutil
import warnings
from pathlib import Path

# s per hex8 and step, contact and records included (fused CPU loop): the default spring's road runs of the
# study took 60 us a step for its 122 hex8 (`taichi-leaf study --quick`, 2026-12-23), the file mesh's 1,740
# hex8 0.30 us each (README, Performance)
WALL_PER_ELEMENT_STEP = 0.5e-6
# s before a process's first step on an empty kernel cache: Taichi's front end and compiles of a road run
# (benchmarks/startup.py --child with an empty HOME: 41.2 s, README "The front end"; ~25 s with the cache)
PROCESS_START_S = 45.0
CSV_VALUE_B = 18                 # bytes per value of a CSV row (up to 15 significant digits and a comma)
CURVE_POINT_B = 150              # bytes per point of a load curve while it is built (tuples of floats, arrays)
SIGNALS_ROW_READ_B = 600         # bytes per signals.csv row read back for the comfort metrics
PROCESS_B = 300e6                # Python, Taichi's runtime and the compiled kernels (260 MB measured)
PROFILE_SAMPLE_B = 100           # bytes per sample of `taichi-leaf road` (profile arrays, CSV columns)


def available_memory():
    """Bytes of memory a new allocation may take: MemAvailable of /proc/meminfo, else the free pages."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def free_disk(path):
    """Free bytes of the file system that holds ``path`` (or its nearest existing folder)."""
    p = Path(path).absolute()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def _bytes(b):
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if b < 1000 or unit == "PB":
            return f"{b:.3g} {unit}"
        b /= 1000


def _wall(s):
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.2g} s"


def check(what, key, out, disk_b, memory_b, steps=None, elements=None):
    """Print the estimate of ``what`` (with ``steps`` of a mesh of ``elements``: their wall time); refuse
    (ValueError naming ``key``) what does not fit on the disk of ``out`` or in the memory available. Returns
    the estimate."""
    wall = lo = None
    run = ""
    if steps is not None:     # a number, or (fewest, most): a step the State measures lies between
        lo, steps = (steps, steps) if isinstance(steps, (int, float)) else steps
        wall_of = [PROCESS_START_S + n * elements * WALL_PER_ELEMENT_STEP for n in (lo, steps)]
        wall = wall_of[1]
        run = (f"{steps:.3g} time steps, {_wall(wall)}" if lo == steps else
               f"{lo:.3g} to {steps:.3g} time steps, {_wall(wall_of[0])} to {_wall(wall)}")
        run += " of wall time on 2 CPU cores, "
    print(f"{what}: about {run}{_bytes(disk_b)} of files, {_bytes(memory_b)} of memory", flush=True)
    free, avail = free_disk(out), available_memory()
    if disk_b > free:
        raise ValueError(f"{key}: the run would write about {_bytes(disk_b)} into {out}, whose disk has "
                         f"{_bytes(free)} free")
    if memory_b > avail:
        raise ValueError(f"{key}: the run needs about {_bytes(memory_b)} of memory, this machine has "
                         f"{_bytes(avail)} available")
    return dict(steps=steps, wall_s=wall, steps_min=lo, disk_bytes=disk_b, memory_bytes=memory_b)


def _mesh_step(spring, solver):
    """(mesh, time step, the largest it may be, its text) of a spring's stand mesh under ``solver``, planned as
    State does (numpy only). A fibre scaling fitted to the model (Solver.fibre_scaling_fit) is measured by the
    State: then the unscaled step and the target, bounds of the step it reaches."""
    from dataclasses import replace

    from ..fe.hex8 import element_geometry
    from ..fe.solver import plan_time_step
    from ..leafspring.stages import spring_mesh

    mesh = spring_mesh(spring)
    if solver.fibre_scaling_dt is not None and not solver.fibre_scaling_fit:
        return mesh, solver.fibre_scaling_dt, solver.fibre_scaling_dt, f"dt {solver.fibre_scaling_dt:.3g} s"
    geo = element_geometry(mesh.points[mesh.hexes], spring.material)
    dt = plan_time_step(geo, spring.material, replace(solver, fibre_scaling_dt=None))[0].dt
    most = max(dt, solver.fibre_scaling_dt) if solver.fibre_scaling_fit else dt
    return mesh, dt, most, f"dt {dt:.3g} s" + (f" to {most:.3g} s" if most > dt else "")


def _preload_steps(spring, dt):
    """Steps of a preload (and of a static load): its ramp of 3 first-mode periods and as long again to
    relax (stages.preload)."""
    from ..leafspring.stages import first_mode_estimate
    return 2 * 3.0 / first_mode_estimate(spring) / dt


def _fixed_files(mesh):
    """Bytes of the files of a run whose size does not grow with it: a checkpoint (~3.5 kB per hex8) and its
    temporary copy while it is replaced, the reports."""
    return 8000 * mesh.n_elements + 1e5


def _vtu_b(mesh):
    """Bytes of one VTU step (solver.result_fields: 16 values per node, 35 per hex8, base64 binary)."""
    return 8 * 4 / 3 * (16 * mesh.n_nodes + 35 * mesh.n_elements)


def stand_estimate(cfg, out):
    """``check`` of a stand run file (experiment.load_run's cfg): preload, ramp and cycles."""
    from ..fe.config import Solver
    from ..fe.loads import TABLE_POINTS
    from ..fe.solver import DEFAULT_VTU_EVERY
    from ..leafspring.stages import SAMPLES_PER_CYCLE

    mesh, dt, _, dt_text = _mesh_step(cfg["spring"], Solver())
    cycles, f = cfg["cycles"], cfg["frequency"]
    # stand_motion: 256 points per cycle, each clamp station its own curve
    points = 256 * (cycles + 0.5) + 1
    if points > TABLE_POINTS:
        raise ValueError(f"[stand] cycles = {cycles}: the clamp motion needs {points:.4g} points, the kernels' curve "
                         f"tables hold {TABLE_POINTS} (at most {int((TABLE_POINTS - 1) / 256 - 0.5)} cycles)")
    stations = sum(1 for name in mesh.node_sets if name.startswith(("clamp_top@", "clamp_bottom@")))
    samples = SAMPLES_PER_CYCLE * (cycles + 0.5)
    disk = (samples * (3 + 11) * CSV_VALUE_B + samples / DEFAULT_VTU_EVERY * _vtu_b(mesh) + _fixed_files(mesh))
    steps = _preload_steps(cfg["spring"], dt) + (cycles + 0.5) / f / dt
    return check(f"stand run ({mesh.n_elements} hex8, {dt_text}, {cycles} cycles at {f:g} Hz)", "[stand] cycles",
                 out, disk, PROCESS_B + stations * points * CURVE_POINT_B, steps, mesh.n_elements)


def road_estimate(cfg, out, duration=None, cases=1, jobs=1, key="[road] duration", setups=None):
    """``check`` of a road run file (study.load_road_run's cfg), or with ``cases`` / ``jobs`` of a study of
    that many such runs of ``duration`` s, ``jobs`` at a time, from ``setups`` preloads and static loads
    (one per friction of the sweep; default one per case)."""
    from ..fe.loads import TABLE_POINTS
    from .vehicle import ROAD_TABLE_HZ

    duration = cfg["road"].duration if duration is None else duration
    if duration * ROAD_TABLE_HZ >= TABLE_POINTS:
        warnings.warn(f"{key} = {duration:g} s: the kernels' road table (at most {TABLE_POINTS} points) samples the "
                      f"road at {(TABLE_POINTS - 1) / duration:.3g} Hz, below the {ROAD_TABLE_HZ:g} Hz that keep its "
                      f"piecewise-linear steps off the axle (vehicle.road_curve)")
    mesh, dt, dt_most, dt_text = _mesh_step(cfg["spring"], cfg["solver"])
    fs, oversample = 1000.0, 4         # vehicle.road_run's defaults
    spots = len(cfg["spring"].leaves) + len(cfg.get("hot_spots", ()))
    rows = duration * fs
    disk = cases * (rows * (oversample * 11 + 10 + 1 + 4 * spots) * CSV_VALUE_B + _fixed_files(mesh) + _vtu_b(mesh))
    memory = PROCESS_B + duration * ROAD_TABLE_HZ * CURVE_POINT_B + rows * (SIGNALS_ROW_READ_B + 32 * spots)
    setups = cases if setups is None else setups
    steps = [(setups * 2 * _preload_steps(cfg["spring"], d) + cases * duration / d) / jobs for d in (dt_most, dt)]
    what = f"road run ({mesh.n_elements} hex8, {dt_text}, {duration:g} s of road)"
    if cases > 1:
        what = f"study ({cases} {what[:-1]} each, {jobs} at a time)"
    return check(what, key, out, disk, jobs * memory, steps, mesh.n_elements)


def road_profile_estimate(road, out):
    """``check`` of `taichi-leaf road`: the profile is built whole (an inverse FFT), then written."""
    return check(f"road profile ({road.n_samples:.3g} samples)", "--duration", out, road.n_samples * 3 * CSV_VALUE_B,
                 road.n_samples * PROFILE_SAMPLE_B)
