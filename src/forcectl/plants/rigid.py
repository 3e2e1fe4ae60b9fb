"""Rigid bilateral contact: the constrained dynamics of eq. (1) with a Lagrange multiplier.

    H(q)q̈ + C(q,q̇)q̇ + D q̇ + g(q) + τ_c(q̇) = τ + J_φᵀ(q) λ
    J_φ q̈ + J̇_φ q̇ = −2α φ̇ − α² φ                          (Baumgarte stabilisation)

so λ = (J_φH⁻¹J_φᵀ)⁻¹(γ − J_φ a₀), q̈ = a₀ + H⁻¹J_φᵀλ with a₀ = ABA(q, q̇, τ − Dq̇ − τ_c),
γ = −J̇_φq̇ − 2αφ̇ − α²φ. Integrated by RK4 at step h with τ held (zero-order hold).
τ_c is an optional smooth Coulomb friction F_c·tanh(q̇/v_ε), unknown to the paper's controller.
λ ≥ 0 is the push of the robot on the surface; λ < 0 (a real contact would separate) is logged
as an event and the plant keeps the contact (it is bilateral by construction).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import ModelError
from ..robot import RobotModel
from ..surfaces import Constraint
from .base import Measurement, PlantEvent, PlantState

__all__ = ["RigidContactPlant"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class RigidContactPlant:
    """Manipulator on a rigid surface, bilateral constraint, RK4 at step ``h``.

    Parameters
    ----------
    robot
        The plant's own robot model.
    constraint
        The plant's constraint (built on ``robot``).
    q0, qdot0
        Initial state (should satisfy φ(q0) = 0, J_φ q̇0 = 0).
    h
        Integration step (s).
    baumgarte
        α (1/s) of the Baumgarte stabilisation.
    coulomb
        Apply the robot's Coulomb friction (unmodelled by the controller).
    coulomb_velocity
        v_ε (rad/s) of the tanh regularisation of Coulomb friction.
    tau0
        Torque held before the first :meth:`step` (what the measurement at t0 sees).
    t0
        Initial time (s).
    """

    name = "rigid"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint,
        q0: np.ndarray,
        qdot0: np.ndarray | None = None,
        *,
        h: float = 1e-3,
        baumgarte: float = 50.0,
        coulomb: bool = False,
        coulomb_velocity: float = 1e-3,
        tau0: np.ndarray | None = None,
        t0: float = 0.0,
    ) -> None:
        if constraint.robot is not robot:
            raise ModelError("the plant's constraint must be built on the plant's own robot model")
        if h <= 0:
            raise ModelError("plant step h must be positive")
        self.robot = robot
        self.constraint = constraint
        self.n, self.m = robot.n, constraint.m
        self.h = float(h)
        self.alpha = float(baumgarte)
        self._2alpha, self._alpha2 = 2.0 * self.alpha, self.alpha * self.alpha
        self.q = np.array(q0, dtype=float)
        self.qdot = np.zeros(self.n) if qdot0 is None else np.array(qdot0, dtype=float)
        self.t = float(t0)
        self.tau = np.zeros(self.n) if tau0 is None else np.array(tau0, dtype=float)
        self._D = robot.damping.copy()
        self._Fc = robot.coulomb_friction.copy() if coulomb else None
        self._veps = float(coulomb_velocity)
        self._m, self._d, self._fid = robot.model, robot.data, robot.frame_id
        self._surf = constraint.surface
        self.events: list[PlantEvent] = []
        self._separating = False
        self.lam = np.zeros(self.m)
        self._phi = np.zeros(self.m)
        self._x = np.zeros(3)
        self._evaluate()

    # ------------------------------------------------------------------ dynamics
    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        model, data, fid, surf = self._m, self._d, self._fid, self._surf
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        x = pin.updateFramePlacement(model, data, fid).translation
        Jx = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
        dJx = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)[:3]
        G = surf.gradient(x)
        phi = surf.value(x)
        J = G @ Jx
        # γ = −J̇_φq̇ − 2αφ̇ − α²φ, with J̇_φq̇ = ∇ψᵀJ̇_x q̇ (+ ẋᵀ∇²ψẋ on curved surfaces)
        xdot = Jx @ v
        gamma = -(G @ (dJx @ v + self._2alpha * xdot)) - self._alpha2 * phi
        if not surf.flat:
            gamma = gamma - np.einsum("i,kij,j->k", xdot, surf.hessian(x), xdot)
        tnet = tau - self._D * v
        if self._Fc is not None:
            tnet = tnet - self._Fc * np.tanh(v / self._veps)
        a0 = pin.aba(model, data, q, v, tnet)
        HiJt = pin.computeMinverse(model, data, q) @ J.T
        if self.m == 1:
            lam = (gamma - J @ a0) / (J @ HiJt)[0, 0]
        else:
            lam = np.linalg.solve(J @ HiJt, gamma - J @ a0)
        self.lam, self._phi, self._x = lam, phi, x
        return a0 + HiJt @ lam

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Hold τ over [t, t + dt); dt must be a whole number of steps h."""
        k = dt / self.h
        nsteps = int(round(k))
        if nsteps < 1 or abs(k - nsteps) > 1e-9 * max(1.0, k):
            raise ModelError(f"plant step: dt = {dt} s is not a whole multiple of h = {self.h} s")
        self.tau = tau = np.array(tau, dtype=float)
        h = self.h
        h2, h6 = 0.5 * h, h / 6.0
        q, v = self.q, self.qdot
        f = self._accel
        for _ in range(nsteps):
            a1 = f(q, v, tau)
            v2 = v + h2 * a1
            a2 = f(q + h2 * v, v2, tau)
            v3 = v + h2 * a2
            a3 = f(q + h2 * v2, v3, tau)
            v4 = v + h * a3
            a4 = f(q + h * v3, v4, tau)
            # RK4: q' = v, v' = a; the velocity stages are v, v2, v3, v4
            q = q + h6 * (v + v4 + 2.0 * (v2 + v3))
            v = v + h6 * (a1 + a4 + 2.0 * (a2 + a3))
        self.q, self.qdot = q, v
        self.t += nsteps * h
        self._evaluate()

    def _evaluate(self) -> None:
        """λ, φ, x at the current state with the held torque; logs separation events."""
        self._accel(self.q, self.qdot, self.tau)
        neg = bool(np.any(self.lam < 0.0))
        if neg and not self._separating:
            self.events.append(PlantEvent(self.t, "lambda_negative",
                                          f"λ = {np.round(self.lam, 4).tolist()} N < 0: a real contact would separate"))
        elif not neg and self._separating:
            self.events.append(PlantEvent(self.t, "lambda_positive", "λ ≥ 0 again"))
        self._separating = neg

    def measure(self) -> Measurement:
        """Exact joint positions and normal force (sensors are modelled elsewhere)."""
        return Measurement(q=self.q.copy(), force=self.lam.copy())

    def truth(self) -> PlantState:
        G = self._surf.gradient(self._x)
        force = -(G.T @ self.lam)  # the robot pushes against +∇ψ
        return PlantState(t=self.t, q=self.q, qdot=self.qdot, lam=self.lam, phi=self._phi, x=self._x,
                          force=force)
