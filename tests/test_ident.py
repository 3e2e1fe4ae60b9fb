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


# ---------------------------------------------------------------------- the model, by hand
def _planar_2r(l1=0.4, limits=True):
    """A horizontal planar 2R arm (both axes along gravity, links l1 = 0.4 m and 0.3 m): its base parameters
    are known by hand (Gautier & Khalil): Izz_1 + armature_1 + l1² m_2, mcx_2, mcy_2, Izz_2, armature_2 and
    the four friction coefficients — 9 of the 26; every other column is zero (no gravity torque)."""
    from forcectl.model.robot import RobotModel

    m = pin.Model()
    lo, hi = (np.array([-2.5]), np.array([2.5])) if limits else (np.array([-np.inf]), np.array([np.inf]))
    j1 = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "joint1", np.array([50.0]), np.array([3.0]), lo, hi)
    m.appendBodyToJoint(j1, pin.Inertia(1.2, np.array([0.2, 0.01, 0.0]), np.diag([0.01, 0.02, 0.03])), pin.SE3.Identity())
    j2 = m.addJoint(j1, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([l1, 0.0, 0.0])), "joint2", np.array([50.0]),
                    np.array([3.0]), lo, hi)
    m.appendBodyToJoint(j2, pin.Inertia(0.8, np.array([0.15, -0.02, 0.0]), np.diag([0.01, 0.015, 0.02])),
                        pin.SE3.Identity())
    m.addFrame(pin.Frame("tip", j2, 0, pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.0])), pin.FrameType.OP_FRAME))
    m.armature[:] = [0.05, 0.04]
    return RobotModel(m, "tip", damping=[0.3, 0.2], coulomb_friction=[0.1, 0.05], name="planar-2r")


def test_parameter_names_and_vector_in_pinocchios_order(true_robot):
    """π: per body (m, m c, I about the joint frame's origin in Pinocchio's order xx, xy, yy, xz, yz, zz), then
    armature, viscous and Coulomb per joint — each entry from the body's mass, centre of mass and inertia
    about the centre of mass by the parallel-axis theorem."""
    from forcectl.ident.fit import parameter_labels
    from forcectl.ident.regressor import parameter_names

    names = parameter_names(true_robot)
    assert names[:10] == ["m_1", "mcx_1", "mcy_1", "mcz_1", "Ixx_1", "Ixy_1", "Iyy_1", "Ixz_1", "Iyz_1", "Izz_1"]
    assert names[10] == "m_2" and names[29] == "Izz_3"
    assert names[30:] == ["armature_1", "armature_2", "armature_3", "viscous_1", "viscous_2", "viscous_3",
                          "coulomb_1", "coulomb_2", "coulomb_3"]
    assert parameter_labels(true_robot) == names
    pi = parameter_vector(true_robot)
    assert pi.shape == (39,)
    for i in range(3):
        Y = true_robot.model.inertias[i + 1]
        m, c = float(Y.mass), np.array(Y.lever)
        I0 = np.array(Y.inertia) + m * (c @ c * np.eye(3) - np.outer(c, c))
        want = [m, *(m * c), I0[0, 0], I0[0, 1], I0[1, 1], I0[0, 2], I0[1, 2], I0[2, 2]]
        assert np.allclose(pi[10 * i:10 * i + 10], want, rtol=1e-13, atol=1e-15)
    assert np.array_equal(pi[30:33], np.array(true_robot.model.armature))
    assert np.array_equal(pi[33:36], true_robot.damping) and np.array_equal(pi[36:], true_robot.coulomb_friction)


def test_regressor_against_rnea_with_the_friction_columns_by_hand(robot, true_robot):
    """At random states and v_c = 0.05 rad/s: the 30 rigid-body columns times π give Pinocchio's RNEA of the
    model without armature; the armature, viscous and Coulomb columns are diag(q̈), diag(q̇), diag(tanh(q̇/v_c));
    the stacked regressor holds sample k in rows 3k … 3k + 2."""
    rng = np.random.default_rng(11)
    pi = parameter_vector(true_robot)
    bare = pin.Model(true_robot.model)
    bare.armature[:] = 0.0
    d = bare.createData()
    vc = 0.05
    qs, vs, as_ = _states(rng, robot, 4)
    W = stacked_regressor(robot, qs, vs, as_, coulomb_velocity=vc)
    assert W.shape == (12, 39)
    for k, (q, v, a) in enumerate(zip(qs, vs, as_)):
        Y = regressor(robot, q, v, a, coulomb_velocity=vc)
        assert Y.shape == (3, 39)
        assert np.allclose(Y[:, :30] @ pi[:30], pin.rnea(bare, d, q, v, a), rtol=1e-12, atol=1e-10)
        assert np.array_equal(Y[:, 30:33], np.diag(a)) and np.array_equal(Y[:, 33:36], np.diag(v))
        assert np.allclose(Y[:, 36:], np.diag(np.tanh(v / vc)), rtol=1e-15, atol=0)
        assert np.allclose(W[3 * k:3 * k + 3], Y, rtol=1e-14, atol=1e-14)
    # the default v_c is the plants' 1e-3 rad/s: tanh(0.5e-3 / 1e-3) on a slow joint
    Y = regressor(robot, qs[0], np.array([0.5e-3, 1.0, -1.0]), as_[0])
    assert Y[0, 36] == pytest.approx(np.tanh(0.5), rel=1e-14)
    # one sample given as a vector
    assert np.allclose(stacked_regressor(robot, qs[0], vs[0], as_[0]), regressor(robot, qs[0], vs[0], as_[0]))


def test_regressor_refuses_bad_shapes_velocity_scale_and_joint_structure(robot):
    q = np.zeros((4, 3))
    with pytest.raises(ModelError, match=r"q, q̇, q̈ must be N × 3 arrays of the same shape \(got \(4, 3\), \(4, 2\), "
                                         r"\(4, 3\)\)"):
        stacked_regressor(robot, q, np.zeros((4, 2)), q)
    with pytest.raises(ModelError, match=r"got \(4, 3\), \(4, 3\), \(3, 3\)"):
        stacked_regressor(robot, q, q, np.zeros((3, 3)))
    with pytest.raises(ModelError, match=r"must be N × 3"):
        stacked_regressor(robot, np.zeros((4, 2)), np.zeros((4, 2)), np.zeros((4, 2)))
    for vc in (0.0, -1e-3, float("nan")):
        with pytest.raises(ModelError, match=r"coulomb_velocity must be > 0 \(got "):
            stacked_regressor(robot, q, q, q, coulomb_velocity=vc)
    odd = SimpleNamespace(name="odd", n=2, model=SimpleNamespace(njoints=4, nq=2))
    for bad in (odd, SimpleNamespace(name="odd", n=3, model=SimpleNamespace(njoints=4, nq=4))):
        with pytest.raises(ModelError, match=r"^odd: identification needs one 1-DOF joint per body \(nq = nv = n\)$"):
            stacked_regressor(bad, q, q, q)
        with pytest.raises(ModelError, match="one 1-DOF joint per body"):
            base_parameters(bad)


@pytest.mark.parametrize("limits", [True, False])
def test_base_parameters_of_a_planar_arm_are_the_hand_derived_ones(limits):
    """The horizontal planar 2R arm (joint limits ±2.5 rad, or none: q drawn in [−π, π]): rank 9; β =
    (Izz_1 + armature_1 + l1² m_2, mcx_2, mcy_2, Izz_2, armature_2, viscous, Coulomb); every other column is
    zero and enters no combination; W₂ = W₁K and Wπ = W₁β at fresh states."""
    robot = _planar_2r(limits=limits)
    base = base_parameters(robot)
    names = base.names
    idx = {nm: i for i, nm in enumerate(names)}
    assert base.r == 9 and base.p == 26
    assert sorted([*base.independent, *base.dependent]) == list(range(26))
    assert list(base.independent) == sorted(base.independent) and list(base.dependent) == sorted(base.dependent)
    B = base.matrix
    assert B.shape == (9, 26)
    izz = B[:, idx["Izz_1"]]
    assert np.count_nonzero(izz) == 1
    assert np.allclose(B[:, idx["armature_1"]], izz, atol=1e-9)
    assert np.allclose(B[:, idx["m_2"]], 0.4 ** 2 * izz, atol=1e-9)
    alone = ["mcx_2", "mcy_2", "Izz_2", "armature_2", "viscous_1", "viscous_2", "coulomb_1", "coulomb_2"]
    for nm in alone:  # a combination of its own: one unit entry, no other parameter in its row
        col = B[:, idx[nm]]
        row = int(np.argmax(np.abs(col)))
        assert np.count_nonzero(col) == 1 and col[row] == 1.0
        assert np.count_nonzero(B[row]) == 1, nm
    zero = set(names) - set(alone) - {"Izz_1", "armature_1", "m_2"}
    assert len(zero) == 26 - 11
    for nm in zero:
        assert not np.any(B[:, idx[nm]]), nm
    assert base.combinations()[0] == "Izz_1 + 0.16 m_2 + armature_1"
    assert base.combinations()[1:] == alone
    rng = np.random.default_rng(4)
    qs = rng.uniform(-2.0, 2.0, (15, 2))
    W = stacked_regressor(robot, qs, rng.standard_normal((15, 2)), rng.standard_normal((15, 2)))
    W1 = base.columns(W)
    assert np.array_equal(W1, W[:, base.independent])
    assert np.allclose(W[:, base.dependent], W1 @ base.K, atol=1e-10)
    assert np.linalg.matrix_rank(W1) == np.linalg.matrix_rank(W) == 9
    pi = rng.standard_normal(26)
    assert np.allclose(W @ pi, W1 @ base.beta(pi), atol=1e-10) and np.allclose(B @ pi, base.beta(pi))


def test_base_parameters_extended_matrix_beta_and_combinations_by_hand():
    """A hand-made factorisation: β = (a + b, c − 0.45 b + 2 d), the words, B, and a contact column appended."""
    from forcectl.ident.regressor import BaseParameters

    bp = BaseParameters(independent=np.array([0, 2]), dependent=np.array([1, 3]), K=np.array([[1.0, 0.0],
                                                                                               [-0.45, 2.0]]),
                        names=("a", "b", "c", "d"))
    assert bp.r == 2 and bp.p == 4
    assert bp.combinations() == ["a + b", "c - 0.45 b + 2 d"]
    assert np.array_equal(bp.matrix, [[1.0, 1.0, 0.0, 0.0], [0.0, -0.45, 1.0, 2.0]])
    assert np.allclose(bp.beta([1.0, 2.0, 3.0, 4.0]), [3.0, 3.0 - 0.9 + 8.0])
    W = np.arange(12.0).reshape(3, 4)
    assert np.array_equal(bp.columns(W), W[:, [0, 2]])
    ex = bp.extended("mu")
    assert ex.names == ("a", "b", "c", "d", "mu") and list(ex.independent) == [0, 2, 4] and ex.r == 3 and ex.p == 5
    assert np.array_equal(ex.K, [[1.0, 0.0], [-0.45, 2.0], [0.0, 0.0]])
    assert np.allclose(ex.beta([1.0, 2.0, 3.0, 4.0, 0.3]), [3.0, 10.1, 0.3])
    assert ex.combinations()[2] == "mu"
    # coefficients below tol relative to the largest |K| (here 4) are left out
    small = BaseParameters(np.array([0]), np.array([1, 2]), np.array([[3e-9, 4.0]]), ("a", "b", "c"))
    assert small.combinations() == ["a + 4 c"] and small.combinations(tol=1e-10) == ["a + 3e-09 b + 4 c"]
    # below a largest |K| of 1 the scale is 1; 1 ± 1e-13 is written as 1
    unit = BaseParameters(np.array([0]), np.array([1, 2]), np.array([[5e-10, 1.0 + 1e-13]]), ("a", "b", "c"))
    assert unit.combinations() == ["a + c"] and unit.combinations(tol=1e-10) == ["a + 5e-10 b + c"]
    assert BaseParameters(np.array([0]), np.array([1]), np.array([[0.5]]), ("a", "b")).combinations(tol=0.6) == ["a"]
    # the cut is relative to max(1, max|K|) and strict: 1.5e-9 > 1e-9 is written, 1e-9 itself is not
    cut = BaseParameters(np.array([0]), np.array([1, 2]), np.array([[1.5e-9, 1e-9]]), ("a", "b", "c"))
    assert cut.combinations() == ["a + 1.5e-09 b"]
    neg = BaseParameters(np.array([0]), np.array([1]), np.array([[-1.0]]), ("a", "b"))
    assert neg.combinations() == ["a - b"]
    empty = BaseParameters(np.array([0, 1]), np.array([], dtype=int), np.zeros((2, 0)), ("a", "b"))
    assert empty.combinations() == ["a", "b"] and np.array_equal(empty.matrix, np.eye(2))


# ---------------------------------------------------------------------- pseudo-inertia and the LogDet barrier
def test_pseudo_inertia_of_a_point_mass_and_a_box():
    """J = ∫ [r; 1][r; 1]ᵀ dm: m [[c cᵀ, c], [cᵀ, 1]] for a point mass at c, diag(m a²/12, m b²/12, m h²/12, m) for
    a centred box; inverse, the linear map P and stacks."""
    from forcectl.model.inertia import from_pseudo_inertia, pseudo_inertia_map

    m, c = 2.0, np.array([0.1, -0.2, 0.3])
    Y = pin.Inertia(m, c, np.zeros((3, 3)))
    th = Y.toDynamicParameters()
    want = m * np.block([[np.outer(c, c), c[:, None]], [c[None, :], np.ones((1, 1))]])
    assert np.allclose(pseudo_inertia(th), want, atol=1e-15)
    a, b, h = 0.3, 0.2, 0.5
    box = pin.Inertia(m, np.zeros(3), m / 12 * np.diag([b * b + h * h, a * a + h * h, a * a + b * b]))
    assert np.allclose(pseudo_inertia(box.toDynamicParameters()), np.diag([m * a * a / 12, m * b * b / 12, m * h * h / 12, m]),
                       atol=1e-15)
    rng = np.random.default_rng(6)
    T = rng.standard_normal((2, 5, 10))
    J = pseudo_inertia(T)
    assert J.shape == (2, 5, 4, 4) and np.allclose(J, np.swapaxes(J, -1, -2))
    assert np.allclose(from_pseudo_inertia(J), T, atol=1e-14)
    one = from_pseudo_inertia(pseudo_inertia(th))  # one body: (4, 4) → (10,)
    assert one.shape == (10,) and np.allclose(one, th, atol=1e-15)
    assert from_pseudo_inertia(J[0]).shape == (5, 10)
    P = pseudo_inertia_map()
    assert P.shape == (16, 10)
    for t in T[0]:
        assert np.allclose(P @ t, pseudo_inertia(t).reshape(16), atol=1e-14)
    # the off-diagonal products of inertia enter Σ with a minus sign, the trace term on the diagonal
    e = np.zeros(10)
    e[5] = 1.0  # Ixy
    assert pseudo_inertia(e)[0, 1] == -1.0 and pseudo_inertia(e)[1, 0] == -1.0 and np.count_nonzero(pseudo_inertia(e)) == 2
    e = np.zeros(10)
    e[9] = 1.0  # Izz: Σ = ½·1 − e_z e_zᵀ
    assert np.array_equal(np.diag(pseudo_inertia(e)), [0.5, 0.5, -0.5, 0.0])


def test_logdet_divergence_value_gradient_hessian_and_domain(robot, true_robot):
    """Σ_i −log det(J₀⁻¹J) + tr(J₀⁻¹J) − 4 + Σ_k x/x₀ − log(x/x₀) − 1, evaluated by hand at a consistent π near
    the prior; its gradient and Hessian against central differences; zero with zero gradient at the prior;
    None when a body's J is not positive definite or a friction coefficient is 0 or negative."""
    from forcectl.ident.fit import _divergence

    pi0 = parameter_vector(robot)
    pi = parameter_vector(true_robot)  # the test bed's plant: masses, inertias and friction scaled
    val, g, H = _divergence(pi, pi0, 3)
    want = 0.0
    for i in range(3):
        J = pseudo_inertia(pi[10 * i:10 * i + 10])
        A = np.linalg.solve(pseudo_inertia(pi0[10 * i:10 * i + 10]), J)
        want += -np.log(np.linalg.det(A)) + np.trace(A) - 4.0
    r = pi[30:] / pi0[30:]
    want += np.sum(r - np.log(r) - 1.0)
    assert val == pytest.approx(want, rel=1e-10)
    h = 1e-6
    for k in range(pi.size):
        e = np.zeros(pi.size)
        e[k] = h * max(1.0, abs(pi[k]))
        (fp, gp, _), (fm, gm, _) = _divergence(pi + e, pi0, 3), _divergence(pi - e, pi0, 3)
        assert g[k] == pytest.approx((fp - fm) / (2 * e[k]), rel=1e-5, abs=1e-6)
        assert np.allclose(H[:, k], (gp - gm) / (2 * e[k]), rtol=1e-4, atol=1e-4 * max(1.0, np.abs(H[:, k]).max()))
    assert np.allclose(H, H.T)
    v0, g0, _ = _divergence(pi0, pi0, 3)
    assert abs(v0) < 1e-12 and np.abs(g0).max() < 1e-9
    bad = pi0.copy()
    bad[20] = -0.1  # m_3 < 0
    assert _divergence(bad, pi0, 3) is None
    for j in (30, 38):
        bad = pi0.copy()
        bad[j] = 0.0
        assert _divergence(bad, pi0, 3) is None


def test_consistent_fit_on_consistent_data_returns_the_truth_and_its_info(robot, true_robot):
    """Noise-free data of a consistent model: the fit's torques are the data's (the misfit ≈ 0), every
    pseudo-inertia stays positive definite; info names the final γ and the smallest eigenvalue per body; a
    prior that is not consistent is refused; an inconsistent start falls back to the prior."""
    rng = np.random.default_rng(9)
    W = stacked_regressor(robot, *_states(rng, robot, 40))
    y = W @ parameter_vector(true_robot)
    w = np.full(y.size, 2.0)
    prior = parameter_vector(robot)
    pi, info = consistent_fit(W, y, w, prior, 3, gamma=1e-9)
    assert np.sqrt(np.mean((W @ pi - y) ** 2)) < 1e-4 * np.sqrt(np.mean(y ** 2))
    assert info["gamma"] == 1e-9 and info["newton_iterations"] > 0
    assert info["misfit"] == pytest.approx(float(np.sum((2.0 * (W @ pi - y)) ** 2)), rel=1e-9, abs=1e-18)
    eig = np.linalg.eigvalsh(pseudo_inertia(pi[:30].reshape(3, 10)))[:, 0]
    assert np.allclose(info["min_pseudo_inertia_eigenvalue"], eig) and np.all(eig > 0)
    bad = prior.copy()
    bad[0] = -1.0
    with pytest.raises(ModelError, match=r"the prior model is not physically consistent \(a pseudo-inertia is not "
                                         r"positive definite\)"):
        consistent_fit(W, y, w, bad, 3)
    pi2, _ = consistent_fit(W, y, w, prior, 3, gamma=1e-9, start=bad)
    assert np.allclose(pi2, pi, rtol=1e-6, atol=1e-8)
    # a prior friction coefficient of 0 is raised to 1e-6 (the barrier's centre must be inside)
    zero = prior.copy()
    zero[36:] = 0.0
    pi3, _ = consistent_fit(W, y, w, zero, 3, gamma=1e-9)
    assert np.all(pi3[30:] > 0)


def test_nearest_consistent_meets_the_base_parameters_and_is_the_constrained_minimum(robot, true_robot):
    """argmin Σ d(π ‖ π₀) s.t. Bπ = β: Bπ̂ = β to 1e-10, and the optimality condition of the equality-constrained
    problem holds: ∇d(π̂) lies in the row space of B (its component in B's null space vanishes). A β no
    consistent π reaches (a negative Coulomb level) gives None."""
    from forcectl.ident.fit import _divergence, nearest_consistent

    base = base_parameters(robot)
    B = base.matrix
    prior = parameter_vector(robot)
    beta = base.beta(parameter_vector(true_robot))
    pi = nearest_consistent(B, beta, prior, 3, prior)
    assert pi is not None
    assert np.max(np.abs(B @ pi - beta)) <= 1e-10 * max(1.0, np.abs(beta).max())
    g = _divergence(pi, prior, 3)[1]
    N = scipy_null_space(B)
    assert np.abs(N.T @ g).max() <= 1e-7 * max(1.0, np.abs(g).max())
    assert np.all(np.linalg.eigvalsh(pseudo_inertia(pi[:30].reshape(3, 10)))[:, 0] > 0)
    j = base.names.index("coulomb_2")
    row = int(np.argmax(np.abs(B[:, j])))
    unreachable = beta.copy()
    unreachable[row] = -1.0
    assert nearest_consistent(B, unreachable, prior, 3, prior) is None
    bad = prior.copy()
    bad[0] = -1.0  # an inconsistent start
    assert nearest_consistent(B, beta, prior, 3, bad) is None


def scipy_null_space(B):
    import scipy.linalg

    return scipy.linalg.null_space(B)


# ---------------------------------------------------------------------- identify: σ, covariance, contact
def _noisy(robot, true_robot, seed, noise=(0.02, 0.05, 0.01), mu=None):
    rng = np.random.default_rng(seed)
    tr = FourierTrajectory.at_rest(0.1, [0.0, 0.3, 1.2], rng.normal(0, 0.3, (3, 4)), rng.normal(0, 0.3, (3, 4)))
    t = np.arange(0.0, 10.0, 0.05)
    q, qd, qdd = tr.sample(t)
    y = (stacked_regressor(true_robot, q, qd, qdd) @ parameter_vector(true_robot)).reshape(len(t), 3)
    y = y + rng.standard_normal(y.shape) * np.asarray(noise)
    contact = force = None
    if mu is not None:
        contact = rng.standard_normal(q.shape)
        force = np.full(len(t), 5.0)
        y = y + mu * contact
    return RunData(f"noisy-{seed}", t, q, qd, qdd, y, 0.05, None, contact, force)


def test_identify_sigma_and_standard_deviations_from_their_definitions(robot, true_robot):
    """Per-joint σ_j² = ‖r_j‖²/(N_j − r/n) of the WLS residual, β̂ the weighted least squares with weights 1/σ_j
    of the OLS pass, its covariance (W₁ᵀΣ⁻¹W₁)⁻¹ formed with Σ as a matrix; the residual and torque RMS per
    joint, cond(W₁), the number of equations; the validation residuals of the fitted and the prior model."""
    data = _noisy(robot, true_robot, 1)
    data.mask[::7, 1] = False  # some equations of joint 2 left out
    val = _noisy(robot, true_robot, 2)
    ident = identify(robot, [data], validation=val)
    base = ident.base
    W = stacked_regressor(robot, data.q, data.qdot, data.qddot)
    keep = data.mask.reshape(-1)
    joint = np.tile(np.arange(3), len(data))[keep]
    W1, y = base.columns(W)[keep], data.y.reshape(-1)[keep]
    N = np.array([np.sum(joint == j) for j in range(3)])
    assert ident.samples == y.size == N.sum() and N[1] < N[0] == N[2] == len(data)

    def sig(res):
        return np.array([np.sqrt(np.sum(res[joint == j] ** 2) / (N[j] - base.r / 3)) for j in range(3)])

    b0 = np.linalg.solve(W1.T @ W1, W1.T @ y)
    Sinv = np.diag(1.0 / sig(y - W1 @ b0)[joint] ** 2)
    b1 = np.linalg.solve(W1.T @ Sinv @ W1, W1.T @ Sinv @ y)
    assert np.allclose(ident.beta_wls, b1, rtol=1e-8, atol=1e-10)
    s1 = sig(y - W1 @ b1)
    assert np.allclose(ident.sigma, s1, rtol=1e-10)
    assert np.allclose(ident.sigma, [0.02, 0.05, 0.01], rtol=0.2)  # the noise put in
    cov = np.linalg.inv(W1.T @ np.diag(1.0 / s1[joint] ** 2) @ W1)
    assert np.allclose(ident.beta_std, np.sqrt(np.diag(cov)), rtol=1e-8)
    assert ident.condition == pytest.approx(np.linalg.cond(W1), rel=1e-10)
    res = y - W[keep] @ ident.pi
    for j in range(3):
        assert ident.residual_rms[j] == pytest.approx(np.sqrt(np.mean(res[joint == j] ** 2)), rel=1e-10)
        assert ident.torque_rms[j] == pytest.approx(np.sqrt(np.mean(y[joint == j] ** 2)), rel=1e-10)
    assert np.allclose(ident.beta, base.beta(ident.pi))
    v = ident.validation
    Wv = stacked_regressor(robot, val.q, val.qdot, val.qddot)
    ev = (val.y.reshape(-1) - Wv @ ident.pi).reshape(-1, 3)
    assert v["run"] == "noisy-2" and v["samples"] == len(val) and v["equations"] == [len(val)] * 3
    assert np.allclose(v["residual_rms"], np.sqrt(np.mean(ev ** 2, axis=0)), rtol=1e-10)
    assert np.allclose(v["torque_rms"], np.sqrt(np.mean(val.y ** 2, axis=0)), rtol=1e-10)
    ep = (val.y.reshape(-1) - Wv @ parameter_vector(robot)).reshape(-1, 3)
    assert np.allclose(v["prior_residual_rms"], np.sqrt(np.mean(ep ** 2, axis=0)), rtol=1e-10)
    assert ident.runs == ["noisy-1"] and ident.coulomb_velocity == 1e-3 and ident.truth is None
    assert ident.contact_friction is None and ident.robot_parameters.size == 39
    assert np.array_equal(ident.prior, parameter_vector(robot))


def test_identify_with_contact_adds_the_friction_coefficient(robot, true_robot):
    """A run in contact (λ = 5 N > 1 N): μ is one more base parameter (named last), recovered from y = Yπ + μc
    within 4 σ; the nominal model predicts with μ = 0; the truth needs μ, and a joint that never moves fast
    enough is refused by number."""
    from forcectl.ident.fit import nominal, prediction

    data = _noisy(robot, true_robot, 3, mu=0.3)
    assert data.in_contact
    free = _noisy(robot, true_robot, 7)  # a validation run without contact data: its contact column is zero
    ident = identify(robot, [data], validation=free, truth=true_robot, truth_contact_friction=0.3)
    Wv = stacked_regressor(robot, free.q, free.qdot, free.qddot)
    ev = (free.y.reshape(-1) - Wv @ ident.pi[:39]).reshape(-1, 3)
    assert np.allclose(ident.validation["residual_rms"], np.sqrt(np.mean(ev ** 2, axis=0)), rtol=1e-10)
    assert ident.base.names[-1] == "contact_friction" and ident.base.r == 23
    mu, s = ident.contact_friction
    assert abs(mu - 0.3) < 4 * s and 0 < s < 0.05
    assert ident.truth.size == 40 and ident.truth[-1] == 0.3 and ident.prior[-1] == 0.05
    assert ident.table()[-1]["parameter"] == "contact_friction" and ident.table()[-1]["true"] == 0.3
    p = prediction(robot, ident.pi, data, 1e-3)
    W = stacked_regressor(robot, data.q, data.qdot, data.qddot)
    assert np.allclose(p, (W @ ident.pi[:39]).reshape(-1, 3) + ident.pi[39] * data.contact)
    assert np.array_equal(nominal(ident.pi)[:39], ident.pi[:39]) and nominal(ident.pi)[39] == 0.0
    assert np.array_equal(nominal(ident.pi[:39]), ident.pi[:39])
    with pytest.raises(ModelError, match="^identify: the runs are in contact; the true model needs truth_contact_friction "
                                         "too$"):
        identify(robot, [data], truth=true_robot)
    light = _noisy(robot, true_robot, 3, mu=0.3)
    light.force[:] = 1.0  # at the threshold, not above: free space
    assert not light.in_contact
    still = _noisy(robot, true_robot, 4)
    still.mask[:, 2] = False  # joint 3's Coulomb column is then zero: refused as not excited
    with pytest.raises(IdentificationError, match=r"do not excite every base parameter \(cond\(W1\) = inf\)"):
        identify(robot, [still])
    with pytest.raises(ModelError, match="^identify: no runs given$"):
        identify(robot, [])


def test_identify_refuses_a_single_unexcited_combination(robot, true_robot):
    """One rank short: joint 3 always at 0.5 rad/s makes its viscous and Coulomb columns proportional (one zero
    singular value of W₁): refused."""
    one = _noisy(robot, true_robot, 5)
    one.qdot[:, 2] = 0.5
    with pytest.raises(IdentificationError, match="do not excite every base parameter"):
        identify(robot, [one])


# ---------------------------------------------------------------------- the excitation and its limits, by hand
def test_fourier_series_by_hand_at_a_chosen_time_and_its_checks():
    """Two harmonics, one joint, f = 0.5 Hz, t₀ = 0.3 s, at t = 1.1 s: q, q̇, q̈ from the module's formulas
    evaluated term by term; at_rest's first harmonic; shapes; the errors name the field."""
    w = 2 * np.pi * 0.5
    a, b = np.array([[0.4, -0.2]]), np.array([[0.1, 0.3]])
    tr = FourierTrajectory(0.5, [0.7], a, b, t0=0.3)
    tp = 1.1 - 0.3
    q = 0.7 + sum(a[0, l] / (w * (l + 1)) * np.sin(w * (l + 1) * tp) - b[0, l] / (w * (l + 1)) * np.cos(w * (l + 1) * tp)
                  for l in range(2))
    qd = sum(a[0, l] * np.cos(w * (l + 1) * tp) + b[0, l] * np.sin(w * (l + 1) * tp) for l in range(2))
    qdd = sum(w * (l + 1) * (-a[0, l] * np.sin(w * (l + 1) * tp) + b[0, l] * np.cos(w * (l + 1) * tp)) for l in range(2))
    got = tr.sample(1.1)
    assert got[0].shape == (1,) and np.allclose([g[0] for g in got], [q, qd, qdd], rtol=1e-14, atol=1e-15)
    assert np.allclose([g[0] for g in tr(1.1)], [q, qd, qdd], rtol=1e-14, atol=1e-15)
    many = tr.sample(np.array([1.1, 2.0]))
    assert many[0].shape == (2, 1) and np.allclose(many[1][0, 0], qd)
    assert tr.n == 1 and tr.harmonics == 2 and tr.period == 2.0
    assert tr.to_dict() == {"frequency": 0.5, "offset": [0.7], "a": [[0.4, -0.2]], "b": [[0.1, 0.3]]}
    # at rest: a₁ = −Σ_{l≥2} a_l, b₁ = −Σ_{l≥2} l b_l
    r = FourierTrajectory.at_rest(0.5, [0.0, 1.0], [[0.2, 0.1], [0.0, -0.3]], [[0.5, -0.1], [0.2, 0.4]], t0=2.0)
    assert np.allclose(r.a[:, 0], [-0.3, 0.3]) and np.allclose(r.b[:, 0], [-(2 * 0.5 + 3 * -0.1), -(2 * 0.2 + 3 * 0.4)])
    assert r.t0 == 2.0 and r.harmonics == 3
    q0, qd0, qdd0 = r.sample(2.0)
    assert np.allclose(qd0, 0.0, atol=1e-15) and np.allclose(qdd0, 0.0, atol=1e-14)
    with pytest.raises(ModelError, match=r"a and b must both be n × L with n = 1 joints \(got \(1, 2\), \(1, 3\)\)"):
        FourierTrajectory(0.5, [0.7], a, np.zeros((1, 3)))
    with pytest.raises(ModelError, match="n = 2 joints"):
        FourierTrajectory(0.5, [0.7, 0.1], a, b)
    with pytest.raises(ModelError, match="must both be n × L"):
        FourierTrajectory(0.5, [0.7], np.zeros((1, 0)), np.zeros((1, 0)))
    assert FourierTrajectory(0.5, [0.7], [[0.4]], [[0.1]]).harmonics == 1  # one harmonic is a series too
    for f in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ModelError, match=r"excitation.frequency must be > 0 Hz \(got "):
            FourierTrajectory(f, [0.7], a, b)
    for name, kw in (("offset", dict(offset=[np.nan])), ("a", dict(a=[[np.inf, 0.0]])), ("b", dict(b=[[0.0, np.nan]]))):
        args = dict(frequency=0.5, offset=[0.7], a=a, b=b) | kw
        with pytest.raises(ModelError, match=rf"^excitation.{name} must be finite$"):
            FourierTrajectory(**args)


def test_excitation_limits_and_check_by_hand(robot):
    """The limits: margins inside finite joint limits (none where infinite), the velocity fraction of the URDF's
    limit capped at max_velocity (no limit where the URDF gives 0 or ∞), the torque fraction; check_excitation's
    numbers from the trajectory at the given times and the nominal model's torque (RNEA + Dq̇ + F_c tanh(q̇/v_c));
    ok at each limit and not past it; the violation message lists each one."""
    from forcectl.ident.excitation import _violation, check_excitation
    from forcectl.task.surfaces import Constraint, make_surface

    lim = ExcitationLimits(position_margin=0.2, velocity_fraction=0.5, max_velocity=1.2, torque_fraction=0.6,
                           clearance=0.05)
    lo, hi = lim.position_limits(robot)
    assert np.allclose(lo, robot.lower + 0.2) and np.allclose(hi, robot.upper - 0.2)
    assert np.allclose(lim.velocity_limits(robot), np.minimum(0.5 * 3.1416, 1.2))
    assert np.allclose(lim.torque_limits(robot), 0.6 * robot.torque_limits)
    r2 = robot.copy()
    r2.lower = np.array([-np.inf, -1.0, -1.0])
    r2.upper = np.array([np.inf, 1.0, 1.0])
    r2.model.velocityLimit = np.array([0.0, np.inf, 1.0])
    lo2, hi2 = lim.position_limits(r2)
    assert lo2[0] == -np.inf and hi2[0] == np.inf and lo2[1] == pytest.approx(-0.8) and hi2[1] == pytest.approx(0.8)
    assert np.allclose(lim.velocity_limits(r2), [1.2, 1.2, 0.5])
    assert np.array_equal(ExcitationLimits(max_velocity=np.inf).velocity_limits(r2), [np.inf, np.inf, 0.5])
    tr = FourierTrajectory.at_rest(0.2, [0.1, 0.2, 1.0], [[0.1], [0.2], [-0.1]], [[0.05], [0.1], [0.0]])
    times = np.linspace(0.0, 5.0, 41)
    q, qd, qdd = tr.sample(times)
    wall = Constraint(robot, make_surface({"type": "plane", "normal": [-1.0, 0.0, 0.0], "point": [0.626, 0.0, 0.0]}))
    chk = check_excitation(robot, tr, lim, times, wall)
    pos = max(np.max(lo - q), np.max(q - hi))
    assert chk["position"] == pytest.approx(pos, rel=1e-12)
    assert np.allclose(chk["peak_velocity"], np.abs(qd).max(axis=0))
    assert np.allclose(chk["velocity"], np.abs(qd).max(axis=0) / lim.velocity_limits(robot))
    d = robot.model.createData()
    tau = np.array([pin.rnea(robot.model, d, a, b_, c) for a, b_, c in zip(q, qd, qdd)])
    tau = tau + robot.damping * qd + robot.coulomb_friction * np.tanh(qd / 1e-3)
    assert np.allclose(chk["peak_torque"], np.abs(tau).max(axis=0), rtol=1e-12)
    assert np.allclose(chk["torque"], np.abs(tau).max(axis=0) / lim.torque_limits(robot), rtol=1e-12)
    phi = min(0.626 - robot.contact_point(qk)[0] for qk in q)
    assert chk["clearance"] == pytest.approx(phi, rel=1e-12)
    assert chk["ok"] is True and check_excitation(robot, tr, lim, times)["clearance"] is None
    # at each limit exactly: still ok; just past it: not
    def at(**kw):
        base = dict(position_margin=0.2, velocity_fraction=0.5, max_velocity=1.2, torque_fraction=0.6, clearance=0.05)
        return check_excitation(robot, tr, ExcitationLimits(**(base | kw)), times, wall)
    vpk = max(np.abs(qd).max(axis=0))
    assert at(max_velocity=vpk)["ok"] and not at(max_velocity=vpk * (1 - 1e-9))["ok"]
    frac = max(np.abs(tau).max(axis=0) / robot.torque_limits)
    assert at(torque_fraction=frac * (1 + 1e-12))["ok"] and not at(torque_fraction=frac * (1 - 1e-9))["ok"]
    assert at(clearance=phi)["ok"] and not at(clearance=phi + 1e-9)["ok"]
    margin = min(np.min(q - robot.lower), np.min(robot.upper - q))
    assert at(position_margin=margin)["ok"] and not at(position_margin=margin + 1e-9)["ok"]
    r3 = robot.copy()  # each joint's limit its peak torque: a ratio of exactly 1 is within the limit
    r3.torque_limits = np.array(chk["peak_torque"])
    one = ExcitationLimits(torque_fraction=1.0, max_velocity=10.0)
    assert check_excitation(r3, tr, one, times)["torque"] == [1.0, 1.0, 1.0] and check_excitation(r3, tr, one, times)["ok"]
    r3.torque_limits = r3.torque_limits * (1 - 1e-9)
    assert not check_excitation(r3, tr, one, times)["ok"]
    # a trajectory nearer its lower limits: the excursion below lo counts
    low = FourierTrajectory.at_rest(0.2, [-0.1, -0.2, -1.0], [[0.1], [0.2], [-0.1]], [[0.05], [0.1], [0.0]])
    ql = low.sample(times)[0]
    assert check_excitation(robot, low, lim, times)["position"] == pytest.approx(
        max(np.max(lo - ql), np.max(ql - hi)), rel=1e-12)
    bad = {"position": 0.0, "velocity": [0.5, 1.5], "torque": [1.25, 0.1], "clearance": 0.01}
    assert _violation(bad, lim) == ("no excitation trajectory within the limits was found: it violates velocity "
                                    "(1.5 × the limit), torque (1.25 × 0.6 of the limit), clearance from the surface "
                                    "(0.01 m < 0.05 m) (try another offset, fewer harmonics or a lower frequency)")
    assert "joint limits (by 0.0123 rad), velocity" in _violation(bad | {"position": 0.0123}, lim)
    assert "joint limits" not in _violation(bad | {"position": 0.0}, lim)
    edge = {"position": 0.0, "velocity": [1.0], "torque": [1.0], "clearance": None}
    assert _violation(edge, lim).endswith("it violates  (try another offset, fewer harmonics or a lower frequency)")
    assert "clearance" not in _violation(edge | {"clearance": 0.05}, lim)


def test_regressor_condition_is_the_condition_number_of_the_base_columns(robot):
    from forcectl.ident.excitation import regressor_condition

    rng = np.random.default_rng(12)
    tr = FourierTrajectory.at_rest(0.2, [0.0, 0.3, 1.2], rng.normal(0, 0.3, (3, 3)), rng.normal(0, 0.3, (3, 3)))
    t = np.linspace(0.0, 5.0, 60)
    base = base_parameters(robot, coulomb_velocity=0.01)
    W1 = base.columns(stacked_regressor(robot, *tr.sample(t), coulomb_velocity=0.01))
    s = np.linalg.svd(W1, compute_uv=False)
    assert regressor_condition(robot, tr, t, base, coulomb_velocity=0.01) == pytest.approx(s[0] / s[-1], rel=1e-10)
    assert regressor_condition(robot, tr, t, coulomb_velocity=0.01) == pytest.approx(s[0] / s[-1], rel=1e-10)


# ---------------------------------------------------------------------- the zero-phase filter
def test_zero_phase_filter_gain_is_the_squared_butterworth_magnitude():
    """filtfilt of a sine at f: amplitude |H(f)|² = 1/(1 + (f/f_c)^{2N}) and no phase — ½ at the cut-off,
    1/(1 + 2^{2N}) at twice it (N = 4: 1/257; N = 2: 1/17), 1 at DC; too few samples, a cut-off at or past the
    Nyquist frequency and orders outside 1..10 are refused by name."""
    T = 0.002
    t = np.arange(0.0, 40.0, T)
    mid = slice(len(t) // 4, -len(t) // 4)
    for order, fc in ((4, 5.0), (2, 8.0), (1, 3.0)):
        filt = ZeroPhaseFilter(cutoff=fc, order=order)
        for f in (fc, 2 * fc, 0.2 * fc):
            x = np.sin(2 * np.pi * f * t)
            y = filt.lowpass(x, T)
            gain = 1.0 / (1.0 + (f / fc) ** (2 * order))
            # the digital filter (bilinear transform) matches the analogue magnitude to ≈ (π f T)² here
            assert np.max(np.abs(y[mid] - gain * x[mid])) < 0.02 * max(gain, 0.05), (order, fc, f)
        assert np.allclose(filt.lowpass(np.full((200, 2), 3.0), T), 3.0)
    filt = ZeroPhaseFilter(cutoff=5.0, order=4)
    # the ends are padded by odd reflection (2x₀ − x): a ramp stays a ramp at its first sample (1e-3; 2e-2 unpadded)
    ramp = 2.0 * t[:2000] + 1.0
    yr = filt.lowpass(ramp, T)
    assert abs(yr[0] - ramp[0]) < 1e-3
    assert filt.lowpass(np.ones(16), T).shape == (16,)
    with pytest.raises(ModelError, match=r"^15 samples are too few for the zero-phase filter \(needs > 15\)$"):
        filt.lowpass(np.ones(15), T)
    with pytest.raises(ModelError, match=r"needs > 9\)"):
        ZeroPhaseFilter(cutoff=5.0, order=2).lowpass(np.ones(9), T)
    for fc in (0.0, -1.0, 250.0, float("nan")):
        with pytest.raises(ModelError, match=r"filter cutoff .* Hz must be in \(0, 250\) Hz \(the Nyquist frequency of "
                                             r"T = 0.002 s\)"):
            ZeroPhaseFilter(cutoff=fc).lowpass(np.ones(100), T)
    assert ZeroPhaseFilter(cutoff=249.0, order=1).lowpass(np.ones(100), T).shape == (100,)
    for order in (0, 11, 2.0):
        with pytest.raises(ModelError, match=rf"^filter order must be an integer in \[1, 10\] \(got {order}\)$"):
            ZeroPhaseFilter(cutoff=5.0, order=order).lowpass(np.ones(100), T)
    assert ZeroPhaseFilter(cutoff=5.0, order=np.int64(10)).lowpass(np.ones(200), T).shape == (200,)
    assert ZeroPhaseFilter() == ZeroPhaseFilter(cutoff=15.0, order=4)


def test_filter_derivatives_are_central_differences_of_the_filtered_signal():
    """q̇, q̈ are central differences (exact for a quadratic in the interior) of the filtered q, along axis 0;
    centre_held averages each held torque with the one before, column by column."""
    T = 0.01
    t = np.arange(0.0, 4.0, T)
    q = np.stack([0.5 * 3.0 * t ** 2 - t, np.sin(2 * np.pi * 0.2 * t)], axis=1)
    filt = ZeroPhaseFilter(cutoff=10.0, order=4)
    qf, qd, qdd = filt.derivatives(q, T)
    assert np.allclose(qf, filt.lowpass(q, T))
    assert np.allclose(qd[1:-1], (qf[2:] - qf[:-2]) / (2 * T), rtol=1e-12, atol=1e-12)
    assert np.allclose(qdd[1:-1], (qd[2:] - qd[:-2]) / (2 * T), rtol=1e-12, atol=1e-10)
    assert np.allclose(qd[0], (qf[1] - qf[0]) / T)
    inner = slice(100, -100)
    assert np.allclose(qdd[inner, 0], 3.0, atol=1e-3) and np.allclose(qd[inner, 0], 3.0 * t[inner] - 1.0, atol=1e-3)
    tau = np.array([[1.0, 10.0], [3.0, 20.0], [5.0, 0.0]])
    out = centre_held(tau)
    assert np.array_equal(out, [[1.0, 10.0], [2.0, 15.0], [4.0, 10.0]]) and out is not tau
    assert np.array_equal(tau[1], [3.0, 20.0])
    assert np.array_equal(centre_held([[2]]), [[2.0]]) and centre_held([[2]]).dtype == float
