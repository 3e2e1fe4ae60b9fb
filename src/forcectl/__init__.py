"""forcectl: hybrid force/position control with a nonlinear velocity observer.

Implements Gudiño-Lau & Arteaga, "Force control with a velocity observer", on Pinocchio robot
models, with rigid-contact simulation, paper-style figures and a CLI (``forcectl``).
"""
from __future__ import annotations

__version__ = "0.1.0"

from forcectl.errors import (  # noqa: F401
    DivergenceError,
    ForcectlError,
    JointLimitError,
    ModelError,
    ScenarioError,
    SimulationError,
    UnreachableError,
)
from forcectl.model.robot import RobotModel, load_robot  # noqa: F401
from forcectl.task.surfaces import Constraint, Plane, Sphere  # noqa: F401
from forcectl.scenario import Scenario, load_scenario  # noqa: F401
from forcectl.sim.experiment import build, run  # noqa: F401
from forcectl.results.result import Result  # noqa: F401

from forcectl.util import moved as _moved

_moved.install()  # forcectl 0.1's module paths (forcectl.surfaces, ...) import with a DeprecationWarning
