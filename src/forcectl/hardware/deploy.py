"""``forcectl deploy``: the scenario's controller against a robot, at the robot's rate.

:func:`deploy` builds the scenario with :func:`forcectl.sim.experiment.build` — the very controller
object ``forcectl run`` simulates with, its reference and its scheduled switches — and runs it
against a :class:`~forcectl.hardware.interface.RobotInterface` instead of a plant.

**Before the robot's clock starts** (:func:`warm_up`): a throwaway copy of the scenario's controller
computes its first updates in every scheduled mode, with the supervisor, the divergence screen and
the log, so every compiled kernel is loaded; then the adapter's optional ``prepare()``; then
``connect()``. The output folder was checked and locked before all of this; ``scenario.yaml`` is
written and ``timeseries.csv`` / ``timing.csv`` stream into it during the session (every
:data:`FLUSH_ROWS` rows: a process killed with SIGKILL keeps what was written).

Per sample k:

1. block for the robot's next measurement (the robot keeps the clock; a lost first measurement is
   asked for again every 0.1 s with the adapter's optional ``request(0)``). The supervisor's
   ``measurement`` rule screens it first (sizes, finite values, its time and sample number: garbage
   trips, exit 4). If it is j > k, samples k … j − 1 were missed: those whose measurement arrived
   late (queued behind j: the adapter's ``skipped``) are given to the controller and logged, the
   others (*lost*) update the controller with the last measurement it had (so its time base stays
   the robot's); none of their commands is sent (the robot holds); no measurement for
   max(max_misses·T, 0.25 s) and the robot is lost;
2. ``controller.update(t_k, q_meas, λ_meas)`` (compute time measured), the safety supervisor
   (:mod:`.safety`) and the divergence screen of the offline loop on the same cycle. If either
   fails, the **brake leaves at once** (τ_k is never sent) and the diagnostics (the log row, the
   gain hint) follow; otherwise τ_k is sent. Lateness = send time − (e_k + deadline), with
   e_k = min_j (r_j − jT) + kT over the last 8 arrival times r_j (j ≥ 1) on ``time.monotonic()``
   (the client's estimate, ``client_late``); whether the robot applied or held the command is what
   it reports in measurement k + 1 (``missed``, ``deadline_misses``: the robot's own count);
3. the log: the robot's truth (a simulated robot sends it; otherwise the measurements, with
   φ = ψ(x(q_meas)) of the controller's model) at the sample, and τ as the robot reports it applied
   over [t_k, t_k+1) in measurement k + 1.

The run stops on a safety trip, when the robot reports its safe mode, when the robot is lost, on
divergence and on SIGINT / SIGTERM; the robot is braked first, then everything is written: the
same ``timeseries.csv``, ``metrics.json``, ``scenario.yaml`` and figures as a simulation (a sample
whose measurement never arrived has no row), ``timing.csv`` (one row per sample) and a timing
summary (``metrics.json`` → ``timing``). A trip and a divergence in the same cycle is a trip. A run
that reaches its end with lost samples has status ``lost_samples`` (exit 6), which names them.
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

from forcectl.errors import OutputError, ScenarioError
from forcectl.sim.loop import _Log, _Screen, _check, _hint, _n_samples
from forcectl.plants.base import Measurement, PlantState
from forcectl.results.result import Result, compute_metrics
from forcectl.hardware.interface import RobotInterface, Status
from forcectl.hardware.safety import SafetySupervisor, Trip
from forcectl.hardware.simrobot import SimRobotInterface, scenario_digest

__all__ = ["deploy", "warm_up", "Stall", "EXIT_STATUS", "TIMING_COLUMNS", "timing_summary", "FLUSH_ROWS"]

#: exit status of ``forcectl deploy`` per run status
EXIT_STATUS = {"ok": 0, "diverged": 1, "safety_trip": 4, "robot_safe_mode": 4, "robot_lost": 4,
               "internal_error": 5, "lost_samples": 6, "interrupted": 130, "terminated": 143}

TIMING_COLUMNS = ["k", "t", "received", "t_receive", "t_compute_start", "compute", "t_send", "lateness", "missed",
                  "robot_applied", "robot_late_total"]

#: rows of timeseries.csv / timing.csv written at a time during the session (0.11 s at T = 7 ms)
FLUSH_ROWS = 16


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


def timing_summary(timing: dict[str, np.ndarray], T: float, robot_late_total: int | None = None) -> dict[str, Any]:
    """p50/p99/max compute time, cycle jitter (receive intervals − T), misses (the robot's count), losses."""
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

    held = int(np.sum(applied == 0))
    return {
        "samples": int(len(kk)),
        "T": T,
        "compute_p50": q(comp, 50), "compute_p99": q(comp, 99), "compute_max": float(comp.max()) if comp.size else
        float("nan"),
        "jitter_std": float(np.std(dt)) if dt.size else float("nan"),
        "jitter_p99_abs": q(np.abs(dt), 99), "jitter_max_abs": float(np.abs(dt).max()) if dt.size else float("nan"),
        "lateness_p99": q(lat, 99), "lateness_max": float(lat.max()) if lat.size else float("nan"),
        # what the robot held (its CMD_HELD reports, one per sample of the run whose next measurement came)
        "deadline_misses": held,
        # the robot's own cumulative count of late or missing commands, as of the last measurement received
        # (includes samples whose report was lost, and any after the run's last sample)
        "robot_late_total": robot_late_total,
        # the client's estimate from its own clock (commands sent after the deadline it infers)
        "client_late": int(np.sum(timing["lateness"][np.isfinite(timing["lateness"])] > 0)),
        "lost_measurements": int(np.sum(~rec)),
        "robot_held": held,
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
            f"p99 {us(s['jitter_p99_abs'])}, max {us(s['jitter_max_abs'])}; commands held by the robot "
            f"{s['deadline_misses']} (client's estimate of late sends {s['client_late']}), "
            f"lost measurements {s['lost_measurements']}")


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


def warm_up(scenario: Any, samples: int = 3) -> float:
    """Load every compiled kernel of the scenario's controller before a robot's clock starts.

    A throwaway build of ``scenario`` computes ``samples`` controller updates at the initial
    measurement, then as many after each scheduled switch (each mode's kernels), with everything a
    cycle of :func:`deploy` does after the update (supervisor, screen, Lyapunov function, a log row).
    The controller :func:`deploy` runs is another object: its results are not touched.

    Returns
    -------
    float
        The seconds it took.
    """
    from forcectl.sim.experiment import build

    t0 = time.perf_counter()
    sc = scenario
    exp = build(sc)
    ctrl = exp.controller
    T = float(ctrl.T)
    plant = exp.plant
    truth, meas = plant.truth(), plant.measure()
    if exp.sensors is not None:
        meas = exp.sensors.measure(sc.timing.t_start, meas, truth)
    n, m = truth.q.size, truth.lam.size
    log = _Log(max(1, samples * (1 + len(exp.switches))), n, m,
               getattr(getattr(plant, "constraint", None), "surface", None))
    sup = SafetySupervisor(sc.safety, n=n, T=T, robot=exp.controller_robot, t_force=sc.reference.t_i)
    screen = _Screen(exp.limits)
    row = 0
    t = sc.timing.t_start
    for sw in [None] + sorted(exp.switches, key=lambda s: s.t):
        if sw is not None:
            sw.action()
            t = max(t, sw.t)
        for _ in range(samples):
            tau = ctrl.update(t, meas.q, meas.force)
            vel = ctrl.velocity_estimate() if hasattr(ctrl, "velocity_estimate") else np.full(n, np.nan)
            sup.check(t, tau, meas.q, meas.force, 0.0, True)
            screen.passes(truth, ctrl, tau, vel)
            V, nx = ctrl.lyapunov(truth.q, truth.qdot) if hasattr(ctrl, "lyapunov") else (math.nan, math.nan)
            if row < log.N:
                log.write(row, t, truth, meas, exp.reference.joint(t)[0], exp.reference.cartesian(t),
                          exp.reference.force(t), ctrl, vel, tau, V, nx)
                row += 1
            t += T
    return time.perf_counter() - t0


class _TimingWriter:
    """``timing.csv`` appended during the session (rows are final once the next measurement came)."""

    def __init__(self, path: Path | None, n: int) -> None:
        self.path = path
        self.done = 0
        self._fh = None
        self.columns = TIMING_COLUMNS + [f"tau_sent{i + 1}" for i in range(n)]
        if path is not None:
            self._fh = open(path, "w")
            self._fh.write(",".join(self.columns) + "\n")
            self._fh.flush()

    def upto(self, tim: dict[str, np.ndarray], rows: int) -> None:
        if self._fh is None or rows <= self.done:
            return
        data = np.column_stack([tim[c][self.done:rows] for c in self.columns])
        fmt = ["%.9g"] * len(TIMING_COLUMNS) + ["%.17g"] * (len(self.columns) - len(TIMING_COLUMNS))
        np.savetxt(self._fh, data, delimiter=",", fmt=fmt)
        self._fh.flush()
        self.done = rows

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def deploy(*, scenario: Any, robot: RobotInterface | str = "sim", out: str | Path | None = None,
           figures: bool = True, lockstep: bool = False, deadline: float | None = None, max_misses: int = 5,
           stall: Stall | None = None, lost_timeout: float | None = None, stream: TextIO | None = None,
           on_cycle: Callable[[int], None] | None = None, realtime: bool = False,
           overwrite: bool = False) -> Result:
    """Run the scenario's controller against ``robot``; with ``out``, write the run folder.

    Parameters
    ----------
    scenario
        The resolved scenario (the same object ``forcectl run`` would simulate).
    robot
        An adapter, ``"sim"`` (the in-process :class:`~.simrobot.SimRobotInterface`), ``"udp://HOST:PORT"`` or
        ``"franka://HOST"`` (:class:`~.franka.FrankaRobot`).
    out
        Run folder: checked and locked before the session (:func:`forcectl.util.outdir.prepare`, unless
        this process holds it already), streamed during it, completed when the run stops.
    lockstep, deadline, max_misses
        For ``"sim"``: lockstep instead of real time; the robot's deadline (s); its missed-command limit.
        ``max_misses`` (at most :data:`~.simrobot.MAX_HOLD` / T) is also the number of consecutive lost
        measurements after which the robot is lost.
    stall
        Inject a sleep into one controller update (fault test).
    lost_timeout
        No measurement for this long (s) and the robot is lost (default max(max_misses·T, 0.25 s)).
    on_cycle
        Called with k after every cycle (tests inject faults with it).
    realtime
        Freeze the garbage collector during the session (:class:`~.realtime.GcPaused`; SCHED_FIFO and
        mlockall are process settings: :func:`forcectl.hardware.realtime.enter`).
    overwrite
        Passed to the folder check (an ``out`` holding other files).

    Returns
    -------
    Result
        ``meta["status"]`` is one of :data:`EXIT_STATUS`; ``meta["exit_status"]`` the process status;
        ``metrics["timing"]`` the timing summary; ``timing`` (attribute) the per-sample timing columns.

    Raises
    ------
    ScenarioError
        The robot does not match the scenario (joints, force channels, T, t_start), a controller that
        needs what a robot does not give, or ``max_misses`` beyond the held-torque bound.
    OutputError
        ``out`` cannot be used (before anything else).
    """
    from forcectl.sim.experiment import build, _sensor_metrics
    from forcectl.hardware.realtime import GcPaused
    from forcectl.hardware.simrobot import MAX_HOLD, check_max_misses
    from forcectl.results.stream import TimeSeriesWriter, metrics_of
    from forcectl.util import outdir
    from forcectl.util.atomic import write_text

    stream = stream or sys.stderr
    sc = scenario
    if sc.controller.type == "full_state":
        raise ScenarioError([("controller.type", "full_state needs the true joint velocity (a tachometer); a robot "
                                                 "interface gives encoders and the force sensor only")])
    try:
        check_max_misses(max_misses, float(sc.timing.T), MAX_HOLD)
    except ValueError as exc:
        raise ScenarioError([("--max-misses", str(exc))]) from None
    owned = False
    if out is not None:
        out = Path(out)
        if not outdir.held(out):
            outdir.prepare(out, key=outdir.command_key("api-deploy", sc.to_yaml()), command="forcectl.deploy",
                           overwrite=overwrite)
            owned = True
    try:
        return _deploy(sc, robot, out, figures, lockstep, deadline, max_misses, stall, lost_timeout, stream,
                       on_cycle, realtime, build, _sensor_metrics, GcPaused, TimeSeriesWriter, metrics_of,
                       write_text)
    finally:
        if owned:
            outdir.release(out)


def _deploy(sc, robot, out, figures, lockstep, deadline, max_misses, stall, lost_timeout, stream, on_cycle,
            realtime, build, _sensor_metrics, GcPaused, TimeSeriesWriter, metrics_of, write_text) -> Result:
    import json

    t_warm = warm_up(sc)
    exp = build(sc)
    ctrl = exp.controller
    T = float(ctrl.T)
    t_start, t_end = sc.timing.t_start, sc.timing.t_end
    N = _n_samples(t_start, t_end, T)
    n = exp.controller_robot.n
    m = int(exp.plant.truth().lam.size)
    surface = getattr(getattr(exp.plant, "constraint", None), "surface", None)
    model_surface = getattr(getattr(ctrl, "constraint", None), "surface", None) or surface
    iface = _make_robot(robot, sc, lockstep=lockstep, deadline=deadline, max_misses=max_misses)
    prepare = getattr(iface, "prepare", None)
    if callable(prepare):
        prepare()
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
    sink = tw = None
    if out is not None:
        try:
            write_text(out / "scenario.yaml", sc.to_yaml())
            write_text(out / "metrics.json", json.dumps({
                "meta": {"scenario": sc.name, "status": "running",
                         "note": "written when the session started and replaced when it ends: a folder that still "
                                 "holds this file was not finished (the process was killed); timeseries.csv and "
                                 "timing.csv hold every row written until then"},
                "metrics": {"status": "running"}, "events": []}, indent=2))
            sink = TimeSeriesWriter(out / "timeseries.csv", N, v_tolerance=sc.metrics.v_tolerance, direct=True)
            tw = _TimingWriter(out / "timing.csv", exp.controller_robot.n)
        except (OSError, OutputError) as exc:  # the folder was probed before; the robot is released either way
            iface.close()
            raise OutputError(f"cannot write into {out}: {getattr(exc, 'strerror', None) or exc}", path=out) from None
    digest = scenario_digest(sc)
    same = not info.scenario_digest or info.scenario_digest == digest
    if not same:
        stream.write(f"warning: the robot simulates another scenario (digest {info.scenario_digest}, "
                     f"this one {digest}): the run is not comparable with `forcectl run`\n")
    log = _Log(N, n, m, surface, sink=sink, meta=None, chunk=FLUSH_ROWS)  # the columns of loop.simulate
    tim = {c: np.full(N, np.nan) for c in TIMING_COLUMNS}
    tim["k"] = np.arange(N, dtype=float)
    tim["t"] = t_start + T * np.arange(N)
    tim["received"] = np.zeros(N)
    for i in range(n):  # the command sent for sample k (NaN: none was sent)
        tim[f"tau_sent{i + 1}"] = np.full(N, np.nan)
    received = np.zeros(N, dtype=bool)
    row_of = np.full(N, -1, dtype=np.int64)  # the log row of sample k (rows are dense: lost samples have none)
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
    internal: BaseException | None = None
    braked = False
    held: Any = None
    late_total: list[int] = []
    offsets: deque[float] = deque(maxlen=8)  # r_j − jT of the last arrivals: their min anchors the schedule
    #: no measurement for this long: the robot is lost (the robot itself brakes after max_misses samples)
    lost_timeout = max(info.max_misses * T, 0.25) if lost_timeout is None else float(lost_timeout)
    rows = 0
    first_meas_wait = 10.0
    wait_lockstep = 5.0
    mono0 = time.monotonic()
    truth_seen: list[bool] = []
    request = getattr(iface, "request", None)
    request = request if callable(request) else None

    def brake(reason: str) -> None:
        nonlocal braked
        if not braked:
            braked = True
            iface.brake(reason)

    def absorb(meas) -> None:
        """Measurement seq = j reports what the robot applied over [t_{j−1}, t_j): patch row j − 1."""
        late_total.append(int(meas.late_total))
        j = meas.seq - 1
        if 0 <= j < N:
            tim["robot_applied"][j] = 1.0 if meas.status & Status.CMD_APPLIED else (
                0.0 if meas.status & Status.CMD_HELD else np.nan)
            tim["missed"][j] = 1.0 - tim["robot_applied"][j]
            tim["robot_late_total"][j] = meas.late_total
            r = int(row_of[j])
            if r >= log.offset:  # not streamed out yet (always so for the previous sample)
                log.s["tau"][r - log.offset] = meas.tau_applied_prev
            if actuator is not None:
                actuator.apply(t_start + j * T, meas.tau_cmd_prev)

    def first_measurement():
        """Measurement 0, asked for again every 0.1 s (a lost first measurement is re-requested)."""
        end = time.monotonic() + (wait_lockstep if info.lockstep else first_meas_wait)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            meas = iface.read(min(0.1, left))
            if meas is not None:
                return meas
            if request is not None:
                request(0)

    k = 0
    cycle = -1  # the last sample a cycle was started for
    with _Stop() as stop, GcPaused(realtime):
        try:
            while k < N:
                if stop.signal is not None:
                    status = "interrupted" if stop.signal == signal.SIGINT else "terminated"
                    detail = f"signal {signal.Signals(stop.signal).name}"
                    brake(detail)
                    break
                cycle = k
                t = t_start + k * T
                while switches and switches[0].t <= t + 1e-12:
                    sw = switches.pop(0)
                    sw.action()
                    events.append({"t": t, "kind": sw.kind, "detail": sw.detail})
                while True:
                    if k == 0:
                        meas = first_measurement()
                        timeout = first_meas_wait
                    else:
                        timeout = wait_lockstep if info.lockstep else lost_timeout
                        meas = iface.read(max(timeout, 0.0))
                    if meas is None or meas.seq >= k:
                        break
                    absorb(meas)  # a straggler of a sample already given up for lost
                said = getattr(iface, "safe_reason", None) or getattr(iface, "bye_reason", None)
                if meas is None and said:  # the robot said it braked (SAFE / BYE), its last measurements lost
                    status, detail = "robot_safe_mode", str(said)
                    brake(detail)
                    events.append({"t": t, "kind": "robot_safe_mode", "detail": detail})
                    break
                if meas is None:
                    status = "robot_lost"
                    detail = (f"no measurement from the robot for {timeout:.3g} s (expected sample t = {t:.4f} s)"
                              if held is not None else "no first measurement from the robot")
                    brake(detail)
                    events.append({"t": t, "kind": "robot_lost", "detail": detail})
                    break
                garbage = sup.check_measurement(meas, k, m=m, t_start=t_start, N=N, max_misses=info.max_misses)
                if garbage is not None:
                    trip = garbage
                    brake(trip.message())
                    status, detail = "safety_trip", trip.message()
                    events.append({"t": t, "kind": "safety_trip", "detail": detail})
                    break
                if meas.seq > k:  # samples k..seq−1 came late (skipped) or never: the controller still steps
                    early = {}
                    for s_ in getattr(meas, "skipped", ()):
                        if s_.safe_mode and s_.seq >= k:  # the robot braked already: stop at the first saying so
                            meas = s_
                            break
                        early[s_.seq] = s_
                    while k < meas.seq and k < N:
                        t = t_start + k * T
                        sm = early.get(k)
                        if sm is not None and sup.check_measurement(sm, k, m=m, t_start=t_start, N=N,
                                                                    max_misses=info.max_misses) is None:
                            # it arrived, too late for its command: the controller and the log take it, the
                            # command is not sent (the robot held)
                            absorb(sm)
                            tau = ctrl.update(t, sm.q, sm.force)
                            held = sm
                            tim["t_receive"][k] = sm.t_receive - mono0
                            tim["received"][k] = 1.0
                            received[k] = True
                            vel = ctrl.velocity_estimate() if has_v else no_vel
                            truth = sm.truth if sm.truth is not None else _pseudo_truth(
                                sm, exp.controller_robot, vel, model_surface)
                            V, nx = ctrl.lyapunov(truth.q, truth.qdot) if has_V else (math.nan, math.nan)
                            log.write(rows, t, truth, Measurement(q=sm.q, force=sm.force), reference.joint(t)[0],
                                      reference.cartesian(t), reference.force(t), ctrl, vel, tau, V, nx)
                            row_of[k] = rows
                            rows += 1
                        elif held is not None:
                            ctrl.update(t, held.q, held.force)
                        k += 1
                    cycle = min(k, N - 1)
                    if k >= N:
                        absorb(meas)
                        break
                    t = t_start + k * T
                absorb(meas)
                if meas.safe_mode:
                    status = "robot_safe_mode"
                    detail = getattr(iface, "safe_reason", None) or getattr(
                        getattr(iface, "robot", None), "safe_reason", None) or "the robot reports its safe mode"
                    brake(detail)
                    events.append({"t": meas.t, "kind": "robot_safe_mode", "detail": detail})
                    break
                r = meas.t_receive
                if k > 0:  # sample 0 is published before the robot's clock starts (with command 0)
                    offsets.append(r - k * T)
                tim["t_receive"][k] = r - mono0
                tim["received"][k] = 1.0
                received[k] = True
                held = meas
                c0 = time.monotonic()
                tau = ctrl.update(t, held.q, held.force)
                if stall is not None and stall.at - 1e-12 <= t < stall.at + T - 1e-12:
                    time.sleep(stall.sleep)
                c1 = time.monotonic()
                in_force = getattr(ctrl, "m", 1) > 0 and t >= sc.reference.t_i - 1e-12
                trip = sup.check(t, tau, held.q, held.force, c1 - c0, in_force)
                truth = meas.truth
                vel = ctrl.velocity_estimate() if has_v else no_vel
                if truth is None:
                    truth = _pseudo_truth(meas, exp.controller_robot, vel, model_surface)
                bad = None if screen.passes(truth, ctrl, tau, vel) else _check(t, truth, ctrl, tau, vel, limits)
                if trip is not None:
                    brake(trip.message())  # the brake first: τ_k is never sent
                elif bad is not None:
                    brake(f"diverged at t = {t:.4f} s: {bad[0]} = {bad[1]:.4g}")
                else:
                    iface.write(k, tau)
                    ts = time.monotonic()
                    for i in range(n):
                        tim[f"tau_sent{i + 1}"][k] = tau[i]
                    tim["t_send"][k] = ts - mono0
                    if not info.lockstep and offsets and k > 0:
                        tim["lateness"][k] = ts - (min(offsets) + k * T + info.deadline)
                # diagnostics after the command (or the brake) left
                tim["t_compute_start"][k] = c0 - mono0
                tim["compute"][k] = c1 - c0
                if not truth_seen:
                    truth_seen.append(meas.truth is not None)
                V, nx = ctrl.lyapunov(truth.q, truth.qdot) if has_V else (math.nan, math.nan)
                log.write(rows, t, truth, Measurement(q=meas.q, force=meas.force), reference.joint(t)[0],
                          reference.cartesian(t), reference.force(t), ctrl, vel, tau, V, nx)
                row_of[k] = rows
                rows += 1
                if tw is not None and rows % FLUSH_ROWS == 0:
                    tw.upto(tim, k)
                if trip is not None:  # a trip wins over a divergence of the same cycle
                    status = "safety_trip"
                    detail = trip.message()
                    events.append({"t": t, "kind": "safety_trip", "detail": detail})
                    k += 1
                    break
                if bad is not None:
                    failure = {"time": t, "quantity": bad[0], "value": bad[1], "hint": _hint(ctrl, truth.q, bad[0])}
                    status = "diverged"
                    detail = f"diverged at t = {t:.4f} s: {bad[0]} = {bad[1]:.4g}"
                    k += 1
                    break
                if on_cycle is not None:
                    on_cycle(k)
                k += 1
        except KeyboardInterrupt:
            status, detail = "interrupted", "KeyboardInterrupt"
        except Exception as exc:  # a bug: brake first, write what there is, then let it propagate
            internal = exc
            status, detail = "internal_error", f"internal error: {type(exc).__name__}: {exc}"
        finally:
            # the robot first: brake (unless the run ended normally), then the last applied torque, then close
            if status != "ok":
                brake(detail or status)
            if status in ("ok", "safety_trip", "diverged", "interrupted", "terminated") and rows > 0:
                last = int(np.flatnonzero(row_of >= 0)[-1])
                end = time.monotonic() + (wait_lockstep if info.lockstep else 4 * T)
                while time.monotonic() < end:
                    mm = iface.read(max(end - time.monotonic(), 0.0))
                    if mm is None:
                        break
                    absorb(mm)
                    if mm.seq > last:
                        break
            iface.close()
    ncols = cycle + 1 if status != "ok" else N
    lost = np.flatnonzero(~received[:ncols])
    if status == "ok" and lost.size:
        ts_ = ", ".join(f"{t_start + j * T:.4f}" for j in lost[:8]) + (", ..." if lost.size > 8 else "")
        status = "lost_samples"
        detail = (f"ran to the end, but {lost.size} of {N} samples have no measurement (lost on the way; their "
                  f"commands were not sent, the robot held): t = {ts_} s")
        events.append({"t": float(t_start + lost[0] * T), "kind": "lost_samples", "detail": detail})
    if status != "ok":
        stream.write(f"forcectl deploy: stopped: {detail}\n" if status != "lost_samples" else
                     f"forcectl deploy: {detail}\n")
    md = dict(exp.meta)
    last_t = float(t_start + int(np.flatnonzero(row_of >= 0)[-1]) * T) if rows else t_start
    md.update({"t_start": t_start, "t_end": last_t if status not in ("ok", "lost_samples") else t_end,
               "T": T, "n": n, "m": m, "status": status,
               "deploy": {"robot": robot if isinstance(robot, str) else type(robot).__name__,
                          "robot_info": {k_: getattr(info, k_) for k_ in info.__dataclass_fields__},
                          "same_scenario": same, "lockstep": info.lockstep,
                          "truth": ("the simulator's truth sent by the robot" if truth_seen[0] else
                                    "measurements (the robot sends no truth): q = encoders, qdot = the controller's "
                                    "estimate, lambda = force sensor, x and phi from q by the controller's model")
                          if truth_seen else "none",
                          "stop": detail, "exit_status": EXIT_STATUS[status], "warm_up_s": t_warm,
                          "lost_samples": [float(t_start + j * T) for j in lost[:1000]],
                          "link": {k_: getattr(iface, k_) for k_ in ("malformed", "foreign", "skipped")
                                   if isinstance(getattr(iface, k_, None), int)},
                          "realtime_gc_frozen": bool(realtime),
                          "safety": sup.describe()}})
    if hasattr(iface, "describe"):  # an adapter that reports what it did (franka: gravity, thresholds, tare)
        md["deploy"]["adapter"] = iface.describe()
    if failure is not None:
        md["divergence"] = failure
    if trip is not None:
        md["safety_trip"] = trip.as_dict()
    md["exit_status"] = EXIT_STATUS[status]
    res = log.result(rows, md, sorted(events, key=lambda e: e["t"]))
    res.metrics = metrics_of(res, v_tolerance=sc.metrics.v_tolerance)
    _sensor_metrics(exp, res)
    timing = {c: v[:ncols] for c, v in tim.items()}
    res.timing = timing  # type: ignore[attr-defined]
    summary = timing_summary(timing, T, late_total[-1] if late_total else None)
    res.metrics["timing"] = summary
    if out is not None:
        tw.upto(tim, ncols)
        tw.close()
        res.save(out, sc.to_yaml(), figures=figures)
    if internal is not None:
        raise internal
    return res
