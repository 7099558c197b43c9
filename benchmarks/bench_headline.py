"""The headline ensemble with the recommended method against the paper's, in one run.

    python benchmarks/bench_headline.py [--samples 30] [--rtol 1e-9 [2e-9 ...]] [--hybrid] [--cols 51 --rows 50]
    python benchmarks/bench_headline.py --recommended --cols 101 --rows 100 --samples 8 --name bench_accuracy_101

30 samples at r = 0.1, k = 10, v_s = 1e-3 on 51 x 50 to complete fracture (seed 0, as
``jaxfrac run``), by ``run_ensemble`` on the C engine: first the paper's method (RK4, dt = 0.01,
one linear redo per crossing), then the recommended one (adaptive RKC at each ``--rtol``, with
crossings located to 1e-6 thr; with ``--hybrid`` also the hybrid RKC, RK4(3) steps where RK4 is
stable; with ``--recommended`` only ``jaxfrac.RECOMMENDED``, as ``jaxfrac run`` uses it: the
size check of issue 25 at 101 x 100 and 201 x 200), each after a short compile-only call. Reports both wall times
and their ratio, force evaluations, and per sample the relative differences of sigma_max,
eps_max, E_s and E_r from the paper's method and whether the same set of springs is cut (the
issue's target: sigma_max and E_s within 1e-6 on every sample, the same cut set on >= 28 of 30,
in at most 1/10 of the time). Writes benchmarks/results/<--name, default bench_headline>.json.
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
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-9])
    ap.add_argument("--hybrid", action="store_true", help="also the hybrid RKC (RK4(3) in the transients)")
    ap.add_argument("--recommended", action="store_true", help="only jaxfrac.RECOMMENDED against the paper's method")
    ap.add_argument("--name", default="bench_headline", help="the JSON file's name under benchmarks/results/")
    args = ap.parse_args(argv)

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    K = jf.ensemble_spring_constants(0, L, 0.1, 10.0, args.samples)
    methods = {"paper (rk4 dt=0.01, linear)": dict(solver="rk4", dt=1e-2)}
    if args.recommended:
        methods["recommended (jaxfrac.RECOMMENDED)"] = dict(jf.RECOMMENDED)
    for rtol in ([] if args.recommended else args.rtol):
        methods[f"rkc rtol={rtol:g}, located"] = dict(solver="rkc", rtol=rtol, crossing="located")
        if args.hybrid:
            methods[f"rkc hybrid rtol={rtol:g}, located"] = dict(solver=jf.RKC(rtol=rtol, hybrid=True),
                                                                 crossing="located")
    runs = {}
    for name, opts in methods.items():
        jf.simulate_batch(K[:1], L, vs=1e-3, max_steps=20, check=False, **opts)  # compile the loop
        t = time.perf_counter()
        res = jf.run_ensemble(K, L, vs=1e-3, progress=False, **opts)
        runs[name] = (res, time.perf_counter() - t)
        print(f"{name}: {runs[name][1]:.1f} s", flush=True)
    pname, (paper, tp) = next(iter(runs.items()))
    ev_p = float(np.sum(paper.n_evals))
    rows = [(pname, f"{tp:.1f}", f"{ev_p:.3g}", "1.0", "1.0", "", "", "", "", "", "")]
    out = []
    for rname, (rec, tr) in list(runs.items())[1:]:
        rel = {q: np.abs(np.asarray(getattr(rec, q)) / np.asarray(getattr(paper, q)) - 1)
               for q in ("sigma_max", "eps_max", "E_s", "E_r")}
        cut = lambda r, i: set(np.asarray(r.break_spring[i])[: int(r.n_cut[i])])  # noqa: E731
        same = sum(cut(rec, i) == cut(paper, i) for i in range(args.samples))
        order = sum(np.array_equal(np.asarray(rec.break_spring[i]), np.asarray(paper.break_spring[i]))
                    for i in range(args.samples))
        ev_r = float(np.sum(rec.n_evals))
        rows.append((rname, f"{tr:.1f}", f"{ev_r:.3g}", f"{tp / tr:.1f}", f"{ev_p / ev_r:.1f}",
                     *(f"{rel[q].max():.1e}" for q in rel), f"{same}/{args.samples}", f"{order}/{args.samples}"))
        out.append(dict(method=rname, wall=tr, speedup=tp / tr, evals=ev_r, max_rel_diff={q: float(v.max()) for q, v in rel.items()},
                        rel_diff={q: v.tolist() for q, v in rel.items()}, same_cut_set=int(same), same_cut_order=int(order),
                        mean_sigma_max=float(np.mean(rec.sigma_max))))
    print(f"\n{args.samples} samples, r = 0.1, k = 10, v_s = 1e-3, {args.cols} x {args.rows}; differences from the paper's method "
          "(max over samples)")
    print(table(rows, ["method", "wall s", "evals", "x wall", "x evals", "d sigma_max", "d eps_max", "d E_s", "d E_r",
                       "same cut set", "same order"]))
    write_json(args.name, dict(machine=machine(), samples=args.samples, lattice=[args.cols, args.rows],
                                      wall_paper=tp, evals_paper=ev_p, mean_sigma_max_paper=float(np.mean(paper.sigma_max)),
                                      runs=out))

if __name__ == "__main__":
    main()
