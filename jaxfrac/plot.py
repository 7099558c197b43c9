"""Figures: stress-strain curves and lattice pictures (cut springs, springs coloured by force).

All functions draw on matplotlib Axes and work from NumPy arrays, so they serve results in
memory and results read back from HDF5 alike. Nothing here runs a simulation.
"""

from __future__ import annotations

import numpy as np


def _mpl():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def spring_forces(lattice, xy, k, alive):
    """Tension k(|d| - l0) of every spring at positions xy (0 for cut springs), NumPy; l0 = 1
    on the lattice, a network's own rest lengths."""
    ij = np.asarray(lattice.spring_ij)
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    l0 = np.asarray(getattr(lattice, "rest_length", 1.0), float)
    return np.where(alive, k * (np.linalg.norm(d, axis=1) - l0), 0.0)


def plot_curves(ax, curves, highlight: int | None = None, label: str | None = None, **kw):
    """Stress-strain curves [(eps, sigma), ...]; ``highlight`` one of them."""
    for i, (eps, sig) in enumerate(curves):
        style = dict(color="0.6", lw=0.6, alpha=0.7)
        if i == highlight:
            style = dict(color="C3", lw=1.4, zorder=3)
        style.update(kw)
        ax.plot(eps, sig, label=label if i == (highlight or 0) else None, **style)
    ax.set_xlabel(r"strain $\varepsilon$")
    ax.set_ylabel(r"stress $\sigma$")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)


def plot_lattice(ax, lattice, xy, alive, k=None, *, color_by_force: bool = True,
                 cut_springs=None, crack=None, threshold: float = 1.0, cmap: str = "coolwarm"):
    """Draw the lattice at positions xy: alive springs (coloured by tension if k is given),
    cut springs (at their initial place) in black, the initial crack in grey."""
    from matplotlib.collections import LineCollection

    ij = lattice.spring_ij
    segs = np.stack([xy[ij[:, 0]], xy[ij[:, 1]]], axis=1)
    alive = np.asarray(alive, bool)
    if color_by_force and k is not None:
        f = spring_forces(lattice, xy, np.asarray(k), alive)
        lc = LineCollection(segs[alive], array=f[alive], cmap=cmap, linewidths=0.6)
        lc.set_clim(-threshold, threshold)
        ax.add_collection(lc)
        cb = ax.figure.colorbar(lc, ax=ax, shrink=0.7, pad=0.01)
        cb.set_label("spring tension")
    else:
        ax.add_collection(LineCollection(segs[alive], colors="0.55", linewidths=0.5))
    ref = np.stack([lattice.xy[ij[:, 0]], lattice.xy[ij[:, 1]]], axis=1)
    if crack is None:
        crack = lattice.crack_springs
    if cut_springs is None:
        cut_springs = np.setdiff1d(np.flatnonzero(~alive), crack)
    ref_shift = xy.mean(0) - lattice.xy.mean(0)
    if len(crack):
        ax.add_collection(LineCollection(ref[crack] + ref_shift, colors="0.3", linewidths=2.0))
    if len(cut_springs):
        ax.add_collection(LineCollection(ref[np.asarray(cut_springs)] + ref_shift, colors="k", linewidths=2.0))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])


def figure_results(rf, sample: int = 0, path=None, snapshot: int | None = None):
    """Two panels from a results file (:class:`jaxfrac.io.ResultsFile`): every stress-strain
    curve with ``sample`` highlighted, and that sample's lattice at the end (or at a snapshot)
    with cut springs marked and springs coloured by tension."""
    plt = _mpl()
    lat = rf.lattice
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw=dict(width_ratios=[1, 1.15]))
    curves = [rf.curve(i) for i in range(rf.n_samples)]
    plot_curves(a1, curves, highlight=sample)
    a = rf.attrs
    a1.set_title(f"{rf.n_samples} samples, r = {a.get('r', '?')}, k = {a.get('k', '?')}, "
                 f"v_s = {float(rf['vs'][0]):g}", fontsize=10)
    k = rf["k_springs"][sample]
    if snapshot is not None and "snap_xy" in rf and rf["snap_taken"][sample, snapshot]:
        xy, alive = rf["snap_xy"][sample, snapshot], rf["snap_alive"][sample, snapshot]
        when = f"eps = {rf['snap_eps'][sample, snapshot]:.4f}, sigma = {rf['snap_sigma'][sample, snapshot]:.3f}"
    else:
        xy, alive = rf["xy_end"][sample], rf["alive"][sample]
        when = f"end (eps = {rf['eps_end'][sample]:.3f})"
    thr = float(rf["threshold"][sample])
    plot_lattice(a2, lat, xy, alive, k, threshold=thr if a.get("criterion", "force") == "force" else 1.0)
    a2.set_title(f"sample {sample}: {int(rf['n_cut'][sample])} springs cut, {when}", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig


def plot_network(ax, net, *, title: str | None = None):
    """Draw a network (:class:`jaxfrac.physics.network.Network`) at its reference positions:
    springs in grey, the initial crack in black, left-wall particles blue, right-wall red."""
    from matplotlib.collections import LineCollection

    xy, ij = np.asarray(net.xy), np.asarray(net.springs)
    crack, wall = np.asarray(net.crack, bool), np.asarray(net.wall)
    segs = np.stack([xy[ij[:, 0]], xy[ij[:, 1]]], axis=1)
    ax.add_collection(LineCollection(segs[~crack], colors="0.55", linewidths=0.5))
    if crack.any():
        ax.add_collection(LineCollection(segs[crack], colors="k", linewidths=2.0))
    for side, color in ((-1, "C0"), (1, "C3")):
        m = wall == side
        ax.plot(xy[m, 0], xy[m, 1], "o", ms=2.5, color=color, ls="none")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=10)


def figure_network(net, path=None, title: str | None = None):
    """One panel: :func:`plot_network` with the network's counts in the title; saved to
    ``path`` (PNG) if given."""
    plt = _mpl()
    xy = np.asarray(net.xy)
    w, h = np.ptp(xy[:, 0]), np.ptp(xy[:, 1])
    fig, ax = plt.subplots(figsize=(6.5, 6.5 * max(h, 1) / max(w, 1) + 0.4))
    counts = (f"{net.n_particles} particles, {net.n_springs} springs, crack of {int(np.sum(net.crack))}, "
              f"H0 = {float(net.H0):.4g}, W0 = {float(net.W0):.4g}")
    plot_network(ax, net, title=f"{title}: {counts}" if title else counts)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig
