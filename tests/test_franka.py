"""The Franka path: the workpiece as files (forcectl scene), the built-in fr3 and fr3-table, the libfranka
adapter's pure parts, and — against a real libfranka server, franka-sim — the adapter and a deploy.

franka-sim pins numpy 1.26 and MuJoCo 3.2, so it lives in its own virtual environment (``.ci/run`` makes
``.venv-franka-sim``); the tests find its Python through ``$FORCECTL_FRANKA_SIM_PYTHON`` (default
``.venv-franka-sim/bin/python``) and run ``tools/franka_sim_server.py`` with it. In CI (``$CI`` set) a
missing franka-sim or pylibfranka fails these tests; elsewhere they are skipped.
"""
from __future__ import annotations

import os
import random
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forcectl.cli.main import main
from forcectl.errors import ModelError
from forcectl.hardware.franka import (DEFAULT_FORCE_THRESHOLDS, DEFAULT_TORQUE_THRESHOLDS, FrankaError, FrankaRobot,
                                      collision_thresholds, normal_force, parse_franka_url, rate_limit)
from forcectl.model.robot import load_robot
from forcectl.scenario import load_scenario
from forcectl.task.scene_export import scene_mjcf, workpiece_solids, workpiece_urdf
from forcectl.task.surfaces import Cylinder, Plane, PlaneSet, Sphere, make_surface

ROOT = Path(__file__).resolve().parents[1]
mujoco = pytest.importorskip("mujoco")


def _need(what: str) -> None:
    """A missing component: a failure in CI, a skip elsewhere."""
    if os.environ.get("CI"):
        pytest.fail(f"{what} (CI installs it: .ci/run)")
    pytest.skip(what)


# ----------------------------------------------------------------------------------------- scene export
def _probe_distances(urdf: str, points: np.ndarray) -> np.ndarray:
    """MuJoCo's distance from each point to the nearest workpiece solid (a 1e-4 m probe ball, radius added)."""
    spec = mujoco.MjSpec.from_string(urdf)
    spec.compiler.discardvisual = True
    body = spec.worldbody.add_body(name="probe", mocap=True)
    body.add_geom(name="probe", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1e-4, 0, 0])
    m = spec.compile()
    d = mujoco.MjData(m)
    probe = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "probe")
    solids = [g for g in range(m.ngeom) if g != probe]
    out = []
    for p in points:
        d.mocap_pos[0] = p
        mujoco.mj_forward(m, d)
        out.append(min(mujoco.mj_geomDistance(m, d, probe, g, 1.0, None) for g in solids) + 1e-4)
    return np.array(out)


@pytest.mark.parametrize("surface", [
    Plane(normal=[0.2, -0.1, 1.0], point=[0.5, 0.1, 0.3]),
    PlaneSet(normals=[[0.0, 0.7071067811865476, 0.7071067811865476], [0.0, -0.7071067811865476, 0.7071067811865476]],
             points=[[0.5, 0.0, 0.2], [0.5, 0.0, 0.2]]),
    Sphere(center=[0.55, 0.0, 0.15], radius=0.15, outside=True),
    Cylinder(point=[0.6, 0.0, 0.3], axis=[0.0, 1.0, 0.2], radius=0.08, outside=True),
], ids=["plane", "groove", "ball", "post"])
def test_workpiece_urdf_solids_have_the_surface_as_boundary(surface):
    """MuJoCo's own distance to the exported solids equals ψ (min over the rows) at points on the free side."""
    rng = np.random.default_rng(3)
    # points near the surface's reference point, on the free side (every ψ_i > 0), within the solids' extent
    anchor = {Plane: lambda s: s.point, PlaneSet: lambda s: s.planes[0].point, Sphere: lambda s: s.center,
              Cylinder: lambda s: s.point}[type(surface)](surface)
    pts = []
    while len(pts) < 25:
        p = anchor + rng.uniform(-0.25, 0.25, 3)
        psi = surface.value(p)
        if np.all(psi > 0.002) and np.min(psi) < 0.08:
            pts.append(p)
    pts = np.array(pts)
    dist = _probe_distances(workpiece_urdf(surface, extent=0.5, thickness=0.05), pts)
    psi = np.array([np.min(surface.value(p)) for p in pts])
    np.testing.assert_allclose(dist, psi, atol=2e-6)


@pytest.mark.parametrize("surface, match", [
    (Sphere(center=[0.5, 0, 0.2], radius=0.2, outside=False), "bowl"),
    (Cylinder(point=[0.5, 0, 0.2], axis=[0, 0, 1], radius=0.2, outside=False), "bore"),
])
def test_hollow_workpieces_are_refused(surface, match):
    with pytest.raises(ModelError, match=match):
        workpiece_solids(surface)
    with pytest.raises(ModelError, match="extent"):
        workpiece_solids(Plane([0, 0, 1], [0, 0, 0]), extent=0.0)


@pytest.mark.parametrize("name", ["fr3", "panda", "a465_3dof"])
def test_scene_mjcf_is_the_robot_model(name):
    """The MJCF's MuJoCo dynamics equal Pinocchio's RobotModel: H(q) + armature, g(q), x(q) and the ball's pole."""
    robot = load_robot(name)
    text = scene_mjcf(robot, Plane([0, 0, 1], [0.5, 0, 0.2]), tip_radius=0.01)
    m = mujoco.MjModel.from_xml_string(text)
    d = mujoco.MjData(m)
    assert m.nq == robot.n
    ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tool_ball")
    rng = np.random.default_rng(1)
    for _ in range(4):
        q = robot.lower + (robot.upper - robot.lower) * rng.uniform(0.1, 0.9, robot.n)
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        M = np.zeros((robot.n, robot.n))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, robot.inertia(q), atol=1e-12)
        np.testing.assert_allclose(d.qfrc_bias, robot.gravity(q), atol=1e-10)
        x = robot.contact_point(q)
        np.testing.assert_allclose(d.site_xpos[0], x, atol=1e-12)
        tool_z = d.site_xmat[0].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(d.geom_xpos[ball] + 0.01 * tool_z, x, atol=1e-12)  # the pole is x(q)


def test_scene_command_writes_both_files_and_refuses_a_bowl(tmp_path, capsys):
    urdf, mjcf = tmp_path / "table.urdf", tmp_path / "scene.xml"
    assert main(["scene", "fr3-table", "--urdf", str(urdf), "--mjcf", str(mjcf)]) == 0
    table = mujoco.MjModel.from_xml_path(str(urdf))
    assert table.ngeom == 1 and table.geom_size[0].tolist() == [0.5, 0.5, 0.025]
    np.testing.assert_allclose(table.geom_pos[0], [0.5, 0.0, 0.425])  # top face on z = 0.45
    scene = mujoco.MjModel.from_xml_path(str(mjcf))
    assert scene.nq == 7 and scene.geom_friction[0][0] == 0.1 and scene.geom_condim.tolist() == [3, 3]
    assert main(["scene", "fr3-table", "--mjcf", str(mjcf), "--friction", "0"]) == 0  # frictionless: normal only
    assert mujoco.MjModel.from_xml_path(str(mjcf)).geom_condim.tolist() == [1, 1]
    assert main(["scene", "a465-bowl", "--urdf", str(tmp_path / "bowl.urdf")]) == 2
    assert "bowl" in capsys.readouterr().err
    assert main(["scene", "fr3-table"]) == 2


def _rot(rng):
    """A random rotation (QR of a Gaussian matrix, det +1)."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_scene_rotations_quaternion_rpy_and_frame_are_the_rotation():
    """MuJoCo's quaternion (w, x, y, z) turned back by MuJoCo is R, also for the half turns whose trace is −1
    (each of Shepperd's branches); roll, pitch, yaw rebuild R = Rz(y) Ry(p) Rx(r), also at ±90° of pitch; the frame
    of a direction has that unit direction as its third column and is a rotation."""
    from forcectl.task.scene_export import _quat, frame_to, rpy

    rng = np.random.default_rng(4)
    rots = [_rot(rng) for _ in range(30)]
    rots += [_rx(np.pi), _ry(np.pi), _rz(np.pi), _rx(0.9 * np.pi) @ _ry(0.2), _ry(0.95 * np.pi), _rz(-0.9 * np.pi),
             np.eye(3)]
    for R in rots:
        q = np.array(_quat(R))
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        back = np.zeros(9)
        mujoco.mju_quat2Mat(back, q)
        np.testing.assert_allclose(back.reshape(3, 3), R, atol=1e-12)
        r, p, y = rpy(R)
        np.testing.assert_allclose(_rz(y) @ _ry(p) @ _rx(r), R, atol=1e-12)
    for p in (np.pi / 2, -np.pi / 2):  # gimbal lock: yaw 0, roll absorbs it
        R = _rz(0.4) @ _ry(p) @ _rx(-0.7)
        r_, p_, y_ = rpy(R)
        assert y_ == 0.0 and p_ == pytest.approx(p, abs=1e-8)
        np.testing.assert_allclose(_rz(y_) @ _ry(p_) @ _rx(r_), R, atol=1e-7)
    for z in ([0.0, 0.0, 3.0], [0.0, 0.0, -0.5], [2.0, 0.0, 0.0], [0.3, -1.0, 0.2], [0.1, 0.2, 0.95], [0, 0.5, 0]):
        F = frame_to(np.array(z))
        np.testing.assert_allclose(F[:, 2], np.array(z) / np.linalg.norm(z), atol=1e-15)
        np.testing.assert_allclose(F.T @ F, np.eye(3), atol=1e-15)
        assert np.linalg.det(F) == pytest.approx(1.0, abs=1e-15)


def test_workpiece_solids_by_hand_defaults_and_refusals():
    """A plane's box lies behind it (its free face on the plane), a ball and a post are the sphere and the cylinder
    of the surface; the defaults are extent 0.5 m and thickness 0.05 m; what has no primitive solid is refused
    with the whole reason."""
    from forcectl.task.scene_export import Solid, frame_to
    from forcectl.task.surfaces import CustomSurface

    plane = Plane([0.0, 0.0, 2.0], [0.5, 0.1, 0.2])
    (box,) = workpiece_solids(plane)
    assert box.kind == "box" and box.size == (0.5, 0.5, 0.025)
    np.testing.assert_allclose(box.position, [0.5, 0.1, 0.175], atol=1e-15)
    np.testing.assert_allclose(box.rotation[:, 2], [0.0, 0.0, 1.0])
    (box,) = workpiece_solids(plane, extent=0.3, thickness=0.02)
    assert box.size == (0.3, 0.3, 0.01)
    ball = Sphere([0.55, 0.0, 0.15], 0.15)
    (s,) = workpiece_solids(ball)
    assert s.kind == "sphere" and s.size == (0.15,) and s.rotation.shape == (3, 3)
    np.testing.assert_array_equal(s.position, [0.55, 0.0, 0.15])
    np.testing.assert_array_equal(s.rotation, np.eye(3))
    post = Cylinder([0.6, 0.0, 0.3], [0.0, 2.0, 0.0], 0.08)
    (c,) = workpiece_solids(post, extent=0.4)
    assert c.kind == "cylinder" and c.size == (0.08, 0.4)
    np.testing.assert_array_equal(c.position, [0.6, 0.0, 0.3])
    np.testing.assert_allclose(c.rotation, frame_to(np.array([0.0, 1.0, 0.0])))
    assert isinstance(c, Solid)
    for bad, what in ((dict(extent=0.0), "extent"), (dict(extent=np.inf), "extent"), (dict(thickness=0.0), "thickness"),
                      (dict(thickness=np.inf), "thickness"), (dict(thickness=-0.01), "thickness")):
        with pytest.raises(ModelError) as exc:
            workpiece_solids(plane, **bad)
        assert str(exc.value) == f"workpiece {what} must be a positive length (got {list(bad.values())[0]})"
    bowl = Sphere([0.5, 0, 0.2], 0.2, outside=False)
    with pytest.raises(ModelError) as exc:
        workpiece_solids(bowl)
    assert str(exc.value) == ("cannot export the inside of a sphere (a bowl) as a solid: a primitive solid is filled "
                              f"and the tool would be inside it ({bowl.describe()})")
    bore = Cylinder([0.5, 0, 0.2], [0, 0, 1], 0.2, outside=False)
    with pytest.raises(ModelError) as exc:
        workpiece_solids(bore)
    assert str(exc.value).startswith("cannot export the inside of a cylinder (a bore) as a solid:")
    with pytest.raises(ModelError) as exc:
        workpiece_solids(CustomSurface("plugin_surfaces:Ellipsoid", {"center": [0, 0, 0], "axes": [1, 1, 1]}))
    assert str(exc.value) == ("cannot export 'custom' as a solid: only planes, plane sets (grooves, edges, corners), "
                              "and spheres and cylinders with the robot outside have a primitive solid")


def _xml(text):
    """Parse the file with the standard library (a well-formed XML document) and check that no element holds stray
    text."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    for el in root.iter():
        assert not (el.text or "").strip() and not (el.tail or "").strip(), (el.tag, el.text, el.tail)
    return root


def test_workpiece_urdf_geometry_names_and_header():
    """The URDF's geometry read back: each solid's size (box: full lengths; cylinder: its length 2·extent), its
    origin and rpy (the rotation rebuilt); the header names the scenario and the surface and stays a valid
    comment when the name holds '--'; no '-0.0' is written."""
    from forcectl.task.scene_export import rpy

    post = Cylinder([0.6, -0.0, 0.3], [0.0, 1.0, 0.2], 0.08)
    text = workpiece_urdf(post, name="cell--7", extent=0.4)
    root = _xml(text)
    assert root.tag == "robot" and root.get("name") == "cell--7-workpiece"
    comment = re.search(r"<!--(.*?)-->", text, re.S).group(1)  # before the root element; valid XML: parsed above
    assert comment == (f" written by forcectl scene: the workpiece of scenario cell- -7 ({post.describe()}),\n"
                            "     world frame, metres; load as a fixed base ")
    (link,) = root.findall("link")
    assert link.get("name") == "workpiece"
    (c,) = workpiece_solids(post, extent=0.4)
    for tag in ("visual", "collision"):
        (el,) = link.findall(tag)
        assert el.get("name") == "solid0"
        cyl = el.find("geometry/cylinder")
        assert float(cyl.get("radius")) == 0.08 and float(cyl.get("length")) == 0.8
        o = el.find("origin")
        np.testing.assert_array_equal([float(v) for v in o.get("xyz").split()], c.position)
        r, p, y = (float(v) for v in o.get("rpy").split())
        np.testing.assert_allclose(_rz(y) @ _ry(p) @ _rx(r), c.rotation, atol=1e-12)
        assert tuple(float(v) for v in o.get("rpy").split()) == rpy(c.rotation)
    assert "-0.0 " not in text and '-0.0"' not in text
    groove = PlaneSet([[0.0, 0.7071067811865476, 0.7071067811865476], [0.0, -0.7071067811865476, 0.7071067811865476]],
                      [[0.5, 0.0, 0.2], [0.5, 0.0, 0.2]])
    link = _xml(workpiece_urdf(groove)).find("link")
    sizes = [[float(v) for v in el.find("geometry/box").get("size").split()] for el in link.findall("visual")]
    assert sizes == [[1.0, 1.0, 0.05], [1.0, 1.0, 0.05]]  # the defaults: extent 0.5, thickness 0.05
    assert workpiece_urdf(groove) == workpiece_urdf(groove, name="workpiece", extent=0.5, thickness=0.05)
    link = _xml(workpiece_urdf(groove, extent=0.2, thickness=0.02)).find("link")
    assert [float(v) for v in link.find("visual/geometry/box").get("size").split()] == [0.4, 0.4, 0.02]
    ball = Sphere([0.55, 0.0, 0.15], 0.15)
    assert float(_xml(workpiece_urdf(ball)).find("link/visual/geometry/sphere").get("radius")) == 0.15


def _a465_variant(tmp_path, axis2, axis3):
    """The A465 with joints 2 and 3 turned about other axes (a coordinate axis: Pinocchio's RX/RY/RZ joint; any
    other: its unaligned revolute joint)."""
    from importlib import resources

    from forcectl.model.robot import RobotModel

    lines = (resources.files("forcectl") / "robots" / "a465_3dof.urdf").read_text().splitlines()
    for name, axis in (("joint2", axis2), ("joint3", axis3)):
        j = next(i for i, ln in enumerate(lines) if f'name="{name}"' in ln)
        i = next(k for k in range(j, len(lines)) if "<axis" in lines[k])
        lines[i] = f'    <axis xyz="{axis}"/>'
    p = tmp_path / f"a465-{axis2.replace(' ', '_')}-{axis3.replace(' ', '_')}.urdf"
    p.write_text("\n".join(lines))
    return RobotModel.from_urdf(str(p), "tool_tip", armature=[0.1, 0.2, 0.3], damping=[1.0, 2.0, 3.0])


def _same_dynamics(robot, text, tip_radius):
    m = mujoco.MjModel.from_xml_string(text)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = robot.lower + (robot.upper - robot.lower) * rng.uniform(0.1, 0.9, robot.n)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        M = np.zeros((robot.n, robot.n))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, robot.inertia(q), atol=1e-12)
        np.testing.assert_allclose(d.qfrc_bias, robot.gravity(q), atol=1e-10)
        np.testing.assert_allclose(d.site_xpos[0], robot.contact_point(q), atol=1e-12)
        ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tool_ball")
        np.testing.assert_allclose(d.geom_xpos[ball] + tip_radius * d.site_xmat[0].reshape(3, 3)[:, 2],
                                   robot.contact_point(q), atol=1e-12)
    return m


def test_scene_mjcf_of_joints_about_x_and_about_a_tilted_axis(tmp_path):
    """Joints about x and about an axis that is no coordinate axis: MuJoCo's H(q), g(q), x(q) are the model's; the
    bodies carry the URDF's link names, the hinges the joints' names, limits, armature and damping."""
    import xml.etree.ElementTree as ET

    for axes in (("1 0 0", "0 0 1"), ("0 0.6 0.8", "0.6 0 -0.8")):
        robot = _a465_variant(tmp_path, *axes)
        kinds = [robot.model.joints[i].shortname() for i in (2, 3)]
        assert kinds == (["JointModelRX", "JointModelRZ"] if axes[0] == "1 0 0" else ["JointModelRevoluteUnaligned"] * 2)
        text = scene_mjcf(robot, None, tip_radius=0.02)
        m = _same_dynamics(robot, text, 0.02)
        assert m.ngeom == 1  # no workpiece: the tool ball alone
        urdf = ET.parse(robot.source).getroot()
        child = {j.get("name"): j.find("child").get("link") for j in urdf.findall("joint")}
        root = _xml(text)
        bodies = list(root.iter("body"))
        assert [b.get("name") for b in bodies] == [child["joint1"], child["joint2"], child["joint3"]]
        assert [b.find("joint").get("name") for b in bodies] == ["joint1", "joint2", "joint3"]
        for i, b in enumerate(bodies):
            j = b.find("joint")
            assert [float(v) for v in j.get("range").split()] == [robot.lower[i], robot.upper[i]]
            assert float(j.get("armature")) == [0.1, 0.2, 0.3][i] and float(j.get("damping")) == [1.0, 2.0, 3.0][i]
        assert bodies[1] in list(bodies[0]) and bodies[2] in list(bodies[1])  # the chain is nested
    # a joint without finite limits has no range
    free = robot.copy()
    free.lower, free.upper = robot.lower.copy(), robot.upper.copy()
    free.lower[0], free.upper[1] = -np.inf, np.inf
    hinges = [b.find("joint") for b in _xml(scene_mjcf(free, None)).iter("body")]
    assert [h.get("range") is None for h in hinges] == [True, True, False]


def test_scene_mjcf_settings_solids_and_refusals():
    """The option line (timestep, gravity), the defaults, friction on both geoms and condim 1 exactly when
    frictionless, the workpiece's solids as MuJoCo compiles them, and every refusal's whole message."""
    robot = load_robot("a465_3dof")
    plane = Plane([0, 0, 1], [0.5, -0.0, 0.2])
    text = scene_mjcf(robot, plane)
    assert text == scene_mjcf(robot, plane, name="scene", extent=0.5, thickness=0.05, tip_radius=0.01,
                              friction=1.0, timestep=0.001)
    root = _xml(text)
    assert root.tag == "mujoco" and root.get("model") == "scene"
    m = mujoco.MjModel.from_xml_string(text)
    assert m.opt.timestep == 0.001
    np.testing.assert_allclose(m.opt.gravity, robot.model.gravity.linear)
    assert m.geom_friction[:, 0].tolist() == [1.0, 1.0] and m.geom_condim.tolist() == [3, 3]
    assert "-0.0 " not in text and '-0.0"' not in text
    for mu, condim in ((0.0, 1), (0.3, 3), (1.0, 3)):
        mm = mujoco.MjModel.from_xml_string(scene_mjcf(robot, plane, friction=mu, timestep=0.002))
        assert mm.geom_condim.tolist() == [condim, condim] and mm.geom_friction[:, 0].tolist() == [mu, mu]
        assert mm.opt.timestep == 0.002
    mm = mujoco.MjModel.from_xml_string(scene_mjcf(robot, plane, extent=0.3, thickness=0.02))
    np.testing.assert_allclose(mm.geom_size[0], [0.3, 0.3, 0.01])
    assert mm.geom_type[0] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(mm.geom_pos[0], [0.5, 0.0, 0.19])
    ball, post = Sphere([0.55, 0.0, 0.15], 0.15), Cylinder([0.6, 0.0, 0.3], [0.0, 1.0, 0.0], 0.08)
    mm = mujoco.MjModel.from_xml_string(scene_mjcf(robot, ball))
    assert mm.geom_type[0] == mujoco.mjtGeom.mjGEOM_SPHERE and mm.geom_size[0][0] == 0.15
    np.testing.assert_allclose(mm.geom_pos[0], [0.55, 0.0, 0.15])
    mm = mujoco.MjModel.from_xml_string(scene_mjcf(robot, post, extent=0.4))
    assert mm.geom_type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
    np.testing.assert_allclose(mm.geom_size[0][:2], [0.08, 0.4])
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, mm.geom_quat[0])
    np.testing.assert_allclose(R.reshape(3, 3)[:, 2], [0.0, 1.0, 0.0], atol=1e-12)  # the cylinder along its axis
    for kw, msg in ((dict(tip_radius=0.0), "tool-ball radius must be positive (got 0.0)"),
                    (dict(tip_radius=np.inf), "tool-ball radius must be positive (got inf)"),
                    (dict(friction=-0.1), "friction must be >= 0 (got -0.1)"),
                    (dict(friction=np.inf), "friction must be >= 0 (got inf)"),
                    (dict(timestep=0.0), "timestep must be positive (got 0.0)"),
                    (dict(timestep=np.inf), "timestep must be positive (got inf)")):
        with pytest.raises(ModelError) as exc:
            scene_mjcf(robot, plane, **kw)
        assert str(exc.value) == msg
    fixed = robot.copy()
    fixed.frame_id = robot.model.getFrameId("base_link")  # a frame on the world
    with pytest.raises(ModelError) as exc:
        scene_mjcf(fixed, plane)
    assert str(exc.value) == "a465_3dof: contact frame 'tool_tip' is fixed to the world"
    # the header names the robot and the scenario, as a comment that stays valid with '--' in the name
    text = scene_mjcf(robot, plane, name="x--y")
    _xml(text)
    comment = re.search(r"<!--(.*?)-->", text, re.S).group(1)
    assert comment == (" written by forcectl scene: robot a465_3dof (from a465_3dof's RobotModel: inertias, "
                            "armature, damping, limits) and the workpiece of scenario x- -y ")


# ----------------------------------------------------------------------------------------- fr3, fr3-table
def test_fr3_robot_file():
    """Franka's published kinematics: at q = 0 the flange is at (a7, 0, d1 + d3 + d5 − d_F) = (0.088, 0, 0.926) m,
    the probe's contact point 0.110 m below it; FR3 joint and torque limits."""
    r = load_robot("fr3")
    assert r.n == 7
    np.testing.assert_allclose(r.contact_point(np.zeros(7)), [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107 - 0.110],
                               atol=1e-12)
    np.testing.assert_allclose(r.torque_limits, [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_allclose(r.lower[[3, 5]], [-3.0481, 0.54092])
    np.testing.assert_allclose(r.upper[[3, 5]], [-0.1458, 4.5205])


def test_fr3_table_passes_the_practical_checks_and_runs():
    from forcectl.sim.experiment import run
    from forcectl.theory import check_gains

    rep = check_gains("fr3-table")
    assert rep.practical_holds
    sc = load_scenario("fr3-table", ["timing.t_end=3.5"])
    assert sc.timing.T == 0.001
    res = run(scenario=sc, figures=False)
    assert res.metrics["status"] == "ok"
    t, lam = res.t, res.signals["lambda"][:, 0]
    assert lam[(t > 1.6) & (t < 2.0)].min() > 1.0  # pressed on the table before force control
    w = t >= 3.0
    assert np.abs(lam[w] - 10.0).max() < 0.1


# ----------------------------------------------------------------------------------------- the adapter's pure parts
def test_franka_url():
    assert parse_franka_url("franka://172.16.0.2") == ("172.16.0.2", {})
    host, kw = parse_franka_url("franka://robot.local?realtime=ignore&tare=0&wrench_sign=-1&move=0&torque_rate=500")
    assert host == "robot.local" and kw == {"realtime": False, "tare": False, "wrench_sign": -1.0, "move": False,
                                            "torque_rate": 500.0}
    for bad, msg in [("udp://1.2.3.4:5", "expected franka://HOST"), ("franka://h?speed=3", "unknown option 'speed'"),
                     ("franka://h?realtime=yes", "bad value 'yes' for realtime"),
                     ("franka://h?torque_rate=-1", "torque_rate must be a positive"),
                     ("franka://h?tare_samples=0", "tare_samples must be >= 1")]:
        with pytest.raises(FrankaError, match=msg):
            parse_franka_url(bad)


def test_franka_url_every_option_and_value():
    """Each option of the docstring with each of its values; the host keeps its port; a blank value is a bad
    value (not dropped); each positive number is refused at 0 and taken just above it (0.5)."""
    assert parse_franka_url("franka://10.0.0.2:1337") == ("10.0.0.2:1337", {})
    for key, text, value in [("realtime", "enforce", True), ("realtime", "ignore", False), ("tare", "1", True),
                             ("tare", "0", False), ("wrench_sign", "1", 1.0), ("wrench_sign", "-1", -1.0),
                             ("move", "1", True), ("move", "0", False), ("tare_samples", "3", 3),
                             ("start_tolerance", "0.5", 0.5), ("torque_rate", "0.5", 0.5), ("move_speed", "0.5", 0.5),
                             ("start_accuracy", "0.5", 0.5)]:
        _, kw = parse_franka_url(f"franka://h?{key}={text}")
        assert kw == {key: value} and type(kw[key]) is type(value), (key, text)
    for key in ("start_tolerance", "torque_rate", "move_speed", "start_accuracy"):
        for bad in ("0", "-1", "inf", "nan"):
            url = f"franka://h?{key}={bad}"
            with pytest.raises(FrankaError) as e:
                parse_franka_url(url)
            assert str(e.value) == f"--robot {url!r}: {key} must be a positive number"
    url = "franka://h?tare="
    with pytest.raises(FrankaError) as e:
        parse_franka_url(url)
    assert str(e.value) == f"--robot {url!r}: bad value '' for tare"
    url = "franka://h?speed=3"
    with pytest.raises(FrankaError) as e:
        parse_franka_url(url)
    assert str(e.value) == (f"--robot {url!r}: unknown option 'speed' (known: realtime, tare, tare_samples, "
                            "wrench_sign, start_tolerance, torque_rate, move, move_speed, start_accuracy)")
    assert parse_franka_url("franka://h?tare_samples=1")[1] == {"tare_samples": 1}


def test_collision_thresholds_from_the_safety_section():
    assert collision_thresholds(None) == (list(DEFAULT_TORQUE_THRESHOLDS), list(DEFAULT_TORQUE_THRESHOLDS),
                                          list(DEFAULT_FORCE_THRESHOLDS), list(DEFAULT_FORCE_THRESHOLDS))
    sc = load_scenario("fr3-table")  # torque_limit 40 x4, 8 x3; max_normal_force 40
    lo_t, up_t, lo_f, up_f = collision_thresholds(sc.safety, np.array([87.0] * 4 + [10.0] * 3))
    assert up_t == [60.0] * 4 + [10.0] * 3  # 1.5 x the supervisor's limit, capped at the robot's
    assert lo_t == [30.0] * 4 + [5.0] * 3
    assert up_f == [60.0, 60.0, 60.0, 25.0, 25.0, 25.0] and lo_f == [30.0, 30.0, 30.0, 12.5, 12.5, 12.5]


def test_normal_force_and_rate_limit_by_hand():
    # a table z = 0.45 (n = +z): pushing down with 10 N is lambda = 10
    assert normal_force(Plane([0, 0, 1], [0, 0, 0.45]).gradient(np.zeros(3)), [1.0, 2.0, -10.0]) == pytest.approx([10.0])
    # a ball: the push along -u is the normal force, the tangential part does not count
    s = Sphere([0.0, 0.0, 0.0], 0.2)
    x = np.array([0.0, 0.12, 0.16])  # |x| = 0.2, u = (0, 0.6, 0.8)
    assert normal_force(s.gradient(x), [3.0, -0.6 * 5, -0.8 * 5]) == pytest.approx([5.0])
    # a corner of two orthogonal walls: each row its own push
    g = PlaneSet([[1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 0, 0]]).gradient(np.zeros(3))
    assert normal_force(g, [-4.0, -7.0, 1.0]) == pytest.approx([4.0, 7.0])
    out, limited = rate_limit(np.array([0.0, 5.0, -5.0]), np.array([0.0, 1.0, 1.0]), 1.0)
    assert out.tolist() == [0.0, 2.0, 0.0] and limited
    assert rate_limit(np.array([0.5]), np.array([0.0]), 1.0) == (np.array([0.5]), False)


def test_missing_pylibfranka_is_a_dependency_error(monkeypatch):
    from forcectl.errors import DependencyError

    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    with pytest.raises(DependencyError, match=r"forcectl\[franka\]"):
        FrankaRobot("127.0.0.1", load_scenario("fr3-table")).connect()


# ----------------------------------------------------------------------------------------- against franka-sim
def _sim_python() -> str:
    py = os.environ.get("FORCECTL_FRANKA_SIM_PYTHON", str(ROOT / ".venv-franka-sim" / "bin" / "python"))
    if not Path(py).is_file():
        _need(f"franka-sim's Python {py} is missing")
    ok = subprocess.run([py, "-c", "import franka_sim, mujoco"], capture_output=True, text=True)
    if ok.returncode != 0:
        _need(f"franka-sim does not import in {py}: {ok.stderr.strip()[-300:]}")
    return py


def _free_loopback() -> str:
    """A loopback address whose port 1337 (libfranka's, fixed) is free."""
    for _ in range(50):
        host = f"127.0.{random.randint(1, 254)}.{random.randint(2, 254)}"
        with socket.socket() as s:
            try:
                s.bind((host, 1337))
                return host
            except OSError:
                continue
    raise RuntimeError("no free loopback address for port 1337")


@pytest.fixture
def franka_sim(tmp_path):
    """A franka-sim server on the fr3-table scene (tools/franka_sim_server.py, lockstep 0.5 s), its host and log."""
    try:
        import pylibfranka  # noqa: F401
    except ImportError:
        _need("pylibfranka is not installed (pip install 'forcectl[franka]')")
    py = _sim_python()
    mjcf = tmp_path / "fr3-table.xml"
    assert main(["scene", "fr3-table", "--mjcf", str(mjcf)]) == 0
    host = _free_loopback()
    log = tmp_path / "franka-sim.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([py, str(ROOT / "tools" / "franka_sim_server.py"), "--mjcf", str(mjcf), "--host", host,
                                 "--lockstep", "0.5"], stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while "Server listening" not in log.read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"franka-sim did not start:\n{log.read_text()[-3000:]}")
            time.sleep(0.2)
        yield host, log
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def test_adapter_on_franka_sim_gravity_move_and_refusal(franka_sim):
    """libfranka's own gravity (its model of the served FR3) agrees with the fr3 robot file; the adapter moves
    the robot to the start pose; a start pose 0.3 rad away is refused before anything moves."""
    import pylibfranka

    host, log = franka_sim
    far = load_scenario("fr3-table", ["approach.home=[0.3, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]"])
    with pytest.raises(FrankaError, match=r"0\.3\d* rad from the scenario's start pose at joint 1"):
        FrankaRobot(host, far, realtime=False).connect()
    near = load_scenario("fr3-table", ["approach.home=[0.08, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]"])
    robot = FrankaRobot(host, near, realtime=False)
    info = robot.connect()
    try:
        assert (info.n, info.m, info.T) == (7, 1, 0.001)
        assert robot.moved is not None and robot.moved["largest_step"] > 0.07
        state = robot.robot.read_once()
        q = np.asarray(state.q)
        assert np.abs(q - robot.q_start).max() < 2e-3
        g_lib = np.asarray(robot.franka_model.gravity(state))
        np.testing.assert_allclose(g_lib, load_robot("fr3").gravity(q), atol=1e-4)
        assert np.abs(g_lib).max() > 10  # a real gravity vector (franka-sim reports O_ddP_O via the launcher)
        assert isinstance(robot.robot, pylibfranka.Robot)
    finally:
        robot.close()
    text = log.read_text()
    assert "Received SetCollisionBehavior" in text and "kJointPosition" in text


def test_deploy_fr3_table_on_franka_sim(franka_sim, tmp_path):
    """forcectl deploy fr3-table --robot franka://HOST: contact before t_i, force control from t_i = 2 s, and λ_meas
    (the contact wrench as O_F_ext_hat_K) tracking λ_d = 10 N; measured 2026-12 (README): mean 10.0 N over
    [3, 6] s, 50 ms means within 9.4–10.5 N, RMS |x − x_d| 0.4 mm."""
    from forcectl.hardware.deploy import deploy

    host, log = franka_sim
    sc = load_scenario("fr3-table", ["timing.t_end=6.0"])
    res = deploy(scenario=sc, robot=f"franka://{host}?realtime=ignore", out=tmp_path / "run", figures=False)
    assert res.meta["status"] == "ok", res.meta["deploy"]["stop"]
    assert res.meta["exit_status"] == 0
    adapter = res.meta["deploy"]["adapter"]
    assert "tau - g(q)" in adapter["gravity"]
    assert [list(x) for x in adapter["collision_thresholds"]] == [list(x) for x in collision_thresholds(
        sc.safety, load_robot("fr3").torque_limits)]
    assert any(e["kind"] == "force_control" and abs(e["t"] - 2.0) < 1e-9 for e in res.events)
    t = res.t
    lam = res.signals["lambda_meas"][:, 0]
    assert t[-1] == pytest.approx(6.0) and len(t) > 0.99 * 6001  # (almost) no lost state
    assert np.median(lam[(t > 1.7) & (t < 2.0)]) > 1.0  # contact made in the approach (pressed 2.5 mm)
    w = (t >= 3.0) & (t <= 6.0)
    assert abs(lam[w].mean() - 10.0) < 0.5
    k = 50
    means = np.convolve(lam[w], np.ones(k) / k, mode="valid")
    assert means.min() > 8.5 and means.max() < 11.5
    assert np.mean(lam[w] < 0.5) < 0.25  # single-step contact losses of MuJoCo's contact (docs/franka.md)
    err = np.linalg.norm(res.signals["x"][w] - res.signals["xd"][w], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 2e-3
    assert (tmp_path / "run" / "timeseries.csv").is_file() and (tmp_path / "run" / "timing.csv").is_file()
