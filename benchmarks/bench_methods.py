"""Methods charted: cost per sample against each error, per method, against a converged reference.

    python benchmarks/bench_methods.py [--points headline|chart] [--samples 4] [--cols 51 --rows 50]
    python benchmarks/bench_methods.py --only recommended --samples 30   # the final choice, 30 samples

For each (r, k) point (``headline``: r = 0.1, k = 10; ``chart``: r in {0, 0.1, 0.4} at k = 10
and k in {2, 50} at r = 0.1) and its first ``--samples`` disorder samples (seed 0, as
``jaxfrac run``), v_s = 1e-3, to complete fracture on the C engine:

* the reference: RK4 at dt = 5e-3 (a quarter of its stability bound where that is smaller)
  with crossings located to 1e-10 thr (float64);
* the paper's method (RK4, dt = 1e-2 or half its stability bound if smaller, one linear redo
  per crossing), RK4 with located crossings at that dt and twice it, the adaptive RKC at rtol = 1e-7 ... 1e-10 with located
  crossings (and rtol = 1e-8 with the paper's linear crossings), and the hybrid RKC at
  rtol = 1e-8 ... 1e-9 with located crossings (the recommended method, ``jaxfrac.RECOMMENDED``,
  is one of them, marked).

Per method: wall time per sample (the batch's wall time / samples, both cores, compile
excluded), force evaluations per sample (the cost that does not depend on the machine), and
the largest relative error over the samples of sigma_max, eps_max, E_s, E_r, the largest
|N_cut - N_cut ref|, the shortest common prefix of the break order and the smallest fraction of
the cut set shared with the reference. Prints a table, writes benchmarks/results/methods.json
and the Pareto chart docs/figures/pareto.png (one line per method family over its dt or
tolerance; the paper's method marked).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "pareto.png"
POINTS = {"headline": [(0.1, 10.0)], "chart": [(0.0, 10.0), (0.1, 10.0), (0.4, 10.0), (0.1, 2.0), (0.1, 50.0)]}
ERRORS = ("sigma_max", "eps_max", "E_s", "E_r")


def methods(k_max: float = 10.0):
    """(family, label, options) of every method charted, the paper's first. The paper's dt is
    0.01, or half the RK4 stability bound where that is smaller (k > 10, as the k sweep of the
    reproduction runs it); RK4 with located crossings at that dt and at twice it (if stable)."""
    import jaxfrac as jf

    bound = jf.stability_bound(k_max, jf.RK4())
    dt0 = min(1e-2, 0.5 * bound)
    out = [("paper", f"rk4 dt={dt0:.3g} linear", dict(solver="rk4", dt=dt0))]
    for dt in (dt0, 2 * dt0):
        if dt <= bound:
            out.append(("rk4 located", f"rk4 dt={dt:.3g} located", dict(solver="rk4", dt=dt, crossing="located")))
    for rtol in (1e-7, 1e-8, 1e-9, 1e-10):
        out.append(("rkc located", f"rkc rtol={rtol:g} located", dict(solver="rkc", rtol=rtol, crossing="located")))
    out.append(("rkc linear", "rkc rtol=1e-08 linear", dict(solver="rkc", rtol=1e-8)))
    for rtol in (1e-8, 4e-9, 2e-9, 1e-9):
        out.append(("rkc hybrid located", f"rkc hybrid rtol={rtol:g} located",
                    dict(solver=jf.RKC(rtol=rtol, hybrid=True), crossing="located")))
    out += [("stabilized4 located", f"stabilized4 rtol={rtol:g} located", dict(solver=jf.Stabilized4(rtol=rtol), crossing="located")) for rtol in (2e-8, 5e-9, 2e-9)]
    return out


def compare(res, ref) -> dict:
    """Errors of one run against the reference, over the samples."""
    out = {}
    for name in ERRORS:
        a, b = np.asarray(getattr(res, name), float), np.asarray(getattr(ref, name), float)
        out[name] = float(np.max(np.abs(a / b - 1)))
    out["n_cut"] = int(np.max(np.abs(np.asarray(res.n_cut) - np.asarray(ref.n_cut))))
    prefix, shared, same = [], [], 0
    for i in range(len(np.asarray(ref.n_cut))):
        x = list(np.asarray(res.break_spring[i])[: int(res.n_cut[i])])
        y = list(np.asarray(ref.break_spring[i])[: int(ref.n_cut[i])])
        p = next((j for j, (u, v) in enumerate(zip(x, y)) if u != v), min(len(x), len(y)))
        prefix.append(p / max(len(y), 1))
        shared.append(len(set(x) & set(y)) / max(len(set(x) | set(y)), 1))
        same += set(x) == set(y)
    out.update(order_prefix=float(min(prefix)), cut_set_shared=float(min(shared)), same_cut_set=int(same))
    return out


def run(jf, K, lattice, opts):
    jf.simulate_batch(K[:1], lattice, max_steps=20, check=False, vs=1e-3, **opts)  # compile
    t = time.perf_counter()
    res = jf.simulate_batch(K, lattice, vs=1e-3, **opts)
    return res, time.perf_counter() - t


def plot(data, path: Path):
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ERRORS), figsize=(4.2 * len(ERRORS), 3.8), constrained_layout=True)
    # drawn solid: the headline point where charted, else the first
    first = next((p for p in data["points"] if (p["r"], p["k"]) == (0.1, 10.0)), data["points"][0])
    styles = {"paper": ("k", "*"), "rk4 located": ("C0", "o"), "rkc located": ("C3", "s"), "rkc linear": ("C2", "^"),
              "rkc hybrid located": ("C4", "D"), "stabilized4 located": ("C5", "v")}
    for ax, err in zip(axes, ERRORS):
        for point in data["points"]:
            for fam, (color, marker) in styles.items():
                rows = [m for m in point["methods"] if m["family"] == fam]
                if not rows:
                    continue
                x = [m["evals_per_sample"] for m in rows]
                y = [max(m["errors"][err], 1e-16) for m in rows]
                ax.loglog(x, y, marker=marker, color=color, ms=9 if fam == "paper" else 5, lw=1,
                          alpha=0.4 + 0.6 * (point is first),
                          label=(fam if point is first else None) if err == ERRORS[0] else None)
            rec = [m for m in point["methods"] if m.get("recommended")]
            ax.loglog([m["evals_per_sample"] for m in rec], [max(m["errors"][err], 1e-16) for m in rec], "o", ms=12,
                      mfc="none", mec="k", label="recommended" if err == ERRORS[0] and point is first else None)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # decades only: no crowded labels
        ax.set_xlabel("force evaluations per sample")
        ax.set_ylabel(f"max relative error of {err}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6, title=f"solid: r={first['r']:g}, k={first['k']:g}; faded: the other points"
                   if len(data["points"]) > 1 else None, title_fontsize=6)
    fig.suptitle(f"cost against accuracy, {data['lattice'][0]} x {data['lattice'][1]}, v_s = 1e-3 "
                 f"(reference: RK4 dt = 5e-3, crossings located to 1e-10)", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", choices=list(POINTS), default="headline")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--figure", default=str(FIGURE))
    ap.add_argument("--replot", action="store_true", help="redraw the figure from the JSON of the last run")
    ap.add_argument("--only", choices=["all", "recommended"], default="all",
                    help="recommended: the reference, the paper's method and the recommended one only (the "
                         "final choice's check on more samples; writes methods_recommended.json, no figure)")
    args = ap.parse_args(argv)
    if args.replot:
        import json

        from common import RESULTS

        plot(json.loads((RESULTS / "methods.json").read_text()), Path(args.figure))
        return

    import jaxfrac as jf

    jf.enable_x64()
    lattice = jf.Lattice(args.cols, args.rows)
    data = dict(machine=machine(), lattice=[args.cols, args.rows], vs=1e-3, samples=args.samples, points=[])
    for r, k in POINTS[args.points]:
        K = jf.ensemble_spring_constants(0, lattice, r, k, args.samples)
        dt_ref = min(5e-3, 0.25 * jf.stability_bound(float(np.max(K)), jf.RK4()))
        ref, t_ref = run(jf, K, lattice, dict(solver="rk4", dt=dt_ref, crossing="located", crossing_tol=1e-10))
        rows, point = [], dict(r=r, k=k, reference_seconds_per_sample=t_ref / args.samples, methods=[])
        base = paper = None
        for fam, label, opts in methods(float(np.max(K))):
            rec = opts == dict(jf.RECOMMENDED)
            if args.only == "recommended" and not (rec or fam == "paper"):
                continue
            res, w = run(jf, K, lattice, opts)
            evals = float(np.mean(np.asarray(res.n_evals)))
            base = base or (w, evals)
            paper = paper or res
            e = compare(res, ref)
            e_paper = compare(res, paper)  # the headline target is set against the paper's method
            point["methods"].append(dict(family=fam, label=label, options={n: (v if isinstance(v, (str, float)) else repr(v))
                                                                            for n, v in opts.items()},
                                         seconds_per_sample=w / args.samples,
                                         evals_per_sample=evals, speedup_wall=base[0] / w,
                                         speedup_evals=base[1] / evals, errors=e, against_paper=e_paper,
                                         recommended=rec))
            rows.append((label, f"{w / args.samples:.2f}", f"{evals:.3g}", f"{base[0] / w:.1f}", f"{base[1] / evals:.1f}",
                         *(f"{e[n]:.1e}" for n in ERRORS), e["n_cut"], f"{e['order_prefix']:.2f}",
                         f"{e['same_cut_set']}/{args.samples}"))
        data["points"].append(point)
        print(f"\nr = {r:g}, k = {k:g}: {args.samples} samples, {args.cols} x {args.rows}, v_s = 1e-3; "
              f"reference {t_ref / args.samples:.1f} s per sample")
        print(table(rows, ["method", "s/sample", "evals", "x wall", "x evals", *(f"err {n}" for n in ERRORS),
                           "dN_cut", "prefix", "same set"]))
        print("against the paper's method on the same samples: " + "; ".join(
            f"{m['label']}: max d sigma_max {m['against_paper']['sigma_max']:.1e}, d E_s {m['against_paper']['E_s']:.1e}, "
            f"same cut set {m['against_paper']['same_cut_set']}/{args.samples}" for m in point["methods"][1:]))
    if args.only == "recommended":
        write_json("methods_recommended", data)
        return
    write_json("methods", data)
    plot(data, Path(args.figure))
    print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
