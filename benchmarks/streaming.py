"""Cost of streaming the records and of checkpoints in a road run (issue 15: under 3 % of its wall time).

The small stand spring (meshes/stand_small.toml, one element through the thickness) under a light vehicle
(body 300 kg), class B at 20 m/s: preload and static load once, then the same road run alternately without
files (records in memory, no checkpoints) and with them (signals.csv, energy.csv and stress.csv streamed, a
checkpoint every --checkpoint-every s of wall time), --repeats runs each: the medians of their wall and CPU
times, and the time spent inside the file and checkpoint code measured directly (timers around the rows
streamed, the files written and read back at the end and the checkpoints), which the noise of a shared
machine does not blur.

    python benchmarks/streaming.py [--duration 2] [--repeats 5] [--checkpoint-every 30]
"""

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import taichi_leaf
from taichi_leaf import checkpoint, io
from taichi_leaf.fe.solver import State
from taichi_leaf.ride.study import load_road_run, static_vehicle
from taichi_leaf.ride.vehicle import road_run

MESHES = Path(__file__).resolve().parents[1] / "meshes"
RUN = MESHES / "stand_small_road_run.toml"          # its [road] duration replaced by --duration
# the file and checkpoint code: streamed rows, the files written and read back at the end, checkpoints
TIMED = ((io.CSVAppender, "append"), (io.CSVAppender, "extend"), (io.CSVAppender, "flush"), (io, "write_csv"),
         (io, "read_csv"), (io.VTUSeries, "write"), (State, "checkpoint"), (checkpoint.Checkpoints, "write"))
CHECKPOINTS = ("State.checkpoint", "Checkpoints.write")


def timers():
    """Wrap the TIMED functions: the wall time spent in them (outermost calls only) goes into the returned
    dict, per function."""
    spent, depth = {}, [0]
    for owner, name in TIMED:
        def timed(*args, _f=getattr(owner, name), _key=f"{owner.__name__}.{name}", **kw):
            depth[0] += 1
            t0 = time.perf_counter()
            try:
                return _f(*args, **kw)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    spent[_key] = spent.get(_key, 0.0) + time.perf_counter() - t0
        setattr(owner, name, timed)
    return spent


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="s of road")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--checkpoint-every", type=float, default=checkpoint.EVERY_S, help="s of wall time")
    args = ap.parse_args()
    taichi_leaf.init("cpu")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spring = (MESHES / "stand_small.toml").as_posix()
        (tmp / "road.toml").write_text(RUN.read_text().replace('"stand_small.toml"', f'"{spring}"').replace(
            "duration = 1.3", f"duration = {args.duration}"))
        cfg = load_road_run(tmp / "road.toml")
        loaded = static_vehicle(cfg["spring"], cfg["friction"], cfg["vehicle"], cfg["solver"])
        spent = timers()
        walls, cpus = {"without": [], "with": []}, {"without": [], "with": []}
        files_s, checkpoints = [], []
        for k in range(args.repeats):
            for mode in ("without", "with") if k % 2 == 0 else ("with", "without"):     # no order effect
                out = tmp / f"{mode}{k}" if mode == "with" else None
                ck = checkpoint.Checkpoints(out, "bench", args.checkpoint_every) if out else None
                written = [0]
                if ck:
                    write = ck.write

                    def counted(**parts):
                        written[0] += 1
                        write(**parts)
                    ck.write = counted
                spent.clear()
                t0, c0 = time.perf_counter(), time.process_time()
                road_run(loaded, cfg["road"], out_dir=out, fade=cfg["fade"], t_skip=cfg["skip"], progress=False,
                         checkpoints=ck)
                walls[mode].append(time.perf_counter() - t0)
                cpus[mode].append(time.process_time() - c0)
                if out:
                    files_s.append(dict(spent))
                    checkpoints.append(written[0])
    med = {m: statistics.median(w) for m, w in walls.items()}
    cpu = {m: statistics.median(c) for m, c in cpus.items()}
    files = statistics.median(sum(v for k, v in s.items() if k not in CHECKPOINTS) for s in files_s)
    ck_s = statistics.median(sum(s.get(k, 0.0) for k in CHECKPOINTS) for s in files_s)
    per_ck = ck_s / max(1, statistics.median(checkpoints))
    res = dict(duration_s=args.duration, repeats=args.repeats, wall_without_s=walls["without"],
               wall_with_s=walls["with"], median_wall_without_s=med["without"], median_wall_with_s=med["with"],
               wall_change_percent=100 * (med["with"] / med["without"] - 1),
               paired_wall_change_percent=100 * statistics.median(w / o - 1 for w, o in zip(walls["with"],
                                                                                        walls["without"])),
               median_cpu_without_s=cpu["without"],
               median_cpu_with_s=cpu["with"], cpu_change_percent=100 * (cpu["with"] / cpu["without"] - 1),
               files_s=files, files_share_percent=100 * files / med["with"],
               checkpoints_per_run=statistics.median(checkpoints), checkpoint_s=per_ck,
               checkpoints_share_percent=100 * ck_s / med["with"],
               checkpoint_share_at_default_percent=100 * per_ck / checkpoint.EVERY_S)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
