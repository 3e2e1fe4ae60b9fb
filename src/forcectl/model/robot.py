"""Robot model: a Pinocchio model with a named contact frame.

:class:`RobotModel` answers every kinematic and dynamic question the controllers, plants and
analysis tools ask of a rigid manipulator with revolute joints,

    H(q) q̈ + C(q, q̇) q̇ + D q̇ + g(q) = τ + J_φᵀ(q) λ            (paper eq. 1)

H includes the reflected motor inertia (Pinocchio's ``armature``); C is the Christoffel-form
Coriolis matrix (Pinocchio's ``computeCoriolisMatrix``), so C(q,x)y = C(q,y)x (Property 2.3) and
Ḣ − 2C is skew (Property 2.2). D is the diagonal viscous friction, kept out of Pinocchio's own
``damping`` so it is never counted twice.

Joints: revolute joints as they are; *continuous* joints (URDF ``type="continuous"``, which
Pinocchio models as a unit complex number, nq = 2, nv = 1) are read as revolute joints without
position limits (q ∈ R in rad, limits ±inf), so nq = nv = n holds for the controllers; *prismatic*
and every other joint type are refused, naming the joint, unless the joint is locked
(``locked_joints``: kept at a given value by Pinocchio's ``buildReducedModel``, its link's inertia
lumped into the parent). A *tool* is an operational frame added to the Pinocchio model at an offset
(translation, rotation) from ``contact_frame``; its origin becomes the contact point.
"""
from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import metadata, resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pinocchio as pin
import yaml

from forcectl.errors import DependencyError, JointLimitError, ModelError, UnreachableError
from forcectl.model.inertia import pseudo_inertia

__all__ = ["IKBranch", "RobotModel", "load_robot", "load_robot_spec", "builtin_robots", "resolve_urdf", "robot_parameters",
           "PARAMETER_KEYS"]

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
    posture
        Reference posture (rad) of a redundant arm: the joint reference holds it in the null space of
        the task (:mod:`forcectl.task.redundancy`). ``None``: the seed of the default branch.
    locked_joints
        Joints removed from the model and kept at the given value (rad, or m for a prismatic joint).
    continuous_joints
        Names of the URDF's continuous joints, modelled as revolute joints without limits.
    tool
        The tool offset from the URDF frame, ``{"parent": frame, "translation": [..], "rpy": [..]}``
        (``None``: the contact point is the origin of ``contact_frame`` itself).
    default_gains
        The controller gains the robot's parameter file suggests (used where a scenario sets none).
    """

    model: pin.Model
    contact_frame: str
    damping: np.ndarray | None = None
    coulomb_friction: np.ndarray | None = None
    torque_limits: np.ndarray | None = None
    #: the robot's own limit on |dτ/dt| per joint (N·m/s; inf = none given): what a robot controller such as
    #: ``forcectl serve`` enforces on the commands it takes (the plants do not use it)
    torque_rate_limits: np.ndarray | None = None
    encoder_resolution: float = 0.0
    branches: dict[str, IKBranch] = field(default_factory=dict)
    default_branch: str | None = None
    name: str = "robot"
    source: str = ""
    posture: np.ndarray | None = None
    locked_joints: dict[str, float] = field(default_factory=dict)
    continuous_joints: list[str] = field(default_factory=list)
    tool: dict[str, Any] | None = None
    default_gains: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = self.model
        _check_joint_types(m, self.name)
        _check_inertias(m, self.name)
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
        self.torque_rate_limits = self._vec(self.torque_rate_limits, np.inf, "torque_rate_limits")
        m.damping[:] = 0.0  # D is applied explicitly; never twice
        m.friction[:] = 0.0
        self.D = np.diag(self.damping)
        self.lower = np.array(m.lowerPositionLimit, dtype=float)
        self.upper = np.array(m.upperPositionLimit, dtype=float)
        self.joint_names = [m.names[i] for i in range(1, m.njoints)]
        self.data = m.createData()
        self._iu = np.triu_indices(self.n, 1)
        if self.posture is not None:
            self.posture = self._vec(self.posture, 0.0, "posture")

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
        torque_rate_limits: Sequence[float] | float | None = None,
        encoder_resolution: float = 0.0,
        branches: Mapping[str, Mapping[str, Any]] | None = None,
        default_branch: str | None = None,
        name: str | None = None,
        tool: Mapping[str, Any] | None = None,
        locked_joints: Mapping[str, float] | None = None,
        posture: Sequence[float] | None = None,
        gains: Mapping[str, Any] | None = None,
        inertias: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> "RobotModel":
        """Build a model from a URDF file.

        Parameters
        ----------
        urdf
            Path of the URDF file.
        contact_frame
            Name of a frame of the URDF (a link or joint name); with ``tool``, the frame the tool
            is mounted on.
        armature, damping, coulomb_friction, torque_limits, encoder_resolution
            Per-joint parameters (one number for all joints, or one per joint after locking):
            reflected motor inertia (kg·m²; default 0), viscous friction D (N·m·s/rad; default
            the URDF's ``<dynamics damping>``), Coulomb friction (N·m; default the URDF's
            ``<dynamics friction>``), actuator limits (N·m; default the URDF's ``effort``, 0 or
            missing = none), encoder step (rad; default 0, ideal).
        torque_rate_limits
            The robot controller's limit on |dτ/dt| (N·m/s, one or per joint; default none), enforced by
            ``forcectl serve`` on the commands it takes (not by the plants).
        branches, default_branch
            Inverse-kinematics branches ``{name: {seed: [...], joint: name, sign: ±1}}`` and the
            one used when none is asked for (default: the first).
        name
            Label for reports (default: the file's stem).
        tool
            ``{translation: [x, y, z] (m), rpy: [roll, pitch, yaw] (rad, default 0), name: str
            (default "tool")}``: an operational frame added at this offset, expressed in
            ``contact_frame``; it becomes the contact frame.
        locked_joints
            ``{joint: value}``: joints kept at ``value`` (rad; m for a prismatic joint) and removed
            from the model (Pinocchio ``buildReducedModel``).
        posture
            Null-space reference posture of a redundant arm (rad, one per unlocked joint).
        gains
            Suggested controller gains (stored as :attr:`default_gains`).
        inertias
            ``{joint: {mass: kg, com: [x, y, z] m, inertia: 3 × 3 kg·m² about the centre of mass}}``
            in the joint's frame: replaces the URDF's inertia of the link that joint moves (after
            locking; e.g. identified by ``forcectl identify``). Each must be physically consistent.

        Raises
        ------
        ModelError
            A missing or unparsable file, an unknown frame or joint name, a prismatic (or other
            unsupported) joint that is not locked, a parameter of the wrong length.
        """
        path = Path(urdf)
        if not path.is_file():
            raise ModelError(f"URDF file not found: {path}")
        label = name or path.stem
        try:
            text = path.read_text()
            model = pin.buildModelFromXML(text)
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError
            raise ModelError(f"cannot parse URDF {path}: {exc}") from exc
        continuous = _continuous_joints(model)
        if continuous:
            model = _rebuild_continuous_as_revolute(text, continuous, path)
        locked = {str(k): float(v) for k, v in (locked_joints or {}).items()}
        if locked:
            model = _lock_joints(model, locked, label, path)
        continuous = [j for j in continuous if j not in locked]
        frame = contact_frame
        tool_desc = None
        if tool is not None:
            frame, tool_desc = _add_tool_frame(model, contact_frame, tool, label)
        if damping is None:
            damping = np.array(model.damping, dtype=float)
        if coulomb_friction is None:
            coulomb_friction = np.array(model.friction, dtype=float)
        _check_joint_types(model, label)
        if inertias:
            _set_inertias(model, inertias, label)
        if armature is not None:
            a = np.asarray(armature, dtype=float).reshape(-1)
            if a.size not in (1, model.nv):
                raise ModelError(f"{label}: armature has {a.size} entries, the robot has {model.nv} joints")
            model.armature[:] = a if a.size == model.nv else np.full(model.nv, float(a[0]))
        robot = cls(
            model=model,
            contact_frame=frame,
            damping=damping,
            coulomb_friction=coulomb_friction,
            torque_limits=None if torque_limits is None else np.asarray(torque_limits, dtype=float),
            torque_rate_limits=None if torque_rate_limits is None else np.asarray(torque_rate_limits, dtype=float),
            encoder_resolution=float(encoder_resolution),
            name=label,
            source=str(path),
            locked_joints=locked,
            continuous_joints=continuous,
            tool=tool_desc,
            default_gains=dict(gains or {}),
        )
        robot.branches = {k: robot._branch(v) for k, v in (branches or {}).items()}
        robot.default_branch = default_branch or (next(iter(robot.branches)) if robot.branches else None)
        if robot.default_branch is not None and robot.default_branch not in robot.branches:
            raise ModelError(f"{label}: default_branch {robot.default_branch!r} is not one of {list(robot.branches)}")
        if posture is not None:
            robot.posture = robot._vec(posture, 0.0, "posture")
        return robot

    def reference_posture(self, branch: str | None = None) -> np.ndarray:
        """The null-space posture: :attr:`posture`, else the seed of ``branch`` (or the default
        branch), else the model's neutral configuration (rad)."""
        if self.posture is not None:
            return self.posture.copy()
        br = self.branches.get(branch or self.default_branch or "")
        return br.seed.copy() if br is not None else np.array(pin.neutral(self.model), dtype=float)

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
        for name in ("damping", "coulomb_friction", "torque_limits", "torque_rate_limits", "D", "lower", "upper"):
            setattr(new, name, np.array(getattr(self, name), copy=True))
        if self.posture is not None:
            new.posture = self.posture.copy()
        new.locked_joints = dict(self.locked_joints)
        new.continuous_joints = list(self.continuous_joints)
        new.default_gains = copy.deepcopy(self.default_gains)
        new.tool = copy.deepcopy(self.tool)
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
            "joints": list(self.joint_names),
            "locked_joints": dict(self.locked_joints),
            "continuous_joints": list(self.continuous_joints),
            "tool": self.tool,
            "posture": None if self.posture is None else self.posture.tolist(),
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
            else:  # no step along dq lowers the residual (near a singular pose): damp more, stay at q
                if mu > 1e6:
                    break
                mu *= 100.0
                continue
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


# ---------------------------------------------------------------------- joints, tools, locking
#: Pinocchio joint models forcectl takes as they are (one-DOF revolute, any axis)
_REVOLUTE = {"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"}
#: Pinocchio's continuous (unbounded revolute) joints: nq = 2 (cos, sin), nv = 1
_CONTINUOUS = {"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"}
_PRISMATIC = {"JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"}


def _check_joint_types(model: pin.Model, label: str) -> None:
    """Refuse every joint that is not a one-DOF revolute joint, naming it."""
    for i in range(1, model.njoints):
        kind = model.joints[i].shortname()
        if kind in _REVOLUTE:
            continue
        jname = model.names[i]
        if kind in _PRISMATIC:
            raise ModelError(f"{label}: joint {jname!r} is prismatic; forcectl models revolute joints only (q in "
                             f"rad, the gain conditions and encoders in rad). Lock it at a value (m) with "
                             f"locked_joints: {{{jname}: VALUE}} in the robot parameter file")
        raise ModelError(f"{label}: joint {jname!r} is of type {kind}; forcectl models one-DOF revolute joints "
                         f"only (lock it with locked_joints, or make it fixed in the URDF)")


def _set_inertias(model: pin.Model, inertias: Mapping[str, Mapping[str, Any]], label: str) -> None:
    """Replace the inertia of the body each named joint moves (``inertias`` of a parameter file)."""
    if not isinstance(inertias, Mapping):
        raise ModelError(f"{label}: inertias must be a mapping {{joint: {{mass, com, inertia}}}}")
    names = [model.names[i] for i in range(1, model.njoints)]
    for jn, spec in inertias.items():
        if jn not in names:
            raise ModelError(f"{label}: inertias names {jn!r}, which is not a joint of the model ({names})")
        if not isinstance(spec, Mapping) or set(spec) != {"mass", "com", "inertia"}:
            raise ModelError(f"{label}: inertias.{jn} needs exactly the keys mass, com, inertia")
        mass = float(spec["mass"])
        com = np.asarray(spec["com"], dtype=float).reshape(-1)
        inertia = np.asarray(spec["inertia"], dtype=float)
        if com.size != 3 or inertia.shape != (3, 3):
            raise ModelError(f"{label}: inertias.{jn}: com needs 3 numbers and inertia a 3 × 3 matrix")
        if not (np.all(np.isfinite(com)) and np.all(np.isfinite(inertia)) and math.isfinite(mass)):
            raise ModelError(f"{label}: inertias.{jn} must be finite")
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(inertia).max()))):
            raise ModelError(f"{label}: inertias.{jn}.inertia must be symmetric")
        Y = pin.Inertia(mass, com, 0.5 * (inertia + inertia.T))
        ev = np.linalg.eigvalsh(pseudo_inertia(Y.toDynamicParameters()))
        if not (mass > 0 and ev[0] > 0):
            raise ModelError(f"{label}: inertias.{jn} is not physically consistent (mass {mass:g} kg, smallest "
                             f"pseudo-inertia eigenvalue {ev[0]:.3g}; both must be > 0)")
        model.inertias[model.getJointId(jn)] = Y


def _continuous_joints(model: pin.Model) -> list[str]:
    return [model.names[i] for i in range(1, model.njoints) if model.joints[i].shortname() in _CONTINUOUS]


def _rebuild_continuous_as_revolute(text: str, names: list[str], path: Path) -> pin.Model:
    """The URDF's continuous joints as revolute joints with position limits ±inf.

    Pinocchio models a continuous joint by (cos q, sin q) (nq = 2, nv = 1); the controllers need
    nq = nv. A revolute joint with unbounded limits is the same mechanism with the angle q ∈ R as its
    coordinate (the angle is not wrapped: after a full turn q is 2π, not 0).
    """
    root = ET.fromstring(text)
    for j in root.iter("joint"):
        if j.get("name") in names and j.get("type") == "continuous":
            j.set("type", "revolute")
            lim = j.find("limit")
            if lim is None:
                lim = ET.SubElement(j, "limit", {"effort": "0", "velocity": "0"})
            lim.set("lower", "-1e300")
            lim.set("upper", "1e300")
    try:
        model = pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))
    except Exception as exc:  # pragma: no cover - the same file parsed a moment ago
        raise ModelError(f"cannot parse URDF {path} with its continuous joints as revolute: {exc}") from exc
    for jn in names:
        iq = model.joints[model.getJointId(jn)].idx_q
        model.lowerPositionLimit[iq] = -np.inf
        model.upperPositionLimit[iq] = np.inf
    return model


def _lock_joints(model: pin.Model, locked: Mapping[str, float], label: str, path: Path) -> pin.Model:
    """Pinocchio's ``buildReducedModel``: ``locked`` joints kept at their value, inertias lumped."""
    q_ref = np.array(pin.neutral(model), dtype=float)
    ids = []
    for jn, value in locked.items():
        if not model.existJointName(jn):
            names = [model.names[i] for i in range(1, model.njoints)]
            raise ModelError(f"{label}: locked_joints names {jn!r}, which is not a joint of {path.name} ({names})")
        jid = model.getJointId(jn)
        jm = model.joints[jid]
        if jm.nv != 1:
            raise ModelError(f"{label}: locked joint {jn!r} has {jm.nv} DOF; only one-DOF joints can be locked here")
        if not math.isfinite(value):
            raise ModelError(f"{label}: locked_joints.{jn} must be a finite number (got {value})")
        if jm.shortname() in _CONTINUOUS:
            q_ref[jm.idx_q:jm.idx_q + 2] = [math.cos(value), math.sin(value)]
        else:
            lo, hi = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
            if lo < hi and not (lo - 1e-12 <= value <= hi + 1e-12):
                raise ModelError(f"{label}: locked_joints.{jn} = {value} is outside the joint's limits [{lo}, {hi}]")
            q_ref[jm.idx_q] = value
        ids.append(jid)
    return pin.buildReducedModel(model, sorted(ids), q_ref)


def _add_tool_frame(model: pin.Model, parent: str, tool: Mapping[str, Any], label: str) -> tuple[str, dict[str, Any]]:
    """Add the tool as an operational frame at ``translation``/``rpy`` from frame ``parent``."""
    unknown = set(tool) - {"translation", "rpy", "name"}
    if unknown:
        raise ModelError(f"{label}: tool has unknown keys {sorted(unknown)}; known: translation, rpy, name")
    if not model.existFrame(parent):
        names = [f.name for f in model.frames]
        raise ModelError(f"{label}: no frame named {parent!r} to mount the tool on; frames are {names}")
    t = np.asarray(tool.get("translation", [0.0, 0.0, 0.0]), dtype=float).reshape(-1)
    rpy = np.asarray(tool.get("rpy", [0.0, 0.0, 0.0]), dtype=float).reshape(-1)
    if t.size != 3 or rpy.size != 3 or not (np.all(np.isfinite(t)) and np.all(np.isfinite(rpy))):
        raise ModelError(f"{label}: tool.translation (m) and tool.rpy (rad) need three finite numbers each")
    fname = str(tool.get("name", "tool"))
    if model.existFrame(fname):
        raise ModelError(f"{label}: tool.name {fname!r} is already a frame of the model; choose another name")
    pid = model.getFrameId(parent)
    pf = model.frames[pid]
    offset = pin.SE3(pin.rpy.rpyToMatrix(rpy), t)
    model.addFrame(pin.Frame(fname, pf.parentJoint, pid, pf.placement * offset, pin.FrameType.OP_FRAME))
    return fname, {"parent": parent, "name": fname, "translation": t.tolist(), "rpy": rpy.tolist()}


# ---------------------------------------------------------------------- parameter files
#: every key of a robot parameter file, with its meaning (the loader rejects any other)
PARAMETER_KEYS: dict[str, str] = {
    "urdf": "the robot's URDF: a path relative to the parameter file, or DIST://PATH, a file shipped by the "
            "installed Python distribution DIST (e.g. example-robot-data://ur_description/urdf/ur5_robot.urdf)",
    "contact_frame": "frame (link or joint name) whose origin is the contact point; with `tool`, the frame the "
                     "tool is mounted on",
    "tool": "{translation: [x, y, z] m, rpy: [r, p, y] rad (default 0), name (default tool)}: an operational "
            "frame at this offset from contact_frame, in contact_frame's axes; it becomes the contact point",
    "locked_joints": "{joint: value}: joints kept at value (rad, or m for prismatic) and removed from the model",
    "armature": "reflected motor inertia per joint, kg m^2 (one number or one per joint); default 0",
    "damping": "viscous friction D per joint, N m s/rad; default the URDF's <dynamics damping>",
    "coulomb_friction": "Coulomb friction per joint, N m (plants only); default the URDF's <dynamics friction>",
    "torque_limits": "actuator limits per joint, N m; default the URDF's effort limits (0 = none)",
    "torque_rate_limits": "the robot controller's limit on |d tau/dt| per joint, N m/s (one or per joint), enforced "
                          "by `forcectl serve` on the commands it takes; default none (serve then uses 1000 N m/s, "
                          "libfranka's)",
    "encoder_resolution": "encoder step, rad (informational; sensors.encoder.resolution sets the simulated one)",
    "branches": "{name: {seed: [q...] rad, joint: name, sign: +1|-1}}: IK branches (seed, and the sign a joint "
                "must keep)",
    "default_branch": "the branch used when robot.branch is not given; default the first",
    "posture": "null-space reference posture of a redundant arm, rad; default the default branch's seed",
    "gains": "controller gains used where the scenario's controller section does not set them "
             "(Lambda, K_R, k_d, k_f, xi, beta)",
    "inertias": "{joint: {mass: kg, com: [x, y, z] m, inertia: [[3 x 3]] kg m^2 about the centre of mass}}: the "
                "link inertias in each joint's frame, replacing the URDF's (written by forcectl identify)",
    "name": "label for reports; default the file's stem",
    "notes": "free text (ignored): assumptions and provenance",
}


def resolve_urdf(value: str, base: Path) -> Path:
    """The URDF file named by a parameter file's ``urdf`` entry.

    ``DIST://PATH`` names the file ``PATH`` shipped by the installed Python distribution ``DIST``
    (the first of its files whose path ends with ``PATH``); anything else is a path, relative to
    ``base`` (the parameter file's folder) unless absolute.

    Raises
    ------
    DependencyError
        ``DIST`` is not installed (the message says how to install it).
    ModelError
        No such file.
    """
    if "://" in value:
        dist, rel = value.split("://", 1)
        try:
            d = metadata.distribution(dist)
        except metadata.PackageNotFoundError:
            raise DependencyError(f"the robot's URDF {value!r} is shipped by the Python package {dist!r}, which is "
                                  f"not installed: pip install 'forcectl[robots]' (or pip install {dist})") from None
        rel = rel.strip("/")
        for f in d.files or []:
            fs = str(f).replace("\\", "/")
            if fs == rel or fs.endswith("/" + rel):
                return Path(str(d.locate_file(f))).resolve()
        raise ModelError(f"the package {dist!r} ({d.version}) ships no file {rel!r}")
    p = Path(value).expanduser()
    return (p if p.is_absolute() else base / p).resolve()


def robot_parameters(spec: str | Path) -> tuple[dict[str, Any], Path]:
    """The parameter mapping of a robot (built-in name, parameter YAML or bare URDF) and its file.

    The ``urdf`` entry comes back resolved (an absolute path); no model is built. Used by
    :func:`load_robot` and by the scenario loader (for the robot's default gains).

    Raises
    ------
    ModelError
        Unknown robot, unreadable file, an unknown key, or a missing ``urdf``.
    DependencyError
        The URDF is shipped by a package that is not installed.
    """
    spec_s = str(spec)
    root = resources.files("forcectl") / "robots"
    builtin = root / f"{spec_s}.yaml"
    if "/" not in spec_s and "\\" not in spec_s and builtin.is_file():
        path = Path(str(builtin))
    else:
        path = Path(spec_s).expanduser()
        if not path.is_file():
            raise ModelError(f"unknown robot {spec_s!r}: not a built-in ({', '.join(builtin_robots())}) and no such "
                             f"file")
    if path.suffix.lower() == ".urdf":
        return {"urdf": str(path.resolve())}, path
    # a study builds the same robot for every run: the file is parsed once per content (path, size, mtime)
    try:
        st = path.stat()
        key: tuple | None = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None
    hit = _PARAMS_CACHE.get(key) if key is not None else None
    if hit is not None:
        return copy.deepcopy(hit), path
    params, path = _read_parameters(path)
    if key is not None:
        if len(_PARAMS_CACHE) >= 64:
            _PARAMS_CACHE.clear()
        _PARAMS_CACHE[key] = copy.deepcopy(params)
    return params, path


#: parsed robot parameter files of this process (robot_parameters), by (path, size, mtime)
_PARAMS_CACHE: dict[tuple, dict[str, Any]] = {}


def _read_parameters(path: Path) -> tuple[dict[str, Any], Path]:
    from forcectl.util.yamlio import load, read_text  # duplicated keys, binary or non-UTF-8 files: errors naming the file

    params = load(read_text(path, "robot parameter", ModelError), str(path), ModelError) or {}
    if not isinstance(params, dict):
        raise ModelError(f"{path}: a robot parameter file must be a mapping of keys ({', '.join(PARAMETER_KEYS)})")
    unknown = sorted(str(k) for k in set(params) - set(PARAMETER_KEYS))
    if unknown:
        raise ModelError(f"{path}: unknown keys {unknown}; known: {', '.join(PARAMETER_KEYS)}")
    if "urdf" not in params:
        raise ModelError(f"{path}: robot parameter file needs a 'urdf' key")
    params["urdf"] = str(resolve_urdf(str(params["urdf"]), path.parent))
    return params, path


def builtin_robots() -> list[str]:
    """Names of the robots shipped inside the package (``robot.model: NAME``)."""
    root = resources.files("forcectl") / "robots"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _check_inertias(model: Any, label: str) -> None:
    """Refuse a body whose inertial parameters no physical body has: a mass < 0 or not finite, a
    rotational inertia (about the centre of mass) that is not finite, not symmetric or not positive
    semi-definite (the mass matrix H(q) of such a robot is not positive definite, eq. (1))."""
    for i in range(1, model.njoints):
        body = model.inertias[i]
        where = f"{label}: the body moved by joint {model.names[i]!r}"
        mass = float(body.mass)
        if not np.isfinite(mass) or mass < 0:
            raise ModelError(f"{where} has mass {mass:g} kg; a mass must be finite and >= 0 (check the URDF's "
                             f"<inertial><mass value=.../> of its links)")
        inertia = np.asarray(body.inertia, dtype=float)
        lever = np.asarray(body.lever, dtype=float)
        if not (np.all(np.isfinite(inertia)) and np.all(np.isfinite(lever))):
            raise ModelError(f"{where} has a non-finite inertia or centre of mass (check the URDF's <inertial>)")
        scale = max(1.0, float(np.abs(inertia).max()))
        if np.abs(inertia - inertia.T).max() > 1e-9 * scale:
            raise ModelError(f"{where} has a non-symmetric rotational inertia {inertia.tolist()}")
        low = float(np.linalg.eigvalsh(inertia).min())
        if low < -1e-9 * scale:
            raise ModelError(f"{where} has a rotational inertia with a negative principal moment ({low:.4g} kg m^2): "
                             f"no body has one (check ixx, iyy, izz, ixy, ixz, iyz of the URDF's <inertia>)")


def load_robot(spec: str | Path, **overrides: Any) -> RobotModel:
    """Load a robot by built-in name (``"a465_3dof"``, ``"ur5"``, ``"panda"``) or from a robot
    parameter YAML / URDF path.

    A robot parameter file is a YAML mapping with these keys (:data:`PARAMETER_KEYS`; any other is
    an error). Units are SI, angles in rad; per-joint entries take one number for all joints or one
    per joint, in the order of the model after locking:

    ``urdf`` (required)
        The URDF: a path relative to the parameter file (or absolute), or ``DIST://PATH``, a file
        shipped by the installed Python distribution ``DIST`` (the built-in ``ur5`` and ``panda``
        use ``example-robot-data://...``, from the ``robots`` extra).
    ``contact_frame`` (required, unless given as an override)
        The frame whose origin is the contact point; with ``tool``, the frame the tool is on.
    ``tool``
        ``{translation: [x, y, z], rpy: [r, p, y], name: tool}``: an operational frame at this
        offset (m, rad; expressed in ``contact_frame``) becomes the contact point. Default: none.
    ``locked_joints``
        ``{joint: value}``: joints held at ``value`` (rad; m for prismatic) and removed from the
        model by Pinocchio's ``buildReducedModel`` (their links' inertia lumped into the parent).
    ``armature``
        Reflected motor inertia (kg·m²), added to the diagonal of H. Default 0.
    ``damping``
        Viscous friction D (N·m·s/rad). Default: the URDF's ``<dynamics damping>``.
    ``coulomb_friction``
        Coulomb friction (N·m), applied by plants only. Default: the URDF's ``<dynamics friction>``.
    ``torque_limits``
        Actuator limits (N·m). Default: the URDF's ``effort`` (0 or missing: unlimited).
    ``encoder_resolution``
        Encoder step (rad). Default 0 (ideal).
    ``branches``
        ``{name: {seed: [...], joint: NAME, sign: ±1}}``: IK branches; the seed starts the IK and,
        with ``joint``/``sign``, a solution must keep that joint's sign.
    ``default_branch``
        The branch used when the scenario's ``robot.branch`` is not given. Default: the first.
    ``posture``
        A redundant arm's null-space reference posture (rad). Default: the default branch's seed.
    ``gains``
        Controller gains (``Lambda, K_R, k_d, k_f, xi, beta``) used where the scenario's
        ``controller`` section does not set them.
    ``inertias``
        ``{joint: {mass, com, inertia}}``: link inertias (kg; m; 3 × 3 kg·m² about the centre of
        mass, in the joint frame) replacing the URDF's; each must be physically consistent.
        ``forcectl identify`` writes them.
    ``name``, ``notes``
        A label for reports (default: the file's stem); free text (ignored).

    A bare ``.urdf`` path is also accepted (then ``contact_frame`` must come as an override).
    Keyword ``overrides`` (``contact_frame``, ``tool``, ...; ``None`` values ignored) replace the
    file's entries.

    Raises
    ------
    ModelError
        An unknown robot, a bad key or value (the message names the file and the key).
    DependencyError
        The URDF comes from a package that is not installed.
    """
    params, path = robot_parameters(spec)
    params.update({k: v for k, v in overrides.items() if v is not None})
    params.pop("notes", None)
    if "contact_frame" not in params:
        raise ModelError(f"{path}: no contact_frame given")
    urdf = params.pop("urdf")
    frame = params.pop("contact_frame")
    name = params.pop("name", Path(path).stem)
    try:
        return RobotModel.from_urdf(urdf, frame, name=name, **params)
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:  # a malformed entry
        raise ModelError(f"{path}: malformed robot parameter file: {type(exc).__name__}: {exc}") from None


def load_robot_spec(spec: Any) -> RobotModel:
    """The robot of a scenario's ``robot`` section (its ``model``, ``contact_frame`` and ``tool``), as
    :func:`forcectl.sim.experiment.build` loads it for the controller and the plant."""
    tool = getattr(spec, "tool", None)
    return load_robot(spec.model, contact_frame=spec.contact_frame, tool=None if tool is None else tool.model_dump())
