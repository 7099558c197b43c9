"""Shared machinery of the reproduction scripts: (r, k) points, sweeps that write one HDF5
file per point as it finishes (a rerun skips finished points), fixed seeds, quick mode."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxfrac import RECOMMENDED

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"


#: The time integration of the experiments' runs: the recommended method
#: (:data:`jaxfrac.RECOMMENDED`: the hybrid RKC at rtol 2e-9, crossings located to 1e-6 thr;
#: NOTES 36-37: on the headline ensemble over 10x faster than the paper's, every sigma_max
#: and E_s within 1e-6 of it, the same cuts) or the paper's (RK4 at dt = 0.01, one linear redo
#: per crossing).
METHODS = {"recommended": dict(RECOMMENDED), "paper": dict(solver="rk4")}


@dataclasses.dataclass(frozen=True)
class Scale:
    """Lattice size, samples per point, wall speed and time integration of a run of the
    experiments (``method``: a key of :data:`METHODS`)."""

    cols: int = 51
    rows: int = 50
    samples: int = 30
    vs: float = 1e-3
    name: str = "full"
    method: str = "recommended"

    @property
    def dir_name(self) -> str:
        """The data directory's name: the paper's method keeps the plain name (the layout of
        earlier runs), the recommended one adds its name, so the two never mix."""
        return self.name if self.method == "paper" else f"{self.name}_{self.method}"


FULL = Scale()
QUICK = Scale(cols=11, rows=10, samples=3, vs=1e-2, name="quick")


@dataclasses.dataclass(frozen=True)
class Point:
    """One (r, k) point of a sweep and everything else that fixes its runs."""

    sweep: str
    r: float
    k: float
    scale: Scale
    criterion: str = "force"
    threshold: float | None = None
    energy_reading: str = "half"  # the energy criterion's reading (jaxfrac.Options)
    walls: str = "free"
    crack: bool = True
    dt: float = 1e-2
    max_strain: float = 2.0
    samples: int | None = None  # default: scale.samples
    snapshot_stresses: tuple = ()
    snapshot_strains: tuple = ()
    cols: int | None = None  # default: scale.cols
    rows: int | None = None
    vs: float | None = None  # default: scale.vs
    k_jitter: float = 0.0  # multiply every spring constant by 1 + k_jitter * U(-1, 1) (tie-breaking)
    seed_salt: str = ""  # added to the seed's hash when set (the size study: one seed per lattice size)
    #: per-spring threshold multipliers drawn per sample ("uniform:W" or "weibull:M",
    #: jaxfrac.ensemble_thresholds; "" none). Not in the seed: the points of one sweep that
    #: differ only in this law share their spring constants and their uniform draws (paired).
    threshold_disorder: str = ""

    @property
    def wall_speed(self) -> float:
        return self.vs or self.scale.vs

    @property
    def n_samples(self) -> int:
        return self.samples or self.scale.samples

    @property
    def shape(self) -> tuple[int, int]:
        return (self.cols or self.scale.cols, self.rows or self.scale.rows)

    @property
    def tag(self) -> str:
        t = f"r{self.r:g}_k{self.k:g}"
        if self.criterion != "force":
            t += f"_{self.criterion}{self.threshold:g}"
        elif self.threshold is not None:  # sigma* other than the default 1 (the sigma_star study)
            t += f"_sigma{self.threshold:g}"
        if self.energy_reading != "half":
            t += f"_{self.energy_reading}"
        if self.walls == "clamped":  # a variant of a fracture sweep (the youngs sweep's
            t += f"_{self.walls}"     # compressible walls are the whole sweep: not in its names)
        if self.vs:
            t += f"_vs{self.vs:g}"
        if self.k_jitter:
            t += f"_jitter{self.k_jitter:g}"
        if self.threshold_disorder:
            law, x = self.threshold_disorder.split(":")
            t += f"_{law}{float(x):g}"
        if self.dt != 1e-2:
            t += f"_dt{self.dt:g}"
        if self.cols or self.rows:
            t += f"_{self.shape[0]}x{self.shape[1]}"
        return t

    @property
    def seed(self) -> int:
        """A fixed seed per point (recorded in the file), so reruns reproduce every number."""
        text = f"{self.sweep}/{self.r:g}/{self.k:g}/{self.criterion}" + (f"/{self.seed_salt}" if self.seed_salt else "")
        h = hashlib.sha256(text.encode()).digest()
        return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def data_dir(out: Path, scale: Scale) -> Path:
    return Path(out) / scale.dir_name


def point_path(out: Path, p: Point) -> Path:
    return data_dir(out, p.scale) / p.sweep / f"{p.tag}.h5"


def spring_constants(p: Point, lattice):
    import jaxfrac as jf

    k = jf.ensemble_spring_constants(p.seed, lattice, p.r, p.k, p.n_samples)
    if p.k_jitter:
        u = np.random.default_rng(p.seed).uniform(-1.0, 1.0, np.shape(k))
        k = np.asarray(k) * (1.0 + p.k_jitter * u)
    return k


def thresholds_of(p: Point, lattice):
    """The point's threshold multipliers (samples, n_springs), or None without threshold disorder."""
    if not p.threshold_disorder:
        return None
    import jaxfrac as jf

    return jf.ensemble_thresholds(p.seed, lattice, p.threshold_disorder, p.n_samples)


#: Polled between chunks of every point's run (set by ``python -m experiments`` to its
#: signal handler): when it returns True the point checkpoints and stops.
STOP = None


def checkpoint_path(path: Path) -> Path:
    """The checkpoint of a point's run, next to its results file."""
    return Path(str(path) + ".ckpt")


def run_point(p: Point, out: Path, progress=True):
    """Run one point unless its file exists; returns the results file (read back).

    The run checkpoints to ``<file>.ckpt`` every minute (and on a stop request), so an
    interrupted point resumes where it was, with the same results to the bit."""
    import jaxfrac as jf
    from jaxfrac import io
    from jaxfrac.run.options import snapshot_targets

    path = point_path(out, p)
    if path.exists():
        return check_method(io.read_results(path), p.scale, path)
    lattice = jf.Lattice(*p.shape, crack=p.crack)
    k = spring_constants(p, lattice)
    thresholds = thresholds_of(p, lattice)
    t0 = time.perf_counter()
    res = jf.run_ensemble(k, lattice, progress=progress, checkpoint=checkpoint_path(path), keep_checkpoint=True,
                          stop=STOP, thresholds=thresholds, **point_options(p))
    attrs = dict(point_attrs(p), wall_seconds=time.perf_counter() - t0)
    io.write_results(path, res, lattice, attrs, *snapshot_targets(p.snapshot_strains, p.snapshot_stresses),
                     thresholds=thresholds)
    checkpoint_path(path).unlink(missing_ok=True)
    return io.read_results(path)


def method_options(scale: Scale) -> str:
    """The scale's run options of time integration as its files record them (attribute
    ``method_options``) and :func:`check_method` compares them."""
    return repr(METHODS[scale.method])


class MethodMismatch(RuntimeError):
    """A point's file on disk was written with another time integration than this run's."""


def check_method(results, scale: Scale, path: Path):
    """``results`` (a file read back) if it was written with the scale's method; a file from
    another method (e.g. an earlier recommended method) is refused, never mixed in."""
    written, wanted = results.attrs.get("method_options"), method_options(scale)
    if written != wanted:
        raise MethodMismatch(f"{path} was written with the method {written}, not this run's {wanted}: "
                           "move it (or the whole data directory) away, or pass another --data")
    return results


#: A dask.distributed Client (set by ``python -m experiments --scheduler``): sweeps then run
#: their unfinished points on its cluster, in blocks of samples (see :mod:`jaxfrac.sweep`).
CLIENT = None
#: Samples per cluster task (``python -m experiments --block``): a point of n samples becomes
#: ceil(n / BLOCK) tasks, each run by one worker from start to end (over the worker's cores).
BLOCK = 8


def point_options(p: Point) -> dict:
    """The run options of a point (jaxfrac.run_ensemble keywords), locally and on a cluster."""
    return dict(vs=p.wall_speed, dt=p.dt, criterion=p.criterion, threshold=p.threshold,
                energy_reading=p.energy_reading, walls=p.walls, max_strain=p.max_strain,
                snapshot_stresses=p.snapshot_stresses, snapshot_strains=p.snapshot_strains,
                **METHODS[p.scale.method])


def point_attrs(p: Point) -> dict:
    """The attributes of a point's results file."""
    return dict(r=p.r, k=p.k, k1=p.k, k2=1.0, seed=p.seed, sweep=p.sweep, scale=p.scale.name,
                criterion=p.criterion, energy_reading=p.energy_reading, walls=p.walls, k_jitter=p.k_jitter,
                dt_option=p.dt, max_strain=p.max_strain, method=p.scale.method,
                threshold_disorder=p.threshold_disorder or "none",
                method_options=method_options(p.scale), complete=True)


def _run_on_cluster(points, out: Path, progress: bool) -> None:
    """Run the points (none on disk) on CLIENT's cluster; each file is written as run_point writes it."""
    import jaxfrac as jf
    from jaxfrac import io, sweep
    from jaxfrac.run.options import snapshot_targets

    by = {}
    for p in points:
        if p.k_jitter:  # the cluster draws plain disorder; jittered checks run locally after it
            continue
        sp = sweep.SweepPoint(p.r, p.k, p.n_samples, seed=p.seed, cols=p.shape[0], rows=p.shape[1], crack=p.crack,
                              options=tuple(sorted(point_options(p).items())),
                              threshold_disorder=p.threshold_disorder or None)
        by[sp] = p

    def write(sp, res):
        p = by[sp]
        lattice = jf.Lattice(*p.shape, crack=p.crack)
        io.write_results(point_path(out, p), res, lattice, point_attrs(p),
                         *snapshot_targets(p.snapshot_strains, p.snapshot_stresses), thresholds=thresholds_of(p, lattice))

    sweep.run_sweep(list(by), out, CLIENT, block=BLOCK, progress=progress, write=write,
                    paths={sp: point_path(out, p) for sp, p in by.items()})


def run_sweep(points, out: Path, progress=True, finished_only=False):
    """Run every point (skipping finished ones), reporting points done and time left; on
    CLIENT's cluster if one is set.

    With ``finished_only``, run nothing: return the results of the points already written
    and None for the others (to summarise a long sweep while it is incomplete)."""
    points = list(points)
    if finished_only:
        return [run_point(p, out) if point_path(out, p).exists() else None for p in points]
    if CLIENT is not None:
        _run_on_cluster([p for p in points if not point_path(out, p).exists()], out, progress)
    t0, ran, results = time.perf_counter(), 0, []
    for i, p in enumerate(points):
        todo = [q for q in points[i:] if not point_path(out, q).exists()]
        if progress and todo and todo[0] == p:
            el = time.perf_counter() - t0
            eta = f", ~{el / ran * len(todo):.0f}s left" if ran else ""
            sys.stderr.write(f"[{p.sweep}] point {i + 1}/{len(points)}: {p.tag}, "
                             f"{p.n_samples} samples{eta}\n")
            ran += 1
        results.append(run_point(p, out, progress=progress))
    return results


def mean_se(x):
    x = np.asarray(x, float)
    return x.mean(), (x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0)


def collect(points, files, values_of, keys_of, row_of):
    """A study's numbers from its points and their files: ``values[outer][inner]`` =
    ``values_of(p, rf)`` ({quantity: per-sample array}) with (outer, inner) = ``keys_of(p)``;
    one row per point (``row_of(p)``, its samples, seed, wall time, and every quantity's mean
    and standard error); and the points' summed wall seconds. Returns (values, rows, wall)."""
    values, rows, wall = {}, [], 0.0
    for p, rf in zip(points, files):
        v = values_of(p, rf)
        outer, inner = keys_of(p)
        values.setdefault(outer, {})[inner] = v
        w = float(rf.attrs["wall_seconds"])
        rows.append(dict(row_of(p), samples=rf.n_samples, seed=p.seed, wall_seconds=w,
                         **{q: mean_se(x) for q, x in v.items()}))
        wall += w
    return values, rows, wall


def write_summary(out: Path, scale: Scale, name: str, summary: dict) -> Path:
    """DIR/<scale>/summary_<name>.json (numbers as JSON; dict keys such as r as strings)."""
    path = data_dir(out, scale) / f"summary_{name}.json"
    path.write_text(json.dumps(summary, indent=1, default=str))
    return path


def difference(a, b) -> tuple[float, float]:
    """<a> - <b> and its standard error. Paired (the standard error of the per-sample
    differences) when both hold the same number (> 1) of samples, which the studies give
    the same disorder draws (common random numbers); else independent (the standard errors
    added in quadrature; a one-sample point, a deterministic lattice, has none)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == len(b) and len(a) > 1:
        return mean_se(a - b)
    (ma, sa), (mb, sb) = mean_se(a), mean_se(b)
    return ma - mb, float(np.hypot(sa, sb))


def judge(diff: tuple[float, float], word_up="raises", word_down="lowers") -> str:
    """A verdict on a difference (mean, standard error): ``word_up`` / ``word_down`` when it lies
    beyond 2 standard errors (and is not zero), else "no change within 2 SE"."""
    d, se = diff
    if d > 2 * se and d > 0:
        return word_up
    if d < -2 * se and d < 0:
        return word_down
    return "no change within 2 SE"


def figure_path(name: str, scale: Scale, figdir: Path | None = None) -> Path:
    d = Path(figdir) if figdir else (FIGURES if scale.name == "full" else FIGURES / scale.name)
    d.mkdir(parents=True, exist_ok=True)
    return d / f"{name}.png"


def mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves_figure(name: str, scale: Scale, figdir, panels, curves, xlabel: str, title: str, *,
                  ylabel_suffix: str = "", log_xticks=None, width: float = 4.0, legend_size: int = 8) -> Path:
    """A study's figure: one row of ``panels`` ((quantity, y label), ...), each drawing every
    curve of ``curves`` ((label, fmt, colour, x values, one {quantity: per-sample array} per x
    value), ...) as means with standard-error bars; ``log_xticks``: a log x axis with these
    ticks. Saved as figure ``name`` (:func:`figure_path`); returns its path."""
    plt = mpl()
    fig, axes = plt.subplots(1, len(panels), figsize=(width * len(panels), 3.6))
    for ax, (q, label) in zip(axes, panels):
        for curve_label, fmt, color, x, per_x in curves:
            m = np.array([mean_se(v[q]) for v in per_x])
            ax.errorbar(x, m[:, 0], m[:, 1], fmt=fmt, color=color, capsize=3, label=curve_label)
        if log_xticks is not None:
            ax.set_xscale("log")
            ax.minorticks_off()
            ax.set_xticks(log_xticks, [f"{x:g}" for x in log_xticks])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label + ylabel_suffix)
    axes[0].legend(fontsize=legend_size)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, figure_path(name, scale, figdir))


def save_figure(fig, path: Path, dpi: int = 120) -> Path:
    """Save a figure as a small PNG (quantised to a 256-colour palette) and close it."""
    import io as _io

    from PIL import Image

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    Image.open(buf).convert("RGB").quantize(256).save(path, optimize=True)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
