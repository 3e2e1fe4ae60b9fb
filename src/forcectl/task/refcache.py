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
fresh object is deterministic, and the cache stores its complete state after it.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import numpy as np

__all__ = ["fingerprint", "restore", "store", "clear", "MAX_ENTRIES"]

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


def fingerprint(ref: Any, times: np.ndarray) -> str | None:
    """The content key of ``ref.precompute(times)`` for a fresh reference, or None (not cacheable)."""
    if getattr(ref, "pose", None) is not None or ref._cache or ref._last is not None:
        return None  # the redundant (n > 3) reference, or one that has solved samples already
    try:
        key = (type(ref).__qualname__, _chain(ref.robot), type(ref.path).__qualname__, _canon(vars(ref.path)),
               ref.branch, repr(float(ref.warm_start_horizon)), int(ref.newton_steps))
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
    return True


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
    while len(_CACHE) > MAX_ENTRIES:
        _CACHE.popitem(last=False)


def clear() -> None:
    """Forget every stored reference."""
    _CACHE.clear()
