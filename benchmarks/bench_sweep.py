"""jaxfrac sweep on dask.distributed against the same points run locally, and its scaling.

    python benchmarks/bench_sweep.py [--samples 8] [--cols 31] [--rows 30] [--block 4]

Three points (r = 0, 0.1, 0.2; k = 10; v_s = 2e-3), every sample run to complete fracture:

* local: run_ensemble point after point in this process (the C engine on every core), after
  a warm-up that compiles; measured before and after the sweeps, and averaged;
* sweep on an embedded LocalCluster of 2 and of 1 single-threaded worker(s) pinned to a core
  each: from submitting the blocks to the last file written (workers started and warmed up
  beforehand: the steady-state cost), and the cluster's start-up and warm-up separately.

Overhead = sweep(2 workers) / local - 1 on the same cores. Scaling = sweep(1) / sweep(2).
Every point's file is compared with the local run's (to the bit).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, machine  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--cols", type=int, default=31)
    ap.add_argument("--rows", type=int, default=30)
    ap.add_argument("--block", type=int, default=4)
    a = ap.parse_args(argv)

    import h5py

    import jaxfrac as jf
    from jaxfrac import io, sweep

    jf.enable_x64()
    opts = tuple(sorted(dict(vs=2e-3).items()))
    points = [sweep.SweepPoint(r, 10.0, a.samples, seed=1, cols=a.cols, rows=a.rows, options=opts)
              for r in (0.0, 0.1, 0.2)]
    warm = sweep.SweepPoint(0.1, 10.0, 1, seed=99, cols=a.cols, rows=a.rows, options=(("vs", 5e-2),))
    lattice = jf.Lattice(a.cols, a.rows)
    out = {"machine": machine(), "points": [p.tag for p in points], "samples": a.samples,
           "lattice": [a.cols, a.rows], "block": a.block}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        jf.run_ensemble(sweep.spring_constants(warm, 0, 1), lattice, **dict(warm.options))  # compile

        def local(name):
            t = time.perf_counter()
            for p in points:
                res = jf.run_ensemble(sweep.spring_constants(p, 0, p.samples), lattice, **dict(p.options))
                io.write_results(tmp / "local" / p.filename(), res, lattice)
            out[name] = time.perf_counter() - t
            print(f"local (this process, all cores): {out[name]:.1f} s", flush=True)

        local("local_before_s")
        for n in (2, 1):
            t = time.perf_counter()
            client = sweep.local_client(n)
            futs = [client.submit(sweep.run_block, warm, 0, 1, pure=False, workers=[w])
                    for w in client.scheduler_info()["workers"]]
            client.gather(futs)  # every worker imported jaxfrac, loaded the kernel and compiled
            start = time.perf_counter() - t
            t = time.perf_counter()
            sweep.run_sweep(points, tmp / f"sweep{n}", client, block=a.block, progress=False)
            wall = time.perf_counter() - t
            client.close()
            client.cluster.close()
            out[f"sweep{n}_s"], out[f"sweep{n}_startup_s"] = wall, start
            print(f"sweep, {n} worker(s): {wall:.1f} s (+ {start:.1f} s cluster start and warm-up)", flush=True)
            for p in points:
                with h5py.File(tmp / "local" / p.filename()) as f, h5py.File(tmp / f"sweep{n}" / p.filename()) as g:
                    same = all(np.array_equal(f[k][()], g[k][()], equal_nan=f[k].dtype.kind == "f") for k in f)
                assert same, f"{p.tag}: sweep with {n} workers differs from the local run"
        local("local_after_s")  # before and after the sweeps: a drift of the machine's load shows
    out["local_s"] = (out["local_before_s"] + out["local_after_s"]) / 2
    out["overhead"] = out["sweep2_s"] / out["local_s"] - 1
    out["overhead_with_startup"] = (out["sweep2_s"] + out["sweep2_startup_s"]) / out["local_s"] - 1
    out["scaling_2_over_1"] = out["sweep1_s"] / out["sweep2_s"]
    print(f"overhead of the sweep (2 workers) against local: {100 * out['overhead']:+.1f}% "
          f"({100 * out['overhead_with_startup']:+.1f}% with the cluster's start-up); "
          f"2 workers are {out['scaling_2_over_1']:.2f}x faster than 1; files identical to the local run's")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "bench_sweep.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
