"""Entry points: one sample, or a fixed batch of samples, as one jitted computation.

Both are pure functions of their inputs (spring constants, wall speed, threshold, dt), so
``jax.jvp`` / ``jax.jacfwd`` pass through them; for the scheduled, load-balanced ensemble with
progress and checkpoints see :mod:`jaxfrac._ensemble`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import _options
from ._errors import BufferOverflowError, StabilityError
from ._lattice import Lattice
from ._results import Result, lanes_to_result
from ._simulate import (BREAKS_FULL, CURVE_FULL, TOO_MANY_CUTS, UNSTABLE, LaneParams,
                        Recording, RunSpec, init_lanes, run_lanes)


@functools.partial(jax.jit, static_argnums=(0, 6))
def _run_batch(spec: RunSpec, rec: Recording, par: LaneParams, k_grid, active, max_steps, n_samples):
    st = init_lanes(spec, rec, par, k_grid, active)
    st, _ = run_lanes(spec, rec, par, st, max_steps)
    return lanes_to_result(spec, st, par, k_grid, np.arange(n_samples))


def check_result(res: Result, opts: _options.Options, solver, k_max) -> None:
    """Raise on runs that did not finish cleanly (only for concrete results)."""
    try:
        status = np.atleast_1d(np.asarray(res.status))
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    bad = lambda code: np.flatnonzero(status == code)  # noqa: E731
    if len(bad(UNSTABLE)):
        msg = (f"run went unstable (non-finite positions) in sample(s) {bad(UNSTABLE).tolist()}")
        km = _options._concrete(k_max)
        dt = _options._concrete(opts.dt)
        if km is not None and dt is not None:
            msg += "; " + _options.stability_message(dt, km, solver).replace("is past", "vs")
        raise StabilityError(msg)
    for code, what, fix in (
        (BREAKS_FULL, "break-event buffer", "max_breaks"),
        (CURVE_FULL, "stress-strain curve buffer", "max_curve (or a larger record_every)"),
        (TOO_MANY_CUTS, "buffer of springs cut at one instant", "max_cuts_at_once"),
    ):
        if len(bad(code)):
            raise BufferOverflowError(f"the {what} filled up in sample(s) {bad(code).tolist()}; "
                                      f"increase {fix} (the run stopped there; no data was dropped silently)")


def _prepare(k, lattice, batched, kw):
    lattice = lattice or Lattice()
    opts = _options.make_options(**kw)
    solver, backend = _options.validate(opts)
    dtype = _options.resolve_dtype(opts.dtype)
    k_max = _options.check_k(k, lattice, batched=batched)
    if k_max is None:  # traced spring constants: bound from the primal values is unavailable
        k_max = None
    else:
        _options.check_stability(opts, solver, k_max)
    spec, rec = _options.build(opts, lattice, solver, backend)
    return lattice, opts, solver, backend, dtype, k_max, spec, rec


def _grid_lanes(lattice: Lattice, k, B: int, dtype):
    """(S, n_springs) canonical constants -> (3, C, n, B) grid lanes (extra lanes copy sample 0)."""
    k = jnp.asarray(k, dtype)
    S = k.shape[0]
    if B > S:
        k = jnp.concatenate([k, jnp.broadcast_to(k[:1], (B - S, k.shape[1]))])
    flat = jnp.zeros((B, 3 * lattice.cols * lattice.rows), dtype).at[:, lattice.spring_grid_index].set(k)
    return jnp.moveaxis(flat.reshape(B, 3, lattice.cols, lattice.rows), 0, -1)


def _default_max_steps(opts, lattice):
    """Enough steps to reach max_strain with full steps, plus room for the refined ones."""
    dt, vs, me = (_options._concrete(x) for x in (opts.dt, opts.vs, opts.max_strain))
    if None in (dt, vs, me):
        return 2**31 - 1
    n = me * lattice.W0 / (2 * vs * dt)
    return int(min(2**31 - 1, 1.01 * n + 4 * opts.max_breaks + 100))


def simulate_batch(k_springs, lattice: Lattice | None = None, *, max_steps: int | None = None,
                   check: bool = True, **options) -> Result:
    """Run a batch of samples to completion in one jitted computation.

    Args:
        k_springs: (samples, n_springs) spring constants, in the order of the spring table.
        lattice: the lattice (default 51 x 50 with the crack).
        max_steps: cap on loop iterations (default: enough to reach ``max_strain``).
        check: raise on unstable runs and full buffers.
        **options: see :class:`jaxfrac.Options` (vs, dt, threshold, criterion, walls, solver, ...).

    Returns a :class:`Result` with a leading sample axis. Every lane of the batch runs until
    all are done; for large ensembles :func:`run_ensemble` schedules samples so that finished
    lanes are refilled and the batch does not wait for its slowest sample.
    """
    lattice, opts, solver, backend, dtype, k_max, spec, rec = _prepare(k_springs, lattice, True, options)
    S = np.shape(k_springs)[0]
    B = _options.lanes_for(S, backend)
    par = _options.lane_params(opts, B, dtype)
    active = np.arange(B) < S
    ms = _default_max_steps(opts, lattice) if max_steps is None else int(max_steps)
    res = _run_batch(spec, rec, par, _grid_lanes(lattice, k_springs, B, dtype), active, ms, S)
    if check:
        check_result(res, opts, solver, k_max)
    return res


def simulate(k_springs, lattice: Lattice | None = None, *, max_steps: int | None = None,
             check: bool = True, **options) -> Result:
    """Run one sample (spring constants (n_springs,)) to complete fracture; see simulate_batch.

    Differentiable: ``jax.jvp`` and ``jax.jacfwd`` of any field of the Result with respect to
    the spring constants and to ``vs`` (and ``threshold``, ``dt``) pass through the loop,
    including across breaks.
    """
    k = jnp.asarray(k_springs)
    _options.check_k(k, lattice or Lattice(), batched=False)
    res = simulate_batch(k[None], lattice, max_steps=max_steps, check=check, **options)
    return res.sample(0)
