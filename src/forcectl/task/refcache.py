"""A per-process cache of solved joint references (issue 10, part 5: studies at scale).

The runs of a study usually differ in the plant (model error, friction, stiffness), the sensors or
the gains, not in the controller's kinematics or the path: every run of ``a465-robustness`` solves
the same 5715 inverse-kinematics samples, ≈ 0.5 s of a run's ≈ 1.5 s of CPU. A worker process
keeps the last few solved references here, keyed by the content of what the solution depends on:
the kinematic chain (joint types, placements, axes, the contact frame, the joint limits, the IK
branches), the path (its class and every attribute), the reference's settings and the sample
times. A reference built from the same content reuses the solution (the same arrays, made
read-only); anything that cannot be fingerprinted (a path holding a callable, say) is simply
solved again. The numbers are those a fresh solve gives: :meth:`JointReference.precompute` from a
given state (a fresh object, or one that solved a few samples before, whose values are then part of
the key) is deterministic, and the cache stores its complete state after it.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import numpy as np

__all__ = ["fingerprint", "restore", "store", "clear", "solve_ahead", "MAX_ENTRIES", "MAX_PRIOR"]

#: references kept per process (each a few hundred kB for a 40 s run)
MAX_ENTRIES = 4
_CACHE: "OrderedDict[str, tuple]" = OrderedDict()


class _Opaque(Exception):
    """Something that cannot be fingerprinted by value."""


def _canon(obj: Any, depth: int = 0) -> Any:
    """A hashable, value-exact rendering of plain data (floats by ``repr``, arrays by their bytes)."""
    if depth > 8:
        raise _Opaque
    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        return obj
    if isinstance(obj, (float, np.floating)):
        return repr(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise _Opaque
        return ("nd", obj.dtype.str, obj.shape, np.ascontiguousarray(obj).tobytes())
    if isinstance(obj, (list, tuple)):
        return tuple(_canon(v, depth + 1) for v in obj)
    if isinstance(obj, dict):
        return tuple(sorted((str(k), _canon(v, depth + 1)) for k, v in obj.items()))
    if callable(obj) and not hasattr(obj, "__dict__"):
        raise _Opaque
    d = getattr(obj, "__dict__", None)
    if d is None or type(obj).__module__.split(".")[0] not in ("forcectl",):
        raise _Opaque  # a foreign object (Pinocchio, a user's plug-in): not by value
    return (type(obj).__qualname__, _canon(d, depth + 1))


def _chain(robot: Any) -> tuple:
    m = robot.model
    joints = []
    for i in range(1, m.njoints):
        j = m.joints[i]
        name = j.shortname()
        axis = None
        if name == "JointModelRevoluteUnaligned":
            axis = np.asarray(j.extract().axis, dtype=float).reshape(3)
        joints.append((name, int(m.parents[i]), np.asarray(m.jointPlacements[i].homogeneous), axis))
    f = m.frames[robot.frame_id]
    branches = {k: _canon(getattr(b, "__dict__", repr(b))) for k, b in robot.branches.items()}
    return _canon((m.nq, m.nv, joints, np.asarray(f.placement.homogeneous), int(f.parentJoint),
                   np.asarray(robot.lower), np.asarray(robot.upper), branches, robot.default_branch))


#: solved samples a reference may hold before ``precompute`` and still have a key (their values are part of it)
MAX_PRIOR = 64


def _prior(ref: Any) -> Any:
    """What ``ref`` has solved before this ``precompute``: None for a fresh reference; the key of the
    cached solve that left it as it is (:func:`restore` or :func:`store`, no sample solved since: its
    last sample is the very object they left); else its samples by value (at most :data:`MAX_PRIOR`),
    the warm start of the next solve included. A solve from the same state gives the same numbers."""
    if not ref._cache and ref._last is None:
        return None
    token = getattr(ref, "_refcache_state", None)
    if token is not None and token[1] is ref._last and token[2] == (len(ref._cache), len(ref._xcache)):
        return ("after", token[0])
    if len(ref._cache) > MAX_PRIOR or len(ref._xcache) > MAX_PRIOR:
        raise _Opaque
    return ("solved", _canon(list(ref._cache.items())), _canon(list(ref._xcache.items())), _canon(ref._last),
            _canon(ref._last_q))


def fingerprint(ref: Any, times: np.ndarray) -> str | None:
    """The content key of ``ref.precompute(times)``, or None (not cacheable).

    The key holds the kinematic chain, the path, the solver's settings, the sample times and what the
    reference has solved already (:func:`_prior`: e.g. the test bed's approach asks for q_d(t_i)
    before the reference is precomputed, and the chunks of a long run follow one another).
    """
    if getattr(ref, "pose", None) is not None:
        return None  # the redundant (n > 3) reference
    try:
        key = (type(ref).__qualname__, _chain(ref.robot), type(ref.path).__qualname__, _canon(vars(ref.path)),
               ref.branch, repr(float(ref.warm_start_horizon)), int(ref.newton_steps), int(ref.cache_limit),
               _prior(ref))
        t = np.ascontiguousarray(times, dtype=float)
    except (_Opaque, AttributeError, TypeError, ValueError):
        return None
    h = hashlib.sha256(repr(key).encode())
    h.update(repr(("nd", t.dtype.str, t.shape)).encode())
    h.update(memoryview(t).cast("B"))  # the sample times by their bytes, without a copy (memory flat in N)
    return h.hexdigest()


def restore(ref: Any, key: str | None) -> bool:
    """Give ``ref`` the solved state stored under ``key``; False when there is none."""
    if key is None or key not in _CACHE:
        return False
    cache, xcache, last, last_q = _CACHE[key]
    _CACHE.move_to_end(key)
    ref._cache, ref._xcache = dict(cache), dict(xcache)  # the reference may add samples of its own
    ref._last, ref._last_q = last, last_q
    _mark(ref, key)
    return True


def _mark(ref: Any, key: str) -> None:
    """Remember that ``ref``'s state is the one stored under ``key`` (until it solves another sample)."""
    ref._refcache_state = (key, ref._last, (len(ref._cache), len(ref._xcache)))


def _freeze(v: Any) -> None:
    if isinstance(v, np.ndarray):
        v.flags.writeable = False
    elif isinstance(v, tuple):
        for x in v:
            _freeze(x)


def store(ref: Any, key: str | None) -> None:
    """Keep ``ref``'s solved state under ``key`` (its arrays become read-only: they are shared)."""
    if key is None:
        return
    for s in ref._cache.values():
        _freeze(s)
    for x in ref._xcache.values():
        _freeze(x)
    _freeze(ref._last)
    _freeze(ref._last_q)
    _CACHE[key] = (dict(ref._cache), dict(ref._xcache), ref._last, ref._last_q)
    _CACHE.move_to_end(key)
    _mark(ref, key)
    while len(_CACHE) > MAX_ENTRIES:
        _CACHE.popitem(last=False)


def clear() -> None:
    """Forget every stored reference."""
    _CACHE.clear()


def solve_ahead(ref: Any, chunks: list[np.ndarray], meanwhile: Any) -> bool:
    """Solve ``ref.precompute(chunk)`` for every chunk in a forked child while this process runs
    ``meanwhile()`` (e.g. loading the compiled kernels); the child's solutions are stored here, so the
    same ``precompute`` calls afterwards restore them. True when they were stored.

    The child is a fork of this process at this point, so it solves from the very state this process
    would solve from (the same code, the same numbers: the cache holds what a solve gives). Only on
    Linux with more than one usable core and a single Python thread, for a cacheable reference whose
    chunks fit :data:`MAX_ENTRIES`; otherwise (and when the child fails: an unreachable point, say) it
    only runs ``meanwhile()`` and the caller's ``precompute`` solves as usual, raising as usual.
    """
    import os
    import sys
    import threading

    from forcectl.util.forked import enter_child, frame, receive

    usable = (sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1
              and len(os.sched_getaffinity(0)) > 1 and 0 < len(chunks) < MAX_ENTRIES
              and fingerprint(ref, chunks[0]) is not None)
    if not usable:
        meanwhile()
        return False
    r, w = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: solve, send the new entries (a length, then their pickle), leave at once
        code = 1
        try:
            enter_child(parent)  # no folder lock outlives a killed parent
            os.close(r)
            import signal

            signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what a Ctrl-C stops
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            before = set(_CACHE)
            for chunk in chunks:
                ref.precompute(chunk)
            data = frame([(k, v) for k, v in _CACHE.items() if k not in before])
            with os.fdopen(w, "wb") as f:
                f.write(data)
            code = 0
        except BaseException:  # noqa: BLE001 - the parent solves again and reports the error itself
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    try:
        meanwhile()
    finally:
        entries = None
        try:
            entries = receive(r)[1]
        finally:
            _, status = os.waitpid(pid, 0)
    if entries is None or os.waitstatus_to_exitcode(status) != 0:
        return False
    for key, entry in entries:  # read-only, as a solve here would have stored them
        for part in entry[:2]:
            for v in part.values():
                _freeze(v)
        _freeze(entry[2])
        _freeze(entry[3])
        _CACHE[key] = entry
        _CACHE.move_to_end(key)
        while len(_CACHE) > MAX_ENTRIES:
            _CACHE.popitem(last=False)
    return True
