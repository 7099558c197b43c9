"""Run options: defaults, validation (before anything is compiled), and the static spec."""

from __future__ import annotations

import dataclasses
import math
import types

import jax
import jax.numpy as jnp
import numpy as np

from ..physics import criteria as _criteria
from ..engine import diffrax_loop as _diffrax  # noqa: F401  (registers the diffrax methods)
from ..engine import kernel as _ffi
from ..engine import hosted as _hosted
from ..physics import forces as _kernels
from .._errors import InputError, StabilityError
from ..methods.base import get_method
from ..methods.integrators import RKC, Solver, stability_bound
from ..physics.lattice import Lattice
from ..engine.state import CROSSINGS, LaneParams, Recording, RunSpec, snapshot_order
from ..physics.lattice import LAMBDA_FACTOR
from ..engine.step import StepSpec


#: The recommended method: the run options (``run_ensemble`` / ``simulate`` keywords) of the
#: time integration that ``jaxfrac run`` and the experiments use by default: the hybrid RKC
#: (RK4 with its embedded estimate where RK4 is stable, RKC2 elsewhere) at rtol = atol =
#: 2e-9, crossings located to 1e-6 thr. On the headline ensemble (30 samples, r = 0.1, k = 10,
#: 51 x 50, v_s = 1e-3) it took under a tenth of the paper's method's time with every sigma_max
#: and E_s within 1e-6 of it and the same cut set in 30/30 (benchmarks/NOTES.md 36-37). Use it
#: as ``jaxfrac.run_ensemble(k, lattice, **jaxfrac.RECOMMENDED)``; the paper's method is the
#: default of the Python API (``solver="rk4"``, dt = 0.01, linear crossings).
RECOMMENDED = types.MappingProxyType(dict(solver=RKC(rtol=2e-9, hybrid=True), crossing="located"))


@dataclasses.dataclass(frozen=True)
class Options:
    """Options of a run (all have defaults; see the README for their meaning and units).

    vs: wall speed (each wall, l0 k2 / eta). dt: time step (eta / k2).
    threshold: sigma* (force criterion) or e* (energy criterion); default 1 and 5.
    criterion: "force" | "energy".
    energy_reading: the energy criterion's quantity: "half" (default, MODEL.md): a spring breaks
    when k (l - l0)^2 / 2 > e*; "full": when k (l - l0)^2 > e* (the paper's e* read without the
    1/2). E_r and break_energy are in the criterion's units (sums of k (l - l0)^2 under "full").
    walls: "free" | "clamped" | "compressible".
    solver: "rk4" | "heun" | "euler" | "rkc" (or a Solver, e.g. jaxfrac.RKC(rtol=1e-9)), or
    one of diffrax's, "tsit5" | "kvaerno5" (jaxfrac.Tsit5(rtol=...), jaxfrac.Kvaerno5(...):
    a host-driven loop between break events, float64, not traceable; see jaxfrac.engine.diffrax_loop), or
    "quasistatic" (jaxfrac.QuasiStatic(): the v_s -> 0 limit, equilibria at fixed walls).
    "rkc" and the diffrax solvers are adaptive: dt is then their first step and the cap on the
    step after every cut; rtol / atol (None: the solver's own) set their error tolerances.
    crossing: "linear" (the paper's one redo step at the linearly interpolated crossing time)
    or "located" (redo steps until the cut spring's s is within crossing_tol x threshold); the
    diffrax solvers locate every crossing as an event (to 1e-12 thr) and ignore both.
    max_strain: stop there if still connected.
    record_every: strain interval of the stress-strain curve.
    snapshot_strains / snapshot_stresses: save positions and alive springs at the first step
    whose strain (mean stress) reaches each value.
    max_breaks, max_curve, max_cuts_at_once: buffer sizes (max_curve default: enough for
    max_strain / record_every marks plus two points per break).
    dtype: "float64" (needs jax_enable_x64) or "float32". backend: "auto" | "ffi" | "xla".
    check_stability: refuse a dt past the solver's stability bound.
    energy_tol: runtime instability guard: stop a run (status "unstable") when a step gains more
    energy than the walls supplied by this fraction of (U + |W|).
    """

    vs: float = 1e-3
    dt: float = 1e-2
    threshold: float | None = None
    criterion: str = "force"
    energy_reading: str = "half"
    walls: str = "free"
    solver: str | Solver = "rk4"
    rtol: float | None = None
    atol: float | None = None
    crossing: str = "linear"
    crossing_tol: float = 1e-6
    max_strain: float = 2.0
    record_every: float = 1e-4
    snapshot_strains: tuple = ()
    snapshot_stresses: tuple = ()
    max_breaks: int = 2048
    max_curve: int | None = None
    max_cuts_at_once: int = 8
    dtype: str = "float64"
    backend: str = "auto"
    check_stability: bool = True
    energy_tol: float = 1e-2

    @property
    def threshold_value(self):
        if self.threshold is not None:
            return self.threshold
        return 1.0 if self.criterion == "force" else 5.0

    @property
    def curve_points(self) -> int:
        if self.max_curve is not None:
            return int(self.max_curve)
        marks = int(math.ceil(float(self.max_strain) / float(self.record_every)))
        return marks + 2 * int(self.max_breaks) + 8


def make_options(**kw) -> Options:
    names = {f.name for f in dataclasses.fields(Options)}
    unknown = sorted(set(kw) - names)
    if unknown:
        raise InputError(f"unknown option(s) {', '.join(unknown)}; valid options: {', '.join(sorted(names))}")
    return Options(**kw)


def _concrete(x):
    """float(x) if x is concrete, else None (a tracer under jit or differentiation)."""
    try:
        return float(np.asarray(x))
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _positive(name, x):
    v = _concrete(x)
    if v is not None and not (v > 0 and math.isfinite(v)):
        raise InputError(f"{name} must be a positive finite number, got {v}")


def resolve_dtype(name: str):
    if name not in ("float64", "float32"):
        raise InputError(f"dtype must be 'float64' or 'float32', got {name!r}")
    if name == "float64" and not jax.config.jax_enable_x64:
        raise InputError(
            "float64 (the default) needs 64-bit JAX: call jaxfrac.enable_x64() (or "
            "jax.config.update('jax_enable_x64', True)) before creating arrays, or pass dtype='float32'"
        )
    return jnp.float64 if name == "float64" else jnp.float32


def validate(opts: Options, geometry=None) -> tuple[Solver, str]:
    """Check every option that does not depend on the spring constants; resolve solver/backend.
    ``geometry``: what the run steps; one the C kernel does not run (a spring network) runs on
    the pure-JAX engine (backend 'auto' resolves to 'xla'; 'ffi' and the host methods refuse)."""
    solver, backend = _validate(opts)
    if geometry is None or geometry.c_engine:
        return solver, backend
    if backend == "host":
        if solver.networks:  # a host method that runs any network (quasistatic, diffrax)
            return solver, backend
        raise InputError(f"solver {solver.name!r} (a host method) runs the paper's lattice only; run a spring network "
                         "on the pure-JAX engine (backend='xla') with rk4, heun, euler or rkc, or solver='quasistatic'")
    if backend == "ffi":
        if opts.backend == "ffi":
            raise InputError("backend='ffi' (the C engine) runs the paper's lattice only; run a spring network with "
                             "backend='xla' (the pure-JAX engine) or 'auto'")
        backend = "xla"
    return solver, backend


def _validate(opts: Options) -> tuple[Solver, str]:
    if opts.criterion not in _criteria.CRITERIA:
        raise InputError(f"unknown criterion {opts.criterion!r}; choose force or energy")
    if opts.energy_reading not in _criteria.ENERGY_READINGS:
        raise InputError(f"unknown energy_reading {opts.energy_reading!r}; choose one of "
                         f"{', '.join(_criteria.ENERGY_READINGS)}")
    if opts.energy_reading != "half" and opts.criterion != "energy":
        raise InputError(f"energy_reading={opts.energy_reading!r} applies to the energy criterion only "
                         f"(criterion is {opts.criterion!r})")
    if opts.walls not in _kernels.WALLS:
        raise InputError(f"unknown wall model {opts.walls!r}; choose one of {', '.join(_kernels.WALLS)}")
    try:
        solver = get_method(opts.solver)
        if opts.rtol is not None or opts.atol is not None:
            if not solver.adaptive:
                raise ValueError(f"rtol / atol apply to adaptive solvers (rkc, tsit5, kvaerno5), not {solver.name!r}")
            # a new rtol also sets atol (atol = None follows rtol) unless atol is given too
            changes = {} if opts.rtol is None else dict(rtol=float(opts.rtol), atol=None)
            if opts.atol is not None:
                changes["atol"] = float(opts.atol)
            solver = dataclasses.replace(solver, **changes)
    except ValueError as e:
        raise InputError(str(e)) from None
    if opts.crossing not in CROSSINGS:
        raise InputError(f"unknown crossing {opts.crossing!r}; choose one of {', '.join(CROSSINGS)}")
    if not (0 < float(opts.crossing_tol) < 1):
        raise InputError(f"crossing_tol must be in (0, 1), got {opts.crossing_tol!r}")
    for name in ("vs", "dt", "max_strain", "record_every"):
        _positive(name, getattr(opts, name))
    _positive("threshold", opts.threshold_value)
    _positive("energy_tol", opts.energy_tol)
    for name in ("max_breaks", "max_cuts_at_once"):
        v = getattr(opts, name)
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise InputError(f"{name} must be a positive integer, got {v!r}")
    if opts.max_curve is not None and (not isinstance(opts.max_curve, (int, np.integer)) or opts.max_curve < 2):
        raise InputError(f"max_curve must be an integer >= 2, got {opts.max_curve!r}")
    for name in ("snapshot_strains", "snapshot_stresses"):
        vals = np.asarray(getattr(opts, name), float).ravel()
        if np.any(~np.isfinite(vals)) or np.any(vals <= 0):
            raise InputError(f"{name} must be positive finite numbers (a target at or below 0 would be "
                             f"reached at the first step), got {vals.tolist()}")
    resolve_dtype(opts.dtype)
    if solver.host:
        _hosted.check_options(opts, solver)
        return solver, "host"
    if solver.kernel_code is None:  # a method the C kernel does not execute (yet): the JAX engine
        if opts.backend == "ffi":
            raise InputError(f"solver {solver.name!r} runs on the pure-JAX engine only: use backend='xla' "
                             "(or 'auto')")
        return solver, "xla"
    try:
        backend = _ffi.resolve_backend(opts.backend)
    except ValueError as e:
        raise InputError(str(e)) from None
    except _ffi.KernelUnavailable as e:
        raise InputError(f"backend='ffi' is unavailable: {e}") from None
    return solver, backend



def stability_message(dt: float, k_max: float, solver: Solver, factor: float = LAMBDA_FACTOR) -> str:
    """``factor``: lambda_max <= factor k_max / eta (the lattice's 6; a network's own,
    :attr:`jaxfrac.physics.geometry.NetworkGeometry.stability_factor`)."""
    if factor == LAMBDA_FACTOR:
        bound = stability_bound(k_max, solver)
        return (
            f"dt = {dt:g} is past the {solver.name} stability bound dt <= {bound:.4g} "
            f"(= {solver.stability_limit:.4f} / lambda_max, lambda_max <= 6 k_max / eta = "
            f"{LAMBDA_FACTOR * k_max:g} for k_max = {k_max:g})"
        )
    bound = solver.stability_limit / (factor * k_max)
    return (f"dt = {dt:g} is past the {solver.name} stability bound dt <= {bound:.4g} "
            f"(= {solver.stability_limit:.4f} / lambda_max, lambda_max <= {factor:.4g} k_max / eta = "
            f"{factor * k_max:g} for k_max = {k_max:g}, the network's bound)")


def check_stability(opts: Options, solver: Solver, k_max, factor: float = LAMBDA_FACTOR) -> None:
    dt, km = _concrete(opts.dt), _concrete(k_max)
    if not opts.check_stability or dt is None or km is None or solver.adaptive or solver.host:
        return  # an adaptive method chooses its stages for stability at every step
    bound = stability_bound(km, solver) if factor == LAMBDA_FACTOR else solver.stability_limit / (factor * km)
    if dt > bound:
        raise StabilityError(stability_message(dt, km, solver, factor) + "; use a smaller dt "
                             "(or check_stability=False to run past the bound anyway)")



def build(opts: Options, lattice: Lattice, solver: Solver, backend: str,
          traced: bool = False) -> tuple[RunSpec, Recording]:
    """The static spec and the recording settings. The C engine runs the loop on the C
    backend, traced or not (its jvp carries tangents); the xla backend runs the JAX loop."""
    engine = "c" if backend == "ffi" else "jax"
    if solver.adaptive and engine == "jax":  # the ffi trial step is fixed-step: the JAX loop steps in JAX
        backend = "xla"
    step = StepSpec(lattice, solver, opts.walls, opts.criterion, backend, opts.energy_reading)
    snaps = [(t, kind == "stress") for t, kind in snapshot_order(opts)]
    spec = RunSpec(step, opts.curve_points, int(opts.max_breaks), len(snaps), int(opts.max_cuts_at_once), engine,
                   opts.crossing, float(opts.crossing_tol))
    dtype = resolve_dtype(opts.dtype)
    rec = Recording(
        record_every=jnp.asarray(opts.record_every, dtype),
        snap_target=jnp.asarray([s for s, _ in snaps], dtype).reshape(-1),
        snap_is_stress=jnp.asarray([b for _, b in snaps], bool).reshape(-1),
        energy_tol=jnp.asarray(opts.energy_tol, dtype),
    )
    return spec, rec


def snapshot_targets(snapshot_strains=(), snapshot_stresses=()) -> tuple[list[float], list[str]]:
    """The snapshot targets and kinds ("strain" | "stress") in the order of the snap_* arrays,
    as :func:`jaxfrac.io.write_results` records them."""
    order = snapshot_order(make_options(snapshot_strains=snapshot_strains, snapshot_stresses=snapshot_stresses))
    return [t for t, _ in order], [kind for _, kind in order]



def lane_params(opts: Options, B: int, dtype, thr_scale=None) -> LaneParams:
    """The lanes' parameters from the options; ``thr_scale``: the threshold multipliers'
    grid lanes (:func:`jaxfrac.run.prepare.threshold_lanes`) or None."""
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (B,))  # noqa: E731
    return LaneParams(dt=full(opts.dt), vs=full(opts.vs), threshold=full(opts.threshold_value),
                      max_strain=full(opts.max_strain), thr_scale=thr_scale)


def lanes_for(n_samples: int, backend: str) -> int:
    """Lanes of a batch: the C kernel computes groups of ``_ffi.lanes()`` (8 or 4)."""
    if backend != "ffi":
        return max(1, n_samples)
    g = _ffi.lanes()
    return max(g, -(-n_samples // g) * g)
