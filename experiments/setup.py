"""The set-up (paper's first three figures): the lattice with its walls and the initial crack,
and an r = 0.1 sample, at sigma = 0.38 before the peak (springs coloured by force) and after
fracture (cut springs drawn)."""

from __future__ import annotations

import numpy as np

from ._common import figure_path, mpl, run_point, save_figure
from .sigma_r import points as sweep_points


def run(scale, out, figdir=None, progress=True):
    import jaxfrac as jf
    from jaxfrac import plot
    from matplotlib.collections import LineCollection

    plt = mpl()
    lat = jf.Lattice(scale.cols, scale.rows)
    from .forces import stress_snapshot

    fig, (a1, a3, a2) = plt.subplots(1, 3, figsize=(17, 5), gridspec_kw=dict(width_ratios=[1, 1.15, 1.15]))
    ij = lat.spring_ij
    segs = np.stack([lat.xy[ij[:, 0]], lat.xy[ij[:, 1]]], axis=1)
    alive = lat.initial_alive
    a1.add_collection(LineCollection(segs[alive], colors="0.6", linewidths=0.5))
    a1.add_collection(LineCollection(segs[lat.crack_springs], colors="C3", linewidths=2.0, linestyles=":"))
    for side, c in ((-1, "C0"), (1, "C0")):
        w = lat.xy[lat.wall == side]
        a1.plot(w[:, 0], w[:, 1], "s", color=c, ms=2)
        a1.annotate("", xy=(w[0, 0] + 3 * side, w[:, 1].mean()), xytext=(w[0, 0], w[:, 1].mean()),
                    arrowprops=dict(arrowstyle="->", color=c, lw=2))
    a1.set_title(f"{lat.cols} x {lat.rows}: walls (blue, rigid, pulled at v_s), initial crack of "
                 f"{lat.n_crack} springs (red)", fontsize=9)
    a1.set_aspect("equal")
    a1.autoscale_view()
    a1.set_xticks([])
    a1.set_yticks([])
    pts = {(p.r, p.k): p for p in sweep_points(scale)}
    rf = run_point(pts[(0.1, 10.0)], out, progress)
    k = rf["k_springs"][0]
    snap = stress_snapshot(rf, 0)
    plot.plot_lattice(a3, rf.lattice, rf["snap_xy"][0, snap], rf["snap_alive"][0, snap], k)
    a3.set_title(f"the same sample at sigma = {float(rf['snap_sigma'][0, snap]):.2f}, "
                 f"eps = {float(rf['snap_eps'][0, snap]):.4f}", fontsize=9)
    plot.plot_lattice(a2, rf.lattice, rf["xy_end"][0], rf["alive"][0], k)
    a2.set_title(f"r = 0.1, k = 10, sample 0 after fracture: {int(rf['n_cut'][0])} springs cut (black)", fontsize=9)
    fig.tight_layout()
    path = figure_path("setup", scale, figdir)
    save_figure(fig, path, dpi=80)
    return {"setup": path}, {}
