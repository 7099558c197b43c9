"""Checkpoints of :func:`jaxfrac.run_ensemble`: the whole in-flight state of an ensemble in one
HDF5 file, written atomically, from which the same call resumes.

Layout (format version 3: version 2's lane state gained h, rho, n_evals and n_reject; 3 adds
the sensitivities):

Root attributes: ``format`` ("jaxfrac-checkpoint"), ``format_version``, ``jaxfrac_version``,
``created`` (UTC ISO time), and what a resuming run must match: ``options`` (the repr of the
run's :class:`jaxfrac.Options`), ``lattice`` (cols, rows, crack, crack length), ``backend``
("ffi" or "xla"), ``dtype``, ``lanes`` (the batch width B), ``n_samples``, ``k_sha256`` (SHA-256
of the (samples, n_springs) float64 spring constants: seeds, r, k or a k-file all enter
through them), ``params_sha256`` (of the per-sample dt, v_s and threshold) and ``tangents``
(the names of the sensitivity directions and the SHA-256 of their arrays; "" without).

Datasets: ``state/<field>`` every field of the lane state (:class:`jaxfrac.engine.loop.LaneState`,
lane axis last, exactly as in memory); ``lane_sample`` (B,) the sample in each lane (-1: idle);
``queue`` the samples not started yet, in the order they will start; ``k_lanes`` (B, n_springs)
and ``p_lanes`` (4, B: dt, v_s, threshold, max_strain) the lanes' parameters; ``done`` the
indices of the finished samples and ``results/<field>`` their :class:`jaxfrac.Result` fields
(axis 0 along ``done``). With sensitivities, ``extra/<name>``: the tangent lane state
(``dstate.<field>``, a leading axis over the directions), the lanes' tangent parameters
(``dk_lanes``, ``dp_lanes``) and the finished samples' sensitivities (``d.<direction>.<field>``).
With threshold multipliers, ``extra/t_lanes`` (B, n_springs): the lanes' multipliers.

The file is written to a temporary file next to it and renamed into place, so it is always a
complete checkpoint (or the previous one). A checkpoint that cannot be read or that belongs to
another run (other options, spring constants, lattice, lanes, backend or jaxfrac version) is
refused with :class:`jaxfrac.InputError` and left as it is.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import h5py
import numpy as np

from .._errors import InputError
from .._files import atomic_h5
from .._version import __version__
from ..engine.results import Result

FORMAT = "jaxfrac-checkpoint"
FORMAT_VERSION = 3

_WHAT = {"backend": "another backend", "dtype": "another precision", "lattice": "another lattice",
         "lanes": "another number of lanes", "n_samples": "another number of samples",
         "k_sha256": "other spring constants (seed, r, k or k-file)",
         "params_sha256": "other per-sample dt, v_s or threshold", "options": "other run options",
         "tangents": "other sensitivities", "thresholds_sha256": "other threshold multipliers"}


def header(opts, lattice, backend: str, dtype, lanes: int, k_all, params, tangents=None, thresholds=None) -> dict:
    """The attributes that identify a run (what a checkpoint must match to be resumed);
    ``tangents``: {name: array of the direction} of the sensitivities, or None; ``thresholds``:
    the threshold multipliers (samples, n_springs), or None."""
    tan = ""
    if tangents:
        h = hashlib.sha256()
        for name in sorted(tangents):
            h.update(name.encode())
            h.update(np.ascontiguousarray(tangents[name], np.float64).tobytes())
        tan = ",".join(sorted(tangents)) + ":" + h.hexdigest()
    return dict(options=repr(opts), tangents=tan,
                lattice=lattice.describe,
                backend=backend, dtype=str(np.dtype(dtype)), lanes=int(lanes), n_samples=int(len(k_all)),
                k_sha256=hashlib.sha256(np.ascontiguousarray(k_all, np.float64).tobytes()).hexdigest(),
                params_sha256=hashlib.sha256(np.ascontiguousarray(params, np.float64).tobytes()).hexdigest(),
                thresholds_sha256="" if thresholds is None else
                hashlib.sha256(np.ascontiguousarray(thresholds, np.float64).tobytes()).hexdigest())


def _fields(obj) -> dict:
    return {f.name: np.asarray(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def save(path, head: dict, *, state, lane_sample, queue, k_lanes, p_lanes, done, results, extra=None) -> None:
    """Write a checkpoint atomically: the run's ``head`` (:func:`header`), the lanes' ``state``
    and which sample each lane holds (``lane_sample``), the samples not started (``queue``),
    the lanes' spring constants and parameters (``k_lanes``, ``p_lanes``), the finished
    samples' indices (``done``) and their stacked Result (``results``, or None); ``extra``:
    {name: array}, the sensitivities' state."""
    with atomic_h5(path, FORMAT, FORMAT_VERSION, ".tmp") as f:
        for k, v in head.items():
            f.attrs[k] = v
        for name, a in _fields(state).items():
            f.create_dataset(f"state/{name}", data=a)
        f.create_dataset("lane_sample", data=np.asarray(lane_sample, np.int64))
        f.create_dataset("queue", data=np.asarray(queue, np.int64))
        f.create_dataset("k_lanes", data=np.asarray(k_lanes))
        f.create_dataset("p_lanes", data=np.asarray(p_lanes))
        f.create_dataset("done", data=np.asarray(done, np.int64))
        f.create_group("results")
        if results is not None:
            for name, a in _fields(results).items():
                f.create_dataset(f"results/{name}", data=a)
        f.create_group("extra")
        for name, a in (extra or {}).items():
            f.create_dataset(f"extra/{name}", data=np.asarray(a))


def load(path, head: dict, state_template):
    """Read a checkpoint of the run described by ``head``; returns a dict (state, lane_sample,
    queue, k_lanes, p_lanes, done, results) with the state rebuilt like ``state_template``.
    Raises InputError (leaving the file alone) if it cannot be read or belongs to another run."""
    path = Path(path)
    keep = "; it is left as it is: remove it to start afresh"
    try:
        with h5py.File(path, "r") as f:
            a = dict(f.attrs)
            if a.get("format") != FORMAT:
                raise InputError(f"{path} is not a jaxfrac checkpoint{keep}")
            if a.get("format_version") != FORMAT_VERSION or a.get("jaxfrac_version") != __version__:
                raise InputError(f"checkpoint {path} was written by jaxfrac {a.get('jaxfrac_version')} "
                                 f"(format {a.get('format_version')}), this is {__version__}{keep}")
            for key, what in _WHAT.items():
                if str(a.get(key)) != str(head[key]):
                    raise InputError(f"checkpoint {path} belongs to a run with {what}{keep}")
            fields = {}
            for fd in dataclasses.fields(state_template):
                t = np.asarray(getattr(state_template, fd.name))
                x = f[f"state/{fd.name}"][()]
                if x.shape != t.shape or x.dtype != t.dtype:
                    raise InputError(f"checkpoint {path}: lane state {fd.name} has shape {x.shape} "
                                     f"{x.dtype}, expected {t.shape} {t.dtype}{keep}")
                fields[fd.name] = x
            out = dict(state=fields, lane_sample=f["lane_sample"][()], queue=f["queue"][()].tolist(),
                       k_lanes=f["k_lanes"][()], p_lanes=f["p_lanes"][()], done=f["done"][()].tolist())
            res = f["results"]
            out["results"] = Result(**{fd.name: res[fd.name][()] for fd in dataclasses.fields(Result)}) \
                if out["done"] else None
            out["extra"] = {name: x[()] for name, x in f["extra"].items()}
    except InputError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise InputError(f"checkpoint {path} cannot be read ({type(e).__name__}: {e}){keep}") from None
    return out


def remove(path) -> None:
    """Delete a checkpoint (if there)."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
