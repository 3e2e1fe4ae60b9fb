"""forcectl: hybrid force/position control with a nonlinear velocity observer.

Implements Gudiño-Lau & Arteaga, "Force control with a velocity observer", on Pinocchio robot
models, with rigid-contact simulation, paper-style figures and a CLI (``forcectl``).

The names below are imported on first use (PEP 562): ``import forcectl`` itself loads only the
exception classes, so the command line can take a Ctrl-C while it imports the numerical stack.
"""
from __future__ import annotations

import importlib
from typing import Any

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

#: public name -> the module that defines it (imported when the name is first asked for)
_LAZY = {"RobotModel": "forcectl.model.robot", "load_robot": "forcectl.model.robot",
         "Constraint": "forcectl.task.surfaces", "Plane": "forcectl.task.surfaces", "Sphere": "forcectl.task.surfaces",
         "Scenario": "forcectl.scenario", "load_scenario": "forcectl.scenario",
         "build": "forcectl.sim.experiment", "run": "forcectl.sim.experiment", "Result": "forcectl.results.result"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        try:  # a submodule asked for as an attribute (forcectl.scenario after import forcectl)
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


from forcectl.util import moved as _moved  # noqa: E402

_moved.install()  # forcectl 0.1's module paths (forcectl.surfaces, ...) import with a DeprecationWarning
