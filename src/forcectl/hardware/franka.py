"""A Franka robot (FR3, Panda) through libfranka's Python bindings: ``forcectl deploy --robot franka://HOST``.

:class:`FrankaRobot` implements the robot-interface contract (:mod:`.interface`) with the official
bindings ``pylibfranka`` (extra ``forcectl[franka]``), in libfranka's torque control at the FCI's
1 kHz. It maps the five operations onto libfranka's *active control* interface:

``connect``
    ``Robot(HOST)`` (real-time scheduling enforced unless ``?realtime=ignore``), the robot's dynamics
    model (``load_model``), the robot's own collision thresholds set from the scenario's ``safety``
    section (:func:`collision_thresholds`), one state read to check the robot is idle and near the
    scenario's start pose q(t_start) (every joint within ``start_tolerance``, default 0.25 rad, else
    refused), then a joint-space quintic to the start pose under the robot's own joint impedance
    (peak ``move_speed`` = 0.2 rad/s; ``?move=0`` refuses instead) until every joint is within
    ``start_accuracy`` (2 mrad), and the tare of the wrench estimate (below). Torque control is not
    started yet, so a scenario that does not fit the robot (deploy's checks) ends with the robot idle.
``read``
    The first call starts torque control (``start_torque_control``); each call is one ``readOnce``
    (it blocks until the robot's next state; ``timeout`` is libfranka's own, which raises when the
    robot stops sending, and that is a safe-mode measurement below):
    the next robot state, numbered by libfranka's own clock (``seq`` advances by the state's duration
    over T = 1 ms, so a state libfranka skipped is a lost sample). q = the link-side encoders, λ_meas
    from the wrench (below). A libfranka exception (a reflex, a lost connection) is a measurement in
    the robot's safe mode whose ``safe_reason`` is libfranka's message.
``write``
    **libfranka adds gravity compensation itself** (the FR3's controller adds g(q) of its own model to
    every torque command), and forcectl's controllers compute the whole torque τ including g(q). So
    the adapter sends τ_cmd = τ − g(q), with g from libfranka's model (``Model.gravity`` of the
    state the command answers): the robot then applies τ. τ_cmd is rate-limited to the FR3's
    ``kMaxTorqueRate`` (1000 N·m/s per joint, libfranka's rate limiter; a faster change is refused by
    the robot with a torque-discontinuity reflex): a sample whose command was limited is reported as
    ``SATURATED``. A non-finite or wrongly sized command is never sent: the session is ended (brake).
``brake``
    Ends the torque session (a last command with ``motion_finished``) and ``Robot.stop()``: the FR3
    leaves the control loop and holds its pose with its own controller (the FCI's idle hold).
``close``
    Brakes if the session is still running.

**λ_meas.** Without an F/T sensor, λ_meas comes from the FR3's *estimated* external wrench
``O_F_ext_hat_K`` (base frame, at the stiffness frame K): its force part, as the force the robot
exerts on the environment (``wrench_sign`` = +1, the convention of libfranka issue 26; −1 flips it),
minus the tare, projected on the surface normal: λ = −(GGᵀ)⁻¹G F with G = ∇ψ(x(q)) at the contact
point of forcectl's model. The estimate is the FR3's joint-torque sensors minus its rigid-body
model, so it carries a **bias**: a few newtons with no contact at all, changing with the pose
(unmodelled joint friction, the "averaged across many robots" inertia model, the tool's load if it is
not set in Desk), and noise amplified near singular poses (franka_ros issue 404). The tare removes the
bias of the start pose only (mean over ``tare_samples`` states at rest before torque control); what is
left is an error of λ_meas that the force loop turns into a force error of the same size. An F/T
sensor at the flange removes it: pass ``ft_sensor`` (a callable returning the force the tool exerts
on the workpiece, world frame, N) to :class:`FrankaRobot`.

URL options (``franka://HOST?key=value&…``): ``realtime=enforce|ignore``, ``tare=1|0``,
``tare_samples=N``, ``wrench_sign=1|-1``, ``start_tolerance=RAD``, ``start_accuracy=RAD``, ``move=1|0``,
``move_speed=RAD/S``, ``torque_rate=N·m/s``.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable
from urllib.parse import parse_qs, urlparse

import numpy as np

from forcectl.errors import DependencyError, ForcectlError, ScenarioError
from forcectl.hardware.interface import RobotInfo, RobotMeasurement, Status

__all__ = ["FrankaError", "FrankaRobot", "parse_franka_url", "collision_thresholds", "normal_force",
           "rate_limit", "FR3_TORQUE_RATE", "FR3_SAMPLE_TIME", "DEFAULT_TORQUE_THRESHOLDS", "DEFAULT_FORCE_THRESHOLDS"]

#: the FCI's control period (s)
FR3_SAMPLE_TIME = 0.001
#: libfranka's kMaxTorqueRate (N·m/s, every joint): the largest change of the commanded torque the robot accepts
FR3_TORQUE_RATE = 1000.0
#: collision thresholds (N·m) when the scenario's safety section sets no torque limit: libfranka's examples'
DEFAULT_TORQUE_THRESHOLDS = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
#: Cartesian collision thresholds (N, N·m) when the scenario sets no max_normal_force: libfranka's examples'
DEFAULT_FORCE_THRESHOLDS = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
#: the robot's reflex (upper threshold) sits this factor above the supervisor's own limit: a second line
REFLEX_FACTOR = 1.5


class FrankaError(ForcectlError):
    """The Franka cannot be used: unreachable, not idle, not at the start pose, or a bad ``franka://`` URL."""


def parse_franka_url(url: str) -> tuple[str, dict[str, Any]]:
    """``franka://HOST[?realtime=ignore&tare=0&…]`` → (host, keyword arguments of :class:`FrankaRobot`).

    Raises
    ------
    FrankaError
        Another scheme, no host, an unknown option or a bad value (each named).
    """
    u = urlparse(url)
    if u.scheme != "franka" or not u.hostname:
        raise FrankaError(f"--robot {url!r}: expected franka://HOST (the robot's FCI address)")
    host = u.hostname if u.port is None else f"{u.hostname}:{u.port}"
    kw: dict[str, Any] = {}
    conv: dict[str, Callable[[str], Any]] = {
        "realtime": lambda v: {"enforce": True, "ignore": False}[v],
        "tare": lambda v: {"1": True, "0": False}[v],
        "tare_samples": int, "wrench_sign": lambda v: {"1": 1.0, "-1": -1.0}[v],
        "start_tolerance": float, "torque_rate": float, "move": lambda v: {"1": True, "0": False}[v],
        "move_speed": float, "start_accuracy": float}
    for key, values in parse_qs(u.query, keep_blank_values=True).items():
        if key not in conv:
            raise FrankaError(f"--robot {url!r}: unknown option {key!r} (known: {', '.join(conv)})")
        try:
            kw[key] = conv[key](values[-1])
        except (KeyError, ValueError):
            raise FrankaError(f"--robot {url!r}: bad value {values[-1]!r} for {key}") from None
    if kw.get("tare_samples", 1) < 1:
        raise FrankaError(f"--robot {url!r}: tare_samples must be >= 1")
    for key in ("start_tolerance", "torque_rate", "move_speed", "start_accuracy"):
        if key in kw and not (math.isfinite(kw[key]) and kw[key] > 0):
            raise FrankaError(f"--robot {url!r}: {key} must be a positive number")
    return host, kw


def collision_thresholds(safety: Any, effort: np.ndarray | None = None
                         ) -> tuple[list[float], list[float], list[float], list[float]]:
    """The FR3's collision behaviour from a scenario's ``safety`` section.

    The robot's reflex is the second line behind forcectl's supervisor, so its *upper* thresholds sit
    :data:`REFLEX_FACTOR` above the supervisor's limits: per joint REFLEX_FACTOR·``torque_limit``
    (capped at ``effort``, the robot's own torque limits) for the joint torques, and
    REFLEX_FACTOR·``max_normal_force`` for the three Cartesian forces (the moments keep the default
    25 N·m). The *lower* (contact) thresholds are half the upper ones. Without a safety section, or for
    a limit it leaves unset: libfranka's examples' values (:data:`DEFAULT_TORQUE_THRESHOLDS`,
    :data:`DEFAULT_FORCE_THRESHOLDS`), for which the robot's lower and upper are equal.

    Returns
    -------
    lower_torque, upper_torque, lower_force, upper_force
        Seven joint torques (N·m) and six Cartesian wrench components (N, N·m), as
        ``Robot.set_collision_behavior`` takes them.
    """
    lim = None if safety is None else safety.torque_limit
    fmax = None if safety is None else safety.max_normal_force
    if lim is None:
        upper_t = np.array(DEFAULT_TORQUE_THRESHOLDS)
        lower_t = upper_t.copy()
    else:
        upper_t = REFLEX_FACTOR * np.broadcast_to(np.asarray(lim, dtype=float), (7,))
        if effort is not None:
            upper_t = np.minimum(upper_t, np.asarray(effort, dtype=float))
        lower_t = 0.5 * upper_t
    upper_f = np.array(DEFAULT_FORCE_THRESHOLDS)
    lower_f = upper_f.copy()
    if fmax is not None:
        upper_f[:3] = REFLEX_FACTOR * float(fmax)
        lower_f = 0.5 * upper_f
    return lower_t.tolist(), upper_t.tolist(), lower_f.tolist(), upper_f.tolist()


def normal_force(G: np.ndarray, F: np.ndarray) -> np.ndarray:
    """λ = −(GGᵀ)⁻¹G F: the normal force(s) of the force F the tool exerts on the surface, G = ∇ψᵀ (m × 3).

    For a plane with unit normal n (pointing to the free side), λ = −nᵀF ≥ 0 when the tool pushes.
    """
    G = np.atleast_2d(np.asarray(G, dtype=float))
    return -np.linalg.solve(G @ G.T, G @ np.asarray(F, dtype=float))


def rate_limit(tau: np.ndarray, tau_prev: np.ndarray, max_step: float) -> tuple[np.ndarray, bool]:
    """``tau`` moved at most ``max_step`` from ``tau_prev`` in every component; and whether it was limited."""
    out = np.clip(tau, tau_prev - max_step, tau_prev + max_step)
    return out, bool(np.any(out != tau))


class FrankaRobot:
    """A Franka arm behind the FCI, driven by ``pylibfranka`` (module docstring).

    Parameters
    ----------
    host
        The robot's FCI address (``HOST`` of ``franka://HOST``).
    scenario
        The resolved scenario deploy runs: its robot model (contact point), surface (normal), timing,
        safety section (collision thresholds) and start pose.
    realtime
        Ask libfranka to enforce real-time scheduling (``RealtimeConfig.kEnforce``; off: ``kIgnore``,
        for a simulated robot or a first look without a real-time kernel).
    tare, tare_samples
        Subtract the mean wrench estimate over ``tare_samples`` states read at rest before torque control.
    wrench_sign
        +1: ``O_F_ext_hat_K`` is the wrench the robot exerts on its environment; −1: the one it receives.
    start_tolerance
        Largest |q_i − q_start,i| (rad) at connect.
    torque_rate
        Rate limit of τ_cmd (N·m/s).
    ft_sensor
        A callable returning the force (N, world frame) the tool exerts on the workpiece, used instead of
        the wrench estimate.
    library
        The ``pylibfranka`` module (default: imported on connect).
    """

    def __init__(self, host: str, scenario: Any, *, realtime: bool = True, tare: bool = True,
                 tare_samples: int = 200, wrench_sign: float = 1.0, start_tolerance: float = 0.25,
                 torque_rate: float = FR3_TORQUE_RATE, ft_sensor: Callable[[], np.ndarray] | None = None,
                 move: bool = True, move_speed: float = 0.2, start_accuracy: float = 2e-3,
                 library: Any = None) -> None:
        from forcectl.model.robot import load_robot_spec
        from forcectl.task.surfaces import make_surface

        self.host = host
        self.scenario = scenario
        self.realtime = bool(realtime)
        self.tare = bool(tare)
        self.tare_samples = int(tare_samples)
        self.wrench_sign = float(wrench_sign)
        self.start_tolerance = float(start_tolerance)
        self.torque_rate = float(torque_rate)
        self.ft_sensor = ft_sensor
        self.move = bool(move)
        self.move_speed = float(move_speed)
        self.start_accuracy = float(start_accuracy)
        self.moved: dict[str, float] | None = None
        self.lib = library
        self.model = load_robot_spec(scenario.robot)
        self.surface = make_surface(scenario.surface.model_dump())
        self.T = FR3_SAMPLE_TIME
        self.robot: Any = None
        self.franka_model: Any = None
        self.control: Any = None
        self.bias = np.zeros(3)
        self.safe_reason: str | None = None
        self.seq = -1
        self.state: Any = None
        self.gravity = np.zeros(7)
        self.answered = True  # the last measurement has its command
        self.cmd = np.zeros(7)  # the last τ_cmd sent (gravity removed), the robot holds it
        self.tau_sent = np.zeros(7)  # ... and as τ (gravity added back)
        self.limited = False
        self.late_total = 0
        self.limited_total = 0
        self.thresholds: tuple[list[float], ...] | None = None
        self.q_start: np.ndarray | None = None
        self.finished = False
        self.m = 1

    @classmethod
    def from_url(cls, url: str, scenario: Any, **kwargs: Any) -> "FrankaRobot":
        host, kw = parse_franka_url(url)
        kw.update(kwargs)
        return cls(host, scenario, **kw)

    # ------------------------------------------------------------------ helpers
    def _import(self) -> Any:
        if self.lib is None:
            try:
                import pylibfranka
            except ImportError as exc:
                raise DependencyError(f"--robot franka://: the Python bindings of libfranka are not installed "
                                      f"({exc}); pip install 'forcectl[franka]'") from None
            self.lib = pylibfranka
        return self.lib

    def _start_pose(self) -> np.ndarray:
        from forcectl.sim.experiment import build

        return np.asarray(build(self.scenario).plant.truth().q, dtype=float)

    def _force(self, state: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.ft_sensor is not None:
            F = np.asarray(self.ft_sensor(), dtype=float).reshape(3)
        else:
            F = self.wrench_sign * np.asarray(state.O_F_ext_hat_K, dtype=float)[:3] - self.bias
        G = self.surface.gradient(self.model.contact_point(q))
        return normal_force(G, F), F

    # ------------------------------------------------------------------ the contract
    def connect(self) -> RobotInfo:
        lib = self._import()
        sc = self.scenario
        n = self.model.n
        if n != 7:
            raise ScenarioError([("robot.model", f"a Franka has 7 joints, the scenario's robot {self.model.name} {n}")])
        cfg = lib.RealtimeConfig.kEnforce if self.realtime else lib.RealtimeConfig.kIgnore
        try:
            self.robot = lib.Robot(self.host, cfg)
        except Exception as exc:  # NetworkException, IncompatibleVersionException, RealtimeException
            raise FrankaError(f"franka://{self.host}: cannot connect: {type(exc).__name__}: {exc}"
                              + ("; without a real-time kernel use franka://HOST?realtime=ignore (tests only)"
                                 if "realtime" in str(exc).lower() else "")) from None
        try:
            self.thresholds = collision_thresholds(sc.safety, self.model.torque_limits)
            self.robot.set_collision_behavior(*self.thresholds)
            self.franka_model = self.robot.load_model()
            state = self.robot.read_once()
        except Exception as exc:
            raise FrankaError(f"franka://{self.host}: setting up the robot failed: {type(exc).__name__}: {exc}") from None
        mode = str(state.robot_mode)
        if not mode.endswith("Idle"):
            raise FrankaError(f"franka://{self.host}: the robot is in mode {mode}, not Idle: release the brakes and "
                              f"activate the FCI in Desk, recover from a reflex, then start again")
        q = np.asarray(state.q, dtype=float)
        self.q_start = self._start_pose()
        self._check_start(q, self.start_tolerance, "move it closer first (docs/franka.md)")
        if self.move and np.max(np.abs(q - self.q_start)) > self.start_accuracy:
            self.moved = self._move_to_start(lib, q)
            time.sleep(0.1)  # let the robot's joint impedance settle
        state = self.robot.read_once()
        self._check_start(np.asarray(state.q, dtype=float), self.start_accuracy,
                          "the move to the start pose did not reach it" if self.moved else
                          "move it there first, or allow the adapter to (franka://HOST?move=1)")
        if self.tare and self.ft_sensor is None:
            acc = np.zeros(3)
            for _ in range(self.tare_samples):
                s = self.robot.read_once()
                acc += self.wrench_sign * np.asarray(s.O_F_ext_hat_K, dtype=float)[:3]
            self.bias = acc / self.tare_samples
        self.m = m = int(np.asarray(self.surface.value(self.model.contact_point(q))).size)
        return RobotInfo(n=7, m=m, T=self.T, t_start=sc.timing.t_start, deadline=self.T, lockstep=False,
                         name=f"franka://{self.host}", max_misses=20,
                         safe_mode="libfranka ends the torque session; the robot holds its pose (FCI idle)")

    def _check_start(self, q: np.ndarray, tolerance: float, advice: str) -> None:
        err = np.abs(q - self.q_start)
        if np.all(np.isfinite(q)) and np.max(err) <= tolerance:
            return
        j = int(np.argmax(np.where(np.isfinite(err), err, np.inf)))
        raise FrankaError(f"franka://{self.host}: the robot stands at q = {np.round(q, 4).tolist()} rad, "
                          f"{err[j]:.4f} rad from the scenario's start pose at joint {j + 1} "
                          f"(q_start = {np.round(self.q_start, 4).tolist()} rad, tolerance {tolerance} rad): {advice}")

    def _move_to_start(self, lib: Any, q0: np.ndarray) -> dict[str, float]:
        """A joint-space quintic from ``q0`` to the start pose under the robot's joint impedance (1 kHz).

        Peak speed ``move_speed`` (rad/s) on the joint that moves most (a quintic's peak is 15/8 of its
        mean), at least 1 s. Returns what was done (duration, largest step) for the run's metadata.
        """
        from forcectl.task.reference import QuinticScaling

        dq = self.q_start - q0
        duration = max(1.0, 15.0 / 8.0 * float(np.max(np.abs(dq))) / self.move_speed)
        scaling = QuinticScaling(0.0, duration)
        try:
            control = self.robot.start_joint_position_control(lib.ControllerMode.JointImpedance)
            t = 0.0
            state, _ = control.readOnce()
            q0 = np.asarray(state.q, dtype=float)
            dq = self.q_start - q0
            while True:
                s_, _, _ = scaling.value(t)
                cmd = lib.JointPositions((q0 + s_ * dq).tolist())
                if t >= duration:
                    cmd.motion_finished = True
                    control.writeOnce(cmd)
                    break
                control.writeOnce(cmd)
                state, period = control.readOnce()
                t += period.to_sec()
        except Exception as exc:
            raise FrankaError(f"franka://{self.host}: the move to the start pose failed: {type(exc).__name__}: "
                              f"{exc}") from None
        return {"duration": duration, "largest_step": float(np.max(np.abs(dq)))}

    def read(self, timeout: float) -> RobotMeasurement | None:
        if self.finished:
            return None
        lib = self.lib
        try:
            if self.control is None:
                self.control = self.robot.start_torque_control()
            elif not self.answered:  # no command for the last state: the robot holds the last one
                self.control.writeOnce(lib.Torques(self.cmd.tolist()))
                self.late_total += 1
            state, duration = self.control.readOnce()
        except Exception as exc:  # a reflex (ControlException), the connection lost (NetworkException)
            return self._fault(f"libfranka: {type(exc).__name__}: {exc}")
        first = self.seq < 0
        step = 1 if first else max(1, int(round(duration.to_sec() / self.T)))
        self.late_total += max(step - 1, 0)
        self.seq += step
        q = np.asarray(state.q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return self._fault(f"the robot sent a non-finite or malformed joint position q = {q.tolist()}")
        self.state = state
        self.gravity = np.asarray(self.franka_model.gravity(state), dtype=float)
        lam, F = self._force(state, q)
        status = Status.OK
        if not first:
            status |= Status.CMD_APPLIED if self.answered and step == 1 else Status.CMD_HELD
            if self.limited:
                status |= Status.SATURATED
        self.answered = False
        return RobotMeasurement(seq=self.seq, t=self.scenario.timing.t_start + self.seq * self.T, q=q, force=lam,
                                force_vector=F, status=status, tau_applied_prev=self.tau_sent.copy(),
                                tau_cmd_prev=self.tau_sent.copy(), late_total=self.late_total,
                                t_receive=time.monotonic(), truth=None)

    def _fault(self, reason: str) -> RobotMeasurement:
        self.brake(reason)
        q = np.full(7, np.nan) if self.state is None else np.asarray(self.state.q, dtype=float)
        return RobotMeasurement(seq=max(self.seq, 0) + 1, t=self.scenario.timing.t_start + (max(self.seq, 0) + 1) * self.T,
                                q=q, force=np.zeros(self.m), force_vector=np.full(3, np.nan), status=Status.SAFE_MODE,
                                tau_applied_prev=self.tau_sent.copy(), tau_cmd_prev=self.tau_sent.copy(),
                                late_total=self.late_total, t_receive=time.monotonic(), truth=None)

    def write(self, seq: int, tau: np.ndarray) -> None:
        if self.control is None or self.finished or seq != self.seq or self.answered:
            return  # not the state just read (late), or already answered: the robot holds
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (7,) or not np.all(np.isfinite(tau)):
            self.brake(f"refused to send a non-finite or malformed torque command {tau.tolist()}")
            return
        cmd, self.limited = rate_limit(tau - self.gravity, self.cmd, self.torque_rate * self.T)
        self.limited_total += int(self.limited)
        try:
            self.control.writeOnce(self.lib.Torques(cmd.tolist()))
        except Exception as exc:
            self.brake(f"libfranka: {type(exc).__name__}: {exc}")
            return
        self.cmd = cmd
        self.tau_sent = cmd + self.gravity
        self.answered = True

    def brake(self, reason: str) -> None:
        if self.safe_reason is None:
            self.safe_reason = reason
        if self.finished or self.robot is None:
            self.finished = True
            return
        self.finished = True
        if self.control is not None:
            try:
                last = self.lib.Torques([0.0] * 7)
                last.motion_finished = True
                self.control.writeOnce(last)
            except Exception:  # the session may already be over (a reflex): stop() below still runs
                pass
        try:
            self.robot.stop()
        except Exception:
            pass

    def close(self) -> None:
        if not self.finished:
            self.brake("end of the session")
        self.robot = None

    def describe(self) -> dict[str, Any]:
        """What the adapter did: thresholds set, tare, gravity handling, rate limiting (for the run's metadata)."""
        return {"host": self.host, "realtime": self.realtime, "gravity": "tau_cmd = tau - g(q), g from libfranka's "
                "model (the robot adds g itself)", "collision_thresholds": self.thresholds,
                "wrench": "ft_sensor" if self.ft_sensor is not None else "O_F_ext_hat_K",
                "wrench_sign": self.wrench_sign, "tare": self.bias.tolist(), "torque_rate": self.torque_rate,
                "rate_limited_samples": self.limited_total, "held_samples": self.late_total,
                "q_start": None if self.q_start is None else self.q_start.tolist(), "move_to_start": self.moved}
