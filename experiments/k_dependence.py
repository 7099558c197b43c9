"""<sigma_max> against k at r = 0.1 (paper: rises for 1 <= k <= 10, falls beyond).

RK4 is stable for dt <= 2.785 / (6 k_max), so the time step follows k:
dt(k) = min(1e-2, bound(k) / 2). To show that the results do not depend on that choice, the two
largest k are also run with dt(k) / 2 on the first N_CHECK samples of the same ensemble (the
samples of a point are drawn from fold_in(seed, i), so a shorter ensemble is a prefix of the
longer one); the summary gives the per-sample change of sigma_max.
"""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure

K_VALUES = [1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0, 50.0]
N_CHECK = 5  # samples rerun at dt(k) / 2 (full scale)


def dt_for(k: float) -> float:
    import jaxfrac as jf

    return float(min(1e-2, 0.5 * jf.stability_bound(k, jf.RK4())))


def points(scale):
    ks = K_VALUES if scale.name == "full" else [2.0, 10.0, 30.0]
    pts = [Point("k", 0.1, k, scale, dt=dt_for(k), samples=1 if k == 1.0 else None) for k in ks]
    n_check = N_CHECK if scale.name == "full" else None
    pts += [Point("k", 0.1, k, scale, dt=dt_for(k) / 2, samples=n_check) for k in ks[-2:]]  # the dt check
    return pts


def dt_check(coarse, fine) -> dict:
    """Compare the first samples of a point at dt(k) (``coarse``) with the same samples at
    dt(k) / 2 (``fine``): relative change of sigma_max and E_s per sample, and how many
    samples cut the same springs in the same order."""
    m = len(fine["sigma_max"])
    out = {}
    for name in ("sigma_max", "E_s"):
        a, b = np.asarray(coarse[name])[:m], np.asarray(fine[name])
        rel = (b - a) / a
        out[f"{name}_rel_change_vs_dt"] = dict(mean=float(rel.mean()), max_abs=float(np.abs(rel).max()), samples=m)
    out["sigma_max_coarse"] = mean_se(np.asarray(coarse["sigma_max"])[:m])
    bc, bf = np.asarray(coarse["break_spring"]), np.asarray(fine["break_spring"])
    cut = lambda row: row[row >= 0]  # noqa: E731  (spring indices in the order cut; -1 pads)
    out["same_break_order"] = sum(np.array_equal(cut(bc[i]), cut(bf[i])) for i in range(m))
    return out


def run(scale, out, figdir=None, progress=True):
    pts = points(scale)
    results = run_sweep(pts, out, progress)
    rows = [dict(k=p.k, dt=p.dt, sigma_max=mean_se(rf["sigma_max"]), E_s=mean_se(rf["E_s"]),
                 n_cut=mean_se(rf["n_cut"]), samples=rf.n_samples) for p, rf in zip(pts, results)]
    by_dt = {(p.k, p.dt): rf for p, rf in zip(pts, results)}
    main = [x for x in rows if np.isclose(x["dt"], dt_for(x["k"]))]
    check = [x for x in rows if not np.isclose(x["dt"], dt_for(x["k"]))]
    for c in check:  # the same samples at half the time step
        fine, coarse = by_dt[(c["k"], c["dt"])], by_dt[(c["k"], dt_for(c["k"]))]
        c.update(dt_check(coarse, fine))
    (data_dir(out, scale) / "summary_k.json").write_text(json.dumps(rows, indent=1))
    plt = mpl()
    fig, ax = plt.subplots(figsize=(6, 4))
    k = np.array([x["k"] for x in main])
    v = np.array([x["sigma_max"] for x in main])
    ax.errorbar(k, v[:, 0], v[:, 1], fmt="o-", capsize=3, label="dt(k) = min(0.01, bound/2)")
    for i, c in enumerate(check):  # like with like: the same first samples at both time steps
        kc = c["k"]
        lab = dict(label=f"first {c['samples']} samples: dt(k)") if i == 0 else {}
        ax.errorbar(kc * 0.93, *c["sigma_max_coarse"], fmt="s", mfc="none", color="C2", capsize=3, **lab)
        lab = dict(label=f"the same {c['samples']} samples: dt(k) / 2") if i == 0 else {}
        ax.errorbar(kc * 1.07, *c["sigma_max"], fmt="x", color="C3", capsize=3, **lab)
        ax.annotate(f"max |change| {c['sigma_max_rel_change_vs_dt']['max_abs']:.0e}", (kc, c["sigma_max"][0]),
                    textcoords="offset points", xytext=(4, -30), ha="right", fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("k = k1 / k2")
    ax.set_ylabel(r"$\langle\sigma_{max}\rangle$ (r = 0.1)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = figure_path("sigma_max_vs_k", scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"k": path}, rows
