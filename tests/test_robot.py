"""Properties 2.1–2.4 of H and C, and the contact kinematics against finite differences."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forcectl.errors import JointLimitError, ModelError, UnreachableError
from forcectl.model.robot import load_robot

from conftest import random_config
import math
import re
import pinocchio as pin
from forcectl.errors import DependencyError
from forcectl.model.robot import IKBranch, RobotModel, builtin_robots, resolve_urdf, robot_parameters

EPS = 1e-6


@pytest.fixture(params=["a465", "planar"])
def robot(request):
    return request.getfixturevalue(request.param)


def test_inertia_symmetric_positive_definite_with_armature(robot, rng):
    for _ in range(20):
        q = random_config(robot, rng)
        H = robot.inertia(q)
        assert np.allclose(H, H.T, atol=1e-14)
        assert np.linalg.eigvalsh(H)[0] > 0
        # armature is on the diagonal: H - diag(armature) is the rigid-body inertia (still PSD)
        assert np.linalg.eigvalsh(H - np.diag(robot.armature))[0] > -1e-12
        assert np.allclose(robot.inertia_inverse(q) @ H, np.eye(robot.n), atol=1e-10)


def test_a465_inertia_matches_the_finding(a465):
    """docs/robot.md: λ_min(H) ≈ 0.38 kg·m² at the paper's start pose (0.626, 0, 0.585) m."""
    q = a465.inverse_kinematics(np.array([0.626, 0.0, 0.585]))
    assert np.linalg.eigvalsh(a465.inertia(q))[0] == pytest.approx(0.38, abs=0.01)


def test_hdot_minus_2c_is_skew(robot, rng):
    """Property 2.2 with Ḣ from central differences along q̇ (error O(ε²))."""
    for _ in range(10):
        q, v = random_config(robot, rng), rng.normal(size=robot.n)
        Hdot = (robot.inertia(q + EPS * v) - robot.inertia(q - EPS * v)) / (2 * EPS)
        N = Hdot - 2 * robot.coriolis(q, v)
        assert np.abs(N + N.T).max() < 1e-7


def test_coriolis_christoffel_symmetry(robot, rng):
    """Property 2.3: C(q,x)y = C(q,y)x, and C(q,v)v = RNEA(q,v,0) − g."""
    for _ in range(10):
        q, x, y = random_config(robot, rng), rng.normal(size=robot.n), rng.normal(size=robot.n)
        assert np.allclose(robot.coriolis(q, x) @ y, robot.coriolis(q, y) @ x, atol=1e-12)
        cvv = robot.inverse_dynamics(q, x, np.zeros(robot.n)) - robot.gravity(q)
        assert np.allclose(robot.coriolis(q, x) @ x, cvv, atol=1e-12)


def test_coriolis_linear_in_velocity(robot, rng):
    """Property 2.4 rests on C(q,x) being linear in x: ‖C(q,x)‖ ≤ k_c‖x‖."""
    q, x, y = random_config(robot, rng), rng.normal(size=robot.n), rng.normal(size=robot.n)
    assert np.allclose(robot.coriolis(q, 2 * x + 3 * y), 2 * robot.coriolis(q, x) + 3 * robot.coriolis(q, y), atol=1e-12)


def test_dynamics_consistent(robot, rng):
    q, v, a = random_config(robot, rng), rng.normal(size=robot.n), rng.normal(size=robot.n)
    tau = robot.inverse_dynamics(q, v, a)
    assert np.allclose(tau, robot.inertia(q) @ a + robot.coriolis(q, v) @ v + robot.gravity(q), atol=1e-10)
    assert np.allclose(robot.forward_dynamics(q, v, tau), a, atol=1e-10)


def test_contact_jacobian_against_finite_differences(robot, rng):
    for _ in range(10):
        q = random_config(robot, rng)
        J = robot.contact_jacobian(q)
        Jfd = np.column_stack([(robot.contact_point(q + EPS * e) - robot.contact_point(q - EPS * e)) / (2 * EPS)
                               for e in np.eye(robot.n)])
        assert np.abs(J - Jfd).max() < 1e-8


def test_contact_jacobian_dot_against_finite_differences(robot, rng):
    for _ in range(10):
        q, v = random_config(robot, rng), rng.normal(size=robot.n)
        dJ = robot.contact_jacobian_dot(q, v)
        dJfd = (robot.contact_jacobian(q + EPS * v) - robot.contact_jacobian(q - EPS * v)) / (2 * EPS)
        assert np.abs(dJ - dJfd).max() < 1e-7
        x, J, dJ2 = robot.contact_kinematics(q, v)
        assert np.allclose(x, robot.contact_point(q)) and np.allclose(J, robot.contact_jacobian(q))
        assert np.allclose(dJ2, dJ)


def test_inverse_kinematics_round_trip_and_branches(a465):
    x = np.array([0.4, 0.0, 0.9])
    up = a465.inverse_kinematics(x, branch="elbow_up")
    down = a465.inverse_kinematics(x, branch="elbow_down")
    assert np.linalg.norm(a465.contact_point(up) - x) < 1e-10
    assert np.linalg.norm(a465.contact_point(down) - x) < 1e-10
    assert up[2] > 0 > down[2]
    # the paper's wall point is reachable elbow-up only (elbow-down needs J2 beyond +90°)
    with pytest.raises(JointLimitError, match="joint2"):
        a465.inverse_kinematics(np.array([0.626, 0.03, 0.56]), branch="elbow_down")


def test_inverse_kinematics_errors(a465):
    with pytest.raises(UnreachableError, match=r"unreachable") as exc:
        a465.inverse_kinematics(np.array([1.5, 0.0, 0.5]), time=17.0)
    assert "t = 17.0000 s" in str(exc.value) and exc.value.time == 17.0
    # below the base, reachable by length only with J2 beyond its ±90° limit
    with pytest.raises(JointLimitError, match="joint limits"):
        a465.inverse_kinematics(np.array([0.3, 0.0, -0.3]))
    with pytest.raises(ModelError, match="unknown IK branch"):
        a465.inverse_kinematics(np.array([0.6, 0.0, 0.5]), branch="sideways")


def test_builtin_model_parameters():
    r = load_robot("a465_3dof")
    assert r.n == 3 and r.contact_frame == "tool_tip"
    assert np.allclose(r.armature, 0.3) and np.allclose(r.damping, 5.0) and np.allclose(r.coulomb_friction, 2.0)
    assert np.allclose(r.torque_limits, [39.5, 66.08, 39.5])
    assert r.encoder_resolution == pytest.approx(2 * np.pi / 400000, rel=1e-3)
    # straight up: 0.3302 + 0.3048 + 0.3302 + 0.0762 + 0.05 m
    assert r.contact_point(np.zeros(3)) == pytest.approx([0.0, 0.0, 1.0914], abs=1e-12)
    with pytest.raises(ModelError, match="unknown robot"):
        load_robot("no_such_robot")


def test_robot_parameter_files_are_parsed_once_and_re_read_when_changed(tmp_path):
    """robot_parameters keeps a parsed file per process (a study builds the same robot per run): the
    same mapping again, a caller's changes to it do not leak into the next call, and an edited file
    is read again."""
    import os
    import shutil

    from forcectl.model import robot as robot_mod

    src = Path(robot_mod.__file__).parents[1] / "robots"
    shutil.copy(src / "a465_3dof.urdf", tmp_path / "a465_3dof.urdf")
    text = (src / "a465_3dof.yaml").read_text()
    p = tmp_path / "arm.yaml"
    p.write_text(text)
    a, _ = robot_mod.robot_parameters(p)
    assert a["damping"] == [5.0, 5.0, 5.0] and a["urdf"] == str((tmp_path / "a465_3dof.urdf").resolve())
    a["damping"][0] = 99.0
    b, _ = robot_mod.robot_parameters(p)
    assert b["damping"] == [5.0, 5.0, 5.0]
    p.write_text(text.replace("damping: [5.0, 5.0, 5.0]", "damping: [6.0, 6.0, 6.0]"))
    st = p.stat()
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a distinct mtime even on a coarse clock
    c, _ = robot_mod.robot_parameters(p)
    assert c["damping"] == [6.0, 6.0, 6.0]
    assert load_robot(str(p)).damping.tolist() == [6.0, 6.0, 6.0]


# --------------------- IK branches, parameter vectors, joint types, tool frames and parameter files
L1, L2 = 0.4, 0.3


IXX = 0.0312345678901234  # more digits than describe() keeps (12)


def _urdf(j1="revolute", j2="revolute", lim1='<limit lower="-3.0" upper="3.0" effort="0" velocity="5"/>',
          lim2='<limit lower="-2.8" upper="2.8" effort="1" velocity="5"/>', dyn1="", dyn2="", extra=""):
    return f"""<?xml version="1.0"?>
<robot name="arm2">
  <link name="base"/>
  <joint name="j1" type="{j1}">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0"/><axis xyz="0 1 0"/>{lim1}{dyn1}
  </joint>
  <link name="l1">
    <inertial><origin xyz="0 0 0.2"/><mass value="2.0"/>
      <inertia ixx="{IXX}" iyy="0.03" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j2" type="{j2}">
    <parent link="l1"/><child link="l2"/><origin xyz="0 0 {L1}"/><axis xyz="0 1 0"/>{lim2}{dyn2}
  </joint>
  <link name="l2">
    <inertial><origin xyz="0 0 0.15"/><mass value="1.0"/>
      <inertia ixx="0.008" iyy="0.008" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="tip_joint" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0 0 {L2}"/></joint>
  <link name="tip"/>{extra}
</robot>
"""


def _write(tmp_path: Path, text: str, name: str = "arm2.urdf") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _x(q):
    return np.array([L1 * math.sin(q[0]) + L2 * math.sin(q[0] + q[1]), 0.0,
                     L1 * math.cos(q[0]) + L2 * math.cos(q[0] + q[1])])


def _ik(x, z, up: bool):
    """Closed-form IK of the planar arm (x along world x, z up): elbow sign +1 (up) or −1."""
    c2 = (x * x + z * z - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    q2 = math.acos(c2) * (1 if up else -1)
    q1 = math.atan2(x, z) - math.atan2(L2 * math.sin(q2), L1 + L2 * math.cos(q2))
    return np.array([q1, q2])


def test_ik_branch_contains_truth_table():
    seed = np.zeros(2)
    q_neg, q_zero, q_pos = np.array([0.0, -0.5]), np.array([0.0, 0.0]), np.array([0.0, 0.5])
    assert IKBranch(seed, None, 1).contains(q_neg) and IKBranch(seed, None, 0).contains(q_neg)
    assert IKBranch(seed, 1, 0).contains(q_neg)
    assert IKBranch(seed, 1, 1).contains(q_pos) and not IKBranch(seed, 1, 1).contains(q_neg)
    assert IKBranch(seed, 1, -1).contains(q_neg) and not IKBranch(seed, 1, -1).contains(q_pos)
    assert not IKBranch(seed, 1, 1).contains(q_zero) and not IKBranch(seed, 1, -1).contains(q_zero)


def test_defaults_from_the_urdf_and_per_joint_vectors(tmp_path):
    dyn = '<dynamics damping="0.5" friction="0.25"/>'
    p = _write(tmp_path, _urdf(dyn1=dyn, dyn2='<dynamics damping="0.7" friction="0.125"/>'))
    r = RobotModel.from_urdf(p, "tip")
    assert r.name == "arm2" and r.source == str(p) and r.tool is None and r.encoder_resolution == 0.0
    assert r.damping.tolist() == [0.5, 0.7] and r.coulomb_friction.tolist() == [0.25, 0.125]
    assert np.array_equal(r.D, np.diag([0.5, 0.7]))
    # effort 0 means no limit, effort 1 N·m is a limit
    assert r.torque_limits.tolist() == [np.inf, 1.0]
    # D is applied explicitly: Pinocchio's own damping and friction are zeroed
    assert r.model.damping.tolist() == [0.0, 0.0] and r.model.friction.tolist() == [0.0, 0.0]
    assert r.lower.tolist() == [-3.0, -2.8] and r.upper.tolist() == [3.0, 2.8]
    given = RobotModel.from_urdf(p, "tip", damping=[1, 2], coulomb_friction=3, torque_limits=[4, 5], name="given",
                                 encoder_resolution=1e-3)
    assert given.name == "given" and given.encoder_resolution == 1e-3
    for v, want in ((given.damping, [1.0, 2.0]), (given.coulomb_friction, [3.0, 3.0]), (given.torque_limits, [4.0, 5.0])):
        assert v.dtype == float and v.shape == (2,) and v.tolist() == want
    flat = RobotModel.from_urdf(p, "tip", damping=[[1.5, 2.5]], armature=[[0.1, 0.2]])
    assert flat.damping.shape == (2,) and flat.damping.tolist() == [1.5, 2.5]
    assert flat.armature.tolist() == [0.1, 0.2]
    # the dataclass itself, straight from a Pinocchio model: no damping, no friction
    m = pin.buildModelFromUrdf(str(p))
    d = RobotModel(model=m, contact_frame="tip", posture=[1, 2])
    assert d.damping.tolist() == [0.0, 0.0] and d.coulomb_friction.tolist() == [0.0, 0.0]
    assert isinstance(d.posture, np.ndarray) and d.posture.dtype == float and d.posture.tolist() == [1.0, 2.0]
    assert d.name == "robot" and d.joint_names == ["j1", "j2"] and d.n == 2 and d.frame_id == m.getFrameId("tip")
    assert RobotModel(model=pin.buildModelFromUrdf(str(p)), contact_frame="tip").posture is None


def test_vector_length_errors_name_the_parameter(tmp_path):
    p = _write(tmp_path, _urdf())
    for key in ("damping", "coulomb_friction", "torque_limits", "posture"):
        with pytest.raises(ModelError, match=rf"^arm2: {key} has 3 entries, the robot has 2 joints$"):
            RobotModel.from_urdf(p, "tip", **{key: [1.0, 2.0, 3.0]})
    with pytest.raises(ModelError, match=r"^bob: posture has 3 entries, the robot has 2 joints$"):
        RobotModel(model=pin.buildModelFromUrdf(str(p)), contact_frame="tip", name="bob", posture=[1.0, 2.0, 3.0])
    with pytest.raises(ModelError, match=r"^arm2: armature has 3 entries, the robot has 2 joints$"):
        RobotModel.from_urdf(p, "tip", armature=[1.0, 2.0, 3.0])
    with pytest.raises(ModelError, match=rf"^bob: no frame named 'nope'; frames are \[.*'tip'\]$"):
        RobotModel(model=pin.buildModelFromUrdf(str(p)), contact_frame="nope", name="bob")
    with pytest.raises(ModelError, match=rf"^URDF file not found: {re.escape(str(tmp_path / 'none.urdf'))}$"):
        RobotModel.from_urdf(tmp_path / "none.urdf", "tip")
    bad = _write(tmp_path, "<robot name='x'><link name='a'/><joint name='j' type='revolute'></robot>", "bad.urdf")
    with pytest.raises(ModelError, match=rf"^cannot parse URDF {re.escape(str(bad))}: .+"):
        RobotModel.from_urdf(bad, "tip")
    with pytest.raises(ModelError, match=r"^arm2: default_branch 'b' is not one of \['a'\]$"):
        RobotModel.from_urdf(p, "tip", branches={"a": {"seed": [0, 1]}}, default_branch="b")


def test_branches_parse_seed_joint_and_sign(tmp_path):
    p = _write(tmp_path, _urdf())
    r = RobotModel.from_urdf(p, "tip", branches={"up": {"seed": [0, 1], "joint": "j2", "sign": 3},
                                                 "down": {"seed": [0, -1], "joint": 0, "sign": -0.5},
                                                 "free": {"seed": [0.5, 0.5]}})
    assert r.default_branch == "up"  # the first
    up, down, free = r.branches["up"], r.branches["down"], r.branches["free"]
    assert up.seed.dtype == float and up.seed.tolist() == [0.0, 1.0] and up.joint == 1 and up.sign == 1
    assert down.joint == 0 and down.sign == -1 and free.joint is None and free.sign == 0
    with pytest.raises(ModelError, match=r"^arm2: IK branch seed has 3 entries, expected 2$"):
        RobotModel.from_urdf(p, "tip", branches={"a": {"seed": [0, 1, 2]}})
    with pytest.raises(ModelError, match=r"^arm2: IK branch joint 'j9' not in \['j1', 'j2'\]$"):
        RobotModel.from_urdf(p, "tip", branches={"a": {"seed": [0, 1], "joint": "j9"}})
    assert RobotModel.from_urdf(p, "tip").default_branch is None


def test_reference_posture_order(tmp_path):
    p = _write(tmp_path, _urdf())
    br = {"a": {"seed": [0.1, 0.2]}, "b": {"seed": [0.3, 0.4]}}
    r = RobotModel.from_urdf(p, "tip", branches=br)
    assert r.reference_posture().tolist() == [0.1, 0.2] and r.reference_posture("b").tolist() == [0.3, 0.4]
    r.reference_posture()[0] = 9.0  # a copy
    assert r.branches["a"].seed.tolist() == [0.1, 0.2]
    none = RobotModel.from_urdf(p, "tip")
    n = none.reference_posture()
    assert n.dtype == float and n.tolist() == [0.0, 0.0]
    withp = RobotModel.from_urdf(p, "tip", branches=br, posture=[0.5, 0.6])
    assert withp.reference_posture("b").tolist() == [0.5, 0.6]


def test_copy_is_independent_and_describe_is_the_model(tmp_path):
    p = _write(tmp_path, _urdf(dyn1='<dynamics damping="0.5" friction="0.25"/>'))
    r = RobotModel.from_urdf(p, "l2", tool={"translation": [0, 0, L2], "name": "probe"}, posture=[0.1, 0.2],
                             gains={"K_R": [[1.0, 2.0]]})
    c = r.copy()
    q = np.array([0.3, 0.4])
    assert np.allclose(c.inertia(q), r.inertia(q), rtol=0, atol=1e-15) and c.data is not r.data
    for name in ("damping", "coulomb_friction", "torque_limits", "D", "lower", "upper", "posture"):
        a, b = getattr(r, name), getattr(c, name)
        assert np.array_equal(a, b) and not np.shares_memory(a, b), name
    assert c.locked_joints == {} and c.continuous_joints == [] and c.default_gains == {"K_R": [[1.0, 2.0]]}
    c.default_gains["K_R"][0][0] = 7.0
    c.tool["translation"][0] = 7.0
    assert r.default_gains == {"K_R": [[1.0, 2.0]]} and r.tool["translation"] == [0.0, 0.0, L2]
    d = r.describe()
    assert d == {
        "name": "arm2", "source": str(p), "contact_frame": "probe", "armature": [0.0, 0.0],
        "damping": [0.5, 0.0], "coulomb_friction": [0.25, 0.0], "torque_limits": [math.inf, 1.0],
        "joints": ["j1", "j2"], "locked_joints": {}, "continuous_joints": [],
        "tool": {"parent": "l2", "name": "probe", "translation": [0.0, 0.0, L2], "rpy": [0.0, 0.0, 0.0]},
        "posture": [0.1, 0.2],
        "links": [{"joint": "j1", "mass": 2.0, "com": [0.0, 0.0, 0.2],
                   "inertia_com": [[round(IXX, 12), 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.002]]},
                  {"joint": "j2", "mass": 1.0, "com": [0.0, 0.0, 0.15],
                   "inertia_com": [[0.008, 0.0, 0.0], [0.0, 0.008, 0.0], [0.0, 0.0, 0.001]]}],
    }
    assert all(isinstance(v, float) for v in d["tool"]["translation"] + d["tool"]["rpy"])
    assert RobotModel.from_urdf(p, "tip").describe()["posture"] is None
    # the contact point of the tool is the tip of the arm
    assert np.allclose(r.contact_point(q), _x(q), rtol=0, atol=1e-15)


def test_coriolis_product_and_within_limits(tmp_path, rng):
    r = RobotModel.from_urdf(_write(tmp_path, _urdf()), "tip")
    for _ in range(3):
        q, v = rng.uniform(-2, 2, 2), rng.normal(size=2)
        cv = pin.rnea(r.model, r.data, q, v, np.zeros(2)) - pin.computeGeneralizedGravity(r.model, r.data, q)
        assert np.allclose(r.coriolis_product(q, v, v), cv, rtol=0, atol=1e-12)
    lo, hi = np.array([-3.0, -2.8]), np.array([3.0, 2.8])
    assert r.within_limits(lo) and r.within_limits(hi) and not r.within_limits(hi + [0.0, 1e-9])
    assert not r.within_limits(lo + [0.05, 0.0], margin=0.1) and not r.within_limits(hi - [0.0, 0.05], margin=0.1)
    assert r.within_limits(lo + 0.1, margin=0.1) and r.within_limits(np.zeros(2), margin=0.1)


def test_inverse_kinematics_branches_seeds_and_messages(tmp_path):
    p = _write(tmp_path, _urdf())
    br = {"up": {"seed": [0.3, 1.2], "joint": "j2", "sign": 1}, "down": {"seed": [0.9, -1.2], "joint": "j2", "sign": -1}}
    r = RobotModel.from_urdf(p, "tip", branches=br, default_branch="down")
    x = _x([0.4123456, 0.9123456])
    want_up, want_down = _ik(x[0], x[2], True), _ik(x[0], x[2], False)
    assert np.allclose(r.inverse_kinematics(x), want_down, rtol=0, atol=1e-9)  # the default branch
    assert np.allclose(r.inverse_kinematics(x, branch="up"), want_up, rtol=0, atol=1e-9)
    assert np.allclose(r.inverse_kinematics(x.tolist(), q_seed=[0, -1]), want_down, rtol=0, atol=1e-9)
    # the seed decides; the branch is checked: an elbow-up seed on the elbow-down branch fails
    with pytest.raises(JointLimitError) as ei:
        r.inverse_kinematics(x, q_seed=want_up + 0.01, time=0.123456)
    q = np.round(want_up, 4).tolist()
    assert str(ei.value) == (f"arm2: target point {np.round(x, 6).tolist()} m at t = 0.1235 s has no solution on "
                             f"branch 'down' near the seed (found q = {q})")
    assert np.array_equal(ei.value.point, x) and ei.value.time == 0.123456
    with pytest.raises(JointLimitError, match=r"branch 'up' near the seed"):
        r.inverse_kinematics(x, branch="up", q_seed=want_down - 0.01)
    with pytest.raises(ModelError, match=r"^arm2: unknown IK branch 'side'; known: \['up', 'down'\]$"):
        r.inverse_kinematics(x, branch="side")
    # no branches: the neutral configuration (0, 0) starts it, or an integer seed
    free = RobotModel.from_urdf(p, "tip")
    assert np.allclose(free.inverse_kinematics(x, q_seed=[0, 1]), want_up, rtol=0, atol=1e-9)
    assert np.allclose(free.inverse_kinematics(x, q_seed=[1, -1]), want_down, rtol=0, atol=1e-9)
    qn = free.inverse_kinematics(_x([0.3, 0.0]))  # the straight arm turned: reached from the neutral (0, 0)
    assert np.allclose(_x(qn), _x([0.3, 0.0]), rtol=0, atol=1e-6) and abs(qn[1]) < 1e-3


def test_inverse_kinematics_unreachable_and_limits_messages(tmp_path):
    p = _write(tmp_path, _urdf())
    r = RobotModel.from_urdf(p, "tip")
    far = [1, 0, 0]  # integers: 1 m, beyond 0.7 m of reach
    with pytest.raises(UnreachableError) as ei:
        r.inverse_kinematics(far, q_seed=[1.0, 0.1])
    msg = str(ei.value)
    assert re.fullmatch(r"arm2: target point \[1\.0, 0\.0, 0\.0\] m is unreachable by 'tip' "
                        r"\(closest residual 0\.3 m\)", msg), msg
    assert np.array_equal(ei.value.point, [1.0, 0.0, 0.0]) and ei.value.time is None
    # straight up, beyond reach, from the straight arm: Jᵀe = 0, no step helps; it stops and says so
    with pytest.raises(UnreachableError, match=r"^arm2: target point \[0\.0, 0\.0, 1\.0\] m is unreachable by 'tip' "
                                               r"\(closest residual 0\.3 m\)$"):
        r.inverse_kinematics([0.0, 0.0, 1.0], q_seed=[0.0, 0.0])
    with pytest.raises(UnreachableError) as ei:
        r.inverse_kinematics([0.1234567, 0.0, 0.5], max_iter=0, time=2.0)
    assert str(ei.value) == ("arm2: target point [0.123457, 0.0, 0.5] m at t = 2.0000 s is unreachable by 'tip' "
                             "(closest residual inf m)")
    # limits: j2 within ±0.5 only
    lim = _write(tmp_path, _urdf(lim2='<limit lower="-0.5" upper="0.5" effort="1" velocity="5"/>'), "lim.urdf")
    rl = RobotModel.from_urdf(lim, "tip")
    target = _x([0.2345678, 1.0])
    with pytest.raises(JointLimitError) as ei:
        rl.inverse_kinematics(target, q_seed=[0.2, 1.0], time=1.5)
    qf = _ik(target[0], target[2], True)
    assert str(ei.value) == (f"lim: target point {np.round(target, 6).tolist()} m at t = 1.5000 s needs q = "
                             f"{np.round(qf, 4).tolist()} rad, outside the joint limits of ['j2']")
    assert np.array_equal(ei.value.point, target) and ei.value.time == 1.5


def test_joint_types_continuous_and_locked(tmp_path):
    pris = _write(tmp_path, _urdf(j1="prismatic", lim1='<limit lower="-0.1" upper="0.1" effort="1" velocity="1"/>'),
                  "pris.urdf")
    with pytest.raises(ModelError, match=r"^pris: joint 'j1' is prismatic; forcectl models revolute joints only \(q in "
                                         r"rad, the gain conditions and encoders in rad\)\. Lock it at a value \(m\) "
                                         r"with locked_joints: \{j1: VALUE\} in the robot parameter file$"):
        RobotModel.from_urdf(pris, "tip")
    with pytest.raises(ModelError, match=r"^arm2: joint 'j1' is prismatic"):
        RobotModel(model=pin.buildModelFromUrdf(str(pris)), contact_frame="tip", name="arm2")
    fl = _write(tmp_path, _urdf(j1="floating", lim1=""), "float.urdf")
    with pytest.raises(ModelError, match=r"^float: joint 'j1' is of type JointModelFreeFlyer; forcectl models one-DOF "
                                         r"revolute joints only \(lock it with locked_joints, or make it fixed in the "
                                         r"URDF\)$"):
        RobotModel.from_urdf(fl, "tip")
    with pytest.raises(ModelError, match=r"^float: locked joint 'j1' has 6 DOF; only one-DOF joints can be locked here$"):
        RobotModel.from_urdf(fl, "tip", locked_joints={"j1": 0.0})
    # a continuous joint without a <limit>, and one with: unbounded, the other joint keeps its limits
    for lim1, effort in (("", math.inf), ('<limit effort="7" velocity="1"/>', 7.0)):
        c = RobotModel.from_urdf(_write(tmp_path, _urdf(j1="continuous", lim1=lim1), "c.urdf"), "tip")
        assert c.continuous_joints == ["j1"] and c.n == 2 and c.model.nq == 2
        assert c.lower.tolist() == [-math.inf, -2.8] and c.upper.tolist() == [math.inf, 2.8]
        assert c.torque_limits.tolist() == [effort, 1.0]
        assert np.allclose(c.contact_point(np.array([4.0, 0.3])), _x([4.0, 0.3]), rtol=0, atol=1e-14)
    cont = _write(tmp_path, _urdf(j1="continuous"), "c.urdf")
    # a locked continuous joint at 0.7 rad: the remaining arm sees q₁ = 0.7
    lc = RobotModel.from_urdf(cont, "tip", locked_joints={"j1": 0.7})
    assert lc.n == 1 and lc.continuous_joints == [] and lc.locked_joints == {"j1": 0.7}
    assert np.allclose(lc.contact_point(np.array([0.3])), _x([0.7, 0.3]), rtol=0, atol=1e-14)


def test_locked_joint_bounds_and_messages(tmp_path):
    p = _write(tmp_path, _urdf())
    lo, hi = -2.8, 2.8
    for v in (lo - 1e-12, hi + 1e-12, hi, lo):
        r = RobotModel.from_urdf(p, "tip", locked_joints={"j2": v})
        assert r.n == 1 and np.allclose(r.contact_point(np.array([0.2])), _x([0.2, v]), rtol=0, atol=1e-14)
    for v in (lo - 1e-9, lo - 0.5, hi + 1e-9):
        with pytest.raises(ModelError, match=rf"^arm2: locked_joints\.j2 = {re.escape(str(v))} is outside the "
                                             r"joint's limits \[-2\.8, 2\.8\]$"):
            RobotModel.from_urdf(p, "tip", locked_joints={"j2": v})
    with pytest.raises(ModelError, match=r"^arm2: locked_joints\.j2 must be a finite number \(got nan\)$"):
        RobotModel.from_urdf(p, "tip", locked_joints={"j2": float("nan")})
    with pytest.raises(ModelError, match=r"^arm2: locked_joints names 'j7', which is not a joint of arm2\.urdf "
                                         r"\(\['j1', 'j2'\]\)$"):
        RobotModel.from_urdf(p, "tip", locked_joints={"j7": 0.0})
    # a revolute joint without position limits (lower = upper = 0) can be locked anywhere
    free = _write(tmp_path, _urdf(lim2='<limit effort="1" velocity="5"/>'), "free.urdf")
    r = RobotModel.from_urdf(free, "tip", locked_joints={"j2": 0.5})
    assert np.allclose(r.contact_point(np.array([0.1])), _x([0.1, 0.5]), rtol=0, atol=1e-14)


def test_tool_frame_defaults_errors_and_description(tmp_path):
    p = _write(tmp_path, _urdf())
    r = RobotModel.from_urdf(p, "tip", tool={})
    q = np.array([0.3, -0.4])
    assert r.contact_frame == "tool" and np.allclose(r.contact_point(q), _x(q), rtol=0, atol=1e-15)
    assert r.tool == {"parent": "tip", "name": "tool", "translation": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}
    f = r.model.frames[r.frame_id]
    assert f.parentFrame == r.model.getFrameId("tip") and f.type == pin.FrameType.OP_FRAME
    # a tool 0.1 m along the tip's z, turned by rpy: given as integers and as a nested list
    t = RobotModel.from_urdf(p, "tip", tool={"translation": [[0, 0, 1]], "rpy": [[0, 1, 0]]})
    assert t.tool["translation"] == [0.0, 0.0, 1.0] and t.tool["rpy"] == [0.0, 1.0, 0.0]
    assert all(isinstance(v, float) for v in t.tool["translation"] + t.tool["rpy"])
    assert np.allclose(t.contact_point(q), _x(q) + [math.sin(q.sum()), 0, math.cos(q.sum())], rtol=0, atol=1e-14)
    pin.framesForwardKinematics(t.model, t.data, q)
    Ry = lambda a: np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    assert np.allclose(t.data.oMf[t.frame_id].rotation, Ry(q.sum()) @ Ry(1.0), rtol=0, atol=1e-14)
    with pytest.raises(ModelError, match=r"^arm2: tool has unknown keys \['offset', 'z'\]; known: translation, rpy, "
                                         r"name$"):
        RobotModel.from_urdf(p, "tip", tool={"offset": 1, "z": 2})
    with pytest.raises(ModelError, match=r"^arm2: no frame named 'hand' to mount the tool on; frames are \[.*'tip'\]$"):
        RobotModel.from_urdf(p, "hand", tool={})
    msg = r"^arm2: tool\.translation \(m\) and tool\.rpy \(rad\) need three finite numbers each$"
    for bad in ({"translation": [0, 0]}, {"rpy": [0, 0]}, {"translation": [0, 0, math.nan]}, {"rpy": [0, math.inf, 0]}):
        with pytest.raises(ModelError, match=msg):
            RobotModel.from_urdf(p, "tip", tool=bad)
    with pytest.raises(ModelError, match=r"^arm2: tool\.name 'l1' is already a frame of the model; choose another "
                                         r"name$"):
        RobotModel.from_urdf(p, "tip", tool={"name": "l1"})


def test_resolve_urdf_and_parameter_files(tmp_path, monkeypatch):
    ur5 = resolve_urdf("example-robot-data://ur_description/urdf/ur5_robot.urdf", tmp_path)
    assert ur5.is_file() and ur5.name == "ur5_robot.urdf"
    assert resolve_urdf("example-robot-data:///ur_description/urdf/ur5_robot.urdf/", tmp_path) == ur5
    with pytest.raises(DependencyError, match=r"^the robot's URDF 'no-such-dist-q://a://b' is shipped by the Python "
                                              r"package 'no-such-dist-q', which is not installed: pip install "
                                              r"'forcectl\[robots\]' \(or pip install no-such-dist-q\)$"):
        resolve_urdf("no-such-dist-q://a://b", tmp_path)
    with pytest.raises(ModelError, match=r"^the package 'example-robot-data' \(.+\) ships no file 'no/such\.urdf'$"):
        resolve_urdf("example-robot-data://no/such.urdf", tmp_path)
    assert resolve_urdf("arm.urdf", tmp_path) == (tmp_path / "arm.urdf").resolve()
    assert builtin_robots() == ["a465_3dof", "fr3", "panda", "ur5"]
    # a bare URDF (upper-case suffix too) is its own parameter set; contact_frame must be given
    u = _write(tmp_path, _urdf(), "Arm.URDF")
    params, path = robot_parameters(u)
    assert params == {"urdf": str(u.resolve())} and path == u
    with pytest.raises(ModelError, match=rf"^{re.escape(str(u))}: no contact_frame given$"):
        load_robot(u)
    assert load_robot(u, contact_frame="tip").name == "Arm"
    monkeypatch.chdir(tmp_path)
    names = ", ".join(builtin_robots())
    with pytest.raises(ModelError, match=rf"^unknown robot '\./ur5': not a built-in \({names}\) and no such file$"):
        load_robot("./ur5")
    _write(tmp_path, _urdf(), "planar.urdf")
    _write(tmp_path, "urdf: planar.urdf\ncontact_frame: tip\n", "myarm.yaml")
    assert load_robot(tmp_path / "myarm.yaml").name == "myarm"
    keys = r"urdf, contact_frame, tool, locked_joints, armature, damping, coulomb_friction, torque_limits, " \
           r"torque_rate_limits, " \
           r"encoder_resolution, branches, default_branch, posture, gains, inertias, name, notes"
    y = _write(tmp_path, "- a\n- b\n", "list.yaml")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: a robot parameter file must be a mapping of keys "
                                         rf"\({keys}\)$"):
        load_robot(y)
    y = _write(tmp_path, "urdf: planar.urdf\nbogus: 1\n", "unk.yaml")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: unknown keys \['bogus'\]; known: {keys}$"):
        load_robot(y)
    y = _write(tmp_path, "contact_frame: tip\n", "nourdf.yaml")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: robot parameter file needs a 'urdf' key$"):
        load_robot(y)
    y = _write(tmp_path, "urdf: planar.urdf\nurdf: planar.urdf\n", "dup.yaml")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: key 'urdf' given twice: on line 1 and on line 2$"):
        load_robot(y)
    y = tmp_path / "latin.yaml"
    y.write_bytes(b"urdf: caf\xe9.urdf\n")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: not a robot parameter file \(not UTF-8 text: "):
        load_robot(y)
    y = _write(tmp_path, "urdf: planar.urdf\ncontact_frame: tip\nbranches: {a: {joint: j2}}\n", "mal.yaml")
    with pytest.raises(ModelError, match=rf"^{re.escape(str(y))}: malformed robot parameter file: KeyError: 'seed'$"):
        load_robot(y)


def test_parameter_file_cache_parses_once_per_content_and_stays_small(tmp_path, monkeypatch):
    import os

    from forcectl.model import robot as robot_mod

    _write(tmp_path, _urdf(), "planar.urdf")
    parsed = []
    orig = robot_mod._read_parameters
    monkeypatch.setattr(robot_mod, "_read_parameters", lambda p: parsed.append(p.name) or orig(p))
    monkeypatch.setattr(robot_mod, "_PARAMS_CACHE", {})
    a = _write(tmp_path, "urdf: planar.urdf\ncontact_frame: tip\ndamping: [1.0, 2.0]\n", "a.yaml")
    b = _write(tmp_path, "urdf: planar.urdf\ncontact_frame: tip\ndamping: [3.0, 4.0]\n", "b.yaml")
    st = a.stat()
    os.utime(b, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime: only the path tells them apart
    pa, _ = robot_parameters(a)
    pb, _ = robot_parameters(b)
    assert pa["damping"] == [1.0, 2.0] and pb["damping"] == [3.0, 4.0] and parsed == ["a.yaml", "b.yaml"]
    again, _ = robot_parameters(a)
    assert again == pa and parsed == ["a.yaml", "b.yaml"]  # from the cache
    again["damping"][0] = 99.0  # a caller's change does not reach the cache
    assert robot_parameters(a)[0]["damping"] == [1.0, 2.0] and parsed == ["a.yaml", "b.yaml"]
    # at most 64 files are kept: the 65th empties the cache first
    monkeypatch.setattr(robot_mod, "_PARAMS_CACHE", {})
    for i in range(65):
        robot_parameters(_write(tmp_path, f"urdf: planar.urdf\ncontact_frame: tip\nname: r{i}\n", f"r{i}.yaml"))
        assert len(robot_mod._PARAMS_CACHE) == (i + 1 if i < 64 else 1)
