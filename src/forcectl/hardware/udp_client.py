"""The network adapter: the robot-interface contract over the UDP protocol of :mod:`.protocol`.

This is also the worked example of an adapter for one's own robot driver (README, "Deploying on a
robot"): each of the five methods maps onto what the driver offers — here datagrams, on a real arm
the vendor's library (a callback with the robot state, a torque command, a stop call). It also has
the optional ``request(seq)`` of the contract (RESEND: ask again for a lost measurement).

Every datagram it receives is checked (:mod:`.protocol`: checksum, size, type) and must carry the
session token of WELCOME; anything else is dropped and counted (``malformed``, ``foreign``).
"""
from __future__ import annotations

import socket
import time
from urllib.parse import urlparse

import numpy as np

from forcectl.errors import ForcectlError
from forcectl.hardware.interface import RobotInfo, RobotMeasurement
from forcectl.hardware.protocol import (COPIES, MsgType, ProtocolError, pack_command, pack_header, pack_text, unpack_header,
                                        unpack_measurement, unpack_text, unpack_welcome)

__all__ = ["RobotConnectionError", "UdpRobotClient", "parse_robot_url"]


class RobotConnectionError(ForcectlError):
    """The robot does not answer (connect) or a URL that cannot be used."""


def parse_robot_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` → (host, port).

    Raises
    ------
    RobotConnectionError
        Another scheme, or no host or port.
    """
    u = urlparse(url)
    if u.scheme != "udp" or not u.hostname or u.port is None:
        raise RobotConnectionError(f"--robot {url!r}: expected udp://HOST:PORT or sim")
    return u.hostname, int(u.port)


class UdpRobotClient:
    """A robot behind ``forcectl serve`` (or anything speaking protocol version 2).

    Parameters
    ----------
    host, port
        The robot's address.
    connect_timeout
        How long :meth:`connect` waits for WELCOME (s; HELLO is repeated every 0.2 s).
    """

    def __init__(self, host: str, port: int, *, connect_timeout: float = 10.0) -> None:
        self.addr = (host, port)
        self.connect_timeout = connect_timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.connect(self.addr)
        self.info: RobotInfo | None = None
        self.last_seq = -1
        self.skipped = 0
        self.malformed = 0
        self.foreign = 0
        self.token = 0
        self.safe_reason: str | None = None
        self.bye_reason: str | None = None
        self._last_cmd: bytes | None = None

    @classmethod
    def from_url(cls, url: str, **kw) -> "UdpRobotClient":
        return cls(*parse_robot_url(url), **kw)

    def _recv(self, timeout: float) -> bytes | None:
        self.sock.settimeout(max(timeout, 1e-6))
        try:
            return self.sock.recv(65536)
        except (socket.timeout, BlockingIOError):
            return None
        except ConnectionRefusedError:  # ICMP port unreachable: nobody listens there (now)
            time.sleep(min(timeout, 0.01))
            return None

    def connect(self) -> RobotInfo:
        """HELLO until WELCOME (the robot then publishes measurement 0).

        Raises
        ------
        RobotConnectionError
            No WELCOME within ``connect_timeout`` s.
        """
        end = time.monotonic() + self.connect_timeout
        while time.monotonic() < end:
            self.sock.send(pack_header(MsgType.HELLO, stamp=time.monotonic()))
            until = min(end, time.monotonic() + 0.2)
            while time.monotonic() < until:
                data = self._recv(until - time.monotonic())
                if data is None:
                    continue
                try:
                    h, payload = unpack_header(data)
                except ProtocolError:
                    self.malformed += 1
                    continue
                if h.type == MsgType.WELCOME:
                    self.info = unpack_welcome(payload)
                    self.token = h.token
                    return self.info
                if h.type == MsgType.BYE:
                    raise RobotConnectionError(f"robot at udp://{self.addr[0]}:{self.addr[1]} refused: "
                                               f"{unpack_text(payload)}")
        raise RobotConnectionError(f"no robot answered at udp://{self.addr[0]}:{self.addr[1]} within "
                                   f"{self.connect_timeout:g} s")

    def read(self, timeout: float) -> RobotMeasurement | None:
        """The newest measurement newer than the last one returned, or None after ``timeout`` s.

        Older measurements still queued are skipped (counted in ``skipped``, attached to the one
        returned as its ``skipped`` list); SAFE and BYE set
        ``safe_reason`` / ``bye_reason``. In lockstep the last command is repeated every 50 ms while
        waiting (the robot then re-sends a lost measurement).
        """
        assert self.info is not None, "connect() first"
        end = time.monotonic() + timeout
        best: RobotMeasurement | None = None
        resend = time.monotonic() + 0.05
        polled = False
        while True:
            now = time.monotonic()
            wait = 0.0 if best is not None else end - now
            if best is None and wait <= 0:
                if polled:
                    return None
                polled = True  # a zero timeout still takes what is already there
            if self.info.lockstep and best is None:
                wait = min(wait, max(resend - now, 0.0))
            data = self._recv(wait) if wait > 0 else self._poll()
            if data is None:
                if best is not None:
                    return best
                if self.info.lockstep and time.monotonic() >= resend and self._last_cmd is not None:
                    self.sock.send(self._last_cmd)
                    resend = time.monotonic() + 0.05
                continue
            t_rx = time.monotonic()
            try:
                h, payload = unpack_header(data)
                if h.token != self.token:
                    if h.type != MsgType.WELCOME:  # a repeated WELCOME of this session carries the token too
                        self.foreign += 1
                    continue
                if h.type == MsgType.MEAS:
                    if h.seq <= self.last_seq:
                        continue
                    m = unpack_measurement(h, payload, self.info.n, self.info.m)
                    m.t_receive = t_rx
                    if best is not None:
                        self.skipped += 1
                        m.skipped = best.skipped + [best]
                        best.skipped = []
                    best = m
                    self.last_seq = m.seq
                elif h.type == MsgType.SAFE:
                    self.safe_reason = unpack_text(payload)
                    if best is None:
                        return None  # the robot braked: no need to wait for a measurement that says so
                elif h.type == MsgType.BYE:
                    self.bye_reason = unpack_text(payload)
                    if best is None:
                        return None
            except ProtocolError:
                self.malformed += 1

    def _poll(self) -> bytes | None:
        self.sock.setblocking(False)
        try:
            return self.sock.recv(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return None
        finally:
            self.sock.setblocking(True)

    def write(self, seq: int, tau: np.ndarray) -> None:
        assert self.info is not None, "connect() first"
        t = self.info.t_start + seq * self.info.T
        self._last_cmd = pack_command(seq, t, tau, time.monotonic(), token=self.token)
        for _ in range(1 if self.info.lockstep else COPIES):
            try:
                self.sock.send(self._last_cmd)
            except ConnectionRefusedError:
                pass

    def request(self, seq: int) -> None:
        """Ask the robot to send measurement ``seq`` again (RESEND; it keeps its last 64)."""
        try:
            self.sock.send(pack_header(MsgType.RESEND, seq, stamp=time.monotonic(), token=self.token))
        except OSError:
            pass

    def brake(self, reason: str) -> None:
        for _ in range(3):  # datagrams may be lost; the robot takes the first
            try:
                self.sock.send(pack_text(MsgType.BRAKE, reason, time.monotonic(), token=self.token))
            except OSError:
                pass

    def ping(self, timeout: float = 0.5) -> float | None:
        """Round-trip time (s) of a PING, or None (between sessions or during one)."""
        stamp = time.monotonic()
        self.sock.send(pack_header(MsgType.PING, 0xFFFF, 0.0, stamp))
        end = stamp + timeout
        while time.monotonic() < end:
            data = self._recv(end - time.monotonic())
            if data is None:
                continue
            try:
                h, _ = unpack_header(data)
            except ProtocolError:
                continue
            if h.type == MsgType.PONG and h.stamp == stamp:
                return time.monotonic() - stamp
        return None

    def close(self) -> None:
        for _ in range(2):
            try:
                self.sock.send(pack_text(MsgType.BYE, "client closed the session", time.monotonic(),
                                         token=self.token))
            except OSError:
                pass
        self.sock.close()
