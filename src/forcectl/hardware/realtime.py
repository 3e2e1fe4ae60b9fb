"""Real-time settings of a control process (``--realtime`` of ``forcectl serve`` and ``forcectl deploy``).

:func:`enter` asks the operating system for what a real-time loop needs and reports what it got:

* **SCHED_FIFO** at ``priority`` (1–99; default 80) for the calling process
  (:func:`os.sched_setscheduler`): the loop then runs before every normal process and is not
  time-sliced; it needs ``CAP_SYS_NICE`` or an ``rtprio`` limit (``ulimit -r``, ``/etc/security/limits.conf``);
* **mlockall** (``MCL_CURRENT | MCL_FUTURE``, through the C library): no page of the process is
  swapped out or faulted in during the loop; it needs ``CAP_IPC_LOCK`` or a large enough
  ``memlock`` limit (``ulimit -l``).

:class:`GcPaused` freezes Python's cyclic garbage collector around the loop (:func:`gc.freeze`
moves every object alive at the start out of its reach, :func:`gc.disable` stops it), so that no
collection pauses a cycle; it collects once when the loop ends. It needs no permission.

Nothing here raises when a permission is missing: :class:`RealtimeReport` says what was granted
and what was not, and why, in one line (:meth:`RealtimeReport.line`).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

__all__ = ["RealtimeReport", "enter", "GcPaused", "DEFAULT_PRIORITY"]

#: SCHED_FIFO priority of ``--realtime``: above the threaded interrupt handlers of a PREEMPT_RT kernel (50)
DEFAULT_PRIORITY = 80
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass
class RealtimeReport:
    """What :func:`enter` obtained."""

    sched_fifo: bool = False
    priority: int = 0
    mlockall: bool = False
    problems: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.sched_fifo and self.mlockall

    def line(self) -> str:
        """One line for the user: what is on, what is not and why."""
        got = []
        if self.sched_fifo:
            got.append(f"SCHED_FIFO priority {self.priority}")
        if self.mlockall:
            got.append("memory locked (mlockall)")
        got.append("garbage collector frozen in the loop")
        text = "realtime: " + ", ".join(got)
        if self.problems:
            text += "; NOT granted: " + "; ".join(self.problems) + " (running with what was granted)"
        return text

    def as_dict(self) -> dict:
        return {"sched_fifo": self.sched_fifo, "priority": self.priority, "mlockall": self.mlockall,
                "problems": list(self.problems)}


def enter(priority: int = DEFAULT_PRIORITY) -> RealtimeReport:
    """Ask for SCHED_FIFO at ``priority`` and for mlockall; report what was granted."""
    rep = RealtimeReport()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        rep.sched_fifo, rep.priority = True, int(priority)
    except (PermissionError, OSError, AttributeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        rep.problems.append(f"SCHED_FIFO priority {priority} ({why}: needs CAP_SYS_NICE or an rtprio limit, "
                            f"e.g. `ulimit -r 99`)")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            rep.mlockall = True
        else:
            err = ctypes.get_errno()
            rep.problems.append(f"mlockall ({os.strerror(err)}: needs CAP_IPC_LOCK or a memlock limit, "
                                f"e.g. `ulimit -l unlimited`)")
    except (OSError, AttributeError) as exc:
        rep.problems.append(f"mlockall (no C library function: {exc})")
    return rep


class GcPaused:
    """``with GcPaused(): loop()`` — the cyclic collector frozen and disabled inside, one collection after."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._was = gc.isenabled()

    def __enter__(self) -> "GcPaused":
        if self.enabled:
            gc.collect()
            gc.freeze()
            gc.disable()
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            gc.unfreeze()
            if self._was:
                gc.enable()
            gc.collect()
