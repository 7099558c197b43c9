"""Networks as data (issue 24, items 1-3): the builders, the observables for any network, the
files, and the refusal of bad networks.

The physics checks: the 0-degree builder is the paper's lattice (every table, the crack
included); the network observables equal the grid formulation the engines use; F = -dU/du;
an affine stretch of the 90-degree lattice gives the analytic stress of its springs; and the
linear (static) response of the 0- and 90-degree lattices extrapolates to the same modulus,
2k/sqrt(3), with the finite-size deviations quantified.
"""

import math

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from scipy.spatial import cKDTree

import jaxfrac as jf
from jaxfrac import cli, network_io
from jaxfrac.physics import criteria, forces
from jaxfrac.physics import network as nw

FIELDS = ("xy", "springs", "wall", "rest_length", "crack")


def _displaced(net, rng, amp=0.05, rigid_walls=False):
    u = rng.normal(0.0, amp, (net.n_particles, 2))
    if rigid_walls:  # every particle of a wall shares its x displacement (rigid walls)
        for side in (-1, 1):
            u[np.asarray(net.wall) == side, 0] = rng.normal(0.0, amp)
    return u


def _disorder(n_springs, rng, k=10.0, r=0.3):
    return np.where(rng.random(n_springs) < r, 1.0, k)


# ----------------------------------------------------------------------- the paper's lattice
@pytest.mark.parametrize("shape", [(51, 50), (11, 10), (12, 7), (6, 4), (101, 100)])
def test_triangular0_is_the_paper_lattice(shape):
    L = jf.Lattice(*shape)
    a, b = nw.triangular(*shape), nw.from_lattice(L)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.H0 == b.H0 == L.H0 and a.W0 == b.W0 == L.W0
    assert a.threshold is None
    # the crack rule of any network (springs crossing a vertical segment from the top edge)
    # picks exactly the paper's round(0.4 n) highest diagonals of strip C//2 - 2
    assert np.array_equal(a.crack_springs, L.crack_springs)
    # the defaults of a Network (extent in y, walls' mean-x distance) are the paper's H0, W0
    plain = nw.Network(a.xy, a.springs, a.wall)
    assert plain.H0 == L.H0 and plain.W0 == pytest.approx(L.W0, abs=1e-12)
    assert np.allclose(plain.rest_length, 1.0, atol=1e-14)


@pytest.mark.parametrize("crack_length", [0, 1, 7, 18])
def test_crack_depth_reproduces_other_crack_lengths(crack_length):
    L = jf.Lattice(11, 10, crack_length=crack_length)
    net = nw.triangular(11, 10, crack_depth=crack_length / 2)
    assert np.array_equal(net.crack, nw.from_lattice(L).crack)
    assert not nw.triangular(11, 10, crack=False).crack.any()


def test_default_sizes():
    t0, t90 = nw.triangular(), nw.triangular(angle=90)
    assert (t0.n_particles, t0.n_springs, int(t0.crack.sum())) == (2525, 7374, 20)
    rows = (np.asarray(t90.wall) == -1).sum()
    assert rows == 58 and t90.n_particles == 29 * 45 + 29 * 44
    assert t90.H0 == pytest.approx(57 * math.sqrt(3) / 2) and t90.W0 == pytest.approx(43.5)
    assert abs(t90.W0 - t0.W0) < 0.5 and abs(t90.H0 - t0.H0) < 0.5  # "the same size"


# ----------------------------------------------------------------------- the 90-degree lattice
def test_triangular90_geometry():
    net = nw.triangular(21, 20, 90)
    xy, ij, wall = np.asarray(net.xy), np.asarray(net.springs), np.asarray(net.wall)
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-13)
    # every pair at unit distance is a spring, and only those
    pairs = cKDTree(xy).query_pairs(1.0 + 1e-9, output_type="ndarray")
    assert {tuple(p) for p in np.sort(pairs, 1)} == {tuple(p) for p in np.sort(ij, 1)}
    angle = np.round(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180, 6)
    assert set(angle) == {0.0, 60.0, 120.0}  # no vertical springs: every spring has an x part
    rows = np.unique(np.round(xy[:, 1], 9))
    assert np.allclose(np.diff(rows), math.sqrt(3) / 2)
    horizontal = angle == 0
    assert np.allclose(d[horizontal, 1], 0) and (d[horizontal, 0] > 0).all()
    for y in rows:  # walls: the first and last particle of every row
        row = np.flatnonzero(np.isclose(xy[:, 1], y))
        x = xy[row, 0]
        assert wall[row[np.argmin(x)]] == -1 and wall[row[np.argmax(x)]] == 1
        assert (wall[row] != 0).sum() == 2
    nw.check(net)
    # the crack: springs crossing x = middle + 1/4 from the top edge down to the paper's depth
    cut = net.crack_springs
    assert len(cut) > 0
    mid = 0.5 * (xy[ij[cut, 0]] + xy[ij[cut, 1]])
    assert mid[:, 1].min() > xy[:, 1].max() - nw.paper_crack_depth(20) - 0.5
    xc = 0.5 * (xy[wall == -1, 0].mean() + xy[wall == 1, 0].mean()) + 0.25
    assert ((xy[ij[cut, 0], 0] - xc) * (xy[ij[cut, 1], 0] - xc) < 0).all()


def test_crack_segment_through_a_particle_is_refused():
    with pytest.raises(jf.InputError, match="passes through particle"):
        nw.triangular(21, 20, 90, crack_x=9.0)


# ----------------------------------------------------------------------- observables
@pytest.mark.parametrize("shape,seed", [((11, 10), 0), ((12, 7), 3),
                                        pytest.param((51, 50), 2, marks=pytest.mark.slow)])
def test_observables_equal_the_grid_formulation(shape, seed):
    """Wall stress, energy, forces and tensions of the network functions against
    forces.grid_eval (what the engines compute) on random displaced states with disorder."""
    L = jf.Lattice(*shape)
    net = nw.triangular(*shape)
    rng = np.random.default_rng(seed)
    u = _displaced(net, rng)
    k = _disorder(net.n_springs, rng) * L.initial_alive
    ug = jnp.asarray(L.particles_to_grid(L.xy + u) - L.grid_xy)
    ev = forces.grid_eval(ug, jnp.asarray(L.springs_to_grid(k)), 1e-3, lattice=L)
    sigma = nw.wall_stress(net, u, k)
    assert np.allclose(sigma, ev.sigma, rtol=1e-12, atol=1e-14)
    assert float(nw.stress(net, u, k)) == pytest.approx(float(ev.sigma.mean()), rel=1e-12)
    assert float(nw.elastic_energy(net, u, k)) == pytest.approx(float(ev.energy), rel=1e-12)
    # the same with the crack as an alive mask instead of k = 0
    k_all = _disorder(net.n_springs, np.random.default_rng(seed))
    k_all[L.initial_alive] = k[L.initial_alive]
    assert np.allclose(nw.wall_stress(net, u, k_all, net.initial_alive), ev.sigma, rtol=1e-12, atol=1e-14)
    tension = L.grid_to_springs(criteria.quantity("force", L.springs_to_grid(k), np.asarray(forces.spring_lengths(ug, L))))
    assert np.allclose(nw.tensions(net, u, k), tension, rtol=1e-12, atol=1e-13)
    F, _ = forces.edge_forces(jnp.asarray(L.xy + u), jnp.asarray(k), L.spring_ij)
    assert np.allclose(nw.forces(net, u, k), F, rtol=1e-12, atol=1e-12)
    # with rigid walls, forces.edge_wall_stress (its |dx| form, wall verticals included) agrees
    u = _displaced(net, rng, rigid_walls=True)
    assert np.allclose(nw.wall_stress(net, u, k), forces.edge_wall_stress(jnp.asarray(L.xy + u), jnp.asarray(k), L),
                       rtol=1e-12, atol=1e-14)


def test_per_spring_rest_lengths_and_differentiability():
    """F = -dU/du with each spring's own rest length; the stress is linear in k; jit agrees."""
    rng = np.random.default_rng(5)
    net = nw.random(11, 10, seed=5)
    assert np.allclose(net.rest_length, np.linalg.norm(net.xy[net.springs[:, 1]] - net.xy[net.springs[:, 0]], axis=1),
                       rtol=0, atol=0)
    u = _displaced(net, rng, 0.03)
    k = _disorder(net.n_springs, rng)
    dU = jax.grad(lambda v: nw.elastic_energy(net, v, k))(jnp.asarray(u))
    assert np.allclose(-dU, nw.forces(net, u, k), rtol=1e-12, atol=1e-12)
    assert np.abs(nw.forces(net, np.zeros_like(u), k)).max() < 1e-12  # rest lengths: no prestress
    dsig = jax.jacobian(lambda kk: nw.stress(net, u, kk))(jnp.asarray(k))
    assert np.allclose(dsig @ k, nw.stress(net, u, k), rtol=1e-12)
    assert float(jax.jit(nw.stress)(net, u, k)) == pytest.approx(float(nw.stress(net, u, k)), rel=1e-14)


def test_mirrored_network_swaps_the_walls():
    net = nw.triangular(21, 20, 90)
    rng = np.random.default_rng(7)
    u, k = _displaced(net, rng), _disorder(net.n_springs, rng)
    W = float(np.asarray(net.xy)[:, 0].max())
    mirror = nw.Network(np.asarray(net.xy) * [-1, 1] + [W, 0], net.springs, -np.asarray(net.wall),
                        net.rest_length, net.crack, None, net.H0, net.W0)
    assert np.allclose(nw.wall_stress(mirror, u * [-1, 1], k)[::-1], nw.wall_stress(net, u, k), rtol=1e-12)
    assert float(nw.strain(mirror, u * [-1, 1])) == pytest.approx(float(nw.strain(net, u)), rel=1e-12)


@pytest.mark.parametrize("shape", [(11, 10), (20, 13), pytest.param((51, 50), marks=pytest.mark.slow)])
def test_affine_stretch_of_the_90_degree_lattice(shape):
    """u_x = eps (x - x_mean): each spring stretches by eps e_x^2; the left wall's springs are
    R horizontal ones (e_x = 1) and R - 1 diagonals (e_x = 1/2), so sigma / eps =
    k (R + (R - 1)/8) / H0 exactly, i.e. the bulk C11 = 3 sqrt(3) k / 4 (the same for both
    orientations of a triangular lattice) times 1 + 8 / (9 (R - 1)): H0 = (R - 1) sqrt(3)/2
    leaves out one row's height of the R rows that carry the load."""
    k, eps = 10.0, 1e-7
    for angle in (0, 90):
        net = nw.triangular(*shape, angle, crack=False)
        x = np.asarray(net.xy)[:, 0]
        u = np.stack([eps * (x - x.mean()), np.zeros_like(x)], 1)
        assert float(nw.strain(net, u)) == pytest.approx(eps, rel=1e-9)
        ratio = np.asarray(nw.wall_stress(net, u, k)) / eps
        if angle == 0:  # the paper's walls: 2 (n - 1) diagonals at 30 degrees, H0 = n - 1
            expected = 3 * math.sqrt(3) / 4 * k
        else:
            R = int((np.asarray(net.wall) == -1).sum())
            expected = k * (R + (R - 1) / 8) / float(net.H0)
            assert expected == pytest.approx(3 * math.sqrt(3) / 4 * k * (1 + 8 / (9 * (R - 1))), rel=1e-12)
        assert np.allclose(ratio, expected, rtol=1e-6)


def _static_modulus(net, k):
    """Young's modulus d sigma / d eps of the linear static response with compressible walls
    (wall particles' x prescribed, y free; MODEL.md's Young's-modulus scene), solved here on
    the spring list; sigma and eps are the network's own functions, differentiated (jvp)."""
    P = net.n_particles
    xy, wall = np.asarray(net.xy), np.asarray(net.wall)
    ij = np.asarray(net.springs)[~np.asarray(net.crack)]
    kk = np.broadcast_to(k, (net.n_springs,))[~np.asarray(net.crack)]
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    e = d / np.linalg.norm(d, axis=1)[:, None]
    dofs = np.stack([2 * ij[:, 0], 2 * ij[:, 0] + 1, 2 * ij[:, 1], 2 * ij[:, 1] + 1], 1)
    G = sp.csr_matrix((np.concatenate([-e, e], 1).ravel(), (np.repeat(np.arange(len(ij)), 4), dofs.ravel())),
                      shape=(len(ij), 2 * P))
    u = np.zeros(2 * P)
    u[2 * np.flatnonzero(wall == -1)], u[2 * np.flatnonzero(wall == 1)] = -0.5 * net.W0, 0.5 * net.W0
    fixed = np.zeros(2 * P, bool)
    fixed[2 * np.flatnonzero(wall != 0)] = True
    fixed[2 * np.flatnonzero(wall == -1)[0] + 1] = True  # the vertical translation
    K = (G.T @ sp.diags(kk) @ G).tocsc()
    u[~fixed] = spl.spsolve(K[~fixed][:, ~fixed], -(K @ u)[~fixed])
    U, zero = jnp.asarray(u.reshape(P, 2)), jnp.zeros((P, 2))
    dsig = jax.jvp(lambda v: nw.stress(net, v, k), (zero,), (U,))[1]
    deps = jax.jvp(lambda v: nw.strain(net, v), (zero,), (U,))[1]
    return float(dsig / deps)


@pytest.mark.slow
def test_linear_response_is_isotropic_between_0_and_90_degrees():
    """The static Young's modulus (compressible walls, uniform k = 10, no crack) of the 0- and
    90-degree lattices of two sizes. This solver reproduces jaxfrac.static_response on the
    paper's lattice to 1e-12. Both deviate from the bulk 2k/sqrt(3) by O(1/size) (at 51 x 50:
    -0.13% at 0 degrees, +2.3% at 90, where H0 = (R - 1) sqrt(3)/2 misses one row's height;
    (size) x deviation is the same at both sizes), and the two sizes extrapolate
    (E_inf = 2 E(2L) - E(L)) to 2k/sqrt(3) within 1e-4 in both orientations."""
    k = 10.0
    bulk = 2 * k / math.sqrt(3)
    E = {}
    for C, n in ((51, 50), (101, 100)):
        for angle in (0, 90):
            E[angle, n] = _static_modulus(nw.triangular(C, n, angle, crack=False), k)
    ref = float(jf.static_response(jnp.full(7374, k), jf.Lattice(crack=False)).youngs_modulus)
    assert E[0, 50] == pytest.approx(ref, rel=1e-12)
    assert E[0, 50] / bulk - 1 == pytest.approx(-0.00126, abs=5e-5)
    assert E[90, 50] / bulk - 1 == pytest.approx(0.0232, abs=5e-4)
    rows = {50: 58, 100: 115}
    scaled = [(rows[n] - 1) * (E[90, n] / bulk - 1) for n in (50, 100)]
    assert scaled[0] == pytest.approx(scaled[1], rel=0.02)  # a boundary term, ~1.32 / (R - 1)
    for angle in (0, 90):
        assert (2 * E[angle, 100] - E[angle, 50]) / bulk - 1 == pytest.approx(0.0, abs=1e-4)


# ----------------------------------------------------------------------- random networks
def test_random_network():
    net = nw.random(seed=0)
    xy, ij, wall = np.asarray(net.xy), np.asarray(net.springs), np.asarray(net.wall)
    length = np.linalg.norm(xy[ij[:, 1]] - xy[ij[:, 0]], axis=1)
    assert np.array_equal(net.rest_length, length)  # rest lengths: the initial distances
    assert abs(length.mean() - 1.0) < 0.02
    dist = cKDTree(xy).query(xy, 2)[0][:, 1]
    assert dist.min() >= 0.7  # the minimum spacing
    W0 = 50 * math.sqrt(3) / 2
    assert net.H0 == 49.0 and net.W0 == pytest.approx(W0)
    for side, x in ((-1, 0.0), (1, W0)):  # straight walls of unit-spaced particles
        w = xy[wall == side]
        assert (w[:, 0] == x).all() and np.allclose(np.sort(w[:, 1]), np.arange(50))
    assert ((xy[:, 0] >= 0) & (xy[:, 0] <= W0) & (xy[:, 1] >= 0) & (xy[:, 1] <= 49)).all()
    assert (ij[:, 0] < ij[:, 1]).all() and np.array_equal(ij, np.unique(ij, axis=0))
    nw.check(net)  # indices, lengths, duplicates, both walls
    assert nw.walls_connected(net)
    degree = np.bincount(ij.ravel(), minlength=len(xy))
    assert degree.min() >= 2
    # the crack: springs crossing the middle from the top down to the paper's depth (10)
    cut = net.crack_springs
    xc = 0.5 * W0
    assert len(cut) >= 15 and ((xy[ij[cut, 0], 0] - xc) * (xy[ij[cut, 1], 0] - xc) < 0).all()
    assert nw.walls_connected(net, np.ones(net.n_springs, bool))
    # no spring crosses another (a planar triangulation): Euler, V - E + F = 1 inner faces
    # for a connected planar graph whose triangles are the Delaunay ones
    from scipy.spatial import Delaunay

    assert len(Delaunay(xy).simplices) == net.n_springs - net.n_particles + 1


def test_random_network_is_seeded():
    a, b = nw.random(11, 10, seed=4), nw.random(11, 10, seed=4)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f))
    c = nw.random(11, 10, seed=5)
    assert a.n_particles != c.n_particles or not np.array_equal(a.xy, c.xy)
    key = jax.random.PRNGKey(4)
    k1, k2 = nw.random(11, 10, seed=key), nw.random(11, 10, seed=jax.random.key(4))
    assert np.array_equal(k1.xy, k2.xy) and np.array_equal(k1.springs, k2.springs)
    assert not np.array_equal(k1.xy, nw.random(11, 10, seed=jax.random.PRNGKey(5)).xy)
    d = nw.random(11, 10, seed=4, min_spacing=0.6)
    assert d.n_particles > a.n_particles
    assert cKDTree(d.xy).query(d.xy, 2)[0][:, 1].min() >= 0.6


# ----------------------------------------------------------------------- files
@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(0)
    for net in (nw.triangular(11, 10, 90), nw.random(11, 10, seed=1)):
        net = nw.Network(net.xy, net.springs, net.wall, net.rest_length * (1 + 0.01 * rng.random(net.n_springs)),
                         net.crack, rng.uniform(0.5, 1.5, net.n_springs), net.H0 + 0.5, net.W0)
        path = network_io.save_network(tmp_path / f"net{suffix}", net)
        back = network_io.load_network(path)
        for f in FIELDS + ("threshold",):
            assert np.array_equal(getattr(back, f), getattr(net, f)), f
        assert back.H0 == net.H0 and back.W0 == net.W0
        assert back.crack.dtype == bool and np.issubdtype(back.springs.dtype, np.integer)
    # the optional datasets: only xy, springs, wall -> the defaults
    plain = nw.triangular(11, 10)
    p = tmp_path / f"plain{suffix}"
    _write(p, dict(xy=plain.xy, springs=plain.springs, wall=plain.wall))
    back = network_io.load_network(p)
    assert back.H0 == 9.0 and back.W0 == pytest.approx(plain.W0) and not back.crack.any()
    assert np.allclose(back.rest_length, 1.0, atol=1e-14) and back.threshold is None


def _write(path, fields):
    if str(path).endswith(".npz"):
        np.savez(path, **fields)
    else:
        with h5py.File(path, "w") as f:
            for name, a in fields.items():
                f.create_dataset(name, data=a)


def _bad_cases():
    t = nw.triangular(11, 10, crack=False)
    base = dict(xy=np.asarray(t.xy), springs=np.asarray(t.springs), wall=np.asarray(t.wall))

    def edit(**changes):
        d = {k: v.copy() for k, v in base.items()}
        for k, v in changes.items():
            if v is None:
                d.pop(k)
            else:
                d[k] = v(d) if callable(v) else v
        return d

    def setitem(name, index, value):
        def f(d):
            a = d[name].copy()
            a[index] = value
            return a
        return f

    P = len(base["xy"])
    # the left wall's springs to the rest of the lattice: strip 0's diagonals
    xy, sp_ = base["xy"], base["springs"]
    cut_left = np.zeros(len(sp_), bool)
    w = base["wall"][sp_]
    cut_left[(w == -1).any(1) & ~(w == -1).all(1)] = True
    coincide = xy.copy()
    coincide[sp_[0, 1]] = coincide[sp_[0, 0]]
    return {
        "index out of range": (edit(springs=setitem("springs", (3, 1), P)), "out of range"),
        "negative index": (edit(springs=setitem("springs", (3, 0), -1)), "out of range"),
        "spring to itself": (edit(springs=setitem("springs", (5, 1), int(sp_[5, 0]))), "to itself"),
        "zero length": (edit(xy=coincide), "zero length"),
        "no left wall": (edit(wall=lambda d: np.where(d["wall"] == -1, 0, d["wall"])), "no particle of the left wall"),
        "no right wall": (edit(wall=lambda d: np.where(d["wall"] == 1, 0, d["wall"])), "right wall"),
        "walls not connected": (edit(crack=cut_left), "not connected"),
        "NaN position": (edit(xy=setitem("xy", (7, 1), np.nan)), "NaN or infinity"),
        "infinite rest length": (edit(rest_length=np.full(len(sp_), np.inf)), "rest_length holds NaN"),
        "negative rest length": (edit(rest_length=np.full(len(sp_), -1.0)), "rest length"),
        "xy of shape (P, 3)": (edit(xy=np.zeros((P, 3))), "xy must"),
        "float springs": (edit(springs=sp_.astype(float)), "springs must"),
        "wall of wrong length": (edit(wall=np.zeros(P - 1, int)), "wall must have shape"),
        "wall label 2": (edit(wall=setitem("wall", 0, 2)), "wall label 2"),
        "duplicate spring": (edit(springs=lambda d: np.concatenate([d["springs"], d["springs"][4:5, ::-1]])),
                             "both join particles"),
        "integer crack": (edit(crack=np.zeros(len(sp_), int)), "crack must be boolean"),
        "threshold of wrong length": (edit(threshold=np.ones(3)), "threshold must have shape"),
        "H0 not a number": (edit(H0=np.ones(2)), "H0 must be one number"),
        "zero W0": (edit(W0=np.asarray(0.0)), "W0 must be positive"),
        "no springs dataset": (edit(springs=None), "no springs dataset"),
    }


BAD = _bad_cases()


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
@pytest.mark.parametrize("case", list(BAD))
def test_bad_file_refused_in_one_line(tmp_path, case, suffix):
    fields, words = BAD[case]
    path = tmp_path / f"bad{suffix}"
    _write(path, fields)
    with pytest.raises(jf.InputError) as e:
        network_io.load_network(path)
    msg = str(e.value)
    assert "\n" not in msg and words in msg and str(path) in msg, msg
    with pytest.raises(SystemExit) as e:  # the command line: the same line, no traceback
        cli.main(["network", "check", str(path)])
    assert str(e.value).startswith("jaxfrac: error: ") and words in str(e.value)


def test_bad_paths_refused(tmp_path):
    with pytest.raises(jf.InputError, match="must end in .npz or .h5"):
        network_io.load_network(tmp_path / "net.txt")
    with pytest.raises(jf.InputError, match="no such network file"):
        network_io.load_network(tmp_path / "absent.h5")
    (tmp_path / "junk.h5").write_text("not hdf5")
    with pytest.raises(jf.InputError, match="cannot read it as a network file"):
        network_io.load_network(tmp_path / "junk.h5")


def test_cli_export(tmp_path, capsys):
    out = tmp_path / "r.h5"
    assert cli.main(["network", "export", "random", "--cols", "11", "--rows", "10", "--seed", "3", "-o", str(out),
                     "--plot", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 0
    net = network_io.load_network(out)
    ref = nw.random(11, 10, seed=3)
    assert np.array_equal(net.xy, ref.xy) and np.array_equal(net.springs, ref.springs)
    out90 = tmp_path / "t90.npz"
    assert cli.main(["network", "export", "triangular", "--angle", "90", "--cols", "11", "--rows", "10",
                     "-o", str(out90)]) == 0
    assert np.array_equal(network_io.load_network(out90).springs, nw.triangular(11, 10, 90).springs)
    out0 = tmp_path / "t0.npz"
    assert cli.main(["network", "export", "triangular", "--no-crack", "-o", str(out0)]) == 0
    assert np.array_equal(network_io.load_network(out0).springs, jf.Lattice().spring_ij)
    assert cli.main(["network", "check", str(out0)]) == 0
    assert "2525 particles" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--angle applies to triangular"):
        cli.main(["network", "export", "random", "--angle", "90", "-o", str(out0)])
