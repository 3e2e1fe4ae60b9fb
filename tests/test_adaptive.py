"""The adaptive variant's options that change the torque of one sample (forcectl.control.adaptive).

At one sample in contact on the A465 reference, with the parameter estimate θ̂ moved by hand, the
torque of each ``force_component`` and ``coulomb_on`` option is checked against the formula of its
docstring, written here: the learnt friction f = (D̂ − D₀)q̇_r + F̂_c tanh(q̇_c / v_c) added in full or
projected by P = I − J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹ (H from Pinocchio at the sample's q), on top of the paper's
τ of a twin :class:`HybridObserverController` that sees the same sample.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control.adaptive import (
    AdaptationGains,
    AdaptiveHybridObserverController,
    ParameterModel,
    adaptation_gains,
    dead_zone,
    quantisation_dead_zone,
)
from forcectl.errors import ModelError
from forcectl.model.inertia import pseudo_inertia
from forcectl.model.robot import load_robot
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build

T_SAMPLE = 30.0  # mid-path: q̇_d and q̇_r are not zero
LAM = np.array([44.0])


def _sample(mode: str, coulomb_on: str = "reference", move: str = "friction", mu_hat: float = 0.0):
    """(τ of the adaptive law, τ of the paper's law, the adaptive controller) at T_SAMPLE, θ̂ moved by hand."""
    sets = ["timing.t_end=30.05", "controller.type=hybrid_observer_adaptive", f"controller.adaptation.force_component={mode}",
            f"controller.adaptation.coulomb_on={coulomb_on}", "controller.adaptation.gamma_contact=0",
            # θ̂ held where the test puts it (the sample's own adaptation step would move it after τ)
            *(f"controller.adaptation.gamma_{k}=0" for k in ("inertial", "armature", "viscous", "coulomb"))]
    exp = build(load_scenario("a465-paper", sets))
    paper = build(load_scenario("a465-paper", ["timing.t_end=30.05"])).controller
    ctrl = exp.controller
    pm = ctrl.params
    th = pm.theta0.copy()
    p = pm.split(th)
    if move in ("friction", "both"):
        p["viscous"][:] = p["viscous"] * np.array([1.5, 0.6, 2.0])
        p["coulomb"][:] = [2.0, -1.0, 1.5]
    if move in ("inertial", "both"):
        p["inertial"][:] *= 1.15
        p["armature"][:] *= 0.8
    ctrl.mu_hat = mu_hat
    pm.theta = th
    pm.write()
    ctrl.inner.model_changed()
    qd = ctrl.inner.joint_reference(T_SAMPLE)[0]
    q = np.asarray(qd) + np.array([2e-3, -1e-3, 1.5e-3])
    tau = ctrl.update(T_SAMPLE, q, LAM)
    tau_paper = paper.update(T_SAMPLE, q, LAM)
    return tau, tau_paper, ctrl, q


def _learnt_friction(ctrl, qdot_c):
    p = ctrl.params.split()
    qr = ctrl.inner.qdot_r
    return (p["viscous"] - np.asarray(ctrl.inner.robot.damping, float)) * qr + p["coulomb"] * np.tanh(
        qdot_c / ctrl.params.v_c)


def _P(robot, q, J):
    H = pin.crba(robot.model, robot.model.createData(), q)
    H = np.triu(H) + np.triu(H, 1).T
    Hi = np.linalg.inv(H)
    return np.eye(len(q)) - J.T @ np.linalg.solve(J @ Hi @ J.T, J @ Hi), H


def test_kept_adds_the_learnt_friction_in_full():
    tau, tau_paper, ctrl, q = _sample("kept")
    f = _learnt_friction(ctrl, ctrl.inner.qdot_r)
    assert np.abs(f).max() > 0.5 and np.abs(ctrl.inner.qdot_r).max() > 1e-3
    assert np.allclose(tau - tau_paper, f, rtol=1e-9, atol=1e-9)


def test_friction_removed_projects_the_learnt_friction_off_the_constraint():
    """``friction_removed``: τ = τ_paper + P f. P f differs from f along J_φᵀ only, and J_φH⁻¹P f = 0 —
    the friction compensation no longer changes λ (while ``kept`` would)."""
    tau, tau_paper, ctrl, q = _sample("friction_removed")
    f = _learnt_friction(ctrl, ctrl.inner.qdot_r)
    J = np.atleast_2d(ctrl.inner.J_phi)
    P, H = _P(ctrl.inner.robot, q, J)
    d = tau - tau_paper
    assert np.allclose(d, P @ f, rtol=1e-9, atol=1e-9)
    assert np.abs(J @ np.linalg.solve(H, d)).max() < 1e-9 * np.abs(f).max()
    r = f - d
    assert np.linalg.norm(r) > 1e-3 and np.allclose(r, J.T @ np.linalg.lstsq(J.T, r, rcond=None)[0], atol=1e-9)


def test_friction_removed_leaves_the_rigid_body_correction_in_full():
    """With only the inertial parameters moved, ``friction_removed`` gives ``kept``'s τ exactly, and
    ``removed`` (which projects the rigid-body correction too) another one."""
    tau_fr, _, _, _ = _sample("friction_removed", move="inertial")
    tau_kept, _, _, _ = _sample("kept", move="inertial")
    tau_rem, _, _, _ = _sample("removed", move="inertial")
    assert np.array_equal(tau_fr, tau_kept)
    assert np.abs(tau_rem - tau_kept).max() > 1e-6


def test_coulomb_on_desired_takes_the_desired_velocity():
    """``coulomb_on: desired``: the Coulomb column is F̂_c tanh(q̇_d / v_c), the reference's own q̇_d at
    the sample, not q̇_r (which differs from it by the position error)."""
    tau, tau_paper, ctrl, q = _sample("kept", coulomb_on="desired")
    qd_dot = ctrl.inner.joint_reference(T_SAMPLE)[1]
    f = _learnt_friction(ctrl, qd_dot)
    assert np.allclose(tau - tau_paper, f, rtol=1e-9, atol=1e-9)
    assert np.abs(f - _learnt_friction(ctrl, ctrl.inner.qdot_r)).max() > 1e-3


def test_an_unknown_force_component_is_refused():
    from forcectl.errors import ForcectlError

    with pytest.raises(ForcectlError, match="force_component"):
        build(load_scenario("a465-paper", ["controller.type=hybrid_observer_adaptive",
                                           "controller.adaptation.force_component=bogus"]))


# ------------------------------------------------------------------ one step of the adaptation law
def _adaptive(sets):
    exp = build(load_scenario("a465-paper", ["timing.t_end=30.05", "controller.type=hybrid_observer_adaptive",
                                             *sets]))
    return exp.controller


def _spy_step(ctrl):
    # the step is spied on the NumPy path (the reference); the compiled update gives its numbers bit for bit on
    # the A465 (tests/test_compiled_adaptive.py) without calling ParameterModel.step
    ctrl.compiled_update = False
    calls = []
    real = ctrl.params.step

    def step(Y, s_hat, T):
        calls.append((np.array(Y), np.array(s_hat), T))
        return real(Y, s_hat, T)

    ctrl.params.step = step
    return calls


def _contact_column_by_hand(ctrl, q, qdot_r):
    """λ_d J_xᵀ t̂, t̂ = v_t/√(‖v_t‖² + v_ε²), v_t = (I − Gᵀ(GGᵀ)⁻¹G) J_x q̇_r (the gains' docstring)."""
    r = ctrl.inner.robot
    m, d = r.model, r.model.createData()
    Jx = pin.computeFrameJacobian(m, d, q, r.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    pin.framesForwardKinematics(m, d, q)
    x = d.oMf[r.frame_id].translation
    G = np.atleast_2d(ctrl.inner.constraint.surface.gradient(x))
    v = Jx @ qdot_r
    vt = v - G.T @ np.linalg.solve(G @ G.T, G @ v)
    t_hat = vt / np.sqrt(vt @ vt + ctrl.params.gains.contact_velocity ** 2)
    return float(np.sum(ctrl.inner.lambda_d)) * (Jx.T @ t_hat)


@pytest.mark.parametrize("subspace", ["tangential", "full"])
def test_one_adaptation_step_in_contact_is_the_projected_dead_zoned_gradient_law(subspace):
    """In contact: ŝ = q̇_o − q̇_r, its part Qŝ along the surface ("tangential": Q = I − J_φᵀ(J_φJ_φᵀ)⁻¹J_φ;
    "full": ŝ itself), the dead zone D_δ, then θ̂ stepped with the regressor at (q, q̇_r, q̈̂_r, q̇_c) and
    μ̂ ← clip(μ̂ − Tγ_μ y_μᵀD_δ(Qŝ), 0, μ_max); the torque of the sample carries P(μ̂_k y_μ) of the μ̂ before the step."""
    delta = 1e-4
    ctrl = _adaptive([f"controller.adaptation.subspace={subspace}", f"controller.adaptation.dead_zone={delta}",
                      "controller.adaptation.gamma_contact=0.5", "controller.adaptation.contact_max=0.6"])
    paper = build(load_scenario("a465-paper", ["timing.t_end=30.05"])).controller
    calls = _spy_step(ctrl)
    mu0 = 0.3
    ctrl.mu_hat = mu0
    q = np.asarray(ctrl.inner.joint_reference(T_SAMPLE)[0]) + np.array([2e-3, -1e-3, 1.5e-3])
    # P of this sample: with the model θ̂_k of the torque (the step writes θ̂_k+1 into the model after it)
    P, _ = _P(ctrl.inner.robot, q, np.atleast_2d(ctrl.inner.constraint.jacobian(q)))
    tau = ctrl.update(T_SAMPLE, q, LAM)
    tau_paper = paper.update(T_SAMPLE, q, LAM)
    inner = ctrl.inner
    (Y, s_hat, Ts), = calls
    assert Ts == ctrl.T
    s = inner.qdot_o - inner.qdot_r
    J = np.atleast_2d(inner.J_phi)
    if subspace == "tangential":
        s = s - J.T @ np.linalg.solve(J @ J.T, J @ s)
        assert np.abs(J @ s_hat).max() < 1e-12
    ns = np.linalg.norm(s)
    assert ns > 10 * delta
    s = s * (ns - delta) / ns
    assert np.allclose(s_hat, s, rtol=1e-12, atol=1e-15)
    assert np.allclose(Y, ctrl.params.regressor(q, inner.qdot_r, inner.qddot_r_hat, inner.qdot_r), rtol=0, atol=1e-12)
    y = _contact_column_by_hand(ctrl, q, inner.qdot_r)
    assert np.abs(y).max() > 1e-3
    mu1 = float(np.clip(mu0 - ctrl.T * 0.5 * (y @ s), 0.0, 0.6))
    assert mu1 != mu0 and ctrl.mu_hat == pytest.approx(mu1, rel=1e-12, abs=1e-15)
    # the torque: the paper's, the learnt friction (zero: θ̂ = θ₀ at the first sample) and P(μ̂₀ y)
    assert np.allclose(tau - tau_paper, P @ (mu0 * y), rtol=1e-9, atol=1e-9)
    assert np.abs(P @ y - y).max() > 1e-3  # the projection matters here


def test_the_contact_coefficient_stays_in_its_box():
    seen = set()
    # the initial velocity estimate q̇_o(0) sets the sign of ŝ = q̇_o − q̇_r along the sliding direction
    for mu0, v0 in ((m, v) for m in (0.0, 0.3, 0.6) for v in (-3.0, 3.0)):
        ctrl = _adaptive(["controller.adaptation.gamma_contact=1e6", "controller.adaptation.contact_max=0.6",
                          "controller.adaptation.dead_zone=0", f"initial.velocity_estimate={v0}"])
        ctrl.mu_hat = mu0
        q = np.asarray(ctrl.inner.joint_reference(T_SAMPLE)[0]) + np.array([2e-3, -1e-3, 1.5e-3])
        ctrl.update(T_SAMPLE, q, LAM)
        step = -ctrl.T * 1e6 * (_contact_column_by_hand(ctrl, q, ctrl.inner.qdot_r) @ (ctrl.inner.qdot_o - ctrl.inner.qdot_r))
        assert abs(step) > 1.0  # far past the box
        assert ctrl.mu_hat == float(np.clip(mu0 + step, 0.0, 0.6)), (mu0, step)
        seen.add(ctrl.mu_hat)
    assert seen == {0.0, 0.6}


def test_in_free_motion_the_law_adapts_only_when_asked_and_on_the_whole_s_hat():
    """a465-testbed starts in free motion (its approach, m = 0): no step unless in_free_motion, and then
    on ŝ itself (no surface to project on), with μ̂ left alone."""
    for on in (False, True):
        exp = build(load_scenario("a465-testbed", ["timing.t_end=15.2", "controller.type=hybrid_observer_adaptive",
                                                   f"controller.adaptation.in_free_motion={str(on).lower()}",
                                                   "controller.adaptation.dead_zone=0"]))
        ctrl = exp.controller
        calls = _spy_step(ctrl)
        q = exp.plant.q.copy() + np.array([2e-3, -1e-3, 1.5e-3])
        ctrl.update(0.0, q, np.zeros(0))
        assert ctrl.inner.m == 0 and ctrl.mu_hat == 0.0
        if not on:
            assert calls == []
            continue
        (Y, s_hat, _), = calls
        assert np.abs(s_hat).max() > 1e-6
        assert np.allclose(s_hat, ctrl.inner.qdot_o - ctrl.inner.qdot_r, rtol=0, atol=1e-15)
        assert np.allclose(Y, ctrl.params.regressor(q, ctrl.inner.qdot_r, ctrl.inner.qddot_r_hat, ctrl.inner.qdot_r))


def test_removed_and_inertial_removed_project_their_parts_of_the_correction():
    """θ̂ off θ₀ in both its rigid-body and friction parts. With r = τ_inner(θ̂) − τ_paper the rigid-body
    correction and f the learnt friction (both measured here): ``kept`` = τ_paper + r + f,
    ``removed`` = τ_paper + P(r + f), ``inertial_removed`` = τ_paper + P r + f, P from H(θ̂)."""
    tau_k, tau_p, ctrl_k, q = _sample("kept", move="both")
    f = _learnt_friction(ctrl_k, ctrl_k.inner.qdot_r)
    r = tau_k - tau_p - f
    assert np.abs(r).max() > 0.1 and np.abs(f).max() > 0.5
    P, _ = _P(ctrl_k.inner.robot, q, np.atleast_2d(ctrl_k.inner.J_phi))
    tau_r, _, ctrl_r, _ = _sample("removed", move="both")
    assert np.allclose(tau_r, tau_p + P @ (r + f), rtol=1e-9, atol=1e-9)
    tau_i, _, _, _ = _sample("inertial_removed", move="both")
    assert np.allclose(tau_i, tau_p + P @ r + f, rtol=1e-9, atol=1e-9)
    assert np.array_equal(ctrl_r.signals()["tau"], tau_r)


@pytest.mark.parametrize("mode", ["kept", "friction_removed"])
def test_a_frozen_contact_coefficient_still_compensates_at_the_top_of_its_box(mode):
    """γ_μ = 0 and μ̂ = 1 (contact_max, set by hand): μ̂ stays, and its term μ̂ y_μ enters τ — in full with
    ``kept``, projected by P otherwise."""
    tau, tau_p, ctrl, q = _sample(mode, move="none", mu_hat=1.0)
    y = _contact_column_by_hand(ctrl, q, ctrl.inner.qdot_r)
    P, _ = _P(ctrl.inner.robot, q, np.atleast_2d(ctrl.inner.J_phi))
    want = y if mode == "kept" else P @ y
    assert np.allclose(tau - tau_p, want, rtol=1e-9, atol=1e-9) and ctrl.mu_hat == 1.0


def test_the_contact_coefficient_learns_from_zero():
    ctrl = _adaptive(["controller.adaptation.gamma_contact=0.5", "controller.adaptation.dead_zone=0"])
    q = np.asarray(ctrl.inner.joint_reference(T_SAMPLE)[0]) + np.array([2e-3, -1e-3, 1.5e-3])
    ctrl.update(T_SAMPLE, q, LAM)
    s = ctrl.inner.qdot_o - ctrl.inner.qdot_r
    J = np.atleast_2d(ctrl.inner.J_phi)
    s = s - J.T @ np.linalg.solve(J @ J.T, J @ s)
    want = float(np.clip(-ctrl.T * 0.5 * (_contact_column_by_hand(ctrl, q, ctrl.inner.qdot_r) @ s), 0.0, 1.0))
    assert want > 0 and ctrl.mu_hat == pytest.approx(want, rel=1e-12)


def test_coulomb_on_desired_enters_the_regressor_of_the_step():
    ctrl = _adaptive(["controller.adaptation.coulomb_on=desired", "controller.adaptation.dead_zone=0"])
    calls = _spy_step(ctrl)
    q = np.asarray(ctrl.inner.joint_reference(T_SAMPLE)[0]) + np.array([2e-3, -1e-3, 1.5e-3])
    ctrl.update(T_SAMPLE, q, LAM)
    (Y, _, _), = calls
    qd_dot = ctrl.inner.joint_reference(T_SAMPLE)[1]
    inner = ctrl.inner
    assert np.allclose(Y, ctrl.params.regressor(q, inner.qdot_r, inner.qddot_r_hat, qd_dot), rtol=0, atol=1e-12)
    assert not np.allclose(Y, ctrl.params.regressor(q, inner.qdot_r, inner.qddot_r_hat, inner.qdot_r), atol=1e-6)


# ------------------------------------------------------------------ ParameterModel and the gains, by hand

_KINDS = ["m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz"]


def _pj(th10):
    """Pinocchio's own pseudo-inertia matrix of ten dynamic parameters."""
    return pin.Inertia.FromDynamicParameters(np.asarray(th10, float)).toPseudoInertia().toMatrix()


def test_adaptation_gains_maps_every_key_to_its_own_field():
    """Every key of controller.adaptation lands in the AdaptationGains field of its name (distinct values, so
    a swapped or dropped key shows); dead_zone null takes the caller's default, an explicit value wins."""
    vals = {"gamma_inertial": 1.25, "gamma_armature": 0.75, "gamma_viscous": 3.5, "gamma_coulomb": 7.5,
            "coulomb_velocity": 0.03, "inertial_bounds": [0.4, 2.5], "armature_max": 4.5, "viscous_max": 45.0,
            "coulomb_max": 15.0, "subspace": "full", "in_free_motion": True, "coulomb_on": "desired",
            "force_component": "kept", "inertial_gain": "uniform", "gamma_contact": 0.35, "contact_velocity": 2e-3,
            "contact_max": 0.9}
    g = adaptation_gains(SimpleNamespace(dead_zone=None, **vals), default_dead_zone=0.125)
    assert g == AdaptationGains(dead_zone=0.125, **{**vals, "inertial_bounds": (0.4, 2.5)})
    assert isinstance(g.inertial_bounds, tuple) and type(g.dead_zone) is float
    assert adaptation_gains(SimpleNamespace(dead_zone=0.0, **vals), default_dead_zone=0.125).dead_zone == 0.0
    assert adaptation_gains(SimpleNamespace(dead_zone=2.5, **vals)).dead_zone == 2.5
    assert adaptation_gains(SimpleNamespace(dead_zone=None, **vals)).dead_zone == 0.0


def test_quantisation_dead_zone_is_kd_times_half_the_step_norm():
    """δ = k_d‖ρ/2‖₂ evaluated by hand: a scalar step broadcast over n joints, and one step per joint."""
    assert quantisation_dead_zone(150.0, 2e-4, 4) == pytest.approx(150.0 * 1e-4 * 2.0, rel=1e-14)
    assert quantisation_dead_zone(8.0, [6e-4, 8e-4], 2) == pytest.approx(8.0 * 5e-4, rel=1e-14)
    assert type(quantisation_dead_zone(1.0, 1.0, 1)) is float


def test_dead_zone_at_the_origin_and_on_its_boundary():
    """D_0(0) = 0 (no 0/0), D_δ(s) = 0 with ‖s‖ = δ exactly, and D_δ(s) = s(‖s‖ − δ)/‖s‖ by hand just outside."""
    assert np.array_equal(dead_zone(np.zeros(3), 0.0), np.zeros(3))
    s = np.array([3.0, 4.0])
    assert np.array_equal(dead_zone(s, 5.0), np.zeros(2))
    assert np.allclose(dead_zone(s, 1.0), s * 0.8, rtol=1e-15, atol=0)
    assert np.array_equal(dead_zone(s, 0.0), s)


def _pm(**kw):
    return ParameterModel(load_robot("a465_3dof"), AdaptationGains(**kw))


@pytest.mark.parametrize("kw, message", [
    ({"inertial_bounds": (0.0, 2.0)}, "inertial_bounds must satisfy 0 < r_lo < 1 < r_hi, got (0.0, 2.0)"),
    ({"inertial_bounds": (1.0, 2.0)}, "inertial_bounds must satisfy 0 < r_lo < 1 < r_hi, got (1.0, 2.0)"),
    ({"inertial_bounds": (0.5, 1.0)}, "inertial_bounds must satisfy 0 < r_lo < 1 < r_hi, got (0.5, 1.0)"),
    ({"armature_max": -1e-3}, "armature_max, viscous_max and coulomb_max must be >= 0"),
    ({"viscous_max": np.array([1.0, -1.0, 1.0])}, "armature_max, viscous_max and coulomb_max must be >= 0"),
    ({"coulomb_max": -2.0}, "armature_max, viscous_max and coulomb_max must be >= 0"),
    ({"coulomb_velocity": 0.0}, "coulomb_velocity must be > 0, got 0.0"),
    ({"dead_zone": -0.5}, "dead_zone must be >= 0, got -0.5"),
    ({"dead_zone": float("inf")}, "dead_zone must be >= 0, got inf"),
    ({"force_component": "bogus"}, ("force_component must be removed, friction_removed, inertial_removed or kept, "
                                     "got 'bogus'")),
    ({"gamma_contact": -0.5}, "gamma_contact must be >= 0, got -0.5"),
    ({"gamma_contact": float("nan")}, "gamma_contact must be >= 0, got nan"),
    ({"contact_max": -1.0}, "contact_max must be >= 0, got -1.0"),
    ({"contact_max": float("inf")}, "contact_max must be >= 0, got inf"),
    ({"contact_velocity": 0.0}, "contact_velocity must be > 0, got 0.0"),
    ({"contact_velocity": float("inf")}, "contact_velocity must be > 0, got inf"),
    ({"inertial_gain": "bogus"}, "inertial_gain must be relative or uniform, got 'bogus'"),
])
def test_every_parameter_model_error_message_whole(kw, message):
    with pytest.raises(ModelError) as e:
        _pm(**kw)
    assert str(e.value) == message


def test_parameter_model_limits_that_are_accepted():
    """The edges of each rule that are allowed: zero boxes, no dead zone, no contact term, r_lo and r_hi near 1."""
    pm = _pm(armature_max=0.0, viscous_max=0.0, coulomb_max=0.0, dead_zone=0.0, gamma_contact=0.0, contact_max=0.0,
             inertial_bounds=(0.999, 1.001))
    assert np.array_equal(pm.joint_max, np.zeros((3, 3)))


def test_initial_coulomb_and_inconsistent_bodies_are_refused_with_the_value():
    robot = load_robot("a465_3dof")
    for bad in ([1.0, -0.5, 0.0], [1.0, float("nan"), 0.0]):
        with pytest.raises(ModelError) as e:
            ParameterModel(robot, AdaptationGains(), np.array(bad))
        assert str(e.value) == f"the initial Coulomb estimate must be finite and >= 0 (got {bad})"
    with pytest.raises(ModelError) as e:  # integers are read as floats (and a scalar broadcasts)
        ParameterModel(robot, AdaptationGains(), [1, -1, 0])
    assert str(e.value) == "the initial Coulomb estimate must be finite and >= 0 (got [1.0, -1.0, 0.0])"
    with pytest.raises(ModelError) as e:
        ParameterModel(robot, AdaptationGains(), float("inf"))
    assert str(e.value) == "the initial Coulomb estimate must be finite and >= 0 (got [inf, inf, inf])"
    ParameterModel(robot, AdaptationGains(), np.zeros(3))  # zero is allowed
    r = robot.copy()
    name = r.model.names[2]
    Y = r.model.inertias[2]
    # a rotational inertia that breaks the triangle inequality (I_zz > I_xx + I_yy about the c.o.m.)
    r.model.inertias[2] = pin.Inertia(Y.mass, Y.lever, np.diag([0.01, 0.01, 0.5]))
    lam = np.linalg.eigvalsh(_pj(r.model.inertias[2].toDynamicParameters()))[0]
    assert lam < 0
    with pytest.raises(ModelError) as e:
        ParameterModel(r, AdaptationGains())
    assert str(e.value) == (f"body {name!r} of the controller's model is not physically consistent "
                            f"(pseudo-inertia eigenvalue {lam:.3g} <= 0)")
    r = robot.copy()
    r.model.inertias[3] = pin.Inertia.Zero()  # a massless body: J = 0, the eigenvalue 0 itself is refused
    with pytest.raises(ModelError) as e:
        ParameterModel(r, AdaptationGains())
    assert str(e.value) == (f"body {r.model.names[3]!r} of the controller's model is not physically consistent "
                            f"(pseudo-inertia eigenvalue 0 <= 0)")


def test_theta0_names_split_and_true_parameters_by_hand():
    """θ₀ = (ten Pinocchio parameters per body, armature, viscous, Coulomb), its names in that order, split
    back into the four parts; true_parameters carries the robot's own Coulomb friction."""
    robot = load_robot("a465_3dof")
    m = robot.model
    pm = ParameterModel(robot, AdaptationGains(), 1.5)
    inert = [m.inertias[i].toDynamicParameters() for i in (1, 2, 3)]
    expect = np.concatenate([*inert, m.armature, robot.damping, [1.5, 1.5, 1.5]])
    assert np.array_equal(pm.theta0, expect) and np.array_equal(pm.theta, expect)
    assert pm.theta is not pm.theta0
    assert pm.names == [f"{k}_{i}" for i in (1, 2, 3) for k in _KINDS] + [
        f"{k}_{i}" for k in ("armature", "viscous", "coulomb") for i in (1, 2, 3)]
    th = np.arange(39.0)
    p = pm.split(th)
    assert sorted(p) == ["armature", "coulomb", "inertial", "viscous"]
    assert np.array_equal(p["inertial"], th[:30].reshape(3, 10))
    assert np.array_equal(p["armature"], th[30:33]) and np.array_equal(p["viscous"], th[33:36])
    assert np.array_equal(p["coulomb"], th[36:39])
    assert np.array_equal(pm.split()["coulomb"], [1.5, 1.5, 1.5])
    assert pm.n_rigid == 33
    r = robot.copy()
    r.coulomb_friction = np.array([0.3, 0.2, 0.1])
    assert np.array_equal(ParameterModel.true_parameters(r), np.concatenate([*inert, m.armature, r.damping,
                                                                             [0.3, 0.2, 0.1]]))


@pytest.mark.parametrize("mode", ["relative", "uniform"])
def test_gain_blocks_and_eigenvalue_bounds_by_hand(mode):
    """Γ_i = γ s_i (PᵀP)⁻¹ with P the linear map θ ↦ vec J(θ) (built here column by column from Pinocchio's
    pseudo-inertia), s_i = λ_max(J₀,i)/max_j λ_max(J₀,j) or 1; bounds r_lo λ_min(J₀,i), r_hi λ_max(J₀,i)."""
    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains(gamma_inertial=3.0, inertial_gain=mode, inertial_bounds=(0.4, 2.5),
                                               armature_max=[1.0, 2.0, 3.0], viscous_max=4.0, coulomb_max=5.0))
    # P by columns: J(θ) is linear, J(e_k) = J(θ + e_k) − J(θ) at a consistent θ
    th = robot.model.inertias[1].toDynamicParameters()
    P = np.stack([(_pj(th + e) - _pj(th)).reshape(16) for e in np.eye(10)], axis=1)
    ev = np.array([np.linalg.eigvalsh(_pj(robot.model.inertias[i].toDynamicParameters())) for i in (1, 2, 3)])
    s = ev[:, -1] / ev[:, -1].max() if mode == "relative" else np.ones(3)
    if mode == "relative":
        assert s.min() < 0.9  # the bodies differ in size
    for i in range(3):
        assert np.allclose(pm._G_inertial[i], 3.0 * s[i] * np.linalg.inv(P.T @ P), rtol=1e-9, atol=1e-12)
    assert np.allclose(pm.eig_lo, 0.4 * ev[:, 0], rtol=1e-12) and np.allclose(pm.eig_hi, 2.5 * ev[:, -1], rtol=1e-12)
    assert np.array_equal(pm._G_joint, [0.5, 20.0, 100.0])
    assert np.array_equal(pm.joint_max, [[1.0, 4.0, 5.0], [2.0, 4.0, 5.0], [3.0, 4.0, 5.0]])
    assert pm.v_c == 0.05


def test_one_step_is_the_gradient_law_by_hand(rng):
    """Well inside the bounds θ ← θ − TΓYᵀŝ with Γ = blockdiag(Γ_i, γ_a, γ_v, γ_c) assembled here; it returns
    True; with every model gain 0 nothing moves and it returns False."""
    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains(gamma_inertial=1e-3, gamma_armature=1e-3, gamma_viscous=2e-3,
                                               gamma_coulomb=3e-3, inertial_gain="uniform"))
    pm.theta = pm.theta0 + np.r_[np.zeros(30), 0.01, 0.02, 0.03, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    q = np.array([0.2, 0.5, 0.9])
    Y = pm.regressor(q, rng.normal(size=3), rng.normal(size=3))
    s = rng.normal(size=3) * 0.1
    G = np.zeros((39, 39))
    for i in range(3):
        G[10 * i:10 * i + 10, 10 * i:10 * i + 10] = pm._G_inertial[i]
    G[30:39, 30:39] = np.diag(np.repeat([1e-3, 2e-3, 3e-3], 3))
    expect = pm.theta - 0.01 * G @ (Y.T @ s)
    assert pm.project(expect) is not expect and np.array_equal(pm.project(expect), expect)  # inside: Π = identity
    assert pm.step(Y, s, 0.01) is True
    assert np.allclose(pm.theta, expect, rtol=1e-13, atol=1e-15)
    assert np.abs(pm.theta - expect).max() < 1e-3 * np.abs(expect - pm.theta0 - np.r_[np.zeros(30), 0.01, 0.02,
                                                                                        0.03, 0.1, 0.2, 0.3,
                                                                                        0.4, 0.5, 0.6]).max()
    frozen = ParameterModel(robot, AdaptationGains(gamma_inertial=0, gamma_armature=0, gamma_viscous=0,
                                                   gamma_coulomb=0))
    assert frozen.step(Y, s, 0.01) is False and np.array_equal(frozen.theta, frozen.theta0)
    only_coulomb = ParameterModel(robot, AdaptationGains(gamma_inertial=0, gamma_armature=0, gamma_viscous=0,
                                                         gamma_coulomb=1.0))
    assert only_coulomb.step(Y, np.abs(s), 0.01) is True
    assert np.array_equal(only_coulomb.theta[:36], only_coulomb.theta0[:36])


def test_projection_is_the_gamma_metric_nearest_point_by_scipy(rng):
    """Π(θ) of a body pushed outside its eigenvalue bounds against an independent constrained minimisation
    (SLSQP) of (x − θ)ᵀΓ_i⁻¹(x − θ) subject to r_lo λ_min(J₀) ≤ eig J(x) ≤ r_hi λ_max(J₀); the projected
    J's eigenvalues are its own clipped into the bounds; the friction boxes are clipped per joint."""
    from scipy.optimize import minimize

    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains(inertial_bounds=(0.5, 2.0), armature_max=[1.0, 2.0, 3.0],
                                               viscous_max=[4.0, 5.0, 6.0], coulomb_max=[7.0, 8.0, 9.0]))
    lo, hi = pm.eig_lo[1], pm.eig_hi[1]
    Ginv = np.linalg.inv(pm._G_inertial[1])
    th0 = pm.theta0[10:20]
    for scale in (3.0, 0.2):
        b = th0 * scale + 0.02 * np.abs(th0).max() * rng.normal(size=10)
        theta = pm.theta0.copy()
        theta[10:20] = b
        w_in = np.linalg.eigvalsh(_pj(b))
        assert w_in.min() < lo or w_in.max() > hi  # outside
        proj = pm.project(theta)
        assert np.array_equal(proj[:10], pm.theta0[:10]) and np.array_equal(proj[20:30], pm.theta0[20:30])
        p1 = proj[10:20]
        assert np.allclose(np.linalg.eigvalsh(_pj(p1)), np.clip(w_in, lo, hi), rtol=1e-9, atol=1e-12 * hi)
        sc = np.abs(th0).max()  # x = y·sc: the minimisation on numbers of order 1
        cons = [{"type": "ineq", "fun": lambda y, sc=sc: (np.linalg.eigvalsh(_pj(y * sc)) - lo) / hi},
                {"type": "ineq", "fun": lambda y, sc=sc: 1.0 - np.linalg.eigvalsh(_pj(y * sc)) / hi}]
        res = minimize(lambda y, sc=sc, b=b: (y * sc - b) @ Ginv @ (y * sc - b) / sc ** 2, th0 / sc, constraints=cons,
                       method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        d_proj = (p1 - b) @ Ginv @ (p1 - b)
        d_min = (res.x * sc - b) @ Ginv @ (res.x * sc - b)
        assert d_proj <= d_min * (1 + 1e-6) + 1e-12
        assert np.allclose(res.x * sc, p1, rtol=0, atol=1e-4 * sc)
    joint = np.array([-1.0, 0.5, 9.0, 4.5, -0.1, 7.0, 8.0, 0.0, 10.0])  # armature, viscous, Coulomb per joint
    theta = pm.theta0.copy()
    theta[30:] = joint
    assert np.array_equal(pm.project(theta)[30:], [0.0, 0.5, 3.0, 4.0, 0.0, 6.0, 7.0, 0.0, 9.0])
    inside = _pm()
    assert np.array_equal(inside.project(inside.theta0), inside.theta0)


def test_within_bounds_at_and_just_past_each_limit():
    """Eigenvalues scaled to sit at r_hi λ_max·(1 ± 2 tol) and r_lo λ_min·(1 ± 2 tol), boxes at −tol/2, −2tol,
    max(1 + tol/2), max(1 + 2tol): in, out, in, out; θ defaults to the current estimate."""
    robot = load_robot("a465_3dof")
    tol = 1e-6
    pm = ParameterModel(robot, AdaptationGains(inertial_bounds=(0.5, 2.0), coulomb_max=[7.0, 8.0, 9.0]))
    assert pm.within_bounds() and pm.within_bounds(pm.theta0, tol)
    th0 = pm.theta0[:10]
    w = np.linalg.eigvalsh(_pj(th0))
    # scale J₀ of body 1 so that its largest eigenvalue is r_hi λ_max (1 ± 2 tol): J scales with θ
    for f, ok in ((1 - 2 * tol, True), (1 + 2 * tol, False)):
        th = pm.theta0.copy()
        th[:10] = th0 * (pm.eig_hi[0] / w[-1]) * f
        assert pm.within_bounds(th, tol) is ok
    for f, ok in ((1 + 2 * tol, True), (1 - 2 * tol, False)):
        th = pm.theta0.copy()
        th[:10] = th0 * (pm.eig_lo[0] / w[0]) * f
        assert pm.within_bounds(th, tol) is ok
    for j, v, ok in ((30, -tol / 2, True), (30, -2 * tol, False), (38, 9.0 * (1 + tol / 2), True),
                     (38, 9.0 * (1 + 2 * tol), False), (36, 7.0 * (1 + 2 * tol), False), (34, 50.0, True),
                     (34, 50.0 * (1 + 2 * tol), False), (32, 5.0 * (1 + 2 * tol), False)):
        th = pm.theta0.copy()
        th[j] = v
        assert pm.within_bounds(th, tol) is ok, (j, v)
    pm.theta = pm.theta0.copy()
    pm.theta[36] = 7.1
    assert pm.within_bounds() is False and pm.within_bounds(pm.theta0) is True


def test_write_puts_every_body_and_the_armature_into_the_model(rng):
    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains())
    pm.theta = pm.theta0 * rng.uniform(0.8, 1.2, 39)
    pm.write()
    for i in (1, 2, 3):
        assert np.allclose(robot.model.inertias[i].toDynamicParameters(), pm.theta[10 * (i - 1):10 * i], rtol=1e-12)
    assert np.array_equal(robot.model.armature, pm.theta[30:33])


def test_the_adaptive_controllers_state_names_and_signals():
    """θ̂ and its names are the parameter model's; before any sample τ = 0, μ̂ = 0 and D₀ the model's damping;
    after one, signals()["tau"] is the torque update returned (the learnt friction included)."""
    ctrl = _adaptive(["controller.adaptation.gamma_contact=0"])
    assert isinstance(ctrl, AdaptiveHybridObserverController)
    assert ctrl.theta is ctrl.params.theta and ctrl.parameter_names == ctrl.params.names
    assert len(ctrl.parameter_names) == 39 and ctrl.parameter_names[0] == "m_1"
    assert np.array_equal(ctrl.tau, np.zeros(3)) and ctrl.mu_hat == 0.0
    assert np.array_equal(ctrl._D0, ctrl.inner.robot.damping)
    assert ctrl.params.robot is ctrl.inner.robot
    ctrl.compiled_update = False
    p = ctrl.params.split()
    p["coulomb"][:] = [1.0, 2.0, 3.0]
    q = np.asarray(ctrl.inner.joint_reference(T_SAMPLE)[0])
    tau = ctrl.update(T_SAMPLE, q, LAM)
    assert ctrl.signals()["tau"] is ctrl.tau and np.array_equal(tau, ctrl.tau)
    assert not np.array_equal(ctrl.signals()["tau"], ctrl.inner.tau)


def test_within_bounds_holds_exactly_on_the_bounds_with_no_tolerance():
    """tol = 0: a body scaled by r_lo = ½ or r_hi = 2 (exact in floating point, J is linear in θ) has its
    extreme eigenvalue exactly on r_lo λ_min(J₀) or r_hi λ_max(J₀) and is inside; so are boxes at 0 and at max."""
    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains(inertial_bounds=(0.5, 2.0), coulomb_max=[7.0, 8.0, 9.0]))
    for f, idx, bound in ((0.5, 0, pm.eig_lo[0]), (2.0, -1, pm.eig_hi[0])):
        th = pm.theta0.copy()
        th[:10] *= f
        assert np.linalg.eigvalsh(_pj(th[:10]))[idx] == pytest.approx(bound, rel=1e-15)
        assert np.linalg.eigvalsh(pseudo_inertia(th[:10]))[idx] == bound  # exactly on it
        assert pm.within_bounds(th, 0.0) is True
    th = pm.theta0.copy()
    th[30:] = [0.0, 0.0, 0.0, 50.0, 50.0, 50.0, 7.0, 8.0, 9.0]
    assert pm.within_bounds(th, 0.0) is True
    th[36] = np.nextafter(7.0, 8.0)
    assert pm.within_bounds(th, 0.0) is False
    th[36] = 7.0
    th[31] = -1e-300
    assert pm.within_bounds(th, 0.0) is False


def test_contact_column_on_a_sphere_uses_the_gradient_at_the_tool():
    """On a sphere (a gradient that changes with x): λ J_xᵀ t̂ with v_t the part of J_x q̇_r tangent to the sphere
    at the tool's position x (G = ∇φ(x) = 2(x − c)ᵀ, by hand), t̂ = v_t/√(‖v_t‖² + v_ε²)."""
    from forcectl.task.surfaces import Sphere

    robot = load_robot("a465_3dof")
    pm = ParameterModel(robot, AdaptationGains(contact_velocity=2e-3))
    q, qr = np.array([0.1, 0.6, 0.9]), np.array([0.3, -0.2, 0.5])
    x = robot.contact_point(q)
    c = x + np.array([0.05, 0.08, 0.0])
    sphere = Sphere(c, float(np.linalg.norm(x - c)))
    m, d = robot.model, robot.model.createData()
    Jx = pin.computeFrameJacobian(m, d, q, robot.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    n = (x - c) / np.linalg.norm(x - c)
    v = Jx @ qr
    vt = v - n * (n @ v)
    expect = 7.0 * Jx.T @ (vt / np.sqrt(vt @ vt + 4e-6))
    col = pm.contact_column(q, qr, sphere, robot.frame_id, 7.0)
    assert np.allclose(col, expect, rtol=1e-12, atol=1e-13)
    assert abs(n @ v) > 1e-2  # the normal part removed is not small


def test_the_initial_coulomb_estimate_reaches_the_parameter_model():
    """coulomb0 given to the controller is θ̂(0)'s Coulomb levels (the rest of θ̂(0) the inner model's)."""
    inner = _adaptive([]).inner
    ctrl = AdaptiveHybridObserverController(inner, AdaptationGains(), np.array([0.5, 0.25, 0.125]))
    assert np.array_equal(ctrl.params.split(ctrl.params.theta0)["coulomb"], [0.5, 0.25, 0.125])
    assert np.array_equal(ctrl.theta[36:], [0.5, 0.25, 0.125])
    fresh = AdaptiveHybridObserverController(inner, AdaptationGains())
    assert np.array_equal(fresh.theta[36:], np.zeros(3))
    # μ̂(0) = 0 and τ = 0 before the first sample (build() sets μ̂(0) from the scenario; this is the object's own)
    assert type(fresh.mu_hat) is float and fresh.mu_hat == 0.0
    assert np.array_equal(fresh.tau, np.zeros(3))


def test_the_compiled_update_is_chosen_only_with_kernels_on_and_a_packed_chain(monkeypatch):
    """compiled_update is True exactly when the kernels can run and the inner law has a packed chain; else the
    NumPy path (False) — whatever FORCECTL_COMPILED says for this test run."""
    from forcectl import kernels

    inner = _adaptive([]).inner
    for on in (True, False):
        monkeypatch.setattr(kernels, "available", lambda on=on: on)
        for chain in (np.zeros(4), None):
            monkeypatch.setattr(inner, "_kC", chain)
            got = AdaptiveHybridObserverController(inner, AdaptationGains()).compiled_update
            assert got is (on and chain is not None), (on, chain)
    # an inner law without a packed chain at all (a controller that never had a kernel): the NumPy path
    monkeypatch.setattr(kernels, "available", lambda: True)
    monkeypatch.delattr(inner, "_kC")
    assert AdaptiveHybridObserverController(inner, AdaptationGains()).compiled_update is False


def test_a_joint_that_is_not_one_dof_is_refused_whole():
    """One 1-DOF joint per body is needed: a ball joint (nq = 4 ≠ n = 1 with one body), and a model whose n does
    not count its bodies (3 bodies, n = 2), are refused with the rule."""
    ball = pin.Model()
    j = ball.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    ball.appendBodyToJoint(j, pin.Inertia.FromBox(1.0, 0.1, 0.2, 0.3), pin.SE3.Identity())
    three = load_robot("a465_3dof")
    for robot in (SimpleNamespace(model=ball, n=1, damping=np.zeros(1)),
                  SimpleNamespace(model=three.model, n=2, damping=np.zeros(2))):
        with pytest.raises(ModelError) as e:
            ParameterModel(robot, AdaptationGains())
        assert str(e.value) == "the adaptive controller needs one 1-DOF joint per body (nq = nv = n)"
