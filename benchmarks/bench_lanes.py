"""The C engine built for 8 lanes per group against 4, on this machine, in one run.

    python benchmarks/bench_lanes.py [--samples 2] [--cols 51 --rows 50] [--repeats 3]

The kernel's lane count L (``jaxfrac.engine.kernel.lanes()``) is 8 where the CPU has AVX-512 and 4
otherwise; ``$JAXFRAC_LANES`` forces either. One process loads one kernel, so each measurement
is a subprocess with ``JAXFRAC_LANES`` set (the two libraries are built once, into a shared
cache, before any timing), the two widths alternating ``--repeats`` times; the table gives the
median wall time of each and the median of the per-repeat ratios. Two methods, each on the
headline point (r = 0.1, k = 10, v_s = 1e-3, seed 0) to complete fracture: the paper's (RK4,
dt = 0.01, linear crossings) and the recommended one (the hybrid RKC at rtol 1e-9, located
crossings). Both widths must give the same cut sequences and sigma_max, E_s within 1e-9: the
two layouts order the same sums differently, nothing else. Writes
benchmarks/results/bench_lanes.json and bench_lanes.png (every repeat's wall time).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, table, write_json  # noqa: E402

METHODS = {"paper (rk4 dt=0.01, linear)": dict(solver="rk4", dt=1e-2),
           "recommended (hybrid rkc 1e-9, located)": dict(solver="hybrid", rtol=1e-9, crossing="located")}


def worker(args) -> dict:
    """Runs in the subprocess: every method once (after a compile-only call); JSON to stdout."""
    import time

    import jaxfrac as jf

    jf.enable_x64()
    assert jf.engine.kernel.lanes() == int(os.environ["JAXFRAC_LANES"])
    L = jf.Lattice(args.cols, args.rows)
    K = jf.ensemble_spring_constants(0, L, 0.1, 10.0, args.samples)
    out = {}
    for name, opts in METHODS.items():
        opts = dict(opts)
        if opts.pop("solver") == "hybrid":
            opts["solver"] = jf.RKC(rtol=opts.pop("rtol"), hybrid=True)
        else:
            opts["solver"] = "rk4"
        jf.simulate_batch(K[:1], L, vs=1e-3, max_steps=20, check=False, **opts)  # compile
        t = time.perf_counter()
        res = jf.run_ensemble(K, L, vs=1e-3, progress=False, **opts)
        wall = time.perf_counter() - t
        out[name] = dict(wall=wall, steps=int(np.sum(res.n_steps)), evals=int(np.sum(res.n_evals)),
                         sigma_max=np.asarray(res.sigma_max).tolist(), E_s=np.asarray(res.E_s).tolist(),
                         cuts=[np.asarray(res.break_spring[i])[: int(res.n_cut[i])].tolist() for i in range(args.samples)])
    return out


def run_worker(lanes: int, args, cache: str, build_only: bool = False) -> dict:
    env = dict(os.environ, JAXFRAC_LANES=str(lanes), JAXFRAC_CACHE=cache)
    cmd = [sys.executable, __file__, "--worker", "--samples", str(args.samples), "--cols", str(args.cols),
           "--rows", str(args.rows)]
    if build_only:
        cmd = [sys.executable, "-c", "import jaxfrac.engine.kernel as f; f.load()"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"worker with {lanes} lanes failed:\n{p.stderr[-3000:]}")
    return {} if build_only else json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return
    widths = (8, 4)
    with tempfile.TemporaryDirectory() as cache:
        for w in widths:  # build both kernels before timing anything
            run_worker(w, args, cache, build_only=True)
        runs = {w: [] for w in widths}
        for rep in range(args.repeats):
            for w in widths:
                runs[w].append(run_worker(w, args, cache))
                print(f"repeat {rep + 1}, {w} lanes: " + ", ".join(f"{m.split(' (')[0]} {r['wall']:.1f} s"
                                                                  for m, r in runs[w][-1].items()), flush=True)
    rows, out = [], []
    for name in METHODS:
        w8 = [r[name]["wall"] for r in runs[8]]
        w4 = [r[name]["wall"] for r in runs[4]]
        ratio = float(np.median(np.array(w8) / np.array(w4)))
        a, b = runs[8][0][name], runs[4][0][name]
        same = sum(x == y for x, y in zip(a["cuts"], b["cuts"]))
        d_sig = float(np.max(np.abs(np.array(b["sigma_max"]) / np.array(a["sigma_max"]) - 1)))
        d_es = float(np.max(np.abs(np.array(b["E_s"]) / np.array(a["E_s"]) - 1)))
        us8 = 1e6 * np.median(w8) / a["steps"] * min(args.samples, 2)  # both cores busy: per sample-step, per core
        us4 = 1e6 * np.median(w4) / b["steps"] * min(args.samples, 2)
        rows.append((name, f"{np.median(w8):.1f}", f"{np.median(w4):.1f}", f"{ratio:.2f}", f"{us8:.1f}", f"{us4:.1f}",
                     f"{same}/{args.samples}", f"{d_sig:.1e}", f"{d_es:.1e}", str(a["steps"] == b["steps"])))
        out.append(dict(method=name, wall_8=w8, wall_4=w4, ratio_8_over_4=ratio, us_per_sample_step_8=us8,
                        us_per_sample_step_4=us4, steps_8=a["steps"], steps_4=b["steps"], same_cuts=same,
                        max_rel_diff_sigma_max=d_sig, max_rel_diff_E_s=d_es))
    print(f"\n{args.samples} samples, r = 0.1, k = 10, v_s = 1e-3, {args.cols} x {args.rows}, to fracture; "
          f"median of {args.repeats} alternating repeats")
    print(table(rows, ["method", "8 lanes s", "4 lanes s", "8 / 4", "us/sample-step (8)", "us/sample-step (4)",
                       "same cuts", "d sigma_max", "d E_s", "same steps"]))
    write_json("bench_lanes", dict(machine=machine(), samples=args.samples, lattice=[args.cols, args.rows],
                                   repeats=args.repeats, runs=out))
    plot(out)


def plot(out) -> None:
    """Every repeat's wall time, per method and width (log scale: the widths differ 3-5x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    for i, o in enumerate(out):
        for w, dx, c in ((8, -0.15, "C3"), (4, 0.15, "C0")):
            y = o[f"wall_{w}"]
            ax.scatter([i + dx] * len(y), y, color=c, label=f"{w} lanes" if i == 0 else None)
    ax.set_xticks(range(len(out)), [o["method"].split(" (")[0] for o in out])
    ax.set_yscale("log")
    ax.set_ylabel("wall time (s)")
    ax.set_title(machine()["cpu"], fontsize=8)
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "bench_lanes.png", dpi=120)


if __name__ == "__main__":
    main()
