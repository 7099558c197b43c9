"""Markdown tables of the numbers behind the figures, from the summary_*.json files the
scripts write: ``python -m experiments.tables [--data DIR] [--quick]`` prints them (they are
what docs/reproduction.md quotes)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ._common import FULL, QUICK, ROOT, data_dir


def fmt(ms, digits=4):
    m, s = ms
    return f"{m:.{digits}g} ± {s:.2g}" if s else f"{m:.{digits}g}"


def table(rows, cols):
    out = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(f(r) for _, f in cols) + " |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT / "results" / "experiments"))
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    d = data_dir(Path(a.data), QUICK if a.quick else FULL)
    load = lambda name: json.loads((d / f"summary_{name}.json").read_text()) if (d / f"summary_{name}.json").exists() else None  # noqa: E731
    s = load("sigma_r")
    if s:
        print("### k = 10 sweep over r (and uniform lattices)\n")
        print(table(s, [("r", lambda r: f"{r['r']:g}"), ("k", lambda r: f"{r['k']:g}"), ("samples", lambda r: str(r["samples"])),
                        ("<sigma_max>", lambda r: fmt(r["sigma_max"])), ("<eps_max>", lambda r: fmt(r["eps_max"])),
                        ("<N_cut>", lambda r: fmt(r["n_cut"])), ("<E_s>", lambda r: fmt(r["E_s"])),
                        ("<E_r>", lambda r: fmt(r["E_r"])), ("<E_s/E_r>", lambda r: fmt(r["ratio"])),
                        ("above both uniform", lambda r: f"{r['frac_above_uniform']:.0%}"),
                        ("dissipated / E_s", lambda r: fmt(r["dissipated_frac"], 2) if "dissipated_frac" in r else ""),
                        ("drag / E_s", lambda r: fmt(r["drag_frac"], 2) if "drag_frac" in r else ""),
                        ("<steps>", lambda r: f"{r['steps']:.3g}")]))
        print()
    y = load("youngs")
    if y:
        print("### Young's modulus and Poisson ratio (k = 10, uncracked, compressible walls)\n")
        print(table(y, [("r", lambda r: f"{r['r']:g}"), ("Y EMT", lambda r: f"{r['Y_emt']:.4g}"),
                        ("Y slow limit", lambda r: fmt(r["Y_static"])), ("Y dynamics", lambda r: fmt(r["Y_dynamic"])),
                        ("Y transient window", lambda r: fmt(r["Y_early"]) if "Y_early" in r else ""),
                        ("nu slow limit", lambda r: fmt(r["nu_static"], 3)), ("nu dynamics", lambda r: fmt(r["nu_dynamic"], 3))]))
        print()
    f = load("forces")
    if f:
        print("### Forces at sigma = 0.38\n")
        rows = [dict(name=k, **v) for k, v in f.items()]
        print(table(rows, [("lattice", lambda r: r["name"]), ("eps", lambda r: f"{r['eps']:.4f}"),
                           ("sigma", lambda r: f"{r['sigma']:.4f}"), ("springs at d > 10", lambda r: str(r["far_springs"])),
                           ("of which sigma'_x > 0.3", lambda r: f"{r['far_fx_above_0.3']} ({r['far_frac_above_0.3']:.1%})"),
                           ("+-30 deg: mean force", lambda r: f"{r['diag_tension_mean']:.4f}"),
                           ("+-30 deg: force > 0.3", lambda r: f"{r['diag_frac_above_0.3']:.1%}"),
                           ("angle change (deg)", lambda r: f"{r['angle_change_mean']:.2f} ± {r['angle_change_std']:.2f} (sd)")]))
        print()
    k = load("k")
    if k:
        print("### <sigma_max> against k at r = 0.1\n")
        main = [r for r in k if "sigma_max_rel_change_vs_dt" not in r]
        check = [r for r in k if "sigma_max_rel_change_vs_dt" in r]
        print(table(main, [("k", lambda r: f"{r['k']:g}"), ("dt", lambda r: f"{r['dt']:.4g}"), ("samples", lambda r: str(r["samples"])),
                           ("<sigma_max>", lambda r: fmt(r["sigma_max"])), ("<E_s>", lambda r: fmt(r["E_s"])),
                           ("<N_cut>", lambda r: fmt(r["n_cut"]))]))
        print()
        if check:
            print("The dt check: the first samples of a point rerun at dt(k) / 2 (per-sample relative changes)\n")
            ch = lambda r, q: "{mean:+.1e} / {max_abs:.1e}".format(**r[f"{q}_rel_change_vs_dt"])  # noqa: E731
            print(table(check, [("k", lambda r: f"{r['k']:g}"), ("dt / 2", lambda r: f"{r['dt']:.4g}"),
                                ("samples", lambda r: str(r["samples"])),
                                ("<sigma_max> at dt", lambda r: fmt(r["sigma_max_coarse"])),
                                ("<sigma_max> at dt / 2", lambda r: fmt(r["sigma_max"])),
                                ("sigma_max change (mean / max abs)", lambda r: ch(r, "sigma_max")),
                                ("E_s change (mean / max abs)", lambda r: ch(r, "E_s")),
                                ("same springs cut in the same order", lambda r: f"{r['same_break_order']} of {r['samples']}")]))
            print()
    e = load("energy")
    if e:
        print("### Energy criterion e* = 5, k = 10, both readings\n")
        print('"half" (MODEL.md): a spring breaks when k (l - l0)^2 / 2 > e*, E_r sums k (l - l0)^2 / 2; '
              '"full": k (l - l0)^2 > e*, E_r sums k (l - l0)^2 (the criterion\'s units, as the paper\'s E_r = N_cut e*)\n')
        print(table(e, [("reading", lambda r: r.get("reading", "half")), ("r", lambda r: f"{r['r']:g}"),
                        ("samples", lambda r: str(r["samples"])),
                        ("<sigma_max>", lambda r: fmt(r["sigma_max"])), ("<E_s>", lambda r: fmt(r["E_s"])),
                        ("paper E_s", lambda r: str(r["paper"]["E_s"])),
                        ("<E_s> / paper", lambda r: f"{r['E_s'][0] / r['paper']['E_s']:.3f}"),
                        ("<E_r>", lambda r: fmt(r["E_r"])), ("paper E_r", lambda r: str(r["paper"]["E_r"])),
                        ("<N_cut>", lambda r: fmt(r["n_cut"])),
                        ("sigma_max above r = 0", lambda r: f"{r['frac_sigma_max_above_uniform']:.0%}" if r["r"] else "-")]))
        print()
        print("Where E_s goes (means; E_s from the curve: H0 W0 times the trapezoid integral of the recorded S-S curve; "
              "E_r here in elastic energy, k (l - l0)^2 / 2, for both readings)\n")
        print(table(e, [("reading", lambda r: r.get("reading", "half")), ("r", lambda r: f"{r['r']:g}"),
                        ("<E_s>", lambda r: f"{r['E_s'][0]:.1f}"),
                        ("E_s from curve (max rel. diff.)", lambda r: f"{r['E_s_from_curve'][0]:.1f} ({r['E_s_curve_rel_diff_max']:.1e})"),
                        ("E_s to the last cut", lambda r: f"{r['E_s_to_last_cut'][0]:.1f}"),
                        ("work before sigma_max", lambda r: f"{r['work_before_peak'][0]:.1f}"),
                        ("work after the first cut", lambda r: f"{r['work_after_first_cut'][0]:.1f}"),
                        ("E_r (elastic)", lambda r: f"{r['E_r_elastic'][0]:.1f}"), ("elastic energy left", lambda r: f"{r['U_end'][0]:.1f}"),
                        ("viscous dissipation", lambda r: f"{r['dissipated'][0]:.1f}"), ("of which drag", lambda r: f"{r['drag'][0]:.1f}"),
                        ("drag stress", lambda r: f"{r['drag_stress'][0]:.4f}"),
                        ("drag strain to the paper's E_s", lambda r: f"{r['drag_strain_to_paper'][0]:.2f}")]))
        print()
    c = load("energy_checks")
    if c:
        print('### Energy criterion, "full" reading: what moves E_s (r = 0 unless marked; changes against the '
              'same samples of the main runs)\n')
        print(table(c, [("check", lambda r: r["check"]), ("samples", lambda r: str(r["samples"])),
                        ("dt", lambda r: f"{r['dt']:g}"), ("v_s", lambda r: f"{r['vs']:g}"), ("walls", lambda r: r["walls"]),
                        ("<E_s>", lambda r: fmt(r["E_s"], 5)),
                        ("<E_s> of the main run", lambda r: fmt(r["E_s_base"], 5) if "E_s_base" in r else ""),
                        ("E_s change", lambda r: f"{r['E_s_change']:+.2e}"),
                        ("<E_r>", lambda r: fmt(r["E_r"], 5)), ("<N_cut>", lambda r: fmt(r["n_cut"])),
                        ("<sigma_max>", lambda r: fmt(r["sigma_max"], 5)),
                        ("same cuts in the same order", lambda r: f"{r['same_break_order']} of {r['samples']}")]))
        print()
    z = load("size")
    if z:
        print("### Size check\n")
        print(table(z, [("r", lambda r: f"{r['r']:g}"),
                        ("<sigma_max> small", lambda r: fmt(r["sigma_max_small"])), ("<sigma_max> big", lambda r: fmt(r["sigma_max_big"])),
                        ("N_cut/n small", lambda r: fmt(r["n_cut_per_row_small"], 3)), ("N_cut/n big", lambda r: fmt(r["n_cut_per_row_big"], 3)),
                        ("E_s/n small", lambda r: fmt(r["E_s_per_row_small"], 3)), ("E_s/n big", lambda r: fmt(r["E_s_per_row_big"], 3))]))
        print()
    fss = load("size_study")
    if fss:  # the finite-size study: its report section, every verdict computed from the summary
        from .size_study import report

        print(report(fss))
    w = wall_times(d)
    if w:
        print("### Wall time of the runs (from the files' wall_seconds)\n")
        w.append(dict(sweep="total", points=sum(x["points"] for x in w), samples=sum(x["samples"] for x in w),
                      sample_steps=sum(x["sample_steps"] for x in w), seconds=sum(x["seconds"] for x in w)))
        print(table(w, [("sweep", lambda r: r["sweep"]), ("points", lambda r: str(r["points"])),
                        ("samples", lambda r: str(r["samples"])), ("sample-steps", lambda r: f"{r['sample_steps']:.3g}"),
                        ("wall (min)", lambda r: f"{r['seconds'] / 60:.1f}")]))


def wall_times(d: Path):
    """Per sweep directory: points, samples, sample-steps and the summed wall time of the runs
    (results files of runs only: the static solves of emt_fit have no steps)."""
    import h5py

    from jaxfrac.io import FORMAT

    rows = []
    for sweep in sorted(p for p in d.iterdir() if p.is_dir()) if d.exists() else []:
        row = dict(sweep=sweep.name, points=0, samples=0, sample_steps=0.0, seconds=0.0)
        for f in sorted(sweep.glob("*.h5")):
            with h5py.File(f, "r") as h:
                if h.attrs.get("format") != FORMAT:
                    continue
                row["points"] += 1
                row["samples"] += int(h["n_steps"].shape[0])
                row["sample_steps"] += float(h["n_steps"][()].sum())
                row["seconds"] += float(h.attrs.get("wall_seconds", 0.0))
        if row["points"]:
            rows.append(row)
    return rows


if __name__ == "__main__":
    main()
