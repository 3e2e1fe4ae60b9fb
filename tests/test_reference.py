"""Quintic scaling, the circle of eq. (54), the force of eq. (55) and the joint reference."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task.reference import CirclePath, JointReference, QuinticScaling, SegmentPath, SineForce
from forcectl.task.surfaces import Constraint, Plane
import math
import re
from forcectl.errors import ModelError
from forcectl.task.reference import (ConstantForce, EdgePath, JointQuintic, PathSurfaceCheck, PointPath, PolylinePath, RasterPath, check_path_on_surface, make_force, make_path)
from forcectl.task.surfaces import PlaneSet, Sphere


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


# ---- time scaling, every path, force profiles, path checks and the joint reference, value by value
def _fd(f, t, h=1e-5):
    """Richardson-extrapolated central difference (error O(h⁴))."""
    d1 = (f(t + h) - f(t - h)) / (2 * h)
    d2 = (f(t + 2 * h) - f(t - 2 * h)) / (4 * h)
    return (4 * d1 - d2) / 3


# ------------------------------------------------------------------------------ time scaling
@pytest.mark.parametrize("t0, t1", [(0.0, 1.0), (2.0, 6.0), (15.0, 55.0), (-1.0, -0.5)])
def test_quintic_scaling_is_the_polynomial(t0, t1):
    """s = 10u³ − 15u⁴ + 6u⁵ and its t-derivatives written with numpy.polynomial (1e-12 relative)."""
    P = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
    D = t1 - t0
    sc = QuinticScaling(t0, t1)
    for u in (1e-3, 0.1, 0.25, 0.5, 0.7, 0.999):
        s, ds, dds = sc.value(t0 + u * D)
        assert s == pytest.approx(P(u), rel=1e-12, abs=1e-15)
        assert ds == pytest.approx(P.deriv(1)(u) / D, rel=1e-11, abs=1e-14)
        assert dds == pytest.approx(P.deriv(2)(u) / D ** 2, rel=1e-11, abs=1e-13)
    assert sc.value(t0) == (0.0, 0.0, 0.0) and sc.value(t0 - 0.1 * D) == (0.0, 0.0, 0.0)
    assert sc.value(t1) == (1.0, 0.0, 0.0) and sc.value(t1 + 0.1 * D) == (1.0, 0.0, 0.0)


def test_joint_quintic_moves_between_its_ends():
    qa, qb = np.array([0.1, -0.4, 1.0]), np.array([0.5, 0.2, 0.3])
    jq = JointQuintic(qa, qb, 2.0, 5.0)
    assert np.array_equal(jq(2.0)[0], qa) and np.array_equal(jq(1.0)[1], np.zeros(3))
    assert np.allclose(jq(5.0)[0], qb, rtol=0, atol=1e-15) and np.allclose(jq(9.0)[0], qb, rtol=0, atol=1e-15)
    P = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
    for t in (2.3, 3.5, 4.9):
        q, qd, qdd = jq(t)
        u = (t - 2.0) / 3.0
        assert np.allclose(q, qa + P(u) * (qb - qa), rtol=0, atol=1e-14)
        assert np.allclose(qd, _fd(lambda s: jq(s)[0], t), rtol=0, atol=1e-9)
        assert np.allclose(qdd, _fd(lambda s: jq(s)[1], t), rtol=0, atol=1e-8)
    assert jq.q_a.dtype == float and JointQuintic([0, 1], [2, 3], 0, 1).q_b.dtype == float


# ------------------------------------------------------------------------------------ paths
def test_circle_is_eq_54_with_turns_and_its_derivatives():
    c0, u, v = np.array([0.6, 0.1, 0.5]), np.array([0.0, 0.6, 0.8]), np.array([0.0, -0.8, 0.6])
    c = CirclePath(c0, 0.04, u, v, 1.0, 3.0, turns=2.0)
    P = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
    for t in (1.0, 1.3, 2.0, 2.45, 3.0, 4.0):
        th = 2 * math.pi * 2.0 * P(min(max((t - 1.0) / 2.0, 0.0), 1.0))
        assert np.allclose(c.sample(t)[0], c0 + 0.04 * (math.sin(th) * u + math.cos(th) * v), rtol=0, atol=1e-15)
    for t in (1.3, 2.0, 2.45, 2.9):
        assert np.allclose(c.sample(t)[1], _fd(lambda s: c.sample(s)[0], t), rtol=0, atol=1e-9)
        assert np.allclose(c.sample(t)[2], _fd(lambda s: c.sample(s)[1], t), rtol=0, atol=1e-7)
    assert c.describe() == {"type": "circle", "center": c0.tolist(), "radius": 0.04, "u": u.tolist(),
                            "v": v.tolist(), "turns": 2.0}
    assert c.scaling == QuinticScaling(1.0, 3.0)
    with pytest.raises(ModelError, match=r"^circle: t_f \(1\.0\) must be after t_i \(1\.0\)$"):
        CirclePath(c0, 0.04, u, v, 1.0, 1.0)
    CirclePath(c0, 0.04, u, v, 1.0, 1.0 + 1e-9)  # just after: accepted


def test_point_path_is_still_and_returns_fresh_arrays():
    p = PointPath([0.6, 0, 0.5])
    x, xd, xdd = p.sample(3.0)
    assert np.array_equal(x, [0.6, 0, 0.5]) and np.array_equal(xd, np.zeros(3)) and np.array_equal(xdd, np.zeros(3))
    x[0] = 9.0
    xd[0] = 1.0
    assert p.point[0] == 0.6 and not p.sample(0.0)[2].any()  # the caller's edits don't reach the path
    assert p.describe() == {"type": "point", "point": [0.6, 0.0, 0.5]}
    assert p.point.dtype == float and p.point.shape == (3,)


def test_segment_forward_and_back_and_derivatives():
    a, b = np.array([0.5, 0.0, 0.3]), np.array([0.5, 0.2, 0.5])
    P = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
    s = SegmentPath(a, b, 1.0, 3.0)
    for t in (0.0, 1.0, 1.5, 2.2, 3.0, 5.0):
        assert np.allclose(s.sample(t)[0], a + P(min(max((t - 1) / 2, 0), 1)) * (b - a), rtol=0, atol=1e-15)
    sb = SegmentPath(a, b, 1.0, 3.0, back=True)
    for t in (1.2, 1.9, 2.0, 2.4, 2.8):  # go on [1, 2], return on [2, 3]
        u = (t - 1.0) if t <= 2.0 else 1.0 - (t - 2.0)
        assert np.allclose(sb.sample(t)[0], a + P(u) * (b - a), rtol=0, atol=1e-15)
    for t in (1.3, 1.8, 2.3, 2.7):
        for path in (s, sb):
            assert np.allclose(path.sample(t)[1], _fd(lambda r: path.sample(r)[0], t, 1e-4), rtol=0, atol=1e-9)
            assert np.allclose(path.sample(t)[2], _fd(lambda r: path.sample(r)[1], t, 1e-4), rtol=0, atol=1e-7)
    assert np.allclose(sb.sample(3.0)[0], a, atol=1e-15) and np.allclose(sb.sample(9.0)[0], a, atol=1e-15)
    assert s.describe() == {"type": "segment", "start": a.tolist(), "end": b.tolist(), "back": False}
    assert sb.describe()["back"] is True and sb._ret.t0 == 2.0 and sb._go.t1 == 2.0
    with pytest.raises(ModelError, match=r"^segment: t_f \(0\.5\) must be after t_i \(1\.0\)$"):
        SegmentPath(a, b, 1.0, 0.5)


def test_polyline_times_positions_errors_and_describe():
    W = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.1, 0.0]])
    p = PolylinePath(W, 2.0, 6.0)
    assert p.length == pytest.approx(0.4, rel=1e-15) and np.allclose(p.lengths, [0.3, 0.1])
    assert np.allclose(p.times, [2.0, 5.0, 6.0], rtol=0, atol=1e-15)  # 4 s shared 3 : 1
    P = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
    for t, want in ((3.5, W[0] + P(0.5) * (W[1] - W[0])), (5.25, W[1] + P(0.25) * (W[2] - W[1])),
                    (5.0, W[1]), (6.0, W[2]), (1.0, W[0]), (8.0, W[2])):
        assert np.allclose(p.sample(t)[0], want, rtol=0, atol=1e-15)
    x, xd, xdd = p.sample(5.0)
    assert np.allclose(xd, 0, atol=1e-15) and np.allclose(xdd, 0, atol=1e-12)  # stops at the corner
    pc = PolylinePath(W, 0.0, 1.0, closed=True)
    L = np.array([0.3, 0.1, math.hypot(0.3, 0.1)])
    assert np.allclose(pc.times, np.concatenate([[0], np.cumsum(L) / L.sum()]), rtol=0, atol=1e-15)
    assert pc.times[-1] == 1.0 and np.array_equal(pc.waypoints, W) and pc.waypoints is not W
    assert np.allclose(pc.sample(1.0)[0], W[0], atol=1e-15)
    assert pc.describe() == {"type": "polyline", "waypoints": W.tolist(), "closed": True}
    assert p.describe()["closed"] is False
    with pytest.raises(ModelError, match=r"^polyline: give at least two waypoints of three coordinates "
                                         r"\(got shape \(1, 3\)\)$"):
        PolylinePath(W[:1], 0, 1)
    with pytest.raises(ModelError, match=r"\(got shape \(3, 2\)\)$"):
        PolylinePath(W[:, :2], 0, 1)
    with pytest.raises(ModelError, match=r"\(got shape \(3,\)\)$"):
        PolylinePath(W[0], 0, 1)
    with pytest.raises(ModelError, match=r"^polyline: t_f \(1\) must be after t_i \(1\)$"):
        PolylinePath(W, 1, 1)
    with pytest.raises(ModelError, match=r"^polyline: waypoints 1 and 2 coincide \(\[0\.3, 0\.0, 0\.0\]\)$"):
        PolylinePath([W[0], W[1], W[1]], 0, 1)
    with pytest.raises(ModelError, match=r"^polyline: waypoints 2 and 0 coincide \(\[1e-10, 0\.0, 0\.0\]\)$"):
        PolylinePath([W[0], W[1], W[0] + [1e-10, 0, 0]], 0, 1, closed=True)  # closing p2 → p0 is 1e-10 m long
    PolylinePath([W[0], W[0] + [2e-9, 0, 0]], 0, 1)  # 2e-9 m apart: accepted


def test_raster_corners_checks_and_describe():
    r = RasterPath([0.4, -0.1, 0.1], [0, 3, 0], [2, 0, 0], length=0.2, spacing=0.05, passes=3, t_i=0.0, t_f=6.0)
    want = [[0.4, -0.1, 0.1], [0.4, 0.1, 0.1], [0.45, 0.1, 0.1], [0.45, -0.1, 0.1], [0.5, -0.1, 0.1],
            [0.5, 0.1, 0.1]]
    assert np.allclose(r.waypoints, want, rtol=0, atol=1e-15)
    assert np.allclose(r.direction, [0, 1, 0]) and np.allclose(r.across, [1, 0, 0])
    assert r.describe() == {"type": "raster", "start": [0.4, -0.1, 0.1], "direction": [0.0, 1.0, 0.0],
                            "across": [1.0, 0.0, 0.0], "length": 0.2, "spacing": 0.05, "passes": 3}
    assert r.times[0] == 0.0 and r.times[-1] == 6.0 and r.length == pytest.approx(0.7, rel=1e-14)
    assert RasterPath([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.1, 0.01, 1, 0.0, 1.0).waypoints.shape == (2, 3)
    msg = r"^raster: length and spacing must be > 0 and passes a whole number >= 1$"
    for bad in (dict(length=0.0), dict(spacing=0.0), dict(passes=0), dict(passes=2.5), dict(length=-1.0)):
        kw = dict(length=0.1, spacing=0.01, passes=2) | bad
        with pytest.raises(ModelError, match=msg):
            RasterPath([0, 0, 0], [1, 0, 0], [0, 1, 0], t_i=0.0, t_f=1.0, **kw)
    for d, a in (([0, 0, 0], [0, 1, 0]), ([1, 0, 0], [0, 0, 0]), ([1e-13, 0, 0], [0, 1, 0])):
        with pytest.raises(ModelError, match=r"^raster: direction and across must be non-zero$"):
            RasterPath([0, 0, 0], d, a, 0.1, 0.01, 2, 0.0, 1.0)
    with pytest.raises(ModelError, match=r"^raster: across must be perpendicular to direction \(cos = 0\.707\)$"):
        RasterPath([0, 0, 0], [1, 0, 0], [1, 1, 0], 0.1, 0.01, 2, 0.0, 1.0)
    RasterPath([0, 0, 0], [1, 0, 0], [5e-10, 1, 0], 0.1, 0.01, 2, 0.0, 1.0)  # cos 5e-10 ≤ 1e-9: accepted
    RasterPath([0, 0, 0], [1e-11, 0, 0], [0, 1, 0], 0.1, 0.01, 2, 0.0, 1.0)  # small but not zero: normalised


def test_edge_starts_at_the_closest_point_of_the_line():
    """Two planes through the line {(0.6, y, 0.5)}: the closest point to (0.62, 0.03, 0.45) is (0.6, 0.03, 0.5)."""
    groove = PlaneSet([[-1, 0, -1], [-1, 0, 1]], [[0.6, 0, 0.5], [0.6, 0, 0.5]])
    e = EdgePath(groove, [0.62, 0.03, 0.45], -0.1, 0.0, 2.0)
    d = np.cross([-1, 0, -1], [-1, 0, 1]) / np.linalg.norm(np.cross([-1, 0, -1], [-1, 0, 1]))
    assert np.allclose(e.edge_direction, d, rtol=0, atol=1e-15)
    assert np.allclose(e.a, [0.6, 0.03, 0.5], rtol=0, atol=1e-15)
    assert np.allclose(e.b, e.a - 0.1 * d, rtol=0, atol=1e-15)
    assert np.array_equal(e.given_start, [0.62, 0.03, 0.45]) and e.length == -0.1 and e.back is False
    assert e.describe() == {"type": "edge", "start": e.a.tolist(), "end": e.b.tolist(), "direction": d.tolist(),
                            "length": -0.1, "back": False}
    assert EdgePath(groove, [0.6, 0, 0.5], 0.1, 0.0, 2.0, back=True).describe()["back"] is True
    with pytest.raises(ModelError, match=r"^edge: length must be non-zero$"):
        EdgePath(groove, [0.6, 0, 0.5], 0.0, 0.0, 1.0)
    with pytest.raises(ModelError, match=r"^edge: the path moves along the intersection of two planes; it needs "
                                         r"surface type 'planes' with two normals \(m = 2\)$"):
        EdgePath(PlaneSet([[1, 0, 0]], [[0, 0, 0]]), [0, 0, 0], 0.1, 0, 1)
    with pytest.raises(ModelError, match=r"^edge: the two planes are parallel, they have no line of intersection$"):
        EdgePath(PlaneSet([[1, 0, 0], [1, 1e-10, 0]], [[0, 0, 0], [0.1, 0, 0]]), [0, 0, 0], 0.1, 0, 1)
    EdgePath(PlaneSet([[1, 0, 0], [1, 1e-6, 0]], [[0, 0, 0], [0, 0, 0]]), [0, 0, 0], 0.1, 0, 1)  # ‖n₁×n₂‖ = 1e-6


def test_make_path_builds_every_type_with_its_defaults():
    c = make_path({"center": [0.6, 0, 0.5], "radius": 0.05, "u": [0, 1, 0], "v": [0, 0, 1]}, 1.0, 2.0)
    assert isinstance(c, CirclePath) and c.turns == 1.0 and c.scaling == QuinticScaling(1.0, 2.0)
    c2 = make_path({"type": "circle", "center": [0.6, 0, 0.5], "radius": 0.05, "u": [0, 1, 0], "v": [0, 0, 1],
                    "turns": 3}, 1.0, 2.0)
    assert c2.turns == 3.0 and c2.radius == 0.05 and np.array_equal(c2.v, [0, 0, 1])
    assert np.array_equal(make_path({"type": "point", "point": [1, 2, 3]}, 0, 1).point, [1, 2, 3])
    s = make_path({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0]}, 0.0, 2.0)
    assert isinstance(s, SegmentPath) and s.back is False and np.array_equal(s.b, [1, 0, 0]) and s._go.t1 == 2.0
    assert make_path({"type": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "back": True}, 0.0, 2.0).back
    pl = make_path({"type": "polyline", "waypoints": [[0, 0, 0], [1, 0, 0]]}, 0.0, 2.0)
    assert isinstance(pl, PolylinePath) and pl.closed is False and pl.times[-1] == 2.0
    assert make_path({"type": "polyline", "waypoints": [[0, 0, 0], [1, 0, 0]], "closed": True}, 0.0, 2.0).closed
    r = make_path({"type": "raster", "start": [0, 0, 0], "direction": [1, 0, 0], "across": [0, 1, 0], "length": 0.2,
                   "spacing": 0.01, "passes": 2}, 0.0, 3.0)
    assert isinstance(r, RasterPath) and r.passes == 2 and r.spacing == 0.01 and r.stroke_length == 0.2
    assert r.times[-1] == 3.0
    groove = PlaneSet([[-1, 0, -1], [-1, 0, 1]], [[0.6, 0, 0.5], [0.6, 0, 0.5]])
    e = make_path({"type": "edge", "start": [0.6, 0, 0.5], "length": 0.1}, 0.0, 2.0, surface=groove)
    assert isinstance(e, EdgePath) and e.back is False and e.length == 0.1
    assert make_path({"type": "edge", "start": [0.6, 0, 0.5], "length": 0.1, "back": True}, 0.0, 2.0,
                     surface=groove).back
    with pytest.raises(ModelError, match=r"^edge: the path needs the surface \(two planes\)$"):
        make_path({"type": "edge", "start": [0, 0, 0], "length": 0.1}, 0.0, 1.0)
    with pytest.raises(ModelError, match=r"^unknown path type 'spiral'; known: circle, point, segment, polyline, "
                                         r"raster, edge$"):
        make_path({"type": "spiral"}, 0.0, 1.0)


# ------------------------------------------------------------------------------------ forces
def test_force_profiles_values_broadcast_and_errors():
    f = make_force({"mean": 45, "amplitude": 30, "period": 40}, 15.0)  # the default type is the sine of (55)
    assert isinstance(f, SineForce) and f._scalar and f.t0 == 15.0
    for t in (15.0, 20.0, 31.3, 60.0):
        assert f(t)[0] == pytest.approx(45 + 30 * math.sin(2 * math.pi * (t - 15.0) / 40), rel=1e-15)
    assert f(15.0).shape == (1,) and isinstance(f.mean, float) and f.period == 40.0
    g = SineForce([45.0], np.array([30.0]), [[40.0]], 15.0, m=1)  # one-element lists: the scalar form
    assert g._scalar and g(25.0)[0] == pytest.approx(75.0, rel=1e-15)
    v = SineForce(10.0, [1.0, 2.0], 4.0, 1.0, m=2)  # scalars broadcast to m rows
    assert not v._scalar and np.allclose(v(2.0), [11.0, 12.0], rtol=1e-15)
    w = SineForce([10.0, 20.0, 30.0], 1.0, [4.0, 8.0, 2.0], 0.0)  # m from the longest list
    assert np.allclose(w(1.0), [10 + math.sin(math.pi / 2), 20 + math.sin(math.pi / 4), 30 + math.sin(math.pi)],
                       rtol=0, atol=1e-14)
    assert w(1.0).shape == (3,)
    for per, shown in ((0.0, "[0.0]"), (-1.0, "[-1.0]"), (float("nan"), "[nan]"), (float("inf"), "[inf]")):
        with pytest.raises(ModelError, match=rf"^period: must be > 0 \(got {re.escape(shown)}\)$"):
            SineForce(1.0, 1.0, per, 0.0)
    with pytest.raises(ModelError, match=r"^period: must be > 0 \(got \[4\.0, 0\.0\]\)$"):
        SineForce(1.0, 1.0, [4.0, 0.0], 0.0, m=2)
    SineForce(1.0, 1.0, 1e-12, 0.0)  # just above 0: accepted
    c = ConstantForce(20.0, m=3)
    assert np.array_equal(c(0.0), [20.0, 20.0, 20.0])
    c(0.0)[0] = 99.0
    assert c(1.0)[0] == 20.0  # a fresh array per call
    assert np.array_equal(ConstantForce([1, 2]).value, [1.0, 2.0]) and ConstantForce([1, 2]).value.dtype == float
    assert np.array_equal(make_force({"type": "constant", "value": [5, 6]}, 0.0, m=2)(3.0), [5.0, 6.0])
    with pytest.raises(ModelError, match=r"^value: 3 values given for m = 2 constraints \(give one number, or 2\)$"):
        ConstantForce([1, 2, 3], m=2)
    with pytest.raises(ModelError, match=r"^value: 2 values given for m = 1 constraint \(give one number, or 1\)$"):
        ConstantForce([1, 2], m=1)
    with pytest.raises(ModelError, match=r"^amplitude: 2 values given for m = 3 constraints"):
        SineForce(1.0, [1.0, 2.0], 1.0, 0.0, m=3)
    with pytest.raises(ModelError, match=r"^unknown force profile 'ramp'; known: sine, constant$"):
        make_force({"type": "ramp"}, 0.0)
    vals = [1.0, 2.0]
    cf = ConstantForce(vals, m=2)
    vals[0] = 7.0
    arr = np.array([3.0, 4.0])
    cf2 = ConstantForce(arr)
    arr[0] = 8.0
    assert cf(0.0)[0] == 1.0 and cf2(0.0)[0] == 3.0  # the profile keeps its own copy


# ------------------------------------------------------------------------------ path checks
def test_path_check_message_names_the_worst_sample():
    chk = PathSurfaceCheck(max_abs_phi=0.01234, time=3.14159, point=np.array([0.6, 0.1234567, 0.5]), constraint=1,
                           samples=42)
    assert chk.message(1e-6) == ("the path leaves the surface: |phi(x_d(t))| reaches 0.0123 m (constraint 2) at "
                                 "t = 3.1416 s, x_d = [0.6, 0.123457, 0.5] m (tolerance 1e-06 m, checked at 42 "
                                 "samples of the control period)")
    first = PathSurfaceCheck(max_abs_phi=0.5, time=0.0, point=np.zeros(3), constraint=0, samples=1)
    assert "(constraint" not in first.message(0.1) and "reaches 0.5 m at t = 0.0000 s" in first.message(0.1)


def test_path_check_worst_time_row_and_given_positions():
    """A segment from (0.6, 0, 0) to (0.64, 0, 0.1) against the planes x = 0.6 and z = 0: |ψ| worst at the end."""
    seg = SegmentPath([0.6, 0, 0.0], [0.64, 0, 0.1], 0.0, 1.0)
    times = np.linspace(0.0, 1.0, 11)
    planes = PlaneSet([[1, 0, 0], [0, 0, 1]], [[0.6, 0, 0], [0, 0, 0]])
    chk = check_path_on_surface(seg, planes, times)
    assert chk.constraint == 1 and chk.time == 1.0 and chk.samples == 11
    assert chk.max_abs_phi == pytest.approx(0.1, rel=1e-12) and np.allclose(chk.point, [0.64, 0, 0.1], atol=1e-15)
    wall = Plane([-1, 0, 0], [0.6, 0, 0])  # only the x row: 0.04 at the end
    assert check_path_on_surface(seg, wall, times).max_abs_phi == pytest.approx(0.04, rel=1e-12)
    X = np.array([seg.sample(t)[0] for t in times])
    X[3] = [0.9, 0, 0.0]  # positions given: they are what is checked, not the path
    chk2 = check_path_on_surface(seg, planes, times, positions=X)
    assert chk2.time == pytest.approx(0.3) and chk2.constraint == 0 and chk2.max_abs_phi == pytest.approx(0.3)
    ball = Sphere([0.6, 0, 0.0], 0.05)  # non-flat: evaluated point by point; |‖x − c‖ − r| largest at t = 1
    chk3 = check_path_on_surface(seg, ball, times)
    assert chk3.max_abs_phi == pytest.approx(abs(math.hypot(0.04, 0.1) - 0.05), rel=1e-12) and chk3.time == 1.0
    assert chk3.constraint == 0 and isinstance(chk3.constraint, int) and isinstance(chk3.max_abs_phi, float)
    X[5] = [np.nan, 0, 0]
    bad = check_path_on_surface(seg, planes, times, positions=X)
    assert bad.max_abs_phi == float("inf") and bad.time == pytest.approx(0.5) and bad.constraint == 0
    assert np.isnan(bad.point[0]) and bad.samples == 11
    X2 = np.array([seg.sample(t)[0] for t in times])
    X2[7] = [np.inf, 0, 0]  # a non-flat surface: the row that is not finite is named (ψ of the ball)
    bad2 = check_path_on_surface(seg, ball, times, positions=X2)
    assert bad2.constraint == 0 and bad2.time == pytest.approx(0.7) and bad2.max_abs_phi == float("inf")
    with pytest.raises(ModelError, match=r"^no sample times to check the path at$"):
        check_path_on_surface(seg, planes, [])


# ------------------------------------------------------------------------------ joint reference
def test_joint_reference_newton_and_general_paths_give_the_ik(a465):
    """q_d from the warm-started Newton path equals a fresh IK at every sample (1e-10 rad), x(q_d) = x_d
    (1e-12 m), and q̇_d, q̈_d are the time derivatives of q_d (finite differences of fresh references)."""
    c = CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 2.0)
    ref = JointReference(a465, c, branch="elbow_up")
    for t in np.arange(0.0, 2.0, 0.007)[:60]:
        q, qd, qdd = ref(float(t))
        assert np.linalg.norm(a465.contact_point(q) - c.sample(float(t))[0]) < 1e-12
    assert ref._last is not None and ref._last[4] is not None  # the square path keeps J_x⁻¹
    for t in (0.3, 0.35):
        fresh = JointReference(a465, c, branch="elbow_up")
        q1, qd1, qdd1 = fresh(t)  # the general path (first sample)
        q, qd, qdd = ref(t)
        assert np.allclose(q, q1, rtol=0, atol=1e-10)
        Jx = a465.contact_jacobian(q)
        assert np.allclose(Jx @ qd, c.sample(t)[1], rtol=0, atol=1e-12)
        assert np.allclose(qd, qd1, rtol=0, atol=1e-9) and np.allclose(qdd, qdd1, rtol=0, atol=1e-8)
        h = 1e-4
        fd = [JointReference(a465, c, branch="elbow_up")(t + k * h) for k in (-1, 1)]
        assert np.allclose(qd, (fd[1][0] - fd[0][0]) / (2 * h), rtol=0, atol=1e-6)
        assert np.allclose(qdd, (fd[1][1] - fd[0][1]) / (2 * h), rtol=0, atol=1e-5)


def test_joint_reference_cache_precompute_and_cartesian(a465):
    c = CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 2.0)
    ref = JointReference(a465, c, branch="elbow_up")
    times = np.array([0.0, 0.007, 0.014])
    ref.precompute(times)
    assert sorted(ref._cache) == times.tolist() and all(type(k) is float for k in ref._cache)
    assert ref(0.007) is ref._cache[0.007]  # served from the cache
    assert np.array_equal(ref.cartesian(0.014), c.sample(0.014)[0])
    assert np.array_equal(ref.cartesian(1.5), c.sample(1.5)[0])  # not sampled yet: from the path
    assert 1.5 not in ref._xcache
    ref(1.0)
    assert 1.0 in ref._cache and np.array_equal(ref._xcache[1.0], c.sample(1.0)[0])
    assert ref.branch == "elbow_up" and ref.path is c and ref.robot is a465 and ref.pose is None
    assert ref._square and ref._branch_obj is a465.branches["elbow_up"]
    assert ref._lower == a465.lower.tolist() and ref._upper == a465.upper.tolist()
    assert np.array_equal(ref._zeros, np.zeros(3))
    assert JointReference.warm_start_horizon == 0.1 and JointReference.newton_steps == 8
    d = JointReference(a465, c)  # no branch: the robot's default branch
    assert d._branch_obj is a465.branches[a465.default_branch]


def test_joint_reference_far_sample_and_branch_fall_back_to_the_general_ik(a465):
    """A sample more than warm_start_horizon away, and a Newton result off the branch, take the general
    path: the same q_d as a fresh reference (1e-10 rad)."""
    c = CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 2.0)
    ref = JointReference(a465, c, branch="elbow_up")
    ref(0.0)
    assert ref._solve_newton(0.5, *c.sample(0.5)) is None  # 0.5 s > 0.1 s
    assert ref._solve_newton(0.1, *c.sample(0.1)) is not None  # at the horizon: Newton
    assert ref._solve_newton(-0.1, *c.sample(0.0)) is not None  # |Δt| counts, not Δt
    q = ref(0.5)[0]
    assert np.allclose(q, JointReference(a465, c, branch="elbow_up")(0.5)[0], rtol=0, atol=1e-10)
    ref.newton_steps = 1  # one chord step cannot reach 1e-12 m from a 7 ms prediction: the general path
    assert ref._solve_newton(0.507, *c.sample(0.507)) is None


def _flat_floats(v):
    return isinstance(v, list) and all(isinstance(x, float) for x in v)


def test_paths_take_integer_and_nested_coordinates():
    """Integer or nested ([[x, y, z]]) coordinates give float 3-vectors, in the samples and the descriptions."""
    paths = [CirclePath([[1, 0, 0]], 1, [[0, 1, 0]], [[0, 0, 1]], 0, 1),
             PointPath([[1, 2, 3]]),
             SegmentPath([[0, 0, 0]], [[1, 0, 0]], 0, 1),
             PolylinePath([[0, 0, 0], [1, 0, 0]], 0, 1),
             RasterPath([[0, 0, 0]], [[1, 0, 0]], [[0, 1, 0]], 1, 1, 2, 0, 1),
             EdgePath(PlaneSet([[1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 0, 0]]), [[1, 1, 1]], 1, 0, 1)]
    for p in paths:
        for t in (0.0, 0.3):
            x, xd, xdd = p.sample(t)
            assert x.shape == (3,) and x.dtype == float and xd.shape == (3,) and xdd.shape == (3,), type(p).__name__
        d = p.describe()
        for k in ("center", "u", "v", "point", "start", "end", "direction", "across"):
            if k in d:
                assert _flat_floats(d[k]), (type(p).__name__, k, d[k])
        if "waypoints" in d:
            assert all(_flat_floats(w) for w in d["waypoints"])
    assert PointPath([1, 2, 3]).sample(0.0)[0].tolist() == [1.0, 2.0, 3.0]
    e = EdgePath(PlaneSet([[1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 0, 0]]), [1, 1, 1], 1, 0, 1)
    assert e.given_start.dtype == float and e.given_start.tolist() == [1.0, 1.0, 1.0]


def test_path_bounds_exactly_at_their_tolerance():
    with pytest.raises(ModelError, match=r"^segment: t_f \(1\.0\) must be after t_i \(1\.0\)$"):
        SegmentPath([0, 0, 0], [1, 0, 0], 1.0, 1.0)
    PolylinePath([[0, 0, 0], [1e-9, 0, 0]], 0, 1)  # exactly 1e-9 m apart: distinct
    with pytest.raises(ModelError, match=r"^polyline: waypoints 0 and 1 coincide"):
        PolylinePath([[0, 0, 0], [0.9e-9, 0, 0]], 0, 1)
    RasterPath([0, 0, 0], [1e-12, 0, 0], [0, 1e-12, 0], 1, 1, 1, 0, 1)  # norms exactly 1e-12: accepted
    with pytest.raises(ModelError, match=r"^raster: direction and across must be non-zero$"):
        RasterPath([0, 0, 0], [0.9e-12, 0, 0], [0, 1, 0], 1, 1, 1, 0, 1)
    with pytest.raises(ModelError, match=r"^raster: direction and across must be non-zero$"):
        RasterPath([0, 0, 0], [1, 0, 0], [0, 0.9e-12, 0], 1, 1, 1, 0, 1)
    assert float(np.array([1.0, 0, 0]) @ np.array([1e-9, 1.0, 0])) == 1e-9
    RasterPath([0, 0, 0], [1, 0, 0], [1e-9, 1, 0], 1, 1, 1, 0, 1)  # cos exactly 1e-9: perpendicular enough
    with pytest.raises(ModelError, match=r"^raster: across must be perpendicular to direction \(cos = 2e-09\)$"):
        RasterPath([0, 0, 0], [1, 0, 0], [2e-9, 1, 0], 1, 1, 1, 0, 1)


def test_polyline_at_a_waypoint_time_is_the_waypoint_exactly():
    P = [[0.2, 0.0, 0.0], [0.9, 0.0, 0.0], [0.9, 0.7, 0.0]]
    p = PolylinePath(P, 0.0, 1.0)
    assert 0.2 + (0.9 - 0.2) != 0.9  # the segment before would give p₀ + d₀, off by one rounding
    x, xd, xdd = p.sample(float(p.times[1]))
    assert x.tolist() == [0.9, 0.0, 0.0] and xd.tolist() == [0.0, 0.0, 0.0]


def test_force_profiles_flatten_and_broadcast_to_m():
    assert ConstantForce([[1.0, 2.0]]).value.tolist() == [1.0, 2.0]
    f = SineForce(10.0, 2.0, 4.0, 0.0, m=3)
    assert f(1.0).tolist() == [12.0, 12.0, 12.0]  # 10 + 2 sin(π/2)
    assert ConstantForce(5, m=2).value.tolist() == [5.0, 5.0]
    with pytest.raises(ModelError, match=r"^period: must be > 0 \(got \[0\.0, 1\.0\]\)$"):
        SineForce(1, 1, [0, 1], 0)
    # m from the longest entry: the others must have one value or that many
    with pytest.raises(ModelError, match=r"^mean: 2 values given for m = 3 constraints \(give one number, or 3\)$"):
        SineForce([10, 20], 2, [4, 4, 4], 0)


def _planar_urdf(tmp_path):
    import test_robot as kr

    p = tmp_path / "arm2.urdf"
    p.write_text(kr._urdf())
    return p, kr


def test_planar_joint_reference_general_path_branch_seed_and_rates(tmp_path):
    """n = 2 (not square): every sample by the damped IK and the pseudo-inverse; q̇_d, q̈_d as differences."""
    from forcectl.model.robot import RobotModel

    p, kr = _planar_urdf(tmp_path)
    br = {"up": {"seed": [0.3, 1.2], "joint": "j2", "sign": 1}, "down": {"seed": [0.9, -1.2], "joint": "j2", "sign": -1}}
    r = RobotModel.from_urdf(p, "tip", branches=br, default_branch="down")
    path = CirclePath(kr._x([0.5, 0.8]), 0.05, [1, 0, 0], [0, 0, 1], 0.0, 2.0)
    up, down = JointReference(r, path, branch="up"), JointReference(r, path)
    for t in (0.0, 0.6, 1.1):
        x = path.sample(t)[0]
        assert np.allclose(up(t)[0], kr._ik(x[0], x[2], True), rtol=0, atol=1e-9)
        assert np.allclose(down(t)[0], kr._ik(x[0], x[2], False), rtol=0, atol=1e-9)
    ref = JointReference(r, path, branch="up")
    for t in (0.4, 0.9):
        q, qd, qdd = ref(t)
        assert np.allclose(qd, _fd(lambda s: JointReference(r, path, branch="up")(s)[0], t), rtol=0, atol=1e-8)
        assert np.allclose(qdd, _fd(lambda s: JointReference(r, path, branch="up")(s)[1], t), rtol=0, atol=1e-6)
    # no branches: the previous sample seeds the next; from the straight arm (0, 0) the point
    # straight above is out of reach of the damped Gauss–Newton (Jᵀe = 0 there)
    free = RobotModel.from_urdf(p, "tip")
    seg = SegmentPath(kr._x([0.2, 0.3]), [0.0, 0.0, 0.69], 0.0, 1.0)
    jr = JointReference(free, seg)
    for t in np.linspace(0.0, 1.0, 11):
        assert np.allclose(kr._x(jr(float(t))[0]), seg.sample(float(t))[0], rtol=0, atol=1e-9)
    far = JointReference(free, PointPath([1.0, 0.0, 0.0]))
    with pytest.raises(Exception, match=r"^arm2: target point \[1\.0, 0\.0, 0\.0\] m at t = 1\.2340 s is unreachable"):
        far(1.234)


def test_square_reference_takes_the_warm_start_and_keeps_its_caches(a465, monkeypatch):
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 4.0)
    ref = JointReference(a465, path)
    calls = []
    orig = JointReference._solve_general

    def spy(self, t, *a):
        calls.append(t)
        return orig(self, t, *a)

    monkeypatch.setattr(JointReference, "_solve_general", spy)
    for k in range(20):
        ref(0.007 * k)
    assert calls == [0.0]  # only the first sample by the general IK; the rest warm-started
    ref(2.0)  # 2 s from the previous sample, beyond warm_start_horizon: the general IK
    assert calls == [0.0, 2.0]
    # cache limits are exact; with a full cache the same instant twice is solved once
    lim = JointReference(a465, path)
    lim.cache_limit = 2
    for t in (0.0, 0.007, 0.014):
        lim(t)
    assert list(lim._cache) == [0.0, 0.007] and list(lim._xcache) == [0.0, 0.007]
    assert np.array_equal(lim.cartesian(0.007), path.sample(0.007)[0])
    solves = []
    orig_solve = JointReference._solve
    monkeypatch.setattr(JointReference, "_solve", lambda self, t: solves.append(t) or orig_solve(self, t))
    a, b = lim(0.021), lim(0.021)
    assert solves == [0.021] and all(np.array_equal(u, v) for u, v in zip(a, b))
    solves.clear()
    c = JointReference(a465, path)
    c(0.0), c(0.007), c(0.0)  # the first instant again: from the cache, not solved twice
    assert solves == [0.0, 0.007]
    assert all(np.allclose(u, v, rtol=0, atol=1e-9) for u, v in zip(a, JointReference(a465, path)(0.021)))
    pre = JointReference(a465, CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 4.5))
    pre.cache_limit = 3
    pre.precompute(np.array([0.0, 0.007, 0.014, 0.021]))
    assert list(pre._cache) == [0.0, 0.007, 0.014]


def test_precompute_progress_every_512_samples_and_close(a465):
    times = 0.0005 * np.arange(1100)
    seen, closed = [], []

    class Bar:
        def __call__(self, i):
            seen.append(i)

        def close(self):
            closed.append(True)

    ref = JointReference(a465, SegmentPath([0.6, -0.05, 0.5], [0.6, 0.05, 0.55], 0.0, 0.55))
    ref.precompute(times, Bar())
    assert seen == [0, 512, 1024] and closed == [True] and len(ref._cache) == 1100
    calls = []
    JointReference(a465, SegmentPath([0.6, -0.05, 0.5], [0.6, 0.05, 0.56], 0.0, 0.55)).precompute(times[:3], calls.append)
    assert calls == [0]  # a plain function: called, nothing to close
    # the same content, other times: its own samples, not the first one's
    other = JointReference(a465, SegmentPath([0.6, -0.05, 0.5], [0.6, 0.05, 0.55], 0.0, 0.55))
    other.precompute(times[:5] + 0.1)
    assert sorted(other._cache) == sorted((times[:5] + 0.1).tolist())


def test_joint_reference_hands_the_orientation_to_the_pose_reference():
    from forcectl.model.robot import RobotModel, load_robot

    ur5 = load_robot("ur5")
    plane = Plane([0, 0, 1], [0, 0, 0.1])
    path = PointPath([0.4, 0.1, 0.1])
    jr = JointReference(ur5, path, "elbow_up", orientation={"mode": "constant", "axis": [0, 2, 0], "direction": [0, 0, -3]},
                        surface=plane, posture=[0.1] * 6, seed=[0.2] * 6, t_anchor=1.5)
    pr = jr.pose
    assert pr.mode == "constant" and pr.axis_local.tolist() == [0.0, 1.0, 0.0] and pr.direction.tolist() == [0.0, 0.0, -1.0]
    assert pr.surface is plane and pr.posture.tolist() == [0.1] * 6 and pr.seed.tolist() == [0.2] * 6
    assert pr.branch == "elbow_up" and pr.t_anchor == 1.5 and pr.path is path and pr.robot is ur5
    d = JointReference(ur5, path).pose
    assert d.mode == "constant" and d.axis_local.tolist() == [0.0, 0.0, 1.0] and d.direction is None and d.t_anchor is None
    four = RobotModel.from_urdf(load_robot("panda").source, "panda_link8", locked_joints={
        "panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0, "panda_joint5": 0.0, "panda_joint6": 1.5,
        "panda_joint7": 0.0})
    assert four.n == 4 and JointReference(four, path).pose.mode == "none"


class _FlatNeedsPoint(Plane):
    """A plane whose gradient needs a point (as a user's flat surface may)."""

    def gradient(self, x):
        return super().gradient(x) + 0.0 * np.asarray(x, dtype=float).reshape(1, 3)


def test_path_check_on_given_integer_positions_and_flat_surface_of_a_point():
    s = _FlatNeedsPoint([0, 0, 1], [0, 0, 0])
    chk = check_path_on_surface(PointPath([0, 0, 0]), s, [[0.0, 0.5, 1.0]], positions=[[0, 0, 1], [0, 0, 3], [0, 0, 2]])
    assert chk.max_abs_phi == 3.0 and chk.time == 0.5 and chk.point.dtype == float and chk.point.tolist() == [0, 0, 3]
    assert chk.samples == 3 and chk.constraint == 0
