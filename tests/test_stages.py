"""Preload, static rate and test stand (taichi_leaf.leafspring.stages) on the small test springs.

Figures are printed with ``-s``. Preload and rate run on meshes/small_2leaf.toml; the stand cycles run
on meshes/stand_small.toml (half the span / thickness: a quasi-static cycle costs ~4x fewer steps).
"""

from pathlib import Path

import numpy as np
import pytest

from taichi_leaf import io as tio
from taichi_leaf.fe.contact import Friction, friction_preset
from taichi_leaf.fe.solver import _LOAD_ARRAYS, StatePack
from taichi_leaf.leafspring import stages
from taichi_leaf.leafspring.experiment import load_run, preload_for
from taichi_leaf.leafspring.spring import load_spring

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


@pytest.fixture(scope="module")
def small_rate(small_preloaded):
    return stages.static_rate(small_preloaded)


def test_frictionless_static_rate_follows_beam_theory(small_rate):
    r = small_rate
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
    free = stages.stand_test(stand_preloaded, out_dir=tmp_path / "free", **kw)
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
    csv = tio.read_csv(tmp_path / "free" / "force_deflection.csv")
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


# Stand cycles with friction: 2 cycles, the last one measured. The first cycle starts from the ramp's end
# on the loading branch, with no friction history, so its path need not be closed; the second starts and
# ends on the same branch, a closed loop.
STAND = dict(frequency=20.0, cycles=2, offset=2e-3)     # first mode ~300 Hz: quasi-static
PRESETS = ("rusty_dry", "dry_clean", "graphite_grease")


@pytest.fixture(scope="module")
def preset_loops(stand_preloaded):
    return {name: stages.stand_test(stand_preloaded, amplitude=1e-3, friction=friction_preset(name), **STAND)
            for name in PRESETS}


def test_loop_area_orders_with_the_friction_presets_and_equals_friction_energy(preset_loops):
    for name, r in preset_loops.items():
        print(f"\nstand stand_small {name}: loop area {r['loop_area_J']:.4g} J (sampled record "
              f"{r['loop_area_sampled_J']:.4g} J), friction energy {r['friction_J_cycle']:.4g} J "
              f"({r['loop_area_J'] / r['friction_J_cycle'] - 1:+.2%}), damping {r['damping_J_cycle']:.2g} J, "
              f"secant {r['secant_stiffness_N_m']:.4g} N/m, {r['wall_s']:.1f} s")
    areas = [preset_loops[name]["loop_area_J"] for name in PRESETS]
    # Table 2: mu_k 0.31 > 0.150 > 0.120; the loop area is the work of the interleaf friction.
    assert areas[0] > areas[1] > areas[2] > 0
    for r in preset_loops.values():
        # Issue's 2 %: over a closed cycle the elastic and kinetic energy return to their start, so the
        # force-deflection work is what friction (and the small contact damping) dissipated.
        assert r["loop_area_J"] == pytest.approx(r["friction_J_cycle"], rel=0.02)


def test_equivalent_stiffness_falls_as_the_amplitude_grows(stand_preloaded, preset_loops):
    amplitudes = (0.5e-3, 1e-3, 2e-3)
    rusty = [stages.stand_test(stand_preloaded, amplitude=a, friction=friction_preset("rusty_dry"), **STAND)
             if a != 1e-3 else preset_loops["rusty_dry"] for a in amplitudes]
    # Control without friction (no history: one cycle is its steady loop).
    free = [stages.stand_test(stand_preloaded, amplitude=a, friction=Friction(0.0), **{**STAND, "cycles": 1})
            for a in (amplitudes[0], amplitudes[-1])]
    for a, r in zip(amplitudes, rusty):
        print(f"\nstand stand_small rusty_dry +-{1e3 * a:.1f} mm: secant {r['secant_stiffness_N_m']:.4g} N/m, "
              f"dynamic {r['dynamic_stiffness_N_m']:.4g} N/m, loss angle {r['loss_angle_deg']:.2f} deg")
    for a, r in zip((amplitudes[0], amplitudes[-1]), free):
        print(f"stand stand_small mu 0 +-{1e3 * a:.1f} mm: secant {r['secant_stiffness_N_m']:.4g} N/m, "
              f"dynamic {r['dynamic_stiffness_N_m']:.4g} N/m")
    # The dynamic stiffness (first harmonic, a least-squares fit over the cycle) is asserted; the secant
    # is only printed: with rusty_dry (mu_s > mu_k) the clamp force chatters near 50 kHz and the record's
    # peaks, which set the secant, move with it (at +-1 mm 3.77 or 4.27 MN/m in two solver versions).
    k = [r["dynamic_stiffness_N_m"] for r in rusty]
    # Friction: the leaves stick after each reversal (stiffer) and slip once the shear reaches mu N, a
    # fixed force, so the slipping share, and the softening, grows with the amplitude.
    assert k[0] > k[1] > k[2]
    # The fall is friction's, not the geometry's: without friction the same amplitudes change the
    # stiffness by less than a fifth of the fall with friction.
    fall, free_change = k[0] - k[2], abs(free[0]["dynamic_stiffness_N_m"] - free[1]["dynamic_stiffness_N_m"])
    assert free_change < 0.2 * fall


def test_high_friction_rate_rises_towards_but_stays_below_the_bonded_bound(small_preloaded, small_rate):
    stuck = stages.static_rate(small_preloaded, friction=Friction(1000.0))
    k0, k, kb = small_rate["rate_N_m"], stuck["rate_N_m"], stuck["rate_bonded_N_m"]
    print(f"\nstatic rate small_2leaf: mu 0 {k0:.4g} N/m, mu 1000 {k:.4g} N/m ({k / k0:.2f} x), bonded stack "
          f"{kb:.4g} N/m (mu 1000 / bonded {k / kb:.2f}); {stuck['wall_s']:.1f} s")
    # Rises: by more than the 5 % within which the frictionless FE rate meets beam theory (so the rise is
    # not a discretisation effect). Below the bound: shear passes only where the leaves press on each other
    # (tips, clamp), never over the whole overlap as in a bonded stack.
    assert k > 1.05 * k0
    assert k < kb


def test_saved_preload_gives_the_same_stand_history(stand_preloaded, preset_loops, tmp_path):
    path = stages.save_stage(stand_preloaded, tmp_path / "pre.stage.npz")
    back = stages.load_stage(path, spring=stand_preloaded.spring, friction=stand_preloaded.friction)
    assert back.report == stand_preloaded.report and back.plates == stand_preloaded.plates
    # the load ends with an energy sample (continue_from), which writes the contact outputs (sl_fn, sl_gap,
    # sl_n, sl_w) at the restored positions; the preload's last step wrote them at the positions before it,
    # which match only where the relaxed spring has stopped to the last bit: the live State samples too
    stand_preloaded.state.energies()
    for name in StatePack.members:         # every state array restored bit for bit
        if name not in _LOAD_ARRAYS | {"sums"}:
            np.testing.assert_array_equal(back.state.arrays[name].to_numpy(),
                                          stand_preloaded.state.arrays[name].to_numpy(), err_msg=name)
    # (sums is not state: every energy sample recomputes it by parallel reductions whose order follows the
    # thread scheduling; the out-of-balance force^2 among them differed by 1.3e-9 of itself between runs)
    again = stages.stand_test(back, amplitude=1e-3, friction=friction_preset("rusty_dry"), **STAND)
    ref = preset_loops["rusty_dry"]
    if again["state"].loop == "fused":
        # One serial kernel: the same history to round-off of the largest values compared (1e-12 of the
        # peak force, of the coordinates for the deflection); the clamp force is summed by a parallel
        # kernel, in an order that varies with the thread scheduling, at 1e-16 of its terms.
        h, r = again["history"], ref["history"]
        np.testing.assert_allclose(h["force_N"], r["force_N"], rtol=0, atol=1e-12 * np.abs(r["force_N"]).max())
        np.testing.assert_allclose(h["deflection_m"], r["deflection_m"], rtol=0,
                                   atol=1e-12 * np.abs(back.state.positions()).max())
    else:
        # Parallel steps sum in a scheduling-dependent order and stick-slip amplifies the round-off (the
        # fused and parallel loops' loop areas differ by 0.2 % here): the physics must agree.
        assert again["loop_area_J"] == pytest.approx(ref["loop_area_J"], rel=0.01)


def test_saved_preload_refuses_another_spring_friction_or_file(stand_preloaded, tmp_path):
    path = stages.save_stage(stand_preloaded, tmp_path / "pre.npz")
    other = load_spring(MESHES / "small_2leaf.toml")
    with pytest.raises(stages.StageMismatch, match=rf"{path}.*spring 'stand_small', not for 'small_2leaf'"):
        stages.load_stage(path, spring=other)
    with pytest.raises(stages.StageMismatch, match=rf"{path}.*friction"):
        stages.load_stage(path, friction=Friction(0.3))
    bad = tmp_path / "bad.npz"
    bad.write_text("not a stage")
    with pytest.raises(ValueError, match=rf"{bad}: not a saved stage"):
        stages.load_stage(bad)


def test_run_file_state_is_saved_then_reused_and_recomputed_when_it_does_not_match(tmp_path):
    text = (f'[run]\nkind = "stand"\nspring = "{MESHES / "stand_small.toml"}"\nfriction = "none"\n'
            f'state = "pre.npz"\n[stand]\namplitude = 0.001\nfrequency = 20.0\n')
    run = tmp_path / "stand.toml"
    run.write_text(text)
    cfg = load_run(run)
    assert cfg["state"] == tmp_path / "pre.npz"
    first, note = preload_for(cfg)
    assert not note["reused"] and (tmp_path / "pre.npz").exists()
    second, note = preload_for(cfg)
    assert note["reused"] and second.report == first.report
    run.write_text(text.replace('friction = "none"', 'friction = "dry_clean"'))
    third, note = preload_for(load_run(run))
    assert not note["reused"] and "friction" in note["note"] and third.friction.name == "dry_clean"
    for bad, message in (('stat = "pre.npz"', "[run] unknown key 'stat'"), ("state = 3", "[run] state = 3"),
                         ('state = "pre.toml"', "ending in .npz")):
        run.write_text(text.replace('state = "pre.npz"', bad))
        with pytest.raises(ValueError) as err:
            load_run(run)
        assert str(run) in str(err.value) and message in str(err.value)


def test_stand_benchmark_reuses_the_saved_preload_and_counts_the_steps(stand_preloaded, tmp_path):
    """Wiring of ``bench --stand`` (no timing asserted): preload from the file, the requested stretch run."""
    from taichi_leaf.bench import stand_benchmark

    path = stages.save_stage(stand_preloaded, tmp_path / "pre.npz")
    r = stand_benchmark(MESHES / "stand_small.toml", frequency=20.0, amplitude=1e-3, offset=1e-3, simulated_s=2e-3,
                        state=path, scalings=("none",))
    (x,) = r["runs"]
    assert x["preload_reused"] and not x["mass_scaling"] and x["added_mass_kg"] == 0.0 and x["loop_area_J"] is None
    assert x["steps"] == round(2e-3 / x["dt_s"]) and r["elements"] == stand_preloaded.state.n_elements
    assert x["element_cycles_per_s"] == pytest.approx(x["steps_per_s"] * r["elements"])
    assert x["wall_s_per_simulated_s"] == pytest.approx(x["wall_s"] / x["simulated_s"])
    assert x["simulated_s"] == pytest.approx(2e-3, abs=x["dt_s"])


@pytest.fixture(scope="module")
def scaled_preloaded():
    return stages.preload(load_spring(MESHES / "stand_small.toml"), solver=stages.quasi_static_solver("auto"))


def test_fibre_scaled_stand_keeps_the_loop_and_adds_no_inertia_unlike_added_mass(scaled_preloaded, preset_loops):
    """Issue 11 item 4: the quasi-static stages fibre-scaled (no added mass) against the unscaled model on
    the same stroke (dry_clean, +-1 mm about 2 mm at 20 Hz, the last of 2 cycles); conventional mass scaling
    to the same step beside them, to show what the inertial-force measure sees."""
    from taichi_leaf.fe.config import Solver

    ref = preset_loops["dry_clean"]
    spring = load_spring(MESHES / "stand_small.toml")
    fibre = stages.stand_test(scaled_preloaded, amplitude=1e-3, friction=friction_preset("dry_clean"), **STAND)
    massed = stages.preload(spring, solver=Solver(energy_every=200, mass_scaling_dt=fibre["dt_s"]))
    mass = stages.stand_test(massed, amplitude=1e-3, friction=friction_preset("dry_clean"), **STAND)
    factor = 1 + massed.state.ts.added_mass_percent / 100
    for name, r in (("unscaled", ref), ("fibre", fibre), ("mass", mass)):
        print(f"\nstand stand_small dry_clean {name}: dt {r['dt_s']:.3g} s, loop area {r['loop_area_J']:.5g} J "
              f"({r['loop_area_J'] / ref['loop_area_J'] - 1:+.3%}), dynamic stiffness {r['dynamic_stiffness_N_m']:.5g} "
              f"N/m ({r['dynamic_stiffness_N_m'] / ref['dynamic_stiffness_N_m'] - 1:+.3%}), inertial force "
              f"{r['inertial_amplitude_N']:.4g} N = {r['inertial_ratio']:.3%} of the clamp force "
              f"{r['force_amplitude_N']:.4g} N (first harmonics), {r['wall_s']:.1f} s")
    print(f"mass scaling: total mass x {factor:.3f}")
    # The planner reached a step well above the unscaled one (2.9x measured; 2.5x leaves margin for the
    # planner's rounding), with no added mass.
    assert fibre["dt_s"] > 2.5 * ref["dt_s"] and scaled_preloaded.state.ts.added_mass == 0.0
    # Issue's 2 %: the loop area (friction work) of the scaled model.
    assert fibre["loop_area_J"] == pytest.approx(ref["loop_area_J"], rel=0.02)
    # Issue's 1 %: the inertial force (first harmonic of the momentum's rate) against the clamp force's.
    assert ref["inertial_ratio"] < 0.01 and fibre["inertial_ratio"] < 0.01
    # The added relative inertia of the fibres has zero row sums: the quasi-static motion (rigid through
    # each fibre) has the unscaled momentum; 5 %: what ringing and stick-slip leave in the first harmonic.
    assert fibre["inertial_amplitude_N"] == pytest.approx(ref["inertial_amplitude_N"], rel=0.05)
    # Added mass at the same step multiplies the inertia of the same motion by the mass factor (within 10 %:
    # the factor is the total mass's, the added mass is spread almost uniformly) and breaks the 1 %.
    assert mass["inertial_amplitude_N"] == pytest.approx(factor * ref["inertial_amplitude_N"], rel=0.10)
    assert mass["inertial_ratio"] > 0.01


def test_bench_stand_cli_runs_unscaled_and_scaled_on_the_same_stroke(stand_preloaded, scaled_preloaded, tmp_path,
                                                                    capsys):
    """`taichi-leaf bench --stand` wiring (no timing asserted): both saved preloads reused, one cycle each."""
    import json

    from taichi_leaf.cli import main

    stages.save_stage(stand_preloaded, tmp_path / "pre.npz")
    stages.save_stage(scaled_preloaded, tmp_path / "pre.auto.npz")
    assert main(["bench", "--stand", "--spring", str(MESHES / "stand_small.toml"), "--frequency", "50",
                 "--amplitude", "1e-3", "--offset", "2e-3", "--state", str(tmp_path / "pre.npz"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    none, auto = r["runs"]
    assert (none["scaling"], auto["scaling"]) == ("none", "auto") and none["preload_reused"] and auto["preload_reused"]
    assert none["added_mass_kg"] == auto["added_mass_kg"] == 0.0 and auto["dt_s"] > 2.5 * none["dt_s"]
    for x in (none, auto):
        assert x["simulated_s"] == pytest.approx(x["cycle_simulated_s"] - 2 * x["sample_every"] * x["dt_s"],
                                                 abs=x["dt_s"])
        assert x["real_time_factor"] == pytest.approx(x["simulated_s"] / x["wall_s"])
        assert x["steps"] == round(x["simulated_s"] / x["dt_s"])
    # (50 Hz, 1/6 of the first mode: inertia 4 % of the clamp force; the 1 % check is the test above at 20 Hz)
    assert none["loop_area_change_percent"] == 0.0 and abs(auto["loop_area_change_percent"]) < 2.0
    assert main(["bench", "--stand", "--help"]) == 0 and "--amplitude" in capsys.readouterr().out


def test_stand_trace_rows_equal_the_state_read_from_python(stand_preloaded):
    """The stand record (StandRecord) is taken inside the step loop (State.set_trace with the clamp nodes as a
    group). After every sample interval, the trace row's state columns against the same State read from
    Python (clamp positions, clamp_force = the clamp's z reactions, energies, momentum_z), graphite-greased
    leaves sliding, 40 samples over the ramp and the first sixth of a 40 Hz stroke: to round-off of each
    column's largest term, 1e-12 (sums in other orders), the energies of the largest energy; the force to 1e-10
    of the clamp nodes' summed |f_z| (observed 5e-12: each nodal force is itself a sum of element and contact
    forces of the prestressed stack, some ten times larger, added in another order by the two kernels).
    (Reading from Python evaluates the elements and contacts again, which moves the warm starts of the next
    steps: the comparison is of one state, not of two runs.)"""
    motion, _ = stages.stand_motion(1e-3, 40.0, 1, 1e-3, 0.002)
    st = stages._continue(stand_preloaded, motion, friction_preset("graphite_grease"), stand_preloaded.solver)
    every, n = 150, 40
    record = stages.StandRecord(st, every, every, last_from=0.0, keep=True)
    clamp = np.unique(np.concatenate([st.mesh.node_sets["clamp_top"], st.mesh.node_sets["clamp_bottom"]]))
    ref, got, terms = [], [], []
    for _ in range(n):
        st.advance(every)
        f = st.trace_fields(st.trace_rows())
        record(st)
        e, ef = st.energies(), f["energies"]
        ref.append((st.time, st.positions()[clamp, 2].sum(), stages.clamp_force(st), e["friction_J"],
                    e["damping_J"], e["internal_J"] + e["hourglass_J"] + e["contact_J"], e["kinetic_J"],
                    e["external_work_J"], stages.momentum_z(st)))
        got.append((f["time_s"][0], f["position_sum"][0, 0, 2], f["reaction"][0, 0, 2], ef["friction_J"][0],
                    ef["damping_J"][0], (ef["internal_J"] + ef["hourglass_J"] + ef["contact_J"])[0],
                    ef["kinetic_J"][0], ef["external_work_J"][0], f["momentum"][0, 2]))
        terms.append(np.abs(st.internal_forces()[clamp, 2]).sum())
    ref, got = np.array(ref), np.array(got)
    assert ref[-1, 3] > 0 and np.ptp(ref[:, 1]) > 1e-4 * len(clamp)       # sliding, moving
    scale = np.abs(ref).max(axis=0)
    scale[3:8] = scale[3:8].max()
    scale[2] = 1e2 * max(terms)
    assert np.all(np.abs(got - ref) <= 1e-12 * scale), np.abs(got - ref).max(axis=0) / scale
    # the record takes its energies and momentum from these rows
    assert np.array_equal(np.array(record.history)[:, 3:], got[:, 3:])


def test_stand_record_is_the_mean_of_every_step_over_its_sample_interval(stand_preloaded):
    """The record's deflection and force are means over each sample interval of the clamp's positions and
    reactions at the start of every step (a box-car anti-aliasing filter), at the interval's centre time.
    Checked on two twin frictionless runs of one stroke: one traced every step, whose one-step window holds
    the force at the positions the step started from, i.e. the previous row's state (to the 1e-10 of the
    clamp's summed |f_z| of the test above: the row's state is evaluated anew, from other warm starts), and one
    traced every 7 steps, whose means equal the means of the first's rows over the same steps (1e-10 again:
    the two runs differ only in how often the rows re-evaluate the state, without friction a round-off
    matter). Frictionless because a stick/slip decision on round-off would part the twins by more."""
    motion, _ = stages.stand_motion(1e-3, 40.0, 1, 2e-3, 4e-4)     # the ramp to 1 mm in 4e-4 s: moving
    every, n = 7, 30
    fields = {}
    for k in (1, every):
        st = stages._continue(stand_preloaded, motion, Friction(0.0), stand_preloaded.solver)
        st.set_trace(k, every * n, nodes=[st.mesh.node_sets["clamp_top"], st.mesh.node_sets["clamp_bottom"]])
        st.advance(every * n)
        fields[k] = st.trace_fields(st.trace_rows())
    one, seven = fields[1], fields[every]
    clamp_terms = np.abs(one["reaction"][:, :, 2]).sum(axis=1).max()
    assert np.all(one["window_steps"] == 1) and np.all(seven["window_steps"] == every)
    assert np.ptp(one["position_sum"][:, 0, 2]) > 1e-6       # the clamp moves
    # one-step windows: the state the step started from
    assert np.abs(one["reaction_mean"][1:] - one["reaction"][:-1]).max() <= 1e-10 * clamp_terms
    assert np.abs(one["position_sum_mean"][1:] - one["position_sum"][:-1]).max() <= 1e-12 * np.abs(
        one["position_sum"]).max()
    # 7-step windows: the means of the one-step rows over the same steps, centred in time
    for key, scale in (("reaction_mean", clamp_terms), ("position_sum_mean", np.abs(one["position_sum"]).max())):
        means = one[key].reshape(n, every, 2, 3).mean(axis=1)
        assert np.abs(seven[key] - means).max() <= 1e-10 * scale, (key, np.abs(seven[key] - means).max() / scale)
    assert np.allclose(seven["window_time_s"], one["window_time_s"].reshape(n, every).mean(axis=1), rtol=0,
                       atol=1e-9 * st.dt)
