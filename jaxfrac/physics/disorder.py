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
            f"n_springs = {lattice.n_springs} for the {_what(lattice)}; "
            f"got shape {np.shape(k)}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError("explicit spring constants must be finite and > 0")
    return arr


def _what(geometry) -> str:
    """'C x n lattice' or the network's description (messages)."""
    if isinstance(geometry, Lattice):
        return f"{geometry.cols} x {geometry.rows} lattice"
    return geometry.describe


def check_k(k, lattice: Lattice, *, batched: bool):
    """Shape (n_springs,) or (samples, n_springs), finite and > 0 (when concrete)."""
    shape = np.shape(k)
    want = "(samples, n_springs)" if batched else "(n_springs,)"
    ok = (len(shape) == (2 if batched else 1)) and shape[-1] == lattice.n_springs
    if not ok:
        raise InputError(f"spring constants need shape {want} with n_springs = {lattice.n_springs} "
                         f"for the {_what(lattice)}; got {shape}")
    try:
        arr = np.asarray(k, float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError("spring constants must be finite and > 0")
    return float(arr.max())



# ------------------------------------------------------------------------- threshold disorder
#: The threshold-disorder laws: a spring's threshold multiplier t (it breaks when its criterion
#: quantity s exceeds threshold x t) is drawn per spring, independently,
#:
#: * ``"uniform:W"``: t uniform in [1 - W, 1 + W], 0 <= W < 1 (W = 0: every t is 1);
#: * ``"weibull:M"``: Weibull with modulus (shape) M > 0 scaled to mean 1,
#:   t = (-log(1 - U))^(1/M) / Gamma(1 + 1/M), U uniform in [0, 1).
THRESHOLD_LAWS = ("uniform", "weibull")

#: The fold of a sample's key that draws its thresholds: sample i's spring constants use
#: ``fold_in(PRNGKey(seed), i)`` itself (:func:`ensemble_soft`), its thresholds
#: ``fold_in(fold_in(PRNGKey(seed), i), THRESHOLD_STREAM)``: an independent stream, so adding
#: threshold disorder leaves every spring-constant draw as it was.
THRESHOLD_STREAM = 1
#: The fold of a sample's key that seeds its own random network (``jaxfrac run --network random
#: --network-per-sample``): ``fold_in(fold_in(PRNGKey(seed), i), NETWORK_STREAM)``, independent
#: of the sample's spring constants and thresholds.
NETWORK_STREAM = 2


def parse_threshold_disorder(spec: str) -> tuple[str, float]:
    """``"uniform:W"`` or ``"weibull:M"`` -> (law, parameter), checked (InputError otherwise)."""
    law, sep, value = str(spec).partition(":")
    law = law.strip().lower()
    if law not in THRESHOLD_LAWS or not sep:
        raise InputError(f"threshold disorder must be 'uniform:W' (0 <= W < 1) or 'weibull:M' (M > 0), got {spec!r}")
    try:
        x = float(value)
    except ValueError:
        raise InputError(f"threshold disorder {spec!r}: {value!r} is not a number") from None
    if law == "uniform" and not (0.0 <= x < 1.0):
        raise InputError(f"threshold disorder uniform:W needs 0 <= W < 1 (thresholds stay positive), got W = {x}")
    if law == "weibull" and not (x > 0.0 and np.isfinite(x)):
        raise InputError(f"threshold disorder weibull:M needs a modulus M > 0, got M = {x}")
    return law, x


def draw_thresholds(key, lattice: Lattice, spec: str) -> np.ndarray:
    """Threshold multipliers (n_springs,) float64 of one sample drawn from ``key`` by the law
    ``spec`` (:data:`THRESHOLD_LAWS`); pass the sample's threshold key (see
    :data:`THRESHOLD_STREAM`, :func:`ensemble_thresholds`)."""
    law, x = parse_threshold_disorder(spec)
    u = np.asarray(jax.random.uniform(key, (lattice.n_springs,), dtype=jnp.float64 if jax.config.jax_enable_x64
                                      else jnp.float32), np.float64)
    if law == "uniform":
        return (1.0 - x) + (2.0 * x) * u
    from math import gamma

    return (-np.log1p(-u)) ** (1.0 / x) / gamma(1.0 + 1.0 / x)


def network_seed(seed: int, sample: int) -> int:
    """The seed (0 <= seed < 2^31) of sample ``sample``'s own random network, drawn from the
    sample's key folded with :data:`NETWORK_STREAM`."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), sample), NETWORK_STREAM)
    return int(jax.random.randint(key, (), 0, 2**31 - 1))


def threshold_key(seed: int, sample: int):
    """The key of sample ``sample``'s thresholds: fold_in(fold_in(PRNGKey(seed), sample), THRESHOLD_STREAM)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), sample), THRESHOLD_STREAM)


def ensemble_thresholds(seed: int, lattice: Lattice, spec: str, samples: int, *, start: int = 0) -> np.ndarray:
    """Threshold multipliers (samples, n_springs) of samples start .. start + samples - 1, each
    from its own key (:func:`threshold_key`), so a sample's thresholds are reproducible on their
    own and independent of its spring constants (:func:`ensemble_soft`)."""
    parse_threshold_disorder(spec)
    return np.stack([draw_thresholds(threshold_key(seed, i), lattice, spec) for i in range(start, start + samples)])


def check_thresholds(t, lattice: Lattice, samples: int | None = None) -> np.ndarray:
    """Threshold multipliers: shape (n_springs,) or (samples, n_springs), finite and > 0
    (InputError otherwise); returned as float64 (samples, n_springs) (a single row is repeated
    for ``samples`` samples)."""
    try:
        arr = np.asarray(t, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        raise InputError("thresholds must be concrete arrays (they are not differentiated: "
                         "d/dthreshold is the derivative with respect to the scalar threshold)") from None
    if arr.ndim == 1:
        arr = arr[None]
    n = lattice.n_springs
    if arr.ndim != 2 or arr.shape[-1] != n or (samples is not None and arr.shape[0] not in (1, samples)):
        want = "(n_springs,) or (samples, n_springs)" if samples is None else f"(n_springs,) or ({samples}, n_springs)"
        raise InputError(f"thresholds (per-spring threshold multipliers) need shape {want} with n_springs = {n} "
                         f"for the {_what(lattice)}; got {np.shape(t)}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError("thresholds (per-spring threshold multipliers) must be finite and > 0")
    if samples is not None and arr.shape[0] == 1 and samples > 1:
        arr = np.repeat(arr, samples, axis=0)
    return arr
