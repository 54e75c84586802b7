"""Tornado figure of a sensitivity folder (``taichi-leaf sensitivity``), from sensitivity.csv only.

fig_tornado.png: per road class (columns) the A(8) and T differences rusty vs graphite (rows): for every
factor a bar per level from 0 to its effect (the level's difference minus the baseline's, percentage
points), labelled with the level, with several road seeds its 95 % interval as an error bar; factors sorted
by their largest effect; the baseline's difference and the paper's in the panel title.
"""

import csv
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .plots import _save

METRICS = ("A(8)", "T")


def _label(r):
    """A level as the bar's label: a number with its unit, or a T definition's name."""
    try:
        return f"{float(r['level']):g} {r['unit'].strip('-')}".strip()
    except ValueError:
        return r["level"]


def tornado_figure(folder, out=None):
    """fig_tornado.png from sensitivity.csv; returns its path."""
    folder = Path(folder)
    with open(folder / "sensitivity.csv") as fh:
        rows = list(csv.DictReader(fh))
    classes = list(dict.fromkeys(r["road_class"] for r in rows))
    fig = Figure(figsize=(max(4.2 * len(classes) + 1, 7.0), 3.4 * len(METRICS)), layout="constrained")
    axes = np.array(fig.subplots(len(METRICS), len(classes), squeeze=False))
    for i, metric in enumerate(METRICS):
        for j, c in enumerate(classes):
            ax = axes[i, j]
            sel = [r for r in rows if r["road_class"] == c and r["metric"] == metric]
            names = list(dict.fromkeys(r["factor"] for r in sel))
            names.sort(key=lambda n: max(abs(float(r["effect_points"])) for r in sel if r["factor"] == n))
            for y, name in enumerate(names):
                levels = [r for r in sel if r["factor"] == name]
                for k, r in enumerate(levels):
                    e, off = float(r["effect_points"]), (k - (len(levels) - 1) / 2) * 0.8 / max(len(levels), 1)
                    lo, hi = (float(r.get(c) or "nan") for c in ("effect_ci95_low", "effect_ci95_high"))
                    err = [[e - lo], [hi - e]] if np.isfinite(lo) else None
                    ax.barh(y + off, e, 0.8 / max(len(levels), 1), color=f"C{k}", alpha=0.7, xerr=err,
                            error_kw=dict(lw=0.8, capsize=2))
                    at = e if err is None else (hi if e >= 0 else lo)      # the label beyond the error bar
                    ax.annotate(_label(r), (at, y + off), fontsize="x-small", va="center",
                                ha="left" if e >= 0 else "right", xytext=(3 if e >= 0 else -3, 0),
                                textcoords="offset points")
            ax.axvline(0, color="k", lw=0.8)
            ax.set_yticks(range(len(names)), names, fontsize="small")
            ax.margins(x=0.25)
            if sel:
                paper = sel[0]["paper_percent"]
                ax.set_title(f"class {c}, {metric}: baseline {float(sel[0]['baseline_percent']):+.1f} %"
                             + (f", paper {float(paper):+.1f} %" if paper else ""), fontsize="small")
            ax.grid(axis="x", alpha=0.3)
            ax.set_xlabel("effect on the difference [pp]")
    fig.suptitle("rusty_dry vs graphite_grease: effect of one factor at a time")
    return _save(fig, out or folder / "fig_tornado.png")
