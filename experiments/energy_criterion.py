"""The energy criterion (e* = 5), k = 10, r = 0 and r = 0.1, under both readings of the paper's
threshold (paper: E_s 696 and 941, E_r 390 and 420):

* "half" (MODEL.md, the default): a spring breaks when k (l - l0)^2 / 2 > e*; E_r sums
  k (l - l0)^2 / 2 of the cut springs;
* "full": a spring breaks when k (l - l0)^2 > e*; E_r sums k (l - l0)^2 (the criterion's units).

Both readings use the same disorder samples (the seed depends on the sweep, r, k and criterion,
not on the reading). Under "half" a hard spring breaks at tension sqrt(2 k e*) = 10 (twice its
length), under "full" at sqrt(k e*) = 7.1: the runs go to large strains (max_strain 6).

The checks at r = 0 under "full" (where E_s is below the paper's): dt halved, v_s halved and
doubled, clamped walls, and the spring constants jittered by 1e-9 (four samples) so that every
exact tie in the straight crack of the uniform lattice is broken at random instead of by the
lowest spring index. The end of the E_s integral is checked on the main runs' curves.
"""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure
from .sigma_r import energy_budget

PAPER = {0.0: dict(E_s=696, E_r=390), 0.1: dict(E_s=941, E_r=420)}
READINGS = ("half", "full")
E_STAR = 5.0


def _point(scale, r, reading, **kw):
    return Point("energy", r, 10.0, scale, criterion="energy", threshold=E_STAR, energy_reading=reading,
                 max_strain=6.0, **{"samples": 1 if r == 0.0 else None, **kw})


def points(scale):
    return [_point(scale, r, reading) for reading in READINGS for r in (0.0, 0.1)]


CHECK_SAMPLES_R01 = 10  # the r = 0.1 check: the first samples of the main point (same disorder)


def check_points(scale):
    """The variations under the "full" reading, mostly at r = 0: (label, point). The last one
    asks whether the wall speed that would lift r = 0 to the paper's E_s keeps r = 0.1 there."""
    vs = scale.vs
    return [("dt / 2", _point(scale, 0.0, "full", dt=5e-3)),
            ("v_s / 2", _point(scale, 0.0, "full", vs=vs / 2)),
            ("v_s x 2", _point(scale, 0.0, "full", vs=vs * 2)),
            ("v_s x 4", _point(scale, 0.0, "full", vs=vs * 4)),
            ("clamped walls", _point(scale, 0.0, "full", walls="clamped")),
            ("k jittered 1e-9 (ties broken at random)", _point(scale, 0.0, "full", k_jitter=1e-9, samples=4)),
            ("r = 0.1, v_s x 4", _point(scale, 0.1, "full", vs=vs * 4,
                                        samples=min(CHECK_SAMPLES_R01, scale.samples)))]


def energy_checks(rf):
    """Per sample, the checks behind the E_s comparison with the paper: E_s recomputed as
    H0 W0 times the trapezoid integral of the recorded S-S curve (an independent route to the
    same number); the same integral up to the last cut before the end (the run ends at the cut
    that disconnects the walls); the work injected before sigma_max and after the first cut; the
    strain over which one would have to go on pulling the two disconnected halves (the drag
    stress N_half eta v_s / H0 of MODEL.md) to reach the paper's E_s; and the energy
    budget (elastic energy left, viscous dissipation, drag estimate; experiments.sigma_r), with
    E_r converted to elastic energy (k (l - l0)^2 / 2) under the "full" reading."""
    lat = rf.lattice
    hw = lat.H0 * lat.W0
    half_units = 0.5 if rf.attrs.get("energy_reading", "half") == "full" else 1.0
    paper = PAPER.get(float(rf.attrs["r"]), {}).get("E_s", np.nan)
    curve, before_peak, after_first_cut, to_last_cut, strain_to_paper = [], [], [], [], []
    drag_stress = 0.5 * lat.n_particles * np.asarray(rf["vs"]) / lat.H0  # eta = 1
    for i in range(rf.n_samples):
        e, s = rf.curve(i)
        curve.append(hw * np.trapezoid(s, e))
        peak = np.searchsorted(e, rf["eps_max"][i]) + 1
        before_peak.append(hw * np.trapezoid(s[:peak], e[:peak]))
        eb = rf["break_eps"][i]
        eb = eb[np.isfinite(eb) & (eb > 0)]
        j = np.searchsorted(e, eb.min())
        after_first_cut.append(hw * np.trapezoid(s[j:], e[j:]))
        last = np.searchsorted(e, eb.max(), side="right")
        to_last_cut.append(hw * np.trapezoid(s[:last], e[:last]))
        strain_to_paper.append((paper - rf["E_s"][i]) / (hw * drag_stress[i]))
    u_end, diss, drag = energy_budget(rf, released_scale=half_units)
    return dict(E_s_from_curve=np.array(curve), E_s_to_last_cut=np.array(to_last_cut),
                work_before_peak=np.array(before_peak), work_after_first_cut=np.array(after_first_cut),
                drag_stress=drag_stress, drag_strain_to_paper=np.array(strain_to_paper),
                E_r_elastic=rf["E_r"] * half_units, U_end=u_end, dissipated=diss, drag=drag)


def _row(p, rf, uniform_sigma_max):
    chk = energy_checks(rf)
    return dict(reading=p.energy_reading, r=p.r, sigma_max=mean_se(rf["sigma_max"]), E_s=mean_se(rf["E_s"]),
                E_r=mean_se(rf["E_r"]), n_cut=mean_se(rf["n_cut"]), E_r_per_cut=mean_se(rf["E_r"] / rf["n_cut"]),
                paper=PAPER[p.r], seed=p.seed, samples=rf.n_samples, vs=p.wall_speed, dt=p.dt, walls=p.walls,
                k_jitter=p.k_jitter, sigma_max_samples=[float(x) for x in rf["sigma_max"]],
                frac_sigma_max_above_uniform=float(np.mean(rf["sigma_max"] > uniform_sigma_max)),
                **{k: mean_se(v) for k, v in chk.items()},
                E_s_curve_rel_diff_max=float(np.max(np.abs(chk["E_s_from_curve"] / rf["E_s"] - 1))),
                E_s_samples=[float(x) for x in rf["E_s"]], n_cut_samples=[int(x) for x in rf["n_cut"]])


def run(scale, out, figdir=None, progress=True):
    pts = points(scale)
    checks = check_points(scale)
    results = run_sweep(pts + [p for _, p in checks], out, progress)
    main, extra = results[:len(pts)], results[len(pts):]
    rows = []
    for reading in READINGS:
        sel = [(p, rf) for p, rf in zip(pts, main) if p.energy_reading == reading]
        uniform = float(next(rf for p, rf in sel if p.r == 0.0)["sigma_max"].max())
        rows += [_row(p, rf, uniform) for p, rf in sel]
    bases = {p.r: rf for p, rf in zip(pts, main) if p.energy_reading == "full"}
    check_rows = []
    for (label, p), rf in zip(checks, extra):
        base = bases[p.r]
        row = dict(check=label, **_row(p, rf, float(bases[0.0]["sigma_max"].max())))
        # against the same samples of the main point (the uniform lattice: its one sample)
        ref = [min(i, base.n_samples - 1) for i in range(rf.n_samples)]
        row["E_s_base"] = mean_se(base["E_s"][ref]) if p.r else mean_se(base["E_s"][:1])
        row["E_s_change"] = float(np.mean(rf["E_s"]) / np.mean(base["E_s"][ref]) - 1)
        row["same_break_order"] = int(sum(np.array_equal(rf["break_spring"][i][:int(rf["n_cut"][i])],
                                                         base["break_spring"][j][:int(base["n_cut"][j])])
                                          for i, j in enumerate(ref)))
        check_rows.append(row)
    (data_dir(out, scale) / "summary_energy.json").write_text(json.dumps(rows, indent=1))
    (data_dir(out, scale) / "summary_energy_checks.json").write_text(json.dumps(check_rows, indent=1))
    plt = mpl()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4), gridspec_kw=dict(width_ratios=[2, 2, 1]))
    for a1, reading in zip(axes[:2], READINGS):
        for (p, rf) in [(p, rf) for p, rf in zip(pts, main) if p.energy_reading == reading]:
            c = "C0" if p.r == 0.0 else "C3"
            for i in range(rf.n_samples):
                e, s = rf.curve(i)
                a1.plot(e, s, color=c, lw=0.6, alpha=0.7, label=f"r = {p.r:g}" if i == 0 else None)
        rule = "k (l - l0)^2 / 2 > e*" if reading == "half" else "k (l - l0)^2 > e*"
        a1.set_title(f'"{reading}" reading: {rule}', fontsize=9)
        a1.set_xlabel(r"strain $\varepsilon$")
        a1.set_ylabel(r"stress $\sigma$")
        a1.set_xlim(0, None)
        a1.set_ylim(0, None)
        a1.legend(fontsize=8)
    a2 = axes[2]
    for x, (p, rf) in enumerate(zip(pts, main)):
        a2.plot(np.full(rf.n_samples, x) + np.linspace(-0.15, 0.15, rf.n_samples), rf["E_s"], ".", color="0.4")
        a2.plot(x, rf["E_s"].mean(), "o", color="C3", ms=8)
        a2.plot([x - 0.3, x + 0.3], [PAPER[p.r]["E_s"]] * 2, "k--", lw=1, label="paper" if x == 0 else None)
    a2.set_xticks(range(len(pts)), [f"{p.energy_reading}\nr = {p.r:g}" for p in pts], fontsize=8)
    a2.set_ylabel(r"$E_s$ of each sample (circle: mean)")
    a2.legend(fontsize=8)
    fig.suptitle(f"energy criterion e* = {E_STAR:g}, k = 10", fontsize=10)
    fig.tight_layout()
    path = figure_path("energy_criterion", scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"energy": path}, rows
