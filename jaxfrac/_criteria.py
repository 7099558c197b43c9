"""Breaking rules: the quantity s compared with the threshold, and the energy a cut releases.

* ``"force"`` (default): s = k (l - l0), the tension; compression (s < 0) never breaks a spring.
* ``"energy"``: s = sign(l - l0) k (l - l0)^2 / 2, the elastic energy signed by tension, so that
  the crossing-time interpolation is linear through zero and compressed springs never break.

A spring breaks when s exceeds the threshold (sigma* = 1 for the force rule in MODEL.md's units,
e* for the energy rule; the paper uses e* = 5). Lengths in units of l0 = 1.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _contract

CRITERIA = _contract.CRITERIA
CRITERION_CODE = {name: _contract.code(CRITERIA, name) for name in CRITERIA}


def check_criterion(kind: str) -> str:
    if kind not in CRITERIA:
        raise ValueError(f"unknown criterion {kind!r}; choose one of {', '.join(CRITERIA)}")
    return kind


def quantity(kind: str, k, length):
    """The criterion's quantity s for springs of constant ``k`` and current ``length``."""
    stretch = length - 1.0
    tension = k * stretch
    if kind == "force":
        return tension
    return 0.5 * tension * jnp.abs(stretch)


def released_energy(k, length):
    """Elastic energy k (l - 1)^2 / 2 of a spring, released when it is cut."""
    return 0.5 * k * (length - 1.0) ** 2
