"""Theorem 3.1's quantities (43)–(49) recomputed from their definitions, each inequality at its bound
(issue 14, §2).

The report of :func:`forcectl.theory.check_gains` is checked in two layers:

1. its inputs against independent evaluations: λ_h ≤ λ_min(H(q)) and λ_H ≥ λ_max(H(q)) at random
   poses of the joint box, k_c ≥ ‖C(q, x)‖/‖x‖ at random (q, x), λ_d = λ_max(D), and the reference
   statistics (‖q̇_d‖, ‖J⁺‖ = 1/σ_min(J_φ), λ_min(H(q_d)), ‖Q̇‖, ‖J̇⁺‖) at the reference poses;
2. x_max, z_max, q̃_max, a_max, b_max, ‖q̇_r‖_max, μ₁..μ₄, M_e and α written out here from the
   definitions of the theorem and DESIGN §2 (39)–(49), and each condition — (43), (44), the proof's
   quadratic form, the practical ones, the two sample-time figures — evaluated just inside and
   just outside its bound (relative 1e-9), where ``holds`` must flip.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from forcectl.task.reference import JointReference, make_path
from forcectl.model.robot import load_robot
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Constraint, make_surface
from forcectl.theory import EULER_BOUND, check_gains

OVERRIDES = ["timing.t_end=19"]
EPS = 1e-9


@pytest.fixture(scope="module")
def report():
    return check_gains("a465-paper", overrides=OVERRIDES, poses=7, budget=400, refine=1)


@pytest.fixture(scope="module")
def setup():
    sc = load_scenario("a465-paper", OVERRIDES)
    robot = load_robot(sc.robot.model)
    con = Constraint(robot, make_surface(sc.surface.model_dump()))
    jref = JointReference(robot, make_path(sc.reference.path.model_dump(), sc.reference.t_i, sc.reference.t_f),
                          branch=sc.robot.branch)
    return sc, robot, con, jref


def test_domain_bounds_hold_at_random_poses(report, setup):
    """λ_h ≤ λ_min(H), λ_H ≥ λ_max(H), k_c ≥ ‖C(q,x)‖/‖x‖ at 200 random (q, x); λ_d = λ_max(D) (49)."""
    _, robot, _, _ = setup
    rb = report.robot
    rng = np.random.default_rng(3)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
    data = robot.model.createData()
    lmin, lmax, kc = np.inf, 0.0, 0.0
    for _ in range(200):
        q = lo + (hi - lo) * rng.random(robot.n)
        M = pin.crba(robot.model, data, q)
        ev = np.linalg.eigvalsh(np.triu(M) + np.triu(M, 1).T)
        lmin, lmax = min(lmin, ev[0]), max(lmax, ev[-1])
        x = rng.standard_normal(robot.n)
        C = pin.computeCoriolisMatrix(robot.model, data, q, x)
        kc = max(kc, np.linalg.norm(C, 2) / np.linalg.norm(x))
    assert rb.lambda_h.conservative <= lmin and rb.lambda_h.value <= lmin * (1 + 1e-9)
    assert rb.lambda_H.conservative >= lmax and rb.lambda_H.value >= lmax * (1 - 1e-9)
    assert rb.k_c.conservative >= kc
    # the search is not absurdly loose either: within 20 % of what random sampling finds
    assert rb.lambda_h.value >= 0.8 * lmin and rb.lambda_H.value <= 1.2 * lmax and rb.k_c.value <= 1.2 * kc
    assert rb.lambda_d == pytest.approx(float(np.max(robot.damping)), rel=1e-15)


def test_reference_statistics_at_the_reference_poses(report, setup):
    """‖q̇_d‖, ‖J⁺‖, λ_min(H(q_d)) per pose; ‖Q̇‖, ‖J̇⁺‖ ≥ ‖Q̇[w]‖ for random unit w and ≤ their Frobenius bound."""
    _, robot, con, jref = setup
    ref = report.reference
    rng = np.random.default_rng(4)
    for k, t in enumerate(ref.times):
        q, qd, _ = jref(t)
        assert np.allclose(ref.poses[k], q, atol=1e-12)
        assert ref.qdot_d_norm[k] == pytest.approx(float(np.linalg.norm(qd)), rel=1e-12, abs=1e-15)
        J = con.jacobian(q)
        assert ref.jpinv_norm[k] == pytest.approx(float(np.linalg.norm(np.linalg.pinv(J), 2)), rel=1e-9)
        assert ref.lambda_min_H[k] == pytest.approx(float(np.linalg.eigvalsh(robot.inertia(q))[0]), rel=1e-12)
        E = np.eye(robot.n)
        dQ = [con.projector_dot(q, E[i]) for i in range(robot.n)]
        dJ = [con.pinv_dot(q, E[i]) for i in range(robot.n)]
        fro_Q = math.sqrt(sum(np.linalg.norm(M, "fro") ** 2 for M in dQ))
        fro_J = math.sqrt(sum(np.linalg.norm(M, "fro") ** 2 for M in dJ))
        for _ in range(30):
            w = rng.standard_normal(robot.n)
            w /= np.linalg.norm(w)
            assert ref.dQ_norm[k] >= np.linalg.norm(con.projector_dot(q, w), 2) * (1 - 1e-9)
            assert ref.dJpinv_norm[k] >= np.linalg.norm(con.pinv_dot(q, w), 2) * (1 - 1e-9)
        assert ref.dQ_norm[k] <= fro_Q * (1 + 1e-9) and ref.dJpinv_norm[k] <= fro_J * (1 + 1e-9)


def _region_from_definitions(report, a, z0):
    """(39)–(48) written out: the bounds of the theorem over ‖x‖ ≤ x_max for the region radius a."""
    g, rb, ref = report.gains, report.bounds, report.reference  # the bounds (43)–(44) use
    Lam, xi, beta = np.asarray(g["Lambda"], float), np.asarray(g["xi"], float), float(g["beta"])
    lam_h, lam_H, k_c = rb.lambda_h_bound, rb.lambda_H.conservative, rb.k_c.conservative
    lam_1 = min(lam_h, xi.min()) / 2                                         # (39)
    lam_2 = max(lam_H, xi.max()) / 2
    x_max = math.sqrt(lam_2 / lam_1) * a                                     # (41)
    z_max = max(z0, x_max / Lam.min())                                       # ż = −Λz + r
    qt_max = (x_max + Lam.max() * z_max) / Lam.min()                         # q̃̇ + Λq̃ = s + Λz
    a_max = max(ref.qdot_d_norm) + Lam.max() * (qt_max + z_max)              # ‖q̇_d − Λ(q̂ − q_d)‖
    b_max = xi.max() * x_max                                                 # ‖ξΔF‖
    qr_max = math.sqrt(a_max ** 2 + (max(ref.jpinv_norm) * b_max) ** 2)      # ‖Qa + J⁺b‖, orthogonal parts
    mu1 = k_c * qr_max                                                       # (45)
    mu2 = k_c * (x_max + qr_max)                                             # (46)
    mu3 = k_c * (x_max + 2 * qr_max)                                         # (47)
    M_e = max(ref.dQ_norm) * a_max + max(ref.dJpinv_norm) * b_max + beta     # (21), (35)–(36)
    mu4 = M_e * lam_H                                                        # (48)
    alpha = mu2 + (rb.lambda_d + mu3 + mu4) ** 2 / 4                         # (44)
    return dict(lambda_1=lam_1, lambda_2=lam_2, x_max=x_max, z_max=z_max, q_tilde_max=qt_max, a_max=a_max,
                b_max=b_max, qdot_r_max=qr_max, mu1=mu1, mu2=mu2, mu3=mu3, M_e=M_e, mu4=mu4, alpha=alpha)


def test_region_bounds_from_their_definitions(report, setup):
    sc = setup[0]
    reg = report.region
    assert reg.a > 0 and reg.x0_norm > 0
    z0 = float(np.linalg.norm(np.broadcast_to(np.asarray(sc.initial.observation_error, float), (3,))))
    mine = _region_from_definitions(report, reg.a, z0)
    for key, value in mine.items():
        assert getattr(reg, key) == pytest.approx(value, rel=1e-12), key
    # the a → 0 limit
    lim = _region_from_definitions(report, 0.0, 0.0)
    for key, value in lim.items():
        assert getattr(report.limit, key) == pytest.approx(value, rel=1e-12, abs=1e-300), key


def _flip(report, key, **gains):
    return report.evaluate(thresholds=False, **gains).condition(key)


def test_each_condition_flips_at_its_bound(report):
    """(43), (44), the proof's form, practical, sample-time conditions: holds just inside, fails just outside."""
    reg, rb, ref, g = report.region, report.bounds, report.reference, report.gains
    lam_h_c = rb.lambda_h_bound
    # (43) λ_min(K_R) > μ₁ + 1 (uniform K_R = k I, k_d huge so (44) is not what decides)
    k43 = reg.mu1 + 1.0
    assert _flip(report, "43", K_R=k43 * (1 + EPS)).holds
    assert not _flip(report, "43", K_R=k43 * (1 - EPS)).holds
    c = _flip(report, "43", K_R=k43 * (1 + EPS))
    assert c.lhs == pytest.approx(k43 * (1 + EPS), rel=1e-15) and c.rhs == pytest.approx(k43, rel=1e-15)
    # (44) k_d > (λ_max(K_R) + α)/λ_h with the conservative λ_h
    K = 2.0 * k43
    kd44 = (K + reg.alpha) / lam_h_c
    assert _flip(report, "44", K_R=K, k_d=kd44 * (1 + EPS)).holds
    assert not _flip(report, "44", K_R=K, k_d=kd44 * (1 - EPS)).holds
    both = report.evaluate(K_R=K, k_d=kd44 * (1 + EPS), thresholds=False)
    assert both.theorem_holds
    assert not report.evaluate(K_R=k43 * (1 - EPS), k_d=kd44 * 10, thresholds=False).theorem_holds
    # the proof's quadratic form: A > 0 and 4AB > c², A = k − μ₁, B = k_d λ_h − k − μ₂, c = λ_d + μ₃ + μ₄
    A = K - reg.mu1
    cc = rb.lambda_d + reg.mu3 + reg.mu4
    kd_proof = (K + reg.mu2 + cc * cc / (4 * A)) / lam_h_c
    assert _flip(report, "proof", K_R=K, k_d=kd_proof * (1 + EPS)).holds
    assert not _flip(report, "proof", K_R=K, k_d=kd_proof * (1 - EPS)).holds
    assert kd_proof < kd44  # (43)–(44) are a sufficient split of the proof's condition
    assert not _flip(report, "proof", K_R=reg.mu1 * (1 - EPS), k_d=1e12).holds  # A ≤ 0: never
    # practical conditions of (30): k_d λ > λ_max(K_R), λ = λ_h (found), min_t λ_min(H(q_d)), min_t h_n(q_d)
    for key, lam in (("practical_domain", report.robot.lambda_h.value), ("practical_reference", min(ref.lambda_min_H)),
                     ("constrained_direction", min(ref.h_normal))):
        kd = 30.0 / lam
        assert _flip(report, key, K_R=30.0, k_d=kd * (1 + EPS)).holds, key
        assert not _flip(report, key, K_R=30.0, k_d=kd * (1 - EPS)).holds, key
    # sample time: T (k_d + λ_max(Λ)) < 2
    T, Lmax = float(g["T"]), float(np.max(g["Lambda"]))
    kd_T = EULER_BOUND / T - Lmax
    assert _flip(report, "sample_time", k_d=kd_T * (1 - EPS)).holds
    assert not _flip(report, "sample_time", k_d=kd_T * (1 + EPS)).holds
    # velocity loop: T max_t λ_max(H(q_d)⁻¹(K_R + D)) < 2; K_R at the bound from the generalised eigenvalue
    D = np.asarray(ref.D, float)
    # for K_R = k I: λ_max(H⁻¹(kI + D)) is increasing in k; bisect for the k at which the figure is 2
    def fig(k):
        return T * max(np.max(np.real(np.linalg.eigvals(np.linalg.solve(np.asarray(H), np.diag(k + D)))))
                       for H in ref.H)
    lo, hi = 0.0, 1e6
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if fig(mid) < EULER_BOUND else (lo, mid)
    k_v = (lo + hi) / 2
    assert _flip(report, "sample_time_velocity", K_R=k_v * (1 - 1e-7)).holds
    assert not _flip(report, "sample_time_velocity", K_R=k_v * (1 + 1e-7)).holds
    # the frozen linearisation threshold: stable just above the bisected k_d, not just below
    rep = report.evaluate()
    kf = rep.frozen_kd
    assert math.isfinite(kf)
    assert _flip(report, "frozen", k_d=kf * (1 + 1e-6)).holds
    assert not _flip(report, "frozen", k_d=kf * (1 - 1e-3)).holds


def test_certified_radius_is_where_43_44_stop_holding(report):
    """(43)–(44) hold for a just below the certified radius and fail just above (bounds grow with a)."""
    # gains that certify some radius: K_R above μ₁(0) + 1, k_d above (44) at a → 0
    K2 = 2.0 * (report.limit.mu1 + 1.0)
    kd2 = 2.0 * (K2 + report.limit.alpha) / report.bounds.lambda_h_bound
    rep = report.evaluate(K_R=K2, k_d=kd2)
    a_c = rep.certified_radius
    assert 0 < a_c < math.inf
    for a, expect in ((a_c * (1 - 1e-4), True), (a_c * (1 + 1e-4), False)):
        mine = _region_from_definitions(rep, a, 0.0)
        holds = bool(K2 > mine["mu1"] + 1 and kd2 > (K2 + mine["alpha"]) / rep.bounds.lambda_h_bound)
        assert holds is expect, (a, a_c)
