"""Preload, static rate and test stand (taichi_leaf.stages) on the small test springs.

Figures are printed with ``-s``. Preload and rate run on meshes/small_2leaf.toml; the stand cycles run
on meshes/stand_small.toml (half the span / thickness: a quasi-static cycle costs ~4x fewer steps).
"""

from pathlib import Path

import numpy as np
import pytest

from taichi_leaf import io as tio
from taichi_leaf import stages
from taichi_leaf.contact import Friction
from taichi_leaf.spring import load_spring

MESHES = Path(__file__).resolve().parents[1] / "meshes"


@pytest.fixture(scope="module")
def small_preloaded():
    return stages.preload(load_spring(MESHES / "small_2leaf.toml"))


@pytest.fixture(scope="module")
def stand_preloaded():
    return stages.preload(load_spring(MESHES / "stand_small.toml"))


def test_preload_reaches_equilibrium_with_clamp_force_and_tip_contact(small_preloaded):
    r = small_preloaded.report
    c = r["contact"][0]
    print(f"\npreload small_2leaf: kinetic / strain {r['residual_kinetic_ratio']:.3g}, clamp force "
          f"{r['clamp_force_N']:.1f} N (net {r['net_clamp_force_N']:.1f} N), {r['steps']} steps, "
          f"{r['wall_s']:.1f} s; peak line load at x = {c['x_peak_m']:.4f} m (tip {c['x_tip_m']:.4f} m), "
          f"{c['tip_share']:.0%} of the interleaf force within one element of the tips, "
          f"{c['clamp_share']:.0%} in the clamp")
    assert r["residual_kinetic_ratio"] < 1e-6
    assert r["clamp_force_N"] > 0
    assert c["peak_to_tip_m"] <= load_spring(MESHES / "small_2leaf.toml").element_length
    assert c["tip_share"] > 0.5


def test_frictionless_static_rate_follows_beam_theory(small_preloaded):
    r = stages.static_rate(small_preloaded)
    print(f"\nstatic rate small_2leaf: FE {r['rate_N_m']:.4g} N/m; tip-contact beam theory "
          f"{r['rate_tip_contact_N_m']:.4g} ({r['rate_ratio_tip_contact'] - 1:+.1%}); stepped stack "
          f"{r['rate_stepped_stack_N_m']:.4g} ({r['rate_ratio'] - 1:+.1%}); triangular plate "
          f"{r['rate_triangular_plate_N_m']:.4g}; {r['wall_s']:.1f} s")
    assert r["rate_ratio_tip_contact"] == pytest.approx(1.0, abs=0.05)
    # The stepped-stack formula (contact over the whole overlap) is stiffer than the leaves touching at
    # the tips only; the FE stack stays below it (-8 % here, not within the 5 %: see README).
    assert r["rate_N_m"] < r["rate_stepped_stack_N_m"]


def test_stand_loop_area_is_zero_without_friction_and_equals_friction_energy(stand_preloaded, tmp_path):
    kw = dict(amplitude=1e-3, frequency=20.0, cycles=1, offset=1e-3)   # first mode ~300 Hz
    free = stages.stand_test(stand_preloaded, out_csv=tmp_path / "free.csv", **kw)
    rough = stages.stand_test(stand_preloaded, friction=Friction(0.3), **kw)
    scale = free["secant_stiffness_N_m"] * (2 * kw["amplitude"]) ** 2
    for name, r in (("mu 0", free), ("mu 0.3", rough)):
        print(f"\nstand stand_small {name}: loop area {r['loop_area_J']:.4g} J, friction energy of the cycle "
              f"{r['friction_J_cycle']:.4g} J, damping {r['damping_J_cycle']:.3g} J, secant "
              f"{r['secant_stiffness_N_m']:.4g} N/m, dynamic {r['dynamic_stiffness_N_m']:.4g} N/m, loss angle "
              f"{r['loss_angle_deg']:.2f} deg; {r['steps']} steps, {r['wall_s']:.1f} s")
    assert abs(free["loop_area_J"]) < 0.01 * scale
    assert rough["loop_area_J"] > 0.05 * scale
    assert rough["loop_area_J"] == pytest.approx(rough["friction_J_cycle"], rel=0.02)
    assert rough["secant_stiffness_N_m"] > free["secant_stiffness_N_m"]
    csv = tio.read_csv(tmp_path / "free.csv")
    assert list(csv) == ["deflection_m", "force_N", "time_s"]
    assert np.ptp(csv["deflection_m"]) == pytest.approx(2 * kw["amplitude"], rel=0.02)   # offset = amplitude


def test_stage_bad_input_is_named(stand_preloaded):
    sp = load_spring(MESHES / "small_2leaf.toml")
    with pytest.raises(ValueError, match="split"):
        stages.preload(sp, split=1.5)
    with pytest.raises(ValueError, match="amplitude"):
        stages.stand_test(stand_preloaded, amplitude=0.0, frequency=10.0)
    with pytest.raises(ValueError, match="t_ramp"):
        stages.stand_motion(1e-3, 10.0, 1, t_ramp=0.0)


def test_stand_motion_is_smooth_at_the_switch():
    curve, t_ramp = stages.stand_motion(1e-3, 10.0, 2, offset=2e-3)
    t, d = np.asarray(curve.times), np.asarray(curve.values)
    v = np.diff(d) / np.diff(t)
    i = np.searchsorted(t, t_ramp)
    assert abs(v[i - 1]) < 1e-3 * 2 * np.pi * 10.0 * 1e-3 * 10 and abs(v[i]) < 0.05 * 2 * np.pi * 10.0 * 1e-3
    assert d[-1] == pytest.approx(1e-3) and d.max() == pytest.approx(3e-3, rel=1e-3)
