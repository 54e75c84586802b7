"""Start-up of one road-run process, with taichi_leaf.fe.frontend_memo and without it (fresh processes, alternated):
the wall time from ``taichi_leaf.init`` to the first road sample (preload, static load and the first 10 ms of
road of the default spring, study mesh, fibre-scaled, dry_clean, class B), and within it the time of Taichi's
Python front end (``Kernel.materialize``: AST to IR) and of its compiles (``compile_kernel``: LLVM, or a
disk-cache read), summed over the kernels.

    PYTHONPATH=. python benchmarks/startup.py [--rounds 3] [--cold]

--cold: each process starts with an empty kernel cache (a HOME of its own), as on a fresh install; else the
cache is the user's (warmed by a first, untimed process). Prints JSON: each variant's rounds and medians, the
kernels' front-end and compile seconds of the last round, and the ratios memo / without.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class _Done(Exception):
    pass


def child():
    """One process: instrument the front end and the compiles, run to the first road sample, print JSON."""
    import taichi_leaf

    t0 = time.perf_counter()
    taichi_leaf.init(arch="cpu")
    from taichi.lang import impl, kernel_impl

    front, comp, current = defaultdict(float), defaultdict(float), ["?"]
    materialize, launch, prog = kernel_impl.Kernel.materialize, kernel_impl.Kernel.launch_kernel, impl.get_runtime().prog

    def timed_materialize(self, *a, **k):
        t = time.perf_counter()
        try:
            return materialize(self, *a, **k)
        finally:
            front[self.func.__name__] += time.perf_counter() - t

    def named_launch(self, t_kernel, *a):
        current[0] = self.func.__name__
        return launch(self, t_kernel, *a)

    class Prog:      # Taichi's Program, its compile_kernel timed (it answers from the cache after the first)
        def __getattr__(self, name):
            return getattr(prog, name)

        def compile_kernel(self, *a):
            t = time.perf_counter()
            try:
                return prog.compile_kernel(*a)
            finally:
                comp[current[0]] += time.perf_counter() - t

    kernel_impl.Kernel.materialize, kernel_impl.Kernel.launch_kernel = timed_materialize, named_launch
    impl.get_runtime().prog = Prog()

    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.linear_model import Vehicle
    from taichi_leaf.ride.road import Road
    from taichi_leaf.ride.study import ROAD_MESH, SPEED, remesh, road_solver, static_vehicle
    from taichi_leaf.ride.vehicle import road_run

    spring = remesh(load_spring(ROOT / "meshes" / "default_7leaf.toml"), ROAD_MESH)
    loaded = static_vehicle(spring, friction_preset("dry_clean"), Vehicle(), road_solver(fibre_scaling_dt="auto"))
    t_setup = time.perf_counter() - t0

    def stop(st, e):
        raise _Done

    with tempfile.TemporaryDirectory() as out:
        try:
            road_run(loaded, Road("B", SPEED, 2.0, 1), out_dir=out, progress=False, on_sample=stop)
        except _Done:
            pass
    wall = time.perf_counter() - t0
    print(json.dumps(dict(wall_to_first_sample_s=wall, setup_s=t_setup, front_end_s=sum(front.values()),
                          compile_s=sum(comp.values()),
                          kernels={k: [round(front[k], 2), round(comp[k], 2)] for k in sorted(front, key=front.get,
                                                                                             reverse=True)})))


def run_child(memo, cold):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TAICHI_LEAF_FRONTEND_MEMO="1" if memo else "0")
    with tempfile.TemporaryDirectory() as home:
        if cold:
            env["HOME"] = home
        res = subprocess.run([sys.executable, __file__, "--child"], env=env,
                             capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="an empty kernel cache in every process")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child()
    if not args.cold:
        run_child(True, False)      # warm the user's kernel cache
    runs = {"memo": [], "without": []}
    for _ in range(args.rounds):
        for name in runs:
            runs[name].append(run_child(name == "memo", args.cold))
    keys = ("wall_to_first_sample_s", "setup_s", "front_end_s", "compile_s")
    out = {name: dict(rounds={k: [round(r[k], 2) for r in rs] for k in keys},
                      medians={k: round(statistics.median(r[k] for r in rs), 2) for k in keys},
                      kernels_last_round_front_end_and_compile_s=rs[-1]["kernels"])
           for name, rs in runs.items()}
    out["ratio_memo_over_without"] = {k: round(out["memo"]["medians"][k] / out["without"]["medians"][k], 3)
                                      for k in keys}
    out["cold_cache"] = args.cold
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
