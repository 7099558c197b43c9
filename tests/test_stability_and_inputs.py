"""The stability guard (a priori and at run time) and clear errors for bad input."""

import subprocess
import sys
import time

import numpy as np
import pytest

import jaxfrac as jf

from conftest import jaxfrac_cli


def test_dt_past_the_stability_bound_is_refused(small):
    k = np.full(small.n_springs, 10.0)
    bound = jf.stability_bound(10.0, jf.RK4())
    assert np.isclose(bound, 2.785293563405282 / 60)
    with pytest.raises(jf.StabilityError) as e:
        jf.simulate(k, small, dt=1.1 * bound)
    assert f"{1.1 * bound:g}" in str(e.value) and f"{bound:.4g}" in str(e.value)
    assert np.isclose(jf.stability_bound(10.0, jf.Euler()), 2 / 60)


def test_stability_limits_come_from_the_method_tables():
    """Each method's stability interval is computed from its table's stability polynomial:
    R(z) = 1 + z (Euler), 1 + z + z^2/2 (Heun), the degree-4 Taylor polynomial (RK4), whose
    real-axis limit is the known 2.785293563405282."""
    from fractions import Fraction as F

    from jaxfrac.methods.integrators import stability_polynomial

    assert stability_polynomial(jf.Heun.a, jf.Heun.b) == [1, 1, F(1, 2)]
    assert stability_polynomial(jf.RK4.a, jf.RK4.b) == [1, 1, F(1, 2), F(1, 6), F(1, 24)]
    assert jf.Euler.stability_limit == pytest.approx(2.0, abs=1e-12)
    assert jf.Heun.stability_limit == pytest.approx(2.0, abs=1e-12)
    assert jf.RK4.stability_limit == pytest.approx(2.785293563405282, abs=1e-12)


@pytest.mark.parametrize("stages", [2, 3, 5, 9])
def test_rkc2_stability_interval_and_order_from_its_own_step(stages):
    """The RKC2 step applied to y' = lambda y gives its stability function R(h lambda): |R| <= 1
    on the whole interval [-stability_limit, 0] (which grows like 0.65 s^2); the damping leaves
    a margin, so the true edge lies up to 20% further (the stated limit is safe and close); and
    R(z) = 1 + z + z^2/2 + O(z^3) (second order)."""
    sol = jf.RKC2(stages=stages)
    R = lambda z: float(sol.step(lambda y: z * y, 1.0, z, 1.0))  # noqa: E731  (h = 1, lambda = z)
    beta = sol.stability_limit
    assert 0.49 * stages**2 < beta < 0.66 * stages**2
    assert max(abs(R(-t)) for t in np.linspace(0.0, beta, 400)) <= 1.0 + 1e-12
    assert abs(R(-1.2 * beta)) > 1.0
    for z in (-1e-2, -2e-2):
        assert abs(R(z) - (1 + z + z * z / 2)) < 2 * abs(z) ** 3


def test_rkc2_stage_count_for_a_bound_and_backend():
    sol = jf.RKC2.for_bound(10.0, 0.1)  # needs 1.1 x 0.1 x 60 = 6.6
    assert sol.stability_limit >= 6.6 > jf.RKC2(stages=sol.stages - 1).stability_limit
    k = np.full(jf.Lattice(11, 10).n_springs, 10.0)
    with pytest.raises(jf.InputError, match="pure-JAX"):
        jf.simulate(k, jf.Lattice(11, 10), solver=sol, backend="ffi")


@pytest.mark.parametrize("solver,factor", [("rk4", 1.05), ("rk4", 1.5), ("rk4", 3.0), ("heun", 1.05), ("euler", 1.05)])
def test_an_unstable_run_stops_with_an_error_not_garbage(small, solver, factor):
    """Past the bound the run goes unstable; without the a-priori check the energy guard stops
    it (an unstable run breaks springs long before anything turns NaN)."""
    k = np.full(small.n_springs, 10.0)
    dt = factor * jf.stability_bound(10.0, jf.methods.base.get_method(solver))
    with pytest.raises(jf.StabilityError) as e:
        jf.simulate(k, small, vs=1e-2, dt=dt, solver=solver, check_stability=False)
    assert "unstable" in str(e.value) and f"{dt:g}" in str(e.value)
    res = jf.simulate(k, small, vs=1e-2, dt=dt, solver=solver, check_stability=False, check=False)
    assert res.status_names() == ["unstable"] and int(res.n_cut) == 0  # stopped before breaking


@pytest.mark.parametrize("solver", ["rk4", "heun"])
def test_just_inside_the_bound_runs_cleanly(small, solver):
    k = np.full(small.n_springs, 10.0)
    dt = 0.9 * jf.stability_bound(10.0, jf.methods.base.get_method(solver))
    res = jf.simulate(k, small, vs=1e-2, dt=dt, solver=solver)
    assert res.status_names() == ["disconnected"] and float(res.energy_excess) < 1e-3


BAD = [
    (dict(dt=-1.0), "dt"), (dict(vs=0.0), "vs"), (dict(threshold=-1.0), "threshold"),
    (dict(criterion="stress"), "criterion"), (dict(walls="sticky"), "wall"), (dict(solver="rk45"), "solver"),
    (dict(max_strain=0.0), "max_strain"), (dict(backend="gpu"), "backend"), (dict(colour="red"), "unknown option"),
    (dict(max_breaks=0), "max_breaks"), (dict(dtype="float16"), "dtype"),
    (dict(criterion="energy", energy_reading="third"), "energy_reading"),
    (dict(energy_reading="full"), "energy criterion only"),
    # a snapshot target at or below zero would be taken at the first step, not where asked
    (dict(snapshot_strains=(-0.01,)), "snapshot_strains"), (dict(snapshot_stresses=(0.0,)), "snapshot_stresses"),
]


@pytest.mark.parametrize("kw,word", BAD)
def test_bad_options_raise_before_compiling(small, kw, word):
    k = np.full(small.n_springs, 10.0)
    t = time.perf_counter()
    with pytest.raises(jf.InputError) as e:
        jf.simulate(k, small, **kw)
    assert word in str(e.value)
    assert time.perf_counter() - t < 0.5  # no compilation happened


def test_bad_spring_constants(small):
    with pytest.raises(jf.InputError, match="n_springs"):
        jf.simulate(np.ones(small.n_springs - 1), small)
    with pytest.raises(jf.InputError, match="> 0"):
        jf.simulate(np.zeros(small.n_springs), small)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        jf.draw_soft(np.zeros(2, np.uint32), small, 1.5)


def test_float64_default_needs_x64_enabled_explicitly():
    code = ("import numpy as np, jaxfrac as jf\n"
            "import jax; assert not jax.config.jax_enable_x64  # import changed nothing\n"
            "L = jf.Lattice(8, 6)\n"
            "try:\n    jf.simulate(np.ones(L.n_springs), L)\nexcept jf.InputError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "ERR" in out.stdout and "enable_x64" in out.stdout


@pytest.mark.parametrize("args,word", [
    (["--r", "1.5"], "--r"), (["--k", "0.5"], "--k"), (["--dt", "-1"], "--dt"), (["--vs", "0"], "--vs"),
    (["--cols", "3"], "cols"), (["--criterion", "stress"], "criterion"), (["--bogus"], "unrecognized"),
    (["--samples", "0"], "--samples"), (["--k-file", "/nonexistent.npy"], "k-file"),
    (["--energy-reading", "full"], "--energy-reading"), (["--criterion", "energy", "--energy-reading", "x"], "energy-reading"),
    (["--solver", "rk4", "--hybrid"], "--hybrid"), (["--snapshot-strain", "-0.01"], "--snapshot-strain"),
])
def test_cli_bad_input_one_line_no_traceback(args, word, tmp_path):
    out = jaxfrac_cli("run", "--out", tmp_path / "x.h5", *args)  # in this process: an exception would escape
    assert out.returncode != 0
    lines = [ln for ln in out.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in out.stderr, out.stderr


def test_cli_k_file_wrong_length(tmp_path):
    f = tmp_path / "k.npy"
    np.save(f, np.ones((2, 100)))
    out = subprocess.run([sys.executable, "-m", "jaxfrac.cli", "run", "--cols", "8", "--rows", "6", "--k-file", str(f),
                          "--out", str(tmp_path / "x.h5")], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "n_springs" in out.stderr and "Traceback" not in out.stderr


def test_the_instability_error_names_the_time_step_the_sample_used(small):
    """run_ensemble with per-sample dt: the error names the unstable sample and its own dt
    (not the options' default)."""
    k = np.full((2, small.n_springs), 10.0)
    bound = jf.stability_bound(10.0, jf.RK4())
    dts = np.array([0.5 * bound, 1.5 * bound])
    with pytest.raises(jf.StabilityError) as e:
        jf.run_ensemble(k, small, vs=1e-2, dt=dts, check_stability=False)
    msg = str(e.value)
    assert "sample(s) [1]" in msg and f"{dts[1]:g}" in msg and "energy" in msg
