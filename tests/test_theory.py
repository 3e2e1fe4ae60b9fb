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
