"""The sweep engine (taichi_leaf.ride.sweep, Dask distributed; issue 12 item 5): a LocalCluster sweep against the
serial run of the same cases, an interrupted sweep resumed, the definition check and bad scheduler addresses.
The real-spring case against its serial run: tests/test_uncertainty.py (one sweep serves both).

Bit-for-bit comparisons are sound here because each case is deterministic: serial Python loops."""

import math
import sys
import time
from pathlib import Path

import cloudpickle
import pytest

from taichi_leaf.ride import sweep

MESHES = Path(__file__).resolve().parents[1] / "meshes"
cloudpickle.register_pickle_by_value(sys.modules[__name__])     # the workers cannot import this test module


@pytest.fixture
def cluster(dask_client):
    """The session's LocalCluster (2 processes, 1 thread each; conftest)."""
    return dask_client


def toy_setup(p):
    return dict(scale=p["scale"])


def toy_case(p, setup, progress, folder):
    """A cheap deterministic case: a serial sum of 20,000 terms; records that it ran in its folder."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / "ran").write_text("1")
    value = 0.0
    for i in range(1, 20001):
        value += math.sin(i * p["x"]) / i
        if i % 5000 == 0:
            progress(0.25)
    return dict(x=p["x"], value=setup["scale"] * value)


def toy_sweep(n=8, version=1):
    cases = tuple(sweep.Case(f"c{i}", dict(x=0.1 * i + 0.05), "odd" if i % 2 else "even") for i in range(n))
    return sweep.Sweep("toy", toy_case, cases, dict(version=version), toy_setup,
                       dict(odd=dict(scale=1.0), even=dict(scale=-2.0)), arch=None)


def serial(sw, folder):
    """The cases run one after the other in this process: the reference."""
    return [sw.case_fn(c.params, sw.setup_fn(sw.setups[c.setup]), lambda amount: None, folder / c.key)
            for c in sw.cases]


def test_local_cluster_sweep_equals_the_serial_run(cluster, tmp_path):
    sw = toy_sweep()
    rows = sweep.run(sw, tmp_path / "s", scheduler=cluster.scheduler.address, progress=True)
    ref = serial(sw, tmp_path / "ref")
    assert rows == ref                                   # bit for bit (== on the floats), in case order
    assert sorted(p.stem for p in (tmp_path / "s" / "results").glob("*.json")) == [c.key for c in sw.cases]
    lines = (tmp_path / "s" / "sweep.csv").read_text().splitlines()
    assert lines[0] == "x,value" and len(lines) == 9 and float(lines[2].split(",")[1]) == ref[1]["value"]
    assert all((tmp_path / "s" / "cases" / c.key / "ran").is_file() for c in sw.cases)


def test_interrupted_sweep_resumes_only_the_missing_cases(cluster, tmp_path):
    """Stopped deterministically: the client's callback raises after the 3rd result is written (the sweep's
    own LocalCluster closes, its workers end); the rerun with resume runs exactly the 5 cases without a
    result file, and the table equals the uninterrupted one."""
    sw, out = toy_sweep(), tmp_path / "s"

    def stop_after_3(row, written):
        if written == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run(sw, out, workers=2, progress=False, on_result=stop_after_3)
    kept = {p.stem for p in (out / "results").glob("*.json")}
    assert len(kept) == 3
    for marker in (out / "cases").glob("*/ran"):
        marker.unlink()
    ran = []
    rows = sweep.run(sw, out, resume=True, dask_client=cluster, progress=False,
                     on_result=lambda row, n: ran.append(row["x"]))
    missing = [c for c in sw.cases if c.key not in kept]
    assert sorted(ran) == sorted(c.params["x"] for c in missing) and len(ran) == 5
    assert {p.parent.name for p in (out / "cases").glob("*/ran")} == {c.key for c in missing}
    assert rows == serial(sw, tmp_path / "ref")
    ran.clear()
    assert sweep.run(sw, out, resume=True, dask_client=cluster, progress=False) == rows and ran == []


def test_resume_of_another_definition_is_refused(tmp_path):
    sweep.prepare(toy_sweep(), tmp_path)
    with pytest.raises(ValueError, match=r"sweep\.json: --resume refused.*definition\.version: 1 there, 2 now"):
        sweep.prepare(toy_sweep(version=2), tmp_path, resume=True)
    with pytest.raises(ValueError, match=r"cases only now: c8"):
        sweep.prepare(toy_sweep(n=9), tmp_path, resume=True)
    assert sweep.prepare(toy_sweep(), tmp_path, resume=True) == set()
    with pytest.raises(ValueError, match=r"no sweep definition to resume"):
        sweep.prepare(toy_sweep(), tmp_path / "empty", resume=True)


def test_bad_scheduler_addresses(monkeypatch, tmp_path):
    from taichi_leaf.cli import main

    with pytest.raises(ValueError, match=r"--scheduler nonsense:::: no Dask scheduler answers there"):
        with sweep.client("nonsense:::"):
            pass
    monkeypatch.setattr(sweep, "CONNECT_S", 1)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"--scheduler tcp://127.0.0.1:1: no Dask scheduler"):
        with sweep.client("tcp://127.0.0.1:1"):       # nothing listens on port 1
            pass
    assert time.perf_counter() - t0 < 30            # refused within the connect timeout (not a hang)
    with pytest.raises(ValueError, match=r"--jobs 2 and --scheduler"):
        with sweep.client("tcp://127.0.0.1:1", workers=2):
            pass
    args = ["study", "--spring", str(MESHES / "stand_small.toml"), "--frictions", "dry_clean", "--classes", "A",
            "--duration", "1.1", "--fade", "0.05", "--skip", "0.1"]
    assert main(args + ["--out", str(tmp_path / "a"), "--scheduler", "nonsense:::"]) == 2
    assert not (tmp_path / "a" / "results").exists() or not any((tmp_path / "a" / "results").iterdir())
    assert main(args + ["--out", str(tmp_path / "b"), "--resume"]) == 2          # no sweep.json there
    assert main(args + ["--out", str(tmp_path / "c"), "--resume", "--overwrite"]) == 2
