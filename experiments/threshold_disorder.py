"""Threshold disorder (issue 24 item 6): the other classical disorder of lattice fracture
models, a random threshold per spring, alone (r = 0) and with the paper's soft/hard disorder
(r = 0.1), k = 10, on the paper's lattice (C engine, the recommended method).

Spring i breaks when its tension exceeds sigma* t_i (sigma* = 1), t_i drawn per sample
(:func:`jaxfrac.ensemble_thresholds`) by one of :data:`LAWS`: uniform in [1 - W, 1 + W], or
Weibull of modulus M and mean 1. Both are placed on one axis by the spread of t, its coefficient
of variation (uniform: W / sqrt 3; Weibull: sqrt(Gamma(1 + 2/M) / Gamma(1 + 1/M)^2 - 1)). The
points of one r share their spring constants and the uniform numbers their thresholds are drawn
from (the seed depends on the sweep and r only), so the uniform widths are paired with each other
and with the point without threshold disorder (:func:`._common.difference`). r = 0 without
threshold disorder is one deterministic lattice (one sample). 30 samples per point otherwise.

Questions: does threshold disorder lower the strength and raise the toughness (E_s), as crack
paths that wander to the weak springs suggest? Does the improvement by soft/hard disorder
(sigma_max at r = 0.1 over r = 0) survive it?
Data: DIR/<scale>/thresholds/*.h5; summary DIR/<scale>/summary_thresholds.json; figure
docs/figures/threshold_disorder.png.
"""

from __future__ import annotations

from math import gamma, sqrt

import numpy as np

from ._common import Point, collect, curves_figure, difference, judge, run_sweep, write_summary

#: "" is the point without threshold disorder (every t_i = 1)
LAWS = ("", "uniform:0.1", "uniform:0.2", "uniform:0.4", "uniform:0.6", "weibull:10", "weibull:3")
R_VALUES = (0.0, 0.1)
K = 10.0
QUANTITIES = ("sigma_max", "E_s", "n_cut", "eps_max")


def spread(law: str) -> float:
    """The coefficient of variation of the threshold multipliers t drawn by ``law``."""
    if not law:
        return 0.0
    name, x = law.split(":")
    x = float(x)
    if name == "uniform":
        return x / sqrt(3.0)
    return sqrt(gamma(1.0 + 2.0 / x) / gamma(1.0 + 1.0 / x) ** 2 - 1.0)


def point(scale, r: float, law: str) -> Point:
    return Point("thresholds", r, K, scale, threshold_disorder=law, samples=1 if (r == 0.0 and not law) else None)


def points(scale):
    return [point(scale, r, law) for r in R_VALUES for law in LAWS]


def verdicts(values: dict) -> dict:
    """``values[r][law][q]``: per-sample quantities. Verdicts:

    * ``threshold_disorder[r][law][q]`` (q = sigma_max, E_s): against no threshold disorder at
      the same r ("raises" / "lowers" / "no change within 2 SE", paired where the samples are);
    * ``soft_hard_improvement[law]``: sigma_max and E_s at r = 0.1 against r = 0 under the same law.
    """
    rs = sorted(values)
    out = {"threshold_disorder": {}, "soft_hard_improvement": {}}
    for r in rs:
        base = values[r][""]
        out["threshold_disorder"][r] = {law: {q: judge(difference(v[q], base[q])) for q in ("sigma_max", "E_s")}
                                        for law, v in values[r].items() if law}
    for law in values[rs[0]]:
        out["soft_hard_improvement"][law or "none"] = {
            q: dict(zip(("difference", "se"), difference(values[rs[-1]][law][q], values[rs[0]][law][q])),
                    verdict=judge(difference(values[rs[-1]][law][q], values[rs[0]][law][q])))
            for q in ("sigma_max", "E_s")}
    return out


def run(scale, out, figdir=None, progress=True, **_):
    pts = points(scale)
    files = run_sweep(pts, out, progress)
    values, rows, wall = collect(pts, files, lambda p, rf: {q: np.asarray(rf[q], float) for q in QUANTITIES},
                                 lambda p: (p.r, p.threshold_disorder),
                                 lambda p: dict(r=p.r, law=p.threshold_disorder or "none",
                                                spread=spread(p.threshold_disorder)))
    summary = dict(k=K, rows=rows, verdicts=verdicts(values), wall_seconds=wall,
                   scale=[scale.cols, scale.rows, scale.samples, scale.vs])
    write_summary(out, scale, "thresholds", summary)
    panels = (("sigma_max", r"$\langle\sigma_{max}\rangle$"), ("E_s", r"$\langle E_s\rangle$"),
              ("n_cut", r"$\langle N_{cut}\rangle$"))
    curves = []
    for i, r in enumerate(R_VALUES):
        for family, fmt in (("uniform", "o-"), ("weibull", "s--")):
            laws = sorted([law for law in LAWS if not law or law.startswith(family)], key=spread)
            curves.append((f"r = {r:g}, {family}", fmt, f"C{i}", [spread(law) for law in laws],
                           [values[r][law] for law in laws]))
    path = curves_figure("threshold_disorder", scale, figdir, panels, curves,
                         "threshold spread (coefficient of variation of t)",
                         f"threshold disorder: {scale.cols} x {scale.rows}, {scale.samples} samples per point",
                         ylabel_suffix=f" (k = {K:g})", legend_size=7)
    return {"threshold_disorder": path}, summary
