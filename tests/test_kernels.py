"""Forces, criteria and wall stress: grid kernel vs the edge-list kernel; C kernel vs JAX."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.physics import forces as _kernels
from jaxfrac.engine.step import StepSpec, evaluate, trial_step

from conftest import BACKENDS


def _random_state(L, rng, B=1, amp=0.04):
    u = rng.normal(size=(2,) + L.shape + (B,)) * amp
    u[0, 0] = -0.05  # walls: rigid in x (the stress formula assumes it)
    u[0, -1] = 0.07
    u *= L.particle_valid[None, :, :, None]
    k = np.stack([L.springs_to_grid(np.where(rng.random(L.n_springs) < 0.3, 1.0, 10.0) * L.initial_alive)
                  for _ in range(B)], -1)
    return u, k


@pytest.mark.parametrize("shape", [(11, 10), (12, 7)])
def test_grid_kernel_equals_edge_list(shape):
    L = jf.Lattice(*shape)
    rng = np.random.default_rng(0)
    u, k = _random_state(L, rng)
    u, k = u[..., 0], k[..., 0]
    ev = _kernels.grid_eval(jnp.asarray(u), jnp.asarray(k), 1e-3, lattice=L, walls="compressible")
    x = L.xy + L.grid_to_particles(u)
    kc = L.grid_to_springs(k)
    F, t = _kernels.edge_forces(jnp.asarray(x), jnp.asarray(kc), L.spring_ij)
    inner = L.wall == 0
    Fg = L.grid_to_particles(np.asarray(ev.velocity))
    assert np.allclose(Fg[inner], np.asarray(F)[inner], atol=1e-13)
    assert np.allclose(L.grid_to_springs(np.asarray(ev.s)), np.asarray(t), atol=1e-13)
    assert np.allclose(ev.sigma, _kernels.edge_wall_stress(jnp.asarray(x), jnp.asarray(kc), L), atol=1e-13)
    assert np.isclose(ev.energy, np.sum(0.5 * kc * (np.asarray(t) / np.where(kc > 0, kc, 1)) ** 2 * (kc > 0)))
    # walls: prescribed x velocity, compressible -> each particle's own vertical force
    w = L.wall
    assert np.allclose(Fg[w == -1, 0], -1e-3) and np.allclose(Fg[w == 1, 0], 1e-3)
    assert np.allclose(Fg[w != 0, 1], np.asarray(F)[w != 0, 1])


def test_wall_models():
    L = jf.Lattice(11, 10)
    rng = np.random.default_rng(1)
    u, k = _random_state(L, rng)
    x = L.xy + L.grid_to_particles(u[..., 0])
    F, _ = _kernels.edge_forces(jnp.asarray(x), jnp.asarray(L.grid_to_springs(k[..., 0])), L.spring_ij)
    F = np.asarray(F)
    for walls, expect in [("free", lambda f: f.mean()), ("clamped", lambda f: 0.0)]:
        ev = _kernels.grid_eval(jnp.asarray(u[..., 0]), jnp.asarray(k[..., 0]), 2e-3, lattice=L, walls=walls)
        v = L.grid_to_particles(np.asarray(ev.velocity))
        for side in (-1, 1):
            assert np.allclose(v[L.wall == side, 1], expect(F[L.wall == side, 1]))
            assert np.allclose(v[L.wall == side, 0], side * 2e-3)


def test_energy_criterion_quantity():
    k = jnp.array([1.0, 10.0, 10.0])
    length = jnp.array([1.5, 1.1, 0.9])
    s = jf.physics.criteria.quantity("energy", k, length)
    assert np.allclose(s, [0.125, 0.05, -0.05])  # signed: compression negative
    assert np.allclose(jf.physics.criteria.quantity("force", k, length), [0.5, 1.0, -1.0])


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
@pytest.mark.parametrize("walls", ["free", "clamped", "compressible"])
@pytest.mark.parametrize("criterion", ["force", "energy", "energy-full"])
@pytest.mark.parametrize("solver", [jf.RK4(), jf.Heun(), jf.Euler()])
def test_c_kernel_matches_reference(walls, criterion, solver):
    L = jf.Lattice(11, 10)
    rng = np.random.default_rng(2)
    # one lane group (8) writes the final sweep's forces straight into the output velocity;
    # two groups (16) go through the rolling buffer and a copy: both paths are checked
    B = 8 if walls == "free" else 16
    u, k = _random_state(L, rng, B, amp=0.004)
    u[0] = 0.02 * L.grid_xy[0][..., None] * L.particle_valid[..., None]  # stretched, rigid walls
    vs, h, act = np.full(B, 2.0), np.full(B, 0.01), np.ones(B, bool)  # fast walls: springs cross
    criterion, _, reading = criterion.partition("-")
    sx, sf = (StepSpec(L, solver, walls, criterion, b, reading or "half") for b in ("xla", "ffi"))
    ex, ef = evaluate(sx, u, k, vs, act), evaluate(sf, u, k, vs, act)
    # As in a run, every alive spring starts below threshold; some cross during the step.
    s0 = np.asarray(ex.s).reshape(-1, B)
    thr = s0.max(0) + (1e-2 if criterion == "force" else 1e-3)
    for a, b in zip(ex, ef):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-13)
    ox, of = trial_step(sx, u, ex.v, k, h, vs, thr, act), trial_step(sf, u, ef.v, k, h, vs, thr, act)
    assert np.allclose(ox.u, of.u, rtol=0, atol=1e-15)
    for name in ("v", "sigma", "energy", "frac"):
        assert np.allclose(getattr(ox, name), getattr(of, name), rtol=1e-11, atol=1e-13), name
    assert (np.asarray(ox.n_cross) == np.asarray(of.n_cross)).all()
    assert (np.asarray(ox.arg) == np.asarray(of.arg)).all()
    assert np.asarray(ox.n_cross).min() > 0  # crossings were exercised


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_c_kernel_spring_length_to_rounding():
    """The C kernel's 1/sqrt (rsqrt14 and one fourth-order correction on AVX-512) is good to
    rounding: every spring's stretch s/k = |d| - 1 agrees with a correctly rounded float64
    computation to 4e-15 (a few ulp of |d|; measured 1.3e-15). Dropping the correction's e^3 term
    puts the worst spring of these ~17k off by 4e-13 (checked), a single Newton step by ~1e-8."""
    L = jf.Lattice(21, 20)
    rng = np.random.default_rng(5)
    B = 16
    u, k = _random_state(L, rng, B, amp=0.05)
    spec = StepSpec(L, jf.RK4(), "compressible", "force", "ffi")
    ev = evaluate(spec, u, k, np.full(B, 1e-3), np.ones(B, bool))
    i, j = L.spring_ij.T
    ref = (L.xy[j] - L.xy[i])  # bond vectors of the undeformed lattice: unit length
    worst = 0.0
    for b in range(B):
        kc = L.grid_to_springs(k[..., b])
        up = L.grid_to_particles(u[..., b])
        d = ref + (up[j] - up[i])
        stretch = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2) - 1.0
        s = L.grid_to_springs(np.asarray(ev.s)[..., b])
        on = kc > 0
        worst = max(worst, float(np.max(np.abs(s[on] / kc[on] - stretch[on]))))
    assert worst < 4e-15, worst


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_c_kernel_float32_close_to_float64():
    L = jf.Lattice(11, 10)
    rng = np.random.default_rng(3)
    u, k = _random_state(L, rng, 8)
    sf = StepSpec(L, jf.RK4(), "free", "force", "ffi")
    e64 = evaluate(sf, u, k, np.full(8, 1e-3), np.ones(8, bool))
    e32 = evaluate(sf, u.astype(np.float32), k.astype(np.float32), np.full(8, 1e-3, np.float32), np.ones(8, bool))
    assert e32.v.dtype == jnp.float32
    assert np.allclose(e32.v, e64.v, atol=2e-5) and np.allclose(e32.sigma, e64.sigma, atol=2e-5)


@pytest.mark.slow  # a second kernel build (~50 s)
@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_other_lane_width_matches_reference(tmp_path):
    """The kernel built for the other lane width than this machine's (4 lanes per group where
    it has AVX-512, and then for AVX2 as a laptop's build is; 8 where it has not) gives the same
    trial step, the same whole run and the same engine derivatives as the pure-JAX reference:
    both lane and fold layouts at both widths (the rows per lane, the padding and the lane
    rotations at the blocks' edges all differ)."""
    import os
    import platform
    import subprocess
    import sys

    from jaxfrac.engine import kernel as _ffi

    other = 12 - _ffi.lanes()
    code = (
        "import numpy as np, jaxfrac as jf, sys\n"
        "sys.path.insert(0, 'tests')\n"
        f"import jaxfrac.engine.kernel as f; assert f.lanes() == {other}\n"
        "from test_kernels import test_c_kernel_matches_reference as t\n"
        "from test_sensitivities import test_engine_derivative_equals_the_jax_loop as d\n"
        "jf.enable_x64()\n"
        "t('compressible', 'force', jf.RK4()); t('free', 'energy', jf.RK4())\n"
        "L = jf.Lattice(8, 6); k = np.where(np.random.default_rng(0).random(L.n_springs) < 0.3, 1.0, 10.0)\n"
        "a = jf.simulate(k, L, vs=2e-2, backend='ffi'); b = jf.simulate(k, L, vs=2e-2, backend='xla')\n"
        "assert np.array_equal(a.break_spring, b.break_spring) and np.isclose(a.E_s, b.E_s, rtol=1e-10)\n"
        "d('recommended')\n"
        "print('built', f.library_path(), f._state['lib'].jaxfrac_lanes())\n"
    )
    env = {**os.environ, "JAXFRAC_LANES": str(other), "JAXFRAC_CACHE": str(tmp_path)}
    if other == 4 and platform.machine() == "x86_64":
        env["JAXFRAC_MARCH"] = "x86-64-v3"  # AVX2 and FMA, no AVX-512
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert str(tmp_path) in out.stdout and out.stdout.split()[-1] == str(other)


def test_lane_width_is_checked_when_the_kernel_loads(tmp_path):
    """A library built for another lane width than the layouts (a stale or hand-made build)
    is refused when it loads, before any handler is registered; a bad JAXFRAC_LANES is an error."""
    import os
    import subprocess
    import sys

    code = ("import jaxfrac.engine.kernel as f\n"
            "lib = f.build()  # this machine's library (cached by the session)\n"
            "f._state['lanes'] = 12 - f.lanes()  # and the Python layouts of the other width\n"
            "f.build = lambda verbose=False: lib\n"
            "try:\n    f.load()\nexcept f.KernelUnavailable as e:\n    print('refused:', e)\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ}
    if "ffi" in BACKENDS:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=600)
        assert "refused: the kernel was built for" in out.stdout, out.stdout + out.stderr[-2000:]
    env["JAXFRAC_LANES"] = "16"
    out = subprocess.run([sys.executable, "-c", "import jaxfrac.engine.kernel as f; f.lanes()"], capture_output=True, text=True,
                         env=env, cwd=root, timeout=600)
    assert out.returncode != 0 and "JAXFRAC_LANES must be 4 or 8" in out.stderr


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("family", ["vertical", "diagonal"])
def test_cut_spring_with_coinciding_ends_exerts_no_force(backend, family):
    """Nothing keeps particles apart, so the two ends of a cut spring can meet (it happened at
    r = 0.1, k = 30). That spring must then exert no force: the step stays finite and the
    forces equal those of the spring list without it (regression: 0 * 1/sqrt(0) gave NaN)."""
    L = jf.Lattice(11, 10)
    rng = np.random.default_rng(4)
    interior = (L.wall_springs == 0) & L.initial_alive
    pick = L.is_vertical if family == "vertical" else L.is_diagonal
    s = int(np.flatnonzero(interior & pick)[7])
    i, j = L.spring_ij[s]
    kc = np.where(rng.random(L.n_springs) < 0.3, 1.0, 10.0) * L.initial_alive
    kc[s] = 0.0
    x = L.xy + rng.normal(size=L.xy.shape) * 0.01
    x[j] = x[i]  # the cut spring's ends on one point
    B = 8  # the C kernel takes lanes in multiples of 8
    u = np.repeat((L.particles_to_grid(x) - L.grid_xy)[..., None], B, -1)
    k = np.repeat(L.springs_to_grid(kc)[..., None], B, -1)
    spec = StepSpec(L, jf.RK4(), "compressible", "force", backend)
    vs, act = np.full(B, 1e-3), np.ones(B, bool)
    ev = evaluate(spec, u, k, vs, act)
    keep = np.arange(L.n_springs) != s
    F, _ = _kernels.edge_forces(jnp.asarray(x), jnp.asarray(kc[keep]), L.spring_ij[keep])
    Fg = L.grid_to_particles(np.asarray(ev.v)[..., 0])
    assert np.isfinite(Fg).all() and np.isfinite(np.asarray(ev.s)).all()
    inner = L.wall == 0
    assert np.allclose(Fg[inner], np.asarray(F)[inner], rtol=1e-12, atol=1e-13)
    assert np.asarray(ev.s)[..., 0].ravel()[L.spring_grid_index[s]] == 0.0
    assert np.isfinite(np.asarray(ev.energy)).all()
    out = trial_step(spec, u, ev.v, k, np.full(B, 0.01), vs, np.full(B, 1.0), act)
    assert np.isfinite(np.asarray(out.u)).all() and not np.asarray(out.nonfinite).any()


def test_concurrent_first_builds_on_a_shared_cache_compile_once(tmp_path):
    """Two processes (two workers of a cluster) building the kernel at once into one empty
    cache: one compiles, the other waits on the lock and takes that library. (A stand-in
    compiler that logs its calls, sleeps and writes its output keeps this fast.)"""
    import os
    import subprocess
    import sys

    fake = tmp_path / "fake-c++"
    log = tmp_path / "calls.log"
    fake.write_text("#!/bin/sh\n"
                    f"echo \"$$ $*\" >> {log}\n"
                    "sleep 1\n"
                    "while [ $# -gt 0 ]; do if [ \"$1\" = -o ]; then echo built > \"$2\"; fi; shift; done\n")
    fake.chmod(0o755)
    cache = tmp_path / "cache"
    code = "import jaxfrac.engine.kernel as f; print(f.build())\n"
    env = {**os.environ, "CXX": str(fake), "JAXFRAC_CACHE": str(cache)}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env, cwd=root) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e[-2000:] for _, e in outs]
    calls = [c for c in log.read_text().splitlines() if " -dM -E " not in c]  # not the lane-count queries
    assert len(calls) == 3, calls  # two halves and one link: a single build
    libs = {o.strip() for o, _ in outs}
    assert len(libs) == 1 and [p.name for p in cache.glob("*.so")] == [os.path.basename(libs.pop())]


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_kernel_breaking_rules_are_checked_against_their_python_statement():
    """The kernel's criterion quantity and released energy equal jaxfrac.physics.criteria's on the
    probe springs (the check run when the kernel loads), and a Python rule changed by a factor
    -- the force rule's released energy s^2 / k instead of s^2 / 2k, the energy rule's quantity
    unsigned -- is refused by that check, which names the rule."""
    import types

    from jaxfrac.physics import criteria as _criteria
    from jaxfrac.engine import kernel as _ffi

    _ffi.load()
    lib = _ffi._state["lib"]
    _ffi.check_rules(lib)
    base = {name: getattr(_criteria, name) for name in ("CRITERIA", "ENERGY_READINGS", "energy_coefficient",
                                                         "quantity", "released")}
    doubled = types.SimpleNamespace(**{**base, "released": lambda kind, s, k: s**2 / k if kind == "force" else abs(s)})
    with pytest.raises(_ffi.KernelUnavailable, match=r"released rule \(force"):
        _ffi.check_rules(lib, doubled)
    unsigned = types.SimpleNamespace(**{**base, "quantity": lambda kind, k, length, reading="half": (
        _criteria.quantity(kind, k, length, reading) if kind == "force"
        else _criteria.energy_coefficient(reading) * k * (length - 1.0) ** 2)})
    with pytest.raises(_ffi.KernelUnavailable, match=r"quantity rule \(energy"):
        _ffi.check_rules(lib, unsigned)


@pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")
def test_kernel_loading_and_energy_rules_are_their_python_statement_to_the_bit():
    """The kernel's strain, wall work, E_s trapezoid and energy balance (the functions its
    engine calls) equal jaxfrac.physics.observables' to the bit on the probe inputs, and each
    rule changed in Python -- the strain of one moving wall, the work by the rectangle rule, E_s
    without its 1/2, the balance without |W| -- or merely reordered (2 v_s (t / W0), one
    rounding apart) is refused by the load-time check, which names the rule."""
    import types

    from jaxfrac.engine import kernel as _ffi
    from jaxfrac.physics import observables as _obs

    _ffi.load()
    lib = _ffi._state["lib"]
    _ffi.check_observables(lib)
    base = {name: getattr(_obs, name) for name in ("strain", "wall_work", "E_s_increment", "energy_excess")}
    changed = {
        "strain": lambda t, vs, W0: vs * t / W0,
        "wall_work": lambda H0, vs, h, old, new: H0 * vs * h * old,
        "E_s_increment": lambda H0, W0, mo, mn, de: H0 * W0 * (mo + mn) * de,
        "energy_excess": lambda un, uo, w: (un - uo - w) / (uo + 1e-300),
    }
    for name, fn in changed.items():
        with pytest.raises(_ffi.KernelUnavailable, match=rf"{name} rule"):
            _ffi.check_observables(lib, types.SimpleNamespace(**{**base, name: fn}))
    with pytest.raises(_ffi.KernelUnavailable, match="strain rule"):
        _ffi.check_observables(lib, types.SimpleNamespace(**{**base, "strain": lambda t, vs, W0: 2.0 * vs * (t / W0)}))


def test_the_kernel_builds_and_passes_its_rule_check_where_a_compiler_is_found():
    """Where a C++ compiler is found the kernel must build, load and pass its check against
    jaxfrac.physics.criteria (a kernel that fails it is refused, and the suite's C-engine cases would
    otherwise be skipped in silence: the run falls back to the pure-JAX backend)."""
    import os
    import shutil

    from jaxfrac.engine import kernel as _ffi

    if shutil.which(os.environ.get("CXX", "c++")) is None:
        pytest.skip("no C++ compiler: the pure-JAX backend is the engine")
    try:
        _ffi.load()
    except _ffi.KernelUnavailable as e:
        pytest.fail(f"the C kernel is unavailable although a compiler is found: {e}")
