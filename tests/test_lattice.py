"""Geometry: counts, positions, springs at unit distance, the crack, dual connectivity."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

import jaxfrac as jf
from jaxfrac.physics import connectivity as _connectivity


def test_default_counts_and_crack():
    L = jf.Lattice()
    assert (L.cols, L.rows) == (51, 50)
    assert L.n_particles == 2525
    assert L.n_springs == 7374
    assert L.is_vertical.sum() == 2474 and L.is_diagonal.sum() == 4900
    crack = L.crack_springs
    assert len(crack) == 20
    # between columns 23 and 24 (0-based), diagonal, and the 20 highest midpoints of that strip
    ij = L.spring_ij[crack]
    cols = np.sort(L.particle_cr[ij, 0], axis=1)
    assert (cols == [23, 24]).all()
    strip = np.flatnonzero(L.is_diagonal & (L.spring_col == 23))
    assert len(strip) == 98
    rest = np.setdiff1d(strip, crack)
    assert len(rest) == 78
    assert L.spring_midpoint[crack, 1].min() > L.spring_midpoint[rest, 1].max()
    assert L.initial_alive.sum() == 7374 - 20


@pytest.mark.parametrize("shape", [(51, 50), (11, 10), (12, 7), (101, 100)])
def test_positions_and_springs_are_unit_distance_pairs(shape):
    L = jf.Lattice(*shape)
    C, n = shape
    x, y = L.xy.T
    c, j = L.particle_cr.T
    assert np.allclose(x, c * np.sqrt(3) / 2) and np.allclose(y, j + (c % 2) / 2)
    assert ((c % 2 == 0) | (j <= n - 2)).all()
    pairs = {tuple(sorted(p)) for p in cKDTree(L.xy).query_pairs(1.0 + 1e-9)}
    springs = {tuple(sorted(p)) for p in L.spring_ij}
    assert pairs == springs  # every unit-distance pair is a spring, and only those
    ang = L.spring_angle
    assert set(np.unique(ang)) == {-30.0, 30.0, 90.0}
    assert (np.abs(ang[L.is_vertical]) == 90).all()
    if C == 101:
        assert len(L.crack_springs) == 40  # round(0.4 * n)
        cols = np.sort(L.particle_cr[L.spring_ij[L.crack_springs], 0], axis=1)
        assert (cols == [48, 49]).all()


def test_grid_and_canonical_orders_round_trip():
    L = jf.Lattice(12, 7)
    v = np.arange(L.n_springs, dtype=float)
    assert (L.grid_to_springs(L.springs_to_grid(v)) == v).all()
    xy = L.xy + 0.01
    assert np.allclose(L.grid_to_particles(L.particles_to_grid(xy)), xy)


def _forest_disconnected(L, alive):
    """Dual union-find (the run's connectivity test) on the cut springs of ``alive``."""
    return bool(_forest_run(L)(jnp.asarray(L.spring_faces, jnp.int32), jnp.asarray(~alive)))


@functools.lru_cache
def _forest_run(L):
    depth = _connectivity.forest_depth(L)

    @jax.jit
    def run(faces, cut):
        p = jnp.arange(L.n_faces + 2, dtype=jnp.int32)[:, None]
        r = jnp.zeros_like(p)

        def body(c, fc):
            f, do = fc
            return _connectivity.union(*c, f[:1], f[1:], do[None], depth), None

        (p, r), _ = jax.lax.scan(body, (p, r), (faces, cut))
        return _connectivity.walls_disconnected(p, L, depth)[0]

    return run


@pytest.mark.parametrize("shape,seed", [((11, 10), 0), ((12, 7), 1), ((8, 6), 2)])
def test_dual_connectivity_matches_graph_search(shape, seed):
    """Planar duality: walls disconnected <=> TOP and BOTTOM faces joined by cut springs."""
    L = jf.Lattice(*shape, crack=False)
    rng = np.random.default_rng(seed)
    outcomes = set()
    for trial in range(30):
        p = rng.uniform(0.2, 0.7)
        alive = rng.random(L.n_springs) > p
        truth = not L.connected(alive)
        assert _forest_disconnected(L, alive) == truth
        outcomes.add(truth)
    assert outcomes == {True, False}  # both cases were exercised


def test_initial_forest_contains_the_crack():
    L = jf.Lattice(11, 10)
    parent, rank = _connectivity.initial_forest(L)

    def root(x):
        while parent[x] != x:
            x = parent[x]
        return x

    faces = L.spring_faces[L.crack_springs]
    assert len({root(f) for f in faces.ravel()}) == 1  # the crack's faces are one tree
    assert root(L.n_faces) == root(faces[0, 0])  # ... joined to the top outer face
    assert root(L.n_faces + 1) != root(L.n_faces)


def test_bad_lattices():
    for args in [(5, 10), (11, 3), (11.5, 10)]:
        with pytest.raises((ValueError, TypeError)):
            jf.Lattice(*args)
