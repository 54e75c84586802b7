"""Statistics of a Table 5 study over road seeds (pure numpy / scipy; no Taichi).

Every friction of a study runs on the same road realisations (seeds, common random numbers), so the
friction difference of a pair is measured on the same road: per seed the relative difference
100 (x_a / x_b - 1) %, then its mean over the seeds and the 95 % Student-t interval
mean +- t(0.975, n - 1) s / sqrt(n). With one seed there is no interval (reported as absent, not zero).

table5.csv / table5.md: per (surface, class) the mean over seeds of A(8), T, E and its 95 % half-width,
beside the paper's Table 5. paired.csv / paired.md: per pair (PAIRS), class and metric (PAIRED_METRICS)
the paired relative difference, its interval, the paper's (A(8) and T only), whether the interval
excludes 0 (significant) and whether the sign agrees with the paper's.
"""

import csv
import math

import numpy as np

LEVEL = 0.95
PAIRS = (("rusty_dry", "graphite_grease"), ("dry_clean", "graphite_grease"))
# metric key in a study row -> (label, index in paper_table5()'s tuple or None)
PAIRED_METRICS = {"A8_m_s2": ("A(8)", 0), "T_percent": ("T", 1), "rms_axle_m_s2": ("RMS axle", None),
                  "rms_body_m_s2": ("RMS body", None), "rms_seat_m_s2": ("RMS seat", None)}
TABLE_METRICS = ("A8_m_s2", "T_percent", "E_dB_paper_convention", "E_dB")
PAIRED_COLUMNS = ("pair", "surface_a", "surface_b", "road_class", "metric", "n_seeds", "seeds", "mean_percent",
                  "ci95_low_percent", "ci95_high_percent", "paper_percent", "significant", "sign_agrees_with_paper",
                  "verdict", "per_seed_percent")


def mean_interval(values, level=LEVEL):
    """(mean, half-width of the ``level`` Student-t interval, n); half-width NaN for n < 2."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(x.mean())
    if n < 2:
        return mean, math.nan, n
    from scipy.stats import t

    return mean, float(t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n)), n


def _seed(r):
    return int(r.get("seed", 1))


def _cells(rows):
    """{(surface, class): {seed: row}} in the order of the rows."""
    cells = {}
    for r in rows:
        cells.setdefault((r["surface_condition"], r["road_class"]), {})[_seed(r)] = r
    return cells


def table5(rows, paper):
    """Rows of table5.csv: per (surface, class) the mean over seeds and the 95 % half-width (NaN with one seed)
    of A(8), T, E, beside ``paper`` ({(surface, class): (A8, T, E)}, study.paper_table5())."""
    table = []
    for (surface, road_class), by_seed in _cells(rows).items():
        runs = [by_seed[s] for s in sorted(by_seed)]
        stats = {k: mean_interval([r[k] for r in runs]) for k in TABLE_METRICS}
        a8, T, E = paper.get((surface, road_class), (math.nan,) * 3)
        m = {k: v[0] for k, v in stats.items()}
        h = {k: v[1] for k, v in stats.items()}
        table.append(dict(surface_condition=surface, road_class=road_class, n_seeds=len(runs),
                          seeds=" ".join(str(s) for s in sorted(by_seed)), case=runs[0].get("case",
                                                                                           f"{surface}_{road_class}"),
                          A8_m_s2=m["A8_m_s2"], A8_ci95=h["A8_m_s2"], A8_paper=a8,
                          A8_diff_percent=100 * (m["A8_m_s2"] / a8 - 1),
                          T_percent=m["T_percent"], T_ci95=h["T_percent"], T_paper=T,
                          T_diff_points=m["T_percent"] - T,
                          E_dB_paper_convention=m["E_dB_paper_convention"], E_ci95=h["E_dB_paper_convention"],
                          E_paper=E, E_diff_dB=m["E_dB_paper_convention"] - E, E_dB=m["E_dB"]))
    return table


def _paper_relative(paper, a, b, road_class, index):
    if index is None or (a, road_class) not in paper or (b, road_class) not in paper:
        return math.nan
    return 100 * (paper[(a, road_class)][index] / paper[(b, road_class)][index] - 1)


def paired(rows, paper, pairs=PAIRS, metrics=PAIRED_METRICS):
    """Rows of paired.csv: for every pair (a, b) of ``pairs`` whose surfaces are both in ``rows``, every class
    and metric: per seed run on both, 100 (x_a / x_b - 1) %; its mean, 95 % t-interval (NaN with one seed),
    the paper's relative difference (NaN where it has none), significant (the interval excludes 0; None with
    one seed), sign_agrees_with_paper (None without a paper value) and a verdict."""
    cells = _cells(rows)
    classes = list(dict.fromkeys(c for _, c in cells))
    out = []
    for a, b in pairs:
        for road_class in classes:
            ra, rb = cells.get((a, road_class)), cells.get((b, road_class))
            if not ra or not rb:
                continue
            seeds = sorted(set(ra) & set(rb))
            if not seeds:
                continue
            for key, (label, index) in metrics.items():
                d = [100 * (ra[s][key] / rb[s][key] - 1) for s in seeds]
                mean, half, n = mean_interval(d)
                lo, hi = mean - half, mean + half
                sig = None if n < 2 else bool(lo > 0 or hi < 0)
                ref = _paper_relative(paper, a, b, road_class, index)
                agrees = None if not math.isfinite(ref) or ref == 0 else bool(mean * ref > 0)
                out.append(dict(pair=f"{a} vs {b}", surface_a=a, surface_b=b, road_class=road_class, metric=label,
                                n_seeds=n, seeds=" ".join(map(str, seeds)), mean_percent=mean,
                                ci95_low_percent=lo, ci95_high_percent=hi, paper_percent=ref, significant=sig,
                                sign_agrees_with_paper=agrees, verdict=verdict(sig, agrees), per_seed_percent=d))
    return out


def verdict(significant, agrees):
    """Words for a paired row: reproduced / contradicted (significant, sign as / against the paper's),
    not resolved (interval holds 0), one seed (no interval); 'no paper value' without one."""
    if significant is None:
        what = "one seed: no interval"
    elif not significant:
        return "not resolved (interval holds 0)"
    elif agrees is None:
        return "significant"
    else:
        return "reproduced (significant, paper's sign)" if agrees else "contradicted (significant, opposite sign)"
    if agrees is None:
        return what
    return f"{what}; sign {'as' if agrees else 'against'} the paper's"


def _cell(v, fmt):
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _yes(v):
    return "" if v is None else ("yes" if v else "no")


def write_csv(path, names, rows):
    """CSV with the ``names`` columns; floats %.6g, NaN / None as empty cells, booleans yes/no."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, names, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (_cell(v, ".6g") if isinstance(v, float) else _yes(v) if isinstance(v, bool) or v is None
                            else " ".join(format(x, ".6g") for x in v) if isinstance(v, list) else v)
                        for k, v in r.items()})


def _pm(mean, half, fmt):
    return format(mean, fmt) + ("" if not math.isfinite(half) else f" ± {format(half, fmt)}")


def write_tables(rows, out, paper):
    """table5.csv/.md and paired.csv/.md into the folder ``out``; returns (table5 rows, paired rows)."""
    table = table5(rows, paper)
    write_csv(out / "table5.csv", list(table[0]), table)
    n = sorted({t["n_seeds"] for t in table})
    seeds = table[0]["seeds"]
    if n == [1]:
        note = (f"One road seed ({seeds}): single values, no interval (`--seeds N`, N > 1, gives the mean and "
                f"its 95 % interval).")
    else:
        note = (f"Mean over {'/'.join(map(str, n))} road seeds ({seeds}; the same roads for every surface) ± the "
                f"half-width of the 95 % Student-t interval.")
    lines = [note, "",
             "| surface | class | A(8) m/s² | paper | diff | T % | paper | diff (points) | E dB (paper conv.) "
             "| paper |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['surface_condition']} | {t['road_class']} | {_pm(t['A8_m_s2'], t['A8_ci95'], '.3f')} "
                     f"| {t['A8_paper']:.3f} | {t['A8_diff_percent']:+.1f} % "
                     f"| {_pm(t['T_percent'], t['T_ci95'], '.1f')} | {t['T_paper']:.1f} | {t['T_diff_points']:+.1f} | "
                     f"{_pm(t['E_dB_paper_convention'], t['E_ci95'], '.1f')} | {t['E_paper']:.1f} |")
    (out / "table5.md").write_text("\n".join(lines) + "\n")
    pairs = paired(rows, paper)
    write_csv(out / "paired.csv", PAIRED_COLUMNS, pairs)
    lines = ["Paired relative difference 100 (x_a / x_b - 1) % per road seed (both surfaces on the same road), "
             "mean and 95 % Student-t interval over the seeds; paper: the same from its Table 5.", "",
             "| pair | class | metric | seeds | mean % | 95 % interval | paper % | significant | sign as paper "
             "| verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for p in pairs:
        ci = ("absent (1 seed)" if not math.isfinite(p["ci95_low_percent"]) else
              f"[{p['ci95_low_percent']:+.1f}, {p['ci95_high_percent']:+.1f}]")
        lines.append(f"| {p['pair']} | {p['road_class']} | {p['metric']} | {p['n_seeds']} | {p['mean_percent']:+.1f} | "
                     f"{ci} | {_cell(p['paper_percent'], '+.1f') or '–'} | {_yes(p['significant']) or 'n/a'} | "
                     f"{_yes(p['sign_agrees_with_paper']) or '–'} | {p['verdict']} |")
    if not pairs:
        lines.append(f"| (no pair: needs both surfaces of one of {', '.join(a + ' / ' + b for a, b in PAIRS)}) "
                     "| | | | | | | | | |")
    (out / "paired.md").write_text("\n".join(lines) + "\n")
    return table, pairs
