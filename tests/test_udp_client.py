"""The network adapter (forcectl.hardware.udp_client) against a robot written here with ``struct`` and ``zlib``.

The "robot" is a bare UDP socket of the test that reads the client's datagrams and answers with
datagrams built by hand from the protocol's specification, so that what the client sends (HELLO,
commands with their copies, RESEND, BRAKE, BYE, PING) and what it takes (only this session's
measurements, newest first, the older ones attached as skipped) are checked on the bytes.
"""
from __future__ import annotations

import socket
import struct
import time
import zlib

import numpy as np
import pytest

from forcectl.hardware import protocol as P
from forcectl.hardware.interface import RobotInfo
from forcectl.hardware.udp_client import (
    RobotConnectionError,
    UdpRobotClient,
    parse_robot_url,
)

HEAD = "<4sBBHIddQ"
TOKEN = 0xABCD_EF01_2345_6789


def datagram(kind: int, payload: bytes = b"", *, seq: int = 0, t: float = 0.0, stamp: float = 0.0, flags: int = 0,
             token: int = 0) -> bytes:
    body = struct.pack(HEAD, b"FCTL", 2, kind, flags, seq, t, stamp, token) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def welcome(lockstep: bool, token: int = TOKEN) -> bytes:
    return datagram(2, struct.pack("<HHdddBH16s64s", 2, 1, 0.01, 5.0, 0.004, int(lockstep), 3, b"d" * 16, b"bot"),
                    token=token)


def meas(seq: int, token: int = TOKEN, q0: float = 0.0) -> bytes:
    """A measurement of a robot with n = 2, m = 1, without truth: q = (q0 + seq, 1), λ = 2, F, τ's."""
    arrays = [q0 + seq, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    return datagram(3, struct.pack("<II", 2, 0) + struct.pack("<10d", *arrays), seq=seq, t=5.0 + 0.01 * seq,
                    token=token)


class Robot:
    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.peer = None

    def recv(self, wait: float = 0.5) -> tuple[P.Header, bytes]:
        self.sock.settimeout(wait)
        d, self.peer = self.sock.recvfrom(65536)
        h, payload = P.unpack_header(d)
        return h, bytes(payload)

    def learn(self, client: UdpRobotClient) -> None:
        """The client's address, from an empty datagram it sends (before its HELLO)."""
        client.sock.send(b"")
        self.sock.settimeout(0.5)
        _, self.peer = self.sock.recvfrom(65536)

    def drain(self, wait: float = 0.05) -> list[tuple[P.Header, bytes]]:
        out = []
        while True:
            try:
                out.append(self.recv(wait))
            except TimeoutError:
                return out

    def send(self, *data: bytes) -> None:
        for d in data:
            self.sock.sendto(d, self.peer)
        time.sleep(0.002)


@pytest.fixture
def robot():
    r = Robot()
    yield r
    r.sock.close()


def _connected(robot, lockstep=False) -> UdpRobotClient:
    c = UdpRobotClient("127.0.0.1", robot.port, connect_timeout=2.0)
    robot.learn(c)  # the answer is queued before connect() reads it
    robot.send(b"garbage", welcome(lockstep))
    info = c.connect()
    h, payload = robot.recv()
    assert h.type == P.MsgType.HELLO and h.token == 0 and payload == b""
    assert c.malformed == 1 and c.token == TOKEN
    assert info == RobotInfo(n=2, m=1, T=0.01, t_start=5.0, deadline=0.004, lockstep=lockstep, name="bot",
                             max_misses=3, scenario_digest="d" * 16)
    return c


def test_robot_urls():
    assert parse_robot_url("udp://10.0.0.2:7001") == ("10.0.0.2", 7001)
    assert parse_robot_url("udp://robot.local:1") == ("robot.local", 1)
    for bad in ("tcp://h:1", "udp://:5", "udp://h", "h:5", "sim"):
        with pytest.raises(RobotConnectionError) as e:
            parse_robot_url(bad)
        assert str(e.value) == f"--robot {bad!r}: expected udp://HOST:PORT or sim"
    c = UdpRobotClient.from_url("udp://127.0.0.1:9", connect_timeout=0.25)
    assert c.addr == ("127.0.0.1", 9) and c.connect_timeout == 0.25
    c.sock.close()
    assert UdpRobotClient("127.0.0.1", 9).connect_timeout == 10.0


def test_a_client_that_never_connected_brakes_and_closes_with_token_zero(robot):
    c = UdpRobotClient("127.0.0.1", robot.port)
    assert (c.token, c.info, c.last_seq, c.skipped, c.malformed, c.foreign) == (0, None, -1, 0, 0, 0)
    c.brake("before the session")
    c.close()
    got = robot.drain()
    assert [(h.type, h.token, p) for h, p in got] == [(P.MsgType.BRAKE, 0, b"before the session")] * 3 + \
        [(P.MsgType.BYE, 0, b"client closed the session")] * 2


def test_connect_repeats_hello_every_200_ms_then_gives_up_naming_the_robot(robot):
    c = UdpRobotClient("127.0.0.1", robot.port, connect_timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(RobotConnectionError) as e:
        c.connect()
    took = time.monotonic() - t0
    assert str(e.value) == f"no robot answered at udp://127.0.0.1:{robot.port} within 0.5 s" and took >= 0.5
    hellos = robot.drain()
    # at t = 0, 0.2, 0.4 (a loaded machine may skip the last): never closer than 0.2 s
    assert [h.type for h, _ in hellos] == [P.MsgType.HELLO] * len(hellos) and 2 <= len(hellos) <= 3
    assert all(b[0].stamp - a[0].stamp >= 0.2 - 1e-6 for a, b in zip(hellos, hellos[1:]))
    c.sock.close()


def test_connect_refused_with_the_robots_words(robot):
    c = UdpRobotClient("127.0.0.1", robot.port, connect_timeout=2.0)
    robot.learn(c)
    robot.send(datagram(6, b"robot busy: another client has the session"))
    with pytest.raises(RobotConnectionError) as e:
        c.connect()
    assert str(e.value) == (f"robot at udp://127.0.0.1:{robot.port} refused: robot busy: another client has the "
                            f"session")
    c.sock.close()


def test_read_returns_the_newest_of_this_session_and_attaches_the_older(robot):
    c = _connected(robot)
    with pytest.raises(AssertionError, match=r"^connect\(\) first$"):
        UdpRobotClient("127.0.0.1", robot.port).read(0.0)
    with pytest.raises(AssertionError, match=r"^connect\(\) first$"):
        UdpRobotClient("127.0.0.1", robot.port).write(0, np.zeros(2))
    robot.send(meas(0))
    t0 = time.monotonic()
    m = c.read(1.0)
    assert time.monotonic() - t0 < 0.5  # a measurement waiting is returned at once, not after the timeout
    assert (m.seq, m.t, m.q.tolist(), m.force.tolist(), m.tau_cmd_prev.tolist(), m.skipped) == \
        (0, 5.0, [0.0, 1.0], [2.0], [8.0, 9.0], [])
    assert m.t_receive <= time.monotonic() and c.last_seq == 0
    robot.send(meas(1, token=TOKEN ^ 1), meas(2, token=0), welcome(False, token=5), b"FCTL-not-a-datagram",
               meas(0), meas(1), meas(2), meas(3), meas(1))
    m = c.read(1.0)
    assert m.seq == 3 and [s.seq for s in m.skipped] == [1, 2] and all(s.skipped == [] for s in m.skipped)
    assert (c.skipped, c.foreign, c.malformed) == (2, 2, 2)  # a stray WELCOME is not counted as foreign
    assert c.read(0.0) is None and c.last_seq == 3  # the late duplicate of 1 is never returned
    robot.send(meas(4))
    assert c.read(0.0).seq == 4  # a zero timeout still takes what is there
    polls = []
    real_poll = c._poll
    c._poll = lambda: (polls.append(1), real_poll())[1]
    t0 = time.monotonic()
    assert c.read(0.1) is None and time.monotonic() - t0 >= 0.1
    assert len(polls) <= 1  # it waits in recv (blocking), it does not spin on polls
    c._poll = real_poll
    robot.send(meas(5), datagram(7, b"brake: 3 misses", token=TOKEN))
    assert c.read(1.0).seq == 5 and c.safe_reason == "brake: 3 misses"  # SAFE after a measurement: it is returned
    robot.send(datagram(7, b"second", token=TOKEN))
    t0 = time.monotonic()
    assert c.read(5.0) is None and time.monotonic() - t0 < 1.0 and c.safe_reason == "second"
    robot.send(datagram(6, b"over", token=TOKEN ^ 3))
    assert c.read(0.05) is None and c.bye_reason is None and c.foreign == 3
    robot.send(datagram(6, b"over", token=TOKEN))
    t0 = time.monotonic()
    assert c.read(5.0) is None and time.monotonic() - t0 < 1.0 and c.bye_reason == "over"
    c.sock.close()


def test_commands_carry_the_sample_its_time_and_the_token_in_copies(robot):
    c = _connected(robot)
    c.write(7, np.array([1.5, -2.5]))
    got = robot.drain()
    assert len(got) == P.COPIES and got[0] == got[1]
    h, payload = got[0]
    assert (h.type, h.seq, h.t, h.token) == (P.MsgType.CMD, 7, 5.0 + 7 * 0.01, TOKEN)
    assert struct.unpack("<2d", payload) == (1.5, -2.5)
    t0 = time.monotonic()
    c.request(5)
    c.brake("operator stop")
    c.close()
    got = robot.drain()
    assert t0 <= got[0][0].stamp <= time.monotonic()  # the sender's monotonic clock when sent
    assert [(h.type, h.seq, h.token, p) for h, p in got] == \
        [(P.MsgType.RESEND, 5, TOKEN, b"")] + [(P.MsgType.BRAKE, 0, TOKEN, b"operator stop")] * 3 + \
        [(P.MsgType.BYE, 0, TOKEN, b"client closed the session")] * 2


def test_in_lockstep_one_copy_and_the_last_command_repeated_every_50_ms_while_waiting(robot):
    c = _connected(robot, lockstep=True)
    robot.send(meas(0))
    assert c.read(1.0).seq == 0
    c.write(0, np.array([3.0, 4.0]))
    first = robot.drain(0.02)
    assert len(first) == 1
    t0 = time.monotonic()
    assert c.read(0.23) is None and time.monotonic() - t0 >= 0.23
    again = robot.drain(0.02)
    # at 50, 100, 150, 200 ms (a loaded machine may miss one), never more often
    assert 2 <= len(again) <= 4 and all(a == first[0] for a in again)
    c.sock.close()


def test_ping_measures_the_round_trip_of_its_own_stamp(robot):
    import threading

    c = UdpRobotClient("127.0.0.1", robot.port)
    t0 = time.monotonic()
    assert c.ping() is None and time.monotonic() - t0 >= 0.5  # 0.5 s by default
    h, payload = robot.recv()
    assert datagram(8, seq=0xFFFF, stamp=h.stamp) == P.pack_header(P.MsgType.PING, 0xFFFF, 0.0, h.stamp) and \
        (h.type, h.seq, h.t, h.token, payload) == (P.MsgType.PING, 0xFFFF, 0.0, 0, b"")

    def answer(right: bool):
        h, _ = robot.recv(2.0)
        robot.send(b"junk", datagram(9, stamp=h.stamp + 1.0), datagram(6, seq=h.seq, stamp=h.stamp))
        if right:
            robot.send(datagram(9, seq=h.seq, stamp=h.stamp))

    for right in (False, True):
        th = threading.Thread(target=answer, args=(right,))
        th.start()
        rtt = c.ping(0.3)
        th.join()
        if right:
            assert rtt is not None and 0.0 < rtt < 0.3
        else:  # a PONG of another stamp, a BYE of the right one: no answer to this ping
            assert rtt is None
    c.sock.close()
