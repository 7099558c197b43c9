"""The adaptive RKC method and located crossings: order, stability bound, the two engines,
agreement with a converged reference, crossings to their tolerance, the collapse guard, jvp."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.engine.loop import spectral_bound

from conftest import BACKENDS, BACKENDS_XLA_SLOW, disorder


# y' = lam y + (0, 1): a stiff and a slow mode, with the exact solution from y(0) = (1, 1)
LAM = jnp.array([-50.0, -0.3])


def _smooth_f(y):
    return LAM * y + jnp.array([0.0, 1.0])


def _smooth_exact(t):
    return jnp.array([np.exp(-50 * t), (1 - np.exp(-0.3 * t)) / 0.3 + np.exp(-0.3 * t)])


def _slow_errors(step, hs, estimate, y0):
    """Per h: the global error of the slow component at t = 4 (steps from (1, 1)) and the
    slow component of one step's error estimate from y0."""
    errs, ests = [], []
    for h in hs:
        y = jnp.array([1.0, 1.0])
        for _ in range(int(round(4.0 / h))):
            y = step(y, h)
        errs.append(abs(float(y[1] - _smooth_exact(4.0)[1])))
        ests.append(float(jnp.abs(estimate(y0, h))[1]))
    return errs, ests


def test_rkc_step_is_second_order_and_its_estimate_third():
    """On y' = -y + cos(t)-like smooth linear dynamics (a stiff and a slow mode), the s-stage
    RKC2 step's global error falls 4x per halving of h, and the error estimate of one step
    8x (local error O(h^3))."""
    f = _smooth_f
    sol = jf.RKC(rtol=1e-6)
    s = int(sol.stages_for(jnp.asarray(0.1), jnp.asarray(50.0))[0])  # stable for every h below

    def estimate(y0, h):
        y1 = sol.step(f, y0, f(y0), h, s)
        return 0.8 * (y0 - y1) + 0.4 * h * (f(y0) + f(y1))

    errs, ests = _slow_errors(jax.jit(lambda y, h: sol.step(f, y, f(y), h, s)), (0.1, 0.05, 0.025), estimate,
                              jnp.array([0.0, 1.0]))
    assert 3.5 < errs[0] / errs[1] < 4.5 and 3.5 < errs[1] / errs[2] < 4.5, errs
    assert 7.0 < ests[0] / ests[1] < 9.0 and 7.0 < ests[1] / ests[2] < 9.0, ests


def test_hybrid_rk4_step_is_fourth_order_and_its_embedded_estimate_third():
    """A hybrid RKC's RK4(3) step on the same smooth problem: its global error falls 16x per
    halving of h; the embedded estimate (h/6) (k4 - f(y1)) of one step 16x (the third-order
    solution's local error, O(h^4)); and it is that error: the fourth-order y1 is far closer to
    the exact solution than y^ = y1 - est, which is off by est to within 20%."""
    f, exact = _smooth_f, _smooth_exact
    sol = jf.RKC(rtol=1e-6, hybrid=True)
    assert bool(sol.uses_rk4(0.04, 50.0)) and not bool(sol.uses_rk4(0.06, 50.0))  # 1.1 h 50 <= 2.785

    def estimate(y0, h):
        y1, k4 = sol.rk4_step(f, y0, f(y0), h)
        return sol.rk4_estimate(h, k4, f(y1))

    errs, ests = _slow_errors(jax.jit(lambda y, h: sol.rk4_step(f, y, f(y), h)[0]), (0.04, 0.02, 0.01), estimate,
                              jnp.array([1.0, 1.0]))
    assert 14 < errs[0] / errs[1] < 18 and 14 < errs[1] / errs[2] < 18, errs
    assert 14 < ests[0] / ests[1] < 18 and 14 < ests[1] / ests[2] < 18, ests
    # the stiff component at h lambda = -0.25: y^ = y1 - est carries the error the estimate names
    h, y0 = 0.005, jnp.array([1.0, 1.0])
    y1, k4 = sol.rk4_step(f, y0, f(y0), h)
    est = sol.rk4_estimate(h, k4, f(y1))
    y_hat, y_ex = y1 - est, exact(h)
    assert abs(float(y1[0] - y_ex[0])) < 0.2 * abs(float(y_hat[0] - y_ex[0]))
    assert abs(float((y_hat[0] - y_ex[0]) / est[0]) + 1) < 0.2


def test_stages_cover_the_spectral_bound_and_no_more():
    """The stages chosen for h rho are stable for every eigenvalue in [-h rho, 0] (|R| <= 1 for
    the RKC stability polynomial evaluated by running the step on y' = lambda y), and one
    stage fewer is not."""
    sol = jf.RKC()
    for h_rho in (0.5, 3.0, 40.0, 600.0):
        s, h = sol.stages_for(jnp.asarray(h_rho / 66.0), jnp.asarray(66.0))
        s = int(s)
        z = -jnp.linspace(0, sol.margin * h_rho, 2000)

        def amp(stages):  # max |R(z)| over the interval: one step of y' = z y from y = 1, h = 1
            return float(jnp.abs(sol.step(lambda y: z * y, jnp.ones_like(z), z, 1.0, stages)).max())

        assert amp(s) <= 1.0 + 1e-9, (h_rho, s)
        if s > 2:
            assert amp(s - 1) > 1.0, (h_rho, s)


def test_hybrid_takes_rk4_only_where_rk4_is_stable():
    """The hybrid's choice is safe: wherever it takes RK4 (margin h rho within RK4's interval),
    the RK4 step run on y' = z y stays bounded (|R(z)| <= 1) for every z in [-margin h rho, 0],
    i.e. for every eigenvalue the spectral bound admits; just past the limit it takes RKC2, and
    there RK4 would amplify. Plain RKC never takes RK4."""
    sol, plain, rho = jf.RKC(hybrid=True), jf.RKC(), 66.0

    def amp(h_rho):  # max |R(z)| of classical RK4 over [-margin h rho, 0], unit step
        z = -jnp.linspace(0.0, sol.margin * h_rho, 4001)
        return float(jnp.abs(sol.rk4_step(lambda y: z * y, jnp.ones_like(z), z, 1.0)[0]).max())

    limit = jf.RK4.stability_limit / sol.margin  # the largest h rho the hybrid steps with RK4
    for h_rho in (0.1, 1.0, 2.0, 0.999 * limit):
        assert bool(sol.uses_rk4(h_rho / rho, rho)) and not bool(plain.uses_rk4(h_rho / rho, rho))
        assert amp(h_rho) <= 1.0 + 1e-12, h_rho
    for h_rho in (1.001 * limit, 3.0, 40.0):
        assert not bool(sol.uses_rk4(h_rho / rho, rho))
    assert amp(1.05 * limit) > 1.0  # past the interval RK4 amplifies


def test_spectral_bound_holds_on_a_stretched_disordered_lattice(small):
    """rho = 6 (k_max + T_max) bounds |lambda| of the Jacobian of the dynamics at a state near
    the peak (springs close to threshold), and is not loose by more than 2x there."""
    k = disorder(small, 0.3, k=3.0, seed=4)
    run = jf.simulate(k, small, vs=1e-2)
    target = 0.95 * float(run.sigma_max)
    res = jf.simulate(k, small, vs=1e-2, snapshot_stresses=(target,))
    from jaxfrac.physics import forces as _kernels

    xy = np.asarray(res.snap_xy[0])
    alive = np.asarray(res.snap_alive[0])
    u = jnp.asarray(small.particles_to_grid(xy) - small.grid_xy)
    kg = jnp.asarray(small.springs_to_grid(k * alive))
    f = lambda uu: _kernels.grid_eval(uu, kg, 0.0, lattice=small, walls="free", criterion="force").velocity  # noqa: E731
    J = jax.jacfwd(lambda x: f(x.reshape(u.shape)).ravel())(u.ravel())
    lam = np.abs(np.linalg.eigvals(np.asarray(J))).max()
    rho = float(spectral_bound(k.max(), 1.0, "force", "half", small))
    assert lam <= rho and lam > 0.5 * rho, (lam, rho)


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
# by default the hybrid (RKC and RK4(3) steps, located crossings, both controllers' rejections);
# plain RKC with the linear redo and with located crossings: slow
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c != "hybrid" else c
                                  for c in ("linear", "located", "hybrid")])
def test_engines_agree_for_rkc(small, case):
    """The C engine and the JAX loop take the same adaptive steps (accepted, rejected, stages)
    and cut the same springs, with values equal to rounding: RKC with the paper's linear redo,
    with located crossings, and the hybrid (RK4(3) steps in the transients; its evaluation
    count differs from plain RKC's: its RK4 steps were taken)."""
    K = np.stack([disorder(small, 0.1, seed=s) for s in (1, 2)])
    crossing = "linear" if case == "linear" else "located"
    solver = jf.RKC(rtol=1e-8, hybrid=case == "hybrid")
    runs = [jf.simulate_batch(K, small, vs=1e-2, solver=solver, crossing=crossing, backend=b) for b in ("xla", "ffi")]
    a, b = runs
    for name in ("n_steps", "n_evals", "n_reject", "n_cut", "status"):
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    assert np.array_equal(np.asarray(a.break_spring), np.asarray(b.break_spring))
    for name in ("sigma_max", "eps_max", "E_s", "E_r", "t_end"):
        np.testing.assert_allclose(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), rtol=1e-10)
    assert int(np.min(a.n_reject)) > 0  # the error control was exercised
    if case == "hybrid":
        plain = jf.simulate_batch(K, small, vs=1e-2, solver=jf.RKC(rtol=1e-8), crossing=crossing, backend="ffi")
        assert not np.array_equal(np.asarray(plain.n_evals), np.asarray(b.n_evals))


def test_rkc_matches_the_converged_reference_with_far_fewer_evaluations():
    """21 x 20, r = 0.1, v_s = 3e-3: RKC at rtol 1e-9 with located crossings against RK4 at
    dt = 2.5e-3 with crossings located to 1e-10: same cuts in the same order, sigma_max and
    E_r within 1e-6, E_s and eps_max within 1e-5 (relative), in at least 3x fewer evaluations than the
    paper's RK4 at dt = 0.01. The paper's linear redo is further off the reference. The hybrid
    (RK4(3) steps where RK4 is stable) meets the same bounds in fewer evaluations than RKC."""
    L = jf.Lattice(21, 20)
    k = disorder(L, 0.1, seed=3)
    backend = BACKENDS[-1]
    ref = jf.simulate(k, L, vs=3e-3, dt=2.5e-3, crossing="located", crossing_tol=1e-10, backend=backend)
    rkc = jf.simulate(k, L, vs=3e-3, solver="rkc", rtol=1e-9, crossing="located", backend=backend)
    paper = jf.simulate(k, L, vs=3e-3, backend=backend)
    n = int(ref.n_cut)
    assert n > 20 and int(rkc.n_cut) == n
    assert np.array_equal(np.asarray(rkc.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    rel = lambda r, name: abs(float(getattr(r, name)) / float(getattr(ref, name)) - 1)  # noqa: E731
    # eps_max is where a smooth maximum of sigma is sampled by the steps: resolved to a step's
    # length (the paper's RK4 at dt = 0.01 is 3e-6 off the reference there; docs)
    assert rel(rkc, "sigma_max") < 1e-6 and rel(rkc, "eps_max") < 1e-5, (rel(rkc, "sigma_max"), rel(rkc, "eps_max"))
    assert rel(rkc, "E_s") < 1e-5 and rel(rkc, "E_r") < 1e-6
    assert rel(paper, "E_r") > 10 * rel(rkc, "E_r")  # the linear redo leaves s off the threshold
    assert int(paper.n_evals) > 3 * int(rkc.n_evals), (int(paper.n_evals), int(rkc.n_evals))
    # the hybrid (RK4(3) steps in the post-cut transients): as accurate, in fewer evaluations
    hyb = jf.simulate(k, L, vs=3e-3, solver=jf.RKC(rtol=1e-9, hybrid=True), crossing="located", backend=backend)
    assert int(hyb.n_cut) == n and np.array_equal(np.asarray(hyb.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    assert rel(hyb, "sigma_max") < 1e-6 and rel(hyb, "E_r") < 1e-6 and rel(hyb, "E_s") < 1e-5
    assert int(hyb.n_evals) < int(rkc.n_evals), (int(hyb.n_evals), int(rkc.n_evals))


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_located_crossings_cut_at_the_threshold(small, backend):
    """Force rule: a cut spring's released energy is s^2 / 2k, so s at every cut instant is
    known. With located crossings, at every instant one cut spring sits within crossing_tol of
    the threshold and none below it; with the paper's linear redo they miss by far more."""
    k = disorder(small, 0.3, seed=5)
    worst = {}
    for crossing in ("located", "linear"):
        r = jf.simulate(k, small, vs=1e-2, crossing=crossing, crossing_tol=1e-7, backend=backend)
        n = int(r.n_cut)
        t = np.asarray(r.break_time)[:n]
        kc = k[np.asarray(r.break_spring)[:n]]
        s = np.sqrt(2 * kc * np.asarray(r.break_energy)[:n])
        gaps = []
        for ti in np.unique(t):
            si = s[t == ti]
            gaps.append(np.min(np.abs(si - 1.0)))
            if crossing == "located":
                assert si.min() >= 1.0 - 1e-7
        worst[crossing] = max(gaps)
    assert worst["located"] <= 1e-7 * 1.0001, worst
    assert worst["linear"] > 100 * worst["located"], worst


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_collapsing_step_stops_with_its_own_error(small, backend):
    """A tolerance no step can meet (rtol = atol = 1e-30: rounding alone exceeds it) ends the run with status
    step_collapsed and a clear StabilityError, in a bounded number of iterations."""
    k = disorder(small, 0.1)
    r = jf.simulate(k, small, vs=1e-2, solver=jf.RKC(rtol=1e-30), max_steps=5000, check=False, backend=backend)
    assert r.status_names() == ["step_collapsed"]
    assert int(r.n_reject) > 5
    with pytest.raises(jf.StabilityError, match="collapsed"):
        jf.simulate(k, small, vs=1e-2, solver=jf.RKC(rtol=1e-30), max_steps=5000, backend=backend)


@pytest.mark.slow  # by default: the engine's RKC jvp equals this loop's (test_sensitivities) and differences
def test_jvp_through_rkc_holds_the_steps_and_matches_finite_differences():
    """jax.jvp of sigma_max and the first break time through an adaptive RKC run (steps held
    fixed, crossing times differentiated) against central differences at a tight tolerance."""
    L = jf.Lattice(8, 6)
    soft = jf.draw_soft(jax.random.PRNGKey(3), L, 0.25)

    def f(k1):
        r = jf.simulate(jf.spring_constants(soft, k1, 1.0), L, vs=2e-2, solver=jf.RKC(rtol=1e-11),
                        crossing="located", crossing_tol=1e-12, backend="xla")
        return jnp.stack([r.sigma_max, r.break_time[0]])

    _, jv = jax.jvp(f, (10.0,), (1.0,))
    h = 1e-4
    fd = (f(10.0 + h) - f(10.0 - h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(jv), np.asarray(fd), rtol=1e-4)
    assert np.abs(np.asarray(jv)).min() > 1e-4


def _diffrax_case():
    L = jf.Lattice(11, 10)
    k = disorder(L, 0.1)
    ref = jf.simulate(k, L, vs=1e-2, dt=2.5e-3, crossing="located", crossing_tol=1e-10, backend=BACKENDS[-1])
    return L, k, ref


def _check_against_engine(r, ref, sigma_tol, time_tol=1e-9):
    n = int(ref.n_cut)
    assert r.status_names() == ["disconnected"] and int(r.n_cut) == n
    assert np.array_equal(np.asarray(r.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    np.testing.assert_allclose(np.asarray(r.break_time)[:n], np.asarray(ref.break_time)[:n], rtol=time_tol)
    assert abs(float(r.E_s) / float(ref.E_s) - 1) < 1e-7 and abs(float(r.E_r) / float(ref.E_r) - 1) < 1e-9
    # sigma_max here is a spike in the transient just after a cut (~5e-3 time units wide), which
    # each integrator samples on its own steps: agreement to the width of that sampling
    assert abs(float(r.sigma_max) / float(ref.sigma_max) - 1) < sigma_tol
    # the same curve points: one per record_every of strain, two per cut
    assert int(r.n_curve) == int(ref.n_curve)


def test_diffrax_break_events_fire_in_tension_only():
    """Springs compressed past the threshold never break (MODEL.md), so the diffrax loop's break
    event must watch the tension, not |s|: on a lattice where, at some cuts, other springs are
    compressed past the threshold (k = 50), Tsit5 cuts the same springs at the
    same times as the engine's converged RK4 (an event on |s| fires early, off by ~1e-3)."""
    L = jf.Lattice(11, 10)
    k = np.asarray(jf.spring_constants(jf.draw_soft(jax.random.PRNGKey(0), L, 0.1), 50.0, 1.0))
    kw = dict(vs=2e-2, criterion="force", threshold=1.0)
    ref = jf.simulate(k, L, dt=1e-3, crossing="located", crossing_tol=1e-10, backend=BACKENDS[-1], **kw)
    n = int(ref.n_cut)
    at = tuple(np.unique(np.asarray(ref.break_eps)[:n]))
    at_cuts = jf.simulate(k, L, dt=1e-3, crossing="located", crossing_tol=1e-10, backend=BACKENDS[-1],
                          snapshot_strains=at, **kw)
    assert float(np.min(np.asarray(at_cuts.snap_tension))) < -1.0  # compressed past the threshold
    # one strain and one stress snapshot (unused here): the program of the next test, compiled once
    r = jf.simulate(k, L, solver=jf.Tsit5(rtol=1e-10), snapshot_strains=(at[0],), snapshot_stresses=(0.5,), **kw)
    assert int(r.n_cut) == n and np.array_equal(np.asarray(r.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    np.testing.assert_allclose(np.asarray(r.break_time)[:n], np.asarray(ref.break_time)[:n], rtol=1e-6)


def test_diffrax_tsit5_between_break_events_agrees_with_the_engine(tmp_path):
    """An independent loop (diffrax Tsit5 with a PID controller between cuts, every cut an
    event located by diffrax's root find, E_s integrated as an ODE component), selected like
    any method (``simulate(solver=jf.Tsit5(...))``), against the engine's converged RK4: the
    same cuts in the same order at the same times (1e-9), E_s to 1e-7, E_r to 1e-9. Its
    stress-strain curve (the dense output at the marks, the wall stress before and after every
    cut) integrates to its E_s, which the solver integrated separately; a snapshot at a strain
    target holds the engine's positions there; its HDF5 file has the engine's datasets."""
    L, k, ref = _diffrax_case()
    e_snap = 0.5 * float(ref.eps_max)
    s_snap = 0.6 * float(ref.sigma_max)
    r = jf.simulate(k, L, solver=jf.Tsit5(rtol=1e-10), vs=1e-2, snapshot_strains=(e_snap,), snapshot_stresses=(s_snap,))
    _check_against_engine(r, ref, 2e-5)
    assert float(r.energy_excess) < 0  # every accepted step lost energy to the dissipation
    eps, sigma = r.curve()
    assert np.all(np.diff(eps) >= 0)
    integral = L.H0 * L.W0 * np.sum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(eps))
    assert abs(integral / float(r.E_s) - 1) < 2e-4  # the trapezoid rule on marks 1e-4 apart
    # the snapshot: the engine (adaptive steps landing on the target) at the same strain
    eng = jf.simulate(k, L, vs=1e-2, solver=jf.RKC(rtol=1e-11), crossing="located", crossing_tol=1e-10,
                      snapshot_strains=(e_snap,), backend=BACKENDS[-1])
    assert bool(r.snap_taken[0]) and abs(float(r.snap_eps[0]) - e_snap) < 1e-12
    assert np.array_equal(np.asarray(r.snap_alive)[:1], np.asarray(eng.snap_alive))
    np.testing.assert_allclose(np.asarray(r.snap_xy)[:1], np.asarray(eng.snap_xy), atol=1e-7)
    # the stress snapshot: at the first accepted step past the target, its positions carrying
    # the recorded stress (an independent force sum on the edge list)
    from jaxfrac.physics import forces as _kernels

    assert bool(r.snap_taken[1]) and s_snap <= float(r.snap_sigma[1]) < 1.01 * s_snap
    xy, alive = np.asarray(r.snap_xy[1]), np.asarray(r.snap_alive[1])
    assert np.isclose(np.mean(_kernels.edge_wall_stress(xy, k * alive, L)), float(r.snap_sigma[1]), rtol=1e-9)
    from jaxfrac import io

    a, b = io.write_results(tmp_path / "d.h5", r, L), io.write_results(tmp_path / "e.h5", eng, L)
    import h5py

    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert set(fa) == set(fb)
        assert all(fa[n].shape[:1] == fb[n].shape[:1] and fa[n].dtype.kind == fb[n].dtype.kind for n in fa)


@pytest.mark.slow  # by default the engine's guard stops an unstable run (test_stability_and_inputs)
def test_diffrax_explicit_solver_past_its_stability_is_stopped_by_the_guard(small):
    """Explicit Tsit5 at a loose tolerance on a stiff lattice (k = 100): its error estimate
    stays small while the stiff modes grow, which without a guard cuts wrong springs (the
    stability map's cells). The engines' energy guard, applied to every accepted step (a step
    of the gradient flow cannot gain more energy than the walls' work), stops it as unstable
    before the first cut."""
    k = disorder(small, 0.1, k=100.0)
    with pytest.raises(jf.StabilityError, match="gained more energy than the walls"):
        jf.simulate(k, small, vs=1e-2, solver=jf.Tsit5(rtol=1e-4))
    r = jf.simulate(k, small, vs=1e-2, solver=jf.Tsit5(rtol=1e-4), check=False)
    assert r.status_names() == ["unstable"] and int(r.n_cut) == 0 and float(r.energy_excess) > 1e-2


def test_diffrax_solvers_refuse_what_they_cannot_do(small):
    """Clear errors, before anything runs, for what the host-driven diffrax loop cannot do."""
    k = disorder(small, 0.1)
    for kw, what in ((dict(dtype="float32"), "float64"), (dict(backend="ffi"), "backend"),
                     (dict(solver="tsit5", rtol=-1.0), "rtol")):
        with pytest.raises(jf.InputError, match=what):
            jf.simulate(k, small, **{"solver": "tsit5", **kw})
    with pytest.raises(jf.InputError, match="traced"):
        jax.jvp(lambda x: jf.simulate(x, small, solver="tsit5").sigma_max, (jnp.asarray(k),), (jnp.ones_like(k),))
    with pytest.raises(jf.InputError, match="engine method"):
        jf.run_ensemble(k[None], small, solver="kvaerno5", tangents={"vs": jf.Tangent(vs=1.0)})
    with pytest.raises(jf.InputError, match="tsit5, kvaerno5"):
        jf.simulate(k, small, solver="dopri5")
    from jaxfrac import cli

    for flags, what in ((["--crossing", "located"], "does not apply"), (["--float32"], "float64"),
                        (["--sensitivity", "vs"], "engine method")):
        with pytest.raises(SystemExit, match=what):
            cli.main(["run", "--solver", "tsit5", "--samples", "1", *flags])
    for flags, what in ((["--rtol", "1e-6"], "rtol"), (["--crossing", "linear"], "does not apply"),
                        (["--snapshot-strain", "0.01"], "snapshots")):
        with pytest.raises(SystemExit, match=what):
            cli.main(["run", "--solver", "quasistatic", "--samples", "1", *flags])


@pytest.mark.slow
def test_diffrax_ensemble_resumes_and_follows_the_engine(tmp_path):
    """run_ensemble on Tsit5: stopped after its first sample and resumed from the checkpoint,
    it returns what an uninterrupted run returns, and each sample cuts the engine's springs in
    the engine's order (a 7 x 6 lattice, three samples, fast walls)."""
    from jaxfrac.run.ensemble import EnsembleInterrupted

    L = jf.Lattice(7, 6)
    ks = np.stack([disorder(L, 0.2, seed=s) for s in range(3)])
    kw = dict(solver=jf.Tsit5(rtol=1e-10), vs=3e-2)
    whole = jf.run_ensemble(ks, L, **kw)
    ck = tmp_path / "run.ckpt"
    done = [0]  # samples finished, as the progress reports reach the stop rule

    with pytest.raises(EnsembleInterrupted) as e:
        jf.run_ensemble(ks, L, checkpoint=ck, stop=lambda: done[0] >= 1,
                        progress=lambda info: done.__setitem__(0, info["done"]), **kw)
    assert e.value.indices == [0] and ck.exists()
    again = jf.run_ensemble(ks, L, checkpoint=ck, **kw)
    assert not ck.exists()
    for name in ("sigma_max", "E_s", "E_r", "n_cut", "break_spring", "curve_eps"):
        np.testing.assert_array_equal(np.asarray(getattr(again, name)), np.asarray(getattr(whole, name)))
    eng = jf.run_ensemble(ks, L, vs=3e-2, dt=1e-3, crossing="located", crossing_tol=1e-10)
    assert np.array_equal(np.asarray(whole.break_spring), np.asarray(eng.break_spring))
    np.testing.assert_allclose(np.asarray(whole.E_r), np.asarray(eng.E_r), rtol=1e-8)


@pytest.mark.slow
def test_diffrax_solvers_converge_as_their_tolerance_falls():
    """The smooth problem of the lattice (no cut: threshold 1e9, 7 x 6, to strain 0.02): the
    final positions of Tsit5 and of Kvaerno5 converge, as rtol falls 1e-5 -> 1e-7 -> 1e-9, to
    Tsit5 at rtol 1e-12, at least 5x per factor 100 (measured: Tsit5 180x then 44x; Kvaerno5
    7.6x then 27x), and to within 10 rtol at 1e-9 (the two share no step: explicit against
    implicit)."""
    L = jf.Lattice(7, 6)
    k = disorder(L, 0.2)
    kw = dict(vs=1e-2, threshold=1e9, max_strain=0.02)
    ref = np.asarray(jf.simulate(k, L, solver=jf.Tsit5(rtol=1e-12), **kw).xy_end)
    for cls in (jf.Tsit5, jf.Kvaerno5):
        errs = [np.abs(np.asarray(jf.simulate(k, L, solver=cls(rtol=rtol), **kw).xy_end) - ref).max()
                for rtol in (1e-5, 1e-7, 1e-9)]
        assert errs[0] > 5 * errs[1] > 25 * errs[2] and errs[2] < 1e-8, (cls.name, errs)


@pytest.mark.slow
def test_diffrax_events_are_located_on_a_stiff_lattice():
    """k = 1000 (7 x 6): explicit Tsit5 is held by its controller near its stability limit
    (~8e4 steps), and the crossing is root-found on an interpolant whose rounding noise is
    comparable to a tight tolerance (Newton from the step's end did not converge there). The
    bracketed event still cuts the converged engine's springs in its order, E_r to 1e-9."""
    L = jf.Lattice(7, 6)
    k = disorder(L, 0.2, k=1000.0)
    ref = jf.simulate(k, L, vs=3e-2, dt=jf.stability_bound(1000.0, jf.RK4()) / 10, crossing="located",
                      crossing_tol=1e-10)
    r = jf.simulate(k, L, vs=3e-2, solver=jf.Tsit5(rtol=1e-6))
    n = int(ref.n_cut)
    assert r.status_names() == ["disconnected"] and int(r.n_cut) == n
    assert np.array_equal(np.asarray(r.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    assert abs(float(r.E_r) / float(ref.E_r) - 1) < 1e-9


@pytest.mark.slow
def test_diffrax_kvaerno5_agrees_with_the_engine():
    """The implicit Kvaerno5 (chord Newton, dense LU) in the same event loop: the same history,
    the break times to 3e-7 (its Newton iterations stop at rtol = 1e-8: the first break comes
    1.1e-7 early) (about 90 s on 2 cores for 11 x 10: where implicit methods stand for this
    scene)."""
    L, k, ref = _diffrax_case()
    r = jf.simulate(k, L, solver=jf.Kvaerno5(rtol=1e-8), vs=1e-2)
    _check_against_engine(r, ref, 2e-5, time_tol=3e-7)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_adaptive_steps_land_on_snapshot_targets(small, backend):
    """Adaptive steps grow to many time units between breaks; a snapshot must still be taken
    where asked: at the strain target exactly, and at the stress target to the accuracy of a
    linear interpolation over one step (here < 1e-4 relative), not one long step later."""
    k = disorder(small, 0.1)
    full = jf.simulate(k, small, vs=1e-3, solver="rkc", backend=backend)
    s_target = 0.6 * float(full.sigma_max)
    e_target = 0.5 * float(full.eps_max)
    r = jf.simulate(k, small, vs=1e-3, solver="rkc", snapshot_strains=(e_target,), snapshot_stresses=(s_target,),
                    backend=backend)
    assert np.all(np.asarray(r.snap_taken))
    assert abs(float(r.snap_eps[0]) - e_target) < 1e-12 * e_target
    assert abs(float(r.snap_sigma[1]) / s_target - 1) < 1e-4
    # the steps there are long: without landing, the snapshot would be far past its target
    assert float(full.eps_end) / int(full.n_steps) > 1e-6 * e_target
