"""The paper's size check: the doubled lattice 101 x 100 (crack of 40 springs) against 51 x 50,
<sigma_max> (and N_cut / n, E_s / n) against r at k = 10, 30 samples, for a subset of r."""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure
from .sigma_r import points as base_points

R_SUBSET = [0.0, 0.1, 0.3, 0.5]


def points(scale):
    if scale.name == "full":
        rs, shape = R_SUBSET, (101, 100)
    else:
        rs, shape = [0.0, 0.5], (2 * scale.cols - 1, 2 * scale.rows)
    return [Point("size", r, 10.0, scale, cols=shape[0], rows=shape[1], samples=1 if r == 0.0 else None)
            for r in rs]


def run(scale, out, figdir=None, progress=True, finished_only=False):
    """Run (or, with ``finished_only``, only summarise the points already written) and plot."""
    big = points(scale)
    base = {q.r: q for q in base_points(scale) if q.k == 10.0}
    small = [base[p.r] for p in big]
    res_big = run_sweep(big, out, progress, finished_only)
    res_small = run_sweep(small, out, progress, finished_only)
    done = [(p, rb, rs_) for p, rb, rs_ in zip(big, res_big, res_small) if rb is not None and rs_ is not None]
    if not done:
        raise SystemExit("size: no finished point to summarise")
    rs = [p.r for p, _, _ in done]
    rows = []
    for p, rb, rs_ in done:
        n_b, n_s = rb.lattice.rows, rs_.lattice.rows
        rows.append(dict(r=p.r, sigma_max_big=mean_se(rb["sigma_max"]), sigma_max_small=mean_se(rs_["sigma_max"]),
                         n_cut_per_row_big=mean_se(rb["n_cut"] / n_b), n_cut_per_row_small=mean_se(rs_["n_cut"] / n_s),
                         E_s_per_row_big=mean_se(rb["E_s"] / n_b), E_s_per_row_small=mean_se(rs_["E_s"] / n_s),
                         shape_big=list(rb.lattice.shape), shape_small=list(rs_.lattice.shape)))
    (data_dir(out, scale) / "summary_size.json").write_text(json.dumps(rows, indent=1))
    plt = mpl()
    fig, ax = plt.subplots(figsize=(6, 4))
    r = np.array(rs)
    for key, fmt, label in (("sigma_max_small", "o-", f"{rows[0]['shape_small'][0]} x {rows[0]['shape_small'][1]}"),
                            ("sigma_max_big", "s--", f"{rows[0]['shape_big'][0]} x {rows[0]['shape_big'][1]}")):
        v = np.array([x[key] for x in rows])
        ax.errorbar(r, v[:, 0], v[:, 1], fmt=fmt, capsize=3, label=label)
    ax.set_xlabel("fraction of soft springs r")
    ax.set_ylabel(r"$\langle\sigma_{max}\rangle$ (k = 10)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = figure_path("size_check", scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"size": path}, rows
