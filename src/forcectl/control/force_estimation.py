"""Extension beyond the paper: the contact force estimated from joint torques and encoders only.

**Not part of the paper**, which measures λ with a wrist force sensor and names "the possible
lack of force sensors" as future work. With ``controller.force_source: estimated`` the
controller never sees the sensor: λ is replaced by an estimate λ̂ from a generalised-momentum
disturbance observer (De Luca & Mattone, ICRA 2003; Haddadin, De Luca & Albu-Schäffer, IEEE
T-RO 2017) driven by the commanded torque, the encoder q and the *observer's* velocity estimate
q̇_o (16) — no velocity is measured here either.

Estimator
---------
The generalised momentum p = H(q)q̇ obeys, for the plant of the conventions
(H q̈ + C q̇ + D q̇ + g = τ + J_φᵀλ, with Ḣ = C + Cᵀ),

    ṗ = τ + Cᵀ(q, q̇) q̇ − g(q) − D q̇ + τ_ext,     τ_ext = J_φᵀ λ (+ what the model misses)

and the residual r = K_O (p − ∫(τ + Cᵀq̇ − g − Dq̇ + r) dt) obeys ṙ = K_O(τ_ext − r): a
first-order low-pass of τ_ext with bandwidth K_O (rad/s), no q̈ needed. Discretely, at each
sample t_k (before the controller's update, so λ̂_k enters τ_k):

    p_k = H(q_k) v_k,   I_k = I_{k−1} + T(τ_{k−1} + Cᵀ(q_{k−1}, v_{k−1})v_{k−1} − g(q_{k−1}) − D v_{k−1}
          − F̂_c(v_{k−1}) + r_{k−1}),   r_k = K_O(p_k − I_k),   λ̂_k = (J_φ J_φᵀ)⁻¹ J_φ r_k

(explicit Euler over the hold, v = q̇_o; stable for T·K_O < 2, non-oscillating for T·K_O < 1;
λ̂ is the least-squares solution of J_φᵀλ = r). The model terms H, C, g, D (and a Coulomb
estimate F̂_c when the adaptive variant or ``coulomb_compensation`` supplies one) are the
controller's own.

Assumptions and bias
--------------------
r converges to *all* of the joint torque the model does not explain, not only J_φᵀλ: with an
inaccurate model the bias of λ̂ is (J_φJ_φᵀ)⁻¹J_φ(ΔH q̈ + ΔC q̇ + Δg + ΔD q̇ + F_c(q̇)), plus the
part of the contact friction J_xᵀf_t that projects on J_φ (zero only when J_xJ_xᵀ ∝ I). The
observer's velocity error q̇ − q̇_o and torque saturation the controller does not know also
enter. On the exact model without friction λ̂ → λ with the lag of the K_O low-pass; under model
error it is biased by the numbers above — the README states the measured bias.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.wrapper import ControllerWrapper

__all__ = ["MomentumForceObserver", "EstimatedForceController"]


class MomentumForceObserver:
    """Generalised-momentum observer of τ_ext and its projection λ̂ on the constraint (see module).

    Parameters
    ----------
    robot
        The controller's own model (H, C, g, D).
    bandwidth
        K_O (rad/s), the residual's first-order bandwidth.
    T
        Sample time (s).
    friction
        Optional callable v ↦ joint friction torque the model should explain beyond D v
        (the adaptive variant's Coulomb estimate, or the compensated F_c of
        :class:`~forcectl.control.friction.CoulombCompensation`); ``None``: none.
    """

    def __init__(self, robot: RobotModel, bandwidth: float, T: float, friction: Any = None) -> None:
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ModelError(f"force estimator bandwidth must be > 0, got {bandwidth}")
        if not T * bandwidth < 2.0:
            raise ModelError(f"force estimator: T*bandwidth = {T * bandwidth:.3g} >= 2, the discrete residual is "
                             f"unstable; lower the bandwidth below {2.0 / T:.3g} rad/s")
        self.robot = robot
        self.K_O = float(bandwidth)
        self.T = float(T)
        self.friction = friction
        self._model = robot.model
        self._data = robot.model.createData()
        self.n = robot.n
        self.r = np.zeros(self.n)
        self._I: np.ndarray | None = None
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (q, v) at the previous sample
        self._tau_prev = np.zeros(self.n)

    def _drift(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Cᵀ(q, v)v − g(q) − D v − F̂(v): ṗ without τ and τ_ext."""
        m, d = self._model, self._data
        C = pin.computeCoriolisMatrix(m, d, q, v)
        out = C.T @ v - pin.computeGeneralizedGravity(m, d, q) - self.robot.damping * v
        if self.friction is not None:
            out = out - self.friction(v)
        return out

    def residual(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Advance to sample k with encoder q_k and velocity estimate v_k; returns r_k ≈ τ_ext."""
        m, d = self._model, self._data
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        p = M @ v
        if self._I is None:  # p(0) = H(q_0) v_0: the residual starts at zero
            self._I = p.copy()
        else:
            qp, vp = self._prev
            self._I = self._I + self.T * (self._tau_prev + self._drift(qp, vp) + self.r)
        self.r = self.K_O * (p - self._I)
        self._prev = (np.array(q, dtype=float), np.array(v, dtype=float))
        return self.r

    def commanded(self, tau: np.ndarray) -> None:
        """The torque held over [t_k, t_{k+1}) (enters the next :meth:`residual`)."""
        self._tau_prev = np.array(tau, dtype=float)

    @staticmethod
    def project(constraint: Constraint | None, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """λ̂ = (J_φJ_φᵀ)⁻¹J_φ r (least squares of J_φᵀλ = r); empty in free motion."""
        if constraint is None:
            return np.zeros(0)
        J = constraint.jacobian(q)
        return np.linalg.solve(J @ J.T, J @ r)


class EstimatedForceController(ControllerWrapper):
    """A controller fed with λ̂ of :class:`MomentumForceObserver` instead of the force sensor.

    Wraps the paper's controller or its adaptive variant: at each sample it computes the inner
    controller's current q̇_o from the observer state (q̇_o = v_o + k_d(q − q̂), (16)), advances
    the momentum observer, projects its residual on the current constraint and calls
    ``inner.update(t, q, λ̂)``. The sensor's reading is ignored (kept only for logging).

    Attributes
    ----------
    lambda_hat
        λ̂ used at the last sample (m).
    """

    _own = ("_paper", "observer", "lambda_hat", "lambda_sensor")

    def __init__(self, inner: Any, bandwidth: float) -> None:
        super().__init__(inner)
        paper = getattr(inner, "inner", inner)  # the HybridObserverController (inside the adaptive variant)
        self._paper = paper
        params = getattr(inner, "params", None)
        friction = None
        if params is not None:
            D0 = np.array(paper.robot.damping, dtype=float)

            def friction(v: np.ndarray) -> np.ndarray:
                return params.friction_torque(v, v) - D0 * v
        elif callable(getattr(type(inner), "friction_torque", None)):  # CoulombCompensation (control/friction.py)
            friction = inner.friction_torque

        self.observer = MomentumForceObserver(paper.robot, bandwidth, inner.T, friction=friction)
        self.name = f"{inner.name}+estimated_force"
        self.lambda_hat = np.zeros(paper.m)
        self.lambda_sensor = np.zeros(paper.m)

    def _qdot_o(self, q: np.ndarray) -> np.ndarray:
        """q̇_o at this sample, before the inner update (16): v_o + k_d(q − q̂)."""
        st = self._paper.state
        if self._paper._vo is None:  # first sample: the initial velocity estimate
            return st["v_o"]
        return st["v_o"] + self._paper.gains.k_d * (q - st["q_hat"])

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        q = np.asarray(q_measured, dtype=float)
        r = self.observer.residual(q, self._qdot_o(q))
        lam_hat = MomentumForceObserver.project(self._paper.constraint, q, r)
        self.lambda_hat = lam_hat
        self.lambda_sensor = np.asarray(force_measured, dtype=float)
        tau = self.inner.update(t, q, lam_hat)
        self.observer.commanded(tau)
        return tau

    def signals(self) -> dict[str, np.ndarray]:
        out = super().signals()
        out["lambda_hat"] = self.lambda_hat
        return out
