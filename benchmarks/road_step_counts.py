"""Instructions per step of each part of the default spring's road step, counted by valgrind's callgrind: the
parts of ``benchmarks/road_step_profile.py`` (same State, same probe kernels of ``taichi_leaf.fe.profile``), each run
for N and 2N steps from the same state; the difference over N is one step, launch and Python costs cancelled.
Deterministic, so it compares code changes on a machine whose speed varies by +-30 %; the counts weigh a
division as a product (a division costs ~10x), so changes that remove divisions need a wall-time A/B as well.

    PYTHONPATH=. python benchmarks/road_step_counts.py --state /tmp/road.pkl --save-state   # no valgrind: compiles
        # the kernels and writes the preloaded, statically loaded spring (vehicle.loaded_content) to --state
    mkdir -p /tmp/rsc && PYTHONPATH=. valgrind --tool=callgrind --instr-atstart=no --callgrind-out-file=/tmp/rsc/cg \\
        python benchmarks/road_step_counts.py --out /tmp/rsc --state /tmp/road.pkl [--steps 1000] [--parts elements,step]

Needs a C compiler and valgrind's headers (the instrumentation is switched on around the probes only, by
client requests from a helper built into --out). Without --state the preload and static load run under
valgrind, uninstrumented (~6 min; ~2.5 min in all with it). The --state file is a pickle of this code's own
making: write it again after changing the code (it holds the State the road run starts from).
Prints JSON: instructions per step of each part (the search per call / the search interval), the whole step
and "other" (the step less the parts). The kernels are compiled for valgrind's CPU (no AVX-512): the counts
are a proxy of the native ones.
"""

import argparse
import ctypes
import json
import pickle
import subprocess
from pathlib import Path

import taichi_leaf

MESHES = Path(__file__).resolve().parents[1] / "meshes"
HELPER = """#include <valgrind/callgrind.h>
void cg_on(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void cg_dump(void) { CALLGRIND_DUMP_STATS; CALLGRIND_STOP_INSTRUMENTATION; }
"""


PARTS = ("elements", "contact", "search", "bodies", "nodes", "step")


class _Done(Exception):
    pass


def _helper(out):
    src, lib = out / "cgctl.c", out / "libcgctl.so"
    src.write_text(HELPER)
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    return ctypes.CDLL(str(lib))


def _last_total(out):
    """Instructions of the newest callgrind dump in out (its 'summary:' line)."""
    dumps = sorted(out.glob("cg.*"), key=lambda p: int(p.suffix[1:]) if p.suffix[1:].isdigit() else -1)
    for line in dumps[-1].read_text(errors="replace").splitlines():
        if line.startswith("summary:"):
            return int(line.split()[1])
    raise RuntimeError(f"{dumps[-1]}: no summary line")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="folder of the callgrind dumps (--callgrind-out-file=OUT/cg)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--friction", default="dry_clean")
    ap.add_argument("--state", help="pickle of the loaded spring to start from (see --save-state)")
    ap.add_argument("--save-state", action="store_true", help="build the loaded spring, write it to --state, stop")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated probes of {PARTS}")
    args = ap.parse_args()
    parts = args.parts.split(",")
    if not set(parts) <= set(PARTS) or (args.save_state and not args.state) or not (args.out or args.save_state):
        ap.error(f"--parts: choose from {PARTS}; --save-state needs --state, a count run --out")
    taichi_leaf.init(arch="cpu")
    import taichi as ti

    from taichi_leaf.fe import profile as P
    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.linear_model import Vehicle
    from taichi_leaf.ride.road import Road
    from taichi_leaf.ride.study import ROAD_MESH, SPEED, remesh, road_solver, static_vehicle
    from taichi_leaf.ride.vehicle import loaded_content, loaded_from, road_run

    if args.state and not args.save_state:
        with open(args.state, "rb") as fh:
            loaded = loaded_from(*pickle.load(fh), args.state)
    else:
        spring = remesh(load_spring(MESHES / "default_7leaf.toml"), ROAD_MESH)
        loaded = static_vehicle(spring, friction_preset(args.friction), Vehicle(), road_solver(fibre_scaling_dt="auto"))
        if args.save_state:
            with open(args.state, "wb") as fh:
                pickle.dump(loaded_content(loaded), fh)
            return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cg = _helper(out)
    res = {}

    def grab(st, e):
        if st.time < 0.05:
            return
        every = st.solver.contact_search_every
        saved = {k: a.to_numpy() for k, a in st.arrays.items()}
        t0, s0 = st.time, st.step
        probes = dict(     # (kernel run for n steps, steps it stands for)
            elements=(lambda n: P._elements(st.pack, st.scatter, n), 1),
            contact=(lambda n: P._contact(st.pack, st.scatter, ti.Vector([n, st.dt])), 1),
            search=(lambda n: P._search(st.pack, st.scatter, n), every),
            bodies=(lambda n: P._bodies(st.pack, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])), 1),
            nodes=(lambda n: P._fibres(st.pack, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])), 1),
            step=(lambda n: st.advance(n), 1))
        for name in parts:
            fn, per = probes[name]
            n = max(1, args.steps // (10 if per > 1 else 1))    # the search costs ~50 steps a call
            fn(2)
            counts = []
            for k in (n, 2 * n):
                for key, a in saved.items():
                    st.arrays[key].from_numpy(a)
                st.time, st.step = t0, s0
                ti.sync()
                cg.cg_on()
                fn(k)
                ti.sync()
                cg.cg_dump()
                counts.append(_last_total(out))
            res[name] = (counts[1] - counts[0]) / n / per
        raise _Done

    try:
        road_run(loaded, Road("B", SPEED, 2.0, 1), fade=0.5, t_skip=1.0, progress=False, on_sample=grab)
    except _Done:
        pass
    step = res.pop("step", None)
    counts = dict(instructions_per_step={k: round(v) for k, v in res.items()}, steps=args.steps)
    if step is not None:
        counts.update(step=round(step), other=round(step - sum(res.values())) if len(res) == len(PARTS) - 1 else None)
    print(json.dumps(counts, indent=1))


if __name__ == "__main__":
    main()
