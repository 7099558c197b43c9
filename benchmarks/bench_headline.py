"""The headline ensemble with the recommended method against the paper's, in one run.

    python benchmarks/bench_headline.py [--samples 30] [--rtol 1e-9] [--cols 51 --rows 50]

30 samples at r = 0.1, k = 10, v_s = 1e-3 on 51 x 50 to complete fracture (seed 0, as
``jaxfrac run``), by ``run_ensemble`` on the C engine: first the paper's method (RK4, dt = 0.01,
one linear redo per crossing), then the recommended one (adaptive RKC at ``--rtol`` with
crossings located to 1e-6 thr), each after a short compile-only call. Reports both wall times
and their ratio, force evaluations, and per sample the relative differences of sigma_max,
eps_max, E_s and E_r from the paper's method and whether the same set of springs is cut (the
issue's target: sigma_max and E_s within 1e-6 on every sample, the same cut set on >= 28 of 30,
in at most 1/10 of the time). Writes benchmarks/results/bench_headline.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--rtol", type=float, default=1e-9)
    args = ap.parse_args(argv)

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    K = jf.ensemble_spring_constants(0, L, 0.1, 10.0, args.samples)
    methods = {"paper (rk4 dt=0.01, linear)": dict(solver="rk4", dt=1e-2),
               f"rkc rtol={args.rtol:g}, located": dict(solver="rkc", rtol=args.rtol, crossing="located")}
    runs = {}
    for name, opts in methods.items():
        jf.simulate_batch(K[:1], L, vs=1e-3, max_steps=20, check=False, **opts)  # compile the loop
        t = time.perf_counter()
        res = jf.run_ensemble(K, L, vs=1e-3, progress=False, **opts)
        runs[name] = (res, time.perf_counter() - t)
        print(f"{name}: {runs[name][1]:.1f} s", flush=True)
    (pname, (paper, tp)), (rname, (rec, tr)) = runs.items()
    rel = {q: np.abs(np.asarray(getattr(rec, q)) / np.asarray(getattr(paper, q)) - 1)
           for q in ("sigma_max", "eps_max", "E_s", "E_r")}
    same = [set(np.asarray(rec.break_spring[i])[: int(rec.n_cut[i])]) == set(np.asarray(paper.break_spring[i])[: int(paper.n_cut[i])])
            for i in range(args.samples)]
    order = [np.array_equal(np.asarray(rec.break_spring[i]), np.asarray(paper.break_spring[i])) for i in range(args.samples)]
    ev_p, ev_r = float(np.sum(paper.n_evals)), float(np.sum(rec.n_evals))
    rows = [(pname, f"{tp:.1f}", f"{ev_p:.3g}", "1.0", "1.0", "", "", "", "", ""),
            (rname, f"{tr:.1f}", f"{ev_r:.3g}", f"{tp / tr:.1f}", f"{ev_p / ev_r:.1f}",
             *(f"{rel[q].max():.1e}" for q in rel), f"{sum(same)}/{args.samples}")]
    print(f"\n{args.samples} samples, r = 0.1, k = 10, v_s = 1e-3, {args.cols} x {args.rows}; differences from the paper's method "
          "(max over samples)")
    print(table(rows, ["method", "wall s", "evals", "x wall", "x evals", "d sigma_max", "d eps_max", "d E_s", "d E_r",
                       "same cut set"]))
    print(f"same cut order: {sum(order)}/{args.samples}; samples with |d sigma_max| > 1e-6: {int(np.sum(rel['sigma_max'] > 1e-6))}, "
          f"|d E_s| > 1e-6: {int(np.sum(rel['E_s'] > 1e-6))}; ensemble mean sigma_max {float(np.mean(paper.sigma_max)):.6f} (paper's) "
          f"{float(np.mean(rec.sigma_max)):.6f} (recommended)")
    write_json("bench_headline", dict(
        machine=machine(), samples=args.samples, lattice=[args.cols, args.rows], rtol=args.rtol,
        wall_paper=tp, wall_recommended=tr, speedup=tp / tr, evals_paper=ev_p, evals_recommended=ev_r,
        max_rel_diff={q: float(v.max()) for q, v in rel.items()}, rel_diff={q: v.tolist() for q, v in rel.items()},
        same_cut_set=int(sum(same)), same_cut_order=int(sum(order)),
        mean_sigma_max=[float(np.mean(paper.sigma_max)), float(np.mean(rec.sigma_max))]))


if __name__ == "__main__":
    main()
