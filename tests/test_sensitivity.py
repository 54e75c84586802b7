"""What carries the friction effect (issue 12, item 3): the sensitivity sweep's factors, checks and T
definitions (no FE), and one `taichi-leaf sensitivity` run on the small spring against the plain study."""

import csv
import inspect
import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.ride import sensitivity as sens

MESHES = Path(__file__).resolve().parents[1] / "meshes"
SMALL = str(MESHES / "stand_small.toml")
# the small spring's shortest road runs the metrics take, mass-scaled: a test of the command, not of the physics
ROAD = ["--classes", "A", "--duration", "1.0", "--fade", "0.05", "--skip", "0", "--mass-scaling-dt", "1e-5"]


def test_baselines_are_the_study_defaults():
    from taichi_leaf.fe.contact import DEFAULT_GAMMA, friction_preset
    from taichi_leaf.leafspring.stages import preload
    from taichi_leaf.ride.study import ROAD_MESH

    p = inspect.signature(preload).parameters
    f = sens.factors(ROAD_MESH["element_length"])
    assert f["penalty_scale"].baseline == p["penalty_scale"].default
    assert f["damping_percent"].baseline == p["damping_percent"].default
    assert f["gamma"].baseline == DEFAULT_GAMMA == friction_preset("rusty_dry").gamma
    assert f["element_length"].baseline == ROAD_MESH["element_length"] and f["clearance"].baseline == 0.0


def test_t_definitions_against_analytic_ratios():
    """body = k axle: every definition on the body gives k (linear, same shape; round-off 1e-12). axle = 5 Hz +
    100 Hz sines of equal amplitude, body = the 5 Hz one: eq. (4) gives 1/sqrt(2), the 20 Hz low-pass ~1 (its
    4th-order gain at 100 Hz is (20/100)^4 = 1.6e-3: 2e-3 with the ends of a 4 s record)."""
    t = np.arange(0, 4.0, 1e-3)
    axle = np.sin(2 * np.pi * 3 * t) + 0.3 * np.sin(2 * np.pi * 40 * t)
    sig = dict(time_s=t, acc_axle=axle, acc_body=0.37 * axle, acc_seat=0.5 * axle)
    for name in ("body_axle", "lowpass_20hz", "wk_weighted"):
        assert sens.T_DEFINITIONS[name](sig) == pytest.approx(0.37, rel=1e-12)
    assert sens.T_DEFINITIONS["seat_axle"](sig) == pytest.approx(0.5, rel=1e-12)
    low, high = np.sin(2 * np.pi * 5 * t), np.sin(2 * np.pi * 100 * t)
    sig = dict(time_s=t, acc_axle=low + high, acc_body=low)
    assert sens.T_DEFINITIONS["body_axle"](sig) == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    assert sens.T_DEFINITIONS["lowpass_20hz"](sig) == pytest.approx(1.0, abs=2e-3)
    # the paper's -26 % T with a body RMS 5 % up needs the axle (1.05 / 0.74 - 1) = +41.9 % up
    assert sens.required_axle_change(5.0, -26.0) == pytest.approx(100 * (1.05 / 0.74 - 1), rel=1e-12)


def _rows(variant, seeds, values):
    """Synthetic sweep rows of one variant: values[surface] = per seed (A(8), T); RMS channels = A(8)."""
    out = []
    for s in sens.PAIR:
        for seed, (a8, t) in zip(seeds, values[s]):
            out.append(dict(variant=variant, surface_condition=s, road_class="A", seed=seed, case=f"{variant}_{s}_{seed}",
                            A8_m_s2=a8, T_percent=t, rms_axle_m_s2=a8, rms_body_m_s2=a8, rms_seat_m_s2=a8))
    return out


def test_effects_over_seeds_are_per_road_differences_with_t_intervals():
    """Three road seeds: each road scales both surfaces of both variants alike (the road's common part), so
    every paired difference is the same on every road and the effect's interval is [e, e] up to round-off; a
    per-road scatter of the variant's rusty value gives the hand-computed Student-t interval t(0.975, 2) s /
    sqrt(3) (scipy), and one seed gives no interval (NaN, not 0)."""
    from scipy.stats import t as student

    seeds, road = (1, 2, 3), (1.0, 1.7, 0.6)
    base = _rows(sens.BASE, seeds, {"rusty_dry": [(1.2 * r, 30 * r) for r in road],
                                    "graphite_grease": [(1.0 * r, 20 * r) for r in road]})
    lvl = _rows("gamma_0", seeds, {"rusty_dry": [(1.32 * r, 33 * r) for r in road],
                                   "graphite_grease": [(1.0 * r, 20 * r) for r in road]})
    keys = {("gamma", 0.0): "gamma_0"}
    rows = sens.table(base + lvl, {"gamma": (0.0,)}, keys, None, 0.0, {"element_length": 0.06})
    a8 = next(r for r in rows if r["metric"] == "A(8)")
    assert a8["n_seeds"] == 3 and a8["seeds"] == "1 2 3"
    assert a8["baseline_percent"] == pytest.approx(20.0, rel=1e-12) and a8["difference_percent"] == pytest.approx(32.0, rel=1e-12)
    assert a8["effect_points"] == pytest.approx(12.0, rel=1e-12)
    assert a8["effect_ci95_high"] - a8["effect_ci95_low"] == pytest.approx(0.0, abs=1e-9) and a8["effect_significant"]
    t_row = next(r for r in rows if r["metric"] == "T")
    assert t_row["effect_points"] == pytest.approx(100 * (33 / 20 - 1) - 50.0, rel=1e-12)

    scatter = (1.30, 1.36, 1.31)
    lvl = _rows("gamma_0", seeds, {"rusty_dry": [(k * r, 33 * r) for k, r in zip(scatter, road)],
                                   "graphite_grease": [(1.0 * r, 20 * r) for r in road]})
    a8 = next(r for r in sens.table(base + lvl, {"gamma": (0.0,)}, keys, None, 0.0, {"element_length": 0.06})
              if r["metric"] == "A(8)")
    e = [100 * (k - 1) - 20.0 for k in scatter]
    half = student.ppf(0.975, 2) * np.std(e, ddof=1) / math.sqrt(3)
    assert a8["effect_points"] == pytest.approx(np.mean(e), rel=1e-12)
    assert a8["effect_ci95_low"] == pytest.approx(np.mean(e) - half, rel=1e-12)
    assert a8["effect_ci95_high"] == pytest.approx(np.mean(e) + half, rel=1e-12)
    assert a8["effect_significant"] == bool(np.mean(e) - half > 0)

    one = sens.table([r for r in base + lvl if r["seed"] == 2], {"gamma": (0.0,)}, keys, None, 0.0,
                     {"element_length": 0.06})
    a8 = next(r for r in one if r["metric"] == "A(8)")
    assert a8["n_seeds"] == 1 and a8["effect_points"] == pytest.approx(e[1], rel=1e-12)
    assert math.isnan(a8["effect_ci95_low"]) and a8["effect_significant"] is None


def test_mesh_levels_are_the_study_the_file_and_a_wider_mesh():
    """`mesh` levels by name: file = the spring file's own [mesh] divisions, width3 = the study mesh with three
    elements across; the baseline (study) shares the baseline's runs; an unknown name is refused."""
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.study import ROAD_MESH, remesh

    raw = load_spring(SMALL)
    f = sens.factors()["mesh"]
    assert f.baseline == "study" and not f.post and sens.variant_of(f, "study") == {}
    assert sens.mesh_of("file", raw, ROAD_MESH) == dict(element_length=raw.element_length,
                                                        through_thickness=raw.n_thickness, across_width=raw.n_width)
    assert sens.mesh_of("width3", raw, ROAD_MESH) == dict(ROAD_MESH, across_width=3)
    assert sens.variant_key(sens.variant_of(f, "file")) == "mesh_file"
    sw, keys = sens.sweep_of(SMALL, {"mesh": ("file",)}, ("A",), (1, 2), 1.0, ROAD_MESH, 0.05, 0.0, (1e-5, None))
    assert sw.setups["mesh_file__rusty_dry"]["mesh"] == sens.mesh_of("file", raw, ROAD_MESH)
    assert sw.setups["base__rusty_dry"]["mesh"] == ROAD_MESH
    assert {c.key for c in sw.cases} >= {"mesh_file__rusty_dry_A_s1", "base__graphite_grease_A_s2"}
    with pytest.raises(ValueError, match=r"--meshes 'coarse': unknown level; known: study, file, width3"):
        sens.plan({"mesh": ["coarse"]}, remesh(raw, ROAD_MESH), ROAD_MESH)


def test_bad_levels_are_refused_naming_the_option(tmp_path, capsys):
    from taichi_leaf.cli import main
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.study import ROAD_MESH, remesh

    spring = remesh(load_spring(SMALL), ROAD_MESH)
    for levels, match in (({"stiffness": ["1"]}, r"--factors: unknown factor\(s\) stiffness"),
                          ({"penalty_scale": ["0"]}, r"--penalty-scale 0: .* must be > 0"),
                          ({"damping_percent": ["120"]}, r"--damping-percent 120: .* <= 100"),
                          ({"gamma": ["-1"]}, r"--gamma -1: .* must be >= 0"),
                          ({"gamma": ["fast"]}, r"--gamma 'fast': not a number"),
                          ({"clearance": ["0.05"]}, r"--clearance 0.05: .*exceeds the free arc height of leaf 2"),
                          ({"element_length": ["0"]}, r"--element-length 0: .* must be > 0"),
                          ({"T_definition": ["peak"]}, r"--t-definitions 'peak': unknown T definition")):
        with pytest.raises(ValueError, match=match):
            sens.plan(levels, spring, ROAD_MESH)
    base = ["sensitivity", "--spring", SMALL] + ROAD
    for k, extra in enumerate((["--factors", "gamma,stiffness"], ["--factors", "penalty_scale", "--penalty-scale", "0"],
                               ["--factors", "damping_percent", "--damping-percent", "0,101"],
                               ["--factors", "clearance", "--clearance", "1"], ["--classes", "Z"])):
        assert main(base + extra + ["--out", str(tmp_path / str(k))]) == 2
    assert not any((tmp_path / str(k) / "results").exists() for k in range(5))
    capsys.readouterr()
    assert main(["sensitivity", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: A,C)" in text and "(default: 0.025,0.4)" in text and "fig_tornado.png" in text


def test_cli_sensitivity_baseline_is_the_study(dask_client, tmp_path):
    """`taichi-leaf sensitivity` on stand_small (rusty vs graphite, class A, two 1 s roads: seeds 1 and 2) with
    every run factor at its baseline value (they share the baseline's runs: effect 0 exactly, interval [0, 0])
    and two other T definitions (from the baseline's signals, no runs); then the plain study of the same pair
    and roads: the baseline's setups and case parameters are the study's, and its differences equal the study's
    paired ones exactly (same code path, same numbers: the serial cases are deterministic)."""
    from taichi_leaf.cli import main
    from taichi_leaf.ride.study import study
    from taichi_leaf.ride.study_stats import paired

    out = tmp_path / "sens"
    addr = ["--scheduler", dask_client.scheduler.address]
    assert main(["sensitivity", "--spring", SMALL] + ROAD + addr + [
        "--out", str(out), "--gamma", "20", "--penalty-scale", "0.1", "--damping-percent", "10", "--clearance", "0",
        "--element-length", "0.06", "--meshes", "study", "--t-definitions", "body_axle,seat_axle,lowpass_20hz",
        "--seeds", "2", "--factors", "gamma,penalty_scale,damping_percent,clearance,element_length,mesh,T_definition"]) == 0
    rep = json.loads((out / "sensitivity.json").read_text())
    rows = rep["rows"]
    runs = {r["factor"] for r in rows} - {"T_definition"}
    assert runs == {"gamma", "penalty_scale", "damping_percent", "clearance", "element_length", "mesh"}
    assert all(r["effect_points"] == 0.0 and r["effect_ci95_low"] == r["effect_ci95_high"] == 0.0
               and r["variant"] == "base" and r["n_seeds"] == 2 for r in rows if r["factor"] in runs)
    assert len(list((out / "results").glob("*.json"))) == 4          # the baseline's four roads, nothing else
    t_def = {r["level"]: r for r in rows if r["factor"] == "T_definition"}
    assert t_def["body_axle"]["effect_points"] == 0.0 and t_def["seat_axle"]["effect_points"] != 0.0
    assert (out / "fig_tornado.png").stat().st_size > 10_000 and "| T_definition | seat_axle" in \
        (out / "sensitivity.md").read_text()

    s_out = tmp_path / "study"
    study(SMALL, s_out, duration=1.0, fade=0.05, skip=0.0, frictions=sens.PAIR, classes=("A",), mass_scaling_dt=1e-5,
          scheduler=dask_client.scheduler.address, progress=False, seeds=2)
    mine, theirs = (json.loads((o / "sweep.json").read_text())["content"] for o in (out, s_out))
    for s in sens.PAIR:
        assert mine["setups"][f"base__{s}"] == theirs["setups"][s]
        for seed in (1, 2):
            a, b = mine["cases"][f"base__{s}_A_s{seed}"]["params"], theirs["cases"][f"{s}_A_s{seed}"]["params"]
            assert {k: v for k, v in a.items() if k != "tags"} == {k: v for k, v in b.items() if k != "tags"}
    ref = {p["metric"]: p["mean_percent"] for p in paired(json.loads((s_out / "study.json").read_text())["rows"], {})
           if p["pair"] == "rusty_dry vs graphite_grease"}
    assert len(ref) == 5
    for r in rows:
        if r["factor"] != "T_definition" or r["level"] == "body_axle":
            assert r["baseline_percent"] == ref[r["metric"]] and r["difference_percent"] == ref[r["metric"]]
    with open(out / "sensitivity.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)
