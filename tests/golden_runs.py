"""A fixed set of runs recorded to one file, and two such files compared array by array.

A refactoring that must leave every result unchanged bit for bit is checked with it: record the
set before the change, record it again after, compare.

    python tests/golden_runs.py record before.npz     # on the tree before the change
    python tests/golden_runs.py record after.npz      # on the tree after it
    python tests/golden_runs.py compare before.npz after.npz

The set (11 x 10 lattice, v_s = 2e-2, so it runs in a few minutes; only public API, so the same
script runs on both trees): every solver (euler, heun, rk4, RKC2, adaptive RKC, the hybrid RKC,
tsit5, quasistatic) on both backends where it runs there, both criteria and energy readings,
every wall model, linear and located crossings, strain and stress snapshots, forward tangents
(``run_ensemble(tangents=...)`` and ``jax.jvp`` of ``simulate``), an ensemble whose lanes are
refilled, and a checkpointed ensemble stopped and resumed. ``compare`` prints every array that
differs (with its largest difference) and exits 1 if any does.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxfrac as jf

VS = 2e-2


def _fields(prefix: str, obj) -> dict:
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(_fields(f"{prefix}/{k}", v))
        return out
    if hasattr(obj, "__dataclass_fields__") or hasattr(obj, "_fields"):
        names = obj._fields if hasattr(obj, "_fields") else list(obj.__dataclass_fields__)
        for name in names:
            out.update(_fields(f"{prefix}.{name}", getattr(obj, name)))
        return out
    if obj is None:
        return out
    out[prefix] = np.asarray(obj)
    return out


def _disorder(lattice, r, seed, samples=None):
    if samples is None:
        soft = jf.draw_soft(jax.random.PRNGKey(seed), lattice, r)
        return np.asarray(jf.spring_constants(soft, 10.0, 1.0))
    return np.asarray(jf.ensemble_spring_constants(seed, lattice, r, 10.0, samples))


def record(path: str) -> None:
    jf.enable_x64()
    L = jf.Lattice(11, 10)
    k = _disorder(L, 0.2, 1)
    backends = ["xla", "ffi"] if _has_ffi() else ["xla"]
    out: dict = {}
    runs = {
        "rk4": dict(),
        "heun": dict(solver="heun", dt=5e-3),
        "euler": dict(solver="euler", dt=2e-3),
        "rk4_located": dict(crossing="located"),
        "rkc": dict(solver=jf.RKC(rtol=1e-7), crossing="located"),
        "rkc_hybrid": dict(solver=jf.RKC(rtol=1e-7, hybrid=True), crossing="located"),
        "energy_half": dict(criterion="energy", threshold=0.05),
        "energy_full": dict(criterion="energy", threshold=0.1, energy_reading="full"),
        "clamped": dict(walls="clamped"),
        "compressible": dict(walls="compressible"),
        "snapshots": dict(snapshot_strains=(0.01, 0.05), snapshot_stresses=(0.3,)),
    }
    for name, kw in runs.items():
        for backend in backends:
            res = jf.simulate(k, L, vs=VS, backend=backend, **kw)
            out.update(_fields(f"{name}/{backend}", res))
    out.update(_fields("rkc2/xla", jf.simulate(k, L, vs=VS, solver=jf.RKC2(stages=4), dt=2e-2, backend="xla")))
    out.update(_fields("tsit5", jf.simulate(k, L, vs=VS, solver=jf.Tsit5(rtol=1e-8))))
    out.update(_fields("quasistatic", jf.simulate(k, L, vs=VS, solver="quasistatic")))
    ks = _disorder(L, 0.2, 3, samples=6)
    for backend in backends:
        res = jf.run_ensemble(ks, L, lanes=4 if backend == "ffi" else 2, vs=VS, backend=backend)
        out.update(_fields(f"ensemble_refill/{backend}", res))
        res, sens = jf.run_ensemble(ks[:3], L, vs=VS, backend=backend,
                                    tangents={"vs": jf.Tangent(vs=1.0), "k": jf.Tangent(k=np.ones_like(ks[:3]))})
        out.update(_fields(f"ensemble_tangents/{backend}", res))
        out.update(_fields(f"ensemble_tangents/{backend}/d", sens))
        with tempfile.TemporaryDirectory() as tmp:
            ck = Path(tmp) / "run.ckpt"
            polls = iter(range(10**6))
            try:
                jf.run_ensemble(ks, L, lanes=4, vs=VS, backend=backend, checkpoint=ck, chunk_seconds=0.05,
                                stop=lambda: next(polls) == 3)
            except KeyboardInterrupt:
                pass
            res = jf.run_ensemble(ks, L, lanes=4, vs=VS, backend=backend, checkpoint=ck)
            out.update(_fields(f"ensemble_resumed/{backend}", res))
        f = lambda vs: jf.simulate(jnp.asarray(k), L, vs=vs, backend=backend).sigma_max  # noqa: E731
        val, tan = jax.jvp(f, (jnp.asarray(VS),), (jnp.asarray(1.0),))
        out[f"jvp_sigma_max_vs/{backend}"] = np.asarray([val, tan])
    np.savez_compressed(path, **out)
    print(f"recorded {len(out)} arrays to {path} (backends {backends})")


def _has_ffi() -> bool:
    import importlib

    for name in ("jaxfrac._ffi", "jaxfrac.engine.kernel"):  # the C kernel's module, before and after the rework
        try:
            return importlib.import_module(name).available()
        except ImportError:
            continue
    return False


def compare(a: str, b: str) -> int:
    A, B = np.load(a), np.load(b)
    bad = 0
    for name in sorted(set(A.files) | set(B.files)):
        if name not in A.files or name not in B.files:
            print(f"only in {'the first' if name in A.files else 'the second'}: {name}")
            bad += 1
            continue
        x, y = A[name], B[name]
        same = x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind in "fc")
        if not same:
            diff = (np.nanmax(np.abs(x.astype(float) - y.astype(float))) if x.shape == y.shape and x.dtype.kind in "fciub"
                    else "shape/dtype")
            print(f"differs: {name} ({x.shape} {x.dtype} vs {y.shape} {y.dtype}; max |diff| {diff})")
            bad += 1
    print(f"{len(set(A.files) | set(B.files))} arrays, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "record":
        record(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
