"""Friction uncertainty to comfort (taichi_leaf.ride.uncertainty; issue 12 item 4): the design's moments against
Table 2, a model linear in mu through the same propagation (design, sweep on the session's LocalCluster,
chaos fit, band) against its analytic band, bad input, and `taichi-leaf uncertainty` on the small spring,
its first case against a serial run of it (the sweep engine's real-spring check)."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
from scipy.stats import norm

from taichi_leaf.fe.contact import friction_presets
from taichi_leaf.ride import sweep
from taichi_leaf.ride import uncertainty as uq

MESHES = Path(__file__).resolve().parents[1] / "meshes"
cloudpickle.register_pickle_by_value(sys.modules[__name__])     # the workers cannot import this test module
TABLE2 = {"dry_clean": (0.151, 0.0104, 0.150, 0.0080), "graphite_grease": (0.119, 0.0092, 0.120, 0.0092),
          "rusty_dry": (0.360, 0.0438, 0.310, 0.0300)}       # the paper's Table 2: mu_s, sigma, mu_k, sigma


def test_design_has_the_table2_means_and_sigmas():
    """1024 Sobol points per surface: sample mean and standard deviation of mu_s and mu_k against Table 2
    within 3 standard errors of a random sample of that size (mean 3 sigma / sqrt(N), std 3 sigma /
    sqrt(2 (N - 1))); the quasi-random design is deterministic and does better (observed < 0.1 % of sigma
    for the mean). The first point is the mean itself."""
    n = 1024
    for name, f in friction_presets().items():
        d = uq.design(f, n)
        assert d.nodes.shape == (2, n)
        for row, (mean, sigma) in enumerate((TABLE2[name][:2], TABLE2[name][2:])):
            x = d.nodes[row]
            assert x[0] == pytest.approx(mean, rel=1e-12)
            assert abs(x.mean() - mean) < 3 * sigma / math.sqrt(n), (name, row, x.mean())
            assert abs(x.std(ddof=1) - sigma) < 3 * sigma / math.sqrt(2 * (n - 1)), (name, row, x.std(ddof=1))
        fr = d.frictions()
        assert fr[5].mu_s == d.nodes[0, 5] and fr[5].mu_k == d.nodes[1, 5] and fr[5].gamma == f.gamma


LINEAR = (0.2, 1.5, -0.8)       # y = a + b mu_s + c mu_k


def linear_case(p, setup, progress, folder):
    """A stand-in model linear in mu (the same row keys as a road case)."""
    a, b, c = LINEAR
    y = a + b * setup["mu_s"] + c * setup["mu_k"]
    return dict(**p["tags"], road_class=p["road_class"], A8_m_s2=y, T_percent=100 * y)


def test_linear_model_band_matches_the_analytic_band(dask_client, tmp_path):
    """Design, sweep (LocalCluster), chaos fit and band of y = a + b mu_s + c mu_k: mean a + b m_s + c m_k and
    std sqrt(b^2 s_s^2 + c^2 s_k^2) to round-off of the least-squares fit (1e-9); the band's ends at
    mean +- 1.95996 std within 3 standard errors of a quantile of BAND_POINTS random points
    (sqrt(p (1 - p) / M) / phi(z_p) std; the Sobol points do better)."""
    presets = friction_presets()
    designs = {s: uq.design(presets[s], 5) for s in ("rusty_dry", "graphite_grease")}
    frictions, tags = uq.sample_frictions(designs)
    cases = tuple(sweep.Case(f"{k}_A", dict(road_class="A", tags=tags[k]), k) for k in frictions)
    sw = sweep.Sweep("linear", linear_case, cases, {}, lambda p: p, {k: dict(mu_s=f.mu_s, mu_k=f.mu_k)
                                                                       for k, f in frictions.items()}, arch=None)
    rows = sweep.run(sw, tmp_path, dask_client=dask_client, progress=False)
    got = {(r["surface_condition"], r["metric"]): r for r in uq.bands(rows, designs)}
    a, b, c = LINEAR
    z, p = norm.ppf(0.975), 0.025
    quantile_se = math.sqrt(p * (1 - p) / uq.BAND_POINTS) / norm.pdf(z)
    for s, (ms, ss, mk, sk) in ((s, TABLE2[s]) for s in designs):
        for metric, scale in (("A8_m_s2", 1.0), ("T_percent", 100.0)):
            mean, std = scale * (a + b * ms + c * mk), scale * math.hypot(b * ss, c * sk)
            r = got[s, metric]
            assert r["mean"] == pytest.approx(mean, rel=1e-9) and r["std"] == pytest.approx(std, rel=1e-9)
            assert abs(r["band_low"] - (mean - z * std)) < 3 * quantile_se * std
            assert abs(r["band_high"] - (mean + z * std)) < 3 * quantile_se * std
            assert r["fit_rms_residual"] < 1e-12 * scale and r["samples"] == 5
    # the difference rusty - graphite on the same road: x_a - x_b ~ N(mean_a - mean_b, hypot(std_a, std_b)), and
    # R = 100 (x_a / x_b - 1) has P(R <= q) = Phi(((1 + q/100) mean_b - mean_a) / sqrt(std_a^2 + (1 + q/100)^2 std_b^2))
    # (x_b > 0: 18 std from 0); each band end's probability level within 3 standard errors of a quantile's
    (d,) = [r for r in uq.differences(rows, designs, metrics={"A8_m_s2": ""}) if r["road_class"] == "A"]
    (ms_a, ss_a, mk_a, sk_a), (ms_b, ss_b, mk_b, sk_b) = TABLE2["rusty_dry"], TABLE2["graphite_grease"]
    mean_a, mean_b = a + b * ms_a + c * mk_a, a + b * ms_b + c * mk_b
    std_a, std_b = math.hypot(b * ss_a, c * sk_a), math.hypot(b * ss_b, c * sk_b)
    assert d["pair"] == "rusty_dry vs graphite_grease" and \
        abs(d["difference_mean"] - (mean_a - mean_b)) < 3 * math.hypot(std_a, std_b) / math.sqrt(uq.BAND_POINTS)
    for end, level in (("low", p), ("high", 1 - p)):
        assert abs(d[f"difference_{end}"] - (mean_a - mean_b + norm.ppf(level) * math.hypot(std_a, std_b))) < \
            3 * quantile_se * math.hypot(std_a, std_b)
        ratio = 1 + d[f"relative_{end}_percent"] / 100
        cdf = norm.cdf((ratio * mean_b - mean_a) / math.hypot(std_a, ratio * std_b))
        assert abs(cdf - level) < 3 * math.sqrt(p * (1 - p) / uq.BAND_POINTS), (end, cdf)
    o = uq.overlaps(list(got.values()))
    ra, ga = got["rusty_dry", "A8_m_s2"], got["graphite_grease", "A8_m_s2"]
    assert len(o) == 1 and o[0]["overlap"] == (ra["band_low"] <= ga["band_high"] and ga["band_low"] <= ra["band_high"])


def test_bad_input_is_refused_before_anything_runs(tmp_path):
    from taichi_leaf.cli import main

    f = friction_presets()["rusty_dry"]
    with pytest.raises(ValueError, match=r"--samples 2: an order-1 expansion .* has 3 terms"):
        uq.design(f, 2)
    with pytest.raises(ValueError, match=r"--samples 5: an order-2 expansion .* has 6 terms"):
        uq.design(f, 5, order=2)
    with pytest.raises(ValueError, match=r"no standard deviation"):
        uq.design(type(f)(0.3, name="custom"), 4)
    base = ["uncertainty", "--spring", str(MESHES / "stand_small.toml"), "--classes", "A", "--duration", "1.0"]
    assert main(base + ["--samples", "2", "--out", str(tmp_path / "a")]) == 2
    assert main(base + ["--samples", "0", "--out", str(tmp_path / "b")]) == 2
    assert main(base + ["--frictions", "teflon", "--out", str(tmp_path / "c")]) == 2
    assert main(base + ["--classes", "Z", "--out", str(tmp_path / "d")]) == 2
    assert not any((tmp_path / n / "results").exists() for n in "abcd")


SERIAL = """
import json, sys
import taichi_leaf
taichi_leaf.init(arch="cpu", threads=1)
from taichi_leaf.ride import study, sweep, uncertainty as uq
from taichi_leaf.fe.contact import friction_preset
spring, folder = sys.argv[1:]
designs = {"rusty_dry": uq.design(friction_preset("rusty_dry"), 3)}
sw = uq.uncertainty_sweep(spring, designs, ("A",), 1, 1.0, study.ROAD_MESH, 0.05, 0.0, (1e-5, None), "cpu")
c = sw.cases[0]
row = sw.case_fn(c.params, sw.setup_fn(sw.setups[c.setup]), lambda a: None, f"{folder}/{c.key}")
print(json.dumps(dict(hash=sweep.digest(sw.content()), key=c.key, row=row)))
"""
TIMINGS = ("wall_s", "real_time_factor", "preload_wall_s", "static_wall_s")


def test_cli_uncertainty_on_the_small_spring(dask_client, tmp_path):
    """`taichi-leaf uncertainty` on stand_small through --scheduler (the session's cluster): one surface, class A,
    3 points (order 1's minimum), 1 s roads, mass-scaled to 1e-5 s (a test of the command, not of the physics):
    its files, the sampled mu = the design's, the figure. The engine's real-spring check: the first case run
    again serially, at the same time, in a fresh process on one Taichi thread (each worker has one too) from the
    same sweep definition (hash): every row value but the wall times, and signals.csv, equal bit for bit."""
    from taichi_leaf.cli import main

    out, spring = tmp_path / "u", str(MESHES / "stand_small.toml")
    serial = subprocess.Popen([sys.executable, "-c", SERIAL, spring, str(tmp_path / "serial")], stdout=subprocess.PIPE,
                              text=True)
    assert main(["uncertainty", "--spring", spring, "--frictions", "rusty_dry", "--classes", "A", "--samples", "3",
                 "--duration", "1.0", "--fade", "0.05", "--skip", "0", "--mass-scaling-dt", "1e-5", "--out", str(out),
                 "--scheduler", dask_client.scheduler.address]) == 0
    with open(out / "uncertainty.csv") as fh:
        bands = list(csv.DictReader(fh))
    assert [(b["surface_condition"], b["metric"]) for b in bands] == [("rusty_dry", "A8_m_s2"), ("rusty_dry", "T_percent")]
    with open(out / "sweep.csv") as fh:
        runs = list(csv.DictReader(fh))
    d = uq.design(friction_presets()["rusty_dry"], 3)
    assert [float(r["mu_s"]) for r in runs] == list(d.nodes[0]) and [float(r["mu_k"]) for r in runs] == list(d.nodes[1])
    b = bands[0]
    assert float(b["band_low"]) < float(b["mean"]) < float(b["band_high"]) and float(b["runs_min"]) > 0
    assert float(b["paper"]) == pytest.approx(0.365)
    assert json.loads((out / "uncertainty.json").read_text())["samples"] == 3
    assert "Do the surfaces' A(8) bands overlap?" in (out / "uncertainty.md").read_text()
    assert (out / "differences.csv").read_text().splitlines() == [",".join(uq.DIFFERENCE_COLUMNS)]   # one surface
    assert (out / "fig_uncertainty.png").stat().st_size > 10_000
    ref = json.loads(serial.communicate(timeout=600)[0].splitlines()[-1])
    assert serial.returncode == 0 and ref["key"] == "rusty_dry_q0_A"
    assert ref["hash"] == json.loads((out / "sweep.json").read_text())["hash"]
    row = json.loads((out / "results" / "rusty_dry_q0_A.json").read_text())
    assert {k: v for k, v in row.items() if k not in TIMINGS} == {k: v for k, v in ref["row"].items() if k not in TIMINGS}
    assert (out / "cases" / "rusty_dry_q0_A" / "signals.csv").read_text() == \
        (tmp_path / "serial" / "rusty_dry_q0_A" / "signals.csv").read_text()
