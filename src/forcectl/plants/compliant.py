"""Compliant, unilateral contact: a spring–damper wall with regularised Coulomb friction.

The manipulator is free; the surface pushes back only while the contact point penetrates it:

    H(q)q̈ + C(q,q̇)q̇ + D q̇ + g(q) + τ_c(q̇) = τ + J_xᵀ(q) F_s

    δᵢ = −φᵢ(q)                                         penetration of constraint i (φ = ψ(x(q)))
    λᵢ = max(0, k δᵢ + c δ̇ᵢ)  if δᵢ > 0,  else 0         normal force (N), never pulling
    v_t = (I − Gᵀ(GGᵀ)⁻¹G) ẋ                             tangential sliding velocity, G = ∇ψ(x)ᵀ
    f_t = −μ (Σλᵢ) v_t / √(‖v_t‖² + v_ε²)                 regularised Coulomb friction on the robot
    F_s = Gᵀλ + f_t                                      force of the surface on the robot

With the signed-distance convention of docs/method.md §1, λ ≥ 0 is the push of the robot on the surface
(the same λ as in the rigid plant's J_φᵀλ = J_xᵀGᵀλ), and the force the robot exerts on the
surface is F = −F_s: its normal part is −Gᵀλ, its tangential part drags the surface along the
sliding direction, so F_y, F_z are the friction forces of the paper's Fig. 3.

The wall is a Kelvin–Voigt element clamped at zero (a pure spring–damper would pull while it
rebounds faster than k δ/c); with it the force is continuous in the penetration except for the
damper's c·δ̇ step at the instant of impact. As k → ∞ the contact approaches the rigid, bilateral
constraint of :mod:`forcectl.plants.rigid` for any push λ > 0 (penetration λ/k → 0).

Integrated by RK4 at step ``h`` with τ held over each controller sample (zero-order hold).
Contact loss and re-contact are detected at every step, timed by linear interpolation of φ
inside the step, and logged as :class:`~forcectl.plants.base.PlantEvent` (``contact_lost``,
``contact_made``). Nothing here is specific to n = 3 or m = 1.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.plants.base import Measurement, PlantEvent, PlantState, substeps

__all__ = ["CompliantContactPlant", "critical_damping"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def critical_damping(robot: RobotModel, constraint: Constraint, q: np.ndarray, stiffness: float,
                     ratio: float = 1.0) -> float:
    """Contact damping c = 2ζ√(k m_n) giving damping ratio ζ to the contact mode at pose ``q``.

    m_n = 1 / (∇ψᵀ J_x H⁻¹ J_xᵀ ∇ψ) is the robot's effective (operational-space) mass along the
    first surface normal at ``q``; the mode is the robot's tool bouncing on the wall spring.

    Parameters
    ----------
    robot, constraint
        The plant's model and constraint.
    q
        Pose (rad), e.g. the start of the circle.
    stiffness
        k (N/m).
    ratio
        ζ.

    Returns
    -------
    float
        c (N·s/m).
    """
    J = constraint.jacobian(q)[:1]
    m_n = 1.0 / float((J @ robot.inertia_inverse(q) @ J.T)[0, 0])
    return 2.0 * ratio * math.sqrt(stiffness * m_n)


class CompliantContactPlant:
    """Manipulator with a unilateral spring–damper contact on a surface, RK4 at step ``h``.

    Parameters
    ----------
    robot
        The plant's own robot model.
    constraint
        The plant's constraint (built on ``robot``); its surface is the wall.
    q0, qdot0
        Initial state (free space, on or in the surface — anything).
    h
        Integration step (s).
    stiffness
        Normal stiffness k (N/m), > 0.
    damping
        Normal damping c (N·s/m), ≥ 0.
    friction
        Tangential Coulomb coefficient μ, ≥ 0.
    friction_velocity
        Regularisation speed v_ε (m/s) of the friction, > 0.
    coulomb
        Apply the robot's joint Coulomb friction F_c·tanh(q̇/v_c) (unmodelled by the controller).
    coulomb_velocity
        v_c (rad/s) of the joint Coulomb regularisation.
    tau0
        Torque held before the first :meth:`step`.
    t0
        Initial time (s).
    compiled
        Step with the compiled kernel :func:`forcectl.kernels.compliant_rk4` (the same law and RK4
        stages, one call per :meth:`step`; H q̈ solved by Cholesky where this path calls Pinocchio's
        ABA, so the two agree to round-off): ``None`` (default) when available for this robot and
        surface (m = 1, plane or sphere, serial revolute chain), ``False`` for the Pinocchio path.

    Raises
    ------
    ModelError
        For a non-positive stiffness or step, a negative damping or friction, or a constraint not
        built on ``robot``.
    """

    name = "compliant"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint,
        q0: np.ndarray,
        qdot0: np.ndarray | None = None,
        *,
        h: float = 5e-4,
        stiffness: float = 1e7,
        damping: float = 5e3,
        friction: float = 0.1,
        friction_velocity: float = 1e-3,
        coulomb: bool = False,
        coulomb_velocity: float = 1e-3,
        tau0: np.ndarray | None = None,
        t0: float = 0.0,
        compiled: bool | None = None,
    ) -> None:
        if constraint.robot is not robot:
            raise ModelError("the plant's constraint must be built on the plant's own robot model")
        for name, value, ok in (("h", h, h > 0), ("stiffness", stiffness, stiffness > 0),
                                ("damping", damping, damping >= 0), ("friction", friction, friction >= 0),
                                ("friction_velocity", friction_velocity, friction_velocity > 0)):
            if not (np.isfinite(value) and ok):
                raise ModelError(f"compliant plant: {name} = {value} is out of range "
                                 f"({'≥ 0' if name in ('damping', 'friction') else '> 0'} required)")
        self.robot = robot
        self.constraint = constraint
        self.n, self.m = robot.n, constraint.m
        self.h = float(h)
        self.k = float(stiffness)
        self.c = float(damping)
        self.mu = float(friction)
        self.v_eps2 = float(friction_velocity) ** 2
        self.q = np.array(q0, dtype=float)
        self.qdot = np.zeros(self.n) if qdot0 is None else np.array(qdot0, dtype=float)
        self.t = float(t0)
        self.tau = np.zeros(self.n) if tau0 is None else np.array(tau0, dtype=float)
        self._D = robot.damping.copy()
        self._Fc = robot.coulomb_friction.copy() if coulomb else None
        self._vc = float(coulomb_velocity)
        self._inv_vc = 1.0 / self._vc
        self._m, self._d, self._fid = robot.model, robot.data, robot.frame_id
        self._surf = constraint.surface
        self.events: list[PlantEvent] = []
        self.lam = np.zeros(self.m)
        self._phi = np.zeros(self.m)
        self._x = np.zeros(3)
        self._F_s = np.zeros(3)
        # a plane (m = 1, flat) takes a scalar fast path of the same law: ψ(x) = nᵀx + ψ₀, ∇ψ = n
        self._plane = self.m == 1 and bool(getattr(self._surf, "flat", False))
        if self._plane:
            self._n = np.array(self._surf.gradient(np.zeros(3)), dtype=float).reshape(3)
            self._n2 = float(self._n @ self._n)
            self._psi0 = float(np.asarray(self._surf.value(np.zeros(3))).reshape(-1)[0])
            self._accel = self._accel_plane  # type: ignore[method-assign]
        # the compiled kernel's arguments (None: the Pinocchio path): packed parameters, chain, workspace
        self._kargs: tuple | None = None
        if compiled is not False and self.m == 1:
            from forcectl import kernels as _c

            chain, sp = _c.chain_params(robot), _c.surface_params(self._surf)
            if chain is not None and sp is not None:
                self._kargs = (_c.compliant_params(self.h, self._vc, self.k, self.c, self.mu, self.v_eps2, sp,
                                                   self._D, self._Fc), chain.packed(), _c.workspace(self.n))
                self._rk4 = _c.compliant_rk4
                self._kO = np.empty(2 * self.n + 9)
        self._evaluate()
        self._contact = self._phi < 0.0

    # ------------------------------------------------------------------ contact law
    def contact_force(self, x: np.ndarray, xdot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """λ, φ and the force F_s of the surface on the robot at contact point x moving at ẋ.

        Returns
        -------
        lam : ndarray (m,)
            Normal forces λᵢ ≥ 0 (N).
        phi : ndarray (m,)
            Signed distances ψᵢ(x) (m; < 0 penetrating).
        F_s : ndarray (3,)
            Gᵀλ + f_t (N), world frame.
        """
        surf = self._surf
        phi = surf.value(x)
        pen = phi < 0.0
        if not pen.any():
            return np.zeros(self.m), phi, np.zeros(3)
        G = surf.gradient(x)
        phidot = G @ xdot
        lam = np.where(pen, np.maximum(0.0, -self.k * phi - self.c * phidot), 0.0)
        F = G.T @ lam
        if self.mu > 0.0:
            if self.m == 1:
                g = G[0]
                vt = xdot - g * (phidot[0] / (g @ g))
            else:
                vt = xdot - G.T @ np.linalg.solve(G @ G.T, phidot)
            F = F - (self.mu * lam.sum() / math.sqrt(vt @ vt + self.v_eps2)) * vt
        return lam, phi, F

    # ------------------------------------------------------------------ dynamics
    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        model, data, fid = self._m, self._d, self._fid
        pin.computeJointJacobians(model, data, q)
        x = pin.updateFramePlacement(model, data, fid).translation
        Jx = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
        lam, phi, F = self.contact_force(x, Jx @ v)
        tnet = tau - self._D * v + Jx.T @ F
        if self._Fc is not None:
            tnet = tnet - self._Fc * np.tanh(v / self._vc)
        self.lam, self._phi, self._x, self._F_s = lam, phi, np.array(x), F
        return pin.aba(model, data, q, v, tnet)

    def _accel_plane(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """:meth:`_accel` for a plane, in scalars: φ = nᵀx + ψ₀, λ = max(0, −kφ − c nᵀẋ) when φ < 0.

        With ‖v_t‖² = ‖ẋ‖² − (nᵀẋ)²/‖n‖² and f_t = −γ v_t, γ = μλ/√(‖v_t‖² + v_ε²), the generalised
        contact force J_xᵀF_s = J_xᵀ((λ + γ nᵀẋ/‖n‖²) n − γ ẋ). Only φ is kept (for contact events);
        :meth:`_evaluate` recomputes λ, x and F_s at the end of a step with :meth:`contact_force`.
        """
        model, data, fid = self._m, self._d, self._fid
        pin.computeJointJacobians(model, data, q)
        x = pin.updateFramePlacement(model, data, fid).translation
        n = self._n
        phi = float(n @ x) + self._psi0
        self._phi1 = phi
        if self._Fc is not None:
            tnet = tau - self._D * v - self._Fc * np.tanh(v * self._inv_vc)
        else:
            tnet = tau - self._D * v
        if phi < 0.0:
            Jx = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
            xdot = Jx @ v
            phidot = float(n @ xdot)
            lam = -self.k * phi - self.c * phidot
            if lam > 0.0:
                if self.mu > 0.0:
                    pn = phidot / self._n2
                    gam = self.mu * lam / math.sqrt(max(0.0, float(xdot @ xdot) - phidot * pn) + self.v_eps2)
                    tnet = tnet + Jx.T @ ((lam + gam * pn) * n - gam * xdot)
                else:
                    tnet = tnet + lam * (n @ Jx)
        return pin.aba(model, data, q, v, tnet)

    def _evaluate(self) -> None:
        """λ, φ, x and F_s at the current state (after a step, for :meth:`truth` and :meth:`measure`)."""
        if self._kargs is not None:  # the kernel with zero steps: the evaluation alone
            self._compiled_steps(0)
            return
        model, data, fid = self._m, self._d, self._fid
        pin.computeJointJacobians(model, data, self.q)
        x = np.array(pin.updateFramePlacement(model, data, fid).translation)
        Jx = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
        self.lam, self._phi, self._F_s = self.contact_force(x, Jx @ self.qdot)
        self._x = x

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Hold τ over [t, t + dt); dt must be a whole number of steps h."""
        nsteps = substeps(dt, self.h)
        self.tau = tau = np.array(tau, dtype=float)
        if self._kargs is not None:
            self._compiled_steps(nsteps)
            return
        h = self.h
        h2, h6 = 0.5 * h, h / 6.0
        q, v = self.q, self.qdot
        f = self._accel
        plane = self._plane
        phi_prev = self._phi.copy()
        for i in range(nsteps):
            a1 = f(q, v, tau)
            if i:  # φ at the start of step i (stage 1) against φ one step before: contact events
                phi_now = np.array([self._phi1]) if plane else self._phi.copy()
                if plane and (phi_now[0] < 0.0) == bool(self._contact[0]):
                    phi_prev = phi_now  # no change of contact: skip the bookkeeping
                else:
                    self._log_contact(phi_prev, phi_now, self.t + i * h)
                    phi_prev = phi_now
            v2 = v + h2 * a1
            a2 = f(q + h2 * v, v2, tau)
            v3 = v + h2 * a2
            a3 = f(q + h2 * v2, v3, tau)
            v4 = v + h * a3
            a4 = f(q + h * v3, v4, tau)
            q = q + h6 * (v + v4 + 2.0 * (v2 + v3))
            v = v + h6 * (a1 + a4 + 2.0 * (a2 + a3))
        self.q, self.qdot = q, v
        self.t += nsteps * h
        self._evaluate()  # λ, φ, x, F_s at the new state
        self._log_contact(phi_prev, self._phi, self.t)

    def _compiled_steps(self, nsteps: int) -> None:
        """``nsteps`` steps (or, for 0, the evaluation at the current state) by :func:`forcectl.kernels.compliant_rk4`,
        with the contact events of :meth:`step`: ψ at the start of every step against the contact state."""
        n, O = self.n, self._kO
        PH = np.empty(nsteps + 1)
        contact = bool(self._contact[0]) if nsteps else False
        changes = self._rk4(self.q, self.qdot, self.tau, nsteps, contact, *self._kargs, O, PH)
        t0, phi_before = self.t, self._phi
        self.q, self.qdot = O[:n].copy(), O[n:2 * n].copy()
        self.lam = O[2 * n:2 * n + 1].copy()
        self._x = O[2 * n + 1:2 * n + 4].copy()
        self._phi = O[2 * n + 4:2 * n + 5].copy()
        self._F_s = O[2 * n + 5:2 * n + 8].copy()
        if not nsteps:
            return
        self.t += nsteps * self.h
        if changes:  # replay the checks of step() on the ψ the kernel saw
            phi_prev = phi_before
            for i in range(1, nsteps):
                phi_now = PH[i:i + 1].copy()
                if (phi_now[0] < 0.0) != bool(self._contact[0]):
                    self._log_contact(phi_prev, phi_now, t0 + i * self.h)
                phi_prev = phi_now
            self._log_contact(phi_prev, self._phi, self.t)
        else:
            self._contact = self._phi < 0.0

    def _log_contact(self, phi_a: np.ndarray, phi_b: np.ndarray, t_b: float) -> None:
        """Record contact_made / contact_lost for each constraint whose sign of φ changed in the last step."""
        now = phi_b < 0.0
        for i in np.flatnonzero(now != self._contact):
            self.contact_event(int(i), float(phi_a[i]), float(phi_b[i]), t_b, bool(now[i]))
        self._contact = now

    def contact_event(self, i: int, a: float, b: float, t_b: float, now: bool) -> None:
        """The event of constraint i's φ going from a to b over the step [t_b − h, t_b] (``now``: in contact
        after it), timed by linear interpolation of φ. Also called by the compiled loop for the changes
        inside a block."""
        frac = a / (a - b) if a != b else 1.0
        t_ev = t_b - self.h + min(1.0, max(0.0, frac)) * self.h
        speed = (b - a) / self.h
        label = f" (constraint {i})" if self.m > 1 else ""
        if now:
            self.events.append(PlantEvent(t_ev, "contact_made",
                                          f"contact made{label} at {-speed * 1e3:.3g} mm/s into the surface"))
        else:
            self.events.append(PlantEvent(t_ev, "contact_lost",
                                          f"contact lost{label}: separating at {speed * 1e3:.3g} mm/s"))

    # ------------------------------------------------------------------ output
    @property
    def in_contact(self) -> np.ndarray:
        """Whether each constraint is penetrated (φᵢ < 0) at the current state."""
        return self._contact.copy()

    def measure(self) -> Measurement:
        """Exact joint positions and normal force(s) λ (sensors are modelled elsewhere)."""
        return Measurement(q=self.q.copy(), force=self.lam.copy())

    def truth(self) -> PlantState:
        """The state: λ (normal force, ≥ 0), φ (signed distance), the force on the surface −F_s.

        ``extra["drift"]`` is the deepest penetration max(0, −φ) (m): what the loop's ``max_drift``
        limit bounds on this plant (being away from the surface is not a drift here).
        """
        pen = float(max(0.0, -float(self._phi.min()))) if self.m else 0.0
        return PlantState(t=self.t, q=self.q, qdot=self.qdot, lam=self.lam, phi=self._phi, x=self._x,
                          force=-self._F_s, extra={"drift": pen, "penetration": pen})
