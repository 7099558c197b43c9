"""Build, load and register the C++ CPU kernel (``csrc/kernel.cc``) with XLA's FFI.

The kernel is compiled on first use with the machine's C++ compiler (``$CXX``, else ``c++``),
``-O3 -march=native`` (``$JAXFRAC_MARCH`` overrides the target) for the SIMD width of that
target (:func:`lanes`), against the FFI headers that ship with jaxlib, and cached in
``$JAXFRAC_CACHE`` (default ``~/.cache/jaxfrac``) under a name that hashes the source, the
generated ``contract.h`` (:mod:`jaxfrac.engine.contract`: the codes and layouts the kernel shares with
the JAX loop), the jaxlib version, the flags and the CPU's feature flags. Without a compiler, jaxfrac falls back to
the pure-JAX backend (``backend="xla"``) with a warning.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path

import jax
import jaxlib

import numpy as np

from .._errors import JaxfracError
from ..physics import criteria as _criteria
from ..physics import observables as _observables
from . import contract as _contract

_SOURCE = Path(__file__).with_name("csrc") / "kernel.cc"


def _march() -> str:
    """The compiler's target, ``$JAXFRAC_MARCH`` (default: this machine)."""
    return os.environ.get("JAXFRAC_MARCH", "native")


def _flags() -> list[str]:
    """Compiler flags; ``$JAXFRAC_MARCH`` picks the target (default: this machine)."""
    return ["-O3", f"-march={_march()}", "-ffp-contract=off", "-std=c++17", "-shared", "-fPIC",
            f"-DJAXFRAC_LANES={lanes()}"]


def lanes() -> int:
    """SIMD lanes per group of the kernel for this target: 8 where it has AVX-512 (8 doubles fill
    one register), else 4 (on AVX2 a vector of 8 doubles is two registers, and the compiler passes
    and spills it through memory: the kernel ran 4-5x slower; benchmarks/NOTES.md, entry 39).
    ``$JAXFRAC_LANES`` (4 or 8) overrides the choice (the tests run both layouts on one machine).
    The Python side's layouts (``_engine_c.fold_rows``, ``_options.lanes_for``) follow this value,
    and :func:`load` checks it against the library's own (``jaxfrac_lanes``)."""
    if "lanes" not in _state:
        forced = os.environ.get("JAXFRAC_LANES")
        if forced is not None:
            if forced not in ("4", "8"):
                raise ValueError(f"JAXFRAC_LANES must be 4 or 8, not {forced!r}")
            _state["lanes"] = int(forced)
        else:
            try:  # the target's predefined macros: does it have AVX-512?
                macros = subprocess.run([os.environ.get("CXX", "c++"), f"-march={_march()}", "-dM", "-E", "-x", "c++",
                                         os.devnull], capture_output=True, text=True, timeout=60).stdout
            except (OSError, subprocess.SubprocessError):
                macros = ""  # no compiler: no kernel either (build() says so)
            _state["lanes"] = 8 if "__AVX512F__" in macros else 4
    return _state["lanes"]


_TARGETS = ("jaxfrac_step_f64", "jaxfrac_step_f32", "jaxfrac_eval_f64", "jaxfrac_eval_f32",
            "jaxfrac_run_f64", "jaxfrac_run_f32", "jaxfrac_run_tan_f64", "jaxfrac_run_tan_f32")
_lock = threading.Lock()
_state: dict = {}


class KernelUnavailable(JaxfracError, RuntimeError):
    """The C++ kernel could not be built or loaded."""


def _cpu_signature() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
        flags = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    except OSError:
        flags = ""
    return platform.machine() + " " + flags


def _cache_dir() -> Path:
    d = os.environ.get("JAXFRAC_CACHE")
    return Path(d) if d else Path.home() / ".cache" / "jaxfrac"


def library_path() -> Path:
    """Where the compiled kernel for this machine and jaxlib lives (built or not)."""
    cxx = os.environ.get("CXX", "c++")
    h = hashlib.sha256()
    for part in (_SOURCE.read_bytes(), _contract.header().encode(), jaxlib.__version__.encode(), " ".join(_flags()).encode(),
                 cxx.encode(), _cpu_signature().encode()):
        h.update(part)
    return _cache_dir() / f"jaxfrac_kernel_{h.hexdigest()[:16]}.so"


def build(verbose: bool = False) -> Path:
    """Compile the kernel if it is not cached yet; return the library's path.

    Safe for concurrent first builds on a shared cache (several workers of a cluster starting
    at once): builders take an exclusive lock on ``<library>.lock``; the first compiles, the
    others wait and then load its library. The library is renamed into place whole."""
    out = library_path()
    if out.exists():
        return out
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise KernelUnavailable(f"no C++ compiler ({cxx!r}) found to build the jaxfrac kernel")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".lock"), "a") as lock:
        try:
            import fcntl

            fcntl.flock(lock, fcntl.LOCK_EX)
        except (ImportError, OSError):  # no POSIX locks (or a file system without them)
            pass
        if out.exists():
            return out
        _compile(cxx, out, verbose)
    return out


def _compile(cxx: str, out: Path, verbose: bool) -> None:
    with tempfile.TemporaryDirectory(dir=out.parent) as work:
        # The float64 and float32 halves compile in parallel (about half the time on 2 cores),
        # then link into one library.
        objs = [os.path.join(work, f"part{p}.o") for p in (64, 32)]
        _contract.write_header(work)
        cmds = [[cxx, *_flags(), f"-DJAXFRAC_PART={p}", "-I", jax.ffi.include_dir(), "-I", work, "-c",
                 str(_SOURCE), "-o", o]
                for p, o in zip((64, 32), objs)]
        tmp = os.path.join(work, "kernel.so")
        link = [cxx, *_flags(), *objs, "-o", tmp]
        if verbose:
            print("\n".join(" ".join(c) for c in [*cmds, link]))
        procs = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for c in cmds]
        errs = [p.communicate()[1] for p in procs]
        ok = all(p.returncode == 0 for p in procs)
        if ok:
            linked = subprocess.run(link, capture_output=True, text=True)
            ok, errs = linked.returncode == 0, [*errs, linked.stderr]
        if not ok:
            raise KernelUnavailable("building the jaxfrac kernel failed:\n" + "".join(errs)[-4000:])
        os.replace(tmp, out)  # atomic: concurrent builders never see a partial library


def load() -> None:
    """Build (if needed), load and register the kernel's FFI targets. Idempotent."""
    with _lock:
        if _state.get("loaded"):
            return
        if "error" in _state:
            raise _state["error"]
        try:
            lib = ctypes.CDLL(str(build()))
            check_rules(lib)  # a kernel whose rules differ from _criteria's is never registered
            if lib.jaxfrac_lanes() != lanes():
                raise KernelUnavailable(f"the kernel was built for {lib.jaxfrac_lanes()} lanes, the layouts are for "
                                        f"{lanes()}; rebuild the kernel from this source")
            for name in _TARGETS:
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
        except (KernelUnavailable, OSError, AttributeError) as e:
            err = e if isinstance(e, KernelUnavailable) else KernelUnavailable(str(e))
            _state["error"] = err
            raise err from None
        _state["lib"] = lib
        _state["loaded"] = True


def check_rules(lib, criteria=None) -> None:
    """The kernel's breaking rules against their one statement, :mod:`jaxfrac.physics.criteria`: on
    probe springs (stretched, compressed, at rest; both constants' scales) under every criterion
    and energy reading, the kernel's criterion quantity s and released energy (through
    ``jaxfrac_probe_rules``, the functions the engine itself calls) must equal
    ``_criteria.quantity`` and ``_criteria.released`` to rounding (1e-14 relative). Raises
    :class:`KernelUnavailable` naming the rule that differs. ``criteria``: the Python module to
    check against (default :mod:`jaxfrac.physics.criteria`; tests pass a changed one)."""
    criteria = criteria or _criteria
    length = np.array([1.3, 1.05, 1.0 + 1e-9, 1.0, 0.97, 0.6, 2.5, 1.2])
    k = np.array([10.0, 1.0, 3.7, 10.0, 1.0, 50.0, 0.25, 1e3])
    fn = lib.jaxfrac_probe_rules
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, dp, dp, dp]
    ptr = lambda a: a.ctypes.data_as(dp)  # noqa: E731
    for kind in criteria.CRITERIA:
        for reading in criteria.ENERGY_READINGS if kind == "energy" else ("half",):
            s, rel = np.empty_like(length), np.empty_like(length)
            fn(_contract.code(_contract.CRITERIA, kind), criteria.energy_coefficient(reading), len(length),
               ptr(length), ptr(k), ptr(s), ptr(rel))
            s_py = np.asarray(criteria.quantity(kind, k, length, reading), np.float64)
            rel_py = np.asarray(criteria.released(kind, s_py, k), np.float64)
            for name, c_val, py_val in (("quantity", s, s_py), ("released", rel, rel_py)):
                if not np.allclose(c_val, py_val, rtol=1e-14, atol=0.0):
                    raise KernelUnavailable(
                        f"the C kernel's {name} rule ({kind}, reading {reading!r}) differs from jaxfrac.physics.criteria."
                        f"{name}: {c_val.tolist()} against {py_val.tolist()}; rebuild the kernel from this source")
    check_observables(lib)


def check_observables(lib, rules=None) -> None:
    """The kernel's loading and energy rules (strain, wall_work, E_s_increment, energy_excess,
    through ``jaxfrac_probe_observables``) against their one statement,
    :mod:`jaxfrac.physics.observables`, evaluated in float64 NumPy: they must agree to the bit,
    since both engines evaluate the same expression in the same order. Raises
    :class:`KernelUnavailable` naming the rule. ``rules``: the module to check against (tests
    pass a changed one)."""
    rules = rules or _observables
    rng = np.random.default_rng(0)
    n = 16
    a, b, c, d, e = (rng.uniform(0.1, 3.0, n) * 10.0 ** rng.integers(-4, 3, n) for _ in range(5))
    d[0], e[0], a[1] = 0.0, 0.0, 0.0  # a step without stress (no work), an unstrained state
    out = np.empty(4 * n)
    fn = lib.jaxfrac_probe_observables
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ctypes.c_int] + [dp] * 6
    fn(n, *(x.ctypes.data_as(dp) for x in (a, b, c, d, e, out)))
    expected = {"strain": rules.strain(a, b, c), "wall_work": rules.wall_work(a, b, c, d, e),
                "E_s_increment": rules.E_s_increment(a, b, c, d, e), "energy_excess": rules.energy_excess(a, b, c)}
    for i, (name, py_val) in enumerate(expected.items()):
        c_val = out[i * n:(i + 1) * n]
        if not np.array_equal(c_val, np.asarray(py_val, np.float64)):
            raise KernelUnavailable(
                f"the C kernel's {name} rule differs from jaxfrac.physics.observables.{name}: {c_val.tolist()} "
                f"against {np.asarray(py_val).tolist()}; rebuild the kernel from this source")


def available() -> bool:
    """Whether the C++ kernel can be used (builds it on the first call)."""
    try:
        load()
        return True
    except KernelUnavailable:
        return False


def suffix(dtype) -> str:
    """The suffix of the kernel's FFI targets for arrays of ``dtype`` (``jaxfrac_run_f64``, ...)."""
    if dtype == np.float64:
        return "f64"
    if dtype == np.float32:
        return "f32"
    raise TypeError(f"the C kernel computes in float32 and float64, not {dtype}")


#: The backends a run may ask for: "ffi" (the C kernel), "xla" (the pure-JAX engine), or "auto".
BACKENDS = ("auto", "ffi", "xla")


def resolve_backend(backend: str) -> str:
    """'auto' -> 'ffi' on CPU when the kernel builds, else 'xla'; checks explicit choices."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose auto, ffi or xla")
    if backend == "xla":
        return "xla"
    on_cpu = jax.default_backend() == "cpu"
    if backend == "ffi":
        if not on_cpu:
            raise ValueError("backend='ffi' is a CPU kernel; the default JAX device is not a CPU")
        load()
        return "ffi"
    if not on_cpu:
        return "xla"
    if available():
        return "ffi"
    if not _state.get("warned"):
        warnings.warn(f"jaxfrac: using the slower pure-JAX backend ({_state['error']})", stacklevel=3)
        _state["warned"] = True
    return "xla"
