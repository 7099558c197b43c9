"""The quasi-static response: one solve against the gradient of Y over every spring constant.

    python benchmarks/bench_static.py [--cols 51 --rows 50 --repeats 15] [--no-cg] [--dense]

Rows (51 x 50 uncracked lattice, compressible walls, r = 0.1, k = 10, a new sample of k for
every call so that no call finds its factors cached from an earlier one):

* the SciPy reference solve (tests/static_reference.py: full-matrix assembly, spsolve),
* ``jf.static_response`` (jitted): Y, nu and the displacements by one sparse LU solve,
* ``jax.value_and_grad`` of Y with respect to all spring constants (jitted): the forward solve
  and one adjoint back-substitution with the same factors,
* the same with the factor memo switched off (the adjoint refactorises),
* a matrix-free conjugate-gradient solve (lineax, rtol = atol = 1e-12) of the same system,
  and with ``--dense`` a dense Cholesky solve, for the choice of solver.

Median of ``--repeats`` calls after a warm-up (compilation excluded); the solve and the
gradient are timed alternately, call by call and in alternating order, so that their ratio
sees the same load. Writes
benchmarks/results/bench_static.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE.parent))  # this checkout's jaxfrac
from common import machine, table, write_json  # noqa: E402


def _median(fn, args, repeats, before=None):
    fn(args[0])  # warm-up (compiles)
    ts = []
    for a in args[1 : repeats + 1]:
        if before:
            before()
        t = time.perf_counter()
        fn(a)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--no-cg", action="store_true", help="skip the conjugate-gradient row")
    ap.add_argument("--dense", action="store_true", help="add a dense Cholesky solve (seconds)")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import jaxfrac as jf
    from jaxfrac.physics import static as _static
    from static_reference import static_response as reference_response

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows, crack=False)
    n = args.repeats + 1
    ks = [jnp.asarray(k) for k in np.asarray(jf.ensemble_spring_constants(0, L, 0.1, 10.0, n))]
    clear = _static.clear_factor_cache

    solve = jax.jit(lambda k: jf.static_response(k, L))
    vg = jax.jit(jax.value_and_grad(lambda k: jf.static_response(k, L).youngs_modulus))
    rows, out = [], {}

    out["scipy_reference"] = _median(lambda k: reference_response(L, np.asarray(k)), ks, args.repeats)
    # the two headline rows interleaved call by call (the machine's load drifts)
    jax.block_until_ready((solve(ks[0]), vg(ks[0])))
    t_solve, t_grad = [], []
    for i in range(1, n):
        pair = ((solve, t_solve), (vg, t_grad))
        for fn, ts in pair if i % 2 else pair[::-1]:
            clear()
            t = time.perf_counter()
            jax.block_until_ready(fn(ks[i]))
            ts.append(time.perf_counter() - t)
    out["solve"], out["value_and_grad"] = statistics.median(t_solve), statistics.median(t_grad)
    keep = _static._factors.max_entries
    _static._factors.max_entries = 0
    try:
        out["value_and_grad_no_reuse"] = _median(lambda k: jax.block_until_ready(vg(k)), ks, args.repeats, clear)
    finally:
        _static._factors.max_entries = keep
    # the pieces: the host factorisation and one back-substitution
    st = _static._structure(L, "compressible")
    b = np.ones(st.n_unknowns)
    out["host_factorise"] = _median(lambda k: _static._factors.factor(st, np.asarray(k)), ks, args.repeats, clear)
    lu = _static._factors.factor(st, np.asarray(ks[0]))
    out["host_back_substitution"] = _median(lambda k: lu.solve(b), ks, args.repeats)

    # correctness alongside the timings
    Y, g = vg(ks[0])
    ref = reference_response(L, np.asarray(ks[0]))
    acc = dict(Y_rel_vs_scipy=abs(float(Y) / ref.youngs_modulus - 1),
               euler_k_dot_grad_rel=abs(float(ks[0] @ g) / float(Y) - 1))

    if args.dense:
        import scipy.linalg as sla

        A = st.matrix(np.asarray(ks[0])).toarray()
        t = time.perf_counter()
        sla.cho_solve(sla.cho_factor(A), b)
        out["dense_cholesky"] = time.perf_counter() - t

    if not args.no_cg:
        try:
            import lineax as lx
        except ImportError:
            lx = None
        if lx is not None:
            @jax.jit
            def cg(k):
                b = -_static._GT(st, k * st.s_c)
                op = lx.FunctionLinearOperator(lambda u: _static._GT(st, k * _static._G(st, u)),
                                               jax.ShapeDtypeStruct(b.shape, b.dtype), tags=lx.positive_semidefinite_tag)
                sol = lx.linear_solve(op, b, lx.CG(rtol=1e-12, atol=1e-12, max_steps=100_000), throw=False)
                return sol.value, sol.stats["num_steps"]

            out["cg_solve"] = _median(lambda k: jax.block_until_ready(cg(k)), ks, args.repeats)
            x, steps = cg(ks[0])
            lu_x = _static._host_solve(st, ks[0], -np.asarray(_static._GT(st, ks[0] * st.s_c)))
            acc["cg_steps"] = int(steps)
            acc["cg_rel_error"] = float(np.abs(np.asarray(x) - lu_x).max() / np.abs(lu_x).max())

    ms = lambda t: f"{1e3 * t:.2f}"  # noqa: E731
    names = [("scipy_reference", "SciPy reference (assemble 2N x 2N, spsolve)"),
             ("solve", "jf.static_response, one solve (jit)"),
             ("value_and_grad", f"value_and_grad of Y, all {L.n_springs} springs (jit)"),
             ("value_and_grad_no_reuse", "  the same, adjoint refactorises (no memo)"),
             ("host_factorise", "  SuperLU factorisation alone (host)"),
             ("host_back_substitution", "  one back-substitution alone (host)"),
             ("dense_cholesky", "dense Cholesky (SciPy/LAPACK), one solve, once"),
             ("cg_solve", f"matrix-free CG (lineax), one solve, {acc.get('cg_steps', '?')} steps")]
    for key, label in names:
        if key in out:
            rows.append([label, ms(out[key]), f"{out[key] / out['solve']:.2f}"])
    print(f"{L.cols} x {L.rows} lattice, {L.n_springs} springs, {st.n_unknowns} unknowns; median of {args.repeats}")
    print(table(rows, ["computation", "ms", "vs one solve"]))
    ratio = out["value_and_grad"] / out["solve"]
    print(f"gradient / solve = {ratio:.2f} (target <= 3); "
          f"Y vs SciPy {acc['Y_rel_vs_scipy']:.1e}, k . grad / Y - 1 = {acc['euler_k_dot_grad_rel']:.1e}"
          + (f", CG rel. error {acc['cg_rel_error']:.1e}" if "cg_rel_error" in acc else ""))
    path = write_json("bench_static", dict(machine=machine(), lattice=[L.cols, L.rows], n_springs=L.n_springs,
                                           n_unknowns=st.n_unknowns, repeats=args.repeats, seconds=out,
                                           grad_over_solve=ratio, accuracy=acc))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
