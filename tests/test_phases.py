"""The two engines phase by phase: both are given the same lane state and take one step, and
the fields each phase of the step writes are compared in the order of the phases (advance,
locate, cut, observe, stop), so that a divergence names its phase instead of appearing as a
different run.

The states are those of the C engine's own run at chosen iterations: an ordinary step, the
step in which the first spring crosses the threshold (the redo, the cut and its records), the
step after it, and the step that disconnects the walls (the last cut and the stop rule). With a
fixed-step method the JAX loop takes its step with the C kernel's trial step (``engine="jax"``
on the ffi backend), so both start each phase from the same floats; what they compute after the
trial step is each engine's own code (crossing location, cuts and union-find, E_s, curve,
snapshots, guard, stop rule). An adaptive method's JAX step is the pure-JAX one (equal to the
kernel's to rounding).
"""

import dataclasses

import jax
import numpy as np
import pytest

import jaxfrac as jf
from jaxfrac.engine.c_engine import run_lanes_c
from jaxfrac.engine.loop import init_lanes, step_lanes
from jaxfrac.run import options as _options
from jaxfrac.run import prepare as _prepare

from conftest import BACKENDS, disorder

pytestmark = pytest.mark.skipif("ffi" not in BACKENDS, reason="C kernel unavailable")

#: The lane-state fields each phase writes (jaxfrac/engine/loop.py), in the order they run.
PHASES = {
    "advance/locate": ("u", "h", "n_full", "n_redo", "t_part", "n_evals", "n_reject"),
    "cut": ("k", "parent", "rank", "n_cut", "breaks", "break_spring", "E_r", "v", "sigma", "energy"),
    "observe": ("E_s", "sigma_max", "eps_max", "energy_excess", "next_mark", "curve", "n_curve", "snap_u",
                "snap_alive", "snap_at", "snap_taken"),
    "stop": ("status",),
}

CASES = {  # the paper's method with snapshots; the hybrid adaptive RKC with located crossings
    "rk4": dict(vs=2e-2, snapshot_strains=(0.004,), snapshot_stresses=(0.15,)),
    "rkc_hybrid": dict(vs=2e-2, solver=jf.RKC(rtol=1e-8, hybrid=True), crossing="located"),
}


def _setup(small, kw):
    k = disorder(small, 0.2, seed=4)[None]
    _, opts, _, _, dtype, _, spec, rec = _prepare.prepare(k, small, True, dict(backend="ffi", **kw))
    B = _options.lanes_for(1, "ffi")
    par = _options.lane_params(opts, B, dtype)
    active = np.arange(B) < 1
    st0 = init_lanes(spec, rec, par, _prepare.grid_lanes(small, k, B, dtype), active)
    return spec, rec, par, st0


def _state_at(spec, rec, par, st0, i):
    return run_lanes_c(spec, rec, par, st0, i)[0] if i else st0


def _first(spec, rec, par, st0, pred, hi):
    """The fewest iterations of the C engine after which pred(state) holds (bisection)."""
    lo = 0
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if pred(_state_at(spec, rec, par, st0, mid)):
            hi = mid
        else:
            lo = mid
    return hi


def _compare(c, j, where):
    for phase, names in PHASES.items():
        for name in names:
            a, b = np.asarray(getattr(c, name)), np.asarray(getattr(j, name))
            if a.dtype.kind in "fc":
                ok = np.allclose(a, b, rtol=1e-11, atol=1e-12, equal_nan=True)
            else:
                ok = np.array_equal(a, b)
            assert ok, f"{where}: the engines differ in the {phase} phase ({name})"


@pytest.mark.parametrize("case", list(CASES))
def test_each_phase_of_a_step_agrees_between_the_engines(small, case):
    spec, rec, par, st0 = _setup(small, CASES[case])
    end, iters = run_lanes_c(spec, rec, par, st0, 10**7)
    total = int(iters)
    assert jf.STATUS_NAMES[int(np.asarray(end.status)[0])] == "disconnected"
    first_cut = _first(spec, rec, par, st0, lambda s: int(np.asarray(s.n_cut)[0]) > 0, total)
    # the JAX loop, with the C kernel's trial step (the ffi trial step is fixed-step only: an
    # adaptive method's is the JAX one, equal to the kernel's to rounding)
    step = spec.step if not spec.step.solver.adaptive else dataclasses.replace(spec.step, backend="xla")
    jspec = dataclasses.replace(spec, engine="jax", step=step)
    jstep = jax.jit(lambda s: step_lanes(jspec, rec, par, s))
    points = {"an ordinary step": 5, "the first crossing": first_cut - 1, "the step after it": first_cut,
              "the disconnecting cut": total - 1}
    for where, i in points.items():
        st = _state_at(spec, rec, par, st0, i)
        c, _ = run_lanes_c(spec, rec, par, st, 1)
        _compare(c, jstep(st), f"{case}, {where} (iteration {i})")
    # the states were what their names say: a cut in the first crossing's step, the stop at the end
    st = _state_at(spec, rec, par, st0, first_cut - 1)
    assert int(np.asarray(run_lanes_c(spec, rec, par, st, 1)[0].n_cut)[0]) >= 1 > int(np.asarray(st.n_cut)[0])
    last = run_lanes_c(spec, rec, par, _state_at(spec, rec, par, st0, total - 1), 1)[0]
    assert jf.STATUS_NAMES[int(np.asarray(last.status)[0])] == "disconnected"
