"""Two studies by forward-mode derivatives through whole fracture runs (issue 11, part 3).

1. **Stand-in fit.** The uniform lattice (every spring k_eff, threshold thr_eff; same 51 x 50
   lattice with its crack, v_s = 1e-3) whose stress-strain curve up to the peak best matches the
   *mean* stress-strain curve up to the peak of a disordered ensemble (k = 10; r = 0.1 and 0.4,
   30 samples: the samples of ``experiments/sigma_r.py``'s points, reused from its files when
   they exist, so the ensembles are those of the report's section 4).

   Target: every sample's curve is interpolated (linearly, in strain) onto a fine strain grid
   (which holds every recorded strain, so the mean curve's peak is exact) and averaged; the
   peak of that mean curve is (eps_p, sigma_p). Loss: at the N strains e_i = eps_p i / N,
   i = 1..N, the residuals rho_i = (sigma_u(e_i) - <sigma>(e_i)) / sigma_p, and two more for the
   peak, (sigma_max_u - sigma_p) / sigma_p and (eps_max_u - eps_p) / eps_p (without them the
   threshold is not identified whenever the uniform lattice's first cut lies beyond eps_p);
   L = mean of the N + 2 squares / 2. Reported: the curve's relative RMS residual
   sqrt(mean rho_i^2) and the two peak mismatches.
   sigma_u(e) is the uniform lattice's recorded curve (``Result.curve_eps``,
   ``curve_sigma``) interpolated linearly; both arrays are differentiated by one ``jax.jvp``
   per direction, vmapped (the C engine carries the two directions, d/d log k_eff and
   d/d log thr_eff, in one run), and the interpolation's derivative is taken on the host with
   the bracket held fixed (recorded strains have non-zero tangents: adaptive steps end near,
   not on, the recording marks, so the formula carries d eps_j as well as d sigma_j).
   Optimiser: Levenberg-Marquardt on (log k_eff, log thr_eff), each trial accepted only if the
   measured loss falls (the loss is piecewise smooth: the cut order is held fixed by the
   derivative but not by the run), starting from EMT's k* (``jf.emt_k_star``) and threshold 1.
   Uncertainty: bootstrap over the ensemble's samples (resampled mean curve, its own peak and
   grid): every resample is propagated through the Gauss-Newton map at the optimum
   (d theta = -(J^T J)^-1 J^T rho_b: linearised), and the first few are refitted in full
   (warm-started LM) to check the linearisation. Also run: the EMT stand-in (k*, 1) and the
   fitted one to disconnection (their sigma_max and E_s against the ensemble's), and the
   threshold that gives a uniform lattice of k* the ensemble's <sigma_max> (Newton on
   d sigma_max / d thr).

2. **Design study.** The hard constant k = k1 (r = 0.1, threshold 1, v_s = 1e-3) that maximises
   the ensemble's mean sigma_max, by gradient ascent in log k with the pathwise ensemble
   sensitivity (``run_ensemble(tangents={"k1": for_parameter("k1", soft, k)})``). The
   disorder masks are fixed: those of the k = 10 point of ``experiments/k_dependence.py``
   (so the objective at k = 10 is that grid point). Steps: d log k = clip(eta * s, +-Delta),
   s = d log<sigma_max> / d log k from the pathwise mean; a trial is accepted only if the
   measured <sigma_max> rises, else Delta is halved; stop when an accepted step is shorter than
   delta_min (converged), when Delta < delta_min, or after the iterations. Runs stop at max_strain = 3 * 0.6 / Y_EMT(k) (sigma_max only needs the run past
   the peak; checked per sample: the stress at the end must be below 0.9 sigma_max). At the
   optimum: the pathwise mean derivative against a central finite difference of the ensemble
   mean with a 5% step (and per sample: how many samples keep their cut sequence to the peak),
   and the same masks at the grid's peak (k = 10): a paired comparison with the optimum.
   The grid (section 10 of the report, independent disorder per k) is drawn from its files if
   they are in the data directory, else from the table below (GRID_K).

Data: ``<data>/<scale>/gradient_studies/`` (``standin_r<r>.h5``, ``design_k<k>.h5`` per ensemble
evaluation (skipped on a rerun), ``design.h5``), summary ``summary_gradient_studies.json``;
figures ``gradient_standin.png``, ``gradient_design.png``. ``python -m experiments gradient_studies``
(the defaults below), or ``python -m experiments.gradient_studies [--quick] [--samples N]
[--design-samples N] ...`` for other sizes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from ._common import FULL, METHODS, QUICK, ROOT, Point, data_dir, figure_path, mean_se, method_options, mpl, save_figure

K_TARGET = 10.0

#: <sigma_max>(k) at r = 0.1 of ``experiments/k_dependence.py`` (the report's section 10, 30
#: samples per k, independent disorder per k; the recommended method gives the same digits,
#: section 14): k -> (mean, standard error). Used when the k sweep's files are not on disk.
GRID_K = {1.0: (0.3807, 0.0), 1.5: (0.409, 0.0046), 2.0: (0.4843, 0.0097), 3.0: (0.4967, 0.0093),
          5.0: (0.5434, 0.011), 7.5: (0.5449, 0.0088), 10.0: (0.5564, 0.0055), 15.0: (0.5248, 0.0059),
          20.0: (0.4914, 0.0051), 30.0: (0.4552, 0.0058), 50.0: (0.4124, 0.0045)}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of the two studies (the defaults: the full run reported)."""

    r_fit: tuple = (0.1, 0.4)
    samples: int | None = None  # of the targets (None: the scale's, 30)
    grid_points: int = 40  # N strains of the loss
    fit_iterations: int = 25
    bootstrap: int = 200  # linearised resamples
    refits: int = 4  # of which refitted in full
    design_samples: int = 30
    k0: float = 3.0
    design_iterations: int = 7  # ensemble evaluations of the ascent (the start included)
    eta: float = 2.0
    delta0: float = 0.4  # first trust radius in log k
    delta_min: float = 0.04
    fd_rel: float = 0.05


QUICK_SETTINGS = Settings(r_fit=(0.1,), grid_points=20, fit_iterations=8, bootstrap=20, refits=1,
                          design_samples=3, design_iterations=2, k0=5.0)


def method(scale) -> dict:
    return dict(METHODS[scale.method])


def study_dir(out: Path, scale) -> Path:
    d = data_dir(out, scale) / "gradient_studies"
    d.mkdir(parents=True, exist_ok=True)
    return d


# ---------------------------------------------------------------------------------------------
# Curves and their tangents


def interp_with_tangent(e, xp, fp, dxp, dfp):
    """Linear interpolation of the curve (xp, fp) at strains ``e`` and its derivative along the
    directions of dxp, dfp (n, m), the bracket held fixed. xp non-decreasing; beyond the last
    point the last value (a run that ended before e)."""
    e = np.asarray(e, float)
    n = len(xp)
    j = np.clip(np.searchsorted(xp, e, side="right") - 1, 0, n - 2)
    end = e >= xp[-1]
    h = np.where(end, 1.0, xp[j + 1] - xp[j])  # (past the end: the last value, below)
    w = (e - xp[j]) / h
    f = fp[j] + w * (fp[j + 1] - fp[j])
    dw = (-dxp[j] - w[:, None] * (dxp[j + 1] - dxp[j])) / h[:, None]
    df = dfp[j] + w[:, None] * (dfp[j + 1] - dfp[j]) + dw * (fp[j + 1] - fp[j])[:, None]
    f = np.where(end, fp[-1], f)
    df = np.where(end[:, None], dfp[-1], df)
    return f, df


def uniform_run(theta, lattice, vs, scale, max_strain=2.0, tangents=True):
    """One run of the uniform lattice k = exp(theta[0]), threshold exp(theta[1]).

    Returns dict: eps, sigma (the recorded curve, trimmed), sigma_max, eps_max, E_s, eps_end and,
    with ``tangents``, d_<name> (..., 2): the derivatives along d log k and d log thr, from one
    engine run carrying both directions."""
    import jax
    import jax.numpy as jnp

    import jaxfrac as jf

    opts = dict(method(scale), vs=vs, max_strain=max_strain)
    ones = jnp.ones(lattice.n_springs)

    def f(th):
        r = jf.simulate(jnp.exp(th[0]) * ones, lattice, threshold=jnp.exp(th[1]), **opts)
        return dict(eps=r.curve_eps, sigma=r.curve_sigma, sigma_max=r.sigma_max, eps_max=r.eps_max, E_s=r.E_s,
                    eps_end=r.eps_end)

    th = jnp.asarray(theta, jnp.float64)
    if tangents:
        p, t = jax.vmap(lambda v: jax.jvp(f, (th,), (v,)))(jnp.eye(2))
        p = {k: np.asarray(v)[0] for k, v in p.items()}
        t = {k: np.moveaxis(np.asarray(v), 0, -1) for k, v in t.items()}
    else:
        p, t = {k: np.asarray(v) for k, v in f(th).items()}, None
    n = int(np.sum(~np.isnan(p["eps"])))
    out = {k: (v[:n] if k in ("eps", "sigma") else float(v)) for k, v in p.items()}
    if t is not None:
        out.update({f"d_{k}": (v[:n] if k in ("eps", "sigma") else v) for k, v in t.items()})
    return out


def mean_curve(curves, e):
    """Per-sample curves (list of (eps, sigma)) interpolated at strains e: (S, len(e))."""
    return np.stack([np.interp(e, x, y, right=y[-1]) for x, y in curves])


@dataclasses.dataclass
class Target:
    """The mean curve of an ensemble: per-sample values on a fine grid, and the loss grid."""

    fine: np.ndarray  # strains of the fine grid
    per_sample: np.ndarray  # (S, len(fine))
    n: int  # loss grid points

    def of(self, idx=None):
        """(grid e_i, target <sigma>(e_i), eps_p, sigma_p) of the samples idx (all by default)."""
        ps = self.per_sample if idx is None else self.per_sample[idx]
        m = ps.mean(0)
        j = int(np.argmax(m))
        eps_p, sig_p = float(self.fine[j]), float(m[j])
        grid = eps_p * np.arange(1, self.n + 1) / self.n
        y = np.interp(grid, self.fine, m)
        return grid, y, eps_p, sig_p


def make_target(curves, n, eps_hi, n_fine=2001) -> Target:
    """The fine grid: n_fine strains to eps_hi and every recorded strain of every sample below it
    (the mean of piecewise-linear curves peaks at one of their points: the peak is exact)."""
    pts = [np.linspace(0.0, eps_hi, n_fine)] + [x[x < eps_hi] for x, _ in curves]
    fine = np.unique(np.concatenate(pts))
    return Target(fine, mean_curve(curves, fine), n)


def residuals(run, grid, y, sig_p, eps_p):
    """The residual vector and its Jacobian (N + 2, 2) of a uniform run against a target: the
    curve at the N strains of the grid, rho_i = (sigma_u(e_i) - <sigma>(e_i)) / sigma_p, then the
    peak, (sigma_max_u - sigma_p) / sigma_p and (eps_max_u - eps_p) / eps_p. (The peak terms fix
    the threshold where the curve alone does not: a uniform run whose first cut lies beyond the
    grid has a curve on the grid independent of its threshold.)"""
    f, df = interp_with_tangent(grid, run["eps"], run["sigma"], run["d_eps"], run["d_sigma"])
    rho = np.concatenate([(f - y) / sig_p, [(run["sigma_max"] - sig_p) / sig_p, (run["eps_max"] - eps_p) / eps_p]])
    J = np.concatenate([df / sig_p, run["d_sigma_max"][None] / sig_p, run["d_eps_max"][None] / eps_p])
    return rho, J


def curve_rms(rho):
    """The relative RMS residual of the curve part of a residual vector."""
    return float(np.sqrt(np.mean(rho[:-2] ** 2)))


def lm_fit(evaluate, theta0, iterations, lam=1e-2, tol=1e-7, step_tol=1e-5, log=None):
    """Levenberg-Marquardt with acceptance by the measured loss. ``evaluate(theta)`` ->
    (rho, J). Returns (theta, rho, J, trace): trace rows (theta0, theta1, loss, accepted, lambda)."""
    th = np.asarray(theta0, float)
    rho, J = evaluate(th)
    loss = 0.5 * np.mean(rho**2)
    trace = [(*th, loss, True, lam)]
    for _ in range(iterations):
        A, g = J.T @ J / len(rho), J.T @ rho / len(rho)
        step = -np.linalg.solve(A + lam * np.diag(np.diag(A)) + 1e-12 * np.trace(A) * np.eye(len(th)), g)
        trial = th + step
        r2, J2 = evaluate(trial)
        l2 = 0.5 * np.mean(r2**2)
        ok = bool(np.isfinite(l2) and l2 < loss)
        trace.append((*trial, l2, ok, lam))
        if log:
            log(f"  LM: log k {trial[0]:.5f}, log thr {trial[1]:.5f}, loss {l2:.3e} {'accept' if ok else 'reject'}"
                f" (lambda {lam:.2g})")
        if ok:
            rel = (loss - l2) / loss
            th, rho, J, loss = trial, r2, J2, l2
            lam = max(lam / 3, 1e-7)
            if rel < tol or np.max(np.abs(step)) < step_tol:
                break
        else:  # a step this short that does not lower the loss: at its floor (piecewise smooth)
            lam *= 4
            if lam > 1e6 or np.max(np.abs(step)) < step_tol:
                break
    return th, rho, J, np.array(trace, float)


def _newton_threshold(k, sigma_target, lattice, vs, scale, iters=4):
    """Threshold at which the uniform lattice of constant k has sigma_max = sigma_target."""
    lt = 0.0
    for _ in range(iters):
        run = uniform_run([np.log(k), lt], lattice, vs, scale)
        g = run["d_sigma_max"][1]
        lt += (sigma_target - run["sigma_max"]) / g
        if abs(sigma_target - run["sigma_max"]) < 1e-8 * sigma_target:
            break
    return float(np.exp(lt)), run


def target_point(r, scale, samples=None):
    """The point of the sigma_r sweep at (r, k = 10) (its seed and options), with ``samples``."""
    from . import sigma_r

    for p in sigma_r.points(scale):
        if p.r == r and p.k == K_TARGET:
            return dataclasses.replace(p, samples=samples)
    return Point("sigma_r", r, K_TARGET, scale, samples=samples, snapshot_stresses=(0.38,),
                 snapshot_strains=(0.035,))


class _Prefix:
    """The first n samples of a results file (a shorter ensemble is a prefix of a longer one)."""

    def __init__(self, rf, n):
        self.rf, self.n_samples, self.lattice = rf, n, rf.lattice

    def __getitem__(self, name):
        return self.rf[name][: self.n_samples]

    def curve(self, i):
        return self.rf.curve(i)


def target_ensemble(r, scale, samples, out: Path, progress=True):
    """The target ensemble: the sigma_r sweep's file if it is on disk (its first ``samples``),
    else the same samples run here and written to the study's directory."""
    import jaxfrac as jf
    from jaxfrac import io

    from . import _common
    from ._common import checkpoint_path, point_attrs, point_options, point_path, spring_constants

    p = target_point(r, scale, samples)
    shared = point_path(out, p)
    if shared.exists():
        rf = _common.check_method(io.read_results(shared), scale, shared)  # never another method's ensemble
        if rf.n_samples >= p.n_samples:
            return _Prefix(rf, p.n_samples), p, str(shared)
    path = study_dir(out, scale) / f"target_r{r:g}_k{K_TARGET:g}_S{p.n_samples}.h5"
    if not path.exists():
        lattice = jf.Lattice(*p.shape, crack=p.crack)
        t0 = time.perf_counter()
        res = jf.run_ensemble(spring_constants(p, lattice), lattice, progress=progress,
                              checkpoint=checkpoint_path(path), stop=_common.STOP, **point_options(p))
        io.write_results(path, res, lattice, dict(point_attrs(p), wall_seconds=time.perf_counter() - t0))
    return _common.check_method(io.read_results(path), scale, path), p, str(path)


def energy_to(eps, sigma, e_stop, lattice):
    """H0 W0 int_0^e_stop sigma d eps of a recorded curve (trapezoid)."""
    m = eps <= e_stop
    x = np.append(eps[m], e_stop)
    y = np.append(sigma[m], np.interp(e_stop, eps, sigma))
    return float(lattice.H0 * lattice.W0 * np.trapezoid(y, x))


def standin(r, scale, st: Settings, out: Path, progress=True) -> Path:
    """Fit the uniform stand-in of the (r, k = 10) ensemble; writes standin_r<r>.h5."""
    import jaxfrac as jf
    from jaxfrac import io

    path = study_dir(out, scale) / f"standin_r{r:g}.h5"
    if path.exists():
        return path
    log = (lambda s: sys.stderr.write(f"[gradient_studies] {s}\n")) if progress else None
    t0 = time.perf_counter()
    rf, p, source = target_ensemble(r, scale, st.samples, out, progress)
    lattice = rf.lattice
    S = rf.n_samples
    curves = [rf.curve(i) for i in range(S)]
    eps_hi = 2.0 * float(np.max(rf["eps_max"]))
    tgt = make_target(curves, st.grid_points, eps_hi)
    grid, y, eps_p, sig_p = tgt.of()
    vs = p.wall_speed
    ms = 1.6 * eps_p
    t_target = time.perf_counter() - t0
    k_star = float(jf.emt_k_star(r, K_TARGET, 1.0))
    n_runs = [0]

    def evaluate(th, grid=grid, y=y, sig_p=sig_p, eps_p=eps_p):
        n_runs[0] += 1
        run = uniform_run(th, lattice, vs, scale, max_strain=ms)
        return residuals(run, grid, y, sig_p, eps_p)

    if log:
        log(f"stand-in r = {r:g}: target {S} samples, mean curve's peak {sig_p:.4f} at eps {eps_p:.4f}; "
            f"start k* = {k_star:.4f}, thr 1")
    t1 = time.perf_counter()
    th0 = np.array([np.log(k_star), 0.0])
    th, rho, J, trace = lm_fit(evaluate, th0, st.fit_iterations, log=log)
    t_fit = time.perf_counter() - t1
    A = J.T @ J
    # bootstrap: linearised (Gauss-Newton map at the optimum) and a few full refits
    rng = np.random.default_rng(12345)
    best = uniform_run(th, lattice, vs, scale, max_strain=ms)
    boot_lin, boot_full, boot_peak = [], [], []
    t2 = time.perf_counter()
    for b in range(st.bootstrap):
        idx = rng.integers(0, S, S)
        gb, yb, ep_b, sp_b = tgt.of(idx)
        boot_peak.append((ep_b, sp_b))
        rb, Jb = residuals(best, gb, yb, sp_b, ep_b)
        boot_lin.append(th - np.linalg.solve(Jb.T @ Jb, Jb.T @ rb))
        if b < st.refits:
            thb, *_ = lm_fit(lambda t, gb=gb, yb=yb, sp_b=sp_b, ep_b=ep_b: evaluate(t, gb, yb, sp_b, ep_b), boot_lin[-1],
                             max(3, st.fit_iterations // 3))
            boot_full.append(thb)
    t_boot = time.perf_counter() - t2
    boot_lin, boot_full, boot_peak = np.array(boot_lin), np.array(boot_full).reshape(-1, 2), np.array(boot_peak)
    # full runs to disconnection: the fitted and the EMT stand-in, and the threshold that gives
    # k* the ensemble's <sigma_max>
    fitted = uniform_run(th, lattice, vs, scale)
    emt = uniform_run(th0, lattice, vs, scale)
    thr_match, _ = _newton_threshold(k_star, float(np.mean(rf["sigma_max"])), lattice, vs, scale)
    rho_emt = residuals(emt, grid, y, sig_p, eps_p)[0]
    with io.atomic_h5(path, "jaxfrac-gradient-standin", 1) as f:
        f["fine_eps"], f["per_sample"] = tgt.fine, tgt.per_sample
        f["grid"], f["target"] = grid, y
        f["theta"], f["theta0"], f["trace"] = th, th0, trace
        f["residual"], f["jacobian"] = rho, J
        f["residual_emt"] = rho_emt
        f["boot_linear"], f["boot_full"], f["boot_peak"] = boot_lin, boot_full, boot_peak
        f["boot_full_linear"] = boot_lin[: len(boot_full)]
        for name, run in (("fitted", fitted), ("emt", emt)):
            f[f"{name}_eps"], f[f"{name}_sigma"] = run["eps"], run["sigma"]
        for n in ("sigma_max", "eps_max", "E_s", "E_r", "n_cut", "eps_end"):
            f[f"ens_{n}"] = np.asarray(rf[n])
        f.attrs.update(dict(
            r=r, k=K_TARGET, samples=S, seed=p.seed, target_file=Path(source).name, vs=vs, cols=lattice.cols, rows=lattice.rows,
            scale=scale.name, method=method_options(scale), eps_p=eps_p, sigma_p=sig_p, k_star=k_star,
            k_eff=float(np.exp(th[0])), thr_eff=float(np.exp(th[1])), rms=curve_rms(rho), peak_rel_sigma=float(rho[-2]), peak_rel_eps=float(rho[-1]),
            rms_emt=curve_rms(rho_emt), emt_peak_rel_sigma=float(rho_emt[-2]), emt_peak_rel_eps=float(rho_emt[-1]), gauss_newton_cov_unscaled=json.dumps((np.linalg.inv(A)).tolist()),
            fit_runs=n_runs[0], max_strain_fit=ms,
            fitted_sigma_max=fitted["sigma_max"], fitted_eps_max=fitted["eps_max"], fitted_E_s=fitted["E_s"],
            emt_sigma_max=emt["sigma_max"], emt_eps_max=emt["eps_max"], emt_E_s=emt["E_s"],
            thr_match_sigma_max=thr_match,
            E_s_to_peak_ens=float(np.mean([energy_to(x, s, eps_p, lattice) for x, s in curves])),
            E_s_to_peak_fitted=energy_to(fitted["eps"], fitted["sigma"], eps_p, lattice),
            E_s_to_peak_emt=energy_to(emt["eps"], emt["sigma"], eps_p, lattice),
            seconds_target=t_target, seconds_fit=t_fit, seconds_bootstrap=t_boot,
            seconds=time.perf_counter() - t0))
    if log:
        log(f"stand-in r = {r:g}: k_eff {np.exp(th[0]):.4f}, thr_eff {np.exp(th[1]):.4f}, curve rms "
            f"{curve_rms(rho):.4f} ({time.perf_counter() - t0:.0f} s)")
    return path


def summarise_standin(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
        lin, full = np.exp(f["boot_linear"][()]), np.exp(f["boot_full"][()])
        full_lin = np.exp(f["boot_full_linear"][()])
        ens = {n: mean_se(f[f"ens_{n}"][()]) for n in ("sigma_max", "eps_max", "E_s", "E_r", "n_cut")}
        trace = f["trace"][()]
        peaks = f["boot_peak"][()]
    out = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in a.items() if k != "gauss_newton_cov_unscaled"}
    q = lambda x: [float(np.percentile(x, 16)), float(np.percentile(x, 84))]  # noqa: E731
    out.update(
        k_eff_boot_sd=float(lin[:, 0].std(ddof=1)), thr_eff_boot_sd=float(lin[:, 1].std(ddof=1)),
        k_eff_boot_16_84=q(lin[:, 0]), thr_eff_boot_16_84=q(lin[:, 1]),
        corr_k_thr=float(np.corrcoef(np.log(lin).T)[0, 1]),
        refit_vs_linear_max_rel=(float(np.max(np.abs(full / full_lin - 1))) if len(full) else None),
        refits=full.tolist(), eps_p_boot_sd=float(peaks[:, 0].std(ddof=1)), sigma_p_boot_sd=float(peaks[:, 1].std(ddof=1)),
        ensemble=ens, iterations=int(len(trace) - 1), accepted=int(trace[1:, 3].sum()),
        loss_trace=trace[:, 2].tolist())
    return out


# ---------------------------------------------------------------------------------------------
# The design study


def design_masks(scale, samples):
    import jaxfrac as jf
    from jaxfrac.physics.disorder import ensemble_soft

    p = Point("k", 0.1, K_TARGET, scale)
    L = jf.Lattice(scale.cols, scale.rows)
    return ensemble_soft(p.seed, L, 0.1, samples), L, p.seed


def design_max_strain(k, r=0.1):
    import jaxfrac as jf

    y = 2.0 * float(jf.emt_k_star(r, k, 1.0)) / np.sqrt(3.0)
    return 3.0 * 0.6 / y


def design_eval(k1, soft, lattice, scale, path: Path | None = None, tangent=True, progress=False,
                max_strain=None):
    """<sigma_max> of the fixed masks at hard constant k1: dict with per-sample sigma_max, eps_max,
    the pathwise d sigma_max / d k1 (with ``tangent``), the cut sequences, and safety checks.
    Cached in ``path`` (written with the sensitivities)."""
    import jaxfrac as jf
    from jaxfrac import io
    from jaxfrac.run import sensitivities as _sensitivity

    from . import _common
    from .k_dependence import dt_for

    if path is not None and path.exists():
        rf = _common.check_method(io.read_results(path), scale, path)
    else:
        k = np.where(soft, 1.0, float(k1))
        ms = design_max_strain(k1) if max_strain is None else max_strain
        kw = dict(method(scale), vs=scale.vs, dt=dt_for(k1), max_strain=ms)
        t0 = time.perf_counter()
        ck = None if path is None else Path(str(path) + ".ckpt")
        if tangent:
            res, d = jf.run_ensemble(k, lattice, tangents={"k1": _sensitivity.for_parameter("k1", soft, k)},
                                     progress=progress, checkpoint=ck, stop=_common.STOP, **kw)
        else:
            res, d = jf.run_ensemble(k, lattice, progress=progress, checkpoint=ck, stop=_common.STOP, **kw), None
        if path is None:
            return _design_dict(res, d, time.perf_counter() - t0)
        io.write_results(path, res, lattice, dict(k1=float(k1), k2=1.0, r=0.1, sweep="gradient_design",
                                                  wall_seconds=time.perf_counter() - t0, max_strain=ms,
                                                  method_options=method_options(scale)),
                         sensitivities=d)
        rf = io.read_results(path)
    return _design_dict(rf, None, rf.attrs.get("wall_seconds", np.nan))


def _design_dict(r, d, seconds):
    get = (lambda n: np.asarray(r[n])) if not hasattr(r, "sigma_max") else (lambda n: np.asarray(getattr(r, n)))
    out = dict(sigma_max=get("sigma_max"), eps_max=get("eps_max"), seconds=float(seconds))
    bs, be = get("break_spring"), get("break_eps")
    out["cuts_to_peak"] = [tuple(bs[i][(bs[i] >= 0) & (be[i] <= out["eps_max"][i])]) for i in range(len(bs))]
    if d is not None:
        out["dsigma_dk1"] = np.asarray(d["k1"]["sigma_max"])
    elif not hasattr(r, "sigma_max") and "d/k1/sigma_max" in r:
        out["dsigma_dk1"] = np.asarray(r["d/k1/sigma_max"])
    # the run stopped at max_strain: its stress there must be well below the peak
    eps, sig = (get("eps"), get("sigma")) if not hasattr(r, "sigma_max") else (np.asarray(r.curve_eps),
                                                                                 np.asarray(r.curve_sigma))
    n = get("n_curve")
    last = np.array([sig[i, n[i] - 1] for i in range(len(n))])
    out["end_over_peak"] = last / out["sigma_max"]
    return out


def ascend(soft, lattice, scale, st: Settings, out: Path | None, progress=True, evaluate=None):
    """Gradient ascent of <sigma_max> in log k (pathwise proposals, acceptance by the measured
    objective). Returns the list of evaluations (dict: k, F, F_se, G, G_se, accepted, delta)."""
    log = (lambda s: sys.stderr.write(f"[gradient_studies] {s}\n")) if progress else None

    def path_for(k):
        return None if out is None else study_dir(out, scale) / f"design_k{k:g}_S{soft.shape[0]}.h5"

    evaluate = evaluate or (lambda k: design_eval(k, soft, lattice, scale, path_for(k), progress=False))

    def row(k, ev):
        F, F_se = mean_se(ev["sigma_max"])
        G, G_se = mean_se(ev["dsigma_dk1"])
        return dict(k=float(k), F=F, F_se=F_se, G=G, G_se=G_se, slope_log=float(k * G / F),
                    end_over_peak_max=float(np.max(ev["end_over_peak"])), seconds=ev["seconds"])

    k = round(float(st.k0), 3)
    cur = row(k, evaluate(k))
    cur.update(accepted=True, delta=st.delta0)
    rows = [cur]
    delta = st.delta0
    if log:
        log(f"design: k {k:g}: <sigma_max> {cur['F']:.4f} +- {cur['F_se']:.4f}, <d/dk1> {cur['G']:.5f} +- "
            f"{cur['G_se']:.5f}")
    while len(rows) < st.design_iterations and delta >= st.delta_min:
        step = float(np.clip(st.eta * cur["slope_log"], -delta, delta))
        k_new = round(cur["k"] * float(np.exp(step)), 3)
        new = row(k_new, evaluate(k_new))
        ok = new["F"] > cur["F"]
        new.update(accepted=ok, delta=delta, step=step)
        rows.append(new)
        if log:
            log(f"design: k {k_new:g}: <sigma_max> {new['F']:.4f} +- {new['F_se']:.4f}, <d/dk1> {new['G']:.5f} +- "
                f"{new['G_se']:.5f} ({'accept' if ok else 'reject'}, step {step:+.3f}, {new['seconds']:.0f} s)")
        if ok:
            cur = new
            if abs(step) < st.delta_min:  # converged: the pathwise slope is (nearly) zero here
                break
        else:
            delta /= 2
    return rows


def slope_check(k, soft, lattice, scale, st: Settings, out: Path | None, ev0=None):
    """Mean pathwise derivative at k against the central difference of the ensemble mean with a
    step fd_rel * k; per sample, whether the cut sequence to the peak survives both steps."""
    def p(kk):
        return None if out is None else study_dir(out, scale) / f"design_fd_k{kk:g}_S{soft.shape[0]}.h5"

    h = st.fd_rel * k
    ev0 = ev0 or design_eval(k, soft, lattice, scale, p(k))
    lo = design_eval(k - h, soft, lattice, scale, p(k - h), tangent=False)
    hi = design_eval(k + h, soft, lattice, scale, p(k + h), tangent=False)
    fd = (hi["sigma_max"] - lo["sigma_max"]) / (2 * h)
    same = [a == b == c for a, b, c in zip(lo["cuts_to_peak"], ev0["cuts_to_peak"], hi["cuts_to_peak"])]
    same = np.array(same)
    path = ev0["dsigma_dk1"]
    res = dict(k=float(k), h=float(h), pathwise=mean_se(path), fd=mean_se(fd),
               diff=mean_se(fd - path), same_cuts=int(same.sum()), samples=len(same),
               pathwise_same=mean_se(path[same]) if same.sum() > 1 else None,
               fd_same=mean_se(fd[same]) if same.sum() > 1 else None,
               fd_changed=mean_se(fd[~same]) if (~same).sum() > 1 else None,
               pathwise_changed=mean_se(path[~same]) if (~same).sum() > 1 else None,
               F_lo=mean_se(lo["sigma_max"]), F_hi=mean_se(hi["sigma_max"]), F0=mean_se(ev0["sigma_max"]))
    return res, dict(fd=fd, path=path, same=same)


def grid_values(out: Path, scale) -> dict:
    """The k sweep's <sigma_max>(k) at r = 0.1: from its files if present, else GRID_K."""
    from jaxfrac import io

    from ._common import check_method, point_path
    from .k_dependence import dt_for

    got = {}
    for k in GRID_K:
        pth = point_path(out, Point("k", 0.1, k, scale, dt=dt_for(k), samples=1 if k == 1.0 else None))
        if pth.exists():
            got[k] = mean_se(check_method(io.read_results(pth), scale, pth)["sigma_max"])
    if scale.name == "full" and len(got) < len(GRID_K):
        return {k: tuple(v) for k, v in GRID_K.items()}, "report section 10 (table)"
    return got, "files"


def design(scale, st: Settings, out: Path, progress=True) -> Path:
    from jaxfrac import io

    t0 = time.perf_counter()
    soft, lattice, seed = design_masks(scale, st.design_samples)
    cache = {}

    def evaluate(k):
        if k not in cache:
            cache[k] = design_eval(k, soft, lattice, scale,
                                   study_dir(out, scale) / f"design_k{k:g}_S{soft.shape[0]}.h5")
        return cache[k]

    rows = ascend(soft, lattice, scale, st, out, progress, evaluate=evaluate)
    best = max((x for x in rows if x["accepted"]), key=lambda x: x["F"])
    check, per = slope_check(best["k"], soft, lattice, scale, st, out, ev0=cache[best["k"]])
    # the grid's peak with the same masks: a paired comparison with the optimum
    kg = max(GRID_K, key=lambda k: GRID_K[k][0])
    ref = evaluate(kg)
    diff = cache[best["k"]]["sigma_max"] - ref["sigma_max"]
    paired = dict(k_grid_peak=kg, F=mean_se(ref["sigma_max"]), G=mean_se(ref["dsigma_dk1"]),
                  best_minus_grid_peak=mean_se(diff), best_higher=int((diff > 0).sum()), samples=len(diff))
    grid, source = grid_values(out, scale)
    path = study_dir(out, scale) / "design.h5"
    keys = ("k", "F", "F_se", "G", "G_se", "slope_log", "accepted", "delta", "end_over_peak_max", "seconds")
    with io.atomic_h5(path, "jaxfrac-gradient-design", 1) as f:
        for n in keys:
            f[f"iter_{n}"] = np.array([float(x.get(n, np.nan)) for x in rows])
        f["fd_per_sample"], f["path_per_sample"], f["same_cuts"] = per["fd"], per["path"], per["same"]
        f["grid_k"] = np.array(list(grid))
        f["grid_sigma_max"] = np.array([v[0] for v in grid.values()]).reshape(-1)
        f["grid_se"] = np.array([v[1] for v in grid.values()]).reshape(-1)
        f.attrs.update(dict(r=0.1, samples=st.design_samples, seed=seed, vs=scale.vs, scale=scale.name,
                            cols=lattice.cols, rows=lattice.rows, method=method_options(scale), grid_source=source,
                            settings=json.dumps(dataclasses.asdict(st)), slope_check=json.dumps(check),
                            paired_grid_peak=json.dumps(paired),
                            k_best=best["k"], seconds=time.perf_counter() - t0))
    return path


def summarise_design(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
        it = {k[5:]: f[k][()].tolist() for k in f if k.startswith("iter_")}
        grid = dict(k=f["grid_k"][()].tolist(), sigma_max=f["grid_sigma_max"][()].tolist(), se=f["grid_se"][()].tolist())
    out = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in a.items()}
    out["slope_check"] = json.loads(out["slope_check"])
    out["paired_grid_peak"] = json.loads(out["paired_grid_peak"])
    out["settings"] = json.loads(out["settings"])
    out["iterates"] = [dict(zip(it, v)) for v in zip(*it.values())]
    out["grid"] = grid
    return out


# ---------------------------------------------------------------------------------------------
# Figures (from the files)


def plot_standin(paths: list[Path], fig_path: Path) -> Path:
    import h5py

    plt = mpl()
    fig, axes = plt.subplots(1, len(paths), figsize=(5.6 * len(paths), 4.4), squeeze=False)
    for ax, pth in zip(axes[0], paths):
        with h5py.File(pth, "r") as f:
            a = dict(f.attrs)
            e, ps = f["fine_eps"][()], f["per_sample"][()]
            m, se = ps.mean(0), ps.std(0, ddof=1) / np.sqrt(len(ps))
            sd = ps.std(0, ddof=1)
            ax.fill_between(e, m - sd, m + sd, color="C1", alpha=0.15, lw=0, label="ensemble: +-1 s.d. of the samples")
            ax.fill_between(e, m - 2 * se, m + 2 * se, color="C1", alpha=0.5, lw=0, label="mean +-2 s.e.")
            ax.plot(e, m, color="C1", lw=1.2, label=f"ensemble mean curve, r = {a['r']:g}, k = {a['k']:g} "
                                                     f"({a['samples']} samples)")
            ax.plot(f["fitted_eps"][()], f["fitted_sigma"][()], color="C0", lw=1.2,
                    label=f"uniform fit: k_eff = {a['k_eff']:.3f}, thr_eff = {a['thr_eff']:.3f}")
            ax.plot(f["emt_eps"][()], f["emt_sigma"][()], color="k", ls=":", lw=1.2,
                    label=f"uniform EMT: k* = {a['k_star']:.3f}, thr = 1")
            ax.plot(f["grid"][()], f["target"][()], "o", ms=2.5, color="C3", label="loss grid (target)")
            sm = f["ens_sigma_max"][()]
            ax.axhline(sm.mean(), color="C1", ls="--", lw=0.8, label=f"<sigma_max> = {sm.mean():.3f}")
            ax.set_xlim(0, 2.2 * a["eps_p"])
            ax.set_ylim(0, 1.15 * max(sm.max(), a["fitted_sigma_max"]))
        ax.set_xlabel("strain eps")
        ax.set_ylabel("stress sigma")
        ax.set_title(f"uniform stand-in for r = {a['r']:g}: rms residual {a['rms']:.3f} (EMT {a['rms_emt']:.3f})",
                     fontsize=9)
        ax.legend(fontsize=6.5, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, fig_path, dpi=110)


def plot_design(path: Path, fig_path: Path) -> Path:
    import h5py

    plt = mpl()
    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
        it = {k[5:]: f[k][()] for k in f if k.startswith("iter_")}
        gk, gm, gs = f["grid_k"][()], f["grid_sigma_max"][()], f["grid_se"][()]
    chk = json.loads(a["slope_check"])
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    ax.errorbar(gk, gm, gs, fmt="s-", color="0.5", ms=4, capsize=2, lw=0.8,
                label="grid: k sweep, independent disorder per k (report section 10)")
    k, F, Fse, G = it["k"], it["F"], it["F_se"], it["G"]
    acc = it["accepted"] > 0.5
    order = np.arange(len(k))
    ax.errorbar(k[acc], F[acc], Fse[acc], fmt="o", color="C0", ms=5, capsize=2,
                label=f"ascent iterates, accepted ({a['samples']} fixed masks)")
    if (~acc).any():
        ax.errorbar(k[~acc], F[~acc], Fse[~acc], fmt="x", color="C3", ms=6, capsize=2, label="rejected trials")
    def slope(k0, F0, G0, color):  # a short tangent segment: the mean pathwise slope at k0
        w = 0.12 * k0
        ax.plot([k0 - w, k0 + w], [F0 - G0 * w, F0 + G0 * w], color=color, lw=1.6)

    for i in order:
        slope(k[i], F[i], G[i], "C0" if acc[i] else "C3")
        ax.annotate(str(i), (k[i], F[i]), textcoords="offset points", xytext=(4, -11), fontsize=7)
    pg = json.loads(a["paired_grid_peak"])
    ax.errorbar([pg["k_grid_peak"]], [pg["F"][0]], [pg["F"][1]], fmt="D", color="C4", ms=5, capsize=2,
                label=f"same masks at the grid's peak k = {pg['k_grid_peak']:g}")
    slope(pg["k_grid_peak"], pg["F"][0], pg["G"][0], "C4")
    kb = chk["k"]
    ax.plot([kb - chk["h"], kb + chk["h"]], [chk["F_lo"][0], chk["F_hi"][0]], "^--", color="C2", ms=4, lw=1,
            label=f"k* +- 5%: FD slope {chk['fd'][0]:.4f} vs pathwise {chk['pathwise'][0]:.4f}")
    ax.set_xscale("log")
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    ax.xaxis.set_major_locator(FixedLocator([1, 1.5, 2, 3, 5, 7.5, 10, 15, 20, 30, 50]))
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("hard spring constant k (r = 0.1, threshold 1, v_s = 1e-3)")
    ax.set_ylabel("<sigma_max>")
    ax.set_title(f"design: max <sigma_max> over k, pathwise ascent from k = {k[0]:g}: best k = {a['k_best']:g}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="lower center")
    fig.tight_layout()
    return save_figure(fig, fig_path, dpi=110)


# ---------------------------------------------------------------------------------------------


def run(scale, out: Path, figdir: Path | None = None, progress: bool = True, settings: Settings | None = None):
    """Both studies (skipping ensemble files on disk), the summary and the figures."""
    st = settings or (QUICK_SETTINGS if scale.name == "quick" else Settings())
    t0 = time.perf_counter()
    paths = [standin(r, scale, st, out, progress) for r in st.r_fit]
    t1 = time.perf_counter()
    dpath = design(scale, st, out, progress)
    summary = dict(standin={f"r{r:g}": summarise_standin(p) for r, p in zip(st.r_fit, paths)},
                   design=summarise_design(dpath), settings=dataclasses.asdict(st),
                   seconds_standin=t1 - t0, seconds_design=time.perf_counter() - t1,
                   seconds=time.perf_counter() - t0)
    (data_dir(out, scale) / "summary_gradient_studies.json").write_text(json.dumps(summary, indent=1))
    figs = {"gradient_standin": plot_standin(paths, figure_path("gradient_standin", scale, figdir)),
            "gradient_design": plot_design(dpath, figure_path("gradient_design", scale, figdir))}
    return figs, summary


def main(argv=None) -> int:
    d = Settings()
    ap = argparse.ArgumentParser(prog="python -m experiments.gradient_studies", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data", default=str(ROOT / "results" / "experiments"))
    ap.add_argument("--figures", default=None)
    ap.add_argument("--samples", type=int, default=None, help="samples of the stand-in's target ensembles (30)")
    ap.add_argument("--r", default=None, help=f"comma-separated r of the stand-in fits ({','.join(map(str, d.r_fit))})")
    ap.add_argument("--grid-points", type=int, default=None)
    ap.add_argument("--fit-iterations", type=int, default=None)
    ap.add_argument("--bootstrap", type=int, default=None)
    ap.add_argument("--refits", type=int, default=None)
    ap.add_argument("--design-samples", type=int, default=None)
    ap.add_argument("--k0", type=float, default=None)
    ap.add_argument("--design-iterations", type=int, default=None)
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    import jaxfrac as jf

    jf.enable_x64()
    scale = QUICK if a.quick else FULL
    st = QUICK_SETTINGS if a.quick else Settings()
    over = {k: v for k, v in dict(samples=a.samples, grid_points=a.grid_points, fit_iterations=a.fit_iterations, bootstrap=a.bootstrap,
                                  refits=a.refits, design_samples=a.design_samples, k0=a.k0,
                                  design_iterations=a.design_iterations).items() if v is not None}
    if a.r:
        over["r_fit"] = tuple(float(x) for x in a.r.split(","))
    st = dataclasses.replace(st, **over)
    t = time.perf_counter()
    figs, _ = run(scale, Path(a.data), a.figures, progress=not a.quiet, settings=st)
    for f in figs.values():
        print(f"gradient_studies: {f}")
    print(f"gradient_studies: {time.perf_counter() - t:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
