"""The pure-JAX engine's batch width on a CPU: one sample at a time against lanes side by side.

    python benchmarks/bench_jax_lanes.py [--samples 4] [--cols 21 --rows 20] [--repeats 2]

The pure-JAX engine (``backend="xla"``: every spring network, and the lattice with
``backend="xla"``) runs a batch of lanes in lock step under ``vmap``. On a CPU this costs about
the lanes' sum (nothing is shared between them) plus the lock step's waste: every lane pays for
each other lane's crossings (the located redo steps run for the whole batch), and with the hybrid
RKC, for each step variant that any lane takes. ``jaxfrac.run.ensemble.default_lanes`` therefore
runs one sample at a time there. This benchmark measures it: ``--samples`` samples of the
paper's lattice as a spring network (r = 0.1, k = 10, v_s = 1e-3, to complete fracture),
``run_ensemble`` with lanes = samples and lanes = 1, alternating ``--repeats`` times after one
compile-only round, for the paper's method (RK4, dt = 0.01, linear crossings) and the
recommended one. The two widths must give the same cuts and sigma_max, E_s within 1e-9 (the
sums' order may differ). Writes benchmarks/results/bench_jax_lanes.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import machine, table, write_json  # noqa: E402

METHODS = {"paper (rk4 dt=0.01, linear)": dict(solver="rk4", dt=1e-2),
           "recommended": None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--cols", type=int, default=21)
    ap.add_argument("--rows", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)

    import jax

    import jaxfrac as jf
    from jaxfrac.physics import network as nw

    jf.enable_x64()
    net = nw.triangular(a.cols, a.rows, angle=0)
    soft = np.stack([np.asarray(jf.draw_soft(jax.random.PRNGKey(i), net, 0.1)) for i in range(a.samples)])
    k = np.asarray(jf.spring_constants(soft, 10.0, 1.0))
    rows, out = [], dict(machine=machine(), samples=a.samples, size=[a.cols, a.rows], methods={})
    for name, opts in METHODS.items():
        opts = dict(jf.RECOMMENDED) if opts is None else opts
        run = lambda lanes: jf.run_ensemble(k, net, lanes=lanes, vs=1e-3, backend="xla", **opts)  # noqa: E731
        results = {lanes: run(lanes) for lanes in (a.samples, 1)}  # compiles
        for f in ("sigma_max", "E_s"):
            np.testing.assert_allclose(getattr(results[1], f), getattr(results[a.samples], f), rtol=1e-9)
        np.testing.assert_array_equal(results[1].break_spring, results[a.samples].break_spring)
        times = {a.samples: [], 1: []}
        for _ in range(a.repeats):
            for lanes in (a.samples, 1):
                t = time.perf_counter()
                jax.block_until_ready(run(lanes).sigma_max)
                times[lanes].append(time.perf_counter() - t)
        ratios = [b / s for b, s in zip(times[a.samples], times[1])]
        med = {lanes: float(np.median(t)) for lanes, t in times.items()}
        out["methods"][name] = dict(seconds={str(n): t for n, t in times.items()}, ratio_median=float(np.median(ratios)),
                                    steps_per_sample=float(np.mean(results[1].n_steps)))
        rows.append([name, f"{med[a.samples]:.1f}", f"{med[1]:.1f}", f"{np.median(ratios):.2f}"])
    print(f"pure-JAX engine, {a.cols} x {a.rows} lattice as a network, {a.samples} samples, r = 0.1, k = 10, "
          f"v_s = 1e-3 ({out['machine']['cpu']}, {out['machine']['simd']})")
    print(table(rows, ["method", f"lanes = {a.samples} (s)", "lanes = 1 (s)", "ratio"]))
    print("wrote", write_json("bench_jax_lanes", out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
