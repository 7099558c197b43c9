"""Regenerate the paper's results: ``python -m experiments all`` (or one of the names below).

    python -m experiments all [--quick] [--data DIR] [--figures DIR]
    python -m experiments sigma_r | forces | youngs | emt_fit | k | energy | size | setup
    python -m experiments gradient_studies   # uniform stand-in fit, the best k (forward mode; not in 'all')
    python -m experiments networks [--quick] [--networks triangular,triangular90]  # orientation, isotropy (pure JAX)
    python -m experiments future [--quick]    # the paper's open questions: sigma*, threshold disorder, energy r (not in 'all')
    python -m experiments sigma_star | threshold_disorder | energy_r   # one of them
    python -m experiments size --finished-only   # summarise the finished points, run none
    python -m experiments size --sizes 51,101,201,401   # the finite-size study (= size_study; not in 'all')
    python -m experiments size_study [--quick] [--r-values ...] [--samples N] [--large-from L] ...
    python -m experiments sensitivity_map   # d sigma_max / d k_ij of one sample (reverse mode; not in 'all')
    python -m experiments all --scheduler ADDRESS   # the sweeps' points on a dask cluster ('local': here)

Every run uses the recommended method (``jaxfrac.RECOMMENDED``: the hybrid RKC, rtol 2e-9,
located crossings; NOTES 36-37) unless ``--method paper`` (RK4, dt = 0.01, the paper's linear
redo). A point's file written with another method is refused, not mixed in.
Data: one HDF5 file per (r, k) point under DIR/<scale>_recommended/<sweep>/ (the paper's method:
DIR/<scale>/<sweep>/; default DIR results/experiments);
a rerun skips the points already written, and the point in flight resumes from its
checkpoint (``<point>.h5.ckpt``, written every minute and on SIGINT/SIGTERM), so an interrupted
sweep loses nothing. Figures: docs/figures/ (quick mode: docs/figures/quick/, or --figures). Summaries of
the numbers: DIR/<scale>/summary_*.json. --quick: an 11 x 10 lattice, 3 samples, v_s = 1e-2
(exercises every script in seconds; the tests run it).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import signal
import sys
import time
from pathlib import Path

from ._common import FULL, QUICK, ROOT

SCRIPTS = {
    "sigma_r": "sigma_r",  # S-S curves, <sigma_max>(r), E_s, E_r, N_cut, E_s/E_r
    "forces": "forces",  # force against distance, force distribution (sigma = 0.38)
    "youngs": "youngs",  # Young's modulus and Poisson ratio against r, EMT
    "emt_fit": "emt_fit",  # effective-medium fits to the static Y(r, k) by gradient descent; dY/dk1, dY/dk2
    "k": "k_dependence",  # <sigma_max>(k) at r = 0.1
    "energy": "energy_criterion",  # e* = 5
    "size": "size",  # 101 x 100 (with --sizes: the finite-size study)
    "size_study": "size_study",  # the finite-size study: L x (L - 1) for L in --sizes, against 1/L (not in 'all')
    "setup": "setup",  # lattice, walls, crack; a fractured sample
    "sensitivity_map": "sensitivity_map",  # d sigma_max / d k_ij of one sample by reverse mode (not in 'all')
    "gradient_studies": "gradient_studies",  # uniform stand-in fit; the k maximising <sigma_max> (forward mode)
    "networks": "networks",  # orientation (the lattice turned by 90 degrees) and isotropy (random networks)
    "future": "future",  # the paper's open questions: the three below (and the networks' summary)
    "sigma_star": "sigma_star",  # sigma* in {0.5, 1, 2, 5}: large deformation
    "threshold_disorder": "threshold_disorder",  # a random threshold per spring
    "energy_r": "energy_r",  # the energy criterion's sigma_max against r
}
EXTRA = {"sensitivity_map", "gradient_studies", "size_study", "networks", "future", "sigma_star",
         "threshold_disorder", "energy_r"}  # beyond the paper and long (10 min to hours): by name only


def _ints(text):
    return [int(x) for x in text.split(",") if x.strip()]


def _floats(text):
    return [float(x) for x in text.split(",") if x.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments", description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["all", *SCRIPTS])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data", default=str(ROOT / "results" / "experiments"))
    ap.add_argument("--figures", default=None)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--finished-only", action="store_true",
                    help="run nothing: summarise and plot the points already written (size only)")
    ap.add_argument("--method", choices=["recommended", "paper"], default="recommended",
                    help="time integration: the recommended hybrid RKC (default) or the paper's RK4 dt = 0.01 "
                         "(data under DIR/<scale>_recommended/ and DIR/<scale>/)")
    ap.add_argument("--scheduler", default=None,
                    help="run the sweeps' points on this dask scheduler ('local': a cluster on this machine)")
    study = ap.add_argument_group("the finite-size study (size --sizes ..., size_study)")
    study.add_argument("--sizes", type=_ints, default=None,
                       help="lattice sizes L (L x (L - 1) lattices), e.g. 51,101,201,401; with 'size' runs the study")
    study.add_argument("--r-values", type=_floats, default=None,
                       help="r below --large-from (default 0,0.1,0.2,0.4,0.7,1)")
    study.add_argument("--samples", type=int, default=None, help="samples per disordered point below --large-from (30)")
    study.add_argument("--large-from", type=int, default=None, help="sizes from this L on take --large-r (401)")
    study.add_argument("--large-r", type=_floats, default=None, help="r at the large sizes (0,0.1,0.4)")
    study.add_argument("--large-samples", type=int, default=None, help="samples per disordered large point (8)")
    study.add_argument("--ratio-r", type=_floats, default=None,
                       help="r whose improvement over r = 0 is judged (0.1,0.4)")
    study.add_argument("--tolerance", type=float, default=None,
                       help="relative change between the two largest sizes that counts as converged (0.02)")
    study.add_argument("--resolution", type=float, default=None,
                       help="converged only if 2 standard errors are at most this fraction of the value (0.1)")
    ap.add_argument("--networks", default=None,
                    help="networks: which of triangular,triangular90,random_x,random_y (default all four)")
    ap.add_argument("--size", default=None,
                    help="networks: the lattice C x n, e.g. 31x30 (30 samples, v_s = 1e-3; default the scale's)")
    ap.add_argument("--block", type=int, default=8,
                    help="with --scheduler: samples per cluster task (a worker runs a task start to end, over its cores)")
    a = ap.parse_args(argv)
    study_opts = dict(sizes=a.sizes, r_values=a.r_values, samples=a.samples, large_from=a.large_from,
                      large_r=a.large_r, large_samples=a.large_samples, ratio_r=a.ratio_r, tolerance=a.tolerance,
                      resolution=a.resolution)
    study_opts = {k: v for k, v in study_opts.items() if v is not None}
    if a.what == "size" and a.sizes:
        a.what = "size_study"
    if a.what == "networks" and set(study_opts) <= {"r_values"}:  # networks takes --r-values too
        net_r = study_opts.pop("r_values", None)
    else:
        net_r = None
    if study_opts and a.what != "size_study":
        ap.error("--sizes, --r-values, ... are options of the size study ('size --sizes ...' or 'size_study')")
    import jaxfrac as jf

    jf.enable_x64()
    scale = dataclasses.replace(QUICK if a.quick else FULL, method=a.method)
    names = [n for n in SCRIPTS if n not in EXTRA] if a.what == "all" else [a.what]
    if a.finished_only and names not in (["size"], ["size_study"]):
        ap.error("--finished-only is supported for 'size' and 'size_study' only")
    extra = dict(finished_only=True) if a.finished_only else {}
    if names == ["size_study"]:
        extra.update(study_opts)
    if a.networks is not None:
        if names != ["networks"]:
            ap.error("--networks is an option of 'networks'")
        extra["networks"] = tuple(x.strip() for x in a.networks.split(",") if x.strip())
    if net_r is not None:
        extra["r_values"] = net_r
    if a.size is not None:
        if names != ["networks"]:
            ap.error("--size is an option of 'networks'")
        try:
            extra["size"] = tuple(int(x) for x in a.size.lower().split("x"))
            assert len(extra["size"]) == 2 and min(extra["size"]) >= 3
        except (ValueError, AssertionError):
            ap.error(f"--size takes C x n, e.g. 31x30, got {a.size!r}")
    from jaxfrac.run.ensemble import EnsembleInterrupted
    from jaxfrac.run.signals import GracefulStop

    from . import _common

    t0 = time.perf_counter()
    if a.scheduler:
        from jaxfrac import sweep

        _common.BLOCK = a.block
        if a.scheduler == "local":
            _common.CLIENT = sweep.local_client()
        else:
            from dask.distributed import Client

            _common.CLIENT = Client(a.scheduler, timeout="20s")
    with GracefulStop() as stop:
        _common.STOP = stop
        try:
            for name in names:
                mod = importlib.import_module(f"experiments.{SCRIPTS[name]}")
                t = time.perf_counter()
                figs, _ = mod.run(scale, Path(a.data), a.figures, progress=not a.quiet, **extra)
                for f in figs.values():
                    print(f"{name}: {f}")
                print(f"{name}: {time.perf_counter() - t:.1f} s")
        except _common.MethodMismatch as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        except EnsembleInterrupted as e:
            why = "interrupted" if stop.signum is None else signal.Signals(stop.signum).name
            print(f"\n{why}: the point in flight is checkpointed in {e.checkpoint}; rerun the same "
                  "command to resume", file=sys.stderr)
            return 130 if stop.signum is None else stop.exit_status
        finally:
            _common.STOP = None
            if _common.CLIENT is not None:
                cluster = _common.CLIENT.cluster if a.scheduler == "local" else None
                _common.CLIENT.close()
                if cluster is not None:
                    cluster.close()
                _common.CLIENT = None
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
