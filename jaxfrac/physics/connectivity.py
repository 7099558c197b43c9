"""Wall-to-wall connectivity through the dual graph, updated one cut at a time.

The lattice is planar, so (planar duality, see :attr:`Lattice.spring_faces`) the two walls are
disconnected exactly when the TOP and BOTTOM outer faces are joined through cut springs.
Cuts only ever join faces, so a union-find forest over the faces answers the question after
every cut in O(log N) work, instead of a graph search over the whole lattice.

The forest is (parent, rank) integer arrays; union by rank keeps every tree shallower than
log2(n_faces + 2) + 1, so ``find`` is a fixed-length loop (no ``while_loop``: nothing here blocks
reverse-mode differentiation of a loop that contains it).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .lattice import Lattice


def forest_depth(lattice: Lattice) -> int:
    return int(math.ceil(math.log2(lattice.n_faces + 2))) + 1


def host_find(parent: np.ndarray, x: int) -> int:
    """The root of face x in a host (NumPy) forest."""
    while parent[x] != x:
        x = parent[x]
    return x


def host_union(parent: np.ndarray, rank: np.ndarray, a: int, b: int) -> None:
    """Join the trees of faces a and b of a host forest (union by rank), in place."""
    a, b = host_find(parent, a), host_find(parent, b)
    if a == b:
        return
    if rank[a] < rank[b]:
        a, b = b, a
    parent[b] = a
    rank[a] += rank[a] == rank[b]


def host_walls_disconnected(parent: np.ndarray, lattice: Lattice) -> bool:
    """Whether the TOP and BOTTOM outer faces are joined: the walls are disconnected."""
    return host_find(parent, lattice.n_faces) == host_find(parent, lattice.n_faces + 1)


def initial_forest(lattice: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """(parent, rank) of the dual forest with the initial crack's springs already cut."""
    m = lattice.n_faces + 2
    parent = np.arange(m, dtype=np.int32)
    rank = np.zeros(m, dtype=np.int32)
    for e in lattice.crack_springs:
        host_union(parent, rank, *lattice.spring_faces[e])
    return parent, rank


def find(parent, x, depth: int):
    """Roots of x (B,) in the forests parent (m, B), one forest per lane."""
    lanes = jnp.arange(parent.shape[-1])
    return jax.lax.fori_loop(0, depth, lambda _, y: parent[y, lanes], jnp.asarray(x, parent.dtype))


def union(parent, rank, a, b, do, depth: int):
    """Join, per lane, the trees of faces a and b (B,) where ``do`` (union by rank)."""
    lanes = jnp.arange(parent.shape[-1])
    ra, rb = find(parent, a, depth), find(parent, b, depth)
    do = do & (ra != rb)
    swap = rank[ra, lanes] < rank[rb, lanes]
    hi, lo = jnp.where(swap, rb, ra), jnp.where(swap, ra, rb)
    parent = parent.at[lo, lanes].set(jnp.where(do, hi, parent[lo, lanes]))
    rank = rank.at[hi, lanes].add((do & (rank[hi, lanes] == rank[lo, lanes])).astype(rank.dtype))
    return parent, rank


def walls_disconnected(parent, lattice: Lattice, depth: int):
    """(B,) bool: TOP and BOTTOM in one tree, i.e. no path of alive springs joins the walls."""
    B = parent.shape[-1]
    top = jnp.full((B,), lattice.n_faces, jnp.int32)
    return find(parent, top, depth) == find(parent, top + 1, depth)
