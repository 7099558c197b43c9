"""The loading and energy rules of MODEL.md, stated once for every engine.

Both walls move out at v_s each, so the strain is linear in time; the energy the walls put in
over a step, the trapezoid rule for E_s, and the energy balance that guards a run against
numerical instability are each one function here. The pure-JAX loop (jaxfrac/engine/loop.py),
the diffrax path and the host methods call these; the C engine (``csrc/kernel.cc``) has the same
expressions as inline functions of the same names, and :func:`jaxfrac.engine.kernel.check_rules`
compares them with these, to the bit, whenever it loads the kernel (``jaxfrac_probe_observables``).
Keep the operation order: the two engines round alike because they evaluate the same expression
in the same order.

Units: lengths in the rest length l0, time in eta / k_soft, stresses in k_soft / l0, energies
in k_soft l0^2 (MODEL.md).
"""

from __future__ import annotations

#: The floor of the energy balance's denominator (an unstrained lattice has U = 0 and no work).
TINY = 1e-300


def strain(t, vs, W0):
    """eps = (X_r - X_l - W0) / W0 = 2 v_s t / W0: both walls move out at v_s from t = 0."""
    return 2.0 * vs * t / W0


def time_at_strain(eps, vs, W0):
    """The time t at which the walls reach strain eps: eps W0 / (2 v_s) (inverse of :func:`strain`)."""
    return eps * W0 / (2.0 * vs)


def wall_work(H0, vs, h, sigma_sum_old, sigma_sum_new):
    """The work the walls do on the lattice over a step of length h, by the trapezoid rule:
    H0 v_s h (sigma_l + sigma_r at the start + the same at the end) / 2 (each wall moves v_s h
    against its force H0 sigma)."""
    return H0 * vs * h * 0.5 * (sigma_sum_old + sigma_sum_new)


def E_s_increment(H0, W0, mean_old, mean_new, deps):
    """The increment of the elastic energy stored by the loading, E_s = H0 W0 int sigma deps, over
    a step in which the strain grows by deps and the mean wall stress goes from mean_old to
    mean_new (the stress before any cut of the step): the trapezoid rule."""
    return H0 * W0 * 0.5 * (mean_old + mean_new) * deps


def energy_excess(energy_new, energy_old, work):
    """The energy balance of a step, relative: (U_new - U_old - W) / (U_old + |W|). Overdamped
    dynamics dissipate, so U_new - U_old <= W (the walls' work) for the exact flow; a stable
    integration stays slightly below 0, an unstable one gains energy (the engines stop a run whose
    excess exceeds the guard's tolerance)."""
    return (energy_new - energy_old - work) / (energy_old + abs(work) + TINY)
