"""n > 3: the joint reference holds the tool orientation and a null-space posture (redundancy.py).

Measured independently of the solver: the tool axis from Pinocchio's frame placement, closure of q_d
on a closed circle, the contact point, and q̇_d, q̈_d against central differences of q_d.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl.errors import ModelError
from forcectl.task.redundancy import PoseReference, tool_axis_deviation
from forcectl.task.reference import CirclePath, JointReference
from forcectl.model.robot import load_robot
from forcectl.task.surfaces import Constraint, Plane, Sphere

#: robot → (table height z, circle centre): a 0.1 m circle on the table z = const in front of it
TABLES = {"ur5": (0.309, [0.40, 0.11]), "panda": (0.487, [0.40, 0.0])}
T_F = 10.0
TIMES = np.linspace(0.0, T_F, 126)  # 0.08 s apart: within the warm-start horizon


def _table(name):
    z, c = TABLES[name]
    return Plane([0, 0, 1], [0, 0, z]), CirclePath([c[0], c[1], z], 0.1, [1, 0, 0], [0, 1, 0], 0.0, T_F)


def _fd_check(make, times, h=1e-4, atol_v=1e-7, atol_a=1e-6):
    ref = make()
    for t in times:
        q, qd, qdd = ref(float(t))
        rp, rm = make(), make()
        qp, qdp, _ = rp(float(t) + h)
        qm, qdm, _ = rm(float(t) - h)
        assert np.allclose(qd, (qp - qm) / (2 * h), atol=atol_v)
        assert np.allclose(qdd, (qdp - qdm) / (2 * h), atol=atol_a)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_closed_circle_gives_closed_q_d_and_the_tool_does_not_tilt(name):
    robot = load_robot(name)
    plane, path = _table(name)
    cons = Constraint(robot, plane)
    ref = JointReference(robot, path, t_anchor=0.0)  # orientation mode auto = constant for n >= 6
    ref.precompute(TIMES)
    qs = np.array([ref(float(t))[0] for t in TIMES])
    for t, q in zip(TIMES, qs):
        _, qd, _ = ref(float(t))
        assert np.linalg.norm(robot.contact_point(q) - path.sample(float(t))[0]) < 1e-10
        assert abs(cons.phi(q)[0]) < 1e-10 and abs(cons.jacobian(q) @ qd) < 1e-10
    dev = tool_axis_deviation(robot, qs)
    assert dev.max() < 1e-9  # rad
    assert np.linalg.norm(qs[-1] - qs[0]) < 1e-10
    # the minimum-norm position-only IK this replaces: the tool tilts and q_d does not close
    before, last = [], None
    for t in TIMES:
        last = robot.inverse_kinematics(path.sample(float(t))[0], q_seed=last)
        before.append(last)
    before = np.array(before)
    assert np.degrees(tool_axis_deviation(robot, before).max()) > 5.0
    assert np.linalg.norm(before[-1] - before[0]) > 1e-2
    _fd_check(lambda: JointReference(robot, path, t_anchor=0.0), [1.3, 6.4])


def test_panda_start_pose_is_closest_to_the_posture_and_the_posture_is_held():
    robot = load_robot("panda")
    _, path = _table("panda")
    pr = PoseReference(robot, path, mode="constant", t_anchor=0.0)
    q0 = pr.solve(0.0)[0]
    qp = robot.reference_posture()
    # KKT of min ||q - q_p|| s.t. x(q) = x_d(0): q0 - q_p lies in the row space of J_x(q0)
    J = robot.contact_jacobian(q0)
    assert np.linalg.norm((np.eye(7) - np.linalg.pinv(J) @ J) @ (q0 - qp)) < 1e-9
    assert pr.Z0.shape == (7, 1)
    pin.computeJointJacobians(robot.model, robot.data, q0)
    J6 = pin.getFrameJacobian(robot.model, robot.data, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)
    assert np.abs(J6 @ pr.Z0).max() < 1e-10  # Z0 spans the null space of the pose task at q0
    for t in (2.0, 5.0, 9.0):
        q = pr.solve(t)[0]
        assert abs(float(pr.Z0[:, 0] @ (q - qp))) < 1e-10


def test_normal_mode_on_a_ball_and_direction_option():
    """UR5 tool axis along the inward normal of a sphere over a closed latitude circle."""
    robot = load_robot("ur5")
    ball = Sphere([0.45, 0.11, 0.10], 0.20)
    zc, rc = 0.10 + 0.20 * np.cos(0.5), 0.20 * np.sin(0.5)
    path = CirclePath([0.45, 0.11, zc], rc, [1, 0, 0], [0, 1, 0], 0.0, T_F)
    ref = JointReference(robot, path, orientation={"mode": "normal"}, surface=ball, t_anchor=0.0)
    ref.precompute(TIMES)
    qs = np.array([ref(float(t))[0] for t in TIMES])
    for t, q in zip(TIMES, qs):
        pin.framesForwardKinematics(robot.model, robot.data, q)
        M = robot.data.oMf[robot.frame_id]
        inward = -ball.gradient(M.translation)[0]
        axis = M.rotation[:, 2]
        assert np.arctan2(np.linalg.norm(np.cross(axis, inward)), axis @ inward) < 1e-9
        assert abs(Constraint(robot, ball).phi(q)[0]) < 1e-10
    assert np.linalg.norm(qs[-1] - qs[0]) < 1e-10
    _fd_check(lambda: JointReference(robot, path, orientation={"mode": "normal"}, surface=ball, t_anchor=0.0),
              [3.7], atol_v=1e-7, atol_a=2e-6)
    # constant mode with a world direction of the tool axis at the start
    plane, tpath = _table("ur5")
    pr = PoseReference(robot, tpath, mode="constant", direction=[0.0, 0.3, -1.0], t_anchor=0.0)
    q0 = pr.solve(0.0)[0]
    d = np.array([0.0, 0.3, -1.0]) / np.linalg.norm([0.0, 0.3, -1.0])
    assert tool_axis_deviation(robot, q0[None], reference=d)[0] < 1e-9


def test_orientation_needs_six_joints():
    from forcectl.model.robot import RobotModel

    r5 = RobotModel.from_urdf(load_robot("ur5").source, "tool0", locked_joints={"wrist_3_joint": 0.0},
                              armature=0.1, posture=[0.0, -1.9, 1.9, -1.5708, -1.5708])
    _, path = _table("ur5")
    assert r5.n == 5
    with pytest.raises(ModelError, match="needs at least 6 joints"):
        PoseReference(r5, path, mode="constant")
    pr = PoseReference(r5, path, mode="auto", t_anchor=0.0)
    assert pr.mode == "none" and pr.k == 3
    qs = np.array([pr.solve(float(t))[0] for t in TIMES[::5]])
    assert np.linalg.norm(qs[-1] - qs[0]) < 1e-8  # the posture closes the path even without orientation
