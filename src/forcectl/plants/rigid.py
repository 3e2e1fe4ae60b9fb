"""Rigid bilateral contact: the constrained dynamics of eq. (1) with a Lagrange multiplier.

    H(q)q̈ + C(q,q̇)q̇ + D q̇ + g(q) + τ_c(q̇) = τ + J_φᵀ(q) λ
    J_φ q̈ + J̇_φ q̇ = −2α φ̇ − α² φ                          (Baumgarte stabilisation)

so λ = (J_φH⁻¹J_φᵀ)⁻¹(γ − J_φ a₀), q̈ = a₀ + H⁻¹J_φᵀλ with a₀ = ABA(q, q̇, τ − Dq̇ − τ_c),
γ = −J̇_φq̇ − 2αφ̇ − α²φ. Integrated by RK4 at step h with τ held (zero-order hold).
τ_c is an optional smooth Coulomb friction F_c·tanh(q̇/v_ε), unknown to the paper's controller.
λ ≥ 0 is the push of the robot on the surface; λ < 0 (a real contact would separate) is logged
as an event and the plant keeps the contact (it is bilateral by construction).

Cost (the hot path of every simulation): each RK4 stage is one ``computeAllTerms`` pass, the frame
Jacobian and its time variation, and Pinocchio's KKT ``forwardDynamics`` (equivalent to the formula
above, solved in compiled code); λ, φ, x and the truth are formed once per :meth:`step`, not per stage.
Pinocchio's ``constraintDynamics`` was not used: its rigid constraints fix a point (3-D) or a frame
(6-D), not the 1-D sliding contact φ(q) = 0 of a point on a surface.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.plants.base import Measurement, PlantEvent, PlantState, substeps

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
    compiled
        Step with the compiled kernels of :mod:`forcectl.kernels` (same equations, one call per
        :meth:`step`): ``None`` (default) when available for this robot and surface (a serial revolute
        chain; m = 1 on a plane or a sphere, or m ≥ 2 rows of a plane set), ``False`` for the Pinocchio path.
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
        compiled: bool | None = None,
    ) -> None:
        if constraint.robot is not robot:
            raise ModelError("the plant's constraint must be built on the plant's own robot model")
        if h <= 0:
            raise ModelError("plant step h must be positive")
        self.robot = robot
        self.constraint = constraint
        self.n, self.m = robot.n, constraint.m
        self.h = float(h)
        h = self.h
        # RK4 weights of the stage accelerations a1..a4 for Δv (row 0) and for Δq − hv (row 1)
        self._rk4_weights = np.array([[h / 6.0, h / 3.0, h / 3.0, h / 6.0],
                                      [h * h / 6.0, h * h / 6.0, h * h / 6.0, 0.0]])
        self._h_n, self._h2_n = np.full(self.n, h), np.full(self.n, 0.5 * h)
        self.alpha = float(baumgarte)
        self._2alpha, self._alpha2 = 2.0 * self.alpha, self.alpha * self.alpha
        self.q = np.array(q0, dtype=float)
        self.qdot = np.zeros(self.n) if qdot0 is None else np.array(qdot0, dtype=float)
        self.t = float(t0)
        self.tau = np.zeros(self.n) if tau0 is None else np.array(tau0, dtype=float)
        self._D = robot.damping.copy()
        self._Fc = robot.coulomb_friction.copy() if coulomb else None
        self._veps = float(coulomb_velocity)
        # a private Pinocchio Data: nothing else computes into the buffers the plant reads
        self._m, self._d, self._fid = robot.model, robot.model.createData(), robot.frame_id
        self._surf = surf = constraint.surface
        self._G6: np.ndarray | None = None
        if surf.flat:  # ψ(x) = ∇ψᵀx + ψ(0): precompute ∇ψ (padded to the 6 rows of a frame Jacobian)
            G = np.array(surf.gradient(np.zeros(3)), dtype=float).reshape(self.m, 3)
            self._G6 = np.hstack([G, np.zeros((self.m, 3))])
            self._a2G = self._alpha2 * G
            self._a2psi0 = self._alpha2 * np.asarray(surf.value(np.zeros(3)), dtype=float)
            self._g6, self._a2g3, self._a2psi00 = self._G6[0], self._a2G[0], float(self._a2psi0[0])
        self.events: list[PlantEvent] = []
        self._separating = False
        self.lam = np.zeros(self.m)
        self._phi = np.zeros(self.m)
        self._x = np.zeros(3)
        self._grad: np.ndarray | None = None
        self._last_dt, self._last_n = -1.0, 0  # substeps of the last hold interval
        # the compiled kernels' arguments (None: the Pinocchio path): the packed parameters, the packed
        # chain and a preallocated workspace, one flat array each
        self._kargs: tuple | None = None
        if compiled is not False and self.m == 1:
            from forcectl import kernels as _c

            chain, sp = _c.chain_params(robot), _c.surface_params(surf)
            if chain is not None and sp is not None:
                self._kargs = (_c.plant_params(self.h, self._veps, self.alpha, sp, self._D, self._Fc),
                               chain.packed(), _c.workspace(self.n))
                self._rk4 = _c.plant_rk4
        elif compiled is not False and self.m >= 2:  # m rows (a PlaneSet): forcectl.kernels.plant_rk4_m
            from forcectl import kernels as _c

            chain, sp = _c.chain_params(robot), _c.surface_params_m(surf)
            if chain is not None and sp is not None:
                self._kargs = (_c.plant_params_m(self.h, self._veps, self.alpha, sp, self._D, self._Fc),
                               chain.packed(), _c.workspace_m(self.n, self.m))
                self._rk4 = _c.plant_rk4_m
        self._evaluate()

    # ------------------------------------------------------------------ dynamics
    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ of the constrained dynamics at (q, q̇) with torque τ; λ is left in ``data.lambda_c``.

        One ``computeAllTerms`` pass gives H, C q̇ + g, the contact-point Jacobians J_x, J̇_x and x;
        Pinocchio's ``forwardDynamics`` then solves the KKT system

            [H  J_φᵀ] [ q̈ ]   [τ − Dq̇ − τ_c − (Cq̇ + g)]
            [J_φ  0 ] [−λ ] = [−γ_p                    ],   γ_p = J̇_φq̇ + 2αφ̇ + α²φ,

        by a Cholesky factorisation of H, i.e. λ = (J_φH⁻¹J_φᵀ)⁻¹(γ − J_φa₀), q̈ = a₀ + H⁻¹J_φᵀλ
        with γ = −γ_p (the form in the module docstring), in compiled code.
        """
        model, data, fid = self._m, self._d, self._fid
        pin.computeAllTerms(model, data, q, v)
        J6 = pin.getFrameJacobian(model, data, fid, _LWA)  # rows 0..2: J_x, rows 3..5: angular
        dJ6 = pin.getFrameJacobianTimeVariation(model, data, fid, _LWA)
        x = pin.updateFramePlacement(model, data, fid).translation
        G6 = self._G6
        if G6 is not None:  # flat surface: ∇ψ constant (zero-padded to 6 rows), ψ affine, ∇²ψ = 0
            J = G6.dot(J6)
            if self.m == 1:  # the same γ_p on scalars (one constraint row)
                gamma = np.array((self._g6.dot(dJ6).dot(v) + self._2alpha * J[0].dot(v)
                                  + self._a2g3.dot(x) + self._a2psi00,))
            else:
                gamma = (G6.dot(dJ6) + self._2alpha * J).dot(v) + self._a2G.dot(x) + self._a2psi0
        else:
            surf = self._surf
            Jx = J6[:3]
            G = surf.gradient(x)
            J = G.dot(Jx)
            xdot = Jx.dot(v)
            # γ_p = ∇ψᵀ(J̇_x q̇ + 2α ẋ) + ẋᵀ∇²ψ ẋ + α²φ
            gamma = (G.dot(dJ6[:3].dot(v) + self._2alpha * xdot) + self._alpha2 * surf.value(x)
                     + np.einsum("i,kij,j->k", xdot, surf.hessian(x), xdot))
        tnet = tau - self._D * v
        if self._Fc is not None:
            tnet = tnet - self._Fc * np.tanh(v / self._veps)
        return pin.forwardDynamics(model, data, tnet, J, gamma)

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Hold τ over [t, t + dt); dt must be a whole number of steps h."""
        if dt == self._last_dt:
            nsteps = self._last_n
        else:
            nsteps = substeps(dt, self.h)
            self._last_dt, self._last_n = dt, nsteps
        self.tau = tau = np.array(tau, dtype=float)
        if self._kargs is not None:  # the same RK4 in compiled code (forcectl.kernels.plant_rk4[_m])
            n, m = self.n, self.m
            O = np.empty(2 * n + 8 if m == 1 else 2 * n + 5 * m + 6)  # q, q̇, λ, x, ψ, ∇ψ (and F) after the steps
            self._rk4(self.q, self.qdot, tau, nsteps, *self._kargs, O)
            self.q, self.qdot = O[:n], O[n:2 * n]
            self.t += nsteps * self.h
            self._evaluate(O)
            return
        h = self.h
        h2, hh = self._h2_n, self._h_n  # h/2 and h as n-vectors (cheaper products than floats)
        W = self._rk4_weights
        q, v = self.q, self.qdot
        f = self._accel
        for _ in range(nsteps):
            a1 = f(q, v, tau)
            v2 = v + h2 * a1
            a2 = f(q + h2 * v, v2, tau)
            v3 = v + h2 * a2
            a3 = f(q + h2 * v2, v3, tau)
            v4 = v + hh * a3
            a4 = f(q + hh * v3, v4, tau)
            # RK4 for q' = v, v' = a with the velocity stages v, v2, v3, v4:
            #   v ← v + h/6 (a1 + 2a2 + 2a3 + a4),  q ← q + h/6 (v + 2v2 + 2v3 + v4) = q + hv + h²/6 (a1 + a2 + a3)
            dv, dq = W.dot((a1, a2, a3, a4))
            q = q + hh * v + dq
            v = v + dv
        self.q, self.qdot = q, v
        self.t += nsteps * h
        self._evaluate()

    def _evaluate(self, O: np.ndarray | None = None) -> None:
        """λ, φ, x at the current state with the held torque; logs separation events.

        Only here (once per :meth:`step`, not at every RK4 stage) are λ, φ, x and the truth stored.
        ``O``: what :func:`forcectl.kernels.plant_rk4` computed at the new state (compiled path).
        """
        if self._kargs is not None and self.m >= 2:  # forcectl.kernels.plant_rk4_m's output
            n, m = self.n, self.m
            if O is None:  # zero steps: the evaluation alone
                O = np.empty(2 * n + 5 * m + 6)
                self._rk4(self.q, self.qdot, self.tau, 0, *self._kargs, O)
            self.lam = lam = O[2 * n:2 * n + m]
            self._x = x = O[2 * n + m:2 * n + m + 3]
            self._phi = O[2 * n + m + 3:2 * n + 2 * m + 3]
            self._grad = O[2 * n + 2 * m + 3:2 * n + 5 * m + 3].reshape(m, 3)  # the rows ∇ψ_i at x
            force = O[2 * n + 5 * m + 3:]  # −∇ψᵀλ, summed row by row in the kernel
            neg = bool(np.logical_or.reduce(lam < 0.0))
        elif self._kargs is not None:
            n = self.n
            if O is None:  # zero steps: the evaluation alone
                O = np.empty(2 * n + 8)
                self._rk4(self.q, self.qdot, self.tau, 0, *self._kargs, O)
            self.lam = lam = O[2 * n:2 * n + 1]
            self._x = x = O[2 * n + 1:2 * n + 4]
            self._phi = O[2 * n + 4:2 * n + 5]
            # contact force the robot exerts on the surface: it pushes against +∇ψ (m = 1: −∇ψ λ)
            self._grad = grad = O[2 * n + 5:]  # ∇ψ at x (the compiled loop of forcectl.sim.loop starts from it)
            force = -(grad * lam[0])
            neg = bool(lam[0] < 0.0)
        else:
            self._accel(self.q, self.qdot, self.tau)
            data = self._d
            self.lam = np.array(data.lambda_c, dtype=float)  # a copy: data.lambda_c is Pinocchio's buffer
            self._x = x = pin.updateFramePlacement(self._m, data, self._fid).translation.copy()
            self._phi = self._surf.value(x)
            force = -(self._surf.gradient(x).T @ self.lam)
            neg = bool(np.logical_or.reduce(self.lam < 0.0))  # the ufunc itself: no Python-level wrapper
        self._truth = PlantState(t=self.t, q=self.q, qdot=self.qdot, lam=self.lam, phi=self._phi, x=x, force=force)
        if neg != self._separating:
            self.record_sign_change(self.t, self.lam, neg)
        self._separating = neg

    def record_sign_change(self, t: float, lam: np.ndarray, negative: bool) -> None:
        """The event of λ turning negative at ``t`` (a real contact would separate; the plant keeps it)
        or non-negative again. Also called by the compiled loop for the changes inside a block."""
        if negative:
            self.events.append(PlantEvent(t, "lambda_negative",
                                          f"λ = {np.round(lam, 4).tolist()} N < 0: a real contact would separate"))
        else:
            self.events.append(PlantEvent(t, "lambda_positive", "λ ≥ 0 again"))

    def measure(self) -> Measurement:
        """Exact joint positions and normal force (sensors are modelled elsewhere)."""
        return Measurement(q=self.q.copy(), force=self.lam.copy())

    def truth(self) -> PlantState:
        """The true state after the last step (computed once per step, shared by every caller)."""
        return self._truth
