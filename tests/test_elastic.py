"""Elastic response: Young's modulus and Poisson ratio against an independent static solve and
the bulk values 2k/sqrt(3) and 1/3; convergence orders of RK4 and Euler."""

import numpy as np
import pytest

import jaxfrac as jf

from conftest import disorder


@pytest.mark.parametrize("shape,tol_Y,tol_nu", [((51, 50), 2e-3, 2e-3), ((101, 100), 1e-3, 1e-3)])
def test_static_limit_approaches_bulk_values(shape, tol_Y, tol_nu):
    """Uniform lattice: Y -> 2k/sqrt(3) and nu -> 1/3 up to O(1/n) edge corrections."""
    L = jf.Lattice(*shape, crack=False)
    k = 10.0
    st = jf.static_response(np.full(L.n_springs, k), L)
    assert abs(st.youngs_modulus / (2 * k / np.sqrt(3)) - 1) < tol_Y
    assert abs(st.poisson_ratio - 1 / 3) < tol_nu


def _initial_modulus(res, lo=1e-3, hi=6e-3):
    e, s = res.curve()
    m = (e > lo) & (e < hi)
    return np.polyfit(e[m], s[m], 2)[1]  # slope at eps -> 0 (the curve bends: geometric nonlinearity)


@pytest.mark.parametrize("r", [0.0, 0.3])
def test_dynamic_youngs_modulus_and_poisson_ratio(r):
    """Slow walls (v_s = 1e-4, compressible, no crack): the dynamics reproduce the static
    solution (an independent sparse solve) to 1e-3 in Y and 0.01 in nu."""
    L = jf.Lattice(21, 20, crack=False)
    k = np.full(L.n_springs, 10.0) if r == 0 else disorder(L, r, seed=4)
    st = jf.static_response(k, L)
    res = jf.simulate(k, L, vs=1e-4, walls="compressible", max_strain=0.006)
    assert res.status_names() == ["max_strain"] and int(res.n_cut) == 0
    assert abs(_initial_modulus(res) / st.youngs_modulus - 1) < 1e-3
    if r == 0:
        assert abs(st.youngs_modulus / (20 / np.sqrt(3)) - 1) < 5e-3  # 21 x 20 edge correction
        mid = L.particle_cr[:, 0] == 10
        uy = np.asarray(res.xy_end)[mid, 1] - L.xy[mid, 1]
        nu = -np.polyfit(L.xy[mid, 1], uy, 1)[0] / float(res.eps_end)
        assert abs(nu - st.poisson_ratio) < 0.01
        assert abs(nu - 1 / 3) < 0.01


def _final_positions(k, L, dt, solver, T=6.4):
    n = int(round(T / dt))
    res = jf.simulate(k, L, vs=2e-2, dt=dt, solver=solver, max_steps=n, max_strain=10.0, check=False)
    assert np.isclose(float(res.t_end), T) and int(res.n_cut) == 0
    return np.asarray(res.xy_end)


@pytest.mark.parametrize("solver,dts,order", [("rk4", [0.2, 0.1, 0.05], 4), ("heun", [0.08, 0.04, 0.02], 2),
                                              ("euler", [0.02, 0.01, 0.005], 1),
                                              (jf.RKC2(stages=4), [0.2, 0.1, 0.05], 2)])
def test_convergence_order(solver, dts, order):
    """Error at a fixed time, against a run with dt/8 of the finest: observed order of the
    solver on a short run without breaks (disordered soft lattice, walls moving)."""
    L = jf.Lattice(11, 10, crack=False)
    k = 1.0 + np.random.default_rng(0).random(L.n_springs)
    ref = _final_positions(k, L, dts[-1] / 8, solver)
    err = np.array([np.abs(_final_positions(k, L, dt, solver) - ref).max() for dt in dts])
    observed = np.log2(err[:-1] / err[1:])
    assert np.all(np.abs(observed - order) < 0.35), observed


def test_rk4_agrees_with_an_independent_adaptive_integrator():
    """Our fixed-step RK4 against diffrax's 8th-order Dormand-Prince at tight tolerances on the
    same equations of motion (an independent integrator; no breaks in this window)."""
    import diffrax
    import jax.numpy as jnp

    from jaxfrac.physics import forces as _kernels

    L = jf.Lattice(11, 10)
    k = disorder(L, 0.3, seed=8)
    vs, T = 2e-2, 3.0
    ours = jf.simulate(k, L, vs=vs, dt=0.01, max_steps=300, check=False)
    assert int(ours.n_cut) == 0
    kg = jnp.asarray(L.springs_to_grid(k * L.initial_alive))

    def rhs(t, u, args):
        return _kernels.grid_eval(u, kg, vs, lattice=L).velocity

    sol = diffrax.diffeqsolve(diffrax.ODETerm(rhs), diffrax.Dopri8(), 0.0, T, 0.01,
                              jnp.zeros((2,) + L.shape), stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-14),
                              max_steps=100_000)
    ref = L.xy + L.grid_to_particles(np.asarray(sol.ys[-1]))
    assert np.abs(np.asarray(ours.xy_end) - ref).max() < 1e-10
