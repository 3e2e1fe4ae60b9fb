"""The paper's controller: hybrid force/position control with a nonlinear velocity observer.

Gudiño-Lau & Arteaga, "Force control with a velocity observer", eqs. (6)–(26), as corrected in
docs/method.md (§6 lists the corrections). Measured at each sample: q (encoders) and λ (normal force). Not measured: q̇.
State carried between samples: q̂, v_o, ΔF.

    z      = q − q̂                                                        (6)
    q̇̂      = v_o + (Λ + k_d I) z                                          (25)
    q̇_o    = q̇̂ − Λz = v_o + k_d z                                         (16)
    Δp     = φ(q) − p_d,  Δλ = λ − λ_d,  ΔF = ∫Δλ dt                       (7), (8), (11)
    a      = q̇_d − Λ(q̂ − q_d),   b = ṗ_d − βΔp + ξΔF
    q̇_r    = Q a + J⁺ b                                                    (9)
    q̈̂_r    = Q̇[q̇_o] a + J̇⁺[q̇_o] b + Q(q̈_d − Λ(q̇̂ − q̇_d))
             + J⁺(p̈_d − β(J_φ q̇_o − ṗ_d) + ξΔλ)                           (19)
    τ      = H q̈̂_r + C(q, q̇_r)q̇_r + D q̇_r + g − K_R(q̇_o − q̇_r) − J_φᵀ(λ_d − k_f ΔF)   (22)
    d/dt q̂   = q̇̂                                                          (25)
    d/dt v_o = q̈̂_r + k_d Λ z + H⁻¹J_φᵀ(Δλ + k_f ΔF)                      (26)

On a rigid surface p_d = ṗ_d = p̈_d = 0. With no constraint (m = 0) it is the free-motion
observer-based tracking controller (Q = I, no J⁺ or force terms).

Implementation notes (hot path): H q̈̂_r + C(q,q̇_r)q̇_r + g is one RNEA call; Q and Q̇ are never
formed: with e = b − J_φa,  q̇_r = a + J⁺e and
q̈̂_r = u + J̇⁺[q̇_o]e + J⁺(c − J_φu − J̇_φa), u = q̈_d − Λ(q̇̂ − q̇_d), c = −βJ_φq̇_o + ξΔλ,
which is (19) expanded with Q = I − J⁺J_φ and Q̇ = −(J̇⁺J_φ + J⁺J̇_φ). For m = 1, J_φ is a row j,
A = j·j a scalar, J⁺ = j/A and Ȧ = 2 j̇·j, so the update runs on n-vectors and scalars only; on a
flat surface ∇ψ is a constant and ψ affine, so nothing of the surface is evaluated per sample.
D q̇_r + K_R q̇_r is one product with the precomputed D + K_R. The Lyapunov function (37) uses
½sᵀHs = kinetic energy at velocity s (one Pinocchio call, armature included).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.hybrid_law import HybridGains, HybridLaw, _diag

__all__ = ["ObserverGains", "HybridObserverController"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

JointRef = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
ForceRef = Callable[[float], np.ndarray]


@dataclass
class ObserverGains:
    """Gains of the paper's controller (diagonal matrices as vectors).

    Parameters
    ----------
    Lambda
        Λ (n), observer and sliding-surface gain.
    K_R
        K_R (n), velocity-error gain of (22).
    k_d
        Observer gain k_d of (25)–(26).
    k_f
        Force-integral gain of (22), (26).
    xi
        ξ (m), force-error weight in q̇_r (9).
    beta
        β, constrained-position gain in q̇_r (9) (not given in the paper).
    """

    Lambda: np.ndarray | float = 20.0
    K_R: np.ndarray | float = 20.0
    k_d: float = 60.0
    k_f: float = 10.0
    xi: np.ndarray | float = 0.001
    beta: float = 10.0

    def resolved(self, n: int, m: int) -> "ObserverGains":
        if self.k_d <= 0 or self.k_f <= 0 or self.beta <= 0:
            raise ModelError("gains k_d, k_f and beta must be positive")
        return ObserverGains(
            Lambda=_diag(self.Lambda, n, "Lambda"),
            K_R=_diag(self.K_R, n, "K_R"),
            k_d=float(self.k_d),
            k_f=float(self.k_f),
            xi=_diag(self.xi, m, "xi") if m > 0 else np.zeros(0),
            beta=float(self.beta),
        )


class HybridObserverController:
    """The paper's observer-based hybrid force/position controller, at sample time T.

    Parameters
    ----------
    robot
        The controller's own robot model (may differ from the plant's).
    constraint
        The controller's constraint model, or ``None`` for free motion (m = 0).
    joint_reference
        Callable t ↦ (q_d, q̇_d, q̈_d).
    force_reference
        Callable t ↦ λ_d ∈ Rᵐ (ignored when m = 0).
    gains
        :class:`ObserverGains`.
    T
        Sample time (s); the observer and ΔF are integrated over T by explicit Euler.
    q_hat0, qdot_o0
        Initial estimate q̂(0) and initial velocity estimate q̇_o(0) (v_o(0) = q̇_o(0) − k_d z(0)
        is set at the first update, when z(0) is known).

    Notes
    -----
    After each :meth:`update` the quantities used at that sample are readable as attributes
    ``q_hat``, ``z``, ``qdot_hat``, ``qdot_o``, ``qdot_r``, ``qddot_r_hat``, ``delta_F``,
    ``delta_lambda``, ``tau`` (and through :meth:`signals`), and ``J_phi``; the state for the next
    sample is ``state``.
    """

    name = "hybrid_observer"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        gains: ObserverGains,
        T: float,
        q_hat0: np.ndarray,
        qdot_o0: np.ndarray | None = None,
    ) -> None:
        self.robot = robot
        self.n = robot.n
        self.T = float(T)
        self.joint_reference = joint_reference
        self.force_reference = force_reference
        self._set_constraint(constraint)
        self._D = robot.damping.copy()
        self.gains = gains.resolved(self.n, self.m)
        self._cache_gains()
        self._qhat = np.array(q_hat0, dtype=float)
        self._qdot_o0 = np.zeros(self.n) if qdot_o0 is None else np.array(qdot_o0, dtype=float)
        self._vo: np.ndarray | None = None
        self._dF = np.zeros(self.m)
        self._model, self._data, self._fid = robot.model, robot.data, robot.frame_id
        #: take the scalar-A branch of :meth:`update` when m = 1 (False: the general branch, for tests)
        self._fast_m1 = True
        from forcectl import kernels as _compiled

        #: the compiled m = 1 update of :mod:`forcectl.kernels` (None: the Pinocchio path); set
        #: ``compiled = False`` to force the Pinocchio path
        chain = _compiled.chain_params(robot)
        self._kC = chain.packed() if chain is not None else None  # the chain, one flat array
        self._kW = _compiled.workspace(self.n) if chain is not None else None  # preallocated, reused
        self._kstep, self._kinetic = _compiled.observer_step_m1, _compiled.kinetic_energies
        self._kstep0 = _compiled.observer_step_m0
        self._kstepm, self._kforce = _compiled.observer_step_m, _compiled.force_terms  # m ≥ 2 rows
        self._kWm: np.ndarray | None = None  # the m-row kernel's workspace (built at its first update)
        self._kP: np.ndarray | None = None  # the gains and the surface packed (built at the first update)
        self._kj = _compiled.row_j_slot(self.n) if chain is not None else 0  # where the kernel leaves J_φ
        self.compiled = chain is not None
        # logged quantities of the last update
        self.q_hat = self._qhat.copy()
        self.z = np.zeros(self.n)
        self.qdot_hat = np.zeros(self.n)
        self.qdot_o = np.zeros(self.n)
        self.qdot_r = np.zeros(self.n)
        self.qddot_r_hat = np.zeros(self.n)
        self.delta_F = self._dF.copy()
        self.delta_lambda = np.zeros(self.m)
        self.lambda_d = np.zeros(self.m)
        self.tau = np.zeros(self.n)
        self._J0 = np.zeros((0, self.n))
        self.J_phi = self._J0  # J_φ(q) of the last update (m × n; empty in free motion)

    # ------------------------------------------------------------------ modes
    def _set_constraint(self, constraint: Constraint | None) -> None:
        self.constraint = constraint
        self.m = 0 if constraint is None else constraint.m
        self._flat = False
        self._kP = None  # repacked for the compiled update
        self._ksp = None
        #: the rows of an m ≥ 2 surface for the compiled update (None: the general branch)
        self._ksp_m: np.ndarray | None = None
        if constraint is not None:
            if constraint.robot is not self.robot:
                raise ModelError("the controller's constraint must be built on the controller's own robot model")
            self._surface = surf = constraint.surface
            # flat surface: ∇ψ is constant and ψ affine, ψ(x) = ∇ψᵀx + ψ(0); the gradient rows are
            # padded to the 6 rows of a frame Jacobian so that J_φ = ∇ψ₆ᵀJ₆ needs no slicing
            self._flat = bool(surf.flat)
            from forcectl import kernels as _compiled

            self._ksp = _compiled.surface_params(surf) if self.m == 1 else None
            self._ksp_m = _compiled.surface_params_m(surf) if self.m >= 2 else None
            if self._flat:
                G = np.array(surf.gradient(np.zeros(3)), dtype=float).reshape(self.m, 3)
                self._G = G
                self._G6 = np.hstack([G, np.zeros((self.m, 3))])
                self._psi0 = np.asarray(surf.value(np.zeros(3)), dtype=float).reshape(self.m)
                self._g6, self._g3, self._psi00 = self._G6[0], G[0], float(self._psi0[0])  # m = 1 rows

    def _cache_gains(self) -> None:
        """Constants of the law derived from the gains (recomputed when the gains change)."""
        g = self.gains
        self._kP = None  # repacked for the compiled update
        self._Lam = g.Lambda
        self._kd = g.k_d
        self._Lkd = g.Lambda + g.k_d  # Λ + k_d I (25)
        self._kdLam = g.k_d * g.Lambda  # k_d Λ (26)
        self._KR = g.K_R
        self._DKR = self._D + g.K_R  # D q̇_r + K_R q̇_r of (22) in one product
        # scalars as n-vectors: an array × array product is cheaper than a Python float × array one
        self._kd_n = np.full(self.n, g.k_d)
        self._T_n = np.full(self.n, self.T)
        self._xi0 = float(g.xi[0]) if self.m == 1 else 0.0
        # the law (9), (19), (22) itself, shared with the given-velocity baselines (general branch)
        self._law = HybridLaw(self.robot, self.constraint,
                              HybridGains(Lambda=g.Lambda, K_R=g.K_R, k_f=g.k_f,
                                          xi=g.xi if g.xi.size else 0.001, beta=g.beta))

    def switch(
        self,
        constraint: Constraint | None,
        joint_reference: JointRef | None = None,
        force_reference: ForceRef | None = None,
        gains: ObserverGains | None = None,
    ) -> None:
        """Switch mode (free motion ↔ constrained) keeping the observer state q̂, v_o.

        ΔF restarts at zero when entering contact (no force error has been integrated yet).
        """
        old_m = self.m
        self._set_constraint(constraint)
        if joint_reference is not None:
            self.joint_reference = joint_reference
        if force_reference is not None:
            self.force_reference = force_reference
        base = gains if gains is not None else ObserverGains(
            Lambda=self.gains.Lambda, K_R=self.gains.K_R, k_d=self.gains.k_d, k_f=self.gains.k_f,
            xi=self.gains.xi if self.gains.xi.size else 0.001, beta=self.gains.beta)
        if self.m != old_m and np.asarray(base.xi).size not in (1, self.m):
            base.xi = float(np.asarray(base.xi).reshape(-1)[0])
        self.gains = base.resolved(self.n, self.m)
        self._cache_gains()
        self._dF = np.zeros(self.m)
        self.delta_F = self._dF.copy()
        self.delta_lambda = np.zeros(self.m)
        self.lambda_d = np.zeros(self.m)

    @property
    def state(self) -> dict[str, np.ndarray]:
        """Observer/controller state for the next sample: q̂, v_o, ΔF."""
        vo = self._vo if self._vo is not None else self._qdot_o0.copy()
        return {"q_hat": self._qhat.copy(), "v_o": vo.copy(), "delta_F": self._dF.copy()}

    # ------------------------------------------------------------------ the law
    def update(self, t: float, q_measured: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """One sample of (6)–(26): returns τ (22) and advances q̂, v_o, ΔF by explicit Euler over T.

        m = 1 takes a fast branch in which J_φ is a row j and A = jjᵀ a scalar (the same algebra
        as the general branch, with J⁺ = jᵀ/A and Ȧ = 2 j̇·j); any m > 1 takes the general branch.
        """
        if self._vo is not None and self.compiled:
            if self.m == 1 and self._fast_m1 and self._ksp is not None:
                return self._update_compiled(t, q_measured, force_measured)
            if self.m == 0:
                return self._update_compiled_m0(t, q_measured)
            if self.m >= 2 and self._ksp_m is not None:
                return self._update_compiled_m(t, q_measured, force_measured)
        q = q_measured
        qh = self._qhat
        z = q - qh
        if self._vo is None:  # first sample: v_o(0) such that q̇_o(0) = qdot_o0
            self._vo = self._qdot_o0 - self._kd * z
        vo = self._vo
        qdot_hat = vo + self._Lkd * z  # (25)
        qdot_o = vo + self._kd_n * z  # (16)
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        Lam = self._Lam
        a = qdot_d - Lam * (qh - q_d)
        u = qddot_d - Lam * (qdot_hat - qdot_d)
        model, data = self._model, self._data
        if self.m == 1 and self._fast_m1:
            g = self.gains
            fid = self._fid
            pin.computeJointJacobiansTimeVariation(model, data, q, qdot_o)
            J6 = pin.getFrameJacobian(model, data, fid, _LWA)  # rows 0..2: J_x
            dJ6 = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)  # J̇_x[q̇_o]
            x = pin.updateFramePlacement(model, data, fid).translation
            if self._flat:
                g6 = self._g6
                j = g6.dot(J6)  # J_φ (a row, as a vector)
                jd = g6.dot(dJ6)  # J̇_φ[q̇_o]
                phi = self._g3.dot(x) + self._psi00
            else:
                surf = self._surface
                Jx = J6[:3]
                grad = surf.gradient(x)[0]
                j = grad.dot(Jx)
                jd = grad.dot(dJ6[:3]) + (surf.hessian(x)[0].dot(Jx.dot(qdot_o))).dot(Jx)
                phi = surf.value(x)[0]
            iA = 1.0 / j.dot(j)  # A⁻¹, A = J_φJ_φᵀ; J⁺ = A⁻¹j (never formed: scalars multiply j)
            lam_d = self.force_reference(t)
            dF = self._dF
            dlam = force_measured - lam_d
            dF0, dl0, kf = dF[0], dlam[0], g.k_f
            beta, xi = g.beta, self._xi0
            Ae = iA * (xi * dF0 - beta * phi - j.dot(a))  # A⁻¹e, e = b − J_φa, b = ṗ_d − βΔp + ξΔF
            qdot_r = a + Ae * j  # (9) = Qa + J⁺b
            # (19): u + J̇⁺[q̇_o]e + J⁺(c − J_φu − J̇_φa), c = −βJ_φq̇_o + ξΔλ, J̇⁺e = j̇ᵀA⁻¹e − J⁺ȦA⁻¹e
            qddot_r = u + Ae * jd + (iA * (xi * dl0 - beta * j.dot(qdot_o) - j.dot(u) - jd.dot(a)
                                           - 2.0 * jd.dot(j) * Ae)) * j
            tau = (pin.rnea(model, data, q, qdot_r, qddot_r) + self._DKR * qdot_r - self._KR * qdot_o
                   - (lam_d[0] - kf * dF0) * j)  # (22)
            Minv = pin.computeMinverse(model, data, q)
            vo_dot = qddot_r + self._kdLam * z + (dl0 + kf * dF0) * Minv.dot(j)  # (26)
            self.delta_F = dF
            self._dF = np.array((dF0 + self.T * dl0,))  # ΔF ← ΔF + TΔλ (11)
            self.lambda_d = lam_d
            self.J_phi = j.reshape(1, -1)
        elif self.m == 0:
            qdot_r = a
            qddot_r = u
            tau = pin.rnea(model, data, q, qdot_r, qddot_r) + self._D * qdot_r - self._KR * (qdot_o - qdot_r)
            vo_dot = qddot_r + self._kdLam * z
            dlam = self.delta_lambda
            self.J_phi = self._J0
        else:  # any m > 1 (or the m = 1 general path): the shared law of hybrid_law.py
            lam_d = self.force_reference(t)
            dF = self._dF
            dlam = force_measured - lam_d
            terms = self._law.evaluate(q, qh, qdot_o, qdot_hat, q_d, qdot_d, qddot_d, lam_d, dlam, dF)
            qdot_r, qddot_r, tau = terms.qdot_r, terms.qddot_r_hat, terms.tau
            self.J_phi = terms.J
            Minv = pin.computeMinverse(model, data, q)
            vo_dot = qddot_r + self._kdLam * z + Minv @ (terms.J.T @ (dlam + self.gains.k_f * dF))  # (26)
            self.delta_F = dF
            self._dF = dF + self.T * dlam
            self.lambda_d = lam_d
        # expose what was used at this sample
        self.q_hat, self.z, self.qdot_hat, self.qdot_o = qh, z, qdot_hat, qdot_o
        self.qdot_r, self.qddot_r_hat, self.delta_lambda, self.tau = qdot_r, qddot_r, dlam, tau
        # explicit Euler over T (25)-(26)
        T_n = self._T_n
        self._qhat = qh + T_n * qdot_hat
        self._vo = vo + T_n * vo_dot
        return tau

    def _update_compiled(self, t: float, q: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """The m = 1 sample of :meth:`update` in compiled code (:func:`forcectl.kernels.observer_step_m1`):
        the same operations as the fast branch, in the same order, and the same explicit Euler step.
        One kernel call with 13 arguments (the robot, the gains and the workspace are one array each);
        its 8 result rows land in one fresh array (rows are this sample's logged vectors)."""
        P = self._kP
        if P is None:
            from forcectl import kernels as _compiled

            g = self.gains
            P = self._kP = _compiled.observer_params(self.T, self._kd, g.k_f, g.beta, self._xi0, self._ksp, self._Lam,
                                                     self._Lkd, self._kdLam, self._KR, self._DKR)
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        lam_d = self.force_reference(t)
        dF = self._dF
        dF0 = dF[0]
        O = np.empty((8, self.n))
        dl0 = self._kstep(q, self._qhat, self._vo, q_d, qdot_d, qddot_d, force_measured[0], lam_d[0], dF0, P,
                          self._kC, self._kW, O)
        self.delta_F = dF
        self._dF = np.array((dF0 + self.T * dl0,))  # ΔF ← ΔF + TΔλ (11)
        self.lambda_d = lam_d
        self.q_hat = self._qhat
        self.z, self.qdot_hat, self.qdot_o, self.qdot_r, self.qddot_r_hat, self.tau, self._qhat, self._vo = O
        self.delta_lambda = np.array((dl0,))
        ij = self._kj
        self.J_phi = self._kW[ij:ij + self.n].reshape(1, -1).copy()  # the row j the kernel left in its workspace
        return self.tau

    def _update_compiled_m(self, t: float, q: np.ndarray, force_measured: np.ndarray) -> np.ndarray:
        """The sample of :meth:`update` with m ≥ 2 constraint rows in compiled code
        (:func:`forcectl.kernels.observer_step_m`): the general branch's law (``HybridLaw.evaluate``: (9),
        (19), (22) with J⁺ = J_φᵀA⁻¹, Q and Q̇ never formed) and (26), A⁻¹ and H⁻¹ applied by Cholesky
        solves (``np.linalg.inv`` and ``computeMinverse`` on the Python path: the same to round-off), and the
        same explicit Euler step."""
        P = self._kP
        n, m = self.n, self.m
        if P is None:
            from forcectl import kernels as _compiled

            g = self.gains
            P = self._kP = _compiled.observer_params_m(self.T, self._kd, g.k_f, g.beta, self._ksp_m, g.xi, self._Lam,
                                                       self._Lkd, self._kdLam, self._KR, self._D)
            if self._kWm is None or self._kWm.size != _compiled.workspace_m(n, m).size:
                self._kWm = _compiled.workspace_m(n, m)
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        lam_d = self.force_reference(t)
        dF = self._dF
        O = np.empty((8, n))
        M = np.empty(2 * m + m * n)  # Δλ, the next ΔF, J_φ
        self._kstepm(q, self._qhat, self._vo, q_d, qdot_d, qddot_d, force_measured, lam_d, dF, P, self._kC, self._kWm,
                     O, M)
        self.delta_F = dF
        self._dF = M[m:2 * m].copy()  # ΔF ← ΔF + TΔλ (11)
        self.lambda_d = lam_d
        self.q_hat = self._qhat
        self.z, self.qdot_hat, self.qdot_o, self.qdot_r, self.qddot_r_hat, self.tau, self._qhat, self._vo = O
        self.delta_lambda = M[:m].copy()
        self.J_phi = M[2 * m:].reshape(m, n).copy()
        return self.tau

    def _update_compiled_m0(self, t: float, q: np.ndarray) -> np.ndarray:
        """The free-motion (m = 0) sample of :meth:`update` in compiled code (:func:`forcectl.kernels.observer_step_m0`):
        the m = 0 branch's law with H u + C(q, a)a + g by the kernels' Newton–Euler (Pinocchio's RNEA on the
        Python path: the same to round-off) and the same explicit Euler step."""
        P = self._kP
        if P is None:
            from forcectl import kernels as _compiled

            P = self._kP = _compiled.observer_params(self.T, self._kd, 0.0, 0.0, 0.0, np.zeros(6), self._Lam,
                                                     self._Lkd, self._kdLam, self._KR, self._D)
        q_d, qdot_d, qddot_d = self.joint_reference(t)
        O = np.empty((8, self.n))
        self._kstep0(q, self._qhat, self._vo, q_d, qdot_d, qddot_d, P, self._kC, self._kW, O)
        self.q_hat = self._qhat
        self.z, self.qdot_hat, self.qdot_o, self.qdot_r, self.qddot_r_hat, self.tau, self._qhat, self._vo = O
        self.J_phi = self._J0
        return self.tau

    def model_changed(self) -> None:
        """Re-read the model's inertias and armature into the compiled kernel's copy of them.

        The Pinocchio path reads the model at every sample; the compiled one packs the inertias
        at construction. Call this after writing new inertial parameters into ``robot.model``
        (what :mod:`forcectl.control.adaptive` does); the paper's controller never calls it.
        """
        if self._kC is not None:
            from forcectl import kernels as _compiled

            _compiled.refresh_inertias(self._kC, self.robot)

    def signals(self) -> dict[str, np.ndarray]:
        """Quantities of the last update, in the paper's names."""
        return {
            "q_hat": self.q_hat, "z": self.z, "qdot_hat": self.qdot_hat, "qdot_o": self.qdot_o,
            "qdot_r": self.qdot_r, "qddot_r_hat": self.qddot_r_hat, "delta_F": self.delta_F,
            "delta_lambda": self.delta_lambda, "tau": self.tau,
        }

    def stability_hint(self, q: np.ndarray) -> str:
        """The likely cause of a divergence, from condition (44) at the pose q.

        The observer's r-dynamics are H ṙ = −(k_d H − K_R) r + … (30): when k_d·λ_min(H(q)) ≤
        λ_max(K_R) nothing damps them in the constrained direction, where the plant cannot move.
        """
        H = self.robot.inertia(q)
        lam_h = float(np.linalg.eigvalsh(H)[0])
        kr = float(np.max(self.gains.K_R))
        kd = self.gains.k_d
        if kd * lam_h <= kr:
            return (f"k_d*lambda_h = {kd:g} * {lam_h:.4g} = {kd * lam_h:.4g} < lambda_max(K_R) = {kr:g} "
                    f"(lambda_h = min eigenvalue of H at the current pose): condition (44) fails and the "
                    f"observer error dynamics H r' = -(k_d H - K_R) r + ... are unstable; raise k_d above "
                    f"{kr / lam_h:.4g} or lower K_R below {kd * lam_h:.4g} (see `forcectl gains check`)")
        return ""

    def velocity_estimate(self) -> np.ndarray:
        """q̇_o of the last update: the velocity estimate the law uses (16)."""
        return self.qdot_o

    def lyapunov(self, q: np.ndarray, qdot_true: np.ndarray) -> tuple[float, float]:
        """V(x) of (37) and ‖x‖ of (32) at the last sample, with the plant's true q̇ (analysis only).

        s = q̇ − q̇_r, r = q̇ − q̇_o (= ż + Λz, eq. 18), x = (s, r, ΔF).
        ½sᵀH(q)s and ½rᵀH(q)r are kinetic energies (armature included), one Pinocchio call each (on
        the compiled path one kernel call for both).
        """
        dF = self.delta_F
        if self.compiled and self.m >= 2:  # the force terms row by row, as forcectl.kernels.loop_samples_m
            Es, Er, ss_rr = self._kinetic(q, qdot_true, self.qdot_r, self.qdot_o, self._kC, self._kW)
            fx, ff = self._kforce(dF, self.gains.xi)
            return float(Es + Er + 0.5 * fx), math.sqrt(ss_rr + ff)
        if self.compiled:  # s, r, both energies and sᵀs + rᵀr in one call (forcectl.kernels.kinetic_energies)
            Es, Er, ss_rr = self._kinetic(q, qdot_true, self.qdot_r, self.qdot_o, self._kC, self._kW)
            V = Es + Er + 0.5 * dF.dot(self.gains.xi * dF)
            return float(V), math.sqrt(ss_rr + dF.dot(dF))
        s = qdot_true - self.qdot_r
        r = qdot_true - self.qdot_o
        model, data = self._model, self._data
        V = (pin.computeKineticEnergy(model, data, q, s) + pin.computeKineticEnergy(model, data, q, r)
             + 0.5 * dF.dot(self.gains.xi * dF))
        nx = math.sqrt(s.dot(s) + r.dot(r) + dF.dot(dF))
        return float(V), nx
