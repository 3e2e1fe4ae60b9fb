"""The report's 3D scene: the robot, the surface, the path and the force vectors, as meshcat commands.

The robot is drawn by Pinocchio's own :class:`pinocchio.visualize.MeshcatVisualizer` from the
URDF's visual geometry (meshes and primitives, with their colours). Where the URDF has no visual
geometry (the built-in A465 has none) the arm is drawn as clear primitives attached to the joints: a
sphere at every joint axis and a cylinder from each joint to the next one (the last one ends at the
contact frame), built as a Pinocchio :class:`~pinocchio.GeometryModel` so the same visualiser places
them.

Nothing is sent to a server: the visualiser writes into :class:`_Recorder`, which keeps the
commands. The static ones (objects, colours) are packed as meshcat's viewer expects them
(msgpack); the moving ones (one rigid transform per visual geometry and display frame) are kept as
float32 arrays that the page applies with ``viewer.handle_command``.
"""
from __future__ import annotations

import base64
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from forcectl.errors import DependencyError
from forcectl.model.robot import RobotModel

__all__ = ["RobotTrack", "SceneSpec", "build_scene", "primitive_geometry"]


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


def primitive_geometry(robot: RobotModel, radius: float = 0.03):
    """Clear primitives for a robot without visual geometry: joints as spheres, links as cylinders.

    Every joint gets a sphere of ``radius`` at its origin; every joint a cylinder (radius
    0.8·``radius``) from its origin to the origin of each child joint, or, for a joint without
    child, to the contact frame when that frame hangs from it. A short cylinder (the base) stands
    under the first joint.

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
    # base pedestal under the first joint(s)
    for j in children.get(0, []):
        top = np.array(model.jointPlacements[j].translation)
        cylinder(f"base_{j}", 0, top - np.array([0.0, 0.0, 0.12]), top, 1.6 * radius,
                 np.array([0.35, 0.35, 0.38, 1.0]))
    tip = robot.model.frames[robot.frame_id]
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
    if int(tip.parentJoint) in children:  # the tool hangs from a joint that also has children
        cylinder("tool", int(tip.parentJoint), np.zeros(3), np.array(tip.placement.translation),
                 0.5 * radius, np.array([0.6, 0.6, 0.6, 1.0]))
    tool_ball = pin.GeometryObject("tool_tip", int(tip.parentJoint), tip.placement, coal.Sphere(0.5 * radius))
    tool_ball.meshColor = np.array([0.85, 0.1, 0.1, 1.0])
    gm.addGeometryObject(tool_ball)
    return gm


def _visual_model(robot: RobotModel):
    """The URDF's visual geometry (Pinocchio's parser), or primitives where it has none."""
    import pinocchio as pin

    src = Path(robot.source) if robot.source else None
    if src is not None and src.suffix.lower() == ".urdf" and src.is_file():
        try:
            gm = pin.buildGeomFromUrdf(robot.model, str(src), pin.GeometryType.VISUAL,
                                       package_dirs=[str(src.parent)])
            if gm.ngeoms > 0:
                return gm, "urdf"
        except Exception:  # unreadable meshes: fall back to primitives, the kinematics are the same
            pass
    return primitive_geometry(robot), "primitives"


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
    """Everything the page needs to draw and animate the scene (all plain data, JSON-ready)."""

    commands: list[str]
    frames_t: list[float]
    objects: list[dict[str, str]]
    arrows: list[dict[str, Any]]
    markers: list[dict[str, str]]
    camera: dict[str, list[float]]
    geometry_source: str
    meta: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"commands": self.commands, "t": self.frames_t, "objects": self.objects, "arrows": self.arrows,
                "markers": self.markers, "camera": self.camera, "geometry": self.geometry_source,
                "meta": self.meta}


def _frame_indices(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the last sample at or before each display time (clipped to the run)."""
    k = np.searchsorted(t, times + 1e-12, side="right") - 1
    return np.clip(k, 0, len(t) - 1)


def _surface_objects(mg, surface: dict[str, Any], centre: np.ndarray, extent: float):
    """(name, geometry, material, 4x4 transform) of the surface(s)."""
    import pinocchio as pin

    mat = mg.MeshPhongMaterial(color=0xb0c4d8, opacity=0.3, transparent=True)
    out = []
    kind = surface.get("type", "plane")
    if kind in ("plane", "planes"):
        normals = [surface["normal"]] if kind == "plane" else surface["normals"]
        points = [surface["point"]] if kind == "plane" else surface["points"]
        for i, (n, p) in enumerate(zip(normals, points)):
            n = np.asarray(n, float) / np.linalg.norm(n)
            p = np.asarray(p, float)
            c = centre - n * float(n @ (centre - p))  # the path centre projected on the plane
            R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), n).toRotationMatrix()
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = c - n * 0.002  # the slab's free face on the plane
            out.append((f"surface_{i}", mg.Box([extent, extent, 0.004]), mat, T))
    elif kind == "sphere":
        T = np.eye(4)
        T[:3, 3] = np.asarray(surface["center"], float)
        out.append(("surface_0", mg.Sphere(float(surface["radius"])), mat, T))
    elif kind == "cylinder":  # a finite piece of the infinite cylinder, centred on the path's projection
        a = np.asarray(surface["axis"], float) / np.linalg.norm(surface["axis"])
        p = np.asarray(surface["point"], float)
        c = p + a * float(a @ (centre - p))
        T = np.eye(4)
        T[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), a).toRotationMatrix()  # meshcat: y
        T[:3, 3] = c
        out.append(("surface_0", mg.Cylinder(extent, float(surface["radius"])), mat, T))
    return out  # a custom (plug-in) surface has no shape to draw: its path is still shown


def build_scene(tracks: Sequence[RobotTrack], surface: dict[str, Any], path: np.ndarray, *,
                max_frames: int = 1000, force_length: float = 0.25) -> SceneSpec:
    """The scene of one run (one track) or of a comparison (one track per controller).

    Parameters
    ----------
    tracks
        Robots to animate on one time line (the union of their time spans).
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
    from pinocchio.visualize import MeshcatVisualizer
    import warnings

    rec = _Recorder()
    vis = meshcat.Visualizer(window=rec)
    t0 = min(float(tr.t[0]) for tr in tracks)
    t1 = max(float(tr.t[-1]) for tr in tracks)
    T = min(float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 1.0 for tr in tracks)
    nfr = int(min(max_frames, max(2, round((t1 - t0) / T) + 1)))
    times = np.linspace(t0, t1, nfr)
    objects: list[dict[str, str]] = []
    arrows: list[dict[str, Any]] = []
    markers: list[dict[str, str]] = []
    fmax = max([float(np.nanmax(np.linalg.norm(tr.Fd, axis=1))) if len(tr.Fd) else 0.0 for tr in tracks] + [1e-9])
    scale = force_length / fmax if fmax > 1e-6 else 0.0
    source = "primitives"
    for i, tr in enumerate(tracks):
        gm, source = _visual_model(tr.robot)
        root = "robot" if len(tracks) == 1 else f"robots/{tr.label}"
        viz = MeshcatVisualizer(tr.robot.model, gm, gm)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            viz.initViewer(viewer=vis)
            colour = None if tr.colour is None else list(tr.colour)
            viz.loadViewerModel(rootNodeName=root, visual_color=colour)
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
            objects.append({"path": p, "data": _b64(a.reshape(len(ms), 12))})
        prefix = f"/meshcat/{root}"
        x = np.asarray(tr.x, float)[k]
        # the force the robot exerts on the surface, from the contact point (into the surface), as a
        # translucent sleeve around the thin desired-force arrow
        for name, vec, rgb, radius, alpha in (("force", tr.F, 0xd62728, 0.011, 0.55),
                                              ("force_desired", tr.Fd, 0x1a9e1a, 0.004, 1.0)):
            v = np.nan_to_num(np.asarray(vec, float)[k]) * scale
            mat = mg.MeshLambertMaterial(color=rgb, opacity=alpha, transparent=alpha < 1.0)
            shaft, head = f"{prefix}/{name}/shaft", f"{prefix}/{name}/head"
            vis[shaft[len('/meshcat/'):]].set_object(mg.Cylinder(1.0, radius), mat)
            vis[head[len('/meshcat/'):]].set_object(mg.Cylinder(1.0, radiusTop=0.0, radiusBottom=2.5 * radius), mat)
            arrows.append({"shaft": shaft, "head": head, "head_length": 0.04, "tip": _b64(x), "vector": _b64(v)})
        markers.append({"label": tr.label, "root": prefix})
    # static objects: surface, desired path, the path actually traced (the first track's)
    centre = np.nanmean(path, axis=0) if len(path) else np.zeros(3)
    span = float(np.nanmax(np.ptp(path, axis=0))) if len(path) > 1 else 0.0
    for name, geom, mat, Tm in _surface_objects(mg, surface, centre, max(0.5, 2.0 * span + 0.2)):
        vis[f"surface/{name}"].set_object(geom, mat)
        vis[f"surface/{name}"].set_transform(Tm)
    sel = np.linspace(0, len(path) - 1, min(len(path), 2000)).astype(int)
    pts = np.ascontiguousarray(np.asarray(path, float)[sel].T, dtype=np.float32)
    vis["path/desired"].set_object(mg.Line(mg.PointsGeometry(pts), mg.LineBasicMaterial(color=0x2ca02c, linewidth=2)))
    xt = np.asarray(tracks[0].x, float)
    ok = np.all(np.isfinite(xt), axis=1)
    xt = xt[ok]
    if len(xt) > 1:
        sel = np.linspace(0, len(xt) - 1, min(len(xt), 2000)).astype(int)
        vis["path/traced"].set_object(mg.Line(mg.PointsGeometry(np.ascontiguousarray(xt[sel].T, dtype=np.float32)),
                                              mg.LineBasicMaterial(color=0xff7f0e, linewidth=2)))
    commands = [base64.b64encode(umsgpack.packb(c.lower())).decode("ascii") for c in rec.commands]
    # camera: look at the work point from the free side, from aside and a little from above
    push = np.zeros(3)  # the surface normal, toward the robot
    if surface.get("type", "plane") == "plane":
        push = np.asarray(surface["normal"], float) / np.linalg.norm(surface["normal"])
    target = 0.5 * centre + 0.5 * np.array([0.0, 0.0, 0.5 * max(centre[2], 0.3)])
    side = np.cross(push, [0.0, 0.0, 1.0]) if np.linalg.norm(np.cross(push, [0, 0, 1])) > 0.1 else np.array([0, 1.0, 0])
    eye = target + 0.4 * push + 0.85 * side / np.linalg.norm(side) + np.array([0.0, 0.0, 0.25])
    if not np.linalg.norm(push):
        eye = target + np.array([1.0, 0.8, 0.4])
    return SceneSpec(commands=commands, frames_t=[float(v) for v in times], objects=objects, arrows=arrows,
                     markers=markers, camera={"position": eye.tolist(), "target": target.tolist()},
                     geometry_source=source, meta={"force_scale_m_per_N": scale})
