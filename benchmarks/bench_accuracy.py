"""Accuracy against cost: RK4, Heun and forward Euler at several dt, against a converged reference.

    python benchmarks/bench_accuracy.py [--cols 21 --rows 20 --samples 8 --vs 1e-2]

For each solver and dt, the same samples are run to complete fracture; errors are measured
against RK4 at dt = 1.25e-3: relative error of sigma_max and E_s (mean over samples), the
fraction of samples whose springs break in exactly the reference order, and the largest
deviation of a cut spring's tension from the threshold. Cost is the wall time of the run
(one 8-lane group). Writes benchmarks/results/bench_accuracy.json and .png. Past its
stability bound a solver is refused (a priori) or stopped (energy guard): the chart marks
that edge.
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
    ap.add_argument("--cols", type=int, default=21)
    ap.add_argument("--rows", type=int, default=20)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--vs", type=float, default=1e-2)
    args = ap.parse_args(argv)

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    k = jf.ensemble_spring_constants(0, L, 0.1, 10.0, args.samples)

    def run(solver, dt):
        t = time.perf_counter()
        try:
            res = jf.simulate_batch(k, L, vs=args.vs, dt=dt, solver=solver)
        except jf.StabilityError:
            return None, time.perf_counter() - t
        return res, time.perf_counter() - t

    jf.simulate_batch(k[:1], L, vs=args.vs, dt=0.01, max_steps=10, check=False)  # compile once
    ref, _ = run("rk4", 1.25e-3)
    order = [list(ref.break_spring[i, : ref.n_cut[i]]) for i in range(args.samples)]
    rows, data = [], []
    bounds = {s: jf.stability_bound(10.0, jf.methods.base.get_method(s)) for s in ("rk4", "heun", "euler")}
    sweeps = (("rk4", [0.045, 0.04, 0.02, 0.01, 0.005, 0.0025]), ("heun", [0.035, 0.03, 0.02, 0.01, 0.005, 0.0025]),
              ("euler", [0.03, 0.02, 0.01, 0.005, 0.0025, 0.00125]))
    for solver, dts in sweeps:
        for dt in dts:
            res, wall = run(solver, dt)
            if res is None:
                rows.append((solver, dt, "refused: past the stability bound", "", "", "", f"{wall:.2f}"))
                data.append(dict(solver=solver, dt=dt, stable=False))
                continue
            e_sig = float(np.mean(np.abs(res.sigma_max / ref.sigma_max - 1)))
            e_es = float(np.mean(np.abs(res.E_s / ref.E_s - 1)))
            same = float(np.mean([list(res.break_spring[i, : res.n_cut[i]]) == order[i] for i in range(args.samples)]))
            n = res.n_cut
            kk = np.take_along_axis(res.k_springs, np.maximum(res.break_spring, 0), 1)
            tension = np.sqrt(2 * kk * np.nan_to_num(res.break_energy))
            mask = np.arange(tension.shape[1])[None] < n[:, None]
            dev = float(np.max(np.abs(tension - 1)[mask]))
            rows.append((solver, dt, f"{e_sig:.2e}", f"{e_es:.2e}", f"{same:.2f}", f"{dev:.1e}", f"{wall:.2f}"))
            data.append(dict(solver=solver, dt=dt, stable=True, sigma_max_rel_error=e_sig, E_s_rel_error=e_es,
                             same_break_order=same, max_tension_deviation=dev, wall_seconds=wall))
    print(f"{args.samples} samples, {args.cols} x {args.rows}, r = 0.1, k = 10, v_s = {args.vs}; reference RK4 dt = 1.25e-3; "
          f"stability bounds (k_max = 10): " + ", ".join(f"{s} {b:.4f}" for s, b in bounds.items()))
    print(table(rows, ["solver", "dt", "err sigma_max", "err E_s", "same order", "max|t/s*-1|", "wall s"]))
    write_json("bench_accuracy", dict(machine=machine(), lattice=[args.cols, args.rows], samples=args.samples,
                                      vs=args.vs, stability_bounds=bounds, runs=data))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        for solver, m in (("rk4", "o"), ("heun", "^"), ("euler", "s")):
            pts = [d for d in data if d["solver"] == solver and d["stable"]]
            ax.loglog([d["wall_seconds"] for d in pts], [max(d["sigma_max_rel_error"], 1e-16) for d in pts], m + "-",
                      label=f"{solver} (dt {pts[0]['dt']:g} ... {pts[-1]['dt']:g})")
        ax.set_xlabel("wall time of the run (s)")
        ax.set_ylabel("relative error of sigma_max")
        ax.legend(fontsize=8)
        ax.set_title("accuracy against cost", fontsize=10)
        fig.tight_layout()
        fig.savefig(RESULTS / "bench_accuracy.png", dpi=120)
    except Exception as e:
        print("plot skipped:", e)


if __name__ == "__main__":
    main()
