"""The MuJoCo plant (plants/mujoco.py): same dynamics as Pinocchio, stiff wall, closed loop, errors.

Measured when these tests were written (MuJoCo 4.0.1, Pinocchio 4.1.0, 2 cores):
- M and qfrc_bias against Pinocchio's H (armature included) and C(q,q̇)q̇ + g at 200 random states:
  max |ΔM| ≈ 2e-15 kg·m², max |Δbias| ≈ 2e-14 N·m (asserted: 1e-9, the issue's bound).
- Holding g − J_φᵀλ_d at the start pose: λ = 45.01 N, penetration 1.07e-7 m (a ≈ 4e8 N/m wall).
- a465-paper on MuJoCo, t ∈ [15, 18] s: RMS Δλ over [16, 18] s ≈ 2.7e-4 N (rigid plant 2.8e-4 N),
  RMS q̃ ≈ 7e-6 rad, max |φ| ≈ 1.4e-7 m.
- Kelvin–Voigt wall (stiffness 1e7 N/m, damping 5000 N·s/m): static stiffness 1.0000e7 N/m; open loop
  against the compliant plant (h = 0.1 ms, push 45 N and 10 N along the wall, 0.1 s): final λ 53.47 vs
  53.52 N, sliding speed 0.1188 vs 0.1203 m/s, max |Δλ| 2.1 N during the impact ringing.
- Sliding with μ = 0.1 (push 45 N, 10 N along the wall, 0.3 s): the stiff wall loses contact 43 times,
  the Kelvin–Voigt wall never.
- a465-testbed on MuJoCo (its own wall: 1e7 N/m, 5000 N·s/m, μ = 0.1), t ∈ [0, 19] s: after 17 s
  RMS Δλ ≈ 0.12 N, max 0.32 N, RMS z ≈ 2.8e-4 rad (stiff wall with μ = 0.1: RMS Δλ ≈ 5 N over
  [17, 20] s, 47 N over [17, 55] s with 1245 contact losses).
"""
from __future__ import annotations

import sys

import numpy as np
import pinocchio as pin
import pytest

from forcectl.cli.main import main
from forcectl.errors import DependencyError, ModelError, ScenarioError
from forcectl.sim.experiment import build, run
from forcectl.model.robot import load_robot
from forcectl.scenario import builtin_scenarios, load_scenario, replace_plant
from forcectl.task.surfaces import Constraint, Plane, PlaneSet, Sphere

from conftest import random_config

mujoco = pytest.importorskip("mujoco")

from forcectl.plants.compliant import CompliantContactPlant  # noqa: E402
from forcectl.plants.mujoco import KV_IMPRATIO, MujocoContactPlant, build_mujoco_model  # noqa: E402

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
    with pytest.raises(ModelError, match=r"cannot represent a sphere with the robot inside \(a bowl\)"):
        build_mujoco_model(a465, Sphere([0.8, 0.0, 0.585], 0.174, outside=False))


def test_cylinder_wall_and_refused_surfaces(a465):
    """An outside cylinder is a capsule of radius ρ − r about the same axis (MuJoCo's distance = ψ along
    its side); a bore and a custom surface are refused naming the surface and why."""
    from forcectl.task.surfaces import Cylinder, CustomSurface

    post = Cylinder([0.7, 0.0, 0.3], [0.0, 0.0, 2.0], 0.074)
    cons = Constraint(a465, post)
    q0 = a465.inverse_kinematics(np.array([0.626, 0.0, 0.55]))
    assert abs(cons.phi(q0)[0]) < 1e-12
    model, _ = build_mujoco_model(a465, post, tip_radius=0.005)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert model.geom_size[gid][0] == pytest.approx(0.069)
    tau = a465.gravity(q0) - cons.jacobian(q0).T @ np.array([15.0])
    plant = MujocoContactPlant(a465, cons, q0, tau0=tau)
    for _ in range(60):
        plant.step(tau, 0.007)
    s = plant.truth()
    assert s.lam[0] == pytest.approx(15.0, abs=0.05)  # the push J_φᵀλ held by the capsule's side
    assert abs(s.phi[0]) < 1e-3
    with pytest.raises(ModelError, match=r"cylinder with the robot inside \(a bore\)"):
        build_mujoco_model(a465, Cylinder([0.7, 0.0, 0.3], [0, 0, 1], 0.3, outside=False))
    with pytest.raises(ModelError, match=r"custom surface \(plugin_surfaces:TwoPlanesFull\)"):
        build_mujoco_model(a465, CustomSurface("plugin_surfaces:TwoPlanesFull",
                                               {"normals": [[-1, 0, 0], [0, 0, -1]], "offsets": [-0.6, -0.55]}))


# ---------------------------------------------------------------------------------------------- Kelvin–Voigt wall
KV = {"stiffness": 1e7, "damping": 5000.0}  # the a465-testbed wall


def _push_and_slide(robot, cons, plant, F_t, dt, T):
    """Hold τ = g − J_φᵀ·45 N − J_zᵀF_t (push on the wall, drive down along it); per step (t, λ, penetration, ż)."""
    out = []
    for _ in range(int(round(T / dt))):
        q = plant.q
        plant.step(robot.gravity(q) - cons.jacobian(q).T @ np.array([45.0]) - F_t * robot.contact_jacobian(q)[2], dt)
        s = plant.truth()
        out.append([s.t, s.lam[0], -s.phi[0], (robot.contact_jacobian(s.q) @ s.qdot)[2]])
    return np.array(out)


def test_kelvin_voigt_wall_has_the_stiffness_and_damping_asked(a465):
    """The direct solref makes MuJoCo's contact the spring k and damper c (K d/R, B/R) with a negligible
    inertance 1/R; a static 45 N push penetrates λ/k (measured 4.499 µm + the 1 nm margin)."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    tau = a465.gravity(q0) - cons.jacobian(q0).T @ np.array([45.0])
    plant = MujocoContactPlant(a465, cons, q0, h=5e-4, friction=0.1, tau0=tau, **KV)
    w = plant.wall_parameters()
    assert w["stiffness"] == pytest.approx(1e7, rel=1e-9) and w["damping"] == pytest.approx(5000.0, rel=1e-9)
    assert w["friction_damping"] == pytest.approx(5000.0, rel=1e-9)  # default: the normal damping
    assert w["inertance"] < 0.01 and w["friction_inertance"] < 0.25  # kg, vs m_n ≈ 16 kg, m_t ≈ 2–3 kg
    for _ in range(60):
        plant.step(tau, 0.007)
    s = plant.truth()
    assert s.lam[0] == pytest.approx(45.0, abs=0.05)
    assert s.lam[0] / (-s.phi[0] + 1e-9) == pytest.approx(1e7, rel=2e-3)
    stiff = MujocoContactPlant(a465, cons, q0, h=5e-4, solref=(1e-3, 1.0)).wall_parameters()
    assert stiff["stiffness"] > 1e9 and stiff["inertance"] > 1e3  # the stiff wall: MuJoCo's hard regime


def test_kelvin_voigt_wall_matches_the_compliant_plant_open_loop(a465):
    """Same wall (1e7 N/m, 5000 N·s/m, μ = 0.1), same torque, same h = 0.1 ms, from rest on the wall: a
    45 N push (126 Hz impact ringing) and a 10 N drive along the wall that makes the tip slide. Final λ
    within 0.2 N (measured 0.05 N), sliding speed within 3 % (1.3 %), λ(t) within 3 N (2.1 N; MuJoCo's
    first-order step against RK4, 9 N at h = 0.5 ms)."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    h = 1e-4
    comp = CompliantContactPlant(a465, cons, q0, h=h, friction=0.1, friction_velocity=1e-3, **KV)
    mj = MujocoContactPlant(a465, cons, q0, h=h, friction=0.1, **KV)
    a = _push_and_slide(a465, cons, comp, 10.0, h, 0.1)
    b = _push_and_slide(a465, cons, mj, 10.0, h, 0.1)
    assert b[-1, 1] == pytest.approx(a[-1, 1], abs=0.2)
    assert b[-1, 3] == pytest.approx(a[-1, 3], rel=0.03) and a[-1, 3] < -0.1  # sliding at > 0.1 m/s
    assert np.abs(a[:, 1] - b[:, 1]).max() < 3.0


def test_sliding_with_friction_separates_the_stiff_wall_not_the_kelvin_voigt_wall(a465):
    """The cause of the test bed's chatter on the stiff wall: sliding with μ = 0.1 (45 N push, 10 N drive
    along the wall, 0.3 s) MuJoCo's cone projection adds ≈ μ‖v_t‖ of separation speed per step, more
    than the 0.03 µm static penetration: contact is lost again and again (measured 43 times). On the
    Kelvin–Voigt wall it never is, and the excess normal force over the spring–damper,
    ≈ (μ/impratio)·c_f‖v_t‖, stays below that bound + 0.2 N."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    stiff = MujocoContactPlant(a465, cons, q0, h=5e-4, solref=(1e-3, 1.0), friction=0.1)
    _push_and_slide(a465, cons, stiff, 10.0, 0.007, 0.3)
    assert len([e for e in stiff.events if e.kind == "contact_lost"]) >= 10
    kv = MujocoContactPlant(a465, cons, q0, h=5e-4, friction=0.1, **KV)
    out = _push_and_slide(a465, cons, kv, 10.0, 0.007, 0.3)
    assert not kv.events and out[-1, 3] < -0.2  # sliding at > 0.2 m/s, in contact throughout
    s = kv.truth()
    phi_dot = float((cons.jacobian(s.q) @ s.qdot)[0])  # = −δ̇
    excess = s.lam[0] - (KV["stiffness"] * (-s.phi[0] + 1e-9) - KV["damping"] * phi_dot)  # λ − (kδ + cδ̇)
    assert 0.0 < excess < 0.1 * KV["damping"] * abs(out[-1, 3]) / KV_IMPRATIO + 0.2


def test_kelvin_voigt_step_too_long_is_a_model_error(a465):
    """MuJoCo integrates the wall explicitly: the test bed's wall with friction needs h < 0.85 ms at the
    paper's start pose (friction step ratio 1.17 at h = 1 ms); the plant says so instead of chattering."""
    cons = Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    q0 = a465.inverse_kinematics(START)
    with pytest.raises(ModelError, match=r"h = 0.001 s is too long.*friction 1\.1\d.*use h ≤"):
        MujocoContactPlant(a465, cons, q0, h=1e-3, friction=0.1, **KV)
    ok = MujocoContactPlant(a465, cons, q0, h=1e-3, **KV)  # frictionless: the normal mode alone is fine
    assert ok.kelvin_voigt_step_ratios(q0)["normal"] < 0.5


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
    """The test bed on MuJoCo with its own wall (approach from home, quantised encoders, 0.2 N force noise,
    torque limits, +15 % masses / −20 % armature / +50 % D, tanh joint Coulomb friction; the compliant
    plant's 1e7 N/m, 5000 N·s/m wall with contact friction μ = 0.1 as MuJoCo's Kelvin–Voigt wall) up to
    t_i + 4 s: after t_i + 2 s, RMS Δλ (true force) < 0.5 N (measured 0.12 N; the compliant plant 0.11 N
    over [17, 20] s), max |Δλ| < 1 N (0.32 N), RMS z < 5e-3 rad (2.8e-4), no contact loss after the switch.
    """
    base = load_scenario("a465-testbed")
    t_i = base.reference.t_i
    sc = replace_plant(load_scenario("a465-testbed", [f"timing.t_end={t_i + 4.0}"]), "mujoco")
    assert sc.plant.coulomb and sc.plant.friction == base.plant.friction > 0  # carried over
    assert (sc.plant.stiffness, sc.plant.damping) == (base.plant.stiffness, base.plant.damping)
    res = run(scenario=sc)
    assert res.meta["plant"] == "mujoco" and res.meta["status"] == "ok"
    w = res.t >= t_i + 2.0
    dl = res["lambda"][w, 0] - res["lambda_d"][w, 0]
    assert _rms(dl) < 0.5 and np.abs(dl).max() < 1.0
    assert _rms(res["q"][w] - res["qhat"][w]) < 5e-3
    assert not [e for e in res.events if e["kind"] == "contact_lost" and e["t"] >= t_i]


# ---------------------------------------------------------------------------------------------- scenario, CLI, errors
def test_replace_plant_keeps_h_and_friction_settings():
    sc = load_scenario("a465-paper", ["plant={type: compliant, h: 0.0005, friction: 0.2, coulomb: true}"])
    m = replace_plant(sc, "mujoco")
    assert m.plant.type == "mujoco" and m.plant.h == 0.0005 and m.plant.coulomb and m.plant.friction == 0.2
    assert m.plant.stiffness == 1e7 and m.plant.damping == 5e3  # the compliant wall becomes MuJoCo's Kelvin–Voigt wall
    assert m.name == "a465-paper-mujoco"
    assert replace_plant(load_scenario("a465-paper"), "mujoco").plant.stiffness is None  # rigid → the stiff wall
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
    with pytest.raises(ScenarioError, match=r"plant\.timeconst.*Kelvin–Voigt"):
        load_scenario("a465-paper", ["plant={type: mujoco, h: 0.0005, stiffness: 1.0e7, timeconst: 0.002}"])
    with pytest.raises(ScenarioError, match=r"plant\.friction_damping.*stiffness"):
        load_scenario("a465-paper", ["plant={type: mujoco, friction_damping: 100.0}"])
    with pytest.raises(ScenarioError, match=r"plant: Kelvin–Voigt wall.*too long"):  # h = 1 ms with friction
        build(load_scenario("a465-paper", ["plant={type: mujoco, stiffness: 1.0e7, friction: 0.1}"]))
    sc = load_scenario("a465-paper", ["plant={type: mujoco}",
                                      "surface={type: sphere, center: [0.8, 0, 0.535], radius: 0.174, outside: false}",
                                      "reference.path={type: point, point: [0.626, 0.0, 0.535]}"])
    with pytest.raises(ScenarioError, match=r"plant: the MuJoCo plant cannot represent a sphere with the robot "
                                            r"inside \(a bowl\)"):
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
