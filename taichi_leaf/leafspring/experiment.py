"""Run files (TOML) for ``taichi-leaf run``: what to simulate, read and checked before any kernel runs.

A stand run (the only kind so far; the road run comes with the vehicle coupling)::

    [run]
    kind = "stand"
    spring = "small_2leaf.toml"      # path relative to this file
    friction = "dry_clean"           # a Table 2 preset, "none", or a table {mu_s, mu_k, gamma}
    out = "runs/stand"               # optional, relative to the working directory
    state = "stand_small_pre.npz"    # optional, relative to this file: the preload is reused from it if
                                     # it was saved for this spring and friction, else computed and saved
    scaling = "auto"                 # optional: fibre mass scaling of the quasi-static stages ("auto": to
                                     # 5 us or what the spring allows), "none", or a target step in s

    [stand]
    amplitude = 0.002                # m, clamp motion up and down
    frequency = 20.0                 # Hz
    cycles = 2
    offset = 0.0                     # m, mean clamp displacement from the preloaded state
"""

import math
import signal
from contextlib import contextmanager
from pathlib import Path

from .. import interrupt
from ..checkpoint import EVERY_S, Checkpoints, Resume, fingerprint
from ..fe.contact import Friction, friction_preset
from ..files import read_toml, write_json
from .spring import load_spring
from .stages import SAMPLES_PER_CYCLE, SCALINGS

_KEYS = {"run": {"kind", "spring", "friction", "out", "state", "scaling"},
         "stand": {"amplitude", "frequency", "cycles", "offset"}}


def _fail(path, msg):
    raise ValueError(f"{path}: {msg}")


def number(path, where, val, unit, positive=False, nonnegative=False):
    """A run-file value as float; a non-number (TOML's true is none), NaN or inf, and with ``positive``
    (``nonnegative``) a value <= 0 (< 0) name the file and key."""
    ok = (not isinstance(val, bool) and isinstance(val, (int, float)) and math.isfinite(val)
          and (val > 0 or not positive) and (val >= 0 or not nonnegative))
    if not ok:
        _fail(path, f"{where} = {val!r}: must be a number{' > 0' if positive else ' >= 0' if nonnegative else ''} "
                    f"({unit})")
    return float(val)


def integer(path, where, val, minimum):
    """A run-file integer >= minimum (TOML's true is no integer), naming the file and key otherwise."""
    if isinstance(val, bool) or not isinstance(val, int) or val < minimum:
        _fail(path, f"{where} = {val!r}: must be an integer >= {minimum}")
    return val


def _friction(path, run):
    """The [run] friction of a run file: a Table 2 preset name, "none", or a table {mu_s, mu_k, gamma}."""
    fr = run.get("friction", "none")
    try:
        return (Friction(0.0) if fr == "none" else friction_preset(fr) if isinstance(fr, str)
                else Friction(**fr))
    except (TypeError, ValueError) as e:
        _fail(path, f"[run] friction = {fr!r}: {e}")


def _spring(path, run):
    """The [run] spring of a run file (relative to it); a missing file names the run file and key."""
    if not isinstance(run["spring"], str):
        _fail(path, f"[run] spring = {run['spring']!r}: must be a file name (a string)")
    spring = path.parent / run["spring"]
    if not spring.is_file():
        _fail(path, f"[run] spring = {run['spring']!r}: no such spring file {spring}")
    return load_spring(spring)


def step_estimate(spring):
    """The explicit time step of the spring's mesh, about: its smallest element size over the dilatational
    wave speed (no element's stable step exceeds it; the solver's is 0.5 to 0.9 of it), s."""
    size = min(min(l.thickness / spring.n_thickness, l.width / spring.n_width) for l in spring.leaves)
    return min(size, spring.element_length) / spring.material.wave_speed


def load_run(path, extra=None, kinds=("stand",)):
    """Read a run file; unknown tables or keys, missing keys and bad values name the file and key.

    extra: {table: keys} accepted besides those above (more tables, or more keys of [run] / [stand]),
    their values left to the caller (returned raw as cfg['tables']); kinds: the accepted [run] kinds. A
    kind other than 'stand' gives only kind, spring, friction, out and tables."""
    path = Path(path)
    known = {t: _KEYS.get(t, set()) | set((extra or {}).get(t, ())) for t in [*_KEYS, *(extra or {})]}
    data = read_toml(path, "run file")
    for table, content in data.items():
        if table not in known:
            _fail(path, f"unknown table [{table}]; known: {', '.join('[' + k + ']' for k in known)}")
        if not isinstance(content, dict):
            _fail(path, f"{table} = {content!r}: must be a table [{table}]")
        for key in content:
            if key not in known[table]:
                _fail(path, f"[{table}] unknown key {key!r}; known: {', '.join(sorted(known[table]))}")
    run = data.get("run") or _fail(path, "missing table [run]")
    if run.get("kind") not in kinds:
        _fail(path, f"[run] kind = {run.get('kind')!r}: " + ("only 'stand' runs exist so far" if kinds == ("stand",)
                                                             else f"must be one of {', '.join(kinds)}"))
    if "spring" not in run:
        _fail(path, "[run] missing key 'spring'")
    out = run.get("out", "runs/" + path.stem)
    if not isinstance(out, str):
        _fail(path, f"[run] out = {out!r}: must be a folder name (a string)")
    if run["kind"] != "stand":
        return dict(kind=run["kind"], spring=_spring(path, run), friction=_friction(path, run), out=out,
                    tables=data)
    stand = data.get("stand") or _fail(path, "missing table [stand]")
    amplitude = number(path, "[stand] amplitude", stand.get("amplitude"), "m", positive=True)
    frequency = number(path, "[stand] frequency", stand.get("frequency"), "Hz", positive=True)
    cycles = integer(path, "[stand] cycles", stand.get("cycles", 2), 1)
    offset = number(path, "[stand] offset", stand.get("offset", 0.0), "m")
    friction = _friction(path, run)
    state = run.get("state")
    if state is not None and not (isinstance(state, str) and state.endswith(".npz")):
        _fail(path, f"[run] state = {state!r}: must be a file name ending in .npz")
    scaling = run.get("scaling", "auto")
    if scaling not in SCALINGS and (isinstance(scaling, bool) or not isinstance(scaling, (int, float))
                                    or not (math.isfinite(scaling) and scaling > 0)):
        _fail(path, f"[run] scaling = {scaling!r}: use {' or '.join(map(repr, SCALINGS))} or a step in s (> 0)")
    spring = _spring(path, run)
    dt = step_estimate(spring)
    if frequency * SAMPLES_PER_CYCLE * dt > 1:
        _fail(path, f"[stand] frequency = {frequency:g} Hz: a cycle must span {SAMPLES_PER_CYCLE} time steps (the "
                    f"record's samples per cycle) and this mesh's step is about {dt:.2g} s: at most "
                    f"{1 / (SAMPLES_PER_CYCLE * dt):.3g} Hz")
    return dict(kind="stand", spring=spring, friction=friction, out=out, amplitude=amplitude, frequency=frequency,
                cycles=cycles, offset=offset, state=None if state is None else path.parent / state, scaling=scaling,
                tables=data)


def preload_for(cfg):
    """The preload of a run: from cfg['state'] if that file was saved for this spring, friction and scaling,
    else computed (and saved there if given). Returns (Preloaded, note for the report)."""
    from .stages import load_stage, preload, quasi_static_solver, save_stage, saved_or_made

    solver = quasi_static_solver(cfg.get("scaling", "auto"))
    return saved_or_made(cfg.get("state"),
                         lambda p: load_stage(p, spring=cfg["spring"], friction=cfg["friction"], solver=solver),
                         lambda: preload(cfg["spring"], friction=cfg["friction"], solver=solver), save_stage)


@contextmanager
def reporting(path, report):
    """Write ``report`` to ``path`` (report.json) however the run ends: its status as the run set it (done
    or interrupted, with the signal), 'interrupted' in the report's stage on a KeyboardInterrupt before or
    after the run loop, 'unstable' with the error on an InstabilityError; errors are raised on."""
    from ..fe.solver import InstabilityError

    try:
        yield
    except KeyboardInterrupt as e:
        report.update(status="interrupted", signal=interrupt.signal_number(e).name)
        write_json(path, report)
        raise
    except InstabilityError as e:
        report.update(status="unstable", error=str(e), step=e.step, time_s=e.time)
        write_json(path, report)
        raise
    if report.get("status") == "interrupted":
        report["signal"] = signal.Signals(interrupt.requested).name
    write_json(path, report)


def run_stand(cfg, out=None, resume=False, checkpoint_every=EVERY_S, progress=True):
    """Preload (or reuse the saved one; with ``resume`` the checkpoint's), then the stand cycles: the
    records (force_deflection.csv, energy.csv, vtu/) streamed into the out folder, a checkpoint every
    ``checkpoint_every`` s of wall time, report.json (``reporting``). Returns the report."""
    from .stages import stage_content, stage_from, stand_test

    out = Path(out or cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    report = dict(spring=cfg["spring"].name, friction=cfg["friction"].name, stage="preload")
    with reporting(out / "report.json", report):
        checkpoints = Checkpoints(out, fingerprint(cfg), checkpoint_every)
        back = Resume(out, checkpoints.fingerprint) if resume else None
        if back:
            meta, arrays = back.part("base")
            pre, state = stage_from(meta["stage"], arrays, back.path), meta["preload_note"]
        else:
            pre, state = preload_for(cfg)
        stage, arrays = stage_content(pre)
        checkpoints.parts["base"] = lambda: (dict(stage=stage, preload_note=state), arrays)
        report.update(stage="stand", preload=pre.report, state=state)
        res = stand_test(pre, cfg["amplitude"], cfg["frequency"], cfg["cycles"], cfg["offset"], out_dir=out,
                         keep_history=False, progress=progress, checkpoints=checkpoints, resume=back)
        report.update(status=res["status"],
                      stand={k: v for k, v in res.items() if k not in ("history", "state", "preload")})
    if res["status"] == "done":
        checkpoints.remove()
    return report
