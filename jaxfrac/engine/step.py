"""The trial time step and the full evaluation, for a batch of samples, on either backend.

Arrays are batch-last ("lanes"): fields (P, C, n, B), per-sample values (B,). Two backends
compute the same thing:

* ``"xla"``: the pure-JAX reference (:mod:`jaxfrac.physics.forces` + :mod:`jaxfrac.methods.integrators`),
  vmapped over the lane axis;
* ``"ffi"``: the C++ kernel (B a multiple of its 8 or 4 lanes, ``_ffi.lanes()``), whose
  derivatives (``jax.jvp``, and through transposition ``jax.grad``) are those of the reference,
  via ``jax.custom_jvp``: primal values from the kernel, tangents from differentiating the
  reference at the same discrete outcome.

A trial step from (u0, v0 = velocity at u0) with step h also reports the first threshold
crossing of each sample: how many alive springs have s > thr at u1, the fraction
(thr - s0)/(s1 - s0) of the step at which the first of them crosses (linear interpolation of s,
the paper's rule), and that spring's grid index (ties go to the lowest index). With threshold
multipliers ``thr_scale`` (3, C, n, B), each spring's thr is the lane's threshold times its
multiplier (:func:`jaxfrac.engine.state.spring_thresholds`); without (None) it is the lane's.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..physics import criteria as _criteria
from . import kernel as _ffi
from ..physics import forces as _kernels
from ..methods.integrators import Solver
from ..physics.lattice import Lattice


@dataclasses.dataclass(frozen=True)
class StepSpec:
    """Static description of the step: geometry (a :class:`Lattice` or a network's
    :class:`jaxfrac.physics.geometry.NetworkGeometry`, named ``lattice``), solver, wall model,
    criterion, backend."""

    lattice: Lattice
    solver: Solver
    walls: str = "free"
    criterion: str = "force"
    backend: str = "xla"
    energy_reading: str = "half"  # the energy criterion's reading (jaxfrac.physics.criteria)


class StepOut(NamedTuple):
    u: jax.Array  # (2, C, n, B) positions (displacements) at t0 + h
    v: jax.Array  # (2, C, n, B) velocity there
    sigma: jax.Array  # (2, B) wall stresses there
    energy: jax.Array  # (B,) elastic energy there
    n_cross: jax.Array  # (B,) int32 springs above threshold there
    frac: jax.Array  # (B,) crossing time of the first one, as a fraction of h (1 if none)
    arg: jax.Array  # (B,) int32 its grid index (-1 if none)
    nonfinite: jax.Array  # (B,) int32 1 if u went non-finite
    err: jax.Array  # (B,) local error estimate in the solver's norm (adaptive methods; else 0)


class EvalOut(NamedTuple):
    v: jax.Array  # (2, C, n, B)
    s: jax.Array  # (3, C, n, B) criterion quantity of every spring
    sigma: jax.Array  # (2, B)
    energy: jax.Array  # (B,)


# ------------------------------------------------------------------ reference
def _eval_one(spec: StepSpec, u, k, vs):
    return _kernels.evaluate(spec.lattice, u, k, vs, walls=spec.walls, criterion=spec.criterion,
                             energy_reading=spec.energy_reading)


def _crossing(spec: StepSpec, s0, s1, thr):
    """First crossing of thr between s0 and s1 (flattened grid order = canonical order); thr
    is the lane's scalar or every spring's (3, C, n)."""
    s0, s1 = s0.ravel(), s1.ravel()
    if jnp.ndim(thr):
        thr = thr.ravel()
    cross = s1 > thr
    frac_all = jnp.where(cross, jnp.clip((thr - s0) / jnp.where(cross, s1 - s0, 1.0), 0.0, 1.0), 2.0)
    arg = jnp.argmin(frac_all)  # first index among equal minima
    n = jnp.sum(cross).astype(jnp.int32)
    return n, jnp.where(n > 0, frac_all[arg], 1.0), jnp.where(n > 0, arg, -1).astype(jnp.int32)


def weighted_rms(spec: StepSpec, est, u0, u1):
    """A local error estimate in the adaptive method's norm: RMS over the 2 N particle
    components, weights atol + rtol max(|u0|, |u1|)."""
    rtol, atol = spec.solver.tolerances
    w = atol + rtol * jnp.maximum(jnp.abs(u0), jnp.abs(u1))
    return jnp.sqrt(jnp.sum((est / w) ** 2) / (2 * spec.lattice.n_particles))


def _ref_step_one(spec: StepSpec, u0, v0, k, h, vs, thr, scale, stages, kind):
    """One lane's step: the solver's trial step (:meth:`jaxfrac.Solver.trial`) of variant
    ``kind`` (an index into its ``trial_kinds``), or, ``kind`` None, of the lane's own variant
    (:meth:`jaxfrac.Solver.lane_kind` of its ``stages``: every variant runs under the lanes'
    vmap, each lane keeps its own); then the evaluation at u1, the error estimate's norm and
    the first crossing. ``stages``: the lane's (an adaptive method's :meth:`stage_plan`) or
    None; ``scale``: the lane's threshold multipliers (3, C, n), or None."""
    f = lambda u: _eval_one(spec, u, k, vs).velocity  # noqa: E731
    sol = spec.solver

    def variant(i):
        def run(_):
            u1, estimate = sol.trial(f, u0, v0, h, stages, i)
            ev = _eval_one(spec, u1, k, vs)
            err = jnp.zeros_like(h) if estimate is None else weighted_rms(spec, estimate(ev.velocity), u0, u1)
            return u1, ev, err
        return run

    if kind is None:
        u1, ev, err = jax.lax.switch(sol.lane_kind(stages), [variant(i) for i in range(len(sol.trial_kinds))], None)
    else:
        u1, ev, err = variant(kind)(None)
    s0 = _eval_one(spec, u0, k, vs).s
    n, frac, arg = _crossing(spec, s0, ev.s, thr if scale is None else thr * scale)
    nonfinite = (~jnp.all(jnp.isfinite(u1))).astype(jnp.int32)
    return StepOut(u1, ev.velocity, ev.sigma, ev.energy, n, frac, arg, nonfinite, err)


def _lanes(fn):
    """vmap a per-sample function over the trailing lane axis of every argument and result."""
    return jax.vmap(fn, in_axes=-1, out_axes=-1)


def _ref_step(spec: StepSpec, u0, v0, k, h, vs, thr, active, stages=None, scale=None):
    def batch(kind):
        return lambda: _lanes(functools.partial(_ref_step_one, spec, kind=kind))(u0, v0, k, h, vs, thr, scale, stages)

    kinds = len(spec.solver.trial_kinds)
    if kinds == 1:
        return batch(0)()
    # several variants (a hybrid's RK4(3) and RKC2 steps): the active lanes' steps all of one
    # variant (then only it runs), else every lane runs every variant and keeps its own;
    # inactive lanes' outputs are unspecified
    lane = spec.solver.lane_kind(stages)

    def from_kind(i):  # variant i for all, else from_kind(i + 1); past the last: mixed
        if i == kinds:
            return batch(None)
        return lambda: jax.lax.cond(jnp.all((lane == i) | ~active), batch(i), from_kind(i + 1))

    return from_kind(0)()


def _ref_eval(spec: StepSpec, u, k, vs, active):
    del active
    ev = _lanes(functools.partial(_eval_one, spec))(u, k, vs)
    return EvalOut(ev.velocity, ev.s, ev.sigma, ev.energy)


# ------------------------------------------------------------------------ ffi
def _criterion_attrs(spec: StepSpec) -> dict:
    """The criterion as the kernel receives it: its code and the energy rule's coefficient."""
    return dict(criterion=np.int64(_criteria.CRITERION_CODE[spec.criterion]),
                energy_coef=np.float64(_criteria.energy_coefficient(spec.energy_reading)))


def _ffi_step_primal(spec: StepSpec, u0, v0, k, h, vs, thr, active, scale):
    """The kernel's trial step; ``scale``: the threshold multipliers (3, C, n, B), or an empty
    array (every multiplier 1: the kernel then loads no field)."""
    _ffi.load()
    B = u0.shape[-1]
    dt = u0.dtype
    f = jax.ShapeDtypeStruct
    out = (f(u0.shape, dt), f(u0.shape, dt), f((2, B), dt), f((B,), dt), f((B,), jnp.int32),
           f((B,), dt), f((B,), jnp.int32), f((B,), jnp.int32))
    if spec.solver.adaptive:
        raise NotImplementedError("the ffi trial step runs fixed-step methods only (the C engine runs RKC)")
    call = jax.ffi.ffi_call("jaxfrac_step_" + _ffi.suffix(dt), out, vmap_method="sequential")
    res = call(u0, v0, k, h, vs, thr, active.astype(jnp.int32), scale,
               solver=np.int64(spec.solver.kernel_code), walls=np.int64(_kernels.WALL_CODE[spec.walls]),
               **_criterion_attrs(spec))
    return StepOut(*res, jnp.zeros((B,), dt))


def _ffi_eval_primal(spec: StepSpec, u, k, vs, active):
    _ffi.load()
    B = u.shape[-1]
    dt = u.dtype
    f = jax.ShapeDtypeStruct
    out = (f(u.shape, dt), f(k.shape, dt), f((2, B), dt), f((B,), dt))
    call = jax.ffi.ffi_call("jaxfrac_eval_" + _ffi.suffix(dt), out, vmap_method="sequential")
    res = call(u, k, vs, active.astype(jnp.int32), walls=np.int64(_kernels.WALL_CODE[spec.walls]),
               **_criterion_attrs(spec))
    return EvalOut(*res)


def _zeros_float0(x):
    return np.zeros(np.shape(x), dtype=jax.dtypes.float0)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _ffi_step(spec, u0, v0, k, h, vs, thr, active, scale):
    return _ffi_step_primal(spec, u0, v0, k, h, vs, thr, active, scale)


@_ffi_step.defjvp
def _ffi_step_jvp(spec, primals, tangents):
    u0, v0, k, h, vs, thr, active, scale = primals
    out = _ffi_step_primal(spec, *primals)
    arg = out.arg
    # each lane's target's multiplier (1 without multipliers): a constant of the derivative
    t_arg = (jnp.ones_like(thr) if scale.size == 0 else
             jax.vmap(lambda sc, a: sc.ravel()[jnp.maximum(a, 0)], -1, -1)(scale, arg))

    def smooth(u0, v0, k, h, vs, thr):
        # The reference step with the kernel's discrete outcome (which spring crosses) fixed.
        def one(u0, v0, k, h, vs, thr, arg, t_a):
            f = lambda u: _eval_one(spec, u, k, vs).velocity  # noqa: E731
            u1 = spec.solver.step(f, u0, v0, h)
            ev = _eval_one(spec, u1, k, vs)
            a = jnp.maximum(arg, 0)
            s0 = _criteria.quantity(spec.criterion, k.ravel()[a],
                                    _kernels.spring_lengths(u0, spec.lattice).ravel()[a], spec.energy_reading)
            s1 = ev.s.ravel()[a]
            frac = jnp.where(arg >= 0, jnp.clip((thr * t_a - s0) / (s1 - s0), 0.0, 1.0), 1.0)
            return u1, ev.velocity, ev.sigma, ev.energy, frac

        return jax.vmap(one, in_axes=-1, out_axes=-1)(u0, v0, k, h, vs, thr, arg, t_arg)

    _, (du, dv, dsig, den, dfrac) = jax.jvp(smooth, primals[:6], tangents[:6])
    z = _zeros_float0
    return out, StepOut(du, dv, dsig, den, z(out.n_cross), dfrac, z(out.arg), z(out.nonfinite),
                        jnp.zeros_like(out.err))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _ffi_eval(spec, u, k, vs, active):
    return _ffi_eval_primal(spec, u, k, vs, active)


@_ffi_eval.defjvp
def _ffi_eval_jvp(spec, primals, tangents):
    out = _ffi_eval_primal(spec, *primals)
    _, t = jax.jvp(lambda u, k, vs: _ref_eval(spec, u, k, vs, None), primals[:3], tangents[:3])
    return out, t


# --------------------------------------------------------------------- public
def trial_step(spec: StepSpec, u0, v0, k, h, vs, thr, active, stages=None, thr_scale=None) -> StepOut:
    """One solver step of every lane from (u0, v0) with step h (lanes where ``active`` is
    False may be skipped: their outputs are then unspecified). ``stages`` (B,) int32: the
    stages of an adaptive method's step. ``thr_scale``: the springs' threshold multipliers
    (3, C, n, B), or None (every spring's threshold is its lane's ``thr``)."""
    if spec.backend == "ffi":
        scale = jnp.zeros((0,), u0.dtype) if thr_scale is None else jnp.asarray(thr_scale, u0.dtype)
        return _ffi_step(spec, u0, v0, k, h, vs, thr, active, scale)
    return _ref_step(spec, u0, v0, k, h, vs, thr, active, stages, thr_scale)


def evaluate(spec: StepSpec, u, k, vs, active) -> EvalOut:
    """Velocity, criterion quantities, wall stress and energy of every lane at u."""
    if spec.backend == "ffi":
        return _ffi_eval(spec, u, k, vs, active)
    return _ref_eval(spec, u, k, vs, active)
