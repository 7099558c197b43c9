"""The run: lane state, one time step with crossing-time refinement and cutting, the loop.

A *lane* holds one sample; a batch of B lanes (on the C kernel B a multiple of its 8 or 4
lanes per group) advances in lock step, every array with the lane axis last. One step of every running lane:

1. trial step of the solver from (u, v) with the full dt;
2. lanes where some alive spring went above threshold redo the step from the same start with
   h = frac * dt, frac the linear-interpolation crossing time of the first such spring (the
   paper's refinement; done under one ``lax.cond`` for the whole batch, so steps without a
   crossing anywhere pay nothing for it);
3. in those lanes the crossing spring is cut, together with any alive spring already above
   threshold at the new time (cut at once, MODEL.md), events are recorded and the dual forest
   is updated; the walls are tested for disconnection;
4. observables: E_s by the trapezoid rule on (eps, sigma), sigma_max, the curve at every
   ``record_every`` of strain and at every break (just before and just after the cut),
   snapshots; stop rules.

Everything here is a pure function of the state; the loop is a ``lax.while_loop``.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _connectivity, _contract, _criteria, _kernels
from ._lattice import Lattice
from ._step import StepSpec, evaluate, trial_step

# Lane status codes (jaxfrac/_contract.py, shared with the C engine).
STATUS_NAMES = dict(enumerate(_contract.STATUS))
(RUNNING, DISCONNECTED, MAX_STRAIN, CURVE_FULL, BREAKS_FULL, UNSTABLE, TOO_MANY_CUTS, IDLE,
 STEP_COLLAPSED) = (
    _contract.code(_contract.STATUS, name) for name in (
        "running", "disconnected", "max_strain", "curve_buffer_full", "break_buffer_full", "unstable",
        "too_many_cuts_at_once", "idle", "step_collapsed"))

#: The bound |lambda| <= 6 k_max / eta on the eigenvalues of the linearised dynamics of this
#: lattice at rest (each particle has at most six springs, whose directions satisfy
#: sum e e^T = 3 I, so the stiffness G^T diag(k) G has lambda_max <= 6 k_max).
LAMBDA_FACTOR = 6.0

#: An adaptive method stops (status "step_collapsed") when its step falls below this fraction
#: of the run's dt.
H_COLLAPSE = 1e-9

CROSSINGS = _contract.CROSSINGS


def spectral_bound(k_max, threshold, criterion: str, reading: str = "half"):
    """rho >= |lambda_max| of the linearised dynamics of a stretched lattice (units k2 / eta):
    6 (k_max + T_max). A spring's Hessian is k e e^T + (T / l)(1 - e e^T); the first term sums
    to at most 6 k_max over the lattice, the second (the geometric stiffness of tension T) to at
    most 6 T_max / l <= 6 T_max, T_max the largest tension below the threshold
    (:func:`jaxfrac._criteria.max_tension`); compressed springs only lower it."""
    return LAMBDA_FACTOR * (k_max + _criteria.max_tension(criterion, k_max, threshold, reading))


def stop_status(**conditions):
    """The stop rule: the code of the first condition in ``_contract.STOP_ORDER`` that holds
    (per lane), else RUNNING. Takes one boolean array per name of STOP_ORDER."""
    if set(conditions) != set(_contract.STOP_ORDER):
        raise TypeError(f"stop_status needs exactly {_contract.STOP_ORDER}")
    order = _contract.STOP_ORDER
    return jnp.select([conditions[name] for name in order],
                      [_contract.code(_contract.STATUS, name) for name in order], RUNNING)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Static configuration of a run (hashable: part of the compiled program).

    max_curve: points in the stress-strain buffer; max_breaks: break events;
    n_snapshots: snapshot slots; max_cuts_at_once: springs cut at one instant (more stops the
    run with TOO_MANY_CUTS). engine: "jax" (the loop below, differentiable) or "c" (the same
    loop inside the C kernel, :func:`run_lanes_c`; forward only).
    """

    step: StepSpec
    max_curve: int
    max_breaks: int
    n_snapshots: int = 0
    max_cuts_at_once: int = 8
    engine: str = "jax"
    crossing: str = "linear"  # "linear": the paper's one redo; "located": to crossing_tol (see _locate)
    crossing_tol: float = 1e-6  # located: |s - thr| <= crossing_tol thr for the cut spring
    crossing_iters: int = 50  # located: at most this many redo steps per crossing

    @property
    def lattice(self) -> Lattice:
        return self.step.lattice

    @functools.cached_property
    def _tables(self):
        lat = self.lattice
        g2c = -np.ones(3 * lat.cols * lat.rows, np.int32)
        g2c[lat.spring_grid_index] = np.arange(lat.n_springs, dtype=np.int32)
        faces = np.zeros((3 * lat.cols * lat.rows, 2), np.int32)
        faces[lat.spring_grid_index] = lat.spring_faces
        alive = lat.springs_to_grid(lat.initial_alive.astype(float))
        parent, rank = _connectivity.initial_forest(lat)
        return dict(grid_to_canon=g2c, grid_faces=faces, initial_alive_grid=alive, parent=parent,
                    rank=rank, depth=_connectivity.forest_depth(lat))


class LaneParams(eqx.Module):
    """Per-lane physical and numerical parameters, each of shape (B,)."""

    dt: jax.Array
    vs: jax.Array
    threshold: jax.Array
    max_strain: jax.Array


class Recording(eqx.Module):
    """What to record, shared by all lanes: curve interval in strain, snapshot triggers.

    snap_target (S,): strain (snap_is_stress False) or mean stress (True) at which the first
    step reaching it saves positions and the alive mask. energy_tol: a step whose energy gain
    beyond the walls' work exceeds this fraction of (U + |W|) marks the run unstable.
    """

    record_every: jax.Array
    snap_target: jax.Array
    snap_is_stress: jax.Array
    energy_tol: jax.Array


class LaneState(eqx.Module):
    """The state of B lanes; every field has the lane axis last."""

    u: jax.Array  # (2, C, n, B) displacements from the reference lattice
    v: jax.Array  # (2, C, n, B) velocities at u
    k: jax.Array  # (3, C, n, B) spring constants, 0 for cut springs (alive = k > 0)
    n_full: jax.Array  # (B,) full steps taken (steps of length dt)
    n_redo: jax.Array  # (B,) other steps: refined (shortened) ones, every step of an adaptive method
    t_part: jax.Array  # (B,) time advanced by refined steps; t = n_full dt + t_part
    sigma: jax.Array  # (2, B) wall stresses now (after any cut)
    energy: jax.Array  # (B,) elastic energy now
    sigma_max: jax.Array  # (B,)
    eps_max: jax.Array  # (B,)
    E_s: jax.Array  # (B,)
    E_r: jax.Array  # (B,)
    energy_excess: jax.Array  # (B,) max over steps of (dU - W) / (U + |W|) (see step)
    h: jax.Array  # (B,) adaptive methods: the next step to try (fixed-step methods: dt)
    rho: jax.Array  # (B,) spectral-radius bound of the lane (spectral_bound)
    n_evals: jax.Array  # (B,) force evaluations (lattice sweeps) done
    n_reject: jax.Array  # (B,) adaptive methods: steps rejected by the error control
    n_cut: jax.Array  # (B,)
    next_mark: jax.Array  # (B,) next curve mark (in units of record_every)
    status: jax.Array  # (B,)
    parent: jax.Array  # (m, B) dual forest
    rank: jax.Array  # (m, B)
    curve: jax.Array  # (3, P, B): eps, sigma_left, sigma_right
    n_curve: jax.Array  # (B,)
    breaks: jax.Array  # (4, M, B): time, eps, sigma (mean, before the cut), energy released
    break_spring: jax.Array  # (M, B) canonical spring index
    snap_u: jax.Array  # (S, 2, C, n, B)
    snap_alive: jax.Array  # (S, 3, C, n, B) bool
    snap_at: jax.Array  # (2, S, B): eps and mean sigma when taken
    snap_taken: jax.Array  # (S, B) bool

    def time(self, params: LaneParams):
        return self.n_full * params.dt + self.t_part


def strain(t, vs, lattice: Lattice):
    """eps = (|X_r - X_l| - W0) / W0 with the walls moving out at vs each."""
    return 2.0 * vs * t / lattice.W0


def _by_name(table: tuple[str, ...], **rows):
    """Stack per-lane rows in the order of one of ``_contract``'s row tables."""
    return jnp.stack([rows[name] for name in table])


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
    C, n = lat.shape
    k = k_grid * jnp.asarray(tab["initial_alive_grid"], dtype)[..., None]
    u = jnp.zeros((2, C, n, B), dtype)
    ev = evaluate(spec.step, u, k, params.vs, active)
    zf = lambda *s: jnp.zeros(s + (B,), dtype)  # noqa: E731
    zi = lambda *s: jnp.zeros(s + (B,), jnp.int32)  # noqa: E731
    curve = zf(len(_contract.CURVE_ROWS), spec.max_curve).at[:, 0].set(_curve_point(zf(), ev.sigma))
    S = spec.n_snapshots
    k_max = jnp.max(k.reshape(-1, B), axis=0)
    rho = spectral_bound(k_max, params.threshold, spec.step.criterion, spec.step.energy_reading)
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
        snap_u=zf(S, 2, C, n), snap_alive=jnp.zeros((S, 3, C, n, B), bool),
        snap_at=jnp.full((2, S, B), jnp.nan, dtype), snap_taken=jnp.zeros((S, B), bool),
    )


def _cut(spec: RunSpec, s, k, parent, rank, target, crossed, thr, n_cut, breaks, break_spring,
         t, eps, sigma_pre):
    """Cut, in the crossed lanes, the crossing spring and every alive spring above threshold.

    s, k: (3, C, n, B) criterion quantities before the cut and spring constants. One event per
    cut spring is recorded (ascending grid = canonical order) and the dual forest updated.
    Written for the lane-last layout directly (no vmap, so XLA keeps the buffers in place).
    """
    tab = spec._tables
    shape = k.shape
    G, B = s.size // shape[-1], shape[-1]
    lanes = jnp.arange(B)
    s2, k2 = s.reshape(G, B), k.reshape(G, B)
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
    return (k, parent, rank, n_new, jnp.sum(released, 0), breaks, break_spring, disconnected,
            overflow, too_many)


def stages_for(solver, h, rho):
    """(stages, h) of an adaptive method's next step: the fewest stages whose stability
    interval covers margin h rho, h first shortened to h_max and to what ``max_stages`` stages
    cover."""
    limits = jnp.asarray(solver.table()[:, 0, 2], h.dtype)  # limits[s]: s-stage interval (0 for s < 2)
    h = jnp.minimum(jnp.minimum(h, solver.h_max), limits[-1] / (solver.margin * rho))
    need = (solver.margin * h) * rho
    s = jnp.searchsorted(limits[2:], need, side="left").astype(jnp.int32) + 2
    return jnp.clip(s, 2, solver.max_stages), h


def _stepper(spec: RunSpec, st: LaneState, par: LaneParams):
    """step(h, active) -> (StepOut, evaluations): a solver step of every lane from the state."""
    sol = spec.step.solver

    def step(h, active):
        if sol.adaptive:
            stages, _ = stages_for(sol, jnp.where(active, h, 0.0), st.rho)
            stages = jnp.where(active, stages, 2)
            rk4 = active & sol.uses_rk4(h, st.rho)  # a hybrid's RK4(3) step: "stages" 0, 4 evaluations
            o = trial_step(spec.step, st.u, st.v, st.k, jnp.where(active, h, 0.0), par.vs, par.threshold,
                           active, jnp.where(rk4, 0, stages))
            return o, jnp.where(rk4, 4, stages)
        o = trial_step(spec.step, st.u, st.v, st.k, jnp.where(active, h, 0.0), par.vs, par.threshold, active)
        return o, jnp.full(h.shape, sol.stages, jnp.int32)

    return step


def _quantities(spec: RunSpec, u, k):
    """s of every spring of every lane at positions u (2, C, n, B), flattened to (3 C n, B)."""
    lengths = jax.vmap(lambda x: _kernels.spring_lengths(x, spec.lattice), -1, -1)(u)
    B = u.shape[-1]
    return _criteria.quantity(spec.step.criterion, k, lengths, spec.step.energy_reading).reshape(-1, B)


def _pick(s, target):
    """s[target] per lane (s (G, B), target (B,) grid indices)."""
    return s[jnp.maximum(target, 0), jnp.arange(s.shape[-1])]


def _locate(spec: RunSpec, st: LaneState, par: LaneParams, step, crossed, h_try, trial):
    """The crossing of each crossed lane located to ``crossing_tol``: regula falsi (Illinois)
    on g(h) = s_a(h) - thr for the first crossing spring a, by redo steps from the same
    start; the first iterate is the paper's linear interpolation. If a redo step finds another
    spring crossing first, it becomes the target and the bracket restarts from [0, h].
    Returns (StepOut at the located time, its h, the target, evaluations)."""
    thr = par.threshold
    tol = spec.crossing_tol * thr
    s0 = _quantities(spec, st.u, st.k)  # at the step's start: the same for every redo
    a = trial.arg
    init = dict(it=jnp.int32(0), a=a, h_lo=jnp.zeros_like(h_try), g_lo=_pick(s0, a) - thr, h_hi=h_try,
                g_hi=_pick(_quantities(spec, trial.u, st.k), a) - thr, side=jnp.zeros_like(a),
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
        g = _pick(s1, c["a"]) - thr
        switch = live & (o.n_cross > 0) & (o.arg != c["a"])
        a_new = jnp.where(switch, o.arg, c["a"])
        hi = live & ~switch & (g > 0)
        lo = live & ~switch & (g <= 0)
        # Illinois: a side kept twice in a row has its g halved, so the bracket shrinks from both ends
        g_lo_n = jnp.where(lo, g, jnp.where(hi & (c["side"] == 1), 0.5 * g_lo, g_lo))
        g_hi_n = jnp.where(hi, g, jnp.where(lo & (c["side"] == -1), 0.5 * g_hi, g_hi))
        done = c["done"] | (live & ~switch & (jnp.abs(g) <= tol))
        return dict(
            it=c["it"] + 1, a=a_new,
            h_lo=jnp.where(switch, 0.0, jnp.where(lo, h, h_lo)),
            g_lo=jnp.where(switch, _pick(s0, a_new) - thr, g_lo_n),
            h_hi=jnp.where(switch | hi, h, h_hi),
            g_hi=jnp.where(switch, _pick(s1, a_new) - thr, g_hi_n),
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


def _advance(spec: RunSpec, par: LaneParams, st: LaneState, running):
    """The trial step and the location of a crossing: (out, h, crossed, target, accepted,
    evaluations, next h). ``accepted``: the step advances the lane (always, for fixed steps)."""
    sol = spec.step.solver
    dt = par.dt
    step = _stepper(spec, st, par)
    if sol.adaptive:  # step sizes are decisions, held fixed under differentiation (C engine alike)
        _, h_try = stages_for(sol, st.h, st.rho)
        h_full = jnp.where(running, jax.lax.stop_gradient(h_try), 0.0)
    else:
        h_full = jnp.where(running, dt, 0.0)
    trial, evals = step(h_full, running)
    evals = jnp.where(running, evals, 0)
    if sol.adaptive:
        finite = (trial.nonfinite == 0) & jnp.isfinite(trial.err)
        accepted = running & finite & (trial.err <= 1.0)
        e = jnp.where(finite, trial.err, 1.0)
        # the error's order: h^3 for RKC2's estimate, h^4 for a hybrid's RK4(3) step
        grow = jnp.where(sol.uses_rk4(h_full, st.rho), e ** (-1.0 / 4.0), e ** (-1.0 / 3.0))
        fac = jnp.clip(0.8 * grow, 0.2, sol.facmax)
        h_next = jax.lax.stop_gradient(h_full * jnp.where(finite, fac, 0.2))
    else:
        accepted, h_next = running, st.h
    crossed = accepted & (trial.n_cross > 0)
    if spec.crossing == "linear":
        h = jnp.where(crossed, trial.frac * h_full, h_full)
        out, ev = _redo(step, crossed, h, trial, evals)
        target = trial.arg
    else:
        def locate(_):
            o, hh, a, ev = _locate(spec, st, par, step, crossed, h_full, trial)
            return o, jnp.where(crossed, hh, h_full), a, ev

        out, h, target, ev = jax.lax.cond(
            jnp.any(crossed), locate, lambda _: (trial, h_full, trial.arg, jnp.zeros_like(evals)), None)
    if sol.adaptive:  # after a cut the next step starts again from at most dt
        h_next = jax.lax.stop_gradient(jnp.where(crossed, jnp.minimum(h_next, dt), h_next))
    return out, h, crossed, target, accepted, evals + ev, h_next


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


def step_lanes(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState) -> LaneState:
    """Advance every running lane by one (possibly refined) step; an adaptive method's lane
    whose trial step is rejected stays where it is, with a shorter next step."""
    lat = spec.lattice
    adaptive = spec.step.solver.adaptive
    running_in = st.status == RUNNING
    dt = par.dt
    out, h, crossed, target, accepted, evals, h_next = _advance(spec, par, st, running_in)
    running = accepted  # the lanes that advance (all running lanes, for a fixed step)
    if adaptive and spec.n_snapshots:
        out, h, evals = _land_on_snapshots(spec, rec, par, st, out, h, crossed, running, evals)

    if adaptive:
        n_full = st.n_full
        n_redo = st.n_redo + running.astype(jnp.int32)
        t_part = st.t_part + jnp.where(running, h, 0.0)
    else:
        n_full = st.n_full + (running & ~crossed).astype(jnp.int32)
        n_redo = st.n_redo + crossed.astype(jnp.int32)
        t_part = st.t_part + jnp.where(crossed, h, 0.0)
    t_old = st.time(par)
    t_new = n_full * dt + t_part
    eps_old, eps_new = strain(t_old, par.vs, lat), strain(t_new, par.vs, lat)
    sig_pre = out.sigma
    mean_pre = jnp.mean(sig_pre, 0)

    # ---- cuts (only when some lane crossed)
    def cut_all(_):
        ev = evaluate(spec.step, out.u, st.k, par.vs, crossed)
        res = _cut(spec, ev.s, st.k, st.parent, st.rank, target, crossed, par.threshold, st.n_cut,
                   st.breaks, st.break_spring, t_new, eps_new, mean_pre)
        k, parent, rank, n_cut, released, breaks, break_spring, disc, overflow, too_many = res
        post = evaluate(spec.step, out.u, k, par.vs, crossed)
        return (k, parent, rank, n_cut, released, breaks, break_spring, disc, overflow, too_many,
                jnp.where(crossed, post.v, out.v), jnp.where(crossed, post.sigma, sig_pre),
                jnp.where(crossed, post.energy, out.energy))

    def no_cut(_):
        f = jnp.zeros_like(crossed)
        return (st.k, st.parent, st.rank, st.n_cut, jnp.zeros_like(st.E_r), st.breaks,
                st.break_spring, f, f, f, out.v, sig_pre, out.energy)

    (k, parent, rank, n_cut, released, breaks, break_spring, disc, overflow, too_many, v_new,
     sig_post, energy_post) = jax.lax.cond(jnp.any(crossed), cut_all, no_cut, None)

    # ---- observables
    mean_old = jnp.mean(st.sigma, 0)
    E_s = st.E_s + jnp.where(running, lat.H0 * lat.W0 * 0.5 * (mean_old + mean_pre) * (eps_new - eps_old), 0.0)
    higher = running & (mean_pre > st.sigma_max)
    sigma_max = jnp.where(higher, mean_pre, st.sigma_max)
    eps_max = jnp.where(higher, eps_new, st.eps_max)
    # Gradient flow: U(t+h) - U(t) = (wall work) - (dissipation) <= wall work. A step that gains
    # clearly more energy than the walls put in is numerically unstable: an unstable run does
    # not go non-finite first, it breaks springs until the walls disconnect, so this is the
    # runtime guard (stable runs stay near -1e-4; 5% past the RK4 bound gives ~0.2).
    work = lat.H0 * par.vs * h * 0.5 * (jnp.sum(st.sigma, 0) + jnp.sum(sig_pre, 0))
    excess = (out.energy - st.energy - work) / (st.energy + jnp.abs(work) + 1e-300)
    energy_excess = jnp.where(running, jnp.maximum(st.energy_excess, excess), st.energy_excess)

    # ---- curve: at each mark of record_every in strain, and before/after every cut
    mark = running & (eps_new >= st.next_mark * rec.record_every)
    next_mark = jnp.where(mark, jnp.floor(eps_new / rec.record_every).astype(jnp.int32) + 1, st.next_mark)
    n_pts = crossed.astype(jnp.int32) + (crossed | mark).astype(jnp.int32)
    curve_full = running & (st.n_curve + n_pts > spec.max_curve)

    lanes = jnp.arange(crossed.shape[0])
    i_pre = jnp.where(crossed, st.n_curve, spec.max_curve)
    i_post = jnp.where(crossed | mark, st.n_curve + crossed, spec.max_curve)
    curve = st.curve.at[:, i_pre, lanes].set(_curve_point(eps_new, sig_pre), mode="drop")
    curve = curve.at[:, i_post, lanes].set(_curve_point(eps_new, sig_post), mode="drop")
    n_curve = jnp.minimum(st.n_curve + n_pts, spec.max_curve)

    # ---- snapshots
    mean_post = jnp.mean(sig_post, 0)
    if spec.n_snapshots:
        value = jnp.where(rec.snap_is_stress[:, None], mean_post[None], eps_new[None])
        trig = running[None] & ~st.snap_taken & (value >= rec.snap_target[:, None])

        def snap(args):
            su, sa, sat = args
            t5 = trig[:, None, None, None, :]
            su = jnp.where(t5, out.u[None], su)
            sa = jnp.where(t5, (k > 0)[None], sa)
            sat = jnp.where(trig[None], jnp.stack([jnp.broadcast_to(eps_new, trig.shape),
                                                   jnp.broadcast_to(mean_post, trig.shape)]), sat)
            return su, sa, sat

        snap_u, snap_alive, snap_at = jax.lax.cond(jnp.any(trig), snap, lambda a: a,
                                                   (st.snap_u, st.snap_alive, st.snap_at))
        snap_taken = st.snap_taken | trig
    else:
        snap_u, snap_alive, snap_at, snap_taken = st.snap_u, st.snap_alive, st.snap_at, st.snap_taken

    # ---- stop rules (first matching wins)
    unstable = running & ((out.nonfinite > 0) | (excess > rec.energy_tol))
    collapsed = running_in & (h_next < H_COLLAPSE * dt) if adaptive else jnp.zeros_like(running)
    status = stop_status(unstable=unstable, step_collapsed=collapsed, too_many_cuts_at_once=too_many,
                         break_buffer_full=overflow, curve_buffer_full=curve_full, disconnected=disc,
                         max_strain=running & (eps_new >= par.max_strain))
    status = jnp.where(running_in, status, st.status).astype(jnp.int32)
    keep = lambda new, old: jnp.where(running, new, old)  # noqa: E731
    return LaneState(
        u=jnp.where(running, out.u, st.u), v=jnp.where(running, v_new, st.v), k=k,
        n_full=n_full, n_redo=n_redo, t_part=t_part, sigma=keep(sig_post, st.sigma),
        energy=keep(energy_post, st.energy), sigma_max=sigma_max, eps_max=eps_max, E_s=E_s,
        E_r=st.E_r + released, energy_excess=energy_excess, h=jnp.where(running_in, h_next, st.h), rho=st.rho,
        n_evals=st.n_evals + evals + 2 * crossed.astype(jnp.int32),
        n_reject=st.n_reject + (running_in & ~running).astype(jnp.int32), n_cut=n_cut, next_mark=next_mark,
        status=status, parent=parent, rank=rank, curve=curve, n_curve=n_curve, breaks=breaks,
        break_spring=break_spring, snap_u=snap_u, snap_alive=snap_alive, snap_at=snap_at,
        snap_taken=snap_taken,
    )


def run_lanes(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, max_steps,
              stop_on_finish=False):
    """Step until no lane runs, ``max_steps`` iterations passed, or (``stop_on_finish``) a lane
    that was running at entry has finished. Returns (state, iterations)."""
    if spec.engine == "c":
        from ._engine_c import run_lanes_c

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
