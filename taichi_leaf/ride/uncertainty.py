"""Friction uncertainty to comfort (issue 12 item 4): the paper's Table 2 scatter of mu_s and mu_k propagated
to A(8) and T per surface and road class (ride layer; chaospy, no Taichi here).

Per surface the coefficients are independent normals N(mu_s, sigma_mu_s), N(mu_k, sigma_mu_k) of Table 2
(the paper gives no correlation: independence is the assumption). Design: the first N points of the
joint's Sobol sequence (chaospy, quasi-random; its first point is the mean). Every design point is a
friction with its own preload, static load and roads (a sweep, taichi_leaf.ride.sweep), all on the same road
seed (the band is the friction's alone; the road's spread is the study's --seeds). Per surface, class and
metric a polynomial chaos expansion of ``order`` in (mu_s, mu_k) is fitted to the N results by least squares
(point collocation, chaospy.fit_regression); it needs at least as many points as terms (``minimum_samples``).
From it: mean and standard deviation (chaospy.E, chaospy.Std of the expansion) and the 95 % band, the 2.5 and
97.5 % quantiles of the expansion over BAND_POINTS Sobol points of the joint; for pairs of surfaces the band of
their difference on the same road (both expansions over the joint of the four coefficients).
"""

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

METRICS = {"A8_m_s2": "A(8) m/s²", "T_percent": "T %"}
BAND = (2.5, 97.5)
BAND_POINTS = 2 ** 14
DIFFERENCE_COLUMNS = ("pair", "road_class", "metric", "relative_mean_percent", "relative_low_percent",
                      "relative_high_percent", "difference_mean", "difference_low", "difference_high", "paper_percent")
BAND_COLUMNS = ("surface_condition", "road_class", "metric", "samples", "order", "mean", "std", "band_low",
                "band_high", "runs_min", "runs_max", "fit_rms_residual", "paper")


@dataclass(frozen=True)
class Design:
    """The friction design of one surface: its Friction (means and sigmas), the chaospy joint of (mu_s, mu_k),
    the expansion of ``order`` and the ``nodes`` (2 x samples: mu_s, mu_k)."""

    friction: object
    joint: object
    order: int
    nodes: np.ndarray

    def frictions(self):
        """The Friction of every design point (Table 2's gamma and name kept, sigmas 0: each point is exact)."""
        return [replace(self.friction, mu_s=float(s), mu_k=float(k), sigma_mu_s=0.0, sigma_mu_k=0.0)
                for s, k in self.nodes.T]


def joint(friction):
    """Independent normals of mu_s and mu_k with Table 2's means and standard deviations."""
    import chaospy

    return chaospy.J(chaospy.Normal(friction.mu_s, friction.sigma_mu_s), chaospy.Normal(friction.mu_k, friction.sigma_mu_k))


def minimum_samples(order):
    """Terms of a total-order ``order`` expansion in two variables: the fewest points a least-squares fit takes."""
    return math.comb(order + 2, 2)


def design(friction, samples, order=1):
    """The Sobol design of ``samples`` points of a surface (a Friction with its sigmas). Too few points for the
    order, or no scatter, raise ValueError naming --samples / --order / the surface."""
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise ValueError(f"--order {order!r}: the expansion's order must be an integer >= 1")
    need = minimum_samples(order)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < need:
        raise ValueError(f"--samples {samples!r}: an order-{order} expansion in (mu_s, mu_k) has {need} terms; "
                         f"the design needs at least {need} points")
    if not (friction.sigma_mu_s > 0 and friction.sigma_mu_k > 0):
        raise ValueError(f"surface {friction.name!r}: no standard deviation of mu_s / mu_k (Table 2 presets have them)")
    j = joint(friction)
    return Design(friction, j, order, np.asarray(j.sample(samples, rule="sobol"), float).reshape(2, samples))


def sample_frictions(designs):
    """{case prefix: Friction} and {prefix: row tags} of every design point: <surface>_q<k>."""
    frictions, tags = {}, {}
    for name, d in designs.items():
        for k, f in enumerate(d.frictions()):
            key = f"{name}_q{k}"
            frictions[key] = f
            tags[key] = dict(surface_condition=name, sample=k, mu_s=f.mu_s, mu_k=f.mu_k)
    return frictions, tags


def fit(d, values):
    """The expansion of ``d``'s order fitted by least squares to ``values`` at the design points."""
    import chaospy

    return chaospy.fit_regression(chaospy.generate_expansion(d.order, d.joint), d.nodes, np.asarray(values, float))


def expansions(rows, designs, metrics=METRICS):
    """{(surface, class, metric): (fitted expansion, values at the design points)} of the result rows (a row
    per design point and class, tagged surface_condition, sample, road_class). A point missing is an error."""
    out = {}
    for name, d in designs.items():
        for c in dict.fromkeys(r["road_class"] for r in rows):
            runs = sorted((r for r in rows if r["surface_condition"] == name and r["road_class"] == c),
                          key=lambda r: r["sample"])
            if [r["sample"] for r in runs] != list(range(d.nodes.shape[1])):
                raise ValueError(f"{name} class {c}: results of samples {[r['sample'] for r in runs]}, the design "
                                 f"has {d.nodes.shape[1]}")
            for key in metrics:
                v = [r[key] for r in runs]
                out[name, c, key] = fit(d, v), v
    return out


def bands(rows, designs, paper=None, metrics=METRICS):
    """Rows of uncertainty.csv: per surface, class and metric the expansion's mean and std (chaospy.E, Std), its
    95 % band (quantiles over BAND_POINTS Sobol points of the joint), the fit's RMS residual, the runs' range
    and the paper's value (``paper``: study.paper_table5(); index 0 A(8), 1 T)."""
    import chaospy

    paper = paper or {}
    out = []
    for (name, c, key), (model, v) in expansions(rows, designs, metrics).items():
        d = designs[name]
        y = model(*np.asarray(d.joint.sample(BAND_POINTS, rule="sobol"), float))
        lo, hi = np.percentile(y, BAND)
        ref = paper.get((name, c))
        out.append(dict(surface_condition=name, road_class=c, metric=key, samples=len(v), order=d.order,
                        mean=float(chaospy.E(model, d.joint)), std=float(chaospy.Std(model, d.joint)),
                        band_low=float(lo), band_high=float(hi),
                        fit_rms_residual=float(np.sqrt(np.mean((model(*d.nodes) - np.asarray(v)) ** 2))),
                        runs_min=min(v), runs_max=max(v), paper=ref[list(metrics).index(key)] if ref else math.nan))
    return out


def differences(rows, designs, paper=None, pairs=None, metrics=METRICS):
    """Rows of differences.csv: for each pair (a, b) of surfaces (default study_stats.PAIRS, where both were
    run), class and metric, the friction scatter's distribution of the difference on the same road: the two
    expansions over BAND_POINTS Sobol points of the joint of both surfaces' four coefficients (independent),
    the relative difference 100 (x_a / x_b - 1) % (mean, 95 % band) and x_a - x_b (mean, band), beside the
    paper's relative difference."""
    import chaospy

    from .study_stats import PAIRS

    paper = paper or {}
    fits = expansions(rows, designs, metrics)
    out = []
    for a, b in pairs or PAIRS:
        if a not in designs or b not in designs:
            continue
        fa, fb = designs[a].friction, designs[b].friction
        both = chaospy.J(*(chaospy.Normal(m, s) for m, s in ((fa.mu_s, fa.sigma_mu_s), (fa.mu_k, fa.sigma_mu_k),
                                                              (fb.mu_s, fb.sigma_mu_s), (fb.mu_k, fb.sigma_mu_k))))
        x = np.asarray(both.sample(BAND_POINTS, rule="sobol"), float)
        for (name, c, key), (model, _) in fits.items():
            if name != a or (b, c, key) not in fits:
                continue
            ya, yb = model(x[0], x[1]), fits[b, c, key][0](x[2], x[3])
            rel, diff = 100 * (ya / yb - 1), ya - yb
            pa, pb = paper.get((a, c)), paper.get((b, c))
            index = list(metrics).index(key)
            out.append(dict(pair=f"{a} vs {b}", road_class=c, metric=key, relative_mean_percent=float(rel.mean()),
                            relative_low_percent=float(np.percentile(rel, BAND[0])),
                            relative_high_percent=float(np.percentile(rel, BAND[1])), difference_mean=float(diff.mean()),
                            difference_low=float(np.percentile(diff, BAND[0])),
                            difference_high=float(np.percentile(diff, BAND[1])),
                            paper_percent=100 * (pa[index] / pb[index] - 1) if pa and pb else math.nan))
    return out


def overlaps(band_rows, metric="A8_m_s2"):
    """Per class every pair of surfaces: do their 95 % bands of ``metric`` overlap? (rows: class, a, b, overlap,
    gap: the distance between the bands, negative where they overlap)."""
    out = []
    for c in dict.fromkeys(r["road_class"] for r in band_rows):
        sel = [r for r in band_rows if r["road_class"] == c and r["metric"] == metric]
        for i, a in enumerate(sel):
            for b in sel[i + 1:]:
                gap = max(a["band_low"], b["band_low"]) - min(a["band_high"], b["band_high"])
                out.append(dict(road_class=c, metric=metric, surface_a=a["surface_condition"],
                                surface_b=b["surface_condition"], overlap=bool(gap <= 0), gap=gap))
    return out


def write(band_rows, overlap_rows, difference_rows, out, note):
    """uncertainty.csv, overlaps.csv, differences.csv and uncertainty.md into ``out``."""
    from .study_stats import write_csv

    out = Path(out)
    write_csv(out / "uncertainty.csv", BAND_COLUMNS, band_rows)
    write_csv(out / "overlaps.csv", ("road_class", "metric", "surface_a", "surface_b", "overlap", "gap"), overlap_rows)
    write_csv(out / "differences.csv", DIFFERENCE_COLUMNS, difference_rows)
    lines = [note, "", "| surface | class | metric | samples | mean | std | 95 % band | runs | paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in band_rows:
        lines.append(f"| {r['surface_condition']} | {r['road_class']} | {METRICS.get(r['metric'], r['metric'])} | "
                     f"{r['samples']} | {r['mean']:.4g} | {r['std']:.3g} | [{r['band_low']:.4g}, {r['band_high']:.4g}] | "
                     f"{r['runs_min']:.4g} .. {r['runs_max']:.4g} | "
                     f"{'' if not math.isfinite(r['paper']) else format(r['paper'], '.4g')} |")
    lines += ["", "Do the surfaces' A(8) bands overlap? (gap: distance between the bands, < 0 where they overlap)", "",
              "| class | surfaces | overlap | gap m/s² |", "|---|---|---|---|"]
    lines += [f"| {o['road_class']} | {o['surface_a']} / {o['surface_b']} | {'yes' if o['overlap'] else 'no'} | "
              f"{o['gap']:+.3g} |" for o in overlap_rows]
    if difference_rows:
        lines += ["", "Friction differences on the same road within Table 2's scatter: 100 (x_a / x_b - 1) %, mean and "
                  "95 % band", "", "| pair | class | metric | mean % | 95 % band % | paper % |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['pair']} | {r['road_class']} | {METRICS.get(r['metric'], r['metric'])} | "
                  f"{r['relative_mean_percent']:+.1f} | [{r['relative_low_percent']:+.1f}, {r['relative_high_percent']:+.1f}] | "
                  f"{'' if not math.isfinite(r['paper_percent']) else format(r['paper_percent'], '+.1f')} |"
                  for r in difference_rows]
    (out / "uncertainty.md").write_text("\n".join(lines) + "\n")


def uncertainty_sweep(spring_path, designs, classes, seed, duration, mesh, fade, skip, scaling, arch="cpu"):
    """The sweep of every design point x class (study.road_sweep): cases <surface>_q<k>_<class>, rows tagged with
    surface_condition, sample, mu_s, mu_k; the design (points, order, rule) in its definition."""
    from .study import road_sweep

    frictions, tags = sample_frictions(designs)
    sw = road_sweep("uncertainty", spring_path, frictions, classes, (seed,), duration, mesh, fade, skip, scaling,
                    arch, tags)
    d = next(iter(designs.values()))
    return replace(sw, definition=dict(sw.definition, samples=d.nodes.shape[1], order=d.order, rule="sobol"))


def uncertainty(spring_path, out, samples, order=1, surfaces=("dry_clean", "rusty_dry", "graphite_grease"),
                classes=("A", "B", "C"), seed=1, duration=20.0, mesh=None, fade=0.5, skip=None, mass_scaling_dt=None,
                fibre_scaling_dt="auto", arch="cpu", jobs=None, scheduler=None, resume=False, progress=True):
    """The propagation (module docstring) on the spring file: every design point of every surface x class on road
    ``seed`` as one sweep; writes the sweep's files (cases/<surface>_q<k>_<class>/, results/, sweep.csv with the
    sampled mu), uncertainty.csv / .md, overlaps.csv, differences.csv, uncertainty.json. Returns (band rows,
    overlap rows, difference rows)."""
    import time

    from ..fe.contact import friction_preset
    from ..files import write_json
    from . import sweep
    from .study import ROAD_MESH, check_roads, paper_table5

    mesh = ROAD_MESH if mesh is None else mesh
    scaling = (mass_scaling_dt, None if mass_scaling_dt else fibre_scaling_dt)
    n = len(surfaces) * samples * len(classes)
    designs = {s: design(friction_preset(s), samples, order) for s in surfaces}   # checked before anything starts
    skip_s = check_roads(spring_path, out, duration, fade, skip, classes, n,
                         min(n, 1 if scheduler else jobs or os.cpu_count()), mesh, scaling, seed,
                         len(surfaces) * samples)
    sw = uncertainty_sweep(spring_path, designs, classes, seed, duration, mesh, fade, skip_s, scaling, arch)
    t0 = time.perf_counter()
    rows = sweep.run(sw, out, scheduler, jobs, resume, progress)
    band_rows = bands(rows, designs, paper_table5())
    overlap_rows = overlaps(band_rows)
    difference_rows = differences(rows, designs, paper_table5())
    write(band_rows, overlap_rows, difference_rows, out, f"Friction uncertainty (Table 2: independent normal mu_s, mu_k per surface) "
          f"through the FE model: {samples} Sobol points per surface, order-{order} polynomial chaos fitted to them, "
          f"95 % band = 2.5..97.5 % quantiles of the expansion; road seed {seed}, {duration} s at 20 m/s, metrics "
          f"after {skip_s} s (the same road for every point).")
    write_json(Path(out) / "uncertainty.json", dict(spring=str(spring_path), samples=samples, order=order, seed=seed,
                                                    duration_s=duration, skip_s=skip_s, mesh=mesh,
                                                    wall_s=time.perf_counter() - t0, bands=band_rows,
                                                    overlaps=overlap_rows, differences=difference_rows))
    return band_rows, overlap_rows, difference_rows
