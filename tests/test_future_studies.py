"""What the studies of the paper's open questions (experiments/sigma_star.py,
threshold_disorder.py, energy_r.py) rely on: that with v_s scaled by sigma* the model reduces to
linear elasticity at small sigma* (so the sigma* study's departures from flat are the large
deformation, but for the mechanism at the end of a run), that the threshold laws have the spread the figure's axis says, and that the
threshold study's points share their disorder draws (the paired verdicts)."""

import numpy as np
import pytest

import jaxfrac as jf
from experiments import _common, sigma_star, threshold_disorder
from experiments._common import QUICK


@pytest.fixture(scope="module", autouse=True)
def x64():
    jf.enable_x64()


def _scaled_run(sigma, lattice, k):
    res = jf.run_ensemble(k, lattice, threshold=sigma, vs=1e-2 * sigma, max_strain=max(2.0, 2.0 * sigma),
                          progress=False, **jf.RECOMMENDED)
    return res, {q: np.asarray(getattr(res, q)) / sigma ** m for q, m in sigma_star.SCALED.items()}


def test_small_thresholds_with_scaled_wall_speed_are_linear_elasticity():
    """u -> s u solves the overdamped equations of a linear network when v_s -> s v_s, so at
    small sigma* the scaled sigma_max, eps_max and E_r are independent of sigma* and the same
    springs break in the same order; at sigma* = 5 the large deformation shows (the scaled
    strength departs from the linear limit by more than 3 %). A rest length, stress or energy that did not scale
    (an offset, a pre-stress, a tolerance not relative to the threshold) breaks the first part.
    The end does not scale: the last springs that join the walls carry the load by turning (a
    mechanism of the linear network), so the walls part at a strain of order 0.1 whatever sigma*
    (and E_s, which integrates that tail, is not sigma*^2 times a constant)."""
    lattice = jf.Lattice(11, 10)
    k = jf.ensemble_spring_constants(7, lattice, 0.1, 10.0, 3)
    (ra, a), (rb, b) = _scaled_run(1e-4, lattice, k), _scaled_run(2e-4, lattice, k)
    for q in ("sigma_max", "E_r", "eps_max"):
        np.testing.assert_allclose(b[q], a[q], rtol=2e-3, err_msg=q)
    np.testing.assert_array_equal(np.asarray(ra.break_spring), np.asarray(rb.break_spring))
    np.testing.assert_allclose(np.asarray(rb.eps_end), np.asarray(ra.eps_end), rtol=0.02)
    assert np.all(np.asarray(ra.eps_end) > 0.05)
    _, d = _scaled_run(5.0, lattice, k)
    assert np.all(np.abs(d["sigma_max"] / a["sigma_max"] - 1) > 3e-2)


@pytest.mark.parametrize("law", ["uniform:0.4", "weibull:3", "weibull:10"])
def test_threshold_spread_is_the_drawn_coefficient_of_variation(law):
    t = jf.ensemble_thresholds(3, jf.Lattice(51, 50), law, 4).ravel()  # 4 x 7426 draws
    assert abs(t.mean() - 1) < 0.01
    assert abs(t.std() / t.mean() / threshold_disorder.spread(law) - 1) < 0.03


def test_threshold_points_of_one_r_share_their_disorder(tmp_path):
    """The study's paired verdicts need it: at one r every law has the same spring constants,
    and the uniform widths the same uniform numbers (t - 1 scales with W)."""
    lattice = jf.Lattice(QUICK.cols, QUICK.rows)
    base, w1, w2 = (threshold_disorder.point(QUICK, 0.1, law) for law in ("", "uniform:0.2", "uniform:0.4"))
    assert base.seed == w1.seed == w2.seed != threshold_disorder.point(QUICK, 0.0, "uniform:0.2").seed
    np.testing.assert_array_equal(_common.spring_constants(w1, lattice), _common.spring_constants(base, lattice))
    t1, t2 = _common.thresholds_of(w1, lattice), _common.thresholds_of(w2, lattice)
    assert _common.thresholds_of(base, lattice) is None
    np.testing.assert_allclose(t2 - 1, 2 * (t1 - 1), rtol=0, atol=1e-12)
    assert len({p.tag for p in threshold_disorder.points(QUICK)}) == len(threshold_disorder.points(QUICK))


def test_paired_difference_sees_a_shift_below_the_spread():
    rng = np.random.default_rng(0)
    a = rng.normal(1.0, 0.3, 30)
    b = a + 0.02 + rng.normal(0, 1e-3, 30)  # the same samples, shifted by 0.02 (spread 0.3)
    assert _common.judge(_common.difference(b, a)) == "raises"
    assert _common.judge(_common.difference(b, rng.normal(1.0, 0.3, 30))) == "no change within 2 SE"
    assert _common.judge(_common.difference([0.5], [0.5])) == "no change within 2 SE"
