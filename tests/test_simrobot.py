"""The simulated robot (forcectl.hardware.simrobot): its checks on a command, its limits, its brake, its clock.

Every expected number is written here from the module docstring: the torque limit, then the rate limit
±rate·T against the command used over the previous interval (from the second command taken), a
rejected command is a missing one, ``max_misses`` consecutive misses engage the brake
τ_brake = g(q) + diag(H(q_b)) (ω_b² (q_b − q) − 2 ω_b q̇), ω_b = 2π·3 Hz, and the plant integrates
exactly the torque the robot reports it applied (checked against a plant of the same scenario stepped
here).
"""
from __future__ import annotations

import hashlib
import math
import time

import numpy as np
import pytest

from forcectl.hardware.interface import Status
from forcectl.hardware.simrobot import (
    BRAKE_OMEGA,
    DEFAULT_TORQUE_RATE_LIMIT,
    MAX_HOLD,
    SimRobotInterface,
    SimulatedRobot,
    check_max_misses,
    scenario_digest,
)
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build

T = 0.007
LIM = np.array([39.5, 66.08, 39.5])  # the A465 robot file's torque limits
RATE = 10000.0  # its torque-rate limits (N·m/s)


@pytest.fixture(scope="module")
def sc():
    return load_scenario("a465-paper", ["timing.t_end=15.05"])


def test_the_constants():
    assert BRAKE_OMEGA == 2 * math.pi * 3.0 and MAX_HOLD == 0.1 and DEFAULT_TORQUE_RATE_LIMIT == 1000.0


def test_max_misses_is_bounded_by_the_held_torque_time():
    check_max_misses(14, T)  # 98 ms
    check_max_misses(10, 0.01)  # 100 ms: at the bound
    check_max_misses(1, 0.1)
    check_max_misses(20, 0.01, max_hold=0.2)
    with pytest.raises(ValueError) as e:
        check_max_misses(15, T)
    assert str(e.value) == ("max_misses = 15 at T = 7 ms holds a torque for up to 105 ms without a valid command, "
                            "more than the bound of 100 ms: use at most 14 (or raise max_hold)")
    with pytest.raises(ValueError, match="use at most 10 "):  # 100 ms / 10 ms: exactly 10, not 9
        check_max_misses(11, 0.01)
    with pytest.raises(ValueError, match="use at most 1 "):
        check_max_misses(2, 0.07)
    with pytest.raises(ValueError, match="use at most 1 "):
        check_max_misses(1, 0.2)  # even one miss holds too long: the advice is still 1
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError) as e:
            check_max_misses(bad, T)
        assert str(e.value) == f"max_misses must be an integer >= 1 (got {bad})"


def test_the_digest_is_the_sha256_of_the_scenario_text(sc):
    assert scenario_digest(sc) == hashlib.sha256(sc.to_yaml().encode()).hexdigest()[:16]


def test_the_robot_states_itself_and_its_limits(sc):
    r = SimulatedRobot(sc)
    assert r.deadline == 0.0035 and r.n == 3 and r.m == 1 and r.k == 0 and r.t == 15.0
    assert np.array_equal(r.torque_limit, LIM) and np.array_equal(r.torque_rate_limit, [RATE] * 3)
    i = r.info
    assert (i.n, i.m, i.T, i.t_start, i.deadline, i.lockstep, i.max_misses, i.safe_mode, i.scenario_digest) == \
        (3, 1, T, 15.0, 0.0035, False, 5, "brake: zero-velocity hold", scenario_digest(sc))
    assert i.name == "simulated rigid (a465-paper)"
    r = SimulatedRobot(sc, deadline=0.001, max_misses=3, lockstep=True, torque_limit=7.0, torque_rate_limit=[1, 2, 3])
    assert r.info.lockstep and r.info.deadline == 0.001 and r.info.max_misses == 3
    assert r.torque_limit.tolist() == [7.0] * 3 and r.torque_rate_limit.tolist() == [1.0, 2.0, 3.0]
    for d in (0.0, T, -1e-3):
        with pytest.raises(ValueError) as e:
            SimulatedRobot(sc, deadline=d)
        assert str(e.value) == f"deadline must lie in (0, T = 0.007 s) (got {d:g})"
    with pytest.raises(ValueError) as e:
        SimulatedRobot(sc, torque_limit=[1.0, 2.0])
    assert str(e.value) == "torque_limit has 2 entries, the robot has 3 joints"
    with pytest.raises(ValueError) as e:
        SimulatedRobot(sc, torque_rate_limit=[1.0, 0.0, 1.0])
    assert str(e.value).startswith("torque_rate_limit: torque_rate_limit = [1.0, 0.0, 1.0] must be finite and > 0 "
                                   "on every joint (a robot without torque limits cannot be served; give them in the "
                                   "robot file or as torque_rate_limit)")
    with pytest.raises(ValueError, match=r"^torque_limit: torque_limit = \[-1.0, -1.0, -1.0\]"):
        SimulatedRobot(sc, torque_limit=-1.0)


def test_a_robot_file_without_limits_is_named_and_without_rate_limits_gets_libfrankas(sc, monkeypatch):
    import copy

    import forcectl.sim.experiment as E

    limits = {}

    def build_with(s):
        e = build(s)
        e.plant_robot = copy.copy(e.plant_robot)
        for key, v in limits.items():
            setattr(e.plant_robot, key, v)
        return e

    monkeypatch.setattr(E, "build", build_with)
    limits["torque_rate_limits"] = np.full(3, np.inf)
    assert SimulatedRobot(sc).torque_rate_limit.tolist() == [1000.0] * 3
    limits["torque_rate_limits"] = None
    assert SimulatedRobot(sc).torque_rate_limit.tolist() == [1000.0] * 3
    limits["torque_rate_limits"] = np.array([5.0, np.inf, 7.0])
    assert SimulatedRobot(sc).torque_rate_limit.tolist() == [5.0, 1000.0, 7.0]
    limits["torque_limits"] = np.array([1.0, np.inf, 1.0])
    with pytest.raises(ValueError) as e:
        SimulatedRobot(sc)
    assert str(e.value) == ("torque_limit: the robot file's torque_limits = [1.0, inf, 1.0] must be finite and > 0 "
                            "on every joint (a robot without torque limits cannot be served; give them in the robot "
                            "file or as torque_limit)")
    assert SimulatedRobot(sc, torque_limit=2.0).torque_limit.tolist() == [2.0] * 3  # given: the file's not used


def test_limits_clip_first_the_torque_then_the_rate_from_the_second_command(sc):
    r = SimulatedRobot(sc)
    tau0 = r._tau_cmd.copy()
    step = RATE * T  # 70 N·m per sample
    first = np.array([100.0, -100.0, 20.0])
    assert np.array_equal(r.limit(first), [39.5, -66.08, 20.0])  # no previous command: the torque limit only
    r.apply(first)
    assert np.array_equal(r._tau_cmd, [39.5, -66.08, 20.0]) and r._status_prev == Status.CMD_APPLIED | Status.SATURATED
    assert r.limited_total == 1 and r.applied_total == 1 and not np.array_equal(tau0, r._tau_cmd)
    m = r.measure()
    assert np.array_equal(m.tau_applied_prev, [39.5, -66.08, 20.0]) and np.array_equal(m.tau_cmd_prev, first)
    prev = r._tau_cmd.copy()
    small = prev + np.array([-1.0, 2.0, 3.0])
    assert np.array_equal(r.limit(small), small)
    r.apply(small)
    assert r._status_prev == Status.CMD_APPLIED and r.limited_total == 1
    r2 = SimulatedRobot(sc)
    r2.apply(np.array([100.0, 0.0, 0.0]))
    r2.apply(np.array([100.0, 0.0, 0.0]))
    assert r2.limited_total == 2 and r2.applied_total == 2
    lo = np.array([-39.5, 66.08, -39.5])  # within the torque limit, 78 / 130.16 / 62.5 N·m away
    got = r.limit(lo)
    assert np.allclose(got, [small[0] - step, small[1] + step, lo[2]], rtol=0, atol=1e-12)
    assert got[2] == lo[2] and abs(small[2] - lo[2]) < step  # 62.5 N·m: inside the rate limit
    # exactly one step away is not clipped, just past it is
    edge = small + np.array([-step, step, 0.0])
    assert np.all(np.abs(edge) < LIM) and np.array_equal(r.limit(edge), edge)
    past = small + np.array([-step - 1e-6, step + 1e-6, 0.0])
    assert np.array_equal(r.limit(past), edge)


def test_a_rejected_command_is_a_miss_and_misses_engage_the_brake(sc):
    r = SimulatedRobot(sc, max_misses=3)
    r.apply(np.array([1.0, 2.0, 3.0]))
    for bad in (np.array([np.nan, 0.0, 0.0]), np.array([1.0, 2.0]), np.array([np.inf, 0.0, 0.0])):
        r.apply(bad)
        assert r._status_prev & Status.CMD_REJECTED and r._status_prev & Status.CMD_HELD
        if not r.safe_mode:
            assert np.array_equal(r._tau_cmd, [1.0, 2.0, 3.0])  # held
    assert r.rejected_total == 3 and r.late_total == 3 and r.safe_mode
    assert r.safe_reason == "3 consecutive commands late or missing (deadline 3.5 ms after each measurement)"
    assert r.safe_since == 15.0 + 3 * T
    assert np.all(np.isfinite(r._tau_cmd)) and np.all(np.abs(r._tau_cmd) <= LIM)  # the brake's first torque
    r = SimulatedRobot(sc, max_misses=2)
    r.apply(None)
    assert r.consecutive_misses == 1 and not r.safe_mode and r._status_prev == Status.CMD_HELD
    r.apply(np.array([0.5, 0.5, 0.5]))  # a good command resets the count
    assert r.consecutive_misses == 0 and r.late_total == 1 and r.applied_total == 1
    r.apply(None)
    assert not r.safe_mode
    r.apply(None)
    assert r.safe_mode and r.consecutive_misses == 2 and r.late_total == 3


def test_the_brake_is_the_zero_velocity_hold_of_the_docstring(sc):
    r = SimulatedRobot(sc)
    for k in range(5):  # move: a torque away from the start
        r.apply(r._tau_cmd + np.array([2.0, -3.0, 1.0]))
    speed = float(np.max(np.abs(r.plant.truth().qdot)))
    assert 1e-3 < speed < 0.5 and not r.at_rest() and r.at_rest(tol=2 * speed)  # at rest: |q̇| < 1e-3 rad/s
    r.engage_safe_mode("first")
    qb = r.plant.truth().q.copy()
    r.engage_safe_mode("second")  # the first reason and pose are kept
    assert r.safe_reason == "first" and r.safe_since == 15.0 + 5 * T
    for _ in range(4):
        tr = r.plant.truth()
        q, qd = tr.q, tr.qdot
        w = 2 * math.pi * 3.0
        want = r.robot.gravity(q) + np.diag(r.robot.inertia(qb)) * (w * w * (qb - q) - 2 * w * qd)
        assert np.allclose(r.brake_torque(), want, rtol=1e-12, atol=1e-12)
        prev = r._tau_cmd.copy()
        r.apply(np.array([30.0, 30.0, 30.0]))  # ignored in safe mode
        expect = np.clip(np.clip(want, -LIM, LIM), prev - RATE * T, prev + RATE * T)
        assert np.allclose(r._tau_cmd, expect, rtol=0, atol=1e-9) and np.array_equal(r._tau_applied, r._tau_cmd)
        assert np.allclose(r._tau_req, want, atol=1e-9)
        assert r.measure().status & Status.SAFE_MODE
    assert r.applied_total == 5 and r.late_total == 0


def test_the_plant_integrates_the_applied_torque_and_a_sample_is_measured_once(sc):
    r = SimulatedRobot(sc, lockstep=True)
    twin = build(sc).plant
    m0 = r.measure()
    assert r.measure() is m0 and m0.seq == 0 and m0.t == 15.0 and m0.status == Status.LOCKSTEP
    assert np.array_equal(m0.q, twin.truth().q) and m0.late_total == 0
    m0.truth.q[0] = 99.0  # the measurement's truth is a copy
    assert r.plant.truth().q[0] != 99.0
    taus = [np.array([1.0, -6.0, -8.0]), None, np.array([200.0, -6.0, -8.0])]
    for k, tau in enumerate(taus):
        prev = r._tau_cmd.copy()
        r.apply(tau)
        if tau is None:
            applied = prev
        elif k == 0:
            applied = np.clip(tau, -LIM, LIM)
        else:
            applied = np.clip(np.clip(tau, -LIM, LIM), prev - RATE * T, prev + RATE * T)
        twin.step(applied, T)
        m = r.measure()
        assert m.seq == k + 1 and m.t == 15.0 + (k + 1) * T
        assert np.array_equal(m.truth.q, twin.truth().q) and np.array_equal(m.tau_applied_prev, applied)
        assert np.array_equal(m.q, twin.measure().q)
    assert m.late_total == 1 and m.status == Status.LOCKSTEP | Status.CMD_APPLIED | Status.SATURATED
    assert not r.at_rest(tol=1e-12) and r.at_rest(tol=1e9)


def test_the_in_process_adapter_lockstep_and_real_time(sc):
    a = SimRobotInterface(sc, realtime=False)
    info = a.connect()
    assert info.lockstep and info is a.robot.info
    m = a.read(1.0)
    assert m.seq == 0 and math.isfinite(m.t_receive)
    a.write(1, np.zeros(3))  # not the published sample: dropped
    assert a.late_arrivals == 1 and a.robot.k == 0
    a.write(0, np.array([1.0, 2.0, 3.0]))
    assert a.robot.k == 1 and np.array_equal(a.robot._tau_cmd, [1.0, 2.0, 3.0])
    a.write(1, np.zeros(3))  # no measurement published for it yet
    assert a.late_arrivals == 2 and a.robot.k == 1
    assert a.read(1.0).seq == 1 and a.read(1.0).seq == 2  # an unanswered sample is a miss
    assert a.robot.late_total == 1 and a.robot._status_prev & Status.CMD_HELD
    a.brake("operator")
    assert a.robot.safe_reason == "operator"
    a.close()
    assert a.robot.safe_reason == "operator"
    b = SimRobotInterface(sc, realtime=True)
    b.close()
    assert b.robot.safe_reason == "session closed by the client"
    # real time: a sample not yet due is not returned by a read that may not wait, and that read returns at once
    d = SimRobotInterface(sc, realtime=True)
    assert d.read(1.0).seq == 0
    d.write(0, d.robot._tau_cmd.copy())
    if time.monotonic() < d._tick(0) + 0.0035:  # written before its deadline: applied, not held
        assert d.robot._status_prev & Status.CMD_APPLIED and d.robot.late_total == 0
    if d._tick(1) - time.monotonic() > 0.002:
        t0 = time.monotonic()
        assert d.read(0.0) is None and time.monotonic() - t0 < 0.5
    # the robot's clock runs; a command after the deadline is held, a sample not yet due is awaited
    c = SimRobotInterface(sc, realtime=True, max_misses=14)
    m = c.read(1.0)
    assert m.seq == 0
    time.sleep(0.0035 + 0.002)
    c.write(0, np.array([1.0, 2.0, 3.0]))
    assert c.robot._status_prev & Status.CMD_HELD and c.robot.late_total == 1
    m = c.read(1.0)
    assert m.seq >= 1 and time.monotonic() >= c._w0 + m.seq * T  # not before its time
    time.sleep(0.03)
    m2 = c.read(1.0)  # every sample whose deadline passed was integrated, held (the unanswered m too)
    assert m2.seq >= m.seq + 4
    if not c.robot.safe_mode:
        assert c.robot.late_total == m2.seq  # every sample before it: command 0 came late, none after
    c.write(m2.seq, c.robot._tau_cmd.copy())
    wait = c._tick(c.robot.k) - time.monotonic()
    if wait > 0.002:  # the next sample is not due: a read that may not wait returns nothing, at once
        t0 = time.monotonic()
        assert c.read(0.0) is None and time.monotonic() - t0 < 0.5


def test_with_sensor_models_a_measurement_is_what_the_offline_loop_measures():
    """The testbed scenario (quantised encoders, a noisy 3-axis force sensor, saturating actuators): each
    measurement is the sensors' output on the plant at t_k, as the offline loop computes it with a twin
    built here, and the truth is a complete float copy of the plant's state."""
    sc = load_scenario("a465-testbed", ["timing.t_end=15.05"])
    r = SimulatedRobot(sc)
    twin = build(sc)
    T_ = float(sc.timing.T)
    tau = np.array([0.5, -3.0, 2.0])
    for k in range(3):
        t = 15.0 + k * T_
        truth = twin.plant.truth()
        meas = twin.sensors.measure(t, twin.plant.measure(), truth)
        m = r.measure()
        assert np.array_equal(m.q, meas.q) and np.array_equal(m.force, meas.force)
        assert np.array_equal(m.force_vector, twin.sensors.force.last_force) and np.all(np.isfinite(m.force_vector))
        for name in ("q", "qdot", "lam", "phi", "x", "force"):
            got = getattr(m.truth, name)
            assert got.dtype == np.float64 and np.array_equal(got, getattr(truth, name)), name
            assert got is not getattr(truth, name)
        assert m.truth.t == truth.t and m.truth.extra == truth.extra and m.truth.extra is not truth.extra
        cmd = r.limit(tau) if k else np.clip(tau, -LIM, LIM)
        r.apply(tau)
        twin.plant.step(twin.sensors.actuate(t, cmd), T_)


def test_the_in_process_adapter_passes_its_options_to_the_robot(sc):
    a = SimRobotInterface(sc)
    assert a.realtime and a.robot.max_misses == 5 and a.robot.deadline == T / 2 and not a.robot.lockstep
    b = SimRobotInterface(sc, realtime=False, deadline=0.001, max_misses=2, torque_limit=5.0)
    assert (b.robot.deadline, b.robot.max_misses, b.robot.torque_limit.tolist()) == (0.001, 2, [5.0] * 3)
    assert b.robot.lockstep and b._w0 is None and not b._pending and b.late_arrivals == 0


def test_the_first_command_is_not_rated_but_a_brake_before_any_command_is():
    sc = load_scenario("a465-paper", ["timing.t_end=15.05"])
    r = SimulatedRobot(sc)
    tau0 = r._tau_cmd.copy()  # gravity at the start: (0, −5.6, −7.97) N·m
    first = np.array([100.0, 100.0, 20.0])  # joint 2: 66.08 − (−5.6) = 71.7 N·m > one rate step of 70
    assert np.array_equal(r.limit(first), [39.5, 66.08, 20.0])
    r = SimulatedRobot(sc)
    r.engage_safe_mode("at once")
    r.apply(None)
    assert np.all(np.abs(r._tau_cmd - tau0) <= RATE * T + 1e-9)
