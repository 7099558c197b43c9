"""jaxfrac sweep on a real dask LocalCluster: a worker killed mid-sweep loses nothing, and every
point's file equals a local run of the same seeds."""

import os
import signal
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac import io

from conftest import jaxfrac_cli

distributed = pytest.importorskip("distributed")
from jaxfrac import sweep  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OPTS = tuple(sorted(dict(vs=2e-3).items()))


def _datasets(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}


def test_sweep_with_a_worker_killed_mid_block_equals_a_local_run(tmp_path):
    points = [sweep.SweepPoint(r, 10.0, 4, seed=3, cols=11, rows=10, options=OPTS) for r in (0.0, 0.1, 0.3)]
    client = sweep.local_client(2)
    killed = []

    def kill_a_busy_worker(p, a, b):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append((busy[0], client.processing()[busy[0]]))

    try:
        paths = sweep.run_sweep(points, tmp_path, client, block=2, progress=False, on_block=kill_a_busy_worker)
        assert killed, "no worker was busy when the first block came back"
        received = []
        again = sweep.run_sweep(points, tmp_path, client, block=2, progress=False,
                                on_block=lambda *x: received.append(x))
        assert again == paths and received == []  # the points on disk are skipped
    finally:
        client.close()
        client.cluster.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_r0.1_k10.h5", "run_r0.3_k10.h5", "run_r0_k10.h5"]
    for p in points:  # the same seeds run here, in one process, write the same file
        local = jf.run_ensemble(sweep.spring_constants(p, 0, p.samples), jf.Lattice(11, 10), **dict(p.options))
        ref = io.write_results(tmp_path / "local" / p.filename(), local, jf.Lattice(11, 10))
        got, want = _datasets(paths[p]), _datasets(ref)
        assert got.keys() == want.keys() and len(got["sigma_max"]) == 4
        for name, x in want.items():
            assert np.array_equal(got[name], x, equal_nan=x.dtype.kind == "f"), (p, name)


def test_sweep_command_names_files_like_run_and_refuses_bad_lists(tmp_path):
    common = ["--samples", "2", "--cols", "8", "--rows", "6", "--vs", "2e-2", "--seed", "5",
              "--threshold-disorder", "uniform:0.3"]  # drawn per sample by both commands alike
    bad = jaxfrac_cli("sweep", "--r", "0,x", "--out", tmp_path)  # in this process (the blocks: dask's workers)
    assert bad.returncode == 1 and bad.stderr.strip().count("\n") == 0 and "--r" in bad.stderr, bad.stderr
    bad = jaxfrac_cli("sweep", "--r", "0,1.5", "--out", tmp_path)
    assert bad.returncode == 1 and "[0, 1]" in bad.stderr and "Traceback" not in bad.stderr
    p = jaxfrac_cli("sweep", "--r", "0.1,0.2", "--k", "10", "--workers", "1", "--out", tmp_path / "sw", *common)
    assert p.returncode == 0, p.stderr[-3000:]
    q = jaxfrac_cli("run", "--r", "0.2", "--k", "10", "--no-plot", "--quiet", "--out", tmp_path / "run.h5", *common)
    assert q.returncode == 0, q.stderr
    got, want = _datasets(tmp_path / "sw" / "run_r0.2_k10.h5"), _datasets(tmp_path / "run.h5")
    assert got.keys() == want.keys() and np.ptp(got["threshold_scale"]) > 0.3  # the thresholds were drawn and used
    for name, x in want.items():
        assert np.array_equal(got[name], x, equal_nan=x.dtype.kind == "f"), name
    assert io.read_results(tmp_path / "sw" / "run_r0.1_k10.h5").attrs["seed"] == 5


@pytest.mark.slow  # a pure-JAX compilation of its own; by default the sweep command's file equals run's (above)
def test_a_network_point_runs_as_jaxfrac_run_runs_it():
    """A sweep point on a spring network (``jaxfrac sweep --network triangular90``): its block
    builds the network as ``jaxfrac run --network`` builds it (network_io.network_from_spec) and
    draws the same spring constants and thresholds, so its result equals run_ensemble's on that
    network to the bit (in-process: one compilation of the pure-JAX program for both)."""
    from jaxfrac import cli, network_io
    from jaxfrac.physics.geometry import as_geometry

    a = cli._parser().parse_args(["sweep", "--network", "triangular90", "--threshold-disorder", "uniform:0.3"])
    assert (a.network, a.threshold_disorder) == ("triangular90", "uniform:0.3")  # sweep takes run's flags
    p = sweep.SweepPoint(0.2, 10.0, 2, seed=5, cols=8, rows=6, options=OPTS, threshold_disorder="uniform:0.3",
                         network="triangular90")
    start, stop, got = sweep.run_block(p, 0, 2)
    net = as_geometry(network_io.network_from_spec("triangular90", 8, 6))
    assert sweep._lattice(p) == net and net.n_springs != jf.Lattice(8, 6).n_springs
    k = jf.ensemble_spring_constants(5, net, 0.2, 10.0, 2)
    t = jf.ensemble_thresholds(5, net, "uniform:0.3", 2)
    want = jf.run_ensemble(k, net, thresholds=t, **dict(OPTS))
    for name in ("sigma_max", "E_s", "break_spring", "alive", "k_springs"):
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), err_msg=name)


def test_experiments_sweep_on_a_cluster_writes_what_a_local_run_writes(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT))
    from experiments import _common

    pts = [_common.Point("k", 0.1, 10.0, _common.QUICK),
           _common.Point("k", 0.1, 10.0, _common.QUICK, dt=5e-3, threshold_disorder="weibull:4")]
    for p in pts:
        _common.run_point(p, tmp_path / "local", progress=False)
    client = sweep.local_client(2)
    try:
        monkeypatch.setattr(_common, "CLIENT", client)
        got = _common.run_sweep(pts, tmp_path / "cluster", progress=False)
    finally:
        client.close()
        client.cluster.close()
    assert not np.array_equal(got[0]["sigma_max"], got[1]["sigma_max"])  # the second point's thresholds act
    for p, rf in zip(pts, got):
        want = io.read_results(_common.point_path(tmp_path / "local", p))
        assert want.data.keys() == rf.data.keys()
        assert rf.path == _common.point_path(tmp_path / "cluster", p)
        for name, x in want.data.items():
            assert np.array_equal(rf[name], x, equal_nan=x.dtype.kind == "f"), (p.tag, name)
