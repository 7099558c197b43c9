"""Spring forces, criterion quantities, wall stress and elastic energy, in pure JAX.

Two independent formulations of the same physics:

* :func:`grid_eval` on the grid layout of :mod:`jaxfrac.physics.lattice` (fixed-offset neighbour
  arrays; the reference for the C kernel, the fallback backend, and what derivatives use);
* :func:`edge_forces` on the canonical spring table (gather positions per spring, scatter-add
  forces): general, slow, and the cross-check for the grid kernel.

State convention: particle *displacements* ``u`` from the reference lattice (shape (2, C, n)),
so that spring vectors are (reference vector) + (difference of displacements); this keeps small
numbers small, which matters in float32. Spring constants ``k`` (shape (3, C, n)) are zero for
cut springs and unused grid entries. Units: l0 = 1, eta = 1, so a velocity equals a force.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import criteria as _criteria
from .lattice import LOWER, UPPER, VERTICAL, Lattice

#: The wall models, in the order of their codes (the C kernel's ``Walls`` enum is generated
#: from this tuple by :mod:`jaxfrac.engine.contract`).
WALLS = ("free", "clamped", "compressible")
WALL_CODE = {name: i for i, name in enumerate(WALLS)}


class Eval(NamedTuple):
    """Everything one evaluation of the lattice at positions u gives.

    velocity: (2, C, n) particle velocities (forces / eta, walls constrained)
    s: (3, C, n) criterion quantity of every spring (0 for cut springs)
    sigma: (2,) wall stress (left, right), MODEL.md's definition
    energy: () elastic energy of the alive springs
    """

    velocity: Float[Array, "2 C n"]
    s: Float[Array, "3 C n"]
    sigma: Float[Array, "2"]
    energy: Float[Array, ""]


def spring_vectors(u: Float[Array, "2 C n"], lattice: Lattice) -> Float[Array, "2 3 C n"]:
    """Current spring vectors (first -> second endpoint) of every grid entry."""
    odd, even, sx = lattice.strip_columns
    ux, uy = u[0], u[1]
    pad_j = lambda a: jnp.pad(a, ((0, 0), (0, 1)))  # noqa: E731
    vx = pad_j(ux[:, 1:] - ux[:, :-1])
    vy = 1.0 + pad_j(uy[:, 1:] - uy[:, :-1])
    ox, oy = ux[odd], uy[odd]
    ex, ey = ux[even], uy[even]
    ex_up, ey_up = pad_j(ex[:, 1:]), pad_j(ey[:, 1:])
    sx = jnp.asarray(sx, u.dtype)[:, None]
    lox, loy = sx + ex - ox, -0.5 + ey - oy
    upx, upy = sx + ex_up - ox, 0.5 + ey_up - oy
    return jnp.stack([jnp.stack([vx, lox, upx]), jnp.stack([vy, loy, upy])])


def _accumulate(f: Float[Array, "2 3 C n"], lattice: Lattice) -> Float[Array, "2 C n"]:
    """Sum spring forces f (on each spring's first endpoint; minus that on the second)."""
    odd, even, _ = lattice.strip_columns
    shift = lambda a: jnp.pad(a[..., :-1], ((0, 0), (0, 0), (1, 0)))  # row j <- row j-1  # noqa: E731
    fv, flo, fup = f[:, VERTICAL], f[:, LOWER], f[:, UPPER]
    F = fv - shift(fv)
    F = F.at[:, odd].add(flo + fup)
    F = F.at[:, even].add(-(flo + shift(fup)))
    return F


def wall_velocity(F: Float[Array, "2 C n"], vs, walls: str, lattice: Lattice) -> Float[Array, "2 C n"]:
    """Velocities from forces (eta = 1) with the wall columns constrained.

    Walls move outward at ``vs`` in x. Vertically: ``free`` rigid walls move with the mean
    vertical force of their particles (drag N_w eta); ``clamped`` do not move; ``compressible``
    walls let each particle move on its own.
    """
    valid = jnp.asarray(lattice.particle_valid, F.dtype)
    v = F * valid
    C = lattice.cols
    for col, sign in ((0, -1.0), (C - 1, 1.0)):
        m = valid[col]
        if walls == "free":
            vy = jnp.sum(F[1, col] * m) / jnp.sum(m) * m
        elif walls == "clamped":
            vy = jnp.zeros_like(m)
        else:
            vy = F[1, col] * m
        v = v.at[0, col].set(sign * vs * m).at[1, col].set(vy)
    return v


def grid_eval(
    u: Float[Array, "2 C n"],
    k: Float[Array, "3 C n"],
    vs,
    *,
    lattice: Lattice,
    walls: str = "free",
    criterion: str = "force",
    energy_reading: str = "half",
) -> Eval:
    """Evaluate forces, velocities, criterion quantities, wall stress and energy at u."""
    d = spring_vectors(u, lattice)
    length = _length(d)
    g = k * (1.0 - 1.0 / length)  # tension / length
    F = _accumulate(g[None] * d, lattice)
    C = lattice.cols
    wall_x = jnp.abs(d[0, LOWER:]) * g[LOWER:]  # diagonals only: wall verticals have dx = 0
    sigma = jnp.stack([wall_x[:, 0].sum(), wall_x[:, C - 2].sum()]) / lattice.H0
    s = _criteria.quantity(criterion, k, length, energy_reading)
    energy = jnp.sum(_criteria.released_energy(k, length))
    return Eval(wall_velocity(F, vs, walls, lattice), s, sigma, energy)


def evaluate(geometry, u, k, vs, *, walls: str = "free", criterion: str = "force",
             energy_reading: str = "half") -> Eval:
    """The evaluation of any geometry (:mod:`jaxfrac.physics.geometry`) at displacements u
    (layout ``(2,) + particle_shape``): the lattice's grid stencil (:func:`grid_eval`) or a
    network's edge list (:func:`edge_eval`)."""
    if geometry.layout == "grid":
        return grid_eval(u, k, vs, lattice=geometry, walls=walls, criterion=criterion, energy_reading=energy_reading)
    return edge_eval(u, k, vs, network=geometry, walls=walls, criterion=criterion, energy_reading=energy_reading)


def lengths(geometry, u):
    """Current spring lengths of any geometry, in its spring layout."""
    if geometry.layout == "grid":
        return spring_lengths(u, geometry)
    return _length(_edge_vectors(u, geometry))


def rest_lengths(geometry, dtype, *, lanes: bool = False):
    """The geometry's rest lengths l0 as the evaluations use them (the engines' spring layout):
    the lattice's 1.0 (a Python float, so its programs stay what they were), a network's (S_g,)
    array of ``dtype`` (``edge_rest``: padding springs 1), with a trailing axis for the lanes if
    ``lanes``."""
    if geometry.layout == "grid":
        return geometry.rest
    rest = jnp.asarray(geometry.edge_rest, dtype)
    return rest[:, None] if lanes else rest


def _edge_vectors(u: Float[Array, "2 P"], net) -> Float[Array, "2 S"]:
    i, j = net.edge_ij[:, 0], net.edge_ij[:, 1]
    return jnp.asarray(net.edge_ref, u.dtype) + (u[:, j] - u[:, i])


def edge_eval(
    u: Float[Array, "2 P"],
    k: Float[Array, " S"],
    vs,
    *,
    network,
    walls: str = "free",
    criterion: str = "force",
    energy_reading: str = "half",
) -> Eval:
    """:func:`grid_eval` for a spring network (a :class:`jaxfrac.physics.geometry.NetworkGeometry`):
    gather the springs' endpoints, tension k (l - l0) with each spring's own rest length,
    scatter-add the forces (``segment_sum``); the walls are particle sets (x prescribed, y by the
    wall model, as :func:`wall_velocity`); the wall stress is the inward x-force of the springs
    joining each wall to particles outside it, over H0 (docs/network.md)."""
    net = network
    d = _edge_vectors(u, net)
    length = _length(d)
    rest = rest_lengths(net, u.dtype)
    tension = k * (length - rest)
    f = (tension / length)[None] * d  # force on each spring's first endpoint
    P = net.particle_shape[0]
    i, j = net.edge_ij[:, 0], net.edge_ij[:, 1]
    F = (jax.ops.segment_sum(f.T, i, P) - jax.ops.segment_sum(f.T, j, P)).T
    sigma = jnp.sum(jnp.asarray(net.edge_wall_weights, u.dtype) * f[0][None], axis=1) / net.H0
    v = F
    for side, sign in enumerate((-1.0, 1.0)):
        mask = jnp.asarray(net.grid_wall_masks[side])
        if walls == "free":
            vy = jnp.sum(jnp.where(mask, F[1], 0.0)) / net.wall_counts[side]
        elif walls == "clamped":
            vy = 0.0
        else:
            vy = F[1]
        v = jnp.stack([jnp.where(mask, sign * vs, v[0]), jnp.where(mask, vy, v[1])])
    s = _criteria.quantity(criterion, k, length, energy_reading, rest)
    energy = jnp.sum(_criteria.released_energy(k, length, rest))
    return Eval(v, s, sigma, energy)


def _length(d):
    """|d|, kept away from 0 (|d|^2 floored at the dtype's smallest normal; the C kernel adds
    a tiny value instead, which costs it nothing): a cut spring whose two ends coincide
    (nothing keeps particles apart) then has zero force instead of 0 * inf = NaN. No other
    value changes."""
    return jnp.sqrt(jnp.maximum(d[0] ** 2 + d[1] ** 2, jnp.finfo(d.dtype).tiny))


def spring_lengths(u: Float[Array, "2 C n"], lattice: Lattice) -> Float[Array, "3 C n"]:
    return _length(spring_vectors(u, lattice))


# ---------------------------------------------------------------- edge list
def edge_forces(
    x: Float[Array, "N 2"], k: Float[Array, " n_springs"], ij: np.ndarray
) -> tuple[Float[Array, "N 2"], Float[Array, " n_springs"]]:
    """Forces on particles at absolute positions x, and spring tensions, from a spring list.

    F_i = sum_j k_ij (|x_j - x_i| - 1) (x_j - x_i)/|x_j - x_i|: gather, compute, scatter-add.
    """
    i, j = jnp.asarray(ij[:, 0]), jnp.asarray(ij[:, 1])
    d = x[j] - x[i]
    length = jnp.linalg.norm(d, axis=1)
    tension = k * (length - 1.0)
    f = (tension / length)[:, None] * d
    N = x.shape[0]
    F = jax.ops.segment_sum(f, i, N) - jax.ops.segment_sum(f, j, N)
    return F, tension


def edge_wall_stress(x, k, lattice: Lattice) -> Float[Array, "2"]:
    """MODEL.md's wall stress from the spring list: (1/H0) sum of k(|d|-1)|dx|/|d| per wall."""
    ij = lattice.spring_ij
    d = x[ij[:, 1]] - x[ij[:, 0]]
    length = jnp.linalg.norm(d, axis=1)
    term = k * (length - 1.0) * jnp.abs(d[:, 0]) / length
    w = lattice.wall_springs
    return jnp.stack([jnp.sum(term * (w == -1)), jnp.sum(term * (w == 1))]) / lattice.H0
