"""The controller interface shared by every controller in :mod:`forcectl.control`."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller"]


@runtime_checkable
class Controller(Protocol):
    """A digital controller: called once per sample with what a real one measures.

    ``update(t, q_measured, force_measured)`` returns the joint torque τ held until the next
    sample. It never reads plant state, so the same object can drive real hardware.
    """

    T: float

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        ...

    def signals(self) -> dict[str, np.ndarray]:
        """Internal quantities of the last update, for logging (names in the paper's language)."""
        ...
