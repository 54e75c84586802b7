"""Diagnosis workflow: where the model and a measurement disagree, which missing effects explain it.

Measured-data format. A *record* is a folder with ``experiment.toml`` and ``data.csv``; experiment.toml
is a run file (``taichi_leaf.leafspring.experiment``: [run] kind, spring, friction = the baseline model; [stand] the
excitation) with, besides::

    [run]
    kind = "stand"                   # or "road": a road run file's [vehicle], [mesh], [solver], and [road] fade,
                                     # skip (the road is data.csv's road_m; README 'Road records', RoadModel)
    [stand]
    t_ramp = 0.0025                  # optional, s: the ramp before the cycles (stages.stand_motion)
    [mesh]                           # optional, both kinds: the spring's discretisation (study.ROAD_MESH keys)
    element_length = 0.06
    [measurement]
    data = "data.csv"                # optional, relative to the folder
    sample_rate = 4000.0             # Hz, optional: checked against data.csv's time step
    lowpass = 1000.0                 # Hz, optional: the sensors' low-pass (2nd-order Butterworth, causal),
                                     # applied to the simulated channels as well
    noise = 0.01                     # optional, informative (synthetic data: the noise level used)
    [diagnose]                       # optional (see below)

An *experiment of several records* (stand runs at other amplitudes / frequencies, repeats of one) is a
folder whose experiment.toml lists them; they share the baseline (kind, spring, friction)::

    [experiment]
    records = ["a1", "a1_repeat", "a2"]   # record folders, relative to this file (no [diagnose] of their own)
    [diagnose]
    candidates = ["interleaf_friction", "viscous_damping"]   # default: all of effects.EFFECTS
    holdout_cycles = 1               # the last cycles of every record, not used for the calibration
    evidence = 10.0                  # BIC difference an effect must win by (default 10: 'very strong')
    [diagnose.bounds.static_kinetic_friction]
    mu_s = [0.0, 0.8]                # must contain the baseline's value; a number (or [v, v]) fixes it
    [diagnose.design]                # optional: the stand runs the user can make, to tell candidates apart
    amplitudes = [0.0005, 0.001]     # m
    frequencies = [20.0, 40.0]       # Hz
    cycles = 2                       # offset: the amplitude (clamp from 0 to 2 amplitudes) unless given

data.csv: stand ``time_s, displacement_m, force_N`` (time from the start of the stand motion,
displacement = clamp up from the preloaded state, force = net upward clamp force); road ``time_s,
road_m, acc_axle, acc_body, acc_seat``. Uniformly sampled, increasing time, no NaN.

``diagnose``: the noise floor from the record itself (the spread of repeated records of one excitation;
without repeats the cycle-to-cycle spread, an upper bound); forward selection of effects: every candidate
calibrated jointly with those already taken (bounded: a scrambled Sobol design over the bounds, then
a Gauss-Newton refinement on regression Jacobians from the best start: ``refine``), ranked by BIC with the effective number of
independent samples (n_eff = n (1 - rho) / (1 + rho), rho the residual's lag-1 autocorrelation), taken if
it wins by ``evidence``, until the misfit is no longer significant above the noise floor (and the model's
own scatter, ``model_scatter``: stick-slip with static above kinetic friction is chaotic); 95 % intervals
from the Jacobian, or for static/kinetic friction from its profile along gamma (``profiled``; where the model
is chaotic on the record's scale, fitted to the mean of ENSEMBLE runs per point: ``_Ensemble``); when the
best two are within the margin, the stand run of [diagnose.design] that tells
them apart best; the answer checked on the held-out cycles. ``synthesize`` writes twin-experiment data.
Road records: the same workflow with ``RoadModel`` (the vehicle on the measured road), ``RoadProblem`` (the
comfort-weighted accelerations) and ``road_noise_floor``.
"""

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import signal, stats
from scipy.optimize import lsq_linear
from scipy.stats import qmc

from .. import interrupt
from ..files import read_toml, write_json
from ..io import read_csv, write_csv
from ..leafspring.experiment import load_run, step_estimate
from ..leafspring.stages import SAMPLES_PER_CYCLE
from ..ride import comfort
from ..ride.study import ROAD_TABLES, remesh, road_settings
from . import effects as fx

STAND_COLUMNS = ("time_s", "displacement_m", "force_N")
ROAD_COLUMNS = ("time_s", "road_m", "acc_axle", "acc_body", "acc_seat")
DIAGNOSE_KEYS = {"candidates", "holdout_cycles", "holdout_s", "bounds", "evidence", "design"}
KIND_TABLES = {"stand": {"stand", "mesh"}, "road": {"road", "mesh", "solver", "vehicle"}}    # a record's own tables
EXTRA = {"stand": {"t_ramp"}, "measurement": {"data", "sample_rate", "lowpass", "noise", "seed"},
         "diagnose": DIAGNOSE_KEYS, **{t: ROAD_TABLES[t] for t in KIND_TABLES["road"]}}
EVIDENCE = 10.0          # BIC difference for 'very strong' evidence (Kass & Raftery 1995)
SIGNIFICANCE = 0.01      # a misfit above the noise floor is significant at this level (F test)
SCATTER_REL = 1e-9       # share of a parameter's bounds by which ``model_scatter`` moves the fit: far below any interval
ENSEMBLE = 4             # runs whose mean a chaotic model's point is, in ``profiled`` (``_Ensemble``)
METRIC = ("nrmse_force: RMS of the force residual / range of the measured force, over the window (pooled over "
          "the records, each by its own range)")
ROAD_METRIC = ("nrms_road: RMS of the residual of the Wk-weighted seat and the band-limited (ISO 2631-1 Hh Hl, "
               "0.4-100 Hz) body and axle accelerations, each / its measured RMS, over the window from [road] skip "
               "(pooled over the channels and records)")
ROAD_CHANNELS = ("acc_seat", "acc_body", "acc_axle")
ROAD_OVERSAMPLE = 2      # the road runs sample the bodies at this multiple of the record's rate (anti-alias FIR)
ROAD_FS = 500.0          # Hz, synthetic road records' default sample rate
ROAD_MIN_S = 1.0         # vehicle.road_run compares at least 1 s
ROAD_HOLDOUT = 0.25      # default share of a road record's compared window held out
NOISE_BAND_HZ = 100.0    # the noise floor of a road record: its channels' content from here ...
NOISE_BAND_TOP = 0.8     # ... to this share of the Nyquist frequency (below the anti-alias roll-off)
NOISE_BAND_MIN_HZ = 20.0


@dataclass
class Record:
    """One parsed, checked record (experiment.toml of a run, its data if read)."""

    path: Path
    cfg: dict
    t_ramp: float = None
    sample_rate: float = None
    lowpass: float = None
    noise: float = None
    data: dict = None
    data_path: Path = None

    @property
    def kind(self):
        return self.cfg["kind"]

    @property
    def base(self):
        return fx.Variant(self.cfg["friction"], self.cfg["spring"].clearance, 0.0, vehicle=self.cfg.get("vehicle"))

    @property
    def duration(self):
        if self.kind == "road":
            return len(self.data["time_s"]) / self.fs
        return self.t_ramp + self.cfg["cycles"] / self.cfg["frequency"]

    @property
    def fs(self):
        """The data's sample rate (Hz)."""
        return 1.0 / float(np.median(np.diff(self.data["time_s"])))

    @property
    def skip(self):
        """A road record: the start of its compared window (s from its first sample; default fade + 0.5 s)."""
        c = self.cfg
        return c["fade"] + 0.5 if c["skip"] is None else c["skip"]

    @property
    def name(self):
        return self.path.parent.name

    def excitation(self):
        c = self.cfg
        if self.kind == "road":
            return dict(road="measured (data road_m)", fade=c["fade"], skip=self.skip,
                        duration_s=None if self.data is None else self.duration)
        return dict(amplitude=c["amplitude"], frequency=c["frequency"], cycles=c["cycles"], offset=c["offset"])


@dataclass
class Experiment:
    """A parsed, checked experiment: its records and the [diagnose] settings."""

    path: Path
    records: list
    candidates: tuple = fx.for_kind("stand")
    holdout_cycles: int = 1
    holdout_s: float = None                         # road records: s at each record's end held out
    evidence: float = EVIDENCE
    bounds: dict = field(default_factory=dict)      # effect -> {param: (lo, hi)}, lo == hi: fixed
    design: list = None                             # [{amplitude, frequency, cycles, offset}] the user can run

    @property
    def kind(self):
        return self.records[0].kind

    @property
    def base(self):
        return self.records[0].base

    @property
    def cfg(self):
        return self.records[0].cfg


def _fail(path, msg):
    raise ValueError(f"{path}: {msg}")


def _positive(path, where, val, unit):
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not (math.isfinite(val) and val > 0):
        _fail(path, f"{where} = {val!r}: must be a number > 0 ({unit})")
    return float(val)


def _toml_path(path):
    path = Path(path)
    toml = path / "experiment.toml" if path.is_dir() else path
    if not toml.is_file():
        _fail(toml, "no experiment.toml here" if path.is_dir() or path.suffix != ".toml" else "no such file")
    return toml


def load_record(path, read_data=True, extra=EXTRA, road_run=False):
    """Parse and check one record: ``path`` is the folder (experiment.toml + data.csv) or the TOML.
    ``road_run``: a road run file (its [road] a generated road: what ``synthesize`` reads) instead of a
    record. Errors name the file and the field (table and key, CSV column and row)."""
    toml = _toml_path(path)
    cfg = load_run(toml, extra=extra, kinds=("stand", "road"))
    tab = cfg["tables"]
    for kind, tables in KIND_TABLES.items():
        for t in tables - KIND_TABLES[cfg["kind"]]:
            if t in tab:
                _fail(toml, f"[{t}]: a table of {kind} records, and this record's [run] kind is {cfg['kind']!r}")
    if cfg["kind"] == "road":
        cfg = road_settings(toml, cfg, measured=not road_run)
    elif "mesh" in tab:          # the spring's discretisation for its stand runs (study.ROAD_MESH's keys)
        try:
            cfg = dict(cfg, spring=remesh(cfg["spring"], tab["mesh"]))
        except ValueError as e:
            _fail(toml, str(e))
    ms = tab.get("measurement", {})
    rec = Record(toml, cfg)
    for key in ("sample_rate", "lowpass"):
        if key in ms:
            setattr(rec, key, _positive(toml, f"[measurement] {key}", ms[key], "Hz"))
    if "noise" in ms:
        val = ms["noise"]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not (math.isfinite(val) and val >= 0):
            _fail(toml, f"[measurement] noise = {val!r}: must be a number >= 0 (fraction of the channel's range)")
        rec.noise = float(val)
    data_name = ms.get("data", "data.csv")
    if not isinstance(data_name, str):
        _fail(toml, f"[measurement] data = {data_name!r}: must be a file name")
    rec.data_path = toml.parent / data_name
    if rec.kind == "stand":
        rec.t_ramp = (_positive(toml, "[stand] t_ramp", tab["stand"]["t_ramp"], "s") if "t_ramp" in tab["stand"]
                      else 0.5 / cfg["frequency"])
    if read_data:
        rec.data = _read_data(rec)
    return rec


def load_experiment(path, read_data=True):
    """Parse and check an experiment: one record (its folder or TOML) or an [experiment] of several. The
    records must be combinable (same kind, spring and baseline friction); errors name the file and key."""
    toml = _toml_path(path)
    tables = read_toml(toml, "experiment file")
    if "experiment" not in tables:
        rec = load_record(toml, read_data)
        return _with_diagnose(Experiment(toml, [rec]), rec.cfg["tables"].get("diagnose", {}))
    for table in tables:
        if table not in ("experiment", "diagnose"):
            _fail(toml, f"unknown table [{table}] beside [experiment]; known: [experiment], [diagnose] (the "
                        f"records' own tables live in their folders)")
    ex = tables["experiment"]
    if not isinstance(ex, dict) or set(ex) - {"records"}:
        _fail(toml, f"[experiment] has one key, records; got {', '.join(ex) if isinstance(ex, dict) else ex!r}")
    names = ex.get("records")
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        _fail(toml, f"[experiment] records = {names!r}: must be a non-empty list of record folders")
    records = []
    for i, name in enumerate(names):
        folder = toml.parent / name
        if not (folder / "experiment.toml").is_file() and not (folder.suffix == ".toml" and folder.is_file()):
            _fail(toml, f"[experiment] records[{i}] = {name!r}: no record (experiment.toml) at {folder}")
        rec = load_record(folder, read_data)
        if "diagnose" in rec.cfg["tables"]:
            _fail(rec.path, f"[diagnose]: a record of the experiment {toml} has none of its own (the "
                            f"experiment's [diagnose] governs all records)")
        records.append(rec)
    first = records[0]
    for i, rec in enumerate(records[1:], 1):
        road = ((("vehicle", "[vehicle]"), ("solver", "[solver]")) if rec.kind == first.kind == "road" else ())
        for key, what in (("kind", "[run] kind"), ("spring", "[run] spring"), ("friction", "[run] friction"), *road):
            if repr(rec.cfg[key]) != repr(first.cfg[key]):
                _fail(toml, f"[experiment] records[{i}] = {names[i]!r} cannot be combined with records[0] = "
                            f"{names[0]!r}: {what} differs ({rec.path}: {_short(rec.cfg[key])}, "
                            f"{first.path}: {_short(first.cfg[key])}); one experiment has one baseline model")
    return _with_diagnose(Experiment(toml, records), tables.get("diagnose", {}))


def _short(value):
    return getattr(value, "name", None) or repr(value)


def _with_diagnose(exp, dg):
    """The [diagnose] settings of an experiment, checked against its records."""
    toml = exp.path
    if not isinstance(dg, dict):
        _fail(toml, f"diagnose = {dg!r}: must be a table [diagnose]")
    for key in dg:
        if key not in DIAGNOSE_KEYS:
            _fail(toml, f"[diagnose] unknown key {key!r}; known: {', '.join(sorted(DIAGNOSE_KEYS))}")
    known = fx.for_kind(exp.kind)
    cands = dg.get("candidates", list(fx.default_candidates(exp.kind)))
    if not isinstance(cands, list) or not cands or not all(isinstance(c, str) for c in cands):
        _fail(toml, f"[diagnose] candidates = {cands!r}: must be a non-empty list of effect names")
    for c in cands:
        if c not in fx.EFFECTS:
            _fail(toml, f"[diagnose] candidates: unknown effect {c!r}; known: {', '.join(fx.EFFECTS)}")
        if c not in known:
            _fail(toml, f"[diagnose] candidates: {c!r} applies to {', '.join(fx.effect(c).kinds)} records, this "
                        f"experiment's are {exp.kind} records (theirs: {', '.join(known)})")
    exp.candidates = tuple(dict.fromkeys(cands))
    if exp.kind == "road":
        _road_windows(toml, dg, exp)
    else:
        if "holdout_s" in dg:
            _fail(toml, "[diagnose] holdout_s: a key of road records; stand records hold out cycles (holdout_cycles)")
        least = min(r.cfg["cycles"] for r in exp.records)
        hc = dg.get("holdout_cycles", 1)
        if isinstance(hc, bool) or not isinstance(hc, int) or not 1 <= hc < least:
            _fail(toml, f"[diagnose] holdout_cycles = {hc!r}: must be an integer in [1, [stand] cycles - 1 = "
                        f"{least - 1}] (a cycle for the calibration, at least one held out, in every record)")
        exp.holdout_cycles = hc
    if "evidence" in dg:
        exp.evidence = _positive(toml, "[diagnose] evidence", dg["evidence"], "BIC units")
    exp.bounds = _bounds(toml, dg.get("bounds", {}), exp)
    if "design" in dg:
        if exp.kind == "road":
            _fail(toml, "[diagnose.design]: the design proposes stand runs; road records have none")
        exp.design = _design(toml, dg["design"], exp)
    return exp


def _road_windows(toml, dg, exp):
    """Road records: holdout_s (default ROAD_HOLDOUT of the shortest compared window) leaves a calibration
    window after [road] skip in every record; the records are long enough for a road run and sampled fast
    enough for the noise band above the comfort band."""
    if "holdout_cycles" in dg:
        _fail(toml, "[diagnose] holdout_cycles: a key of stand records; road records hold out seconds (holdout_s)")
    for rec in exp.records:
        if rec.data is None:
            return
        if rec.duration < ROAD_MIN_S:
            _fail(rec.data_path, f"column time_s: the record lasts {rec.duration:.4g} s; a road run needs at least "
                                 f"{ROAD_MIN_S:g} s")
        if not rec.cfg["fade"] < rec.skip < rec.duration:
            _fail(rec.path, f"[road] skip = {rec.skip:g} s: must lie between [road] fade = {rec.cfg['fade']:g} s and "
                            f"the record's end ({rec.duration:.4g} s)")
        top = NOISE_BAND_TOP * rec.fs / 2
        if top - NOISE_BAND_HZ < NOISE_BAND_MIN_HZ:
            _fail(rec.data_path, f"column time_s: sampled at {rec.fs:.6g} Hz; the noise floor is estimated from "
                                 f"{NOISE_BAND_HZ:g} Hz to {NOISE_BAND_TOP:g} x the Nyquist frequency and needs "
                                 f"{NOISE_BAND_MIN_HZ:g} Hz of it: at least "
                                 f"{2 * (NOISE_BAND_HZ + NOISE_BAND_MIN_HZ) / NOISE_BAND_TOP:g} Hz")
    window = min(r.duration - r.skip for r in exp.records)
    hold = dg.get("holdout_s", ROAD_HOLDOUT * window)
    if isinstance(hold, bool) or not isinstance(hold, (int, float)) or not 0 < hold < 0.9 * window:
        _fail(toml, f"[diagnose] holdout_s = {hold!r}: must be a number of s in (0, {0.9 * window:.4g}) (the "
                    f"shortest record compares {window:.4g} s after [road] skip; most of it calibrates)")
    exp.holdout_s = float(hold)


def _bounds(toml, given, exp):
    """Bounds per candidate: defaults overridden by [diagnose.bounds.<effect>] <param> = [lo, hi] (or a
    number: fixed); a candidate whose bounds leave a parameter without effect is refused."""
    if not isinstance(given, dict):
        _fail(toml, f"[diagnose] bounds = {given!r}: must be a table of [diagnose.bounds.<effect>] tables")
    for name in given:
        if name not in fx.EFFECTS:
            _fail(toml, f"[diagnose.bounds.{name}]: unknown effect {name!r}; known: {', '.join(fx.EFFECTS)}")
        if name not in exp.candidates:
            _fail(toml, f"[diagnose.bounds.{name}]: {name} is not among the [diagnose] candidates "
                        f"({', '.join(exp.candidates)})")
    out = {}
    for name in exp.candidates:
        b = fx.default_bounds(name, exp.cfg["spring"], exp.base)
        table = given.get(name, {})
        if not isinstance(table, dict):
            _fail(toml, f"[diagnose.bounds] {name} = {table!r}: must be a table {{param = [lo, hi]}}")
        for key, val in table.items():
            where = f"[diagnose.bounds.{name}] {key}"
            if key not in b:
                _fail(toml, f"{where}: unknown parameter; {name} has {', '.join(b)}")
            val = [val, val] if isinstance(val, (int, float)) and not isinstance(val, bool) else val
            if not (isinstance(val, list) and len(val) == 2 and all(isinstance(v, (int, float)) and not
                    isinstance(v, bool) and math.isfinite(v) for v in val) and val[0] <= val[1]):
                _fail(toml, f"{where} = {table[key]!r}: must be [lo, hi] with finite numbers lo < hi, or a "
                            f"number (fixed)")
            b[key] = (float(val[0]), float(val[1]))
        why = fx.unidentifiable(name, b)
        if why:
            _fail(toml, f"[diagnose.bounds.{name}]: {why}: the candidate cannot be calibrated")
        for key, value in fx.baseline_values(name, exp.base).items():
            lo, hi = b[key]
            if not lo <= value <= hi:
                _fail(toml, f"[diagnose.bounds.{name}] {key} = [{lo:g}, {hi:g}] excludes the baseline value "
                            f"{value:g} (the effect switched off must lie within its bounds)")
        out[name] = b
    return out


def _design(toml, table, exp):
    """[diagnose.design]: amplitudes x frequencies (and cycles, offset) the user can run, each a stand run
    the mesh can resolve; it needs two candidates to tell apart, or one with a profiled parameter to narrow."""
    where = "[diagnose.design]"
    if len(exp.candidates) < 2 and not any(fx.effect(c).profile for c in exp.candidates):
        _fail(toml, f"{where}: an experiment design tells candidates apart, and [diagnose] candidates = "
                    f"{list(exp.candidates)!r} has fewer than two (nor one with a profiled parameter, as "
                    f"static_kinetic_friction's gamma)")
    if not isinstance(table, dict):
        _fail(toml, f"[diagnose] design = {table!r}: must be a table [diagnose.design]")
    unknown = set(table) - {"amplitudes", "frequencies", "cycles", "offset"}
    if unknown:
        _fail(toml, f"{where} unknown key {sorted(unknown)[0]!r}; known: amplitudes, frequencies, cycles, offset")
    lists = {}
    for key, unit in (("amplitudes", "m"), ("frequencies", "Hz")):
        val = table.get(key)
        if not isinstance(val, list) or not val:
            _fail(toml, f"{where} {key} = {val!r}: must be a non-empty list of numbers > 0 ({unit}): the stand "
                        f"runs you can make")
        lists[key] = [_positive(toml, f"{where} {key}", v, unit) for v in val]
    cycles = table.get("cycles", exp.cfg["cycles"])
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        _fail(toml, f"{where} cycles = {cycles!r}: must be an integer >= 1")
    dt = step_estimate(exp.cfg["spring"])
    for f in lists["frequencies"]:
        if f * SAMPLES_PER_CYCLE * dt > 1:
            _fail(toml, f"{where} frequencies: {f:g} Hz: a cycle must span {SAMPLES_PER_CYCLE} time steps and this "
                        f"mesh's step is about {dt:.2g} s: at most {1 / (SAMPLES_PER_CYCLE * dt):.3g} Hz")
    offset = table.get("offset")
    if offset is not None and (isinstance(offset, bool) or not isinstance(offset, (int, float))):
        _fail(toml, f"{where} offset = {offset!r}: must be a number (m)")
    return [dict(amplitude=a, frequency=f, cycles=cycles, offset=a if offset is None else float(offset))
            for a in lists["amplitudes"] for f in lists["frequencies"]]


def _read_data(rec):
    """data.csv: the kind's columns, finite, time increasing and uniform, covering the excitation."""
    p = rec.data_path
    if not p.is_file():
        _fail(p, f"no data file (named by [measurement] data in {rec.path.name}, default data.csv)")
    cols = read_csv(p)                  # its errors name the file
    need = STAND_COLUMNS if rec.kind == "stand" else ROAD_COLUMNS
    missing = [c for c in need if c not in cols]
    if missing:
        _fail(p, f"missing column(s) {', '.join(missing)}; a {rec.kind} record needs {', '.join(need)} "
                 f"(has {', '.join(cols)})")
    n = len(cols["time_s"])
    if n < 16:
        _fail(p, f"only {n} rows: too short a record")
    for c in need:
        bad = np.where(~np.isfinite(cols[c]))[0]
        if len(bad):
            _fail(p, f"column {c}: {len(bad)} value(s) NaN or infinite, first in data row {bad[0] + 1}")
    t = cols["time_s"]
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.where(dt <= 0)[0][0])
        _fail(p, f"column time_s: not increasing at data row {i + 2} ({t[i + 1]!r} after {t[i]!r})")
    step = float(np.median(dt))
    if np.abs(dt - step).max() > 0.01 * step:
        _fail(p, f"column time_s: not uniformly sampled (steps {dt.min():.6g} .. {dt.max():.6g} s)")
    if rec.sample_rate is not None and abs(1.0 / step - rec.sample_rate) > 1e-3 * rec.sample_rate:
        _fail(p, f"column time_s: sampled at {1.0 / step:.6g} Hz, [measurement] sample_rate says "
                 f"{rec.sample_rate:g} Hz")
    if rec.kind == "stand" and t[-1] < rec.duration - 2 * step:
        _fail(p, f"column time_s: ends at {t[-1]:.6g} s, the excitation lasts {rec.duration:.6g} s "
                 f"(t_ramp + cycles / frequency)")
    return {c: cols[c] for c in need}


# --- sensors ----------------------------------------------------------------------------------------

def lowpass(x, fc, fs):
    """Sensor low-pass: 2nd-order Butterworth (scipy.signal.butter), causal, started at rest at x[0]."""
    sos = signal.butter(2, fc, fs=fs, output="sos")
    return signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])[0]


def sensor(x, fs, fc=None):
    return x if fc is None else lowpass(x, fc, fs)


def nrmse(measured, model):
    """Normalised RMS error: RMS(model - measured) / range of the measured signal."""
    return float(np.sqrt(np.mean((model - measured) ** 2)) / np.ptp(measured))


# --- forward model -----------------------------------------------------------------------------------

class Models:
    """The StandModels of a session, one per record excitation and time grid, sharing their preloads (per
    spring, baseline friction and clearance) and their run counts; ``get`` reuses a model's cached runs."""

    def __init__(self):
        self._models, self.preloads, self.loaded = {}, {}, {}
        self.stats = dict(preloads=0, stand_runs=0, static_loads=0, road_runs=0, requests=0, wall_s=0.0)

    def get(self, rec, times, road=None):
        """The model of ``rec`` on ``times``: a StandModel, or a RoadModel driven by the record's road_m (or
        by ``road``, a road.Road: what a synthetic record simulates)."""
        key = model_key(rec, times, road)
        if key not in self._models:
            self._models[key] = (StandModel(rec, times, self) if rec.kind == "stand" else
                                 RoadModel(rec, times, self, road))
        return self._models[key]


class StandModel:
    """Forward runs of one stand record on its time grid: baseline spring, friction and excitation with a
    Variant's effects on. Preloads are cached per clearance (preloaded with the baseline's friction; the
    stand run takes the Variant's), FE runs per (friction, clearance); the dashpot adds to a run.

    Every run covers the whole record: the clamp motion is resampled for the kernels on a grid set by its
    length, and the spring's high-frequency response (the lower leaf's ~1.5 kHz bending mode in the clamp
    force) follows such details, so runs of different lengths differ by ~0.5 % of the force range, while
    runs of one length differ smoothly with the parameters."""

    def __init__(self, rec, times, pool=None):
        self.rec, self.cfg = rec, rec.cfg
        self.pool = pool if pool is not None else Models()
        self.stats = self.pool.stats
        self.times = np.asarray(times, float)
        self.fs = 1.0 / float(np.median(np.diff(self.times)))
        self.samples_per_cycle = max(50, math.ceil(self.fs / self.cfg["frequency"]))
        self.key = model_key(rec, self.times)
        self._runs = {}

    def preloaded(self, clearance):
        from ..leafspring.stages import preload, quasi_static_solver
        c = round(float(clearance), 12)
        scaling = self.cfg["scaling"]       # the record's [run] scaling, as `taichi-leaf run` takes it
        key = (repr(self.cfg["spring"]), repr(self.cfg["friction"]), repr(scaling), c)
        if key not in self.pool.preloads:
            t0 = time.perf_counter()
            self.pool.preloads[key] = preload(replace(self.cfg["spring"], clearance=c), friction=self.cfg["friction"],
                                              solver=quasi_static_solver(scaling))
            self.stats["preloads"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
        return self.pool.preloads[key]

    def run_key(self, variant):
        """What a stand run of ``variant`` depends on (the dashpot adds to a run)."""
        f = variant.friction
        return (f.mu_s, f.mu_k, f.gamma, round(float(variant.clearance), 12))

    def run(self, variant):
        """(time, deflection, force, velocity) of the FE stand run of ``variant``, cached."""
        from ..leafspring.stages import stand_test
        key = self.run_key(variant)
        if key not in self._runs:
            pre = self.preloaded(variant.clearance)
            t0 = time.perf_counter()
            c = self.cfg
            r = stand_test(pre, c["amplitude"], c["frequency"], c["cycles"], c["offset"], friction=variant.friction,
                           t_ramp=self.rec.t_ramp, samples_per_cycle=self.samples_per_cycle)
            if r["status"] != "done":       # stopped by SIGINT / SIGTERM: a partial run must not enter the cache
                interrupt.reraise()
            h = r["history"]
            t, d = h["time_s"], h["deflection_m"]      # (interval means: the chatter does not alias, StandRecord)
            self._runs[key] = (t, d, h["force_N"], np.gradient(d, t))
            self.stats["stand_runs"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
        return self._runs[key]

    def window(self, cycles):
        """Indices of the time grid up to the end of the first ``cycles`` cycles."""
        end = self.rec.t_ramp + cycles / self.cfg["frequency"]
        return np.where(self.times <= end + 1e-9)[0]

    def channels(self, variant, filtered=True):
        """(displacement, force) as the sensors would record them (``filtered``: through their low-pass), on
        the time grid up to the end of the excitation."""
        self.stats["requests"] += 1
        t, d, F, v = self.run(variant)
        ts = self.times[self.window(self.cfg["cycles"])]
        force = np.interp(ts, t, F) + fx.dashpot_force(variant.dashpot, np.interp(ts, t, v))
        lp = self.rec.lowpass if filtered else None
        return sensor(np.interp(ts, t, d), self.fs, lp), sensor(force, self.fs, lp)


class RoadModel:
    """Forward runs of one road record: the vehicle with the FE spring (``vehicle.static_load``,
    ``vehicle.road_run``, the record's [vehicle], [mesh] and [solver]: fibre-scaled by default, as the study)
    driven by the record's measured road_m (``road.MeasuredRoad``), faded in over [road] fade from the static
    equilibrium: the record starts mid-drive, the model at rest, so the comparison starts at [road] skip. The
    bodies are sampled at ROAD_OVERSAMPLE x the record's rate and the accelerations put on its times.

    What a Variant's parameters redo (the pool's caches, shared by all models of the pool): the preload (stage
    1) and the static load (stage 2) per clearance, both with the baseline friction; the road run (stage 3)
    per (friction, clearance, vehicle, dashpot), with the candidate's friction from that static load. The
    record starts mid-drive, so the stick state of the leaves at its first sample is not the static load's
    under any friction: like the bodies' state it is the start transient, forgotten by [road] skip
    (README 'Road records'; ``start_transient`` checks it). The tyre, the damper and the dashpot (which acts
    between axle and body, beside the damper) change only stage 3 too. A synthetic record's drive (``road``
    given: ``synthesize``) starts from the static load under its own friction, a history the diagnosis'
    model does not share."""

    def __init__(self, rec, times, pool=None, road=None):
        from ..ride.road import MeasuredRoad

        self.rec, self.cfg, self.synthetic = rec, rec.cfg, road is not None
        self.pool = pool if pool is not None else Models()
        self.stats = self.pool.stats
        self.times = np.asarray(times, float)
        self.fs = 1.0 / float(np.median(np.diff(self.times)))
        # the road's time 0 on the record's clock: road_run's samples (mid-points of its oversampled intervals)
        # then fall on the record's times (interpolating between them would filter the response)
        self.t0 = 0.0 if road is not None else float(self.times[0]) - 0.5 / (self.fs * ROAD_OVERSAMPLE)
        self.road = road if road is not None else MeasuredRoad(self.times, rec.data["road_m"], self.fs,
                                                               speed=self.cfg["speed"], start=self.t0)
        self.key = model_key(rec, self.times, road)
        self._runs = {}

    def preloaded(self, clearance):
        from ..leafspring.stages import preload
        c = round(float(clearance), 12)
        key = (repr(self.cfg["spring"]), repr(self.cfg["friction"]), repr(self.cfg["solver"]), c)
        if key not in self.pool.preloads:
            t0 = time.perf_counter()
            self.pool.preloads[key] = preload(replace(self.cfg["spring"], clearance=c), friction=self.cfg["friction"],
                                              solver=self.cfg["solver"])
            self.stats["preloads"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
        return self.pool.preloads[key]

    def loaded(self, friction, clearance):
        from ..ride.vehicle import static_load
        f = friction if self.synthetic else self.cfg["friction"]
        key = (repr(self.cfg["spring"]), repr(self.cfg["friction"]), repr(self.cfg["solver"]),
               round(float(clearance), 12), repr(self.cfg["vehicle"]), f.mu_s, f.mu_k, f.gamma)
        if key not in self.pool.loaded:
            pre = self.preloaded(clearance)
            t0 = time.perf_counter()
            self.pool.loaded[key] = static_load(pre, self.cfg["vehicle"], friction=f)
            self.stats["static_loads"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
        return self.pool.loaded[key]

    def run_key(self, variant):
        """What a road run of ``variant`` depends on."""
        f = variant.friction
        return (f.mu_s, f.mu_k, f.gamma, round(float(variant.clearance), 12), repr(variant.vehicle),
                float(variant.dashpot))

    def run(self, variant):
        """The road run's signals (vehicle.SIGNAL_COLUMNS at the record's rate, time from the road's start) of
        ``variant``, cached."""
        from ..ride.vehicle import road_run
        f = variant.friction
        key = self.run_key(variant)
        if key not in self._runs:
            ld = self.loaded(f, variant.clearance)
            v = variant.vehicle
            veh = replace(v, suspension_damping_c=v.suspension_damping_c + variant.dashpot)   # both axle to body
            t0 = time.perf_counter()
            r = road_run(replace(ld, vehicle=veh), self.road, friction=f, fs=self.fs, oversample=ROAD_OVERSAMPLE,
                         fade=self.cfg["fade"], t_skip=0.0, progress=False)
            if r["status"] != "done":       # stopped by SIGINT / SIGTERM: a partial run must not enter the cache
                interrupt.reraise()
            self._runs[key] = r["signals"]
            self.stats["road_runs"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
        return self._runs[key]

    def channels(self, variant, filtered=True):
        """{acc_seat, acc_body, acc_axle} on the record's times, as the sensors would record them
        (``filtered``: through their low-pass)."""
        self.stats["requests"] += 1
        sig = self.run(variant)
        lp = self.rec.lowpass if filtered else None
        return {c: sensor(np.interp(self.times, sig["time_s"] + self.t0, sig[c]), self.fs, lp) for c in ROAD_CHANNELS}


def metric_response(channel):
    """The frequency response the road metric compares ``channel`` through: Wk for the seat, the band
    limiting Hh Hl (0.4-100 Hz) for body and axle: ISO 2631-1 Annex A."""
    if channel == "acc_seat":
        return lambda f: comfort.weighting_response(f, "k")
    return comfort.band_limiting_response


def road_windows(rec, holdout_s):
    """(calibration, held-out) index arrays of a road record: from [road] skip to holdout_s before its end, and
    the rest."""
    t = rec.data["time_s"] - rec.data["time_s"][0]
    t_hold = t[-1] - holdout_s
    return np.where((t >= rec.skip) & (t < t_hold))[0], np.where(t >= t_hold)[0]


class RoadProblem:
    """``Problem`` of road records: the residual of every ROAD_CHANNELS channel through its ``metric_response``
    (each window filtered on its own, as one period), divided by the measured filtered channel's RMS in the
    calibration window, channel after channel, record after record."""

    def __init__(self, exp, models):
        self.exp, self.parts = exp, []
        for rec in exp.records:
            m = models.get(rec, rec.data["time_s"])
            windows = road_windows(rec, exp.holdout_s)
            measured = [{c: self.filtered(c, rec.data[c], w, m.fs) for c in ROAD_CHANNELS} for w in windows]
            scale = {c: comfort.rms(measured[0][c]) for c in ROAD_CHANNELS}
            self.parts.append((rec, m, windows, measured, scale))
        self.n = sum(len(p[2][0]) for p in self.parts) * len(ROAD_CHANNELS)

    @staticmethod
    def filtered(channel, x, window, fs):
        return comfort.filtered_signal(np.asarray(x)[window], fs, metric_response(channel))

    def residual(self, variant, holdout=False):
        out = []
        for rec, m, windows, measured, scale in self.parts:
            model = m.channels(variant)
            k = int(holdout)
            out += [(measured[k][c] - self.filtered(c, model[c], windows[k], m.fs)) / scale[c] for c in ROAD_CHANNELS]
        return np.concatenate(out)


def problem(exp, models):
    """The calibration problem of an experiment: ``Problem`` (stand) or ``RoadProblem``."""
    return RoadProblem(exp, models) if exp.kind == "road" else Problem(exp, models)


def sensor_response(f, fc, fs):
    """Frequency response of ``lowpass`` (1 without a low-pass) at f Hz (scipy.signal.sosfreqz)."""
    if fc is None:
        return np.ones(len(f), complex)
    return signal.sosfreqz(signal.butter(2, fc, fs=fs, output="sos"), worN=f, fs=fs)[1]


def road_noise_floor(prob):
    """The measurement noise of road records in the gap's units, from the records alone. With repeated records
    of one road (a road simulator replaying a profile: one model), the spread of their filtered channels about
    their mean in the calibration window (an unbiased variance, n (m - 1) degrees of freedom per group of m),
    each channel by the group's mean scale. Without, every channel's periodogram from NOISE_BAND_HZ to NOISE_BAND_TOP x Nyquist, above the comfort band where the vehicle's
    response has died out, divided by the sensor low-pass |H|^2, is the white noise's level
    (E|Y_k|^2 = n sigma^2 |H_k|^2); the filtered noise's variance in the calibration window is then sigma^2
    times the mean |metric response x H|^2 over its DFT bins (Parseval), / the channel's scale^2. The
    response's own content in the band makes it an upper bound. Returns dict(nrmse, method, dof, dof_eff,
    rho, band_hz) (dof: 2 per periodogram bin: chi^2 with 2 degrees of freedom each)."""
    groups = {}
    for part in prob.parts:
        groups.setdefault(id(part[1]), []).append(part)
    repeats = [g for g in groups.values() if len(g) > 1]
    if repeats:
        ss, dof, lag = 0.0, 0, 0.0
        for g in repeats:
            for c in ROAD_CHANNELS:
                X = np.array([p[3][0][c] for p in g]) / np.mean([p[4][c] for p in g])
                dev = X - X.mean(axis=0)
                ss += float((dev * dev).sum())
                lag += float(sum(d[1:] @ d[:-1] for d in dev))
                dof += dev.shape[1] * (len(g) - 1)
        rho = float(np.clip(lag / ss, 0.0, 0.98))
        return dict(nrmse=math.sqrt(ss / dof), method="repeats", dof=dof, dof_eff=dof * (1 - rho) / (1 + rho), rho=rho)
    ss, n_tot, dof = 0.0, 0, 0
    for rec, m, windows, measured, scale in prob.parts:
        fs = m.fs
        f = np.fft.rfftfreq(len(m.times), 1.0 / fs)
        band = (f >= NOISE_BAND_HZ) & (f <= NOISE_BAND_TOP * fs / 2)
        h2 = np.abs(sensor_response(f[band], rec.lowpass, fs)) ** 2
        n_cal = len(windows[0])
        fc = np.abs(np.fft.fftfreq(n_cal, 1.0 / fs))
        gain = np.abs(sensor_response(fc, rec.lowpass, fs)) ** 2
        for c in ROAD_CHANNELS:
            y = rec.data[c] - np.mean(rec.data[c])
            sigma2 = float(np.mean(np.abs(np.fft.rfft(y)[band]) ** 2 / h2)) / len(y)
            var = sigma2 * float(np.mean(gain * np.abs(metric_response(c)(fc)) ** 2))
            ss += n_cal * var / scale[c] ** 2
            n_tot += n_cal
            dof += 2 * int(band.sum())
    return dict(nrmse=math.sqrt(ss / n_tot), method="spectrum", dof=dof, dof_eff=float(dof), rho=0.0,
                band_hz=[NOISE_BAND_HZ, NOISE_BAND_TOP * prob.parts[0][1].fs / 2])


def model_key(rec, times, road=None):
    """What a model's runs depend on: a model may serve another record only if this matches."""
    c = rec.cfg
    grid = (rec.lowpass, len(times), float(times[0]), float(times[-1]))
    if rec.kind == "road":
        profile = repr(road) if road is not None else hashlib.sha256(np.asarray(rec.data["road_m"]).tobytes()).hexdigest()
        return (repr(c["spring"]), repr(c["friction"]), repr(c["vehicle"]), repr(c["solver"]), c["fade"], profile,
                *grid)
    return (repr(c["spring"]), repr(c["friction"]), repr(c["scaling"]), c["amplitude"], c["frequency"],
            c["cycles"], c["offset"], rec.t_ramp, *grid)


def design_record(rec, run):
    """A record of ``rec``'s baseline for another stand run {amplitude, frequency, cycles, offset} (its ramp the
    same share of a cycle), without data: what a design point or a synthetic record simulates."""
    cfg = {**rec.cfg, **run}
    return replace(rec, cfg=cfg, t_ramp=rec.t_ramp * rec.cfg["frequency"] / run["frequency"], data=None)


def record_times(rec, fs):
    """The sample times of a record of ``rec``'s excitation at ``fs``."""
    return np.arange(0.0, rec.duration + 0.5 / fs, 1.0 / fs)


# --- features ----------------------------------------------------------------------------------------

def features(t, d, F, frequency, t_end):
    """Signatures of the last cycle before t_end: loop area (J), loop width at mid-stroke and near the top
    reversal (N; a friction loop keeps its width up to the reversal, a viscous ellipse closes there), the
    stiffness of the lower and upper third of the stroke (N/m; a clearance makes it rise) and the 2nd and
    3rd force harmonics relative to the first."""
    sel = (t > t_end - 1.0 / frequency - 1e-12) & (t <= t_end + 1e-12)
    tc, dc, Fc = t[sel], d[sel], F[sel]
    out = dict(loop_area_J=float(np.trapezoid(Fc, dc)))
    lo, hi = dc.min(), dc.max()
    i_top = int(np.argmax(dc))
    up, down = slice(0, i_top + 1), slice(i_top, len(dc))

    def branch(s, x):
        order = np.argsort(dc[s])
        return np.interp(x, dc[s][order], Fc[s][order])

    width = {}
    for name, xi in (("mid", 0.5), ("end", 0.9)):
        x = lo + xi * (hi - lo)
        width[name] = float(branch(up, x) - branch(down, x))
    out.update(width_mid_N=width["mid"], width_reversal_N=width["end"])
    xs = np.linspace(lo, hi, 7)
    mean = 0.5 * (branch(up, xs) + branch(down, xs))
    out.update(stiffness_low_N_m=float((mean[2] - mean[0]) / (xs[2] - xs[0])),
               stiffness_high_N_m=float((mean[6] - mean[4]) / (xs[6] - xs[4])))
    w = 2 * np.pi * frequency * tc
    amp = [float(np.hypot(*np.linalg.lstsq(np.column_stack([np.sin(k * w), np.cos(k * w), np.ones_like(w)]), Fc,
                                          rcond=None)[0][:2])) for k in (1, 2, 3)]
    out.update(harmonic_2_ratio=amp[1] / amp[0], harmonic_3_ratio=amp[2] / amp[0])
    return out




# --- calibration -------------------------------------------------------------------------------------

REFINE_ITERATIONS = 3    # regression Gauss-Newton iterations of the local refinement (``refine``), at most
STEP_TOL = 0.1           # a Gauss-Newton step shorter than this many standard errors ends it (``step_is_small``)


def _sse(r):
    return float(r @ r)


def bic(sse, n, n_eff, k):
    """Bayesian information criterion of a Gaussian residual: n_eff ln(SSE / n) + k ln(n_eff) (Schwarz 1978)."""
    return n_eff * math.log(sse / n) + k * math.log(n_eff)


def effective_samples(r):
    """n (1 - rho) / (1 + rho), rho the residual's lag-1 autocorrelation (an AR(1) noise's independent samples)."""
    r = r - r.mean()
    rho = float(np.clip((r[1:] @ r[:-1]) / (r @ r), 0.0, 0.98))
    return len(r) * (1 - rho) / (1 + rho), rho


def variant_of(base, effects):
    """The baseline Variant with the effects {name: {param: value}} switched on, in order."""
    v = base
    for name, values in effects.items():
        v = fx.apply(name, values, v)
    return v


class Problem:
    """Residuals of the calibration windows of an experiment's records, each divided by its measured force
    range, one after the other (so every record weighs by its samples, not by its force level)."""

    def __init__(self, exp, models):
        self.exp, self.parts = exp, []
        for rec in exp.records:
            m = models.get(rec, rec.data["time_s"])
            idx = m.window(rec.cfg["cycles"] - exp.holdout_cycles)
            F = rec.data["force_N"][idx]
            self.parts.append((rec, m, idx, F, float(np.ptp(F))))
        self.n = sum(len(p[2]) for p in self.parts)

    def residual(self, variant, holdout=False):
        """(measured - model) / range over the calibration windows (``holdout``: over the held-out cycles)."""
        out = []
        for rec, m, idx, F, scale in self.parts:
            Fm = m.channels(variant)[1]
            if holdout:
                sel = np.arange(idx[-1] + 1, len(Fm))
                out.append((rec.data["force_N"][sel] - Fm[sel]) / scale)
            else:
                out.append((F - Fm[idx]) / scale)
        return np.concatenate(out)


def gap(r):
    """The pooled NRMSE of a scaled residual."""
    return float(np.sqrt(np.mean(r * r)))


def _uncached(cache, points):
    """{key: point} of the ``points`` not in ``cache`` (by ``_point_key``), each once, in their order."""
    new = {}
    for xf in points:
        if _point_key(xf) not in cache:
            new.setdefault(_point_key(xf), xf)
    return new


class _Space:
    """A calibration's free parameters: vectors to effect values {name: {param: value}} and back, and their
    residuals asked for in batches (``res``, a generator as ``calibration``: each point once)."""

    def __init__(self, names, keys, lo, free):
        self.names, self.keys, self.lo, self.free, self.cache = names, keys, lo, free, {}

    def values(self, xf):
        x = self.lo.copy()
        x[self.free] = xf
        out = {n: {} for n in self.names}
        for (n, p), v in zip(self.keys, x):
            out[n][p.name] = float(v)
        return out

    def vector(self, values):
        return np.array([values[n][p.name] for n, p in self.keys])[self.free]

    def res(self, points):
        """The residuals of ``points`` (free parameters): the new ones asked for in one batch."""
        new = _uncached(self.cache, points)
        if new:
            got = yield [self.values(xf) for xf in new.values()]
            self.cache.update(zip(new, got))
        return [self.cache[_point_key(xf)] for xf in points]


def calibration(base, names, bounds, start=None, also=lambda: []):
    """The calibration of the effects ``names`` (switched on together) within their bounds, as a generator:
    it yields lists of points (effects {name: {param: value}} over ``base``), is sent their residuals, and
    returns the fit; it yields None while it waits for ``also()`` (``calibrate`` drives it in this process,
    ``_calibrations`` several side by side, their points spread over worker processes).

    A scrambled Sobol design over the bounds of the new effect's parameters (``design_points``, seed 0; those
    of the effects taken before at ``start``, their optimum), the baseline and the point that ``start`` gives,
    then ``refine`` from the best of them (boxes of 1/8 of the bounds for the new parameters, about the
    design's spacing, 5 % for the others). An effect that holds another (static/kinetic friction holds
    constant friction, ``effects.contains``) is compared at the end with the points that the held one's optima
    ``also()`` give (``effects.start_values``: mu_s = mu_k = the constant mu, gamma as started; a run the held
    calibration made), and takes such a point if it fits better: so it never fits worse than the effect it
    holds. That point is a fallback, never a start: on the ridge mu_s = mu_k gamma does nothing, at gamma = 0
    mu_k does nothing, so the Jacobian there is singular and a refinement from it stays on the ridge (the
    static/kinetic twins came back as constant friction). ``also()`` is None until the held one is done.
    Returns dict(names, values {name: {param: value}}, residual, jac (the refinement's), keys, free, lo, hi,
    k, evaluations)."""
    keys = [(n, p) for n in names for p in fx.effect(n).params]
    lo = np.array([bounds[n][p.name][0] for n, p in keys])
    hi = np.array([bounds[n][p.name][1] for n, p in keys])
    free = lo < hi
    b0 = np.clip([fx.baseline_values(n, base)[p.name] for n, p in keys], lo, hi)

    def point(optimum, x):
        """x with the parameters that ``optimum`` gives (start_values), and which those were."""
        x, given = x.copy(), np.zeros(len(keys), bool)
        for i, (n, p) in enumerate(keys):
            v = fx.start_values(n, optimum)
            if p.name in v:
                x[i], given[i] = np.clip(v[p.name], lo[i], hi[i]), True
        return x, given

    start = start or {}
    x_start, known = point({n: start[n] for n in names if n in start}, b0)     # the effects' own optima
    sp = _Space(list(names), keys, lo, free)
    res, values, cache = sp.res, sp.values, sp.cache
    d = int(free.sum())
    fit = dict(names=list(names), keys=keys, free=free, lo=lo, hi=hi, k=d)
    if d == 0:
        r, = yield from res([np.empty(0)])
        return dict(fit, values=values(np.empty(0)), residual=r, jac=np.empty((len(r), 0)), evaluations=1)
    lo_f, hi_f, new = lo[free], hi[free], ~known[free]
    x, J = yield from search(res, [b0[free], point(start, x_start)[0][free]], x_start[free], new, lo_f, hi_f,
                             np.where(new, 0.125, 0.05) * (hi_f - lo_f))
    while (held := also()) is None:
        yield None
    fallbacks = [point(o, x_start)[0][free] for o in held]      # never a start (see above)
    for xh, rh in zip(fallbacks, (yield from res(fallbacks))):
        if _sse(rh) < _sse(cache[_point_key(x)]):
            x = xh
    return dict(fit, values=values(x), residual=cache[_point_key(x)], jac=J, evaluations=len(cache))


class _Ensemble:
    """The residuals of the mean response of ``size`` runs per point (``res``, a generator as ``_Space.res``): the
    point itself and size - 1 copies moved by k SCATTER_REL of the bounds' span (``scatter_point``), far below
    any interval. A chaotic model's objective jitters from point to point by its own scatter, so a search on
    single runs finds the jitter's minima (the static/kinetic twins: gamma flat from 5 to 40 s/m); the mean's
    scatter falls as 1 / sqrt(size) and its valley has its minimum where the parameters are."""

    def __init__(self, sp, lo, hi, size=ENSEMBLE):
        self.sp, self.lo, self.hi, self.size, self.cache = sp, lo, hi, size, {}

    def res(self, points):
        new = _uncached(self.cache, points)
        if new:
            got = yield from self.sp.res([scatter_point(xf, self.lo, self.hi, k) for xf in new.values()
                                          for k in range(self.size)])
            for i, key in enumerate(new):
                self.cache[key] = np.mean(got[i * self.size:(i + 1) * self.size], axis=0)
        return [self.cache[_point_key(xf)] for xf in points]


def ensemble_scatter(scatter, size):
    """The scatter of a fit to the mean of ``size`` runs: what a right model's mean misses a record by beyond its
    noise (the record's own realisation, var s^2 / 2, plus the mean's, s^2 / (2 size): nrmse), and how far two
    such means part (s / sqrt(size): ``rerun``, what ``consistent`` allows); s, the single runs' scatter (two
    runs part by it), kept as ``single``."""
    s = scatter["nrmse"]
    return dict(scatter, nrmse=s * math.sqrt(0.5 * (1 + 1 / size)), rerun=s / math.sqrt(size), single=s,
                ensemble=size)


def profiled(fit, floor):
    """A taken fit of an effect with a valley parameter (``effects.Effect.profile``: static/kinetic friction's
    gamma, along which mu_s and mu_k trade off), continued as a generator like ``calibration``: the model's
    own scatter at the fit (``scatter_from``: one run SCATTER_REL away); where the misfit is significant above
    the floor with that scatter (the search stopped short in the valley), or the scatter outweighs the
    likelihood ``band`` of a local interval (then the Jacobian's interval says nothing: the fit's misfit
    changes less across it than a re-run's), the ``profile`` over ``profile_grid`` (then also at the
    ``profile_midpoints`` about its best value) and a ``refine`` from its best point, taken if it fits better. In the second case the model is chaotic on this record's scale: the
    profile and the refinement then fit the mean of ENSEMBLE runs per point (``_Ensemble``), and the fit keeps
    that mean's residual and scatter (``ensemble_scatter``). Returns the fit with scatter, profile (or None)
    and its evaluations."""
    free, names = fit["free"], fit["names"]
    sp = _Space(names, fit["keys"], fit["lo"], free)
    lo_f, hi_f = fit["lo"][free], fit["hi"][free]
    x = sp.vector(fit["values"])
    sp.cache[_point_key(x)] = fit["residual"]
    keys = [k for k, f in zip(fit["keys"], free) if f]
    new = np.array([n == names[-1] for n, _ in keys])
    half = np.where(new, 0.125, 0.05) * (hi_f - lo_f)
    j = [i for i, (n, p) in enumerate(keys) if new[i] and fx.effect(n).profile == p.name]

    def scatter_at(x):
        r, rs = yield from sp.res([x, scatter_point(x, lo_f, hi_f)])
        return scatter_from(r, rs)

    r = fit["residual"]
    n_eff = _n_eff(r, floor)[0]
    out = dict(fit, scatter=(yield from scatter_at(x)), profile=None)
    chaotic = out["scatter"]["nrmse"] ** 2 > band(gap(r), n_eff)
    if j and (chaotic or misfit(r, n_eff, with_scatter(floor, out["scatter"]))["significant"]):
        ev = _Ensemble(sp, lo_f, hi_f) if chaotic else sp
        if chaotic:         # the fit itself as a mean: what the profile's points are compared with
            r = (yield from ev.res([x]))[0]
            out.update(residual=r, scatter=ensemble_scatter(out["scatter"], ev.size))
        def best(xs):       # index of the profile point that fits best
            return int(np.argmin([_sse(ev.cache[_point_key(xp)]) for xp in xs]))

        grid = profile_grid(lo_f[j[0]], hi_f[j[0]])
        xs = yield from profile(ev.res, x, j[0], grid, new, lo_f, hi_f, half)
        done, grid = dict(zip(grid, xs)), np.union1d(grid, profile_midpoints(grid, best(xs)))
        xs = yield from profile(ev.res, x, j[0], grid, new, lo_f, hi_f, half, done)
        out["profile"] = dict(param=keys[j[0]][1].name, grid=[float(g) for g in grid],
                              points=[sp.values(xp) for xp in xs], gaps=[gap(ev.cache[_point_key(xp)]) for xp in xs])
        x2, J2 = yield from refine(ev.res, xs[best(xs)], lo_f, hi_f, half)
        if _sse(ev.cache[_point_key(x2)]) < _sse(r):
            s2 = yield from scatter_at(x2)
            out.update(values=sp.values(x2), residual=ev.cache[_point_key(x2)], jac=J2,
                       scatter=ensemble_scatter(s2, ev.size) if chaotic else s2)
    out["evaluations"] = fit["evaluations"] + len(sp.cache) - 1
    return out


def search(res, starts, x_start, new, lo, hi, half):
    """The global then local search of ``calibration`` (a generator as ``refine``): ``starts`` and a scrambled
    Sobol design over the bounds of the ``new`` parameters (``design_points``, seed 0; the others at
    ``x_start``), then ``refine`` from the best of them. Returns (x, J) as ``refine``."""
    starts = list(starts)
    if new.any():
        for u in qmc.Sobol(int(new.sum()), scramble=True, seed=0).random(design_points(int(new.sum()))):
            x = np.array(x_start, float)
            x[new] = lo[new] + u * (hi[new] - lo[new])
            starts.append(x)
    sse = [_sse(r) for r in (yield from res(starts))]
    return (yield from refine(res, starts[int(np.argmin(sse))], lo, hi, half))


PROFILE_POINTS = 4       # values of a profiled parameter (``profile_grid``)


def profile_grid(lo, hi, n=PROFILE_POINTS):
    """Values of a profiled parameter: geometric over its bounds (from hi / 4^(n-1) where lo = 0): a decay
    rate informs the response by its order of magnitude."""
    return np.geomspace(lo, hi, n) if lo > 0 else hi * 4.0 ** -np.arange(n - 1, -1, -1)


def profile_midpoints(grid, k):
    """The geometric midpoints between ``grid``'s value k (the profile's best) and its neighbours: the profile
    there at twice the resolution, where a minimum between two coarse values would otherwise be read as the
    nearer one (the static/kinetic twin: gamma 30 s/m between 12.5 and 50)."""
    return [math.sqrt(grid[m] * grid[k]) for m in (k - 1, k + 1) if 0 <= m < len(grid)]


def profile(res, x, j, grid, new, lo, hi, half, done=None):
    """The profile along parameter j of the free ones (a generator as ``refine``): at every value of ``grid``
    the other parameters searched (``search``: from x, from the optima at the neighbouring values done before
    and a design over the new ones) with j held there, the values taken outwards from x's (so the search
    follows the valley); ``done``: {value: optimum} of values profiled before. Returns the optimum at each
    value of ``grid`` (full vectors)."""
    keep = np.arange(len(x)) != j
    out = {k: done[g] for k, g in enumerate(grid) if done and g in done}
    for k in sorted(set(range(len(grid))) - set(out),
                    key=lambda k: abs(math.log((grid[k] + 1e-300) / (x[j] + 1e-300)))):
        g = grid[k]
        def embed(y, g=g):
            z = np.array(x, float)
            z[keep], z[j] = y, g
            return z

        def sub(points, embed=embed):
            return (yield from res([embed(y) for y in points]))

        if keep.any():
            near = [out[m][keep] for m in (k - 1, k + 1) if m in out]
            y, _ = yield from search(sub, [x[keep]] + near, x[keep], new[keep], lo[keep], hi[keep], half[keep])
        else:
            y = np.empty(0)
            yield from sub([y])
        out[k] = embed(y)
    return [out[k] for k in range(len(grid))]


def _point_key(xf):
    return tuple(np.round(xf, 12))


def calibrate(prob, names, bounds, start=None, also=(), floor=None):
    """``calibration`` driven in this process, its residuals from ``prob``; with a noise ``floor``, then
    ``profiled`` (where the effect has a valley parameter)."""
    def evaluate(points):
        return [prob.residual(variant_of(prob.exp.base, p)) for p in points]

    fit = _drive(calibration(prob.exp.base, names, bounds, start, lambda: list(also)), evaluate)
    if floor is None or not fx.effect(names[-1]).profile:
        return fit
    return _drive(profiled(fit, floor), evaluate)


def _drive(gen, evaluate):
    """Run the generator ``gen`` to its return value, sending it ``evaluate`` of what it yields."""
    reply = None
    while True:
        try:
            points = gen.send(reply)
        except StopIteration as stop:
            return stop.value
        reply = evaluate(points)


def design_points(d):
    """Points of the start design for d new parameters: 4, or 2^ceil(log2(2 d)) (a balanced Sobol size)."""
    return max(4, 2 ** math.ceil(math.log2(2 * d)))


def refine(res, x0, lo, hi, half, iterations=REFINE_ITERATIONS):
    """Bounded Gauss-Newton on a regression Jacobian (a generator, as ``calibration``; ``res(points)`` yields
    the points' residuals): each iteration runs 2 d + 1 points of a Sobol design in a box about the best point
    (half-widths ``half``, halved every iteration), fits the residual vector linearly in the parameters over
    them (numpy lstsq: the fit averages the forward model's roughness, which a finite-difference step would
    follow) and takes the bounded linear least-squares step (scipy.optimize.lsq_linear), unless that step is
    shorter than STEP_TOL standard errors (``step_is_small``): then the best point of the box ends it. Returns
    (best point evaluated, the last regression Jacobian)."""
    d = len(x0)
    x, half = np.asarray(x0, float), np.asarray(half, float)
    J = None
    for it in range(iterations):
        u = qmc.Sobol(d, scramble=True, seed=it + 1).random(2 ** math.ceil(math.log2(2 * d + 1)))[: 2 * d + 1]
        P = np.vstack([x, np.clip(x + (2 * u - 1) * half, lo, hi)])
        R = np.array((yield from res(list(P))))
        A = np.column_stack([np.ones(len(P)), P - x])
        coef = np.linalg.lstsq(A, R, rcond=None)[0]
        J = coef[1:].T
        step = lsq_linear(J, -coef[0], bounds=(lo - x, hi - x)).x
        if step_is_small(J, step, R[0], lo, hi):
            return P[int(np.argmin([_sse(r) for r in R]))], J
        cand = np.clip(x + step, lo, hi)
        r_cand, = yield from res([cand])
        sse = [_sse(r) for r in (r_cand, *R)]
        x = [cand, *P][int(np.argmin(sse))]
        half = 0.5 * half
    return x, J


def step_is_small(J, step, r, lo, hi):
    """Whether the Gauss-Newton ``step`` is shorter than STEP_TOL standard errors of the parameters, all of them
    ``identified`` by J: its Mahalanobis length in the covariance of ``intervals``, |J step|^2 / (s^2 n / n_eff)
    with s^2 = SSE / (n - k) of the residual r at the point and n_eff its ``effective_samples`` (Bates & Watts
    1981's relative offset, with the effective sample count): a further step could not move the answer by a
    tenth of its interval. Where J does not inform a parameter (static/kinetic friction started on the ridge
    mu_s = mu_k, gamma = 0, where mu_k and gamma do nothing) a short step says nothing: False."""
    length2 = float(np.sum((J @ step) ** 2))
    if _sse(r) == 0.0:                 # an exact fit: no standard error to measure the step by
        return length2 == 0.0
    n_eff = effective_samples(r)[0]
    if not identified(half_widths(J, r, n_eff), lo, hi).all():
        return False
    return length2 < STEP_TOL ** 2 * _residual_variance(r, J.shape[1], n_eff)


def _residual_variance(r, k, n_eff):
    """s^2 n / n_eff with s^2 = SSE / (n - k): the variance the parameters' covariance scales with."""
    return _sse(r) / max(len(r) - k, 1) * len(r) / n_eff


def half_widths(J, r, n_eff):
    """Half-widths of the 95 % intervals of the parameters from the Jacobian J of the scaled residual r:
    covariance s^2 (J^T J)^-1 n / n_eff with s^2 = SSE / (n - k) (a correlated residual's samples are not
    independent), t quantile with n_eff - k degrees of freedom (Seber & Wild 2003, 5.1); inf for a parameter
    along a direction without information."""
    k = J.shape[1]
    half = np.full(k, np.inf)
    if k:
        cols = np.sqrt((J * J).sum(axis=0))
        ok = cols > 1e-12 * max(cols.max(), 1e-300)
        if ok.any():
            Js = J[:, ok] / cols[ok]                           # columns scaled: the conditioning of J^T J
            w, V = np.linalg.eigh(Js.T @ Js)
            keep = w > 1e-10 * w.max()
            cov = (V[:, keep] / w[keep]) @ V[:, keep].T        # a direction without information: no bound
            var = np.diag(cov) / cols[ok] ** 2
            var[np.abs(V[:, ~keep]).max(axis=1, initial=0.0) > 1e-3] = np.inf
            half[ok] = stats.t.ppf(0.975, max(n_eff - k, 1.0)) * np.sqrt(_residual_variance(r, k, n_eff) * var)
    return half


def identified(half, lo, hi):
    """Whether each parameter is informed: its interval narrower than half its bounds."""
    return 2 * np.asarray(half) < 0.5 * (np.asarray(hi) - np.asarray(lo))


def intervals(fit, n_eff):
    """95 % intervals {param: (lo, hi)} of the free parameters (``half_widths``), clipped to the bounds, and
    whether each is ``identified`` (a parameter the record does not inform is 'not identified'). Fixed
    parameters: (v, v). A fit with a profile (``profiled``): the profiled parameter's interval reaches out
    to the first values either side that fit worse than the answer (``consistent``), or to its bound, and
    every other parameter's covers its optima at the profile's values in there (a profile-likelihood
    interval on the profile's grid: along the valley the parameters trade off)."""
    half = half_widths(fit["jac"], fit["residual"], n_eff)
    out, informed, j = {}, {}, 0
    for i, (name, p) in enumerate(fit["keys"]):
        v = fit["values"][name][p.name]
        lo, hi = fit["lo"][i], fit["hi"][i]
        if fit["free"][i]:
            h = half[j]
            j += 1
            out[p.name] = (float(max(lo, v - h)), float(min(hi, v + h)))
            informed[p.name] = bool(identified(h, lo, hi))
        else:
            out[p.name], informed[p.name] = (v, v), True
    prof = fit.get("profile")
    if prof:          # the valley the profile found: the profiled parameter out to the values it rejects
        ok = np.flatnonzero(consistent(prof["gaps"], gap(fit["residual"]), n_eff, fit.get("scatter")))
        g, (i_p, _) = prof["grid"], next((i, p) for i, (n, p) in enumerate(fit["keys"]) if p.name == prof["param"])
        if len(ok):
            lo_p = g[ok[0] - 1] if ok[0] > 0 else fit["lo"][i_p]
            hi_p = g[ok[-1] + 1] if ok[-1] + 1 < len(g) else fit["hi"][i_p]
            for i, (name, p) in enumerate(fit["keys"]):      # the others as they trade off along it there
                if fit["free"][i]:
                    vals = [pt[name][p.name] for v, pt in zip(g, prof["points"]) if lo_p <= v <= hi_p]
                    vals += [lo_p, hi_p] if i == i_p else []
                    out[p.name] = (float(min([out[p.name][0]] + vals)), float(max([out[p.name][1]] + vals)))
                    informed[p.name] = informed[p.name] and bool(identified(
                        0.5 * (out[p.name][1] - out[p.name][0]), fit["lo"][i], fit["hi"][i]))
    return out, informed


def band(best, n_eff):
    """How much more gap^2 than the best fit's a point may leave inside a 95 % likelihood-ratio interval of one
    parameter: best^2 (exp(chi2_1(0.95) / n_eff) - 1)."""
    return best ** 2 * math.expm1(stats.chi2.ppf(0.95, 1) / n_eff)


def consistent(gaps, best, n_eff, scatter=None):
    """Which of ``gaps`` fit as well as the best fit's ``best``: gap^2 within its ``band``, plus the model's own
    scatter^2, the misfit a re-run of the same parameters adds (stick-slip: a difference below it is no
    evidence; of a fit to a mean of runs, how far two such means part: ``ensemble_scatter``'s rerun)."""
    lim = best ** 2 + band(best, n_eff) + (scatter.get("rerun", scatter["nrmse"]) ** 2 if scatter else 0.0)
    return [g * g <= lim for g in gaps]


# --- noise floor -------------------------------------------------------------------------------------

def noise_floor(prob):
    """The measurement noise in the gap's units, from the records alone: with repeated records of one
    excitation, the spread of their force about their mean (an unbiased variance, n (m - 1) degrees of
    freedom per group of m); without, the residual of each record about a periodic fit of its cycles after
    the first reversal (Fourier series to below Nyquist): the response's own non-periodic content (contact
    ringing) is in it, so it is an upper bound. Records are scaled by their ranges as in the gap. Returns
    dict(nrmse, method, dof, dof_eff, rho) or None (too few samples). Road records: ``road_noise_floor``."""
    if isinstance(prob, RoadProblem):
        return road_noise_floor(prob)
    groups = {}
    for rec, m, idx, F, scale in prob.parts:
        groups.setdefault(id(m), []).append((rec, m, scale))
    ss, dof, lag, var = 0.0, 0, 0.0, 0.0
    repeats = [g for g in groups.values() if len(g) > 1]
    method = "repeats" if repeats else "cycles"
    for g in (repeats or [[x] for grp in groups.values() for x in grp]):
        rec, m, _ = g[0]
        t = rec.data["time_s"]
        if repeats:
            sel = t >= rec.t_ramp
            X = np.array([r.data["force_N"][sel] for r, _, _ in g]) / np.mean([s for *_, s in g])   # one scale
            dev = X - X.mean(axis=0)
            ss += float((dev * dev).sum())
            dof += dev.shape[1] * (len(g) - 1)
        else:
            f = rec.cfg["frequency"]
            sel = t >= rec.t_ramp + 0.5 / f
            w = 2 * np.pi * f * (t[sel] - rec.t_ramp)
            harmonics = max(1, int(m.fs / f) // 2 - 1)
            A = np.column_stack([np.ones_like(w)] + [g_(k * w) for k in range(1, harmonics + 1) for g_ in (np.sin, np.cos)])
            y = rec.data["force_N"][sel] / g[0][2]
            dev = np.atleast_2d(y - A @ np.linalg.lstsq(A, y, rcond=None)[0])
            ss += float((dev * dev).sum())
            dof += dev.shape[1] - A.shape[1]
        lag += float(sum(d[1:] @ d[:-1] for d in dev))
        var += float(sum(d @ d for d in dev))
    if dof < 10:
        return None
    rho = float(np.clip(lag / var, 0.0, 0.98))
    return dict(nrmse=math.sqrt(ss / dof), method=method, dof=dof, dof_eff=dof * (1 - rho) / (1 + rho), rho=rho)


def misfit(r, n_eff, floor):
    """The misfit left above the noise floor: gap / floor and whether it is significant (F test of gap^2 /
    floor^2 with (n_eff, the floor's effective degrees of freedom), level SIGNIFICANCE)."""
    if floor is None:
        return dict(gap=gap(r), ratio=None, significant=None, critical_ratio=None)
    ratio = gap(r) / floor["nrmse"]
    crit = math.sqrt(stats.f.ppf(1 - SIGNIFICANCE, n_eff, floor["dof_eff"]))
    return dict(gap=gap(r), ratio=ratio, significant=bool(ratio > crit), critical_ratio=crit)


def model_scatter(prob, fit):
    """The model's own irreproducibility at a fit, in the gap's units (``scatter_from``): its residual against
    that of a run whose free parameters differ by SCATTER_REL of their bounds' span (``scatter_point``); the
    fit's own if ``profiled`` measured it. None where the fit has no free parameter."""
    if fit.get("scatter") or not np.any(fit["free"]):
        return fit.get("scatter")
    sp = _Space(fit["names"], fit["keys"], fit["lo"], fit["free"])
    moved = scatter_point(sp.vector(fit["values"]), fit["lo"][fit["free"]], fit["hi"][fit["free"]])
    return scatter_from(fit["residual"], prob.residual(variant_of(prob.exp.base, sp.values(moved))))


def scatter_point(x, lo, hi, k=1):
    """x moved by k SCATTER_REL of the bounds' span, into the bounds."""
    return np.where(x < hi, x + k * SCATTER_REL * (hi - lo), x - k * SCATTER_REL * (hi - lo))


def scatter_from(r, r_moved):
    """dict(nrmse, dof_eff, rel): the pooled RMS of the difference of two residuals whose parameters differ by
    SCATTER_REL, with its effective samples. Static friction above kinetic makes stick-slip chaotic, so two
    such runs part by as much as a record's noise (a model that is a smooth function of its parameters gives
    ~1e-13). A record of the same system carries its own realisation of it, so a right model misses it by
    floor^2 + scatter^2 (``with_scatter``; a twin record made by the model itself exactly so; a real record's
    repeats hold part of its own scatter already: conservative there)."""
    d = r - r_moved
    return dict(nrmse=gap(d), dof_eff=max(effective_samples(d)[0], 1.0), rel=SCATTER_REL)


def _n_eff(r, floor):
    """(n_eff, rho) of a residual: with a noise floor from repeats, the noise's own correlation's (a misfit's
    is larger), else the residual's (``effective_samples``)."""
    if floor and floor["method"] == "repeats":
        return len(r) * (1 - floor["rho"]) / (1 + floor["rho"]), floor["rho"]
    return effective_samples(r)


def with_scatter(floor, scatter):
    """The misfit a right model leaves: the noise floor and the model's scatter added in quadrature, their
    effective degrees of freedom combined as Satterthwaite's (1946)."""
    f2, d2 = floor["nrmse"] ** 2, scatter["nrmse"] ** 2
    dof = (f2 + d2) ** 2 / (f2 ** 2 / floor["dof_eff"] + d2 ** 2 / scatter["dof_eff"]) if d2 > 0 else floor["dof_eff"]
    return dict(floor, nrmse=math.sqrt(f2 + d2), dof_eff=dof)


def start_transient(prob, r, n_eff, left):
    """Road records: whether the residual ``r`` of a fit falls along the calibration window, as the model's
    start transient does (the model starts at rest, the record mid-drive): the RMS of its first and last
    quarters (pooled over channels and records) and an F test of their ratio (each quarter n_eff / 4
    effective samples, level SIGNIFICANCE). Flagged only where the misfit is significant: a transient below
    the noise floor does not bias the fit. None for stand records."""
    if not isinstance(prob, RoadProblem):
        return None
    first, last, at = [], [], 0
    for rec, m, windows, measured, scale in prob.parts:
        n = len(windows[0])
        part = r[at: at + n * len(ROAD_CHANNELS)].reshape(len(ROAD_CHANNELS), n)
        first.append(part[:, : n // 4].ravel())
        last.append(part[:, n - n // 4:].ravel())
        at += n * len(ROAD_CHANNELS)
    a, b = gap(np.concatenate(first)), gap(np.concatenate(last))
    q = max(n_eff / 4, 1.0)
    crit = math.sqrt(stats.f.ppf(1 - SIGNIFICANCE, q, q))
    return dict(first_quarter=a, last_quarter=b, ratio=a / b, critical_ratio=crit,
                significant=bool(a / b > crit and left["significant"]), skip_s=[rec.skip for rec in prob.exp.records])


# --- forward selection -------------------------------------------------------------------------------

def _with(names, name):
    """The effect set ``names`` with ``name`` added (a friction law replaces the other one)."""
    drop = set(fx.FRICTION_LAWS) if name in fx.FRICTION_LAWS else set()
    return [n for n in names if n not in drop] + [name]


_WORKER = {}     # a worker process's problem, per experiment (``_run_in_worker``)


def _worker_init(arch):
    import taichi_leaf
    taichi_leaf.init(arch=arch, threads=1)


def _models(prob):
    """The distinct models of a problem's records (repeated records of one excitation share one)."""
    return list({part[1].key: part[1] for part in prob.parts}.values())


def _runs_key(prob, variant):
    return tuple(m.run_key(variant) for m in _models(prob))


def _has_runs(prob, variant):
    return all(m.run_key(variant) in m._runs for m in _models(prob))


def _run_in_worker(exp, variant):
    """The forward runs of ``variant`` for the records of ``exp`` in a worker process (its own Models pool,
    kept for the process's later runs: preloads, static loads): returns (runs [(model key, run key, run)],
    their cost), which ``_store_runs`` puts into another process's models."""
    key = repr(exp.path)
    if key not in _WORKER:
        _WORKER.clear()
        _WORKER[key] = problem(exp, Models())
    prob = _WORKER[key]
    stats = prob.parts[0][1].stats
    before = dict(stats)
    runs = [(m.key, m.run_key(variant), m.run(variant)) for m in _models(prob)]
    return runs, {k: stats[k] - before[k] for k in stats}


def _store_runs(prob, runs):
    models = {m.key: m for m in _models(prob)}
    for model_key_, run_key, run in runs:
        models[model_key_]._runs[run_key] = run


def _calibrations(prob, exp, taken, remaining, start, jobs, progress, pool, profile_of=None, floor=None):
    """Every remaining candidate calibrated jointly with ``taken`` (``calibration``): in this process one after
    the other, or with jobs > 1 side by side, every forward run a task of ``pool``'s worker processes, at most
    ``jobs`` at a time, so that no worker idles while a candidate waits on one run (the runs are serial
    loops: the same trials either way to round-off; a worker's Taichi has one thread, this process's parallel
    reductions may add in another order). The runs come back into this process's models, where the residuals
    are taken; a run two candidates ask for is made once. Runs go out by the candidates' rank: a held one
    (that another holds, ``effects.contains``) first, then its holders, then the others. A holder compares
    its fit with the held one's optimum at the end (``calibration``): serially it is calibrated after it,
    side by side it waits only for that comparison. Every finished candidate is reported (the forward runs
    it asked for and its wall time). Returns the trials in ``remaining``'s order."""
    import heapq
    from concurrent.futures import FIRST_COMPLETED, wait

    stats = prob.parts[0][1].stats     # (the Models pool's, shared by the parts)
    base = exp.base
    sets = {name: _with(taken, name) for name in remaining}
    after = {n: fx.contains(n) for n in remaining if fx.contains(n) in remaining}   # candidate -> the one it holds
    progress(f"diagnose: step {len(taken) + 1}: {'profiling' if profile_of else 'calibrating'} "
             f"{', '.join(' + '.join(n) for n in sets.values())}"
             + (f" on {jobs} processes" if jobs > 1 else "") + f" ... ({stats['stand_runs'] + stats['road_runs']} "
             f"forward runs, {stats['wall_s']:.0f} s so far)")
    trials = {}

    def also(name):
        if name not in after:
            return []
        return [trials[after[name]]["values"]] if after[name] in trials else None

    held = [n for n in remaining if n in after.values()]
    order = held + list(after) + [n for n in remaining if n not in after and n not in held]
    gens = {n: profiled(profile_of, floor) if profile_of else calibration(base, sets[n], exp.bounds, start,
                                                                           lambda n=n: also(n)) for n in order}
    runs, t0 = dict.fromkeys(order, 0), dict.fromkeys(order, time.perf_counter())

    def finished(name, trial):
        trials[name] = trial
        progress(f"diagnose: {' + '.join(sets[name])}: {runs[name]} forward runs, {time.perf_counter() - t0[name]:.0f} s")

    def count():
        return stats["stand_runs"] + stats["road_runs"]

    if jobs == 1:
        for name in order:
            t0[name], before = time.perf_counter(), count()
            trial = _drive(gens[name], lambda points: [prob.residual(variant_of(base, p)) for p in points])
            runs[name] = count() - before
            finished(name, trial)
        return [dict(trials[n], added=n) for n in remaining]

    rank = {n: i for i, n in enumerate(order)}
    waiting, blocked, queue, queued, running = {}, set(), [], set(), {}

    def advance(name, reply):
        """Send ``reply`` to ``name``'s calibration until it needs runs not made yet (queued), waits on
        ``also`` or is done."""
        while True:
            try:
                points = gens[name].send(reply)
            except StopIteration as stop:
                return finished(name, stop.value)
            if points is None:
                return blocked.add(name)
            variants = [variant_of(base, p) for p in points]
            missing = [v for v in variants if not _has_runs(prob, v)]
            if not missing:
                reply = [prob.residual(v) for v in variants]
                continue
            waiting[name] = variants
            for v in missing:
                key = _runs_key(prob, v)
                if key not in queued:
                    queued.add(key)
                    heapq.heappush(queue, (rank[name], len(queued), v, name))
            return

    for name in order:
        advance(name, None)
    while True:
        for name in [n for n in blocked if also(n) is not None]:
            blocked.discard(name)
            advance(name, None)
        if len(trials) == len(order):
            return [dict(trials[n], added=n) for n in remaining]
        while queue and len(running) < jobs:
            _, _, v, name = heapq.heappop(queue)
            running[pool.submit(_run_in_worker, exp, v)] = name
        if not running:
            raise RuntimeError(f"diagnose: {sorted(blocked)} wait for candidates that are not calibrated")
        for fut in wait(running, return_when=FIRST_COMPLETED)[0]:
            name = running.pop(fut)
            made, cost = fut.result()
            _store_runs(prob, made)
            for k, v in cost.items():
                stats[k] += v
            runs[name] += cost["stand_runs"] + cost["road_runs"]
        for name in [n for n, vs in waiting.items() if all(_has_runs(prob, v) for v in vs)]:
            advance(name, [prob.residual(v) for v in waiting.pop(name)])


def forward_selection(prob, exp, floor, progress, jobs=1):
    """Effects added one at a time: every remaining candidate calibrated jointly with those taken, the best
    (BIC) taken if it beats the current model by ``evidence``, until none does or the misfit is no longer
    significant above the noise floor. jobs > 1: the candidates of a step calibrated side by side in that
    many processes (``_calibrations``). Returns (taken fit or None, steps)."""
    from concurrent.futures import ProcessPoolExecutor
    from contextlib import nullcontext
    from multiprocessing import get_context

    import taichi_leaf

    pool = (ProcessPoolExecutor(jobs, mp_context=get_context("spawn"), initializer=_worker_init,
                                initargs=(taichi_leaf.initialised_arch() or "cpu",)) if jobs > 1 else nullcontext())
    with pool:
        return _forward_selection(prob, exp, floor, progress, jobs, pool)


def _forward_selection(prob, exp, floor, progress, jobs, pool):
    current, steps = None, []
    remaining = list(exp.candidates)
    while remaining:
        taken = current["names"] if current else []
        trials = _calibrations(prob, exp, taken, remaining, current["values"] if current else None, jobs, progress,
                               pool)
        r_cur = current["residual"] if current else prob.residual(exp.base)     # (a start of every candidate)
        n_eff, rho = _n_eff(min([r_cur] + [t["residual"] for t in trials], key=_sse), floor)
        score_cur = bic(_sse(r_cur), prob.n, n_eff, current["k"] if current else 0)
        for t in trials:
            t["score"] = bic(_sse(t["residual"]), prob.n, n_eff, t["k"])
        trials.sort(key=lambda t: t["score"])
        best = trials[0]
        step = dict(trials=trials, score_before=score_cur, n_eff=n_eff, rho=rho, gap_before=gap(r_cur),
                    taken=score_cur - best["score"] > exp.evidence)
        steps.append(step)
        if not step["taken"]:
            step["stop"] = f"no candidate beats the model by {exp.evidence:g} BIC"
            break
        held = next((t for t in trials if t["added"] == fx.contains(best["added"])), None)
        if floor and fx.effect(best["added"]).profile and (held is None or held["score"] - best["score"] > exp.evidence):
            # a valley parameter, and the effect it holds would not do (else that one is the answer)
            best = trials[0] = _calibrations(prob, exp, taken, [best["added"]], None, jobs, progress, pool,
                                             profile_of=best, floor=floor)[0]
            best["score"] = bic(_sse(best["residual"]), prob.n, n_eff, best["k"])
        current, r_cur = best, best["residual"]
        remaining = [n for n in remaining if n not in (best["added"], fx.contains(best["added"]))]
        step["misfit"] = misfit(r_cur, n_eff, floor)
        if step["misfit"]["significant"]:             # above the noise: is it the model's own scatter?
            step["scatter"] = best["scatter"] = model_scatter(prob, best)
            if step["scatter"] and step["scatter"]["nrmse"] > 0.0:
                step["misfit"] = dict(misfit(r_cur, n_eff, with_scatter(floor, step["scatter"])),
                                      noise_only=step["misfit"])
        if step["misfit"]["significant"] is False:
            step["stop"] = "the misfit is within the noise floor" + (" and the model's own scatter" if
                                                                     "noise_only" in step["misfit"] else "")
            break
    return current, steps


# --- experiment design -------------------------------------------------------------------------------

def design(exp, models, floor, fits):
    """The stand runs of [diagnose.design], each predicted by the two calibrated models ``fits``: RMS of the
    force difference / the noise floor (the floor as a share of the predicted force range, as measured) and
    the evidence it would give, sum((F_a - F_b)^2) / sigma^2 (1 - rho) / (1 + rho) with the floor's noise
    correlation; best first."""
    rec0 = exp.records[0]
    fs = 1.0 / float(np.median(np.diff(rec0.data["time_s"])))
    va, vb = (variant_of(exp.base, f["values"]) for f in fits)
    rows = []
    for run in exp.design:
        rec = design_record(rec0, run)
        m = models.get(rec, record_times(rec, fs))
        Fa, Fb = m.channels(va)[1], m.channels(vb)[1]
        sel = m.times[: len(Fa)] >= rec.t_ramp
        sigma = floor["nrmse"] * float(np.ptp(Fa[sel]))
        diff = (Fa - Fb)[sel]
        rows.append(dict(run, rms_difference_over_noise=float(np.sqrt(np.mean(diff ** 2))) / sigma,
                         expected_evidence=float(diff @ diff) / sigma ** 2 * (1 - floor["rho"]) / (1 + floor["rho"])))
    return sorted(rows, key=lambda r: -r["expected_evidence"])


# --- the diagnosis -----------------------------------------------------------------------------------

def _candidate(t):
    """A calibrated trial as the report lists it."""
    return dict(effect=" + ".join(t["names"]), added=t["added"], parameters=_flat(t["values"]),
                gap_after=gap(t["residual"]), score=t["score"], k=t["k"])


def _flat(values):
    return {p: v for vals in values.values() for p, v in vals.items()}


def _say(message):
    """The diagnosis' progress lines, flushed: a redirected run shows them as it goes."""
    print(message, flush=True)


def diagnose(measured, out=None, models=None, progress=_say, jobs=1):
    """The diagnosis of a measured folder (one record or an experiment of several); writes report.json,
    report.md, comparison.csv and figures into ``out`` if given. ``models``: a Models pool to reuse (its
    cached runs). jobs: processes calibrating a step's candidates side by side (``forward_selection``).
    Returns the report dict."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs = {jobs!r}: must be an integer >= 1")
    exp = measured if isinstance(measured, Experiment) else load_experiment(measured)
    t0 = time.perf_counter()
    models = models if models is not None else Models()
    stats0 = dict(models.stats)
    prob = problem(exp, models)
    floor = noise_floor(prob)
    fit, steps = forward_selection(prob, exp, floor, progress, jobs)
    r_base = prob.residual(exp.base)                  # (a start of every candidate: cached)
    first = steps[0]
    n_eff = steps[-1]["n_eff"]
    r_fit = fit["residual"] if fit else r_base
    effects, params, ints, ident = [], {}, {}, {}
    if fit:
        ints, ident = intervals(fit, n_eff)
        params = _flat(fit["values"])
        for step in steps:
            if step["taken"]:
                t = step["trials"][0]
                effects.append(dict(effect=t["added"], gap_before=step["gap_before"], gap_after=gap(t["residual"]),
                                    closed=1 - gap(t["residual"]) / step["gap_before"],
                                    score_gain=step["score_before"] - t["score"]))
    left = misfit(r_fit, n_eff, floor)
    scatter = fit.get("scatter") if fit else None       # (profiled's, or forward selection's where it was needed)
    if scatter and scatter["nrmse"] > 0.0:
        left = dict(misfit(r_fit, n_eff, with_scatter(floor, scatter)), noise_only=left)
    with_own = " with the model's own scatter" if "noise_only" in left else ""
    transient = start_transient(prob, r_fit, n_eff, left)
    # the record cannot separate the best two of the step that took the last effect
    decisive = [s for s in steps if s["taken"]]
    indistinct = None
    if decisive and len(decisive[-1]["trials"]) > 1:
        a, b = decisive[-1]["trials"][:2]
        if b["score"] - a["score"] < exp.evidence:
            indistinct = dict(effects=[_candidate(a)["effect"], _candidate(b)["effect"]],
                              score_difference=b["score"] - a["score"])
            if exp.design and floor:
                progress("diagnose: predicting the design runs ...")
                indistinct["design"] = design(exp, models, floor, (a, b))
                indistinct["proposal"] = indistinct["design"][0]
    profiled_report = _profile_report(fit, n_eff) if fit and fit.get("profile") else None
    ends = profile_ends(fit["profile"], ints[fit["profile"]["param"]]) if profiled_report else None
    if ends and exp.design and floor:       # the run that would narrow the profiled parameter's interval
        progress(f"diagnose: predicting the design runs for {fit['profile']['param']} ...")
        profiled_report["design"] = design(exp, models, with_scatter(floor, scatter) if scatter else floor, ends)
        profiled_report["ends"] = [e["values"] for e in ends]
    variant = variant_of(exp.base, fit["values"]) if fit else exp.base
    gap_hold_before = gap(prob.residual(exp.base, holdout=True))
    gap_hold_after = gap(prob.residual(variant, holdout=True))
    comparison, feats, windows = (_road_extras if exp.kind == "road" else _stand_extras)(prob, exp, variant)
    runs = {k: models.stats[k] - stats0[k] for k in models.stats}
    names = [e["effect"] for e in effects]
    report = dict(
        experiment=str(exp.path), kind=exp.kind, spring=exp.cfg["spring"].name, baseline_friction=repr(exp.cfg["friction"]),
        records=[dict(path=str(r.path), **r.excitation()) for r in exp.records],
        effect=" + ".join(names) or "none", effects=effects, parameters=params,
        intervals={k: list(v) for k, v in ints.items()}, identified=ident,
        gap_before=gap(r_base), gap_after=gap(r_fit), gap_holdout_before=gap_hold_before,
        gap_holdout_after=gap_hold_after, metric=ROAD_METRIC if exp.kind == "road" else METRIC, noise_floor=floor,
        misfit=left,
        missing=(f"an effect is still missing: the misfit left, {left['gap']:.4f}, is {left['ratio']:.1f} x the "
                 f"noise floor{with_own} (significant above {left['critical_ratio']:.2f} x)") if left["significant"] else None,
        model_scatter=scatter, profile=profiled_report,
        scatter=scatter_sentence(left, scatter, profiled_report is not None),
        indistinct=indistinct, start_transient=transient,
        transient=(f"the misfit falls along the calibration window (first quarter {transient['first_quarter']:.4f}, last "
                   f"{transient['last_quarter']:.4f}: {transient['ratio']:.1f} x, significant above "
                   f"{transient['critical_ratio']:.2f} x): the model's start transient has not died out by [road] skip "
                   f"= {min(transient['skip_s']):g} s; a longer skip compares the drive, not the model's start "
                   f"(benchmarks/road_transient.py measures the decay)") if transient and transient["significant"] else None,
        candidates=[_candidate(t) for t in first["trials"]], score_baseline=first["score_before"],
        steps=[dict(gap_before=s["gap_before"], score_before=s["score_before"], n_eff=s["n_eff"], taken=s["taken"],
                    misfit=s.get("misfit"), stop=s.get("stop"), candidates=[_candidate(t) for t in s["trials"]])
               for s in steps],
        score="BIC = n_eff ln(SSE / n) + k ln(n_eff), lower is better", evidence=exp.evidence, n=prob.n,
        n_eff=n_eff, residual_rho=steps[-1]["rho"],
        windows=windows, features=feats,
        forward_runs=dict({k: v for k, v in runs.items() if k != "wall_s"}, simulation_wall_s=runs["wall_s"]),
        wall_s=time.perf_counter() - t0)
    if out is not None:
        write_report(report, out, comparison)
    return report


def _stand_extras(prob, exp, variant):
    """(comparison, features, windows) of the report of stand records."""
    rec, m = prob.parts[0][:2]
    t_cal = rec.t_ramp + (rec.cfg["cycles"] - exp.holdout_cycles) / rec.cfg["frequency"]
    comparison = _comparison(prob, exp.base, variant)
    c0 = comparison["record"] == 0
    tm, dm, Fm = comparison["time_s"][c0], comparison["displacement_m"][c0], comparison["force_measured_N"][c0]
    f = rec.cfg["frequency"]
    feats = dict(measured=features(tm, dm, Fm, f, t_cal),
                 baseline=features(tm, *m.channels(exp.base), f, t_cal),
                 corrected=features(tm, *m.channels(variant), f, t_cal))
    windows = dict(calibration_s=[float(rec.data["time_s"][0]), t_cal], calibration_cycles=rec.cfg["cycles"] -
                   exp.holdout_cycles, holdout_cycles=exp.holdout_cycles)
    return comparison, feats, windows


def road_features(channels, window, fs):
    """Comfort figures of road channels {acc_seat, acc_body, acc_axle} over ``window``: a_w of the seat (Wk),
    RMS of body and axle (band-limited, as the metric), their ratio T (paper eq. (4)), and the seat's
    one-third-octave band RMS from the lowest band the window resolves (comfort.third_octave_rms)."""
    f = {c: RoadProblem.filtered(c, channels[c], window, fs) for c in ROAD_CHANNELS}
    out = dict(a_w_seat_m_s2=comfort.rms(f["acc_seat"]), rms_body_m_s2=comfort.rms(f["acc_body"]),
               rms_axle_m_s2=comfort.rms(f["acc_axle"]))
    out["T_ratio"] = out["rms_body_m_s2"] / out["rms_axle_m_s2"]
    f_lo = comfort.lowest_third_octave(len(window) / fs)
    if f_lo < comfort.BAND_HZ[1]:
        for centre, v in zip(*comfort.third_octave_rms(np.asarray(channels["acc_seat"])[window], fs, f_lo=f_lo)):
            out[f"seat_{centre:g}Hz_m_s2"] = float(v)
    return out


def _road_extras(prob, exp, variant):
    """(comparison, features, windows) of the report of road records: the channels measured, baseline and
    corrected (sensor-filtered) of every record; the comfort figures of the first record's calibration window."""
    cols = {k: [] for k in ("record", "time_s", "window")}
    cols.update({f"{c}_{w}": [] for c in ROAD_CHANNELS for w in ("measured", "baseline", "corrected")})
    for i, (rec, m, windows, measured, scale) in enumerate(prob.parts):
        n = len(m.times)
        cols["record"].append(np.full(n, float(i)))
        cols["time_s"].append(m.times)
        w = np.zeros(n)
        w[windows[0]], w[windows[1]] = 1.0, 2.0
        cols["window"].append(w)
        for name, chans in (("measured", rec.data), ("baseline", m.channels(exp.base)), ("corrected", m.channels(variant))):
            for c in ROAD_CHANNELS:
                cols[f"{c}_{name}"].append(np.asarray(chans[c]))
    rec, m, windows = prob.parts[0][:3]
    feats = {name: road_features(chans, windows[0], m.fs) for name, chans in
             (("measured", rec.data), ("baseline", m.channels(exp.base)), ("corrected", m.channels(variant)))}
    t = rec.data["time_s"]
    return ({k: np.concatenate(v) for k, v in cols.items()}, feats,
            dict(calibration_s=[float(t[windows[0][0]]), float(t[windows[0][-1]])],
                 holdout_s=[float(t[windows[1][0]]), float(t[windows[1][-1]])]))


def _comparison(prob, base, variant):
    """Measured vs baseline vs corrected force of every record, one after the other (record = its index)."""
    cols = {k: [] for k in ("record", "time_s", "displacement_m", "force_measured_N", "force_baseline_N",
                            "force_corrected_N", "holdout")}
    for i, (rec, m, idx, F, scale) in enumerate(prob.parts):
        Fb, Fc = m.channels(base)[1], m.channels(variant)[1]
        n = len(Fb)
        cols["record"].append(np.full(n, float(i)))
        cols["time_s"].append(rec.data["time_s"][:n])
        cols["displacement_m"].append(rec.data["displacement_m"][:n])
        cols["force_measured_N"].append(rec.data["force_N"][:n])
        cols["force_baseline_N"].append(Fb)
        cols["force_corrected_N"].append(Fc)
        cols["holdout"].append((np.arange(n) > idx[-1]).astype(float))
    return {k: np.concatenate(v) for k, v in cols.items()}


def write_report(report, out, comparison):
    """report.json, comparison.csv, report.md and the figures (taichi_leaf.viz.diagnosis, from the files)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "report.json", report)
    road = report["kind"] == "road"
    write_csv(out / "comparison.csv", comparison, header_comment="diagnosis: measured vs baseline vs corrected; "
              "record = index in report.json records; " + ("window = 1 calibration, 2 held out, 0 before [road] "
                                                           "skip" if road else "holdout = 1 on the held-out cycles"))
    figs = []
    try:
        from ..viz.diagnosis import figures
        figs = figures(out)
    except ImportError as e:                      # matplotlib is an optional dependency ([viz])
        report["figures_skipped"] = str(e)
    write_json(out / "report.json", report)
    (out / "report.md").write_text(report_markdown(report, [Path(p).name for p in figs]))
    return out


def scatter_sentence(left, scatter, profiled):
    """The report's words where the misfit ``left`` is above the noise floor but within it and the model's own
    ``scatter`` (None otherwise): not a missing effect; with a fit to a mean of runs (``ensemble_scatter``),
    that mean's scatter too; where the intervals come from (the ``profiled`` ones, or a caution)."""
    if "noise_only" not in left or left["significant"]:
        return None
    mean = (f"the fit is to the mean of {scatter['ensemble']} such runs per point, whose own scatter is "
            f"{scatter['nrmse']:.4f} against this record; " if scatter.get("ensemble") else "")
    where = ("the intervals come from the profile below" if profiled else "parameters that move the fit by less "
             "than that are not told apart by this record, whatever their intervals say")
    return (f"the misfit left, {left['gap']:.4f}, is {left['noise_only']['ratio']:.1f} x the noise floor but within "
            f"the model's own scatter: runs whose parameters differ by {scatter['rel']:g} of their bounds part by "
            f"{scatter.get('single', scatter['nrmse']):.4f} (stick-slip is chaotic), so this is not a missing effect; "
            + mean + where)


def _profile_report(fit, n_eff):
    """The fit's profile (``profiled``) with which points fit as well as the answer (``consistent``)."""
    prof = fit["profile"]
    ok = consistent(prof["gaps"], gap(fit["residual"]), n_eff, fit.get("scatter"))
    return dict(param=prof["param"], rows=[dict(value=g, gap=e, parameters=_flat(pt), consistent=bool(o))
                                           for g, e, pt, o in zip(prof["grid"], prof["gaps"], prof["points"], ok)])


def _design_lines(rows, against):
    """The design runs (``design``) as Markdown: the first proposed, then the table."""
    p = rows[0]
    return ([f"Run next: amplitude {p['amplitude'] * 1e3:g} mm, {p['frequency']:g} Hz, {p['cycles']} cycles "
             f"(offset {p['offset'] * 1e3:g} mm): predicted difference {p['rms_difference_over_noise']:.1f} x "
             f"{against}, evidence ~{p['expected_evidence']:.0f}.", "",
             "| amplitude mm | frequency Hz | cycles | RMS difference / noise | evidence |", "|---|---|---|---|---|"]
            + [f"| {d['amplitude'] * 1e3:g} | {d['frequency']:g} | {d['cycles']} | "
               f"{d['rms_difference_over_noise']:.2f} | {d['expected_evidence']:.1f} |" for d in rows])


def profile_ends(prof, interval):
    """The profile's optima at the lowest and highest of its values inside the profiled parameter's
    ``interval`` (as fits {values}): what a run must tell apart to narrow it; None where fewer than two lie in
    it."""
    inside = [pt for v, pt in zip(prof["grid"], prof["points"]) if interval[0] <= v <= interval[1]]
    return (dict(values=inside[0]), dict(values=inside[-1])) if len(inside) > 1 else None


def _params(values, intervals=None):
    return ", ".join(f"{k} = {v:.4g}" + (f" [{intervals[k][0]:.4g}, {intervals[k][1]:.4g}]" if intervals else "")
                     for k, v in values.items()) or "-"


def report_markdown(r, figures=()):
    """The report as Markdown: the answer with intervals, the gaps, the noise floor, the steps, the features."""
    fl = r["noise_floor"]
    lines = [f"# Diagnosis of {r['experiment']}", "",
             f"**Missing effect: `{r['effect']}`** ({_params(r['parameters'], r['intervals'])}; 95 % intervals)", ""]
    lost = [k for k, v in r["identified"].items() if not v]
    if lost:
        lines += [f"Not identified by this record (interval wider than half the bounds): {', '.join(lost)}.", ""]
    for key in ("missing", "scatter", "transient"):
        if r.get(key):
            lines += [f"**{r[key][0].upper() + r[key][1:]}.**", ""]
    ind = r["indistinct"]
    if ind:
        lines += [f"**This record cannot separate `{ind['effects'][0]}` and `{ind['effects'][1]}`** (BIC "
                  f"{ind['score_difference']:.1f} apart, evidence needs {r['evidence']:g})."]
        if "proposal" in ind:
            lines += _design_lines(ind["design"], "the noise")
        else:
            lines += ["Give [diagnose.design] amplitudes, frequencies, cycles (the runs you can make) for the run "
                      "that tells them apart."]
        lines += [""]
    lines += [f"Metric: {r['metric']}.", "",
              "| | calibration window | held-out window |", "|---|---|---|",
              f"| baseline | {r['gap_before']:.4f} | {r['gap_holdout_before']:.4f} |",
              f"| corrected | {r['gap_after']:.4f} | {r['gap_holdout_after']:.4f} |", ""]
    if fl:
        mf = r["misfit"]
        how = {"repeats": "spread of repeated records",
               "cycles": "cycle-to-cycle spread, an upper bound: it holds the response's non-periodic content",
               "spectrum": "the channels' content from {:g} to {:g} Hz, above the comfort band, as white noise "
                           "through the sensor low-pass; an upper bound".format(*fl.get("band_hz", (0, 0)))}
        own = r.get("model_scatter") if "noise_only" in mf else None
        mean = (f"; the fit is to the mean of {own['ensemble']} such runs per point, {own['nrmse']:.4f} against the "
                f"record" if own and own.get("ensemble") else "")
        left = (f"misfit left {mf['noise_only']['ratio']:.2f} x the floor; the model's own scatter at the fit "
                f"{own.get('single', own['nrmse']):.4f} (runs whose parameters differ by {own['rel']:g} of their "
                f"bounds){mean}, with it {mf['ratio']:.2f} x" if own else f"misfit left {mf['ratio']:.2f} x the floor")
        lines += [(f"Noise floor {fl['nrmse']:.4f} ({fl['method']}: " + how[fl["method"]]
                   + f", {fl['dof']} degrees of freedom, {fl['dof_eff']:.0f} effective); {left} "
                   f"({'significant' if mf['significant'] else 'not significant'}, "
                   f"critical {mf['critical_ratio']:.2f} x at 1 %)."), ""]
    if r.get("profile"):
        pr = r["profile"]
        lines += [f"Profile of {pr['param']} (the others calibrated at each value; 'as good': within the 95 % "
                  f"likelihood band plus the model's own scatter; {pr['param']}'s interval reaches the first values "
                  f"either side that are not, the others' covers their values in there):", "",
                  f"| {pr['param']} | parameters | gap | as good as the answer |", "|---|---|---|---|"]
        lines += [f"| {w['value']:.4g} | {_params(w['parameters'])} | {w['gap']:.4f} | {'yes' if w['consistent'] else 'no'} |"
                  for w in pr["rows"]]
        lines += [""]
        if pr.get("design"):
            a, b = (_flat(e)[pr["param"]] for e in pr["ends"])
            lines += [f"To narrow {pr['param']} (its fits at {a:.4g} and {b:.4g} told apart):"]
            lines += _design_lines(pr["design"], "the noise with the model's scatter") + [""]
    lines += [f"n = {r['n']}, n_eff = {r['n_eff']:.1f}; an effect must beat the model's BIC by {r['evidence']:g}.", ""]
    if r["effects"]:
        lines += ["| order | effect | gap before | gap after | closed | BIC gain |", "|---|---|---|---|---|---|"]
        lines += [f"| {i} | {e['effect']} | {e['gap_before']:.4f} | {e['gap_after']:.4f} | {100 * e['closed']:.0f} % | "
                  f"{e['score_gain']:.1f} |" for i, e in enumerate(r["effects"], 1)]
        lines += [""]
    for i, s in enumerate(r["steps"], 1):
        lines += [f"Step {i} (model BIC {s['score_before']:.2f}, gap {s['gap_before']:.4f})"
                  + (f": stop, {s['stop']}" if s["stop"] else "") + ":", "",
                  "| rank | effects | parameters | gap after | BIC |", "|---|---|---|---|---|"]
        lines += [f"| {j} | {c['effect']} | {_params(c['parameters'])} | {c['gap_after']:.4f} | {c['score']:.2f} |"
                  for j, c in enumerate(s["candidates"], 1)]
        lines += [""]
    f = r["features"]
    lines += ["| feature (first record, last calibration cycle) | measured | baseline | corrected |", "|---|---|---|---|"]
    lines += [f"| {k} | {f['measured'][k]:.4g} | {f['baseline'][k]:.4g} | {f['corrected'][k]:.4g} |"
              for k in f["measured"]]
    fr = r["forward_runs"]
    runs = (f"{fr['road_runs']} road runs, {fr['static_loads']} static loads" if r["kind"] == "road" else
            f"{fr['stand_runs']} stand runs")
    lines += ["", (f"Forward runs: {runs} and {fr['preloads']} preloads simulated "
                   f"({fr['requests']} requested, the rest from the cache), {fr['simulation_wall_s']:.0f} s; "
                   f"diagnosis {r['wall_s']:.0f} s."), ""]
    lines += [f"![{Path(p).stem}]({p})" for p in figures]
    return "\n".join(lines) + "\n"


# --- synthetic measurements --------------------------------------------------------------------------

def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {v!r}")


def _toml(tables):
    """TOML text of {table: {key: value}} (nested dicts under a table become [table.key] tables)."""
    out = []

    def emit(name, content):
        flat = {k: v for k, v in content.items() if not (isinstance(v, dict) and all(isinstance(x, dict)
                                                                                       for x in v.values()) and v)}
        out.append(f"[{name}]")
        out.extend(f"{k} = {_toml_value(v)}" for k, v in flat.items())
        out.append("")
        for k, v in content.items():
            if k not in flat:
                for sub, subcontent in v.items():
                    emit(f"{name}.{k}.{sub}", subcontent)

    for name, content in tables.items():
        emit(name, content)
    return "\n".join(out)


def synthesize(run_file, out, effects=None, noise=0.0, lowpass_hz=None, sample_rate=None, seed=0, models=None,
               runs=None, repeats=1):
    """Twin-experiment data: the run file's model with ``effects`` {name: {param: value}} on (applied in
    order; none: the baseline), white noise of std ``noise`` x the channel's range, then the sensor
    low-pass. One record (out/experiment.toml: the run file's baseline, the [measurement] table, out/data.csv),
    or with ``runs`` [{amplitude, frequency, cycles, offset}] (default: the run file's [stand]) and ``repeats``
    per run an experiment of records out/rI_J/ (run I, repeat J, seeds seed, seed + 1, ...) listed by
    out/experiment.toml. out/truth.json says what was hidden (never read by diagnose), with the noise in
    the gap's units (noise_nrmse: RMS of the low-passed noise / range of the recorded force, pooled).
    A road run file (kind 'road', ``study.load_road_run``'s format) gives one road record (``_synth_road``).
    Returns (out, Models)."""
    rec = load_record(run_file, read_data=False, road_run=True)
    if rec.kind == "road" and runs is not None:
        raise ValueError(f"{rec.path}: a road run file gives records of its road (stand runs are for stand run "
                         f"files)")
    if noise is None or not (math.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise = {noise!r}: must be >= 0 (fraction of the channel's range)")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats = {repeats!r}: must be an integer >= 1")
    effects = {name: dict(params) for name, params in (effects or {}).items()}
    variant = rec.base
    for name, params in effects.items():
        if rec.kind not in fx.effect(name).kinds:
            raise ValueError(f"effect {name}: applies to {', '.join(fx.effect(name).kinds)} records, {rec.path} is "
                             f"a {rec.kind} run file")
        variant = fx.apply(name, params, variant)
        b = fx.default_bounds(name, rec.cfg["spring"], rec.base)
        for k, v in params.items():
            if not b[k][0] <= v <= b[k][1]:
                raise ValueError(f"effect {name}: {k} = {v!r} outside its bounds [{b[k][0]:g}, {b[k][1]:g}]")
    rec.lowpass = lowpass_hz if lowpass_hz is not None else rec.lowpass
    models = models if models is not None else Models()
    out = Path(out)
    truth = dict(effects=effects, noise=noise, lowpass=rec.lowpass, seed=seed)
    if rec.kind == "road":
        truth.update(_synth_road(rec, out, variant, effects, noise, sample_rate or rec.sample_rate or ROAD_FS, seed,
                                 models, repeats))
        write_json(out / "truth.json", truth)
        return out, models
    if runs is None and repeats == 1:
        fs = sample_rate or rec.sample_rate or 50.0 * rec.cfg["frequency"]
        truth["noise_nrmse"] = _synth_record(rec, out, variant, effects, noise, fs, seed, models, keep_diagnose=True)
        write_json(out / "truth.json", truth)
        return out, models
    names, nrmse2, n = [], 0.0, 0
    for i, run in enumerate(runs or [rec.excitation()]):
        r = design_record(rec, {**rec.excitation(), **run})
        fs = sample_rate or rec.sample_rate or 50.0 * r.cfg["frequency"]
        for j in range(repeats):
            names.append(f"r{i}_{j}")
            e = _synth_record(r, out / names[-1], variant, effects, noise, fs, seed + len(names) - 1, models)
            k = len(record_times(r, fs))
            nrmse2, n = nrmse2 + k * e ** 2, n + k
    tables = {"experiment": {"records": names}}
    if "diagnose" in rec.cfg["tables"]:
        tables["diagnose"] = rec.cfg["tables"]["diagnose"]
    (out / "experiment.toml").write_text(f"# synthetic experiment from {rec.path}\n" + _toml(tables))
    truth.update(noise_nrmse=math.sqrt(nrmse2 / n), records=names)
    write_json(out / "truth.json", truth)
    return out, models


def _synth_record(rec, out, variant, effects, noise, fs, seed, models, keep_diagnose=False):
    """One synthetic record of ``rec``'s excitation into ``out``; returns its noise in the gap's units."""
    times = record_times(rec, fs)
    model = models.get(rec, times)
    d, F = model.channels(variant, filtered=False)
    rng = np.random.default_rng(seed)
    dn = d + (rng.normal(0.0, noise * np.ptp(d), len(d)) if noise > 0 else 0.0)
    Fn = F + (rng.normal(0.0, noise * np.ptp(F), len(F)) if noise > 0 else 0.0)
    dn, Fn, Fc = sensor(dn, fs, rec.lowpass), sensor(Fn, fs, rec.lowpass), sensor(F, fs, rec.lowpass)
    out.mkdir(parents=True, exist_ok=True)
    tab = rec.cfg["tables"]
    run = _relative_run(tab, rec.path, out)
    meas = {"data": "data.csv", "sample_rate": fs, "noise": float(noise), "seed": int(seed)}
    if rec.lowpass is not None:
        meas["lowpass"] = float(rec.lowpass)
    tables = {"run": run, "stand": {**rec.excitation(), "t_ramp": rec.t_ramp}, "measurement": meas,
              **({"mesh": tab["mesh"]} if "mesh" in tab else {})}    # (the discretisation the data came from)
    if keep_diagnose and "diagnose" in tab:
        tables["diagnose"] = tab["diagnose"]
    (out / "experiment.toml").write_text(f"# synthetic measurement from {rec.path}\n" + _toml(tables))
    write_csv(out / "data.csv", {"time_s": times[: len(Fn)], "displacement_m": dn, "force_N": Fn},
              header_comment=f"synthetic stand measurement: {effects or 'baseline'}, noise {noise}, "
                             f"low-pass {rec.lowpass} Hz, seed {seed}")
    sel = times[: len(Fn)] >= rec.t_ramp
    return float(np.sqrt(np.mean((Fn - Fc)[sel] ** 2)) / np.ptp(Fn))


def _relative_run(tab, src, out):
    """The [run] table of a synthetic record in ``out``: the run file's (at ``src``), its paths relative to out."""
    run = dict(tab["run"])
    run["spring"] = os.path.relpath((src.parent / run["spring"]).resolve(), out.resolve())
    run.pop("out", None)
    if "state" in run:
        run["state"] = os.path.relpath((src.parent / run["state"]).resolve(), out.resolve())
    return run


def _synth_road(rec, out, variant, effects, noise, fs, seed, models, repeats=1):
    """Synthetic road records of a road run file: the drive starts [road] skip s before the record (its fade-in
    and settling happen before the first sample, as on a real road, whose record starts mid-drive), on an ISO
    road of [road] duration + skip s; the record is the last [road] duration s, sampled at ``fs``: road_m (exact: the profile's own noise is not modelled) and the
    accelerations with white noise of std ``noise`` x each channel's RMS, then the sensor low-pass. One
    record in ``out``, or with ``repeats`` an experiment of records out/rJ (the same drive replayed, noise
    seeds seed, seed + 1, ...). Returns truth's road items: noise_nrmse (the low-passed noise through the
    metric over the diagnosis' calibration windows, in the gap's units, pooled) and records."""
    cfg, tab = rec.cfg, rec.cfg["tables"]
    lead = round(rec.skip * fs) / fs            # whole samples: the record's times on the model's grid
    road = replace(cfg["road"], duration=cfg["road"].duration + lead)
    sig = models.get(rec, np.arange(int(round(road.duration * fs))) / fs, road=road).run(variant)
    keep = sig["time_s"] >= lead
    sig = {k: v[keep] - (lead if k == "time_s" else 0.0) for k, v in sig.items()}
    out.mkdir(parents=True, exist_ok=True)
    meas = {"data": "data.csv", "sample_rate": fs}
    if rec.lowpass is not None:
        meas["lowpass"] = float(rec.lowpass)
    road_tab = {"speed": cfg["speed"], "fade": cfg["fade"], "skip": rec.skip}
    names = [""] if repeats == 1 else [f"r{j}" for j in range(repeats)]
    noises = []
    for j, name in enumerate(names):
        rng = np.random.default_rng(seed + j)
        cols, e = {"time_s": sig["time_s"], "road_m": sig["road_m"]}, {}
        for c in ROAD_CHANNELS:
            a = sig[c]
            n = rng.normal(0.0, noise * comfort.rms(a), len(a)) if noise > 0 else np.zeros(len(a))
            cols[c], e[c] = sensor(a + n, fs, rec.lowpass), sensor(n, fs, rec.lowpass)
        noises.append((e, cols))
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        tables = {"run": _relative_run(tab, rec.path, folder), "road": road_tab,
                  **{k: tab[k] for k in ("mesh", "solver", "vehicle") if k in tab},
                  "measurement": {**meas, "noise": float(noise), "seed": int(seed + j)}}
        if "diagnose" in tab and repeats == 1:
            tables["diagnose"] = tab["diagnose"]
        (folder / "experiment.toml").write_text(f"# synthetic road measurement from {rec.path}\n" + _toml(tables))
        write_csv(folder / "data.csv", {k: cols[k] for k in ROAD_COLUMNS},
                  header_comment=f"synthetic road measurement: {effects or 'baseline'}, noise {noise}, low-pass "
                                 f"{rec.lowpass} Hz, seed {seed + j}, from {lead:g} s after the drive's start")
    if repeats > 1:
        tables = {"experiment": {"records": names}}
        if "diagnose" in tab:
            tables["diagnose"] = tab["diagnose"]
        (out / "experiment.toml").write_text(f"# synthetic road experiment from {rec.path}\n" + _toml(tables))
    exp = load_experiment(out)          # the diagnosis' windows and metric: the noise in the gap's units
    ss, n = 0.0, 0
    for r, (e, cols) in zip(exp.records, noises):
        cal = road_windows(r, exp.holdout_s)[0]
        ss += sum(float(np.sum((RoadProblem.filtered(c, e[c], cal, fs)
                                / comfort.rms(RoadProblem.filtered(c, cols[c], cal, fs))) ** 2)) for c in ROAD_CHANNELS)
        n += len(cal) * len(ROAD_CHANNELS)
    return dict(noise_nrmse=math.sqrt(ss / n), records=names, lead_s=lead)
