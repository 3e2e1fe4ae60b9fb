"""The gains tools' worst cases and limits (forcectl.theory.advice, .linearisation, forcectl.studies.gain_map),
checked on pose sets where the best and the worst pose differ — and where the worst is not the first.

Closed forms written here: with a diagonal H = diag(h) and D = diag(d), λ_max(H⁻¹(kI + D)) = max_i (k + d_i)/h_i,
so T·λ_max(H⁻¹(kI + D)) ≤ L at every pose holds exactly for k ≤ min over poses and i of (L h_i/T − d_i);
λ_min(H) of a 2 × 2 block is (a + c)/2 − √(((a − c)/2)² + b²). Generalised eigenvalues of a full H are
computed here from H⁻¹K (NumPy's general eigensolver), not from the symmetric one the code uses.
"""
from __future__ import annotations

import math
import os
import time
from types import SimpleNamespace

import numpy as np
import pytest

from forcectl.theory.advice import practical_checks, suggest_practical, velocity_K_limit
from forcectl.theory.linearisation import frozen_abscissa, frozen_kd_threshold, velocity_step_ratio

T = 0.01
D = np.diag([0.5, 1.0, 2.0])
H_EASY = np.diag([4.0, 3.0, 2.5])  # the best pose
H_WORST = np.diag([3.5, 0.8, 2.0])  # the worst: joint 2 light
H_FULL = np.array([[2.0, 0.6, 0.1], [0.6, 1.5, 0.3], [0.1, 0.3, 1.2]])  # a pose with coupling
J = np.array([[0.3, -0.8, 0.5]])


def _lam_max_gen(K, H):
    return float(np.max(np.linalg.eigvals(np.linalg.solve(H, K)).real))


def test_velocity_step_ratio_is_the_worst_pose_of_the_generalised_eigenvalue():
    k = 30.0
    KDR = k * np.eye(3) + D
    by_hand = T * max((k + np.diag(D)) / np.diag(H_WORST))  # (30 + 1)/0.8
    assert velocity_step_ratio(T, [H_EASY, H_WORST], k, D) == pytest.approx(by_hand, rel=1e-12)
    assert velocity_step_ratio(T, [H_WORST, H_EASY], k, D) == pytest.approx(by_hand, rel=1e-12)
    assert velocity_step_ratio(T, [H_EASY], k, D) < by_hand / 2
    full = T * _lam_max_gen(KDR, H_FULL)
    assert velocity_step_ratio(T, [H_EASY, H_FULL], k, D) == pytest.approx(full, rel=1e-10)
    assert full != pytest.approx(T * max((k + np.diag(D)) / np.diag(H_FULL)), rel=1e-3)  # the coupling counts
    # a per-joint K_R: K_R + D joint by joint
    K = np.array([10.0, 40.0, 20.0])
    assert velocity_step_ratio(T, [H_EASY, H_WORST], K, D) == pytest.approx(T * max((K + np.diag(D)) / np.diag(H_WORST)))


def test_velocity_K_limit_is_set_by_the_worst_pose_and_joint():
    L = 1.0
    want = min(min(L * np.diag(H) / T - np.diag(D)) for H in (H_EASY, H_WORST))  # 0.8/0.01 − 1 = 79
    assert want == pytest.approx(79.0)
    for Hs in ([H_EASY, H_WORST], [H_WORST, H_EASY]):
        k = velocity_K_limit(T, Hs, D, L)
        assert k == pytest.approx(want, rel=1e-8) and k <= want
        assert velocity_step_ratio(T, Hs, k, D) <= L < velocity_step_ratio(T, Hs, k * (1 + 1e-6), D)
    assert velocity_K_limit(T, [H_EASY], D, L) == pytest.approx(min(np.diag(H_EASY) / T - np.diag(D)), rel=1e-8)
    # D alone past the level: no K_R helps (0); a pose so heavy that no K_R reaches it: unbounded
    assert velocity_K_limit(T, [H_EASY, np.diag([4.0, 0.005, 2.0])], D, L) == 0.0
    assert velocity_K_limit(T, [1e12 * np.eye(3)], D, L) == math.inf


def test_practical_checks_take_the_worst_pose_of_each_check():
    Lam = np.array([20.0, 5.0, 12.0])
    K_R = np.array([10.0, 30.0, 20.0])
    lam_min_full = float(np.linalg.eigvalsh(H_FULL)[0])
    Hs = [H_EASY, H_FULL, H_WORST]
    lam_min = min(0.8, lam_min_full)
    kd = 30.0 / lam_min * 1.5
    cks = {c.key: c for c in practical_checks(Hs, [J, J, J], D, Lambda=Lam, K_R=K_R, k_d=kd, k_f=10.0, xi=0.001,
                                              beta=10.0, T=T)}
    assert set(cks) == {"r_dynamics", "frozen", "sample_time", "sample_time_velocity"}
    r = cks["r_dynamics"]
    assert (r.value, r.bound) == (pytest.approx(kd * lam_min, rel=1e-12), 30.0)  # λ_max(K_R) = 30, not K_R's first
    assert r.holds and r.severity == pytest.approx(1 / 1.5)
    st = cks["sample_time"]
    assert st.value == pytest.approx(T * (kd + 20.0)) and st.bound == 2.0 and st.holds == (T * (kd + 20.0) < 2.0)
    sv = cks["sample_time_velocity"]
    want = T * max(_lam_max_gen(np.diag(K_R) + D, H) for H in Hs)
    assert sv.value == pytest.approx(want, rel=1e-10)
    fr = cks["frozen"]
    each = [frozen_abscissa(H, J, D, K_R, kd, 10.0, 0.001, 10.0) for H in Hs]
    assert max(each) - min(each) > 1e-3  # the poses disagree
    assert fr.value == pytest.approx(max(each), rel=1e-12) and fr.holds == (max(each) < 0)
    # at the r-dynamics bound exactly: k_d λ_min(H) = λ_max(K_R) does not hold (strict)
    at = {c.key: c for c in practical_checks([H_EASY, H_WORST], None, D, Lambda=Lam, K_R=K_R, k_d=37.5, k_f=10.0,
                                             xi=0.001, beta=10.0, T=T)}
    assert "frozen" not in at and at["r_dynamics"].value == 30.0 and not at["r_dynamics"].holds  # 37.5 · 0.8
    assert at["r_dynamics"].severity == 1.0
    # at the sample-time bound exactly: T(k_d + λ_max(Λ)) = 2 does not hold either
    at = {c.key: c for c in practical_checks([H_EASY], None, D, Lambda=[0.0, 0.0, 0.0], K_R=1.0, k_d=200.0, k_f=10.0,
                                             xi=0.001, beta=10.0, T=0.01)}
    assert at["sample_time"].value == 2.0 and not at["sample_time"].holds


def test_frozen_threshold_is_the_largest_of_the_poses_thresholds():
    """Stable at every pose: the threshold of a pose set is the largest single-pose threshold (to the
    bisection's tolerance), whichever pose comes first."""
    args = (D, 40.0, 10.0, 0.001, 10.0)
    J2 = np.array([[0.9, 0.1, -0.2]])
    each = [frozen_kd_threshold([H], [Jx], *args, rel_tol=1e-6) for H, Jx in ((H_EASY, J), (H_WORST, J2), (H_FULL, J))]
    assert max(each) > 1.2 * min(each)
    for order in ((0, 1, 2), (2, 1, 0), (1, 0, 2)):
        Hs = [(H_EASY, H_WORST, H_FULL)[i] for i in order]
        Js = [(J, J2, J)[i] for i in order]
        assert frozen_kd_threshold(Hs, Js, *args, rel_tol=1e-6) == pytest.approx(max(each), rel=1e-5)


def test_suggested_k_d_clears_the_worst_pose_by_the_margin():
    Hs = [H_EASY, H_WORST]
    sug = suggest_practical(Hs, None, D, Lambda=20.0, K_R=40.0, k_d=1.0, k_f=10.0, xi=0.001, beta=10.0, T=T,
                            margin=0.2, level=1.0)
    assert sug.feasible
    assert sug.limits["lambda_min_H"] == 0.8 and sug.limits["k_d_max"] == pytest.approx(1.0 / T - 20.0)
    assert sug.limits["K_R_velocity"] == pytest.approx(79.0, rel=1e-8)
    # K_R = min(40, K_vel, k_d,max λ_min/f) = min(40, 79, 80·0.8/1.2) = 40; k_d = 1.2·40/0.8 = 60 (the given 1 clipped up)
    assert sug.K_R == pytest.approx(40.0) and sug.k_d == pytest.approx(60.0) and sug.limits["k_d_min"] == pytest.approx(60.0)
    # a stiffer request is capped where f k/λ_min(H) reaches k_d,max: 80·0.8/1.2
    sug = suggest_practical(Hs, None, D, Lambda=20.0, K_R=500.0, k_d=1.0, k_f=10.0, xi=0.001, beta=10.0, T=T,
                            margin=0.2, level=1.0)
    assert sug.K_R == pytest.approx(80.0 * 0.8 / 1.2) and sug.k_d == pytest.approx(80.0)


# ------------------------------------------------------------------------------------------ the gain map
def _rep(Hs, D_diag, T_, Lambda, lam_min_H, h_normal, lambda_h=0.9, certified=True):
    return SimpleNamespace(
        reference=SimpleNamespace(H=Hs, D=list(D_diag), lambda_min_H=lam_min_H, h_normal=h_normal, J=[J] * len(Hs)),
        gains={"T": T_, "Lambda": Lambda, "k_f": 10.0, "xi": [0.001], "beta": 10.0},
        bounds=SimpleNamespace(lambda_h_bound=lambda_h, certified=certified),
        region=SimpleNamespace(mu1=5.0, alpha=30.0, a=0.1),
        robot=SimpleNamespace(lambda_h=SimpleNamespace(value=lambda_h)))


def test_gain_map_velocity_limit_is_the_worst_reference_pose():
    from forcectl.studies.gain_map import _velocity_limit

    rep = _rep([H_EASY, H_WORST], np.diag(D), T, [20.0] * 3, [2.5, 0.8], [1.0, 0.7])
    want = min(min(2.0 * np.diag(H) / T - np.diag(D)) for H in (H_EASY, H_WORST))  # 2·0.8/0.01 − 1 = 159
    assert _velocity_limit(rep) == pytest.approx(want, rel=1e-9)
    rep.reference.H = [H_WORST, H_EASY]
    assert _velocity_limit(rep) == pytest.approx(want, rel=1e-9)
    # a limit below 1 (the first bracket [0, 1] already holds it): a light joint, h = 0.003 kg m², d = 0.1
    rep = _rep([H_EASY, np.diag([4.0, 0.003, 2.0])], [0.5, 0.1, 2.0], T, [20.0] * 3, [2.5, 0.003], [1.0, 0.7])
    assert _velocity_limit(rep) == pytest.approx(2.0 * 0.003 / T - 0.1, rel=1e-9)  # 0.5


def test_gain_map_edges_are_geometric_midpoints():
    from forcectl.studies.gain_map import _edges

    e = _edges(np.array([10.0, 40.0, 90.0]))
    assert np.allclose(e, [10.0 ** 2 / 20.0, 20.0, 60.0, 90.0 ** 2 / 60.0])
    assert np.allclose(_edges(np.array([30.0])), [20.0, 45.0])


def test_gain_map_figure_draws_the_limits_of_the_worst_pose():
    """The overlay lines: k_d min λ_min(H(q_d)) = K_R and k_d min h_n(q_d) = K_R at the *smallest* of the
    reference values (listed not first), T(k_d + λ_max(Λ)) = 2 and 1 at k_d = ratio/T − λ_max(Λ), the
    velocity limit at the worst pose's K_R, and (44) at k_d = (K_R + α)/λ_h."""
    from forcectl.studies.gain_map import GainMap, MapCell

    rep = _rep([H_EASY, H_WORST], np.diag(D), T, [20.0, 35.0, 10.0], [2.5, 0.8, 1.1], [1.0, 0.4, 0.7])
    cells = [MapCell(K_R=kr, k_d=kd, status="converged", t_end=1.0, norm_x0=1.0, norm_x_final=0.01,
                     max_z_final=1e-3) for kr in (20.0, 120.0) for kd in (40.0, 200.0)]
    fig = GainMap("s", [20.0, 120.0], [40.0, 200.0], cells, rep, meta={"duration": 1.0}).figure()
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    ln = lines["k_d min lambda_min(H(q_d)) = K_R (0.8)"]
    assert np.allclose(np.asarray(ln.get_ydata()) / np.asarray(ln.get_xdata()), 0.8)
    ln = lines["k_d min h_n(q_d) = K_R (0.4)"]
    assert np.allclose(np.asarray(ln.get_ydata()) / np.asarray(ln.get_xdata()), 0.4)
    ln = lines["k_d lambda_h = K_R (lambda_h = 0.9)"]
    assert np.allclose(np.asarray(ln.get_ydata()) / np.asarray(ln.get_xdata()), 0.9)
    ln = lines["T(k_d + lambda_max(Lambda)) = 1"]
    assert np.allclose(ln.get_xdata(), 1.0 / T - 35.0)  # λ_max(Λ) = 35, its second entry
    ln = lines["T(k_d + lambda_max(Lambda)) = 2"]
    assert np.allclose(ln.get_xdata(), 2.0 / T - 35.0)
    ln = lines["T lambda_max(H^-1 (K_R + D)) = 2"]
    assert np.allclose(ln.get_ydata(), 159.0, rtol=1e-8)
    kr = np.asarray(fig.axes[0].get_lines()[0].get_ydata())
    b44 = fig.axes[0].get_lines()[0]
    assert np.allclose(np.asarray(b44.get_xdata()), (kr + 30.0) / 0.9)
    assert np.all(kr > 5.0 + 1.0)  # only where (43) holds: K_R > μ₁ + 1


def test_gain_map_summary_fractions_from_hand_made_cells():
    from forcectl.studies.gain_map import GainMap, MapCell

    def cell(status, frozen, theorem=False, st=0.5, sv=0.5, pr=True):
        return MapCell(K_R=1.0, k_d=1.0, status=status, t_end=1.0, cond_43=theorem, cond_44=theorem,
                       frozen_abscissa=frozen, sample_time_ratio=st, sample_time_velocity_ratio=sv,
                       practical_reference=pr, practical_domain=False)

    cells = [cell("converged", -1.0, True), cell("converged", -0.5), cell("converged", 0.2),
             cell("diverged", 0.3), cell("diverged", -0.1, st=2.0), cell("bounded", -1.0), cell("error", math.nan)]
    s = GainMap("s", [1.0], [1.0], cells, report=None).summary()
    assert (s["cells"], s["converged"], s["diverged"], s["bounded"], s["errors"], s["theorem_cells"]) == (7, 3, 2, 1, 1, 1)
    assert s["converged_certified_by_43_44"] == pytest.approx(1 / 3)
    assert s["converged_with_frozen_stable"] == pytest.approx(2 / 3)
    assert s["diverged_with_frozen_unstable"] == pytest.approx(1 / 2)
    # agreement over the 5 finished cells: frozen stable and both sample-time figures < 2 predicts convergence
    assert s["agreement_frozen"] == pytest.approx(4 / 5)  # wrong only on the converged cell with frozen 0.2
    assert s["agreement_practical_reference"] == pytest.approx(4 / 5)  # wrong on the diverged one with st < 2
    assert s["agreement_practical_domain"] == pytest.approx(2 / 5)
    assert s["agreement_theorem"] == pytest.approx(3 / 5)
    assert not cell("converged", -1.0, st=2.0).sampled_ok and cell("converged", -1.0, st=1.999).sampled_ok


def test_gain_map_summary_at_a_frozen_abscissa_of_zero_and_of_empty_classes():
    """A frozen abscissa of exactly 0 is not stable (the linearisation's test is < 0); a class with no cell
    gives NaN, not a division by zero."""
    from forcectl.studies.gain_map import GainMap, MapCell

    def cell(status, frozen):
        return MapCell(K_R=1.0, k_d=1.0, status=status, t_end=1.0, frozen_abscissa=frozen, sample_time_ratio=0.5,
                       sample_time_velocity_ratio=0.5)

    cells = [cell("converged", 0.0), cell("converged", 0.0), cell("diverged", 0.0), cell("diverged", 0.5)]
    s = GainMap("s", [1.0], [1.0], cells, report=None).summary()
    assert s["converged_with_frozen_stable"] == 0.0 and s["diverged_with_frozen_unstable"] == 1.0
    assert s["agreement_frozen"] == pytest.approx(2 / 4)  # every cell predicted to diverge: the two diverged right
    # a frozen abscissa of 0.5 predicts divergence (it is not below 0): right on a diverged cell
    s = GainMap("s", [1.0], [1.0], [cell("converged", -1.0), cell("diverged", 0.5)], report=None).summary()
    assert s["agreement_frozen"] == 1.0 and s["diverged_with_frozen_unstable"] == 1.0
    s = GainMap("s", [1.0], [1.0], [cell("bounded", -1.0)], report=None).summary()
    assert all(math.isnan(s[k]) for k in ("converged_certified_by_43_44", "converged_with_frozen_stable",
                                          "diverged_with_frozen_unstable", "agreement_frozen", "agreement_theorem"))


def test_parse_grid_values_and_every_message_whole():
    from forcectl.errors import ScenarioError
    from forcectl.studies.gain_map import parse_grid

    assert parse_grid(["K_R=20,0.5,20", "k_d=1e3"]) == {"K_R": [0.5, 20.0], "k_d": [1000.0]}  # sorted, unique

    def problems(specs):
        with pytest.raises(ScenarioError) as ei:
            parse_grid(specs)
        return ei.value.problems

    assert problems(["K_R"]) == [("--grid K_R", "expected NAME=v1,v2,... with NAME K_R or k_d")]
    assert problems(["K_R=10=20", "k_d=1"]) == [("--grid K_R=10=20", "values must be numbers separated by commas")]
    assert problems(["Lambda=1", "k_d=1"]) == [("--grid Lambda=1", "unknown gain 'Lambda'; the map is over K_R and k_d")]
    for bad in ("K_R=0", "K_R=1,-2", "K_R=inf", "K_R=", "K_R=,"):
        assert problems([bad, "k_d=1"]) == [(f"--grid {bad}", "values must be positive and finite")], bad
    assert problems([]) == [("--grid", "missing --grid K_R=... and k_d=...")]
    assert problems(["k_d=2"]) == [("--grid", "missing --grid K_R=...")]


# ------------------------------------------------------------------------------------------ one cell, the map
_CELL_END = 15.203  # 30 samples of 7 ms from 15 s: the last 10 % are the last 3


def _direct(K_R, k_d, t_end=_CELL_END):
    """The cell's run made directly, and the number of its samples."""
    from forcectl.errors import DivergenceError
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import run

    sc = load_scenario("a465-paper", [f"controller.K_R={K_R!r}", f"controller.k_d={k_d!r}", f"timing.t_end={t_end!r}"])
    try:
        return run(scenario=sc, figures=False), None
    except DivergenceError as exc:
        return exc.result, exc


def test_a_cell_is_its_run_summed_up_by_the_definitions():
    """simulate_cell against the run made directly: ‖x(0)‖ the first sample of ‖x‖, the final ‖x‖ the
    median over the last 10 % of the samples, the final |z|, |q̃| and |Δλ| their largest entry there,
    V its last sample; converged when the final ‖x‖ is below converge_ratio·‖x(0)‖ (strictly), bounded
    otherwise."""
    from forcectl.scenario import load_scenario
    from forcectl.studies.gain_map import simulate_cell

    base = load_scenario("a465-paper").to_dict()
    res, exc = _direct(20.0, 60.0)
    assert exc is None and len(res.t) == 30
    tail = slice(27, 30)
    nx = res["norm_x"]
    want = {"K_R": 20.0, "k_d": 60.0, "t_end": _CELL_END, "norm_x0": nx[0], "norm_x_final": float(np.median(nx[tail])),
            "max_z_final": np.abs(res.z[tail]).max(), "max_q_tilde_final": np.abs(res.q_tilde[tail]).max(),
            "max_delta_lambda_final": np.abs(res.delta_lambda[tail]).max(), "V_final": res["V"][-1],
            "V_increase_fraction": res.metrics["V_increase_fraction"]}
    assert len(set(np.round(nx[tail], 12))) == 3  # the median is not the mean nor an end sample
    ratio = want["norm_x_final"] / want["norm_x0"]
    for conv_ratio, status in ((ratio * 1.01, "converged"), (ratio * 0.99, "bounded")):
        t0 = time.perf_counter()
        out = simulate_cell({"scenario": base, "K_R": 20, "k_d": 60, "t_end": _CELL_END, "converge_ratio": conv_ratio})
        assert out["status"] == status, conv_ratio
        for k, v in want.items():
            assert out[k] == v and type(out[k]) is float, k
        assert 0 < out["wall_s"] <= time.perf_counter() - t0
        assert "divergence_time" not in out and "message" not in out
    # the default converge_ratio is 0.1
    out = simulate_cell({"scenario": base, "K_R": 20, "k_d": 60, "t_end": _CELL_END})
    assert out["status"] == ("converged" if ratio < 0.1 else "bounded")


def test_a_diverged_an_unbuildable_and_an_interrupted_cell(monkeypatch):
    """The paper's gains (K_R = 70, k_d = 8) diverge: the time and quantity of the divergence and the
    partial run's numbers; gains the scenario refuses are an error with the message; a signal marks the
    cell interrupted and keeps its partial numbers."""
    import forcectl.sim.experiment as experiment
    from forcectl.errors import Interrupted
    from forcectl.scenario import load_scenario
    from forcectl.studies.gain_map import simulate_cell

    base = load_scenario("a465-paper").to_dict()
    res, exc = _direct(70.0, 8.0, 15.3)
    assert exc is not None
    out = simulate_cell({"scenario": base, "K_R": 70.0, "k_d": 8.0, "t_end": 15.3})
    assert (out["status"], out["divergence_time"], out["divergence_quantity"]) == ("diverged", float(exc.time),
                                                                                    str(exc.quantity))
    k = max(1, len(res.t) // 10)
    assert out["norm_x_final"] == float(np.nanmedian(res["norm_x"][-k:])) and out["V_final"] == res["V"][-1]
    t0 = time.perf_counter()
    bad = simulate_cell({"scenario": base, "K_R": -1.0, "k_d": 8.0, "t_end": 15.3})
    assert bad["status"] == "error" and "K_R" in bad["message"] and 0 <= bad["wall_s"] <= time.perf_counter() - t0
    assert set(bad) == {"K_R", "k_d", "t_end", "status", "message", "wall_s"}
    part, _ = _direct(20.0, 60.0)

    def stopped(**kw):
        raise Interrupted(2, part)

    monkeypatch.setattr(experiment, "run", stopped)
    out = simulate_cell({"scenario": base, "K_R": 20.0, "k_d": 60.0, "t_end": _CELL_END})
    assert out["status"] == "interrupted" and out["message"] == str(Interrupted(2))
    assert out["norm_x0"] == part["norm_x"][0]
    import dataclasses

    tie = dataclasses.replace(part, signals={**part.signals, "norm_x": np.r_[2.0, np.ones(len(part.t) - 1)]})
    monkeypatch.setattr(experiment, "run", lambda **kw: tie)
    for ratio, status in ((0.5, "bounded"), (0.5000001, "converged")):  # final 1 = 0.5·2 exactly: not below
        out = simulate_cell({"scenario": base, "K_R": 20.0, "k_d": 60.0, "t_end": _CELL_END, "converge_ratio": ratio})
        assert (out["status"], out["norm_x0"], out["norm_x_final"]) == (status, 2.0, 1.0)
    monkeypatch.setattr(experiment, "run", stopped)
    part.metrics = {k: v for k, v in part.metrics.items() if k != "V_increase_fraction"}  # V not finite: no such metric
    out = simulate_cell({"scenario": base, "K_R": 20.0, "k_d": 60.0, "t_end": _CELL_END})
    assert math.isnan(out["V_increase_fraction"]) and out["V_final"] == part["V"][-1]

    def stopped_in_the_ik(**kw):
        raise Interrupted(2)  # no partial run: stopped before the first sample

    monkeypatch.setattr(experiment, "run", stopped_in_the_ik)
    out = simulate_cell({"scenario": base, "K_R": 20.0, "k_d": 60.0, "t_end": _CELL_END})
    assert out["status"] == "interrupted" and "norm_x0" not in out and out["wall_s"] >= 0


class _Verdicts:
    """A stand-in GainReport: each condition's verdict a different hand-written function of the gains, so
    that every MapCell field can be traced to its condition; the reference poses of the module's closed forms."""

    def __init__(self):
        self.calls = []
        self.reference = SimpleNamespace(H=[H_EASY, H_WORST], J=[J, J], D=list(np.diag(D)))
        self.gains = {"T": T, "Lambda": [20.0, 20.0, 20.0], "k_f": 10.0, "xi": [0.001], "beta": 10.0}
        self.region = SimpleNamespace(a=0.125)

    def evaluate(self, K_R, k_d, thresholds=True):
        self.calls.append((K_R, k_d, thresholds))
        c = SimpleNamespace
        return SimpleNamespace(conditions=[
            c(key="43", holds=K_R > 30, lhs=0.0), c(key="44", holds=k_d > 30, lhs=0.0),
            c(key="proof", holds=K_R + k_d > 100, lhs=0.0), c(key="practical_domain", holds=k_d > 2 * K_R, lhs=0.0),
            c(key="practical_reference", holds=k_d < K_R, lhs=0.0),
            c(key="constrained_direction", holds=K_R == 70.0, lhs=0.0),
            c(key="frozen", holds=False, lhs=K_R - k_d), c(key="sample_time", holds=True, lhs=k_d / 100),
            c(key="sample_time_velocity", holds=True, lhs=K_R / 1000)])


def test_the_map_is_k_r_major_with_each_cells_verdicts_and_the_frozen_curve():
    from forcectl.scenario import load_scenario
    from forcectl.studies.gain_map import gain_map, simulate_cell
    from forcectl.theory import frozen_kd_for

    rep = _Verdicts()
    sc = load_scenario("a465-paper")
    gm = gain_map(sc, [70, 20], [60.0, 8.0], t_end=15.02, jobs=1, frozen_points=3, report=rep, converge_ratio=0.5)
    assert [(c.K_R, c.k_d) for c in gm.cells] == [(70.0, 60.0), (70.0, 8.0), (20.0, 60.0), (20.0, 8.0)]
    assert gm.K_R_values == [70.0, 20.0] and gm.k_d_values == [60.0, 8.0] and gm.scenario == sc.name
    assert gm.report is rep
    assert rep.calls == [(c.K_R, c.k_d, False) for c in gm.cells]
    base = sc.to_dict()
    for c in gm.cells:
        alone = simulate_cell({"scenario": base, "K_R": c.K_R, "k_d": c.k_d, "t_end": 15.02, "converge_ratio": 0.5})
        assert (c.status, c.norm_x_final, c.t_end) == (alone["status"], alone["norm_x_final"], 15.02)
        kr, kd = c.K_R, c.k_d
        assert (c.cond_43, c.cond_44, c.proof_bound, c.practical_domain, c.practical_reference,
                c.constrained_direction) == (kr > 30, kd > 30, kr + kd > 100, kd > 2 * kr, kd < kr, kr == 70.0)
        assert (c.frozen_abscissa, c.sample_time_ratio, c.sample_time_velocity_ratio) == (kr - kd, kd / 100, kr / 1000)
    krs = np.geomspace(20.0 / 1.5, 70.0 * 1.5, 3)
    assert gm.frozen_curve == [(float(k), float(frozen_kd_for(rep.reference, rep.gains, k))) for k in krs]
    assert {k: gm.meta[k] for k in ("t_start", "t_end", "converge_ratio", "jobs", "radius")} == {
        "t_start": 15.0, "t_end": 15.02, "converge_ratio": 0.5, "jobs": 1, "radius": 0.125}
    assert gm.meta["duration"] == pytest.approx(0.02, abs=1e-12) and gm.meta["wall_s"] > 0
    assert "interrupted" not in gm.meta
    none = gain_map(sc, [20.0], [60.0], t_end=15.02, jobs=1, frozen_points=0, report=_Verdicts())
    assert none.frozen_curve == [] and len(none.cells) == 1
    one = gain_map(sc, [20.0], [60.0], t_end=15.02, jobs=1, frozen_points=1, report=rep)
    assert one.frozen_curve == [(20.0 / 1.5, float(frozen_kd_for(rep.reference, rep.gains, 20.0 / 1.5)))]


def test_the_map_window_defaults_to_three_seconds_and_must_follow_the_start(monkeypatch):
    from forcectl.errors import ScenarioError
    from forcectl.scenario import load_scenario
    from forcectl.studies import gain_map as gm_mod

    sc = load_scenario("a465-paper")
    for t_end in (15.0, 14.0):
        with pytest.raises(ScenarioError) as ei:
            gm_mod.gain_map(sc, [20.0], [60.0], t_end=t_end, jobs=1, report=_Verdicts())
        assert ei.value.problems == [("--t-end", f"t_end ({t_end}) must be after timing.t_start (15.0)")]
    seen, how = [], []

    def fake_map(fn, tasks, jobs, scheduler):
        how.append((fn, jobs, scheduler))
        seen.extend(tasks)
        return [{"K_R": t["K_R"], "k_d": t["k_d"], "t_end": t["t_end"], "status": "bounded"} for t in tasks]

    monkeypatch.setattr(gm_mod, "map_executor", fake_map)
    theory = []
    monkeypatch.setattr(gm_mod, "check_gains", lambda *a, **kw: theory.append((a, kw)) or _Verdicts())
    t0 = time.perf_counter()
    gm = gm_mod.gain_map(sc, [20.0], [60.0], jobs=3, frozen_points=0, converge_ratio=0.25, radius=0.02,
                         overrides=["controller.beta=11.0"], scheduler="tcp://s:1")
    assert 0 <= gm.meta["wall_s"] <= time.perf_counter() - t0
    assert how == [(gm_mod.simulate_cell, 3, "tcp://s:1")]
    # the theory on the same window as the runs, of the scenario with the overrides
    (args, kw), = theory
    assert args[0].controller.beta == 11.0 and kw == {"radius": 0.02, "overrides": ["timing.t_end=18.0"]}
    assert [t["t_end"] for t in seen] == [18.0] and gm.meta["t_end"] == 18.0 and gm.meta["jobs"] == 3
    assert seen[0]["converge_ratio"] == 0.25 and seen[0]["scenario"]["controller"]["beta"] == 11.0
    assert gm.cells[0].status == "bounded"
    seen.clear()
    gm = gm_mod.gain_map(sc, [20.0, 40.0], [60.0], t_end=15.5, report=_Verdicts())  # the defaults
    assert [t["converge_ratio"] for t in seen] == [0.1, 0.1] and gm.meta["converge_ratio"] == 0.1
    assert [k for k, _ in gm.frozen_curve] == pytest.approx(list(np.geomspace(20.0 / 1.5, 40.0 * 1.5, 8)), rel=1e-12)
    assert gm.meta["jobs"] is None and gm.meta["t_end"] == 15.5
    # a cell is found by its gains (to rounding), a pair off the grid is a KeyError naming it
    assert gm.cell(40.0 * (1 + 1e-12), 60.0) is gm.cells[1] and gm.cell(20.0, 60.0) is gm.cells[0]
    with pytest.raises(KeyError) as ei:
        gm.cell(20.0, 61.0)
    assert ei.value.args == ((20.0, 61.0),)
    with pytest.raises(KeyError):
        gm.cell(30.0, 60.0)


def test_an_interrupted_map_keeps_its_finished_cells_and_marks_the_others(monkeypatch):
    from forcectl.errors import Interrupted
    from forcectl.scenario import load_scenario
    from forcectl.studies import gain_map as gm_mod
    from forcectl.util import interrupt

    def first_only(fn, tasks, jobs, scheduler):
        interrupt.received = 15
        return [{"K_R": tasks[0]["K_R"], "k_d": tasks[0]["k_d"], "t_end": tasks[0]["t_end"], "status": "bounded"},
                None]

    monkeypatch.setattr(gm_mod, "map_executor", first_only)
    try:
        with pytest.raises(Interrupted) as ei:
            gm_mod.gain_map(load_scenario("a465-paper"), [20.0], [60.0, 8.0], t_end=15.1, jobs=1, report=_Verdicts())
    finally:
        interrupt.reset()
    gm = ei.value.result
    assert ei.value.signum == 15 and gm.meta["interrupted"] == "SIGTERM" and gm.frozen_curve == []
    assert [c.status for c in gm.cells] == ["bounded", "interrupted"]
    c = gm.cells[1]
    assert (c.K_R, c.k_d, c.t_end, c.message) == (20.0, 8.0, 15.1, "not run: interrupted")


def _full_rep(certified=True, mu1=5.0):
    """_rep with what save() and the figure's legend read besides."""
    rep = _rep([H_EASY, H_WORST], np.diag(D), T, [20.0, 35.0, 10.0], [2.5, 0.8, 1.1], [1.0, 0.4, 0.7],
               certified=certified)
    rep.region.mu1 = mu1
    rep.robot.lambda_h.conservative = 0.85
    rep.robot.lambda_H = SimpleNamespace(value=12.5)
    rep.robot.k_c = SimpleNamespace(value=3.25)
    rep.bounds_used = "visited"
    rep.limit = SimpleNamespace(alpha=44.0)
    return rep


def _cells():
    from forcectl.studies.gain_map import MapCell

    return [MapCell(K_R=20.0, k_d=40.0, status="converged", t_end=16.0, norm_x0=2.0, norm_x_final=0.02, max_z_final=1e-3,
                    cond_43=True, cond_44=False, frozen_abscissa=-0.5, sample_time_ratio=0.25, message="a, b"),
            MapCell(K_R=20.0, k_d=200.0, status="diverged", t_end=16.0, divergence_time=15.125, divergence_quantity="q"),
            MapCell(K_R=120.0, k_d=40.0, status="error", t_end=16.0, message="bad"),
            MapCell(K_R=120.0, k_d=200.0, status="bounded", t_end=16.0, norm_x0=2.0, norm_x_final=4.0, max_z_final=0.5,
                    cond_43=True, cond_44=True)]


def test_the_map_csv_row_by_row_and_the_summary_file(tmp_path):
    """Every MapCell field in its order, then theorem_43_44: flags as 0/1, floats to 10 significant digits
    (NaN as nan), text as is; save() writes the csv, the figure and the summary with the theory's numbers."""
    import csv
    import json
    from dataclasses import fields

    from forcectl.studies.gain_map import GainMap, MapCell

    gm = GainMap("sc", [20.0, 120.0], [40.0, 200.0], _cells(), _full_rep(), frozen_curve=[(10.0, 50.0)],
                 meta={"t_start": 15.0, "duration": 1.0})
    gm.to_csv(tmp_path / "m.csv")
    rows = list(csv.reader(open(tmp_path / "m.csv")))
    assert rows[0] == [f.name for f in fields(MapCell)] + ["theorem_43_44"]
    first = dict(zip(rows[0], rows[1]))
    assert (first["K_R"], first["k_d"], first["status"], first["norm_x_final"], first["max_z_final"]) == (
        "20", "40", "converged", "0.02", "0.001")
    assert (first["cond_43"], first["cond_44"], first["theorem_43_44"], first["frozen_abscissa"]) == ("1", "0", "0", "-0.5")
    assert first["divergence_time"] == "nan" and first["message"] == "a, b" and first["divergence_quantity"] == ""
    assert dict(zip(rows[0], rows[2]))["divergence_time"] == "15.125"
    assert dict(zip(rows[0], rows[4]))["theorem_43_44"] == "1" and len(rows) == 5
    gm.cells[0].V_final = 1.0 / 3.0
    gm.to_csv(tmp_path / "m.csv")
    assert dict(zip(rows[0], list(csv.reader(open(tmp_path / "m.csv")))[1]))["V_final"] == "0.3333333333"
    import struct

    def png_size(path):  # the IHDR chunk: width and height in pixels
        return struct.unpack(">II", path.read_bytes()[16:24])

    folder = tmp_path / "a" / "b"  # made with its parents
    out = gm.save(folder, dpi=20)
    assert [p.name for p in out] == ["gains_map.csv", "gains_map.png", "gains_map_summary.json"]
    assert all(p.is_file() for p in out) and (folder / "gains_map.png").read_bytes()[:4] == b"\x89PNG"
    assert png_size(folder / "gains_map.png") == (170, 140)  # the 8.5 in x 7 in figure at 20 dpi
    import forcectl.util.atomic as atomic

    drawn = []
    real = atomic.savefig
    atomic.savefig = lambda fig, path, **kw: drawn.append((path, kw))  # the default dpi, without drawing it
    try:
        gm.save(folder)  # again into the same folder
    finally:
        atomic.savefig = real
    assert drawn == [(folder / "gains_map.png", {"dpi": 110})]
    text = (folder / "gains_map_summary.json").read_text()
    assert text.startswith('{\n  "scenario": "sc",\n  "meta": {\n    "t_start": 15.0,')  # indented by 2
    doc = json.loads(text)
    assert doc["scenario"] == "sc" and doc["meta"] == {"t_start": 15.0, "duration": 1.0}
    assert doc["summary"]["cells"] == 4 and doc["summary"]["converged"] == 1
    assert doc["theory"] == {"lambda_h": 0.9, "lambda_h_conservative": 0.85, "certified": True,
                             "bounds_used": "visited", "lambda_h_used": 0.9, "lambda_H": 12.5, "k_c": 3.25,
                             "mu1": 5.0, "alpha": 30.0, "radius": 0.1, "alpha_limit": 44.0,
                             "frozen_curve": [[10.0, 50.0]]}


def test_the_map_figure_cells_colours_and_legend():
    """Each cell's colour is log10(final ‖x‖/‖x(0)‖) for converged and bounded cells only (the others blank),
    the colour scale spans them; the cell texts say the outcome (the divergence time from the window's
    start); the axes carry the grid values; the legend says why (43)–(44) are not drawn when they are not."""
    from forcectl.studies.gain_map import GainMap

    gm = GainMap("sc", [20.0, 120.0], [40.0, 200.0], _cells(), _full_rep(), meta={"t_start": 15.0, "duration": 1.0})
    fig = gm.figure()
    ax = fig.axes[0]
    mesh = ax.collections[0]
    Z = np.ma.getdata(mesh.get_array()).reshape(2, 2)
    mask = np.ma.getmaskarray(mesh.get_array()).reshape(2, 2)
    assert Z[0, 0] == pytest.approx(-2.0) and Z[1, 1] == pytest.approx(math.log10(2.0))
    assert mask.tolist() == [[False, True], [True, False]]
    assert mesh.norm.vmin == pytest.approx(-2.0) and mesh.norm.vmax == pytest.approx(math.log10(2.0))
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts == sorted(["converged\n|x|=2.0e-02\n|z|=1.0e-03", "diverged\nt=0.12s", "error",
                            "bounded\n|x|=4.0e+00\n|z|=5.0e-01"])
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["40", "200"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["20", "120"]
    assert ax.get_xlabel() == "k_d" and ax.get_ylabel() == "K_R (= K_R I)"
    assert ax.get_xlim() == pytest.approx((40.0 ** 2 / math.sqrt(8000.0), 200.0 ** 2 / math.sqrt(8000.0)))
    assert ax.get_title(loc="left") == ("sc: 1 s runs per cell; theory on the same window, Theorem 3.1 region for "
                                        "a = 0.1")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "(43)-(44) hold"
    fig = GainMap("sc", [20.0, 120.0], [40.0, 200.0], _cells(), _full_rep(certified=False), meta={}).figure()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "(43)-(44) not certified: the lambda_h search error exceeds lambda_h"
    fig = GainMap("sc", [20.0, 120.0], [40.0, 200.0], _cells(), _full_rep(mu1=500.0), meta={}).figure()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    lo_kr = 20.0 / (math.sqrt(2400.0) / 20.0)  # the lower edge of the K_R axis
    assert labels[0] == (f"(43)-(44) hold nowhere here: need K_R > {501.0:.3g}, "
                         f"k_d > {(max(501.0, lo_kr) + 30.0) / 0.9:.3g} (a = 0.1)")
    # no converged or bounded cell: the default colour scale
    only = [c for c in _cells() if c.status in ("diverged", "error")]
    mesh = GainMap("sc", [20.0, 120.0], [40.0, 200.0], only, _full_rep(), meta={}).figure().axes[0].collections[0]
    assert (mesh.norm.vmin, mesh.norm.vmax) == (-3, 0)


def test_map_executor_keeps_a_map_here_while_the_time_left_is_below_what_the_workers_save(monkeypatch):
    """On a clock of our own, every task 1 s: after the second task the time left is 1 s × the tasks left;
    the rest goes to the engine when that exceeds CLUSTER_OVERHEAD_S·w/(w − 1) (w workers: 4·3/2 = 6 s with
    3), with min(w, tasks sent) workers and the scheduler given; one worker never sends anything; after a
    signal the tasks not run are None and nothing is sent."""
    from forcectl.studies import engine, gain_map as gm
    from forcectl.util import interrupt

    now = [0.0]
    monkeypatch.setattr(gm, "time", SimpleNamespace(perf_counter=lambda: now[0]))
    sent = []

    def fake_run_tasks(fn, tasks, scheduler=None, workers=None):
        sent.append((list(tasks), scheduler, workers))
        return [fn(t) for t in tasks]

    monkeypatch.setattr(engine, "run_tasks", fake_run_tasks)

    def one_second(x):
        now[0] += 1.0
        return -x

    assert gm.CLUSTER_OVERHEAD_S == 4.0
    # 8 tasks: after the second, 6 left x 1 s = 6 s, not more than 6 s: all here
    assert gm.map_executor(one_second, list(range(8)), jobs=3) == [-x for x in range(8)] and sent == []
    # 9 tasks: 7 s left > 6 s: the other 7 to the engine, on min(3, 7) workers
    assert gm.map_executor(one_second, list(range(9)), jobs=3, scheduler=None) == [-x for x in range(9)]
    assert sent == [(list(range(2, 9)), None, 3)]
    sent.clear()
    # 2 workers: 4·2/1 = 8 s; 10 tasks: 8 s left: here; 11 tasks: 9 s left: sent, on min(2, 9) = 2
    assert gm.map_executor(one_second, list(range(10)), jobs=2) == [-x for x in range(10)] and sent == []
    gm.map_executor(one_second, list(range(11)), jobs=2)
    assert sent == [(list(range(2, 11)), None, 2)]
    sent.clear()
    # jobs=None: the local cores (3 here: 6 s), the engine then chooses its workers; no core count: one
    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    gm.map_executor(one_second, list(range(9)))
    assert sent == [(list(range(2, 9)), None, None)]
    sent.clear()
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert gm.map_executor(one_second, list(range(30))) == [-x for x in range(30)] and sent == []
    assert gm.map_executor(one_second, list(range(30)), jobs=1) == [-x for x in range(30)] and sent == []
    # with a scheduler everything goes to it, with min(jobs, tasks) workers
    assert gm.map_executor(one_second, [1, 2], jobs=5, scheduler="tcp://s:1") == [-1, -2]
    assert sent == [([1, 2], "tcp://s:1", 2)]
    sent.clear()

    def stops_at_the_second(x):
        if x == 1:
            interrupt.received = 15
        return x

    try:
        assert gm.map_executor(stops_at_the_second, [0, 1, 2, 3], jobs=1) == [0, 1, None, None] and sent == []
    finally:
        interrupt.reset()
