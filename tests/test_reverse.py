"""Reverse mode through whole fracture runs (jf.sensitivity_map): against forward mode along
random directions, against central finite differences, and against the scaling identity
sigma_max(c k, c vs, c thr, dt / c) = c sigma_max(k, vs, thr, dt)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf

from conftest import BACKENDS

OBS = ("sigma_max", "E_s", "E_r")


def _sample(L, r=0.25, seed=3):
    return np.asarray(jf.spring_constants(jf.draw_soft(jax.random.PRNGKey(seed), L, r), 10.0, 1.0))


def _observables(L, backend="xla", **opts):
    def f(k, vs=opts.get("vs", 1e-3), threshold=1.0, dt=opts.get("dt", 1e-2)):
        o = {**opts, "vs": vs, "threshold": threshold, "dt": dt}
        r = jf.simulate(k, L, backend=backend, **o)
        return jnp.stack([r.sigma_max, r.E_s, r.E_r])

    return f


def _fd(L, k, springs, h, opts):
    """Central differences of (sigma_max, E_s, E_r) in the constants of ``springs`` (one batch),
    and whether every perturbed run cut the same springs in the same order as the unperturbed."""
    ks = np.repeat(k[None], 2 * len(springs) + 1, 0)
    for j, i in enumerate(springs):
        ks[2 * j, i] += h
        ks[2 * j + 1, i] -= h
    res = jf.simulate_batch(ks, L, backend=BACKENDS[-1], **opts)
    obs = np.stack([np.asarray(getattr(res, n)) for n in OBS], 1)
    fd = (obs[0:-1:2] - obs[1:-1:2]) / (2 * h)
    cuts = np.asarray(res.break_spring)
    same = all(np.array_equal(c, cuts[-1]) for c in cuts)
    return fd.T, same


def test_rk4_reverse_equals_forward_mode_finite_differences_and_the_scaling_identity():
    L = jf.Lattice(8, 6)
    k = _sample(L)
    opts = dict(vs=2e-2)
    s = jf.sensitivity_map(k, L, observable=OBS, block=32, **opts)
    assert s.grad.shape == (3, L.n_springs) and s.info.status == "disconnected" and s.info.n_cut > 5
    assert s.info.n_checkpoints == -(-s.info.n_steps // 32)
    # forward mode on the C engine where it is built (its tangents share no code with reverse
    # mode, and no pure-JAX tangent loop is compiled; the JAX loop's jvp equals the C engine's:
    # tests/test_sensitivities.py)
    f = _observables(L, backend=BACKENDS[-1], **opts)
    p = (jnp.asarray(k), 2e-2, 1.0, 1e-2)  # k, vs, threshold, dt

    # forward mode along random directions of k: <grad, d> = jvp; and the scaling identity:
    # k -> c k, vs -> c vs, threshold -> c threshold, dt -> dt / c is the same discrete run in
    # rescaled time, with every observable times c (degree 1), so by Euler
    #   <grad_k, k> = value - (vs d/dvs + thr d/dthr - dt d/ddt) value,
    # the second term a jvp in the three run parameters. All four directions in one vmapped jvp.
    rng = np.random.default_rng(0)
    d = rng.normal(size=(3,) + k.shape)
    dk = jnp.concatenate([jnp.asarray(d), jnp.zeros((1,) + k.shape)])
    scalars = [jnp.array([0.0, 0.0, 0.0, x]) for x in (2e-2, 1.0, -1e-2)]  # d vs, d threshold, d dt
    jv = np.asarray(jax.vmap(lambda *t: jax.jvp(f, p, t)[1])(dk, *scalars))  # (direction, observable)
    y = np.asarray(f(*p))
    # the normal run's observables (to rounding, where f runs on the other engine)
    np.testing.assert_allclose(s.value, y, rtol=1e-13 if BACKENDS[-1] == "xla" else 1e-10)
    np.testing.assert_allclose(s.grad @ d.T, jv[:3].T, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(s.grad @ k, s.value - jv[3], rtol=1e-9)

    # springs of the initial crack: exactly zero
    crack = ~np.asarray(L.initial_alive)
    assert crack.sum() > 0 and np.all(s.grad[:, crack] == 0.0)

    # central differences on the largest-|gradient| springs and two more (same cuts, same order);
    # sigma_max to 1e-5. (E_s and E_r sum over every step and cut: per spring, their differences
    # carry O(h^2) terms of ~1e-2 relative, so forward mode above is their check.)
    springs = list(np.argsort(-np.abs(s.grad[0]))[:3]) + list(rng.choice(np.flatnonzero(~crack), 2, replace=False))
    fd, same = _fd(L, k, springs, 1e-5, opts)
    assert same
    np.testing.assert_allclose(s.grad[0, springs], fd[0], rtol=1e-5, atol=1e-9)


@pytest.mark.slow  # ~40 s of compilation on 2 cores; the RKC VJP itself is in the next test
def test_adaptive_rkc_reverse_equals_forward_mode():
    """RKC with the linear crossing rule: the step sizes and stages held fixed, the same
    pathwise derivative as jax.jvp (the stage loop runs through AdjointRKC's VJP)."""
    L = jf.Lattice(8, 6)
    k = _sample(L, seed=4)
    opts = dict(vs=2e-2, solver=jf.RKC(rtol=1e-9))
    s = jf.sensitivity_map(k, L, observable=("sigma_max", "E_s"), **opts)
    f = lambda kk: _observables(L, **opts)(kk)[:2]  # noqa: E731
    np.testing.assert_allclose(s.value, np.asarray(f(jnp.asarray(k))), rtol=1e-13)  # the normal run's
    rng = np.random.default_rng(1)
    for _ in range(2):
        d = rng.normal(size=k.shape)
        _, jv = jax.jvp(f, (jnp.asarray(k),), (jnp.asarray(d),))
        np.testing.assert_allclose(s.grad @ d, np.asarray(jv), rtol=1e-8, atol=1e-12)


def test_adjoint_rkc_step_is_the_transpose_of_its_jvp():
    """One RKC step (variable stages per lane) of the pure-JAX engine: the VJP of AdjointRKC
    against the JVP of RKC, <w, J v> both ways, with respect to positions, velocities, spring
    constants and the step size."""
    from jaxfrac.methods.integrators import AdjointRKC
    from jaxfrac.engine.step import StepSpec, evaluate, trial_step

    L = jf.Lattice(8, 6)
    rng = np.random.default_rng(2)
    B = 2
    u = 0.01 * rng.normal(size=(2, L.cols, L.rows, B)) * L.particle_valid[..., None]
    k = np.stack([L.springs_to_grid(_sample(L, seed=s) * L.initial_alive) for s in (5, 6)], -1)
    act, vs, thr = np.ones(B, bool), np.full(B, 1e-2), np.full(B, 10.0)
    stages = jnp.array([3, 7], jnp.int32)

    def step(sol, u, k, h, vs=jnp.asarray(vs), thr=jnp.asarray(thr)):
        spec = StepSpec(L, sol, "free", "force", "xla")
        v = evaluate(spec, u, k, vs, act).v
        o = trial_step(spec, u, v, k, h, vs, thr, act, stages)
        return o.u, o.sigma

    x = (jnp.asarray(u), jnp.asarray(k), jnp.array([0.3, 0.8]))
    t = (jnp.asarray(rng.normal(size=u.shape) * L.particle_valid[..., None]), jnp.asarray(rng.normal(size=k.shape)),
         jnp.array([1.0, -0.5]))
    w = (jnp.asarray(rng.normal(size=u.shape)), jnp.asarray(rng.normal(size=(2, B))))
    primal, jv = jax.jit(lambda x, t: jax.jvp(lambda *a: step(jf.RKC(), *a), x, t))(x, t)  # one program

    @jax.jit  # as sensitivity_map uses it: vs and thr traced (AdjointRKC's closure conversion)
    def reverse(x, w, vs, thr):
        o, vjp = jax.vjp(lambda *a: step(AdjointRKC(), *a, vs=vs, thr=thr), *x)
        return o, vjp(w)

    primal2, back = reverse(x, w, jnp.asarray(vs), jnp.asarray(thr))
    for p, q in zip(primal, primal2):  # the same stages (the floats up to XLA's fusion)
        np.testing.assert_allclose(p, q, rtol=1e-11, atol=1e-15)
    lhs = sum(jnp.vdot(a, b) for a, b in zip(w, jv))
    rhs = sum(jnp.vdot(a, b) for a, b in zip(back, t))
    np.testing.assert_allclose(float(lhs), float(rhs), rtol=1e-11)


@pytest.mark.slow  # ~40 s of compilation on 2 cores
def test_located_crossings_against_finite_differences():
    """Located crossings (here RK4, located to 1e-10 thr): the crossing time's derivative comes
    from the implicit function theorem, i.e. the exact crossing's; at a tight crossing_tol it is
    also what finite differences of the run measure."""
    L = jf.Lattice(8, 6)
    k = _sample(L)
    opts = dict(vs=2e-2, crossing="located", crossing_tol=1e-10)
    s = jf.sensitivity_map(k, L, **opts)
    springs = list(np.argsort(-np.abs(s.grad))[:3])
    fd, same = _fd(L, k, springs, 1e-5, opts)
    assert same
    np.testing.assert_allclose(s.grad[springs], fd[0], rtol=1e-6)


def test_bad_inputs():
    L = jf.Lattice(8, 6)
    k = _sample(L)
    with pytest.raises(jf.InputError):
        jf.sensitivity_map(k, L, observable="eps_max")
    with pytest.raises(jf.InputError):
        jf.sensitivity_map(k, L, backend="ffi")
    with pytest.raises(jf.InputError):
        jf.sensitivity_map(k[:-1], L)


@pytest.mark.slow  # ~30 s: a network compiles its own reverse program
def test_reverse_on_a_random_network_equals_forward_mode():
    """A random (Delaunay) network: the value is the normal run's, <grad, d> equals jax.jvp of
    simulate along random directions (the same pathwise derivative), the scaling identity
    <grad_k, k> = value - (vs d/dvs + thr d/dthr - dt d/ddt) value holds, and the springs of the
    network's crack have zero gradient."""
    from jaxfrac.physics import network as nw

    net = nw.random(9, 7, seed=2)
    n_springs = len(net.springs)
    k = np.where(np.random.default_rng(1).random(n_springs) < 0.3, 1.0, 10.0)
    s = jf.sensitivity_map(k, net, observable=("sigma_max", "E_s"), block=32, vs=2e-2)
    assert s.info.status == "disconnected" and s.info.n_cut > 5
    f = lambda kk, vs=2e-2, thr=1.0, dt=1e-2: (lambda r: jnp.stack([r.sigma_max, r.E_s]))(  # noqa: E731
        jf.simulate(kk, net, vs=vs, threshold=thr, dt=dt, backend="xla"))
    p = (jnp.asarray(k), 2e-2, 1.0, 1e-2)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2, n_springs))
    dk = jnp.concatenate([jnp.asarray(d), jnp.zeros((1, n_springs))])
    scalars = [jnp.array([0.0, 0.0, x]) for x in (2e-2, 1.0, -1e-2)]
    jv = np.asarray(jax.vmap(lambda *t: jax.jvp(f, p, t)[1])(dk, *scalars))
    np.testing.assert_allclose(s.value, np.asarray(f(*p)), rtol=1e-13)
    np.testing.assert_allclose(s.grad @ d.T, jv[:2].T, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(s.grad @ k, s.value - jv[2], rtol=1e-9)
    crack = np.asarray(net.crack)
    assert crack.sum() > 0 and np.all(s.grad[:, crack] == 0.0)


@pytest.mark.slow
def test_full_size_reverse_equals_forward_mode():
    """51 x 50, r = 0.1, k = 10 (v_s = 1e-2 to keep it to minutes): one random direction."""
    L = jf.Lattice(51, 50)
    k = np.asarray(jf.ensemble_spring_constants(0, L, 0.1, 10.0, 1)[0])
    opts = dict(vs=1e-2)
    s = jf.sensitivity_map(k, L, **opts)
    d = np.random.default_rng(0).normal(size=k.shape)
    f = lambda kk: jf.simulate(kk, L, backend="xla", **opts).sigma_max  # noqa: E731
    v, jv = jax.jvp(f, (jnp.asarray(k),), (jnp.asarray(d),))
    assert float(v) == pytest.approx(float(s.value), rel=1e-13)
    np.testing.assert_allclose(s.grad @ d, float(jv), rtol=1e-8)
    assert np.all(s.grad[~np.asarray(L.initial_alive)] == 0.0)
    assert s.info.peak_bytes_estimate < 4 * 2**30
