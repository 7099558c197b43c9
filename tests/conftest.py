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


BACKENDS = ["xla"] + (["ffi"] if jf.engine.kernel.available() else [])

# The backends as a test's parameters where the pure-JAX loop's run of a rule is the dear part:
# with the C kernel built the "xla" case is slow, since the default suite checks the two engines
# against each other on whole runs (test_c_engine_equals_the_jax_loop with snapshots,
# test_engines_agree_for_rkc with located crossings and the hybrid,
# test_refilled_lanes_and_backends_agree, test_engines_agree_with_an_independent_model) and
# phase by phase from the same lane states (tests/test_phases.py);
# without the kernel the JAX loop is the engine, and its case runs by default.
BACKENDS_XLA_SLOW = [pytest.param(b, marks=pytest.mark.slow) if b == "xla" and len(BACKENDS) > 1 else b
                     for b in BACKENDS]


# The test files in order of their time in the default suite (dearest first; measured on a
# 2-core machine), the others after them in their own order. Under xdist's --dist loadfile
# (pyproject's addopts) the files are handed out in collection order to whichever worker asks
# next, so the long files start first and the short ones fill in at the end, instead of one
# long file starting last and running alone while the other worker idles.
DEAREST_FIRST = ["test_reverse.py", "test_sensitivities.py", "test_experiments.py", "test_methods.py",
                 "test_sweep.py", "test_rules.py", "test_network_engine.py", "test_robustness.py", "test_quasistatic.py",
                 "test_stability_and_inputs.py", "test_phases.py", "test_fracture.py", "test_kernels.py"]


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(DEAREST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order kept
