"""What the second core gives a single run: element-cycles per second of the fused loop on one thread and
of the parallel loop (parts of the elements scattered by the threads: solver.assembly_parts) on one and two
threads, each in a process of its own (Taichi's thread count is fixed per process), alternating, medians over
the rounds; ratios against the one-thread fused loop of the same run.

    python benchmarks/threads.py --sizes 10648 97336 --rounds 3

Each measurement: the benchmark block of taichi_leaf.bench (5 mm steel hexes, fixed end, tip load), two
warm-up steps (compilation), then the median rate of five runs of ~1 s. On a shared machine run it with
priority (``nice -n -15``, root): a two-thread kernel waits at every loop's end for its slower thread.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

CONFIGS = (("fused", 1), ("parallel", 1), ("parallel", 2))


def measure(loop, threads, n_elements, seconds=1.0, repeats=5):
    import taichi_leaf
    taichi_leaf.init("cpu", threads=threads)
    from taichi_leaf import bench
    from taichi_leaf.fe import loads
    from taichi_leaf.fe.config import Material, Solver
    from taichi_leaf.fe.solver import State

    m = bench.block_for(n_elements)
    st = State(m, Material(), [loads.Fixed("x0"), loads.NodalForce("x1", (0.0, 0.0, -100.0))], Solver(), loop=loop)
    st.advance(2)
    t0 = time.perf_counter()
    st.advance(3)
    steps = max(3, int(seconds / ((time.perf_counter() - t0) / 3)))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        st.advance(steps)
        rates.append(m.n_elements * steps / (time.perf_counter() - t0))
    return dict(loop=loop, threads=threads, elements=m.n_elements, rate=statistics.median(rates))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10648, 97336])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)   # loop threads elements: a child process
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]), int(args.one[2]))))
        return
    out = {}
    for n in args.sizes:
        runs = {c: [] for c in CONFIGS}
        for _ in range(args.rounds):
            for loop, threads in CONFIGS:
                res = subprocess.run([sys.executable, __file__, "--one", loop, str(threads), str(n)],
                                     capture_output=True, text=True, env=os.environ, check=True)
                runs[(loop, threads)].append(json.loads(res.stdout.strip().splitlines()[-1])["rate"])
        med = {c: statistics.median(r) for c, r in runs.items()}
        base = med[("fused", 1)]
        out[n] = {f"{loop}_{threads}": dict(median_M_cycles_per_s=med[(loop, threads)] / 1e6,
                                            all=[r / 1e6 for r in runs[(loop, threads)]],
                                            ratio_to_fused_1=med[(loop, threads)] / base)
                  for loop, threads in CONFIGS}
        print(f"{n} elements: " + ", ".join(
            f"{k} {v['median_M_cycles_per_s']:.2f} M/s ({v['ratio_to_fused_1']:.2f}x)" for k, v in out[n].items())
            + f"; parallel 2 / 1 threads {med[('parallel', 2)] / med[('parallel', 1)]:.2f}x", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
