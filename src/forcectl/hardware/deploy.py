"""``forcectl deploy``: the scenario's controller against a robot, at the robot's rate.

:func:`deploy` builds the scenario with :func:`forcectl.sim.experiment.build` — the very controller
object ``forcectl run`` simulates with, its reference and its scheduled switches — and runs it
against a :class:`~forcectl.hardware.interface.RobotInterface` instead of a plant. Per sample k:

1. block for the robot's next measurement (the robot keeps the clock). If it is j > k, samples
   k … j − 1 are *lost*: the controller is updated for each of them with the last measurement it
   had (so its time base stays the robot's), and their commands are not sent (the robot holds);
   no measurement for max(max_misses·T, 0.25 s) and the robot is lost;
2. ``controller.update(t_k, q_meas, λ_meas)`` (compute time measured), the safety supervisor
   (:mod:`.safety`), the command τ_k sent. Lateness = send time − (e_k + deadline), with
   e_k = min_j (r_j − jT) + kT over the last 8 arrival times r_j (j ≥ 1) on ``time.monotonic()``:
   the absolute schedule of the robot as the client sees it (a late arrival does not shift later
   deadlines; a robot whose clock slipped is followed within 8 samples); > 0 is a missed deadline.
   Whether the robot applied or held the command is what it reports in the next measurement;
3. the log: the robot's truth (a simulated robot sends it; otherwise the measurements) at the
   sample, and τ as the robot reports it applied over [t_k, t_k+1) in measurement k + 1.

The run stops on a safety trip, when the robot reports its safe mode, after ``max_misses``
consecutive lost measurements (robot lost), on divergence (the loop's own screen) and on SIGINT /
SIGTERM; the robot is braked first, then everything is written: the same ``timeseries.csv``,
``metrics.json``, ``scenario.yaml`` and figures as a simulation (a sample whose measurement never
arrived has no row), ``timing.csv`` (one row per sample) and a timing summary (``metrics.json``
→ ``timing``, also printed).
"""
from __future__ import annotations

import math
from collections import deque
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np

from forcectl.errors import ScenarioError
from forcectl.sim.loop import _Log, _Screen, _check, _hint, _n_samples
from forcectl.plants.base import Measurement, PlantState
from forcectl.results.result import Result, compute_metrics
from forcectl.hardware.interface import RobotInterface, Status
from forcectl.hardware.safety import SafetySupervisor, Trip
from forcectl.hardware.simrobot import SimRobotInterface, scenario_digest

__all__ = ["deploy", "Stall", "EXIT_STATUS", "TIMING_COLUMNS", "timing_summary"]

#: exit status of ``forcectl deploy`` per run status
EXIT_STATUS = {"ok": 0, "diverged": 1, "safety_trip": 4, "robot_safe_mode": 4, "robot_lost": 4,
               "interrupted": 130, "terminated": 143}

TIMING_COLUMNS = ["k", "t", "received", "t_receive", "t_compute_start", "compute", "t_send", "lateness", "missed",
                  "robot_applied", "robot_late_total"]


@dataclass
class Stall:
    """A fault injected into the controller: ``sleep`` s inside the update of the sample at ``at`` s."""

    at: float
    sleep: float

    @classmethod
    def parse(cls, text: str) -> "Stall":
        try:
            a, s = text.split(":")
            out = cls(float(a), float(s))
        except ValueError:
            raise ScenarioError([("--stall", f"expected T_AT:SECONDS, e.g. 15.2:0.05 (got {text!r})")]) from None
        if not (math.isfinite(out.at) and math.isfinite(out.sleep) and out.sleep >= 0):
            raise ScenarioError([("--stall", f"need finite values, sleep >= 0 (got {text!r})")])
        return out


class _Stop:
    """SIGINT / SIGTERM → a flag the loop checks every cycle (handlers only in the main thread)."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Stop":
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        self.signal = signum

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _pseudo_truth(meas, robot, vel: np.ndarray, surface: Any) -> PlantState:
    """The log's 'truth' from a robot that sends none: the encoders, the force sensor, the contact point
    x(q_meas) and φ = ψ(x) of the controller's model, and the controller's q̇ estimate. The divergence
    screen's drift is the penetration max(−φ, 0), as for a compliant plant: a real surface is unilateral,
    and φ > 0 is free space (an approach), not drift."""
    x = np.asarray(robot.contact_point(meas.q), float)
    phi = np.asarray(surface.value(x), float).reshape(-1) if surface is not None else np.zeros(meas.force.size)
    drift = float(np.max(np.maximum(-phi, 0.0))) if phi.size else 0.0
    return PlantState(t=meas.t, q=meas.q, qdot=np.array(vel, float), lam=meas.force,
                      phi=phi, x=x, force=meas.force_vector, extra={"drift": drift})


def timing_summary(timing: dict[str, np.ndarray], T: float) -> dict[str, Any]:
    """p50/p99/max compute time, cycle jitter (receive intervals − T), deadline misses, losses."""
    rec = timing["received"].astype(bool)
    comp = timing["compute"][np.isfinite(timing["compute"])]
    r = timing["t_receive"]
    kk = timing["k"]
    ok = rec[1:] & rec[:-1]
    dt = (np.diff(r) - T)[ok]
    lat = timing["lateness"][np.isfinite(timing["lateness"])]
    applied = timing["robot_applied"]

    def q(a, p):
        return float(np.percentile(a, p)) if a.size else float("nan")

    return {
        "samples": int(len(kk)),
        "T": T,
        "compute_p50": q(comp, 50), "compute_p99": q(comp, 99), "compute_max": float(comp.max()) if comp.size else
        float("nan"),
        "jitter_std": float(np.std(dt)) if dt.size else float("nan"),
        "jitter_p99_abs": q(np.abs(dt), 99), "jitter_max_abs": float(np.abs(dt).max()) if dt.size else float("nan"),
        "lateness_p99": q(lat, 99), "lateness_max": float(lat.max()) if lat.size else float("nan"),
        "deadline_misses": int(np.sum(timing["missed"] > 0)),
        "lost_measurements": int(np.sum(~rec)),
        "robot_held": int(np.sum(applied == 0)),
        "robot_applied": int(np.sum(applied == 1)),
        # the first sample the robot did not apply its command for (held it) or whose measurement was lost:
        # up to it, a real-time run is the offline simulation
        "first_robot_miss_t": (float(timing["t"][np.flatnonzero(~rec | (applied == 0))[0]])
                               if np.any(~rec | (applied == 0)) else None),
    }


def format_timing(s: dict[str, Any]) -> str:
    us = lambda v: "-" if v is None or not math.isfinite(v) else f"{1e6 * v:.0f} us"  # noqa: E731
    return (f"timing over {s['samples']} samples at T = {1e3 * s['T']:g} ms: compute p50 {us(s['compute_p50'])}, "
            f"p99 {us(s['compute_p99'])}, max {us(s['compute_max'])}; cycle jitter std {us(s['jitter_std'])}, "
            f"p99 {us(s['jitter_p99_abs'])}, max {us(s['jitter_max_abs'])}; deadline misses {s['deadline_misses']}, "
            f"lost measurements {s['lost_measurements']}, commands held by the robot {s['robot_held']}")


def _make_robot(robot: RobotInterface | str, scenario, *, lockstep: bool, deadline: float | None,
                max_misses: int) -> RobotInterface:
    if not isinstance(robot, str):
        return robot
    if robot == "sim":
        return SimRobotInterface(scenario, realtime=not lockstep, deadline=deadline, max_misses=max_misses)
    if robot.startswith("franka://"):
        from forcectl.hardware.franka import FrankaRobot

        return FrankaRobot.from_url(robot, scenario)
    from forcectl.hardware.udp_client import UdpRobotClient

    return UdpRobotClient.from_url(robot)


def deploy(*, scenario: Any, robot: RobotInterface | str = "sim", out: str | Path | None = None,
           figures: bool = True, lockstep: bool = False, deadline: float | None = None, max_misses: int = 5,
           stall: Stall | None = None, lost_timeout: float | None = None, stream: TextIO | None = None,
           on_cycle: Callable[[int], None] | None = None) -> Result:
    """Run the scenario's controller against ``robot``; with ``out``, write the run folder.

    Parameters
    ----------
    scenario
        The resolved scenario (the same object ``forcectl run`` would simulate).
    robot
        An adapter, ``"sim"`` (the in-process :class:`~.simrobot.SimRobotInterface`), ``"udp://HOST:PORT"`` or
        ``"franka://HOST"`` (:class:`~.franka.FrankaRobot`).
    out
        Run folder (also written when the run stops early).
    lockstep, deadline, max_misses
        For ``"sim"``: lockstep instead of real time; the robot's deadline (s); its missed-command limit.
        ``max_misses`` is also the number of consecutive lost measurements after which the robot is lost.
    stall
        Inject a sleep into one controller update (fault test).
    lost_timeout
        No measurement for this long (s) and the robot is lost (default max(max_misses·T, 0.25 s)).
    on_cycle
        Called with k after every cycle (tests inject faults with it).

    Returns
    -------
    Result
        ``meta["status"]`` is one of :data:`EXIT_STATUS`; ``meta["exit_status"]`` the process status;
        ``metrics["timing"]`` the timing summary; ``timing`` (attribute) the per-sample timing columns.
    """
    from forcectl.sim.experiment import build, _sensor_metrics

    stream = stream or sys.stderr
    sc = scenario
    if sc.controller.type == "full_state":
        raise ScenarioError([("controller.type", "full_state needs the true joint velocity (a tachometer); a robot "
                                                 "interface gives encoders and the force sensor only")])
    exp = build(sc)
    ctrl = exp.controller
    T = float(ctrl.T)
    t_start, t_end = sc.timing.t_start, sc.timing.t_end
    N = _n_samples(t_start, t_end, T)
    n = exp.controller_robot.n
    m = int(exp.plant.truth().lam.size)
    iface = _make_robot(robot, sc, lockstep=lockstep, deadline=deadline, max_misses=max_misses)
    info = iface.connect()
    problems = []
    if info.n != n:
        problems.append(("robot.model", f"the robot has {info.n} joints, the scenario's controller {n}"))
    if info.m != m:
        problems.append(("surface", f"the robot reports {info.m} force channels, the scenario has {m} constraints"))
    if abs(info.T - T) > 1e-12 * T:
        problems.append(("timing.T", f"the robot's sample time is {info.T:g} s, the scenario's {T:g} s"))
    if abs(info.t_start - t_start) > 1e-9:
        problems.append(("timing.t_start", f"the robot starts at {info.t_start:g} s, the scenario at {t_start:g} s"))
    if problems:
        iface.close()
        raise ScenarioError(problems)
    digest = scenario_digest(sc)
    same = not info.scenario_digest or info.scenario_digest == digest
    if not same:
        stream.write(f"warning: the robot simulates another scenario (digest {info.scenario_digest}, "
                     f"this one {digest}): the run is not comparable with `forcectl run`\n")
    log = _Log(N, n, m, getattr(getattr(exp.plant, "constraint", None), "surface", None))  # as loop.simulate
    tim = {c: np.full(N, np.nan) for c in TIMING_COLUMNS}
    tim["k"] = np.arange(N, dtype=float)
    tim["t"] = t_start + T * np.arange(N)
    tim["received"] = np.zeros(N)
    tim["missed"] = np.zeros(N)
    received = np.zeros(N, dtype=bool)
    sup = SafetySupervisor(sc.safety, n=n, T=T, robot=exp.controller_robot, t_force=sc.reference.t_i)
    screen = _Screen(exp.limits)
    limits = exp.limits
    switches = sorted(exp.switches, key=lambda s: s.t)
    events: list[dict[str, Any]] = []
    has_v = hasattr(ctrl, "velocity_estimate")
    has_V = hasattr(ctrl, "lyapunov")
    actuator = getattr(exp.sensors, "actuator", None) if exp.sensors is not None else None
    reference = exp.reference
    no_vel = np.full(n, np.nan)
    status = "ok"
    detail = ""
    trip: Trip | None = None
    failure = None
    held: Any = None
    offsets: deque[float] = deque(maxlen=8)  # r_j − jT of the last arrivals: their min anchors the schedule
    #: no measurement for this long: the robot is lost (the robot itself brakes after max_misses samples)
    lost_timeout = max(info.max_misses * T, 0.25) if lost_timeout is None else float(lost_timeout)
    last_row = -1
    first_meas_wait = 10.0
    wait_lockstep = 5.0
    mono0 = time.monotonic()
    truth_seen: list[bool] = []

    def absorb(meas) -> None:
        """Measurement seq = j reports what the robot applied over [t_{j−1}, t_j): patch row j − 1."""
        j = meas.seq - 1
        if 0 <= j < N:
            tim["robot_applied"][j] = 1.0 if meas.status & Status.CMD_APPLIED else (
                0.0 if meas.status & Status.CMD_HELD else np.nan)
            tim["robot_late_total"][j] = meas.late_total
            if received[j]:
                log.s["tau"][j] = meas.tau_applied_prev
            if actuator is not None:
                actuator.apply(t_start + j * T, meas.tau_cmd_prev)

    k = 0
    cycle = -1  # the last sample a cycle was started for
    with _Stop() as stop:
        try:
            while k < N:
                if stop.signal is not None:
                    status = "interrupted" if stop.signal == signal.SIGINT else "terminated"
                    detail = f"signal {signal.Signals(stop.signal).name}"
                    break
                cycle = k
                t = t_start + k * T
                while switches and switches[0].t <= t + 1e-12:
                    sw = switches.pop(0)
                    sw.action()
                    events.append({"t": t, "kind": sw.kind, "detail": sw.detail})
                while True:
                    if info.lockstep:
                        timeout = wait_lockstep
                    elif k == 0:
                        timeout = first_meas_wait
                    else:
                        timeout = lost_timeout
                    meas = iface.read(max(timeout, 0.0))
                    if meas is None or meas.seq >= k:
                        break
                    absorb(meas)  # a straggler of a sample already given up for lost
                if meas is not None and meas.seq > k:  # samples k..seq−1 never came: the controller still steps
                    while k < meas.seq and k < N:
                        t = t_start + k * T
                        if held is not None:
                            ctrl.update(t, held.q, held.force)
                        k += 1
                    cycle = min(k, N - 1)
                    if k >= N:
                        absorb(meas)
                        break
                    t = t_start + k * T
                if meas is not None:
                    absorb(meas)
                    if meas.safe_mode:
                        status = "robot_safe_mode"
                        detail = getattr(iface, "safe_reason", None) or getattr(
                            getattr(iface, "robot", None), "safe_reason", None) or "the robot reports its safe mode"
                        events.append({"t": meas.t, "kind": "robot_safe_mode", "detail": detail})
                        break
                    r = meas.t_receive
                    if k > 0:  # sample 0 is published before the robot's clock starts (with command 0)
                        offsets.append(r - k * T)
                    tim["t_receive"][k] = r - mono0
                    tim["received"][k] = 1.0
                    received[k] = True
                    held = meas
                else:
                    status = "robot_lost"
                    detail = (f"no measurement from the robot for {timeout:.3g} s (expected sample t = {t:.4f} s)"
                              if held is not None else "no first measurement from the robot")
                    events.append({"t": t, "kind": "robot_lost", "detail": detail})
                    break
                c0 = time.monotonic()
                tau = ctrl.update(t, held.q, held.force)
                if stall is not None and stall.at - 1e-12 <= t < stall.at + T - 1e-12:
                    time.sleep(stall.sleep)
                c1 = time.monotonic()
                tim["t_compute_start"][k] = c0 - mono0
                tim["compute"][k] = c1 - c0
                in_force = getattr(ctrl, "m", 1) > 0 and t >= sc.reference.t_i - 1e-12
                trip = sup.check(t, tau, held.q, held.force, c1 - c0, in_force)
                if trip is None:
                    iface.write(k, tau)
                    ts = time.monotonic()
                    tim["t_send"][k] = ts - mono0
                    if not info.lockstep and offsets and k > 0:
                        late = ts - (min(offsets) + k * T + info.deadline)
                        tim["lateness"][k] = late
                        tim["missed"][k] = float(late > 0)
                if meas is not None:
                    truth = meas.truth
                    if not truth_seen:
                        truth_seen.append(truth is not None)
                    vel = ctrl.velocity_estimate() if has_v else no_vel
                    if truth is None:
                        truth = _pseudo_truth(meas, exp.controller_robot, vel,
                                              getattr(getattr(exp.plant, "constraint", None), "surface", None))
                    V, nx = ctrl.lyapunov(truth.q, truth.qdot) if has_V else (math.nan, math.nan)
                    log.write(k, t, truth, Measurement(q=meas.q, force=meas.force), reference.joint(t)[0],
                              reference.cartesian(t), reference.force(t), ctrl, vel, tau, V, nx)
                    last_row = k
                    if not screen.passes(truth, ctrl, tau, vel):
                        bad = _check(t, truth, ctrl, tau, vel, limits)
                        if bad is not None:
                            failure = {"time": t, "quantity": bad[0], "value": bad[1],
                                       "hint": _hint(ctrl, truth.q, bad[0])}
                            status = "diverged"
                            detail = f"diverged at t = {t:.4f} s: {bad[0]} = {bad[1]:.4g}"
                            k += 1
                            break
                if trip is not None:
                    status = "safety_trip"
                    detail = trip.message()
                    events.append({"t": t, "kind": "safety_trip", "detail": detail})
                    k += 1
                    break
                if on_cycle is not None:
                    on_cycle(k)
                k += 1
        except KeyboardInterrupt:
            status, detail = "interrupted", "KeyboardInterrupt"
        finally:
            # the robot first: brake (unless the run ended normally), then the last applied torque, then close
            if status != "ok":
                iface.brake(detail or status)
            if status in ("ok", "safety_trip", "diverged", "interrupted", "terminated") and last_row >= 0:
                end = time.monotonic() + (wait_lockstep if info.lockstep else 4 * T)
                while time.monotonic() < end:
                    mm = iface.read(max(end - time.monotonic(), 0.0))
                    if mm is None:
                        break
                    absorb(mm)
                    if mm.seq > last_row:
                        break
            iface.close()
    if status != "ok":
        stream.write(f"forcectl deploy: stopped: {detail}\n")
    rows = max(last_row + 1, 0)
    md = dict(exp.meta)
    md.update({"t_start": t_start, "t_end": float(t_start + (rows - 1) * T) if status != "ok" and rows else t_end,
               "T": T, "n": n, "m": m, "status": status,
               "deploy": {"robot": robot if isinstance(robot, str) else type(robot).__name__,
                          "robot_info": {k_: getattr(info, k_) for k_ in info.__dataclass_fields__},
                          "same_scenario": same, "lockstep": info.lockstep,
                          "truth": ("the simulator's truth sent by the robot" if truth_seen[0] else
                                    "measurements (the robot sends no truth): q = encoders, qdot = the controller's "
                                    "estimate, lambda = force sensor") if truth_seen else "none", "stop": detail, "exit_status": EXIT_STATUS[status],
                          "safety": sup.describe()}})
    if hasattr(iface, "describe"):  # an adapter that reports what it did (franka: gravity, thresholds, tare)
        md["deploy"]["adapter"] = iface.describe()
    if failure is not None:
        md["divergence"] = failure
    if trip is not None:
        md["safety_trip"] = trip.as_dict()
    md["exit_status"] = EXIT_STATUS[status]
    res = log.result(rows, md, sorted(events, key=lambda e: e["t"]))
    keep = received[:rows]
    if not keep.all():
        res = Result(t=res.t[keep], signals={k_: v[keep] for k_, v in res.signals.items()}, meta=res.meta,
                     events=res.events)
    res.metrics = compute_metrics(res, v_tolerance=sc.metrics.v_tolerance)
    _sensor_metrics(exp, res)
    ncols = cycle + 1 if status != "ok" else N
    timing = {c: v[:ncols] for c, v in tim.items()}
    res.timing = timing  # type: ignore[attr-defined]
    summary = timing_summary(timing, T)
    res.metrics["timing"] = summary
    if out is not None:
        res.save(out, sc.to_yaml(), figures=figures)
        write_timing(Path(out) / "timing.csv", timing)
    return res


def write_timing(path: Path, timing: dict[str, np.ndarray]) -> None:
    """``timing.csv``: one row per sample (times in s from the session start, monotonic clock)."""
    data = np.column_stack([timing[c] for c in TIMING_COLUMNS])
    tmp = path.with_name(path.name + ".tmp")
    np.savetxt(tmp, data, delimiter=",", header=",".join(TIMING_COLUMNS), comments="", fmt="%.9g")
    tmp.replace(path)
