"""The two readings of the energy criterion's threshold ("half": k (l - l0)^2 / 2 > e*, MODEL.md;
"full": k (l - l0)^2 > e*): the quantity, the units of E_r, and small-lattice runs checked
against computations that do not go through the energy rule's coefficient."""


import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac import io
from jaxfrac.physics import criteria as _criteria

from conftest import BACKENDS, BACKENDS_XLA_SLOW, disorder, jaxfrac_cli


def test_quantity_and_released_energy_under_both_readings():
    k = jnp.array([1.0, 10.0, 10.0])
    length = jnp.array([1.5, 1.1, 0.9])
    half = _criteria.quantity("energy", k, length, "half")
    full = _criteria.quantity("energy", k, length, "full")
    assert np.allclose(half, [0.125, 0.05, -0.05])  # k (l - 1)^2 / 2, negative in compression
    assert np.allclose(full, [0.25, 0.1, -0.1])  # k (l - 1)^2
    assert np.array_equal(_criteria.quantity("energy", k, length), half)  # MODEL.md is the default
    # what a cut releases, in the criterion's units: |s| for both readings, s^2 / 2k for the force rule
    assert np.allclose(_criteria.released("energy", full, k), [0.25, 0.1, 0.1])
    assert np.allclose(_criteria.released("energy", half, k), _criteria.released_energy(k, length))
    t = _criteria.quantity("force", k, length)
    assert np.allclose(_criteria.released("force", t, k), _criteria.released_energy(k, length))


def _run(k, L, backend, **kw):
    return jf.simulate(k, L, vs=1e-2, backend=backend, **kw)


def _cuts(res):
    return np.asarray(res.break_spring)[: int(res.n_cut)]


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_uniform_lattice_readings_match_the_force_rule(backend):
    """In a uniform lattice (every k = 10) k (l - 1)^2 > e is k (l - 1) > sqrt(k e) under tension,
    so the force rule at sigma* = 1 (an independent code path: no energy coefficient) must cut
    the same springs in the same order as "full" at e* = sigma*^2 / k = 0.1 and "half" at
    e* = sigma*^2 / 2k = 0.05, and every cut releases e*: E_r = N_cut e* in each reading's units
    (the force rule's E_r, sigma*^2 / 2k per cut, is the "half" one)."""
    L = jf.Lattice(11, 10)
    k = np.full(L.n_springs, 10.0)
    force = _run(k, L, backend)
    full = _run(k, L, backend, criterion="energy", energy_reading="full", threshold=0.1)
    half = _run(k, L, backend, criterion="energy", energy_reading="half", threshold=0.05)
    n = int(force.n_cut)
    assert n > 5 and force.status_names() == full.status_names() == half.status_names() == ["disconnected"]
    for res in (full, half):
        assert np.array_equal(_cuts(res), _cuts(force))
        # crossing times come from interpolating different quantities: equal to O(dt^2)
        assert np.isclose(float(res.E_s), float(force.E_s), rtol=1e-3)
        assert np.isclose(float(res.sigma_max), float(force.sigma_max), rtol=1e-4)
    assert np.isclose(float(full.E_r), n * 0.1, rtol=2e-3)
    assert np.isclose(float(half.E_r), n * 0.05, rtol=2e-3)
    assert np.isclose(float(force.E_r), n * 0.05, rtol=2e-3)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_disordered_run_under_both_readings(backend):
    """Every cut's recorded energy is at (the crossing spring) or above (springs cut with it) the
    threshold, in the criterion's units; E_r is their sum; and "full" at e is "half" at e / 2 with
    every energy doubled: the same cuts, the same E_s (the quantities differ by an exact factor 2)."""
    L = jf.Lattice(11, 10)
    k = disorder(L, 0.2, seed=2)
    e = 0.1
    full = _run(k, L, backend, criterion="energy", energy_reading="full", threshold=e)
    half = _run(k, L, backend, criterion="energy", energy_reading="half", threshold=e / 2)
    same_thr = _run(k, L, backend, criterion="energy", energy_reading="half", threshold=e)
    n = int(full.n_cut)
    assert n > 5 and full.status_names() == ["disconnected"]
    be = np.asarray(full.break_energy)[:n]
    assert np.all(be > e * (1 - 2e-3)) and np.median(np.abs(be / e - 1)) < 2e-3
    assert np.isclose(float(full.E_r), be.sum(), rtol=1e-12)
    assert np.isclose(float(full.E_r), n * e, rtol=5e-3)
    assert np.array_equal(_cuts(full), _cuts(half))
    assert np.array_equal(np.asarray(full.break_energy)[:n], 2 * np.asarray(half.break_energy)[:n])
    assert float(full.E_r) == 2 * float(half.E_r) and float(full.E_s) == float(half.E_s)
    # the readings are different rules: at the same e the "half" lattice holds out longer
    assert float(same_thr.E_s) > 1.5 * float(full.E_s)


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_full_reading_c_engine_matches_the_jax_loop():
    L = jf.Lattice(11, 10)
    k = disorder(L, 0.2, seed=4)
    c, x = (_run(k, L, b, criterion="energy", energy_reading="full", threshold=0.1) for b in ("ffi", "xla"))
    assert np.array_equal(_cuts(c), _cuts(x))
    for name in ("E_s", "E_r", "sigma_max"):
        assert np.isclose(float(getattr(c, name)), float(getattr(x, name)), rtol=1e-9), name
    n = int(c.n_cut)
    assert np.allclose(np.asarray(c.break_energy)[:n], np.asarray(x.break_energy)[:n], rtol=1e-9)


def test_cli_energy_reading_writes_attribute_and_units(tmp_path):
    L = jf.Lattice(8, 6)
    kfile = tmp_path / "k.npy"
    np.save(kfile, disorder(L, 0.2, seed=1)[None])
    files = {}
    for reading, thr in (("full", "0.1"), ("half", "0.05")):
        out = tmp_path / f"{reading}.h5"
        p = jaxfrac_cli("run", "--cols", "8", "--rows", "6", "--vs", "0.02", "--k-file", kfile, "--criterion", "energy",
                        "--energy-reading", reading, "--threshold", thr, "--out", out, "--quiet", "--no-plot")
        assert p.returncode == 0, p.stderr
        assert f"({reading} reading)" in p.stdout
        files[reading] = io.read_results(out)
    full, half = files["full"], files["half"]
    assert full.attrs["energy_reading"] == "full" and half.attrs["energy_reading"] == "half"
    n = int(full["n_cut"][0])
    assert n > 3 and np.isclose(full["E_r"][0], np.nansum(full["break_energy"][0]), rtol=1e-12)
    assert np.isclose(full["E_r"][0], 0.1 * n, rtol=5e-3)
    assert full["E_r"][0] == 2 * half["E_r"][0] and full["E_s"][0] == half["E_s"][0]
