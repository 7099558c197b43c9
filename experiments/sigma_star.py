"""sigma* and large deformation (the paper's last section; issue 24 item 6): does a larger
breaking threshold, i.e. larger deformation at fracture (as in polymer gels), raise the
strength or the toughness?

sigma* in {0.5, 1, 2, 5} at r in {0, 0.1, 0.4}, k = 10, on the paper's lattice (C engine, the
recommended method), 30 samples per disordered point (r = 0 is one deterministic lattice: one
sample). The wall speed is scaled with the threshold, v_s = 1e-3 sigma* (quick: 1e-2 sigma*), so
that a *linear* network (small displacements, springs that do not turn) would give exactly
sigma_max ∝ sigma*, E_s ∝ sigma*^2, eps ∝ sigma* and the same cuts at the same scaled times
(u -> sigma* u solves the overdamped equations when v_s -> sigma* v_s): every departure of
sigma_max / sigma*, E_s / sigma*^2 and eps / sigma* from constant is then the large deformation
(the springs' rotation and stretch), not a change of loading rate. One part does not scale even
in the linear limit: the last springs that join the walls carry the load by turning (a mechanism
of the linear network), so the walls part at a strain of order 0.1 whatever sigma*
(tests/test_future_studies.py); E_s, which integrates that low-stress tail, grows relative to
sigma*^2 at small sigma*, while E_r (the energy the cut springs release) does not: E_r /
sigma*^2 is the cleaner toughness here. A soft spring (k = 1) at the
threshold is stretched by sigma* (l = 1 + sigma*: already twice its length at sigma* = 1), a
hard one by sigma* / 10.

Every point shares its disorder draws with the other sigma* at the same r (the seed depends on
the sweep and r only), so differences between sigma* are paired (:func:`._common.difference`).
max_strain = max(2, 2 sigma*). Data: DIR/<scale>/sigma_star/*.h5; summary
DIR/<scale>/summary_sigma_star.json; figure docs/figures/sigma_star.png.
"""

from __future__ import annotations

import numpy as np

from ._common import Point, collect, curves_figure, difference, judge, run_sweep, write_summary

SIGMA_STARS = (0.5, 1.0, 2.0, 5.0)
R_VALUES = (0.0, 0.1, 0.4)
K = 10.0
#: per-sample quantities, each divided by the power of sigma* a linear network scales it with
SCALED = {"sigma_max": 1, "E_s": 2, "E_r": 2, "eps_max": 1, "eps_end": 1, "n_cut": 0}


def point(scale, r: float, sigma_star: float) -> Point:
    return Point("sigma_star", r, K, scale, threshold=sigma_star, vs=scale.vs * sigma_star,
                 max_strain=max(2.0, 2.0 * sigma_star), samples=1 if r == 0.0 else None)


def points(scale):
    return [point(scale, r, s) for r in R_VALUES for s in SIGMA_STARS]


def rate_check_points(scale):
    """sigma* = 5 at the unscaled wall speed (v_s = scale.vs, 1/5 of the main points'): whether
    the main points' verdicts at sigma* = 5 come from the large deformation or from loading
    5x faster than at sigma* = 1 in absolute terms (the same disorder, paired)."""
    s = SIGMA_STARS[-1]
    return [Point("sigma_star", r, K, scale, threshold=s, vs=scale.vs,
                  max_strain=max(2.0, 2.0 * s)) for r in R_VALUES if r > 0]


def scaled(rf, sigma_star: float) -> dict:
    """The per-sample quantities of a point's file divided by sigma*^power (:data:`SCALED`)."""
    return {q: np.asarray(rf[q], float) / sigma_star ** m for q, m in SCALED.items()}


def verdicts(values: dict) -> dict:
    """``values[r][sigma*]``: per-sample scaled quantities (:func:`scaled`). Verdicts:

    * ``large_deformation[r][q]`` for q in sigma_max, E_s, E_r: the scaled quantity at the
      largest sigma* against the smallest (paired): "raises" / "lowers" / "no change within 2 SE";
    * ``disorder_raises[sigma*][r][q]``: at each sigma*, the quantity at r > 0 against r = 0.
    """
    rs = sorted(values)
    s_lo, s_hi = min(values[rs[0]]), max(values[rs[0]])
    out = {"large_deformation": {}, "disorder": {}}
    for r in rs:
        out["large_deformation"][r] = {
            q: dict(zip(("difference", "se"), difference(values[r][s_hi][q], values[r][s_lo][q])),
                    verdict=judge(difference(values[r][s_hi][q], values[r][s_lo][q])))
            for q in ("sigma_max", "E_s", "E_r")}
    for s in values[rs[0]]:
        out["disorder"][s] = {r: {q: judge(difference(values[r][s][q], values[rs[0]][s][q]))
                                  for q in ("sigma_max", "E_s")} for r in rs[1:]}
    return out


def run(scale, out, figdir=None, progress=True, **_):
    pts, checks = points(scale), rate_check_points(scale)
    files = run_sweep(pts + checks, out, progress)
    files, check_files = files[:len(pts)], files[len(pts):]
    values, rows, wall = collect(pts, files, lambda p, rf: scaled(rf, p.threshold), lambda p: (p.r, p.threshold),
                                 lambda p: dict(r=p.r, sigma_star=p.threshold, vs=p.wall_speed))
    rate = {}
    for p, rf in zip(checks, check_files):  # sigma* = 5 at v_s = scale.vs against the scaled v_s
        v, main = scaled(rf, p.threshold), values[p.r][p.threshold]
        rate[p.r] = {q: dict(zip(("unscaled_vs", "scaled_vs", "difference", "se"),
                                 (*(float(np.mean(x)) for x in (v[q], main[q])), *difference(v[q], main[q]))))
                     for q in ("sigma_max", "E_s", "E_r", "n_cut")}
        wall += float(rf.attrs["wall_seconds"])
    summary = dict(k=K, scaled_by=SCALED, rows=rows, verdicts=verdicts(values), rate_check=rate, wall_seconds=wall,
                   scale=[scale.cols, scale.rows, scale.samples, scale.vs])
    write_summary(out, scale, "sigma_star", summary)
    panels = (("sigma_max", r"$\langle\sigma_{max}\rangle / \sigma^*$"), ("E_s", r"$\langle E_s\rangle / \sigma^{*2}$"),
              ("E_r", r"$\langle E_r\rangle / \sigma^{*2}$"),
              ("eps_end", r"strain at fracture $\langle\varepsilon_{end}\rangle / \sigma^*$"),
              ("n_cut", r"$\langle N_{cut}\rangle$"))
    curves = [(f"r = {r:g}", "o-", f"C{i}", SIGMA_STARS, [values[r][s] for s in SIGMA_STARS])
              for i, r in enumerate(R_VALUES)]
    path = curves_figure("sigma_star", scale, figdir, panels, curves, r"threshold $\sigma^*$ ($v_s \propto \sigma^*$)",
                         f"sigma* and large deformation: {scale.cols} x {scale.rows}, k = {K:g}, {scale.samples} "
                         "samples (flat = linear elasticity)", log_xticks=SIGMA_STARS, width=3.6)
    return {"sigma_star": path}, summary
