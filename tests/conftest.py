"""Shared test set-up: float64 on (explicitly, as users must), small lattices, helpers."""

import json
import os
import resource
import shutil
import tempfile
import time

# One persistent XLA compilation cache for the whole suite run: the controller creates it before
# xdist starts its workers, the workers and every CLI subprocess inherit it through the
# environment (JAX reads JAX_COMPILATION_CACHE_DIR and the two thresholds at import), so a
# program compiled once -- in one worker, the other, or a `jaxfrac run` child -- is loaded, not
# compiled, everywhere else. The cache holds compiled XLA executables keyed by the program, the
# compile options and the jax/jaxlib versions: results are bit-identical with and without it
# (checked, docs/tests.md). JAXFRAC_TEST_JAX_CACHE=0 turns it off; the controller removes the
# directory at the end of the session. JAXFRAC_TEST_JAX_CACHE=DIR (a path) uses DIR and keeps it,
# so that the next run loads what this one compiled.
_JAX_CACHE_DIR = None  # the temporary directory, where this process made it (the controller, or -n 0)
_JAX_CACHE = os.environ.get("JAXFRAC_TEST_JAX_CACHE", "1")
if _JAX_CACHE != "0" and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    if _JAX_CACHE == "1":
        _JAX_CACHE_DIR = tempfile.mkdtemp(prefix="jaxfrac-test-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _JAX_CACHE_DIR or os.path.abspath(_JAX_CACHE)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax
import numpy as np
import pytest

if os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # also where a plugin imported jax before this file
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    for _name in ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"):
        if _name in os.environ:
            jax.config.update(_name.lower(), type(getattr(jax.config, _name.lower()))(os.environ[_name]))

import jaxfrac as jf

jf.enable_x64()


@pytest.fixture(scope="session")
def small():
    """An 11 x 10 cracked lattice: 105 particles, 274 springs, crack of 4."""
    return jf.Lattice(11, 10)


def disorder(lattice, r, k=10.0, seed=0):
    soft = jf.draw_soft(jax.random.PRNGKey(seed), lattice, r)
    return np.asarray(jf.spring_constants(soft, k, 1.0))


BACKENDS = ["xla"] + (["ffi"] if jf.engine.kernel.available() else [])

# The backends as a test's parameters where the pure-JAX loop's run of a rule is the dear part:
# with the C kernel built the "xla" case is slow, since the default suite checks the two engines
# against each other on whole runs (test_c_engine_equals_the_jax_loop with snapshots,
# test_engines_agree_for_rkc with located crossings and the hybrid,
# test_refilled_lanes_and_backends_agree, test_engines_agree_with_an_independent_model) and
# phase by phase from the same lane states (tests/test_phases.py);
# without the kernel the JAX loop is the engine, and its case runs by default.
BACKENDS_XLA_SLOW = [pytest.param(b, marks=pytest.mark.slow) if b == "xla" and len(BACKENDS) > 1 else b
                     for b in BACKENDS]


def in_process(main, *args):
    """Run a command line's ``main(argv)`` (``jaxfrac.cli.main``, ``experiments.__main__.main``) in
    this process, as its console script would run it, and return a ``subprocess.CompletedProcess``
    (``returncode``, ``stdout``, ``stderr``): an error raised as ``SystemExit("message")`` is the
    message on stderr and status 1, as Python prints it at exit. The tests of what a command
    computes and refuses call this, not a new process: a Python process that imports jaxfrac and
    compiles its programs costs several CPU-seconds before it runs anything (docs/tests.md). A
    test of what only a real process shows (signals, exit codes of a killed run, the import's own
    side effects) still starts one."""
    import contextlib
    import io
    import subprocess
    import sys

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv) or 0  # None, as sys.exit(None): status 0
        except SystemExit as e:
            if e.code is None or isinstance(e.code, int):
                code = e.code or 0
            else:
                print(e.code, file=sys.stderr)
                code = 1
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def jaxfrac_cli(*args):
    """``jaxfrac ARGS`` in this process (see :func:`in_process`)."""
    from jaxfrac import cli

    return in_process(cli.main, *args)


# The test files in order of their CPU time in the default suite (dearest first; measured with
# JAXFRAC_TEST_TIMES and tests/times.py on a 2-core AVX2 machine, docs/tests.md), the others after
# them in their own order. Under xdist's --dist loadfile --no-loadscope-reorder (pyproject's
# addopts) the files are handed out in collection order to whichever worker asks next, so the long
# files start first and the short ones fill in at the end, instead of one long file starting last
# and running alone while the other worker idles. (Without --no-loadscope-reorder, xdist >= 3.8
# hands out the files with the most tests first, whatever their time: it did so until 2026-12-22,
# and test_experiments.py, two tests and a minute, ran last.)
DEAREST_FIRST = ["test_sensitivities.py", "test_methods.py", "test_experiments.py", "test_network_engine.py",
                 "test_reverse.py", "test_quasistatic.py", "test_thresholds.py", "test_sweep.py", "test_rules.py",
                 "test_fracture.py", "test_derivatives.py", "test_gradient_studies.py", "test_kernels.py",
                 "test_robustness.py", "test_network.py", "test_phases.py", "test_static.py", "test_emt_fit.py",
                 "test_elastic.py", "test_energy_reading.py", "test_io.py"]


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(DEAREST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order kept


def pytest_unconfigure(config):
    if _JAX_CACHE_DIR is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_JAX_CACHE_DIR, ignore_errors=True)


# Per-test CPU time, when JAXFRAC_TEST_TIMES names a directory: each process (each xdist worker)
# writes there a JSON list of [node id, CPU seconds of the process, CPU seconds of the test's
# subprocesses, (wall) seconds XLA spent compiling or reading its cache, compile seconds the
# cache saved (as recorded when the entry was written), cache hits] per test, setup and teardown
# included (a module fixture counts for the first test that asks for it). Summed by
# `python tests/times.py DIR`.
_TIMES_DIR = os.environ.get("JAXFRAC_TEST_TIMES")
_times = []
_compile = [0.0, 0.0, 0]  # XLA compile or cache-read seconds, compile seconds saved, cache hits
if _TIMES_DIR:
    def _on_duration(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":  # XLA's compile, or its cache read
            _compile[0] += duration
        elif event == "/jax/compilation_cache/compile_time_saved_sec":
            _compile[1] += duration
            _compile[2] += 1

    jax.monitoring.register_event_duration_secs_listener(_on_duration)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        p0, k0 = time.process_time(), list(_compile)
        yield
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        _times.append([item.nodeid, time.process_time() - p0, (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime),
                       *(a - b for a, b in zip(_compile, k0))])

    def pytest_sessionfinish(session):
        if _times:
            name = os.environ.get("PYTEST_XDIST_WORKER", "main")
            os.makedirs(_TIMES_DIR, exist_ok=True)
            with open(os.path.join(_TIMES_DIR, f"{name}-{os.getpid()}.json"), "w") as f:
                json.dump(_times, f)
