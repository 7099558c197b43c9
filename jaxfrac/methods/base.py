"""The method protocol and the one registry of methods.

Every way of stepping a run in time is a :class:`Method`: an equinox Module whose fields are its
settings (tolerances, stages, ...) and whose class says what it is:

* ``name``: how ``solver=`` and ``jaxfrac run --solver`` name it;
* ``adaptive``: its step sizes are its controller's (rtol / atol apply; ``dt`` is then the first
  step and the cap after a cut); a fixed-step method steps dt;
* ``host``: it runs a host-driven loop of its own (diffrax between break events, the quasi-static
  cascade: :mod:`jaxfrac.engine.hosted`) instead of the engines' step; such a method cannot be
  traced, differentiated or run on the C kernel;
* ``kernel_code``: its code in the C kernel's ``Solver`` enum (``None``: the C kernel does not
  execute it; it runs on the pure-JAX engine or, if ``host``, on the host);
* ``snapshots``: it takes snapshots;
* ``reversible()``: the method as reverse mode (:func:`jaxfrac.sensitivity_map`) steps it (the
  same floats, a step ``jax.grad`` passes through), or None where it has none.

An engine method (:class:`jaxfrac.methods.integrators.Solver`) adds its step, its order, its
stability interval and (adaptive) its error estimate and step-size controller.

:data:`METHODS` is the registry: the CLI's ``--solver`` choices, the validation of the run
options and the C kernel's solver codes (:mod:`jaxfrac.engine.contract`) are all read from it
(and from :data:`jaxfrac.methods.integrators.KERNEL_SOLVERS`, the kernel methods' code order).
A method enters it with :func:`register` where it is defined.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx

#: Every method by name, in the order registered (the engines' methods first).
METHODS: dict[str, type] = {}


class Method(eqx.Module):
    """The protocol every method follows (see the module docstring)."""

    name: ClassVar[str]
    adaptive: ClassVar[bool] = False
    host: ClassVar[bool] = False
    kernel_code: ClassVar[int | None] = None
    snapshots: ClassVar[bool] = True

    def reversible(self) -> "Method | None":
        """The method whose steps reverse mode differentiates: a fixed-step method itself (its
        loops have fixed trip counts); an adaptive one has none unless it says so."""
        return None if self.adaptive else self


def register(cls):
    """Class decorator: enter a method into :data:`METHODS` under its ``name``."""
    if cls.name in METHODS and METHODS[cls.name] is not cls:
        raise ValueError(f"a method named {cls.name!r} is registered already")
    METHODS[cls.name] = cls
    return cls


def get_method(solver) -> Method:
    """The method ``solver`` is (a :class:`Method`) or names (a registered name, with its
    default settings)."""
    if isinstance(solver, Method):
        return solver
    if isinstance(solver, str) and solver in METHODS:
        return METHODS[solver]()
    raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(METHODS)} (or pass a method, e.g. "
                     "jaxfrac.RKC(rtol=1e-8), jaxfrac.RKC2(stages), jaxfrac.Tsit5(rtol=1e-9))")


def names(**where) -> tuple[str, ...]:
    """The registered names whose class attributes equal ``where`` (e.g. ``host=True``)."""
    return tuple(n for n, cls in METHODS.items() if all(getattr(cls, k) == v for k, v in where.items()))
