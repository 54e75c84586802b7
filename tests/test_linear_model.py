"""Linear suspension model against independent matrices, closed forms and its own FRFs."""

import csv
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.ride import comfort
from taichi_leaf.ride import linear_model as lm
from taichi_leaf.ride.road import Road

TABLE3 = Path(__file__).resolve().parents[2] / "shared" / "reference" / "paper_table3_vehicle.csv"
RATE = 212e3
G = 9.81


def hand_matrices(v, k):
    """Mass and stiffness matrices of paper Fig. 3, written out independently of the module."""
    m_a = v.axle_mass_with_wheels + 0.5 * v.spring_mass
    m_b = v.body_mass + 0.5 * v.spring_mass
    m_s = v.seat_and_driver_mass
    kt, ks = v.tyre_radial_stiffness_kt, v.seat_stiffness_ks
    mass = np.diag([m_a, m_b, m_s])
    stiffness = np.array([[kt + k, -k, 0], [-k, k + ks, -ks], [0, -ks, ks]])
    return mass, stiffness


def test_defaults_are_paper_table3():
    if not TABLE3.is_file():
        pytest.skip(f"no shared reference at {TABLE3}")
    with open(TABLE3) as f:
        table = {row["parameter"]: float(row["value"]) for row in csv.DictReader(f)}
    defaults = asdict(lm.Vehicle())
    assert {k: defaults[k] for k in table} == table


def test_natural_frequencies_match_hand_eigenproblem():
    v = lm.Vehicle()
    mass, stiffness = hand_matrices(v, RATE)
    w2 = np.linalg.eig(np.linalg.inv(mass) @ stiffness)[0].real
    np.testing.assert_allclose(lm.natural_frequencies_hz(v, RATE),
                               np.sort(np.sqrt(w2)) / (2 * np.pi), rtol=1e-10)


def test_two_dof_limit_without_seat_coupling():
    # A tiny seat (its own mode at 1 rad/s) leaves the classical quarter-car pair above it.
    v = lm.Vehicle(seat_and_driver_mass=1e-3, seat_stiffness_ks=1e-3, seat_damping_cs=0.0)
    m_a, m_b, kt = v.unsprung_mass, v.sprung_body_mass, v.tyre_radial_stiffness_kt
    b = (kt + RATE) / m_a + RATE / m_b
    w2 = np.array([b - np.sqrt(b ** 2 - 4 * kt * RATE / (m_a * m_b)),
                   b + np.sqrt(b ** 2 - 4 * kt * RATE / (m_a * m_b))]) / 2
    f = lm.natural_frequencies_hz(v, RATE)
    np.testing.assert_allclose(f[1:], np.sqrt(w2) / (2 * np.pi), rtol=1e-6)


def test_damped_modes_are_underdamped_near_undamped_ones():
    f_n, zeta = lm.damped_modes()
    assert np.all((zeta > 0.1) & (zeta < 0.5))
    # Non-proportional damping mixes modes, so only a loose match is expected.
    np.testing.assert_allclose(f_n, lm.natural_frequencies_hz(), rtol=0.1)


def test_low_frequency_transmissibility_is_one():
    for h in lm.displacement_frf([1e-3, 1e-2]).values():
        np.testing.assert_allclose(h, 1.0, atol=1e-3)
    for h in lm.acceleration_frf(1e-2).values():
        assert abs(h[0]) == pytest.approx((2 * np.pi * 1e-2) ** 2, rel=1e-3)


@pytest.mark.parametrize("f", [1.5, 8.5])
def test_time_response_to_sinusoid_matches_frf(f):
    fs, amplitude = 1000.0, 0.01
    t = np.arange(int(16 * fs)) / fs
    w = 2 * np.pi * f
    out = lm.simulate(t, amplitude * np.sin(w * t), road_velocity=amplitude * w * np.cos(w * t))
    late = t >= 8.0  # transients have decayed (slowest decay rate ~2 /s)
    basis = np.column_stack([np.sin(w * t[late]), np.cos(w * t[late])])
    frf = lm.acceleration_frf(f)
    for dof in lm.DOFS:
        coef = np.linalg.lstsq(basis, out[f"acc_{dof}"][late], rcond=None)[0]
        assert np.hypot(*coef) == pytest.approx(amplitude * abs(frf[dof][0]), rel=0.01), dof


def test_start_from_rest_on_the_initial_road_height():
    t = np.arange(2000) / 1000.0
    out = lm.simulate(t, np.full(t.size, 0.05))
    for dof in lm.DOFS:
        np.testing.assert_allclose(out[f"z_{dof}"], 0.05, atol=1e-12)
        np.testing.assert_allclose(out[f"acc_{dof}"], 0.0, atol=1e-9)


def test_road_response_agrees_with_spectral_rms():
    road = Road("B", speed=20.0, duration=30.0, seed=2, fs=1000.0)
    out = lm.road_response(road)
    steady = out["time_s"] >= 3.0
    spectral = lm.stationary_rms("B", 20.0)
    for dof in lm.DOFS:
        rms = np.sqrt(np.mean(out[f"acc_{dof}"][steady] ** 2))
        assert rms == pytest.approx(spectral[f"rms_{dof}_m_s2"], rel=0.03), dof
    metrics = comfort.comfort_metrics(out["time_s"][steady], acc_seat=out["acc_seat"][steady])
    assert metrics["a_w_seat_m_s2"] == pytest.approx(spectral["a_w_seat_m_s2"], rel=0.03)


def test_static_deflection_is_weight_over_stiffness():
    v = lm.Vehicle()
    d = lm.static_deflections(v, RATE)
    m_a, m_b, m_s = v.unsprung_mass, v.sprung_body_mass, v.seat_and_driver_mass
    assert d["seat_suspension_m"] == pytest.approx(m_s * G / v.seat_stiffness_ks)
    assert d["leaf_spring_m"] == pytest.approx((m_b + m_s) * G / RATE)
    assert d["tyre_m"] == pytest.approx((m_a + m_b + m_s) * G / v.tyre_radial_stiffness_kt)


@pytest.mark.parametrize("kwargs, message", [
    (dict(body_mass=0.0), "body_mass must be > 0"),
    (dict(seat_stiffness_ks=-1.0), "seat_stiffness_ks must be > 0"),
    (dict(tyre_damping_ct=-1.0), "tyre_damping_ct must be >= 0"),
    (dict(spring_mass_unsprung_fraction=1.5), "spring_mass_unsprung_fraction must be in"),
])
def test_vehicle_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        lm.Vehicle(**kwargs)


def test_bad_spring_rate_and_inputs():
    with pytest.raises(ValueError, match="spring_rate must be > 0"):
        lm.natural_frequencies_hz(lm.Vehicle(), 0.0)
    t = np.arange(100) / 100.0
    with pytest.raises(ValueError, match="road_m has shape"):
        lm.simulate(t, np.zeros(99))
    with pytest.raises(ValueError, match="not uniformly sampled"):
        lm.simulate(np.append(t, 5.0), np.zeros(101))
