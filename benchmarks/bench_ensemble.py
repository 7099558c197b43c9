"""The headline ensemble: all 30 samples at (r = 0.1, k = 10, v_s = 1e-3) on 51 x 50 to complete
fracture, timed end to end (compilation included), with the schedule's efficiency.

    python benchmarks/bench_ensemble.py [--samples 30] [--cols 51 --rows 50] [--lanes 32] [--cached-kernel]

First builds the C kernel in a fresh cache and times it (what a fresh machine pays once, before
its first run; --cached-kernel skips this). Then reports the run's wall time (JAX compilation
included), sample-steps, microseconds of wall time per sample-step, the spread of
steps per sample (what load balancing is up against), the refinement's share of the work, and
the lower bound set by the longest sample. Writes benchmarks/results/bench_ensemble.json and a
histogram of steps per sample (bench_ensemble.png).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, table, write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--r", type=float, default=0.1)
    ap.add_argument("--k", type=float, default=10.0)
    ap.add_argument("--vs", type=float, default=1e-3)
    ap.add_argument("--lanes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="bench_ensemble")
    ap.add_argument("--cached-kernel", action="store_true",
                    help="use the cached C kernel instead of timing its build in a fresh cache")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if not args.cached_kernel:  # time the one-off build a fresh machine pays on its first run
        import os
        import tempfile

        os.environ["JAXFRAC_CACHE"] = tempfile.mkdtemp(prefix="jaxfrac-bench-")

    import jaxfrac as jf

    tb = time.perf_counter()
    jf.engine.kernel.build()
    build = time.perf_counter() - tb

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    k = jf.ensemble_spring_constants(args.seed, L, args.r, args.k, args.samples)
    t1 = time.perf_counter()
    res = jf.run_ensemble(k, L, vs=args.vs, lanes=args.lanes, progress=True)
    wall = time.perf_counter() - t1
    steps = np.asarray(res.n_steps, float)
    redo = np.asarray(res.n_redo, float)
    total = steps.sum()
    # Work of a refined step: the redo (a second trial step) plus two full evaluations for the
    # cut (each ~1/4 step); in the engine's fold layout each sample is its own group, so only
    # the sample that crosses pays it.
    refine_share = (redo.sum() * 1.5) / total
    data = dict(
        machine=machine(), lattice=[args.cols, args.rows], samples=args.samples, r=args.r, k=args.k,
        vs=args.vs, lanes=args.lanes, wall_seconds=wall, setup_seconds=t1 - t0 - build,
        kernel_build_seconds=build, kernel_cached=args.cached_kernel, sample_steps=total,
        us_per_sample_step=wall / total * 1e6, steps_mean=steps.mean(), steps_median=float(np.median(steps)),
        steps_max=steps.max(), refined_steps=redo.sum(), refinement_work_share_upper_bound=refine_share,
        sigma_max_mean=float(np.mean(res.sigma_max)), n_cut_mean=float(np.mean(res.n_cut)),
        status=sorted(set(res.status_names())),
    )
    where = "from the cache" if args.cached_kernel else "fresh: once per machine"
    rows = [("wall time (s, JAX compilation included)", f"{wall:.1f}"),
            (f"C kernel build (s, {where})", f"{build:.1f}"),
            ("build + run (s)", f"{build + wall:.1f}"),
            ("sample-steps", f"{total:.3g}"),
            ("us wall / sample-step", f"{wall / total * 1e6:.2f}"),
            ("steps per sample: mean / median / max", f"{steps.mean():.3g} / {np.median(steps):.3g} / {steps.max():.3g}"),
            ("refined steps (share of steps)", f"{redo.sum():.0f} ({redo.sum() / total:.2%})"),
            ("mean sigma_max, N_cut", f"{data['sigma_max_mean']:.4f}, {data['n_cut_mean']:.1f}")]
    print(f"\n{args.samples} samples, {args.cols} x {args.rows}, r = {args.r}, k = {args.k}, v_s = {args.vs}; "
          f"{machine()['cpu']}, {machine()['cores']} cores")
    print(table(rows, ["quantity", "value"]))
    write_json(args.name, data)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3))
        ax.hist(steps, bins=20, color="C0")
        ax.set_xlabel("steps to disconnection")
        ax.set_ylabel("samples")
        fig.tight_layout()
        fig.savefig(RESULTS / f"{args.name}.png", dpi=120)
    except Exception as e:
        print("plot skipped:", e)


if __name__ == "__main__":
    main()
