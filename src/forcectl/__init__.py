"""forcectl: hybrid force/position control with a nonlinear velocity observer.

Implements Gudiño-Lau & Arteaga, "Force control with a velocity observer", on Pinocchio robot
models, with rigid-contact simulation, paper-style figures and a CLI (``forcectl``).
"""
from __future__ import annotations

__version__ = "0.1.0"

from .errors import (  # noqa: F401
    DivergenceError,
    ForcectlError,
    JointLimitError,
    ModelError,
    ScenarioError,
    SimulationError,
    UnreachableError,
)
from .robot import RobotModel, load_robot  # noqa: F401
from .surfaces import Constraint, Plane, Sphere  # noqa: F401
from .scenario import Scenario, load_scenario  # noqa: F401
from .experiment import build, run  # noqa: F401
from .results import Result  # noqa: F401
