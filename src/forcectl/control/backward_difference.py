"""Backward-difference baseline: the hybrid law (22) with q̇ estimated by differencing the encoders.

What a practitioner without an observer does first. At sample k (sample time T)::

    q̂_k   = q_k                        (the encoder reading)
    v_k   = (q_k − q_{k−1}) / T        (backward difference; v_0 = the initial velocity estimate)

and v_k takes the place of q̇_o and q̇̂ in (9), (19), (22) (see
:mod:`forcectl.control.hybrid_law`). With encoder resolution δ the estimate is quantised in steps
of δ/T (1.571e-5 rad / 7 ms = 2.2e-3 rad/s on the A465) and lags the true velocity by T/2.

Parameters: Λ, K_R, k_f, ξ, β as :class:`~forcectl.control.hybrid_law.HybridGains` (defaults
and the ``forcectl compare`` convention as for the full-state baseline: the scenario's paper
gains). The estimator has no parameter besides T.
"""
from __future__ import annotations

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.hybrid_law import ForceRef, GivenVelocityHybridController, HybridGains, JointRef

__all__ = ["BackwardDifference", "BackwardDifferenceController"]


class BackwardDifference:
    """v_k = (q_k − q_{k−1})/T; the first call returns ``v0`` (no previous sample yet).

    Parameters
    ----------
    T
        Sample time (s).
    v0
        Estimate returned at the first sample (rad/s).
    """

    def __init__(self, T: float, v0: np.ndarray) -> None:
        if not (T > 0 and np.isfinite(T)):
            raise ModelError(f"sample time T must be positive, got {T}")
        self.T = float(T)
        self.v0 = np.array(v0, dtype=float)
        self._q_prev: np.ndarray | None = None

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.array(q, dtype=float)
        if self._q_prev is None:
            v = self.v0.copy()
        else:
            v = (q - self._q_prev) / self.T
        self._q_prev = q
        return v


class BackwardDifferenceController(GivenVelocityHybridController):
    """The hybrid law (22) with q̂ = q and q̇_o = q̇̂ = (q_k − q_{k−1})/T.

    Parameters
    ----------
    robot, constraint, joint_reference, force_reference, gains, T
        As for :class:`~forcectl.control.hybrid_law.GivenVelocityHybridController`.
    qdot0
        Velocity estimate used at the first sample (default 0: the robot starts at rest).
    """

    name = "backward_difference"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        gains: HybridGains,
        T: float,
        qdot0: np.ndarray | None = None,
    ) -> None:
        super().__init__(robot, constraint, joint_reference, force_reference, gains, T)
        self.estimator = BackwardDifference(self.T, np.zeros(self.n) if qdot0 is None else qdot0)

    def _velocity(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        return self.estimator(q_measured)
