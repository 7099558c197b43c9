"""Spring forces around the crack at sigma = 0.38 (paper: sigma'_x against the distance from the
crack tip, uniform r = 0 and one r = 0.1 sample; and the distribution of forces on the springs
initially at +-30 degrees, with their angle changes in the inset).

Uses the snapshots the k = 10 sweep saves (experiments/sigma_r.py): the first step at which the
mean stress reaches 0.38. Crack tip: the midpoint of the cut spring lowest in y (initial crack
included), at the snapshot's positions. sigma'_x = tension |d_x| / |d|.
"""

from __future__ import annotations

import json

import numpy as np

from ._common import data_dir, figure_path, mpl, run_point, save_figure
from .sigma_r import points as sweep_points


def stress_snapshot(rf, sample=0):
    """Index of the snapshot taken at a stress target (the strain one if it was not reached)."""
    kinds = [k.decode() if isinstance(k, bytes) else str(k) for k in rf["snap_kind"]]
    taken = rf["snap_taken"][sample]
    for want in ("stress", "strain"):
        for i, kd in enumerate(kinds):
            if kd == want and taken[i]:
                return i
    raise ValueError("no snapshot was taken")


def spring_fields(rf, sample=0, snap=None):
    lat = rf.lattice
    snap = stress_snapshot(rf, sample) if snap is None else snap
    xy, alive, t = rf["snap_xy"][sample, snap], rf["snap_alive"][sample, snap], rf["snap_tension"][sample, snap]
    ij = lat.spring_ij
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    mid = 0.5 * (xy[ij[:, 0]] + xy[ij[:, 1]])
    cut = np.flatnonzero(~alive)
    tip = mid[cut[np.argmin(mid[cut, 1])]]
    dist = np.linalg.norm(mid - tip, axis=1)
    length = np.linalg.norm(d, axis=1)
    fx = t * np.abs(d[:, 0]) / length
    angle = np.degrees(np.arctan2(np.abs(d[:, 1]), np.abs(d[:, 0])))  # to the horizontal, 0..90
    return dict(alive=alive, tension=t, fx=fx, dist=dist, angle=angle, diag=lat.is_diagonal,
                eps=float(rf["snap_eps"][sample, snap]), sigma=float(rf["snap_sigma"][sample, snap]))


def run(scale, out, figdir=None, progress=True):
    pts = {(p.r, p.k): p for p in sweep_points(scale)}
    fields = {}
    for r in (0.0, 0.1):
        rf = run_point(pts[(r, 10.0)], out, progress)
        fields[r] = spring_fields(rf)
    plt = mpl()
    figs = {}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    summary = {}
    for ax, r in zip(axes, (0.0, 0.1)):
        f = fields[r]
        a = f["alive"]
        ax.plot(f["dist"][a], f["fx"][a], ".", ms=2, alpha=0.6)
        ax.axhline(0.3, color="0.5", lw=0.5)
        ax.set_xlabel("distance from the crack tip d")
        ax.set_title(f"r = {r:g}: eps = {f['eps']:.4f}, sigma = {f['sigma']:.3f}", fontsize=9)
        far = a & (f["dist"] > 10)
        summary[f"r{r:g}"] = {"eps": f["eps"], "sigma": f["sigma"], "far_springs": int(far.sum()),
                              "far_fx_above_0.3": int((far & (f["fx"] > 0.3)).sum()),
                              "far_frac_above_0.3": float((far & (f["fx"] > 0.3)).sum() / max(far.sum(), 1))}
    axes[0].set_ylabel(r"$\sigma'_x$ of each spring")
    fig.tight_layout()
    figs["force_distance"] = figure_path("force_vs_distance", scale, figdir)
    save_figure(fig, figs["force_distance"], dpi=120)

    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.linspace(-0.5, 1.0, 61)
    for r, c in ((0.0, "C0"), (0.1, "C3")):
        f = fields[r]
        m = f["alive"] & f["diag"]
        ax.hist(f["tension"][m], bins=bins, histtype="step", color=c, density=True, label=f"r = {r:g}")
        summary[f"r{r:g}"].update({"diag_tension_mean": float(f["tension"][m].mean()),
                                   "diag_frac_above_0.3": float((f["tension"][m] > 0.3).mean()),
                                   "angle_change_mean": float((f["angle"][m] - 30).mean()),
                                   "angle_change_std": float((f["angle"][m] - 30).std())})
    ax.set_xlabel(r"force $\sigma'$ on springs initially at $\pm 30^\circ$")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    ins = ax.inset_axes([0.6, 0.45, 0.36, 0.4])
    for r, c in ((0.0, "C0"), (0.1, "C3")):
        f = fields[r]
        m = f["alive"] & f["diag"]
        ins.hist(f["angle"][m] - 30, bins=40, histtype="step", color=c, density=True)
    ins.set_xlabel("angle change (deg)", fontsize=7)
    ins.tick_params(labelsize=6)
    fig.tight_layout()
    figs["force_distribution"] = figure_path("force_distribution", scale, figdir)
    save_figure(fig, figs["force_distribution"], dpi=120)
    (data_dir(out, scale) / "summary_forces.json").write_text(json.dumps(summary, indent=1))
    return figs, summary
