"""The results file's filters: size, write and read time of deflate (gzip) and LZF, with and
without the byte shuffle, on results of large lattices (issue 25 item 4).

    python benchmarks/bench_files.py [--sizes 101,201] [--samples 4] [--snapshots 4] [--repeats 3]

Takes the first sample's Result that ``bench_size.py --keep-result`` pickled
(results/bench_size/result_recommended_<C>.pkl; run that first), repeated ``--samples`` times
(an ensemble's file: each sample's rows are compressed in chunks of their own, so the copies
cost what distinct samples would, to within their entropy), with ``--snapshots`` snapshots that
are the sample's final state (positions, alive springs, tensions k (|d| - 1) from them; a
snapshot at a strain has the same kind of content). Every variant writes through
``jaxfrac.io.write_results`` with its ``COMPRESSION`` replaced (the chunking of
``io.chunk_shape`` in all of them), and is read back with ``io.read_results`` and compared bit
for bit. Writes benchmarks/results/bench_files.json.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, table, write_json  # noqa: E402

VARIANTS = {
    "none (contiguous)": None,
    "gzip 1 + shuffle": dict(compression="gzip", compression_opts=1, shuffle=True),
    "gzip 4 + shuffle": dict(compression="gzip", compression_opts=4, shuffle=True),
    "gzip 4": dict(compression="gzip", compression_opts=4, shuffle=False),
    "gzip 6 + shuffle": dict(compression="gzip", compression_opts=6, shuffle=True),
    "lzf + shuffle": dict(compression="lzf", shuffle=True),
    "lzf": dict(compression="lzf", shuffle=False),
}


def with_snapshots(res, L, S: int, n_snap: int):
    import jax

    one = res.sample(0)
    xy = np.asarray(one.xy_end)
    alive = np.asarray(one.alive)
    k = np.asarray(one.k_springs) * alive
    ij = L.spring_ij
    tension = np.where(alive, k * (np.linalg.norm(xy[ij[:, 1]] - xy[ij[:, 0]], axis=-1) - 1.0), 0.0)
    one = one.__class__(**{**{f: getattr(one, f) for f in one.__dataclass_fields__},
                           "snap_eps": np.full(n_snap, float(one.eps_end)),
                           "snap_sigma": np.zeros(n_snap), "snap_taken": np.ones(n_snap, bool),
                           "snap_xy": np.broadcast_to(xy, (n_snap, *xy.shape)).copy(),
                           "snap_alive": np.broadcast_to(alive, (n_snap, *alive.shape)).copy(),
                           "snap_tension": np.broadcast_to(tension, (n_snap, *tension.shape)).copy()})
    return jax.tree.map(lambda x: np.stack([np.asarray(x)] * S), one)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="101,201")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--snapshots", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    import h5py

    import jaxfrac as jf
    from jaxfrac import io

    tmp = Path(tempfile.mkdtemp(prefix="bench-files-"))
    out = dict(machine=machine(), samples=args.samples, snapshots=args.snapshots, runs=[])
    rows = []
    for C in [int(c) for c in args.sizes.split(",")]:
        L = jf.Lattice(C, C - 1)
        with open(RESULTS / "bench_size" / f"result_recommended_{C}.pkl", "rb") as fh:
            res = with_snapshots(pickle.load(fh), L, args.samples, args.snapshots)
        targets = [float(res.eps_end[0])] * args.snapshots
        ref = None
        for name, comp in VARIANTS.items():
            io.COMPRESSION = comp
            path = tmp / f"{C}.h5"
            tw, tr, cw = [], [], []
            for _ in range(args.repeats):
                t, c = time.perf_counter(), time.process_time()
                io.write_results(path, res, L, snap_target=targets, snap_kind=["strain"] * args.snapshots)
                tw.append(time.perf_counter() - t)
                cw.append(time.process_time() - c)
                t = time.perf_counter()
                rf = io.read_results(path)
                tr.append(time.perf_counter() - t)
            if ref is None:
                ref = rf.data
            same = all(np.array_equal(np.ascontiguousarray(rf.data[k]).view(np.uint8),
                                      np.ascontiguousarray(ref[k]).view(np.uint8)) for k in ref)
            with h5py.File(path, "r") as f:
                parts = {}
                f.visititems(lambda k, d: parts.__setitem__(k, d.id.get_storage_size())
                             if isinstance(d, h5py.Dataset) else None)
            size = path.stat().st_size
            big = sorted(parts.items(), key=lambda kv: -kv[1])[:6]
            r = dict(cols=C, variant=name, bytes=size, write_s=statistics.median(tw),
                     write_cpu_s=statistics.median(cw), read_s=statistics.median(tr),
                     bit_identical=same, largest=big)
            out["runs"].append(r)
            rows.append([f"{C}x{C - 1}", name, f"{size / 2**20:.2f}", f"{r['write_s']:.3f}", f"{r['write_cpu_s']:.3f}",
                         f"{r['read_s']:.3f}", same])
            print(table(rows[-1:], ["size", "filter", "MiB", "write s", "write cpu s", "read s", "bit-identical"]), flush=True)
    io.COMPRESSION = VARIANTS["gzip 4 + shuffle"]
    print(table(rows, ["size", "filter", "MiB", "write s", "write cpu s", "read s", "bit-identical"]))
    write_json("bench_files", out)


if __name__ == "__main__":
    main()
