"""Young's modulus against r at k = 10, with effective-medium theory; the Poisson ratio.

Uncracked lattice, compressible walls (MODEL.md). Two ways:
* dynamics at v_s = 1e-3 (the paper's runs), to strain 0.05. The overdamped lattice needs a
  relaxation time tau ~ (W0 / pi)^2 eta / k_soft to follow the walls (~130 time units for k = 1,
  i.e. eps ~ 0.006 at v_s = 1e-3): before that the curve is a viscous transient whose slope is
  not Y. So Y is the linear coefficient of a quadratic fit of sigma(eps) over the steady window
  EPS_FIT (the viscous drag adds a constant offset there, geometric nonlinearity the quadratic
  term), and nu = -d eps_yy / d eps_xx of the middle column between the snapshot at EPS_FIT[0]
  and the end. The slope over the transient window EPS_EARLY is kept in the summary to show the
  effect (Y_early);
* the slow limit v_s -> 0 exactly: one sparse linear solve per sample (jaxfrac.static_response), the
  cheaper model for that scene than a run at v_s = 1e-7.
"""

from __future__ import annotations

import json

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, mpl, run_sweep, save_figure, spring_constants

R_VALUES = [round(0.1 * i, 1) for i in range(11)]
EPS_FIT = (0.02, 0.05)  # steady window of the dynamic runs (see the module docstring)
EPS_EARLY = (0.001, 0.006)


def points(scale):
    rs = R_VALUES if scale.name == "full" else [0.0, 0.5, 1.0]
    return [Point("youngs", r, 10.0, scale, walls="compressible", crack=False, max_strain=EPS_FIT[1],
                  snapshot_strains=(EPS_FIT[0],),
                  samples=1 if r in (0.0, 1.0) else None) for r in rs]


def dynamic_moduli(rf):
    """Y (steady window), nu (steady window) and the slope over the early transient window."""
    lat = rf.lattice
    Y, nu, Y_early = [], [], []
    c_mid = lat.cols // 2 - (lat.cols // 2) % 2
    mid = lat.particle_cr[:, 0] == c_mid
    y0 = lat.xy[mid, 1]

    def eps_yy(xy):
        return np.polyfit(y0, xy[mid, 1] - y0, 1)[0]

    for i in range(rf.n_samples):
        e, s = rf.curve(i)
        m = (e > EPS_FIT[0]) & (e <= EPS_FIT[1])
        Y.append(np.polyfit(e[m], s[m], 2)[1])
        m = (e > EPS_EARLY[0]) & (e < EPS_EARLY[1])
        Y_early.append(np.polyfit(e[m], s[m], 2)[1])
        d_yy = eps_yy(rf["xy_end"][i]) - eps_yy(rf["snap_xy"][i, 0])
        nu.append(-d_yy / (rf["eps_end"][i] - rf["snap_eps"][i, 0]))
    return np.array(Y), np.array(nu), np.array(Y_early)


def run(scale, out, figdir=None, progress=True):
    import jaxfrac as jf

    pts = points(scale)
    results = run_sweep(pts, out, progress)
    rows = []
    for p, rf in zip(pts, results):
        Yd, nud, Ye = dynamic_moduli(rf)
        k = spring_constants(p, rf.lattice)
        st = [jf.static_response(k[i], rf.lattice) for i in range(min(len(k), 10))]
        rows.append(dict(r=p.r, Y_dynamic=mean_se(Yd), nu_dynamic=mean_se(nud), Y_early=mean_se(Ye),
                         Y_static=mean_se([float(s.youngs_modulus) for s in st]),
                         nu_static=mean_se([float(s.poisson_ratio) for s in st]),
                         Y_emt=float(jf.emt_youngs_modulus(p.r, 10.0))))
    (data_dir(out, scale) / "summary_youngs.json").write_text(json.dumps(rows, indent=1))
    plt = mpl()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    r = np.array([x["r"] for x in rows])
    rr = np.linspace(0, 1, 101)
    a1.plot(rr, np.asarray(jf.emt_youngs_modulus(rr, 10.0)), "k:", label="effective-medium theory")
    for key, fmt, label in (("Y_dynamic", "o", f"dynamics, v_s = {scale.vs:g}, {EPS_FIT[0]:g} < eps < {EPS_FIT[1]:g}"),
                            ("Y_static", "s", "slow limit (static solve)"),
                            ("Y_early", "^", f"dynamics, transient {EPS_EARLY[0]:g} < eps < {EPS_EARLY[1]:g}")):
        v = np.array([x[key] for x in rows])
        a1.errorbar(r, v[:, 0], v[:, 1], fmt=fmt, capsize=3, label=label, mfc="none")
    a1.set_xlabel("fraction of soft springs r")
    a1.set_ylabel("Young's modulus Y")
    a1.legend(fontsize=8)
    for key, fmt, label in (("nu_dynamic", "o", f"dynamics, v_s = {scale.vs:g}"), ("nu_static", "s", "slow limit")):
        v = np.array([x[key] for x in rows])
        a2.errorbar(r, v[:, 0], v[:, 1], fmt=fmt, capsize=3, label=label, mfc="none")
    a2.axhline(1 / 3, color="k", ls=":", label="1/3")
    a2.set_xlabel("fraction of soft springs r")
    a2.set_ylabel("Poisson ratio")
    a2.legend(fontsize=8)
    fig.tight_layout()
    path = figure_path("youngs_modulus_vs_r", scale, figdir)
    save_figure(fig, path, dpi=120)
    return {"youngs": path}, rows
