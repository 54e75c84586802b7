"""What carries the friction effect (issue 12, item 3): a one-at-a-time sensitivity of the paired comfort
difference rusty_dry vs graphite_grease to the modelling choices that could suppress or exaggerate lock-up.

The measured quantity is the study's paired relative difference 100 (x_rusty / x_graphite - 1) % of A(8), T
and the RMS of axle, body and seat acceleration, both surfaces on the same road (study_stats.paired). A factor
moves one modelling choice from the baseline to a level, everything else as the baseline; its effect is the
level's difference minus the baseline's, in percentage points (pp). With several road seeds every level and
the baseline run on the same roads, the effect is taken per road and its mean gets a 95 % Student-t interval
(common random numbers twice over: the road cancels in each difference and again in the effect).

Factors (FACTORS; baseline = what the study runs):

* gamma: the friction decay of eq. (2) (s/m, both surfaces; the paper gives none, contact.DEFAULT_GAMMA);
* penalty_scale: the contact penalty (stages.preload; the stick stiffness is the normal penalty here);
* damping_percent: contact damping, % of critical (stages.preload);
* clearance: leaf nip, Spring.clearance (m): the lower leaves' tips lowered, less tip preload after the clamp
  closes;
* element_length: the mesh's element length along the leaves (m; study.ROAD_MESH's otherwise);
* mesh: the spring's discretisation by name (MESHES): the study mesh, the spring file's own [mesh], or the
  study mesh with three elements across the width (four contact nodes in each row across a leaf tip, not two);
* T_definition: how T is measured, post-processing of the baseline's signals only (no runs): T_DEFINITIONS.

Every level that is a modelling variant is a pair of setups (preload and static load per surface) and their
roads in one sweep (study.road_sweep, the same code path as the study: the baseline's setups and cases are
the study's); a level equal to the baseline is the baseline (its effect is 0 exactly).
"""

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

PAIR = ("rusty_dry", "graphite_grease")
BASE = "base"
SEP = "__"          # case prefix <variant>__<surface>
# Hz: below the spring's own modes (60-150 Hz on the axle, README "Vehicle"), above the body and axle modes
LOWPASS_HZ = 20.0


@dataclass(frozen=True)
class Factor:
    """One modelling choice: its option, unit, baseline, default levels and valid range (``lo`` < or <= x <=
    ``hi``, ``open_lo``: x > lo); ``names``: the levels are these names, not numbers; ``post``: a
    post-processing of the baseline's signals (no runs)."""

    name: str
    option: str
    unit: str
    baseline: object
    levels: tuple
    doc: str
    lo: float = 0.0
    hi: float = math.inf
    open_lo: bool = False
    names: tuple = ()
    post: bool = False


def _t_eq4(sig):
    """T = RMS_b / RMS_a of the unweighted accelerations: paper eq. (4) (the baseline)."""
    from .comfort import transmissibility
    return transmissibility(sig["acc_body"], sig["acc_axle"])


def _t_seat(sig):
    """T measured at the seat: RMS_seat / RMS_axle (eq. (4) with the seat for the body)."""
    from .comfort import transmissibility
    return transmissibility(sig["acc_seat"], sig["acc_axle"])


def _lowpass(a, fs, f_hz=LOWPASS_HZ):
    """4th-order Butterworth low-pass, forward and backward (zero phase): a sensor band that leaves the
    spring's own 60-150 Hz modes out of the axle signal (scipy.signal)."""
    from scipy.signal import butter, sosfiltfilt
    return sosfiltfilt(butter(4, f_hz, fs=fs, output="sos"), a)


def _t_lowpass(sig):
    """eq. (4) on both signals low-passed at 20 Hz (``_lowpass``)."""
    from .comfort import rms
    fs = 1.0 / float(np.median(np.diff(sig["time_s"])))
    return rms(_lowpass(sig["acc_body"], fs)) / rms(_lowpass(sig["acc_axle"], fs))


def _t_weighted(sig):
    """eq. (4) on Wk-weighted accelerations of body and axle (ISO 2631-1 Annex A weighting on both)."""
    from .comfort import weighted_rms
    fs = 1.0 / float(np.median(np.diff(sig["time_s"])))
    return weighted_rms(sig["acc_body"], fs, "k") / weighted_rms(sig["acc_axle"], fs, "k")


T_DEFINITIONS = {"body_axle": _t_eq4, "seat_axle": _t_seat, "lowpass_20hz": _t_lowpass, "wk_weighted": _t_weighted}

MESHES = ("study", "file", "width3")


def mesh_of(name, spring, mesh):
    """The study._loaded mesh (ROAD_MESH keys) of a ``mesh`` level: study (``mesh``), file (the spring file's
    own [mesh] divisions, ``spring`` not remeshed) or width3 (``mesh`` with three elements across the width)."""
    if name == "study":
        return dict(mesh)
    if name == "file":
        return dict(element_length=spring.element_length, through_thickness=spring.n_thickness,
                    across_width=spring.n_width)
    return dict(mesh, across_width=3)


# stages.preload's contact defaults (tests/test_sensitivity.py checks them against its signature)
DAMPING_PERCENT, PENALTY_SCALE = 10.0, 0.1


def factors(base_element_length=0.06):
    """{name: Factor} in the order the sweep runs them (the meshes last: the costliest)."""
    from ..fe.contact import DEFAULT_GAMMA

    return {f.name: f for f in (
        Factor("gamma", "--gamma", "s/m", DEFAULT_GAMMA, (0.0, 100.0), "friction decay of eq. (2), both surfaces"),
        Factor("penalty_scale", "--penalty-scale", "-", PENALTY_SCALE, (0.025, 0.4),
               "contact penalty scale (normal and stick stiffness)", open_lo=True),
        Factor("damping_percent", "--damping-percent", "%", DAMPING_PERCENT, (0.0, 20.0),
               "contact damping, % of critical", hi=100.0),
        Factor("clearance", "--clearance", "m", 0.0, (5e-4,), "leaf nip: lower leaves' tips lowered (Spring.clearance)"),
        Factor("element_length", "--element-length", "m", base_element_length, (0.045,),
               "element length along the leaves", open_lo=True),
        Factor("mesh", "--meshes", "", "study", ("file",), "the spring's discretisation", names=MESHES),
        Factor("T_definition", "--t-definitions", "", "body_axle", ("seat_axle", "lowpass_20hz", "wk_weighted"),
               "T measured otherwise (post-processing of the baseline's signals)", names=tuple(T_DEFINITIONS),
               post=True),
    )}


def check_level(f, text, spring=None):
    """A level of factor ``f`` from its text: a number in the valid range (or a T definition's name); a clearance
    the spring cannot take is refused. Errors name the option."""
    if f.names:
        if text not in f.names:
            what = "T definition" if f.post else "level"
            raise ValueError(f"{f.option} {text!r}: unknown {what}; known: {', '.join(f.names)}")
        return text
    try:
        x = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{f.option} {text!r}: not a number ({f.unit})") from None
    if not (math.isfinite(x) and (x > f.lo if f.open_lo else x >= f.lo) and x <= f.hi):
        rng = f"{'>' if f.open_lo else '>='} {f.lo:g}" + ("" if math.isinf(f.hi) else f" and <= {f.hi:g}")
        raise ValueError(f"{f.option} {text}: {f.doc} must be {rng} {f.unit}".rstrip())
    if f.name == "clearance" and spring is not None:
        try:
            replace(spring, clearance=x)
        except ValueError as e:
            raise ValueError(f"{f.option} {text}: {e}") from None
    return x


def plan(levels, spring, mesh):
    """{factor: (levels checked)} of the user's ``levels`` ({factor name: [text, ...]}, in FACTORS order); an
    unknown factor or a bad level raises ValueError naming the option, before anything runs."""
    known = factors(mesh["element_length"])
    unknown = [k for k in levels if k not in known]
    if unknown:
        raise ValueError(f"--factors: unknown factor(s) {', '.join(unknown)}; known: {', '.join(known)}")
    out = {}
    for name, f in known.items():
        if name in levels:
            texts = levels[name]
            if not texts:
                raise ValueError(f"{f.option}: no level given")
            out[name] = tuple(check_level(f, t, spring) for t in texts)
    return out


def variant_of(factor, value):
    """The setup change {factor: value} of one level: {} where the level is the baseline's (it then shares the
    baseline's runs) and for a post-processing factor."""
    if factor.post or value == factor.baseline:
        return {}
    return {factor.name: value}


def variant_key(change):
    return BASE if not change else "_".join(f"{k}_{v}" if isinstance(v, str) else f"{k}_{v:g}"
                                            for k, v in change.items())


def sweep_of(spring_path, levels, classes, seeds, duration, mesh, fade, skip, scaling, arch="cpu"):
    """(the Sweep, {(factor, level): variant key}): every distinct variant x PAIR surface one setup and its
    class roads on every road of ``seeds`` (study.road_sweep, case keys <variant>__<surface>_<class>, with
    several seeds <variant>__<surface>_<class>_s<seed>)."""
    from ..fe.contact import friction_preset
    from .study import road_sweep

    known = factors(mesh["element_length"])
    keys, changes = {}, {BASE: {}}
    for name, values in levels.items():
        for v in values:
            c = variant_of(known[name], v)
            k = variant_key(c)
            keys[name, v] = k
            changes.setdefault(k, c)
    frictions, tags, setup = {}, {}, {}
    for k, c in changes.items():
        for s in PAIR:
            f = friction_preset(s)
            prefix = f"{k}{SEP}{s}"
            frictions[prefix] = f if "gamma" not in c else replace(f, gamma=c["gamma"])
            tags[prefix] = dict(surface_condition=s, variant=k)
            setup[prefix] = _setup_change(c, mesh, spring_path)
    sw = road_sweep("sensitivity", spring_path, frictions, classes, tuple(seeds), duration, mesh, fade, skip, scaling,
                    arch, tags, setup)
    return sw, keys


def _setup_change(change, mesh, spring_path):
    """study._loaded keys of a variant: contact (penalty_scale, damping_percent), clearance, mesh."""
    from ..leafspring.spring import load_spring

    out, contact = {}, {}
    for k, v in change.items():
        if k in ("penalty_scale", "damping_percent"):
            contact[k] = v
        elif k == "clearance":
            out["clearance"] = v
        elif k == "element_length":
            out["mesh"] = dict(mesh, element_length=v)
        elif k == "mesh":
            out["mesh"] = mesh_of(v, load_spring(spring_path), mesh)
    if contact:
        out["contact"] = contact
    return out


def differences(rows, variant):
    """{(class, metric label): {seed: relative difference %}} of PAIR on the variant's rows (study_stats.paired)."""
    from .study_stats import paired

    sel = [r for r in rows if r["variant"] == variant]
    return {(p["road_class"], p["metric"]): dict(zip(map(int, p["seeds"].split()), p["per_seed_percent"]))
            for p in paired(sel, {}, pairs=(PAIR,))}


def t_differences(rows, out, skip, definition):
    """{class: {seed: relative T difference %}} of PAIR with T measured by ``definition`` (T_DEFINITIONS) from
    the baseline's signals.csv after ``skip`` s (the cases' own comfort window)."""
    from .comfort import read_signals_csv
    from .study_stats import _seed

    t = {}
    for r in rows:
        if r["variant"] == BASE:
            sig = read_signals_csv(Path(out) / "cases" / r["case"] / "signals.csv")
            keep = sig["time_s"] >= skip
            t[r["surface_condition"], r["road_class"], _seed(r)] = T_DEFINITIONS[definition](
                {k: v[keep] for k, v in sig.items()})
    a, b = PAIR
    out_d = {}
    for (s, c, seed), v in t.items():
        if s == a and (b, c, seed) in t:
            out_d.setdefault(c, {})[seed] = 100 * (v / t[b, c, seed] - 1)
    return out_d


COLUMNS = ("factor", "option", "level", "baseline_level", "unit", "variant", "road_class", "metric", "n_seeds",
           "seeds", "difference_percent", "difference_ci95_half", "baseline_percent", "baseline_ci95_half",
           "effect_points", "effect_ci95_low", "effect_ci95_high", "effect_significant", "paper_percent")


def _stats(level, base):
    """Mean and 95 % half-width of the level's difference, of the baseline's, and the effect's mean, interval and
    significance, over the seeds both ran (per seed: level - baseline on the same road; no interval with one)."""
    from .study_stats import mean_interval

    seeds = sorted(set(level) & set(base))
    d, hd, n = mean_interval([level[s] for s in seeds])
    b, hb, _ = mean_interval([base[s] for s in seeds])
    e, he, _ = mean_interval([level[s] - base[s] for s in seeds])
    return dict(n_seeds=n, seeds=" ".join(map(str, seeds)), difference_percent=d, difference_ci95_half=hd,
                baseline_percent=b, baseline_ci95_half=hb, effect_points=e, effect_ci95_low=e - he,
                effect_ci95_high=e + he, effect_significant=None if n < 2 else bool(e - he > 0 or e + he < 0))


def table(rows, levels, keys, out, skip, mesh):
    """Rows of sensitivity.csv: per factor, level, class and metric the PAIR difference, the baseline's and the
    effect (pp), each a mean over the seeds with its 95 % interval (``_stats``), and the paper's difference
    (A(8), T)."""
    from .study import paper_table5
    from .study_stats import PAIRED_METRICS, _paper_relative

    paper, known = paper_table5(), factors(mesh["element_length"])
    base = differences(rows, BASE)
    classes = list(dict.fromkeys(c for c, _ in base))
    by_variant = {k: differences(rows, k) for k in set(keys.values())}
    out_rows = []
    for name, values in levels.items():
        f = known[name]
        for v in values:
            if f.post:
                d = ({c: base[c, "T"] for c in classes} if v == f.baseline else t_differences(rows, out, skip, v))
                got = {(c, "T"): d[c] for c in classes}
            else:
                got = by_variant[keys[name, v]]
            for c in classes:
                for key, (label, index) in PAIRED_METRICS.items():
                    if (c, label) not in got:
                        continue
                    out_rows.append(dict(factor=name, option=f.option, level=v, baseline_level=f.baseline, unit=f.unit,
                                         variant=keys.get((name, v), BASE), road_class=c, metric=label,
                                         **_stats(got[c, label], base[c, label]),
                                         paper_percent=_paper_relative(paper, *PAIR, c, index)))
    return out_rows


def required_axle_change(body_percent, paper_t_percent):
    """The RMS axle change (%) that turns a body RMS change ``body_percent`` into the paper's T change: from
    T = RMS_b / RMS_a (eq. (4)), 1 + dT = (1 + db) / (1 + da)."""
    return 100 * ((1 + body_percent / 100) / (1 + paper_t_percent / 100) - 1)


def write(out_rows, out, note):
    """sensitivity.csv and sensitivity.md (A(8) and T per level, effects in pp; the axle change the paper's T
    change would need, from the baseline's body RMS change)."""
    from .study_stats import write_csv

    def text(v):
        return v if isinstance(v, str) else f"{v:g}"

    out = Path(out)
    write_csv(out / "sensitivity.csv", COLUMNS, [dict(r, level=text(r["level"]), baseline_level=text(r["baseline_level"]))
                                                  for r in out_rows])
    cell = {(r["factor"], text(r["level"]), r["road_class"], r["metric"]): r for r in out_rows}
    lines = [note, "", "| factor | level (baseline) | class | A(8) % | effect pp | T % | effect pp | RMS axle % | "
             "RMS body % | RMS seat % |", "|---|---|---|---|---|---|---|---|---|---|"]
    seen = list(dict.fromkeys((r["factor"], text(r["level"]), text(r["baseline_level"]), r["unit"], r["road_class"])
                              for r in out_rows))

    def fmt(f, lv, c, m, key="difference_percent"):
        """The mean, with several seeds +- its 95 % half-width (an effect's interval excluding 0 marked *)."""
        r = cell.get((f, lv, c, m))
        if r is None:
            return ""
        if key == "effect_points":
            half = 0.5 * (r["effect_ci95_high"] - r["effect_ci95_low"])
            star = "*" if r["effect_significant"] else ""
        else:
            half, star = r["difference_ci95_half"], ""
        return f"{r[key]:+.1f}" + (f" ± {half:.1f}{star}" if math.isfinite(half) else "")

    for f, lv, bl, unit, c in seen:
        lines.append(f"| {f} | {lv} ({bl}) {unit} | {c} | {fmt(f, lv, c, 'A(8)')} | {fmt(f, lv, c, 'A(8)', 'effect_points')} "
                     f"| {fmt(f, lv, c, 'T')} | {fmt(f, lv, c, 'T', 'effect_points')} | {fmt(f, lv, c, 'RMS axle')} | "
                     f"{fmt(f, lv, c, 'RMS body')} | {fmt(f, lv, c, 'RMS seat')} |")
    base = {(r["road_class"], r["metric"]): r for r in out_rows}
    classes = list(dict.fromkeys(c for c, _ in base))

    def at(c, m):
        """The baseline's difference, with several seeds +- its 95 % half-width."""
        r = base.get((c, m))
        if r is None:
            return f"{math.nan:+.1f}"
        h = r["baseline_ci95_half"]
        return f"{r['baseline_percent']:+.1f}" + (f" ± {h:.1f}" if math.isfinite(h) else "")

    lines += ["", f"Baseline {PAIR[0]} vs {PAIR[1]} on the same road, and the RMS axle change the paper's T change would "
              "need with our body RMS change (T = RMS_b / RMS_a):", "",
              "| class | A(8) % | paper | T % | paper | RMS axle % | RMS body % | axle change for the paper's T % |",
              "|---|---|---|---|---|---|---|---|"]
    for c in classes:
        paper = {r["metric"]: r["paper_percent"] for r in out_rows if r["road_class"] == c}
        need = (required_axle_change(base[c, "RMS body"]["baseline_percent"], paper["T"])
                if (c, "RMS body") in base and math.isfinite(paper.get("T", math.nan)) else math.nan)
        lines.append(f"| {c} | {at(c, 'A(8)')} | {paper['A(8)']:+.1f} | {at(c, 'T')} | {paper['T']:+.1f} | "
                     f"{at(c, 'RMS axle')} | {at(c, 'RMS body')} | {need:+.1f} |")
    (out / "sensitivity.md").write_text("\n".join(lines) + "\n")


def sensitivity(spring_path, out, levels, classes=("A", "C"), seed=1, duration=2.0, mesh=None, fade=0.5, skip=None,
                mass_scaling_dt=None, fibre_scaling_dt="auto", arch="cpu", jobs=None, scheduler=None, resume=False,
                progress=True, dask_client=None, seeds=1):
    """The sweep of the module docstring on the spring file: ``levels`` {factor: [level text, ...]} (checked
    before anything starts), every case on the roads of seeds ``seed`` .. ``seed + seeds - 1``. Writes the
    sweep's files (cases/<variant>__<surface>_<class>[_s<seed>]/, results/, sweep.csv), sensitivity.csv / .md
    and sensitivity.json. Returns the sensitivity rows."""
    import os
    import time

    from ..files import write_json
    from ..leafspring.spring import load_spring
    from . import sweep
    from .study import ROAD_MESH, check_roads, remesh

    mesh = ROAD_MESH if mesh is None else mesh
    scaling = (mass_scaling_dt, None if mass_scaling_dt else fibre_scaling_dt)
    if not (isinstance(seeds, int) and seeds >= 1):
        raise ValueError(f"--seeds {seeds!r}: must be an integer >= 1")
    road_seeds = tuple(range(seed, seed + seeds))
    checked = plan(levels, remesh(load_spring(spring_path), mesh), mesh)
    planned = sweep_of(spring_path, checked, classes, road_seeds, duration, mesh, fade, None, scaling, arch)[0]
    n = len(planned.cases)
    skip_s = check_roads(spring_path, out, duration, fade, skip, classes, n,
                         min(n, 1 if scheduler else jobs or os.cpu_count()), mesh, scaling, seed, len(planned.setups))
    sw, keys = sweep_of(spring_path, checked, classes, road_seeds, duration, mesh, fade, skip_s, scaling, arch)
    t0 = time.perf_counter()
    rows = sweep.run(sw, out, scheduler, jobs, resume, progress, dask_client=dask_client)
    out_rows = table(rows, checked, keys, out, skip_s, mesh)
    roads = (f"road seed {seed}" if seeds == 1 else
             f"road seeds {seed}..{road_seeds[-1]}, every level and the baseline on the same roads")
    write(out_rows, out, f"One-at-a-time sensitivity of the paired difference {PAIR[0]} vs {PAIR[1]} (100 (x_a / x_b "
          f"- 1) %, both on the same road; {roads}; {duration} s at 20 m/s, metrics after {skip_s} s); effect = the "
          f"level's difference minus the baseline's, in percentage points, "
          + ("taken per road: mean ± the half-width of its 95 % Student-t interval over the roads, * where it "
             "excludes 0." if seeds > 1 else "one road: no interval."))
    write_json(Path(out) / "sensitivity.json", dict(spring=str(spring_path), levels={k: list(v) for k, v in checked.items()},
                                                    classes=list(classes), seed=seed, seeds=list(road_seeds),
                                                    duration_s=duration, skip_s=skip_s, mesh=mesh,
                                                    wall_s=time.perf_counter() - t0, rows=out_rows))
    return out_rows
