"""Impedance baseline: Cartesian impedance with gravity and inertia compensation, no force feedback.

The force is produced by setting the spring's rest point inside the surface. With n = ∇ψ(x_d)
(the surface normal at the desired point, pointing out of the obstacle toward the robot; one row
per constraint) and a stiffness K_n along the normal(s)::

    x_ref = x_d − nᵀλ_d / K_n                            (λ_d/K_n inside the surface)
    K     = K_t (I − P) + K_n P,   B = B_t (I − P) + B_n P,   P = nᵀ(n nᵀ)⁻¹n
    F     = K (x_ref − x) + B (ẋ_d − ẋ̂),   ẋ̂ = J_x(q) v
    τ     = J_xᵀ(Λ_x(ẍ_d − J̇_x v) + F) + C(q, v)v + D v + g(q)      (see :mod:`.cartesian`)

so that at x = x_d on the surface the spring pushes with K_n·λ_d/K_n = λ_d. v is the dirty
derivative of the encoders (:class:`~forcectl.control.dirty_derivative.DirtyDerivative`) and
q̂ = q. The measured force is not used: what the surface returns depends on where it really is
and on its own stiffness (on a compliant wall of stiffness k_e the steady force is
λ_d·k_e/(k_e + K_n) when x_d lies on the undeformed surface). The rest point moves with x_d;
the slow drift of λ_d/K_n is not differentiated (ẋ_ref = ẋ_d). In free motion (no constraint)
x_ref = x_d and P = 0 (K = K_t, B = B_t).

Parameters and defaults, tuned on the A465 reference (``a465-paper``, T = 7 ms). There the
tangential Cartesian inertia Λ_x is 2.1–2.9 kg (20 kg along the wall normal), so K_t = 1000 N/m
gives a tangential bandwidth √(K_t/Λ_x) ≈ 20 rad/s — the hybrid law's Λ = 20 s⁻¹, so the
comparison is at equal bandwidth — and B_t = 100 N·s/m is about critical damping
(ζ = B_t/(2√(K_tΛ_x)) ≈ 1). Stiffer settings track the exact model better but amplify the encoder
quantisation (K_t = 10⁴ N/m: 4× the torque chatter of K_t = 10³ with the A465's encoders).
A soft normal spring keeps the force error on a stiff compliant wall small (λ_d·K_n/(k_e + K_n)).

* ``stiffness`` K_t = 1000 N/m and ``damping`` B_t = 100 N·s/m (tangential, and free motion)
* ``stiffness_normal`` K_n = 1000 N/m, ``damping_normal`` B_n = 100 N·s/m
* ``cutoff_hz`` = 10 Hz, the dirty derivative's cut-off (as :mod:`.dirty_derivative`)

Without force feedback, the force lags λ_d by one sample under the zero-order hold
(Δλ ≈ −T·λ̇_d, 0.03 N at the peak of the reference's λ̇_d).
"""
from __future__ import annotations

import numpy as np

from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.cartesian import CartesianBaseline, ForceRef, JointRef, _positive
from forcectl.control.dirty_derivative import DEFAULT_CUTOFF_HZ

__all__ = ["ImpedanceController", "IMPEDANCE_DEFAULTS"]

#: defaults tuned on the A465 reference (see the module docstring)
IMPEDANCE_DEFAULTS = {"stiffness": 1000.0, "damping": 100.0, "stiffness_normal": 1000.0,
                      "damping_normal": 100.0, "cutoff_hz": DEFAULT_CUTOFF_HZ}


class ImpedanceController(CartesianBaseline):
    """Cartesian impedance with the force set by a reference inside the surface.

    Parameters
    ----------
    robot, constraint, joint_reference, force_reference, T, cutoff_hz, qdot0
        As for :class:`~forcectl.control.cartesian.CartesianBaseline`.
    stiffness, damping
        K_t (N/m) and B_t (N·s/m) in the tangential directions (all directions in free motion).
    stiffness_normal, damping_normal
        K_n (N/m) and B_n (N·s/m) along the surface normal(s).
    """

    name = "impedance"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        T: float,
        stiffness: float = IMPEDANCE_DEFAULTS["stiffness"],
        damping: float = IMPEDANCE_DEFAULTS["damping"],
        stiffness_normal: float = IMPEDANCE_DEFAULTS["stiffness_normal"],
        damping_normal: float = IMPEDANCE_DEFAULTS["damping_normal"],
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        qdot0: np.ndarray | None = None,
    ) -> None:
        super().__init__(robot, constraint, joint_reference, force_reference, T, cutoff_hz, qdot0)
        self.K_t = _positive(stiffness, "stiffness")
        self.B_t = _positive(damping, "damping")
        self.K_n = _positive(stiffness_normal, "stiffness_normal")
        self.B_n = _positive(damping_normal, "damping_normal")
        self.x_ref = np.zeros(3)

    def _command(self, t: float, q: np.ndarray, x: np.ndarray, xdot_hat: np.ndarray, x_d: np.ndarray,
                 xdot_d: np.ndarray, force: np.ndarray) -> np.ndarray:
        edot = xdot_d - xdot_hat
        if self.m == 0:
            self.x_ref = x_d
            return self.K_t * (x_d - x) + self.B_t * edot
        lam_d = np.asarray(self.force_reference(t), dtype=float)
        G = self._surface.gradient(x_d)  # m×3, rows ∇ψᵢ
        A = G @ G.T
        Gp = G / A[0, 0] if self.m == 1 else np.linalg.solve(A, G)  # (n nᵀ)⁻¹ n
        x_ref = x_d - (G.T @ lam_d) / self.K_n
        e = x_ref - x
        en = G.T @ (Gp @ e)
        edn = G.T @ (Gp @ edot)
        F = self.K_t * (e - en) + self.K_n * en + self.B_t * (edot - edn) + self.B_n * edn
        self.x_ref, self.lambda_d = x_ref, lam_d
        self.delta_lambda = force - lam_d
        return F

    def signals(self) -> dict[str, np.ndarray]:
        """Quantities of the last update."""
        return {"q_hat": self.q_hat, "qdot_o": self.qdot_o, "x": self.x, "x_d": self.x_d,
                "x_ref": self.x_ref, "F": self.F, "lambda_d": self.lambda_d,
                "delta_lambda": self.delta_lambda, "tau": self.tau}
