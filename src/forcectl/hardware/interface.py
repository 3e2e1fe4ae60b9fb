"""The robot-interface contract: what a robot gives the controller, and what it takes.

A robot interface is the only thing :func:`forcectl.hardware.deploy.deploy` talks to. It has four
operations, in this order:

``connect() -> RobotInfo``
    Open the link; the robot answers with its joint count n, its number of force channels m, its
    sample time T (s), its start time t_start (s) and whether it waits for commands (lockstep).
``read(timeout) -> RobotMeasurement | None``
    The newest measurement the robot published, or ``None`` when none arrived within ``timeout``
    seconds (a lost sample). Measurements are numbered: ``seq = k`` is sample t_k = t_start + kT of
    the robot's clock. A measurement older than one already returned is never returned; older ones
    that arrived together with it may be attached as its ``skipped`` list (oldest first): deploy
    feeds them to the controller and the log, without sending their (late) commands.
``write(seq, tau)``
    The joint-torque command answering measurement ``seq`` (N·m, one per joint). The robot applies
    it over [t_seq, t_seq + T) if it arrives before the robot's deadline for ``seq``
    (``RobotInfo.deadline`` seconds after it published ``seq``); otherwise the command is late, counted,
    and the robot holds the torque it applied before.
``brake(reason)``
    Ask the robot to enter its safe mode now (the safety supervisor's action, Ctrl-C).
``close()``
    End the session (the robot brakes if it has not already) and release the link.

Two more operations are optional (deploy uses them when an adapter has them):

``prepare()``
    Called after deploy's warm-up and before ``connect()``: the adapter's own warm-up (load the
    robot library, its model, open files), anything slow that must not happen once the clock runs.
``request(seq)``
    Ask the robot to send measurement ``seq`` again (deploy asks for a lost first measurement
    every 0.1 s until it comes).

What an adapter must guarantee on the robot side (``forcectl serve`` is the reference): a command
is applied only if it passed the link's checks (checksum, session token, size, finite values) and
only for the sample it answers; it is clipped to the robot's torque and torque-rate limits; a late,
missing or rejected command holds the previous one for at most ``max_misses`` samples
(max_misses·T ≤ 100 ms), then the robot brakes with a bounded torque.

Units and frames (SI, the conventions of the project's README):

* ``q`` — encoder readings (rad), joint order of the robot model (URDF order), zero at the model's
  zero configuration.
* ``force`` — the force sensor's normal component(s) λ_meas (N), one per constraint, ≥ 0 when the
  tool pushes on the surface (−(GGᵀ)⁻¹G F_meas, G = ∇ψᵀ; for a plane, the push along the inward
  normal). ``force_vector`` — the 3-axis reading F_meas the robot exerts on the surface, world
  frame (N); NaN when the robot has no 3-axis sensor model.
* ``tau`` — joint torques (N·m) about the joint axes, positive as q increases.
* ``t`` — the robot's time of the sample (s); ``t_receive`` — when the adapter got it, on the
  client's monotonic clock (``time.monotonic()``, s).
* ``status`` — bit field of :class:`Status`.
* ``tau_applied_prev`` / ``tau_cmd_prev`` — the torque the robot applied over the previous interval
  [t_{k−1}, t_k) after its actuator limits, and the command it used for it (the held one if the
  command was late).
* ``truth`` — the simulator's ground truth (:class:`~forcectl.plants.base.PlantState`) when the robot
  is simulated; ``None`` for a real robot (the log then records the measurements in its place).

An adapter for another robot implements these five methods; see the README ("Deploying on a robot")
for the worked example (the network client, :class:`forcectl.hardware.udp_client.UdpRobotClient`).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from forcectl.plants.base import PlantState

__all__ = ["Status", "RobotInfo", "RobotMeasurement", "RobotInterface"]


class Status(enum.IntFlag):
    """Status bits a robot reports with every measurement."""

    OK = 0
    #: the robot is in its safe mode (brake: zero-velocity hold); commands are ignored
    SAFE_MODE = 1
    #: the command for the previous interval arrived in time and was applied
    CMD_APPLIED = 2
    #: the command for the previous interval was late or missing: the torque before it was held
    CMD_HELD = 4
    #: the actuators saturated over the previous interval
    SATURATED = 8
    #: the robot waits for each command (lockstep, hardware-in-the-loop testing) instead of keeping the clock
    LOCKSTEP = 16
    #: the command for the previous interval failed the robot's checks (not finite, wrong size): held instead
    CMD_REJECTED = 32


@dataclass(frozen=True)
class RobotInfo:
    """What a robot states about itself at ``connect``."""

    n: int
    m: int
    #: sample time T (s)
    T: float
    #: robot time of sample 0 (s)
    t_start: float
    #: how long after publishing sample k the robot takes the command for it (s)
    deadline: float
    lockstep: bool = False
    name: str = "robot"
    #: consecutive late/missing commands after which the robot enters its safe mode
    max_misses: int = 5
    #: the robot's safe mode, in words
    safe_mode: str = "brake: zero-velocity hold"
    #: a digest of the scenario the robot simulates ('' for a real robot)
    scenario_digest: str = ""


@dataclass
class RobotMeasurement:
    """One timestamped measurement (see the module docstring for units and frames)."""

    seq: int
    t: float
    q: np.ndarray
    force: np.ndarray
    force_vector: np.ndarray
    status: Status
    tau_applied_prev: np.ndarray
    tau_cmd_prev: np.ndarray
    #: commands the robot counted late or missing so far
    late_total: int = 0
    t_receive: float = float("nan")
    truth: PlantState | None = None
    #: older measurements that arrived together with this one (oldest first; see ``read``)
    skipped: list["RobotMeasurement"] = field(default_factory=list)

    @property
    def safe_mode(self) -> bool:
        return bool(self.status & Status.SAFE_MODE)


@runtime_checkable
class RobotInterface(Protocol):
    """connect / read / write / brake / close, optionally prepare / request (see the module docstring)."""

    def connect(self) -> RobotInfo: ...

    def read(self, timeout: float) -> RobotMeasurement | None: ...

    def write(self, seq: int, tau: np.ndarray) -> None: ...

    def brake(self, reason: str) -> None: ...

    def close(self) -> None: ...
