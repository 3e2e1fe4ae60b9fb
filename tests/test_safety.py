"""The safety supervisor of ``forcectl deploy`` (forcectl.hardware.safety) and deploy's timing figures.

Each rule is checked numerically at its limit and just past it, on the quantity the rule names
(|τ_i| against the joint's own limit, |Δτ_i|/T, the largest λ of several constraints, every channel
below the contact-loss threshold for the whole duration, the contact point against the box), with
more than one constraint and more than one joint where the worst one is not the largest one. The
expected numbers are written here from the rule table of the module docstring. The workspace rule
uses a robot whose contact point is q itself, so that the box is checked on known coordinates.

The timing figures (:func:`forcectl.hardware.deploy.timing_summary`) are checked on a timing log
written here, whose jitter, lateness, misses and losses are known by construction.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.hardware.deploy import TIMING_COLUMNS, _TimingWriter, format_timing, timing_summary
from forcectl.hardware.safety import RULES, SafetySupervisor, Trip
from forcectl.scenario import SafetySpec

T = 2.0 ** -8  # 3.90625 ms: sums of the test's torques and times are exact in binary
TT = 0.004  # the timing log's sample time
TAU = np.array([1.0, -2.0, 3.0])
Q = np.array([0.5, 0.0, 0.4])
LAM2 = np.array([40.0, 25.0])  # two constraints


class _PointRobot:
    """x(q) = q: the workspace box is checked on the coordinates the test gives."""

    def contact_point(self, q):
        return np.array(q, dtype=float)


def _sup(t_force: float = 1.0, n: int = 3, **spec) -> SafetySupervisor:
    return SafetySupervisor(SafetySpec(**spec), n=n, T=T, robot=_PointRobot(), t_force=t_force)


def _check(sup, t=2.0, tau=TAU, q=Q, lam=LAM2, compute=1e-4, force_control=True):
    return sup.check(t, np.asarray(tau, float), np.asarray(q, float), np.asarray(lam, float), compute, force_control)


# ---------------------------------------------------------------------------------------- one rule at a time
def test_without_a_safety_section_only_non_finite_torques_trip():
    sup = SafetySupervisor(None, n=3, T=T, robot=_PointRobot(), t_force=0.0)
    assert sup.describe() == {"rules": ["measurement", "non_finite"], "action": "brake", "spec": None}
    assert _check(sup, tau=[1e9, -1e9, 0.0], lam=[1e6, 1e6], compute=10.0, q=[99, 99, 99]) is None
    for bad, i in (([0.0, math.inf, 0.0], 1), ([0.0, 0.0, -math.inf], 2), ([math.nan, math.nan, 0.0], 0)):
        trip = _check(sup, tau=bad)
        assert trip.rule == "non_finite" and trip.limit == math.inf and trip.detail.startswith(f"tau{i + 1} = ")


def test_watchdog_at_its_limit_passes_and_just_past_it_trips():
    sup = _sup(watchdog=0.002)
    assert _check(sup, compute=0.002) is None
    trip = _check(sup, compute=0.002 + 1e-9)
    assert (trip.rule, trip.value, trip.limit) == ("watchdog", 0.002 + 1e-9, 0.002)
    assert trip.detail == "the controller took 2.000 ms"


def test_torque_limit_per_joint_trips_on_the_joint_past_its_own_limit():
    """Limits (10, 10, 1): τ = (9.9, −9.9, 1.01) trips joint 3 — the joint with the largest |τ_i|/limit_i,
    not the largest |τ_i|; at exactly each limit (and at −limit) nothing trips."""
    lim = [10.0, 10.0, 1.0]
    assert _check(_sup(torque_limit=lim), tau=[10.0, -10.0, -1.0]) is None
    trip = _check(_sup(torque_limit=lim), tau=[9.9, -9.9, 1.01])
    assert (trip.rule, trip.value, trip.limit) == ("torque", 1.01, 1.0) and trip.detail == "|tau3| = 1.01 N m"
    trip = _check(_sup(torque_limit=lim), tau=[0.0, -10.5, 0.0])
    assert (trip.value, trip.limit, trip.detail) == (-10.5, 10.0, "|tau2| = 10.5 N m")  # the signed τ, the |τ| in words
    # one number: the same limit for every joint
    assert _check(_sup(torque_limit=2.0), tau=[2.0, -2.0, 2.0]) is None
    assert _check(_sup(torque_limit=2.0), tau=[0.0, 0.0, -2.0001]).detail == "|tau3| = 2.0001 N m"


def test_torque_rate_is_the_change_over_T_against_the_last_command_sent():
    lim = [100.0, 100.0, 10.0]
    sup = _sup(torque_rate_limit=lim)
    assert _check(sup, tau=TAU) is None  # the first command has no previous one
    step = np.array([100.0 * T, -100.0 * T, 10.0 * T])  # exactly at every limit
    assert _check(sup, tau=TAU + step) is None
    prev = TAU + step
    # joint 3: 10.5 N m/s against 10 — past its limit while joint 1 moves faster (90 N m/s, under its 100)
    tau = prev + np.array([90.0 * T, 0.0, 10.5 * T])
    trip = _check(sup, t=2.5, tau=tau)
    assert trip.rule == "torque_rate" and trip.limit == 10.0 and (trip.t, trip.action) == (2.5, "brake")
    assert trip.value == pytest.approx(10.5, rel=1e-9) and trip.detail.startswith("|d tau3/dt| = 10.5")
    # a tripped command is not remembered: the next one is compared with the last command that passed
    assert _check(sup, tau=prev + np.array([0.0, 0.0, -10.0 * T])) is None
    # one number: the same rate limit for every joint, and T is the sample time given
    sup = _sup(torque_rate_limit=50.0)
    _check(sup, tau=np.zeros(3))
    trip = _check(sup, tau=[0.0, 0.0, -51.0 * T])
    assert trip.value == pytest.approx(51.0, rel=1e-9) and trip.limit == 50.0


def test_max_normal_force_with_two_constraints_trips_on_the_largest():
    sup = _sup(max_normal_force=50.0)
    assert _check(sup, lam=[50.0, 49.0]) is None and _check(sup, lam=[12.0, 50.0]) is None
    trip = _check(sup, lam=[30.0, 50.25])
    assert (trip.rule, trip.value, trip.limit, trip.detail) == ("max_normal_force", 50.25, 50.0,
                                                                 "lambda_meas2 = 50.25 N")
    assert _check(sup, lam=np.zeros(0)) is None  # free motion (m = 0): no force to check


def test_contact_loss_timer_starts_at_the_first_low_sample_and_trips_at_the_duration():
    """threshold 2 N, duration 3 samples: below on every channel from t0, the trip at the first sample with
    t − t0 ≥ duration (not one earlier); one channel still pressing, a sample at exactly the threshold, or
    a sample outside force control all restart the timer."""
    dur = 3 * T
    sup = _sup(contact_loss={"threshold": 2.0, "duration": dur})
    low, t0 = np.array([1.9, 0.5]), 2.0
    for k in range(3):
        assert _check(sup, t=t0 + k * T, lam=low) is None, k
    trip = _check(sup, t=t0 + 3 * T, lam=low)
    assert (trip.rule, trip.value, trip.limit, trip.t, trip.action) == ("contact_loss", 1.9, 2.0, t0 + 3 * T, "brake")
    assert trip.detail == f"lambda_meas below 2 N since t = {t0:.4f} s in force control (duration limit {dur:g} s)"
    # one channel at the threshold (not below it): in contact, the timer restarts
    sup = _sup(contact_loss={"threshold": 2.0, "duration": dur})
    for k, lam in enumerate([low, low, [0.1, 2.0], low, low, low]):
        assert _check(sup, t=t0 + k * T, lam=lam) is None, k
    assert f"since t = {t0 + 3 * T:.4f}" in _check(sup, t=t0 + 6 * T, lam=low).detail
    # out of force control (the approach, or m = 0 before t_i): never a loss, and the timer restarts
    sup = _sup(contact_loss={"threshold": 2.0, "duration": dur})
    for k, fc in enumerate([True, True, False, True, True, True]):
        assert _check(sup, t=t0 + k * T, lam=low, force_control=fc) is None, k
    assert _check(sup, t=t0 + 6 * T, lam=low) is not None
    # duration 0: the first low sample trips
    assert _check(_sup(contact_loss={"threshold": 2.0, "duration": 0.0}), lam=low).rule == "contact_loss"


def test_workspace_box_on_its_faces_passes_and_just_outside_trips_naming_axis_and_face():
    box = {"min": [0.0, -0.5, 0.1], "max": [1.0, 0.5, 0.6]}
    sup = _sup(workspace=box)
    for corner in ([0.0, -0.5, 0.1], [1.0, 0.5, 0.6], [1.0, -0.5, 0.6]):
        assert _check(sup, q=corner) is None
    trip = _check(sup, q=[0.5, 0.0, 0.6 + 1e-6])
    assert (trip.rule, trip.value, trip.limit) == ("workspace", 0.6 + 1e-6, 0.6)
    assert trip.detail == "contact point z = 0.600001 m outside [0.1, 0.6] m"
    trip = _check(sup, q=[0.5, -0.5 - 1e-3, 0.3])
    assert (trip.value, trip.limit) == (-0.501, -0.5) and "contact point y" in trip.detail
    # outside on two axes: the axis farther out is named
    trip = _check(sup, q=[1.01, 0.5 + 0.2, 0.3])
    assert trip.detail.startswith("contact point y = 0.7 m")


def test_rules_apply_in_the_documented_order():
    spec = dict(watchdog=0.001, torque_limit=1.0, torque_rate_limit=1.0, max_normal_force=10.0,
                contact_loss={"threshold": 5.0, "duration": 0.0}, workspace={"min": [0, 0, 0], "max": [1, 1, 1]})
    every = dict(tau=[math.nan, 5.0, 0.0], compute=0.01, lam=[20.0, 0.0], q=[2.0, 0.5, 0.5])
    order = []
    while True:
        sup = _sup(**spec)
        assert _check(sup, tau=np.zeros(3), lam=[6.0, 6.0]) is None  # a previous command for the rate rule
        trip = _check(sup, **every)
        if trip is None:
            break
        order.append(trip.rule)
        assert (trip.t, trip.action) == (2.0, "brake"), trip
        # remove the cause of this trip
        if trip.rule == "non_finite":
            every["tau"] = [0.0, 5.0, 0.0]
        elif trip.rule == "watchdog":
            every["compute"] = 0.0
        elif trip.rule == "torque":
            every["tau"] = [0.0, 0.5, 0.0]  # within 1 N m, but 125 N m/s from the previous command
        elif trip.rule == "torque_rate":
            every["tau"] = [0.0, 0.0, 0.0]
        elif trip.rule == "max_normal_force":
            every["lam"] = [1.0, 2.0]  # both below 5 N: contact lost next
        elif trip.rule == "contact_loss":
            every["lam"] = [6.0, 0.0]
        else:
            every["q"] = [0.5, 0.5, 0.5]
    assert order == [r for r in RULES if r != "measurement"]  # the measurement is screened before, on its own
    d = _sup(**spec).describe()
    assert d["rules"] == list(RULES) and d["action"] == "brake"
    assert d["spec"] == {"action": "brake", "torque_limit": 1.0, "torque_rate_limit": 1.0, "max_normal_force": 10.0,
                         "contact_loss": {"threshold": 5.0, "duration": 0.0},
                         "workspace": {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]}, "watchdog": 0.001}
    assert _sup(watchdog=0.5).describe()["rules"] == ["measurement", "non_finite", "watchdog"]


def test_trip_message_and_record():
    trip = Trip(15.1234567, "torque", -10.5, 10.0, "|tau2| = 10.5 N m")
    assert trip.message() == ("safety trip at t = 15.1235 s: torque: |tau2| = 10.5 N m (value -10.5, limit 10); "
                              "action: brake (robot safe mode)")
    assert trip.as_dict() == {"t": 15.1234567, "rule": "torque", "value": -10.5, "limit": 10.0,
                              "detail": "|tau2| = 10.5 N m", "action": "brake"}


# ---------------------------------------------------------------------------------------- deploy's timing figures
def _timing(N: int = 10) -> tuple[dict[str, np.ndarray], dict]:
    """A log of N samples at T with known figures: arrivals at kT + δ_k, sample 6 lost, robot held sample 3."""
    k = np.arange(N, dtype=float)
    delta = np.array([0.0, 1e-4, -2e-4, 3e-4, 0.0, 5e-4, 0.0, -1e-4, 0.0, 2e-4])[:N]
    received = np.ones(N)
    received[6] = 0.0
    t_receive = 100.0 + k * TT + delta
    t_receive[6] = np.nan
    compute = np.linspace(1e-4, 1e-3, N)
    compute[6] = np.nan
    lateness = np.array([-1e-3, -2e-3, 5e-4, -1e-3, -1e-3, 2e-3, np.nan, -1e-3, 0.0, 1e-4])[:N]  # 8: just on time
    applied = np.ones(N)
    applied[3] = 0.0
    applied[6] = np.nan
    tim = {"k": k, "t": 15.0 + k * TT, "received": received, "t_receive": t_receive,
           "t_compute_start": t_receive, "compute": compute, "t_send": t_receive + compute,
           "lateness": lateness, "missed": (np.nan_to_num(lateness, nan=0.0) > 0).astype(float),
           "robot_applied": applied, "robot_late_total": np.cumsum(applied == 0).astype(float)}
    # jitter: intervals − T between consecutive *received* samples only (5→6 and 6→7 are not intervals)
    pairs = [(j, j + 1) for j in range(N - 1) if received[j] and received[j + 1]]
    dt = np.array([delta[b] - delta[a] for a, b in pairs])
    lat = lateness[np.isfinite(lateness)]
    comp = compute[np.isfinite(compute)]
    want = {"dt": dt, "lat": lat, "comp": comp}
    return tim, want


def test_timing_summary_figures_from_a_known_log():
    tim, w = _timing()
    s = timing_summary(tim, TT)
    assert s["samples"] == 10 and s["T"] == TT
    assert len(w["dt"]) == 7  # 9 intervals, two of them touch the lost sample
    assert s["jitter_std"] == pytest.approx(np.std(w["dt"]), rel=1e-9, abs=1e-12)
    assert s["jitter_max_abs"] == pytest.approx(5e-4, rel=1e-6)  # arrival 4 → 5: +5e-4 late
    assert s["jitter_p99_abs"] == pytest.approx(np.percentile(np.abs(w["dt"]), 99), rel=1e-9)
    assert s["jitter_p99_abs"] < s["jitter_max_abs"]
    assert s["compute_p50"] == pytest.approx(np.median(w["comp"]), rel=1e-12)
    assert s["compute_max"] == pytest.approx(1e-3) and s["compute_p99"] < 1e-3
    assert s["lateness_max"] == pytest.approx(2e-3) and s["lateness_p99"] == pytest.approx(np.percentile(w["lat"], 99))
    assert s["client_late"] == 3  # the client's own estimate: lateness > 0 at samples 2, 5 and 9
    assert s["deadline_misses"] == s["robot_held"] == 1  # what the robot reported it held (sample 3)
    assert s["lost_measurements"] == 1 and s["robot_applied"] == 8 and s["robot_late_total"] is None
    assert timing_summary(tim, TT, robot_late_total=7)["robot_late_total"] == 7
    assert s["first_robot_miss_t"] == pytest.approx(15.0 + 3 * TT)  # held at 3 comes before the loss at 6


def test_timing_summary_of_a_clean_log_and_of_an_empty_one():
    tim, _ = _timing()
    tim["received"][:] = 1.0
    tim["robot_applied"][:] = 1.0
    tim["t_receive"] = 100.0 + tim["k"] * TT  # a perfect clock
    s = timing_summary(tim, TT)
    assert s["first_robot_miss_t"] is None and s["lost_measurements"] == 0
    assert s["jitter_max_abs"] == pytest.approx(0.0, abs=1e-12)
    empty = {c: np.zeros(0) for c in TIMING_COLUMNS}
    s = timing_summary(empty, TT)
    assert s["samples"] == 0 and math.isnan(s["compute_p50"]) and math.isnan(s["jitter_std"])
    assert math.isnan(s["lateness_max"]) and s["deadline_misses"] == 0 and s["client_late"] == 0
    assert s["first_robot_miss_t"] is None


def test_format_timing_prints_the_figures_in_microseconds():
    tim, w = _timing()
    s = timing_summary(tim, TT)
    text = format_timing(s)
    assert text.startswith("timing over 10 samples at T = 4 ms: compute p50 ")
    assert f"max {1e6 * s['compute_max']:.0f} us" in text and "cycle jitter std " in text
    assert text.endswith("commands held by the robot 1 (client's estimate of late sends 3), lost measurements 1")
    s["jitter_std"] = math.nan
    assert "cycle jitter std -," in format_timing(s)


def test_timing_csv_streams_one_row_per_sample_with_the_columns(tmp_path):
    """timing.csv written in two chunks as the session goes: the header (the timing columns, then the
    command sent per joint), one row per sample, nine significant digits for times, seventeen for τ, NaN as nan."""
    tim, _ = _timing()
    tau = np.array([[1.0 / 3.0, -2.0, 0.1]] * 10)
    for i in range(3):
        tim[f"tau_sent{i + 1}"] = tau[:, i]
    w = _TimingWriter(tmp_path / "timing.csv", 3)
    w.upto(tim, 4)
    w.upto(tim, 4)  # nothing new: nothing written twice
    w.upto(tim, 10)
    w.close()
    lines = (tmp_path / "timing.csv").read_text().splitlines()
    assert lines[0] == ",".join(TIMING_COLUMNS + ["tau_sent1", "tau_sent2", "tau_sent3"]) and len(lines) == 11
    back = np.genfromtxt(tmp_path / "timing.csv", delimiter=",", names=True)
    assert np.allclose(back["t_receive"], tim["t_receive"], rtol=1e-9, equal_nan=True)
    assert np.isnan(back["lateness"][6]) and back["missed"].sum() == 3
    row0, row6 = lines[1].split(","), lines[7].split(",")
    assert row0[:4] == ["0", "15", "1", "100"] and row6[3] == "nan" and row6[7] == "nan"
    assert lines[2].split(",")[3] == f"{100.0 + TT + 1e-4:.9g}"
    assert row0[-3] == f"{1.0 / 3.0:.17g}" and float(row0[-3]) == 1.0 / 3.0  # τ sent, exactly



def test_timing_csv_rows_are_written_once_a_closed_or_pathless_writer_writes_nothing(tmp_path):
    """Rows already written are never written again, even if asked for fewer rows later; after close() (which
    may be called twice) nothing more reaches the file; without a path nothing is written and nothing fails.
    A command not sent is "nan" and a tiny one keeps a lower-case exponent (printf %.17g of 1e-20)."""
    tim, _ = _timing()
    tau = np.array([[1.0 / 3.0, -2.0, 0.1]] * 10)
    tau[2] = [np.nan, 1e-20, -np.inf]
    for i in range(3):
        tim[f"tau_sent{i + 1}"] = tau[:, i]
    path = tmp_path / "timing.csv"
    w = _TimingWriter(path, 3)
    w.upto(tim, 6)
    w.upto(tim, 3)  # fewer than written: nothing, and the mark stays at 6
    w.upto(tim, 10)
    w.close()
    w.close()
    w.upto(tim, 10)  # closed: nothing more
    lines = path.read_text().splitlines()
    assert len(lines) == 11 and [int(ln.split(",")[0]) for ln in lines[1:]] == list(range(10))
    assert lines[3].split(",")[-3:] == ["nan", "9.9999999999999995e-21", "-inf"]
    blank = _TimingWriter(None, 3)
    blank.upto(tim, 10)
    blank.close()
    blank.close()
    assert blank.done == 0 and list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("seq", [2 ** 16 - 1, 2 ** 16, 2 ** 16 + 7, 3 * 2 ** 20 + 5, 2 ** 32 - 1])
def test_sequence_numbers_past_16_bits_cross_the_wire_unchanged(seq):
    """A run at 7 ms passes sample 65 536 after 7.6 min: the sample index k of a command and of a
    measurement must come back whole (32 bits), not modulo 2¹⁶."""
    from forcectl.hardware import protocol as P

    tau = np.array([0.5, -1.25, 2.0])
    h, payload = P.unpack_header(P.pack_command(seq, 15.0 + seq * 0.007, tau, 1.5))
    assert (h.type, h.seq, h.t, h.stamp) == (P.MsgType.CMD, seq, 15.0 + seq * 0.007, 1.5)
    assert np.array_equal(P.unpack_command(payload, 3), tau)
    h, _ = P.unpack_header(P.pack_text(P.MsgType.PING, "", 2.0, seq=seq))
    assert h.type == P.MsgType.PING and h.seq == seq


def test_format_timing_line_in_full():
    s = {"samples": 5715, "T": 0.007, "compute_p50": 0.9, "compute_p99": 2.5e-4, "compute_max": 1.2345e-3,
         "jitter_std": 3e-5, "jitter_p99_abs": 7.25e-5, "jitter_max_abs": 1.5e-4, "deadline_misses": 2,
         "client_late": 4, "lost_measurements": 1, "robot_held": 2}
    assert format_timing(s) == ("timing over 5715 samples at T = 7 ms: compute p50 900000 us, p99 250 us, "
                                "max 1234 us; cycle jitter std 30 us, p99 72 us, max 150 us; commands held by the "
                                "robot 2 (client's estimate of late sends 4), lost measurements 1")
    for missing in (None, float("nan")):
        s["jitter_max_abs"] = missing
        assert "p99 72 us, max -;" in format_timing(s)


# ---------------------------------------------------------------------------------------- the measurement rule
class _Meas:
    def __init__(self, seq, t, q=(0.1, 0.2, 0.3), force=(40.0,), safe_mode=False):
        self.seq, self.t, self.q, self.force, self.safe_mode = seq, t, np.asarray(q, float), np.asarray(force, float), safe_mode


def test_a_measurement_is_screened_for_size_finiteness_sample_number_and_time():
    """Sample k = 10 expected, t_start = 15, N = 100 samples, max_misses = 5: shapes (n,) and (m,), finite
    values, seq ≥ k and < N + max_misses, at most max_misses samples skipped unless the robot says it is in its
    safe mode, and t = t_start + seq·T to 1e-6 T — each at its limit and just past it."""
    sup = _sup()
    k, t0, N, mm = 10, 15.0, 100, 5

    def check(meas):
        return sup.check_measurement(meas, k, m=1, t_start=t0, N=N, max_misses=mm)

    def at(seq, **kw):
        return _Meas(seq, t0 + seq * T, **kw)

    assert check(at(k)) is None and check(at(k + mm)) is None  # max_misses skipped: still in step
    trip = check(at(k + mm + 1))
    assert (trip.rule, trip.value, trip.limit, trip.t, trip.action) == ("measurement", mm + 1, mm, t0 + k * T, "brake")
    assert f"jumped from {k - 1} to {k + mm + 1}: {mm + 1} samples without a measurement" in trip.detail
    assert check(at(k + mm + 1, safe_mode=True)) is None  # the robot braked itself and says so
    trip = check(at(k - 1))
    assert (trip.value, trip.limit) == (k - 1, k) and trip.detail == (
        f"sample number {k - 1} where {k} was expected (the run has {N} samples)")
    assert check(at(N + mm - 1, safe_mode=True)) is None
    assert check(at(N + mm, safe_mode=True)).detail.startswith(f"sample number {N + mm} where")
    trip = check(_Meas(k, t0 + k * T, q=(0.1, 0.2)))
    assert (trip.value, trip.limit) == (2, 3) and trip.detail == (
        f"sample {k}: q has shape (2,), force (1,); expected (3,) and (1,)")
    assert check(_Meas(k, t0 + k * T, force=(1.0, 2.0))).detail.endswith("force (2,); expected (3,) and (1,)")
    trip = check(_Meas(k, t0 + k * T, q=(0.1, math.nan, 0.3)))
    assert trip.limit == math.inf and trip.detail == f"sample {k}: q2 = nan is not finite"
    assert check(_Meas(k, t0 + k * T, force=(math.inf,))).detail == f"sample {k}: lambda_meas1 = inf is not finite"
    good_t = t0 + k * T
    assert check(_Meas(k, good_t + 0.9e-6 * T)) is None
    trip = check(_Meas(k, good_t + 1.1e-6 * T))
    assert (trip.value, trip.limit) == (good_t + 1.1e-6 * T, good_t) and trip.detail.startswith(f"sample {k} stamped t = ")
    assert check(_Meas(k, math.nan)) is not None
