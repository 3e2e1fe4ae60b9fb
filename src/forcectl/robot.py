"""Robot model: a Pinocchio model with a named contact frame.

:class:`RobotModel` answers every kinematic and dynamic question the controllers, plants and
analysis tools ask of a rigid manipulator with revolute joints,

    H(q) q̈ + C(q, q̇) q̇ + D q̇ + g(q) = τ + J_φᵀ(q) λ            (paper eq. 1)

H includes the reflected motor inertia (Pinocchio's ``armature``); C is the Christoffel-form
Coriolis matrix (Pinocchio's ``computeCoriolisMatrix``), so C(q,x)y = C(q,y)x (Property 2.3) and
Ḣ − 2C is skew (Property 2.2). D is the diagonal viscous friction, kept out of Pinocchio's own
``damping`` so it is never counted twice.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pinocchio as pin
import yaml

from .errors import JointLimitError, ModelError, UnreachableError

__all__ = ["IKBranch", "RobotModel", "load_robot", "builtin_robots"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class IKBranch:
    """A branch of the inverse kinematics: a seed and, optionally, the sign a joint must have."""

    seed: np.ndarray
    joint: int | None = None
    sign: int = 0

    def contains(self, q: np.ndarray) -> bool:
        """True when ``q`` lies on this branch."""
        return self.joint is None or self.sign == 0 or self.sign * q[self.joint] > 0


@dataclass
class RobotModel:
    """A rigid manipulator with revolute joints and a contact point.

    Parameters
    ----------
    model
        Pinocchio model (only revolute, one-DOF joints). Its ``armature`` is the reflected motor
        inertia and enters H; its ``damping`` is ignored (``D`` below is used instead).
    contact_frame
        Name of the frame whose origin is the contact point x(q).
    damping
        Diagonal of the viscous friction matrix D (N·m·s/rad).
    coulomb_friction
        Coulomb friction per joint (N·m). Only plants use it; the paper's controller does not.
    torque_limits
        Actuator limits (N·m), ``inf`` where none.
    branches
        Named inverse-kinematics branches; ``default_branch`` is used when none is asked for.
    name
        A label for reports.
    """

    model: pin.Model
    contact_frame: str
    damping: np.ndarray | None = None
    coulomb_friction: np.ndarray | None = None
    torque_limits: np.ndarray | None = None
    encoder_resolution: float = 0.0
    branches: dict[str, IKBranch] = field(default_factory=dict)
    default_branch: str | None = None
    name: str = "robot"
    source: str = ""

    def __post_init__(self) -> None:
        m = self.model
        if m.nq != m.nv:
            raise ModelError(f"{self.name}: only revolute one-DOF joints are supported (nq={m.nq}, nv={m.nv})")
        if not m.existFrame(self.contact_frame):
            names = [f.name for f in m.frames]
            raise ModelError(f"{self.name}: no frame named {self.contact_frame!r}; frames are {names}")
        self.n = int(m.nv)
        self.frame_id = int(m.getFrameId(self.contact_frame))
        self.damping = self._vec(self.damping, 0.0, "damping")
        self.coulomb_friction = self._vec(self.coulomb_friction, 0.0, "coulomb_friction")
        if self.torque_limits is None:
            lim = np.array(m.effortLimit, dtype=float)
            lim[lim <= 0] = np.inf
            self.torque_limits = lim
        self.torque_limits = self._vec(self.torque_limits, np.inf, "torque_limits")
        m.damping[:] = 0.0  # D is applied explicitly; never twice
        m.friction[:] = 0.0
        self.D = np.diag(self.damping)
        self.lower = np.array(m.lowerPositionLimit, dtype=float)
        self.upper = np.array(m.upperPositionLimit, dtype=float)
        self.joint_names = [m.names[i] for i in range(1, m.njoints)]
        self.data = m.createData()
        self._iu = np.triu_indices(self.n, 1)

    def _vec(self, v: Any, default: float, what: str) -> np.ndarray:
        if v is None:
            return np.full(self.n, default)
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.size == 1:
            a = np.full(self.n, float(a[0]))
        if a.size != self.n:
            raise ModelError(f"{self.name}: {what} has {a.size} entries, the robot has {self.n} joints")
        return a.copy()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        contact_frame: str,
        *,
        armature: Sequence[float] | float | None = None,
        damping: Sequence[float] | float | None = None,
        coulomb_friction: Sequence[float] | float | None = None,
        torque_limits: Sequence[float] | None = None,
        encoder_resolution: float = 0.0,
        branches: Mapping[str, Mapping[str, Any]] | None = None,
        default_branch: str | None = None,
        name: str | None = None,
    ) -> "RobotModel":
        """Build a model from a URDF file.

        Viscous and Coulomb friction default to the URDF's ``<dynamics damping friction>``.
        """
        path = Path(urdf)
        if not path.is_file():
            raise ModelError(f"URDF file not found: {path}")
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError
            raise ModelError(f"cannot parse URDF {path}: {exc}") from exc
        if damping is None:
            damping = np.array(model.damping, dtype=float)
        if coulomb_friction is None:
            coulomb_friction = np.array(model.friction, dtype=float)
        if armature is not None:
            a = np.asarray(armature, dtype=float).reshape(-1)
            if a.size not in (1, model.nv):
                raise ModelError(f"{name or path.stem}: armature has {a.size} entries, the robot has {model.nv} joints")
            model.armature[:] = a if a.size == model.nv else np.full(model.nv, float(a[0]))
        robot = cls(
            model=model,
            contact_frame=contact_frame,
            damping=damping,
            coulomb_friction=coulomb_friction,
            torque_limits=None if torque_limits is None else np.asarray(torque_limits, dtype=float),
            encoder_resolution=float(encoder_resolution),
            name=name or path.stem,
            source=str(path),
        )
        robot.branches = {k: robot._branch(v) for k, v in (branches or {}).items()}
        robot.default_branch = default_branch or (next(iter(robot.branches)) if robot.branches else None)
        return robot

    def _branch(self, spec: Mapping[str, Any]) -> IKBranch:
        seed = np.asarray(spec["seed"], dtype=float)
        if seed.size != self.n:
            raise ModelError(f"{self.name}: IK branch seed has {seed.size} entries, expected {self.n}")
        joint = spec.get("joint")
        if isinstance(joint, str):
            if joint not in self.joint_names:
                raise ModelError(f"{self.name}: IK branch joint {joint!r} not in {self.joint_names}")
            joint = self.joint_names.index(joint)
        return IKBranch(seed=seed, joint=joint, sign=int(np.sign(spec.get("sign", 0))))

    def copy(self) -> "RobotModel":
        """An independent copy (its own Pinocchio model and data)."""
        new = copy.copy(self)
        new.model = self.model.copy()
        new.data = new.model.createData()
        for name in ("damping", "coulomb_friction", "torque_limits", "D", "lower", "upper"):
            setattr(new, name, np.array(getattr(self, name), copy=True))
        return new

    @property
    def armature(self) -> np.ndarray:
        return np.array(self.model.armature, dtype=float)

    def describe(self) -> dict[str, Any]:
        """Plain-data description (for the resolved scenario and reports)."""
        m = self.model
        links = []
        for i in range(1, m.njoints):
            Y = m.inertias[i]
            links.append(
                {
                    "joint": m.names[i],
                    "mass": float(Y.mass),
                    "com": [float(c) for c in Y.lever],
                    "inertia_com": np.asarray(Y.inertia).round(12).tolist(),
                }
            )
        return {
            "name": self.name,
            "source": self.source,
            "contact_frame": self.contact_frame,
            "armature": self.armature.tolist(),
            "damping": self.damping.tolist(),
            "coulomb_friction": self.coulomb_friction.tolist(),
            "torque_limits": [float(x) for x in self.torque_limits],
            "links": links,
        }

    # ------------------------------------------------------------------ dynamics
    def inertia(self, q: np.ndarray) -> np.ndarray:
        """H(q), symmetric positive definite, armature included (Property 2.1)."""
        M = pin.crba(self.model, self.data, q)
        H = np.array(M)
        H[self._iu[1], self._iu[0]] = H[self._iu]  # only the upper triangle is guaranteed
        return H

    def inertia_inverse(self, q: np.ndarray) -> np.ndarray:
        """H(q)⁻¹ (Pinocchio's ``computeMinverse``, symmetrised)."""
        Mi = np.array(pin.computeMinverse(self.model, self.data, q))
        Mi[self._iu[1], self._iu[0]] = Mi[self._iu]
        return Mi

    def coriolis(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """C(q, x): Christoffel-form Coriolis matrix, so C(q,x)y = C(q,y)x (Property 2.3)."""
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, x))

    def coriolis_product(self, q: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """C(q, x) y."""
        return self.coriolis(q, x) @ y

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q)."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """H(q)a + C(q,v)v + g(q) (RNEA; no D)."""
        return np.array(pin.rnea(self.model, self.data, q, v, a))

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """H⁻¹(τ − C v − g) (ABA; no D — subtract D v from τ yourself)."""
        return np.array(pin.aba(self.model, self.data, q, v, tau))

    # ------------------------------------------------------------------ kinematics
    def contact_point(self, q: np.ndarray) -> np.ndarray:
        """x(q): contact point in the world frame (m)."""
        pin.forwardKinematics(self.model, self.data, q)
        return np.array(pin.updateFramePlacement(self.model, self.data, self.frame_id).translation)

    def contact_jacobian(self, q: np.ndarray) -> np.ndarray:
        """J_x(q) ∈ R³ˣⁿ: translational Jacobian of the contact point, world frame."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, _LWA)
        return np.array(J[:3])

    def contact_kinematics(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x(q), J_x(q) and J̇_x(q, v) in one pass (J̇_x is linear in v)."""
        m, d, f = self.model, self.data, self.frame_id
        pin.computeJointJacobiansTimeVariation(m, d, q, v)
        x = pin.updateFramePlacement(m, d, f).translation
        J = pin.getFrameJacobian(m, d, f, _LWA)
        dJ = pin.getFrameJacobianTimeVariation(m, d, f, _LWA)
        return np.array(x), np.array(J[:3]), np.array(dJ[:3])

    def contact_jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J̇_x(q, v) = Σ_k ∂J_x/∂q_k v_k ∈ R³ˣⁿ."""
        return self.contact_kinematics(q, v)[2]

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))

    def inverse_kinematics(
        self,
        x_target: np.ndarray,
        *,
        q_seed: np.ndarray | None = None,
        branch: str | None = None,
        tol: float = 1e-12,
        max_iter: int = 100,
        time: float | None = None,
    ) -> np.ndarray:
        """Joint configuration placing the contact point at ``x_target``.

        Damped Gauss–Newton on ‖x(q) − x_target‖², started from ``q_seed`` (or the seed of the
        chosen ``branch``). The result must lie on the branch and inside the joint limits.

        Raises
        ------
        UnreachableError
            When the residual cannot be brought below ``sqrt(tol)`` m (the message names the point
            and, if given, the reference time).
        JointLimitError
            When the only solution found is outside the joint limits or on another branch.
        """
        x_target = np.asarray(x_target, dtype=float)
        br = self.branches.get(branch or self.default_branch or "", None)
        if branch is not None and br is None and branch not in self.branches:
            raise ModelError(f"{self.name}: unknown IK branch {branch!r}; known: {list(self.branches)}")
        q = np.array(q_seed if q_seed is not None else (br.seed if br is not None else pin.neutral(self.model)), dtype=float)
        when = f" at t = {time:.4f} s" if time is not None else ""
        err = np.inf
        mu = 1e-8
        for _ in range(max_iter):
            x = self.contact_point(q)
            e = x_target - x
            err = float(e @ e)
            if err < tol * tol:
                break
            J = self.contact_jacobian(q)
            JTJ = J.T @ J
            dq = np.linalg.solve(JTJ + mu * np.eye(self.n), J.T @ e)
            step = 1.0
            while step > 1e-4:
                qn = q + step * dq
                en = x_target - self.contact_point(qn)
                if en @ en < err:
                    break
                step *= 0.5
            q = qn
            if np.linalg.norm(dq) * step < 1e-15:
                break
        if err > tol:  # residual above sqrt(tol) m
            raise UnreachableError(
                f"{self.name}: target point {np.round(x_target, 6).tolist()} m{when} is unreachable "
                f"by {self.contact_frame!r} (closest residual {np.sqrt(err):.3g} m)",
                point=x_target,
                time=time,
            )
        if br is not None and not br.contains(q):
            name = branch or self.default_branch
            raise JointLimitError(
                f"{self.name}: target point {np.round(x_target, 6).tolist()} m{when} has no solution on "
                f"branch {name!r} near the seed (found q = {np.round(q, 4).tolist()})",
                point=x_target,
                time=time,
            )
        if not self.within_limits(q):
            bad = [self.joint_names[i] for i in range(self.n) if not (self.lower[i] <= q[i] <= self.upper[i])]
            raise JointLimitError(
                f"{self.name}: target point {np.round(x_target, 6).tolist()} m{when} needs q = "
                f"{np.round(q, 4).tolist()} rad, outside the joint limits of {bad}",
                point=x_target,
                time=time,
            )
        return q


def builtin_robots() -> list[str]:
    """Names of the robots shipped inside the package."""
    root = resources.files("forcectl") / "robots"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def load_robot(spec: str | Path, **overrides: Any) -> RobotModel:
    """Load a robot by built-in name (``"a465_3dof"``) or from a parameter YAML / URDF path.

    A parameter YAML holds ``urdf`` (relative to the YAML), ``contact_frame`` and optionally
    ``armature``, ``damping``, ``coulomb_friction``, ``torque_limits``, ``encoder_resolution``,
    ``branches`` and ``default_branch``. Keyword ``overrides`` replace those entries.
    """
    spec_s = str(spec)
    root = resources.files("forcectl") / "robots"
    builtin = root / f"{spec_s}.yaml"
    if builtin.is_file():
        path = Path(str(builtin))
    else:
        path = Path(spec_s)
        if not path.is_file():
            raise ModelError(f"unknown robot {spec_s!r}: not a built-in ({builtin_robots()}) and no such file")
    if path.suffix.lower() == ".urdf":
        params: dict[str, Any] = {"urdf": str(path)}
    else:
        from .yamlio import load, read_text

        params = load(read_text(path, "robot parameter", ModelError), str(path), ModelError)
        if not isinstance(params, dict):
            raise ModelError(f"{path}: a robot parameter file must be a mapping, got {type(params).__name__}")
        import inspect

        known = {"urdf", "contact_frame"} | set(inspect.signature(RobotModel.from_urdf).parameters)
        unknown = sorted(str(k) for k in set(params) - known)
        if unknown:
            raise ModelError(f"{path}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known - {'cls'}))}")
        if not isinstance(params.get("urdf"), str):
            raise ModelError(f"{path}: robot parameter file needs a 'urdf' key naming the URDF file")
        params["urdf"] = str((path.parent / params["urdf"]).resolve())
    params.update({k: v for k, v in overrides.items() if v is not None})
    if "contact_frame" not in params:
        raise ModelError(f"{path}: no contact_frame given")
    urdf = params.pop("urdf")
    frame = params.pop("contact_frame")
    name = params.pop("name", Path(path).stem)
    try:
        return RobotModel.from_urdf(urdf, frame, name=name, **params)
    except ModelError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:  # a malformed entry
        raise ModelError(f"{path}: malformed robot parameter file: {type(exc).__name__}: {exc}") from None

