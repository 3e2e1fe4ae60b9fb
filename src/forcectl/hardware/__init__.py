"""The controller against a robot in real time: robot interface, robot server, safety supervisor, runner.

* :mod:`~forcectl.hardware.interface` — the robot-interface contract (:class:`RobotInterface`,
  :class:`RobotMeasurement`, :class:`RobotInfo`, status bits): units, frames and timing.
* :mod:`~forcectl.hardware.simrobot` — a scenario's plant with its sensor and actuator models as a
  robot that keeps its own clock and has a brake (:class:`SimulatedRobot`), and the in-process
  adapter (:class:`SimRobotInterface`, ``forcectl deploy --robot sim``).
* :mod:`~forcectl.hardware.protocol` — the versioned UDP wire protocol (struct-packed binary).
* :mod:`~forcectl.hardware.server` — ``forcectl serve``: the simulated robot behind the wire protocol.
* :mod:`~forcectl.hardware.udp_client` — the network adapter (:class:`UdpRobotClient`).
* :mod:`~forcectl.hardware.franka` — a Franka FR3 through libfranka's bindings (:class:`FrankaRobot`,
  ``--robot franka://HOST``).
* :mod:`~forcectl.hardware.safety` — the safety supervisor between controller and robot.
* :mod:`~forcectl.hardware.deploy` — ``forcectl deploy``: the scenario's controller at the robot's rate.
"""
from __future__ import annotations

from forcectl.hardware.interface import RobotInfo, RobotInterface, RobotMeasurement, Status

__all__ = ["RobotInfo", "RobotInterface", "RobotMeasurement", "Status"]
