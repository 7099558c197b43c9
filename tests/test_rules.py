"""The rules of MODEL.md checked run by run, against computations that share no code with the
engines: an independent NumPy implementation of the model (``reference_model.py``), the energy
balance, the positions at every cut, and graph connectivity by scipy.sparse.csgraph.

Each test names the defect it is there to catch: springs cut in compression, E_s integrated by
another rule, E_r not the sum of the released energies, ties not resolved to the lowest index,
a run that stops one cut late (or early).
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.engine import loop as _simulate
from jaxfrac.engine import step as _step
from jaxfrac.engine.loop import init_lanes
from jaxfrac.engine.state import RunSpec
from jaxfrac.run import options as _options
from jaxfrac.run import prepare as _prepare

from conftest import BACKENDS, BACKENDS_XLA_SLOW, disorder
from reference_model import Model

# 11 x 10 at v_s = 2e-2: ~20 cuts in 4e3-9e3 steps, so the NumPy model runs in seconds.
SCENES = {"force": (1.0, 1), "energy": (0.05, 1)}  # threshold, disorder seed
VS = 2e-2


@pytest.fixture(scope="module")
def references(small):
    out = {}
    for criterion, (thr, seed) in SCENES.items():
        k = disorder(small, 0.2, seed=seed)
        out[criterion] = (k, Model(small, k, VS, threshold=thr, criterion=criterion).run())
    return out


def _engine(k, lattice, criterion, backend, **kw):
    return jf.simulate(k, lattice, vs=VS, criterion=criterion, threshold=SCENES[criterion][0],
                       backend=backend, **kw)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)  # the JAX loop equals the C engine: test_fracture, test_phases
@pytest.mark.parametrize("criterion", list(SCENES))
def test_engines_agree_with_an_independent_model(small, references, criterion, backend):
    """Same cuts in the same order at the same times; observables to rounding; E_r is the sum
    of the released energies (each the cut spring's k (l - 1)^2 / 2)."""
    k, ref = references[criterion]
    res = _engine(k, small, criterion, backend)
    n = int(res.n_cut)
    assert n >= 15 and ref.disconnected and res.status_names() == ["disconnected"]
    assert np.array_equal(np.asarray(res.break_spring)[:n], ref.break_spring)
    assert int(res.n_steps) == ref.n_steps
    assert np.allclose(np.asarray(res.break_time)[:n], ref.break_time, rtol=0, atol=1e-8)
    for name in ("sigma_max", "eps_max", "E_s", "E_r"):
        assert float(getattr(res, name)) == pytest.approx(getattr(ref, name), rel=1e-10), name
    energies = np.asarray(res.break_energy)[:n]
    assert float(res.E_r) == pytest.approx(energies.sum(), rel=1e-13)
    assert np.isnan(np.asarray(res.break_energy)[n:]).all()
    spring_energy = 0.5 * k[ref.break_spring] * (ref.break_tension / k[ref.break_spring]) ** 2
    assert np.allclose(energies, spring_energy, rtol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)  # the JAX loop's E_s equals the C engine's: test_fracture
def test_E_s_is_the_work_of_the_walls(small, references, backend):
    """Energy balance: the walls' work goes into elastic energy, into the springs cut and into
    viscous drag, E_s = U_end + E_r + D. U_end is computed here from the engine's final
    positions and alive springs, D from the independent model's run (the same trajectory). The
    balance holds to the time step's error (~1e-5 here); integrating sigma d(eps) by the
    rectangle rule instead of the trapezoid is off by ~1e-4."""
    k, ref = references["force"]
    assert abs(ref.W - (ref.U_end + ref.E_r + ref.D)) < 2e-5 * ref.W  # the model itself balances
    assert abs(ref.E_s - ref.W) < 3e-6 * ref.W  # and its trapezoid E_s is its RK4 wall work
    res = _engine(k, small, "force", backend)
    alive = np.asarray(res.alive)
    U_end = Model(small, k * alive, VS).energy(np.asarray(res.xy_end), k * alive)
    balance = U_end + float(res.E_r) + ref.D
    assert ref.D > 0.5 * balance  # v_s = 2e-2 on 11 x 10: drag is most of the work
    assert abs(float(res.E_s) - balance) < 2e-5 * balance
    assert abs(float(res.E_s) - ref.W) < 3e-6 * ref.W


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_E_s_is_the_trapezoid_of_the_curve_recorded_at_every_step(small, backend):
    """With a curve point at every step (and before and after every cut), H0 W0 times the
    trapezoid of (eps, sigma) over the recorded curve is E_s to rounding."""
    k = disorder(small, 0.2, seed=3)
    d_eps = 2 * VS * 1e-2 / small.W0  # strain per full step
    res = jf.simulate(k, small, vs=VS, backend=backend, record_every=d_eps / 4, max_strain=0.6)
    assert res.status_names() == ["disconnected"]
    eps, sigma = res.curve()
    assert len(eps) > int(res.n_steps)  # every step, plus the points before the cuts
    trapezoid = small.H0 * small.W0 * np.sum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(eps))
    assert float(res.E_s) == pytest.approx(trapezoid, rel=1e-12)


# Scenes where alive springs are compressed past the threshold's magnitude (a rule that cut on
# |s| would cut them): the C x n = 21 x 20 lattice, v_s = 2e-2, dt = 8e-3.
COMPRESSION = {"force": dict(r=0.1, k=50.0, threshold=1.0), "energy": dict(r=0.3, k=10.0, threshold=0.05)}


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
@pytest.mark.parametrize("criterion", list(COMPRESSION))
def test_no_spring_is_cut_in_compression(criterion, backend):
    """The positions at the instant of every cut (a snapshot at each break's strain) give each
    cut spring's criterion quantity: >= the threshold (tension), never its negative, although
    other springs are compressed past it."""
    L = jf.Lattice(21, 20)
    p = COMPRESSION[criterion]
    k = disorder(L, p["r"], k=p["k"], seed=0)
    kw = dict(vs=VS, dt=8e-3, criterion=criterion, threshold=p["threshold"], backend=backend)
    first = jf.simulate(k, L, **kw)
    n = int(first.n_cut)
    at = np.unique(np.asarray(first.break_eps)[:n])
    res = jf.simulate(k, L, snapshot_strains=tuple(at), **kw)
    assert np.array_equal(np.asarray(res.break_spring), np.asarray(first.break_spring))
    assert np.array_equal(np.asarray(res.snap_eps), at)  # each snapshot at the instant of a cut
    model = Model(L, k, VS, threshold=p["threshold"], criterion=criterion)
    xy, alive = np.asarray(res.snap_xy), np.asarray(res.snap_alive)
    s = np.stack([model.quantity(xy[q], model.k) for q in range(len(at))])  # (cuts, springs)
    which = np.searchsorted(at, np.asarray(first.break_eps)[:n])
    s_cut = s[which, np.asarray(first.break_spring)[:n]]
    assert n > 30 and res.status_names() == ["disconnected"]
    # every cut in tension, at the threshold (the linear crossing time misses by < 1% at k = 50)
    assert s_cut.min() > 0.98 * p["threshold"]
    assert (s * alive).min() < -1.05 * p["threshold"]  # while others are compressed past it


def _cut_by_hand(lattice, s_of, alive_of, max_breaks=8, n_cut=0, target_of=0):
    """The JAX loop's cut step (jaxfrac.engine.loop._cut) on one lane of a hand-made state: ``s_of`` and
    ``alive_of`` map canonical spring indices to criterion values (0 elsewhere) and to False
    (True elsewhere; the crack is cut); ``target_of`` the crossing spring (canonical).
    Returns (canonical indices cut, energy released, break buffer overflow)."""
    spec = RunSpec(_step.StepSpec(lattice, jf.RK4()), max_curve=4, max_breaks=max_breaks)
    tab = spec._tables
    s, k = np.zeros(lattice.n_springs), 10.0 * lattice.initial_alive
    for e, v in s_of.items():
        s[e] = v
    for e, a in alive_of.items():
        k[e] = 10.0 * a
    grid = lambda x: lattice.springs_to_grid(x)[..., None]  # noqa: E731
    g2c = tab["grid_to_canon"]
    target = int(np.flatnonzero(g2c == target_of)[0])
    one = lambda x, dt=float: jnp.asarray([x], dt)  # noqa: E731
    out = _simulate._cut(spec, jnp.asarray(grid(s)), jnp.asarray(grid(k)), jnp.asarray(tab["parent"][:, None]),
                         jnp.asarray(tab["rank"][:, None]), one(target, jnp.int32), one(True, bool), one(1.0),
                         one(n_cut, jnp.int32), jnp.full((len(jf.engine.contract.BREAK_ROWS), max_breaks, 1), jnp.nan),
                         jnp.full((max_breaks, 1), -1, jnp.int32), one(0.5), one(0.01), one(0.2))
    k_new = lattice.grid_to_springs(np.asarray(out.k)[..., 0])
    return set(np.flatnonzero((k > 0) & (k_new == 0)).tolist()), float(out.released[0]), bool(out.overflow[0])


def test_a_compressed_spring_is_never_cut(small):
    """At a crossing instant the cut takes the crossing spring (a linear redo leaves it just
    below the threshold) and every alive spring above the threshold in tension, never one
    compressed past it, nor a spring already cut; E_r gains s^2 / 2k for each (force rule).
    (The whole-run test below has its pure-JAX case in the slow suite; this is that rule of the
    JAX loop's cut step on its own.)"""
    inner = np.flatnonzero(small.initial_alive & (small.wall_springs == 0))
    target, stretched, compressed, dead = (int(inner[i]) for i in (10, 40, 70, 100))
    cut, released, _ = _cut_by_hand(small, {target: 0.999, stretched: 1.5, compressed: -2.0, dead: 3.0},
                                    {dead: False}, target_of=target)
    assert cut == {target, stretched}
    assert released == pytest.approx((0.999**2 + 1.5**2) / (2 * 10.0), rel=1e-14)


def test_a_break_buffer_that_just_fits_is_not_overfull(small):
    """The break buffer overflows when the cuts of an instant do not fit in what is left of it,
    not when they fill it exactly (a run whose buffer just fits ends as without a limit)."""
    inner = np.flatnonzero(small.initial_alive & (small.wall_springs == 0))
    a, b = int(inner[10]), int(inner[40])
    for n_cut, overfull in ((1, False), (2, True)):
        cut, _, overflow = _cut_by_hand(small, {a: 0.999, b: 1.5}, {}, max_breaks=3, n_cut=n_cut, target_of=a)
        assert cut == {a, b} and overflow == overfull, (n_cut, overflow)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_tie_in_the_trial_step_reports_the_lowest_index(backend):
    """The trial step of the exact-tie scene below (uniform lattice at rest, pulled; energy rule):
    the springs that tie for the largest s tie for the earliest crossing time, and the step
    reports the lowest index of them as its first crossing (MODEL.md), on either backend. (The
    whole-run test below has its pure-JAX case in the slow suite; this one step is cheap.)"""
    L = jf.Lattice(21, 20)
    k = np.full(L.n_springs, 10.0)
    kw = dict(criterion="energy", threshold=1e-10, backend=backend, max_breaks=4)
    lattice, opts, solver, be, dtype, k_max, spec, rec = _prepare.prepare(k, L, False, kw)
    B = _options.lanes_for(1, be)
    par = _options.lane_params(opts, B, dtype)
    on = np.ones(B, bool)
    st = init_lanes(spec, rec, par, _prepare.grid_lanes(L, k[None], B, dtype), on)
    trial = _step.trial_step(spec.step, st.u, st.v, st.k, par.dt, par.vs, par.threshold, on)
    s1 = L.grid_to_springs(np.asarray(_step.evaluate(spec.step, trial.u, st.k, par.vs, on).s)[..., 0])
    tied = np.flatnonzero(s1 == s1.max())
    assert len(tied) >= 2 and int(np.asarray(trial.n_cross)[0]) >= len(tied)
    assert int(spec._tables["grid_to_canon"][int(np.asarray(trial.arg)[0])]) == tied[0]


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
def test_an_exact_tie_goes_to_the_lowest_index(backend):
    """A uniform lattice at rest, pulled: in the first step, springs at the walls in the same
    local situation (displacements from rest, same neighbourhood) see the same arithmetic, so
    the most stretched of them tie exactly (checked here on the engine's own trial step). With
    the energy criterion (s grows as t^2, so the linear crossing time falls a little early) the
    redone step leaves the tied partners just below threshold: only the target is cut, and it
    must be the lowest index of the tie (MODEL.md)."""
    L = jf.Lattice(21, 20)
    k = np.full(L.n_springs, 10.0)
    thr = 1e-10  # ~1/4 of the energy a wall spring reaches in the first step
    kw = dict(criterion="energy", threshold=thr, backend=backend, max_breaks=4)
    lattice, opts, solver, be, dtype, k_max, spec, rec = _prepare.prepare(k, L, False, kw)
    B = _options.lanes_for(1, be)
    par = _options.lane_params(opts, B, dtype)
    on = np.ones(B, bool)
    st = init_lanes(spec, rec, par, _prepare.grid_lanes(L, k[None], B, dtype), on)  # at rest, crack cut
    trial = _step.trial_step(spec.step, st.u, st.v, st.k, par.dt, par.vs, par.threshold, on)
    s1 = L.grid_to_springs(np.asarray(_step.evaluate(spec.step, trial.u, st.k, par.vs, on).s)[..., 0])
    tied = np.flatnonzero(s1 == s1.max())
    assert s1.max() > thr and len(tied) >= 2  # an exact tie, by construction
    res = jf.simulate(k, L, check=False, **kw)  # stops when the break buffer overflows
    t = np.asarray(res.break_time)
    assert int(np.asarray(res.break_spring)[0]) == tied[0]
    assert t[0] < opts.dt  # cut within the first step
    # the partners were not cut at the same instant: the order is the rule's, not the bookkeeping's
    assert t[1] > t[0]


@pytest.mark.parametrize("backend", BACKENDS_XLA_SLOW)
@pytest.mark.parametrize("criterion,r,vs,seed,more_cuts", [
    ("force", 0.2, VS, 5, False), ("energy", 0.2, VS, 5, False),
    ("force", 0.5, 5e-2, 3, True), ("energy", 0.5, 5e-2, 3, True)])
def test_the_run_stops_at_the_cut_that_disconnects_the_walls(small, criterion, r, vs, seed, more_cuts, backend):
    """Graph connectivity (scipy.sparse.csgraph, not the engines' dual forest) of the alive
    springs: the walls are connected after every cut instant but the last, and disconnected
    after it; the final alive mask is the initial one less the recorded cuts. In the faster
    scenes springs go on breaking after the disconnection (the independent model, run on,
    shows it), so a run that stopped one cut late would show here, not only in its status."""
    thr = SCENES[criterion][0]
    k = disorder(small, r, seed=seed)
    res = jf.simulate(k, small, vs=vs, criterion=criterion, threshold=thr, backend=backend)
    n = int(res.n_cut)
    cut, t = np.asarray(res.break_spring)[:n], np.asarray(res.break_time)[:n]
    model = Model(small, k, VS)
    alive = small.initial_alive.copy()
    assert model.connected(alive * k)
    instants = np.unique(t)
    for i, when in enumerate(instants):
        alive[cut[t == when]] = False
        assert model.connected(alive * k) == (i < len(instants) - 1), (i, len(instants))
    assert np.array_equal(np.asarray(res.alive), alive)
    assert res.status_names() == ["disconnected"]
    if more_cuts:
        on = Model(small, k, vs, threshold=thr, criterion=criterion).run(max_strain=1.0, cuts_after=1)
        assert len(on.break_spring) > int(res.n_cut)
        assert np.array_equal(on.break_spring[: int(res.n_cut)], np.asarray(res.break_spring)[: int(res.n_cut)])
