"""The energy criterion's sigma_max against r (the paper leaves it "for later"; issue 24 item 6):
e* = 5, k = 10, r in {0, 0.1, 0.2, 0.4, 0.7, 1}, under both readings of the threshold
(:mod:`.energy_criterion`: "half", a spring breaks when k (l - l0)^2 / 2 > e*, and "full",
k (l - l0)^2 > e*), 30 samples per disordered point (r = 0 and r = 1 are uniform lattices: one
sample), on the paper's lattice (C engine, the recommended method).

Under the energy rule a spring breaks at the tension sqrt(2 k e*) ("half"; sqrt(k e*) "full"):
10 for a hard spring and 3.2 for a soft one, so soft springs are now the weak ones in force as
well as the compliant ones, unlike the force criterion where every spring breaks at sigma* = 1.
Question: does mixing in soft springs still raise sigma_max (as under the force criterion), or
only lower it? The points at r = 0 and 0.1 are those of the reproduction's energy sweep (the
same files). Data: DIR/<scale>/energy/*.h5; summary DIR/<scale>/summary_energy_r.json; figure
docs/figures/energy_r.png.
"""

from __future__ import annotations

import numpy as np

from ._common import collect, curves_figure, difference, judge, run_sweep, write_summary
from .energy_criterion import E_STAR, READINGS, _point

R_VALUES = (0.0, 0.1, 0.2, 0.4, 0.7, 1.0)
QUANTITIES = ("sigma_max", "E_s", "E_r", "n_cut", "eps_max")


def points(scale):
    return [_point(scale, r, reading, samples=1 if r in (0.0, 1.0) else None)
            for reading in READINGS for r in R_VALUES]


def verdicts(values: dict) -> dict:
    """``values[reading][r][q]``: per-sample quantities. Per reading: sigma_max and E_s at each
    r > 0 against r = 0 ("raises" / "lowers" / "no change within 2 SE"), and the r of the
    largest <sigma_max>."""
    out = {}
    for reading, by_r in values.items():
        rs = sorted(by_r)
        out[reading] = dict(
            against_r0={r: {q: judge(difference(by_r[r][q], by_r[rs[0]][q])) for q in ("sigma_max", "E_s")}
                        for r in rs[1:]},
            r_of_largest_sigma_max=max(rs, key=lambda r: float(np.mean(by_r[r]["sigma_max"]))))
    return out


def run(scale, out, figdir=None, progress=True, **_):
    pts = points(scale)
    files = run_sweep(pts, out, progress)
    values, rows, wall = collect(pts, files, lambda p, rf: {q: np.asarray(rf[q], float) for q in QUANTITIES},
                                 lambda p: (p.energy_reading, p.r), lambda p: dict(reading=p.energy_reading, r=p.r))
    summary = dict(e_star=E_STAR, k=10.0, rows=rows, verdicts=verdicts(values), wall_seconds=wall,
                   scale=[scale.cols, scale.rows, scale.samples, scale.vs])
    write_summary(out, scale, "energy_r", summary)
    panels = (("sigma_max", r"$\langle\sigma_{max}\rangle$"), ("E_s", r"$\langle E_s\rangle$"),
              ("n_cut", r"$\langle N_{cut}\rangle$"))
    curves = [(f'"{reading}" reading', "o-", f"C{i}", R_VALUES, [values[reading][r] for r in R_VALUES])
              for i, reading in enumerate(READINGS)]
    path = curves_figure("energy_r", scale, figdir, panels, curves, "fraction of soft springs r",
                         f"energy criterion against r: {scale.cols} x {scale.rows}, {scale.samples} samples",
                         ylabel_suffix=f" (e* = {E_STAR:g}, k = 10)")
    return {"energy_r": path}, summary
