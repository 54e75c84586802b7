"""Figures from files: off-screen stress maps (checked by reading the pixels) and plots."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_io import box_mesh

from taichi_leaf import io
from taichi_leaf.viz import plots, render

AMPLITUDES = (0.5, 1.0, 0.7)  # peak von Mises of each step, in units of PEAK_PA
PEAK_PA = 300e6
LENGTH = 1.0


@pytest.fixture(scope="module")
def cantilever(tmp_path_factory):
    """Box clamped at x=0: von Mises largest at the clamp, tip deflecting down, 3 steps."""
    run = tmp_path_factory.mktemp("cantilever")
    points, cells = box_mesh(nx=20, ny=2, nz=2, size=(LENGTH, 0.08, 0.04))
    x_cell = points[cells].mean(axis=1)[:, 0]
    with io.VTUSeries(run, points, cells) as series:
        for k, a in enumerate(AMPLITUDES):
            disp = np.zeros_like(points)
            disp[:, 2] = -0.05 * a * (points[:, 0] / LENGTH) ** 2
            pressure = a * 2e6 * (1 - points[:, 0] / LENGTH)
            series.write(k * 1e-3, {"displacement": disp, "contact_pressure": pressure},
                         {"von_mises": a * PEAK_PA * (1 - x_cell / LENGTH)})
    return run


def image(path):
    return np.asarray(Image.open(path).convert("RGB")).astype(float)


def object_mask(img):
    """Pixels of the drawn shape: not white background, inside the frame left of the bar."""
    mask = img.sum(axis=2) < 3 * 245
    h, w = mask.shape
    mask[: int(0.1 * h)] = False  # title
    mask[:, int(0.87 * w):] = False  # colour bar
    return mask


def test_render_is_not_blank_and_colour_range_is_data_range(cantilever, tmp_path):
    out = tmp_path / "vm.png"
    drawn = render.render(cantilever, field="von_mises", out=out, step=2)
    img = image(out)
    assert img.shape == (700, 1600, 3)
    assert img.std() > 20
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert 0.02 < object_mask(img).mean() < 0.9
    vm = io.read_step(io.read_series(cantilever)[2].path).cell_data["von_mises"][0]
    expected = (vm.min() / 1e6, vm.max() / 1e6)
    assert drawn["unit"] == "MPa" and drawn["where"] == "cell"
    assert drawn["data_range"] == pytest.approx(expected)
    assert drawn["clim"] == pytest.approx(expected)
    assert drawn["step"] == 2 and drawn["time"] == pytest.approx(2e-3)


def test_hottest_colour_at_clamp_in_side_view(cantilever, tmp_path):
    out = tmp_path / "side.png"
    render.render(cantilever, field="von_mises", out=out, view="side")
    img = image(out)
    cols = np.flatnonzero(object_mask(img).any(axis=0))
    third = (cols[-1] - cols[0]) // 3
    mask = object_mask(img)

    def warmth(c0, c1):  # red minus blue: high for the hot end of the colour map
        px = img[:, c0:c1][mask[:, c0:c1]]
        return (px[:, 0] - px[:, 2]).mean()

    assert warmth(cols[0], cols[0] + third) > warmth(cols[-1] - third, cols[-1]) + 50


def test_default_step_is_peak_of_field(cantilever, tmp_path):
    steps = io.read_series(cantilever)
    assert render.peak_step(steps, "von_mises") == int(np.argmax(AMPLITUDES))
    drawn = render.render(cantilever, field="contact_pressure", out=tmp_path / "p.png")
    assert drawn["step"] == int(np.argmax(AMPLITUDES)) and drawn["where"] == "point"
    assert drawn["clim"] == pytest.approx((0.0, 2.0 * max(AMPLITUDES)))


def test_exaggeration_makes_the_leaf_taller(cantilever, tmp_path):
    heights = []
    for z in (1.0, 4.0):
        out = tmp_path / f"z{z}.png"
        render.render(cantilever, out=out, view="side", warp=0.0, exaggeration_z=z,
                      window_size=(800, 400))
        heights.append(object_mask(image(out)).any(axis=1).sum())
    assert heights[1] > 3 * heights[0]


def test_render_errors_name_what_is_available(cantilever, tmp_path):
    with pytest.raises(FileNotFoundError, match="it is empty"):
        render.render(tmp_path, out=tmp_path / "x.png")
    with pytest.raises(ValueError, match="unknown field 'stres'.*cell fields: von_mises"):
        render.render(cantilever, field="stres", out=tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"step 7 out of range.*0\.\.2"):
        render.render(cantilever, out=tmp_path / "x.png", step=7)
    assert not (tmp_path / "x.png").exists()


def test_cli_writes_figure_and_reports_errors(cantilever, tmp_path, capfd):
    from taichi_leaf.cli import main

    out = tmp_path / "cli.png"
    assert main(["render", str(cantilever), "--out", str(out), "--step", "1", "--exaggeration", "3"]) == 0
    printed = capfd.readouterr()                         # capfd: VTK writes to the file descriptor
    assert out.stat().st_size > 10_000 and "step 1" in printed.out and "X server" not in printed.err
    assert main(["render", str(cantilever), "--field", "nope", "--out", str(out)]) == 2
    assert "unknown field 'nope'" in capfd.readouterr().err


def test_animate_writes_one_frame_per_step(cantilever, tmp_path):
    out = render.animate(cantilever, out=tmp_path / "a.gif", window_size=(400, 200))
    assert Image.open(out).n_frames == len(AMPLITUDES)


def test_figures_ship_inside_taichi_leaf():
    from taichi_leaf.files import tomllib

    setup = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert all(p.split(".")[0] == "taichi_leaf" for p in setup["packages"])     # no top-level viz


def test_figures_never_import_taichi():
    code = ("import sys, importlib, pkgutil, taichi_leaf.viz as viz\n"    # every figure module, present and future
            "for m in pkgutil.iter_modules(viz.__path__): importlib.import_module('taichi_leaf.viz.' + m.name)\n"
            "sys.exit('taichi' in sys.modules)")
    repo = Path(__file__).resolve().parents[1]
    assert subprocess.run([sys.executable, "-c", code], cwd=repo).returncode == 0


# --- matplotlib plots --------------------------------------------------------------------

def assert_png(path):
    img = image(path)
    assert img.std() > 5 and len(np.unique(img.reshape(-1, 3), axis=0)) > 10


def test_label_reads_units_from_names():
    assert plots.label("balance_error_J") == "balance error [J]"
    assert plots.label("accel_z_m_s2") == "accel z [m/s²]"
    assert plots.label("time_s") == "time [s]"
    assert plots.label("case") == "case"


def test_time_histories_and_energy_from_csv(tmp_path):
    t = np.linspace(0, 0.1, 200)
    io.write_csv(tmp_path / "th.csv", {"time_s": t, "force_N": 1e4 * np.sin(60 * t),
                                        "accel_z_m_s2": np.cos(60 * t)})
    assert_png(plots.time_histories(tmp_path / "th.csv", out=tmp_path / "th.png"))
    energy = {"time_s": t, "kinetic_J": t ** 2, "internal_J": 0.01 - t ** 2 / 2,
              "friction_J": t ** 2 / 2, "external_work_J": np.full_like(t, 0.01),
              "balance_error_J": 1e-6 * t}  # hourglass and damping absent: plotted as absent
    io.write_csv(tmp_path / "energy.csv", energy)
    assert_png(plots.energy_history(tmp_path / "energy.csv", out=tmp_path / "e.png"))
    with pytest.raises(ValueError, match="columns: time_s, force_N"):
        plots.time_histories(tmp_path / "th.csv", out=tmp_path / "x.png", channels=["speed"])


def test_force_deflection_bars_and_octave_bands(tmp_path):
    d = 0.05 * np.sin(np.linspace(0, 2 * np.pi, 100))
    loops = [{"deflection_m": d, "force_N": 2e5 * d + 2e3 * np.sign(np.gradient(d))},
             {"deflection_m": d, "force_N": 1.5e5 * d}]
    assert_png(plots.force_deflection(loops, out=tmp_path / "fd.png", labels=["mu 0.3", "mu 0"]))
    assert_png(plots.grouped_bars(["empty", "laden"], {"x": [0.2, 0.3], "z": [0.6, 0.4]},
                                  out=tmp_path / "a8.png", ylabel="A(8) [m/s²]",
                                  limits={"EAV 0.5 m/s²": 0.5, "ELV 1.15 m/s²": 1.15}))
    f = 1.0 * 10 ** (np.arange(0, 20) / 10)
    assert_png(plots.octave_bands({"freq_Hz": f, "empty": 0.1 + 0.01 * f, "laden": 0.05 + 0.005 * f},
                                  out=tmp_path / "oct.png", limits={"limit": 0.5 + 0 * f}))


def test_octave_axis_labels_the_band_centres_as_plain_numbers(tmp_path, monkeypatch):
    monkeypatch.setattr(plots, "_save", lambda fig, out: fig)
    f = np.array([1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0, 10.0, 80.0])
    ax = plots.octave_bands({"freq_Hz": f, "seat": 0.1 + 0.01 * f}, tmp_path / "b.png").axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == [f"{v:g}" for v in f]
    assert len(ax.xaxis.get_minorticklocs()) == 0                   # no "3 x 10^0" minor labels
