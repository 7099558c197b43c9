"""The effective-medium fits of experiments/emt_fit.py: the generalised closed form against the
EMT of jaxfrac and against its defining condition, the fits against synthetic data of known
parameters (values and uncertainties), the model's derivatives (homogeneity, finite
differences), and the simulated dY/dk1, dY/dk2 against finite differences of the static solve."""

import jax
import numpy as np
import pytest

import jaxfrac as jf
from experiments import emt_fit as E
from experiments._common import Scale

R = np.linspace(0, 1, 21)
K_FIT = np.repeat([2.0, 10.0, 100.0], 19)
R_FIT = np.tile(np.linspace(0.05, 0.95, 19), 3)


def test_a2_t1_is_the_emt_of_jaxfrac():
    for k in (1.5, 2.0, 10.0, 100.0):
        assert np.allclose(np.asarray(E.gem_k_star(R, k, 1.0)), np.asarray(jf.emt_k_star(R, k, 1.0)), rtol=1e-13)
        assert np.allclose(np.asarray(E.model_youngs(R, k, 1.0)), np.asarray(jf.emt_youngs_modulus(R, k)),
                           rtol=1e-13)


@pytest.mark.parametrize("a,t", [(1.5, 1.0), (2.0, 1.0), (3.0, 0.7), (1.9, 1.4)])
def test_the_root_solves_the_generalised_condition(a, t):
    """(1 - r)(x - u1)/(x + a u1) + r (x - u2)/(x + a u2) = 0 with u = k^(1/t), x = k*^(1/t);
    k* between k2 and k1; homogeneous of degree one in (k1, k2)."""
    for k1, k2 in ((2.0, 1.0), (100.0, 1.0), (1.0, 30.0)):
        ks = np.asarray(E.gem_k_star(R, k1, k2, a, t))
        x, u1, u2 = ks ** (1 / t), k1 ** (1 / t), k2 ** (1 / t)
        cond = (1 - R) * (x - u1) / (x + a * u1) + R * (x - u2) / (x + a * u2)
        assert np.abs(cond).max() < 1e-13
        assert np.all(ks >= min(k1, k2) * (1 - 1e-13)) and np.all(ks <= max(k1, k2) * (1 + 1e-13))
        assert np.allclose(np.asarray(E.gem_k_star(R, 3.5 * k1, 3.5 * k2, a, t)), 3.5 * ks, rtol=1e-13)
    # the hard network's threshold: k2 -> 0 makes k* vanish at the hard fraction a / (1 + a)
    p = 1 - np.asarray([0.5 / (1 + a), 1 / (1 + a) + 0.01])
    ks = np.asarray(E.gem_k_star(1 - p, 1.0, 1e-12, a, t))
    assert ks[0] > 1e-3 and ks[1] < 1e-6


@pytest.mark.parametrize("a,t", [(2.0, 1.0), (1.7, 1.3)])
def test_model_gradients_are_homogeneous_and_match_differences(a, t):
    """Y = k1 dY/dk1 + k2 dY/dk2 (Euler) for the closed form's jax.grad, which also equals
    central differences of the closed form."""

    def Y(q1, q2):
        return np.asarray(E.model_youngs(R, q1, q2, a, t, 0.99))

    for k1 in (2.0, 10.0, 100.0):
        y, g1, g2 = (np.asarray(v) for v in E.model_gradients(R, k1, 1.0, a, t, 0.99))
        assert np.allclose(k1 * g1 + g2, y, rtol=1e-12, atol=0)
        h = 1e-6 * k1
        fd1 = (Y(k1 + h, 1.0) - Y(k1 - h, 1.0)) / (2 * h)
        fd2 = (Y(k1, 1.0 + 1e-6) - Y(k1, 1.0 - 1e-6)) / 2e-6
        tol = dict(rtol=1e-6, atol=1e-8 * y.max())  # rounding of the differences: ~1e-16 Y / 1e-6
        assert np.allclose(g1, fd1, **tol) and np.allclose(g2, fd2, **tol)
        assert abs(g1[-1]) < 1e-12 and abs(g2[0]) < 1e-12  # no hard (soft) springs at r = 1 (0)


def _synthetic(a, t, f_L=0.99, rel=0.004, replicates=1, seed=0):
    Y = np.asarray(E.model_youngs(R_FIT, K_FIT, 1.0, a, t, f_L))
    se = rel * Y
    noise = np.random.default_rng(seed).standard_normal((replicates, Y.size)) * se
    return Y, se, Y + noise


def test_fits_recover_known_parameters():
    """Noise-free synthetic data from the model: every fit (per k and joint) returns the
    parameters it was made with; with the wrong form (EMT against t = 1.3 data) chi^2 is large."""
    for form, (a, t) in (("emt", (1.75, 1.0)), ("gem", (1.9, 1.3))):
        Y, se, _ = _synthetic(a, t)
        masks = np.stack([(K_FIT == k) for k in (2.0, 10.0, 100.0)] + [np.ones_like(K_FIT, bool)]).astype(float)
        # 16 copies of the 4 fits: the batch shape of the next test (one compilation per form)
        p, chi2, n, cov, iters, gnorm = (np.asarray(v)[:4] for v in E.fit_batch(
            form, R_FIT, K_FIT, np.tile(Y, (64, 1)), np.tile(se, (64, 1)), np.tile(masks, (16, 1)), 0.99))
        assert np.allclose(p[:, 0], a, rtol=1e-6), p
        if form == "gem":
            assert np.allclose(p[:, 1], t, rtol=1e-6), p
        assert np.all(chi2 < 1e-8) and list(n) == [19, 19, 19, 57] and np.all(iters < 300)
    Y, se, _ = _synthetic(1.9, 1.3)  # (the shapes of the fits above: no new compilation)
    chi2, n = (np.asarray(v)[:4] for v in E.fit_batch("emt", R_FIT, K_FIT, np.tile(Y, (64, 1)), np.tile(se, (64, 1)),
                                                      np.tile(masks, (16, 1)), 0.99)[1:3])
    # a one-parameter EMT cannot fit a t = 1.3 medium at k = 10, 100 (at k = 2 the contrast is
    # too small for the exponent to show at 0.4% noise)
    assert np.all(chi2[1:] / (n[1:] - 1) > 10) and chi2[0] / (n[0] - 1) < 1, chi2 / (n - 1)


def test_fit_uncertainty_is_the_spread_over_noise():
    """Joint fits to 64 noisy replicates (Gaussian noise of the stated SE): the parameters
    scatter about the truth by the inverse Hessian's standard error, and chi^2 / dof ~ 1."""
    a, t = 1.9, 1.2
    Y, se, noisy = _synthetic(a, t, replicates=64, seed=1)
    p, chi2, n, cov = (np.asarray(v) for v in E.fit_batch(
        "gem", R_FIT, K_FIT, noisy, np.tile(se, (64, 1)), np.ones_like(noisy), 0.99)[:4])
    sd_hess = np.sqrt(np.median(cov[:, [0, 1], [0, 1]], axis=0))
    spread = p.std(axis=0, ddof=1)
    assert np.all(np.abs(spread / sd_hess - 1) < 0.3), (spread, sd_hess)
    assert np.all(np.abs(p.mean(axis=0) - [a, t]) < 4 * sd_hess / np.sqrt(64))
    assert abs(np.mean(chi2 / (n - 2)) - 1) < 0.1


def test_ensemble_gradient_sums_equal_finite_differences():
    """On an 11 x 10 sample, the sums of jax.grad of Y over the hard (soft) springs are the
    derivatives of Y under scaling every hard (soft) spring at once, and Y = k1 S1 + k2 S2."""
    L = jf.Lattice(11, 10, crack=False)
    soft = np.asarray(jf.draw_soft(jax.random.PRNGKey(4), L, 0.35))
    k1, k2 = 10.0, 1.0

    def Y(q1, q2):
        return float(jf.static_response(np.where(soft, q2, q1), L).youngs_modulus)

    y, nu, s1, s2 = E.sample_moduli(np.where(soft, k2, k1), soft, L)
    h = 1e-5
    fd1 = (Y(k1 + h * k1, k2) - Y(k1 - h * k1, k2)) / (2 * h * k1)
    fd2 = (Y(k1, k2 + h) - Y(k1, k2 - h)) / (2 * h)
    assert y == pytest.approx(Y(k1, k2), rel=1e-13)
    assert s1 == pytest.approx(fd1, rel=1e-7) and s2 == pytest.approx(fd2, rel=1e-7)
    assert s1 > 0 and s2 > 0
    assert k1 * s1 + k2 * s2 == pytest.approx(y, rel=1e-12)


def test_measure_writes_a_file_once(tmp_path):
    """The data file of one k on a small lattice: shapes, r = 0 is the uniform lattice
    (Y = k Y_uniform_unit, every sample), the derivatives' homogeneity, no rewrite on a rerun."""
    import h5py

    sc = Scale(cols=11, rows=10, samples=2, name="quick")
    path = E.measure(10.0, sc, tmp_path, progress=False)
    with h5py.File(path, "r") as f:
        assert f["Y"].shape == (len(E.R_QUICK), 2) and list(f["r"][()]) == E.R_QUICK
        assert f.attrs["walls"] == "compressible"
        assert np.allclose(f["Y"][0], 10.0 * f.attrs["Y_uniform_unit"], rtol=1e-12)
        assert np.allclose(f["Y"][-1], f.attrs["Y_uniform_unit"], rtol=1e-12)
        assert np.allclose(10.0 * f["dY_dk1"][()] + f["dY_dk2"][()], f["Y"][()], rtol=1e-12)
        assert np.all(f["n_soft"][0] == 0) and np.all(f["n_soft"][-1] == f.attrs["n_springs"])
    stamp = path.stat().st_mtime_ns
    assert E.measure(10.0, sc, tmp_path, progress=False) == path and path.stat().st_mtime_ns == stamp
