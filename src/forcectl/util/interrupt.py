"""Interruption: SIGINT / SIGTERM stop a run at the next sample and keep what was computed.

The command line installs :func:`handlers` for its whole lifetime. A signal then does one of
two things:

* inside a :func:`deferred` region (the simulation loop, writing a run folder) it is only
  recorded in :data:`received`; the loop looks at it once per sample (one global read; once per
  compiled block of ``loop.FAST_BLOCK`` samples in the standard case) and stops, the run folder is
  written with ``status: interrupted``;
* anywhere else (imports, the reference IK, between runs) it raises :class:`Interrupted` at once.

A second signal during a deferred region raises at once too (the user insists); the files are
still never half-written, because every output goes through :mod:`forcectl.util.atomic`. The process
exits with 128 + the signal number (130 for SIGINT, 143 for SIGTERM).

Without :func:`handlers` (the Python API), Ctrl-C is Python's ``KeyboardInterrupt``; the loop
turns it into the same partial, ``interrupted`` result.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

from forcectl.errors import Interrupted

__all__ = ["Interrupted", "received", "deferred", "handlers", "check", "reset"]

#: the number of the first signal received (None: none); read once per sample by the loop
received: int | None = None
_count = 0
_defer = 0
_insist = True  # a second signal raises even in a deferred region (not in pool workers: worker_init)


def _handler(signum, frame) -> None:  # noqa: ARG001
    global received, _count
    if received is None:
        received = signum
    _count += 1
    if _defer == 0 or (_count > 1 and _insist):
        raise Interrupted(received)


def worker_init() -> None:
    """Initializer of a worker process of a multi-run command (e.g. ``gains map``): a signal is only
    recorded, and the worker's simulation stops at its next sample and returns its partial result."""
    global _defer, _insist
    reset()
    _defer, _insist = 1, False
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _handler)


def check() -> None:
    """Raise :class:`Interrupted` when a signal was received."""
    if received is not None:
        raise Interrupted(received)


def reset() -> None:
    """Forget a received signal (tests, and a forked worker starting a new task)."""
    global received, _count
    received, _count = None, 0


def enter_deferred() -> None:
    """Start a deferred region (pair with :func:`leave_deferred`; :func:`deferred` is the context form)."""
    global _defer
    _defer += 1


def leave_deferred() -> None:
    global _defer
    _defer -= 1


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:  # pragma: no cover
        return f"signal {signum}"


@contextmanager
def deferred() -> Iterator[None]:
    """A region in which a (first) signal is only recorded, for the code inside to act on."""
    global _defer
    _defer += 1
    try:
        yield
    finally:
        _defer -= 1


@contextmanager
def handlers() -> Iterator[None]:
    """Install the SIGINT / SIGTERM handlers (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    reset()
    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        reset()  # a signal that ended this command must not stop the next run of the process


def _record(signum, frame) -> None:  # noqa: ARG001
    global received
    if received is None:
        received = signum


@contextmanager
def recorded() -> Iterator[None]:
    """A region in which SIGINT / SIGTERM are only recorded in :data:`received`, never raised (the command
    line's imports and argument parsing: a library importing then cannot swallow or print a
    ``KeyboardInterrupt``); the caller reads :data:`received` afterwards. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    reset()
    old = {s: signal.signal(s, _record) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)

