"""The differentiable quasi-static response (jaxfrac.static_response): its value against the
SciPy reference solve, its gradient against the energy identity, homogeneity and finite
differences, and its composition with jit, vmap and jvp.

The energy identity. With the walls' x displacements prescribed (+-W0/2: unit strain) the
equilibrium energy U = sum_i k_i s_i^2 / 2 (s_i the linearised extension of spring i) is
stationary in the free dofs, so dU/dk_i = s_i^2 / 2 at fixed wall displacement. The walls'
work is U = (1/2) sum_wall u_x f_x = (W0/2) (F_right - F_left) / 2 = (1/2) Y H0 W0, with Y the
mean of both walls' stress at unit strain; hence

    dY/dk_i = s_i^2 / (H0 W0)  (= e_i^2 W0 / H0 with e_i = s_i / W0, per unit wall displacement),

and, Y being homogeneous of degree one in k, Y = sum_i k_i dY/dk_i.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.physics import static as _static
from static_reference import static_response as reference_response

from conftest import disorder

CASES = [((11, 10), False, 0.3), ((11, 10), True, 0.5), ((21, 20), False, 0.1)]


def _Y(L, walls="compressible"):
    return lambda k: jf.static_response(k, L, walls=walls).youngs_modulus


def _extensions(L, u):
    """Every spring's linearised extension e . (u_b - u_a) from a displacement field."""
    ij = L.spring_ij
    d = L.xy[ij[:, 1]] - L.xy[ij[:, 0]]
    e = d / np.linalg.norm(d, axis=1)[:, None]
    return np.einsum("sa,sa->s", e, u[ij[:, 1]] - u[ij[:, 0]])


@pytest.mark.parametrize("walls", ["compressible", "clamped", "free"])
@pytest.mark.parametrize("shape,crack,r", CASES)
def test_value_equals_the_scipy_reference(shape, crack, r, walls):
    L = jf.Lattice(*shape, crack=crack)
    k = disorder(L, r, seed=3)
    ref = reference_response(L, k, walls=walls)
    st = jf.static_response(k, L, walls=walls)
    assert abs(float(st.youngs_modulus) / ref.youngs_modulus - 1) < 1e-12
    assert abs(float(st.poisson_ratio) - ref.poisson_ratio) < 1e-12
    assert st.displacement.shape == (L.n_particles, 2)
    assert np.abs(np.asarray(st.displacement) - ref.displacement).max() < 1e-12 * L.W0 * shape[0]


@pytest.mark.parametrize("walls", ["compressible", "clamped", "free"])
@pytest.mark.parametrize("shape,crack,r", CASES)
def test_gradient_is_the_energy_identity_spring_by_spring(shape, crack, r, walls):
    """jax.grad of Y against s_i^2 / (H0 W0), s_i from the reference solve's displacements;
    the springs of the crack (cut whatever their constant) have zero gradient; Y = k . grad."""
    L = jf.Lattice(*shape, crack=crack)
    k = disorder(L, r, seed=5)
    Y, g = jax.value_and_grad(_Y(L, walls))(jnp.asarray(k))
    g = np.asarray(g)
    ref = reference_response(L, k, walls=walls)
    s_ref = _extensions(L, ref.displacement)
    assert np.abs(np.asarray(_static.spring_extensions(k, L, walls=walls)) - s_ref).max() < 1e-12 * np.abs(s_ref).max()
    identity = L.initial_alive * s_ref ** 2 / (L.H0 * L.W0)
    assert np.all(g >= -1e-15)
    assert np.abs(g - identity).max() < 1e-13 * identity.max()
    if crack:
        assert np.all(g[L.crack_springs] == 0)
    assert abs(k @ g / float(Y) - 1) < 1e-12  # Euler: Y is homogeneous of degree one in k
    assert abs(float(_Y(L, walls)(2.5 * k)) / (2.5 * float(Y)) - 1) < 1e-12


def test_gradients_against_central_differences():
    """Y, the Poisson ratio and one displacement against central differences on a few springs
    (the last two exercise the general adjoint, not only the energy identity)."""
    L = jf.Lattice(11, 10)
    k = disorder(L, 0.3, seed=7)
    far = int(np.argmax(L.xy[:, 0] + L.xy[:, 1]))  # a particle near the top right corner

    def observables(k):
        st = jf.static_response(k, L)
        return jnp.stack([st.youngs_modulus, st.poisson_ratio, st.displacement[far, 1]])

    J = np.asarray(jax.jacrev(observables)(jnp.asarray(k)))
    springs = [0, 17, L.n_springs // 2, int(np.flatnonzero(L.wall_springs == 1)[2]), L.n_springs - 1]
    for i in springs:
        h = 1e-4 * k[i]
        kp, km = k.copy(), k.copy()
        kp[i] += h
        km[i] -= h
        fd = (np.asarray(observables(kp)) - np.asarray(observables(km))) / (2 * h)
        scale = np.abs(J).max(axis=1)
        assert np.all(np.abs(J[:, i] - fd) < 1e-6 * scale + 1e-12), (i, J[:, i], fd)
    assert np.abs(J[:, springs]).min() > 0  # the checks are not all of zeros


def test_forward_mode_jit_and_vmap_compose():
    """jvp = grad . v; vmap over samples of k (values and gradients) equals the loop; jit
    changes nothing."""
    L = jf.Lattice(11, 10, crack=False)
    ks = jnp.stack([jnp.asarray(disorder(L, r, seed=s)) for s, r in enumerate([0.1, 0.4, 0.7])])
    Y = _Y(L)
    loop = [jax.value_and_grad(Y)(k) for k in ks]
    vals, grads = jax.vmap(jax.value_and_grad(Y))(ks)
    jvals, jgrads = jax.jit(jax.vmap(jax.value_and_grad(Y)))(ks)
    for i, (v, g) in enumerate(loop):
        for vv, gg in ((vals, grads), (jvals, jgrads)):
            assert abs(float(vv[i]) - float(v)) < 1e-13 * float(v)
            assert np.abs(np.asarray(gg[i]) - np.asarray(g)).max() < 1e-13 * float(np.abs(g).max())
    assert len({round(float(v), 8) for v in vals}) == 3  # three different samples
    disp = jax.vmap(lambda k: jf.static_response(k, L).displacement)(ks)
    for i in range(3):
        assert np.abs(np.asarray(disp[i]) - np.asarray(jf.static_response(ks[i], L).displacement)).max() < 1e-13
    v = jnp.asarray(np.random.default_rng(0).standard_normal(L.n_springs))
    _, dY = jax.jvp(Y, (ks[0],), (v,))
    assert abs(float(dY) - float(loop[0][1] @ v)) < 1e-12 * float(jnp.abs(loop[0][1]) @ jnp.abs(v))


def test_gradient_reuses_the_forward_factorisation():
    """value_and_grad of Y factorises K once: the adjoint solve is a back-substitution."""
    L = jf.Lattice(11, 10, crack=False)
    k = jnp.asarray(disorder(L, 0.2, seed=11))
    f = jax.jit(jax.value_and_grad(_Y(L)))
    f(k)
    _static.clear_factor_cache()
    misses, hits = _static._factors.misses, _static._factors.hits
    jax.block_until_ready(f(k * 1.5))
    assert (_static._factors.misses - misses, _static._factors.hits - hits) == (1, 1)


@pytest.mark.parametrize("walls", ["compressible", "free"])
def test_stiffness_has_no_structural_zeros(walls):
    """K's pattern holds only the pairs of nonzero G entries: a structural zero (the x dofs of
    a vertical spring) costs the factorisation fill (about 30% of its time on 51 x 50). With
    random k every stored entry is nonzero; and K is symmetric."""
    L = jf.Lattice(11, 10, crack=False)
    st = _static._structure(L, walls)
    K = st.matrix(1.0 + np.random.default_rng(2).random(L.n_springs))
    assert np.all(K.data != 0)
    assert abs(K - K.T).max() == 0


def test_bad_input():
    L = jf.Lattice(11, 10, crack=False)
    k = np.full(L.n_springs, 2.0)
    for bad in (k[:-1], k.reshape(1, -1), np.where(np.arange(L.n_springs) == 3, 0.0, k),
                np.where(np.arange(L.n_springs) == 3, -1.0, k), np.where(np.arange(L.n_springs) == 3, np.nan, k)):
        with pytest.raises(jf.InputError):
            jf.static_response(bad, L)
    with pytest.raises(jf.InputError, match="spring constants first"):
        jf.static_response(L, k)
    with pytest.raises(jf.InputError, match="wall model"):
        jf.static_response(k, L, walls="rigid")


@pytest.mark.slow
def test_full_size_value_and_energy_identity():
    """51 x 50, r = 0.1, k = 10: value against the reference, gradient against the identity."""
    L = jf.Lattice(51, 50, crack=False)
    k = disorder(L, 0.1, seed=1)
    ref = reference_response(L, k)
    Y, g = jax.value_and_grad(_Y(L))(jnp.asarray(k))
    assert abs(float(Y) / ref.youngs_modulus - 1) < 1e-12
    identity = _extensions(L, ref.displacement) ** 2 / (L.H0 * L.W0)
    assert np.abs(np.asarray(g) - identity).max() < 1e-12 * identity.max()
    assert abs(k @ np.asarray(g) / float(Y) - 1) < 1e-12


# ----------------------------------------------------------------------------- spring networks
def _networks():
    from jaxfrac.physics import network as nw

    return {"triangular90": nw.triangular(11, 10, angle=90), "random": nw.random(12, 10, seed=2)}


@pytest.mark.parametrize("walls", ["compressible", "free"])
@pytest.mark.parametrize("name", ["triangular90", "random"])
def test_network_value_and_gradient_equal_the_scipy_reference(name, walls):
    """On the lattice turned by 90 degrees and on a random network (with their cracks): Y, the
    Poisson ratio and the displacements against the SciPy reference (which reads the forces on
    the walls), and jax.grad against the energy identity s_i^2 / (H0 W0) spring by spring."""
    from jaxfrac.physics.geometry import as_geometry

    net = _networks()[name]
    G = as_geometry(net)
    k = np.where(np.random.default_rng(5).random(G.n_springs) < 0.3, 1.0, 10.0)
    ref = reference_response(G, k, walls=walls)
    Y, g = jax.value_and_grad(_Y(net, walls))(jnp.asarray(k))
    st = jf.static_response(k, net, walls=walls)
    assert abs(float(Y) / ref.youngs_modulus - 1) < 1e-12
    assert abs(float(st.poisson_ratio) - ref.poisson_ratio) < 1e-12
    assert np.abs(np.asarray(st.displacement) - ref.displacement).max() < 1e-11 * G.W0
    identity = _extensions(G, ref.displacement) ** 2 / (G.H0 * G.W0) * G.initial_alive
    assert np.abs(np.asarray(g) - identity).max() < 1e-11 * identity.max()
    assert abs(k @ np.asarray(g) / float(Y) - 1) < 1e-12


def test_the_triangular_lattice_is_isotropic_in_the_continuum_limit():
    """Uniform springs, no crack: the paper's lattice as a network gives the Lattice's Y to the
    bit; turned by 90 degrees its Y differs at a finite size (the walls cut it along another
    row), by a boundary term that halves when the size doubles, towards the same continuum
    modulus 2 k / sqrt(3) of the isotropic triangular lattice (Poisson ratio 1/3)."""
    from jaxfrac.physics import network as nw

    Yc = 2 / np.sqrt(3)
    dev = {}
    for C in (21, 41):
        L = jf.Lattice(C, C - 1, crack=False)
        y0 = jf.static_response(np.ones(L.n_springs), L)
        flat = nw.triangular(C, C - 1, angle=0, crack=False)
        assert float(jf.static_response(np.ones(L.n_springs), flat).youngs_modulus) == float(y0.youngs_modulus)
        turned = nw.triangular(C, C - 1, angle=90, crack=False)
        y90 = jf.static_response(np.ones(len(turned.springs)), turned)
        dev[C] = (float(y0.youngs_modulus) / Yc - 1, float(y90.youngs_modulus) / Yc - 1)
        assert abs(float(y0.poisson_ratio) - 1 / 3) < 0.01 and abs(float(y90.poisson_ratio) - 1 / 3) < 0.01
    assert abs(dev[41][0]) < 2e-3 and 0.01 < dev[41][1] < 0.04
    assert abs(dev[41][1] / dev[21][1] - 0.5) < 0.03  # a 1/L boundary term


def test_a_prestressed_network_is_refused():
    import equinox as eqx

    net = _networks()["random"]
    bad = eqx.tree_at(lambda q: q.rest_length, net, np.asarray(net.rest_length) * 1.01)
    with pytest.raises(jf.InputError, match="at rest"):
        jf.static_response(np.ones(len(net.springs)), bad)
