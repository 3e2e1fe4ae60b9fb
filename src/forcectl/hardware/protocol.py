"""The forcectl robot wire protocol, version 2: struct-packed binary datagrams over UDP.

Every datagram is one message: a 36-byte header, a payload and a 4-byte checksum, all little-endian::

    header  <4s B B H I d d Q> magic b"FCTL" | version (2) | type | flags | seq (uint32) |
                               t (float64, the robot's time of the sample, s) |
                               stamp (float64, the sender's time.monotonic() when sent, s) |
                               token (uint64, the session token; 0 in HELLO and PING/PONG)
    payload                    as below
    trailer <I>                CRC-32 (zlib.crc32) of header and payload

The **checksum** catches every corrupted datagram of up to 32 flipped bits and any single burst of
up to 32 bits (CRC-32's guarantees); a datagram whose checksum does not match is dropped before it
is parsed. The **session token** is a random 64-bit number the robot draws for each session
(:func:`secrets.randbits`) and sends in WELCOME; every later message of the session carries it, in
both directions, and a message with another token is dropped (and counted) by either end: a
second sender that did not receive WELCOME (a stale client, a test tool, a spoofed source
address) cannot command the robot, and the client never takes a measurement of another session.
Neither is cryptographic: on an untrusted network, put the link on a dedicated interface or VLAN.

=====  ==========  =========  ==============================================================
type   name        direction  payload
=====  ==========  =========  ==============================================================
1      HELLO       C → S      empty: start a session (the robot restarts from the scenario's
                              initial state)
2      WELCOME     S → C      <H H d d d B H 16s 64s> n, m, T, t_start, deadline, lockstep,
                              max_misses, scenario digest (ASCII), robot name (UTF-8, NUL-padded)
3      MEAS        S → C      seq = k, t = t_k; <I I> status bits, late commands so far; then
                              float64 arrays q[n], λ_meas[m], F_meas[3], τ_applied_prev[n],
                              τ_cmd_prev[n]; with flag HAS_TRUTH the simulator's truth:
                              q[n], q̇[n], λ[m], φ[m], x[3], F[3], drift
4      CMD         C → S      seq = the measurement answered, t = its t_k; float64 τ[n] (N·m)
5      BRAKE       C → S      UTF-8 reason: enter the safe mode now
6      BYE         C ↔ S      UTF-8 reason: the session ends (the robot brakes)
7      SAFE        S → C      UTF-8 reason: the robot entered its safe mode
8      PING        C → S      empty; answered at once by PONG with the same seq and stamp
9      PONG        S → C      echo of PING (round-trip latency)
10     RESEND      C → S      empty: send measurement ``seq`` again (the robot keeps its last
                              64; the client's request for a lost first measurement)
=====  ==========  =========  ==============================================================

In real time every MEAS and every CMD is sent :data:`COPIES` times, back to back (a loss of one copy
costs nothing: at 10 % independent loss a sample's measurement or command is lost with 1 %
probability instead of 10 %); the receiver takes the first and drops the rest (an older or equal
sequence number). In lockstep one copy is sent (a lost one is asked for again).

A receiver drops datagrams with a bad checksum, another magic or version, an unknown type, or a
size that does not match n and m (counted as malformed), and messages with another session token
(counted as foreign). Sequence numbers wrap at 2³²; a session is far shorter.
"""
from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from forcectl.plants.base import PlantState
from forcectl.hardware.interface import RobotInfo, RobotMeasurement, Status

__all__ = ["VERSION", "MAGIC", "MsgType", "HEADER", "ProtocolError", "Header", "pack_header", "unpack_header",
           "pack_welcome", "unpack_welcome", "pack_measurement", "unpack_measurement", "pack_command",
           "unpack_command", "pack_text", "unpack_text", "HAS_TRUTH", "CRC", "seal", "token_of", "COPIES"]

VERSION = 2
MAGIC = b"FCTL"
HEADER = struct.Struct("<4sBBHIddQ")
#: the checksum trailer: CRC-32 of everything before it
CRC = struct.Struct("<I")
_WELCOME = struct.Struct("<HHdddBH16s64s")
_MEAS_HEAD = struct.Struct("<II")
#: copies of each MEAS and CMD sent in real time
COPIES = 2
#: header flag of MEAS: the simulator's truth follows the measurement
HAS_TRUTH = 1


class MsgType(enum.IntEnum):
    HELLO = 1
    WELCOME = 2
    MEAS = 3
    CMD = 4
    BRAKE = 5
    BYE = 6
    SAFE = 7
    PING = 8
    PONG = 9
    RESEND = 10


class ProtocolError(ValueError):
    """A datagram that is not a valid message of this protocol version."""


@dataclass(frozen=True)
class Header:
    type: MsgType
    flags: int
    seq: int
    t: float
    stamp: float
    token: int = 0


def seal(body: bytes) -> bytes:
    """``body`` with its CRC-32 trailer appended."""
    return body + CRC.pack(zlib.crc32(body))


def pack_header(kind: MsgType, seq: int = 0, t: float = 0.0, stamp: float = 0.0, flags: int = 0,
                token: int = 0, payload: bytes = b"") -> bytes:
    """A whole datagram: header, ``payload`` and the checksum."""
    return seal(HEADER.pack(MAGIC, VERSION, int(kind), flags, seq & 0xFFFFFFFF, t, stamp, token) + payload)


def token_of(data: bytes) -> int | None:
    """The session token of a datagram (None when it is too short to hold a header)."""
    if len(data) < HEADER.size:
        return None
    return int.from_bytes(data[HEADER.size - 8:HEADER.size], "little")


def unpack_header(data: bytes) -> tuple[Header, memoryview]:
    """The header and the payload of a datagram, after its checksum was verified.

    Raises
    ------
    ProtocolError
        Too short, a checksum that does not match, wrong magic, another version or an unknown type.
    """
    if len(data) < HEADER.size + CRC.size:
        raise ProtocolError(f"datagram of {len(data)} bytes is shorter than the {HEADER.size}-byte header and "
                            f"the {CRC.size}-byte checksum")
    body = memoryview(data)[:-CRC.size]
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    if zlib.crc32(body) != crc:
        raise ProtocolError("checksum mismatch (a corrupted or truncated datagram)")
    magic, version, kind, flags, seq, t, stamp, token = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this end speaks {VERSION}")
    try:
        mt = MsgType(kind)
    except ValueError:
        raise ProtocolError(f"unknown message type {kind}") from None
    return Header(mt, flags, seq, t, stamp, token), body[HEADER.size:]


def pack_welcome(info: RobotInfo, stamp: float, token: int = 0) -> bytes:
    body = _WELCOME.pack(info.n, info.m, info.T, info.t_start, info.deadline, int(info.lockstep), info.max_misses,
                         info.scenario_digest.encode("ascii")[:16], info.name.encode("utf-8")[:64])
    return pack_header(MsgType.WELCOME, stamp=stamp, token=token, payload=body)


def unpack_welcome(payload: memoryview) -> RobotInfo:
    if len(payload) != _WELCOME.size:
        raise ProtocolError(f"WELCOME payload of {len(payload)} bytes, expected {_WELCOME.size}")
    n, m, T, t0, dl, ls, mm, dg, name = _WELCOME.unpack(payload)
    return RobotInfo(n=n, m=m, T=T, t_start=t0, deadline=dl, lockstep=bool(ls), max_misses=mm,
                     scenario_digest=dg.rstrip(b"\0").decode("ascii", "replace"),
                     name=name.rstrip(b"\0").decode("utf-8", "replace"))


def _meas_size(n: int, m: int, truth: bool) -> int:
    base = _MEAS_HEAD.size + 8 * (n + m + 3 + 2 * n)
    return base + (8 * (2 * n + 2 * m + 7) if truth else 0)


def pack_measurement(meas: RobotMeasurement, stamp: float, truth: bool = True, token: int = 0) -> bytes:
    tr = meas.truth if truth else None
    parts = [meas.q, meas.force, meas.force_vector, meas.tau_applied_prev, meas.tau_cmd_prev]
    if tr is not None:
        drift = tr.extra.get("drift", np.nan)
        parts += [tr.q, tr.qdot, tr.lam, tr.phi, tr.x, tr.force, np.array([drift], float)]
    arr = np.concatenate([np.asarray(p, dtype="<f8").reshape(-1) for p in parts])
    return pack_header(MsgType.MEAS, meas.seq, meas.t, stamp, HAS_TRUTH if tr is not None else 0, token,
                       _MEAS_HEAD.pack(int(meas.status), meas.late_total) + arr.tobytes())


def unpack_measurement(h: Header, payload: memoryview, n: int, m: int) -> RobotMeasurement:
    truth = bool(h.flags & HAS_TRUTH)
    size = _meas_size(n, m, truth)
    if len(payload) != size:
        raise ProtocolError(f"MEAS payload of {len(payload)} bytes, expected {size} for n = {n}, m = {m}")
    status, late = _MEAS_HEAD.unpack_from(payload)
    a = np.frombuffer(payload, dtype="<f8", offset=_MEAS_HEAD.size).astype(float)
    i = 0

    def take(k: int) -> np.ndarray:
        nonlocal i
        out = a[i:i + k]
        i += k
        return out

    q, lam, fv, ta, tc = take(n), take(m), take(3), take(n), take(n)
    st = None
    if truth:
        tq, tqd, tl, tp, tx, tf, drift = take(n), take(n), take(m), take(m), take(3), take(3), take(1)
        extra = {} if np.isnan(drift[0]) else {"drift": float(drift[0])}
        st = PlantState(t=h.t, q=tq, qdot=tqd, lam=tl, phi=tp, x=tx, force=tf, extra=extra)
    return RobotMeasurement(seq=h.seq, t=h.t, q=q, force=lam, force_vector=fv, status=Status(status),
                            tau_applied_prev=ta, tau_cmd_prev=tc, late_total=late, truth=st)


def pack_command(seq: int, t: float, tau: np.ndarray, stamp: float, token: int = 0) -> bytes:
    return pack_header(MsgType.CMD, seq, t, stamp, token=token, payload=np.asarray(tau, dtype="<f8").tobytes())


def unpack_command(payload: memoryview, n: int) -> np.ndarray:
    if len(payload) != 8 * n:
        raise ProtocolError(f"CMD payload of {len(payload)} bytes, expected {8 * n} for n = {n}")
    return np.frombuffer(payload, dtype="<f8").astype(float)


def pack_text(kind: MsgType, text: str, stamp: float, seq: int = 0, t: float = 0.0, token: int = 0) -> bytes:
    return pack_header(kind, seq, t, stamp, token=token, payload=text.encode("utf-8")[:1024])


def unpack_text(payload: memoryview) -> str:
    return bytes(payload).decode("utf-8", "replace")
