"""Stability map: where each method blows up, stalls or cuts the wrong springs, over k and dt.

    python benchmarks/bench_stability.py [--cols 11 --rows 10 --vs 1e-2] [--quick]

For k = k1/k2 from 1 to 1000 (r = 0.1, one disorder sample per k) and dt from a quarter to
twice each method's a-priori bound dt* = limit / lambda_max (lambda_max <= 6 k / eta), every
run goes to complete fracture with the a-priori check off and is classified:

* ``unstable``: the runtime energy guard stopped it (or positions went non-finite);
* ``stalled``: it reached max_strain still connected;
* ``wrong cuts``: it disconnected, but not by the reference's cuts in the reference's order
  (RK4 at dt = dt*/10);
* ``ok``: the reference's cuts in its order.

Methods: Euler, Heun and RK4 on the C engine, RKC2 (4 stages) on the JAX engine (k <= 100
there: it is the slow engine), and the adaptive RKC, plain and hybrid (RK4 steps wherever
1.1 h rho lies within RK4's interval, the recommended method), on the C engine over rtol = 1e-4 ... 1e-10
(its stages cover 1.1 h rho, rho = 6 (k_max + T_max), at every step, so its axis is the
tolerance; it must never be unstable, and a tolerance it cannot meet must stop with its own
status, step_collapsed, counted here as unstable); and diffrax's Tsit5 (explicit, not
stabilised: its PID controller alone keeps it stable, by rejecting steps; at most 2e5 steps
between two cuts, past which it stops with step_collapsed) over the same tolerances. Prints a table, writes benchmarks/results/bench_stability.json
and the figure (default docs/figures/stability_map.png, linked from the README).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, table, write_json  # noqa: E402

CLASSES = ("ok", "wrong cuts", "stalled", "unstable")
COLOURS = {"ok": "tab:green", "wrong cuts": "tab:orange", "stalled": "tab:purple", "unstable": "tab:red"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cols", type=int, default=11)
    ap.add_argument("--rows", type=int, default=10)
    ap.add_argument("--vs", type=float, default=1e-2)
    ap.add_argument("--quick", action="store_true", help="three k and four dt (a smoke run)")
    ap.add_argument("--replot", action="store_true", help="redraw the figure from the JSON of the last run")
    ap.add_argument("--figure", default=str(Path(__file__).parent.parent / "docs" / "figures" / "stability_map.png"))
    args = ap.parse_args(argv)
    if args.replot:
        import json

        data = json.loads((RESULTS / "bench_stability.json").read_text())["runs"]
        _figure(data, list(dict.fromkeys(d["method"] for d in data)), args.figure)
        return

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    ks = [1.0, 10.0, 100.0] if args.quick else [1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0]
    factors = [0.5, 0.95, 1.05, 2.0] if args.quick else [0.25, 0.5, 0.8, 0.95, 1.05, 1.2, 1.5, 2.0]
    methods = [("euler", "euler", 1e9), ("heun", "heun", 1e9), ("rk4", "rk4", 1e9), ("rkc2 (4 stages)", jf.RKC2(stages=4), 100.0),
               ("rkc (adaptive)", jf.RKC(), 1e9), ("rkc hybrid (adaptive)", jf.RKC(hybrid=True), 1e9),
               ("stabilized4 (adaptive)", jf.Stabilized4(), 1e9),
               ("tsit5 (adaptive)", jf.Tsit5(max_steps=200_000), 1e9)]
    rtols = [1e-4, 1e-7, 1e-10] if args.quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10]
    soft = jf.draw_soft(__import__("jax").random.PRNGKey(0), L, 0.1)
    data, rows = [], []
    t_all = time.perf_counter()
    for k in ks:
        kk = np.asarray(jf.spring_constants(soft, k, 1.0))
        k_max = float(kk.max())
        bound_rk4 = jf.stability_bound(k_max, jf.RK4())
        ref = jf.simulate(kk, L, vs=args.vs, dt=bound_rk4 / 10)
        order = list(np.asarray(ref.break_spring)[: int(ref.n_cut)])
        for label, solver, k_cap in methods:
            if k > k_cap:
                continue
            sol = jf.methods.base.get_method(solver)
            adaptive = sol.adaptive
            bound = float("nan") if sol.host else jf.stability_bound(k_max, sol)  # Tsit5: no a-priori bound
            for f in (rtols if adaptive else factors):
                dt = 1e-2 if adaptive else f * bound
                extra = dict(solver=dataclasses.replace(sol, rtol=f), crossing="located") if adaptive else dict(solver=sol)
                t = time.perf_counter()
                res = jf.simulate(kk, L, vs=args.vs, dt=dt, check_stability=False, check=False,
                                  max_strain=2.0, **extra)
                wall = time.perf_counter() - t
                status = res.status_names()[0]
                cuts = list(np.asarray(res.break_spring)[: int(res.n_cut)])
                if status in ("unstable", "step_collapsed"):
                    cls = "unstable"
                elif status != "disconnected":
                    cls = "stalled"
                else:
                    cls = "ok" if cuts == order else "wrong cuts"
                err = abs(float(res.sigma_max) / float(ref.sigma_max) - 1)
                data.append(dict(method=label, k=k, dt=dt, dt_over_bound=f, bound=bound, cls=cls, status=status,
                                 sigma_max_rel_error=err, steps=int(res.n_steps), evals=int(res.n_evals), wall_seconds=wall))
                rows.append((label, f"{k:g}", f"{f:.2g}", f"{dt:.3g}", cls, f"{err:.1e}", int(res.n_steps), int(res.n_evals), f"{wall:.1f}"))
    total = time.perf_counter() - t_all
    print(f"{args.cols} x {args.rows}, r = 0.1, v_s = {args.vs}; reference RK4 at dt*/10; {total:.0f} s in all")
    print(table(rows, ["method", "k", "dt/dt* (rkc: rtol)", "dt", "class", "err sigma_max", "steps", "evals", "wall s"]))
    write_json("bench_stability", dict(machine=machine(), lattice=[args.cols, args.rows], vs=args.vs, runs=data))
    _figure(data, [m[0] for m in methods], args.figure)


def _figure(data, labels, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(labels), figsize=(3.2 * len(labels), 3.4))
    for ax, label in zip(axes, labels):
        adaptive = label.endswith("(adaptive)")
        pts = [d for d in data if d["method"] == label]
        for cls in CLASSES:
            sel = [d for d in pts if d["cls"] == cls]
            ax.semilogx([d["k"] for d in sel], [d["dt_over_bound"] for d in sel], "o", ms=6, color=COLOURS[cls],
                        label=cls)
        if adaptive:
            ax.set_yscale("log")
            ax.set_ylabel("rtol (PID control only: not stabilised)" if label.startswith("tsit5")
                          else "rtol (stages cover 1.1 h rho at every step)", fontsize=8)
        else:
            ax.axhline(1.0, color="k", lw=1, label="a-priori bound")
            ax.set_ylim(0.1, 2.2)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("k = k1 / k2")
    axes[0].set_ylabel("dt / (stability limit / 6 k_max)")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("stability map: 11 x 10, r = 0.1, v_s = 1e-2, every run to fracture", fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print("figure:", path)


if __name__ == "__main__":
    main()
