"""Explicit one-step integrators for dy/dt = f(y), written as pure functions.

Each solver's ``step(f, y0, f0, h)`` takes the already-known slope ``f0 = f(y0)`` (the previous
step's last evaluation, "first same as last") and returns y(t0 + h). ``stability_limit`` is the
length of the stability interval on the negative real axis, |h lambda| <= limit.
The C kernel implements the same two solvers with the same arithmetic order (``kernel_code``,
the solver's index in :data:`jaxfrac._contract.SOLVERS`).
"""

from __future__ import annotations

from typing import Callable, ClassVar

import equinox as eqx
import jax

from ._contract import SOLVERS as _CODES


class Solver(eqx.Module):
    name: ClassVar[str]
    order: ClassVar[int]
    stages: ClassVar[int]
    stability_limit: ClassVar[float]
    kernel_code: ClassVar[int]

    def step(self, f: Callable, y0, f0, h):
        raise NotImplementedError


class Euler(Solver):
    """Forward Euler: y1 = y0 + h f(y0). First order, stable for |h lambda| <= 2."""

    name = "euler"
    order = 1
    stages = 1
    stability_limit = 2.0
    kernel_code = _CODES.index("euler")

    def step(self, f, y0, f0, h):
        return jax.tree.map(lambda y, k: y + h * k, y0, f0)


class RK4(Solver):
    """Classic fourth-order Runge-Kutta. Stable for |h lambda| <= 2.785 on the negative axis."""

    name = "rk4"
    order = 4
    stages = 4
    stability_limit = 2.785293563405282
    kernel_code = _CODES.index("rk4")

    def step(self, f, y0, f0, h):
        # Increment accumulated stage by stage, then added to y0 once (the C kernel's order:
        # it never holds more than one stage's slope, and small increments are summed before
        # they meet the larger y0, which matters in float32).
        add = lambda a, b, c: jax.tree.map(lambda x, y: x + c * y, a, b)  # noqa: E731
        k1 = f0
        inc = jax.tree.map(lambda k: (h / 6) * k, k1)
        k2 = f(add(y0, k1, h * 0.5))
        inc = add(inc, k2, h / 3)
        k3 = f(add(y0, k2, h * 0.5))
        inc = add(inc, k3, h / 3)
        k4 = f(add(y0, k3, h))
        inc = add(inc, k4, h / 6)
        return jax.tree.map(lambda y, d: y + d, y0, inc)


SOLVERS = {"rk4": RK4, "euler": Euler}


def get_solver(solver) -> Solver:
    if isinstance(solver, Solver):
        return solver
    if solver in SOLVERS:
        return SOLVERS[solver]()
    raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
