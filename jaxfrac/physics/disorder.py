"""Disorder: which springs are soft, and the spring constant of every spring.

Units (MODEL.md): the soft constant k2 = 1 and the hard constant k1 = k >= 1. Both stay
arguments so that derivatives with respect to them can be taken.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._errors import InputError
from .lattice import Lattice


def check_fraction(r) -> float:
    r = float(r)
    if not (0.0 <= r <= 1.0) or np.isnan(r):
        raise ValueError(f"the soft-spring fraction r must lie in [0, 1], got {r}")
    return r


def draw_soft(key, lattice: Lattice, r: float, *, exact: bool = False) -> Bool[Array, " n_springs"]:
    """Random soft/hard assignment: True where a spring is soft.

    Bernoulli (default): each spring independently soft with probability r, drawn as
    ``jax.random.uniform(key, (n_springs,)) < r``. ``exact=True``: exactly round(r * n_springs)
    soft springs, a uniformly random subset (``jax.random.permutation``). Crack springs are drawn
    like the others (they are cut anyway), so the draw does not depend on the crack option.
    """
    r = check_fraction(r)
    n = lattice.n_springs
    if exact:
        m = int(round(r * n))
        perm = jax.random.permutation(key, n)
        return jnp.zeros(n, bool).at[perm[:m]].set(True)
    return jax.random.uniform(key, (n,)) < r


def ensemble_spring_constants(seed: int, lattice: Lattice, r: float, k: float, samples: int, *,
                              exact: bool = False, k2: float = 1.0, start: int = 0) -> np.ndarray:
    """Spring constants of disorder samples start .. start + samples - 1, (samples, n_springs) NumPy.

    Sample i is soft/hard by ``draw_soft(fold_in(PRNGKey(seed), i), ...)``: the convention of
    ``jaxfrac run --seed``, of the sweeps' blocks and of the experiments, so a sample is
    reproducible on its own.
    """
    return np.where(ensemble_soft(seed, lattice, r, samples, exact=exact, start=start), k2, float(k))


def ensemble_soft(seed: int, lattice: Lattice, r: float, samples: int, *, exact: bool = False,
                  start: int = 0) -> np.ndarray:
    """The soft-spring masks (samples, n_springs) bool of :func:`ensemble_spring_constants`."""
    key = jax.random.PRNGKey(seed)
    return np.stack([np.asarray(draw_soft(jax.random.fold_in(key, i), lattice, r, exact=exact))
                     for i in range(start, start + samples)])


def spring_constants(
    soft: Bool[Array, "*batch n_springs"], k1: float | Array = 10.0, k2: float | Array = 1.0
) -> Float[Array, "*batch n_springs"]:
    """Spring constants: k2 where ``soft``, else k1 (differentiable in k1 and k2)."""
    k1 = jnp.asarray(k1)
    k2 = jnp.asarray(k2)
    return jnp.where(soft, k2, k1)


def check_spring_constants(k, lattice: Lattice) -> np.ndarray:
    """Validate explicit spring constants: shape (n_springs,) or (samples, n_springs), all > 0.

    Returns them as a float NumPy array of shape (samples, n_springs).
    """
    arr = np.asarray(k, dtype=float)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[-1] != lattice.n_springs:
        raise ValueError(
            f"explicit spring constants need shape (n_springs,) or (samples, n_springs) with "
            f"n_springs = {lattice.n_springs} for a {lattice.cols} x {lattice.rows} lattice; "
            f"got shape {np.shape(k)}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError("explicit spring constants must be finite and > 0")
    return arr


def check_k(k, lattice: Lattice, *, batched: bool):
    """Shape (n_springs,) or (samples, n_springs), finite and > 0 (when concrete)."""
    shape = np.shape(k)
    want = "(samples, n_springs)" if batched else "(n_springs,)"
    ok = (len(shape) == (2 if batched else 1)) and shape[-1] == lattice.n_springs
    if not ok:
        raise InputError(f"spring constants need shape {want} with n_springs = {lattice.n_springs} "
                         f"for a {lattice.cols} x {lattice.rows} lattice; got {shape}")
    try:
        arr = np.asarray(k, float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError("spring constants must be finite and > 0")
    return float(arr.max())

