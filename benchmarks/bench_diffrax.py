"""Where diffrax's solvers stand at full size: Tsit5 and Kvaerno5 against the engines.

    python benchmarks/bench_diffrax.py [--samples 2] [--rtols 1e-8 1e-10] [--kvaerno-strain 2e-4]

The headline point (r = 0.1, k = 10, 51 x 50, v_s = 1e-3, seed 0 as ``jaxfrac run``), its
first ``--samples`` samples to complete fracture:

* the reference (RK4 dt = 5e-3, crossings located to 1e-10 thr), the paper's method and the
  recommended one on the C engine, as in bench_methods.py;
* diffrax's Tsit5 (explicit 5(4), PID control, breaks as events: ``solver=jf.Tsit5(rtol)``)
  at each ``--rtols``, every sample to fracture;
* diffrax's Kvaerno5 (implicit, chord Newton on a dense LU of the 2N x 2N Jacobian) from the
  start up to strain ``--kvaerno-strain`` only (a whole run would take hours): its steps, its
  time per step, and the time a whole run would take at that rate if it needed as few steps as
  Tsit5 at the same tolerance (an optimistic bound: at 11 x 10 it took half Tsit5's steps).

Per method: wall time per sample (compile excluded: each is warmed up on a short run first),
force evaluations per sample, and the errors against the reference (bench_methods.compare).
Prints a table and writes benchmarks/results/bench_diffrax.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_methods import compare  # noqa: E402
from common import machine, table, write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--rtols", type=float, nargs="*", default=[1e-8, 1e-10])
    ap.add_argument("--kvaerno-strain", type=float, default=2e-4, help="Kvaerno5 runs up to this strain (0: skip)")
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    args = ap.parse_args(argv)

    import jaxfrac as jf
    from jaxfrac.physics.disorder import ensemble_soft

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    K = np.where(ensemble_soft(0, L, 0.1, args.samples), 1.0, 10.0)
    S = args.samples

    def timed(opts, max_strain=2.0, warm=True):
        if warm:
            jf.simulate_batch(K[:1], L, vs=1e-3, max_strain=2e-4, check=False, **opts)
        t = time.perf_counter()
        res = jf.simulate_batch(K, L, vs=1e-3, max_strain=max_strain, check=max_strain >= 2.0, **opts)
        return res, (time.perf_counter() - t) / S

    ref, t_ref = timed(dict(solver="rk4", dt=5e-3, crossing="located", crossing_tol=1e-10))
    runs = {"paper (rk4 dt=0.01, linear)": dict(solver="rk4", dt=1e-2),
            f"recommended ({jf.RECOMMENDED['solver']!r})": dict(jf.RECOMMENDED)}
    runs.update({f"tsit5 rtol={r:g}": dict(solver=jf.Tsit5(rtol=r)) for r in args.rtols})
    out = dict(machine=machine(), lattice=[args.cols, args.rows], samples=S, point=dict(r=0.1, k=10.0, vs=1e-3),
               reference=dict(wall_per_sample=t_ref, evals_per_sample=float(np.mean(ref.n_evals))), methods={})
    rows = [["reference (rk4 dt=5e-3 located 1e-10)", f"{t_ref:.2f}", f"{np.mean(ref.n_evals):.3g}", "", "", "", ""]]
    paper_wall = None
    for name, opts in runs.items():
        res, wall = timed(opts)
        err = compare(res, ref)
        paper_wall = paper_wall or wall
        out["methods"][name] = dict(wall_per_sample=wall, evals_per_sample=float(np.mean(res.n_evals)),
                                    steps_per_sample=float(np.mean(res.n_steps)), errors=err)
        rows.append([name, f"{wall:.2f}", f"{np.mean(res.n_evals):.3g}", f"{paper_wall / wall:.2f}",
                     f"{err['sigma_max']:.1e}", f"{err['E_s']:.1e}", f"{err['same_cut_set']}/{S}"])
        print(rows[-1], flush=True)
    if args.kvaerno_strain > 0:
        rtol = min(args.rtols) if args.rtols else 1e-8
        kv = jf.Kvaerno5(rtol=rtol)
        jf.simulate_batch(K[:1], L, vs=1e-3, max_strain=args.kvaerno_strain / 10, check=False, solver=kv)
        t = time.perf_counter()
        part = jf.simulate_batch(K[:1], L, vs=1e-3, max_strain=args.kvaerno_strain, check=False, solver=kv)
        wall = time.perf_counter() - t
        steps = int(part.n_steps[0])
        tsit = out["methods"].get(f"tsit5 rtol={rtol:g}")
        projected = wall / max(steps, 1) * tsit["steps_per_sample"] if tsit else float("nan")
        out["kvaerno5"] = dict(rtol=rtol, strain=args.kvaerno_strain, steps=steps, wall=wall,
                               seconds_per_step=wall / max(steps, 1), unknowns=2 * L.n_particles,
                               projected_wall_per_sample_at_tsit5_steps=projected)
        rows.append([f"kvaerno5 rtol={rtol:g} (to strain {args.kvaerno_strain:g})", f"{wall:.1f} ({steps} steps)",
                     "", f"~{paper_wall / projected:.2g} (projected)" if tsit else "", "", "", ""])
    print(f"{args.cols} x {args.rows}, r = 0.1, k = 10, v_s = 1e-3, {S} samples; {machine()['cpu']}")
    print(table(rows, ["method", "wall s/sample", "evals/sample", "x paper", "err sigma_max", "err E_s", "same cuts"]))
    write_json("bench_diffrax", out)


if __name__ == "__main__":
    main()
