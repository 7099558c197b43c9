"""HDF5 round trip, atomic writes, the documented dataset names, and the command line."""

import h5py
import numpy as np

import jaxfrac as jf
from jaxfrac import io

from conftest import disorder, jaxfrac_cli

DOCUMENTED = ["sigma_max", "eps_max", "n_cut", "E_s", "E_r", "n_steps", "eps", "sigma", "break_spring",
              "spring_xy", "k_springs", "alive", "break_time", "break_eps", "break_sigma", "break_energy"]


def test_round_trip(small, tmp_path):
    ks = np.stack([disorder(small, 0.3, seed=s) for s in range(2)])
    res = jf.simulate_batch(ks, small, vs=1e-2, snapshot_stresses=(0.3,), snapshot_strains=(0.01,))
    path = io.write_results(tmp_path / "a.h5", res, small, dict(r=0.3, k=10.0, seed=0), [0.3, 0.01], ["stress", "strain"])
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]  # no temporary file left behind
    rf = io.read_results(path)
    for name in DOCUMENTED:
        assert name in rf, name
    assert rf.attrs["r"] == 0.3 and rf.attrs["jaxfrac_version"] == jf.__version__
    assert rf.lattice == small
    assert np.array_equal(rf["sigma_max"], res.sigma_max) and np.array_equal(rf["n_cut"], res.n_cut)
    assert np.array_equal(rf["k_springs"], ks) and np.array_equal(rf["spring_xy"], small.spring_xy)
    for i in range(2):
        e, s = rf.curve(i)
        e0, s0 = res.curve(i)
        assert np.array_equal(e, e0) and np.array_equal(s, s0)
        n = int(res.n_cut[i])
        assert np.array_equal(rf["break_spring"][i, :n], res.break_spring[i, :n])
        assert (rf["break_spring"][i, n:] == -1).all() and np.isnan(rf["break_time"][i, n:]).all()
        # the cut springs are exactly the springs no longer alive, crack excluded
        dead = np.flatnonzero(~rf["alive"][i])
        assert set(dead) == set(rf["break_spring"][i, :n]) | set(small.crack_springs)
    assert rf["snap_taken"].all() and rf["snap_xy"].shape == (2, 2, small.n_particles, 2)


def test_failed_write_leaves_nothing(small, tmp_path, monkeypatch):
    res = jf.simulate(disorder(small, 0.3), small, vs=1e-2)

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(h5py.File, "create_dataset", boom)
    try:
        io.write_results(tmp_path / "b.h5", res, small)
    except RuntimeError:
        pass
    assert list(tmp_path.iterdir()) == []


def test_cli_run_and_plot(tmp_path):
    out = tmp_path / "run.h5"
    kfile = tmp_path / "k.npy"
    L = jf.Lattice(8, 6)
    np.save(kfile, np.stack([disorder(L, 0.2, seed=s) for s in range(2)]))
    p = jaxfrac_cli("run", "--cols", "8", "--rows", "6", "--vs", "0.02", "--k-file", kfile, "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr
    assert "sigma_max" in p.stdout and out.exists() and out.with_suffix(".png").exists()
    rf = io.read_results(out)
    assert rf.n_samples == 2 and np.array_equal(rf["k_springs"], np.load(kfile))
    # the same spring constants through the Python API give the same numbers
    res = jf.simulate(np.load(kfile)[1], L, vs=0.02, **jf.RECOMMENDED)  # the CLI default
    plain = jf.simulate(np.load(kfile)[1], L, vs=0.02, solver="rkc", crossing="located")
    assert np.isclose(rf["sigma_max"][1], res.sigma_max, rtol=1e-12)
    assert rf["n_evals"][1] == res.n_evals != plain.n_evals  # the hybrid, not plain RKC
    p = jaxfrac_cli("plot", out, "--sample", "1", "--out", tmp_path / "p.png")
    assert p.returncode == 0 and (tmp_path / "p.png").stat().st_size > 10_000


def test_snapshot_tensions_are_the_forces_at_the_snapshot(small, tmp_path):
    """Snapshots at a stress: the recorded tensions are the spring forces at those positions,
    the mean wall stress they imply is the recorded one, and no alive spring exceeds sigma*."""
    from jaxfrac.physics import forces as _kernels

    k = disorder(small, 0.3, seed=2)
    res = jf.simulate(k, small, vs=1e-2, snapshot_stresses=(0.3,))
    assert bool(res.snap_taken[0]) and float(res.snap_sigma[0]) >= 0.3
    xy, alive = np.asarray(res.snap_xy[0]), np.asarray(res.snap_alive[0])
    _, t = _kernels.edge_forces(xy, np.asarray(k) * alive, small.spring_ij)
    assert np.allclose(res.snap_tension[0], t, atol=1e-12)
    sig = _kernels.edge_wall_stress(xy, np.asarray(k) * alive, small)
    assert np.isclose(np.mean(sig), res.snap_sigma[0], rtol=1e-10)
    assert np.max(res.snap_tension[0]) <= 1.0 + 1e-12


def test_compressed_chunks_read_back_bit_for_bit(small, tmp_path, monkeypatch):
    """Every dataset past the size floor is chunked (one sample, one snapshot per chunk, at
    most CHUNK_BYTES) and deflate-compressed, and reads back bit for bit: NaN padding, dtypes
    and all. The floor and the chunk bound are lowered so that the 11 x 10 lattice's datasets
    are compressed and split into several chunks."""
    monkeypatch.setattr(io, "COMPRESS_MIN_BYTES", 0)
    monkeypatch.setattr(io, "CHUNK_BYTES", 256)
    ks = np.stack([disorder(small, 0.3, seed=s) for s in range(3)])
    res = jf.simulate_batch(ks, small, vs=1e-2, snapshot_strains=(0.005, 0.01))
    path = io.write_results(tmp_path / "c.h5", res, small, snap_target=[0.005, 0.01], snap_kind=["strain"] * 2)
    rf = io.read_results(path)
    P, M = int(np.max(res.n_curve)), int(np.max(res.n_cut))
    want = {name: np.asarray(getattr(res, name)) for name in io._SCALARS + ("n_curve",)}
    want.update(eps=res.curve_eps[:, :P], sigma=np.asarray(res.curve_sigma)[:, :P],
                sigma_left=res.curve_sigma_left[:, :P], sigma_right=res.curve_sigma_right[:, :P],
                break_spring=res.break_spring[:, :M].astype(np.int32), alive=res.alive.astype(bool),
                xy_end=res.xy_end, k_springs=res.k_springs, snap_xy=res.snap_xy,
                snap_alive=res.snap_alive.astype(bool), snap_tension=res.snap_tension, spring_xy=small.spring_xy,
                particle_xy=small.xy, **{name: getattr(res, name)[:, :M] for name in io._BREAKS})
    for name, a in want.items():
        a = np.asarray(a)
        b = rf[name]
        assert b.dtype == a.dtype and b.shape == a.shape, name
        assert np.array_equal(b.view(np.uint8), np.ascontiguousarray(a).view(np.uint8)), name  # the bits
    with h5py.File(path, "r") as f:
        for name in ("eps", "xy_end", "snap_xy", "k_springs", "spring_xy"):
            d = f[name]
            assert d.compression == "gzip" and d.shuffle and d.chunks is not None, name
            assert np.prod(d.chunks) * d.dtype.itemsize <= 256 or max(d.chunks) == 1, name
        assert f["snap_xy"].chunks[:2] == (1, 1) and f["eps"].chunks[0] == 1
    assert h5py.h5z.filter_avail(h5py.h5z.FILTER_DEFLATE)  # the filter every HDF5 library has


def test_small_datasets_stay_contiguous(small, tmp_path):
    res = jf.simulate(disorder(small, 0.3), small, vs=1e-2)
    path = io.write_results(tmp_path / "d.h5", res, small)
    with h5py.File(path, "r") as f:
        assert f["sigma_max"].chunks is None and f["sigma_max"].compression is None
        assert f["spring_xy"].nbytes >= io.COMPRESS_MIN_BYTES and f["spring_xy"].compression == "gzip"
