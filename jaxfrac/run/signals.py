"""SIGINT and SIGTERM as a request to stop cleanly (for the command line and batch jobs).

Inside :class:`GracefulStop` the first SIGINT or SIGTERM only records the signal; the run polls
the object between chunks, writes its checkpoint and what has finished, and exits with status
128 + the signal's number (130 for SIGINT, 143 for SIGTERM). A second signal exits at once with
that status, after removing the temporary files being written at that moment: every result and
checkpoint file is renamed into place whole, so none is left half written.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

from .. import _files

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class GracefulStop:
    """Context manager; ``stop()`` (calling the object) tells whether a signal arrived, and
    ``signum`` which one (None if none)."""

    def __init__(self, stream=None):
        self.signum = None
        self.stream = stream
        self._old = {}

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_status(self) -> int:
        return 128 + int(self.signum)

    def _handler(self, signum, frame):
        stream = self.stream or sys.stderr
        name = signal.Signals(signum).name
        if self.signum is None:
            self.signum = signum
            stream.write(f"\njaxfrac: {name}: stopping at the end of the current chunk (checkpoint and "
                         f"finished samples written); send it again to exit at once\n")
            stream.flush()
            return
        for tmp in list(_files._PENDING):
            try:
                os.unlink(tmp)
            except OSError:
                pass
        stream.write(f"\njaxfrac: second {name}: exiting now; the files on disk are the last complete ones\n")
        stream.flush()
        os._exit(128 + signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
        return False
