"""The baseline controllers: velocity estimators, the shared hybrid law, convergence on the reference."""
from __future__ import annotations

import inspect
import math

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control import HybridObserverController, ObserverGains
from forcectl.control.backward_difference import BackwardDifference, BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivative, DirtyDerivativeController
from forcectl.control.factory import BASELINES
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import HybridGains, HybridLaw
from forcectl.control.impedance import ImpedanceController
from forcectl.control.parallel import ParallelController
from forcectl.errors import ModelError, ScenarioError
from forcectl.sim.experiment import build, run
from forcectl.task.reference import JointQuintic
from forcectl.scenario import CONTROLLER_SPECS, load_scenario
from forcectl.task.surfaces import Plane

T = 0.007


def _static_ref(q):
    q = np.asarray(q, float)
    return lambda t: (q, np.zeros_like(q), np.zeros_like(q))


# ---------------------------------------------------------------------- velocity estimators
def test_backward_difference_reproduces_the_difference_quotient_exactly_on_a_ramp(a465):
    """q_k = q_0 + c·t_k (and a ramp with curvature): v_k = (q_k − q_{k−1})/T bit for bit."""
    c = np.array([0.3, -0.2, 0.05])
    ctrl = BackwardDifferenceController(a465, None, _static_ref([0.1, 0.4, -0.3]), None, HybridGains(), T,
                                        qdot0=np.array([0.7, 0.8, 0.9]))
    q_prev = None
    for k in range(50):
        t = 15.0 + k * T
        q = np.array([0.1, 0.4, -0.3]) + c * (t - 15.0) + 0.5 * np.array([1.0, -2.0, 3.0]) * (t - 15.0) ** 2
        ctrl.update(t, q, np.zeros(0))
        v = ctrl.velocity_estimate()
        if q_prev is None:
            np.testing.assert_array_equal(v, [0.7, 0.8, 0.9])  # no previous sample: the initial estimate
        else:
            np.testing.assert_array_equal(v, (q - q_prev) / T)
        np.testing.assert_array_equal(ctrl.q_hat, q)  # q̂ = q
        q_prev = q
    # on the pure ramp part the quotient is the slope (up to rounding)
    est = BackwardDifference(T, np.zeros(3))
    est(np.zeros(3))
    np.testing.assert_allclose(est(c * T), c, rtol=1e-12)


def test_dirty_derivative_filter():
    """α = exp(−2πf_cT); unit gain on a ramp once settled; → backward difference as f_c → ∞."""
    est = DirtyDerivative(T, 10.0, np.zeros(2))
    assert est.alpha == pytest.approx(math.exp(-2 * math.pi * 10.0 * T), rel=1e-15)
    c = np.array([0.4, -1.5])
    v = None
    for k in range(400):
        v = est(c * k * T)
    np.testing.assert_allclose(v, c, rtol=1e-12)
    # one step of the recursion by hand
    est2 = DirtyDerivative(T, 10.0, np.array([1.0, 2.0]))
    np.testing.assert_array_equal(est2(np.zeros(2)), [1.0, 2.0])
    q1 = np.array([1e-3, -2e-3])
    expect = est2.alpha * np.array([1.0, 2.0]) + (1 - est2.alpha) * q1 / T
    np.testing.assert_allclose(est2(q1), expect, rtol=1e-15)
    fast = DirtyDerivative(T, 1e6, np.zeros(2))
    fast(np.zeros(2))
    np.testing.assert_allclose(fast(q1), q1 / T, rtol=1e-12)
    with pytest.raises(ModelError, match="cut-off"):
        DirtyDerivative(T, 0.0, np.zeros(2))


def test_full_state_uses_the_tachometer_only(a465):
    reading = np.array([0.01, -0.02, 0.03])
    ctrl = FullStateController(a465, None, _static_ref([0.1, 0.4, -0.3]), None, HybridGains(), T,
                               tachometer=lambda: reading)
    ctrl.update(15.0, np.array([0.1, 0.4, -0.3]), np.zeros(0))
    np.testing.assert_array_equal(ctrl.velocity_estimate(), reading)
    with pytest.raises(ModelError, match="tachometer"):
        FullStateController(a465, None, _static_ref([0, 0, 0]), None, HybridGains(), T, tachometer=None)


def test_build_binds_the_tachometer_to_the_plant_truth():
    sc = load_scenario("a465-paper", ["controller={type: full_state}", "timing.t_end=15.1"])
    exp = build(sc)
    assert exp.controller.name == "full_state"
    exp.plant.step(np.array([1.0, 2.0, -1.0]) + exp.plant_robot.gravity(exp.plant.truth().q), sc.timing.T)
    np.testing.assert_array_equal(exp.controller.tachometer(), exp.plant.truth().qdot)
    assert np.abs(exp.controller.tachometer()).max() > 1e-4


# ---------------------------------------------------------------------- the shared law
def test_hybrid_law_reproduces_the_paper_controllers_torque(a465, a465_constraint):
    """HybridLaw.evaluate(q, q̂, q̇_o, q̇̂, ...) is (22) exactly as hybrid_observer computes it."""
    sc = load_scenario("a465-paper")
    exp = build(sc)
    jref, force = exp.reference.joint, exp.reference.force
    rng = np.random.default_rng(3)
    gains = ObserverGains(Lambda=20.0, K_R=[20.0, 25.0, 30.0], k_d=60.0, k_f=10.0, xi=0.001, beta=10.0)
    q0 = jref(16.0)[0]
    obs = HybridObserverController(a465, a465_constraint, jref, force, gains, T, q_hat0=q0 - 0.01,
                                   qdot_o0=np.array([0.02, -0.01, 0.03]))
    law = HybridLaw(a465, a465_constraint, HybridGains(Lambda=20.0, K_R=[20.0, 25.0, 30.0], k_f=10.0, xi=0.001,
                                                        beta=10.0))
    for k in range(5):
        t = 16.0 + k * T
        q = jref(t)[0] + 1e-3 * rng.standard_normal(3)
        lam = force(t) + rng.standard_normal(1)
        tau = obs.update(t, q, lam)
        terms = law.evaluate(q, obs.q_hat, obs.qdot_o, obs.qdot_hat, *jref(t), force(t), obs.delta_lambda,
                             obs.delta_F)
        np.testing.assert_allclose(terms.tau, tau, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(terms.qdot_r, obs.qdot_r, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(terms.qddot_r_hat, obs.qddot_r_hat, rtol=1e-12, atol=1e-11)


def test_impedance_pushes_with_lambda_d_at_the_desired_point(a465, a465_constraint):
    """At x = x_d on the surface and at rest, the spring's force along the normal is λ_d."""
    sc = load_scenario("a465-paper")
    exp = build(sc)
    jref, force = exp.reference.joint, exp.reference.force
    t = 15.0
    ctrl = ImpedanceController(a465, a465_constraint, _static_ref(jref(t)[0]), force, T)
    ctrl.update(t, jref(t)[0], force(t))
    n = np.array([-1.0, 0.0, 0.0])  # ∇ψ of the wall, out of the obstacle
    assert ctrl.F @ n == pytest.approx(-force(t)[0], rel=1e-9)
    np.testing.assert_allclose(ctrl.x_ref, ctrl.x_d - n * force(t)[0] / ctrl.K_n, atol=1e-12)
    # and the torque is then gravity compensation minus J_φᵀλ_d
    J = a465_constraint.jacobian(jref(t)[0])
    np.testing.assert_allclose(ctrl.tau, a465.gravity(jref(t)[0]) - J.T @ force(t), atol=1e-9)


def test_parallel_force_loop_integrates_the_force_error(a465, a465_constraint):
    q = np.array([0.0, 0.3, 1.2])
    ctrl = ParallelController(a465, a465_constraint, _static_ref(q), lambda t: np.array([40.0]), T,
                              kp_force=0.2, ki_force=10.0)
    ctrl.update(0.0, q, np.array([30.0]))
    assert ctrl.f[0] == pytest.approx(40.0 + 0.2 * 10.0)
    ctrl.update(T, q, np.array([30.0]))
    assert ctrl.force_integral[0] == pytest.approx(10.0 * T)
    assert ctrl.f[0] == pytest.approx(40.0 + 0.2 * 10.0 + 10.0 * 10.0 * T)
    with pytest.raises(ModelError, match="kp_force"):
        ParallelController(a465, a465_constraint, _static_ref(q), None, T, kp_force=-1.0)


@pytest.mark.parametrize("name", list(BASELINES))
def test_switch_free_motion_to_contact(name, a465, a465_constraint):
    """Every baseline starts in free motion (m = 0) and switches to contact keeping its estimator."""
    q_a = np.array([0.0, 0.2, 1.0])
    free = JointQuintic(q_a, q_a + 0.05, 0.0, 1.0)
    kw = {"tachometer": lambda: np.zeros(3)} if name == "full_state" else {}
    if name in ("impedance", "parallel"):
        ctrl = BASELINES[name](a465, None, free, None, T, **kw)
    else:
        ctrl = BASELINES[name](a465, None, free, None, HybridGains(), T, **kw)
    tau_free = ctrl.update(0.0, q_a, np.zeros(0))
    assert ctrl.m == 0 and np.all(np.isfinite(tau_free))
    ctrl.switch(a465_constraint, force_reference=lambda t: np.array([45.0]))
    tau = ctrl.update(T, q_a + 1e-4, np.array([44.0]))
    assert ctrl.m == 1 and np.all(np.isfinite(tau))
    assert ctrl.velocity_estimate().shape == (3,)


# ---------------------------------------------------------------------- closed loop on the reference
# (RMS ‖x − x_d‖ [m], RMS Δλ [N]) after a 1 s transient, 15–18 s of a465-paper (exact model).
# The impedance controller has no force feedback: under the zero-order hold its force lags λ_d by
# one sample, Δλ ≈ −T·λ̇_d (≈ 0.03 N here), hence its looser force bound.
TOLERANCES = {
    "full_state": (1e-5, 5e-3),
    "backward_difference": (1e-5, 5e-3),
    "dirty_derivative": (1e-5, 5e-3),
    "impedance": (1e-5, 0.05),
    "parallel": (1e-5, 5e-3),
}


@pytest.mark.parametrize("name", list(BASELINES))
def test_baseline_converges_on_the_exact_model_reference(name):
    sc = load_scenario("a465-paper", [f"controller={{type: {name}}}", "timing.t_end=18.0", "metrics.transient=1.0"])
    res = run(scenario=sc)
    m = res.metrics
    x_tol, lam_tol = TOLERANCES[name]
    assert m["status"] == "ok"
    assert res.meta["controller"] == name
    assert m["rms_cartesian_error"] < x_tol
    assert m["max_cartesian_error"] < 2 * x_tol
    assert m["rms_delta_lambda"] < lam_tol
    assert m["max_abs_phi"] < 1e-6
    assert m["rms_velocity_error"] < 1e-4
    # the baselines have no observer: q̂ is the encoder reading
    np.testing.assert_array_equal(res["qhat"], res["q_meas"])


# ---------------------------------------------------------------------- scenario schema
def test_spec_defaults_are_the_controllers_defaults():
    """The scenario's defaults for each baseline equal the constructor defaults of its class."""
    for name, cls in BASELINES.items():
        spec = CONTROLLER_SPECS[name].model_validate({"type": name})
        params = inspect.signature(cls.__init__).parameters
        for field in type(spec).model_fields:
            if field == "type":
                continue
            if field in params and params[field].default is not inspect.Parameter.empty:
                assert getattr(spec, field) == params[field].default, (name, field)
            else:
                assert field in HybridGains.__dataclass_fields__, (name, field)
                assert getattr(spec, field) == HybridGains.__dataclass_fields__[field].default, (name, field)


def test_controller_type_errors_name_the_key():
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", ["controller.type=pid"])
    assert exc.value.problems[0][0] == "controller"
    assert "known: hybrid_observer, full_state, backward_difference, dirty_derivative, impedance, parallel" in str(exc.value)
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", ["controller={type: dirty_derivative, cutoff_hz: -5}"])
    assert exc.value.problems[0][0] == "controller.cutoff_hz"
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", ["controller={type: impedance, k_d: 60}"])
    assert exc.value.problems == [("controller.k_d", "unknown key")]
    # a controller section without a type is the paper's controller (existing scenarios keep working)
    sc = load_scenario("a465-paper", ["controller={K_R: 25}"])
    assert sc.controller.type == "hybrid_observer" and sc.controller.K_R == 25


@pytest.mark.parametrize("name", list(BASELINES))
def test_baselines_are_generic_planar_arm_on_a_line(name, planar_urdf):
    """n = 2, m = 1 (a 3×2 J_x: the Cartesian laws take the pseudo-inverse path): every baseline
    pushes with 10 N on the line x = 0.5 m while sliding along it."""
    from conftest import make_planar
    from forcectl.sim.experiment import PaperReference
    from forcectl.sim.loop import simulate
    from forcectl.plants.rigid import RigidContactPlant
    from forcectl.task.reference import ConstantForce, JointReference, SegmentPath
    from forcectl.results.result import compute_metrics
    from forcectl.task.surfaces import Constraint, Plane

    rc, rp = make_planar(planar_urdf), make_planar(planar_urdf)
    line = Plane([-1, 0, 0], [0.5, 0, 0])
    cc, cp = Constraint(rc, line), Constraint(rp, line)
    jref = JointReference(rc, SegmentPath([0.5, 0, 0.2], [0.5, 0, 0.4], 0.0, 3.0, back=True))
    force = ConstantForce(10.0)
    Ts = 0.005
    q0 = jref(0.0)[0]
    plant = RigidContactPlant(rp, cp, q0, h=1e-3, tau0=rp.gravity(q0) - cp.jacobian(q0).T @ force(0.0))
    if name in ("impedance", "parallel"):
        ctrl = BASELINES[name](rc, cc, jref, force, Ts, **({"stiffness": 400.0, "damping": 40.0,
                                                            "stiffness_normal": 400.0, "damping_normal": 40.0}
                                                           if name == "impedance" else
                                                           {"kp_position": 400.0, "kd_position": 40.0}))
    else:
        kw = {"tachometer": lambda: plant.truth().qdot.copy()} if name == "full_state" else {}
        ctrl = BASELINES[name](rc, cc, jref, force, HybridGains(Lambda=20, K_R=3, k_f=10, xi=0.001, beta=10),
                               Ts, **kw)
    res = simulate(controller=ctrl, plant=plant, reference=PaperReference(jref, force), t_start=0.0, t_end=3.0,
                   meta={"metrics_from": 1.0})
    m = compute_metrics(res)
    # the segment is run at up to 0.27 m/s: the 16 ms lag of the 10 Hz dirty derivative costs
    # ~0.4 mm of tracking there (measured 3.6e-4 to 4.1e-4 m), the exact velocities < 1e-5 m
    x_tol = 1e-3 if name in ("dirty_derivative", "impedance", "parallel") else 1e-4
    assert m["rms_cartesian_error"] < x_tol, m["rms_cartesian_error"]
    # impedance has no force feedback: its force error follows the tracking error and the
    # sampling lag (measured 0.13 N here)
    assert m["rms_delta_lambda"] < (0.05 if name != "impedance" else 0.3), m["rms_delta_lambda"]
    assert m["max_abs_phi"] < 1e-6


# ---------------------------------------------------------------------- the Cartesian laws at one chosen state
# τ = J_xᵀ(Λ_x(ẍ_d − J̇_x v) + F) + C(q, v)v + D v + g(q), Λ_x = (J_x H⁻¹ J_xᵀ)⁺, with F of each law written out
# below, evaluated here on the robot's own Pinocchio quantities at a chosen state: q, v (the dirty derivative's
# first value is its initial estimate), a joint reference q_d(t) = q_a + w t + α t²/2 and λ_d given. J̇_x v and
# J̇_x(q_d) q̇_d come from central differences of J_x along the motion; P, the projector on the normals, from
# cross products (m = 2) or the outer product of one gradient (m = 1).
Q_A = np.array([0.05, 0.45, 1.1])
W_D, ALPHA_D = np.array([0.2, -0.1, 0.15]), np.array([0.4, 0.3, -0.5])
T_NOW = 0.3


def _moving_ref(q_a, w, alpha):
    return lambda t: (q_a + w * t + 0.5 * alpha * t * t, w + alpha * t, alpha.copy())


def _jdot(robot, q, v, h=1e-6):
    return (robot.contact_jacobian(q + h * v) - robot.contact_jacobian(q - h * v)) / (2 * h)


def _cartesian_by_hand(robot, ref, t):
    q_d, qd_d, qdd_d = ref(t)
    J = robot.contact_jacobian(q_d)
    return robot.contact_point(q_d), J @ qd_d, J @ qdd_d + _jdot(robot, q_d, qd_d) @ qd_d


def _torque_by_hand(robot, q, v, a_x, F):
    J = robot.contact_jacobian(q)
    Lam = np.linalg.pinv(J @ np.linalg.inv(robot.inertia(q)) @ J.T)
    nle = pin.nonLinearEffects(robot.model, robot.data, q, v)
    return J.T @ (Lam @ (a_x - _jdot(robot, q, v) @ v) + F) + nle + robot.damping * v


def _normal_projector(G):
    G = np.atleast_2d(G)
    if len(G) == 1:
        return np.outer(G[0], G[0]) / (G[0] @ G[0])
    e = np.cross(G[0], G[1])
    return np.eye(3) - np.outer(e, e) / (e @ e)


def _surfaces():
    from forcectl.task.surfaces import CustomSurface, PlaneSet, Sphere

    tilted = Plane([-1.0, 0.2, 0.3], [0.62, 0.0, 0.0])
    ell = CustomSurface("plugin_surfaces:Ellipsoid", {"center": [0.9, 0.0, 0.5], "axes": [0.3, 0.4, 0.25],
                                                      "scale": 2.0})  # ‖∇ψ‖ ≠ 1
    corner = PlaneSet([[-1.0, 0.0, 0.0], [-0.5, 0.0, np.sqrt(0.75)]], [[0.62, 0.0, 0.0], [0.62, 0.0, 0.3]])
    return {"tilted plane": (tilted, [35.0]), "ellipsoid": (ell, [25.0]), "sphere": (Sphere([0.9, 0.1, 0.5], 0.3),
                                                                                     [30.0]),
            "corner at 60°": (corner, [30.0, 12.0])}


@pytest.mark.parametrize("name", ["tilted plane", "ellipsoid", "sphere", "corner at 60°"])
def test_impedance_law_by_hand_at_a_moving_state(name, a465):
    """F = K_t(I − P)e + K_n P e + B_t(I − P)ė + B_n P ė, e = x_ref − x, x_ref = x_d − ∇ψ(x_d)ᵀλ_d/K_n, ė = ẋ_d − J_x v."""
    from forcectl.task.surfaces import Constraint

    surface, lam_d = _surfaces()[name]
    lam_d = np.array(lam_d)
    cons = Constraint(a465, surface)
    ref = _moving_ref(Q_A, W_D, ALPHA_D)
    v = np.array([0.3, -0.2, 0.25])
    q = ref(T_NOW)[0] + np.array([0.004, -0.003, 0.005])
    K_t, B_t, K_n, B_n = 700.0, 60.0, 1500.0, 90.0
    base = lam_d.astype(int)
    ctrl = ImpedanceController(a465, cons, ref, lambda t: base + int(round(10 * t)), T, stiffness=K_t, damping=B_t,
                               stiffness_normal=K_n, damping_normal=B_n, qdot0=v)  # integers, changing with t
    assert set(ctrl.signals()) >= {"x_ref"} and np.array_equal(ctrl.signals()["x_ref"], np.zeros(3))
    lam_d = lam_d + 3.0  # λ_d(0.3 s)
    force = lam_d - np.array([2.0, -1.0][:len(lam_d)])
    tau = ctrl.update(T_NOW, q, force)
    x_d, xd_d, xdd_d = _cartesian_by_hand(a465, ref, T_NOW)
    G = np.atleast_2d(surface.gradient(x_d))
    x_ref = x_d - G.T @ lam_d / K_n
    x = a465.contact_point(q)
    e, edot = x_ref - x, xd_d - a465.contact_jacobian(q) @ v
    P = _normal_projector(G)
    N = np.eye(3) - P
    F = K_t * N @ e + K_n * P @ e + B_t * N @ edot + B_n * P @ edot
    np.testing.assert_allclose(ctrl.x_ref, x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctrl.F, F, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tau, _torque_by_hand(a465, q, v, xdd_d, F), rtol=1e-7, atol=1e-6)
    s = ctrl.signals()
    assert set(s) == {"q_hat", "qdot_o", "x", "x_d", "x_ref", "F", "lambda_d", "delta_lambda", "tau"}
    np.testing.assert_array_equal(s["q_hat"], q)
    np.testing.assert_array_equal(s["qdot_o"], v)
    np.testing.assert_allclose(s["x"], x, atol=1e-14)
    np.testing.assert_allclose(s["x_d"], x_d, atol=1e-14)
    np.testing.assert_array_equal(s["lambda_d"], lam_d)
    assert s["lambda_d"].dtype == float
    np.testing.assert_allclose(s["delta_lambda"], force - lam_d, atol=1e-14)
    np.testing.assert_array_equal(s["tau"], tau)
    assert ctrl.velocity_estimate() is s["qdot_o"]


@pytest.mark.parametrize("name", ["tilted plane", "ellipsoid", "sphere", "corner at 60°"])
def test_parallel_law_by_hand_at_a_moving_state(name, a465):
    """F = K_P(x_d − x) + K_D(ẋ_d − J_x v) − ∇ψ(x)ᵀf, f = λ_d + k_P(λ_d − λ) + k_I E, E the Euler sum of λ_d − λ
    before this sample; two samples."""
    from forcectl.task.surfaces import Constraint

    surface, lam_d = _surfaces()[name]
    lam_d = np.array(lam_d)
    cons = Constraint(a465, surface)
    ref = _moving_ref(Q_A, W_D, ALPHA_D)
    v = np.array([0.3, -0.2, 0.25])
    K_P, K_D, k_P, k_I = 800.0, 70.0, 0.3, 12.0
    lam_ref = lambda t: lam_d + 10.0 * t  # noqa: E731
    ctrl = ParallelController(a465, cons, ref, lam_ref, T, kp_position=K_P, kd_position=K_D,
                              kp_force=k_P, ki_force=k_I, qdot0=v)
    m = len(lam_d)
    assert np.array_equal(ctrl.f, np.zeros(m)) and np.array_equal(ctrl.force_integral, np.zeros(m))  # before a sample
    lam = [lam_d - np.array([2.0, -1.0][:m]), lam_d + np.array([0.5, 3.0][:m])]
    E = np.zeros(m)
    q = ref(T_NOW)[0] + np.array([0.004, -0.003, 0.005])
    for k, t in enumerate((T_NOW, T_NOW + T)):
        q_k = q + k * T * v  # the second sample moves on at v: the dirty derivative then still returns v
        tau = ctrl.update(t, q_k, lam[k])
        v_k = ctrl.qdot_o
        x_d, xd_d, xdd_d = _cartesian_by_hand(a465, ref, t)
        x = a465.contact_point(q_k)
        ld = lam_ref(t)
        f = ld + k_P * (ld - lam[k]) + k_I * E
        F = K_P * (x_d - x) + K_D * (xd_d - a465.contact_jacobian(q_k) @ v_k) - np.atleast_2d(surface.gradient(x)).T @ f
        np.testing.assert_allclose(ctrl.f, f, rtol=1e-12)
        np.testing.assert_allclose(ctrl.force_integral, E, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(ctrl.F, F, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tau, _torque_by_hand(a465, q_k, v_k, xdd_d, F), rtol=1e-7, atol=1e-6)
        np.testing.assert_array_equal(ctrl.lambda_d, ld)
        np.testing.assert_allclose(ctrl.delta_lambda, lam[k] - ld, atol=1e-14)
        E = E + T * (ld - lam[k])
    s = ctrl.signals()
    assert set(s) == {"q_hat", "qdot_o", "x", "x_d", "F", "f", "force_integral", "lambda_d", "delta_lambda", "tau"}
    assert s["f"] is ctrl.f and s["force_integral"] is ctrl.force_integral and s["tau"] is ctrl.tau
    # a switch resets the force loop (E, f, λ_d, Δλ) to zeros of the new m
    ctrl.switch(None)
    assert ctrl.m == 0 and ctrl.f.shape == ctrl.force_integral.shape == ctrl.lambda_d.shape == (0,)
    ctrl.switch(cons, force_reference=lambda t: lam_d.copy())
    np.testing.assert_array_equal(ctrl.f, np.zeros(m))
    np.testing.assert_array_equal(ctrl.force_integral, np.zeros(m))
    ctrl.update(T_NOW + 2 * T, q, lam[0])
    np.testing.assert_allclose(ctrl.f, lam_d + k_P * (lam_d - lam[0]), rtol=1e-12)  # E restarted at zero
    ints = ParallelController(a465, cons, ref, lambda t: np.full(m, 40), T)  # an integer λ_d is logged as float
    ints.update(T_NOW, q, lam[0])
    assert ints.lambda_d.dtype == float and ints.lambda_d.tolist() == [40.0] * m


@pytest.mark.parametrize("robot_name", ["planar", "ur5"])
def test_cartesian_laws_by_hand_off_a_square_jacobian(robot_name, planar):
    """n = 2 (J_x 3×2, its contact point in a plane) and n = 6 (J_x 3×6): the pseudo-inverse path of Λ_x, in free
    motion (F = K(x_d − x) + B(ẋ_d − J_x v), both laws) and in contact (impedance on a plane)."""
    from forcectl.model.robot import load_robot
    from forcectl.task.surfaces import Constraint

    robot = planar if robot_name == "planar" else load_robot("ur5")
    n = robot.n
    rng = np.random.default_rng(5)
    q_a = robot.branches[robot.default_branch].seed.copy()
    ref = _moving_ref(q_a, rng.normal(scale=0.2, size=n), rng.normal(scale=0.3, size=n))
    v = rng.normal(scale=0.2, size=n)
    q = ref(T_NOW)[0] + rng.normal(scale=0.003, size=n)
    x_d, xd_d, xdd_d = _cartesian_by_hand(robot, ref, T_NOW)
    x = robot.contact_point(q)
    ex = xd_d - robot.contact_jacobian(q) @ v
    for ctrl, (K, B) in ((ImpedanceController(robot, None, ref, None, T, stiffness=600.0, damping=50.0, qdot0=v),
                          (600.0, 50.0)),
                         (ParallelController(robot, None, ref, None, T, kp_position=900.0, kd_position=40.0, qdot0=v),
                          (900.0, 40.0))):
        tau = ctrl.update(T_NOW, q, np.zeros(0))
        F = K * (x_d - x) + B * ex
        np.testing.assert_allclose(ctrl.F, F, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tau, _torque_by_hand(robot, q, v, xdd_d, F), rtol=1e-7, atol=1e-6)
        assert ctrl.lambda_d.shape == (0,) and ctrl.delta_lambda.shape == (0,)
        if isinstance(ctrl, ImpedanceController):
            np.testing.assert_allclose(ctrl.x_ref, x_d, atol=1e-14)  # no surface: the rest point is x_d
    if robot_name == "ur5":
        np.testing.assert_allclose(ctrl.x_d, x_d, atol=1e-14)
        plane = Plane([0.1, -0.2, 1.0], x_d)
        imp = ImpedanceController(robot, Constraint(robot, plane), ref, lambda t: np.array([20.0]), T, qdot0=v)
        tau = imp.update(T_NOW, q, np.array([19.0]))
        nrm = plane.normal
        P = np.outer(nrm, nrm)
        e = x_d - 20.0 * nrm / 1000.0 - x
        F = 1000.0 * e + 100.0 * ex  # the defaults: K_t = K_n, B_t = B_n
        np.testing.assert_allclose(imp.F, F, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P @ imp.F, P @ F, atol=1e-9)
        np.testing.assert_allclose(tau, _torque_by_hand(robot, q, v, xdd_d, F), rtol=1e-7, atol=1e-6)
        assert imp.x_ref == pytest.approx(x_d - 0.02 * nrm, abs=1e-12)


def test_cartesian_gains_sample_time_and_constraint_are_checked_with_the_whole_message(a465, a465_constraint):
    from forcectl.model.robot import load_robot
    from forcectl.task.surfaces import Constraint

    ref = _static_ref(Q_A)
    for cls, key in ((ImpedanceController, "stiffness"), (ImpedanceController, "damping"),
                     (ImpedanceController, "stiffness_normal"), (ImpedanceController, "damping_normal"),
                     (ParallelController, "kp_position"), (ParallelController, "kd_position"),
                     (ParallelController, "ki_force")):
        for bad in (0.0, -2.0, math.inf, math.nan):
            with pytest.raises(ModelError) as exc:
                cls(a465, a465_constraint, ref, None, T, **{key: bad})
            assert str(exc.value) == f"gain {key} must be positive, got {bad}"
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ModelError) as exc:
            ParallelController(a465, a465_constraint, ref, None, T, kp_force=bad)
        assert str(exc.value) == f"gain kp_force must be >= 0, got {bad}"
    assert ParallelController(a465, a465_constraint, ref, None, T, kp_force=0.0).k_P == 0.0
    soft = ImpedanceController(a465, a465_constraint, ref, None, T, stiffness=0.5, damping=0.25)
    assert (soft.K_t, soft.B_t) == (0.5, 0.25)  # any positive gain, also below 1
    # integer encoder readings are taken as floats (Pinocchio needs float64)
    imp = ImpedanceController(a465, None, ref, None, T)
    tau = imp.update(0.0, np.array([0, 1, 1]), np.zeros(0))
    assert imp.q_hat.dtype == float and np.all(np.isfinite(tau))
    np.testing.assert_allclose(imp.x, a465.contact_point(np.array([0.0, 1.0, 1.0])), atol=1e-14)
    for cls in (ImpedanceController, ParallelController):
        for bad in (0.0, -T, math.inf, math.nan):
            with pytest.raises(ModelError) as exc:
                cls(a465, a465_constraint, ref, None, bad)
            assert str(exc.value) == f"sample time T must be positive, got {bad}"
        with pytest.raises(ModelError) as exc:
            cls(a465, Constraint(load_robot("a465_3dof"), Plane([-1, 0, 0], [0.626, 0, 0])), ref, None, T)
        assert str(exc.value) == "the controller's constraint must be built on the controller's own robot model"
        ctrl = cls(a465, None, ref, None, T)
        with pytest.raises(ModelError):
            ctrl.switch(Constraint(load_robot("a465_3dof"), Plane([-1, 0, 0], [0.626, 0, 0])))
        # before the first update: zeros of the right sizes; the estimator starts at 0 without qdot0
        assert ctrl.tau.shape == ctrl.q_hat.shape == ctrl.qdot_o.shape == (3,) and not ctrl.tau.any()
        assert ctrl.x.shape == ctrl.x_d.shape == ctrl.F.shape == (3,)
        ctrl.update(0.0, Q_A, np.zeros(0))
        np.testing.assert_array_equal(ctrl.velocity_estimate(), np.zeros(3))
        # a switch takes a new joint and force reference and keeps the estimator
        ctrl.switch(a465_constraint, joint_reference=_static_ref(Q_A + 0.01), force_reference=lambda t: np.array([7.0]))
        assert ctrl.lambda_d.shape == ctrl.delta_lambda.shape == (1,) and not ctrl.delta_lambda.any()
        ctrl.update(T, Q_A + T * np.ones(3), np.array([6.0]))
        np.testing.assert_array_equal(ctrl.lambda_d, [7.0])
        np.testing.assert_allclose(ctrl.x_d, a465.contact_point(Q_A + 0.01), atol=1e-14)
        alpha = math.exp(-2 * math.pi * 10.0 * T)
        np.testing.assert_allclose(ctrl.qdot_o, (1 - alpha) * np.ones(3), rtol=1e-12)


def test_make_baseline_passes_each_specs_settings(a465, a465_constraint):
    """Each type gets its spec's gains, cut-off and initial velocity; full_state needs the tachometer; an unknown
    type is refused naming the known ones."""
    from types import SimpleNamespace

    from forcectl.control.factory import hybrid_gains, make_baseline

    ref, fref = _static_ref(Q_A), (lambda t: np.array([40.0]))
    qdot0 = np.array([0.1, -0.2, 0.3])
    spec = CONTROLLER_SPECS["impedance"].model_validate({"type": "impedance", "stiffness": 510.0, "damping": 52.0,
                                                         "stiffness_normal": 1530.0, "damping_normal": 94.0,
                                                         "cutoff_hz": 7.0})
    c = make_baseline(spec, a465, a465_constraint, ref, fref, T, qdot0)
    assert type(c) is ImpedanceController and (c.K_t, c.B_t, c.K_n, c.B_n) == (510.0, 52.0, 1530.0, 94.0)
    assert c.estimator.alpha == pytest.approx(math.exp(-2 * math.pi * 7.0 * T), rel=1e-15)
    c.update(0.0, Q_A, np.array([40.0]))
    np.testing.assert_array_equal(c.qdot_o, qdot0)
    assert c.T == T and c.force_reference is fref and c.joint_reference is ref and c.constraint is a465_constraint
    spec = CONTROLLER_SPECS["parallel"].model_validate({"type": "parallel", "kp_position": 810.0, "kd_position": 71.0,
                                                        "kp_force": 0.35, "ki_force": 13.0, "cutoff_hz": 6.0})
    c = make_baseline(spec, a465, a465_constraint, ref, fref, T, qdot0)
    assert type(c) is ParallelController and (c.K_P, c.K_D, c.k_P, c.k_I) == (810.0, 71.0, 0.35, 13.0)
    assert c.constraint is a465_constraint and c.m == 1 and c.T == T and c.force_reference is fref
    assert c.estimator.alpha == pytest.approx(math.exp(-2 * math.pi * 6.0 * T), rel=1e-15)
    c.update(0.0, Q_A, np.array([40.0]))
    np.testing.assert_array_equal(c.qdot_o, qdot0)
    law = {"Lambda": [21.0, 22.0, 23.0], "K_R": 11.0, "k_f": 9.0, "xi": 0.002, "beta": 8.0}
    g = hybrid_gains(SimpleNamespace(Lambda=[21, 22, 23], K_R=11, k_f=9.0, xi=1, beta=8.0))  # integers become floats
    assert np.array_equal(g.Lambda, law["Lambda"]) and g.K_R == 11.0 and g.k_f == 9.0 and g.beta == 8.0
    assert g.xi == 1.0 and g.Lambda.dtype == g.K_R.dtype == g.xi.dtype == float
    tach = lambda: np.array([0.5, 0.6, 0.7])  # noqa: E731
    for kind, cls in (("full_state", FullStateController), ("backward_difference", BackwardDifferenceController),
                      ("dirty_derivative", DirtyDerivativeController)):
        spec = CONTROLLER_SPECS[kind].model_validate({"type": kind, **law, **({"cutoff_hz": 4.0}
                                                                              if kind == "dirty_derivative" else {})})
        c = make_baseline(spec, a465, a465_constraint, ref, fref, T, qdot0, tachometer=tach)
        assert type(c) is cls and c.T == T and c.robot is a465 and c.constraint is a465_constraint
        assert np.array_equal(c.law.gains.Lambda, law["Lambda"]) and c.law.gains.k_f == 9.0
        c.update(0.0, Q_A, np.array([40.0]))
        expected = {"full_state": tach(), "backward_difference": qdot0, "dirty_derivative": qdot0}[kind]
        np.testing.assert_array_equal(c.velocity_estimate(), expected)
        if kind == "dirty_derivative":
            assert c.estimator.alpha == pytest.approx(math.exp(-2 * math.pi * 4.0 * T), rel=1e-15)
    with pytest.raises(ModelError) as exc:
        make_baseline(CONTROLLER_SPECS["full_state"].model_validate({"type": "full_state"}), a465, a465_constraint,
                      ref, fref, T, qdot0)
    assert str(exc.value) == "full_state needs a tachometer (in simulation: the plant's true velocity)"
    with pytest.raises(ModelError) as exc:
        make_baseline(SimpleNamespace(type="pid"), a465, a465_constraint, ref, fref, T, qdot0)
    assert str(exc.value) == ("unknown baseline controller 'pid'; known: full_state, backward_difference, "
                              "dirty_derivative, impedance, parallel")
