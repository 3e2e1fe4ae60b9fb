"""The wire protocol (forcectl.hardware.protocol), byte by byte against its specification.

Every datagram here is also built by hand with :mod:`struct` and :func:`zlib.crc32` from the layout
in the module docstring (36-byte header ``<4s B B H I d d Q``, payload, CRC-32 trailer ``<I``, all
little-endian), not with the module's own packers: an encoder and a decoder that agree with each other
but not with the specification (a field swapped, a wrong order of the arrays, a truncation at another
length) fail here. The error messages are matched whole: they are what a user sees of a dropped
datagram.
"""
from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest

from forcectl.hardware import protocol as P
from forcectl.hardware.interface import RobotInfo, RobotMeasurement, Status
from forcectl.plants.base import PlantState

#: the header of the specification, spelled out field by field
HEAD = "<" + "4s" + "B" + "B" + "H" + "I" + "d" + "d" + "Q"


def datagram(kind: int, payload: bytes = b"", *, seq: int = 0, t: float = 0.0, stamp: float = 0.0, flags: int = 0,
             token: int = 0, magic: bytes = b"FCTL", version: int = 2) -> bytes:
    """A datagram as the specification writes it: header, payload, CRC-32 of both."""
    body = struct.pack(HEAD, magic, version, kind, flags, seq, t, stamp, token) + payload
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def f8(*arrays) -> bytes:
    return b"".join(struct.pack(f"<{len(a)}d", *a) for a in arrays)


def test_the_constants_are_those_of_the_specification():
    assert (P.VERSION, P.MAGIC, P.COPIES, P.HAS_TRUTH) == (2, b"FCTL", 2, 1)
    assert P.HEADER.size == 36 == struct.calcsize(HEAD) and P.CRC.size == 4
    assert {t.name: t.value for t in P.MsgType} == {"HELLO": 1, "WELCOME": 2, "MEAS": 3, "CMD": 4, "BRAKE": 5,
                                                     "BYE": 6, "SAFE": 7, "PING": 8, "PONG": 9, "RESEND": 10}
    assert P.Header(P.MsgType.PING, 0, 1, 0.0, 0.0).token == 0


def test_header_and_checksum_are_the_specifications_bytes():
    tok = 0x0123_4567_89AB_CDEF
    got = P.pack_header(P.MsgType.RESEND, seq=41, t=15.287, stamp=1234.5, flags=3, token=tok, payload=b"abc")
    assert got == datagram(10, b"abc", seq=41, t=15.287, stamp=1234.5, flags=3, token=tok)
    assert got[-4:] == struct.pack("<I", zlib.crc32(got[:-4])) and P.seal(b"xyz") == b"xyz" + struct.pack(
        "<I", zlib.crc32(b"xyz"))
    assert P.pack_header(P.MsgType.HELLO) == datagram(1)  # every default is 0
    # the sample number wraps at 2^32 on the wire (uint32), it is never refused
    assert P.pack_header(P.MsgType.CMD, seq=2 ** 32 + 5) == datagram(4, seq=5)
    assert P.pack_header(P.MsgType.CMD, seq=-1) == datagram(4, seq=2 ** 32 - 1)
    h, payload = P.unpack_header(datagram(9, b"\x01\x02", seq=2 ** 32 - 1, t=-2.5, stamp=7.25, flags=0xFFFF,
                                          token=2 ** 64 - 1))
    assert h == P.Header(P.MsgType.PONG, 0xFFFF, 2 ** 32 - 1, -2.5, 7.25, 2 ** 64 - 1)
    assert bytes(payload) == b"\x01\x02"


def test_the_token_is_read_from_bytes_28_to_36():
    tok = 0xFEDC_BA98_7654_3210
    d = datagram(4, f8([1.0]), token=tok)
    assert d[28:36] == struct.pack("<Q", tok) and P.token_of(d) == tok
    assert P.token_of(d[:36]) == tok  # a bare header holds the token
    assert P.token_of(d[:35]) is None and P.token_of(b"") is None
    assert P.token_of(datagram(1)) == 0


def test_an_empty_payload_is_the_shortest_valid_datagram():
    d = datagram(8, seq=3)
    assert len(d) == 40
    h, payload = P.unpack_header(d)
    assert (h.type, h.seq, len(payload)) == (P.MsgType.PING, 3, 0)
    for size in (0, 1, 35, 36, 39):
        with pytest.raises(P.ProtocolError) as e:
            P.unpack_header(d[:size])
        assert str(e.value) == (f"datagram of {size} bytes is shorter than the 36-byte header and the 4-byte "
                                f"checksum")


@pytest.mark.parametrize("make, message", [
    (lambda: datagram(4, magic=b"FCTX"), "bad magic b'FCTX'"),
    (lambda: datagram(4, version=1), "protocol version 1, this end speaks 2"),
    (lambda: datagram(4, version=3), "protocol version 3, this end speaks 2"),
    (lambda: datagram(0), "unknown message type 0"),
    (lambda: datagram(11), "unknown message type 11"),
    (lambda: datagram(4, f8([1.0]))[:-1] + b"\x00", "checksum mismatch (a corrupted or truncated datagram)"),
    (lambda: datagram(4, f8([1.0]))[:-5] + datagram(4, f8([1.0]))[-4:],
     "checksum mismatch (a corrupted or truncated datagram)"),
])
def test_a_datagram_that_is_not_this_protocol_is_refused_with_its_reason(make, message):
    with pytest.raises(P.ProtocolError) as e:
        P.unpack_header(make())
    assert str(e.value) == message


def test_the_checksum_is_verified_before_the_header_is_read():
    # a datagram of another protocol with a bad checksum is a checksum error, not "bad magic"
    d = bytearray(datagram(4, magic=b"ABCD"))
    d[-1] ^= 0x80
    with pytest.raises(P.ProtocolError, match="^checksum mismatch"):
        P.unpack_header(bytes(d))
    # the checksum covers the header too: flip a bit of the token, recompute nothing
    d = bytearray(datagram(4, f8([2.0, 3.0]), token=5))
    d[30] ^= 1
    with pytest.raises(P.ProtocolError, match="^checksum mismatch"):
        P.unpack_header(bytes(d))


def test_a_command_is_n_float64_after_the_header():
    tau = [1.5, -2.25, 3.0e-300]
    got = P.pack_command(77, 15.539, np.array(tau), 99.0, token=12345)
    assert got == datagram(4, f8(tau), seq=77, t=15.539, stamp=99.0, token=12345)
    h, payload = P.unpack_header(datagram(4, f8([0.5, -0.25]), seq=8, token=3))
    back = P.unpack_command(payload, 2)
    assert back.tolist() == [0.5, -0.25] and back.dtype == np.float64
    back[0] = 7.0  # the receiver's own array, not a view of the datagram
    for n, size in ((3, 16), (1, 16)):
        with pytest.raises(P.ProtocolError) as e:
            P.unpack_command(payload, n)
        assert str(e.value) == f"CMD payload of {size} bytes, expected {8 * n} for n = {n}"


def _meas(truth: PlantState | None, n: int = 3, m: int = 2) -> RobotMeasurement:
    a = lambda k, s: np.arange(k, dtype=float) + s
    return RobotMeasurement(seq=70000, t=15.49, q=a(n, 0.125), force=a(m, 40.5), force_vector=a(3, -1.0),
                            status=Status.CMD_HELD | Status.SATURATED | Status.LOCKSTEP,
                            tau_applied_prev=a(n, 10.0), tau_cmd_prev=a(n, 20.0), late_total=3_000_000_000,
                            truth=truth)


def _truth(n: int = 3, m: int = 2, extra=None) -> PlantState:
    a = lambda k, s: np.arange(k, dtype=float) + s
    return PlantState(t=15.49, q=a(n, 100.0), qdot=a(n, 200.0), lam=a(m, 300.0), phi=a(m, -1e-6), x=a(3, 400.0),
                      force=a(3, 500.0), extra={"drift": 2.5e-7} if extra is None else extra)


def test_a_measurement_with_truth_is_laid_out_as_the_specification_says():
    n, m = 3, 2
    meas, tr = _meas(_truth()), _truth()
    arrays = f8(meas.q, meas.force, meas.force_vector, meas.tau_applied_prev, meas.tau_cmd_prev,
                tr.q, tr.qdot, tr.lam, tr.phi, tr.x, tr.force, [2.5e-7])
    status = int(Status.CMD_HELD | Status.SATURATED | Status.LOCKSTEP)
    spec = datagram(3, struct.pack("<II", status, 3_000_000_000) + arrays, seq=70000, t=15.49, stamp=8.5, flags=1,
                    token=2 ** 63 + 1)
    assert P.pack_measurement(meas, 8.5, token=2 ** 63 + 1) == spec
    assert len(spec) == 36 + 8 + 8 * (n + m + 3 + 2 * n) + 8 * (2 * n + 2 * m + 7) + 4
    h, payload = P.unpack_header(spec)
    back = P.unpack_measurement(h, payload, n, m)
    assert (back.seq, back.t, back.status, back.late_total) == (70000, 15.49, Status(status), 3_000_000_000)
    for name in ("q", "force", "force_vector", "tau_applied_prev", "tau_cmd_prev"):
        assert np.array_equal(getattr(back, name), getattr(meas, name)), name
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(back.truth, name), getattr(tr, name)), name
    assert back.truth.t == 15.49 and back.truth.extra == {"drift": 2.5e-7}
    back.q[0] = back.truth.q[0] = -1.0  # the receiver's own arrays
    # the truth is sent only when asked and when there is one; without it the flag is clear
    short = datagram(3, struct.pack("<II", status, 3_000_000_000) + arrays[:8 * (n + m + 3 + 2 * n)], seq=70000,
                     t=15.49, stamp=8.5)
    assert P.pack_measurement(meas, 8.5, truth=False) == short == P.pack_measurement(_meas(None), 8.5)
    h, payload = P.unpack_header(short)
    back = P.unpack_measurement(h, payload, n, m)
    assert back.truth is None and np.array_equal(back.tau_cmd_prev, meas.tau_cmd_prev)


def test_a_truth_without_drift_travels_as_nan_and_comes_back_without_it():
    meas = _meas(_truth(extra={}))
    d = P.pack_measurement(meas, 0.0)
    assert struct.unpack("<d", d[-12:-4])[0] != struct.unpack("<d", d[-12:-4])[0]  # NaN in the drift slot
    back = P.unpack_measurement(*P.unpack_header(d), 3, 2)
    assert back.truth.extra == {}
    meas = _meas(_truth(extra={"drift": 0.0, "other": 1.0}))  # only the drift crosses the wire
    assert P.unpack_measurement(*P.unpack_header(P.pack_measurement(meas, 0.0)), 3, 2).truth.extra == {"drift": 0.0}


def test_the_truth_flag_is_one_bit_of_the_flags():
    n, m = 1, 1
    head = struct.pack("<II", 0, 0)
    plain = f8([1.0], [2.0], [3.0, 4.0, 5.0], [6.0], [7.0])
    # another flag bit set, HAS_TRUTH clear: no truth follows
    back = P.unpack_measurement(*P.unpack_header(datagram(3, head + plain, flags=2)), n, m)
    assert back.truth is None and back.force_vector.tolist() == [3.0, 4.0, 5.0]
    truth = f8([8.0], [9.0], [10.0], [11.0], [12.0, 13.0, 14.0], [15.0, 16.0, 17.0], [18.0])
    back = P.unpack_measurement(*P.unpack_header(datagram(3, head + plain + truth, flags=3)), n, m)
    assert back.truth.x.tolist() == [12.0, 13.0, 14.0] and back.truth.extra == {"drift": 18.0}


@pytest.mark.parametrize("flags, n, m, delta", [(0, 3, 2, -8), (0, 3, 2, 8), (1, 3, 2, -8), (0, 2, 2, 0),
                                                (0, 3, 1, 0), (1, 3, 3, 0)])
def test_a_measurement_of_another_size_is_refused(flags, n, m, delta):
    meas = _meas(_truth() if flags else None)
    body = P.pack_measurement(meas, 0.0)[36:-4]
    if delta < 0:
        body = body[:delta]
    elif delta > 0:
        body += b"\0" * delta
    expected = 8 + 8 * (n + m + 3 + 2 * n) + (8 * (2 * n + 2 * m + 7) if flags else 0)
    h, payload = P.unpack_header(datagram(3, body, flags=flags))
    with pytest.raises(P.ProtocolError) as e:
        P.unpack_measurement(h, payload, n, m)
    assert str(e.value) == f"MEAS payload of {len(body)} bytes, expected {expected} for n = {n}, m = {m}"


def test_welcome_is_the_specifications_record():
    info = RobotInfo(n=7, m=2, T=0.001, t_start=15.0, deadline=0.0004, lockstep=True, name="simulated robot é",
                     max_misses=9, scenario_digest="0123456789abcdef")
    body = struct.pack("<HHdddBH16s64s", 7, 2, 0.001, 15.0, 0.0004, 1, 9, b"0123456789abcdef",
                       "simulated robot é".encode())
    assert P.pack_welcome(info, 3.5, token=99) == datagram(2, body, stamp=3.5, token=99)
    h, payload = P.unpack_header(datagram(2, body, token=99))
    assert P.unpack_welcome(payload) == info
    # lockstep false; a name longer than 64 bytes is cut (a cut inside a character decodes as U+FFFD); a
    # digest longer than 16 characters is cut
    long = RobotInfo(n=3, m=0, T=0.007, t_start=0.0, deadline=0.0035, lockstep=False, name="é" * 40,
                     max_misses=5, scenario_digest="0123456789abcdef-and-more")
    d = P.pack_welcome(long, 0.0)
    assert len(d) == 36 + 2 + 2 + 24 + 1 + 2 + 16 + 64 + 4
    back = P.unpack_welcome(P.unpack_header(d)[1])
    assert back.lockstep is False and back.name == "é" * 32 and back.scenario_digest == "0123456789abcdef"
    odd = struct.pack("<HHdddBH16s64s", 3, 0, 0.007, 0.0, 0.0035, 0, 5, b"ab\xffcd", b"arm \xc3")
    back = P.unpack_welcome(P.unpack_header(datagram(2, odd))[1])
    assert back.scenario_digest == "ab\ufffdcd" and back.name == "arm \ufffd"
    for size in (len(body) - 1, len(body) + 1):
        with pytest.raises(P.ProtocolError) as e:
            P.unpack_welcome(memoryview(body + b"\0")[:size])
        assert str(e.value) == f"WELCOME payload of {size} bytes, expected {len(body)}"


def test_text_messages_are_utf8_cut_at_1024_bytes():
    got = P.pack_text(P.MsgType.SAFE, "brake: ü", 4.0, seq=12, t=15.084, token=6)
    assert got == datagram(7, "brake: ü".encode(), seq=12, t=15.084, stamp=4.0, token=6)
    assert P.pack_text(P.MsgType.BYE, "x" * 2000, 0.0) == datagram(6, b"x" * 1024)
    assert P.unpack_text(memoryview(b"why: \xe2\x82")) == "why: \ufffd"
    assert P.unpack_text(memoryview("Δτ".encode())) == "Δτ"


def test_floats_cross_the_wire_bit_for_bit():
    vals = [math.pi, -0.0, 5e-324, 1.7976931348623157e308, math.inf, -math.inf]
    back = P.unpack_command(P.unpack_header(P.pack_command(1, 0.0, np.array(vals), 0.0))[1], len(vals))
    assert [struct.pack("<d", v) for v in back] == [struct.pack("<d", v) for v in vals]


def test_integer_inputs_are_sent_as_float64_and_an_unset_token_is_zero():
    """A caller's list of ints (τ = [1, 2, 3]) is encoded as the float64 of the specification, never as int64."""
    assert P.pack_command(2, 15.014, [1, -2, 3], 0.5) == datagram(4, f8([1.0, -2.0, 3.0]), seq=2, t=15.014, stamp=0.5)
    meas = RobotMeasurement(seq=1, t=15.007, q=[1, 2], force=[3], force_vector=[4, 5, 6], status=Status.OK,
                            tau_applied_prev=[7, 8], tau_cmd_prev=[9, 10])
    assert P.pack_measurement(meas, 0.0) == datagram(3, struct.pack("<II", 0, 0) + f8(range(1, 11)), seq=1,
                                                     t=15.007)
    info = RobotInfo(n=1, m=0, T=0.001, t_start=0.0, deadline=0.0005)
    assert P.token_of(P.pack_welcome(info, 0.0)) == 0 and P.token_of(P.pack_text(P.MsgType.BYE, "", 0.0)) == 0


def test_names_and_digests_keep_every_character_but_the_nul_padding():
    info = RobotInfo(n=1, m=0, T=0.001, t_start=0.0, deadline=0.0005, name="FRANKA X\x00\x00", scenario_digest="ABCX")
    back = P.unpack_welcome(P.unpack_header(P.pack_welcome(info, 0.0))[1])
    assert back.name == "FRANKA X" and back.scenario_digest == "ABCX"


# ---------------------------------------------------------------------- round trips (moved from test_realtime.py)
def test_protocol_round_trip_is_exact():
    rng = np.random.default_rng(0)
    n, m = 3, 1
    tr = PlantState(t=15.007, q=rng.normal(size=n), qdot=rng.normal(size=n), lam=rng.normal(size=m),
                    phi=rng.normal(size=m), x=rng.normal(size=3), force=rng.normal(size=3), extra={"drift": 1e-9})
    meas = RobotMeasurement(seq=7, t=15.049, q=rng.normal(size=n), force=rng.normal(size=m),
                            force_vector=rng.normal(size=3), status=Status.CMD_APPLIED | Status.SATURATED,
                            tau_applied_prev=rng.normal(size=n), tau_cmd_prev=rng.normal(size=n), late_total=4,
                            truth=tr)
    data = P.pack_measurement(meas, stamp=123.5)
    assert len(data) == P.HEADER.size + 8 + 8 * (n + m + 3 + 2 * n) + 8 * (2 * n + 2 * m + 7) + P.CRC.size
    h, payload = P.unpack_header(data)
    assert (h.type, h.seq, h.t, h.stamp, h.flags) == (P.MsgType.MEAS, 7, 15.049, 123.5, P.HAS_TRUTH)
    back = P.unpack_measurement(h, payload, n, m)
    for name in ("q", "force", "force_vector", "tau_applied_prev", "tau_cmd_prev"):
        assert np.array_equal(getattr(back, name), getattr(meas, name)), name  # bit for bit
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(back.truth, name), getattr(tr, name)), name
    assert back.truth.extra == {"drift": 1e-9}
    assert back.status == Status.CMD_APPLIED | Status.SATURATED and back.late_total == 4
    tau = rng.normal(size=n)
    h, payload = P.unpack_header(P.pack_command(9, 15.063, tau, 1.0))
    assert h.type == P.MsgType.CMD and h.seq == 9 and np.array_equal(P.unpack_command(payload, n), tau)
    info = RobotInfo(n=3, m=1, T=0.007, t_start=15.0, deadline=0.0035, lockstep=True, name="r", max_misses=5,
                     scenario_digest="0123456789abcdef")
    h, payload = P.unpack_header(P.pack_welcome(info, 0.0))
    assert P.unpack_welcome(payload) == info


def _reseal(d: bytes) -> bytes:  # a well-formed checksum over a changed body
    return P.seal(d[:-P.CRC.size])


@pytest.mark.parametrize("mutate, message", [
    (lambda d: _reseal(b"XXXX" + d[4:]), "bad magic"),
    (lambda d: _reseal(d[:4] + bytes([3]) + d[5:]), "protocol version 3"),
    (lambda d: _reseal(d[:5] + bytes([99]) + d[6:]), "unknown message type"),
    (lambda d: d[:10], "shorter than"),
    (lambda d: d[:-1], "checksum"),
    (lambda d: d[:-9] + d[-8:], "checksum"),  # 8 bytes of the payload missing
])
def test_protocol_rejects_foreign_datagrams(mutate, message):
    data = P.pack_command(1, 0.0, np.zeros(3), 0.0, token=7)
    with pytest.raises(P.ProtocolError, match=message):
        P.unpack_header(mutate(data))
    h, payload = P.unpack_header(data)
    assert h.token == 7 == P.token_of(data)
    with pytest.raises(P.ProtocolError, match="expected 32"):
        P.unpack_command(payload[:-8], 4)


def test_every_single_bit_flip_is_caught_by_the_checksum():
    data = P.pack_command(5, 15.035, np.array([1.5, -2.25, 3.0]), 12.0, token=0x1234_5678_9ABC_DEF0)
    for i in range(8 * len(data)):
        b = bytearray(data)
        b[i // 8] ^= 1 << (i % 8)
        with pytest.raises(P.ProtocolError, match="checksum"):
            P.unpack_header(bytes(b))
