"""The jaxfrac HDF5 results file: write (atomically) and read back.

Layout (format version 1; axis 0 of every per-sample dataset is the sample):

Root attributes: ``format`` ("jaxfrac-results"), ``format_version``, ``jaxfrac_version``,
``created`` (UTC ISO time), the lattice (``cols``, ``rows``, ``crack``, ``crack_length``
(-1: the default round(0.4 n)), ``n_crack``,
``n_particles``, ``n_springs``, ``H0``, ``W0``), the run options (``criterion``,
``energy_reading``, ``walls``, ``solver``, ``dtype``, ``record_every``,
``max_strain``, ...), and whatever the caller adds (``r``, ``k``, ``seed``, ``command``...).
``status_names``: JSON of the codes. ``energy_reading`` ("half" or "full"; files without it are
"half") fixes the units of ``E_r``, ``break_energy`` and ``threshold`` under the energy
criterion: "half", the elastic energy k (l - 1)^2 / 2 of the spring at its cut; "full",
k (l - 1)^2. ``jaxfrac run`` adds ``method`` (the time integration in words) and ``crossing``
("linear", "located", or "event" for the host methods: the diffrax solvers ``tsit5`` /
``kvaerno5``, whose curve points at the strain marks are the dense output at the exact mark
and whose ``energy_excess`` is measured per accepted solver step; and ``quasistatic``, whose
time is the wall displacement / (2 v_s), whose curve has a point per equilibrium, ``n_steps``
its LU factorisations, and ``energy_excess`` NaN). Their files have the same datasets. It also
adds ``backend``, the one that ran ("ffi", "xla", or "host" for those methods), and on "ffi"
``kernel_lanes``, the C kernel's lanes per group (8 with AVX-512, else 4; results of the two
builds agree to rounding, not bit for bit). With threshold disorder (``jaxfrac run
--threshold-disorder``): ``threshold_disorder`` (the law, e.g. "uniform:0.3"; "none" without)
and ``threshold_stream`` (the fold of each sample's key that drew its multipliers:
``jaxfrac.threshold_key(seed, i)``), and the dataset ``threshold_scale`` (samples x springs,
the multipliers t: spring i broke when its criterion quantity exceeded threshold x t_i).

Per-sample datasets: ``sigma_max``, ``eps_max``, ``n_cut``, ``E_s``, ``E_r``, ``n_steps``,
``n_redo`` (steps not of length dt: refined ones, every step of an adaptive method),
``n_evals`` (force evaluations), ``n_reject`` (steps an adaptive method rejected; files written
before these two have neither), ``status``, ``t_end``, ``eps_end``, ``energy_excess``, ``dt``, ``vs``,
``threshold``; curves ``eps``, ``sigma``, ``sigma_left``, ``sigma_right`` (samples x points,
NaN-padded, ``n_curve`` valid points); break events ``break_time``, ``break_eps``,
``break_sigma`` (mean stress just before the cut), ``break_energy`` (samples x max breaks,
NaN-padded) and ``break_spring`` (spring indices in the order cut, -1 padded); ``alive``
(final, samples x springs); ``xy_end`` (final positions, samples x particles x 2);
``k_springs`` (samples x springs). Snapshots (if any):
``snap_target``, ``snap_kind`` ("strain"/"stress"), ``snap_eps``, ``snap_sigma``,
``snap_taken``, ``snap_xy`` (samples x snapshots x particles x 2, positions),
``snap_alive`` and ``snap_tension`` (samples x snapshots x springs: alive mask, and the tension
k (|d| - 1) of every spring, 0 if cut).

Sensitivities (``jaxfrac run --sensitivity PARAM``, if any): ``d/<PARAM>/<NAME>`` (per sample),
the pathwise derivative of NAME (``sigma_max``, ``eps_max``, ``E_s``, ``E_r``, ``eps_end``,
``t_end``) with respect to PARAM (``k1``: the hard springs' constant, ``k2``: the soft ones',
``vs``, ``threshold``, ``dt``), the cut order held fixed; the attribute ``sensitivities`` lists
the PARAMs.

Lattice tables (shared): ``spring_xy`` (springs x 4: initial x1, y1, x2, y2), ``spring_ij``
(springs x 2, particle indices), ``spring_family`` (0 vertical, 1 lower, 2 upper diagonal),
``particle_xy`` (particles x 2, initial). Spring and particle orders are those of
:class:`jaxfrac.Lattice`.

Files are written to a temporary file in the same directory and renamed into place, so a
file is either complete or absent. They are created with the permissions the umask gives any
new file (0644 under umask 022), not those of a private temporary file.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ._files import atomic_h5, check_writable, discard_temporary, new_temporary  # noqa: F401  (io's API)
from .engine.results import Result
from .engine.state import STATUS_NAMES
from .physics.lattice import Lattice

FORMAT = "jaxfrac-results"
FORMAT_VERSION = 1

_SCALARS = ("sigma_max", "eps_max", "n_cut", "E_s", "E_r", "n_steps", "n_redo", "n_evals", "n_reject", "status",
            "t_end", "eps_end", "energy_excess", "dt", "vs", "threshold")
_BREAKS = {"break_time": "break_time", "break_eps": "break_eps", "break_sigma": "break_sigma",
           "break_energy": "break_energy"}


def _batched(res: Result) -> Result:
    import jax

    if np.ndim(res.sigma_max) == 0:
        return jax.tree.map(lambda x: np.asarray(x)[None], res)
    return jax.tree.map(np.asarray, res)


def write_results(path, res: Result, lattice: Lattice, attrs: dict | None = None,
                  snap_target=(), snap_kind=(), sensitivities: dict | None = None, thresholds=None) -> Path:
    """Write an ensemble (or single) Result to ``path`` atomically; returns the path.
    ``sensitivities``: {PARAM: {NAME: per-sample array}} (run_ensemble's second result with
    tangents), written as ``d/PARAM/NAME``; ``thresholds``: the samples' threshold multipliers
    (samples, n_springs), written as ``threshold_scale``."""
    res = _batched(res)
    path = Path(path)
    with atomic_h5(path, FORMAT, FORMAT_VERSION) as f:
        f.attrs["status_names"] = json.dumps({str(k): v for k, v in STATUS_NAMES.items()})
        for k, v in dict(cols=lattice.cols, rows=lattice.rows, crack=lattice.crack,
                         crack_length=-1 if lattice.crack_length is None else lattice.crack_length,
                         n_crack=lattice.n_crack, n_particles=lattice.n_particles,
                         n_springs=lattice.n_springs, H0=lattice.H0, W0=lattice.W0).items():
            f.attrs[k] = v
        for k, v in (attrs or {}).items():
            f.attrs[k] = v if v is not None else "none"
        gz = dict(compression="gzip", compression_opts=4, shuffle=True)
        for name in _SCALARS:
            f.create_dataset(name, data=np.asarray(getattr(res, name)))
        n_curve = np.asarray(res.n_curve)
        P = max(int(n_curve.max()), 1)
        f.create_dataset("n_curve", data=n_curve)
        f.create_dataset("eps", data=res.curve_eps[:, :P], **gz)
        f.create_dataset("sigma", data=np.asarray(res.curve_sigma)[:, :P], **gz)
        f.create_dataset("sigma_left", data=res.curve_sigma_left[:, :P], **gz)
        f.create_dataset("sigma_right", data=res.curve_sigma_right[:, :P], **gz)
        M = max(int(np.asarray(res.n_cut).max()), 1)
        for name, field in _BREAKS.items():
            f.create_dataset(name, data=getattr(res, field)[:, :M], **gz)
        f.create_dataset("break_spring", data=res.break_spring[:, :M].astype(np.int32), **gz)
        f.create_dataset("alive", data=res.alive.astype(bool), **gz)
        f.create_dataset("xy_end", data=res.xy_end, **gz)
        f.create_dataset("k_springs", data=res.k_springs, **gz)
        if thresholds is not None:
            f.create_dataset("threshold_scale", data=np.asarray(thresholds, float).reshape(np.shape(res.k_springs)),
                             **gz)
        f.create_dataset("spring_xy", data=lattice.spring_xy)
        f.create_dataset("spring_ij", data=lattice.spring_ij.astype(np.int32))
        f.create_dataset("spring_family", data=lattice.spring_family.astype(np.int8))
        f.create_dataset("particle_xy", data=lattice.xy)
        if sensitivities:
            f.attrs["sensitivities"] = ",".join(sensitivities)
            for param, fields in sensitivities.items():
                for name, x in fields.items():
                    f.create_dataset(f"d/{param}/{name}", data=np.asarray(x, float))
        if np.shape(res.snap_eps)[-1]:
            f.create_dataset("snap_target", data=np.asarray(snap_target, float))
            f.create_dataset("snap_kind", data=np.asarray(snap_kind, dtype="S6"))
            for name in ("snap_eps", "snap_sigma", "snap_taken"):
                f.create_dataset(name, data=getattr(res, name))
            f.create_dataset("snap_xy", data=res.snap_xy, **gz)
            f.create_dataset("snap_alive", data=res.snap_alive.astype(bool), **gz)
            f.create_dataset("snap_tension", data=res.snap_tension, **gz)
    return path


class ResultsFile:
    """A results file read back: ``attrs`` (dict), ``lattice``, and datasets by name."""

    def __init__(self, path):
        self.path = Path(path)
        with h5py.File(self.path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise ValueError(f"{path} is not a jaxfrac results file")
            self.attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
            self.data = {}
            f.visititems(lambda k, x: self.data.__setitem__(k, x[()]) if isinstance(x, h5py.Dataset) else None)
        a = self.attrs
        crack_len = int(a.get("crack_length", -1))
        self.lattice = Lattice(int(a["cols"]), int(a["rows"]), bool(a["crack"]), None if crack_len < 0 else crack_len)

    def __getitem__(self, name):
        return self.data[name]

    def __contains__(self, name):
        return name in self.data

    @property
    def n_samples(self) -> int:
        return len(self.data["sigma_max"])

    def curve(self, i: int):
        n = int(self.data["n_curve"][i])
        return self.data["eps"][i, :n], self.data["sigma"][i, :n]


def read_results(path) -> ResultsFile:
    """Open a jaxfrac results file (everything is read into memory)."""
    return ResultsFile(path)
