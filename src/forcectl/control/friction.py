"""Extension beyond the paper: the controller compensates its model's joint Coulomb friction.

**Not part of the paper**, whose law (22) has no Coulomb term (its model has none). With an
identified model (``forcectl identify`` estimates F_c per joint) the known part of the friction
can be fed forward like the other model terms of (22), on the reference velocity:

    τ = τ_(22) + F_c tanh(q̇_r / v_c)

(scenario key ``controller.coulomb_compensation``; v_c = ``controller.coulomb_velocity``, smooth so
that the law stays continuous, as in the adaptive variant's Coulomb column). The force estimator
(``force_source: estimated``) then explains the same friction in its momentum balance
(:meth:`CoulombCompensation.friction_torque`). With the compensation off nothing here runs.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from forcectl.control.wrapper import ControllerWrapper
from forcectl.errors import ModelError

__all__ = ["CoulombCompensation"]


class CoulombCompensation(ControllerWrapper):
    """The paper's controller plus F_c tanh(q̇_r / v_c) of its own model's Coulomb friction F_c.

    Parameters
    ----------
    inner
        The paper's controller (its ``robot.coulomb_friction`` is F_c).
    velocity
        v_c (rad/s) > 0.
    """

    _own = ("coulomb", "v_c", "tau", "name")

    def __init__(self, inner: Any, velocity: float) -> None:
        super().__init__(inner)
        if not (np.isfinite(velocity) and velocity > 0):
            raise ModelError(f"coulomb_velocity must be > 0 (got {velocity})")
        self.coulomb = np.array(inner.robot.coulomb_friction, dtype=float)
        self.v_c = float(velocity)
        self.tau = np.zeros(inner.n)
        self.name = f"{inner.name}+coulomb_compensation"

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """F_c tanh(v / v_c)."""
        return self.coulomb * np.tanh(np.asarray(v, dtype=float) / self.v_c)

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        tau = self.inner.update(t, q_measured, force_measured) + self.friction_torque(self.inner.qdot_r)
        self.tau = tau
        return tau

    def signals(self) -> dict[str, np.ndarray]:
        out = super().signals()
        out["tau"] = self.tau
        return out
