"""Reverse mode through a whole fracture run: the gradient of sigma_max (E_s, E_r) with respect
to every spring constant, by checkpointed adjoint recomputation of the pure-JAX loop.

``jax.grad`` cannot pass through :func:`jaxfrac.simulate`: its loop is a ``lax.while_loop``,
whose trip count is decided at run time. This module splits the run in two:

1. **Primal.** The run on the pure-JAX engine (:func:`jaxfrac.engine.loop.run_lanes`, the same
   ``step_lanes`` as ``simulate(..., backend="xla")``), advanced K iterations at a time; the lane
   state at the start of every block of K iterations is kept (a *checkpoint*), and the number of
   loop iterations N is counted. Only the state that decides the observables and the stop rules
   is kept at full size: the recording buffers (stress-strain curve, break events) are one-slot
   dummies, while the counts that the stop rules read (points on the curve, springs cut) are
   carried exactly and compared with the run's real buffer sizes, so the run steps, cuts and
   stops exactly as the normal run does and the observables are the normal run's.
2. **Reverse.** For b = last block ... first: the K steps from checkpoint b are recomputed as a
   fixed-trip-count ``lax.scan`` of ``step_lanes`` (steps after the end of the run leave the
   state unchanged) under ``jax.vjp``, and the cotangent of the state at the block's end is
   pulled back to its start. The checkpoint after block b, computed by the primal, is compared
   with the recomputed end state: the cuts, the step counts and the status must be the same
   (they are: the same function on the same inputs), else the function raises.
   Finally the cotangent of the initial state is pulled back through ``init_lanes`` to the
   spring constants (canonical order).

Memory: ceil(N / K) checkpoints of the small state plus the residuals of one block's K steps
(``remat="step"`` additionally recomputes each step inside its block's backward pass, so the
block keeps K states instead of K steps' residuals). The default K ~ sqrt(N S_res / S_state)
balances the two. Cost: one primal pass, one recomputation, and the vector-Jacobian products.

What is differentiated is the *pathwise* derivative, the convention of forward mode
(``jax.jvp`` of ``simulate``): the discrete history (which springs are cut, in which order, the
stages and the step sizes an adaptive method chose, the accepted steps) is held fixed; the
crossing times of the cuts are differentiated. sigma_max is the running maximum of the mean wall
stress, so its gradient is that of the stress at the step that attains it; E_s (the trapezoid sum
over every step) and E_r (released energies over the cuts) are sums, differentiated term by term.

Two loops inside a step have run-time trip counts (``while_loop``), which reverse mode cannot
pass through; the recomputation replaces them, with the same floats:

* RKC's stage loop: the solver is swapped for the one its :meth:`reversible` gives
  (:class:`jaxfrac.methods.integrators.AdjointRKC`, the same recurrence with a custom VJP: the
  adjoint recurrence over the recomputed stages); a fixed-step method is its own.
* The located crossing (``crossing="located"``, :func:`jaxfrac.engine.loop._locate`): it runs as
  it is, on values without derivatives, and the crossing time is differentiated by the implicit
  function theorem (:func:`_locate_implicit`), i.e. the derivative of the exact crossing. Forward
  mode differentiates the regula falsi iterates instead; the two differ by ~1e-3 relative at
  crossing_tol 1e-6 and approach each other as crossing_tol -> 0 (tests/test_reverse.py). The
  linear rule (the paper's, the default) has no loop: there reverse and forward mode agree to
  rounding.

``step_lanes`` itself is not copied: its *locate* phase takes the crossing rule as a strategy,
and reverse mode passes :func:`_locate_implicit` (``_step_lanes``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import resource
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import options as _options
from .._errors import InputError
from ..physics.disorder import check_k
from ..physics.geometry import as_geometry
from ..physics.lattice import Lattice
from ..engine import loop as _simulate
from ..engine.loop import init_lanes, run_lanes
from ..engine.results import lanes_to_result
from ..engine.state import RUNNING, STATUS_NAMES, LaneState, RunSpec, jit_geometry
from .prepare import check_result, default_max_steps, grid_lanes, prepare

#: The observables whose gradient :func:`sensitivity_map` computes (fields of the lane state).
OBSERVABLES = ("sigma_max", "E_s", "E_r")


class SensitivityInfo(NamedTuple):
    """What the gradient cost (host floats and ints).

    n_steps: loop iterations N of the run (accepted and rejected steps; the Result's ``n_steps``
    counts accepted ones); block: K, iterations per checkpoint; n_checkpoints: ceil(N / K);
    n_cut: springs cut; status: the run's end (a name of :data:`jaxfrac.STATUS_NAMES`);
    checkpoint_bytes: one stored state; checkpoints_bytes: all of them; block_temp_bytes: XLA's
    temporary buffers of one block's recomputation and VJP (its compiled memory analysis; 0
    where unavailable); peak_bytes_estimate: checkpoints + one block; maxrss_bytes: the
    process's peak resident memory afterwards (getrusage; includes everything else the
    process ever held); t_primal, t_reverse: wall seconds of the two passes (compilation
    excluded: t_compile).
    """

    n_steps: int
    block: int
    n_checkpoints: int
    n_cut: int
    status: str
    checkpoint_bytes: int
    checkpoints_bytes: int
    block_temp_bytes: int
    peak_bytes_estimate: int
    maxrss_bytes: int
    t_primal: float
    t_reverse: float
    t_compile: float


class Sensitivity(NamedTuple):
    """The value of the observable(s) and their gradients with respect to every spring constant.

    value: () for one observable, (m,) for m; grad: (n_springs,) or (m, n_springs), in the
    order of the spring table (``lattice.spring_ij``); units: those of the observable per unit
    k2 (sigma_max: dimensionless, stress per spring constant, in l0; E_s, E_r: l0^2). Springs
    of the initial crack get exactly 0. info: :class:`SensitivityInfo`.
    """

    value: np.ndarray
    grad: np.ndarray
    info: SensitivityInfo


def _small_buffers(spec: RunSpec) -> RunSpec:
    """The spec whose init_lanes gives one-slot curve and break buffers (the stepping uses the
    real spec: its max_curve / max_breaks decide the stop rules, and writes past one slot are
    dropped)."""
    return dataclasses.replace(spec, max_curve=1, max_breaks=1)


def _split(st: LaneState):
    """(differentiable float leaves, the rest) of a lane state."""
    return eqx.partition(st, eqx.is_inexact_array)


@jit_geometry(static_argnums=(0, 4))
def _primal_block(spec: RunSpec, rec, par, st: LaneState, K: int):
    """(state, iterations): at most K iterations of the run's own loop."""
    return run_lanes(spec, rec, par, st, K)


def _scan_steps(spec: RunSpec, rec, par, st: LaneState, K: int, remat: str) -> LaneState:
    """Exactly K steps (after the run's end a step leaves the state as it is)."""
    step = lambda s: _step_lanes(spec, rec, par, s)  # noqa: E731
    if remat == "step":
        step = jax.checkpoint(step)
    return jax.lax.scan(lambda s, _: (step(s), None), st, None, length=K)[0]


@jit_geometry(static_argnums=(0, 4, 5))
def _block_vjp(spec: RunSpec, rec, par, st: LaneState, K: int, remat: str, ct):
    """(the state after K steps from st, the cotangents ct (m, ...) of its float leaves pulled
    back to st's float leaves)."""
    diff, rest = _split(st)

    def f(d):
        out = _scan_steps(spec, rec, par, eqx.combine(d, rest), K, remat)
        od, orest = _split(out)
        return od, orest

    out_d, vjp, out_rest = jax.vjp(f, diff, has_aux=True)
    back = jax.vmap(lambda c: vjp(c)[0])(ct)
    return eqx.combine(out_d, out_rest), back


@functools.partial(jax.jit, static_argnums=(0, 6))
def _init_vjp(spec: RunSpec, rec, par, k_springs, active, ct, lattice: Lattice):
    """The cotangents ct (m, ...) of the initial state's float leaves pulled back to the
    canonical spring constants: (m, n_springs)."""
    def f(k):
        st = init_lanes(spec, rec, par, grid_lanes(lattice, k[None], 1, k.dtype), active)
        return _split(st)[0]

    out, vjp = jax.vjp(f, k_springs)
    return jax.vmap(lambda c: vjp(c)[0])(ct)


@functools.partial(jax.jit, static_argnums=(0, 5))
def _init(spec: RunSpec, rec, par, k_springs, active, lattice: Lattice):
    """The initial state of one lane from canonical spring constants (n_springs,)."""
    return init_lanes(spec, rec, par, grid_lanes(lattice, k_springs[None], 1, k_springs.dtype), active)


def _nbytes(tree) -> int:
    return int(sum(np.asarray(x).nbytes for x in jax.tree.leaves(tree)))


def _same_history(a: LaneState, b: LaneState) -> bool:
    """The discrete parts of two states agree (cuts, counts, status, dual forest)."""
    ints = lambda s: [np.asarray(x) for x in jax.tree.leaves(_split(s)[1])]  # noqa: E731
    return all(np.array_equal(x, y) for x, y in zip(ints(a), ints(b)))


def sensitivity_map(k_springs, lattice: Lattice | None = None, *, observable="sigma_max",
                    block: int | None = None, remat: str = "step", thresholds=None, **options) -> Sensitivity:
    """The value and the gradient of ``observable`` of one run with respect to every spring
    constant, by reverse mode through the whole run (checkpointed; see the module docstring).

    Args:
        k_springs: (n_springs,) spring constants in the order of the spring table.
        lattice: the lattice (default 51 x 50 with the crack), or any spring network
            (:class:`jaxfrac.physics.network.Network`; k in its spring order).
        observable: "sigma_max", "E_s" or "E_r", or a sequence of them (one recomputation,
            one VJP per observable).
        block: K, loop iterations per checkpoint (default: sqrt of the full steps to a tenth of
            max_strain, ~sqrt(N) for a typical run; memory ~ (N / K + K) states).
        remat: "step" (default: each block is recomputed once, and each of its steps once more
            inside the block's backward pass, so a block keeps K states) or "block" (a block keeps
            its K steps' residuals instead: at 51 x 50 about 8 MB per RK4 step against 0.19 MB,
            and measured slower there).
        thresholds: not supported (InputError): per-spring threshold multipliers run in forward
            mode only.
        **options: the run's options (:class:`jaxfrac.Options`), as for :func:`jaxfrac.simulate`;
            the run is on the pure-JAX engine (``backend`` must be "auto" or "xla").

    Returns a :class:`Sensitivity` (value, grad, info) of host arrays. The value equals
    ``simulate(k_springs, lattice, backend="xla", **options)``'s observable; the gradient is
    the pathwise derivative (the discrete history held fixed), the one ``jax.jvp`` of
    ``simulate`` gives along any direction.
    """
    if thresholds is not None:
        raise InputError("sensitivity_map (reverse mode) does not take thresholds (per-spring threshold multipliers, "
                         "--threshold-disorder): its located crossing's implicit derivative is written for one "
                         "threshold; use forward mode (run_ensemble(tangents=...), jax.jvp of simulate)")
    names = (observable,) if isinstance(observable, str) else tuple(observable)
    bad = [n for n in names if n not in OBSERVABLES]
    if bad or not names:
        raise InputError(f"observable must be one or more of {', '.join(OBSERVABLES)}, got {observable!r}")
    if remat not in ("block", "step"):
        raise InputError(f"remat must be 'block' or 'step', got {remat!r}")
    if options.get("backend", "auto") not in ("auto", "xla"):
        raise InputError("sensitivity_map runs the pure-JAX engine: backend must be 'auto' or 'xla'")
    m = _map_setup(k_springs, as_geometry(lattice), block, options)
    final, checkpoints, n, t_primal, t_compile = _primal(m)
    status = STATUS_NAMES[int(final.status[0])]
    if status == "running":
        raise InputError(f"the run did not end within {m.max_steps} steps (max_strain = {m.opts.max_strain:g})")
    if status not in ("disconnected", "max_strain"):
        check_result(lanes_to_result(m.small, final, m.par, _init(m.small, m.rec, m.par, m.k, m.active, m.lattice).k,
                                     [0]), m.opts, m.solver, m.k_max)
    g, temp, t_compile_vjp, t_reverse = _reverse(m, names, final, checkpoints, remat)
    value = np.array([float(getattr(final, name)[0]) for name in names])
    cb = _nbytes(checkpoints[0])
    info = SensitivityInfo(
        n_steps=n, block=m.K, n_checkpoints=len(checkpoints), n_cut=int(final.n_cut[0]), status=status,
        checkpoint_bytes=cb, checkpoints_bytes=cb * len(checkpoints), block_temp_bytes=temp,
        peak_bytes_estimate=cb * len(checkpoints) + temp,
        maxrss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        t_primal=t_primal, t_reverse=t_reverse, t_compile=t_compile + t_compile_vjp)
    if isinstance(observable, str):
        return Sensitivity(value[0], g[0], info)
    return Sensitivity(value, g, info)


@dataclasses.dataclass(frozen=True)
class _MapSetup:
    """What a sensitivity map's two passes share: the prepared run (options, method, the
    reversible spec, its small-buffer twin, one lane's parameters, the spring constants in the
    run's dtype), the step limit and the block length K."""

    lattice: Lattice
    opts: object
    solver: object
    k_max: float
    spec: RunSpec
    small: RunSpec
    rec: object
    par: object
    active: np.ndarray
    k: jax.Array
    max_steps: int
    K: int


def _map_setup(k_springs, lattice: Lattice, block, options) -> _MapSetup:
    """Check and prepare a sensitivity map's run (InputError on what it cannot take); the
    default block length is sqrt of the full-step count to the run's typical end (~ 1/10 of
    max_strain)."""
    k = jnp.asarray(k_springs)
    check_k(k, lattice, batched=False)
    lattice, opts, solver, backend, dtype, k_max, spec, rec = prepare(k[None], lattice, True,
                                                                      {**options, "backend": "xla"})
    if solver.reversible() is None:
        # the adjoint exists for the fixed-step methods and for one-variant RKC (AdjointRKC); a
        # method whose lanes switch variants (the hybrid RKC's RK4 steps, stabilized4) has none
        raise InputError(f"sensitivity_map does not run {solver.name!r} with variants {solver.trial_kinds} (no adjoint "
                         "here): use jaxfrac.RKC(hybrid=False) or rk4")
    spec = _reversible(spec)
    small = _small_buffers(spec)
    par = _options.lane_params(opts, 1, dtype)
    active = np.ones(1, bool)
    k = jnp.asarray(k, dtype)
    max_steps = default_max_steps(opts, lattice)
    if block is None:
        dt, vs = float(opts.dt), float(opts.vs)
        est = 0.1 * float(opts.max_strain) * lattice.W0 / (2 * vs * dt)
        block = max(16, int(math.sqrt(est)))
    if not (isinstance(block, (int, np.integer)) and block >= 1):
        raise InputError(f"block must be a positive integer, got {block!r}")
    return _MapSetup(lattice, opts, solver, k_max, spec, small, rec, par, active, k, max_steps, int(block))


def _primal(m: _MapSetup):
    """The primal pass: the run, K iterations at a time, keeping the state at every block's
    start. Returns (final state, the block-start states on the host, the iterations, the
    seconds run, the seconds compiling)."""
    t0 = time.perf_counter()
    st = _init(m.small, m.rec, m.par, m.k, m.active, m.lattice)
    jax.block_until_ready(_primal_block(m.spec, m.rec, m.par, st, m.K))  # compile
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    checkpoints, n = [], 0
    while True:
        checkpoints.append(jax.device_get(st))
        st, it = _primal_block(m.spec, m.rec, m.par, st, m.K)
        n += int(it)
        if int(st.status[0]) != RUNNING or n >= m.max_steps:
            break
    return st, checkpoints, n, time.perf_counter() - t0, t_compile


def _reverse(m: _MapSetup, names, final, checkpoints, remat: str):
    """The reverse pass: blocks last to first, recomputed by a fixed-length scan under
    jax.vjp, each checked to reproduce the primal's history. Returns (the gradients (one row
    per observable of ``names``), the block's temporary bytes, the seconds compiling, the
    seconds run)."""
    fin_d = _split(final)[0]
    ct = jax.tree.map(lambda x: jnp.zeros((len(names),) + x.shape, x.dtype), fin_d)
    for i, name in enumerate(names):
        ct = eqx.tree_at(lambda t: getattr(t, name), ct, getattr(ct, name).at[i, 0].set(1.0))
    t0 = time.perf_counter()
    lowered = _block_vjp.lower(m.spec, m.rec, m.par, checkpoints[-1], m.K, remat, ct)
    compiled = lowered.compile()
    try:
        temp = int(compiled.memory_analysis().temp_size_in_bytes)
    except Exception:  # noqa: BLE001 (not every backend reports it)
        temp = 0
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    end = final
    for b in range(len(checkpoints) - 1, -1, -1):
        out, ct = compiled(m.rec, m.par, checkpoints[b], ct)
        if not _same_history(out, end):
            raise RuntimeError(f"the recomputed block {b} does not reproduce the primal run's history")
        end = checkpoints[b]
    g = _init_vjp(m.small, m.rec, m.par, m.k, m.active, ct, m.lattice)
    g = np.asarray(g)
    return g, temp, t_compile, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------
# The located crossing, a loop inside a step that reverse mode cannot pass through (a while_loop
# with a run-time trip count), and its replacement for the recomputation (the other one, RKC's
# stage loop, has its adjoint with the method: :meth:`jaxfrac.RKC.reversible`).


def _locate_implicit(spec: RunSpec, st: LaneState, par, step, crossed, h_try, trial):
    """The located crossing (:func:`jaxfrac.engine.loop._locate`, run as it is on values without
    derivatives) with the derivative of its crossing time h from the implicit function theorem:
    g(h; start) = s_a(u(h; start)) - thr, s_a the criterion quantity of the target spring a after
    a step h from the step's start, is held at its located value, so
    dh = -(dg/d start) / (dg/dh). The result's value is the located step's own (h gets a
    correction that is exactly 0 in value and carries the derivative); the step is then taken
    once more from the start with that h, so the state after it carries the derivative."""
    sg = jax.lax.stop_gradient
    st0 = sg(st)
    _, h, a, evals = _simulate._locate(spec, st0, par, _simulate._stepper(spec, st0, par), crossed,
                                       sg(h_try), sg(trial))
    h = jnp.where(crossed, h, h_try)
    thr = par.threshold

    def g(hh, s):
        o, _ = _simulate._stepper(spec, s, par)(hh, crossed)
        return _simulate._pick(_simulate._quantities(spec, o.u, s.k), a) - thr

    g_val = g(h, st)
    _, vjp = jax.vjp(lambda hh: g(hh, st0), h)
    (g_h,) = vjp(jnp.ones_like(h))  # lanes are independent: the diagonal of dg/dh
    corr = (g_val - sg(g_val)) / jnp.where(crossed, sg(g_h), 1.0)
    h_d = jnp.where(crossed, h - corr, h)
    out, _ = step(h_d, crossed)
    return _simulate._select(crossed, out, trial), h_d, a, evals


#: :func:`jaxfrac.engine.loop.step_lanes` itself, with the located crossing rule of its *locate*
#: phase (:func:`jaxfrac.engine.loop._locate`) replaced by :func:`_locate_implicit`.
_step_lanes = functools.partial(_simulate.step_lanes, rule=_locate_implicit)


def _reversible(spec: RunSpec) -> RunSpec:
    """The spec with the method as reverse mode steps it (:meth:`Method.reversible`: the same
    floats; an adaptive RKC's step becomes :class:`AdjointRKC`'s)."""
    return dataclasses.replace(spec, step=dataclasses.replace(spec.step, solver=spec.step.solver.reversible()))
