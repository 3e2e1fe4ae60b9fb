"""Tests written against the mutants that survived the first mutation runs (issue 14, §3).

Each test names the behaviour a surviving mutant changed without any test noticing; see
tests/MUTATION.md for the list, and for the mutants judged equivalent.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.control.backward_difference import BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivativeController
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import HybridGains, HybridLaw
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.errors import ModelError
from forcectl.task.surfaces import Constraint, Plane, PlaneSet, Sphere, make_surface

START = np.array([0.626, 0.0, 0.585])
Q0 = np.array([0.1, 0.55, 1.0])


# ------------------------------------------------------------------------------------ surfaces
def test_plane_normalises_its_normal_and_keeps_its_point():
    p = Plane([-2.0, 0.0, 0.0], [0.626, 0.1, -0.2])
    assert np.allclose(p.normal, [-1, 0, 0], rtol=0, atol=1e-15)
    assert p.value(np.array([0.5, 3.0, 4.0]))[0] == pytest.approx(0.126, rel=1e-14)
    assert np.array_equal(p.point, [0.626, 0.1, -0.2]) and p.offset == pytest.approx(-0.626)
    assert p.gradient(np.zeros(3)).shape == (1, 3) and p.hessian(np.zeros(3)).shape == (1, 3, 3)
    assert not p.hessian(np.zeros(3)).any()
    with pytest.raises(ModelError, match=r"^plane normal must be non-zero$"):
        Plane([1e-13, 0, 0], [0, 0, 0])
    Plane([1e-11, 0, 0], [0, 0, 0])  # small but not degenerate: normalised
    with pytest.raises(Exception):
        Plane([1.0, 0.0], [0, 0, 0])  # not a 3-vector


@pytest.mark.parametrize("normal", [[-1, 0, 0], [0, 0, 1], [0.1, 0.2, -0.97], [0.3, -0.5, 0.4], [0, 1, 0]])
def test_plane_tangent_basis_is_orthonormal_and_right_handed(normal):
    p = Plane(normal, [0, 0, 0])
    t = p.tangent_basis()
    assert t.shape == (2, 3)
    assert np.allclose(t @ t.T, np.eye(2), atol=1e-14)
    assert np.allclose(t @ p.normal, 0, atol=1e-14)
    assert np.allclose(np.cross(t[0], t[1]), p.normal, atol=1e-14)  # (t1, t2, n) right-handed


def test_sphere_sign_value_gradient_hessian():
    c = np.array([0.8, 0.1, 0.6])
    out, inn = Sphere(c, 0.2), Sphere(c, 0.2, outside=False)
    x = c + np.array([0.3, 0.0, 0.4])  # distance 0.5
    assert out.value(x)[0] == pytest.approx(0.3) and inn.value(x)[0] == pytest.approx(-0.3)
    assert np.allclose(out.gradient(x), [[0.6, 0, 0.8]]) and np.allclose(inn.gradient(x), [[-0.6, 0, -0.8]])
    Hs = out.hessian(x)[0]
    assert np.allclose(Hs, (np.eye(3) - np.outer([0.6, 0, 0.8], [0.6, 0, 0.8])) / 0.5)
    assert np.allclose(inn.hessian(x)[0], -Hs)
    assert out.radius == 0.2 and np.array_equal(out.center, c) and not out.flat
    with pytest.raises(ModelError, match=r"^sphere radius must be positive$"):
        Sphere(c, 0.0)
    with pytest.raises(ModelError, match=r"^sphere radius must be positive$"):
        Sphere(c, -0.1)


def test_plane_set_rows_and_errors():
    s = PlaneSet([[-2, 0, 0], [0, 0, -1]], [[0.6, 0, 0], [0, 0, 0.55]])
    assert s.m == 2 and s.flat
    x = np.array([0.5, 0.2, 0.5])
    assert np.allclose(s.value(x), [0.1, 0.05])
    assert np.allclose(s.gradient(x), [[-1, 0, 0], [0, 0, -1]])
    assert s.hessian(x).shape == (2, 3, 3) and not s.hessian(x).any()
    with pytest.raises(ModelError, match=r"^plane set: give as many points as normals \(at least one\)$"):
        PlaneSet([[-1, 0, 0]], [[0.6, 0, 0], [0, 0, 0.5]])
    with pytest.raises(ModelError, match=r"^plane set: give as many points as normals \(at least one\)$"):
        PlaneSet([], [])


@pytest.mark.parametrize("surface", [Plane([-0.9, 0.2, 0.1], [0.6, 0.0, 0.0]),
                                     Sphere([0.8, 0.1, 0.6], 0.2), Sphere([0.8, 0.1, 0.6], 0.2, outside=False),
                                     PlaneSet([[-1, 0, 0], [0, 0, -1]], [[0.6, 0, 0], [0, 0, 0.55]])],
                         ids=["plane", "sphere", "sphere-inside", "planes"])
def test_describe_round_trips_through_make_surface(surface):
    d = surface.describe()
    s2 = make_surface(d)
    assert type(s2) is type(surface) and s2.describe() == d and s2.m == surface.m
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.uniform(-1, 1, 3)
        assert np.allclose(s2.value(x), surface.value(x), rtol=0, atol=1e-15)
        assert np.allclose(s2.gradient(x), surface.gradient(x), rtol=0, atol=1e-15)
    expected_keys = {"plane": {"type", "normal", "point"}, "sphere": {"type", "center", "radius", "outside"},
                     "planes": {"type", "normals", "points"}}[d["type"]]
    assert set(d) == expected_keys


def test_make_surface_literal_specs_and_unknown_type():
    p = make_surface({"normal": [-1, 0, 0], "point": [0.626, 0, 0]})  # type defaults to plane
    assert isinstance(p, Plane) and p.value(np.zeros(3))[0] == pytest.approx(0.626)
    s = make_surface({"type": "sphere", "center": [0, 0, 0], "radius": 1.0})
    assert isinstance(s, Sphere) and s.sign == 1.0
    s = make_surface({"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "outside": False})
    assert s.sign == -1.0
    ps = make_surface({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0]], "points": [[0, 0, 0], [0, 1, 0]]})
    assert isinstance(ps, PlaneSet) and ps.m == 2
    with pytest.raises(ModelError, match=r"^unknown surface type 'cube'; known: "):
        make_surface({"type": "cube"})


def test_constraint_terms_agree_with_single_quantities(a465):
    for surf in (Sphere([0.85, 0.05, 0.58], 0.22), PlaneSet([[-1, 0.1, 0], [0.15, -0.05, -1]],
                                                           [[0.62, 0, 0], [0, 0, 0.6]])):
        con = Constraint(a465, surf)
        w = np.array([0.3, -0.7, 0.2])
        t = con.terms(Q0, w)
        assert np.allclose(t.x, a465.contact_point(Q0)) and np.allclose(t.Jx, a465.contact_jacobian(Q0))
        assert np.allclose(t.phi, con.phi(Q0)) and np.allclose(t.J, con.jacobian(Q0))
        assert np.allclose(t.Jdot, con.jacobian_dot(Q0, w))
        assert np.allclose(t.Ainv, np.linalg.inv(t.J @ t.J.T)) and np.allclose(t.Jpinv, con.pinv(Q0))
        assert np.allclose(con.projector(Q0) @ con.pinv(Q0), 0, atol=1e-12)


# ------------------------------------------------------------------------------------ control
def _ref(t):
    return Q0.copy(), np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, -0.3])


def _fref(t):
    return np.array([40.0])


@pytest.fixture
def wall(a465):
    return Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))


def test_gain_errors_name_the_gain():
    with pytest.raises(ModelError, match=r"^gain K_R has 2 entries, expected 3$"):
        HybridGains(K_R=[1.0, 2.0]).resolved(3, 1)
    with pytest.raises(ModelError, match=r"^gain Lambda must be positive, got \[1.0, -1.0, 1.0\]$"):
        HybridGains(Lambda=[1.0, -1.0, 1.0]).resolved(3, 1)
    with pytest.raises(ModelError, match=r"gain xi must be positive"):
        HybridGains(xi=math.nan).resolved(3, 1)
    with pytest.raises(ModelError, match=r"^gains k_f and beta must be positive, got k_f=0.0, beta=10.0$"):
        HybridGains(k_f=0.0).resolved(3, 1)
    r = HybridGains(Lambda=[1, 2, 3], K_R=4.0, xi=0.5).resolved(3, 2)
    assert np.array_equal(r.Lambda, [1, 2, 3]) and np.array_equal(r.K_R, [4, 4, 4]) and np.array_equal(r.xi, [.5, .5])
    assert HybridGains().resolved(3, 0).xi.size == 0
    for kw in ({"k_d": 0.0}, {"k_f": 0.0}, {"beta": 0.0}):
        with pytest.raises(ModelError, match=r"^gains k_d, k_f and beta must be positive$"):
            ObserverGains(**kw).resolved(3, 1)
    og = ObserverGains(Lambda=[1, 2, 3], xi=0.2).resolved(3, 1)
    assert np.array_equal(og.Lambda, [1, 2, 3]) and og.xi.tolist() == [0.2] and og.k_d == 60.0


def test_constraint_must_be_built_on_the_controllers_robot(a465, wall):
    other = a465.copy()
    with pytest.raises(ModelError, match=r"^the controller's constraint must be built on the controller's own robot model$"):
        HybridLaw(other, wall, HybridGains())
    with pytest.raises(ModelError, match=r"^the controller's constraint must be built on the controller's own robot model$"):
        HybridObserverController(other, wall, _ref, _fref, ObserverGains(), 0.007, q_hat0=Q0)


def test_sample_time_must_be_positive(a465, wall):
    for T in (0.0, -0.007, math.inf):
        with pytest.raises(ModelError, match=r"^sample time T must be positive, got "):
            BackwardDifferenceController(a465, wall, _ref, _fref, HybridGains(), T)


def test_given_velocity_signals_lyapunov_and_estimate(a465, wall):
    v = np.array([0.2, -0.1, 0.3])
    c = FullStateController(a465, wall, _ref, _fref, HybridGains(xi=0.3), 0.007, tachometer=lambda: v.copy())
    c.update(0.0, Q0, np.array([42.0]))
    c.update(0.007, Q0 + 1e-3, np.array([43.0]))
    sig = c.signals()
    assert set(sig) == {"q_hat", "qdot_o", "qdot_r", "qddot_r_hat", "delta_F", "delta_lambda", "tau"}
    for k, val in sig.items():
        assert np.array_equal(val, getattr(c, k)), k
    assert np.array_equal(c.velocity_estimate(), v) and np.array_equal(c.q_hat, Q0 + 1e-3)
    assert c.delta_F == pytest.approx([0.007 * 2.0]) and c.delta_lambda == pytest.approx([3.0])
    assert np.array_equal(c.lambda_d, [40.0])
    qt, qd = Q0 + 0.01, np.array([0.5, 0.1, -0.2])
    V, nx = c.lyapunov(qt, qd)
    s = qd - c.qdot_r
    H = a465.inertia(qt)
    assert V == pytest.approx(0.5 * (s @ H @ s + 0.3 * c.delta_F[0] ** 2), rel=1e-13)
    assert nx == pytest.approx(math.sqrt(s @ s + c.delta_F[0] ** 2), rel=1e-13)
    assert c.gains.xi.tolist() == [0.3] and c.constraint is wall
    with pytest.raises(ModelError, match=r"^the tachometer returned 2 velocities, the robot has 3 joints$"):
        FullStateController(a465, wall, _ref, _fref, HybridGains(), 0.007, tachometer=lambda: np.zeros(2)).update(
            0.0, Q0, np.array([40.0]))
    with pytest.raises(ModelError, match=r"^full_state needs a tachometer: a callable returning the joint velocity$"):
        FullStateController(a465, wall, _ref, _fref, HybridGains(), 0.007, tachometer=None)


@pytest.mark.parametrize("cls", [BackwardDifferenceController, DirtyDerivativeController])
def test_given_velocity_switch_resets_the_force_integral_keeps_the_estimator(a465, wall, cls):
    c = cls(a465, None, _ref, None, HybridGains(), 0.007, qdot0=np.array([0.1, 0.2, 0.3]))
    c.update(0.0, Q0, np.zeros(0))
    assert c.m == 0 and c.delta_F.size == 0
    c.switch(wall, force_reference=_fref, gains=HybridGains(xi=[0.2]))
    assert c.m == 1 and c.delta_F.tolist() == [0.0] and c.lambda_d.tolist() == [0.0]
    assert c.gains.xi.tolist() == [0.2] and c.force_reference is _fref
    v_before = c.estimator(Q0 + 0.007 * np.array([1.0, 1.0, 1.0]))  # the estimator still remembers q_{k-1}
    assert np.all(np.abs(v_before) > 0.05)
    c.switch(None)
    assert c.m == 0 and c.delta_F.size == 0 and c.delta_lambda.size == 0


def test_observer_switch_keeps_q_hat_and_v_o_resets_delta_F(a465, wall):
    c = HybridObserverController(a465, None, _ref, None, ObserverGains(), 0.007, q_hat0=Q0 - 0.01,
                                 qdot_o0=np.array([0.1, 0.0, -0.1]))
    c.update(0.0, Q0, np.zeros(0))
    c.update(0.007, Q0 + 1e-3, np.zeros(0))
    st = c.state
    c.switch(wall, force_reference=_fref)
    st2 = c.state
    assert np.array_equal(st["q_hat"], st2["q_hat"]) and np.array_equal(st["v_o"], st2["v_o"])
    assert st2["delta_F"].tolist() == [0.0] and c.m == 1 and c.gains.xi.tolist() == [0.001]
    c.update(0.014, Q0 + 2e-3, np.array([50.0]))
    assert c.state["delta_F"] == pytest.approx([0.007 * 10.0])
    sig = c.signals()
    assert set(sig) == {"q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "delta_F", "delta_lambda", "tau"}
    for k, val in sig.items():
        assert np.array_equal(val, getattr(c, k)), k
    assert np.array_equal(c.velocity_estimate(), c.qdot_o)
    c.switch(None)
    assert c.m == 0 and c.state["delta_F"].size == 0


def test_observer_initial_state_and_first_v_o(a465, wall):
    q_hat0, qdo0 = Q0 - 0.02, np.array([0.3, -0.2, 0.1])
    c = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(k_d=50.0), 0.007, q_hat0=q_hat0,
                                 qdot_o0=qdo0)
    st = c.state
    assert np.array_equal(st["q_hat"], q_hat0) and np.array_equal(st["v_o"], qdo0)
    assert st["delta_F"].tolist() == [0.0]
    c.update(0.0, Q0, np.array([40.0]))
    assert np.allclose(c.qdot_o, qdo0, rtol=0, atol=1e-14)  # v_o(0) = q̇_o(0) − k_d z(0)
    assert np.array_equal(c.lambda_d, [40.0]) and c.delta_lambda.tolist() == [0.0]
    c0 = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(), 0.007, q_hat0=Q0)
    c0.update(0.0, Q0, np.array([40.0]))
    assert np.array_equal(c0.qdot_o, np.zeros(3))


def test_stability_hint_states_condition_44(a465, wall):
    H = a465.inertia(Q0)
    lam_h = float(np.linalg.eigvalsh(H)[0])
    kr = 20.0
    good = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(K_R=kr, k_d=1.01 * kr / lam_h), 0.007,
                                    q_hat0=Q0)
    assert good.stability_hint(Q0) == ""
    bad = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(K_R=kr, k_d=0.99 * kr / lam_h), 0.007,
                                   q_hat0=Q0)
    hint = bad.stability_hint(Q0)
    assert "condition (44) fails" in hint and f"{kr / lam_h:.4g}" in hint and "lambda_max(K_R) = 20" in hint


def test_observer_lyapunov_is_equation_37(a465, wall):
    c = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(xi=0.4), 0.007, q_hat0=Q0 - 0.01)
    c.update(0.0, Q0, np.array([45.0]))
    c.update(0.007, Q0, np.array([47.0]))
    qd = np.array([0.2, 0.1, -0.3])
    V, nx = c.lyapunov(Q0, qd)
    s, r, dF = qd - c.qdot_r, qd - c.qdot_o, c.delta_F
    H = a465.inertia(Q0)
    assert V == pytest.approx(0.5 * (s @ H @ s + r @ H @ r + 0.4 * dF[0] ** 2), rel=1e-12)
    assert nx == pytest.approx(math.sqrt(s @ s + r @ r + dF[0] ** 2), rel=1e-13)


def test_free_motion_update_has_empty_force_quantities(a465):
    """m = 0: λ_d and Δλ are empty vectors (not None, not a 1-vector) and the law is the tracking law."""
    c = BackwardDifferenceController(a465, None, _ref, None, HybridGains(), 0.007)
    tau = c.update(0.0, [0.1, 0.55, 1.0], np.zeros(0))  # a list of floats is accepted as q
    assert c.delta_lambda.shape == (0,) and c.lambda_d.shape == (0,) and c.delta_F.shape == (0,)
    assert tau.shape == (3,) and np.all(np.isfinite(tau))
    assert c.q_hat.dtype == float and np.array_equal(c.q_hat, Q0)


def test_observer_logs_lambda_d_and_delta_lambda_in_every_branch(a465):
    """Free motion: Δλ is an empty vector; m = 1 general branch and m = 2: λ_d of the sample is logged."""
    from forcectl.task.surfaces import PlaneSet

    c = HybridObserverController(a465, None, _ref, None, ObserverGains(), 0.007, q_hat0=Q0)
    c.update(0.0, Q0, np.zeros(0))
    assert c.delta_lambda.shape == (0,) and c.lambda_d.shape == (0,)
    wall = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    g = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(), 0.007, q_hat0=Q0)
    g._fast_m1 = False
    g.update(0.0, Q0, np.array([41.0]))
    assert np.array_equal(g.lambda_d, [40.0]) and g.delta_lambda.tolist() == [1.0]
    corner = Constraint(a465, PlaneSet([[-1, 0, 0], [0, 0, -1]], [[0.626, 0, 0], [0, 0, 0.6]]))
    c2 = HybridObserverController(a465, corner, _ref, lambda t: np.array([30.0, 20.0]), ObserverGains(), 0.007,
                                  q_hat0=Q0)
    c2.update(0.0, Q0, np.array([31.0, 18.0]))
    assert np.array_equal(c2.lambda_d, [30.0, 20.0]) and c2.delta_lambda.tolist() == [1.0, -2.0]


def test_surface_parameters_are_float_3_vectors_whatever_the_input():
    """Integer or nested (1×3) input gives float 3-vectors (the reshape(3) and dtype=float of the constructors)."""
    p = Plane([[-1, 0, 0]], [[1, 2, 3]])
    assert p.normal.shape == (3,) and p.point.shape == (3,) and p.point.dtype == float
    assert p.value(np.zeros(3)).shape == (1,)
    s = Sphere([[1, 2, 3]], 1)
    assert s.center.shape == (3,) and s.center.dtype == float and s.value(np.zeros(3)).shape == (1,)


# ------------------------------------------------------------------------------ results.compute_metrics
def _metrics_result(N=8, n=2, m=1, T=0.5, meta=None, V=None):
    """A hand-made run: every signal a known function of the sample index k."""
    from forcectl.results.result import Result

    k = np.arange(N, dtype=float)
    t = 1.0 + T * k
    col = lambda f: np.stack([f(k, j) for j in range(n)], axis=1)  # noqa: E731
    sig = {
        "q": col(lambda k, j: 0.1 * k + j), "qd": col(lambda k, j: 0.1 * k + j - 0.01 * (j + 1) * (k % 3 - 1)),
        "qhat": col(lambda k, j: 0.1 * k + j + 0.002 * (k - 3)), "qdot": col(lambda k, j: 0.05 * k * (j + 1)),
        "qdot_o": col(lambda k, j: 0.05 * k * (j + 1) + 0.001 * (-1) ** k),
        "x": np.stack([k, 2 * k, -k], axis=1) * 0.01, "xd": np.stack([k + 1, 2 * k, -k - 2], axis=1) * 0.01,
        "lambda": (40.0 + k)[:, None] * np.ones((1, m)), "lambda_d": np.full((N, m), 42.0),
        "phi": (1e-5 * (k - 2))[:, None] * np.ones((1, m)),
        "tau": col(lambda k, j: (-1) ** k * (3.0 + k + j)),
        "V": np.array([1.0, 0.5, 0.6, 0.3, 0.31, 0.2, 0.25, 0.1][:N]) if V is None else V,
    }
    return Result(t=t, signals=sig, meta=dict(meta or {}))


def _rms_ref(a):
    a = np.asarray(a, float).ravel()
    return math.sqrt(sum(v * v for v in a) / len(a))


def test_compute_metrics_after_the_transient_from_the_definitions():
    from forcectl.results.result import compute_metrics

    r = _metrics_result(meta={"metrics_from": 2.0, "plot_window": [1.5, 4.5], "status": "ok"})
    out = compute_metrics(r)
    sel = r.t >= 2.0  # samples k = 2..7
    qt, z, xt = (r["q"] - r["qd"])[sel], (r["q"] - r["qhat"])[sel], (r["x"] - r["xd"])[sel]
    assert out["t_from"] == 2.0 and out["samples"] == 6 and out["status"] == "ok" and "note" not in out
    assert out["rms_q_tilde"] == pytest.approx(_rms_ref(qt), rel=1e-13)
    assert out["max_q_tilde"] == pytest.approx(np.abs(qt).max(), rel=1e-15)
    assert out["rms_q_tilde_per_joint"] == pytest.approx([_rms_ref(qt[:, 0]), _rms_ref(qt[:, 1])], rel=1e-13)
    assert out["rms_z"] == pytest.approx(_rms_ref(z), rel=1e-13) and out["max_z"] == pytest.approx(0.008, rel=1e-12)
    assert out["rms_z_per_joint"] == pytest.approx([_rms_ref(z[:, 0]), _rms_ref(z[:, 1])], rel=1e-13)
    nx = [math.sqrt(sum(v * v for v in row)) for row in xt]
    assert out["rms_cartesian_error"] == pytest.approx(_rms_ref(nx), rel=1e-13)
    assert out["max_cartesian_error"] == pytest.approx(max(nx), rel=1e-15)
    assert out["rms_cartesian_error_xyz"] == pytest.approx([0.01, 0.0, 0.02], rel=1e-13, abs=1e-16)
    assert out["rms_velocity_error"] == pytest.approx(0.001, rel=1e-12)
    dl = (40.0 + np.arange(8))[sel] - 42.0  # 0 .. 5
    assert out["rms_delta_lambda"] == pytest.approx(_rms_ref(dl), rel=1e-13) and out["max_delta_lambda"] == 5.0
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # from t = 1.5 (k = 1) on: |1e-5 (k − 2)|, k = 7
    tau = r["tau"][sel]
    assert out["peak_torque"] == 11.0  # k = 7, joint 2: 3 + 7 + 1
    assert out["torque_variation_per_s"] == pytest.approx(np.abs(np.diff(tau, axis=0)).sum() / 2.5, rel=1e-13)
    V = r["V"][sel]  # 0.6, 0.3, 0.31, 0.2, 0.25, 0.1: increases 0.01 (> 1 % of 0.3) and 0.05
    assert out["V_increase_fraction"] == pytest.approx(2 / 5, rel=1e-15)
    assert out["V_max_increase"] == pytest.approx(0.05, rel=1e-12)
    assert out["V_max_relative_increase"] == pytest.approx(0.05 / 0.2, rel=1e-12)
    assert out["V_final"] == 0.1 and out["V_decay"] == pytest.approx(0.6, rel=1e-15)
    assert out["V_transient_increase_fraction"] == 0.0  # 1.0 → 0.5 only
    assert out["V_increase_tolerance"] == "dV > 0.01*max(V,1e-12) + 1e-15"
    # a looser tolerance does not count the 0.01 rise (3.3 % of 0.3)
    assert compute_metrics(r, v_tolerance=0.05)["V_increase_fraction"] == pytest.approx(1 / 5, rel=1e-15)
    # the window edge within 1e-12 counts, and an explicit t_from wins over the metadata
    assert compute_metrics(r, t_from=2.0 + 1e-13)["samples"] == 6
    assert compute_metrics(r, t_from=1.0)["samples"] == 8


def test_compute_metrics_edge_cases():
    from forcectl.results.result import Result, compute_metrics

    r = _metrics_result(meta={"metrics_from": 10.0, "status": "diverged"})
    out = compute_metrics(r)
    assert out["note"] == "the run ended before t = 10 s; metrics cover the whole run"
    assert out["t_from"] == 1.0 and out["samples"] == 8 and out["status"] == "diverged"
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # no plot window: from the first sample
    assert out["V_transient_increase_fraction"] == pytest.approx(3 / 7, rel=1e-15)  # all 8 are before t_from
    empty = Result(t=np.zeros(0), signals={}, meta={})
    assert compute_metrics(empty) == {"t_from": 0.0, "samples": 0, "note": "no samples"}
    one = _metrics_result(N=1, V=np.array([2.0]))
    o1 = compute_metrics(one)
    assert "torque_variation_per_s" not in o1 and "V_increase_fraction" not in o1 and o1["peak_torque"] == 4.0
    nanv = _metrics_result(V=np.full(8, np.nan))
    nanv.signals["qdot_o"][3, 0] = np.nan
    o2 = compute_metrics(nanv)
    assert "V_final" not in o2 and "rms_velocity_error" not in o2
    zero = _metrics_result(V=np.array([0.0, 0.5, 0.6, 0.3, 0.31, 0.2, 0.25, 0.1]))
    assert "V_decay" not in compute_metrics(zero)
    free = _metrics_result(m=0)
    free.signals["lambda"] = np.zeros((8, 0))
    free.signals["lambda_d"] = np.zeros((8, 0))
    assert "rms_delta_lambda" not in compute_metrics(free) and "max_abs_phi" not in compute_metrics(free)


def test_result_csv_round_trip_save_and_its_errors(tmp_path):
    import json

    from forcectl.errors import OutputError
    from forcectl.results.result import Result, compute_metrics

    r = _metrics_result(meta={"metrics_from": 2.0, "status": "ok"})
    r.events = [{"t": 1.5, "kind": "switch", "detail": "to force control"}]
    p = tmp_path / "ts.csv"
    r.to_csv(p)
    header = p.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "q1" in header and "q2" in header and not p.read_text().startswith("#")
    back = Result.from_csv(p, meta={"name": "back"})
    assert back.meta == {"name": "back"} and np.array_equal(back.t, r.t)
    for k in ("q", "qd", "qhat", "x", "xd", "lambda", "lambda_d", "tau", "V"):
        assert np.array_equal(back[k].reshape(r[k].shape), r[k]), k  # %.17g: every value exactly
    assert Result.from_csv(p).meta == {"status": "unknown"}  # a bare time series: no status to claim
    head = tmp_path / "head.csv"
    head.write_text(",".join(header) + "\n")  # stopped before its first sample
    h = Result.from_csv(head)
    assert len(h.t) == 0 and h["q"].shape == (0, 2)
    single = _metrics_result(N=1, V=np.array([2.0]))
    single.to_csv(tmp_path / "one.csv")  # one row: still a table of one row
    s1 = Result.from_csv(tmp_path / "one.csv")
    assert s1.t.tolist() == [1.0] and np.array_equal(s1["q"], single["q"])
    r.meta["numpy"] = {"array": np.array([1.5, 2.0]), "int": np.int64(3), "bool": np.bool_(True), "nan": np.nan,
                       "tuple": (1, np.float64(np.inf)), 7: "key"}
    out = r.save(tmp_path / "a" / "b", scenario_yaml="name: x\n", figures=False)
    assert out == tmp_path / "a" / "b" and sorted(f.name for f in out.iterdir()) == [
        "metrics.json", "scenario.yaml", "timeseries.csv"]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["meta"]["numpy"] == {"array": [1.5, 2.0], "int": 3, "bool": True, "nan": None, "tuple": [1, None],
                                    "7": "key"}
    del r.meta["numpy"], doc["meta"]["numpy"]
    assert doc["meta"] == {"metrics_from": 2.0, "status": "ok"} and doc["events"] == r.events
    assert (out / "metrics.json").read_text().startswith('{\n  "meta": {')  # indented by 2
    assert doc["metrics"]["samples"] == compute_metrics(r)["samples"] == 6
    assert (out / "scenario.yaml").read_text() == "name: x\n"
    assert np.array_equal(Result.from_csv(out / "timeseries.csv").t, r.t)
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match=rf"^cannot create the output folder {tmp_path / 'file' / 'sub'}: "
                                          r"Not a directory$") as ei:
        r.save(tmp_path / "file" / "sub", figures=False)
    assert ei.value.path == tmp_path / "file" / "sub"


def test_compute_metrics_windows_and_counts_at_their_edges():
    from forcectl.results.result import compute_metrics

    V = np.array([2.0, 0.5, 0.6, 0.3, 0.304, 0.2, 0.25, 0.1])
    r = _metrics_result(meta={"metrics_from": 2.0, "plot_window": [4.5, 5.0]}, V=V)
    r.signals["phi"][6, 0] = -9e-5  # at t = 4.0, before the force window
    out = compute_metrics(r)
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # only t = 4.5 is in the window
    # 0.304 − 0.3 is above 1 % of 0.3 (the previous V), below 1 % of 0.6: counted
    assert out["V_increase_fraction"] == pytest.approx(2 / 5, rel=1e-15)
    assert out["V_decay"] == pytest.approx(0.6 / 2.0, rel=1e-15)
    late = _metrics_result(meta={"plot_window": [9.0, 9.5]})  # a window after the run: no φ there
    assert math.isnan(compute_metrics(late)["max_abs_phi"])
    assert compute_metrics(late)["t_from"] == 1.0  # no metrics_from: from the first sample
    one_before = compute_metrics(_metrics_result(meta={"metrics_from": 1.5}))
    assert "V_transient_increase_fraction" not in one_before  # one sample before t_from: no difference
    two = compute_metrics(_metrics_result(N=2, T=0.5, V=np.array([1.0, 1.5])))
    assert two["torque_variation_per_s"] == pytest.approx((abs(-4.0 - 3.0) + abs(-5.0 - 4.0)) / 0.5, rel=1e-14)
    assert two["V_increase_fraction"] == 1.0 and two["V_max_increase"] == 0.5


def test_save_keeps_a_time_series_streamed_to_the_same_file(tmp_path):
    from forcectl.results.result import Result

    r = _metrics_result()
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "timeseries.csv").write_text("streamed\n")
    r.timeseries_path = str(folder / "timeseries.csv")
    r.save(folder, figures=False)
    assert (folder / "timeseries.csv").read_text() == "streamed\n"  # already there: not written again
    r.timeseries_path = str(tmp_path / "elsewhere.csv")
    r.save(folder, figures=False)
    assert np.array_equal(Result.from_csv(folder / "timeseries.csv").t, r.t)
