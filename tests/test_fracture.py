"""Fracture runs: refined breaks sit on the threshold, straight cracks in uniform lattices, the
scaling invariance of the equations, batch = one by one."""

import numpy as np
import pytest

import jaxfrac as jf

from conftest import BACKENDS, BACKENDS_XLA_SLOW, disorder


def _cut_tension(res):
    n = int(res.n_cut)
    k = np.asarray(res.k_springs)[np.asarray(res.break_spring)[:n]]
    return np.sqrt(2 * k * np.asarray(res.break_energy)[:n])  # E = t^2 / 2k for the force rule


def test_refined_breaks_sit_on_the_threshold_and_converge(small):
    k = disorder(small, 0.2, seed=1)
    runs = {dt: jf.simulate(k, small, vs=1e-2, dt=dt) for dt in (0.02, 0.01, 0.005, 0.0025)}
    err = {dt: np.abs(_cut_tension(r) - 1.0).max() for dt, r in runs.items()}
    assert err[0.01] < 5e-4  # every cut, at the paper's dt, within 5e-4 of sigma* = 1
    assert err[0.02] > 2 * err[0.005] > 0  # and closer as dt shrinks (interpolation ~ dt^2)
    t1 = {dt: float(r.break_time[0]) for dt, r in runs.items()}
    d = [abs(t1[dt] - t1[0.0025]) for dt in (0.02, 0.01, 0.005)]
    assert d[0] > d[2] and d[1] < 1e-3 * 0.01  # break time converges, to far below one step
    same = [list(np.asarray(r.break_spring)[: int(r.n_cut)]) for r in runs.values()]
    assert all(s == same[0] for s in same)  # the same springs in the same order


def test_energy_criterion_breaks_at_e_star(small):
    k = disorder(small, 0.2, seed=2)
    res = jf.simulate(k, small, vs=1e-2, criterion="energy", threshold=0.05)
    n = int(res.n_cut)
    assert n > 5 and res.status_names() == ["disconnected"]
    assert np.allclose(np.asarray(res.break_energy)[:n], 0.05, rtol=2e-3)


def _straight_crack(L):
    res = jf.simulate(np.full(L.n_springs, 10.0), L)
    cut = np.asarray(res.break_spring)[: int(res.n_cut)]
    line = L.is_diagonal[cut] & (L.spring_col[cut] == L.crack_strip)
    remaining = len(np.flatnonzero(L.is_diagonal & (L.spring_col == L.crack_strip))) - L.n_crack
    return res, cut, line, remaining


def test_uniform_lattice_cuts_a_straight_crack():
    L = jf.Lattice(21, 20)
    res, cut, line, remaining = _straight_crack(L)
    assert res.status_names() == ["disconnected"]
    assert line.sum() >= remaining - 3
    assert (~line).sum() <= 4 and (L.spring_midpoint[cut[~line], 1] < 2.0).all()  # near the bottom


@pytest.mark.slow
def test_uniform_lattice_cuts_a_straight_crack_full_size():
    L = jf.Lattice()
    res, cut, line, remaining = _straight_crack(L)
    assert remaining == 78
    assert line.sum() >= 75
    assert (~line).sum() <= 4 and (L.spring_midpoint[cut[~line], 1] < 2.0).all()
    assert 0.9e5 < int(res.n_steps) < 1.3e5


@pytest.mark.parametrize("lam,exact", [(2.0, True), (3.0, False)])
def test_scaling_invariance(small, lam, exact):
    """k -> lam k, sigma* -> lam sigma*, v_s -> lam v_s, dt -> dt / lam: the same run in time
    t / lam, stresses times lam, same springs cut in the same order (lam = 2 is exact in
    binary floating point, so the runs agree to the last bit)."""
    k = disorder(small, 0.3, seed=5)
    a = jf.simulate(k, small, vs=1e-2, dt=1e-2)
    b = jf.simulate(lam * k, small, vs=lam * 1e-2, dt=1e-2 / lam, threshold=lam)
    n = int(a.n_cut)
    assert n > 5 and int(b.n_cut) == n
    assert (np.asarray(a.break_spring)[:n] == np.asarray(b.break_spring)[:n]).all()
    tol = dict(rtol=0, atol=0) if exact else dict(rtol=1e-8, atol=1e-10)
    assert np.allclose(lam * np.asarray(a.curve_sigma), np.asarray(b.curve_sigma), equal_nan=True, **tol)
    assert np.allclose(a.curve_eps, b.curve_eps, equal_nan=True, **tol)
    assert np.allclose(np.asarray(a.break_time) / lam, b.break_time, equal_nan=True, **tol)
    assert np.allclose(lam * a.E_s, b.E_s, **tol) and np.allclose(lam * a.sigma_max, b.sigma_max, **tol)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_batch_equals_one_by_one(small, backend):
    ks = np.stack([disorder(small, 0.3, seed=s) for s in range(3)])
    batch = jf.simulate_batch(ks, small, vs=1e-2, backend=backend)
    ens = jf.run_ensemble(ks, small, vs=1e-2, backend=backend, lanes=8)
    for i in range(3):
        one = jf.simulate(ks[i], small, vs=1e-2, backend=backend)
        for other in (batch.sample(i), ens.sample(i)):
            for name in ("n_cut", "n_steps", "break_spring"):  # the same discrete history
                assert np.array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(other, name))), name
            for name in ("sigma_max", "eps_max", "E_s", "E_r", "curve_sigma_left", "break_time"):
                a, b = np.asarray(getattr(one, name)), np.asarray(getattr(other, name))
                if backend == "ffi":  # lanes are independent SIMD lanes: identical to the bit
                    assert np.array_equal(a, b, equal_nan=True), name
                else:  # XLA may round a batched computation differently
                    assert np.allclose(a, b, rtol=1e-11, atol=1e-14, equal_nan=True), name


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
@pytest.mark.parametrize("reference", BACKENDS_XLA_SLOW)  # the JAX loop's case slow: it equals the C engine below
def test_refilled_lanes_and_backends_agree(small, reference):
    """More samples than lanes (refill, compaction) on the C engine: the same runs as one lane
    per sample, on the C engine and on the JAX loop, to rounding."""
    ks = np.stack([disorder(small, 0.2, seed=10 + s) for s in range(11)])
    a = jf.run_ensemble(ks, small, vs=1e-2, lanes=8, backend="ffi")
    b = jf.run_ensemble(ks, small, vs=1e-2, lanes=11, backend=reference)
    assert np.array_equal(a.n_cut, b.n_cut)
    assert np.allclose(a.sigma_max, b.sigma_max, rtol=1e-10)
    assert np.allclose(a.E_s, b.E_s, rtol=1e-8)
    assert np.allclose(a.E_r, b.E_r, rtol=1e-12)
    for res in (a, b):  # E_r is the sum of the energies the cuts released, sample by sample
        assert np.allclose(res.E_r, np.nansum(np.asarray(res.break_energy), axis=1), rtol=1e-13)
    assert np.array_equal(a.break_spring, b.break_spring)
    assert set(a.status_names()) == {"disconnected"}


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_c_engine_equals_the_jax_loop(small):
    """The C engine (whole loop in C, one sample spread over the SIMD lanes) against the JAX
    while_loop with the same C trial step: the same discrete history, floats to rounding."""
    import dataclasses

    from jaxfrac.run import options as _options
    from jaxfrac.run import prepare as _prepare
    from jaxfrac.run import simulate as _run

    ks = np.stack([disorder(small, 0.3, seed=20 + s) for s in range(3)])
    kw = dict(backend="ffi", vs=1e-2, snapshot_stresses=(0.2,), snapshot_strains=(0.02,))
    lattice, opts, solver, backend, dtype, k_max, spec, rec = _prepare.prepare(ks, small, True, kw)
    assert spec.engine == "c"
    par = _options.lane_params(opts, 8, dtype)
    kg = _prepare.grid_lanes(small, ks, 8, dtype)
    active = np.arange(8) < 3
    a = _run._run_batch(spec, rec, par, kg, active, 10**7, 3)
    b = _run._run_batch(dataclasses.replace(spec, engine="jax"), rec, par, kg, active, 10**7, 3)
    for name in ("n_cut", "n_steps", "n_redo", "status", "break_spring", "alive", "n_curve", "snap_taken"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in ("sigma_max", "eps_max", "E_s", "E_r", "curve_sigma_left", "curve_eps", "break_time",
                 "break_energy", "xy_end", "snap_xy", "snap_eps"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-11, atol=1e-12, equal_nan=True), name


def test_rkc2_fracture_run_agrees_with_a_converged_reference(small):
    """The stabilised RKC2 (3 stages, h = 0.02, twice the paper's dt) through the same break
    loop: the same cuts in the same order as RK4 at dt = 2.5e-3, observables to ~1e-4."""
    k = disorder(small, 0.2, seed=1)
    ref = jf.simulate(k, small, vs=2e-2, dt=2.5e-3)
    res = jf.simulate(k, small, vs=2e-2, dt=0.02, solver=jf.RKC2(stages=3))
    n = int(ref.n_cut)
    assert res.status_names() == ["disconnected"] and int(res.n_cut) == n
    assert np.array_equal(np.asarray(res.break_spring)[:n], np.asarray(ref.break_spring)[:n])
    assert abs(float(res.sigma_max) / float(ref.sigma_max) - 1) < 1e-4
    assert abs(float(res.E_s) / float(ref.E_s) - 1) < 1e-3


def test_full_buffers_stop_the_run_with_an_error(small):
    k = disorder(small, 0.3, seed=6)
    with pytest.raises(jf.BufferOverflowError, match="max_breaks"):
        jf.simulate(k, small, vs=1e-2, max_breaks=3)
    with pytest.raises(jf.BufferOverflowError, match="max_curve"):
        jf.simulate(k, small, vs=1e-2, max_curve=20)
    res = jf.simulate(k, small, vs=1e-2, max_breaks=3, check=False)
    # the run stopped at the cut that did not fit; the three recorded events are kept
    assert res.status_names() == ["break_buffer_full"] and int(res.n_cut) > 3
    assert (np.asarray(res.break_spring) >= 0).sum() == 3


def test_float32_runs_close_to_float64(small):
    k = disorder(small, 0.2, seed=7)
    a = jf.simulate(k, small, vs=1e-2)
    b = jf.simulate(k, small, vs=1e-2, dtype="float32")
    assert b.sigma_max.dtype == np.float32 and b.status_names() == ["disconnected"]
    assert abs(float(b.sigma_max) / float(a.sigma_max) - 1) < 1e-3
    assert abs(float(b.eps_max) / float(a.eps_max) - 1) < 1e-2


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_simultaneous_stops_follow_the_contract_order(small, backend):
    """The cut that disconnects the walls also overfills the break buffer: both engines report
    break_buffer_full (the stop rule of jaxfrac/engine/contract.py tries it before disconnected), with
    the walls disconnected and the cuts before it kept."""
    k = disorder(small, 0.3, seed=6)
    full = jf.simulate(k, small, vs=1e-2, backend=backend)
    n = int(full.n_cut)
    t = np.asarray(full.break_time)[:n]
    m = int(np.sum(t == t[-1]))  # springs cut at the disconnecting instant
    res = jf.simulate(k, small, vs=1e-2, backend=backend, max_breaks=n - m, check=False)
    assert res.status_names() == ["break_buffer_full"]
    assert not small.connected(np.asarray(res.alive))
    assert np.array_equal(np.asarray(res.break_spring), np.asarray(full.break_spring)[: n - m])
