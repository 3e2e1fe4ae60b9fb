"""The controller against a robot: safety rules, lockstep and real-time equivalence, faults.

Real processes: every robot here is a ``forcectl serve`` subprocess on loopback (started together
by one fixture, so that their start-up overlaps). No assertion depends on how fast the machine is:
real-time runs are compared with the offline run only up to the first sample the robot reports it
did not apply a command for (or whose measurement was lost), and fault runs assert how they ended
and what was written, not timings (those are in benchmarks/realtime.py).
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forcectl.sim.experiment import run
from forcectl.hardware.deploy import Stall, deploy
from forcectl.hardware.safety import SafetySupervisor
from forcectl.model.robot import load_robot
from forcectl.scenario import SafetySpec, load_scenario

#: the paper's scenario, shortened (lockstep runs at the paper's T)
LOCK = ["timing.t_end=15.5"]
#: the real-time test scenario: the paper's T = 7 ms, 0.5 s; every robot below runs at the shipped defaults
#: (deadline T/2, 5 misses) unless a test is about another setting
RT = ["timing.t_end=15.5"]
FORCECTL = [sys.executable, "-m", "forcectl"]
#: a robot silent for this long is lost: generous, a loaded machine can stall a process for a while
LOST = 1.0

SERVERS = {
    "lockstep": (LOCK, ["--lockstep"]),
    "realtime": (RT, []),
    "delay": (RT, ["--delay-ms", "30", "--delay-fraction", "0.05"]),
    "killed": (RT, ["--realtime"]),
    "client": (["timing.t_end=25"], ["--once"]),
    "stall": (RT, []),
    "sigint": (["timing.t_end=25"], ["--once"]),
}


@contextlib.contextmanager
def _fifo():
    """SCHED_FIFO 80 for this process while the block runs, where permitted (the robot's own brake is not
    what a test of a killed robot is about); yields whether it was granted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    except (PermissionError, OSError, AttributeError):
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _sets(items):
    return [a for s in items for a in ("--set", s)]


class Server:
    def __init__(self, name: str, tmp: Path) -> None:
        sets, extra = SERVERS[name]
        self.name = name
        self.log = tmp / f"{name}-robot.csv"
        # the server appends to its own description of the file (O_APPEND), the test reads it by name: a read
        # here never moves the offset the server writes at (a shared "w+" file let a line land at offset 0)
        self.err_path = tmp / f"{name}-serve.err"
        self.err = open(self.err_path, "a")
        self.proc = subprocess.Popen(FORCECTL + ["serve", "a465-paper", "--port", "0", "--log", str(self.log)]
                                     + _sets(sets) + extra, stdout=subprocess.PIPE, stderr=self.err, text=True)
        self.port: int | None = None

    @property
    def url(self) -> str:
        if self.port is None:
            line = self.proc.stdout.readline()  # "listening on udp://127.0.0.1:PORT"
            assert "listening on udp://" in line, line
            self.port = int(line.rsplit(":", 1)[1])
        return f"udp://127.0.0.1:{self.port}"

    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait_for(self, text: str, timeout: float = 60.0) -> str:
        """The server's stderr once it holds ``text``."""
        end = time.monotonic() + timeout
        while text not in (err := self.stderr()):
            assert time.monotonic() < end, f"no {text!r} from the {self.name} server within {timeout} s: {err!r}"
            assert self.proc.poll() is None, f"the {self.name} server ended: {err!r}"
            time.sleep(0.02)
        return err

    def session_summary(self, timeout: float = 20.0) -> str:
        """The server's stderr once it has printed the end-of-session line ("... injected: ..."): after the
        client's BYE the robot brakes to rest first, which a loaded machine can stretch well past 0.3 s."""
        end = time.monotonic() + timeout
        while True:
            err = self.stderr()
            if "injected: " in err and " commands delayed" in err.rsplit("injected: ", 1)[1]:
                return err
            assert time.monotonic() < end, f"no end-of-session line from the {self.name} server within {timeout} s: {err!r}"
            time.sleep(0.05)

    def terminate(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)

    def stop(self) -> None:
        self.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.err.close()


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("servers")
    started = {name: Server(name, tmp) for name in SERVERS}
    yield started
    for s in started.values():  # all at once: each takes a while to exit on a loaded machine
        s.terminate()
    for s in started.values():
        s.stop()


def _offline(sets):
    return run(scenario=load_scenario("a465-paper", sets), figures=False)


# ---------------------------------------------------------------------- safety rules, one by one
@pytest.fixture(scope="module")
def robot_model():
    return load_robot("a465_3dof")


def _sup(robot_model, **spec):
    return SafetySupervisor(SafetySpec(**spec), n=3, T=0.01, robot=robot_model, t_force=15.0)


def test_each_safety_rule_trips_when_provoked_and_not_before(robot_model):
    q = np.array([0.1, 0.4, 0.8])
    q2 = q + [0.0, 0.0, 0.05]
    x0, x2 = robot_model.contact_point(q), robot_model.contact_point(q2)
    hi, lo = (q, q2) if x0[2] > x2[2] else (q2, q)
    z_cut = 0.5 * (x0[2] + x2[2])
    ok = np.array([1.0, -2.0, 3.0])
    lam = np.array([40.0])
    box = {"min": (np.minimum(x0, x2) - 0.1).tolist(),
           "max": (np.maximum(x0, x2) + 0.1).tolist()[:2] + [z_cut]}  # one pose above the box, one in it
    cases = {  # rule: (spec, inputs that pass, inputs that trip)
        "non_finite": ({}, {}, dict(tau=np.array([1.0, np.nan, 0.0]))),
        "watchdog": ({"watchdog": 0.002}, dict(compute=0.0019), dict(compute=0.0021)),
        "torque": ({"torque_limit": [5.0, 5.0, 2.5]}, dict(tau=np.array([1.0, -2.0, 2.5])),
                   dict(tau=np.array([1.0, -2.0, 2.51]))),
        "max_normal_force": ({"max_normal_force": 50.0}, dict(lam=np.array([50.0])), dict(lam=np.array([50.5]))),
        "workspace": ({"workspace": box}, dict(q=lo), dict(q=hi)),
    }
    for rule, (spec, good, bad) in cases.items():
        for inputs, trips in ((good, False), (bad, True)):
            sup = _sup(robot_model, **spec)
            trip = sup.check(15.0, inputs.get("tau", ok), inputs.get("q", q), inputs.get("lam", lam),
                             inputs.get("compute", 0.001), True)
            if not trips:
                assert trip is None, (rule, trip)
                continue
            assert trip is not None and trip.rule == rule, (rule, trip)
            assert trip.t == 15.0 and trip.action == "brake" and rule in trip.message()
    # the workspace box that holds the point does not trip
    assert abs(robot_model.contact_point(hi)[2] - z_cut) > 1e-4
    # torque rate: |Δτ|/T against the previous command; the first command has none
    sup = _sup(robot_model, torque_rate_limit=100.0)
    assert sup.check(15.0, ok, q, lam, 0.0, True) is None
    assert sup.check(15.01, ok + [0.0, 0.0, 0.99], q, lam, 0.0, True) is None  # 99 N m/s
    trip = sup.check(15.02, ok + [0.0, 0.0, 0.99 + 1.02], q, lam, 0.0, True)  # 102 N m/s
    assert trip.rule == "torque_rate" and trip.value == pytest.approx(102.0) and trip.limit == 100.0
    # contact loss: below the threshold for the duration, only in force control
    sup = _sup(robot_model, contact_loss={"threshold": 1.0, "duration": 0.03})
    low = np.array([0.5])
    assert sup.check(15.00, ok, q, low, 0.0, False) is None  # free motion: not a loss
    for t in (15.01, 15.02, 15.03):
        assert sup.check(t, ok, q, low, 0.0, True) is None, t
    assert sup.check(15.035, ok, q, lam, 0.0, True) is None  # contact back: the timer restarts
    for t in (15.04, 15.05, 15.06):
        assert sup.check(t, ok, q, low, 0.0, True) is None
    trip = sup.check(15.07, ok, q, low, 0.0, True)
    assert trip.rule == "contact_loss" and "since t = 15.0400" in trip.detail


def test_safety_section_is_validated():
    from forcectl.errors import ScenarioError

    with pytest.raises(ScenarioError, match="safety.max_normal_force"):
        load_scenario("a465-paper", ["safety.max_normal_force=-1"])
    with pytest.raises(ScenarioError, match="safety.workspace.max"):
        load_scenario("a465-paper", ["safety.workspace={min: [0, 0, 0], max: [1, -1, 1]}"])
    with pytest.raises(ScenarioError, match="safety.bogus: unknown key"):
        load_scenario("a465-paper", ["safety.bogus=1"])


# ---------------------------------------------------------------------- in-process robot (--robot sim)
def test_sim_lockstep_reproduces_run_bit_for_bit():
    # the test bed compressed to 0.5 s: sensor noise, model error, compliant wall, saturation, the approach,
    # contact and the switch to force control at t_i = 0.3 s
    sc = load_scenario("a465-testbed", ["reference.t_i=0.3", "reference.t_f=40.3", "approach.duration=0.25",
                                        "timing.t_end=0.5"])
    off = run(scenario=sc, figures=False)
    dep = deploy(scenario=sc, robot="sim", lockstep=True, figures=False)
    assert dep.meta["status"] == "ok" and len(dep.t) == len(off.t) == 72
    assert off.metrics["saturated_time"] > 0 and [e["kind"] for e in dep.events] == ["force_control"]
    for name, a in off.signals.items():
        assert np.array_equal(a, dep.signals[name], equal_nan=True), name
    assert dep.metrics["saturated_time"] == off.metrics["saturated_time"]


def test_force_limit_breach_trips_brakes_and_exits_4(tmp_path):
    out = tmp_path / "breach"
    p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", "sim", "--lockstep", "--no-figures", "--out",
                                   str(out)] + _sets(LOCK + ["safety.max_normal_force=46"]),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 4, p.stderr
    assert "safety trip at t = " in p.stderr and "max_normal_force" in p.stderr
    doc = json.loads((out / "metrics.json").read_text())
    trip = doc["meta"]["safety_trip"]
    assert trip["rule"] == "max_normal_force" and trip["value"] > 46.0 and trip["limit"] == 46.0
    assert doc["meta"]["status"] == "safety_trip" and doc["meta"]["exit_status"] == 4
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert rows[-1, 0] == pytest.approx(trip["t"])  # the log up to the trip
    lam_meas = rows[:, list(open(out / "timeseries.csv").readline().strip().split(",")).index("lambda_meas")]
    assert lam_meas[-1] > 46.0 and np.all(lam_meas[:-1] <= 46.0)
    timing = np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1)
    assert len(timing) == len(rows)


def test_stalled_controller_trips_the_watchdog():
    sc = load_scenario("a465-paper", RT + ["safety.watchdog=0.02"])
    # lockstep: nothing but the injected sleep can make this run late, however loaded the machine is
    res = deploy(scenario=sc, robot="sim", lockstep=True, stall=Stall(15.07, 0.05), figures=False)
    assert res.meta["status"] == "safety_trip", res.meta["deploy"]["stop"]
    trip = res.meta["safety_trip"]
    assert trip["rule"] == "watchdog"
    assert trip["t"] == pytest.approx(15.07) and trip["value"] >= 0.05
    assert res.t[-1] == pytest.approx(15.07)


# ---------------------------------------------------------------------- real-time settings (--realtime)
def test_realtime_settings_are_reported_in_one_line(monkeypatch):
    """What enter() asked for, got and did not get, with the reason and the remedy (no setting is changed:
    the operating system's calls are replaced by stand-ins that grant or refuse)."""
    import ctypes
    import ctypes.util
    import errno
    import gc

    from forcectl.hardware import realtime as R

    assert R.DEFAULT_PRIORITY == 80 and (R._MCL_CURRENT, R._MCL_FUTURE) == (1, 2)
    asked = []

    class Libc:
        def __init__(self, rc):
            self.rc = rc

        def mlockall(self, flags):
            asked.append(("mlockall", flags))
            if self.rc:
                ctypes.set_errno(errno.ENOMEM)
            return self.rc

    monkeypatch.setattr(R.os, "sched_setscheduler", lambda pid, pol, p: asked.append((pid, pol, p.sched_priority)))
    opened = []
    monkeypatch.setattr(R.ctypes, "CDLL", lambda name, use_errno: (opened.append((name, use_errno)), Libc(0))[1])
    rep = R.enter(42)
    assert asked == [(0, R.os.SCHED_FIFO, 42), ("mlockall", 3)]
    assert opened == [(ctypes.util.find_library("c") or "libc.so.6", True)]  # errno kept for the message
    assert (rep.sched_fifo, rep.priority, rep.mlockall, rep.problems, rep.complete) == (True, 42, True, [], True)
    assert rep.line() == ("realtime: SCHED_FIFO priority 42, memory locked (mlockall), garbage collector frozen in "
                          "the loop")
    assert rep.as_dict() == {"sched_fifo": True, "priority": 42, "mlockall": True, "problems": []}
    assert R.enter().priority == 80

    def refuse(pid, pol, p):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(R.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(R.ctypes, "CDLL", lambda name, use_errno: Libc(-1))
    rep = R.enter()
    assert (rep.sched_fifo, rep.priority, rep.mlockall, rep.complete) == (False, 0, False, False)
    assert rep.problems == ["SCHED_FIFO priority 80 (Operation not permitted: needs CAP_SYS_NICE or an rtprio limit, "
                            "e.g. `ulimit -r 99`)",
                            f"mlockall ({R.os.strerror(errno.ENOMEM)}: needs CAP_IPC_LOCK or a memlock limit, "
                            "e.g. `ulimit -l unlimited`)"]
    assert rep.line() == ("realtime: garbage collector frozen in the loop; NOT granted: " + "; ".join(rep.problems)
                          + " (running with what was granted)")
    assert rep.as_dict()["problems"] == rep.problems and rep.as_dict()["problems"] is not rep.problems

    def no_libc(name, use_errno):
        raise OSError("no libc here")

    monkeypatch.setattr(R.ctypes, "CDLL", no_libc)
    assert R.enter().problems[-1] == "mlockall (no C library function: no libc here)"

    def missing(pid, pol, p):  # no strerror: the exception's text
        raise AttributeError("no sched_setscheduler on this system")

    monkeypatch.setattr(R.os, "sched_setscheduler", missing)
    assert R.enter(7).problems[0] == ("SCHED_FIFO priority 7 (no sched_setscheduler on this system: needs "
                                      "CAP_SYS_NICE or an rtprio limit, e.g. `ulimit -r 99`)")
    assert not R.RealtimeReport(sched_fifo=True).complete and not R.RealtimeReport(mlockall=True).complete
    # the garbage collector: frozen and off inside, as it was after (also when it was off before)
    was = gc.isenabled()
    try:
        for before in (True, False):
            (gc.enable if before else gc.disable)()
            with R.GcPaused():
                assert not gc.isenabled() and gc.get_freeze_count() > 0
            assert gc.isenabled() is before and gc.get_freeze_count() == 0
            with R.GcPaused(enabled=False):
                assert gc.isenabled() is before and gc.get_freeze_count() == 0
    finally:
        (gc.enable if was else gc.disable)()


# ---------------------------------------------------------------------- real processes
def test_lockstep_server_reproduces_run_exactly(servers, tmp_path):
    srv = servers["lockstep"]
    sc = load_scenario("a465-paper", LOCK)
    off = run(scenario=sc, out=tmp_path / "run", figures=False)
    dep = deploy(scenario=sc, robot=srv.url, figures=False)
    assert dep.meta["status"] == "ok" and dep.meta["deploy"]["same_scenario"]
    assert len(dep.t) == len(off.t)
    for name, a in off.signals.items():  # every signal, to the last bit (struct-packed float64 on the wire)
        assert np.array_equal(a, dep.signals[name], equal_nan=True), name
    # the command line, second session of the same server: the same files as `forcectl run`
    out = tmp_path / "deploy"
    p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", srv.url, "--no-figures", "-q", "--out",
                                   str(out)] + _sets(LOCK), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (out / "timeseries.csv").read_bytes() == (tmp_path / "run" / "timeseries.csv").read_bytes()
    assert {"timing.csv", "metrics.json", "scenario.yaml"} <= {f.name for f in out.iterdir()}


def _first_robot_miss(res) -> int:
    tm = res.timing
    bad = np.flatnonzero((tm["received"] == 0) | (tm["robot_applied"] == 0))
    return int(bad[0]) if bad.size else len(tm["k"])


def test_realtime_server_matches_run_up_to_the_first_miss(servers):
    sc = load_scenario("a465-paper", RT)
    off = _offline(RT)
    dep = deploy(scenario=sc, robot=servers["realtime"].url, figures=False, lost_timeout=LOST)
    assert dep.meta["status"] == "ok", dep.meta["deploy"]["stop"]
    k = _first_robot_miss(dep)
    assert k >= 1  # sample 0 has no deadline: its command is always applied
    rows = np.searchsorted(dep.t, off.t[k]) if k < len(off.t) else len(dep.t)
    for name, a in off.signals.items():
        b = dep.signals[name]
        last = rows if name != "tau" else min(rows, k)  # τ of the missed sample is the held one
        assert np.array_equal(a[:last], b[:last], equal_nan=True), name
    tsum = dep.metrics["timing"]
    assert tsum["samples"] == len(off.t) and np.isfinite(tsum["compute_p99"])


def test_delayed_commands_are_held_and_counted(servers):
    srv = servers["delay"]
    res = deploy(scenario=load_scenario("a465-paper", RT), robot=srv.url, figures=False, lost_timeout=LOST)
    assert res.meta["status"] in ("ok", "robot_safe_mode"), res.meta["deploy"]["stop"]
    assert res.metrics["timing"]["robot_held"] >= 1
    err = srv.session_summary()
    assert int(err.rsplit("injected: ", 1)[1].split(" packets dropped, ")[1].split(" commands delayed")[0]) >= 1
    assert int(err.rsplit(" late arrivals", 1)[0].rsplit(" ", 1)[1]) >= 1


def test_server_killed_mid_run(servers, tmp_path):
    srv = servers["killed"]
    sc = load_scenario("a465-paper", RT)

    def kill(k):
        if k == 10:
            srv.proc.kill()

    with _fifo():
        res = deploy(scenario=sc, robot=srv.url, out=tmp_path / "k", figures=False, on_cycle=kill)
    if res.meta["status"] == "robot_safe_mode":
        r = res.timing["t_receive"]
        gap = float(np.nanmax(np.diff(r[np.isfinite(r)])))
        if gap > 4.5 * 0.007:
            pytest.xfail(f"the machine paused the loop for {1e3 * gap:.0f} ms before the kill; the robot braked")
    assert res.meta["status"] == "robot_lost" and res.meta["exit_status"] == 4
    rows = np.loadtxt(tmp_path / "k" / "timeseries.csv", delimiter=",", skiprows=1)
    timing = np.genfromtxt(tmp_path / "k" / "timing.csv", delimiter=",", names=True)
    # every cycle up to the kill and the one that found the robot gone; a row for each measurement received
    assert 11 <= len(timing) <= 12 and timing["received"][-1] == 0
    assert len(rows) == int(timing["received"].sum()) and rows[-1, 0] <= 15.0 + 11 * 0.007 + 1e-9
    assert json.loads((tmp_path / "k" / "metrics.json").read_text())["meta"]["status"] == "robot_lost"


def test_client_killed_mid_run_server_brakes(servers, tmp_path):
    srv = servers["client"]
    sets, _ = SERVERS["client"]
    client = subprocess.Popen(FORCECTL + ["deploy", "a465-paper", "--robot", srv.url, "--no-figures", "-q",
                                          "--out", str(tmp_path / "c")] + _sets(sets),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        srv.wait_for("command 0 received")  # the robot's clock runs: the client is in its loop
    finally:
        client.kill()
        client.wait()
    assert srv.proc.wait(30) == 0  # --once: the session ended, the server exits
    err = srv.stderr()
    assert "SAFE MODE" in err and "5 consecutive commands late or missing" in err
    log = np.genfromtxt(srv.log, delimiter=",", names=True)
    safe = log["safe_mode"] == 1
    assert safe.any() and safe[-1] and np.all(safe[np.argmax(safe):])  # it stays braked
    assert log["max_abs_qdot"][-1] < 1e-3  # at rest


def test_stalled_controller_without_watchdog_the_robot_brakes(servers):
    res = deploy(scenario=load_scenario("a465-paper", RT), robot=servers["stall"].url, figures=False,
                 stall=Stall(15.07, 1.0), lost_timeout=LOST)
    assert res.meta["status"] == "robot_safe_mode" and res.meta["exit_status"] == 4, res.meta["deploy"]["stop"]
    assert "consecutive commands late or missing" in res.meta["deploy"]["stop"]
    # after the stall: the measurements the robot published meanwhile (it held, then braked after 5), no more
    assert res.t[-1] <= 15.07 + 1e-9 + 0.007 * 5


def test_ctrl_c_brakes_the_robot_first_then_writes_everything(servers, tmp_path):
    srv = servers["sigint"]
    sets, _ = SERVERS["sigint"]
    out = tmp_path / "i"
    client = subprocess.Popen(FORCECTL + ["deploy", "a465-paper", "--robot", srv.url, "--no-figures", "-q",
                                          "--out", str(out)] + _sets(sets),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        srv.wait_for("command 0 received")  # the client is in its loop (it logged sample 0)
        client.send_signal(signal.SIGINT)
        _, err = client.communicate(timeout=60)
    finally:
        if client.poll() is None:
            client.kill()
    assert client.returncode == 130, err
    assert "Traceback" not in err and "stopped: signal SIGINT" in err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["meta"]["status"] == "interrupted"
    rows = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
    timing = np.loadtxt(out / "timing.csv", delimiter=",", skiprows=1, ndmin=2)
    assert 1 <= len(rows) <= len(timing) and rows[-1, 0] < 25.0
    assert srv.proc.wait(30) == 0
    assert "brake requested by the client: signal SIGINT" in srv.stderr()
