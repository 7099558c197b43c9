"""What every entry point does before it runs: options resolved and checked, the static spec
built, the spring constants laid out on the lanes; and the check of a finished result.

Shared by :mod:`jaxfrac.run.simulate`, :mod:`jaxfrac.run.ensemble` and
:mod:`jaxfrac.run.reverse`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import BufferOverflowError, StabilityError
from ..engine.results import Result
from ..engine.state import (BREAKS_FULL, CURVE_FULL, H_COLLAPSE, STEP_COLLAPSED, TOO_MANY_CUTS, UNSTABLE, Recording,
                            RunSpec)
from ..physics.disorder import check_k, check_thresholds
from ..physics.geometry import as_geometry
from ..physics.lattice import Lattice
from . import options as _options


def check_result(res: Result, opts: _options.Options, solver, k_max, dt=None) -> None:
    """Raise on runs that did not finish cleanly (only for concrete results).

    ``dt``: the time step(s) the run used, per sample or one value (default: ``opts.dt``)."""
    try:
        status = np.atleast_1d(np.asarray(res.status))
        excess = np.atleast_1d(np.asarray(res.energy_excess))
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    bad = lambda code: np.flatnonzero(status == code)  # noqa: E731
    if len(bad(UNSTABLE)):
        idx = bad(UNSTABLE)
        guarded = excess[idx] > float(opts.energy_tol)
        parts = []
        if guarded.any():
            parts.append(f"a step gained more energy than the walls put in, in sample(s) {idx[guarded].tolist()}")
        if not guarded.all():
            parts.append(f"positions went non-finite before the energy guard fired, in sample(s) "
                         f"{idx[~guarded].tolist()} (if dt is well inside the bound, this is not a "
                         f"time-step instability: please report it)")
        msg = "run went unstable: " + "; ".join(parts)
        km = _options._concrete(k_max)
        dts = np.broadcast_to(np.asarray(opts.dt if dt is None else dt, float), status.shape)
        if km is not None:
            msg += "; " + _options.stability_message(float(dts[idx].max()), km, solver).replace("is past", "vs")
        raise StabilityError(msg)
    if len(bad(STEP_COLLAPSED)):
        raise StabilityError(
            f"the adaptive step collapsed (below {H_COLLAPSE:g} dt) in sample(s) {bad(STEP_COLLAPSED).tolist()}: "
            f"the error control rejected every step it tried; loosen rtol / atol (solver {solver.name!r})")
    for code, what, fix in (
        (BREAKS_FULL, "break-event buffer", "max_breaks"),
        (CURVE_FULL, "stress-strain curve buffer", "max_curve (or a larger record_every)"),
        (TOO_MANY_CUTS, "buffer of springs cut at one instant", "max_cuts_at_once"),
    ):
        if len(bad(code)):
            raise BufferOverflowError(f"the {what} filled up in sample(s) {bad(code).tolist()}; "
                                      f"increase {fix} (the run stopped there; no data was dropped silently)")


def is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(xs))


class Prepared(NamedTuple):
    """What :func:`prepare` resolves (a named tuple: callers may unpack it or read its names)."""

    lattice: Lattice
    opts: _options.Options
    solver: object  # the method (jaxfrac.methods.base.Method)
    backend: str  # "ffi", "xla" or "host"
    dtype: object
    k_max: float | None  # the largest spring constant (None if traced)
    spec: RunSpec
    rec: Recording


def prepare(k, lattice, batched, kw) -> Prepared:
    """The run options ``kw`` made, checked (stability included, when the constants are
    concrete) and built into the static spec and recording settings of a run of spring
    constants ``k`` ((samples, n_springs) if ``batched`` else (n_springs,)) on ``lattice``."""
    lattice = as_geometry(lattice)
    # Traced inputs (jvp, jacfwd, jit, vmap) run on the C engine too where it is available: its
    # jvp carries the tangents in the kernel (jaxfrac/engine/c_engine.py). backend="xla" runs the
    # pure-JAX loop (its derivatives are the same, about 20-40x slower).
    traced = is_traced(k, kw.get("vs"), kw.get("dt"), kw.get("threshold"))
    opts = _options.make_options(**kw)
    solver, backend = _options.validate(opts, lattice)
    dtype = _options.resolve_dtype(opts.dtype)
    k_max = check_k(k, lattice, batched=batched)  # None if traced
    if k_max is not None:
        _options.check_stability(opts, solver, k_max, lattice.stability_factor)
    spec, rec = _options.build(opts, lattice, solver, backend, traced)
    return Prepared(lattice, opts, solver, backend, dtype, k_max, spec, rec)


def _spring_lanes(lattice: Lattice, x, B: int, dtype, fill: float):
    """(S, n_springs) per-spring values -> the geometry's spring layout with a trailing lane axis
    of B ((3, C, n, B) on the lattice, (n_springs, B) on a network): ``fill`` where the layout
    holds no spring, extra lanes copy sample 0."""
    x = jnp.asarray(x, dtype)
    S = x.shape[0]
    if B > S:
        x = jnp.concatenate([x, jnp.broadcast_to(x[:1], (B - S, x.shape[1]))])
    shape = tuple(lattice.spring_shape)
    flat = jnp.full((B, int(np.prod(shape))), fill, dtype).at[:, lattice.spring_grid_index].set(x)
    return jnp.moveaxis(flat.reshape((B,) + shape), 0, -1)


def grid_lanes(lattice: Lattice, k, B: int, dtype):
    """(S, n_springs) canonical constants -> (3, C, n, B) grid lanes (0 where the grid holds no
    spring; extra lanes copy sample 0)."""
    return _spring_lanes(lattice, k, B, dtype, 0.0)


def threshold_lanes(lattice: Lattice, t, B: int, dtype):
    """(S, n_springs) threshold multipliers -> (3, C, n, B) grid lanes (1 where the grid holds no
    spring; extra lanes copy sample 0), or None for None (no multipliers)."""
    return None if t is None else _spring_lanes(lattice, t, B, dtype, 1.0)


def thresholds_with_geometry(lattice, t, S: int):
    """The threshold multipliers of a run: ``t`` (checked, (S, n_springs), or None) times the
    geometry's own per-spring thresholds (a network's ``threshold``), or None if neither."""
    own = getattr(lattice, "threshold", None)
    t = None if t is None else check_thresholds(t, lattice, S)
    if own is None:
        return t
    return np.broadcast_to(own, (S, lattice.n_springs)) * (1.0 if t is None else t)


def default_max_steps(opts, lattice):
    """Enough steps to reach max_strain with full steps, plus room for the refined ones."""
    dt, vs, me = (_options._concrete(x) for x in (opts.dt, opts.vs, opts.max_strain))
    if None in (dt, vs, me):
        return 2**31 - 1
    n = me * lattice.W0 / (2 * vs * dt)
    return int(min(2**31 - 1, 1.01 * n + 4 * opts.max_breaks + 100))
