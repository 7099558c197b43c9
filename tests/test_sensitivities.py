"""Sensitivities from the C engine (forward mode carried in the kernel, jaxfrac/engine/c_engine.py):
against the pure-JAX loop's derivative of the same run, against finite differences, and
against an exact scaling law of the model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf

from conftest import BACKENDS, jaxfrac_cli

pytestmark = pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")

PARAMS = ("k1", "k2", "vs", "threshold", "dt")


def _observables(L, soft, backend, **kw):
    """(k1, k2, vs, threshold, dt) -> observables of one run."""
    def f(x):
        k1, k2, vs, thr, dt = x
        r = jf.simulate(jf.spring_constants(soft, k1, k2), L, vs=vs, threshold=thr, dt=dt, backend=backend, **kw)
        return jnp.stack([r.sigma_max, r.eps_max, r.E_s, r.E_r, r.break_time[0], r.break_time[4], r.break_eps[3],
                          r.break_energy[2], r.curve_sigma[7]])

    return f


X0 = jnp.array([10.0, 1.0, 2e-2, 1.0, 1e-2])
CASES = {
    "rk4": dict(),
    "rkc-located": dict(solver=jf.RKC(rtol=1e-9), crossing="located"),
    "recommended": dict(jf.RECOMMENDED),  # the hybrid RKC: RK4 and RKC2 steps in one run
    "rk4-energy-free": dict(criterion="energy", walls="free"),
}


# by default the recommended method (the hybrid RKC, located crossings: both kinds of step);
# the paper's RK4 (also checked by default through the scaling law and central differences
# below), plain RKC and the energy criterion: slow
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c != "recommended" else c
                                  for c in CASES])
def test_engine_derivative_equals_the_jax_loop(case):
    """jax.jacfwd of a whole run on the C engine (five directions: two engine calls) equals the
    pure-JAX loop's jacfwd of the same run, direction by direction, to rounding."""
    kw = CASES[case]
    lat = jf.Lattice(9, 8)
    soft = jf.draw_soft(jax.random.PRNGKey(3), lat, 0.25)
    x = X0 if case != "rk4-energy-free" else X0.at[3].set(0.05)
    fc, fx = (_observables(lat, soft, b, **kw) for b in ("ffi", "xla"))
    Jc = np.asarray(jax.jacfwd(fc)(x))
    # the JAX loop's values and jacfwd from one program (its primal is not batched)
    yx, Jx = jax.vmap(lambda v: jax.jvp(fx, (x,), (v,)), out_axes=(None, 1))(jnp.eye(x.size))
    Jx = np.asarray(Jx)
    assert np.allclose(fc(x), yx, rtol=1e-10, atol=1e-12)
    scale = np.abs(Jx).max(axis=1, keepdims=True)  # per observable
    assert np.all(np.abs(Jc - Jx) <= 1e-8 * scale + 1e-12), (Jc, Jx)
    assert np.abs(Jc).max() > 1e-2
    if kw.get("solver") is not None:  # an adaptive method's dt only sets step sizes: held fixed
        assert np.all(Jc[:, 4] == 0)


def test_engine_derivative_matches_finite_differences(small):
    """The engine's jvp (the paper's method) against central differences of the engine's own
    runs, in each direction: the cut order does not change within the steps."""
    soft = jf.draw_soft(jax.random.PRNGKey(3), small, 0.25)
    f = _observables(small, soft, "ffi")
    J = np.asarray(jax.jacfwd(f)(X0))
    for i, name in enumerate(PARAMS[:4]):
        h = 1e-6 * float(X0[i])
        e = jnp.zeros(5).at[i].set(h)
        fd = (np.asarray(f(X0 + e)) - np.asarray(f(X0 - e))) / (2 * h)
        # sigma_max, eps_max, E_s, E_r, break times and strain, a break's energy, a curve point;
        # sums over many breaks carry O(h^2) errors of ~1e-3 (as in test_derivatives)
        rtol = np.array([2e-5, 1e-4, 1e-3, 3e-3, 2e-5, 2e-5, 2e-5, 1e-3, 1e-4])
        assert np.all(np.abs(J[:, i] - fd) <= rtol * np.abs(fd) + 1e-7 * np.abs(J).max()), (name, J[:, i], fd)


def test_scaling_law_of_the_model(small):
    """Scaling every spring constant and the threshold by c at fixed vs is a change of time
    unit: Q(c k, c thr, vs, dt) = c^p Q(k, thr, vs / c, c dt) exactly (also for the discrete
    RK4 steps), p = 1 for stresses and energies, 0 for strains, -1 for times. At c = 1:
    jvp along (k, thr) = p Q + jvp along (vs -> -vs, dt -> dt). Ties the engine's k, threshold,
    vs and dt tangents together, independently of the JAX loop."""
    soft = jf.draw_soft(jax.random.PRNGKey(5), small, 0.3)
    k = jnp.asarray(jf.spring_constants(soft, 10.0, 1.0))

    def f(k, thr, vs, dt):
        r = jf.simulate(k, small, vs=vs, threshold=thr, dt=dt)
        return jnp.stack([r.sigma_max, r.E_s, r.E_r, r.eps_max, r.break_eps[4], r.break_time[0], r.break_time[9]])

    p = np.array([1, 1, 1, 0, 0, -1, -1])
    x = (k, 1.0, 2e-2, 1e-2)
    q, along_k = jax.jvp(f, x, (k, 1.0, 0.0, 0.0))
    _, along_t = jax.jvp(f, x, (jnp.zeros_like(k), 0.0, -2e-2, 1e-2))
    lhs, rhs = np.asarray(along_k), p * np.asarray(q) + np.asarray(along_t)
    assert np.allclose(lhs, rhs, rtol=1e-8, atol=1e-10), (lhs, rhs)
    assert np.abs(np.asarray(along_t)).min() > 1e-4  # every term is exercised


def test_directions_beyond_one_engine_call(small):
    """jacfwd packs directions MAX_TANGENTS per engine call: nine directions (three calls) give
    the same columns as one jvp each."""
    from jaxfrac.engine.c_engine import MAX_TANGENTS

    soft = jf.draw_soft(jax.random.PRNGKey(3), small, 0.25)
    k0 = jnp.asarray(jf.spring_constants(soft, 10.0, 1.0))
    rng = np.random.default_rng(0)
    V = jnp.asarray(rng.normal(size=(2 * MAX_TANGENTS + 1, k0.shape[0])))

    def f(z):
        r = jf.simulate(k0 + V.T @ z, small, vs=2e-2)
        return jnp.stack([r.sigma_max, r.E_s, r.break_time[3]])

    z = jnp.zeros(V.shape[0])
    J = np.asarray(jax.jacfwd(f)(z))
    for i in (0, MAX_TANGENTS - 1, MAX_TANGENTS, V.shape[0] - 1):
        _, col = jax.jvp(f, (z,), (jnp.zeros_like(z).at[i].set(1.0),))
        assert np.allclose(J[:, i], col, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_full_size_sensitivities_match_finite_differences():
    """51 x 50, r = 0.1, k = 10 (the headline point), the recommended method: d/dk1, d/dk2 and
    d/dvs of sigma_max, eps_max and E_s on two samples against central differences, to 1e-4,
    in every direction whose +-h runs cut the same springs in the same order.

    eps_max is held to 1e-4 only where the stress peak sits at a cut. At a smooth maximum
    between cuts (seed 1 here) eps_max is the strain of the step where the sampled curve peaks:
    its pathwise derivative holds the adaptive steps fixed, while the +-h runs choose their own
    steps, and unlike sigma_max (stationary there) eps_max moves with them to first order
    (0.5% on seed 1's d/dk2 with the 4-lane kernel): there the check is 2%."""
    L = jf.Lattice()
    checked = 0
    for seed in (0, 1):
        soft = jf.draw_soft(jax.random.PRNGKey(seed), L, 0.1)

        def run(x):
            return jf.simulate(jf.spring_constants(soft, x[0], x[1]), L, vs=x[2], solver=jf.RKC(rtol=1e-11),
                               crossing="located", crossing_tol=1e-12)

        def values(r):  # sigma_max, eps_max, E_s of one run
            return jnp.stack([r.sigma_max, r.eps_max, r.E_s])

        def f(x):
            return values(run(x))

        def observed(r):  # the observables and the cut order of one run
            return np.asarray(values(r)), tuple(np.asarray(r.break_spring)[: int(r.n_cut)])

        x = jnp.array([10.0, 1.0, 1e-3])
        r0 = run(x)
        _, cuts0 = observed(r0)
        at_cut = np.min(np.abs(np.asarray(r0.break_eps)[: int(r0.n_cut)] - float(r0.eps_max))) < 1e-9
        rtol = np.array([1e-4, 1e-4 if at_cut else 2e-2, 1e-4])  # sigma_max, eps_max, E_s
        J = np.asarray(jax.jacfwd(f)(x))
        for i in range(3):
            h = 1e-5 * float(x[i])
            e = jnp.zeros(3).at[i].set(h)
            (fp, cp), (fm, cm) = observed(run(x + e)), observed(run(x - e))
            if not cp == cuts0 == cm:
                continue  # a near-tie changed the cut order within +-h: no limit to compare with
            checked += 1
            fd = (fp - fm) / (2 * h)
            assert np.all(np.abs(J[:, i] - fd) <= rtol * np.abs(fd) + 1e-9), (seed, i, at_cut, J[:, i], fd)
    assert checked >= 3


def _ensemble_case(small, n=6):
    from jaxfrac.run import sensitivities as _sensitivity

    softs = np.stack([np.asarray(jf.draw_soft(jax.random.PRNGKey(10 + s), small, 0.25)) for s in range(n)])
    ks = np.where(softs, 1.0, 10.0)
    tangents = {p: _sensitivity.for_parameter(p, softs, ks) for p in ("k1", "k2", "vs")}
    return softs, ks, tangents


def test_ensemble_sensitivities_equal_each_samples_derivative(small):
    """run_ensemble(tangents=...) through 8 lanes, refilled as samples finish, gives every
    sample the derivative jax.jvp gives the sample alone (k1: the hard constant, k2: the soft
    one)."""
    softs, ks, tangents = _ensemble_case(small, 10)
    res, d = jf.run_ensemble(ks, small, vs=2e-2, lanes=8, tangents=tangents)
    for i in (0, 8, 9):  # a first lane, and the two samples started in refilled lanes
        def f(k1, k2, vs, i=i):
            r = jf.simulate(jf.spring_constants(softs[i], k1, k2), small, vs=vs)
            return jnp.stack([r.sigma_max, r.eps_max, r.E_s, r.E_r, r.eps_end])

        for p, t in zip(("k1", "k2", "vs"), np.eye(3)):
            _, jv = jax.jvp(f, (10.0, 1.0, 2e-2), tuple(t))
            got = [d[p][name][i] for name in ("sigma_max", "eps_max", "E_s", "E_r", "eps_end")]
            assert np.allclose(got, jv, rtol=1e-12, atol=1e-14), (i, p, got, jv)


@pytest.mark.slow
def test_ensemble_sensitivities_on_the_jax_loop(small):
    """The pure-JAX loop's ensemble (2 lanes, refilled) gives the C engine's sensitivities."""
    from jaxfrac.run import sensitivities as _sensitivity

    softs, ks, _ = _ensemble_case(small)
    three = {p: _sensitivity.for_parameter(p, softs[:3], ks[:3]) for p in ("k1", "k2", "vs")}
    _, dx = jf.run_ensemble(ks[:3], small, vs=2e-2, lanes=2, tangents=three, backend="xla")
    _, d = jf.run_ensemble(ks[:3], small, vs=2e-2, tangents=three)
    for p in three:
        assert np.allclose(dx[p]["sigma_max"], d[p]["sigma_max"], rtol=1e-8)


@pytest.mark.slow  # by default: a checkpointed ensemble resumes to the bit (test_robustness)
def test_ensemble_sensitivities_survive_an_interruption(small, tmp_path):
    """Stopped with some samples done and others in flight, resumed from the checkpoint: the
    sensitivities are those of an uninterrupted run, to the bit."""
    from jaxfrac.run.ensemble import EnsembleInterrupted

    softs, ks, tangents = _ensemble_case(small)
    kw = dict(vs=2e-2, lanes=2, chunk_seconds=0.005, tangents=tangents)
    _, ref = jf.run_ensemble(ks, small, **kw)
    ck = tmp_path / "run.ckpt"
    seen = {}
    with pytest.raises(EnsembleInterrupted):
        jf.run_ensemble(ks, small, checkpoint=ck, stop=lambda: seen.get("done", 0) >= 2, progress=seen.update, **kw)
    with pytest.raises(jf.InputError, match="other sensitivities"):
        jf.run_ensemble(ks, small, checkpoint=ck, **{**kw, "tangents": {"vs": tangents["vs"]}})
    _, d = jf.run_ensemble(ks, small, checkpoint=ck, **kw)
    for p in ref:
        for name in ref[p]:
            assert np.array_equal(d[p][name], ref[p][name]), (p, name)


def test_cli_sensitivities_are_written_and_summarised(tmp_path):
    """jaxfrac run --sensitivity writes d/PARAM/NAME per sample, equal to the derivative of
    the same samples by jax.jvp, and prints their ensemble means."""
    from jaxfrac import io
    from jaxfrac.physics.disorder import ensemble_soft

    out = tmp_path / "s.h5"
    p = jaxfrac_cli("run", "--cols", "11", "--rows", "10", "--samples", "3", "--vs", "2e-2", "--solver", "rk4",
                    "--sensitivity", "k1", "--sensitivity", "threshold", "--out", out, "--no-plot", "--quiet")
    assert p.returncode == 0, p.stderr
    assert "dsigma_max/dk1" in p.stdout and "dE_r/dthreshold" in p.stdout
    f = io.read_results(out)
    assert f.attrs["sensitivities"] == "k1,threshold"
    assert f.attrs["backend"] == "ffi" and f.attrs["kernel_lanes"] == jf.engine.kernel.lanes()  # provenance of the floats
    L = f.lattice
    soft = ensemble_soft(0, L, 0.1, 3)
    for i in range(3):
        def g(k1, thr, i=i):
            return jf.simulate(jf.spring_constants(soft[i], k1, 1.0), L, vs=2e-2, threshold=thr, walls="free").sigma_max

        _, a = jax.jvp(g, (10.0, 1.0), (1.0, 0.0))
        _, b = jax.jvp(g, (10.0, 1.0), (0.0, 1.0))
        assert np.isclose(f["d/k1/sigma_max"][i], a, rtol=1e-10) and np.isclose(f["d/threshold/sigma_max"][i], b, rtol=1e-10)
