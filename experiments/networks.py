"""The paper's open questions on geometry (its last section; issue 24 item 6), first answers:
orientation and isotropy, on spring networks run by the pure-JAX engine.

* **Orientation**: <sigma_max>, <E_s>, <N_cut> against r at k = 10 on the paper's lattice
  (``triangular``, angle 0) and on the same lattice turned by 90 degrees (``triangular90``: rows
  of horizontal springs, every spring with a component along the load). Does disorder still
  raise sigma_max and E_s there?
* **Isotropy**: random (Delaunay) networks in a square box, each sample its own network (seeded
  by the sample), loaded along x and, turned by 90 degrees (:func:`rotated`), along y: a
  network that is isotropic on the scale of the box gives the same <sigma_max> both ways
  (verdict: within 2 standard errors of the difference).

Every (network, r) point is one HDF5 file (``jaxfrac.io.write_results``: it carries the
network, so ``jaxfrac plot`` draws its crack pattern) under DIR/<scale>/networks/; a rerun
skips the points written. The summary (means, standard errors, verdicts) is
DIR/<scale>/summary_networks.json; the figure docs/figures/networks.png (quick:
docs/figures/quick/). Cost: the C engine runs the paper's lattice only, so every point here runs
on the pure-JAX engine (about 5-10x the C engine's time per sample at equal size, NOTES); the
random networks of a point are padded to one shape (``common_padding``) and share one compiled
program. The full scale (51 x 50, 30 samples, r in {0, 0.1, 0.2, 0.4}) is hours on 2 cores;
``--quick`` (13 x 12, 4 samples, v_s = 1e-2, r in {0, 0.1, 0.4}) a few minutes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ._common import METHODS, Scale, data_dir, figure_path, mean_se, mpl, save_figure

R_FULL = [0.0, 0.1, 0.2, 0.4]
R_QUICK = [0.0, 0.1, 0.4]
K = 10.0
SEED = 24  # the disorder's seed (issue 24); sample i uses fold_in(PRNGKey(SEED + point), i)


def rotated(net):
    """The network turned by 90 degrees so that it is loaded along its former y: (x, y) ->
    (y, W - x); the walls become the particles on the former bottom edge (left) and top edge
    (right), its former walls free edges; H0 and W0 swap; the crack is cut anew in the middle
    at the paper's depth for the new height (:func:`jaxfrac.physics.network.with_crack`)."""
    from jaxfrac.physics import network as nw

    xy = np.asarray(net.xy, float)
    y0, y1 = xy[:, 1].min(), xy[:, 1].max()
    new = np.stack([xy[:, 1], xy[:, 0].max() - xy[:, 0]], 1)
    wall = np.where(xy[:, 1] == y0, -1, np.where(xy[:, 1] == y1, 1, 0))
    turned = nw.Network(new, np.asarray(net.springs), wall, np.asarray(net.rest_length), None,
                        None if net.threshold is None else np.asarray(net.threshold),
                        float(net.W0), float(net.H0))
    return nw.check(nw.with_crack(turned))


def square_random(scale: Scale, seed: int):
    """A random network whose box is (nearly) square: C columns with (C - 1) sqrt(3)/2 ~ n - 1."""
    from jaxfrac.physics import network as nw

    n = scale.rows
    C = int(round((n - 1) / (np.sqrt(3) / 2))) + 1
    return nw.random(C, n, seed=seed)


def _networks(scale: Scale, name: str, samples: int):
    """The network of each sample of a point: one shared (triangular) or one per sample."""
    from jaxfrac.physics import network as nw

    if name == "triangular":
        return [nw.triangular(scale.cols, scale.rows, angle=0)] * samples
    if name == "triangular90":
        return [nw.triangular(scale.cols, scale.rows, angle=90)] * samples
    base = [square_random(scale, 1000 + i) for i in range(samples)]
    return base if name == "random_x" else [rotated(b) for b in base]


NETWORKS = ("triangular", "triangular90", "random_x", "random_y")


def run_point(scale: Scale, out: Path, name: str, r: float, progress: bool):
    """Run (or read back) the point (network ``name``, r): one HDF5 file per network; returns
    the per-sample sigma_max, E_s, N_cut, eps_max and the wall time."""
    import jax

    import jaxfrac as jf
    from jaxfrac import io
    from jaxfrac.physics.geometry import NetworkGeometry, as_geometry, common_padding

    folder = data_dir(out, scale) / "networks"
    path = folder / f"{name}_r{r:g}.h5"
    if path.exists():
        return io.read_results(path)
    folder.mkdir(parents=True, exist_ok=True)
    nets = _networks(scale, name, scale.samples)
    if nets[0] is not nets[-1]:  # one network per sample: all padded to one shape, so one compiled program
        pad = common_padding(nets)
        nets = [NetworkGeometry(q, pad=pad) for q in nets]
    opts = dict(METHODS[scale.method], vs=scale.vs, backend="auto")  # auto: the pure-JAX engine
    point = NETWORKS.index(name.replace("random_y", "random_x")) * 100 + int(round(r * 100))
    t0 = time.perf_counter()
    results, per_net = [], []
    shared = nets[0] is nets[-1]
    # a shared network at r = 0 is one deterministic lattice: one sample stands for all (its
    # mean, and a standard error of 0, are those of any number of copies)
    groups = ([(nets[0], [0] if r == 0.0 else list(range(scale.samples)))] if shared
              else [(q, [i]) for i, q in enumerate(nets)])
    for net, idx in groups:
        key = jax.random.PRNGKey(SEED + point)
        soft = np.stack([np.asarray(jf.draw_soft(jax.random.fold_in(key, i), net, r)) for i in idx])
        k = np.asarray(jf.spring_constants(soft, K, 1.0))
        results.append(jf.run_ensemble(k, net, progress=progress, **opts))
        per_net.append(net)
    wall = time.perf_counter() - t0
    summary = {f: np.concatenate([np.atleast_1d(np.asarray(getattr(res, f))) for res in results]).tolist()
               for f in ("sigma_max", "E_s", "n_cut", "eps_max")}
    attrs = dict(network=name, r=r, k=K, samples=len(summary["sigma_max"]), vs=scale.vs, wall_seconds=wall,
                 method_options=repr(METHODS[scale.method]), seed=SEED + point)
    # one file per point: the first sample's network and results (its crack pattern), with every
    # sample's scalars as attributes (each random sample has its own network)
    io.write_results(path, results[0], as_geometry(per_net[0]),
                     dict(attrs, **{f"all_{f}": json.dumps(v) for f, v in summary.items()}))
    return io.read_results(path)


def _scalars(rf) -> dict:
    return {f: np.asarray(json.loads(rf.attrs[f"all_{f}"])) for f in ("sigma_max", "E_s", "n_cut", "eps_max")}


def verdicts(rows: dict) -> dict:
    """The study's verdicts from its numbers (means and standard errors per network and r).

    * ``disorder_raises[net][r]``: at each r > 0, whether <sigma_max> and <E_s> lie above their
      r = 0 values by more than 2 standard errors of the difference (per quantity);
    * ``isotropic``: at every r, |<sigma_max>_x - <sigma_max>_y| within 2 standard errors of the
      difference (random networks loaded along x and along y).
    """
    out = {"disorder_raises": {}, "isotropic": None}
    for net, by_r in rows.items():
        rs = sorted(by_r, key=float)
        lo = by_r[rs[0]]
        out["disorder_raises"][net] = {
            r: {q: bool(by_r[r][q][0] - lo[q][0] > 2 * np.hypot(by_r[r][q][1], lo[q][1])) for q in ("sigma_max", "E_s")}
            for r in rs[1:]}
    if "random_x" in rows and "random_y" in rows:
        diffs = {}
        for r in rows["random_x"]:
            a, b = rows["random_x"][r]["sigma_max"], rows["random_y"][r]["sigma_max"]
            diffs[r] = dict(difference=a[0] - b[0], two_se=2 * float(np.hypot(a[1], b[1])))
        out["isotropic"] = all(abs(d["difference"]) <= d["two_se"] for d in diffs.values())
        out["isotropy"] = diffs
    return out


def run(scale, out, figdir=None, progress=True, networks=NETWORKS, size=None, r_values=None, **_):
    """Run every (network, r) point (those not yet written) of ``networks`` (default all four;
    e.g. the orientation part alone, triangular and triangular90, which compile one program
    each), summarise, judge and plot. ``size``: (C, n) instead of the scale's lattice (30
    samples, v_s = 1e-3; the data under DIR/<C>x<n>_<method>/); ``r_values`` instead of the
    default r values."""
    names = [n for n in NETWORKS if n in networks]
    if not names or len(names) < len(set(networks)):
        raise ValueError(f"networks must be among {', '.join(NETWORKS)}, got {networks!r}")
    if size is not None:
        scale = Scale(cols=size[0], rows=size[1], samples=30, vs=1e-3, name=f"{size[0]}x{size[1]}", method=scale.method)
    elif scale.name == "quick":
        scale = Scale(cols=13, rows=12, samples=4, vs=1e-2, name="quick", method=scale.method)
    rs = R_QUICK if scale.name == "quick" else R_FULL
    times = {}
    if r_values is not None:
        rs = list(r_values)
    rows = {name: {} for name in names}
    for r in rs:  # r outer: an interrupted study has every network at the r values it reached
        for name in names:
            rf = run_point(scale, Path(out), name, r, progress)
            v = _scalars(rf)
            rows[name][f"{r:g}"] = {q: mean_se(v[q]) for q in v}
            times[f"{name}_r{r:g}"] = float(rf.attrs["wall_seconds"])
    verdict = verdicts(rows)
    summary = dict(scale=[scale.cols, scale.rows, scale.samples, scale.vs], k=K, rows=rows, verdicts=verdict,
                   wall_seconds=times)
    (data_dir(out, scale) / "summary_networks.json").write_text(json.dumps(summary, indent=1))
    plt = mpl()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for name, fmt in zip(NETWORKS, ("o-", "s--", "^-", "v:")):
        if name not in rows:
            continue
        r = np.array([float(x) for x in rows[name]])
        for ax, q in zip(axes, ("sigma_max", "E_s", "n_cut")):
            v = np.array([rows[name][x][q] for x in rows[name]])
            ax.errorbar(r, v[:, 0], v[:, 1], fmt=fmt, capsize=3, label=name)
    for ax, lab in zip(axes, (r"$\langle\sigma_{max}\rangle$", r"$\langle E_s\rangle$", r"$\langle N_{cut}\rangle$")):
        ax.set_xlabel("fraction of soft springs r")
        ax.set_ylabel(f"{lab} (k = {K:g})")
    axes[0].legend(fontsize=7)
    iso = "" if verdict["isotropic"] is None else f" (isotropic: {verdict['isotropic']})"
    fig.suptitle(f"networks {scale.cols} x {scale.rows}, {scale.samples} samples, v_s = {scale.vs:g}{iso}", fontsize=9)
    fig.tight_layout()
    path = figure_path("networks" + _suffix(scale), scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"networks": path, "network_cracks": _crack_figure(scale, out, rs, figdir, names)}, summary


def _suffix(scale: Scale) -> str:
    """The figures' name suffix: "" at the full and quick scales, "_<C>x<n>" at a --size."""
    return "" if scale.name in ("full", "quick") else f"_{scale.name}"


def _crack_figure(scale: Scale, out: Path, rs, figdir, names=NETWORKS) -> Path:
    """The first sample of each network at the r nearest 0.1, at its end (from its HDF5): the
    springs coloured by tension, the cuts in black, the initial crack in grey."""
    from jaxfrac import io
    from jaxfrac.plot import plot_lattice

    r = min(rs, key=lambda x: abs(x - 0.1))
    plt = mpl()
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        rf = io.read_results(data_dir(out, scale) / "networks" / f"{name}_r{r:g}.h5")
        plot_lattice(ax, rf.lattice, rf["xy_end"][0], rf["alive"][0], rf["k_springs"][0])
        ax.set_title(f"{name}, r = {r:g}: {int(rf['n_cut'][0])} cut", fontsize=9)
    fig.tight_layout()
    path = figure_path("network_cracks" + _suffix(scale), scale, figdir)
    save_figure(fig, path, dpi=110)
    return path
