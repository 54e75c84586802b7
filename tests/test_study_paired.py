"""Paired statistics of the Table 5 study over road seeds (issue 12, item 1): hand computations on synthetic
rows (numpy only, no FE) and one small `taichi-leaf study --seeds 2` run."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.ride import study_stats as ss

MESHES = Path(__file__).resolve().parents[1] / "meshes"
T975 = {1: 12.706204736174707, 2: 4.302652729749464, 3: 3.182446305284263}    # t(0.975, dof), tables
PAPER = {("rusty_dry", "A"): (0.365, 32.3, -30.2), ("graphite_grease", "A"): (0.265, 43.6, -32.8),
         ("dry_clean", "A"): (0.276, 41.5, -32.4), ("rusty_dry", "B"): (0.579, 40.2, -32.1),
         ("graphite_grease", "B"): (0.514, 48.5, -33.7), ("dry_clean", "B"): (0.518, 47.2, -33.5)}
KEYS = ("A8_m_s2", "T_percent", "E_dB_paper_convention", "E_dB", "rms_axle_m_s2", "rms_body_m_s2", "rms_seat_m_s2")


def synthetic_rows(seeds=(1, 2, 3, 4)):
    """Road effect per (class, seed) shared by every surface (common random numbers) times a surface factor
    plus a small per-case scatter: {(surface, class, seed): row}."""
    rng = np.random.default_rng(7)
    factor = {"dry_clean": 1.04, "rusty_dry": 1.20, "graphite_grease": 1.0}
    rows = []
    for road_class, level in (("A", 1.0), ("B", 2.0)):
        road = {s: level * (1 + 0.3 * rng.standard_normal()) for s in seeds}
        for surface, f in factor.items():
            for s in seeds:
                v = road[s] * f * (1 + 0.01 * rng.standard_normal(len(KEYS)))
                rows.append(dict(surface_condition=surface, road_class=road_class, seed=s,
                                 case=f"{surface}_{road_class}_s{s}", **dict(zip(KEYS, map(float, v)))))
    return rows


def test_mean_interval_by_hand():
    x = [1.0, 2.0, 4.0]
    m, h, n = ss.mean_interval(x)
    s = math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2)
    assert n == 3 and m == pytest.approx(7 / 3) and h == pytest.approx(T975[2] * s / math.sqrt(3), rel=1e-12)
    m, h, n = ss.mean_interval([0.5])
    assert (m, n) == (0.5, 1) and math.isnan(h)


def test_paired_rows_against_a_hand_computation():
    rows = synthetic_rows()
    out = {(p["pair"], p["road_class"], p["metric"]): p for p in ss.paired(rows, PAPER)}
    assert len(out) == 2 * 2 * 5                               # pairs x classes x metrics
    by = {(r["surface_condition"], r["road_class"], r["seed"]): r for r in rows}
    for a, label in (("rusty_dry", "rusty_dry vs graphite_grease"), ("dry_clean", "dry_clean vs graphite_grease")):
        for c in ("A", "B"):
            for key, (metric, index) in ss.PAIRED_METRICS.items():
                d = np.array([100 * (by[a, c, s][key] / by["graphite_grease", c, s][key] - 1) for s in (1, 2, 3, 4)])
                half = T975[3] * d.std(ddof=1) / 2.0
                p = out[label, c, metric]
                assert p["n_seeds"] == 4 and p["seeds"] == "1 2 3 4"
                assert p["mean_percent"] == pytest.approx(d.mean(), rel=1e-12)
                assert p["ci95_low_percent"] == pytest.approx(d.mean() - half, rel=1e-12)
                assert p["ci95_high_percent"] == pytest.approx(d.mean() + half, rel=1e-12)
                assert p["significant"] == bool(d.mean() - half > 0 or d.mean() + half < 0)
                if index is None:
                    assert math.isnan(p["paper_percent"]) and p["sign_agrees_with_paper"] is None
                else:
                    ref = 100 * (PAPER[a, c][index] / PAPER["graphite_grease", c][index] - 1)
                    assert p["paper_percent"] == pytest.approx(ref)
                    assert p["sign_agrees_with_paper"] == (d.mean() * ref > 0)
    rusty_a8 = out["rusty_dry vs graphite_grease", "A", "A(8)"]
    assert rusty_a8["paper_percent"] == pytest.approx(37.74, abs=0.01)          # the paper's +38 %
    assert out["rusty_dry vs graphite_grease", "A", "T"]["paper_percent"] == pytest.approx(-25.92, abs=0.01)
    # +20 % on a common road with 1 % scatter: significant, same sign as the paper's
    assert rusty_a8["significant"] and rusty_a8["sign_agrees_with_paper"]
    assert rusty_a8["verdict"].startswith("reproduced")
    # common random numbers: the paired interval is far narrower than the unpaired one (road spread 30 %)
    a = [by["rusty_dry", "A", s]["A8_m_s2"] for s in (1, 2, 3, 4)]
    b = [by["graphite_grease", "A", s]["A8_m_s2"] for s in (1, 2, 3, 4)]
    unpaired = 100 * math.hypot(ss.mean_interval(a)[1], ss.mean_interval(b)[1]) / np.mean(b)
    assert rusty_a8["ci95_high_percent"] - rusty_a8["mean_percent"] < 0.2 * unpaired


def test_twin_pair_is_zero_exactly():
    """The same friction twice on the same roads: every paired difference is 0, the interval [0, 0], not
    significant."""
    rows = [dict(r, surface_condition="graphite_grease") for r in synthetic_rows()
            if r["surface_condition"] == "rusty_dry"]
    twin = rows + [dict(r, surface_condition="rusty_dry") for r in rows]
    for p in ss.paired(twin, PAPER, pairs=(("rusty_dry", "graphite_grease"),)):
        assert p["mean_percent"] == 0.0 and p["ci95_low_percent"] == 0.0 == p["ci95_high_percent"]
        assert p["significant"] is False


def test_tables_files(tmp_path):
    rows = synthetic_rows()
    table, pairs = ss.write_tables(rows, tmp_path, PAPER)
    t = {(r["surface_condition"], r["road_class"]): r for r in table}
    x = [r["A8_m_s2"] for r in rows if r["surface_condition"] == "rusty_dry" and r["road_class"] == "B"]
    assert t["rusty_dry", "B"]["A8_m_s2"] == pytest.approx(np.mean(x))
    assert t["rusty_dry", "B"]["A8_ci95"] == pytest.approx(T975[3] * np.std(x, ddof=1) / 2)
    assert t["rusty_dry", "B"]["n_seeds"] == 4 and t["rusty_dry", "B"]["case"] == "rusty_dry_B_s1"
    md = (tmp_path / "table5.md").read_text()
    assert "Mean over 4 road seeds" in md and f"{np.mean(x):.3f} ± " in md
    with open(tmp_path / "paired.csv") as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == len(pairs) == 20 and set(ss.PAIRED_COLUMNS) == set(got[0])
    assert len(got[0]["per_seed_percent"].split()) == 4 and got[0]["significant"] in ("yes", "no")
    assert "rusty_dry vs graphite_grease | A | A(8) | 4 |" in (tmp_path / "paired.md").read_text()


def test_one_seed_has_no_interval(tmp_path):
    rows = [r for r in synthetic_rows() if r["seed"] == 1]
    table, pairs = ss.write_tables(rows, tmp_path, PAPER)
    assert all(math.isnan(r["A8_ci95"]) for r in table)
    assert all(p["significant"] is None and math.isnan(p["ci95_low_percent"]) for p in pairs)
    assert "One road seed (1): single values, no interval" in (tmp_path / "table5.md").read_text()
    md = (tmp_path / "paired.md").read_text()
    assert "absent (1 seed)" in md and "one seed: no interval" in md
    with open(tmp_path / "table5.csv") as fh:
        assert next(csv.DictReader(fh))["A8_ci95"] == ""
    with open(tmp_path / "paired.csv") as fh:
        assert next(csv.DictReader(fh))["ci95_low_percent"] == ""


def test_study_seeds_are_checked(tmp_path):
    from taichi_leaf.cli import main
    from taichi_leaf.ride.study import study

    assert main(["study", "--seeds", "0", "--out", str(tmp_path / "s")]) == 2
    with pytest.raises(ValueError, match="seeds"):
        study(MESHES / "stand_small.toml", tmp_path / "s", seeds=0)


def test_cli_study_with_two_seeds(tmp_path):
    """`taichi-leaf study --seeds 2` on the small spring, one friction pair, one class: the cases of both seeds,
    Table 5 with intervals, paired.csv with the pair's rows, study.json with the per-seed rows, figures."""
    from taichi_leaf.cli import main

    out = tmp_path / "study"          # shortest roads the metrics take (1 s after the skip); the small spring's
    # fibre-scaled step is capped at 3.04 us (the study default 5 us is for the default spring's mesh)
    assert main(["study", "--spring", str(MESHES / "stand_small.toml"), "--out", str(out), "--frictions",
                 "rusty_dry,graphite_grease", "--classes", "A", "--duration", "1.1", "--fade", "0.05", "--skip",
                 "0.1", "--jobs", "2", "--seeds", "2", "--seed0", "3", "--fibre-scaling-dt", "3e-6"]) == 0
    rep = json.loads((out / "study.json").read_text())
    assert rep["seeds"] == [3, 4] and len(rep["rows"]) == 4
    assert {(r["surface_condition"], r["seed"]) for r in rep["rows"]} == {
        (f, s) for f in ("rusty_dry", "graphite_grease") for s in (3, 4)}
    for f in ("rusty_dry", "graphite_grease"):
        for s in (3, 4):
            assert (out / "cases" / f"{f}_A_s{s}" / "signals.csv").is_file()
    with open(out / "paired.csv") as fh:
        pairs = list(csv.DictReader(fh))
    assert [p["metric"] for p in pairs] == ["A(8)", "T", "RMS axle", "RMS body", "RMS seat"]
    assert all(p["pair"] == "rusty_dry vs graphite_grease" and p["n_seeds"] == "2" and p["seeds"] == "3 4"
               for p in pairs)
    by = {(r["surface_condition"], r["seed"]): r for r in rep["rows"]}
    d = [100 * (by["rusty_dry", s]["A8_m_s2"] / by["graphite_grease", s]["A8_m_s2"] - 1) for s in (3, 4)]
    assert float(pairs[0]["mean_percent"]) == pytest.approx(np.mean(d), rel=1e-5)
    assert float(pairs[0]["paper_percent"]) == pytest.approx(37.74, abs=0.01)
    assert pairs[0]["ci95_low_percent"] != "" and pairs[0]["significant"] in ("yes", "no")
    table = (out / "table5.md").read_text()
    assert "Mean over 2 road seeds (3 4" in table and " ± " in table
    for name in ("table5.csv", "paired.md", "fig9_A8.png", "fig9_T.png", "fig_paired.png", "fig7_displacements.png"):
        assert (out / name).exists(), name
