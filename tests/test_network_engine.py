"""Spring networks on the pure-JAX engine (issue 24 item 5): the engine against the independent
NumPy reference on edge lists (tests/reference_model.py, with per-spring rest lengths and
thresholds), the paper's lattice run as a network, the invariances a network must respect, the
planar face table against breadth-first connectivity, and the refusals.

Networks of about 8 x 8 particles at v_s = 2e-2 (each run a few thousand RK4 steps). A
network's arrays are traced data of the compiled loop, so the networks of one padded shape (the
90-degree lattice, mirrored, relabelled, translated) share one compilation.
"""

import equinox as eqx
import jax
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.network_io import load_network, save_network
from jaxfrac.physics import connectivity as C
from jaxfrac.physics import geometry as G
from jaxfrac.physics import network as N

from reference_model import Model

VS = 2e-2


def _k(net, r=0.3, seed=0):
    soft = jf.draw_soft(jax.random.PRNGKey(seed), net, r)
    return np.asarray(jf.spring_constants(soft, 10.0, 1.0))


def _run(k, net, **kw):
    return jf.simulate(k, net, vs=VS, solver="rk4", backend="xla", **kw)


def _cuts(res):
    b = np.asarray(res.break_spring)
    return b[b >= 0]


def _close(a, b, rtol):
    a, b = float(a), float(b)
    assert abs(a - b) <= rtol * abs(b), (a, b, abs(a - b) / abs(b))


@pytest.fixture(scope="module")
def t90():
    return N.triangular(8, 8, 90)


@pytest.fixture(scope="module")
def t90_run(t90):
    k = _k(t90)
    return k, _run(k, t90)


@pytest.fixture(scope="module")
def random_from_file(tmp_path_factory):
    """A random network with per-spring thresholds (uniform in [0.8, 1.2]), written to a file
    and read back; its rest lengths are its initial distances (not 1)."""
    net = N.random(8, 8, seed=5)
    thr = np.random.default_rng(5).uniform(0.8, 1.2, net.n_springs)
    net = eqx.tree_at(lambda q: q.threshold, net, thr, is_leaf=lambda x: x is None)
    path = save_network(tmp_path_factory.mktemp("net") / "random.npz", net)
    return load_network(path)


# ------------------------------------------------------------------ the reference
def _against_reference(net, k, res):
    ref = Model(net, k, VS).run()
    assert res.status_names() == ["disconnected"] and ref.disconnected
    np.testing.assert_array_equal(_cuts(res), ref.break_spring)
    np.testing.assert_allclose(np.asarray(res.break_time)[: len(ref.break_time)], ref.break_time, rtol=1e-8)
    for name in ("sigma_max", "E_s", "E_r"):
        _close(getattr(res, name), getattr(ref, name), 1e-8)


def test_triangular90_matches_the_reference(t90, t90_run):
    """The 90-degree lattice: the same springs cut in the same order at the same times as the
    NumPy reference, sigma_max, E_s and E_r within 1e-8 (every spring has a component along the
    load: its walls are zigzags)."""
    k, res = t90_run
    assert int(res.n_cut) > 10
    _against_reference(t90, k, res)


@pytest.fixture(scope="module")
def random_run(random_from_file):
    k = _k(random_from_file, seed=2)
    return k, _run(k, random_from_file)


def test_random_network_from_a_file_matches_the_reference(random_from_file, random_run):
    """A random (Delaunay) network read from a file, with rest lengths != 1 and its own
    per-spring thresholds: the reference's cuts, order and observables within 1e-8."""
    net = random_from_file
    assert net.threshold is not None and np.ptp(np.asarray(net.rest_length)) > 0.3
    k, res = random_run
    assert int(res.n_cut) > 10
    _against_reference(net, k, res)


def test_the_padding_changes_nothing(random_from_file, random_run):
    """The engines' padded layout (padding particles in no wall and moved by nothing, padding
    springs with k = 0 and no faces, the adaptive norm over the network's own particles): with
    the adaptive RKC (rtol 1e-6, whose steps follow the norm), the network run at its own size (pad=False) cuts the same springs in
    the same order, with sigma_max, E_s, E_r and the end positions equal to 1e-12 (the sums'
    order differs, nothing else)."""
    k, _ = random_run
    g = G.as_geometry(random_from_file)
    assert g.particle_shape[0] > g.n_particles and g.spring_shape[0] > g.n_springs  # padded, or this shows nothing
    run = lambda net: jf.simulate(k, net, vs=VS, backend="xla", solver="rkc", rtol=1e-6)  # noqa: E731  (adaptive)
    res, own = run(g), run(G.NetworkGeometry(random_from_file, pad=False))
    np.testing.assert_array_equal(_cuts(own), _cuts(res))
    for name in ("sigma_max", "E_s", "E_r"):
        _close(getattr(own, name), getattr(res, name), 1e-12)
    np.testing.assert_allclose(np.asarray(own.xy_end), np.asarray(res.xy_end), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_the_network_threshold_and_multipliers_combine(random_from_file):
    """thresholds= multiplies the network's own thresholds: every multiplier 2 gives the run of
    the network whose own thresholds are doubled (the first 3000 steps)."""
    net = random_from_file
    k = _k(net, seed=2)
    two = eqx.tree_at(lambda q: q.threshold, net, 2.0 * np.asarray(net.threshold))
    a = _run(k, net, thresholds=np.full(net.n_springs, 2.0), max_steps=3000, check=False)
    b = _run(k, two, max_steps=3000, check=False)
    np.testing.assert_array_equal(_cuts(a), _cuts(b))
    _close(a.sigma_max, b.sigma_max, 1e-12)


def test_the_edge_evaluation_equals_the_network_observables(random_from_file):
    """The engine's edge-list evaluation (forces.edge_eval) at a random deformation, every wall
    particle moved on its own, against jaxfrac.physics.network's observables (an independent
    statement of the same definitions): the wall stress (a wall's own springs, stretched here,
    left out), the energy, the tensions, the forces on the free particles; and each wall
    model's constraint (x at -/+ v_s; y free: the mean vertical force, clamped, compressible).
    In the engines' padded layout: the padding particles stay put and the padding springs
    carry nothing."""
    from jaxfrac.physics import forces

    net = random_from_file
    g = G.as_geometry(net)
    assert g.spring_shape[0] > g.n_springs and g.particle_shape[0] > g.n_particles  # padded here
    k = _k(net, seed=2) * np.asarray(net.initial_alive)
    u = 0.05 * np.random.default_rng(3).standard_normal((net.n_particles, 2))
    u_grid = np.zeros((2,) + g.particle_shape)  # (2, P_g), 0 on the padding
    u_grid[:, :net.n_particles] = u.T
    for walls in ("free", "clamped", "compressible"):
        ev = forces.edge_eval(jax.numpy.asarray(u_grid), g.springs_to_grid(k), 0.01, network=g, walls=walls)
        np.testing.assert_allclose(np.asarray(ev.sigma), np.asarray(N.wall_stress(net, u, k)), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(float(ev.energy), float(N.elastic_energy(net, u, k)), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g.grid_to_springs(ev.s)), np.asarray(N.tensions(net, u, k)),
                                   rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(np.asarray(ev.s)[g.n_springs:], 0.0)
        np.testing.assert_array_equal(np.asarray(ev.velocity)[:, g.n_particles:], 0.0)
        F = np.asarray(N.forces(net, u, k))
        v = np.asarray(g.grid_to_particles(ev.velocity))
        wall = np.asarray(net.wall)
        np.testing.assert_allclose(v[wall == 0], F[wall == 0], rtol=1e-12, atol=1e-14)
        for side in (-1, 1):
            m = wall == side
            np.testing.assert_array_equal(v[m, 0], side * 0.01)
            want = {"free": F[m, 1].mean(), "clamped": 0.0, "compressible": F[m, 1]}[walls]
            np.testing.assert_allclose(v[m, 1], want, rtol=1e-12, atol=1e-14)


# ------------------------------------------------------------ the lattice as a network
def test_the_lattice_as_a_network_is_the_lattice_run():
    """from_lattice(Lattice(9, 8)) on the edge-list engine against the lattice itself (its
    grid stencil): the same cuts in the same order, sigma_max, E_s and E_r to 1e-10."""
    L = jf.Lattice(9, 8)
    k = _k(L, seed=1)
    lat = jf.simulate(k, L, vs=VS, solver="rk4")
    net = _run(k, N.from_lattice(L))
    np.testing.assert_array_equal(_cuts(net), _cuts(lat))
    for name in ("sigma_max", "E_s", "E_r", "eps_max"):
        _close(getattr(net, name), getattr(lat, name), 1e-10)
    np.testing.assert_allclose(np.asarray(net.xy_end), np.asarray(lat.xy_end), atol=1e-9)


# ------------------------------------------------------------------ invariances
def _mirrored(net):
    xy = np.asarray(net.xy).copy()
    xy[:, 0] = xy[:, 0].max() - xy[:, 0]
    return N.Network(xy, net.springs, -np.asarray(net.wall), net.rest_length, net.crack, net.threshold,
                     net.H0, net.W0)


def test_a_mirrored_network_runs_the_same(t90, t90_run):
    """Mirrored left-right (x -> x_max - x, the walls swapped): the same cuts in the same order
    (springs keep their numbers), the same sigma_max, E_s, E_r; the wall stresses swap."""
    from jaxfrac.run.simulate import _run_lanes

    k, res = t90_run
    programs = _run_lanes.jitted._cache_size()
    m = _run(k, _mirrored(t90))
    # a network of the same padded shape runs the program compiled for the first (its arrays are traced)
    assert _run_lanes.jitted._cache_size() == programs
    np.testing.assert_array_equal(_cuts(m), _cuts(res))
    for name in ("sigma_max", "E_s", "E_r"):
        _close(getattr(m, name), getattr(res, name), 1e-9)
    n = int(res.n_curve)
    np.testing.assert_allclose(np.asarray(m.curve_sigma_left)[:n], np.asarray(res.curve_sigma_right)[:n], atol=1e-9)


def test_relabelled_particles_and_springs_run_the_same(t90, t90_run):
    """Particles and springs renumbered (and some springs' ends swapped): the same run, the
    cuts mapped by the labels."""
    k, res = t90_run
    rng = np.random.default_rng(0)
    P, S = t90.n_particles, t90.n_springs
    pnew = rng.permutation(P)  # old particle a -> pnew[a]
    snew = rng.permutation(S)  # old spring s -> snew[s]
    flip = rng.random(S) < 0.5
    xy = np.empty((P, 2))
    xy[pnew] = np.asarray(t90.xy)
    wall = np.empty(P, int)
    wall[pnew] = np.asarray(t90.wall)
    ij = pnew[np.asarray(t90.springs)]
    ij[flip] = ij[flip][:, ::-1]
    springs = np.empty_like(ij)
    springs[snew] = ij
    perm = lambda a: np.asarray(a)[np.argsort(snew)]  # noqa: E731  (new order)
    net = N.Network(xy, springs, wall, perm(t90.rest_length), perm(t90.crack), None, t90.H0, t90.W0)
    r = _run(perm(k), net)
    np.testing.assert_array_equal(_cuts(r), snew[_cuts(res)])
    for name in ("sigma_max", "E_s", "E_r"):
        _close(getattr(r, name), getattr(res, name), 1e-9)
    np.testing.assert_allclose(np.asarray(r.xy_end)[pnew], np.asarray(res.xy_end), atol=1e-9)


@pytest.mark.slow
def test_a_network_translated_in_y_runs_the_same(t90, t90_run):
    """Every particle moved up by 7.3 (H0, W0 and the crack move with it): the same run."""
    k, res = t90_run
    xy = np.asarray(t90.xy) + np.array([0.0, 7.3])
    r = _run(k, N.Network(xy, t90.springs, t90.wall, t90.rest_length, t90.crack))
    np.testing.assert_array_equal(_cuts(r), _cuts(res))
    for name in ("sigma_max", "E_s", "E_r"):
        _close(getattr(r, name), getattr(res, name), 1e-9)


# ------------------------------------------------------------------ connectivity
def _bfs_disconnected(net, alive):
    return not N.walls_connected(net, alive)


@pytest.mark.parametrize("name", ["triangular", "triangular90", "random"])
def test_the_face_table_says_what_breadth_first_search_says(name):
    """Random cut sequences on three networks: after every cut, TOP and BOTTOM joined in the
    dual forest exactly when no path of alive springs joins the walls (the network's BFS)."""
    net = N.build(name, 9, 8, seed=1)
    g = G.NetworkGeometry(net)
    rng = np.random.default_rng(1)
    disconnected_at = []
    for _ in range(4):
        parent = np.arange(g.n_faces + 2)
        rank = np.zeros_like(parent)
        alive = np.asarray(net.initial_alive).copy()
        for e in np.asarray(net.crack_springs):
            C.host_union(parent, rank, *g.spring_faces[e])
        for e in rng.permutation(np.flatnonzero(alive)):
            alive[e] = False
            C.host_union(parent, rank, *g.spring_faces[e])
            dual = C.host_find(parent, g.n_faces) == C.host_find(parent, g.n_faces + 1)
            assert dual == _bfs_disconnected(net, alive)
            if dual:
                disconnected_at.append(int((~alive).sum()))
                break
    assert len(disconnected_at) == 4


def test_a_crossing_network_is_refused():
    """Two springs that cross (a non-planar embedding) are refused in one line."""
    xy = np.array([[0, 0], [0, 1], [1, 0], [1, 1], [2, 0], [2, 1]], float)
    springs = np.array([[0, 1], [0, 2], [1, 3], [2, 3], [0, 3], [1, 2], [2, 4], [3, 5], [4, 5], [3, 4]])
    net = N.Network(xy, springs, np.array([-1, -1, 0, 0, 1, 1]))
    with pytest.raises(jf.InputError, match="not planar"):
        jf.simulate(np.ones(len(springs)), net, vs=VS)


def test_the_c_engine_refuses_a_network(t90, random_from_file):
    k = _k(t90)
    with pytest.raises(jf.InputError, match="backend='xla'"):
        jf.simulate(k, t90, vs=VS, backend="ffi")
    with pytest.raises(jf.InputError, match="own per-spring thresholds"):  # diffrax: not a network's thresholds
        jf.simulate(_k(random_from_file), random_from_file, vs=VS, solver="tsit5")


@pytest.mark.slow  # by default: the same check on the paper's lattice (test_methods), the network's run here
def test_diffrax_between_break_events_agrees_with_the_engine_on_a_network(t90, t90_run):
    """diffrax's Tsit5 (rtol 1e-10, break events by its root find: an independent integrator
    and crossing rule) on the 90-degree lattice against the pure-JAX engine's RK4 (dt = 0.01,
    the paper's linear crossing): the same cuts in the same order, sigma_max and eps_max to
    1e-7, E_s and E_r to 2e-5 (the RK4 run's linear crossings)."""
    k, ref = t90_run
    r = jf.simulate(k, t90, vs=VS, solver=jf.Tsit5(rtol=1e-10))
    np.testing.assert_array_equal(_cuts(r), _cuts(ref))
    for q, tol in (("sigma_max", 1e-7), ("eps_max", 1e-7), ("E_s", 2e-5), ("E_r", 2e-5)):
        _close(getattr(r, q), getattr(ref, q), tol)


def test_the_spectral_bound_holds_on_a_network(random_from_file):
    """The network's bound rho >= lambda_max of the linearised dynamics (dense, at rest, every
    wall constraint off), and the lattice keeps its factor 6 exactly."""
    net = random_from_file
    g = G.as_geometry(net)
    k = _k(net, seed=2)
    xy, ij = np.asarray(net.xy), np.asarray(net.springs)
    P = len(xy)
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    e = d / np.linalg.norm(d, axis=1)[:, None]
    K = np.zeros((2 * P, 2 * P))
    for (a, b), kk, ee in zip(ij, k, e):
        blk = kk * np.outer(ee, ee)
        for p, q, sgn in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            K[2 * p:2 * p + 2, 2 * q:2 * q + 2] += sgn * blk
    lam = np.linalg.eigvalsh(K)[-1]
    lam1 = G.spectral_factors(xy, ij)[0]
    assert lam <= g.spectral_bound(k.max(), 0.0) == pytest.approx(G.SPECTRAL_MARGIN * lam1 * k.max())
    assert jf.Lattice(11, 10).spectral_bound(10.0, 1.0) == 6.0 * 11.0


# ------------------------------------------------------------------ entry points
@pytest.mark.slow
def test_run_ensemble_on_a_network_resumes_from_its_checkpoint(t90, t90_run, tmp_path):
    """run_ensemble on a network: its samples are simulate's, and a run stopped after its first
    chunk and resumed from the checkpoint returns the uninterrupted run to the bit."""
    from jaxfrac.run.ensemble import EnsembleInterrupted

    k, res = t90_run
    ks = np.stack([k, _k(t90, seed=4)])
    whole = jf.run_ensemble(ks, t90, vs=VS, solver="rk4", lanes=2)
    np.testing.assert_array_equal(np.asarray(whole.break_spring)[0], np.asarray(res.break_spring))
    ck = tmp_path / "net.ckpt"
    calls = [0]

    def stop():
        calls[0] += 1
        return calls[0] >= 2

    with pytest.raises(EnsembleInterrupted):
        jf.run_ensemble(ks, t90, vs=VS, solver="rk4", lanes=2, checkpoint=ck, stop=stop, chunk_seconds=0.01)
    assert ck.exists()
    again = jf.run_ensemble(ks, t90, vs=VS, solver="rk4", lanes=2, checkpoint=ck)
    for name in ("sigma_max", "E_s", "E_r", "n_cut", "break_spring", "curve_eps", "xy_end"):
        np.testing.assert_array_equal(np.asarray(getattr(again, name)), np.asarray(getattr(whole, name)))


@pytest.mark.slow
@pytest.mark.parametrize("walls", ["free", "clamped", "compressible"])
def test_the_recommended_method_follows_rk4_on_a_network(random_from_file, walls):
    """The adaptive method (jf.RECOMMENDED) on a random network: the paper's cuts in the same
    order, sigma_max within 1e-4, for every wall model; and RK4 cuts the reference's springs in
    its order under that wall model."""
    net = random_from_file
    k = _k(net, seed=2)
    a = jf.simulate(k, net, vs=VS, walls=walls, **jf.RECOMMENDED)
    b = _run(k, net, walls=walls)
    np.testing.assert_array_equal(_cuts(a), _cuts(b))
    _close(a.sigma_max, b.sigma_max, 1e-4)
    ref = Model(net, k, VS, walls=walls).run()
    np.testing.assert_array_equal(_cuts(b), ref.break_spring)


def test_jaxfrac_run_on_a_network_file_writes_the_network(t90, t90_run, tmp_path):
    """``jaxfrac run --network FILE --k-file K``: the samples of simulate (springs named in the
    file's order), the results file carries the network (read back as a Network), ``jaxfrac
    plot`` draws it; ``--backend ffi`` is refused in one line."""
    from jaxfrac import cli, io

    k, res = t90_run
    net_file = save_network(tmp_path / "t90.h5", t90)
    np.save(tmp_path / "k.npy", k[None])
    out = tmp_path / "run.h5"
    flags = ["run", "--network", str(net_file), "--k-file", str(tmp_path / "k.npy"), "--solver", "rk4",
             "--vs", str(VS), "--out", str(out), "--quiet", "--no-plot"]
    assert cli.main(flags) == 0
    rf = io.read_results(out)
    assert rf.attrs["geometry"] == "network"
    np.testing.assert_array_equal(rf["break_spring"][0][: int(res.n_cut)], _cuts(res))
    assert float(rf["sigma_max"][0]) == float(res.sigma_max)
    back = rf.lattice
    for name in ("xy", "springs", "wall", "rest_length", "crack"):
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), np.asarray(getattr(t90, name)))
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="backend='xla'"):
        cli.main(flags[:-4] + ["--backend", "ffi", "--out", str(tmp_path / "b.h5"), "--quiet"])


@pytest.mark.slow
def test_forward_tangents_on_a_network(t90, t90_run):
    """d sigma_max / d v_s through a whole network run, breaks included: jax.jvp of simulate
    against a central difference (the cut order unchanged over +-1e-7 v_s), and run_ensemble's
    tangents against jax.jvp."""
    k, res = t90_run
    f = lambda vs: jf.simulate(jax.numpy.asarray(k), t90, vs=vs, solver="rk4", backend="xla")  # noqa: E731
    _, d = jax.jvp(lambda vs: f(vs).sigma_max, (VS,), (1.0,))
    h = 1e-7 * VS
    hi, lo = f(VS + h), f(VS - h)
    np.testing.assert_array_equal(_cuts(hi), _cuts(lo))
    _close(d, (float(hi.sigma_max) - float(lo.sigma_max)) / (2 * h), 1e-4)
    _, sens = jf.run_ensemble(k[None], t90, vs=VS, solver="rk4", tangents={"vs": jf.Tangent(vs=1.0)})
    _close(sens["vs"]["sigma_max"][0], d, 1e-10)


def test_each_samples_network_seed_comes_from_its_key():
    """--network-per-sample's seeds: reproducible, distinct per sample, a function of (seed,
    sample) only, and drawn from a stream of their own (a change of NETWORK_STREAM moves them)."""
    from jaxfrac.physics import disorder

    seeds = [disorder.network_seed(7, i) for i in range(12)]
    assert seeds == [disorder.network_seed(7, i) for i in range(12)] and len(set(seeds)) == 12
    assert seeds != [disorder.network_seed(8, i) for i in range(12)]
    assert all(0 <= s < 2**31 for s in seeds)
    key = jax.random.fold_in(jax.random.PRNGKey(7), 3)
    assert int(jax.random.randint(jax.random.fold_in(key, disorder.THRESHOLD_STREAM), (), 0, 2**31 - 1)) != seeds[3]


@pytest.mark.slow  # two networks, two compilations, and a third run to compare with
def test_jaxfrac_run_network_per_sample_runs_each_sample_on_its_own_network(tmp_path):
    """``jaxfrac run --network random --network-per-sample``: sample i's file holds the random
    network of seed network_seed(seed, i) and sample i's disorder, and equals run_ensemble of
    that sample on that network (padded, as the command pads every sample's, to the samples'
    common shape) to the bit; the networks differ; a rerun skips both files."""
    from jaxfrac import cli, io
    from jaxfrac.physics import disorder

    out = tmp_path / "run.h5"
    flags = ["run", "--network", "random", "--network-per-sample", "--cols", "8", "--rows", "7", "--samples", "2",
             "--seed", "3", "--r", "0.2", "--vs", str(VS), "--solver", "rk4", "--out", str(out), "--quiet", "--no-plot"]
    assert cli.main(flags) == 0
    files = [io.read_results(tmp_path / f"run_s{i}.h5") for i in range(2)]
    nets = [G.as_geometry(N.random(8, 7, seed=disorder.network_seed(3, i))) for i in range(2)]
    assert nets[0] != nets[1] and [f.attrs["network_seed"] for f in files] == [disorder.network_seed(3, i) for i in range(2)]
    k1 = jf.ensemble_spring_constants(3, nets[1], 0.2, 10.0, 1, start=1)
    np.testing.assert_array_equal(files[1]["k_springs"], k1)
    padded = G.NetworkGeometry(nets[1].network, pad=G.common_padding(nets))
    want = jf.run_ensemble(k1, padded, vs=VS, solver="rk4", progress=False)
    for name in ("sigma_max", "E_s"):
        np.testing.assert_array_equal(files[1][name], np.asarray(getattr(want, name)), err_msg=name)
    got_cuts, want_cuts = np.asarray(files[1]["break_spring"][0]), np.asarray(want.break_spring[0])
    np.testing.assert_array_equal(got_cuts[got_cuts >= 0], want_cuts[want_cuts >= 0])
    assert len(files[1]["alive"][0]) == nets[1].n_springs
    assert cli.main(flags) == 0  # both files exist: nothing runs
