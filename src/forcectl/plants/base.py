"""The plant interface: a plant knows nothing of controllers."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Measurement", "PlantState", "PlantEvent", "Plant", "substeps"]


def substeps(dt: float, h: float) -> int:
    """The number of plant steps h in a hold interval dt (it must be a whole, positive number)."""
    from forcectl.errors import ModelError

    k = dt / h
    nsteps = int(round(k))
    if nsteps < 1 or abs(k - nsteps) > 1e-9 * max(1.0, k):
        raise ModelError(f"plant step: dt = {dt} s is not a whole multiple of h = {h} s")
    return nsteps


@dataclass
class Measurement:
    """What a real robot's sensors give the controller at a sample."""

    q: np.ndarray
    force: np.ndarray


@dataclass
class PlantState:
    """The plant's truth at the current time (for logging and analysis only)."""

    t: float
    q: np.ndarray
    qdot: np.ndarray
    lam: np.ndarray
    phi: np.ndarray
    x: np.ndarray
    #: contact force exerted by the robot on the surface, world frame (N)
    force: np.ndarray
    extra: dict[str, float] = field(default_factory=dict)


@dataclass
class PlantEvent:
    t: float
    kind: str
    detail: str


@runtime_checkable
class Plant(Protocol):
    t: float
    events: list[PlantEvent]

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Hold τ over [t, t + dt) and integrate."""

    def measure(self) -> Measurement:
        ...

    def truth(self) -> PlantState:
        ...
