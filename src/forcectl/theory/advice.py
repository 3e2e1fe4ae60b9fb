"""The practical gain checks of the paper's controller, a gain pair that passes all of them, and the
divergence message built from them.

Theorem 3.1's sufficient conditions (43)–(44) (:mod:`forcectl.theory`) are far from what decides a
run. What predicts the outcome, at given poses q (the reference's, and the pose where a run
stopped), are four checks (the equations: docs/method.md §2–§4):

* ``r_dynamics`` — k_d·λ_min(H(q)) > λ_max(K_R): the observer's r-dynamics (30)
  H ṙ = −(k_d H − K_R) r − K_DR s + … are damped in every direction;
* ``frozen`` — the linearisation of (24), (30) at a frozen pose on the rigid surface is stable
  (max Re eig < 0; :func:`forcectl.theory.frozen_abscissa`; m > 0 only);
* ``sample_time`` — T(k_d + λ_max(Λ)) < 2: explicit-Euler stability of the observer update (25);
* ``sample_time_velocity`` — T·λ_max(H⁻¹(K_R + D)) < 2: the velocity loop with its torque held
  over T, H ṡ = −(K_R + D)s + … (24).

The two sample-time figures are stability limits of a frozen scalar model; the coupled loop
diverges before them (on the A465 T(k_d + λ_max(Λ)) from ≈ 1.6; on a UR5 at 7 ms k_d = 260,
T(k_d + Λ) = 1.96, diverges in 1 s), so :func:`suggest_practical` keeps both ≤ 1 (half the limit)
and k_d at (1 + margin) times both lower bounds (r-dynamics and frozen). Its gains pass every
check by construction; the tests run them on 6- and 7-joint arms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import scipy.linalg

__all__ = ["PracticalCheck", "PracticalSuggestion", "practical_checks", "suggest_practical", "divergence_hint",
           "velocity_K_limit", "STEP_BOUND", "STEP_LEVEL"]

#: stability limit of both sample-time figures
STEP_BOUND = 2.0
#: the level a suggestion keeps both sample-time figures at or below (half the limit)
STEP_LEVEL = 1.0


@dataclass(frozen=True)
class PracticalCheck:
    """One practical check at a set of poses.

    Attributes
    ----------
    key
        ``r_dynamics``, ``frozen``, ``sample_time`` or ``sample_time_velocity``.
    label
        The inequality in words.
    value, bound
        Its two sides; ``holds`` is value > bound for ``r_dynamics``, value < bound otherwise.
    holds
        Whether it holds.
    severity
        How far past its bound it is (≥ 0 when it fails; the largest names the decisive one):
        bound/value for ``r_dynamics``, value/bound for the sample-time figures, and
        1 + value·T for ``frozen``.
    """

    key: str
    label: str
    value: float
    bound: float
    holds: bool
    severity: float

    def describe(self) -> str:
        rel = ">" if self.key == "r_dynamics" else "<"
        return f"{self.label} = {self.value:.4g}, needs {rel} {self.bound:.4g}" + ("" if self.holds else " (FAILS)")


def _KDR(K_R: float | Sequence[float], D: np.ndarray, n: int) -> np.ndarray:
    return np.diag(np.broadcast_to(np.asarray(K_R, float), (n,))) + np.asarray(D, float)


def _velocity_ratio(T: float, Hs: Sequence[np.ndarray], K_R: Any, D: np.ndarray) -> float:
    n = np.asarray(Hs[0]).shape[0]
    KDR = _KDR(K_R, D, n)
    return float(T) * max(float(scipy.linalg.eigh(KDR, np.asarray(H), eigvals_only=True)[-1]) for H in Hs)


def velocity_K_limit(T: float, Hs: Sequence[np.ndarray], D: np.ndarray, level: float = STEP_LEVEL) -> float:
    """The largest k with T·λ_max(H⁻¹(kI + D)) ≤ ``level`` at every pose (bisection); 0 if D alone exceeds it."""
    if _velocity_ratio(T, Hs, 0.0, D) > level:
        return 0.0
    lo, hi = 0.0, 1.0
    while _velocity_ratio(T, Hs, hi, D) <= level:
        lo, hi = hi, 2.0 * hi
        if hi > 1e12:
            return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _velocity_ratio(T, Hs, mid, D) <= level else (lo, mid)
        if hi - lo <= 1e-9 * hi:
            break
    return lo


def _frozen_max(Hs, Js, D, K_R, k_d, k_f, xi, beta) -> float:
    from forcectl.theory.linearisation import frozen_abscissa

    return max(frozen_abscissa(np.asarray(H), np.asarray(J), D, K_R, k_d, k_f, xi, beta) for H, J in zip(Hs, Js))


def _frozen_kd(Hs, Js, D, K_R, k_f, xi, beta) -> float:
    from forcectl.theory.linearisation import frozen_kd_threshold

    return frozen_kd_threshold([np.asarray(H) for H in Hs], [np.asarray(J) for J in Js], D, K_R, k_f, xi, beta,
                               rel_tol=1e-3)


def practical_checks(Hs: Sequence[np.ndarray], Js: Sequence[np.ndarray] | None, D: np.ndarray, *, Lambda: Any,
                     K_R: Any, k_d: float, k_f: float, xi: Any, beta: float, T: float) -> list[PracticalCheck]:
    """The four practical checks (module docstring) at the poses with inertia ``Hs`` and constraint Jacobians ``Js``.

    ``Js=None`` (or m = 0) skips ``frozen``. ``D`` is the viscous friction matrix, Λ, K_R, ξ scalars
    or vectors.
    """
    Hs = [np.asarray(H, float) for H in Hs]
    D = np.asarray(D, float)
    lam = min(float(np.linalg.eigvalsh(H)[0]) for H in Hs)
    kr = float(np.max(K_R))
    out = [PracticalCheck("r_dynamics", "k_d lambda_min(H)", k_d * lam, kr, k_d * lam > kr,
                          kr / (k_d * lam) if k_d * lam > 0 else math.inf)]
    if Js is not None and len(Js) and np.asarray(Js[0]).size:
        a = _frozen_max(Hs, Js, D, K_R, k_d, k_f, xi, beta)
        out.append(PracticalCheck("frozen", "max Re eig of the frozen-pose linearisation [1/s]", a, 0.0, a < 0,
                                  1.0 + a * T))
    so = float(T) * (float(k_d) + float(np.max(Lambda)))
    out.append(PracticalCheck("sample_time", "T (k_d + lambda_max(Lambda))", so, STEP_BOUND, so < STEP_BOUND,
                              so / STEP_BOUND))
    sv = _velocity_ratio(T, Hs, K_R, D)
    out.append(PracticalCheck("sample_time_velocity", "T lambda_max(H^-1 (K_R + D))", sv, STEP_BOUND, sv < STEP_BOUND,
                              sv / STEP_BOUND))
    return out


@dataclass(frozen=True)
class PracticalSuggestion:
    """K_R = kI and k_d that pass every practical check with a margin, or why none exists.

    Attributes
    ----------
    K_R, k_d
        The suggested gains (nan when ``feasible`` is False).
    feasible
        Whether such gains exist for this T and Λ.
    checks
        The practical checks of the suggestion (all hold when feasible).
    limits
        The numbers behind the choice: ``K_R_velocity`` (the largest k with T λ_max(H⁻¹(kI + D)) ≤ 1),
        ``k_d_max`` (1/T − λ_max(Λ)), ``k_d_min`` ((1 + margin)·max(K_R/λ_min(H), frozen threshold)).
    reason
        Why no gains pass (when infeasible), with the sample time that would allow them.
    """

    K_R: float
    k_d: float
    feasible: bool
    checks: list[PracticalCheck]
    limits: dict[str, float] = field(default_factory=dict)
    reason: str = ""

    def describe(self) -> str:
        if not self.feasible:
            return f"no K_R = kI, k_d pass every practical check: {self.reason}"
        return (f"K_R = {self.K_R:.4g} I, k_d = {self.k_d:.4g} ("
                + "; ".join(c.describe() for c in self.checks) + ")")


def suggest_practical(Hs: Sequence[np.ndarray], Js: Sequence[np.ndarray] | None, D: np.ndarray, *, Lambda: Any,
                      K_R: Any, k_d: float, k_f: float, xi: Any, beta: float, T: float,
                      margin: float = 0.2, level: float = STEP_LEVEL) -> PracticalSuggestion:
    """The stiffest K_R = kI (not above the given λ_max(K_R)) and a k_d that pass all practical checks.

    Choice (f = 1 + margin): k ≤ the largest K with T λ_max(H⁻¹(KI + D)) ≤ ``level``; k_d ≤
    k_d,max = ``level``/T − λ_max(Λ); k_d ≥ f·max(k/λ_min(H), frozen threshold(k)). k is the largest
    value for which that interval is not empty (bisection), k_d the given k_d clipped into it.
    """
    Hs = [np.asarray(H, float) for H in Hs]
    D = np.asarray(D, float)
    f = 1.0 + float(margin)
    lam = min(float(np.linalg.eigvalsh(H)[0]) for H in Hs)
    Lmax = float(np.max(Lambda))
    kd_hi = level / T - Lmax
    K_vel = velocity_K_limit(T, Hs, D, level)
    has_frozen = Js is not None and len(Js) and np.asarray(Js[0]).size
    limits = {"K_R_velocity": K_vel, "k_d_max": kd_hi, "lambda_min_H": lam}
    common = dict(Lambda=Lambda, k_f=k_f, xi=xi, beta=beta, T=T)
    if kd_hi <= 0:
        return PracticalSuggestion(math.nan, math.nan, False, [], limits,
                                   f"T lambda_max(Lambda) = {T * Lmax:.3g} >= {level:g}: lower Lambda or use "
                                   f"T < {level / (2 * Lmax):.3g} s")
    if K_vel <= 0:
        return PracticalSuggestion(math.nan, math.nan, False, [], limits,
                                   f"T lambda_max(H^-1 D) = {_velocity_ratio(T, Hs, 0.0, D):.3g} > {level:g} even with "
                                   f"K_R = 0: the sample time is too long for this robot's friction and inertia")

    def need(k: float) -> float:
        kd = f * k / lam
        # the frozen threshold only when the r-dynamics bound is not already stable (it usually is)
        if has_frozen and not _frozen_max(Hs, Js, D, k, kd, k_f, xi, beta) < 0:
            kd = max(kd, f * _frozen_kd(Hs, Js, D, k, k_f, xi, beta))
        return kd

    k = min(float(np.max(K_R)), K_vel, kd_hi * lam / f)  # the last: f k/λ_min(H) <= k_d,max
    if need(k) > kd_hi:  # the frozen threshold decides: bisection on k
        lo, hi = 0.0, k
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if need(mid) <= kd_hi else (lo, mid)
            if hi - lo <= 1e-3 * hi:
                break
        k = lo
        if k <= 0 or need(k) > kd_hi:
            T_need = level / (need(1e-6 * max(1.0, float(np.max(K_R)))) + Lmax)
            return PracticalSuggestion(math.nan, math.nan, False, [], limits,
                                       f"k_d must exceed {need(1e-6):.4g} even for K_R -> 0, and T(k_d + "
                                       f"lambda_max(Lambda)) <= {level:g} needs T < {T_need:.3g} s")
    kd_lo = need(k)
    kd = min(max(float(k_d), kd_lo), kd_hi)
    limits["k_d_min"] = kd_lo
    checks = practical_checks(Hs, Js, D, K_R=k, k_d=kd, **common)
    return PracticalSuggestion(float(k), float(kd), all(c.holds for c in checks), checks, limits,
                               "" if all(c.holds for c in checks) else "a check fails at the chosen gains")


def divergence_hint(controller: Any, poses: Sequence[np.ndarray]) -> str:
    """The divergence message of the paper's controller: every practical check at ``poses`` (the pose
    where the run stopped and reference poses), the one that failed, and gains that pass them all.

    Returns "" when ``controller`` is not the paper's (no ``gains.k_d``, ``robot``).
    """
    g = getattr(controller, "gains", None)
    robot = getattr(controller, "robot", None)
    if g is None or robot is None or not hasattr(g, "k_d") or not hasattr(g, "Lambda"):
        return ""
    con = getattr(controller, "constraint", None)
    poses = [np.asarray(q, float) for q in poses if np.all(np.isfinite(q))]
    if not poses:
        return ""
    Hs = [robot.inertia(q) for q in poses]
    Js = [con.jacobian(q) for q in poses] if con is not None else None
    T = float(controller.T)
    D = np.diag(robot.damping)
    xi = g.xi if np.size(g.xi) else 0.001
    common = dict(Lambda=g.Lambda, k_f=g.k_f, xi=xi, beta=g.beta, T=T)
    checks = practical_checks(Hs, Js, D, K_R=g.K_R, k_d=g.k_d, **common)
    failed = sorted([c for c in checks if not c.holds], key=lambda c: -c.severity)
    # past half of a sample-time limit: the coupled loop diverges before the scalar limit 2
    near = [c for c in checks if c.holds and c.key.startswith("sample_time") and c.value > STEP_LEVEL]
    if failed:
        cause = ("failed " + ", ".join(c.key for c in failed) + ": " + "; ".join(c.describe() for c in failed))
    elif near:
        cause = ("every check holds, but " + "; ".join(f"{c.label} = {c.value:.3g} > {STEP_LEVEL:g}" for c in near)
                 + " (past half the limit 2, where the sampled loop diverges in practice)")
    else:
        cause = "every practical check holds at these poses (" + "; ".join(c.describe() for c in checks) + ")"
    sug = suggest_practical(Hs, Js, D, K_R=g.K_R, k_d=g.k_d, **common)
    if sug.feasible:
        advice = (f"try K_R = {sug.K_R:.4g} I, k_d = {sug.k_d:.4g}: they pass every check with margin "
                  f"(k_d lambda_min(H) = {sug.k_d * sug.limits['lambda_min_H']:.4g} > K_R, "
                  f"T(k_d + lambda_max(Lambda)) = {T * (sug.k_d + float(np.max(g.Lambda))):.3g} <= 1, "
                  f"T lambda_max(H^-1 (K_R + D)) = {next(c.value for c in sug.checks if c.key == 'sample_time_velocity'):.3g} <= 1)")
    else:
        advice = sug.reason
    return (f"practical checks at {len(poses)} poses (the current one and the reference's) {cause}; {advice} "
            f"(`forcectl gains check SCENARIO --suggest` evaluates them along the whole reference)")
