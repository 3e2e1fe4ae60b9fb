"""The report's 3D scene: the robot, the surface, the paths and the force vectors, as meshcat commands.

The robot is drawn by Pinocchio's own :class:`pinocchio.visualize.MeshcatVisualizer` from the
URDF's visual geometry. Mesh files are resolved as a ROS tool would: ``package://PKG/PATH`` in
every folder above the URDF and on ``ROS_PACKAGE_PATH`` (the share folder of an installed package
such as example-robot-data holds ``example-robot-data/robots/...``), ``DIST://PATH`` as a file of
the installed Python distribution ``DIST`` (:func:`forcectl.model.robot.resolve_urdf`), anything
else relative to the URDF. A mesh that cannot be found is left out and named in
:attr:`SceneSpec.missing` (the page shows a note over the view); the arm is then also drawn as
primitives so it stays whole. Where the URDF has no visual geometry (the built-in A465 has none)
the arm is drawn as clear primitives attached to the joints: a sphere at every joint axis and a
cylinder from each joint to the next one (the last one ends at the contact frame). Meshes are sent
as triangle lists (float32 vertices, the form Pinocchio's loader already holds), not as their
COLLADA text, which keeps the page several times smaller.

The surface is drawn as itself, as a triangle mesh: a square patch of a plane, the ball, a piece of
the pipe, the bowl (the part of the sphere below its rim, open on the side the tool comes from),
and for two planes (the groove) the two half-planes that meet at the edge. A floor grid lies on
z = 0. The camera frames the task: it looks at the path's centre from the free side, 45° off the
mean surface normal (so that a path on the surface is seen nearly face-on and the force arrow,
along the normal, from aside), from far enough to hold the path and the largest force arrow.

Nothing is sent to a server: the visualiser writes into :class:`_Recorder`, which keeps the
commands. The static ones (objects, colours) are packed as meshcat's viewer expects them
(msgpack); the moving ones (one rigid transform per visual geometry and display frame) are kept as
float32 arrays that the page applies with ``viewer.handle_command``.
"""
from __future__ import annotations

import base64
import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from forcectl.errors import DependencyError
from forcectl.model.robot import RobotModel

__all__ = ["RobotTrack", "SceneSpec", "build_scene", "primitive_geometry", "resolve_mesh", "surface_mesh",
           "camera_view", "VIEW_FOV_DEG"]

_log = logging.getLogger(__name__)

#: the vertical field of view of meshcat's camera (three.js PerspectiveCamera(75, ...))
VIEW_FOV_DEG = 75.0


def _meshcat():
    try:
        import meshcat
        import meshcat.geometry as mg
        import umsgpack
    except ImportError as exc:  # pragma: no cover - the report extra is part of the test extra
        raise DependencyError(
            f"the HTML report needs meshcat (pip install 'forcectl[report]'): {exc}") from None
    return meshcat, mg, umsgpack


class _Recorder:
    """A meshcat "window" that records the commands instead of sending them to a server."""

    def __init__(self) -> None:
        self.commands: list[Any] = []

    def send(self, command: Any) -> None:
        self.commands.append(command)


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.float32).tobytes()).decode("ascii")


# ----------------------------------------------------------------------------- robot geometry
def _package_dirs(urdf: Path) -> list[Path]:
    """Folders that may hold ``PKG`` of ``package://PKG/...``: every folder above the URDF, then
    ``ROS_PACKAGE_PATH`` and the ``share`` folders of ``AMENT_PREFIX_PATH``."""
    dirs = list(urdf.resolve().parents)
    for var, sub in (("ROS_PACKAGE_PATH", ""), ("AMENT_PREFIX_PATH", "share")):
        for d in os.environ.get(var, "").split(os.pathsep):
            if d:
                dirs.append(Path(d) / sub if sub else Path(d))
    return dirs


def resolve_mesh(filename: str, urdf: Path) -> Path | None:
    """The file a URDF's ``<mesh filename=...>`` names, or ``None`` when it cannot be found.

    ``package://PKG/PATH``: ``D/PKG/PATH`` for the first folder ``D`` of :func:`_package_dirs`
    that has it; ``file://PATH``: that path; ``DIST://PATH`` (an installed Python distribution):
    :func:`forcectl.model.robot.resolve_urdf`; otherwise a path relative to the URDF's folder.
    """
    from forcectl.errors import ForcectlError
    from forcectl.model.robot import resolve_urdf

    if filename.startswith("package://"):
        rel = filename[len("package://"):].lstrip("/")
        for d in _package_dirs(urdf):
            p = d / rel
            if p.is_file():
                return p.resolve()
        return None
    if filename.startswith("file://"):
        p = Path(filename[len("file://"):])
        return p if p.is_file() else None
    if "://" in filename:
        try:
            p = resolve_urdf(filename, urdf.parent)
        except ForcectlError:
            return None
        return p if p.is_file() else None
    p = Path(filename)
    p = p if p.is_absolute() else urdf.parent / p
    return p.resolve() if p.is_file() else None


def primitive_geometry(robot: RobotModel, radius: float = 0.03, *, arm: bool = True):
    """Clear primitives for a robot without visual geometry: joints as spheres, links as cylinders.

    Every joint gets a sphere of ``radius`` at its origin; every joint a cylinder (radius
    0.8·``radius``) from its origin to the origin of each child joint, or, for a joint without
    child, to the contact frame when that frame hangs from it. A short cylinder (the base) stands
    under the first joint. With ``arm=False`` only the tool is drawn: a thin cylinder from its
    joint to the contact frame when a tool offset sits there, and a red ball at the contact point
    (named ``tool_tip``).

    Returns
    -------
    pinocchio.GeometryModel
    """
    import coal
    import pinocchio as pin

    model = robot.model
    gm = pin.GeometryModel()
    colours = [np.array([0.93, 0.55, 0.15, 1.0]), np.array([0.25, 0.45, 0.85, 1.0])]

    def cylinder(name: str, joint: int, a: np.ndarray, b: np.ndarray, r: float, colour: np.ndarray) -> None:
        d = b - a
        L = float(np.linalg.norm(d))
        if L < 1e-6:
            return
        R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), d / L).toRotationMatrix()
        g = pin.GeometryObject(name, joint, pin.SE3(R, (a + b) / 2.0), coal.Cylinder(r, L))
        g.meshColor = colour
        gm.addGeometryObject(g)

    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(int(model.parents[j]), []).append(j)
    tip = robot.model.frames[robot.frame_id]
    if arm:
        for j in children.get(0, []):  # base pedestal under the first joint(s)
            top = np.array(model.jointPlacements[j].translation)
            cylinder(f"base_{j}", 0, top - np.array([0.0, 0.0, 0.12]), top, 1.6 * radius,
                     np.array([0.35, 0.35, 0.38, 1.0]))
        for j in range(1, model.njoints):
            colour = colours[j % 2]
            s = pin.GeometryObject(f"joint_{model.names[j]}", j, pin.SE3.Identity(), coal.Sphere(radius))
            s.meshColor = np.array([0.2, 0.2, 0.22, 1.0])
            gm.addGeometryObject(s)
            ends = [np.array(model.jointPlacements[c].translation) for c in children.get(j, [])]
            if not ends and int(tip.parentJoint) == j:
                ends = [np.array(tip.placement.translation)]
            for k, e in enumerate(ends):
                cylinder(f"link_{model.names[j]}_{k}", j, np.zeros(3), e, 0.8 * radius, colour)
    if int(tip.parentJoint) in children or not arm:  # the tool hangs from a joint that also has children
        cylinder("tool", int(tip.parentJoint), np.zeros(3), np.array(tip.placement.translation),
                 0.5 * radius, np.array([0.6, 0.6, 0.6, 1.0]))
    tool_ball = pin.GeometryObject("tool_tip", int(tip.parentJoint), tip.placement, coal.Sphere(0.5 * radius))
    tool_ball.meshColor = np.array([0.85, 0.1, 0.1, 1.0])
    gm.addGeometryObject(tool_ball)
    return gm


@dataclass
class _Geometry:
    model: Any  # pinocchio.GeometryModel
    source: str  # "urdf" | "primitives"
    missing: list[str] = field(default_factory=list)
    note: str = ""


#: colours of the URDF's links that give none (light and dark grey, alternating along the chain)
_LINK_COLOURS = [np.array([0.82, 0.83, 0.85, 1.0]), np.array([0.45, 0.47, 0.52, 1.0])]


def _visual_model(robot: RobotModel) -> _Geometry:
    """The URDF's visual geometry with its meshes resolved (:func:`resolve_mesh`), plus the tool;
    primitives where the URDF has none; missing meshes left out and named."""
    import pinocchio as pin

    src = Path(robot.source) if robot.source else None
    if src is None or src.suffix.lower() != ".urdf" or not src.is_file():
        return _Geometry(primitive_geometry(robot), "primitives", note="no URDF")
    try:
        tree = ET.parse(src)
    except (OSError, ET.ParseError) as exc:
        return _Geometry(primitive_geometry(robot), "primitives", note=f"URDF unreadable: {exc}")
    missing: list[str] = []
    n_visual = 0
    for link in tree.getroot().iter("link"):
        for vis in list(link.findall("visual")):
            n_visual += 1
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            name = mesh.get("filename", "")
            path = resolve_mesh(name, src)
            if path is None:
                missing.append(name)
                link.remove(vis)
            else:
                mesh.set("filename", str(path))
    if n_visual == 0:
        return _Geometry(primitive_geometry(robot), "primitives", note="the URDF has no visual geometry")
    try:
        gm = pin.buildGeomFromUrdfString(robot.model, ET.tostring(tree.getroot(), encoding="unicode"),
                                         pin.GeometryType.VISUAL)
    except Exception as exc:  # noqa: BLE001 - a mesh the loader cannot read: primitives, said on the page
        return _Geometry(primitive_geometry(robot), "primitives", missing=missing,
                         note=f"the URDF's visual geometry could not be loaded ({exc})")
    default = np.array([0.9, 0.9, 0.9, 1.0])
    for i, g in enumerate(gm.geometryObjects):
        if np.allclose(g.meshColor, default):  # no colour in the URDF
            g.meshColor = _LINK_COLOURS[int(g.parentJoint) % 2]
    extra = primitive_geometry(robot, arm=bool(missing) or gm.ngeoms == 0)
    for g in extra.geometryObjects:
        gm.addGeometryObject(g)
    return _Geometry(gm, "urdf", missing=missing)


def _visualizer_class():
    """Pinocchio's MeshcatVisualizer sending meshes as triangle lists (see the module docstring)."""
    from pinocchio.visualize import MeshcatVisualizer
    from pinocchio.visualize import meshcat_visualizer as mv

    class _Visualizer(MeshcatVisualizer):
        def loadMeshFromFile(self, geometry_object):  # noqa: N802 - Pinocchio's name
            geom = geometry_object.geometry
            if hasattr(geom, "num_tris") and geom.num_tris > 0:
                # the loader's triangles carry the mesh scale already: no second scaling at display
                geometry_object.meshScale = np.ones(3)
                return mv.loadMesh(geom)
            return super().loadMeshFromFile(geometry_object)

    return _Visualizer


# ----------------------------------------------------------------------------- surfaces
def _basis(n: np.ndarray, hint: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit ``n`` and to each other (the first one as close to
    ``hint`` as possible, default world z, else x)."""
    for h in ([hint] if hint is not None else []) + [np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])]:
        u = np.asarray(h, float) - n * float(n @ h)
        if np.linalg.norm(u) > 1e-3:
            u = u / np.linalg.norm(u)
            return u, np.cross(n, u)
    raise ValueError("degenerate normal")  # pragma: no cover - one of the two hints always works


def _grid_mesh(origin: np.ndarray, a: np.ndarray, b: np.ndarray, na: int, nb: int,
               where=None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of the parallelogram origin + s·a + t·b, s, t ∈ [0, 1] (na × nb cells)."""
    s, t = np.meshgrid(np.linspace(0, 1, na + 1), np.linspace(0, 1, nb + 1), indexing="ij")
    v = origin[None, :] + s.reshape(-1, 1) * a[None, :] + t.reshape(-1, 1) * b[None, :]
    idx = np.arange((na + 1) * (nb + 1)).reshape(na + 1, nb + 1)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    f = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return v, f


def _sphere_mesh(c: np.ndarray, r: float, axis: np.ndarray, cos_max: float = 1.0,
                 nu: int = 48, nv: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A sphere (centre c, radius r) in polar coordinates about ``axis``, keeping the points with
    cos(angle to ``axis``) ≤ ``cos_max`` (1: the whole sphere; 0: the half away from ``axis``)."""
    u1, u2 = _basis(axis)
    th_min = float(np.arccos(np.clip(cos_max, -1.0, 1.0)))  # from the axis: kept for angle ≥ th_min
    th = np.linspace(th_min, np.pi, nv + 1)
    ph = np.linspace(0.0, 2 * np.pi, nu + 1)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = (np.cos(T)[..., None] * axis + np.sin(T)[..., None] * (np.cos(P)[..., None] * u1 + np.sin(P)[..., None] * u2))
    v = (c + r * d).reshape(-1, 3)
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return v, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def surface_mesh(surface: dict[str, Any], path: np.ndarray, free_normal: np.ndarray,
                 extent: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The surface as triangle meshes: ``[(name, vertices (k, 3), triangles (l, 3))]``.

    Parameters
    ----------
    surface
        The scenario's ``surface`` section (plain data).
    path
        The desired path x_d (N, 3); the pieces drawn are centred on it.
    free_normal
        Unit vector from the surface toward its free side at the path (the mean surface normal
        there); the bowl opens toward it.
    extent
        Side of a plane patch, length of a pipe piece, width of a groove's half-planes (m).

    A plane: a square patch centred on the path's centre projected on it. Two planes (a groove):
    each plane's half on the free side of the other, from their common edge outward. A sphere
    with ``outside: true``: the ball; with ``outside: false`` (a bowl): the part away from
    ``free_normal`` up to just above the path. A cylinder: an open piece of length ``extent``
    centred on the path's projection on the axis. A surface type without a shape here (a plug-in)
    gives ``[]`` (its path is still drawn).
    """
    kind = surface.get("type", "plane")
    path = np.asarray(path, float)
    ok = path[np.all(np.isfinite(path), axis=1)]
    centre = ok.mean(axis=0) if len(ok) else np.zeros(3)
    out: list[tuple[str, np.ndarray, np.ndarray]] = []
    if kind == "plane":
        n = np.asarray(surface["normal"], float)
        n = n / np.linalg.norm(n)
        p = np.asarray(surface["point"], float)
        c = centre - n * float(n @ (centre - p))
        u1, u2 = _basis(n)
        v, f = _grid_mesh(c - 0.5 * extent * (u1 + u2), extent * u1, extent * u2, 1, 1)
        out.append(("surface_0", v, f))
    elif kind == "planes":
        N = np.asarray(surface["normals"], float)
        N = N / np.linalg.norm(N, axis=1, keepdims=True)
        P = np.asarray(surface["points"], float)
        b = np.einsum("ij,ij->i", N, P)
        if len(N) == 2 and np.linalg.norm(np.cross(N[0], N[1])) > 1e-6:
            e = np.cross(N[0], N[1])
            e = e / np.linalg.norm(e)
            x0 = centre + N.T @ np.linalg.solve(N @ N.T, b - N @ centre)  # the edge point nearest the path
            L = max(extent, float(np.ptp(ok @ e)) + 0.2 if len(ok) else extent)
            for i in range(2):
                w = np.cross(e, N[i])
                w = w if float(N[1 - i] @ w) > 0 else -w  # into the other plane's free side
                v, f = _grid_mesh(x0 + float(e @ (centre - x0)) * e - 0.5 * L * e, L * e, 0.5 * extent * w, 4, 2)
                out.append((f"surface_{i}", v, f))
        else:  # parallel planes, or more than two: a patch of each
            for i, (n, p) in enumerate(zip(N, P)):
                c = centre - n * float(n @ (centre - p))
                u1, u2 = _basis(n)
                v, f = _grid_mesh(c - 0.5 * extent * (u1 + u2), extent * u1, extent * u2, 1, 1)
                out.append((f"surface_{i}", v, f))
    elif kind == "sphere":
        c = np.asarray(surface["center"], float)
        r = float(surface["radius"])
        if surface.get("outside", True):
            out.append(("surface_0", *_sphere_mesh(c, r, np.array([0.0, 0.0, 1.0]))))
        else:  # the bowl: keep the points at most a little above the path, seen from the free side
            o = np.asarray(free_normal, float)
            h = float(np.max((ok - c) @ o)) / r if len(ok) else 0.0
            out.append(("surface_0", *_sphere_mesh(c, r, o, cos_max=min(1.0, max(h + 0.25, 0.0)))))
    elif kind == "cylinder":
        a = np.asarray(surface["axis"], float)
        a = a / np.linalg.norm(a)
        p = np.asarray(surface["point"], float)
        r = float(surface["radius"])
        s = (ok - p) @ a if len(ok) else np.zeros(1)
        L = max(extent, float(np.ptp(s)) + 0.2)
        c = p + a * float(0.5 * (s.min() + s.max()))
        u1, u2 = _basis(a)
        ph = np.linspace(0, 2 * np.pi, 65)
        ring = np.cos(ph)[:, None] * u1 + np.sin(ph)[:, None] * u2
        v = np.concatenate([c - 0.5 * L * a + r * ring, c + 0.5 * L * a + r * ring])
        k = len(ph)
        i = np.arange(k - 1)
        f = np.concatenate([np.stack([i, i + 1, i + k + 1], 1), np.stack([i, i + k + 1, i + k], 1)])
        out.append(("surface_0", v, f))
    return out


def camera_view(points: np.ndarray, free_normal: np.ndarray, fov_deg: float = VIEW_FOV_DEG,
                off_normal_deg: float = 45.0, also: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) of a camera that holds ``points`` (the task: path and force arrows), centred
    on them, and looks at them from the free side; of ``also`` (the robot) the part near the task
    is held in view too (the view's radius is at least 0.55 of ``also``'s farthest point).

    The viewing direction (target → eye) is ``off_normal_deg`` off ``free_normal``, tilted up
    (toward world z; for a horizontal surface away from the robot's base at the origin, so that the
    arm stands behind the task rather than in front of it) and a little sideways;
    the distance is that at which the points' bounding sphere fills the field of view
    ``fov_deg`` (with a 10 % margin), at least 0.4 m.
    """
    pts = np.asarray(points, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0)) if len(pts) else np.zeros(3)
    R = float(np.max(np.linalg.norm(pts - target, axis=1))) if len(pts) else 0.3
    if also is not None and len(also):
        more = np.asarray(also, float)
        more = more[np.all(np.isfinite(more), axis=1)]
        if len(more):
            R = max(R, 0.55 * float(np.max(np.linalg.norm(more - target, axis=1))))
    n = np.asarray(free_normal, float)
    n = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else np.array([-1.0, 0.0, 0.0])
    radial = np.array([target[0], target[1], 0.0])  # from the robot's base (the origin) to the task
    hint = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else (radial / np.linalg.norm(radial)
                                                            if np.linalg.norm(radial) > 1e-6 else np.array([1.0, 0, 0]))
    u1, u2 = _basis(n, hint)
    a = np.radians(off_normal_deg)
    v = np.cos(a) * n + np.sin(a) * (0.6 * u1 + 0.8 * u2)
    v = v / np.linalg.norm(v)
    d = max(0.4, 1.1 * R / np.sin(np.radians(fov_deg) / 2))
    return target + d * v, target


# ----------------------------------------------------------------------------- tracks and the scene
@dataclass
class RobotTrack:
    """One robot to animate: its model, its joint trajectory and a label/colour (for ``compare``)."""

    robot: RobotModel
    t: np.ndarray
    q: np.ndarray
    x: np.ndarray
    F: np.ndarray
    Fd: np.ndarray
    label: str = "robot"
    colour: Sequence[float] | None = None


@dataclass
class SceneSpec:
    """Everything the page needs to draw and animate the scene (all plain data, JSON-ready).

    ``objects`` and ``arrows`` carry the index of their track (``"track"``); ``markers`` one entry
    per track (label, root path, colour); ``missing`` the mesh files that could not be found."""

    commands: list[str]
    frames_t: list[float]
    objects: list[dict[str, Any]]
    arrows: list[dict[str, Any]]
    markers: list[dict[str, Any]]
    camera: dict[str, list[float]]
    geometry_source: str
    meta: dict[str, Any] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"commands": self.commands, "t": self.frames_t, "objects": self.objects, "arrows": self.arrows,
                "markers": self.markers, "camera": self.camera, "geometry": self.geometry_source,
                "missing": self.missing, "meta": self.meta}


def _frame_indices(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the last sample at or before each display time (clipped to the run)."""
    k = np.searchsorted(t, times + 1e-12, side="right") - 1
    return np.clip(k, 0, len(t) - 1)


def _hex(colour: Sequence[float] | None, default: int) -> int:
    if colour is None:
        return default
    r, g, b = (int(round(255 * float(c))) for c in list(colour)[:3])
    return (r << 16) | (g << 8) | b


def _free_normal(tracks: Sequence[RobotTrack], surface: dict[str, Any], path: np.ndarray | None = None) -> np.ndarray:
    """The mean surface normal at the path, toward the free side: minus the mean direction of the
    desired contact force (the robot pushes into the surface); a plane's own normal for a plane;
    for a bowl (a sphere worked from inside) with the path below its centre, up (its opening:
    a short run's arc alone would tilt it sideways)."""
    if surface.get("type", "plane") == "plane":
        n = np.asarray(surface["normal"], float)
        return n / np.linalg.norm(n)
    if surface.get("type") == "sphere" and not surface.get("outside", True) and path is not None:
        ok = np.asarray(path, float)
        ok = ok[np.all(np.isfinite(ok), axis=1)]
        if len(ok) and float(np.mean(ok[:, 2])) < float(surface["center"][2]):
            return np.array([0.0, 0.0, 1.0])
    Fd = np.concatenate([np.asarray(tr.Fd, float) for tr in tracks])
    Fd = Fd[np.all(np.isfinite(Fd), axis=1)]
    norms = np.linalg.norm(Fd, axis=1)
    if len(Fd) and norms.max() > 1e-9:
        m = (Fd[norms > 1e-9] / norms[norms > 1e-9, None]).mean(axis=0)
        if np.linalg.norm(m) > 1e-6:
            return -m / np.linalg.norm(m)
    return np.array([0.0, 0.0, 1.0])


def build_scene(tracks: Sequence[RobotTrack], surface: dict[str, Any], path: np.ndarray, *,
                max_frames: int = 1000, force_length: float = 0.25) -> SceneSpec:
    """The scene of one run (one track) or of a comparison (one track per controller).

    Parameters
    ----------
    tracks
        Robots to animate on one time line (the union of their time spans). Each has its own
        robot (geometry, force arrows) under ``robots/<label>`` (``robot`` for a single track) and
        its traced path under ``paths/<label>``, in its colour.
    surface
        The scenario's ``surface`` section (plain data).
    path
        Desired contact-point path x_d, shape (N, 3), drawn as a line.
    max_frames
        Display frames at most (regularly spaced in time; the display is decimated, the data are not).
    force_length
        Length (m) of the largest desired force's arrow; every force is drawn at that scale (m/N).

    Returns
    -------
    SceneSpec
    """
    meshcat, mg, umsgpack = _meshcat()
    import warnings

    Visualizer = _visualizer_class()
    rec = _Recorder()
    vis = meshcat.Visualizer(window=rec)
    t0 = min(float(tr.t[0]) for tr in tracks)
    t1 = max(float(tr.t[-1]) for tr in tracks)
    T = min(float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 1.0 for tr in tracks)
    nfr = int(min(max_frames, max(2, round((t1 - t0) / T) + 1)))
    times = np.linspace(t0, t1, nfr)
    objects: list[dict[str, Any]] = []
    arrows: list[dict[str, Any]] = []
    markers: list[dict[str, Any]] = []
    fmax = max([float(np.nanmax(np.linalg.norm(tr.Fd, axis=1))) if len(tr.Fd) else 0.0 for tr in tracks] + [1e-9])
    scale = force_length / fmax if fmax > 1e-6 else 0.0
    geometry: _Geometry | None = None
    warned: list[str] = []
    arrow_ends: list[np.ndarray] = []
    arm_points: list[np.ndarray] = [np.zeros((1, 3))]  # the base, and the visuals' origins
    for i, tr in enumerate(tracks):
        if geometry is None or tr.robot.source != tracks[0].robot.source:
            geometry = _visual_model(tr.robot)
        gm = geometry.model
        root = "robot" if len(tracks) == 1 else f"robots/{tr.label}"
        viz = Visualizer(tr.robot.model, gm, gm)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            viz.initViewer(viewer=vis)
            viz.loadViewerModel(rootNodeName=root, visual_color=None if tr.colour is None else list(tr.colour))
        warned += [str(w.message).splitlines()[0] for w in caught if "geometry" in str(w.message).lower()]
        n_static = len(rec.commands)
        k = _frame_indices(tr.t, times)
        mats: dict[str, list[np.ndarray]] = {}
        for kk in k:
            viz.display(np.asarray(tr.q[kk], float))
        for cmd in rec.commands[n_static:]:
            mats.setdefault(cmd.path.lower(), []).append(np.asarray(cmd.matrix, float))
        del rec.commands[n_static:]
        for p, ms in mats.items():
            a = np.stack(ms)[:, :3, :4]  # rigid part (with any mesh scale), row-major 3x4
            objects.append({"path": p, "track": i, "data": _b64(a.reshape(len(ms), 12))})
            arm_points.append(a[:1, :, 3])  # at the start (a diverged run's last pose may be anywhere)
        prefix = f"/meshcat/{root}"
        x = np.asarray(tr.x, float)[k]
        # the force the robot exerts on the surface, from the contact point (into the surface), as a
        # translucent sleeve around the thin desired-force arrow
        for name, vec, rgb, radius, alpha in (("force", tr.F, 0xd62728, 0.011, 0.55),
                                              ("force_desired", tr.Fd, 0x1a9e1a, 0.004, 1.0)):
            v = np.nan_to_num(np.asarray(vec, float)[k]) * scale
            if name == "force_desired":  # framed: the desired force at the desired path (bounded, unlike a
                arrow_ends.append(np.asarray(path, float)[np.clip(k, 0, len(path) - 1)] + v)  # diverged run's)
            mat = mg.MeshLambertMaterial(color=rgb, opacity=alpha, transparent=alpha < 1.0)
            shaft, head = f"{prefix}/{name}/shaft", f"{prefix}/{name}/head"
            vis[shaft[len('/meshcat/'):]].set_object(mg.Cylinder(1.0, radius), mat)
            vis[head[len('/meshcat/'):]].set_object(mg.Cylinder(1.0, radiusTop=0.0, radiusBottom=2.5 * radius), mat)
            arrows.append({"shaft": shaft, "head": head, "head_length": 0.04, "tip": _b64(x), "vector": _b64(v),
                           "track": i})
        # the path this robot traced, in its colour (orange for a single run)
        xt = np.asarray(tr.x, float)
        xt = xt[np.all(np.isfinite(xt), axis=1)]
        traced = None
        if len(xt) > 1:
            sel = np.linspace(0, len(xt) - 1, min(len(xt), 2000)).astype(int)
            traced = f"/meshcat/paths/{tr.label}" if len(tracks) > 1 else "/meshcat/path/traced"
            vis[traced[len('/meshcat/'):]].set_object(
                mg.Line(mg.PointsGeometry(np.ascontiguousarray(xt[sel].T, dtype=np.float32)),
                        mg.LineBasicMaterial(color=_hex(tr.colour, 0xff7f0e), linewidth=2)))
        markers.append({"label": tr.label, "root": prefix, "traced": traced,
                        "colour": "#%06x" % _hex(tr.colour, 0xff7f0e)})
    assert geometry is not None
    # static objects: the surface, the desired path, the floor grid
    path = np.asarray(path, float)
    ok = path[np.all(np.isfinite(path), axis=1)]
    span = float(np.max(np.ptp(ok, axis=0))) if len(ok) > 1 else 0.0
    free = _free_normal(tracks, surface, path)
    surf_mat = mg.MeshPhongMaterial(color=0x9fb6cc, opacity=0.55, transparent=True, side=2)
    for name, v, f in surface_mesh(surface, path, free, max(0.3, 1.6 * span + 0.15)):
        vis[f"surface/{name}"].set_object(mg.TriangularMeshGeometry(v, f), surf_mat)
    sel = np.linspace(0, len(path) - 1, min(len(path), 2000)).astype(int)
    pts = np.ascontiguousarray(path[sel].T, dtype=np.float32)
    vis["path/desired"].set_object(mg.Line(mg.PointsGeometry(pts), mg.LineBasicMaterial(color=0x2ca02c, linewidth=2)))
    task = np.concatenate([ok] + [e[np.all(np.isfinite(e), axis=1)] for e in arrow_ends]) if len(ok) else \
        np.concatenate(arrow_ends)
    lo = np.minimum(task.min(axis=0), -0.3)
    hi = np.maximum(task.max(axis=0), 0.3)
    g0, g1 = np.floor(lo[:2] * 10 - 2) / 10, np.ceil(hi[:2] * 10 + 2) / 10
    seg = []
    for xg in np.arange(g0[0], g1[0] + 1e-9, 0.1):
        seg += [[xg, g0[1], 0.0], [xg, g1[1], 0.0]]
    for yg in np.arange(g0[1], g1[1] + 1e-9, 0.1):
        seg += [[g0[0], yg, 0.0], [g1[0], yg, 0.0]]
    vis["floor"].set_object(mg.LineSegments(mg.PointsGeometry(np.asarray(seg, np.float32).T),
                                            mg.LineBasicMaterial(color=0xc8c8c8)))
    commands = [base64.b64encode(umsgpack.packb(c.lower())).decode("ascii") for c in rec.commands]
    eye, target = camera_view(task, free, also=np.concatenate(arm_points))
    missing = sorted(set(geometry.missing))
    source = "URDF meshes" if geometry.source == "urdf" else "primitives"
    if geometry.note:
        source += f" ({geometry.note})"
    if missing:
        source += f"; {len(missing)} mesh file(s) not found, drawn as primitives"
        _log.warning("3D view: mesh file(s) not found (the arm is also drawn as primitives): %s", ", ".join(missing))
    _log.debug("3D view: %s, %d frames, %d moving objects", source, len(times), len(objects))
    return SceneSpec(commands=commands, frames_t=[float(v) for v in times], objects=objects, arrows=arrows,
                     markers=markers, camera={"position": eye.tolist(), "target": target.tolist()},
                     geometry_source=source, missing=missing + sorted(set(warned)),
                     meta={"force_scale_m_per_N": scale, "free_normal": free.tolist()})
