"""Prepared launches (taichi_leaf.fe.launch) against Taichi's own call, in one process, alternated round by
round (this VM's speed moves between processes): the cost of a launch with the State's argument pack (a
kernel that does nothing), and a step of the parallel loop (one launch a step) on benchmark blocks.

    PYTHONPATH=. python benchmarks/launch.py --sizes 1000 10648 97336 --rounds 7 [--threads 2]

Prints per size the median over rounds of each mode's per-step time (median of the round's steps), the
median of the per-round ratios prepared / Taichi's, and element-cycles per second; --json for the figures.
"""

import argparse
import json
import statistics
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10648, 97336])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    import taichi as ti

    import taichi_leaf
    taichi_leaf.init(args.arch, threads=args.threads)
    from taichi_leaf import bench
    from taichi_leaf.fe import loads
    from taichi_leaf.fe.config import Material, Solver
    from taichi_leaf.fe.solver import Pack, State

    @ti.kernel
    def _nothing(st: Pack, scatter: ti.template()):
        st.alarms[0] = st.alarms[0]

    def timed(fn, n):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            ti.sync()
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts)

    out = {}
    for n in args.sizes:
        m = bench.block_for(n)
        st = State(m, Material(), [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, -100.0))], Solver(),
                   loop="parallel")
        st.advance(2)
        steps = max(5, min(200, int(2e6 / m.n_elements)))
        res = {mode: dict(launch=[], step=[]) for mode in ("taichi", "prepared")}
        for _ in range(args.rounds):
            for mode in res:
                st.launch.on = mode == "prepared"
                res[mode]["launch"].append(timed(lambda: st.launch(_nothing, st.scatter), 200))
                res[mode]["step"].append(timed(lambda: st.advance(1), steps))
        row = dict(elements=m.n_elements, scatter=st.scatter)
        for mode, r in res.items():
            row[mode] = {k: statistics.median(v) for k, v in r.items()}
            row[mode]["M_element_cycles_per_s"] = m.n_elements / row[mode]["step"] / 1e6
        for k in ("launch", "step"):
            row[f"{k}_ratio"] = statistics.median(b / a for a, b in zip(res["taichi"][k], res["prepared"][k]))
        out[m.n_elements] = row
        print(f"{m.n_elements} elements: launch {row['taichi']['launch'] * 1e6:.0f} -> {row['prepared']['launch'] * 1e6:.0f} us "
              f"({row['launch_ratio']:.2f}x), step {row['taichi']['step'] * 1e3:.3f} -> {row['prepared']['step'] * 1e3:.3f} ms "
              f"({row['step_ratio']:.3f}x), {row['taichi']['M_element_cycles_per_s']:.2f} -> "
              f"{row['prepared']['M_element_cycles_per_s']:.2f} M element-cycles/s", flush=True)
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
