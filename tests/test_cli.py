"""Every CLI command on a small case (the commands' own wiring; the physics is tested elsewhere)."""

import json
import math

import numpy as np
import pytest

from taichi_leaf import io
from taichi_leaf.cli import main


def test_demo_writes_vtu_series_and_energy_and_renders(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--nz", "1"]) == 0
    summary = json.loads(capsys.readouterr().out.split("\n", 1)[1].rsplit("}", 1)[0] + "}")
    assert abs(summary["error"]) < 0.02          # Euler-Bernoulli tip deflection
    steps = io.read_series(out / "vtu")
    assert len(steps) >= 2 and all(np.diff([s.time for s in steps]) > 0)
    mesh = io.read_step(steps[-1].path)
    assert {"displacement", "velocity", "von_mises_nodal"} <= set(mesh.point_data)
    assert {"von_mises", "stress"} <= set(mesh.cell_data_dict)
    energy = io.read_csv(out / "energy.csv")
    assert {"kinetic_J", "internal_J", "hourglass_J", "balance_error_J"} <= set(energy)
    fig = tmp_path / "fig.png"
    assert main(["render", str(out / "vtu"), "--out", str(fig), "--exaggeration", "5"]) == 0
    assert fig.stat().st_size > 10_000


def test_rendered_cantilever_stress_peaks_at_the_clamp(tmp_path):
    """The solver's own cantilever: highest von Mises in the data and in the picture at the clamp."""
    from test_viz import image, object_mask

    from taichi_leaf.viz import render

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--nz", "2"]) == 0
    mesh = io.read_step(io.read_series(out / "vtu")[-1].path)
    vm = mesh.cell_data["von_mises"][0]
    x_centre = mesh.points[mesh.cells[0].data].mean(axis=1)[:, 0]
    assert x_centre[np.argmax(vm)] < 0.05 * 0.4                 # in the first 5 % of the length
    png = tmp_path / "side.png"
    drawn = render.render(out / "vtu", field="von_mises", out=png, view="side", exaggeration_z=5)
    assert drawn["data_range"][1] == pytest.approx(vm.max() / 1e6)
    img, mask = image(png), object_mask(image(png))
    cols = np.flatnonzero(mask.any(axis=0))
    third = (cols[-1] - cols[0]) // 3

    def warmth(c0, c1):   # red minus blue: high at the hot end of the colour map
        px = img[:, c0:c1][mask[:, c0:c1]]
        return (px[:, 0] - px[:, 2]).mean()

    assert warmth(cols[0], cols[0] + third) > warmth(cols[-1] - third, cols[-1]) + 50


def test_bench_json_reports_both_codes_and_the_ratio(capsys):
    assert main(["bench", "--sizes", "64", "--repeats", "1", "--vtu-samples", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    r = res["results"][0]
    assert r["elements"] == 64
    for key in ("taichi_cycles_per_s", "numpy_cycles_per_s"):
        assert r[key] > 0
    assert r["ratio_taichi_over_numpy"] == pytest.approx(r["taichi_cycles_per_s"] / r["numpy_cycles_per_s"])
    assert res["vtu_output"]["run_with_vtu_s"] > 0 and "vtu_overhead_percent" in res["vtu_output"]


def test_road_and_comfort_commands(tmp_path, capsys):
    road = tmp_path / "road.csv"
    assert main(["road", "--class", "B", "--speed", "20", "--duration", "10", "--seed", "1",
                 "--out", str(road)]) == 0
    r = io.read_csv(road)
    assert len(r["time_s"]) == 10_000 and np.std(r["road_m"]) > 0
    t = np.arange(0, 20, 1e-3)
    sig = tmp_path / "signals.csv"
    io.write_csv(sig, {"time_s": t, "acc_seat": np.sin(2 * np.pi * 4 * t)})
    capsys.readouterr()
    assert main(["comfort", str(sig), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["a_w_seat_m_s2"] > 0 and "T_ratio" in res["skipped"]


def test_cli_bad_input_is_a_clear_error(capsys):
    assert main(["road", "--class", "Z", "--out", "/tmp/x.csv"]) == 2
    assert "Z" in capsys.readouterr().err


def test_bench_contact_reports_scaling_and_spring_share(capsys):
    spring = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "meshes" / "small_2leaf.toml")
    assert main(["bench", "--contact", "--sizes", "64", "256", "--spring", spring, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["faces"] for r in res["contact_scaling"]["rows"]] == [64, 256]
    # 1 - (wall time without contact) / (with), each timed once: on a loaded machine the sign is the load's
    assert math.isfinite(res["spring"]["contact_share"]) and res["spring"]["contact_share"] < 1


MESHES = __import__("pathlib").Path(__file__).resolve().parents[1] / "meshes"


def test_run_stand_file_writes_loop_and_report(tmp_path, capsys):
    run = tmp_path / "stand.toml"
    run.write_text(f'[run]\nkind = "stand"\nspring = "{MESHES / "stand_small.toml"}"\nfriction = "rusty_dry"\n'
                   f"[stand]\namplitude = 0.001\nfrequency = 20.0\ncycles = 2\noffset = 0.001\n")
    assert main(["run", str(run), "--out", str(tmp_path / "out")]) == 0
    loop = io.read_csv(tmp_path / "out" / "force_deflection.csv")
    assert {"deflection_m", "force_N", "time_s"} <= set(loop)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    s = report["stand"]
    assert s["loop_area_J"] == pytest.approx(s["friction_J_cycle"], rel=0.02)   # loop = friction energy
    assert report["preload"]["residual_kinetic_ratio"] < 1e-6
    assert s["dt_s"] > 2 * 0.755e-6      # a run file's default: fibre-scaled (unscaled step 0.755 us, scaled 2.21)


@pytest.mark.parametrize("text, message", [
    ('[run]\nkind = "stand"\nspring = "x.toml"\n[stand]\namplitude = 0.001\nfrequncy = 20.0\n',
     "unknown key 'frequncy'"),
    ('[run]\nkind = "raod"\nspring = "x.toml"\n', "must be one of stand, road"),
    ('[run]\nkind = "road"\nspring = "x.toml"\n', "x.toml"),
    ('[run]\nkind = "stand"\nspring = "x.toml"\n[stand]\namplitude = -1\nfrequency = 1\n', "amplitude = -1"),
    ('[run]\nkind = "stand"\nspring = "x.toml"\nscaling = "fast"\n[stand]\namplitude = 0.001\nfrequency = 1\n',
     "[run] scaling = 'fast'"),
])
def test_run_file_errors_name_the_key(tmp_path, capsys, text, message):
    run = tmp_path / "bad.toml"
    run.write_text(text)
    assert main(["run", str(run)]) == 2
    err = capsys.readouterr().err
    assert str(run) in err and message in err
