"""Surface stress of the default spring under the static load on several meshes, and the cost of recording it.

    python benchmarks/surface_stress.py static [study50 study60 file four] [--out runs/surface_stress]
    python benchmarks/surface_stress.py overhead [--duration 3] [--fibre-scaling-dt auto] [--out runs/surface_stress]

static: frictionless preload + the Table 3 vehicle's static load (study.static_vehicle) on road-run meshes
(1 through the thickness and across the width, 50 or 60 mm elements), the spring file's mesh (2 through)
and a 4-through mesh (the file's divisions otherwise); the loaded positions are saved (static_<mesh>.npz),
and the peak surface von Mises per leaf, the lowest leaf's surfaces along x and their mean over the study
mesh's element just outside the front clamp edge are printed. Minutes per mesh (4 through: about an hour).
overhead: a road run of the study mesh (study.ROAD_MESH; dry_clean, class B, seed 1; unscaled, or fibre
mass scaling as the run files' "auto"), timing stress.Recorder (construction, every sample, the report)
against the road run's wall time.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import taichi_leaf

MESHES = Path(__file__).resolve().parents[1] / "meshes"
SPAN = (-0.1007, -0.06)      # the study mesh's element of the lowest leaf just outside the front clamp edge, m


def springs():
    import dataclasses

    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride import study

    base = load_spring(MESHES / "default_7leaf.toml")
    road = {f"study{round(1000 * h)}": study.remesh(base, dict(element_length=h, through_thickness=1, across_width=1))
            for h in (0.05, 0.06)}
    return dict(road, file=base, four=dataclasses.replace(base, n_thickness=4))


def static(names, out):
    from taichi_leaf.fe import mesh as meshmod
    from taichi_leaf.fe import stress
    from taichi_leaf.fe.config import Material
    from taichi_leaf.fe.contact import Friction
    from taichi_leaf.fe.solver import State
    from taichi_leaf.ride import study
    from taichi_leaf.ride.linear_model import Vehicle

    for name in names:
        path = out / f"static_{name}.npz"
        if not path.exists():
            t0 = time.perf_counter()
            st = study.static_vehicle(springs()[name], Friction(0.0), Vehicle(), study.road_solver()).state
            np.savez(path, x=st.positions(), points=st.mesh.points, hexes=st.mesh.hexes,
                     leaf_id=st.mesh.cell_data["leaf_id"])
            print(f"{name}: preload + static load {time.perf_counter() - t0:.0f} s")
    lines = {}
    for name in names:
        z = np.load(out / f"static_{name}.npz")
        st = State(meshmod.Mesh(z["points"], z["hexes"]), Material())
        st.set_positions(z["x"])
        s = stress.surface_stress(st)
        vm = stress.surface_von_mises(st, s)
        leaf, pts = z["leaf_id"], z["points"][z["hexes"]]
        xc, zc = pts.mean(axis=1)[:, 0], pts.mean(axis=1)[:, 2]
        e = int(np.argmax(vm))
        print(f"{name}: {st.n_elements} hex8, peak surface von Mises {vm[e] / 1e6:.1f} MPa in leaf {leaf[e]} at "
              f"x = {xc[e]:+.4f} m; per leaf " + ", ".join(f"{vm[leaf == k].max() / 1e6:.0f}"
                                                          for k in range(1, leaf.max() + 1)) + " MPa")
        low = np.where(leaf == leaf.max())[0]
        order = np.argsort(xc[low])                          # cross-sections: elements within 3 mm in x
        station = np.empty(len(low), int)
        station[order] = np.cumsum(np.r_[0, np.diff(xc[low][order]) > 0.003])
        rows = []
        for k in np.unique(station):
            el = low[station == k]
            top = el[np.isclose(zc[el], zc[el].max(), atol=1e-4)]
            bottom = el[np.isclose(zc[el], zc[el].min(), atol=1e-4)]
            rows.append((xc[el].mean(), pts[el][..., 0].min(), pts[el][..., 0].max(),
                         s["von_mises_top"][top].mean(), s["von_mises_bottom"][bottom].mean()))
        lines[name] = np.array(rows)
    print("lowest leaf, front, width-averaged von Mises of the top / bottom surface (MPa) at x (m):")
    for name, r in lines.items():
        near = (r[:, 0] < -0.04) & (r[:, 0] > -0.13)
        print(f"  {name}: " + "; ".join(f"{x:+.4f}: {a / 1e6:.0f} / {b / 1e6:.0f}"
                                        for x, a, b in r[near][:, [0, 3, 4]]))
    for name, r in lines.items():
        w = np.clip(np.minimum(r[:, 2], SPAN[1]) - np.maximum(r[:, 1], SPAN[0]), 0, None)
        print(f"  mean over x in {SPAN} m, {name}: top {w @ r[:, 3] / w.sum() / 1e6:.1f}, bottom "
              f"{w @ r[:, 4] / w.sum() / 1e6:.1f} MPa")


def overhead(duration, out, fibre_scaling_dt=None):
    from taichi_leaf.fe import stress
    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.ride import study, vehicle
    from taichi_leaf.ride.linear_model import Vehicle
    from taichi_leaf.ride.road import Road

    spent = dict(__init__=0.0, sample=0.0, report=0.0)
    for name in spent:
        method = getattr(stress.Recorder, name)

        def timed(*a, _method=method, _name=name, **k):
            t0 = time.perf_counter()
            r = _method(*a, **k)
            spent[_name] += time.perf_counter() - t0
            return r
        setattr(stress.Recorder, name, timed)
    spring = study.remesh(springs()["file"], study.ROAD_MESH)
    solver = study.road_solver(fibre_scaling_dt=fibre_scaling_dt)
    loaded = study.static_vehicle(spring, friction_preset("dry_clean"), Vehicle(), solver)
    (out / "road").mkdir(exist_ok=True)
    rep = vehicle.road_run(loaded, Road("B", 20.0, duration, seed=1), out_dir=out / "road", progress=False)
    total = sum(spent.values())
    print(json.dumps(dict(road_wall_s=rep["wall_s"], recorder_s=total, share=total / rep["wall_s"],
                          construct_s=spent["__init__"], sample_s=spent["sample"], report_s=spent["report"],
                          samples=rep["stress"]["samples"], steps=rep["steps"],
                          dt_s=rep["dt_s"], real_time_factor=rep["real_time_factor"]), indent=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("static", "overhead"))
    ap.add_argument("meshes", nargs="*", default=["study50", "study60", "file", "four"])
    ap.add_argument("--duration", type=float, default=3.0, help="s of road (overhead)")
    ap.add_argument("--fibre-scaling-dt", default=None, help='overhead: "auto" or s (default unscaled)')
    ap.add_argument("--out", default="runs/surface_stress")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    taichi_leaf.init("cpu")
    fibre = args.fibre_scaling_dt if args.fibre_scaling_dt in (None, "auto") else float(args.fibre_scaling_dt)
    static(args.meshes, out) if args.what == "static" else overhead(args.duration, out, fibre)


if __name__ == "__main__":
    main()
