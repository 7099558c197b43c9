"""Cost of one RK4 step of the 51 x 50 lattice per sample, for several implementations, in one
process (ratios are what to compare: the machine is shared and noisy).

    python benchmarks/bench_step.py [--quick]

Implementations:
  numpy        plain NumPy, one sample, spring list (gather, np.bincount scatter)
  numba        one sample, a single-threaded loop over the spring list (if numba is installed)
  jax-naive    JAX, spring list gather + segment_sum scatter, vmapped over 30 samples, jit
  jax-grid     jaxfrac's pure-JAX grid kernel (backend="xla"), 32 samples
  c-kernel     jaxfrac's C kernel trial step, 32 samples (4 groups of 8 lanes, 2 threads)
  c-kernel-1   the same with 8 samples (one group: one core)
  c-engine     the C engine's whole loop (steps + bookkeeping), 32 samples, per sample-step
Writes benchmarks/results/bench_step.json and bench_step.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, median_time, table, write_json  # noqa: E402


def numpy_step(lattice, k, vs, dt):
    i, j = lattice.spring_ij.T
    N = lattice.n_particles
    left, right = lattice.wall == -1, lattice.wall == 1

    def velocity(x):
        d = x[j] - x[i]
        length = np.sqrt((d * d).sum(1))
        f = (k * (1.0 - 1.0 / length))[:, None] * d
        F = np.stack([np.bincount(i, f[:, c], N) - np.bincount(j, f[:, c], N) for c in range(2)], 1)
        F[left, 0], F[right, 0] = -vs, vs
        F[left, 1], F[right, 1] = F[left, 1].mean(), F[right, 1].mean()
        return F

    def step(x):
        k1 = velocity(x)
        k2 = velocity(x + 0.5 * dt * k1)
        k3 = velocity(x + 0.5 * dt * k2)
        k4 = velocity(x + dt * k3)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return step


def numba_step(lattice, k, vs, dt):
    import numba

    ij = lattice.spring_ij.astype(np.int64)
    N = lattice.n_particles
    wall = lattice.wall.astype(np.int64)

    @numba.njit(cache=False, fastmath=False)
    def velocity(x, out):
        out[:] = 0.0
        for e in range(ij.shape[0]):
            a, b = ij[e, 0], ij[e, 1]
            dx, dy = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1]
            g = k[e] * (1.0 - 1.0 / np.sqrt(dx * dx + dy * dy))
            out[a, 0] += g * dx
            out[a, 1] += g * dy
            out[b, 0] -= g * dx
            out[b, 1] -= g * dy
        sl = sr = 0.0
        nl = nr = 0
        for p in range(N):
            if wall[p] == -1:
                sl += out[p, 1]
                nl += 1
            elif wall[p] == 1:
                sr += out[p, 1]
                nr += 1
        for p in range(N):
            if wall[p] == -1:
                out[p, 0], out[p, 1] = -vs, sl / nl
            elif wall[p] == 1:
                out[p, 0], out[p, 1] = vs, sr / nr

    @numba.njit
    def step(x, k1, k2, k3, k4, y):
        velocity(x, k1)
        y[:] = x + 0.5 * dt * k1
        velocity(y, k2)
        y[:] = x + 0.5 * dt * k2
        velocity(y, k3)
        y[:] = x + dt * k3
        velocity(y, k4)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    bufs = [np.zeros((N, 2)) for _ in range(5)]
    return lambda x: step(x, *bufs)


def jax_naive(lattice, k_batch, vs, dt):
    import jax
    import jax.numpy as jnp

    i, j = (jnp.asarray(a) for a in lattice.spring_ij.T)
    N = lattice.n_particles
    left, right = jnp.asarray(lattice.wall == -1), jnp.asarray(lattice.wall == 1)

    def velocity(x, k):
        d = x[j] - x[i]
        length = jnp.sqrt((d * d).sum(1))
        f = (k * (1.0 - 1.0 / length))[:, None] * d
        F = jax.ops.segment_sum(f, i, N) - jax.ops.segment_sum(f, j, N)
        my = lambda m: jnp.sum(F[:, 1] * m) / jnp.sum(m)  # noqa: E731
        Fx = jnp.where(left, -vs, jnp.where(right, vs, F[:, 0]))
        Fy = jnp.where(left, my(left), jnp.where(right, my(right), F[:, 1]))
        return jnp.stack([Fx, Fy], 1)

    def step(x, k):
        k1 = velocity(x, k)
        k2 = velocity(x + 0.5 * dt * k1, k)
        k3 = velocity(x + 0.5 * dt * k2, k)
        k4 = velocity(x + dt * k3, k)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return jax.jit(jax.vmap(step)), jnp.asarray(k_batch)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    import jaxfrac as jf
    from jaxfrac.engine.step import StepSpec, evaluate, trial_step

    jf.enable_x64()
    L = jf.Lattice()
    rng = np.random.default_rng(0)
    vs, dt = 1e-3, 1e-2
    k = np.where(rng.random((32, L.n_springs)) < 0.1, 1.0, 10.0) * L.initial_alive
    x0 = L.xy.copy()
    rep = 3 if args.quick else 7
    rows = {}

    step = numpy_step(L, k[0], vs, dt)
    n = 5 if args.quick else 20
    rows["numpy"] = median_time(lambda: [step(x0) for _ in range(n)], rep) / n

    try:
        st = numba_step(L, k[0], vs, dt)
        st(x0)
        n = 50 if args.quick else 200
        rows["numba"] = median_time(lambda: [st(x0) for _ in range(n)], rep) / n
    except ImportError:
        pass

    f, kb = jax_naive(L, k[:30], vs, dt)
    xb = jnp.broadcast_to(jnp.asarray(x0), (30,) + x0.shape)
    n = 5 if args.quick else 20

    def run_naive():
        y = xb
        for _ in range(n):
            y = f(y, kb)
        jax.block_until_ready(y)

    rows["jax-naive"] = median_time(run_naive, rep) / n / 30

    def lanes_bench(backend, B, n):
        spec = StepSpec(L, jf.RK4(), "free", "force", backend)
        kg = np.moveaxis(np.stack([L.springs_to_grid(k[b % 32]) for b in range(B)]), 0, -1)
        u = jnp.zeros((2,) + L.shape + (B,))
        vsb, thr, h, act = (jnp.full(B, v) for v in (vs, 1.0, dt, 1.0))
        act = act > 0
        v = evaluate(spec, u, kg, vsb, act).v

        @jax.jit
        def run(u, v):
            def body(i, c):
                o = trial_step(spec, c[0], c[1], kg, h, vsb, thr, act)
                return (o.u, o.v)

            return jax.lax.fori_loop(0, n, body, (u, v))

        return median_time(lambda: jax.block_until_ready(run(u, v)), rep) / n / B

    rows["jax-grid"] = lanes_bench("xla", 32, 3 if args.quick else 10)
    if jf.engine.kernel.available():
        rows["c-kernel"] = lanes_bench("ffi", 32, 100 if args.quick else 400)
        rows["c-kernel-1"] = lanes_bench("ffi", 8, 100 if args.quick else 400)
        # the whole loop in C: 32 samples for a fixed number of iterations (no breaks yet)
        from jaxfrac.run import options as _options
        from jaxfrac.run.ensemble import _advance, _init

        opts = _options.make_options(vs=vs, dt=dt)
        solver, backend = _options.validate(opts)
        spec, rec = _options.build(opts, L, solver, "ffi")
        par = _options.lane_params(opts, 32, jnp.float64)
        kg = jnp.asarray(np.moveaxis(np.stack([L.springs_to_grid(k[b]) for b in range(32)]), 0, -1))
        iters = 100 if args.quick else 400

        def run_engine():
            s = _init(spec, rec, par, kg, jnp.ones(32, bool))
            s, it = _advance(spec, rec, par, s, iters, False)
            jax.block_until_ready(s.u)

        t_init = median_time(lambda: jax.block_until_ready(_init(spec, rec, par, kg, jnp.ones(32, bool)).u), rep)
        rows["c-engine"] = (median_time(run_engine, rep) - t_init) / iters / 32

    base = rows["numpy"]
    out = [(name, f"{t * 1e6:.1f}", f"{base / t:.1f}x") for name, t in rows.items()]
    print(f"RK4 step of the 51 x 50 lattice (7374 springs), float64, per sample; machine: {machine()['cpu']}, "
          f"{machine()['cores']} cores")
    print(table(out, ["implementation", "us/sample-step", "speed-up vs numpy"]))
    write_json("bench_step", dict(machine=machine(), us_per_sample_step={k_: v * 1e6 for k_, v in rows.items()},
                                  speedup_vs_numpy={k_: base / v for k_, v in rows.items()}))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.2))
        names = list(rows)
        ax.barh(names, [rows[n_] * 1e6 for n_ in names], color="C0")
        ax.set_xscale("log")
        ax.set_xlabel("microseconds per sample per RK4 step (log)")
        ax.invert_yaxis()
        fig.tight_layout()
        fig.savefig(RESULTS / "bench_step.png", dpi=120)
    except Exception as e:  # plotting is optional
        print("plot skipped:", e)


if __name__ == "__main__":
    main()
