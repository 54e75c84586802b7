"""Quasi-static stages of the default spring, unscaled against the default fibre-scaled model (issue 11 item 4).

For the file mesh (1,740 hex8) and the study mesh (study.ROAD_MESH, 122 hex8): the frictionless preload and
the stand cycle (dry_clean, +-5 mm about 10 mm at 2 Hz, the half-cycle ramp and one cycle), each once per
scaling (``bench.stand_benchmark``): wall times, steps, loop area and dynamic stiffness against the unscaled
run, inertial force against the clamp force. Prints one JSON document. A long run (the unscaled file-mesh
cycle alone takes 10 to 20 min on the shared 2 cores).

    PYTHONPATH=. python benchmarks/stand_scaling.py [--only study|file] [--scalings none auto] > stand_scaling.json
"""

import argparse
import json
import sys
from pathlib import Path

import taichi_leaf
from taichi_leaf.bench import stand_benchmark
from taichi_leaf.files import dumps_json
from taichi_leaf.ride.study import ROAD_MESH

SPRING = Path(__file__).resolve().parents[1] / "meshes" / "default_7leaf.toml"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("study", "file"), default=None)
    ap.add_argument("--scalings", nargs="+", default=["none", "auto"], help="stages.quasi_static_solver's")
    args = ap.parse_args(argv)
    taichi_leaf.init(arch="cpu")
    out = {}
    for name, mesh in (("study", ROAD_MESH), ("file", None)):
        if args.only in (None, name):
            out[name] = stand_benchmark(SPRING, mesh=mesh, scalings=tuple(args.scalings))
            print(f"{name} mesh: {dumps_json(out[name])}", file=sys.stderr, flush=True)
    print(dumps_json(out))


if __name__ == "__main__":
    main()
