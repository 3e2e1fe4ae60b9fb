"""Safe to point at hardware: every fault of the deploy path, at the paper's T = 7 ms and the shipped defaults.

The network faults run real processes: a ``forcectl serve`` subprocess per fault on loopback (all
started together by one fixture), deployed against at its defaults (deadline T/2, 5 misses, the
default lost-robot timeout). "Never applied" is checked against the robot's own log: every command
the robot reports it applied equals, bit for bit, the command deploy sent for that sample
(``timing.csv`` → ``tau_sent*``); no injected datagram ever is. Adapter faults (a NaN encoder, a
jump in the sample number) wrap the in-process robot.

The loss tests are about the loss policy, not about the machine: their robot runs with ``--realtime``
and deploy with SCHED_FIFO for the session, where the operating system permits it (CI runs as
root). A brake that the machine caused — a pause of the loop longer than the robot may hold, seen
as a gap between received measurements — is an expected failure (xfail), named with its length.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forcectl.hardware.deploy import deploy
from forcectl.hardware.interface import Status
from forcectl.hardware.simrobot import SimRobotInterface, SimulatedRobot
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import run

FORCECTL = [sys.executable, "-m", "forcectl"]
#: the paper's scenario at its T = 7 ms, 0.5 s (72 samples)
RT = ["timing.t_end=15.5"]
T = 0.007
N = 72

FAULTS = {
    "drop1": ["--drop", "0.01", "--impair-seed", "3", "--realtime"],
    "drop10": ["--drop", "0.10", "--impair-seed", "1", "--realtime"],
    "corrupt": ["--corrupt", "0.05", "--impair-seed", "2"],
    "truncate": ["--truncate", "0.05", "--impair-seed", "4"],
    "duplicate": ["--duplicate", "0.3", "--impair-seed", "5"],
    "reorder": ["--reorder", "0.05", "--impair-seed", "6"],
    "spoof": ["--spoof", "0.5", "--impair-seed", "7"],
    "notruth": ["--no-truth", "--realtime"],
    "notruth_lockstep": ["--no-truth", "--lockstep"],
    "lockstep": ["--lockstep"],
    "resend": [],
    "ur5_lockstep": ["--lockstep"],
    "panda_lockstep": ["--lockstep"],
    "counts": ["--delay-ms", "30", "--delay-fraction", "0.1", "--impair-seed", "8"],
}


def _sets(items):
    return [a for s in items for a in ("--set", s)]


#: servers of another scenario than the paper's: (scenario, --set overrides)
OTHER = {"ur5_lockstep": ("ur5-table-testbed", ["timing.t_end=0.3"]),
         "panda_lockstep": ("panda-ball", ["timing.t_end=0.3"])}


class Server:
    def __init__(self, name: str, tmp: Path) -> None:
        self.name = name
        self.scenario, self.sets = OTHER.get(name, ("a465-paper", RT))
        self.log = tmp / f"{name}-robot.csv"
        self.err_path = tmp / f"{name}-serve.err"
        self.err = open(self.err_path, "a")
        self.proc = subprocess.Popen(FORCECTL + ["serve", self.scenario, "--port", "0", "--log", str(self.log)]
                                     + _sets(self.sets) + FAULTS[name], stdout=subprocess.PIPE, stderr=self.err,
                                     text=True)
        self.port: int | None = None

    @property
    def url(self) -> str:
        if self.port is None:
            line = self.proc.stdout.readline()
            assert "listening on udp://" in line, (line, self.err_path.read_text())
            self.port = int(line.rsplit(":", 1)[1])
        return f"udp://127.0.0.1:{self.port}"

    def summary(self, timeout: float = 30.0) -> str:
        """The end-of-session line of the robot (after it braked to rest)."""
        end = time.monotonic() + timeout
        while True:
            err = self.err_path.read_text()
            lines = [ln for ln in err.splitlines() if "session over" in ln]
            if lines:
                return lines[-1]
            assert time.monotonic() < end, f"no end-of-session line from {self.name}: {err!r}"
            time.sleep(0.05)

    def counter(self, what: str) -> int:
        return int(re.search(r"(\d+) " + re.escape(what), self.summary()).group(1))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.err.close()


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    started = {name: Server(name, tmp) for name in FAULTS}
    yield started
    for s in started.values():
        if s.proc.poll() is None:
            s.proc.terminate()
    for s in started.values():
        s.stop()


@contextlib.contextmanager
def _fifo():
    """SCHED_FIFO 80 for this process while the block runs, where permitted; yields whether it was."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    except (PermissionError, OSError, AttributeError):
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _xfail_if_the_machine_paused(res) -> None:
    """A robot brake caused by the machine, not by the fault under test: a gap between two received
    measurements longer than the 5 samples the robot holds for (a loaded or virtual machine pausing
    the processes); the brake is then the policy's reported stop, and the test cannot say more."""
    if res.meta["status"] != "robot_safe_mode":
        return
    r = res.timing["t_receive"]
    gap = float(np.nanmax(np.diff(r[np.isfinite(r)]))) if np.isfinite(r).sum() > 1 else 0.0
    if gap > 4.5 * T:
        pytest.xfail(f"the machine paused the loop for {1e3 * gap:.0f} ms; the robot braked (reported)")


def _deploy(srv, tmp_path, **kw):
    out = tmp_path / srv.name
    res = deploy(scenario=load_scenario("a465-paper", RT), robot=srv.url, out=out, figures=False, **kw)
    return res, out


def _robot_log(srv):
    srv.summary()  # the log is written when the session is over
    return np.genfromtxt(srv.log, delimiter=",", names=True)


def _assert_only_sent_commands_applied(srv, out) -> int:
    """Every command the robot applied is the one deploy sent for that sample, to the bit. Returns how many."""
    log = _robot_log(srv)
    tm = np.genfromtxt(out / "timing.csv", delimiter=",", names=True)
    sent = np.column_stack([tm[f"tau_sent{i}"] for i in (1, 2, 3)])
    applied = 0
    for row in log:
        k = int(row["k"])
        if k >= len(tm) or not int(row["status"]) & int(Status.CMD_APPLIED):
            continue
        cmd = np.array([row["cmd1"], row["cmd2"], row["cmd3"]])
        assert np.array_equal(cmd, sent[k]), (srv.name, k, cmd, sent[k])
        applied += 1
    return applied


# ---------------------------------------------------------------------- packet loss (policy: README, docs/deploy.md)
def test_one_percent_loss_runs_through(servers, tmp_path):
    srv = servers["drop1"]
    with _fifo():
        res, out = _deploy(srv, tmp_path)
    st = res.meta["status"]
    _xfail_if_the_machine_paused(res)
    assert st in ("ok", "lost_samples"), res.meta["deploy"]["stop"]
    assert res.metrics["timing"]["samples"] == N  # to the end
    if st == "lost_samples":  # never "ok" with a hole: the status names it, exit 6
        assert res.meta["exit_status"] == 6 and "t = " in res.meta["deploy"]["stop"]
        assert len(res.t) == N - res.metrics["timing"]["lost_measurements"]
    assert _assert_only_sent_commands_applied(srv, out) >= 1  # how many in time depends on the machine
    assert srv.counter("packets dropped") >= 1


def test_ten_percent_loss_runs_through_or_stops_braked_and_reported(servers, tmp_path):
    srv = servers["drop10"]
    with _fifo():
        res, out = _deploy(srv, tmp_path)
    st = res.meta["status"]
    assert st in ("ok", "lost_samples", "robot_safe_mode"), res.meta["deploy"]["stop"]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["meta"]["status"] == st and doc["meta"]["exit_status"] == {"ok": 0, "lost_samples": 6,
                                                                          "robot_safe_mode": 4}[st]
    log = _robot_log(srv)
    if st == "robot_safe_mode":  # the robot braked on its own rule, and deploy says so
        assert "consecutive commands late or missing" in res.meta["deploy"]["stop"]
        assert log["safe_mode"][-1] == 1
    else:
        assert res.metrics["timing"]["samples"] == N
    _assert_only_sent_commands_applied(srv, out)
    # held torque never longer than max_misses·T = 35 ms: at most 5 consecutive held samples before the brake
    held = (log["status"].astype(int) & int(Status.CMD_HELD)) > 0
    run_len = max((len(r) for r in "".join("1" if h else "0" for h in held).split("0")), default=0)
    assert run_len <= 5


# ---------------------------------------------------------------------- damaged and foreign datagrams: never applied
@pytest.mark.parametrize("name, counter", [("corrupt", "malformed"), ("truncate", "malformed"),
                                           ("duplicate", "late arrivals"), ("reorder", "late arrivals"),
                                           ("spoof", "foreign")])
def test_damaged_or_foreign_datagrams_are_never_applied(servers, tmp_path, name, counter):
    srv = servers[name]
    res, out = _deploy(srv, tmp_path)
    assert res.meta["status"] in ("ok", "lost_samples", "robot_safe_mode"), res.meta["deploy"]["stop"]
    assert _assert_only_sent_commands_applied(srv, out) >= 1  # how many depends on the machine's load
    injected = srv.summary().split("injected: ")[1]
    kind = {"corrupt": "corrupted", "truncate": "truncated", "duplicate": "duplicated", "reorder": "reordered",
            "spoof": "spoofed"}[name]
    assert int(re.search(r"(\d+) " + kind, injected).group(1)) >= 1
    if name in ("corrupt", "truncate", "spoof"):  # caught by the robot (commands) or by deploy (measurements)
        link = res.meta["deploy"]["link"]
        assert srv.counter(counter) + link.get(counter, 0) >= 1, (srv.summary(), link)
    log = _robot_log(srv)
    assert np.all(np.abs(np.column_stack([log["cmd1"], log["cmd2"], log["cmd3"]])) < 66.1)  # the robot's limits


# ---------------------------------------------------------------------- a lost first measurement, miss counts
def test_a_lost_first_measurement_is_asked_for_again(servers, tmp_path):
    from forcectl.hardware.udp_client import UdpRobotClient

    class LosesTheFirst(UdpRobotClient):
        lost = False

        def read(self, timeout):
            m = super().read(timeout)
            if m is not None and m.seq == 0 and not self.lost:  # as if the datagram never came
                self.lost, self.last_seq = True, -1
                return None
            return m

    srv = servers["resend"]
    robot = LosesTheFirst.from_url(srv.url)
    res = deploy(scenario=load_scenario("a465-paper", RT), robot=robot, out=tmp_path / "r", figures=False)
    assert robot.lost and res.meta["status"] in ("ok", "lost_samples"), res.meta["deploy"]["stop"]
    assert res.t[0] == 15.0 and res.metrics["timing"]["samples"] == N


def test_miss_counts_agree_with_what_the_robot_held(servers, tmp_path):
    srv = servers["counts"]
    res, out = _deploy(srv, tmp_path)
    # however it ended (a starved robot process on a loaded machine can go silent: robot_lost), the counts agree
    assert res.meta["status"] in ("ok", "lost_samples", "robot_safe_mode", "robot_lost"), res.meta["deploy"]["stop"]
    log = _robot_log(srv)
    tm = res.timing
    known = np.flatnonzero(np.isfinite(tm["robot_applied"]))
    held_robot = {int(r["k"]) for r in log if int(r["status"]) & int(Status.CMD_HELD)}
    held_client = {int(k) for k in known if tm["robot_applied"][k] == 0}
    assert held_client == held_robot & set(known.tolist())
    assert res.metrics["timing"]["deadline_misses"] == len(held_client) >= 1  # 10 % delayed by 30 ms


# ---------------------------------------------------------------------- robots without ground truth
def test_no_truth_robot_runs_to_the_end_with_metrics_from_measurements(servers, tmp_path):
    with _fifo():
        res, out = _deploy(servers["notruth"], tmp_path)
    _xfail_if_the_machine_paused(res)
    assert res.meta["status"] in ("ok", "lost_samples"), res.meta["deploy"]["stop"]
    assert res.metrics["timing"]["samples"] == N and "measurements" in res.meta["deploy"]["truth"]
    assert np.isfinite(res.metrics["rms_delta_lambda"]) and np.all(np.isfinite(res["phi"]))


def test_no_truth_lockstep_torques_equal_the_run_with_truth_bit_for_bit(servers, tmp_path):
    sc = load_scenario("a465-paper", RT)
    off = run(scenario=sc, figures=False)
    res, _ = _deploy(servers["notruth_lockstep"], tmp_path)
    assert res.meta["status"] == "ok", res.meta["deploy"]["stop"]
    for name in ("tau", "q_meas", "lambda_meas", "qhat", "qdot_o"):
        assert np.array_equal(off[name], res[name]), name


@pytest.mark.parametrize("name", ["lockstep", "ur5_lockstep", "panda_lockstep"])
def test_lockstep_server_files_equal_forcectl_run_byte_for_byte(servers, tmp_path, name):
    srv = servers[name]
    r = subprocess.run(FORCECTL + ["run", srv.scenario, "--no-figures", "-q", "--out", str(tmp_path / "run")]
                       + _sets(srv.sets), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    p = subprocess.run(FORCECTL + ["deploy", srv.scenario, "--robot", srv.url, "--no-figures", "-q",
                                   "--out", str(tmp_path / "dep")] + _sets(srv.sets), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "dep" / "timeseries.csv").read_bytes() == (tmp_path / "run" / "timeseries.csv").read_bytes()


@pytest.mark.parametrize("name, sets", [("ur5-table-testbed", ["timing.t_end=0.3"]),
                                        ("panda-ball", ["timing.t_end=0.3"])])
def test_sim_lockstep_equals_run_on_the_other_robots(name, sets):
    sc = load_scenario(name, sets)
    off = run(scenario=sc, figures=False)
    dep = deploy(scenario=sc, robot="sim", lockstep=True, figures=False)
    assert dep.meta["status"] == "ok"
    for key, a in off.signals.items():
        assert np.array_equal(a, dep.signals[key], equal_nan=True), (name, key)


# ---------------------------------------------------------------------- adapter faults (in-process robot)
class _Faulty(SimRobotInterface):
    """The in-process robot, lockstep, with one fault at sample ``at``; records the order of brake/write."""

    def __init__(self, sc, fault: str, at: int = 10) -> None:
        super().__init__(sc, realtime=False)
        self.fault, self.at, self.calls = fault, at, []

    def read(self, timeout):
        m = super().read(timeout)
        if m is not None and m.seq == self.at:
            if self.fault == "nan":
                m.q = m.q.copy()
                m.q[1] = np.nan
            elif self.fault == "jump":
                m.seq += 20
                m.t += 20 * T
            elif self.fault == "stamp":
                m.t += 0.5 * T
        return m

    def write(self, seq, tau):
        self.calls.append(("write", seq))
        super().write(seq, tau)

    def brake(self, reason):
        self.calls.append(("brake", reason))
        super().brake(reason)


@pytest.mark.parametrize("fault, words", [("nan", "q2 = nan is not finite"), ("jump", "jumped from 9 to 30"),
                                          ("stamp", "stamped")])
def test_garbage_measurement_trips_the_supervisor_and_keeps_the_data(fault, words, tmp_path):
    sc = load_scenario("a465-paper", RT)
    robot = _Faulty(sc, fault)
    res = deploy(scenario=sc, robot=robot, out=tmp_path / fault, figures=False)
    assert res.meta["status"] == "safety_trip" and res.meta["exit_status"] == 4
    trip = res.meta["safety_trip"]
    assert trip["rule"] == "measurement" and words in trip["detail"]
    assert robot.calls[-1][0] == "brake" and ("write", 10) not in robot.calls
    rows = np.loadtxt(tmp_path / fault / "timeseries.csv", delimiter=",", skiprows=1)
    assert len(rows) == 10 and np.all(np.isfinite(rows))  # samples 0..9, nothing of the garbage


def test_divergence_brakes_before_the_diagnostics_and_a_trip_wins(monkeypatch):
    import forcectl.hardware.deploy as D

    sc = load_scenario("a465-paper", RT + ["limits.max_torque=5"])
    order: list[str] = []
    robot = _Faulty(sc, "none")
    real_hint = D._hint
    monkeypatch.setattr(D, "_hint", lambda *a, **k: (order.append(f"hint after {robot.calls[-1][0]}"),
                                                    real_hint(*a, **k))[1])
    res = deploy(scenario=sc, robot=robot, figures=False)
    assert res.meta["status"] == "diverged" and res.meta["exit_status"] == 1
    k = int(round((res.meta["divergence"]["time"] - 15.0) / T))
    assert order == ["hint after brake"] and ("write", k) not in robot.calls  # the diverged τ never left
    # the same cycle also trips the torque rule: the trip wins (exit 4)
    sc = load_scenario("a465-paper", RT + ["limits.max_torque=5", "safety.torque_limit=5"])
    res = deploy(scenario=sc, robot=_Faulty(sc, "none"), figures=False)
    assert res.meta["status"] == "safety_trip" and res.meta["exit_status"] == 4
    assert res.meta["safety_trip"]["rule"] == "torque" and "divergence" not in res.meta


# ---------------------------------------------------------------------- the robot's own limits
def test_robot_clips_torque_and_rate_and_bounds_the_brake():
    sc = load_scenario("a465-paper", RT)
    r = SimulatedRobot(sc)
    lim, rate = r.torque_limit, r.torque_rate_limit
    assert np.array_equal(lim, [39.5, 66.08, 39.5]) and np.all(rate == 10000.0)  # the robot file's
    tau0 = r._tau_cmd.copy()
    r.measure()
    r.apply(np.array([-142388.0, 0.0, 0.0]))  # the flipped-bit command of the issue, had it passed the checksum
    step = rate * T
    assert r._tau_cmd[0] == max(-lim[0], tau0[0] - step[0]) and r._status_prev & Status.SATURATED
    r.apply(np.array([np.nan, 0.0, 0.0]))  # rejected, counted, held
    assert r.rejected_total == 1 and r._status_prev & Status.CMD_REJECTED and r._status_prev & Status.CMD_HELD
    r.engage_safe_mode("test")
    for _ in range(50):
        r.apply(None)
        assert np.all(np.abs(r._tau_cmd) <= lim)
    with pytest.raises(ValueError, match="more than the bound of 100 ms: use at most 14"):
        SimulatedRobot(sc, max_misses=15)
    with pytest.raises(ValueError, match="torque_limit"):
        SimulatedRobot(sc, torque_limit=[1.0, np.inf, 1.0])


# ---------------------------------------------------------------------- the command line: checks before the session
def test_cli_checks_everything_before_the_session(tmp_path):
    nobody = "udp://127.0.0.1:9"  # nothing listens: a session would time out, a check before it does not
    f = tmp_path / "a-file"
    f.write_text("x")
    t0 = time.monotonic()
    p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", nobody, "--out", str(f)] + _sets(RT),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3 and "a-file" in p.stderr and time.monotonic() - t0 < 60
    p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", nobody, "--max-misses", "65535"] + _sets(RT),
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "100 ms" in p.stderr
    p = subprocess.run(FORCECTL + ["serve", "a465-paper", "--max-misses", "15", "--port", "0"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "use at most 14" in p.stderr


def test_kill_9_keeps_what_was_streamed_and_a_set_variant_has_its_own_folder(tmp_path):
    cmd = FORCECTL + ["deploy", "a465-paper", "--robot", "sim", "--lockstep", "--no-figures", "-q"] + \
        _sets(["timing.t_end=60"])
    client = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    folder = None
    try:
        end = time.monotonic() + 120
        while folder is None or not (folder / "timeseries.csv").is_file() or \
                len((folder / "timeseries.csv").read_text().splitlines()) < 40:
            assert time.monotonic() < end and client.poll() is None, client.stderr.read() if client.poll() else ""
            found = sorted((tmp_path / "runs").glob("a465-paper-deploy-set-*")) if (tmp_path / "runs").is_dir() else []
            folder = found[0] if found else None
            time.sleep(0.05)
    finally:
        client.kill()
        client.wait()
    lines = (folder / "timeseries.csv").read_text().splitlines()
    rows = np.loadtxt(lines[1:len(lines) - 1], delimiter=",", ndmin=2)  # the last line may be half written
    assert len(rows) >= 32 and np.all(np.diff(rows[:, 0]) > 0)
    assert json.loads((folder / "metrics.json").read_text())["meta"]["status"] == "running"
    assert (folder / "scenario.yaml").is_file() and (folder / "timing.csv").is_file()


def test_realtime_says_in_one_line_what_was_granted(tmp_path):
    from forcectl.hardware.realtime import GcPaused, RealtimeReport

    line = RealtimeReport(problems=["SCHED_FIFO priority 80 (Operation not permitted: ...)"]).line()
    assert line.count("\n") == 0 and "NOT granted: SCHED_FIFO priority 80" in line and "garbage collector" in line
    import gc

    with GcPaused():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", "sim", "--lockstep", "--realtime", "--no-figures",
                                   "-q", "--out", str(tmp_path / "rt")] + _sets(["timing.t_end=15.1"]),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if "realtime: " in ln]
    assert len(lines) == 1 and ("SCHED_FIFO priority 80" in lines[0] or "NOT granted" in lines[0]), p.stderr
    assert json.loads((tmp_path / "rt" / "metrics.json").read_text())["meta"]["deploy"]["realtime_gc_frozen"]
