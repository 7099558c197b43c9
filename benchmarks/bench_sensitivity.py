"""Sensitivities of the headline ensemble from the C engine, against the same ensemble without.

    python benchmarks/bench_sensitivity.py [--samples 30] [--paper] [--fd 2] [--slope 0.5]

30 samples at r = 0.1, k = 10, v_s = 1e-3 on 51 x 50 to complete fracture (seed 0, as
``jaxfrac run``), by ``run_ensemble`` on the C engine with the recommended method (and, with
``--paper``, the paper's RK4): first without tangents, then with the three sensitivities k1
(the hard springs' constant), k2 (the soft ones') and v_s, in one process (the issue's target:
at most 3x the time without them; aim 2x). Then

* ``--fd N``: central finite differences (relative step 1e-5, same method at rtol 1e-11 and
  crossings located to 1e-12, so that the step-size decisions differ negligibly) on the first
  N samples against the engine's derivatives;
* ``--slope D``: the slope of the ensemble's mean sigma_max between k1 = 10 - D and 10 + D (the
  derivative of the mean, as a k sweep measures it) against the mean of the pathwise
  derivatives; they differ where a change of k1 changes cut orders.

Writes benchmarks/results/bench_sensitivity.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402

NAMES = ("sigma_max", "eps_max", "E_s", "E_r")
PARAMS = ("k1", "k2", "vs")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--paper", action="store_true", help="also the paper's method (RK4, about 10 min)")
    ap.add_argument("--fd", type=int, default=2, help="samples checked against central differences")
    ap.add_argument("--slope", type=float, default=0.5, help="half-width in k1 of the mean's slope (0: skip)")
    args = ap.parse_args(argv)

    import jax

    import jaxfrac as jf
    from jaxfrac.run import sensitivities as _sensitivity
    from jaxfrac.physics.disorder import ensemble_soft

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    soft = ensemble_soft(0, L, 0.1, args.samples)
    K = np.where(soft, 1.0, 10.0)
    tangents = {p: _sensitivity.for_parameter(p, soft, K) for p in PARAMS}
    methods = {f"recommended ({jf.RECOMMENDED['solver']!r}, {jf.RECOMMENDED['crossing']} crossings)": dict(jf.RECOMMENDED)}
    if args.paper:
        methods["paper (rk4 dt=0.01, linear)"] = dict(solver="rk4", dt=1e-2)
    out = dict(machine=machine(), samples=args.samples, lattice=[args.cols, args.rows], methods={})
    rows = []
    for name, opts in methods.items():
        # compile both programs first (a few steps of the ensemble loop, with and without tangents)
        jf.run_ensemble(K[:1], L, vs=1e-3, max_strain=1e-3, **opts)
        jf.run_ensemble(K[:1], L, vs=1e-3, max_strain=1e-3, tangents={p: _sensitivity.for_parameter(p, soft[:1], K[:1])
                                                                         for p in PARAMS}, **opts)
        t = time.perf_counter()
        res = jf.run_ensemble(K, L, vs=1e-3, **opts)
        t_plain = time.perf_counter() - t
        t = time.perf_counter()
        res_t, sens = jf.run_ensemble(K, L, vs=1e-3, tangents=tangents, **opts)
        t_tan = time.perf_counter() - t
        same = bool(np.array_equal(np.asarray(res.sigma_max), np.asarray(res_t.sigma_max)))
        rows.append([name, f"{t_plain:.1f}", f"{t_tan:.1f}", f"{t_tan / t_plain:.2f}", same])
        m = out["methods"][name] = dict(wall_plain=t_plain, wall_tangents=t_tan, ratio=t_tan / t_plain,
                                        primal_identical=same, mean={}, stderr={})
        for p in PARAMS:
            for q in NAMES:
                x = np.asarray(sens[p][q])
                m["mean"][f"d{q}/d{p}"] = float(x.mean())
                m["stderr"][f"d{q}/d{p}"] = float(x.std(ddof=1) / np.sqrt(len(x)))
        print(f"{name}: {t_plain:.1f} s without, {t_tan:.1f} s with 3 sensitivities", flush=True)
    print("\nwall time (s), one process, the C engine:")
    print(table(rows, ["method", "plain", "k1,k2,vs", "ratio", "same primal"]))
    name0 = next(iter(methods))
    m0 = out["methods"][name0]
    print(f"\nensemble means ({name0}; +- standard error):")
    print(table([[k, f"{m0['mean'][k]:.5g}", f"{m0['stderr'][k]:.3g}"] for k in m0["mean"]],
                ["derivative", "mean", "std.err."]))

    if args.fd:  # central differences on the first samples, at a tight tolerance
        tight = dict(solver=jf.RKC(rtol=1e-11), crossing="located", crossing_tol=1e-12)
        fd_rows, worst = [], 0.0
        for i in range(min(args.fd, args.samples)):
            def f(x, i=i):
                r = jf.simulate(jf.spring_constants(soft[i], x[0], x[1]), L, vs=x[2], **tight)
                return np.asarray([r.sigma_max, r.eps_max, r.E_s, r.E_r])

            def cuts(x, i=i):  # the springs cut, in order
                r = jf.simulate(jf.spring_constants(soft[i], x[0], x[1]), L, vs=x[2], **tight)
                return np.asarray(r.break_spring)[: int(r.n_cut)]

            x0 = np.array([10.0, 1.0, 1e-3])
            J = np.asarray(jax.jacfwd(lambda x, i=i: jax.numpy.stack(
                [getattr(jf.simulate(jf.spring_constants(soft[i], x[0], x[1]), L, vs=x[2], **tight), q)
                 for q in NAMES]))(jax.numpy.asarray(x0)))
            for j, p in enumerate(PARAMS):
                h = 1e-5 * x0[j]
                e = np.zeros(3)
                e[j] = h
                fd = (f(x0 + e) - f(x0 - e)) / (2 * h)
                rel = np.abs(J[:, j] - fd) / np.abs(fd)
                c0, cp, cm = cuts(x0), cuts(x0 + e), cuts(x0 - e)
                same = len(c0) == len(cp) == len(cm) and bool(np.all(c0 == cp) and np.all(c0 == cm))
                if same:
                    worst = max(worst, float(rel[:3].max()))
                fd_rows.append([i, p] + [f"{r:.1e}" for r in rel] + ["yes" if same else "no"])
        print("\n|engine - central difference| / |central difference| (rtol 1e-11, located to 1e-12; the")
        print("pathwise derivative is the difference quotient's limit only where the cut order is the same):")
        print(table(fd_rows, ["sample", "d/d"] + list(NAMES) + ["same cuts at +-h"]))
        out["fd"] = dict(rows=fd_rows, worst_sigma_eps_Es=worst)

    if args.slope:  # the derivative of the mean against the mean of the derivatives
        opts = methods[name0]
        means = []
        for k1 in (10.0 - args.slope, 10.0 + args.slope):
            r = jf.run_ensemble(np.where(soft, 1.0, k1), L, vs=1e-3, **opts)
            means.append(np.asarray(r.sigma_max).mean())
        slope = (means[1] - means[0]) / (2 * args.slope)
        pw = m0["mean"]["dsigma_max/dk1"]
        print(f"\nd<sigma_max>/dk1 from <sigma_max> at k1 = 10 -+ {args.slope:g}: {slope:.5g}; "
              f"<d sigma_max/dk1> pathwise: {pw:.5g} +- {m0['stderr']['dsigma_max/dk1']:.2g}")
        out["slope"] = dict(half_width=args.slope, mean_slope=slope, pathwise_mean=pw,
                            pathwise_stderr=m0["stderr"]["dsigma_max/dk1"])
    print(f"\n{write_json('bench_sensitivity', out)}")


if __name__ == "__main__":
    main()
