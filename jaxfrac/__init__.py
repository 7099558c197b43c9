"""jaxfrac: fracture of disordered spring lattices in JAX (Urabe & Takesue's model).

Importing jaxfrac changes no global JAX setting. Results are float64 by default, which needs
64-bit JAX enabled explicitly::

    import jaxfrac as jf
    jf.enable_x64()
"""

from __future__ import annotations

__version__ = "0.1.0"

import jax as _jax

from ._disorder import draw_soft, ensemble_spring_constants, spring_constants
from ._emt import emt_k_star, emt_youngs_modulus
from ._errors import BufferOverflowError, InputError, JaxfracError, StabilityError
from ._integrators import RK4, RKC, RKC2, Euler, Heun, Solver
from ._lattice import Lattice
from ._options import RECOMMENDED, Options, stability_bound
from ._results import Result
from ._reverse import Sensitivity, SensitivityInfo, sensitivity_map
from ._ensemble import Progress, run_ensemble
from ._run import ElasticResponse, elastic_response, simulate, simulate_batch
from ._sensitivity import Tangent
from ._simulate import STATUS_NAMES
from ._static import StaticResponse, static_response
from ._diffrax import Kvaerno5, Tsit5, simulate_diffrax
from ._hosted import QuasiStatic
from .quasistatic import QuasiStaticResult, quasistatic


def enable_x64(enable: bool = True) -> None:
    """Switch JAX to 64-bit floats (needed for jaxfrac's default float64 results)."""
    _jax.config.update("jax_enable_x64", enable)


__all__ = [
    "Lattice", "draw_soft", "spring_constants", "ensemble_spring_constants", "simulate", "simulate_batch", "run_ensemble",
    "Progress", "Tangent", "elastic_response", "ElasticResponse", "static_response", "StaticResponse", "quasistatic",
    "QuasiStaticResult", "sensitivity_map", "Sensitivity", "SensitivityInfo", "simulate_diffrax", "Tsit5", "Kvaerno5", "QuasiStatic", "Result",
    "Options", "RECOMMENDED", "RK4", "RKC", "RKC2", "Euler", "Heun", "Solver", "stability_bound", "emt_k_star", "emt_youngs_modulus",
    "enable_x64", "STATUS_NAMES", "JaxfracError", "InputError", "StabilityError",
    "BufferOverflowError", "__version__",
]
