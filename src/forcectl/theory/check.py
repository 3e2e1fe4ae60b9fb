"""check_gains and suggest_gains: Theorem 3.1 and the practical checks for a scenario."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence
import numpy as np
from forcectl.errors import ForcectlError, ModelError, ScenarioError
from forcectl.task.reference import JointReference, make_path
from forcectl.model.robot import RobotModel, load_robot
from forcectl.scenario import Scenario, as_scenario
from forcectl.task.surfaces import Constraint, make_surface
from forcectl.theory.bounds import RobotBounds, _box, robot_bounds, visited_bounds
from forcectl.theory.conditions import GainReport, _assemble, _region
from forcectl.theory.linearisation import EULER_BOUND, EULER_WARN, observer_step_ratio, velocity_step_ratio
from forcectl.theory.trajectory import ReferenceStats, _reference_stats


# ---------------------------------------------------------------------------------- the check
@dataclass
class _Setup:
    sc: Scenario
    robot: RobotModel
    con: Constraint
    jref: JointReference
    gains: dict[str, Any]


def _setup(scenario: Scenario | str, overrides: Sequence[str] | None = None) -> _Setup:
    sc = as_scenario(scenario, overrides)
    c = sc.controller
    if getattr(c, "type", "hybrid_observer") != "hybrid_observer":
        raise ScenarioError([("controller.type", f"Theorem 3.1 is about the paper's controller (hybrid_observer); "
                                                 f"this scenario uses {c.type!r}")])
    try:
        robot = load_robot(sc.robot.model, contact_frame=sc.robot.contact_frame)
    except ModelError as exc:
        raise ScenarioError([("robot.model", str(exc))]) from None
    try:
        surface = make_surface(sc.surface.model_dump())
    except ModelError as exc:
        raise ScenarioError([("surface.class" if sc.surface.type == "custom" else "surface", str(exc))]) from None
    try:
        path = make_path(sc.reference.path.model_dump(), sc.reference.t_i, sc.reference.t_f, surface=surface)
    except ModelError as exc:
        raise ScenarioError([("reference.path", str(exc))]) from None
    con = Constraint(robot, surface)
    if sc.robot.branch is not None and sc.robot.branch not in robot.branches:
        raise ScenarioError([("robot.branch", f"unknown branch {sc.robot.branch!r}; the robot has {list(robot.branches)}")])
    jref = JointReference(robot, path, branch=sc.robot.branch)
    n, m = robot.n, con.m
    vec = lambda v, k: np.broadcast_to(np.asarray(v, dtype=float), (k,)).astype(float).tolist()  # noqa: E731
    gains = {"Lambda": vec(c.Lambda, n), "K_R": vec(c.K_R, n), "k_d": float(c.k_d), "k_f": float(c.k_f),
             "xi": vec(c.xi, m), "beta": float(c.beta), "T": float(sc.timing.T)}
    return _Setup(sc=sc, robot=robot, con=con, jref=jref, gains=gains)


def initial_state(st: _Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x(0) = (s(0), r(0), ΔF(0)) (32) of the scenario, and z(0).

    The plant starts at rest at q(0) = q_d(t_start) (so q̃(0) = 0); q̂(0) = q(0) − z(0), q̇_o(0) from
    ``initial.velocity_estimate``, ΔF(0) = 0: s(0) = −q̇_r(0) (9), r(0) = −q̇_o(0) (18).
    """
    sc, n = st.sc, st.robot.n
    q0, qd0, _ = st.jref(sc.timing.t_start)
    z0 = np.broadcast_to(np.asarray(sc.initial.observation_error, dtype=float), (n,)).astype(float)
    qdo0 = np.broadcast_to(np.asarray(sc.initial.velocity_estimate, dtype=float), (n,)).astype(float)
    Lam = np.asarray(st.gains["Lambda"])
    a = qd0 - Lam * ((q0 - z0) - q0)
    J = st.con.jacobian(q0)
    Jp = st.con.pinv(q0)
    b = -st.gains["beta"] * st.con.phi(q0)
    qdot_r = (np.eye(n) - Jp @ J) @ a + Jp @ b
    return -qdot_r, -qdo0, np.zeros(st.con.m), z0


def check_gains(scenario: Scenario | str, radius: float | None = None, *, overrides: Sequence[str] | None = None,
                K_R: float | Sequence[float] | None = None, k_d: float | None = None, poses: int = 41,
                budget: int = 2500, refine: int = 3, visited: bool = True) -> GainReport:
    """Theorem 3.1's conditions (43)–(49) and the practical conditions for a scenario.

    Parameters
    ----------
    scenario
        A :class:`~forcectl.scenario.Scenario` or a built-in name / YAML path (controller type
        ``hybrid_observer``).
    radius
        The region radius a of (33) (default: ‖x(0)‖ of the scenario's initial conditions, so the
        check answers "does the theorem cover this start"; 1e-3 if x(0) = 0).
    overrides
        ``key.path=value`` scenario overrides.
    K_R, k_d
        Gains to check instead of the scenario's.
    poses
        Number of reference poses sampled over [t_start, t_end] (end points included).
    budget, refine
        Domain grid size and refinement starts (see :func:`robot_bounds`).
    visited
        Also search the region the run visits (:func:`visited_bounds`; :func:`_visited_region`
        for how its radius is found) and use it for (43)–(44) when it is certified.

    Returns
    -------
    GainReport

    Raises
    ------
    ScenarioError
        When the scenario's controller is not the paper's or a part cannot be built.
    """
    st = _setup(scenario, overrides)
    g = st.gains
    n = st.robot.n
    if K_R is not None:
        g["K_R"] = np.broadcast_to(np.asarray(K_R, dtype=float), (n,)).astype(float).tolist()
    if k_d is not None:
        g["k_d"] = float(k_d)
    rb = robot_bounds(st.robot, budget=budget, refine=refine)
    times = np.linspace(st.sc.timing.t_start, st.sc.timing.t_end, max(2, int(poses)))
    ref = _reference_stats(st.robot, st.con, st.jref, times)
    s0, r0, dF0, z0 = initial_state(st)
    x0 = float(np.sqrt(s0 @ s0 + r0 @ r0 + dF0 @ dF0))
    a = float(radius) if radius is not None else (x0 if x0 > 1e-12 else 1e-3)
    if not (a > 0 and math.isfinite(a)):
        raise ScenarioError([("radius", f"the region radius a must be positive and finite (got {radius})")])
    z0n = float(np.linalg.norm(z0))
    vb, rho, accepted = _visited_region(st.robot, rb, g, ref, a, x0, z0n) if visited else (None, math.nan, False)
    used = vb if accepted else rb
    reg = _region(g, used, ref, a, x0, z0n)
    lim = _region(g, used, ref, 0.0, x0, 0.0)
    notes = []
    if accepted:
        notes.append(f"(43)-(44) use the bounds over the visited region: cubes of half-width {rho:.3g} rad about the "
                     f"{len(ref.times)} reference poses (>= q~_max + half the largest step between poses)")
    elif visited:
        notes.append(f"the visited region (q~_max + half the largest pose step = {rho:.3g} rad about the reference) "
                     f"could not be certified smaller than the joint box: (43)-(44) use the joint box"
                     + ("" if rb.certified else ", whose search cannot certify lambda_h either: (43)-(44) are "
                                                "estimates only; the practical checks stand"))
    ptype = getattr(st.sc.plant, "type", "rigid")
    if ptype != "rigid":
        notes.append(f"plant.type = {ptype!r}: the theorem assumes a rigid surface; the numbers are for that idealisation")
    if x0 > a:
        notes.append(f"||x(0)|| = {x0:.4g} > a = {a:.4g}: the scenario starts outside S_a (33)")
    return _assemble(st.sc.name, g, rb, ref, reg, lim, notes, visited=vb, visited_radius=rho, visited_used=accepted)


def _visited_region(robot: RobotModel, box: RobotBounds, g: dict[str, Any], ref: ReferenceStats, a: float,
                    x0: float, z0: float, iterations: int = 3) -> tuple[RobotBounds | None, float, bool]:
    """Bounds over the region the run visits, found self-consistently, or (None, radius) when none is.

    The region's q̃ bound q̃_max (:func:`_region`) depends on λ_h and λ_H, which depend on the
    region: starting from the joint-box values, the cube half-width ρ = 1.05 (q̃_max + ½ max step
    between reference poses) is searched (:func:`visited_bounds`) and q̃_max recomputed with its
    bounds; it is accepted when those bounds are certified and give q̃_max + ½ step ≤ ρ, else ρ is
    enlarged (at most ``iterations`` times, and never to half the joint box or more: then the
    visited region is the joint box). Returns the last bounds searched (None if none), the radius
    and whether they were accepted.
    """
    poses = np.asarray(ref.poses, dtype=float)
    step = 0.5 * float(np.linalg.norm(np.diff(poses, axis=0), axis=1).max()) if len(poses) > 1 else 0.0
    names = robot.joint_names
    lo, hi = _box(robot)
    free = [names.index(j) for j in box.search.gridded]
    if not free:
        return None, math.nan, False
    half = 0.5 * float(np.min(hi[free] - lo[free]))
    trial, rho, last = box, math.nan, None
    for _ in range(iterations):
        need = _region(g, trial, ref, a, x0, z0).q_tilde_max + step
        if last is not None and last.certified and need <= rho:
            return last, rho, True
        rho = 1.05 * need if not math.isfinite(rho) else max(1.05 * need, rho)
        if not rho < half:
            return last, rho, False
        last = visited_bounds(robot, poses, rho, box)
        trial = last if last.certified else trial
    return last, rho, False


# ---------------------------------------------------------------------------------- suggestion
@dataclass(frozen=True)
class GainSuggestion:
    """Suggested K_R = kI and k_d, the margin used and the sample-time verdict.

    Attributes
    ----------
    margin
        Relative margin: each lower bound is multiplied by (1 + margin).
    K_R, k_d
        Smallest gains satisfying (43)–(44) with the margin: k = (1 + margin)(μ₁ + 1),
        k_d = (1 + margin)(k + α)/λ_h (λ_h at its conservative end).
    proof_K_R, proof_k_d
        The proof's quadratic-form condition (A > 0, 4AB > c²) with the split that needs the least
        k_d: k = μ₁ + c/2 gives k_d > (μ₁ + μ₂ + c)/λ_h, times (1 + margin).
    practical_K_R, practical_k_d
        Gains that pass every practical check at the reference poses with margin
        (:func:`forcectl.theory.advice.suggest_practical`): the stiffest K_R = kI up to the scenario's
        with T λ_max(H⁻¹(K_R + D)) ≤ 1, and k_d ≥ (1 + margin)·max(K_R/min λ_min(H(q_d)), frozen
        threshold) with T(k_d + λ_max(Λ)) ≤ 1 (nan when no such pair exists: see ``practical_note``).
    practical_checks
        The practical checks of that pair (:class:`forcectl.theory.advice.PracticalCheck`).
    practical_note
        Why no practical pair exists (empty when one does).
    step_ratio, proof_step_ratio, practical_step_ratio
        T(k_d + λ_max(Λ)) of each suggestion (:func:`observer_step_ratio`).
    velocity_step_ratios
        T λ_max(H⁻¹(K_R + D)) at the reference poses of the three suggestions
        (:func:`velocity_step_ratio`).
    T
        The scenario's sample time (s).
    T_max
        The largest T with T(k_d + λ_max(Λ)) ≤ 1 for the (43)–(44) suggestion (s).
    warnings
        Sample-time warnings: at or above 2 the explicit-Euler observer is unstable, above 1 it is
        past the conservative level.
    radius
        The region radius a the suggestion is for.
    """

    margin: float
    K_R: float
    k_d: float
    proof_K_R: float
    proof_k_d: float
    practical_K_R: float
    practical_k_d: float
    step_ratio: float
    proof_step_ratio: float
    practical_step_ratio: float
    velocity_step_ratios: list[float]
    T: float
    T_max: float
    radius: float
    warnings: list[str] = field(default_factory=list)
    practical_checks: list[Any] = field(default_factory=list)
    practical_note: str = ""


def _step_warning(label: str, k_d: float, ratio: float, T: float, Lmax: float) -> str | None:
    if ratio >= EULER_BOUND:
        return (f"{label}: k_d = {k_d:.4g} is too fast for T = {T:g} s: T(k_d + lambda_max(Lambda)) = {ratio:.3g} "
                f">= 2, the explicit-Euler observer update is unstable; it needs T < {EULER_WARN / (k_d + Lmax):.3g} s "
                f"(to keep T(k_d + lambda_max(Lambda)) <= 1)")
    if ratio > EULER_WARN:
        return (f"{label}: k_d = {k_d:.4g} is fast for T = {T:g} s: T(k_d + lambda_max(Lambda)) = {ratio:.3g} > 1 "
                f"(half the explicit-Euler bound 2; on the A465 the sampled loop diverged from 1.6-1.85); "
                f"T < {EULER_WARN / (k_d + Lmax):.3g} s keeps it below 1")
    return None


def suggest_gains(scenario: Scenario | str, margin: float = 0.2, radius: float | None = None, *,
                  report: GainReport | None = None, overrides: Sequence[str] | None = None) -> GainSuggestion:
    """The smallest K_R = kI and k_d satisfying (43)–(44) with a margin, for the scenario's Λ, k_f, ξ, β, T.

    μ₁..μ₄, M_e and α (45)–(48) do not depend on K_R or k_d, so the suggestion is explicit:
    k = (1 + margin)(μ₁ + 1) and k_d = (1 + margin)(k + α)/λ_h. Also returned: the least k_d of
    the proof's quadratic-form condition (optimal split) and the practical k_d for the scenario's
    own K_R. Each is judged against the sample time by T(k_d + λ_max(Λ)) — explicit-Euler
    stability of the observer update (:func:`observer_step_ratio`): a warning above 1 (half the
    bound) and an error-level warning at 2.

    Parameters
    ----------
    scenario
        Scenario or name (used when ``report`` is not given).
    margin
        Relative margin (> 0) on every lower bound.
    radius
        Region radius a (default as in :func:`check_gains`).
    report
        A report of the scenario to reuse (its radius is used).
    overrides
        Scenario overrides.
    """
    if not margin > 0:
        raise ForcectlError(f"margin must be positive (got {margin})")
    rep = report if report is not None else check_gains(scenario, radius=radius, overrides=overrides)
    rb, reg, g = rep.bounds, rep.region, rep.gains
    lam_h = rb.lambda_h_bound
    f = 1.0 + margin
    k = f * (reg.mu1 + 1.0)
    kd = f * (k + reg.alpha) / lam_h
    c = rb.lambda_d + reg.mu3 + reg.mu4
    pk = reg.mu1 + 0.5 * c
    pkd = f * (reg.mu1 + reg.mu2 + c) / lam_h
    from forcectl.theory.advice import suggest_practical

    T = float(g["T"])
    Hs, D = [np.asarray(H) for H in rep.reference.H], np.diag(rep.reference.D)
    ps = suggest_practical(Hs, [np.asarray(J) for J in rep.reference.J], D, Lambda=g["Lambda"], K_R=g["K_R"],
                           k_d=g["k_d"], k_f=g["k_f"], xi=np.asarray(g["xi"]), beta=g["beta"], T=T, margin=margin)
    kr, prkd = ps.K_R, ps.k_d
    Lmax = float(np.max(g["Lambda"]))
    ratios = [observer_step_ratio(T, x, g["Lambda"]) for x in (kd, pkd, prkd)]
    warns = [w for w in (_step_warning("(43)-(44) suggestion", kd, ratios[0], T, Lmax),
                         _step_warning("proof-bound suggestion", pkd, ratios[1], T, Lmax),
                         _step_warning("practical suggestion", prkd, ratios[2], T, Lmax) if ps.feasible else None)
             if w]
    if not rb.certified:
        warns.insert(0, "the (43)-(44) and proof-bound suggestions use the value of lambda_h found, not a certified "
                        "bound (the search error exceeds lambda_h): they are estimates")
    if not ps.feasible:
        warns.append(f"practical suggestion: {ps.reason}")
    vratios = [velocity_step_ratio(T, Hs, x, D) if math.isfinite(x) else math.nan for x in (k, pk, kr)]
    for label, kk, vr in zip(("(43)-(44) suggestion", "proof-bound suggestion", "practical suggestion"), (k, pk, kr),
                             vratios):
        if vr >= EULER_BOUND:
            warns.append(f"{label}: K_R = {kk:.4g} is too stiff for T = {T:g} s: T lambda_max(H^-1 (K_R + D)) = "
                         f"{vr:.3g} >= 2 at the reference poses (zero-order hold of the velocity loop)")
    return GainSuggestion(margin=margin, K_R=k, k_d=kd, proof_K_R=pk, proof_k_d=pkd, practical_K_R=kr,
                          practical_k_d=prkd, step_ratio=ratios[0], proof_step_ratio=ratios[1],
                          practical_step_ratio=ratios[2], velocity_step_ratios=vratios, T=T,
                          T_max=EULER_WARN / (kd + Lmax), radius=reg.a, warnings=warns, practical_checks=ps.checks,
                          practical_note=ps.reason)

