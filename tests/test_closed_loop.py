"""The paper's controller in closed loop: the sign test, convergence, generic n and m, divergence."""
from __future__ import annotations

import json

import numpy as np
import pytest

from forcectl.control import HybridObserverController, ObserverGains
from forcectl.errors import DivergenceError
from forcectl.sim.experiment import PaperReference, run
from forcectl.sim.loop import simulate
from forcectl.plants.rigid import RigidContactPlant
from forcectl.task.reference import ConstantForce, JointReference, SegmentPath
from forcectl.results.result import compute_metrics
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Constraint, Plane

from conftest import make_planar


@pytest.mark.parametrize("lam_d", [10.0, 80.0])
def test_static_equilibrium_gives_lambda_d(lam_d):
    """The sign test: held at a point of the wall with constant λ_d, λ → λ_d and τ → g − J_φᵀλ_d.

    The plant starts with zero torque: under gravity alone the arm leans on the wall with ≈ 45 N,
    so reaching 10 N (pull back) or 80 N (push harder) needs the controller's −J_φᵀ(λ_d − k_fΔF)
    term with the right sign.
    """
    sc = load_scenario("a465-paper", [
        "reference.path={type: point, point: [0.626, 0.0, 0.585]}",
        f"reference.force={{type: constant, value: {lam_d}}}",
        "initial.hold_torque=false", "timing.t_end=19.0",
    ])
    res = run(scenario=sc)
    lam = res["lambda"][:, 0]
    assert abs(lam[0] - lam_d) > 30.0  # the start is far from λ_d: the test is not trivially satisfied
    assert abs(lam[-1] - lam_d) < 1e-3
    tail = res.t > 18.0
    assert np.abs(lam[tail] - lam_d).max() < 2e-3
    from forcectl.model.robot import load_robot

    r = load_robot("a465_3dof")
    q = res["q"][-1]
    J = Constraint(r, Plane([-1, 0, 0], [0.626, 0, 0])).jacobian(q)
    tau_eq = r.gravity(q) - J.T @ np.array([lam_d])
    assert np.abs(res["tau"][-1] - tau_eq).max() < 1e-2
    # the push is along +x (into the wall x = 0.626 from the robot's side)
    assert res["F"][-1][0] == pytest.approx(lam_d, abs=1e-3)


def test_reference_scenario_converges(tmp_path):
    """Shortened a465-paper (6 s of the circle): after the 2 s transient the issue's bounds hold."""
    sc = load_scenario("a465-paper", ["timing.t_end=21.0"])
    res = run(scenario=sc, out=tmp_path / "ref")
    m = res.metrics
    assert m["rms_q_tilde"] < 1e-4
    assert m["rms_z"] < 1e-4
    assert m["rms_delta_lambda"] < 0.05
    assert m["max_abs_phi"] < 1e-6
    # the observer converges from z(0) = 0.01 rad per joint
    z = res.z
    assert np.allclose(np.abs(z[0]), 0.01, atol=1e-12)
    assert np.abs(z[res.t > 17.0]).max() < 1e-4
    # the files of the run folder
    for f in ("timeseries.csv", "metrics.json", "scenario.yaml", "fig2.png", "fig3.png"):
        assert (tmp_path / "ref" / f).is_file()
    doc = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    assert doc["metrics"]["rms_z"] == pytest.approx(m["rms_z"])


def test_timeseries_columns_exactly(tmp_path):
    sc = load_scenario("a465-paper", ["timing.t_end=15.1"])
    run(scenario=sc, out=tmp_path, figures=False)
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    n = 3
    expected = (["t"] + [f"q{i}" for i in range(1, n + 1)] + [f"qd{i}" for i in range(1, n + 1)]
                + [f"qhat{i}" for i in range(1, n + 1)] + [f"qdot{i}" for i in range(1, n + 1)]
                + [f"qdot_o{i}" for i in range(1, n + 1)]
                + ["x", "y", "z", "xd", "yd", "zd", "lambda", "lambda_d", "phi"] + [f"tau{i}" for i in range(1, n + 1)])
    assert header[: len(expected)] == expected
    # later issues' columns follow: the sensor's force, the contact force in world axes, its tangential
    # magnitude, the desired force along the current normal, encoder readings, Lyapunov
    assert header[len(expected):] == ["lambda_meas", "Fx", "Fy", "Fz", "F_t", "Fdx", "Fdy", "Fdz",
                                      "q_meas1", "q_meas2", "q_meas3", "V", "norm_x"]


def test_planar_arm_on_a_line_converges(planar_urdf):
    """Generic n = 2, m = 1: a planar arm pushes on the line x = 0.5 m and slides along it."""
    rc, rp = make_planar(planar_urdf), make_planar(planar_urdf)
    line = Plane([-1, 0, 0], [0.5, 0, 0])
    cc, cp = Constraint(rc, line), Constraint(rp, line)
    path = SegmentPath([0.5, 0, 0.2], [0.5, 0, 0.4], 0.0, 4.0, back=True)
    jref = JointReference(rc, path)
    force = ConstantForce(10.0)
    T = 0.005
    q0 = jref(0.0)[0]
    ctrl = HybridObserverController(rc, cc, jref, force, ObserverGains(Lambda=20, K_R=3, k_d=100, k_f=10, xi=0.001, beta=10),
                                    T, q_hat0=q0 - 0.01)
    plant = RigidContactPlant(rp, cp, q0, h=1e-3, tau0=rp.gravity(q0) - cp.jacobian(q0).T @ force(0.0))
    res = simulate(controller=ctrl, plant=plant, reference=PaperReference(jref, force), t_start=0.0, t_end=4.0,
                   meta={"metrics_from": 1.0})
    m = compute_metrics(res)
    assert m["rms_q_tilde"] < 1e-4 and m["rms_z"] < 1e-4
    assert m["rms_delta_lambda"] < 0.05 and m["max_abs_phi"] < 1e-6
    assert res["x"][-1][2] == pytest.approx(0.2, abs=1e-4)  # back at the start of the segment


def test_free_motion_controller_m0_tracks(a465):
    """m = 0: the same law with Q = I is the observer-based tracking controller in free space."""
    from forcectl.task.reference import JointQuintic

    rc, rp = a465, a465.copy()
    q_a, q_b = np.array([0.0, 0.2, 0.8]), np.array([0.3, 0.5, 1.0])
    ref = JointQuintic(q_a, q_b, 0.0, 2.0)
    ctrl = HybridObserverController(rc, None, ref, None, ObserverGains(Lambda=20, K_R=20, k_d=60), 0.007, q_hat0=q_a - 0.01)
    q, v = q_a.copy(), np.zeros(3)
    h = 0.001
    for k in range(int(3.0 / 0.007)):
        tau = ctrl.update(k * 0.007, q, np.zeros(0))
        for _ in range(7):  # semi-implicit Euler of the free robot (no contact)
            a = rp.forward_dynamics(q, v, tau - rp.damping * v)
            v = v + h * a
            q = q + h * v
    assert np.abs(q - q_b).max() < 1e-4
    assert np.abs(ctrl.z).max() < 1e-4


def test_paper_gains_stop_with_a_clear_message(tmp_path):
    sc = load_scenario("a465-paper-gains")
    with pytest.raises(DivergenceError) as exc:
        run(scenario=sc, out=tmp_path, figures=False)
    e = exc.value
    assert 15.0 < e.time < 15.5  # "within about 0.2 s"
    # the message names the checks that failed, with numbers, and gains that pass them all
    assert "failed r_dynamics, frozen" in e.hint and "needs > 70" in e.hint and "try K_R = " in e.hint
    assert e.result is not None and e.result.t[-1] == pytest.approx(e.time)
    assert (tmp_path / "timeseries.csv").is_file() and (tmp_path / "metrics.json").is_file()
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["meta"]["status"] == "diverged" and doc["meta"]["divergence"]["quantity"] == e.quantity


def test_two_constraints_corner_m2(a465):
    """Generic m = 2: the A465 slides along the corner of the wall x = 0.626 and the floor z = 0.55,
    pushing on both (λ_d = (20, 10) N); n − m = 1 free direction."""
    from forcectl.task.reference import ConstantForce
    from forcectl.task.surfaces import PlaneSet

    corner = PlaneSet([[-1, 0, 0], [0, 0, 1]], [[0.626, 0, 0], [0, 0, 0.55]])
    rc, rp = a465, a465.copy()
    cc, cp = Constraint(rc, corner), Constraint(rp, corner)
    path = SegmentPath([0.626, -0.03, 0.55], [0.626, 0.03, 0.55], 0.0, 3.0)
    jref = JointReference(rc, path, branch="elbow_up")
    force = ConstantForce([20.0, 10.0])
    q0 = jref(0.0)[0]
    ctrl = HybridObserverController(rc, cc, jref, force, ObserverGains(Lambda=20, K_R=20, k_d=60, k_f=10, xi=0.001, beta=10),
                                    0.007, q_hat0=q0 - 0.01)
    plant = RigidContactPlant(rp, cp, q0, tau0=rp.gravity(q0) - cp.jacobian(q0).T @ force(0.0))
    res = simulate(controller=ctrl, plant=plant, reference=PaperReference(jref, force), t_start=0.0, t_end=3.5,
                   meta={"metrics_from": 1.0})
    m = compute_metrics(res)
    assert res["lambda"].shape[1] == 2
    assert np.abs(res["lambda"][-1] - [20.0, 10.0]).max() < 1e-2
    assert m["rms_delta_lambda"] < 0.05 and m["rms_z"] < 1e-4 and m["max_abs_phi"] < 1e-6
    assert res["x"][-1][1] == pytest.approx(0.03, abs=1e-4)


def test_rigid_plant_logs_when_lambda_turns_negative(a465, paper_plane):
    """Pulling away from the wall makes λ < 0 (a real contact would separate): an event is logged."""
    q0 = a465.inverse_kinematics(np.array([0.626, 0.0, 0.585]))
    cons = Constraint(a465, paper_plane)
    J = cons.jacobian(q0)
    plant = RigidContactPlant(a465, cons, q0, tau0=a465.gravity(q0) - J.T @ np.array([5.0]))
    assert plant.measure().force[0] == pytest.approx(5.0, abs=1e-6) and not plant.events
    plant.step(a465.gravity(q0) + J.T @ np.array([20.0]), 0.01)  # pull: +J_φᵀ moves away from the wall
    assert plant.measure().force[0] == pytest.approx(-20.0, rel=1e-3)
    assert [e.kind for e in plant.events] == ["lambda_negative"]
    plant.step(a465.gravity(q0) - J.T @ np.array([5.0]), 0.01)
    assert [e.kind for e in plant.events] == ["lambda_negative", "lambda_positive"]
    assert np.all(np.isfinite(plant.q))
