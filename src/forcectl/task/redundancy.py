"""Joint reference of an arm with n > 3 joints: tool position, tool orientation and a posture.

A contact point fixes 3 of the n joint coordinates; for n > 3 the rest must be fixed by something a
user expects, or the tool tilts along the path and a closed path does not give a closed q_d (the
minimum-norm rates of a pure position task integrate to a drift in the null space). Here q_d(t) is
the solution of n equations

    x(q) = x_d(t)                                   contact point (3)
    log3(R_d(t) R(q)ᵀ) = 0                          tool orientation (3; modes ``constant``, ``normal``)
    Z₀ᵀ (q − q_p) = 0                               posture (n − k: the rest)

where k = 3 (mode ``none``) or 6, q_p is the reference posture and Z₀ ∈ Rⁿˣ⁽ⁿ⁻ᵏ⁾ an orthonormal basis of
the null space of the task Jacobian at the start pose q₀. The start pose is the configuration
closest to q_p (‖q₀ − q_p‖ minimal) with the contact point at x_d(t₀) (and, in mode ``normal`` or with
a ``direction``, the tool axis along the requested direction); at that minimum q₀ − q_p lies in the
row space of the task Jacobian, so q₀ satisfies the posture rows exactly. The equations are square,
so q_d is a function of (x_d(t), R_d(t)) alone: a closed path gives a closed q_d (to the solver's
tolerance), and for n = 6 (k = 6) it is the ordinary inverse kinematics of the pose.

Rates by the implicit-function theorem on the same equations, with A = [J_x; J_ω; Z₀ᵀ] (J of the
contact frame, LOCAL_WORLD_ALIGNED, from Pinocchio):

    A q̇_d = [ẋ_d; ω_d; 0],        A q̈_d = [ẍ_d; ω̇_d; 0] − [J̇q̇_d; 0]

(J̇q̇_d is the frame's classical acceleration at q̈ = 0, from Pinocchio), so q̇_d and q̈_d are the
exact derivatives of q_d(t).

Orientation R_d(t):

* ``constant``: R_d = R(q₀), the tool's orientation at the start pose (ω_d = 0).
* ``normal``: the tool axis (``axis``, in the contact frame's axes) is held along −n(x_d(t)),
  into the surface (n = ∇ψ/‖∇ψ‖; for m > 1 the normalised sum of the constraints' unit normals),
  with R_d(t) = Rot(a₀ → −n(t)) R(q₀), the smallest rotation carrying the start axis a₀ to it (so
  the tool does not spin about its axis, and R_d is a function of the point: closed path, closed
  R_d). ω_d and ω̇_d are the first and second derivatives of log3(R_d(τ) R_d(t)ᵀ) at τ = t, by
  fourth-order central differences in time (step :attr:`PoseReference.fd_step`).
* ``none``: no orientation task (n − 3 posture rows).

The solver is Newton's method on the equations, started from the second-order prediction of the
previous sample (``precompute`` runs once per run); ``log3`` and the frame Jacobians are Pinocchio's.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from forcectl.errors import JointLimitError, KinematicsError, ModelError, UnreachableError
from forcectl.model.robot import RobotModel

__all__ = ["PoseReference", "ORIENTATION_MODES", "resolve_orientation_mode", "tool_axis_deviation"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: the orientation modes of ``reference.orientation.mode``
ORIENTATION_MODES = ("auto", "constant", "normal", "none")


def resolve_orientation_mode(mode: str, n: int) -> str:
    """``auto`` → ``constant`` for n ≥ 6 and ``none`` for n < 6; other modes as given.

    Raises
    ------
    ModelError
        An orientation mode on an arm with fewer than 6 joints (a 3-DOF orientation task and a
        3-DOF contact point need 6), or an unknown mode.
    """
    if mode not in ORIENTATION_MODES:
        raise ModelError(f"unknown orientation mode {mode!r}; known: {', '.join(ORIENTATION_MODES)}")
    if mode == "auto":
        return "constant" if n >= 6 else "none"
    if mode != "none" and n < 6:
        raise ModelError(f"orientation mode {mode!r} needs at least 6 joints (3 for the contact point, 3 for the "
                         f"orientation); the robot has {n}: use mode none")
    return mode


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation carrying unit vector a to unit vector b (Pinocchio's exp3)."""
    c = np.cross(a, b)
    s = float(np.linalg.norm(c))
    ang = math.atan2(s, float(a @ b))
    if s < 1e-15:
        if ang < 1.0:
            return np.eye(3)
        raise KinematicsError("the tool axis would have to turn by 180° (the surface normal reversed)")
    return pin.exp3(c / s * ang)


def tool_axis_deviation(robot: RobotModel, qs: np.ndarray, axis_local=(0.0, 0.0, 1.0),
                        reference: np.ndarray | None = None) -> np.ndarray:
    """Angle (rad) between the tool axis at each row of ``qs`` and ``reference`` (default: at ``qs[0]``).

    The tool axis is ``axis_local`` (contact-frame axes) in the world frame; a measurement helper
    for reports and tests, independent of the solver.
    """
    m, d, f = robot.model, robot.data, robot.frame_id
    axis_local = _unit(np.asarray(axis_local, dtype=float))
    axes = []
    for q in np.atleast_2d(qs):
        pin.framesForwardKinematics(m, d, q)
        axes.append(d.oMf[f].rotation @ axis_local)
    axes = np.array(axes)
    ref = axes[0] if reference is None else _unit(np.asarray(reference, dtype=float))
    return np.arctan2(np.linalg.norm(np.cross(axes, ref), axis=1), axes @ ref)


class PoseReference:
    """q_d(t), q̇_d(t), q̈_d(t) of an arm with n > 3 joints (module docstring).

    Parameters
    ----------
    robot
        The controller's model.
    path
        The contact point's path (``sample(t) -> (x_d, ẋ_d, ẍ_d)``).
    mode
        ``auto``, ``constant``, ``normal`` or ``none`` (:func:`resolve_orientation_mode`).
    axis
        The tool axis in the contact frame's axes (mode ``normal``, and ``direction``).
    direction
        Mode ``constant``: the world direction of the tool axis at the start pose (``None``: as the
        posture puts it).
    surface
        The surface (mode ``normal``: its unit normal(s) at x_d(t)).
    posture
        q_p (rad); default :meth:`RobotModel.reference_posture` of ``branch``.
    seed
        Where the start-pose solve begins (rad); default the branch seed, else ``posture``.
    branch
        IK branch: every q_d must lie on it (and inside the joint limits).
    t_anchor
        The time whose path point defines the start pose q₀ (default: the first time solved).
    """

    #: largest |Δt| (s) from the previous sample for the predicted Newton start
    warm_start_horizon: float = 0.1
    #: Newton steps per sample before the damped fallback
    newton_steps: int = 12
    #: |x − x_d| and |log3| below which a sample is solved (m, rad)
    tol: float = 1e-12
    #: time step (s) of the central differences of R_d (mode normal)
    fd_step: float = 1e-3

    def __init__(self, robot: RobotModel, path: Any, *, mode: str = "auto", axis=(0.0, 0.0, 1.0),
                 direction=None, surface: Any = None, posture=None, seed=None, branch: str | None = None,
                 t_anchor: float | None = None) -> None:
        self.robot = robot
        self.path = path
        n = robot.n
        if n <= 3:
            raise ModelError(f"{robot.name}: PoseReference is for arms with more than 3 joints (n = {n})")
        self.mode = resolve_orientation_mode(mode, n)
        self.k = 3 if self.mode == "none" else 6
        self.axis_local = _unit(np.asarray(axis, dtype=float).reshape(3))
        self.direction = None if direction is None else _unit(np.asarray(direction, dtype=float).reshape(3))
        if self.mode == "normal" and surface is None:
            raise ModelError("orientation mode 'normal' needs the surface")
        self.surface = surface
        self.branch = branch
        self._branch_obj = robot.branches.get(branch or robot.default_branch or "")
        self.posture = (robot.reference_posture(branch) if posture is None
                        else robot._vec(posture, 0.0, "posture"))
        if seed is not None:
            self.seed = robot._vec(seed, 0.0, "seed")
        elif self._branch_obj is not None:
            self.seed = self._branch_obj.seed.copy()
        else:
            self.seed = self.posture.copy()
        self.t_anchor = t_anchor
        self._zeros = np.zeros(n)
        self._last: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        # set by _start()
        self.q0: np.ndarray | None = None
        self.R0: np.ndarray | None = None
        self.a0: np.ndarray | None = None
        self.Z0: np.ndarray = np.zeros((n, 0))

    # ------------------------------------------------------------------ kinematics
    def _fk(self, q: np.ndarray) -> pin.SE3:
        r = self.robot
        pin.forwardKinematics(r.model, r.data, q)
        return pin.updateFramePlacement(r.model, r.data, r.frame_id)

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        r = self.robot
        return pin.computeFrameJacobian(r.model, r.data, q, r.frame_id, _LWA)

    def _normal(self, x: np.ndarray) -> np.ndarray:
        """The unit surface normal (free side) at x: for m > 1 the normalised sum of the unit normals."""
        G = np.atleast_2d(self.surface.gradient(x))
        return _unit((G / np.linalg.norm(G, axis=1, keepdims=True)).sum(axis=0))

    def desired_rotation(self, t: float, x: np.ndarray | None = None) -> np.ndarray:
        """R_d(t) (after the start pose is known; ``x``: x_d(t) if already known)."""
        if self.mode == "constant":
            return self.R0
        if x is None:
            x = self.path.sample(t)[0]
        return _min_rotation(self.a0, -self._normal(x)) @ self.R0

    def _angular(self, t: float, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ω_d and ω̇_d (world frame) of R_d at t."""
        if self.mode != "normal" or getattr(self.surface, "flat", False):
            z = np.zeros(3)
            return z, z.copy()
        h = self.fd_step
        Rt = R.T
        L = {k: pin.log3(self.desired_rotation(t + k * h) @ Rt) for k in (-2, -1, 1, 2)}
        w = (-L[2] + 8.0 * L[1] - 8.0 * L[-1] + L[-2]) / (12.0 * h)
        dw = (-L[2] + 16.0 * L[1] + 16.0 * L[-1] - L[-2]) / (12.0 * h * h)  # L(0) = 0
        return w, dw

    # ------------------------------------------------------------------ start pose
    def _start(self, t: float) -> None:
        """q₀ closest to the posture with x(q₀) = x_d(t) (and the tool axis as asked), then R₀, Z₀."""
        r = self.robot
        x_t = self.path.sample(t)[0]
        target_axis = None
        if self.mode == "normal":
            target_axis = -self._normal(x_t)
        elif self.mode == "constant" and self.direction is not None:
            target_axis = self.direction
        q = self.seed.copy()
        qp = self.posture
        n = r.n
        err = np.inf
        for it in range(500):
            M = self._fk(q)
            J6 = self._jacobian(q)
            e = [x_t - M.translation]
            rows = [J6[:3]]
            if target_axis is not None:
                a = M.rotation @ self.axis_local
                c = np.cross(a, target_axis)
                s = float(np.linalg.norm(c))
                e.append(c / s * math.atan2(s, float(a @ target_axis)) if s > 1e-300 else np.zeros(3))
                P = np.eye(3) - np.outer(a, a)  # the spin about the tool axis is free
                rows.append(P @ J6[3:])
            e = np.concatenate(e)
            J = np.vstack(rows)
            Jp = np.linalg.pinv(J, rcond=1e-10)
            N = np.eye(n) - Jp @ J
            dq_task = Jp @ e
            dq_post = N @ (qp - q)
            err = max(float(np.linalg.norm(e)), float(np.linalg.norm(dq_post)))
            if err < 1e-12:
                break
            step = 1.0 if np.linalg.norm(dq_task) < 0.2 else 0.2 / float(np.linalg.norm(dq_task))
            q = q + step * dq_task + 0.5 * dq_post
        if err > 1e-9:
            raise UnreachableError(
                f"{r.name}: no start pose places {r.contact_frame!r} at {np.round(x_t, 6).tolist()} m"
                + ("" if target_axis is None else f" with the tool axis along {np.round(target_axis, 4).tolist()}")
                + f" near the posture (residual {err:.3g}) at t = {t:.4f} s", point=x_t, time=t)
        self._check(q, t, x_t)
        M = self._fk(q)
        self.q0 = q
        self.R0 = np.array(M.rotation)
        self.a0 = self.R0 @ self.axis_local
        J6 = self._jacobian(q)
        Jt = J6[:3] if self.k == 3 else J6
        _, sv, Vt = np.linalg.svd(Jt)
        rank = int(np.sum(sv > 1e-8 * sv[0]))
        if rank < self.k:
            raise KinematicsError(f"{r.name}: the start pose q = {np.round(q, 4).tolist()} rad is singular for the "
                                  f"{self.k}-DOF task (rank {rank}) at t = {t:.4f} s")
        self.Z0 = Vt[self.k:].T.copy()

    def _check(self, q: np.ndarray, t: float, x: np.ndarray) -> None:
        r = self.robot
        br = self._branch_obj
        if br is not None and not br.contains(q):
            raise JointLimitError(f"{r.name}: target point {np.round(x, 6).tolist()} m at t = {t:.4f} s has no "
                                  f"solution on branch {self.branch or r.default_branch!r} (found q = "
                                  f"{np.round(q, 4).tolist()})", point=x, time=t)
        if not r.within_limits(q):
            bad = [r.joint_names[i] for i in range(r.n) if not (r.lower[i] <= q[i] <= r.upper[i])]
            raise JointLimitError(f"{r.name}: target point {np.round(x, 6).tolist()} m at t = {t:.4f} s needs q = "
                                  f"{np.round(q, 4).tolist()} rad, outside the joint limits of {bad}", point=x, time=t)

    # ------------------------------------------------------------------ samples
    def _residual(self, q: np.ndarray, x: np.ndarray, Rd: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(e, A): e = [x_d − x(q); log3(R_d Rᵀ); Z₀ᵀ(q_p − q)] and A = [J_x; J_ω; Z₀ᵀ] (one kinematics pass)."""
        r = self.robot
        m, d, f = r.model, r.data, r.frame_id
        pin.computeJointJacobians(m, d, q)  # forward kinematics included
        M = pin.updateFramePlacement(m, d, f)
        A, e, k = self._A, self._e, self.k
        A[:k] = pin.getFrameJacobian(m, d, f, _LWA)[:k]
        e[:3] = x - M.translation
        if Rd is not None:
            e[3:6] = pin.log3(Rd @ M.rotation.T)
        e[k:] = self._Z0T @ (self.posture - q)
        return e, A

    def solve(self, t: float, sample: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, q̇_d, q̈_d) at t (``sample``: the path's (x_d, ẋ_d, ẍ_d) at t, if already computed).

        Raises
        ------
        UnreachableError, JointLimitError
            The point (and orientation) cannot be reached, or only off the branch / outside the
            joint limits (the message names the time and the point).
        """
        if self.q0 is None:
            self._start(t if self.t_anchor is None else self.t_anchor)
            n, k = self.robot.n, self.k
            self._A = np.zeros((n, n))
            self._A[k:] = self.Z0.T
            self._Z0T = self.Z0.T.copy()
            self._e = np.zeros(n)
            self._rhs = np.zeros(n)
        r = self.robot
        x, xd, xdd = self.path.sample(t) if sample is None else sample
        Rd = None if self.mode == "none" else self.desired_rotation(t, x)
        last = self._last
        if last is not None and abs(t - last[0]) <= self.warm_start_horizon:
            dt = t - last[0]
            q = last[1] + dt * (last[2] + 0.5 * dt * last[3])
        elif last is not None:
            q = last[1].copy()
        else:
            q = self.q0.copy()
        tol = self.tol
        ok = False
        for it in range(self.newton_steps + 40):
            e, A = self._residual(q, x, Rd)
            if float(np.abs(e).max()) < tol:
                ok = True
                break
            try:
                dq = np.linalg.solve(A, e)
            except np.linalg.LinAlgError:
                break
            if it >= self.newton_steps:  # far start: limit the step
                nrm = float(np.linalg.norm(dq))
                if nrm > 0.2:
                    dq *= 0.2 / nrm
            q = q + dq
        if not ok:
            raise UnreachableError(
                f"{r.name}: target point {np.round(x, 6).tolist()} m at t = {t:.4f} s is unreachable by "
                f"{r.contact_frame!r} with the tool orientation held ({self.mode}) (residual "
                f"{float(np.max(np.abs(e))):.3g})", point=x, time=t)
        self._check(q, t, x)
        # rates at the converged q (A is its Jacobian): A q̇ = [ẋ_d; ω_d; 0], A q̈ = [ẍ_d; ω̇_d; 0] − [J̇q̇; 0]
        try:
            Ainv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            raise UnreachableError(f"{r.name}: the joint reference is singular at t = {t:.4f} s "
                                   f"(q = {np.round(q, 4).tolist()})", point=x, time=t) from None
        rhs = self._rhs
        rhs[:3] = xd
        if Rd is not None:
            w, dw = self._angular(t, Rd)
            rhs[3:6] = w
        qd = Ainv @ rhs
        pin.forwardKinematics(r.model, r.data, q, qd, self._zeros)
        acc = pin.getFrameClassicalAcceleration(r.model, r.data, r.frame_id, _LWA)
        rhs[:3] = xdd - acc.linear
        if Rd is not None:
            rhs[3:6] = dw - acc.angular
        qdd = Ainv @ rhs
        self._last = (t, q, qd, qdd)
        return q, qd, qdd

    def describe(self) -> dict[str, Any]:
        return {"mode": self.mode, "axis": self.axis_local.tolist(),
                "direction": None if self.direction is None else self.direction.tolist(),
                "posture": self.posture.tolist(), "q0": None if self.q0 is None else self.q0.tolist(),
                "task_dof": self.k, "null_dof": self.robot.n - self.k}
