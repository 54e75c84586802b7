"""Fatigue life of the leaves from the surface-stress histories of a road run (``stress.csv``).

Rainflow counting (ASTM E1049-85 (2011) section 5.4.4, the ``rainflow`` package), a mean-stress
correction to the fully reversed amplitude of the same life (Smith-Watson-Topper or Goodman), the
spring's Basquin S-N curve (``spring.SNCurve``, the [fatigue] table of the spring file) and the
Palmgren-Miner sum. Damage per hour of driving and life in km follow from the record's duration and
the road speed. The signed bending stress along the leaf (``sigma_xx`` of the face) is counted: a
leaf's surface is in uniaxial bending, and the sign carries the mean stress of preload and static load.
No taichi here: it reads the files of any road run.
"""

import json
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import rainflow

from ..files import read_text
from ..io import read_csv
from ..leafspring.spring import SNCurve, SpringError

FACES = ("top", "bottom")
_COLUMN = re.compile(r"e(\d+)_(top|bottom)_sxx_MPa$")


def rainflow_cycles(history):
    """(range, mean, count) arrays of the rainflow cycles of ``history`` (ASTM E1049-85 5.4.4; the residue
    counts as half cycles, count 0.5)."""
    c = np.array([(r, m, n) for r, m, n, _, _ in rainflow.extract_cycles(np.asarray(history, float))], float)
    c = c.reshape(-1, 3)
    return c[:, 0], c[:, 1], c[:, 2]


def equivalent_amplitude(ranges, means, curve):
    """Fully reversed amplitude (same units) of the same life as cycles of these ranges and means.

    'swt': sqrt(sigma_max sigma_a) (Smith, Watson & Topper 1970), 0 (no damage) where sigma_max <= 0.
    'goodman': sigma_a / (1 - sigma_m / R_m) for sigma_m >= 0, inf from sigma_m >= R_m (static failure);
    sigma_a for compressive means (no credit taken, as the FKM guideline).
    """
    amp, mean = 0.5 * np.asarray(ranges, float), np.asarray(means, float)
    if curve.mean_stress == "swt":
        smax = mean + amp
        return np.sqrt(np.where(smax > 0, smax * amp, 0.0))
    ratio = np.maximum(mean, 0.0) / curve.ultimate_strength
    return np.where(ratio < 1, amp / np.where(ratio < 1, 1 - ratio, 1.0), np.inf)


def miner_damage(history, curve):
    """Palmgren-Miner damage sum of the rainflow cycles of ``history`` (Pa) on ``curve``: sum n / N."""
    ranges, means, counts = rainflow_cycles(history)
    amp = equivalent_amplitude(ranges, means, curve)
    hit = amp > 0
    return float(np.sum(counts[hit] / curve.cycles(amp[hit]))), float(counts.sum())


def life(time_s, history, curve, speed_m_s, exposure_h=8.0):
    """Damage of a stress record (Pa) sampled at ``time_s``, per hour of driving and over ``exposure_h``
    hours, and the life in hours and km at ``speed_m_s`` (the record repeated)."""
    hours = (time_s[-1] - time_s[0]) / 3600.0
    if not hours > 0:
        raise ValueError(f"the stress record must span a positive time, got {time_s[0]}..{time_s[-1]} s")
    damage, cycles = miner_damage(history, curve)
    per_hour = damage / hours
    life_h = 1.0 / per_hour if per_hour > 0 else np.inf
    return dict(cycles=cycles, damage=damage, damage_per_hour=per_hour, damage_exposure=per_hour * exposure_h,
                exposure_h=exposure_h, life_h=life_h, life_km=life_h * speed_m_s * 3.6)


def curve_from_dict(values, where):
    """An SNCurve from a dict (report.json's or a [fatigue] table); bad values name ``where`` and the key."""
    try:
        return SNCurve(**values)
    except TypeError as e:
        raise ValueError(f"{where}: S-N curve: {e}") from None
    except SpringError as e:
        raise ValueError(f"{where}: {e}") from None


def run_fatigue(run_dir, curve=None, elements=None, exposure_h=8.0):
    """Fatigue of a road run folder: every recorded hot spot (or ``elements``) and face, from its
    stress.csv after the run's t_skip (the comfort metrics' start), on ``curve`` (default: the run's
    S-N curve in report.json). Returns a dict with 'spots' (sorted by damage, worst first), 'worst',
    the curve and the inputs. Errors name the file, key or element."""
    run_dir = Path(run_dir)
    report_path, csv_path = run_dir / "report.json", run_dir / "stress.csv"
    if not report_path.is_file():
        raise ValueError(f"{run_dir}: no report.json: not a road run folder")
    try:
        report = json.loads(read_text(report_path, "run report"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{report_path}: invalid JSON: {e}") from None
    if "road" not in report:
        raise ValueError(f"{report_path}: not a road run (no 'road' entry): fatigue needs a road run's stress.csv")
    if not csv_path.is_file():
        raise ValueError(f"{run_dir}: no stress.csv: this road run recorded no stress histories "
                         f"(runs before surface-stress support); run it again")
    if curve is None:
        if "sn_curve" not in report:
            raise ValueError(f"{report_path}: no S-N curve ('sn_curve'): give one with --spring SPRING.toml")
        curve = curve_from_dict(report["sn_curve"], f"{report_path} 'sn_curve'")
    if not (isinstance(exposure_h, (int, float)) and exposure_h > 0):
        raise ValueError(f"exposure_h={exposure_h!r}: must be > 0 h")
    data = read_csv(csv_path)
    recorded = sorted({int(m.group(1)) for m in map(_COLUMN.match, data) if m})
    if "time_s" not in data or not recorded:
        raise ValueError(f"{csv_path}: needs time_s and e<element>_<top|bottom>_sxx_MPa columns")
    for e in elements or ():
        if e not in recorded:
            raise ValueError(f"{csv_path}: element {e} has no stress history; recorded hot spots: "
                             f"{', '.join(map(str, recorded))} (name more with hot_spots in the road run)")
    keep = data["time_s"] >= report.get("t_skip_s", 0.0)
    t = data["time_s"][keep]
    where = {s["element"]: s for s in report.get("stress", {}).get("hot_spots", [])}
    spots = []
    for e in elements or recorded:
        for face in FACES:
            r = life(t, 1e6 * data[f"e{e}_{face}_sxx_MPa"][keep], curve, report["road"]["speed_m_s"], exposure_h)
            info = {k: where[e][k] for k in ("leaf", "x_m", "reason") if k in where.get(e, {})}
            spots.append(dict(element=e, face=face, **info, **r))
    spots.sort(key=lambda s: -s["damage"])
    return dict(run_dir=str(run_dir), sn_curve=asdict(curve), t_from_s=float(t[0]), t_to_s=float(t[-1]),
                speed_m_s=report["road"]["speed_m_s"], road=report["road"], friction=report.get("friction"),
                spots=spots, worst=spots[0])


TABLE_COLUMNS = ("surface_condition", "road_class", "element", "leaf", "face", "x_m", "cycles", "damage_per_hour",
                 "life_h", "life_km")


def study_fatigue(study_dir, curve=None, exposure_h=8.0):
    """The fatigue table beside Table 5: the worst hot spot of every case of a study (cases/<friction>_<class>/,
    each a road run folder). Writes fatigue_table.csv and fatigue_table.md into ``study_dir``; returns the rows."""
    import csv

    study_dir = Path(study_dir)
    cases = sorted(p for p in (study_dir / "cases").glob("*") if (p / "report.json").is_file())
    if not cases:
        raise ValueError(f"{study_dir}: no cases/<friction>_<class>/report.json: not a study folder")
    rows = []
    for case in cases:
        r = run_fatigue(case, curve, exposure_h=exposure_h)
        w = r["worst"]
        rows.append(dict(surface_condition=r["friction"], road_class=r["road"]["road_class"],
                         **{k: w.get(k) for k in TABLE_COLUMNS[2:]}))
    with open(study_dir / "fatigue_table.csv", "w", newline="") as fh:
        out = csv.DictWriter(fh, TABLE_COLUMNS)
        out.writeheader()
        out.writerows(rows)
    lines = ["| surface | class | element | leaf | face | x m | cycles | damage / h | life h | life km |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['surface_condition']} | {r['road_class']} | {r['element']} | {r['leaf']} | {r['face']} | "
              f"{r['x_m']:.3f} | {r['cycles']:.0f} | {r['damage_per_hour']:.3g} | {r['life_h']:.3g} | "
              f"{r['life_km']:.3g} |"
              for r in rows]
    (study_dir / "fatigue_table.md").write_text("\n".join(lines) + "\n")
    return rows
