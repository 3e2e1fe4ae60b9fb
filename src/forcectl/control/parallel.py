"""Parallel force/position baseline: a PD position loop and a PI force loop acting together.

Chiaverini & Sciavicco's parallel control: both loops act in every direction; the integral of
the force error makes the force loop dominate along the normal, so at steady state λ = λ_d even
when x_d is not exactly on the surface (the position error along the normal is then what the
force loop needs), while tangentially the position loop tracks x_d. With n = ∇ψ(x) (the
outward normal, one row per constraint), measured normal force λ and v the dirty derivative of
the encoders (q̂ = q)::

    e_λ   = λ_d − λ,   E_λ = ∫ e_λ dt                                    (explicit Euler over T)
    f     = λ_d + k_P e_λ + k_I E_λ                                       (PI force loop, feedforward λ_d)
    F     = K_P (x_d − x) + K_D (ẋ_d − ẋ̂) − nᵀ f                           (push along −n)
    τ     = J_xᵀ(Λ_x(ẍ_d − J̇_x v) + F) + C(q, v)v + D v + g(q)          (see :mod:`.cartesian`)

In free motion (no constraint) only the PD loop acts.

On a rigid surface the normal force answers the commanded one through the constraint within a
sample, so the proportional force gain must satisfy k_P < 1 for the sampled loop (λ_{k+1} ≈
λ_d + k_P(λ_d − λ_k)); k_I·T ≪ 1 keeps the integral loop well inside its discrete bound.

Parameters and defaults, tuned on the A465 reference (``a465-paper``, T = 7 ms): the position
loop as the impedance baseline's (bandwidth ≈ 20 rad/s = the hybrid law's Λ on the tangential
Cartesian inertia of 2.1–2.9 kg, about critically damped); the force loop with k_I = 10 s⁻¹
(the paper's k_f) and k_P = 0.2, well inside the sampled bounds above and small enough not to
pass the force-sensor noise (σ = 0.2 N) through to the torque.

* ``kp_position`` K_P = 1000 N/m, ``kd_position`` K_D = 100 N·s/m
* ``kp_force`` k_P = 0.2, ``ki_force`` k_I = 10 1/s
* ``cutoff_hz`` = 10 Hz, the dirty derivative's cut-off (as :mod:`.dirty_derivative`)
"""
from __future__ import annotations

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.cartesian import CartesianBaseline, ForceRef, JointRef, _positive
from forcectl.control.dirty_derivative import DEFAULT_CUTOFF_HZ

__all__ = ["ParallelController", "PARALLEL_DEFAULTS"]

#: defaults tuned on the A465 reference (see the module docstring)
PARALLEL_DEFAULTS = {"kp_position": 1000.0, "kd_position": 100.0, "kp_force": 0.2, "ki_force": 10.0,
                     "cutoff_hz": DEFAULT_CUTOFF_HZ}


class ParallelController(CartesianBaseline):
    """Parallel force/position control: PD on x, PI on λ along the normal, both summed.

    Parameters
    ----------
    robot, constraint, joint_reference, force_reference, T, cutoff_hz, qdot0
        As for :class:`~forcectl.control.cartesian.CartesianBaseline`.
    kp_position, kd_position
        K_P (N/m) and K_D (N·s/m) of the position loop.
    kp_force
        k_P (dimensionless, ≥ 0) of the force loop.
    ki_force
        k_I (1/s) of the force loop's integral.
    """

    name = "parallel"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        T: float,
        kp_position: float = PARALLEL_DEFAULTS["kp_position"],
        kd_position: float = PARALLEL_DEFAULTS["kd_position"],
        kp_force: float = PARALLEL_DEFAULTS["kp_force"],
        ki_force: float = PARALLEL_DEFAULTS["ki_force"],
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        qdot0: np.ndarray | None = None,
    ) -> None:
        super().__init__(robot, constraint, joint_reference, force_reference, T, cutoff_hz, qdot0)
        self.K_P = _positive(kp_position, "kp_position")
        self.K_D = _positive(kd_position, "kd_position")
        if not (np.isfinite(kp_force) and kp_force >= 0):
            raise ModelError(f"gain kp_force must be >= 0, got {kp_force}")
        self.k_P = float(kp_force)
        self.k_I = _positive(ki_force, "ki_force")
        self._E = np.zeros(self.m)
        self.force_integral = self._E.copy()
        self.f = np.zeros(self.m)

    def _reset_force_state(self) -> None:
        self._E = np.zeros(self.m)
        self.force_integral = self._E.copy()
        self.f = np.zeros(self.m)

    def _command(self, t: float, q: np.ndarray, x: np.ndarray, xdot_hat: np.ndarray, x_d: np.ndarray,
                 xdot_d: np.ndarray, force: np.ndarray) -> np.ndarray:
        F = self.K_P * (x_d - x) + self.K_D * (xdot_d - xdot_hat)
        if self.m == 0:
            return F
        lam_d = np.asarray(self.force_reference(t), dtype=float)
        e_lam = lam_d - force
        E = self._E
        f = lam_d + self.k_P * e_lam + self.k_I * E
        G = self._surface.gradient(x)
        self._E = E + self.T * e_lam
        self.force_integral, self.f = E, f
        self.lambda_d, self.delta_lambda = lam_d, -e_lam
        return F - G.T @ f

    def signals(self) -> dict[str, np.ndarray]:
        """Quantities of the last update."""
        return {"q_hat": self.q_hat, "qdot_o": self.qdot_o, "x": self.x, "x_d": self.x_d, "F": self.F,
                "f": self.f, "force_integral": self.force_integral, "lambda_d": self.lambda_d,
                "delta_lambda": self.delta_lambda, "tau": self.tau}
