"""Effective-medium fits by gradient descent to the exact static Young's modulus (issue 11, part 3).

Data. For every k = k1 in K_VALUES (k2 = 1) and r in R_VALUES (0 ... 1, step 0.05), 30 disorder
samples of the uncracked 51 x 50 lattice (the seeds and draws of the experiments,
``Point("emt_fit", r, k).seed`` and ``jf.ensemble_spring_constants``), with compressible walls
(MODEL.md's Young's-modulus scene, ``static_response``'s default and ``experiments/youngs.py``'s
choice). Per sample, one ``jax.value_and_grad`` through ``jf.static_response`` gives Y (units
k2 / lattice spacing, i.e. k2 = 1) and dY/dk_i for every spring; we keep Y, the Poisson ratio and
the sums of dY/dk_i over the hard and over the soft springs (dimensionless): by the chain rule
through k_i = k1 or k2 they are the sample's dY/dk1 and dY/dk2. One HDF5 file per k
(``<data>/<scale>/emt_fit/static_k<k>.h5``, skipped on a rerun).

Models. The generalised effective-medium equation (McLachlan's form, with exponent t):

    (1 - r) (x - u1) / (x + a u1) + r (x - u2) / (x + a u2) = 0,   u_i = k_i^(1/t),  k* = x^t,

and Y = f_L 2 k* / sqrt(3). t = 1, a = 2 is the Feng-Thorpe-Garboczi EMT of the central-force
triangular lattice (``jf.emt_k_star``; FTG's a = 2d / (z - 2d) with d = 2, z = 6), whose
rigidity threshold of the hard network (k2 -> 0) is the hard fraction p* = a / (1 + a) = 2d / z
= 2/3. f_L = Y(uniform, k = 1) / (2 / sqrt(3)) is the finite-size factor of the lattice (one
exact solve; a uniform lattice's Y is linear in k, so f_L is the same for every k and r = 0,
r = 1 are matched exactly). The quadratic in x is solved in closed form (its positive root, in
the cancellation-free form), so the fits differentiate through k* exactly.

* Fit 1 ("emt"): a free (t = 1), per k and jointly over the three k.
* Fit 2 ("gem"): a and t free. Why this form: EMT ties two things to one number, the threshold
  p* = a / (1 + a) and the mean-field exponent 1 of Y ~ (p - p*) near it; the true central-force
  rigidity percolation of the triangular lattice sits at p_c ~ 0.66 with a larger exponent, and
  at large k the crossover Y(r) near r = 1 - p_c is what EMT misses. t frees the exponent
  (McLachlan's general effective-media equation; t = 1 gives back the EMT), a the threshold.

The loss is chi^2 / 2 = sum over the points with 0 < r < 1 of ((Y_model - <Y>) / SE)^2 / 2
(the squared relative residuals (Y_model / <Y> - 1) weighted by the relative standard errors
SE / <Y>), minimised by optax's L-BFGS over log a (and log t). Uncertainties: the inverse Hessian
of chi^2 / 2 at the optimum (statistical only), the same times sqrt(chi^2 / dof) where that
exceeds 1 (``*_se_scaled``: the usual allowance for a model that does not fit to the noise), and
a bootstrap over the samples of every point (resampled, means and SE recomputed, refitted).

Also compared: the model's dY/dk1 and dY/dk2 (jax.grad of the closed form) with the ensemble
means of the simulated ones, and Euler's identity Y = k1 dY/dk1 + k2 dY/dk2 for both (Y is
homogeneous of degree one in the spring constants). Summary: ``<data>/<scale>/summary_emt_fit.json``;
figures ``emt_fit.png`` and ``emt_gradients.png``. Full mode: about a minute on 2 cores.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import jax
    from jax.typing import ArrayLike

from ._common import Point, data_dir, figure_path, mean_se, mpl, save_figure, spring_constants

R_VALUES = [round(0.05 * i, 2) for i in range(21)]
R_QUICK = [0.0, 0.25, 0.5, 0.75, 1.0]
K_VALUES = [2.0, 10.0, 100.0]
K2 = 1.0
WALLS = "compressible"  # as experiments/youngs.py and static_response's default
BOOTSTRAP = {"full": 200, "quick": 10}
FORMS = {"emt": ("a",), "gem": ("a", "t")}  # fit 1 and fit 2: their free parameters
SQRT3 = float(np.sqrt(3.0))


# ---------------------------------------------------------------------------------------------
# The models


def gem_k_star(r: ArrayLike, k1: ArrayLike, k2: ArrayLike, a: ArrayLike = 2.0, t: ArrayLike = 1.0) -> jax.Array:
    """Effective spring constant k* (units of k1, k2) of the generalised EMT above.

    ``a``: the lattice coefficient (2: the triangular lattice's EMT; hard-network threshold
    a / (1 + a)); ``t``: the exponent (1: the EMT). Differentiable in every argument; the
    positive root of x^2 + B x - a u1 u2 = 0 in the form without cancellation."""
    import jax.numpy as jnp

    u1, u2 = k1 ** (1.0 / t), k2 ** (1.0 / t)
    B = a * ((1 - r) * u2 + r * u1) - ((1 - r) * u1 + r * u2)
    sq = jnp.sqrt(B**2 + 4 * a * u1 * u2)
    x = jnp.where(B > 0, 2 * a * u1 * u2 / (B + sq), 0.5 * (sq - B))
    return x**t


def model_youngs(r: ArrayLike, k1: ArrayLike, k2: ArrayLike, a: ArrayLike = 2.0, t: ArrayLike = 1.0,
                 f_L: float = 1.0) -> jax.Array:
    """Y = f_L 2 k* / sqrt(3) (units k2 = 1 when k2 = 1; f_L: the lattice's finite-size factor)."""
    return f_L * 2.0 * gem_k_star(r, k1, k2, a, t) / SQRT3


def model_gradients(r: ArrayLike, k1: float, k2: float = K2, a: float = 2.0, t: float = 1.0,
                    f_L: float = 1.0) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(Y, dY/dk1, dY/dk2) of the model, by jax.grad of the closed form; any shape of r."""
    import jax.numpy as jnp

    f64 = jnp.float64
    return _model_gradients_program()(jnp.asarray(r, f64).ravel(), f64(k1), f64(k2), f64(a), f64(t), f64(f_L))


@functools.cache
def _model_gradients_program():
    """model_gradients as one jitted program (compiled once per length of r; the figures and
    tables call it for every fit and k, which op by op cost seconds of dispatch)."""
    import jax

    def one(ri, k1, k2, a, t, f_L):
        f = lambda q1, q2: model_youngs(ri, q1, q2, a, t, f_L)  # noqa: E731
        y, (g1, g2) = jax.value_and_grad(f, argnums=(0, 1))(k1, k2)
        return y, g1, g2

    return jax.jit(jax.vmap(one, in_axes=(0, None, None, None, None, None)))


# ---------------------------------------------------------------------------------------------
# The data


def sample_moduli(k_springs: np.ndarray, soft: np.ndarray, lattice,
                  walls: str = WALLS) -> tuple[float, float, float, float]:
    """Y, Poisson ratio, dY/dk1 and dY/dk2 of one sample (k2 units; the derivatives dimensionless).

    dY/dk1 (dY/dk2) is the sum of dY/dk_i over the hard (soft) springs, from one reverse pass
    through ``jf.static_response``."""
    y, nu, g = _value_and_grad(lattice, walls)(k_springs)
    g = np.asarray(g)
    return float(y), float(nu), float(g[~soft].sum()), float(g[soft].sum())


@functools.lru_cache(maxsize=4)
def _value_and_grad(lattice, walls: str):
    import jax

    import jaxfrac as jf

    def f(k):
        st = jf.static_response(k, lattice, walls=walls)
        return st.youngs_modulus, st.poisson_ratio

    vg = jax.jit(jax.value_and_grad(f, has_aux=True))

    def run(k):
        (y, nu), g = vg(k)
        return y, nu, g

    return run


def r_values(scale) -> list[float]:
    return R_VALUES if scale.name == "full" else R_QUICK


def data_path(out: Path, scale, k: float) -> Path:
    return data_dir(out, scale) / "emt_fit" / f"static_k{k:g}.h5"


def measure(k: float, scale, out: Path, progress: bool = True) -> Path:
    """Solve every sample of every r at hard constant k (unless its file exists); the file."""
    import jaxfrac as jf
    from jaxfrac import io

    path = data_path(out, scale, k)
    if path.exists():
        return path
    lattice = jf.Lattice(scale.cols, scale.rows, crack=False)
    t0 = time.perf_counter()
    rs = r_values(scale)
    S = scale.samples
    cols = {n: np.zeros((len(rs), S)) for n in ("Y", "nu", "dY_dk1", "dY_dk2")}
    n_soft, seeds = np.zeros((len(rs), S), np.int64), []
    for j, r in enumerate(rs):
        p = Point("emt_fit", r, k, scale, walls=WALLS, crack=False)
        seeds.append(p.seed)
        ks = spring_constants(p, lattice)
        for i in range(S):
            soft = ks[i] == K2
            cols["Y"][j, i], cols["nu"][j, i], cols["dY_dk1"][j, i], cols["dY_dk2"][j, i] = \
                sample_moduli(ks[i], soft, lattice)
            n_soft[j, i] = soft.sum()
        if progress:
            sys.stderr.write(f"[emt_fit] k = {k:g}: r = {r:g} done ({time.perf_counter() - t0:.0f} s)\n")
    y_unit = float(jf.static_response(np.ones(lattice.n_springs), lattice, walls=WALLS).youngs_modulus)
    with io.atomic_h5(path, "jaxfrac-emt-static", 1) as f:
        f["r"], f["seed"], f["n_soft"] = np.asarray(rs), np.asarray(seeds), n_soft
        for n, v in cols.items():
            f[n] = v
        f.attrs.update(dict(k1=k, k2=K2, walls=WALLS, cols=scale.cols, rows=scale.rows, crack=False,
                            n_springs=lattice.n_springs, samples=S, scale=scale.name, sweep="emt_fit",
                            Y_uniform_unit=y_unit, wall_seconds=time.perf_counter() - t0,
                            units="Y in k2 per lattice spacing (k2 = 1); dY_dk1, dY_dk2 dimensionless"))
    return path


def load(out: Path, scale) -> dict:
    """All k files stacked: r (R,), k (K,), Y, nu, dY_dk1, dY_dk2 (K, R, S), f_L."""
    import h5py

    d = {n: [] for n in ("Y", "nu", "dY_dk1", "dY_dk2", "n_soft")}
    f_L = []
    for k in K_VALUES:
        with h5py.File(data_path(out, scale, k), "r") as f:
            for n in d:
                d[n].append(f[n][()])
            r = f["r"][()]
            f_L.append(f.attrs["Y_uniform_unit"] / (2 / SQRT3))
            shape = (int(f.attrs["cols"]), int(f.attrs["rows"]))
    out_ = {n: np.stack(v) for n, v in d.items()}
    out_.update(r=r, k=np.asarray(K_VALUES), f_L=float(f_L[0]), shape=shape)
    return out_


# ---------------------------------------------------------------------------------------------
# The fits


def fit_batch(form: str, r: ArrayLike, k: ArrayLike, Y: ArrayLike, se: ArrayLike, mask: ArrayLike, f_L: float,
              max_iter: int = 300) -> tuple[jax.Array, ...]:
    """Least-squares fits of one form, vmapped over the leading axis of Y, se and mask.

    r, k: (N,) the points; Y, se: (B, N) ensemble means and standard errors; mask: (B, N) 1 for
    the points of that fit (a point with se = 0 is left out whatever its mask). Returns per fit the
    natural parameters (B, P), chi^2 (B,), the number of points (B,), the inverse Hessian of
    chi^2 / 2 in the natural parameters (B, P, P), the L-BFGS iterations and final gradient norm.
    Jitted once per form (the per-k and joint fits share one shape: they differ by mask)."""
    return _jitted_fit_batch()(form, r, k, Y, se, mask, f_L, max_iter)


@functools.lru_cache(maxsize=1)
def _jitted_fit_batch():
    import jax

    return jax.jit(_fit_batch, static_argnames=("form", "max_iter"))


def _fit_batch(form, r, k, Y, se, mask, f_L, max_iter):
    import jax
    import jax.numpy as jnp
    import optax
    import optax.tree_utils as otu

    P = len(FORMS[form])

    def one(Yb, seb, mb):
        w = jnp.where((seb > 0) & (mb > 0), 1.0 / jnp.where(seb > 0, seb, 1.0), 0.0)

        def loss_nat(p):
            a, t = p[0], (p[1] if form == "gem" else 1.0)
            return 0.5 * jnp.sum((w * (model_youngs(r, k, K2, a, t, f_L) - Yb)) ** 2)

        def loss(theta):
            return loss_nat(jnp.exp(theta))

        opt = optax.lbfgs()
        vg = optax.value_and_grad_from_state(loss)

        def step(c):
            th, st = c
            v, g = vg(th, state=st)
            upd, st = opt.update(g, st, th, value=v, grad=g, value_fn=loss)
            return optax.apply_updates(th, upd), st

        def going(c):
            _, st = c
            n = otu.tree_get(st, "count")
            g = jnp.linalg.norm(otu.tree_get(st, "grad"))
            v = otu.tree_get(st, "value")
            return (n == 0) | ((n < max_iter) & (g > 1e-10 * (1.0 + jnp.abs(v))))

        th0 = jnp.zeros(P).at[0].set(jnp.log(2.0))
        th, st = jax.lax.while_loop(going, step, (th0, opt.init(th0)))
        p = jnp.exp(th)
        H = jax.hessian(loss_nat)(p)
        return (p, 2 * loss_nat(p), jnp.sum(w > 0), jnp.linalg.inv(H), otu.tree_get(st, "count"),
                jnp.linalg.norm(jax.grad(loss)(th)))

    return jax.vmap(one)(Y, se, mask)


def fit_all(data: dict, n_boot: int, seed: int = 0) -> dict:
    """Fit both forms per k and jointly, on the points 0 < r < 1, with Hessian and bootstrap
    uncertainties. r = 0 and r = 1 have no disorder (every sample is the same lattice, so their
    SE is zero up to rounding) and the model matches them exactly through f_L: left out.

    Bootstrap: ``n_boot`` replicates, each resampling the samples of every point with
    replacement (NumPy seed ``seed``); its uncertainty is half the 16-84% range of the refitted
    parameters (robust to the rare replicate that runs off along a flat direction)."""
    import jax.numpy as jnp

    K, R, S = data["Y"].shape
    r = np.tile(data["r"], K)
    k = np.repeat(data["k"], R)
    inner = (r > 0) & (r < 1)
    Ym = data["Y"].mean(-1).ravel()
    se = (data["Y"].std(-1, ddof=1) / np.sqrt(S)).ravel()
    names = [f"k{kk:g}" for kk in data["k"]] + ["joint"]
    masks = np.stack([(k == kk) & inner for kk in data["k"]] + [inner]).astype(float)
    M = len(names)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, S, size=(n_boot, K, R, S))
    Yb = np.take_along_axis(data["Y"][None], idx, axis=-1)
    # one batch: the M fits, then n_boot replicates of each (one compilation per form)
    Y_all = np.concatenate([np.broadcast_to(Ym, (M, K * R)), np.repeat(Yb.mean(-1).reshape(n_boot, -1), M, 0)])
    se_all = np.concatenate([np.broadcast_to(se, (M, K * R)),
                             np.repeat((Yb.std(-1, ddof=1) / np.sqrt(S)).reshape(n_boot, -1), M, 0)])
    m_all = np.concatenate([masks, np.tile(masks, (n_boot, 1))])
    out = {}
    for form, pnames in FORMS.items():
        p, chi2, n, cov, iters, gnorm = (np.asarray(x) for x in fit_batch(
            form, jnp.asarray(r), jnp.asarray(k), jnp.asarray(Y_all), jnp.asarray(se_all), jnp.asarray(m_all),
            data["f_L"]))
        pb = p[M:].reshape(n_boot, M, -1)
        res = {}
        for m, name in enumerate(names):
            dof = int(n[m]) - len(pnames)
            fit = {"points": int(n[m]), "chi2": float(chi2[m]), "dof": dof,
                   "chi2_per_dof": float(chi2[m] / dof) if dof > 0 else None,
                   "iterations": int(iters[m]), "grad_norm": float(gnorm[m]),
                   "bootstrap_replicates": n_boot}
            for i, pn in enumerate(pnames):
                lo, hi = np.percentile(pb[:, m, i], [16, 84])
                fit[pn] = float(p[m, i])
                fit[f"{pn}_se_hessian"] = float(np.sqrt(cov[m, i, i])) if cov[m, i, i] > 0 else None
                fit[f"{pn}_se_bootstrap"] = float((hi - lo) / 2)
                if fit[f"{pn}_se_hessian"] is not None and dof > 0:  # inflated by the misfit
                    fit[f"{pn}_se_scaled"] = fit[f"{pn}_se_hessian"] * float(np.sqrt(max(1.0, chi2[m] / dof)))
            if form == "gem":
                c = cov[m]
                fit["corr_a_t"] = float(c[0, 1] / np.sqrt(c[0, 0] * c[1, 1])) if c[0, 0] > 0 and c[1, 1] > 0 else None
            fit["threshold"] = fit["a"] / (1 + fit["a"])  # the hard fraction p* = a / (1 + a)
            res[name] = fit
        out[form] = res
    return out


def _model_for(fits: dict, form: str, name: str, f_L: float):
    f = fits[form][name]
    return dict(a=f["a"], t=f.get("t", 1.0), f_L=f_L)


def tabulate(data: dict, fits: dict) -> list[dict]:
    """One row per (k, r): <Y>, EMT and fitted models, residuals, simulated and EMT gradients."""
    K, R, S = data["Y"].shape
    rows = []
    models = {"emt_a2": dict(a=2.0, t=1.0, f_L=data["f_L"])}
    for ik, kk in enumerate(data["k"]):
        models_k = dict(models, emt_fit=_model_for(fits, "emt", f"k{kk:g}", data["f_L"]),
                        emt_joint=_model_for(fits, "emt", "joint", data["f_L"]),
                        gem_fit=_model_for(fits, "gem", f"k{kk:g}", data["f_L"]))
        ev = {name: [np.asarray(x) for x in model_gradients(data["r"], kk, K2, **m)] for name, m in models_k.items()}
        for ir, r in enumerate(data["r"]):
            Y = data["Y"][ik, ir]
            ym, yse = mean_se(Y)
            row = dict(k=float(kk), r=float(r), samples=S, Y=[ym, yse], nu=list(mean_se(data["nu"][ik, ir])),
                       dY_dk1=list(mean_se(data["dY_dk1"][ik, ir])), dY_dk2=list(mean_se(data["dY_dk2"][ik, ir])))
            hom = kk * data["dY_dk1"][ik, ir] + K2 * data["dY_dk2"][ik, ir]
            row["homogeneity_sim_max_rel"] = float(np.max(np.abs(hom / Y - 1)))
            for name, (y, g1, g2) in ev.items():
                row[f"Y_{name}"] = float(y[ir])
                inner = 0 < r < 1  # r = 0, 1: one lattice, SE zero up to rounding, matched through f_L
                row[f"pull_{name}"] = float((ym - y[ir]) / yse) if inner else None  # (data - model) / SE
                row[f"rel_{name}"] = float(ym / y[ir] - 1)
                row[f"dY_dk1_{name}"], row[f"dY_dk2_{name}"] = float(g1[ir]), float(g2[ir])
                row[f"homogeneity_{name}_rel"] = float((kk * g1[ir] + K2 * g2[ir]) / y[ir] - 1)
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
# Figures

#: model -> (colour, line style, label)
_STYLE = {"emt_a2": ("k", ":", "EMT, a = 2"), "emt_fit": ("C0", "-", "fit 1: EMT, a per k"),
          "emt_joint": ("C2", "-.", "fit 1: EMT, one a"), "gem_fit": ("C3", "--", "fit 2: a, t per k")}


def _label(fits: dict, name: str, kk: float) -> str:
    """The legend entry of a model, with its fitted values at hard constant kk."""
    if name == "emt_fit":
        return f" = {fits['emt'][f'k{kk:g}']['a']:.3f}"
    if name == "emt_joint":
        return f" = {fits['emt']['joint']['a']:.3f}"
    if name == "gem_fit":
        f = fits["gem"][f"k{kk:g}"]
        return f" = {f['a']:.3f}, {f['t']:.3f}"
    return ""


def _curves(data: dict, fits: dict, kk: float, rr: np.ndarray) -> dict:
    m = {"emt_a2": dict(a=2.0, t=1.0, f_L=data["f_L"]),
         "emt_fit": _model_for(fits, "emt", f"k{kk:g}", data["f_L"]),
         "emt_joint": _model_for(fits, "emt", "joint", data["f_L"]),
         "gem_fit": _model_for(fits, "gem", f"k{kk:g}", data["f_L"])}
    return {n: [np.asarray(x) for x in model_gradients(rr, kk, K2, **v)] for n, v in m.items()}


def plot_fits(data: dict, fits: dict, rows: list[dict], path: Path) -> Path:
    """Y / k1 against r per k (data, EMT a = 2, the fits) and the residuals <Y> / model - 1."""
    plt = mpl()
    K = len(data["k"])
    fig, ax = plt.subplots(2, K, figsize=(4.2 * K, 6.5), sharex=True, gridspec_kw=dict(height_ratios=[2, 1]))
    rr = np.linspace(0, 1, 201)
    for j, kk in enumerate(data["k"]):
        sel = [x for x in rows if x["k"] == kk]
        r = np.array([x["r"] for x in sel])
        Y = np.array([x["Y"] for x in sel])
        cur = _curves(data, fits, kk, rr)
        a0, a1 = ax[0, j], ax[1, j]
        ok = (r > 0) & (r < 1)
        for n, (c, ls, label) in _STYLE.items():
            a0.plot(rr, cur[n][0] / kk, color=c, ls=ls, lw=1.2, label=label + _label(fits, n, kk))
            m = np.array([x[f"Y_{n}"] for x in sel])
            a1.plot(r[ok], (Y[ok, 0] / m[ok] - 1) * 100, color=c, ls=ls, marker="o", ms=3, lw=0.8)
        a0.errorbar(r, Y[:, 0] / kk, Y[:, 1] / kk, fmt="o", ms=3.5, mfc="none", color="C1", capsize=2,
                    label=f"static solve, {data['Y'].shape[-1]} samples")
        a0.set_yscale("log")
        a0.set_title(f"k1 = {kk:g}, k2 = 1")
        a0.set_ylabel("Y / k1")
        a0.legend(fontsize=7)
        a1.fill_between(r[ok], -Y[ok, 1] / Y[ok, 0] * 100, Y[ok, 1] / Y[ok, 0] * 100, color="C1", alpha=0.3, lw=0)
        a1.axhline(0, color="gray", lw=0.5)
        a1.axvline(1 / 3, color="gray", lw=0.5, ls=":")
        a1.set_xlabel("fraction of soft springs r")
        a1.set_ylabel("<Y> / model - 1 (%)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_gradients(data: dict, fits: dict, rows: list[dict], path: Path) -> Path:
    """dY/dk1 (log scale), dY/dk2, and the data's relative difference from EMT a = 2, per k."""
    plt = mpl()
    K = len(data["k"])
    fig, ax = plt.subplots(3, K, figsize=(4.2 * K, 9), sharex=True, gridspec_kw=dict(height_ratios=[2, 2, 1.3]))
    rr = np.linspace(0, 1, 201)
    for j, kk in enumerate(data["k"]):
        sel = [x for x in rows if x["k"] == kk]
        r = np.array([x["r"] for x in sel])
        inner = (r > 0) & (r < 1)
        cur = _curves(data, fits, kk, rr)
        for i, (key, lab) in enumerate((("dY_dk1", "dY/dk1 (sum over hard springs)"),
                                        ("dY_dk2", "dY/dk2 (sum over soft springs)"))):
            a = ax[i, j]
            ok = np.ones_like(rr, bool) if i else rr < 1  # dY/dk1 = 0 at r = 1 (log scale)
            for n in ("emt_a2", "gem_fit"):
                c, ls, label = _STYLE[n]
                a.plot(rr[ok], cur[n][1 + i][ok], color=c, ls=ls, lw=1.2, label=label + _label(fits, n, kk))
            v = np.array([x[key] for x in sel])
            m = inner | (r == 0) if i == 0 else inner | (r == 1)
            a.errorbar(r[m], v[m, 0], v[m, 1], fmt="o", ms=3.5, mfc="none", color="C1", capsize=2,
                       label="static solve: ensemble mean")
            e = np.array([x[f"{key}_emt_a2"] for x in sel])
            ax[2, j].errorbar(r[inner] + (0.006 if i else -0.006), (v[inner, 0] / e[inner] - 1) * 100,
                              v[inner, 1] / e[inner] * 100, fmt="os"[i], ms=3.5, capsize=2, mfc="none",
                              color=("C0", "C3")[i], label=f"{key.replace('_', '/')}: data / EMT - 1")
            a.set_ylabel(lab)
            a.axvline(1 / 3, color="gray", lw=0.5, ls=":")
            if i == 0:
                a.set_yscale("log")
                a.set_title(f"k1 = {kk:g}, k2 = 1")
            a.legend(fontsize=7)
        ax[2, j].axhline(0, color="gray", lw=0.5)
        ax[2, j].axvline(1 / 3, color="gray", lw=0.5, ls=":")
        ax[2, j].set_ylabel("difference from EMT a = 2 (%)")
        ax[2, j].set_xlabel("fraction of soft springs r")
        ax[2, j].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


# ---------------------------------------------------------------------------------------------


def run(scale, out: Path, figdir: Path | None = None, progress: bool = True):
    """Measure (skipping files on disk), fit, tabulate, plot; returns ({name: figure}, summary)."""
    t0 = time.perf_counter()
    for k in K_VALUES:
        measure(k, scale, out, progress)
    data = load(out, scale)
    t1 = time.perf_counter()
    fits = fit_all(data, BOOTSTRAP[scale.name])
    rows = tabulate(data, fits)
    summary = dict(walls=WALLS, shape=list(data["shape"]), samples=int(data["Y"].shape[-1]), f_L=data["f_L"],
                   fits=fits, points=rows, fit_seconds=time.perf_counter() - t1,
                   seconds=time.perf_counter() - t0)
    (data_dir(out, scale) / "summary_emt_fit.json").write_text(json.dumps(summary, indent=1))
    figs = {"emt_fit": plot_fits(data, fits, rows, figure_path("emt_fit", scale, figdir)),
            "emt_gradients": plot_gradients(data, fits, rows, figure_path("emt_gradients", scale, figdir))}
    return figs, summary
