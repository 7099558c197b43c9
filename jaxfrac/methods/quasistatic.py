"""The quasi-static limit v_s -> 0 as its own model: equilibria at fixed wall positions.

As the walls slow down, the overdamped lattice spends ever longer near mechanical equilibrium
between breaks, and a run becomes a sequence of equilibria. This module follows that sequence
directly, with no time and no viscosity:

1. **Loading.** At wall strain eps the walls' x displacements are prescribed (-/+ eps W0 / 2)
   and the alive springs' elastic energy U is minimised over the free degrees of freedom
   (Newton's method on the full nonlinear springs, Hessian k e e^T + (T/l)(1 - e e^T) per
   spring, one sparse LU factorisation (SuperLU) per iteration). The walls are those of the
   dynamic engine (:func:`jaxfrac.physics.forces.wall_velocity`): ``"free"`` walls keep their x and
   move rigidly in y (one vertical unknown per wall; at equilibrium the total vertical spring
   force on each wall vanishes, which is where the engine's common-mean vertical velocity
   stops), ``"clamped"`` walls are fixed in y, ``"compressible"`` wall particles each move in y.
   The degrees of freedom and the prescribed displacement are the linear static solve's
   (:mod:`jaxfrac.physics.static`), so the two models share their wall conventions.
2. **The next cut.** From an equilibrium with every alive spring below threshold the strain is
   raised by continuation (tangent predictor dq/deps = -H^-1 dg/deps, Newton corrector), with
   the step predicted from every spring's linearised approach to the threshold; once a step
   overshoots, the crossing strain is located by the Illinois (modified regula falsi) method on
   f(eps) = max over alive springs of s - threshold, each evaluation an equilibrium, until the
   bracket is narrower than ``tol`` relative in eps. The spring is cut at the bracket's upper end
   (where it is at, or by less than the bracket's width above, its threshold): the lowest index
   of the springs at the maximum, as the engine breaks a tie (:func:`jaxfrac.engine.loop._cut`).
3. **The cascade at fixed walls.** After a cut the strain stays fixed until no alive spring is
   above threshold. Three rules:

   - ``"relax"`` (default): the overdamped relaxation D dq/dt = -g(q) at fixed walls (D the drag:
     1 per particle dof, N_w for a free wall's vertical unknown, as in the engine) is followed by
     backward Euler with an error-controlled step (local error below ``relax_tol`` l0) and the
     first spring to reach the threshold on the way is located (its criterion within 1e-9 of it)
     and cut together with every spring then above threshold: the engine's rule at a crossing,
     in its v_s -> 0 limit, where the walls do not move during a relaxation. Until the
     relaxation ends in an equilibrium with every spring below threshold.
   - ``"one"``: re-equilibrate (Newton), cut the most-stretched spring above threshold (largest
     s - threshold; lowest index on a tie), repeat: the usual quasi-static rule of lattice
     fracture models, several times cheaper;
   - ``"all"``: re-equilibrate, cut every spring above threshold at once, repeat.

   Why "relax" is the default: it is the limit of the dynamic engine. The other two decide from
   the *relaxed* state, but in the engine the next cut is the first spring to *cross during* the
   relaxation, which need not be the most stretched one after it; measured on a 51 x 50 r = 0.1
   sample, "one" leaves the engine's sequence at the third cut (another crack branch, sigma_max
   16% off), "relax" follows the engine's sequence at v_s = 1e-3 and 3e-4 (benchmarks/NOTES.md).
4. **The end**: the cut that disconnects the walls (the dual union-find of
   :mod:`jaxfrac.physics.connectivity`), ``max_strain``, or ``max_cuts``.

Snaps. A cut can leave the previous equilibrium unstable, so that the next one is far away.
Each Newton step is accepted only if it lowers U (to rounding) and moves no particle by more
than ``0.5 l0``; otherwise the step is damped Levenberg-Marquardt style, (H + mu D) dq = -g with
D the drag of every unknown (1 per particle dof, N_w for a free wall's vertical unknown), mu
raised tenfold until the step is accepted and lowered after each success. A large mu is an
implicit-Euler step of the overdamped dynamics with time step 1/mu, so in a snap the solver
follows a damped relaxation down to the next minimum and then converges quadratically. A tiny
floor mu = 1e-10 k_max stays on always: it makes mechanisms (a particle hanging on one slack
spring, a detached cluster) harmless without moving anything that is loaded. A solve that does
not converge within ``max_newton`` iterations raises :class:`ConvergenceError`.

Observables, as the dynamic engine defines them (MODEL.md, :class:`jaxfrac.Result`): sigma is
the mean of the two walls' stresses (equal at equilibrium), sigma_max its maximum over the run
(it is reached just before a cut), eps_max the strain there; E_r sums, over the cut springs,
the energy each releases (:func:`jaxfrac.physics.criteria.released` of its criterion value at the
cut); E_s = H0 W0 int sigma d eps over the loading, which for a sequence of equilibria is
exactly the sum of the elastic energy gained on every loading segment (the walls' work; the
vertical wall force vanishes at equilibrium); the stress drops at fixed strain add nothing. The
curve holds (eps, sigma) at eps = 0, at every continuation step and just before and after every
cut. Unlike the engine's E_s, nothing here includes viscous work.

Units: lengths in l0, forces and stresses in k2 l0 (stress per unit wall height), energies in
k2 l0^2, strain dimensionless. Host code (NumPy, SciPy): not differentiable and not traceable
(:func:`jaxfrac.static_response` is the differentiable linear limit).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from ..physics import connectivity as _connectivity
from ..physics import criteria as _criteria
from ..physics import static as _static
from .._errors import InputError, JaxfracError
from ..physics.disorder import check_k
from ..physics.geometry import NetworkGeometry, as_geometry
from ..physics.lattice import Lattice
from ..physics.network import Network

CASCADE_RULES = ("one", "all", "relax")
STATUS = ("disconnected", "max_strain", "max_cuts")

#: A Newton step may move no unknown by more than this (l0); beyond it the step is damped.
MAX_MOVE = 0.5


class ConvergenceError(JaxfracError):
    """An equilibrium solve did not converge (see the snap handling of :mod:`jaxfrac.methods.quasistatic`)."""


# --------------------------------------------------------------------------------- mechanics
class _Mechanics:
    """Energy, gradient and Hessian of the spring network over the free unknowns q.

    Full displacements u (2N,) = eps u_c + P q: u_c the walls' displacement per unit strain and P
    the map of unknowns to particle dofs, both from :mod:`jaxfrac.physics.static` (a free wall's
    vertical dofs share one unknown; the left wall's vertical position is held, removing the
    rigid vertical translation). Spring vectors are d = d0 + u_b - u_a (d0 the reference
    vector), which keeps their rounding at that of the displacements.
    """

    def __init__(self, lattice: Lattice, walls: str):
        st = _static._structure(lattice, walls)
        ij = lattice.spring_ij
        self.lattice, self.walls = lattice, walls
        self.n = st.n_unknowns
        self.u_c = st.u_c.reshape(-1, 2)
        self.dof_map = st.dof_map
        self.i, self.j = ij[:, 0], ij[:, 1]
        self.d0 = lattice.xy[self.j] - lattice.xy[self.i]
        self.l0 = lattice.rest  # the rest lengths: the lattice's 1.0, a network's (S,) array
        self.network = not isinstance(lattice, Lattice)
        self.dc = self.u_c[self.j] - self.u_c[self.i]  # prescribed relative displacement per unit strain
        dofs = np.stack([2 * self.i, 2 * self.i + 1, 2 * self.j, 2 * self.j + 1], axis=1)
        self.red = st.dof_map[dofs]  # (n_s, 4) unknown of each spring dof, -1 if prescribed
        self.free = st.dof_map >= 0
        self.drag = np.bincount(st.dof_map[self.free], minlength=self.n).astype(float)
        # Hessian pattern: every pair of a spring's free dofs, plus the diagonal, in CSC order.
        s, p, q = np.nonzero((self.red[:, :, None] >= 0) & (self.red[:, None, :] >= 0))
        rows = np.concatenate([self.red[s, p], np.arange(self.n)])
        cols = np.concatenate([self.red[s, q], np.arange(self.n)])
        key, pos = np.unique(cols * self.n + rows, return_inverse=True)
        self._h_spring, self._h_a, self._h_b = s, p % 2, q % 2
        self._h_sign = np.where(p // 2 == q // 2, 1.0, -1.0)
        self._h_pos, self._h_nnz = pos, key.size
        self._h_indices = (key % self.n).astype(np.int32)
        self._h_indptr = np.concatenate([[0], np.cumsum(np.bincount(key // self.n, minlength=self.n))]).astype(np.int32)
        self._diag_pos = pos[s.size:]
        self.wall_springs = None if self.network else lattice.wall_springs

    def displacements(self, q: np.ndarray, eps: float) -> np.ndarray:
        """(N, 2) particle displacements from the unknowns and the strain."""
        u = eps * self.u_c.ravel()
        u[self.free] += q[self.dof_map[self.free]]
        return u.reshape(-1, 2)

    def springs(self, q: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """(spring vectors (n_s, 2), lengths (n_s,))."""
        u = self.displacements(q, eps)
        d = self.d0 + u[self.j] - u[self.i]
        return d, np.sqrt(np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, np.finfo(float).tiny))

    def gradient(self, k, d, length) -> np.ndarray:
        """dU/dq: minus the net spring force on every unknown."""
        f = (k * (1.0 - self.l0 / length))[:, None] * d  # tension times direction: force on the first end
        gs = np.concatenate([-f, f], axis=1)
        m = self.red >= 0
        return np.bincount(self.red[m], gs[m], minlength=self.n)

    def blocks(self, k, d, length) -> np.ndarray:
        """(n_s, 2, 2) spring stiffness k e e^T + (T/l)(1 - e e^T), T = k (l - l0)."""
        e = d / length[:, None]
        ee = e[:, :, None] * e[:, None, :]
        g = k * (1.0 - self.l0 / length)
        return k[:, None, None] * ee + g[:, None, None] * (np.eye(2) - ee)

    def hessian(self, B: np.ndarray, mu: float):
        """d^2U/dq^2 + mu D as a SciPy CSC matrix (D the drag of every unknown)."""
        import scipy.sparse as sp

        vals = self._h_sign * B[self._h_spring, self._h_a, self._h_b]
        data = np.bincount(self._h_pos[: vals.size], weights=vals, minlength=self._h_nnz)
        data[self._diag_pos] += mu * self.drag
        return sp.csc_matrix((data, self._h_indices, self._h_indptr), shape=(self.n, self.n))

    def strain_force(self, B: np.ndarray) -> np.ndarray:
        """d(dU/dq)/d eps at fixed q: the prescribed wall motion's pull on the unknowns."""
        f = np.einsum("sab,sb->sa", B, self.dc)
        gs = np.concatenate([-f, f], axis=1)
        m = self.red >= 0
        return np.bincount(self.red[m], gs[m], minlength=self.n)

    def wall_stress(self, k, d, length) -> np.ndarray:
        """(left, right) wall stress (MODEL.md): (1/H0) sum over wall springs of k (l - 1)|dx|/l;
        on a network (docs/network.md) the x-force the springs joining each wall to the rest
        exert on it, inwards, over H0 (the geometry's wall weights on each spring's x-force)."""
        if self.network:
            fx = k * (1.0 - self.l0 / length) * d[:, 0]  # the x-force on each spring's first end
            return self.lattice.wall_weights @ fx / self.lattice.H0
        term = k * (length - 1.0) * np.abs(d[:, 0]) / length
        w = self.wall_springs
        return np.array([term[w == -1].sum(), term[w == 1].sum()]) / self.lattice.H0


@functools.lru_cache(maxsize=8)
def _mechanics(lattice: Lattice, walls: str) -> _Mechanics:
    return _Mechanics(lattice, walls)


@dataclasses.dataclass
class _Point:
    """One configuration: unknowns q at strain eps, and what the alive springs k give there."""

    q: np.ndarray
    eps: float
    d: np.ndarray
    length: np.ndarray
    g: np.ndarray
    U: float

    @property
    def residual(self) -> float:
        return float(np.abs(self.g).max()) if self.g.size else 0.0


class _Solver:
    """Equilibria of one sample (spring constants k, cut springs 0) at prescribed strains."""

    def __init__(self, mech: _Mechanics, k: np.ndarray, force_tol: float, max_newton: int):
        self.mech, self.k = mech, k
        self.k_max = float(k.max())
        self.mu_floor = 1e-10 * self.k_max
        self.force_tol, self.max_newton = force_tol, max_newton
        self.n_factor = 0  # LU factorisations so far (the cost unit)
        self.thr_scale = 1.0  # the threshold (the scale of the crossing tolerance)

    def point(self, q: np.ndarray, eps: float) -> _Point:
        d, length = self.mech.springs(q, eps)
        g = self.mech.gradient(self.k, d, length)
        U = float(np.sum(_criteria.released_energy(self.k, length, self.mech.l0)))
        return _Point(q, eps, d, length, g, U)

    def factor(self, p: _Point, mu: float):
        import scipy.sparse.linalg as spl

        H = self.mech.hessian(self.mech.blocks(self.k, p.d, p.length), mu + self.mu_floor)
        self.n_factor += 1
        return spl.splu(H, permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))

    def equilibrate(self, q: np.ndarray, eps: float, mu: float = 0.0) -> _Point:
        """Minimise U at strain eps from q (damped Newton; see the module docstring)."""
        p = self.point(q, eps)
        for _ in range(self.max_newton):
            if p.residual <= self.force_tol:
                return p
            try:
                dq = -self.factor(p, mu).solve(p.g)
            except RuntimeError:  # exactly singular: damp
                mu = max(10 * mu, 1e-6 * self.k_max)
                continue
            slope = float(p.g @ dq)
            if not np.all(np.isfinite(dq)) or slope >= 0 or np.abs(dq).max() > MAX_MOVE:
                mu = max(10 * mu, 1e-6 * self.k_max)
                continue
            trial = self.point(p.q + dq, eps)
            if trial.U <= p.U + 1e-12 * (abs(p.U) + 1e-300) + 0.5e-4 * slope:
                p, mu = trial, (mu / 10 if mu > 1e-6 * self.k_max else 0.0)
            else:
                mu = max(10 * mu, 1e-6 * self.k_max)
        if p.residual <= self.force_tol:
            return p
        raise ConvergenceError(f"equilibrium at strain {eps:.6g} did not converge in {self.max_newton} "
                               f"Newton iterations (largest force {p.residual:.3g}; tolerance {self.force_tol:.3g})")

    def implicit_step(self, p: _Point, h: float) -> _Point | None:
        """Backward-Euler step of the overdamped dynamics D dq/dt = -g(q) over time h from p
        (walls fixed): solves g(q) + D (q - q_p) / h = 0 by Newton (matrix H + D / h).
        None if Newton fails (the caller shortens h)."""
        D = self.mech.drag
        q = p.q - h * p.g / D
        # the residual's rounding floor: D (q - q_p) / h with q known to ~1e-16 |q|
        r_tol = max(self.force_tol, 1e-15 * (float(np.abs(p.q).max()) + 1.0) * float(D.max()) / h)
        for _ in range(30):
            c = self.point(q, p.eps)
            r = c.g + D * (q - p.q) / h
            if np.abs(r).max() <= r_tol:
                return c
            dq = -self.factor(c, 1.0 / h).solve(r)
            if not np.all(np.isfinite(dq)) or np.abs(dq).max() > MAX_MOVE:
                return None
            q = q + dq
        return None

    def relax(self, p: _Point, crit, relax_tol: float) -> _Point:
        """The overdamped relaxation at fixed walls from p (no spring above threshold there), by
        backward Euler with the local error (h / 2 times the change of velocity over the step,
        l0) held below ``relax_tol``: returns the state at the first instant a spring reaches the
        threshold (its criterion within 1e-9 relative of it), or the equilibrium if none does."""
        D = self.mech.drag
        # first step 0.1 / k_max (the stiffest spring's relaxation time is 1 / k): scaling every
        # k by c then scales time by 1 / c and leaves every iterate as it was
        h, f, shrink = 0.1 / self.k_max, crit(p), 0
        for _ in range(100000):
            if p.residual <= self.force_tol:
                return p
            if h > 1e6:  # the rest of the way is Newton's
                return self.equilibrate(p.q, p.eps)
            new = self.implicit_step(p, h)
            if new is None:
                if h < 1e-12:
                    raise ConvergenceError(f"the relaxation at strain {p.eps:.6g} failed: no backward-Euler "
                                           f"step converges")
                h *= 0.25
                continue
            err = 0.5 * float(np.abs(new.q - (p.q - h * p.g / D)).max())
            if err > relax_tol and h > 1e-8:
                h *= max(0.2, 0.9 * math.sqrt(relax_tol / err))
                continue
            fn = crit(new)
            top = float(fn.max())
            if top > 0.0:
                if top <= 1e-9 * self.thr_scale or shrink > 60 or h < 1e-10:
                    return new
                with np.errstate(divide="ignore", invalid="ignore"):
                    frac = np.where(fn > 0, -f / (fn - f), np.inf)
                h *= float(np.clip(frac.min(), 1e-3, 1.0)) * (1 + 1e-7)
                shrink += 1
                continue
            p, f, shrink = new, fn, 0
            h *= min(2.0, 0.9 * math.sqrt(relax_tol / max(err, 1e-300)))
        raise ConvergenceError("the relaxation at fixed walls did not end")

    def tangent(self, p: _Point) -> np.ndarray:
        """dq/d eps along the equilibrium branch through p."""
        B = self.mech.blocks(self.k, p.d, p.length)
        return -self.factor(p, 0.0).solve(self.mech.strain_force(B))


# ------------------------------------------------------------------------------------ result
@dataclasses.dataclass(frozen=True)
class Record:
    """What :func:`solve` returns for one sample (NumPy values; units of the module): the
    model's internal record, which :func:`jaxfrac.quasistatic` and the method
    :class:`jaxfrac.QuasiStatic` turn into a :class:`jaxfrac.Result`
    (:mod:`jaxfrac.engine.hosted`; ``break_s``, ``n_factor`` and ``wall_time`` also into a
    :class:`jaxfrac.QuasiStaticInfo`).

    sigma_max, eps_max: the largest mean wall stress and the strain there.
    n_cut: springs cut (the initial crack not counted). E_s: the walls' work H0 W0 int sigma d eps.
    E_r: energy released by the cuts (in the criterion's units, as :class:`jaxfrac.Result`).
    break_spring, break_eps, break_sigma, break_energy, break_s: per cut spring, in the order
    cut: its index, the strain, the mean stress just before it, the energy it released, its
    criterion value then. curve_eps, curve_sigma_left, curve_sigma_right: the stress-strain
    curve. alive: (n_springs,) at the end; xy_end: (N, 2) positions at the end (mean vertical
    displacement zero, as the dynamics keep it). status: "disconnected", "max_strain" or
    "max_cuts". n_factor: LU factorisations used; wall_time: seconds.
    """

    sigma_max: float
    eps_max: float
    n_cut: int
    E_s: float
    E_r: float
    break_spring: np.ndarray
    break_eps: np.ndarray
    break_sigma: np.ndarray
    break_energy: np.ndarray
    break_s: np.ndarray
    curve_eps: np.ndarray
    curve_sigma_left: np.ndarray
    curve_sigma_right: np.ndarray
    alive: np.ndarray
    xy_end: np.ndarray
    status: str
    threshold: float
    criterion: str
    cascade: str
    walls: str
    n_factor: int
    wall_time: float

    @property
    def curve_sigma(self) -> np.ndarray:
        """Mean of the left and right wall stresses."""
        return 0.5 * (self.curve_sigma_left + self.curve_sigma_right)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(eps, sigma) of the stress-strain curve."""
        return self.curve_eps, self.curve_sigma


@dataclasses.dataclass(frozen=True)
class Equilibrium:
    """One equilibrium at a prescribed strain: positions (N, 2), wall stresses (left, right),
    every spring's criterion value s (0 for cut springs) and the elastic energy U."""

    xy: np.ndarray
    sigma: np.ndarray
    s: np.ndarray
    U: float


# ------------------------------------------------------------------------------------- input
def _check(k_springs, lattice, walls, criterion, energy_reading, threshold, tol):
    """(k, the threshold, the geometry the run steps: None -> the paper's 51 x 50 lattice, a
    Network -> its engine geometry), every argument checked."""
    if isinstance(k_springs, (Lattice, Network, NetworkGeometry)):
        raise InputError("quasistatic takes (k_springs, lattice): spring constants first")
    lattice = as_geometry(lattice)
    if walls not in _static.WALL_MODELS:
        raise InputError(f"unknown wall model {walls!r}; choose one of {', '.join(_static.WALL_MODELS)}")
    if criterion not in _criteria.CRITERIA:
        raise InputError(f"unknown criterion {criterion!r}; choose one of {', '.join(_criteria.CRITERIA)}")
    if energy_reading not in _criteria.ENERGY_READINGS:
        raise InputError(f"unknown energy_reading {energy_reading!r}; choose one of "
                         f"{', '.join(_criteria.ENERGY_READINGS)}")
    if energy_reading != "half" and criterion != "energy":
        raise InputError(f"energy_reading={energy_reading!r} applies to the energy criterion only")
    check_k(k_springs, lattice, batched=False)
    try:
        k = np.array(k_springs, float)
    except Exception:  # a tracer: this model is host code
        raise InputError("quasistatic needs concrete spring constants: it is NumPy host code, "
                         "not traceable or differentiable") from None
    thr = (1.0 if criterion == "force" else 5.0) if threshold is None else threshold
    _positive("threshold", thr)
    _positive("tol", tol)
    if tol >= 1e-2:
        raise InputError(f"tol is the relative precision of the cut strains and must be < 1e-2, got {tol}")
    return k, float(thr), lattice


def _positive(name, x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {x!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise InputError(f"{name} must be a positive finite number, got {v}")
    return v


def _positive_int(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise InputError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


# ------------------------------------------------------------------------------------ public
def equilibrium(k_springs, lattice: Lattice | None = None, *, strain: float, alive=None,
                walls: str = "free", criterion: str = "force", energy_reading: str = "half",
                force_tol: float = 1e-11, max_newton: int = 200) -> Equilibrium:
    """The equilibrium reached quasi-statically at wall strain ``strain`` with no spring cut
    beyond ``alive`` (default: the lattice's initial springs), from the unstrained lattice.

    ``force_tol``: largest net force left on an unknown (k2 l0). Strains are reached by
    continuation in steps of at most 0.01, so the branch followed is the loading path's.
    """
    k, _, lattice = _check(k_springs, lattice, walls, criterion, energy_reading, None, 1e-10)
    _positive("force_tol", force_tol)
    max_newton = _positive_int("max_newton", max_newton)
    strain = float(strain)
    if not math.isfinite(strain):
        raise InputError(f"strain must be finite, got {strain}")
    alive = lattice.initial_alive if alive is None else np.asarray(alive, bool)
    if alive.shape != (lattice.n_springs,):
        raise InputError(f"alive needs shape ({lattice.n_springs},), got {alive.shape}")
    mech = _mechanics(lattice, walls)
    solver = _Solver(mech, k * alive, force_tol, max_newton)
    p = solver.equilibrate(np.zeros(mech.n), 0.0)
    steps = max(1, int(math.ceil(abs(strain) / 0.01)))
    for eps in np.linspace(0.0, strain, steps + 1)[1:]:
        p = solver.equilibrate(p.q + (eps - p.eps) * solver.tangent(p), float(eps))
    s = np.where(solver.k > 0, _criteria.quantity(criterion, solver.k, p.length, energy_reading, mech.l0), 0.0)
    return Equilibrium(_positions(mech, p), mech.wall_stress(solver.k, p.d, p.length), s, p.U)


def _positions(mech: _Mechanics, p: _Point) -> np.ndarray:
    u = mech.displacements(p.q, p.eps)
    u[:, 1] -= u[:, 1].mean()  # the dynamics conserve the sum of vertical displacements (zero)
    return mech.lattice.xy + u


def solve(k_springs, lattice: Lattice | None = None, *, threshold: float | None = None,
          criterion: str = "force", energy_reading: str = "half", walls: str = "free",
          cascade: str = "relax", max_strain: float = 2.0, max_cuts: int | None = None,
          tol: float = 1e-10, max_step: float = 2e-3, force_tol: float = 1e-11,
          max_newton: int = 200, relax_tol: float = 1e-3) -> Record:
    """Fracture of one sample in the quasi-static limit v_s -> 0 (see the module docstring).

    The model's driver, returning its internal :class:`Record`; the public entry point is
    :func:`jaxfrac.quasistatic`, which takes the same arguments (documented there) and returns
    a :class:`jaxfrac.Result`.
    NumPy/SciPy host code: not differentiable.
    """
    t_start = time.perf_counter()
    k, thr, lattice = _check(k_springs, lattice, walls, criterion, energy_reading, threshold, tol)
    if cascade not in CASCADE_RULES:
        raise InputError(f"unknown cascade rule {cascade!r}; choose one of {', '.join(CASCADE_RULES)}")
    max_strain = _positive("max_strain", max_strain)
    max_step = _positive("max_step", max_step)
    _positive("force_tol", force_tol)
    max_newton = _positive_int("max_newton", max_newton)
    relax_tol = _positive("relax_tol", relax_tol)
    max_cuts = lattice.n_springs if max_cuts is None else _positive_int("max_cuts", max_cuts)

    run = _Fracture(lattice, walls, k, criterion, energy_reading, thr, force_tol, max_newton)
    while run.status is None:
        run.load(max_strain, max_step, tol)
        if run.status is None:
            run.cascade(cascade, max_cuts, relax_tol)
    return run.record(walls, cascade, time.perf_counter() - t_start)


class _Fracture:
    """One quasi-static run between its phases: the solver (its spring constants, 0 for the
    cut ones), the current equilibrium ``p`` and every spring's criterion margin ``f`` there,
    the curve and the cuts so far, the walls' work ``E_s``, the released energy ``E_r``, the
    dual forest of the cuts and why the run ended (``status``; None while it runs). Starts at
    the equilibrium at zero strain."""

    def __init__(self, lattice: Lattice, walls: str, k, criterion: str, energy_reading: str, thr: float,
                 force_tol: float, max_newton: int):
        self.lattice, self.criterion, self.energy_reading, self.thr = lattice, criterion, energy_reading, thr
        # every spring's threshold: thr, or thr x a network's own per-spring multipliers
        t = lattice.threshold
        self.thr_i = thr * (np.ones(lattice.n_springs) if t is None else np.asarray(t, float))
        self.mech = _mechanics(lattice, walls)
        self.solver = _Solver(self.mech, k * lattice.initial_alive, force_tol, max_newton)
        self.solver.thr_scale = float(np.max(self.thr_i))  # thr, or a network's largest own threshold
        self.parent, self.rank = _connectivity.initial_forest(lattice)
        self.curve: list[tuple[float, float, float]] = []
        self.breaks: list[tuple[int, float, float, float, float]] = []
        self.p = self.solver.equilibrate(np.zeros(self.mech.n), 0.0)
        self.observe(self.p)
        self.f = None
        self.E_s, self.E_r, self.status = 0.0, 0.0, None

    def crit(self, p: _Point) -> np.ndarray:
        """Criterion value minus threshold of every spring (-inf for cut ones)."""
        s = _criteria.quantity(self.criterion, self.solver.k, p.length, self.energy_reading, self.mech.l0)
        return np.where(self.solver.k > 0, s - self.thr_i, -np.inf)

    def observe(self, p: _Point) -> np.ndarray:
        """Add p's (eps, sigma_left, sigma_right) to the curve; returns the wall stresses."""
        sig = self.mech.wall_stress(self.solver.k, p.d, p.length)
        self.curve.append((p.eps, sig[0], sig[1]))
        return sig

    def _rates(self, p: _Point, dq) -> np.ndarray:
        """d s / d eps of every alive spring along the tangent dq (central differences)."""
        solver, mech, h = self.solver, self.mech, 1e-6
        def s_at(q, eps):
            return _criteria.quantity(self.criterion, solver.k, mech.springs(q, eps)[1], self.energy_reading, mech.l0)

        s_up, s_dn = s_at(p.q + h * dq, p.eps + h), s_at(p.q - h * dq, p.eps - h)
        return np.where(solver.k > 0, (s_up - s_dn) / (2 * h), 0.0)

    def load(self, max_strain: float, max_step: float, tol: float) -> None:
        """Loading: continuation to the strain of the next crossing, located to ``tol``
        (or to ``max_strain``: status "max_strain"); adds the elastic energy gained to E_s."""
        solver, crit = self.solver, self.crit
        p = self.p
        U_start = p.U
        f = crit(p)
        while f.max() <= 0.0:  # (a spring exactly at threshold at a cascade's end is below it)
            if p.eps >= max_strain:
                self.status = "max_strain"
                break
            dq = solver.tangent(p)
            rate = self._rates(p, dq)
            with np.errstate(divide="ignore", invalid="ignore"):
                gap = np.where(rate > 0, -f / rate, np.inf)
            step = min(1.02 * float(gap.min()) + 1e-12 * max(p.eps, 1e-3), max_step, max_strain - p.eps)
            trial = solver.equilibrate(p.q + step * dq, p.eps + step)
            f_trial = crit(trial)
            if f_trial.max() <= 0.0:
                p, f = trial, f_trial
                self.observe(p)
                continue
            p = _locate(solver, crit, p, f.max(), trial, f_trial.max(), tol)
            f = crit(p)
            break
        self.E_s += p.U - U_start
        self.p, self.f = p, f

    def cascade(self, rule: str, max_cuts: int, relax_tol: float) -> None:
        """The cascade at fixed strain: cut by ``rule`` and re-equilibrate (or relax) until no
        spring is above threshold or the run ends ("disconnected", "max_cuts")."""
        solver, p, f = self.solver, self.p, self.f
        while self.status is None:
            over = f > 0.0  # at a located crossing: the crossing spring (and any tied with it)
            if not over.any():
                break
            if rule == "one":
                cut = [int(np.argmax(f))]  # np.argmax: the lowest index of equal maxima
            else:  # "all"; "relax": at a crossing instant, the engine's rule
                cut = list(np.flatnonzero(over))
            self._cut(cut, p, f, max_cuts)
            try:
                if rule == "relax" and self.status is None:
                    p = solver.relax(solver.point(p.q, p.eps), self.crit, relax_tol)
                else:
                    p = solver.equilibrate(p.q, p.eps)
            except ConvergenceError:
                if self.status is None:
                    raise
                p = solver.point(p.q, p.eps)  # the walls are apart: keep the last positions
            self.observe(p)
            f = self.crit(p)
        self.p, self.f = p, f

    def _cut(self, cut: list[int], p: _Point, f: np.ndarray, max_cuts: int) -> None:
        """Cut the springs ``cut`` at the equilibrium p (margins f): record them and the
        energy they release, and set the status if the walls come apart or the cuts run out."""
        sig = self.observe(p)
        sigma_pre = float(sig.mean())
        for c in cut:
            s_c = float(f[c] + self.thr_i[c])
            released = float(_criteria.released(self.criterion, s_c, self.solver.k[c]))
            self.E_r += released
            self.breaks.append((c, p.eps, sigma_pre, released, s_c))
            self.solver.k[c] = 0.0
            faces = self.lattice.spring_faces
            _connectivity.host_union(self.parent, self.rank, faces[c, 0], faces[c, 1])
        if _connectivity.host_walls_disconnected(self.parent, self.lattice):
            self.status = "disconnected"
        elif len(self.breaks) >= max_cuts:
            self.status = "max_cuts"

    def record(self, walls: str, cascade: str, wall_time: float) -> Record:
        """The run's :class:`Record`."""
        eps_c, sl, sr = (np.array(c, float) for c in zip(*self.curve))
        sm = 0.5 * (sl + sr)
        i_max = int(np.argmax(sm))
        br = list(zip(*self.breaks)) if self.breaks else [[]] * 5
        return Record(
            sigma_max=float(sm[i_max]), eps_max=float(eps_c[i_max]), n_cut=len(self.breaks), E_s=float(self.E_s),
            E_r=float(self.E_r), break_spring=np.array(br[0], int), break_eps=np.array(br[1], float),
            break_sigma=np.array(br[2], float), break_energy=np.array(br[3], float), break_s=np.array(br[4], float),
            curve_eps=eps_c, curve_sigma_left=sl, curve_sigma_right=sr, alive=self.solver.k > 0,
            xy_end=_positions(self.mech, self.p), status=self.status, threshold=self.thr, criterion=self.criterion,
            cascade=cascade, walls=walls, n_factor=self.solver.n_factor, wall_time=wall_time,
        )


def _locate(solver: _Solver, crit, a: _Point, fa: float, b: _Point, fb: float, tol: float) -> _Point:
    """The equilibrium at the first crossing in (a.eps, b.eps]: Illinois on f = max(s) - thr,
    f(a) <= 0 < f(b), until the bracket is narrower than tol * eps; returns its upper end."""
    side = 0
    for _ in range(200):
        width = b.eps - a.eps
        if width <= tol * b.eps:
            return b
        c_eps = b.eps - fb * width / (fb - fa)
        c_eps = min(max(c_eps, a.eps + 1e-3 * width), b.eps - 1e-3 * width)
        w = (c_eps - a.eps) / width
        c = solver.equilibrate(a.q + w * (b.q - a.q), c_eps)
        fc = float(crit(c).max())
        if fc > 0.0:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
    raise ConvergenceError("the crossing strain was not located in 200 iterations")
