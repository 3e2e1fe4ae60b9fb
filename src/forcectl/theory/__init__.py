"""Theorem 3.1 as numbers: the stability conditions (43)–(49), a gain design, and the checks that
matter first in practice.

Gudiño-Lau & Arteaga prove local asymptotic stability of the closed loop (1), (22), (25)–(26)
with the Lyapunov function (37) V = ½sᵀHs + ½rᵀHr + ½ΔFᵀξΔF, s = q̇ − q̇_r (10), r = q̇ − q̇_o (18),
x = (s, r, ΔF) (32), on the ball ‖x‖ ≤ x_max = √(λ₂/λ₁)·a (33), (38)–(41), if

    λ_min(K_R) > μ₁ + 1                                                      (43)
    k_d > (λ_max(K_R) + α)/λ_h,   α = μ₂ + ¼(λ_d + μ₃ + μ₄)²                  (44) (λ_h: erratum, docs/method.md §6)
    μ₁ = max ‖C(q, q̇_r)‖,  μ₂ = max ‖C(q, s + q̇_r)‖,  μ₃ = max ‖C(q, s + 2q̇_r)‖   (45)–(47)
    μ₄ = M_e λ_H,  ‖e(r)‖ ≤ M_e ‖r‖,  λ_d = λ_max(D)                           (48), (35)–(36), (49)

(maxima over ‖x‖ ≤ x_max). They come from the bound of the proof (after (51))

    V̇ ≤ −k_f λ_min(ξ)‖ΔF‖² − A‖s‖² − B‖r‖² + c‖s‖‖r‖,
    A = λ_min(K_R) − μ₁,  B = k_d λ_h − λ_max(K_R) − μ₂,  c = λ_d + μ₃ + μ₄,

which is negative definite iff A > 0, B > 0 and 4AB > c²; (43)–(44) are the split A > 1,
B > c²/4 of that condition. :func:`check_gains` computes every quantity for a scenario and
reports (43), (44), the proof's quadratic-form condition, and the conditions that decide in
practice: the observer's r-dynamics H ṙ = −(k_d H − K_R) r − K_DR s + … of (30) need k_d λ_min(H)
> λ_max(K_R) (over the joint domain, at the reference poses, and — what decides on the A465 —
in the constrained direction, where the plant cannot move: k_d h_n > λ_max(K_R), h_n the joint
inertia along J_φᵀ); a frozen-pose linearisation of (24), (30) (:func:`frozen_abscissa`, which
predicted every outcome of a 16-cell A465 map); and two sample-time figures, T(k_d + λ_max(Λ))
for the explicit-Euler observer (:func:`observer_step_ratio`) and T λ_max(H⁻¹(K_R + D)) for the
held velocity feedback (:func:`velocity_step_ratio`), both < 2. :func:`suggest_gains` returns
the smallest K_R = kI and k_d that satisfy (43)–(44) with a stated margin, the least k_d of the
proof's quadratic form, and the practical k_d for the scenario's K_R, each judged against T.

How each quantity is obtained (also in :attr:`GainReport.assumptions`):

* λ_h, λ_H (Property 2.1) and k_c (Property 2.4) are extrema over the joint box (joint limits).
  H and C do not depend on the root joint of a serial chain (kinetic energy is invariant to a
  rigid rotation of the whole arm), nor on any joint whose ∂H/∂q_k = C(q,e_k) + C(q,e_k)ᵀ vanishes
  at 16 random configurations: those joints are fixed, the box of the others is tiled by cells,
  the best cell centres are refined with L-BFGS-B inside the limits, and cells that could still
  hold a better value are split (branch and bound, :func:`robot_bounds`). Search error:
  |λ(q) − λ(q')| ≤ ‖H(q) − H(q')‖ ≤ 2 k_c ‖q − q'‖ (Weyl, Ḣ = C + Cᵀ, Property 2.4), with k_c
  taken per cell; for k_c itself the Lipschitz constant is the largest slope between neighbouring
  cell centres times a safety factor 2 (empirical). The error bound is the distance from the
  value found to the certified bound.
* ‖C(q, x)‖ over unit x is the spectral norm of the 3-tensor of Christoffel symbols: computed by
  the higher-order power method from several starts; ``k_c_frobenius`` = max √λ_max(G),
  G_kl = ⟨C(q,e_k), C(q,e_l)⟩_F, is a rigorous upper bound (Frobenius ≥ spectral).
* μ₁..μ₃ ≤ k_c‖·‖ with ‖q̇_r‖ ≤ √(a_max² + (‖J⁺‖ λ_max(ξ) x_max)²), a_max = max_t ‖q̇_d‖ +
  λ_max(Λ)(q̃_max + z_max); ‖z‖ ≤ max(‖z(0)‖, x_max/λ_min(Λ)) from ż = −Λz + r;
  ‖q̃‖ ≤ max(‖q̃(0)‖, (x_max + λ_max(Λ) z_max)/λ_min(Λ)) from q̃̇ + Λq̃ ≈ s + Λz, which holds to
  first order on the surface (the paper's "a small enough" hypothesis (40)–(41)); Δp = ṗ = 0 on a
  rigid surface.
* M_e from (21), e(r) = −Q̇[r]a − J̇⁺[r]b + βJ⁺J_φ r: M_e = ‖∂Q‖ a_max + ‖∂J⁺‖ b_max + β with
  ‖J⁺J_φ‖ = 1 (orthogonal projector), b_max = λ_max(ξ) x_max and ‖∂Q‖ = max over unit w of
  ‖Q̇[w]‖ (likewise ∂J⁺), evaluated at the reference poses.
* (43)–(44) use the conservative ends of the search intervals (λ_h − err, λ_H + err,
  k_c + err); the practical checks use the values found.
"""
from __future__ import annotations

from forcectl.theory import advice, bounds, check, conditions, linearisation, text, trajectory
from forcectl.theory.bounds import (tensor_norm, DomainSearch, Extremum, RobotBounds, robot_bounds, visited_bounds)
from forcectl.theory.trajectory import (ReferenceStats, normal_inertia)
from forcectl.theory.linearisation import (PRACTICAL_KEYS, EULER_BOUND, EULER_WARN, frozen_abscissa, frozen_kd_threshold, observer_step_ratio, velocity_step_ratio)
from forcectl.theory.conditions import (RegionBounds, Condition, ASSUMPTIONS, GainReport, frozen_kd_for)
from forcectl.theory.check import (initial_state, check_gains, GainSuggestion, suggest_gains)
from forcectl.theory.text import (format_report, format_suggestion, save_report)

__all__ = [
    "tensor_norm",
    "DomainSearch",
    "Extremum",
    "RobotBounds",
    "robot_bounds",
    "visited_bounds",
    "ReferenceStats",
    "normal_inertia",
    "PRACTICAL_KEYS",
    "EULER_BOUND",
    "EULER_WARN",
    "frozen_abscissa",
    "frozen_kd_threshold",
    "observer_step_ratio",
    "velocity_step_ratio",
    "RegionBounds",
    "Condition",
    "ASSUMPTIONS",
    "GainReport",
    "frozen_kd_for",
    "initial_state",
    "check_gains",
    "GainSuggestion",
    "suggest_gains",
    "format_report",
    "format_suggestion",
    "save_report",
]
