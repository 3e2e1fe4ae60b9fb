"""n > 3: the joint reference holds the tool orientation and a null-space posture (redundancy.py).

Measured independently of the solver: the tool axis from Pinocchio's frame placement, closure of q_d
on a closed circle, the contact point, and q̇_d, q̈_d against central differences of q_d.
"""
from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from forcectl.errors import JointLimitError, ModelError, UnreachableError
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


# ---------------------------------------------------------------------- the rules, the start pose, the messages
def test_orientation_mode_rules_and_their_messages():
    from forcectl.task.redundancy import resolve_orientation_mode

    assert [resolve_orientation_mode("auto", n) for n in (4, 5, 6, 7)] == ["none", "none", "constant", "constant"]
    assert resolve_orientation_mode("none", 4) == "none" and resolve_orientation_mode("normal", 6) == "normal"
    with pytest.raises(ModelError) as exc:
        resolve_orientation_mode("tilted", 7)
    assert str(exc.value) == "unknown orientation mode 'tilted'; known: auto, constant, normal, none"
    with pytest.raises(ModelError) as exc:
        resolve_orientation_mode("normal", 5)
    assert str(exc.value) == ("orientation mode 'normal' needs at least 6 joints (3 for the contact point, 3 for the "
                              "orientation); the robot has 5: use mode none")
    _, path = _table("ur5")
    with pytest.raises(ModelError) as exc:
        PoseReference(load_robot("a465_3dof"), path)
    assert str(exc.value) == "a465_3dof: PoseReference is for arms with more than 3 joints (n = 3)"
    with pytest.raises(ModelError) as exc:
        PoseReference(load_robot("ur5"), path, mode="normal")
    assert str(exc.value) == "orientation mode 'normal' needs the surface"


def test_four_joints_are_enough_for_the_contact_point_and_one_posture_row():
    from forcectl.model.robot import RobotModel

    r4 = RobotModel.from_urdf(load_robot("ur5").source, "tool0",
                              locked_joints={"wrist_2_joint": -1.5708, "wrist_3_joint": 0.0},
                              armature=0.1, posture=[0.0, -1.9, 1.9, -1.5708])
    _, path = _table("ur5")
    assert r4.n == 4
    pr = PoseReference(r4, path, t_anchor=0.0)
    q0 = pr.solve(0.0)[0]
    assert pr.k == 3 and pr.Z0.shape == (4, 1)
    assert np.linalg.norm(r4.contact_point(q0) - path.sample(0.0)[0]) < 1e-10
    J = r4.contact_jacobian(q0)
    assert np.abs(J @ pr.Z0).max() < 1e-10
    assert np.linalg.norm((np.eye(4) - np.linalg.pinv(J) @ J) @ (q0 - r4.reference_posture())) < 1e-9
    assert pr.describe() == {"mode": "none", "axis": [0.0, 0.0, 1.0], "direction": None,
                             "posture": [0.0, -1.9, 1.9, -1.5708], "q0": q0.tolist(), "task_dof": 3, "null_dof": 1}


def _axis_kkt(robot, q0, qp, axis_world):
    """‖the part of q₀ − q_p outside the row space of [J_x; (I − aaᵀ)J_ω]‖: zero at the closest start pose with the
    tool axis a held (the spin about a is free)."""
    pin.computeJointJacobians(robot.model, robot.data, q0)
    J6 = pin.getFrameJacobian(robot.model, robot.data, robot.frame_id, pin.LOCAL_WORLD_ALIGNED)
    a = np.asarray(axis_world, float)
    J = np.vstack([J6[:3], (np.eye(3) - np.outer(a, a)) @ J6[3:]])
    return np.linalg.norm((np.eye(robot.n) - np.linalg.pinv(J, rcond=1e-10) @ J) @ (q0 - qp))


def test_start_pose_with_the_tool_axis_asked_is_the_closest_to_the_posture():
    """Mode normal on a ball and mode constant with a direction: at q₀ the contact point is x_d(t₀), the tool
    axis (given as a vector of length 2) is along the asked direction, and q₀ is the pose nearest the posture
    with both (q₀ − q_p in the row space of the constraints); describe() states the start."""
    robot = load_robot("panda")
    ball = Sphere([0.45, 0.0, 0.10], 0.30)
    zc, rc = 0.10 + 0.30 * np.cos(0.4), 0.30 * np.sin(0.4)
    path = CirclePath([0.45, 0.0, zc], rc, [1, 0, 0], [0, 1, 0], 0.0, T_F)
    x0 = path.sample(0.0)[0]
    inward = -(x0 - ball.center) / np.linalg.norm(x0 - ball.center)
    for kw, target in ((dict(mode="normal", surface=ball), inward),
                       (dict(mode="constant", direction=[0.0, 0.6, -2.0]), np.array([0.0, 0.6, -2.0]) / np.hypot(0.6, 2))):
        pr = PoseReference(robot, path, axis=[0.0, 0.0, 2.0], t_anchor=0.0, **kw)
        q = pr.solve(0.0)[0]
        np.testing.assert_allclose(pr.q0, q, atol=1e-10)
        assert np.linalg.norm(robot.contact_point(pr.q0) - x0) < 1e-10
        assert tool_axis_deviation(robot, pr.q0[None], reference=target)[0] < 1e-9
        assert _axis_kkt(robot, pr.q0, robot.reference_posture(), target) < 1e-8
        d = pr.describe()
        assert d["axis"] == [0.0, 0.0, 1.0] and d["q0"] == pr.q0.tolist() and d["task_dof"] == 6
        assert d["null_dof"] == 1 and d["posture"] == robot.reference_posture().tolist()
        assert d["direction"] == (None if kw["mode"] == "normal" else target.tolist())
        assert d["mode"] == kw["mode"]
    assert PoseReference(robot, path).describe()["q0"] is None


def test_posture_and_seed_given_and_the_branch_each_sample_must_lie_on():
    """An explicit posture moves the start pose to the one nearest it; a seed only where the solve starts; a
    start pose off the branch asked (or the default branch) is refused naming the branch, the time and the point."""
    robot = load_robot("ur5")
    _, path = _table("ur5")
    x0 = path.sample(0.0)[0]
    up, down = robot.branches["elbow_up"].seed, robot.branches["elbow_down"].seed
    # the branch's own seed and posture: the start pose lies on it
    q_down = PoseReference(robot, path, mode="constant", branch="elbow_down", t_anchor=0.0).solve(0.0)[0]
    assert q_down[2] < 0
    pr = PoseReference(robot, path, mode="constant", seed=down, posture=list(down), t_anchor=0.0)
    with pytest.raises(JointLimitError) as exc:  # default branch elbow_up, the start found near the other one
        pr.solve(0.0)
    assert np.array_equal(pr.posture, down) and pr.posture.dtype == float
    assert str(exc.value).startswith("ur5: target point [0.4, 0.21, 0.309] m at t = 0.0000 s has no solution on "
                                     "branch 'elbow_up' (found q = [")
    assert np.array_equal(exc.value.point, x0) and exc.value.time == 0.0
    with pytest.raises(JointLimitError) as exc:
        PoseReference(robot, path, mode="constant", branch="elbow_down", seed=up, posture=up, t_anchor=0.0).solve(0.0)
    found = np.round(PoseReference(robot, path, mode="constant", seed=up, posture=up, t_anchor=0.0).solve(0.0)[0], 4)
    assert str(exc.value) == ("ur5: target point [0.4, 0.21, 0.309] m at t = 0.0000 s has no solution on branch "
                              f"'elbow_down' (found q = {found.tolist()})")
    # a seed on the other branch with the posture on this one: the start still goes to the posture's pose
    q_seeded = PoseReference(robot, path, mode="constant", seed=down, posture=up, t_anchor=0.0).solve(0.0)[0]
    np.testing.assert_allclose(q_seeded, found, atol=1e-4)
    with pytest.raises(ModelError, match=r"^ur5: posture has 5 entries, the robot has 6 joints$"):
        PoseReference(robot, path, posture=[0.0] * 5)
    with pytest.raises(ModelError, match=r"^ur5: seed has 4 entries, the robot has 6 joints$"):
        PoseReference(robot, path, seed=[0.0] * 4)


def test_start_pose_outside_the_joint_limits_names_the_joints():
    """Limits moved so that the start pose lies just outside one of them and exactly on two others: only the joint
    outside is named (a joint at its limit is inside)."""
    base = load_robot("panda")
    _, path = _table("panda")
    q0 = PoseReference(base, path, mode="constant", t_anchor=0.0).solve(0.0)[0]
    robot = base.copy()
    robot.lower, robot.upper = base.lower.copy(), base.upper.copy()
    robot.lower[0], robot.upper[1] = q0[0], q0[1]  # at the limit: inside
    robot.upper[3] = q0[3] - 0.1
    with pytest.raises(JointLimitError) as exc:
        PoseReference(robot, path, mode="constant", t_anchor=0.0).solve(0.0)
    x0 = path.sample(0.0)[0]
    assert str(exc.value) == (f"panda: target point {np.round(x0, 6).tolist()} m at t = 0.0000 s needs q = "
                              f"{np.round(q0, 4).tolist()} rad, outside the joint limits of ['{robot.joint_names[3]}']")
    assert np.array_equal(exc.value.point, x0) and exc.value.time == 0.0


def test_an_unreachable_start_is_refused_naming_the_point_the_axis_and_the_time():
    robot = load_robot("ur5")
    far = CirclePath([1.5, 0.11, 0.309], 0.1, [1, 0, 0], [0, 1, 0], 2.0, T_F)  # 1.5 m away: out of reach
    with pytest.raises(UnreachableError) as exc:
        PoseReference(robot, far, mode="none", t_anchor=2.0).solve(2.0)
    assert re.fullmatch(r"ur5: no start pose places 'tool_tip' at \[1\.5, 0\.21, 0\.309\] m near the posture "
                        r"\(residual 0\.\d+\) at t = 2\.0000 s", str(exc.value)), str(exc.value)
    assert np.array_equal(exc.value.point, far.sample(2.0)[0]) and exc.value.time == 2.0
    with pytest.raises(UnreachableError) as exc:
        PoseReference(robot, far, mode="constant", direction=[0, 0, -3], t_anchor=2.0).solve(2.0)
    assert re.fullmatch(r"ur5: no start pose places 'tool_tip' at \[1\.5, 0\.21, 0\.309\] m with the tool axis along "
                        r"\[0\.0, 0\.0, -1\.0\] near the posture \(residual 0\.\d+\) at t = 2\.0000 s", str(exc.value))


def test_tool_axis_deviation_against_the_angle_of_two_vectors():
    """Each row's angle to the first row's axis (or to a reference given as any non-unit vector)."""
    robot = load_robot("ur5")
    q = robot.branches["elbow_up"].seed
    qs = np.array([q, q + [0.3, 0, 0, 0.2, 0, 0], q + [0, 0, 0, 0, 0.2, 0.5]])
    axes = []
    for qi in qs:
        pin.framesForwardKinematics(robot.model, robot.data, qi)
        axes.append(robot.data.oMf[robot.frame_id].rotation[:, 0].copy())  # the frame's x axis, asked as (2, 0, 0)
    axes = np.array(axes)

    def angle(a, b):
        return np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))

    dev = tool_axis_deviation(robot, qs, axis_local=[2, 0, 0])
    np.testing.assert_allclose(dev, [angle(a, axes[0]) for a in axes], atol=1e-7)
    assert dev[1] > 0.1 and dev[2] > 0.1
    ref = [0, 1, 3]
    np.testing.assert_allclose(tool_axis_deviation(robot, qs, axis_local=[2, 0, 0], reference=ref),
                               [angle(a, np.array(ref, float)) for a in axes], atol=1e-7)


def test_solve_takes_a_given_sample_the_first_time_as_anchor_and_names_what_fails_later():
    """Without t_anchor the start pose is at the first time solved; a sample given is used instead of the path's;
    a far start (no warm start) converges to the same q_d; a sample out of reach or outside the joint limits later
    on is refused naming its time and point."""
    from forcectl.task.reference import SegmentPath

    robot = load_robot("ur5")
    _, path = _table("ur5")
    pr = PoseReference(robot, path, mode="constant")  # anchored at the first time solved
    q = pr.solve(2.5)[0]
    assert np.linalg.norm(robot.contact_point(q) - path.sample(2.5)[0]) < 1e-10
    np.testing.assert_allclose(pr.q0, q, atol=1e-12)
    # a sample (x_d, ẋ_d, ẍ_d) given is what is solved, also in mode normal (R_d from the x_d given)
    ref = PoseReference(robot, path, mode="constant", t_anchor=0.0)
    a = ref.solve(4.0, sample=path.sample(7.0))
    b = PoseReference(robot, path, mode="constant", t_anchor=0.0).solve(7.0)
    for u, w in zip(a, b):
        np.testing.assert_allclose(u, w, atol=1e-9)
    ball = Sphere([0.45, 0.11, 0.10], 0.20)
    zc, rc = 0.10 + 0.20 * np.cos(0.5), 0.20 * np.sin(0.5)
    lat = CirclePath([0.45, 0.11, zc], rc, [1, 0, 0], [0, 1, 0], 0.0, T_F)
    n1 = PoseReference(robot, lat, mode="normal", surface=ball, t_anchor=0.0)
    n1.solve(0.0)
    q_given = n1.solve(1.0, sample=lat.sample(3.0))[0]
    q_path = PoseReference(robot, lat, mode="normal", surface=ball, t_anchor=0.0).solve(3.0)[0]
    np.testing.assert_allclose(q_given, q_path, atol=1e-9)
    # the same q_d from a far start with the step limited from the first Newton step on
    far = PoseReference(robot, path, mode="constant", t_anchor=0.0)
    far.newton_steps = 0
    far.solve(0.0)
    np.testing.assert_allclose(far.solve(5.0)[0], PoseReference(robot, path, mode="constant", t_anchor=0.0).solve(5.0)[0],
                               atol=1e-10)
    # a segment running out of reach: the sample at its end is refused, naming it
    x0 = path.sample(0.0)[0]
    seg = SegmentPath(x0, x0 + np.array([1.2345678, 0.0, 0.0]), 0.0, 1.0)
    out = PoseReference(robot, seg, mode="constant", t_anchor=0.0)
    out.solve(0.0)
    with pytest.raises(UnreachableError) as exc:
        out.solve(1.0)
    x1 = seg.sample(1.0)[0]
    assert re.fullmatch(re.escape(f"ur5: target point {np.round(x1, 6).tolist()} m at t = 1.0000 s is unreachable by "
                                  "'tool_tip' with the tool orientation held (constant) (residual ") + r"[0-9.e+-]+\)",
                        str(exc.value)), str(exc.value)
    assert np.array_equal(exc.value.point, x1) and exc.value.time == 1.0
    # joint limits that the start pose is inside and a later sample is not
    qs = {t: PoseReference(robot, path, mode="constant", t_anchor=0.0).solve(t)[0] for t in (0.0, 2.5)}
    j = int(np.argmax(np.abs(qs[2.5] - qs[0.0])))
    tight = robot.copy()
    tight.lower, tight.upper = robot.lower.copy(), robot.upper.copy()
    if qs[2.5][j] > qs[0.0][j]:
        tight.upper[j] = 0.5 * (qs[0.0][j] + qs[2.5][j])
    else:
        tight.lower[j] = 0.5 * (qs[0.0][j] + qs[2.5][j])
    lim = PoseReference(tight, path, mode="constant", t_anchor=0.0)
    lim.solve(0.0)
    with pytest.raises(JointLimitError) as exc:
        lim.solve(2.5)
    x = path.sample(2.5)[0]
    assert str(exc.value).startswith(f"ur5: target point {np.round(x, 6).tolist()} m at t = 2.5000 s needs q = ")
    assert str(exc.value).endswith(f"outside the joint limits of ['{robot.joint_names[j]}']")
    assert np.array_equal(exc.value.point, x) and exc.value.time == 2.5


def test_normal_of_two_constraints_of_unequal_gradient_length_and_the_half_turn():
    """Mode normal on two planes whose gradients have lengths 2 and 1 (a plug-in surface): the tool axis is along
    minus the normalised sum of the two *unit* normals; a tool axis asked to turn by 180° is refused."""
    from forcectl.errors import KinematicsError
    from forcectl.task.redundancy import _min_rotation
    from forcectl.task.reference import SegmentPath
    from forcectl.task.surfaces import CustomSurface

    robot = load_robot("ur5")
    corner = CustomSurface("plugin_surfaces:TwoPlanesFull", {"normals": [[-2.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                                                             "offsets": [-0.9, 0.3]})  # x = 0.45, z = 0.3
    edge = SegmentPath([0.45, 0.05, 0.3], [0.45, 0.15, 0.3], 0.0, 2.0)
    pr = PoseReference(robot, edge, mode="normal", surface=corner, t_anchor=0.0)
    want = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)
    for t in (0.0, 1.0, 2.0):
        q = pr.solve(t)[0]
        assert tool_axis_deviation(robot, q[None], reference=want)[0] < 1e-9
        assert np.linalg.norm(robot.contact_point(q) - edge.sample(t)[0]) < 1e-10
    a = np.array([0.0, 0.6, 0.8])
    np.testing.assert_array_equal(_min_rotation(a, a), np.eye(3))
    with pytest.raises(KinematicsError) as exc:
        _min_rotation(a, -a)
    assert str(exc.value) == "the tool axis would have to turn by 180° (the surface normal reversed)"
    R = _min_rotation(a, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(R @ a, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(R @ np.cross(a, [1.0, 0.0, 0.0]), np.cross(a, [1.0, 0.0, 0.0]), atol=1e-15)


def test_axis_and_direction_as_columns_and_a_direction_in_mode_none_is_not_used():
    robot = load_robot("ur5")
    _, path = _table("ur5")
    pr = PoseReference(robot, path, mode="constant", axis=np.array([[0.0], [0.0], [3.0]]),
                       direction=np.array([[0.0, 0.6, -2.0]]), t_anchor=0.0)
    assert pr.axis_local.shape == (3,) and pr.direction.shape == (3,)
    q = pr.solve(0.0)[0]
    d = np.array([0.0, 0.6, -2.0]) / np.hypot(0.6, 2.0)
    assert tool_axis_deviation(robot, q[None], reference=d)[0] < 1e-9
    q_none = PoseReference(robot, path, mode="none", direction=[0.0, 0.6, -2.0], t_anchor=0.0).solve(0.0)[0]
    q_plain = PoseReference(robot, path, mode="none", t_anchor=0.0).solve(0.0)[0]
    np.testing.assert_allclose(q_none, q_plain, atol=1e-12)
    # the messages print the point to 6 decimals and the tool axis to 4
    far = CirclePath([1.5123456789, 0.11, 0.309], 0.1, [1, 0, 0], [0, 1, 0], 2.0, T_F)
    with pytest.raises(UnreachableError) as exc:
        PoseReference(robot, far, mode="constant", direction=[0.0, 0.6, -2.0], t_anchor=2.0).solve(2.0)
    x = far.sample(2.0)[0]
    assert str(exc.value).startswith(f"ur5: no start pose places 'tool_tip' at {np.round(x, 6).tolist()} m with the "
                                     f"tool axis along {np.round(d, 4).tolist()} near the posture (residual ")
    up = robot.branches["elbow_up"].seed
    _, tpath = _table("ur5")
    odd = CirclePath([0.4012345678, 0.11, 0.309], 0.1, [1, 0, 0], [0, 1, 0], 0.0, T_F)
    with pytest.raises(JointLimitError) as exc:
        PoseReference(robot, odd, mode="constant", branch="elbow_down", seed=up, posture=up, t_anchor=0.0).solve(0.0)
    assert str(exc.value).startswith(f"ur5: target point {np.round(odd.sample(0.0)[0], 6).tolist()} m at t = 0.0000 s")
