"""An independent run loop on diffrax: adaptive solvers between breaks, breaks as events.

The model is the engines' (the same pure-JAX forces, :func:`jaxfrac._kernels.grid_eval`), the
numerics are not: each interval between cuts is one ``diffrax.diffeqsolve`` of
du/dt = v(u) (with the walls' work dE_s/dt = 2 H0 v_s sigma(u) as a second component, so
E_s is integrated by the solver, not by the trapezoid rule on steps) that stops at the event
max_alive s(u) = threshold, located by diffrax's root find on its dense output. At the event
the crossing spring and every alive spring above the threshold are cut (MODEL.md), E_r and the
break events are recorded, the walls' connectivity is tested on the dual forest, and the next
solve starts from there. sigma_max is taken over the solver's accepted steps and the events.

Solvers: ``"tsit5"`` (explicit, PID step control) and ``"kvaerno5"`` (implicit, ESDIRK, its
chord-Newton iterations solving with a dense lineax LU of the Jacobian: fine for small
lattices, 2 N = 5050 unknowns at 51 x 50; a matrix-free GMRES did not trace through diffrax's
event root find here). This path exists to check the engines' accuracy with
another integrator and step control, and to show where implicit methods stand for this scene
(NOTES 30); it is host-driven (one compiled solve per interval) and much slower than the
engines.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _connectivity, _criteria, _kernels
from ._errors import InputError
from ._lattice import Lattice

SOLVERS = ("tsit5", "kvaerno5")


class DiffraxResult(NamedTuple):
    """Observables of one run (same definitions as :class:`jaxfrac.Result`)."""

    sigma_max: float
    eps_max: float
    n_cut: int
    E_s: float
    E_r: float
    break_spring: np.ndarray  # spring indices in the order cut
    break_time: np.ndarray
    status: str  # "disconnected" or "max_strain"
    n_steps: int  # accepted steps of the solver, all intervals
    n_evals: int  # force evaluations counted by diffrax (num_steps x stages, + Newton/GMRES for implicit)


def _solver(name: str, rtol: float, atol: float):
    import diffrax
    import lineax

    if name == "tsit5":
        return diffrax.Tsit5(), 6
    if name == "kvaerno5":  # Newton (chord) iterations with a dense LU of the Jacobian (lineax)
        root = diffrax.VeryChord(rtol=rtol, atol=atol, linear_solver=lineax.LU())
        return diffrax.Kvaerno5(root_finder=root), 7
    raise InputError(f"unknown diffrax solver {name!r}; choose one of {', '.join(SOLVERS)}")


@functools.partial(jax.jit, static_argnames=("rtol", "atol", "lattice", "solver", "walls", "criterion", "max_steps"))
def _interval(u0, E_s0, t0, t1, dt0, k, vs, thr, *, rtol, atol, lattice, solver, walls, criterion, max_steps):
    """One solve from (u0, E_s0) at t0 until the first crossing (or t1): (t, u, E_s, the
    largest mean wall stress over the accepted steps and its time, steps, whether it stopped
    at an event)."""
    import diffrax
    import optimistix as optx

    def evaluate(u):
        return _kernels.grid_eval(u, k, vs, lattice=lattice, walls=walls, criterion=criterion)

    def field(t, y, args):
        u, _ = y
        ev = evaluate(u)
        return ev.velocity, 2.0 * lattice.H0 * vs * jnp.mean(ev.sigma)

    def cond(t, y, args, **kw):
        s = evaluate(y[0]).s
        return thr - jnp.max(jnp.where(k > 0, s, -jnp.inf))

    sol_, _ = _solver(solver, rtol, atol)
    controller = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.2, icoeff=0.4)
    sigma_of = lambda t, y, args: jnp.mean(evaluate(y[0]).sigma)  # noqa: E731
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), sol_, t0, t1, dt0, (u0, E_s0), stepsize_controller=controller,
        event=diffrax.Event(cond, optx.Newton(rtol=1e-13, atol=1e-13 * thr)),
        saveat=diffrax.SaveAt(subs=(diffrax.SubSaveAt(steps=True, fn=lambda t, y, a: (t, sigma_of(t, y, a))),
                                    diffrax.SubSaveAt(t1=True))),
        max_steps=max_steps, throw=False)
    (ts_steps, sig_steps), final = sol.ys
    t_end = sol.ts[1][-1]
    valid = jnp.isfinite(ts_steps)
    sig_steps = jnp.where(valid, sig_steps, -jnp.inf)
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
    u_end, E_s_end = final[0][-1], final[1][-1]
    event = sol.event_mask if sol.event_mask is not None else jnp.asarray(False)
    return (t_end, u_end, E_s_end, peak, ts_steps[i] + shift, sol.stats["num_accepted_steps"],
            sol.stats["num_steps"], jnp.asarray(event), (sol.result == diffrax.RESULTS.successful) | (sol.result == diffrax.RESULTS.event_occurred), sol.result._value)


def simulate_diffrax(k_springs, lattice: Lattice | None = None, *, solver: str = "tsit5", rtol: float = 1e-9,
                     atol: float | None = None, vs: float = 1e-3, threshold: float = 1.0, walls: str = "free",
                     max_strain: float = 2.0, dt0: float = 1e-2, max_cuts: int = 4096,
                     max_steps: int = 1_000_000) -> DiffraxResult:
    """Run one sample (spring constants (n_springs,), force criterion) to complete fracture with
    a diffrax solver between breaks; see the module docstring. Units as the engines': time in
    eta / k2, v_s in l0 k2 / eta, threshold in k2 l0."""
    lattice = lattice or Lattice()
    if solver not in SOLVERS:
        raise InputError(f"unknown diffrax solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    if not jax.config.jax_enable_x64:
        raise InputError("simulate_diffrax runs in float64: call jaxfrac.enable_x64() first")
    k = np.asarray(k_springs, float)
    if k.shape != (lattice.n_springs,) or not np.all(k > 0):
        raise InputError(f"spring constants need shape ({lattice.n_springs},), all > 0")
    atol = rtol if atol is None else atol
    alive = np.asarray(lattice.initial_alive, bool).copy()
    kg = lambda: jnp.asarray(lattice.springs_to_grid(k * alive))  # noqa: E731
    C, n = lattice.cols, lattice.rows
    u = jnp.zeros((2, C, n))
    t, E_s, E_r = 0.0, 0.0, 0.0
    t_max = max_strain * lattice.W0 / (2 * vs)
    sigma_max, eps_max = 0.0, 0.0
    order, times = [], []
    steps = evals = 0
    per_step = _solver(solver, rtol, atol)[1]
    parent, rank = _connectivity.initial_forest(lattice)
    status = "max_strain"
    while True:
        out = _interval(u, jnp.asarray(E_s), jnp.asarray(t), jnp.asarray(t_max), jnp.asarray(dt0), kg(),
                        jnp.asarray(vs), jnp.asarray(threshold), rtol=float(rtol), atol=float(atol), lattice=lattice, solver=solver,
                        walls=walls, criterion="force", max_steps=max_steps)
        t_new, u, E_s_j, s_top, t_top, acc, nst, event, ok, code = out
        if not bool(ok):
            raise RuntimeError(f"diffrax solve failed at t = {t:g}: result code {int(code)} (max_steps {max_steps} or step collapse)")
        t, E_s = float(t_new), float(E_s_j)
        steps += int(acc)
        evals += int(nst) * per_step
        if float(s_top) > sigma_max:
            sigma_max, eps_max = float(s_top), 2 * vs * float(t_top) / lattice.W0
        ev = _kernels.grid_eval(u, kg(), vs, lattice=lattice, walls=walls, criterion="force")
        sig_pre = float(jnp.mean(ev.sigma))
        if sig_pre > sigma_max:
            sigma_max, eps_max = sig_pre, 2 * vs * t / lattice.W0
        if not bool(event):
            break  # reached max_strain
        s = np.asarray(lattice.grid_to_springs(ev.s))
        s_alive = np.where(alive, s, -np.inf)
        target = int(np.argmax(s_alive))
        cut = np.flatnonzero(alive & (s > threshold))
        cut = np.union1d(cut, [target])
        for e in cut:  # ascending index, as the engines record them
            order.append(int(e))
            times.append(t)
            E_r += float(_criteria.released("force", s[e], k[e]))
            alive[e] = False
            _connectivity.host_union(parent, rank, *lattice.spring_faces[e])
        if _connectivity.host_walls_disconnected(parent, lattice):
            status = "disconnected"
            break
        if len(order) >= max_cuts:
            raise RuntimeError(f"more than max_cuts = {max_cuts} cuts")
    return DiffraxResult(sigma_max, eps_max, len(order), E_s, E_r, np.asarray(order, int), np.asarray(times),
                         status, steps, evals)

