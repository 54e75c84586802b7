"""Runs that survive interruption, bounded memory and honest size checks (README, "Interruption,
checkpoints and resume"): a stand run stopped by SIGTERM, killed by SIGKILL and stopped by SIGINT, resumed
each time, ends with the records of an uninterrupted run; the records' memory does not grow with the duration;
a run that cannot fit is refused, naming its key, before any kernel runs."""

import gc
import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from taichi_leaf import io
from taichi_leaf.checkpoint import Checkpoints
from taichi_leaf.cli import main
from taichi_leaf.fe.solver import run
from taichi_leaf.leafspring import stages
from taichi_leaf.ride.linear_model import Vehicle
from taichi_leaf.ride.vehicle import SignalRecord

MESHES = Path(__file__).resolve().parents[1] / "meshes"
# stand_small at 50 Hz, one cycle after the ramp: 40,000 steps, 300 record rows
STAND = (f'[run]\nkind = "stand"\nspring = "{(MESHES / "stand_small.toml").as_posix()}"\nfriction = "rusty_dry"\n'
         f'state = "pre.npz"\n[stand]\namplitude = 0.001\nfrequency = 50.0\ncycles = 1\noffset = 0.001\n')


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted stand run (its preload saved to pre.npz, which the other runs reuse)."""
    folder = tmp_path_factory.mktemp("stand")
    (folder / "stand.toml").write_text(STAND)
    assert main(["run", str(folder / "stand.toml"), "--out", str(folder / "ref")]) == 0
    return folder


def _progress(out):
    """Share of the run's steps done at its last checkpoint (0 before the first)."""
    try:
        with np.load(out / "checkpoint.npz") as z:
            loop = json.loads(str(z["meta"]))["parts"]["loop"]
        return loop["done"] / loop["total"]
    except (OSError, ValueError, KeyError, EOFError):
        return 0.0


def _stop_at(run_file, out, share, sig, *options):
    """Start `taichi-leaf run` in a process, send ``sig`` once its checkpoints pass ``share`` of the run;
    returns (exit code, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "taichi_leaf.cli", "run", str(run_file), "--out", str(out),
                          "--checkpoint-every", "0.05", *options], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    t0 = time.monotonic()
    while _progress(out) < share and p.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.02)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    return p.returncode, err


def test_stand_run_stops_cleanly_on_sigterm_and_sigint_and_resumes_after_kill_9_to_the_same_result(
        reference, monkeypatch, capsys):
    run_file, out = reference / "stand.toml", reference / "cut"
    rc, err = _stop_at(run_file, out, 0.25, signal.SIGTERM)
    report = json.loads((out / "report.json").read_text())
    assert rc == 143 and report["status"] == "interrupted" and report["signal"] == "SIGTERM", err
    assert 0 < report["stand"]["simulated_s"] < report["stand"]["duration_s"] and report["stand"]["loop_area_J"] is None
    rows = len(io.read_csv(out / "force_deflection.csv")["time_s"])
    assert rows > 1 and "--resume" in err
    rc, err = _stop_at(run_file, out, 0.5, signal.SIGKILL, "--resume")
    assert rc == -signal.SIGKILL, err
    assert len(io.read_csv(out / "force_deflection.csv")["time_s"]) > rows

    # Ctrl-C of the resumed run in this process, sent from its own checkpoint writes once past 75 % (no race
    # with a poll). Python's Ctrl-C handler is set for it: a background job (`cmd &`, as CI starts the suite)
    # ignores SIGINT, and so does a run loop then (interrupt.deferred keeps an ignored signal ignored).
    write = Checkpoints.write

    def write_then_ctrl_c(self, **parts):
        write(self, **parts)
        if "loop" in parts and parts["loop"][0]["done"] > 0.75 * parts["loop"][0]["total"]:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Checkpoints, "write", write_then_ctrl_c)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    argv = ["run", str(run_file), "--out", str(out), "--resume", "--checkpoint-every", "0.05"]
    try:
        assert main(argv) == 130
    finally:
        signal.signal(signal.SIGINT, old)
    assert json.loads((out / "report.json").read_text())["signal"] == "SIGINT"
    monkeypatch.undo()
    assert main(argv) == 0
    assert not (out / "checkpoint.npz").exists()
    # the fused CPU loop is serial: the same numbers to round-off of each file's largest value (the energy
    # sums and the clamp force are reductions of parallel kernels, at 1e-16 of their terms)
    for name in ("force_deflection.csv", "energy.csv"):
        a, b = io.read_csv(reference / "ref" / name), io.read_csv(out / name)
        scale = max(np.abs(v).max() for k, v in a.items() if k != "step")
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-12 * scale, err_msg=f"{name} {k}")
        print(f"\nresumed against uninterrupted, {name}: {len(a['time_s'])} rows, largest difference "
              f"{max(np.abs(b[k] - a[k]).max() for k in a) / scale:.2g} of the largest value")
    ref, back = (json.loads((f / "report.json").read_text())["stand"] for f in (reference / "ref", out))
    assert back["loop_area_J"] == pytest.approx(ref["loop_area_J"], rel=1e-9)
    assert [s.time for s in io.read_series(out)] == [s.time for s in io.read_series(reference / "ref")]


def test_unstable_stand_run_keeps_its_records_and_says_why(reference, capsys):
    run_file = reference / "wild.toml"
    run_file.write_text(STAND.replace("amplitude = 0.001", "amplitude = 1.0"))
    assert main(["run", str(run_file), "--out", str(reference / "wild")]) == 3
    report = json.loads((reference / "wild" / "report.json").read_text())
    assert report["status"] == "unstable" and report["time_s"] > 0 and str(report["step"]) in report["error"]
    assert len(io.read_csv(reference / "wild" / "force_deflection.csv")["time_s"]) > 1
    assert "unstable" in capsys.readouterr().err


def test_interrupted_preload_reports_its_stage(reference, monkeypatch):
    from taichi_leaf.leafspring import experiment

    def stop(cfg):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiment, "preload_for", stop)
    assert main(["run", str(reference / "stand.toml"), "--out", str(reference / "early")]) == 130
    report = json.loads((reference / "early" / "report.json").read_text())
    assert report["status"] == "interrupted" and report["stage"] == "preload" and report["signal"] == "SIGINT"


def _held():
    """Bytes allocated and not garbage by this package, numpy and this test: not Taichi's own (its kernel
    launches keep ~56 B per array argument in a cache that levels off at ~30 kB), nor what other threads of
    the process allocate meanwhile (the session's Dask client, when the sweep tests ran in this worker before:
    ~130 B per sample's time here, its heartbeats and logs)."""
    gc.collect()
    keep = [tracemalloc.Filter(True, pattern) for pattern in ("*/taichi_leaf/*", "*/numpy/*", __file__)]
    snap = tracemalloc.take_snapshot().filter_traces(keep)
    return sum(s.size for s in snap.statistics("filename"))


def test_stand_record_memory_does_not_grow_with_the_duration(reference, tmp_path):
    """The run loop with its records streamed over 20 and 80 more samples: what stays allocated grows by
    less than 16 bytes per sample; with the history kept, by a row's ~300."""
    pre = stages.load_stage(reference / "pre.npz")
    grown = {}
    for keep in (False, True):
        csv = io.CSVAppender(tmp_path / f"fd_{keep}.csv", stages.STAND_CSV)
        st, _, _, every, _, record = stages.stand_state(pre, 1e-4, 500.0, cycles=3, csv=csv, keep_history=keep)
        run(st, 5 * every * st.dt, out_dir=tmp_path / f"warm_{keep}", progress=False, on_sample=record)
        tracemalloc.start()
        held = [_held()]            # (the first call compiles the filter's pattern)
        for samples in (20, 80):
            run(st, samples * every * st.dt, out_dir=tmp_path / f"{samples}_{keep}", progress=False, on_sample=record)
            held.append(_held())
        tracemalloc.stop()
        csv.close()
        grown[keep] = (held[2] - held[1]) / 80
    print(f"\nstand run loop: retained memory grows by {grown[False]:.1f} B per sample streamed, "
          f"{grown[True]:.0f} B with the history kept")
    assert grown[False] < 16 and grown[True] > 100


def test_signals_stream_in_blocks_equal_to_the_whole_record_in_bounded_memory(tmp_path):
    """SignalRecord's blocks against one block over the whole record (the first and last block see the
    record's ends), and its traced peak over 8,000 and 32,000 samples: it grows by less than 16 B per sample
    (the garbage numpy and scipy leave for the collector)."""
    loaded = SimpleNamespace(vehicle=Vehicle())
    t = np.arange(8001) / 4000.0
    w = 2 * np.pi * np.array([1.3, 7.0, 31.0])
    rows = np.column_stack([t, *(1e-2 * np.sin(f * t) for f in w), *(1e-2 * f * np.cos(f * t) for f in w), t ** 2])

    def record(rows, block, path=None):
        rec = SignalRecord(loaded, lambda ts: 1e-3 * np.sin(ts), 4, path)
        rec.BLOCK = block
        for r in rows:
            rec.append(tuple(r))
        rec.close()
        return rec

    whole = record(rows, 10 ** 9).columns()
    parts = record(rows, 50).columns()
    for k, v in whole.items():
        np.testing.assert_allclose(parts[k], v, rtol=0, atol=1e-12 * np.abs(v).max(), err_msg=k)
    peaks = []
    for n in (1, 4):                    # 8,000 and 32,000 samples of 4 kHz
        long = np.tile(rows[:-1], (n, 1))
        long[:, 0] = np.arange(len(long)) / 4000.0
        tracemalloc.start()
        record(long, 256, tmp_path / f"signals_{n}.csv")
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    print(f"\nsignals record, traced peak: {peaks[0] / 1e6:.2f} MB over 8,000 samples, {peaks[1] / 1e6:.2f} MB "
          f"over 32,000")
    assert (peaks[1] - peaks[0]) / 24000 < 16          # a kept sample costs ~300 B


@pytest.mark.parametrize("argv, text, key", [
    (["run", "{file}"], STAND.replace("cycles = 1", "cycles = 1000000"), "[stand] cycles = 1000000"),
    (["run", "{file}"], STAND.replace('kind = "stand"', 'kind = "road"').split("[stand]")[0]
     + "[road]\nduration = 1e9\n[mesh]\nthrough_thickness = 1\n", "[road] duration"),
    (["road", "--duration", "1e9", "--out", "{out}/road.csv"], None, "--duration"),
])
def test_a_run_that_cannot_fit_is_refused_before_it_starts_naming_the_key(tmp_path, capsys, argv, text, key):
    file = tmp_path / "run.toml"
    if text:
        file.write_text(text.replace('state = "pre.npz"\n', ""))
    t0 = time.perf_counter()
    assert main([a.format(file=file, out=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert key in err and ("memory" in err or "disk" in err or "tables hold" in err), err
    assert time.perf_counter() - t0 < 10 and not (tmp_path / "road.csv").exists()


def test_road_estimate_brackets_a_measured_fibre_step(tmp_path):
    """A fibre scaling the State fits to the model (study's "auto") reaches at most its target step: the
    estimate's steps run from the target's (fewest) to the unscaled step's (most), their ratio the steps'
    (every stage of a road run takes a number of steps inversely proportional to dt)."""
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.budget import _mesh_step, _preload_steps, road_estimate
    from taichi_leaf.ride.study import ROAD_MESH, remesh, road_solver
    spring = remesh(load_spring(Path(__file__).resolve().parents[1] / "meshes" / "default_7leaf.toml"), ROAD_MESH)
    solver = road_solver(None, "auto")
    _, dt, most, _ = _mesh_step(spring, solver)
    r = road_estimate(dict(spring=spring, solver=solver), tmp_path, 2.0, cases=3, jobs=1)
    assert most == solver.fibre_scaling_dt > dt
    assert r["steps"] / r["steps_min"] == pytest.approx(most / dt, rel=1e-12)
    fixed = road_estimate(dict(spring=spring, solver=road_solver()), tmp_path, 2.0, cases=3, jobs=1)
    assert fixed["steps"] == fixed["steps_min"] == pytest.approx(r["steps"], rel=1e-12)
    # three cases from one preload and static load (a study's friction) save two of them
    shared = road_estimate(dict(spring=spring, solver=solver), tmp_path, 2.0, cases=3, jobs=1, setups=1)
    assert r["steps"] - shared["steps"] == pytest.approx(2 * 2 * _preload_steps(spring, dt), rel=1e-9)
