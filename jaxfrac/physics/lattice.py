"""The triangular lattice of MODEL.md: particles, springs, walls, the initial crack.

Everything here is static structure (NumPy, computed once per lattice size); nothing is traced.

Two layouts are used for the same objects:

* the *canonical* order that users, files and independent codes see:
  particles column by column (c = 0..C-1), bottom to top within a column;
  springs numbered family by family (see below);
* the *grid* layout the kernels use: particle arrays of shape ``(C, n)`` (odd columns have a
  ghost row ``j = n-1`` that never moves and carries no springs) and spring arrays of shape
  ``(3, C, n)`` indexed ``[family, column-or-strip, row]``, unused entries zero.

Spring families (this fixes the canonical spring order; the grid layout flattened in C order,
with the unused entries dropped, *is* the canonical order):

* family 0, vertical: ``(c, j) - (c, j+1)``, for every column c;
* family 1, lower diagonal of strip ``s`` (between columns s and s+1): from the odd-column
  particle ``(o, j)`` to the even-column particle ``(e, j)`` below it (midpoint y = j + 1/4);
* family 2, upper diagonal of strip ``s``: from ``(o, j)`` to ``(e, j+1)`` above it
  (midpoint y = j + 3/4);

where ``o`` is the odd and ``e`` the even column of the strip. The spring vector of a spring is
taken from its first to its second endpoint as listed.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

SQRT3_2 = math.sqrt(3.0) / 2.0

#: Family codes of the grid spring layout.
VERTICAL, LOWER, UPPER = 0, 1, 2


#: The bound |lambda| <= 6 k_max / eta on the eigenvalues of the linearised dynamics of this
#: lattice at rest (each particle has at most six springs, whose directions satisfy
#: sum e e^T = 3 I, so the stiffness G^T diag(k) G has lambda_max <= 6 k_max).
LAMBDA_FACTOR = 6.0


def _strip_columns(C: int) -> tuple[np.ndarray, np.ndarray]:
    """Odd and even column of each strip s = 0..C-2 (strip s lies between columns s and s+1)."""
    s = np.arange(C - 1)
    odd = np.where(s % 2 == 1, s, s + 1)
    even = np.where(s % 2 == 1, s + 1, s)
    return odd, even


@dataclasses.dataclass(frozen=True)
class Lattice:
    """A C-column, n-row triangular spring lattice with rigid walls at columns 0 and C-1.

    Column c holds n particles if c is even, n-1 if odd; particle (c, j) sits at
    x = c*sqrt(3)/2, y = j + (c mod 2)/2 (units of the natural spring length l0 = 1).

    Args:
        cols: number of columns C (>= 6).
        rows: particles n in the even columns (>= 4).
        crack: cut the initial crack (MODEL.md): the ``crack_length`` diagonal springs with the
            highest midpoints between columns C//2-2 and C//2-1.
        crack_length: springs in the crack; default round(0.4*n) (20 for n = 50).
    """

    cols: int = 51
    rows: int = 50
    crack: bool = True
    crack_length: int | None = None

    def __post_init__(self):
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise TypeError(f"Lattice {name} must be an integer, got {v!r}")
        if self.cols < 6:
            raise ValueError(f"Lattice needs cols >= 6 (walls, crack and bulk), got {self.cols}")
        if self.rows < 4:
            raise ValueError(f"Lattice needs rows >= 4, got {self.rows}")
        if self.crack_length is not None:
            if not (0 <= self.crack_length <= 2 * (self.rows - 1)):
                raise ValueError(
                    f"crack_length must lie in [0, {2 * (self.rows - 1)}], got {self.crack_length}"
                )

    # ------------------------------------------------- the engines' geometry interface
    #: :mod:`jaxfrac.physics.geometry`: the grid stencil layout, run by both engines; unit rest
    #: lengths; no per-spring thresholds of its own.
    layout = "grid"
    c_engine = True
    rest = 1.0
    threshold = None

    @property
    def particle_shape(self) -> tuple[int, int]:
        """Trailing shape of the engines' particle arrays, (C, n)."""
        return self.shape

    @property
    def spring_shape(self) -> tuple[int, int, int]:
        """Shape of the engines' spring arrays, (3, C, n)."""
        return (3, self.cols, self.rows)

    @property
    def describe(self) -> str:
        """One line naming the lattice (messages, checkpoints)."""
        return f"{self.cols} x {self.rows}, crack {self.crack}, length {self.crack_length}"

    stability_factor = LAMBDA_FACTOR

    def spectral_bound(self, k_max, t_max):
        """rho = LAMBDA_FACTOR (k_max + T_max) (see :func:`jaxfrac.engine.loop.spectral_bound`)."""
        return LAMBDA_FACTOR * (k_max + t_max)

    # ------------------------------------------------------------------ sizes
    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape (C, n) of particle arrays."""
        return (self.cols, self.rows)

    @property
    def n_particles(self) -> int:
        C, n = self.shape
        return (C + 1) // 2 * n + C // 2 * (n - 1)

    @property
    def n_springs(self) -> int:
        return int(self.spring_valid.sum())

    @property
    def H0(self) -> float:
        """Wall height n - 1 (the stress normalisation)."""
        return float(self.rows - 1)

    @property
    def W0(self) -> float:
        """Initial wall-to-wall distance (C-1)*sqrt(3)/2."""
        return (self.cols - 1) * SQRT3_2

    @property
    def column_sizes(self) -> np.ndarray:
        """Particles per column, n_c = n - (c mod 2)."""
        return self.rows - (np.arange(self.cols) % 2)

    @property
    def n_crack(self) -> int:
        if not self.crack:
            return 0
        if self.crack_length is not None:
            return int(self.crack_length)
        return int(round(0.4 * self.rows))

    @property
    def crack_strip(self) -> int:
        """Strip (left column) of the initial crack: between columns C//2-2 and C//2-1."""
        return self.cols // 2 - 2

    # --------------------------------------------------------------- particles
    @functools.cached_property
    def particle_valid(self) -> np.ndarray:
        """(C, n) bool: grid entries that are real particles (the ghost rows are False)."""
        C, n = self.shape
        j = np.arange(n)[None, :]
        return j < self.column_sizes[:, None]

    @functools.cached_property
    def particle_grid_index(self) -> np.ndarray:
        """(N,) flat index into the (C, n) grid of each particle, canonical order."""
        return np.flatnonzero(self.particle_valid.ravel())

    @functools.cached_property
    def particle_cr(self) -> np.ndarray:
        """(N, 2) int: (column, row) of each particle."""
        c, j = np.divmod(self.particle_grid_index, self.rows)
        return np.stack([c, j], axis=1)

    @functools.cached_property
    def grid_xy(self) -> np.ndarray:
        """(2, C, n) reference positions on the grid (ghosts continue their column)."""
        C, n = self.shape
        c = np.arange(C)[:, None]
        j = np.arange(n)[None, :]
        x = np.broadcast_to(c * SQRT3_2, (C, n)).astype(float)
        y = (j + (c % 2) / 2.0).astype(float)
        return np.stack([x, y])

    @functools.cached_property
    def xy(self) -> np.ndarray:
        """(N, 2) reference (initial) positions, canonical order."""
        return self.grid_to_particles(self.grid_xy)

    @functools.cached_property
    def wall(self) -> np.ndarray:
        """(N,) int: -1 for left-wall particles (column 0), +1 right wall (column C-1), else 0."""
        c = self.particle_cr[:, 0]
        return np.where(c == 0, -1, np.where(c == self.cols - 1, 1, 0))

    # ------------------------------------------------------------- strips
    @functools.cached_property
    def strip_columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(odd column, even column, x_even - x_odd) of each strip, padded to length C.

        The padding strip C-1 repeats strip C-2; it carries no springs (its entries of the
        spring grid are zero), so the kernels may touch it harmlessly.
        """
        odd, even = _strip_columns(self.cols)
        odd = np.append(odd, odd[-1])
        even = np.append(even, even[-1])
        return odd, even, np.sign(even - odd) * SQRT3_2

    # ----------------------------------------------------------------- springs
    @functools.cached_property
    def spring_valid(self) -> np.ndarray:
        """(3, C, n) bool: grid entries that are real springs."""
        C, n = self.shape
        v = np.zeros((3, C, n), bool)
        nc = self.column_sizes
        for c in range(C):
            v[VERTICAL, c, : nc[c] - 1] = True
        v[LOWER, : C - 1, : n - 1] = True
        v[UPPER, : C - 1, : n - 1] = True
        return v

    @functools.cached_property
    def spring_grid_index(self) -> np.ndarray:
        """(N_s,) flat index into the (3, C, n) spring grid of each spring (canonical order)."""
        return np.flatnonzero(self.spring_valid.ravel())

    @functools.cached_property
    def _spring_table(self) -> dict[str, np.ndarray]:
        C, n = self.shape
        f, c, j = np.unravel_index(self.spring_grid_index, (3, C, n))
        odd, even = _strip_columns(C)
        s = np.minimum(c, C - 2)
        col_a = np.where(f == VERTICAL, c, odd[s])
        row_a = j
        col_b = np.where(f == VERTICAL, c, even[s])
        row_b = np.where(f == LOWER, j, j + 1)
        pid = -np.ones((C, n), int)
        pid.ravel()[self.particle_grid_index] = np.arange(self.n_particles)
        i = pid[col_a, row_a]
        k = pid[col_b, row_b]
        assert (i >= 0).all() and (k >= 0).all()
        return dict(family=f, col=c, row=j, i=i, j=k)

    @property
    def spring_family(self) -> np.ndarray:
        """(N_s,) family code: 0 vertical, 1 lower diagonal, 2 upper diagonal."""
        return self._spring_table["family"]

    @property
    def spring_ij(self) -> np.ndarray:
        """(N_s, 2) particle indices (first, second endpoint) of each spring."""
        t = self._spring_table
        return np.stack([t["i"], t["j"]], axis=1)

    @property
    def spring_col(self) -> np.ndarray:
        """(N_s,) column (vertical springs) or strip (diagonals: between columns s and s+1)."""
        return self._spring_table["col"]

    @functools.cached_property
    def spring_xy(self) -> np.ndarray:
        """(N_s, 4) initial endpoint coordinates x1, y1, x2, y2 (the HDF5 ``spring_xy``)."""
        ij = self.spring_ij
        return np.concatenate([self.xy[ij[:, 0]], self.xy[ij[:, 1]]], axis=1)

    @property
    def spring_midpoint(self) -> np.ndarray:
        """(N_s, 2) initial midpoints."""
        s = self.spring_xy
        return 0.5 * (s[:, :2] + s[:, 2:])

    @property
    def spring_angle(self) -> np.ndarray:
        """(N_s,) initial orientation in degrees in (-90, 90]: 90 vertical, +-30 diagonals."""
        s = self.spring_xy
        a = np.degrees(np.arctan2(s[:, 3] - s[:, 1], s[:, 2] - s[:, 0]))
        a = np.where(a > 90, a - 180, np.where(a <= -90, a + 180, a))
        return np.round(a, 9)

    @property
    def is_vertical(self) -> np.ndarray:
        return self.spring_family == VERTICAL

    @property
    def is_diagonal(self) -> np.ndarray:
        return self.spring_family != VERTICAL

    @functools.cached_property
    def wall_springs(self) -> np.ndarray:
        """(N_s,) int: -1/+1 for springs with an endpoint on the left/right wall, else 0."""
        w = self.wall[self.spring_ij]
        return np.where((w == -1).any(1), -1, np.where((w == 1).any(1), 1, 0))

    @functools.cached_property
    def crack_springs(self) -> np.ndarray:
        """(n_crack,) canonical indices of the initially cut springs (highest midpoints first)."""
        if self.n_crack == 0:
            return np.zeros(0, int)
        diag = np.flatnonzero(self.is_diagonal & (self.spring_col == self.crack_strip))
        order = np.argsort(-self.spring_midpoint[diag, 1], kind="stable")
        return np.sort(diag[order[: self.n_crack]])

    @functools.cached_property
    def initial_alive(self) -> np.ndarray:
        """(N_s,) bool: springs present at the start of a run (all but the crack)."""
        a = np.ones(self.n_springs, bool)
        a[self.crack_springs] = False
        return a

    # ------------------------------------------------------------ conversions
    def springs_to_grid(self, values, fill=0):
        """(..., N_s) canonical spring values -> (..., 3, C, n) grid (unused entries ``fill``)."""
        values = np.asarray(values)
        out = np.full(values.shape[:-1] + (3 * self.cols * self.rows,), fill, values.dtype)
        out[..., self.spring_grid_index] = values
        return out.reshape(values.shape[:-1] + (3, self.cols, self.rows))

    def grid_to_springs(self, grid):
        """(..., 3, C, n) grid -> (..., N_s) canonical order (works on NumPy and JAX arrays)."""
        flat = grid.reshape(grid.shape[:-3] + (3 * self.cols * self.rows,))
        return flat[..., self.spring_grid_index]

    def grid_to_particles(self, grid):
        """(..., 2, C, n) grid positions -> (..., N, 2) canonical particle order."""
        flat = grid.reshape(grid.shape[:-2] + (self.cols * self.rows,))[..., self.particle_grid_index]
        return np.moveaxis(flat, -2, -1) if isinstance(flat, np.ndarray) else flat.swapaxes(-1, -2)

    def particles_to_grid(self, xy):
        """(N, 2) canonical particle values -> (2, C, n) grid; ghost rows get reference values."""
        g = self.grid_xy.copy().reshape(2, -1)
        g[:, self.particle_grid_index] = np.asarray(xy).T
        return g.reshape(2, self.cols, self.rows)

    # ----------------------------------------------------- dual connectivity
    @functools.cached_property
    def n_faces(self) -> int:
        """Triangular faces, (C-1)(2n-3); the dual graph adds TOP = n_faces, BOTTOM = n_faces+1."""
        return (self.cols - 1) * (2 * self.rows - 3)

    @functools.cached_property
    def spring_faces(self) -> np.ndarray:
        """(N_s, 2) the two dual nodes (faces) each spring separates.

        Faces of strip s, in height order: A(s, j) between lower(j) and upper(j), and B(s, j)
        between upper(j) and lower(j+1). The outer face is split into TOP and BOTTOM; the wall
        columns are contracted (the wall is one body), so a wall vertical spring is a self-loop.
        The walls are disconnected exactly when TOP and BOTTOM are joined through cut springs
        (planar duality).
        """
        C, n = self.shape
        per = 2 * n - 3
        TOP, BOTTOM = self.n_faces, self.n_faces + 1
        A = lambda s, j: s * per + 2 * j  # noqa: E731
        B = lambda s, j: s * per + 2 * j + 1  # noqa: E731
        t = self._spring_table
        f, c, j = t["family"], t["col"], t["row"]
        out = np.zeros((len(f), 2), int)
        for e in range(len(f)):
            if f[e] == LOWER:
                out[e] = (BOTTOM if j[e] == 0 else B(c[e], j[e] - 1), A(c[e], j[e]))
            elif f[e] == UPPER:
                out[e] = (A(c[e], j[e]), TOP if j[e] == n - 2 else B(c[e], j[e]))
            else:
                col = c[e]
                face = A if col % 2 == 0 else B
                sides = [face(s, j[e]) for s in (col - 1, col) if 0 <= s <= C - 2]
                out[e] = (sides[0], sides[-1])
        return out

    def connected(self, alive) -> bool:
        """Reference (slow, NumPy) wall-to-wall connectivity by breadth-first search."""
        alive = np.asarray(alive, bool)
        N = self.n_particles
        adj = [[] for _ in range(N)]
        for (a, b), ok in zip(self.spring_ij, alive):
            if ok:
                adj[a].append(b)
                adj[b].append(a)
        seen = np.zeros(N, bool)
        stack = list(np.flatnonzero(self.wall == -1))  # the left wall is one body
        seen[stack] = True
        while stack:
            a = stack.pop()
            for b in adj[a]:
                if not seen[b]:
                    seen[b] = True
                    stack.append(b)
        return bool(seen[self.wall == 1].any())
