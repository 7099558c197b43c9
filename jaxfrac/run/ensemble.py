"""Scheduled ensembles: many samples through a fixed set of lanes, refilled as they finish.

The lane state is advanced in chunks by the jitted loop of :mod:`jaxfrac.engine.loop`. Between
chunks the host

* collects the results of lanes that finished and refills them with pending samples, so that
  the batch never waits for its slowest sample while work is left;
* reports progress (samples done, strain reached, springs cut, time left).

On the C backend the engine runs every sample as its own group spread over the SIMD lanes
(see :func:`jaxfrac.engine.c_engine.run_lanes_c`), so a finished or idle lane costs nothing and the
last, slowest sample runs at full speed: the total tracks the sum of the samples' steps.

Samples are independent: every sample's result is the same (to the bit, on a given backend)
as when it runs alone.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..engine import hosted as _hosted
from . import options as _options
from . import sensitivities as _sensitivity
from ..physics.disorder import check_k, check_thresholds
from ..physics.geometry import as_geometry
from ..physics.lattice import LAMBDA_FACTOR, Lattice
from ..engine.results import Result, lanes_to_result
from .prepare import check_result, grid_lanes, threshold_lanes, thresholds_with_geometry
from ..engine.loop import init_lanes, run_lanes
from ..engine.state import RUNNING, LaneParams, LaneState, Recording, RunSpec, jit_geometry, strain
from . import checkpoint as _checkpoint


@jit_geometry(static_argnums=(0,))
def _init(spec: RunSpec, rec: Recording, par: LaneParams, k_grid, active):
    return init_lanes(spec, rec, par, k_grid, active)


@jit_geometry(static_argnums=(0,), donate_argnums=(3,))
def _advance(spec: RunSpec, rec: Recording, par: LaneParams, st: LaneState, max_steps, stop_on_finish):
    return run_lanes(spec, rec, par, st, max_steps, stop_on_finish)


@jax.jit
def _merge(mask, new, old):
    return jax.tree.map(lambda a, b: jnp.where(mask, a, b), new, old)


@functools.partial(jax.jit, static_argnums=(0, 4))
def _gather(spec: RunSpec, st: LaneState, par: LaneParams, k_grid, lanes: tuple):
    return lanes_to_result(spec, st, par, k_grid, np.asarray(lanes))


class Progress:
    """The progress display on stderr (or ``stream``), fed the info dict of :func:`run_ensemble`.

    On a terminal: one line rewritten in place twice a second. Otherwise (a log file, a batch
    job): one plain line every ``every`` seconds (default 30), and a last one at the end.
    The time left is ``elapsed * (1 - f) / (f - f0)`` with ``f`` the estimated fraction of the
    work done (``info["fraction"]``, see :func:`work_fraction`) and ``f0`` the samples already
    finished when it started (a resumed run); "<" marks an upper bound.
    """

    def __init__(self, total: int, stream=None, every: float | None = None):
        self.total, self.stream, self.t0 = total, stream or sys.stderr, time.perf_counter()
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every = 0.5 if self.tty else (30.0 if every is None else float(every))
        self.last = self.t0
        self.f0 = None

    def __call__(self, info: dict) -> None:
        now = time.perf_counter()
        if self.f0 is None:  # samples finished before this process started (a resumed run)
            self.f0 = info["done"] / self.total
        final = info["done"] >= self.total
        if now - self.last < self.every and not final:
            return
        self.last = now
        el = now - self.t0
        eta = "?"
        f = info.get("fraction")
        if final:
            eta = "0s"
        elif f is not None and f > self.f0:
            eta = f"{'<' if info.get('bound') else '~'}{el * (1 - f) / (f - self.f0):.0f}s"
        # strain and cuts of the running samples (none once all are done)
        now_running = (f"strain {info['eps_min']:.4f}-{info['eps_max']:.4f} | cut {info['n_cut']} | "
                       if info["running"] else "")
        line = (f"  samples {info['done']}/{self.total} | running {info['running']} | {now_running}"
                f"{el:.0f}s elapsed, {eta} left")
        if self.tty:
            self.stream.write("\r" + line + "   " + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


#: Final strain over the strain of the stress peak, for the time left before any sample
#: finishes (measured 2.2-3.6 at r = 0.1, k = 10 on 31 x 30; a rough guide only).
END_OVER_PEAK = 2.5
#: The fraction of its run a sample counts as done once it has passed the final strain of
#: every finished sample (its end is then unknown, and it is not nearly done).
TAIL_DONE = 0.8


def work_fraction(n_samples: int, eps_finished, eps_running, eps_peak, sigma_now, sigma_peak, max_strain):
    """Estimated fraction of an ensemble's work done, from the strain reached.

    A finished sample counts 1, a pending one 0, a running one ``min(eps / eps_f, 0.95)``,
    with ``eps_f`` its expected final strain: once samples have finished, the mean final
    strain of those that ended beyond the strain it has reached (the samples still running are
    those with the longest tails: the mean of all the finished ones would call them done), or,
    past every finished one, ``eps / TAIL_DONE``; before any finishes, ``END_OVER_PEAK`` times
    the mean peak strain of the running samples past their stress peak (stress below 90% of
    its maximum); before that, ``max_strain``
    (then the time left is an upper bound). Returns (fraction, is_upper_bound), or
    (None, False) when nothing can be said.
    """
    eps_running = np.asarray(eps_running, float)
    past = (np.asarray(sigma_now) < 0.9 * np.asarray(sigma_peak)) & (np.asarray(sigma_peak) > 0)
    if len(eps_finished):
        fin = np.asarray(eps_finished, float)
        eps_f = np.array([fin[fin > e].mean() if np.any(fin > e) else e / TAIL_DONE for e in eps_running])
        done = len(fin) + float(np.minimum(eps_running / np.maximum(eps_f, 1e-300), 0.95).sum())
        return done / n_samples, False
    if past.any():
        eps_f, bound = END_OVER_PEAK * float(np.asarray(eps_peak)[past].mean()), False
    else:
        eps_f, bound = float(max_strain), True
    if not eps_f > 0:
        return None, False
    done = float(np.minimum(eps_running / eps_f, 0.95).sum())
    return done / n_samples, bound


class EnsembleInterrupted(KeyboardInterrupt):
    """Raised when an ensemble is interrupted; ``done`` holds the finished samples' Result
    (or None), ``indices`` their sample indices, ``checkpoint`` the path of the checkpoint
    written (or None)."""

    def __init__(self, done, indices, checkpoint=None):
        super().__init__(f"interrupted after {len(indices)} finished samples")
        self.done, self.indices, self.checkpoint = done, indices, checkpoint


def _stack(results: list[Result]) -> Result:
    """One Result with a leading sample axis from per-sample Results."""
    return jax.tree.map(lambda *xs: np.stack(xs), *results)


def _finished(results: list) -> tuple[list[int], Result | None]:
    """(indices, their Results stacked, or None) of the samples finished so far."""
    idx = [i for i, r in enumerate(results) if r is not None]
    return idx, (_stack([results[i] for i in idx]) if idx else None)


def _param_array(x, S, name, positive=True):
    a = np.broadcast_to(np.asarray(x, float), (S,)).copy()
    if np.any(~np.isfinite(a)) or (positive and np.any(a <= 0)):
        raise _options.InputError(f"{name} must be {'positive and ' if positive else ''}finite")
    return a


# --------------------------------------------------------------------------- inputs, grouped
@dataclasses.dataclass(frozen=True)
class CheckpointPolicy:
    """An ensemble's checkpoint (see :func:`run_ensemble`): the file (``path``; None: no
    checkpoint), the seconds between periodic writes (``every``) and whether the file stays
    once the run completes (``keep``)."""

    path: str | Path | None = None
    every: float = 60.0
    keep: bool = False

    @property
    def enabled(self) -> bool:
        """Whether the run writes (and resumes from) a checkpoint."""
        return self.path is not None

    def resumable(self) -> bool:
        """Whether there is a file to resume from."""
        return self.path is not None and Path(self.path).exists()

    def written(self):
        """The path, if a file is there (what an interrupted run reports), else None."""
        return self.path if self.path and Path(self.path).exists() else None

    def finish(self) -> None:
        """A completed run's end: remove the file unless it is kept."""
        if self.path is not None and not self.keep:
            _checkpoint.remove(self.path)


@dataclasses.dataclass(frozen=True)
class _Samples:
    """An ensemble's samples, checked: spring constants ``k`` (S, n_springs) and the
    per-sample ``dt``, ``vs``, ``threshold`` (S,) (the options' scalars where not given), and
    the threshold multipliers ``t`` (S, n_springs) or None."""

    k: np.ndarray
    dt: np.ndarray
    vs: np.ndarray
    threshold: np.ndarray
    t: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.k.shape[0]

    def params(self) -> np.ndarray:
        """(3, S): dt, vs, threshold (what a checkpoint's header records)."""
        return np.stack([self.dt, self.vs, self.threshold])


def _samples(k_springs, lattice, opts, dt, vs, threshold, thresholds=None) -> tuple[_Samples, float]:
    """The checked samples and their largest spring constant (InputError on bad input)."""
    k_all = np.asarray(k_springs, float)
    k_max = check_k(k_all, lattice, batched=True)
    S = k_all.shape[0]
    t = thresholds_with_geometry(lattice, thresholds, S)
    return _Samples(k_all, _param_array(opts.dt if dt is None else dt, S, "dt"),
                    _param_array(opts.vs if vs is None else vs, S, "vs"),
                    _param_array(opts.threshold_value if threshold is None else threshold, S, "threshold"), t), k_max


def _check_stability(samples: _Samples, options: dict, solver, factor=LAMBDA_FACTOR) -> None:
    """Refuse (StabilityError) a sample whose own dt is beyond the method's stability limit
    (``factor``: the geometry's lambda_max / k_max bound)."""
    for i in range(samples.n):
        _options.check_stability(_options.make_options(**{**options, "dt": float(samples.dt[i])}), solver,
                                 float(samples.k[i].max()), factor)


@dataclasses.dataclass(frozen=True)
class _Directions:
    """The tangent directions per sample: their ``names``, ``dk`` (T, S, n_springs) and
    ``dq`` (T, 3, S), the directions of (dt, vs, threshold)."""

    names: list
    dk: np.ndarray
    dq: np.ndarray

    def header(self) -> dict:
        """{name: the direction flattened}, as a checkpoint's header records it."""
        return {name: np.concatenate([self.dk[t].ravel(), self.dq[t].ravel()]) for t, name in enumerate(self.names)}


def _directions(tangents: dict | None, S: int, lattice: Lattice) -> _Directions | None:
    """The checked directions of ``tangents`` ({name: Tangent}) for S samples, or None."""
    names = list(tangents or {})
    T = len(names)
    if not T:
        return None
    dk_all = np.zeros((T, S, lattice.n_springs))
    dq_all = np.zeros((T, 3, S))
    for t, name in enumerate(names):
        d = tangents[name]
        if not isinstance(d, _sensitivity.Tangent):
            raise TypeError(f"tangents[{name!r}] must be a jaxfrac.Tangent, not {type(d).__name__}")
        if d.k is not None:
            dk_all[t] = np.broadcast_to(np.asarray(d.k, float), (S, lattice.n_springs))
        dq_all[t] = [_param_array(getattr(d, x), S, f"tangent {name!r} {x}", positive=False) for x in ("dt", "vs", "threshold")]
    return _Directions(names, dk_all, dq_all)


# ------------------------------------------------------------------------------- the lanes
class _LanePool:
    """The B lanes of an ensemble and what the host keeps about them: which sample each lane
    holds (``lane_sample``, -1 none), the samples not started (``queue``), the finished ones'
    Results (``results``), the lanes' spring constants and parameters (``k_lanes``, ``p_lanes``;
    on the device ``kg``, ``par``), the lane state ``st`` and, with tangent directions, their
    lane values (``dk_lanes``, ``dp_lanes``), tangent state ``dst`` and the finished samples'
    derivatives (``sens``)."""

    def __init__(self, spec: RunSpec, rec: Recording, lattice: Lattice, opts, dtype, samples: _Samples,
                 dirs: _Directions | None, B: int):
        self.spec, self.rec, self.lattice, self.opts, self.dtype = spec, rec, lattice, opts, dtype
        self.samples, self.dirs, self.B = samples, dirs, B
        S, n = samples.n, lattice.n_springs
        if dirs is not None:
            T = len(dirs.names)
            self.dk_lanes = np.zeros((T, B, n))
            self.dp_lanes = np.zeros((T, 4, B))
            self.sens = {name: {f: np.full(S, np.nan) for f in _sensitivity.FIELDS} for name in dirs.names}
        self.lane_sample = -np.ones(B, int)
        self.queue = list(range(S))
        self.results: list[Result | None] = [None] * S
        self.k_lanes = np.zeros((B, n))
        self.t_lanes = None if samples.t is None else np.ones((B, n))  # threshold multipliers
        self.p_lanes = np.zeros((4, B))
        self.p_lanes[:] = [[opts.dt], [opts.vs], [opts.threshold_value], [opts.max_strain]]
        self.assign(list(range(min(B, S))))
        self.upload()
        self.st, self.dst = self.init(self.lane_sample >= 0)
        self.done = 0

    def assign(self, lanes_to_fill) -> None:
        """Put the next queued samples on the lanes ``lanes_to_fill`` (host arrays only)."""
        s, d = self.samples, self.dirs
        for lane in lanes_to_fill:
            i = self.queue.pop(0)
            self.lane_sample[lane] = i
            self.k_lanes[lane] = s.k[i]
            if self.t_lanes is not None:
                self.t_lanes[lane] = s.t[i]
            self.p_lanes[:, lane] = [s.dt[i], s.vs[i], s.threshold[i], self.opts.max_strain]
            if d is not None:
                self.dk_lanes[:, lane] = d.dk[:, i]
                self.dp_lanes[:, :3, lane] = d.dq[:, :, i]

    def upload(self) -> None:
        """The lanes' spring constants on the grid (``kg``) and parameters (``par``) from the host arrays."""
        self.kg = grid_lanes(self.lattice, self.k_lanes, self.B, self.dtype)
        self.par = LaneParams(*(jnp.asarray(self.p_lanes[i], self.dtype) for i in range(4)),
                              thr_scale=threshold_lanes(self.lattice, self.t_lanes, self.B, self.dtype))

    def tangent_lanes(self):
        """The lanes' tangent parameters (LaneParams, leading axis the directions) and grid k."""
        T = len(self.dirs.names)
        scale = self.par.thr_scale  # constants: their tangents are zero
        dpar = LaneParams(*(jnp.asarray(self.dp_lanes[:, i], self.dtype) for i in range(4)),
                          thr_scale=None if scale is None else jnp.zeros((T,) + scale.shape, self.dtype))
        return dpar, jnp.stack([grid_lanes(self.lattice, self.dk_lanes[t], self.B, self.dtype) for t in range(T)])

    def init(self, mask):
        """Fresh lane state (and tangent state, or None) for the lanes in ``mask``."""
        if self.dirs is None:
            return _init(self.spec, self.rec, self.par, self.kg, jnp.asarray(mask)), None
        return _sensitivity.init(self.spec, self.rec, self.par, self.kg, jnp.asarray(mask), *self.tangent_lanes())

    def finished(self) -> tuple[list[int], Result | None]:
        """(indices, their Results stacked, or None) of the samples finished so far."""
        return _finished(self.results)

    def idle(self) -> bool:
        """Whether no lane runs and no sample waits: the ensemble is through."""
        return not (np.asarray(self.st.status) == RUNNING).any() and not self.queue

    def advance(self, steps: int) -> int:
        """Run the lanes ``steps`` loop iterations (stopping early at a finish while samples
        wait); returns the iterations done."""
        if self.dirs is not None:
            self.st, iters, self.dst = _sensitivity.advance(self.spec, self.rec, self.par, self.st,
                                                            self.tangent_lanes()[0], self.dst, steps, bool(self.queue))
        else:
            self.st, iters = _advance(self.spec, self.rec, self.par, self.st, steps, bool(self.queue))
        return iters

    def collect(self) -> list[int]:
        """Store the Results (and derivatives) of the lanes whose sample finished, free those
        lanes; returns them."""
        status = np.asarray(self.st.status)
        finished = [ln for ln in range(self.B) if self.lane_sample[ln] >= 0 and status[ln] != RUNNING]
        if not finished:
            return finished
        res = jax.tree.map(np.asarray, _gather(self.spec, self.st, self.par, self.kg, tuple(finished)))
        if self.dirs is not None:
            dres = _sensitivity.gather(self.spec, self.st, self.par, self.kg, self.dst, self.tangent_lanes()[0],
                                       tuple(finished))
            for t, name in enumerate(self.dirs.names):
                for f in _sensitivity.FIELDS:
                    self.sens[name][f][self.lane_sample[finished]] = np.asarray(dres[f])[t]
        for j, ln in enumerate(finished):
            self.results[self.lane_sample[ln]] = res.sample(j)
            self.lane_sample[ln] = -1
        self.done += len(finished)
        return finished

    def refill(self, free: list[int]) -> None:
        """Start queued samples on the free lanes ``free`` (as many as wait)."""
        refill = free[: len(self.queue)]
        if not refill:
            return
        self.assign(refill)
        mask = np.zeros(self.B, bool)
        mask[refill] = True
        self.upload()
        fresh, dfresh = self.init(mask)
        self.st = _merge(jnp.asarray(mask), fresh, self.st)
        if self.dirs is not None:
            self.dst = _sensitivity.merge(jnp.asarray(mask), dfresh, self.dst)

    def save(self, path, head: dict) -> None:
        """Write the whole in-flight state to the checkpoint ``path``."""
        extra = {} if self.t_lanes is None else dict(t_lanes=self.t_lanes)
        if self.dirs is not None:
            names = self.dirs.names
            extra.update({f"dstate.{name}": np.asarray(x) for name, x in self.dst.items()})
            extra.update(dk_lanes=self.dk_lanes, dp_lanes=self.dp_lanes)
            extra.update({f"d.{name}.{f}": self.sens[name][f] for name in names for f in _sensitivity.FIELDS})
        done, results_done = self.finished()
        _checkpoint.save(path, head, state=jax.tree.map(np.asarray, self.st), lane_sample=self.lane_sample,
                         queue=self.queue, k_lanes=self.k_lanes, p_lanes=self.p_lanes, done=done,
                         results=results_done, extra=extra)

    def resume(self, path, head: dict) -> None:
        """Take the in-flight state of the checkpoint ``path`` (InputError if it is another run's)."""
        ck = _checkpoint.load(path, head, self.st)
        self.st = LaneState(**{name: jnp.asarray(x) for name, x in ck["state"].items()})
        self.lane_sample[:] = ck["lane_sample"]
        self.queue[:] = ck["queue"]
        self.k_lanes[:] = ck["k_lanes"]
        self.p_lanes[:] = ck["p_lanes"]
        if self.t_lanes is not None:
            self.t_lanes[:] = ck["extra"]["t_lanes"]
        for j, i in enumerate(ck["done"]):
            self.results[i] = ck["results"].sample(j)
        if self.dirs is not None:
            ex = ck["extra"]
            self.dst = {name: jnp.asarray(ex[f"dstate.{name}"]) for name in self.dst}
            self.dk_lanes[:], self.dp_lanes[:] = ex["dk_lanes"], ex["dp_lanes"]
            for name in self.dirs.names:
                for f in _sensitivity.FIELDS:
                    self.sens[name][f][:] = ex[f"d.{name}.{f}"]
        self.upload()
        self.done = sum(r is not None for r in self.results)

    def progress(self, elapsed: float) -> dict:
        """The info dict of the progress report (see :func:`run_ensemble`)."""
        st, lattice = self.st, self.lattice
        running = self.lane_sample >= 0
        t_now = np.asarray(st.n_full) * self.p_lanes[0] + np.asarray(st.t_part)
        eps = np.asarray(strain(t_now, self.p_lanes[1], lattice))[running]
        frac, bound = work_fraction(
            self.samples.n, [float(r.eps_end) for r in self.results if r is not None], eps,
            np.asarray(st.eps_max)[running], np.asarray(st.sigma).mean(0)[running], np.asarray(st.sigma_max)[running],
            self.opts.max_strain)
        return dict(done=self.done, running=int(running.sum()),
                    eps_min=float(eps.min()) if eps.size else 0.0,
                    eps_max=float(eps.max()) if eps.size else 0.0,
                    n_cut=int(np.asarray(st.n_cut)[running].sum()),
                    elapsed=elapsed, fraction=frac, bound=bound)


def _chunk_steps(iters, seconds: float, chunk_seconds: float) -> int:
    """The loop iterations of the next chunk: the last chunk's rate times ``chunk_seconds``,
    in [50, 1e6]."""
    it = max(int(iters), 1)
    return int(np.clip(it * chunk_seconds / max(seconds, 1e-6), 50, 1_000_000))


def _run_chunks(pool: _LanePool, policy: CheckpointPolicy, head, stop, report, chunk_seconds: float) -> None:
    """Advance the pool chunk by chunk until every sample is done, refilling freed lanes,
    writing the periodic checkpoint and reporting progress between chunks. Raises
    :class:`EnsembleInterrupted` on ``stop()`` (after writing the checkpoint) or Ctrl-C."""
    t0 = last_checkpoint = time.perf_counter()
    steps_per_chunk = 200
    try:
        while not pool.idle():
            if stop is not None and stop():
                if policy.enabled:
                    pool.save(policy.path, head)
                idx, part = pool.finished()
                raise EnsembleInterrupted(part, idx, policy.path)
            if policy.enabled and time.perf_counter() - last_checkpoint >= policy.every:
                pool.save(policy.path, head)
                last_checkpoint = time.perf_counter()
            tc = time.perf_counter()
            iters = pool.advance(steps_per_chunk)
            np.asarray(pool.st.status)  # wait for the chunk: its time sets the next one's length
            steps_per_chunk = _chunk_steps(iters, time.perf_counter() - tc, chunk_seconds)
            pool.refill(pool.collect())
            if report:
                report(pool.progress(time.perf_counter() - t0))
    except EnsembleInterrupted:
        raise
    except KeyboardInterrupt:  # the last periodic checkpoint (if any) stays as it is
        idx, part = pool.finished()
        raise EnsembleInterrupted(part, idx, policy.written()) from None


def default_lanes(backend: str) -> int:
    """The batch width of :func:`run_ensemble` when none is asked for: 32 on the C engine (each
    sample its own group: a wider batch costs nothing); on the pure-JAX engine 1 on a CPU, 32 on
    an accelerator. On a CPU the pure-JAX loop gains nothing from running lanes side by side
    (its cost grows in proportion to the lanes) and loses by their lock step (every lane's
    crossings, redo steps and, with the hybrid, both step variants are paid by all): one
    sample at a time was 2x faster for 4 samples and about 4x for 30 (NOTES, entry 51)."""
    if backend == "ffi" or jax.default_backend() != "cpu":
        return 32
    return 1


def _lane_count(S: int, lanes: int | None, backend: str) -> int:
    """The batch width: ``lanes`` (None: :func:`default_lanes`; at most S), a multiple of the
    kernel's SIMD width on the C kernel."""
    lanes = default_lanes(backend) if lanes is None else lanes
    return _options.lanes_for(min(S, lanes), backend) if backend == "ffi" else max(1, min(S, lanes))


def run_ensemble(k_springs, lattice: Lattice | None = None, *, lanes: int | None = None,
                 dt=None, vs=None, threshold=None, progress: bool | Callable = False,
                 chunk_seconds: float = 1.0, check: bool = True, checkpoint=None,
                 checkpoint_every: float = 60.0, keep_checkpoint: bool = False,
                 stop: Callable[[], bool] | None = None, tangents: dict | None = None, thresholds=None,
                 **options):
    """Run every sample of ``k_springs`` (samples, n_springs) to completion, load-balanced.

    ``lattice``: a :class:`jaxfrac.Lattice` (default 51 x 50) or a spring network
    (:class:`jaxfrac.physics.network.Network`, pure-JAX engine, its spring order; docs/network.md).

    ``thresholds``: per-spring threshold multipliers t (samples, n_springs) (or (n_springs,),
    shared), positive: spring i of a sample breaks when its criterion quantity exceeds the
    sample's threshold x t_i (``jaxfrac.ensemble_thresholds`` draws them per sample, as
    ``jaxfrac run --threshold-disorder`` does). None: every t is 1. Engine methods only.

    ``dt``, ``vs``, ``threshold`` may be per-sample arrays (else the options' scalars), so one
    call can mix (r, k) points with different time steps. ``lanes``: batch width (rounded to a
    multiple of the kernel's 8 or 4 lanes on the C kernel; None: :func:`default_lanes`). ``progress``: True for the
    :class:`Progress` display on stderr, or a callable receiving a dict (done, running,
    eps_min, eps_max, n_cut, elapsed, fraction: the estimated fraction of the work done or
    None, bound: whether the time left it implies is an upper bound; see
    :func:`work_fraction`).
    Returns a :class:`Result` with one entry per sample, in input order.

    ``checkpoint``: a path. If the file exists, the run resumes from it (it must be a
    checkpoint of this very run: same spring constants, options, lanes, backend, version; else
    InputError); the whole in-flight state is written there atomically every
    ``checkpoint_every`` seconds and on ``stop``, and the file is removed when the run
    completes (unless ``keep_checkpoint``). A resumed run returns the same Result, to the bit
    on the same backend, as an uninterrupted one: every sample continues from its exact state.
    Format: :mod:`jaxfrac.run.checkpoint`.
    ``stop``: polled between chunks; when it returns True the run writes its checkpoint (if
    any) and raises :class:`EnsembleInterrupted` with the finished samples.

    ``tangents``: {name: :class:`jaxfrac.Tangent`} directions of differentiation (see
    :mod:`jaxfrac.run.sensitivities`); then the call returns ``(result, sensitivities)``,
    ``sensitivities[name][field]`` the per-sample derivative of ``field`` (one of
    ``jaxfrac.run.sensitivities.FIELDS``) along that direction, in input order. The derivative is the
    pathwise one (the cut order held fixed); on the C backend the engine carries the tangents.
    """
    lattice = as_geometry(lattice)
    opts = _options.make_options(**options)
    solver, backend = _options.validate(opts, lattice)
    policy = CheckpointPolicy(checkpoint, checkpoint_every, keep_checkpoint)
    if backend == "host":
        if thresholds is not None:
            raise _options.InputError(
                f"thresholds (per-spring threshold multipliers, --threshold-disorder) are not supported by solver "
                f"{solver.name!r} (a host method); use an engine method (rk4, heun, euler, rkc)")
        _hosted.check_call(solver, tangents=tangents)
        return host_ensemble(k_springs, lattice, opts, solver, dt=dt, vs=vs, threshold=threshold, progress=progress,
                             check=check, checkpoint=policy, stop=stop)
    dtype = _options.resolve_dtype(opts.dtype)
    samples, k_max = _samples(k_springs, lattice, opts, dt, vs, threshold, thresholds)
    if opts.check_stability:
        _check_stability(samples, options, solver, lattice.stability_factor)
    spec, rec = _options.build(opts, lattice, solver, backend)
    B = _lane_count(samples.n, lanes, backend)
    dirs = _directions(tangents, samples.n, lattice)
    pool = _LanePool(spec, rec, lattice, opts, dtype, samples, dirs, B)
    head = None
    if policy.enabled:
        head = _checkpoint.header(opts, lattice, backend, dtype, B, samples.k, samples.params(),
                                  dirs.header() if dirs is not None else None, thresholds=samples.t)
        if policy.resumable():
            pool.resume(policy.path, head)
    report = Progress(samples.n) if progress is True else (progress or None)
    _run_chunks(pool, policy, head, stop, report, chunk_seconds)
    out = _complete(pool.results, policy)
    if check:
        check_result(out, opts, solver, k_max, dt=samples.dt)
    return (out, pool.sens) if dirs is not None else out


def _complete(results: list, policy: CheckpointPolicy) -> Result:
    """The completed ensemble's Result (the samples stacked in input order); its checkpoint
    is removed unless kept."""
    out = _stack(results)
    policy.finish()
    return out


class _NoLanes(eqx.Module):
    """The lane state of a host method's checkpoint: none (its samples run one at a time
    and a checkpoint holds the finished ones)."""

    none: np.ndarray


def _host_save(path, head: dict, results: list, lattice: Lattice) -> None:
    """Write a host run's checkpoint: its finished samples (the others queued, no lane state)."""
    idx, part = _finished(results)
    queue = [i for i in range(len(results)) if results[i] is None]
    _checkpoint.save(path, head, state=_NoLanes(np.zeros(0)), lane_sample=-np.ones(1, int), queue=queue,
                     k_lanes=np.zeros((1, lattice.n_springs)), p_lanes=np.zeros((4, 1)), done=idx, results=part)


def _host_resume(path, head: dict, results: list) -> None:
    """Take the finished samples of the host run's checkpoint ``path`` into ``results``."""
    ck = _checkpoint.load(path, head, _NoLanes(np.zeros(0)))
    for j, i in enumerate(ck["done"]):
        results[i] = ck["results"].sample(j)


def _host_loop(method, samples: _Samples, lattice, opts, results: list, reasons: dict, save: Callable,
               checkpoint: CheckpointPolicy, stop, report) -> None:
    """Run the unfinished samples one after another into ``results`` (failures' reasons into
    ``reasons``), with the progress report, the periodic checkpoint (``save``) and ``stop``
    (polled between samples and by the method within one); raises :class:`EnsembleInterrupted`
    on ``stop()`` or Ctrl-C."""
    S = samples.n
    t0 = last_checkpoint = time.perf_counter()
    eps_done = [float(r.eps_end) for r in results if r is not None]
    halted = [False]

    def halt():
        halted[0] = bool(stop is not None and stop())
        return halted[0]

    try:
        for i in range(S):
            if results[i] is not None:
                continue
            if halt():
                break
            done = sum(r is not None for r in results)

            def show(eps, n_cut, done=done):
                if report:
                    frac = (done + min(eps / (np.mean(eps_done) if eps_done else opts.max_strain), 0.95)) / S
                    report(dict(done=done, running=1, eps_min=eps, eps_max=eps, n_cut=n_cut,
                                elapsed=time.perf_counter() - t0, fraction=frac, bound=not eps_done))

            o = dataclasses.replace(opts, dt=float(samples.dt[i]), vs=float(samples.vs[i]),
                                    threshold=float(samples.threshold[i]))
            fields, why = method.run_sample(samples.k[i], lattice, o, report=show, stop=halt)
            if fields is None:  # stopped in the middle of this sample
                break
            results[i] = Result(**fields)
            eps_done.append(float(fields["eps_end"]))
            if why:
                reasons[i] = why
            if checkpoint.enabled and time.perf_counter() - last_checkpoint >= checkpoint.every:
                save()
                last_checkpoint = time.perf_counter()
        if halted[0]:
            if checkpoint.enabled:
                save()
            idx, part = _finished(results)
            raise EnsembleInterrupted(part, idx, checkpoint.path)
    except EnsembleInterrupted:
        raise
    except KeyboardInterrupt:
        idx, part = _finished(results)
        if checkpoint.enabled and idx:
            save()
        raise EnsembleInterrupted(part, idx, checkpoint.written()) from None
    if report:
        report(dict(done=S, running=0, eps_min=0.0, eps_max=0.0, n_cut=0, elapsed=time.perf_counter() - t0,
                    fraction=1.0, bound=False))


def host_ensemble(k_springs, lattice, opts, method, *, dt=None, vs=None, threshold=None, progress=False, check=True,
                  checkpoint: CheckpointPolicy = CheckpointPolicy(), stop=None):
    """run_ensemble on a host method (jaxfrac.engine.hosted): the samples one after another,
    with the same progress display, stop and checkpoints; a checkpoint holds the finished
    samples (a resumed run starts the interrupted sample again from its beginning)."""
    samples, _ = _samples(k_springs, lattice, opts, dt, vs, threshold)
    results: list[Result | None] = [None] * samples.n
    reasons: dict[int, str] = {}
    head = None
    if checkpoint.enabled:
        head = _checkpoint.header(opts, lattice, "host", np.float64, 1, samples.k, samples.params())
        if checkpoint.resumable():
            _host_resume(checkpoint.path, head, results)
    report = Progress(samples.n) if progress is True else (progress or None)
    save = lambda: _host_save(checkpoint.path, head, results, lattice)  # noqa: E731
    _host_loop(method, samples, lattice, opts, results, reasons, save, checkpoint, stop, report)
    out = _complete(results, checkpoint)
    if check:
        _hosted.failures(reasons)
        check_result(out, opts, method, None, dt=samples.dt)
    return out


__all__ = ["run_ensemble", "Progress", "EnsembleInterrupted"]
