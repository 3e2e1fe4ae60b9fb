"""The deploy loop (forcectl.hardware.deploy) against a scripted in-process robot, sample by sample.

The robot is the in-process simulated robot in lockstep, with one fault scripted at a chosen sample
(a measurement lost, one that arrives late behind the next, a robot that falls silent, one that
reports its safe mode or only says it braked, a robot of another shape) and receive times written
by the test. Each run has 11 samples (≈ 0.1 s). What is checked is stated in the module docstring of
deploy: a run without faults is the offline simulation sample for sample; a lost sample has no row
and no command, and the run names it (exit 6); a silent robot is lost after
max(max_misses·T, 0.25 s) and braked (exit 4); the brake is asked for before the link is closed;
the lateness is t_send − (min_j (r_j − jT) + kT + deadline) over the last 8 arrivals r_j, j ≥ 1.
"""
from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest

from forcectl.errors import ScenarioError
from forcectl.hardware.deploy import EXIT_STATUS, FLUSH_ROWS, TIMING_COLUMNS, Stall, deploy
from forcectl.hardware.simrobot import SimRobotInterface
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import run

T = 0.007
N = 11
SETS = ["timing.t_end=15.07"]  # samples 0..10


@pytest.fixture(scope="module")
def sc():
    return load_scenario("a465-paper", SETS)


@pytest.fixture(scope="module")
def offline(sc):
    return run(scenario=sc, figures=False)


class Scripted(SimRobotInterface):
    """The lockstep simulated robot with scripted faults; records every call in order."""

    def __init__(self, sc, *, lose=(), late=(), silent_from=None, safe_at=None, said_at=None, info=None,
                 jitter=None) -> None:
        super().__init__(sc, realtime=False)
        self.lose, self.late, self.silent_from, self.safe_at, self.said_at = set(lose), set(late), silent_from, \
            safe_at, said_at
        self.override = info
        self.jitter = jitter
        self.calls: list[tuple] = []
        self.safe_reason = None
        self.r0 = 1000.0

    def connect(self):
        self.calls.append(("connect",))
        return self.override or self.robot.info

    def stamp(self, seq: int) -> float:
        return self.r0 + seq * T + (self.jitter[seq] if self.jitter is not None and seq < len(self.jitter) else 0.0)

    def read(self, timeout):
        self.calls.append(("read", timeout))
        r = self.robot
        if self._pending:
            r.apply(None)
            self._pending = False
        k = r.k
        if self.silent_from is not None and k >= self.silent_from:
            return None
        if self.said_at is not None and k >= self.said_at:
            self.safe_reason = "over-temperature (SAFE)"
            return None
        if k == self.safe_at:
            r.engage_safe_mode("joint 2 over-temperature")
        skipped = []
        if k in self.lose or k in self.late:
            early = r.measure()
            early.t_receive = self.stamp(k + 1)  # it came together with the next one
            r.apply(None)  # its command never came: the robot held
            skipped = [early] if k in self.late else []
        m = r.measure()
        m.t_receive = self.stamp(m.seq)
        m.skipped = skipped
        self._pending = True
        return m

    def write(self, seq, tau):
        self.calls.append(("write", seq))
        super().write(seq, tau)

    def brake(self, reason):
        self.calls.append(("brake", reason))
        super().brake(reason)

    def close(self):
        self.calls.append(("close",))
        super().close()


def _run(sc, robot, **kw):
    stream = io.StringIO()
    res = deploy(scenario=sc, robot=robot, figures=False, stream=stream, **kw)
    return res, stream.getvalue()


def test_the_exit_statuses_and_columns():
    assert EXIT_STATUS == {"ok": 0, "diverged": 1, "safety_trip": 4, "robot_safe_mode": 4, "robot_lost": 4,
                           "internal_error": 5, "lost_samples": 6, "interrupted": 130, "terminated": 143}
    assert TIMING_COLUMNS == ["k", "t", "received", "t_receive", "t_compute_start", "compute", "t_send", "lateness",
                              "missed", "robot_applied", "robot_late_total"]
    assert FLUSH_ROWS == 16


def test_a_run_without_faults_is_the_offline_simulation(sc, offline, tmp_path):
    robot = Scripted(sc)
    res, err = _run(sc, robot, out=tmp_path / "run")
    assert err == "" and res.meta["status"] == "ok" and res.meta["exit_status"] == 0
    for name, col in offline.signals.items():
        assert np.array_equal(res.signals[name], col, equal_nan=True), name
    assert np.array_equal(res.t, offline.t) and len(res.t) == N
    tim = res.timing
    assert np.array_equal(tim["k"], np.arange(N)) and np.allclose(tim["t"], 15.0 + T * np.arange(N), atol=1e-12)
    assert np.array_equal(tim["received"], np.ones(N)) and np.array_equal(tim["robot_applied"], np.ones(N))
    assert np.array_equal(tim["missed"], np.zeros(N)) and np.array_equal(tim["robot_late_total"], np.zeros(N))
    assert np.array_equal(np.column_stack([tim[f"tau_sent{i}"] for i in (1, 2, 3)]), offline.signals["tau"])
    assert np.all(np.isnan(tim["lateness"]))  # lockstep: no deadline
    assert np.all(tim["compute"] >= 0) and np.all(tim["t_send"] >= tim["t_compute_start"])
    assert [c for c in robot.calls if c[0] != "read"] == [("connect",)] + [("write", k) for k in range(N)] + \
        [("close",)]
    reads = [c[1] for c in robot.calls if c[0] == "read"]
    # the first is asked for in 0.1 s slices; lockstep waits 5 s; then the report of the last command
    assert reads[0] == 0.1 and reads[1:N] == [5.0] * (N - 1) and len(reads) == N + 1 and 4.0 < reads[N] <= 5.0
    s = res.metrics["timing"]
    assert (s["samples"], s["deadline_misses"], s["lost_measurements"], s["robot_applied"], s["first_robot_miss_t"],
            s["robot_late_total"]) == (N, 0, 0, N, None, 0)
    d = res.meta["deploy"]
    assert d["robot"] == "Scripted" and d["lockstep"] is True and d["same_scenario"] is True
    assert d["truth"] == "the simulator's truth sent by the robot" and d["exit_status"] == 0 and d["stop"] == ""
    assert d["lost_samples"] == [] and d["link"] == {} and d["realtime_gc_frozen"] is False
    assert d["robot_info"]["n"] == 3 and d["robot_info"]["deadline"] == 0.0035
    assert res.meta["t_end"] == 15.07 and res.meta["status"] == "ok"
    tm = np.genfromtxt(tmp_path / "run" / "timing.csv", delimiter=",", names=True)
    assert len(tm) == N and list(tm.dtype.names) == TIMING_COLUMNS + ["tau_sent1", "tau_sent2", "tau_sent3"]
    assert np.array_equal(np.column_stack([tm[f"tau_sent{i}"] for i in (1, 2, 3)]), offline.signals["tau"])
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["meta"]["status"] == "ok"
    assert (tmp_path / "run" / "scenario.yaml").read_text() == sc.to_yaml()


def test_a_lost_measurement_has_no_row_no_command_and_is_named(sc):
    robot = Scripted(sc, lose={4})
    res, err = _run(sc, robot)
    assert res.meta["status"] == "lost_samples" and res.meta["exit_status"] == 6
    detail = ("ran to the end, but 1 of 11 samples have no measurement (lost on the way; their commands were not "
              "sent, the robot held): t = 15.0280 s")
    assert err == f"forcectl deploy: {detail}\n" and res.meta["deploy"]["stop"] == detail
    assert res.meta["deploy"]["lost_samples"] == [pytest.approx(15.028)] and res.meta["t_end"] == 15.07
    tim = res.timing
    assert tim["received"].tolist() == [1.0] * 4 + [0.0] + [1.0] * 6
    assert np.isnan(tim["tau_sent1"][4]) and np.all(np.isfinite(np.delete(tim["tau_sent1"], 4)))
    assert ("write", 4) not in robot.calls and len(res.t) == N - 1 and 15.028 not in np.round(res.t, 6)
    assert tim["robot_applied"][4] == 0.0 and tim["missed"][4] == 1.0 and tim["robot_late_total"][4] == 1
    assert np.isnan(tim["robot_applied"][3]) and np.isnan(tim["missed"][3])  # its report was measurement 4, lost
    s = res.metrics["timing"]
    assert (s["lost_measurements"], s["deadline_misses"], s["robot_held"], s["robot_applied"]) == (1, 1, 1, N - 2)
    assert s["first_robot_miss_t"] == pytest.approx(15.028)
    ev = [e for e in res.events if e["kind"] == "lost_samples"]
    assert len(ev) == 1 and ev[0]["t"] == pytest.approx(15.028) and ev[0]["detail"] == detail


def test_a_late_measurement_is_logged_its_command_is_not_sent(sc, offline):
    robot = Scripted(sc, late={4})
    res, err = _run(sc, robot)
    assert res.meta["status"] == "ok" and err == ""
    assert len(res.t) == N and res.timing["received"].tolist() == [1.0] * N
    assert ("write", 4) not in robot.calls and np.isnan(res.timing["tau_sent1"][4])
    # up to sample 4 the controller saw what it sees offline; the command of 4 was computed, never sent: the
    # log's tau is what the robot reports it applied over [t_4, t_5), the held command of 3
    assert np.array_equal(res.signals["tau"][:4], offline.signals["tau"][:4])
    assert np.array_equal(res.signals["tau"][4], offline.signals["tau"][3])
    assert np.array_equal(res.signals["q"][:5], offline.signals["q"][:5])
    assert res.timing["t_receive"][4] == res.timing["t_receive"][5]  # it came with sample 5
    assert res.metrics["timing"]["deadline_misses"] == 1 and res.metrics["timing"]["lost_measurements"] == 0


def test_a_silent_robot_is_lost_after_its_timeout_and_braked_before_closing(sc):
    robot = Scripted(sc, silent_from=6, info=dataclasses.replace(Scripted(sc).robot.info, lockstep=False))
    res, err = _run(sc, robot)
    detail = "no measurement from the robot for 0.25 s (expected sample t = 15.0420 s)"
    assert res.meta["status"] == "robot_lost" and res.meta["exit_status"] == 4
    assert err == f"forcectl deploy: stopped: {detail}\n"
    assert robot.calls[-2:] == [("brake", detail), ("close",)]
    assert [c[1] for c in robot.calls if c[0] == "read"][1:] == [0.25] * 6  # max(5 · 7 ms, 0.25 s)
    assert len(res.t) == 6 and res.meta["t_end"] == pytest.approx(15.035)
    assert [e["kind"] for e in res.events] == ["robot_lost"] and res.events[0]["t"] == pytest.approx(15.042)
    # a robot that holds for longer is waited for longer; an explicit timeout is used as given
    slow = dataclasses.replace(robot.robot.info, lockstep=False, max_misses=100)
    robot = Scripted(sc, silent_from=3, info=slow)
    res, _ = _run(sc, robot)
    assert [c[1] for c in robot.calls if c[0] == "read"][-1] == pytest.approx(0.7)
    robot = Scripted(sc, silent_from=3, info=slow)
    res, _ = _run(sc, robot, lost_timeout=0.125)
    assert [c[1] for c in robot.calls if c[0] == "read"][-1] == 0.125
    assert res.meta["deploy"]["stop"] == "no measurement from the robot for 0.125 s (expected sample t = 15.0210 s)"


def test_no_first_measurement_is_its_own_message(sc):
    robot = Scripted(sc, silent_from=0, info=dataclasses.replace(Scripted(sc).robot.info, lockstep=True))
    robot.robot.info  # noqa: B018
    import forcectl.hardware.deploy as D

    res, err = None, None
    orig = D.time.monotonic
    clock = [orig()]

    def fast():  # the 5 s of the first wait pass in the calls of the test
        clock[0] += 0.1
        return clock[0]

    D.time.monotonic = fast
    try:
        res, err = _run(sc, robot)
    finally:
        D.time.monotonic = orig
    assert res.meta["status"] == "robot_lost" and res.meta["deploy"]["stop"] == "no first measurement from the robot"
    reads = [c[1] for c in robot.calls if c[0] == "read"]
    assert reads and all(0 < r <= 0.1 for r in reads) and len(res.t) == 0


def test_a_robot_in_safe_mode_stops_the_run_with_its_reason(sc):
    robot = Scripted(sc, safe_at=5)
    res, err = _run(sc, robot)
    assert res.meta["status"] == "robot_safe_mode" and res.meta["exit_status"] == 4
    assert res.meta["deploy"]["stop"] == "joint 2 over-temperature" and ("write", 5) not in robot.calls
    assert robot.calls[-2:] == [("brake", "joint 2 over-temperature"), ("close",)]
    assert res.events[-1] == {"t": pytest.approx(15.035), "kind": "robot_safe_mode",
                              "detail": "joint 2 over-temperature"}
    robot = Scripted(sc, said_at=3)
    res, err = _run(sc, robot)
    assert res.meta["status"] == "robot_safe_mode" and res.meta["deploy"]["stop"] == "over-temperature (SAFE)"
    assert err == "forcectl deploy: stopped: over-temperature (SAFE)\n" and len(res.t) == 3


def test_an_error_in_the_loop_brakes_first_writes_and_propagates(sc, tmp_path):
    robot = Scripted(sc)

    def boom(k):
        if k == 3:
            raise RuntimeError("bug")

    with pytest.raises(RuntimeError, match="^bug$"):
        deploy(scenario=sc, robot=robot, figures=False, on_cycle=boom, out=tmp_path / "e", stream=io.StringIO())
    assert robot.calls[-2:] == [("brake", "internal error: RuntimeError: bug"), ("close",)]
    meta = json.loads((tmp_path / "e" / "metrics.json").read_text())["meta"]
    assert meta["status"] == "internal_error" and meta["exit_status"] == 5

    def interrupt(k):
        if k == 2:
            raise KeyboardInterrupt

    robot = Scripted(sc)
    res, err = _run(sc, robot, on_cycle=interrupt)
    assert res.meta["status"] == "interrupted" and res.meta["exit_status"] == 130
    assert robot.calls[-3][0] == "brake" and robot.calls[-1] == ("close",) and len(res.t) == 3
    assert robot.calls[-3:-1] == [("brake", "KeyboardInterrupt"), ("read", robot.calls[-2][1])]  # then its report


def test_a_robot_of_another_shape_is_refused_naming_every_difference(sc):
    info = Scripted(sc).robot.info
    bad = dataclasses.replace(info, n=2, m=3, T=0.008, t_start=14.0)
    robot = Scripted(sc, info=bad)
    with pytest.raises(ScenarioError) as e:
        deploy(scenario=sc, robot=robot, figures=False, stream=io.StringIO())
    assert e.value.problems == [
        ("robot.model", "the robot has 2 joints, the scenario's controller 3"),
        ("surface", "the robot reports 3 force channels, the scenario has 1 constraints"),
        ("timing.T", "the robot's sample time is 0.008 s, the scenario's 0.007 s"),
        ("timing.t_start", "the robot starts at 14 s, the scenario at 15 s")]
    assert robot.calls == [("connect",), ("close",)]
    ok = dataclasses.replace(info, T=0.007 * (1 + 1e-13), t_start=15.0 + 1e-10, scenario_digest="0" * 16)
    res, err = _run(sc, Scripted(sc, info=ok))
    assert res.meta["status"] == "ok" and res.meta["deploy"]["same_scenario"] is False
    assert err.startswith("warning: the robot simulates another scenario (digest 0000000000000000, this one ")
    res, err = _run(sc, Scripted(sc, info=dataclasses.replace(info, scenario_digest="")))
    assert err == "" and res.meta["deploy"]["same_scenario"] is True
    with pytest.raises(ScenarioError) as e:
        deploy(scenario=sc, robot=Scripted(sc), max_misses=15)
    assert e.value.problems[0][0] == "--max-misses" and "use at most 14" in e.value.problems[0][1]
    fs = load_scenario("a465-paper", [*SETS, "controller.type=full_state"])
    with pytest.raises(ScenarioError) as e:
        deploy(scenario=fs, robot=Scripted(sc))
    assert e.value.problems == [("controller.type", "full_state needs the true joint velocity (a tachometer); a "
                                                    "robot interface gives encoders and the force sensor only")]


def test_lateness_is_measured_from_the_earliest_of_the_last_8_arrivals(sc):
    jitter = [0.0, 4e-4, 1e-4, 5e-4, 3e-4, 2e-4, 6e-4, 7e-4, 8e-4, 9e-4, 5e-4, 5e-4]
    info = dataclasses.replace(Scripted(sc).robot.info, lockstep=False)
    robot = Scripted(sc, info=info, jitter=jitter)
    res, _ = _run(sc, robot)
    tim = res.timing
    r, ts = tim["t_receive"], tim["t_send"]
    assert np.isnan(tim["lateness"][0])  # sample 0 comes before the robot's clock starts
    for k in range(1, N):
        anchor = min(r[j] - j * T for j in range(max(1, k - 7), k + 1))
        assert tim["lateness"][k] == pytest.approx(ts[k] - (anchor + k * T + 0.0035), abs=1e-9), k
    # the anchor at k = 10 is r_3 .. r_10: the early r_2 (jitter 1e-4) has left the window
    assert min(r[j] - j * T for j in range(3, 11)) == pytest.approx(r[5] - 5 * T, abs=1e-12)
    s = res.metrics["timing"]
    assert s["client_late"] == int(np.sum(tim["lateness"][1:] > 0))
    d = np.diff(r) - T
    assert s["jitter_max_abs"] == pytest.approx(np.max(np.abs(d)), abs=1e-12)


def test_a_stall_sleeps_in_the_update_of_its_sample_only(sc):
    robot = Scripted(sc)
    res, _ = _run(sc, robot, stall=Stall(at=15.021, sleep=0.05))
    c = res.timing["compute"]
    assert c[3] >= 0.05 and np.all(np.delete(c, 3) < 0.05)


def test_sigint_and_sigterm_brake_and_stop_and_the_handlers_are_restored(sc):
    import os
    import signal

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    for sig, status, code in ((signal.SIGINT, "interrupted", 130), (signal.SIGTERM, "terminated", 143)):
        robot = Scripted(sc)
        res, err = _run(sc, robot, on_cycle=lambda k, s=sig: os.kill(os.getpid(), s) if k == 3 else None)
        name = signal.Signals(sig).name
        assert res.meta["status"] == status and res.meta["exit_status"] == code
        assert res.meta["deploy"]["stop"] == f"signal {name}" and err == f"forcectl deploy: stopped: signal {name}\n"
        assert ("brake", f"signal {name}") in robot.calls and ("write", 4) not in robot.calls and len(res.t) == 4
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_without_truth_the_log_holds_the_measurements_and_the_models_contact(sc):
    class NoTruth(Scripted):
        def read(self, timeout):
            m = super().read(timeout)
            if m is not None:
                m.truth = None
            return m

    res, _ = _run(sc, NoTruth(sc))
    assert res.meta["status"] == "ok"
    assert res.meta["deploy"]["truth"] == ("measurements (the robot sends no truth): q = encoders, qdot = the "
                                           "controller's estimate, lambda = force sensor, x and phi from q by the "
                                           "controller's model")
    from forcectl.sim.experiment import build

    exp = build(sc)
    robot, surface = exp.controller_robot, exp.controller.constraint.surface
    s = res.signals
    assert np.array_equal(s["q"], s["q_meas"]) and np.array_equal(s["lambda"], s["lambda_meas"])
    assert np.array_equal(s["qdot"], s["qdot_o"])  # the controller's estimate
    for k in range(N):
        x = np.asarray(robot.contact_point(s["q_meas"][k]), float)
        assert np.allclose(s["x"][k], x, rtol=0, atol=1e-15)
        assert np.allclose(s["phi"][k], np.asarray(surface.value(x), float).reshape(-1), rtol=0, atol=1e-15)


def test_the_robot_named_by_a_string_is_built_with_the_options():
    from forcectl.hardware.deploy import _make_robot
    from forcectl.hardware.udp_client import UdpRobotClient

    sc_ = load_scenario("a465-paper", SETS)
    a = _make_robot("sim", sc_, lockstep=True, deadline=0.002, max_misses=3)
    assert isinstance(a, SimRobotInterface) and not a.realtime and a.robot.deadline == 0.002
    assert a.robot.max_misses == 3 and a.robot.lockstep
    b = _make_robot("sim", sc_, lockstep=False, deadline=None, max_misses=5)
    assert b.realtime and b.robot.deadline == 0.0035 and not b.robot.lockstep
    u = _make_robot("udp://127.0.0.1:9", sc_, lockstep=False, deadline=None, max_misses=5)
    assert isinstance(u, UdpRobotClient) and u.addr == ("127.0.0.1", 9)
    u.sock.close()
    assert _make_robot(a, sc_, lockstep=False, deadline=None, max_misses=5) is a
    fr = load_scenario("fr3-table")
    from forcectl.hardware.franka import FrankaRobot

    f = _make_robot("franka://10.0.0.2?tare=0", fr, lockstep=False, deadline=None, max_misses=5)
    assert isinstance(f, FrankaRobot)


def test_stall_parse_messages():
    assert Stall.parse("15.2:0.05") == Stall(15.2, 0.05) and Stall.parse("-1:0") == Stall(-1.0, 0.0)
    for bad in ("15.2", "a:b", "1:2:3", ""):
        with pytest.raises(ScenarioError) as e:
            Stall.parse(bad)
        assert e.value.problems == [("--stall", f"expected T_AT:SECONDS, e.g. 15.2:0.05 (got {bad!r})")]
    for bad in ("nan:1", "1:-1", "1:inf", "inf:1", "1:nan"):
        with pytest.raises(ScenarioError) as e:
            Stall.parse(bad)
        assert e.value.problems == [("--stall", f"need finite values, sleep >= 0 (got {bad!r})")]


def test_the_pseudo_truth_of_a_robot_without_truth_by_hand():
    """x = x(q_meas) of the model, φ = ψ(x), drift = the deepest penetration max(−φ, 0), 0 in free space."""
    from types import SimpleNamespace

    from forcectl.hardware.deploy import _pseudo_truth
    from forcectl.task.surfaces import PlaneSet

    class Robot:  # x(q) = q: the contact point is the joint vector
        def contact_point(self, q):
            return [int(v) for v in q] if all(float(v).is_integer() for v in q) else list(q)

    walls = PlaneSet([[1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 0, 0]])  # ψ = (x, y), free for x, y > 0
    meas = SimpleNamespace(t=15.5, q=np.array([-2.0, 3.0, 1.0]), force=np.array([4.0, 5.0]),
                           force_vector=np.array([6.0, 7.0, 8.0]))
    st = _pseudo_truth(meas, Robot(), [0.5, 0.25, 1], walls)
    assert st.t == 15.5 and st.q is meas.q and st.lam is meas.force and st.force is meas.force_vector
    assert st.x.dtype == np.float64 and st.x.tolist() == [-2.0, 3.0, 1.0]
    assert st.phi.shape == (2,) and st.phi.tolist() == [-2.0, 3.0] and st.extra == {"drift": 2.0}
    assert st.qdot.dtype == np.float64 and st.qdot.tolist() == [0.5, 0.25, 1.0]
    meas.q = np.array([1.0, 0.5, 0.0])  # in free space on both: no drift
    assert _pseudo_truth(meas, Robot(), np.zeros(3), walls).extra == {"drift": 0.0}
    from forcectl.task.surfaces import Plane

    st = _pseudo_truth(meas, Robot(), np.zeros(3), Plane([1, 0, 0], [1.25, 0, 0]))  # one wall: φ a 1-vector
    assert st.phi.shape == (1,) and st.phi.tolist() == [-0.25] and st.extra == {"drift": 0.25}
    st = _pseudo_truth(meas, Robot(), np.zeros(3), None)  # no surface: φ = 0 per force channel
    assert st.phi.tolist() == [0.0, 0.0] and st.extra == {"drift": 0.0}
    meas.force = np.zeros(0)  # free motion, no channel
    st = _pseudo_truth(meas, Robot(), np.zeros(3), None)
    assert st.phi.shape == (0,) and st.extra == {"drift": 0.0}


def test_a_lost_last_measurement_is_no_row_of_the_log(sc):
    robot = Scripted(sc, lose={N})  # measurement N (after the run's last sample) lost: N + 1 comes instead
    res, err = _run(sc, robot)
    assert res.meta["status"] == "ok" and err == "" and len(res.t) == N
    assert np.isnan(res.timing["robot_applied"][N - 1])  # its report was in the lost measurement


def test_a_divergence_is_recorded_with_its_quantity_and_value_and_the_last_report_is_read(sc):
    div = load_scenario("a465-paper", [*SETS, "limits.max_torque=5"])
    robot = Scripted(div)
    res, _ = _run(div, robot)
    assert res.meta["status"] == "diverged" and res.meta["exit_status"] == 1
    d = res.meta["divergence"]
    assert set(d) == {"time", "quantity", "value", "hint"} and d["value"] > 5
    assert res.meta["deploy"]["stop"] == f"diverged at t = {d['time']:.4f} s: {d['quantity']} = {d['value']:.4g}"
    i = robot.calls.index(next(c for c in robot.calls if c[0] == "brake"))
    assert robot.calls[i + 1][0] == "read" and robot.calls[-1] == ("close",)  # the robot's report after the brake


def test_a_torque_rule_trips_at_the_first_command_past_its_limit_and_the_brake_goes_instead(sc, offline):
    """safety.torque_limit (8, 8, 8) N·m: the commands are the offline run's until the first sample k* with
    max_i |τ_k,i| > 8 (found here from the offline τ); τ_k* is never written, the brake is the next call after
    measurement k* was read, then the robot's report is read and the link closed; the trip is logged with the
    joint's τ, the limit and the message of the supervisor; rows 0..k* are in the log (exit 4)."""
    lim = 8.0
    tau_off = offline.signals["tau"]
    over = np.flatnonzero(np.max(np.abs(tau_off), axis=1) > lim)
    ks = int(over[0])
    i = int(np.argmax(np.abs(tau_off[ks])))
    assert 0 < ks < N - 1  # the rule trips inside the run, not at its first sample
    tsc = load_scenario("a465-paper", [*SETS, f"safety.torque_limit={lim}"])
    robot = Scripted(tsc)
    res, err = _run(tsc, robot)
    t_k = 15.0 + ks * T
    msg = (f"safety trip at t = {t_k:.4f} s: torque: |tau{i + 1}| = {abs(tau_off[ks, i]):.6g} N m "
           f"(value {tau_off[ks, i]:.6g}, limit {lim:.6g}); action: brake (robot safe mode)")
    assert res.meta["status"] == "safety_trip" and res.meta["exit_status"] == 4 and res.meta["deploy"]["stop"] == msg
    assert err == f"forcectl deploy: stopped: {msg}\n"
    calls = [c for c in robot.calls]
    assert [c for c in calls if c[0] == "write"] == [("write", k) for k in range(ks)]
    j = calls.index(("brake", msg))
    assert calls[j - 1][0] == "read" and calls[j - 2] == ("write", ks - 1)  # braked right after reading k*
    assert calls[j + 1][0] == "read" and calls[j + 2:] == [("close",)] and calls.count(("brake", msg)) == 1
    trip = res.meta["safety_trip"]
    assert trip == {"t": pytest.approx(t_k), "rule": "torque", "value": tau_off[ks, i], "limit": lim,
                    "detail": f"|tau{i + 1}| = {abs(tau_off[ks, i]):.6g} N m", "action": "brake"}
    assert [e["kind"] for e in res.events] == ["safety_trip"] and res.events[0]["detail"] == msg
    assert len(res.t) == ks + 1 and res.meta["t_end"] == pytest.approx(t_k)
    tim = res.timing
    assert len(tim["k"]) == ks + 1 and np.isnan(tim["tau_sent1"][ks]) and np.isnan(tim["t_send"][ks])
    assert np.array_equal(np.column_stack([tim[f"tau_sent{c}"] for c in (1, 2, 3)])[:ks], tau_off[:ks])
    assert tim["received"].tolist() == [1.0] * (ks + 1)


def test_contact_loss_counts_in_force_control_from_the_first_sample_at_t_i(sc):
    """reference.t_i = t_start = 15 s and the controller has m = 1 force row: every sample is in force
    control, so a contact-loss rule with threshold 50 N (above λ_meas(0) = 45 N) and duration 0 trips at
    sample 0, before any command is sent."""
    assert sc.reference.t_i == 15.0 and sc.timing.t_start == 15.0
    csc = load_scenario("a465-paper", [*SETS, "safety.contact_loss.threshold=50", "safety.contact_loss.duration=0"])
    robot = Scripted(csc)
    res, _ = _run(csc, robot)
    assert res.meta["status"] == "safety_trip" and res.meta["safety_trip"]["rule"] == "contact_loss"
    assert res.meta["safety_trip"]["t"] == 15.0 and res.meta["safety_trip"]["limit"] == 50.0
    assert not [c for c in robot.calls if c[0] == "write"] and len(res.t) == 1


def test_warm_up_runs_the_cycle_through_the_sensor_models_and_returns_its_seconds():
    """warm_up builds its own experiment and steps the controller from the measurement the scenario's sensor
    models give (quantised encoders, a noisy delayed force sensor): it completes and returns the seconds it
    took, between 0 and the wall time around the call."""
    import time

    from forcectl.hardware.deploy import warm_up

    ssc = load_scenario("a465-paper", [*SETS, "sensors.seed=3", "sensors.encoder.resolution=1.571e-5",
                                       "sensors.force.noise=0.5", "sensors.force.delay=0.007"])
    t0 = time.perf_counter()
    s = warm_up(ssc, samples=2)
    wall = time.perf_counter() - t0
    assert isinstance(s, float) and 0.0 < s <= wall


def test_warm_up_steps_every_mode_after_its_switch_through_every_safety_rule():
    """a465-testbed has an approach: one scheduled switch (to force control at t = 15 s). warm_up steps the
    controller before it and after it (at t ≥ the switch) and passes each step through the supervisor with every
    rule on (torque, the contact-loss timer, which subtracts times, the workspace box of x(q)); none trips a
    warm-up and it returns its seconds."""
    from forcectl.hardware.deploy import warm_up
    from forcectl.sim.experiment import build

    wsc = load_scenario("a465-testbed", ["safety.torque_limit=1000", "safety.contact_loss.threshold=1e6",
                                         "safety.contact_loss.duration=100", "safety.workspace.min=[-9,-9,-9]",
                                         "safety.workspace.max=[9,9,9]"])
    assert [s.t for s in build(wsc).switches] == [15.0]
    s = warm_up(wsc, samples=1)
    assert isinstance(s, float) and s > 0.0


def test_while_the_session_runs_metrics_json_says_running_and_what_a_killed_run_leaves(sc, tmp_path):
    """During the session (read from on_cycle) metrics.json names the scenario, says "running" in meta and metrics,
    has no events yet and its note tells a reader that a folder still holding it was not finished."""
    seen = []

    def look(k):
        if k == 2:
            seen.append(json.loads((tmp_path / "r" / "metrics.json").read_text()))

    res = deploy(scenario=sc, robot=Scripted(sc), figures=False, out=tmp_path / "r", on_cycle=look,
                 stream=io.StringIO())
    assert res.meta["status"] == "ok" and len(seen) == 1
    doc = seen[0]
    assert set(doc) == {"meta", "metrics", "events"} and doc["events"] == [] and doc["metrics"] == {"status": "running"}
    assert doc["meta"]["scenario"] == sc.name and doc["meta"]["status"] == "running"
    assert "a folder that still holds this file was not finished (the process was killed)" in doc["meta"]["note"]
