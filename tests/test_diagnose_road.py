"""Diagnosis of road records (taichi_leaf.diagnosis.diagnose): the measured road as the forward model's input, the
road twins (a hidden friction change, a hidden tyre stiffness, a negative control), the noise floors and
the bad input of road records.

Twins: meshes/road_small_run.toml (meshes/road_small.toml, 20 hex8 at a 10 us step, in a light vehicle
scaled to it; 1 s of class-A road at 20 m/s, sampled at 500 Hz, 200 Hz sensor low-pass), synthesized as
two repeated records of one drive (a road simulator replaying the profile: their spread is the noise
floor) with white noise of 1 % of each channel's RMS. The drive starts [road] skip = 0.4 s before the
records, which start mid-drive; the diagnosis fades each record's road in over [road] fade from the static
equilibrium and compares from [road] skip. Tolerances are the issue's: named, parameters within 10 %, the
true values inside the 95 % intervals, the noise floor within 20 % of the true noise. One Models pool serves
all twins (the same road: shared preload, static loads and runs). ``-s`` prints the twin table.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.cli import main
from taichi_leaf.diagnosis import diagnose as dg
from taichi_leaf.io import write_csv
from taichi_leaf.ride import comfort
from taichi_leaf.ride.road import MeasuredRoad

MESHES = Path(__file__).resolve().parents[1] / "meshes"
RUN = MESHES / "road_small_run.toml"
NOISE = 0.01
# (name, hidden, candidates): one candidate each, to stay within the tests' time budget (a road run of the
# twins costs ~2.7 s here, a one-candidate diagnosis ~17 of them); the twins with both candidates, where
# each twin's own effect must win over the other, are benchmarks/diagnose_road_twins.py
TWINS = (("friction", {"interleaf_friction": {"mu": 0.3}}, ["interleaf_friction"]),
         ("none", {}, ["interleaf_friction"]),
         ("tyre", {"tyre_stiffness": {"k_t": 3.3e6}}, ["tyre_stiffness"]))


def _run_file(tmp, candidates):
    p = tmp / f"road_run_{'_'.join(candidates)}.toml"
    p.write_text(RUN.read_text().replace('"road_small.toml"', f'"{MESHES / "road_small.toml"}"')
                 + f"\n[diagnose]\ncandidates = {json.dumps(candidates)}\n")
    return p


def test_measured_road_is_the_cubic_spline_through_its_samples():
    """MeasuredRoad.profile: through the samples (round-off), between them a 7 Hz sine sampled at 500 Hz within
    the cubic spline's error bound (5/384) h^4 max|f''''| (x 2: the not-a-knot ends), and ``start`` shifts
    its time 0."""
    fs, w = 500.0, 2 * np.pi * 7.0
    t = 0.01 + np.arange(500) / fs
    road = MeasuredRoad(t, np.sin(w * t), 10 * fs)
    tt, _, z = road.profile()
    assert np.abs(z[::10] - np.sin(w * t)).max() < 1e-12
    inside = tt + t[0] <= t[-1]                 # (the profile's last 0.9 samples are extrapolated)
    assert np.abs(z - np.sin(w * (tt + t[0])))[inside].max() < 2 * 5 / 384 * (1 / fs) ** 4 * w ** 4
    shifted = MeasuredRoad(t, np.sin(w * t), 10 * fs, start=t[0] - 0.0006).profile()[2]
    assert np.abs(shifted[3::10] - np.sin(w * t)).max() < 1e-12


def test_band_limiting_response_is_the_weightings_butterworth_band():
    """comfort.band_limiting_response, the metric's band for body and axle: Hh Hl of ISO 2631-1 Annex A, two
    2nd-order Butterworth filters (Q = 1/sqrt 2) at 0.4 and 100 Hz: |H| = 1/sqrt 2 at each corner (the other
    filter's factor differs from 1 by (0.4 / 100)^2, tolerance 1e-4), 1 in the middle within 1e-3, 0 at 0 Hz."""
    h = np.abs(comfort.band_limiting_response([0.0, 0.4, 6.3, 100.0]))
    assert h[0] == 0.0
    assert h[[1, 3]] == pytest.approx(1 / np.sqrt(2), abs=1e-4)
    assert h[2] == pytest.approx(1.0, abs=1e-3)


def test_vehicle_effects_set_the_vehicle_within_bounds_around_the_baseline():
    """tyre_stiffness and suspension_damping change only their Vehicle field; default bounds 0.5 .. 2 x the
    baseline's; road records may take all six effects, and try all but viscous_damping by default (on the road
    its dashpot is the suspension damper's force law), stand records the four others."""
    rec = dg.load_record(RUN, read_data=False, road_run=True)
    base = rec.base
    v = dg.fx.apply("suspension_damping", {"c_susp": 7000.0}, dg.fx.apply("tyre_stiffness", {"k_t": 3.3e6}, base))
    assert v.vehicle.suspension_damping_c == 7000.0 and v.vehicle.tyre_radial_stiffness_kt == 3.3e6
    assert v.vehicle.body_mass == base.vehicle.body_mass and v.friction == base.friction
    assert dg.fx.default_bounds("tyre_stiffness", rec.cfg["spring"], base) == {"k_t": (1.5e6, 6e6)}
    assert dg.fx.baseline_values("suspension_damping", base) == {"c_susp": 6000.0}
    assert set(dg.fx.for_kind("road")) == set(dg.fx.EFFECTS)
    assert set(dg.fx.default_candidates("road")) == set(dg.fx.EFFECTS) - {"viscous_damping"}
    assert dg.fx.default_candidates("stand") == dg.fx.for_kind("stand")
    assert set(dg.fx.for_kind("stand")) == set(dg.fx.EFFECTS) - {"tyre_stiffness", "suspension_damping"}


def _road_record(folder, n=2000, fs=500.0, columns=None, toml_extra="", lowpass=150.0, seed=0):
    """A road record folder of the road_small vehicle with white-noise channels (no simulation)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    t = 0.0005 + np.arange(n) / fs
    cols = {"time_s": t, "road_m": 1e-3 * np.sin(2 * np.pi * 3 * t)}
    for c in dg.ROAD_CHANNELS:
        cols[c] = dg.sensor(rng.normal(0.0, 1.0, n), fs, lowpass)
    cols = columns(cols) if columns else cols
    write_csv(folder / "data.csv", cols)
    text = RUN.read_text().replace('"road_small.toml"', f'"{MESHES / "road_small.toml"}"')
    text = text.replace('class = "A"\n', "").replace("duration = 1.0\n", "").replace("seed = 3\n", "")
    text = text.replace("lowpass = 200.0", f"lowpass = {lowpass}" if lowpass else "")
    (folder / "experiment.toml").write_text(text + toml_extra)
    return folder


@pytest.mark.parametrize("lowpass", [None, 150.0])
def test_spectral_noise_floor_of_pure_noise_is_the_noise(tmp_path, lowpass):
    """A record of pure white noise through the sensor low-pass: the measured channels are the noise, so in the
    gap's units (each channel / its own filtered RMS) the noise is exactly 1. The estimate from the 100-200 Hz
    periodogram, corrected for the low-pass and carried through the metric's responses (Parseval), within
    10 %: 3 x 400 bins give a sampling error of ~2 % on the variance (the rest: the finite windows)."""
    exp = dg.load_experiment(_road_record(tmp_path / "n", lowpass=lowpass))
    floor = dg.noise_floor(dg.problem(exp, dg.Models()))
    print(f"\nspectral floor of pure noise (low-pass {lowpass}): {floor['nrmse']:.4f} (exact 1), {floor['dof']} dof")
    assert floor["method"] == "spectrum"
    assert floor["nrmse"] == pytest.approx(1.0, rel=0.10)


def _show(name, hidden, r, truth):
    fl, fr = r["noise_floor"], r["forward_runs"]
    params = ", ".join(f"{k} = {v:.4g} [{r['intervals'][k][0]:.4g}, {r['intervals'][k][1]:.4g}]"
                       for k, v in r["parameters"].items()) or "-"
    print(f"| {name}: {hidden or 'none'} | {r['effect']} | {params} | {r['gap_before']:.4f} / {r['gap_after']:.4f} / "
          f"{fl['nrmse']:.4f} ({fl['method']}; true {truth['noise_nrmse']:.4f}) | {fr['road_runs']} road runs, "
          f"{fr['static_loads']} static loads, {fr['preloads']} preloads | {r['wall_s']:.0f} s |")


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    root = tmp_path_factory.mktemp("road_twins")
    models, out = dg.Models(), {}
    print("\n| twin | answer | parameters [95 %] | gap before / after / floor | forward runs | wall |")
    for name, hidden, candidates in TWINS:
        folder, _ = dg.synthesize(_run_file(root, candidates), root / f"data_{name}", hidden, noise=NOISE, seed=5,
                                  models=models, repeats=2)
        truth = json.loads((folder / "truth.json").read_text())
        r = dg.diagnose(folder, root / f"out_{name}", models=models, progress=lambda s: None)
        _show(name, hidden, r, truth)
        out[name] = (folder, r, truth)
    return out


def _named_within(r, hidden, rel=0.10):
    assert r["effect"] == " + ".join(hidden), r["candidates"]
    for params in hidden.values():
        for k, v in params.items():
            assert r["parameters"][k] == pytest.approx(v, rel=rel), k
            lo, hi = r["intervals"][k]
            assert lo <= v <= hi, (k, lo, hi)
    assert r["missing"] is None


def test_road_twin_hidden_friction_named_within_10_percent(twins):
    _, r, _ = twins["friction"]
    _named_within(r, TWINS[0][1])
    assert r["gap_after"] < 0.5 * r["gap_before"]
    out = Path(r["experiment"]).parent.parent / "out_friction"
    assert (out / "report.md").is_file() and "figures_skipped" not in r
    for fig in ("channels.png", "residuals.png", "seat_bands.png", "ranking.png"):
        assert (out / fig).stat().st_size > 10_000 and f"]({fig})" in (out / "report.md").read_text()
    assert r["transient"] is None and r["start_transient"]["significant"] is False


def test_road_twin_hidden_tyre_stiffness_named_within_10_percent(twins):
    _named_within(twins["tyre"][1], TWINS[2][1])


def test_road_negative_control_names_nothing(twins):
    _, r, _ = twins["none"]
    assert r["effect"] == "none", r["candidates"]
    assert r["misfit"]["significant"] is False


@pytest.mark.parametrize("name", [t[0] for t in TWINS])
def test_road_noise_floor_from_repeats_within_20_percent(twins, name):
    _, r, truth = twins[name]
    assert r["noise_floor"]["method"] == "repeats"
    assert r["noise_floor"]["nrmse"] == pytest.approx(truth["noise_nrmse"], rel=0.20)


def test_cli_road_diagnose(twins, tmp_path, capsys):
    """`taichi-leaf diagnose` of a road experiment (the negative control, its one candidate fixed at the
    baseline: the baseline run only) writes the report; `synth` of a road run file writes a record."""
    data = tmp_path / "none"
    data.mkdir()
    records = [str(twins["none"][0] / r) for r in twins["none"][2]["records"]]
    (data / "experiment.toml").write_text(f"[experiment]\nrecords = {json.dumps(records)}\n[diagnose]\n"
                                          'candidates = ["tyre_stiffness"]\n[diagnose.bounds.tyre_stiffness]\nk_t = 3.0e6\n')
    assert main(["diagnose", str(data), "--out", str(tmp_path / "o")]) == 0
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["kind"] == "road" and r["effect"] == "none" and (tmp_path / "o" / "comparison.csv").is_file()
    assert "road runs" in capsys.readouterr().out
    assert main(["synth", str(RUN), "--effect", "viscous_damping", "--param", "c=-1", "--out", str(tmp_path / "s")]) == 2


# --- bad input ------------------------------------------------------------------------------------------

def test_road_and_stand_records_cannot_be_combined(tmp_path):
    _road_record(tmp_path / "road")
    stand = tmp_path / "stand"
    stand.mkdir()
    shutil.copy(MESHES / "diagnose_small_run.toml", stand / "experiment.toml")
    (stand / "experiment.toml").write_text((stand / "experiment.toml").read_text().replace(
        '"diagnose_small.toml"', f'"{MESHES / "diagnose_small.toml"}"'))
    t = np.arange(0, 0.0525, 1 / 2000.0)
    write_csv(stand / "data.csv", {"time_s": t, "displacement_m": np.sin(t), "force_N": np.cos(t)})
    (tmp_path / "experiment.toml").write_text('[experiment]\nrecords = ["road", "stand"]\n')
    with pytest.raises(ValueError, match=r"experiment.toml: \[experiment\] records\[1\] = 'stand' cannot be combined "
                                         r"with records\[0\] = 'road': \[run\] kind differs"):
        dg.load_experiment(tmp_path)
    assert main(["diagnose", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("columns, message", [
    (lambda c: {k: v for k, v in c.items() if k != "road_m"}, r"data.csv: missing column\(s\) road_m"),
    (lambda c: {**c, "road_m": np.where(np.arange(len(c["road_m"])) == 7, np.nan, c["road_m"])},
     r"data.csv: column road_m: 1 value\(s\) NaN or infinite, first in data row 8"),
    (lambda c: {k: v[:400] for k, v in c.items()}, r"data.csv: column time_s: the record lasts 0.8 s; a road run "
                                                   r"needs at least 1 s"),
])
def test_bad_road_data_names_file_and_column(tmp_path, columns, message):
    d = _road_record(tmp_path / "r", columns=columns)
    with pytest.raises(ValueError, match=message):
        dg.load_experiment(d)
    assert main(["diagnose", str(d), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("extra, message", [
    ('\n[diagnose]\ncandidates = ["tyre_stiffness"]\n[diagnose.bounds.tyre_stiffness]\nk_t = [3.5e6, 5e6]\n',
     r"experiment.toml: \[diagnose.bounds.tyre_stiffness\] k_t = \[3.5e\+06, 5e\+06\] excludes the baseline value "
     r"3e\+06"),
    ('\n[diagnose]\nholdout_cycles = 1\n', r"experiment.toml: \[diagnose\] holdout_cycles: a key of stand records"),
    ('\n[diagnose.design]\namplitudes = [0.001]\nfrequencies = [20.0]\n', r"\[diagnose.design\]"),
    ('\n[stand]\namplitude = 0.001\n', r"experiment.toml: \[stand\]: a table of stand records"),
])
def test_bad_road_experiment_names_file_and_key(tmp_path, extra, message):
    d = _road_record(tmp_path / "r", toml_extra=extra)
    with pytest.raises(ValueError, match=message):
        dg.load_experiment(d)
    assert main(["diagnose", str(d), "--out", str(tmp_path / "o")]) == 2


def test_road_record_keys_and_vehicle_candidates_on_stand_records(tmp_path):
    d = _road_record(tmp_path / "r")
    toml = d / "experiment.toml"
    toml.write_text(toml.read_text().replace("[road]\n", '[road]\nclass = "B"\n'))
    with pytest.raises(ValueError, match=r"experiment.toml: \[road\] 'class': a road record's road is its data's road_m"):
        dg.load_experiment(d)
    stand = tmp_path / "s"
    stand.mkdir()
    (stand / "experiment.toml").write_text(
        (MESHES / "diagnose_small_run.toml").read_text().replace('"diagnose_small.toml"', f'"{MESHES / "diagnose_small.toml"}"')
        + '\n[diagnose]\ncandidates = ["tyre_stiffness"]\n')
    t = np.arange(0, 0.0525, 1 / 2000.0)
    write_csv(stand / "data.csv", {"time_s": t, "displacement_m": np.sin(t), "force_N": np.cos(t)})
    with pytest.raises(ValueError, match=r"\[diagnose\] candidates: 'tyre_stiffness' applies to road records"):
        dg.load_experiment(stand)
    with pytest.raises(ValueError, match="effect tyre_stiffness: applies to road records"):
        dg.synthesize(MESHES / "diagnose_small_run.toml", tmp_path / "x", {"tyre_stiffness": {"k_t": 1.0}})


def test_a_misfit_that_decays_along_the_window_is_named_the_start_transient():
    """start_transient: a residual whose envelope decays along the calibration window (the model's start
    transient, exp(-t / 0.4 s) over 1 s) is flagged when the misfit is significant; a stationary one of the
    same RMS, or a decaying one below the noise floor (misfit not significant), is not. Stub problem: white
    noise residuals of 3 channels x 500 samples, n_eff = n."""
    rng = np.random.default_rng(1)
    n = 500
    t = np.arange(n) / n
    rec = type("R", (), {"skip": 1.0})()
    prob = object.__new__(dg.RoadProblem)
    prob.exp = type("E", (), {"records": [rec]})()
    prob.parts = [(rec, None, (np.arange(n), np.arange(0)), None, None)]
    white = rng.normal(size=(3, n))
    decaying = (white * np.exp(-t / 0.4)).ravel()
    flat = white.ravel() * decaying.std() / white.std()
    significant, within = dict(significant=True), dict(significant=False)
    tr = dg.start_transient(prob, decaying, 3 * n, significant)
    assert tr["significant"] and tr["ratio"] > 5 and tr["skip_s"] == [1.0]
    assert not dg.start_transient(prob, flat, 3 * n, significant)["significant"]
    assert not dg.start_transient(prob, decaying, 3 * n, within)["significant"]
