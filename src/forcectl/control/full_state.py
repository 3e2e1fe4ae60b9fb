"""Full-state baseline: the paper's hybrid law (22) with the plant's *measured* velocity.

This is the orthogonalisation-principle controller (Parra-Vega & Arimoto) that the paper's
observer makes output-feedback. It uses q̂ = q (the encoder reading) and q̇_o = q̇̂ = q̇ from a
velocity sensor (a tachometer) in (9), (19) and (22) — see :mod:`forcectl.control.hybrid_law`::

    q̇_r = Q(q̇_d − Λ(q − q_d)) + J⁺(−βφ(q) + ξΔF)                                    (9)
    τ   = H q̈̂_r + C(q, q̇_r)q̇_r + D q̇_r + g − K_R(q̇ − q̇_r) − J_φᵀ(λ_d − k_f ΔF)       (22)

**The ideal, not realisable on the A465**: the test bed has no velocity sensor. In simulation
:func:`forcectl.sim.experiment.build` binds ``tachometer`` to the plant's true joint velocity, so
this row of a comparison is the best the law can do with perfect velocity information. The
controller reads nothing else of the plant: position and force come through ``update`` like
every other controller's.

Parameters: Λ, K_R, k_f, ξ, β as :class:`~forcectl.control.hybrid_law.HybridGains`; the
defaults are the A465 reference's (``a465-paper``), and ``forcectl compare`` copies them from the
scenario's paper controller so the comparison is on equal terms.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.hybrid_law import ForceRef, GivenVelocityHybridController, HybridGains, JointRef

__all__ = ["FullStateController"]

Tachometer = Callable[[], np.ndarray]


class FullStateController(GivenVelocityHybridController):
    """The hybrid law (22) with q̂ = q and q̇_o = q̇ from a tachometer (the ideal baseline).

    Parameters
    ----------
    robot, constraint, joint_reference, force_reference, gains, T
        As for :class:`~forcectl.control.hybrid_law.GivenVelocityHybridController`.
    tachometer
        Callable returning the measured joint velocity q̇ (rad/s) at the current sample. In
        simulation it is bound to the plant's true velocity (an ideal sensor).
    """

    name = "full_state"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        gains: HybridGains,
        T: float,
        tachometer: Tachometer,
    ) -> None:
        if not callable(tachometer):
            raise ModelError("full_state needs a tachometer: a callable returning the joint velocity")
        super().__init__(robot, constraint, joint_reference, force_reference, gains, T)
        self.tachometer = tachometer

    def _velocity(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        v = np.array(self.tachometer(), dtype=float).reshape(-1)
        if v.size != self.n:
            raise ModelError(f"the tachometer returned {v.size} velocities, the robot has {self.n} joints")
        return v
