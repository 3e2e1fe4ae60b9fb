"""The compliant, unilateral contact plant (plants/compliant.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.errors import ModelError, ScenarioError
from forcectl.sim.experiment import run
from forcectl.plants.compliant import CompliantContactPlant, critical_damping
from forcectl.plants.rigid import RigidContactPlant
from forcectl.model.robot import load_robot
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Constraint, Plane

WALL = Plane(normal=[-1.0, 0.0, 0.0], point=[0.626, 0.0, 0.0])
T = 0.007


def _robot():
    r = load_robot("a465_3dof")
    c = Constraint(r, WALL)
    q0 = r.inverse_kinematics(np.array([0.626, 0.0, 0.585]), branch="elbow_up")
    return r, c, q0


def test_contact_law_pushes_never_pulls_and_friction_opposes_sliding():
    r, c, q0 = _robot()
    p = CompliantContactPlant(r, c, q0, stiffness=1e6, damping=2e3, friction=0.2, friction_velocity=1e-3)
    n = np.array([-1.0, 0.0, 0.0])  # ∇ψ: out of the wall, toward the robot
    # 1 mm inside, at rest: λ = kδ, pushing the robot out along ∇ψ
    lam, phi, F = p.contact_force(np.array([0.627, 0.0, 0.5]), np.zeros(3))
    assert phi[0] == pytest.approx(-1e-3)
    assert lam[0] == pytest.approx(1e3)
    assert F == pytest.approx(1e3 * n)
    # separated: nothing
    lam, phi, F = p.contact_force(np.array([0.620, 0.0, 0.5]), np.array([1.0, 0.0, 0.0]))
    assert lam[0] == 0.0 and np.all(F == 0.0)
    # inside but rebounding fast (kδ + cδ̇ < 0): no pulling, λ = 0
    lam, _, F = p.contact_force(np.array([0.6261, 0.0, 0.5]), np.array([-0.1, 0.0, 0.0]))
    assert lam[0] == 0.0 and np.all(F == 0.0)
    # sliding at 10 mm/s along +y while pressed: friction −μλ·v/√(v²+v_ε²) on the robot, opposing y
    lam, _, F = p.contact_force(np.array([0.627, 0.0, 0.5]), np.array([0.0, 0.01, 0.0]))
    assert F[0] == pytest.approx(-lam[0])
    assert F[1] == pytest.approx(-0.2 * lam[0] * 0.01 / math.sqrt(0.01 ** 2 + 1e-6))
    assert F[2] == 0.0


def test_stiff_wall_approaches_the_rigid_plant():
    """Open loop, the same held torques g(q0) − J_φᵀ(40 + 20 sin 4πt): λ of the compliant plant → λ of the rigid
    one as k grows (0.2 s ≤ t ≤ 1 s, damping ratio 0.2 of the contact mode)."""
    r0, c0, q0 = _robot()
    J = c0.jacobian(q0)
    G = r0.gravity(q0)

    def tau(t: float) -> np.ndarray:
        return G - J.T @ np.array([40.0 + 20.0 * math.sin(4 * math.pi * t)])

    def lam_series(make) -> np.ndarray:
        p = make()
        out = []
        for i in range(143):
            p.step(tau(i * T), T)
            out.append(p.truth().lam[0])
        return np.array(out[29:])

    def rigid():
        r, c, q = _robot()
        return RigidContactPlant(r, c, q, h=1e-3, tau0=tau(0.0))

    def compliant(k: float, h: float):
        def make():
            r, c, q = _robot()
            return CompliantContactPlant(r, c, q, h=h, stiffness=k, damping=critical_damping(r, c, q, k, 0.2),
                                         friction=0.1, tau0=tau(0.0))
        return make

    lr = lam_series(rigid)
    err = {k: np.abs(lam_series(compliant(k, h)) - lr).max() for k, h in [(1e6, 5e-4), (1e7, 5e-4), (1e9, 1e-4)]}
    assert err[1e6] < 1.0  # N, of a 20–60 N push
    assert err[1e7] < 0.1
    assert err[1e9] < 1e-3
    assert err[1e9] < err[1e7] < err[1e6]


def _pull_away(t_end: float = 17.9):
    """Static point on the wall with λ_d = 5 + 20 sin(π(t − 15)) N: negative half the time (the controller
    pulls), so the tool leaves the wall and comes back."""
    return load_scenario("a465-paper", [
        f"timing.t_end={t_end}", "reference.path={type: point, point: [0.626, 0.0, 0.585]}",
        "reference.force={type: sine, mean: 5.0, amplitude: 20.0, period: 2.0}",
        "plant={type: compliant, stiffness: 1.0e7, damping: 5000.0, friction: 0.1}"])


def test_contact_loss_and_recontact_run_to_the_end_without_nan():
    res = run(scenario=_pull_away())
    assert res.status == "ok"
    assert res.t[-1] == pytest.approx(17.9, abs=T)
    for name, a in res.signals.items():
        if name not in ("V", "norm_x"):
            assert np.all(np.isfinite(a)), name
    kinds = [e["kind"] for e in res.events]
    assert "contact_lost" in kinds and "contact_made" in kinds
    lost = [e["t"] for e in res.events if e["kind"] == "contact_lost" and e["t"] > 16.0]
    made = [e["t"] for e in res.events if e["kind"] == "contact_made" and e["t"] > 16.5]
    assert lost and made and made[0] > lost[0]  # it left (λ_d < 0 from t = 16.08 s) and came back
    assert res["phi"].max() > 5e-3  # it really went away (m)
    assert res["lambda"].min() >= 0.0  # never pulls
    sep = (res.t > lost[0] + 0.02) & (res.t < made[0] - 0.02)
    assert np.all(res["lambda"][sep] == 0.0)
    assert np.all(res["F"][sep] == 0.0)


def test_bad_compliant_input_names_the_key():
    for override, key in [("plant={type: compliant, stiffness: -1.0e6}", "plant.stiffness"),
                          ("plant={type: compliant, damping: -1}", "plant.damping"),
                          ("plant={type: compliant, friction: -0.1}", "plant.friction"),
                          ("plant={type: compliant, h: 0.002}", "timing.T"),
                          ("plant={type: compliant, stiffnes: 1.0e6}", "plant.stiffnes")]:
        with pytest.raises(ScenarioError) as exc:
            load_scenario("a465-paper", [override])
        assert key in [p for p, _ in exc.value.problems], (override, exc.value.problems)
    r, c, q0 = _robot()
    with pytest.raises(ModelError, match="stiffness"):
        CompliantContactPlant(r, c, q0, stiffness=-1.0)
    with pytest.raises(ModelError, match="whole multiple"):
        CompliantContactPlant(r, c, q0, h=5e-4).step(np.zeros(3), 0.0012)


def test_truth_reports_penetration_as_drift_not_distance():
    r, c, q0 = _robot()
    qa = r.inverse_kinematics(np.array([0.5, 0.0, 0.585]), branch="elbow_up")
    p = CompliantContactPlant(r, c, qa)
    s = p.truth()
    assert s.phi[0] == pytest.approx(0.126, abs=1e-9)  # signed distance
    assert s.extra["drift"] == 0.0 and s.lam[0] == 0.0


def test_plane_fast_path_is_the_general_law():
    """The scalar path for a plane and the general m-constraint path give the same run (pull-away scenario:
    contact, friction, loss, impacts): q within 1e-8 rad, λ within 1e-3 N, identical events."""
    from forcectl.sim.experiment import build

    runs = []
    for general in (False, True):
        exp = build(_pull_away(t_end=17.7))
        if general:
            p = exp.plant
            p._accel = CompliantContactPlant._accel.__get__(p)
            p._plane = False
        runs.append(exp.simulate())
    a, b = runs
    assert np.abs(a["q"] - b["q"]).max() < 1e-8
    assert np.abs(a["lambda"] - b["lambda"]).max() < 1e-3
    assert [(round(e["t"], 6), e["kind"]) for e in a.events] == [(round(e["t"], 6), e["kind"]) for e in b.events]
