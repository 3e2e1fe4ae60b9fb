"""Gains for any robot: the gain tools on 6- and 7-joint arms, the divergence message, and its advice.

The arms are the UR5 and the Panda of example-robot-data (tests/arms.py). The checks the message
names are recomputed here from H(q) of the model with NumPy, independently of gain_advice.py.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

from forcectl.errors import DivergenceError
from forcectl.sim.experiment import build, run
from forcectl.studies.gain_map import gain_map
from forcectl.scenario import load_scenario
from forcectl.theory import check_gains, suggest_gains

from arms import panda_params, ur5_params

TABLE = """name: {name}
robot: {{model: {model}}}
surface: {{type: plane, normal: [0.0, 0.0, 1.0], point: [0.0, 0.0, {z}]}}
reference:
  t_i: 0.0
  t_f: 4.0
  path: {{type: circle, center: [{cx}, {cy}, {z}], radius: 0.05, u: [1.0, 0.0, 0.0], v: [0.0, 1.0, 0.0]}}
  force: {{type: constant, value: 20.0}}
controller: {{type: hybrid_observer, Lambda: 20.0, K_R: {K_R}, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}}
plant: {{type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}}
timing: {{T: 0.007, t_start: 0.0, t_end: 1.5}}
initial: {{observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}}
metrics: {{transient: 0.5}}
"""


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    d = tmp_path_factory.mktemp("arms")
    out = {}
    for name, params, z, cx, cy, K_R in (("ur5-table", ur5_params(d), 0.25, 0.55, 0.1, 30.0),
                                         ("panda-table", panda_params(d), 0.40, 0.46, 0.0, 40.0)):
        p = d / f"{name}.yaml"
        p.write_text(TABLE.format(name=name, model=params, z=z, cx=cx, cy=cy, K_R=K_R))
        out[name] = p
    return out


def _reference_poses(sc, count=9):
    exp = build(sc)
    t = np.linspace(sc.timing.t_start, sc.timing.t_end, count)
    t = sc.timing.t_start + sc.timing.T * np.round((t - sc.timing.t_start) / sc.timing.T)
    return exp.controller_robot, [exp.reference.joint(float(ti))[0] for ti in t]


@pytest.mark.parametrize("name, n", [("ur5-table", 6), ("panda-table", 7)])
def test_divergence_names_the_failed_check_and_its_advice_converges(arms, name, n):
    """K_R too stiff for T = 7 ms: the run diverges, the message names the sample-time limit of the
    velocity loop (and the r-dynamics) with numbers, and the gains it suggests converge."""
    sc = load_scenario(str(arms[name]))
    with pytest.raises(DivergenceError) as info:
        run(scenario=sc, figures=False)
    hint = info.value.hint
    assert "sample_time_velocity" in hint and "r_dynamics" in hint, hint
    robot, poses = _reference_poses(sc)
    assert robot.n == n
    T, K_R, D = sc.timing.T, float(sc.controller.K_R), np.diag(robot.damping)
    ratio_ref = T * max(np.linalg.eigvals(np.linalg.solve(robot.inertia(q), K_R * np.eye(n) + D)).real.max()
                        for q in poses)
    assert ratio_ref > 2.0  # the failing check, recomputed: the sample-time limit of the velocity loop is passed
    m = re.search(r"try K_R = ([0-9.eE+-]+) I, k_d = ([0-9.eE+-]+)", hint)
    assert m, hint
    k, kd = float(m.group(1)), float(m.group(2))
    # the advice passes every check at the reference poses, recomputed here
    lam = min(np.linalg.eigvalsh(robot.inertia(q))[0] for q in poses)
    assert kd * lam > k
    assert T * (kd + 20.0) <= 1.0 + 1e-3
    assert T * max(np.linalg.eigvals(np.linalg.solve(robot.inertia(q), k * np.eye(n) + D)).real.max()
                   for q in poses) < 1.0 + 1e-3
    good = run(scenario=load_scenario(str(arms[name]), [f"controller.K_R={k!r}", f"controller.k_d={kd!r}"]),
               figures=False)
    nx = good["norm_x"]
    assert good.status == "ok" and nx[-1] < 0.05 * nx[0]
    assert good.metrics["rms_delta_lambda"] < 0.05 and good.metrics["rms_cartesian_error"] < 1e-3


def test_gain_tools_on_a_6_joint_arm_do_not_crash_and_say_what_is_certified(arms, tmp_path):
    """UR5: the joint-box search error exceeds λ_h (once a math domain error); the report says the
    sufficient conditions are not certified, still evaluates the practical checks, and --suggest's
    practical pair passes them; a one-cell gain map runs and draws."""
    sc = load_scenario(str(arms["ur5-table"]), ["timing.t_end=0.5"])
    rep = check_gains(sc, budget=100, refine=0, poses=5)
    rb = rep.robot
    assert rb.lambda_h.error_bound > rb.lambda_h.value > 0 and not rb.certified
    for key in ("43", "44"):
        c = rep.condition(key)
        assert not c.holds and "not certified" in c.label
    assert not rep.theorem_holds and rep.certified_radius == 0.0
    robot, poses = _reference_poses(sc, 5)
    lam_ref = min(np.linalg.eigvalsh(robot.inertia(q))[0] for q in poses)
    c = rep.condition("practical_reference")
    assert c.lhs == pytest.approx(60.0 * lam_ref, rel=1e-9) and not c.holds
    sug = suggest_gains(sc, report=rep)
    assert all(ch.holds for ch in sug.practical_checks) and len(sug.practical_checks) == 4
    ok = rep.evaluate(K_R=sug.practical_K_R, k_d=sug.practical_k_d)
    assert ok.practical_holds
    gm = gain_map(sc, [sug.practical_K_R], [sug.practical_k_d], t_end=0.5, jobs=1, report=rep, frozen_points=2)
    assert gm.cells[0].status == "converged"
    paths = gm.save(tmp_path)
    assert all(p.stat().st_size > 0 for p in paths)


def test_visited_region_bounds_contain_what_the_run_visits():
    """A465, a = 1e-4: the bounds over the cubes about the reference poses are certified and used by
    (43)-(44); random joint vectors inside those cubes never beat them (independent sampling)."""
    rep = check_gains("a465-paper", radius=1e-4, overrides=["timing.t_end=20"], poses=21)
    assert rep.visited_used and rep.bounds is rep.visited and rep.bounds_used == "visited region"
    vb, rho = rep.visited, rep.visited_radius
    assert rho >= rep.region.q_tilde_max  # the cubes hold the region's q~ bound
    assert vb.lambda_h.conservative > rep.robot.lambda_h.conservative  # tighter than the joint box
    from forcectl.model.robot import load_robot

    robot = load_robot("a465_3dof")
    rng = np.random.default_rng(0)
    poses = np.asarray(rep.reference.poses)
    lo = np.inf
    hi = 0.0
    for _ in range(400):
        q = poses[rng.integers(len(poses))] + rng.uniform(-rho, rho, 3)
        w = np.linalg.eigvalsh(robot.inertia(q))
        lo, hi = min(lo, w[0]), max(hi, w[-1])
    assert vb.lambda_h.conservative <= lo and hi <= vb.lambda_H.conservative
    assert vb.lambda_h.value - lo < 0.01 * lo  # and the value found is the sampled minimum to 1 %
    assert rep.condition("44").rhs == pytest.approx((20.0 + rep.region.alpha) / vb.lambda_h.conservative)
