"""Figures of a diagnosis folder (``taichi-leaf diagnose``), from its files only: comparison.csv and
report.json.

Stand records (comparison.csv: record, time_s, displacement_m, force_measured_N, force_baseline_N,
force_corrected_N, holdout): loops.png, force-deflection, measured vs baseline vs corrected; residuals.png,
force residuals of the baseline and the corrected model against time (the records one after another), the
held-out parts shaded. Road records (record, time_s, window, acc_{seat,body,axle}_{measured,baseline,
corrected}): channels.png, the first record's accelerations, measured vs baseline vs corrected, the part
before [road] skip (not compared) and the held-out part shaded; residuals.png, measured minus baseline and
minus corrected per channel, the records one after another; seat_bands.png, the seat's one-third-octave
RMS (report features) measured vs baseline vs corrected. Both: ranking.png, the first step's candidates'
gap after calibration (with the noise floor) and BIC score.
"""

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from taichi_leaf.io import read_csv

from .plots import _save

ROAD_CHANNELS = ("acc_seat", "acc_body", "acc_axle")


def figures(folder):
    """Write the figures of the diagnosis in ``folder`` (stand or road records, from report.json's kind);
    returns their paths."""
    folder = Path(folder)
    c = read_csv(folder / "comparison.csv")
    r = json.loads((folder / "report.json").read_text())
    corrected = f"corrected: {r['effect']}" if r["effect"] != "none" else "corrected (none)"
    out = road_figures(folder, c, r, corrected) if r["kind"] == "road" else stand_figures(folder, c, r, corrected)
    return out + [ranking(folder, r)]


def _one_after_another(c):
    """comparison.csv's times with the records one after another, and whether there are several."""
    t, shift = c["time_s"].copy(), 0.0
    for i in np.unique(c["record"]):
        sel = c["record"] == i
        t[sel] += shift - c["time_s"][sel][0]
        shift = t[sel][-1] + (t[sel][1] - t[sel][0])
    return t, len(np.unique(c["record"])) > 1


def _shade(ax, t, mask, label, **kw):
    """Shade the spans of t where mask holds (one legend entry)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for j, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[b - 1], label=label if j == 0 else None, **kw)


def road_figures(folder, c, r, corrected):
    """channels.png, residuals.png and seat_bands.png of a road diagnosis."""
    first = c["record"] == c["record"][0]
    t = c["time_s"][first]
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(len(ROAD_CHANNELS), 1, sharex=True)
    for ax, ch in zip(axes, ROAD_CHANNELS):
        _shade(ax, t, c["window"][first] == 0, "before [road] skip (not compared)", color="0.85")
        _shade(ax, t, c["window"][first] == 2, "held out", color="0.93")
        ax.plot(t, c[f"{ch}_measured"][first], color="k", lw=0.8, label="measured")
        ax.plot(t, c[f"{ch}_baseline"][first], lw=0.8, label="baseline")
        ax.plot(t, c[f"{ch}_corrected"][first], lw=0.8, label=corrected)
        ax.set_ylabel(f"{ch.split('_')[1]} [m/s$^2$]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small", ncol=2)
    axes[-1].set_xlabel("time [s] (first record)")
    fig.suptitle(f"gap {r['gap_before']:.4f} -> {r['gap_after']:.4f} (held out {r['gap_holdout_after']:.4f})")
    out = [_save(fig, folder / "channels.png")]

    tt, several = _one_after_another(c)
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(len(ROAD_CHANNELS), 1, sharex=True)
    for ax, ch in zip(axes, ROAD_CHANNELS):
        _shade(ax, tt, c["window"] == 2, "held out", color="0.9")
        compared = c["window"] > 0
        for name, label in (("baseline", "measured - baseline"), ("corrected", f"measured - {corrected}")):
            res = np.where(compared, c[f"{ch}_measured"] - c[f"{ch}_{name}"], np.nan)
            ax.plot(tt, res, lw=0.8, label=label)
        ax.set_ylabel(f"{ch.split('_')[1]} residual [m/s$^2$]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    axes[-1].set_xlabel("time [s]" + (" (records one after another, from [road] skip)" if several else ""))
    out.append(_save(fig, folder / "residuals.png"))

    f = r["features"]
    bands = [k for k in f["measured"] if k.startswith("seat_") and k.endswith("Hz_m_s2")]
    if bands:
        fig = Figure(figsize=(8, 4), layout="constrained")
        ax = fig.subplots()
        x = np.arange(len(bands))
        for j, (name, label) in enumerate((("measured", "measured"), ("baseline", "baseline"),
                                           ("corrected", corrected))):
            ax.bar(x + (j - 1) * 0.27, [f[name][k] for k in bands], 0.27, label=label,
                   color="k" if name == "measured" else None)
        ax.set_xticks(x, [k[5:-7] for k in bands], rotation=45)
        ax.set_yscale("log")
        ax.set_xlabel("one-third-octave band [Hz]")
        ax.set_ylabel("seat RMS [m/s$^2$]")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="small")
        ax.set_title("seat acceleration, first record's calibration window")
        out.append(_save(fig, folder / "seat_bands.png"))
    return out


def stand_figures(folder, c, r, corrected):
    """loops.png and residuals.png of a stand diagnosis."""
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
    t, several = _one_after_another(c)
    _shade(ax, t, c["holdout"] > 0.5, "held out", color="0.9")
    ax.plot(t, c["force_measured_N"] - c["force_baseline_N"], lw=1, label="measured - baseline")
    ax.plot(t, c["force_measured_N"] - c["force_corrected_N"], lw=1, label=f"measured - {corrected}")
    ax.set_xlabel("time [s]" + (" (records one after another)" if several else ""))
    ax.set_ylabel("force residual [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    out.append(_save(fig, folder / "residuals.png"))
    return out


def ranking(folder, r):
    """ranking.png: the first step's candidates' gap after calibration (with the noise floor) and BIC."""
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
    return _save(fig, folder / "ranking.png")
