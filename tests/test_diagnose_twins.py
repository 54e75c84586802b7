"""Diagnosis of experiments of several records (taichi_leaf.diagnosis.diagnose): two effects at once (forward
selection, joint calibration), the noise floor from repeated records, the estimators on exact data, and
the bad input of experiments. The static/kinetic friction twins (two amplitudes: ~6 minutes on this shared
CPU) are in benchmarks/diagnose_twins.py, beyond this file's time budget.

Twins: meshes/diagnose_small_run.toml (20 hex8, 40 Hz, 2 cycles: the first calibrates, the second is held
out), records synthesized with ``runs`` and ``repeats`` (white noise of 0.2 % of each channel's range,
500 Hz sensor low-pass). Tolerances are the issue's: named, parameters within 10 %, the true values inside
the 95 % intervals, the noise floor within 20 % of the true noise (its sampling error with ~70 effective
degrees of freedom is ~9 %). One Models pool serves all twins (shared preloads and runs). ``-s`` prints
the figures. The full twin table is benchmarks/diagnose_twins.py.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_leaf.cli import main
from taichi_leaf.diagnosis import diagnose as dg

MESHES = Path(__file__).resolve().parents[1] / "meshes"
RUN = MESHES / "diagnose_small_run.toml"
NOISE = 0.002
FC = {"interleaf_friction": {"mu": 0.3}, "leaf_clearance": {"clearance": 0.0015}}


def _run_file(tmp, candidates):
    p = tmp / "run.toml"
    p.write_text(RUN.read_text().replace('"diagnose_small.toml"', f'"{MESHES / "diagnose_small.toml"}"')
                 + f"\n[diagnose]\ncandidates = {json.dumps(candidates)}\n")
    return p


def _show(name, r, truth):
    fl, fr = r["noise_floor"], r["forward_runs"]
    print(f"\n{name}: answer {r['effect']} {r['parameters']} intervals {r['intervals']}; gap {r['gap_before']:.4f} -> "
          f"{r['gap_after']:.4f} (held out {r['gap_holdout_after']:.4f}); floor {fl['nrmse']:.5f} ({fl['method']}) vs "
          f"true {truth['noise_nrmse']:.5f}; misfit {r['misfit']['ratio']:.2f} x; {fr['stand_runs']} runs, "
          f"{fr['preloads']} preloads, {r['wall_s']:.0f} s")
    for i, s in enumerate(r["steps"], 1):
        for c in s["candidates"]:
            print(f"   step {i}: {c['effect']:42s} {c['parameters']} gap {c['gap_after']:.4f} BIC {c['score']:.1f}")


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    root = tmp_path_factory.mktemp("twins2")
    models, out = dg.Models(), {}
    for name, hidden, runs, cands in (("fc", FC, None, ["interleaf_friction", "leaf_clearance"]),):
        folder, _ = dg.synthesize(_run_file(root, cands), root / f"data_{name}", hidden, noise=NOISE, seed=11,
                                  models=models, runs=runs, repeats=2)
        truth = json.loads((folder / "truth.json").read_text())
        r = dg.diagnose(folder, root / f"out_{name}", models=models, progress=lambda s: None)
        _show(name, r, truth)
        out[name] = (folder, r, truth)
    exp = dg.load_experiment(out["fc"][0])         # the two-effect record with one candidate only
    exp.candidates, exp.bounds = ("leaf_clearance",), {"leaf_clearance": exp.bounds["leaf_clearance"]}
    out["fc_single"] = (None, dg.diagnose(exp, models=models, progress=lambda s: None), out["fc"][2])
    _show("fc, clearance only", out["fc_single"][1], out["fc"][2])
    return out


def _within(r, hidden, rel=0.10):
    for params in hidden.values():
        for k, v in params.items():
            assert r["parameters"][k] == pytest.approx(v, rel=rel), k
            assert r["identified"][k], k


def test_friction_and_clearance_both_named_in_order_with_what_each_closed(twins):
    _, r, truth = twins["fc"]
    assert set(r["effect"].split(" + ")) == set(FC), r["steps"]
    _within(r, FC)
    assert [e["effect"] for e in r["effects"]] == r["effect"].split(" + ")
    assert all(e["gap_after"] < e["gap_before"] for e in r["effects"])
    assert r["misfit"]["significant"] is False and r["missing"] is None


def test_single_effect_fit_of_a_two_effect_record_reports_a_significant_misfit(twins):
    r = twins["fc_single"][1]
    assert r["effect"] == "leaf_clearance"
    assert r["misfit"]["significant"] is True and "still missing" in r["missing"]
    assert twins["fc"][1]["steps"][0]["misfit"]["significant"] is True     # forward selection's first step


def test_noise_floor_from_repeats_within_20_percent_of_the_true_noise(twins):
    _, r, truth = twins["fc"]
    assert r["noise_floor"]["method"] == "repeats"
    assert r["noise_floor"]["nrmse"] == pytest.approx(truth["noise_nrmse"], rel=0.20)


def test_report_of_an_experiment(twins):
    folder, r, _ = twins["fc"]
    out = Path(str(folder).replace("data_", "out_"))
    saved = json.loads((out / "report.json").read_text())
    assert [Path(x["path"]).parent.name for x in saved["records"]] == ["r0_0", "r0_1"]
    md = (out / "report.md").read_text()
    assert "Noise floor" in md and "95 % intervals" in md and "| 2 | " in md     # the effects in order
    for fig in ("loops.png", "residuals.png", "ranking.png"):
        assert (out / fig).stat().st_size > 10_000


# --- the estimators on exact data (no kernels) ---------------------------------------------------------

class _Rec:
    def __init__(self, t, force):
        self.data, self.t_ramp, self.cfg = dict(time_s=t, force_N=force), 0.0, dict(frequency=40.0)


class _Model:
    fs = 2000.0


def test_noise_floor_of_repeats_is_the_noise_and_without_repeats_an_upper_bound():
    """Records = a periodic force + white noise of std sigma (range 2): the repeats' spread is sigma / 2
    in gap units (sampling error 1 / sqrt(2 dof) = 1.1 % with 4000 dof: tolerance 5 %)."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 0.5, 1 / 2000.0)
    clean = np.sin(2 * np.pi * 40 * t) + 0.1 * np.sin(6 * np.pi * 40 * t)
    sigma = 0.01

    class P:
        parts = []

    m = _Model()
    for _ in range(5):
        F = clean + rng.normal(0, sigma, len(t))
        P.parts.append((_Rec(t, F), m, None, F, 2.2))
    fl = dg.noise_floor(P)
    assert fl["method"] == "repeats" and fl["dof"] == 4 * len(t)
    assert fl["nrmse"] == pytest.approx(sigma / 2.2, rel=0.05)
    P.parts = P.parts[:1]                          # one record: the cycles' spread
    one = dg.noise_floor(P)
    assert one["method"] == "cycles" and one["nrmse"] == pytest.approx(sigma / 2.2, rel=0.10)
    P.parts = [(_Rec(t, clean + 0.05 * np.sin(2 * np.pi * 57 * t)), m, None, clean, 2.2)]   # non-periodic
    assert dg.noise_floor(P)["nrmse"] > 0.05 / math.sqrt(2) / 2.2 * 0.8


def test_intervals_of_a_linear_model_and_of_an_uninformed_parameter():
    """Linear least squares y = a + b x: the Jacobian intervals are the textbook ones (t quantile, s^2
    (X^T X)^-1), to round-off; a parameter without effect (zero column) gets its whole bounds."""
    from scipy import stats
    rng = np.random.default_rng(2)
    x = np.linspace(0, 1, 50)
    y = 1.0 + 2.0 * x + rng.normal(0, 0.1, 50)
    X = np.column_stack([np.ones(50), x])
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    r = y - X @ beta
    keys = [("e", type("Q", (), {"name": "a"})), ("e", type("Q", (), {"name": "b"})), ("e", type("Q", (), {"name": "g"}))]
    fit = dict(jac=np.column_stack([-X, np.zeros(50)]), residual=r, keys=keys, free=np.array([True, True, True]),
               values={"e": {"a": beta[0], "b": beta[1], "g": 5.0}}, lo=np.array([-10, -10, 0.0]),
               hi=np.array([10, 10, 10.0]))
    ints, ident = dg.intervals(fit, n_eff=50)
    s2 = r @ r / 47              # k = 3 (the uninformed parameter counts): s^2 and t with n - k = 47
    half = stats.t.ppf(0.975, 47) * np.sqrt(s2 * np.diag(np.linalg.inv(X.T @ X)))
    for i, k in enumerate("ab"):
        assert ints[k][0] == pytest.approx(beta[i] - half[i], rel=1e-9, abs=1e-12)
        assert ints[k][1] == pytest.approx(beta[i] + half[i], rel=1e-9, abs=1e-12)
        assert ident[k]
    assert ints["g"] == (0.0, 10.0) and not ident["g"]


# --- bad input of experiments: named before any kernel runs --------------------------------------------

def _record(root, name, kind="stand", spring="diagnose_small.toml", diagnose=""):
    d = root / name
    d.mkdir(parents=True)
    if kind == "stand":
        text = RUN.read_text().replace('"diagnose_small.toml"', f'"{MESHES / spring}"') + diagnose
    else:
        text = f'[run]\nkind = "road"\nspring = "{MESHES / spring}"\n'
    (d / "experiment.toml").write_text(text)
    t = np.arange(0.0, 0.0526, 1 / 2000.0)
    cols = ({"time_s": t, "displacement_m": 0 * t, "force_N": 1e3 * t} if kind == "stand" else
            {"time_s": t, "road_m": 0 * t, "acc_axle": 0 * t, "acc_body": 0 * t, "acc_seat": 0 * t})
    from taichi_leaf.io import write_csv
    write_csv(d / "data.csv", cols)
    return d


def _experiment(root, records, diagnose=""):
    (root / "experiment.toml").write_text(f"[experiment]\nrecords = {json.dumps(records)}\n{diagnose}")
    return root


@pytest.mark.parametrize("setup, message", [
    (lambda r: (_record(r, "a"), _record(r, "b", kind="road")),
     r"records\[1\] = 'b' cannot be combined with records\[0\] = 'a': \[run\] kind differs"),
    (lambda r: (_record(r, "a"), _record(r, "b", spring="small_2leaf.toml")),
     r"records\[1\] = 'b' cannot be combined .*\[run\] spring differs"),
    (lambda r: (_record(r, "a"), _record(r, "b", diagnose='\n[diagnose]\nevidence = 5.0\n')),
     r"b/experiment.toml: \[diagnose\]: a record of the experiment"),
])
def test_records_that_cannot_be_combined(tmp_path, setup, message):
    setup(tmp_path)
    _experiment(tmp_path, ["a", "b"])
    with pytest.raises(ValueError, match=message) as e:
        dg.load_experiment(tmp_path)
    assert "experiment.toml" in str(e.value)
    assert main(["diagnose", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("diagnose, message", [
    ('[diagnose]\ncandidates = ["static_kinetic_friction"]\n[diagnose.bounds.static_kinetic_friction]\n'
     'mu_s = 0.2\nmu_k = [0.2, 0.2]\n',
     r"\[diagnose.bounds.static_kinetic_friction\]: mu_s and mu_k fixed at 0.2 \(mu_s = mu_k\) leave gamma without effect"),
    ('[diagnose]\ncandidates = ["interleaf_friction"]\n[diagnose.design]\namplitudes = [0.001]\nfrequencies = [40.0]\n',
     r"\[diagnose.design\]: an experiment design tells candidates apart, and \[diagnose\] candidates = .* fewer than two"),
    ('[diagnose.design]\nfrequencies = [40.0]\n', r"\[diagnose.design\] amplitudes = None: must be a non-empty list"),
    ('[diagnose.design]\namplitudes = [0.001]\nfrequencies = [1e5]\n', r"\[diagnose.design\] frequencies: 100000 Hz"),
    ('[diagnose]\nholdout_cycles = 2\n', r"\[diagnose\] holdout_cycles = 2: .* in every record"),
    ('[diagnose.bounds.viscous_damping]\nc = [0, 10]\n[diagnose]\ncandidates = ["interleaf_friction"]\n',
     r"\[diagnose.bounds.viscous_damping\]: viscous_damping is not among the \[diagnose\] candidates"),
])
def test_bad_diagnose_table_of_an_experiment(tmp_path, diagnose, message):
    _record(tmp_path, "a")
    _experiment(tmp_path, ["a"], diagnose)
    with pytest.raises(ValueError, match=message) as e:
        dg.load_experiment(tmp_path)
    assert str(tmp_path / "experiment.toml") in str(e.value)


def test_experiment_lists_a_missing_record(tmp_path):
    _experiment(tmp_path, ["nowhere"])
    with pytest.raises(ValueError, match=r"experiment.toml: \[experiment\] records\[0\] = 'nowhere': no record"):
        dg.load_experiment(tmp_path)


def test_cli_synth_experiment_and_diagnose(tmp_path, capsys):
    """synth --stand-run --repeats writes an experiment of records; diagnose names the dashpot (c is linear:
    one FE run) and its noise floor comes from the repeats."""
    data = tmp_path / "m"
    run = _run_file(tmp_path, ["viscous_damping"])
    assert main(["synth", str(run), "--effect", "viscous_damping", "--param", "c=900", "--noise", "0.002",
                 "--stand-run", "0.0005:40", "--repeats", "2", "--out", str(data)]) == 0
    assert sorted(p.name for p in data.iterdir()) == ["experiment.toml", "r0_0", "r0_1", "truth.json"]
    assert main(["diagnose", str(data), "--out", str(tmp_path / "o")]) == 0
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["effect"] == "viscous_damping" and r["parameters"]["c"] == pytest.approx(900.0, rel=0.10)
    assert r["noise_floor"]["method"] == "repeats"
    assert "noise floor" in capsys.readouterr().out
    assert main(["synth", str(run), "--stand-run", "0.001", "--out", str(tmp_path / "x")]) == 2
    # the design run telling c = 0 from c = 900 apart: the dashpot force grows with the frequency and a
    # record of 2 cycles has samples ~ 1 / f: sum (F_a - F_b)^2 ~ f, 80 Hz 2 x 40 Hz; sigma is the floor x
    # the predicted range, which the spring's dynamics (first mode ~340 Hz, eyes sliding on the stand) move
    # with the frequency: the ratio within 1.5 .. 3 (measured 2.24)
    exp = dg.load_experiment(data)
    exp.design = [dict(amplitude=0.0005, frequency=f, cycles=2, offset=0.0005) for f in (40.0, 80.0)]
    fits = [dict(values={"viscous_damping": {"c": c}}) for c in (0.0, 900.0)]
    rows = dg.design(exp, dg.Models(), r["noise_floor"], fits)
    assert [row["frequency"] for row in rows] == [80.0, 40.0]
    assert 1.5 < rows[0]["expected_evidence"] / rows[1]["expected_evidence"] < 3.0


def test_candidates_calibrated_side_by_side_give_the_serial_answer(tmp_path):
    """diagnose(jobs=2): a step's candidates calibrated in two worker processes (each its own Models pool and
    preload, one Taichi thread) give the trials of the serial diagnosis: the forward runs are serial loops, so
    the numbers agree to round-off (1e-9: the preload's energy sums, parallel reductions in this process,
    differ in their last bits, and only decide when its relaxation stops checking); the report counts the
    workers' forward runs too."""
    run = _run_file(tmp_path, ["interleaf_friction", "viscous_damping"])
    data = tmp_path / "m"
    assert main(["synth", str(run), "--effect", "interleaf_friction", "--param", "mu=0.25", "--noise", "0.002",
                 "--out", str(data)]) == 0
    exp = dg.load_experiment(data)
    serial, side = dg.diagnose(exp, jobs=1), dg.diagnose(exp, jobs=2)
    assert serial["effect"] == side["effect"] == "interleaf_friction"
    for a, b in zip(serial["steps"], side["steps"], strict=True):
        for ca, cb in zip(a["candidates"], b["candidates"], strict=True):
            assert ca["effect"] == cb["effect"]
            assert cb["gap_after"] == pytest.approx(ca["gap_after"], rel=1e-9)
            assert cb["parameters"] == pytest.approx(ca["parameters"], rel=1e-9)
    assert side["forward_runs"]["stand_runs"] >= serial["forward_runs"]["stand_runs"] > 0
    with pytest.raises(ValueError, match="jobs = 0"):
        dg.diagnose(exp, jobs=0)


class _StubModel:
    """A model whose 'run' is analytic in the friction and the clearance (the dashpot adds to a run, as on the
    stand): the scheduling of calibrations, not the physics, which the test above and tests/test_diagnose.py
    check."""

    key = "stub"

    def __init__(self, stats):
        self.stats, self._runs = stats, {}

    def run_key(self, v):
        f = v.friction
        return (f.mu_s, f.mu_k, f.gamma, round(v.clearance, 12))

    def run(self, v):
        key = self.run_key(v)
        if key not in self._runs:
            self.stats["stand_runs"] += 1
            f = v.friction
            self._runs[key] = np.array([f.mu_s - 0.35, f.mu_k - 0.25, 1e-3 * (f.gamma - 40.0),
                                        f.mu_s * f.mu_k - 0.09, 50.0 * v.clearance - 0.1])
        return self._runs[key]


class _StubProblem:
    def __init__(self, exp):
        self.exp, self.stats = exp, dict(stand_runs=0, road_runs=0, wall_s=0.0)
        self.parts = [(None, _StubModel(self.stats))]

    def residual(self, v):
        return np.append(self.parts[0][1].run(v), 1e-4 * (v.dashpot - 300.0))


def _stub_experiment():
    from taichi_leaf.diagnosis import effects as fx
    from taichi_leaf.fe.contact import Friction

    bounds = {"interleaf_friction": {"mu": (0.0, 1.0)},
              "static_kinetic_friction": {"mu_s": (0.0, 1.0), "mu_k": (0.0, 1.0), "gamma": (0.0, 200.0)},
              "viscous_damping": {"c": (0.0, 1000.0)}, "leaf_clearance": {"clearance": (0.0, 0.005)}}
    return type("E", (), {"base": fx.Variant(Friction(0.2, 0.2, 0.0)), "bounds": bounds, "path": "stub"})()


def test_calibrations_side_by_side_spread_their_runs_over_the_workers_and_give_the_serial_trials():
    """_calibrations with jobs = 2 (stub runs on two threads standing in for the worker processes): the trials
    equal the serial ones exactly (the same points, starts and order), every run is made once (the serial
    count), two runs are in flight at once and never more; static/kinetic friction (which holds constant
    friction) ends after the interleaf_friction trial (it compares its fit with that optimum at the end) and
    never fits worse; a second step whose runs are all cached (the held one done at once, its holder waiting
    for it) gives the same trials without a run."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    exp = _stub_experiment()
    remaining = ["static_kinetic_friction", "viscous_damping", "interleaf_friction", "leaf_clearance"]
    serial_prob = _StubProblem(exp)
    serial = dg._calibrations(serial_prob, exp, [], remaining, None, 1, lambda s: None, None)

    log, lock, in_flight = [], threading.Lock(), [0, 0]
    both = threading.Barrier(2, timeout=10)     # the first two runs wait for each other: two at once
    worker = threading.local()

    def fake(exp_, variant):
        with lock:
            in_flight[0] += 1
            in_flight[1] = max(in_flight)
            first = sum(e[0] == "start" for e in log) < 2
            log.append(("start", variant.friction.gamma))
        if first:
            both.wait()
        if not hasattr(worker, "prob"):
            worker.prob = _StubProblem(exp_)
        m = worker.prob.parts[0][1]
        before = m.stats["stand_runs"]
        made = [(m.key, m.run_key(variant), m.run(variant))]
        with lock:
            in_flight[0] -= 1
        return made, dict(stand_runs=m.stats["stand_runs"] - before, road_runs=0, wall_s=0.0)

    def progress(line):
        log.append(("done", line.split(":")[1].strip()))

    prob = _StubProblem(exp)
    with pytest.MonkeyPatch.context() as mp, ThreadPoolExecutor(2) as pool:
        mp.setattr(dg, "_run_in_worker", fake)
        side = dg._calibrations(prob, exp, [], remaining, None, 2, progress, pool)
        again = dg._calibrations(prob, exp, [], remaining, None, 2, lambda s: None, pool)
    assert [t["added"] for t in side] == remaining
    for a, b, c in zip(serial, side, again, strict=True):
        assert a["values"] == b["values"] == c["values"] and a["evaluations"] == b["evaluations"]
        np.testing.assert_array_equal(a["residual"], b["residual"])
        np.testing.assert_array_equal(b["residual"], c["residual"])
    starts = [e for e in log if e[0] == "start"]
    assert len(starts) == prob.stats["stand_runs"] == serial_prob.stats["stand_runs"]
    assert in_flight[1] == 2
    assert log.index(("done", "interleaf_friction")) < log.index(("done", "static_kinetic_friction"))
    assert dg._sse(side[0]["residual"]) <= dg._sse(side[2]["residual"])


def test_the_refinement_stops_when_its_step_is_below_a_tenth_of_a_standard_error():
    """refine on a residual linear in two parameters plus fixed noise: the first iteration's regression is
    exact, so its step lands on the least-squares optimum (numpy lstsq, to 1e-9 of the bounds); the second
    iteration's step is then ~0 standard errors and ends the refinement before its Gauss-Newton point and the
    third iteration: (2d + 2) + 1 + (2d + 1) points instead of (2d + 2) + 1 + 2 (2d + 2); not where a
    parameter is not identified. A residual scaled 1e3 x from an optimum the
    steps approach by halves (nonlinear) takes every iteration."""
    rng = np.random.default_rng(3)
    A, noise = rng.normal(size=(200, 2)), 0.01 * rng.normal(size=200)
    x_true = np.array([0.3, 0.6])
    calls = []

    def res(points):
        calls.extend(points)
        return [A @ (p - x_true) + noise for p in points]
        yield

    lo, hi = np.zeros(2), np.ones(2)
    x, J = dg._drive(dg.refine(res, np.array([0.5, 0.5]), lo, hi, np.full(2, 0.125)), None)
    best = x_true + np.linalg.lstsq(A, -noise, rcond=None)[0]
    np.testing.assert_allclose(x, best, atol=1e-9)
    np.testing.assert_allclose(J, A, atol=1e-9)
    assert len({tuple(p) for p in calls}) == 6 + 1 + 5
    assert dg.step_is_small(J, np.zeros(2), noise, lo, hi)
    assert not dg.step_is_small(J, best - x_true + 0.01, noise, lo, hi)
    # a parameter the Jacobian does not inform (static/kinetic friction on its ridge): never converged
    assert not dg.step_is_small(np.column_stack([A[:, 0], np.zeros(200)]), np.zeros(2), noise, lo, hi)

    calls[:] = []
    def cubic(points):
        calls.extend(points)
        return [np.append(A @ (p - x_true) ** 3, noise) for p in points]
        yield

    dg._drive(dg.refine(cubic, np.array([0.9, 0.1]), lo, hi, np.full(2, 0.125)), None)
    assert len({tuple(p) for p in calls}) == 6 + 1 + 2 * 6



class _ScatterProblem:
    """A residual smooth in the static/kinetic parameters plus, with sigma > 0, a 'chaotic' part: white noise
    seeded by the parameters' bits, as stick-slip's runs part whatever the parameters' difference."""

    def __init__(self, sigma, n=4000):
        from taichi_leaf.diagnosis import effects as fx
        from taichi_leaf.fe.contact import Friction

        self.exp = type("E", (), {"base": fx.Variant(Friction(0.2, 0.2, 0.0))})()
        self.sigma, self.t, self.asked = sigma, np.linspace(0.0, 1.0, n), []

    def residual(self, v):
        f = v.friction
        self.asked.append((f.mu_s, f.mu_k, f.gamma))
        seed = abs(hash((f.mu_s, f.mu_k, f.gamma))) % 2 ** 32
        smooth = (f.mu_s - 0.3) * np.sin(7 * self.t) + (f.mu_k - 0.1) * self.t + 1e-3 * (f.gamma - 30.0)
        return smooth + self.sigma * np.random.default_rng(seed).standard_normal(len(self.t))


def _scatter_fit(prob, values, lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 200.0)):
    from taichi_leaf.diagnosis import effects as fx

    keys = [("static_kinetic_friction", p) for p in fx.effect("static_kinetic_friction").params]
    v = {"static_kinetic_friction": dict(zip(("mu_s", "mu_k", "gamma"), values))}
    return dict(names=["static_kinetic_friction"], keys=keys, free=np.array(lo) < np.array(hi), lo=np.array(lo),
                hi=np.array(hi), values=v,
                residual=prob.residual(dg.variant_of(prob.exp.base, v)))


def test_model_scatter_measures_a_chaotic_models_own_spread_and_is_nil_for_a_smooth_one():
    """model_scatter: two realisations of white noise sigma differ by sqrt(2) sigma RMS (4,000 samples: the
    estimate's sampling error ~1.1 %, tolerance 10 %); a smooth residual moves by ~1e-9 of the bounds (< 1e-8);
    a parameter on its upper bound steps inwards; a fit without free parameters has none. with_scatter adds
    floor and scatter in quadrature, degrees of freedom by Satterthwaite; a misfit 1.3 x a floor is
    significant alone and not with a scatter as large as the floor."""
    chaotic = _ScatterProblem(0.002)
    sc = dg.model_scatter(chaotic, _scatter_fit(chaotic, (0.3, 0.1, 200.0)))
    assert abs(sc["nrmse"] / (math.sqrt(2) * 0.002) - 1) < 0.10
    assert sc["dof_eff"] > 0.8 * 4000 and sc["rel"] == dg.SCATTER_REL
    assert all(0.0 <= ms <= 1.0 and 0.0 <= mk <= 1.0 and 0.0 <= g <= 200.0 for ms, mk, g in chaotic.asked)
    assert chaotic.asked[-1][2] < 200.0 and chaotic.asked[-1][0] > 0.3
    smooth = _ScatterProblem(0.0)
    assert dg.model_scatter(smooth, _scatter_fit(smooth, (0.3, 0.1, 30.0)))["nrmse"] < 1e-8
    assert dg.model_scatter(smooth, _scatter_fit(smooth, (0.3, 0.1, 30.0), hi=(0.0, 0.0, 0.0))) is None

    floor = dict(nrmse=0.002, dof_eff=100.0, method="repeats")
    both = dg.with_scatter(floor, dict(nrmse=0.002, dof_eff=50.0))
    assert both["nrmse"] == pytest.approx(0.002 * math.sqrt(2), rel=1e-12)
    assert both["dof_eff"] == pytest.approx((2 * 0.002 ** 2) ** 2 / (0.002 ** 4 / 100 + 0.002 ** 4 / 50), rel=1e-12)
    assert dg.with_scatter(floor, dict(nrmse=0.0, dof_eff=50.0))["dof_eff"] == 100.0
    r = np.full(400, 1.3 * 0.002)
    assert dg.misfit(r, 400.0, floor)["significant"] and not dg.misfit(r, 400.0, both)["significant"]


class _ValleyProblem(_ScatterProblem):
    """A smooth residual whose gamma term is flat except in a narrow well at gamma = 12.5 (a start design
    misses it), plus fixed white noise sigma (the same at every point: no scatter)."""

    def residual(self, v):
        f = v.friction
        self.asked.append((f.mu_s, f.mu_k, f.gamma))
        well = 0.05 * (1 - math.exp(-((f.gamma - 12.5) / 4.0) ** 2))
        return (well * np.sin(3 * self.t) + (f.mu_s - 0.3) * np.cos(5 * self.t) + 0.5 * (f.mu_k - 0.1) * self.t
                + self.sigma * np.random.default_rng(0).standard_normal(len(self.t)))


def test_a_fit_left_above_the_floor_profiles_its_valley_parameter_and_finds_the_well():
    """calibration with a noise floor: the design and refinement stop on the flat part (misfit ~25 x the floor,
    checked without a floor), the scatter is nil (a smooth model), so gamma is profiled over 3.125, 12.5, 50,
    200 s/m with mu_s, mu_k searched at each, then at the geometric midpoints about the best, 6.25 and 25: the
    well's value fits to the noise and the refinement from it ends at the optimum (mu to 1e-3, gamma to 0.5
    s/m); gamma's interval reaches out to the profile's neighbours it rejects (the midpoints: the well's gap
    there is ~45 x the noise), and mu_s's covers its optima at the profile's values in there (the flat part's
    term biases them).
    Where the first fit is within the floor, one run more measures the scatter (gamma is a valley parameter):
    nil, so no profile."""
    sigma = 0.001
    bounds = {"static_kinetic_friction": {"mu_s": (0.0, 1.0), "mu_k": (0.0, 1.0), "gamma": (0.0, 200.0)}}
    floor = dict(nrmse=sigma, dof=4000, dof_eff=4000.0, method="repeats", rho=0.0)
    plain = dg.calibrate(_ValleyProblem(sigma), ["static_kinetic_friction"], bounds)
    assert dg.gap(plain["residual"]) > 10 * sigma and "profile" not in plain
    prob = _ValleyProblem(sigma)
    fit = dg.calibrate(prob, ["static_kinetic_friction"], bounds, floor=floor)     # calibration, then profiled
    v = fit["values"]["static_kinetic_friction"]
    assert abs(v["mu_s"] - 0.3) < 1e-3 and abs(v["mu_k"] - 0.1) < 1e-3 and abs(v["gamma"] - 12.5) < 0.5
    assert fit["scatter"]["nrmse"] < 1e-8 and dg.gap(fit["residual"]) < 1.01 * sigma
    prof = fit["profile"]
    assert prof["param"] == "gamma" and prof["grid"] == [3.125, 6.25, 12.5, 25.0, 50.0, 200.0]
    assert int(np.argmin(prof["gaps"])) == 2 and prof["gaps"][2] < 1.01 * sigma
    ints, ident = dg.intervals(fit, 4000.0)
    assert ints["gamma"] == (6.25, 25.0) and ident["gamma"]
    assert dg.profile_midpoints([3.125, 12.5, 50.0, 200.0], 0) == [6.25]     # a best at the end: one side
    along = [pt["static_kinetic_friction"]["mu_s"] for pt in prof["points"][1:4]]    # gamma 6.25 to 25
    assert ints["mu_s"][0] == pytest.approx(min(along + [ints["mu_s"][0]])) and ints["mu_s"][0] < 0.3
    assert ints["mu_s"][1] == pytest.approx(max(along)) and ints["mu_s"][1] > 0.3

    exact = _ValleyProblem(sigma)       # a floor the first fit meets: one run for the scatter, nil: no profile
    fit = dg.calibrate(exact, ["static_kinetic_friction"], bounds, floor=dict(floor, nrmse=0.05))
    assert fit["scatter"]["nrmse"] < 1e-8 and fit["profile"] is None
    assert len(exact.asked) == plain["evaluations"] + 1 == fit["evaluations"]


class _ChaoticValley(_ScatterProblem):
    """A smooth valley with its minimum at mu_s 0.3, mu_k 0.1, gamma 30 s/m, plus a jitter of RMS sigma that is
    a new draw at points 1e-9 of the bounds apart, as stick-slip's runs are: sines whose phases turn by 1 to 100
    rad per SCATTER_REL of the parameters (round-off in them moves a phase by < 1e-5 rad)."""

    def __init__(self, sigma, n=4000):
        super().__init__(sigma, n)
        rng = np.random.default_rng(3)
        self.w, self.phi = rng.uniform(1.0, 100.0, n), rng.uniform(0.0, 2 * np.pi, n)

    def smooth(self, f):
        return ((f.mu_s - 0.3) * np.cos(5 * self.t) + 0.5 * (f.mu_k - 0.1) * self.t
                + 0.02 * (1 - math.exp(-((f.gamma - 30.0) / 20.0) ** 2)) * np.sin(3 * self.t))

    def residual(self, v):
        f = v.friction
        self.asked.append((f.mu_s, f.mu_k, f.gamma))
        u = (f.mu_s + f.mu_k + f.gamma / 200.0) / dg.SCATTER_REL
        return self.smooth(f) + self.sigma * math.sqrt(2) * np.sin(self.w * u + self.phi)


def test_a_chaotic_model_is_profiled_on_the_mean_of_an_ensemble_of_runs():
    """profiled on a model whose runs part by more than a local interval allows (scatter^2 > band): the profile
    and the refinement fit the mean of ENSEMBLE runs per point, moved by k SCATTER_REL of the bounds. The fit's
    residual is exactly that mean at its point; its jitter is sigma / sqrt(4) (4,000 samples: ~2 % sampling
    error, tolerance 15 %); the fit keeps the single runs' scatter (sqrt(2) sigma, 10 %), the mean's against a
    record sqrt((1 + 1/4) / 2) of it and two means' parting, the rerun, 1/2 of it. A smooth model is never
    averaged (the valley test above)."""
    from taichi_leaf.diagnosis import effects as fx

    sigma = 0.002
    prob = _ChaoticValley(sigma)
    bounds = {"static_kinetic_friction": {"mu_s": (0.0, 1.0), "mu_k": (0.0, 1.0), "gamma": (0.0, 200.0)}}
    floor = dict(nrmse=sigma, dof=4000, dof_eff=4000.0, method="repeats", rho=0.0)
    fit = dg.calibrate(prob, ["static_kinetic_friction"], bounds, floor=floor)
    sc = fit["scatter"]
    assert sc["ensemble"] == dg.ENSEMBLE == 4 and fit["profile"] is not None
    assert abs(sc["single"] / (math.sqrt(2) * sigma) - 1) < 0.10
    assert sc["nrmse"] == pytest.approx(sc["single"] * math.sqrt(0.5 * 1.25), rel=1e-12)
    assert sc["rerun"] == pytest.approx(sc["single"] / 2, rel=1e-12)
    keys = [("static_kinetic_friction", p) for p in fx.effect("static_kinetic_friction").params]
    x = np.array([fit["values"][n][p.name] for n, p in keys])
    lo, hi = np.zeros(3), np.array([1.0, 1.0, 200.0])
    members = [dg.scatter_point(x, lo, hi, k) for k in range(4)]
    assert len({tuple(m) for m in members}) == 4
    runs = [prob.residual(dg.variant_of(prob.exp.base, {"static_kinetic_friction": dict(zip(("mu_s", "mu_k", "gamma"), m))}))
            for m in members]
    assert np.allclose(fit["residual"], np.mean(runs, axis=0), rtol=0, atol=1e-15)
    f = dg.variant_of(prob.exp.base, fit["values"]).friction
    assert abs(dg.gap(fit["residual"] - prob.smooth(f)) / (sigma / 2) - 1) < 0.15


def test_the_reports_scatter_sentence_names_the_single_runs_and_the_means_scatter():
    """scatter_sentence: none where the misfit is significant or the floor alone explains it; else the single
    runs' parting, and for a fit to a mean of runs that mean's scatter and size."""
    left = dict(gap=0.0018, significant=False, noise_only=dict(ratio=1.36))
    one = dict(nrmse=0.0014, rel=1e-9, dof_eff=100.0)
    text = dg.scatter_sentence(left, one, True)
    assert "part by 0.0014 (stick-slip is chaotic)" in text and "1.4 x the noise floor" in text
    assert text.endswith("the intervals come from the profile below") and "mean of" not in text
    mean = dg.ensemble_scatter(one, 4)
    text = dg.scatter_sentence(left, mean, False)
    assert "part by 0.0014" in text and f"mean of 4 such runs per point, whose own scatter is {mean['nrmse']:.4f}" in text
    assert text.endswith("whatever their intervals say")
    assert dg.scatter_sentence(dict(left, significant=True), one, True) is None
    assert dg.scatter_sentence(dict(gap=0.0013, significant=False), one, True) is None


def test_the_run_to_narrow_a_profiled_parameter_tells_its_intervals_ends_apart(tmp_path):
    """profile_ends: the profile's optima at the lowest and highest of its values inside gamma's interval (what
    a run must tell apart to narrow it), none with one value in it; the report's Markdown proposes the design's
    first run for it. A design with one candidate is refused unless that candidate has a profiled parameter."""
    pts = [{"static_kinetic_friction": dict(mu_s=0.2 + 0.05 * i, mu_k=0.1, gamma=g)}
           for i, g in enumerate((3.125, 12.5, 50.0, 200.0))]
    prof = dict(param="gamma", grid=[3.125, 12.5, 50.0, 200.0], points=pts, gaps=[0.003, 0.002, 0.0021, 0.004])
    a, b = dg.profile_ends(prof, (3.125, 50.0))
    assert a["values"] is pts[0] and b["values"] is pts[2]
    assert dg.profile_ends(prof, (5.0, 40.0)) is None
    rows = [dict(amplitude=0.003, frequency=40.0, cycles=2, offset=0.003, rms_difference_over_noise=2.5,
                 expected_evidence=80.0), dict(amplitude=0.0003, frequency=20.0, cycles=2, offset=0.0003,
                                               rms_difference_over_noise=0.4, expected_evidence=3.0)]
    lines = dg._design_lines(rows, "the noise with the model's scatter")
    assert lines[0].startswith("Run next: amplitude 3 mm, 40 Hz, 2 cycles") and "2.5 x the noise with" in lines[0]
    assert lines[-1] == "| 0.3 | 20 | 2 | 0.40 | 3.0 |"
    _record(tmp_path, "a")
    _experiment(tmp_path, ["a"], '[diagnose]\ncandidates = ["static_kinetic_friction"]\n[diagnose.design]\n'
                                 'amplitudes = [0.001]\nfrequencies = [40.0]\n')
    assert dg.load_experiment(tmp_path).design[0]["amplitude"] == 0.001
