"""Ensemble sensitivities: forward-mode tangents of whole runs carried beside the lane state.

A :class:`Tangent` is one direction in the parameters of a run: a change of every sample's
spring constants (``k``, shape (samples, n_springs); ``k1`` and ``k2`` of a two-constant
disorder are the hard and soft springs' indicators), of the wall speed ``vs``, of the threshold
or of the time step ``dt`` (fixed-step methods only: an adaptive method's step sizes are held
fixed). :func:`jaxfrac.run_ensemble` with ``tangents={name: Tangent}`` advances, chunk by chunk,
the lane state with ``jax.jvp`` of the loop, vmapped over the directions; on the C backend
the engine carries them (jaxfrac/engine/c_engine.py, up to three per engine call), so the three
sensitivities cost about twice the run. Refilled lanes start from the tangent of the initial
state; finished lanes give the tangents of :data:`FIELDS`.

The derivative is the pathwise one: which springs are cut, and in which order, is held fixed.
Its ensemble mean is not the derivative of the ensemble mean where a change of the parameter
changes cut orders (see the report's section on sensitivities).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.results import lanes_to_result
from ..engine.loop import init_lanes, run_lanes
from ..engine.state import LaneParams, LaneState, jit_geometry

#: The per-sample observables whose sensitivities an ensemble returns (Result's names).
FIELDS = ("sigma_max", "eps_max", "E_s", "E_r", "eps_end", "t_end")

#: The parameters the command line differentiates by name.
PARAMETERS = ("k1", "k2", "vs", "threshold", "dt")


@dataclasses.dataclass(frozen=True)
class Tangent:
    """A direction of differentiation: d(spring constants) per sample (samples, n_springs) or
    None, and d vs, d threshold, d dt (scalars or per-sample arrays)."""

    k: object = None
    vs: object = 0.0
    threshold: object = 0.0
    dt: object = 0.0


def for_parameter(name: str, soft, k_springs) -> Tangent:
    """The direction of one named parameter: ``k1`` (the hard springs' constant: d k = 1 on
    every spring that is not soft), ``k2`` (the soft ones'), ``vs``, ``threshold``, ``dt``.
    ``soft``: (samples, n_springs) bool, the soft-spring masks of the samples."""
    if name not in PARAMETERS:
        raise ValueError(f"unknown sensitivity parameter {name!r}; expected one of {PARAMETERS}")
    if name in ("k1", "k2"):
        soft = np.asarray(soft, bool)
        alive = np.asarray(k_springs) > 0
        return Tangent(k=((~soft if name == "k1" else soft) & alive).astype(float))
    return Tangent(**{name: 1.0})


def _float_fields(st: LaneState) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(st) if jnp.issubdtype(getattr(st, f.name).dtype, jnp.floating))


def _full(st: LaneState, floats: dict) -> LaneState:
    """A tangent LaneState from its float fields (integer and boolean fields: float0 zeros)."""
    return LaneState(**{f.name: floats[f.name] if f.name in floats
                        else np.zeros(np.shape(getattr(st, f.name)), jax.dtypes.float0)
                        for f in dataclasses.fields(st)})


@jit_geometry(static_argnums=(0,))
def init(spec, rec, par: LaneParams, k_grid, active, dpar: LaneParams, dk_grid):
    """(state, tangents): the fresh lanes and, per direction (leading axis of dpar and
    dk_grid), the tangent of their state (a dict of its float fields)."""
    st = init_lanes(spec, rec, par, k_grid, active)
    names = _float_fields(st)

    def one(dp, dk):
        _, d = jax.jvp(lambda p, k: init_lanes(spec, rec, p, k, active), (par, k_grid), (dp, dk))
        return {name: getattr(d, name) for name in names}

    return st, jax.vmap(one)(dpar, dk_grid)


@jit_geometry(static_argnums=(0,))
def advance(spec, rec, par: LaneParams, st: LaneState, dpar: LaneParams, dst: dict, max_steps, stop_on_finish):
    """run_lanes with the tangents of every direction: (state, iterations, tangents)."""
    def one(dp, ds):
        (s, it), (d, _) = jax.jvp(lambda p, s0: run_lanes(spec, rec, p, s0, max_steps, stop_on_finish),
                                  (par, st), (dp, _full(st, ds)))
        return (s, it), {name: getattr(d, name) for name in ds}

    (s, it), d = jax.vmap(one, out_axes=((None, None), 0))(dpar, dst)
    return s, it, d


@functools.partial(jax.jit, static_argnums=(0, 6))
def gather(spec, st: LaneState, par: LaneParams, k_grid, dst: dict, dpar: LaneParams, lanes: tuple):
    """The tangents of :data:`FIELDS` of the lanes ``lanes``: a dict name -> (directions, lanes)."""
    def one(ds, dp):
        _, d = jax.jvp(lambda s, p: lanes_to_result(spec, s, p, k_grid, np.asarray(lanes)), (st, par),
                       (_full(st, ds), dp))
        return {name: getattr(d, name) for name in FIELDS}

    return jax.vmap(one)(dst, dpar)


def merge(mask, new: dict, old: dict) -> dict:
    """Per lane (the last axis): new where mask else old."""
    return {name: jnp.where(mask, new[name], old[name]) for name in old}
