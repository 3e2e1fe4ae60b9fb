"""A scenario's workpiece as files other simulators load: a URDF of the workpiece, an MJCF of robot + workpiece.

The surface ψ(x) of a scenario is a signed distance; a simulator wants solids. :func:`workpiece_solids`
turns each constraint row into one primitive solid whose boundary is the surface ψᵢ = 0 where the tool
can reach it, and whose inside is ψᵢ < 0:

- a :class:`~forcectl.task.surfaces.Plane` (a table, a wall): a box of half-extent ``extent`` (m) along
  the plane and ``thickness`` (m) behind it, its free face on the plane, centred on the plane's
  ``point`` (put that point under the path: the box is finite);
- a :class:`~forcectl.task.surfaces.PlaneSet` (a groove, an edge, a corner): one such box per plane (the
  union of the half-spaces ψᵢ < 0 is the solid; each box lies in its own half-space, so the union of the
  boxes is the solid near the contact);
- a :class:`~forcectl.task.surfaces.Sphere` with the robot outside (a ball): a sphere;
- a :class:`~forcectl.task.surfaces.Cylinder` with the robot outside (a post, a pipe): a cylinder of
  length 2·``extent`` centred on the axis point.

Refused, naming the surface and why (:class:`~forcectl.errors.ModelError`): the inside of a sphere (a
bowl) or of a cylinder (a bore) — a primitive solid is filled, the tool would be inside it — and a
custom surface (a function ψ, not a shape).

:func:`workpiece_urdf` writes the solids as one URDF robot with a single link ``workpiece`` (visual and
collision geometry, no mass, fixed where it is: load it as a fixed base). :func:`scene_mjcf` writes a
MuJoCo model (MJCF) of a robot model *and* the workpiece: the robot's kinematic chain, masses, inertias,
armature, viscous friction and joint limits as the :class:`~forcectl.model.robot.RobotModel` holds them
(so a simulator integrates the model the controller was designed on), a tool ball of radius
``tip_radius`` whose pole along the contact frame's z axis is the contact point x(q), and the workpiece
solids in the world body. Both are plain XML of the stable MJCF/URDF elements (no meshes), so that any
MuJoCo version compiles them; ``franka-sim`` loads the MJCF through ``$FR3_MJCF`` (docs/franka.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from forcectl.errors import ModelError
from forcectl.task.surfaces import Cylinder, Plane, PlaneSet, Sphere, Surface

__all__ = ["Solid", "workpiece_solids", "workpiece_urdf", "scene_mjcf", "frame_to", "rpy"]


@dataclass(frozen=True)
class Solid:
    """One primitive solid, world frame: ``kind`` box | sphere | cylinder.

    ``size``: box half-extents (x, y, z); sphere (radius,); cylinder (radius, half-length) along the
    local z axis. ``position`` (m) is the centre, ``rotation`` the 3×3 rotation of the local axes.
    """

    kind: str
    size: tuple[float, ...]
    position: np.ndarray
    rotation: np.ndarray


def frame_to(z: np.ndarray) -> np.ndarray:
    """A right-handed rotation whose third column is the unit vector along ``z``."""
    n = np.asarray(z, dtype=float) / np.linalg.norm(z)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(a, n)
    t1 /= np.linalg.norm(t1)
    return np.column_stack([t1, np.cross(n, t1), n])


def rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: roll absorbs the yaw
        return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """MuJoCo's (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = float(np.trace(R))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = ((R[k, j] - R[j, k]) / s, v[0], v[1], v[2])
    return tuple(float(x) for x in q)  # type: ignore[return-value]


def workpiece_solids(surface: Surface, *, extent: float = 0.5, thickness: float = 0.05) -> list[Solid]:
    """The primitive solids of ``surface`` (module docstring).

    Raises
    ------
    ModelError
        A bowl, a bore or a custom surface (no primitive solid has it as its boundary); ``extent`` or
        ``thickness`` not positive.
    """
    if not (math.isfinite(extent) and extent > 0):
        raise ModelError(f"workpiece extent must be a positive length (got {extent})")
    if not (math.isfinite(thickness) and thickness > 0):
        raise ModelError(f"workpiece thickness must be a positive length (got {thickness})")
    planes = [surface] if isinstance(surface, Plane) else list(surface.planes) if isinstance(surface, PlaneSet) else None
    if planes is not None:
        return [Solid("box", (extent, extent, thickness / 2), p.point - p.normal * thickness / 2, frame_to(p.normal))
                for p in planes]
    if isinstance(surface, Sphere) and surface.sign > 0:
        return [Solid("sphere", (surface.radius,), surface.center.copy(), np.eye(3))]
    if isinstance(surface, Cylinder) and surface.sign > 0:
        return [Solid("cylinder", (surface.radius, extent), surface.point.copy(), frame_to(surface.axis))]
    if isinstance(surface, (Sphere, Cylinder)):
        what = "the inside of a sphere (a bowl)" if isinstance(surface, Sphere) else "the inside of a cylinder (a bore)"
        raise ModelError(f"cannot export {what} as a solid: a primitive solid is filled and the tool would be "
                         f"inside it ({surface.describe()})")
    raise ModelError(f"cannot export {surface.describe().get('type', type(surface).__name__)!r} as a solid: only "
                     f"planes, plane sets (grooves, edges, corners), and spheres and cylinders with the robot "
                     f"outside have a primitive solid")


def _f(x: float) -> str:
    return repr(float(x) + 0.0)  # + 0.0: no '-0.0'


def _comment(x) -> str:
    return str(x).replace("--", "- -")


def _v(a) -> str:
    return " ".join(_f(x) for x in a)


def workpiece_urdf(surface: Surface, *, name: str = "workpiece", extent: float = 0.5,
                   thickness: float = 0.05) -> str:
    """The workpiece as a URDF: one massless link ``workpiece`` with a visual and a collision per solid.

    Load it as a fixed base at the world origin (its geometry is in world coordinates).
    """
    solids = workpiece_solids(surface, extent=extent, thickness=thickness)
    lines = ['<?xml version="1.0"?>',
             f"<!-- written by forcectl scene: the workpiece of scenario {_comment(name)} ({_comment(surface.describe())}),",
             "     world frame, metres; load as a fixed base -->",
             f"<robot name={quoteattr(name + '-workpiece')}>",
             '  <link name="workpiece">']
    for i, s in enumerate(solids):
        r, p, y = rpy(s.rotation)
        if s.kind == "box":
            geom = f'<box size="{_v(2 * np.asarray(s.size))}"/>'
        elif s.kind == "sphere":
            geom = f'<sphere radius="{_f(s.size[0])}"/>'
        else:
            geom = f'<cylinder radius="{_f(s.size[0])}" length="{_f(2 * s.size[1])}"/>'
        origin = f'<origin xyz="{_v(s.position)}" rpy="{_v((r, p, y))}"/>'
        lines += [f'    <visual name="solid{i}">{origin}<geometry>{geom}</geometry></visual>',
                  f'    <collision name="solid{i}">{origin}<geometry>{geom}</geometry></collision>']
    lines += ["  </link>", "</robot>", ""]
    return "\n".join(lines)


def _joint_axis(joint) -> np.ndarray:
    kind = joint.shortname()
    axes = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
    if kind in axes:
        return np.array(axes[kind])
    if kind == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, dtype=float)
    raise ModelError(f"scene_mjcf writes revolute joints only, not {kind}")


def scene_mjcf(robot, surface: Surface | None, *, name: str = "scene", extent: float = 0.5,
               thickness: float = 0.05, tip_radius: float = 0.01, friction: float = 1.0,
               timestep: float = 0.001) -> str:
    """MJCF of ``robot`` (a :class:`~forcectl.model.robot.RobotModel`) and the workpiece (module docstring).

    Parameters
    ----------
    robot
        The robot model: bodies, inertias, armature, damping, limits and the contact frame come from it.
    surface
        The workpiece (``None``: the robot alone).
    extent, thickness
        Size of the exported solids (m), :func:`workpiece_solids`.
    tip_radius
        Radius of the tool ball (m); its centre lies ``tip_radius`` behind the contact frame along the
        frame's z axis (the tool axis), so the ball's pole is the contact point.
    friction
        Coulomb coefficient of the tool ball and the workpiece (MuJoCo takes the larger of the two); 0
        makes both frictionless (``condim`` 1).
    timestep
        MuJoCo's step (s).

    Raises
    ------
    ModelError
        A joint that is not revolute, a contact frame fixed to the world, a bad size, an unexportable surface.
    """
    if not (math.isfinite(tip_radius) and tip_radius > 0):
        raise ModelError(f"tool-ball radius must be positive (got {tip_radius})")
    if not (math.isfinite(friction) and friction >= 0):
        raise ModelError(f"friction must be >= 0 (got {friction})")
    if not (math.isfinite(timestep) and timestep > 0):
        raise ModelError(f"timestep must be positive (got {timestep})")
    pm = robot.model
    solids = [] if surface is None else workpiece_solids(surface, extent=extent, thickness=thickness)
    frame = pm.frames[robot.frame_id]
    if frame.parentJoint == 0:
        raise ModelError(f"{robot.name}: contact frame {robot.contact_frame!r} is fixed to the world")
    body_name = {}
    for f in pm.frames:  # the link a joint moves: the first body frame on it
        if str(f.type).endswith("BODY") and f.parentJoint not in body_name:
            body_name[f.parentJoint] = f.name
    children: dict[int, list[int]] = {}
    for i in range(1, pm.njoints):
        children.setdefault(int(pm.parents[i]), []).append(i)
    # frictionless: MuJoCo's normal-only contact (condim 1), as forcectl's own MuJoCo plant
    contact = f'friction="{_f(friction)} 0.005 0.0001"' + (' condim="1"' if friction == 0 else "")
    g = np.asarray(pm.gravity.linear, dtype=float)
    out = ['<?xml version="1.0"?>',
           f"<!-- written by forcectl scene: robot {robot.name} (from {robot.name}'s RobotModel: inertias, "
           f"armature, damping, limits) and the workpiece of scenario {_comment(name)} -->",
           f"<mujoco model={quoteattr(name)}>",
           '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
           f'  <option timestep="{_f(timestep)}" gravity="{_v(g)}" integrator="implicitfast" cone="elliptic"/>',
           "  <worldbody>"]
    for i, s in enumerate(solids):
        if s.kind == "box":
            geom = f'type="box" size="{_v(s.size)}"'
        elif s.kind == "sphere":
            geom = f'type="sphere" size="{_f(s.size[0])}"'
        else:
            geom = f'type="cylinder" size="{_v(s.size)}"'
        out.append(f'    <geom name="workpiece{i}" {geom} pos="{_v(s.position)}" quat="{_v(_quat(s.rotation))}" '
                   f'{contact} rgba="0.6 0.5 0.4 1"/>')

    def body(i: int, depth: int) -> None:
        ind = "  " * depth
        M = pm.jointPlacements[i]
        Y = pm.inertias[i]
        I = np.asarray(Y.inertia, dtype=float)
        iv = pm.joints[i].idx_v
        lo, hi = float(robot.lower[iv]), float(robot.upper[iv])
        rng = f' range="{_f(lo)} {_f(hi)}"' if math.isfinite(lo) and math.isfinite(hi) else ""
        out.append(f'{ind}<body name={quoteattr(body_name.get(i, pm.names[i] + "_body"))} '
                   f'pos="{_v(M.translation)}" quat="{_v(_quat(np.asarray(M.rotation)))}">')
        mass = max(float(Y.mass), 1e-9)
        out.append(f'{ind}  <inertial pos="{_v(Y.lever)}" mass="{_f(mass)}" '
                   f'fullinertia="{_v((I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))}"/>')
        out.append(f'{ind}  <joint name={quoteattr(pm.names[i])} type="hinge" axis="{_v(_joint_axis(pm.joints[i]))}"'
                   f' armature="{_f(robot.armature[iv])}" damping="{_f(robot.damping[iv])}"{rng}/>')
        if i == frame.parentJoint:
            P = frame.placement
            R = np.asarray(P.rotation)
            c = np.asarray(P.translation) - tip_radius * R[:, 2]
            out.append(f'{ind}  <geom name="tool_ball" type="sphere" size="{_f(tip_radius)}" pos="{_v(c)}" '
                       f'{contact} mass="0" rgba="0.8 0.8 0.8 1"/>')
            out.append(f'{ind}  <site name={quoteattr(robot.contact_frame)} pos="{_v(P.translation)}" '
                       f'quat="{_v(_quat(R))}"/>')
        for c_ in children.get(i, []):
            body(c_, depth + 1)
        out.append(f"{ind}</body>")

    for i in children.get(0, []):
        body(i, 2)
    out += ["  </worldbody>", "</mujoco>", ""]
    return "\n".join(out)
