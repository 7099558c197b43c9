"""diffrax solvers between break events: a third run loop, host-driven, for the same Result.

The model is the engines' (the same pure-JAX forces, :func:`jaxfrac.physics.forces.evaluate`:
the lattice's stencil or a network's edge list); the numerics are not. Each interval between
cuts is one ``diffrax.diffeqsolve`` of du/dt = v(u)
(with the walls' work dE_s/dt = 2 H0 v_s sigma(u) as a second component, so E_s is integrated
by the solver, not by the trapezoid rule on steps) that stops at the event
max_alive s(u) = threshold, located by bisection on the solver's dense output over the step
that crossed (to 1e-12 thr and 1e-12 in time: ``crossing`` and ``crossing_tol`` do not apply;
Newton's method from the step's end, diffrax's usual choice, failed to converge on stiff
lattices, k >= 30, where the interpolant's rounding noise exceeds its tolerance). At the event the crossing spring
and every alive spring above the threshold are cut (MODEL.md), E_r and the break events are
recorded, the walls' connectivity is tested on the dual forest, and the next solve starts
from there with the first step ``dt``. What the engines record, this loop records too, so a
:class:`jaxfrac.Result` (and its HDF5 file) has the same fields and meaning:

* the stress-strain curve at every ``record_every`` of strain, from the dense output at the
  exact mark (the engines: at the first step past it), and just before and after every cut;
* sigma_max over the accepted steps and the events, refined between steps by the vertex of
  the parabola through the best step and its neighbours;
* snapshots at strain targets from the dense output at the exact strain; at stress targets at
  the first accepted step (or event) whose mean stress reaches the target, by a second solve
  of that interval up to that step;
* n_steps (accepted, all intervals; n_redo equals it, as for every adaptive step), n_reject,
  n_evals: per step tried, the solver's stages and the two evaluations diffrax makes at every
  step's end (the event's condition and the saved step's stress and energy), the same for
  rejected steps; neither the event's bisection nor Kvaerno5's Newton iterations and
  Jacobians are counted;
* the engines' runtime guard, per accepted step: energy_excess is the largest
  (dU - dE_s) / (U + |dE_s|) (dE_s, the walls' work, integrated by the solver), and a run
  past ``energy_tol`` stops with status "unstable" (an explicit method past its stability
  holds its error estimate down while its solution oscillates).

Solvers: :class:`Tsit5` (explicit, PID step control) and :class:`Kvaerno5` (implicit, ESDIRK,
its chord-Newton iterations solving with a dense lineax LU of the Jacobian: fine for small
lattices, 2 N = 5050 unknowns at 51 x 50; a matrix-free GMRES did not trace through diffrax's
event root find here). Select them like the engines' methods: ``simulate(k, solver="tsit5")``,
``run_ensemble(k, solver=jaxfrac.Tsit5(rtol=1e-10))``, ``jaxfrac run --solver tsit5``. This
path checks the engines' accuracy with another integrator and step control and shows where
implicit methods stand for this scene (benchmarks/NOTES.md 30); it is host-driven (one compiled
solve per interval, float64 only, no jit / jvp / vmap over it, no sensitivities) and much
slower than the engines.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from ..physics import connectivity as _connectivity
from ..physics import criteria as _criteria
from . import hosted as _hosted
from ..physics import forces as _kernels
from ..physics import observables
from ..methods.base import register
from .results import empty_sample
from ..physics.lattice import Lattice
from .state import (BREAKS_FULL, CURVE_FULL, DISCONNECTED, MAX_STRAIN, STEP_COLLAPSED, TOO_MANY_CUTS, snapshot_order,
                     UNSTABLE)

#: The event's location: |threshold - max_alive s| and the bracket in time below this (x thr
#: and in time units).
EVENT_TOL = 1e-12


class DiffraxMethod(_hosted.HostMethod):
    """A diffrax solver with a PID step-size controller between break events (see the module
    docstring). rtol / atol (None: equal to rtol): the controller's tolerances (lengths in
    l0); max_steps: the most steps of one solve between two cuts."""

    name: ClassVar[str]
    networks: ClassVar[bool] = True  # any geometry (forces.evaluate), but a network's own thresholds
    stages: ClassVar[int]  # force evaluations per step (for n_evals)
    adaptive: ClassVar[bool] = True
    rtol: float = eqx.field(static=True, default=1e-9)
    atol: float | None = eqx.field(static=True, default=None)
    max_steps: int = eqx.field(static=True, default=1_000_000)

    def __check_init__(self):
        if not (self.rtol > 0 and (self.atol is None or self.atol > 0)):
            raise ValueError(f"{self.name} needs rtol > 0 and atol > 0, got rtol={self.rtol!r}, atol={self.atol!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 16):
            raise ValueError(f"{self.name} max_steps must be an integer >= 16, got {self.max_steps!r}")

    @property
    def tolerances(self) -> tuple[float, float]:
        return float(self.rtol), float(self.rtol if self.atol is None else self.atol)

    def diffrax_solver(self):
        raise NotImplementedError

    def run_sample(self, k_springs, lattice, opts, report=None, stop=None):
        return run_sample(k_springs, lattice, opts, self, report, stop)


@register
class Tsit5(DiffraxMethod):
    """diffrax's Tsit5: explicit Runge-Kutta 5(4) (Tsitouras), 6 evaluations per step."""

    name: ClassVar[str] = "tsit5"
    stages: ClassVar[int] = 6

    def diffrax_solver(self):
        import diffrax

        return diffrax.Tsit5()


@register
class Kvaerno5(DiffraxMethod):
    """diffrax's Kvaerno5: implicit ESDIRK 5(4), its stages solved by chord Newton iterations
    with a dense LU of the Jacobian (lineax); 7 stages per step."""

    name: ClassVar[str] = "kvaerno5"
    stages: ClassVar[int] = 7

    def diffrax_solver(self):
        import diffrax
        import lineax

        rtol, atol = self.tolerances
        return diffrax.Kvaerno5(root_finder=diffrax.VeryChord(rtol=rtol, atol=atol, linear_solver=lineax.LU()))


#: The diffrax methods' names (``solver="tsit5"`` etc.).
SOLVERS = tuple(cls.name for cls in (Tsit5, Kvaerno5))


class _Setup(eqx.Module):
    """What one sample's solves share (static: part of the compiled program)."""

    lattice: Lattice = eqx.field(static=True)
    method: DiffraxMethod = eqx.field(static=True)
    walls: str = eqx.field(static=True)
    criterion: str = eqx.field(static=True)
    reading: str = eqx.field(static=True)

    def evaluate(self, u, k, vs):
        # any geometry: the lattice's stencil or a network's edge list (forces.evaluate)
        return _kernels.evaluate(self.lattice, u, k, vs, walls=self.walls, criterion=self.criterion,
                                 energy_reading=self.reading)


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(setup: _Setup, u, k, vs):
    """The lattice at u (velocity, s, wall stresses, energy), compiled: the host loop's
    evaluations outside the solves (the start, after each cut, at snapshots)."""
    return setup.evaluate(u, k, vs)


@functools.partial(jax.jit, static_argnames=("setup", "event"))
def _solve(setup: _Setup, u0, E_s0, t0, t1, dt0, k, vs, thr, t_marks, t_snaps, stress_targets, *, event: bool = True):
    """One solve from (u0, E_s0) at t0 until the first crossing (or t1).

    Returns a dict: t_end, u_end, E_s_end, and the wall stresses and criterion values there;
    the largest mean wall stress over the accepted steps (refined between steps) and its time;
    for each of ``stress_targets`` the first accepted step's time and mean stress at or above
    it (inf if none); the wall stresses at the mark times ``t_marks`` and the positions at
    ``t_snaps`` (inf past the end); the largest energy excess of a step; the solver's counts
    and result. ``event``: stop at the first crossing (else run to t1)."""
    import diffrax
    import optimistix as optx

    rtol, atol = setup.method.tolerances

    def field(t, y, args):
        u, _ = y
        ev = setup.evaluate(u, k, vs)
        return ev.velocity, 2.0 * setup.lattice.H0 * vs * jnp.mean(ev.sigma)

    def cond(t, y, args, **kw):
        s = setup.evaluate(y[0], k, vs).s
        return thr - jnp.max(jnp.where(k > 0, s, -jnp.inf))

    def at_step(t, y, args):  # per accepted step: time, mean wall stress, elastic energy, E_s
        ev = setup.evaluate(y[0], k, vs)
        return t, jnp.mean(ev.sigma), ev.energy, y[1]

    subs = (diffrax.SubSaveAt(steps=True, fn=at_step),
            diffrax.SubSaveAt(ts=t_marks, fn=lambda t, y, a: setup.evaluate(y[0], k, vs).sigma),
            diffrax.SubSaveAt(ts=t_snaps, fn=lambda t, y, a: y[0]),
            diffrax.SubSaveAt(t1=True))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), setup.method.diffrax_solver(), t0, t1, dt0, (u0, E_s0),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.2, icoeff=0.4),
        # bracketed: the condition is > 0 at the step's start and <= 0 at its end (flip)
        event=diffrax.Event(cond, optx.Bisection(rtol=1e-14, atol=EVENT_TOL * thr, flip=True)) if event else None,
        saveat=diffrax.SaveAt(subs=subs), max_steps=setup.method.max_steps, throw=False)
    (ts_steps, sig_steps, U_steps, Es_steps), sig_marks, u_snaps, final = sol.ys
    t_end = sol.ts[3][-1]
    valid = jnp.isfinite(ts_steps)
    sig_steps = jnp.where(valid, sig_steps, -jnp.inf)
    # the engines' runtime guard: a gradient flow's energy falls by the dissipation, so a step
    # whose energy rises by more than the walls' work (the change of E_s) is unstable
    U_prev = jnp.concatenate([setup.evaluate(u0, k, vs).energy[None], U_steps[:-1]])
    work = Es_steps - jnp.concatenate([jnp.asarray(E_s0)[None], Es_steps[:-1]])
    excess = observables.energy_excess(U_steps, U_prev, work)
    energy_excess = jnp.max(jnp.where(valid & jnp.isfinite(excess), excess, -jnp.inf))
    reach = valid[None] & (sig_steps[None] >= stress_targets[:, None])  # (targets, steps)
    first = jnp.argmax(reach, axis=1)
    t_hit = jnp.where(jnp.any(reach, axis=1), ts_steps[first], jnp.inf)
    i = jnp.argmax(sig_steps)
    # a smooth maximum between accepted steps: the vertex of the parabola through the best
    # step and its neighbours (the steps sample it only to O(h^2) in sigma)
    im, ip = jnp.maximum(i - 1, 0), jnp.minimum(i + 1, ts_steps.shape[0] - 1)
    t3 = jnp.stack([ts_steps[im], ts_steps[i], ts_steps[ip]])
    s3 = jnp.stack([sig_steps[im], sig_steps[i], sig_steps[ip]])
    interior = (im < i) & (ip > i) & jnp.all(jnp.isfinite(s3)) & jnp.all(jnp.isfinite(t3))
    d1, d2 = t3[1] - t3[0], t3[2] - t3[1]
    a = ((s3[2] - s3[1]) / jnp.where(interior, d2, 1.0) - (s3[1] - s3[0]) / jnp.where(interior, d1, 1.0)) / \
        jnp.where(interior, d1 + d2, 1.0)
    b = (s3[1] - s3[0]) / jnp.where(interior, d1, 1.0) + a * d1  # slope at t3[1]
    shift = jnp.where(interior & (a < 0), jnp.clip(-b / (2 * jnp.where(a < 0, a, -1.0)), -d1, d2), 0.0)
    peak = jnp.where(interior & (a < 0), s3[1] + b * shift + a * shift**2, s3[1])
    n_acc = sol.stats["num_accepted_steps"]
    end = setup.evaluate(final[0][-1], k, vs)  # the state reached (before any cut)
    ok = (sol.result == diffrax.RESULTS.successful) | (sol.result == diffrax.RESULTS.event_occurred)
    return dict(t_end=t_end, u_end=final[0][-1], E_s_end=final[1][-1], peak=peak, t_peak=ts_steps[i] + shift,
                t_hit=t_hit, sig_hit=sig_steps[first], sig_marks=sig_marks, u_snaps=u_snaps,
                n_accepted=n_acc, n_steps=sol.stats["num_steps"], energy_excess=energy_excess,
                sigma_end=end.sigma, s_end=end.s,
                event=jnp.asarray(False if sol.event_mask is None else sol.event_mask), ok=ok,
                code=sol.result._value)


#: Why a diffrax solve stopped, by its result code (diffrax.RESULTS).
_FAILURES = {1: "max_steps reached between two cuts",
             7: "the break event's root find did not converge (the solution oscillates: a tolerance too loose "
                "for an explicit method on this stiffness)",
             8: "the break event's root find diverged", 10: "the step fell below its minimum"}


def run_sample(k_springs, lattice: Lattice, opts, method: DiffraxMethod, report: Callable | None = None,
               stop: Callable[[], bool] | None = None):
    """One sample to complete fracture on diffrax: (the per-sample fields of a Result as NumPy
    arrays, a reason string for a failed solve or None). ``opts``: a validated
    :class:`jaxfrac.Options`. ``report(eps, n_cut)`` is called after every solve; ``stop()``
    is polled there too, and when it holds the sample is abandoned: (None, None)."""
    if getattr(lattice, "threshold", None) is not None:
        raise InputError(f"solver {method.name!r} does not take a network's own per-spring thresholds; run it on "
                         "an engine method (rk4, rkc) or solver='quasistatic'")
    run = _Sample(k_springs, lattice, opts, method)
    while run.status is None:
        if not run.advance():
            break
        if report is not None:
            report(run.eps_of(run.t), len(run.breaks))
        if stop is not None and run.status is None and stop():
            return None, None
    return run.fields(), run.reason


class _Sample:
    """One diffrax sample between its solves: the lattice state (``u``, ``alive``, time ``t``,
    the first step ``dt0`` of the next solve), what is recorded so far (curve, breaks,
    snapshots, sigma_max, energies, step counts) and why it ended (``status``, None while it
    runs; ``reason`` for a failed solve). Starts unstrained at t = 0."""

    def __init__(self, k_springs, lattice: Lattice, opts, method: DiffraxMethod):
        lat = self.lat = lattice
        self.opts, self.method = opts, method
        self.k = np.asarray(k_springs, float)
        self.vs, self.thr, self.crit = float(opts.vs), float(opts.threshold_value), opts.criterion
        self.setup = _Setup(lat, method, opts.walls, self.crit, opts.energy_reading)
        self.alive = np.asarray(lat.initial_alive, bool).copy()
        self.t_max = self.t_of(float(opts.max_strain))
        self.P, self.M, self.X = opts.curve_points, int(opts.max_breaks), int(opts.max_cuts_at_once)
        self.re = float(opts.record_every)
        self.K = math.ceil(float(opts.max_strain) / self.re) + 1  # every mark a run can reach, in one buffer

        self.u = jnp.zeros((2,) + tuple(lat.particle_shape))
        sig0 = np.asarray(_evaluate(self.setup, self.u, self.kg(), self.vs).sigma)
        self.t, self.E_s, self.E_r = 0.0, 0.0, 0.0
        self.sigma_max, self.eps_max = float(sig0.mean()), 0.0
        self.curve = [(0.0, sig0[0], sig0[1])]
        self.next_mark = 1
        self.breaks: list[tuple] = []  # (time, eps, sigma before the cut, energy released, spring)
        snaps = snapshot_order(opts)
        S = self.S = len(snaps)
        self.snap_u = np.zeros((S, 2) + tuple(lat.particle_shape))
        self.snap_alive = np.zeros((S, lat.n_springs), bool)
        self.snap_at = np.full((2, S), np.nan)
        self.taken = np.zeros(S, bool)
        self.is_stress = np.array([kind == "stress" for _, kind in snaps], bool)
        self.target = np.array([x for x, _ in snaps], float)
        self.n_acc = self.n_all = self.evals = 0
        self.energy_excess = -np.inf
        self.parent, self.rank = _connectivity.initial_forest(lat)
        self.status, self.reason, self.dt0 = None, None, float(opts.dt)

    def kg(self):
        """The alive springs' constants on the grid."""
        return jnp.asarray(self.lat.springs_to_grid(self.k * self.alive))

    def eps_of(self, t):
        return observables.strain(t, self.vs, self.lat.W0)

    def t_of(self, eps):
        return observables.time_at_strain(eps, self.vs, self.lat.W0)

    def take(self, i, u_snap, eps, sigma, alive_now):
        """Store snapshot i."""
        self.snap_u[i], self.snap_alive[i], self.snap_at[:, i], self.taken[i] = u_snap, alive_now, (eps, sigma), True

    def advance(self) -> bool:
        """One solve to the next break event (or to max_strain) and what follows it: the curve
        marks and snapshots reached, the cut. False if the sample ended in a way that skips
        the report (a failed or unstable solve, too many cuts, the break buffer full)."""
        # the pending marks (those past max_strain, padding, at t_max: read only if reached)
        marks = (self.next_mark + np.arange(self.K)) * self.re
        t_marks = np.minimum(self.t_of(marks), self.t_max)
        # the strain snapshots' exact times and the stress targets (one more entry each:
        # diffrax needs a non-empty ts)
        t_snap = np.clip(np.append(np.where(~self.is_stress & ~self.taken, self.t_of(self.target), self.t_max),
                                   self.t_max), self.t, self.t_max)
        stress = np.append(np.where(self.is_stress & ~self.taken, self.target, np.inf), np.inf)
        o = _solve(self.setup, self.u, jnp.asarray(self.E_s), jnp.asarray(self.t), jnp.asarray(self.t_max),
                   jnp.asarray(self.dt0), self.kg(), jnp.asarray(self.vs), jnp.asarray(self.thr), jnp.asarray(t_marks),
                   jnp.asarray(t_snap), jnp.asarray(stress))
        o = jax.tree.map(np.asarray, o)
        t0_solve, u0_solve = self.t, self.u
        if not self._accept(o):
            return False
        self.t, self.u, self.E_s = float(o["t_end"]), jnp.asarray(o["u_end"]), float(o["E_s_end"])
        self._observe(o, marks, t0_solve, u0_solve)
        if bool(o["event"]):
            if not self._cut(o):
                return False
        else:  # no event: the solve reached t1 = t_max
            self.status = MAX_STRAIN
        if len(self.curve) > self.P:
            self.curve, self.status = self.curve[:self.P], CURVE_FULL
        return True

    def _accept(self, o) -> bool:
        """Count the solve's steps; False (status set) if it failed or went unstable."""
        method, t = self.method, self.t
        self.n_acc += int(o["n_accepted"])
        self.n_all += int(o["n_steps"])
        self.evals += int(o["n_steps"]) * (method.stages + 2)
        self.energy_excess = max(self.energy_excess, float(o["energy_excess"]))
        if not bool(o["ok"]):
            self.status = STEP_COLLAPSED
            why = _FAILURES.get(int(o["code"]), "the step collapsed")
            self.reason = (f"diffrax {method.name} stopped at t = {t:g} (strain {self.eps_of(t):.4g}): {why} (diffrax "
                           f"result code {int(o['code'])}, max_steps = {method.max_steps} per interval)")
            return False
        if self.energy_excess > float(self.opts.energy_tol):  # the guard (check_result says so)
            self.status = UNSTABLE
            self.t, self.u = float(o["t_end"]), jnp.asarray(o["u_end"])
            return False
        if not np.all(np.isfinite(o["u_end"])):
            self.status, self.reason = UNSTABLE, f"diffrax {method.name}: positions went non-finite at t = {t:g}"
            return False
        return True

    def _observe(self, o, marks, t0_solve, u0_solve) -> None:
        """Record what the solve from (t0_solve, u0_solve) reached: curve marks, the stress
        peak, strain snapshots and stress targets (each by a second solve up to it)."""
        t, S, taken, is_stress, target = self.t, self.S, self.taken, self.is_stress, self.target
        # curve marks reached in this solve (the dense output at each mark)
        reached = np.flatnonzero(self.t_of(marks) <= t + 1e-12 * max(t, 1.0))
        for j in reached:
            self.curve.append((float(marks[j]), float(o["sig_marks"][j, 0]), float(o["sig_marks"][j, 1])))
        self.next_mark += len(reached)
        if float(o["peak"]) > self.sigma_max:
            self.sigma_max, self.eps_max = float(o["peak"]), self.eps_of(float(o["t_peak"]))
        for i in np.flatnonzero(~taken & ~is_stress & (self.t_of(target) <= t)):
            s_i = np.asarray(_evaluate(self.setup, jnp.asarray(o["u_snaps"][i]), self.kg(), self.vs).sigma).mean()
            self.take(i, o["u_snaps"][i], target[i], s_i, self.alive.copy())
        # stress targets: the first accepted step that reached it, by a second solve up to it
        for i in np.flatnonzero(~taken & is_stress & np.isfinite(o["t_hit"][:S])):
            t_hit = float(o["t_hit"][i])
            # (one mark and one snapshot time, both at t_hit: nothing else to save)
            r = _solve(self.setup, u0_solve, jnp.asarray(0.0), jnp.asarray(t0_solve), jnp.asarray(t_hit),
                       jnp.asarray(self.dt0), self.kg(), jnp.asarray(self.vs), jnp.asarray(self.thr),
                       jnp.full(1, t_hit), jnp.full(1, t_hit), jnp.full(1, jnp.inf), event=False)
            self.take(i, np.asarray(r["u_end"]), self.eps_of(t_hit), float(o["sig_hit"][i]), self.alive.copy())
        sig_pre = o["sigma_end"]
        if sig_pre.mean() > self.sigma_max:
            self.sigma_max, self.eps_max = float(sig_pre.mean()), self.eps_of(t)

    def _cut(self, o) -> bool:
        """The break event at the solve's end: cut the crossing spring and every alive one
        above threshold (ascending, as the engines), record them, the stress drop and the stress
        targets it reaches; False (status set) if too many cut at once or the buffer is full."""
        lat, t, alive, thr = self.lat, self.t, self.alive, self.thr
        sig_pre = o["sigma_end"]
        s = np.asarray(lat.grid_to_springs(o["s_end"]))
        first = int(np.argmax(np.where(alive, s, -np.inf)))
        cut = np.union1d(np.flatnonzero(alive & (s > thr)), [first])  # ascending, as the engines
        if len(cut) > self.X:
            self.status = TOO_MANY_CUTS
            return False
        if len(self.breaks) + len(cut) > self.M:
            self.status = BREAKS_FULL
            return False
        for e in cut:
            released = float(_criteria.released(self.crit, s[e], self.k[e]))
            self.breaks.append((t, self.eps_of(t), float(sig_pre.mean()), released, int(e)))
            self.E_r += released
            alive[e] = False
            _connectivity.host_union(self.parent, self.rank, *lat.spring_faces[e])
        sig_post = np.asarray(_evaluate(self.setup, self.u, self.kg(), self.vs).sigma)
        self.curve += [(self.eps_of(t), sig_pre[0], sig_pre[1]), (self.eps_of(t), sig_post[0], sig_post[1])]
        for i in np.flatnonzero(~self.taken & self.is_stress & (self.target <= sig_post.mean())):
            self.take(i, np.asarray(self.u), self.eps_of(t), float(sig_post.mean()), alive.copy())
        self.dt0 = float(self.opts.dt)  # the transient after a cut is resolved from dt again
        if _connectivity.host_walls_disconnected(self.parent, lat):
            self.status = DISCONNECTED
        return True

    def fields(self) -> dict:
        """The per-sample fields of the sample's Result (NumPy arrays)."""
        lat, k, S, curve = self.lat, self.k, self.S, self.curve
        fields = empty_sample(lat, k, self.opts, self.P, self.M)
        n = len(self.breaks)
        if n:
            b = np.asarray(self.breaks, float)
            for j, name in enumerate(("break_time", "break_eps", "break_sigma", "break_energy")):
                fields[name][:n] = b[:, j]
            fields["break_spring"][:n] = b[:, 4].astype(np.int32)
        for j, name in enumerate(("curve_eps", "curve_sigma_left", "curve_sigma_right")):
            fields[name][:len(curve)] = np.asarray(curve, float)[:, j]
        if S:
            snap_xy = np.stack([lat.grid_to_particles(lat.grid_xy + self.snap_u[i]) for i in range(S)])
            d = snap_xy[:, lat.spring_ij[:, 1], :] - snap_xy[:, lat.spring_ij[:, 0], :]
            fields.update(snap_xy=snap_xy, snap_alive=self.snap_alive, snap_eps=self.snap_at[0],
                          snap_sigma=self.snap_at[1], snap_taken=self.taken,
                          snap_tension=np.where(self.snap_alive, k[None] * (np.linalg.norm(d, axis=-1) - 1.0), 0.0))
        i32 = np.int32
        fields.update(
            sigma_max=np.float64(self.sigma_max), eps_max=np.float64(self.eps_max), n_cut=i32(n),
            E_s=np.float64(self.E_s), E_r=np.float64(self.E_r), n_steps=i32(self.n_acc), n_redo=i32(self.n_acc),
            n_evals=i32(self.evals + 1), n_reject=i32(self.n_all - self.n_acc), status=i32(self.status),
            t_end=np.float64(self.t), eps_end=np.float64(self.eps_of(self.t)),
            energy_excess=np.float64(self.energy_excess), n_curve=i32(len(curve)), alive=self.alive,
            xy_end=lat.grid_to_particles(lat.grid_xy + np.asarray(self.u)))
        return fields


__all__ = ["Tsit5", "Kvaerno5", "DiffraxMethod", "run_sample", "SOLVERS"]
