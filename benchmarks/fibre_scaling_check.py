"""Fibre mass scaling on the default spring (study mesh): road metrics against the unscaled run, a sweep of
the target step, and the modes of the statically loaded spring. Prints a table and writes JSON.

    python benchmarks/fibre_scaling_check.py --friction rusty_dry --out runs/fibre_check_rusty.json

For each road class: one unscaled run and one per target step on the same road (same seed), comfort
metrics (A(8), a_w seat, T, RMS axle / body / seat, VDV) and the one-third-octave bands of the seat, body
and axle up to 80 Hz, each as the change against the unscaled run; the real-time factor of each run.
Modes: the lowest in-plane frequencies below 200 Hz of the loaded spring (positions after the static load,
element tangent stiffness plus the active contacts' penalty springs, held and linked components fixed),
with the unscaled and the scaled mass.
"""

import argparse
import json
import math
import time

import numpy as np

import taichi_leaf


def loaded_modes(st, n_modes=16):
    """compare_modes of the loaded State: K at its positions plus springs of stiffness k = w eps A from each
    pressed slave node to its segment's nodes (shape-weighted, normal and stick), held / linked dofs fixed."""
    import scipy.sparse as sp

    from taichi_leaf.fe import hex8
    from taichi_leaf.fe import mass_scaling as ms

    x = st.positions()
    geo = hex8.element_geometry(st.mesh.points[st.mesh.hexes], st.material)
    K = ms.stiffness_matrix(x, st.mesh.hexes, geo, st.material)
    cd = st.contact_data
    r = st.contact_results()
    xi, eta = st.sl_xi.to_numpy().T
    seg = st.sl_seg.to_numpy()
    on = np.where((seg >= 0) & (r["fn"] > 0))[0]
    shape = 0.25 * np.column_stack([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta),
                                    (1 - xi) * (1 + eta)])
    rows, cols, vals = [], [], []
    n = 3 * st.n_nodes
    w = st.sl_w.to_numpy()
    for k in on:
        nodes = np.concatenate([[cd["sl_node"][k]], cd["seg_nodes"][seg[k]]])
        b = np.concatenate([[1.0], -shape[k]])
        kn = w[k] * cd["seg_eps"][seg[k]] * cd["sl_area"][k]
        for c in range(3):
            d = 3 * nodes + c
            rows.append(np.repeat(d, 5))
            cols.append(np.tile(d, 5))
            vals.append(kn * np.outer(b, b).ravel())
    Kc = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    free = st.bc_kind.to_numpy().ravel() == 0
    fib, par = st.fib.to_numpy(), st.fib_par.to_numpy()
    M0 = ms.mass_matrix(st.node_mass)
    M1 = ms.mass_matrix(st.node_mass, fib, par[:, :3])
    return ms.compare_modes(K + Kc, M0, M1, free, n_modes, st.mesh.points)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--friction", default="rusty_dry", help="Table 2 preset or 'none'")
    ap.add_argument("--classes", default="A,C")
    ap.add_argument("--duration", type=float, default=2.5, help="s of road per run")
    ap.add_argument("--targets", default="2.5e-6,3.5e-6,5e-6", help="fibre_scaling_dt values (s)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    taichi_leaf.init(arch="cpu")
    from taichi_leaf.bench import COMFORT_CHANGES
    from taichi_leaf.fe.contact import Friction, friction_preset
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.linear_model import Vehicle
    from taichi_leaf.ride.road import Road
    from taichi_leaf.ride.study import ROAD_MESH, SPEED, remesh, road_solver, static_vehicle
    from taichi_leaf.ride.vehicle import road_run

    spring = remesh(load_spring("meshes/default_7leaf.toml"), ROAD_MESH)
    friction = Friction(0.0, name="none") if args.friction == "none" else friction_preset(args.friction)
    targets = [None] + [float(t) for t in args.targets.split(",")]
    loaded = {}
    out = dict(friction=friction.name, duration_s=args.duration, runs=[], modes={})
    for target in targets:
        t0 = time.perf_counter()
        loaded[target] = static_vehicle(spring, friction, Vehicle(), road_solver(fibre_scaling_dt=target))
        rep = loaded[target].report
        print(f"target {target}: static deflection {rep['static_deflection_m'] * 1e3:.4f} mm, secant "
              f"{rep['secant_rate_N_m'] / 1e3:.3f} kN/m, stages {time.perf_counter() - t0:.0f} s", flush=True)
        if target is not None:
            modes = loaded_modes(loaded[target].state)
            out["modes"][str(target)] = modes
            print("  loaded modes (Hz, change %): " + ", ".join(
                f"{a:.1f} {100 * (b / a - 1):+.3f}" for a, b in modes["in_plane"]), flush=True)
    skip = 1.0
    for road_class in args.classes.split(","):
        road = Road(road_class, SPEED, args.duration, 1)
        base = None
        for target in targets:
            rep = road_run(loaded[target], road, fade=0.5, t_skip=skip, progress=False)
            c = rep["comfort"]
            row = dict(road_class=road_class, target=target, dt_s=rep["dt_s"], rtf=rep["real_time_factor"],
                       comfort={k: c[k] for k in COMFORT_CHANGES}, third_octave=c.get("third_octave"))
            if base is None:
                base = row
            row["change_percent"] = {k: 100 * (row["comfort"][k] / base["comfort"][k] - 1) for k in COMFORT_CHANGES}
            if row["third_octave"] and base["third_octave"]:
                band = {}
                for ch in ("seat", "body", "axle"):
                    a = np.array(row["third_octave"][f"{ch}_rms_m_s2"])
                    b = np.array(base["third_octave"][f"{ch}_rms_m_s2"])
                    band[ch] = float(np.max(np.abs(a / b - 1)) * 100)
                row["third_octave_max_change_percent"] = band
            out["runs"].append(row)
            print(f"class {road_class} target {target}: dt {rep['dt_s']:.3g} s, RTF {rep['real_time_factor']:.4f}; "
                  + ", ".join(f"{k} {v:+.3f} %" for k, v in row["change_percent"].items())
                  + (f"; 1/3 octave max change {row.get('third_octave_max_change_percent')}"), flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1, default=lambda v: None if isinstance(v, float) and not math.isfinite(v)
                      else float(v))


if __name__ == "__main__":
    main()
