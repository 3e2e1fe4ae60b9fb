"""The test bed as it really was: the approach from free space, model error and sensors, for ``build``.

:func:`forcectl.sim.experiment.build` calls into this module for the scenario sections that make a
simulation look like the A465 experiment rather than an exact-model reproduction:

* ``model_error`` → :func:`apply_scenario_model_error` (the plant's and the controller's models are
  scaled copies of the nominal one; see :mod:`forcectl.model.model_error`);
* ``sensors`` / ``actuators`` → :func:`scenario_sensors` (one :class:`~forcectl.plants.sensors.SensorSuite`
  for the loop's ``sensors`` hook, whatever the plant);
* ``approach`` → :func:`prepare_approach`: the paper applies "no force control … until the
  manipulator is in the initial position for the circle". The run starts at rest at a home pose in
  free space; the paper's controller runs in free motion (m = 0: Q = I, no force terms) along a
  move to the start of the path, pushed ``press`` metres beyond the surface so that the tool
  touches it despite its position errors, holds there, and at t_i an explicit loop
  :class:`~forcectl.sim.loop.Switch` turns on hybrid force control — the observer's q̂ and v_o carry
  over (``HybridObserverController.switch``), ΔF starts at zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from forcectl.control.hybrid_observer import ObserverGains
from forcectl.errors import KinematicsError, ModelError, ScenarioError
from forcectl.sim.loop import Switch
from forcectl.model.model_error import apply_model_error
from forcectl.task.reference import JointQuintic, JointReference, LinePath  # noqa: F401  (LinePath: re-exported)
from forcectl.model.robot import RobotModel
from forcectl.plants.sensors import SensorSuite, make_sensor_suite
from forcectl.task.surfaces import Constraint, Surface

__all__ = ["Approach", "ApproachReference", "prepare_approach", "apply_scenario_model_error",
           "scenario_sensors"]


# ---------------------------------------------------------------------- model error
def apply_scenario_model_error(sc: Any, controller_robot: RobotModel, plant_robot: RobotModel
                               ) -> tuple[RobotModel, RobotModel, dict[str, Any] | None]:
    """Apply ``sc.model_error`` to the two (separately built) models.

    Returns
    -------
    (controller model, plant model, factors or None)
        The factors (``{"plant": {...}, "controller": {...}}``) go into the run's metadata.

    Raises
    ------
    ScenarioError
        Naming ``model_error.plant`` / ``model_error.controller`` and the quantity.
    """
    me = getattr(sc, "model_error", None)
    if me is None:
        return controller_robot, plant_robot, None
    out: dict[str, Any] = {}
    models = {"controller": controller_robot, "plant": plant_robot}
    for who in ("controller", "plant"):
        try:
            models[who], out[who] = apply_model_error(models[who], getattr(me, who), label=who)
        except ModelError as exc:
            raise ScenarioError([(f"model_error.{who}", str(exc))]) from None
    return models["controller"], models["plant"], out


# ---------------------------------------------------------------------- sensors
def scenario_sensors(sc: Any, plant_robot: RobotModel, surface: Surface) -> SensorSuite | None:
    """The loop's ``sensors`` object for ``sc.sensors`` and ``sc.actuators`` (None when both are absent)."""
    if getattr(sc, "sensors", None) is None and getattr(sc, "actuators", None) is None:
        return None
    return make_sensor_suite(sc.sensors, sc.actuators, n=plant_robot.n, T=sc.timing.T, surface=surface,
                             torque_limits=plant_robot.torque_limits)


# ---------------------------------------------------------------------- approach
class ApproachReference:
    """q_d, x_d, λ_d of a run with an approach: the free move before t_i, the scenario's after.

    λ_d is zero before t_i (no force control); x_d during a joint-space move is the contact point
    of q_d on the controller's model.
    """

    def __init__(self, free: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]],
                 free_cartesian: Callable[[float], np.ndarray], joint: JointReference,
                 force: Callable[[float], np.ndarray], t_switch: float, m: int) -> None:
        self._free, self._free_x = free, free_cartesian
        self._joint, self._force = joint, force
        self.t_switch = float(t_switch)
        self._zero = np.zeros(m)

    def _before(self, t: float) -> bool:
        return t < self.t_switch - 1e-12

    def joint(self, t: float):
        return self._free(t) if self._before(t) else self._joint(t)

    def cartesian(self, t: float) -> np.ndarray:
        return self._free_x(t) if self._before(t) else self._joint.cartesian(t)

    def force(self, t: float) -> np.ndarray:
        return self._zero if self._before(t) else self._force(t)


@dataclass
class Approach:
    """What ``build`` needs for a run that starts in free space."""

    q0: np.ndarray
    free_reference: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
    reference: ApproachReference
    t_switch: float
    x_home: np.ndarray
    x_target: np.ndarray
    meta: dict[str, Any]

    def switch(self, controller: Any, constraint: Constraint, joint_reference: JointReference,
               force: Callable[[float], np.ndarray], gains: ObserverGains | None) -> Switch:
        """The loop event at t_i: free motion → hybrid force control, keeping the observer state."""
        if not hasattr(controller, "switch"):
            raise ScenarioError([("approach", f"controller {getattr(controller, 'name', '?')!r} has no "
                                              f"free-motion mode to switch from (no switch())")])

        def action() -> None:
            if gains is not None:
                controller.switch(constraint, joint_reference, force, gains=gains)
            else:
                controller.switch(constraint, joint_reference, force)

        return Switch(self.t_switch, "force_control",
                      action, detail="free motion (m = 0) -> hybrid force control; observer state kept, "
                                     "Delta F = 0")


def prepare_approach(sc: Any, robot: RobotModel, constraint: Constraint, joint_reference: JointReference,
                     force: Callable[[float], np.ndarray], sample_times: np.ndarray) -> Approach:
    """Validate ``sc.approach`` and build its free-motion reference on the controller's model.

    Parameters
    ----------
    sc
        The scenario (with ``approach`` set).
    robot, constraint
        The controller's model and constraint (the controller plans with what it knows).
    joint_reference
        The scenario's reference after t_i (q_d(t_i) is where the move ends, pushed by ``press``).
    force
        λ_d(t) after t_i.
    sample_times
        The controller's sample instants (the Cartesian move is solved by IK at those before t_i).

    Raises
    ------
    ScenarioError
        ``approach.home`` of the wrong size, outside the joint limits, not in free space, or not on
        the IK branch of the path; ``approach`` when the end point is unreachable.
    """
    ap = sc.approach
    t0, t_i = sc.timing.t_start, sc.reference.t_i
    t1 = t0 + ap.duration
    home = np.asarray(ap.home, dtype=float)
    if home.size != robot.n:
        raise ScenarioError([("approach.home", f"{home.size} joint values given, the robot has {robot.n} joints")])
    if not robot.within_limits(home):
        raise ScenarioError([("approach.home", f"q = {home.tolist()} rad is outside the joint limits "
                                               f"[{robot.lower.tolist()}, {robot.upper.tolist()}]")])
    x_home = robot.contact_point(home)
    phi_home = constraint.phi(home)
    if np.any(phi_home <= 0.0):
        raise ScenarioError([("approach.home", f"the home pose is not in free space: φ = "
                                               f"{np.round(phi_home, 6).tolist()} m (must be > 0)")])
    # the end point: the start of the path, `press` beyond the surface along its inward normal(s)
    q_start = joint_reference(t_i)[0]
    x_start = robot.contact_point(q_start)
    G = constraint.surface.gradient(x_start)
    inward = -(G / np.linalg.norm(G, axis=1, keepdims=True)).sum(axis=0)
    inward /= np.linalg.norm(inward)
    x_target = x_start + ap.press * inward
    try:
        q_target = robot.inverse_kinematics(x_target, q_seed=q_start, branch=sc.robot.branch)
    except KinematicsError as exc:
        raise ScenarioError([("approach.press", f"the approach end point is unreachable: {exc}")]) from None
    m = constraint.m
    if ap.path == "joint":
        free = JointQuintic(home, q_target, t0, t1)

        def free_x(t: float) -> np.ndarray:
            return robot.contact_point(free(t)[0])
    else:
        line = LinePath(x_home, x_target, t0, t1)
        free = JointReference(robot, line, branch=sc.robot.branch)
        try:
            q_check = free(t0)[0]
        except KinematicsError as exc:
            raise ScenarioError([("approach.home", f"the Cartesian move cannot start at home: {exc}")]) from None
        if np.max(np.abs(q_check - home)) > 1e-6:
            raise ScenarioError([("approach.home", f"q = {home.tolist()} rad is not on the IK branch of the path "
                                                   f"(the same point on it is q = {np.round(q_check, 6).tolist()}); "
                                                   f"use path: joint or a home pose on that branch")])
        try:
            free.precompute(sample_times[sample_times < t_i - 1e-12])
        except KinematicsError as exc:
            raise ScenarioError([("approach", f"the straight move from home leaves the workspace: {exc}")]) from None

        def free_x(t: float) -> np.ndarray:
            return line.sample(t)[0]
    reference = ApproachReference(free, free_x, joint_reference, force, t_i, m)
    meta = {"home": home.tolist(), "path": ap.path, "duration": ap.duration, "press": ap.press,
            "x_home": x_home.tolist(), "x_target": x_target.tolist(), "q_target": q_target.tolist(),
            "move": [t0, t1], "t_switch": t_i, "distance_home": float(np.min(phi_home))}
    return Approach(q0=home, free_reference=free, reference=reference, t_switch=t_i, x_home=x_home,
                    x_target=x_target, meta=meta)
