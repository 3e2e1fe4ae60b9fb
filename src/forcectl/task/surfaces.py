"""Contact surfaces ψ(x) and the joint-space constraint φ(q) = ψ(x(q)).

Signed-distance convention (docs/method.md §1): ψ > 0 on the free side, ψ = 0 on the surface, ∇ψ points
out of the obstacle toward the robot. With it, λ ≥ 0 is the magnitude of the normal force with
which the robot pushes on the surface.

:class:`Constraint` gives φ, J_φ = ∇ψᵀJ_x, J̇_φ[w], J⁺ = J_φᵀ(J_φJ_φᵀ)⁻¹, Q = I − J⁺J_φ and the
directional derivatives J̇⁺[w], Q̇[w] of Property 2.5 and eqs. (14)–(19). Nothing here assumes
m = 1; m is ``surface.m``.
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
from abc import ABC, abstractmethod
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel

__all__ = ["Surface", "Plane", "PlaneSet", "Sphere", "Cylinder", "CustomSurface", "Constraint", "ConstraintTerms",
           "make_surface", "load_plugin", "ALLOW_CODE_ENV", "allow_code", "code_allowed", "code_allowed_here",
           "check_surface_class"]

#: the environment variable that lets a scenario run Python code (a ``custom`` surface's module or file);
#: ``forcectl --allow-code`` sets it, and the worker processes of a local Dask cluster inherit it
ALLOW_CODE_ENV = "FORCECTL_ALLOW_CODE"


def code_allowed() -> bool:
    """True when a scenario may import and run the Python code it names (:data:`ALLOW_CODE_ENV` is 1)."""
    return os.environ.get(ALLOW_CODE_ENV, "").strip().lower() in ("1", "true", "yes")


def allow_code(allowed: bool = True) -> None:
    """Let scenarios run the Python code they name (custom surfaces), in this process and the worker
    processes it starts from now on; ``allow_code(False)`` takes it back.

    A scenario naming ``class: "module:Class"`` or ``class: "file.py:Class"`` imports that module or
    runs that file: any code at all. Allow it only for scenarios you trust as you trust a program."""
    if allowed:
        os.environ[ALLOW_CODE_ENV] = "1"
    else:
        os.environ.pop(ALLOW_CODE_ENV, None)


@contextmanager
def code_allowed_here() -> Iterator[None]:
    """:func:`allow_code` for the duration of a block (``forcectl --allow-code``: the command's own run)."""
    before = os.environ.get(ALLOW_CODE_ENV)
    os.environ[ALLOW_CODE_ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ALLOW_CODE_ENV, None)
        else:
            os.environ[ALLOW_CODE_ENV] = before


#: the methods a custom surface class provides (value and gradient always, one Hessian form unless flat)
_SURFACE_METHODS = ("value", "gradient")


class Surface(ABC):
    """A Cartesian constraint ψ(x): R³ → Rᵐ in the signed-distance convention.

    The protocol every surface (built-in or a user's plug-in, see :class:`CustomSurface`) follows:

    ``m``
        Number of constraint rows (class or instance attribute).
    ``flat``
        True when ∇²ψ ≡ 0 (ψ affine): the hot paths then evaluate ∇ψ and ψ(0) once.
    ``value(x)``
        ψ(x) ∈ Rᵐ (m).
    ``gradient(x)``
        ∇ψ(x)ᵀ ∈ Rᵐˣ³, row i the gradient of ψᵢ (unit length for a signed distance).
    ``hessian(x)``
        ∇²ψ(x) ∈ Rᵐˣ³ˣ³.
    ``hessian_vector(x, v)``
        ∇²ψ(x)[v] ∈ Rᵐˣ³, row i = ∇²ψᵢ(x) v: the curvature term of
        J̇_φ = ∇²ψ[J_x q̇]ᵀ J_x + ∇ψᵀ J̇_x (DESIGN §1). The default contracts :meth:`hessian`.
    """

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

    def hessian_vector(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """∇²ψ(x)[v] ∈ Rᵐˣ³ (row i = ∇²ψᵢ(x) v)."""
        return self.hessian(x) @ np.asarray(v, dtype=float)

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


class Cylinder(Surface):
    """An infinite circular cylinder of radius ρ about the axis through c along a.

    ``outside=True`` keeps the robot outside (a post, a pipe's outer wall):
    ψ = ‖P(x − c)‖ − ρ with P = I − aaᵀ; ``outside=False`` keeps it inside (a bore):
    ψ = ρ − ‖P(x − c)‖. With d⊥ = P(x − c), u = d⊥/‖d⊥‖ and s = ±1:
    ∇ψ = s·u, ∇²ψ = s(P − uuᵀ)/‖d⊥‖.
    """

    def __init__(self, point: np.ndarray, axis: np.ndarray, radius: float, outside: bool = True) -> None:
        a = np.asarray(axis, dtype=float).reshape(3)
        na = float(np.linalg.norm(a))
        if na < 1e-12:
            raise ModelError("cylinder axis must be non-zero")
        if not radius > 0:
            raise ModelError("cylinder radius must be positive")
        self.point = np.asarray(point, dtype=float).reshape(3)
        self.axis = a / na
        self.radius = float(radius)
        self.sign = 1.0 if outside else -1.0
        self._P = np.eye(3) - np.outer(self.axis, self.axis)

    def _radial(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        d = self._P @ (np.asarray(x, dtype=float) - self.point)
        return d, float(np.linalg.norm(d))

    def value(self, x: np.ndarray) -> np.ndarray:
        return np.array([self.sign * (self._radial(x)[1] - self.radius)])

    def gradient(self, x: np.ndarray) -> np.ndarray:
        d, r = self._radial(x)
        return (self.sign * d / r).reshape(1, 3)

    def hessian(self, x: np.ndarray) -> np.ndarray:
        d, r = self._radial(x)
        u = d / r
        return (self.sign * (self._P - np.outer(u, u)) / r).reshape(1, 3, 3)

    def hessian_vector(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        d, r = self._radial(x)
        u = d / r
        Pv = self._P @ v
        return (self.sign * (Pv - u * (u @ v)) / r).reshape(1, 3)

    def describe(self) -> dict[str, Any]:
        return {"type": "cylinder", "point": self.point.tolist(), "axis": self.axis.tolist(),
                "radius": self.radius, "outside": self.sign > 0}


def load_plugin(target: str, base_dir: str | Path | None = None) -> type:
    """The class named by ``"package.module:Class"`` or ``"path/to/file.py:Class"``.

    A file path is resolved against ``base_dir`` (the scenario file's folder) when it is relative.

    This runs Python code (the module's or the file's), so it is refused unless the user has
    allowed it (:func:`allow_code`, ``forcectl --allow-code``, ``FORCECTL_ALLOW_CODE=1``). The
    object found is checked to be a class (:class:`CustomSurface` then checks its methods,
    :func:`check_surface_class`, before calling it).

    Raises
    ------
    ModelError
        Code not allowed, malformed target, module not importable, no such class or not a class
        (each message names the target).
    """
    if not isinstance(target, str) or ":" not in target:
        raise ModelError(f"{target!r}: give the class as 'module:Class' or 'file.py:Class'")
    mod_name, _, cls_name = (p.strip() for p in target.rpartition(":"))
    if not mod_name or not cls_name:
        raise ModelError(f"{target!r}: give the class as 'module:Class' or 'file.py:Class'")
    if not code_allowed():
        raise ModelError(f"{target!r}: this scenario runs Python code (a custom surface imports {mod_name!r}); "
                         f"it is run only when you allow it: pass --allow-code (or set {ALLOW_CODE_ENV}=1) if you "
                         f"trust that code as you would a program")
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise ModelError(f"{target!r}: no file {str(path)!r}")
        key = f"forcectl_plugin_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(key, path)
        if spec is None or spec.loader is None:
            raise ModelError(f"{target!r}: cannot load {str(path)!r} as a Python module")
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except Exception as exc:  # the user's module failed while importing
            raise ModelError(f"{target!r}: importing {str(path)!r} failed: {type(exc).__name__}: {exc}") from None
    else:
        try:
            module = importlib.import_module(mod_name)
        except ImportError as exc:
            raise ModelError(f"{target!r}: cannot import module {mod_name!r} ({exc}); is it on PYTHONPATH?") from None
        except Exception as exc:
            raise ModelError(f"{target!r}: importing {mod_name!r} failed: {type(exc).__name__}: {exc}") from None
    cls = inspect.getattr_static(module, cls_name, None)  # no module __getattr__ or descriptor runs
    if cls is None or not inspect.isclass(cls):
        raise ModelError(f"{target!r}: module {mod_name!r} has no class {cls_name!r}")
    return cls


def check_surface_class(cls: type, target: str) -> None:
    """Refuse a class that is not a surface before anything calls it (``value``, ``gradient`` and, unless
    it declares ``flat = True`` as a class attribute, ``hessian`` or ``hessian_vector`` as methods).

    Raises
    ------
    ModelError
        Naming the target and the missing method.
    """
    def method(name: str) -> bool:
        a = inspect.getattr_static(cls, name, None)
        return inspect.isroutine(a) or isinstance(a, (staticmethod, classmethod))

    for name in _SURFACE_METHODS:
        if not method(name):
            raise ModelError(f"{target!r}: the surface class needs a method {name}(x)")
    if not inspect.getattr_static(cls, "flat", False) is True and not (method("hessian") or method("hessian_vector")):
        raise ModelError(f"{target!r}: a curved surface needs hessian(x) or hessian_vector(x, v) "
                         f"(or declare flat = True)")


class CustomSurface(Surface):
    """A user's surface: any class with the :class:`Surface` protocol, loaded by name.

    The scenario entry ``surface: {type: custom, class: "my_pkg.shapes:Torus", params: {...}}``
    builds ``Torus(**params)``. The object must have ``value(x)`` → ψ ∈ Rᵐ and ``gradient(x)``
    → ∇ψᵀ ∈ Rᵐˣ³, and, unless it declares ``flat = True``, at least one of ``hessian(x)`` →
    ∇²ψ ∈ Rᵐˣ³ˣ³ or ``hessian_vector(x, v)`` → ∇²ψ[v] ∈ Rᵐˣ³ (the term of J̇_φ); ``m``
    defaults to 1. It need not subclass :class:`Surface`. The missing one of ``hessian`` and
    ``hessian_vector`` is derived from the other (∇²ψ e_j, j = 1..3, by symmetry).
    :meth:`check` compares ∇ψ and ∇²ψ[v] with central differences of the user's own ψ and ∇ψ
    (done by the experiment at the start of the path).
    """

    def __init__(self, target: str, params: dict[str, Any] | None = None,
                 base_dir: str | Path | None = None) -> None:
        cls = load_plugin(target, base_dir)
        check_surface_class(cls, target)  # before the class is called: a class with the surface's methods
        params = dict(params or {})
        try:
            obj = cls(**params)
        except Exception as exc:
            raise ModelError(f"{target!r}: {cls.__name__}(**params) failed with params {sorted(params)}: "
                             f"{type(exc).__name__}: {exc}") from None
        for name in ("value", "gradient"):
            if not callable(getattr(obj, name, None)):
                raise ModelError(f"{target!r}: the surface class needs a method {name}(x)")
        self.flat = bool(getattr(obj, "flat", False))
        self._has_h = callable(getattr(obj, "hessian", None))
        self._has_hv = callable(getattr(obj, "hessian_vector", None))
        if not self.flat and not (self._has_h or self._has_hv):
            raise ModelError(f"{target!r}: a curved surface needs hessian(x) or hessian_vector(x, v) "
                             f"(or declare flat = True)")
        m = getattr(obj, "m", 1)
        if not isinstance(m, (int, np.integer)) or isinstance(m, bool) or m < 1:
            raise ModelError(f"{target!r}: m must be a positive integer (got {m!r})")
        self.m = int(m)
        self.target = target
        self.params = params
        self.obj = obj
        self._zH = np.zeros((self.m, 3, 3))

    def _shaped(self, name: str, a: Any, shape: tuple[int, ...]) -> np.ndarray:
        try:
            out = np.asarray(a, dtype=float).reshape(shape)
        except (TypeError, ValueError):
            raise ModelError(f"{self.target!r}: {name} returned {np.shape(a)}, expected shape {shape}") from None
        return out

    def value(self, x: np.ndarray) -> np.ndarray:
        return self._shaped("value(x)", self.obj.value(x), (self.m,))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self._shaped("gradient(x)", self.obj.gradient(x), (self.m, 3))

    def hessian(self, x: np.ndarray) -> np.ndarray:
        if self.flat:
            return self._zH
        if self._has_h:
            return self._shaped("hessian(x)", self.obj.hessian(x), (self.m, 3, 3))
        return np.stack([self.hessian_vector(x, e) for e in np.eye(3)], axis=2)  # H[:, :, j] = ∇²ψ e_j

    def hessian_vector(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self.flat:
            return np.zeros((self.m, 3))
        if self._has_hv:
            return self._shaped("hessian_vector(x, v)", self.obj.hessian_vector(x, v), (self.m, 3))
        return self.hessian(x) @ np.asarray(v, dtype=float)

    def check(self, x: np.ndarray, *, step: float = 1e-6, rtol: float = 1e-5) -> None:
        """Compare the user's ∇ψ and ∇²ψ[v] at ``x`` with central differences of ψ and ∇ψ.

        Raises
        ------
        ModelError
            Non-finite values, or a derivative off by more than ``rtol`` (relative to its size,
            at least 1), naming the method and the point.
        """
        x = np.asarray(x, dtype=float).reshape(3)
        psi, G = self.value(x), self.gradient(x)
        if not (np.all(np.isfinite(psi)) and np.all(np.isfinite(G))):
            raise ModelError(f"{self.target!r}: non-finite value or gradient at x = {x.tolist()}")
        E = np.eye(3)
        Gfd = np.column_stack([(self.value(x + step * e) - self.value(x - step * e)) / (2 * step) for e in E])
        err = float(np.abs(Gfd - G).max())
        if err > rtol * max(1.0, float(np.abs(G).max())):
            raise ModelError(f"{self.target!r}: gradient(x) disagrees with central differences of value(x) at "
                             f"x = {np.round(x, 6).tolist()} by {err:.3g} (gradient {G.tolist()}, "
                             f"differences {np.round(Gfd, 6).tolist()})")
        v = np.array([0.6, -0.48, 0.64])
        Hv = self.hessian_vector(x, v)
        Hfd = (self.gradient(x + step * v) - self.gradient(x - step * v)) / (2 * step)
        err = float(np.abs(Hfd - Hv).max())
        if not np.all(np.isfinite(Hv)) or err > 1e2 * rtol * max(1.0, float(np.abs(Hv).max())):
            what = "flat = True, but gradient(x) varies" if self.flat else "the Hessian term"
            raise ModelError(f"{self.target!r}: {what}: ∇²ψ[v] disagrees with central differences of gradient(x) "
                             f"at x = {np.round(x, 6).tolist()} by {err:.3g}")

    def describe(self) -> dict[str, Any]:
        return {"type": "custom", "class": self.target, "params": self.params}


def make_surface(spec: dict[str, Any], base_dir: str | Path | None = None) -> Surface:
    """Build a surface from its plain-data description (see :meth:`Surface.describe`).

    ``base_dir`` resolves a custom surface's relative ``file.py:Class``.
    """
    kind = spec.get("type", "plane")
    if kind == "plane":
        return Plane(spec["normal"], spec["point"])
    if kind == "sphere":
        return Sphere(spec["center"], spec["radius"], spec.get("outside", True))
    if kind == "planes":
        return PlaneSet(spec["normals"], spec["points"])
    if kind == "cylinder":
        return Cylinder(spec["point"], spec["axis"], spec["radius"], spec.get("outside", True))
    if kind == "custom":
        return CustomSurface(spec["class"], spec.get("params") or {}, base_dir=base_dir)
    raise ModelError(f"unknown surface type {kind!r}; known: plane, sphere, planes, cylinder, custom")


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
            Jd = Jd + self.surface.hessian_vector(x, Jx @ w) @ Jx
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
