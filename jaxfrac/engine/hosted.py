"""Methods the engines do not step: host-driven loops that return the engines' Result.

A :class:`HostMethod` is selected like an engine method (``simulate(k, solver="tsit5")``,
``run_ensemble(k, solver=jaxfrac.QuasiStatic())``, ``jaxfrac run --solver quasistatic``) but
runs its own loop on the host, one sample after another, and fills every field of a
:class:`jaxfrac.Result` (so the HDF5 file has the engines' datasets). Two families:

* diffrax's solvers between break events (:mod:`jaxfrac.engine.diffrax_loop`: ``tsit5``, ``kvaerno5``);
* the quasi-static limit v_s -> 0 (:class:`QuasiStatic`, :mod:`jaxfrac.methods.quasistatic`):
  equilibria at fixed wall positions, no time and no viscosity.

What they cannot do is refused before anything runs (:func:`check_options`,
:func:`check_call`): tracing (jit, vmap, jvp), sensitivities, float32, the C backend.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, ClassVar

import equinox as eqx
import jax
import numpy as np

from .._errors import InputError, StabilityError
from ..methods.base import Method, names, register
from ..methods import quasistatic as _quasistatic
from ..methods.quasistatic import ConvergenceError
from ..physics.geometry import as_geometry
from ..physics import observables
from ..physics.lattice import Lattice
from .results import Result, empty_fields, empty_sample
from .state import BREAKS_FULL, CURVE_FULL, DISCONNECTED, MAX_STRAIN, STEP_COLLAPSED

class HostMethod(Method):
    """A method that runs its own host loop (see the module docstring)."""

    host: ClassVar[bool] = True
    #: whether it runs a spring network (a geometry the C kernel does not run), not only the
    #: paper's lattice
    networks: ClassVar[bool] = False

    def run_sample(self, k_springs, lattice, opts, report: Callable | None = None,
                   stop: Callable[[], bool] | None = None):
        """One sample: (the per-sample fields of a Result as NumPy arrays, a reason string if
        it failed, else None), or (None, None) if ``stop()`` held in the middle."""
        raise NotImplementedError


def is_host(solver) -> bool:
    """Whether ``solver`` is (or names) a host method."""
    return isinstance(solver, HostMethod) or (isinstance(solver, str) and solver in names(host=True))


def check_options(opts, method: HostMethod) -> None:
    """Refuse the run options a host method cannot take (called by ``_options.validate``)."""
    if opts.dtype != "float64":
        raise InputError(f"solver {method.name!r} runs in float64 only")
    if opts.backend == "ffi":
        raise InputError(f"solver {method.name!r} runs on the host, not on the C kernel: use backend='xla' or 'auto'")
    if not jax.config.jax_enable_x64:
        raise InputError(f"solver {method.name!r} runs in float64: call jaxfrac.enable_x64() first")
    if not method.snapshots and (len(np.ravel(opts.snapshot_strains)) or len(np.ravel(opts.snapshot_stresses))):
        raise InputError(f"solver {method.name!r} takes no snapshots; use an engine method (or the final xy_end)")


def check_call(method: HostMethod, traced: bool = False, tangents=None) -> None:
    """Refuse what a host method cannot be asked for by the entry points: tracing, tangents."""
    if traced:
        raise InputError(f"solver {method.name!r} runs a host-driven loop: it cannot be traced (jit, vmap, jvp, "
                         "grad); use an engine method (rk4, rkc) for derivatives")
    if tangents:
        raise InputError(f"sensitivities (tangents) need an engine method (rk4, rkc), not {method.name!r}")


def failures(reasons: dict[int, str]) -> None:
    """Raise for the samples whose run failed (``reasons``: sample -> why)."""
    if reasons:
        first = next(iter(reasons.values()))
        raise StabilityError(f"the run failed in sample(s) {sorted(reasons)}: {first}")


@register
class QuasiStatic(HostMethod):
    """The quasi-static limit v_s -> 0 (:func:`jaxfrac.quasistatic`) as a method: the same
    Result as a dynamic run, with its time the wall displacement over the run's v_s
    (t = eps W0 / (2 v_s)), n_steps the sparse LU factorisations (its cost), energy_excess NaN
    (no dynamics to guard), no snapshots. ``cascade``, ``tol``, ``max_step``: as
    :func:`jaxfrac.quasistatic` takes them; ``dt``, ``vs`` (but for the time axis),
    ``crossing`` and ``record_every`` do not apply (the curve has a point at every equilibrium
    of the loading, at most ``max_step`` apart in strain, and before and after every cut). A
    sample runs to its end: ``run_ensemble``'s ``stop`` is polled between samples."""

    name: ClassVar[str] = "quasistatic"
    snapshots: ClassVar[bool] = False
    networks: ClassVar[bool] = True
    cascade: str = eqx.field(static=True, default="relax")
    tol: float = eqx.field(static=True, default=1e-10)
    max_step: float = eqx.field(static=True, default=2e-3)

    def run_sample(self, k_springs, lattice, opts, report=None, stop=None):
        k = np.asarray(k_springs, float)
        P, M = opts.curve_points, int(opts.max_breaks)
        vs, W0 = float(opts.vs), lattice.W0
        try:
            r = _quasistatic.solve(k, lattice, threshold=opts.threshold_value, criterion=opts.criterion,
                                   energy_reading=opts.energy_reading, walls=opts.walls, cascade=self.cascade,
                                   max_strain=float(opts.max_strain), max_cuts=M, tol=self.tol, max_step=self.max_step)
        except ConvergenceError as e:
            fields = empty_sample(lattice, k, opts, P, M)
            fields["status"] = np.int32(STEP_COLLAPSED)
            return fields, f"the quasi-static equilibrium did not converge: {e}"
        fields = empty_sample(lattice, k, opts, P, M)
        t_of = lambda eps: observables.time_at_strain(np.asarray(eps, float), vs, W0)  # noqa: E731
        eps_end, n = _fill(fields, r, P, M, t_of)
        if report is not None:
            report(eps_end, n)
        return fields, None


def _fill(fields: dict, r: _quasistatic.Record, P: int, M: int, t_of: Callable) -> tuple[float, int]:
    """Write the quasi-static model's record ``r`` into the Result fields ``fields`` (from
    :func:`empty_sample`, ``P`` curve points and ``M`` break events; ``t_of``: the time of a
    strain); returns (the final strain, the cuts)."""
    status = {"disconnected": DISCONNECTED, "max_strain": MAX_STRAIN, "max_cuts": BREAKS_FULL}[r.status]
    if r.status == "max_cuts" and r.n_cut < M:
        status = BREAKS_FULL
    n_curve = len(r.curve_eps)
    if n_curve > P:
        status, n_curve = CURVE_FULL, P
    n = int(r.n_cut)
    eps_end = float(r.curve_eps[n_curve - 1]) if n_curve else 0.0
    fields.update(
        sigma_max=np.float64(r.sigma_max), eps_max=np.float64(r.eps_max), n_cut=np.int32(n),
        E_s=np.float64(r.E_s), E_r=np.float64(r.E_r), n_steps=np.int32(r.n_factor), n_evals=np.int32(r.n_factor),
        status=np.int32(status), t_end=np.float64(t_of(eps_end)), eps_end=np.float64(eps_end),
        n_curve=np.int32(n_curve), alive=np.asarray(r.alive, bool), xy_end=np.asarray(r.xy_end, float))
    for name, x in (("curve_eps", r.curve_eps), ("curve_sigma_left", r.curve_sigma_left),
                    ("curve_sigma_right", r.curve_sigma_right)):
        fields[name][:n_curve] = np.asarray(x, float)[:n_curve]
    fields["break_time"][:n] = t_of(r.break_eps[:n])
    fields["break_eps"][:n] = r.break_eps[:n]
    fields["break_sigma"][:n] = r.break_sigma[:n]
    fields["break_energy"][:n] = r.break_energy[:n]
    fields["break_spring"][:n] = r.break_spring[:n]
    return eps_end, n


@dataclasses.dataclass(frozen=True)
class QuasiStaticInfo:
    """What :func:`jaxfrac.quasistatic` returns besides its :class:`jaxfrac.Result` when asked
    (``info=True``): the quasi-static model's own numbers, which a Result has no field for.

    break_s: (n_cut,) every cut spring's criterion value when it was cut (its tension under the
    force rule, its energy under the energy rule: the threshold, to the crossing's ``tol``, for
    a spring cut at a located crossing; above it for one cut in a cascade), in the order cut.
    n_factor: the sparse LU factorisations the run took (also the Result's ``n_steps`` and
    ``n_evals``). wall_time: the run's seconds.
    """

    break_s: np.ndarray
    n_factor: int
    wall_time: float


def quasistatic(k_springs, lattice: Lattice | None = None, *, threshold: float | None = None,
                criterion: str = "force", energy_reading: str = "half", walls: str = "free",
                cascade: str = "relax", max_strain: float = 2.0, max_cuts: int | None = None,
                tol: float = 1e-10, max_step: float = 2e-3, force_tol: float = 1e-11,
                max_newton: int = 200, relax_tol: float = 1e-3, info: bool = False, thresholds=None):
    """Fracture of one sample in the quasi-static limit v_s -> 0 (:mod:`jaxfrac.methods.quasistatic`).

    Args:
        k_springs: (n_springs,) spring constants (k2 units), > 0, canonical order; the initial
            crack is cut whatever its values.
        lattice: the lattice (default 51 x 50 with the crack).
        threshold: sigma* (force criterion, default 1) or e* (energy criterion, default 5).
        criterion, energy_reading: the breaking rule, as in :class:`jaxfrac.Options`.
        walls: "free" (default; the engine's fracture walls), "clamped" or "compressible".
        cascade: "relax" (default: the overdamped relaxation at fixed walls, first crossing
            cut), "one" (most-stretched spring above threshold of the equilibrium) or "all"
            (every spring above threshold of the equilibrium at once).
        max_strain: stop there if the walls are still connected.
        max_cuts: stop after this many cuts (default: no limit).
        tol: relative precision in strain of every cut (the crossing's bracket width / eps).
        max_step: largest strain step of the loading continuation (the curve's resolution).
        force_tol: an equilibrium leaves no unknown a net force above this (k2 l0).
        max_newton: Newton iterations per equilibrium before :class:`ConvergenceError`.
        relax_tol: largest local error of a relaxation step (l0), cascade "relax".
        info: also return the model's own numbers, a :class:`QuasiStaticInfo`.
        thresholds: not supported (InputError): per-spring threshold multipliers run on the
            engine methods only.

    Returns a :class:`jaxfrac.Result` of one sample, the dynamic engines' type (NumPy values),
    or ``(result, info)``. Its buffers hold the whole run: the curve (a point at eps = 0, at
    every continuation step and just before and after every cut) and the cuts unpadded
    (``n_curve``, ``n_cut`` long). What has no meaning without time: ``t_end`` and
    ``break_time`` NaN, ``dt`` NaN, ``vs`` 0 (the limit), ``energy_excess`` NaN, no snapshots;
    ``n_steps`` and ``n_evals`` count the LU factorisations, ``n_redo`` and ``n_reject`` 0.
    ``status``: ``disconnected``, ``max_strain``, or ``break_buffer_full`` when ``max_cuts``
    ended it (``result.status_names()``). For a time axis (wall displacement over a v_s) and the
    engines' padded buffers, run the model as a method instead:
    ``simulate(k, lattice, solver="quasistatic", vs=...)`` (:class:`QuasiStatic`).
    NumPy/SciPy host code: not differentiable (InputError on traced input).
    """
    if thresholds is not None:
        raise InputError("the quasi-static model does not take thresholds (per-spring threshold multipliers, "
                         "--threshold-disorder); they run on the engine methods (rk4, heun, euler, rkc)")
    r = _quasistatic.solve(k_springs, lattice, threshold=threshold, criterion=criterion,
                           energy_reading=energy_reading, walls=walls, cascade=cascade, max_strain=max_strain,
                           max_cuts=max_cuts, tol=tol, max_step=max_step, force_tol=force_tol,
                           max_newton=max_newton, relax_tol=relax_tol)
    lattice = as_geometry(lattice)  # (checked by solve)
    P, M = len(r.curve_eps), int(r.n_cut)
    fields = empty_fields(lattice, np.asarray(k_springs, float), P, M, snapshots=0, dt=np.nan, vs=0.0,
                          threshold=r.threshold)
    _fill(fields, r, P, M, lambda eps: np.full(np.shape(eps), np.nan))
    result = Result(**fields)
    return (result, QuasiStaticInfo(r.break_s, r.n_factor, r.wall_time)) if info else result


__all__ = ["HostMethod", "QuasiStatic", "QuasiStaticInfo", "quasistatic", "is_host", "check_options", "check_call", "failures", "register"]
