"""Identification (forcectl.ident): regressor, base parameters, filter, excitation, consistent fit, CLI."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
import yaml

from forcectl.errors import IdentificationError, ModelError, ScenarioError
from forcectl.ident.excitation import ExcitationLimits, FourierTrajectory, design_excitation
from forcectl.ident.filtering import ZeroPhaseFilter, centre_held
from forcectl.ident.fit import (RunData, apply_parameters, consistent_fit, identified_parameters, identify, run_data)
from forcectl.ident.regressor import base_parameters, parameter_vector, regressor, stacked_regressor
from forcectl.model.inertia import pseudo_inertia
from forcectl.model.model_error import apply_model_error
from forcectl.model.robot import load_robot, robot_parameters

TESTBED = SimpleNamespace(mass=1.15, inertia=1.15, com=1.0, armature=0.8, damping=1.5, coulomb=1.0, perturb=None)


@pytest.fixture(scope="module")
def robot():
    return load_robot("a465_3dof")


@pytest.fixture(scope="module")
def true_robot(robot):
    return apply_model_error(robot, TESTBED)[0]


def _states(rng, robot, N):
    q = rng.uniform(robot.lower * 0.8, robot.upper * 0.8, size=(N, robot.n))
    return q, rng.standard_normal((N, robot.n)), rng.standard_normal((N, robot.n))


def test_regressor_is_the_model(robot, true_robot):
    """Y π = H q̈ + C q̇ + g (RNEA, armature included) + D q̇ + F_c tanh(q̇/v_c), stated independently."""
    rng = np.random.default_rng(0)
    pi = parameter_vector(true_robot)
    for q, v, a in zip(*_states(rng, robot, 5)):
        expected = (true_robot.inertia(q) @ a + true_robot.coriolis(q, v) @ v + true_robot.gravity(q)
                    + true_robot.damping * v + true_robot.coulomb_friction * np.tanh(v / 1e-3))
        assert np.allclose(regressor(robot, q, v, a) @ pi, expected, rtol=1e-12, atol=1e-10)


def test_base_parameters_give_the_same_torques(robot):
    """W π = W₁ β(π) for any π at states not used to find the base (the combinations are structural)."""
    base = base_parameters(robot)
    assert base.r == 22 and base.p == 39  # 3R A465: 15 inertial (with armature) + 1 armature + 6 friction
    rng = np.random.default_rng(5)
    W = stacked_regressor(robot, *_states(rng, robot, 20))
    for _ in range(3):
        pi = rng.standard_normal(base.p)
        assert np.allclose(W @ pi, base.columns(W) @ base.beta(pi), rtol=1e-11, atol=1e-11)
    assert np.linalg.matrix_rank(base.columns(W)) == base.r
    assert np.allclose(base.matrix @ pi, base.beta(pi))
    # the combination in words matches K: the first one of the A465 is joint 1's total inertia about its axis
    assert base.combinations()[0].startswith("Izz_1") and "armature_1" in base.combinations()[0]


def test_zero_phase_filter_has_no_delay():
    """The derivatives of a slow sine through the filter equal the analytic ones (no phase lag)."""
    T = 0.007
    t = np.arange(0, 20, T)
    w = 2 * np.pi * 0.3
    q = np.sin(w * t)[:, None]
    qf, qd, qdd = ZeroPhaseFilter(cutoff=10.0).derivatives(q, T)
    mid = slice(300, -300)
    assert np.max(np.abs(qd[mid, 0] - w * np.cos(w * t[mid]))) < 1e-3 * w
    assert np.max(np.abs(qdd[mid, 0] + w * w * np.sin(w * t[mid]))) < 1e-3 * w * w
    with pytest.raises(ModelError, match="cutoff"):
        ZeroPhaseFilter(cutoff=80.0).lowpass(q, T)  # above the Nyquist frequency of 7 ms
    tau = np.array([[1.0], [3.0], [5.0]])
    assert np.allclose(centre_held(tau)[:, 0], [1.0, 2.0, 4.0])


def test_fourier_trajectory_starts_at_rest_and_differentiates(robot):
    rng = np.random.default_rng(2)
    tr = FourierTrajectory.at_rest(0.2, [0.0, 0.3, 1.0], rng.standard_normal((3, 3)), rng.standard_normal((3, 3)))
    q, qd, qdd = tr.sample(np.array([0.0, tr.period]))
    assert np.allclose(qd, 0, atol=1e-12) and np.allclose(qdd, 0, atol=1e-12)  # at rest, periodic
    assert np.allclose(q[0], q[1])
    t = np.linspace(0.3, 4.0, 7)
    h = 1e-5
    qp, qdp, _ = tr.sample(t + h)
    qm, qdm, _ = tr.sample(t - h)
    q, qd, qdd = tr.sample(t)
    assert np.allclose((qp - qm) / (2 * h), qd, atol=1e-7)
    assert np.allclose((qdp - qdm) / (2 * h), qdd, atol=1e-6)


def test_excitation_stays_within_every_limit(robot):
    """The designed excitation checked independently at 1 ms: joint limits less the margin, velocity, the
    nominal model's torque (H q̈ + C q̇ + g + D q̇ + F_c sgn q̇) and the clearance from the wall."""
    from forcectl.task.surfaces import Constraint, make_surface

    limits = ExcitationLimits()
    wall = Constraint(robot, make_surface({"type": "plane", "normal": [-1.0, 0.0, 0.0], "point": [0.626, 0.0, 0.0]}))
    d = design_excitation(robot, frequency=0.2, harmonics=3, offset=[0.0, 0.0, 1.5708], limits=limits,
                          constraint=wall, grid=30, maxiter=15)
    assert d.check["ok"] and d.condition < d.condition_start
    t = np.arange(0.0, d.trajectory.period, 1e-3)
    q, qd, qdd = d.trajectory.sample(t)
    assert np.all(q >= robot.lower + limits.position_margin) and np.all(q <= robot.upper - limits.position_margin)
    vmax = np.minimum(np.array(robot.model.velocityLimit) * limits.velocity_fraction, limits.max_velocity)
    assert np.all(np.abs(qd) <= vmax * (1 + 1e-9))
    tau = np.array([robot.inverse_dynamics(a, b, c) for a, b, c in zip(q, qd, qdd)])
    tau += robot.damping * qd + robot.coulomb_friction * np.sign(qd)
    assert np.all(np.abs(tau) <= limits.torque_fraction * robot.torque_limits * (1 + 1e-3))
    x = np.array([robot.contact_point(qk) for qk in q])
    assert np.all(0.626 - x[:, 0] >= limits.clearance)


def _noise_free(robot, true_robot, seed=1):
    rng = np.random.default_rng(seed)
    tr = FourierTrajectory.at_rest(0.1, [0.0, 0.3, 1.2], rng.normal(0, 0.3, (3, 4)), rng.normal(0, 0.3, (3, 4)))
    t = np.arange(0.0, 10.0, 0.05)
    q, qd, qdd = tr.sample(t)
    y = (stacked_regressor(true_robot, q, qd, qdd) @ parameter_vector(true_robot)).reshape(len(t), robot.n)
    return RunData("noise-free", t, q, qd, qdd, y, 0.05)


def test_noise_free_data_recover_the_identifiable_combinations(robot, true_robot):
    """Exact data of a known model (the test bed's plant): the base parameters, least-squares and consistent,
    to round-off; the consistent standard parameters give the same torques as the true ones."""
    data = _noise_free(robot, true_robot)
    ident = identify(robot, [data], validation=_noise_free(robot, true_robot, seed=2), truth=true_robot)
    beta_true = ident.base.beta(parameter_vector(true_robot))
    scale = np.maximum(1.0, np.abs(beta_true))
    assert np.max(np.abs(ident.beta_wls - beta_true) / scale) < 1e-11
    assert np.max(np.abs(ident.beta - beta_true) / scale) < 1e-11
    assert not ident.fit_info["constraint_active"]
    assert max(ident.validation["residual_rms"]) < 1e-9 * max(ident.validation["torque_rms"])
    assert np.all(np.linalg.eigvalsh(pseudo_inertia(ident.pi[:30].reshape(3, 10)))[:, 0] > 0)


def test_consistent_fit_holds_the_constraint_when_least_squares_breaks_it(robot):
    """Data of a 'model' whose last body has a negative mass: least squares follows it, the constrained fit
    keeps every pseudo-inertia positive definite (and every friction coefficient positive), and fits the
    data better than the prior it starts from."""
    bad = parameter_vector(robot)
    bad[20] = -1.0  # m_3 < 0
    bad[-1] = -0.5  # a negative Coulomb level
    rng = np.random.default_rng(3)
    states = _states(rng, robot, 60)
    W = stacked_regressor(robot, *states)
    y = W @ bad
    w = np.ones(y.size)
    pi, info = consistent_fit(W, y, w, parameter_vector(robot), robot.n)
    J = pseudo_inertia(pi[:30].reshape(3, 10))
    assert np.all(np.linalg.eigvalsh(J)[:, 0] > 0) and np.all(pi[30:] > 0)
    assert min(info["min_pseudo_inertia_eigenvalue"]) > 0
    assert np.sum((W @ pi - y) ** 2) < 0.5 * np.sum((W @ parameter_vector(robot) - y) ** 2)
    # and it loads as a robot file: the loader's own consistency check accepts it
    model = apply_parameters(robot, pi)
    assert np.allclose(parameter_vector(model), pi, rtol=1e-12, atol=1e-12)


def test_identified_file_round_trips_and_rejects_inconsistent_inertias(robot, true_robot, tmp_path):
    data = _noise_free(robot, true_robot)
    ident = identify(robot, [data])
    params, _ = robot_parameters("a465_3dof")
    doc = identified_parameters(params, robot, ident)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    loaded = load_robot(str(path))
    assert np.allclose(parameter_vector(loaded), ident.pi, rtol=1e-10, atol=1e-12)
    doc["inertias"]["joint3"]["inertia"] = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 3.0]]  # Izz > Ixx + Iyy
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(ModelError, match="inertias.joint3 is not physically consistent"):
        load_robot(str(path))


# ---------------------------------------------------------------------- with the test bed's sensors
def _testbed_excitation_scenario(periods: float = 2.0):
    from forcectl.scenario import Scenario, load_scenario

    d = load_scenario("a465-testbed").to_dict()
    rng = np.random.default_rng(7)
    tr = FourierTrajectory.at_rest(0.25, [0.0, 0.1, 1.2], rng.normal(0, 0.25, (3, 3)), rng.normal(0, 0.25, (3, 3)))
    d.pop("approach")
    d["name"] = "testbed-excitation"
    d["timing"] = {"T": 0.007, "t_start": 0.0, "t_end": periods / 0.25}
    d["excitation"] = tr.to_dict()
    return Scenario.from_dict(d)


@pytest.fixture(scope="module")
def testbed_run(tmp_path_factory):
    """An 8 s excitation on the A465 test bed's plant (model error, Coulomb friction, quantised encoders,
    noisy force sensor), written to a run folder."""
    from forcectl.sim.experiment import run

    out = tmp_path_factory.mktemp("tb") / "excitation"
    result = run(scenario=_testbed_excitation_scenario(), out=out, figures=False)
    assert result.status == "ok"
    return out


def test_testbed_identification_within_reported_std(robot, true_robot, testbed_run):
    """From encoder readings and applied torques of the test bed: every base parameter within 3 σ of the
    plant's true value, and the held-out residual 20× below the nominal model's."""
    from forcectl.ident.fit import load_run

    data = load_run(testbed_run, robot)
    cut = int(0.75 * len(data))
    ident = identify(robot, [data.segment(slice(0, cut))], validation=data.segment(slice(cut, len(data))),
                     truth=true_robot)
    err = np.array([row["error_in_std"] for row in ident.table()])
    assert np.all(np.abs(err) < 3.0), err
    v = ident.validation
    assert max(np.array(v["residual_rms"]) / np.array(v["prior_residual_rms"])) < 0.05
    assert np.all(np.linalg.eigvalsh(pseudo_inertia(ident.pi[:30].reshape(3, 10)))[:, 0] > 0)


def test_identify_cli_writes_the_robot_file_report_and_figure(testbed_run, tmp_path, capsys):
    from forcectl.cli.main import main

    out = tmp_path / "id"
    assert main(["identify", str(testbed_run), "--robot", "a465_3dof", "--out", str(out), "--truth", "plant"]) == 0
    text = capsys.readouterr().out
    assert "22 base parameters of 39" in text and "validation on the last quarter" in text
    assert text.strip().splitlines()[-1] == f"written: {out} (robot.yaml, identify.json, parameters.md, torques.png)"
    for name in ("robot.yaml", "identify.json", "parameters.md", "torques.png"):
        assert (out / name).is_file()
    report = json.loads((out / "identify.json").read_text())
    assert all("true" in row for row in report["table"]) and len(report["residual_rms"]) == 3
    ident_robot = load_robot(str(out / "robot.yaml"))
    assert np.allclose(ident_robot.damping, 7.5, rtol=0.02) and np.allclose(ident_robot.coulomb_friction, 2.0, rtol=0.05)
    # not a run folder: a clear error
    assert main(["identify", str(tmp_path), "--robot", "a465_3dof", "--out", str(tmp_path / "x")]) == 2
    assert "no timeseries.csv" in capsys.readouterr().err


def test_controller_model_key_gives_the_controller_the_identified_file(testbed_run, tmp_path):
    """robot.controller_model: the controller's model is the file's, the plant keeps the scenario's (+ model
    error); coulomb_compensation adds F_c tanh(q̇_r / v_c) to the paper's torque."""
    from forcectl.cli.main import main
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import build

    out = tmp_path / "id"
    assert main(["identify", str(testbed_run), "--robot", "a465_3dof", "--out", str(out)]) == 0
    sc = load_scenario("a465-testbed", [f"robot.controller_model={out / 'robot.yaml'}",
                                        "controller.coulomb_compensation=true"])
    exp = build(sc)
    ident_robot = load_robot(str(out / "robot.yaml"))
    assert np.allclose(exp.controller_robot.damping, ident_robot.damping)
    assert np.allclose(exp.plant_robot.damping, 7.5)  # the plant: nominal 5 × 1.5
    assert exp.controller.name == "hybrid_observer+coulomb_compensation"
    inner = exp.controller.inner
    q0 = exp.plant.truth().q
    tau = exp.controller.update(0.0, q0, np.zeros(1))
    assert np.allclose(tau - inner.tau, ident_robot.coulomb_friction * np.tanh(inner.qdot_r / 0.005))
    # a file of another robot is refused, naming the key
    bad = load_scenario("a465-testbed", ["robot.controller_model=ur5"])
    with pytest.raises(ScenarioError, match="robot.controller_model"):
        build(bad)


def test_new_keys_leave_existing_scenarios_unchanged():
    """The resolved YAML of a scenario that does not use the new keys has none of them (bit-identical runs)."""
    from forcectl.scenario import load_scenario

    sc = load_scenario("a465-testbed")
    d = sc.to_dict()
    assert "excitation" not in d and "controller_model" not in d["robot"]
    assert not {"coulomb_compensation", "coulomb_velocity", "contact_friction"} & set(d["controller"])
    set_ = load_scenario("a465-testbed", ["controller.coulomb_compensation=true", "controller.contact_friction=0.1"])
    assert set_.to_dict()["controller"]["coulomb_compensation"] is True
    assert set_.to_dict()["controller"]["contact_friction"] == 0.1


def test_compare_nominal_model_entry(tmp_path):
    from forcectl.scenario import load_scenario
    from forcectl.studies.compare import _scenario_for

    f = tmp_path / "r.yaml"
    params, _ = robot_parameters("a465_3dof")
    f.write_text(yaml.safe_dump(params))
    sc = load_scenario("a465-testbed", [f"robot.controller_model={f}", "controller.coulomb_compensation=true",
                                        "controller.contact_friction=0.1"])
    nominal = _scenario_for(sc, "hybrid_observer_adaptive+nominal_model")
    assert nominal.robot.controller_model is None and not nominal.controller.coulomb_compensation
    assert nominal.controller.contact_friction == 0.0
    assert _scenario_for(sc, "hybrid_observer+estimated_force+nominal_model").controller.contact_friction == 0.0
    ident = _scenario_for(sc, "hybrid_observer_adaptive")
    assert ident.robot.controller_model == str(f) and ident.controller.coulomb_compensation


def test_adaptive_starts_from_the_models_coulomb_friction(robot):
    from forcectl.control.adaptive import AdaptationGains, ParameterModel

    p0 = ParameterModel(robot.copy(), AdaptationGains())
    p1 = ParameterModel(robot.copy(), AdaptationGains(), coulomb0=robot.coulomb_friction)
    assert np.all(p0.split()["coulomb"] == 0) and np.allclose(p1.split()["coulomb"], 2.0)
    assert np.array_equal(p0.theta0[:-3], p1.theta0[:-3])


def test_excite_cli_on_a_robot(tmp_path, capsys):
    from forcectl.cli.main import main
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import build

    out = tmp_path / "exc.yaml"
    assert main(["excite", "a465_3dof", "--out", str(out), "--harmonics", "2", "--maxiter", "5", "--quiet",
                 "--frequency", "0.2", "--periods", "1"]) == 0
    text = capsys.readouterr().out
    assert "cond(W1) =" in text and text.strip().splitlines()[-1] == f"written: {out}"
    sc = load_scenario(str(out))
    assert sc.excitation is not None and sc.timing.t_end == pytest.approx(5.0)
    exp = build(sc)
    assert exp.controller.m == 0 and exp.meta["excitation"]["harmonics"] == 2
    assert main(["excite", "a465_3dof", "--out", str(out), "--maxiter", "1"]) == 3  # exists: --overwrite needed


def test_excitation_scenario_refuses_a_trajectory_into_the_wall():
    from forcectl.sim.experiment import build

    sc = _testbed_excitation_scenario()
    d = sc.to_dict()
    d["excitation"]["offset"] = [0.0, 1.2, -0.4]  # the arm stretched out to the wall at x = 0.626 m
    from forcectl.scenario import Scenario

    with pytest.raises(ScenarioError, match="excitation"):
        build(Scenario.from_dict(d))


def test_not_enough_excitation_is_an_error(robot):
    t = np.arange(0.0, 10.0, 0.05)
    q = np.tile([0.0, 0.3, 1.2], (t.size, 1))
    data = RunData("still", t, q, np.zeros_like(q) + 0.5, np.zeros_like(q), np.ones_like(q), 0.05)
    with pytest.raises(IdentificationError, match="do not excite"):
        identify(robot, [data])
    with pytest.raises(ModelError, match="too short"):
        run_data(robot, t[:50], q[:50], q[:50], 0.05, filt=ZeroPhaseFilter(cutoff=2.0))
