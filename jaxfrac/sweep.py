"""Sweeps over (r, k) points on dask.distributed: ``jaxfrac sweep``.

The unit of work is a *block*: a run of consecutive samples of one point
(:func:`run_block`, a plain function a dask worker executes). The client submits every block of
every point not yet on disk, collects the blocks as they finish and writes each point's HDF5
file once, when its last block arrives, under the name ``jaxfrac run`` gives it
(``run_r{r}_k{k}.h5``). Sample i of a point always has the disorder
``fold_in(PRNGKey(seed), i)``, whichever block or worker runs it, and samples are independent,
so the file equals that of ``jaxfrac run`` with the same seed (to the bit on the same backend).

dask reruns the blocks of a worker that dies on another worker (a block is a pure function of
its inputs), and the client keeps exactly one result per block: nothing is lost or duplicated.
Workers build or load the C kernel for their own CPU (the cache keys on the CPU's flags; first
builds on a shared cache are serialised by a lock).

Needs ``dask[distributed]`` (``pip install "jaxfrac[cluster]"``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

from ._errors import InputError


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One (r, k) point of a sweep: its disorder (seed, samples, exact count), lattice and the
    run options (a dict of :func:`jaxfrac.run_ensemble` keywords)."""

    r: float
    k: float
    samples: int
    seed: int = 0
    exact: bool = False
    cols: int = 51
    rows: int = 50
    crack: bool = True
    options: tuple = ()  # sorted (name, value) pairs
    lanes: int | None = None  # None: run_ensemble's default_lanes
    #: per-spring threshold multipliers ("uniform:W" or "weibull:M", drawn per sample as
    #: ``jaxfrac run --threshold-disorder`` draws them) or None
    threshold_disorder: str | None = None
    #: a spring network instead of the paper's lattice: a builder's name (of cols x rows;
    #: ``random`` seeded by ``network_seed``) or a network file, as ``jaxfrac run --network``
    network: str | None = None
    network_seed: int | None = None

    @property
    def tag(self) -> str:
        return f"r{self.r:g}_k{self.k:g}"

    def filename(self) -> str:
        """The file name ``jaxfrac run`` writes for this point by default."""
        return f"run_{self.tag}.h5"


def parse_list(text: str, name: str) -> list[float]:
    """'0,0.1,0.2' -> [0.0, 0.1, 0.2] (InputError naming ``name`` on a bad entry)."""
    try:
        out = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{name} takes comma-separated numbers, got {text!r}") from None
    if not out:
        raise InputError(f"{name} is empty")
    return out


def blocks(n_samples: int, size: int) -> list[tuple[int, int]]:
    """[start, stop) ranges covering 0..n_samples-1 in blocks of at most ``size``."""
    return [(i, min(i + size, n_samples)) for i in range(0, n_samples, size)]


def _lattice(p: SweepPoint):
    """The point's geometry: the paper's lattice, or its network's engine geometry."""
    import jaxfrac as jf

    if p.network is None:
        return jf.Lattice(p.cols, p.rows, crack=p.crack)
    from .network_io import network_from_spec
    from .physics.geometry import as_geometry

    return as_geometry(network_from_spec(p.network, p.cols, p.rows, seed=p.network_seed, crack=p.crack))


def spring_constants(p: SweepPoint, start: int, stop: int) -> np.ndarray:
    """Spring constants of samples start..stop-1 of a point (the convention of ``jaxfrac run``)."""
    from .physics.disorder import ensemble_spring_constants

    return ensemble_spring_constants(p.seed, _lattice(p), p.r, p.k, stop - start, exact=p.exact, start=start)


def thresholds(p: SweepPoint, start: int, stop: int) -> np.ndarray | None:
    """Threshold multipliers of samples start..stop-1 (the convention of ``jaxfrac run``), or None."""
    if not p.threshold_disorder:
        return None
    from .physics.disorder import ensemble_thresholds

    return ensemble_thresholds(p.seed, _lattice(p), p.threshold_disorder, stop - start, start=start)


def run_block(p: SweepPoint, start: int, stop: int):
    """Run samples start..stop-1 of a point to completion (on whatever process calls it: a dask
    worker); returns (start, stop, Result as NumPy arrays)."""
    import jax

    import jaxfrac as jf

    opts = dict(p.options)
    if opts.get("dtype", "float64") == "float64":
        jf.enable_x64()
    res = jf.run_ensemble(spring_constants(p, start, stop), _lattice(p), lanes=p.lanes,
                          thresholds=thresholds(p, start, stop), **opts)
    return start, stop, jax.tree.map(np.asarray, res)


def _pin_plugin():
    """A dask WorkerPlugin pinning each local worker process to one core, before JAX starts
    (so each worker's thread pool has one thread and the workers do not oversubscribe)."""
    from dask.distributed import WorkerPlugin

    class PinToCore(WorkerPlugin):
        name = "jaxfrac-pin-to-core"

        def setup(self, worker):
            try:
                cores = sorted(os.sched_getaffinity(0))
                os.sched_setaffinity(0, {cores[int(worker.name) % len(cores)]})
            except (AttributeError, ValueError, TypeError, OSError):
                pass

    return PinToCore()


def local_client(n_workers: int | None = None):
    """A Client on an embedded LocalCluster sized to the machine: one single-threaded worker
    process per available core, each pinned to its core; no dashboard."""
    from dask.distributed import Client, LocalCluster

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = n_workers or cores
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    if n <= cores:
        client.register_plugin(_pin_plugin())
    return client


def run_sweep(points, out_dir, client, *, block: int = 8, attrs=None, progress=True, on_block=None,
              write=None, paths: dict | None = None) -> dict:
    """Run every point not yet on disk through ``client`` (a dask.distributed Client) in
    blocks of ``block`` samples; write each point's HDF5 file under ``out_dir`` when its last
    block arrives. ``attrs(point)`` gives the file's attributes; ``on_block(point, start, stop)``
    is called after each block is received (tests use it); ``write(point, result)`` and
    ``paths`` ({point: file}) replace the default writer and file names (the experiments use
    their own). Returns {point: path} for every point, including the skipped ones."""
    from dask.distributed import as_completed

    from . import io

    out_dir = Path(out_dir)
    paths = dict(paths) if paths is not None else {p: out_dir / p.filename() for p in points}
    if len(set(paths.values())) < len(paths):
        raise InputError("two points of the sweep would write the same file")
    todo = [p for p in points if not paths[p].exists()]
    if progress:
        for p in points:
            if p not in todo:
                sys.stderr.write(f"[sweep] {p.tag}: {paths[p]} exists, skipped\n")
    if not todo:
        return paths
    if write is None:
        from .run.options import snapshot_targets

        def write(p, res):
            o = dict(p.options)
            targets = snapshot_targets(o.get("snapshot_strains", ()), o.get("snapshot_stresses", ()))
            io.write_results(paths[p], res, _lattice(p), attrs(p) if attrs else {}, *targets,
                             thresholds=thresholds(p, 0, p.samples))

    parts: dict = {p: {} for p in todo}
    n_blocks = {p: len(blocks(p.samples, block)) for p in todo}
    futures, owner = [], {}
    tag = f"{os.getpid()}-{time.time_ns()}"
    for i, p in enumerate(todo):
        for a, b in blocks(p.samples, block):
            fut = client.submit(run_block, p, a, b, key=f"jaxfrac-block-{i}-{p.tag}-{a}-{b}-{tag}", pure=False)
            futures.append(fut)
            owner[fut.key] = p
    t0, written = time.perf_counter(), 0
    try:
        for fut in as_completed(futures):
            p = owner[fut.key]
            a, b, res = fut.result()
            parts[p].setdefault(a, res)  # one result per block, whatever happened on the way
            if on_block:
                on_block(p, a, b)
            if len(parts[p]) == n_blocks[p]:
                import jax

                res = jax.tree.map(lambda *xs: np.concatenate(xs), *[parts[p][s] for s in sorted(parts[p])])
                write(p, res)
                written += 1
                parts[p] = None
            if progress:
                done = sum(len(v) if v is not None else n_blocks[q] for q, v in parts.items())
                total = sum(n_blocks.values())
                sys.stderr.write(f"[sweep] {p.tag}: samples {a}-{b - 1} done | blocks {done}/{total} | "
                                 f"points written {written}/{len(todo)} | {time.perf_counter() - t0:.0f}s\n")
    finally:
        for f in futures:
            f.release()
    return paths


__all__ = ["SweepPoint", "run_sweep", "run_block", "local_client", "parse_list", "blocks"]
