"""Amplitude sweep on the stand (taichi_leaf.ride.stand_sweep, ``taichi-leaf stand-sweep``; issue 12 item 2) on
meshes/stand_small.toml: +-0.1 and +-1 mm about 2 mm at 20 Hz (first mode ~300 Hz: quasi-static), the last of
2 cycles, frictionless and rusty_dry, and 0.1 s of class A road deflection. Figures printed with ``-s``."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.cli import main
from taichi_leaf.ride import stand_sweep

MESHES = Path(__file__).resolve().parents[1] / "meshes"


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    assert main(["stand-sweep", "--spring", str(MESHES / "stand_small.toml"), "--mesh", "file", "--amplitudes",
                 "1e-4", "1e-3", "--frictions", "none,rusty_dry", "--frequency", "20", "--offset", "2e-3",
                 "--random-s", "0.1", "--out", str(out)]) == 0
    rows = {(r["friction"], float(r["amplitude_m"])): {k: float(v) for k, v in r.items() if k != "friction" and v}
            for r in _rows(out / "sweep.csv")}
    return out, rows, json.loads((out / "sweep.json").read_text()), _rows(out / "random.csv")


def test_frictionless_stiffness_is_amplitude_independent_and_lossless(swept):
    _, rows, meta, _ = swept
    small, large = rows[("none", 1e-4)], rows[("none", 1e-3)]
    print(f"\nstand_small mu 0: dynamic stiffness {small['dynamic_stiffness_N_m']:.5g} / "
          f"{large['dynamic_stiffness_N_m']:.5g} N/m at +-0.1 / 1 mm, loss factor {small['loss_factor']:.2g} / "
          f"{large['loss_factor']:.2g}, after reversal {small['reversal_stiffness_N_m']:.4g} / "
          f"{large['reversal_stiffness_N_m']:.4g} N/m; beam theory {meta['references']['rate_stepped_stack_N_m']:.4g} "
          f"(tip contact {meta['references']['rate_tip_contact_N_m']:.4g}), "
          f"bonded {meta['references']['rate_bonded_N_m']:.4g}")
    # Issue's 1 %: without friction the stack is linear elastic up to the geometry (+-1 mm on a 0.3 m span).
    assert small["dynamic_stiffness_N_m"] == pytest.approx(large["dynamic_stiffness_N_m"], rel=0.01)
    # Loss factor ~0: only the contact's viscous normal damping dissipates (7e-4 measured at 1 mm), and the
    # fit sees the ramp's ringing; 0.005 is a twentieth of rusty_dry's at 1 mm.
    assert abs(small["loss_factor"]) < 0.005 and abs(large["loss_factor"]) < 0.005
    # Near a reversal the frictionless loop is the rate itself: within the 1 % (the record is a mean
    # over each sample interval, so the contact's kHz chatter no longer aliases into it; point samples, the
    # record before, read 3.36e6 / 2.78e6 / 2.95e6 at 200 / 1000 / 5000 samples a cycle, +-14 %, and the box-car
    # means 2.936e6 / 2.932e6 / 2.937e6).
    for r in (small, large):
        assert r["reversal_stiffness_N_m"] == pytest.approx(r["dynamic_stiffness_N_m"], rel=0.01)


def test_friction_stiffness_falls_loop_grows_and_lock_up_lies_between_frictionless_and_bonded(swept):
    out, rows, meta, _ = swept
    small, large = rows[("rusty_dry", 1e-4)], rows[("rusty_dry", 1e-3)]
    k_free, k_bonded = meta["references"]["frictionless_dynamic_N_m"], meta["references"]["rate_bonded_N_m"]
    b = meta["breakaway"]["rusty_dry"]
    print(f"\nstand_small rusty_dry: dynamic stiffness {small['dynamic_stiffness_N_m']:.4g} / "
          f"{large['dynamic_stiffness_N_m']:.4g} N/m, loop area {small['loop_area_J']:.3g} / "
          f"{large['loop_area_J']:.4g} J, "
          f"loss factor {small['loss_factor']:.3g} / {large['loss_factor']:.3g} at +-0.1 / 1 mm; smallest amplitude "
          f"{b['small_over_free']:.2f} x frictionless, {b['small_over_bonded']:.2f} x bonded; breaks loose at "
          f"{b['amplitude_m']}")
    # The leaves stick after each reversal and slip once the shear reaches mu N, a fixed force: the slipping
    # share of the stroke, and with it the softening and the friction work, grows with the amplitude.
    assert small["dynamic_stiffness_N_m"] > large["dynamic_stiffness_N_m"]
    assert large["loop_area_J"] > small["loop_area_J"] and large["loss_factor"] > small["loss_factor"]
    # Locked at the smallest amplitude: stiffer than the frictionless stack, softer than the bonded one
    # (shear passes only where the leaves press on each other).
    assert k_free < small["dynamic_stiffness_N_m"] < k_bonded
    assert b["small_over_free"] == pytest.approx(small["dynamic_stiffness_N_m"] / k_free)
    # The break-loose amplitude lies inside the swept range.
    assert 1e-4 < b["amplitude_m"] < 1e-3
    assert (out / "fig_stand_sweep.png").stat().st_size > 10_000


def test_random_road_input_runs_per_friction(swept):
    _, rows, _, rand = swept
    r = {x["friction"]: {k: float(v) for k, v in x.items() if k not in ("friction", "road_class")} for x in rand}
    print(f"\nstand_small class A deflection (rms {1e3 * r['none']['deflection_rms_m']:.3g} mm): equivalent stiffness "
          f"{r['none']['equivalent_stiffness_N_m']:.4g} (mu 0) / {r['rusty_dry']['equivalent_stiffness_N_m']:.4g} N/m "
          f"(rusty_dry), friction power {r['rusty_dry']['friction_power_W']:.3g} W")
    assert set(r) == {"none", "rusty_dry"} and r["none"]["deflection_rms_m"] == r["rusty_dry"]["deflection_rms_m"] > 0
    assert r["none"]["friction_power_W"] == 0.0 < r["rusty_dry"]["friction_power_W"]
    assert r["rusty_dry"]["equivalent_stiffness_N_m"] > r["none"]["equivalent_stiffness_N_m"]


def test_break_loose_interpolates_in_log_amplitude_and_road_deflection_has_the_class_spectrum():
    # half-way between 4 (smallest amplitude) and 2 (frictionless) is 3: reached half-way (in log) from 1 to 100
    assert stand_sweep.break_loose([1.0, 100.0], [4.0, 2.0], 2.0) == pytest.approx(10.0)
    assert stand_sweep.break_loose([1.0, 100.0], [4.0, 3.5], 2.0) is None
    t, d = stand_sweep.road_deflection("A", duration=2.0)
    t4, d4 = stand_sweep.road_deflection("C", duration=2.0)
    # ISO 8608: each class up quadruples the PSD, a linear model's response doubles per class: C = 4 x A.
    assert np.std(d4) == pytest.approx(4 * np.std(d), rel=1e-9) and t[0] == 0.0 and len(t) == 2000


def test_stand_sweep_bad_input_is_named(tmp_path, capsys):
    assert main(["stand-sweep", "--frictions", "none,rusy", "--out", str(tmp_path / "x")]) == 2
    assert "--frictions" in capsys.readouterr().err
    assert main(["stand-sweep", "--frequency", "1e5", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--frequency 100000: a cycle must span 200 time steps" in err and not (tmp_path / "x").exists()
