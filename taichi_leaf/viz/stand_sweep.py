"""Figure of a stand sweep folder (``taichi-leaf stand-sweep``), from its files only (sweep.csv, sweep.json,
random.csv): dynamic stiffness (and the slope right after a reversal) against amplitude per friction with the
frictionless beam theory and the bonded-stack bound, loss factor and loop area against amplitude; the
random-input runs as points at their peak deflection."""

import csv
import json
from pathlib import Path

from matplotlib.figure import Figure

from .plots import _save, finish, limit_lines


def _rows(path):
    with open(path, newline="") as fh:
        return [{k: (v if k in ("friction", "road_class") else float(v) if v else None) for k, v in r.items()}
                for r in csv.DictReader(fh)]


def figure(folder, out=None):
    """fig_stand_sweep.png in ``folder`` (or ``out``). Returns its path."""
    folder = Path(folder)
    rows = _rows(folder / "sweep.csv")
    meta = json.loads((folder / "sweep.json").read_text())
    rand = _rows(folder / "random.csv") if (folder / "random.csv").exists() else []
    refs = meta["references"]
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    ax_k, ax_eta, ax_w = fig.subplots(1, 3)
    for i, name in enumerate(dict.fromkeys(r["friction"] for r in rows)):
        mine = sorted((r for r in rows if r["friction"] == name), key=lambda r: r["amplitude_m"])
        a = [1e3 * r["amplitude_m"] for r in mine]
        color = f"C{i}"
        ax_k.plot(a, [r["dynamic_stiffness_N_m"] / 1e3 for r in mine], "o-", color=color, label=name)
        rev = [(x, r["reversal_stiffness_N_m"] / 1e3) for x, r in zip(a, mine) if r["reversal_stiffness_N_m"]]
        if rev:
            ax_k.plot(*zip(*rev), "x:", color=color, label=f"{name}, after reversal")
        ax_eta.plot(a, [r["loss_factor"] for r in mine], "o-", color=color, label=name)
        if name != "none":
            ax_w.plot(a, [r["loop_area_J"] for r in mine], "o-", color=color, label=name)
        for r in rand:
            if r["friction"] == name:
                ax_k.plot(1e3 * r["deflection_peak_m"], r["equivalent_stiffness_N_m"] / 1e3, "s", color=color,
                          mfc="none", ms=9, label=f"{name}, class {r['road_class']} road (peak)")
    limit_lines(ax_k, {"bonded stack": refs["rate_bonded_N_m"] / 1e3,
                       "frictionless beam theory": refs["rate_stepped_stack_N_m"] / 1e3})
    s = meta["settings"]
    for ax in (ax_k, ax_eta, ax_w):
        ax.set_xscale("log")
    ax_k.set_yscale("log")
    ax_w.set_yscale("log")
    finish(ax_k, "amplitude [mm]", "dynamic stiffness [kN/m]",
           f"{s['spring']}: {s['frequency_hz']:g} Hz about {1e3 * s['offset_m']:g} mm", which="both")
    finish(ax_eta, "amplitude [mm]", "loss factor tan(delta) [-]", "first harmonic", which="both")
    finish(ax_w, "amplitude [mm]", "loop area [J]", "energy dissipated per cycle", which="both")
    return _save(fig, out or folder / "fig_stand_sweep.png")
