"""An independent implementation of MODEL.md's dynamics in NumPy, for tests only.

It shares nothing with jaxfrac's two engines but the lattice tables (reference positions, the
spring list, the walls and the crack, which ``test_lattice.py`` checks on their own): absolute
positions on an edge list, scatter-adds by ``np.bincount``, the paper's RK4 with one linear
crossing-time redo, the cuts (the crossing spring, lowest index on a tie, and every alive
spring above threshold at that instant), the stress and energy definitions of MODEL.md, and
wall-to-wall connectivity by ``scipy.sparse.csgraph`` (the engines use a dual union-find).

Besides the observables it integrates, with the same RK4 stages as the positions, the work
``W`` the walls do and the viscous dissipation ``D``: along the exact dynamics
``dU/dt = P_walls - D_rate`` and a cut removes the cut spring's energy, so
``W = U_end + E_r + D`` to the integrator's error. That balance, not the trapezoid rule, is
what says E_s (the wall work) is right.

Units as in MODEL.md: l0 = 1, eta = 1 (a velocity equals a force), sigma* = 1.

Spring networks (:class:`jaxfrac.physics.network.Network`, an edge list with its own rest
lengths, walls as particle sets and optional thresholds) run through the same code: each spring
has its own rest length l0 (tension k (l - l0)) and its own threshold (the run's times the
network's ``threshold`` times the per-spring multipliers ``thresholds``), and the wall stress is
docs/network.md's: the inward x-force of the springs joining each wall to particles outside it,
over H0 (a spring inside one wall counts for neither). On the paper's lattice (a
:class:`jaxfrac.Lattice`) every number is MODEL.md's as before.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclasses.dataclass
class Run:
    """What one reference run gives (break arrays in the order cut)."""

    sigma_max: float
    eps_max: float
    E_s: float  # H0 W0 times the trapezoid of (eps, mean sigma) over the steps
    E_r: float  # sum of the cut springs' elastic energies k (l - 1)^2 / 2
    W: float  # wall work, integrated with the RK4 stages
    D: float  # viscous dissipation, integrated with the RK4 stages
    U_end: float  # elastic energy at the end
    n_steps: int
    break_spring: np.ndarray
    break_time: np.ndarray
    break_tension: np.ndarray  # k (l - 1) of each cut spring at its cut
    disconnected: bool
    x_end: np.ndarray


class Model:
    """One sample of MODEL.md: spring constants ``k`` (canonical order), wall speed ``vs``."""

    def __init__(self, lattice, k, vs, *, threshold=1.0, criterion="force", walls="free", thresholds=None):
        self.lattice = lattice
        self.i, self.j = lattice.spring_ij[:, 0], lattice.spring_ij[:, 1]
        self.N = lattice.n_particles
        self.wall = np.asarray(lattice.wall)
        self.left, self.right = self.wall == -1, self.wall == 1
        self.inner = self.wall == 0
        self.k = np.asarray(k, float) * np.asarray(lattice.initial_alive, float)
        self.vs, self.thr, self.criterion, self.walls = float(vs), float(threshold), criterion, walls
        self.H0, self.W0 = float(lattice.H0), float(lattice.W0)
        touches = self.wall[self.i] + self.wall[self.j]  # -1: left wall spring, +1: right
        self.at_left, self.at_right = touches == -1, touches == 1
        self.network = hasattr(lattice, "rest_length")  # an edge list with its own l0 (else the lattice)
        self.l0 = np.asarray(lattice.rest_length, float) if self.network else 1.0
        own = getattr(lattice, "threshold", None) if self.network else None
        for extra in (own, thresholds):
            if extra is not None:
                self.thr = self.thr * np.asarray(extra, float)

    # -- physics of one configuration
    def _springs(self, x):
        d = x[self.j] - x[self.i]
        length = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
        return d, length

    def quantity(self, x, k):
        """The criterion's quantity of every spring (0 for cut ones)."""
        _, length = self._springs(x)
        e = length - self.l0
        return k * e if self.criterion == "force" else 0.5 * k * e * np.abs(e)

    def sigma(self, x, k):
        """(left, right) wall stress: (1/H0) sum of k (l - 1) |dx| / l over wall springs."""
        d, length = self._springs(x)
        if self.network:  # the inward x-force on each wall of its springs to outside particles
            fx = k * (length - self.l0) * d[:, 0] / length  # on the first endpoint
            out = []
            for side in (-1, 1):
                wi, wj = self.wall[self.i] == side, self.wall[self.j] == side
                on_wall = fx[wi & ~wj].sum() - fx[wj & ~wi].sum()
                out.append(-side * on_wall)
            return np.array(out) / self.H0
        term = k * (length - 1.0) * np.abs(d[:, 0]) / length
        return np.array([term[self.at_left].sum(), term[self.at_right].sum()]) / self.H0

    def energy(self, x, k):
        _, length = self._springs(x)
        return 0.5 * np.sum(k * (length - self.l0) ** 2)

    def rates(self, x, k):
        """Velocity of every particle, dissipation rate and wall power at positions x."""
        d, length = self._springs(x)
        g = k * (length - self.l0) / length if self.network else k * (1.0 - 1.0 / length)
        f = g[:, None] * d  # force on the first endpoint
        F = np.stack([np.bincount(self.i, f[:, a], self.N) - np.bincount(self.j, f[:, a], self.N)
                      for a in (0, 1)], axis=1)
        v = F.copy()
        diss = np.sum(F[self.inner] ** 2)
        power = 0.0
        for side, sign in ((self.left, -1.0), (self.right, 1.0)):
            if self.walls == "compressible":  # each wall particle free in y on its own (drag eta)
                vy = F[side, 1]
                v[side, 0], v[side, 1] = sign * self.vs, vy
                diss += np.sum(vy**2)
            else:
                vy = F[side, 1].mean() if self.walls == "free" else 0.0
                v[side, 0], v[side, 1] = sign * self.vs, vy
                diss += side.sum() * vy**2  # the rigid wall's drag N_w eta
            power += sign * self.vs * (-F[side, 0].sum())  # the puller balances the springs
        return v, diss, power

    def rk4(self, x, k, h):
        """One RK4 step of the positions, with W and D integrated by the same stages."""
        v1, d1, p1 = self.rates(x, k)
        v2, d2, p2 = self.rates(x + 0.5 * h * v1, k)
        v3, d3, p3 = self.rates(x + 0.5 * h * v2, k)
        v4, d4, p4 = self.rates(x + h * v3, k)
        x1 = x + h / 6 * (v1 + 2 * v2 + 2 * v3 + v4)
        return x1, h / 6 * (d1 + 2 * d2 + 2 * d3 + d4), h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)

    def connected(self, k):
        """A path of alive springs from wall to wall (each wall one body)?"""
        alive = k > 0
        L, R = self.N, self.N + 1
        rows = np.concatenate([self.i[alive], np.flatnonzero(self.left), np.flatnonzero(self.right)])
        cols = np.concatenate([self.j[alive], np.full(self.left.sum(), L), np.full(self.right.sum(), R)])
        g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(self.N + 2, self.N + 2))
        _, label = connected_components(g, directed=False)
        return label[L] == label[R]

    # -- the run
    def run(self, dt=1e-2, max_strain=2.0, cuts_after=0) -> Run:
        """Integrate to disconnection (or max_strain) with the paper's method; with
        ``cuts_after`` > 0, go on until that many more cut instants (or max_strain) after the
        walls disconnect (a test can then show that stopping late would change the result)."""
        late = 0
        x, k = np.array(self.lattice.xy, float), self.k.copy()
        n_full, n_redo, t_part = 0, 0, 0.0
        mean_old = self.sigma(x, k).mean()
        sigma_max, eps_max, E_s, E_r, W, D = mean_old, 0.0, 0.0, 0.0, 0.0, 0.0
        eps_old = 0.0
        spring, when, tension = [], [], []
        s0 = self.quantity(x, k)
        disconnected = False
        while True:
            x1, dD, dW = self.rk4(x, k, dt)
            s1 = self.quantity(x1, k)
            cross = (k > 0) & (s1 > self.thr)
            thr = np.broadcast_to(self.thr, k.shape)
            target = -1
            if cross.any():
                frac = np.full(len(k), np.inf)
                frac[cross] = np.clip((thr[cross] - s0[cross]) / (s1[cross] - s0[cross]), 0.0, 1.0)
                target = int(np.argmin(frac))  # the first of equal minima: the lowest index
                h = frac[target] * dt
                x1, dD, dW = self.rk4(x, k, h)
                t_part += h
                n_redo += 1
            else:
                n_full += 1
            t = n_full * dt + t_part
            eps = 2.0 * self.vs * t / self.W0
            mean_pre = self.sigma(x1, k).mean()
            E_s += self.H0 * self.W0 * 0.5 * (mean_old + mean_pre) * (eps - eps_old)
            W, D = W + dW, D + dD
            if mean_pre > sigma_max:
                sigma_max, eps_max = mean_pre, eps
            if target >= 0:
                s = self.quantity(x1, k)
                cut = ((k > 0) & (s > self.thr)) | (np.arange(len(k)) == target)
                _, length = self._springs(x1)
                for c in np.flatnonzero(cut):
                    spring.append(c)
                    when.append(t)
                    l0 = self.l0[c] if self.network else 1.0
                    tension.append(k[c] * (length[c] - l0))
                    E_r += 0.5 * k[c] * (length[c] - l0) ** 2
                late += disconnected
                k[cut] = 0.0
                disconnected = disconnected or not self.connected(k)
            x, eps_old = x1, eps
            mean_old = self.sigma(x, k).mean() if target >= 0 else mean_pre
            s0 = self.quantity(x, k) if target >= 0 else s1
            if (disconnected and late >= cuts_after) or eps >= max_strain:
                break
        return Run(sigma_max, eps_max, E_s, E_r, W, D, self.energy(x, k), n_full + n_redo,
                   np.array(spring, int), np.array(when), np.array(tension), disconnected, x)
