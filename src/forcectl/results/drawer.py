"""A figure process started before the run: Matplotlib is imported while the simulation goes.

Importing Matplotlib costs about half a CPU second, as much as the reference IK and the loop of
``forcectl reproduce`` together, and a run folder's figures need it only at the end. A command that
will draw figures (``forcectl run``, ``forcectl reproduce``) can start a :class:`FigureDrawer` first:
a forked child process that imports :mod:`forcectl.results.figures` on the other core while this
process builds and simulates, then waits. :meth:`FigureDrawer.draw` hands it the result (pickled
through a pipe); it draws the figures with :func:`forcectl.results.figures.save_all` (itself
forking one process per figure) and exits, and this process waits for it. The files are the ones
:func:`~forcectl.results.figures.save_all` writes here, byte for byte. When the child fails
(killed, an error) :meth:`draw` returns False and the caller draws them itself.

Only where forking is safe and useful (:func:`fork_useful`: Linux, more than one usable core, a single
Python thread, ``FORCECTL_FIGURE_JOBS`` not 1); elsewhere :meth:`FigureDrawer.start` returns None.
This module imports no Matplotlib.
"""
from __future__ import annotations

import os
import pickle
import sys
import threading
from pathlib import Path
from typing import Any

from forcectl.util.forked import enter_child, frame, receive

__all__ = ["FigureDrawer", "fork_useful"]


def fork_useful() -> bool:
    """True where figures may be drawn by forked processes (see :func:`forcectl.results.figures.figure_jobs`)."""
    env = os.environ.get("FORCECTL_FIGURE_JOBS", "").strip()
    if env:
        try:
            return int(env) > 1 and hasattr(os, "fork")
        except ValueError:
            raise ValueError(f"FORCECTL_FIGURE_JOBS must be an integer, got {env!r}") from None
    return (sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1
            and len(os.sched_getaffinity(0)) > 1)


class FigureDrawer:
    """A forked child that has imported the figure code and waits for one result to draw.

    The result comes through a pipe as its length and its pickle, so that the child never waits for
    an end of file (a process forked later holds a copy of the pipe's write end).

    Use :meth:`start` (None where forking is not useful), then :meth:`draw` once, or :meth:`close`
    to let the child go without drawing (always call it, e.g. in ``finally``; it is idempotent).
    """

    def __init__(self, pid: int, fd: int) -> None:
        self.pid, self._fd = pid, fd
        self.status: int | None = None

    @classmethod
    def start(cls) -> "FigureDrawer | None":
        """Fork the child now (before any other thread starts); None where :func:`fork_useful` says no."""
        if not fork_useful():
            return None
        r, w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child: import, wait for the result, draw, leave at once
            code = 1
            try:
                enter_child(parent)  # no folder lock outlives a killed parent
                os.close(w)
                import signal  # the parent finishes the run folder on SIGINT/SIGTERM; so does its child

                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
                from forcectl.results import figures  # Matplotlib, while the parent simulates

                whole, job = receive(r)  # nothing sent (length 0 or EOF): let go
                if job is not None:
                    result, folder, dpi = job
                    figures.save_all(result, folder, dpi=dpi)
                code = 0 if whole else 1
            finally:
                os._exit(code)
        os.close(r)
        return cls(pid, w)

    def draw(self, result: Any, folder: str | Path, dpi: int = 110) -> bool:
        """Have the child draw ``result``'s figures into ``folder``; True when it wrote them all."""
        if self._fd is None:
            return False
        try:
            data = frame((result, Path(folder), dpi))
            with os.fdopen(self._fd, "wb") as f:
                self._fd = None
                f.write(data)
        except (OSError, pickle.PicklingError, TypeError, AttributeError):
            self.close()  # a broken pipe (the child died) or an unpicklable result: drawn by the caller
            return False
        return self._wait() == 0

    def close(self) -> None:
        """Let the child go without drawing (when :meth:`draw` was not called) and wait for it."""
        if self._fd is not None:  # an explicit length 0 (another fork may hold a copy of the pipe: no EOF)
            try:
                with os.fdopen(self._fd, "wb") as f:
                    self._fd = None
                    f.write(bytes(8))
            except OSError:  # the child is gone already
                pass
            self._fd = None
        self._wait()

    def _wait(self) -> int:
        if self.status is None:
            _, st = os.waitpid(self.pid, 0)
            self.status = os.waitstatus_to_exitcode(st)
        return self.status
