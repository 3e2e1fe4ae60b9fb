"""Theorem 3.1 as tools (issue 4): domain bounds against a closed form, the conditions, the gain
suggestion in closed loop, the sample-time bound, the Lyapunov evidence and the gain map."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import scipy.optimize
import yaml

from forcectl import cli
from forcectl.errors import DivergenceError
from forcectl.sim.experiment import run
from forcectl.studies.gain_map import map_executor, parse_grid
from forcectl.task.reference import JointReference, make_path
from forcectl.model.robot import RobotModel, load_robot
from forcectl.scenario import Scenario, load_scenario
from forcectl.task.surfaces import Constraint, make_surface
from forcectl.theory import (EULER_BOUND, check_gains, observer_step_ratio, robot_bounds, suggest_gains,
                             tensor_norm)
import dataclasses
import json
import re
import scipy.linalg
from forcectl import theory
from forcectl.errors import ForcectlError, ScenarioError
from forcectl.theory.advice import PracticalCheck, suggest_practical
from forcectl.theory import (ASSUMPTIONS, Condition, DomainSearch, Extremum, GainReport, GainSuggestion, ReferenceStats, RegionBounds, RobotBounds, format_report, format_suggestion, save_report, visited_bounds)

# --------------------------------------------------------------------------- a planar arm with a closed form
# Two links in the x-z plane, both joints about the horizontal y axis, masses m1 at lc1 and m2 at lc2
# (almost point masses: small inertias I1, I2 about y), contact frame at the tip l1 + l2.
M1, LC1, I1, L1 = 1.0, 0.5, 1e-4, 0.5
M2, LC2, I2, L2 = 1.0, 0.4, 2e-4, 0.4
Q2_LO, Q2_HI = -2.3, 2.9
PLANAR_URDF = f"""<?xml version="1.0"?>
<robot name="planar2">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3.0" upper="3.0" effort="100" velocity="5"/>
    <dynamics damping="0.5" friction="0.0"/></joint>
  <link name="l1"><inertial><origin xyz="0 0 {LC1}"/><mass value="{M1}"/>
    <inertia ixx="1e-4" iyy="{I1}" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 {L1}"/><axis xyz="0 1 0"/><limit lower="{Q2_LO}" upper="{Q2_HI}" effort="100" velocity="5"/>
    <dynamics damping="0.5" friction="0.0"/></joint>
  <link name="l2"><inertial><origin xyz="0 0 {LC2}"/><mass value="{M2}"/>
    <inertia ixx="1e-4" iyy="{I2}" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="tip_joint" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0 0 {L2}"/></joint>
  <link name="tip"/>
</robot>
"""
# H = [[A + 2b cos q2, c + b cos q2], [c + b cos q2, c]]
A = I1 + I2 + M1 * LC1**2 + M2 * (L1**2 + LC2**2)
B = M2 * L1 * LC2
C = I2 + M2 * LC2**2


def planar_eigs(u: float) -> tuple[float, float]:
    """Eigenvalues of H at cos q2 = u."""
    tr = A + C + 2 * B * u
    det = (A + 2 * B * u) * C - (C + B * u) ** 2
    d = math.sqrt(tr * tr - 4 * det)
    return (tr - d) / 2, (tr + d) / 2


def planar_closed_form() -> tuple[float, float, float]:
    """λ_h, λ_H and k_c of the planar arm over q2 ∈ [Q2_LO, Q2_HI].

    H depends on q2 through u = cos q2 only. With p(λ, u) = det(H − λI), dλ/du = −p_u/p_λ and
    p_u = −2b(λ + bu), so an eigenvalue is stationary in u only where λ = −bu; substituting in
    p = 0 gives 2b²u² + b(A + C)u + C(A − C) = 0, i.e. u = −C/b (λ = C) or u = −(A − C)/(2b)
    (λ = (A − C)/2). The extrema over the interval of u are among these and its end points.

    C(q, x) = h [[x2, x1 + x2], [−x1, 0]] with h = −b sin q2 (Christoffel form), so
    ‖C(q, x)‖ = |h| σ(x) with σ of the 2×2 matrix N(x); for x = (cos θ, sin θ), φ = 2θ,
    ‖N‖_F² = 2 + sin φ and det N = (1 + cos φ + sin φ)/2, hence
    σ_max = (√(3 + 2 sin φ + cos φ) + √(1 − cos φ))/2, maximised over φ (one variable).
    """
    u_end = [math.cos(Q2_LO), math.cos(Q2_HI)] + ([1.0] if Q2_LO < 0 < Q2_HI else [])
    u_lo, u_hi = min(u_end), max(u_end)
    cands = [u_lo, u_hi] + [u for u in (-C / B, -(A - C) / (2 * B)) if u_lo <= u <= u_hi]
    lam_h = min(planar_eigs(u)[0] for u in cands)
    lam_H = max(planar_eigs(u)[1] for u in cands)

    def sigma(p: float) -> float:
        return (math.sqrt(3 + 2 * math.sin(p) + math.cos(p)) + math.sqrt(1 - math.cos(p))) / 2

    grid = np.linspace(0, 2 * np.pi, 20001)
    p0 = grid[int(np.argmax([sigma(p) for p in grid]))]
    res = scipy.optimize.minimize_scalar(lambda p: -sigma(p), bounds=(p0 - 1e-3, p0 + 1e-3), method="bounded",
                                         options={"xatol": 1e-13})
    sin_max = 1.0 if Q2_LO < math.pi / 2 < Q2_HI else max(abs(math.sin(Q2_LO)), abs(math.sin(Q2_HI)))
    return lam_h, lam_H, B * sin_max * -res.fun


@pytest.fixture(scope="module")
def planar_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("planar_theory")
    (d / "planar2.urdf").write_text(PLANAR_URDF)
    params = {"urdf": "planar2.urdf", "contact_frame": "tip", "damping": [0.5, 0.5],
              "branches": {"elbow": {"seed": [0.6, -1.4], "joint": "j2", "sign": -1}}, "default_branch": "elbow"}
    (d / "planar2.yaml").write_text(yaml.safe_dump(params))
    return d


@pytest.fixture(scope="module")
def planar(planar_files) -> RobotModel:
    return load_robot(str(planar_files / "planar2.yaml"))


def planar_scenario(planar_files, **controller) -> Scenario:
    """The planar arm pushing 5 N on the wall x = 0.55 m at a fixed point, T = 2 ms, β = 1, ξ = 0.01."""
    ctrl = {"type": "hybrid_observer", "Lambda": 20.0, "K_R": 5.0, "k_d": 50.0, "k_f": 10.0, "xi": 0.01, "beta": 1.0}
    ctrl.update(controller)
    return Scenario.from_dict({
        "name": "planar-wall", "robot": {"model": str(planar_files / "planar2.yaml")},
        "surface": {"type": "plane", "normal": [-1.0, 0.0, 0.0], "point": [0.55, 0.0, 0.0]},
        "reference": {"t_i": 0.0, "t_f": 1.0, "path": {"type": "point", "point": [0.55, 0.0, 0.5]},
                      "force": {"type": "constant", "value": 5.0}},
        "controller": ctrl, "plant": {"type": "rigid", "h": 0.001, "baumgarte": 50.0},
        "timing": {"T": 0.002, "t_start": 0.0, "t_end": 1.0},
        "initial": {"observation_error": 1e-3}, "metrics": {"transient": 0.3}})


# --------------------------------------------------------------------------- domain bounds
def test_planar_model_is_the_closed_form(planar):
    """The URDF really is the arm of the closed form: H and C(q, x) agree to rounding."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.array([rng.uniform(-3, 3), rng.uniform(Q2_LO, Q2_HI)])
        u, h = math.cos(q[1]), -B * math.sin(q[1])
        H = np.array([[A + 2 * B * u, C + B * u], [C + B * u, C]])
        assert np.abs(planar.inertia(q) - H).max() < 1e-12
        x = rng.standard_normal(2)
        Cx = h * np.array([[x[1], x[0] + x[1]], [-x[0], 0.0]])
        assert np.abs(planar.coriolis(q, x) - Cx).max() < 1e-12


def test_planar_bounds_match_closed_form_within_search_error(planar):
    lam_h, lam_H, k_c = planar_closed_form()
    rb = robot_bounds(planar)
    assert rb.search.gridded == ["j2"] and "j1" in rb.search.fixed  # H does not depend on q1
    for found, exact in ((rb.lambda_h, lam_h), (rb.lambda_H, lam_H), (rb.k_c, k_c)):
        # the true extremum lies between the value found and its conservative end
        lo, hi = sorted((found.value, found.conservative))
        assert lo - 1e-12 <= exact <= hi + 1e-12, (found, exact)
        assert found.error_bound < 1e-4 * exact  # and the bound is tight enough to matter
    assert rb.k_c_frobenius >= k_c - 1e-12  # the rigorous upper bound is an upper bound
    assert rb.lambda_d == pytest.approx(0.5)


def test_coarse_grid_bound_is_honest(planar):
    """Without refinement or branch and bound, a 7-cell grid misses the extrema, and the stated
    search error still covers the distance to the closed form."""
    lam_h, lam_H, k_c = planar_closed_form()
    rb = robot_bounds(planar, points_per_axis=7, refine=0, levels=0)
    for found, exact in ((rb.lambda_h, lam_h), (rb.lambda_H, lam_H), (rb.k_c, k_c)):
        assert abs(found.value - exact) > 1e-4 * exact  # the grid alone is visibly off
        lo, hi = sorted((found.value, found.conservative))
        assert lo - 1e-12 <= exact <= hi + 1e-12, (found, exact)


def test_tensor_norm_against_brute_force():
    rng = np.random.default_rng(3)
    T = rng.standard_normal((3, 3, 3))
    val, w = tensor_norm(T)
    dirs = rng.standard_normal((20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    brute = np.linalg.norm(np.einsum("ijk,nk->nij", T, dirs), ord=2, axis=(1, 2)).max()
    assert brute <= float(val) + 1e-12  # sampling never beats the power method
    assert float(val) == pytest.approx(brute, rel=2e-3)
    assert np.linalg.norm(np.einsum("ijk,k->ij", T, w), 2) == pytest.approx(float(val), rel=1e-9)


# --------------------------------------------------------------------------- conditions and suggestion
def test_suggested_gains_converge_from_inside_the_region(planar_files):
    base = planar_scenario(planar_files)
    rep = check_gains(base)
    assert rep.region.a == pytest.approx(rep.region.x0_norm)  # default a = ||x(0)||: the start is inside S_a
    sug = suggest_gains(base, margin=0.2, report=rep)
    assert sug.warnings == []  # T (k_d + λ_max(Λ)) is well below 1 here
    assert sug.K_R == pytest.approx(1.2 * (rep.region.mu1 + 1.0))
    assert sug.k_d == pytest.approx(1.2 * (sug.K_R + rep.region.alpha) / rep.bounds.lambda_h.conservative)
    tuned = planar_scenario(planar_files, K_R=sug.K_R, k_d=sug.k_d)
    rep2 = check_gains(tuned)
    assert rep2.theorem_holds and rep2.practical_holds
    assert rep2.condition("43").margin > 0 and rep2.condition("44").margin > 0
    assert rep2.certified_radius >= rep2.region.a
    res = run(scenario=tuned)
    nx, V = res["norm_x"], res["V"]
    assert nx[0] == pytest.approx(rep2.region.x0_norm, rel=1e-9)  # theory's x(0) is the loop's x(0)
    assert nx[-1] < 1e-3 * nx[0]
    assert np.all(np.diff(V) < 0)  # with (43)-(44) satisfied V falls at every sample of this run
    assert res.metrics["rms_delta_lambda"] < 1e-3


def test_gain_pair_failing_43_is_reported(planar_files):
    rep = check_gains(planar_scenario(planar_files))
    sug = suggest_gains(planar_scenario(planar_files), report=rep)
    low = 0.5 * (rep.region.mu1 + 1.0)
    bad = rep.evaluate(K_R=low, k_d=sug.k_d)
    c43 = bad.condition("43")
    assert not c43.holds and c43.margin == pytest.approx(low - (rep.region.mu1 + 1.0))
    assert bad.condition("44").holds  # lowering K_R only eases (44)
    assert [c.key for c in bad.failed() if c.required] == ["43"]
    assert not bad.theorem_holds


def test_paper_gains_fail_the_check_on_the_a465():
    rep = check_gains("a465-paper-gains")
    assert not rep.theorem_holds and not rep.practical_holds
    c44 = rep.condition("44")
    assert not c44.holds and c44.lhs == 8.0 and c44.rhs > 100.0
    # the condition that matters first: k_d λ_min(H) ≈ 8 · 0.38 = 3 against λ_max(K_R) = 70
    cr = rep.condition("practical_reference")
    assert not cr.holds and cr.lhs == pytest.approx(8.0 * 0.385, rel=0.01) and cr.rhs == 70.0
    assert not rep.condition("frozen").holds
    assert 0.33 < rep.robot.lambda_h.value < 0.345 and rep.robot.lambda_h.error_bound < 0.05
    # the reference gains pass the practical checks and still fail the (very conservative) theorem
    ok = check_gains("a465-paper")
    assert ok.practical_holds and not ok.theorem_holds
    assert ok.certified_radius == 0.0  # no region is certified: even a -> 0 needs k_d > ~500
    assert (20.0 + ok.limit.alpha) / ok.robot.lambda_h.conservative > 300.0


def test_cli_gains_check_exit_status(capsys):
    assert cli.main(["gains", "check", "a465-paper-gains", "--suggest"]) == 1
    out = capsys.readouterr().out
    assert "FAILS *" in out and "suggested gains" in out and "T(k_d + lambda_max(Lambda))" in out
    assert cli.main(["gains", "check", "a465-paper", "--require", "practical"]) == 0
    assert cli.main(["gains", "check", "a465-paper-gains", "--require", "practical"]) == 1
    assert cli.main(["gains", "check", "a465-paper", "--radius", "-1"]) == 2  # bad input


# --------------------------------------------------------------------------- practical checks in closed loop
def test_sample_time_bound_numerically():
    """T(k_d + λ_max(Λ)) = 1 converges, 2.1 diverges (A465, K_R = 20I, Λ = 20I, T = 7 ms), and the
    suggestion warns past the bound."""
    T, lam = 0.007, 20.0
    kd_ok, kd_bad = 1.0 / T - lam, 2.1 / T - lam
    assert observer_step_ratio(T, kd_ok, lam) == pytest.approx(1.0)
    sc = load_scenario("a465-paper", ["timing.t_end=16.5", f"controller.k_d={kd_ok}"])
    assert run(scenario=sc).metrics["status"] == "ok"
    with pytest.raises(DivergenceError):
        run(scenario=load_scenario("a465-paper", ["timing.t_end=16.5", f"controller.k_d={kd_bad}"]))
    rep = check_gains("a465-paper", k_d=kd_bad)
    assert not rep.condition("sample_time").holds and rep.condition("sample_time").rhs == EULER_BOUND


def test_velocity_loop_sample_time_bound_numerically():
    """T λ_max(H⁻¹(K_R + D)) ≈ 1.8 converges and ≈ 2.1 diverges (k_d above the frozen threshold)."""
    outcomes = {}
    for kr in (95.0, 110.0):
        rep = check_gains("a465-paper", overrides=["timing.t_end=17"], K_R=kr)
        kd = 1.3 * rep.frozen_kd
        ratio = rep.evaluate(k_d=kd, thresholds=False).condition("sample_time_velocity").lhs
        try:
            run(scenario=load_scenario("a465-paper", ["timing.t_end=17", f"controller.K_R={kr}", f"controller.k_d={kd}"]))
            outcomes[kr] = (ratio, True)
        except DivergenceError:
            outcomes[kr] = (ratio, False)
    assert outcomes[95.0][0] < 2.0 and outcomes[95.0][1]
    assert outcomes[110.0][0] > 2.0 and not outcomes[110.0][1]


def test_frozen_linearisation_predicts_divergence():
    """The frozen-pose threshold for K_R = 70 over the window [15, 16.5] s separates the outcomes."""
    rep = check_gains("a465-paper", overrides=["timing.t_end=16.5"], K_R=70.0)
    kd_star = rep.frozen_kd
    assert 40.0 < kd_star < 90.0  # far below 70/λ_min(H) ≈ 180: the constrained direction decides
    with pytest.raises(DivergenceError):
        run(scenario=load_scenario("a465-paper", ["timing.t_end=16.5", "controller.K_R=70", f"controller.k_d={0.8 * kd_star}"]))
    res = run(scenario=load_scenario("a465-paper", ["timing.t_end=16.5", "controller.K_R=70",
                                                    f"controller.k_d={1.25 * kd_star}"]))
    assert res["norm_x"][-1] < 0.1 * res["norm_x"][0]


# --------------------------------------------------------------------------- Lyapunov evidence
def test_logged_V_is_the_papers_V_and_decreases():
    """V and ‖x‖ in the log equal (37) and (32) recomputed from the logged signals with (9), (18),
    and V falls along the exact-model reference run."""
    sc = load_scenario("a465-paper", ["timing.t_end=17.5"])
    res = run(scenario=sc)
    robot = load_robot("a465_3dof")
    con = Constraint(robot, make_surface(sc.surface.model_dump()))
    jref = JointReference(robot, make_path(sc.reference.path.model_dump(), sc.reference.t_i, sc.reference.t_f),
                          branch=sc.robot.branch)
    T, Lam, beta, xi = sc.timing.T, sc.controller.Lambda, sc.controller.beta, sc.controller.xi
    dlam = res["lambda_meas"][:, 0] - res["lambda_d"][:, 0]
    dF_all = np.concatenate([[0.0], T * np.cumsum(dlam)[:-1]])  # ΔF used at sample k: Σ_{j<k} T Δλ_j (11)
    for k in list(range(0, 30, 3)) + list(range(100, len(res.t), 97)):
        t, q, qdot = res.t[k], res["q"][k], res["qdot"][k]
        q_d, qd_d, _ = jref(float(t))
        J, Jp = con.jacobian(q), con.pinv(q)
        dF = np.array([dF_all[k]])
        qdot_r = (np.eye(3) - Jp @ J) @ (qd_d - Lam * (res["qhat"][k] - q_d)) + Jp @ (-beta * con.phi(q) + xi * dF)
        s, r = qdot - qdot_r, qdot - res["qdot_o"][k]
        H = robot.inertia(q)
        V = 0.5 * (s @ H @ s + r @ H @ r + xi * dF @ dF)
        assert res["V"][k] == pytest.approx(V, rel=1e-8, abs=1e-18)
        assert res["norm_x"][k] == pytest.approx(math.sqrt(s @ s + r @ r + dF @ dF), rel=1e-8)
    m = res.metrics
    assert m["V_transient_increase_fraction"] == 0.0  # V falls at every sample of the transient
    assert m["V_increase_fraction"] == 0.0  # and never rises by more than 1 % in a sample afterwards
    assert m["V_max_relative_increase"] < 1e-2
    assert m["V_decay"] < 1e-5  # six orders of magnitude below V(t_i)


# --------------------------------------------------------------------------- gain map
def test_map_executor_keeps_order():
    assert map_executor(abs, [-3, 1, -2], jobs=2) == [3, 1, 2]
    assert map_executor(abs, [-3, 1, -2], jobs=1) == [3, 1, 2]


def test_parse_grid_rejects_bad_input():
    assert parse_grid(["K_R=20,10", "k_d=8"]) == {"K_R": [10.0, 20.0], "k_d": [8.0]}
    from forcectl.errors import ScenarioError

    for bad in (["K_R=1,2"], ["K_R=1", "k_d=x"], ["K_R=1", "k_d=-2"], ["Lambda=1", "k_d=2"]):
        with pytest.raises(ScenarioError):
            parse_grid(bad)


def test_gain_map_tiny_grid(tmp_path):
    assert cli.main(["gains", "map", "a465-paper", "--grid", "K_R=20,70", "--grid", "k_d=8,60", "--t-end", "15.7",
                     "--jobs", "2", "--out", str(tmp_path / "map")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "map" / "gains_map.csv")))
    assert len(rows) == 4
    by = {(float(r["K_R"]), float(r["k_d"])): r for r in rows}
    assert by[(70.0, 8.0)]["status"] == "diverged"  # the paper's gains
    assert by[(20.0, 60.0)]["status"] == "converged"  # the reference gains
    assert by[(20.0, 60.0)]["frozen_abscissa"] and float(by[(20.0, 60.0)]["frozen_abscissa"]) < 0
    assert all(r["theorem_43_44"] == "0" for r in rows)
    assert (tmp_path / "map" / "gains_map.png").stat().st_size > 10_000
    assert (tmp_path / "map" / "gains_map_summary.json").is_file()


def test_map_executor_runs_a_small_map_in_process_and_a_large_one_on_the_cluster(monkeypatch):
    """With local workers, tasks whose estimated remaining time is below the cluster's overhead run in
    this process; past it the rest goes to the engine, the results in task order either way."""
    import time as _time

    from forcectl.studies import engine, gain_map as gm

    sent: list[list] = []

    def fake_run_tasks(fn, tasks, scheduler=None, workers=None):
        sent.append(list(tasks))
        return [fn(t) for t in tasks]

    monkeypatch.setattr(engine, "run_tasks", fake_run_tasks)
    assert map_executor(abs, [-3, 1, -2, 5], jobs=2) == [3, 1, 2, 5] and sent == []  # fast tasks: in process

    def slow_abs(x):
        _time.sleep(0.02)
        return abs(x)

    monkeypatch.setattr(gm, "CLUSTER_OVERHEAD_S", 0.01)  # any remaining work is worth the cluster
    assert map_executor(slow_abs, [-3, 1, -2, 5, -7], jobs=2) == [3, 1, 2, 5, 7]
    assert sent == [[-2, 5, -7]]  # the first two always run here; the estimate sent the rest
    sent.clear()
    assert map_executor(slow_abs, [-3, 1, -2], jobs=1) == [3, 1, 2] and sent == []  # one worker: never a cluster
    assert map_executor(slow_abs, [-3, 1], jobs=2, scheduler="tcp://x:1") == [3, 1] and sent == [[-3, 1]]


# ---- Theorem 3.1's quantities (43)–(49) from their definitions, the searches against closed forms, the report's text
# --------------------------------------------------------------------------- the report's text
def _search(kind: str = "joint box", fixed: dict | None = None) -> DomainSearch:
    return DomainSearch(gridded=["j2", "j3"], fixed={"j1": 0.0} if fixed is None else fixed, lower=[-2.5, -1.25],
                        upper=[2.5, 3.0], points_per_axis=7, spacing=[5 / 7, 4.25 / 7], n_points=49,
                        refinement="refined somehow", lipschitz_lambda=1.5, lipschitz_kc=[0.25, 0.5], kind=kind)


def _bounds(lh: float = 0.25, err: float = 0.0125, kind: str = "joint box", scale: float = 1.0) -> RobotBounds:
    return RobotBounds(lambda_h=Extremum(lh, [0.0, 1.5, -0.5], 0.2625, err, "min"),
                       lambda_H=Extremum(2.5 * scale, [0.0, 0.0, 0.0], 2.375, 0.125, "max"),
                       k_c=Extremum(0.75 * scale, [0.0, 1.25, 0.0], 0.7, 0.05, "max"), k_c_frobenius=0.9 * scale,
                       lambda_d=0.5, search=_search(kind, {} if kind != "joint box" else None))


HAND_REF = ReferenceStats(times=[0.0, 0.5, 1.0], poses=[[0.0, 0.0, 0.0]] * 3, lambda_min_H=[0.5, 0.25, 0.375],
                          h_normal=[1.0, 0.75, 1.25], m_eff=[2.0, 3.0, 2.5], qdot_d_norm=[0.0, 0.125, 0.0],
                          jpinv_norm=[4.0, 4.5, 5.0], dQ_norm=[1.5, 1.75, 1.625], dJpinv_norm=[6.0, 5.5, 7.25],
                          H=[], J=[], D=[0.5, 0.5, 0.5])


HAND_CONDS = [Condition("43", "lambda_min(K_R) > mu1 + 1", 20.0, 2.875, True, 17.125, True, "x"),
              Condition("44", "k_d > (lambda_max(K_R) + alpha)/lambda_h", 60.0, 123.4567, False, -63.4567, True, "x"),
              Condition("frozen", "max Re eig < 0", -0.5, 0.0, True, 0.5, False, "x"),
              Condition("sample_time", "T (k_d + lambda_max(Lambda)) < 2", 0.7, 2.0, True, 1.3, False, "x")]


def _hand_report() -> GainReport:
    """Region bounds 0.125, 0.25, … (a → 0: half of each) in the field order of RegionBounds."""
    g = {"Lambda": [20.0, 20.0, 20.0], "K_R": [20.0, 10.0, 20.0], "k_d": 60.0, "k_f": 10.0, "xi": [0.01],
         "beta": 1.5, "T": 0.007}
    return GainReport(scenario="hand-made", gains=g, robot=_bounds(), region=RegionBounds(*[0.125 * (i + 1) for i in range(20)]),
                      limit=RegionBounds(*[0.0625 * (i + 1) for i in range(20)]), reference=HAND_REF,
                      conditions=list(HAND_CONDS), certified_radius=0.0125, frozen_kd=42.125,
                      assumptions=list(ASSUMPTIONS) + ["a note"], visited=_bounds(0.375, 0.0625, "visited region", 0.5),
                      visited_radius=0.25, visited_used=True)


def _hand_reports() -> tuple[GainReport, GainReport, GainReport]:
    rep = _hand_report()
    # the joint box not certified (λ_h − error < 0), no visited region searched (its radius as large as the box)
    uncertified = dataclasses.replace(rep, robot=_bounds(0.01, 0.02), visited=None, visited_radius=0.75,
                                      visited_used=False, certified_radius=0.0, frozen_kd=math.inf,
                                      assumptions=list(ASSUMPTIONS), conditions=HAND_CONDS[:1] + HAND_CONDS[2:])
    not_used = dataclasses.replace(rep, visited_used=False, visited_radius=math.nan, assumptions=list(ASSUMPTIONS))
    return rep, uncertified, not_used


#: the lines the three hand-made reports share: title and gains, the joint domain, the reference and region tables
_REPORT_HEAD = [
    'Theorem 3.1 check: scenario hand-made',
    'gains: Lambda = 20 I, K_R = [20, 10, 20], k_d = 60, k_f = 10, xi = 0.01, beta = 1.5, T = 0.007 s',
    '',
    'joint domain (Properties 2.1, 2.4; eq. 49)',
    '  grid 7x7 = 49 points over j2 in [-2.5, 2.5], j3 in [-1.25, 3] (h = 0.714, 0.607 rad); H independent of j1 = 0; refined somehow',
]


_REPORT_DOMAIN = [
    '  lambda_H = max_q lambda_max(H)              2.5 kg m^2  search error +0.125 (grid 2.375, at q = 0 I)',
    '  k_c = max_q max_|x|=1 ||C(q,x)||           0.75 kg m^2  search error +0.05 (grid 0.7, at q = [0, 1.25, 0])',
    '  k_c upper bound (Frobenius)                 0.9 kg m^2',
    '  lambda_d = lambda_max(D) (49)               0.5 N m s/rad',
]


_REPORT_REFERENCE_AND_REGION = [
    '',
    'reference: 3 poses over t in [0, 1] s',
    '  lambda_min(H(q_d))                   min       0.25   max        0.5  kg m^2',
    '  h_n, inertia along J_phi^T           min       0.75   max       1.25  kg m^2',
    '  m_eff = 1/(J_phi H^-1 J_phi^T)       min          2   max          3  kg',
    '  ||qdot_d||                           min          0   max      0.125  rad/s',
    '  ||J+||                               min          4   max          5  1/m',
    "  max_|w|=1 ||Q'[w]||                  min        1.5   max       1.75  1/rad",
    "  max_|w|=1 ||J+'[w]||                 min        5.5   max       7.25  1/(m rad)",
    '',
    'region (33)-(41): a = 0.125 (||x(0)|| = 0.25), lambda_1 = 0.375, lambda_2 = 0.5, x_max = sqrt(lambda_2/lambda_1) a = 0.625',
    '  bound                                                 a     a -> 0',
    '  z_max                                              0.75      0.375 rad',
    '  q~_max                                            0.875     0.4375 rad',
    '  max_t ||qdot_d||                                      1        0.5 rad/s',
    '  a_max >= ||qdot_d - Lambda(q^ - q_d)||            1.125     0.5625 rad/s',
    '  b_max = xi_max x_max                               1.25      0.625 N s',
    '  qdot_r_max >= ||qdot_r||                            1.5       0.75 rad/s',
    '  mu1 (45)                                          1.875     0.9375 ',
    '  mu2 (46)                                              2          1 ',
    '  mu3 (47)                                          2.125      1.062 ',
    '  M_e (35)-(36)                                      2.25      1.125 1/s',
    '  mu4 = M_e lambda_H (48)                           2.375      1.188 ',
    '  alpha = mu2 + (lambda_d + mu3 + mu4)^2/4            2.5       1.25 ',
    '',
    '  condition                      lhs         rhs      margin  verdict      inequality',
    '  43                              20       2.875       17.12  holds *      lambda_min(K_R) > mu1 + 1',
]


REPORT_USED = [
    *_REPORT_HEAD,
    '  lambda_h = min_q lambda_min(H)             0.25 kg m^2  search error -0.0125 (grid 0.2625, at q = [0, 1.5, -0.5])',
    *_REPORT_DOMAIN,
    '',
    'visited region (used by (43)-(44)): refined somehow',
    '  lambda_h                                  0.375 kg m^2  search error -0.0625',
    '  lambda_H                                   1.25 kg m^2  search error +0.125',
    '  k_c                                       0.375 kg m^2  search error +0.05',
    *_REPORT_REFERENCE_AND_REGION,
    '  44                              60       123.5      -63.46  FAILS *      k_d > (lambda_max(K_R) + alpha)/lambda_h',
    '  frozen                        -0.5           0         0.5  holds        max Re eig < 0',
    '  sample_time                    0.7           2         1.3  holds        T (k_d + lambda_max(Lambda)) < 2',
    '  (* = required by Theorem 3.1; margin > 0 holds, < 0 fails)',
    '',
    'even as a -> 0, (43) needs lambda_min(K_R) > 1.938 and (44) needs k_d > 68 for this K_R (alpha -> 1.25, c = lambda_d + mu3 + mu4 -> 2.75, of which beta lambda_H = 2.062)',
    'largest radius a for which (43)-(44) hold with these gains: 0.0125',
    'frozen linearisation stable at every reference pose for k_d > 42.12 (this K_R)',
    '',
    'Theorem 3.1, (43)-(44): FAIL; practical (reference poses, frozen linearisation, both sample-time figures): hold',
    '',
    'notes:',
    '  - a note',
    '',
]


REPORT_UNCERTIFIED = [
    *_REPORT_HEAD,
    '  lambda_h = min_q lambda_min(H)             0.01 kg m^2  search error -0.02 (grid 0.2625, at q = [0, 1.5, -0.5])',
    *_REPORT_DOMAIN,
    '  NOT CERTIFIED: the search error of lambda_h exceeds lambda_h (a coarse grid over many joints)',
    '  visited region: q~_max + half a pose step = 0.75 rad, as large as the joint box: the joint box is the visited region',
    '  (43)-(44) use the joint-box bounds as estimates (not certified)',
    *_REPORT_REFERENCE_AND_REGION,
    '  frozen                        -0.5           0         0.5  holds        max Re eig < 0',
    '  sample_time                    0.7           2         1.3  holds        T (k_d + lambda_max(Lambda)) < 2',
    '  (* = required by Theorem 3.1; margin > 0 holds, < 0 fails)',
    '',
    'even as a -> 0, (43) needs lambda_min(K_R) > 1.938 and (44) needs k_d > 2125 for this K_R (alpha -> 1.25, c = lambda_d + mu3 + mu4 -> 2.75, of which beta lambda_H = 3.938)',
    'largest radius a for which (43)-(44) hold with these gains: none',
    'frozen linearisation stable at every reference pose for k_d > inf (this K_R)',
    '',
    'Theorem 3.1, (43)-(44): hold; practical (reference poses, frozen linearisation, both sample-time figures): hold',
    '',
]


REPORT_NOT_USED = [
    *_REPORT_HEAD,
    '  lambda_h = min_q lambda_min(H)             0.25 kg m^2  search error -0.0125 (grid 0.2625, at q = [0, 1.5, -0.5])',
    *_REPORT_DOMAIN,
    '',
    'visited region (NOT CERTIFIED (search error >= lambda_h, or its q~ bound leaves the cubes): not used): refined somehow',
    '  lambda_h                                  0.375 kg m^2  search error -0.0625',
    '  lambda_H                                   1.25 kg m^2  search error +0.125',
    '  k_c                                       0.375 kg m^2  search error +0.05',
    '  (43)-(44) use the joint-box bounds',
    *_REPORT_REFERENCE_AND_REGION,
    '  44                              60       123.5      -63.46  FAILS *      k_d > (lambda_max(K_R) + alpha)/lambda_h',
    '  frozen                        -0.5           0         0.5  holds        max Re eig < 0',
    '  sample_time                    0.7           2         1.3  holds        T (k_d + lambda_max(Lambda)) < 2',
    '  (* = required by Theorem 3.1; margin > 0 holds, < 0 fails)',
    '',
    'even as a -> 0, (43) needs lambda_min(K_R) > 1.938 and (44) needs k_d > 89.47 for this K_R (alpha -> 1.25, c = lambda_d + mu3 + mu4 -> 2.75, of which beta lambda_H = 3.938)',
    'largest radius a for which (43)-(44) hold with these gains: 0.0125',
    'frozen linearisation stable at every reference pose for k_d > 42.12 (this K_R)',
    '',
    'Theorem 3.1, (43)-(44): FAIL; practical (reference poses, frozen linearisation, both sample-time figures): hold',
    '',
]


SUGGESTION = [
    'suggested gains for a = 0.0125 (margin 20 % on each lower bound)',
    '  (43)-(44):                  K_R = 3.45 I, k_d = 1234   T(k_d + lambda_max(Lambda)) = 8.78',
    '  proof bound, best split:    K_R = 2.5 I, k_d = 456.2   T(k_d + lambda_max(Lambda)) = 3.33',
    '  practical (all checks):     K_R = 20 I, k_d = 62.5   T(k_d + lambda_max(Lambda)) = 0.5775',
    '    k_d min lambda_min(H) = 24.5, needs > 20',
    '    T (k_d + lambda_max(Lambda)) = 2.5, needs < 1 (FAILS)',
    '  T lambda_max(H^-1 (K_R + D)) of the three: 0.125, 0.0625, nan',
    '  sample-time bounds used: explicit-Euler observer update T(k_d + lambda_max(Lambda)) < 2 (warning above 1); zero-order-hold velocity loop T lambda_max(H^-1 (K_R + D)) < 2',
    'warning: w one',
    'warning: w two',
]


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_report_text_line_by_line():
    """Every line of ``forcectl gains check``'s table for the three hand-made reports.

    Hand-checked numbers: with the visited region in use, (44) as a → 0 needs k_d > (20 + 1.25)/(0.375 − 0.0625)
    = 68, c = 0.5 + 1.0625 + 1.1875 = 2.75, β λ_H = 1.5 (1.25 + 0.125) = 2.0625; without it, the joint box's
    (20 + 1.25)/(0.25 − 0.0125) = 89.47, or, not certified, its λ_h found: 21.25/0.01 = 2125.
    """
    tail = ["bounds used:"] + [f"  - {a}" for a in ASSUMPTIONS]
    for rep, expected in zip(_hand_reports(), (REPORT_USED, REPORT_UNCERTIFIED, REPORT_NOT_USED)):
        assert format_report(rep).split("\n") == expected + tail


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_suggestion_text_line_by_line():
    sug = GainSuggestion(margin=0.2, K_R=3.45, k_d=1234.5, proof_K_R=2.5, proof_k_d=456.25, practical_K_R=20.0,
                         practical_k_d=62.5, step_ratio=8.78, proof_step_ratio=3.33, practical_step_ratio=0.5775,
                         velocity_step_ratios=[0.125, 0.0625, math.nan], T=0.007, T_max=0.0008, radius=0.0125,
                         warnings=["w one", "w two"],
                         practical_checks=[PracticalCheck("r_dynamics", "k_d min lambda_min(H)", 24.5, 20.0, True, 0.816),
                                           PracticalCheck("sample_time", "T (k_d + lambda_max(Lambda))", 2.5, 1.0, False, 2.5)])
    assert format_suggestion(sug).split("\n") == SUGGESTION


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_vec_fmt_and_domain_description():
    vec, fmt = theory.text._vec, theory.text._fmt
    assert vec([3.0, 3.0]) == "3 I" and vec([5.0]) == "5" and vec([2.5, 2.5, 2.5]) == "2.5 I"
    assert vec([0.0, 1e-15]) == "[0, 1e-15]"  # a difference of exactly 1e-15 is not "equal"
    assert vec([1.0, 1.0 + 2.0 ** -52]) == "1 I"
    assert vec((1.23456, -2.0, 0.5)) == "[1.235, -2, 0.5]"
    assert fmt(math.nan) == "nan" and fmt(math.inf) == "inf" and fmt(-math.inf) == "-inf" and fmt(1234.5678) == "1235"
    assert fmt(0.000123456) == "0.0001235"
    assert _search().describe() == ("grid 7x7 = 49 points over j2 in [-2.5, 2.5], j3 in [-1.25, 3] (h = 0.714, 0.607 "
                                    "rad); H independent of j1 = 0; refined somehow")
    assert _search(fixed={}).describe() == ("grid 7x7 = 49 points over j2 in [-2.5, 2.5], j3 in [-1.25, 3] (h = 0.714, "
                                            "0.607 rad); H independent of none; refined somehow")
    assert _search(fixed={"j1": 0.125, "j4": -1.5}).describe().endswith("H independent of j1 = 0.125, j4 = -1.5; refined somehow")
    assert _search("visited region").describe() == "refined somehow"


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_save_report_and_to_dict(tmp_path):
    rep, uncertified, _ = _hand_reports()
    d = rep.to_dict()
    assert d["theorem_holds"] is False and d["practical_holds"] is True
    assert d["scenario"] == "hand-made" and d["conditions"][1]["rhs"] == 123.4567 and d["visited_used"] is True
    assert d["robot"]["lambda_h"] == {"value": 0.25, "q": [0.0, 1.5, -0.5], "grid_value": 0.2625, "error_bound": 0.0125,
                                      "kind": "min"}
    assert uncertified.to_dict()["theorem_holds"] is True and uncertified.to_dict()["visited"] is None
    sug = GainSuggestion(margin=0.2, K_R=3.0, k_d=40.0, proof_K_R=2.0, proof_k_d=30.0, practical_K_R=math.nan,
                         practical_k_d=math.nan, step_ratio=0.5, proof_step_ratio=0.25, practical_step_ratio=math.nan,
                         velocity_step_ratios=[0.1, 0.05, math.nan], T=0.007, T_max=0.016, radius=0.125)
    p = save_report(rep, str(tmp_path / "report.json"), sug)
    assert p == tmp_path / "report.json"
    text = p.read_text()
    assert text.startswith('{\n  "scenario": "hand-made",\n  "gains": {\n    "Lambda": [\n')  # indent 2
    back = json.loads(text)
    assert back["suggestion"]["K_R"] == 3.0 and back["suggestion"]["practical_k_d"] is None  # nan → null
    assert back["suggestion"]["velocity_step_ratios"] == [0.1, 0.05, None] and back["suggestion"]["warnings"] == []
    assert back["theorem_holds"] is False and back["practical_holds"] is True and back["frozen_kd"] == 42.125
    q = save_report(uncertified, tmp_path / "plain.json")
    back = json.loads(q.read_text())
    assert "suggestion" not in back and back["frozen_kd"] is None and back["certified_radius"] == 0.0
    assert back["theorem_holds"] is True


HA = I1 + I2 + M1 * LC1 ** 2 + M2 * (L1 ** 2 + LC2 ** 2)


HB = M2 * L1 * LC2


HC = I2 + M2 * LC2 ** 2


def _link(name: str, mass: float, com: float, iyy: float, izz: float = 1e-4) -> str:
    return (f'<link name="{name}"><inertial><origin xyz="0 0 {com}"/><mass value="{mass}"/>'
            f'<inertia ixx="{iyy}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial></link>')


def _joint(name: str, parent: str, child: str, z: float, lo: float, hi: float, axis: str = "0 1 0") -> str:
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 {z}"/><axis xyz="{axis}"/><limit lower="{lo}" upper="{hi}" effort="100" velocity="5"/>'
            f'</joint>')


def _urdf(body: str, last: str, tip: float) -> str:
    return (f'<?xml version="1.0"?><robot name="arm"><link name="base"/>{body}'
            f'<joint name="tip_joint" type="fixed"><parent link="{last}"/><child link="tip"/>'
            f'<origin xyz="0 0 {tip}"/></joint><link name="tip"/></robot>')


PLANAR2 = _urdf(_joint("j1", "base", "l1", 0.0, 0.2, 3.0) + _link("l1", M1, LC1, I1)
                + _joint("j2", "l1", "l2", L1, Q2_LO, Q2_HI) + _link("l2", M2, LC2, I2), "l2", L2)


# three links about y (H depends on q2 and q3; q3's box narrower than q2's)
PLANAR3 = _urdf(_joint("j1", "base", "l1", 0.0, -3.0, 3.0) + _link("l1", 1.0, 0.25, 1e-3)
                + _joint("j2", "l1", "l2", 0.5, -2.0, 2.5) + _link("l2", 0.8, 0.2, 1e-3)
                + _joint("j3", "l2", "l3", 0.4, -1.0, 0.6) + _link("l3", 0.5, 0.15, 1e-3), "l3", 0.3)


# a wrist that spins an axisymmetric last link about its own axis (z, along the link): H does not depend
# on q3, and C(q, e_3) is not zero (its skew part), so only ∂H/∂q₃ = C + Cᵀ = 0 tells
WRIST = _urdf(_joint("j1", "base", "l1", 0.0, -3.0, 3.0) + _link("l1", 1.0, 0.25, 1e-3)
              + _joint("j2", "l1", "l2", 0.5, -2.0, 2.0) + _link("l2", 0.8, 0.2, 2e-3, 2e-3)
              + _joint("j3", "l2", "l3", 0.4, -3.0, 3.0, "0 0 1") + _link("l3", 0.5, 0.15, 3e-3, 1e-3), "l3", 0.3)


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    d = tmp_path_factory.mktemp("theory_arms")
    out = {}
    for name, text, damping in (("planar2", PLANAR2, [0.5, 0.7]), ("planar3", PLANAR3, [0.5, 0.5, 0.5]),
                                ("wrist", WRIST, [0.5, 0.5, 0.5])):
        (d / f"{name}.urdf").write_text(text)
        out[name] = RobotModel.from_urdf(str(d / f"{name}.urdf"), "tip", damping=damping)
    return out


@pytest.fixture
def _fresh_bounds_cache():
    """The bounds' per-process cache emptied around a test that counts evaluations or patches the search."""
    theory.bounds._BOUNDS_CACHE.clear()
    yield
    theory.bounds._BOUNDS_CACHE.clear()


def planar_eigs_of_q2(q2: float) -> tuple[float, float]:
    u = math.cos(q2)
    tr = HA + HC + 2 * HB * u
    det = (HA + 2 * HB * u) * HC - (HC + HB * u) ** 2
    dd = math.sqrt(tr * tr - 4 * det)
    return (tr - dd) / 2, (tr + dd) / 2


def _sigma_max() -> float:
    """max over unit x of ‖N(x)‖₂, N(x) = [[x₂, x₁ + x₂], [−x₁, 0]] (tests/test_theory.py's closed form)."""
    import scipy.optimize

    def sigma(p: float) -> float:
        return (math.sqrt(3 + 2 * math.sin(p) + math.cos(p)) + math.sqrt(1 - math.cos(p))) / 2

    grid = np.linspace(0, 2 * np.pi, 4001)
    p0 = grid[int(np.argmax([sigma(p) for p in grid]))]
    res = scipy.optimize.minimize_scalar(lambda p: -sigma(p), bounds=(p0 - 2e-3, p0 + 2e-3), method="bounded",
                                         options={"xatol": 1e-13})
    return -float(res.fun)


SIGMA = _sigma_max()


def planar_kc(q2: float) -> float:
    """‖C(q, ·)‖ of the planar arm: C(q, x) = −b sin q₂ N(x)."""
    return HB * abs(math.sin(q2)) * SIGMA


def planar_exact(lo: float, hi: float) -> tuple[float, float, float]:
    """λ_h, λ_H, k_c over q₂ ∈ [lo, hi]: end points, q₂ = 0 and the stationary points of the eigenvalues in
    u = cos q₂ (u = −C/b and u = −(A − C)/(2b), see tests/test_theory.py), and |sin q₂| = 1."""
    cands = [lo, hi] + [x for x in (0.0,) if lo <= x <= hi]
    for u in (-HC / HB, -(HA - HC) / (2 * HB)):
        if -1 <= u <= 1:
            cands += [x for x in (math.acos(u), -math.acos(u)) if lo <= x <= hi]
    kc_c = [lo, hi] + [x for x in (math.pi / 2, -math.pi / 2) if lo <= x <= hi]
    return (min(planar_eigs_of_q2(x)[0] for x in cands), max(planar_eigs_of_q2(x)[1] for x in cands),
            max(planar_kc(x) for x in kc_c))


def _grid(lo: float, hi: float, P: int) -> tuple[np.ndarray, float]:
    h = (hi - lo) / P
    return lo + h * (np.arange(P) + 0.5), h


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_planar_closed_form_is_the_arm(arms):
    rng = np.random.default_rng(7)
    robot = arms["planar2"]
    for _ in range(4):
        q = np.array([rng.uniform(0.2, 3.0), rng.uniform(Q2_LO, Q2_HI)])
        assert np.linalg.eigvalsh(robot.inertia(q)) == pytest.approx(planar_eigs_of_q2(q[1]), rel=1e-12)
        T = np.stack([robot.coriolis(q, e) for e in np.eye(2)], axis=-1)
        assert float(theory.tensor_norm(T)[0]) == pytest.approx(planar_kc(q[1]), rel=1e-9, abs=1e-15)


class _Spy:
    """Counts (and keeps) the points :class:`theory.bounds._JointSlice` is asked to evaluate."""

    def __init__(self, monkeypatch):
        self.points: list[np.ndarray] = []
        eigs, kc = theory.bounds._JointSlice.eigs_at, theory.bounds._JointSlice.kc_many
        spy = self

        def eigs_at(self, X):
            spy.points.append(np.array(X, dtype=float))
            return eigs(self, X)

        def kc_many(self, X):
            spy.points.append(np.array(X, dtype=float))
            return kc(self, X)

        monkeypatch.setattr(theory.bounds._JointSlice, "eigs_at", eigs_at)
        monkeypatch.setattr(theory.bounds._JointSlice, "kc_many", kc_many)

    @property
    def count(self) -> int:
        return sum(len(x) for x in self.points)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_robot_bounds_coarse_grid_every_number_from_the_closed_form(arms, monkeypatch):
    """7 cells over q₂, no refinement, no branch and bound: each extremum is the grid's, and its search
    error is the per-cell bound |λ(q) − λ(c)| ≤ 2(k_c(c) + ‖L‖h/2)·h/2 at the worst cell."""
    spy = _Spy(monkeypatch)
    rb = robot_bounds(arms["planar2"], points_per_axis=7, refine=0, levels=0)
    c, h = _grid(Q2_LO, Q2_HI, 7)
    hw = h / 2
    lmin = np.array([planar_eigs_of_q2(x)[0] for x in c])
    lmax = np.array([planar_eigs_of_q2(x)[1] for x in c])
    kc = np.array([planar_kc(x) for x in c])
    L_kc = 2.0 * float(np.max(np.abs(np.diff(kc)))) / h  # twice the largest neighbour slope
    L_cell = 2.0 * (kc + L_kc * hw)
    s = rb.search
    assert (s.gridded, s.fixed, s.kind) == (["j2"], {"j1": 0.2}, "joint box")
    assert s.lower == [Q2_LO] and s.upper == [Q2_HI] and s.points_per_axis == 7 and s.n_points == 7
    assert s.spacing == pytest.approx([h], rel=1e-15)
    assert s.lipschitz_kc == pytest.approx([L_kc], rel=1e-9)
    assert s.lipschitz_lambda == pytest.approx(float(L_cell.max()), rel=1e-9)
    assert s.refinement == ("L-BFGS-B within the limits from the 0 best cell centres of each extremum (analytic "
                            "gradient 2vᵀC(q,e_k)v for the eigenvalues), then branch and bound: cells that could "
                            "still hold a better value split 3^1-fold up to 0 times (7 evaluations in all)")
    assert spy.count == 7  # the grid's eigenvalues, once
    assert spy.points[0].shape == (7, 1) and np.abs(spy.points[0][:, 0] - c).max() < 1e-15  # the cell centres
    i, j, k = int(np.argmin(lmin)), int(np.argmax(lmax)), int(np.argmax(kc))
    for e, val, at, kind in ((rb.lambda_h, lmin[i], c[i], "min"), (rb.lambda_H, lmax[j], c[j], "max"),
                             (rb.k_c, kc[k], c[k], "max")):
        assert e.kind == kind
        assert e.value == pytest.approx(val, rel=1e-12) and e.grid_value == pytest.approx(val, rel=1e-12)
        assert e.q == pytest.approx([0.2, at], rel=1e-15)
    assert rb.lambda_h.error_bound == pytest.approx(lmin[i] - float(np.min(lmin - L_cell * hw)), rel=1e-9)
    assert rb.lambda_H.error_bound == pytest.approx(float(np.max(lmax + L_cell * hw)) - lmax[j], rel=1e-9)
    assert rb.k_c.error_bound == pytest.approx(float(np.max(kc + L_kc * hw)) - kc[k], rel=1e-9)
    # ‖Σ w_k C_k‖_F² = h² wᵀ[[2, 1], [1, 2]]w: its largest value is 3h², so the Frobenius bound is √3 b max|sin q₂|
    assert rb.k_c_frobenius == pytest.approx(math.sqrt(3) * HB * float(np.max(np.abs(np.sin(c)))), rel=1e-12)
    assert rb.lambda_d == 0.7 and rb.certified is False  # a 7-cell grid cannot certify λ_h > 0 here
    assert rb.lambda_h_bound == rb.lambda_h.value


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_robot_bounds_refinement_and_branch_and_bound_reach_the_closed_form(arms, monkeypatch):
    robot = arms["planar2"]
    lam_h, lam_H, k_c = planar_exact(Q2_LO, Q2_HI)
    # refinement alone (L-BFGS-B from the best cell of each extremum): the closed form, within the optimiser's tolerance
    rb = robot_bounds(robot, points_per_axis=7, refine=1, levels=0)
    c, h = _grid(Q2_LO, Q2_HI, 7)
    for e, exact, grid in ((rb.lambda_h, lam_h, min(planar_eigs_of_q2(x)[0] for x in c)),
                           (rb.lambda_H, lam_H, max(planar_eigs_of_q2(x)[1] for x in c)),
                           (rb.k_c, k_c, max(planar_kc(x) for x in c))):
        assert e.value == pytest.approx(exact, rel=1e-6) and e.grid_value == pytest.approx(grid, rel=1e-12)
        assert abs(e.value - exact) < 1e-2 * abs(grid - exact)  # refinement moved it from the grid to the extremum
    assert planar_eigs_of_q2(rb.lambda_h.q[1])[0] == pytest.approx(rb.lambda_h.value, rel=1e-12)  # q is where it was found
    assert planar_eigs_of_q2(rb.lambda_H.q[1])[1] == pytest.approx(rb.lambda_H.value, rel=1e-12)
    assert planar_kc(rb.k_c.q[1]) == pytest.approx(rb.k_c.value, rel=1e-9)
    assert rb.search.refinement.startswith("L-BFGS-B within the limits from the 1 best cell centres")
    # branch and bound alone: sub-cell centres on the 3-fold lattice of the grid, the bound still covering the
    # closed form, and the number of evaluations the spy counted
    spy = _Spy(monkeypatch)
    rb = robot_bounds(robot, points_per_axis=7, refine=0, levels=3)
    pts = np.concatenate([p.ravel() for p in spy.points])
    lattice = (pts - Q2_LO) / h * 27 - 0.5  # level-l centres lie at lo + (k + ½)h/3^l, on the level-3 lattice too
    assert np.abs(lattice - np.round(lattice)).max() < 1e-6
    assert f"split 3^1-fold up to 3 times ({spy.count} evaluations in all)" in rb.search.refinement
    assert spy.count > 7 + 3 * 3  # every extremum split at least one cell
    for e, exact in ((rb.lambda_h, lam_h), (rb.lambda_H, lam_H), (rb.k_c, k_c)):
        lo_, hi_ = sorted((e.value, e.conservative))
        assert lo_ - 1e-12 <= exact <= hi_ + 1e-12
        assert abs(e.value - exact) < 2e-3 * exact
    assert planar_eigs_of_q2(rb.lambda_h.q[1])[0] == pytest.approx(rb.lambda_h.value, rel=1e-12)
    assert planar_kc(rb.k_c.q[1]) == pytest.approx(rb.k_c.value, rel=1e-9)
    # the defaults: 2500 cells, 3 refinements, 4 levels: the closed form to the optimiser's tolerance, certified
    rb = robot_bounds(robot)
    assert rb.search.points_per_axis == 2500 and rb.search.n_points == 2500
    assert rb.search.refinement.startswith("L-BFGS-B within the limits from the 3 best cell centres")
    assert "up to 4 times" in rb.search.refinement
    for e, exact in ((rb.lambda_h, lam_h), (rb.lambda_H, lam_H), (rb.k_c, k_c)):
        assert e.value == pytest.approx(exact, rel=1e-7)
        assert e.error_bound < 1e-4 * exact
    assert rb.certified and rb.lambda_h_bound == rb.lambda_h.conservative
    assert robot_bounds(robot) is rb  # cached per model and settings
    assert robot_bounds(robot, refine=2) is not rb


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_robot_bounds_grid_size_from_the_budget(arms):
    """P = ⌊budget^(1/d)⌋ (at least 5) per gridded joint, cells in C order of (q₂, q₃)."""
    robot = arms["planar3"]
    rb = robot_bounds(robot, budget=64, refine=0, levels=0)
    s = rb.search
    assert s.gridded == ["j2", "j3"] and s.fixed == {"j1": 0.0}
    assert s.points_per_axis == 8 and s.n_points == 64  # 64^(1/2) = 8 exactly (the 1e-9 guards the rounding)
    assert s.lower == [-2.0, -1.0] and s.upper == [2.5, 0.6]
    assert s.spacing == pytest.approx([4.5 / 8, 1.6 / 8], rel=1e-15)
    assert robot_bounds(robot, budget=24, refine=0, levels=0).search.points_per_axis == 5  # ⌊√24⌋ = 4 → 5
    assert robot_bounds(robot, budget=48, refine=0, levels=0).search.points_per_axis == 6
    c2, _ = _grid(-2.0, 2.5, 8)
    c3, _ = _grid(-1.0, 0.6, 8)
    eig = np.array([[np.linalg.eigvalsh(robot.inertia(np.array([0.0, a, b]))) for b in c3] for a in c2])
    i = np.unravel_index(np.argmin(eig[..., 0]), eig.shape[:2])
    j = np.unravel_index(np.argmax(eig[..., -1]), eig.shape[:2])
    assert rb.lambda_h.value == pytest.approx(eig[..., 0].min(), rel=1e-12)
    assert rb.lambda_h.q == pytest.approx([0.0, c2[i[0]], c3[i[1]]], rel=1e-15, abs=1e-15)
    assert rb.lambda_H.value == pytest.approx(eig[..., -1].max(), rel=1e-12)
    assert rb.lambda_H.q == pytest.approx([0.0, c2[j[0]], c3[j[1]]], rel=1e-15, abs=1e-15)
    Ts = [[np.stack([robot.coriolis(np.array([0.0, a, b]), e) for e in np.eye(3)], axis=-1) for b in c3] for a in c2]
    kc = np.array([[float(theory.tensor_norm(T)[0]) for T in row] for row in Ts])
    L = [2.0 * float(np.abs(np.diff(kc, axis=0)).max()) / (4.5 / 8), 2.0 * float(np.abs(np.diff(kc, axis=1)).max()) / 0.2]
    assert s.lipschitz_kc == pytest.approx(L, rel=1e-9)
    kk = np.unravel_index(np.argmax(kc), kc.shape)
    assert rb.k_c.value == pytest.approx(kc.max(), rel=1e-12)
    assert rb.k_c.q == pytest.approx([0.0, c2[kk[0]], c3[kk[1]]], rel=1e-15, abs=1e-15)
    hw = np.array([4.5 / 16, 0.1])
    assert rb.k_c.error_bound == pytest.approx(float(np.max(kc + np.linalg.norm(L) * np.linalg.norm(hw))) - kc.max(),
                                               rel=1e-9)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_inertia_joints_drops_the_root_and_the_axisymmetric_wrist(arms):
    assert theory.bounds._inertia_joints(arms["planar3"]) == [1, 2]
    assert theory.bounds._inertia_joints(arms["wrist"]) == [1]
    rb = robot_bounds(arms["wrist"], points_per_axis=5, refine=0, levels=0)
    assert rb.search.gridded == ["j2"] and rb.search.fixed == {"j1": 0.0, "j3": 0.0}
    # the wrist joint really does not enter H, and C(q, e₃) is not zero
    q = np.array([0.3, 0.7, 0.0])
    H0 = arms["wrist"].inertia(q)
    for q3 in (-2.0, 1.0, 2.5):
        assert np.abs(arms["wrist"].inertia(np.array([0.3, 0.7, q3])) - H0).max() < 1e-12
    assert np.abs(arms["wrist"].coriolis(np.array([0.3, 0.7, 0.4]), np.array([0.0, 0.5, 1.0]))).max() > 1e-4


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_robot_bounds_with_no_joint_in_h(tmp_path):
    """A pendulum: H is the constant I + m l_c² (its only joint is the root), k_c = 0, one evaluation."""
    (tmp_path / "p.urdf").write_text(_urdf(_joint("j1", "base", "l1", 0.0, 0.25, 1.0) + _link("l1", 2.0, 0.5, 0.01),
                                           "l1", 1.0))
    robot = RobotModel.from_urdf(str(tmp_path / "p.urdf"), "tip", damping=[0.3])
    rb = robot_bounds(robot)
    H = 0.01 + 2.0 * 0.5 ** 2
    for e, kind in ((rb.lambda_h, "min"), (rb.lambda_H, "max")):
        assert e == Extremum(pytest.approx(H, rel=1e-12), [0.25], pytest.approx(H, rel=1e-12), 0.0, kind)
    assert rb.k_c == Extremum(0.0, [0.25], 0.0, 0.0, "max") and rb.k_c_frobenius == 0.0 and rb.lambda_d == 0.3
    s = rb.search
    assert (s.gridded, s.fixed, s.lower, s.upper, s.spacing) == ([], {"j1": 0.25}, [], [], [])
    assert (s.points_per_axis, s.n_points, s.lipschitz_lambda, s.lipschitz_kc) == (1, 1, 0.0, [])
    assert s.refinement.endswith("split 3^0-fold up to 4 times (1 evaluations in all)")
    assert rb.certified
    assert visited_bounds(robot, [np.array([0.5])], 0.1, rb) is rb  # nothing to search
    g = {"Lambda": [20.0], "xi": [0.01], "beta": 1.0}
    ref = dataclasses.replace(HAND_REF, poses=[[0.5], [0.6], [0.7]])
    assert theory.check._visited_region(robot, rb, g, ref, 0.01, 0.01, 0.0) == (None, pytest.approx(math.nan, nan_ok=True),
                                                                           False)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_visited_bounds_coarse_every_number_from_the_closed_form(arms, monkeypatch):
    """Cubes of half-width 0.2 rad about three poses (the last clipped into the box), no branch and bound."""
    robot = arms["planar2"]
    box = robot_bounds(robot, points_per_axis=5, refine=0, levels=0)
    spy = _Spy(monkeypatch)
    poses = [np.array([1.5, -1.2]), np.array([2.0, 2.85]), np.array([1.0, 0.3])]  # no extremum first
    vb = visited_bounds(robot, poses, 0.2, box, levels=0)
    hw = 0.2
    C = np.array([-1.2, Q2_HI - hw, 0.3])
    kc = np.array([planar_kc(x) for x in C])
    faces = np.array([[planar_kc(x - hw), planar_kc(x + hw)] for x in C])
    L_kc = 2.0 * float(np.abs(faces - kc[:, None]).max()) / hw
    L_cell = 2.0 * (kc + L_kc * hw)
    lmin = np.array([planar_eigs_of_q2(x)[0] for x in C])
    lmax = np.array([planar_eigs_of_q2(x)[1] for x in C])
    s = vb.search
    assert (s.gridded, s.fixed, s.kind, s.points_per_axis, s.n_points) == (["j2"], {}, "visited region", 1, 3)
    assert s.lower == pytest.approx([-1.4], rel=1e-15) and s.upper == pytest.approx([Q2_HI], rel=1e-15)
    assert s.spacing == pytest.approx([0.4], rel=1e-15)
    assert s.lipschitz_kc == pytest.approx([L_kc], rel=1e-9)
    assert s.lipschitz_lambda == pytest.approx(float(L_cell.max()), rel=1e-9)
    assert s.refinement == ("visited region: 3 cubes of half-width 0.2 rad about the reference poses (joints j2), "
                            "branch and bound splitting 3^1-fold up to 0 times (3 evaluations); k_c slope constant: "
                            "twice the largest slope to the cube faces' centres")
    assert spy.count == 3 + 6 + 3  # k_c at the centres and the faces, the eigenvalues at the centres
    i, j, k = int(np.argmin(lmin)), int(np.argmax(lmax)), int(np.argmax(kc))
    for e, val, at, kind in ((vb.lambda_h, lmin[i], C[i], "min"), (vb.lambda_H, lmax[j], C[j], "max"),
                             (vb.k_c, kc[k], C[k], "max")):
        assert e.kind == kind
        assert e.value == pytest.approx(val, rel=1e-12) and e.grid_value == pytest.approx(val, rel=1e-12)
        assert e.q == pytest.approx([1.5, at], rel=1e-15)  # the joints H does not depend on are the first pose's
    assert vb.lambda_h.error_bound == pytest.approx(lmin[i] - float(np.min(lmin - L_cell * hw)), rel=1e-9)
    assert vb.lambda_H.error_bound == pytest.approx(float(np.max(lmax + L_cell * hw)) - lmax[j], rel=1e-9)
    assert vb.k_c.error_bound == pytest.approx(float(np.max(kc + L_kc * hw)) - kc[k], rel=1e-9)
    assert vb.k_c_frobenius == pytest.approx(math.sqrt(3) * HB * float(np.max(np.abs(np.sin(C)))), rel=1e-12)
    assert vb.lambda_d == box.lambda_d == 0.7


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_visited_bounds_branch_and_bound_reach_the_closed_form(arms, monkeypatch):
    robot = arms["planar2"]
    box = robot_bounds(robot, points_per_axis=5, refine=0, levels=0)
    poses = [np.array([1.0, 0.3]), np.array([1.5, -1.2]), np.array([2.0, 2.85])]
    C = [0.3, -1.2, Q2_HI - 0.2]
    spy = _Spy(monkeypatch)
    vb = visited_bounds(robot, poses, 0.2, box)
    exact = [planar_exact(x - 0.2, x + 0.2) for x in C]
    for e, val in ((vb.lambda_h, min(x[0] for x in exact)), (vb.lambda_H, max(x[1] for x in exact)),
                   (vb.k_c, max(x[2] for x in exact))):
        lo_, hi_ = sorted((e.value, e.conservative))
        assert lo_ - 1e-12 <= val <= hi_ + 1e-12
        # the extrema sit on the cubes' faces, which the sub-cell centres approach to 0.4/162 rad
        assert abs(e.value - val) < 1e-3 * val and e.error_bound < 0.05 * val
    assert planar_eigs_of_q2(vb.lambda_h.q[1])[0] == pytest.approx(vb.lambda_h.value, rel=1e-12)
    assert planar_eigs_of_q2(vb.lambda_H.q[1])[1] == pytest.approx(vb.lambda_H.value, rel=1e-12)
    assert planar_kc(vb.k_c.q[1]) == pytest.approx(vb.k_c.value, rel=1e-9)
    assert f"up to 4 times ({spy.count - 9} evaluations)" in vb.search.refinement
    # every sub-cell centre lies on the 3-fold lattice of its cube: C − hw + (k + ½)·2hw/3^l (the second
    # evaluation is of the cubes' face points, for k_c's slope)
    pts = np.concatenate([p.ravel() for i, p in enumerate(spy.points) if i != 1])
    res = np.min([np.abs(r - np.round(r)) for r in ((pts - (c - 0.2)) / 0.4 * 81 - 0.5 for c in C)], axis=0)
    assert res.max() < 1e-6


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_visited_bounds_two_joints_clipped_to_the_box(arms):
    """Half-widths min(radius, half the joint's range) per joint; the face points ±hw along each joint."""
    robot = arms["planar3"]
    box = robot_bounds(robot, budget=25, refine=0, levels=0)
    poses = [np.array([0.4, 0.5, 0.1]), np.array([-0.2, 1.5, 0.5]), np.array([0.0, 2.4, -0.9])]
    vb = visited_bounds(robot, poses, 1.0, box, levels=0)
    hw = np.array([1.0, 0.8])  # j3's range is 1.6 rad
    C = np.array([[0.5, -0.2], [1.5, -0.2], [1.5, -0.2]])  # clipped to [lo + hw, hi − hw]

    def q_of(x):
        return np.array([0.4, x[0], x[1]])

    def kc_at(x):
        return float(theory.tensor_norm(np.stack([robot.coriolis(q_of(x), e) for e in np.eye(3)], axis=-1))[0])

    kc = np.array([kc_at(x) for x in C])
    L = np.zeros(2)
    for a in range(2):
        for x, k0 in zip(C, kc):
            for sgn in (-1.0, 1.0):
                y = x.copy()
                y[a] += sgn * hw[a]
                L[a] = max(L[a], 2.0 * abs(kc_at(y) - k0) / hw[a])
    s = vb.search
    assert s.gridded == ["j2", "j3"] and s.n_points == 3
    assert s.refinement.startswith("visited region: 3 cubes of half-width 1 rad about the reference poses (joints j2, j3), branch and bound splitting 3^2-fold up to 0 times (3 evaluations)")
    assert s.lower == pytest.approx([-0.5, -1.0], rel=1e-15) and s.upper == pytest.approx([2.5, 0.6], rel=1e-15)
    assert s.spacing == pytest.approx([2.0, 1.6], rel=1e-15)
    assert s.lipschitz_kc == pytest.approx(L.tolist(), rel=1e-9)
    eig = np.array([np.linalg.eigvalsh(robot.inertia(q_of(x))) for x in C])
    assert vb.lambda_h.value == pytest.approx(eig[:, 0].min(), rel=1e-12)
    assert vb.lambda_h.q == pytest.approx(q_of(C[int(np.argmin(eig[:, 0]))]).tolist(), rel=1e-15)
    assert vb.lambda_H.value == pytest.approx(eig[:, -1].max(), rel=1e-12)
    assert vb.k_c.value == pytest.approx(kc.max(), rel=1e-12)
    L_cell = 2.0 * (kc + np.linalg.norm(L) * np.linalg.norm(hw))
    assert s.lipschitz_lambda == pytest.approx(float(L_cell.max()), rel=1e-9)
    assert vb.lambda_h.error_bound == pytest.approx(eig[:, 0].min() - float(np.min(eig[:, 0] - L_cell * np.linalg.norm(hw))),
                                                    rel=1e-9)


# --------------------------------------------------------------------------- the check on a scenario
@pytest.fixture(scope="module")
def planar_params(tmp_path_factory):
    """The planar arm's parameter file: its contact frame the elbow's link (scenarios name the tip), two branches."""
    import yaml

    d = tmp_path_factory.mktemp("theory_scenario")
    (d / "planar2.urdf").write_text(PLANAR2)
    params = {"urdf": "planar2.urdf", "contact_frame": "l2", "damping": [0.5, 0.7],
              "branches": {"elbow": {"seed": [1.36, -1.2], "joint": "j2", "sign": -1},
                           "up": {"seed": [0.3, 1.2], "joint": "j2", "sign": 1}}, "default_branch": "elbow"}
    (d / "planar2.yaml").write_text(yaml.safe_dump(params))
    return str(d / "planar2.yaml")


def _scenario(params: str, *, controller: dict | None = None, robot: dict | None = None, initial: dict | None = None,
              plant: dict | None = None, path: dict | None = None) -> Scenario:
    """The planar arm pushing 5 N on the wall x = 0.55 m at a fixed point (T = 2 ms, β = 1, ξ = 0.01)."""
    ctrl = {"type": "hybrid_observer", "Lambda": 20.0, "K_R": 5.0, "k_d": 50.0, "k_f": 10.0, "xi": 0.01, "beta": 1.0}
    ctrl.update(controller or {})
    if ctrl["type"] != "hybrid_observer":
        del ctrl["k_d"]
    return Scenario.from_dict({
        "name": "planar-wall", "robot": {"model": params, "contact_frame": "tip", **(robot or {})},
        "surface": {"type": "plane", "normal": [-1.0, 0.0, 0.0], "point": [0.55, 0.0, 0.0]},
        "reference": {"t_i": 0.0, "t_f": 1.0, "path": path or {"type": "point", "point": [0.55, 0.0, 0.5]},
                      "force": {"type": "constant", "value": 5.0}},
        "controller": ctrl, "plant": plant or {"type": "rigid", "h": 0.001, "baumgarte": 50.0},
        "timing": {"T": 0.002, "t_start": 0.0, "t_end": 1.0},
        "initial": {"observation_error": 1e-3, "velocity_estimate": [0.02, -0.01], **(initial or {})},
        "metrics": {"transient": 0.3}})


def _region_from_definitions(rep: GainReport, rb: RobotBounds, a: float, x0: float, z0: float) -> dict:
    """(39)–(48) written out (as in tests/test_theorem_bounds.py) for the bounds ``rb``."""
    g, ref = rep.gains, rep.reference
    Lam, xi = np.asarray(g["Lambda"]), np.asarray(g["xi"])
    lam_h, lam_H, k_c = rb.lambda_h_bound, rb.lambda_H.conservative, rb.k_c.conservative
    lam_1, lam_2 = min(lam_h, xi.min()) / 2, max(lam_H, xi.max()) / 2
    x_max = math.sqrt(lam_2 / lam_1) * a
    z_max = max(z0, x_max / Lam.min())
    qt_max = (x_max + Lam.max() * z_max) / Lam.min()
    a_max = max(ref.qdot_d_norm) + Lam.max() * (qt_max + z_max)
    b_max = xi.max() * x_max
    qr_max = math.sqrt(a_max ** 2 + (max(ref.jpinv_norm) * b_max) ** 2)
    mu1, mu2, mu3 = k_c * qr_max, k_c * (x_max + qr_max), k_c * (x_max + 2 * qr_max)
    M_e = max(ref.dQ_norm) * a_max + max(ref.dJpinv_norm) * b_max + g["beta"]
    mu4 = M_e * lam_H
    return dict(a=a, x0_norm=x0, lambda_1=lam_1, lambda_2=lam_2, x_max=x_max, z_max=z_max, q_tilde_max=qt_max,
                qdot_d_max=max(ref.qdot_d_norm), a_max=a_max, b_max=b_max, jpinv_max=max(ref.jpinv_norm),
                qdot_r_max=qr_max, dQ_max=max(ref.dQ_norm), dJpinv_max=max(ref.dJpinv_norm), mu1=mu1, mu2=mu2,
                mu3=mu3, M_e=M_e, mu4=mu4, alpha=mu2 + (rb.lambda_d + mu3 + mu4) ** 2 / 4)


LABELS = {
    "43": ("lambda_min(K_R) > mu1 + 1", True, "Theorem 3.1 (43)"),
    "44": ("k_d > (lambda_max(K_R) + alpha)/lambda_h", True, "Theorem 3.1 (44) with lambda_h (erratum: docs/method.md §6)"),
    "proof": ("k_d > (lambda_max(K_R) + mu2 + c^2/(4(lambda_min(K_R) - mu1)))/lambda_h, c = lambda_d + mu3 + mu4", False,
              "the proof's bound after (51) negative definite (A > 0, 4AB > c^2); (43)-(44) imply it"),
    "practical_domain": ("k_d lambda_h > lambda_max(K_R)", False,
                         "(30) H r' = -(k_d H - K_R) r + ... at the worst pose of the joint domain"),
    "practical_reference": ("k_d min_t lambda_min(H(q_d)) > lambda_max(K_R)", False, "(30) at the reference poses"),
    "constrained_direction": ("k_d min_t h_n(q_d) > lambda_max(K_R)", False,
                              "(30) in the constrained direction, where the plant cannot move (estimate)"),
    "frozen": ("max Re eig, frozen-pose linearisation < 0 [1/s]", False,
               "(24), (30) linearised at each reference pose, zero velocity, rigid surface"),
    "sample_time": ("T (k_d + lambda_max(Lambda)) < 2", False,
                    "explicit-Euler stability of the observer update (25); warning above 1"),
    "sample_time_velocity": ("T max_t lambda_max(H(q_d)^-1 (K_R + D)) < 2", False,
                             "zero-order hold of the velocity feedback, H s' = -(K_R + D) s + ... (24); warning above 1"),
}


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_check_gains_on_a_scenario_every_quantity_from_its_definition(planar_params):
    sc = _scenario(planar_params)
    rep = check_gains(sc, poses=5)
    robot = RobotModel.from_urdf(str(planar_params).replace(".yaml", ".urdf"), "tip", damping=[0.5, 0.7])
    assert rep.scenario == "planar-wall"
    assert rep.gains == {"Lambda": [20.0, 20.0], "K_R": [5.0, 5.0], "k_d": 50.0, "k_f": 10.0, "xi": [0.01],
                         "beta": 1.0, "T": 0.002}
    ref = rep.reference
    assert ref.times == [0.0, 0.25, 0.5, 0.75, 1.0]
    # the reference poses put the tip (the scenario's contact frame, not the file's) on the point, elbow down
    for q in ref.poses:
        import pinocchio as pin

        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, np.asarray(q))
        assert np.abs(data.oMf[robot.model.getFrameId("tip")].translation - [0.55, 0.0, 0.5]).max() < 1e-9
        assert q[1] < 0
    H0, D = robot.inertia(np.asarray(ref.poses[0])), np.diag([0.5, 0.7])
    assert np.abs(np.asarray(ref.H[0]) - H0).max() < 1e-12 and ref.D == [0.5, 0.7]
    assert ref.lambda_min_H[0] == pytest.approx(planar_eigs_of_q2(ref.poses[0][1])[0], rel=1e-12)
    for k, (Hl, Jl) in enumerate(zip(ref.H, ref.J)):
        Hl, Jl = np.asarray(Hl), np.asarray(Jl)
        assert ref.m_eff[k] == pytest.approx(1.0 / float((Jl @ np.linalg.solve(Hl, Jl.T))[0, 0]), rel=1e-12)
        assert ref.jpinv_norm[k] == pytest.approx(1.0 / float(np.linalg.norm(Jl)), rel=1e-12)  # 1/σ_min, m = 1
    # x(0) = (s(0), r(0), ΔF(0)) from (9), (18): q̂(0) = q(0) − z(0), q̇_o(0) given, the reference at rest
    q0 = np.asarray(ref.poses[0])
    Jn = np.asarray(ref.J[0])
    Jp = Jn.T / float((Jn @ Jn.T)[0, 0])
    qdot_r = (np.eye(2) - Jp @ Jn) @ (20.0 * np.full(2, 1e-3))  # q̇_d = 0, φ(q0) = 0
    x0 = math.sqrt(qdot_r @ qdot_r + 0.02 ** 2 + 0.01 ** 2)
    assert rep.region.x0_norm == pytest.approx(x0, rel=1e-9) and rep.region.a == rep.region.x0_norm
    # the visited region: accepted, self-consistent (its own q̃ bound + half a pose step inside its cubes)
    assert rep.visited_used and rep.bounds is rep.visited and rep.bounds_used == "visited region"
    rho = rep.visited_radius
    step = 0.5 * float(np.max(np.linalg.norm(np.diff(np.asarray(ref.poses), axis=0), axis=1)))
    mine = _region_from_definitions(rep, rep.visited, rep.region.a, x0, math.sqrt(2) * 1e-3)
    assert mine["q_tilde_max"] + step <= rho
    again = visited_bounds(robot, [np.asarray(p) for p in ref.poses], rho, rep.robot)
    assert again.lambda_h == rep.visited.lambda_h and again.k_c == rep.visited.k_c
    for key, value in mine.items():
        assert getattr(rep.region, key) == pytest.approx(value, rel=1e-12), key
    lim = _region_from_definitions(rep, rep.visited, 0.0, x0, 0.0)
    for key, value in lim.items():
        assert getattr(rep.limit, key) == pytest.approx(value, rel=1e-12, abs=1e-300), key
    assert rep.assumptions == list(ASSUMPTIONS) + [
        f"(43)-(44) use the bounds over the visited region: cubes of half-width {rho:.3g} rad about the 5 reference "
        f"poses (>= q~_max + half the largest step between poses)"]
    # every condition: its two sides from the definitions, label, source, whether Theorem 3.1 requires it
    reg, used, box = rep.region, rep.visited, rep.robot
    c = used.lambda_d + reg.mu3 + reg.mu4
    A = 5.0 - reg.mu1
    hn = []
    for Hl, Jl in zip(ref.H, ref.J):
        Hl, Jl = np.asarray(Hl), np.asarray(Jl)
        hn.append(float((Jl @ Jl.T)[0, 0]) / float((Jl @ np.linalg.solve(Hl, Jl.T))[0, 0]))  # J Jᵀ/(J H⁻¹ Jᵀ) for m = 1
    vel = 0.002 * max(float(np.max(np.linalg.eigvals(np.linalg.solve(np.asarray(Hl), np.diag([5.5, 5.7]))).real))
                      for Hl in ref.H)
    sides = {"43": (5.0, reg.mu1 + 1.0), "44": (50.0, (5.0 + reg.alpha) / used.lambda_h_bound),
             "proof": (50.0, (5.0 + reg.mu2 + c * c / (4 * A)) / used.lambda_h_bound if A > 0 else math.inf),
             "practical_domain": (50.0 * box.lambda_h.value, 5.0),
             "practical_reference": (50.0 * min(ref.lambda_min_H), 5.0), "constrained_direction": (50.0 * min(hn), 5.0),
             "frozen": (max(theory.frozen_abscissa(np.asarray(Hl), np.asarray(Jl), D, 5.0, 50.0, 10.0, 0.01, 1.0)
                            for Hl, Jl in zip(ref.H, ref.J)), 0.0),
             "sample_time": (0.002 * 70.0, 2.0), "sample_time_velocity": (vel, 2.0)}
    assert [cd.key for cd in rep.conditions] == list(LABELS)
    for cd in rep.conditions:
        lhs, rhs = sides[cd.key]
        assert (cd.label, cd.required, cd.source) == LABELS[cd.key], cd.key
        assert cd.lhs == pytest.approx(lhs, rel=1e-9) and cd.rhs == pytest.approx(rhs, rel=1e-9), cd.key
        gt = cd.key not in ("frozen", "sample_time", "sample_time_velocity")
        assert cd.holds is bool(lhs > rhs if gt else lhs < rhs), cd.key
        assert cd.margin == pytest.approx(lhs - rhs if gt else rhs - lhs, rel=1e-9, abs=1e-12), cd.key
        assert type(cd.lhs) is float and type(cd.rhs) is float and type(cd.margin) is float and type(cd.holds) is bool
    assert rep.theorem_holds is (rep.condition("43").holds and rep.condition("44").holds)
    # the proof's condition for 0 < A = λ_min(K_R) − μ₁ ≤ 1, and A ≤ 0 (never)
    half = rep.evaluate(K_R=reg.mu1 + 0.5, thresholds=False).condition("proof")
    assert half.rhs == pytest.approx((reg.mu1 + 0.5 + reg.mu2 + c * c / 2.0) / used.lambda_h_bound, rel=1e-12)
    assert rep.evaluate(K_R=reg.mu1 * 0.5, thresholds=False).condition("proof").rhs == math.inf
    assert rep.failed() == [cd for cd in rep.conditions if not cd.holds]
    with pytest.raises(KeyError) as ei:
        rep.condition("45")
    assert ei.value.args == ("45",)


def _x0(rep: GainReport) -> float:
    return rep.region.x0_norm


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_check_gains_notes_radius_and_settings(planar_params, monkeypatch):
    sc = _scenario(planar_params)
    base = check_gains(sc, poses=5)
    x0 = _x0(base)
    z0 = math.sqrt(2) * 1e-3
    step = 0.5 * float(np.max(np.linalg.norm(np.diff(np.asarray(base.reference.poses), axis=0), axis=1)))
    # a region so large that the visited cubes would reach half the joint box: the joint box is used
    big = check_gains(sc, poses=5, radius=3.0)
    rho = 1.05 * (_region_from_definitions(big, big.robot, 3.0, x0, z0)["q_tilde_max"] + step)
    assert big.visited is None and not big.visited_used and big.bounds is big.robot and big.bounds_used == "joint box"
    assert big.visited_radius == pytest.approx(rho, rel=1e-12) and rho >= 0.5 * (Q2_HI - Q2_LO)
    assert big.assumptions == list(ASSUMPTIONS) + [
        f"the visited region (q~_max + half the largest pose step = {rho:.3g} rad about the reference) could not be "
        f"certified smaller than the joint box: (43)-(44) use the joint box"]
    for key, value in _region_from_definitions(big, big.robot, 3.0, x0, z0).items():
        assert getattr(big.region, key) == pytest.approx(value, rel=1e-12), key
    # starting outside S_a, exactly on its boundary, and x(0) = 0 (a = 1e-3)
    half = check_gains(sc, poses=5, radius=0.5 * x0)
    assert half.assumptions[-1] == f"||x(0)|| = {x0:.4g} > a = {0.5 * x0:.4g}: the scenario starts outside S_a (33)"
    assert half.region.a == 0.5 * x0
    edge = check_gains(sc, poses=5, radius=x0)
    assert not any(a.startswith("||x(0)||") for a in edge.assumptions)
    rest = check_gains(_scenario(planar_params, initial={"observation_error": 0.0, "velocity_estimate": 0.0}), poses=3)
    assert rest.region.x0_norm < 1e-12 and rest.region.a == 1e-3
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ScenarioError) as ei:
            check_gains(sc, radius=bad, poses=3)
        assert ei.value.problems == [("radius", f"the region radius a must be positive and finite (got {bad})")]
    # not a rigid plant: the numbers are the rigid idealisation's
    soft = check_gains(_scenario(planar_params, plant={"type": "compliant", "h": 0.001}), poses=3, visited=False)
    assert soft.assumptions == list(ASSUMPTIONS) + [
        "plant.type = 'compliant': the theorem assumes a rigid surface; the numbers are for that idealisation"]
    assert soft.visited is None and math.isnan(soft.visited_radius) and not soft.visited_used
    # gains and settings handed through: K_R, k_d, overrides, poses (at least 2), budget and refine
    other = check_gains(sc, poses=1, K_R=7, k_d=60, budget=30, refine=0, overrides=["controller.k_f=12"])
    assert other.gains["K_R"] == [7.0, 7.0] and all(type(k) is float for k in other.gains["K_R"])
    assert other.gains["k_d"] == 60.0 and other.gains["k_f"] == 12.0 and len(other.reference.times) == 2
    assert other.robot.search.points_per_axis == 30
    assert other.robot.search.refinement.startswith("L-BFGS-B within the limits from the 0 best cell centres")
    dflt = check_gains(sc)
    assert len(dflt.reference.times) == 41 and dflt.robot.search.points_per_axis == 2500
    assert dflt.robot.search.refinement.startswith("L-BFGS-B within the limits from the 3 best cell centres")
    assert dflt.visited is not None and dflt.visited_used
    up = check_gains(_scenario(planar_params, robot={"branch": "up"}), poses=3, visited=False)
    assert all(q[1] > 0 for q in up.reference.poses)
    # a joint-box search that cannot certify λ_h (its error made larger than λ_h): (43), (44) and the proof's
    # condition fail with the reason in their label, the other conditions stand
    real = theory.robot_bounds

    def uncertified(robot, **kw):
        rb = real(robot, **kw)
        return dataclasses.replace(rb, lambda_h=dataclasses.replace(rb.lambda_h, error_bound=2.0 * rb.lambda_h.value))

    monkeypatch.setattr(theory.check, "robot_bounds", uncertified)
    unc = check_gains(sc, poses=5, radius=3.0)
    assert not unc.robot.certified and not unc.visited_used
    assert unc.assumptions[-1].endswith(
        "(43)-(44) use the joint box, whose search cannot certify lambda_h either: (43)-(44) are estimates only; "
        "the practical checks stand")
    for cd in unc.conditions:
        if cd.key in ("43", "44", "proof"):
            assert cd.holds is False and math.isnan(cd.margin) and cd.required is LABELS[cd.key][1]
            assert cd.label == LABELS[cd.key][0] + " [not certified: lambda_h search error >= lambda_h]"
        else:
            assert cd.label == LABELS[cd.key][0] and cd.margin == pytest.approx(big.condition(cd.key).margin, rel=1e-9)
    # gains that meet (43)-(44) by their numbers still do not hold when λ_h is not certified
    K = 10.0 * (unc.region.mu1 + 1.0)
    e = unc.evaluate(K_R=K, k_d=10.0 * (K + unc.region.alpha) / unc.robot.lambda_h_bound, thresholds=False)
    for key in ("43", "44", "proof"):
        cd = e.condition(key)
        assert cd.lhs > cd.rhs and cd.holds is False and math.isnan(cd.margin), key
    assert not e.theorem_holds


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_scenario_errors_name_the_key(planar_params):
    with pytest.raises(ScenarioError) as ei:
        check_gains(_scenario(planar_params, controller={"type": "full_state"}))
    assert ei.value.problems == [("controller.type", "Theorem 3.1 is about the paper's controller (hybrid_observer); "
                                                     "this scenario uses 'full_state'")]
    with pytest.raises(ScenarioError) as ei:
        check_gains(_scenario(planar_params, robot={"branch": "sideways"}))
    assert ei.value.problems == [("robot.branch", "unknown branch 'sideways'; the robot has ['elbow', 'up']")]
    with pytest.raises(ScenarioError) as ei:
        check_gains(_scenario(planar_params.replace("planar2.yaml", "missing.yaml")))
    assert len(ei.value.problems) == 1 and ei.value.problems[0][0] == "robot.model"
    assert "missing.yaml" in ei.value.problems[0][1]
    # a surface that cannot be built (a plug-in class whose module is missing): its message is kept
    sc = _scenario(planar_params)
    sc.surface = {"type": "custom", "class": "no_such_module_for_theory:Wall"}
    with pytest.raises(ScenarioError) as ei:
        check_gains(sc)
    assert ei.value.problems == [("surface.class", "'no_such_module_for_theory:Wall': cannot import module "
                                                    "'no_such_module_for_theory' (No module named "
                                                    "'no_such_module_for_theory'); is it on PYTHONPATH?")]


def _holds_43_44(rep: GainReport, rb: RobotBounds, K: float, kd: float, a: float) -> bool:
    mine = _region_from_definitions(rep, rb, a, 0.0, 0.0)
    return bool(K > mine["mu1"] + 1.0 and kd > (K + mine["alpha"]) / rb.lambda_h_bound)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_certified_radius_frozen_threshold_and_evaluate(planar_params):
    """The certified radius: (43)–(44) hold just below it and fail just above (bounds grow with a), capped at the
    region's a when the visited region's bounds are used; the frozen threshold: stable at it, not just below."""
    sc = _scenario(planar_params)
    for visited in (False, True):
        rep = check_gains(sc, poses=5, visited=visited)
        rb = rep.bounds
        assert rb is (rep.visited if visited else rep.robot)
        K = 1.01 * (rep.limit.mu1 + 1.0)
        kd = 1.01 * (K + rep.limit.alpha) / rb.lambda_h_bound
        e = rep.evaluate(K_R=K, k_d=kd)
        a_c = e.certified_radius
        assert 0 < a_c < rep.region.a
        assert _holds_43_44(rep, rb, K, kd, a_c * (1 - 1e-5)) and not _holds_43_44(rep, rb, K, kd, a_c * (1 + 1e-5))
        assert not _holds_43_44(rep, rb, K, kd, 2 * a_c)
        # large gains: (43)–(44) hold beyond the region, and the visited region's bounds only up to its a
        big = rep.evaluate(K_R=10 * K, k_d=100 * kd)
        if visited:
            assert big.certified_radius == rep.region.a
        else:
            assert big.certified_radius > 10 * rep.region.a
            a_b = big.certified_radius
            assert _holds_43_44(rep, rb, 10 * K, 100 * kd, a_b * (1 - 1e-5))
            assert not _holds_43_44(rep, rb, 10 * K, 100 * kd, a_b * (1 + 1e-5))
        assert rep.evaluate(K_R=0.99 * (rep.limit.mu1 + 1.0), k_d=1e6).certified_radius == 0.0
    # evaluate keeps the scenario, the bounds, the notes and the visited region; K_R broadcast to float
    rep = check_gains(sc, poses=5, radius=0.5 * _x0(check_gains(sc, poses=3)))
    e = rep.evaluate(K_R=6, k_d=70, thresholds=False)
    assert e.scenario == "planar-wall" and e.gains["K_R"] == [6.0, 6.0] and e.gains["k_d"] == 70.0
    assert all(type(k) is float for k in e.gains["K_R"])
    assert e.robot is rep.robot and e.region is rep.region and e.limit is rep.limit and e.reference is rep.reference
    assert e.visited is rep.visited and e.visited_radius == rep.visited_radius and e.visited_used is rep.visited_used
    assert e.assumptions == rep.assumptions and math.isnan(e.certified_radius) and math.isnan(e.frozen_kd)
    assert rep.evaluate(K_R=[6.0, 7.0]).gains["K_R"] == [6.0, 7.0]
    assert rep.evaluate().gains == rep.gains and rep.evaluate().conditions == rep.conditions
    assert rep.evaluate().certified_radius == rep.certified_radius and rep.evaluate().frozen_kd == rep.frozen_kd
    # the frozen-linearisation threshold for this K_R: stable at it, unstable 2e-4 below it (bisection to 1e-4)
    kf = rep.frozen_kd
    D = np.diag(rep.reference.D)

    def worst(kd):
        return max(theory.frozen_abscissa(np.asarray(H), np.asarray(J), D, 5.0, kd, 10.0, 0.01, 1.0)
                   for H, J in zip(rep.reference.H, rep.reference.J))

    assert 1.0 < kf < 1e3 and worst(kf) < 0 and worst(kf * (1 - 2e-4)) >= 0
    assert rep.evaluate(k_d=kf, thresholds=False).condition("frozen").holds
    assert not rep.evaluate(k_d=kf * (1 - 2e-4), thresholds=False).condition("frozen").holds


def _velocity_figure(rep: GainReport, k: float, T: float) -> float:
    D = np.asarray(rep.reference.D)
    return T * max(float(np.max(np.linalg.eigvals(np.linalg.solve(np.asarray(H), np.diag(k + D))).real))
                   for H in rep.reference.H)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_suggest_gains_from_the_definitions(planar_params, monkeypatch):
    sc = _scenario(planar_params)
    rep = check_gains(sc, poses=5)
    for bad in (0.0, -0.1):
        with pytest.raises(ForcectlError, match=re.escape(f"margin must be positive (got {bad})") + "$"):
            suggest_gains(sc, margin=bad, report=rep)
    rb, reg, g = rep.bounds, rep.region, rep.gains
    assert rb is rep.visited
    lam_h, f = rb.lambda_h_bound, 1.25
    k = f * (reg.mu1 + 1.0)
    kd = f * (k + reg.alpha) / lam_h
    c = rb.lambda_d + reg.mu3 + reg.mu4
    pk, pkd = reg.mu1 + c / 2, f * (reg.mu1 + reg.mu2 + c) / lam_h
    ps = suggest_practical([np.asarray(H) for H in rep.reference.H], [np.asarray(J) for J in rep.reference.J],
                           np.diag(rep.reference.D), Lambda=g["Lambda"], K_R=g["K_R"], k_d=g["k_d"], k_f=g["k_f"],
                           xi=np.asarray(g["xi"]), beta=g["beta"], T=g["T"], margin=0.25)

    def check(sug, T, warnings):
        assert sug.margin == 0.25 and sug.T == T and sug.radius == reg.a
        assert sug.K_R == pytest.approx(k, rel=1e-12) and sug.k_d == pytest.approx(kd, rel=1e-12)
        assert sug.proof_K_R == pytest.approx(pk, rel=1e-12) and sug.proof_k_d == pytest.approx(pkd, rel=1e-12)
        assert sug.step_ratio == pytest.approx(T * (kd + 20.0), rel=1e-12)
        assert sug.proof_step_ratio == pytest.approx(T * (pkd + 20.0), rel=1e-12)
        assert sug.T_max == pytest.approx(1.0 / (kd + 20.0), rel=1e-12)
        assert sug.warnings == warnings

    sug = suggest_gains(sc, margin=0.25, report=rep)
    check(sug, 0.002, [])
    assert (sug.practical_K_R, sug.practical_k_d, sug.practical_note) == (ps.K_R, ps.k_d, ps.reason)
    assert sug.practical_checks == ps.checks and sug.practical_step_ratio == pytest.approx(0.002 * (ps.k_d + 20.0))
    assert sug.velocity_step_ratios == pytest.approx([_velocity_figure(rep, x, 0.002) for x in (k, pk, ps.K_R)],
                                                     rel=1e-9)
    # sample times at which the suggestions are fast (T(k_d + λ_max(Λ)) in (1, 2)) and too fast (≥ 2)
    for T in (1.5 / (kd + 20.0), 3.0 / (kd + 20.0)):
        slow = dataclasses.replace(rep, gains={**g, "T": T})
        sug = suggest_gains(sc, margin=0.25, report=slow)
        ps = suggest_practical([np.asarray(H) for H in rep.reference.H], [np.asarray(J) for J in rep.reference.J],
                               np.diag(rep.reference.D), Lambda=g["Lambda"], K_R=g["K_R"], k_d=g["k_d"], k_f=g["k_f"],
                               xi=np.asarray(g["xi"]), beta=g["beta"], T=T, margin=0.25)
        warns = []
        for label, x in (("(43)-(44) suggestion", kd), ("proof-bound suggestion", pkd),
                         ("practical suggestion", ps.k_d if ps.feasible else None)):
            if x is None:
                continue
            r = T * (x + 20.0)
            if r >= 2:
                warns.append(f"{label}: k_d = {x:.4g} is too fast for T = {T:g} s: T(k_d + lambda_max(Lambda)) = "
                             f"{r:.3g} >= 2, the explicit-Euler observer update is unstable; it needs T < "
                             f"{1.0 / (x + 20.0):.3g} s (to keep T(k_d + lambda_max(Lambda)) <= 1)")
            elif r > 1:
                warns.append(f"{label}: k_d = {x:.4g} is fast for T = {T:g} s: T(k_d + lambda_max(Lambda)) = {r:.3g} "
                             f"> 1 (half the explicit-Euler bound 2; on the A465 the sampled loop diverged from "
                             f"1.6-1.85); T < {1.0 / (x + 20.0):.3g} s keeps it below 1")
        if not ps.feasible:
            warns.append(f"practical suggestion: {ps.reason}")
        for label, x in (("(43)-(44) suggestion", k), ("proof-bound suggestion", pk), ("practical suggestion", ps.K_R)):
            if math.isfinite(x) and _velocity_figure(rep, x, T) >= 2:
                warns.append(f"{label}: K_R = {x:.4g} is too stiff for T = {T:g} s: T lambda_max(H^-1 (K_R + D)) = "
                             f"{_velocity_figure(rep, x, T):.3g} >= 2 at the reference poses (zero-order hold of the "
                             f"velocity loop)")
        check(sug, T, warns)
        assert len(warns) >= 2
    # not certified: the suggestions are estimates, said first
    unc = dataclasses.replace(rep, visited_used=False,
                              robot=dataclasses.replace(rep.robot, lambda_h=dataclasses.replace(
                                  rep.robot.lambda_h, error_bound=2 * rep.robot.lambda_h.value)))
    sug = suggest_gains(sc, margin=0.25, report=unc)
    assert sug.warnings[0] == ("the (43)-(44) and proof-bound suggestions use the value of lambda_h found, not a "
                               "certified bound (the search error exceeds lambda_h): they are estimates")
    assert sug.k_d == pytest.approx(1.25 * (sug.K_R + reg.alpha) / rep.robot.lambda_h.value, rel=1e-12)
    # without a report: the check is made for the scenario, its radius and overrides
    sug = suggest_gains(sc, radius=0.01)
    assert sug.radius == 0.01 and sug.margin == 0.2
    over = ["initial.observation_error=0.002"]
    assert suggest_gains(sc, overrides=over).radius == pytest.approx(check_gains(sc, overrides=over).region.a, rel=1e-12)
    assert suggest_gains(sc, overrides=over).radius != pytest.approx(reg.a, rel=1e-3)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_an_edge_path_is_built_on_the_scenarios_two_planes():
    """make_path gets the surface: an edge path moves along the groove of the two planes (m = 2)."""
    d = {"robot": {"model": "a465_3dof", "branch": "elbow_up"},
         "surface": {"type": "planes", "normals": [[-1, 0, -1], [-1, 0, 1]],
                     "points": [[0.626, 0, 0.535], [0.626, 0, 0.535]]},
         "reference": {"t_i": 0.0, "t_f": 2.0, "path": {"type": "edge", "start": [0.626, -0.02, 0.535], "length": 0.04},
                       "force": {"type": "constant", "value": 20.0}},
         "timing": {"t_start": 0.0, "t_end": 2.0}}
    rep = check_gains(Scenario.from_dict(d), poses=3, budget=25, refine=0, visited=False)
    assert len(rep.reference.J[0]) == 2 and rep.gains["xi"] == [rep.gains["xi"][0]] * 2
    q = np.asarray(rep.reference.poses)
    assert q[0, 0] < -0.01 and abs(q[1, 0]) < 1e-9 and q[2, 0] == pytest.approx(-q[0, 0], rel=1e-9)  # y from −0.02 to 0.02


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_a_moving_start_x0_and_the_visited_radius(planar_params):
    """A segment along the wall entered at t = 0.4 s: q̇_d(0) ≠ 0, so x(0) has the reference's velocity in it;
    the visited cubes' half-width has half the largest step between the poses in it."""
    sc = _scenario(planar_params, path={"type": "segment", "start": [0.55, 0.0, 0.42], "end": [0.55, 0.0, 0.58]})
    sc.timing.t_start = 0.4
    rep = check_gains(sc, poses=5)
    ref = rep.reference
    assert ref.times == pytest.approx([0.4, 0.55, 0.7, 0.85, 1.0], abs=1e-15)
    q0 = np.asarray(ref.poses[0])
    # q̇_d(0.4) by a central difference of the reference's own poses (the IK), independent of the reference's q̇_d
    st = theory.check._setup(sc)
    h = 1e-6
    qd0 = (st.jref(0.4 + h)[0] - st.jref(0.4 - h)[0]) / (2 * h)
    assert np.linalg.norm(qd0) > 0.1
    assert ref.qdot_d_norm[0] == pytest.approx(float(np.linalg.norm(qd0)), rel=1e-6)
    Jn = np.asarray(ref.J[0])
    Jp = Jn.T / float((Jn @ Jn.T)[0, 0])
    qdot_r = (np.eye(2) - Jp @ Jn) @ (qd0 + 20.0 * np.full(2, 1e-3))  # (9): a = q̇_d − Λ(q̂ − q_d), q̂ = q − z(0)
    x0 = math.sqrt(qdot_r @ qdot_r + 0.02 ** 2 + 0.01 ** 2)
    assert rep.region.x0_norm == pytest.approx(x0, rel=1e-6)
    step = 0.5 * float(np.max(np.linalg.norm(np.diff(np.asarray(ref.poses), axis=0), axis=1)))
    assert step > 0.01
    z0 = math.sqrt(2) * 1e-3
    for radius in (3.0, None):
        r = check_gains(sc, poses=5, radius=radius)
        a = r.region.a
        if radius is None:  # accepted: its own q̃ bound + half a step inside the cubes, searched once from the box's
            assert r.visited_used
            box_need = _region_from_definitions(r, r.robot, a, x0, z0)["q_tilde_max"] + step
            assert r.visited_radius == pytest.approx(1.05 * box_need, rel=1e-9)
            assert _region_from_definitions(r, r.visited, a, x0, z0)["q_tilde_max"] + step <= r.visited_radius
        else:
            need = _region_from_definitions(r, r.robot, a, x0, z0)["q_tilde_max"] + step
            assert not r.visited_used and r.visited_radius == pytest.approx(1.05 * need, rel=1e-9)
    # a half-width of about 0.6 rad: accepted (half the joint box is 2.6 rad)
    mid = check_gains(sc, poses=5, radius=0.5)
    assert mid.visited_used and 0.3 < mid.visited_radius < 2.6


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_certified_radius_below_the_first_bracket(planar_params):
    """Gains a hair above the a → 0 thresholds certify a radius far below 1e-6 (the bisection's first bracket)."""
    rep = check_gains(_scenario(planar_params), poses=3, visited=False)
    rb = rep.bounds
    K = (1 + 1e-9) * (rep.limit.mu1 + 1.0)
    kd = (1 + 1e-9) * (K + rep.limit.alpha) / rb.lambda_h_bound
    a_c = rep.evaluate(K_R=K, k_d=kd).certified_radius
    assert 1e-12 < a_c < 1e-7
    assert _holds_43_44(rep, rb, K, kd, a_c * (1 - 1e-5)) and not _holds_43_44(rep, rb, K, kd, a_c * (1 + 1e-5))


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_suggestion_warnings_order_stiffness_and_no_practical_pair(planar_params):
    sc = _scenario(planar_params)
    rep = check_gains(sc, poses=5)
    g = rep.gains
    probe = suggest_gains(sc, margin=0.25, report=rep)
    T = 2.5 * 0.002 / _velocity_figure(rep, probe.K_R, 0.002)  # the (43)-(44) K_R past the velocity loop's bound
    slow = dataclasses.replace(rep, gains={**g, "T": T})
    sug = suggest_gains(sc, margin=0.25, report=slow)
    ps = suggest_practical([np.asarray(H) for H in rep.reference.H], [np.asarray(J) for J in rep.reference.J],
                           np.diag(rep.reference.D), Lambda=g["Lambda"], K_R=g["K_R"], k_d=g["k_d"], k_f=g["k_f"],
                           xi=np.asarray(g["xi"]), beta=g["beta"], T=T, margin=0.25)
    assert not ps.feasible and ps.reason
    assert math.isnan(sug.practical_K_R) and math.isnan(sug.practical_k_d) and sug.practical_note == ps.reason
    assert math.isnan(sug.velocity_step_ratios[2]) and math.isnan(sug.practical_step_ratio)
    too_fast = [w for w in sug.warnings if "is too fast for" in w]
    assert [w.split(":")[0] for w in too_fast] == ["(43)-(44) suggestion", "proof-bound suggestion"]
    assert f"practical suggestion: {ps.reason}" in sug.warnings
    stiff = [w for w in sug.warnings if "is too stiff" in w]
    vr = [_velocity_figure(rep, x, T) for x in (probe.K_R, probe.proof_K_R)]
    assert stiff[0] == (f"(43)-(44) suggestion: K_R = {probe.K_R:.4g} is too stiff for T = {T:g} s: T lambda_max(H^-1 "
                        f"(K_R + D)) = {vr[0]:.3g} >= 2 at the reference poses (zero-order hold of the velocity loop)")
    if vr[1] >= 2:
        assert stiff[1].startswith(f"proof-bound suggestion: K_R = {probe.proof_K_R:.4g} is too stiff")
    assert sug.warnings.index(too_fast[-1]) < sug.warnings.index(f"practical suggestion: {ps.reason}") < \
        sug.warnings.index(stiff[0])
    # not certified, with other warnings present: the estimate warning comes first
    unc = dataclasses.replace(slow, visited_used=False,
                              robot=dataclasses.replace(rep.robot, lambda_h=dataclasses.replace(
                                  rep.robot.lambda_h, error_bound=2 * rep.robot.lambda_h.value)))
    w = suggest_gains(sc, margin=0.25, report=unc).warnings
    assert len(w) > 3 and w[0].startswith("the (43)-(44) and proof-bound suggestions use the value of lambda_h found")


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_report_text_when_a_practical_condition_fails():
    rep = _hand_report()
    bad = dataclasses.replace(rep, conditions=HAND_CONDS[:3] + [
        Condition("sample_time", "T (k_d + lambda_max(Lambda)) < 2", 2.5, 2.0, False, -0.5, False, "x")])
    last = [line for line in format_report(bad).split("\n") if line.startswith("Theorem 3.1, (43)-(44):")]
    assert last == ["Theorem 3.1, (43)-(44): FAIL; practical (reference poses, frozen linearisation, both sample-time "
                    "figures): FAIL"]


def _frozen_by_solving(H, J, D, K_R, k_d, k_f, xi, beta) -> float:
    """The frozen-pose linearisation written as the equations of ``theory.linearisation._frozen_matrix``'s docstring and solved
    as one linear system per state (no elimination by hand):

        H ṡ − J_φᵀΔλ = −K_DR s + K_R r + βHJ⁺J_φ r + k_f J_φᵀΔF,   H ṙ = −(k_d H − K_R) r − K_DR s,
        ΔḞ = Δλ,   J_φ ṡ + ξΔλ = 0,

    on the invariant subspace J_φ s + ξΔF = 0; the largest real part of the map's eigenvalues there."""
    n, m = H.shape[0], J.shape[0]
    KR, KDR, Xi = np.diag(K_R), np.diag(K_R) + D, np.diag(xi)
    Jp = np.linalg.pinv(J)
    Z = np.zeros
    lhs = np.block([[H, Z((n, n)), Z((n, m)), -J.T], [Z((n, n)), H, Z((n, m)), Z((n, m))],
                    [Z((m, n)), Z((m, n)), np.eye(m), -np.eye(m)], [J, Z((m, n)), Z((m, m)), Xi]])
    rhs = np.block([[-KDR, KR + beta * H @ Jp @ J, k_f * J.T], [-KDR, -(k_d * H - KR), Z((n, m))],
                    [Z((2 * m, 2 * n + m))]])
    A = np.linalg.solve(lhs, rhs)[:2 * n + m]  # (ṡ, ṙ, ΔḞ) per unit state
    N = scipy.linalg.null_space(np.hstack([J, Z((m, n)), Xi]))
    assert np.abs((np.eye(2 * n + m) - N @ N.T) @ A @ N).max() < 1e-8 * max(1.0, np.abs(A).max())  # invariant
    return float(np.max(np.linalg.eigvals(N.T @ A @ N).real))


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_frozen_linearisation_by_solving_its_equations():
    rng = np.random.default_rng(11)
    for n, m in ((2, 1), (3, 1), (3, 2)):
        for _ in range(3):
            R = rng.standard_normal((n, n))
            H = R @ R.T + 0.3 * np.eye(n)
            J = rng.standard_normal((m, n))
            D = np.diag(rng.uniform(0.1, 1.0, n))
            K_R, xi = rng.uniform(5.0, 30.0, n), rng.uniform(0.005, 0.05, m)
            k_d, k_f, beta = rng.uniform(5.0, 80.0), rng.uniform(1.0, 20.0), rng.uniform(0.5, 3.0)
            mine = _frozen_by_solving(H, J, D, K_R, k_d, k_f, xi, beta)
            assert theory.frozen_abscissa(H, J, D, K_R, k_d, k_f, xi, beta) == pytest.approx(mine, rel=1e-8, abs=1e-9)
    # scalar gains broadcast to every joint and constraint row
    H, J = np.array([[2.0, 0.3], [0.3, 0.5]]), np.array([[0.6, -0.8]])
    D = np.diag([0.5, 0.7])
    assert theory.frozen_abscissa(H, J, D, 5.0, 40.0, 10.0, 0.01, 1.0) == pytest.approx(
        _frozen_by_solving(H, J, D, np.full(2, 5.0), 40.0, 10.0, np.full(1, 0.01), 1.0), rel=1e-9, abs=1e-12)


@pytest.mark.usefixtures("_fresh_bounds_cache")
def test_frozen_threshold_below_and_above_one():
    """The bisection brackets the threshold from [0, 1] (doubling while unstable): a threshold below 1 and one above,
    each stable at the value returned and unstable 2e-4 below it (the bisection's width is 1e-4 relative)."""
    H, J = np.array([[2.0, 0.3], [0.3, 0.5]]), np.array([[0.6, -0.8]])
    D = np.diag([0.5, 0.7])
    for K_R, lo, hi in ((0.05, 0.5, 1.0), (5.0, 8.0, 16.0)):
        kd = theory.frozen_kd_threshold([H, 1.5 * H], [J, J], D, K_R, 10.0, 0.01, 1.0)
        assert lo < kd < hi
        K = np.full(2, K_R)
        assert max(_frozen_by_solving(G, J, D, K, kd, 10.0, np.full(1, 0.01), 1.0) for G in (H, 1.5 * H)) < 0
        assert max(_frozen_by_solving(G, J, D, K, kd * (1 - 2e-4), 10.0, np.full(1, 0.01), 1.0) for G in (H, 1.5 * H)) > 0
    assert theory.frozen_kd_threshold([H], [J], D, 5.0, 10.0, 0.01, 1.0, k_max=4.0) == math.inf
