"""Two revisions of the code timed in one process: the parts of the default spring's road step
(``benchmarks/road_step_profile.py``'s probes: elements, contact forces, search, bodies, nodes, the whole step)
of revision A and revision B, alternated within each round, and their ratio B / A per round (medians).

    PYTHONPATH=. python benchmarks/road_step_ab.py REV_A REV_B [--state FILE] [--parts elements,step] [--rounds 7]
        [--mesh file]     # the spring file's own mesh instead of the study's (its loaded spring: ~5 min to build)

Why one process: on this shared 2-core VM a process runs at one speed from start to end, and that speed moves
by up to 1.5x from one process to the next; alternating processes needs many rounds to tell 5 % apart, while two
codes in one process see the same speed. Each revision's ``taichi_leaf`` is taken from git (``git archive``),
renamed (``tl_a``, ``tl_b``) and imported beside the other; both share one Taichi runtime (CPU). Both start
from the same loaded spring: ``--state`` is a pickle of ``vehicle.loaded_content`` (written by
``benchmarks/road_step_counts.py --save-state``, or here, with revision B's code, when the file is missing); the
two revisions must read it (a State whose arrays changed between them does not). Each round restores every array
before each probe. Prints JSON: per part the medians of A and B (us a step; the search per call) and of B / A.
"""

import argparse
import importlib
import importlib.util
import io
import json
import pickle
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO / "meshes"
PARTS = ("elements", "contact", "search", "bodies", "nodes", "step")
LAYERS = ("fe", "leafspring", "ride", "diagnosis", "")   # subpackages; "" the top (revisions before the layers)


class _Done(Exception):
    pass


def export(rev, name, root):
    """Revision ``rev``'s taichi_leaf as package ``name`` under ``root`` (its imports of itself renamed)."""
    blob = subprocess.run(["git", "-C", str(REPO), "archive", rev, "taichi_leaf"], capture_output=True, check=True)
    with tarfile.open(fileobj=io.BytesIO(blob.stdout)) as tar:
        tar.extractall(root, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))   # 3.11.4+
    pkg = Path(root) / name
    (Path(root) / "taichi_leaf").rename(pkg)
    for p in pkg.rglob("*.py"):
        text = p.read_text()
        p.write_text(text.replace("import taichi_leaf\n", f"import {name} as taichi_leaf\n")
                     .replace("from taichi_leaf", f"from {name}"))


def module(name, mod):
    """Module ``mod`` of package ``name``: in the layer subpackage that holds it (taichi_leaf.fe.solver), or at
    the top in revisions before the layers (taichi_leaf.solver)."""
    for layer in LAYERS:
        where = f"{name}.{layer}.{mod}" if layer else f"{name}.{mod}"
        if importlib.util.find_spec(where.rsplit(".", 1)[0]) and importlib.util.find_spec(where):
            return importlib.import_module(where)
    raise ModuleNotFoundError(f"{mod} in {name}")


def road_state(name, state_file):
    """The road State of package ``name`` after 0.05 s of a class-B road from the loaded spring in state_file."""
    veh, road = module(name, "vehicle"), module(name, "road")
    with open(state_file, "rb") as fh:
        loaded = veh.loaded_from(*pickle.load(fh), state_file)
    got = []

    def grab(st, e):
        if st.time >= 0.05:
            got.append(st)
            raise _Done

    try:
        veh.road_run(loaded, road.Road("B", 20.0, 2.0, 1), fade=0.5, t_skip=1.0, progress=False, on_sample=grab)
    except _Done:
        pass
    return got[0]


def probes(name, st):
    import taichi as ti
    P = module(name, "profile")
    every = st.solver.contact_search_every
    return dict(     # (kernel run for n steps, n)
        elements=(lambda n: P._elements(st.pack, st.scatter, n), 2000),
        contact=(lambda n: P._contact(st.pack, st.scatter, ti.Vector([n, st.dt])), 2000),
        search=(lambda n: P._search(st.pack, st.scatter, n), max(1, 2000 // every)),
        bodies=(lambda n: P._bodies(st.pack, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])), 2000),
        nodes=(lambda n: P._fibres(st.pack, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])), 2000),
        step=(lambda n: st.advance(n), 2000))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev_a")
    ap.add_argument("rev_b")
    ap.add_argument("--state", help="loaded spring pickle (default: road_step_ab_MESH.pkl in the temp folder)")
    ap.add_argument("--mesh", choices=("study", "file"), default="study")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated probes of {PARTS}")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    parts = args.parts.split(",")
    state_file = args.state or str(Path(tempfile.gettempdir()) / f"road_step_ab_{args.mesh}.pkl")
    if not set(parts) <= set(PARTS) or args.rounds < 1:
        ap.error(f"--parts: choose from {PARTS}; --rounds >= 1")
    root = tempfile.mkdtemp(prefix="road_step_ab_")
    names = {"A": "tl_a", "B": "tl_b"}
    export(args.rev_a, names["A"], root)
    export(args.rev_b, names["B"], root)
    sys.path.insert(0, root)
    tl_a, tl_b = (importlib.import_module(n) for n in names.values())
    tl_a.init(arch="cpu")
    tl_b._initialised = tl_a._initialised        # one Taichi runtime for both
    if not Path(state_file).exists():
        study, spring, contact, lm, veh = (module("tl_b", m) for m in ("study", "spring", "contact", "linear_model",
                                                                         "vehicle"))
        leaves = spring.load_spring(MESHES / "default_7leaf.toml")
        if args.mesh == "study":
            leaves = study.remesh(leaves, study.ROAD_MESH)
        loaded = study.static_vehicle(leaves, contact.friction_preset("dry_clean"), lm.Vehicle(),
                                      study.road_solver(fibre_scaling_dt="auto"))
        with open(state_file, "wb") as fh:
            pickle.dump(veh.loaded_content(loaded), fh)
    import taichi as ti
    states = {k: road_state(n, state_file) for k, n in names.items()}
    saved = {k: {a: arr.to_numpy() for a, arr in st.arrays.items()} for k, st in states.items()}
    runs = {k: probes(names[k], st) for k, st in states.items()}
    times = {(k, p): [] for k in names for p in parts}
    def restore(k):
        for a, arr in saved[k].items():
            states[k].arrays[a].from_numpy(arr)

    for rnd in range(args.rounds):
        for k in names:
            for p in parts:
                fn, n = runs[k][p]
                if rnd == 0:            # compile outside the timing
                    restore(k)
                    fn(2)
                    ti.sync()
                restore(k)
                t0 = time.perf_counter()
                fn(n)
                ti.sync()
                times[(k, p)].append((time.perf_counter() - t0) / n * 1e6)
    out = {}
    for p in parts:
        ratio = [b / a for a, b in zip(times[("A", p)], times[("B", p)])]
        out[p] = dict(a_us=round(statistics.median(times[("A", p)]), 2), b_us=round(statistics.median(times[("B", p)]), 2),
                      ratio=round(statistics.median(ratio), 3), ratio_range=[round(min(ratio), 3), round(max(ratio), 3)])
    print(json.dumps(dict(rev_a=args.rev_a, rev_b=args.rev_b, rounds=args.rounds, parts=out), indent=1))


if __name__ == "__main__":
    main()
