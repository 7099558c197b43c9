"""The quasi-static model (jaxfrac.quasistatic): its linear limit against the static solve, its
first cut against an independent force balance, the dynamic engine's convergence to it as
v_s -> 0, and the scaling invariance of the force rule.

The independent checks use tests/reference_model.py (forces, criterion values on an edge list
of absolute positions), which shares nothing with the model but the lattice tables.
"""

import jax
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.methods.quasistatic import ConvergenceError, equilibrium  # noqa: F401  (public names)
from reference_model import Model

from conftest import disorder


@pytest.fixture(scope="module")
def lat15():
    return jf.Lattice(15, 14)


@pytest.mark.parametrize("walls", ["free", "compressible"])
def test_small_strain_slope_is_the_static_youngs_modulus(lat15, walls):
    """At eps = 1e-6 sigma / eps is the linear static response's Y: the same walls, the same
    prescribed displacement; the geometric nonlinearity changes it by O(eps)."""
    k = disorder(lat15, 0.3, seed=4)
    res = jf.quasistatic(k, lat15, walls=walls, max_strain=1e-6)
    assert res.status_names() == ["max_strain"] and res.n_cut == 0
    eps, sigma = res.curve()
    Y = float(jf.static_response(k, lat15, walls=walls).youngs_modulus)
    assert abs(sigma[-1] / eps[-1] / Y - 1) < 1e-5
    # the two walls carry the same stress at equilibrium
    assert abs(res.curve_sigma_left[-1] / res.curve_sigma_right[-1] - 1) < 1e-9


def test_first_cut_is_at_threshold_and_everything_else_below(lat15):
    """At the first cut strain the cut spring's tension is the threshold, every other spring is
    below it, and the state is an equilibrium; just below that strain nothing is at threshold.
    Checked with the reference model's forces and tensions on the returned positions."""
    k = disorder(lat15, 0.2, seed=2)
    res, info = jf.quasistatic(k, lat15, max_cuts=1, tol=1e-11, info=True)
    c, eps_c = int(res.break_spring[0]), float(res.break_eps[0])
    ref = Model(lat15, k, vs=0.0)
    eq = equilibrium(k, lat15, strain=eps_c)
    v, _, _ = ref.rates(eq.xy, ref.k)  # vs = 0: the velocities are the unbalanced forces
    assert np.abs(v[ref.inner]).max() < 1e-9
    assert abs(v[ref.left, 1].mean()) < 1e-9 and abs(v[ref.right, 1].mean()) < 1e-9
    s = ref.quantity(eq.xy, ref.k)
    assert abs(s[c] - 1.0) < 1e-8
    others = np.delete(s, c)
    assert others.max() < 1.0 - 1e-6
    below = ref.quantity(equilibrium(k, lat15, strain=eps_c * (1 - 1e-6)).xy, ref.k)
    assert below.max() < 1.0
    assert abs(info.break_s[0] - 1.0) < 1e-8 and res.sigma_max == pytest.approx(res.break_sigma[0])


@pytest.mark.parametrize("case", ["uniform", "disordered"])
def test_dynamic_engine_converges_to_it(case, small, lat15):
    """simulate at v_s = 1e-2, 3e-3, 1e-3: sigma_max, the first cut's strain and E_s approach the
    quasi-static values from above, each difference shrinking at least 2.5x per step (about
    linearly in v_s: the viscous stress); the first cut springs agree."""
    if case == "uniform":
        L, k = small, np.full(small.n_springs, 10.0)
    else:
        L, k = lat15, disorder(lat15, 0.1, seed=0)
    q = jf.quasistatic(k, L)
    d_sig, d_eps, d_Es = [], [], []
    for vs in (1e-2, 3e-3, 1e-3):
        r = jf.simulate(k, L, vs=vs)
        assert int(r.break_spring[0]) == int(q.break_spring[0])
        d_sig.append(float(r.sigma_max) - q.sigma_max)
        d_eps.append(float(r.break_eps[0]) - q.break_eps[0])
        d_Es.append(float(r.E_s) - q.E_s)
    for d in (d_sig, d_eps):
        assert d[0] > 0 and d[1] > 0 and d[2] > 0
        assert d[1] < d[0] / 2.5 and d[2] < d[1] / 2.5
    assert d_sig[2] < 0.01 * q.sigma_max
    if case == "disordered":  # every cut in the same order: E_s converges too
        np.testing.assert_array_equal(np.asarray(r.break_spring)[:int(r.n_cut)], q.break_spring)
        assert d_Es[1] < d_Es[0] / 2.5 and 0 < d_Es[2] < d_Es[1] / 2.5


def test_relaxation_cascade_follows_the_engine(lat15):
    """A sample whose cascades depend on the rule: the engine at v_s = 1e-3 cuts 249 second,
    the spring that crosses first while the lattice relaxes from the first cut; the default
    cascade ("relax") follows its sequence (until a near-tie after 14 cuts) and its cut set, up to
    a spring that ties with another one, while "one" (the most stretched spring of the relaxed
    state) cuts another spring second. (Two springs reaching the threshold at the same wall
    displacement, within the bracket's 1e-10: whichever goes first may relieve the other, and
    which that is depends on rounding, e.g. the CPU's BLAS in the sparse solve; on one machine
    the quasi-static run cuts both of such a pair, 25 and 201, where the engine cuts 201 only.)"""
    k = disorder(lat15, 0.1, seed=1)
    r = jf.simulate(k, lat15, vs=1e-3)
    eng = np.asarray(r.break_spring)[:int(r.n_cut)]
    q = jf.quasistatic(k, lat15)
    np.testing.assert_array_equal(q.break_spring[:14], eng[:14])
    assert set(eng) <= set(q.break_spring)  # every spring the engine cuts, the quasi-static model cuts
    extra = [i for i, s in enumerate(q.break_spring) if s not in set(eng)]
    assert len(extra) <= 1 and q.n_cut == int(r.n_cut) + len(extra)
    for i in extra:  # only a spring tied with another cut at the same wall displacement
        assert np.sum(q.break_eps == q.break_eps[i]) >= 2
    assert 0 < float(r.sigma_max) / q.sigma_max - 1 < 0.01
    one = jf.quasistatic(k, lat15, cascade="one", max_cuts=2)
    assert one.break_spring[0] == eng[0] and one.break_spring[1] != eng[1]


def test_scaling_k_and_threshold_scales_stress_at_the_same_strain(lat15):
    """Force rule: k -> c k, sigma* -> c sigma* leaves the equilibria unchanged and multiplies
    every force and energy by c: the same cuts at the same strains."""
    k = disorder(lat15, 0.3, seed=5)
    c = 3.0
    a = jf.quasistatic(k, lat15, max_cuts=12)
    b = jf.quasistatic(c * k, lat15, threshold=c, max_cuts=12)
    np.testing.assert_array_equal(a.break_spring, b.break_spring)
    np.testing.assert_allclose(b.break_eps, a.break_eps, rtol=1e-9)
    np.testing.assert_allclose(b.break_sigma, c * a.break_sigma, rtol=1e-8)
    for name in ("sigma_max", "E_s", "E_r"):
        assert getattr(b, name) == pytest.approx(c * getattr(a, name), rel=1e-8)


def test_E_s_is_the_area_under_the_curve_and_E_r_the_cut_energies(small):
    """E_s (the elastic energy gained on the loading segments) equals H0 W0 times the trapezoid
    of the curve; E_r is the sum of k (l - 1)^2 / 2 = s^2 / 2k of the cut springs."""
    k = disorder(small, 0.2, seed=1)
    res, info = jf.quasistatic(k, small, max_step=2e-4, info=True)
    eps, sigma = res.curve()
    area = small.H0 * small.W0 * np.sum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(eps))
    assert res.status_names() == ["disconnected"]
    assert res.E_s == pytest.approx(area, rel=1e-4)
    kc = k[res.break_spring]
    assert res.E_r == pytest.approx(np.sum(info.break_s**2 / (2 * kc)), rel=1e-12)
    assert res.E_s > res.E_r > 0
    assert not small.connected(res.alive)


def test_equilibrium_cascades_and_energy_criterion_run(small):
    k = disorder(small, 0.2, seed=1)
    for rule in ("one", "all"):
        a = jf.quasistatic(k, small, cascade=rule)
        assert a.status_names() == ["disconnected"] and a.n_cut >= 1 and not small.connected(a.alive)
    e, info = jf.quasistatic(k, small, criterion="energy", threshold=0.05, info=True)
    assert e.status_names() == ["disconnected"]
    assert abs(info.break_s[0] - 0.05) < 1e-10 and e.E_r == pytest.approx(info.break_s.sum())


@pytest.mark.parametrize("kwargs,match", [
    (dict(walls="sticky"), "wall model"),
    (dict(criterion="strain"), "criterion"),
    (dict(cascade="some"), "cascade"),
    (dict(threshold=0.0), "threshold"),
    (dict(threshold=float("nan")), "threshold"),
    (dict(tol=0.1), "tol"),
    (dict(max_cuts=0), "max_cuts"),
    (dict(max_strain=-1.0), "max_strain"),
    (dict(energy_reading="full"), "energy_reading"),
])
def test_bad_options_are_refused(small, kwargs, match):
    k = np.full(small.n_springs, 10.0)
    with pytest.raises(jf.InputError, match=match):
        jf.quasistatic(k, small, **kwargs)


def test_bad_springs_are_refused(small):
    k = np.full(small.n_springs, 10.0)
    with pytest.raises(jf.InputError, match="spring constants first"):
        jf.quasistatic(small, k)
    with pytest.raises(jf.InputError, match="shape"):
        jf.quasistatic(k[:-1], small)
    with pytest.raises(jf.InputError, match="> 0"):
        jf.quasistatic(np.where(np.arange(k.size) == 3, -1.0, k), small)
    with pytest.raises(jf.InputError, match="not traceable"):
        jax.jit(lambda kk: jf.quasistatic(kk, small).sigma_max)(k)


def test_the_model_as_a_method_of_simulate_run_ensemble_and_the_files(small, tmp_path):
    """``solver="quasistatic"`` (``jf.QuasiStatic()``) runs the model through simulate and
    run_ensemble into the engines' Result and HDF5 datasets: the model's own answer (the same
    cuts, strains, energies), its time axis the wall displacement over v_s. A dynamic run at a
    finite wall speed is stronger (the viscous stress adds to the elastic one) and ends no
    earlier than the model's equilibria do."""
    from jaxfrac import io

    ks = np.stack([disorder(small, 0.1, seed=s) for s in range(2)])
    q = [jf.quasistatic(k, small) for k in ks]
    ens = jf.run_ensemble(ks, small, solver=jf.QuasiStatic(), vs=1e-2)
    r = jf.simulate(ks[0], small, solver="quasistatic", vs=1e-2)
    assert float(r.sigma_max) == float(ens.sigma_max[0])
    for i, qi in enumerate(q):
        n = qi.n_cut
        assert int(ens.n_cut[i]) == n and ens.status_names()[i] == qi.status_names()[0] == "disconnected"
        assert np.array_equal(np.asarray(ens.break_spring[i])[:n], qi.break_spring)
        for a, b in ((ens.sigma_max, qi.sigma_max), (ens.E_s, qi.E_s), (ens.E_r, qi.E_r)):
            assert float(a[i]) == float(b)
        np.testing.assert_allclose(np.asarray(ens.break_time[i])[:n], qi.break_eps * small.W0 / (2 * 1e-2), rtol=1e-14)
    dyn = jf.simulate(ks[0], small, vs=1e-2)
    assert float(dyn.sigma_max) > float(r.sigma_max)
    a, b = io.write_results(tmp_path / "q.h5", ens, small), io.write_results(tmp_path / "d.h5", dyn, small)
    import h5py

    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert set(fa) == set(fb)
    with pytest.raises(jf.InputError, match="snapshots"):
        jf.simulate(ks[0], small, solver="quasistatic", snapshot_strains=(0.01,))
    with pytest.raises(jf.InputError, match="rtol"):
        jf.simulate(ks[0], small, solver="quasistatic", rtol=1e-6)


def test_quasistatic_returns_the_engines_result(small):
    """jf.quasistatic returns a jaxfrac.Result of one sample, with its buffers unpadded (n_curve and
    n_cut long), no time axis (NaN, vs 0) and the LU factorisations as n_steps: the numbers the
    model gives as a method of simulate; ``info=True`` adds the QuasiStaticInfo."""
    k = disorder(small, 0.1, seed=0)
    res, info = jf.quasistatic(k, small, info=True)
    assert isinstance(res, jf.Result) and isinstance(info, jf.QuasiStaticInfo) and res.n_samples == 1
    n, P = int(res.n_cut), int(res.n_curve)
    assert res.break_spring.shape == (n,) == info.break_s.shape and res.curve_eps.shape == (P,)
    assert np.isnan(res.t_end) and np.isnan(res.break_time).all() and float(res.vs) == 0.0
    assert int(res.n_steps) == info.n_factor > 0 and info.wall_time > 0
    assert np.all(np.abs(info.break_s - 1.0) < 1e-8)  # every cut of this sample at a located crossing
    m = jf.simulate(k, small, solver="quasistatic", vs=1e-2)
    for name in ("sigma_max", "eps_max", "n_cut", "E_s", "E_r", "n_steps", "n_evals", "status", "eps_end", "n_curve",
                 "alive", "xy_end", "k_springs", "threshold"):
        np.testing.assert_array_equal(np.asarray(getattr(res, name)), np.asarray(getattr(m, name)), err_msg=name)
    for name, length in (("curve_eps", P), ("curve_sigma_left", P), ("curve_sigma_right", P), ("break_eps", n),
                         ("break_sigma", n), ("break_energy", n), ("break_spring", n)):
        np.testing.assert_array_equal(np.asarray(getattr(res, name)), np.asarray(getattr(m, name))[:length],
                                      err_msg=name)
    assert jf.quasistatic(k, small, max_cuts=2).status_names() == ["break_buffer_full"]


# ----------------------------------------------------------------------------- spring networks
@pytest.fixture(scope="module")
def random_net():
    from jaxfrac.physics import network as nw

    return nw.random(10, 8, seed=5)


def _k_of(net, r, seed):
    return np.where(np.random.default_rng(seed).random(len(net.springs)) < r, 1.0, 10.0)


def test_the_paper_lattice_as_a_network_runs_as_the_lattice():
    """The quasi-static model on nw.triangular(15, 14) (its network form: rest lengths, wall
    weights, planar faces from the tables) against the Lattice: the same cuts in the same order,
    the same sigma_max, E_s and E_r to rounding (the wall stress is read by another formula)."""
    from jaxfrac.physics import network as nw

    L = jf.Lattice(15, 14)
    k = disorder(L, 0.1, seed=1)
    a = jf.quasistatic(k, L)
    b = jf.quasistatic(k, nw.triangular(15, 14))
    np.testing.assert_array_equal(b.break_spring, a.break_spring)
    for q in ("sigma_max", "E_s", "E_r", "eps_max"):
        assert abs(float(getattr(b, q)) / float(getattr(a, q)) - 1) < 1e-9, q


def test_on_a_network_the_small_strain_slope_is_the_static_modulus(random_net):
    """A random network (rest lengths its initial distances, not 1): sigma / eps at eps = 1e-6
    is the network's static Young's modulus (the linear solve, its own code), both walls alike."""
    k = _k_of(random_net, 0.2, 3)
    lin = jf.quasistatic(k, random_net, walls="compressible", max_strain=1e-6)
    Y = float(jf.static_response(k, random_net, walls="compressible").youngs_modulus)
    assert abs(0.5 * (lin.curve_sigma_left[-1] + lin.curve_sigma_right[-1]) / 1e-6 / Y - 1) < 1e-4
    assert abs(lin.curve_sigma_left[-1] / lin.curve_sigma_right[-1] - 1) < 1e-6


@pytest.mark.slow  # compiles the pure-JAX engine for the network (~40 s on 2 cores)
def test_on_a_network_the_dynamic_engine_converges_to_it(random_net):
    """The pure-JAX engine at v_s = 1e-2, 3e-3, 1e-3 approaches the quasi-static sigma_max and
    first-cut strain from above, the differences shrinking at least 2.5x a step, with the same
    first cut."""
    k = _k_of(random_net, 0.2, 3)
    q = jf.quasistatic(k, random_net)
    d_sig, d_eps = [], []
    for vs in (1e-2, 3e-3, 1e-3):
        r = jf.simulate(k, random_net, vs=vs)
        assert int(r.break_spring[0]) == int(q.break_spring[0])
        d_sig.append(float(r.sigma_max) - q.sigma_max)
        d_eps.append(float(r.break_eps[0]) - q.break_eps[0])
    for d in (d_sig, d_eps):
        assert d[0] > 0 and d[1] > 0 and d[2] > 0
        assert d[1] < d[0] / 2.5 and d[2] < d[1] / 2.5


def test_a_networks_own_thresholds_act_as_the_run_threshold(random_net):
    """A network file's per-spring thresholds t_i (here every t_i = 2) with threshold 1 runs as
    the plain network at threshold 2: the same cuts, sigma_max, E_s and E_r (every cut spring
    released at its own threshold)."""
    import equinox as eqx

    k = _k_of(random_net, 0.2, 4)
    with_t = eqx.tree_at(lambda q: q.threshold, random_net, np.full(len(random_net.springs), 2.0),
                         is_leaf=lambda x: x is None)
    a = jf.quasistatic(k, random_net, threshold=2.0)
    b, info = jf.quasistatic(k, with_t, info=True)
    np.testing.assert_array_equal(b.break_spring, a.break_spring)
    for q in ("sigma_max", "E_s", "E_r"):
        assert float(getattr(b, q)) == pytest.approx(float(getattr(a, q)), rel=1e-12), q
    assert abs(info.break_s[0] - 2.0) < 1e-8
