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
import re  # noqa: E402
from forcectl.task.surfaces import Cylinder, Surface  # noqa: E402
from forcectl.plants import mujoco as M  # noqa: E402
from forcectl.plants.mujoco import DEFAULT_SOLIMP, DEFAULT_SOLREF, KV_IMPEDANCE, kelvin_voigt_contact  # noqa: E402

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


# ---- the model as compiled, walls not axis-aligned, the Kelvin–Voigt wall's formulas, every message
WALL = Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0])


#: a 5-joint arm with tilted joint frames, a slide joint (j2: forcectl needs it locked) along an axis
#: given with length 5, links whose inertias have products of inertia, visual and collision geometry and a
#: mesh (the MuJoCo plant deletes them), and j5 mimicking j4 (Pinocchio: an independent joint; MuJoCo: an
#: equality constraint, which goes with j4 when j4 is locked)
ARM = """<?xml version="1.0"?>
<robot name="arm4">
  <link name="base_link"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="l1"/>
    <origin xyz="0.05 -0.02 0.1" rpy="0.1 -0.2 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="50" velocity="3"/><dynamics damping="1.5" friction="0.5"/></joint>
  <link name="l1"><inertial><origin xyz="0.01 0.02 0.1" rpy="0 0 0"/><mass value="2.0"/>
    <inertia ixx="0.05" ixy="0.004" ixz="-0.003" iyy="0.06" iyz="0.002" izz="0.03"/></inertial>
    <collision><geometry><cylinder radius="0.03" length="0.2"/></geometry></collision></link>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0.0 0.2" rpy="0.3 0.1 -0.2"/><axis xyz="0 3 4"/>
    <limit lower="-0.2" upper="0.2" effort="50" velocity="1"/></joint>
  <link name="l2"><inertial><origin xyz="0.03 0.0 0.05" rpy="0 0 0"/><mass value="1.5"/>
    <inertia ixx="0.02" ixy="-0.002" ixz="0.001" iyy="0.03" iyz="0.003" izz="0.025"/></inertial>
    <visual><geometry><sphere radius="0.04"/></geometry></visual></link>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.0 0.05 0.25" rpy="-0.2 0.4 0.1"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-2" upper="2" effort="50" velocity="3"/><dynamics damping="1.5" friction="0.5"/></joint>
  <link name="l3"><inertial><origin xyz="0.0 0.01 0.12" rpy="0 0 0"/><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0.001" ixz="0.002" iyy="0.012" iyz="-0.001" izz="0.008"/></inertial></link>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.0 0.0 0.2" rpy="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="50" velocity="3"/><dynamics damping="1.5" friction="0.5"/></joint>
  <link name="l4"><inertial><origin xyz="0.0 0.0 0.05" rpy="0 0 0"/><mass value="0.5"/>
    <inertia ixx="0.003" ixy="0.0" ixz="0.0" iyy="0.004" iyz="0.0" izz="0.002"/></inertial></link>
  <joint name="tipj" type="fixed"><parent link="l4"/><child link="tip"/><origin xyz="0.02 0.0 0.1" rpy="0 0 0"/></joint>
  <link name="tip"/>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/><origin xyz="0 0.05 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-2" upper="2" effort="50" velocity="3"/><dynamics damping="1.5"/>
    <mimic joint="j4" multiplier="1.0" offset="0"/></joint>
  <link name="l5"><inertial><origin xyz="0 0 0.02"/><mass value="0.2"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <collision><geometry><mesh filename="not_needed.stl"/></geometry></collision></link>
</robot>
"""


@pytest.fixture(scope="module")
def arm_urdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "arm4.urdf"
    path.write_text(ARM)
    return path


def _a465_variant(tmp_path, a465, old, new):
    """The A465 plant model with its URDF replaced by an edited copy (Pinocchio keeps the original)."""
    text = a465.source and open(a465.source).read()
    assert old in text
    path = tmp_path / "variant.urdf"
    path.write_text(text.replace(old, new, 1))
    r = a465.copy()
    r.source = str(path)
    return r


# ---------------------------------------------------------------------------------------------- the model
def test_locked_hinge_and_slide_joints_are_locked_in_mujoco_too(arm_urdf, rng):
    """The slide j2 locked alone, with the hinge j1 (the base turned about its own axis) and with the
    hinge j4 (the contact frame's parent joint, mimicked by j5): MuJoCo's contact point, H, bias forces
    and viscous friction equal Pinocchio's at random states (1e-9), one MuJoCo joint per model joint,
    the mimic's equality constraint kept unless j4 is locked, the URDF's geometry gone."""
    for locked in ({"j2": 0.07}, {"j2": -0.05, "j1": 0.4}, {"j2": 0.03, "j4": -0.6}):
        r = load_robot(arm_urdf, contact_frame="tip", locked_joints=locked)
        plant = MujocoContactPlant(r, None, 0.3 * np.ones(r.n))
        m = plant.model
        assert m.nq == m.nv == r.n and m.ngeom == 1 and m.nmesh == 0  # the tool tip only
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
        assert names == [n for n in ("j1", "j3", "j4", "j5") if n not in locked]
        assert m.neq == (0 if "j4" in locked else 1)
        for _ in range(4):
            q = random_config(r, rng)
            v = rng.normal(size=r.n)
            plant.set_state(q, v)
            assert np.abs(plant.truth().x - r.contact_point(q)).max() < 1e-9, locked
            assert np.abs(plant.mass_matrix() - r.inertia(q)).max() < 1e-9, locked
            nle = np.array(pin.nonLinearEffects(r.model, r.data, q, v))
            assert np.abs(plant.bias_forces() - nle).max() < 1e-9, locked
            # viscous friction D q̇ (MuJoCo's linear damping term only)
            assert np.allclose(plant.data.qfrc_damper[plant._adr], -r.damping * v, rtol=0, atol=1e-12)
    # products of inertia are in H: the same arm with them zeroed differs
    r = load_robot(arm_urdf, contact_frame="tip", locked_joints={"j2": 0.0})
    assert np.abs(r.model.inertias[1].inertia[0, 1]) > 1e-3


def test_model_defaults_and_settings_as_compiled(a465):
    """build_mujoco_model's defaults (h = 1 ms, r = 5 mm, no frictionloss, μ = 0: condim 1, the stiff
    wall's solref/solimp, MuJoCo's "same as solref" friction solref, implicitfast, elliptic cone),
    static bodies fused, and each setting where MuJoCo keeps it."""
    m, adr = build_mujoco_model(a465, WALL)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")
    assert m.opt.timestep == 1e-3 and m.geom_size[tip][0] == 0.005 and m.nbody == 4  # world + 3 moving links
    assert np.all(m.dof_frictionloss == 0.0) and m.npair == 1 and m.pair_dim[0] == 1
    assert np.allclose(m.pair_friction[0], 0.0) and m.pair_margin[0] == 1e-9
    assert np.allclose(m.pair_solref[0], DEFAULT_SOLREF) and np.allclose(m.pair_solimp[0], DEFAULT_SOLIMP)
    assert np.allclose(m.pair_solreffriction[0], [0.0, 0.0]) and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and np.allclose(m.opt.gravity, [0.0, 0.0, -9.81])
    assert adr.tolist() == [0, 1, 2]
    m2, _ = build_mujoco_model(a465, WALL, h=5e-4, tip_radius=0.01, frictionloss=True, friction=0.2,
                               solref=(0.004, 0.7), solimp=(0.9, 0.95, 0.002, 0.4, 3.0), integrator="RK4",
                               friction_solref=(0.05, 1.0))
    tip = mujoco.mj_name2id(m2, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")
    assert m2.opt.timestep == 5e-4 and m2.geom_size[tip][0] == 0.01 and m2.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert np.allclose(m2.dof_frictionloss, a465.coulomb_friction) and np.allclose(m2.dof_solref, [0.004, 0.7])
    assert m2.pair_dim[0] == 3 and np.allclose(m2.pair_friction[0][:2], 0.2)
    assert np.allclose(m2.pair_solref[0], [0.004, 0.7]) and np.allclose(m2.pair_solimp[0], [0.9, 0.95, 0.002, 0.4, 3.0])
    assert np.allclose(m2.pair_solreffriction[0], [0.05, 1.0])
    wall = mujoco.mj_name2id(m2, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert m2.geom_pos[wall] == pytest.approx([0.636, 0.0, 0.0])  # b + r along −n
    # the plant hands its settings on
    q0 = a465.inverse_kinematics(START)
    p = MujocoContactPlant(a465, Constraint(a465, WALL), q0, tip_radius=0.01, integrator="RK4", solimp=(0.9, 0.95, 0.002, 0.4, 3.0))
    assert p.model.geom_size[p._tip][0] == 0.01 and p.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert np.allclose(p.model.pair_solimp[0], [0.9, 0.95, 0.002, 0.4, 3.0]) and p.tip_radius == 0.01
    assert MujocoContactPlant(a465, None, q0, stiffness=1e7).kelvin_voigt == (1e7, 5000.0, 5000.0)  # default c = c_f
    # the wall plane is infinite: its point 3.6 m from the contact
    far = Constraint(a465, Plane([-1.0, 0.0, 0.0], [0.626, 3.0, 2.0]))
    tau = a465.gravity(q0) - far.jacobian(q0).T @ np.array([45.0])
    p = MujocoContactPlant(a465, far, q0, tau0=tau)
    for _ in range(20):
        p.step(tau, 0.007)
    assert p.truth().lam[0] == pytest.approx(45.0, abs=0.05)
    # vectors of any shape with n entries (a column here)
    col = q0.reshape(3, 1)
    p = MujocoContactPlant(a465, Constraint(a465, WALL), col, qdot0=0.01 * col, tau0=tau.reshape(3, 1))
    assert np.array_equal(p.q, q0) and np.array_equal(p.qdot, 0.01 * q0) and np.array_equal(p.tau, tau)
    p.step(tau.reshape(3, 1), 0.007)
    assert np.array_equal(p.tau, tau)
    kv = MujocoContactPlant(a465, Constraint(a465, WALL), q0, h=2e-4, stiffness=1e6)
    assert kv.kelvin_voigt_step_ratios(col) == kv.kelvin_voigt_step_ratios(q0)


def test_walls_that_are_not_axis_aligned_and_the_force_on_them(a465):
    """A tilted plane is placed r behind along its normal with its +z on the free side; a tilted cylinder
    is a capsule about its axis; on a sphere and a tilted cylinder, as on the tilted plane, the force the
    robot exerts is −λ times the unit outward normal at the contact point (no tangential part)."""
    n = np.array([-0.8, 0.36, -0.48]) / np.linalg.norm([-0.8, 0.36, -0.48])
    m, _ = build_mujoco_model(a465, Plane(n, START), tip_radius=0.004)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    wall = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert np.allclose(d.geom_xpos[wall], START - 0.004 * n, atol=1e-12)
    assert np.allclose(d.geom_xmat[wall].reshape(3, 3)[:, 2], n, atol=1e-12)
    axis = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    u = np.array([1.0, 0.0, 0.0]) - axis[0] * axis  # ⊥ the axis, toward +x: the start point on the side
    c = START + 0.074 * u / np.linalg.norm(u)
    post = Cylinder(c, axis, 0.074)
    m, _ = build_mujoco_model(a465, post)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    wall = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_wall0")
    assert np.allclose(d.geom_xmat[wall].reshape(3, 3)[:, 2], axis, atol=1e-12)
    assert np.allclose(m.geom_size[wall][:2], [0.069, M.CYLINDER_HALF_LENGTH])
    ball = Sphere(START + np.array([0.12, 0.0, 0.09]), 0.15)  # the start point is on it
    for surf in (ball, post):
        cons = Constraint(a465, surf)
        q0 = a465.inverse_kinematics(START)
        assert abs(cons.phi(q0)[0]) < 1e-9
        plant = MujocoContactPlant(a465, cons, q0, tau0=a465.gravity(q0) - cons.jacobian(q0).T @ np.array([30.0]))
        for _ in range(40):
            q = plant.q
            plant.step(a465.gravity(q) - cons.jacobian(q).T @ np.array([30.0]), 0.007)
        s = plant.truth()
        g = surf.gradient(s.x)[0]
        assert s.lam[0] == pytest.approx(30.0, abs=0.1) and s.extra["contacts"] == 1.0
        assert np.allclose(s.force, -s.lam[0] * g / np.linalg.norm(g), atol=1e-6), (surf, s.force)


def test_a_corner_two_walls_two_contacts_and_contact_made_when_both_push(a465):
    """On the corner x = 0.626, z = 0.55 from a point of the first wall 35 mm above the second: one
    contact, λ = (λ₁ > 0, 0), not yet "touching"; pushed toward the corner, contact_made once both walls
    push back; then two contacts, the force the sum of both walls' −λᵢnᵢ."""
    corner = PlaneSet([[-1, 0, 0], [0, 0, 1]], [[0.626, 0, 0], [0, 0, 0.55]])
    cons = Constraint(a465, corner)
    q0 = a465.inverse_kinematics(START)
    push = np.array([20.0, 10.0])
    plant = MujocoContactPlant(a465, cons, q0, tau0=a465.gravity(q0) - cons.jacobian(q0).T @ push)
    s = plant.truth()
    assert s.extra["contacts"] == 1.0 and s.lam[0] > 0.0 and s.lam[1] == 0.0 and not plant._touching
    for _ in range(80):
        q = plant.q
        plant.step(a465.gravity(q) - cons.jacobian(q).T @ push, 0.007)
    s = plant.truth()
    assert s.extra["contacts"] == 2.0 and s.lam == pytest.approx(push, abs=0.1)
    assert np.allclose(s.force, s.lam[0] * np.array([1.0, 0, 0]) - s.lam[1] * np.array([0, 0, 1.0]), atol=1e-6)
    assert [e.kind for e in plant.events] == ["contact_made"]
    detail = plant.events[0].detail
    got = re.fullmatch(r"tool tip touches the wall, λ = \[(.*)\] N, φ = \[(.*)\] m", detail)
    assert got, detail
    lam = [float(v) for v in got.group(1).split(", ")]
    phi = [float(v) for v in got.group(2).split(", ")]
    assert len(lam) == len(phi) == 2 and all(v > 0 for v in lam), detail
    assert all(v == round(v, 4) for v in lam) and all(v == round(v, 9) and abs(v) < 1e-4 for v in phi)
    assert any(v != round(v) for v in lam) and all(v != 0.0 for v in phi)  # with their digits
    assert any(round(v, 4) != v for v in plant.lam.tolist())  # the detail's digits are rounded


def test_events_of_a_hold_interval_are_those_of_single_mujoco_steps(a465):
    """Pulling away from the wall and pushing back with τ held over 7 ms: the contact_lost and
    contact_made events (kind, time, detail) are those of the same torques held over 1 ms steps, whose
    contact is checked only at the end of each step; the plant's time advances by dt."""
    cons = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)
    J = cons.jacobian(q0)
    g = a465.gravity(q0)
    plan = [g + J.T @ np.array([20.0])] * 4 + [g - J.T @ np.array([20.0])] * 30
    out = []
    for sub in (7, 1):
        plant = MujocoContactPlant(a465, cons, q0, tau0=g - J.T @ np.array([20.0]))
        for tau in plan:
            for _ in range(7 // sub):
                plant.step(tau, 0.001 * sub)
        assert plant.t == pytest.approx(0.007 * len(plan), abs=1e-12)
        out.append([(e.kind, round(e.t, 9), e.detail) for e in plant.events])
    assert [e[0] for e in out[0]] == ["contact_lost", "contact_made"] and out[0] == out[1]
    lost = out[0][0]
    # on the 1 ms grid, inside a hold interval (not at its end)
    assert abs(lost[1] / 0.001 - round(lost[1] / 0.001)) < 1e-6 and round(lost[1] / 0.001) % 7 != 0
    got = re.fullmatch(r"tool tip left the wall: φ = \[(.*)\] m > 1e-06 m, λ = 0", lost[2])
    assert got and 1e-6 < float(got.group(1)) == round(float(got.group(1)), 9)


def test_free_space_state_velocity_and_torque(a465, rng):
    """Without a wall: no λ, φ or contact (m = 0, drift 0, force 0); q̇0 and t0 kept; τ0 held; a hold
    interval of several MuJoCo steps."""
    q0 = random_config(a465, rng)
    v0 = np.array([0.3, -0.2, 0.1])
    plant = MujocoContactPlant(a465, None, q0, qdot0=v0, tau0=[1.0, 2.0, 3.0], t0=2.5)
    s = plant.truth()
    assert plant.m == 0 and plant.constraint is None and plant.surface is None and plant.tip_radius == 0.005
    assert s.t == 2.5 and s.lam.shape == (0,) and s.phi.shape == (0,) and np.array_equal(s.force, np.zeros(3))
    assert s.extra == {"drift": 0.0, "penetration": 0.0, "contacts": 0.0}
    assert np.array_equal(s.qdot, v0) and np.array_equal(plant.data.qfrc_applied[plant._adr], [1.0, 2.0, 3.0])
    assert MujocoContactPlant(a465, None, q0).truth().t == 0.0
    plant.step(np.zeros(3), 0.007)
    assert plant.truth().t == pytest.approx(2.507, abs=1e-12) and plant.measure().force.shape == (0,)


def test_tau0_is_what_the_first_measurement_sees_and_the_tanh_coulomb_law(a465, rng):
    """At rest on the wall the first reading of λ is the push held before the first step (10 N or 45 N);
    the tanh Coulomb law −F_c tanh(q̇/v_ε) at velocities of the order of v_ε (default 1e-3 rad/s)."""
    cons = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)
    for push in (10.0, 45.0):
        tau = a465.gravity(q0) - cons.jacobian(q0).T @ np.array([push])
        plant = MujocoContactPlant(a465, cons, q0, tau0=tau)
        assert plant.measure().force[0] == pytest.approx(push, rel=0.05)
        assert plant.constraint is cons and plant.m == 1
    for veps in (None, 0.5):
        kw = {} if veps is None else {"coulomb_velocity": veps}
        p = MujocoContactPlant(a465, None, q0, coulomb=True, **kw)
        p.set_state(q0, np.array([0.4, -0.3, 0.2]) * (veps or 1e-3))
        p.step(a465.gravity(q0), 0.001)
        v = p.truth().qdot
        assert np.allclose(p.data.qfrc_applied, a465.gravity(q0) - a465.coulomb_friction * np.tanh(v / (veps or 1e-3)), atol=1e-12)
        assert np.all(np.abs(v / (veps or 1e-3)) < 3.0)  # inside the tanh's slope, not at its saturation


# ---------------------------------------------------------------------------------------------- the Kelvin–Voigt wall
def test_kelvin_voigt_contact_parameters_from_their_formula():
    ref, fric, imp = kelvin_voigt_contact(2e6, 300.0, 800.0, 0.25)
    s = (1 - KV_IMPEDANCE) * 0.25
    assert ref == [pytest.approx(-2e6 * s, rel=1e-15), pytest.approx(-300.0 * s, rel=1e-15)]
    assert fric[1] == pytest.approx(-800.0 * s / KV_IMPRATIO, rel=1e-15) and fric[0] < 0
    assert imp[:2] == [KV_IMPEDANCE, KV_IMPEDANCE]
    ref, fric, imp = kelvin_voigt_contact(2e6, 300.0, 800.0, 0.25, impedance=0.01, impratio=4.0)
    assert ref[0] == pytest.approx(-2e6 * 0.99 * 0.25) and fric[1] == pytest.approx(-800.0 * 0.99 * 0.25 / 4.0)
    assert imp[:2] == [0.01, 0.01]


def _inverse_inertia_along(a465, q, normals):
    J = a465.contact_jacobian(q)
    A = J @ np.linalg.inv(a465.inertia(q)) @ J.T
    return A, [float(n @ A @ n) for n in normals]


def test_kelvin_voigt_wall_settings_step_ratios_and_parameters(a465):
    """k, c, c_f as given reach MuJoCo (wall_parameters: K d/R = k, B/R = c, friction B_t/R_t = c_f);
    the step ratios are (h²k + 2hc)·nᵀAn/4 and h·c_f·λ_max(PAP)/2, A = J_x H⁻¹ J_xᵀ computed here,
    the worst wall of a corner; no friction ratio without friction; none for the stiff wall."""
    n = np.array([-0.8, 0.36, -0.48]) / np.linalg.norm([-0.8, 0.36, -0.48])
    tilted = Constraint(a465, Plane(n, START))
    q0 = a465.inverse_kinematics(START)
    k, c, cf, h = 2e6, 300.0, 800.0, 2e-4
    plant = MujocoContactPlant(a465, tilted, q0, h=h, friction=0.1, stiffness=k, damping=c, friction_damping=cf)
    assert plant.kelvin_voigt == (k, c, cf)
    w = plant.wall_parameters()
    assert w["stiffness"] == pytest.approx(k, rel=1e-9) and w["damping"] == pytest.approx(c, rel=1e-9)
    assert w["friction_damping"] == pytest.approx(cf, rel=1e-9)
    A, (an,) = _inverse_inertia_along(a465, q0, [n])
    P = np.eye(3) - np.outer(n, n)
    r = plant.kelvin_voigt_step_ratios(q0)
    assert r["normal"] == pytest.approx((h * h * k + 2 * h * c) * an / 4, rel=1e-9)
    assert r["friction"] == pytest.approx(h * cf * np.linalg.eigvalsh(P @ A @ P)[-1] / 2, rel=1e-9)
    # a sphere: its normal at x(q); frictionless: the normal ratio only
    ball = Sphere(START + np.array([0.12, 0.0, 0.09]), 0.15)
    sp = MujocoContactPlant(a465, Constraint(a465, ball), q0, h=h, stiffness=k, damping=c)
    nb = ball.gradient(START)[0]
    _, (anb,) = _inverse_inertia_along(a465, q0, [nb / np.linalg.norm(nb)])
    assert sp.kelvin_voigt_step_ratios(q0) == {"normal": pytest.approx((h * h * k + 2 * h * c) * anb / 4, rel=1e-9)}
    assert sp.kelvin_voigt == (k, c, c) and sp.wall_parameters()["damping"] == pytest.approx(c, rel=1e-9)
    corner = PlaneSet([[-1, 0, 0], [0, 0, 1]], [[0.626, 0, 0], [0, 0, 0.55]])
    cp = MujocoContactPlant(a465, Constraint(a465, corner), a465.inverse_kinematics(np.array([0.626, 0, 0.55])),
                            h=h, stiffness=k, damping=c)
    qc = cp.q
    _, ans = _inverse_inertia_along(a465, qc, [np.array([-1.0, 0, 0]), np.array([0, 0, 1.0])])
    assert cp.kelvin_voigt_step_ratios(qc)["normal"] == pytest.approx((h * h * k + 2 * h * c) * max(ans) / 4, rel=1e-9)
    assert MujocoContactPlant(a465, tilted, q0).kelvin_voigt_step_ratios(q0) == {}
    assert MujocoContactPlant(a465, None, q0, stiffness=k).kelvin_voigt_step_ratios(q0) == {}
    # default damping of build_mujoco_model's Kelvin–Voigt wall: 5000 N·s/m
    m, _ = build_mujoco_model(a465, WALL, stiffness=1e7)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")
    A_hat = m.body_invweight0[m.geom_bodyid[tip], 0]
    assert m.pair_solref[0][1] == pytest.approx(-5000.0 * (1 - KV_IMPEDANCE) * A_hat, rel=1e-12)
    assert m.opt.impratio == KV_IMPRATIO


def test_stiff_wall_parameters_from_solref_and_solimp(a465):
    """wall_parameters of the stiff wall from MuJoCo's definitions: K = 1/(d_w² t_c² ζ²), B = 2/(d_w t_c)
    with t_c ≥ 2h (refsafe), R = (1 − d)/d·Â, d clamped to 0.9999; friction rows R/impratio with the
    friction solref, or the contact's when it is (0, 0); no friction entries when frictionless."""
    cons = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)

    def expect(p, tc, zeta, d, dw, ftc=None):
        m = p.model
        tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")
        R = (1 - d) / d * m.body_invweight0[m.geom_bodyid[tip], 0]
        K, B = 1 / (dw * dw * tc * tc * zeta * zeta), 2 / (dw * tc)
        out = {"stiffness": K * d / R, "damping": B / R, "inertance": 1 / R}
        if ftc is not None:
            out |= {"friction_damping": 2 / (dw * ftc) / (R / m.opt.impratio), "friction_inertance": m.opt.impratio / R}
        return out

    p = MujocoContactPlant(a465, cons, q0, solref=(0.004, 0.7), solimp=(0.95, 0.99, 0.001, 0.5, 2.0))
    assert p.wall_parameters() == pytest.approx(expect(p, 0.004, 0.7, 0.95, 0.99), rel=1e-12)
    p = MujocoContactPlant(a465, cons, q0, h=1e-3, solref=(5e-4, 0.7), solimp=(0.99999, 0.999995, 0.001, 0.5, 2.0),
                           friction=0.1)
    assert p.wall_parameters() == pytest.approx(expect(p, 2e-3, 0.7, 0.9999, 0.9999, ftc=2e-3), rel=1e-12)
    p = MujocoContactPlant(a465, cons, q0, solref=(0.004, 0.7), friction=0.1, friction_solref=(0.01, 1.0))
    assert p.wall_parameters() == pytest.approx(expect(p, 0.004, 0.7, 0.99, 0.999, ftc=0.01), rel=1e-12)
    assert MujocoContactPlant(a465, None, q0).wall_parameters() == {}
    # MuJoCo's direct format whenever solref[0] ≤ 0: (0, −b) is a damper without a spring, for the
    # contact and for the friction rows (a friction solref that is not (0, 0) is the friction rows' own)
    p = MujocoContactPlant(a465, cons, q0, solref=(0.0, -300.0), friction=0.1, friction_solref=(0.0, -200.0))
    w = p.wall_parameters()
    mm = p.model
    tip = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")
    R = (1 - 0.99) / 0.99 * mm.body_invweight0[mm.geom_bodyid[tip], 0]
    assert w["stiffness"] == 0.0 and w["damping"] == pytest.approx(300.0 / 0.999 / R, rel=1e-12)
    assert w["friction_damping"] == pytest.approx(200.0 / 0.999 / (R / mm.opt.impratio), rel=1e-12)


# ---------------------------------------------------------------------------------------------- messages
def test_every_error_message_of_the_mujoco_plant(a465, tmp_path, monkeypatch):
    q0 = a465.inverse_kinematics(START)
    cons = Constraint(a465, WALL)

    def raises(fn, *a, **kw):
        with pytest.raises(ModelError) as ei:
            fn(*a, **kw)
        return str(ei.value)

    b = build_mujoco_model
    assert raises(b, a465, WALL, integrator="euler") == (
        "MuJoCo integrator 'euler' is not supported; choose one of ['implicitfast', 'RK4']")
    assert raises(b, a465, WALL, h=0.0) == "MuJoCo timestep h must be positive (got 0.0)"
    assert raises(b, a465, WALL, tip_radius=0.0) == "tool-tip radius must be positive (got 0.0)"
    assert raises(b, a465, WALL, friction=-0.1) == "contact friction coefficient must be ≥ 0 (got -0.1)"
    tail = " is out of range ({}; friction_damping > 0 when friction > 0)"
    for kw, what in (({"stiffness": 0.0}, "stiffness = 0.0" + tail.format("> 0")),
                     ({"stiffness": np.inf}, "stiffness = inf" + tail.format("> 0")),
                     ({"stiffness": 1e6, "damping": -1.0}, "damping = -1.0" + tail.format("≥ 0")),
                     ({"stiffness": 1e6, "damping": np.nan}, "damping = nan" + tail.format("≥ 0")),
                     ({"stiffness": 1e6, "friction": 0.1, "friction_damping": 0.0},
                      "friction_damping = 0.0" + tail.format("≥ 0")),
                     ({"stiffness": 1e6, "friction": 0.1, "damping": 0.0}, "friction_damping = 0.0" + tail.format("≥ 0"))):
        assert raises(b, a465, WALL, **kw) == "Kelvin–Voigt wall: " + what, kw
    # at their bounds: accepted
    for kw in ({"stiffness": 0.5, "damping": 0.0}, {"stiffness": 0.5, "damping": 0.5},
               {"stiffness": 1e6, "friction": 0.1, "friction_damping": 0.5}, {"stiffness": 1e6, "friction_damping": 0.0},
               {"friction": 0.0}):
        b(a465, WALL, **kw)
    # the URDF
    for source in (None, "built in memory", str(tmp_path / "missing.urdf"), a465.source.replace(".urdf", ".yaml")):
        r = a465.copy()
        r.source = source
        assert raises(b, r, WALL) == (f"a465_3dof: the MuJoCo plant loads the robot's URDF, but the model's source "
                                      f"{source!r} is not a URDF file")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    r = a465.copy()
    r.source = str(bad)
    assert raises(b, r, WALL).startswith(f"MuJoCo cannot load {bad}: ")
    extra = _a465_variant(tmp_path, a465, '<joint name="tool_mount" type="fixed">',
                          '<joint name="tool_mount" type="revolute"><axis xyz="0 0 1"/>'
                          '<limit lower="-1" upper="1" effort="1" velocity="1"/>')
    assert raises(b, extra, WALL) == ("a465_3dof: MuJoCo joint 'tool_mount' is not in the Pinocchio model "
                                      "(['joint1', 'joint2', 'joint3'])")
    slide = _a465_variant(tmp_path, a465, '<joint name="joint3" type="revolute">', '<joint name="joint3" type="prismatic">')
    assert raises(b, slide, WALL) == "a465_3dof: joint 'joint3' is not a hinge in MuJoCo"
    fixed = _a465_variant(tmp_path, a465, '<joint name="joint3" type="revolute">', '<joint name="joint3" type="fixed">')
    assert raises(b, fixed, WALL) == "a465_3dof: joints ['joint3'] of the Pinocchio model are missing in MuJoCo's model"
    base = load_robot("a465_3dof", contact_frame="base_link")
    assert raises(b, base, WALL) == "a465_3dof: contact frame 'base_link' is fixed to the world"
    massless = a465.copy()
    massless.model.inertias[3] = pin.Inertia.Zero()
    assert raises(b, massless, None).startswith("MuJoCo cannot compile the model of a465_3dof: ")
    for surf, what in ((Sphere([0.8, 0, 0.5], 0.005), "sphere"), (Cylinder([0.8, 0, 0.5], [0, 0, 1], 0.005), "cylinder")):
        assert raises(b, a465, surf) == (f"{what} surface radius 0.005 m must exceed the tool-tip radius 0.005 m")
    assert raises(b, a465, Cylinder([0.7, 0.0, 0.3], [0, 0, 1], 0.3, outside=False)).startswith(
        "the MuJoCo plant cannot represent a cylinder with the robot inside (a bore): MuJoCo's primitive geoms are "
        "solids that collide from outside, and a mesh collides as its convex hull (a solid), so the tip would be "
        "expelled from the hollow; use plant.type rigid or compliant for ")

    class Saddle(Surface):  # a surface type MuJoCo has no geom for
        m = 1

        def value(self, x):
            return np.array([x[0] * x[1]])

        def gradient(self, x):
            return np.array([[x[1], x[0], 0.0]])

        def hessian(self, x):
            return np.zeros((1, 3, 3))

        def describe(self):
            return "a saddle"

    assert raises(M._walls, Saddle()) == ("the MuJoCo plant supports planes, and spheres and cylinders with the robot "
                                          "outside, not a saddle")
    # the plant's own checks
    other = a465.copy()
    assert raises(MujocoContactPlant, other, cons, q0) == "the plant's constraint must be built on the plant's own robot model"
    assert raises(MujocoContactPlant, a465, cons, q0, coulomb_model="viscous") == (
        "coulomb_model must be 'tanh' or 'frictionloss' (got 'viscous')")
    assert raises(MujocoContactPlant, a465, cons, q0, coulomb_velocity=0.0) == "coulomb_velocity must be positive (got 0.0)"
    shifted = _a465_variant(tmp_path, a465, '<origin xyz="0 0 0" rpy="0 0 0"/>',
                            '<origin xyz="0 0 2.345678912e-6" rpy="0 0 0"/>')
    q0 = q0 + np.array([0.013, -0.021, 0.017])  # a pose whose contact point has all its digits
    mm, _ = build_mujoco_model(shifted, WALL)
    dd = mujoco.MjData(mm)
    dd.qpos[:] = q0
    mujoco.mj_forward(mm, dd)
    x_mj = dd.geom_xpos[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_GEOM, "forcectl_tool_tip")]
    assert abs(x_mj[2] - a465.contact_point(q0)[2] - 2.345678912e-6) < 1e-12
    sc = Constraint(shifted, WALL)
    assert raises(MujocoContactPlant, shifted, sc, q0) == (
        f"a465_3dof: MuJoCo places the contact point at {np.round(x_mj, 9).tolist()} m, Pinocchio at "
        f"{np.round(a465.contact_point(q0), 9).tolist()} m (q0 = {np.round(q0, 6).tolist()})")
    MujocoContactPlant(shifted, sc, q0, check_tolerance=3e-6)  # within a looser tolerance
    q0 = a465.inverse_kinematics(START)
    # H: checked to tol · max(1, max|H|) (max|H| = 1.30 kg·m² at q0)
    off = a465.copy()
    cons_off = Constraint(off, WALL)
    for delta, fails in ((1.0e-3, False), (1.6e-3, True)):
        monkeypatch.setattr(off, "inertia", lambda q, d=delta: a465.inertia(q) + d)
        if fails:
            assert raises(MujocoContactPlant, off, cons_off, q0, check_tolerance=1e-3) == (
                f"a465_3dof: MuJoCo's mass matrix differs from Pinocchio's by {delta:.3g} kg·m² at q0: the inertias "
                f"were not carried over")
        else:
            MujocoContactPlant(off, cons_off, q0, check_tolerance=1e-3)
    k, c = 1e7, 5000.0
    msg = raises(MujocoContactPlant, a465, cons, q0, h=1e-3, friction=0.1, stiffness=k, damping=c, friction_damping=6000.0)
    got = re.fullmatch(r"Kelvin–Voigt wall \(k = 1e\+07 N/m, c = 5000 N·s/m, c_f = 6000 N·s/m\): MuJoCo's step "
                       r"h = 0\.001 s is too long for it at q0 \(MuJoCo integrates the contact force explicitly; "
                       r"step ratios normal (\d\.\d\d), friction (\d\.\d\d) must be < 1\): use h ≤ (\S+) s or a softer wall",
                       msg)
    assert got, msg
    A, (an,) = _inverse_inertia_along(a465, q0, [np.array([-1.0, 0, 0])])
    normal = (1e-6 * k + 2e-3 * c) * an / 4
    P = np.eye(3) - np.outer([1.0, 0, 0], [1.0, 0, 0])
    friction = 1e-3 * 6000.0 * np.linalg.eigvalsh(P @ A @ P)[-1] / 2
    assert float(got.group(1)) == round(normal, 2) and float(got.group(2)) == round(friction, 2)
    assert got.group(3) == f"{0.9 * 1e-3 / max(normal, friction):.2g}"


def test_without_mujoco_the_message_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(DependencyError) as ei:
        M.import_mujoco()
    msg = str(ei.value)
    assert msg.startswith("the MuJoCo plant (plant.type: mujoco, --plant mujoco) needs the 'mujoco' package, "
                          "which is not installed (")
    assert msg.endswith("): pip install 'forcectl[mujoco]'")
