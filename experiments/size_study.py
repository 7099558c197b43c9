"""The finite-size study (issue 25 item 5): ``python -m experiments size --sizes 51,101,201,401``
(or ``python -m experiments size_study``, the same study with its default sizes).

Lattices L x (L - 1) (the paper's 51 x 50 is L = 51), each with the paper's crack depth for its
size (Lattice's default crack of round(0.4 n) springs), at k = 10, v_s = 1e-3 and the
recommended method: sigma_max, eps_max, E_s, E_s per unit crack length (E_s / H0, H0 = n - 1
the wall height, which the final crack crosses), N_cut and N_cut / n against 1/L, one curve per r,
with means and standard errors; the improvement by disorder (sigma_max(r) / sigma_max(0) and
E_s(r) / E_s(0)) against 1/L; and verdicts computed from those numbers (:func:`verdicts`):
does the improvement survive at the largest size, and which quantities have converged.

The points run through the experiments' sweep machinery (one HDF5 file per point, finished
points skipped, checkpoints; ``--scheduler`` sends them to a dask cluster). r = 0 and r = 1
have no disorder (every sample would be the same lattice): they run one sample each.

Files, under DIR/<scale>_<method>/: ``size_study/r{r}_k10_{L}x{L-1}.h5`` per point,
``summary_size_study.json`` (the study's parameters, per point and per size, the ratios and the
verdicts) and ``report_size_study.md`` (the same as tables with verdicts; also printed by
``python -m experiments.tables``). Figures: ``size_study.png`` and ``size_study_ratios.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from ._common import Point, data_dir, figure_path, mean_se, method_options, mpl, point_path, run_sweep, save_figure

SWEEP = "size_study"

#: (key, label, definition) of every quantity of the study, per sample.
QUANTITIES = [
    ("sigma_max", r"$\sigma_{max}$", "maximum of the mean wall stress"),
    ("eps_max", r"$\varepsilon_{max}$", "strain at sigma_max"),
    ("E_s", r"$E_s$", "work done on the lattice by the walls up to the end of the run"),
    ("E_s_per_H0", r"$E_s / H_0$", "E_s per unit crack length: E_s / H0, H0 = n - 1 the wall height "
                                   "(the length the final crack crosses, projected on the walls)"),
    ("n_cut", r"$N_{cut}$", "springs cut by the load (the initial crack not counted)"),
    ("n_cut_per_n", r"$N_{cut} / n$", "N_cut per row of particles"),
    ("E_r_per_H0", r"$E_r / H_0$", "E_r (the elastic energy the cut springs held when cut) per unit crack length"),
    ("drag_frac", r"drag / $E_s$", "the walls' drag of the lattice, N v_s^2 t_end / 3 (a linear velocity profile, "
                                   "eta = 1), over E_s: how far the run is from the slow limit"),
]
QUANTITY_KEYS = [q for q, _, _ in QUANTITIES]
RATIO_QUANTITIES = ["sigma_max", "E_s"]  # the improvement by disorder: q(r) / q(r = 0) at one size


@dataclasses.dataclass(frozen=True)
class Study:
    """The points of a size study: every r of ``r_values`` at every size below ``large_from``
    with ``samples`` samples; at ``large_from`` and above, ``large_r`` with ``large_samples``.
    ``ratio_r``: the r whose improvement over r = 0 the verdicts judge; ``z``: the standard
    errors a difference must exceed; ``tolerance``: the relative change that counts as converged
    even when it exceeds z standard errors (the uniform lattices have no sampling error);
    ``resolution``: a change within z standard errors counts as converged only if those z
    standard errors are at most this fraction of the value (else "not resolved")."""

    sizes: tuple = (51, 101, 201, 401)
    r_values: tuple = (0.0, 0.1, 0.2, 0.4, 0.7, 1.0)
    samples: int = 30
    large_from: int = 401
    large_r: tuple = (0.0, 0.1, 0.4)
    large_samples: int = 8
    k: float = 10.0
    vs: float = 1e-3
    ratio_r: tuple = (0.1, 0.4)
    z: float = 2.0
    tolerance: float = 0.02
    resolution: float = 0.1

    def r_at(self, L: int) -> tuple:
        return tuple(self.large_r) if L >= self.large_from else tuple(self.r_values)

    def samples_at(self, L: int, r: float) -> int:
        if r in (0.0, 1.0):
            return 1  # no disorder: every sample is the same lattice
        return self.large_samples if L >= self.large_from else self.samples


DEFAULT = Study()
QUICK = Study(sizes=(11, 21, 41), r_values=(0.0, 0.4), samples=4, large_from=10**9, large_r=(), large_samples=4,
              ratio_r=(0.4,))


def make_study(scale, **options) -> Study:
    """The study of a scale (quick: :data:`QUICK`, else :data:`DEFAULT`) with the options given
    (None: the default) replaced."""
    base = QUICK if scale.name == "quick" else DEFAULT
    opts = {k: (tuple(v) if isinstance(v, list) else v) for k, v in options.items() if v is not None}
    study = dataclasses.replace(base, **opts)
    if any(int(L) != L or L < 6 for L in study.sizes):
        raise SystemExit(f"size study: sizes must be integers >= 6, got {study.sizes}")
    return dataclasses.replace(study, sizes=tuple(sorted(int(L) for L in study.sizes)))


def points(scale, study: Study):
    vs = None if study.vs == scale.vs else study.vs
    return [Point(SWEEP, r, study.k, scale, cols=L, rows=L - 1, samples=study.samples_at(L, r), vs=vs,
                  seed_salt=f"{L}x{L - 1}")
            for L in study.sizes for r in study.r_at(L)]


def sample_values(rf) -> dict:
    """Every quantity of :data:`QUANTITIES` per sample of one results file."""
    lat = rf.lattice
    drag = lat.n_particles * np.asarray(rf["vs"]) ** 2 * np.asarray(rf["t_end"]) / 3.0
    return dict(sigma_max=rf["sigma_max"], eps_max=rf["eps_max"], E_s=rf["E_s"], E_s_per_H0=rf["E_s"] / lat.H0,
                n_cut=rf["n_cut"], n_cut_per_n=rf["n_cut"] / lat.rows, E_r_per_H0=rf["E_r"] / lat.H0,
                drag_frac=drag / np.asarray(rf["E_s"]))


def summarise_point(p: Point, rf, path) -> dict:
    lat = rf.lattice
    vals = sample_values(rf)
    return dict(L=p.shape[0], cols=lat.cols, rows=lat.rows, r=p.r, k=p.k, samples=int(rf.n_samples), seed=p.seed,
                H0=lat.H0, n_crack=lat.n_crack, n_springs=lat.n_springs, n_particles=lat.n_particles,
                file=str(path), wall_seconds=rf.attrs.get("wall_seconds"),
                evaluations=float(np.sum(rf["n_evals"])), steps=float(np.sum(rf["n_steps"])),
                status=sorted(set(map(int, rf["status"]))),
                **{q: [float(v) for v in mean_se(vals[q])] for q in QUANTITY_KEYS})


def _ratio(num, den):
    """num / den (each [mean, se]) with the standard error propagated to first order."""
    (a, sa), (b, sb) = num, den
    q = a / b
    return [q, abs(q) * math.sqrt((sa / a) ** 2 + (sb / b) ** 2) if a else sa / abs(b)]


def ratios(rows, study: Study) -> list:
    """The improvement by disorder q(r) / q(0) per size, quantity and r of ``study.ratio_r``."""
    by = {(x["L"], x["r"]): x for x in rows}
    out = []
    for L in sorted({x["L"] for x in rows}):
        if (L, 0.0) not in by:
            continue
        for r in study.ratio_r:
            if (L, r) in by:
                for q in RATIO_QUANTITIES:
                    out.append(dict(L=L, r=r, quantity=q, ratio=_ratio(by[(L, r)][q], by[(L, 0.0)][q])))
    return out


def fit_inverse_L(L, m, se):
    """Least-squares fit m = a + b / L: weighted by 1 / se^2 where every se > 0, else unweighted
    with the residuals' variance. Returns dict(a, se_a, b, se_b, z_b, chi2, dof), or None with
    fewer than 3 sizes."""
    L, m, se = (np.asarray(x, float) for x in (L, m, se))
    if len(L) < 3:
        return None
    X = np.stack([np.ones_like(L), 1.0 / L], axis=1)
    dof = len(L) - 2
    if np.all(se > 0):
        w = 1.0 / se**2
        cov = np.linalg.inv(X.T @ (w[:, None] * X))
        coef = cov @ X.T @ (w * m)
        chi2 = float(np.sum(w * (m - X @ coef) ** 2))
    else:
        coef, *_ = np.linalg.lstsq(X, m, rcond=None)
        res = m - X @ coef
        s2 = float(res @ res) / dof
        cov = s2 * np.linalg.inv(X.T @ X)
        chi2 = None
    se_a, se_b = np.sqrt(np.diag(cov))
    return dict(a=float(coef[0]), se_a=float(se_a), b=float(coef[1]), se_b=float(se_b),
                z_b=float(coef[1] / se_b) if se_b > 0 else math.copysign(math.inf, coef[1]) if coef[1] else 0.0,
                chi2=chi2, dof=dof)


def verdicts(rows, ratio_rows, study: Study) -> dict:
    """Verdicts from the summary's numbers alone.

    improvement (per r of ``study.ratio_r`` and quantity of :data:`RATIO_QUANTITIES`): at the
    largest size with both r and r = 0, "survives" if q(r) / q(0) exceeds 1 by more than z
    standard errors, "reversed" if it is below 1 by as much, else "not resolved"; with 3 or
    more sizes, also the fit a + b / L (a: the ratio extrapolated to 1/L = 0).

    convergence (per r and quantity): between the two largest sizes with the point, with
    se = sqrt(se1^2 + se2^2): "not converged" if |q(L2) - q(L1)| > max(z se, tolerance |q(L2)|);
    else "converged" if z se <= resolution |q(L2)|, and "not resolved" if not (the change is
    within the noise, but the noise could hide a change of more than ``resolution``); with 3 or
    more sizes, the fit a + b / L and b's significance b / se_b; and the local exponent
    d ln q / d ln L between the two largest sizes."""
    z, tol, res = study.z, study.tolerance, study.resolution
    improvement = []
    for r in sorted({x["r"] for x in ratio_rows}):
        for q in RATIO_QUANTITIES:
            series = sorted((x["L"], *x["ratio"]) for x in ratio_rows if x["r"] == r and x["quantity"] == q)
            if not series:
                continue
            L, m, se = series[-1]
            excess = (m - 1.0) / se if se > 0 else math.copysign(math.inf, m - 1.0) if m != 1.0 else 0.0
            verdict = "survives" if excess > z else "reversed" if excess < -z else "not resolved"
            fit = fit_inverse_L(*zip(*series)) if len(series) >= 3 else None
            improvement.append(dict(r=r, quantity=q, L=L, ratio=[m, se], excess_in_se=excess, verdict=verdict,
                                    sizes=[s[0] for s in series], fit=fit))
    convergence = []
    for r in sorted({x["r"] for x in rows}):
        pts = sorted((x for x in rows if x["r"] == r), key=lambda x: x["L"])
        if len(pts) < 2:
            continue
        a, b = pts[-2], pts[-1]
        for q in QUANTITY_KEYS:
            (m1, s1), (m2, s2) = a[q], b[q]
            diff, se_diff = m2 - m1, math.hypot(s1, s2)
            bound = max(z * se_diff, tol * abs(m2))
            verdict = ("not converged" if abs(diff) > bound else
                       "converged" if z * se_diff <= res * abs(m2) else "not resolved")
            exponent = (math.log(m2 / m1) / math.log(b["L"] / a["L"])) if m1 > 0 and m2 > 0 else None
            fit = fit_inverse_L([x["L"] for x in pts], [x[q][0] for x in pts], [x[q][1] for x in pts])
            convergence.append(dict(r=r, quantity=q, L1=a["L"], L2=b["L"], values=[[m1, s1], [m2, s2]], change=diff,
                                    se_change=se_diff, relative_change=diff / m1 if m1 else None, bound=bound,
                                    verdict=verdict, converged=verdict == "converged", exponent=exponent, fit=fit,
                                    drift_significant=None if fit is None else bool(abs(fit["z_b"]) > z)))
    return dict(z=z, tolerance=tol, resolution=res, improvement=improvement, convergence=convergence)


def per_size(rows) -> list:
    """Wall time (the sum of the points' runs, where the files record it), samples and work per size."""
    out = []
    for L in sorted({x["L"] for x in rows}):
        xs = [x for x in rows if x["L"] == L]
        walls = [x["wall_seconds"] for x in xs]
        evals = sum(x["evaluations"] for x in xs)
        spring_evals = sum(x["evaluations"] * x["n_springs"] for x in xs)
        wall = sum(walls) if all(w is not None for w in walls) else None
        out.append(dict(L=L, cols=xs[0]["cols"], rows=xs[0]["rows"], n_springs=xs[0]["n_springs"], points=len(xs),
                        samples=sum(x["samples"] for x in xs), evaluations=evals, spring_evaluations=spring_evals,
                        wall_seconds=wall, wall_seconds_per_point={f"{x['r']:g}": x["wall_seconds"] for x in xs},
                        ns_per_spring_evaluation=None if wall is None else 1e9 * wall / spring_evals))
    return out


def summarise(pts, results, scale, study: Study, out) -> dict:
    rows = [summarise_point(p, rf, point_path(out, p)) for p, rf in zip(pts, results) if rf is not None]
    ratio_rows = ratios(rows, study)
    return dict(study=dict(dataclasses.asdict(study), vs=pts[0].wall_speed if pts else study.vs,
                           scale=scale.name, method=scale.method, method_options=method_options(scale),
                           points_planned=len(pts), points_done=len(rows),
                           definitions={q: d for q, _, d in QUANTITIES}),
                points=rows, sizes=per_size(rows), ratios=ratio_rows, verdicts=verdicts(rows, ratio_rows, study))


# ------------------------------------------------------------------------------------ report


def _ms(ms, digits=4):
    m, s = ms
    return f"{m:.{digits}g} ± {s:.2g}" if s else f"{m:.{digits}g}"


def _table(header, lines):
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(map(str, x)) + " |" for x in lines])


def report(summary: dict) -> str:
    """The study's report section (markdown), every verdict from the summary's numbers."""
    st, v = summary["study"], summary["verdicts"]
    rows = summary["points"]
    out = ["### Finite-size study\n",
           f"Sizes L x (L - 1), L = {', '.join(str(L) for L in st['sizes'])}; k = {st['k']:g}, v_s = {st['vs']:g}, "
           f"method {st['method']}; {st['points_done']} of {st['points_planned']} points done. "
           "E_s / H0: E_s per unit crack length (H0 = n - 1, the wall height the final crack crosses).\n"]
    hdr = ["L", "r", "samples", "crack", *[q for q in QUANTITY_KEYS]]
    out.append(_table(hdr, [[x["L"], f"{x['r']:g}", x["samples"], x["n_crack"],
                             *[_ms(x[q], 4 if q in ("sigma_max", "eps_max") else 3) for q in QUANTITY_KEYS]]
                            for x in sorted(rows, key=lambda x: (x["r"], x["L"]))]))
    out.append("\nWall time per size (the points' runs, from the files; this machine):\n")
    out.append(_table(["L", "springs", "points", "samples", "evaluations", "wall (s)", "ns per spring evaluation"],
                      [[s["L"], s["n_springs"], s["points"], s["samples"], f"{s['evaluations']:.3g}",
                        "n/a" if s["wall_seconds"] is None else f"{s['wall_seconds']:.0f}",
                        "n/a" if s["ns_per_spring_evaluation"] is None else f"{s['ns_per_spring_evaluation']:.2f}"]
                       for s in summary["sizes"]]))
    z = v["z"]
    out.append(f"\nThe improvement by disorder, q(r) / q(0), at the largest size (verdict: above 1 by more than {z:g} "
               "standard errors = survives; below by as much = reversed):\n")
    fit = lambda f: "" if f is None else f"{f['a']:.3g} ± {f['se_a']:.2g}"  # noqa: E731
    out.append(_table(["r", "quantity", "L", "ratio", "(ratio - 1) / se", "verdict", "a + b/L: a (1/L -> 0)"],
                      [[f"{x['r']:g}", x["quantity"], x["L"], _ms(x["ratio"], 3), f"{x['excess_in_se']:.1f}",
                        f"**{x['verdict']}**", fit(x["fit"])] for x in v["improvement"]]))
    out.append(f"\nConvergence between the two largest sizes (not converged: the change exceeds {z:g} standard errors "
               f"and {v['tolerance']:.0%}; converged: it does not, and {z:g} standard errors are at most "
               f"{v['resolution']:.0%} of the value; else not resolved); the fit a + b/L over all sizes "
               "(b / se_b: the drift's significance) and the local exponent d ln q / d ln L:\n")

    def fitcell(f):
        return "" if f is None else f"a = {f['a']:.4g} ± {f['se_a']:.2g}, b / se_b = {f['z_b']:.1f}"

    out.append(_table(["r", "quantity", "L1 -> L2", "change", "change / se", "verdict", "fit a + b/L", "exponent"],
                      [[f"{x['r']:g}", x["quantity"], f"{x['L1']} -> {x['L2']}",
                        "" if x["relative_change"] is None else f"{x['relative_change']:+.1%}",
                        f"{x['change'] / x['se_change']:+.1f}" if x["se_change"] else "(no sampling error)",
                        f"**{x['verdict']}**", fitcell(x["fit"]),
                        "" if x["exponent"] is None else f"{x['exponent']:+.2f}"] for x in v["convergence"]]))
    conv = [x for x in v["convergence"] if x["converged"]]
    surv = [x for x in v["improvement"] if x["verdict"] == "survives"]
    names = lambda xs: ", ".join(f"{x['quantity']} at r = {x['r']:g}" for x in xs)  # noqa: E731
    unres = [x for x in v["convergence"] if x["verdict"] == "not resolved"]
    out.append(f"\nIn short: the improvement by disorder survives at the largest size for "
               f"{names(surv) or 'none of the ratios'} (of {len(v['improvement'])}); converged: "
               f"{names(conv) or 'nothing'}; not resolved: {names(unres) or 'nothing'}; "
               f"not converged: the other {len(v['convergence']) - len(conv) - len(unres)} "
               f"(of {len(v['convergence'])}).\n")
    return "\n".join(out)


# ----------------------------------------------------------------------------------- figures


def figures(summary, scale, figdir=None) -> dict:
    plt = mpl()
    rows = summary["points"]
    rs = sorted({x["r"] for x in rows})
    colors = dict(zip(rs, plt.cm.viridis(np.linspace(0, 0.9, len(rs)))))
    fig, axes = plt.subplots(2, 4, figsize=(14, 6.5))
    for ax, (q, label, _) in zip(axes.flat, QUANTITIES):
        for r in rs:
            xs = sorted((x for x in rows if x["r"] == r), key=lambda x: x["L"])
            inv = [1.0 / x["L"] for x in xs]
            ax.errorbar(inv, [x[q][0] for x in xs], [x[q][1] for x in xs], fmt="o-", ms=4, capsize=3,
                        color=colors[r], label=f"r = {r:g}")
        ax.set_xlabel("1 / L")
        ax.set_ylabel(label)
        ax.set_xlim(0, None)
    axes.flat[0].legend(fontsize=7)
    st = summary["study"]
    fig.suptitle(f"Finite-size study: L x (L - 1), k = {st['k']:g}, v_s = {st['vs']:g} (error bars: standard errors)",
                 fontsize=10)
    fig.tight_layout()
    main = save_figure(fig, figure_path("size_study", scale, figdir))

    fig, axes = plt.subplots(1, len(RATIO_QUANTITIES), figsize=(9, 3.8))
    for ax, q in zip(np.atleast_1d(axes), RATIO_QUANTITIES):
        for r in sorted({x["r"] for x in summary["ratios"]}):
            xs = sorted((x for x in summary["ratios"] if x["r"] == r and x["quantity"] == q), key=lambda x: x["L"])
            ax.errorbar([1.0 / x["L"] for x in xs], [x["ratio"][0] for x in xs], [x["ratio"][1] for x in xs],
                        fmt="o-", ms=4, capsize=3, color=colors.get(r), label=f"r = {r:g}")
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("1 / L")
        ax.set_ylabel(f"{q}(r) / {q}(0)")
        ax.set_xlim(0, None)
        ax.legend(fontsize=7)
    fig.suptitle("Improvement by disorder against 1 / L", fontsize=10)
    fig.tight_layout()
    ratios_path = save_figure(fig, figure_path("size_study_ratios", scale, figdir))
    return {"size_study": main, "size_study_ratios": ratios_path}


def run(scale, out, figdir=None, progress=True, finished_only=False, study=None, **options):
    """Run the study's points (or, with ``finished_only``, only summarise those written), then
    write the summary, the report and the figures."""
    study = study or make_study(scale, **options)
    pts = points(scale, study)
    results = run_sweep(pts, out, progress, finished_only)
    for p, rf in zip(pts, results):
        if rf is not None and rf.n_samples != p.n_samples:
            raise SystemExit(f"size study: {point_path(out, p)} holds {rf.n_samples} samples, this study asks "
                             f"{p.n_samples}: move it away or pass another --data")
    if not any(rf is not None for rf in results):
        raise SystemExit("size study: no finished point to summarise")
    summary = summarise(pts, results, scale, study, out)
    d = data_dir(out, scale)
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary_size_study.json").write_text(json.dumps(summary, indent=1))
    (d / "report_size_study.md").write_text(report(summary))
    return figures(summary, scale, figdir), summary
