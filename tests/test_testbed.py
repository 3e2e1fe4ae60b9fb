"""Model error, the free-space approach and the a465-testbed scenario (testbed.py, model_error.py)."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.errors import ScenarioError
from forcectl.sim.experiment import build, run
from forcectl.model.model_error import apply_model_error
from forcectl.results.result import Result
from forcectl.model.robot import load_robot
from forcectl.scenario import ModelScaleSpec, PerturbSpec, load_scenario

T = 0.007
#: the test bed started 4 s before t_i (2.5 s move, 1.5 s pressing) and run 4 s past it
SHORT = ["timing.t_start=11.0", "approach.duration=2.5", "timing.t_end=19.0", "metrics.transient=2.0"]
#: the same run with nothing of the test bed but the approach and the compliant wall
EXACT = ["model_error=null", "sensors=null", "actuators=null", "plant.coulomb=false", "plant.friction=0.0"]


@pytest.fixture(scope="module")
def short_testbed() -> Result:
    return run(scenario=load_scenario("a465-testbed", SHORT))


# ---------------------------------------------------------------------- model error
def test_uniform_scaling_scales_H_and_g_exactly():
    """Masses, inertias about the COM and armature × s (COM fixed): H(q) × s and g(q) × s."""
    r = load_robot("a465_3dof")
    s = 1.15
    rs, f = apply_model_error(r, ModelScaleSpec(mass=s, inertia=s, armature=s), label="plant")
    q = np.array([0.3, 0.7, 1.1])
    assert np.allclose(rs.inertia(q), s * r.inertia(q), rtol=1e-12, atol=0)
    assert np.allclose(rs.gravity(q), s * r.gravity(q), rtol=1e-12, atol=1e-14)
    assert f["mass"] == [s, s, s] and f["damping"] == [1.0, 1.0, 1.0]
    assert r.inertia(q) == pytest.approx(load_robot("a465_3dof").inertia(q))  # the nominal is untouched


def test_friction_armature_and_com_factors():
    r = load_robot("a465_3dof")
    rs, _ = apply_model_error(r, ModelScaleSpec(armature=0.8, damping=[1.5, 1.0, 2.0], coulomb=0.5, com=0.9))
    assert rs.armature == pytest.approx(0.8 * r.armature)
    assert rs.damping == pytest.approx([7.5, 5.0, 10.0])
    assert np.diag(rs.D) == pytest.approx([7.5, 5.0, 10.0])  # the matrix the controller uses follows
    assert rs.coulomb_friction == pytest.approx(0.5 * r.coulomb_friction)
    for i in range(1, r.model.njoints):
        assert np.asarray(rs.model.inertias[i].lever) == pytest.approx(0.9 * np.asarray(r.model.inertias[i].lever))


def test_random_perturbation_is_seeded_and_bounded():
    r = load_robot("a465_3dof")
    spec = lambda seed: ModelScaleSpec(perturb=PerturbSpec(seed=seed, mass=0.2, inertia=0.2, armature=0.1))  # noqa
    _, f1 = apply_model_error(r, spec(4))
    _, f2 = apply_model_error(r, spec(4))
    _, f3 = apply_model_error(r, spec(5))
    assert f1 == f2 and f1 != f3
    assert all(0.8 <= x <= 1.2 for x in f1["mass"]) and all(0.9 <= x <= 1.1 for x in f1["armature"])
    assert f1["com"] == [1.0, 1.0, 1.0]  # spread 0: exact, although drawn (the draws keep their order)


@pytest.mark.parametrize("override, key", [
    ("model_error={plant: {mass: 0}}", "model_error.plant.mass"),
    ("model_error={controller: {damping: -1}}", "model_error.controller.damping"),
    ("model_error={plant: {perturb: {mass: 1.5}}}", "model_error.plant.perturb.mass"),
    ("model_error={plant: {masses: 1.1}}", "model_error.plant.masses"),
])
def test_bad_model_error_names_the_key(override, key):
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", [override])
    assert key in [p for p, _ in exc.value.problems], exc.value.problems


def test_wrong_number_of_factors_names_the_model():
    with pytest.raises(ScenarioError) as exc:
        build(load_scenario("a465-paper", ["model_error={plant: {mass: [1.1, 1.2]}}"]))
    assert exc.value.problems[0][0] == "model_error.plant"


def test_testbed_models_differ_as_specified_and_are_recorded():
    exp = build(load_scenario("a465-testbed", SHORT))
    pm, cm = exp.meta["plant_model"], exp.meta["controller_model"]
    for lp, lc in zip(pm["links"], cm["links"]):
        assert lp["mass"] == pytest.approx(1.15 * lc["mass"])
        assert np.array(lp["inertia_com"]) == pytest.approx(1.15 * np.array(lc["inertia_com"]))
    assert pm["armature"] == pytest.approx([0.8 * a for a in cm["armature"]])
    assert pm["damping"] == pytest.approx([1.5 * d for d in cm["damping"]])
    assert exp.meta["model_error"]["plant"]["mass"] == [1.15] * 3
    assert exp.controller.robot is exp.controller_robot and exp.plant.robot is exp.plant_robot
    assert exp.controller_robot is not exp.plant_robot


# ---------------------------------------------------------------------- the approach
@pytest.mark.parametrize("override, key", [
    ("approach.home=[0.0, 0.0]", "approach.home"),
    ("approach.home=[0.0, 0.7, 0.7]", "approach.home"),  # the tool would start inside the wall
    ("approach.home=[0.0, 2.0, 1.0]", "approach.home"),  # outside the joint limits (J2 ±90°)
    ("approach.duration=16.0", "approach.duration"),
    ("plant={type: rigid}", "approach"),  # bilateral: it cannot start away from the wall
])
def test_bad_approach_names_the_key(override, key):
    with pytest.raises(ScenarioError) as exc:
        build(load_scenario("a465-testbed", [override]))
    assert key in [p for p, _ in exc.value.problems], exc.value.problems


def test_approach_switches_once_at_t_i_and_keeps_free_motion_before(short_testbed):
    r = short_testbed
    sw = [e for e in r.events if e["kind"] == "force_control"]
    assert len(sw) == 1
    k = int(np.searchsorted(r.t, 15.0 - 1e-12))
    assert sw[0]["t"] == pytest.approx(r.t[k])  # the first sample at or after t_i
    assert r.t[k - 1] < 15.0
    before = r.t < 15.0
    assert np.all(r["lambda_d"][before] == 0.0)  # no force control before t_i
    made = [e["t"] for e in r.events if e["kind"] == "contact_made"]
    assert made and 11.0 < made[0] < 15.0  # the tool touched the wall during the approach
    assert r["lambda"][k - 1, 0] > 1.0  # and was pressing on it when force control began
    assert r["x"][0] == pytest.approx([0.4564, 0.0, 0.635], abs=1e-3)  # it started at home
    assert r.meta["plot_window"] == [15.0, 19.0] and r.meta["metrics_from"] == 17.0  # figures from t_i
    assert np.all(np.isfinite(r["q"]))


def test_short_testbed_run_tracks_the_force(short_testbed):
    """4 s after t_i with sensors, model error, friction and the compliant wall: over [17, 19] s RMS Δλ below
    1.5 N (measured 0.09 N), RMS z below 1e-3 rad (measured 4.2e-4); the tracking error at least 20× that of
    the same run on an exact model (measured 110×)."""
    m = short_testbed.metrics
    assert m["t_from"] == 17.0
    assert m["rms_delta_lambda"] < 1.5
    assert m["max_delta_lambda"] < 3.0
    assert m["rms_z"] < 1e-3
    exact = run(scenario=load_scenario("a465-testbed", SHORT + EXACT)).metrics
    assert exact["rms_delta_lambda"] < 0.01
    assert m["rms_q_tilde"] > 20 * exact["rms_q_tilde"]
    assert m["saturated_time"] == 0.0


def test_testbed_csv_has_true_and_measured_signals(short_testbed, tmp_path):
    short_testbed.save(tmp_path, figures=False)
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in ["lambda", "lambda_meas", "Fy", "Fz", "q_meas1", "q_meas2", "q_meas3", "lambda_d", "phi"]:
        assert col in header, col
    back = Result.from_csv(tmp_path / "timeseries.csv")
    sel = back.t > 14.0  # pressing on the wall
    e = (back["lambda_meas"] - back["lambda"])[sel, 0]
    assert np.std(e) == pytest.approx(0.2, rel=0.1)  # σ = 0.2 N, resolution 0.025 N
    qm = back["q_meas"] / 1.571e-5
    assert np.max(np.abs(qm - np.round(qm))) < 1e-3  # encoder counts (CSV keeps 10 digits)
    assert np.max(np.abs(back["q_meas"] - back["q"])) <= 1.571e-5 / 2 + 1e-9
    assert np.max(np.abs(back["F"][sel, 1])) > 0.1  # contact friction makes the tangential force real


def test_same_seed_same_run_other_seed_other_run():
    ov = ["timing.t_end=15.5", "sensors={seed: 3, encoder: {resolution: 1.571e-5}, force: {noise: 0.2}}"]
    a = run(scenario=load_scenario("a465-paper", ov))
    b = run(scenario=load_scenario("a465-paper", ov))
    c = run(scenario=load_scenario("a465-paper", ov + ["sensors.seed=4"]))
    for name in ("q", "lambda", "lambda_meas", "tau", "qhat"):
        assert np.array_equal(a[name], b[name]), name
    assert not np.array_equal(a["lambda_meas"], c["lambda_meas"])


def test_reproduce_testbed_writes_both_folders_and_prints_both_columns(tmp_path, capsys):
    from forcectl.cli.main import main

    code = main(["reproduce", "--testbed", "--quiet", "--out", str(tmp_path), "--set", "timing.t_end=15.3"])
    out = capsys.readouterr().out
    assert code == 0
    for name in ("a465-paper", "a465-testbed"):
        for f in ("timeseries.csv", "metrics.json", "scenario.yaml", "fig2.png", "fig3.png"):
            assert (tmp_path / name / f).is_file(), (name, f)
    header = [ln for ln in out.splitlines() if ln.startswith("metric")][0]
    assert "a465-paper" in header and "a465-testbed" in header
    assert "saturated time [s]" in out
    # the closing line names the files as written: every figure, no hidden marker, data first
    last = out.strip().splitlines()[-1]
    assert last == (f"written: {tmp_path / 'a465-paper'} and {tmp_path / 'a465-testbed'} (timeseries.csv, "
                    "metrics.json, scenario.yaml, fig2.png, fig3.png, forces.png, lyapunov.png)")


def test_joint_space_approach_also_reaches_the_wall():
    res = run(scenario=load_scenario("a465-testbed", ["timing.t_start=11.0", "approach.duration=2.5",
                                                      "approach.path=joint", "timing.t_end=15.2",
                                                      "metrics.transient=0.0"]))
    made = [e["t"] for e in res.events if e["kind"] == "contact_made"]
    assert made and made[0] < 15.0
    assert res.meta["approach"]["path"] == "joint"
    k = int(np.searchsorted(res.t, 15.0))
    assert res["lambda"][k - 1, 0] > 1.0
    assert res["qd"][k - 1] == pytest.approx(res.meta["approach"]["q_target"], abs=1e-12)


def test_approach_reference_hands_over_at_t_i_and_the_switch_keeps_or_passes_the_gains():
    """Before t_i (less 1e-12 s of rounding) the free move and λ_d = 0; from then on the path's reference; the
    switch event at t_i calls the controller's switch with the new gains only when there are some."""
    from forcectl.sim.testbed import Approach, ApproachReference

    class Joint:
        def __call__(self, t):
            return np.full(3, t), np.ones(3), np.zeros(3)

        def cartesian(self, t):
            return np.array([t, 1.0, 1.0])

    free = lambda t: (np.full(3, -t), -np.ones(3), np.zeros(3))  # noqa: E731
    ref = ApproachReference(free, lambda t: np.array([-t, 0.0, 0.0]), Joint(), lambda t: np.array([5.0, 6.0]) * t,
                            t_switch=15, m=2)
    assert ref.t_switch == 15.0 and isinstance(ref.t_switch, float)
    for t, before in ((14.0, True), (15.0 - 2e-12, True), (15.0 - 1e-12, False), (15.0 - 0.5e-12, False), (15.0, False),
                      (16.0, False)):
        q = ref.joint(t)[0]
        assert np.array_equal(q, np.full(3, -t if before else t)), t
        assert np.array_equal(ref.cartesian(t), [-t, 0.0, 0.0] if before else [t, 1.0, 1.0]), t
        assert np.array_equal(ref.force(t), [0.0, 0.0] if before else [5.0 * t, 6.0 * t]), t
    assert ref.force(0.0).shape == (2,)
    calls = []

    class Ctrl:
        name = "paper"

        def switch(self, *args, **kw):
            calls.append((args, kw))

    ap = Approach(q0=np.zeros(3), free_reference=free, reference=ref, t_switch=15.0, x_home=np.zeros(3),
                  x_target=np.ones(3), meta={})
    cons, jref, force, gains = object(), object(), object(), object()
    sw = ap.switch(Ctrl(), cons, jref, force, gains)
    assert (sw.t, sw.kind) == (15.0, "force_control")
    assert sw.detail == "free motion (m = 0) -> hybrid force control; observer state kept, Delta F = 0"
    assert calls == []  # nothing happens before the loop runs the event
    sw.action()
    assert calls == [((cons, jref, force), {"gains": gains})]
    ap.switch(Ctrl(), cons, jref, force, None).action()
    assert calls[-1] == ((cons, jref, force), {})

    class NoSwitch:
        name = "impedance-like"

    with pytest.raises(ScenarioError) as exc:
        ap.switch(NoSwitch(), cons, jref, force, None)
    assert exc.value.problems == [("approach", "controller 'impedance-like' has no free-motion mode to switch from "
                                               "(no switch())")]
    with pytest.raises(ScenarioError) as exc:
        ap.switch(object(), cons, jref, force, None)
    assert exc.value.problems == [("approach", "controller '?' has no free-motion mode to switch from (no switch())")]


def test_scenario_model_error_is_applied_to_each_side_and_named_by_it():
    """The plant's and the controller's model each get their own factors, the perturbed one says so in its name,
    the factors go to the metadata; no model_error: the models as given; a bad side is named."""
    from forcectl.sim.experiment import PaperReference
    from forcectl.sim.testbed import apply_scenario_model_error

    rc, rp = load_robot("a465_3dof"), load_robot("a465_3dof")
    c, p, out = apply_scenario_model_error(load_scenario("a465-paper"), rc, rp)
    assert c is rc and p is rp and out is None
    sc = load_scenario("a465-paper", ["model_error={plant: {mass: 1.1}, controller: {damping: 0.9}}"])
    c, p, out = apply_scenario_model_error(sc, rc, rp)
    assert p.name == "a465_3dof [plant model error]" and c.name == "a465_3dof [controller model error]"
    assert out["plant"]["mass"] == [1.1] * 3 and out["controller"]["damping"] == [0.9] * 3
    q = np.array([0.1, 0.5, 1.0])
    np.testing.assert_allclose(p.gravity(q), 1.1 * rp.gravity(q), rtol=1e-12)  # g is linear in the masses
    np.testing.assert_allclose(c.damping, 0.9 * rc.damping, rtol=1e-15)
    for side in ("plant", "controller"):
        with pytest.raises(ScenarioError) as exc:
            apply_scenario_model_error(load_scenario("a465-paper", [f"model_error={{{side}: {{mass: [1.1, 1.2]}}}}"]),
                                       rc, rp)
        assert exc.value.problems[0][0] == f"model_error.{side}" and "2" in exc.value.problems[0][1]
    # the paper's reference: the joint reference, its Cartesian path and λ_d, each at the time asked
    class J:
        def __call__(self, t):
            return np.full(3, t), np.zeros(3), np.zeros(3)

        def cartesian(self, t):
            return np.array([t, -t, 0.0])

    ref = PaperReference(J(), lambda t: np.array([2.0 * t]))
    assert np.array_equal(ref.joint(0.25)[0], [0.25] * 3) and np.array_equal(ref.cartesian(0.5), [0.5, -0.5, 0.0])
    assert np.array_equal(ref.force(1.5), [3.0])


def test_scenario_sensors_and_the_checks_preflight_adds(monkeypatch):
    """No sensors and no actuators: the ideal loop (None); actuators alone saturate at the plant robot's limits
    with the controller's T. preflight asks for MuJoCo only for a MuJoCo plant, and loads the robot with the
    scenario's contact frame."""
    from forcectl.errors import DependencyError
    from forcectl.plants import mujoco as mj
    from forcectl.sim.preflight import preflight
    from forcectl.sim.testbed import scenario_sensors
    from forcectl.task.surfaces import Plane

    robot = load_robot("a465_3dof")
    wall = Plane([-1, 0, 0], [0.626, 0, 0])
    assert scenario_sensors(load_scenario("a465-paper"), robot, wall) is None
    suite = scenario_sensors(load_scenario("a465-paper", ["actuators={saturate: true}"]), robot, wall)
    assert suite.encoder is None and suite.force is None
    np.testing.assert_array_equal(suite.actuator.limits, robot.torque_limits)
    assert suite.actuator.T == 0.007
    testbed = scenario_sensors(load_scenario("a465-testbed"), robot, wall)
    assert testbed.encoder is not None and testbed.force.surface is wall  # λ_meas along the real surface's normal
    only = scenario_sensors(load_scenario("a465-paper", ["sensors={encoder: {resolution: 1.0e-5}}"]), robot, wall)
    assert only.encoder is not None and only.actuator is None  # sensors without actuators

    def missing():
        raise DependencyError("no mujoco here")

    monkeypatch.setattr(mj, "import_mujoco", missing)
    preflight(load_scenario("a465-paper"), quiet=True)  # the rigid plant needs no MuJoCo
    with pytest.raises(DependencyError, match="no mujoco here"):
        preflight(load_scenario("a465-paper", ["plant={type: mujoco}"]), quiet=True)
    with pytest.raises(ScenarioError) as exc:
        preflight(load_scenario("a465-paper", ["robot.contact_frame=no_such_frame"]), quiet=True)
    assert exc.value.problems[0][0] == "robot.model" and "no_such_frame" in exc.value.problems[0][1]
