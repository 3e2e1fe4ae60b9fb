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
    k1 = refcache.fingerprint(solved, times)  # what it solved is part of the key
    assert k1 is not None and k1 != k0
    again = JointReference(a465, path)
    again(15.0)
    assert refcache.fingerprint(again, times) == k1
    elsewhere = JointReference(a465, path)
    elsewhere(15.001)
    assert refcache.fingerprint(elsewhere, times) not in (k0, k1)
    many = JointReference(a465, path)
    for t in 15.0 + 0.007 * np.arange(refcache.MAX_PRIOR + 1):
        many(float(t))
    assert refcache.fingerprint(many, times) is None  # too much solved outside precompute: solved again


def _state(ref: JointReference) -> tuple:
    return (list(ref._cache.items()), list(ref._xcache.items()), ref._last, ref._last_q)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b and type(a) is type(b)


def test_a_reference_that_solved_a_sample_first_is_restored_as_a_solve_from_that_state_gives(a465):
    """The test bed's approach asks for q_d(t_i) before the reference is precomputed, and a long run's
    chunks follow one another: both are restored from the cache with the state (every sample, the warm
    start) that solving them again from the same state gives, bit for bit."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    chunk1, chunk2 = 15.0 + 0.007 * np.arange(40), 15.0 + 0.007 * np.arange(40, 80)

    def walk(ref):
        ref(15.0)  # the approach's question, answered before the precompute
        ref.precompute(chunk1)
        ref.precompute(chunk2)
        return ref

    refcache.clear()
    fresh = walk(JointReference(a465, path))
    assert len(refcache._CACHE) == 2  # both chunks stored, the second keyed by the first
    reused = walk(JointReference(a465, path))
    assert len(refcache._CACHE) == 2
    assert next(iter(reused._cache.values()))[0] is next(iter(fresh._cache.values()))[0]  # not solved again
    refcache.clear()
    solved = JointReference(a465, path)
    solved(15.0)
    solved.precompute(chunk1)
    refcache.clear()  # the second chunk solved from the restored first one's state, not from the cache
    solved.precompute(chunk2)
    assert _same(_state(reused), _state(solved)) and len(solved._cache) == 80
    refcache.clear()


# ------------------------------------------------------------------------ every field that changes the solution
#: four samples 7 ms apart (the warm-started Newton path) and one far from them (the general IK)
_TIMES = np.array([15.0, 15.007, 15.014, 15.021, 15.4])


def _leaves(obj, attrs=()):
    """(attribute path, array index or None, value) of every number a path object holds (recursing
    into the forcectl objects it holds: the time scaling, the planes of an edge)."""
    for k, v in vars(obj).items():
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float, np.integer, np.floating)):
            yield attrs + (k,), None, float(v)
        elif isinstance(v, np.ndarray) and v.dtype.kind in "fi":
            for i in np.ndindex(v.shape):
                yield attrs + (k,), i, float(v[i])
        elif hasattr(v, "__dict__") and type(v).__module__.startswith("forcectl"):
            yield from _leaves(v, attrs + (k,))


def _perturbed(obj, attrs, index, dv):
    """A deep copy of ``obj`` with one number changed by ``dv`` (an integer by one)."""
    import copy

    new = copy.deepcopy(obj)
    node = new
    for k in attrs[:-1]:
        node = getattr(node, k)
    v = getattr(node, attrs[-1])
    if index is None:
        object.__setattr__(node, attrs[-1], v + 1 if isinstance(v, (int, np.integer)) else type(v)(v + dv))
    else:
        a = np.array(v, dtype=float)
        a[index] += dv
        object.__setattr__(node, attrs[-1], a)
    return new


def _solution(ref, times=_TIMES):
    """A fresh solve (no cache): q_d, q̇_d, q̈_d at every time as one array, or the error's message."""
    from forcectl.errors import ForcectlError

    refcache.clear()
    try:
        ref.precompute(times)
        return np.concatenate([np.concatenate(ref(float(t))) for t in times])
    except ForcectlError as exc:
        return np.array([str(exc)])
    finally:
        refcache.clear()


def _paths():
    from forcectl.task.reference import EdgePath, SegmentPath
    from forcectl.task.surfaces import PlaneSet

    yield CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0, turns=1.25)
    yield SegmentPath([0.626, -0.05, 0.55], [0.626, 0.05, 0.5], 15.0, 16.0, back=True)
    edge = PlaneSet([[-1.0, 0.0, 0.0], [0.0, 0.6, -0.8]], [[0.626, 0, 0], [0.626, 0.0, 0.52]])
    yield EdgePath(edge, [0.626, -0.03, 0.5], 0.06, 15.0, 16.0)


@pytest.mark.parametrize("path", list(_paths()), ids=["circle", "segment", "edge-not-at-right-angles"])
def test_every_path_field_that_changes_the_solution_changes_the_key(a465, path):
    """A property over the path's fields: each number of the path object (its own and those of the
    objects it holds) changed a little, one at a time — whenever a fresh solve gives other numbers,
    the fingerprint differs; the unchanged path gives the same fingerprint again."""
    base_key = refcache.fingerprint(JointReference(a465, path), _TIMES)
    assert base_key is not None and refcache.fingerprint(JointReference(a465, path), _TIMES) == base_key
    base = _solution(JointReference(a465, path))
    changed = 0
    for attrs, index, v in _leaves(path):
        other = _perturbed(path, attrs, index, 1e-7 * max(1.0, abs(v)))
        where = (attrs, index)
        sol = _solution(JointReference(a465, other))
        if sol.shape == base.shape and np.array_equal(sol, base):
            continue
        changed += 1
        assert refcache.fingerprint(JointReference(a465, other), _TIMES) != base_key, where
    assert changed >= 5  # the property was exercised (every path here has more numbers than that)


def test_every_kinematic_field_and_setting_that_changes_the_solution_changes_the_key(a465):
    """The chain (each joint placement's translation and rotation, the contact frame), the joint limits
    the IK clips to, the branch and its seed, the solver's settings and the times: each changed alone."""
    import pinocchio as pin

    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    base_key = refcache.fingerprint(JointReference(a465, path), _TIMES)
    base = _solution(JointReference(a465, path))

    def variants():
        for j in range(1, a465.model.njoints):
            for axis in range(3):
                r = a465.copy()
                M = r.model.jointPlacements[j].copy()
                M.translation = M.translation + 1e-6 * np.eye(3)[axis]
                r.model.jointPlacements[j] = M
                yield f"joint {j} translation {axis}", r, {}
            r = a465.copy()
            M = r.model.jointPlacements[j].copy()
            M.rotation = M.rotation @ pin.exp3(np.array([0.0, 1e-6, 1e-6]))
            r.model.jointPlacements[j] = M
            yield f"joint {j} rotation", r, {}
        r = a465.copy()
        f = r.model.frames[r.frame_id]
        P = f.placement.copy()
        P.translation = P.translation + np.array([0.0, 0.0, 1e-6])
        f.placement = P
        r.model.frames[r.frame_id] = f
        yield "contact frame", r, {}
        r = a465.copy()
        r.branches = dict(r.branches)
        name = r.default_branch
        b = r.branches[name]
        r.branches[name] = type(b)(seed=np.asarray(b.seed, float) + 0.3, joint=b.joint, sign=b.sign)
        yield "branch seed", r, {}
        q0 = base[:3]
        for j in range(3):
            r = a465.copy()
            r.upper = np.array(r.upper, dtype=float)
            r.upper[j] = q0[j] - 1e-3  # the first sample's solution now past the limit
            yield f"upper limit {j}", r, {}
            r = a465.copy()
            r.lower = np.array(r.lower, dtype=float)
            r.lower[j] = q0[j] + 1e-3
            yield f"lower limit {j}", r, {}
        yield "branch", a465, {"branch": "elbow_down"}
        yield "warm start horizon", a465, {"warm_start_horizon": 0.0}
        yield "newton steps", a465, {"newton_steps": 1}
        yield "times", a465, {"times": _TIMES + np.array([0.0, 0.0, 1e-6, 0.0, 0.0])}

    changed = 0
    for what, robot, kw in variants():
        times = kw.pop("times", _TIMES)
        settings = {k: kw.pop(k) for k in ("warm_start_horizon", "newton_steps") if k in kw}
        ref = JointReference(robot, path, **kw)
        for k, v in settings.items():
            setattr(ref, k, v)
        key = refcache.fingerprint(ref, times)
        ref2 = JointReference(robot, path, **kw)
        for k, v in settings.items():
            setattr(ref2, k, v)
        sol = _solution(ref2, times)
        if not (sol.shape == base.shape and np.array_equal(sol, base)):
            changed += 1
            assert key != base_key, what
    assert changed >= 24


# ------------------------------------------------------------------------ what is kept, for how long, and shared read-only
def _solved(a465, t0: float) -> tuple[JointReference, str]:
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    ref = JointReference(a465, path)
    times = np.array([t0, t0 + 0.007])
    key = refcache.fingerprint(ref, times)
    ref.precompute(times)
    return ref, key


def test_the_cache_keeps_the_last_four_references_used(a465):
    """Least recently used out: of five references solved one after the other, with the first one
    reused before the fifth, the second is the one forgotten."""
    refcache.clear()
    keys = [_solved(a465, 15.0 + 0.1 * i)[1] for i in range(4)]
    assert list(refcache._CACHE) == keys and refcache.MAX_ENTRIES == 4
    fresh = JointReference(a465, CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0))
    assert refcache.restore(fresh, keys[0]) and set(fresh._cache) == {15.0, 15.007}
    _, k5 = _solved(a465, 15.5)
    assert list(refcache._CACHE) == [keys[2], keys[3], keys[0], k5]
    assert not refcache.restore(fresh, keys[1]) and not refcache.restore(fresh, None)
    refcache.clear()


def test_every_shared_array_of_a_restored_reference_is_read_only(a465):
    refcache.clear()
    ref, key = _solved(a465, 15.0)
    other = JointReference(a465, ref.path)
    assert refcache.restore(other, key)
    shared = [a for s in other._cache.values() for a in s] + list(other._xcache.values())
    shared += [a for a in other._last if isinstance(a, np.ndarray)] + [other._last_q]
    assert shared and all(isinstance(a, np.ndarray) and not a.flags.writeable for a in shared)
    other._cache[99.0] = ()  # the reference's own dict: adding a sample does not touch the shared one
    assert 99.0 not in refcache._CACHE[key][0]
    refcache.clear()


def test_numpy_integers_are_fingerprinted_by_value_and_a_cycle_is_not_cacheable(a465):
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    path.passes = np.int64(3)
    k3 = refcache.fingerprint(JointReference(a465, path), _TIMES)
    path.passes = np.int64(4)
    k4 = refcache.fingerprint(JointReference(a465, path), _TIMES)
    assert k3 is not None and k4 is not None and k3 != k4
    path.passes = [path]  # a path that holds itself: not by value, solved again (no recursion error)
    assert refcache.fingerprint(JointReference(a465, path), _TIMES) is None
    path.passes = lambda t: t  # a callable: not by value either
    assert refcache.fingerprint(JointReference(a465, path), _TIMES) is None


def _a465_with_axes(tmp_path, axis2: str, axis3: str = "0 1 0"):
    from importlib import resources

    from forcectl.model.robot import RobotModel

    text = (resources.files("forcectl") / "robots" / "a465_3dof.urdf").read_text()
    lines = text.splitlines()
    j2 = next(i for i, ln in enumerate(lines) if 'name="joint2"' in ln)
    j3 = next(i for i, ln in enumerate(lines) if 'name="joint3"' in ln)
    for start, axis in ((j2, axis2), (j3, axis3)):
        i = next(k for k in range(start, len(lines)) if "<axis" in lines[k])
        lines[i] = f'    <axis xyz="{axis}"/>'
    p = tmp_path / f"arm-{abs(hash((axis2, axis3)))}.urdf"
    p.write_text("\n".join(lines))
    return RobotModel.from_urdf(str(p), "tool_tip")


def test_joint_types_axes_and_branch_seeds_that_change_the_solution_change_the_key(tmp_path, a465):
    """A joint turned about an axis that is not a coordinate axis (Pinocchio's unaligned revolute joint,
    whose axis is not in the placements), that axis tilted by 1e-6, a joint of another type at the same
    placement (about x instead of y), and a branch seed moved by 1e-10 (below what the seed's repr
    shows): each solves to other numbers, and each has another key."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    tilted = _a465_with_axes(tmp_path, "0 0.99995 0.0099995")
    assert tilted.model.joints[2].shortname() == "JointModelRevoluteUnaligned"
    variants = {"unaligned": tilted, "tilted more": _a465_with_axes(tmp_path, "0 0.99995 0.0100005"),
                "aligned": _a465_with_axes(tmp_path, "0 1 0"),
                "about x": _a465_with_axes(tmp_path, "0 1 0", "1 0 0")}
    assert variants["about x"].model.joints[3].shortname() != variants["aligned"].model.joints[3].shortname()
    seeded = {}
    for name, robot in list(variants.items())[:1]:
        r = robot.copy()
        r.branches = {"b": type(a465.branches["elbow_up"])(seed=np.array([0.0, 0.55, 1.0]), joint=2, sign=1)}
        r.default_branch = "b"
        seeded["seed"] = r
        r2 = robot.copy()
        r2.branches = {"b": type(a465.branches["elbow_up"])(seed=np.array([0.0, 0.55, 1.0 + 1e-10]), joint=2, sign=1)}
        r2.default_branch = "b"
        seeded["seed + 1e-10"] = r2
    variants.update(seeded)
    sols, keys = {}, {}
    for name, robot in variants.items():
        ref = JointReference(robot, path)
        keys[name] = refcache.fingerprint(ref, _TIMES)
        sols[name] = _solution(JointReference(robot, path))
        assert keys[name] is not None, name
    names = list(variants)
    pairs = 0
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if not (sols[a].shape == sols[b].shape and np.array_equal(sols[a], sols[b])):
                pairs += 1
                assert keys[a] != keys[b], (a, b)
    assert pairs >= 10


def test_only_a_reference_of_known_classes_is_cacheable(a465):
    """A reference that solved samples (its cache, or its last sample alone) has another key than a fresh
    one; a redundant one (with a pose
    reference) and a path holding a foreign object (not a forcectl one) have no key; a subclass of the
    reference or of the path, or an object of another class with the same attributes, has another key;
    times given as integers are the same times."""
    import types

    from forcectl.task.reference import QuinticScaling
    from forcectl.task.surfaces import Plane, Sphere

    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    k0 = refcache.fingerprint(JointReference(a465, path), _TIMES)
    assert refcache.fingerprint(JointReference(a465, path), np.array([15, 16])) == refcache.fingerprint(
        JointReference(a465, path), np.array([15.0, 16.0]))
    for attr, value in (("_cache", {15.0: ()}), ("_last", (15.0,)), ("pose", object())):
        ref = JointReference(a465, path)
        setattr(ref, attr, value)
        assert refcache.fingerprint(ref, _TIMES) != k0, attr
        assert (refcache.fingerprint(ref, _TIMES) is None) == (attr == "pose"), attr

    class Sub(JointReference):
        pass

    class SubPath(CirclePath):
        pass

    sub_path = SubPath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    assert len({k0, refcache.fingerprint(Sub(a465, path), _TIMES), refcache.fingerprint(JointReference(a465, sub_path), _TIMES)}) == 3
    # the class of every object the path holds is part of the key
    a = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    a.extra = Plane([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    b = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    b.extra = object.__new__(Sphere)
    b.extra.__dict__.update(vars(a.extra))
    assert refcache.fingerprint(JointReference(a465, a), _TIMES) != refcache.fingerprint(JointReference(a465, b), _TIMES)
    a.extra = types.SimpleNamespace(x=1.0)  # a foreign object: not by value
    assert refcache.fingerprint(JointReference(a465, a), _TIMES) is None
    a.extra = a  # a path that holds itself through an attribute: no key, no recursion error
    assert refcache.fingerprint(JointReference(a465, a), _TIMES) is None
    a.extra = QuinticScaling(15.0, 16.0)
    assert refcache.fingerprint(JointReference(a465, a), _TIMES) is not None


_AHEAD = r"""
import os, sys
import numpy as np
from forcectl.errors import ForcectlError
from forcectl.model.robot import load_robot
from forcectl.task import refcache
from forcectl.task.reference import CirclePath, JointReference

sys.path.insert(0, sys.argv[1])
from test_refcache import _same, _state

a465 = load_robot("a465_3dof")
path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
chunks = [15.0 + 0.007 * np.arange(40), 15.0 + 0.007 * np.arange(40, 80)]
calls = []
ahead = JointReference(a465, path)
assert refcache.solve_ahead(ahead, chunks, lambda: calls.append(os.getpid()))
assert calls == [os.getpid()] and len(refcache._CACHE) == 2 and not ahead._cache  # solved there, not here
for c in chunks:
    ahead.precompute(c)  # restored
stored = next(iter(refcache._CACHE.values()))
assert next(iter(ahead._cache.values()))[0] is next(iter(stored[0].values()))[0]
refcache.clear()
here = JointReference(a465, path)
for c in chunks:
    here.precompute(c)
assert _same(_state(ahead), _state(here)) and len(here._cache) == 80
refcache.clear()
far = CirclePath([0.626, 0.0, 0.535], 5.0, [0, 1, 0], [0, 0, 1], 15.0, 16.0)  # leaves the workspace
calls.clear()
assert not refcache.solve_ahead(JointReference(a465, far), chunks, lambda: calls.append(1))
assert calls == [1] and not refcache._CACHE
try:
    JointReference(a465, far).precompute(chunks[0])
except ForcectlError:
    print("ok")
"""


def test_solving_ahead_in_a_forked_child_stores_what_a_solve_here_gives():
    """refcache.solve_ahead: the child's solutions of two chunks, stored here, restore into a reference the
    very state that solving the chunks here gives (every sample, the warm start), while ``meanwhile`` ran
    here once; a chunk with an unreachable point gives False (nothing stored) and the solve here raises.
    In a fresh process (single-threaded, as a command is; the test session may hold other threads)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    if not hasattr(os, "fork") or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("no fork or a single core: solve_ahead only runs meanwhile()")
    here = Path(__file__).resolve().parent
    out = subprocess.run([sys.executable, "-c", _AHEAD, str(here)], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def test_solving_ahead_falls_back_to_meanwhile_alone_with_other_threads(a465):
    """With another Python thread running nothing is forked: meanwhile() runs, False, nothing stored."""
    import threading

    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        refcache.clear()
        calls = []
        assert not refcache.solve_ahead(JointReference(a465, path), [15.0 + 0.007 * np.arange(5)],
                                        lambda: calls.append(1))
        assert calls == [1] and not refcache._CACHE
    finally:
        stop.set()
        t.join()


def test_times_of_another_shape_with_the_same_bytes_are_not_served_from_the_cache(a465):
    """The key holds the shape of the sample times, not only their bytes: after the 1-D times were solved
    and cached, the same numbers as one row (1, N) — which a fresh reference refuses, one sample being a
    row of N times — are refused as well instead of being handed the cached solution."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 16.0)
    refcache.clear()
    row = _TIMES.reshape(1, -1)
    with pytest.raises(TypeError):
        JointReference(a465, path).precompute(row)  # fresh: not a list of sample times
    JointReference(a465, path).precompute(_TIMES)
    assert len(refcache._CACHE) == 1
    with pytest.raises(TypeError):
        JointReference(a465, path).precompute(row)
    refcache.clear()
