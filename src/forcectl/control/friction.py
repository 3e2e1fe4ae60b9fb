"""Extension beyond the paper: the controller compensates the friction its (identified) model knows.

**Not part of the paper**, whose law (22) has no Coulomb term (its model has none). With an
identified model (``forcectl identify`` estimates the joints' Coulomb levels F_c and, from a run
in contact, the surface's friction coefficient μ) the known friction is fed forward like the other
model terms of (22), on the reference velocity:

    τ = τ_(22) + F_c tanh(q̇_r / v_c) + μ̂ λ_d J_xᵀ t̂,   t̂ = v_t / √(‖v_t‖² + v_ε²),   v_t = (I − P_G) J_x q̇_r

(scenario keys ``controller.coulomb_compensation`` with v_c = ``controller.coulomb_velocity``, and
``controller.contact_friction`` = μ̂ with v_ε = 1 mm/s; P_G the projection on the surface normals).
Both are smooth, so the law stays continuous, and the same columns as the adaptive variant's
(:mod:`forcectl.control.adaptive`): with μ̂ = μ and the tool sliding along q̇_r the contact term
cancels the surface's Coulomb friction J_xᵀf_t, f_t = −μλ v_t/‖v_t‖. The contact term is applied
in full (its λ-component too: an identified μ̂ is trusted, unlike the adaptive variant's). The
force estimator (``force_source: estimated``) explains the same torques in its momentum balance
(:meth:`FrictionCompensation.friction_torque`). With both off nothing here runs.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from forcectl.control.wrapper import ControllerWrapper
from forcectl.errors import ModelError
from forcectl.task.forces import tangent_direction

__all__ = ["FrictionCompensation", "CoulombCompensation"]


class FrictionCompensation(ControllerWrapper):
    """The paper's controller plus its model's joint Coulomb friction and the surface's contact friction.

    Parameters
    ----------
    inner
        The paper's controller (its ``robot.coulomb_friction`` is F_c).
    coulomb
        Feed F_c tanh(q̇_r / v_c) forward.
    velocity
        v_c (rad/s) > 0.
    contact_friction
        μ̂ ≥ 0 of the contact term (0: none).
    contact_velocity
        v_ε (m/s) > 0 of t̂.
    """

    _own = ("coulomb", "v_c", "mu", "v_eps", "tau", "name", "contact_torque")

    def __init__(self, inner: Any, coulomb: bool = True, velocity: float = 0.005, contact_friction: float = 0.0,
                 contact_velocity: float = 1e-3) -> None:
        super().__init__(inner)
        if not (np.isfinite(velocity) and velocity > 0):
            raise ModelError(f"coulomb_velocity must be > 0 (got {velocity})")
        if not (np.isfinite(contact_friction) and contact_friction >= 0):
            raise ModelError(f"contact_friction must be >= 0 (got {contact_friction})")
        if not (np.isfinite(contact_velocity) and contact_velocity > 0):
            raise ModelError(f"contact_velocity must be > 0 (got {contact_velocity})")
        n = inner.n
        self.coulomb = np.array(inner.robot.coulomb_friction, dtype=float) if coulomb else np.zeros(n)
        self.v_c = float(velocity)
        self.mu = float(contact_friction)
        self.v_eps = float(contact_velocity)
        self.tau = np.zeros(n)
        #: μ̂ λ_d J_xᵀ t̂ of the last update (zero in free motion)
        self.contact_torque = np.zeros(n)
        parts = (["coulomb"] if coulomb else []) + (["contact"] if self.mu > 0 else [])
        self.name = f"{inner.name}+{'_'.join(parts) or 'no'}_compensation"

    def coulomb_torque(self, v: np.ndarray) -> np.ndarray:
        """F_c tanh(v / v_c)."""
        return self.coulomb * np.tanh(np.asarray(v, dtype=float) / self.v_c)

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """The compensated friction at velocity v for the force estimator: F_c tanh(v / v_c) plus the contact
        term of the last update."""
        return self.coulomb_torque(v) + self.contact_torque

    def _contact(self, q: np.ndarray, qdot_r: np.ndarray) -> np.ndarray:
        inner = self.inner
        if self.mu == 0.0 or inner.m == 0 or inner.constraint is None:
            return np.zeros(inner.n)
        robot = inner.robot
        x = robot.contact_point(q)
        Jx = robot.contact_jacobian(q)
        G = inner.constraint.surface.gradient(x)
        return self.mu * float(np.sum(inner.lambda_d)) * (Jx.T @ tangent_direction(G, Jx @ qdot_r, self.v_eps))

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        inner = self.inner
        tau = inner.update(t, q_measured, force_measured)
        self.contact_torque = self._contact(np.asarray(q_measured, dtype=float), inner.qdot_r)
        tau = tau + self.coulomb_torque(inner.qdot_r) + self.contact_torque
        self.tau = tau
        return tau

    def signals(self) -> dict[str, np.ndarray]:
        out = super().signals()
        out["tau"] = self.tau
        return out


#: the name of :class:`FrictionCompensation` with the Coulomb term only
CoulombCompensation = FrictionCompensation
