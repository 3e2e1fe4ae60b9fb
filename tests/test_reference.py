"""Quintic scaling, the circle of eq. (54), the force of eq. (55) and the joint reference."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task.reference import CirclePath, JointReference, QuinticScaling, SegmentPath, SineForce
from forcectl.task.surfaces import Constraint, Plane


def test_quintic_boundary_conditions_and_derivatives():
    s = QuinticScaling(15.0, 55.0)
    for t in (15.0, 55.0):
        val, d, dd = s.value(t)
        assert d == pytest.approx(0, abs=1e-15) and dd == pytest.approx(0, abs=1e-15)
    assert s.value(15.0)[0] == 0 and s.value(55.0)[0] == 1 and s.value(35.0)[0] == pytest.approx(0.5)
    assert s.value(10.0) == (0.0, 0.0, 0.0) and s.value(60.0) == (1.0, 0.0, 0.0)
    h = 1e-5
    for t in np.linspace(16, 54, 9):
        assert s.value(t)[1] == pytest.approx((s.value(t + h)[0] - s.value(t - h)[0]) / (2 * h), rel=1e-6, abs=1e-10)
        assert s.value(t)[2] == pytest.approx((s.value(t + h)[1] - s.value(t - h)[1]) / (2 * h), rel=1e-5, abs=1e-9)


def test_paper_circle_and_force():
    c = CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    assert np.allclose(c.sample(15.0)[0], [0.626, 0.0, 0.585])  # the paper's start point
    assert np.allclose(c.sample(55.0)[0], [0.626, 0.0, 0.585])
    assert np.allclose(c.sample(35.0)[0], [0.626, 0.0, 0.485], atol=1e-12)  # half-way: bottom
    h = 1e-5
    for t in (20.0, 33.3, 47.0):
        x, xd, xdd = c.sample(t)
        assert np.allclose(xd, (c.sample(t + h)[0] - c.sample(t - h)[0]) / (2 * h), atol=1e-9)
        assert np.allclose(xdd, (c.sample(t + h)[1] - c.sample(t - h)[1]) / (2 * h), atol=1e-8)
        assert np.linalg.norm(x - [0.626, 0, 0.535]) == pytest.approx(0.05)
    f = SineForce(45, 30, 40, 15.0)
    assert f(15.0)[0] == pytest.approx(45) and f(25.0)[0] == pytest.approx(75) and f(45.0)[0] == pytest.approx(15)


def test_joint_reference_consistent_with_surface(a465):
    plane = Plane([-1, 0, 0], [0.626, 0, 0])
    cons = Constraint(a465, plane)
    c = CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    ref = JointReference(a465, c, branch="elbow_up")
    h = 1e-5
    for t in np.linspace(15.0, 55.0, 11):
        q, qd, qdd = ref(float(t))
        assert abs(cons.phi(q)[0]) < 1e-10  # on the surface
        assert abs(cons.jacobian(q) @ qd) < 1e-12  # tangent to it
        assert np.linalg.norm(a465.contact_point(q) - c.sample(t)[0]) < 1e-10
        assert q[2] > 0  # elbow up
        if 15.0 < t < 55.0:
            ref2 = JointReference(a465, c, branch="elbow_up")
            qp, qdp, _ = ref2(float(t) + h)
            qm, qdm, _ = ref2(float(t) - h)
            assert np.allclose(qd, (qp - qm) / (2 * h), atol=1e-7)
            assert np.allclose(qdd, (qdp - qdm) / (2 * h), atol=1e-6)


def test_segment_path_back_and_forth():
    s = SegmentPath([0.5, 0, 0.3], [0.5, 0, 0.5], 0.0, 4.0, back=True)
    assert np.allclose(s.sample(0.0)[0], [0.5, 0, 0.3]) and np.allclose(s.sample(2.0)[0], [0.5, 0, 0.5])
    assert np.allclose(s.sample(4.0)[0], [0.5, 0, 0.3]) and np.allclose(s.sample(2.0)[1], 0)
