"""RKC2 with a fixed step against the paper's RK4: force evaluations and errors (NOTES 25).

    python benchmarks/bench_rkc.py [--cols 21 --rows 20 --vs 1e-2 --seed 0]

One r = 0.1, k = 10 sample run to complete fracture by RK4 at dt = 0.01 (the paper's method,
C engine) and by RKC2 at h = 0.02 ... 0.2 with the fewest stages its stability bound allows
(RKC2.for_bound, JAX engine), each compared with RK4 at dt = 2.5e-3: relative errors of
sigma_max and E_s, and whether the same springs are cut in the same order. Cost is counted in
force evaluations (steps x stages), which does not depend on the engine. Prints a table and
writes benchmarks/results/bench_rkc.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cols", type=int, default=21)
    ap.add_argument("--rows", type=int, default=20)
    ap.add_argument("--vs", type=float, default=1e-2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import jax

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    k = np.asarray(jf.spring_constants(jf.draw_soft(jax.random.PRNGKey(args.seed), L, 0.1), 10.0, 1.0))
    ref = jf.simulate(k, L, vs=args.vs, dt=2.5e-3)
    order = list(np.asarray(ref.break_spring)[: int(ref.n_cut)])
    runs = [("rk4", 0.01, 4, jf.simulate(k, L, vs=args.vs, dt=0.01))]
    for h in (0.02, 0.05, 0.1, 0.2):
        sol = jf.RKC2.for_bound(float(k.max()), h)
        runs.append((f"rkc2 s={sol.stages}", h, sol.stages, jf.simulate(k, L, vs=args.vs, dt=h, solver=sol, check=False)))
    base = int(runs[0][3].n_steps) * 4
    rows, data = [], []
    for name, h, stages, r in runs:
        evals = int(r.n_steps) * stages
        e_sig = float(r.sigma_max) / float(ref.sigma_max) - 1
        e_es = float(r.E_s) / float(ref.E_s) - 1
        same = list(np.asarray(r.break_spring)[: int(r.n_cut)]) == order
        rows.append((name, h, evals, f"{base / evals:.1f}", f"{e_sig:+.1e}", f"{e_es:+.1e}", int(r.n_cut), same))
        data.append(dict(method=name, h=h, stages=stages, force_evaluations=evals, sigma_max_rel_error=e_sig,
                         E_s_rel_error=e_es, n_cut=int(r.n_cut), same_cuts=same))
    print(f"{args.cols} x {args.rows}, r = 0.1, k = 10, v_s = {args.vs}, seed {args.seed}; reference RK4 dt = 2.5e-3 "
          f"({int(ref.n_cut)} cuts)")
    print(table(rows, ["method", "h", "evaluations", "RK4 / it", "err sigma_max", "err E_s", "N_cut", "same cuts"]))
    write_json("bench_rkc", dict(machine=machine(), lattice=[args.cols, args.rows], vs=args.vs, runs=data))


if __name__ == "__main__":
    main()
