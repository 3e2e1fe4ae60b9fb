"""``forcectl serve``: a scenario's plant as a robot on the wire (hardware in the loop without hardware).

The server owns a :class:`~forcectl.hardware.simrobot.SimulatedRobot` (the scenario's rigid,
compliant or MuJoCo plant with its sensor and actuator models) and speaks the protocol of
:mod:`forcectl.hardware.protocol` on UDP. As a real robot, **it keeps the clock**:

* A session starts with a client's HELLO: the robot is rebuilt at the scenario's initial state,
  answers WELCOME and publishes measurement 0. The clock starts when the command for it arrives
  (so that the client's start-up costs no deadline): sample k ≥ 1 is published at
  w_k = a_0 + (k − 1)T + (T − deadline), a_0 the arrival of command 0, from ``time.monotonic()``.
* After publishing sample k the robot takes the latest command for k that arrives within
  ``deadline`` s, applies it over [t_k, t_k + T) and integrates. A command that is late or missing
  is counted and the previous command is held; a command that arrives after its deadline is
  counted as a late arrival and dropped.
* **Safe mode** (the brake of :class:`~forcectl.hardware.simrobot.SimulatedRobot`: a zero-velocity
  hold, gravity compensated): after ``max_misses`` consecutive late or missing commands (which is
  also what happens when the client disappears: no client, no commands), on a BRAKE message or on
  BYE. The server says why on stderr and with a SAFE message. Once the robot is at rest
  (|q̇| < 1e-3 rad/s) or has braked for ``brake_time`` s, the session ends; the next HELLO starts a
  new one (``once``: the server exits instead).
* With ``lockstep`` the robot waits for each command instead of keeping the clock (as simulators
  do for hardware-in-the-loop tests); a command missing for ``lockstep_timeout`` s engages the
  brake. A repeated command for the previous sample makes it re-send the current measurement (the
  client's retry when a measurement was lost).

* **Every datagram is checked** (:mod:`.protocol`): a bad checksum, a wrong size or type is dropped
  and counted as malformed; a message without the session's token (drawn at random for each
  session and sent in WELCOME) is dropped and counted as foreign; a command the robot rejects (not
  finite) counts as missing. None of them is ever applied. A command for another sample than the
  one published (a duplicate of an earlier one, a reordered or delayed one) is a late arrival,
  dropped. The commands it takes pass the robot's torque and torque-rate limits
  (:class:`~forcectl.hardware.simrobot.SimulatedRobot`).
* **Warm-up**: before it listens, the server builds a throwaway robot and steps it twice, so that
  every compiled kernel of the plant is loaded before a client's clock starts.

:class:`Impairment` injects faults for tests, from a seeded generator: it drops outgoing
measurements and incoming commands with probability ``drop``, delays a fraction of incoming
commands by ``delay`` s, flips one random bit (``corrupt``), truncates (``truncate``), duplicates
(``duplicate``) or holds back behind the next datagram (``reorder``) datagrams of both directions
with the given probabilities, and injects commands with a wrong session token from the client's own
address (``spoof``: the fraction of samples that get one, with a torque of 1000 N·m per joint).
"""
from __future__ import annotations

import heapq
import secrets
import select
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from forcectl.hardware.protocol import (COPIES, MsgType, ProtocolError, pack_command, pack_header, pack_measurement,
                                        pack_text, pack_welcome, unpack_command, unpack_header, unpack_text)
from forcectl.hardware.simrobot import MAX_HOLD, SimulatedRobot

__all__ = ["Impairment", "RobotServer"]


@dataclass
class Impairment:
    """Network faults injected by the server (for tests; all off by default).

    Attributes
    ----------
    drop
        Probability of dropping each outgoing measurement and each incoming command.
    delay
        Delay (s) added to a delayed incoming command.
    delay_fraction
        Fraction of incoming commands that are delayed.
    corrupt, truncate, duplicate, reorder
        Probability of flipping one bit of, truncating, duplicating, holding back (behind the next
        datagram) each datagram, both directions.
    spoof
        Fraction of samples for which a command with a wrong session token is injected from the
        client's address.
    seed
        Seed of the fault generator.
    """

    drop: float = 0.0
    delay: float = 0.0
    delay_fraction: float = 1.0
    corrupt: float = 0.0
    truncate: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    spoof: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "truncate", "duplicate", "reorder", "spoof"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must lie in [0, 1) (got {v})")
        if self.delay < 0 or not 0.0 <= self.delay_fraction <= 1.0:
            raise ValueError("delay must be >= 0 and delay_fraction in [0, 1]")
        self.rng = np.random.default_rng(self.seed)
        self.dropped = 0
        self.delayed = 0
        self.mangled = {"corrupted": 0, "truncated": 0, "duplicated": 0, "reordered": 0, "spoofed": 0}
        self._held: dict[str, bytes | None] = {"in": None, "out": None}

    @property
    def active(self) -> bool:
        return self.drop > 0 or self.delay > 0 or self.mangles

    @property
    def mangles(self) -> bool:
        return self.corrupt > 0 or self.truncate > 0 or self.duplicate > 0 or self.reorder > 0

    def mangle(self, data: bytes, way: str) -> list[bytes]:
        """The datagrams to deliver in place of ``data`` (direction ``way``: 'in' or 'out')."""
        if not self.mangles:
            return [data]
        rng, out = self.rng, []
        if self.corrupt > 0 and rng.random() < self.corrupt:
            b = bytearray(data)
            i = int(rng.integers(len(b) * 8))
            b[i // 8] ^= 1 << (i % 8)
            data = bytes(b)
            self.mangled["corrupted"] += 1
        if self.truncate > 0 and rng.random() < self.truncate:
            data = data[:int(rng.integers(len(data)))]
            self.mangled["truncated"] += 1
        held = self._held[way]
        if self.reorder > 0 and held is None and rng.random() < self.reorder:
            self._held[way] = data  # delivered behind the next datagram
            self.mangled["reordered"] += 1
            return []
        out.append(data)
        if self.duplicate > 0 and rng.random() < self.duplicate:
            out.append(data)
            self.mangled["duplicated"] += 1
        if held is not None:
            out.append(held)
            self._held[way] = None
        return out

    def summary(self) -> str:
        parts = [f"{self.dropped} packets dropped", f"{self.delayed} commands delayed"]
        return ", ".join(parts + [f"{v} {k}" for k, v in self.mangled.items() if v])

    def drops(self) -> bool:
        if self.drop > 0 and bool(self.rng.random() < self.drop):
            self.dropped += 1
            return True
        return False

    def delays(self) -> float:
        if self.delay > 0 and self.rng.random() < self.delay_fraction:
            self.delayed += 1
            return self.delay
        return 0.0


def _fmt(a: np.ndarray) -> str:
    return f"{a[0]:g}" if np.all(a == a[0]) else "[" + ", ".join(f"{v:g}" for v in a) + "]"


class RobotServer:
    """The simulated robot of ``scenario`` on UDP (see the module docstring).

    Parameters
    ----------
    scenario
        The resolved scenario (``--set`` overrides applied).
    host, port
        Where to listen (port 0: any free port; see :attr:`address`).
    lockstep
        Wait for every command instead of keeping the clock.
    deadline
        Seconds after publishing a sample by which its command must arrive (default T/2).
    max_misses
        Consecutive late or missing commands that engage the brake.
    once
        Exit after the first session.
    brake_time
        Longest brake before a session ends (s).
    impairment
        Network faults to inject.
    log
        Where to write the per-sample robot log (CSV) at the end of each session.
    truth
        Send the simulator's truth with every measurement (for the client's log).
    torque_limit, torque_rate_limit, max_hold
        The robot's limits (see :class:`~forcectl.hardware.simrobot.SimulatedRobot`).
    warm_up
        Step a throwaway robot twice before listening (loads the compiled kernels).
    """

    def __init__(self, scenario: Any, *, host: str = "127.0.0.1", port: int = 0, lockstep: bool = False,
                 deadline: float | None = None, max_misses: int = 5, once: bool = False, brake_time: float = 2.0,
                 lockstep_timeout: float = 2.0, start_timeout: float = 5.0, impairment: Impairment | None = None,
                 log: str | Path | None = None, truth: bool = True, stream: TextIO | None = None,
                 torque_limit: Any = None, torque_rate_limit: Any = None, max_hold: float = MAX_HOLD,
                 warm_up: bool = True) -> None:
        self.scenario = scenario
        self.lockstep = lockstep
        self.deadline = deadline
        self.max_misses = max_misses
        self.limits = {"torque_limit": torque_limit, "torque_rate_limit": torque_rate_limit, "max_hold": max_hold}
        self.once = once
        self.brake_time = brake_time
        self.lockstep_timeout = lockstep_timeout
        self.start_timeout = start_timeout
        self.impair = impairment or Impairment()
        self.log_path = Path(log) if log is not None else None
        self.truth = truth
        self.stream = stream or sys.stderr
        self.robot = self._new_robot()  # checks the settings before the port is taken
        if warm_up:
            self._warm_up()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.token = 0
        self.foreign = 0
        self._sent: dict[int, bytes] = {}  # seq -> the last 64 measurements sent (RESEND)
        self.malformed = 0
        self.sessions = 0
        self._delayed: list[tuple[float, int, bytes, Any]] = []
        self._n_delayed = 0
        self._rows: list[tuple] = []
        self.late_arrivals = 0
        self.overruns = 0

    def _new_robot(self) -> SimulatedRobot:
        return SimulatedRobot(self.scenario, deadline=self.deadline, max_misses=self.max_misses,
                              lockstep=self.lockstep, **self.limits)

    def _warm_up(self) -> None:
        """Two samples of a throwaway robot (its first steps load the plant's compiled kernels), and the
        packing of a measurement."""
        w = self._new_robot()
        for _ in range(2):
            pack_measurement(w.measure(), 0.0, truth=self.truth)
            w.apply(w._tau_cmd.copy())

    def say(self, text: str) -> None:
        self.stream.write(f"forcectl serve: {text}\n")
        self.stream.flush()

    # ------------------------------------------------------------------ transport
    def _send(self, data: bytes, addr, droppable: bool = False) -> None:
        if droppable and self.impair.drops():
            return
        for d in (self.impair.mangle(data, "out") if droppable else [data]):
            try:
                self.sock.sendto(d, addr)
            except OSError:
                pass  # the client may be gone; the robot's clock does not wait for it

    def _recv_all(self) -> list[tuple[bytes, Any]]:
        """Every datagram waiting (impairment applied to commands), plus delayed ones now due."""
        out = []
        now = time.monotonic()
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if len(data) > 5 and data[5] == MsgType.CMD and self.impair.active:  # byte 5: the type
                if self.impair.drops():
                    continue
                d = self.impair.delays()
                if d > 0:
                    self._n_delayed += 1
                    heapq.heappush(self._delayed, (now + d, self._n_delayed, data, addr))
                    continue
                out.extend((x, addr) for x in self.impair.mangle(data, "in"))
                continue
            out.append((data, addr))
        while self._delayed and self._delayed[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._delayed)
            out.append((data, addr))
        return out

    def _wait(self, until: float) -> None:
        """Block until a datagram arrives, a delayed one is due, or ``until`` (monotonic)."""
        now = time.monotonic()
        t = until
        if self._delayed:
            t = min(t, self._delayed[0][0])
        if t > now:
            select.select([self.sock], [], [], t - now)

    # ------------------------------------------------------------------ serving
    def serve(self, gc_frozen: bool = False) -> int:
        """Serve sessions until interrupted (or one, with ``once``). Returns the exit status (0).

        ``gc_frozen``: the garbage collector frozen during each session (``--realtime``)."""
        from forcectl.hardware.realtime import GcPaused

        host, port = self.address
        r = self.robot
        self.say(f"{r.info.name}, T = {1e3 * r.T:g} ms, deadline "
                 f"{1e3 * r.deadline:g} ms, {'lockstep' if self.lockstep else 'real time'}, safe mode: "
                 f"{r.info.safe_mode} after {self.max_misses} consecutive misses ({1e3 * self.max_misses * r.T:g} ms "
                 f"of held torque at most) or without a client; limits |tau| <= {_fmt(r.torque_limit)} N m, "
                 f"|dtau/dt| <= {_fmt(r.torque_rate_limit)} N m/s")
        print(f"listening on udp://{host}:{port}", flush=True)
        try:
            while True:
                addr = self._wait_for_client()
                with GcPaused(gc_frozen):
                    self._session(addr)
                self.sessions += 1
                if self.once:
                    return 0
                self.robot = self._new_robot()
        finally:
            self.write_log()
            self.sock.close()

    def _wait_for_client(self):
        self.say("waiting for a client (no session: the robot is idle, braked)")
        while True:
            self._wait(time.monotonic() + 1.0)
            for data, addr in self._recv_all():
                h = self._header(data)
                if h is None:
                    continue
                if h.type == MsgType.PING:
                    self._send(pack_header(MsgType.PONG, h.seq, h.t, h.stamp), addr)
                elif h.type == MsgType.HELLO:
                    return addr

    def _header(self, data: bytes):
        try:
            return unpack_header(data)[0]
        except ProtocolError:
            self.malformed += 1
            return None

    def _publish(self, addr) -> None:
        m = self.robot.measure()
        data = pack_measurement(m, time.monotonic(), truth=self.truth, token=self.token)
        self._sent[m.seq] = data
        self._sent.pop(m.seq - 64, None)
        for _ in range(1 if self.lockstep else COPIES):
            self._send(data, addr, droppable=True)

    def _spoof(self, addr) -> list[tuple[bytes, Any]]:
        """Fault injection: a command for the current sample with a wrong token, 'from' the client."""
        imp = self.impair
        if imp.spoof <= 0 or imp.rng.random() >= imp.spoof:
            return []
        imp.mangled["spoofed"] += 1
        r = self.robot
        token = (self.token ^ int(imp.rng.integers(1, 2 ** 62))) or 1
        return [(pack_command(r.k, r.t, np.full(r.n, 1000.0), time.monotonic(), token=token), addr)]

    def _handle(self, addr, k: int) -> tuple[np.ndarray | None, str | None]:
        """Process waiting datagrams; the command for sample ``k`` (latest) and a BYE reason, if any."""
        cmd = None
        bye = None
        r = self.robot
        for data, src in self._spoof(addr) + self._recv_all():
            try:
                h, payload = unpack_header(data)
            except ProtocolError:
                self.malformed += 1
                continue
            if h.type == MsgType.PING:
                self._send(pack_header(MsgType.PONG, h.seq, h.t, h.stamp), src)
                continue
            if src != addr:
                if h.type == MsgType.HELLO:
                    self._send(pack_text(MsgType.BYE, "robot busy: another client has the session",
                                         time.monotonic()), src)
                continue
            if h.type == MsgType.HELLO:  # the client did not get WELCOME: again
                self._send(pack_welcome(r.info, time.monotonic(), self.token), addr)
                self._publish(addr)
                continue
            if h.token != self.token:
                self.foreign += 1  # not this session's: never applied, never obeyed
                continue
            if h.type == MsgType.RESEND:
                data = self._sent.get(h.seq)
                if data is not None:
                    self._send(data, addr, droppable=True)
                continue
            if h.type == MsgType.CMD:
                try:
                    tau = unpack_command(payload, r.n)
                except ProtocolError:
                    self.malformed += 1
                    continue
                if h.seq == k:
                    cmd = tau
                elif h.seq + 1 == k and self.lockstep:
                    self._publish(addr)  # the client did not get sample k: send it again
                else:
                    self.late_arrivals += 1
            elif h.type == MsgType.BRAKE:
                self._engage(addr, f"brake requested by the client: {unpack_text(payload)}")
            elif h.type == MsgType.BYE:
                bye = unpack_text(payload) or "client ended the session"
        return cmd, bye

    def _engage(self, addr, reason: str) -> None:
        r = self.robot
        if not r.safe_mode:
            r.engage_safe_mode(reason)
            self._announce(addr)

    def _announce(self, addr) -> None:
        r = self.robot
        self.say(f"SAFE MODE at t = {r.t:.4f} s ({r.info.safe_mode}): {r.safe_reason}")
        for _ in range(2):
            self._send(pack_text(MsgType.SAFE, r.safe_reason or "", time.monotonic(), r.k, r.t, self.token), addr)

    def _session(self, addr) -> None:
        r = self.robot
        self._rows = []
        self._sent = {}
        self.token = secrets.randbits(64) or 1
        self.foreign = self.malformed = self.late_arrivals = self.overruns = 0
        self.say(f"session with {addr[0]}:{addr[1]}")
        self._send(pack_welcome(r.info, time.monotonic(), self.token), addr)
        self._publish(addr)
        # sample 0: wait for its command without a deadline (the clock starts with it)
        cmd, bye = self._wait_command(addr, 0, time.monotonic() + self.start_timeout)
        a0 = time.monotonic()
        if cmd is not None:
            self.say("command 0 received: the clock runs")
        elif bye is None:
            self._engage(addr, f"no command within {self.start_timeout:g} s of the first measurement")
        self._step(addr, cmd, a0)
        w1 = a0 + (r.T - r.deadline)
        brake_from = None
        while True:
            k = r.k
            if bye is not None and not r.safe_mode:
                self._engage(addr, f"session ended by the client ({bye})")
            if r.safe_mode:
                brake_from = brake_from if brake_from is not None else time.monotonic()
                if r.at_rest() or time.monotonic() - brake_from > self.brake_time:
                    self.say(f"session over at t = {r.t:.4f} s: robot {'at rest' if r.at_rest() else 'braked'}; "
                             f"{r.applied_total} commands applied, {r.late_total} late or missing (held), "
                             f"{r.limited_total} limited, {r.rejected_total} rejected, {self.malformed} malformed, "
                             f"{self.foreign} foreign (wrong token), "
                             f"{self.late_arrivals} late arrivals, {self.overruns} robot overruns; injected: "
                             f"{self.impair.summary()}")
                    self._send(pack_text(MsgType.BYE, r.safe_reason or "", time.monotonic(), k, r.t, self.token),
                               addr)
                    self.write_log()
                    return
            if self.lockstep:
                self._publish(addr)
                cmd, b = self._wait_command(addr, k, time.monotonic() + self.lockstep_timeout)
                bye = bye or b
                if bye is not None and not r.safe_mode:
                    self._engage(addr, f"session ended by the client ({bye})")
                if cmd is None and not r.safe_mode:
                    self._engage(addr, f"no command for {self.lockstep_timeout:g} s (lockstep)")
                self._step(addr, cmd, time.monotonic())
                continue
            w_k = w1 + (k - 1) * r.T
            now = time.monotonic()
            if now > w_k + r.T:  # the robot itself fell a whole sample behind: re-anchor its clock
                self.overruns += 1
                w1 += now - w_k
                w_k = now
            while now < w_k:
                self._wait(w_k)
                c, b = self._handle(addr, -1)  # any command now is a late arrival (its deadline passed)
                bye = bye or b
                now = time.monotonic()
            self._publish(addr)
            cmd = None
            deadline = w_k + r.deadline
            while True:
                c, b = self._handle(addr, k)
                if c is not None:
                    cmd = c
                bye = bye or b
                if time.monotonic() >= deadline:
                    break
                self._wait(deadline)
            self._step(addr, cmd, w_k)

    def _wait_command(self, addr, k: int, until: float):
        while True:
            cmd, bye = self._handle(addr, k)
            if cmd is not None or bye is not None or time.monotonic() >= until:
                return cmd, bye
            self._wait(until)

    def _step(self, addr, cmd, wall: float) -> None:
        r = self.robot
        was_safe = r.safe_mode
        k, t = r.k, r.t
        r.apply(cmd)
        if r.safe_mode and not was_safe:
            self._announce(addr)
        tr = r.plant.truth()
        self._rows.append((k, t, wall, int(r._status_prev), int(r.safe_mode), r.consecutive_misses, r.late_total,
                           float(np.max(np.abs(tr.qdot))), *r._tau_applied.tolist(), *r._tau_cmd.tolist()))

    def write_log(self) -> None:
        """The per-sample robot log of the last session (CSV), if ``log`` was given."""
        if self.log_path is None or not self._rows:
            return
        n = self.robot.n
        header = ["k", "t", "wall", "status", "safe_mode", "consecutive_misses", "late_total", "max_abs_qdot"] + \
                 [f"tau{i + 1}" for i in range(n)] + [f"cmd{i + 1}" for i in range(n)]
        tmp = self.log_path.with_name(self.log_path.name + ".tmp")
        with open(tmp, "w") as f:
            f.write(",".join(header) + "\n")
            for row in self._rows:
                f.write(",".join(repr(v) if isinstance(v, float) else str(v) for v in row) + "\n")
        tmp.replace(self.log_path)
