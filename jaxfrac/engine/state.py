"""The lane state both engines step, its parameters and static spec, and the status codes.

A *lane* holds one sample; a batch of B lanes advances in lock step, every array with the lane
axis last. :class:`LaneState` is what the JAX loop (:mod:`jaxfrac.engine.loop`) and the C engine
(:mod:`jaxfrac.engine.c_engine`) take and return; its per-lane scalars cross the FFI boundary as
the rows of :mod:`jaxfrac.engine.contract`.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..physics import connectivity as _connectivity
from ..physics import observables
from ..physics.lattice import Lattice
from . import contract as _contract
from .step import StepSpec

# Lane status codes (jaxfrac/engine/contract.py, shared with the C engine).
STATUS_NAMES = dict(enumerate(_contract.STATUS))
(RUNNING, DISCONNECTED, MAX_STRAIN, CURVE_FULL, BREAKS_FULL, UNSTABLE, TOO_MANY_CUTS, IDLE,
 STEP_COLLAPSED) = (
    _contract.code(_contract.STATUS, name) for name in (
        "running", "disconnected", "max_strain", "curve_buffer_full", "break_buffer_full", "unstable",
        "too_many_cuts_at_once", "idle", "step_collapsed"))


#: An adaptive method stops (status "step_collapsed") when its step falls below this fraction
#: of the run's dt.
H_COLLAPSE = 1e-9

CROSSINGS = _contract.CROSSINGS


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
        """The geometry the run steps: a :class:`Lattice` or a network
        (:class:`jaxfrac.physics.geometry.NetworkGeometry`); the same interface."""
        return self.step.lattice

    @functools.cached_property
    def _tables(self):
        """The loop's geometry tables (:func:`geometry_tables`; inside a program that runs a
        traced network, its traced ones)."""
        lat = self.lattice
        traced = getattr(lat, "engine_tables", None)
        return traced if traced is not None else geometry_tables(lat)


def geometry_tables(lat) -> dict:
    """The tables the loop reads of a geometry, in its spring layout: ``grid_to_canon`` (each
    slot's canonical spring, -1 for none), ``grid_faces`` (the two dual faces each slot
    separates; (0, 0) for none: a union that joins nothing), ``initial_alive_grid`` (0 for the
    crack and for empty slots), the dual forest ``parent``, ``rank`` with the crack cut, and
    ``depth`` (static: the forest's bound on tree height)."""
    G = int(np.prod(lat.spring_shape))
    g2c = -np.ones(G, np.int32)
    g2c[lat.spring_grid_index] = np.arange(lat.n_springs, dtype=np.int32)
    faces = np.zeros((G, 2), np.int32)
    faces[lat.spring_grid_index] = lat.spring_faces
    alive = lat.springs_to_grid(lat.initial_alive.astype(float))
    parent, rank = _connectivity.initial_forest(lat)
    return dict(grid_to_canon=g2c, grid_faces=faces, initial_alive_grid=alive, parent=parent,
                rank=rank, depth=_connectivity.forest_depth(lat))


def _with_lattice(spec, lattice):
    """``spec`` (a RunSpec or a StepSpec) with its geometry replaced."""
    if isinstance(spec, RunSpec):
        return dataclasses.replace(spec, step=dataclasses.replace(spec.step, lattice=lattice))
    return dataclasses.replace(spec, lattice=lattice)


@functools.lru_cache(maxsize=32)
def split_geometry(spec):
    """(static spec, arrays): a spec whose geometry is a network, split so that the network is
    traced data (:meth:`jaxfrac.physics.geometry.NetworkGeometry.split`, with the loop's
    :func:`geometry_tables`), the spec hashable by the network's padded shapes only; any other
    spec (the lattice) as it is, with None."""
    lat = spec.lattice
    if getattr(lat, "layout", "grid") != "edges" or not hasattr(lat, "split"):
        return spec, None
    template, arrays = lat.split()
    arrays["engine_tables"] = {name: value for name, value in geometry_tables(lat).items() if name != "depth"}
    return _with_lattice(spec, template), arrays


def bind_geometry(spec, arrays):
    """The inverse of :func:`split_geometry`, inside the program: the spec with its network's
    traced arrays (a :class:`jaxfrac.physics.geometry.BoundNetwork`)."""
    return spec if arrays is None else _with_lattice(spec, spec.lattice.bind(arrays))


def jit_geometry(fun=None, *, static_argnums=(0,), donate_argnums=()):
    """``jax.jit`` of ``fun(spec, *args)`` (``static_argnums`` and ``donate_argnums`` as for
    jax.jit, spec first and static) with a network's arrays passed as traced data
    (:func:`split_geometry`): every network of one padded size runs one compiled program. The
    lattice's programs are those of plain jax.jit."""
    if fun is None:
        return functools.partial(jit_geometry, static_argnums=static_argnums, donate_argnums=donate_argnums)
    if 0 not in static_argnums:
        raise TypeError("jit_geometry: the spec (argument 0) must be static")
    shift = lambda nums: tuple(i if i == 0 else i + 1 for i in nums)  # noqa: E731  (the arrays go in at 1)

    @functools.partial(jax.jit, static_argnums=shift(static_argnums), donate_argnums=shift(donate_argnums))
    def inner(spec, arrays, *args):
        return fun(bind_geometry(spec, arrays), *args)

    @functools.wraps(fun)
    def call(spec, *args):
        static, arrays = split_geometry(spec)
        return inner(static, arrays, *args)

    def lower(spec, *args):
        static, arrays = split_geometry(spec)
        return _Lowered(inner.lower(static, arrays, *args), arrays)

    call.jitted, call.lower = inner, lower
    return call


class _Lowered:
    """jax.stages.Lowered of a :func:`jit_geometry` function: its ``compile()`` gives a callable
    of the dynamic arguments (the network's arrays put in front), as jax.jit's would."""

    def __init__(self, lowered, arrays):
        self.lowered, self.arrays = lowered, arrays

    def compile(self) -> "_Compiled":
        return _Compiled(self.lowered.compile(), self.arrays)


class _Compiled:
    """The compiled program of a :class:`_Lowered`, called with the dynamic arguments only."""

    def __init__(self, compiled, arrays):
        self.compiled, self.arrays = compiled, arrays

    def __call__(self, *args):
        return self.compiled(self.arrays, *args)

    def memory_analysis(self):
        return self.compiled.memory_analysis()


class LaneParams(eqx.Module):
    """Per-lane physical and numerical parameters, each of shape (B,); and ``thr_scale``, the
    per-spring threshold multipliers t (3, C, n, B) in the layout of the spring constants, or
    None (every t is 1: the threshold is the lane's scalar, and neither engine loads a field).
    A spring breaks when its criterion quantity s exceeds ``threshold`` x t (MODEL.md; the
    multipliers are constants: derivatives are taken with respect to the scalar threshold)."""

    dt: jax.Array
    vs: jax.Array
    threshold: jax.Array
    max_strain: jax.Array
    thr_scale: jax.Array | None = None


def spring_thresholds(par: LaneParams):
    """Each spring's threshold: ``threshold`` (B,) when there are no multipliers, else
    ``threshold`` x t (3, C, n, B)."""
    if par.thr_scale is None:
        return par.threshold
    return par.threshold * par.thr_scale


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


def snapshot_order(opts) -> list[tuple[float, str]]:
    """The snapshots' (target, "strain" | "stress") in the order of the snap_* arrays, from the
    run options' ``snapshot_strains`` and ``snapshot_stresses``."""
    return ([(float(x), "strain") for x in np.ravel(opts.snapshot_strains)]
            + [(float(x), "stress") for x in np.ravel(opts.snapshot_stresses)])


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
    """eps = (|X_r - X_l| - W0) / W0 with the walls moving out at vs each
    (:func:`jaxfrac.physics.observables.strain` with the lattice's W0)."""
    return observables.strain(t, vs, lattice.W0)


def _by_name(table: tuple[str, ...], **rows):
    """Stack per-lane rows in the order of one of ``_contract``'s row tables."""
    return jnp.stack([rows[name] for name in table])
