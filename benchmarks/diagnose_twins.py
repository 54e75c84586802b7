"""Twin experiments of the diagnosis (taichi_leaf.diagnosis.diagnose) on the small springs: a table of every twin
(hidden effects, answer, parameters with 95 % intervals, gap before / after, noise floor vs the true
noise, forward runs, wall time), as README 'Diagnosis' shows it.

    PYTHONPATH=. python benchmarks/diagnose_twins.py [--only NAME ...] [--out DIR]
    PYTHONPATH=. python benchmarks/diagnose_twins.py --only road_friction road_tyre road_negative

Road twins (``road_*``): meshes/road_small_run.toml (20 hex8 in a light vehicle, 1 s of class-A road
sampled at 500 Hz, 200 Hz low-pass), two repeated records of one drive, white noise of 1 % of each
channel's RMS, both candidates for every twin.

Records: meshes/diagnose_small_run.toml (20 hex8, 40 Hz, 2 cycles: one calibrates, one is held out),
white noise of 0.2 % of each channel's range, 500 Hz sensor low-pass, two repeats of every stand run
(their spread is the noise floor). One Models pool serves all twins (shared preloads and runs).
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import taichi_leaf
from taichi_leaf.diagnosis import diagnose as dg

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "meshes" / "diagnose_small_run.toml"
ROAD_RUN = ROOT / "meshes" / "road_small_run.toml"
ROAD = ["interleaf_friction", "tyre_stiffness"]
ALL = ["interleaf_friction", "static_kinetic_friction", "leaf_clearance", "viscous_damping"]
TWO_AMPLITUDES = [dict(amplitude=0.001, frequency=40.0, offset=0.001), dict(amplitude=0.0003, frequency=40.0, offset=0.0003)]
DESIGN = "[diagnose.design]\namplitudes = [0.0003, 0.001, 0.003]\nfrequencies = [20.0, 40.0]\ncycles = 2\n"
TWINS = {   # name: (hidden effects, stand runs (None: the file's), candidates)
    "static_kinetic": ({"static_kinetic_friction": {"mu_s": 0.32, "mu_k": 0.12, "gamma": 30.0}}, TWO_AMPLITUDES,
                       ["interleaf_friction", "static_kinetic_friction"]),
    # the first twin again with the run its diagnosis proposes added (3 mm at 40 Hz): the workflow's next step
    "static_kinetic_next": ({"static_kinetic_friction": {"mu_s": 0.32, "mu_k": 0.12, "gamma": 30.0}},
                            TWO_AMPLITUDES + [dict(amplitude=0.003, frequency=40.0, offset=0.003)],
                            ["interleaf_friction", "static_kinetic_friction"]),
    "static_kinetic_2": ({"static_kinetic_friction": {"mu_s": 0.45, "mu_k": 0.25, "gamma": 80.0}}, TWO_AMPLITUDES,
                         ["interleaf_friction", "static_kinetic_friction"]),
    "friction_clearance": ({"interleaf_friction": {"mu": 0.3}, "leaf_clearance": {"clearance": 0.0015}}, None,
                           ["interleaf_friction", "leaf_clearance"]),
    "friction_damper": ({"interleaf_friction": {"mu": 0.15}, "viscous_damping": {"c": 1500.0}}, None, ALL),
    "decoy_damper": ({"viscous_damping": {"c": 900.0}}, None, ALL),
    "negative": ({}, None, ALL),
    "road_friction": ({"interleaf_friction": {"mu": 0.3}}, None, ROAD),
    "road_tyre": ({"tyre_stiffness": {"k_t": 3.3e6}}, None, ROAD),
    "road_negative": ({}, None, ROAD),
}


def run_file(tmp, candidates, road=False, design=False):
    """The twins' run file with these [diagnose] candidates (and ``design``: the stand runs DESIGN)."""
    run, spring = (ROAD_RUN, "road_small.toml") if road else (RUN, "diagnose_small.toml")
    p = Path(tmp) / f"run_{'road_' if road else ''}{'_'.join(c.split('_')[0] for c in candidates)}.toml"
    p.write_text(run.read_text().replace(f'"{spring}"', f'"{ROOT / "meshes" / spring}"')
                 + f"\n[diagnose]\ncandidates = {json.dumps(candidates)}\n" + (DESIGN if design else ""))
    return p


def row(name, hidden, r, truth, wall):
    h = "; ".join(f"{e} " + ", ".join(f"{k} = {v:g}" for k, v in p.items()) for e, p in hidden.items()) or "nothing"
    params = ", ".join(f"{k} = {v:.4g} [{r['intervals'][k][0]:.4g}, {r['intervals'][k][1]:.4g}]"
                       + ("" if r["identified"][k] else " (not identified)") for k, v in r["parameters"].items()) or "-"
    fl, fr = r["noise_floor"], r["forward_runs"]
    own = r["misfit"].get("noise_only", r["misfit"])
    steps = " / ".join(f"{e['effect']} {e['gap_before']:.4f} -> {e['gap_after']:.4f}" for e in r["effects"]) or "-"
    ind = f"; cannot separate {' and '.join(r['indistinct']['effects'])}" if r["indistinct"] else ""
    return (f"| {name}: {h} | {r['effect']}{ind} | {params} | {r['gap_before']:.4f} / {r['gap_after']:.4f} / "
            f"{fl['nrmse']:.4f} (true {truth['noise_nrmse']:.4f}); left {own['ratio']:.2f} x"
            + (f", with the model's scatter {r['model_scatter']['nrmse']:.4f} {r['misfit']['ratio']:.2f} x"
               if "noise_only" in r["misfit"] else "")
            + f"{' significant' if r['misfit']['significant'] else ''} | {steps} | "
            + (f"{fr['road_runs']} road runs + {fr['static_loads']} static loads + " if r["kind"] == "road" else
               f"{fr['stand_runs']} + ") + f"{fr['preloads']} | {wall:.0f} s |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=list(TWINS), choices=list(TWINS))
    ap.add_argument("--out", default=None, help="keep the twins' data and reports here")
    args = ap.parse_args()
    taichi_leaf.init(arch="cpu")
    root = Path(args.out or tempfile.mkdtemp(prefix="twins_"))
    root.mkdir(parents=True, exist_ok=True)
    models, rows = dg.Models(), []
    for name in args.only:
        hidden, runs, cands = TWINS[name]
        t0 = time.perf_counter()
        road = name.startswith("road_")
        folder, _ = dg.synthesize(run_file(root, cands, road, design=name.startswith("static_kinetic")),
                                  root / f"data_{name}", hidden,
                                  noise=0.01 if road else 0.002, seed=21, models=models, runs=runs, repeats=2)
        r = dg.diagnose(folder, root / f"out_{name}", models=models, progress=lambda s: None)
        truth = json.loads((folder / "truth.json").read_text())
        rows.append(row(name, hidden, r, truth, time.perf_counter() - t0))
        print(rows[-1], flush=True)
        if (r["profile"] or {}).get("design"):
            p = r["profile"]["design"][0]
            print(f"  {name}: to narrow {r['profile']['param']}: run {p['amplitude'] * 1e3:g} mm at {p['frequency']:g} Hz"
                  f" ({p['rms_difference_over_noise']:.2f} x the noise with the scatter; next "
                  + ", ".join(f"{d['amplitude'] * 1e3:g} mm {d['frequency']:g} Hz {d['rms_difference_over_noise']:.2f}"
                              for d in r["profile"]["design"][1:]) + ")", flush=True)
    print("\n| hidden | answer | parameters [95 % interval] | gap before / after / noise floor | effects in order "
          "(gap closed) | stand runs + preloads | wall |\n|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
