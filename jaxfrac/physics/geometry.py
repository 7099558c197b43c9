"""The geometry an engine runs: the paper's lattice or any spring network, behind one interface.

The engines (:mod:`jaxfrac.engine`) never ask which geometry they run. Both
:class:`jaxfrac.Lattice` and :class:`NetworkGeometry` (a :class:`jaxfrac.physics.network.Network`
made ready for the engines) provide the :class:`Geometry` interface below; the forces of either
are :func:`jaxfrac.physics.forces.evaluate` (the lattice's grid stencil, a network's edge list).

Layouts. Every per-particle array of the engines has shape ``(2,) + particle_shape`` and every
per-spring array ``spring_shape`` (then the lane axis):

* the lattice (``layout == "grid"``): particles (2, C, n), springs (3, C, n), with unused grid
  entries; ``spring_grid_index`` / ``particle_grid_index`` map canonical order to the grid;
* a network (``layout == "edges"``): particles (2, P_g), springs (S_g,): the network's own
  order, then padding up to a size bucket (:func:`padded_size`; P_g >= P, S_g >= S) so that
  networks of about one size share one compiled program. A padding particle belongs to no wall
  and no spring moves it; a padding spring has k = 0, rest length 1 and the reference vector
  (1, 0) (no force, s = 0, never cut). The grid maps are the identity followed by the padding;
  ``grid_to_springs`` / ``grid_to_particles`` drop it. The engine's copies of the edge list
  (``edge_ij``, ``edge_ref``, ``edge_rest``, ``edge_wall_weights``, ``grid_wall_masks``) are in
  this layout; the canonical ones (``spring_ij``, ``rest``, ``wall_weights``, ...) are not padded.

A network's arrays reach the engines' compiled programs as traced data, not constants
(:meth:`NetworkGeometry.split` gives a :class:`NetworkTemplate`, hashable by its padded shape
only, and the arrays; :meth:`NetworkTemplate.bind` puts them back together as a
:class:`BoundNetwork` inside the program), so two networks with one template run one program.

Connectivity (:mod:`jaxfrac.physics.connectivity`) needs a planar face table: for a network it is
computed here by a half-edge traversal of the embedding at the reference positions
(:func:`planar_faces`). The spectral bound of the linearised dynamics is the lattice's
``LAMBDA_FACTOR = 6`` there; for a network it is computed once on the host from the unit-k
stiffness at rest (:func:`spectral_factors`).
"""

from __future__ import annotations

import functools
import hashlib
from typing import Protocol, runtime_checkable

import numpy as np

from .._errors import InputError
from . import connectivity as _connectivity
from .lattice import Lattice
from . import network as _network

#: The margin on a network's eigenvalue bounds (the bound is computed at rest; the springs turn
#: a little as the network deforms, and a 5% margin covers rotations of about 13 degrees).
SPECTRAL_MARGIN = 1.05


@runtime_checkable
class Geometry(Protocol):
    """What an engine needs of the structure it runs (attributes; all static, NumPy or float).

    layout: "grid" (the lattice's stencil) or "edges" (an edge list, in the engines' padded
    layout: edge_ij, edge_ref, edge_rest, edge_wall_weights, grid_wall_masks, wall_counts);
    particle_shape, spring_shape: the trailing shapes of particle (after the leading 2) and spring
    arrays; n_particles, n_springs; H0, W0; xy (N, 2), spring_ij (N_s, 2), wall (N,);
    rest: the rest lengths (1.0 on the lattice, an (N_s,) array on a network);
    threshold: per-spring threshold multipliers of the geometry, or None;
    initial_alive (N_s,), crack_springs; grid_xy ((2,) + particle_shape), particle_grid_index,
    spring_grid_index, grid_to_springs, grid_to_particles, springs_to_grid; n_faces, spring_faces
    (the planar dual: TOP = n_faces, BOTTOM = n_faces + 1); spectral_bound(k_max, t_max) and
    stability_factor; describe (one line for messages and checkpoints); c_engine (whether the
    C kernel runs it).
    """

    layout: str
    particle_shape: tuple
    spring_shape: tuple
    n_particles: int
    n_springs: int
    H0: float
    W0: float


def as_geometry(obj) -> Lattice | "NetworkGeometry":
    """The engines' geometry from what a user passes as ``lattice``: None (the paper's 51 x 50
    lattice), a :class:`jaxfrac.Lattice` (itself), a :class:`jaxfrac.physics.network.Network`
    (checked, then made a :class:`NetworkGeometry`, cached by content) or a NetworkGeometry."""
    if obj is None:
        return Lattice()
    if isinstance(obj, (Lattice, NetworkGeometry)):
        return obj
    if isinstance(obj, _network.Network):
        return _cached_geometry(_NetworkKey(obj))
    raise InputError(f"lattice must be a jaxfrac.Lattice or a spring network (jaxfrac.physics.network.Network), "
                     f"got {type(obj).__name__}")


def _digest(*arrays) -> str:
    h = hashlib.sha1()
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


class _NetworkKey:
    """A network hashed by its content (so equal networks share one NetworkGeometry)."""

    def __init__(self, net):
        self.net = net
        self.digest = _digest(net.xy, net.springs, net.wall, net.rest_length, net.crack, net.threshold,
                              np.float64(net.H0), np.float64(net.W0))

    def __hash__(self):
        return hash(self.digest)

    def __eq__(self, other):
        return isinstance(other, _NetworkKey) and other.digest == self.digest


@functools.lru_cache(maxsize=16)
def _cached_geometry(key: _NetworkKey) -> "NetworkGeometry":
    return NetworkGeometry(key.net)


def _pad_last(values, size: int, fill) -> np.ndarray:
    """``values`` (..., n) extended to (..., size) with ``fill`` (a copy)."""
    values = np.asarray(values)
    out = np.full(values.shape[:-1] + (size,), fill, values.dtype)
    out[..., :values.shape[-1]] = values
    return out


def _spectral_bound(factors, rest_min, k_max, t_max):
    """rho = Lambda_k k_max + Lambda_g T_max / l0_min (:meth:`NetworkGeometry.spectral_bound`)."""
    lk, lg = factors
    return lk * k_max + lg * (t_max / rest_min)


def padded_size(x: int) -> int:
    """The size bucket of ``x`` particles, springs or faces: ``x`` rounded up to a multiple of
    2^max(0, floor(log2 x) - 4), i.e. at most about 6% more (1409 -> 1472, 3151 -> 3200). Random
    networks of one builder size fall into one or two buckets."""
    x = int(x)
    g = 1 << max(0, x.bit_length() - 1 - 4)
    return -(-x // g) * g


class NetworkGeometry:
    """A :class:`jaxfrac.physics.network.Network` ready for the engines: NumPy arrays, its planar
    face table, its spectral bound, the engines' padded layout (module docstring). Hashable by
    content. Build it with :func:`as_geometry` (or directly: it checks the network). ``pad``:
    True (the size buckets of :func:`padded_size`), False (the network's own sizes), or
    (particles, springs, faces) to pad to (:func:`common_padding`: one shape for a set of
    networks, so that all of them run one compiled program)."""

    layout = "edges"
    c_engine = False

    def __init__(self, network, *, name: str = "network", pad: bool | tuple = True):
        net = _network.check(network, name)
        self.network = net
        self.xy = np.asarray(net.xy, np.float64)
        self.spring_ij = np.asarray(net.springs, np.int64)
        self.wall = np.asarray(net.wall, np.int64)
        self.rest = np.asarray(net.rest_length, np.float64)
        self.crack = np.asarray(net.crack, bool)
        self.threshold = None if net.threshold is None else np.asarray(net.threshold, np.float64)
        self.H0, self.W0 = float(net.H0), float(net.W0)
        P, S = len(self.xy), len(self.spring_ij)
        self.n_particles, self.n_springs = P, S
        self.particle_grid_index = np.arange(P)
        self.spring_grid_index = np.arange(S)
        i, j = self.spring_ij[:, 0], self.spring_ij[:, 1]
        self.ref_vectors = np.ascontiguousarray((self.xy[j] - self.xy[i]).T)  # (2, S)
        # wall stress weights on the x-force of each spring's first endpoint (docs/network.md):
        # left wall inwards is +x, right wall inwards -x; springs inside one wall count for none
        w = self.wall[self.spring_ij]
        weights = []
        for side in (-1, 1):
            first = (w[:, 0] == side) & (w[:, 1] != side)
            second = (w[:, 1] == side) & (w[:, 0] != side)
            weights.append(-side * (first.astype(float) - second.astype(float)))
        self.wall_weights = np.stack(weights)  # (2, S)
        self.wall_masks = np.stack([self.wall == -1, self.wall == 1])  # (2, P)
        self.initial_alive = ~self.crack
        self.crack_springs = np.flatnonzero(self.crack)
        # the engines' layout: padded to the size buckets, or to the sizes asked for
        if isinstance(pad, (tuple, list)):
            Pg, Sg, _ = (int(x) for x in pad)
            if Pg < P or Sg < S:
                raise InputError(f"{name}: padding {tuple(pad)} is smaller than the network ({P} particles, {S} springs)")
            self.pad = tuple(int(x) for x in pad)
        else:
            Pg, Sg = (padded_size(P), padded_size(S)) if pad else (P, S)
            self.pad = bool(pad)
        # the content and the layout (the face padding: its count, or -1 for buckets, -2 for none)
        faces = self.pad[2] if isinstance(self.pad, tuple) else -1 if self.pad else -2
        self.digest = _digest(self.xy, self.spring_ij, self.wall, self.rest, self.crack, self.threshold,
                              np.float64(self.H0), np.float64(self.W0), np.asarray((Pg, Sg, faces)))
        self.particle_shape, self.spring_shape = (Pg,), (Sg,)
        self.grid_xy = _pad_last(self.xy.T, Pg, 0.0)
        self.edge_ij = self.springs_to_grid(self.spring_ij.T).T  # padding springs (0, 0)
        self.edge_ref = np.stack([self.springs_to_grid(self.ref_vectors[0], 1.0), self.springs_to_grid(self.ref_vectors[1])])
        self.edge_rest = self.springs_to_grid(self.rest, 1.0)
        self.edge_wall_weights = self.springs_to_grid(self.wall_weights)
        self.grid_wall_masks = _pad_last(self.wall_masks, Pg, False)
        self.wall_counts = tuple(float(c) for c in self.wall_masks.sum(axis=1))  # particles per wall (Python floats)

    def __hash__(self):
        return hash(self.digest)

    def __eq__(self, other):
        return isinstance(other, NetworkGeometry) and other.digest == self.digest

    def __repr__(self):
        return f"NetworkGeometry({self.describe})"

    @property
    def describe(self) -> str:
        return f"network of {self.n_particles} particles, {self.n_springs} springs (sha1 {self.digest[:12]})"

    # grid <-> canonical: the identity, then the padding
    def springs_to_grid(self, values, fill=0):
        """(..., S) canonical spring values -> (..., S_g) (the padding ``fill``)."""
        return _pad_last(values, self.spring_shape[0], fill)

    def grid_to_springs(self, grid):
        """(..., S_g) -> (..., S) canonical order (NumPy and JAX arrays)."""
        return grid[..., :self.n_springs]

    def grid_to_particles(self, grid):
        """(..., 2, P_g) -> (..., P, 2) canonical particle order (NumPy and JAX arrays)."""
        grid = grid[..., :self.n_particles]
        return np.moveaxis(grid, -2, -1) if isinstance(grid, np.ndarray) else grid.swapaxes(-1, -2)

    def particles_to_grid(self, xy):
        """(P, 2) canonical particle values -> (2, P_g) (padding particles at their reference)."""
        g = self.grid_xy.copy()
        g[:, :self.n_particles] = np.asarray(xy).T
        return g

    @property
    def spring_xy(self) -> np.ndarray:
        """(S, 4) initial endpoint coordinates x1, y1, x2, y2."""
        ij = self.spring_ij
        return np.concatenate([self.xy[ij[:, 0]], self.xy[ij[:, 1]]], axis=1)

    def connected(self, alive) -> bool:
        """Reference wall-to-wall connectivity (host union-find, :func:`network.walls_connected`)."""
        return _network.walls_connected(self.network, alive)

    # ------------------------------------------------------------------ dual
    @functools.cached_property
    def _faces(self):
        """(n_faces, spring_faces) with the face count padded to its bucket (the extra faces
        belong to no spring; TOP and BOTTOM are renumbered to n_faces and n_faces + 1)."""
        n, faces = self._planar
        if isinstance(self.pad, tuple):
            m = self.pad[2]
            if m < n:
                raise InputError(f"network: padding to {m} faces, fewer than its {n}")
        else:
            m = padded_size(n + 2) - 2 if self.pad else n
        return m, np.where(faces >= n, faces - n + m, faces)

    @property
    def own_sizes(self) -> tuple[int, int, int]:
        """(particles, springs, faces) of the network itself, without padding."""
        return self.n_particles, self.n_springs, self._planar[0]

    @functools.cached_property
    def _planar(self):
        return planar_faces(self.xy, self.spring_ij, self.wall)

    @property
    def n_faces(self) -> int:
        return self._faces[0]

    @property
    def spring_faces(self) -> np.ndarray:
        return self._faces[1]

    # -------------------------------------------------------------- spectral
    @functools.cached_property
    def spectral(self) -> tuple[float, float]:
        """(Lambda_k, Lambda_g): the margin times lambda_max of the unit-k stiffness at rest,
        sum e e^T, and of the unit geometric stiffness, sum (1 - e e^T) (:func:`spectral_factors`)."""
        lk, lg = spectral_factors(self.xy, self.spring_ij)
        return SPECTRAL_MARGIN * lk, SPECTRAL_MARGIN * lg

    @property
    def stability_factor(self) -> float:
        """lambda_max <= stability_factor k_max / eta (the linear stiffness; the lattice's 6)."""
        return self.spectral[0]

    def spectral_bound(self, k_max, t_max):
        """rho >= |lambda_max| of the linearised dynamics: Lambda_k k_max + Lambda_g T_max / l0_min
        (a spring's Hessian is k e e^T + (T / l)(1 - e e^T), and l >= l0 in tension)."""
        return _spectral_bound(self.spectral, float(self.rest.min()), k_max, t_max)

    def split(self) -> tuple["NetworkTemplate", dict]:
        """The engines' view of the network as (static template, traced arrays): the template
        says only the padded shapes, the arrays (NumPy, and Python scalars, which a compiled
        program receives weakly typed, as it would a constant) the rest. A program compiled for
        one template runs every network with that template (:meth:`NetworkTemplate.bind`)."""
        arrays = dict(edge_ij=self.edge_ij.astype(np.int32), edge_ref=self.edge_ref, edge_rest=self.edge_rest,
                      edge_wall_weights=self.edge_wall_weights, grid_wall_masks=self.grid_wall_masks,
                      wall_counts=self.wall_counts, H0=self.H0, W0=self.W0,
                      n_particles=self.n_particles, spectral=tuple(self.spectral), rest_min=float(self.rest.min()))
        return NetworkTemplate(self.particle_shape, self.spring_shape, self.n_faces), arrays


def common_padding(networks) -> tuple[int, int, int]:
    """The padding (particles, springs, faces) that fits every one of ``networks`` (Networks or
    NetworkGeometries): the size buckets of the largest, so that ``NetworkGeometry(net,
    pad=common_padding(nets))`` of each runs one compiled program."""
    sizes = np.array([(g if isinstance(g, NetworkGeometry) else NetworkGeometry(g, pad=False)).own_sizes
                      for g in networks])
    P, S, F = (int(x) for x in sizes.max(axis=0))
    return padded_size(P), padded_size(S), padded_size(F + 2) - 2


class NetworkTemplate:
    """The static part of a network inside a compiled program: its padded shapes and face count
    (hashable by those only). :meth:`bind` joins it to the arrays of :meth:`NetworkGeometry.split`."""

    layout = "edges"
    c_engine = False

    def __init__(self, particle_shape: tuple, spring_shape: tuple, n_faces: int):
        self.particle_shape, self.spring_shape, self.n_faces = tuple(particle_shape), tuple(spring_shape), int(n_faces)

    def _key(self):
        return (self.particle_shape, self.spring_shape, self.n_faces)

    def __hash__(self):
        return hash(("NetworkTemplate",) + self._key())

    def __eq__(self, other):
        return isinstance(other, NetworkTemplate) and other._key() == self._key()

    def __repr__(self):
        return f"NetworkTemplate(particles {self.particle_shape[0]}, springs {self.spring_shape[0]}, faces {self.n_faces})"

    def bind(self, arrays: dict) -> "BoundNetwork":
        return BoundNetwork(self, arrays)


class BoundNetwork:
    """A network as a compiled program sees it: the template's shapes and face count (static),
    everything else traced (:meth:`NetworkGeometry.split`); the attributes the engines' loop
    reads of a :class:`NetworkGeometry`, with the same meaning. ``engine_tables``: the loop's
    per-spring and forest tables (:attr:`jaxfrac.engine.state.RunSpec._tables`), if the arrays
    hold them (their static forest ``depth`` is added here, from the face count)."""

    layout = "edges"
    c_engine = False

    def __init__(self, template: NetworkTemplate, arrays: dict):
        self.template = template
        self.particle_shape, self.spring_shape, self.n_faces = template.particle_shape, template.spring_shape, template.n_faces
        for name, value in arrays.items():
            setattr(self, name, value)
        if "engine_tables" in arrays:
            self.engine_tables = dict(arrays["engine_tables"], depth=_connectivity.forest_depth(self))

    def spectral_bound(self, k_max, t_max):
        """:meth:`NetworkGeometry.spectral_bound`, the same expression on the traced factors."""
        return _spectral_bound(self.spectral, self.rest_min, k_max, t_max)


def spectral_factors(xy, ij) -> tuple[float, float]:
    """lambda_max of K1 = sum over springs of the block Laplacian of e e^T (unit spring constants,
    e the spring's direction at rest) and of G1, the same with 1 - e e^T; free particles (the
    wall constraints only lower the bound: interlacing). Dense ``eigvalsh`` up to 2000 unknowns,
    else ``scipy.sparse.linalg.eigsh``."""
    xy, ij = np.asarray(xy, float), np.asarray(ij)
    P = len(xy)
    d = xy[ij[:, 1]] - xy[ij[:, 0]]
    e = d / np.linalg.norm(d, axis=1)[:, None]
    out = []
    for kind in ("k", "g"):
        blk = e[:, :, None] * e[:, None, :]
        if kind == "g":
            blk = np.eye(2)[None] - blk
        rows, cols, vals = [], [], []
        for a_end, b_end, sign in ((0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0), (1, 0, -1.0)):
            for a in range(2):
                for b in range(2):
                    rows.append(2 * ij[:, a_end] + a)
                    cols.append(2 * ij[:, b_end] + b)
                    vals.append(sign * blk[:, a, b])
        rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
        if 2 * P <= 2000:
            K = np.zeros((2 * P, 2 * P))
            np.add.at(K, (rows, cols), vals)
            lam = float(np.linalg.eigvalsh(K)[-1])
        else:
            from scipy.sparse import coo_matrix
            from scipy.sparse.linalg import eigsh

            K = coo_matrix((vals, (rows, cols)), shape=(2 * P, 2 * P)).tocsr()
            lam = float(eigsh(K, k=1, which="LA", return_eigenvectors=False, tol=1e-8)[0])
        out.append(lam)
    return out[0], out[1]


def planar_faces(xy, ij, wall) -> tuple[int, np.ndarray]:
    """The planar dual of a spring network: (n_faces, (S, 2) the two faces each spring separates).

    Faces are the cycles of the half-edge successor at the reference positions (arriving at v
    from u, leave by the next edge clockwise from v->u): bounded faces are traversed
    counter-clockwise, the outer face clockwise (the most negative signed area). Each wall is
    contracted into one body: a spring joining two particles of one wall is a self-loop (both
    its faces the same: cutting it changes nothing). The outer face of the walls' component is
    split into TOP and BOTTOM (indices n_faces and n_faces + 1), the two arcs of its boundary
    between the walls (TOP the one with the larger mean y), so that the walls are disconnected
    exactly when TOP and BOTTOM are joined through cut springs (planar duality).

    Refused (InputError, one line): an embedding that is not planar (Euler's formula fails on
    the walls' component: crossing springs), a wall whose particles are not joined into one
    piece by the wall's own springs, or a wall that is not one contiguous stretch of the outer
    boundary. Components that hold no wall particle get faces of their own (they cannot join the
    walls)."""
    xy, ij, wall = np.asarray(xy, float), np.asarray(ij, np.int64), np.asarray(wall)
    org, dst, face, cycles = _half_edge_faces(xy, ij)
    main_faces = _check_walls_component(xy, ij, wall, org, face)
    area = np.array([0.5 * np.sum(xy[org[c], 0] * xy[dst[c], 1] - xy[dst[c], 0] * xy[org[c], 1]) for c in cycles])
    outer = main_faces[np.argmin(area[main_faces])]
    walk, arc, top_arc = _outer_arcs(xy, wall, org, dst, cycles[outer])
    # number the faces: every face but the walls' outer one, in order; then TOP, BOTTOM
    index = -np.ones(len(cycles), np.int64)
    keep = np.flatnonzero(np.arange(len(cycles)) != outer)
    index[keep] = np.arange(len(keep))
    n_faces = len(keep)
    TOP, BOTTOM = n_faces, n_faces + 1
    hf = index[face]
    hf[walk] = np.where(arc == top_arc, TOP, BOTTOM)
    faces = np.stack([hf[0::2], hf[1::2]], axis=1)
    same_wall = (wall[ij[:, 0]] == wall[ij[:, 1]]) & (wall[ij[:, 0]] != 0)
    # a wall's own spring is a self-loop: both sides its side away from the walls' outer face
    inner_side = np.where(faces[:, 0] >= n_faces, faces[:, 1], faces[:, 0])
    faces[same_wall] = inner_side[same_wall, None]
    return n_faces, faces


def _half_edge_faces(xy, ij):
    """The faces of the half-edge successor (planar_faces): half-edge 2 s is spring s from i to
    j, 2 s + 1 from j to i; returns (origin, destination, the face of every half-edge, each
    face's half-edges in order)."""
    P, S = len(xy), len(ij)
    org = np.empty(2 * S, np.int64)
    dst = np.empty(2 * S, np.int64)
    org[0::2], dst[0::2] = ij[:, 0], ij[:, 1]
    org[1::2], dst[1::2] = ij[:, 1], ij[:, 0]
    ang = np.arctan2(xy[dst, 1] - xy[org, 1], xy[dst, 0] - xy[org, 0])
    order = np.lexsort((ang, org))  # by origin, then counter-clockwise
    deg = np.bincount(org, minlength=P)
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    rank = np.empty(2 * S, np.int64)
    rank[order] = np.arange(2 * S) - start[org[order]]
    twin = np.arange(2 * S) ^ 1
    v = dst
    nxt = order[start[v] + (rank[twin] - 1) % deg[v]]
    face = -np.ones(2 * S, np.int64)
    cycles = []
    for h0 in range(2 * S):
        if face[h0] >= 0:
            continue
        f = len(cycles)
        cyc = []
        h = h0
        while face[h] < 0:
            face[h] = f
            cyc.append(h)
            h = nxt[h]
        cycles.append(np.array(cyc))
    return org, dst, face, cycles


def _roots(n: int, pairs) -> np.ndarray:
    """The component root of each of n items joined by ``pairs`` (union-find, path halving)."""
    parent = np.arange(n)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in pairs:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    return np.array([find(a) for a in range(n)], np.int64)


def _check_walls_component(xy, ij, wall, org, face) -> np.ndarray:
    """The faces of the walls' component (the left wall's), after the checks planar_faces
    refuses on: Euler's formula on that component, each wall one piece by its own springs."""
    P = len(xy)
    comp = _roots(P, ij)
    main = comp[np.flatnonzero(wall == -1)[0]]
    main_faces = np.unique(face[comp[org] == main])
    deg = np.bincount(org, minlength=P)
    V = int(np.sum((comp == main) & (deg > 0)))
    E = int(np.sum(comp[ij[:, 0]] == main))
    if V - E + len(main_faces) != 2:
        raise InputError(f"the network is not planar at its reference positions (Euler: V - E + F = "
                         f"{V - E + len(main_faces)}, not 2; crossing springs?): the engines' connectivity "
                         f"needs a planar network")
    for side, word in ((-1, "left"), (1, "right")):
        members = np.flatnonzero(wall == side)
        inner = ij[(wall[ij[:, 0]] == side) & (wall[ij[:, 1]] == side)]
        if len(set(_roots(P, inner)[members].tolist())) != 1:
            raise InputError(f"the {word} wall's particles are not joined into one piece by springs of the wall: "
                             f"the engines' connectivity needs each wall to be one piece")
    return main_faces


def _outer_arcs(xy, wall, org, dst, walk):
    """The walls' outer face split between the walls: (its half-edges rotated to start just after
    the left wall's stretch, each one's arc (0: left -> right, 1: right -> left, -1: inside a
    wall), the arc with the larger mean y). Refused: a wall that is not one contiguous stretch
    of that face."""
    lab = wall[org[walk]]
    m = len(walk)
    for side, word in ((-1, "left"), (1, "right")):
        isw = lab == side
        runs = int(np.sum(isw & ~np.roll(isw, 1)))
        if runs != 1:
            raise InputError(f"the {word} wall is not one contiguous stretch of the network's outer boundary "
                             f"({runs} stretches): the engines' connectivity needs each wall on the boundary, in one piece")
    isl = lab == -1
    last_left = np.flatnonzero(isl & ~np.roll(isl, -1))[0]  # the stretch's last vertex
    walk = np.roll(walk, -last_left)
    lab = wall[org[walk]]
    arc = np.zeros(m, np.int64)
    seen_right = False
    for q in range(m):
        a, b = lab[q], wall[dst[walk[q]]]
        if a == b and a != 0:
            arc[q] = -1
            if a == 1:
                seen_right = True
            continue
        if a == 1:
            seen_right = True
        arc[q] = 1 if seen_right else 0
    ys = [np.mean(xy[np.concatenate([org[walk[arc == g]], dst[walk[arc == g]]]), 1]) for g in (0, 1)]
    return walk, arc, 0 if ys[0] > ys[1] else 1
