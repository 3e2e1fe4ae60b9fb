"""The per-call timing both benchmark scripts use (``bench.py``, ``speed.py``).

:func:`record_calls` shadows a method of one object by a wrapper that records the duration of
every call, on one clock or on several (``time.perf_counter_ns`` for wall time,
``time.thread_time_ns`` for this thread's CPU time, which waiting for a core does not inflate).
"""
from __future__ import annotations

import contextlib
import os
import time
from typing import Any, Callable, Iterator


def record_calls(obj: Any, name: str, *clocks: Callable[[], int]) -> list[list[int]]:
    """Replace ``obj.name`` (an instance attribute, for this object only) by a timed wrapper.

    Returns one list of durations (ns) per clock, filled as the method is called; the default
    clock is ``time.perf_counter_ns``.
    """
    f = getattr(obj, name)
    clocks = clocks or (time.perf_counter_ns,)
    logs: list[list[int]] = [[] for _ in clocks]
    if len(clocks) == 1:  # the lean wrapper: one clock read before and after
        clock, log = clocks[0], logs[0]

        def timed(*args):
            t0 = clock()
            out = f(*args)
            log.append(clock() - t0)
            return out
    else:
        pairs = list(zip(clocks, logs))

        def timed(*args):
            t0 = [c() for c, _ in pairs]
            out = f(*args)
            for (c, log), s in zip(pairs, t0):
                log.append(c() - s)
            return out

    setattr(obj, name, timed)
    return logs


@contextlib.contextmanager
def sample_loop() -> Iterator[None]:
    """Runs inside take the loop's sample-by-sample path (``FORCECTL_FAST_LOOP=0``): the compiled
    blocks of the standard case do not call ``controller.update`` or ``plant.step`` as methods, so
    their per-call times can only be taken there."""
    old = os.environ.get("FORCECTL_FAST_LOOP")
    os.environ["FORCECTL_FAST_LOOP"] = "0"
    try:
        yield
    finally:
        if old is None:
            del os.environ["FORCECTL_FAST_LOOP"]
        else:
            os.environ["FORCECTL_FAST_LOOP"] = old
