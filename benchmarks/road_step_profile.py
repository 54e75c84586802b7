"""Per-step profile of the default spring's road State: what one time step of the fused CPU loop spends on
elements, contact forces, contact search, rigid bodies and nodes (``taichi_leaf.fe.profile.step_profile``), and
the whole step with the road run's trace rows and without them (rows every 1e8 steps).

    PYTHONPATH=. python benchmarks/road_step_profile.py [--friction dry_clean] [--repeats 7] [--mesh file]
                                                       [--state LOADED.npz] [--arch gpu] [--steps-per-launch N]

The State is the fibre-scaled road run of the study (study mesh, or with --mesh file the spring file's own,
Table 3 vehicle, class-B road) after 0.05 s of road; the preload and static load are not timed (--state: the
loaded spring from that file if it was saved with these settings, else computed and saved there). Prints JSON:
parts and step in us (medians of the repeats, 2000 steps each). On a GPU (--arch gpu, the parallel loop, one
launch for every steps_per_launch steps) only the whole step and the real-time factor it gives: the parts'
probes follow the CPU's loop.
"""

import argparse
import json
from pathlib import Path

import taichi_leaf

MESHES = Path(__file__).resolve().parents[1] / "meshes"


class _Done(Exception):
    pass


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--friction", default="dry_clean")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--mesh", choices=("study", "file"), default="study",
                    help="the study's road mesh (default) or the spring file's own mesh")
    ap.add_argument("--state", help="saved loaded spring (.npz) to reuse, or to write if missing")
    ap.add_argument("--arch", default="cpu", choices=("cpu", "gpu", "cuda", "vulkan"))
    ap.add_argument("--steps-per-launch", type=int, choices=range(1, 51), metavar="N",
                    help="steps of the parallel loop in one launch (default: the State's, 1 on a CPU, "
                         "solver.GPU_STEPS_PER_LAUNCH on a GPU)")
    args = ap.parse_args()
    backend = taichi_leaf.init(arch=args.arch)
    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.fe.profile import step_profile
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.linear_model import Vehicle
    from taichi_leaf.ride.road import Road
    from taichi_leaf.ride.study import ROAD_MESH, SPEED, remesh, road_solver, static_vehicle_saved
    from taichi_leaf.ride.vehicle import road_run

    spring = load_spring(MESHES / "default_7leaf.toml")
    if args.mesh == "study":
        spring = remesh(spring, ROAD_MESH)
    loaded, note = static_vehicle_saved(spring, friction_preset(args.friction), Vehicle(),
                                          road_solver(fibre_scaling_dt="auto"), args.state)
    out = dict(arch=backend, loaded_reused=note["reused"])

    def us(x):
        return round(x * 1e6, 2)

    def grab(st, e):
        if st.time < 0.05:
            return
        if args.steps_per_launch:
            st.steps_per_launch = args.steps_per_launch
        p = step_profile(st, steps=2000, repeats=args.repeats)
        out.update(parts_us={k: us(v) for k, v in p["parts"].items()}, step_us=us(p["step_s"]),
                   other_us=us(p["other_s"]), elements=p["elements"], slave_nodes=p["slave_nodes"],
                   fibres=p["fibres"], dt_s=st.dt, trace_every=st.trace_every, loop=st.loop,
                   steps_per_launch=st.steps_per_launch,
                   real_time_factor_of_the_step=round(st.dt / p["step_s"], 5))
        st.set_trace(10 ** 8, st.trace_max)           # no rows: what the sampling costs a step
        out["step_without_trace_rows_us"] = us(step_profile(st, steps=2000, repeats=args.repeats)["step_s"])
        raise _Done

    try:
        road_run(loaded, Road("B", SPEED, 2.0, 1), fade=0.5, t_skip=1.0, progress=False, on_sample=grab)
    except _Done:
        pass
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
