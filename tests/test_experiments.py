"""Every reproduction script in quick mode (so none can rot), the rerun that skips finished
points, and a few physical checks on what they produce."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ["ss_curves", "sigma_max_vs_r", "energies_vs_r", "ncut_vs_r", "es_over_er_vs_r", "force_vs_distance",
           "force_distribution", "youngs_modulus_vs_r", "emt_fit", "emt_gradients", "sigma_max_vs_k", "energy_criterion", "size_check", "setup"]


def _run(tmp_path):
    cmd = [sys.executable, "-m", "experiments", "all", "--quick", "--quiet", "--data", str(tmp_path / "data"),
           "--figures", str(tmp_path / "fig")]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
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
    p = subprocess.run([sys.executable, "-m", "experiments", "sigma_r", "--quick", "--quiet", "--data", str(tmp_path / "data"),
                        "--figures", str(tmp_path / "fig")], capture_output=True, text=True, cwd=ROOT, timeout=300)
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
    tables = subprocess.run([sys.executable, "-m", "experiments.tables", "--quick", "--data", str(tmp_path / "data")],
                            capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert tables.returncode == 0 and tables.stdout.count("### ") == 8, tables.stderr
    # --finished-only summarises the points on disk and runs none
    big = sorted((data / "size").glob("r0.5_*"))
    assert len(big) == 1
    big[0].unlink()
    p = subprocess.run([sys.executable, "-m", "experiments", "size", "--quick", "--quiet", "--finished-only",
                        "--data", str(tmp_path / "data"), "--figures", str(tmp_path / "fig")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert not big[0].exists()
    assert [x["r"] for x in json.loads((data / "summary_size.json").read_text())] == [0.0]
