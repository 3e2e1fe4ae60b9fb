"""The robot's model: kinematics and dynamics over Pinocchio (:mod:`~forcectl.model.robot`) and model error
(:mod:`~forcectl.model.model_error`). Imports no task, controller, plant or simulation."""
from __future__ import annotations

from forcectl.model.robot import RobotModel, load_robot

__all__ = ["RobotModel", "load_robot"]
