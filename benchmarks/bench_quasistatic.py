"""The quasi-static model against the dynamic engine as v_s -> 0 (issue 10).

    python benchmarks/bench_quasistatic.py [--cols 51 --rows 50] [--vs 1e-2,3e-3,1e-3]
        [--vs-uniform 1e-2,3e-3,1e-3,3e-4,1e-4] [--samples 3] [--seed 0] [--no-plot]

Scenes (k = 10, free walls, force rule, the default crack; quasi-static cascades by the default
rule, "relax", unless named):

* uniform r = 0 (all springs hard): ``jf.quasistatic`` (all three cascade rules) and ``jf.simulate``
  at every ``--vs-uniform``;
* ``--samples`` samples at r = 0.1 (``ensemble_spring_constants(seed, ...)``, the samples of
  ``jaxfrac run --seed``): ``jf.quasistatic`` each, and the engine on all of them at every
  ``--vs`` (one ``simulate_batch`` per v_s, spread over the cores).

Per row: sigma_max, eps_max, N_cut, E_s, E_r, the first cut spring, how many cuts agree with the
quasi-static ("relax") sequence from the start (common prefix), and the wall time (per sample for the
quasi-static model; per batch for the engine). Writes benchmarks/results/bench_quasistatic.json
and docs/figures/quasistatic_vs_vs.png (sigma_max and E_s against v_s, the quasi-static values as
lines).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # this checkout's jaxfrac
from common import machine, table, write_json  # noqa: E402


def _prefix(a, b) -> int:
    n = min(len(a), len(b))
    diff = np.flatnonzero(np.asarray(a[:n]) != np.asarray(b[:n]))
    return int(diff[0]) if diff.size else n


def _qs_row(name, q, info, cascade="relax"):
    """A table row of jf.quasistatic's (Result, QuasiStaticInfo)."""
    n = int(q.n_cut)
    return dict(scene=name, model=f"quasistatic ({cascade})", vs=0.0, sigma_max=float(q.sigma_max),
                eps_max=float(q.eps_max), n_cut=n, E_s=float(q.E_s), E_r=float(q.E_r),
                first=int(q.break_spring[0]) if n else -1, prefix=n,
                time_s=info.wall_time, n_factor=info.n_factor)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cols", type=int, default=51)
    ap.add_argument("--rows", type=int, default=50)
    ap.add_argument("--vs", default="1e-2,3e-3,1e-3")
    ap.add_argument("--vs-uniform", default="1e-2,3e-3,1e-3,3e-4,1e-4")
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k", type=float, default=10.0)
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "figures" / "quasistatic_vs_vs.png"))
    args = ap.parse_args(argv)

    import jaxfrac as jf

    jf.enable_x64()
    L = jf.Lattice(args.cols, args.rows)
    rows = []
    scenes = {}

    # ---- uniform r = 0
    k0 = np.full(L.n_springs, args.k)
    qs, qs_info = {}, {}
    for c in ("relax", "one", "all"):
        qs[c], qs_info[c] = jf.quasistatic(k0, L, cascade=c, info=True)
        rows.append(_qs_row("r=0", qs[c], qs_info[c], c))
    dyn = []
    for vs in [float(v) for v in args.vs_uniform.split(",") if v]:
        t = time.perf_counter()
        r = jf.simulate(k0, L, vs=vs)
        el = time.perf_counter() - t
        n = int(r.n_cut)
        bs = np.asarray(r.break_spring)[:n]
        dyn.append(dict(scene="r=0", model="engine rk4 dt=0.01", vs=vs, sigma_max=float(r.sigma_max),
                        eps_max=float(r.eps_max), n_cut=n, E_s=float(r.E_s), E_r=float(r.E_r),
                        first=int(bs[0]), prefix=_prefix(bs, qs["relax"].break_spring), time_s=el))
        print(f"  r=0 v_s={vs:g}: {el:.1f} s", flush=True)
    rows += dyn
    scenes["r=0"] = dict(qs=qs["relax"], qs_one=qs["one"], dyn=dyn)

    # ---- r = 0.1 samples
    if args.samples:
        K = jf.ensemble_spring_constants(args.seed, L, 0.1, args.k, args.samples)
        qk, qk_info = zip(*[jf.quasistatic(K[i], L, info=True) for i in range(args.samples)])
        for i, q in enumerate(qk):
            rows.append(_qs_row(f"r=0.1 #{i}", q, qk_info[i]))
        for vs in [float(v) for v in args.vs.split(",") if v]:
            t = time.perf_counter()
            r = jf.simulate_batch(K, L, vs=vs)
            el = time.perf_counter() - t
            print(f"  r=0.1 x{args.samples} v_s={vs:g}: {el:.1f} s", flush=True)
            for i in range(args.samples):
                ri = r.sample(i)
                n = int(ri.n_cut)
                bs = np.asarray(ri.break_spring)[:n]
                rows.append(dict(scene=f"r=0.1 #{i}", model="engine rk4 dt=0.01", vs=vs,
                                 sigma_max=float(ri.sigma_max), eps_max=float(ri.eps_max), n_cut=n,
                                 E_s=float(ri.E_s), E_r=float(ri.E_r), first=int(bs[0]),
                                 prefix=_prefix(bs, qk[i].break_spring), time_s=el / args.samples))
        for i, q in enumerate(qk):
            scenes[f"r=0.1 #{i}"] = dict(qs=q, dyn=[x for x in rows if x["scene"] == f"r=0.1 #{i}"
                                                    and x["vs"] > 0])

    # ---- table, JSON
    ref = {s: d["qs"] for s, d in scenes.items()}
    out = []
    for x in rows:
        q = ref[x["scene"]]
        out.append([x["scene"], x["model"], f"{x['vs']:g}" if x["vs"] else "0", f"{x['sigma_max']:.5f}",
                    f"{x['sigma_max'] / q.sigma_max - 1:+.2e}", f"{x['eps_max']:.5f}", x["n_cut"],
                    f"{x['E_s']:.3f}", f"{x['E_r']:.3f}", x["first"], x["prefix"], f"{x['time_s']:.1f}"])
    print(table(out, ["scene", "model", "v_s", "sigma_max", "vs qs", "eps_max", "N_cut", "E_s", "E_r",
                      "1st cut", "same cuts", "time s"]))
    path = write_json("bench_quasistatic", dict(
        machine=machine(), lattice=[args.cols, args.rows], k=args.k, seed=args.seed,
        note="time_s: per sample (quasistatic: one sample alone; engine r=0.1: batch time / samples, "
             "2 cores); prefix: cuts equal to the quasi-static ('relax') sequence from the start",
        rows=rows))
    print(f"wrote {path}")
    if not args.no_plot:
        _plot(scenes, Path(args.figure))
        print(f"wrote {args.figure}")


def _plot(scenes, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (name, d), col in zip(scenes.items(), colors):
        vs = [x["vs"] for x in d["dyn"]]
        for ax, key in zip(axes, ("sigma_max", "E_s")):
            ax.plot(vs, [x[key] for x in d["dyn"]], "o-", color=col, label=f"{name}: engine")
            ax.axhline(getattr(d["qs"], key), color=col, ls="--", lw=1, label=f"{name}: quasi-static")
            if "qs_one" in d:
                ax.axhline(getattr(d["qs_one"], key), color=col, ls=":", lw=1,
                           label=f"{name}: quasi-static, cascade 'one'")
    for ax, lab in zip(axes, ("sigma_max", "E_s")):
        ax.set_xscale("log")
        ax.set_xlabel("wall speed v_s")
        ax.set_ylabel(lab)
    axes[0].legend(fontsize=7)
    fig.suptitle("dynamic engine (RK4, dt = 0.01) against the quasi-static model, k = 10, 51 x 50")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
