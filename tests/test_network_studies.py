"""The network studies' pieces (experiments/networks.py): the network turned by 90 degrees, and
the verdicts computed from the numbers. The studies' runs themselves are experiments (minutes),
not tests; what they rely on is checked here."""

import numpy as np
import pytest

from experiments import networks as study
from jaxfrac.physics import network as nw


@pytest.fixture(scope="module")
def square():
    return nw.random(14, 12, seed=3)


def test_turning_is_a_rigid_motion_with_the_edges_as_walls(square):
    t = study.rotated(square)
    ij = np.asarray(square.springs)
    d0 = np.linalg.norm(np.asarray(square.xy)[ij[:, 1]] - np.asarray(square.xy)[ij[:, 0]], axis=1)
    d1 = np.linalg.norm(np.asarray(t.xy)[ij[:, 1]] - np.asarray(t.xy)[ij[:, 0]], axis=1)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12)  # the same springs, the same lengths
    np.testing.assert_array_equal(np.asarray(t.rest_length), np.asarray(square.rest_length))
    xy = np.asarray(square.xy)
    # the left wall is the former bottom edge, the right one the former top edge
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(t.wall) == -1), np.flatnonzero(xy[:, 1] == xy[:, 1].min()))
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(t.wall) == 1), np.flatnonzero(xy[:, 1] == xy[:, 1].max()))
    assert (float(t.H0), float(t.W0)) == (float(square.W0), float(square.H0))
    # the walls are straight lines of x: the strain the engine reads is the one the walls' x give
    txy = np.asarray(t.xy)
    assert np.ptp(txy[np.asarray(t.wall) == -1, 0]) == 0 and np.ptp(txy[np.asarray(t.wall) == 1, 0]) == 0
    # the new crack cuts springs crossing the middle line, from the top edge down
    cut = np.flatnonzero(np.asarray(t.crack))
    assert cut.size > 0
    a, b = txy[ij[cut, 0]], txy[ij[cut, 1]]
    mid_x = 0.5 * (txy[np.asarray(t.wall) == -1, 0].mean() + txy[np.asarray(t.wall) == 1, 0].mean())
    assert np.all((a[:, 0] - mid_x) * (b[:, 0] - mid_x) < 0)
    assert nw.walls_connected(t)


def test_verdicts_follow_the_numbers():
    se = 0.01
    rows = {"random_x": {"0": dict(sigma_max=(0.70, se), E_s=(5.0, 0.5)),
                         "0.1": dict(sigma_max=(0.75, se), E_s=(5.2, 0.5))},
            "random_y": {"0": dict(sigma_max=(0.71, se), E_s=(5.0, 0.5)),
                         "0.1": dict(sigma_max=(0.74, se), E_s=(5.1, 0.5))}}
    v = study.verdicts(rows)
    # sigma_max rises by 0.05 (> 2 x 0.014), E_s by 0.2 (< 2 x 0.71)
    assert v["disorder_raises"]["random_x"]["0.1"] == {"sigma_max": True, "E_s": False}
    assert v["isotropic"] is True
    shifted = {**rows, "random_y": {r: dict(q, sigma_max=(q["sigma_max"][0] + 0.05, se))
                                    for r, q in rows["random_y"].items()}}
    assert study.verdicts(shifted)["isotropic"] is False  # 0.05 apart: > 2 x 0.014
