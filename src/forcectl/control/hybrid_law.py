"""The hybrid force/position law (9), (19), (22) for a *given* position and velocity estimate.

The paper's controller (:mod:`forcectl.control.hybrid_observer`) feeds this law with the
observer's q̂, q̇_o and q̇̂. The baselines of :mod:`forcectl.control.full_state`,
:mod:`forcectl.control.backward_difference` and :mod:`forcectl.control.dirty_derivative` feed
it with q̂ = q (the encoder reading) and q̇_o = q̇̂ = v, a velocity from some other source
(tachometer, finite difference, filtered derivative). Everything else — gains, reference,
force integral, model compensation — is the same, so a comparison isolates what the velocity
estimate costs or buys.

With Δp = φ(q) − p_d, Δλ = λ − λ_d, ΔF = ∫Δλ dt and p_d = ṗ_d = p̈_d = 0 (rigid surface)::

    a      = q̇_d − Λ(q̂ − q_d),   b = −βΔp + ξΔF
    q̇_r    = Q a + J⁺ b                                                         (9)
    q̈̂_r    = Q̇[q̇_o] a + J̇⁺[q̇_o] b + Q(q̈_d − Λ(q̇̂ − q̇_d)) + J⁺(−βJ_φ q̇_o + ξΔλ)   (19)
    τ      = H q̈̂_r + C(q, q̇_r)q̇_r + D q̇_r + g − K_R(q̇_o − q̇_r) − J_φᵀ(λ_d − k_f ΔF)  (22)

all evaluated with the controller's own model at the measured q. With no constraint (m = 0) it
is the free-motion tracking law (Q = I, no J⁺ or force terms).

When q̂ = q and q̇_o = q̇ (the plant's true velocity) this is the orthogonalisation-principle
controller of Parra-Vega & Arimoto that the paper's observer makes output-feedback: its
closed loop is H ṡ = −(K_R + D + C)s + J_φᵀ(Δλ + k_f ΔF) with s = q̇ − q̇_r.

Implementation (hot path, as in ``hybrid_observer``): H q̈̂_r + C(q,q̇_r)q̇_r + g is one RNEA call;
Q and Q̇ are never formed: with e = b − J_φa, q̇_r = a + J⁺e and
q̈̂_r = u + J̇⁺[q̇_o]e + J⁺(c − J_φu − J̇_φa), u = q̈_d − Λ(q̇̂ − q̇_d), c = −βJ_φq̇_o + ξΔλ.

``hybrid_observer.update`` calls :meth:`HybridLaw.evaluate` for its general branch (any m; its
observer update needs only the returned J_φ besides τ, q̇_r and q̈̂_r) and keeps a scalar m = 1
fast branch of the same algebra beside it (tests/test_fast_paths.py checks they agree).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint

__all__ = ["HybridGains", "HybridTerms", "HybridLaw", "GivenVelocityHybridController"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

JointRef = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
ForceRef = Callable[[float], np.ndarray]


def _diag(v: np.ndarray | float, size: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(size, float(a[0]))
    if a.size != size:
        raise ModelError(f"gain {name} has {a.size} entries, expected {size}")
    if np.any(~np.isfinite(a)) or np.any(a <= 0):
        raise ModelError(f"gain {name} must be positive, got {a.tolist()}")
    return a


@dataclass
class HybridGains:
    """Gains of the law (22) without the observer (diagonal matrices as vectors).

    Parameters
    ----------
    Lambda
        Λ (n), gain of the sliding surface q̇_r (9).
    K_R
        K_R (n), velocity-error gain of (22).
    k_f
        Force-integral gain of (22).
    xi
        ξ (m), force-error weight in q̇_r (9).
    beta
        β, constrained-position gain in q̇_r (9).

    The defaults are those of the built-in A465 reference (``a465-paper``): the paper's Λ, k_f, ξ
    with K_R = 20I and β = 10 (see the scenario's description for why K_R is not the paper's 70I).
    """

    Lambda: np.ndarray | float = 20.0
    K_R: np.ndarray | float = 20.0
    k_f: float = 10.0
    xi: np.ndarray | float = 0.001
    beta: float = 10.0

    def resolved(self, n: int, m: int) -> "HybridGains":
        """Gains as arrays of the right sizes (raises :class:`ModelError` when not positive)."""
        if not (self.k_f > 0 and self.beta > 0):
            raise ModelError(f"gains k_f and beta must be positive, got k_f={self.k_f}, beta={self.beta}")
        return HybridGains(
            Lambda=_diag(self.Lambda, n, "Lambda"),
            K_R=_diag(self.K_R, n, "K_R"),
            k_f=float(self.k_f),
            xi=_diag(self.xi, m, "xi") if m > 0 else np.zeros(0),
            beta=float(self.beta),
        )


@dataclass
class HybridTerms:
    """What :meth:`HybridLaw.evaluate` computed at one sample."""

    tau: np.ndarray
    qdot_r: np.ndarray
    qddot_r_hat: np.ndarray
    #: J_φ(q) (m×n; empty when m = 0)
    J: np.ndarray


class HybridLaw:
    """τ of (22) from (q, q̂, q̇_o, q̇̂), the reference and the force state — no internal state.

    Parameters
    ----------
    robot
        The controller's own robot model (H, C, g and D of (22) come from it).
    constraint
        The controller's constraint model (built on ``robot``), or ``None`` for free motion.
    gains
        :class:`HybridGains` (resolved here to the sizes n and m).
    """

    def __init__(self, robot: RobotModel, constraint: Constraint | None, gains: HybridGains) -> None:
        self.robot = robot
        self.n = robot.n
        self._model, self._data, self._fid = robot.model, robot.data, robot.frame_id
        self._D = robot.damping.copy()
        self.set_constraint(constraint, gains)

    def set_constraint(self, constraint: Constraint | None, gains: HybridGains) -> None:
        """Change the constraint (free motion ↔ contact) and the gains."""
        if constraint is not None and constraint.robot is not self.robot:
            raise ModelError("the controller's constraint must be built on the controller's own robot model")
        self.constraint = constraint
        self.m = 0 if constraint is None else constraint.m
        self._surface = None if constraint is None else constraint.surface
        xi = np.asarray(gains.xi, dtype=float).reshape(-1)
        if self.m > 0 and xi.size not in (1, self.m):
            xi = xi[:1]
        if self.m > 0 and xi.size == 0:
            raise ModelError("gain xi is needed in contact (m > 0)")
        g = HybridGains(Lambda=gains.Lambda, K_R=gains.K_R, k_f=gains.k_f,
                        xi=xi if xi.size else 0.001, beta=gains.beta)
        self.gains = g.resolved(self.n, self.m)

    def evaluate(
        self,
        q: np.ndarray,
        q_hat: np.ndarray,
        qdot_o: np.ndarray,
        qdot_hat: np.ndarray,
        q_d: np.ndarray,
        qdot_d: np.ndarray,
        qddot_d: np.ndarray,
        lambda_d: np.ndarray,
        delta_lambda: np.ndarray,
        delta_F: np.ndarray,
    ) -> HybridTerms:
        """One evaluation of (9), (19), (22).

        Parameters
        ----------
        q
            Measured joint position (the model terms H, C, g, J_φ are evaluated there).
        q_hat
            Position estimate q̂ used in a = q̇_d − Λ(q̂ − q_d).
        qdot_o
            Velocity estimate q̇_o of (16): used in K_R(q̇_o − q̇_r), J_φq̇_o and Q̇[q̇_o], J̇⁺[q̇_o].
        qdot_hat
            Velocity estimate q̇̂ used in Λ(q̇̂ − q̇_d) of (19) (equal to q̇_o when there is no observer).
        q_d, qdot_d, qddot_d
            Joint reference at this sample.
        lambda_d, delta_lambda, delta_F
            λ_d, Δλ = λ − λ_d and ΔF (all of size m; ignored when m = 0).
        """
        g = self.gains
        Lam = g.Lambda
        a = qdot_d - Lam * (q_hat - q_d)
        u = qddot_d - Lam * (qdot_hat - qdot_d)
        model, data = self._model, self._data
        if self.m == 0:
            qdot_r, qddot_r = a, u
            tau = pin.rnea(model, data, q, qdot_r, qddot_r) + self._D * qdot_r - g.K_R * (qdot_o - qdot_r)
            return HybridTerms(tau=tau, qdot_r=qdot_r, qddot_r_hat=qddot_r, J=np.zeros((0, self.n)))
        fid, surf = self._fid, self._surface
        pin.computeJointJacobiansTimeVariation(model, data, q, qdot_o)
        x = pin.updateFramePlacement(model, data, fid).translation
        Jx = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
        dJx = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)[:3]
        G = surf.gradient(x)
        phi = surf.value(x)
        J = G @ Jx
        Jd = G @ dJx
        if not surf.flat:
            Jd = Jd + (surf.hessian(x) @ (Jx @ qdot_o)) @ Jx
        JT = J.T
        A = J @ JT
        Ainv = 1.0 / A if self.m == 1 else np.linalg.inv(A)
        Jp = JT @ Ainv
        b = g.xi * delta_F - g.beta * phi
        e = b - J @ a
        qdot_r = a + Jp @ e
        Ae = Ainv @ e
        Adot = Jd @ JT
        Adot = Adot + Adot.T
        c = g.xi * delta_lambda - g.beta * (J @ qdot_o)
        qddot_r = u + (Jd.T @ Ae - Jp @ (Adot @ Ae)) + Jp @ (c - J @ u - Jd @ a)
        tau = (pin.rnea(model, data, q, qdot_r, qddot_r) + self._D * qdot_r
               - g.K_R * (qdot_o - qdot_r) - JT @ (lambda_d - g.k_f * delta_F))
        return HybridTerms(tau=tau, qdot_r=qdot_r, qddot_r_hat=qddot_r, J=J)


class GivenVelocityHybridController:
    """The law (22) with q̂ = q and a velocity v from a subclass's :meth:`_velocity`.

    q̇_o = q̇̂ = v in (9), (19), (22) (there is no observer, so z = q − q̂ = 0 and q̇̂ − Λz = q̇_o).
    ΔF integrates Δλ by explicit Euler over T, as in the paper's controller. Subclasses set
    ``name`` and implement ``_velocity(t, q_measured) -> v`` (and ``_reset_velocity()`` if they
    keep state).

    Parameters
    ----------
    robot
        The controller's own robot model.
    constraint
        The controller's constraint model, or ``None`` for free motion (m = 0).
    joint_reference
        Callable t ↦ (q_d, q̇_d, q̈_d).
    force_reference
        Callable t ↦ λ_d ∈ Rᵐ (ignored when m = 0).
    gains
        :class:`HybridGains`.
    T
        Sample time (s).

    Notes
    -----
    After each :meth:`update` the quantities used at that sample are readable as attributes
    ``q_hat`` (= q measured), ``qdot_o`` (the velocity estimate), ``qdot_r``, ``qddot_r_hat``,
    ``delta_F``, ``delta_lambda``, ``lambda_d``, ``tau``, and through :meth:`signals`.
    """

    name = "hybrid_law"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        gains: HybridGains,
        T: float,
    ) -> None:
        if not (T > 0 and np.isfinite(T)):
            raise ModelError(f"sample time T must be positive, got {T}")
        self.robot = robot
        self.n = robot.n
        self.T = float(T)
        self.joint_reference = joint_reference
        self.force_reference = force_reference
        self.law = HybridLaw(robot, constraint, gains)
        self.m = self.law.m
        self._dF = np.zeros(self.m)
        self.q_hat = np.zeros(self.n)
        self.qdot_o = np.zeros(self.n)
        self.qdot_r = np.zeros(self.n)
        self.qddot_r_hat = np.zeros(self.n)
        self.delta_F = self._dF.copy()
        self.delta_lambda = np.zeros(self.m)
        self.lambda_d = np.zeros(self.m)
        self.tau = np.zeros(self.n)

    @property
    def gains(self) -> HybridGains:
        return self.law.gains

    @property
    def constraint(self) -> Constraint | None:
        return self.law.constraint

    def _velocity(self, t: float, q_measured: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def switch(
        self,
        constraint: Constraint | None,
        joint_reference: JointRef | None = None,
        force_reference: ForceRef | None = None,
        gains: HybridGains | None = None,
    ) -> None:
        """Switch mode (free motion ↔ contact) keeping the velocity estimator's state.

        ΔF restarts at zero (no force error has been integrated in the new mode yet). ``gains``
        may be a :class:`HybridGains` or any object with ``Lambda, K_R, k_f, xi, beta``.
        """
        g = self.law.gains if gains is None else gains
        g = HybridGains(Lambda=g.Lambda, K_R=g.K_R, k_f=g.k_f,
                        xi=g.xi if np.asarray(g.xi).size else 0.001, beta=g.beta)
        self.law.set_constraint(constraint, g)
        self.m = self.law.m
        if joint_reference is not None:
            self.joint_reference = joint_reference
        if force_reference is not None:
            self.force_reference = force_reference
        self._dF = np.zeros(self.m)
        self.delta_F = self._dF.copy()
        self.delta_lambda = np.zeros(self.m)
        self.lambda_d = np.zeros(self.m)

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """One sample of (9), (19), (22) with q̂ = q and q̇_o = q̇̂ = v; returns τ."""
        q = np.asarray(q_measured, dtype=float)
        v = self._velocity(t, q)
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        dF = self._dF
        if self.m:
            lam_d = self.force_reference(t)
            dlam = np.asarray(force_measured, dtype=float) - lam_d
        else:
            lam_d = dlam = np.zeros(0)
        terms = self.law.evaluate(q, q, v, v, q_d, qdot_d, qddot_d, lam_d, dlam, dF)
        self.q_hat, self.qdot_o = q, v
        self.qdot_r, self.qddot_r_hat, self.tau = terms.qdot_r, terms.qddot_r_hat, terms.tau
        self.delta_F, self.delta_lambda, self.lambda_d = dF, dlam, lam_d
        if self.m:
            self._dF = dF + self.T * dlam
        return terms.tau

    def velocity_estimate(self) -> np.ndarray:
        """The velocity the law used at the last sample (q̇_o = q̇̂ = v)."""
        return self.qdot_o

    def signals(self) -> dict[str, np.ndarray]:
        """Quantities of the last update, in the paper's names."""
        return {
            "q_hat": self.q_hat, "qdot_o": self.qdot_o, "qdot_r": self.qdot_r,
            "qddot_r_hat": self.qddot_r_hat, "delta_F": self.delta_F,
            "delta_lambda": self.delta_lambda, "tau": self.tau,
        }

    def lyapunov(self, q: np.ndarray, qdot_true: np.ndarray) -> tuple[float, float]:
        """V = ½sᵀHs + ½ΔFᵀξΔF and ‖(s, ΔF)‖ with s = q̇ − q̇_r (analysis only, true q̇).

        This is (37) without the observer term ½rᵀHr (there is no observer); it is the
        Lyapunov function of the orthogonalisation-principle controller.
        """
        s = qdot_true - self.qdot_r
        H = self.robot.inertia(q)
        dF = self.delta_F
        xi = self.law.gains.xi
        V = 0.5 * (s @ H @ s + dF @ (xi * dF))
        return float(V), float(np.sqrt(s @ s + dF @ dF))
