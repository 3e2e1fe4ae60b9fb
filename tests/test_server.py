"""The robot side of the wire (forcectl.hardware.server): which datagrams it obeys, and the session it runs.

The server here is in-process (no subprocess: ≈ 0.3 s to build), listening on loopback; the client is a
bare UDP socket sending datagrams built by hand from the protocol's specification (``struct`` and
``zlib.crc32``, as in ``tests/test_protocol.py``), so every rule of the module docstring is checked on
the bytes a robot receives: a command is taken only for the sample just published and only with the
session's token and a valid checksum and size; everything else is counted and never applied.
"""
from __future__ import annotations

import io
import socket
import struct
import threading
import time
import zlib

import numpy as np
import pytest

from forcectl.hardware import protocol as P
from forcectl.hardware.interface import Status
from forcectl.hardware.server import Impairment, RobotServer, _fmt
from forcectl.hardware.simrobot import SimulatedRobot
from forcectl.scenario import load_scenario

HEAD = "<4sBBHIddQ"
TOKEN = 0x5EED_0000_0000_0001


def datagram(kind: int, payload: bytes = b"", *, seq: int = 0, t: float = 0.0, stamp: float = 0.0, flags: int = 0,
             token: int = 0) -> bytes:
    body = struct.pack(HEAD, b"FCTL", 2, kind, flags, seq, t, stamp, token) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def cmd(seq: int, tau, token: int = TOKEN) -> bytes:
    return datagram(4, struct.pack(f"<{len(tau)}d", *tau), seq=seq, token=token)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("a465-paper", ["timing.t_end=15.05"])


class Link:
    """A server (not serving: its methods are called by the test) and a client socket on loopback."""

    def __init__(self, scenario, **kw) -> None:
        self.out = io.StringIO()
        self.srv = RobotServer(scenario, warm_up=False, stream=self.out, **kw)
        self.srv.token = TOKEN
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = self.sock.getsockname()

    def send(self, *data: bytes, sock=None) -> None:
        for d in data:
            (sock or self.sock).sendto(d, self.srv.address)
        time.sleep(0.002)

    def handle(self, k: int, *data: bytes):
        self.send(*data)
        return self.srv._handle(self.addr, k)

    def replies(self, sock=None, wait: float = 0.05) -> list[tuple[P.Header, bytes]]:
        s = sock or self.sock
        out = []
        s.settimeout(wait)
        while True:
            try:
                d = s.recv(65536)
            except (TimeoutError, BlockingIOError):
                return out
            h, payload = P.unpack_header(d)
            out.append((h, bytes(payload)))

    def close(self) -> None:
        self.sock.close()
        self.srv.sock.close()


@pytest.fixture
def link(scenario):
    ln = Link(scenario)
    yield ln
    ln.close()


def test_a_command_is_taken_only_for_the_published_sample_with_the_sessions_token(link):
    srv = link.srv
    c, bye = link.handle(4, datagram(8, seq=1), cmd(4, [1.0, 2.0, 3.0]), cmd(4, [4.0, 5.0, 6.0]))
    assert c.tolist() == [4.0, 5.0, 6.0] and bye is None  # the latest for the sample
    assert (srv.malformed, srv.foreign, srv.late_arrivals) == (0, 0, 0)
    c, _ = link.handle(4, cmd(4, [9.0, 9.0, 9.0], token=TOKEN ^ 1), cmd(4, [9.0, 9.0, 9.0], token=0))
    assert c is None and srv.foreign == 2
    bad = bytearray(cmd(4, [9.0, 9.0, 9.0]))
    bad[40] ^= 4
    c, _ = link.handle(4, bytes(bad), cmd(4, [9.0, 9.0]), cmd(4, [9.0] * 4), b"FCTL\x02")
    assert c is None and srv.malformed == 4
    c, _ = link.handle(4, cmd(3, [9.0] * 3), cmd(5, [9.0] * 3), cmd(2 ** 32 - 1, [9.0] * 3))
    assert c is None and srv.late_arrivals == 3 and srv.foreign == 2
    c, _ = link.handle(-1, cmd(0, [9.0] * 3))  # between deadline and publication every command is late
    assert c is None and srv.late_arrivals == 4
    assert [h.type for h, _ in link.replies()] == [P.MsgType.PONG]  # the ping; none of the others is answered


def test_a_repeated_command_in_lockstep_makes_the_robot_send_its_measurement_again(scenario):
    ln = Link(scenario, lockstep=True)
    try:
        m = ln.srv.robot.measure()
        c, _ = ln.handle(1, cmd(0, [1.0, 1.0, 1.0]))
        assert c is None and ln.srv.late_arrivals == 0
        (h, payload), = ln.replies()  # one copy in lockstep
        assert (h.type, h.seq, h.token) == (P.MsgType.MEAS, m.seq, TOKEN)
        c, _ = ln.handle(1, cmd(3, [1.0, 1.0, 1.0]))
        assert c is None and ln.srv.late_arrivals == 1 and ln.replies() == []
    finally:
        ln.close()


def test_ping_is_answered_to_anyone_and_hello_from_another_address_is_told_busy(link):
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        link.send(cmd(0, [5.0, 5.0, 5.0]), datagram(6, token=TOKEN), sock=other)  # the right token, another address
        c, bye = link.srv._handle(link.addr, 0)
        assert c is None and bye is None and link.replies(other) == []  # not the client: ignored, not answered
        link.send(datagram(8, seq=77, t=1.5, stamp=123.25), datagram(1), sock=other)
        c, bye = link.srv._handle(link.addr, 0)
        assert c is None and bye is None
        got = link.replies(other)
        assert [(h.type, h.seq, h.t, h.stamp) for h, _ in got[:1]] == [(P.MsgType.PONG, 77, 1.5, 123.25)]
        assert got[1][0].type == P.MsgType.BYE and got[1][1] == b"robot busy: another client has the session"
        assert len(got) == 2 and link.replies() == []
    finally:
        other.close()


def test_hello_of_the_client_again_repeats_welcome_and_the_measurement(link):
    srv = link.srv
    c, _ = link.handle(0, datagram(1), cmd(0, [1.0, 2.0, 3.0]))
    assert c.tolist() == [1.0, 2.0, 3.0]  # the command behind the HELLO in the same batch is taken
    got = link.replies()
    assert [h.type for h, _ in got] == [P.MsgType.WELCOME] + [P.MsgType.MEAS] * P.COPIES
    assert all(h.token == TOKEN for h, _ in got)
    assert P.unpack_welcome(memoryview(got[0][1])) == srv.robot.info


def test_resend_sends_the_stored_measurement_and_the_robot_keeps_the_last_64(link):
    srv, r = link.srv, link.srv.robot
    sent = {}
    for k in range(70):
        srv._publish(link.addr)
        sent[k] = srv._sent[k]
        r.apply(None if k else r._tau_cmd.copy()) if not r.safe_mode else r.apply(None)
    assert sorted(srv._sent) == list(range(6, 70))
    got = link.replies(wait=0.1)
    assert len(got) == 70 * P.COPIES and [h.seq for h, _ in got[::2]] == list(range(70))
    link.handle(70, datagram(10, seq=40, token=TOKEN), datagram(10, seq=5, token=TOKEN),
                datagram(10, seq=41, token=TOKEN ^ 8))
    link.sock.settimeout(0.1)
    again = link.sock.recv(65536)
    assert again == sent[40] and link.replies() == []
    assert srv.foreign == 1


def test_brake_and_bye_of_the_client_and_only_of_the_client(link):
    srv, r = link.srv, link.srv.robot
    link.handle(0, datagram(5, b"stop", token=TOKEN ^ 2), datagram(6, b"x", token=7))
    assert not r.safe_mode and srv.foreign == 2
    c, bye = link.handle(0, datagram(6, token=TOKEN))
    assert bye == "client ended the session" and not r.safe_mode
    c, bye = link.handle(0, datagram(6, "done ✓".encode(), token=TOKEN))
    assert bye == "done ✓"
    link.handle(0, datagram(5, b"operator", token=TOKEN), datagram(5, b"twice", token=TOKEN))
    assert r.safe_mode and r.safe_reason == "brake requested by the client: operator"
    got = link.replies()
    assert [(h.type, h.seq, h.t, h.token, p) for h, p in got] == \
        [(P.MsgType.SAFE, r.k, r.t, TOKEN, b"brake requested by the client: operator")] * 2
    assert "SAFE MODE at t = 15.0000 s (brake: zero-velocity hold): brake requested by the client: operator" \
        in link.out.getvalue()


def test_a_lockstep_session_end_to_end_on_the_wire(scenario, tmp_path, capsys):
    """HELLO, WELCOME with a fresh token, measurement k, command k, …, BYE: the robot brakes, says why, logs."""
    import gc

    out = io.StringIO()
    srv = RobotServer(scenario, lockstep=True, once=True, warm_up=False, stream=out, log=tmp_path / "robot.csv",
                      brake_time=0.3, lockstep_timeout=0.2)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s_port = s.getsockname()[1]
    s.settimeout(5.0)
    try:
        s.sendto(datagram(8, seq=3, stamp=4.5), srv.address)  # before a session: answered too
        h, _ = P.unpack_header(s.recv(65536))
        assert (h.type, h.seq, h.stamp) == (P.MsgType.PONG, 3, 4.5)
        s.sendto(datagram(1), srv.address)
        h, payload = P.unpack_header(s.recv(65536))
        assert h.type == P.MsgType.WELCOME and h.token != 0
        token, info = h.token, P.unpack_welcome(payload)
        assert gc.isenabled()  # the collector is frozen in a session only with serve(gc_frozen=True)
        assert info.lockstep and (info.n, info.m, info.T, info.t_start) == (3, 1, 0.007, 15.0)
        taus = [np.array([1.0, 2.0, 3.0]) * (k + 1) for k in range(4)]
        for k in range(4):
            h, payload = P.unpack_header(s.recv(65536))
            assert (h.type, h.seq, h.token) == (P.MsgType.MEAS, k, token)
            m = P.unpack_measurement(h, payload, 3, 1)
            assert m.t == 15.0 + k * 0.007 and m.status & Status.LOCKSTEP
            if k:
                assert m.status & Status.CMD_APPLIED and np.array_equal(m.tau_cmd_prev, taus[k - 1])
            s.sendto(datagram(4, taus[k].astype("<f8").tobytes(), seq=k, token=token), srv.address)
        h, payload = P.unpack_header(s.recv(65536))
        assert h.seq == 4 and np.array_equal(P.unpack_measurement(h, payload, 3, 1).tau_cmd_prev, taus[3])
        s.sendto(datagram(6, b"test over", token=token), srv.address)
        kinds = []
        while True:
            h, payload = P.unpack_header(s.recv(65536))
            kinds.append(h.type)
            if h.type == P.MsgType.BYE:
                break
        assert P.MsgType.SAFE in kinds
        th.join(10)
        assert not th.is_alive()
    finally:
        s.close()
    err = out.getvalue()
    host, port = srv.address
    assert capsys.readouterr().out == f"listening on udp://{host}:{port}\n"
    assert err.splitlines()[:3] == [
        "forcectl serve: simulated rigid (a465-paper), T = 7 ms, deadline 3.5 ms, lockstep, safe mode: brake: "
        "zero-velocity hold after 5 consecutive misses (35 ms of held torque at most) or without a client; limits "
        "|tau| <= [39.5, 66.08, 39.5] N m, |dtau/dt| <= 10000 N m/s",
        "forcectl serve: waiting for a client (no session: the robot is idle, braked)",
        f"forcectl serve: session with 127.0.0.1:{s_port}"]
    assert "command 0 received: the clock runs" in err
    assert "SAFE MODE at t = 15.0280 s (brake: zero-velocity hold): session ended by the client (test over)" in err
    assert "4 commands applied, 0 late or missing (held), 0 limited, 0 rejected, 0 malformed, 0 foreign" in err
    rows = (tmp_path / "robot.csv").read_text().splitlines()
    assert rows[0] == "k,t,wall,status,safe_mode,consecutive_misses,late_total,max_abs_qdot,tau1,tau2,tau3," \
                      "cmd1,cmd2,cmd3"
    first = rows[1].split(",")
    assert first[:2] == ["0", "15.0"] and first[4] == "0" and [float(v) for v in first[-3:]] == [1.0, 2.0, 3.0]
    assert int(rows[5].split(",")[4]) == 1  # sample 4: the brake


def test_the_impairments_validate_and_count(scenario):
    for name in ("drop", "corrupt", "truncate", "duplicate", "reorder", "spoof"):
        with pytest.raises(ValueError, match=rf"^{name} must lie in \[0, 1\) \(got 1.0\)$"):
            Impairment(**{name: 1.0})
        with pytest.raises(ValueError, match=rf"^{name} must lie in \[0, 1\) \(got -0.1\)$"):
            Impairment(**{name: -0.1})
        assert Impairment(**{name: 0.0}).rng is not None
    for kw in ({"delay": -1e-3}, {"delay_fraction": 1.5}, {"delay_fraction": -0.5}):
        with pytest.raises(ValueError, match="^delay must be >= 0 and delay_fraction in \\[0, 1\\]$"):
            Impairment(**kw)
    Impairment(delay_fraction=1.0), Impairment(delay_fraction=0.0), Impairment(delay=0.0)
    none = Impairment()
    assert not none.active and not none.mangles and none.mangle(b"abc", "in") == [b"abc"]
    assert not none.drops() and none.delays() == 0.0
    assert none.summary() == "0 packets dropped, 0 commands delayed"
    for kw in ({"drop": 0.1}, {"delay": 0.01}, {"corrupt": 0.1}, {"truncate": 0.1}, {"duplicate": 0.1},
               {"reorder": 0.1}):
        assert Impairment(**kw).active
    assert not Impairment(spoof=0.5).mangles and not Impairment(drop=0.5).mangles
    data = bytes(range(50))
    imp = Impairment(corrupt=0.999999, seed=1)
    for _ in range(20):
        (got,) = imp.mangle(data, "out")
        diff = np.unpackbits(np.frombuffer(got, np.uint8) ^ np.frombuffer(data, np.uint8))
        assert len(got) == len(data) and diff.sum() == 1  # exactly one bit flipped
    assert imp.mangled["corrupted"] == 20 and imp.summary().endswith("20 corrupted")
    imp = Impairment(truncate=0.999999, seed=2)
    lengths = {len(imp.mangle(data, "in")[0]) for _ in range(200)}
    assert max(lengths) < len(data) and min(lengths) == 0 and imp.mangled["truncated"] == 200
    imp = Impairment(duplicate=0.999999)
    assert imp.mangle(b"x", "in") == [b"x", b"x"] and imp.mangled["duplicated"] == 1
    imp = Impairment(reorder=0.999999)
    assert imp.mangle(b"a", "in") == [] and imp.mangle(b"b", "out") == []  # held per direction
    assert imp.mangle(b"c", "in") == [b"c", b"a"] and imp.mangle(b"d", "out") == [b"d", b"b"]
    assert imp.mangled["reordered"] == 2
    imp = Impairment(drop=0.5, delay=0.25, delay_fraction=0.5, seed=3)
    drops = sum(imp.drops() for _ in range(1000))
    delays = [imp.delays() for _ in range(1000)]
    assert drops == imp.dropped and 400 < drops < 600 and set(delays) == {0.0, 0.25}
    assert imp.delayed == delays.count(0.25) and 400 < imp.delayed < 600
    assert imp.summary() == f"{drops} packets dropped, {imp.delayed} commands delayed"


def test_the_servers_limits_line_shows_one_value_or_every_joint():
    assert _fmt(np.array([39.5, 39.5, 39.5])) == "39.5"
    assert _fmt(np.array([39.5, 66.08, 1e4])) == "[39.5, 66.08, 10000]"


def test_a_real_time_robot_says_so_and_the_warm_up_leaves_the_robot_at_its_start(scenario):
    out = io.StringIO()
    srv = RobotServer(scenario, stream=out, max_misses=3, torque_limit=20.0)  # warm_up=True: two throwaway samples
    try:
        assert srv.robot.k == 0 and srv.robot.applied_total == 0
        m = srv.robot.measure()
        assert m.seq == 0 and np.array_equal(m.q, SimulatedRobot(scenario).measure().q)
        srv.say("x")
        assert out.getvalue() == "forcectl serve: x\n"

        def stop():
            raise _Stop

        srv._wait_for_client = stop
        with pytest.raises(_Stop):
            srv.serve()
        assert out.getvalue().splitlines()[1] == (
            "forcectl serve: simulated rigid (a465-paper), T = 7 ms, deadline 3.5 ms, real time, safe mode: brake: "
            "zero-velocity hold after 3 consecutive misses (21 ms of held torque at most) or without a client; "
            "limits |tau| <= 20 N m, |dtau/dt| <= 10000 N m/s")
        assert srv.limits == {"torque_limit": 20.0, "torque_rate_limit": None, "max_hold": 0.1}
        r = srv._new_robot()
        assert r.max_misses == 3 and r.torque_limit.tolist() == [20.0] * 3 and not r.lockstep
    finally:
        srv.sock.close()


def test_a_delayed_command_is_held_back_and_the_wait_ends_when_it_is_due(link):
    srv = link.srv
    srv.impair = Impairment(delay=0.05, delay_fraction=1.0)
    link.send(cmd(2, [1.0, 2.0, 3.0]), datagram(8, seq=1))  # a command is delayed, a ping is not
    t0 = time.monotonic()
    got = srv._recv_all()
    assert [P.unpack_header(d)[0].type for d, _ in got] == [P.MsgType.PING] and srv.impair.delayed == 1
    srv._wait(t0 + 1.0)
    waited = time.monotonic() - t0
    assert 0.04 < waited < 0.5
    got = srv._recv_all()
    assert [P.unpack_header(d)[0].seq for d, _ in got] == [2]


class _Stop(Exception):
    pass


def test_each_hello_after_a_session_starts_a_new_one_with_a_new_token_from_the_start(scenario, monkeypatch):
    import sys

    class Out(io.StringIO):
        flushed = 0

        def flush(self):
            Out.flushed += 1

    stdout = Out()
    monkeypatch.setattr(sys, "stdout", stdout)
    srv = RobotServer(scenario, lockstep=True, warm_up=False, stream=io.StringIO(), brake_time=0.1,
                      lockstep_timeout=0.05)
    waits = {"n": 0}
    real_wait = srv._wait_for_client

    def wait_for_client():
        waits["n"] += 1
        if waits["n"] == 3:
            raise _Stop
        return real_wait()

    srv._wait_for_client = wait_for_client
    th = threading.Thread(target=lambda: pytest.raises(_Stop, srv.serve), daemon=True)
    th.start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(5.0)
    tokens, robots = [], []
    try:
        for session in range(2):
            s.sendto(datagram(1), srv.address)
            h, _ = P.unpack_header(s.recv(65536))
            assert h.type == P.MsgType.WELCOME
            tokens.append(h.token)
            h, payload = P.unpack_header(s.recv(65536))
            m = P.unpack_measurement(h, payload, 3, 1)
            assert (h.seq, m.t, m.late_total) == (0, 15.0, 0)  # the robot restarted from the initial state
            robots.append(srv.robot)
            s.sendto(datagram(4, struct.pack("<3d", 1.0, 2.0, 3.0), seq=0, token=h.token), srv.address)
            s.sendto(datagram(6, b"done", token=h.token), srv.address)
            while P.unpack_header(s.recv(65536))[0].type != P.MsgType.BYE:
                pass
            end = time.monotonic() + 5
            while srv.sessions < session + 1:
                assert time.monotonic() < end
                time.sleep(0.01)
        th.join(5)
        assert not th.is_alive()
    finally:
        s.close()
    assert srv.sessions == 2 and tokens[0] != tokens[1] and 0 not in tokens and robots[0] is not robots[1]
    assert stdout.getvalue() == f"listening on udp://{srv.address[0]}:{srv.address[1]}\n" and Out.flushed >= 1


def test_between_sessions_datagrams_that_are_not_the_protocol_are_counted(link):
    srv = link.srv
    assert srv._header(b"FCTL") is None and srv._header(datagram(4)[:-1] + b"\0") is None
    assert srv.malformed == 2
    assert srv._header(datagram(8, seq=5)).seq == 5 and srv.malformed == 2


def test_the_robot_announces_its_own_brake_once_and_logs_every_sample(link):
    srv, r = link.srv, link.srv.robot
    tau = np.array([1.0, -2.0, 3.0])
    srv._step(link.addr, tau, 100.0)
    for k in range(1, 5):  # misses 1..4: held, no brake yet
        srv._step(link.addr, None, 100.0 + k)
        assert link.replies(wait=0.01) == []
    srv._step(link.addr, None, 105.0)  # the 5th consecutive miss: the robot brakes and says so, twice
    reason = "5 consecutive commands late or missing (deadline 3.5 ms after each measurement)"
    got = link.replies()
    assert [(h.type, h.seq, h.token, p) for h, p in got] == [(P.MsgType.SAFE, 6, TOKEN, reason.encode())] * 2
    srv._step(link.addr, None, 106.0)
    srv._step(link.addr, tau, 107.0)
    assert link.replies(wait=0.02) == []  # braking: nothing more to announce
    rows = srv._rows
    assert [row[0] for row in rows] == list(range(8)) and [row[2] for row in rows] == [100.0 + k for k in range(8)]
    assert [row[1] for row in rows] == [15.0 + k * 0.007 for k in range(8)]
    assert [row[4] for row in rows] == [0] * 5 + [1] * 3 and [row[5] for row in rows] == [0, 1, 2, 3, 4, 5, 5, 5]
    assert [row[6] for row in rows] == [0, 1, 2, 3, 4, 5, 5, 5]
    assert rows[0][3] == int(Status.CMD_APPLIED) and rows[1][3] == int(Status.CMD_HELD)
    assert list(rows[1][-3:]) == tau.tolist() and list(rows[1][8:11]) == tau.tolist()  # held: τ and command
    assert rows[-1][7] == float(np.max(np.abs(r.plant.truth().qdot))) > 0  # after the sample's step


def test_outgoing_faults_touch_measurements_only_and_the_truth_is_sent_when_asked(link, scenario):
    srv, addr = link.srv, link.addr
    srv._publish(addr)
    got = link.replies()
    assert [(h.type, h.flags) for h, _ in got] == [(P.MsgType.MEAS, P.HAS_TRUTH)] * P.COPIES
    srv.impair = Impairment(duplicate=0.999999)
    srv._publish(addr)
    assert len(link.replies()) == 2 * P.COPIES and srv.impair.mangled["duplicated"] == P.COPIES
    srv._engage(addr, "test")  # SAFE: never dropped, duplicated or held back
    assert [h.type for h, _ in link.replies()] == [P.MsgType.SAFE] * 2
    srv.impair = Impairment(reorder=0.999999)
    srv._publish(addr)
    # the first copy is held back and delivered behind the second (held per direction: "out" here)
    assert len(link.replies()) == P.COPIES and srv.impair.mangled["reordered"] == 1
    assert srv.impair._held == {"in": None, "out": None}
    srv.impair = Impairment(drop=0.999999)
    srv._publish(addr)
    srv._send(P.pack_text(P.MsgType.BYE, "x", 0.0), addr)
    assert [h.type for h, _ in link.replies()] == [P.MsgType.BYE] and srv.impair.dropped == P.COPIES
    quiet = Link(scenario, truth=False)
    try:
        quiet.srv._publish(quiet.addr)
        got = quiet.replies()
        assert [h.flags for h, _ in got] == [0] * P.COPIES
        assert P.unpack_measurement(got[0][0], memoryview(got[0][1]), 3, 1).truth is None
    finally:
        quiet.close()


def test_a_spoofed_command_has_another_token_and_is_never_applied(link):
    srv = link.srv
    srv.impair = Impairment(spoof=0.999999, seed=4)
    (data, src), = srv._spoof(link.addr)
    h, payload = P.unpack_header(data)
    assert src == link.addr and (h.type, h.seq, h.t) == (P.MsgType.CMD, 0, 15.0)
    assert h.token not in (0, TOKEN) and P.unpack_command(payload, 3).tolist() == [1000.0] * 3
    assert srv.impair.mangled["spoofed"] == 1
    c, _ = link.handle(0, cmd(0, [1.0, 2.0, 3.0]))  # the client's command is taken, the spoofed one counted
    assert c.tolist() == [1.0, 2.0, 3.0] and srv.foreign == 1 and srv.impair.mangled["spoofed"] == 2
    srv.impair = Impairment(spoof=0.0)
    assert srv._spoof(link.addr) == []
    srv.impair = Impairment(spoof=0.5, seed=9)
    n = sum(len(srv._spoof(link.addr)) for _ in range(400))
    assert 150 < n < 250 and srv.impair.mangled["spoofed"] == n


def test_incoming_faults_touch_commands_only_and_every_waiting_datagram_is_read(link):
    srv = link.srv
    srv.impair = Impairment(duplicate=0.999999)
    link.send(cmd(1, [1.0, 1.0, 1.0]), datagram(8, seq=9), cmd(2, [2.0, 2.0, 2.0]))
    got = [P.unpack_header(d)[0] for d, _ in srv._recv_all()]  # all of them in one call, commands twice
    assert [(h.type, h.seq) for h in got] == [(P.MsgType.CMD, 1)] * 2 + [(P.MsgType.PING, 9)] + \
        [(P.MsgType.CMD, 2)] * 2
    srv.impair = Impairment(corrupt=0.999999)
    c, _ = link.handle(0, cmd(0, [1.0, 2.0, 3.0]), datagram(8, seq=3))
    assert c is None and srv.malformed == 1 and [h.seq for h, _ in link.replies()] == [3]  # the ping intact
    srv.impair = Impairment(drop=0.999999)
    link.send(cmd(0, [1.0, 2.0, 3.0]), datagram(8, seq=4), cmd(0, [1.0, 2.0, 3.0]))
    got = [P.unpack_header(d)[0] for d, _ in srv._recv_all()]
    assert [(h.type, h.seq) for h in got] == [(P.MsgType.PING, 4)] and srv.impair.dropped == 2
    # delayed commands come out in the order they came, also when due at the same instant
    srv.impair = Impairment(delay=0.02, delay_fraction=1.0)
    link.send(cmd(7, [1.0, 1.0, 1.0]), cmd(6, [1.0, 1.0, 1.0]), cmd(5, [1.0, 1.0, 1.0]))
    assert srv._recv_all() == [] and srv.impair.delayed == 3
    time.sleep(0.03)
    assert [P.unpack_header(d)[0].seq for d, _ in srv._recv_all()] == [7, 6, 5]
    # a measurement asked for again is an outgoing measurement: the injected loss applies to it
    srv.impair = Impairment(drop=0.999999)
    srv._sent[0] = P.pack_measurement(srv.robot.measure(), 0.0, token=TOKEN)
    link.handle(0, datagram(10, seq=0, token=TOKEN))
    assert link.replies() == [] and srv.impair.dropped == 1


def test_a_datagram_from_another_address_does_not_end_the_batch(link):
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        link.send(cmd(0, [9.0, 9.0, 9.0]), sock=other)
        c, _ = link.handle(0, cmd(0, [1.0, 2.0, 3.0]))
        assert c.tolist() == [1.0, 2.0, 3.0]
    finally:
        other.close()
