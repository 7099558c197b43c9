"""The pure-JAX engine: one step of every lane as five named phases, and the loop over them.

A *lane* holds one sample (:class:`jaxfrac.engine.state.LaneState`); a batch of B lanes
advances in lock step, every array with the lane axis last. One step (:func:`step_lanes`) is

1. :func:`advance`: the trial step of the method from (u, v), its error estimate, whether it is
   accepted, the controller's next step (:class:`Trial`);
2. :func:`locate`: lanes where some alive spring went above threshold redo the step from the
   same start to end at the crossing: the paper's one redo at the linearly interpolated
   crossing time, or the crossing located to ``crossing_tol`` (regula falsi, :func:`_locate`;
   a strategy the phase takes, so reverse mode swaps in its own); an adaptive step that passes
   a snapshot target is landed on it; the clock advances (:class:`Step`). Redo steps run under
   one ``lax.cond`` for the whole batch, so steps without a crossing anywhere pay nothing;
3. :func:`cut`: in those lanes the crossing spring is cut, together with any alive spring
   already above threshold at the new time (cut at once, MODEL.md), events are recorded and
   the dual forest is updated; the walls are tested for disconnection (:class:`Cuts`);
4. :func:`observe`: E_s by the trapezoid rule on (eps, sigma), sigma_max, the energy guard, the
   curve at every ``record_every`` of strain and at every break (just before and just after
   the cut), snapshots (:class:`Observed`);
5. :func:`stop`: the first stop rule of the contract's STOP_ORDER that holds.

The C engine (``csrc/kernel.cc``) runs the same phases in the same order. Everything here is a
pure function of the state; the loop is a ``lax.while_loop``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..physics import connectivity as _connectivity
from ..physics import criteria as _criteria
from ..physics import forces as _kernels
from ..physics import observables
from . import contract as _contract
from .c_engine import run_lanes_c
from .state import (H_COLLAPSE, IDLE, RUNNING, LaneParams, LaneState, Recording, RunSpec, _by_name, spring_thresholds,
                    stop_status, strain)
from .step import StepOut, evaluate, trial_step


def spectral_bound(k_max, threshold, criterion: str, reading: str, geometry):
    """rho >= |lambda_max| of the linearised dynamics of a stretched lattice (units k2 / eta):
    6 (k_max + T_max). A spring's Hessian is k e e^T + (T / l)(1 - e e^T); the first term sums
    to at most 6 k_max over the lattice, the second (the geometric stiffness of tension T) to at
    most 6 T_max / l <= 6 T_max, T_max the largest tension below the threshold
    (:func:`jaxfrac.physics.criteria.max_tension`); compressed springs only lower it.
    ``geometry``: the lattice or a network (:mod:`jaxfrac.physics.geometry`), whose own
    ``spectral_bound(k_max, T_max)`` turns the two into rho (the lattice's: the 6 above)."""
    return geometry.spectral_bound(k_max, _criteria.max_tension(criterion, k_max, threshold, reading))


def _curve_point(eps, sigma):
    """A (CURVE_ROWS, B) curve point from the strain (B,) and the wall stresses (2, B)."""
    return _by_name(_contract.CURVE_ROWS, eps=eps, sigma_left=sigma[0], sigma_right=sigma[1])


def _select(mask, a, b):
    """Per lane: a where mask else b (mask (B,), leaves with the lane axis last)."""
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


def init_lanes(spec: RunSpec, rec: Recording, params: LaneParams, k_grid, active) -> LaneState:
    """Fresh lanes: unstrained lattice with the crack cut; ``k_grid`` (3, C, n, B)."""
    lat = spec.lattice
    tab = spec._tables
    B = k_grid.shape[-1]
    dtype = k_grid.dtype
    pshape = lat.particle_shape
    k = k_grid * jnp.asarray(tab["initial_alive_grid"], dtype)[..., None]
    u = jnp.zeros((2,) + pshape + (B,), dtype)
    ev = evaluate(spec.step, u, k, params.vs, active)
    zf = lambda *s: jnp.zeros(s + (B,), dtype)  # noqa: E731
    zi = lambda *s: jnp.zeros(s + (B,), jnp.int32)  # noqa: E731
    curve = zf(len(_contract.CURVE_ROWS), spec.max_curve).at[:, 0].set(_curve_point(zf(), ev.sigma))
    S = spec.n_snapshots
    k_max = jnp.max(k.reshape(-1, B), axis=0)
    thr_max = params.threshold  # the largest threshold of an alive spring bounds its tension
    if params.thr_scale is not None:
        thr_max = params.threshold * jnp.max(jnp.where(k > 0, params.thr_scale, 0.0).reshape(-1, B), axis=0)
    rho = spectral_bound(k_max, thr_max, spec.step.criterion, spec.step.energy_reading, lat)
    return LaneState(
        u=u, v=ev.v, k=k, n_full=zi(), n_redo=zi(), t_part=zf(), sigma=ev.sigma, energy=ev.energy,
        sigma_max=jnp.mean(ev.sigma, 0), eps_max=zf(), E_s=zf(), E_r=zf(),
        energy_excess=jnp.full((B,), -jnp.inf, dtype), h=jnp.asarray(params.dt, dtype) + zf(),
        rho=rho.astype(dtype), n_evals=zi() + 1, n_reject=zi(),
        n_cut=zi(), next_mark=jnp.ones((B,), jnp.int32),
        status=jnp.where(active, RUNNING, IDLE).astype(jnp.int32),
        parent=jnp.broadcast_to(jnp.asarray(tab["parent"])[:, None], (len(tab["parent"]), B)),
        rank=jnp.broadcast_to(jnp.asarray(tab["rank"])[:, None], (len(tab["rank"]), B)),
        curve=curve, n_curve=jnp.ones((B,), jnp.int32),
        breaks=jnp.full((len(_contract.BREAK_ROWS), spec.max_breaks, B), jnp.nan, dtype),
        break_spring=jnp.full((spec.max_breaks, B), -1, jnp.int32),
        snap_u=zf(S, 2, *pshape), snap_alive=jnp.zeros((S,) + tuple(lat.spring_shape) + (B,), bool),
        snap_at=jnp.full((2, S, B), jnp.nan, dtype), snap_taken=jnp.zeros((S, B), bool),
    )


def _cut(spec: RunSpec, s, k, parent, rank, target, crossed, thr, n_cut, breaks, break_spring,
         t, eps, sigma_pre):
    """Cut, in the crossed lanes, the crossing spring and every alive spring above threshold.

    s, k: (3, C, n, B) criterion quantities before the cut and spring constants; thr: the lanes'
    thresholds (B,) or every spring's (3, C, n, B). One event per cut spring is recorded
    (ascending grid = canonical order) and the dual forest updated.
    Written for the lane-last layout directly (no vmap, so XLA keeps the buffers in place).
    """
    tab = spec._tables
    shape = k.shape
    G, B = s.size // shape[-1], shape[-1]
    lanes = jnp.arange(B)
    s2, k2 = s.reshape(G, B), k.reshape(G, B)
    if jnp.ndim(thr) > 1:
        thr = thr.reshape(G, B)
    mask = crossed & (((s2 > thr) & (k2 > 0)) | (jnp.arange(G)[:, None] == target))
    count = jnp.sum(mask, 0)
    cuts, valids = [], []
    for _ in range(spec.max_cuts_at_once):  # the first few cut springs of each lane, in order
        p = jnp.argmax(mask, axis=0)
        ok = mask[p, lanes]
        mask = mask.at[p, lanes].set(False)
        cuts.append(p)
        valids.append(ok)
    cut, valid = jnp.stack(cuts), jnp.stack(valids)  # (X, B)
    kc, sc = k2[cut, lanes], s2[cut, lanes]
    released = jnp.where(valid, _criteria.released(spec.step.criterion, sc, jnp.where(valid, kc, 1.0)), 0.0)
    X = spec.max_cuts_at_once
    slot = jnp.where(valid, n_cut + jnp.arange(X)[:, None], spec.max_breaks)
    ev = _by_name(_contract.BREAK_ROWS, time=jnp.broadcast_to(t, (X, B)), eps=jnp.broadcast_to(eps, (X, B)),
                  sigma=jnp.broadcast_to(sigma_pre, (X, B)), energy=released)
    breaks = breaks.at[:, slot, lanes].set(ev, mode="drop")
    break_spring = break_spring.at[slot, lanes].set(jnp.asarray(tab["grid_to_canon"])[cut], mode="drop")
    faces = jnp.asarray(tab["grid_faces"])[cut]  # (X, B, 2)
    for i in range(X):
        parent, rank = _connectivity.union(parent, rank, faces[i, :, 0], faces[i, :, 1], valid[i], tab["depth"])
    k = k2.at[jnp.where(valid, cut, G), lanes].set(0.0, mode="drop").reshape(shape)
    n_new = n_cut + jnp.sum(valid, 0).astype(n_cut.dtype)
    disconnected = crossed & _connectivity.walls_disconnected(parent, spec.lattice, tab["depth"])
    overflow = n_cut + count > spec.max_breaks
    too_many = count > X
    return CutRecord(k, parent, rank, n_new, jnp.sum(released, 0), breaks, break_spring, disconnected, overflow,
                     too_many)


def _stepper(spec: RunSpec, st: LaneState, par: LaneParams):
    """step(h, active) -> (StepOut, evaluations): a solver step of every lane from the state."""
    sol = spec.step.solver

    def step(h, active):
        stages, evals = sol.stage_plan(h, st.rho, active)
        o = trial_step(spec.step, st.u, st.v, st.k, jnp.where(active, h, 0.0), par.vs, par.threshold, active, stages,
                       par.thr_scale)
        return o, evals

    return step


def _quantities(spec: RunSpec, u, k):
    """s of every spring of every lane at positions u (2, C, n, B), flattened to (3 C n, B)."""
    lengths = jax.vmap(lambda x: _kernels.lengths(spec.lattice, x), -1, -1)(u)
    B = u.shape[-1]
    rest = _kernels.rest_lengths(spec.lattice, u.dtype, lanes=True)
    return _criteria.quantity(spec.step.criterion, k, lengths, spec.step.energy_reading, rest).reshape(-1, B)


def _pick(s, target):
    """s[target] per lane (s (G, B), target (B,) grid indices)."""
    return s[jnp.maximum(target, 0), jnp.arange(s.shape[-1])]


def _target_threshold(par: LaneParams):
    """a -> the threshold of spring a (grid index per lane, (B,)) of each lane: the lane's
    threshold, times a's multiplier where the lanes have threshold multipliers."""
    if par.thr_scale is None:
        return lambda a: par.threshold
    scale = par.thr_scale.reshape(-1, par.thr_scale.shape[-1])
    return lambda a: par.threshold * _pick(scale, a)


def _locate(spec: RunSpec, st: LaneState, par: LaneParams, step, crossed, h_try, trial):
    """The crossing of each crossed lane located to ``crossing_tol``: regula falsi (Illinois)
    on g(h) = s_a(h) - thr for the first crossing spring a, by redo steps from the same
    start; the first iterate is the paper's linear interpolation. If a redo step finds another
    spring crossing first, it becomes the target and the bracket restarts from [0, h].
    The threshold and the tolerance (crossing_tol x threshold) are the target spring's own
    (its lane's threshold times its multiplier, with threshold multipliers).
    Returns (StepOut at the located time, its h, the target, evaluations)."""
    thr = _target_threshold(par)
    s0 = _quantities(spec, st.u, st.k)  # at the step's start: the same for every redo
    a = trial.arg
    init = dict(it=jnp.int32(0), a=a, h_lo=jnp.zeros_like(h_try), g_lo=_pick(s0, a) - thr(a), h_hi=h_try,
                g_hi=_pick(_quantities(spec, trial.u, st.k), a) - thr(a), side=jnp.zeros_like(a),
                done=~crossed, out=trial, h=h_try, evals=jnp.zeros_like(a))

    def cond(c):
        return jnp.any(~c["done"]) & (c["it"] < spec.crossing_iters)

    def body(c):
        live = ~c["done"]
        h_lo, g_lo, h_hi, g_hi = c["h_lo"], c["g_lo"], c["h_hi"], c["g_hi"]
        h = h_lo - g_lo * (h_hi - h_lo) / jnp.where(live, g_hi - g_lo, 1.0)
        h = jnp.where(live, jnp.clip(h, h_lo, h_hi), c["h"])
        o, ev = step(h, live)
        s1 = _quantities(spec, o.u, st.k)
        g = _pick(s1, c["a"]) - thr(c["a"])
        switch = live & (o.n_cross > 0) & (o.arg != c["a"])
        a_new = jnp.where(switch, o.arg, c["a"])
        hi = live & ~switch & (g > 0)
        lo = live & ~switch & (g <= 0)
        # Illinois: a side kept twice in a row has its g halved, so the bracket shrinks from both ends
        g_lo_n = jnp.where(lo, g, jnp.where(hi & (c["side"] == 1), 0.5 * g_lo, g_lo))
        g_hi_n = jnp.where(hi, g, jnp.where(lo & (c["side"] == -1), 0.5 * g_hi, g_hi))
        done = c["done"] | (live & ~switch & (jnp.abs(g) <= spec.crossing_tol * thr(c["a"])))
        return dict(
            it=c["it"] + 1, a=a_new,
            h_lo=jnp.where(switch, 0.0, jnp.where(lo, h, h_lo)),
            g_lo=jnp.where(switch, _pick(s0, a_new) - thr(a_new), g_lo_n),
            h_hi=jnp.where(switch | hi, h, h_hi),
            g_hi=jnp.where(switch, _pick(s1, a_new) - thr(a_new), g_hi_n),
            side=jnp.where(hi, 1, jnp.where(lo, -1, jnp.where(switch, 0, c["side"]))),
            done=done, out=_select(live, o, c["out"]), h=h, evals=c["evals"] + jnp.where(live, ev, 0))

    c = jax.lax.while_loop(cond, body, init)
    return c["out"], c["h"], c["a"], c["evals"]


def _redo(step, mask, h, out, evals):
    """Redo, in the lanes of ``mask`` only, the step with the shortened h (one ``lax.cond`` for
    the batch: steps where no lane needs it pay nothing). Returns (out, evaluations added)."""
    def redo(_):
        o, ev = step(jnp.where(mask, h, 0.0), mask)
        return _select(mask, o, out), jnp.where(mask, ev, 0)

    return jax.lax.cond(jnp.any(mask), redo, lambda _: (out, jnp.zeros_like(evals)), None)


class Trial(eqx.Module):
    """The *advance* phase's result: each running lane's trial step, its error and acceptance."""

    out: StepOut  # the state after the trial step
    h: jax.Array  # (B,) its length (0 where the lane does not run)
    accepted: jax.Array  # (B,) bool: the step advances the lane (always, for a fixed step)
    evals: jax.Array  # (B,) force evaluations spent
    h_next: jax.Array  # (B,) the next step to try (an adaptive method's controller; else st.h)


class Step(eqx.Module):
    """Where each lane's step ends (*locate* and snapshot landing) and the clock after it."""

    out: StepOut  # the state at the step's end, before any cut
    h: jax.Array  # (B,) the step's length
    crossed: jax.Array  # (B,) bool: the step ends at a spring's crossing (a cut follows)
    target: jax.Array  # (B,) that spring (grid index)
    running: jax.Array  # (B,) bool: the lane advances (its trial step was accepted)
    evals: jax.Array  # (B,) force evaluations spent in the step
    h_next: jax.Array  # (B,) the next step to try
    n_full: jax.Array  # (B,) the clock after the step (t = n_full dt + t_part)
    n_redo: jax.Array
    t_part: jax.Array
    t_new: jax.Array  # (B,) the time at the step's end
    eps_old: jax.Array  # (B,) strain at the step's start
    eps_new: jax.Array  # (B,) and at its end


class CutRecord(eqx.Module):
    """What :func:`_cut` does to the lanes: the springs and forest after the cuts, what was
    recorded, and the stop conditions the cuts raise."""

    k: jax.Array  # (3, C, n, B) spring constants, 0 for cut springs
    parent: jax.Array  # (m, B) the dual forest
    rank: jax.Array
    n_cut: jax.Array  # (B,)
    released: jax.Array  # (B,) energy released by this step's cuts
    breaks: jax.Array  # (4, M, B) break events
    break_spring: jax.Array  # (M, B)
    disconnected: jax.Array  # (B,) bool: the walls are disconnected now
    overflow: jax.Array  # (B,) bool: the break buffer is full
    too_many: jax.Array  # (B,) bool: more springs crossed at once than max_cuts_at_once


class Cuts(CutRecord):
    """The *cut* phase's result: the cuts' record and the lattice evaluated after them."""

    v: jax.Array  # (2, C, n, B) velocities after the cuts
    sigma: jax.Array  # (2, B) wall stresses after the cuts
    energy: jax.Array  # (B,) elastic energy after the cuts


class Observed(eqx.Module):
    """The *observe* phase's result: the observables, the curve and the snapshots after a step."""

    E_s: jax.Array
    sigma_max: jax.Array
    eps_max: jax.Array
    excess: jax.Array  # (B,) this step's energy gain beyond the walls' work, relative (the guard)
    energy_excess: jax.Array  # (B,) its maximum over the run
    next_mark: jax.Array
    curve: jax.Array
    n_curve: jax.Array
    curve_full: jax.Array  # (B,) bool: the curve buffer cannot take this step's points
    snap_u: jax.Array
    snap_alive: jax.Array
    snap_at: jax.Array
    snap_taken: jax.Array


def advance(spec: RunSpec, par: LaneParams, st: LaneState, running) -> Trial:
    """Phase 1, *advance*: the trial step of every running lane (fixed steps: dt; an adaptive
    method: the step its controller proposed, shortened to what its stages cover), its error
    estimate, whether it is accepted, and the next step (:meth:`jaxfrac.RKC.step_factor`)."""
    sol = spec.step.solver
    step = _stepper(spec, st, par)
    h_full = jnp.where(running, sol.first_step(st.h, st.rho, par.dt), 0.0)
    trial, evals = step(h_full, running)
    evals = jnp.where(running, evals, 0)
    accepted, h_next = sol.control(trial.err, trial.nonfinite, h_full, st.rho, st.h, running)
    return Trial(trial, h_full, accepted, evals, h_next)


def locate(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, trial: Trial, rule=None) -> Step:
    """Phase 2, *locate*: in the lanes whose accepted step crossed the threshold, the step is
    redone to end at the crossing: the paper's one linear redo (``crossing="linear"``) or
    ``rule`` (``crossing="located"``; default :func:`_locate`, regula falsi to crossing_tol;
    reverse mode passes its implicit-derivative version). After a cut an adaptive method's next
    step is at most dt. A step without a cut that passes a snapshot target is landed on it
    (:func:`_land_on_snapshots`); then the clock is advanced."""
    sol = spec.step.solver
    step = _stepper(spec, st, par)
    h_full, evals = trial.h, trial.evals
    crossed = trial.accepted & (trial.out.n_cross > 0)
    if spec.crossing == "linear":
        h = jnp.where(crossed, trial.out.frac * h_full, h_full)
        out, ev = _redo(step, crossed, h, trial.out, evals)
        target = trial.out.arg
    else:
        rule = rule or _locate

        def located(_):
            o, hh, a, ev = rule(spec, st, par, step, crossed, h_full, trial.out)
            return o, jnp.where(crossed, hh, h_full), a, ev

        out, h, target, ev = jax.lax.cond(
            jnp.any(crossed), located, lambda _: (trial.out, h_full, trial.out.arg, jnp.zeros_like(evals)), None)
    evals = evals + ev
    h_next = sol.after_cut(trial.h_next, par.dt, crossed)
    running = trial.accepted
    if sol.lands_on_snapshots and spec.n_snapshots:
        out, h, evals = _land_on_snapshots(spec, rec, par, st, out, h, crossed, running, evals)
    return _clock(spec, par, st, out, h, crossed, target, running, evals, h_next)


def _land_on_snapshots(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, out, h, crossed,
                       accepted, evals):
    """An adaptive step that carries the strain or the mean stress past a pending snapshot
    target (with no cut in it) is redone once, shortened to the linearly interpolated time of
    the first target it passes, so that snapshots are taken where asked and not a long step
    later (exact for strain targets: the strain is linear in time)."""
    lat = spec.lattice
    t_old = st.time(par)
    old = jnp.where(rec.snap_is_stress[:, None], jnp.mean(st.sigma, 0)[None], strain(t_old, par.vs, lat)[None])
    new = jnp.where(rec.snap_is_stress[:, None], jnp.mean(out.sigma, 0)[None], strain(t_old + h, par.vs, lat)[None])
    tgt = rec.snap_target[:, None]
    passed = accepted[None] & ~crossed[None] & ~st.snap_taken & (old < tgt) & (new > tgt)
    frac = jnp.min(jnp.where(passed, (tgt - old) / jnp.where(passed, new - old, 1.0), 2.0), axis=0)
    hit = jnp.any(passed, axis=0)
    h_hit = jnp.where(hit, frac * h, h)
    out, ev = _redo(_stepper(spec, st, par), hit, h_hit, out, evals)
    return out, h_hit, evals + ev


def _clock(spec: RunSpec, par: LaneParams, st: LaneState, out, h, crossed, target, running, evals, h_next) -> Step:
    """The step with the clock advanced: a fixed step counts a full step of dt unless it was cut
    short at a crossing (then its h is added to t_part); every adaptive step adds its h."""
    n_full, n_redo, t_part = spec.step.solver.advance_clock(st.n_full, st.n_redo, st.t_part, h, running, crossed)
    lat = spec.lattice
    t_new = n_full * par.dt + t_part
    eps_old, eps_new = strain(st.time(par), par.vs, lat), strain(t_new, par.vs, lat)
    return Step(out, h, crossed, target, running, evals, h_next, n_full, n_redo, t_part, t_new, eps_old, eps_new)


def cut(spec: RunSpec, par: LaneParams, st: LaneState, step: Step) -> Cuts:
    """Phase 3, *cut*: in the crossed lanes, the target spring and every alive spring above the
    threshold at the step's end are cut (:func:`_cut`: events recorded, the dual forest
    updated, the walls tested for disconnection); then the lattice is evaluated again for the
    velocities, stresses and energy after the cuts. One ``lax.cond`` for the batch: steps
    without a crossing anywhere pay nothing."""
    out, crossed = step.out, step.crossed
    mean_pre = jnp.mean(out.sigma, 0)

    def cut_all(_):
        ev = evaluate(spec.step, out.u, st.k, par.vs, crossed)
        c = _cut(spec, ev.s, st.k, st.parent, st.rank, step.target, crossed, spring_thresholds(par), st.n_cut,
                 st.breaks, st.break_spring, step.t_new, step.eps_new, mean_pre)
        post = evaluate(spec.step, out.u, c.k, par.vs, crossed)
        record = {f.name: getattr(c, f.name) for f in dataclasses.fields(c)}
        return Cuts(**record, v=jnp.where(crossed, post.v, out.v), sigma=jnp.where(crossed, post.sigma, out.sigma),
                    energy=jnp.where(crossed, post.energy, out.energy))

    def no_cut(_):
        f = jnp.zeros_like(crossed)
        return Cuts(st.k, st.parent, st.rank, st.n_cut, jnp.zeros_like(st.E_r), st.breaks, st.break_spring, f, f, f,
                    out.v, out.sigma, out.energy)

    return jax.lax.cond(jnp.any(crossed), cut_all, no_cut, None)


def observe(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, step: Step, cuts: Cuts) -> Observed:
    """Phase 4, *observe*: E_s by the trapezoid rule on (eps, mean sigma) with the stress before
    the cut, sigma_max and eps_max, the energy guard, the curve (a point at every record_every
    of strain, and just before and after every cut), the snapshots."""
    lat, running, out = spec.lattice, step.running, step.out
    eps_old, eps_new = step.eps_old, step.eps_new
    sig_pre, sig_post = out.sigma, cuts.sigma
    mean_pre = jnp.mean(sig_pre, 0)
    mean_old = jnp.mean(st.sigma, 0)
    E_s = st.E_s + jnp.where(running, observables.E_s_increment(lat.H0, lat.W0, mean_old, mean_pre, eps_new - eps_old), 0.0)
    higher = running & (mean_pre > st.sigma_max)
    # Gradient flow: U(t+h) - U(t) = (wall work) - (dissipation) <= wall work. A step that gains
    # clearly more energy than the walls put in is numerically unstable: an unstable run does
    # not go non-finite first, it breaks springs until the walls disconnect, so this is the
    # runtime guard (stable runs stay near -1e-4; 5% past the RK4 bound gives ~0.2).
    work = observables.wall_work(lat.H0, par.vs, step.h, jnp.sum(st.sigma, 0), jnp.sum(sig_pre, 0))
    excess = observables.energy_excess(out.energy, st.energy, work)
    # the curve: at each mark of record_every in strain, and before/after every cut
    crossed = step.crossed
    mark = running & (eps_new >= st.next_mark * rec.record_every)
    n_pts = crossed.astype(jnp.int32) + (crossed | mark).astype(jnp.int32)
    lanes = jnp.arange(crossed.shape[0])
    i_pre = jnp.where(crossed, st.n_curve, spec.max_curve)
    i_post = jnp.where(crossed | mark, st.n_curve + crossed, spec.max_curve)
    curve = st.curve.at[:, i_pre, lanes].set(_curve_point(eps_new, sig_pre), mode="drop")
    curve = curve.at[:, i_post, lanes].set(_curve_point(eps_new, sig_post), mode="drop")
    snap_u, snap_alive, snap_at, snap_taken = _snapshots(spec, rec, st, step, cuts)
    return Observed(
        E_s=E_s, sigma_max=jnp.where(higher, mean_pre, st.sigma_max), eps_max=jnp.where(higher, eps_new, st.eps_max),
        excess=excess, energy_excess=jnp.where(running, jnp.maximum(st.energy_excess, excess), st.energy_excess),
        next_mark=jnp.where(mark, jnp.floor(eps_new / rec.record_every).astype(jnp.int32) + 1, st.next_mark),
        curve=curve, n_curve=jnp.minimum(st.n_curve + n_pts, spec.max_curve),
        curve_full=running & (st.n_curve + n_pts > spec.max_curve),
        snap_u=snap_u, snap_alive=snap_alive, snap_at=snap_at, snap_taken=snap_taken)


def _snapshots(spec: RunSpec, rec: Recording, st: LaneState, step: Step, cuts: Cuts):
    """(snap_u, snap_alive, snap_at, snap_taken) after the step: the positions and alive mask
    of each lane at the first step whose strain (or mean stress after the cut) reaches a
    pending target."""
    if not spec.n_snapshots:
        return st.snap_u, st.snap_alive, st.snap_at, st.snap_taken
    mean_post = jnp.mean(cuts.sigma, 0)
    eps_new = step.eps_new
    value = jnp.where(rec.snap_is_stress[:, None], mean_post[None], eps_new[None])
    trig = step.running[None] & ~st.snap_taken & (value >= rec.snap_target[:, None])

    def snap(args):
        su, sa, sat = args
        at = lambda x: trig.reshape(trig.shape[:1] + (1,) * (x.ndim - 2) + trig.shape[1:])  # noqa: E731
        su = jnp.where(at(su), step.out.u[None], su)
        sa = jnp.where(at(sa), (cuts.k > 0)[None], sa)
        sat = jnp.where(trig[None], jnp.stack([jnp.broadcast_to(eps_new, trig.shape),
                                               jnp.broadcast_to(mean_post, trig.shape)]), sat)
        return su, sa, sat

    snap_u, snap_alive, snap_at = jax.lax.cond(jnp.any(trig), snap, lambda a: a,
                                               (st.snap_u, st.snap_alive, st.snap_at))
    return snap_u, snap_alive, snap_at, st.snap_taken | trig


def stop(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, step: Step, cuts: Cuts, obs: Observed):
    """Phase 5, *stop*: each lane's status after the step, the first stop rule of
    :data:`jaxfrac.engine.contract.STOP_ORDER` that holds (lanes not running keep theirs)."""
    running_in, running = st.status == RUNNING, step.running
    unstable = running & ((step.out.nonfinite > 0) | (obs.excess > rec.energy_tol))
    collapsed = spec.step.solver.collapsed(step.h_next, H_COLLAPSE * par.dt, running_in)
    status = stop_status(unstable=unstable, step_collapsed=collapsed, too_many_cuts_at_once=cuts.too_many,
                         break_buffer_full=cuts.overflow, curve_buffer_full=obs.curve_full,
                         disconnected=cuts.disconnected, max_strain=running & (step.eps_new >= par.max_strain))
    return jnp.where(running_in, status, st.status).astype(jnp.int32)


def step_lanes(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, rule=None) -> LaneState:
    """One step of every running lane, as the five phases (the C engine runs the same phases,
    with the same names, in ``csrc/kernel.cc``): advance -> locate -> cut -> observe -> stop.
    An adaptive method's lane whose trial step is rejected stays where it is, with a shorter
    next step. ``rule``: the located crossing's rule (see :func:`locate`)."""
    running_in = st.status == RUNNING
    trial = advance(spec, par, st, running_in)
    step = locate(spec, rec, par, st, trial, rule)
    cuts = cut(spec, par, st, step)
    obs = observe(spec, rec, par, st, step, cuts)
    status = stop(spec, rec, par, st, step, cuts, obs)
    running = step.running
    keep = lambda new, old: jnp.where(running, new, old)  # noqa: E731
    return LaneState(
        u=keep(step.out.u, st.u), v=keep(cuts.v, st.v), k=cuts.k,
        n_full=step.n_full, n_redo=step.n_redo, t_part=step.t_part, sigma=keep(cuts.sigma, st.sigma),
        energy=keep(cuts.energy, st.energy), sigma_max=obs.sigma_max, eps_max=obs.eps_max, E_s=obs.E_s,
        E_r=st.E_r + cuts.released, energy_excess=obs.energy_excess, h=jnp.where(running_in, step.h_next, st.h),
        rho=st.rho, n_evals=st.n_evals + step.evals + 2 * step.crossed.astype(jnp.int32),
        n_reject=st.n_reject + (running_in & ~running).astype(jnp.int32), n_cut=cuts.n_cut,
        next_mark=obs.next_mark, status=status, parent=cuts.parent, rank=cuts.rank, curve=obs.curve,
        n_curve=obs.n_curve, breaks=cuts.breaks, break_spring=cuts.break_spring, snap_u=obs.snap_u,
        snap_alive=obs.snap_alive, snap_at=obs.snap_at, snap_taken=obs.snap_taken,
    )


def run_lanes(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, max_steps,
              stop_on_finish=False):
    """Step until no lane runs, ``max_steps`` iterations passed, or (``stop_on_finish``) a lane
    that was running at entry has finished. Returns (state, iterations)."""
    if spec.engine == "c":
        return run_lanes_c(spec, rec, par, st, max_steps, stop_on_finish)
    running0 = st.status == RUNNING

    def cond(c):
        s, i = c
        running = s.status == RUNNING
        finished = jnp.any(running0 & ~running)
        return jnp.any(running) & (i < max_steps) & ~(stop_on_finish & finished)

    def body(c):
        s, i = c
        return step_lanes(spec, rec, par, s), i + 1

    return jax.lax.while_loop(cond, body, (st, jnp.int32(0)))
