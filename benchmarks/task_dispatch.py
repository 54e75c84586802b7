"""What a parallel loop costs Taichi's CPU backend before it does any work: the dispatch of one top-level
parallel loop (an offloaded task handed to Taichi's thread pool), against a serialised loop and a bare statement.

    python benchmarks/task_dispatch.py [--threads 2] [--repeats 200]

Each kernel holds ten copies of the task (so that the kernel launch is shared by ten); the figure is the
median wall time of a launch over ten. A parallel loop of n iterations adds ``a[i] += 1`` over n elements of an
f64 array: n = 1 shows the dispatch alone. Prints one line per case.
"""

import argparse
import statistics
import time

import taichi as ti

COPIES = 10


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, offline_cache=False, default_fp=ti.f64)
    a = ti.ndarray(ti.f64, 1 << 16)

    @ti.kernel
    def parallel(a: ti.types.ndarray(), n: ti.i32):
        for _ in ti.static(range(COPIES)):
            for i in range(n):
                a[i] += 1.0

    @ti.kernel
    def serialised(a: ti.types.ndarray(), n: ti.i32):
        for _ in ti.static(range(COPIES)):
            ti.loop_config(serialize=True)
            for i in range(n):
                a[i] += 1.0

    @ti.kernel
    def bare(a: ti.types.ndarray(), n: ti.i32):
        for k in ti.static(range(COPIES)):
            a[k] += 1.0

    cases = [(f"parallel loop, n = {n}", parallel, n) for n in (1, 1024, 16384, 65536)]
    cases += [("serialised loop, n = 1", serialised, 1), ("bare statement", bare, 1)]
    for name, kernel, n in cases:
        kernel(a, n)
        ti.sync()
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            kernel(a, n)
            ti.sync()
            times.append((time.perf_counter() - t0) / COPIES)
        print(f"{args.threads} thread(s), {name}: {statistics.median(times) * 1e6:.1f} us a task (median of "
              f"{args.repeats})", flush=True)


if __name__ == "__main__":
    main()
