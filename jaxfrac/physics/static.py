"""The quasi-static (v_s -> 0) linear response, as a differentiable JAX function of the springs.

In the limit of slow walls the overdamped dynamics follow the static equilibrium, and for
small strain that is a linear problem K u = 0 with the walls' displacements prescribed: one
sparse solve gives the Young's modulus exactly where a dynamic run would need v_s ~ 1e-7 and
~1e9 steps (MODEL.md's definition of Y is the initial slope d sigma / d eps).

Linearised spring i (reference direction e_i, constant k_i, endpoints a -> b): its extension is
s_i = e_i . (u_b - u_a), the force on a is k_i s_i e_i. With G the (springs x free dofs)
compatibility matrix and s_c the extensions that the prescribed wall displacements alone cause
(walls at -/+ W0/2 in x: unit strain), s = G u + s_c and equilibrium of the free dofs reads

    K(k) u = -G^T (k s_c),   K(k) = G^T diag(k) G.

Everything downstream is a sum over springs: the walls' mean stress is
sigma = sum_i k_i s_c,i s_i / (H0 W0) (the horizontal forces on the wall particles), and, the
energy being stationary in the free dofs, sigma = 2 U / (H0 W0) with U = sum_i k_i s_i^2 / 2.

Any spring network runs the same way (a :class:`jaxfrac.physics.network.Network` or its
geometry): the springs' reference directions, the walls' particle sets, W0 and H0 come from the
network, and the reference state must be at rest (every rest length its spring's length; a
pre-stressed network would add a geometric stiffness this linearisation leaves out, so it is
refused). The Poisson ratio is read from the middle column on the paper's lattice (the even
column nearest the middle) and, on a network, from the particles within half the median spring
length of the middle line x = (x_left + x_right) / 2 (the walls' mean x).

The solve is ``jax.lax.custom_linear_solve``: its matvec G^T (k * G u) is JAX (so forward and
reverse derivatives with respect to k and the right-hand side follow by implicit
differentiation), its solve a sparse LU factorisation (SuperLU, through SciPy) on the host via
``jax.pure_callback``. K is symmetric, so the adjoint solve is a back-substitution with the same
factors: the factors of the last few k are kept (keyed by the bytes of k), so ``jax.grad`` of a
response costs one factorisation and two back-substitutions. (On the 4949 unknowns of a 51 x 50
lattice: SuperLU 12 ms, a matrix-free CG to 1e-12 ~90 ms, dense Cholesky ~6 s; benchmarks/NOTES.md,
entry 27.)
"""

from __future__ import annotations

import collections
import functools
import hashlib
import threading
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .disorder import check_k
from .geometry import NetworkGeometry, as_geometry
from .lattice import Lattice
from .network import Network

WALL_MODELS = ("compressible", "clamped", "free")


class StaticResponse(NamedTuple):
    """The linear response to a unit strain (a pytree of JAX arrays)."""

    youngs_modulus: jax.Array  # d sigma / d eps (mean of the two walls), units k2
    poisson_ratio: jax.Array  # -eps_yy / eps_xx, from the middle particles (middle_particles)
    displacement: jax.Array  # (n_particles, 2) per unit strain


class _Structure:
    """Everything about the reduced problem that depends on the lattice and walls only (NumPy)."""

    def __init__(self, lattice: Lattice, walls: str):
        N = lattice.n_particles
        ij = lattice.spring_ij
        d = lattice.xy[ij[:, 1]] - lattice.xy[ij[:, 0]]
        e = d / np.linalg.norm(d, axis=1)[:, None]
        wl, wr = np.flatnonzero(lattice.wall == -1), np.flatnonzero(lattice.wall == 1)
        # Map each full dof (2 p + a) to a reduced unknown, or -1 where it is prescribed.
        fixed = np.zeros(2 * N, bool)
        fixed[2 * wl] = fixed[2 * wr] = True
        if walls == "clamped":
            fixed[2 * wl + 1] = fixed[2 * wr + 1] = True
        elif walls == "compressible":
            fixed[2 * wl[0] + 1] = True  # removes the rigid vertical translation
        else:  # free: each wall's y dofs are one unknown; the left wall's is held (translation)
            fixed[2 * wl + 1] = True
        owner = np.arange(2 * N)
        if walls == "free":
            owner[2 * wr + 1] = 2 * wr[0] + 1
        unknown = np.flatnonzero(~fixed & (owner == np.arange(2 * N)))
        slot = np.full(2 * N, -1)
        slot[unknown] = np.arange(unknown.size)
        dof_map = np.where(fixed, -1, slot[owner])
        # Prescribed displacement (unit strain) and the extensions it alone causes.
        u_c = np.zeros(2 * N)
        u_c[2 * wl], u_c[2 * wr] = -0.5 * lattice.W0, 0.5 * lattice.W0
        dofs = np.stack([2 * ij[:, 0], 2 * ij[:, 0] + 1, 2 * ij[:, 1], 2 * ij[:, 1] + 1], axis=1)
        coef = np.concatenate([-e, e], axis=1)  # s_i = coef_i . u[dofs_i]
        self.s_c = (coef * u_c[dofs]).sum(1)
        # G as COO, duplicates merged (a free wall's internal vertical springs cancel to zero).
        red = dof_map[dofs]
        spring = np.repeat(np.arange(len(ij)), 4)
        m = red.ravel() >= 0
        key, inv = np.unique(spring[m] * unknown.size + red.ravel()[m], return_inverse=True)
        val = np.bincount(inv, weights=coef.ravel()[m])
        nz = val != 0
        self.g_spring, self.g_dof, self.g_val = key[nz] // unknown.size, key[nz] % unknown.size, val[nz]
        # K = G^T diag(k) G in CSC form: every pair (p, q) of a spring's G entries adds
        # k g_p g_q. From the merged, nonzero entries only: a structural zero (the x dofs of a
        # vertical spring) would cost the factorisation fill.
        n_s = len(ij)
        pos = np.arange(self.g_spring.size) - np.searchsorted(self.g_spring, np.arange(n_s))[self.g_spring]
        R, Cf = np.full((n_s, 4), -1), np.zeros((n_s, 4))
        R[self.g_spring, pos], Cf[self.g_spring, pos] = self.g_dof, self.g_val
        ks, kf, kc = [], [], []
        for p in range(4):
            for q in range(4):
                both = (R[:, p] >= 0) & (R[:, q] >= 0)
                ks.append(np.flatnonzero(both))
                kf.append(R[both, p] * unknown.size + R[both, q])
                kc.append(Cf[both, p] * Cf[both, q])
        k_spring, flat, k_coef = np.concatenate(ks), np.concatenate(kf), np.concatenate(kc)
        n = unknown.size
        col_row = (flat % n) * n + flat // n  # column-major order
        cr, self._k_pos = np.unique(col_row, return_inverse=True)
        self._k_indices = (cr % n).astype(np.int32)
        self._k_indptr = np.concatenate([[0], np.cumsum(np.bincount(cr // n, minlength=n))]).astype(np.int32)
        self._k_spring, self._k_coef = k_spring, k_coef
        self.n_unknowns = n
        self.dof_map = dof_map
        self.u_c = u_c
        self.H0, self.W0 = lattice.H0, lattice.W0
        self.n_particles, self.n_springs = N, len(ij)
        self.alive = lattice.initial_alive.astype(float)
        self.mid = middle_particles(lattice)
        y = lattice.xy[self.mid, 1] - lattice.xy[self.mid, 1].mean()
        self.slope = y / (y @ y)  # least-squares slope of the middle column's u_y against y
        self.key = (lattice, walls)

    def matrix(self, k: np.ndarray):
        """The reduced stiffness K(k) as a SciPy CSC matrix."""
        import scipy.sparse as sp

        data = np.bincount(self._k_pos, weights=k[self._k_spring] * self._k_coef, minlength=len(self._k_indices))
        n = self.n_unknowns
        return sp.csc_matrix((data, self._k_indices, self._k_indptr), shape=(n, n))


def middle_particles(geometry) -> np.ndarray:
    """The particles whose vertical displacement gives the Poisson ratio: on the paper's lattice
    its middle column (the even column nearest the middle), on a network those within half the
    median spring length of the middle line between the walls' mean x (both ends included)."""
    if isinstance(geometry, Lattice):
        c_mid = geometry.cols // 2 - (geometry.cols // 2) % 2
        return np.flatnonzero(geometry.particle_cr[:, 0] == c_mid)
    x = geometry.xy[:, 0]
    x_mid = 0.5 * (x[geometry.wall == -1].mean() + x[geometry.wall == 1].mean())
    ij = geometry.spring_ij
    h = np.median(np.linalg.norm(geometry.xy[ij[:, 1]] - geometry.xy[ij[:, 0]], axis=1))
    return np.flatnonzero(np.abs(x - x_mid) <= 0.5 * h * (1 + 1e-9))  # a particle at +-h/2: in, whatever the rounding


@functools.lru_cache(maxsize=16)
def _structure(lattice: Lattice, walls: str) -> _Structure:
    return _Structure(lattice, walls)


class _FactorCache:
    """SuperLU factors of the last few K(k), keyed by the lattice, walls and the bytes of k.

    A pure memo (a miss refactorises): it lets the adjoint solve of ``jax.grad`` reuse the
    forward factorisation. Bounded in entries and in stored nonzeros (12 bytes each)."""

    def __init__(self, max_entries: int = 32, max_nonzeros: int = 10_000_000):
        self.max_entries, self.max_nonzeros = max_entries, max_nonzeros
        self._items: collections.OrderedDict = collections.OrderedDict()
        self._nnz = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._nnz = 0

    def factor(self, struct: _Structure, k: np.ndarray):
        import scipy.sparse.linalg as spl

        key = (struct.key, hashlib.blake2b(k.tobytes(), digest_size=16).digest())
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key][0]
        lu = spl.splu(struct.matrix(k), permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))
        nnz = lu.L.nnz + lu.U.nnz
        with self._lock:
            self.misses += 1
            if key not in self._items:
                self._items[key] = (lu, nnz)
                self._nnz += nnz
            while self._items and (len(self._items) > self.max_entries or self._nnz > self.max_nonzeros):
                self._nnz -= self._items.popitem(last=False)[1][1]
        return lu


_factors = _FactorCache()


def clear_factor_cache() -> None:
    """Drop the kept factorisations (they are a memo only; results do not depend on them)."""
    _factors.clear()


def _host_solve(struct: _Structure, k, b):
    k = np.ascontiguousarray(k, np.float64)
    b = np.asarray(b, np.float64)
    return _factors.factor(struct, k).solve(b)


def _G(st: _Structure, u):
    """Free dofs -> spring extensions (the compatibility matrix G)."""
    return jnp.zeros(st.n_springs, u.dtype).at[st.g_spring].add(st.g_val * u[st.g_dof])


def _GT(st: _Structure, t):
    """Spring tensions -> forces on the free dofs (G^T)."""
    return jnp.zeros(st.n_unknowns, t.dtype).at[st.g_dof].add(st.g_val * t[st.g_spring])


def _solve(st: _Structure, k, b):
    """x = K(k)^{-1} b, differentiable in k and b (implicit differentiation)."""

    def matvec(u):
        return _GT(st, k * _G(st, u))

    def solve(_, rhs):
        out = jax.ShapeDtypeStruct(rhs.shape, rhs.dtype)
        return jax.pure_callback(functools.partial(_host_solve, st), out, k, rhs, vmap_method="sequential")

    return jax.lax.custom_linear_solve(matvec, b, solve, symmetric=True)


def _extensions(st: _Structure, k_springs):
    """The effective constants (cut crack springs zero) and every spring's extension."""
    k = jnp.asarray(k_springs, jnp.float64) * st.alive
    u = _solve(st, k, -_GT(st, k * st.s_c))
    return k, u, _G(st, u) + st.s_c


def _check(k_springs, lattice, walls):
    """The geometry (a Lattice, or a network's engine geometry), checked with the rest."""
    if isinstance(k_springs, (Lattice, Network, NetworkGeometry)):
        raise InputError("static_response takes (k_springs, lattice): spring constants first")
    lattice = as_geometry(lattice)  # (refuses what is neither a lattice nor a network)
    if not isinstance(lattice, Lattice):
        ij = lattice.spring_ij
        length = np.linalg.norm(lattice.xy[ij[:, 1]] - lattice.xy[ij[:, 0]], axis=1)
        off = float(np.max(np.abs(lattice.rest / length - 1)))
        if off > 1e-9:
            raise InputError(f"static_response linearises about the reference positions, which must be at rest: "
                             f"this network's rest lengths differ from its springs' lengths by up to {off:.2g} "
                             "(relative)")
    if walls not in WALL_MODELS:
        raise InputError(f"unknown wall model {walls!r}; choose one of {', '.join(WALL_MODELS)}")
    if not jax.config.jax_enable_x64:
        raise InputError("static_response is float64 and needs 64-bit JAX: call jaxfrac.enable_x64() "
                         "(or jax.config.update('jax_enable_x64', True)) first")
    check_k(k_springs, lattice, batched=False)
    return lattice


def static_response(k_springs, lattice: Lattice, walls: str = "compressible") -> StaticResponse:
    """Linear quasi-static response of ``lattice`` to a unit strain (walls at -/+ W0/2 in x).

    Args:
        k_springs: (n_springs,) spring constants, > 0, in the canonical spring order (the springs
            of the initial crack, if the lattice has one, are cut whatever their value).
        lattice: the lattice, or any spring network at rest (a
            :class:`jaxfrac.physics.network.Network` or its geometry; k in its spring order).
        walls: "compressible" (each wall particle free in y; MODEL.md's Young's-modulus scene,
            the default), "clamped" (wall particles fixed in y) or "free" (each wall rigid, free
            to slide in y).

    Returns a :class:`StaticResponse` (youngs_modulus, poisson_ratio, displacement per unit
    strain), float64. Differentiable in ``k_springs`` (``jax.grad``, ``jax.jvp``), and composes
    with ``jax.jit`` and ``jax.vmap`` (a batch of k is solved sample by sample on the host).
    """
    lattice = _check(k_springs, lattice, walls)
    return _response(_structure(lattice, walls), jnp.asarray(k_springs, jnp.float64))


@functools.partial(jax.jit, static_argnums=0)
def _response(st: _Structure, k_springs) -> StaticResponse:
    k, u, s = _extensions(st, k_springs)
    sigma = jnp.sum(k * st.s_c * s) / (st.H0 * st.W0)
    u_full = st.u_c + jnp.where(st.dof_map >= 0, u[np.maximum(st.dof_map, 0)], 0.0)
    disp = u_full.reshape(st.n_particles, 2)
    nu = -(disp[st.mid, 1] @ st.slope)
    return StaticResponse(sigma, nu, disp)


def spring_extensions(k_springs, lattice: Lattice, walls: str = "compressible") -> jax.Array:
    """(n_springs,) linearised extension e_i . (u_b - u_a) of every spring per unit strain."""
    lattice = _check(k_springs, lattice, walls)
    return _spring_extensions(_structure(lattice, walls), jnp.asarray(k_springs, jnp.float64))


@functools.partial(jax.jit, static_argnums=0)
def _spring_extensions(st: _Structure, k_springs):
    return _extensions(st, k_springs)[2]
