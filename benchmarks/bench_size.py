"""How the cost, memory and files of a sample grow with the lattice size (issue 25 items 1 and 4).

    python benchmarks/bench_size.py [--sizes 51,101,201,401] [--samples 2] [--methods recommended,paper]
                                    [--paper-full-max 101] [--paper-fraction 0.1] [--rec-max-strain S]
    python benchmarks/bench_size.py --report      # only collect what is in results/bench_size/

Sizes C x (C - 1), r = 0.1, k = 10, v_s = 1e-3 (seed 0). Methods: ``recommended``
(``jaxfrac.RECOMMENDED``, as ``jaxfrac run`` uses it) and ``paper`` (the Python API's defaults:
RK4, dt = 0.01, linear crossings). Every (size, method) runs in a child process of its own (so
that its peak memory is its own), one sample at a time through ``run_ensemble`` (one sample: one
group of the C engine, one core), after a warm-up run to a tiny strain (compilation not timed).

Per sample: wall and process CPU time, force evaluations, steps (accepted, rejected, refined),
cuts, t_end and eps_end, time per spring evaluation (wall or CPU time / (evaluations x
springs)), the results file's size and write time (``jaxfrac.io.write_results``), and the
checkpoint's size and write time (``run_ensemble(checkpoint=...)``, its writes timed by wrapping
``jaxfrac.run.checkpoint.save``; checkpoint time is taken out of the run's times). Peak memory:
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of the child (the whole process: Python, JAX and
the run), after the warm-up and at the end.

Affordable at large sizes: the paper's method above ``--paper-full-max`` runs to a fixed strain
(time ``--paper-time``, 100 eta / k2 by default, before any cut), and its evaluations and times
are extrapolated linearly, when the table is collected, to the recommended method's t_end of the
same sample (its step is fixed, so its cost per unit time is constant but for the one redo step
per cut); such rows are marked "*". ``--rec-max-strain`` stops the
recommended method at a strain likewise (not extrapolated: its cost per unit time is not
constant). ``--split`` also runs the recommended method to just before its first cut, to split
its evaluations into the loading before the first cut (per unit time) and the rest (per cut).

The results file's size in the table is that of the first sample's Result (pickled with
``--keep-result``) written by the current ``jaxfrac.io`` when the table is collected, else the
one measured in the run. ``--checkpoint-only`` times the checkpoint of a full batch instead
(``--samples`` lanes, e.g. 32, run to ``--ckpt-strain`` with a checkpoint after every chunk).

Each child writes ``results/bench_size/<method>_<C>.json``; the parent then collects every such
file into the table, ``results/bench_size.json`` and ``results/bench_size.png`` (log-log against
the number of springs, with fitted slopes), so long runs can go in the background and be merged.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS, machine, table, write_json  # noqa: E402

PARTS = RESULTS / "bench_size"


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def child(args) -> dict:
    """One (size, method): the samples one at a time; returns the record (also written)."""
    import jaxfrac as jf
    from jaxfrac.io import write_results
    from jaxfrac.run import checkpoint as _checkpoint

    jf.enable_x64()
    C = args.child_size
    method = args.child_method
    L = jf.Lattice(C, C - 1)
    k_all = jf.ensemble_spring_constants(args.seed, L, args.r, args.k, args.samples)
    opts = dict(jf.RECOMMENDED) if method == "recommended" else {}
    opts.update(vs=args.vs, max_breaks=args.max_breaks)

    writes = []
    real_save = _checkpoint.save

    def timed_save(*a, **kw):
        t = time.perf_counter()
        real_save(*a, **kw)
        writes.append(time.perf_counter() - t)

    _checkpoint.save = timed_save

    t = time.perf_counter()
    jf.run_ensemble(k_all[:1], L, max_strain=1e-5, check=False, **opts)  # compile and warm up
    warm = time.perf_counter() - t
    rss_warm = _maxrss_mb()
    tmp = Path(tempfile.mkdtemp(prefix="bench-size-"))
    out = dict(size=[C, C - 1], n_springs=L.n_springs, n_particles=L.n_particles, W0=L.W0, method=method,
               r=args.r, k=args.k, vs=args.vs, seed=args.seed, max_breaks=args.max_breaks, warmup_seconds=warm,
               maxrss_after_warmup_mb=rss_warm, samples=[])
    for i in range(args.samples):
        max_strain, mode = 2.0, "to fracture"
        if method == "paper" and C > args.paper_full_max:  # to time paper_time: eps = 2 v_s t / W0
            max_strain = 2 * args.vs * args.paper_time / L.W0
            mode = f"to t = {args.paper_time:g} (strain {max_strain:.3g}), extrapolated"
        if method == "recommended" and args.rec_max_strain:
            max_strain, mode = args.rec_max_strain, f"to strain {args.rec_max_strain:g}"
        trace = []

        def progress(info, t0=time.perf_counter(), c0=time.process_time(), last=[0.0]):
            el = time.perf_counter() - t0
            trace.append((el, info.get("fraction"), bool(info.get("bound")), info["done"], info["eps_max"],
                          info["n_cut"], time.process_time() - c0))
            if el - last[0] > 60:  # a long run leaves its partial state behind (an interrupted run too)
                last[0] = el
                PARTS.mkdir(parents=True, exist_ok=True)
                (PARTS / f"{method}_{C}.partial.json").write_text(json.dumps(dict(sample=i, trace=trace)))

        ck = tmp / f"run{i}.ckpt"
        writes.clear()
        c0, w0 = time.process_time(), time.perf_counter()
        res = jf.run_ensemble(k_all[i:i + 1], L, max_strain=max_strain, progress=progress, checkpoint=ck,
                              checkpoint_every=args.checkpoint_every, keep_checkpoint=True, **opts)
        wall_all, cpu_all = time.perf_counter() - w0, time.process_time() - c0
        ck_time = float(sum(writes))
        wall, cpu = wall_all - ck_time, cpu_all - ck_time  # the run without its checkpoint writes
        r = res.sample(0)
        ev, ns = int(r.n_evals), L.n_springs
        s = dict(sample=i, mode=mode, max_strain=max_strain, status=r.status_names()[0],
                 complete=r.status_names()[0] == "disconnected", wall_s=wall, cpu_s=cpu, evals=ev,
                 steps=int(r.n_steps), rejected=int(r.n_reject), refined=int(r.n_redo), n_cut=int(r.n_cut),
                 t_end=float(r.t_end), eps_end=float(r.eps_end), eps_max=float(r.eps_max),
                 sigma_max=float(r.sigma_max), E_s=float(r.E_s),
                 ns_per_spring_eval_wall=wall / (ev * ns) * 1e9, ns_per_spring_eval_cpu=cpu / (ev * ns) * 1e9,
                 checkpoint_writes=len(writes), checkpoint_write_s=(ck_time / len(writes)) if writes else None,
                 checkpoint_bytes=ck.stat().st_size if ck.exists() else None,
                 checkpoint_share=ck_time / wall_all if writes else None,
                 progress=trace)
        # the results file of this one sample
        path = tmp / f"res{i}.h5"
        t = time.perf_counter()
        write_results(path, res, L)
        s.update(results_write_s=time.perf_counter() - t, results_bytes=path.stat().st_size)
        if args.keep_result and i == 0:
            import pickle

            PARTS.mkdir(parents=True, exist_ok=True)
            with open(PARTS / f"result_{method}_{C}.pkl", "wb") as fh:
                pickle.dump(res, fh)
        if method == "recommended" and args.split and r.n_cut > 0:
            eps1 = float(r.break_eps[0])
            r1 = jf.run_ensemble(k_all[i:i + 1], L, max_strain=eps1 * (1 - 1e-4), check=False, **opts).sample(0)
            t1 = float(r1.t_end)
            rate = int(r1.n_evals) / t1
            s.update(split=dict(t_first_cut=t1, evals_before_first_cut=int(r1.n_evals),
                                steps_before_first_cut=int(r1.n_steps), evals_per_time_loading=rate,
                                evals_after_first_cut=ev - int(r1.n_evals),
                                evals_per_time_after_first_cut=(ev - int(r1.n_evals)) / (s["t_end"] - t1),
                                evals_per_cut_beyond_loading=(ev - rate * s["t_end"]) / max(s["n_cut"], 1)))
        for p in tmp.glob("*"):
            p.unlink()
        out["samples"].append(s)
        print(f"  {method} {C}: sample {i}: {s['status']} {mode}, {wall:.1f} s wall, {cpu:.1f} s cpu, "
              f"{ev} evals, {s['n_cut']} cuts, t_end {s['t_end']:.1f}", file=sys.stderr, flush=True)
        out["maxrss_mb"] = _maxrss_mb()
        PARTS.mkdir(parents=True, exist_ok=True)
        (PARTS / f"{method}_{C}.json").write_text(json.dumps(out, indent=1, default=float))
    return out


def checkpoint_cost(args) -> None:
    """The checkpoint of a full batch: ``--samples`` samples in as many lanes (32: a 30-sample
    ensemble's batch), run to a small strain with a checkpoint after every chunk
    (checkpoint_every = 0); each write timed (wall and CPU). Writes results/bench_size/ckpt_<C>.json."""
    import jaxfrac as jf
    from jaxfrac.run import checkpoint as _checkpoint

    jf.enable_x64()
    real_save, writes = _checkpoint.save, []

    def timed_save(*a, **kw):
        t, c = time.perf_counter(), time.process_time()
        real_save(*a, **kw)
        writes.append((time.perf_counter() - t, time.process_time() - c))

    _checkpoint.save = timed_save
    for C in [int(c) for c in args.sizes.split(",")]:
        L = jf.Lattice(C, C - 1)
        k_all = jf.ensemble_spring_constants(args.seed, L, args.r, args.k, args.samples)
        tmp = Path(tempfile.mkdtemp(prefix="bench-ckpt-"))
        writes.clear()
        t = time.perf_counter()
        jf.run_ensemble(k_all, L, lanes=args.samples, vs=args.vs, max_strain=args.ckpt_strain, checkpoint=tmp / "c.ckpt",
                        checkpoint_every=0.0, keep_checkpoint=True, check=False, max_breaks=args.max_breaks,
                        **jf.RECOMMENDED)
        wall = time.perf_counter() - t
        size = (tmp / "c.ckpt").stat().st_size
        (tmp / "c.ckpt").unlink()
        d = dict(cols=C, lanes=args.samples, bytes=size, writes=len(writes), wall_s=wall,
                 write_wall_s=_med([w for w, _ in writes]), write_cpu_s=_med([c for _, c in writes]),
                 share_at_60s=_med([w for w, _ in writes]) / 60.0)
        print(f"checkpoint {C}x{C - 1}, {args.samples} lanes: {size / 2**20:.1f} MiB, {len(writes)} writes, "
              f"median {d['write_wall_s']:.2f} s wall, {d['write_cpu_s']:.2f} s cpu: {100 * d['share_at_60s']:.2f}% "
              f"of the default 60 s interval", flush=True)
        PARTS.mkdir(parents=True, exist_ok=True)
        (PARTS / f"ckpt_{C}.json").write_text(json.dumps(d, indent=1))


def _file_now(pkl, C) -> dict:
    import pickle

    import jaxfrac as jf
    from jaxfrac.io import write_results

    with open(pkl, "rb") as fh:
        res = pickle.load(fh)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.h5"
        t, c = time.perf_counter(), time.process_time()
        write_results(path, res, jf.Lattice(C, C - 1))
        return dict(results_now_bytes=path.stat().st_size, results_now_write_s=time.perf_counter() - t,
                    results_now_write_cpu_s=time.process_time() - c)


def _med(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else float("nan")


def collect(args) -> dict:
    parts = [json.loads(p.read_text()) for p in sorted(PARTS.glob("*.json"))
             if not p.name.endswith(".partial.json") and not p.name.startswith("ckpt_")]
    rows, summary = [], []
    rec = {d["size"][0]: {s["sample"]: s for s in d["samples"] if s["complete"]}
           for d in parts if d["method"] == "recommended"}
    for d in parts:  # the paper's method to a fixed time: scaled to the recommended method's t_end
        for s in d["samples"]:
            ref = rec.get(d["size"][0], {}).get(s["sample"])
            if d["method"] == "paper" and "extrapolated" in s["mode"] and ref:
                f = ref["t_end"] / s["t_end"]
                s.update(extrapolation_factor=f, **{f"{q}_extrapolated": s[q] * f
                                                    for q in ("evals", "wall_s", "cpu_s", "steps")})
    for d in sorted(parts, key=lambda d: (d["method"], d["size"][0])):
        S = [s for s in d["samples"] if "extrapolated" not in s["mode"] or "evals_extrapolated" in s]
        if not S:
            continue
        ext = any("evals_extrapolated" in s for s in S)
        g = (lambda k: _med([s.get(f"{k}_extrapolated", s[k]) for s in S])) if ext else (lambda k: _med([s[k] for s in S]))
        m = dict(method=d["method"], cols=d["size"][0], rows=d["size"][1], n_springs=d["n_springs"],
                 samples=len(S), complete=sum(s["complete"] for s in S), extrapolated=ext,
                 mode=S[0]["mode"], wall_s=g("wall_s"), cpu_s=g("cpu_s"), evals=g("evals"), steps=g("steps"),
                 rejected=_med([s["rejected"] for s in S]), n_cut=_med([s["n_cut"] for s in S]),
                 t_end=_med([s["t_end"] for s in S]), eps_end=_med([s["eps_end"] for s in S]),
                 ns_wall=_med([s["ns_per_spring_eval_wall"] for s in S]),
                 ns_cpu=_med([s["ns_per_spring_eval_cpu"] for s in S]),
                 maxrss_mb=d.get("maxrss_mb"), maxrss_warm_mb=d["maxrss_after_warmup_mb"],
                 results_kb=_med([s["results_bytes"] for s in S]) / 1024,
                 results_write_s=_med([s["results_write_s"] for s in S]),
                 checkpoint_kb=_med([s["checkpoint_bytes"] for s in S]) / 1024
                 if any(s["checkpoint_bytes"] for s in S) else None,
                 checkpoint_write_s=_med([s["checkpoint_write_s"] for s in S]))
        pkl = PARTS / f"result_{d['method']}_{d['size'][0]}.pkl"
        if pkl.exists():  # the first sample's file as the current jaxfrac.io writes it
            m.update(_file_now(pkl, d["size"][0]))
            m["results_kb"] = m["results_now_bytes"] / 1024
        summary.append(m)
        f = lambda x, p=3: "-" if x is None or x != x else f"{x:.{p}g}"  # noqa: E731
        rows.append([m["method"], f"{m['cols']}x{m['rows']}", f"{m['complete']}/{m['samples']}" + ("*" if ext else ""),
                     f(m["wall_s"]), f(m["cpu_s"]), f(m["evals"]), f(m["steps"]), f(m["rejected"]), f(m["n_cut"]),
                     f(m["t_end"], 4), f(m["ns_wall"]), f(m["ns_cpu"]), f(m["maxrss_mb"], 4),
                     f(m["results_kb"]), f(m["checkpoint_kb"]), f(m["checkpoint_write_s"], 2)])
    print(table(rows, ["method", "size", "done", "wall s", "cpu s", "evals", "steps", "rej", "cuts", "t_end",
                       "ns/spr wall", "ns/spr cpu", "maxrss MB", "results KB", "ckpt KB", "ckpt write s"]))
    print("(medians over samples; * : to a fixed strain, extrapolated to the recommended method's t_end)")
    slopes = {}
    for meth in sorted({m["method"] for m in summary}):
        ms = [m for m in summary if m["method"] == meth and (m["complete"] == m["samples"] or m["extrapolated"])]
        if len(ms) < 2:
            continue
        x = np.log([m["cols"] for m in ms])
        slopes[meth] = {q: float(np.polyfit(x, np.log([m[q] for m in ms]), 1)[0])
                        for q in ("evals", "steps", "n_cut", "t_end", "wall_s", "cpu_s", "ns_cpu")}
        print(f"slopes against log C, {meth} ({len(ms)} sizes): "
              + ", ".join(f"{q} {v:.2f}" for q, v in slopes[meth].items()))
    eta = time_left(parts)
    data = dict(machine=machine(), load=os.getloadavg(), summary=summary, slopes_vs_cols=slopes, time_left=eta,
                parts={f"{d['method']}_{d['size'][0]}": d for d in parts})
    write_json("bench_size", data)
    _figure(summary, slopes)
    return data


def time_left(parts, at=(0.1, 0.25, 0.5, 0.75, 0.9)) -> list:
    """How good the progress line's time left is: at the trace point where a share ``at`` of the
    run's (wall, CPU) time had passed, the time left the display would show, elapsed (1 - f) / f
    with f = jaxfrac.run.ensemble.work_fraction (a one-sample run: the running sample's strain
    over END_OVER_PEAK x its peak strain once past the peak, over max_strain before, an upper
    bound, "<"), over the time that was actually left. The same estimate a 30-sample ensemble
    in 32 lanes shows until its first sample finishes (the mean over the running samples)."""
    rows, out = [], []
    for d in parts:
        for s in d["samples"]:
            tr = [t for t in s.get("progress", []) if len(t) >= 7 and t[1] is not None]
            if not s["complete"] or len(tr) < 5:
                continue
            T, Tc = s["wall_s"] + (s["checkpoint_write_s"] or 0) * s["checkpoint_writes"], s["cpu_s"]
            for a in at:
                w = min(tr, key=lambda t: abs(t[0] / T - a))
                c = min(tr, key=lambda t: abs(t[6] / Tc - a))
                ratio_w = w[0] * (1 - w[1]) / w[1] / max(T - w[0], 1e-9) if w[1] > 0 else float("nan")
                ratio_c = c[6] * (1 - c[1]) / c[1] / max(Tc - c[6], 1e-9) if c[1] > 0 else float("nan")
                out.append(dict(method=d["method"], cols=d["size"][0], sample=s["sample"], at=a, fraction=c[1],
                                bound=c[2], eps=c[4], ratio_wall=ratio_w, ratio_cpu=ratio_c))
                rows.append([d["method"], f"{d['size'][0]}", s["sample"], a, f"{c[1]:.3f}", "<" if c[2] else "~",
                             f"{ratio_w:.2f}", f"{ratio_c:.2f}"])
    if rows:
        print(table(rows, ["method", "C", "sample", "share of run", "fraction est.", "kind",
                           "shown / true time left (wall)", "(cpu)"]))
    return out


def _figure(summary, slopes):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for meth, mk in (("recommended", "o-"), ("paper", "s--")):
        ms = [m for m in summary if m["method"] == meth]
        if not ms:
            continue
        c = np.array([m["cols"] for m in ms])
        for ax, q, lab in ((axes[0], "cpu_s", "CPU s per sample"), (axes[1], "evals", "force evaluations per sample"),
                           (axes[2], "ns_cpu", "ns CPU per spring evaluation")):
            y = np.array([m[q] for m in ms])
            sl = slopes.get(meth, {}).get(q)
            ax.loglog(c, y, mk, label=f"{meth}" + (f" (slope {sl:.2f})" if sl is not None else ""))
            ax.set_ylabel(lab)
            ax.set_xlabel("columns C (lattice C x (C - 1))")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("r = 0.1, k = 10, v_s = 1e-3, one sample per core (paper's method above 101: extrapolated)", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / "bench_size.png", dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="51,101,201,401")
    ap.add_argument("--methods", default="recommended,paper")
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--r", type=float, default=0.1)
    ap.add_argument("--k", type=float, default=10.0)
    ap.add_argument("--vs", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-breaks", type=int, default=4096)
    ap.add_argument("--paper-full-max", type=int, default=101, help="largest C the paper's method runs to fracture")
    ap.add_argument("--paper-time", type=float, default=100.0,
                    help="above --paper-full-max the paper's method runs to this time (eta / k2) only")
    ap.add_argument("--rec-max-strain", type=float, default=None)
    ap.add_argument("--checkpoint-every", type=float, default=2.0)
    ap.add_argument("--split", action="store_true")
    ap.add_argument("--keep-result", action="store_true", help="pickle the first sample's Result (for the file study)")
    ap.add_argument("--checkpoint-only", action="store_true",
                    help="only time a checkpoint of --samples lanes per size (see checkpoint_cost)")
    ap.add_argument("--ckpt-strain", type=float, default=3e-4)
    ap.add_argument("--report", action="store_true", help="only collect results/bench_size/*.json")
    ap.add_argument("--child-size", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-method", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_size:
        child(args)
        return
    if args.checkpoint_only:
        checkpoint_cost(args)
        return
    if not args.report:
        for C in [int(c) for c in args.sizes.split(",")]:
            for meth in args.methods.split(","):  # recommended first: the paper's fixed strain reads it
                cmd = [sys.executable, __file__, "--child-size", str(C), "--child-method", meth,
                       *[a for a in (argv if argv is not None else sys.argv[1:])]]
                subprocess.run(cmd, check=True)
    collect(args)


if __name__ == "__main__":
    main()
