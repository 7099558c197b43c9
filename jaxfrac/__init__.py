"""jaxfrac: fracture of disordered spring lattices in JAX (Urabe & Takesue's model).

Importing jaxfrac changes no global JAX setting. Results are float64 by default, which needs
64-bit JAX enabled explicitly::

    import jaxfrac as jf
    jf.enable_x64()
"""

from __future__ import annotations

import jax as _jax

from ._errors import BufferOverflowError, InputError, JaxfracError, StabilityError
from ._version import __version__
from .engine.diffrax_loop import Kvaerno5, Tsit5
from .engine.hosted import QuasiStatic, QuasiStaticInfo, quasistatic
from .engine.kernel import KernelUnavailable
from .engine.results import Result
from .engine.state import STATUS_NAMES
from .methods.integrators import RK4, RKC, RKC2, Euler, Heun, Solver
from .methods.quasistatic import ConvergenceError
from .methods.stabilized4 import Stabilized4
from .physics.disorder import (draw_soft, draw_thresholds, ensemble_spring_constants, ensemble_thresholds,
                               spring_constants, threshold_key)
from .physics.emt import emt_k_star, emt_youngs_modulus
from .physics.lattice import Lattice
from .physics.static import StaticResponse, static_response
from .run.ensemble import EnsembleInterrupted, Progress, run_ensemble
from .run.options import RECOMMENDED, Options, stability_bound
from .run.reverse import Sensitivity, SensitivityInfo, sensitivity_map
from .run.sensitivities import Tangent
from .run.simulate import ElasticResponse, elastic_response, simulate, simulate_batch

def enable_x64(enable: bool = True) -> None:
    """Switch JAX to 64-bit floats (needed for jaxfrac's default float64 results)."""
    _jax.config.update("jax_enable_x64", enable)


__all__ = [
    "Lattice", "draw_soft", "spring_constants", "ensemble_spring_constants", "draw_thresholds", "ensemble_thresholds",
    "threshold_key", "simulate", "simulate_batch", "run_ensemble",
    "Progress", "Tangent", "elastic_response", "ElasticResponse", "static_response", "StaticResponse", "quasistatic",
    "QuasiStaticInfo", "sensitivity_map", "Sensitivity", "SensitivityInfo", "Tsit5", "Kvaerno5", "QuasiStatic", "Result",
    "Options", "RECOMMENDED", "RK4", "RKC", "RKC2", "Stabilized4", "Euler", "Heun", "Solver", "stability_bound", "emt_k_star", "emt_youngs_modulus",
    "enable_x64", "STATUS_NAMES", "JaxfracError", "InputError", "StabilityError",
    "BufferOverflowError", "KernelUnavailable", "ConvergenceError", "EnsembleInterrupted", "__version__",
]
