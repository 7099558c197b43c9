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
from ..physics.disorder import check_k
from ..physics.lattice import Lattice
from ..engine.results import Result, lanes_to_result
from .prepare import check_result, grid_lanes
from ..engine.loop import init_lanes, run_lanes
from ..engine.state import RUNNING, LaneParams, LaneState, Recording, RunSpec, strain
from . import checkpoint as _checkpoint


@functools.partial(jax.jit, static_argnums=(0,))
def _init(spec: RunSpec, rec: Recording, par: LaneParams, k_grid, active):
    return init_lanes(spec, rec, par, k_grid, active)


@functools.partial(jax.jit, static_argnums=(0,), donate_argnums=(3,))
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


def work_fraction(n_samples: int, eps_finished, eps_running, eps_peak, sigma_now, sigma_peak, max_strain):
    """Estimated fraction of an ensemble's work done, from the strain reached.

    A finished sample counts 1, a pending one 0, a running one ``min(eps / eps_f, 0.95)``,
    with ``eps_f`` the expected final strain: the mean final strain of the finished samples;
    before any finishes, ``END_OVER_PEAK`` times the mean peak strain of the running samples
    past their stress peak (stress below 90% of its maximum); before that, ``max_strain``
    (then the time left is an upper bound). Returns (fraction, is_upper_bound), or
    (None, False) when nothing can be said.
    """
    eps_running = np.asarray(eps_running, float)
    past = (np.asarray(sigma_now) < 0.9 * np.asarray(sigma_peak)) & (np.asarray(sigma_peak) > 0)
    if len(eps_finished):
        eps_f, bound = float(np.mean(eps_finished)), False
    elif past.any():
        eps_f, bound = END_OVER_PEAK * float(np.asarray(eps_peak)[past].mean()), False
    else:
        eps_f, bound = float(max_strain), True
    if not eps_f > 0:
        return None, False
    done = len(eps_finished) + float(np.minimum(eps_running / eps_f, 0.95).sum())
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


def run_ensemble(k_springs, lattice: Lattice | None = None, *, lanes: int = 32,
                 dt=None, vs=None, threshold=None, progress: bool | Callable = False,
                 chunk_seconds: float = 1.0, check: bool = True, checkpoint=None,
                 checkpoint_every: float = 60.0, keep_checkpoint: bool = False,
                 stop: Callable[[], bool] | None = None, tangents: dict | None = None, **options):
    """Run every sample of ``k_springs`` (samples, n_springs) to completion, load-balanced.

    ``dt``, ``vs``, ``threshold`` may be per-sample arrays (else the options' scalars), so one
    call can mix (r, k) points with different time steps. ``lanes``: batch width (rounded to a
    multiple of the kernel's 8 or 4 lanes on the C kernel). ``progress``: True for the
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
    lattice = lattice or Lattice()
    opts = _options.make_options(**options)
    solver, backend = _options.validate(opts)
    if backend == "host":
        _hosted.check_call(solver, tangents=tangents)
        return host_ensemble(k_springs, lattice, opts, solver, dt=dt, vs=vs, threshold=threshold, progress=progress,
                              check=check, checkpoint=checkpoint, checkpoint_every=checkpoint_every,
                              keep_checkpoint=keep_checkpoint, stop=stop)
    dtype = _options.resolve_dtype(opts.dtype)
    k_all = np.asarray(k_springs, float)
    k_max = check_k(k_all, lattice, batched=True)
    S = k_all.shape[0]
    dts = _param_array(opts.dt if dt is None else dt, S, "dt")
    vss = _param_array(opts.vs if vs is None else vs, S, "vs")
    thrs = _param_array(opts.threshold_value if threshold is None else threshold, S, "threshold")
    if opts.check_stability:
        for i in range(S):
            _options.check_stability(_options.make_options(**{**options, "dt": float(dts[i])}), solver,
                                     float(k_all[i].max()))
    spec, rec = _options.build(opts, lattice, solver, backend)
    B = _options.lanes_for(min(S, lanes), backend) if backend == "ffi" else max(1, min(S, lanes))
    names = list(tangents or {})
    T = len(names)
    if T:  # the directions per sample: dk (T, S, n_springs), d(dt, vs, threshold) (T, 3, S)
        dk_all = np.zeros((T, S, lattice.n_springs))
        dq_all = np.zeros((T, 3, S))
        for t, name in enumerate(names):
            d = tangents[name]
            if not isinstance(d, _sensitivity.Tangent):
                raise TypeError(f"tangents[{name!r}] must be a jaxfrac.Tangent, not {type(d).__name__}")
            if d.k is not None:
                dk_all[t] = np.broadcast_to(np.asarray(d.k, float), (S, lattice.n_springs))
            dq_all[t] = [_param_array(getattr(d, x), S, f"tangent {name!r} {x}", positive=False) for x in ("dt", "vs", "threshold")]
        dk_lanes = np.zeros((T, B, lattice.n_springs))
        dp_lanes = np.zeros((T, 4, B))
        sens = {name: {f: np.full(S, np.nan) for f in _sensitivity.FIELDS} for name in names}

    lane_sample = -np.ones(B, int)
    queue = list(range(S))
    results: list[Result | None] = [None] * S
    k_lanes = np.zeros((B, lattice.n_springs))
    p_lanes = np.zeros((4, B))
    p_lanes[:] = [[opts.dt], [opts.vs], [opts.threshold_value], [opts.max_strain]]

    def to_params():
        return LaneParams(*(jnp.asarray(p_lanes[i], dtype) for i in range(4)))

    def assign(lanes_to_fill):
        for lane in lanes_to_fill:
            i = queue.pop(0)
            lane_sample[lane] = i
            k_lanes[lane] = k_all[i]
            p_lanes[:, lane] = [dts[i], vss[i], thrs[i], opts.max_strain]
            if T:
                dk_lanes[:, lane] = dk_all[:, i]
                dp_lanes[:, :3, lane] = dq_all[:, :, i]

    def tangent_lanes():
        """The lanes' tangent parameters (LaneParams, leading axis the directions) and grid k."""
        dpar = LaneParams(*(jnp.asarray(dp_lanes[:, i], dtype) for i in range(4)))
        return dpar, jnp.stack([grid_lanes(lattice, dk_lanes[t], B, dtype) for t in range(T)])

    def init(mask):
        if not T:
            return _init(spec, rec, par, kg, jnp.asarray(mask)), None
        return _sensitivity.init(spec, rec, par, kg, jnp.asarray(mask), *tangent_lanes())

    first = list(range(min(B, S)))
    assign(first)
    kg = grid_lanes(lattice, k_lanes, B, dtype)
    par = to_params()
    st, dst = init(lane_sample >= 0)
    head = None
    if checkpoint is not None:
        head = _checkpoint.header(opts, lattice, backend, dtype, B, k_all, np.stack([dts, vss, thrs]),
                                  {name: np.concatenate([dk_all[t].ravel(), dq_all[t].ravel()])
                                   for t, name in enumerate(names)} if T else None)
        if Path(checkpoint).exists():
            ck = _checkpoint.load(checkpoint, head, st)
            st = LaneState(**{name: jnp.asarray(x) for name, x in ck["state"].items()})
            lane_sample[:] = ck["lane_sample"]
            queue[:] = ck["queue"]
            k_lanes[:] = ck["k_lanes"]
            p_lanes[:] = ck["p_lanes"]
            for j, i in enumerate(ck["done"]):
                results[i] = ck["results"].sample(j)
            if T:
                ex = ck["extra"]
                dst = {name: jnp.asarray(ex[f"dstate.{name}"]) for name in dst}
                dk_lanes[:], dp_lanes[:] = ex["dk_lanes"], ex["dp_lanes"]
                for name in names:
                    for f in _sensitivity.FIELDS:
                        sens[name][f][:] = ex[f"d.{name}.{f}"]
            kg = grid_lanes(lattice, k_lanes, B, dtype)
            par = to_params()

    def samples_done():
        return _finished(results)

    def save_checkpoint():
        extra = None
        if T:
            extra = {f"dstate.{name}": np.asarray(x) for name, x in dst.items()}
            extra.update(dk_lanes=dk_lanes, dp_lanes=dp_lanes)
            extra.update({f"d.{name}.{f}": sens[name][f] for name in names for f in _sensitivity.FIELDS})
        done, results_done = samples_done()
        _checkpoint.save(checkpoint, head, state=jax.tree.map(np.asarray, st), lane_sample=lane_sample, queue=queue,
                         k_lanes=k_lanes, p_lanes=p_lanes, done=done, results=results_done, extra=extra)

    report = Progress(S) if progress is True else (progress or None)
    t0 = last_checkpoint = time.perf_counter()
    steps_per_chunk = 200
    done = sum(r is not None for r in results)
    try:
        while True:
            running = np.asarray(st.status) == RUNNING
            if not running.any() and not queue:
                break
            if stop is not None and stop():
                if checkpoint is not None:
                    save_checkpoint()
                idx, part = samples_done()
                raise EnsembleInterrupted(part, idx, checkpoint)
            if checkpoint is not None and time.perf_counter() - last_checkpoint >= checkpoint_every:
                save_checkpoint()
                last_checkpoint = time.perf_counter()
            tc = time.perf_counter()
            if T:
                st, iters, dst = _sensitivity.advance(spec, rec, par, st, tangent_lanes()[0], dst, steps_per_chunk,
                                                      bool(queue))
            else:
                st, iters = _advance(spec, rec, par, st, steps_per_chunk, bool(queue))
            status = np.asarray(st.status)
            el = time.perf_counter() - tc
            it = max(int(iters), 1)
            steps_per_chunk = int(np.clip(it * chunk_seconds / max(el, 1e-6), 50, 1_000_000))
            finished = [ln for ln in range(B) if lane_sample[ln] >= 0 and status[ln] != RUNNING]
            if finished:
                res = _gather(spec, st, par, kg, tuple(finished))
                res = jax.tree.map(np.asarray, res)
                if T:
                    dres = _sensitivity.gather(spec, st, par, kg, dst, tangent_lanes()[0], tuple(finished))
                    for t, name in enumerate(names):
                        for f in _sensitivity.FIELDS:
                            sens[name][f][lane_sample[finished]] = np.asarray(dres[f])[t]
                for j, ln in enumerate(finished):
                    results[lane_sample[ln]] = res.sample(j)
                    lane_sample[ln] = -1
                done += len(finished)
                refill = finished[: len(queue)]
                if refill:
                    assign(refill)
                    mask = np.zeros(B, bool)
                    mask[refill] = True
                    kg = grid_lanes(lattice, k_lanes, B, dtype)
                    par = to_params()
                    fresh, dfresh = init(mask)
                    st = _merge(jnp.asarray(mask), fresh, st)
                    if T:
                        dst = _sensitivity.merge(jnp.asarray(mask), dfresh, dst)
            if report:
                run_lanes_ = lane_sample >= 0
                t_now = np.asarray(st.n_full) * p_lanes[0] + np.asarray(st.t_part)
                eps = np.asarray(strain(t_now, p_lanes[1], lattice))[run_lanes_]
                frac, bound = work_fraction(
                    S, [float(r.eps_end) for r in results if r is not None], eps,
                    np.asarray(st.eps_max)[run_lanes_], np.asarray(st.sigma).mean(0)[run_lanes_], np.asarray(st.sigma_max)[run_lanes_],
                    opts.max_strain)
                report(dict(done=done, running=int(run_lanes_.sum()),
                            eps_min=float(eps.min()) if eps.size else 0.0,
                            eps_max=float(eps.max()) if eps.size else 0.0,
                            n_cut=int(np.asarray(st.n_cut)[run_lanes_].sum()),
                            elapsed=time.perf_counter() - t0, fraction=frac, bound=bound))
    except EnsembleInterrupted:
        raise
    except KeyboardInterrupt:  # the last periodic checkpoint (if any) stays as it is
        idx, part = samples_done()
        raise EnsembleInterrupted(part, idx, checkpoint if checkpoint and Path(checkpoint).exists() else None) from None
    out = _stack(results)
    if checkpoint is not None and not keep_checkpoint:
        _checkpoint.remove(checkpoint)
    if check:
        check_result(out, opts, solver, k_max, dt=dts)
    return (out, sens) if T else out


class _NoLanes(eqx.Module):
    """The lane state of a host method's checkpoint: none (its samples run one at a time
    and a checkpoint holds the finished ones)."""

    none: np.ndarray


def host_ensemble(k_springs, lattice, opts, method, *, dt=None, vs=None, threshold=None, progress=False, check=True,
                   checkpoint=None, checkpoint_every=60.0, keep_checkpoint=False, stop=None):
    """run_ensemble on a host method (jaxfrac.engine.hosted): the samples one after another,
    with the same progress display, stop and checkpoints; a checkpoint holds the finished
    samples (a resumed run starts the interrupted sample again from its beginning)."""
    import dataclasses

    k_all = np.asarray(k_springs, float)
    check_k(k_all, lattice, batched=True)
    S = k_all.shape[0]
    dts = _param_array(opts.dt if dt is None else dt, S, "dt")
    vss = _param_array(opts.vs if vs is None else vs, S, "vs")
    thrs = _param_array(opts.threshold_value if threshold is None else threshold, S, "threshold")
    results: list[Result | None] = [None] * S
    reasons: dict[int, str] = {}
    head, template = None, _NoLanes(np.zeros(0))
    if checkpoint is not None:
        head = _checkpoint.header(opts, lattice, "host", np.float64, 1, k_all, np.stack([dts, vss, thrs]))
        if Path(checkpoint).exists():
            ck = _checkpoint.load(checkpoint, head, template)
            for j, i in enumerate(ck["done"]):
                results[i] = ck["results"].sample(j)

    def samples_done():
        return _finished(results)

    def save_checkpoint():
        idx, part = samples_done()
        queue = [i for i in range(S) if results[i] is None]
        _checkpoint.save(checkpoint, head, state=template, lane_sample=-np.ones(1, int), queue=queue,
                         k_lanes=np.zeros((1, lattice.n_springs)), p_lanes=np.zeros((4, 1)), done=idx, results=part)

    report = Progress(S) if progress is True else (progress or None)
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

            o = dataclasses.replace(opts, dt=float(dts[i]), vs=float(vss[i]), threshold=float(thrs[i]))
            fields, why = method.run_sample(k_all[i], lattice, o, report=show, stop=halt)
            if fields is None:  # stopped in the middle of this sample
                break
            results[i] = Result(**fields)
            eps_done.append(float(fields["eps_end"]))
            if why:
                reasons[i] = why
            if checkpoint is not None and time.perf_counter() - last_checkpoint >= checkpoint_every:
                save_checkpoint()
                last_checkpoint = time.perf_counter()
        if halted[0]:
            if checkpoint is not None:
                save_checkpoint()
            idx, part = samples_done()
            raise EnsembleInterrupted(part, idx, checkpoint)
    except EnsembleInterrupted:
        raise
    except KeyboardInterrupt:
        idx, part = samples_done()
        if checkpoint is not None and idx:
            save_checkpoint()
        raise EnsembleInterrupted(part, idx, checkpoint if checkpoint and Path(checkpoint).exists() else None) from None
    if report:
        report(dict(done=S, running=0, eps_min=0.0, eps_max=0.0, n_cut=0, elapsed=time.perf_counter() - t0,
                    fraction=1.0, bound=False))
    out = _stack(results)
    if checkpoint is not None and not keep_checkpoint:
        _checkpoint.remove(checkpoint)
    if check:
        _hosted.failures(reasons)
        check_result(out, opts, method, None, dt=dts)
    return out


__all__ = ["run_ensemble", "Progress", "EnsembleInterrupted"]
