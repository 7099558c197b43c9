"""The C engine behind ``jax.ffi``: whole runs of :func:`jaxfrac.engine.loop.step_lanes` in the
kernel, the fold layout it uses, and its forward-mode derivative.

:func:`run_lanes_c` is :func:`jaxfrac.engine.loop.run_lanes` with the loop inside the C kernel
(``csrc/kernel.cc::run_group``). Its ``jax.jvp`` runs the same engine with the tangents carried
beside the state (``run_group<T, true>``), so sensitivities cost a small multiple of the run
instead of the pure-JAX loop's ~40x. The derivative is the pathwise one, the same the JAX loop
gives: the discrete outcome (which springs are cut, in which order) and an adaptive method's
step sizes are held fixed; the crossing times are differentiated through the crossing rule
(the paper's linear redo, or the located one's regula-falsi iterates); derivatives with respect
to the spring constants, vs, the threshold and (fixed step) dt. Tangents that are not carried:
``energy_excess``, ``h`` and ``rho`` get zero (diagnostics and step-size decisions), the
snapshots (``snap_u``, ``snap_at``) NaN.

Under ``jax.vmap`` of the tangents alone (``jax.jacfwd``), up to :data:`MAX_TANGENTS` (3)
directions run in one engine call; batched primals run one after another.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..physics.forces import WALL_CODE
from . import contract as _contract
from . import kernel as _ffi
from .state import H_COLLAPSE, LaneState, _by_name
from .step import _criterion_attrs

#: Tangent directions one engine call carries (the kernel's NTMAX; it is built for 1 and 3:
#: two directions run as three, the third zero).
MAX_TANGENTS = _contract.MAX_TANGENTS
_ENGINE_COUNTS = (1, 3)

#: Float rows whose tangents the engine does not carry (see the module's docstring).
_HELD_FIXED = ("energy_excess", "h", "rho")


def fold_rows(x, n: int):
    """(..., C, n, S) lane layout -> (S, ..., C, R, L) fold layout, L = ``_ffi.lanes()`` (8 or
    4), R = ceil(n / L): each sample one contiguous block in which lane l holds rows
    l R .. l R + R - 1 (rows past n are zero: no particle, no spring)."""
    L = _ffi.lanes()
    R = -(-n // L)
    x = jnp.pad(x, [(0, 0)] * (x.ndim - 2) + [(0, L * R - n), (0, 0)])
    x = x.reshape(x.shape[:-2] + (L, R, x.shape[-1]))  # (..., C, L, R, S)
    return jnp.moveaxis(jnp.moveaxis(x, -3, -1), -2, 0)  # (S, ..., C, R, L)


def unfold_rows(x, n: int):
    """Inverse of :func:`fold_rows`."""
    R, L = x.shape[-2:]
    x = jnp.moveaxis(jnp.moveaxis(x, 0, -1), -2, -3)  # (..., C, L, R, S)
    x = x.reshape(x.shape[:-3] + (L * R, x.shape[-1]))
    return x[..., :n, :]


def _method_rows(spec, dtype):
    """The method's settings in the contract's METHOD_ROWS order (the method's own rows, and the
    run's collapse limit and crossing tolerance)."""
    rows = dict(spec.step.solver.kernel_rows(), h_collapse=H_COLLAPSE, crossing_tol=spec.crossing_tol)
    return _by_name(_contract.METHOD_ROWS, **rows).astype(dtype)


def _float_rows(st: LaneState, dtype, held=None):
    """The lane scalars in FLOAT_ROWS order; ``held``: the value of the rows in _HELD_FIXED."""
    rows = dict(t_part=st.t_part, sigma_left=st.sigma[0], sigma_right=st.sigma[1], energy=st.energy,
                sigma_max=st.sigma_max, eps_max=st.eps_max, E_s=st.E_s, E_r=st.E_r,
                energy_excess=st.energy_excess, h=st.h, rho=st.rho)
    if held is not None:
        rows.update({name: held(rows[name]) for name in _HELD_FIXED})
    return _by_name(_contract.FLOAT_ROWS, **rows).astype(dtype)


def _pack(spec, rec, par, st: LaneState, max_steps, stop_on_finish):
    """(state arrays, constant arrays, attributes) of one engine call."""
    lat, tab = spec.lattice, spec._tables
    n = lat.rows
    dtype = st.u.dtype
    c = _contract
    ints = _by_name(c.INT_ROWS, n_full=st.n_full, n_redo=st.n_redo, n_cut=st.n_cut, next_mark=st.next_mark,
                    status=st.status, n_curve=st.n_curve, n_evals=st.n_evals,
                    n_reject=st.n_reject).astype(jnp.int32)
    fold = lambda x: fold_rows(x, n)  # noqa: E731
    state = (fold(st.u), fold(st.v), fold(st.k), _float_rows(st, dtype), ints, st.parent, st.rank, st.curve,
             st.breaks, st.break_spring, fold(st.snap_u), fold(st.snap_alive), st.snap_at, st.snap_taken)
    consts = dict(
        params=_by_name(c.PARAM_ROWS, **{name: getattr(par, name) for name in c.PARAM_ROWS}).astype(dtype),
        record=_by_name(c.RECORD_ROWS, record_every=rec.record_every, energy_tol=rec.energy_tol,
                        H0=jnp.asarray(lat.H0, dtype), W0=jnp.asarray(lat.W0, dtype)).astype(dtype),
        snap_target=rec.snap_target.astype(dtype), snap_is_stress=rec.snap_is_stress,
        grid_to_canon=jnp.asarray(tab["grid_to_canon"]), grid_faces=jnp.asarray(tab["grid_faces"]),
        control=_by_name(c.CONTROL_ROWS, max_steps=jnp.asarray(max_steps, jnp.int32),
                         stop_on_finish=jnp.asarray(stop_on_finish, jnp.int32),
                         crossing=jnp.int32(_contract.code(c.CROSSINGS, spec.crossing)),
                         crossing_iters=jnp.int32(spec.crossing_iters), n_particles=jnp.int32(lat.n_particles)),
        method=_method_rows(spec, dtype), rkc_table=jnp.asarray(spec.step.solver.kernel_table(), dtype),
        # the springs' threshold multipliers in k's (fold) layout, or empty: none
        threshold_scale=(jnp.zeros((0,), dtype) if par.thr_scale is None
                         else fold(jnp.asarray(par.thr_scale, dtype))),
    )
    consts = tuple(consts[name] for name in c.ENGINE_CONSTS)
    attrs = dict(solver=np.int64(spec.step.solver.kernel_code), walls=np.int64(WALL_CODE[spec.step.walls]),
                 **_criterion_attrs(spec.step), max_cuts=np.int64(spec.max_cuts_at_once), rows=np.int64(n))
    return state, consts, attrs


def _unpack(spec, res) -> LaneState:
    n = spec.lattice.rows
    (u, v, k, fs, ints, parent, rank, curve, breaks, break_spring, snap_u, snap_alive, snap_at,
     snap_taken) = res
    unfold = lambda x: unfold_rows(x, n)  # noqa: E731
    c = _contract
    f, i = dict(zip(c.FLOAT_ROWS, fs)), dict(zip(c.INT_ROWS, ints))
    return LaneState(
        u=unfold(u), v=unfold(v), k=unfold(k), n_full=i["n_full"], n_redo=i["n_redo"], t_part=f["t_part"],
        sigma=jnp.stack([f["sigma_left"], f["sigma_right"]]), energy=f["energy"], sigma_max=f["sigma_max"],
        eps_max=f["eps_max"], E_s=f["E_s"], E_r=f["E_r"], energy_excess=f["energy_excess"], h=f["h"],
        rho=f["rho"], n_evals=i["n_evals"], n_reject=i["n_reject"], n_cut=i["n_cut"],
        next_mark=i["next_mark"], status=i["status"], parent=parent, rank=rank, curve=curve,
        n_curve=i["n_curve"], breaks=breaks, break_spring=break_spring, snap_u=unfold(snap_u),
        snap_alive=unfold(snap_alive), snap_at=snap_at, snap_taken=snap_taken)


def _primal(spec, rec, par, st, max_steps, stop_on_finish):
    _ffi.load()
    state, consts, attrs = _pack(spec, rec, par, st, max_steps, stop_on_finish)
    out_types = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in state] + [jax.ShapeDtypeStruct((), jnp.int32)]
    call = jax.ffi.ffi_call("jaxfrac_run_" + _ffi.suffix(st.u.dtype), out_types,
                            input_output_aliases={i: i for i in range(len(state))}, vmap_method="sequential")
    *res, iters = call(*state, *consts, **attrs)
    return _unpack(spec, res), iters


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _run(spec, rec, par, st, max_steps, stop_on_finish):
    return _primal(spec, rec, par, st, max_steps, stop_on_finish)


def run_lanes_c(spec, rec, par, st: LaneState, max_steps, stop_on_finish=False):
    """:func:`jaxfrac.engine.loop.run_lanes` inside the C kernel, with the same operations as
    :func:`jaxfrac.engine.loop.step_lanes` (lanes are independent, so where the engine stops a
    sample does not change its result). Returns (state, iterations).

    The engine runs each sample as one group spread over the SIMD lanes (8 or 4,
    ``_ffi.lanes()``; the fold layout: rows in blocks per lane), so every sample runs at full
    speed whatever the others do, idle lanes cost nothing, and the 2 threads share out the
    samples. ``jax.jvp`` / ``jax.jacfwd`` run the engine with tangents (see the module's
    docstring); reverse mode is not available.
    """
    return _run(spec, rec, par, st, max_steps, jnp.asarray(stop_on_finish, jnp.int32))


# ------------------------------------------------------------------------------- tangents
def _tangent_rows(spec, dpar, dst: LaneState, dtype):
    """The tangent arrays of one direction, in the engine's layouts (see kernel.cc RunTan)."""
    n = spec.lattice.rows
    fold = lambda x: fold_rows(x, n)  # noqa: E731
    dparams = _by_name(_contract.PARAM_ROWS, **{name: getattr(dpar, name) for name in _contract.PARAM_ROWS})
    return (fold(dst.u), fold(dst.v), fold(dst.k), _float_rows(dst, dtype, held=jnp.zeros_like),
            dst.curve.astype(dtype), dst.breaks.astype(dtype), dparams.astype(dtype))


@functools.lru_cache(maxsize=None)
def _tangent_call(spec):
    """call(primal_in, tangent_in) -> (state arrays, iterations, tangent arrays): one engine
    run with len(tangent_in[0]) <= MAX_TANGENTS directions (their leading axis). Under vmap
    of the tangents alone the batch becomes more directions (MAX_TANGENTS per engine call);
    batched primals run one after another."""

    @jax.custom_batching.custom_vmap
    def call(primal_in, tangent_in):
        nt = tangent_in[0].shape[0]
        width = min(c for c in _ENGINE_COUNTS if c >= nt)
        if width > nt:  # run as the next engine the kernel has, the extra directions zero
            pad = lambda x: jnp.concatenate([x, jnp.zeros((width - nt,) + x.shape[1:], x.dtype)])  # noqa: E731
            state, iters, t = call(primal_in, tuple(pad(x) for x in tangent_in))
            return state, iters, tuple(x[:nt] for x in t)
        rec, par, st, max_steps, stop_on_finish = primal_in
        state, consts, attrs = _pack(spec, rec, par, st, max_steps, stop_on_finish)
        ns, nc = len(state), len(consts)
        out_types = ([jax.ShapeDtypeStruct(a.shape, a.dtype) for a in state] + [jax.ShapeDtypeStruct((), jnp.int32)]
                     + [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in tangent_in[:6]])
        aliases = {i: i for i in range(ns)} | {ns + nc + i: ns + 1 + i for i in range(6)}
        fn = jax.ffi.ffi_call("jaxfrac_run_tan_" + _ffi.suffix(st.u.dtype), out_types, input_output_aliases=aliases)
        out = fn(*state, *consts, *tangent_in, **attrs)
        return tuple(out[:ns]), out[ns], tuple(out[ns + 1:])

    @call.def_vmap
    def rule(axis_size, in_batched, primal_in, tangent_in):
        primal_batched, tangent_batched = in_batched
        grow = lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))  # noqa: E731
        if any(jax.tree.leaves(primal_batched)):  # batched primals: one call per batch element
            out = jax.lax.map(lambda a: call(*a), (jax.tree.map(grow, primal_in, primal_batched),
                                                   jax.tree.map(grow, tangent_in, tangent_batched)))
            return out, jax.tree.map(lambda _: True, out)
        # batched tangents only (jax.jacfwd): the batch is more directions
        grown = [grow(x, b) for x, b in zip(tangent_in, tangent_batched)]  # (batch, nt, ...)
        flat = [x.reshape((-1,) + x.shape[2:]) for x in grown]  # (batch * nt, ...)
        total = flat[0].shape[0]
        outs, state, iters = [], None, None
        for a in range(0, total, MAX_TANGENTS):
            state, iters, t = call(primal_in, tuple(x[a:a + MAX_TANGENTS] for x in flat))
            outs.append(t)
        t = tuple(jnp.concatenate(parts).reshape((axis_size, -1) + parts[0].shape[1:]) for parts in zip(*outs))
        return (state, iters, t), (tuple(False for _ in state), False, tuple(True for _ in t))

    return call


def _as_lanes(spec, primal: LaneState, dres, dtype) -> LaneState:
    """The tangent LaneState of one direction from the engine's tangent arrays."""
    n = spec.lattice.rows
    du, dv, dk, dfs, dcurve, dbreaks = dres
    unfold = lambda x: unfold_rows(x, n)  # noqa: E731
    f = dict(zip(_contract.FLOAT_ROWS, dfs))
    zero = lambda x: jnp.zeros(jnp.shape(x), jax.dtypes.float0)  # noqa: E731
    nan = lambda x: jnp.full(jnp.shape(x), jnp.nan, dtype)  # noqa: E731
    p = primal
    return LaneState(
        u=unfold(du), v=unfold(dv), k=unfold(dk), n_full=zero(p.n_full), n_redo=zero(p.n_redo),
        t_part=f["t_part"], sigma=jnp.stack([f["sigma_left"], f["sigma_right"]]), energy=f["energy"],
        sigma_max=f["sigma_max"], eps_max=f["eps_max"], E_s=f["E_s"], E_r=f["E_r"],
        energy_excess=jnp.zeros_like(p.energy_excess), h=jnp.zeros_like(p.h), rho=jnp.zeros_like(p.rho),
        n_evals=zero(p.n_evals), n_reject=zero(p.n_reject), n_cut=zero(p.n_cut), next_mark=zero(p.next_mark),
        status=zero(p.status), parent=zero(p.parent), rank=zero(p.rank), curve=dcurve, n_curve=zero(p.n_curve),
        breaks=dbreaks, break_spring=zero(p.break_spring), snap_u=nan(p.snap_u), snap_alive=zero(p.snap_alive),
        snap_at=nan(p.snap_at), snap_taken=zero(p.snap_taken))


@_run.defjvp
def _run_jvp(spec, primals, tangents):
    rec, par, st, max_steps, stop_on_finish = primals
    _, dpar, dst, _, _ = tangents
    dtype = st.u.dtype  # (custom_jvp gives the float fields' tangents as arrays, zeros included)
    rows = [x[None] for x in _tangent_rows(spec, dpar, dst, dtype)]
    res, iters, dres = _tangent_call(spec)((rec, par, st, max_steps, stop_on_finish), tuple(rows))
    new = _unpack(spec, res)
    return (new, iters), (_as_lanes(spec, new, [x[0] for x in dres], dtype), np.zeros((), jax.dtypes.float0))
