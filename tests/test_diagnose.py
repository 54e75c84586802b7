"""Diagnosis workflow (taichi_leaf.diagnosis.diagnose): twin experiments with a hidden effect, a negative control, a
decoy, the measured-data format and its bad input.

The data come from meshes/diagnose_small_run.toml (the 20-hex8 two-leaf spring, 2 cycles at 40 Hz, the
first calibrates, the second is held out) with one effect on, white noise of 0.2 % of each channel's
range and the 500 Hz sensor low-pass; the baseline has the effect off. Tolerances are the issue's:
the effect named, its parameters within 10 %, the gap cut by at least 80 %. All datasets share one
Models pool (same baseline and excitation), so its preloads and runs are simulated once. These twins are
single records: the noise floor is the cycle-to-cycle spread (an upper bound; repeats:
tests/test_diagnose_twins.py). ``-s`` prints
the figures.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.cli import main
from taichi_leaf.diagnosis import diagnose as dg
from taichi_leaf.io import write_csv

MESHES = Path(__file__).resolve().parents[1] / "meshes"
RUN = MESHES / "diagnose_small_run.toml"
NOISE = 0.002
HIDDEN = {"interleaf_friction": {"mu": 0.2373}, "leaf_clearance": {"clearance": 0.002},
          "viscous_damping": {"c": 1200.0}, None: {}}


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    """{hidden effect: (folder, report)}: synthesized with one shared StandModel, then diagnosed."""
    root = tmp_path_factory.mktemp("twins")
    models, out = dg.Models(), {}
    for seed, (name, params) in enumerate(HIDDEN.items(), 1):
        folder, _ = dg.synthesize(RUN, root / f"data_{name}", {name: params} if name else {}, noise=NOISE,
                                  seed=seed, models=models)
        report = dg.diagnose(folder, root / f"out_{name}", models=models, progress=lambda s: None)
        fr, fl = report["forward_runs"], report["noise_floor"]
        print(f"\nhidden {name} {params}: answer {report['effect']} {report['parameters']}; gap {report['gap_before']:.4f} "
              f"-> {report['gap_after']:.4f}, held out {report['gap_holdout_before']:.4f} -> "
              f"{report['gap_holdout_after']:.4f}; noise floor {fl['nrmse']:.4f} ({fl['method']}), n_eff "
              f"{report['n_eff']:.1f}; {fr['stand_runs']} new stand runs + {fr['preloads']} preloads of "
              f"{fr['requests']} requested, {report['wall_s']:.0f} s")
        for c in report["candidates"]:
            print(f"   {c['effect']:24s} {c['parameters']} gap {c['gap_after']:.4f} BIC {c['score']:.1f}")
        out[name] = (folder, report)
    return out


def _check_found(report, name, params):
    assert report["effect"] == name, report["candidates"]
    for k, v in params.items():
        assert report["parameters"][k] == pytest.approx(v, rel=0.10), k
    assert report["gap_after"] <= 0.2 * report["gap_before"]
    assert report["gap_holdout_after"] <= 0.2 * report["gap_holdout_before"]     # held-out cycle


def test_hidden_interleaf_friction_is_named_recovered_and_closes_the_gap(twins):
    report = twins["interleaf_friction"][1]
    _check_found(report, "interleaf_friction", HIDDEN["interleaf_friction"])
    ranks = [c["effect"] for c in report["candidates"]]
    assert ranks.index("interleaf_friction") < ranks.index("static_kinetic_friction")   # simpler wins
    # static/kinetic friction holds constant friction (mu_s = mu_k): its calibration starts there too, so it
    # fits at least as well (the same forward model there; round-off margin)
    gaps = {c["effect"]: c["gap_after"] for c in report["candidates"]}
    assert gaps["static_kinetic_friction"] <= gaps["interleaf_friction"] * (1 + 1e-9)
    f = report["features"]
    assert f["measured"]["loop_area_J"] > 5 * abs(f["baseline"]["loop_area_J"])
    assert f["corrected"]["loop_area_J"] == pytest.approx(f["measured"]["loop_area_J"], rel=0.2)


def test_hidden_leaf_clearance_is_named_recovered_and_closes_the_gap(twins):
    report = twins["leaf_clearance"][1]
    _check_found(report, "leaf_clearance", HIDDEN["leaf_clearance"])
    f = report["features"]["measured"]
    assert f["stiffness_high_N_m"] > 1.2 * f["stiffness_low_N_m"]      # progressive: tips touch when loaded


def test_decoy_viscous_damping_is_not_taken_for_friction(twins):
    report = twins["viscous_damping"][1]
    assert report["effect"] not in ("interleaf_friction", "static_kinetic_friction")
    _check_found(report, "viscous_damping", HIDDEN["viscous_damping"])


def test_negative_control_answers_none(twins):
    report = twins[None][1]
    assert report["effect"] == "none" and report["parameters"] == {}
    assert report["gap_after"] == report["gap_before"]


def test_report_files_and_format(twins):
    folder = twins["interleaf_friction"][0]
    out = Path(str(folder).replace("data_", "out_"))
    saved = json.loads((out / "report.json").read_text())
    for key in ("effect", "parameters", "gap_before", "gap_after", "gap_holdout_after", "metric", "candidates"):
        assert key in saved
    assert {"effect", "parameters", "gap_after", "score"} <= set(saved["candidates"][0])
    assert {c["effect"] for c in saved["candidates"]} == set(dg.fx.for_kind("stand"))
    assert "interleaf_friction" in (out / "report.md").read_text()
    for fig in ("loops.png", "residuals.png", "ranking.png"):
        assert (out / fig).stat().st_size > 10_000
    rec = dg.load_experiment(folder).records[0]
    assert list(rec.data) == list(dg.STAND_COLUMNS) and rec.sample_rate == 2000.0 and rec.lowpass == 500.0
    truth = json.loads((folder / "truth.json").read_text())
    assert truth["effects"] == {"interleaf_friction": HIDDEN["interleaf_friction"]}


def test_cli_synth_and_diagnose(tmp_path, capsys):
    data = tmp_path / "m"
    assert main(["synth", str(RUN), "--effect", "viscous_damping", "--param", "c=800", "--noise", "0.002",
                 "--out", str(data)]) == 0
    text = (data / "experiment.toml").read_text()
    (data / "experiment.toml").write_text(text + '\n[diagnose]\ncandidates = ["viscous_damping"]\n')
    assert main(["diagnose", str(data), "--out", str(tmp_path / "o")]) == 0
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["effect"] == "viscous_damping" and r["parameters"]["c"] == pytest.approx(800.0, rel=0.10)
    assert "viscous_damping" in capsys.readouterr().out


# --- bad input: named before any run ------------------------------------------------------------------

def _folder(tmp_path, toml=None, columns=None):
    d = tmp_path / "meas"
    d.mkdir(exist_ok=True)
    (d / "experiment.toml").write_text(toml if toml is not None else
                                       RUN.read_text().replace('"diagnose_small.toml"', f'"{MESHES / "diagnose_small.toml"}"'))
    t = np.arange(0.0, 0.0526, 1 / 2000.0)
    cols = {"time_s": t, "displacement_m": 1e-3 * (1 - np.cos(2 * np.pi * 40 * t)), "force_N": 1e7 * t}
    write_csv(d / "data.csv", columns(cols) if columns else cols)
    return d


@pytest.mark.parametrize("edit, message", [
    (lambda c: {k: v for k, v in c.items() if k != "force_N"}, "missing column.*force_N"),
    (lambda c: {**c, "time_s": c["time_s"][::-1]}, "time_s: not increasing at data row 2"),
    (lambda c: {**c, "force_N": np.where(np.arange(len(c["time_s"])) == 7, np.nan, c["force_N"])},
     "force_N: 1 value.*NaN.*row 8"),
    (lambda c: {k: v[:50] for k, v in c.items()}, "ends at .* the excitation lasts"),
])
def test_bad_data_names_file_and_column(tmp_path, edit, message):
    d = _folder(tmp_path, columns=edit)
    with pytest.raises(ValueError, match=message) as e:
        dg.load_experiment(d)
    assert "data.csv" in str(e.value)


@pytest.mark.parametrize("add, message", [
    ('\n[diagnose]\ncandidates = ["interleaf_friction", "magic"]\n', r"\[diagnose\] candidates: unknown effect 'magic'"),
    ('\n[diagnose.bounds.leaf_clearance]\nclearance = [0.001, 0.003]\n',
     r"\[diagnose.bounds.leaf_clearance\] clearance = \[0.001, 0.003\] excludes the baseline value 0"),
    ('\n[diagnose.bounds.interleaf_friction]\nnu = [0, 1]\n', r"\[diagnose.bounds.interleaf_friction\] nu: unknown"),
    ('\n[diagnose]\nholdout_cycles = 2\n', r"\[diagnose\] holdout_cycles = 2"),
    ('\n[diagnose]\ncolour = 1\n', r"\[diagnose\] unknown key 'colour'"),
    ('\n[mesh]\nelement_size = 0.05\n', r"\[mesh\] unknown key 'element_size'; known: across_width"),
    ('\n[mesh]\nthrough_thickness = 0\n', r"\[mesh\]: through_thickness: 0 must be an integer >= 1"),
])
def test_bad_experiment_names_file_and_field(tmp_path, add, message):
    d = _folder(tmp_path)
    (d / "experiment.toml").write_text((d / "experiment.toml").read_text() + add)
    with pytest.raises(ValueError, match=message) as e:
        dg.load_experiment(d)
    assert "experiment.toml" in str(e.value)


def test_stand_record_mesh_table_remeshes_the_spring(tmp_path):
    """[mesh] of a stand record: the spring's discretisation for its stand runs (e.g. the study's road mesh of
    the default spring), the spring otherwise the file's."""
    d = _folder(tmp_path)
    base = dg.load_experiment(d).records[0].cfg["spring"]
    (d / "experiment.toml").write_text((d / "experiment.toml").read_text() + "\n[mesh]\nthrough_thickness = 2\n")
    spring = dg.load_experiment(d).records[0].cfg["spring"]
    assert spring.n_thickness == 2 != base.n_thickness
    assert dataclasses.replace(spring, n_thickness=base.n_thickness) == base


def test_missing_or_malformed_experiment_and_road_kind(tmp_path):
    with pytest.raises(ValueError, match="experiment.toml: no experiment.toml here"):
        dg.load_experiment(tmp_path)
    d = _folder(tmp_path, toml="[run\nkind = 1\n")
    with pytest.raises(ValueError, match="experiment.toml: invalid TOML"):
        dg.load_experiment(d)
    d = _folder(tmp_path, toml=f'[run]\nkind = "road"\nspring = "{MESHES / "diagnose_small.toml"}"\n',
                columns=lambda c: {"time_s": c["time_s"], "road_m": 0 * c["time_s"], "acc_axle": 0 * c["time_s"],
                                   "acc_body": 0 * c["time_s"], "acc_seat": 0 * c["time_s"]})
    assert dg.load_experiment(d, read_data=False).kind == "road"     # the format accepts road records
    with pytest.raises(ValueError, match=r"data.csv: column time_s: the record lasts 0.053 s; a road run needs"):
        dg.diagnose(d)              # (road records: tests/test_diagnose_road.py)
    assert main(["diagnose", str(d), "--out", str(tmp_path / "o")]) == 2
    with pytest.raises(ValueError, match="unknown effect 'dry_friction'"):
        dg.synthesize(RUN, tmp_path / "s", {"dry_friction": {}})


def test_synthetic_stand_record_keeps_the_run_files_mesh_table(tmp_path):
    """synth of a stand run file with [mesh]: the record says which discretisation its data came from, so the
    diagnosis models it on the same mesh (without, it would run the spring file's)."""
    run = tmp_path / "run.toml"
    run.write_text((MESHES / "diagnose_small_run.toml").read_text().replace(
        '"diagnose_small.toml"', f'"{(MESHES / "diagnose_small.toml").as_posix()}"') + "\n[mesh]\nthrough_thickness = 2\n")
    out, _ = dg.synthesize(run, tmp_path / "m")
    made = dg.load_experiment(out).records[0].cfg["spring"]
    assert made == dg.load_record(run, read_data=False).cfg["spring"] and made.n_thickness == 2
