"""Derivatives: forward mode through whole fracture runs (across breaks) against central finite
differences; reverse mode in the elastic regime."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf

from conftest import BACKENDS, BACKENDS_XLA_SLOW


def _observables(L, soft, backend):
    def f(k1, k2, vs):
        r = jf.simulate(jf.spring_constants(soft, k1, k2), L, vs=vs, backend=backend)
        return jnp.stack([r.sigma_max, r.eps_max, r.E_s, r.E_r, r.break_time[0], r.break_time[5]])

    return f


@pytest.mark.slow  # the pure-JAX loop's jvp; the default suite checks the engine's (test_sensitivities.py)
def test_jvp_matches_finite_differences():
    L = jf.Lattice(8, 6)
    soft = jf.draw_soft(jax.random.PRNGKey(3), L, 0.25)
    f = _observables(L, soft, "xla")
    fd_f = _observables(L, soft, BACKENDS[-1])  # primal runs on the fast backend
    p = (10.0, 1.0, 2e-2)
    for tangent in [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 2e-2)]:
        _, jv = jax.jvp(f, p, tangent)
        h = 1e-6
        fd = (fd_f(*(a + h * t for a, t in zip(p, tangent))) - fd_f(*(a - h * t for a, t in zip(p, tangent)))) / (2 * h)
        # sigma_max, eps_max, E_s, E_r, two break times. The energies sum over many breaks and
        # their central differences carry O(h^2) errors of ~1e-3 (checked by refining h).
        rtol = np.array([2e-5, 1e-4, 1e-3, 3e-3, 2e-5, 2e-5])
        assert np.all(np.abs(np.asarray(jv) - fd) <= rtol * np.abs(fd) + 1e-9), (tangent, jv, fd)
        assert np.abs(np.asarray(jv)).max() > 1e-3  # a derivative that is not trivially zero


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_c_kernel_derivative_rule_matches_reference():
    """jvp of one C-kernel trial step (custom rule) equals jvp of the pure-JAX step, including
    the crossing time of the first spring over threshold, and matches finite differences."""
    from jaxfrac.engine.step import StepSpec, evaluate, trial_step

    L = jf.Lattice(11, 10)
    rng = np.random.default_rng(7)
    B = 8
    u = 0.02 * L.grid_xy[0][..., None] * L.particle_valid[..., None] * np.ones(B)
    u = np.stack([u, 0.003 * rng.normal(size=u.shape) * L.particle_valid[..., None]])
    k = np.stack([L.springs_to_grid(np.where(rng.random(L.n_springs) < 0.3, 1.0, 10.0) * L.initial_alive)
                  for _ in range(B)], -1)
    act = np.ones(B, bool)
    outs = {}
    for backend in ("ffi", "xla"):
        spec = StepSpec(L, jf.RK4(), "free", "force", backend)
        s0 = np.asarray(evaluate(spec, u, k, np.full(B, 2.0), act).s).reshape(-1, B)
        thr = s0.max(0) + 1e-2

        def f(scale, vs, spec=spec, thr=thr):
            v = evaluate(spec, u, k * scale, vs, act).v
            o = trial_step(spec, u, v, k * scale, jnp.full(B, 0.01), vs, thr, act)
            return o.u, o.sigma, o.frac

        outs[backend] = jax.jvp(f, (1.0, jnp.full(B, 2.0)), (1.0, jnp.full(B, 0.5)))
        if backend == "ffi":
            h = 1e-6
            fd = [(a - b) / (2 * h) for a, b in zip(f(1 + h, jnp.full(B, 2.0 + 0.5 * h)), f(1 - h, jnp.full(B, 2.0 - 0.5 * h)))]
            assert np.asarray(outs[backend][0][2]).max() < 1  # some lanes crossed
            for t, d in zip(outs[backend][1], fd):
                assert np.allclose(t, d, rtol=1e-5, atol=1e-8)
    for p, q in zip(jax.tree.leaves(outs["ffi"]), jax.tree.leaves(outs["xla"])):
        assert np.allclose(p, q, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_reverse_mode_in_the_elastic_regime(backend):
    L = jf.Lattice(11, 10, crack=False)
    soft = jf.draw_soft(jax.random.PRNGKey(1), L, 0.3)

    def sigma(k1, k2, vs):
        k = jf.spring_constants(soft, k1, k2)
        out = jf.elastic_response(k, L, strain=0.01, n_steps=1000, vs=vs, walls="compressible", backend=backend)
        return out.sigma

    p = (10.0, 1.0, 1e-3)
    g = jax.grad(sigma, argnums=(0, 1, 2))(*p)
    for i, gi in enumerate(g):
        h = 1e-6 * p[i]
        hi = list(p); lo = list(p)
        hi[i] += h; lo[i] -= h
        fd = (sigma(*hi) - sigma(*lo)) / (2 * h)
        assert np.isclose(gi, fd, rtol=1e-6), (i, gi, fd)
    assert not bool(jf.elastic_response(jf.spring_constants(soft, 10.0, 1.0), L, strain=0.01, n_steps=1000,
                                        walls="compressible").exceeded)


def test_jacfwd_through_a_fracture_run():
    L = jf.Lattice(8, 6)
    soft = jf.draw_soft(jax.random.PRNGKey(5), L, 0.3)

    def f(p):
        r = jf.simulate(jf.spring_constants(soft, p[0], p[1]), L, vs=2e-2)
        return jnp.stack([r.sigma_max, r.E_r])

    p = jnp.array([10.0, 1.0])
    J = jax.jacfwd(f)(p)
    for i in range(2):
        _, col = jax.jvp(f, (p,), (jnp.eye(2)[i],))
        assert np.allclose(J[:, i], col, rtol=1e-10)
    assert J.shape == (2, 2) and np.all(np.isfinite(J))
