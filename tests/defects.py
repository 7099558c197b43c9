"""Deliberate-defect check ("mutation check") of the test suite.

What it proves: each entry of DEFECTS below is a small, realistic slip (one or two lines) that
breaks one rule of the model or of its numerics -- a spring cut in compression, E_s by the
rectangle rule, a tie not going to the lowest index, a wrong RK4 coefficient, a checkpoint that
alters a field, ... -- in the C engine (jaxfrac/engine/csrc/kernel.cc), the pure-JAX loop or a
Python-only path. The check applies each defect, alone, to a fresh copy of the tree and runs the
tests there: the suite must fail on every one of them. A defect the suite lets pass (MISSED)
is a rule nothing checks.

How to run it (from the repository root; it takes the tree's tracked and untracked-but-not-
ignored files, so uncommitted edits are included):

    python tests/defects.py              # the default suite (the README's test command,
                                         # python -m pytest -x -q) on every defect: hours
    python tests/defects.py --quick      # each defect's own `tests` selection: minutes
    python tests/defects.py --only rk4-coefficient,e-r-misses-disconnecting-cut --quick
    python tests/defects.py --list       # the defects, one a line
    python tests/defects.py -j 2 --json out.json

Result per defect: "caught" (pytest exit code 1: tests failed), "MISSED" (exit code 0), or
"ERROR" (any other exit code -- 2 collection or usage error, 4, 5 -- or the patched tree does not
import or its kernel does not compile: a broken patch is not a catch; or a timeout). The table
gives the first failing test's node id; the JSON report (``--json``, default
defects-report.json in the working directory) has each run's output tail. Exit status 0 only
if every selected defect was caught.

Each defect's patch is an exact snippet (``old``, which must occur exactly once in ``file``) and
its replacement (``new``); a tuple of snippets makes several edits in the same file. A snippet
that is not found exactly once means the list is stale: the check fails loudly. Defects in the C
source get a private kernel cache (``JAXFRAC_CACHE``), so their kernel is rebuilt from the
patched source (the cache key hashes the source and the generated contract.h anyway: Python
defects that change the header, the RK4 table or the stop order, rebuild it too). Paths are
repository-relative, one ``file`` per defect.

This file is not collected by pytest (its name does not start with ``test_``).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
C_SOURCE = "jaxfrac/engine/csrc/kernel.cc"
# The README's `python -m pytest`, stopping at the first failure, in one process: under pytest-xdist
# (the suite's default -n 2) -x ends a failing run as "interrupted", exit code 2, not 1.
FULL_SUITE = ("-x", "-q", "-p", "no:cacheprovider", "-n", "0")


@dataclasses.dataclass(frozen=True)
class Defect:
    id: str  # short slug
    what: str  # the rule it breaks, one sentence
    file: str  # repository-relative path of the one file it edits
    old: str | tuple[str, ...]  # exact snippet(s), each occurring exactly once in `file`
    new: str | tuple[str, ...]  # replacement(s)
    tests: tuple[str, ...]  # pytest selection expected to catch it (quick mode)

    def edits(self) -> list[tuple[str, str]]:
        olds = (self.old,) if isinstance(self.old, str) else tuple(self.old)
        news = (self.new,) if isinstance(self.new, str) else tuple(self.new)
        if len(olds) != len(news):
            raise ValueError(f"defect {self.id}: {len(olds)} snippets, {len(news)} replacements")
        return list(zip(olds, news))

    @property
    def in_c(self) -> bool:
        return self.file == C_SOURCE


# Frequently used selections (node ids of the default suite).
RULES = "tests/test_rules.py"
INDEPENDENT = RULES + "::test_engines_agree_with_an_independent_model"
C_VS_JAX = "tests/test_fracture.py::test_c_engine_equals_the_jax_loop"
RKC_ENGINES = "tests/test_methods.py::test_engines_agree_for_rkc"
PHASES = "tests/test_phases.py"  # the engines phase by phase, from the same lane state
NET = "tests/test_network_engine.py"  # spring networks on the pure-JAX engine

K = C_SOURCE  # short names for the files the defects edit
SIM, STEP, INTEG = "jaxfrac/engine/loop.py", "jaxfrac/engine/step.py", "jaxfrac/methods/integrators.py"
OBS = "jaxfrac/physics/observables.py"
S4, S4_TESTS = "jaxfrac/methods/stabilized4.py", "tests/test_stabilized4.py"
KBUILD = "tests/test_kernels.py::test_the_kernel_builds_and_passes_its_rule_check_where_a_compiler_is_found"

DEFECTS: list[Defect] = [
    # ---- cut: the force criterion, tension only (MODEL.md: compression never breaks a spring)
    Defect("c-cut-in-compression", "The C engine cuts every alive spring with |s| above threshold at a crossing "
           "instant, compressed ones included (the tension check dropped).", K,
           "if (!((sp > thr_at(p) && kp > T(0)) || p == target[s])) continue;",
           "if (!((std::abs(sp) > thr_at(p) && kp > T(0)) || p == target[s])) continue;",
           (RULES + "::test_no_spring_is_cut_in_compression",)),
    Defect("jax-cut-in-compression", "The JAX loop cuts every alive spring with |s| above threshold at a crossing "
           "instant, compressed ones included (the tension check dropped).", SIM,
           "mask = crossed & (((s2 > thr) & (k2 > 0)) | (jnp.arange(G)[:, None] == target))",
           "mask = crossed & (((jnp.abs(s2) > thr) & (k2 > 0)) | (jnp.arange(G)[:, None] == target))",
           (RULES + "::test_a_compressed_spring_is_never_cut",)),
    Defect("c-force-quantity-abs", "The C kernel's force-rule quantity is |k (l - 1)|, so compressed springs "
           "cross the threshold (its rule check then refuses the kernel).", K,
           "return criterion.kind == FORCE ? t : W(t * T(criterion.coef)) * vabs(stretch);",
           "return criterion.kind == FORCE ? vabs(t) : W(t * T(criterion.coef)) * vabs(stretch);",
           (KBUILD,)),
    # ---- observe: E_s by the trapezoid rule on (eps, sigma)
    Defect("c-e-s-rectangle", "The C engine integrates E_s by the right rectangle rule (sigma at the step's end) "
           "instead of the trapezoid.", K,
           "fs(F_E_S, s) += E_s_increment(E.H0, E.W0, mean_old, mean_pre[s], eps_new[s] - eps_old[s]);",
           "fs(F_E_S, s) += E.H0 * E.W0 * mean_pre[s] * (eps_new[s] - eps_old[s]);",
           (RULES + "::test_E_s_is_the_work_of_the_walls", KBUILD)),
    Defect("jax-e-s-rectangle", "The JAX loop integrates E_s by the right rectangle rule (sigma at the step's end) "
           "instead of the trapezoid.", SIM,
           "observables.E_s_increment(lat.H0, lat.W0, mean_old, mean_pre, eps_new - eps_old)",
           "lat.H0 * lat.W0 * mean_pre * (eps_new - eps_old)",
           (C_VS_JAX,)),
    Defect("rule-e-s-rectangle", "The statement of the E_s rule (jaxfrac/physics/observables.py, which both engines "
           "follow) is the right rectangle rule instead of the trapezoid.", OBS,
           "return H0 * W0 * 0.5 * (mean_old + mean_new) * deps", "return H0 * W0 * mean_new * deps",
           (RULES + "::test_E_s_is_the_work_of_the_walls", C_VS_JAX, KBUILD)),  # its [xla] case is slow
    Defect("c-strain-one-wall", "The C engine's strain counts one moving wall (v_s t / W0): its load-time check "
           "against jaxfrac/physics/observables.py refuses the kernel.", K,
           "inline T strain(T t, T vs, T W0) { return T(2) * vs * t / W0; }",
           "inline T strain(T t, T vs, T W0) { return vs * t / W0; }",
           (KBUILD,)),
    # ---- locate: an exact tie goes to the lowest spring index
    Defect("c-tie-highest-index", "The C sweep resolves an exact tie of crossing times to the highest spring "
           "index instead of the lowest.", K,
           "(fr == X.frac[x] && p < X.arg[x])", "(fr == X.frac[x] && p > X.arg[x])",
           (RULES + "::test_an_exact_tie_goes_to_the_lowest_index",)),
    Defect("jax-tie-highest-index", "The JAX step resolves an exact tie of crossing times to the highest spring "
           "index instead of the lowest.", STEP,
           "arg = jnp.argmin(frac_all)  # first index among equal minima",
           "arg = frac_all.size - 1 - jnp.argmin(frac_all[::-1])",
           (RULES + "::test_a_tie_in_the_trial_step_reports_the_lowest_index",)),
    # ---- observe: E_r is the sum of every cut's released energy
    Defect("c-e-r-misses-disconnecting-cut", "The C engine leaves the energy released at the disconnecting "
           "instant out of E_r.", K,
           "fs(F_E_R, s) += released[s];", "if (!disc[s]) fs(F_E_R, s) += released[s];", (INDEPENDENT,)),
    Defect("jax-e-r-misses-disconnecting-cut", "The JAX loop leaves the energy released at the disconnecting "
           "instant out of E_r.", SIM,
           "E_r=st.E_r + cuts.released,", "E_r=st.E_r + jnp.where(cuts.disconnected, 0.0, cuts.released),",
           (C_VS_JAX, PHASES)),
    # ---- stop: the run ends at the cut that disconnects the walls
    Defect("c-stops-one-cut-late", "The C engine tests the walls' connectivity before this instant's cuts are "
           "joined in the dual forest, so it stops one cut instant late.", K,
           ("int count = 0, nvalid = 0;",
            "disc[s] = uf_find<T>(E.parent, Bs, slot0, E.n_faces) == uf_find<T>(E.parent, Bs, slot0, E.n_faces + 1);"),
           ("int count = 0, nvalid = 0;\n        "
            "disc[s] = uf_find<T>(E.parent, Bs, slot0, E.n_faces) == uf_find<T>(E.parent, Bs, slot0, E.n_faces + 1);",
            ""),
           (RULES + "::test_the_run_stops_at_the_cut_that_disconnects_the_walls",)),
    Defect("jax-stops-one-cut-late", "The JAX loop tests the walls' connectivity before this instant's cuts are "
           "joined in the dual forest, so it stops one cut instant late.", SIM,
           ("    faces = jnp.asarray(tab[\"grid_faces\"])[cut]  # (X, B, 2)\n",
            "    disconnected = crossed & _connectivity.walls_disconnected(parent, spec.lattice, tab[\"depth\"])\n"),
           ("    disconnected = crossed & _connectivity.walls_disconnected(parent, spec.lattice, tab[\"depth\"])\n"
            "    faces = jnp.asarray(tab[\"grid_faces\"])[cut]  # (X, B, 2)\n", ""),
           (C_VS_JAX,)),
    Defect("c-stops-one-cut-early", "The C engine's break buffer counts as overfull when it is exactly full "
           "(>= for >), so a run whose buffer just fits stops one cut early.", K,
           "overflow[s] = is(I_N_CUT, s) + count > E.M;", "overflow[s] = is(I_N_CUT, s) + count >= E.M;",
           ("tests/test_fracture.py::test_simultaneous_stops_follow_the_contract_order",)),
    Defect("jax-stops-one-cut-early", "The JAX loop's break buffer counts as overfull when it is exactly full "
           "(>= for >), so a run whose buffer just fits stops one cut early.", SIM,
           "overflow = n_cut + count > spec.max_breaks", "overflow = n_cut + count >= spec.max_breaks",
           (RULES + "::test_a_break_buffer_that_just_fits_is_not_overfull",)),
    # ---- advance: the integrators' tables (the C kernel executes the same tables from contract.h)
    Defect("rk4-coefficient", "RK4's third stage is taken at y0 + h/3 k2 instead of y0 + h/2 k2 (one entry "
           "of the table both engines execute).", INTEG,
           "a = (F(1, 2), F(1, 2), F(1))", "a = (F(1, 2), F(1, 3), F(1))",
           ("tests/test_stability_and_inputs.py::test_stability_limits_come_from_the_method_tables",)),
    Defect("rkc-gamma-coefficient", "RKC2's gamma~_j uses a_j instead of a_{j-1} (the coefficient table both "
           "engines read).", INTEG,
           "rows.append((1.0 - mu - nu, mu, nu, mu_t, -a[j - 1] * mu_t))",
           "rows.append((1.0 - mu - nu, mu, nu, mu_t, -a[j] * mu_t))",
           ("tests/test_methods.py::test_rkc_step_is_second_order_and_its_estimate_third",)),
    Defect("c-rkc-recurrence", "The C engine's RKC stage recurrence takes nu_j times Y_{j-1} instead of "
           "Y_{j-2}.", K,
           "c0 * load(a0 + j * L) + mu * load(a1 + j * L) + nu * load(a2 + j * L) + mut * Fp[p][j] +",
           "c0 * load(a0 + j * L) + mu * load(a1 + j * L) + nu * load(a1 + j * L) + mut * Fp[p][j] +",
           (RKC_ENGINES,)),
    # ---- threshold disorder (issue 24 item 4): s > threshold x t_i, each spring's own multiplier
    Defect("c-crossing-ignores-multiplier", "The C sweeps' crossing check compares a diagonal spring's s with the "
           "lane's threshold, not with threshold x its own multiplier.", K,
           ("over_lo |= s_lo > (tlo ? thr * load(tlo + j * ts) : thr);",
            "over_up |= s_up > (tup ? thr * load(tup + j * ts) : thr);",
            "if (full->thr_scale) tl = tl * load(full->thr_scale->at(f, c, j));"),
           ("over_lo |= s_lo > thr;", "over_up |= s_up > thr;", ""),
           ("tests/test_thresholds.py",)),
    Defect("c-cut-ignores-multiplier", "The C engine's cut phase cuts every alive spring above the lane's "
           "threshold, not above its own (threshold x multiplier).", K,
           "if (!((sp > thr_at(p) && kp > T(0)) || p == target[s])) continue;",
           "if (!((sp > thr_[s] && kp > T(0)) || p == target[s])) continue;",
           ("tests/test_thresholds.py",)),
    Defect("jax-located-lane-threshold", "The JAX loop's located crossing aims at the lane's threshold instead of "
           "the target spring's own (threshold x multiplier).", SIM,
           "    return lambda a: par.threshold * _pick(scale, a)",
           "    return lambda a: par.threshold",
           ("tests/test_thresholds.py",)),
    Defect("threshold-draw-shares-k-stream", "The thresholds are drawn from the sample's own key (the stream "
           "of its soft/hard draw) instead of an independent fold of it.", "jaxfrac/physics/disorder.py",
           "    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), sample), THRESHOLD_STREAM)",
           "    return jax.random.fold_in(jax.random.PRNGKey(seed), sample)",
           ("tests/test_thresholds.py::test_draws_follow_their_laws_and_are_reproducible",)),
    # ---- locate: the crossing time
    Defect("c-linear-crossing-wrong-end", "The C sweep's linear crossing fraction is measured from the step's "
           "end, (s1 - thr)/(s1 - s0), instead of its start.", K,
           "T fr = (tl[l] - s0[l]) / (s1[l] - s0[l]);", "T fr = (s1[l] - tl[l]) / (s1[l] - s0[l]);",
           (INDEPENDENT,)),
    Defect("jax-linear-crossing-wrong-end", "The JAX step's linear crossing fraction is measured from the step's "
           "end, (s1 - thr)/(s1 - s0), instead of its start.", STEP,
           "jnp.clip((thr - s0) / jnp.where(cross, s1 - s0, 1.0), 0.0, 1.0)",
           "jnp.clip((s1 - thr) / jnp.where(cross, s1 - s0, 1.0), 0.0, 1.0)",
           (NET + "::test_triangular90_matches_the_reference",)),  # the pure-JAX step's linear redo on a
            # network against the reference model (the lattice's independent-model case of the JAX loop is slow)
    Defect("c-located-no-illinois", "The C engine's located crossing drops the Illinois halving of the "
           "retained end when the bracket's upper end moves twice (plain regula falsi).", K,
           "if (halve) glo *= T(0.5);", "",
           (RKC_ENGINES,)),
    Defect("jax-located-converged-on-one-side", "The JAX loop's located crossing takes any iterate below "
           "threshold + tol as converged (g <= tol instead of |g| <= tol).", SIM,
           "done = c[\"done\"] | (live & ~switch & (jnp.abs(g) <= spec.crossing_tol * thr(c[\"a\"])))",
           "done = c[\"done\"] | (live & ~switch & (g <= spec.crossing_tol * thr(c[\"a\"])))",
           (RKC_ENGINES,)),
    # ---- advance: the step-size controller and the error estimate
    Defect("c-controller-safety", "The C engine's step-size controller uses a safety factor 0.9 of its own "
           "instead of the method's (RKC.safety = 0.8, passed as a row).", K,
           "std::max(E.method[M_SAFETY] * grow, E.method[M_FACMIN])",
           "std::max(T(0.9) * grow, E.method[M_FACMIN])",
           (RKC_ENGINES,)),
    Defect("jax-controller-exponent", "The JAX loop's step-size controller grows an RKC2 step by err^(-1/2) "
           "instead of err^(-1/3) (the estimate's order).", INTEG,
           "e ** (-self.error_exponent))", "e ** (-1.0 / 2.0))",
           (RKC_ENGINES,)),
    Defect("c-error-estimate-sign", "The C engine's RKC error estimate takes 0.8 (y1 - y0) instead of "
           "0.8 (y0 - y1), an O(h) quantity instead of the O(h^3) local error.", K,
           "V<T> est = T(0.8) * (a0 - a1) + hv", "V<T> est = T(0.8) * (a1 - a0) + hv",
           (RKC_ENGINES,)),
    Defect("jax-error-estimate-sign", "The JAX RKC error estimate takes 0.8 (u1 - u0) instead of "
           "0.8 (u0 - u1), an O(h) quantity instead of the O(h^3) local error (RKC.rkc_estimate, which the JAX "
           "engine's trial step returns).", INTEG,
           "return 0.8 * (y0 - y1) + (0.4 * h) * (f0 + f1)", "return 0.8 * (y1 - y0) + (0.4 * h) * (f0 + f1)",
           (RKC_ENGINES,)),  # (test_rkc_step_is_second_order_and_its_estimate_third restates the formula)
    # ---- the energy rule's reading
    Defect("energy-reading-swapped", "The energy criterion's readings are swapped: 'half' reads c = 1 and "
           "'full' c = 1/2.", "jaxfrac/physics/criteria.py",
           "ENERGY_COEFFICIENT = {\"half\": 0.5, \"full\": 1.0}", "ENERGY_COEFFICIENT = {\"half\": 1.0, \"full\": 0.5}",
           ("tests/test_energy_reading.py",)),
    # ---- checkpoints
    Defect("checkpoint-params-float32", "A checkpoint stores the lanes' parameters (dt, v_s, threshold, "
           "max_strain) in float32, so a resumed run continues with rounded parameters.", "jaxfrac/run/checkpoint.py",
           "f.create_dataset(\"p_lanes\", data=np.asarray(p_lanes))",
           "f.create_dataset(\"p_lanes\", data=np.asarray(p_lanes, np.float32))",
           ("tests/test_robustness.py::test_run_ensemble_resumes_from_its_checkpoint_to_the_bit",)),
    # ---- tangents (forward sensitivities)
    Defect("c-tangent-released-dk-dropped", "The C engine's tangent of a force-rule cut's released energy "
           "s^2/2k drops the -s^2 dk / 2k^2 term.", K,
           "drel[t] = E.criterion.kind == FORCE ? sp * dsp / kp - sp * sp * dkp / (T(2) * kp * kp) :",
           "drel[t] = E.criterion.kind == FORCE ? sp * dsp / kp :",
           ("tests/test_sensitivities.py",)),
    Defect("sensitivity-k1-k2-swapped", "The named sensitivity directions k1 and k2 are swapped (k1 perturbs "
           "the soft springs).", "jaxfrac/run/sensitivities.py",
           "(~soft if name == \"k1\" else soft)", "(soft if name == \"k1\" else ~soft)",
           ("tests/test_sensitivities.py",)),
    Defect("ffi-step-jvp-frac-sign", "The derivative of the C trial step's crossing fraction has the wrong "
           "sign ((s0 - thr) for (thr - s0) in its reference rule).", STEP,
           "frac = jnp.where(arg >= 0, jnp.clip((thr * t_a - s0) / (s1 - s0), 0.0, 1.0), 1.0)",
           "frac = jnp.where(arg >= 0, jnp.clip((s0 - thr * t_a) / (s1 - s0), 0.0, 1.0), 1.0)",
           ("tests/test_derivatives.py",)),
    # ---- the static response
    Defect("static-stiffness-term", "The static stiffness assembles g_p g_p for every pair (p, q) of a "
           "spring's entries instead of g_p g_q.", "jaxfrac/physics/static.py",
           "kc.append(Cf[both, p] * Cf[both, q])", "kc.append(Cf[both, p] * Cf[both, p])",
           ("tests/test_static.py::test_value_equals_the_scipy_reference",)),
    # ---- sweeps
    Defect("sweep-block-skips-a-sample", "A sweep's blocks stop one sample short, so the last sample of "
           "every block is never run.", "jaxfrac/sweep.py",
           "return [(i, min(i + size, n_samples)) for i in range(0, n_samples, size)]",
           "return [(i, min(i + size - 1, n_samples)) for i in range(0, n_samples, size)]",
           ("tests/test_sweep.py",)),
    # ---- the quasi-static model
    Defect("quasistatic-cascade-cuts-one", "The quasi-static relax cascade cuts only the lowest-index spring "
           "above threshold at an instant instead of every one.", "jaxfrac/methods/quasistatic.py",
           "cut = list(np.flatnonzero(over))", "cut = list(np.flatnonzero(over))[:1]",
           ("tests/test_quasistatic.py",)),
    # ---- diffrax
    Defect("diffrax-e-s-half", "The diffrax loop's wall work rate is H0 v_s sigma instead of 2 H0 v_s sigma "
           "(both walls move).", "jaxfrac/engine/diffrax_loop.py",
           "return ev.velocity, 2.0 * setup.lattice.H0 * vs * jnp.mean(ev.sigma)",
           "return ev.velocity, setup.lattice.H0 * vs * jnp.mean(ev.sigma)",
           ("tests/test_methods.py::test_diffrax_tsit5_between_break_events_agrees_with_the_engine",)),
    Defect("diffrax-event-ignores-tension", "The diffrax loop's break event fires when any alive spring's |s| "
           "reaches the threshold, compressed ones included.", "jaxfrac/engine/diffrax_loop.py",
           "return thr - jnp.max(jnp.where(k > 0, s, -jnp.inf))",
           "return thr - jnp.max(jnp.where(k > 0, jnp.abs(s), -jnp.inf))",
           ("tests/test_methods.py::test_diffrax_break_events_fire_in_tension_only",)),
    # ---- reverse mode
    Defect("reverse-rkc-adjoint-drops-f-term", "The adjoint RKC step drops the VJP of f(Y_{j-1}) from the "
           "cotangent of Y_{j-1}.", "jaxfrac/methods/integrators.py",
           "return (a_lo + mu * a_hi + dy, nu * a_hi,", "return (a_lo + mu * a_hi, nu * a_hi,",
           ("tests/test_reverse.py::test_adjoint_rkc_step_is_the_transpose_of_its_jvp",)),
    # ---- the stop rule's order
    Defect("stop-order-swapped", "STOP_ORDER tries 'disconnected' before 'break_buffer_full' (both engines: "
           "the header is generated from it).", "jaxfrac/engine/contract.py",
           "\"break_buffer_full\", \"curve_buffer_full\",\n              \"disconnected\", \"max_strain\")",
           "\"disconnected\", \"curve_buffer_full\",\n              \"break_buffer_full\", \"max_strain\")",
           ("tests/test_fracture.py::test_simultaneous_stops_follow_the_contract_order",)),
    # ---- cut: union-find connectivity
    Defect("c-union-find-no-root", "The C union-find joins face a itself, not its root, to b's tree (a's tree "
           "is cut off).", K,
           "int32_t ra = uf_find<T>(parent, B, lane, a), rb = uf_find<T>(parent, B, lane, b);",
           "int32_t ra = a, rb = uf_find<T>(parent, B, lane, b);",
           (RULES + "::test_the_run_stops_at_the_cut_that_disconnects_the_walls",)),
    Defect("jax-union-find-no-root", "The JAX union-find joins face a itself, not its root, to b's tree (a's "
           "tree is cut off).", "jaxfrac/physics/connectivity.py",
           "ra, rb = find(parent, a, depth), find(parent, b, depth)", "ra, rb = a, find(parent, b, depth)",
           (C_VS_JAX,)),
    Defect("c-crossing-spring-not-forced", "The C engine cuts only springs above threshold at the redone step, "
           "not the crossing spring itself (which the linear redo leaves just below it).", K,
           "if (!((sp > thr_at(p) && kp > T(0)) || p == target[s])) continue;",
           "if (!(sp > thr_at(p) && kp > T(0))) continue;",
           (INDEPENDENT,)),
    # ---- spring networks on the pure-JAX engine (jaxfrac/physics/forces.py edge_eval, geometry.py)
    Defect("net-rest-length-ignored", "The network engine's tension is k (l - 1), each spring's own rest "
           "length ignored (right on the paper's lattice, wrong on a random network).", "jaxfrac/physics/forces.py",
           "    tension = k * (length - rest)\n", "    tension = k * (length - 1.0)\n",
           (NET + "::test_random_network_from_a_file_matches_the_reference",)),
    Defect("net-wall-stress-counts-wall-springs", "The network wall stress also counts the springs inside a "
           "wall (once, by their first endpoint), which exert no net force on the rigid wall.",
           "jaxfrac/physics/geometry.py",
           "            first = (w[:, 0] == side) & (w[:, 1] != side)\n",
           "            first = w[:, 0] == side\n",
           (NET + "::test_the_edge_evaluation_equals_the_network_observables",)),
    Defect("net-norm-counts-padding", "A traced network's adaptive error norm divides by its padded particle "
           "count (the padding's zero components counted): the controller's steps change with the padding.",
           "jaxfrac/physics/geometry.py",
           "                      n_particles=self.n_particles, spectral=tuple(self.spectral)",
           "                      n_particles=self.particle_shape[0], spectral=tuple(self.spectral)",
           (NET + "::test_the_padding_changes_nothing",)),
    Defect("net-faces-outer-unsplit", "The network face table puts the whole outer boundary into TOP (not split "
           "into TOP and BOTTOM between the walls): the walls never count as disconnected.", "jaxfrac/physics/geometry.py",
           "    hf[walk] = np.where(arc == top_arc, TOP, BOTTOM)", "    hf[walk] = TOP",
           (NET + "::test_the_face_table_says_what_breadth_first_search_says",)),
    # ---- observe: sigma_max/eps_max, curve marks, snapshots, energy guard
    Defect("c-eps-max-at-step-start", "The C engine records eps_max at the start of the step that reaches "
           "sigma_max instead of its end.", K,
           "fs(F_SIGMA_MAX, s) = mean_pre[s], fs(F_EPS_MAX, s) = eps_new[s];",
           "fs(F_SIGMA_MAX, s) = mean_pre[s], fs(F_EPS_MAX, s) = eps_old[s];",
           (INDEPENDENT,)),
    Defect("jax-eps-max-at-step-start", "The JAX loop records eps_max at the start of the step that reaches "
           "sigma_max instead of its end.", SIM,
           "eps_max=jnp.where(higher, eps_new, st.eps_max)", "eps_max=jnp.where(higher, eps_old, st.eps_max)",
           (C_VS_JAX, PHASES)),
    Defect("c-curve-mark-skipped", "The C engine's next curve mark skips one record_every interval.", K,
           "if (mark) is(I_NEXT_MARK, s) = int32_t(std::floor(eps_new[s] / E.record_every)) + 1;",
           "if (mark) is(I_NEXT_MARK, s) = int32_t(std::floor(eps_new[s] / E.record_every)) + 2;",
           (C_VS_JAX,)),
    Defect("jax-snapshot-before-step", "The JAX loop's snapshot saves the positions at the start of the step "
           "that reaches the target instead of its end.", SIM,
           "su = jnp.where(at(su), step.out.u[None], su)", "su = jnp.where(at(su), st.u[None], su)",
           (C_VS_JAX, PHASES)),
    Defect("c-energy-guard-work-doubled", "The C engine's energy guard counts twice the walls' work of a step "
           "(the trapezoid's 1/2 dropped), so an unstable run is stopped late or not at all.", K,
           "return H0 * vs * h * T(0.5) * (sigma_sum_old + sigma_sum_new);", "return H0 * vs * h * (sigma_sum_old + sigma_sum_new);",
           ("tests/test_stability_and_inputs.py", PHASES, KBUILD)),
    # ---- the finite-size study's analysis (experiments/size_study.py)
    Defect("size-study-e-s-per-row", "The size study's E_s per unit crack length divides by the rows n, not by "
           "the wall height H0 = n - 1.", "experiments/size_study.py",
           'E_s_per_H0=rf["E_s"] / lat.H0,', 'E_s_per_H0=rf["E_s"] / lat.rows,',
           ("tests/test_experiments.py::test_quick_size_study",)),
    Defect("size-study-noise-is-convergence", "The size study calls a change within the noise converged however "
           "large the noise (the resolution check dropped).", "experiments/size_study.py",
           '"converged" if z * se_diff <= res * abs(m2) else "not resolved")', '"converged")',
           ("tests/test_experiments.py::test_quick_size_study",)),
    # ---- the fourth-order stabilized method (jaxfrac/methods/stabilized4.py)
    Defect("stabilized4-finishing-slope", "Stabilized4's fourth finishing stage takes a43 times the second "
           "slope instead of the third (the step is then of lower order).", S4,
           "k4 = f(g + h * (a41 * k1 + a42 * k2 + a43 * k3))", "k4 = f(g + h * (a41 * k1 + a42 * k2 + a43 * k2))",
           (S4_TESTS + "::test_fourth_order_on_the_lattice_ode",)),
    Defect("stabilized4-table-coefficient", "A finishing coefficient of Stabilized4's stored table (b2 of degree "
           "1) is wrong in its fourth digit.", S4, "0.496269345156235,", "0.496369345156235,",
           (S4_TESTS + "::test_the_stored_table_is_the_derivation_and_of_order_four",)),
    # ---- this session's studies and paths (issue 24): sweeps with thresholds, the static
    # response of a network, the paired draws of the threshold study
    Defect("sweep-drops-thresholds", "jaxfrac sweep's blocks run without the point's threshold disorder "
           "(the file then differs from jaxfrac run's).", "jaxfrac/sweep.py",
           "                          thresholds=thresholds(p, start, stop), **opts)",
           "                          thresholds=None, **opts)",
           ("tests/test_sweep.py::test_sweep_command_names_files_like_run_and_refuses_bad_lists",)),
    Defect("static-network-wall-sign", "The static response's prescribed wall displacement moves the left wall "
           "the wrong way on a network (+W0/2, not -W0/2).", "jaxfrac/physics/static.py",
           "        u_c[2 * wl], u_c[2 * wr] = -0.5 * lattice.W0, 0.5 * lattice.W0",
           "        u_c[2 * wl], u_c[2 * wr] = (-0.5 if isinstance(lattice, Lattice) else 0.5) * lattice.W0, "
           "0.5 * lattice.W0",
           ("tests/test_static.py",)),
    Defect("threshold-study-unpaired", "The threshold study's seed depends on the law, so its points no longer "
           "share their disorder (the paired verdicts then compare different samples).", "experiments/_common.py",
           '        text = f"{self.sweep}/{self.r:g}/{self.k:g}/{self.criterion}"',
           '        text = f"{self.sweep}/{self.r:g}/{self.k:g}/{self.criterion}/{self.threshold_disorder}"',
           ("tests/test_future_studies.py",)),
    Defect("quasistatic-network-unit-rest", "The quasi-static model takes every rest length as 1 on a network "
           "(the paper's lattice's l0), not each spring's own.", "jaxfrac/methods/quasistatic.py",
           "        self.l0 = lattice.rest  # the rest lengths: the lattice's 1.0, a network's (S,) array",
           "        self.l0 = 1.0",
           ("tests/test_quasistatic.py::test_on_a_network_the_small_strain_slope_is_the_static_modulus",)),
]


# ------------------------------------------------------------------------------ machinery
def tree_files(root: Path) -> list[str]:
    """The tracked files and the untracked ones git does not ignore (repository-relative)."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         capture_output=True, check=True).stdout
    return sorted({p for p in out.decode().split("\0") if p and (root / p).is_file()})


def copy_tree(root: Path, dest: Path) -> None:
    for rel in tree_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)


class StaleDefect(RuntimeError):
    """A defect's snippet is not found exactly once in its file: the list is stale."""


def apply(defect: Defect, tree: Path) -> None:
    path = tree / defect.file
    if not path.is_file():
        raise StaleDefect(f"defect {defect.id}: {defect.file} does not exist")
    text = path.read_text()
    spans = []  # every snippet is located in the unpatched text (a later edit may restate an earlier one)
    for old, new in defect.edits():
        n = text.count(old)
        if n != 1:
            raise StaleDefect(f"defect {defect.id}: the snippet {old!r} occurs {n} times in {defect.file} "
                              "(must be exactly once): the defect list is stale")
        at = text.index(old)
        spans.append((at, at + len(old), new))
    spans.sort()
    if any(a[1] > b[0] for a, b in zip(spans, spans[1:])):
        raise StaleDefect(f"defect {defect.id}: its snippets overlap")
    for start, stop, new in reversed(spans):
        text = text[:start] + new + text[stop:]
    path.write_text(text)


def check_snippets(defects, root: Path) -> None:
    """Every snippet of every defect occurs exactly once in the unpatched tree (fails loudly)."""
    for d in defects:
        text = (root / d.file).read_text()
        for old, _ in d.edits():
            if text.count(old) != 1:
                raise StaleDefect(f"defect {d.id}: the snippet {old!r} occurs {text.count(old)} times in "
                                  f"{d.file} (must be exactly once): the defect list is stale")


_FAIL = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)


def first_failure(output: str) -> str:
    m = _FAIL.search(output)
    return m.group(1) if m else ""


def run_one(defect: Defect, args, base_env: dict) -> dict:
    t0 = time.perf_counter()
    rec = dict(id=defect.id, file=defect.file, what=defect.what, result="ERROR", returncode=None, seconds=0.0,
               first_failure="", detail="")
    work = Path(tempfile.mkdtemp(prefix=f"jaxfrac-defect-{defect.id}-"))
    try:
        tree = work / "tree"
        copy_tree(ROOT, tree)
        apply(defect, tree)
        env = dict(base_env)
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in [base_env.get("PYTHONPATH")] if p])
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        if defect.in_c:
            env["JAXFRAC_CACHE"] = str(work / "kernel-cache")
        # the copy's package is the one imported; a C defect's kernel compiles (else the patch is broken)
        probe = ("import jaxfrac, sys; print(jaxfrac.__file__)\n"
                 + ("import jaxfrac.engine.kernel as f; f.build()\n" if defect.in_c else ""))
        pre = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env, capture_output=True, text=True,
                             timeout=args.timeout)
        where = pre.stdout.strip().splitlines()[0] if pre.stdout.strip() else ""
        if pre.returncode != 0 or not where.startswith(str(tree)):
            rec["detail"] = ("the patched tree does not import or its kernel does not build; "
                             f"imported {where!r}\n" + pre.stderr[-3000:])
            return rec
        tests = tuple(args.select.split()) if args.select else defect.tests
        sel = FULL_SUITE if not args.quick else (*FULL_SUITE, *tests)
        cmd = [sys.executable, "-m", "pytest", *sel, "-rfE"]
        try:
            proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=args.timeout)
        except subprocess.TimeoutExpired as e:
            out = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
            rec["detail"] = f"timed out after {args.timeout} s\n" + out[-3000:]
            return rec
        out = proc.stdout + proc.stderr
        rec["returncode"] = proc.returncode
        rec["first_failure"] = first_failure(out)
        rec["result"] = {0: "MISSED", 1: "caught"}.get(proc.returncode, "ERROR")
        rec["detail"] = out[-4000:]
        return rec
    except StaleDefect as e:
        rec["detail"] = str(e)
        return rec
    finally:
        rec["seconds"] = round(time.perf_counter() - t0, 1)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            rec["tree"] = str(work)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="run each defect's own `tests` selection, not the default suite")
    ap.add_argument("--only", default="", help="comma-separated defect ids")
    ap.add_argument("--list", action="store_true", help="list the defects and exit")
    ap.add_argument("-j", type=int, default=1, help="mutants run in parallel (default 1)")
    ap.add_argument("--json", default="defects-report.json", help="report path (default: defects-report.json)")
    ap.add_argument("--timeout", type=float, default=3 * 3600, help="seconds per mutant (default 3 h)")
    ap.add_argument("--keep", action="store_true", help="keep each mutant's temporary tree")
    ap.add_argument("--select", default="", help="with --quick: this pytest selection (space-separated) for "
                    "every chosen defect instead of its own `tests` (e.g. to see whether other tests catch it)")
    args = ap.parse_args(argv)

    ids = [d.id for d in DEFECTS]
    if len(set(ids)) != len(ids):
        raise SystemExit("duplicate defect ids")
    if args.list:
        for d in DEFECTS:
            print(f"{d.id:36s} {d.file:28s} {d.what}")
        return 0
    chosen = DEFECTS
    if args.only:
        want = [x.strip() for x in args.only.split(",") if x.strip()]
        unknown = sorted(set(want) - set(ids))
        if unknown:
            raise SystemExit(f"unknown defect id(s): {', '.join(unknown)}")
        chosen = [d for d in DEFECTS if d.id in want]
    check_snippets(chosen, ROOT)  # a stale list fails before anything runs

    base_env = dict(os.environ)
    lock = threading.Lock()
    results: dict[str, dict] = {}
    mode = "quick (each defect's tests)" if args.quick else "default suite"
    print(f"{len(chosen)} defects, {mode}, {args.j} at a time", flush=True)

    def job(d):
        r = run_one(d, args, base_env)
        with lock:
            results[d.id] = r
            print(f"  {d.id}: {r['result']} in {r['seconds']:.0f} s {r['first_failure']}", flush=True)
        return r

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.j)) as pool:
        list(pool.map(job, chosen))

    rows = [results[d.id] for d in chosen]
    w = max(len(r["id"]) for r in rows)
    print(f"\n{'defect':{w}s}  {'result':7s} {'seconds':>8s}  first failing test")
    for r in rows:
        print(f"{r['id']:{w}s}  {r['result']:7s} {r['seconds']:8.0f}  {r['first_failure']}")
    bad = [r for r in rows if r["result"] != "caught"]
    for r in bad:
        print(f"\n--- {r['id']}: {r['result']} (exit code {r['returncode']})\n{r['detail'][-1500:]}")
    report = dict(mode="quick" if args.quick else "full", defects=rows,
                  caught=sum(r["result"] == "caught" for r in rows), missed=sum(r["result"] == "MISSED" for r in rows),
                  errors=sum(r["result"] == "ERROR" for r in rows))
    Path(args.json).write_text(json.dumps(report, indent=1))
    print(f"\n{report['caught']} caught, {report['missed']} missed, {report['errors']} errors; report in {args.json}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
