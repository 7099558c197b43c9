"""Every reproduction script in quick mode (so none can rot), the rerun that skips finished
points, and a few physical checks on what they produce."""

import json
import sys
import time
from pathlib import Path

import numpy as np

from conftest import in_process

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from experiments import __main__ as experiments_main  # noqa: E402
from experiments import tables  # noqa: E402


def _experiments(*args):
    """``python -m experiments ARGS`` in this process (conftest.in_process)."""
    return in_process(experiments_main.main, *args)
FIGURES = ["ss_curves", "sigma_max_vs_r", "energies_vs_r", "ncut_vs_r", "es_over_er_vs_r", "force_vs_distance",
           "force_distribution", "youngs_modulus_vs_r", "emt_fit", "emt_gradients", "sigma_max_vs_k", "energy_criterion", "size_check", "setup"]


def _run(tmp_path):
    t = time.perf_counter()
    p = _experiments("all", "--quick", "--quiet", "--data", tmp_path / "data", "--figures", tmp_path / "fig")
    assert p.returncode == 0, p.stderr[-3000:]
    return time.perf_counter() - t


def test_quick_reproduction(tmp_path):
    first = _run(tmp_path)
    for name in FIGURES:
        f = tmp_path / "fig" / f"{name}.png"
        assert f.exists() and f.stat().st_size > 5000, name
    data = tmp_path / "data" / "quick_recommended"  # the recommended method (the default)
    files = sorted(data.rglob("*.h5"))
    assert len(files) >= 15
    stamps = {f: f.stat().st_mtime for f in files}
    second = _run(tmp_path)  # a rerun skips every finished point
    assert all(f.stat().st_mtime == stamps[f] for f in files)
    assert second < first
    # a point's file written with another method is refused on one line, not mixed in
    import h5py

    victim = sorted((data / "sigma_r").glob("*.h5"))[0]
    with h5py.File(victim, "r+") as f:
        f.attrs["method_options"] = "{'solver': 'rkc', 'rtol': 1e-09}"
    p = _experiments("sigma_r", "--quick", "--quiet", "--data", tmp_path / "data", "--figures", tmp_path / "fig")
    assert p.returncode == 1 and "written with the method" in p.stderr and "Traceback" not in p.stderr, p.stderr[-2000:]
    victim.unlink()  # rerun below makes it again with this method
    youngs = json.loads((data / "summary_youngs.json").read_text())
    r0 = next(x for x in youngs if x["r"] == 0.0)
    assert abs(r0["Y_static"][0] / (20 / np.sqrt(3)) - 1) < 0.01  # uniform lattice, 11 x 10
    assert abs(r0["Y_emt"] - 20 / np.sqrt(3)) < 1e-9
    forces = json.loads((data / "summary_forces.json").read_text())
    assert abs(forces["r0"]["sigma"] - 0.38) < 0.01  # the snapshot sits at sigma = 0.38
    sig = json.loads((data / "summary_sigma_r.json").read_text())
    assert all(x["status"] == [1] for x in sig)  # every run ended disconnected
    check = [x for x in json.loads((data / "summary_k.json").read_text()) if "same_break_order" in x]
    assert len(check) == 2  # halving dt changes nothing but rounding-level time-step error
    assert all(x["sigma_max_rel_change_vs_dt"]["max_abs"] < 1e-5 and x["E_s_rel_change_vs_dt"]["max_abs"] < 1e-4
               and x["same_break_order"] == x["samples"] for x in check)
    md = in_process(tables.main, "--quick", "--data", tmp_path / "data")
    assert md.returncode == 0 and md.stdout.count("### ") == 8, md.stderr
    # --finished-only summarises the points on disk and runs none
    big = sorted((data / "size").glob("r0.5_*"))
    assert len(big) == 1
    big[0].unlink()
    p = _experiments("size", "--quick", "--quiet", "--finished-only", "--data", tmp_path / "data",
                     "--figures", tmp_path / "fig")
    assert p.returncode == 0, p.stderr[-2000:]
    assert not big[0].exists()
    assert [x["r"] for x in json.loads((data / "summary_size.json").read_text())] == [0.0]


def test_quick_size_study(tmp_path):
    """The finite-size study in quick mode (L x (L - 1), L = 11, 21, 41, at r = 0 and 0.4,
    v_s = 1e-3), through ``size --sizes``: its summary is the files' numbers, the physics of a
    scaled crack holds across sizes, and the verdicts are computed (and can come out negative)."""
    import copy

    from experiments import size_study as ss
    from experiments._common import QUICK
    from jaxfrac import io

    p = _experiments("size", "--sizes", "11,21,41", "--quick", "--quiet", "--data", tmp_path / "data",
                     "--figures", tmp_path / "fig")
    assert p.returncode == 0, p.stderr[-3000:]
    for name in ("size_study", "size_study_ratios"):
        f = tmp_path / "fig" / f"{name}.png"
        assert f.exists() and f.stat().st_size > 5000, name
    d = tmp_path / "data" / "quick_recommended"
    summary = json.loads((d / "summary_size_study.json").read_text())
    assert (d / "report_size_study.md").read_text().startswith("### Finite-size study")
    rows = summary["points"]
    assert sorted((x["L"], x["r"]) for x in rows) == [(L, r) for L in (11, 21, 41) for r in (0.0, 0.4)]
    by = {(x["L"], x["r"]): x for x in rows}
    for x in rows:  # the summary's means and standard errors are the samples' in each point's file
        rf = io.read_results(x["file"])
        assert rf.lattice.shape == (x["L"], x["L"] - 1) and rf.lattice.n_crack == round(0.4 * (x["L"] - 1))
        assert rf.n_samples == (1 if x["r"] == 0.0 else 4) and sorted(set(rf["status"])) == [1]  # all broke apart
        s = np.asarray(rf["sigma_max"])
        se = s.std(ddof=1) / np.sqrt(len(s)) if len(s) > 1 else 0.0
        assert np.allclose(x["sigma_max"], [s.mean(), se], rtol=1e-12, atol=0)
        assert np.isclose(x["E_s_per_H0"][0], np.mean(rf["E_s"]) / (x["L"] - 2), rtol=1e-12)
        assert np.isclose(x["n_cut_per_n"][0], np.mean(rf["n_cut"]) / (x["L"] - 1), rtol=1e-12)
        assert x["wall_seconds"] > 0
    # physics. The uniform lattice (r = 0) breaks along one straight crack, ~1.6 springs per row,
    # and its energy per unit crack length is a material constant; with the crack scaled with the
    # lattice, fracture mechanics gives sigma_max ~ 1 / sqrt(crack length) ~ L^(-1/2).
    for L in (11, 21, 41):
        assert 1.4 < by[(L, 0.0)]["n_cut_per_n"][0] < 1.9
        # the disorder spreads the damage: more cuts and more work per row than the straight crack
        assert by[(L, 0.4)]["n_cut_per_n"][0] > 1.5 * by[(L, 0.0)]["n_cut_per_n"][0]
        assert by[(L, 0.4)]["E_s_per_H0"][0] > 2 * by[(L, 0.0)]["E_s_per_H0"][0]
    e0 = [by[(L, 0.0)]["E_s_per_H0"][0] for L in (11, 21, 41)]
    assert max(e0) / min(e0) < 1.5
    r0 = [by[(L, 0.0)]["E_r_per_H0"][0] for L in (11, 21, 41)]  # the energy the cuts release: per row, fixed
    assert max(r0) / min(r0) < 1.25
    drag = [by[(L, 0.0)]["drag_frac"][0] for L in (11, 21, 41)]  # ~ N t_end / E_s ~ L: farther from the slow limit
    assert drag[0] < drag[1] < drag[2] < 0.1
    for L1, L2 in ((11, 21), (21, 41)):
        drop = by[(L2, 0.0)]["sigma_max"][0] / by[(L1, 0.0)]["sigma_max"][0]
        assert abs(drop / np.sqrt(L1 / L2) - 1) < 0.1, (L1, L2, drop)
        for q in ("E_s_per_H0", "n_cut_per_n"):  # per unit crack length: within a factor 2 between sizes
            a, b = by[(L1, 0.4)][q][0], by[(L2, 0.4)][q][0]
            assert 0.5 < b / a < 2, (q, L1, L2, a, b)
    # the verdicts are those of the summary's numbers ...
    study = ss.make_study(QUICK, sizes=[11, 21, 41])
    assert ss.verdicts(rows, ss.ratios(rows, study), study) == summary["verdicts"]
    ratio = {(x["L"], x["quantity"]): x["ratio"] for x in summary["ratios"]}
    assert np.isclose(ratio[(41, "sigma_max")][0], by[(41, 0.4)]["sigma_max"][0] / by[(41, 0.0)]["sigma_max"][0])
    assert np.isclose(ratio[(41, "sigma_max")][1], by[(41, 0.4)]["sigma_max"][1] / by[(41, 0.0)]["sigma_max"][0])

    # ... and flag a shifted input: r = 0.4's sigma_max at L = 41 made equal to L = 21's with a
    # small error bar is converged; shifted by 10% (many standard errors) it is not; lowered
    # below the uniform lattice's, the improvement by disorder is reversed.
    def judge(sigma_41):
        rs = copy.deepcopy(rows)
        next(x for x in rs if (x["L"], x["r"]) == (41, 0.4))["sigma_max"] = sigma_41
        v = ss.verdicts(rs, ss.ratios(rs, study), study)
        conv = next(x for x in v["convergence"] if x["r"] == 0.4 and x["quantity"] == "sigma_max")
        imp = next(x for x in v["improvement"] if x["r"] == 0.4 and x["quantity"] == "sigma_max")
        return conv["verdict"], imp["verdict"]

    m21, s21 = by[(21, 0.4)]["sigma_max"]
    m0 = by[(41, 0.0)]["sigma_max"][0]
    assert judge([m21, s21])[0] == "converged"
    assert judge([1.1 * m21, s21])[0] == "not converged"
    assert judge([m21, 0.2 * m21])[0] == "not resolved"
    assert judge([0.8 * m0, 0.01 * m0])[1] == "reversed"
    assert judge([1.2 * m0, 0.01 * m0])[1] == "survives"
    assert judge([m0, 0.2 * m0])[1] == "not resolved"
    # a slow drift a + b / L shows in the fit: exact 1 + 2 / L has b = 2 to rounding
    fit = ss.fit_inverse_L([11, 21, 41, 81], [1 + 2 / L for L in (11, 21, 41, 81)], [0.01] * 4)
    assert abs(fit["b"] - 2) < 1e-9 and abs(fit["a"] - 1) < 1e-9 and fit["z_b"] > 2
