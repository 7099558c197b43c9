"""The fourth-order stabilized method (jaxfrac.Stabilized4): its stored table against its
derivation (benchmarks/stabilized4.py), its order on the lattice's own ODE, its stability
intervals, and whole runs against RK4."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.methods import stabilized4 as s4
from jaxfrac.physics import forces

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import stabilized4 as derivation  # noqa: E402


def test_the_stored_table_is_the_derivation_and_of_order_four():
    """The first rows regenerate from the derivation (the grid search for (eps, alpha), the
    SLSQP solve for the finishing coefficients, the embedded estimate, the interval), and every
    stored row satisfies the eight order-4 conditions of the whole tableau with the Chebyshev
    part recomputed here in closed form (the full regeneration: -m slow)."""
    rows = derivation.derive(3)
    for r in rows[1:]:
        got = np.array(s4.TABLE[r["m"] - 1])
        want = np.array([r["eps"], r["alpha"], r["L"], *r["finish"], *r["estimate"]])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=f"m = {r['m']}")
    cheb = s4.tables()[0]
    for m, (eps, alpha, L, *rest) in enumerate(s4.TABLE, start=1):
        w0, w1, rows_m, _ = derivation.chebyshev_part(m, eps, alpha)
        assert cheb[m, 1, 0] == w1 / w0 and np.array_equal(cheb[m, 2:m + 1].reshape(-1, 3), np.reshape(rows_m, (-1, 3)))
        A, b = derivation.tableau(m, eps, alpha, rest[:10])
        assert np.abs(derivation.order4_residuals(A, b)).max() < 1e-13, m
    assert np.all(np.diff(s4.tables()[3]) > 0)  # the intervals grow with the degree


@pytest.mark.slow
def test_the_whole_table_regenerates():
    rows = derivation.derive(s4.MAX_DEGREE)
    for r in rows[1:]:
        np.testing.assert_allclose(np.array(s4.TABLE[r["m"] - 1]),
                                   np.array([r["eps"], r["alpha"], r["L"], *r["finish"], *r["estimate"]]),
                                   rtol=1e-9, atol=1e-12, err_msg=f"m = {r['m']}")


def test_fourth_order_on_the_lattice_ode(small):
    """The elastic loading of the 11 x 10 lattice from rest (walls pulled at v_s = 2e-2, no
    cut) to t = 1 in n fixed steps of degree m, against RK4 with 4000 steps: the observed order
    is 4 (the steps are short enough, h rho <= 1, to be past the stiff components' order
    reduction)."""
    kg = jnp.asarray(small.springs_to_grid(jf.spring_constants(jf.draw_soft(jax.random.PRNGKey(3), small, 0.1),
                                                               10.0, 1.0)))
    f = lambda u: forces.grid_eval(u, kg, 2e-2, lattice=small).velocity  # noqa: E731
    u0 = jnp.zeros((2,) + kg.shape[1:])
    sol = jf.Stabilized4()

    @jax.jit
    def run(n, m):
        kind = jnp.where(m == 0, 0, 1)
        step = lambda u: jax.lax.switch(kind, [lambda u, i=i: sol.trial(f, u, f(u), 1.0 / n, m, i)[0]  # noqa: E731
                                               for i in (0, 1)], u)
        return jax.lax.fori_loop(0, n, lambda i, u: step(u), u0)

    ref = jax.jit(lambda: jax.lax.fori_loop(0, 4000, lambda i, u: jf.RK4().step(f, u, f(u), 1 / 4000), u0))()
    for m in (0, 1, 3):
        errs = [float(jnp.abs(run(n, jnp.int32(m)) - ref).max()) for n in (32, 64, 128)]
        order = np.log2(errs[-2] / errs[-1])
        assert 3.7 <= order <= 4.4, (m, errs, order)


def test_stability_interval_of_every_stored_degree():
    """On y' = lambda y, one step of degree m: |R(h lambda)| <= 1 on [-0.99 L(m), 0] (and < 1
    at -0.99 L: damped), > 1 at -1.01 L(m) (grows), L(m) the interval the method claims."""
    sol = jf.Stabilized4()
    lim = s4.tables()[3]

    @jax.jit
    def R(z, m):
        return jax.lax.switch(jnp.where(m == 0, 0, 1),
                              [lambda z, i=i: sol.trial(lambda y: z * y, jnp.ones_like(z), z, 1.0, m, i)[0]
                               for i in (0, 1)], z)

    for m in range(s4.MAX_DEGREE + 1):
        L = lim[m]
        inside = np.abs(np.asarray(R(-np.linspace(0.0, 0.99 * L, 4001), jnp.int32(m))))
        assert inside.max() <= 1.0 + 1e-12 and inside[-1] < 1.0, (m, inside.max(), inside[-1])
        assert abs(float(R(jnp.array([-1.01 * L]), jnp.int32(m))[0])) > 1.0, m
    assert sol.stability_limit == lim[-1] and jf.Stabilized4(max_degree=3).stability_limit == lim[3]


@pytest.mark.slow  # by default: its order on the lattice ODE, its table and its stability intervals (above)
def test_ensemble_agrees_with_rk4_and_cuts_the_same_springs(small):
    """Three samples (11 x 10, v_s = 2e-2) run to fracture on the pure-JAX engine: the same
    cut sequence as RK4 at dt = 0.005 (located crossings, C engine where built), sigma_max and E_s within
    2e-6 relative. (At this lattice and speed sigma_max and E_s are read at the steps' ends: RK4 at
    dt = 0.01 and 0.005 differ by 9e-7, the recommended method and RK4 by up to 1.7e-6.) The
    C engine refuses the method; ``auto`` runs it on the JAX engine."""
    K = np.asarray(jf.ensemble_spring_constants(1, small, 0.1, 10.0, 3))
    backend = "ffi" if jf.engine.kernel.available() else "xla"
    ref = jf.simulate_batch(K, small, vs=2e-2, solver="rk4", dt=0.005, crossing="located", backend=backend)
    run = jf.simulate_batch(K, small, vs=2e-2, solver="stabilized4", crossing="located")
    assert np.all(np.asarray(run.status) == np.asarray(ref.status))
    assert np.array_equal(np.asarray(run.n_cut), np.asarray(ref.n_cut))
    for i in range(3):
        n = int(ref.n_cut[i])
        assert np.array_equal(np.asarray(run.break_spring)[i, :n], np.asarray(ref.break_spring)[i, :n]), i
    for name in ("sigma_max", "E_s"):
        np.testing.assert_allclose(np.asarray(getattr(run, name)), np.asarray(getattr(ref, name)), rtol=2e-6,
                                   err_msg=name)
    assert int(np.sum(run.n_evals)) < 0.35 * int(np.sum(ref.n_evals))  # and far fewer evaluations
    with pytest.raises(jf.InputError, match="pure-JAX engine only"):
        jf.simulate(K[0], small, vs=2e-2, solver="stabilized4", backend="ffi")


@pytest.mark.parametrize("solver", ["stabilized4", jf.RKC(hybrid=True)])
def test_reverse_mode_refuses_methods_whose_lanes_switch_variants(small, solver):
    """Reverse mode has an adjoint for the fixed-step methods and one-variant RKC only: a method
    that switches per step between variants (RK4 and its stabilized variant) is refused in one
    line before anything compiles, not failed inside JAX."""
    k = np.full(small.n_springs, 1.0)
    with pytest.raises(jf.InputError, match="no adjoint"):
        jf.sensitivity_map(k, small, vs=2e-2, solver=solver)
