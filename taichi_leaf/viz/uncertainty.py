"""Figure of a friction-uncertainty folder (``taichi-leaf uncertainty``), from its CSV files only.

fig_uncertainty.png: per road class (columns) A(8) and T (rows): for every surface the 95 % band of the
polynomial chaos (bar from 2.5 to 97.5 %, its mean a marker), the FE runs at the design points (dots) and
the paper's Table 5 value (diamond).
"""

import csv
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .plots import _save

LABELS = {"A8_m_s2": "A(8) [m/s²]", "T_percent": "transmissibility T [%]"}


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _float(text):
    return float(text) if text not in (None, "") else np.nan


def uncertainty_figure(folder, out=None):
    """fig_uncertainty.png from uncertainty.csv and sweep.csv; returns its path."""
    folder = Path(folder)
    bands, runs = _rows(folder / "uncertainty.csv"), _rows(folder / "sweep.csv")
    metrics = list(dict.fromkeys(r["metric"] for r in bands))
    classes = list(dict.fromkeys(r["road_class"] for r in bands))
    surfaces = list(dict.fromkeys(r["surface_condition"] for r in bands))
    fig = Figure(figsize=(3.2 * len(classes) + 1, 3.2 * len(metrics)), layout="constrained")
    axes = np.array(fig.subplots(len(metrics), len(classes), squeeze=False))
    for i, metric in enumerate(metrics):
        for j, c in enumerate(classes):
            ax = axes[i, j]
            for k, s in enumerate(surfaces):
                b = next(r for r in bands if r["metric"] == metric and r["road_class"] == c
                         and r["surface_condition"] == s)
                lo, hi, mean = (_float(b[key]) for key in ("band_low", "band_high", "mean"))
                ax.bar(k, hi - lo, 0.5, bottom=lo, color=f"C{k}", alpha=0.35,
                       label="95 % band (chaos)" if k == 0 else None)
                ax.plot([k - 0.25, k + 0.25], [mean, mean], color=f"C{k}", lw=2)
                y = [_float(r[metric]) for r in runs if r["surface_condition"] == s and r["road_class"] == c]
                ax.plot(np.full(len(y), k + 0.3), y, ".", color="k", ms=4, label="FE runs" if k == 0 else None)
                ax.plot(k, _float(b["paper"]), "D", mfc="none", color="k", label="paper" if k == 0 else None)
            ax.set_xticks(range(len(surfaces)), [s.replace("_", "\n") for s in surfaces], fontsize="small")
            ax.use_sticky_edges = False          # the bands' bottoms would clip the axis there
            ax.margins(y=0.08)
            ax.set_title(f"class {c}")
            ax.grid(axis="y", alpha=0.3)
        axes[i, 0].set_ylabel(LABELS.get(metric, metric))
    axes[0, 0].legend(fontsize="x-small")
    n = max(int(r["samples"]) for r in bands)
    fig.suptitle(f"friction uncertainty (Table 2 sigmas) to comfort: {n} points per surface, one road")
    return _save(fig, out or folder / "fig_uncertainty.png")
