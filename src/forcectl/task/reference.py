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

from forcectl.errors import ModelError, UnreachableError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import PlaneSet, Surface

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

__all__ = [
    "QuinticScaling",
    "CartesianPath",
    "CirclePath",
    "PointPath",
    "LinePath",
    "ForceProfile",
    "ConstantForce",
    "SineForce",
    "SegmentPath",
    "PolylinePath",
    "RasterPath",
    "EdgePath",
    "PathSurfaceCheck",
    "check_path_on_surface",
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


def _per_constraint(value: Any, m: int | None, key: str) -> np.ndarray:
    """``value`` as one number per constraint: a scalar broadcasts to m, a list must have m entries."""
    a = np.atleast_1d(np.asarray(value, dtype=float)).reshape(-1).copy()
    if m is None:
        return a
    if a.size == 1:
        return np.full(m, float(a[0]))
    if a.size != m:
        raise ModelError(f"{key}: {a.size} values given for m = {m} constraint{'s' if m != 1 else ''} "
                         f"(give one number, or {m})")
    return a


class ConstantForce(ForceProfile):
    """λ_d constant: one value per constraint (a scalar broadcasts to ``m`` when ``m`` is given)."""

    def __init__(self, value, m: int | None = None) -> None:
        self.value = _per_constraint(value, m, "value")

    def __call__(self, t: float) -> np.ndarray:
        return self.value.copy()


@dataclass(frozen=True)
class SineForce(ForceProfile):
    """λ_d = mean + amplitude·sin(2π(t − t0)/period) (eq. 55: 45 + 30 sin(2π(t − t_i)/40) N).

    ``mean``, ``amplitude`` and ``period`` are numbers (one constraint, or the same profile on
    each of ``m``) or one per constraint; with ``m`` given, scalars broadcast to m rows.
    """

    mean: Any
    amplitude: Any
    period: Any
    t0: float
    m: int | None = None

    def __post_init__(self) -> None:
        scalar = self.m in (None, 1) and all(np.ndim(v) == 0 or np.size(v) == 1
                                             for v in (self.mean, self.amplitude, self.period))
        object.__setattr__(self, "_scalar", scalar)
        if scalar:  # eq. (55) exactly as before (math.sin on floats)
            for k in ("mean", "amplitude", "period"):
                object.__setattr__(self, k, float(np.asarray(getattr(self, k), dtype=float).reshape(-1)[0]))
        else:
            m = self.m
            if m is None:
                m = max(np.size(v) for v in (self.mean, self.amplitude, self.period))
            for k in ("mean", "amplitude", "period"):
                object.__setattr__(self, "_" + k, _per_constraint(getattr(self, k), m, k))
        per = np.atleast_1d(np.asarray(self.period, dtype=float))
        if np.any(~np.isfinite(per)) or np.any(per <= 0):
            raise ModelError(f"period: must be > 0 (got {per.tolist()})")

    def __call__(self, t: float) -> np.ndarray:
        if self._scalar:
            return np.array([self.mean + self.amplitude * math.sin(2.0 * math.pi * (t - self.t0) / self.period)])
        return self._mean + self._amplitude * np.sin((2.0 * math.pi * (t - self.t0)) / self._period)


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

    For n > 3 the samples come from :class:`~forcectl.task.redundancy.PoseReference`: the contact point,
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
            from forcectl.task.redundancy import PoseReference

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
            s = (*self.pose.solve(t, (x, xd, xdd)), None)
        elif self._square and self._last is not None:
            s = self._solve_newton(t, x, xd, xdd)
        if s is None:
            s = self._solve_general(t, x, xd, xdd)
        self._last = (t, *s)
        self._last_q = s[0]
        if len(self._xcache) < self.cache_limit:
            self._xcache[t] = x
        return s[:3]

    #: samples kept in the caches (a longer run solves the rest again as the loop asks: memory stays flat)
    cache_limit: int = 20_000

    def precompute(self, times: np.ndarray, progress=None) -> None:
        """Solve the IK at every time in ``times`` now (raises on the first unreachable point).

        The first :attr:`cache_limit` solutions are kept; ``progress(i)`` is called every 512 samples.
        A reference of the same content solved before in this process is reused (:mod:`forcectl.task.refcache`).
        """
        from forcectl.task import refcache

        key = refcache.fingerprint(self, times)
        if not refcache.restore(self, key):
            cache, limit = self._cache, self.cache_limit
            for i, t in enumerate(times):
                t = float(t)
                if t not in cache:
                    s = self._solve(t)
                    if len(cache) < limit:
                        cache[t] = s
                if progress is not None and not i & 511:
                    progress(i)
            refcache.store(self, key)
        if progress is not None and hasattr(progress, "close"):
            progress.close()

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, q̇_d, q̈_d) at time t."""
        s = self._cache.get(t)
        if s is None:
            last = self._last
            if last is not None and last[0] == t:  # asked twice at one sample (controller, then the log)
                return last[1], last[2], last[3]
            s = self._solve(t)
            if len(self._cache) < self.cache_limit:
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


class PolylinePath(CartesianPath):
    """Straight segments through waypoints p₀ → p₁ → … → p_k, stopping at each one.

    Each segment is traversed with its own quintic time scaling (zero velocity and acceleration at
    both of its ends, so x_d is C² and never turns a corner at speed); the segments share
    [t_i, t_f] in proportion to their lengths (the same mean speed on each). ``closed=True``
    adds the segment p_k → p₀.
    """

    def __init__(self, waypoints, t_i: float, t_f: float, closed: bool = False) -> None:
        P = np.asarray(waypoints, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 2:
            raise ModelError(f"polyline: give at least two waypoints of three coordinates (got shape {P.shape})")
        if t_f <= t_i:
            raise ModelError(f"polyline: t_f ({t_f}) must be after t_i ({t_i})")
        self.closed = bool(closed)
        self.waypoints = P.copy()
        if self.closed:
            P = np.vstack([P, P[:1]])
        L = np.linalg.norm(np.diff(P, axis=0), axis=1)
        short = np.flatnonzero(L < 1e-9)
        if short.size:
            i = int(short[0])
            raise ModelError(f"polyline: waypoints {i} and {(i + 1) % len(self.waypoints)} coincide "
                             f"({P[i].tolist()})")
        self._P = P
        self._D = np.diff(P, axis=0)
        self.lengths = L
        self.times = float(t_i) + (float(t_f) - float(t_i)) * np.concatenate([[0.0], np.cumsum(L) / L.sum()])
        self.times[-1] = float(t_f)
        self._scalings = [QuinticScaling(float(a), float(b)) for a, b in zip(self.times[:-1], self.times[1:])]

    @property
    def length(self) -> float:
        """Total length (m)."""
        return float(self.lengths.sum())

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        j = int(np.searchsorted(self.times, t, side="right")) - 1
        j = min(max(j, 0), len(self._scalings) - 1)
        s, ds, dds = self._scalings[j].value(t)
        d = self._D[j]
        return self._P[j] + s * d, ds * d, dds * d

    def describe(self) -> dict[str, Any]:
        return {"type": "polyline", "waypoints": self.waypoints.tolist(), "closed": self.closed}


class RasterPath(PolylinePath):
    """The back-and-forth pattern of polishing and grinding, on a plane.

    ``passes`` strokes of ``length`` m along ``direction``, ``spacing`` m apart along ``across``,
    starting at ``start``: start → start + L·d → start + L·d + s·a → start + s·a → start + 2s·a → …
    (a :class:`PolylinePath`: it stops at each corner). ``direction`` and ``across`` are normalised
    and must be perpendicular; both should lie in the plane (the experiment checks the whole path
    against the surface).
    """

    def __init__(self, start, direction, across, length: float, spacing: float, passes: int,
                 t_i: float, t_f: float) -> None:
        d = np.asarray(direction, dtype=float).reshape(3)
        a = np.asarray(across, dtype=float).reshape(3)
        nd, na = float(np.linalg.norm(d)), float(np.linalg.norm(a))
        if nd < 1e-12 or na < 1e-12:
            raise ModelError("raster: direction and across must be non-zero")
        d, a = d / nd, a / na
        if abs(float(d @ a)) > 1e-9:
            raise ModelError(f"raster: across must be perpendicular to direction (cos = {float(d @ a):.3g})")
        if not (length > 0 and spacing > 0) or int(passes) != passes or passes < 1:
            raise ModelError("raster: length and spacing must be > 0 and passes a whole number >= 1")
        p0 = np.asarray(start, dtype=float).reshape(3)
        pts = []
        for k in range(int(passes)):
            base = p0 + k * spacing * a
            ends = (base, base + length * d) if k % 2 == 0 else (base + length * d, base)
            pts.extend(ends)
        self.start, self.direction, self.across = p0, d, a
        self.stroke_length, self.spacing, self.passes = float(length), float(spacing), int(passes)
        super().__init__(pts, t_i, t_f)

    def describe(self) -> dict[str, Any]:
        return {"type": "raster", "start": self.start.tolist(), "direction": self.direction.tolist(),
                "across": self.across.tolist(), "length": self.stroke_length, "spacing": self.spacing,
                "passes": self.passes}


class EdgePath(SegmentPath):
    """Motion along the intersection of two planes (a groove, an edge, a corner line): m = 2.

    The line of ``planes`` (a :class:`~forcectl.task.surfaces.PlaneSet` of two non-parallel planes) has
    direction e = n₁ × n₂/‖n₁ × n₂‖; the path starts at the point of the line closest to ``start``
    and moves ``length`` m along e (negative: along −e), with a quintic time scaling on
    [t_i, t_f] (``back=True``: there and back, :class:`SegmentPath`).
    """

    def __init__(self, planes: Surface, start, length: float, t_i: float, t_f: float, back: bool = False) -> None:
        if not isinstance(planes, PlaneSet) or planes.m != 2:
            raise ModelError("edge: the path moves along the intersection of two planes; it needs surface "
                             "type 'planes' with two normals (m = 2)")
        N = planes._G
        e = np.cross(N[0], N[1])
        ne = float(np.linalg.norm(e))
        if ne < 1e-9:
            raise ModelError("edge: the two planes are parallel, they have no line of intersection")
        self.edge_direction = e / ne
        x0 = np.asarray(start, dtype=float).reshape(3)
        p = x0 - N.T @ np.linalg.solve(N @ N.T, N @ x0 - planes._off)  # closest point of the line
        if length == 0:
            raise ModelError("edge: length must be non-zero")
        self.given_start = x0
        self.length = float(length)
        super().__init__(p, p + self.length * self.edge_direction, t_i, t_f, back=back)

    def describe(self) -> dict[str, Any]:
        return {"type": "edge", "start": self.a.tolist(), "end": self.b.tolist(),
                "direction": self.edge_direction.tolist(), "length": self.length, "back": self.back}


def make_path(spec: dict[str, Any], t_i: float, t_f: float, surface: Surface | None = None) -> CartesianPath:
    """Build a path from its scenario entry (``reference.path``); ``surface`` is needed by ``edge``."""
    kind = spec.get("type", "circle")
    if kind == "circle":
        return CirclePath(spec["center"], spec["radius"], spec["u"], spec["v"], t_i, t_f, spec.get("turns", 1.0))
    if kind == "point":
        return PointPath(spec["point"])
    if kind == "segment":
        return SegmentPath(spec["start"], spec["end"], t_i, t_f, back=spec.get("back", False))
    if kind == "polyline":
        return PolylinePath(spec["waypoints"], t_i, t_f, closed=spec.get("closed", False))
    if kind == "raster":
        return RasterPath(spec["start"], spec["direction"], spec["across"], spec["length"], spec["spacing"],
                          spec["passes"], t_i, t_f)
    if kind == "edge":
        if surface is None:
            raise ModelError("edge: the path needs the surface (two planes)")
        return EdgePath(surface, spec["start"], spec["length"], t_i, t_f, back=spec.get("back", False))
    raise ModelError(f"unknown path type {kind!r}; known: circle, point, segment, polyline, raster, edge")


def make_force(spec: dict[str, Any], t_i: float, m: int | None = None) -> ForceProfile:
    """Build λ_d(t) from its scenario entry (``reference.force``) for ``m`` constraints.

    Raises
    ------
    ModelError
        A per-constraint list whose length is not m; the message starts with the key
        (``mean: 3 values given for m = 2 constraints``).
    """
    kind = spec.get("type", "sine")
    if kind == "sine":
        return SineForce(spec["mean"], spec["amplitude"], spec["period"], t_i, m=m)
    if kind == "constant":
        return ConstantForce(spec["value"], m=m)
    raise ModelError(f"unknown force profile {kind!r}; known: sine, constant")


class LinePath(CartesianPath):
    """A straight line x_a → x_b of the contact point with a quintic time scaling on [t0, t1]."""

    def __init__(self, x_a, x_b, t0: float, t1: float) -> None:
        self.x_a = np.asarray(x_a, dtype=float).reshape(3)
        self.x_b = np.asarray(x_b, dtype=float).reshape(3)
        self.scaling = QuinticScaling(float(t0), float(t1))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = self.scaling.value(t)
        d = self.x_b - self.x_a
        return self.x_a + s * d, ds * d, dds * d

    def describe(self) -> dict[str, Any]:
        return {"type": "line", "from": self.x_a.tolist(), "to": self.x_b.tolist()}


@dataclass(frozen=True)
class PathSurfaceCheck:
    """How far a reference path x_d(t) is from the surface: max over the samples of |ψᵢ(x_d(t))|.

    Attributes
    ----------
    max_abs_phi
        The largest |ψᵢ(x_d(t))| (m).
    time
        The sample time where it is largest (s).
    point
        x_d at that time (m).
    constraint
        The row i of ψ where it is largest (0-based).
    samples
        How many instants were checked.
    """

    max_abs_phi: float
    time: float
    point: np.ndarray
    constraint: int
    samples: int

    def message(self, tolerance: float) -> str:
        row = f" (constraint {self.constraint + 1})" if self.constraint else ""
        return (f"the path leaves the surface: |phi(x_d(t))| reaches {self.max_abs_phi:.3g} m{row} at "
                f"t = {self.time:.4f} s, x_d = {np.round(self.point, 6).tolist()} m (tolerance {tolerance:g} m, "
                f"checked at {self.samples} samples of the control period)")


def check_path_on_surface(path: CartesianPath, surface: Surface, times: np.ndarray,
                          positions: np.ndarray | None = None) -> PathSurfaceCheck:
    """Evaluate ψ(x_d(t)) at every time in ``times`` (the controller's samples) and report the worst.

    Every path is a reference *on* the surface: ψ(x_d(t)) = 0 at all t. A path that leaves the
    surface asks the controller to push through it or pull off it (the rigid plant then holds the
    tool on the surface and the error shows as tracking error only).

    ``positions`` (len(times)×3), when given, are the x_d(t) already sampled (e.g. by the joint
    reference's cache), so the path is not sampled twice. A flat surface is evaluated in one
    product, ψ(X) = X∇ψᵀ + ψ(0).
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    if times.size == 0:
        raise ModelError("no sample times to check the path at")
    if positions is None:
        X = np.array([path.sample(t)[0] for t in times.tolist()], dtype=float)
    else:
        X = np.asarray(positions, dtype=float).reshape(times.size, 3)
    if surface.flat:
        z = np.zeros(3)
        psi = np.abs(X @ np.asarray(surface.gradient(z), dtype=float).T + np.asarray(surface.value(z), dtype=float))
    else:
        psi = np.abs(np.array([surface.value(x) for x in X], dtype=float).reshape(times.size, surface.m))
    bad = ~np.isfinite(psi)
    if bad.any():
        k, i = (int(v[0]) for v in np.nonzero(bad))
        return PathSurfaceCheck(max_abs_phi=float("inf"), time=float(times[k]), point=X[k].copy(), constraint=i,
                                samples=int(times.size))
    k, i = np.unravel_index(int(np.argmax(psi)), psi.shape)
    return PathSurfaceCheck(max_abs_phi=float(psi[k, i]), time=float(times[k]), point=X[k].copy(), constraint=int(i),
                            samples=int(times.size))
