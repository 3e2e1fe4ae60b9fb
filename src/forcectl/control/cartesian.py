"""Shared machinery of the Cartesian baselines (:mod:`.impedance`, :mod:`.parallel`).

Both are operational-space laws on the contact point x(q) with model-based gravity and inertia
compensation, a velocity v from the dirty derivative of the encoders
(:class:`~forcectl.control.dirty_derivative.DirtyDerivative`) and q̂ = q::

    ẋ̂    = J_x(q) v
    Λ_x  = (J_x H⁻¹ J_xᵀ)⁺                                   (operational-space inertia)
    q̈_ff = H⁻¹ J_xᵀ Λ_x (ẍ_d − J̇_x(q, v) v)                  (dynamically consistent feedforward;
                                                             = J_x⁻¹(ẍ_d − J̇_x v) for a square J_x)
    τ    = H q̈_ff + C(q, v)v + D v + g(q) + J_xᵀ F           (one RNEA call + D v + J_xᵀF)
         = J_xᵀ(Λ_x(ẍ_d − J̇_x v) + F) + C(q, v)v + D v + g(q)

where F (N, world frame) is the Cartesian command of the particular law. In free directions the
closed loop is then Λ_x ë = −F-feedback (the robot's own Cartesian inertia is kept: no force
feedback is needed to compensate it). The Cartesian reference comes from the joint reference by
forward kinematics on the controller's model: x_d = x(q_d), ẋ_d = J_x(q_d)q̇_d,
ẍ_d = J_x(q_d)q̈_d + J̇_x(q_d, q̇_d)q̇_d — the same reference the hybrid laws follow, also during
a joint-space approach.

For a redundant arm (n > 3) the self-motion is damped only by D (no null-space term); for an
arm whose contact point moves in a plane (n < 3) the pseudo-inverse restricts Λ_x to that plane.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.dirty_derivative import DEFAULT_CUTOFF_HZ, DirtyDerivative

__all__ = ["CartesianBaseline"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

JointRef = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
ForceRef = Callable[[float], np.ndarray]


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ModelError(f"gain {name} must be positive, got {value}")
    return v


class CartesianBaseline:
    """Base of the Cartesian baselines: reference, velocity estimate, model compensation.

    Subclasses set ``name`` and implement ``_command(t, q, x, xdot_hat, x_d, xdot_d, force) -> F``
    (and ``_reset_force_state()`` when switching modes).

    Parameters
    ----------
    robot
        The controller's own robot model.
    constraint
        The controller's constraint model (built on ``robot``), or ``None`` for free motion.
    joint_reference
        Callable t ↦ (q_d, q̇_d, q̈_d).
    force_reference
        Callable t ↦ λ_d ∈ Rᵐ (ignored when m = 0).
    T
        Sample time (s).
    cutoff_hz
        Cut-off of the dirty derivative that estimates q̇ (Hz).
    qdot0
        Initial velocity estimate (default 0).
    """

    name = "cartesian"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        T: float,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        qdot0: np.ndarray | None = None,
    ) -> None:
        if not (T > 0 and np.isfinite(T)):
            raise ModelError(f"sample time T must be positive, got {T}")
        self.robot = robot
        self.n = robot.n
        self.T = float(T)
        self.joint_reference = joint_reference
        self.force_reference = force_reference
        self._model, self._data, self._fid = robot.model, robot.data, robot.frame_id
        self._D = robot.damping.copy()
        self._set_constraint(constraint)
        self.estimator = DirtyDerivative(self.T, cutoff_hz, np.zeros(self.n) if qdot0 is None else qdot0)
        self.q_hat = np.zeros(self.n)
        self.qdot_o = np.zeros(self.n)
        self.x = np.zeros(3)
        self.x_d = np.zeros(3)
        self.F = np.zeros(3)
        self.lambda_d = np.zeros(self.m)
        self.delta_lambda = np.zeros(self.m)
        self.tau = np.zeros(self.n)

    # ------------------------------------------------------------------ modes
    def _set_constraint(self, constraint: Constraint | None) -> None:
        if constraint is not None and constraint.robot is not self.robot:
            raise ModelError("the controller's constraint must be built on the controller's own robot model")
        self.constraint = constraint
        self.m = 0 if constraint is None else constraint.m
        self._surface = None if constraint is None else constraint.surface

    def _reset_force_state(self) -> None:
        """Called on a mode switch; subclasses reset their force integrators."""

    def switch(
        self,
        constraint: Constraint | None,
        joint_reference: JointRef | None = None,
        force_reference: ForceRef | None = None,
        gains: object | None = None,
    ) -> None:
        """Switch mode (free motion ↔ contact) keeping the velocity estimator's state.

        ``gains`` is accepted for interface compatibility with the hybrid controllers and
        ignored (the Cartesian gains do not depend on the mode).
        """
        self._set_constraint(constraint)
        if joint_reference is not None:
            self.joint_reference = joint_reference
        if force_reference is not None:
            self.force_reference = force_reference
        self.lambda_d = np.zeros(self.m)
        self.delta_lambda = np.zeros(self.m)
        self._reset_force_state()

    # ------------------------------------------------------------------ pieces
    def cartesian_reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_d, ẋ_d, ẍ_d) from the joint reference by forward kinematics on the controller's model."""
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        model, data, fid = self._model, self._data, self._fid
        pin.computeJointJacobiansTimeVariation(model, data, q_d, qdot_d)
        x_d = np.array(pin.updateFramePlacement(model, data, fid).translation)
        J = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)[:3]
        return x_d, J @ qdot_d, J @ qddot_d + dJ @ qdot_d

    def _command(self, t: float, q: np.ndarray, x: np.ndarray, xdot_hat: np.ndarray, x_d: np.ndarray,
                 xdot_d: np.ndarray, force: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ the law
    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """One sample: τ = J_xᵀ(Λ_x(ẍ_d − J̇_x v) + F) + C(q, v)v + D v + g(q)."""
        q = np.asarray(q_measured, dtype=float)
        v = self.estimator(q)
        x_d, xdot_d, xddot_d = self.cartesian_reference(t)
        model, data, fid = self._model, self._data, self._fid
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        x = np.array(pin.updateFramePlacement(model, data, fid).translation)
        J = np.array(pin.getFrameJacobian(model, data, fid, _LWA)[:3])
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)[:3]
        xdot_hat = J @ v
        F = self._command(t, q, x, xdot_hat, x_d, xdot_d, np.asarray(force_measured, dtype=float))
        qddot_ff = self._feedforward(q, J, xddot_d - dJ @ v)
        tau = pin.rnea(model, data, q, v, qddot_ff) + self._D * v + J.T @ F
        self.q_hat, self.qdot_o = q, v
        self.x, self.x_d, self.F, self.tau = x, x_d, F, tau
        return tau

    def _feedforward(self, q: np.ndarray, J: np.ndarray, a_x: np.ndarray) -> np.ndarray:
        """q̈_ff = H⁻¹J_xᵀΛ_x a_x, Λ_x = (J_xH⁻¹J_xᵀ)⁺ (= J_x⁻¹a_x when J_x is square and regular)."""
        if J.shape[0] == self.n:
            try:
                return np.linalg.solve(J, a_x)
            except np.linalg.LinAlgError:
                pass
        Minv = pin.computeMinverse(self._model, self._data, q)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        MiJT = Minv @ J.T
        return MiJT @ (np.linalg.pinv(J @ MiJT, rcond=1e-10) @ a_x)

    def velocity_estimate(self) -> np.ndarray:
        """The dirty-derivative velocity v used at the last sample."""
        return self.qdot_o
