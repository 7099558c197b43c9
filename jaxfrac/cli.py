"""The ``jaxfrac`` command line: ``jaxfrac run`` (an ensemble at one (r, k) point, written to
HDF5 with a figure), ``jaxfrac sweep``, ``jaxfrac plot FILE.h5``, and ``jaxfrac network export``
/ ``check`` (network files, ``docs/network.md``)."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from pathlib import Path

import numpy as np

from .engine.diffrax_loop import SOLVERS as DIFFRAX_SOLVERS
from .engine.kernel import BACKENDS
from .engine.state import CROSSINGS
from .methods.base import METHODS, names
from .physics.criteria import CRITERIA, ENERGY_READINGS
from .physics.forces import WALLS
from .physics.network import BUILDERS as NETWORK_BUILDERS
from .run.options import RECOMMENDED, Options

HOSTED = names(host=True)  # the host-driven methods: quasistatic and the diffrax solvers
ENGINE_ADAPTIVE = names(adaptive=True, host=False)  # the engines' adaptive methods: rkc, stabilized4


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise SystemExit(f"jaxfrac: error: {message}")


def _positive(name):
    def f(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--{name} must be a number, got {s!r}") from None
        if not (v > 0 and np.isfinite(v)):
            raise argparse.ArgumentTypeError(f"--{name} must be positive, got {s}")
        return v

    return f


def _run_flags(r) -> None:
    """The flags that fix the runs of a point (shared by run and sweep). Their defaults and
    choices are read from :class:`jaxfrac.Options` and the tables the options are checked
    against (criteria, readings, walls, crossings, backends, the method registry)."""
    o = Options()
    r.add_argument("--samples", type=int, default=None, help="disorder samples (default 30)")
    r.add_argument("--seed", type=int, default=0, help="PRNG seed; sample i uses fold_in(PRNGKey(seed), i)")
    r.add_argument("--exact-count", action="store_true", help="exactly round(r N) soft springs per sample")
    r.add_argument("--vs", type=_positive("vs"), default=o.vs, help=f"wall speed (default {o.vs:g})")
    r.add_argument("--dt", type=_positive("dt"), default=o.dt, help=f"time step (default {o.dt:g})")
    r.add_argument("--cols", type=int, default=51, help="columns C (default 51)")
    r.add_argument("--rows", type=int, default=50, help="rows n (default 50)")
    r.add_argument("--criterion", choices=list(CRITERIA), default=o.criterion)
    r.add_argument("--energy-reading", choices=list(ENERGY_READINGS), default=o.energy_reading,
                   help="energy criterion: break when k (l - l0)^2 / 2 > e* ('half', MODEL.md, default) "
                        "or when k (l - l0)^2 > e* ('full'); E_r is counted in the same units")
    r.add_argument("--threshold", type=_positive("threshold"), default=None,
                   help="breaking threshold (default 1 for force, 5 for energy)")
    r.add_argument("--walls", choices=list(WALLS), default=o.walls)
    r.add_argument("--network", type=str, default=None, metavar="FILE|NAME",
                   help="run a spring network instead of the paper's lattice: a network file (.npz or .h5, "
                        "docs/network.md) or a builder's name (triangular, triangular90, random; of --cols x --rows, "
                        "random with --network-seed); runs on the pure-JAX engine (backend auto or xla); spring "
                        "constants, --k-file and every result in the network's spring order")
    r.add_argument("--network-seed", type=int, default=None, help="--network random: the network's seed (default 0)")
    r.add_argument("--network-per-sample", action="store_true",
                   help="--network random: every sample its own random network, seeded from the sample's key "
                        "(jaxfrac.physics.disorder.network_seed), each run and written on its own: OUT becomes "
                        "OUT_s{i}.h5 per sample (a rerun skips the samples written)")
    r.add_argument("--sample-start", type=int, default=0, help=argparse.SUPPRESS)  # the first sample's index
    r.add_argument("--threshold-disorder", type=str, default=None, metavar="LAW",
                   help="a threshold per spring: spring i breaks when its criterion quantity exceeds threshold x t_i, "
                        "t_i drawn per sample (from an independent fold of the sample's key, so the spring constants "
                        "stay those of --seed) by LAW: uniform:W (t uniform in [1-W, 1+W], 0 <= W < 1) or weibull:M "
                        "(Weibull modulus M > 0, mean 1); default none (every t is 1); engine methods only")
    r.add_argument("--solver", choices=list(METHODS), default="rkc",
                   help=f"time integrator: rkc (default: the recommended method, jaxfrac.RECOMMENDED: the adaptive "
                        f"{'hybrid ' if RECOMMENDED['solver'].hybrid else ''}Runge-Kutta-Chebyshev at rtol "
                        f"{RECOMMENDED['solver'].rtol:g} with {RECOMMENDED['crossing']} crossings; --dt is then its "
                        "first step and its step after each cut), or rk4 (the paper's method, with --dt), heun, euler; "
                        "or diffrax's tsit5 (explicit) or kvaerno5 (implicit), adaptive between break events located "
                        "by diffrax's root find (much slower: the independent check); or quasistatic, the v_s -> 0 "
                        "limit (equilibria at fixed walls; --vs then only sets the time axis)")
    r.add_argument("--rtol", type=_positive("rtol"), default=None,
                   help=f"rkc, tsit5, kvaerno5: relative (and, unless --atol, absolute) error tolerance (default "
                        f"{RECOMMENDED['solver'].rtol:g} for rkc, 1e-9 for the diffrax solvers)")
    r.add_argument("--atol", type=_positive("atol"), default=None, help="rkc, tsit5, kvaerno5: absolute tolerance (lengths in l0)")
    r.add_argument("--hybrid", action=argparse.BooleanOptionalAction, default=None,
                   help="rkc: RK4 with its embedded error estimate wherever the step lies within RK4's stability "
                        "interval (the post-cut transients), RKC2 elsewhere (default; --no-hybrid: RKC2 throughout)")
    r.add_argument("--crossing", choices=list(CROSSINGS), default=None,
                   help="break time: one redo at the linearly interpolated crossing (the paper's; default "
                        "with rk4, heun, euler) or redo steps until the cut spring is within --crossing-tol "
                        "of the threshold (default with rkc)")
    r.add_argument("--crossing-tol", type=_positive("crossing-tol"), default=o.crossing_tol,
                   help=f"located crossings: |s - threshold| <= this x threshold (default {o.crossing_tol:g})")
    r.add_argument("--no-crack", action="store_true", help="start without the initial crack")
    r.add_argument("--max-strain", type=_positive("max-strain"), default=o.max_strain)
    r.add_argument("--record-every", type=_positive("record-every"), default=o.record_every,
                   help=f"strain interval of the recorded curve (default {o.record_every:g})")
    r.add_argument("--snapshot-strain", type=_positive("snapshot-strain"), action="append", default=[],
                   help="save positions at this strain (> 0, repeatable)")
    r.add_argument("--snapshot-stress", type=_positive("snapshot-stress"), action="append", default=[],
                   help="save positions when the stress first reaches this value (> 0, repeatable)")
    r.add_argument("--max-breaks", type=int, default=o.max_breaks)
    r.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    r.add_argument("--backend", choices=list(BACKENDS), default=o.backend)
    r.add_argument("--lanes", type=int, default=None,
                   help="samples computed side by side (default 32 on the C engine, 1 on the pure-JAX engine on a CPU)")
    r.add_argument("--no-plot", action="store_true", help="do not write the PNG figure of each results file")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxfrac", description="Fracture of disordered spring lattices (Urabe & Takesue).")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run an ensemble of disorder samples at one (r, k) point")
    r.add_argument("--r", type=float, default=0.1, help="fraction of soft springs (default 0.1)")
    r.add_argument("--k", type=float, default=10.0, help="hard/soft spring constant ratio k >= 1 (default 10)")
    _run_flags(r)
    r.add_argument("--k-file", type=str, default=None,
                   help=".npy of spring constants: one row per sample, or one row (one sample), "
                        "in the spring order of the HDF5 spring table")
    r.add_argument("--out", type=str, default=None, help="HDF5 output (default results/run_r{r}_k{k}.h5)")
    r.add_argument("--checkpoint-every", type=_positive("checkpoint-every"), default=60.0,
                   help="seconds between checkpoints (OUT.ckpt; the same command resumes from it; default 60)")
    r.add_argument("--sensitivity", action="append", default=[], metavar="PARAM",
                   choices=["k1", "k2", "vs", "threshold", "dt"],
                   help="also the derivatives of sigma_max, eps_max, E_s, E_r with respect to PARAM "
                        "(repeatable): k1 (the hard springs' constant, --k), k2 (the soft ones'), vs, "
                        "threshold, dt (fixed-step solvers); written as d/PARAM/NAME per sample, the cut "
                        "order held fixed (forward mode, carried by the engine)")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--progress-every", type=_positive("progress-every"), default=30.0,
                   help="when stderr is not a terminal: seconds between progress lines (default 30)")
    w = sub.add_parser("sweep", help="run a grid of (r, k) points on dask.distributed (local or a cluster)")
    w.add_argument("--r", type=str, default="0.1", help="fractions of soft springs, comma-separated (default 0.1)")
    w.add_argument("--k", type=str, default="10", help="k values, comma-separated (default 10)")
    _run_flags(w)
    w.add_argument("--out", type=str, default="results",
                   help="directory of the points' files, named as jaxfrac run names them (default results)")
    w.add_argument("--scheduler", type=str, default=None,
                   help="address of a running dask scheduler (default: a local cluster on this machine)")
    w.add_argument("--workers", type=int, default=None,
                   help="workers of the local cluster (default: one per core)")
    w.add_argument("--block", type=int, default=8, help="samples per unit of work (default 8)")
    w.add_argument("--quiet", action="store_true", help="no progress lines")
    nt = sub.add_parser("network", help="spring networks as files: export a builder's network, check a file")
    nsub = nt.add_subparsers(dest="network_cmd", required=True, parser_class=_Parser)
    ne = nsub.add_parser("export", help="write a builder's network (.npz or .h5, docs/network.md)")
    ne.add_argument("name", choices=list(NETWORK_BUILDERS),
                    help="triangular (the paper's lattice; --angle 90 turns it), triangular90, or random (Delaunay)")
    ne.add_argument("-o", "--out", required=True, help="output file, .npz or .h5")
    ne.add_argument("--cols", type=int, default=51, help="size: the paper's columns C (default 51)")
    ne.add_argument("--rows", type=int, default=50, help="size: the paper's rows n (default 50)")
    ne.add_argument("--angle", type=int, choices=[0, 90], default=None, help="triangular: 0 (default) or 90 degrees")
    ne.add_argument("--seed", type=int, default=None, help="random: the network's seed (default 0)")
    ne.add_argument("--min-spacing", type=_positive("min-spacing"), default=None,
                    help="random: minimum particle spacing (default 0.7: mean spring length 1)")
    ne.add_argument("--no-crack", action="store_true", help="no initial crack")
    ne.add_argument("--crack-depth", type=_positive("crack-depth"), default=None,
                    help="the crack's depth from the top edge (default the paper's, round(0.4 n) / 2)")
    ne.add_argument("--crack-x", type=float, default=None, help="x of the crack's vertical segment (default the builder's)")
    ne.add_argument("--plot", type=str, default=None, metavar="PNG", help="also draw the network to PNG")
    nc = nsub.add_parser("check", help="read a network file, check it, print its counts")
    nc.add_argument("file")
    nc.add_argument("--plot", type=str, default=None, metavar="PNG", help="also draw the network to PNG")
    pl = sub.add_parser("plot", help="stress-strain curves and the crack pattern of a results file")
    pl.add_argument("file")
    pl.add_argument("--sample", type=int, default=0)
    pl.add_argument("--snapshot", type=int, default=None, help="draw this snapshot instead of the end")
    pl.add_argument("--out", type=str, default=None, help="PNG (default: FILE with .png)")
    return p


def _validate_run(a):
    if not (0.0 <= a.r <= 1.0):
        raise SystemExit(f"jaxfrac: error: --r must lie in [0, 1], got {a.r}")
    if not (a.k >= 1.0) or not np.isfinite(a.k):
        raise SystemExit(f"jaxfrac: error: --k must be >= 1 (k1 >= k2 = 1), got {a.k}")
    if a.samples is not None and a.samples < 1:
        raise SystemExit(f"jaxfrac: error: --samples must be >= 1, got {a.samples}")
    if a.cols < 6 or a.rows < 4:
        raise SystemExit(f"jaxfrac: error: the lattice needs --cols >= 6 and --rows >= 4, got {a.cols} x {a.rows}")
    if a.energy_reading != "half" and a.criterion != "energy":
        raise SystemExit("jaxfrac: error: --energy-reading applies to --criterion energy only")
    if (a.lanes is not None and a.lanes < 1) or a.max_breaks < 1:
        raise SystemExit("jaxfrac: error: --lanes and --max-breaks must be >= 1")
    if a.hybrid is not None and a.solver != "rkc":
        flag = "--hybrid" if a.hybrid else "--no-hybrid"
        raise SystemExit(f"jaxfrac: error: {flag} applies to --solver rkc, not {a.solver}")
    if a.solver in HOSTED:
        if a.crossing is not None:
            raise SystemExit(f"jaxfrac: error: --crossing does not apply to --solver {a.solver} (it locates every "
                             "crossing itself)")
        if a.float32:
            raise SystemExit(f"jaxfrac: error: --solver {a.solver} runs in float64 only")
        if a.sensitivity:
            raise SystemExit(f"jaxfrac: error: --sensitivity needs an engine method (rkc, rk4, heun, euler), not "
                             f"--solver {a.solver}")
        if getattr(a, "threshold_disorder", None):
            raise SystemExit(f"jaxfrac: error: --threshold-disorder needs an engine method (rkc, rk4, heun, euler), "
                             f"not --solver {a.solver}")
    if getattr(a, "threshold_disorder", None):
        from ._errors import InputError
        from .physics.disorder import parse_threshold_disorder

        try:
            parse_threshold_disorder(a.threshold_disorder)
        except InputError as e:
            raise SystemExit(f"jaxfrac: error: --threshold-disorder: {e}") from None


def _solver(a):
    """--solver as run_ensemble takes it: a fixed-step solver's name, or the RKC of the
    recommended method (jaxfrac.RECOMMENDED) with --hybrid / --no-hybrid applied (--rtol and
    --atol are applied by the run options)."""
    if a.solver != "rkc":
        return a.solver
    rkc = RECOMMENDED["solver"]
    return rkc if a.hybrid is None else dataclasses.replace(rkc, hybrid=a.hybrid)


def _run_options(a) -> dict:
    """The run_ensemble keywords of a run or sweep command line."""
    return dict(vs=a.vs, dt=a.dt, threshold=a.threshold, criterion=a.criterion,
                energy_reading=a.energy_reading, walls=a.walls, solver=_solver(a), rtol=a.rtol, atol=a.atol,
                crossing="linear" if a.solver in HOSTED else _crossing(a), crossing_tol=a.crossing_tol,
                max_strain=a.max_strain,
                record_every=a.record_every,
                snapshot_strains=tuple(a.snapshot_strain), snapshot_stresses=tuple(a.snapshot_stress),
                max_breaks=a.max_breaks, dtype="float32" if a.float32 else "float64", backend=a.backend)


def _method_text(a) -> str:
    """The time integration in words, e.g. 'rk4 dt = 0.01, linear crossings'."""
    if a.solver in ENGINE_ADAPTIVE or a.solver in DIFFRAX_SOLVERS:
        method = METHODS[a.solver]() if a.solver in ENGINE_ADAPTIVE and a.solver != "rkc" else \
            (_solver(a) if a.solver == "rkc" else None)
        rtol = (method.rtol if method else 1e-9) if a.rtol is None else a.rtol
        atol = rtol if a.atol is None else a.atol
        name = (f"rkc{' hybrid (RK4(3) where RK4 is stable)' if method.hybrid else ''}" if a.solver == "rkc" else
                a.solver) if method else f"diffrax {a.solver}"
        step = f"{name} rtol = {rtol:g}, atol = {atol:g}, first step {a.dt:g}"
    else:
        step = f"{a.solver} dt = {a.dt:g}"
    if a.solver == "quasistatic":
        return "quasi-static limit v_s -> 0 (equilibria at fixed walls, relaxation cascades; jaxfrac.QuasiStatic())"
    if a.solver in DIFFRAX_SOLVERS:
        return f"{step}, crossings as events (diffrax root find)"
    tol = f" to {a.crossing_tol:g} thr" if _crossing(a) == "located" else ""
    return f"{step}, {_crossing(a)} crossings{tol}"


def _crossing(a) -> str:
    """--crossing, or its default: located for the engines' adaptive methods (rkc, stabilized4),
    the paper's linear redo otherwise (the diffrax solvers ignore it: "event" in the files they
    write)."""
    if a.solver in HOSTED:
        return "event"
    return a.crossing or (RECOMMENDED["crossing"] if a.solver in ENGINE_ADAPTIVE else "linear")


def _attrs(a, r, k, k1) -> dict:
    """The attributes of a point's results file (run and sweep write the same)."""
    return dict(r=r, k=k, k1=k1, k2=1.0, seed=a.seed, exact_count=a.exact_count, criterion=a.criterion,
                energy_reading=a.energy_reading, walls=a.walls, solver=a.solver, method=_method_text(a),
                crossing=_crossing(a), crossing_tol=a.crossing_tol, dtype="float32" if a.float32 else "float64",
                record_every=a.record_every, max_strain=a.max_strain,
                command="jaxfrac " + " ".join(sys.argv[1:]), complete=True, **_threshold_attrs(a),
                **_network_attrs(a))


def _network_attrs(a) -> dict:
    """--network's source (the network's tables are in the file itself), or nothing; a
    sample of --network-per-sample also records its index (``sample``)."""
    if a.network is None:
        return {}
    seed = dict(network_seed=0 if a.network_seed is None else a.network_seed) if a.network == "random" else {}
    per = dict(sample=a.sample_start) if getattr(a, "per_sample", False) else {}
    return dict(network=a.network, **seed, **per)


def _threshold_attrs(a) -> dict:
    """The threshold disorder's attributes: its law ("none" without) and the fold of each
    sample's key that drew it."""
    from jaxfrac.physics.disorder import THRESHOLD_STREAM

    if not a.threshold_disorder:
        return dict(threshold_disorder="none")
    return dict(threshold_disorder=a.threshold_disorder, threshold_stream=THRESHOLD_STREAM)


def _run_geometry(a):
    """The geometry ``jaxfrac run`` runs: the paper's lattice (--cols, --rows, --no-crack), or
    --network: a file or a builder's network (engine geometry, jaxfrac.physics.geometry)."""
    import jaxfrac as jf

    if a.network is None:
        if a.network_seed is not None:
            raise SystemExit("jaxfrac: error: --network-seed applies to --network random")
        return jf.Lattice(a.cols, a.rows, crack=not a.no_crack)
    from jaxfrac import network_io
    from jaxfrac.physics import geometry, network

    if a.network_seed is not None and a.network != "random":
        raise SystemExit(f"jaxfrac: error: --network-seed applies to --network random, not "
                         f"{a.network if a.network in network.BUILDERS else 'a file'}")
    net = network_io.network_from_spec(a.network, a.cols, a.rows, seed=a.network_seed, crack=not a.no_crack)
    pad = getattr(a, "pad", None)  # --network-per-sample: every sample's network padded to one shape
    return geometry.as_geometry(net) if pad is None else geometry.NetworkGeometry(net, pad=pad)


def _check_early(a, options: dict, out: Path, lattice=None) -> str:
    """Refuse, before anything runs, the options and outputs that would otherwise fail only
    at the end: invalid run options, a time step past the stability bound, an output (or its
    figure) that cannot be written. Returns the backend that will run ("ffi", "xla" or "host",
    as ``_options.validate`` resolves it)."""
    import jaxfrac as jf
    from jaxfrac import io
    from jaxfrac.run import options as _options

    try:
        opts = _options.make_options(**options)
        solver, backend = _options.validate(opts, lattice)
        if not a.k_file:
            _options.check_stability(opts, solver, max(a.k, 1.0),
                                     _options.LAMBDA_FACTOR if lattice is None else lattice.stability_factor)
        io.check_writable(out)
        if not a.no_plot:
            io.check_writable(out.with_suffix(".png"))
    except jf.JaxfracError as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    return backend


def _standard_error(x) -> float:
    """The standard error of the mean of the samples x (NaN for one sample)."""
    x = np.asarray(x, float)
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _out_path(a) -> Path:
    """The results file of ``jaxfrac run``: --out, or results/run_r<r>_k<k>.h5."""
    return Path(a.out or f"results/run_r{a.r:g}_k{a.k:g}.h5")


def _summary(res, lattice, sens=None, stream=None):
    stream = stream or sys.stdout  # looked up at the call (a redirected sys.stdout is honoured)

    def row(name, x):
        x = np.asarray(x, float)
        se = _standard_error(x)
        stream.write(f"  {name:<21} {x.mean():>12.5g} {se:>12.3g} {x.min():>12.5g} {x.max():>12.5g}\n")

    stream.write(f"  {'':<21} {'mean':>12} {'std.err.':>12} {'min':>12} {'max':>12}\n")
    row("sigma_max", res.sigma_max)
    row("eps_max", res.eps_max)
    row("N_cut", res.n_cut)
    row("E_s", res.E_s)
    row("E_r", res.E_r)
    row("steps", res.n_steps)
    for param, fields in (sens or {}).items():
        for name in ("sigma_max", "eps_max", "E_s", "E_r"):
            row(f"d{name}/d{param}", fields[name])
    names, counts = np.unique(res.status_names(), return_counts=True)
    stream.write("  runs ended: " + ", ".join(f"{c} {n}" for n, c in zip(names, counts)) + "\n")


def _run_per_sample(a) -> int:
    """``jaxfrac run --network random --network-per-sample``: sample i runs on its own random
    network (seed network_seed(--seed, i)) with the disorder of sample i, as ``jaxfrac run``
    with one sample, into OUT_s{i}.h5; the samples already written are skipped."""
    if a.network != "random" or a.k_file or a.network_seed is not None:
        raise SystemExit("jaxfrac: error: --network-per-sample needs --network random, and neither --k-file nor "
                         "--network-seed (each sample's network seed comes from its key)")
    from jaxfrac import io, network_io
    from jaxfrac.physics.disorder import network_seed
    from jaxfrac.physics.geometry import common_padding

    S = 30 if a.samples is None else a.samples
    out = _out_path(a)
    paths = [out.with_name(f"{out.stem}_s{i}{out.suffix or '.h5'}") for i in range(S)]
    todo = [i for i, path in enumerate(paths) if not path.exists()]
    # the samples' networks padded to one shape: one compiled program for all of them
    pad = common_padding([network_io.network_from_spec(a.network, a.cols, a.rows, seed=network_seed(a.seed, i),
                                                       crack=not a.no_crack) for i in todo]) if todo else None
    for i, path in enumerate(paths):
        if path.exists():
            print(f"sample {i}: {path} exists, skipped")
            continue
        b = argparse.Namespace(**{**vars(a), "samples": 1, "sample_start": i, "network_seed": network_seed(a.seed, i),
                                  "network_per_sample": False, "per_sample": True, "out": str(path), "pad": pad})
        print(f"sample {i + 1}/{S}: its own random network (seed {b.network_seed})")
        status = cmd_run(b)
        if status:
            return status
    files = [io.read_results(p) for p in paths]
    print(f"{S} samples, each on its own network: files {paths[0].name} .. {paths[-1].name}")
    for name in ("sigma_max", "E_s", "n_cut"):
        x = np.array([float(f[name][0]) for f in files])
        print(f"  {name:<10} mean {x.mean():.5g}  std.err. {_standard_error(x):.3g}")
    return 0


def _run_spring_constants(a, lattice):
    """(k (samples, n_springs), soft (the drawn soft-spring mask, or None for --k-file), the
    line that says where k came from): --k-file's rows, checked, or the (r, k) disorder drawn
    from --seed."""
    if not a.k_file:
        from jaxfrac.physics.disorder import ensemble_soft

        soft = ensemble_soft(a.seed, lattice, a.r, 30 if a.samples is None else a.samples, exact=a.exact_count,
                             start=a.sample_start)
        return np.where(soft, 1.0, float(a.k)), soft, f"r = {a.r}, k = {a.k}, seed {a.seed}"
    try:
        k = np.load(a.k_file)
    except (OSError, ValueError) as e:
        raise SystemExit(f"jaxfrac: error: cannot read --k-file {a.k_file}: {e}") from None
    from jaxfrac.physics.disorder import check_spring_constants

    try:
        k = check_spring_constants(k, lattice)
    except ValueError as e:
        raise SystemExit(f"jaxfrac: error: --k-file: {e}") from None
    if a.samples is not None and a.samples != len(k):
        raise SystemExit(f"jaxfrac: error: --samples {a.samples} but --k-file has {len(k)} rows")
    return k, None, f"k-file {a.k_file}"


def _run_tangents(a, soft, k):
    """The tangents of --sensitivity (one per parameter, in the order given), or None."""
    if not a.sensitivity:
        return None
    from jaxfrac.run import sensitivities as _sensitivity

    params = list(dict.fromkeys(a.sensitivity))
    if soft is None and {"k1", "k2"} & set(params):
        raise SystemExit("jaxfrac: error: --sensitivity k1/k2 needs the (r, k) disorder, not --k-file")
    return {p: _sensitivity.for_parameter(p, soft, k) for p in params}


def _say_interrupted(why: str, e, out: Path) -> None:
    """The lines an interrupted run leaves on stderr: what was written, where to resume."""
    if e.done is not None:
        print(f"\n{why}: {len(e.indices)} finished samples written to {out}", file=sys.stderr)
    else:
        print(f"\n{why}: no sample had finished; no results written", file=sys.stderr)
    if e.checkpoint is not None:
        print(f"checkpoint in {e.checkpoint}: rerun the same command to resume", file=sys.stderr)


def cmd_run(a) -> int:
    _validate_run(a)
    if a.network_per_sample:
        return _run_per_sample(a)
    import jaxfrac as jf
    from jaxfrac import io, plot
    from jaxfrac.run.ensemble import EnsembleInterrupted, Progress, run_ensemble

    if not a.float32:
        jf.enable_x64()
    try:
        lattice = _run_geometry(a)
    except (ValueError, TypeError, jf.JaxfracError) as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    options = _run_options(a)
    out = _out_path(a)
    backend = _check_early(a, options, out, lattice)
    k, soft, source = _run_spring_constants(a, lattice)
    thresholds = None
    if a.threshold_disorder:
        from jaxfrac.physics.disorder import ensemble_thresholds

        thresholds = ensemble_thresholds(a.seed, lattice, a.threshold_disorder, len(k), start=a.sample_start)
        source += f", threshold disorder {a.threshold_disorder}"
    tangents = _run_tangents(a, soft, k)
    attrs = _attrs(a, a.r if not a.k_file else "k-file", a.k if not a.k_file else "k-file", a.k)
    # the backend that runs (and the C kernel's lanes per group: its two builds agree to rounding)
    attrs["backend"] = backend
    if backend == "ffi":
        attrs["kernel_lanes"] = jf.engine.kernel.lanes()
    from jaxfrac.run.options import snapshot_targets

    snap_target, snap_kind = snapshot_targets(options["snapshot_strains"], options["snapshot_stresses"])
    where = (f"a {lattice.cols} x {lattice.rows} lattice ({lattice.n_particles} particles, {lattice.n_springs} springs)"
             if isinstance(lattice, jf.Lattice) else f"the {a.network} {lattice.describe}")
    print(f"jaxfrac {jf.__version__}: {len(k)} samples on {where}, {source}, "
          f"v_s = {a.vs:g}, {_method_text(a)}, {a.criterion} criterion"
          f"{' (' + a.energy_reading + ' reading)' if a.criterion == 'energy' else ''}, {a.walls} walls")
    from jaxfrac.run import checkpoint as _checkpoint
    from jaxfrac.run.signals import GracefulStop

    ckpt = Path(str(out) + ".ckpt")
    if ckpt.exists():
        print(f"resuming from the checkpoint {ckpt}")
    t0 = time.perf_counter()
    with GracefulStop() as stop:
        try:
            progress = False if a.quiet else Progress(len(k), every=a.progress_every)
            res = run_ensemble(k, lattice, lanes=a.lanes, progress=progress, checkpoint=ckpt,
                               checkpoint_every=a.checkpoint_every, keep_checkpoint=True, stop=stop,
                               tangents=tangents, thresholds=thresholds, **options)
            sens = None
            if tangents:
                res, sens = res
        except EnsembleInterrupted as e:
            why = "interrupted" if stop.signum is None else signal.Signals(stop.signum).name
            if e.done is not None:
                attrs.update(complete=False, samples_done=np.asarray(e.indices))
                io.write_results(out, e.done, lattice, attrs, snap_target, snap_kind,
                                 thresholds=None if thresholds is None else thresholds[np.asarray(e.indices)])
            _say_interrupted(why, e, out)
            return 130 if stop.signum is None else stop.exit_status
        except jf.JaxfracError as e:
            raise SystemExit(f"jaxfrac: error: {e}") from None
    wall = time.perf_counter() - t0
    attrs["wall_seconds"] = wall
    with GracefulStop():  # a signal now waits for the file (a second one exits at once)
        io.write_results(out, res, lattice, attrs, snap_target, snap_kind, sensitivities=sens, thresholds=thresholds)
        _checkpoint.remove(ckpt)
    print(f"done in {wall:.1f} s; results in {out}")
    _summary(res, lattice, sens)
    if not a.no_plot:
        png = out.with_suffix(".png")
        plot.figure_results(io.read_results(out), 0, png)
        print(f"figure in {png}")
    return 0


def cmd_sweep(a) -> int:
    import jaxfrac as jf
    from jaxfrac import io

    try:
        from jaxfrac import sweep
    except ImportError as e:
        raise SystemExit(f"jaxfrac: error: jaxfrac sweep needs dask.distributed ({e}); "
                         "pip install 'jaxfrac[cluster]'") from None
    if a.network_per_sample:
        raise SystemExit("jaxfrac: error: --network-per-sample is an option of jaxfrac run, not of sweep")
    try:
        rs, ks = sweep.parse_list(a.r, "--r"), sweep.parse_list(a.k, "--k")
    except jf.InputError as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    for r in rs:
        _validate_run(argparse.Namespace(**{**vars(a), "r": r, "k": ks[0]}))
    for k in ks:
        _validate_run(argparse.Namespace(**{**vars(a), "r": rs[0], "k": k}))
    if a.block < 1 or (a.workers is not None and a.workers < 1):
        raise SystemExit("jaxfrac: error: --block and --workers must be >= 1")
    if not a.float32:
        jf.enable_x64()
    options = _run_options(a)
    out_dir = Path(a.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise SystemExit(f"jaxfrac: error: --out {out_dir} is not a directory")
    try:
        lattice = _run_geometry(a)
    except (ValueError, TypeError, jf.JaxfracError) as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    check = argparse.Namespace(**{**vars(a), "k": max(ks), "k_file": None, "no_plot": True})
    _check_early(check, options, out_dir / "run_r0_k1.h5", None if a.network is None else lattice)
    samples = 30 if a.samples is None else a.samples
    points = [sweep.SweepPoint(r, k, samples, a.seed, a.exact_count, a.cols, a.rows, not a.no_crack,
                               tuple(sorted(options.items())), a.lanes, a.threshold_disorder, a.network,
                               a.network_seed) for r in rs for k in ks]
    from dask.distributed import Client

    t0 = time.perf_counter()
    try:
        client = Client(a.scheduler, timeout="20s") if a.scheduler else sweep.local_client(a.workers)
    except (OSError, TimeoutError, ValueError) as e:
        raise SystemExit(f"jaxfrac: error: cannot reach the dask scheduler {a.scheduler}: {e}") from None
    n_workers = len(client.scheduler_info()["workers"])
    where = f"a {a.cols} x {a.rows} lattice" if a.network is None else f"the {a.network} {lattice.describe}"
    print(f"jaxfrac {jf.__version__}: sweep of {len(points)} points x {samples} samples on {where}, "
          f"blocks of {a.block}, {n_workers} workers "
          f"({'scheduler ' + a.scheduler if a.scheduler else 'local cluster'}); files in {out_dir}/")
    got = []

    def on_term(signum, frame):  # SIGTERM as Ctrl-C: close the cluster on the way out
        got.append(signum)
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    try:
        with client:
            try:
                paths = sweep.run_sweep(points, out_dir, client, block=a.block, progress=not a.quiet,
                                        attrs=lambda p: _attrs(a, p.r, p.k, p.k))
            finally:
                if not a.scheduler:
                    client.cluster.close()
    except KeyboardInterrupt:
        print(f"\n{'SIGTERM' if got else 'interrupted'}: the points written so far are kept; rerun the same "
              "command for the rest", file=sys.stderr)
        return 143 if got else 130
    except jf.JaxfracError as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    finally:
        signal.signal(signal.SIGTERM, old_term)
    print(f"done in {time.perf_counter() - t0:.1f} s")
    for p in points:
        rf = io.read_results(paths[p])
        print(f"  r = {p.r:<6g} k = {p.k:<6g} sigma_max = {np.mean(rf['sigma_max']):.5g}  "
              f"N_cut = {np.mean(rf['n_cut']):.5g}  {paths[p]}")
        if not a.no_plot:  # the figure jaxfrac run draws for the same point
            from jaxfrac import plot

            plot.figure_results(rf, 0, Path(paths[p]).with_suffix(".png"))
    return 0


def cmd_plot(a) -> int:
    from jaxfrac import io, plot

    try:
        rf = io.read_results(a.file)
    except (OSError, ValueError) as e:
        raise SystemExit(f"jaxfrac: error: cannot read {a.file}: {e}") from None
    if not (0 <= a.sample < rf.n_samples):
        raise SystemExit(f"jaxfrac: error: --sample must lie in [0, {rf.n_samples - 1}]")
    out = Path(a.out) if a.out else Path(a.file).with_suffix(".png")
    plot.figure_results(rf, a.sample, out, snapshot=a.snapshot)
    print(f"figure in {out}")
    return 0


def _network_summary(net) -> str:
    w = np.asarray(net.wall)
    return (f"{net.n_particles} particles ({int((w == -1).sum())} left wall, {int((w == 1).sum())} right wall), "
            f"{net.n_springs} springs (crack {int(np.sum(net.crack))}), H0 = {float(net.H0):.6g}, "
            f"W0 = {float(net.W0):.6g}, rest lengths {float(np.mean(net.rest_length)):.4g} on average")


def cmd_network(a) -> int:
    from jaxfrac import network_io
    from jaxfrac._errors import InputError
    from jaxfrac.physics import network

    try:
        if a.network_cmd == "check":
            net = network_io.load_network(a.file)
            print(f"{a.file}: {_network_summary(net)}")
        else:
            if a.name != "random" and (a.seed is not None or a.min_spacing is not None):
                raise InputError(f"--seed and --min-spacing apply to the random network, not {a.name}")
            if a.name != "triangular" and a.angle is not None:
                raise InputError(f"--angle applies to triangular, not {a.name}")
            crack = dict(crack=not a.no_crack, crack_depth=a.crack_depth, crack_x=a.crack_x)
            if a.name == "random":
                opts = dict(seed=0 if a.seed is None else a.seed, **crack)
                if a.min_spacing is not None:
                    opts["min_spacing"] = a.min_spacing
                net = network.random(a.cols, a.rows, **opts)
            else:
                angle = 90 if a.name == "triangular90" else (a.angle or 0)
                net = network.triangular(a.cols, a.rows, angle, **crack)
            network_io.save_network(a.out, net)
            print(f"{a.out}: {a.name} {a.cols} x {a.rows}: {_network_summary(net)}")
    except InputError as e:
        raise SystemExit(f"jaxfrac: error: {e}") from None
    if a.plot:
        from jaxfrac import plot

        plot.figure_network(net, a.plot, title=Path(a.file if a.network_cmd == "check" else a.out).name)
        print(f"figure in {a.plot}")
    return 0


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    if a.cmd == "run":
        return cmd_run(a)
    if a.cmd == "sweep":
        return cmd_sweep(a)
    if a.cmd == "network":
        return cmd_network(a)
    return cmd_plot(a)


if __name__ == "__main__":
    sys.exit(main())
