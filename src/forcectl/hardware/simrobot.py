"""A scenario's plant as a robot: sensors, actuators, a sample clock, missed-command counting and a brake.

:class:`SimulatedRobot` is the robot side of every test without hardware. It is built by the same
:func:`forcectl.sim.experiment.build` as ``forcectl run`` (so plant, sensor and actuator models, seeds and
initial state are those of the simulation) and does, per sample k, exactly what the offline loop
(:func:`forcectl.sim.loop.simulate`) does around the controller:

1. :meth:`measure` — ``truth()``, ``measure()`` and the sensor models at t_k (once per sample: the
   noise streams and filters advance once per sample, as offline);
2. :meth:`apply` — the actuator model on the command and ``plant.step(tau, T)`` over [t_k, t_k + T).

Every command passes the robot's own checks before it is used (in this order):

* **rejected** — a command with the wrong number of joints or a NaN/infinite entry is dropped and
  counted (``rejected_total``); for the robot it is a missing command;
* **torque limit** — |τ_i| is clipped to ``torque_limit``_i (default the robot file's
  ``torque_limits``; a robot without finite limits cannot be served);
* **torque-rate limit** — τ_i − τ_prev,i is clipped to ±``torque_rate_limit``_i·T, τ_prev the command
  the robot used over the previous interval (default the robot file's ``torque_rate_limits``, else
  1000 N·m/s: libfranka's ``kMaxTorqueRate``), from the second command taken on (as the
  supervisor's ``torque_rate`` rule, the first has no previous command); a clipped command is
  reported ``SATURATED``.

A missing, late or rejected command (``apply(None)``) holds the previous command; after
``max_misses`` consecutive ones the robot enters its **safe mode**. ``max_misses``·T, the longest a
torque is held, may not exceed ``max_hold`` (default :data:`MAX_HOLD` = 0.1 s). The safe mode is a
brake: a zero-velocity hold about the pose where it engaged, computed by the robot itself from its
own state every sample,

    τ_brake = g(q) + diag(H(q_b)) (ω_b² (q_b − q) − 2 ω_b q̇),        ω_b = 2π·3 Hz,

(critically damped per joint on the diagonal of the robot's own inertia), through the same torque
and torque-rate limits (so it is bounded by ``torque_limit``) and the actuator model. Commands are
then ignored until a new session. The reason is kept in ``safe_reason``.

:class:`SimRobotInterface` is the in-process adapter of the robot-interface contract
(``forcectl deploy --robot sim``): the same robot, with its clock either real (a sample every T of
``time.monotonic()``, commands after the deadline are late) or lockstep.
"""
from __future__ import annotations

import hashlib
import math
import time
from typing import Any

import numpy as np

from forcectl.plants.base import PlantState
from forcectl.hardware.interface import RobotInfo, RobotMeasurement, Status

__all__ = ["SimulatedRobot", "SimRobotInterface", "BRAKE_OMEGA", "MAX_HOLD", "DEFAULT_TORQUE_RATE_LIMIT",
           "scenario_digest", "check_max_misses"]

#: bandwidth of the brake's zero-velocity hold (rad/s)
BRAKE_OMEGA = 2.0 * math.pi * 3.0
#: the longest a robot holds a torque without a valid command before it brakes (s): max_misses·T ≤ MAX_HOLD
MAX_HOLD = 0.1
#: the torque-rate limit when the robot file gives none (N·m/s): libfranka's kMaxTorqueRate
DEFAULT_TORQUE_RATE_LIMIT = 1000.0


def check_max_misses(max_misses: int, T: float, max_hold: float = MAX_HOLD) -> None:
    """Raise ValueError unless 1 ≤ max_misses and max_misses·T ≤ max_hold (the held-torque bound)."""
    if int(max_misses) != max_misses or max_misses < 1:
        raise ValueError(f"max_misses must be an integer >= 1 (got {max_misses})")
    if max_misses * T > max_hold * (1 + 1e-9):
        raise ValueError(f"max_misses = {max_misses} at T = {1e3 * T:g} ms holds a torque for up to "
                         f"{1e3 * max_misses * T:g} ms without a valid command, more than the bound of "
                         f"{1e3 * max_hold:g} ms: use at most {max(1, int(max_hold / T + 1e-9))} "
                         f"(or raise max_hold)")


def scenario_digest(scenario: Any) -> str:
    """A short digest of the resolved scenario (both ends of a session can check they run the same one)."""
    return hashlib.sha256(scenario.to_yaml().encode()).hexdigest()[:16]


class SimulatedRobot:
    """The plant of ``scenario`` with its sensors and actuators, sample by sample.

    Parameters
    ----------
    scenario
        A :class:`~forcectl.scenario.Scenario`; its plant, sensors, actuators, T and t_start are used.
    deadline
        Seconds after publishing sample k by which the command for it must arrive (default T/2).
    max_misses
        Consecutive late or missing commands after which the robot brakes.
    lockstep
        Reported in :class:`RobotInfo` (the robot waits for every command).
    torque_limit, torque_rate_limit
        The robot's limits on the commands it takes (N·m, N·m/s; one or per joint; default the robot
        file's, see the module docstring).
    max_hold
        The bound on max_misses·T (s).
    """

    def __init__(self, scenario: Any, *, deadline: float | None = None, max_misses: int = 5,
                 lockstep: bool = False, torque_limit: Any = None, torque_rate_limit: Any = None,
                 max_hold: float = MAX_HOLD) -> None:
        from forcectl.sim.experiment import build

        check_max_misses(max_misses, float(scenario.timing.T), max_hold)
        exp = build(scenario)
        self.scenario = scenario
        self.plant = exp.plant
        self.robot = exp.plant_robot
        self.sensors = exp.sensors
        self.T = float(scenario.timing.T)
        self.t_start = float(scenario.timing.t_start)
        self.n = self.robot.n
        self.m = int(self.plant.truth().lam.size)
        self.k = 0
        self.max_misses = int(max_misses)
        self.deadline = 0.5 * self.T if deadline is None else float(deadline)
        if not 0.0 < self.deadline < self.T:
            raise ValueError(f"deadline must lie in (0, T = {self.T:g} s) (got {self.deadline:g})")
        self.lockstep = bool(lockstep)
        self.torque_limit = self._limit_vec(torque_limit, self.robot.torque_limits, "torque_limit", "torque_limits")
        if torque_rate_limit is None:  # the robot file's, libfranka's where it gives none
            file_rate = np.asarray(getattr(self.robot, "torque_rate_limits", None) if getattr(
                self.robot, "torque_rate_limits", None) is not None else np.full(self.n, np.inf), float)
            torque_rate_limit = np.where(np.isfinite(file_rate), file_rate, DEFAULT_TORQUE_RATE_LIMIT)
        self.torque_rate_limit = self._limit_vec(torque_rate_limit, None, "torque_rate_limit", "")
        self.max_hold = float(max_hold)
        self.consecutive_misses = 0
        self.late_total = 0
        self.rejected_total = 0
        self.limited_total = 0
        self.applied_total = 0
        self.safe_reason: str | None = None
        self.safe_since: float | None = None
        self._q_brake: np.ndarray | None = None
        self._h_brake: np.ndarray | None = None
        tau0 = getattr(self.plant, "tau", None)
        self._tau_cmd = np.array(tau0 if tau0 is not None else self.robot.gravity(self.plant.truth().q), float)
        self._tau_applied = self._tau_cmd.copy()
        self._rated = False  # a command was taken: the rate limit applies from the next one
        self._tau_req = self._tau_cmd.copy()  # the command as taken, before the robot's limits (tau_cmd_prev)
        self._status_prev = Status.OK
        self._measured_k = -1
        self._last: RobotMeasurement | None = None
        self.info = RobotInfo(n=self.n, m=self.m, T=self.T, t_start=self.t_start, deadline=self.deadline,
                              lockstep=self.lockstep, name=f"simulated {self.plant.name} ({scenario.name})",
                              max_misses=self.max_misses, safe_mode="brake: zero-velocity hold",
                              scenario_digest=scenario_digest(scenario))

    def _limit_vec(self, value: Any, default: Any, name: str, robot_key: str) -> np.ndarray:
        v = default if value is None else value
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.size == 1:
            a = np.full(self.n, float(a[0]))
        if a.size != self.n:
            raise ValueError(f"{name} has {a.size} entries, the robot has {self.n} joints")
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            src = f"the robot file's {robot_key}" if value is None and robot_key else name
            raise ValueError(f"{name}: {src} = {a.tolist()} must be finite and > 0 on every joint (a robot "
                             f"without torque limits cannot be served; give them in the robot file or as {name})")
        return a

    def limit(self, cmd: np.ndarray) -> np.ndarray:
        """``cmd`` through the torque limit, then the torque-rate limit against the previous command."""
        out = np.clip(cmd, -self.torque_limit, self.torque_limit)
        if not self._rated and not self.safe_mode:
            return out  # the first command of a session has no previous command to be rated against
        step = self.torque_rate_limit * self.T
        return np.clip(out, self._tau_cmd - step, self._tau_cmd + step)

    @property
    def t(self) -> float:
        """The robot's time of the current sample t_k = t_start + kT."""
        return self.t_start + self.k * self.T

    @property
    def safe_mode(self) -> bool:
        return self.safe_reason is not None

    def measure(self) -> RobotMeasurement:
        """The measurement of sample k (computed once; a second call returns the same one)."""
        if self._measured_k == self.k and self._last is not None:
            return self._last
        truth = self.plant.truth()
        meas = self.plant.measure()
        t = self.t
        if self.sensors is not None:
            meas = self.sensors.measure(t, meas, truth)
        fs = getattr(self.sensors, "force", None) if self.sensors is not None else None
        fvec = np.array(fs.last_force, float) if fs is not None and getattr(fs, "last_force", None) is not None \
            else np.full(3, np.nan)
        status = self._status_prev | (Status.SAFE_MODE if self.safe_mode else Status.OK)
        if self.lockstep:
            status |= Status.LOCKSTEP
        truth_copy = PlantState(t=truth.t, q=np.array(truth.q, float), qdot=np.array(truth.qdot, float),
                                lam=np.array(truth.lam, float), phi=np.array(truth.phi, float),
                                x=np.array(truth.x, float), force=np.array(truth.force, float),
                                extra=dict(truth.extra))
        self._last = RobotMeasurement(seq=self.k, t=t, q=np.array(meas.q, float), force=np.array(meas.force, float),
                                      force_vector=fvec, status=status, tau_applied_prev=self._tau_applied.copy(),
                                      tau_cmd_prev=self._tau_req.copy(), late_total=self.late_total, truth=truth_copy)
        self._measured_k = self.k
        return self._last

    def engage_safe_mode(self, reason: str) -> None:
        """Brake from now on (idempotent: the first reason is kept)."""
        if self.safe_reason is not None:
            return
        self.safe_reason = reason
        self.safe_since = self.t
        q = np.array(self.plant.truth().q, float)
        self._q_brake = q
        self._h_brake = np.diag(self.robot.inertia(q)).copy()

    def brake_torque(self) -> np.ndarray:
        """τ_brake of the module docstring at the current state."""
        tr = self.plant.truth()
        w = BRAKE_OMEGA
        return self.robot.gravity(tr.q) + self._h_brake * (w * w * (self._q_brake - tr.q) - 2.0 * w * tr.qdot)

    def apply(self, tau: np.ndarray | None) -> None:
        """Apply the command for sample k over [t_k, t_k + T) and advance to k + 1.

        ``None`` (late or missing) holds the previous command and counts a miss, as does a command
        the robot rejects (wrong size, not finite); ``max_misses`` consecutive misses engage the safe
        mode. In safe mode the brake torque is applied instead. Every torque passes :meth:`limit`.
        """
        self.measure()  # the sample's measurement exists before its interval is integrated
        status = Status.OK
        if tau is not None and not self.safe_mode:
            tau = np.asarray(tau, dtype=float).reshape(-1)
            if tau.size != self.n or not np.all(np.isfinite(tau)):
                self.rejected_total += 1
                status |= Status.CMD_REJECTED
                tau = None
        req = self._tau_req
        if self.safe_mode:
            req = self.brake_torque()
            cmd = self.limit(req)
        elif tau is None:
            self.late_total += 1
            self.consecutive_misses += 1
            status |= Status.CMD_HELD
            cmd = self._tau_cmd
            if self.consecutive_misses >= self.max_misses:
                self.engage_safe_mode(f"{self.consecutive_misses} consecutive commands late or missing "
                                      f"(deadline {1e3 * self.deadline:.3g} ms after each measurement)")
                req = self.brake_torque()
                cmd = self.limit(req)
        else:
            self.consecutive_misses = 0
            self.applied_total += 1
            status |= Status.CMD_APPLIED
            req = tau
            cmd = self.limit(tau)
            self._rated = True
            if np.any(cmd != tau):
                self.limited_total += 1
                status |= Status.SATURATED
        applied = self.sensors.actuate(self.t, cmd) if self.sensors is not None else cmd
        if np.any(applied != cmd):
            status |= Status.SATURATED
        self.plant.step(applied, self.T)
        self._tau_cmd = np.array(cmd, float)
        self._tau_req = np.array(req, float)
        self._tau_applied = np.array(applied, float)
        self._status_prev = status
        self.k += 1

    def at_rest(self, tol: float = 1e-3) -> bool:
        """|q̇| < tol (rad/s) on every joint."""
        return bool(np.max(np.abs(self.plant.truth().qdot)) < tol)


class SimRobotInterface:
    """The in-process adapter: a :class:`SimulatedRobot` behind the robot-interface contract.

    Parameters
    ----------
    scenario
        The scenario whose plant is the robot.
    realtime
        True: the robot keeps the clock (sample k is published at w_0 + kT of ``time.monotonic()``;
        a command written after ``deadline`` s from then is late and the previous one is held).
        False: lockstep (every command is waited for).
    deadline, max_misses, limits
        As for :class:`SimulatedRobot` (``limits``: ``torque_limit``, ``torque_rate_limit``, ``max_hold``).
    """

    def __init__(self, scenario: Any, *, realtime: bool = True, deadline: float | None = None,
                 max_misses: int = 5, **limits: Any) -> None:
        self.robot = SimulatedRobot(scenario, deadline=deadline, max_misses=max_misses, lockstep=not realtime,
                                    **limits)
        self.realtime = realtime
        self.late_arrivals = 0
        self._w0: float | None = None
        self._pending = False  # measurement k published, no command applied yet

    def connect(self) -> RobotInfo:
        return self.robot.info

    def _tick(self, k: int) -> float:
        assert self._w0 is not None
        return self._w0 + k * self.robot.T

    def read(self, timeout: float) -> RobotMeasurement | None:
        r = self.robot
        if self._pending:  # no command for the published sample: it is missed
            r.apply(None)
        if self._w0 is None:
            self._w0 = time.monotonic()
        if self.realtime:  # the robot's clock ran on: every sample whose deadline passed was integrated, held
            while time.monotonic() > self._tick(r.k) + r.deadline:
                r.apply(None)
            wait = self._tick(r.k) - time.monotonic()
            if wait > timeout:
                time.sleep(max(0.0, timeout))
                return None
            if wait > 0:
                time.sleep(wait)
        m = r.measure()
        m.t_receive = time.monotonic()
        self._pending = True
        return m

    def write(self, seq: int, tau: np.ndarray) -> None:
        r = self.robot
        if seq != r.k or not self._pending:
            self.late_arrivals += 1  # an answer to a sample already integrated (counted held there): dropped
            return
        late = self.realtime and time.monotonic() > self._tick(seq) + r.deadline
        r.apply(None if late else np.asarray(tau, float))
        self._pending = False

    def brake(self, reason: str) -> None:
        self.robot.engage_safe_mode(reason)

    def close(self) -> None:
        if not self.robot.safe_mode:
            self.robot.engage_safe_mode("session closed by the client")
