"""The MuJoCo plant (plants/mujoco.py): same dynamics as Pinocchio, stiff wall, closed loop, errors.

Measured when these tests were written (MuJoCo 4.0.1, Pinocchio 4.1.0, 2 cores):
- M and qfrc_bias against Pinocchio's H (armature included) and C(q,q̇)q̇ + g at 200 random states:
  max |ΔM| ≈ 2e-15 kg·m², max |Δbias| ≈ 2e-14 N·m (asserted: 1e-9, the issue's bound).
- Holding g − J_φᵀλ_d at the start pose: λ = 45.01 N, penetration 1.07e-7 m (a ≈ 4e8 N/m wall).
- a465-paper on MuJoCo, t ∈ [15, 18] s: RMS Δλ over [16, 18] s ≈ 2.7e-4 N (rigid plant 2.8e-4 N),
  RMS q̃ ≈ 7e-6 rad, max |φ| ≈ 1.4e-7 m.
- a465-testbed on MuJoCo with a frictionless wall, t ∈ [0, 19] s: after 17 s RMS Δλ ≈ 0.05 N,
  max 0.14 N, RMS z ≈ 2.3e-3 rad.
"""
from __future__ import annotations

import sys

import numpy as np
import pinocchio as pin
import pytest

from forcectl.cli import main
from forcectl.errors import DependencyError, ModelError, ScenarioError
from forcectl.experiment import build, run
from forcectl.robot import load_robot
from forcectl.scenario import builtin_scenarios, load_scenario, replace_plant
from forcectl.surfaces import Constraint, Plane, PlaneSet, Sphere

from conftest import random_config

mujoco = pytest.importorskip("mujoco")

from forcectl.plants.mujoco import MujocoContactPlant, build_mujoco_model  # noqa: E402

START = np.array([0.626, 0.0, 0.585])  # the paper's start point on the wall x = 0.626 m


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


# ---------------------------------------------------------------------------------------------- dynamics
def test_mass_matrix_and_bias_forces_match_pinocchio(a465, rng):
    """MuJoCo's M (mj_fullM on d.M) and qfrc_bias equal Pinocchio's H (with armature) and
    C(q,q̇)q̇ + g(q) to 1e-9 at random states (the wall is absent: free space)."""
    plant = MujocoContactPlant(a465, None, random_config(a465, rng))
    dM = dB = 0.0
    for _ in range(200):
        q = random_config(a465, rng)
        v = rng.normal(scale=2.0, size=a465.n)
        plant.set_state(q, v)
        dM = max(dM, float(np.abs(plant.mass_matrix() - a465.inertia(q)).max()))
        nle = np.array(pin.nonLinearEffects(a465.model, a465.data, q, v))
        dB = max(dB, float(np.abs(plant.bias_forces() - nle).max()))
    assert dM < 1e-9 and dB < 1e-9, (dM, dB)
    # the armature is really in MuJoCo's M (H's diagonal without it would differ by 0.3)
    assert np.allclose(plant.model.dof_armature, a465.armature)


def test_parameters_come_from_the_plant_model_not_the_urdf(a465, rng):
    """A plant model with +15 % link masses and inertias, −20 % armature, +50 % viscous friction
    (model error) is what MuJoCo simulates; D and the Coulomb friction are carried over."""
    r = a465.copy()
    for i in range(1, r.model.njoints):
        Y = r.model.inertias[i]
        r.model.inertias[i] = pin.Inertia(1.15 * Y.mass, Y.lever, 1.15 * Y.inertia)
    r.model.armature[:] = 0.8 * r.model.armature
    r.damping = 1.5 * r.damping
    plant = MujocoContactPlant(r, None, random_config(r, rng), coulomb=True, coulomb_model="frictionloss")
    q = random_config(r, rng)
    v = rng.normal(size=r.n)
    plant.set_state(q, v)
    assert np.abs(plant.mass_matrix() - r.inertia(q)).max() < 1e-9
    assert np.abs(plant.mass_matrix() - a465.inertia(q)).max() > 1e-2  # it is not the URDF's
    assert np.abs(plant.bias_forces() - pin.nonLinearEffects(r.model, r.data, q, v)).max() < 1e-9
    assert np.allclose(plant.model.dof_damping, 7.5) and np.allclose(plant.model.dof_frictionloss, 2.0)
    assert np.allclose(MujocoContactPlant(r, None, q).model.dof_frictionloss, 0.0)  # coulomb off
    # default Coulomb law: −F_c tanh(q̇/v_ε) in the applied torque (as the rigid and compliant plants)
    tanh = MujocoContactPlant(r, None, q, coulomb=True, coulomb_velocity=0.01, tau0=np.ones(r.n))
    assert np.allclose(tanh.model.dof_frictionloss, 0.0)
    tanh.set_state(q, v)
    tanh.step(np.ones(r.n), 0.001)
    v1 = tanh.truth().qdot
    assert np.allclose(tanh.data.qfrc_applied, 1.0 - 2.0 * np.tanh(v1 / 0.01))


def test_contact_point_and_tip_geometry(a465, rng):
    """The tip sphere's centre is Pinocchio's contact point; the wall sits r behind the plane, so
    MuJoCo's contact distance is φ(q)."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    plant = MujocoContactPlant(a465, cons, q0, tip_radius=0.005)
    for _ in range(20):
        q = random_config(a465, rng)
        plant.set_state(q, np.zeros(a465.n))
        assert np.abs(plant.truth().x - a465.contact_point(q)).max() < 1e-12
        assert plant.truth().phi[0] == pytest.approx(cons.phi(q)[0], abs=1e-12)
    m = plant.model
    wall = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert m.geom_pos[wall] == pytest.approx([0.631, 0.0, 0.0])  # b + r along −n
    assert m.opt.timestep == 1e-3 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_static_push_is_stiff_and_along_the_normal(a465):
    """Holding τ = g − J_φᵀλ_d on the wall: λ → λ_d, the robot pushes along +x, penetration < 1 µm."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    tau = a465.gravity(q0) - cons.jacobian(q0).T @ np.array([45.0])
    plant = MujocoContactPlant(a465, cons, q0, tau0=tau)
    assert plant.measure().force[0] > 40.0  # in contact from the first sample (1 nm margin)
    for _ in range(100):
        plant.step(tau, 0.007)
    s = plant.truth()
    assert s.lam[0] == pytest.approx(45.0, abs=0.05)
    assert s.force == pytest.approx([s.lam[0], 0.0, 0.0], abs=1e-6)
    assert -1e-6 < s.phi[0] < 0.0 and s.extra["penetration"] == pytest.approx(-s.phi[0])
    assert not plant.events


def test_contact_loss_and_recontact_are_events(a465):
    """Pulling away separates the tip (λ = 0, φ > 0, event ``contact_lost``); pushing back makes
    contact again (``contact_made``); no NaN."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    J = cons.jacobian(q0)
    g = a465.gravity(q0)
    plant = MujocoContactPlant(a465, cons, q0, tau0=g - J.T @ np.array([20.0]))
    plant.step(g + J.T @ np.array([20.0]), 0.07)  # pull: +J_φᵀ points away from the wall
    s = plant.truth()
    assert s.lam[0] == 0.0 and s.phi[0] > 1e-5 and np.all(s.force == 0.0)
    assert [e.kind for e in plant.events] == ["contact_lost"]
    for _ in range(40):
        plant.step(a465.gravity(plant.q) - cons.jacobian(plant.q).T @ np.array([20.0]), 0.007)
    assert [e.kind for e in plant.events] == ["contact_lost", "contact_made"]
    assert plant.events[0].t < plant.events[1].t
    assert plant.truth().lam[0] > 0.0 and np.all(np.isfinite(plant.q)) and np.all(np.isfinite(plant.qdot))


def test_plane_set_and_sphere_walls(a465):
    """One wall per constraint row: a corner (m = 2) gives two normal forces; an outside sphere a
    sphere geom of radius ρ − r."""
    corner = PlaneSet([[-1, 0, 0], [0, 0, 1]], [[0.626, 0, 0], [0, 0, 0.55]])
    cons = Constraint(a465, corner)
    q0 = a465.inverse_kinematics(np.array([0.626, 0.0, 0.55]))
    tau = a465.gravity(q0) - cons.jacobian(q0).T @ np.array([20.0, 10.0])
    plant = MujocoContactPlant(a465, cons, q0, tau0=tau)
    for _ in range(60):
        plant.step(tau, 0.007)
    assert plant.truth().lam == pytest.approx([20.0, 10.0], abs=0.05)
    sph = Sphere([0.8, 0.0, 0.585], 0.174)
    model, _ = build_mujoco_model(a465, sph, tip_radius=0.005)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert model.geom_size[gid][0] == pytest.approx(0.169)
    with pytest.raises(ModelError, match="robot outside"):
        build_mujoco_model(a465, Sphere([0.8, 0.0, 0.585], 0.174, outside=False))


# ---------------------------------------------------------------------------------------------- closed loop
def test_reference_scenario_on_mujoco_tracks_the_force():
    """a465-paper for 3 s on MuJoCo: after 1 s, RMS Δλ < 1e-3 N (measured 2.7e-4 N), max |Δλ| < 2e-3 N,
    RMS q̃ < 1e-4 rad, |φ| < 1 µm; the MuJoCo run and the rigid-plant run agree within 1e-3 N."""
    sc = load_scenario("a465-paper", ["plant={type: mujoco, h: 0.001}", "timing.t_end=18.0"])
    res = run(scenario=sc)
    assert res.meta["plant"] == "mujoco" and res.meta["status"] == "ok"
    w = res.t >= 16.0
    dl = res["lambda"][w, 0] - res["lambda_d"][w, 0]
    assert _rms(dl) < 1e-3 and np.abs(dl).max() < 2e-3
    assert _rms(res["q"][w] - res["qd"][w]) < 1e-4
    assert np.abs(res["phi"]).max() < 1e-6
    rigid = run(scenario=load_scenario("a465-paper", ["timing.t_end=18.0"]))
    assert np.abs(rigid["lambda"][w, 0] - res["lambda"][w, 0]).max() < 1e-3


@pytest.mark.skipif("a465-testbed" not in builtin_scenarios(), reason="the a465-testbed scenario is not built in yet")
def test_testbed_on_mujoco_tracks_the_force():
    """The test bed on MuJoCo (approach from home, quantised encoders, 0.2 N force noise, torque
    limits, +15 % masses / −20 % armature / +50 % D, 2 N·m tanh joint Coulomb friction) up to
    t_i + 4 s, with a frictionless wall: after t_i + 2 s, RMS Δλ (true force) < 0.5 N (measured
    0.05 N), max |Δλ| < 1 N (0.14 N), RMS z < 5e-3 rad (2.3e-3), no contact loss after the switch.

    With the scenario's contact friction μ = 0.1 the stiff MuJoCo wall (≈ 4e8 N/m) shows
    friction-induced chatter instead (RMS Δλ ≈ 70 N over the same window; see plants/mujoco.py).
    """
    base = load_scenario("a465-testbed")
    t_i = base.reference.t_i
    sc = replace_plant(load_scenario("a465-testbed", [f"timing.t_end={t_i + 4.0}"]), "mujoco")
    assert sc.plant.coulomb and sc.plant.friction == base.plant.friction  # carried over
    sc = load_scenario_dict(sc, ["plant.friction=0.0"])
    res = run(scenario=sc)
    assert res.meta["plant"] == "mujoco" and res.meta["status"] == "ok"
    w = res.t >= t_i + 2.0
    dl = res["lambda"][w, 0] - res["lambda_d"][w, 0]
    assert _rms(dl) < 0.5 and np.abs(dl).max() < 1.0
    assert _rms(res["q"][w] - res["qhat"][w]) < 5e-3
    assert not [e for e in res.events if e["kind"] == "contact_lost" and e["t"] >= t_i]


def load_scenario_dict(sc, overrides):
    from forcectl.scenario import Scenario, apply_overrides

    return Scenario.from_dict(apply_overrides(sc.to_dict(), overrides))


# ---------------------------------------------------------------------------------------------- scenario, CLI, errors
def test_replace_plant_keeps_h_and_friction_settings():
    sc = load_scenario("a465-paper", ["plant={type: compliant, h: 0.0005, friction: 0.2, coulomb: true}"])
    m = replace_plant(sc, "mujoco")
    assert m.plant.type == "mujoco" and m.plant.h == 0.0005 and m.plant.coulomb and m.plant.friction == 0.2
    assert m.name == "a465-paper-mujoco"
    with pytest.raises(ScenarioError, match="known: rigid, compliant, mujoco"):
        replace_plant(sc, "bullet")


def test_cli_run_with_plant_mujoco(tmp_path, capsys):
    out = tmp_path / "m"
    code = main(["run", "a465-paper", "--plant", "mujoco", "--set", "timing.t_end=15.5", "--out", str(out), "-q"])
    assert code == 0
    text = (out / "scenario.yaml").read_text()
    assert "type: mujoco" in text and "name: a465-paper-mujoco" in text
    assert "a465-paper-mujoco" in capsys.readouterr().out
    # --set applies to the new plant
    assert main(["run", "a465-paper", "--plant", "mujoco", "--set", "timing.t_end=15.05", "--set",
                 "plant.integrator=RK4", "--out", str(tmp_path / "rk4"), "-q"]) == 0
    assert "integrator: RK4" in (tmp_path / "rk4" / "scenario.yaml").read_text()


def test_bad_mujoco_plant_settings_are_scenario_errors():
    with pytest.raises(ScenarioError, match=r"plant\.timeconst"):
        load_scenario("a465-paper", ["plant={type: mujoco, h: 0.001, timeconst: 0.001}"])
    with pytest.raises(ScenarioError, match=r"plant\.solimp"):
        load_scenario("a465-paper", ["plant={type: mujoco, solimp: [1.5, 0.9, 0.001, 0.5, 2]}"])
    with pytest.raises(ScenarioError, match=r"plant\.integrator"):
        load_scenario("a465-paper", ["plant={type: mujoco, integrator: euler}"])
    sc = load_scenario("a465-paper", ["plant={type: mujoco}",
                                      "surface={type: sphere, center: [0.8, 0, 0.535], radius: 0.174, outside: false}",
                                      "reference.path={type: point, point: [0.626, 0.0, 0.535]}"])
    with pytest.raises(ScenarioError, match="robot outside"):
        build(sc)


def test_robot_without_urdf_is_a_model_error(a465):
    r = a465.copy()
    r.source = "built in memory"
    with pytest.raises(ModelError, match="not a URDF file"):
        MujocoContactPlant(r, None, np.zeros(r.n))


def test_missing_mujoco_is_a_dependency_error(monkeypatch, capsys):
    """Without MuJoCo a mujoco scenario fails with DependencyError saying how to install it, and the
    CLI exits 2 with that message."""
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` now raises ImportError
    sc = load_scenario("a465-paper", ["plant={type: mujoco}"])
    with pytest.raises(DependencyError, match=r"pip install 'forcectl\[mujoco\]'"):
        build(sc)
    assert main(["run", "a465-paper", "--plant", "mujoco", "--set", "timing.t_end=15.1", "-q",
                 "--out", "/nonexistent/never-written"]) == 2
    assert "pip install 'forcectl[mujoco]'" in capsys.readouterr().err
    assert isinstance(DependencyError("x"), ImportError)
