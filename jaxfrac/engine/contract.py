"""The contract between the two engines, said once: codes, packed-row layouts, the stop rule.

The JAX loop (:mod:`jaxfrac.engine.loop`) and the C engine (``csrc/kernel.cc``) must agree on
every status code, on the order of the rows in which the lane state crosses the FFI boundary,
on the wall, criterion and solver codes, and on the order in which the stop rules are tried.
Each of these is a tuple here. Python reads the tuples; the C kernel includes
:func:`header`, generated from them at build time (:mod:`jaxfrac.engine.kernel` writes it beside the
compiled source and hashes it into the library's cache key), so no code is restated by hand.
"""

from __future__ import annotations

import os

from ..methods import base as _methods
from ..methods import integrators as _integrators
from ..physics import criteria as _criteria
from ..physics import forces as _forces

#: Why a lane stopped (index = code). "running" lanes are stepped; "idle" lanes hold no sample.
STATUS = ("running", "disconnected", "max_strain", "curve_buffer_full", "break_buffer_full",
          "unstable", "too_many_cuts_at_once", "idle", "step_collapsed")

#: The stop rule: after a step, the first of these that holds ends the run.
STOP_ORDER = ("unstable", "step_collapsed", "too_many_cuts_at_once", "break_buffer_full", "curve_buffer_full",
              "disconnected", "max_strain")

#: Per-lane scalars packed into a (len, B) float array and a (len, B) int32 array.
FLOAT_ROWS = ("t_part", "sigma_left", "sigma_right", "energy", "sigma_max", "eps_max", "E_s", "E_r",
              "energy_excess", "h", "rho")
INT_ROWS = ("n_full", "n_redo", "n_cut", "next_mark", "status", "n_curve", "n_evals", "n_reject")
#: Per-lane parameters (LaneParams) and the run's shared recording constants.
PARAM_ROWS = ("dt", "vs", "threshold", "max_strain")
RECORD_ROWS = ("record_every", "energy_tol", "H0", "W0")
#: The engine's control words: iteration budget, and whether to return when a lane finishes.
CONTROL_ROWS = ("max_steps", "stop_on_finish", "crossing", "crossing_iters", "n_particles")
#: The method's settings (floats): an adaptive method's tolerances, stage margin, growth cap,
#: largest step, collapse limit (a fraction of dt), the located crossing's tolerance (a fraction
#: of thr), and the stability interval below which a hybrid RKC's step is RK4(3) (0: never).
METHOD_ROWS = ("rtol", "atol", "margin", "facmax", "h_max", "h_collapse", "crossing_tol", "rk4_limit", "facmin",
               "safety", "error_exponent", "rk4_error_exponent")
#: The engine's constant arguments (after the lane state), in order. "threshold_scale": the
#: springs' threshold multipliers t in the layout of the spring constants k (the fold layout
#: for jaxfrac_run; jaxfrac_step takes it, in its lanes layout, after its ``active``), or an
#: empty array: no multipliers (every t is 1, and the kernel loads no field). A spring breaks
#: when s > threshold x t.
ENGINE_CONSTS = ("params", "record", "snap_target", "snap_is_stress", "grid_to_canon", "grid_faces", "control",
                 "method", "rkc_table", "threshold_scale")
#: How a crossing is refined (jaxfrac/engine/loop.py::_advance).
CROSSINGS = ("linear", "located")
#: Rows of the recorded break events (time, strain, mean stress before the cut, energy released)
#: and of the stress-strain curve.
BREAK_ROWS = ("time", "eps", "sigma", "energy")
CURVE_ROWS = ("eps", "sigma_left", "sigma_right")

#: Codes of the wall models, breaking criteria and kernel methods: each said where its rule is
#: (:mod:`jaxfrac.physics.forces`, :mod:`jaxfrac.physics.criteria`,
#: :mod:`jaxfrac.methods.integrators`, which also holds each method's coefficients); the header
#: carries them to the C kernel.
WALLS = _forces.WALLS
CRITERIA = _criteria.CRITERIA
SOLVERS = _integrators.KERNEL_SOLVERS
MAX_STAGES = 4  # the C kernel's wavefront has room for this many stages
#: The most tangent directions one engine call carries (more are split over several calls).
MAX_TANGENTS = 3


def code(table: tuple[str, ...], name: str) -> int:
    """The code of ``name`` in one of the tables above."""
    return table.index(name)


_C_NAMES = {  # the C identifiers the kernel uses for some entries (short, as C reads)
    "curve_buffer_full": "CURVE_FULL", "break_buffer_full": "BREAKS_FULL",
    "too_many_cuts_at_once": "TOO_MANY_CUTS", "step_collapsed": "COLLAPSED", "sigma_left": "SIG_L", "sigma_right": "SIG_R",
    "energy_excess": "EXCESS", "threshold": "THR",
}


def _c(name: str, prefix: str = "") -> str:
    return prefix + _C_NAMES.get(name, name).upper()


def _enum(name: str, table: tuple[str, ...], prefix: str = "", count: str | None = None) -> str:
    items = [f"{_c(x, prefix)} = {i}" for i, x in enumerate(table)]
    if count:
        items.append(f"{count} = {len(table)}")
    return f"enum {name} {{ {', '.join(items)} }};"


def _solver_tables() -> list[str]:
    """Each fixed-step method's stage table as C arrays of {numerator, denominator}."""
    METHODS = _integrators.FIXED_STEP  # the tables live with the Python step

    def rows(qs, width):
        qs = list(qs) + [0] * (width - len(qs))
        return "{" + ", ".join(f"{{{q.numerator if q else 0}, {q.denominator if q else 1}}}" for q in qs) + "}"

    methods = [METHODS[name] for name in SOLVERS if name in METHODS]
    assert [m.name for m in methods] == list(SOLVERS[:len(methods)]), "fixed-step methods come first"
    assert all(m.stages <= MAX_STAGES for m in methods)
    return [
        f"constexpr int MAX_STAGES = {MAX_STAGES};",
        "// Fixed-step methods (jaxfrac/methods/integrators.py): Y_{j+1} = y0 + h a_j k_j, y1 = y0 + sum h b_j k_j,",
        "// each coefficient {numerator, denominator}, one row per Solver code.",
        f"constexpr int SOLVER_STAGES[] = {{{', '.join(str(m.stages) for m in methods)}}};",
        "// Whether the method's step-size controller chooses its steps (Method.adaptive), per Solver code.",
        "constexpr bool SOLVER_ADAPTIVE[] = {"
        + ", ".join("true" if _methods.METHODS[name].adaptive else "false" for name in SOLVERS) + "};",
        "constexpr int SOLVER_A[][MAX_STAGES - 1][2] = {"
        + ", ".join(rows(m.a, MAX_STAGES - 1) for m in methods) + "};",
        "constexpr int SOLVER_B[][MAX_STAGES][2] = {" + ", ".join(rows(m.b, MAX_STAGES) for m in methods) + "};",
    ]


def header() -> str:
    """The C header the kernel includes (``contract.h``): every table above as an enum, each
    fixed-step method's coefficients, and the stop rule as one function with its conditions in
    :data:`STOP_ORDER`."""
    fields = " ".join(f"bool {x} = false;" for x in STOP_ORDER)
    chain = " : ".join(f"c.{x} ? {_c(x)}" for x in STOP_ORDER) + " : RUNNING"
    lines = [
        "// Generated from jaxfrac/engine/contract.py when the kernel is built: do not edit.",
        "#pragma once",
        _enum("Walls", WALLS),
        _enum("Criterion", CRITERIA),
        _enum("Solver", SOLVERS),
        *_solver_tables(),
        _enum("Status", STATUS),
        f"constexpr int NTMAX = {MAX_TANGENTS};  // the most tangent directions of one engine call",
        _enum("FloatRow", FLOAT_ROWS, "F_", "NF"),
        _enum("IntRow", INT_ROWS, "I_", "NI"),
        _enum("ParamRow", PARAM_ROWS, "P_", "NP"),
        _enum("RecordRow", RECORD_ROWS, "R_", "NR"),
        _enum("ControlRow", CONTROL_ROWS, "CTL_", "NCTL"),
        _enum("MethodRow", METHOD_ROWS, "M_", "NM"),
        _enum("CrossingRule", CROSSINGS, "X_"),
        "// jaxfrac_run's constant arguments after the lane state (threshold_scale: k's layout or empty).",
        _enum("EngineConst", ENGINE_CONSTS, "K_", "NK"),
        "constexpr int RKC_TABLE_COLS = 5;  // RKC.table(): (mu~_1 | 1 - mu - nu, mu, nu, mu~, gamma~)",
        _enum("BreakRow", BREAK_ROWS, "B_", "NB"),
        _enum("CurveRow", CURVE_ROWS, "C_", "NC"),
        "// The stop rule: the first condition that holds, in jaxfrac/engine/contract.py's STOP_ORDER.",
        f"struct StopConditions {{ {fields} }};",
        f"inline int stop_status(const StopConditions& c) {{ return {chain}; }}",
        "",
    ]
    return "\n".join(lines)


def write_header(directory) -> str:
    """Write :func:`header` to ``directory/contract.h`` (for a build); return the path."""
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, "contract.h")
    with open(path, "w") as f:
        f.write(header())
    return path



def write_rkc_table(directory, max_stages: int = 16) -> str:
    """Write ``rkc_table.h`` (the RKC stage table as a C array) for the stand-alone kernel
    benchmark, which has no Python to pass it as data."""
    tab = _integrators.RKC(max_stages=max_stages).table()
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, "rkc_table.h")
    with open(path, "w") as f:
        f.write(f"// Generated from jaxfrac.RKC(max_stages={max_stages}).table(): do not edit.\n#pragma once\n")
        f.write(f"constexpr int RKC_MAX_STAGES = {max_stages};\n")
        f.write("constexpr double RKC_TABLE[] = {" + ", ".join(repr(float(x)) for x in tab.ravel()) + "};\n")
    return path
