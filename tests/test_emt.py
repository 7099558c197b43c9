"""Effective-medium theory: closed form against the defining relation, and its limits."""

import numpy as np
from scipy.optimize import brentq

import jaxfrac as jf


def test_closed_form_solves_the_emt_relation():
    for k in (1.1, 2.5, 10.0, 50.0):
        for r in np.linspace(0, 1, 11):
            f = lambda ks: (1 - r) * (ks - k) / (ks + 2 * k) + r * (ks - 1) / (ks + 2)  # noqa: E731
            root = brentq(f, 1e-9, 2 * k)
            assert np.isclose(float(jf.emt_k_star(r, k, 1.0)), root, rtol=1e-12)
            assert np.isclose(float(jf.emt_youngs_modulus(r, k)), 2 * root / np.sqrt(3), rtol=1e-12)


def test_emt_limits():
    assert np.isclose(float(jf.emt_youngs_modulus(0.0, 10.0)), 20 / np.sqrt(3))
    assert np.isclose(float(jf.emt_youngs_modulus(1.0, 10.0)), 2 / np.sqrt(3))
    assert np.isclose(float(jf.emt_k_star(0.3, 4.0, 4.0)), 4.0)  # no disorder
    # the paper's equivalences: uniform k = 1.1, 2.5, 7.8 ~ k = 10 at r = 0.9, 0.5, 0.1
    for ku, r in [(1.1, 0.9), (2.5, 0.5), (7.8, 0.1)]:
        assert abs(float(jf.emt_k_star(r, 10.0, 1.0)) / ku - 1) < 0.05
