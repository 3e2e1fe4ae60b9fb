"""The per-process cache of solved joint references (forcectl.task.refcache): same content, same numbers;
different content, a different key."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task import refcache
from forcectl.sim.experiment import build
from forcectl.task.reference import CirclePath, JointReference
from forcectl.scenario import load_scenario

_SC = ["timing.t_end=15.5"]


def _samples(ref: JointReference) -> dict[float, tuple]:
    return {t: tuple(np.array(a) for a in s) for t, s in ref._cache.items()}


def test_a_second_build_reuses_the_solution_and_it_equals_a_fresh_solve():
    refcache.clear()
    a = build(load_scenario("a465-paper", _SC)).controller.joint_reference
    assert len(refcache._CACHE) == 1
    b = build(load_scenario("a465-paper", _SC + ["model_error={plant: {mass: 1.1}}"])).controller.joint_reference
    assert len(refcache._CACHE) == 1  # the plant's masses are not part of the key
    assert next(iter(b._cache.values()))[0] is next(iter(a._cache.values()))[0]  # shared, not solved again
    with pytest.raises(ValueError):  # shared arrays are read-only
        next(iter(b._cache.values()))[0][0] = 1.0
    refcache.clear()
    c = build(load_scenario("a465-paper", _SC)).controller.joint_reference  # solved afresh
    sa, sc_ = _samples(a), _samples(c)
    assert sa.keys() == sc_.keys() and len(sa) == 72
    for t in sa:
        for x, y in zip(sa[t], sc_[t]):
            assert np.array_equal(x, y)
    assert np.array_equal(b.cartesian(15.25), c.cartesian(15.25))


def test_the_key_follows_the_path_the_kinematics_and_the_times(a465):
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    times = np.arange(15.0, 15.1, 0.007)
    k0 = refcache.fingerprint(JointReference(a465, path), times)
    assert k0 is not None
    assert refcache.fingerprint(JointReference(a465, path), times) == k0
    other = CirclePath([0.626, 0.0, 0.535], 0.05 + 1e-12, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    assert refcache.fingerprint(JointReference(a465, other), times) != k0
    assert refcache.fingerprint(JointReference(a465, path), times[:-1]) != k0
    assert refcache.fingerprint(JointReference(a465, path, branch="elbow_down"), times) != k0
    M0 = a465.model.jointPlacements[2].copy()
    M = M0.copy()
    M.translation = M.translation + np.array([0.0, 0.0, 1e-9])  # a link 1 nm longer
    a465.model.jointPlacements[2] = M
    assert refcache.fingerprint(JointReference(a465, path), times) != k0
    a465.model.jointPlacements[2] = M0
    assert refcache.fingerprint(JointReference(a465, path), times) == k0
    solved = JointReference(a465, path)
    solved(15.0)
    assert refcache.fingerprint(solved, times) is None  # not fresh: not cacheable
