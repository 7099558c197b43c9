"""Any spring network as data: particles, springs, walls, the initial crack, and its observables.

A :class:`Network` holds the reference geometry of a spring network (units of the paper's
natural spring length l0 = 1): particle positions, springs as index pairs with a rest length
(and optionally a breaking threshold) each, the two rigid walls as a label per particle, the
initial crack as a spring mask, and the normalisations H0 and W0. The paper's lattice
(:class:`jaxfrac.Lattice`) is one such network (:func:`from_lattice`, :func:`triangular` with
``angle=0``); :func:`triangular` with ``angle=90`` and :func:`random` are others. Files in and
out are :mod:`jaxfrac.network_io`; the definitions are written out in ``docs/network.md``.

The observables (:func:`spring_lengths`, :func:`tensions`, :func:`elastic_energy`,
:func:`wall_stress`, :func:`stress`, :func:`strain`, :func:`forces`) are pure ``jax.numpy``
functions of particle *displacements* ``u`` from the reference positions (the engines' state
convention, :mod:`jaxfrac.physics.forces`), differentiable in ``u``, the spring constants and
the network's float leaves. On the paper's lattice they equal the grid formulation's
(:func:`jaxfrac.physics.forces.grid_eval`) to rounding.

The builders and :func:`check` are NumPy (static structure, built once on the host). The
pure-JAX engine, the quasi-static model, the diffrax methods, reverse mode and the static
response run any network (:func:`jaxfrac.physics.geometry.as_geometry` makes its engine
geometry); the C engine runs the paper's lattice only (docs/network.md).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._errors import InputError
from .lattice import SQRT3_2, Lattice

#: Builder names (what ``jaxfrac network export NAME`` and, later, ``--network NAME`` take).
BUILDERS = ("triangular", "triangular90", "random")


def _xp(a):
    return np if isinstance(a, np.ndarray) else jnp


class Network(eqx.Module):
    """A spring network with two rigid walls (a pytree: every field is a leaf).

    Lengths are in units of l0 = 1 (the paper's natural spring length). The spring vector of
    spring s points from particle ``springs[s, 0]`` to particle ``springs[s, 1]``.

    Args:
        xy: (P, 2) reference (initial) positions of the particles.
        springs: (S, 2) int, the two particles each spring joins.
        wall: (P,) int, -1 for a particle of the left wall, +1 of the right wall, 0 free.
        rest_length: (S,) rest length l0 of each spring; default the initial distances.
        crack: (S,) bool, the springs cut before a run (the initial crack); default none.
        threshold: (S,) breaking threshold of each spring in units of sigma* (the criterion's
            quantity at which it breaks), or None: the run's one threshold for every spring.
        H0: the stress normalisation (a height); default the particles' extent in y.
        W0: the initial wall-to-wall distance; default the distance between the walls' mean x.
    """

    xy: Float[Array, "P 2"]
    springs: Int[Array, "S 2"]
    wall: Int[Array, " P"]
    rest_length: Float[Array, " S"]
    crack: Bool[Array, " S"]
    threshold: Float[Array, " S"] | None
    H0: Float[Array, ""] | float
    W0: Float[Array, ""] | float

    def __init__(self, xy, springs, wall, rest_length=None, crack=None, threshold=None, H0=None, W0=None):
        xy = xy if isinstance(xy, jax.Array) else np.asarray(xy, float)
        springs = springs if isinstance(springs, jax.Array) else np.asarray(springs)
        wall = wall if isinstance(wall, jax.Array) else np.asarray(wall)
        xp = _xp(xy)
        if rest_length is None:
            rest_length = _distances(xy, springs)
        elif not isinstance(rest_length, jax.Array):
            rest_length = np.asarray(rest_length, float)
        if crack is None:
            crack = np.zeros(len(springs), bool)
        elif not isinstance(crack, jax.Array):
            crack = np.asarray(crack, bool)
        if threshold is not None and not isinstance(threshold, jax.Array):
            threshold = np.asarray(threshold, float)
        shaped = xy.ndim == 2 and xy.shape[1] == 2 and len(xy) > 0  # (else NaN defaults: check() names the fault)
        if H0 is None:
            H0 = xp.max(xy[:, 1]) - xp.min(xy[:, 1]) if shaped else math.nan
        if W0 is None:
            W0 = _wall_x(xy, wall, 1) - _wall_x(xy, wall, -1) if shaped and wall.shape == xy.shape[:1] else math.nan
        self.xy, self.springs, self.wall = xy, springs, wall
        self.rest_length, self.crack, self.threshold = rest_length, crack, threshold
        self.H0 = float(H0) if isinstance(H0, (np.ndarray, np.generic, float, int)) else H0
        self.W0 = float(W0) if isinstance(W0, (np.ndarray, np.generic, float, int)) else W0

    @property
    def n_particles(self) -> int:
        return int(self.xy.shape[0])

    @property
    def n_springs(self) -> int:
        return int(self.springs.shape[0])

    @property
    def spring_ij(self):
        """(S, 2) the springs' particle indices (the name :class:`jaxfrac.Lattice` uses)."""
        return self.springs

    @property
    def crack_springs(self) -> np.ndarray:
        """Indices of the initially cut springs (ascending)."""
        return np.flatnonzero(np.asarray(self.crack))

    @property
    def initial_alive(self):
        """(S,) bool: springs present at the start of a run (all but the crack)."""
        return ~self.crack

    @property
    def wall_springs(self):
        """(S,) int: -1 / +1 for springs joining the left / right wall to a particle outside it
        (the springs of that wall's stress), else 0; a spring straight from one wall to the
        other counts for both walls' stress and is marked -1 here."""
        left = _wall_crossing(self.wall, self.springs, -1)
        right = _wall_crossing(self.wall, self.springs, 1)
        return np.where(np.asarray(left), -1, np.where(np.asarray(right), 1, 0))


def _distances(xy, springs):
    """(S,) initial spring lengths; NaN for a spring whose indices are not particles' (NumPy
    networks), so that building a bad network succeeds and check() names its fault."""
    if isinstance(xy, np.ndarray) and isinstance(springs, np.ndarray):
        if springs.ndim != 2 or springs.shape[-1:] != (2,) or xy.ndim != 2 or not np.issubdtype(springs.dtype, np.integer):
            return np.full(len(springs), np.nan)
        ok = ((springs >= 0) & (springs < len(xy))).all(1)
        s = np.where(ok[:, None], springs, 0)
        return np.where(ok, np.linalg.norm(xy[s[:, 1]] - xy[s[:, 0]], axis=1), np.nan)
    return jnp.linalg.norm(xy[springs[:, 1]] - xy[springs[:, 0]], axis=1)


def _wall_x(xy, wall, side):
    """Mean x of the particles of one wall (side -1 left, +1 right); xy (P, 2) or x (P,)."""
    xp = _xp(xy)
    x = xy[:, 0] if xy.ndim == 2 else xy
    m = wall == side
    return xp.sum(xp.where(m, x, 0.0)) / xp.maximum(xp.sum(m), 1)


def _wall_crossing(wall, springs, side):
    """(S,) bool: springs with exactly one endpoint on the wall ``side``."""
    w = wall[springs]
    return (w[:, 0] == side) != (w[:, 1] == side)


# --------------------------------------------------------------------------- checks
def check(net: Network, name: str = "network") -> Network:
    """Refuse a bad network with one line (:class:`jaxfrac.InputError`); returns ``net``.

    Checked: shapes and dtypes, finite values, particle indices in range, no spring joining a
    particle to itself, no zero-length spring (initial distance or rest length), no duplicate
    spring (either orientation), both walls present, and the two walls joined by a path of
    springs outside the initial crack (the walls being rigid bodies). ``name`` prefixes the
    message (a file's path, say).
    """

    def bad(msg):
        raise InputError(f"{name}: {msg}")

    _check_arrays(net, bad)
    _check_values(net, bad)
    for side, word in ((-1, "left"), (1, "right")):
        if not (np.asarray(net.wall) == side).any():
            bad(f"no particle of the {word} wall (wall == {side:+d})")
    for field in ("H0", "W0"):
        if not float(getattr(net, field)) > 0:
            bad(f"{field} must be positive, got {float(getattr(net, field)):g}")
    if not walls_connected(net):
        bad("the walls are not connected by springs at the start (outside the initial crack)")
    return net


def _check_arrays(net: Network, bad) -> None:
    """check's shapes and dtypes: (P, 2) float xy, (S, 2) integer springs, (P,) integer wall
    labels, and the optional per-spring fields' (S,) shapes and kinds."""
    xy, sp, wall = (np.asarray(a) for a in (net.xy, net.springs, net.wall))
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 2:
        bad(f"xy must have shape (P, 2) with P >= 2, got {xy.shape}")
    if not np.issubdtype(xy.dtype, np.floating):
        bad(f"xy must be floating point, got {xy.dtype}")
    P = xy.shape[0]
    if sp.ndim != 2 or sp.shape[1] != 2 or sp.shape[0] < 1:
        bad(f"springs must have shape (S, 2) with S >= 1, got {sp.shape}")
    if not np.issubdtype(sp.dtype, np.integer):
        bad(f"springs must be integer particle indices, got {sp.dtype}")
    S = sp.shape[0]
    if wall.shape != (P,):
        bad(f"wall must have shape ({P},) (one label per particle), got {wall.shape}")
    if not np.issubdtype(wall.dtype, np.integer):
        bad(f"wall must be integers in {{-1, 0, 1}}, got {wall.dtype}")
    for field, want in (("rest_length", float), ("crack", bool), ("threshold", float)):
        a = getattr(net, field)
        if a is None:
            continue
        a = np.asarray(a)
        if a.shape != (S,):
            bad(f"{field} must have shape ({S},) (one value per spring), got {a.shape}")
        if want is bool and a.dtype != bool:
            bad(f"crack must be boolean, got {a.dtype}")
        if want is float and not np.issubdtype(a.dtype, np.floating):
            bad(f"{field} must be floating point, got {a.dtype}")


def _check_values(net: Network, bad) -> None:
    """check's values: wall labels in {-1, 0, 1}, indices in range, no self-joined or duplicate
    spring, finite numbers, no zero-length spring, rest lengths and thresholds > 0."""
    xy, sp, wall = (np.asarray(a) for a in (net.xy, net.springs, net.wall))
    P = xy.shape[0]
    bad_label = np.flatnonzero(~np.isin(wall, (-1, 0, 1)))
    if bad_label.size:
        bad(f"wall label {int(wall[bad_label[0]])} of particle {int(bad_label[0])} is not -1, 0 or 1")
    out = np.flatnonzero(((sp < 0) | (sp >= P)).any(1))
    if out.size:
        s = int(out[0])
        bad(f"spring {s} joins particles {int(sp[s, 0])} and {int(sp[s, 1])}: index out of range [0, {P})")
    loop = np.flatnonzero(sp[:, 0] == sp[:, 1])
    if loop.size:
        bad(f"spring {int(loop[0])} joins particle {int(sp[loop[0], 0])} to itself")
    for field in ("xy", "rest_length", "threshold", "H0", "W0"):
        a = getattr(net, field)
        if a is None:
            continue
        a = np.asarray(a, float)
        if not np.isfinite(a).all():
            where = f" (first at entry {int(np.argwhere(~np.isfinite(a))[0][0])})" if a.ndim else ""
            bad(f"{field} holds NaN or infinity{where}")
    length = np.linalg.norm(xy[sp[:, 1]] - xy[sp[:, 0]], axis=1)
    zero = np.flatnonzero(length == 0)
    if zero.size:
        s = int(zero[0])
        bad(f"spring {s} has zero length (particles {int(sp[s, 0])} and {int(sp[s, 1])} coincide)")
    rest = np.asarray(net.rest_length)
    nonpos = np.flatnonzero(rest <= 0)
    if nonpos.size:
        bad(f"spring {int(nonpos[0])} has rest length {rest[nonpos[0]]:g} (must be > 0)")
    if net.threshold is not None:
        thr = np.asarray(net.threshold)
        nonpos = np.flatnonzero(thr <= 0)
        if nonpos.size:
            bad(f"spring {int(nonpos[0])} has threshold {thr[nonpos[0]]:g} (must be > 0)")
    pair = np.sort(sp, axis=1)
    _, first, count = np.unique(pair, axis=0, return_index=True, return_counts=True)
    if (count > 1).any():
        a, b = pair[first[count > 1][0]]
        dup = np.flatnonzero((pair == (a, b)).all(1))
        bad(f"springs {int(dup[0])} and {int(dup[1])} both join particles {int(a)} and {int(b)}")


def walls_connected(net: Network, alive=None) -> bool:
    """Whether a path of alive springs (default: all but the initial crack) joins the walls.

    Union-find over the spring graph (NumPy, host): each wall is one rigid body, so the walls
    are connected when one cluster holds particles of both.
    """
    sp = np.asarray(net.springs)
    wall = np.asarray(net.wall)
    alive = ~np.asarray(net.crack) if alive is None else np.asarray(alive, bool)
    parent = np.arange(len(wall))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in sp[alive]:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    roots = np.array([find(a) for a in range(len(wall))])
    return bool(np.intersect1d(roots[wall == -1], roots[wall == 1]).size)


# --------------------------------------------------------------------------- crack
def paper_crack_depth(n: float) -> float:
    """The depth of the paper's crack on a lattice of n rows: round(0.4 n) diagonal springs,
    two per unit of height, so round(0.4 n) / 2 (10 for n = 50)."""
    return round(0.4 * n) / 2.0


def crack_mask(xy, springs, x: float, depth: float, y_top: float | None = None) -> np.ndarray:
    """(S,) bool: the springs crossing the vertical segment at ``x`` from ``y_top`` (default the
    top edge, the particles' largest y) down to ``y_top - depth``.

    A spring crosses when its endpoints lie strictly on opposite sides of the line x and the
    point where it meets the line lies within the segment (ends included). A particle exactly
    on the segment would make "crossing" ambiguous: it is refused (move ``x``).
    """
    xy, springs = np.asarray(xy, float), np.asarray(springs)
    top = xy[:, 1].max() if y_top is None else float(y_top)
    bottom = top - float(depth)
    on = np.flatnonzero((xy[:, 0] == x) & (xy[:, 1] >= bottom) & (xy[:, 1] <= top))
    if on.size:
        raise InputError(f"the crack segment x = {x:g} passes through particle {int(on[0])}; choose another x")
    a, b = xy[springs[:, 0]], xy[springs[:, 1]]
    side = (a[:, 0] - x) * (b[:, 0] - x) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (x - a[:, 0]) / (b[:, 0] - a[:, 0])
    y = a[:, 1] + t * (b[:, 1] - a[:, 1])
    return side & (y >= bottom) & (y <= top)


def with_crack(net: Network, x: float | None = None, depth: float | None = None) -> Network:
    """The network with its crack set to the springs crossing a vertical segment from the top
    edge down to ``depth`` at ``x`` (:func:`crack_mask`).

    Defaults: ``x`` midway between the walls' mean x (the middle of the network); ``depth`` the
    paper's for a lattice of the network's height, :func:`paper_crack_depth` (H0 + 1), i.e.
    round(0.4 (H0 + 1)) / 2 (10 for H0 = 49). ``depth=0`` removes the crack.
    """
    xy, wall = np.asarray(net.xy), np.asarray(net.wall)
    if x is None:
        x = 0.5 * (_wall_x(xy, wall, -1) + _wall_x(xy, wall, 1))
    if depth is None:
        depth = paper_crack_depth(float(net.H0) + 1.0)
    crack = crack_mask(xy, net.springs, x, depth) if depth > 0 else np.zeros(net.n_springs, bool)
    return eqx.tree_at(lambda n: n.crack, net, crack)


# --------------------------------------------------------------------------- builders
def from_lattice(lattice: Lattice) -> Network:
    """The paper's lattice as a network: :class:`jaxfrac.Lattice`'s canonical particle and
    spring orders (the order every result names springs by), its walls (columns 0 and C-1), its
    crack, H0 = n - 1 and W0 = (C - 1) sqrt(3)/2. Rest lengths 1 (exactly)."""
    crack = np.zeros(lattice.n_springs, bool)
    crack[lattice.crack_springs] = True
    return Network(lattice.xy, lattice.spring_ij, lattice.wall, np.ones(lattice.n_springs), crack,
                   None, lattice.H0, lattice.W0)


def _triangular0(C: int, n: int):
    """Particles and springs of the paper's lattice, built from MODEL.md's rules in the
    canonical order documented in :mod:`jaxfrac.physics.lattice` (columns bottom to top;
    springs: every vertical, then every lower diagonal, then every upper diagonal, each
    family by strip, then row)."""
    pid = {}
    xy = []
    for c in range(C):
        for j in range(n - c % 2):
            pid[c, j] = len(xy)
            xy.append((c * SQRT3_2, j + (c % 2) / 2.0))
    vertical = [(pid[c, j], pid[c, j + 1]) for c in range(C) for j in range(n - c % 2 - 1)]
    lower, upper = [], []
    for s in range(C - 1):
        o, e = (s, s + 1) if s % 2 else (s + 1, s)  # the strip's odd and even column
        for j in range(n - 1):
            lower.append((pid[o, j], pid[e, j]))
            upper.append((pid[o, j], pid[e, j + 1]))
    xy = np.array(xy)
    wall = np.where(xy[:, 0] == 0, -1, np.where(np.isclose(xy[:, 0], (C - 1) * SQRT3_2), 1, 0))
    return xy, np.array(vertical + lower + upper), wall


def _triangular90(rows: int, m: int):
    """Rows r = 0..rows-1 at y = r sqrt(3)/2; even rows m particles at x = 0..m-1, odd rows m-1
    at x = 1/2..m-3/2; springs: every horizontal one (row by row, left to right), then the
    diagonals between rows r and r+1 (by r, then left to right). Walls: the first and last
    particle of every row."""
    pid = {}
    xy = []
    for r in range(rows):
        for i in range(m - r % 2):
            pid[r, i] = len(xy)
            xy.append((i + (r % 2) / 2.0, r * SQRT3_2))
    horizontal = [(pid[r, i], pid[r, i + 1]) for r in range(rows) for i in range(m - r % 2 - 1)]
    diagonal = []
    for r in range(rows - 1):
        if r % 2 == 0:  # (r, i) at x = i; above at x = i -+ 1/2: (r+1, i-1) and (r+1, i)
            for i in range(m):
                diagonal += [(pid[r, i], pid[r + 1, q]) for q in (i - 1, i) if 0 <= q < m - 1]
        else:  # (r, i) at x = i + 1/2; above at x = i, i + 1
            for i in range(m - 1):
                diagonal += [(pid[r, i], pid[r + 1, q]) for q in (i, i + 1)]
    wall = np.zeros(len(xy), int)
    for r in range(rows):
        wall[pid[r, 0]], wall[pid[r, m - r % 2 - 1]] = -1, 1
    return np.array(xy), np.array(horizontal + diagonal), wall


def triangular(C: int = 51, n: int = 50, angle: int = 0, *, crack: bool = True,
               crack_depth: float | None = None, crack_x: float | None = None) -> Network:
    """A triangular network of unit springs, the paper's size by default.

    ``angle=0``: the paper's lattice, :class:`jaxfrac.Lattice` (C, n) exactly: the same
    particles, springs in the same order, walls, crack (the springs crossing the vertical
    segment midway across strip C//2 - 2, from the top down to :func:`paper_crack_depth` (n):
    the round(0.4 n) highest diagonals of that strip), H0 = n - 1, W0 = (C - 1) sqrt(3)/2.

    ``angle=90``: the lattice turned by 90 degrees, in a box of about the same size: rows of
    horizontal springs sqrt(3)/2 apart, R = round((n - 1) / (sqrt(3)/2)) + 1 rows alternating
    m and m - 1 particles with m = round((C - 1) sqrt(3)/2 + 3/2) (so W0, m - 3/2 for an even
    R, is within 1/2 of the paper's W0; 58 rows of 45 and 44, 2581 particles, for the
    defaults). Each wall is the first / last particle of every row (a zigzag: x = 0 and 1/2 on
    the left). H0 = (R - 1) sqrt(3)/2 (the extent in y), W0 the distance between the walls'
    mean x (the defaults of :class:`Network`). The crack:
    the springs crossing the vertical segment at a quarter spacing right of the middle
    (the middle itself holds particles) from the top down to the paper's depth
    :func:`paper_crack_depth` (n).

    ``crack_x`` and ``crack_depth`` override the crack's place and depth; ``crack=False``: none.
    """
    if angle not in (0, 90):
        raise InputError(f"triangular: angle must be 0 or 90, got {angle!r}")
    for v, what in ((C, "C"), (n, "n")):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < (6 if what == "C" else 4):
            raise InputError(f"triangular: {what} must be an integer >= {6 if what == 'C' else 4}, got {v!r}")
    depth = paper_crack_depth(n) if crack_depth is None else float(crack_depth)
    if angle == 0:
        xy, springs, wall = _triangular0(C, n)
        x = (C // 2 - 2 + 0.5) * SQRT3_2 if crack_x is None else crack_x
        net = Network(xy, springs, wall, np.ones(len(springs)), None, None, float(n - 1), (C - 1) * SQRT3_2)
    else:
        rows = round((n - 1) / SQRT3_2) + 1
        m = round((C - 1) * SQRT3_2 + 1.5)
        xy, springs, wall = _triangular90(rows, m)
        x = (m - 1) / 2.0 + 0.25 if crack_x is None else crack_x
        net = Network(xy, springs, wall, np.ones(len(springs)), None, None, (rows - 1) * SQRT3_2, None)
    if crack and depth > 0:
        net = eqx.tree_at(lambda q: q.crack, net, crack_mask(xy, springs, x, depth))
    return net


def _rng(seed) -> np.random.Generator:
    """A NumPy generator from an integer seed or a JAX PRNG key (typed or raw uint32)."""
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return np.random.default_rng(int(seed))
    key = jnp.asarray(seed) if not isinstance(seed, jax.Array) else seed
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.random.default_rng(np.asarray(key).astype(np.uint32).ravel().tolist())


def _poisson_disc(width, height, r, fixed, rng, tries=30):
    """Bridson's Poisson-disc sampling of [0, width] x [0, height] at minimum spacing r,
    started from (and respecting) the ``fixed`` points (at least one); returns the new points
    only. Candidates are drawn uniformly in the annulus [r, 2r] around a random active point,
    ``tries`` at once; a point with no acceptable candidate retires."""
    cell = r / math.sqrt(2)
    gw, gh = int(width / cell) + 1, int(height / cell) + 1
    grid = -np.ones((gw + 4, gh + 4), int)  # padded by 2 cells on every side
    cap = len(fixed) + int(2 * (width + 1) * (height + 1) / (r * r)) + 16
    pts = np.empty((cap + 1, 2))
    pts[cap] = np.inf  # grid entries -1 read this far-away point
    count = 0

    def cell_of(p):
        return min(int(p[0] / cell), gw - 1) + 2, min(int(p[1] / cell), gh - 1) + 2

    def add(p):
        nonlocal count
        pts[count] = p
        grid[cell_of(p)] = count
        count += 1

    for p in np.asarray(fixed, float):
        add(p)
    n_fixed = count
    active = list(range(count))
    off = np.arange(-2, 3)
    while active:
        slot = rng.integers(len(active))
        a = active[slot]
        rad = r * np.sqrt(rng.uniform(1.0, 4.0, tries))  # uniform in the annulus [r, 2r]
        phi = rng.uniform(0.0, 2 * np.pi, tries)
        cand = pts[a] + np.stack([rad * np.cos(phi), rad * np.sin(phi)], 1)
        inside = (cand[:, 0] >= 0) & (cand[:, 0] <= width) & (cand[:, 1] >= 0) & (cand[:, 1] <= height)
        cand = cand[inside]
        if cand.size:
            gx = np.minimum((cand[:, 0] / cell).astype(int), gw - 1) + 2
            gy = np.minimum((cand[:, 1] / cell).astype(int), gh - 1) + 2
            block = grid[gx[:, None, None] + off[None, :, None], gy[:, None, None] + off[None, None, :]]
            near = pts[block.reshape(len(cand), -1)]
            ok = (((near - cand[:, None, :]) ** 2).sum(-1) >= r * r).all(1)
            if ok.any():
                add(cand[np.argmax(ok)])
                active.append(count - 1)
                continue
        active[slot] = active[-1]
        active.pop()
    return pts[n_fixed:count].copy()


def random(C: int = 51, n: int = 50, *, seed=0, min_spacing: float = 0.7, crack: bool = True,
           crack_depth: float | None = None, crack_x: float | None = None) -> Network:
    """A random (Delaunay) network in the box of the paper's lattice of size (C, n).

    Points, in the box [0, W0] x [0, n - 1] with W0 = (C - 1) sqrt(3)/2:

    * two straight walls of n particles each, at x = 0 (left) and x = W0 (right),
      y = 0, 1, ..., n - 1 (unit spacing, as the paper's wall columns);
    * straight bottom and top edges, y = 0 and y = n - 1, of m - 1 free particles evenly
      spaced between the walls, m = round(W0) made odd (so the network's outline is the box,
      with no slivers, and no edge particle lies on the middle line where the default crack is);
    * inside, a Poisson-disc set (Bridson's algorithm) with minimum spacing ``min_spacing``
      from each other and from the particles above. The mean spring length is about
      1.42 ``min_spacing``: the default 0.7 gives 1.00 (+- 0.01 over seeds) and about 2700
      particles (the paper's lattice: 2525).

    Springs: the edges of the points' Delaunay triangulation (``scipy.spatial.Delaunay``),
    the walls' own edges included (they exert no net force on their rigid wall). A triangle
    with a circumradius over 2 ``min_spacing`` (a degenerate one; a near-maximal Poisson-disc
    set has circumradii up to about 1.2 ``min_spacing``) is dropped. Rest lengths: the initial
    distances. H0 = n - 1, W0 = (C - 1) sqrt(3)/2. Crack: :func:`with_crack` (the middle, the
    paper's depth for n) unless ``crack_x`` / ``crack_depth`` say otherwise.

    Particle order: by x, then y; springs: by first, then second particle (first < second).
    ``seed``: an integer or a JAX PRNG key (the same seed, the same network).
    """
    from scipy.spatial import Delaunay

    if not (0.3 <= min_spacing <= 0.95):
        raise InputError(f"random: min_spacing must lie in [0.3, 0.95], got {min_spacing}")
    for v, what, lo in ((C, "C", 6), (n, "n", 4)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
            raise InputError(f"random: {what} must be an integer >= {lo}, got {v!r}")
    rng = _rng(seed)
    W, H = (C - 1) * SQRT3_2, float(n - 1)
    yw = np.arange(n, dtype=float)
    m = max(int(round(W)), 2)
    m += m % 2 == 0  # an odd number of intervals: no edge particle on the middle line (the default crack)
    xs = np.linspace(0.0, W, m + 1)[1:-1]
    fixed = np.concatenate([np.stack([np.zeros(n), yw], 1), np.stack([np.full(n, W), yw], 1),
                            np.stack([xs, np.zeros_like(xs)], 1), np.stack([xs, np.full_like(xs, H)], 1)])
    inner = _poisson_disc(W, H, min_spacing, fixed, rng)
    inner = inner[(inner[:, 0] > 0) & (inner[:, 0] < W)]  # the walls' lines hold wall particles only
    xy = np.concatenate([fixed, inner])
    xy = xy[np.lexsort((xy[:, 1], xy[:, 0]))]
    wall = np.where(xy[:, 0] == 0, -1, np.where(xy[:, 0] == W, 1, 0))
    tri = Delaunay(xy).simplices
    a, b, c = (xy[tri[:, i]] for i in range(3))
    la, lb, lc = (np.linalg.norm(p - q, axis=1) for p, q in ((b, c), (c, a), (a, b)))
    area2 = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    tri = tri[la * lb * lc <= 2 * min_spacing * 2 * area2]  # circumradius la lb lc / (2 area2)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    springs = np.unique(edges, axis=0)
    net = Network(xy, springs, wall, None, None, None, H, W)
    if crack:
        net = with_crack(net, crack_x, paper_crack_depth(n) if crack_depth is None else crack_depth)
    return net


def build(name: str, C: int = 51, n: int = 50, *, seed=0, **options) -> Network:
    """A builder by name: ``triangular`` (angle 0, the paper's lattice), ``triangular90``, or
    ``random`` (``seed`` and ``min_spacing``); ``options`` go to the builder (crack options)."""
    if name == "triangular":
        return triangular(C, n, options.pop("angle", 0), **options)
    if name == "triangular90":
        return triangular(C, n, 90, **options)
    if name == "random":
        return random(C, n, seed=seed, **options)
    raise InputError(f"unknown network builder {name!r}; choose one of {', '.join(BUILDERS)}")


# --------------------------------------------------------------------------- observables
def _length(d):
    """|d| with |d|^2 floored at the dtype's smallest normal (as forces._length): a cut spring
    whose ends coincide then gives zero force, not NaN."""
    return jnp.sqrt(jnp.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, jnp.finfo(d.dtype).tiny))


def spring_vectors(net: Network, u: Float[Array, "P 2"]) -> Float[Array, "S 2"]:
    """Current spring vectors (first -> second endpoint) at displacements ``u`` (P, 2) from the
    reference positions: (reference vector) + (difference of displacements), in u's dtype."""
    u = jnp.asarray(u)
    i, j = net.springs[:, 0], net.springs[:, 1]
    ref = jnp.asarray(net.xy, u.dtype)
    return (ref[j] - ref[i]) + (u[j] - u[i])


def spring_lengths(net: Network, u: Float[Array, "P 2"]) -> Float[Array, " S"]:
    """(S,) current spring lengths (units of l0 = 1)."""
    return _length(spring_vectors(net, u))


def _alive_k(net, k, alive):
    k = jnp.broadcast_to(jnp.asarray(k), (net.n_springs,))
    return k if alive is None else jnp.where(jnp.asarray(alive), k, 0.0)


def tensions(net: Network, u, k, alive=None) -> Float[Array, " S"]:
    """(S,) tension k (l - l0) of each spring with its own rest length l0 (units of the force
    k2 l0; 0 for springs not ``alive``). ``k``: (S,) or a scalar; ``alive``: (S,) bool or None
    (all alive; cut springs may instead carry k = 0, as in the engines)."""
    return _alive_k(net, k, alive) * (spring_lengths(net, u) - jnp.asarray(net.rest_length))


def elastic_energy(net: Network, u, k, alive=None) -> Float[Array, ""]:
    """Elastic energy sum k (l - l0)^2 / 2 of the alive springs (units k2 l0^2)."""
    stretch = spring_lengths(net, u) - jnp.asarray(net.rest_length)
    return jnp.sum(0.5 * _alive_k(net, k, alive) * stretch**2)


def forces(net: Network, u, k, alive=None) -> Float[Array, "P 2"]:
    """(P, 2) spring forces on the particles: F_i = sum_j k_ij (l_ij - l0_ij) d_ij / l_ij
    (d_ij from i to j), gathered per spring and scatter-added (no wall constraint applied)."""
    d = spring_vectors(net, u)
    f = (tensions(net, u, k, alive) / _length(d))[:, None] * d
    P = net.n_particles
    return jax.ops.segment_sum(f, net.springs[:, 0], P) - jax.ops.segment_sum(f, net.springs[:, 1], P)


def wall_stress(net: Network, u, k, alive=None) -> Float[Array, "2"]:
    """(left, right) wall stress: the x-component of the force that the springs joining the
    wall to particles outside it exert on the wall, counted positive pulling the wall inwards
    (towards the other wall), divided by H0 (units k2; a force per unit height).

    Springs inside one wall exert no net force on that rigid wall and are left out. On the
    paper's lattice this is MODEL.md's sum of k (|d| - 1) |dx| / |d| over the wall's diagonals
    (the two agree while every wall spring points inwards, i.e. short of a spring turning over).
    """
    d = spring_vectors(net, u)
    fx = tensions(net, u, k, alive) * d[:, 0] / _length(d)  # x-force on the first endpoint
    w = jnp.asarray(net.wall)[net.springs]
    out = []
    for side in (-1, 1):
        first = (w[:, 0] == side) & (w[:, 1] != side)
        second = (w[:, 1] == side) & (w[:, 0] != side)
        on_wall = jnp.sum(jnp.where(first, fx, 0.0)) - jnp.sum(jnp.where(second, fx, 0.0))
        out.append(-side * on_wall)  # inwards: +x on the left wall, -x on the right
    return jnp.stack(out) / net.H0


def stress(net: Network, u, k, alive=None) -> Float[Array, ""]:
    """sigma, the mean of the two walls' :func:`wall_stress`."""
    return jnp.mean(wall_stress(net, u, k, alive))


def wall_positions(net: Network, u) -> Float[Array, "2"]:
    """(X_l, X_r): the mean x of each wall's particles at displacements u."""
    x = jnp.asarray(net.xy, jnp.asarray(u).dtype)[:, 0] + jnp.asarray(u)[:, 0]
    return jnp.stack([_wall_x(x, jnp.asarray(net.wall), s) for s in (-1, 1)])


def strain(net: Network, u) -> Float[Array, ""]:
    """eps = (X_r - X_l - W0) / W0, X the walls' mean x (MODEL.md's strain for rigid walls)."""
    xl, xr = wall_positions(net, u)
    return (xr - xl - net.W0) / net.W0
