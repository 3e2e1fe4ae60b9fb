"""Properties 2.1–2.4 of H and C, and the contact kinematics against finite differences."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forcectl.errors import JointLimitError, ModelError, UnreachableError
from forcectl.model.robot import load_robot

from conftest import random_config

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
