"""The adaptive variant's options that change the torque of one sample (forcectl.control.adaptive).

At one sample in contact on the A465 reference, with the parameter estimate θ̂ moved by hand, the
torque of each ``force_component`` and ``coulomb_on`` option is checked against the formula of its
docstring, written here: the learnt friction f = (D̂ − D₀)q̇_r + F̂_c tanh(q̇_c / v_c) added in full or
projected by P = I − J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φH⁻¹ (H from Pinocchio at the sample's q), on top of the paper's
τ of a twin :class:`HybridObserverController` that sees the same sample.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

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
