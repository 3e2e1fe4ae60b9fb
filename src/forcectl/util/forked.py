"""What a forked helper process does first: let go of its parent's folder locks, and die with its parent.

forcectl forks short-lived helpers (the figure drawer, the figures drawn in parallel, the reference IK
solved ahead). A fork inherits the parent's open files, and with them the ``flock`` of every output
folder the parent holds (:mod:`forcectl.util.outdir`): a helper that outlived a parent killed with
``kill -9`` would keep the folder locked, and the corrected command run next would be refused with
"in use by another forcectl process". :func:`enter_child` closes the inherited lock descriptors in
the child (closing a copy does not unlock the parent's lock, which lives while any copy is open) and
asks Linux to kill the child when its parent dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)``).
"""
from __future__ import annotations

import ctypes
import os
import pickle
import signal
import sys
from typing import Any

from forcectl.util import outdir

__all__ = ["enter_child", "frame", "receive"]

#: prctl(2) option: the signal the calling process gets when its parent dies
PR_SET_PDEATHSIG = 1


def enter_child(parent_pid: int) -> None:
    """Call first in a forked child: close the parent's folder locks and tie the child's life to the parent's.

    ``parent_pid`` is ``os.getpid()`` of the parent taken before the fork: if the parent already died
    between the fork and the ``prctl`` call (the death signal would never come), the child leaves at once.
    Elsewhere than on Linux only the locks are closed.
    """
    outdir.forget_locks()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the child still ends when its work or its pipe ends
            pass
    if os.getppid() != parent_pid:
        os._exit(1)


def frame(obj: Any) -> bytes:
    """``obj`` as a helper's pipe carries it: its pickle's length (8 bytes, little-endian), then the pickle.

    The length lets the reader stop without waiting for an end of file, which never comes while a process
    forked later still holds a copy of the pipe's write end. Pickling errors propagate before anything is written.
    """
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return len(data).to_bytes(8, "little") + data


def receive(fd: int) -> tuple[bool, Any]:
    """Read one :func:`frame` from the pipe end ``fd`` (closed after).

    Returns ``(True, obj)``; ``(True, None)`` when nothing was sent (an end of file or a length of 0: the
    sender let go); ``(False, None)`` when the message was cut short (the sender died while writing).
    """
    with os.fdopen(fd, "rb") as f:
        head = f.read(8)
        size = int.from_bytes(head, "little") if len(head) == 8 else 0
        data = f.read(size) if size else b""
    if not size:
        return True, None
    if len(data) != size:
        return False, None
    return True, pickle.loads(data)
