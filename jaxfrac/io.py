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
:class:`jaxfrac.Lattice`. A spring network's run (attribute ``geometry = "network"``, with
``network_sha1``; no ``cols``, ``rows``, ``crack``, ``crack_length``) carries its network
instead: ``particle_xy``, ``spring_ij``, ``spring_xy``, ``wall`` (particles, -1 / 0 / +1),
``rest_length``, ``crack`` (springs, bool) and, if it has them, ``network_threshold``, in the
network's own orders; :class:`ResultsFile` reads it back as a
:class:`jaxfrac.physics.network.Network` (its ``lattice``).

Storage: every dataset of at least ``COMPRESS_MIN_BYTES`` (4 KiB) is chunked (one sample per
chunk, and one snapshot, at most ``CHUNK_BYTES`` = 1 MiB: :func:`chunk_shape`) and compressed
with the deflate (gzip) filter, level 4, after the byte shuffle (``COMPRESSION``): lossless,
built into every HDF5 library, so any HDF5 tool reads the file and the arrays read back bit for
bit. Smaller datasets are contiguous. Readers need not know: h5py decompresses on read.

Files are written to a temporary file in the same directory and renamed into place, so a
file is either complete or absent. They are created with the permissions the umask gives any
new file (0644 under umask 022), not those of a private temporary file.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import h5py
import numpy as np

from ._files import atomic_h5, check_writable, discard_temporary, new_temporary  # noqa: F401  (io's API)
from .engine.results import Result
from .engine.state import STATUS_NAMES
from .physics.lattice import Lattice
from .physics.network import Network

FORMAT = "jaxfrac-results"
FORMAT_VERSION = 1

_SCALARS = ("sigma_max", "eps_max", "n_cut", "E_s", "E_r", "n_steps", "n_redo", "n_evals", "n_reject", "status",
            "t_end", "eps_end", "energy_excess", "dt", "vs", "threshold")
_BREAKS = {"break_time": "break_time", "break_eps": "break_eps", "break_sigma": "break_sigma",
           "break_energy": "break_energy"}


#: The filter of every dataset of at least COMPRESS_MIN_BYTES: deflate (gzip) level 4 after the
#: byte shuffle, lossless, and built into every HDF5 library (h5dump, h5py, netCDF-4, MATLAB,
#: HDFView...), unlike LZF, which only h5py and PyTables ship (benchmarks/NOTES.md 45).
COMPRESSION = dict(compression="gzip", compression_opts=4, shuffle=True)
#: Smaller datasets (the per-sample scalars of a small ensemble) stay contiguous.
COMPRESS_MIN_BYTES = 4096
#: The most bytes in one chunk (HDF5's default chunk cache is 1 MiB per dataset).
CHUNK_BYTES = 1 << 20


def chunk_shape(shape, itemsize: int, per_sample: bool = False, per_snapshot: bool = False) -> tuple:
    """The chunks of a dataset: one sample per chunk along axis 0 (``per_sample``; and one
    snapshot along axis 1, ``per_snapshot``), the other axes whole, the longest of them then
    halved until a chunk holds at most CHUNK_BYTES; so one sample's curve or snapshot is read
    (and decompressed) without touching the others."""
    c = list(shape)
    lead = min(int(per_sample) + int(per_snapshot), len(c) - 1)  # a 1-d per-sample array stays whole
    for i in range(lead):
        c[i] = 1
    while int(np.prod(c)) * itemsize > CHUNK_BYTES:
        i = max(range(len(c)), key=lambda j: c[j])
        if c[i] == 1:
            break
        c[i] = (c[i] + 1) // 2
    return tuple(max(int(x), 1) for x in c)


def _put(f, name: str, data, per_sample: bool = False, per_snapshot: bool = False):
    """Create dataset ``name``: chunked (:func:`chunk_shape`) and filtered (COMPRESSION) if it
    holds at least COMPRESS_MIN_BYTES, else contiguous."""
    data = np.asarray(data)
    if data.ndim == 0 or data.nbytes < COMPRESS_MIN_BYTES or not COMPRESSION:
        return f.create_dataset(name, data=data)
    chunks = chunk_shape(data.shape, data.dtype.itemsize, per_sample, per_snapshot)
    return f.create_dataset(name, data=data, chunks=chunks, **COMPRESSION)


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
        network = not isinstance(lattice, Lattice)
        if network:  # a spring network (jaxfrac.physics.geometry.NetworkGeometry): its tables below
            head = dict(geometry="network", network_sha1=lattice.digest, n_crack=len(lattice.crack_springs),
                        n_particles=lattice.n_particles, n_springs=lattice.n_springs, H0=lattice.H0, W0=lattice.W0)
        else:
            head = dict(cols=lattice.cols, rows=lattice.rows, crack=lattice.crack,
                        crack_length=-1 if lattice.crack_length is None else lattice.crack_length,
                        n_crack=lattice.n_crack, n_particles=lattice.n_particles,
                        n_springs=lattice.n_springs, H0=lattice.H0, W0=lattice.W0)
        for k, v in head.items():
            f.attrs[k] = v
        for k, v in (attrs or {}).items():
            f.attrs[k] = v if v is not None else "none"
        put = functools.partial(_put, f)
        for name in _SCALARS:
            put(name, np.asarray(getattr(res, name)), per_sample=True)
        n_curve = np.asarray(res.n_curve)
        P = max(int(n_curve.max()), 1)
        put("n_curve", n_curve, per_sample=True)
        put("eps", res.curve_eps[:, :P], per_sample=True)
        put("sigma", np.asarray(res.curve_sigma)[:, :P], per_sample=True)
        put("sigma_left", res.curve_sigma_left[:, :P], per_sample=True)
        put("sigma_right", res.curve_sigma_right[:, :P], per_sample=True)
        M = max(int(np.asarray(res.n_cut).max()), 1)
        for name, field in _BREAKS.items():
            put(name, getattr(res, field)[:, :M], per_sample=True)
        put("break_spring", res.break_spring[:, :M].astype(np.int32), per_sample=True)
        put("alive", res.alive.astype(bool), per_sample=True)
        put("xy_end", res.xy_end, per_sample=True)
        put("k_springs", res.k_springs, per_sample=True)
        if thresholds is not None:
            put("threshold_scale", np.asarray(thresholds, float).reshape(np.shape(res.k_springs)),
                per_sample=True)
        put("spring_xy", lattice.spring_xy)
        put("spring_ij", lattice.spring_ij.astype(np.int32))
        if network:
            put("wall", lattice.wall.astype(np.int8))
            put("rest_length", lattice.rest)
            put("crack", lattice.crack)
            if lattice.threshold is not None:
                put("network_threshold", lattice.threshold)
        else:
            put("spring_family", lattice.spring_family.astype(np.int8))
        put("particle_xy", lattice.xy)
        if sensitivities:
            f.attrs["sensitivities"] = ",".join(sensitivities)
            for param, fields in sensitivities.items():
                for name, x in fields.items():
                    put(f"d/{param}/{name}", np.asarray(x, float), per_sample=True)
        if np.shape(res.snap_eps)[-1]:
            put("snap_target", np.asarray(snap_target, float))
            put("snap_kind", np.asarray(snap_kind, dtype="S6"))
            for name in ("snap_eps", "snap_sigma", "snap_taken"):
                put(name, getattr(res, name), per_sample=True)
            put("snap_xy", res.snap_xy, per_sample=True, per_snapshot=True)
            put("snap_alive", res.snap_alive.astype(bool), per_sample=True, per_snapshot=True)
            put("snap_tension", res.snap_tension, per_sample=True, per_snapshot=True)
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
        if a.get("geometry") == "network":  # the network the run ran (jaxfrac.physics.network.Network)
            d = self.data
            self.lattice = Network(d["particle_xy"], d["spring_ij"].astype(np.int64), d["wall"].astype(np.int64),
                                   d["rest_length"], d["crack"].astype(bool), d.get("network_threshold"),
                                   float(a["H0"]), float(a["W0"]))
            return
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
