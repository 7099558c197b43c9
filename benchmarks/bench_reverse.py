"""Reverse mode through a run: the cost of one block of K steps, primal against reverse.

    python benchmarks/bench_reverse.py [--cols 51 --rows 50 --block 200 --repeats 3] [--solver rk4|rkc]

One sample (r = 0.1, k = 10, v_s = 1e-3), advanced into its run, then alternately: K steps of
the pure-JAX loop (``run_lanes``, the primal of ``jf.sensitivity_map``), and one block of its
reverse pass (the K steps recomputed as a ``lax.scan`` under ``jax.vjp``) with each of the two
rematerialisation choices ("step": every step recomputed again in the block's backward pass;
"block": the block keeps its steps' residuals). Reports the medians per step, the ratio to the
primal, and XLA's temporary memory of the block's program (its compiled memory analysis).
Writes benchmarks/results/bench_reverse.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxfrac as jf  # noqa: E402
from common import machine, write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--block", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solver", choices=["rk4", "rkc"], default="rk4")
    ap.add_argument("--into", type=int, default=2000, help="steps into the run before timing")
    a = ap.parse_args(argv)
    jf.enable_x64()
    from jaxfrac.run import options as _options
    from jaxfrac.run.reverse import _block_vjp, _init, _primal_block, _reversible, _small_buffers, _split
    from jaxfrac.run.prepare import prepare as _prepare

    L = jf.Lattice(a.cols, a.rows)
    k = jnp.asarray(jf.ensemble_spring_constants(0, L, 0.1, 10.0, 1)[0])
    opts = dict(backend="xla", **({"solver": jf.RKC(rtol=1e-9), "crossing": "located"} if a.solver == "rkc" else {}))
    _, o, _, _, dtype, _, spec, rec = _prepare(k[None], L, True, opts)
    spec = _reversible(spec)
    par = _options.lane_params(o, 1, dtype)
    st = _init(_small_buffers(spec), rec, par, k, np.ones(1, bool), L)
    st, _ = _primal_block(spec, rec, par, st, a.into)
    K = a.block
    ct = jax.tree.map(lambda x: jnp.zeros((1,) + x.shape, x.dtype), _split(st)[0])
    ct = eqx.tree_at(lambda t: t.sigma_max, ct, ct.sigma_max.at[0, 0].set(1.0))
    progs = {}
    for remat in ("step", "block"):
        c = _block_vjp.lower(spec, rec, par, st, K, remat, ct).compile()
        progs[remat] = (c, int(c.memory_analysis().temp_size_in_bytes))
    jax.block_until_ready(_primal_block(spec, rec, par, st, K))
    times = {"primal": [], "step": [], "block": []}
    for _ in range(a.repeats):  # alternating, so that the ratios see the same load
        t = time.perf_counter()
        jax.block_until_ready(_primal_block(spec, rec, par, st, K))
        times["primal"].append(time.perf_counter() - t)
        for remat, (c, _) in progs.items():
            jax.block_until_ready(c(rec, par, st, ct))  # warm
            t = time.perf_counter()
            jax.block_until_ready(c(rec, par, st, ct))
            times[remat].append(time.perf_counter() - t)
    med = {n: statistics.median(v) / K for n, v in times.items()}
    out = dict(machine=machine(), lattice=[a.cols, a.rows], solver=a.solver, block=K,
               us_per_step={n: v * 1e6 for n, v in med.items()},
               ratio={n: med[n] / med["primal"] for n in ("step", "block")},
               temp_bytes={n: p[1] for n, p in progs.items()},
               checkpoint_bytes=int(sum(np.asarray(x).nbytes for x in jax.tree.leaves(st))))
    for n in ("primal", "step", "block"):
        extra = "" if n == "primal" else (f"  {out['ratio'][n]:5.1f}x the primal, temp "
                                          f"{out['temp_bytes'][n] / 2**20:.0f} MiB")
        print(f"{n:>7}: {out['us_per_step'][n]:8.0f} us/step{extra}")
    print(f"one state: {out['checkpoint_bytes'] / 1e3:.0f} kB")
    write_json("bench_reverse", out)


if __name__ == "__main__":
    main()
