"""ISO 8608 road profiles: spectrum level and slope, variance, seeding, CSV, bad input."""

import numpy as np
import pytest
from scipy.signal import welch

from taichi_leaf.ride import road
from taichi_leaf.ride.road import OMEGA_MAX, OMEGA_MIN, Road


def test_class_levels_and_n_domain_conversion():
    assert road.roughness_gd0("A") == 1e-6
    assert road.roughness_gd0("C") == 16e-6
    assert road.roughness_gd0("H") == pytest.approx(16384e-6)
    assert road.psd_omega(2.0, "B") == pytest.approx(4e-6 / 4)
    # ISO 8608 lists Gd(n0 = 0.1 cycles/m) = 16e-6 m^3 for class A (exact: 15.9e-6)
    assert road.psd_n(0.1, "A") == pytest.approx(15.915e-6, rel=1e-4)
    # at 20 m/s, f = 2 Hz sees n = 0.1 cycles/m
    assert road.psd_temporal(2.0, "A", 20.0) == pytest.approx(road.psd_n(0.1, "A") / 20.0)


def test_welch_estimate_matches_level_and_slope():
    r = Road("C", speed=20.0, duration=800.0, seed=3, fs=150.0)  # 16 km: ~28 Welch segments
    _, x, h = r.profile()
    dx = x[1] - x[0]
    n, g_n = welch(h, fs=1.0 / dx, nperseg=2 ** 13)
    Omega, g_omega = 2 * np.pi * n[1:], g_n[1:] / (2 * np.pi)
    # Compare in log-spaced bins well inside the band (edges are cut off sharply).
    edges = np.geomspace(2 * OMEGA_MIN, OMEGA_MAX / 1.5, 13)
    centres, levels = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (Omega >= lo) & (Omega < hi)
        centres.append(np.sqrt(lo * hi))
        # mean PSD over the bin against the mean of Gd over the same Omega samples
        levels.append(g_omega[inside].mean() / road.psd_omega(Omega[inside], "C").mean())
    np.testing.assert_allclose(levels, 1.0, atol=0.10)
    inside = (Omega > 2 * OMEGA_MIN) & (Omega < OMEGA_MAX / 1.5)
    slope = np.polyfit(np.log(Omega[inside]), np.log(g_omega[inside]), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.1)


@pytest.mark.parametrize("road_class, duration", [("A", 50.0), ("C", 2.5)])
def test_variance_equals_band_integral(road_class, duration):
    # Harmonic amplitudes integrate the PSD over their bins: exact down to a 50 m road.
    _, _, h = road.road_profile(road_class, speed=20.0, duration=duration, fs=200.0, seed=1)
    expected = road.roughness_gd0(road_class) * (1 / OMEGA_MIN - 1 / OMEGA_MAX)
    assert np.var(h) == pytest.approx(expected, rel=1e-6)
    assert road.band_variance(road_class) == pytest.approx(expected)


def test_profile_is_the_harmonic_sum():
    r = Road("B", speed=10.0, duration=10.0, seed=5, fs=120.0)
    _, x, h = r.profile()
    n, amplitude, phase = r.harmonics()
    direct = (amplitude * np.cos(2 * np.pi * np.outer(x, n) + phase)).sum(axis=1)
    np.testing.assert_allclose(h, direct, atol=1e-12 * amplitude.sum())
    slope = 2 * np.pi * n * r.speed * amplitude
    direct_velocity = -(slope * np.sin(2 * np.pi * np.outer(x, n) + phase)).sum(axis=1)
    np.testing.assert_allclose(r.velocity(), direct_velocity, atol=1e-12 * slope.sum())
    assert n.min() >= OMEGA_MIN / (2 * np.pi) - 1 / 100.0  # first bin straddles the band edge
    assert n.max() <= OMEGA_MAX / (2 * np.pi) + 1 / 100.0


def test_time_distance_and_sampling():
    t, x, h = road.road_profile("A", speed=20.0, duration=2.0, fs=500.0, seed=0)
    assert len(t) == len(x) == len(h) == 1000
    np.testing.assert_allclose(np.diff(t), 1 / 500.0)
    np.testing.assert_allclose(x, 20.0 * t)


def test_seed_reproducible_and_distinct():
    a = road.road_profile("B", duration=5.0, seed=7)[2]
    b = road.road_profile("B", duration=5.0, seed=7)[2]
    c = road.road_profile("B", duration=5.0, seed=8)[2]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_csv_round_trip(tmp_path):
    t, x, h = road.road_profile("A", duration=1.0, fs=200.0)
    path = road.write_road_csv(tmp_path / "road.csv", t, x, h)
    for got, want in zip(road.read_road_csv(path), (t, x, h)):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-18)


def test_csv_missing_column(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("time_s,road_m\n0,0\n0.1,0\n")
    with pytest.raises(ValueError, match="r.csv: missing column.*x_m"):
        road.read_road_csv(path)


@pytest.mark.parametrize("kwargs, message", [
    (dict(road_class="Z"), "road_class 'Z' unknown: choose one of A, B, C, D, E, F, G, H"),
    (dict(speed=0.0), "speed must be > 0"),
    (dict(duration=-1.0), "duration must be > 0"),
    (dict(fs=100.0), r"fs = 100.0 Hz too low .* need fs > 113.1 Hz"),
    (dict(duration=1e-3), "fewer than 2 samples"),
])
def test_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Road(**kwargs)


def test_psd_rejects_nonpositive_omega():
    with pytest.raises(ValueError, match="Omega must be > 0"):
        road.psd_omega(0.0, "A")
