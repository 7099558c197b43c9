"""Files written whole or not at all: temporary files beside their target, renamed into place.

Used by the results file (:mod:`jaxfrac.io`), checkpoints (:mod:`jaxfrac.run.checkpoint`) and
the signal handler (:mod:`jaxfrac.run.signals`, which removes the temporary files being written
when a second signal exits at once).
"""

from __future__ import annotations

import contextlib
import datetime
import os
import secrets
from pathlib import Path

import h5py

from ._errors import InputError
from ._version import __version__

#: Temporary files being written now (removed by a hard exit on a second signal, see cli).
_PENDING: set = set()


def new_temporary(path: Path, suffix: str = ".tmp") -> Path:
    """Create an empty, uniquely named file next to ``path`` with the mode the umask gives a
    new file (``open(..., 0o666)``), for writing and then renaming onto ``path``."""
    path = Path(path)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        _PENDING.add(str(tmp))
        return tmp


@contextlib.contextmanager
def atomic_h5(path, fmt: str, fmt_version, suffix: str = ".h5.tmp"):
    """An HDF5 file written whole or not at all: yields the open file (its ``format``,
    ``format_version``, ``jaxfrac_version`` and ``created`` attributes set), written to a
    temporary file beside ``path`` (mode from the umask) and renamed onto ``path`` on success;
    on any failure (or signal) the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = new_temporary(path, suffix)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = fmt
            f.attrs["format_version"] = fmt_version
            f.attrs["jaxfrac_version"] = __version__
            f.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            yield f
        os.replace(tmp, path)
        _PENDING.discard(str(tmp))
    except BaseException:
        discard_temporary(tmp)
        raise


def discard_temporary(tmp) -> None:
    """Remove a temporary file of :func:`new_temporary` (if still there)."""
    _PENDING.discard(str(tmp))
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def check_writable(path) -> None:
    """Raise InputError unless a file can be created (or replaced) at ``path``: it must not be
    a directory, and its nearest existing parent must be a writable directory."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"output {path} is a directory")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"cannot write {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {path}: no write permission in {parent}")
