"""Overhead of the sweep engine (taichi_leaf.ride.sweep) over running the same cases by hand.

N cases of a fixed CPU-bound Python loop (~1 s each), run (a) one after the other in this process and (b)
through sweep.run on a started LocalCluster of one worker process (the same serial order of work, so the
difference is the engine's: task submission, result transfer, atomic writes, sweep.csv). Alternating
order, REPEATS pairs, medians. The cluster's start and close are timed on their own (once per sweep).
Prints the overhead per case and, for the study's cases (ROAD_CASE_S each), in % of a sweep's time.
Usage: PYTHONPATH=. python benchmarks/sweep_overhead.py [N] [REPEATS]
"""

import sys
import tempfile
import time
from pathlib import Path
from statistics import median

from taichi_leaf.ride import sweep

LOOP = 10_000_000      # ~1 s of CPU per case on this 2-core VM
ROAD_CASE_S = 50.0     # wall s of one 2.5 s road case of the default spring at real-time factor 0.05


def case(p, setup, progress, folder):
    x = 0.0
    for i in range(LOOP):
        x += (i % 7) * p["k"]
    return dict(k=p["k"], x=x)


def by_hand(cases):
    return [case(c.params, None, lambda a: None, None) for c in cases]


def main(n=8, repeats=3):
    from dask.distributed import Client, LocalCluster

    cases = tuple(sweep.Case(f"c{i}", dict(k=i + 1)) for i in range(n))
    sw = sweep.Sweep("overhead", case, cases, {}, arch=None)
    t0 = time.perf_counter()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        start = time.perf_counter() - t0
        hand, engine = [], []
        for r in range(repeats):
            for kind in (("hand", "engine") if r % 2 == 0 else ("engine", "hand")):
                t0 = time.perf_counter()
                if kind == "hand":
                    rows = by_hand(cases)
                    hand.append(time.perf_counter() - t0)
                else:
                    with tempfile.TemporaryDirectory() as out:
                        rows_e = sweep.run(sw, Path(out), dask_client=client, progress=False)
                    engine.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
    close = time.perf_counter() - t0
    assert rows == rows_e
    h, e = median(hand), median(engine)
    per_case = (e - h) / n
    print(f"{n} cases of ~{h / n:.2f} s, {repeats} pairs: by hand {h:.2f} s (runs {', '.join(f'{x:.2f}' for x in hand)}), "
          f"sweep on a started 1-worker LocalCluster {e:.2f} s (runs {', '.join(f'{x:.2f}' for x in engine)}): "
          f"{1e3 * per_case:.0f} ms per case ({100 * (e / h - 1):+.1f} %); cluster start {start:.2f} s, close {close:.2f} s")
    for k in (9, 27, 45):
        print(f"  a sweep of {k} road cases of {ROAD_CASE_S:.0f} s: overhead "
              f"{100 * (start + close + k * per_case) / (k * ROAD_CASE_S):.2f} % (start, close and per case)")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
