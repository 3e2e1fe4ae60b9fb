"""The generalised-momentum force observer (forcectl.control.force_estimation, ``force_source: estimated``).

One step of the discrete observer is checked against its formula (the module docstring)

    p_k = H(q_k) v_k,  I_k = I_{k−1} + T(τ_{k−1} + Cᵀ(q_{k−1}, v_{k−1}) v_{k−1} − g(q_{k−1}) − D v_{k−1} − F̂(v_{k−1})
    + r_{k−1}),  r_k = K_O(p_k − I_k),  λ̂_k = (J_φJ_φᵀ)⁻¹J_φ r_k

at a *moving* state (v ≠ 0, the arm away from any symmetric pose), where the drift term, C against
Cᵀ and the symmetry of H all change the numbers. Every term is written here from quantities
independent of the observer's own calls: H column by column from the RNEA (H e_i = rnea(q, 0, e_i) −
g(q)), g = rnea(q, 0, 0), C(q, v)v = rnea(q, v, 0) − g(q), and Cᵀ(q, v)v = Ḣv − C(q, v)v with Ḣ by
a central difference of H along v (Ḣ = C + Cᵀ, the identity the observer rests on).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control.force_estimation import EstimatedForceController, MomentumForceObserver
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.errors import ModelError
from forcectl.task.surfaces import Constraint, Plane, PlaneSet

T = 0.002
K_O = 40.0
Q_A = np.array([0.3, 0.7, 1.1])
V_A = np.array([0.9, -0.6, 1.3])
Q_B = Q_A + T * V_A + np.array([1e-4, -2e-4, 3e-4])
V_B = np.array([0.7, -0.4, 1.6])
TAU_A = np.array([2.0, -15.0, 4.0])
TAU_B = np.array([-1.0, -12.0, 6.5])


def _g(robot, q):
    d = robot.model.createData()
    return pin.rnea(robot.model, d, q, np.zeros(robot.n), np.zeros(robot.n)).copy()


def _H(robot, q):
    d = robot.model.createData()
    g = _g(robot, q)
    return np.column_stack([pin.rnea(robot.model, d, q, np.zeros(robot.n), e) - g for e in np.eye(robot.n)])


def _Ct_v(robot, q, v, h=1e-6):
    """Cᵀ(q, v)v = Ḣv − C(q, v)v, Ḣ = Σ_i ∂H/∂q_i v_i by a central difference along v."""
    d = robot.model.createData()
    Hdot = (_H(robot, q + h * v) - _H(robot, q - h * v)) / (2 * h)
    Cv = pin.rnea(robot.model, d, q, v, np.zeros(robot.n)) - _g(robot, q)
    return Hdot @ v - Cv


def _drift(robot, q, v, friction=None):
    out = _Ct_v(robot, q, v) - _g(robot, q) - np.asarray(robot.damping, float) * v
    return out if friction is None else out - friction(v)


def test_the_finite_difference_terms_are_not_degenerate_at_the_chosen_state(a465):
    """At the chosen state Cᵀv differs from Cv and H is not diagonal: a swap of C and Cᵀ or an
    unsymmetrised H changes the observer's numbers (so the tests below can see them)."""
    Cv = pin.rnea(a465.model, a465.model.createData(), Q_A, V_A, np.zeros(3)) - _g(a465, Q_A)
    assert np.linalg.norm(_Ct_v(a465, Q_A, V_A) - Cv) > 0.05 * np.linalg.norm(Cv)
    H = _H(a465, Q_A)
    assert np.allclose(H, H.T, atol=1e-9) and np.abs(np.triu(H, 1)).max() > 1e-3
    assert np.abs(np.asarray(a465.damping, float) * V_A).max() > 0.1  # the D v term is visible


@pytest.mark.parametrize("with_friction", [False, True])
def test_one_step_of_the_discrete_observer_is_its_formula_at_a_moving_state(a465, with_friction):
    friction = (lambda v: np.array([0.8, -0.5, 0.3]) * np.tanh(v / 0.01)) if with_friction else None
    obs = MomentumForceObserver(a465, K_O, T, friction=friction)
    # sample 0: I_0 = p_0, the residual starts at zero
    r0 = obs.residual(Q_A, V_A)
    assert np.array_equal(r0, np.zeros(3))
    obs.commanded(TAU_A)
    # sample 1
    I1 = _H(a465, Q_A) @ V_A + T * (TAU_A + _drift(a465, Q_A, V_A, friction))
    r1 = K_O * (_H(a465, Q_B) @ V_B - I1)
    got1 = obs.residual(Q_B, V_B).copy()
    assert np.abs(r1).max() > 1.0  # a residual of several N·m: every term above matters
    assert np.allclose(got1, r1, rtol=1e-6, atol=1e-6 * np.abs(r1).max())
    obs.commanded(TAU_B)
    # sample 2: the previous residual enters the integral, and the drift of sample 1's state
    q2, v2 = Q_B + T * V_B, V_B + np.array([0.05, 0.1, -0.2])
    I2 = I1 + T * (TAU_B + _drift(a465, Q_B, V_B, friction) + r1)
    r2 = K_O * (_H(a465, q2) @ v2 - I2)
    assert np.allclose(obs.residual(q2, v2), r2, rtol=1e-6, atol=1e-6 * np.abs(r2).max())


def test_an_external_torque_held_constant_is_tracked_with_the_first_order_lag(a465):
    """On exact data (the plant's own q, q̇ from Euler steps of H q̈ = τ + τ_ext − Cq̇ − g − Dq̇), r_k
    follows τ_ext like the discrete lag r_k = r_{k−1} + T K_O(τ_ext − r_{k−1}) up to the O(T) Euler error."""
    tau_ext = np.array([3.0, -5.0, 2.0])
    obs = MomentumForceObserver(a465, K_O, T)
    q, v = Q_A.copy(), 0.2 * V_A
    lag = np.zeros(3)
    for k in range(60):
        r = obs.residual(q, v)
        if k:
            lag = lag + T * K_O * (tau_ext - lag)
        tau = TAU_A
        obs.commanded(tau)
        # p_{k+1} = p_k + T ṗ_k exactly in the observer's own discretisation: v_{k+1} from the momentum
        pdot = tau + tau_ext + _Ct_v(a465, q, v) - _g(a465, q) - np.asarray(a465.damping, float) * v
        p_next = _H(a465, q) @ v + T * pdot
        q = q + T * v
        v = np.linalg.solve(_H(a465, q), p_next)
    assert np.allclose(r, lag, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(r) < np.abs(tau_ext)) and np.all(np.sign(r) == np.sign(tau_ext))


@pytest.mark.parametrize("surface", [Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]),
                                     PlaneSet([[-1.0, 0.0, 0.0], [0.0, 0.6, -0.8]], [[0.626, 0, 0], [0, 0, 0.6]])],
                         ids=["plane", "two-planes"])
def test_projection_is_the_least_squares_force_of_the_residual(a465, surface):
    """λ̂ minimises ‖J_φᵀλ − r‖: the remainder is orthogonal to the rows of J_φ, and a residual that
    is exactly J_φᵀλ gives λ back (two planes not at right angles: J_φJ_φᵀ is not diagonal)."""
    con = Constraint(a465, surface)
    J = con.jacobian(Q_A)
    lam = np.array([30.0, -7.0])[:J.shape[0]]
    assert np.allclose(MomentumForceObserver.project(con, Q_A, J.T @ lam), lam, rtol=1e-12, atol=1e-9)
    r = np.array([4.0, -9.0, 2.5])
    lh = MomentumForceObserver.project(con, Q_A, r)
    assert np.allclose(J @ (J.T @ lh - r), 0.0, atol=1e-10)
    if J.shape[0] == 2:
        assert abs((J @ J.T)[0, 1]) > 1e-3
    assert MomentumForceObserver.project(None, Q_A, r).shape == (0,)


def test_the_bandwidth_bound_is_T_K_O_below_two():
    from forcectl.model.robot import load_robot

    robot = load_robot("a465_3dof")
    MomentumForceObserver(robot, 1999.0, 0.001)  # T K_O = 1.999
    with pytest.raises(ModelError, match=r"T\*bandwidth = 2 >= 2.*below 2e\+03 rad/s"):
        MomentumForceObserver(robot, 2000.0, 0.001)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ModelError, match="bandwidth must be > 0"):
            MomentumForceObserver(robot, bad, 0.001)


def test_the_controller_feeds_the_observer_q_dot_o_of_16_and_the_inner_law_lambda_hat(a465):
    """At sample k the wrapper advances the momentum observer with q̇_o = v_o + k_d(q − q̂) (16)
    computed from the observer state *before* the inner update, and hands λ̂ (not the sensor) on."""
    con = Constraint(a465, Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]))
    inner = HybridObserverController(a465, con, lambda t: (Q_A, V_A, np.zeros(3)), lambda t: np.array([40.0]),
                                     ObserverGains(K_R=30.0, k_d=150.0, k_f=1.0, xi=1.0), T, q_hat0=Q_A, qdot_o0=V_A)
    ctrl = EstimatedForceController(inner, bandwidth=K_O)
    seen = []
    real_update = inner.update
    inner.update = lambda t, q, lam: (seen.append(np.array(lam)), real_update(t, q, lam))[1]
    ctrl.update(0.0, Q_A, np.array([99.0]))  # the first sample: v_o(0) = v0
    assert np.array_equal(ctrl.observer._prev[1], V_A)
    st = {k: np.array(v) for k, v in inner.state.items()}
    q1 = Q_A + np.array([1e-3, -2e-3, 1.5e-3])
    ctrl.update(T, q1, np.array([99.0]))
    assert np.allclose(ctrl.observer._prev[1], st["v_o"] + 150.0 * (q1 - st["q_hat"]), rtol=0, atol=1e-12)
    assert np.array_equal(seen[-1], ctrl.lambda_hat) and ctrl.lambda_hat[0] != 99.0
    assert np.array_equal(ctrl.lambda_sensor, [99.0]) and np.array_equal(ctrl.signals()["lambda_hat"], ctrl.lambda_hat)
    assert ctrl.name.endswith("+estimated_force")


def test_before_any_sample_the_residual_and_lambda_hat_are_zero_and_tau_defaults_to_zero(a465):
    """r = 0 before the first sample; a residual advanced without a command in between integrates τ = 0."""
    obs = MomentumForceObserver(a465, K_O, T)
    assert np.array_equal(obs.r, np.zeros(3))
    obs.residual(Q_A, V_A)
    I1 = _H(a465, Q_A) @ V_A + T * _drift(a465, Q_A, V_A)
    assert np.allclose(obs.residual(Q_B, V_B), K_O * (_H(a465, Q_B) @ V_B - I1), rtol=1e-6, atol=1e-6)
    MomentumForceObserver(a465, 0.5, T)  # any positive bandwidth, also below 1 rad/s


def _paper(a465, ref):
    con = Constraint(a465, Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]))
    return HybridObserverController(a465, con, ref, lambda t: np.array([40.0 + t]),
                                    ObserverGains(K_R=30.0, k_d=150.0, k_f=1.0, xi=1.0), T, q_hat0=Q_A, qdot_o0=V_A)


def test_the_wrapped_law_gets_the_sample_time_q_and_lambda_hat_it_would_get_alone(a465):
    """τ of the wrapper equals τ of a twin controller fed (t, q, λ̂) directly, on a time-varying reference
    (so a wrong t changes τ); integer readings are taken as floats; signals before the first sample are zeros."""
    def ref(t):
        return Q_A + 0.1 * t, np.full(3, 0.1), np.zeros(3)

    ctrl = EstimatedForceController(_paper(a465, ref), bandwidth=K_O)
    twin = _paper(a465, ref)
    assert np.array_equal(ctrl.signals()["lambda_hat"], [0.0]) and np.array_equal(ctrl.lambda_sensor, [0.0])
    for k, q in enumerate([Q_A, Q_A + 1e-3, Q_A + np.array([2e-3, -1e-3, 0.0])]):
        tau = ctrl.update(0.5 + k * T, q, np.array([7]))
        assert np.array_equal(tau, twin.update(0.5 + k * T, q, ctrl.lambda_hat))
    assert ctrl.lambda_sensor.dtype == float and ctrl.lambda_sensor.tolist() == [7.0]


def test_with_the_adaptive_variant_the_observer_explains_its_learnt_friction(a465):
    """Wrapping the adaptive variant, q̇_o is that of the paper's controller inside it, and the friction
    the momentum model explains beyond D v is the adaptive model's D̂v + F̂_c tanh(v / v_c) − D v."""
    from forcectl.control.adaptive import AdaptiveHybridObserverController
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import build

    exp = build(load_scenario("a465-paper", ["timing.t_end=15.05", "controller.type=hybrid_observer_adaptive",
                                             "controller.force_source=estimated"]))
    ctrl = exp.controller
    assert isinstance(ctrl, EstimatedForceController)
    inner = ctrl.inner
    assert isinstance(inner, AdaptiveHybridObserverController) and ctrl._paper is inner.inner
    params = inner.params
    theta = np.array(params.theta, dtype=float)
    p = params.split(theta)
    p["viscous"][:] = p["viscous"] * np.array([1.5, 0.5, 2.0])  # estimates off the model's D
    p["coulomb"][:] = np.array([0.7, -0.2, 0.4])
    v = np.array([0.02, -0.5, 0.003])
    want = p["viscous"] * v + p["coulomb"] * np.tanh(v / params.v_c) - np.asarray(a465.damping, float) * v
    params.theta = theta
    assert np.abs(want).max() > 0.1
    assert np.allclose(ctrl.observer.friction(v), want, rtol=1e-12, atol=1e-12)
