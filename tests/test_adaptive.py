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


def _sample(mode: str, coulomb_on: str = "reference", move: str = "friction"):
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
    if move == "friction":
        p["viscous"][:] = p["viscous"] * np.array([1.5, 0.6, 2.0])
        p["coulomb"][:] = [2.0, -1.0, 1.5]
    else:
        p["inertial"][:] *= 1.15
        p["armature"][:] *= 0.8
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
