"""Extensions beyond the paper: the adaptive variant (control/adaptive.py) and the estimated force
(control/force_estimation.py). Each formula is checked against something independent of it."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control.adaptive import (AdaptationGains, AdaptiveHybridObserverController, ParameterModel,
                                       from_pseudo_inertia, pseudo_inertia)
from forcectl import kernels as compiled
from forcectl.control.force_estimation import MomentumForceObserver
from forcectl.errors import ModelError
from forcectl.sim.experiment import build
from forcectl.results.result import compute_metrics
from forcectl.scenario import load_scenario

from conftest import random_config


def _random_consistent_inertia(rng: np.random.Generator) -> pin.Inertia:
    """A random physically consistent body: positive mass, a box's inertia (triangle inequalities hold)."""
    dims = rng.uniform(0.05, 0.5, 3)
    Y = pin.Inertia.FromBox(float(rng.uniform(0.5, 8.0)), *map(float, dims))
    R = pin.exp3(rng.normal(size=3))
    return pin.Inertia(Y.mass, rng.normal(scale=0.2, size=3), R @ np.asarray(Y.inertia) @ R.T)


# ---------------------------------------------------------------- regressor and parametrisation
def test_regressor_reproduces_pinocchio_inverse_dynamics(a465, rng):
    """Y(q, v, a)θ = RNEA(q, v, a) + D v + F_c tanh(v / v_c) on random bodies, to machine precision."""
    robot = a465.copy()
    m = robot.model
    for i in range(1, m.njoints):
        m.inertias[i] = _random_consistent_inertia(rng)
    m.armature[:] = rng.uniform(0.05, 0.5, robot.n)
    robot.damping = rng.uniform(0.5, 5.0, robot.n)
    robot.coulomb_friction = rng.uniform(0.5, 3.0, robot.n)
    pm = ParameterModel(robot, AdaptationGains(coulomb_velocity=0.02))
    theta = ParameterModel.true_parameters(robot)
    for _ in range(10):
        q = random_config(robot, rng)
        v, a = rng.normal(size=robot.n), rng.normal(size=robot.n) * 3
        tau_ref = (pin.rnea(m, m.createData(), q, v, a) + robot.damping * v
                   + robot.coulomb_friction * np.tanh(v / 0.02))
        tau = pm.regressor(q, v, a) @ theta
        assert np.allclose(tau, tau_ref, rtol=0, atol=1e-10 * (1 + np.abs(tau_ref).max()))


def test_pseudo_inertia_is_pinocchios_and_inverts(rng):
    """J(θ) equals Pinocchio's own pseudo-inertia matrix; from_pseudo_inertia inverts it."""
    for _ in range(5):
        Y = _random_consistent_inertia(rng)
        th = Y.toDynamicParameters()
        J = pseudo_inertia(th)
        assert np.allclose(J, Y.toPseudoInertia().toMatrix(), atol=1e-12)
        assert np.allclose(from_pseudo_inertia(J), th, atol=1e-12)
        assert np.linalg.eigvalsh(J).min() > 0  # a physical body


def test_write_sets_the_model_so_rnea_equals_Y_theta(a465, rng):
    """After θ is written into the model, the model's RNEA + D v is the regressor's Yθ (H, C, g follow θ)."""
    robot = a465.copy()
    pm = ParameterModel(robot, AdaptationGains(gamma_inertial=1.0))
    p = pm.split()
    p["inertial"][:] = np.stack([_random_consistent_inertia(rng).toDynamicParameters() for _ in range(robot.n)])
    p["armature"][:] = [0.2, 0.4, 0.1]
    pm.write()
    q, v, a = random_config(robot, rng), rng.normal(size=3), rng.normal(size=3)
    lhs = pin.rnea(robot.model, robot.model.createData(), q, v, a) + pm.friction_torque(v)
    assert np.allclose(lhs, pm.regressor(q, v, a) @ pm.theta, atol=1e-10)


def test_force_free_correction_leaves_the_motion_and_removes_its_force(a465, rng):
    """On the rigid plant's constrained dynamics (its own KKT solve, independent of the projector): a
    torque Δτ projected by ParameterModel.force_free gives the same q̈ as Δτ itself and the λ of no
    Δτ at all — the learnt correction acts on the motion only — on a plane and on a sphere."""
    from forcectl.plants.rigid import RigidContactPlant
    from forcectl.task.surfaces import Constraint, Plane, Sphere

    robot = a465.copy()
    pm = ParameterModel(robot, AdaptationGains())
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = robot.contact_point(q0)
    for surf in (Plane([-1.0, 0.0, 0.0], x0), Sphere(x0 + [0.1, 0.0, 0.0], 0.1)):
        con = Constraint(robot, surf)
        plant = RigidContactPlant(robot, con, q0, compiled=False)
        for _ in range(5):
            q, v = q0 + 0.05 * rng.standard_normal(3), rng.standard_normal(3)
            tau, dtau = 5 * rng.standard_normal(3), 3 * rng.standard_normal(3)
            P_dtau = pm.force_free(q, con.jacobian(q), dtau)
            a_full = plant._accel(q, v, tau + dtau).copy()
            a_proj = plant._accel(q, v, tau + P_dtau).copy()
            lam_proj = float(plant._d.lambda_c[0])
            plant._accel(q, v, tau)
            lam_none = float(plant._d.lambda_c[0])
            assert np.allclose(a_proj, a_full, rtol=0, atol=1e-11 * np.abs(a_full).max())
            assert lam_proj == pytest.approx(lam_none, rel=1e-11, abs=1e-11)
            assert np.abs(P_dtau - dtau).max() > 1e-3  # something was removed


def test_schema_defaults_are_the_objects_defaults():
    """controller.adaptation with every key omitted builds exactly AdaptationGains()."""
    from forcectl.control.adaptive import adaptation_gains
    from forcectl.scenario import AdaptationSpec

    assert adaptation_gains(AdaptationSpec()) == AdaptationGains()


# ---------------------------------------------------------------- projection
def test_projection_keeps_estimates_in_bounds_under_noise(a465, rng):
    """Large noisy gradient steps: every estimate stays physically consistent and inside its bounds."""
    robot = a465.copy()
    gains = AdaptationGains(gamma_inertial=50.0, gamma_armature=5.0, gamma_viscous=50.0, gamma_coulomb=50.0,
                            inertial_bounds=(0.2, 3.0), coulomb_max=5.0)
    pm = ParameterModel(robot, gains)
    for _ in range(300):
        q = random_config(robot, rng)
        Y = pm.regressor(q, rng.normal(size=3) * 2, rng.normal(size=3) * 20)
        pm.step(Y, rng.normal(size=3) * 5.0, 0.007)
        assert pm.within_bounds()
        p = pm.split()
        assert np.all(p["inertial"][:, 0] > 0)  # masses
        for th in p["inertial"]:  # rotational inertia about the centre of mass positive definite
            Y_i = pin.Inertia.FromDynamicParameters(th)
            assert np.linalg.eigvalsh(np.asarray(Y_i.inertia)).min() > 0
        assert np.all(p["coulomb"] <= 5.0 + 1e-12) and np.all(p["viscous"] >= 0)


def test_projection_is_the_nearest_point_in_the_gamma_metric(a465, rng):
    """Π(θ) is no farther from θ, in the Γ⁻¹ norm, than any feasible point (the property the Lyapunov
    argument needs), and projecting twice changes nothing."""
    robot = a465.copy()
    gains = AdaptationGains(gamma_inertial=1.0, inertial_bounds=(0.5, 2.0))
    pm = ParameterModel(robot, gains)
    Ginv = np.linalg.inv(pm._G_inertial[0])
    th0 = pm.split(pm.theta0)["inertial"][1]

    def dist(a, b):
        d = a - b
        return float(d @ Ginv @ d)

    for _ in range(20):
        outside = th0 + rng.normal(scale=2.0, size=10)
        theta = pm.theta0.copy()
        theta[10:20] = outside
        proj = pm.project(theta)
        p1 = proj[10:20]
        assert np.allclose(pm.project(proj), proj, atol=1e-12)
        for _ in range(50):  # random feasible points: scaled nominal bodies mixed convexly
            w = rng.uniform(0.55, 1.9)
            feasible = w * th0
            assert dist(outside, p1) <= dist(outside, feasible) + 1e-9


# ---------------------------------------------------------------- closed loop
def _short(name: str, overrides: list[str]):
    sc = load_scenario(name, overrides)
    exp = build(sc)
    res = exp.simulate()
    res.metrics = compute_metrics(res, v_tolerance=sc.metrics.v_tolerance)
    return exp, res


def test_adaptation_off_with_true_parameters_is_the_papers_controller():
    """Γ = 0 and θ̂(0) = the controller's model: τ equal to the paper's at every sample, bit for bit."""
    base = ["timing.t_end=17"]
    paper = build(load_scenario("a465-paper", base)).simulate()
    off = ["controller.type=hybrid_observer_adaptive", "controller.adaptation.gamma_inertial=0",
           "controller.adaptation.gamma_armature=0", "controller.adaptation.gamma_viscous=0",
           "controller.adaptation.gamma_coulomb=0", "controller.adaptation.gamma_contact=0"]
    exp, adaptive = _short("a465-paper", base + off)
    assert isinstance(exp.controller, AdaptiveHybridObserverController)
    assert np.array_equal(paper["tau"], adaptive["tau"])
    assert np.array_equal(paper["q"], adaptive["q"])


@pytest.mark.skipif(not compiled.available(), reason="numba not installed (only the Pinocchio path runs)")
def test_compiled_adaptive_equals_the_pinocchio_path():
    """Adaptation on, θ̂ written into the model at every sample: with the compiled inner law (its copy of
    the inertias refreshed by ``model_changed``) τ, q and θ̂ equal the Pinocchio path's within 1e-9 of
    their scale over a closed-loop run on the test bed's model error. Without the refresh the compiled
    law would keep the initial inertias and τ would differ by the whole adaptation."""
    over = ["timing.t_end=18", "controller.type=hybrid_observer_adaptive", "plant.coulomb=true",
            "model_error.plant.mass=1.15", "model_error.plant.inertia=1.15", "model_error.plant.armature=0.8",
            "model_error.plant.damping=1.5"]
    # at the previous defaults (P on all of Δτ, no μ̂): the defaults' friction applied in full with the faster
    # Coulomb gain makes the loop amplify round-off faster (λ 1.3e-9 of its scale apart after 18 s, measured),
    # which is a property of the loop, not of the refresh this test checks
    over += ["controller.adaptation.force_component=removed", "controller.adaptation.gamma_contact=0",
             "controller.adaptation.inertial_gain=uniform", "controller.adaptation.gamma_inertial=5",
             "controller.adaptation.gamma_coulomb=40"]
    runs = {}
    for flag in (True, False):
        exp = build(load_scenario("a465-paper", over))
        exp.controller.inner.compiled = flag
        thetas = []
        update = exp.controller.update

        def record(t, q, f, update=update, ctrl=exp.controller, thetas=thetas):
            tau = update(t, q, f)
            thetas.append(ctrl.theta.copy())
            return tau

        exp.controller.update = record
        runs[flag] = (exp.simulate(), np.array(thetas), exp.controller)
    (rc, thc, cc), (rp, thp, cp) = runs[True], runs[False]
    assert cc.inner.compiled and not cp.inner.compiled
    q_last = rc["q_meas"][-1]  # the compiled law's J_φ (read back from its workspace) at the last sample
    assert np.allclose(cc.inner.J_phi, cc.inner.constraint.jacobian(q_last), rtol=0, atol=1e-12)
    moved = np.abs(thc[-1] - thc[0]).max()
    assert moved > 1e-3  # the estimate did move: the refresh is exercised
    for key in ("tau", "q", "lambda"):
        a, b = rc[key], rp[key]
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), (key, np.abs(a - b).max())
    assert np.abs(thc - thp).max() <= 1e-9 * np.abs(thp).max()


# the test bed (model error, Coulomb friction, quantised encoders, noisy force sensor, compliant wall with
# friction) on a shorter timeline: approach in 4 s, a 14 s circle from t_i = 6 s
SHORT_TESTBED = ["reference.t_i=6", "reference.t_f=20", "approach.duration=4", "timing.t_end=20"]


def test_adaptation_reduces_the_position_error_under_model_error():
    """Unknown +15 % masses/inertias, −20 % armature, +50 % viscous and 2 N·m Coulomb friction: the
    adaptive variant's RMS q̃ and ‖x − x_d‖ are at least 5× smaller than the paper's (measured 15× and
    17×; 8.8× and 9.1× before μ̂ and the relative gain) and its force error is no worse (measured 0.75×); its
    estimates stay in their bounds."""
    _, paper = _short("a465-testbed", SHORT_TESTBED)
    exp, adaptive = _short("a465-testbed", SHORT_TESTBED + ["controller.type=hybrid_observer_adaptive"])
    mp, ma = paper.metrics, adaptive.metrics
    assert ma["rms_q_tilde"] < mp["rms_q_tilde"] / 5.0, (ma["rms_q_tilde"], mp["rms_q_tilde"])
    assert ma["rms_cartesian_error"] < mp["rms_cartesian_error"] / 5.0
    assert ma["rms_delta_lambda"] < mp["rms_delta_lambda"], (ma["rms_delta_lambda"], mp["rms_delta_lambda"])
    assert exp.controller.params.within_bounds()


def test_force_estimate_converges_on_the_exact_model(tmp_path):
    """force_source: estimated on the exact model (rigid wall, no friction): the controller never reads
    the sensor, its λ̂ tracks the true λ within 0.5 N RMS after the transient, λ → λ_d, and λ̂ − λ is a
    column of timeseries.csv."""
    sc = load_scenario("a465-paper", ["timing.t_end=23", "controller.force_source=estimated"])
    exp = build(sc)
    ctrl = exp.controller
    update = ctrl.update
    ctrl.update = lambda t, q, f: update(t, q, f + 1e6)  # a sensor reading that would wreck the run if used
    res = exp.simulate()
    sel = res.t >= 17.0
    lam = res["lambda"][:, 0]
    err = res["lambda_hat_error"][:, 0]
    assert np.allclose(err, res["lambda_hat"][:, 0] - lam, rtol=0, atol=1e-12)
    assert np.sqrt(np.mean(err[sel] ** 2)) < 0.5
    assert np.sqrt(np.mean((lam[sel] - res["lambda_d"][sel, 0]) ** 2)) < 1.0
    res.save(tmp_path, figures=False)
    header = (tmp_path / "timeseries.csv").read_text().split("\n", 1)[0].split(",")
    assert "lambda_hat" in header and "lambda_hat_error" in header


def test_momentum_observer_recovers_a_known_external_torque(a465, rng):
    """Free plant H q̈ + C q̇ + D q̇ + g = τ + τ_ext integrated finely, the observer fed the true q̇:
    its residual converges to τ_ext (the estimator's equation, independent of the controller)."""
    robot = a465
    m, d = robot.model, robot.model.createData()
    T, K_O = 0.007, 40.0
    obs = MomentumForceObserver(robot, K_O, T)
    tau_ext = np.array([1.5, -4.0, 2.5])
    q, v = np.array([0.2, 0.4, 1.3]), np.zeros(3)
    for k in range(300):
        t = k * T
        tau = pin.computeGeneralizedGravity(m, d, q) + robot.damping * v + 3.0 * np.sin(2 * t) - 20 * v
        r = obs.residual(q, v)
        obs.commanded(tau)
        for _ in range(35):  # fine semi-implicit Euler over the hold
            h = T / 35
            a = pin.aba(m, d, q, v, tau + tau_ext - robot.damping * v)
            v = v + h * a
            q = q + h * v
    assert np.allclose(r, tau_ext, atol=0.05), r


# ---------------------------------------------------------------- dead zone and the corners of the UR5
def test_dead_zone_is_zero_inside_and_shortens_by_delta_outside(rng):
    """D_δ(s) = 0 for ‖s‖ ≤ δ; outside, the same direction and a norm exactly ‖s‖ − δ (so continuous)."""
    from forcectl.control.adaptive import dead_zone

    for _ in range(20):
        s = rng.normal(size=6)
        ns = np.linalg.norm(s)
        out = dead_zone(s, 0.7 * ns)
        assert np.linalg.norm(out) == pytest.approx(0.3 * ns, rel=1e-12)
        assert np.allclose(out / np.linalg.norm(out), s / ns, rtol=0, atol=1e-12)
        assert np.array_equal(dead_zone(s, 1.01 * ns), np.zeros(6))
        assert np.array_equal(dead_zone(s, 0.0), s)
    assert np.linalg.norm(dead_zone(np.array([3.0, 4.0]), 5.0 - 1e-9)) == pytest.approx(1e-9, rel=1e-6)


def test_dead_zone_default_is_the_encoder_quantisation_bound():
    """δ = k_d‖ρ/2‖ by hand (a465-testbed: k_d = 150, ρ = 1.571e-5 rad on 3 joints), resolved by build()
    from the scenario's encoders when controller.adaptation.dead_zone is null; an explicit value wins; ideal
    encoders give none (the variant as before the dead zone existed)."""
    from forcectl.control.adaptive import quantisation_dead_zone

    assert quantisation_dead_zone(60.0, 1e-4, 3) == pytest.approx(60.0 * 0.5e-4 * np.sqrt(3.0), rel=1e-12)
    assert quantisation_dead_zone(10.0, [1e-4, 2e-4], 2) == pytest.approx(10.0 * np.hypot(0.5e-4, 1e-4), rel=1e-12)
    base = ["controller.type=hybrid_observer_adaptive"]
    sc = load_scenario("a465-testbed", base)
    assert sc.controller.k_d == 150.0 and sc.sensors.encoder.resolution == 1.571e-5
    gains = build(sc).controller.params.gains
    assert gains.dead_zone == pytest.approx(150.0 * 0.5 * 1.571e-5 * np.sqrt(3.0), rel=1e-12)
    gains = build(load_scenario("a465-testbed", base + ["controller.adaptation.dead_zone=0.01"])).controller.params.gains
    assert gains.dead_zone == 0.01
    gains = build(load_scenario("a465-testbed", base + ["sensors.encoder.resolution=0"])).controller.params.gains
    assert gains.dead_zone == 0.0


def _first_sample_torques(theta_of, modes):
    """τ of the first sample in contact on ur5-table-testbed for each force_component mode, θ̂ = theta_of(pm)."""
    out = {}
    for mode in modes:
        exp = build(load_scenario("ur5-table-testbed", ["controller.type=hybrid_observer_adaptive",
                                                         f"controller.adaptation.force_component={mode}"]))
        ctrl = exp.controller
        ctrl.params.theta = theta_of(ctrl.params)
        ctrl.params.write()
        ctrl.inner.model_changed()
        q0 = exp.plant.q.copy()
        out[mode] = ctrl.update(0.0, q0, np.array([20.0]))
        assert ctrl.inner.m == 1
        out["J"] = ctrl.inner.J_phi[0].copy()
    return out


def test_inertial_removed_projects_the_rigid_body_part_and_applies_the_friction():
    """force_component: inertial_removed is ``removed`` on the rigid-body part of the correction and ``kept``
    on its friction part: with only the friction parameters moved it gives exactly ``kept``'s τ, and
    ``removed`` differs from it by a torque along J_φᵀ only (no effect on the motion); with only the inertial
    parameters moved it gives exactly ``removed``'s τ."""
    def friction_only(pm):
        th = pm.theta0.copy()
        p = pm.split(th)
        p["viscous"][:] *= 1.5
        p["coulomb"][:] = [3.0, 3.0, 3.0, 1.0, 1.0, 1.0]
        return th

    def inertial_only(pm):
        th = pm.theta0.copy()
        p = pm.split(th)
        p["inertial"][:] *= 1.15
        p["armature"][:] *= 0.8
        return th

    modes = ("inertial_removed", "kept", "removed")
    t = _first_sample_torques(friction_only, modes)
    assert np.array_equal(t["inertial_removed"], t["kept"])
    d = t["removed"] - t["kept"]
    J = t["J"]
    assert np.linalg.norm(d) > 1e-2  # the friction's λ-component is not small on the UR5
    assert np.linalg.norm(d - J * (J @ d) / (J @ J)) <= 1e-10 * np.linalg.norm(d)  # along J_φᵀ
    t = _first_sample_torques(inertial_only, modes)
    assert np.array_equal(t["inertial_removed"], t["removed"])
    assert not np.array_equal(t["inertial_removed"], t["kept"])


def test_ur5_corner_force_error_comes_from_projecting_the_friction():
    """The cause of the UR5's corner force excursions (docs/extensions.md, "The corners of the UR5"), on its
    first 8 s (one stop-and-turn corner): with the plant's own joint friction as θ̂ and adaptation off, applying
    that friction in full keeps the force error at the paper's (measured 0.181 against 0.184 N) while cutting
    the position error (RMS q̃ 4.9×, ‖x − x_d‖ 4.6×); removing its λ-component with P gives 2.6× the paper's
    force error (measured 0.469 N). So P is what costs the force at the corners, not the friction compensation."""
    base = ["timing.t_end=8"]
    _, paper = _short("ur5-table-testbed", base)
    off = ["controller.type=hybrid_observer_adaptive"] + [f"controller.adaptation.gamma_{g}=0" for g in
                                                          ("inertial", "armature", "viscous", "coulomb", "contact")]
    runs = {}
    for mode in ("inertial_removed", "removed"):
        sc = load_scenario("ur5-table-testbed", base + off + [f"controller.adaptation.force_component={mode}"])
        exp = build(sc)
        pm = exp.controller.params
        true = ParameterModel.true_parameters(exp.plant_robot)
        th = pm.theta0.copy()
        th[pm.n_rigid:] = true[pm.n_rigid:]  # the plant's viscous and Coulomb friction, the nominal rigid body
        pm.theta = th
        res = exp.simulate()
        runs[mode] = compute_metrics(res, v_tolerance=sc.metrics.v_tolerance)
    mp, mi, mr = paper.metrics, runs["inertial_removed"], runs["removed"]
    assert mi["rms_delta_lambda"] < 1.15 * mp["rms_delta_lambda"], (mi["rms_delta_lambda"], mp["rms_delta_lambda"])
    assert mr["rms_delta_lambda"] > 2.0 * mp["rms_delta_lambda"], (mr["rms_delta_lambda"], mp["rms_delta_lambda"])
    assert mi["rms_q_tilde"] < mp["rms_q_tilde"] / 4.0
    assert mi["rms_cartesian_error"] < mp["rms_cartesian_error"] / 4.0


def test_adaptive_variant_takes_the_robot_files_gains():
    """Gains a scenario leaves unset come from the robot file for the adaptive variant as for the paper's
    controller (ur5.yaml: K_R = 10, k_d = 150), so the two are compared at the same gains."""
    for over in ([], ["controller.type=hybrid_observer_adaptive"]):
        c = load_scenario("ur5-table-testbed", over).controller
        assert (c.K_R, c.k_d, c.Lambda, c.k_f) == (10.0, 150.0, 20.0, 10.0), over


def test_default_bounds_keep_the_ur5_with_coarse_sensors_running():
    """ur5-table-testbed with 10x coarser encoders, 5x the force noise and 0.1 N force steps: with the default
    inertial bounds (a factor 2 around the nominal model) the adaptive variant runs through 20 s with a
    bounded force error. With the earlier (0.1, 4) it diverged at t = 17.9 s on the compiled path (the loop,
    then the estimates); when exactly depends on round-off, so that half is not asserted here."""
    over = ["timing.t_end=20", "controller.type=hybrid_observer_adaptive", "sensors.encoder.resolution=1.571e-4",
            "sensors.force.noise=1.0", "sensors.force.resolution=0.1"]
    exp, res = _short("ur5-table-testbed", over)
    assert res.meta["status"] == "ok"
    assert res.metrics["rms_delta_lambda"] < 3.0, res.metrics["rms_delta_lambda"]
    assert exp.controller.params.within_bounds()


def test_ur5_contact_friction_and_relative_gain_halve_the_force_error():
    """The default since the contact-friction term μ̂ and the relative inertial gain (docs/extensions.md,
    "The corners of the UR5"), on the UR5's first 12 s: its force error is at most 0.65x the previous default's
    (P on all of Δτ, no μ̂, uniform gain, γ_inertial = 5, γ_coulomb = 40; measured 0.372 against 0.750 N, 0.50x)
    and at most 1.1x the paper's (measured 0.372 against 0.392 N, 0.95x; over the whole 32 s 0.302 against
    0.310 N), at a position error at least 5x smaller than the paper's (measured 12x joint, 14x Cartesian)."""
    base = ["timing.t_end=12"]
    adaptive = ["controller.type=hybrid_observer_adaptive"]
    previous = ["controller.adaptation.force_component=removed", "controller.adaptation.gamma_contact=0",
                "controller.adaptation.inertial_gain=uniform", "controller.adaptation.gamma_inertial=5",
                "controller.adaptation.gamma_coulomb=40"]
    _, paper = _short("ur5-table-testbed", base)
    exp, new = _short("ur5-table-testbed", base + adaptive)
    _, prev = _short("ur5-table-testbed", base + adaptive + previous)
    mp, mn, mo = paper.metrics, new.metrics, prev.metrics
    assert mn["rms_delta_lambda"] < 0.65 * mo["rms_delta_lambda"], (mn["rms_delta_lambda"], mo["rms_delta_lambda"])
    assert mn["rms_delta_lambda"] < 1.1 * mp["rms_delta_lambda"], (mn["rms_delta_lambda"], mp["rms_delta_lambda"])
    assert mn["rms_q_tilde"] < mp["rms_q_tilde"] / 5.0
    assert mn["rms_cartesian_error"] < mp["rms_cartesian_error"] / 5.0
    assert 0.0 < exp.controller.mu_hat <= exp.controller.params.gains.contact_max  # μ̂ moved, inside its box
    assert exp.controller.params.within_bounds()


def test_relative_inertial_gain_scales_each_body_by_its_size():
    """inertial_gain: relative multiplies body i's Γ_i by λ_max(J₀,i)/max_j λ_max(J₀,j), computed here from the
    model's own inertias; uniform leaves every body at γ(PᵀP)⁻¹. A bad value is refused."""
    from forcectl.control.adaptive import _pseudo_inertia_map
    from forcectl.errors import ModelError

    robot = build(load_scenario("ur5-table-testbed", ["controller.type=hybrid_observer_adaptive"])).controller.inner.robot
    m = robot.model
    lam_max = np.array([np.linalg.eigvalsh(pseudo_inertia(m.inertias[i].toDynamicParameters()))[-1]
                        for i in range(1, m.njoints)])
    P = _pseudo_inertia_map()
    base = 3.0 * np.linalg.inv(P.T @ P)
    rel = ParameterModel(robot.copy(), AdaptationGains(gamma_inertial=3.0, inertial_gain="relative"))
    uni = ParameterModel(robot.copy(), AdaptationGains(gamma_inertial=3.0, inertial_gain="uniform"))
    for i in range(robot.n):
        assert np.allclose(uni._G_inertial[i], base, rtol=1e-12, atol=0)
        assert np.allclose(rel._G_inertial[i], base * lam_max[i] / lam_max.max(), rtol=1e-12, atol=0)
    assert lam_max.min() / lam_max.max() < 0.1  # the UR5's wrist links are far lighter than its upper arm
    with pytest.raises(ModelError, match="inertial_gain"):
        ParameterModel(robot.copy(), AdaptationGains(inertial_gain="per-body"))


def test_contact_friction_column_cancels_the_surfaces_friction(rng):
    """μ λ J_xᵀt̂ (ParameterModel.contact_column) is the joint torque that cancels the compliant table's own
    Coulomb friction J_xᵀf_t (the plant's contact_force, F_s − Gᵀλ) when the sliding velocity is J_x q̇_r, μ̂ is
    the table's μ and v_ε its regularisation: at random velocities on ur5-table-testbed, to round-off."""
    exp = build(load_scenario("ur5-table-testbed", ["controller.type=hybrid_observer_adaptive"]))
    plant, pm, robot = exp.plant, exp.controller.params, exp.controller.inner.robot
    surface = exp.controller.inner.constraint.surface
    q = plant.q.copy()
    x = robot.contact_point(q) - np.array([0.0, 0.0, 2e-6])  # 2 µm into the table: λ ≈ 20 N
    Jx = robot.contact_jacobian(q)
    mu = plant.mu
    assert mu > 0 and pm.gains.contact_velocity == pytest.approx(np.sqrt(plant.v_eps2), rel=1e-12)
    for scale in (1e-4, 1e-2, 0.5):  # sliding slower than, near and far above v_ε
        v = rng.normal(size=robot.n) * scale
        lam, _, F = plant.contact_force(x, Jx @ v)
        assert lam[0] > 1.0
        f_t = F - surface.gradient(x).T @ lam  # the tangential part of the surface's force on the robot
        col = pm.contact_column(q, v, surface, robot.frame_id, float(lam.sum()))
        ref = Jx.T @ f_t
        assert np.allclose(mu * col, -ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max())), (scale, mu * col, -ref)


# ---------------------------------------------------------------------- known friction fed forward (control/friction.py)
def _observer(robot, constraint, lam_d):
    from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains

    q0 = np.array([0.1, 0.55, 1.0])
    ref = lambda t: (q0 + 0.02 * t, np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, -0.3]))  # noqa: E731
    return HybridObserverController(robot, constraint, ref, None if constraint is None else (lambda t: lam_d.copy()),
                                    ObserverGains(), 0.007, q_hat0=q0 - 0.01, qdot_o0=np.array([0.2, -0.1, 0.3]))


@pytest.mark.parametrize("surface", ["tilted plane", "corner at 60°", "ball", "free"])
def test_friction_compensation_adds_coulomb_and_contact_terms_by_hand(surface):
    """τ = τ_(22) + F_c tanh(q̇_r/v_c) + μ̂ Σλ_d J_xᵀ t̂, t̂ = v_t/√(‖v_t‖² + v_ε²), v_t the part of J_x q̇_r across the
    normals at x(q) (one normal: minus its projection; two planes: along their common line): two samples, each
    against a twin paper controller given the same measurements."""
    from forcectl.control.friction import CoulombCompensation, FrictionCompensation
    from forcectl.model.robot import load_robot
    from forcectl.task.surfaces import Constraint, Plane, PlaneSet, Sphere

    robot = load_robot("a465_3dof")
    robot.coulomb_friction = np.array([2.0, 3.0, 1.5])
    surf = {"tilted plane": Plane([-1.0, 0.2, 0.3], [0.62, 0.0, 0.0]),
            "corner at 60°": PlaneSet([[-1.0, 0.0, 0.0], [-0.5, 0.0, np.sqrt(0.75)]], [[0.62, 0, 0], [0.62, 0, 0.3]]),
            "ball": Sphere([0.9, 0.1, 0.5], 0.3), "free": None}[surface]
    cons = None if surf is None else Constraint(robot, surf)
    lam_d = np.array([30.0, 12.0][:0 if surf is None else surf.m])
    inner, twin = _observer(robot, cons, lam_d), _observer(robot, cons, lam_d)
    mu, v_c, v_eps = 0.15, 0.004, 2e-3
    fc = FrictionCompensation(inner, coulomb=True, velocity=v_c, contact_friction=mu, contact_velocity=v_eps)
    assert fc.T == inner.T and fc.name == "hybrid_observer+coulomb_contact_compensation"
    assert fc.signals()["tau"].shape == (3,) and not fc.contact_torque.any()
    for k, (q, lam) in enumerate(((np.array([0.1, 0.56, 1.01]), lam_d - 1.0), (np.array([0.102, 0.561, 1.012]), lam_d))):
        t = 0.007 * k
        tau = fc.update(t, q, lam)
        tau_22 = twin.update(t, q, lam)
        np.testing.assert_array_equal(inner.tau, tau_22)
        qdr = twin.qdot_r
        coulomb = robot.coulomb_friction * np.tanh(qdr / v_c)
        if surf is None:
            contact = np.zeros(3)
        else:
            Jx = robot.contact_jacobian(q)
            u = Jx @ qdr
            G = np.atleast_2d(surf.gradient(robot.contact_point(q)))
            if len(G) == 1:
                nrm = G[0] / np.linalg.norm(G[0])
                vt = u - (u @ nrm) * nrm
            else:
                e = np.cross(G[0], G[1])
                e /= np.linalg.norm(e)
                vt = (u @ e) * e
            contact = mu * lam_d.sum() * (Jx.T @ (vt / np.sqrt(vt @ vt + v_eps ** 2)))
            assert np.abs(contact).max() > 1e-3
        np.testing.assert_allclose(fc.contact_torque, contact, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(tau, tau_22 + coulomb + contact, rtol=1e-12, atol=1e-10)
        assert fc.signals()["tau"] is fc.tau and np.array_equal(fc.tau, tau)
        assert fc.signals()["q_hat"] is inner.q_hat  # the rest read through from the paper's controller
        v = np.array([0.01, -0.003, 0.0])
        np.testing.assert_allclose(fc.friction_torque(v), robot.coulomb_friction * np.tanh(v / v_c) + contact,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fc.coulomb_torque(v), robot.coulomb_friction * np.tanh(v / v_c), rtol=1e-12)
    # the Coulomb term alone, the contact term alone, neither: names and torques
    inner2, twin2 = _observer(robot, cons, lam_d), _observer(robot, cons, lam_d)
    only_contact = FrictionCompensation(inner2, coulomb=False, contact_friction=mu)
    assert only_contact.name == "hybrid_observer+contact_compensation" and not only_contact.coulomb.any()
    q = np.array([0.1, 0.56, 1.01])
    d = only_contact.update(0.0, q, lam_d) - twin2.update(0.0, q, lam_d)
    np.testing.assert_allclose(d, only_contact.contact_torque, rtol=1e-12, atol=1e-12)
    assert CoulombCompensation(_observer(robot, cons, lam_d)).name == "hybrid_observer+coulomb_compensation"
    none = FrictionCompensation(_observer(robot, cons, lam_d), coulomb=False)
    assert none.name == "hybrid_observer+no_compensation"
    twin3 = _observer(robot, cons, lam_d)
    np.testing.assert_array_equal(none.update(0.0, q, lam_d), twin3.update(0.0, q, lam_d))
    default = FrictionCompensation(_observer(robot, cons, lam_d))
    assert (default.v_c, default.mu, default.v_eps) == (0.005, 0.0, 1e-3)
    np.testing.assert_array_equal(default.coulomb, [2.0, 3.0, 1.5])


def test_friction_compensation_refuses_bad_settings_and_reads_the_inner_controller_through():
    from forcectl.control.friction import FrictionCompensation
    from forcectl.model.robot import load_robot

    inner = _observer(load_robot("a465_3dof"), None, np.zeros(0))
    for kw, msg in ((dict(velocity=0.0), "coulomb_velocity must be > 0 (got 0.0)"),
                    (dict(velocity=np.nan), "coulomb_velocity must be > 0 (got nan)"),
                    (dict(contact_friction=-0.1), "contact_friction must be >= 0 (got -0.1)"),
                    (dict(contact_friction=np.inf), "contact_friction must be >= 0 (got inf)"),
                    (dict(contact_velocity=0.0), "contact_velocity must be > 0 (got 0.0)"),
                    (dict(contact_velocity=np.inf), "contact_velocity must be > 0 (got inf)")):
        with pytest.raises(ModelError) as exc:
            FrictionCompensation(inner, **kw)
        assert str(exc.value) == msg
    assert FrictionCompensation(inner, contact_friction=0.0).mu == 0.0
    fc = FrictionCompensation(inner)
    assert fc.robot is inner.robot and fc.gains is inner.gains and fc.m == 0
    inner.update(0.0, np.array([0.1, 0.56, 1.01]), np.zeros(0))
    np.testing.assert_array_equal(fc.velocity_estimate(), inner.velocity_estimate())
    sig = fc.signals()
    assert set(sig) == set(inner.signals())
    # an own attribute is never read from the inner controller: before it is set it is missing
    bare = FrictionCompensation.__new__(FrictionCompensation)
    bare.inner = inner
    for name in ("tau", "name", "coulomb", "mu", "contact_torque", "v_c", "v_eps"):
        with pytest.raises(AttributeError) as exc:
            getattr(bare, name)
        assert str(exc.value) == name
    inner.__marker__ = 1  # a dunder the inner controller has is not the wrapper's either (copy, pickle)
    with pytest.raises(AttributeError):
        bare.__marker__
    assert bare.q_hat is inner.q_hat
    with pytest.raises(AttributeError):
        FrictionCompensation.__new__(FrictionCompensation).inner
