"""Network files: a :class:`jaxfrac.physics.network.Network` written to and read from ``.npz`` or
``.h5`` (HDF5), checked on the way in.

The format (the same names in both containers; ``docs/network.md``):

* ``xy`` (P, 2) float: reference particle positions (units of l0 = 1);
* ``springs`` (S, 2) int: the two particles of each spring (0-based);
* ``wall`` (P,) int: -1 left wall, +1 right wall, 0 free;
* ``rest_length`` (S,) float, optional: default the initial distances;
* ``crack`` (S,) bool, optional: the springs cut at the start (default none);
* ``threshold`` (S,) float, optional: a breaking threshold per spring (units of sigma*);
* ``H0``, ``W0`` scalars, optional: default the particles' extent in y, and the distance
  between the walls' mean x.

In HDF5 the scalars may be scalar datasets or root attributes. Files this module writes also
carry ``format`` = "jaxfrac-network" and ``format_version`` (attributes in HDF5, 0-d entries in
``.npz``); files from elsewhere need only the datasets. Reading a file runs
:func:`jaxfrac.physics.network.check`: a bad file is refused with one line
(:class:`jaxfrac.InputError`) naming the file and the fault. Files are written whole or not at
all (a temporary file beside the target, renamed into place).
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from ._errors import InputError
from ._files import atomic_h5, discard_temporary, new_temporary
from ._version import __version__
from .physics.network import Network, check

FORMAT = "jaxfrac-network"
FORMAT_VERSION = 1
REQUIRED = ("xy", "springs", "wall")
OPTIONAL = ("rest_length", "crack", "threshold", "H0", "W0")
SUFFIXES = (".npz", ".h5", ".hdf5")


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: a network file must end in .npz or .h5 (got {suffix or 'no suffix'!r})")
    return "npz" if suffix == ".npz" else "h5"


def _fields(net: Network) -> dict:
    out = {name: np.asarray(getattr(net, name)) for name in REQUIRED + OPTIONAL if getattr(net, name) is not None}
    out["springs"] = out["springs"].astype(np.int64)
    out["wall"] = out["wall"].astype(np.int8)
    out["crack"] = out["crack"].astype(bool)
    return out


def save_network(path, net: Network) -> Path:
    """Write ``net`` (checked first) to ``path`` (``.npz`` or ``.h5``), atomically; returns it."""
    path = Path(path)
    kind = _kind(path)
    check(net, "network")
    fields = _fields(net)
    if kind == "h5":
        with atomic_h5(path, FORMAT, FORMAT_VERSION) as f:
            for name, a in fields.items():
                f.create_dataset(name, data=a)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = new_temporary(path, ".npz.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, format=np.asarray(FORMAT), format_version=np.asarray(FORMAT_VERSION),
                     jaxfrac_version=np.asarray(__version__), **fields)
        os.replace(tmp, path)
        discard_temporary(tmp)
    except BaseException:
        discard_temporary(tmp)
        raise
    return path


def _read(path: Path, kind: str) -> dict:
    names = REQUIRED + OPTIONAL
    try:
        if kind == "npz":
            with np.load(path, allow_pickle=False) as z:
                return {n: z[n] for n in names if n in z.files}
        with h5py.File(path, "r") as f:
            out = {n: f[n][()] for n in names if n in f and isinstance(f[n], h5py.Dataset)}
            for n in ("H0", "W0"):
                if n not in out and n in f.attrs:
                    out[n] = np.asarray(f.attrs[n])
            return out
    except (OSError, ValueError, KeyError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"{path}: cannot read it as a network file ({msg})") from None


def load_network(path) -> Network:
    """Read and check a network file (``.npz`` or ``.h5``); a bad one raises
    :class:`jaxfrac.InputError` with one line."""
    path = Path(path)
    kind = _kind(path)
    if not path.is_file():
        raise InputError(f"{path}: no such network file")
    d = _read(path, kind)
    missing = [n for n in REQUIRED if n not in d]
    if missing:
        raise InputError(f"{path}: no {', '.join(missing)} dataset (a network file needs xy, springs and wall)")
    for n in ("H0", "W0"):
        if n in d:
            a = np.asarray(d[n])
            if a.size != 1 or not np.issubdtype(a.dtype, np.number):
                raise InputError(f"{path}: {n} must be one number, got shape {a.shape} of {a.dtype}")
            d[n] = float(a.reshape(()))
    if "crack" in d and d["crack"].dtype != bool:  # (the Network would read any integers as a mask)
        raise InputError(f"{path}: crack must be boolean, got {d['crack'].dtype}")
    try:
        net = Network(d["xy"], d["springs"], d["wall"], d.get("rest_length"), d.get("crack"), d.get("threshold"),
                      d.get("H0"), d.get("W0"))
    except (TypeError, ValueError, IndexError) as e:
        raise InputError(f"{path}: not a network ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    return check(net, str(path))


def network_from_spec(spec: str, cols: int = 51, rows: int = 50, *, seed: int | None = None,
                      crack: bool = True) -> Network:
    """The network that ``jaxfrac run --network SPEC`` (and ``jaxfrac sweep``) runs: a builder's
    name (:data:`jaxfrac.physics.network.BUILDERS`, of ``cols`` x ``rows``; ``random`` seeded by
    ``seed``, default 0) or a network file (``.npz`` / ``.h5``). ``crack=False``: no initial
    crack (a file's crack springs kept alive). A seed with a builder that takes none, or with a
    file, is refused (InputError)."""
    from .physics import network as _network

    if spec in _network.BUILDERS:
        if spec != "random" and seed is not None:
            raise InputError(f"a network seed applies to the random network, not {spec}")
        return _network.build(spec, cols, rows, seed=0 if seed is None else seed, crack=crack)
    if seed is not None:
        raise InputError("a network seed applies to the random network, not a network file")
    net = load_network(spec)
    if not crack:
        import equinox as eqx

        net = eqx.tree_at(lambda q: q.crack, net, np.zeros(net.n_springs, bool))
    return net

