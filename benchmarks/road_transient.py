"""How long the start transient of a road record's model lasts (the diagnosis' [road] skip).

A road record starts mid-drive; the diagnosis' model starts at rest in its static equilibrium on the
record's first road height and fades the road in over [road] fade. This script drives the run file's
vehicle (default: the default spring's road diagnosis file) for --lead s on an ISO road before a record of
--duration s (the truth, as ``taichi-leaf synth`` makes it), then runs the model on the record's road_m for
each --fade, and prints the residual of the diagnosis' metric channels (Wk seat, band-limited body and axle,
each / its measured RMS) per --window s against the time since the record's start: the skip needed for the
transient to fall under a noise floor.

    PYTHONPATH=. python benchmarks/road_transient.py --lead 4 --duration 4 --fade 0.5 0
"""

import argparse
import dataclasses
import json
import time

import numpy as np

import taichi_leaf
from taichi_leaf.diagnosis import diagnose as dg
from taichi_leaf.diagnosis import effects as fx
from taichi_leaf.ride import comfort


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_file", nargs="?", default="meshes/diagnose_default_road_run.toml")
    ap.add_argument("--mu", type=float, default=0.3, help="the truth's (and the model's) constant friction")
    ap.add_argument("--lead", type=float, default=4.0, help="s the truth drives before its record")
    ap.add_argument("--duration", type=float, default=4.0, help="s of record")
    ap.add_argument("--fade", type=float, nargs="+", default=[0.5, 0.0], help="the model's fade-in(s), s")
    ap.add_argument("--window", type=float, default=0.25)
    ap.add_argument("--json", help="write the table here")
    a = ap.parse_args()
    taichi_leaf.init("cpu")
    rec = dg.load_record(a.run_file, read_data=False, road_run=True)
    variant = fx.apply("interleaf_friction", {"mu": a.mu}, rec.base)
    fs = rec.sample_rate or dg.ROAD_FS
    models = dg.Models()
    road = dataclasses.replace(rec.cfg["road"], duration=a.duration + a.lead)
    t0 = time.perf_counter()
    sig = models.get(rec, np.arange(int(round(road.duration * fs))) / fs, road=road).run(variant)
    keep = sig["time_s"] >= a.lead
    truth = {k: v[keep] - (a.lead if k == "time_s" else 0.0) for k, v in sig.items()}
    print(f"truth: {road.duration:g} s in {time.perf_counter() - t0:.0f} s", flush=True)
    rows, edges = {}, np.arange(0.0, a.duration - 1e-9, a.window)
    for fade in a.fade:
        r = dataclasses.replace(rec, cfg=dict(rec.cfg, fade=fade), data={"time_s": truth["time_s"],
                                                                          "road_m": truth["road_m"]})
        t0 = time.perf_counter()
        m = models.get(r, truth["time_s"]).channels(variant, filtered=False)
        print(f"model, fade {fade:g} s: {a.duration:g} s in {time.perf_counter() - t0:.0f} s", flush=True)
        per = []
        for c in dg.ROAD_CHANNELS:
            f = dg.metric_response(c)
            meas = comfort.filtered_signal(truth[c], fs, f)
            res = meas - comfort.filtered_signal(m[c], fs, f)
            scale = comfort.rms(meas)
            per.append([comfort.rms(res[(truth["time_s"] >= e) & (truth["time_s"] < e + a.window)]) / scale
                        for e in edges])
        rows[fade] = np.array(per)
    print(f"\nresidual / measured RMS per {a.window:g} s window (seat, body, axle; pooled)")
    print("t_s   " + "  ".join(f"fade {f:g}: seat   body   axle   pooled" for f in a.fade))
    for i, e in enumerate(edges):
        print(f"{e:4.2f}  " + "  ".join(" ".join(f"{x:6.4f}" for x in rows[f][:, i]) + f"  {np.sqrt(np.mean(rows[f][:, i] ** 2)):6.4f}"
                                        for f in a.fade))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"t_s": edges.tolist(), **{f"fade_{f:g}": rows[f].tolist() for f in a.fade}}, fh, indent=1)


if __name__ == "__main__":
    main()
