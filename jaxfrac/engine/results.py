"""What a run returns: the observables of MODEL.md per sample, as a pytree of arrays.

A :class:`Result` holds one sample (scalars are 0-d) or an ensemble (every field with a
leading sample axis). Buffers are padded: curves and break events with NaN (and -1 for
spring indices) beyond ``n_curve`` / ``n_cut``.

Units: lengths in l0, time in eta/k2, stress in k2 (force per unit wall height), energy in
k2 l0^2.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import contract as _contract
from ..physics.lattice import Lattice
from .state import IDLE, RUNNING, STATUS_NAMES, LaneParams, LaneState, RunSpec, snapshot_order, strain


class Result(eqx.Module):
    """Observables of a run (one sample, or an ensemble with a leading sample axis).

    sigma_max: maximum of the mean wall stress; eps_max: strain there.
    n_cut: springs cut during the run (the initial crack not counted).
    E_s: injected energy H0 W0 int sigma d eps up to the end; E_r: energy released by cuts.
    n_steps: accepted steps (full + refined); n_redo: refined (shortened) steps among them
    (every step of an adaptive method). n_evals: force evaluations (sweeps of the lattice),
    the cost of a run; n_reject: steps an adaptive method rejected.
    status: why the run ended (see :data:`STATUS_NAMES`; ``disconnected`` is the normal end).
    curve_*: the stress-strain curve, (P,), recorded every ``record_every`` of strain and just
    before and after every cut. break_*: one entry per cut spring, in the order cut.
    alive: (n_springs,) springs present at the end; xy_end: (n_particles, 2) positions then.
    snap_*: snapshots (S, ...): strain, stress, positions, alive springs and the tension
    k (|d| - 1) of every spring (0 if cut) at the first step reaching each target.
    energy_excess: largest relative energy gain of a step beyond the walls' work (a stable,
    accurate integration keeps it near rounding level; see docs).
    """

    sigma_max: jax.Array
    eps_max: jax.Array
    n_cut: jax.Array
    E_s: jax.Array
    E_r: jax.Array
    n_steps: jax.Array
    n_redo: jax.Array
    n_evals: jax.Array
    n_reject: jax.Array
    status: jax.Array
    t_end: jax.Array
    eps_end: jax.Array
    energy_excess: jax.Array
    curve_eps: jax.Array
    curve_sigma_left: jax.Array
    curve_sigma_right: jax.Array
    n_curve: jax.Array
    break_time: jax.Array
    break_eps: jax.Array
    break_sigma: jax.Array
    break_energy: jax.Array
    break_spring: jax.Array
    alive: jax.Array
    xy_end: jax.Array
    k_springs: jax.Array
    snap_eps: jax.Array
    snap_sigma: jax.Array
    snap_taken: jax.Array
    snap_xy: jax.Array
    snap_alive: jax.Array
    snap_tension: jax.Array
    dt: jax.Array
    vs: jax.Array
    threshold: jax.Array

    @property
    def curve_sigma(self):
        """Mean of the left and right wall stresses."""
        return 0.5 * (self.curve_sigma_left + self.curve_sigma_right)

    @property
    def n_samples(self) -> int:
        return 1 if np.ndim(self.sigma_max) == 0 else int(np.shape(self.sigma_max)[0])

    def sample(self, i: int) -> "Result":
        """The i-th sample of an ensemble result."""
        return jax.tree.map(lambda x: x[i], self)

    def curve(self, i: int | None = None):
        """(eps, sigma) of the stress-strain curve, trimmed, as NumPy arrays."""
        r = self if i is None else self.sample(i)
        n = int(r.n_curve)
        return np.asarray(r.curve_eps)[:n], np.asarray(r.curve_sigma)[:n]

    def status_names(self) -> list[str]:
        return [STATUS_NAMES[int(s)] for s in np.atleast_1d(np.asarray(self.status))]


def empty_sample(lattice, k, opts, P: int, M: int) -> dict:
    """The fields of one sample's :class:`Result` with nothing recorded yet (NaN, -1 and zero
    padding; ``P`` curve points, ``M`` break events), as the host loops start them."""
    return empty_fields(lattice, k, P, M, snapshots=len(snapshot_order(opts)), dt=opts.dt, vs=opts.vs,
                        threshold=opts.threshold_value)


def empty_fields(lattice, k, P: int, M: int, *, snapshots: int, dt, vs, threshold) -> dict:
    """:func:`empty_sample` from its values: ``snapshots`` snapshot slots, the sample's ``dt``,
    ``vs`` and ``threshold``."""
    S = snapshots
    i32, f64 = np.int32, np.float64
    return dict(
        sigma_max=f64(np.nan), eps_max=f64(np.nan), n_cut=i32(0), E_s=f64(0), E_r=f64(0), n_steps=i32(0),
        n_redo=i32(0), n_evals=i32(0), n_reject=i32(0), status=i32(0), t_end=f64(0), eps_end=f64(0),
        energy_excess=f64(np.nan), curve_eps=np.full(P, np.nan), curve_sigma_left=np.full(P, np.nan),
        curve_sigma_right=np.full(P, np.nan), n_curve=i32(0), break_time=np.full(M, np.nan),
        break_eps=np.full(M, np.nan), break_sigma=np.full(M, np.nan), break_energy=np.full(M, np.nan),
        break_spring=-np.ones(M, np.int32), alive=np.asarray(lattice.initial_alive, bool).copy(),
        xy_end=np.asarray(lattice.xy, float).copy(), k_springs=k, snap_eps=np.full(S, np.nan),
        snap_sigma=np.full(S, np.nan), snap_taken=np.zeros(S, bool), snap_xy=np.zeros((S, lattice.n_particles, 2)),
        snap_alive=np.zeros((S, lattice.n_springs), bool), snap_tension=np.zeros((S, lattice.n_springs)),
        dt=f64(dt), vs=f64(vs), threshold=f64(threshold))


def lanes_to_result(spec: RunSpec, st: LaneState, par: LaneParams, k_grid, lanes) -> Result:
    """Gather the lanes ``lanes`` of a lane state into a Result with a leading sample axis.

    ``k_grid`` (3, C, n, B): the lanes' spring constants as given (before any cut).
    Works on concrete and on traced arrays.
    """
    lat: Lattice = spec.lattice
    lanes = jnp.asarray(lanes)
    take = lambda x: jnp.moveaxis(jnp.take(x, lanes, axis=-1), -1, 0)  # noqa: E731
    n_curve = take(st.n_curve)
    P = spec.max_curve
    pad = jnp.arange(P)[None, :] < n_curve[:, None]
    curve = take(st.curve)  # (S, 3, P)
    curve = dict(zip(_contract.CURVE_ROWS, jnp.moveaxis(jnp.where(pad[:, None, :], curve, jnp.nan), 1, 0)))
    breaks = dict(zip(_contract.BREAK_ROWS, jnp.moveaxis(take(st.breaks), 1, 0)))  # each (S, M)
    t_end = take(st.time(par))
    vs = take(par.vs)
    grid_xy = jnp.asarray(lat.grid_xy, st.u.dtype)
    snap_xy = lat.grid_to_particles(grid_xy + take(st.snap_u))
    snap_alive = lat.grid_to_springs(take(st.snap_alive))
    k_springs = lat.grid_to_springs(take(k_grid))
    ij = lat.spring_ij
    d = snap_xy[..., ij[:, 1], :] - snap_xy[..., ij[:, 0], :]
    rest = lat.rest if isinstance(lat.rest, float) else jnp.asarray(lat.rest, st.u.dtype)  # canonical springs' l0
    snap_tension = jnp.where(snap_alive, k_springs[:, None] * (jnp.linalg.norm(d, axis=-1) - rest), 0.0)
    return Result(
        sigma_max=take(st.sigma_max), eps_max=take(st.eps_max), n_cut=take(st.n_cut),
        E_s=take(st.E_s), E_r=take(st.E_r), n_steps=take(st.n_full + st.n_redo),
        n_redo=take(st.n_redo), n_evals=take(st.n_evals), n_reject=take(st.n_reject),
        status=take(st.status), t_end=t_end,
        eps_end=strain(t_end, vs, lat), energy_excess=take(st.energy_excess),
        curve_eps=curve["eps"], curve_sigma_left=curve["sigma_left"], curve_sigma_right=curve["sigma_right"],
        n_curve=n_curve, break_time=breaks["time"], break_eps=breaks["eps"],
        break_sigma=breaks["sigma"], break_energy=breaks["energy"], break_spring=take(st.break_spring),
        alive=lat.grid_to_springs(take(st.k) > 0), xy_end=lat.grid_to_particles(grid_xy + take(st.u)),
        k_springs=k_springs,
        snap_eps=take(st.snap_at[0]), snap_sigma=take(st.snap_at[1]), snap_taken=take(st.snap_taken),
        snap_xy=snap_xy, snap_alive=snap_alive, snap_tension=snap_tension,
        dt=take(par.dt), vs=vs, threshold=take(par.threshold),
    )


__all__ = ["Result", "lanes_to_result", "STATUS_NAMES", "RUNNING", "IDLE"]
