"""Ordinary mistakes end in exit code 2 with a message naming the file, key or option, never a
traceback or a crash; every command's help exits 0. All of these stop before any kernel runs."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf import io
from taichi_leaf.cli import build_parser, main
from taichi_leaf.files import dumps_json, out_dir

MESHES = Path(__file__).resolve().parents[1] / "meshes"
SPRING = MESHES / "stand_small.toml"
STAND = "[stand]\namplitude = 0.001\nfrequency = 20.0\n"


def commands():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return list(sub.choices)


@pytest.mark.parametrize("command", ["", *commands()])
def test_help_of_every_command_exits_0(command):
    for flag in ("-h", "--help"):
        assert main([command, flag] if command else [flag]) == 0


def test_help_shows_defaults_choices_and_schemas(capsys):
    assert main(["road", "-h"]) == 0 and main(["run", "-h"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "{A,B,C,D,E,F,G,H}" in text and "(default: B)" in text and "(default: 1000.0)" in text
    assert "schemas: taichi_leaf/leafspring/experiment.py" in text


def run_file(tmp_path, text):
    path = tmp_path / "run.toml"
    path.write_text(text)
    return path


def check(argv, capsys, *names):
    """The command exits 2 and its message names each of ``names``."""
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and all(str(n) in err for n in names), err


@pytest.mark.parametrize("text, key", [
    (f'[run]\nkind = "stand"\nspring = 5\n{STAND}', "[run] spring = 5"),
    (f'[run]\nkind = "stand"\nspring = "{SPRING}"\nout = 3\n{STAND}', "[run] out = 3"),
    (f'[run]\nkind = "stand"\nspring = "{SPRING}"\n{STAND}cycles = true\n', "[stand] cycles = True"),
    (f'[run]\nkind = "stand"\nspring = "{SPRING}"\n[stand]\namplitude = true\nfrequency = 20.0\n',
     "[stand] amplitude = True"),
    (f'[run]\nkind = "stand"\nspring = "{SPRING}"\n[stand]\namplitude = 0.001\nfrequency = 1e9\n',
     "[stand] frequency = 1e+09 Hz: a cycle must span 200 time steps"),
    (f'[run]\nkind = "road"\nspring = "{SPRING}"\n[road]\nseed = 1.5\n', "[road] seed = 1.5"),
    ('run = 5\n', "run = 5: must be a table"),
])
def test_run_file_nonsense_is_refused_naming_the_key(tmp_path, capsys, text, key):
    path = run_file(tmp_path, text)
    check(["run", path], capsys, path, key)


def test_unreadable_input_files_name_the_file(tmp_path, capsys):
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    check(["mesh", folder], capsys, folder, "is a folder, not a spring file")
    check(["run", folder], capsys, folder, "is a folder, not a run file")
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(SPRING.read_bytes().replace(b"test spring", "Prüffeder".encode("latin-1")))
    check(["mesh", latin1], capsys, latin1, "not UTF-8")
    check(["comfort", tmp_path / "none.csv"], capsys, "none.csv")


def test_bad_result_files_for_render_name_the_file(tmp_path, capsys):
    pytest.importorskip("pyvista")
    run = tmp_path / "run"
    points = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    with io.VTUSeries(run / "vtu", points, np.array([[0, 1, 3, 2, 4, 5, 7, 6]])) as series:
        vtu = series.write(0.0, cell_data={"von_mises": np.ones(1)})
    pvd = run / "vtu" / "results.pvd"
    pvd.write_text(pvd.read_text()[:60])                                 # truncated index
    check(["render", run, "--out", tmp_path / "f.png"], capsys, pvd, "not a valid .pvd")
    good = vtu.read_bytes()
    for name, content in (("empty", b""), ("truncated", good[: len(good) // 2]), ("garbage", b"\x00\x01 not xml")):
        bad = tmp_path / f"{name}.vtu"
        bad.write_bytes(content)
        check(["render", bad, "--out", tmp_path / "f.png"], capsys, bad, "not a readable VTU file")
    check(["render", vtu, "--warp", "nan", "--out", tmp_path / "f.png"], capsys, "warp=nan")
    assert not (tmp_path / "f.png").exists()


def test_output_paths_are_checked_before_any_run(tmp_path, capsys):
    a_file = tmp_path / "taken"
    a_file.write_text("x")
    run = run_file(tmp_path, f'[run]\nkind = "stand"\nspring = "{SPRING}"\n{STAND}')
    check(["run", run, "--out", a_file], capsys, a_file, "is not a folder")
    check(["mesh", SPRING, "--out", tmp_path], capsys, tmp_path, "is a folder")
    check(["road", "--out", tmp_path], capsys, tmp_path, "is a folder")
    old = tmp_path / "old_run"
    old.mkdir()
    (old / "report.json").write_text("{}")
    check(["run", run, "--out", old], capsys, old, "not empty (report.json); give --overwrite")
    check(["demo", "--out", old], capsys, old, "--overwrite")


def test_overwrite_clears_the_folder_but_never_an_input_or_the_working_directory(tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "vtu").mkdir(parents=True)
    (out / "vtu" / "step_000009.vtu").write_text("stale")
    (out / "report.json").write_text("{}")
    assert out_dir(out, overwrite=True) == out and list(out.iterdir()) == []
    (out / "run.toml").write_text("")
    with pytest.raises(ValueError, match="would delete .*run.toml"):
        out_dir(out, overwrite=True, inputs=[out / "run.toml"])
    monkeypatch.chdir(out)
    with pytest.raises(ValueError, match="would delete"):
        out_dir(tmp_path, overwrite=True)
    assert (out / "run.toml").exists()


@pytest.mark.parametrize("argv, message", [
    (["study", "--duration", "0"], "--duration: '0': must be > 0"),
    (["road", "--duration", "-1"], "--duration: '-1': must be > 0"),
    (["road", "--class", "Z"], "invalid choice: 'Z'"),
    (["comfort", "x.csv", "--exposure-h", "nan"], "--exposure-h: 'nan': must be > 0"),
    (["demo", "--nz", "1.5"], "'1.5' is not an integer"),
    (["--fp32", "demo"], "unrecognized arguments: --fp32"),
])
def test_nonsense_options_are_refused(argv, message, capsys):
    check(argv, capsys, message)


def test_ctrl_c_before_the_run_loop_is_a_clean_stop(tmp_path, capsys, monkeypatch):
    import taichi_leaf

    def compiling(**kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(taichi_leaf, "init", compiling)
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err


def test_a_gpu_arch_without_a_gpu_is_an_error_not_a_crash():
    code = ("import taichi_leaf\ntry:\n    print(taichi_leaf.init('gpu'))\nexcept ValueError as e:\n"
            "    print(e)\n    raise SystemExit(2)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 2), r.stderr                 # 0 where a GPU exists; never 139 (segfault)
    if r.returncode == 2:
        assert "no CUDA or VULKAN device" in r.stdout


@pytest.mark.parametrize("name, message", [("TAICHI_LEAF_OPTIMIZE", r"use 0 \(fast compile\) or 1"),
                                           ("TAICHI_LEAF_FRONTEND_MEMO", r"use 1 \(memoised front end")])
def test_a_bad_taichi_leaf_environment_variable_is_named_before_taichi_restarts(monkeypatch, name, message):
    import taichi_leaf

    monkeypatch.setenv(name, "yes")
    with pytest.raises(ValueError, match=f"{name}='yes': {message}"):
        taichi_leaf.init("cpu")
    assert taichi_leaf.is_initialised()     # the session's Taichi is untouched


def test_json_has_no_nan_or_infinity():
    text = dumps_json({"secant_N_m": math.nan, "rows": [1.0, np.float64(np.inf)], "ok": np.float64(2.0)})
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert back["secant_N_m"] is None and back["rows"] == [1.0, None] and back["ok"] == 2.0
    assert back["non_finite"] == ["secant_N_m = nan", "rows[1] = inf"]


def test_a_stale_kernel_cache_lock_is_removed_with_a_warning_and_a_fresh_one_kept(tmp_path):
    """A process killed while holding Taichi's cache lock leaves ticache.lock behind, and every later process
    then compiles every kernel anew; init removes a lock older than CACHE_LOCK_STALE_S, never a held one."""
    import os
    import time

    import taichi_leaf

    lock = tmp_path / "ticache.lock"
    assert not taichi_leaf.clear_stale_cache_lock(tmp_path)                 # none: nothing to do
    lock.touch()
    assert not taichi_leaf.clear_stale_cache_lock(tmp_path) and lock.exists()   # held now: kept
    old = time.time() - taichi_leaf.CACHE_LOCK_STALE_S - 60
    os.utime(lock, (old, old))
    with pytest.warns(UserWarning, match="stale Taichi kernel-cache lock"):
        assert taichi_leaf.clear_stale_cache_lock(tmp_path)
    assert not lock.exists()
