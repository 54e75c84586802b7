"""The static/kinetic twin's valley, measured: a twin record of hidden static/kinetic friction made with the
given stand runs (two repeats, noise 0.2 %, seed 21, as benchmarks/diagnose_twins.py), then the gap at the
truth, at the truth with mu_s moved by 1e-8, 2e-8, 3e-8 (the model's own scatter: stick-slip is chaotic), and
the profile along gamma (mu_s and mu_k calibrated at each value, ``diagnose.calibrate`` with gamma pinned).
With ``--ensemble R`` every point is the mean of R runs whose parameters are moved by k SCATTER_REL of their
bounds (k = 0 .. R - 1), as ``diagnose.profiled`` fits a chaotic model (``diagnose._Ensemble``); a gamma of 0
calibrates all three parameters. README "Diagnosis": the valley tables and the experiments tried for the
static/kinetic check.

    PYTHONPATH=. python benchmarks/diagnose_profile.py                         # the twin's 1 mm and 0.3 mm at 40 Hz
    PYTHONPATH=. python benchmarks/diagnose_profile.py --runs 3:40 1:40        # amplitude mm:frequency Hz ...
    PYTHONPATH=. python benchmarks/diagnose_profile.py --gammas 10 30 90 --hidden 0.32 0.12 30
    PYTHONPATH=. python benchmarks/diagnose_profile.py --ensemble 4 --gammas 0 10 30 80
"""

import argparse
import copy
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

import taichi_leaf
from taichi_leaf.diagnosis import diagnose as dg

sys.path.insert(0, str(Path(__file__).resolve().parent))
import diagnose_twins as tw  # noqa: E402  (the twins' run file)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", default=["1:40", "0.3:40"], help="stand runs, amplitude mm:frequency Hz "
                    "(offset = amplitude)")
    ap.add_argument("--hidden", nargs=3, type=float, default=[0.32, 0.12, 30.0], metavar=("MU_S", "MU_K", "GAMMA"))
    ap.add_argument("--gammas", nargs="+", type=float, default=[5, 10, 20, 40, 80, 160],
                    help="gamma values of the profile (s/m); 0: gamma calibrated too")
    ap.add_argument("--ensemble", type=int, default=1, help="runs whose mean each point is")
    args = ap.parse_args()
    taichi_leaf.init(arch="cpu")
    runs = []
    for r in args.runs:
        a, f = (float(v) for v in r.split(":"))
        runs.append(dict(amplitude=a * 1e-3, frequency=f, offset=a * 1e-3))
    truth = dict(zip(("mu_s", "mu_k", "gamma"), args.hidden))
    root, models = Path(tempfile.mkdtemp(prefix="profile_")), dg.Models()
    folder, _ = dg.synthesize(tw.run_file(root, ["static_kinetic_friction"]), root / "data",
                              {"static_kinetic_friction": truth}, noise=0.002, seed=21, models=models, runs=runs,
                              repeats=2)
    exp = dg.load_experiment(folder)
    prob = Mean(dg.problem(exp, models), exp.bounds["static_kinetic_friction"], args.ensemble)

    def gap(**v):
        return dg.gap(prob.residual(dg.variant_of(exp.base, {"static_kinetic_friction": dict(truth, **v)})))

    print(f"runs {args.runs}; hidden {truth}; noise floor {dg.noise_floor(prob.prob)['nrmse']:.5f}; "
          f"means of {args.ensemble} run(s)")
    print(f"gap at the truth {gap():.5f}; mu_s + 1e-8, 2e-8, 3e-8: "
          + ", ".join(f"{gap(mu_s=truth['mu_s'] + e):.5f}" for e in (1e-8, 2e-8, 3e-8)))
    print("| gamma (s/m) | mu_s | mu_k | gap | points |\n|---|---|---|---|---|")
    for g in args.gammas:
        b = copy.deepcopy(exp.bounds)
        if g > 0:
            b["static_kinetic_friction"]["gamma"] = (g, g)
        fit = dg.calibrate(prob, ["static_kinetic_friction"], b)
        v = fit["values"]["static_kinetic_friction"]
        print(f"| {v['gamma']:.4g}{'' if g > 0 else ' (calibrated)'} | {v['mu_s']:.4f} ({100 * (v['mu_s'] / truth['mu_s'] - 1):+.1f} %) "
              f"| {v['mu_k']:.4f} ({100 * (v['mu_k'] / truth['mu_k'] - 1):+.1f} %) | {dg.gap(fit['residual']):.5f} | "
              f"{fit['evaluations']} |", flush=True)


KEYS = ("mu_s", "mu_k", "gamma")


class Mean:
    """A Problem whose residual is that of the mean of ``size`` runs, their static/kinetic parameters moved by
    k SCATTER_REL of the ``bounds``' spans (``diagnose.scatter_point``, as ``diagnose._Ensemble``); size 1: the
    problem itself."""

    def __init__(self, prob, bounds, size):
        self.prob, self.exp, self.size = prob, prob.exp, size
        self.lo, self.hi = (np.array([bounds[k][i] for k in KEYS], float) for i in (0, 1))

    def residual(self, variant, holdout=False):
        f = variant.friction
        x = np.array([getattr(f, k) for k in KEYS])
        runs = [self.prob.residual(replace(variant, friction=replace(
            f, **dict(zip(KEYS, map(float, dg.scatter_point(x, self.lo, self.hi, i)))))), holdout)
            for i in range(self.size)]
        return np.mean(runs, axis=0)


if __name__ == "__main__":
    main()
