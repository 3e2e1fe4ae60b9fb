"""Robot set-up: built-in UR5 and Panda, tools, locked, continuous and prismatic joints, parameter files."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl.errors import DependencyError, ModelError
from forcectl.model.robot import PARAMETER_KEYS, RobotModel, load_robot, resolve_urdf

from conftest import PLANAR_URDF, random_config

EPS = 1e-6



def _fd_jacobian(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    return np.column_stack([(robot.contact_point(q + EPS * e) - robot.contact_point(q - EPS * e)) / (2 * EPS)
                            for e in np.eye(robot.n)])


def test_builtin_ur5_and_panda():
    ur5 = load_robot("ur5")
    assert ur5.n == 6 and ur5.contact_frame == "tool_tip" and ur5.tool["parent"] == "tool0"
    assert np.allclose(ur5.armature, [0.3, 0.3, 0.3, 0.1, 0.1, 0.1])
    assert np.allclose(ur5.torque_limits, [150, 150, 150, 28, 28, 28])
    assert ur5.default_gains["k_d"] == 150.0 and ur5.default_branch == "elbow_up"
    panda = load_robot("panda")
    assert panda.n == 7 and panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert panda.locked_joints == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    assert np.allclose(panda.torque_limits, [87] * 4 + [12] * 3)
    # the seeds put the tool vertical, pointing down
    for r in (ur5, panda):
        q = r.branches[r.default_branch].seed
        pin.framesForwardKinematics(r.model, r.data, q)
        assert r.data.oMf[r.frame_id].rotation[:, 2] @ [0, 0, -1] > 0.999


def test_tool_offset_is_the_frame_offset_and_its_jacobians_match_finite_differences(rng):
    base = RobotModel.from_urdf(load_robot("ur5").source, "tool0")
    t, rpy = np.array([0.02, -0.03, 0.12]), np.array([0.3, -0.2, 0.5])
    r = load_robot("ur5", contact_frame="tool0", tool={"translation": t.tolist(), "rpy": rpy.tolist(), "name": "probe"})
    assert r.contact_frame == "probe"
    for _ in range(5):
        q, v = random_config(r, rng), rng.normal(size=r.n)
        pin.framesForwardKinematics(base.model, base.data, q)
        M = base.data.oMf[base.frame_id]
        assert np.allclose(r.contact_point(q), M.translation + M.rotation @ t, atol=1e-14)
        pin.framesForwardKinematics(r.model, r.data, q)
        assert np.allclose(r.data.oMf[r.frame_id].rotation, M.rotation @ pin.rpy.rpyToMatrix(rpy), atol=1e-14)
        assert np.abs(r.contact_jacobian(q) - _fd_jacobian(r, q)).max() < 1e-8
        dJ = r.contact_jacobian_dot(q, v)
        dJfd = (r.contact_jacobian(q + EPS * v) - r.contact_jacobian(q - EPS * v)) / (2 * EPS)
        assert np.abs(dJ - dJfd).max() < 1e-7


def test_locked_fingers_keep_the_arm_dynamics(rng):
    """H, g of the Panda with locked fingers = the full model's arm block with the fingers at rest."""
    panda = load_robot("panda")
    full = pin.buildModelFromUrdf(panda.source)
    full.armature[:7] = panda.armature
    dfull = full.createData()
    for _ in range(5):
        q = random_config(panda, rng)
        qf = np.concatenate([q, [0.0, 0.0]])
        Hf = pin.crba(full, dfull, qf)
        Hf = np.triu(Hf) + np.triu(Hf, 1).T
        assert np.allclose(panda.inertia(q), Hf[:7, :7], atol=1e-12)
        assert np.allclose(panda.gravity(q), pin.computeGeneralizedGravity(full, dfull, qf)[:7], atol=1e-10)
        v = rng.normal(size=7)
        cf = pin.rnea(full, dfull, qf, np.concatenate([v, [0, 0]]), np.zeros(9))[:7]
        assert np.allclose(panda.coriolis(q, v) @ v + panda.gravity(q), cf, atol=1e-10)
    total = sum(Y.mass for Y in full.inertias)
    assert sum(Y.mass for Y in panda.model.inertias) == pytest.approx(total, rel=1e-12)
    with pytest.raises(ModelError, match="panda_finger_joint1.*prismatic"):
        load_robot("panda", locked_joints={"panda_finger_joint2": 0.0})
    with pytest.raises(ModelError, match="not a joint"):
        load_robot("panda", locked_joints={"no_such_joint": 0.0})
    with pytest.raises(ModelError, match="outside the joint's limits"):
        load_robot("panda", locked_joints={"panda_finger_joint1": 0.5, "panda_finger_joint2": 0.0})


def test_continuous_joint_is_an_unbounded_revolute_joint(tmp_path, rng):
    cont = tmp_path / "cont.urdf"
    cont.write_text(PLANAR_URDF.replace('<joint name="j1" type="revolute">', '<joint name="j1" type="continuous">'))
    rev = tmp_path / "rev.urdf"
    rev.write_text(PLANAR_URDF)
    rc = RobotModel.from_urdf(cont, "tip", armature=0.05)
    rr = RobotModel.from_urdf(rev, "tip", armature=0.05)
    native = pin.buildModelFromUrdf(str(cont))  # Pinocchio's own: (cos, sin), nq = 3
    assert native.nq == 3 and rc.model.nq == rc.n == 2 and rc.continuous_joints == ["j1"]
    assert rc.lower[0] == -np.inf and rc.upper[0] == np.inf and rc.within_limits(np.array([10.0, 0.0]))
    dn = native.createData()
    for _ in range(5):
        q, v = rng.uniform(-7, 7, size=2), rng.normal(size=2)
        qn = np.array([np.cos(q[0]), np.sin(q[0]), q[1]])
        pin.framesForwardKinematics(native, dn, qn)
        assert np.allclose(rc.contact_point(q), dn.oMf[native.getFrameId("tip")].translation, atol=1e-14)
        assert np.allclose(rc.inertia(q), rr.inertia(q), atol=1e-14)
        assert np.allclose(rc.gravity(q), rr.gravity(q), atol=1e-12)
        assert np.allclose(rc.coriolis(q, v), rr.coriolis(q, v), atol=1e-12)


def test_prismatic_joint_refused_by_name_or_locked(tmp_path):
    p = tmp_path / "slide.urdf"
    p.write_text(PLANAR_URDF.replace('<joint name="j2" type="revolute">', '<joint name="j2" type="prismatic">')
                 .replace('lower="-2.8" upper="2.8"', 'lower="-0.1" upper="0.1"'))
    with pytest.raises(ModelError, match=r"joint 'j2' is prismatic.*locked_joints"):
        RobotModel.from_urdf(p, "tip")
    r = RobotModel.from_urdf(p, "tip", locked_joints={"j2": 0.05})
    assert r.n == 1 and r.contact_point(np.zeros(1)) == pytest.approx([0, 0.05, 0.7], abs=1e-14)


def test_parameter_file_keys_paths_and_errors(tmp_path, planar_urdf):
    sub = tmp_path / "robots"
    sub.mkdir()
    (sub / "arm.urdf").write_text(PLANAR_URDF)
    (sub / "arm.yaml").write_text("urdf: arm.urdf\ncontact_frame: l2\ntool: {translation: [0, 0, 0.3]}\n"
                                  "armature: 0.05\nposture: [0.3, 1.2]\nnotes: an assumption\n")
    r = load_robot(sub / "arm.yaml")
    assert r.contact_frame == "tool" and r.contact_point(np.zeros(2)) == pytest.approx([0, 0, 0.7], abs=1e-14)
    assert np.allclose(r.posture, [0.3, 1.2]) and np.allclose(r.armature, 0.05)
    (sub / "bad.yaml").write_text("urdf: arm.urdf\ncontact_frame: tip\narmatur: 0.1\n")
    with pytest.raises(ModelError, match=r"unknown keys \['armatur'\]"):
        load_robot(sub / "bad.yaml")
    (sub / "short.yaml").write_text("urdf: arm.urdf\ncontact_frame: tip\ndamping: [1, 2, 3]\n")
    with pytest.raises(ModelError, match="damping has 3 entries"):
        load_robot(sub / "short.yaml")
    with pytest.raises(DependencyError, match="not installed"):
        resolve_urdf("no-such-distribution-xyz://robot.urdf", tmp_path)
    with pytest.raises(ModelError, match="ships no file"):
        resolve_urdf("example-robot-data://no/such.urdf", tmp_path)
    assert set(PARAMETER_KEYS) >= {"urdf", "contact_frame", "tool", "locked_joints", "armature", "posture", "gains"}
