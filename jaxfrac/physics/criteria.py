"""Breaking rules: the quantity s compared with the threshold, and the energy a cut releases.

* ``"force"`` (default): s = k (l - l0), the tension; compression (s < 0) never breaks a spring.
* ``"energy"``: s = sign(l - l0) c k (l - l0)^2, the elastic energy signed by tension, so that
  the crossing-time interpolation is linear through zero and compressed springs never break.
  The coefficient c is the *reading* of the paper's energy threshold (``energy_reading``):

  - ``"half"`` (default, MODEL.md): c = 1/2, s is the spring's elastic energy
    k (l - l0)^2 / 2;
  - ``"full"``: c = 1, s = k (l - l0)^2 (the paper's "e* = 5" read without the 1/2).

A spring breaks when s exceeds the threshold (sigma* = 1 for the force rule in MODEL.md's units,
e* for the energy rule; the paper uses e* = 5). The energy a cut releases is counted in the
criterion's own units: |s| at the cut under the energy rule (so E_r = sum of c k (l - l0)^2), and
the elastic energy k (l - l0)^2 / 2 = s^2 / 2k under the force rule. Lengths in units of l0 = 1.

The functions use only arithmetic and ``abs``, so they take JAX and NumPy arrays alike (NumPy
in, NumPy out: the quasi-static model, :mod:`jaxfrac.methods.quasistatic`, calls them on the host).

This module is the one statement of the rule: the C kernel receives the criterion's code and the
coefficient c from here and computes s = (k (l - 1) c) |l - 1| and the released energy with the
same operations; :func:`jaxfrac.engine.kernel.check_rules` compares the kernel's two functions with
:func:`quantity` and :func:`released` on probe springs whenever it loads the kernel.
"""

from __future__ import annotations

#: The breaking rules, in the order of their codes (the C kernel's ``Criterion`` enum is
#: generated from this tuple by :mod:`jaxfrac.engine.contract`).
CRITERIA = ("force", "energy")
CRITERION_CODE = {name: i for i, name in enumerate(CRITERIA)}
#: c in s = c k (l - 1) |l - 1| for each reading (exact powers of two: the two readings' s differ
#: by exactly a factor of two in floating point).
ENERGY_COEFFICIENT = {"half": 0.5, "full": 1.0}
ENERGY_READINGS = tuple(ENERGY_COEFFICIENT)



def energy_coefficient(reading: str) -> float:
    if reading not in ENERGY_READINGS:
        raise ValueError(f"unknown energy reading {reading!r}; choose one of {', '.join(ENERGY_READINGS)}")
    return ENERGY_COEFFICIENT[reading]


def quantity(kind: str, k, length, reading: str = "half", rest=1.0):
    """The criterion's quantity s for springs of constant ``k``, current ``length`` and rest
    length ``rest`` (1 on the paper's lattice; a spring network's own l0 per spring)."""
    stretch = length - rest
    tension = k * stretch
    if kind == "force":
        return tension
    return energy_coefficient(reading) * tension * abs(stretch)


def released(kind: str, s, k):
    """Energy released by cutting a spring whose criterion quantity is ``s``, in the criterion's
    units: s^2 / 2k (the elastic energy) for the force rule, |s| for the energy rule."""
    if kind == "force":
        return s**2 / (2 * k)
    return abs(s)


def released_energy(k, length, rest=1.0):
    """Elastic energy k (l - l0)^2 / 2 of a spring, l0 = ``rest`` (the lattice's energy; what a
    cut releases under the force rule and the energy rule's "half" reading)."""
    return 0.5 * k * (length - rest) ** 2


def max_tension(kind: str, k_max, threshold, reading: str = "half"):
    """The largest tension k (l - 1) an alive spring of constant <= k_max can hold below the
    threshold: the threshold itself (force rule), sqrt(k_max threshold / c) (energy rule)."""
    if kind == "force":
        return threshold
    return (k_max * threshold / energy_coefficient(reading)) ** 0.5
