"""Amplitude sweep of the default spring on the stand (issue 12 item 2), the figures the README quotes.

Study mesh (study.ROAD_MESH, fibre-scaled as the road runs), frictionless preload, 2 Hz about 10 mm, the last
of 2 cycles per run: rusty_dry at +-0.1, 0.3, 1, 3, 10 mm, dry_clean and graphite_grease at 0.1, 1, 10 mm,
mu = 0 at 0.1 and 10 mm (linear: two amplitudes show it), and 1 s of class A road deflection (20 m/s, the
Table 3 vehicle's linear model) for mu = 0 and rusty_dry. A reduced plan of ``taichi-leaf stand-sweep``'s
default (every friction at every amplitude), sized to the shared 2-core machine; files are refreshed after
every run in OUT (sweep.csv, random.csv, sweep.json, fig_stand_sweep.png).

    PYTHONPATH=. python benchmarks/stand_sweep_default.py [OUT]
"""

import sys
from pathlib import Path

import taichi_leaf
from taichi_leaf.leafspring.spring import load_spring
from taichi_leaf.ride.stand_sweep import AMPLITUDES, run_sweep
from taichi_leaf.ride.study import ROAD_MESH

SPRING = Path(__file__).resolve().parents[1] / "meshes" / "default_7leaf.toml"
CASES = ([("rusty_dry", a) for a in AMPLITUDES] + [("none", 1e-4), ("none", 1e-2)]
         + [(f, a) for f in ("dry_clean", "graphite_grease") for a in (1e-4, 1e-3, 1e-2)])


def main(out="runs/stand_sweep_default"):
    taichi_leaf.init(arch="cpu")
    Path(out).mkdir(parents=True, exist_ok=True)
    run_sweep(load_spring(SPRING), out, mesh=ROAD_MESH, cases=CASES, random_frictions=("none", "rusty_dry"),
              random_s=1.0)
    from taichi_leaf.viz.stand_sweep import figure
    print(figure(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
