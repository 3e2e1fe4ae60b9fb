"""The baseline controllers: velocity estimators, the shared hybrid law, convergence on the reference."""
from __future__ import annotations

import inspect
import math

import numpy as np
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
