"""Reference trajectories: time scalings, paths on a surface, joint references via IK, force profiles.

The paper's experiment (Section 4, eqs. 54–55) is a circle of radius 0.05 m on the wall
x = 0.626 m, traversed once with a quintic time scaling between t_i and t_f, and a sinusoidal
desired normal force.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from .errors import ModelError, UnreachableError
from .robot import RobotModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

__all__ = [
    "QuinticScaling",
    "CartesianPath",
    "CirclePath",
    "PointPath",
    "ForceProfile",
    "ConstantForce",
    "SineForce",
    "JointReference",
    "JointQuintic",
    "make_path",
    "make_force",
]


@dataclass(frozen=True)
class QuinticScaling:
    """s(u) = 10u³ − 15u⁴ + 6u⁵ on [t0, t1]: zero velocity and acceleration at both ends.

    ``value(t)`` returns (s, ds/dt, d²s/dt²), clamped to s = 0 before t0 and s = 1 after t1.
    """

    t0: float
    t1: float

    def value(self, t: float) -> tuple[float, float, float]:
        D = self.t1 - self.t0
        u = (t - self.t0) / D
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        if u >= 1.0:
            return 1.0, 0.0, 0.0
        u2 = u * u
        s = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
        ds = 30.0 * u2 * (1.0 - 2.0 * u + u2) / D
        dds = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2) / (D * D)
        return s, ds, dds


class CartesianPath(ABC):
    """x_d(t), ẋ_d(t), ẍ_d(t) of the contact point, world frame."""

    @abstractmethod
    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ...

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        ...


class CirclePath(CartesianPath):
    """x_d = c + ρ(sin θ u + cos θ v), θ(t) = 2π·turns·s(t) with a quintic s (eq. 54).

    The paper's circle: c = (0.626, 0, 0.535), ρ = 0.05, u = e_y, v = e_z, starting at the top
    point (0.626, 0, 0.585) at t_i.
    """

    def __init__(self, center, radius: float, u, v, t_i: float, t_f: float, turns: float = 1.0) -> None:
        self.center = np.asarray(center, dtype=float).reshape(3)
        self.radius = float(radius)
        self.u = np.asarray(u, dtype=float).reshape(3)
        self.v = np.asarray(v, dtype=float).reshape(3)
        if t_f <= t_i:
            raise ModelError(f"circle: t_f ({t_f}) must be after t_i ({t_i})")
        self.scaling = QuinticScaling(float(t_i), float(t_f))
        self.turns = float(turns)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = self.scaling.value(t)
        k = 2.0 * math.pi * self.turns
        th, dth, ddth = k * s, k * ds, k * dds
        st, ct = math.sin(th), math.cos(th)
        r, u, v = self.radius, self.u, self.v
        x = self.center + r * (st * u + ct * v)
        dx_dth = r * (ct * u - st * v)
        d2x_dth2 = -r * (st * u + ct * v)
        return x, dx_dth * dth, d2x_dth2 * dth * dth + dx_dth * ddth

    def describe(self) -> dict[str, Any]:
        return {"type": "circle", "center": self.center.tolist(), "radius": self.radius,
                "u": self.u.tolist(), "v": self.v.tolist(), "turns": self.turns}


class PointPath(CartesianPath):
    """A fixed point (static pushing)."""

    def __init__(self, point) -> None:
        self.point = np.asarray(point, dtype=float).reshape(3)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros(3)
        return self.point.copy(), z, z.copy()

    def describe(self) -> dict[str, Any]:
        return {"type": "point", "point": self.point.tolist()}


class ForceProfile(ABC):
    """λ_d(t) ∈ Rᵐ, the desired normal force (N)."""

    @abstractmethod
    def __call__(self, t: float) -> np.ndarray:
        ...


class ConstantForce(ForceProfile):
    """λ_d constant (a scalar for m = 1, or one value per constraint)."""

    def __init__(self, value) -> None:
        self.value = np.atleast_1d(np.asarray(value, dtype=float)).copy()

    def __call__(self, t: float) -> np.ndarray:
        return self.value.copy()


@dataclass(frozen=True)
class SineForce(ForceProfile):
    """λ_d = mean + amplitude·sin(2π(t − t0)/period) (eq. 55: 45 + 30 sin(2π(t − t_i)/40) N)."""

    mean: float
    amplitude: float
    period: float
    t0: float

    def __call__(self, t: float) -> np.ndarray:
        return np.array([self.mean + self.amplitude * math.sin(2.0 * math.pi * (t - self.t0) / self.period)])


def make_path(spec: dict[str, Any], t_i: float, t_f: float) -> CartesianPath:
    kind = spec.get("type", "circle")
    if kind == "circle":
        return CirclePath(spec["center"], spec["radius"], spec["u"], spec["v"], t_i, t_f, spec.get("turns", 1.0))
    if kind == "point":
        return PointPath(spec["point"])
    raise ModelError(f"unknown path type {kind!r}; known: circle, point")


def make_force(spec: dict[str, Any], t_i: float) -> ForceProfile:
    kind = spec.get("type", "sine")
    if kind == "sine":
        return SineForce(spec["mean"], spec["amplitude"], spec["period"], t_i)
    if kind == "constant":
        return ConstantForce(spec["value"])
    raise ModelError(f"unknown force profile {kind!r}; known: sine, constant")


class JointReference:
    """Joint-space reference q_d, q̇_d, q̈_d from a Cartesian path by inverse kinematics.

    q_d = IK(x_d) on the chosen branch (warm-started along the path), q̇_d = J_x⁺ẋ_d and
    q̈_d = J_x⁺(ẍ_d − J̇_x q̇_d) (least squares: exact when J_x is square, the in-plane solution
    for a planar arm). A path lying on the surface gives φ(q_d) = 0 and J_φq̇_d = 0.

    Samples are cached per time, so the controller and the logger asking for the same instant
    cost one IK.

    Notes
    -----
    When J_x is square (n = 3, a point in space) a sample close in time to the previous one is
    solved by Newton steps q ← q + J_x⁻¹(x_d − x(q)), started from the second-order prediction
    q_d(t') + q̇_d(t')Δt + ½q̈_d(t')Δt² and using the J_x⁻¹ of the previous sample (a chord method:
    the start is within ~1e-8 rad, each step gains about three digits), to the residual bound of
    :meth:`RobotModel.inverse_kinematics` (|x(q) − x_d| < 1e-12 m). q̇_d and q̈_d then use J_x⁻¹ at
    the converged point, and J̇_xq̇_d is the contact point's acceleration at zero joint
    acceleration. The first sample, a sample far from the previous one, a start that does not
    converge in a few steps or lands off the branch or outside the joint limits, and every robot
    with n ≠ 3 take the general path (damped Gauss–Newton of :meth:`RobotModel.inverse_kinematics`
    and the pseudo-inverse), which also raises the errors.

    For n > 3 the samples come from :class:`~forcectl.redundancy.PoseReference`: the contact point,
    the tool orientation (``orientation``: ``{mode: auto|constant|normal|none, axis, direction}``,
    ``normal`` along ``surface``'s normal) and the posture ``posture`` in the null space, started
    from ``seed`` at the path point of ``t_anchor``; the exact rates of that square system.
    """

    #: largest |Δt| (s) from the previous sample for the predicted Newton start
    warm_start_horizon: float = 0.1
    #: Newton (chord) steps tried before falling back to the general IK
    newton_steps: int = 8

    def __init__(self, robot: RobotModel, path: CartesianPath, branch: str | None = None, *,
                 orientation: dict[str, Any] | None = None, surface: Any = None, posture=None, seed=None,
                 t_anchor: float | None = None) -> None:
        self.robot = robot
        self.path = path
        self.branch = branch
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._xcache: dict[float, np.ndarray] = {}
        self._last_q: np.ndarray | None = None
        # (t, q_d, q̇_d, q̈_d, J_x⁻¹ or None) of the last solved sample
        self._last: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
        n = robot.n
        self._square = n == 3
        self._branch_obj = robot.branches.get(branch or robot.default_branch or "", None)
        self._zeros = np.zeros(n)
        self._lower, self._upper = robot.lower.tolist(), robot.upper.tolist()
        # n > 3: tool position + orientation + null-space posture (redundancy.py)
        self.pose = None
        if n > 3:
            from .redundancy import PoseReference

            o = dict(orientation or {})
            self.pose = PoseReference(robot, path, mode=o.get("mode", "auto"), axis=o.get("axis", (0.0, 0.0, 1.0)),
                                      direction=o.get("direction"), surface=surface, posture=posture, seed=seed,
                                      branch=branch, t_anchor=t_anchor)

    def _rates(self, q: np.ndarray, Jinv: np.ndarray, xd: np.ndarray, xdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q̇_d = J_x⁻¹ẋ_d and q̈_d = J_x⁻¹(ẍ_d − J̇_xq̇_d) for a square, invertible J_x."""
        r = self.robot
        qd = Jinv.dot(xd)
        pin.forwardKinematics(r.model, r.data, q, qd, self._zeros)  # J̇_x q̇_d = ẍ at q̈ = 0
        dJqd = pin.getFrameClassicalAcceleration(r.model, r.data, r.frame_id, _LWA).linear
        return qd, Jinv.dot(xdd - dJqd)

    def _solve_general(self, t: float, x, xd, xdd):
        q = self.robot.inverse_kinematics(x, q_seed=self._last_q, branch=self.branch, time=t)
        _, Jx, _ = self.robot.contact_kinematics(q, self._zeros)
        if self._square:
            try:
                Jinv = np.linalg.inv(Jx)
            except np.linalg.LinAlgError:
                pass
            else:
                return q, *self._rates(q, Jinv, xd, xdd), Jinv
        Jpinv = np.linalg.pinv(Jx)
        qd = Jpinv @ xd
        dJ = self.robot.contact_jacobian_dot(q, qd)
        qdd = Jpinv @ (xdd - dJ @ qd)
        return q, qd, qdd, None

    def _solve_newton(self, t: float, x, xd, xdd):
        """The warm-started square path; None when it does not apply or does not converge."""
        t0, q0, qd0, qdd0, Jinv = self._last
        dt = t - t0
        if Jinv is None or abs(dt) > self.warm_start_horizon:
            return None
        r = self.robot
        model, data, fid = r.model, r.data, r.frame_id
        q = q0 + dt * (qd0 + (0.5 * dt) * qdd0)
        tol2 = 1e-24  # the residual bound of RobotModel.inverse_kinematics: |x − x_d| < 1e-12 m
        for _ in range(self.newton_steps):
            pin.forwardKinematics(model, data, q)
            e = x - pin.updateFramePlacement(model, data, fid).translation
            if e.dot(e) < tol2:
                break
            q = q + Jinv.dot(e)
        else:
            return None
        br = self._branch_obj
        if (br is not None and not br.contains(q)) or not all(lo <= qi <= hi for lo, qi, hi in zip(self._lower, q.tolist(), self._upper)):
            return None  # the general path decides (and raises with the full message)
        pin.computeJointJacobians(model, data, q)
        try:
            Jinv = np.linalg.inv(pin.getFrameJacobian(model, data, fid, _LWA)[:3])
        except np.linalg.LinAlgError:
            return None
        return q, *self._rates(q, Jinv, xd, xdd), Jinv

    def _solve(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, xd, xdd = self.path.sample(t)
        s = None
        if self.pose is not None:
            s = (*self.pose.solve(t), None)
        elif self._square and self._last is not None:
            s = self._solve_newton(t, x, xd, xdd)
        if s is None:
            s = self._solve_general(t, x, xd, xdd)
        self._last = (t, *s)
        self._last_q = s[0]
        if len(self._xcache) < 1_000_000:
            self._xcache[t] = x
        return s[:3]

    def precompute(self, times: np.ndarray) -> None:
        """Solve the IK at every time in ``times`` now (raises on the first unreachable point)."""
        for t in times:
            t = float(t)
            if t not in self._cache:
                self._cache[t] = self._solve(t)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, q̇_d, q̈_d) at time t."""
        s = self._cache.get(t)
        if s is None:
            s = self._solve(t)
            if len(self._cache) < 1_000_000:
                self._cache[t] = s
        return s

    def cartesian(self, t: float) -> np.ndarray:
        """x_d(t) (cached with the IK samples)."""
        x = self._xcache.get(t)
        return self.path.sample(t)[0] if x is None else x


class JointQuintic:
    """Joint-space quintic move q_a → q_b over [t0, t1] (used for the approach in free space)."""

    def __init__(self, q_a, q_b, t0: float, t1: float) -> None:
        self.q_a = np.asarray(q_a, dtype=float)
        self.q_b = np.asarray(q_b, dtype=float)
        self.scaling = QuinticScaling(float(t0), float(t1))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = self.scaling.value(t)
        d = self.q_b - self.q_a
        return self.q_a + s * d, ds * d, dds * d


class SegmentPath(CartesianPath):
    """A straight segment a → b traversed with a quintic time scaling on [t_i, t_f]
    (``back=True`` returns to a: θ-profile 0 → 1 → 0 using two quintics)."""

    def __init__(self, start, end, t_i: float, t_f: float, back: bool = False) -> None:
        self.a = np.asarray(start, dtype=float).reshape(3)
        self.b = np.asarray(end, dtype=float).reshape(3)
        if t_f <= t_i:
            raise ModelError(f"segment: t_f ({t_f}) must be after t_i ({t_i})")
        self.back = bool(back)
        mid = 0.5 * (t_i + t_f)
        self._go = QuinticScaling(float(t_i), mid if back else float(t_f))
        self._ret = QuinticScaling(mid, float(t_f)) if back else None

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = self._go.value(t)
        if self._ret is not None and t > self._ret.t0:
            r, dr, ddr = self._ret.value(t)
            s, ds, dds = 1.0 - r, -dr, -ddr
        d = self.b - self.a
        return self.a + s * d, ds * d, dds * d

    def describe(self) -> dict[str, Any]:
        return {"type": "segment", "start": self.a.tolist(), "end": self.b.tolist(), "back": self.back}
