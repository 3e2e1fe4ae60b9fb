"""Contact surfaces ψ(x) and the joint-space constraint φ(q) = ψ(x(q)).

Signed-distance convention (docs/method.md §1): ψ > 0 on the free side, ψ = 0 on the surface, ∇ψ points
out of the obstacle toward the robot. With it, λ ≥ 0 is the magnitude of the normal force with
which the robot pushes on the surface.

:class:`Constraint` gives φ, J_φ = ∇ψᵀJ_x, J̇_φ[w], J⁺ = J_φᵀ(J_φJ_φᵀ)⁻¹, Q = I − J⁺J_φ and the
directional derivatives J̇⁺[w], Q̇[w] of Property 2.5 and eqs. (14)–(19). Nothing here assumes
m = 1; m is ``surface.m``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ModelError
from .robot import RobotModel

__all__ = ["Surface", "Plane", "PlaneSet", "Sphere", "Constraint", "ConstraintTerms", "make_surface"]


class Surface(ABC):
    """A Cartesian constraint ψ(x): R³ → Rᵐ in the signed-distance convention."""

    m: int = 1
    #: True when ∇²ψ ≡ 0 (hot paths skip the curvature term).
    flat: bool = False

    @abstractmethod
    def value(self, x: np.ndarray) -> np.ndarray:
        """ψ(x) ∈ Rᵐ."""

    @abstractmethod
    def gradient(self, x: np.ndarray) -> np.ndarray:
        """∇ψ(x)ᵀ ∈ Rᵐˣ³ (row i is the gradient of ψᵢ)."""

    @abstractmethod
    def hessian(self, x: np.ndarray) -> np.ndarray:
        """∇²ψ(x) ∈ Rᵐˣ³ˣ³."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """Plain-data description."""


class Plane(Surface):
    """The plane nᵀ(x − p₀) = 0, with the unit normal n pointing to the free side.

    The paper's wall "x − b = 0" with the robot on x < b is ``Plane(normal=(-1,0,0), point=(b,0,0))``,
    i.e. ψ(x) = b − x.
    """

    flat = True

    def __init__(self, normal: np.ndarray, point: np.ndarray) -> None:
        n = np.asarray(normal, dtype=float).reshape(3)
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise ModelError("plane normal must be non-zero")
        self.normal = n / norm
        self.point = np.asarray(point, dtype=float).reshape(3)
        self.offset = float(self.normal @ self.point)
        self._G = self.normal.reshape(1, 3).copy()
        self._Hs = np.zeros((1, 3, 3))

    def value(self, x: np.ndarray) -> np.ndarray:
        return np.array([self.normal @ x - self.offset])

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self._G

    def hessian(self, x: np.ndarray) -> np.ndarray:
        return self._Hs

    def tangent_basis(self) -> np.ndarray:
        """Two unit tangents (rows) completing n to a right-handed basis."""
        n = self.normal
        a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        t1 = np.cross(a, n)
        t1 /= np.linalg.norm(t1)
        return np.vstack([t1, np.cross(n, t1)])

    def describe(self) -> dict[str, Any]:
        return {"type": "plane", "normal": self.normal.tolist(), "point": self.point.tolist()}


class Sphere(Surface):
    """A sphere of radius ρ about c; ``outside=True`` keeps the robot outside (ψ = ‖x − c‖ − ρ)."""

    def __init__(self, center: np.ndarray, radius: float, outside: bool = True) -> None:
        if radius <= 0:
            raise ModelError("sphere radius must be positive")
        self.center = np.asarray(center, dtype=float).reshape(3)
        self.radius = float(radius)
        self.sign = 1.0 if outside else -1.0

    def value(self, x: np.ndarray) -> np.ndarray:
        return np.array([self.sign * (np.linalg.norm(x - self.center) - self.radius)])

    def gradient(self, x: np.ndarray) -> np.ndarray:
        d = x - self.center
        return (self.sign * d / np.linalg.norm(d)).reshape(1, 3)

    def hessian(self, x: np.ndarray) -> np.ndarray:
        d = x - self.center
        r = np.linalg.norm(d)
        u = d / r
        return (self.sign * (np.eye(3) - np.outer(u, u)) / r).reshape(1, 3, 3)

    def describe(self) -> dict[str, Any]:
        return {"type": "sphere", "center": self.center.tolist(), "radius": self.radius,
                "outside": self.sign > 0}


class PlaneSet(Surface):
    """m planes at once, ψᵢ(x) = nᵢᵀ(x − pᵢ) (e.g. m = 2: a tool sliding in a corner, pushing on both)."""

    flat = True

    def __init__(self, normals, points) -> None:
        planes = [Plane(n, p) for n, p in zip(normals, points)]
        if not planes or len(planes) != len(points):
            raise ModelError("plane set: give as many points as normals (at least one)")
        self.planes = planes
        self.m = len(planes)
        self._G = np.vstack([p.normal for p in planes])
        self._off = np.array([p.offset for p in planes])
        self._Hs = np.zeros((self.m, 3, 3))

    def value(self, x: np.ndarray) -> np.ndarray:
        return self._G @ x - self._off

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self._G

    def hessian(self, x: np.ndarray) -> np.ndarray:
        return self._Hs

    def describe(self) -> dict[str, Any]:
        return {"type": "planes", "normals": self._G.tolist(), "points": [p.point.tolist() for p in self.planes]}


def make_surface(spec: dict[str, Any]) -> Surface:
    """Build a surface from its plain-data description (see :meth:`Surface.describe`)."""
    kind = spec.get("type", "plane")
    if kind == "plane":
        return Plane(spec["normal"], spec["point"])
    if kind == "sphere":
        return Sphere(spec["center"], spec["radius"], spec.get("outside", True))
    if kind == "planes":
        return PlaneSet(spec["normals"], spec["points"])
    raise ModelError(f"unknown surface type {kind!r}; known: plane, sphere")


@dataclass
class ConstraintTerms:
    """Everything the hybrid law needs of the constraint at (q, w), computed once.

    ``Jdot``, ``Jpinv_dot`` and ``Q_dot`` are the directional derivatives along ``w``.
    """

    x: np.ndarray
    Jx: np.ndarray
    phi: np.ndarray
    J: np.ndarray
    Jdot: np.ndarray
    Ainv: np.ndarray
    Jpinv: np.ndarray


class Constraint:
    """φ(q) = ψ(x(q)) for a robot and a surface, with the derived matrices of Property 2.5.

    Parameters
    ----------
    robot
        The model whose contact point touches the surface (the controller and the plant each
        build their own ``Constraint`` on their own model).
    surface
        The surface ψ.
    """

    def __init__(self, robot: RobotModel, surface: Surface) -> None:
        self.robot = robot
        self.surface = surface
        self.m = surface.m
        self.n = robot.n
        self._I = np.eye(self.n)

    # -- single quantities (clear, for tests and analysis) ---------------------------
    def phi(self, q: np.ndarray) -> np.ndarray:
        """φ(q) = ψ(x(q)) ∈ Rᵐ (m)."""
        return self.surface.value(self.robot.contact_point(q))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J_φ(q) = ∇ψ(x)ᵀ J_x(q) ∈ Rᵐˣⁿ."""
        x = self.robot.contact_point(q)
        return self.surface.gradient(x) @ self.robot.contact_jacobian(q)

    def jacobian_dot(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """J̇_φ(q, w): row i = (∇²ψᵢ J_x w)ᵀ J_x + ∇ψᵢᵀ J̇_x(q, w); linear in w."""
        x, Jx, dJx = self.robot.contact_kinematics(q, w)
        return self._jdot(x, Jx, dJx, w)

    def _jdot(self, x: np.ndarray, Jx: np.ndarray, dJx: np.ndarray, w: np.ndarray) -> np.ndarray:
        Jd = self.surface.gradient(x) @ dJx
        if not self.surface.flat:
            xd = Jx @ w
            Jd = Jd + (self.surface.hessian(x) @ xd) @ Jx
        return Jd

    def pinv(self, q: np.ndarray) -> np.ndarray:
        """J⁺ = J_φᵀ(J_φJ_φᵀ)⁻¹ ∈ Rⁿˣᵐ."""
        J = self.jacobian(q)
        return J.T @ np.linalg.inv(J @ J.T)

    def projector(self, q: np.ndarray) -> np.ndarray:
        """Q = I − J⁺J_φ (rank n − m, QJ⁺ = 0, J_φQ = 0)."""
        J = self.jacobian(q)
        return self._I - self.pinv(q) @ J

    def pinv_dot(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """J̇⁺[w] = J̇ᵀA⁻¹ − J⁺ȦA⁻¹, A = J_φJ_φᵀ, Ȧ = J̇J_φᵀ + J_φJ̇ᵀ."""
        t = self.terms(q, w)
        return self.pinv_dot_from(t)

    def projector_dot(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Q̇[w] = −(J̇⁺[w]J_φ + J⁺J̇_φ[w])."""
        t = self.terms(q, w)
        return -(self.pinv_dot_from(t) @ t.J + t.Jpinv @ t.Jdot)

    @staticmethod
    def pinv_dot_from(t: ConstraintTerms) -> np.ndarray:
        Adot = t.Jdot @ t.J.T + t.J @ t.Jdot.T
        return t.Jdot.T @ t.Ainv - t.Jpinv @ Adot @ t.Ainv

    # -- all at once (hot path) -------------------------------------------------------
    def terms(self, q: np.ndarray, w: np.ndarray) -> ConstraintTerms:
        """x, J_x, φ, J_φ, J̇_φ[w], A⁻¹ and J⁺ from one kinematics pass."""
        x, Jx, dJx = self.robot.contact_kinematics(q, w)
        s = self.surface
        G = s.gradient(x)
        J = G @ Jx
        Jd = self._jdot(x, Jx, dJx, w)
        A = J @ J.T
        Ainv = 1.0 / A if self.m == 1 else np.linalg.inv(A)
        return ConstraintTerms(x=x, Jx=Jx, phi=s.value(x), J=J, Jdot=Jd, Ainv=Ainv, Jpinv=J.T @ Ainv)
