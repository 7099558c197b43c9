"""The energy criterion (springs break at elastic energy e* = 5), k = 10, r = 0 and r = 0.1:
S-S curves, sigma_max of each sample, mean E_s and E_r (paper: 696 and 941, 390 and 420).

With e* = 5 a hard spring breaks at tension sqrt(2 k e*) = 10, i.e. at twice its length, and a
soft one at 3.2 times: the runs go to large strains (max_strain 6).
"""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure
from .sigma_r import energy_budget

PAPER = {0.0: dict(E_s=696, E_r=390), 0.1: dict(E_s=941, E_r=420)}


def points(scale):
    return [Point("energy", r, 10.0, scale, criterion="energy", threshold=5.0, max_strain=6.0,
                  samples=1 if r == 0.0 else None) for r in (0.0, 0.1)]


def energy_checks(rf):
    """Per sample, the checks behind the E_s comparison with the paper: E_s recomputed as
    H0 W0 times the trapezoid integral of the recorded S-S curve (an independent route to the
    same number); the work injected before sigma_max and after the first cut; and the energy
    budget (elastic energy left, viscous dissipation, drag estimate; experiments.sigma_r)."""
    lat = rf.lattice
    hw = lat.H0 * lat.W0
    curve, before_peak, after_first_cut = [], [], []
    for i in range(rf.n_samples):
        e, s = rf.curve(i)
        curve.append(hw * np.trapezoid(s, e))
        peak = np.searchsorted(e, rf["eps_max"][i]) + 1
        before_peak.append(hw * np.trapezoid(s[:peak], e[:peak]))
        eb = rf["break_eps"][i]
        j = np.searchsorted(e, eb[np.isfinite(eb) & (eb > 0)].min())
        after_first_cut.append(hw * np.trapezoid(s[j:], e[j:]))
    u_end, diss, drag = energy_budget(rf)
    return dict(E_s_from_curve=np.array(curve), work_before_peak=np.array(before_peak),
                work_after_first_cut=np.array(after_first_cut), U_end=u_end, dissipated=diss, drag=drag)


def run(scale, out, figdir=None, progress=True):
    pts = points(scale)
    results = run_sweep(pts, out, progress)
    uniform_sigma_max = float(results[0]["sigma_max"].max())
    rows = []
    for p, rf in zip(pts, results):
        chk = energy_checks(rf)
        rows.append(dict(r=p.r, sigma_max=mean_se(rf["sigma_max"]), E_s=mean_se(rf["E_s"]), E_r=mean_se(rf["E_r"]),
                         n_cut=mean_se(rf["n_cut"]), paper=PAPER[p.r], samples=rf.n_samples,
                         sigma_max_samples=[float(x) for x in rf["sigma_max"]],
                         frac_sigma_max_above_uniform=float(np.mean(rf["sigma_max"] > uniform_sigma_max)),
                         **{k: mean_se(v) for k, v in chk.items()},
                         E_s_curve_rel_diff_max=float(np.max(np.abs(chk["E_s_from_curve"] / rf["E_s"] - 1)))))
    (data_dir(out, scale) / "summary_energy.json").write_text(json.dumps(rows, indent=1))
    plt = mpl()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw=dict(width_ratios=[2, 1]))
    for (p, rf), c in zip(zip(pts, results), ("C0", "C3")):
        for i in range(rf.n_samples):
            e, s = rf.curve(i)
            a1.plot(e, s, color=c, lw=0.6, alpha=0.7, label=f"r = {p.r:g}" if i == 0 else None)
    a1.set_xlabel(r"strain $\varepsilon$")
    a1.set_ylabel(r"stress $\sigma$")
    a1.set_xlim(0, None)
    a1.set_ylim(0, None)
    a1.legend(fontsize=8)
    for x, (p, rf) in enumerate(zip(pts, results)):
        a2.plot(np.full(rf.n_samples, x) + np.linspace(-0.15, 0.15, rf.n_samples), rf["sigma_max"], ".", color="0.4")
        a2.plot(x, rf["sigma_max"].mean(), "o", color="C3", ms=8)
    a2.set_xticks([0, 1], ["r = 0", "r = 0.1"])
    a2.set_ylabel(r"$\sigma_{max}$ of each sample (circle: mean)")
    fig.suptitle("energy criterion e* = 5, k = 10", fontsize=10)
    fig.tight_layout()
    path = figure_path("energy_criterion", scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"energy": path}, rows
