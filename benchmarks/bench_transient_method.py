"""Prototype count: would RK4 with an embedded error estimate pay in the post-cut transients?

    python benchmarks/bench_transient_method.py [--cols 21 --rows 20] [--samples 2] [--cuts 30]
                                                [--rtol 1e-9] [--methods rkc hybrid]
                                                [--methods hybrid switched:5 stabilized4]

Issue 10's open lever, counted before it is built into the engines. After a cut the lattice
rings down; there the adaptive RKC2 (second order) takes short, accuracy-limited steps of two
or three stages. Classical RK4 carries a third-order solution for free: with k5 = f(y1) (the
next step's first evaluation),

    y^ = y0 + h (k1 / 6 + k2 / 3 + k3 / 3 + k5 / 6),   est = y1 - y^ = h (k4 - k5) / 6,

so an error-controlled RK4 costs 4 evaluations per step, like the fixed one. The *hybrid*
takes that RK4(3) step wherever the step the error control asks for lies within RK4's
stability interval (2.785 / (margin rho)), and the engine's RKC2 step otherwise.

This is an independent host loop (one sample at a time, jitted evaluations of jaxfrac's force
field ``_kernels.grid_eval``), not the engine: it counts force evaluations, not time. Both
methods share everything else: the RMS norm with weights atol + rtol max(|y0|, |y1|), a step
rejected above 1, the next h from 0.8 norm^(-1/p) within [0.2, 5] (p = 3 for RKC2, 4 for
RK4(3)), the step after a cut at most dt = 0.01, crossings located by Illinois regula falsi
to 1e-6 thr on redo steps (counted), one spring cut per crossing. The reference is RK4 at
dt = 2.5e-3 with the same located crossings. Per method: evaluations, the share of them within
10 time units after a cut, the errors of the stress at each cut and of the cut times, and
whether the cut sequence is the reference's. Writes benchmarks/results/transient_method.json.

The fourth-order stabilized method of benchmarks/stabilized4.py (run that first: it writes the
coefficient table this reads) is counted the same way: "stabilized4" alone (the fewest stages
covering margin h rho, the next h from 0.8 norm^(-1/4)), or "switched:T", it within T time units
after a cut and the hybrid elsewhere (NOTES.md, entry 44).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402

RK4_INTERVAL = 2.785  # the real stability interval of classical RK4


def build(L, walls="free", criterion="force"):
    import jax
    import jax.numpy as jnp

    from jaxfrac.physics import forces as _kernels

    @jax.jit
    def evaluate(u, k, vs):
        e = _kernels.grid_eval(u, k, vs, lattice=L, walls=walls, criterion=criterion)
        return e.velocity, e.s, jnp.mean(e.sigma)

    return evaluate


def run(L, k_grid, vs, method, rtol, n_cuts, thr=1.0, dt=1e-2, tol=1e-6, fourth=None):
    """One sample to its n_cuts-th cut: (evaluations, evaluations within 10 time units after a
    cut, [(time, spring, sigma before the cut)]). ``fourth``: the fourth-order stabilized
    method of benchmarks/stabilized4.py, for the methods "stabilized4" (it alone, its fewest
    stages covering margin h rho) and "switched:T" (it within T time units after a cut, the
    hybrid elsewhere)."""
    import jax.numpy as jnp

    import jaxfrac as jf
    from jaxfrac.engine.loop import spectral_bound

    evaluate = _EVAL[id(L)]
    rkc = jf.RKC(rtol=rtol or 1e-9, max_stages=64)  # (the reference uses only its stability table)
    tab = rkc.table()
    limits = tab[:, 0, 2]
    k = jnp.asarray(k_grid)
    rho = float(spectral_bound(float(np.max(k_grid)), thr, "force", "half", L))
    u = jnp.zeros((2, L.cols, L.rows))
    f0, s0, _ = evaluate(u, k, vs)
    t, h, evals, evals_after, last_cut = 0.0, dt, 0, 0, -1e9
    cuts = []

    def count(n):
        nonlocal evals, evals_after
        evals += n
        if t - last_cut < 10.0:
            evals_after += n

    def f(y):
        return evaluate(y, k, vs)[0]

    def fourth_order(h):
        """Whether this step is the stabilized fourth-order method's."""
        if method == "stabilized4":
            return True
        return (method.startswith("switched:") and t - last_cut < float(method.split(":")[1])
                and fourth.stages_for(rkc.margin * h * rho) is not None)

    def step(u, f0, h):
        """(u1, f1, s1, sigma1, (est, order) or None, evaluations)."""
        if fourth_order(h):
            u1, f1, est, ev = fourth.step(f, u, f0, h, fourth.stages_for(rkc.margin * h * rho))
            _, s1, sig1 = evaluate(u1, k, vs)
            return u1, f1, s1, sig1, (est, 4), ev
        hybrid = method == "hybrid" or method.startswith("switched:")
        if method == "reference" or (hybrid and rkc.margin * h * rho <= RK4_INTERVAL):
            k2 = f(u + 0.5 * h * f0)
            k3 = f(u + 0.5 * h * k2)
            k4 = f(u + h * k3)
            u1 = u + (h / 6) * (f0 + 2 * k2 + 2 * k3 + k4)
            f1, s1, sig1 = evaluate(u1, k, vs)
            est = None if method == "reference" else ((h / 6) * (k4 - f1), 4)  # RK4(3): (h/6)(k4 - f(y1))
            return u1, f1, s1, sig1, est, 4
        s = int(np.clip(np.searchsorted(limits[2:], rkc.margin * h * rho) + 2, 2, rkc.max_stages))
        row = tab[s]
        y_prev2, y_prev = u, u + row[0, 0] * h * f0
        for j in range(2, s + 1):
            c0, mu, nu, mu_t, ga_t = row[j]
            y_prev2, y_prev = y_prev, c0 * u + mu * y_prev + nu * y_prev2 + mu_t * h * f(y_prev) + ga_t * h * f0
        u1 = y_prev
        f1, s1, sig1 = evaluate(u1, k, vs)
        return u1, f1, s1, sig1, (0.8 * (u - u1) + 0.4 * h * (f0 + f1), 3), s

    def norm(est, u0, u1):
        w = rtol + rtol * jnp.maximum(jnp.abs(u0), jnp.abs(u1))
        return float(jnp.sqrt(jnp.mean((est / w) ** 2)))

    while len(cuts) < n_cuts and t < 1e6:
        if method == "reference":
            h = dt
        elif method == "stabilized4":
            h = min(h, fourth.intervals[-1] / (rkc.margin * rho))
        elif method == "rkc" or rkc.margin * h * rho > RK4_INTERVAL:
            h = min(h, limits[-1] / (rkc.margin * rho))
        u1, f1, s1, sig1, est, ev = step(u, f0, h)
        count(ev)
        if est is not None:
            e = norm(est[0], u, u1)
            fac = min(5.0, max(0.2, 0.8 * max(e, 1e-12) ** (-1.0 / est[1])))
            if e > 1.0:
                h *= fac
                continue
            h_next = h * fac
        else:
            h_next = dt
        s1n = np.asarray(s1)
        if np.any(s1n > thr):
            # locate the first crossing: Illinois regula falsi on the spring that crosses first
            s0n = np.asarray(s0)
            over = np.flatnonzero(s1n.ravel() > thr)
            fr = (thr - s0n.ravel()[over]) / (s1n.ravel()[over] - s0n.ravel()[over])
            a = over[np.argmin(fr)]
            lo, glo, hi, ghi, side = 0.0, s0n.ravel()[a] - thr, h, s1n.ravel()[a] - thr, 0
            for _ in range(50):
                hh = lo - glo * (hi - lo) / (ghi - glo)
                u1, f1, s1, sig1, _, ev = step(u, f0, hh)
                count(ev)
                g = float(np.asarray(s1).ravel()[a]) - thr
                if abs(g) <= tol * thr:
                    break
                if g > 0:
                    hi, ghi = hh, g
                    glo = glo * 0.5 if side == 1 else glo
                    side = 1
                else:
                    lo, glo = hh, g
                    ghi = ghi * 0.5 if side == -1 else ghi
                    side = -1
            h_used = hh
            t += h_used
            cuts.append((t, int(a), float(sig1)))
            k = k.reshape(-1).at[a].set(0.0).reshape(k.shape)
            last_cut = t
            u = u1
            f0, s0, _ = evaluate(u, k, vs)  # the velocity after the cut
            count(1)
            h = min(h_next, dt)
            continue
        t += h
        u, f0, s0 = u1, f1, s1
        h = h_next
    return evals, evals_after, cuts


_EVAL: dict = {}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cols", type=int, default=21)
    ap.add_argument("--rows", type=int, default=20)
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--cuts", type=int, default=30)
    ap.add_argument("--vs", type=float, default=3e-3)
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-8, 1e-9])
    ap.add_argument("--methods", nargs="+", default=["rkc", "hybrid"],
                    help="rkc, hybrid, stabilized4, switched:T (the last two need benchmarks/stabilized4.py's table)")
    ap.add_argument("--name", default="transient_method", help="the JSON's name in benchmarks/results")
    args = ap.parse_args(argv)
    fourth = None
    if any(m == "stabilized4" or m.startswith("switched:") for m in args.methods):
        from stabilized4 import load
        fourth = load()

    import jaxfrac as jf
    from jaxfrac.physics.disorder import ensemble_soft

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    _EVAL[id(L)] = build(L)
    soft = ensemble_soft(0, L, 0.1, args.samples)
    out = dict(machine=machine(), lattice=[args.cols, args.rows], vs=args.vs, cuts=args.cuts, runs=[])
    rows = []
    for i in range(args.samples):
        k = np.where(soft[i], 1.0, 10.0) * np.asarray(L.initial_alive)
        flat = np.zeros(3 * L.cols * L.rows)
        flat[np.asarray(L.spring_grid_index)] = k
        k_grid = flat.reshape(3, L.cols, L.rows)
        ref = run(L, k_grid, args.vs, "reference", 0.0, args.cuts)
        ref_cuts = np.array(ref[2])
        for rtol in args.rtol:
            for method in args.methods:
                ev, ev_after, cuts = run(L, k_grid, args.vs, method, rtol, args.cuts, fourth=fourth)
                c = np.array(cuts)
                same = bool(np.array_equal(c[:, 1], ref_cuts[:, 1]))
                err_sig = float(np.max(np.abs(c[:, 2] / ref_cuts[:, 2] - 1)))
                err_t = float(np.max(np.abs(c[:, 0] / ref_cuts[:, 0] - 1)))
                rows.append([i, method, f"{rtol:g}", ev, f"{ev_after / ev:.2f}", f"{ref[0] / ev:.1f}",
                             f"{err_sig:.1e}", f"{err_t:.1e}", same])
                out["runs"].append(dict(sample=i, method=method, rtol=rtol, evals=ev, evals_after_cuts=ev_after,
                                        evals_reference=ref[0], err_sigma_at_cuts=err_sig, err_cut_times=err_t,
                                        same_cuts=same))
                print(table(rows[-1:], ["sample", "method", "rtol", "evals", "after cuts", "x ref", "err sigma",
                                         "err t", "same cuts"]), flush=True)
    print(table(rows, ["sample", "method", "rtol", "evals", "share within 10 after cuts", "ref evals / evals",
                       "err sigma at cuts", "err cut times", "same cuts"]))
    write_json(args.name, out)


if __name__ == "__main__":
    main()
