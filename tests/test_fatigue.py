"""Fatigue (taichi_leaf.ride.fatigue): rainflow against ASTM E1049, Miner damage against closed forms, life scaling,
the S-N curve of spring files and the errors of ``taichi-leaf fatigue``. No kernels: fast."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf import cli
from taichi_leaf.io import write_csv
from taichi_leaf.leafspring.spring import SNCurve, load_spring
from taichi_leaf.ride import fatigue

SMALL = Path(__file__).parents[1] / "meshes" / "small_2leaf.toml"
CURVE = SNCurve()                                   # the default: 51CrV4, Basquin sigma_f' 2005.68 MPa, b = -0.082


def test_rainflow_of_the_astm_e1049_example():
    """ASTM E1049-85 (2011) Fig. 6 history and its rainflow table (section 5.4.4, Table 4): ranges 3, 4, 6, 8, 9
    counted 0.5, 1.5, 0.5, 1.0, 0.5 times."""
    ranges, means, counts = fatigue.rainflow_cycles([-2, 1, -3, 5, -1, 3, -4, 4, -2])
    table = {r: counts[ranges == r].sum() for r in np.unique(ranges)}
    assert table == {3: 0.5, 4: 1.5, 6: 0.5, 8: 1.0, 9: 0.5}


def _sine(mean, amplitude, periods, per=64):
    """mean + amplitude cos(2 pi t) for ``periods`` periods of 1 s, sampled on its peaks and troughs."""
    t = np.arange(periods * per + 1) / per
    return t, mean + amplitude * np.cos(2 * np.pi * t)


@pytest.mark.parametrize("mean_stress", ["swt", "goodman"])
def test_constant_amplitude_gives_one_cycle_per_period_and_damage_n_over_N(mean_stress):
    curve = dataclasses.replace(CURVE, mean_stress=mean_stress, ultimate_strength=1.8e9)
    mean, amp, n = 300e6, 150e6, 37
    t, s = _sine(mean, amp, n)
    ranges, means, counts = fatigue.rainflow_cycles(s)
    assert counts.sum() == n and np.allclose(ranges, 2 * amp, rtol=1e-12) and np.allclose(means, mean, atol=1e-3)
    sar = np.sqrt((mean + amp) * amp) if mean_stress == "swt" else amp / (1 - mean / 1.8e9)
    N = 0.5 * (sar / curve.strength_coefficient) ** (-1 / curve.exponent)
    damage, cycles = fatigue.miner_damage(s, curve)
    assert cycles == n and damage == pytest.approx(n / N, rel=1e-12)


def test_mean_stress_corrections_at_their_limits():
    """SWT: no damage when the cycle stays in compression; Goodman: compressive means take no credit, a
    mean at the ultimate strength fails at once."""
    swt = CURVE
    goodman = dataclasses.replace(CURVE, mean_stress="goodman", ultimate_strength=1.6e9)
    assert fatigue.equivalent_amplitude([100e6], [-300e6], swt)[0] == 0
    assert fatigue.equivalent_amplitude([200e6], [0.0], swt)[0] == pytest.approx(100e6)   # R = -1: sigma_a
    assert fatigue.equivalent_amplitude([200e6], [-300e6], goodman)[0] == pytest.approx(100e6)
    assert fatigue.equivalent_amplitude([200e6], [1.6e9], goodman)[0] == np.inf


def test_life_falls_with_strength_and_damage_scales_with_exposure():
    t, s = _sine(400e6, 120e6, 20)
    base = fatigue.life(t, s, CURVE, speed_m_s=20.0, exposure_h=8.0)
    weak = fatigue.life(t, s, dataclasses.replace(CURVE, strength_coefficient=0.9 * CURVE.strength_coefficient), 20.0)
    assert weak["life_km"] < base["life_km"]
    # Basquin: N ~ sigma_f'^(1/b), so a 10 % weaker curve divides the life by 0.9^(-1/b)
    assert base["life_km"] / weak["life_km"] == pytest.approx(0.9 ** (-1 / CURVE.exponent), rel=1e-9)
    double = fatigue.life(t, s, CURVE, 20.0, exposure_h=16.0)
    assert double["damage_exposure"] == pytest.approx(2 * base["damage_exposure"])
    t2, s2 = _sine(400e6, 120e6, 40)                 # twice the record: twice the damage, same rate and life
    long = fatigue.life(t2, s2, CURVE, 20.0)
    assert long["damage"] == pytest.approx(2 * base["damage"], rel=1e-12)
    assert long["damage_per_hour"] == pytest.approx(base["damage_per_hour"], rel=1e-12)
    assert base["life_km"] == pytest.approx(base["life_h"] * 20.0 * 3.6)


@pytest.mark.parametrize("table, key", [("exponent = -0.082", "exponent"),
                                        ("strength_coefficient = 0", "strength_coefficient"),
                                        ('mean_stress = "goodman"', "ultimate_strength"),
                                        ('mean_stress = "walker"', "mean_stress")])
def test_bad_sn_curve_in_the_spring_file_is_named(tmp_path, table, key):
    src = SMALL.read_text()
    values = {"strength_coefficient": "1.9e9", "exponent": "0.09"}
    k, _, v = table.partition(" = ")
    values[k] = v
    spring = tmp_path / "s.toml"
    spring.write_text(src + "\n[fatigue]\n" + "".join(f"{a} = {b}\n" for a, b in values.items()))
    with pytest.raises(ValueError, match=rf"s.toml, line \d+: \[fatigue\]: {key}"):
        load_spring(spring)


def test_spring_file_fatigue_table_is_read(tmp_path):
    assert load_spring(SMALL).fatigue == SNCurve()    # no [fatigue] table: the default curve
    spring = tmp_path / "s.toml"
    spring.write_text(SMALL.read_text() + '\n[fatigue]\nstrength_coefficient = 1.9e9\nexponent = 0.09\n'
                      'mean_stress = "goodman"\nultimate_strength = 1.7e9\nsource = "test"\n')
    assert load_spring(spring).fatigue == SNCurve(1.9e9, 0.09, "goodman", 1.7e9, "test")


def _road_dir(tmp_path, with_stress=True, with_curve=True):
    """A road run folder as road_run writes it (report.json, stress.csv) with one hot spot, element 12."""
    t, s = _sine(350e6, 100e6, 10)
    report = dict(road=dict(road_class="B", speed_m_s=20.0, duration_s=10.0), t_skip_s=1.0, friction="dry_clean",
                  stress=dict(hot_spots=[dict(element=12, leaf=3, x_m=-0.08, reason="leaf peak")]))
    if with_curve:
        report["sn_curve"] = dataclasses.asdict(CURVE)
    (tmp_path / "report.json").write_text(json.dumps(report))
    if with_stress:
        write_csv(tmp_path / "stress.csv", dict(time_s=t, e12_top_sxx_MPa=-s / 1e6, e12_top_vm_MPa=s / 1e6,
                                                 e12_bottom_sxx_MPa=s / 1e6, e12_bottom_vm_MPa=s / 1e6))
    return tmp_path


def test_fatigue_command_on_a_road_run_folder(tmp_path, capsys):
    run = _road_dir(tmp_path)
    assert cli.main(["fatigue", str(run)]) == 0
    r = json.loads((run / "fatigue.json").read_text())
    assert r["worst"]["element"] == 12 and r["worst"]["face"] == "bottom" and r["worst"]["leaf"] == 3
    t, s = _sine(350e6, 100e6, 10)
    keep = t >= 1.0                                    # after the run's t_skip, like the comfort metrics
    assert r["worst"]["damage"] == pytest.approx(fatigue.miner_damage(s[keep], CURVE)[0], rel=1e-9)
    assert "worst: element 12 bottom" in capsys.readouterr().out


@pytest.mark.parametrize("case, message", [
    ("no_stress", "no stress.csv: this road run recorded no stress histories"),
    ("no_curve", "no S-N curve"),
    ("element", "element 99 has no stress history; recorded hot spots: 12"),
    ("bad_curve", "'sn_curve'.*exponent"),
])
def test_fatigue_command_errors_name_the_problem(tmp_path, capsys, case, message):
    run = _road_dir(tmp_path, with_stress=case != "no_stress", with_curve=case != "no_curve")
    if case == "bad_curve":
        report = json.loads((run / "report.json").read_text())
        report["sn_curve"]["exponent"] = -0.1
        (run / "report.json").write_text(json.dumps(report))
    argv = ["fatigue", str(run)] + (["--element", "99"] if case == "element" else [])
    assert cli.main(argv) == 2
    assert re.search(message, capsys.readouterr().err)


def test_fatigue_table_of_a_study_folder(tmp_path, capsys):
    """`taichi-leaf fatigue STUDY_DIR`: each case's worst hot spot in fatigue_table.csv / .md; twice the
    amplitude about the same mean divides the life by the SWT amplitudes' ratio to the power 1/b."""
    for case, scale in (("dry_clean_A", 1.0), ("dry_clean_C", 2.0)):
        run = tmp_path / "cases" / case
        run.mkdir(parents=True)
        _road_dir(run)
        report = json.loads((run / "report.json").read_text())
        report["road"]["road_class"] = case[-1]
        (run / "report.json").write_text(json.dumps(report))
        t, s = _sine(350e6, 100e6 * scale, 10)
        write_csv(run / "stress.csv", dict(time_s=t, e12_top_sxx_MPa=-s / 1e6, e12_top_vm_MPa=s / 1e6,
                                            e12_bottom_sxx_MPa=s / 1e6, e12_bottom_vm_MPa=s / 1e6))
    assert cli.main(["fatigue", str(tmp_path)]) == 0
    rows = read_csv_rows(tmp_path / "fatigue_table.csv")
    assert [r["road_class"] for r in rows] == ["A", "C"] and {r["face"] for r in rows} == {"bottom"}
    swt = [np.sqrt((350e6 + a) * a) for a in (100e6, 200e6)]
    assert float(rows[0]["life_km"]) / float(rows[1]["life_km"]) == pytest.approx(
        (swt[1] / swt[0]) ** (1 / CURVE.exponent), rel=1e-6)
    assert "| dry_clean | C | 12 | 3 | bottom |" in (tmp_path / "fatigue_table.md").read_text()
    with pytest.raises(ValueError, match="not a study folder"):
        fatigue.study_fatigue(tmp_path / "cases" / "dry_clean_A")


def read_csv_rows(path):
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
