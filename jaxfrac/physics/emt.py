"""Effective-medium theory (Feng, Thorpe & Garboczi) for the Young's modulus of the lattice.

A fraction r of springs k2 (soft) and 1 - r of k1 (hard) behave like a uniform lattice of
springs k* solving

    (1 - r) (k* - k1) / (k* + 2 k1) + r (k* - k2) / (k* + 2 k2) = 0,

and a uniform triangular lattice of springs k has Y = 2 k / sqrt(3) (Poisson ratio 1/3).
With k2 = 1, k1 = k the positive root is Y = (-b + sqrt(b^2 + 8k)) / sqrt(3),
b = (k - 1)(3r - 1) + 1. (The paper prints k* + k2 in the second denominator, which
contradicts its own closed form; MODEL.md takes the standard k* + 2 k2.)
"""

from __future__ import annotations

import jax.numpy as jnp


def emt_k_star(r, k1=10.0, k2=1.0):
    """Effective spring constant k* (positive root of the EMT condition), any k1, k2 > 0."""
    r, k1, k2 = jnp.asarray(r), jnp.asarray(k1), jnp.asarray(k2)
    # Clearing denominators: k*^2 + k* [2(k1 + k2) - 3((1-r) k1 + r k2)] - 2 k1 k2 = 0.
    b = 2 * (k1 + k2) - 3 * ((1 - r) * k1 + r * k2)
    return 0.5 * (-b + jnp.sqrt(b**2 + 8 * k1 * k2))


def emt_youngs_modulus(r, k=10.0):
    """Y = 2 k* / sqrt(3) in units k2 = 1: the closed form (-b + sqrt(b^2 + 8k)) / sqrt(3)."""
    r, k = jnp.asarray(r), jnp.asarray(k)
    b = (k - 1) * (3 * r - 1) + 1
    return (-b + jnp.sqrt(b**2 + 8 * k)) / jnp.sqrt(3.0)
