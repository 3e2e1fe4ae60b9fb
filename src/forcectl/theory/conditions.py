"""Theorem 3.1's conditions (43)–(49) as numbers: the region bounds, each condition, and the gain report."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence
import numpy as np
from forcectl.theory.bounds import RobotBounds
from forcectl.theory.linearisation import EULER_BOUND, PRACTICAL_KEYS, frozen_abscissa, frozen_kd_threshold, observer_step_ratio, velocity_step_ratio
from forcectl.theory.trajectory import ReferenceStats


# ---------------------------------------------------------------------------------- region bounds
@dataclass(frozen=True)
class RegionBounds:
    """The gain-independent bounds of Theorem 3.1 over the region ‖x‖ ≤ x_max, (33)–(41), (45)–(48).

    All are upper bounds obtained as listed in :data:`ASSUMPTIONS` (a = region radius of (33),
    λ₁, λ₂ of (39), x_max of (41); z_max, q̃_max, a_max, b_max, q̇r_max bound ‖z‖, ‖q̃‖,
    ‖q̇_d − Λ(q̂ − q_d)‖, ‖ξΔF‖ and ‖q̇_r‖ in the region).
    """

    a: float
    x0_norm: float
    lambda_1: float
    lambda_2: float
    x_max: float
    z_max: float
    q_tilde_max: float
    qdot_d_max: float
    a_max: float
    b_max: float
    jpinv_max: float
    qdot_r_max: float
    dQ_max: float
    dJpinv_max: float
    mu1: float
    mu2: float
    mu3: float
    M_e: float
    mu4: float
    alpha: float


def _region(g: dict[str, Any], rb: RobotBounds, ref: ReferenceStats, a: float, x0: float, z0: float) -> RegionBounds:
    """μ₁..μ₄, M_e, α (45)–(48), (35)–(36) for the region radius a (the bounds of :data:`ASSUMPTIONS`)."""
    Lam, xi, beta = np.asarray(g["Lambda"]), np.asarray(g["xi"]), float(g["beta"])
    lam_h, lam_H = rb.lambda_h_bound, rb.lambda_H.conservative  # estimates where not certified (rb.certified)
    k_c = rb.k_c.conservative
    lam1 = 0.5 * min(lam_h, float(np.min(xi)))
    lam2 = 0.5 * max(lam_H, float(np.max(xi)))
    x_max = math.sqrt(lam2 / lam1) * a
    Lmin, Lmax = float(np.min(Lam)), float(np.max(Lam))
    z_max = max(z0, x_max / Lmin)
    qt_max = (x_max + Lmax * z_max) / Lmin  # q̃(0) = 0: the scenario starts on the reference
    qd_max = float(np.max(ref.qdot_d_norm))
    a_max = qd_max + Lmax * (qt_max + z_max)
    b_max = float(np.max(xi)) * x_max
    jp_max = float(np.max(ref.jpinv_norm))
    qr_max = math.hypot(a_max, jp_max * b_max)
    mu1 = k_c * qr_max
    mu2 = k_c * (x_max + qr_max)
    mu3 = k_c * (x_max + 2.0 * qr_max)
    dQ, dJp = float(np.max(ref.dQ_norm)), float(np.max(ref.dJpinv_norm))
    M_e = dQ * a_max + dJp * b_max + beta
    mu4 = M_e * lam_H
    alpha = mu2 + 0.25 * (rb.lambda_d + mu3 + mu4) ** 2
    return RegionBounds(a=a, x0_norm=x0, lambda_1=lam1, lambda_2=lam2, x_max=x_max, z_max=z_max, q_tilde_max=qt_max,
                        qdot_d_max=qd_max, a_max=a_max, b_max=b_max, jpinv_max=jp_max, qdot_r_max=qr_max, dQ_max=dQ,
                        dJpinv_max=dJp, mu1=mu1, mu2=mu2, mu3=mu3, M_e=M_e, mu4=mu4, alpha=alpha)


@dataclass(frozen=True)
class Condition:
    """One inequality, evaluated.

    Attributes
    ----------
    key
        Short name: ``"43"``, ``"44"``, ``"proof"``, ``"practical_domain"``, ``"practical_reference"``,
        ``"constrained_direction"``, ``"frozen"``, ``"sample_time"``, ``"sample_time_velocity"``.
    label
        The inequality (lhs > rhs, or lhs < rhs for ``frozen`` and ``sample_time``).
    lhs, rhs
        Both sides.
    holds
        Whether it holds.
    margin
        By how much it holds (> 0) or fails (< 0): lhs − rhs for ">", rhs − lhs for "<".
    required
        True for the conditions of Theorem 3.1, (43) and (44).
    source
        Where it comes from.
    """

    key: str
    label: str
    lhs: float
    rhs: float
    holds: bool
    margin: float
    required: bool
    source: str

    @property
    def ratio(self) -> float:
        """lhs/rhs."""
        return self.lhs / self.rhs if self.rhs != 0.0 and math.isfinite(self.rhs) else math.nan


def _gt(key: str, label: str, lhs: float, rhs: float, required: bool, source: str) -> Condition:
    return Condition(key, label, float(lhs), float(rhs), bool(lhs > rhs), float(lhs - rhs), required, source)


def _lt(key: str, label: str, lhs: float, rhs: float, required: bool, source: str) -> Condition:
    return Condition(key, label, float(lhs), float(rhs), bool(lhs < rhs), float(rhs - lhs), required, source)


ASSUMPTIONS: list[str] = [
    "lambda_h, lambda_H, k_c: extrema over the joint box (joint limits); grid of cell centres over the joints H "
    "depends on, L-BFGS-B refinement, branch and bound; bounds from |d lambda| <= 2 k_c |dq| (Weyl, H' = C + C^T) "
    "and, for k_c, twice the largest neighbour slope; (43)-(44) use the conservative ends, the practical checks the "
    "values found",
    "||C(q,x)|| over unit x: tensor spectral norm by the higher-order power method (multi-start); k_c_frobenius is "
    "a rigorous upper bound of it",
    "x_max = sqrt(lambda_2/lambda_1)*a (41), lambda_1 = min(lambda_h, xi_min)/2, lambda_2 = max(lambda_H, xi_max)/2 (39)",
    "||z|| <= max(||z(0)||, x_max/lambda_min(Lambda)) from z' = -Lambda z + r (18)",
    "||q~|| <= (x_max + lambda_max(Lambda) z_max)/lambda_min(Lambda) from q~' + Lambda q~ = s + Lambda z, first "
    "order on the surface (the paper's hypothesis (40)-(41)); q~(0) = 0",
    "rigid surface: p = p' = 0, so b = xi dF and ||b|| <= xi_max x_max",
    "mu1 <= k_c ||qdot_r||, mu2 <= k_c (x_max + ||qdot_r||), mu3 <= k_c (x_max + 2||qdot_r||) (Property 2.4), "
    "||qdot_r|| <= sqrt(a_max^2 + (||J+|| b_max)^2) (Q a and J+ b orthogonal, ||Q|| = 1)",
    "M_e = ||dQ|| a_max + ||dJ+|| b_max + beta from (21) (||J+ J_phi|| = 1); ||dQ||, ||dJ+||, ||J+|| and "
    "||qdot_d|| are maxima over the sampled reference poses",
    "practical checks: (30) gives H r' = -(k_d H - K_R) r - K_DR s + ...; the frozen-pose linearisation keeps "
    "(24), (30) at zero velocity (C terms and the Q', J+' parts of e(r) vanish) on the rigid surface",
    "sample time: explicit Euler of the observer, T(k_d + lambda_max(Lambda)) < 2 (warning above 1), and the held "
    "torque of the velocity loop, T lambda_max(H^-1 (K_R + D)) < 2, at the reference poses",
]


@dataclass(frozen=True)
class GainReport:
    """Everything :func:`check_gains` computed for one scenario and one gain pair.

    Attributes
    ----------
    scenario
        Scenario name.
    gains
        Λ, K_R, ξ (lists), k_d, k_f, β and T.
    robot
        Joint-box bounds (λ_h, λ_H, k_c, λ_d and how the domain was searched).
    visited, visited_radius, visited_used
        The same over the region the run visits (cubes of half-width ``visited_radius`` about the
        reference poses, :func:`visited_bounds`; None if not searched) and whether (43)–(44) use
        them: only when that search is certified and contains the region's own q̃ bound
        (else the joint box). :attr:`bounds` is the set in use.
    region
        Region bounds for the radius a (x_max, μ₁..μ₄, M_e, α and the intermediate bounds).
    limit
        The same bounds as a → 0: the least any region needs.
    reference
        Quantities along the reference poses.
    conditions
        Evaluated conditions, in table order.
    certified_radius
        The largest a for which (43) and (44) hold with these gains (0: none).
    frozen_kd
        Smallest k_d for which the frozen linearisation is stable at every reference pose, for
        this K_R (inf if none).
    assumptions
        The bounds and approximations used, in words.
    """

    scenario: str
    gains: dict[str, Any]
    robot: RobotBounds
    region: RegionBounds
    limit: RegionBounds
    reference: ReferenceStats
    conditions: list[Condition]
    certified_radius: float
    frozen_kd: float
    assumptions: list[str]
    visited: RobotBounds | None = None
    visited_radius: float = math.nan
    visited_used: bool = False

    @property
    def bounds(self) -> RobotBounds:
        """The robot bounds (43)–(44) use: over the visited region when that search was self-consistent
        and certified (:func:`visited_bounds`), else over the joint box (:attr:`robot`)."""
        return self.visited if self.visited_used and self.visited is not None else self.robot

    @property
    def bounds_used(self) -> str:
        return "visited region" if self.visited_used else "joint box"

    @property
    def theorem_holds(self) -> bool:
        """(43) and (44) both hold."""
        return all(c.holds for c in self.conditions if c.required)

    @property
    def practical_holds(self) -> bool:
        """k_d min_t λ_min(H(q_d)) > λ_max(K_R), the frozen linearisation is stable, T(k_d + λ_max(Λ)) < 2
        and T λ_max(H⁻¹(K_R + D)) < 2."""
        keys = PRACTICAL_KEYS
        return all(c.holds for c in self.conditions if c.key in keys)

    def condition(self, key: str) -> Condition:
        """The condition named ``key``."""
        for c in self.conditions:
            if c.key == key:
                return c
        raise KeyError(key)

    def failed(self) -> list[Condition]:
        """The conditions that fail."""
        return [c for c in self.conditions if not c.holds]

    def evaluate(self, K_R: float | Sequence[float] | None = None, k_d: float | None = None, *,
                 thresholds: bool = True) -> "GainReport":
        """The same report for other K_R, k_d (domain, reference and region bounds do not depend on them).

        With ``thresholds=False`` the certified radius and the frozen-linearisation k_d threshold
        (bisections) are skipped and set to nan — the conditions are still evaluated.
        """
        g = dict(self.gains)
        n = len(g["Lambda"])
        if K_R is not None:
            g["K_R"] = np.broadcast_to(np.asarray(K_R, dtype=float), (n,)).astype(float).tolist()
        if k_d is not None:
            g["k_d"] = float(k_d)
        return _assemble(self.scenario, g, self.robot, self.reference, self.region, self.limit,
                         [a for a in self.assumptions if a not in ASSUMPTIONS], thresholds=thresholds,
                         visited=self.visited, visited_radius=self.visited_radius, visited_used=self.visited_used)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for JSON)."""
        d = asdict(self)
        d["theorem_holds"] = self.theorem_holds
        d["practical_holds"] = self.practical_holds
        return d


def _frozen(ref: ReferenceStats, g: dict[str, Any], K_R: np.ndarray, k_d: float) -> float:
    D = np.diag(ref.D)
    return max(frozen_abscissa(np.asarray(H), np.asarray(J), D, K_R, k_d, g["k_f"], np.asarray(g["xi"]), g["beta"])
               for H, J in zip(ref.H, ref.J))


def frozen_kd_for(ref: ReferenceStats, g: dict[str, Any], K_R: float | Sequence[float]) -> float:
    """Smallest k_d for which the frozen linearisation is stable at every reference pose of ``ref``."""
    n = len(g["Lambda"])
    K = np.broadcast_to(np.asarray(K_R, dtype=float), (n,))
    return frozen_kd_threshold([np.asarray(H) for H in ref.H], [np.asarray(J) for J in ref.J], np.diag(ref.D), K,
                               g["k_f"], np.asarray(g["xi"]), g["beta"])


def _theorem_holds(rb: RobotBounds, reg: RegionBounds, K_R: np.ndarray, k_d: float) -> bool:
    return bool(rb.certified and np.min(K_R) > reg.mu1 + 1.0 and k_d > (np.max(K_R) + reg.alpha) / rb.lambda_h_bound)


def _certified_radius(g: dict[str, Any], rb: RobotBounds, ref: ReferenceStats, K_R: np.ndarray, k_d: float) -> float:
    """Largest a with (43)–(44) true (the bounds grow with a), by bisection in log a; 0 if none.

    The region is taken with z(0) inside its own bound (‖z(0)‖ ≤ x_max/λ_min(Λ)).
    """
    def ok(a: float) -> bool:
        return _theorem_holds(rb, _region(g, rb, ref, a, 0.0, 0.0), K_R, k_d)

    if not ok(1e-12):
        return 0.0
    lo, hi = 1e-12, 1e-6
    while ok(hi):
        lo, hi = hi, hi * 10.0
        if hi > 1e6:
            return math.inf
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.0 + 1e-6:
            break
    return lo


def _assemble(name: str, g: dict[str, Any], box: RobotBounds, ref: ReferenceStats, reg: RegionBounds,
              lim: RegionBounds, extra_notes: list[str], thresholds: bool = True, visited: RobotBounds | None = None,
              visited_radius: float = math.nan, visited_used: bool = False) -> GainReport:
    rb = visited if visited_used and visited is not None else box  # the bounds (43)-(44) use
    K_R = np.asarray(g["K_R"], dtype=float)
    k_d = float(g["k_d"])
    Lam = np.asarray(g["Lambda"], dtype=float)
    kmin, kmax = float(np.min(K_R)), float(np.max(K_R))
    lam_h_c = rb.lambda_h_bound
    c = rb.lambda_d + reg.mu3 + reg.mu4
    A = kmin - reg.mu1
    proof_rhs = (kmax + reg.mu2 + c * c / (4.0 * A)) / lam_h_c if A > 0 else math.inf
    lref = float(np.min(ref.lambda_min_H))
    hn = float(np.min(ref.h_normal))
    frozen_max = _frozen(ref, g, K_R, k_d)
    conds = [
        _gt("43", "lambda_min(K_R) > mu1 + 1", kmin, reg.mu1 + 1.0, True, "Theorem 3.1 (43)"),
        _gt("44", "k_d > (lambda_max(K_R) + alpha)/lambda_h", k_d, (kmax + reg.alpha) / lam_h_c, True,
            "Theorem 3.1 (44) with lambda_h (erratum: docs/method.md §6)"),
        _gt("proof", "k_d > (lambda_max(K_R) + mu2 + c^2/(4(lambda_min(K_R) - mu1)))/lambda_h, c = lambda_d + mu3 + mu4",
            k_d, proof_rhs, False, "the proof's bound after (51) negative definite (A > 0, 4AB > c^2); (43)-(44) imply it"),
        _gt("practical_domain", "k_d lambda_h > lambda_max(K_R)", k_d * box.lambda_h.value, kmax, False,
            "(30) H r' = -(k_d H - K_R) r + ... at the worst pose of the joint domain"),
        _gt("practical_reference", "k_d min_t lambda_min(H(q_d)) > lambda_max(K_R)", k_d * lref, kmax, False,
            "(30) at the reference poses"),
        _gt("constrained_direction", "k_d min_t h_n(q_d) > lambda_max(K_R)", k_d * hn, kmax, False,
            "(30) in the constrained direction, where the plant cannot move (estimate)"),
        _lt("frozen", "max Re eig, frozen-pose linearisation < 0 [1/s]", frozen_max, 0.0, False,
            "(24), (30) linearised at each reference pose, zero velocity, rigid surface"),
        _lt("sample_time", "T (k_d + lambda_max(Lambda)) < 2", observer_step_ratio(g["T"], k_d, Lam), EULER_BOUND,
            False, "explicit-Euler stability of the observer update (25); warning above 1"),
        _lt("sample_time_velocity", "T max_t lambda_max(H(q_d)^-1 (K_R + D)) < 2",
            velocity_step_ratio(g["T"], [np.asarray(H) for H in ref.H], K_R, np.diag(ref.D)), EULER_BOUND, False,
            "zero-order hold of the velocity feedback, H s' = -(K_R + D) s + ... (24); warning above 1"),
    ]
    if not rb.certified:  # estimates only: the sufficient conditions cannot be certified from this search
        conds = [dataclasses.replace(c, holds=False, margin=math.nan,
                                     label=c.label + " [not certified: lambda_h search error >= lambda_h]")
                 if c.key in ("43", "44", "proof") else c for c in conds]
    notes = list(ASSUMPTIONS) + list(extra_notes)
    radius = _certified_radius(g, rb, ref, K_R, k_d) if thresholds else math.nan
    if visited_used and math.isfinite(radius):
        radius = min(radius, reg.a)  # the visited-region bounds hold for regions up to this a
    return GainReport(scenario=name, gains=g, robot=box, region=reg, limit=lim, reference=ref, conditions=conds,
                      certified_radius=radius,
                      frozen_kd=frozen_kd_for(ref, g, K_R) if thresholds else math.nan, assumptions=notes,
                      visited=visited, visited_radius=visited_radius, visited_used=visited_used)

