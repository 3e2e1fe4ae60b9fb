"""The task: the surface (constraint φ), the path on it, the joint and pose reference, the force profile,
and the workpiece that ties them to a scenario. Imports the robot model; no controller, plant or simulation."""
from __future__ import annotations

from forcectl.task.surfaces import Constraint, Plane, Sphere, Surface

__all__ = ["Constraint", "Plane", "Sphere", "Surface"]
