"""Extension beyond the paper: the paper's controller with its robot model learned online.

**Not part of the paper.** Gudiño-Lau & Arteaga close by saying the approach "should be modified
to take into account inaccuracies in the robot model"; this module is one such modification. The
paper's controller (:class:`~forcectl.control.hybrid_observer.HybridObserverController`) runs
unchanged inside it: the observer (25)–(26), q̇_r (9), q̈̂_r (19) and the law (22) are the same
code. What changes is where the model terms of (22) come from.

Linear parametrisation
----------------------
The model terms of (22) are linear in a parameter vector θ::

    H(q) q̈̂_r + C(q, q̇_r) q̇_r + g(q) + D q̇_r + F_c tanh(q̇_r / v_c) = Y(q, q̇_r, q̈̂_r) θ

with, per joint i, the ten inertial parameters of body i in its joint frame (Pinocchio's order
m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz, inertia about the joint origin) from
Pinocchio's joint-torque regressor (``computeJointTorqueRegressor``), then the armature J_m,i
(column q̈̂_r,i), the viscous coefficient D_i (column q̇_r,i) and the Coulomb level F_c,i (column
tanh(q̇_r,i / v_c), smooth so that the law stays continuous; ``AdaptationGains.coulomb_on`` can
put q̇_d there instead). θ̂(0) is the controller's own model
(its inertias, armature and viscous friction) with no Coulomb friction — the paper's model — so
with adaptation off this controller *is* the paper's.

Update law (certainty equivalence with the observer's signals)
--------------------------------------------------------------
The sliding variable of the paper is s = q̇ − q̇_r; q̇ is not measured, so its estimate
ŝ = q̇_o − q̇_r (q̇_o of (16)) is used, and the gradient law of Slotine & Li becomes::

    θ̂_{k+1} = Π( θ̂_k − T Γ Yᵀ(q_k, q̇_r,k, q̈̂_r,k) D_δ(Q ŝ_k) )

with Q ŝ the part of ŝ along the surface (in contact) and D_δ(e) = e·max(‖e‖ − δ, 0)/‖e‖ a
continuous dead zone (:func:`dead_zone`; δ by default the encoder-quantisation bound k_d‖ρ/2‖,
:func:`quantisation_dead_zone`, so noise of no systematic sign is not integrated into θ̂).
Π projects onto a convex, physically consistent set: for each body its pseudo-inertia matrix
J(θ_i) = [[½tr(I)1 − I, h], [hᵀ, m]] has its eigenvalues clipped into [e_lo, e_hi] (J ≻ 0 is
exactly physical consistency: positive mass, positive-definite inertia obeying the triangle
inequalities — Wensing, Kim & Slotine 2018), so masses and inertias stay positive and bounded;
armature, viscous and Coulomb coefficients are clipped into boxes. Γ is block-diagonal: for the
inertial parameters Γ_i = γ_inertial (PᵀP)⁻¹ where J = Pθ_i, so the eigenvalue clip — the
Frobenius projection in J — is the projection in the Γ⁻¹-weighted norm, the one the Lyapunov
argument needs (a projection in that norm never increases θ̃ᵀΓ⁻¹θ̃); the friction boxes are
projected coordinate-wise, which for a diagonal block is the same property.

Stability argument relied on
----------------------------
With the true velocity (ŝ = s) this is the adaptive orthogonalisation-principle controller:
V = ½sᵀHs + ½θ̃ᵀΓ⁻¹θ̃ + ½ΔFᵀξΔF gives V̇ ≤ −sᵀ(K_R + D)s in free directions (Slotine & Li,
"On the adaptive control of robot manipulators", IJRR 1987; for the constrained case
Parra-Vega & Arimoto, "A passivity-based adaptive sliding mode position-force control for robot
manipulators", Int. J. Adapt. Control Signal Process. 1996). Here ŝ = s − r with r = q̇ − q̇_o the
observer's error (18), so the cross term −θ̃ᵀYᵀr enters V̇; with projection θ̃ is bounded and
this term is a bounded perturbation of the paper's Theorem 3.1 analysis, which then gives only
*practical* (bounded-error) stability in a region. No proof of convergence of the combination is
claimed: the benefit is measured (see ``benchmarks/extensions_study.py`` and the README).

The correction in contact
-------------------------
The learnt model adds Δτ = Y(θ̂ − θ₀) to the paper's torque. In contact (J_φq̇ = 0) a torque
acts on the motion only through wᵀΔτ for tangent w (J_φw = 0), and on the force through
J_φH⁻¹Δτ (λ = (J_φH⁻¹J_φᵀ)⁻¹(J_φH⁻¹(…) + …) of the constrained dynamics). θ̂ is identified
from Qŝ, the motion along the surface, only: nothing checks what its λ-component does, and
it is where the estimate is worst — the joint Coulomb levels absorb the wall's friction, which
scales with λ and switches with the tangential velocity, so their λ-component is a force
disturbance switching at every reversal, faster than the force integral follows. So with
``force_component: removed`` the applied correction is

    P Δτ,   P = I − J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹

(H of θ̂): J_φH⁻¹PΔτ = 0, so on a rigid contact the correction does not change λ (the torque's
λ-component is the paper's τ(θ₀)'s), and wᵀPΔτ = wᵀΔτ for every tangent w, so the motion gets
all of it — in particular (Qŝ)ᵀPYθ̃ = (Qŝ)ᵀYθ̃, the term the update law cancels. It adds one
cross term to V̇, −(J_φs)ᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹Yθ̃ with J_φs = βΔp − ξΔF the force loop's state,
bounded like the others. In free motion all of Δτ is applied.

What this costs on a robot whose joint friction acts strongly on λ (the UR5 on a table): the
plant's friction has a λ-component too, and P keeps the compensation's out of τ. So when the
compensated joints reverse cleanly at a corner, that friction's λ-component switches faster than
the force integral follows (docs/extensions.md, "The corners of the UR5").
``force_component: inertial_removed`` (the default) projects the rigid-body part only and
applies the joint friction in full, which is right when the friction estimate is right. Two more
defaults make it right enough: a contact-friction coefficient μ̂ (``gamma_contact``, column
λ_d J_xᵀt̂, its torque projected with P), so that the surface's friction does not land in the
joints' Coulomb levels and give them a wrong λ-component; and inertial gains relative to each
body's size (``inertial_gain: relative``), so that the light wrist links are not adapted many
times faster than the upper arm (an adapted wrist link made a stuck wrist joint slide against its
friction). Measured: the UR5's force error 0.302 N against the paper's 0.310 N, the A465's 0.668
against 0.693 N, with 12–17× smaller position errors (docs/extensions.md, "Closing the gap on the
UR5"; the margins are thin).

Excitation
----------
Parameters converge to the true ones only in directions the motion excites (persistent
excitation of Y). A circle on a wall excites gravity (m c) and the joints' viscous and Coulomb
terms well, the inertias weakly; the tracking error falls either way, because what matters for
it is Yθ̃ along the path, not θ̃ itself.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.inertia import N_INERTIAL, from_pseudo_inertia, pseudo_inertia, pseudo_inertia_map
from forcectl.model.robot import RobotModel
from forcectl.control.hybrid_observer import HybridObserverController
from forcectl.control.wrapper import ControllerWrapper

__all__ = ["adaptation_gains", "dead_zone", "quantisation_dead_zone", "AdaptationGains", "ParameterModel", "AdaptiveHybridObserverController", "pseudo_inertia",
           "from_pseudo_inertia"]

N_JOINT = 3  # per joint: armature, viscous, Coulomb
@dataclass
class AdaptationGains:
    """Adaptation gains and projection bounds of :class:`AdaptiveHybridObserverController`.

    Parameters
    ----------
    gamma_inertial
        γ of Γ_i = γ s_i (PᵀP)⁻¹ for each body's ten inertial parameters (units of J per N·m·s·…;
        0 freezes the inertial parameters); s_i is set by ``inertial_gain``.
    inertial_gain
        ``"relative"`` (default): s_i = λ_max(J₀,i) / max_j λ_max(J₀,j), each body's gain in proportion
        to the size of its nominal pseudo-inertia, so that a light body (a wrist link) is not adapted
        many times faster, relative to its own size, than the heaviest one; ``"uniform"``: s_i = 1
        (the gain before this option existed). Either way Γ_i is a positive multiple of (PᵀP)⁻¹, so
        the eigenvalue clip stays the projection in the Γ⁻¹-weighted norm.
    gamma_armature, gamma_viscous, gamma_coulomb
        Diagonal Γ entries of the armature (kg·m²), viscous (N·m·s/rad) and Coulomb (N·m)
        coefficients (0 freezes them).
    coulomb_velocity
        v_c (rad/s) of the Coulomb column tanh(q̇_c / v_c).
    inertial_bounds
        (r_lo, r_hi): each body's pseudo-inertia eigenvalues are kept in
        [r_lo·λ_min(J₀), r_hi·λ_max(J₀)] of its initial J₀. Default (½, 2): a factor-2 trust region
        around the nominal model. The observer (26) runs on Ĥ⁻¹ and condition (44),
        k_d λ_min(H) > λ_max(K_R), holds for the nominal model with a margin of about 2 on the UR5,
        so an estimate far lighter than the nominal can break it (measured: (0.1, 4) lets the
        UR5 with coarse sensors diverge).
    armature_max, viscous_max, coulomb_max
        Upper bounds of the boxes [0, max] (per joint, scalar broadcasts).
    subspace
        ``"tangential"`` (default): adapt on Qŝ, the part of ŝ in the directions of motion along
        the surface; ``"full"``: on ŝ itself. In contact the normal part of ŝ is
        J⁺(J_φq̇_o − ξΔF + βΔp): the observer's noise in the direction the plant cannot move and
        the force integral, which under model error holds a steady value by design; adapting on
        it makes the parameters explain a force-loop state instead of a motion error.
    in_free_motion
        Adapt also in free motion (m = 0). Off by default: in the test bed's approach the tool
        is pressed onto the wall *before* the switch to force control, and the free-motion law's
        position error held there by the wall would be learnt as friction (measured: Coulomb
        estimates 3–9× their true value, force error 20× the paper's).
    coulomb_on
        The velocity q̇_c of the Coulomb column: ``"reference"`` (default) q̇_r, the velocity the
        law tracks; ``"desired"`` q̇_d, a friction feed-forward on the desired velocity (as in
        Sadegh & Horowitz's desired compensation), smooth but blind to the tracking error —
        measured on ``a465-testbed``: RMS q̃ 2.1e-3 rad with q̇_d against 5.7e-4 with q̇_r.
    force_component
        What of the correction Δτ = Y(θ̂ − θ₀) — the torque the learnt model adds to the paper's —
        is applied in contact: ``"removed"``: its component that would change λ is
        removed, Δτ ← (I − J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹)Δτ, which leaves the motion along the
        surface unchanged (module docstring, "The correction in contact"); ``"friction_removed"``
        only the friction part of Δτ is so projected; ``"inertial_removed"`` only the rigid-body
        part (inertial parameters and armature), the friction part (D̂ − D₀)q̇_r + F̂_c tanh(q̇_r/v_c)
        applied in full, λ-component included (the default; docs/extensions.md, "The corners of the UR5");
        ``"kept"`` all of Δτ is applied. The contact-friction term (``gamma_contact``) is projected in
        every mode but ``"kept"``.
    dead_zone
        δ (rad/s) of the continuous dead zone on the adaptation signal: Qŝ ← Qŝ·max(‖Qŝ‖ − δ, 0)/‖Qŝ‖,
        so θ̂ stops moving while ‖Qŝ‖ ≤ δ (0: none). :func:`adaptation_gains` resolves the
        scenario's ``dead_zone: null`` to the bound of the velocity-estimate error that the
        encoder quantisation alone produces, δ = k_d‖ρ/2‖ (:func:`quantisation_dead_zone`).
    gamma_contact
        Γ of the contact-friction coefficient μ̂ (0: no contact-friction term). In contact the law adds
        μ̂ λ_d J_xᵀ t̂, t̂ = v_t / √(‖v_t‖² + v_ε²) with v_t the tangential part of J_x q̇_r (the
        column of the surface's Coulomb friction −μλ v_t/‖v_t‖ on the robot, with λ_d for λ), with its
        λ-component removed by P, and adapts μ̂ by the same law as θ̂. Without it the joints'
        Coulomb levels absorb the surface's friction (a joint term that cannot scale with λ nor
        follow the sliding direction) and their λ-component is wrong (docs/extensions.md).
    contact_velocity
        v_ε (m/s) of t̂.
    contact_max
        Upper bound of μ̂ (the box [0, contact_max]).
    """

    gamma_inertial: float = 4.0
    gamma_armature: float = 0.5
    gamma_viscous: float = 20.0
    gamma_coulomb: float = 100.0
    coulomb_velocity: float = 0.05
    inertial_bounds: tuple[float, float] = (0.5, 2.0)
    armature_max: float | np.ndarray = 5.0
    viscous_max: float | np.ndarray = 50.0
    coulomb_max: float | np.ndarray = 20.0
    subspace: str = "tangential"
    in_free_motion: bool = False
    coulomb_on: str = "reference"
    force_component: str = "inertial_removed"
    dead_zone: float = 0.0
    inertial_gain: str = "relative"
    gamma_contact: float = 0.2
    contact_velocity: float = 1e-3
    contact_max: float = 1.0

    @property
    def learns_model(self) -> bool:
        """Some part of θ̂ (inertial parameters, armature, viscous or Coulomb friction) adapts."""
        return any(g > 0 for g in (self.gamma_inertial, self.gamma_armature, self.gamma_viscous, self.gamma_coulomb))

    @property
    def enabled(self) -> bool:
        """θ̂ or the contact-friction coefficient μ̂ adapts."""
        return self.learns_model or self.gamma_contact > 0


def quantisation_dead_zone(k_d: float, resolution: Any, n: int) -> float:
    """δ = k_d ‖ρ/2‖₂: the largest ‖q̇_o error‖ that encoder quantisation (steps ρ per joint) causes through
    the observer's k_d z term of (16), q̇_o = v_o + k_d z, when |z_i| is off by at most ρ_i/2."""
    rho = np.broadcast_to(np.asarray(resolution, dtype=float), (n,))
    return float(k_d * np.linalg.norm(0.5 * rho))


def dead_zone(s: np.ndarray, delta: float) -> np.ndarray:
    """The continuous dead zone D_δ(s) = s·max(‖s‖ − δ, 0)/‖s‖: zero inside the ball ‖s‖ ≤ δ, outside it
    s shortened by δ along its own direction (continuous in s, so θ̂ does not chatter at the boundary)."""
    ns = float(np.sqrt(s.dot(s)))
    return s * (max(ns - delta, 0.0) / ns) if ns > delta else np.zeros_like(s)


def adaptation_gains(spec: Any, default_dead_zone: float = 0.0) -> AdaptationGains:
    """:class:`AdaptationGains` of a scenario's ``controller.adaptation`` section.

    ``default_dead_zone`` is used when the section's ``dead_zone`` is null (the scenario's encoder-quantisation
    bound, :func:`quantisation_dead_zone`, supplied by the caller that knows the sensors)."""
    dz = spec.dead_zone
    return AdaptationGains(dead_zone=float(default_dead_zone if dz is None else dz),
                           gamma_inertial=spec.gamma_inertial, gamma_armature=spec.gamma_armature,
                           gamma_viscous=spec.gamma_viscous, gamma_coulomb=spec.gamma_coulomb,
                           coulomb_velocity=spec.coulomb_velocity, inertial_bounds=tuple(spec.inertial_bounds),
                           armature_max=spec.armature_max, viscous_max=spec.viscous_max,
                           coulomb_max=spec.coulomb_max, subspace=spec.subspace, in_free_motion=spec.in_free_motion,
                           coulomb_on=spec.coulomb_on, force_component=spec.force_component,
                           inertial_gain=spec.inertial_gain, gamma_contact=spec.gamma_contact,
                           contact_velocity=spec.contact_velocity, contact_max=spec.contact_max)


class ParameterModel:
    """θ of a robot model, its regressor Y, its gain Γ and its projection Π (one job: the parameters).

    Parameters
    ----------
    robot
        The model whose parameters are estimated; its inertias and armature are *written* by
        :meth:`write` (it must be the controller's own model, never the plant's).
    gains
        :class:`AdaptationGains`.
    coulomb0
        θ̂(0)'s Coulomb levels (default 0, the paper's model; ``controller.coulomb_compensation``:
        the controller model's own F_c, e.g. an identified one).
    """

    def __init__(self, robot: RobotModel, gains: AdaptationGains, coulomb0: np.ndarray | None = None) -> None:
        m = robot.model
        self.robot = robot
        self.n = n = robot.n
        if m.njoints - 1 != n or m.nq != n:
            raise ModelError("the adaptive controller needs one 1-DOF joint per body (nq = nv = n)")
        self._model = m
        self._data = m.createData()
        self.gains = gains
        inertial = np.stack([m.inertias[i].toDynamicParameters() for i in range(1, m.njoints)])
        fc0 = np.zeros(n) if coulomb0 is None else np.broadcast_to(np.asarray(coulomb0, dtype=float), (n,)).copy()
        if not (np.all(np.isfinite(fc0)) and np.all(fc0 >= 0)):
            raise ModelError(f"the initial Coulomb estimate must be finite and >= 0 (got {fc0.tolist()})")
        self.theta0 = self._pack(inertial, np.array(m.armature, dtype=float), np.array(robot.damping, dtype=float),
                                 fc0)
        self.theta = self.theta0.copy()
        # Γ: block (PᵀP)⁻¹ for the inertial part, diagonal for the joint part
        J0 = pseudo_inertia(inertial)
        ev = np.linalg.eigvalsh(J0)
        if np.any(ev <= 0):
            bad = int(np.argmax(ev[:, 0] <= 0))
            raise ModelError(f"body {m.names[bad + 1]!r} of the controller's model is not physically consistent "
                             f"(pseudo-inertia eigenvalue {ev[bad, 0]:.3g} <= 0)")
        if gains.inertial_gain == "relative":
            #: s_i = λ_max(J₀,i) / max_j λ_max(J₀,j): each body's inertial gain relative to its nominal size
            self.body_scale = ev[:, -1] / ev[:, -1].max()
        elif gains.inertial_gain == "uniform":
            self.body_scale = np.ones(n)
        else:
            raise ModelError(f"inertial_gain must be relative or uniform, got {gains.inertial_gain!r}")
        P = pseudo_inertia_map()
        G_i = gains.gamma_inertial * np.linalg.inv(P.T @ P)
        self._G_inertial = self.body_scale[:, None, None] * G_i
        self._G_joint = np.array([gains.gamma_armature, gains.gamma_viscous, gains.gamma_coulomb])
        lo, hi = gains.inertial_bounds
        if not (0 < lo < 1 < hi):
            raise ModelError(f"inertial_bounds must satisfy 0 < r_lo < 1 < r_hi, got {gains.inertial_bounds}")
        self.eig_lo = lo * ev[:, 0]
        self.eig_hi = hi * ev[:, -1]
        self.joint_max = np.stack([np.broadcast_to(np.asarray(v, float), (n,)) for v in
                                   (gains.armature_max, gains.viscous_max, gains.coulomb_max)], axis=1)
        if np.any(self.joint_max < 0):
            raise ModelError("armature_max, viscous_max and coulomb_max must be >= 0")
        self.v_c = float(gains.coulomb_velocity)
        if not self.v_c > 0:
            raise ModelError(f"coulomb_velocity must be > 0, got {self.v_c}")
        self.names = self._names()
        #: the leading entries of θ that are rigid-body ones (inertial parameters, armature): the part
        #: of Yθ that the inner law evaluates through H, C, g
        self.n_rigid = (N_INERTIAL + 1) * n
        if not (np.isfinite(gains.dead_zone) and gains.dead_zone >= 0):
            raise ModelError(f"dead_zone must be >= 0, got {gains.dead_zone}")
        if gains.force_component not in ("removed", "friction_removed", "inertial_removed", "kept"):
            raise ModelError(f"force_component must be removed, friction_removed, inertial_removed or kept, "
                             f"got {gains.force_component!r}")
        for name in ("gamma_contact", "contact_max"):
            v = getattr(gains, name)
            if not (np.isfinite(v) and v >= 0):
                raise ModelError(f"{name} must be >= 0, got {v}")
        if not (np.isfinite(gains.contact_velocity) and gains.contact_velocity > 0):
            raise ModelError(f"contact_velocity must be > 0, got {gains.contact_velocity}")

    # ------------------------------------------------------------------ layout
    def _pack(self, inertial: np.ndarray, armature: np.ndarray, viscous: np.ndarray, coulomb: np.ndarray) -> np.ndarray:
        return np.concatenate([inertial.reshape(-1), armature, viscous, coulomb])

    def split(self, theta: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """θ as ``inertial`` (n × 10), ``armature``, ``viscous``, ``coulomb`` (n each)."""
        th = self.theta if theta is None else theta
        n = self.n
        k = N_INERTIAL * n
        return {"inertial": th[:k].reshape(n, N_INERTIAL), "armature": th[k:k + n], "viscous": th[k + n:k + 2 * n],
                "coulomb": th[k + 2 * n:k + 3 * n]}

    def _names(self) -> list[str]:
        kinds = ["m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz"]
        names = [f"{k}_{i + 1}" for i in range(self.n) for k in kinds]
        for kind in ("armature", "viscous", "coulomb"):
            names += [f"{kind}_{i + 1}" for i in range(self.n)]
        return names

    @staticmethod
    def true_parameters(robot: RobotModel) -> np.ndarray:
        """θ of a model with its own Coulomb friction (the plant's ``coulomb_friction``), for comparison."""
        m = robot.model
        inertial = np.stack([m.inertias[i].toDynamicParameters() for i in range(1, m.njoints)])
        return np.concatenate([inertial.reshape(-1), np.array(m.armature, float), np.array(robot.damping, float),
                               np.array(robot.coulomb_friction, float)])

    # ------------------------------------------------------------------ Y θ
    def regressor(self, q: np.ndarray, qdot_r: np.ndarray, qddot_r: np.ndarray,
                  qdot_c: np.ndarray | None = None) -> np.ndarray:
        """Y(q, q̇_r, q̈̂_r) (n × 13n): Yθ = H q̈̂_r + C(q, q̇_r) q̇_r + g + D q̇_r + F_c tanh(q̇_c / v_c).

        ``qdot_c`` is the velocity of the Coulomb column (default q̇_r; the controller passes q̇_d).
        """
        Yi = pin.computeJointTorqueRegressor(self._model, self._data, q, qdot_r, qddot_r)
        qc = qdot_r if qdot_c is None else qdot_c
        return np.hstack([Yi, np.diag(qddot_r), np.diag(qdot_r), np.diag(np.tanh(qc / self.v_c))])

    def friction_torque(self, qdot_r: np.ndarray, qdot_c: np.ndarray | None = None,
                        theta: np.ndarray | None = None) -> np.ndarray:
        """The joint part of Yθ beyond what the model's RNEA gives: D q̇_r + F_c tanh(q̇_c / v_c)."""
        p = self.split(theta)
        qc = qdot_r if qdot_c is None else qdot_c
        return p["viscous"] * qdot_r + p["coulomb"] * np.tanh(qc / self.v_c)

    def contact_column(self, q: np.ndarray, qdot_r: np.ndarray, surface: Any, frame_id: int,
                       normal_force: float) -> np.ndarray:
        """The joint-torque column of μ̂: λ J_xᵀ t̂, t̂ = v_t / √(‖v_t‖² + v_ε²), v_t = (I − Gᵀ(GGᵀ)⁻¹G) J_x q̇_r.

        μ̂ times it cancels the surface's Coulomb friction J_xᵀf_t, f_t = −μλ v_t/‖v_t‖, when μ̂ = μ and
        the sliding follows q̇_r (the regularisation v_ε keeps it continuous at a stop)."""
        m, d = self._model, self._data
        Jx = pin.computeFrameJacobian(m, d, q, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        x = pin.updateFramePlacement(m, d, frame_id).translation
        G = np.atleast_2d(surface.gradient(x))
        v = Jx @ qdot_r
        vt = v - G.T @ np.linalg.solve(G @ G.T, G @ v)
        t_hat = vt / np.sqrt(vt.dot(vt) + self.gains.contact_velocity ** 2)
        return normal_force * (Jx.T @ t_hat)

    # ------------------------------------------------------------------ update
    def step(self, Y: np.ndarray, s_hat: np.ndarray, T: float) -> bool:
        """θ ← Π(θ − TΓYᵀŝ); returns True when θ changed (then call :meth:`write`)."""
        if not self.gains.learns_model:
            return False
        grad = Y.T @ s_hat  # Yᵀŝ
        n = self.n
        k = N_INERTIAL * n
        th = self.theta.copy()
        gi = grad[:k].reshape(n, N_INERTIAL)
        th[:k] -= T * np.einsum("nij,nj->ni", self._G_inertial, gi).reshape(-1)
        gj = grad[k:].reshape(N_JOINT, n).T  # n × (armature, viscous, Coulomb)
        th[k:] -= T * (self._G_joint * gj).T.reshape(-1)
        self.theta = self.project(th)
        return True

    def project(self, theta: np.ndarray) -> np.ndarray:
        """Π: pseudo-inertia eigenvalues into [e_lo, e_hi] per body, friction coefficients into their boxes."""
        th = np.array(theta, dtype=float)
        n = self.n
        k = N_INERTIAL * n
        inertial = th[:k].reshape(n, N_INERTIAL)
        J = pseudo_inertia(inertial)
        w, V = np.linalg.eigh(J)
        wc = np.clip(w, self.eig_lo[:, None], self.eig_hi[:, None])
        out = np.nonzero(np.any(wc != w, axis=1))[0]
        if out.size:
            Jc = np.einsum("nij,nj,nkj->nik", V[out], wc[out], V[out])
            inertial[out] = from_pseudo_inertia(Jc)
            th[:k] = inertial.reshape(-1)
        jp = th[k:].reshape(N_JOINT, n)
        th[k:] = np.clip(jp, 0.0, self.joint_max.T).reshape(-1)
        return th

    def within_bounds(self, theta: np.ndarray | None = None, tol: float = 1e-9) -> bool:
        """Whether θ is in the projection's set (eigenvalues and boxes, with a relative tolerance)."""
        p = self.split(theta)
        w = np.linalg.eigvalsh(pseudo_inertia(p["inertial"]))
        ok = np.all(w >= self.eig_lo[:, None] * (1 - tol)) and np.all(w <= self.eig_hi[:, None] * (1 + tol))
        jp = np.stack([p["armature"], p["viscous"], p["coulomb"]], axis=1)
        return bool(ok and np.all(jp >= -tol) and np.all(jp <= self.joint_max * (1 + tol)))

    def force_free(self, q: np.ndarray, J: np.ndarray, dtau: np.ndarray) -> np.ndarray:
        """(I − J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹) Δτ with the current model's H(q): the part of Δτ that leaves
        λ of the rigidly constrained dynamics unchanged; its effect on the motion is Δτ's."""
        return self.force_free_map(q, J)(dtau)

    def force_free_map(self, q: np.ndarray, J: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The map Δτ ↦ :meth:`force_free` (q, J, Δτ), with H⁻¹(q) computed once for every Δτ it is applied to."""
        Minv = pin.computeMinverse(self._model, self._data, q)
        HJ = Minv @ J.T  # H⁻¹J_φᵀ (n × m)
        A = J @ HJ

        def project(dtau: np.ndarray) -> np.ndarray:
            return dtau - J.T @ np.linalg.solve(A, HJ.T @ dtau)

        return project

    def write(self) -> None:
        """Write the inertial parameters and the armature of θ into the robot model (H, C, g follow)."""
        m = self._model
        p = self.split()
        for i in range(self.n):
            m.inertias[i + 1] = pin.Inertia.FromDynamicParameters(p["inertial"][i])
        m.armature[:] = p["armature"]


class AdaptiveHybridObserverController(ControllerWrapper):
    """The paper's controller with the model terms of (22) and (26) from an online estimate θ̂.

    τ_k = τ_paper(θ̂_k) + (D̂ − D₀) q̇_r + F̂_c tanh(q̇_r / v_c), where τ_paper(θ̂) is the paper's
    controller evaluated on a model whose inertias and armature are θ̂'s (so its H, C, g in (22)
    and its H⁻¹ in (26) are the estimate's) and D₀ is the viscous friction it was built with.
    Then θ̂ is updated by the projected gradient law of the module docstring.

    Parameters
    ----------
    inner
        The paper's controller on the controller's own model (which this object owns from now on:
        its inertias and armature are overwritten with θ̂, and
        :meth:`~forcectl.control.hybrid_observer.HybridObserverController.model_changed` tells
        its compiled kernel, when it has one).
    gains
        :class:`AdaptationGains`.
    coulomb0
        θ̂(0)'s Coulomb levels (:class:`ParameterModel`); default 0.

    Notes
    -----
    Everything :class:`HybridObserverController` exposes (``q_hat``, ``z``, ``qdot_o``, ``qdot_r``,
    ``qddot_r_hat``, ``delta_F``, ``tau``, ``state``, ``switch``, ``lyapunov``, ``stability_hint``)
    is available here; ``theta`` is the current estimate and ``parameter_names`` its names.
    """

    name = "hybrid_observer_adaptive"
    _own = ("params", "_D0", "tau", "mu_hat", "compiled_update", "_kargs")

    def __init__(self, inner: HybridObserverController, gains: AdaptationGains,
                 coulomb0: np.ndarray | None = None) -> None:
        super().__init__(inner)
        self.params = ParameterModel(inner.robot, gains, coulomb0)
        self._D0 = np.array(inner.robot.damping, dtype=float)
        self.tau = np.zeros(inner.n)
        #: the contact-friction coefficient μ̂ (``gamma_contact``); 0 until adapted
        self.mu_hat = 0.0
        from forcectl import kernels as _compiled

        #: run the part of :meth:`update` after the inner law in compiled code
        #: (:func:`forcectl.kernels.adaptive_update`; m ≤ 1, a chain the inner kernel packs); set False for
        #: the NumPy path (the reference it is tested against)
        self.compiled_update = _compiled.available() and getattr(inner, "_kC", None) is not None
        self._kargs: tuple | None = None  # the constant arrays of the kernel (built at the first compiled update)

    @property
    def theta(self) -> np.ndarray:
        return self.params.theta

    @property
    def parameter_names(self) -> list[str]:
        return self.params.names

    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """One sample: τ from the paper's law on θ̂_k, then θ̂_{k+1} = Π(θ̂_k − TΓYᵀ D_δ(Q(q̇_o − q̇_r)))."""
        inner = self.inner
        tau = inner.update(t, q_measured, force_measured)
        if self.compiled_update and inner.m <= 1:
            return self._update_compiled(t, q_measured, tau)
        qdot_r = inner.qdot_r
        p = self.params
        g = p.gains
        qdot_c = inner.joint_reference(t)[1] if g.coulomb_on == "desired" else qdot_r
        friction = p.friction_torque(qdot_r, qdot_c) - self._D0 * qdot_r
        adapting = g.enabled and (inner.m > 0 or g.in_free_motion)
        Y = p.regressor(q_measured, qdot_r, inner.qddot_r_hat, qdot_c) if adapting or inner.m > 0 else None
        # P of this sample (the J_φ(q_k) the inner law used), built once for every torque it projects
        force_free = p.force_free_map(q_measured, inner.J_phi) if inner.m > 0 and g.force_component != "kept" else None
        if force_free is not None:
            if g.force_component in ("removed", "inertial_removed"):
                # Δτ = Y(θ̂ − θ₀) of all of θ, or of its rigid-body part only: the inner τ holds that part
                k = p.n_rigid if g.force_component == "inertial_removed" else len(p.theta)
                dtau = Y[:, :k] @ (p.theta[:k] - p.theta0[:k])
                friction = friction - (dtau - force_free(dtau))
            else:
                friction = force_free(friction)
        y_mu = None
        if inner.m > 0 and (g.gamma_contact > 0 or self.mu_hat != 0.0):
            y_mu = p.contact_column(q_measured, qdot_r, inner.constraint.surface, inner.robot.frame_id,
                                    float(np.sum(inner.lambda_d)))
            c_mu = self.mu_hat * y_mu
            if force_free is not None and self.mu_hat != 0.0:
                c_mu = force_free(c_mu)
            friction = friction + c_mu
        if np.any(friction):  # exactly the paper's τ while θ̂ = θ₀ and μ̂ = 0 (then Δτ = 0)
            tau = tau + friction
        self.tau = tau
        if adapting:
            s_hat = inner.qdot_o - qdot_r
            if inner.m > 0 and g.subspace == "tangential":
                J = inner.J_phi
                s_hat = s_hat - J.T @ np.linalg.solve(J @ J.T, J @ s_hat)  # Q ŝ
            if g.dead_zone > 0:  # no adaptation on what the encoder quantisation alone can explain
                s_hat = dead_zone(s_hat, g.dead_zone)
            if y_mu is not None and g.gamma_contact > 0:  # μ̂ ← Π(μ̂ − T γ_μ (λ J_xᵀt̂)ᵀ D_δ(Qŝ))
                self.mu_hat = float(np.clip(self.mu_hat - self.T * g.gamma_contact * y_mu.dot(s_hat), 0.0,
                                            g.contact_max))
            if p.step(Y, s_hat, self.T):
                p.write()
                inner.model_changed()
        return tau

    def _update_compiled(self, t: float, q: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The rest of :meth:`update` after the inner law ``tau`` in one kernel call
        (:func:`forcectl.kernels.adaptive_update`), the same operations in NumPy's order (for n ≤ 3 joints the
        same numbers bit for bit, otherwise to round-off: ``tests/test_compiled_adaptive.py``). Pinocchio's
        regressor, H⁻¹(q), J_x and x, NumPy's tanh and the surface's gradient are evaluated here; the new
        θ̂ is written into the Pinocchio model here and, by the kernel, into the inner kernel's packed chain."""
        from forcectl import kernels as _compiled

        inner = self.inner
        p = self.params
        g = p.gains
        n = p.n
        ka = self._kargs
        if ka is None:
            P = _compiled.adaptive_params(self.T, g.dead_zone, g.gamma_contact, g.contact_max, g.contact_velocity,
                                          g.force_component, g.subspace == "tangential", g.learns_model, p.n_rigid,
                                          p.theta0, p._G_inertial, p._G_joint, self._D0, p.eig_lo, p.eig_hi,
                                          p.joint_max)
            ka = self._kargs = (P, np.zeros((n, N_INERTIAL * n)), np.zeros((n, n)), np.zeros((6, n)), np.zeros(3),
                                np.zeros(n), p._model.inertias, g.enabled, g.learns_model, g.coulomb_on == "desired",
                                g.force_component != "kept", g.gamma_contact > 0, _compiled.adaptive_update)
        P, Y0, M0, J60, G0, z0, inertias, enabled, learns, desired, projects, gc_on, kernel = ka
        m = inner.m
        qdot_r = inner.qdot_r
        qddot_r = inner.qddot_r_hat
        qdot_c = inner.joint_reference(t)[1] if desired else qdot_r
        thc = np.tanh(qdot_c / p.v_c)
        adapting = enabled and (m > 0 or g.in_free_motion)
        model, data = p._model, p._data
        Yi = pin.computeJointTorqueRegressor(model, data, q, qdot_r, qddot_r) if adapting or m > 0 else Y0
        Minv = pin.computeMinverse(model, data, q) if m > 0 and projects else M0
        contact = m > 0 and (gc_on or self.mu_hat != 0.0)
        J6, G, lam = J60, G0, 0.0
        if contact:
            fid = inner.robot.frame_id
            J6 = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            x = pin.updateFramePlacement(model, data, fid).translation
            G = np.atleast_2d(inner.constraint.surface.gradient(x))[0]
            lam = float(inner.lambda_d[0])  # np.sum of the one λ_d (m = 1)
        J = inner.J_phi[0] if m > 0 else z0
        stepped = adapting and learns
        th = p.theta
        thn = np.empty(th.shape[0]) if stepped else th
        out = np.empty(n)
        self.mu_hat = float(kernel(tau, Yi, Minv, J6, G, thc, qdot_r, qddot_r, inner.qdot_o, J, lam, m, adapting, contact,
                                   self.mu_hat, P, th, thn, inner._kC, out))
        self.tau = out
        if stepped:  # θ̂ into the controller's model (ParameterModel.write); the kernel refreshed inner's chain
            p.theta = thn
            fdp = pin.Inertia.FromDynamicParameters
            for i in range(n):
                inertias[i + 1] = fdp(thn[N_INERTIAL * i:N_INERTIAL * (i + 1)])
            k = N_INERTIAL * n
            model.armature = thn[k:k + n]
        return out

    def signals(self) -> dict[str, np.ndarray]:
        out = super().signals()
        out["tau"] = self.tau  # with the friction estimate added
        return out


#: the name this map had when it lived here (tests and older imports)
_pseudo_inertia_map = pseudo_inertia_map
