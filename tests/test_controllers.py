"""The controllers (forcectl.control): the hybrid law, the paper's observer controller, the
given-velocity baselines and their estimators — gains, signals, switches, the stability hint and the
compiled path.

Expected numbers are written here from the definitions (gains, messages, shapes, the velocity
estimators' recursions) or computed on the other code path (the compiled kernel against the
Pinocchio path, which tests/test_oracle_hybrid_law.py checks term by term).
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from forcectl import kernels as C
from forcectl.control.backward_difference import BackwardDifference
from forcectl.control.backward_difference import BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivative
from forcectl.control.dirty_derivative import DirtyDerivativeController
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import HybridGains, HybridLaw
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.errors import ModelError
from forcectl.task.surfaces import Constraint, Plane, PlaneSet
from forcectl.task.surfaces import Sphere


# ---------------------------- gains, switches, signals and the Lyapunov function of the controllers
Q0 = np.array([0.1, 0.55, 1.0])


# ------------------------------------------------------------------------------------ control
def _still_ref(t):
    return Q0.copy(), np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, -0.3])


def _constant_fref(t):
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
        HybridObserverController(other, wall, _still_ref, _constant_fref, ObserverGains(), 0.007, q_hat0=Q0)


def test_sample_time_must_be_positive(a465, wall):
    for T in (0.0, -0.007, math.inf):
        with pytest.raises(ModelError, match=r"^sample time T must be positive, got "):
            BackwardDifferenceController(a465, wall, _still_ref, _constant_fref, HybridGains(), T)


def test_given_velocity_signals_lyapunov_and_estimate(a465, wall):
    v = np.array([0.2, -0.1, 0.3])
    c = FullStateController(a465, wall, _still_ref, _constant_fref, HybridGains(xi=0.3), 0.007, tachometer=lambda: v.copy())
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
        FullStateController(a465, wall, _still_ref, _constant_fref, HybridGains(), 0.007, tachometer=lambda: np.zeros(2)).update(
            0.0, Q0, np.array([40.0]))
    with pytest.raises(ModelError, match=r"^full_state needs a tachometer: a callable returning the joint velocity$"):
        FullStateController(a465, wall, _still_ref, _constant_fref, HybridGains(), 0.007, tachometer=None)


@pytest.mark.parametrize("cls", [BackwardDifferenceController, DirtyDerivativeController])
def test_given_velocity_switch_resets_the_force_integral_keeps_the_estimator(a465, wall, cls):
    c = cls(a465, None, _still_ref, None, HybridGains(), 0.007, qdot0=np.array([0.1, 0.2, 0.3]))
    c.update(0.0, Q0, np.zeros(0))
    assert c.m == 0 and c.delta_F.size == 0
    c.switch(wall, force_reference=_constant_fref, gains=HybridGains(xi=[0.2]))
    assert c.m == 1 and c.delta_F.tolist() == [0.0] and c.lambda_d.tolist() == [0.0]
    assert c.gains.xi.tolist() == [0.2] and c.force_reference is _constant_fref
    v_before = c.estimator(Q0 + 0.007 * np.array([1.0, 1.0, 1.0]))  # the estimator still remembers q_{k-1}
    assert np.all(np.abs(v_before) > 0.05)
    c.switch(None)
    assert c.m == 0 and c.delta_F.size == 0 and c.delta_lambda.size == 0


def test_observer_switch_keeps_q_hat_and_v_o_resets_delta_F(a465, wall):
    c = HybridObserverController(a465, None, _still_ref, None, ObserverGains(), 0.007, q_hat0=Q0 - 0.01,
                                 qdot_o0=np.array([0.1, 0.0, -0.1]))
    c.update(0.0, Q0, np.zeros(0))
    c.update(0.007, Q0 + 1e-3, np.zeros(0))
    st = c.state
    c.switch(wall, force_reference=_constant_fref)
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
    c = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(k_d=50.0), 0.007, q_hat0=q_hat0,
                                 qdot_o0=qdo0)
    st = c.state
    assert np.array_equal(st["q_hat"], q_hat0) and np.array_equal(st["v_o"], qdo0)
    assert st["delta_F"].tolist() == [0.0]
    c.update(0.0, Q0, np.array([40.0]))
    assert np.allclose(c.qdot_o, qdo0, rtol=0, atol=1e-14)  # v_o(0) = q̇_o(0) − k_d z(0)
    assert np.array_equal(c.lambda_d, [40.0]) and c.delta_lambda.tolist() == [0.0]
    c0 = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(), 0.007, q_hat0=Q0)
    c0.update(0.0, Q0, np.array([40.0]))
    assert np.array_equal(c0.qdot_o, np.zeros(3))


def test_stability_hint_states_condition_44(a465, wall):
    H = a465.inertia(Q0)
    lam_h = float(np.linalg.eigvalsh(H)[0])
    kr = 20.0
    good = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(K_R=kr, k_d=1.01 * kr / lam_h), 0.007,
                                    q_hat0=Q0)
    assert good.stability_hint(Q0) == ""
    bad = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(K_R=kr, k_d=0.99 * kr / lam_h), 0.007,
                                   q_hat0=Q0)
    hint = bad.stability_hint(Q0)
    assert "condition (44) fails" in hint and f"{kr / lam_h:.4g}" in hint and "lambda_max(K_R) = 20" in hint


def test_observer_lyapunov_is_equation_37(a465, wall):
    c = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(xi=0.4), 0.007, q_hat0=Q0 - 0.01)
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
    c = BackwardDifferenceController(a465, None, _still_ref, None, HybridGains(), 0.007)
    tau = c.update(0.0, [0.1, 0.55, 1.0], np.zeros(0))  # a list of floats is accepted as q
    assert c.delta_lambda.shape == (0,) and c.lambda_d.shape == (0,) and c.delta_F.shape == (0,)
    assert tau.shape == (3,) and np.all(np.isfinite(tau))
    assert c.q_hat.dtype == float and np.array_equal(c.q_hat, Q0)


def test_observer_logs_lambda_d_and_delta_lambda_in_every_branch(a465):
    """Free motion: Δλ is an empty vector; m = 1 general branch and m = 2: λ_d of the sample is logged."""
    from forcectl.task.surfaces import PlaneSet

    c = HybridObserverController(a465, None, _still_ref, None, ObserverGains(), 0.007, q_hat0=Q0)
    c.update(0.0, Q0, np.zeros(0))
    assert c.delta_lambda.shape == (0,) and c.lambda_d.shape == (0,)
    wall = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    g = HybridObserverController(a465, wall, _still_ref, _constant_fref, ObserverGains(), 0.007, q_hat0=Q0)
    g._fast_m1 = False
    g.update(0.0, Q0, np.array([41.0]))
    assert np.array_equal(g.lambda_d, [40.0]) and g.delta_lambda.tolist() == [1.0]
    corner = Constraint(a465, PlaneSet([[-1, 0, 0], [0, 0, -1]], [[0.626, 0, 0], [0, 0, 0.6]]))
    c2 = HybridObserverController(a465, corner, _still_ref, lambda t: np.array([30.0, 20.0]), ObserverGains(), 0.007,
                                  q_hat0=Q0)
    c2.update(0.0, Q0, np.array([31.0, 18.0]))
    assert np.array_equal(c2.lambda_d, [30.0, 20.0]) and c2.delta_lambda.tolist() == [1.0, -2.0]



# ------------ gains, estimators, placeholders, switches, J_φ, the stability hint, the compiled path
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


needs_kernels = pytest.mark.skipif(not C.available(), reason="numba not installed (no compiled path)")


def _ref(t):
    return Q0 + 0.01 * t, np.array([0.1, -0.2, 0.3]) + t, np.array([0.5, 0.4, -0.3])


def _ref2(t):
    return Q0 - 0.02, np.zeros(3), np.zeros(3)


def _fref(t):
    return np.array([40.0 + 10.0 * t])


@pytest.fixture
def corner(a465):
    return Constraint(a465, PlaneSet([[-1, 0, 0], [0, 0, -1]], [[0.626, 0, 0], [0, 0, 0.6]]))


def _jx(robot, q):
    pin.computeJointJacobians(robot.model, robot.data, q)
    pin.updateFramePlacements(robot.model, robot.data)
    return pin.getFrameJacobian(robot.model, robot.data, robot.frame_id, _LWA)[:3]


def test_gains_are_float_arrays_and_xi_is_dropped_in_free_motion():
    for G in (HybridGains, ObserverGains):
        r = G(Lambda=[1, 2, 3], K_R=[4, 5, 6], xi=[1, 2]).resolved(3, 2)
        assert r.Lambda.dtype == float and r.K_R.dtype == float and r.xi.dtype == float
        assert r.Lambda.tolist() == [1.0, 2.0, 3.0] and r.xi.tolist() == [1.0, 2.0]
        free = G(xi=[0.1, 0.2, 0.3]).resolved(3, 0)  # a 3-vector ξ is not checked against m = 0
        assert free.xi.shape == (0,) and free.xi.dtype == float


def test_observer_gains_bounds_and_messages():
    g = ObserverGains(k_d=0.5, k_f=0.5, beta=0.5).resolved(3, 1)  # positive below 1 is fine
    assert (g.k_d, g.k_f, g.beta) == (0.5, 0.5, 0.5)
    with pytest.raises(ModelError, match=r"^gain Lambda has 2 entries, expected 3$"):
        ObserverGains(Lambda=[1.0, 2.0]).resolved(3, 1)
    with pytest.raises(ModelError, match=r"^gain K_R has 2 entries, expected 3$"):
        ObserverGains(K_R=[1.0, 2.0]).resolved(3, 1)
    with pytest.raises(ModelError, match=r"^gain xi has 3 entries, expected 2$"):
        ObserverGains(xi=[1.0, 2.0, 3.0]).resolved(3, 2)


def test_law_xi_of_the_wrong_size_takes_its_first_entry_and_empty_xi_is_refused(a465, wall):
    law = HybridLaw(a465, wall, HybridGains(xi=[0.3, 0.4]))
    assert law.gains.xi.tolist() == [0.3]
    assert HybridLaw(a465, wall, HybridGains(xi=[[0.3, 0.4]])).gains.xi.tolist() == [0.3]
    with pytest.raises(ModelError, match=r"^gain xi is needed in contact \(m > 0\)$"):
        HybridLaw(a465, wall, HybridGains(xi=np.zeros(0)))
    free = HybridLaw(a465, None, HybridGains(xi=np.zeros(0)))  # free motion needs no ξ
    assert free.m == 0 and free.gains.xi.shape == (0,)


def test_law_in_free_motion_returns_an_empty_constraint_jacobian(a465):
    law = HybridLaw(a465, None, HybridGains())
    z = np.zeros(3)
    terms = law.evaluate(Q0, Q0, z, z, Q0, z, z, np.zeros(0), np.zeros(0), np.zeros(0))
    assert terms.J.shape == (0, 3) and terms.tau.shape == (3,)


def test_estimators_refuse_a_bad_sample_time_or_cutoff_with_the_whole_message():
    for T in (0.0, -0.007, math.inf):
        with pytest.raises(ModelError, match=rf"^sample time T must be positive, got {T}$"):
            BackwardDifference(T, np.zeros(3))
        with pytest.raises(ModelError, match=rf"^sample time T must be positive, got {T}$"):
            DirtyDerivative(T, 10.0, np.zeros(3))
    with pytest.raises(ModelError, match=r"^dirty-derivative cut-off must be a positive frequency in Hz, got 0.0$"):
        DirtyDerivative(0.007, 0.0, np.zeros(3))


def test_controller_sample_time_checked_by_the_controller_itself(a465, wall):
    """FullStateController has no estimator of its own that would check T first."""
    for T in (0.0, -0.007, math.inf):
        with pytest.raises(ModelError, match=rf"^sample time T must be positive, got {T}$"):
            FullStateController(a465, wall, _ref, _fref, HybridGains(), T, tachometer=lambda: np.zeros(3))


def test_estimators_return_floats_from_integer_input():
    bd = BackwardDifference(0.5, [1, 2, 3])
    v = bd([0, 0, 0])
    assert v.dtype == float and v.tolist() == [1.0, 2.0, 3.0]
    assert bd([1, 1, 2]).tolist() == [2.0, 2.0, 4.0]  # (q_k − q_{k−1}) / T
    dd = DirtyDerivative(0.5, 1.0, [1, 2, 3])
    v = dd([0, 0, 0])
    assert v.dtype == float and v.tolist() == [1.0, 2.0, 3.0]
    a = math.exp(-2.0 * math.pi * 1.0 * 0.5)
    v = dd([1, 1, 2])
    assert v == pytest.approx([a * 1 + (1 - a) * 2, a * 2 + (1 - a) * 2, a * 3 + (1 - a) * 4], rel=1e-15)


def test_full_state_velocity_is_a_float_vector_from_any_tachometer_shape(a465, wall):
    c = FullStateController(a465, wall, _ref, _fref, HybridGains(), 0.007, tachometer=lambda: [[1, 0, 2]])
    c.update(0.0, Q0, np.array([40.0]))
    v = c.velocity_estimate()
    assert v.shape == (3,) and v.dtype == float and v.tolist() == [1.0, 0.0, 2.0]
    assert c.qdot_r.shape == (3,) and c.tau.shape == (3,)


def test_given_velocity_update_takes_integer_encoder_readings_as_floats(a465, wall):
    c = FullStateController(a465, wall, _ref, _fref, HybridGains(), 0.007, tachometer=lambda: np.zeros(3))
    c.update(0.0, [0, 1, 1], np.array([40.0]))
    assert c.q_hat.dtype == float and c.q_hat.tolist() == [0.0, 1.0, 1.0]


def test_given_velocity_signals_before_the_first_update_are_zeros(a465, wall):
    c = BackwardDifferenceController(a465, wall, _ref, _fref, HybridGains(), 0.007)
    for k, v in c.signals().items():
        assert isinstance(v, np.ndarray) and v.dtype == float, k
        assert v.shape == ((1,) if k in ("delta_F", "delta_lambda") else (3,)) and not v.any(), k
    assert c.lambda_d.shape == (1,) and not c.lambda_d.any()


@pytest.mark.parametrize("with_wall", [True, False])
def test_observer_signals_before_the_first_update(a465, wall, with_wall):
    q_hat0 = [0, 1, 1]  # integers: stored as floats
    c = HybridObserverController(a465, wall if with_wall else None, _ref, _fref, ObserverGains(), 0.007,
                                 q_hat0=q_hat0, qdot_o0=[1, 0, 2])
    m = 1 if with_wall else 0
    st = c.state
    assert st["q_hat"].dtype == float and st["q_hat"].tolist() == [0.0, 1.0, 1.0]
    assert st["v_o"].dtype == float and st["v_o"].tolist() == [1.0, 0.0, 2.0]
    sig = c.signals()
    assert sig["q_hat"].tolist() == [0.0, 1.0, 1.0] and sig["q_hat"].dtype == float
    for k in ("z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau"):
        assert isinstance(sig[k], np.ndarray) and sig[k].shape == (3,) and not sig[k].any(), k
    for k in ("delta_F", "delta_lambda"):
        assert isinstance(sig[k], np.ndarray) and sig[k].shape == (m,) and not sig[k].any(), k
    assert c.lambda_d.shape == (m,) and c.J_phi.shape == (0, 3)
    assert c._fast_m1 is True and c.compiled is C.available()


def test_given_velocity_switch_keeps_the_gains_and_takes_the_new_reference(a465, wall):
    g = HybridGains(Lambda=[5.0, 6.0, 7.0], K_R=9.0, k_f=3.0, xi=0.2, beta=4.0)
    c = FullStateController(a465, wall, _ref, _fref, g, 0.007, tachometer=lambda: np.zeros(3))
    c.switch(Constraint(a465, Plane([0, 0, -1], [0, 0, 0.6])), joint_reference=_ref2)
    r = c.gains
    assert r.Lambda.tolist() == [5.0, 6.0, 7.0] and r.K_R.tolist() == [9.0] * 3
    assert (r.k_f, r.beta, r.xi.tolist()) == (3.0, 4.0, [0.2])
    assert c.joint_reference is _ref2 and c.force_reference is _fref
    free = FullStateController(a465, None, _ref, None, HybridGains(), 0.007, tachometer=lambda: np.zeros(3))
    free.switch(wall, force_reference=_fref)
    assert free.gains.xi.tolist() == [0.001]  # free motion kept no ξ: the default


def test_observer_switch_keeps_every_gain_and_takes_new_ones(a465, wall, corner):
    g = ObserverGains(Lambda=[5.0, 6.0, 7.0], K_R=9.0, k_d=70.0, k_f=3.0, xi=0.3, beta=4.0)
    c = HybridObserverController(a465, wall, _ref, _fref, g, 0.007, q_hat0=Q0)
    c.update(0.0, Q0, np.array([41.0]))
    c.switch(Constraint(a465, Plane([0, 0, -1], [0, 0, 0.6])), joint_reference=_ref2)
    r = c.gains
    assert r.Lambda.tolist() == [5.0, 6.0, 7.0] and r.K_R.tolist() == [9.0] * 3
    assert (r.k_d, r.k_f, r.beta, r.xi.tolist()) == (70.0, 3.0, 4.0, [0.3])
    assert c.joint_reference is _ref2 and c.force_reference is _fref
    for k in ("delta_F", "delta_lambda", "lambda_d"):
        v = getattr(c, k)
        assert isinstance(v, np.ndarray) and v.shape == (1,) and not v.any(), k
    c.switch(wall, gains=ObserverGains(k_d=77.0))
    assert c.gains.k_d == 77.0 and c.gains.Lambda.tolist() == [20.0] * 3
    # the same m: a ξ of the wrong size is an error, not silently cut
    with pytest.raises(ModelError, match=r"^gain xi has 2 entries, expected 1$"):
        c.switch(wall, gains=ObserverGains(xi=[0.1, 0.2]))
    # m changes 2 → 1: a 2-vector ξ gives its first entry
    c2 = HybridObserverController(a465, corner, _ref, lambda t: np.array([30.0, 20.0]),
                                  ObserverGains(xi=[0.3, 0.5]), 0.007, q_hat0=Q0)
    c2.switch(wall, force_reference=_fref)
    assert c2.gains.xi.tolist() == [0.3]
    c3 = HybridObserverController(a465, corner, _ref, lambda t: np.array([30.0, 20.0]), ObserverGains(), 0.007,
                                  q_hat0=Q0)
    c3.switch(wall, force_reference=_fref, gains=ObserverGains(xi=[[0.25, 0.5]]))
    assert c3.gains.xi.tolist() == [0.25]


def test_observer_logs_j_phi_in_every_branch(a465, wall, corner):
    q = Q0 + 0.01
    Jx = _jx(a465, q)
    c = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(), 0.007, q_hat0=Q0)
    c.update(0.0, q, np.array([41.0]))  # the first sample takes the Python fast branch
    assert c.J_phi.shape == (1, 3) and np.allclose(c.J_phi[0], -Jx[0], rtol=0, atol=1e-14)
    g = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(), 0.007, q_hat0=Q0)
    g._fast_m1 = False
    g.update(0.0, q, np.array([41.0]))
    assert g.J_phi.shape == (1, 3) and np.allclose(g.J_phi[0], -Jx[0], rtol=0, atol=1e-14)
    c2 = HybridObserverController(a465, corner, _ref, lambda t: np.array([30.0, 20.0]), ObserverGains(), 0.007,
                                  q_hat0=Q0)
    c2.update(0.0, q, np.array([31.0, 18.0]))
    assert np.allclose(c2.J_phi, np.vstack([-Jx[0], -Jx[2]]), rtol=0, atol=1e-14)
    f = HybridObserverController(a465, None, _ref, None, ObserverGains(), 0.007, q_hat0=Q0)
    f.update(0.0, q, np.zeros(0))
    assert isinstance(f.J_phi, np.ndarray) and f.J_phi.shape == (0, 3)


def test_stability_hint_at_the_tie_and_its_numbers(a465, wall):
    H = a465.inertia(Q0)
    lam_h = float(np.linalg.eigvalsh(H)[0])
    kd = 50.0
    kr = kd * lam_h  # k_d λ_h = λ_max(K_R) exactly: condition (44) fails (it asks for >)
    c = HybridObserverController(a465, wall, _ref, _fref, ObserverGains(K_R=kr, k_d=kd), 0.007, q_hat0=Q0)
    hint = c.stability_hint(Q0)
    assert hint == (f"k_d*lambda_h = {kd:g} * {lam_h:.4g} = {kd * lam_h:.4g} < lambda_max(K_R) = {kr:g} "
                    f"(lambda_h = min eigenvalue of H at the current pose): condition (44) fails and the "
                    f"observer error dynamics H r' = -(k_d H - K_R) r + ... are unstable; raise k_d above "
                    f"{kr / lam_h:.4g} or lower K_R below {kd * lam_h:.4g} (see `forcectl gains check`)")
    assert f"= {kd * lam_h:.4g} <" in hint and f"below {kd * lam_h:.4g} " in hint
    assert f"{kd * lam_h:.4g}" != f"{kd / lam_h:.4g}"


def _run_pair(robot, constraint, fref, m, n_samples=5):
    """The same inputs to a compiled and a Pinocchio-path controller; both logged after each sample."""
    kw = dict(gains=ObserverGains(xi=0.4, k_d=55.0), T=0.007, q_hat0=Q0 - 0.01, qdot_o0=np.array([0.1, -0.1, 0.2]))
    fast = HybridObserverController(robot, constraint, _ref, fref, **kw)
    slow = HybridObserverController(robot, constraint, _ref, fref, **kw)
    slow.compiled = False
    assert fast.compiled
    calls = []
    step = fast._kstep
    fast._kstep = lambda *a: calls.append(1) or step(*a)
    out = []
    for k in range(n_samples):
        q = Q0 + 0.003 * np.array([k, -k, 0.5 * k * k])
        lam = np.array([40.0 + 3.0 * k] * m)
        t = 0.007 * k
        for c in (fast, slow):
            tau = c.update(t, q, lam)
            assert tau is c.tau
        out.append((fast, slow, q))
        keys = ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                "lambda_d", "J_phi")
        for key in keys:
            a, b = np.asarray(getattr(fast, key)), np.asarray(getattr(slow, key))
            assert a.shape == b.shape, (k, key)
            assert np.allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, float(np.abs(b).max(initial=0)))), (k, key)
        for key in ("q_hat", "v_o", "delta_F"):
            a, b = fast.state[key], slow.state[key]
            assert np.allclose(a, b, rtol=1e-10, atol=1e-12), (k, key)
        qt = np.array([0.2, 0.1, -0.3])
        Vf, nf = fast.lyapunov(q, qt)
        Vs, ns = slow.lyapunov(q, qt)
        assert Vf == pytest.approx(Vs, rel=1e-10) and nf == pytest.approx(ns, rel=1e-10)
        assert type(Vf) is float and type(nf) is float
    return fast, slow, calls


@needs_kernels
@pytest.mark.parametrize("surface", ["plane", "sphere"])
def test_compiled_sample_logs_what_the_pinocchio_path_logs(a465, surface):
    surf = (Plane([-1, 0, 0], [0.626, 0, 0]) if surface == "plane"
            else Sphere([0.826, 0.0, 0.535], 0.206155281280883))
    fast, slow, calls = _run_pair(a465, Constraint(a465, surf), _fref, 1)
    assert len(calls) == 4  # every sample after the first (v_o set there) runs the kernel
    assert fast.delta_lambda.tolist() == [40.0 + 12.0 - (40.0 + 10.0 * 0.028)]
    J = fast.J_phi
    J_before = J.copy()
    fast.update(0.035, Q0 + 0.02, np.array([45.0]))
    assert np.array_equal(J, J_before)  # the logged row is a copy, not the kernel's workspace
    assert fast.lambda_d.tolist() == [40.0 + 0.35] and fast.q_hat is not fast.state["q_hat"]


@needs_kernels
def test_compiled_path_not_taken_off_m1_nor_when_disabled(a465, corner):
    fast, slow, calls = _run_pair(a465, corner, lambda t: np.array([30.0, 20.0]), 2, n_samples=3)
    assert calls == []  # m = 2: the general branch
    c = HybridObserverController(a465, Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0])), _ref, _fref,
                                 ObserverGains(), 0.007, q_hat0=Q0)
    c._fast_m1 = False
    n = []
    step = c._kstep
    c._kstep = lambda *a: n.append(1) or step(*a)
    for k in range(3):
        c.update(0.007 * k, Q0, np.array([40.0]))
    assert n == []


@needs_kernels
def test_compiled_path_after_a_switch_and_a_model_change(a465):
    robot = a465.copy()
    wall = Constraint(robot, Plane([-1, 0, 0], [0.626, 0, 0]))
    fast, slow, calls = _run_pair(robot, None, None, 0, n_samples=2)
    assert calls == []  # free motion: no kernel
    for c in (fast, slow):
        c.switch(wall, force_reference=_fref, gains=ObserverGains(xi=0.3, K_R=25.0))
    for k in range(2, 4):
        q = Q0 + 0.002 * k
        for c in (fast, slow):
            c.update(0.007 * k, q, np.array([42.0]))
        assert np.allclose(fast.tau, slow.tau, rtol=1e-10, atol=1e-9) and fast.delta_F.shape == (1,)
    assert len(calls) == 2
    # heavier links: the Pinocchio path reads them at once, the kernel after model_changed()
    for i in range(1, robot.model.njoints):
        I = robot.model.inertias[i]
        robot.model.inertias[i] = pin.Inertia(1.5 * I.mass, I.lever, 1.5 * I.inertia)
    fast.model_changed()
    slow.model_changed()
    for k in range(4, 6):
        q = Q0 + 0.002 * k
        for c in (fast, slow):
            c.update(0.007 * k, q, np.array([42.0]))
        assert np.allclose(fast.tau, slow.tau, rtol=1e-10, atol=1e-9), k
        V1, _ = fast.lyapunov(q, np.array([0.3, 0.2, 0.1]))
        V2, _ = slow.lyapunov(q, np.array([0.3, 0.2, 0.1]))
        assert V1 == pytest.approx(V2, rel=1e-10)


def test_given_velocity_force_error_is_float_from_integer_readings(a465, wall):
    c = FullStateController(a465, wall, _ref, lambda t: np.array([40]), HybridGains(), 0.007,
                            tachometer=lambda: np.zeros(3))
    c.update(0.0, Q0, [41])
    assert c.delta_lambda.dtype == float and c.delta_lambda.tolist() == [1.0]
    c.update(0.007, Q0, [43])
    assert c.delta_F.dtype == float and c.delta_F.tolist() == [0.007 * 1.0]
