"""experiments/gradient_studies.py on small lattices: the curve tangents behind the stand-in fit
against finite differences, the fit recovering a uniform lattice's own (k, threshold), and one
step of the design ascent raising the measured objective."""

import dataclasses

import numpy as np
import pytest

import jaxfrac as jf
from conftest import BACKENDS
from experiments import gradient_studies as gs
from experiments._common import QUICK

pytestmark = pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")

SMALL = dataclasses.replace(QUICK, cols=21, rows=20, vs=1e-2, samples=4, name="test")
#: fixed steps (RK4, dt = 0.01) for the finite differences: an adaptive method's step sizes,
#: held fixed by the derivative, move with the parameters in a difference of two runs
SMALL_RK4 = dataclasses.replace(SMALL, method="paper")


@pytest.fixture(scope="module")
def lattice():
    jf.enable_x64()
    return jf.Lattice(SMALL.cols, SMALL.rows)


def test_interpolated_curve_tangent_matches_finite_differences(lattice):
    """d sigma_u(e) / d (log k, log thr) at fixed strains, from the engine's tangents of the
    recorded curve (strains and stresses) through the host interpolation, against central
    differences of whole runs (RK4); the strains include points past the first cut."""
    th = np.array([np.log(6.0), np.log(1.1)])
    run = gs.uniform_run(th, lattice, SMALL.vs, SMALL_RK4, max_strain=0.3)
    e = np.array([0.2, 0.5, 0.97, 1.01, 1.03]) * run["eps_max"]
    _, df = gs.interp_with_tangent(e, run["eps"], run["sigma"], run["d_eps"], run["d_sigma"])
    assert np.abs(run["d_eps"]).max() > 0  # recorded strains move with the parameters
    for j in range(2):
        h = 1e-6
        f = [gs.interp_with_tangent(e, r["eps"], r["sigma"], r["d_eps"], r["d_sigma"])[0]
             for r in (gs.uniform_run(th + s * h * np.eye(2)[j], lattice, SMALL.vs, SMALL_RK4, max_strain=0.3)
                       for s in (1, -1))]
        fd = (f[0] - f[1]) / (2 * h)
        assert np.allclose(df[:, j], fd, rtol=1e-5, atol=1e-7 * np.abs(df).max()), (j, df[:, j], fd)
    assert np.abs(df[:, 1]).max() > 1e-3  # the threshold direction is exercised (past the first cut)


def test_standin_fit_recovers_a_uniform_lattices_parameters(lattice):
    """The target curve is itself a uniform lattice's (k = 6, threshold 1.2): LM from (4, 1)
    recovers both to 3e-4 with a vanishing residual (the curve is recorded at marks and cuts, so
    its peak, the target's, is within ~1e-5 of the run's sigma_max)."""
    true = np.array([np.log(6.0), np.log(1.2)])
    ref = gs.uniform_run(true, lattice, SMALL.vs, SMALL, tangents=False)
    tgt = gs.make_target([(ref["eps"], ref["sigma"])], 20, 2.0 * ref["eps_max"])
    grid, y, eps_p, sig_p = tgt.of()
    assert np.isclose(sig_p, ref["sigma_max"], rtol=1e-4) and np.isclose(eps_p, ref["eps_max"], rtol=1e-3)

    def evaluate(th):
        return gs.residuals(gs.uniform_run(th, lattice, SMALL.vs, SMALL, max_strain=1.6 * eps_p), grid, y, sig_p,
                            eps_p)

    th, rho, _, trace = gs.lm_fit(evaluate, np.array([np.log(4.0), 0.0]), 25)
    assert np.allclose(np.exp(th), [6.0, 1.2], rtol=3e-4), (np.exp(th), trace)
    assert gs.curve_rms(rho) < 1e-4
    assert trace[0, 2] > 1e3 * trace[-1, 2] or trace[-1, 2] < 1e-10


def test_design_ascent_step_raises_the_measured_objective(lattice):
    """From k = 1.5 at r = 0.1 (4 fixed masks): the pathwise mean slope is positive, the proposed
    step raises k, and the ensemble mean sigma_max measured there is higher (the step is
    accepted); the step obeys the trust radius."""
    from jaxfrac.physics.disorder import ensemble_soft

    soft = ensemble_soft(7, lattice, 0.1, SMALL.samples)
    st = dataclasses.replace(gs.Settings(), k0=1.5, design_iterations=2, delta0=0.4)
    rows = gs.ascend(soft, lattice, SMALL, st, None, progress=False)
    assert len(rows) == 2
    a, b = rows
    assert a["G"] > 0 and b["k"] > a["k"]
    assert b["k"] <= a["k"] * np.exp(st.delta0) * (1 + 1e-3)
    assert b["accepted"] and b["F"] > a["F"], rows
    assert a["end_over_peak_max"] < 0.9  # the runs were stopped past their peaks
