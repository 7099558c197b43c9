"""Shared test set-up: float64 on (explicitly, as users must), small lattices, helpers."""

import jax
import numpy as np
import pytest

import jaxfrac as jf

jf.enable_x64()


@pytest.fixture(scope="session")
def small():
    """An 11 x 10 cracked lattice: 105 particles, 274 springs, crack of 4."""
    return jf.Lattice(11, 10)


def disorder(lattice, r, k=10.0, seed=0):
    soft = jf.draw_soft(jax.random.PRNGKey(seed), lattice, r)
    return np.asarray(jf.spring_constants(soft, k, 1.0))


BACKENDS = ["xla"] + (["ffi"] if jf._ffi.available() else [])
