"""Reference for the quasi-static linear response: the SciPy implementation that jaxfrac used
before its differentiable solve (jaxfrac/physics/static.py), kept verbatim as an independent check.

It assembles the full (2N x 2N) stiffness matrix with SciPy, reduces it to the free dofs and
solves with ``scipy.sparse.linalg.spsolve``; it shares no code with the JAX solve except the
lattice tables. A spring network (its engine geometry: the same xy, spring_ij, wall, W0, H0 and
initial_alive) runs the same way, with the Poisson ratio from the particles near the middle line.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxfrac import Lattice


class StaticResponse(NamedTuple):
    youngs_modulus: float  # d sigma / d eps (mean of the two walls), units k2
    poisson_ratio: float  # -eps_yy / eps_xx, from the middle (even) column
    displacement: np.ndarray  # (n_particles, 2) per unit strain


def stiffness_matrix(lattice: Lattice, k_springs, alive=None):
    """Sparse (2N x 2N) linear stiffness matrix of the alive springs at the reference state."""
    import scipy.sparse as sp

    k = np.asarray(k_springs, float) * (lattice.initial_alive if alive is None else np.asarray(alive))
    ij = lattice.spring_ij
    d = lattice.xy[ij[:, 1]] - lattice.xy[ij[:, 0]]
    e = d / np.linalg.norm(d, axis=1)[:, None]
    rows, cols, vals = [], [], []
    for a in range(2):
        for b in range(2):
            w = k * e[:, a] * e[:, b]
            for p, q, sgn in ((0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0), (1, 0, -1.0)):
                rows.append(2 * ij[:, p] + a)
                cols.append(2 * ij[:, q] + b)
                vals.append(sgn * w)
    N = 2 * lattice.n_particles
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))


def static_response(lattice: Lattice, k_springs, walls: str = "compressible") -> StaticResponse:
    """Linear quasi-static response to a unit strain (walls at -/+ W0/2 in x).

    ``walls``: "compressible" (each wall particle free in y; MODEL.md's Young's-modulus set-up),
    "clamped" (wall particles fixed in y) or "free" (each wall rigid, free to slide in y).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    K = stiffness_matrix(lattice, k_springs)
    N = lattice.n_particles
    wl, wr = np.flatnonzero(lattice.wall == -1), np.flatnonzero(lattice.wall == 1)
    u = np.zeros(2 * N)
    u[2 * wl] = -0.5 * lattice.W0
    u[2 * wr] = 0.5 * lattice.W0
    fixed = np.zeros(2 * N, bool)
    fixed[2 * wl] = fixed[2 * wr] = True
    if walls == "clamped":
        fixed[2 * wl + 1] = fixed[2 * wr + 1] = True
    # Free rigid walls: the y dofs of a wall move together (a reduction T: reduced -> full).
    n_dof = 2 * N
    Tcols = np.arange(n_dof)
    if walls == "free":
        Tcols = Tcols.copy()
        Tcols[2 * wl + 1] = 2 * wl[0] + 1
        Tcols[2 * wr + 1] = 2 * wr[0] + 1
    elif walls not in ("compressible", "clamped"):
        raise ValueError(f"unknown wall model {walls!r}")
    free = ~fixed
    if walls != "clamped":  # remove the rigid vertical translation
        free[2 * wl[0] + 1] = False
    T = sp.csr_matrix((np.ones(n_dof), (np.arange(n_dof), Tcols)), shape=(n_dof, n_dof))
    keep = np.flatnonzero(free & (Tcols == np.arange(n_dof)))
    Kr = T.T @ K @ T
    rhs = -(T.T @ (K @ u))
    u_red = np.zeros(n_dof)
    u_red[keep] = spl.spsolve(Kr[keep][:, keep].tocsc(), rhs[keep])
    u_full = T @ u_red + u * fixed
    f = K @ u_full
    sigma = 0.5 * (f[2 * wr].sum() - f[2 * wl].sum()) / lattice.H0
    if isinstance(lattice, Lattice):
        c_mid = lattice.cols // 2 - (lattice.cols // 2) % 2
        mid = np.flatnonzero(lattice.particle_cr[:, 0] == c_mid)
    else:  # a network: the particles within half the median spring length of the walls' middle line
        x = lattice.xy[:, 0]
        half = 0.5 * np.median(np.hypot(*(lattice.xy[lattice.spring_ij[:, 1]] - lattice.xy[lattice.spring_ij[:, 0]]).T))
        mid = np.flatnonzero(np.abs(x - 0.5 * (x[wl].mean() + x[wr].mean())) <= half * (1 + 1e-9))
    eyy = np.polyfit(lattice.xy[mid, 1], u_full[2 * mid + 1], 1)[0]
    return StaticResponse(float(sigma), float(-eyy), u_full.reshape(N, 2))
