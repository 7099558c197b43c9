"""Entry points: one sample, or a fixed batch of samples, as one jitted computation.

Both are pure functions of their inputs (spring constants, wall speed, threshold, dt), so
``jax.jvp`` / ``jax.jacfwd`` pass through them; for the scheduled, load-balanced ensemble with
progress and checkpoints see :mod:`jaxfrac.run.ensemble`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import hosted as _hosted
from . import options as _options
from .._errors import InputError
from ..physics.disorder import check_k, check_thresholds
from ..physics import observables
from ..physics.geometry import as_geometry
from ..physics.lattice import Lattice
from ..engine.results import Result, lanes_to_result
from ..engine.loop import init_lanes, run_lanes
from ..engine.state import LaneParams, Recording, RunSpec, jit_geometry
from ..engine.step import evaluate, trial_step
from .ensemble import host_ensemble
from .prepare import (check_result, default_max_steps, grid_lanes, is_traced, prepare, threshold_lanes,
                      thresholds_with_geometry)


@jit_geometry(static_argnums=(0,))
def _run_lanes(spec: RunSpec, rec: Recording, par: LaneParams, k_grid, active, max_steps):
    st = init_lanes(spec, rec, par, k_grid, active)
    st, _ = run_lanes(spec, rec, par, st, max_steps)
    return st


@functools.partial(jax.jit, static_argnums=(0, 4))
def _gather(spec: RunSpec, st, par: LaneParams, k_grid, n_samples):
    return lanes_to_result(spec, st, par, k_grid, np.arange(n_samples))


def _run_batch(spec: RunSpec, rec: Recording, par: LaneParams, k_grid, active, max_steps, n_samples):
    """The batch run to its end (one program per spec; a network's arrays traced, so every
    network of one padded size shares it), then its first ``n_samples`` lanes as a Result."""
    return _gather(spec, _run_lanes(spec, rec, par, k_grid, active, max_steps), par, k_grid, n_samples)


def simulate_batch(k_springs, lattice: Lattice | None = None, *, max_steps: int | None = None,
                   check: bool = True, thresholds=None, **options) -> Result:
    """Run a batch of samples to completion in one jitted computation.

    Args:
        k_springs: (samples, n_springs) spring constants, in the order of the spring table.
        lattice: the lattice (default 51 x 50 with the crack), or a spring network
            (:class:`jaxfrac.physics.network.Network`, run on the pure-JAX engine; spring constants
            and every result that names a spring in its spring order; docs/network.md).
        max_steps: cap on loop iterations (default: enough to reach ``max_strain``).
        check: raise on unstable runs and full buffers.
        thresholds: per-spring threshold multipliers t, (samples, n_springs) (or (n_springs,),
            the same for every sample), positive: spring i breaks when its criterion quantity
            exceeds threshold x t_i (see ``jaxfrac.draw_thresholds``). None: every t is 1.
            Constants of the run (derivatives are with respect to the scalar threshold). The
            engine methods only (not the host methods, nor reverse mode).
        **options: see :class:`jaxfrac.Options` (vs, dt, threshold, criterion, walls, solver, ...).

    Returns a :class:`Result` with a leading sample axis. Every lane of the batch runs until
    all are done; for large ensembles :func:`run_ensemble` schedules samples so that finished
    lanes are refilled and the batch does not wait for its slowest sample.
    """
    if _hosted.is_host(options.get("solver")):
        refuse_thresholds(thresholds, f"solver {options.get('solver')!r} (a host method)")
        return _host_batch(k_springs, lattice, check, options)
    lattice, opts, solver, backend, dtype, k_max, spec, rec = prepare(k_springs, lattice, True, options)
    S = np.shape(k_springs)[0]
    B = _options.lanes_for(S, backend)
    t = thresholds_with_geometry(lattice, thresholds, S)
    par = _options.lane_params(opts, B, dtype, threshold_lanes(lattice, t, B, dtype))
    active = np.arange(B) < S
    ms = default_max_steps(opts, lattice) if max_steps is None else int(max_steps)
    res = _run_batch(spec, rec, par, grid_lanes(lattice, k_springs, B, dtype), active, ms, S)
    if check:
        check_result(res, opts, solver, k_max)
    return res


def _host_batch(k_springs, lattice, check, options) -> Result:
    """simulate_batch on a host method (jaxfrac.engine.hosted): run_ensemble's host loop."""
    lattice = as_geometry(lattice)
    opts = _options.make_options(**options)
    method, _ = _options.validate(opts, lattice)
    _hosted.check_call(method, traced=is_traced(k_springs, options.get("vs"), options.get("dt"), options.get("threshold")))
    return host_ensemble(k_springs, lattice, opts, method, check=check)


def refuse_thresholds(thresholds, what: str) -> None:
    """InputError if per-spring thresholds are given to ``what``, which does not take them."""
    if thresholds is not None:
        raise InputError(f"thresholds (per-spring threshold multipliers, --threshold-disorder) are not supported "
                         f"by {what}: they run on the engine methods (rk4, heun, euler, rkc) of simulate, "
                         "simulate_batch and run_ensemble, forward mode")


def simulate(k_springs, lattice: Lattice | None = None, *, max_steps: int | None = None,
             check: bool = True, thresholds=None, **options) -> Result:
    """Run one sample (spring constants (n_springs,)) to complete fracture; see simulate_batch
    (``thresholds``: the sample's threshold multipliers, (n_springs,)).

    Differentiable: ``jax.jvp`` and ``jax.jacfwd`` of any field of the Result with respect to
    the spring constants and to ``vs`` (and ``threshold``, ``dt``) pass through the loop,
    including across breaks.
    """
    k = jnp.asarray(k_springs)
    check_k(k, as_geometry(lattice), batched=False)
    if thresholds is not None and np.ndim(thresholds) != 1:
        raise InputError(f"simulate's thresholds are one sample's, shape (n_springs,); got {np.shape(thresholds)}")
    res = simulate_batch(k[None], lattice, max_steps=max_steps, check=check,
                         thresholds=None if thresholds is None else np.asarray(thresholds)[None], **options)
    return res.sample(0)


class ElasticResponse(NamedTuple):
    """Wall stresses at a given strain of a run without breaking (see :func:`elastic_response`)."""

    sigma: jax.Array  # mean wall stress
    sigma_left: jax.Array
    sigma_right: jax.Array
    xy: jax.Array  # (n_particles, 2) positions
    exceeded: jax.Array  # bool: some spring went past the threshold (the result is then not
    # the run's: springs would have broken)


def elastic_response(k_springs, lattice: Lattice | None = None, *, strain, n_steps: int,
                     **options) -> ElasticResponse:
    """Stress at strain ``strain`` of a run in which nothing breaks, in exactly ``n_steps``
    steps (dt = t(strain) / n_steps, so dt follows ``vs``).

    A fixed-length ``lax.scan`` of the same trial step :func:`simulate` uses, with no
    breaking; reverse mode (``jax.grad``) works through it, as do jvp and vmap. ``exceeded``
    reports whether any spring passed the threshold on the way (then the run would have
    broken springs and this is not its answer).
    """
    lattice = as_geometry(lattice)
    opts = _options.make_options(**options)
    solver, backend = _options.validate(opts, lattice)
    if backend == "host":
        raise _options.InputError(f"elastic_response steps a fixed-step method; {solver.name!r} runs its own host loop")
    dtype = _options.resolve_dtype(opts.dtype)
    k_max = check_k(k_springs, lattice, batched=False)
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise _options.InputError(f"n_steps must be a positive integer, got {n_steps!r}")
    _options._positive("strain", strain)
    vs = jnp.asarray(opts.vs, dtype)
    t_end = observables.time_at_strain(jnp.asarray(strain, dtype), vs, lattice.W0)
    h = t_end / n_steps
    if k_max is not None and _options._concrete(h) is not None:
        _options.check_stability(_options.make_options(**{**options, "dt": float(h)}), solver, k_max,
                                 lattice.stability_factor)
    spec, _ = _options.build(opts, lattice, solver, backend)
    B = _options.lanes_for(1, backend)
    k_grid = grid_lanes(lattice, jnp.asarray(k_springs, dtype)[None], B, dtype)
    thr = jnp.full((B,), opts.threshold_value, dtype)
    return _elastic_scan(spec, k_grid, jnp.broadcast_to(vs, (B,)), thr, jnp.broadcast_to(h, (B,)), int(n_steps))


@functools.partial(jax.jit, static_argnums=(0, 5))
def _elastic_scan(spec: RunSpec, k_grid, vsb, thr, hb, n_steps: int) -> ElasticResponse:
    lattice = spec.lattice
    B, dtype = k_grid.shape[-1], k_grid.dtype
    k_grid = k_grid * jnp.asarray(spec._tables["initial_alive_grid"], dtype)[..., None]
    active = jnp.arange(B) < 1
    u0 = jnp.zeros((2,) + tuple(lattice.particle_shape) + (B,), dtype)
    v0 = evaluate(spec.step, u0, k_grid, vsb, active).v

    def body(carry, _):
        u, v, over = carry
        o = trial_step(spec.step, u, v, k_grid, hb, vsb, thr, active)
        return (o.u, o.v, over | (o.n_cross[0] > 0)), None

    (u, v, over), _ = jax.lax.scan(body, (u0, v0, jnp.asarray(False)), None, length=n_steps)
    s = evaluate(spec.step, u, k_grid, vsb, active).sigma[:, 0]
    xy = lattice.grid_to_particles(jnp.asarray(lattice.grid_xy, dtype) + u[..., 0])
    return ElasticResponse(0.5 * (s[0] + s[1]), s[0], s[1], xy, over)
