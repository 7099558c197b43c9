"""Threshold disorder (issue 24 item 4): a spring breaks when its criterion quantity s exceeds
threshold x t_i, t_i its own multiplier. The rule in both engines, against each other and
against what each cut records; the draws' laws; the derivative along the scalar threshold;
the refusals of what does not take multipliers."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BACKENDS, BACKENDS_XLA_SLOW, jaxfrac_cli

import jaxfrac as jf
from jaxfrac.physics import disorder as D

VS = 2e-2
needs_c = pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")


def _sample(lattice, seed=3, law="uniform:0.3", samples=1):
    k = D.ensemble_spring_constants(seed, lattice, 0.1, 10.0, samples)
    return k, D.ensemble_thresholds(seed, lattice, law, samples)


def _cut_ratios(res, k, t, thr=1.0):
    """s at each cut over the spring's own threshold thr x t (force rule: s = sqrt(2 k E))."""
    out = []
    for i in range(len(k)):
        n = int(res.n_cut[i])
        idx = np.asarray(res.break_spring[i][:n])
        s = np.sqrt(2 * k[i, idx] * np.asarray(res.break_energy[i][:n]))
        out.append(s / (thr * t[i, idx]))
    return out


CASES = {"rk4-linear": dict(solver="rk4"), "rkc-located": dict(solver=jf.RKC(rtol=1e-9), crossing="located")}


@needs_c
@pytest.mark.parametrize("case", list(CASES))
def test_engines_agree_with_threshold_disorder(small, case):
    """C engine and JAX loop on the 11 x 10 lattice with uniform:0.3 multipliers: the same
    springs cut in the same order, sigma_max and E_s to 1e-10; and each cut obeys the rule:
    s at the cut is at least the spring's own threshold, and (located crossings) the target's
    s is its threshold to the crossing tolerance, with many multipliers far from 1."""
    kw = CASES[case]
    k, t = _sample(small, samples=2)
    rc = jf.simulate_batch(k, small, thresholds=t, vs=VS, backend="ffi", **kw)
    rx = jf.simulate_batch(k, small, thresholds=t, vs=VS, backend="xla", **kw)
    for i in range(2):
        n = int(rc.n_cut[i])
        assert n > 10 and int(rx.n_cut[i]) == n
        assert np.array_equal(np.asarray(rc.break_spring[i][:n]), np.asarray(rx.break_spring[i][:n]))
    for f in ("sigma_max", "E_s", "E_r", "eps_max"):
        a, b = np.asarray(getattr(rc, f)), np.asarray(getattr(rx, f))
        assert np.allclose(a, b, rtol=1e-10, atol=0), f
    for ratios, res in ((_cut_ratios(rc, k, t), rc), (_cut_ratios(rx, k, t), rx)):
        for i, q in enumerate(ratios):
            idx = np.asarray(res.break_spring[i][:len(q)])
            # nothing breaks below its own threshold (the linear redo ends near the crossing)
            assert np.all(q >= 1 - (1e-5 if kw.get("crossing") == "located" else 1e-3)), q.min()
            assert np.abs(t[i, idx] - 1).max() > 0.15  # the multipliers matter
            if kw.get("crossing") == "located":
                assert np.mean(np.abs(q - 1) <= 2e-6) > 0.8, q
    # the multipliers change the run (the rule is not the plain one)
    r0 = jf.simulate_batch(k, small, vs=VS, backend="ffi", **kw)
    assert not np.array_equal(np.asarray(r0.break_spring), np.asarray(rc.break_spring))


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)  # the JAX loop's multipliers: test_engines_agree_with_threshold_disorder
def test_weak_and_strong_springs(small, backend):
    """A hand-built threshold array: spring a (far from the crack) with a multiplier 0.05 breaks
    first, its tension at the cut 0.05 (to the crossing tolerance), at the strain where spring a
    of the run without breaking (elastic_response) reaches that tension; the spring that breaks
    first in the plain run gets a multiplier 1e3 and never breaks."""
    k = np.full(small.n_springs, 10.0)
    kw = dict(vs=VS, solver=jf.RKC(rtol=1e-9), crossing="located", backend=backend, max_strain=0.2)
    plain = jf.simulate(k, small, **kw)
    first = int(plain.break_spring[0])
    # a diagonal spring in the bottom row, away from the crack
    fam = np.asarray(small.spring_family)
    xy = np.asarray(small.spring_xy)  # (x0, y0, x1, y1)
    mid_x, mid_y = (xy[:, 0] + xy[:, 2]) / 2, (xy[:, 1] + xy[:, 3]) / 2
    cand = np.flatnonzero((fam != 0) & (mid_y < 1.0) & (np.abs(mid_x - mid_x.mean()) < 2.0))
    a = int(cand[0])
    assert a != first
    t = np.ones(small.n_springs)
    t[a], t[first] = 0.05, 1e3
    r = jf.simulate(k, small, thresholds=t, **kw)
    n = int(r.n_cut)
    cut = np.asarray(r.break_spring[:n])
    assert cut[0] == a
    assert first not in cut and bool(np.asarray(r.alive)[first])
    s_a = math.sqrt(2 * 10.0 * float(r.break_energy[0]))
    assert abs(s_a - 0.05) <= 2e-6 * 0.05
    # the strain of that cut: where spring a's tension reaches 0.05 in the run without breaking
    eps_b = float(r.break_eps[0])
    t_b = eps_b * small.W0 / (2 * VS)
    dt = t_b / round(t_b / 0.01)
    er = jf.elastic_response(k, small, strain=eps_b, n_steps=round(t_b / 0.01), vs=VS, dt=dt,
                             backend="xla")
    p = np.asarray(er.xy)
    i, j = np.asarray(small.spring_ij)[a]
    assert abs(10.0 * (np.linalg.norm(p[i] - p[j]) - 1.0) - 0.05) < 1e-4 * 0.05


@needs_c
def test_unit_multipliers_reproduce_the_plain_run_to_the_bit(small):
    """uniform:0 (every multiplier 1, the field passed and read) gives the plain run's Result
    bit for bit, on both engines."""
    k, t = _sample(small, law="uniform:0", samples=2)  # two samples: the JAX program of the test above
    assert np.all(t == 1.0)
    for backend, kw in (("ffi", dict(solver="rk4")), ("ffi", dict(solver=jf.RKC(rtol=1e-9), crossing="located")),
                        ("xla", dict(solver="rk4"))):
        r0 = jf.simulate_batch(k, small, vs=VS, backend=backend, **kw)
        r1 = jf.simulate_batch(k, small, vs=VS, backend=backend, thresholds=t, **kw)
        for f in r0.__dataclass_fields__:
            a, b = getattr(r0, f), getattr(r1, f)
            if a is not None:
                assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), (backend, f)


def test_draws_follow_their_laws_and_are_reproducible():
    """uniform:W: range [1-W, 1+W], mean 1, variance W^2/3; weibull:M: mean 1 and the Weibull
    law of modulus M (Kolmogorov-Smirnov, and the modulus fitted on the Weibull plot); a sample's
    draw is the same alone or in an ensemble, differs between samples, and is independent of the
    same sample's soft/hard draw (which threshold disorder leaves as it was)."""
    L = jf.Lattice(51, 50)
    N = L.n_springs
    u = D.ensemble_thresholds(7, L, "uniform:0.3", 4)
    assert u.min() >= 0.7 and u.max() <= 1.3 and u.min() < 0.701 and u.max() > 1.299
    x = u.ravel()
    assert abs(x.mean() - 1) < 4 * 0.3 / math.sqrt(3 * x.size)
    assert abs(x.var() / (0.3**2 / 3) - 1) < 0.03
    for M in (2.0, 5.0):
        w = np.sort(D.ensemble_thresholds(7, L, f"weibull:{M}", 4).ravel())
        g = math.gamma(1 + 1 / M)
        cv = math.sqrt(math.gamma(1 + 2 / M) / g**2 - 1)
        assert abs(w.mean() - 1) < 4 * cv / math.sqrt(w.size)
        F = 1 - np.exp(-((w * g) ** M))
        emp = np.arange(1, w.size + 1) / w.size
        assert np.abs(F - emp).max() < 1.63 / math.sqrt(w.size)  # KS at the 1% level
        # the Weibull plot: ln(-ln(1 - F)) = M ln t + const
        q = (np.arange(1, w.size + 1) - 0.5) / w.size
        slope = np.polyfit(np.log(w), np.log(-np.log(1 - q)), 1)[0]
        assert abs(slope / M - 1) < 0.03
    # reproducible per sample key, different between samples
    assert np.array_equal(D.ensemble_thresholds(7, L, "uniform:0.3", 2, start=2)[1], u[3])
    assert np.array_equal(D.draw_thresholds(jf.threshold_key(7, 1), L, "uniform:0.3"), u[1])
    assert not np.allclose(u[0], u[1])
    # independent of the soft/hard draw of the same key, which stays what it was
    soft_u = np.asarray(jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(7), 0), (N,)))
    assert np.array_equal(D.ensemble_soft(7, L, 0.3, 1)[0], soft_u < 0.3)
    assert abs(np.corrcoef(soft_u, u[0])[0, 1]) < 4 / math.sqrt(N)


def test_bad_threshold_disorder_is_refused(small):
    for spec in ("uniform:1", "uniform:-0.1", "weibull:0", "weibull:x", "gauss:0.1", "uniform"):
        with pytest.raises(jf.InputError):
            D.parse_threshold_disorder(spec)
    k = np.full(small.n_springs, 10.0)
    with pytest.raises(jf.InputError, match="thresholds"):
        jf.simulate(k, small, thresholds=np.ones(small.n_springs - 1), backend="xla")
    with pytest.raises(jf.InputError, match="thresholds"):
        jf.simulate(k, small, thresholds=-np.ones(small.n_springs), backend="xla")


@pytest.mark.parametrize("call", ["quasistatic", "tsit5", "reverse", "quasistatic-method"])
def test_methods_without_multipliers_refuse_them(small, call):
    """The host methods (quasi-static model, diffrax) and reverse mode take no multipliers:
    InputError naming the option, before anything runs."""
    k = np.full(small.n_springs, 10.0)
    t = np.ones(small.n_springs)
    with pytest.raises(jf.InputError, match="thresholds"):
        if call == "quasistatic":
            jf.quasistatic(k, small, thresholds=t)
        elif call == "quasistatic-method":
            jf.run_ensemble(k[None], small, solver="quasistatic", thresholds=t[None])
        elif call == "tsit5":
            jf.simulate(k, small, solver="tsit5", thresholds=t)
        else:
            jf.sensitivity_map(k, small, thresholds=t)


@needs_c
def test_threshold_derivative_with_multipliers(small):
    """d sigma_max / d threshold (and dE_s) by the engine's tangent, with uniform:0.3 multipliers
    (the scalar threshold scales every spring's), equals central differences of the engine's
    runs, and run_ensemble's tangent gives the same."""
    k, t = _sample(small, seed=5)

    def f(thr):
        r = jf.simulate(k[0], small, thresholds=t[0], vs=VS, threshold=thr, backend="ffi")
        return jnp.stack([r.sigma_max, r.E_s, r.break_time[3]])

    y, dy = jax.jvp(f, (jnp.asarray(1.0),), (jnp.asarray(1.0),))
    h = 1e-6
    fd = (np.asarray(f(1.0 + h)) - np.asarray(f(1.0 - h))) / (2 * h)
    assert np.all(np.abs(np.asarray(dy) - fd) <= np.array([2e-5, 1e-3, 2e-5]) * np.abs(fd)), (dy, fd)
    assert abs(float(dy[0])) > 0.1
    res, sens = jf.run_ensemble(k, small, thresholds=t, vs=VS, backend="ffi",
                                tangents={"thr": jf.Tangent(threshold=1.0)})
    assert np.isclose(sens["thr"]["sigma_max"][0], float(dy[0]), rtol=1e-10)
    assert float(res.sigma_max[0]) == float(y[0])


@needs_c
def test_cli_threshold_disorder(tmp_path):
    """jaxfrac run --threshold-disorder: the file records the law, its stream and the multipliers
    (those jf.ensemble_thresholds redraws from the seed), the spring constants are those of the
    seed without threshold disorder, and each sample's result is simulate's with its multipliers;
    a bad law or a host method is refused in one line."""
    from jaxfrac import io

    out = tmp_path / "t.h5"
    base = ["run", "--cols", "11", "--rows", "10", "--samples", "2", "--seed", "4", "--vs", "2e-2", "--solver", "rk4",
            "--no-plot", "--quiet"]
    p = jaxfrac_cli(*base, "--threshold-disorder", "weibull:4", "--out", out)
    assert p.returncode == 0, p.stderr
    f = io.read_results(out)
    assert f.attrs["threshold_disorder"] == "weibull:4" and int(f.attrs["threshold_stream"]) == D.THRESHOLD_STREAM
    L = f.lattice
    t = D.ensemble_thresholds(4, L, "weibull:4", 2)
    assert np.array_equal(f["threshold_scale"], t)
    assert np.array_equal(f["k_springs"], D.ensemble_spring_constants(4, L, 0.1, 10.0, 2))
    r = jf.simulate(f["k_springs"][1], L, thresholds=t[1], vs=2e-2, backend="ffi")
    assert float(r.sigma_max) == float(f["sigma_max"][1])
    for bad, msg in ((["--threshold-disorder", "uniform:1.5"], "0 <= W < 1"),
                     (["--threshold-disorder", "uniform:0.1", "--solver", "quasistatic"], "engine method")):
        p = jaxfrac_cli(*base[:-4], "--no-plot", "--quiet", *bad, "--out", tmp_path / "x.h5")
        assert p.returncode == 1 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
