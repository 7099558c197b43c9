"""The sensitivity map: d sigma_max / d k_ij of every spring of one sample (issue 11, part 4).

One sample at the headline point (r = 0.1, k = 10, v_s of the scale; full: 51 x 50, v_s = 1e-3):
sample 0 of seed 0 (``jf.ensemble_spring_constants(0, ...)``), the first sample of the headline
ensemble ``jaxfrac run`` (210847 steps, 124 cuts at full size). (The sample the experiments'
hashed per-point seed would give, ``Point("sensitivity_map", 0.1, 10).seed``, is one of the long
ones: 1.92e6 steps to eps = 0.89, 240 cuts; its reverse pass would take about an hour here.) The gradient of sigma_max with respect to all spring constants
comes from one reverse-mode pass through the whole run (``jf.sensitivity_map``: checkpointed
recomputation of the pure-JAX loop, the pathwise derivative with the discrete history held fixed).
The method is the paper's (RK4, dt = 0.01, the linear crossing rule), whose pathwise derivative is
exactly the one forward mode (``jax.jvp`` of ``jf.simulate``) gives.

Checks written into the file and printed: the value against the unperturbed run of the finite
differences' batch (on the C engine: agrees with the JAX loop to ~1e-10); central finite differences on 10 springs (the 6 largest |gradient| and 4
random alive ones), each spring's constant moved by +-``FD_REL`` of itself, on the C engine (its
runs agree with the JAX loop's to ~1e-10; each pair is checked to cut the same springs in the same
order as the unperturbed run).

Cost, written as attributes: the primal pass's wall time (the JAX loop, checkpointing), the
reverse pass's, their ratio, XLA's estimate of
the peak memory of the gradient (checkpoints plus one block) and the process's peak resident
memory (getrusage) before and after it.

Data: ``<data>/<scale>/sensitivity_map/sensitivity_r0.1_k10.h5`` (skipped on a rerun); figure
``sensitivity_map.png``. Not part of ``all`` (about 20 minutes at full size on 2 cores).
"""

from __future__ import annotations

import dataclasses
import resource
import sys
import time
from pathlib import Path

import numpy as np

from ._common import data_dir, figure_path, mpl, save_figure

R, K = 0.1, 10.0
SEED, SAMPLE = 0, 0  # the headline ensemble's first sample (jaxfrac run --seed 0)
FD_REL = 1e-4  # finite-difference step, relative to the spring's constant
N_TOP, N_RANDOM = 6, 4
OPTIONS = dict(solver="rk4", dt=1e-2)


def _maxrss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def data_path(out: Path, scale) -> Path:
    """Under the paper's method's directory (the method here is always RK4, dt = 0.01)."""
    paper = dataclasses.replace(scale, method="paper")
    return data_dir(out, paper) / "sensitivity_map" / f"sensitivity_r{R:g}_k{K:g}.h5"


def measure(scale, out: Path, progress: bool = True) -> Path:
    """The gradient, the checks and the costs of the sample (unless its file exists); the file."""
    import jax.numpy as jnp

    import jaxfrac as jf
    from jaxfrac import io

    path = data_path(out, scale)
    if path.exists():
        return path
    lattice = jf.Lattice(scale.cols, scale.rows)
    k = np.asarray(jf.ensemble_spring_constants(SEED, lattice, R, K, 1, start=SAMPLE)[0])
    opts = dict(OPTIONS, vs=scale.vs)
    say = (lambda m: sys.stderr.write(f"[sensitivity_map] {m}\n")) if progress else (lambda m: None)

    rss0 = _maxrss()
    t0 = time.perf_counter()
    s = jf.sensitivity_map(k, lattice, observable="sigma_max", **opts)
    t_total = time.perf_counter() - t0
    rss1 = _maxrss()
    info = s.info
    say(f"gradient: {info.n_steps} steps, primal {info.t_primal:.1f} s, reverse {info.t_reverse:.1f} s "
        f"({info.t_reverse / info.t_primal:.1f}x), peak estimate {info.peak_bytes_estimate / 2**20:.0f} MiB, "
        f"maxrss {rss1 / 2**20:.0f} MiB")

    # finite differences on the C engine (the fast primal), one batch of 2 x 10 samples
    g = s.grad
    alive = np.asarray(lattice.initial_alive)
    rng = np.random.default_rng(SEED)
    top = list(np.argsort(-np.abs(g))[:N_TOP])
    rest = [i for i in rng.permutation(np.flatnonzero(alive)) if i not in top][:N_RANDOM]
    springs = np.array(top + rest)
    steps = FD_REL * k[springs]
    ks = np.repeat(k[None], 2 * len(springs) + 1, 0)
    for j, (i, h) in enumerate(zip(springs, steps)):
        ks[2 * j, i] += h
        ks[2 * j + 1, i] -= h
    fd_backend = "ffi" if jf.engine.kernel.available() else "xla"
    t0 = time.perf_counter()
    runs = jf.run_ensemble(jnp.asarray(ks), lattice, backend=fd_backend, **opts)
    t_fd = time.perf_counter() - t0
    sm = np.asarray(runs.sigma_max)
    fd = (sm[0:-1:2] - sm[1:-1:2]) / (2 * steps)
    base = np.asarray(runs.break_spring[-1])
    same_cuts = np.array([np.array_equal(np.asarray(runs.break_spring[2 * j]), base)
                          and np.array_equal(np.asarray(runs.break_spring[2 * j + 1]), base)
                          for j in range(len(springs))])
    rel = np.abs(g[springs] - fd) / np.abs(fd)
    plain = runs.sample(len(ks) - 1)  # the unperturbed run
    say(f"unperturbed run ({fd_backend}): sigma_max {float(plain.sigma_max):.12g} "
        f"(gradient pass: {float(s.value):.12g})")
    say(f"finite differences ({fd_backend}, {t_fd:.0f} s):")
    for i, gi, fi, ri, sc in zip(springs, g[springs], fd, rel, same_cuts):
        say(f"  spring {i:5d} k={k[i]:4g}: reverse {gi:+.9e}  fd {fi:+.9e}  rel {ri:.1e}  same cuts {bool(sc)}")

    with io.atomic_h5(path, "jaxfrac-sensitivity-map", 1) as f:
        f["grad"], f["k_springs"] = g, k
        f["spring_xy"], f["spring_ij"] = lattice.spring_xy, lattice.spring_ij
        f["initial_alive"], f["alive_end"] = alive, np.asarray(plain.alive)
        f["break_spring"] = np.asarray(plain.break_spring)
        f["fd_spring"], f["fd_step"], f["fd"], f["fd_grad"], f["fd_rel_err"] = springs, steps, fd, g[springs], rel
        f["fd_same_cuts"] = same_cuts
        f.attrs.update(dict(
            r=R, k=K, seed=SEED, sample=SAMPLE, cols=scale.cols, rows=scale.rows, vs=scale.vs, scale=scale.name,
            options=repr(opts), sigma_max=float(s.value), sigma_max_unperturbed=float(plain.sigma_max),
            n_cut=int(plain.n_cut), n_steps=info.n_steps, block=info.block, n_checkpoints=info.n_checkpoints,
            t_primal=info.t_primal, t_reverse=info.t_reverse, t_compile=info.t_compile, t_total=t_total,
            ratio_reverse_primal=info.t_reverse / info.t_primal,
            checkpoints_bytes=info.checkpoints_bytes, block_temp_bytes=info.block_temp_bytes,
            peak_bytes_estimate=info.peak_bytes_estimate, maxrss_before=rss0, maxrss_after=rss1,
            fd_backend=fd_backend, fd_rel=FD_REL, t_fd=t_fd,
            units="grad: d sigma_max / d k_ij (sigma in k2, k in k2: dimensionless); spring order of spring_ij"))
    return path


def plot(path: Path, out_png: Path) -> Path:
    """Every spring a segment at its reference position, coloured by d sigma_max / d k (diverging,
    symmetric-log scale); springs cut during the run outlined in black, the initial crack grey."""
    import h5py
    from matplotlib.collections import LineCollection
    from matplotlib.colors import SymLogNorm

    plt = mpl()
    with h5py.File(path, "r") as f:
        g, xy = f["grad"][:], f["spring_xy"][:]
        alive0, alive1 = f["initial_alive"][:], f["alive_end"][:]
        a = dict(f.attrs)
    gmax = float(np.abs(g).max()) or 1.0
    norm = SymLogNorm(linthresh=1e-3 * gmax, vmin=-gmax, vmax=gmax, base=10)
    segs = xy.reshape(-1, 2, 2) if xy.ndim == 2 else xy
    cols, rows = int(a["cols"]), int(a["rows"])
    fig, ax = plt.subplots(figsize=(7.6, 7.0) if cols > 20 else (6.0, 5.4))
    cut = alive0 & ~alive1
    order = np.argsort(np.abs(g))  # the largest drawn last, on top
    lw = 1.6 if cols > 20 else 3.0
    ax.add_collection(LineCollection(segs[~alive0], colors="0.6", linewidths=lw, linestyles=":"))
    ax.add_collection(LineCollection(segs[cut], colors="k", linewidths=lw + 1.6))
    lc = LineCollection(segs[order], cmap="RdBu_r", norm=norm, linewidths=lw)
    lc.set_array(g[order])
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_axis_off()
    cb = fig.colorbar(lc, ax=ax, shrink=0.8, pad=0.02)
    cb.set_label(r"$\partial\sigma_{max} / \partial k_{ij}$ (symmetric log scale)")
    ax.set_title(f"d sigma_max / d k_ij of every spring: {cols} x {rows}, r = {a['r']:g}, k = {a['k']:g}, "
                 f"sigma_max = {a['sigma_max']:.5f}\nblack: the {int(cut.sum())} springs cut in the run, "
                 f"dotted: the initial crack\none reverse pass (RK4, {int(a['n_steps'])} steps): "
                 f"{a['t_reverse']:.0f} s, {a['ratio_reverse_primal']:.1f}x the primal", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, out_png)


def run(scale, out: Path, figdir: Path | None = None, progress: bool = True):
    path = measure(scale, Path(out), progress)
    import h5py

    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
        summary = dict(sigma_max=a["sigma_max"], t_primal=a["t_primal"], t_reverse=a["t_reverse"],
                       ratio=a["ratio_reverse_primal"], peak_bytes_estimate=int(a["peak_bytes_estimate"]),
                       maxrss_after=int(a["maxrss_after"]), fd_rel_err=f["fd_rel_err"][:].tolist())
    print(f"sensitivity_map: sigma_max {a['sigma_max']:.10g}; primal {a['t_primal']:.1f} s, reverse "
          f"{a['t_reverse']:.1f} s ({a['ratio_reverse_primal']:.1f}x); peak estimate "
          f"{a['peak_bytes_estimate'] / 2**20:.0f} MiB, maxrss {a['maxrss_after'] / 2**20:.0f} MiB; "
          f"finite differences: max rel. err. {max(summary['fd_rel_err']):.1e}")
    return {"sensitivity_map": plot(path, figure_path("sensitivity_map", scale, figdir))}, summary
