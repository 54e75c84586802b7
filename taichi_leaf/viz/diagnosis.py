"""Figures of a diagnosis folder (``taichi-leaf diagnose``), from its files only: comparison.csv
(record, time_s, displacement_m, force_measured_N, force_baseline_N, force_corrected_N, holdout) and
report.json.

loops.png: force-deflection, measured vs baseline vs corrected; residuals.png: force residuals of the
baseline and the corrected model against time (the records one after another), the held-out parts shaded;
ranking.png: the first step's candidates' gap after calibration (with the noise floor) and BIC score.
"""

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from taichi_leaf.io import read_csv

from .plots import _save


def figures(folder):
    """Write loops.png, residuals.png and ranking.png into ``folder``; returns their paths."""
    folder = Path(folder)
    c = read_csv(folder / "comparison.csv")
    r = json.loads((folder / "report.json").read_text())
    corrected = f"corrected: {r['effect']}" if r["effect"] != "none" else "corrected (none)"
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    d = c["displacement_m"] * 1e3
    ax.plot(d, c["force_measured_N"] * 1e-3, ".", ms=2, color="k", label="measured")
    ax.plot(d, c["force_baseline_N"] * 1e-3, lw=1, label="baseline")
    ax.plot(d, c["force_corrected_N"] * 1e-3, lw=1, label=corrected)
    ax.set_xlabel("deflection [mm]")
    ax.set_ylabel("force [kN]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"gap {r['gap_before']:.4f} -> {r['gap_after']:.4f} (held out {r['gap_holdout_after']:.4f})")
    out = [_save(fig, folder / "loops.png")]

    fig = Figure(figsize=(8, 4), layout="constrained")
    ax = fig.subplots()
    t, shift = c["time_s"].copy(), 0.0
    for i in np.unique(c["record"]):          # the records one after another
        sel = c["record"] == i
        t[sel] += shift
        shift = t[sel][-1] + (t[sel][1] - t[sel][0])
        hold = sel & (c["holdout"] > 0.5)
        if hold.any():
            ax.axvspan(t[hold][0], t[hold][-1], color="0.9", label="held out" if i == 0 else None)
    ax.plot(t, c["force_measured_N"] - c["force_baseline_N"], lw=1, label="measured - baseline")
    ax.plot(t, c["force_measured_N"] - c["force_corrected_N"], lw=1, label=f"measured - {corrected}")
    ax.set_xlabel("time [s]" + (" (records one after another)" if shift > c["time_s"].max() * 1.01 else ""))
    ax.set_ylabel("force residual [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    out.append(_save(fig, folder / "residuals.png"))

    fig = Figure(figsize=(8, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    names = ["baseline"] + [k["effect"] for k in r["candidates"]]
    gaps = [r["gap_before"]] + [k["gap_after"] for k in r["candidates"]]
    scores = [r["score_baseline"]] + [k["score"] for k in r["candidates"]]
    y = np.arange(len(names))
    ax1.barh(y, gaps, color=["0.6"] + ["C0"] * (len(names) - 1))
    if r["noise_floor"]:
        ax1.axvline(r["noise_floor"]["nrmse"], color="r", ls="--", lw=1, label=f"noise floor ({r['noise_floor']['method']})")
    ax1.set_yticks(y, names)
    ax1.invert_yaxis()
    ax1.xaxis.set_major_locator(MaxNLocator(4))
    ax1.set_xlabel("gap after calibration (NRMSE)")
    ax1.legend(fontsize="small")
    ax2.barh(y, np.asarray(scores) - min(scores), color=["0.6"] + ["C1"] * (len(names) - 1))
    ax2.axvline(r["evidence"], color="r", ls="--", lw=1, label="evidence needed")
    ax2.set_yticks(y, [""] * len(names))
    ax2.invert_yaxis()
    ax2.set_xlabel("BIC - best BIC")
    ax2.legend(fontsize="small")
    fig.suptitle(f"candidates ranked: {r['effect']}")
    out.append(_save(fig, folder / "ranking.png"))
    return out
