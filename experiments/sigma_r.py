"""The k = 10 sweep over r (paper: figures of S-S curves, <sigma_max>, E_s and E_r, N_cut, E_s/E_r).

r = 0, 0.1, ..., 1 at k = 10 (30 samples; r = 0 and r = 1 have no disorder, so one sample),
and the uniform lattices r = 0 with k = 1.1, 2.5, 7.8 (whose Young's modulus is that of k = 10
at r = 0.9, 0.5, 0.1). Every run also saves snapshots at sigma = 0.38 and eps = 0.035 for the
force-distribution figures (experiments/forces.py).
"""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure

R_VALUES = [round(0.1 * i, 1) for i in range(11)]
UNIFORM = [(1.1, 0.9), (2.5, 0.5), (7.8, 0.1)]  # (k at r = 0, the r of k = 10 it stands for)


def points(scale):
    rs = R_VALUES if scale.name == "full" else [0.0, 0.1, 0.5, 1.0]
    snaps = dict(snapshot_stresses=(0.38,), snapshot_strains=(0.035,))
    pts = [Point("sigma_r", r, 10.0, scale, samples=1 if r in (0.0, 1.0) else None, **snaps) for r in rs]
    pts += [Point("sigma_r", 0.0, ku, scale, samples=1) for ku, _ in UNIFORM]
    return pts


def energy_budget(rf, released_scale=1.0):
    """Per sample: U_end (elastic energy left at the end), the viscous dissipation
    E_s - E_r - U_end, and the drag estimate N v_s^2 t_end / 3 (the work of dragging the lattice
    at a linear velocity profile, eta = 1): the rest is dissipated as the lattice relaxes after
    the cuts. ``released_scale`` converts E_r to elastic energy (1/2 for the energy criterion's
    "full" reading, whose E_r sums k (l - l0)^2)."""
    ij = rf["spring_ij"]
    d = rf["xy_end"][:, ij[:, 1]] - rf["xy_end"][:, ij[:, 0]]
    u_end = (0.5 * rf["k_springs"] * (np.linalg.norm(d, axis=-1) - 1.0) ** 2 * rf["alive"]).sum(1)
    diss = rf["E_s"] - released_scale * rf["E_r"] - u_end
    drag = rf.lattice.n_particles * np.asarray(rf["vs"]) ** 2 * rf["t_end"] / 3.0
    return u_end, diss, drag


def summarise(results, pts):
    """Mean and standard error of every observable per point, and the paper's first claim:
    the fraction of disordered samples whose sigma_max exceeds both uniform lattices'."""
    by = {(p.r, p.k): rf for p, rf in zip(pts, results)}
    uniform_best = max(by[(0.0, 10.0)]["sigma_max"].max(), by[(1.0, 10.0)]["sigma_max"].max())
    rows = []
    for p, rf in zip(pts, results):
        u_end, diss, drag = energy_budget(rf)
        rows.append(dict(r=p.r, k=p.k, samples=rf.n_samples, U_end=mean_se(u_end),
                         dissipated_frac=mean_se(diss / rf["E_s"]), drag_frac=mean_se(drag / rf["E_s"]),
                         sigma_max=mean_se(rf["sigma_max"]), eps_max=mean_se(rf["eps_max"]),
                         E_s=mean_se(rf["E_s"]), E_r=mean_se(rf["E_r"]), n_cut=mean_se(rf["n_cut"]),
                         ratio=mean_se(rf["E_s"] / rf["E_r"]), steps=float(np.mean(rf["n_steps"])),
                         frac_above_uniform=float(np.mean(rf["sigma_max"] > uniform_best)),
                         status=sorted(set(map(int, rf["status"])))))
    return rows


def figures(results, pts, scale, figdir=None):
    plt = mpl()
    disordered = [(p, rf) for p, rf in zip(pts, results) if p.k == 10.0]
    uniform = [(p, rf) for p, rf in zip(pts, results) if p.k != 10.0]
    rs = np.array([p.r for p, _ in disordered])
    stat = lambda name: np.array([mean_se(rf[name]) for _, rf in disordered])  # noqa: E731
    out = {}

    # S-S curves for several r
    fig, ax = plt.subplots(figsize=(6, 4))
    for (p, rf), c in zip(disordered, plt.cm.viridis(np.linspace(0, 1, len(disordered)))):
        if p.r in (0.0, 0.1, 0.3, 0.5, 0.7, 1.0) or scale.name != "full":
            e, s = rf.curve(0)
            ax.plot(e, s, color=c, lw=1, label=f"r = {p.r:g}")
    ax.set_xlabel(r"strain $\varepsilon$")
    ax.set_ylabel(r"stress $\sigma$")
    ax.set_xlim(0, None)
    ax.set_ylim(0, None)
    ax.legend(fontsize=8)
    ax.set_title(f"S-S curves, k = 10 (sample 0 of each r), v_s = {scale.vs:g}", fontsize=9)
    fig.tight_layout()
    out["curves"] = figure_path("ss_curves", scale, figdir)
    save_figure(fig, out["curves"], dpi=120)

    # <sigma_max> against r, with the uniform lattices of equal Young's modulus
    sm = stat("sigma_max")
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.errorbar(rs, sm[:, 0], sm[:, 1], fmt="o-", capsize=3, label="k = 10 (mean, std. err.)")
    for p, rf in uniform:
        r_equiv = dict(UNIFORM)[p.k]
        ax.plot(r_equiv, rf["sigma_max"].mean(), "s", color="C3", ms=8,
                label="uniform r = 0, k = 1.1, 2.5, 7.8 at the r of equal Y" if p.k == UNIFORM[0][0] else None)
        ax.annotate(f"k={p.k:g}", (r_equiv, rf["sigma_max"].mean()), textcoords="offset points", xytext=(5, -12), fontsize=8)
    ax.set_xlabel("fraction of soft springs r")
    ax.set_ylabel(r"$\langle\sigma_{max}\rangle$")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out["sigma_max"] = figure_path("sigma_max_vs_r", scale, figdir)
    save_figure(fig, out["sigma_max"], dpi=120)

    # E_s and E_r; N_cut; E_s / E_r
    for name, series, ylabel, fname in (
        ("energies", [("E_s", "injected $E_s$"), ("E_r", "released $E_r$")], "energy", "energies_vs_r"),
        ("n_cut", [("n_cut", "$N_{cut}$")], "springs cut", "ncut_vs_r"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        for key, label in series:
            v = stat(key)
            ax.errorbar(rs, v[:, 0], v[:, 1], fmt="o-", capsize=3, label=label)
        ax.set_xlabel("fraction of soft springs r")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
        fig.tight_layout()
        out[name] = figure_path(fname, scale, figdir)
        save_figure(fig, out[name], dpi=120)
    ratio = np.array([mean_se(rf["E_s"] / rf["E_r"]) for _, rf in disordered])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.errorbar(rs, ratio[:, 0], ratio[:, 1], fmt="o-", capsize=3)
    ax.set_xlabel("fraction of soft springs r")
    ax.set_ylabel("$E_s / E_r$")
    ax.set_ylim(0, None)
    fig.tight_layout()
    out["ratio"] = figure_path("es_over_er_vs_r", scale, figdir)
    save_figure(fig, out["ratio"], dpi=120)
    return out


def run(scale, out, figdir=None, progress=True):
    pts = points(scale)
    results = run_sweep(pts, out, progress)
    summary = summarise(results, pts)
    (data_dir(out, scale) / "summary_sigma_r.json").write_text(json.dumps(summary, indent=1))
    return figures(results, pts, scale, figdir), summary
