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

import dataclasses
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import scipy.linalg

from .errors import ForcectlError, ModelError, ScenarioError
from .reference import JointReference, make_path
from .robot import RobotModel, load_robot
from .scenario import Scenario, as_scenario
from .surfaces import Constraint, make_surface

__all__ = [
    "DomainSearch",
    "RobotBounds",
    "ReferenceStats",
    "RegionBounds",
    "Condition",
    "GainReport",
    "GainSuggestion",
    "tensor_norm",
    "robot_bounds",
    "visited_bounds",
    "frozen_abscissa",
    "frozen_kd_threshold",
    "observer_step_ratio",
    "check_gains",
    "suggest_gains",
    "format_report",
    "format_suggestion",
    "save_report",
    "initial_state",
    "normal_inertia",
    "frozen_kd_for",
    "velocity_step_ratio",
    "ASSUMPTIONS",
    "PRACTICAL_KEYS",
    "EULER_BOUND",
    "EULER_WARN",
]

#: the conditions behind :attr:`GainReport.practical_holds`
PRACTICAL_KEYS = ("practical_reference", "frozen", "sample_time", "sample_time_velocity")
#: explicit-Euler stability bound of the observer's injection loop: T·(k_d + λ_max(Λ)) < 2
EULER_BOUND = 2.0
#: warning level, half the bound (the Euler pole 1 − T(k_d + λ_max(Λ)) becomes negative: oscillatory)
EULER_WARN = 1.0


# ---------------------------------------------------------------------------------- tensors
def _normalise(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    safe = np.where(n > 0, n, 1.0)
    return a / safe, n[..., 0]


def tensor_norm(T: np.ndarray, starts: int = 3, iters: int = 60, tol: float = 1e-13,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Spectral norm of 3-tensors: max over unit w of ‖Σ_k w_k T[..., k]‖₂.

    Parameters
    ----------
    T
        Shape (p, q, r) or a batch (N, p, q, r); T[..., k] is the matrix of the linear map's k-th
        direction (e.g. C(q, e_k) for Property 2.4, Q̇[e_k] for M_e).
    starts
        Random starting directions in addition to the r basis vectors.
    iters, tol
        Higher-order power iterations (alternating maximisation over u, v, w, monotone in the
        objective uᵀ(Σ w_k T_k)v) and their stopping tolerance (relative). Any unit (u, v, w) gives
        a lower bound of the norm; the iteration only raises it.
    seed
        Seed of the random starts (results are deterministic).

    Returns
    -------
    values, w
        The norm per batch entry, shape (N,) (or a float array of shape () for one tensor), and
        the maximising unit direction w.
    """
    T = np.asarray(T, dtype=float)
    single = T.ndim == 3
    if single:
        T = T[None]
    N, p, q, r = T.shape
    rng = np.random.default_rng(seed)
    W0 = np.concatenate([np.eye(r), rng.standard_normal((starts, r))])
    W0 /= np.linalg.norm(W0, axis=1, keepdims=True)
    S = W0.shape[0]
    Tf = T.reshape(N, p * q, r)  # batched matrix products instead of einsum (much faster)

    def M_of(w: np.ndarray) -> np.ndarray:  # Σ_k w_k T_k, shape (N, S, p, q)
        return np.matmul(Tf, np.swapaxes(w, 1, 2)).transpose(0, 2, 1).reshape(N, S, p, q)

    w = np.broadcast_to(W0, (N, S, r)).copy()
    M = M_of(w)
    v = np.full((N, S, q), 1.0 / math.sqrt(q)) + 0.1 * rng.standard_normal((1, S, q))
    for _ in range(3):  # a few power steps on MᵀM give (u, v) close to the top singular pair of M(w)
        u, _ = _normalise(np.matmul(M, v[..., None])[..., 0])
        v, f_old = _normalise(np.matmul(u[..., None, :], M)[..., 0, :])
    for _ in range(iters):
        uv = (u[..., :, None] * v[..., None, :]).reshape(N, S, p * q)
        w, _ = _normalise(np.matmul(uv, Tf))
        M = M_of(w)
        u, _ = _normalise(np.matmul(M, v[..., None])[..., 0])
        v, f = _normalise(np.matmul(u[..., None, :], M)[..., 0, :])
        if np.all(np.abs(f - f_old) <= tol * np.maximum(1.0, f)):
            f_old = f
            break
        f_old = f
    best = np.argmax(f_old, axis=1)
    vals = f_old[np.arange(N), best]
    wb = w[np.arange(N), best]
    if single:
        return np.asarray(vals[0]), wb[0]
    return vals, wb


def _frobenius_bound(T: np.ndarray) -> np.ndarray:
    """max over unit w of ‖Σ w_k T_k‖_F = √λ_max(G), G_kl = ⟨T_k, T_l⟩_F: an upper bound of :func:`tensor_norm`."""
    G = np.einsum("npqk,npql->nkl", T, T)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(G)[..., -1], 0.0))


# ---------------------------------------------------------------------------------- the domain
@dataclass(frozen=True)
class DomainSearch:
    """How the joint domain was searched for λ_h, λ_H and k_c.

    Attributes
    ----------
    gridded
        Names of the joints H depends on (gridded and refined).
    fixed
        Names of the joints H does not depend on, with the value they were held at (rad).
    lower, upper
        The box of the gridded joints (joint limits; ±π where a limit is infinite).
    points_per_axis
        Grid points per gridded joint (end points included).
    spacing
        Grid spacing h per gridded joint (rad).
    n_points
        Grid size.
    refinement
        The local refinement used.
    lipschitz_lambda
        L in |λ(q) − λ(q')| ≤ L‖q − q'‖ (= 2(k_c + err), rigorous given k_c).
    lipschitz_kc
        Per-axis slope bound of ‖C‖ used for k_c's grid error (largest neighbour slope × 2).
    """

    gridded: list[str]
    fixed: dict[str, float]
    lower: list[float]
    upper: list[float]
    points_per_axis: int
    spacing: list[float]
    n_points: int
    refinement: str
    lipschitz_lambda: float
    lipschitz_kc: list[float]
    kind: str = "joint box"

    def describe(self) -> str:
        if self.kind != "joint box":
            return self.refinement
        fixed = ", ".join(f"{k} = {v:g}" for k, v in self.fixed.items()) or "none"
        box = ", ".join(f"{n} in [{lo:.4g}, {hi:.4g}]" for n, lo, hi in zip(self.gridded, self.lower, self.upper))
        return (f"grid {'x'.join([str(self.points_per_axis)] * len(self.gridded))} = {self.n_points} points over "
                f"{box} (h = {', '.join(f'{h:.3g}' for h in self.spacing)} rad); H independent of {fixed}; "
                f"{self.refinement}")


@dataclass(frozen=True)
class Extremum:
    """An extremum over the joint domain: the value found, where, and a bound on the search error.

    The true extremum lies between ``value`` and ``value ± error_bound`` (on the side the search
    can miss: below for a minimum, above for a maximum).
    """

    value: float
    q: list[float]
    grid_value: float
    error_bound: float
    kind: str  # "min" or "max"

    @property
    def conservative(self) -> float:
        """The end of the search interval that is safe to use in a sufficient condition."""
        return self.value - self.error_bound if self.kind == "min" else self.value + self.error_bound


@dataclass(frozen=True)
class RobotBounds:
    """Robot-only quantities over the joint domain: λ_h, λ_H (Property 2.1), k_c (Property 2.4), λ_d (49)."""

    lambda_h: Extremum
    lambda_H: Extremum
    k_c: Extremum
    k_c_frobenius: float
    lambda_d: float
    search: DomainSearch

    @property
    def certified(self) -> bool:
        """True when the search certifies λ_h > 0 (its error bound is smaller than the value found).

        On 6–7 joint arms a joint-box grid is coarse and its bound can exceed λ_h itself; then the
        sufficient conditions cannot be certified from this search and only the practical checks stand.
        """
        return bool(self.lambda_h.conservative > 0 and math.isfinite(self.lambda_H.conservative)
                    and math.isfinite(self.k_c.conservative))

    @property
    def lambda_h_bound(self) -> float:
        """λ_h as used in (39), (44): the certified lower end, or the value found when not certified."""
        return self.lambda_h.conservative if self.lambda_h.conservative > 0 else self.lambda_h.value


def _box(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
    return lo.astype(float), hi.astype(float)


def _inertia_joints(robot: RobotModel, samples: int = 16, seed: int = 1) -> list[int]:
    """Indices of the joints H(q) depends on.

    The root joint of a serial chain never enters H; any other joint is dropped only when
    ∂H/∂q_k = C(q,e_k) + C(q,e_k)ᵀ vanishes at ``samples`` random configurations.
    """
    m = robot.model
    roots = [j - 1 for j in range(1, m.njoints) if m.parents[j] == 0]
    drop = set(roots) if len(roots) == 1 else set()
    lo, hi = _box(robot)
    rng = np.random.default_rng(seed)
    n = robot.n
    E = np.eye(n)
    worst = np.zeros(n)
    scale = 0.0
    for _ in range(samples):
        q = lo + (hi - lo) * rng.random(n)
        scale = max(scale, float(np.abs(robot.inertia(q)).max()))
        for k in range(n):
            Ck = robot.coriolis(q, E[k])
            worst[k] = max(worst[k], float(np.abs(Ck + Ck.T).max()))
    for k in range(n):
        if worst[k] <= 1e-12 * max(scale, 1.0):
            drop.add(k)
    return [k for k in range(n) if k not in drop]


def _coriolis_tensor(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """T[i, j, k] = C(q, e_k)[i, j] (C is linear in its second argument)."""
    E = np.eye(robot.n)
    return np.stack([robot.coriolis(q, E[k]) for k in range(robot.n)], axis=-1)


_BOUNDS_CACHE: dict[str, RobotBounds] = {}


class _JointSlice:
    """Evaluate H's eigenvalues and k_c on a slice of joint space: ``base`` with the ``free`` joints set."""

    def __init__(self, robot: RobotModel, base: np.ndarray, free: Sequence[int]):
        self.robot, self.base, self.free = robot, np.asarray(base, float), list(free)

    def to_q(self, xf: np.ndarray) -> np.ndarray:
        q = self.base.copy()
        q[self.free] = xf
        return q

    def eigs_at(self, X: np.ndarray) -> np.ndarray:
        return np.linalg.eigvalsh(np.stack([self.robot.inertia(self.to_q(x)) for x in X]))

    def kc_many(self, X: np.ndarray) -> np.ndarray:
        return tensor_norm(np.stack([_coriolis_tensor(self.robot, self.to_q(x)) for x in X]))[0]


def _offsets(d: int, m: int) -> np.ndarray:
    """Centres of the m^d sub-cells of the unit cell [-1, 1]^d, in units of the parent half-width."""
    g = (2.0 * np.arange(m) - (m - 1)) / m
    return np.stack(np.meshgrid(*([g] * d), indexing="ij"), axis=-1).reshape(-1, d)


def _branch_and_bound(centers: np.ndarray, vals: np.ndarray, lip: np.ndarray, hw: np.ndarray, best: float,
                      evaluate: Any, largest: bool, levels: int, m: int, max_points: int) -> tuple[float, np.ndarray | None, float, int]:
    """Certified bound on an extremum over a box tiled by cells.

    Each cell (centre c, half-widths hw) satisfies |f(q) − f(c)| ≤ lip·‖hw‖ for q in it. Cells
    that could still beat ``best`` are split into m^d sub-cells (inheriting their Lipschitz
    constant), ``levels`` times or until ``max_points`` evaluations.

    Returns
    -------
    best, argbest, bound, evaluations
        The best value found (≥ or ≤ the input ``best``), its point if a sub-cell centre improved
        it, the certified bound on the true extremum (≤ best for a min, ≥ best for a max), and the
        number of evaluations spent.
    """
    sgn = -1.0 if largest else 1.0  # work on sgn*f, a minimum
    f = sgn * vals
    b = sgn * best
    arg = None
    settled = math.inf  # lower bound of sgn*f over the cells already set aside
    spent = 0
    d = centers.shape[1]
    offs = _offsets(d, m)
    for _ in range(levels + 1):
        low = f - lip * float(np.linalg.norm(hw))
        cand = low < b - 1e-15 * max(1.0, abs(b))
        if np.any(~cand):
            settled = min(settled, float(low[~cand].min()))
        if not np.any(cand) or _ == levels or spent + int(cand.sum()) * len(offs) > max_points:
            if np.any(cand):
                settled = min(settled, float(low[cand].min()))
            break
        centers, lip = centers[cand], lip[cand]
        hw = hw / m
        centers = (centers[:, None, :] + offs[None, :, :] * hw[None, None, :] * m).reshape(-1, d)
        lip = np.repeat(lip, len(offs))
        f = sgn * evaluate(centers)
        spent += len(centers)
        i = int(np.argmin(f))
        if f[i] < b:
            b, arg = float(f[i]), centers[i].copy()
    return sgn * b, arg, sgn * settled, spent


def robot_bounds(robot: RobotModel, *, budget: int = 2500, points_per_axis: int | None = None,
                 refine: int = 3, levels: int = 4, max_points: int = 20000, max_points_kc: int = 5000) -> RobotBounds:
    """λ_h, λ_H, k_c and λ_d of ``robot`` over its joint box (Properties 2.1, 2.4; eq. 49).

    The box of the joints H depends on is tiled by P^d cells (P = ⌊budget^(1/d)⌋, at least 5);
    H, its eigenvalues and ‖C(q, ·)‖ are evaluated at the cell centres, the best centres are
    refined by L-BFGS-B within the limits, and the cells that could still hold a better value
    are split 3^d-fold up to ``levels`` times (branch and bound). The bound on each extremum uses,
    per cell, |λ(q) − λ(c)| ≤ 2(k_c(c) + ε_c)‖q − c‖ (Weyl and Ḣ = C + Cᵀ, Property 2.4), and for
    k_c |k_c(q) − k_c(c)| ≤ ‖L‖‖q − c‖ with L the per-axis largest slope between neighbouring
    centres times 2 (an empirical Lipschitz constant); ε_c = Σ_k L_k hw_k.

    Parameters
    ----------
    robot
        The model (H with armature, Christoffel-form C).
    budget
        Cells of the first grid.
    points_per_axis
        Overrides P.
    refine
        Number of best centres each extremum is refined from (0: no local refinement).
    levels, max_points, max_points_kc
        Branch-and-bound depth and evaluation budget per eigenvalue extremum and for k_c.

    Returns
    -------
    RobotBounds
        Values, maximisers and search-error bounds (see the module docstring). Results are cached
        per model and settings.
    """
    import scipy.optimize  # here, not at import: the divergence message imports this module for the frozen checks

    key = json.dumps([robot.describe(), robot.lower.tolist(), robot.upper.tolist(), budget,
                      points_per_axis, refine, levels, max_points, max_points_kc], default=str)
    if key in _BOUNDS_CACHE:
        return _BOUNDS_CACHE[key]
    n = robot.n
    free = _inertia_joints(robot)
    lo, hi = _box(robot)
    q_fixed = np.clip(np.zeros(n), lo, hi)
    d = len(free)
    P = 1 if d == 0 else (points_per_axis or max(5, int(math.floor(budget ** (1.0 / d) + 1e-9))))
    h = np.array([(hi[k] - lo[k]) / P for k in free])
    hw = h / 2.0
    axes = [lo[k] + h[i] * (np.arange(P) + 0.5) for i, k in enumerate(free)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d) if d else np.zeros((1, 0))

    sl = _JointSlice(robot, q_fixed, free)
    to_q, eigs_at, kc_many = sl.to_q, sl.eigs_at, sl.kc_many

    Ts = np.stack([_coriolis_tensor(robot, to_q(x)) for x in mesh])
    eig = eigs_at(mesh)
    lmin, lmax = eig[:, 0], eig[:, -1]
    kc_grid, _ = tensor_norm(Ts)
    kc_frob = float(_frobenius_bound(Ts).max())
    bnds = [(lo[k], hi[k]) for k in free]

    def best_indices(vals: np.ndarray, largest: bool) -> list[int]:
        order = np.argsort(-vals if largest else vals)
        return [int(i) for i in order[:max(0, refine)]]

    # ---- k_c: grid, refinement, branch and bound with the neighbour-slope Lipschitz constant
    L_kc = []
    g = kc_grid.reshape((P,) * d)
    for i in range(d):
        slope = np.abs(np.diff(g, axis=i)) / h[i] if P > 1 else np.zeros(1)
        L_kc.append(2.0 * float(slope.max()) if slope.size else 0.0)
    L_kc_arr = np.array(L_kc)
    eps_kc = float(L_kc_arr @ hw) if d else 0.0

    def kc_at(xf: np.ndarray) -> float:
        return float(tensor_norm(_coriolis_tensor(robot, to_q(xf)))[0])

    i0 = int(np.argmax(kc_grid))
    kc_best, kc_q = float(kc_grid[i0]), to_q(mesh[i0])
    evals = len(mesh)
    if d:
        for i in best_indices(kc_grid, True):
            res = scipy.optimize.minimize(lambda x: -kc_at(x), mesh[i], method="L-BFGS-B", bounds=bnds,
                                          options={"eps": 1e-7, "maxiter": 100})
            if -float(res.fun) > kc_best:
                kc_best, kc_q = -float(res.fun), to_q(res.x)
        kc_best, arg, kc_upper, spent = _branch_and_bound(
            mesh, kc_grid, np.full(len(mesh), float(np.linalg.norm(L_kc_arr))), hw, kc_best, kc_many, True,
            levels, 3, max_points_kc)
        evals += spent
        if arg is not None:
            kc_q = to_q(arg)
    else:
        kc_upper = kc_best
    k_c = Extremum(kc_best, kc_q.tolist(), float(kc_grid.max()), max(0.0, kc_upper - kc_best), "max")

    # ---- λ_h, λ_H: analytic gradient ∂λ/∂q_k = vᵀ(C_k + C_kᵀ)v = 2 vᵀ C(q, e_k) v
    L_cell = 2.0 * (kc_grid + float(np.linalg.norm(L_kc_arr)) * float(np.linalg.norm(hw)))

    def eig_fun(xf: np.ndarray, which: int, sign: float) -> tuple[float, np.ndarray]:
        q = to_q(xf)
        w, V = np.linalg.eigh(robot.inertia(q))
        v = V[:, which]
        T = _coriolis_tensor(robot, q)
        grad = np.array([2.0 * v @ T[:, :, k] @ v for k in free])
        return sign * float(w[which]), sign * grad

    def extremum(vals: np.ndarray, which: int, largest: bool) -> tuple[Extremum, int]:
        i0 = int(np.argmax(vals) if largest else np.argmin(vals))
        best, bq = float(vals[i0]), to_q(mesh[i0])
        if not d:
            return Extremum(best, bq.tolist(), best, 0.0, "max" if largest else "min"), 0
        sign = -1.0 if largest else 1.0
        for i in best_indices(vals, largest):
            res = scipy.optimize.minimize(eig_fun, mesh[i], args=(which, sign), jac=True, method="L-BFGS-B",
                                          bounds=bnds, options={"maxiter": 200})
            val = sign * float(res.fun)
            if (val > best) if largest else (val < best):
                best, bq = val, to_q(res.x)
        best, arg, bound, spent = _branch_and_bound(mesh, vals, L_cell, hw, best,
                                                    lambda X: eigs_at(X)[:, which], largest, levels, 3, max_points)
        if arg is not None:
            bq = to_q(arg)
        return Extremum(best, bq.tolist(), float(vals[i0]), abs(bound - best), "max" if largest else "min"), spent

    lam_h, s1 = extremum(lmin, 0, False)
    lam_H, s2 = extremum(lmax, -1, True)
    evals += s1 + s2
    names = robot.joint_names
    search = DomainSearch(
        gridded=[names[k] for k in free],
        fixed={names[k]: float(q_fixed[k]) for k in range(n) if k not in free},
        lower=[float(lo[k]) for k in free], upper=[float(hi[k]) for k in free],
        points_per_axis=P, spacing=h.tolist(), n_points=int(len(mesh)),
        refinement=f"L-BFGS-B within the limits from the {refine} best cell centres of each extremum (analytic "
                   f"gradient 2vᵀC(q,e_k)v for the eigenvalues), then branch and bound: cells that could still hold "
                   f"a better value split 3^{d}-fold up to {levels} times ({evals} evaluations in all)",
        lipschitz_lambda=float(L_cell.max()) if L_cell.size else 0.0, lipschitz_kc=L_kc,
    )
    out = RobotBounds(lambda_h=lam_h, lambda_H=lam_H, k_c=k_c, k_c_frobenius=kc_frob,
                      lambda_d=float(np.max(robot.damping)), search=search)
    _BOUNDS_CACHE[key] = out
    return out


# ---------------------------------------------------------------------------------- the visited region
def visited_bounds(robot: RobotModel, poses: Sequence[np.ndarray], radius: float, box: RobotBounds, *,
                   levels: int = 4, max_points: int = 20000, max_points_kc: int = 3000) -> RobotBounds:
    """λ_h, λ_H and k_c over the joints a run visits: the cubes of half-width ``radius`` about the poses.

    The region of Theorem 3.1 keeps ‖q − q_d(t)‖ ≤ q̃_max (:data:`ASSUMPTIONS`), so with ``radius`` ≥
    q̃_max plus half the largest step between consecutive sampled poses, every visited q lies in
    one of the cubes |q_i − q_d,i(t_k)| ≤ radius (over the joints H depends on; clipped to the joint
    box). Each cube is a cell of the branch and bound of :func:`robot_bounds`, with the same
    per-cell bounds: |λ(q) − λ(c)| ≤ 2(k_c(c) + ε)‖q − c‖ for the eigenvalues and, for k_c, the
    largest slope of k_c from each cube centre to the centres of its faces, ×2 (empirical, the
    joint-box search's rule on a local grid).

    Returns
    -------
    RobotBounds
        Over the visited region; ``search`` describes it (gridded = the joints H depends on,
        ``points_per_axis`` = 1 cell per pose, ``spacing`` = 2·radius).
    """
    n = robot.n
    names = robot.joint_names
    free = [names.index(j) for j in box.search.gridded]
    lo, hi = _box(robot)
    P = np.array([np.asarray(q, float) for q in poses])
    d = len(free)
    if d == 0:
        return box
    # cube centres clipped so that every cube stays inside the joint box where it can
    lo_f, hi_f = lo[free], hi[free]
    hw_full = np.minimum(float(radius), 0.5 * (hi_f - lo_f))
    C = np.clip(P[:, free], lo_f + hw_full, hi_f - hw_full)
    base = P[0].copy()

    sl = _JointSlice(robot, base, free)
    to_q, eigs_at, kc_many = sl.to_q, sl.eigs_at, sl.kc_many

    kc_c = kc_many(C)
    # k_c's slope constant, the joint-box rule on a local grid: twice the largest slope between each
    # cube centre and the points ±radius along each joint (empirical, like the joint box's)
    E = np.eye(d) * hw_full[None, :]
    pts = np.concatenate([C[:, None, :] - E[None], C[:, None, :] + E[None]], axis=1).reshape(-1, d)
    kc_pts = kc_many(pts).reshape(len(C), 2, d)
    L_kc = 2.0 * (np.abs(kc_pts - kc_c[:, None, None]) / np.where(hw_full > 0, hw_full, 1.0)[None, None, :]).max(axis=(0, 1))
    L_kc_norm = float(np.linalg.norm(L_kc))
    kc_frob = float(_frobenius_bound(np.stack([_coriolis_tensor(robot, to_q(x)) for x in C])).max())
    i0 = int(np.argmax(kc_c))
    kc_best, arg, kc_upper, spent = _branch_and_bound(C, kc_c, np.full(len(C), L_kc_norm), hw_full, float(kc_c[i0]),
                                                      kc_many, True, levels, 3, max_points_kc)
    evals = len(C) + spent
    k_c = Extremum(kc_best, to_q(arg if arg is not None else C[i0]).tolist(), float(kc_c[i0]),
                   max(0.0, kc_upper - kc_best), "max")
    eig = eigs_at(C)
    L_cell = 2.0 * (kc_c + L_kc_norm * float(np.linalg.norm(hw_full)))
    ext = []
    for which, largest in ((0, False), (-1, True)):
        vals = eig[:, which]
        i0 = int(np.argmax(vals) if largest else np.argmin(vals))
        best, arg, bound, spent = _branch_and_bound(C, vals, L_cell, hw_full, float(vals[i0]),
                                                    lambda X, w=which: eigs_at(X)[:, w], largest, levels, 3, max_points)
        evals += spent
        ext.append(Extremum(best, to_q(arg if arg is not None else C[i0]).tolist(), float(vals[i0]), abs(bound - best),
                            "max" if largest else "min"))
    search = DomainSearch(
        gridded=list(box.search.gridded), fixed={}, lower=(C.min(axis=0) - hw_full).tolist(),
        upper=(C.max(axis=0) + hw_full).tolist(), points_per_axis=1, spacing=(2.0 * hw_full).tolist(),
        n_points=int(len(C)),
        refinement=f"visited region: {len(C)} cubes of half-width {float(radius):.3g} rad about the reference poses "
                   f"(joints {', '.join(box.search.gridded)}), branch and bound splitting 3^{d}-fold up to {levels} "
                   f"times ({evals} evaluations); k_c slope constant: twice the largest slope to the cube faces' centres",
        lipschitz_lambda=float(L_cell.max()), lipschitz_kc=L_kc.tolist(), kind="visited region")
    return RobotBounds(lambda_h=ext[0], lambda_H=ext[1], k_c=k_c, k_c_frobenius=kc_frob, lambda_d=box.lambda_d,
                       search=search)


# ---------------------------------------------------------------------------------- reference
@dataclass(frozen=True)
class ReferenceStats:
    """Quantities along the reference q_d(t), sampled at ``times``.

    Attributes
    ----------
    times
        Sample instants (s).
    lambda_min_H
        λ_min(H(q_d)) per sample (kg·m²).
    h_normal
        Joint-space inertia in the constrained direction, 1/λ_max(Nᵀ H⁻¹ N) with N an orthonormal
        basis of range(J_φᵀ) (= J_φJ_φᵀ/(J_φH⁻¹J_φᵀ) for m = 1) (kg·m²).
    m_eff
        Effective mass at the contact point along the normal, λ_min((J_φH⁻¹J_φᵀ)⁻¹) (kg).
    qdot_d_norm
        ‖q̇_d‖ per sample (rad/s).
    jpinv_norm
        ‖J⁺‖ = 1/σ_min(J_φ) per sample (1/m).
    dQ_norm, dJpinv_norm
        max over unit w of ‖Q̇[w]‖ and ‖J̇⁺[w]‖ per sample.
    H, J
        H(q_d) and J_φ(q_d) per sample (for the frozen-pose linearisation).
    """

    times: list[float]
    poses: list[list[float]]
    lambda_min_H: list[float]
    h_normal: list[float]
    m_eff: list[float]
    qdot_d_norm: list[float]
    jpinv_norm: list[float]
    dQ_norm: list[float]
    dJpinv_norm: list[float]
    H: list[list[list[float]]]
    J: list[list[list[float]]]
    D: list[float]


def _constraint_derivative_tensors(con: Constraint, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    E = np.eye(con.n)
    dQ = np.stack([con.projector_dot(q, E[k]) for k in range(con.n)], axis=-1)
    dJp = np.stack([con.pinv_dot(q, E[k]) for k in range(con.n)], axis=-1)
    return dQ, dJp


def normal_inertia(H: np.ndarray, J: np.ndarray) -> tuple[float, float]:
    """(h_n, m_eff): joint-space inertia along range(J_φᵀ) (kg·m²) and effective contact mass (kg).

    h_n = 1/λ_max(Nᵀ H⁻¹ N), N an orthonormal basis of range(J_φᵀ); m_eff = 1/λ_max(J_φ H⁻¹ J_φᵀ).
    """
    Hi = np.linalg.inv(H)
    N = scipy.linalg.orth(J.T)
    h_n = 1.0 / float(np.linalg.eigvalsh(N.T @ Hi @ N)[-1])
    m_eff = 1.0 / float(np.linalg.eigvalsh(J @ Hi @ J.T)[-1])
    return h_n, m_eff


def _reference_stats(robot: RobotModel, con: Constraint, jref: JointReference, times: np.ndarray) -> ReferenceStats:
    out: dict[str, list] = {k: [] for k in ("poses", "lmin", "hn", "meff", "qd", "jp", "H", "J")}
    dQs, dJps = [], []
    for t in times:
        q, qd, _ = jref(float(t))
        H = robot.inertia(q)
        J = con.jacobian(q)
        h_n, m_eff = normal_inertia(H, J)
        dQ, dJp = _constraint_derivative_tensors(con, q)
        dQs.append(dQ)
        dJps.append(dJp)
        out["poses"].append(q.tolist())
        out["H"].append(H.tolist())
        out["J"].append(J.tolist())
        out["lmin"].append(float(np.linalg.eigvalsh(H)[0]))
        out["hn"].append(h_n)
        out["meff"].append(m_eff)
        out["qd"].append(float(np.linalg.norm(qd)))
        out["jp"].append(1.0 / float(np.linalg.svd(J, compute_uv=False)[-1]))
    dq = tensor_norm(np.stack(dQs))[0]
    djp = tensor_norm(np.stack(dJps))[0]
    return ReferenceStats(times=[float(t) for t in times], poses=out["poses"], lambda_min_H=out["lmin"],
                          h_normal=out["hn"], m_eff=out["meff"], qdot_d_norm=out["qd"], jpinv_norm=out["jp"],
                          dQ_norm=[float(x) for x in dq], dJpinv_norm=[float(x) for x in djp],
                          H=out["H"], J=out["J"], D=robot.damping.tolist())


# ---------------------------------------------------------------------------------- frozen linearisation
def _frozen_matrix(H: np.ndarray, J: np.ndarray, D: np.ndarray, K_R: np.ndarray, k_d: float, k_f: float,
                   xi: np.ndarray, beta: float) -> np.ndarray:
    """The linearisation of (11), (24), (30) at a frozen pose with zero velocities, restricted to the
    invariant subspace J_φ s + ξΔF = 0 (rigid surface, Δp = 0).

    H ṡ = −K_DR s + K_R r + βHJ⁺J_φ r + J_φᵀ(Δλ + k_fΔF),  H ṙ = −(k_d H − K_R) r − K_DR s,  ΔḞ = Δλ,
    with Δλ from J_φ ṡ = −ξΔλ. The C terms and the Q̇, J̇⁺ parts of e(r) (21) vanish with the
    velocities; Λ does not enter.
    """
    n, m = H.shape[0], J.shape[0]
    Hi = np.linalg.inv(H)
    KR = np.diag(K_R)
    KDR = KR + D
    Xi = np.diag(xi)
    Jp = J.T @ np.linalg.inv(J @ J.T)
    G = Xi + J @ Hi @ J.T
    Gi = np.linalg.inv(G)
    Ls = Gi @ (J @ Hi @ KDR)
    Lr = -Gi @ (J @ Hi @ KR + beta * J)
    LF = -Gi @ (J @ Hi @ J.T) * k_f
    As = -Hi @ KDR + Hi @ J.T @ Ls
    Ar = Hi @ KR + Hi @ J.T @ Lr + beta * Jp @ J
    AF = Hi @ J.T @ (LF + k_f * np.eye(m))
    A = np.block([[As, Ar, AF], [-Hi @ KDR, -(k_d * np.eye(n) - Hi @ KR), np.zeros((n, m))], [Ls, Lr, LF]])
    N = scipy.linalg.null_space(np.hstack([J, np.zeros((m, n)), Xi]))
    return N.T @ A @ N


def frozen_abscissa(H: np.ndarray, J: np.ndarray, D: np.ndarray, K_R: np.ndarray | float, k_d: float,
                    k_f: float, xi: np.ndarray | float, beta: float) -> float:
    """Largest real part of the eigenvalues of the frozen-pose linearisation (1/s); < 0: locally stable.

    See :func:`_frozen_matrix`. A continuous-time, zero-velocity check; the sample time is judged
    separately (:func:`observer_step_ratio`).
    """
    n, m = H.shape[0], J.shape[0]
    K = np.broadcast_to(np.asarray(K_R, float), (n,))
    x = np.broadcast_to(np.asarray(xi, float), (m,))
    return float(np.max(np.linalg.eigvals(_frozen_matrix(H, J, D, K, k_d, k_f, x, beta)).real))


def frozen_kd_threshold(Hs: Sequence[np.ndarray], Js: Sequence[np.ndarray], D: np.ndarray, K_R: np.ndarray | float,
                        k_f: float, xi: np.ndarray | float, beta: float, k_max: float = 1e5,
                        rel_tol: float = 1e-4) -> float:
    """Smallest k_d for which the frozen linearisation is stable at every given pose (bisection).

    Returns ``inf`` when even ``k_max`` is not enough.
    """
    def stable(kd: float) -> bool:
        return all(frozen_abscissa(H, J, D, K_R, kd, k_f, xi, beta) < 0 for H, J in zip(Hs, Js))

    lo, hi = 0.0, 1.0
    while not stable(hi):
        lo, hi = hi, hi * 2.0
        if hi > k_max:
            return math.inf
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if stable(mid):
            hi = mid
        else:
            lo = mid
    return hi


def observer_step_ratio(T: float, k_d: float, Lambda: np.ndarray | float) -> float:
    """T·(k_d + λ_max(Λ)): the explicit-Euler figure of the observer (25)–(26).

    q̂ is advanced by q̂ ← q̂ + T(v_o + (Λ + k_d I)z): with v_o and q frozen over a sample that is
    z ← (1 − T(Λ + k_d))z per joint, stable iff T(k_d + λ_max(Λ)) < 2 (:data:`EULER_BOUND`) and
    free of sign-alternating (period-2T) error iff < 1 (:data:`EULER_WARN`). The coupling with
    the plant lowers the real limit: on the A465 the loop diverged from T(k_d + λ_max(Λ)) ≈ 1.6–1.85
    (Λ = 5…100 I, K_R = 20 I, T = 7 ms), so 1 is the level to stay below.
    """
    return float(T) * (float(k_d) + float(np.max(Lambda)))


def velocity_step_ratio(T: float, Hs: Sequence[np.ndarray], K_R: np.ndarray | float, D: np.ndarray) -> float:
    """T·max_q λ_max(H(q)⁻¹(K_R + D)) over the poses ``Hs``: the sample-time figure of the velocity loop.

    The law (22) feeds back −K_R(q̇_o − q̇_r) and cancels D q̇ with D q̇_r, so the closed loop (24)
    has H ṡ = −(K_R + D)s + …; with the torque held over T that is s ← (1 − T H⁻¹K_DR)s, stable
    iff T λ_max(H⁻¹K_DR) < 2 (generalised eigenvalues of (K_DR, H)). On the A465 (k_d above the
    frozen threshold, T = 7 ms) the loop converged at 1.82 and diverged at 2.09.
    """
    n = np.asarray(Hs[0]).shape[0]
    KDR = np.diag(np.broadcast_to(np.asarray(K_R, float), (n,))) + np.asarray(D)
    return float(T) * max(float(scipy.linalg.eigh(KDR, np.asarray(H), eigvals_only=True)[-1]) for H in Hs)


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
        (:func:`forcectl.gain_advice.suggest_practical`): the stiffest K_R = kI up to the scenario's
        with T λ_max(H⁻¹(K_R + D)) ≤ 1, and k_d ≥ (1 + margin)·max(K_R/min λ_min(H(q_d)), frozen
        threshold) with T(k_d + λ_max(Λ)) ≤ 1 (nan when no such pair exists: see ``practical_note``).
    practical_checks
        The practical checks of that pair (:class:`forcectl.gain_advice.PracticalCheck`).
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
    from .gain_advice import suggest_practical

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


# ---------------------------------------------------------------------------------- printing
def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"


def _vec(v: Sequence[float]) -> str:
    v = list(v)
    if len(v) > 1 and all(abs(x - v[0]) < 1e-15 for x in v):
        return f"{v[0]:g} I"
    if len(v) == 1:
        return f"{v[0]:g}"
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def format_report(rep: GainReport) -> str:
    """The plain-text table of ``forcectl gains check``: every quantity and every condition."""
    rb, reg, lim, ref, g = rep.robot, rep.region, rep.limit, rep.reference, rep.gains
    used = rep.bounds
    L: list[str] = [f"Theorem 3.1 check: scenario {rep.scenario}",
                    f"gains: Lambda = {_vec(g['Lambda'])}, K_R = {_vec(g['K_R'])}, k_d = {g['k_d']:g}, "
                    f"k_f = {g['k_f']:g}, xi = {_vec(g['xi'])}, beta = {g['beta']:g}, T = {g['T']:g} s", "",
                    "joint domain (Properties 2.1, 2.4; eq. 49)", "  " + rb.search.describe()]
    for name, e, unit in (("lambda_h = min_q lambda_min(H)", rb.lambda_h, "kg m^2"),
                          ("lambda_H = max_q lambda_max(H)", rb.lambda_H, "kg m^2"),
                          ("k_c = max_q max_|x|=1 ||C(q,x)||", rb.k_c, "kg m^2")):
        side = "-" if e.kind == "min" else "+"
        L.append(f"  {name:36s} {_fmt(e.value):>10s} {unit:7s} search error {side}{_fmt(e.error_bound)} "
                 f"(grid {_fmt(e.grid_value)}, at q = {_vec(e.q)})")
    L.append(f"  {'k_c upper bound (Frobenius)':36s} {_fmt(rb.k_c_frobenius):>10s} kg m^2")
    L.append(f"  {'lambda_d = lambda_max(D) (49)':36s} {_fmt(rb.lambda_d):>10s} N m s/rad")
    if not rb.certified:
        L.append("  NOT CERTIFIED: the search error of lambda_h exceeds lambda_h (a coarse grid over many joints)")
    vb = rep.visited
    if vb is not None:
        state = ("used by (43)-(44)" if rep.visited_used else
                 "NOT CERTIFIED (search error >= lambda_h, or its q~ bound leaves the cubes): not used")
        L += ["", f"visited region ({state}): {vb.search.describe()}"]
        for name, e, unit in (("lambda_h", vb.lambda_h, "kg m^2"), ("lambda_H", vb.lambda_H, "kg m^2"),
                              ("k_c", vb.k_c, "kg m^2")):
            side = "-" if e.kind == "min" else "+"
            L.append(f"  {name:36s} {_fmt(e.value):>10s} {unit:7s} search error {side}{_fmt(e.error_bound)}")
    elif math.isfinite(rep.visited_radius):
        L.append(f"  visited region: q~_max + half a pose step = {_fmt(rep.visited_radius)} rad, as large as the "
                 f"joint box: the joint box is the visited region")
    if not rep.visited_used:
        L.append("  (43)-(44) use the joint-box bounds" + ("" if rb.certified else " as estimates (not certified)"))
    L += ["", f"reference: {len(ref.times)} poses over t in [{ref.times[0]:g}, {ref.times[-1]:g}] s"]
    for name, vals, unit in (("lambda_min(H(q_d))", ref.lambda_min_H, "kg m^2"),
                             ("h_n, inertia along J_phi^T", ref.h_normal, "kg m^2"),
                             ("m_eff = 1/(J_phi H^-1 J_phi^T)", ref.m_eff, "kg"),
                             ("||qdot_d||", ref.qdot_d_norm, "rad/s"),
                             ("||J+||", ref.jpinv_norm, "1/m"),
                             ("max_|w|=1 ||Q'[w]||", ref.dQ_norm, "1/rad"),
                             ("max_|w|=1 ||J+'[w]||", ref.dJpinv_norm, "1/(m rad)")):
        L.append(f"  {name:36s} min {_fmt(min(vals)):>10s}   max {_fmt(max(vals)):>10s}  {unit}")
    L += ["", f"region (33)-(41): a = {_fmt(reg.a)} (||x(0)|| = {_fmt(reg.x0_norm)}), lambda_1 = {_fmt(reg.lambda_1)}, "
              f"lambda_2 = {_fmt(reg.lambda_2)}, x_max = sqrt(lambda_2/lambda_1) a = {_fmt(reg.x_max)}",
          f"  {'bound':44s} {'a':>10s} {'a -> 0':>10s}"]
    rows = [("z_max", "z_max", "rad"), ("q~_max", "q_tilde_max", "rad"), ("max_t ||qdot_d||", "qdot_d_max", "rad/s"),
            ("a_max >= ||qdot_d - Lambda(q^ - q_d)||", "a_max", "rad/s"), ("b_max = xi_max x_max", "b_max", "N s"),
            ("qdot_r_max >= ||qdot_r||", "qdot_r_max", "rad/s"),
            ("mu1 (45)", "mu1", ""), ("mu2 (46)", "mu2", ""), ("mu3 (47)", "mu3", ""),
            ("M_e (35)-(36)", "M_e", "1/s"), ("mu4 = M_e lambda_H (48)", "mu4", ""),
            ("alpha = mu2 + (lambda_d + mu3 + mu4)^2/4", "alpha", "")]
    for name, attr, unit in rows:
        L.append(f"  {name:44s} {_fmt(getattr(reg, attr)):>10s} {_fmt(getattr(lim, attr)):>10s} {unit}")
    L += ["", f"  {'condition':22s} {'lhs':>11s} {'rhs':>11s} {'margin':>11s}  verdict      inequality"]
    for c in rep.conditions:
        tag = ("holds" if c.holds else "FAILS") + (" *" if c.required else "")
        L.append(f"  {c.key:22s} {_fmt(c.lhs):>11s} {_fmt(c.rhs):>11s} {_fmt(c.margin):>11s}  {tag:11s}  {c.label}")
    L.append("  (* = required by Theorem 3.1; margin > 0 holds, < 0 fails)")
    c = used.lambda_d + lim.mu3 + lim.mu4
    kmax = float(np.max(g["K_R"]))
    L += ["", f"even as a -> 0, (43) needs lambda_min(K_R) > {_fmt(lim.mu1 + 1)} and (44) needs k_d > "
              f"{_fmt((kmax + lim.alpha) / used.lambda_h_bound)} for this K_R (alpha -> {_fmt(lim.alpha)}, "
              f"c = lambda_d + mu3 + mu4 -> {_fmt(c)}, of which beta lambda_H = {_fmt(g['beta'] * used.lambda_H.conservative)})",
          f"largest radius a for which (43)-(44) hold with these gains: "
          + (_fmt(rep.certified_radius) if rep.certified_radius > 0 else "none"),
          f"frozen linearisation stable at every reference pose for k_d > {_fmt(rep.frozen_kd)} (this K_R)", "",
          f"Theorem 3.1, (43)-(44): {'hold' if rep.theorem_holds else 'FAIL'}; practical (reference poses, frozen "
          f"linearisation, both sample-time figures): {'hold' if rep.practical_holds else 'FAIL'}"]
    extra = [a for a in rep.assumptions if a not in ASSUMPTIONS]
    if extra:
        L += ["", "notes:"] + [f"  - {a}" for a in extra]
    L += ["", "bounds used:"] + [f"  - {a}" for a in ASSUMPTIONS]
    return "\n".join(L)


def format_suggestion(sug: GainSuggestion) -> str:
    """The ``--suggest`` block."""
    L = [f"suggested gains for a = {_fmt(sug.radius)} (margin {100 * sug.margin:g} % on each lower bound)",
         f"  (43)-(44):                  K_R = {_fmt(sug.K_R)} I, k_d = {_fmt(sug.k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.step_ratio)}",
         f"  proof bound, best split:    K_R = {_fmt(sug.proof_K_R)} I, k_d = {_fmt(sug.proof_k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.proof_step_ratio)}",
         f"  practical (all checks):     K_R = {_fmt(sug.practical_K_R)} I, k_d = {_fmt(sug.practical_k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.practical_step_ratio)}",
         *(f"    {c.describe()}" for c in sug.practical_checks),
         f"  T lambda_max(H^-1 (K_R + D)) of the three: {', '.join(_fmt(v) for v in sug.velocity_step_ratios)}",
         "  sample-time bounds used: explicit-Euler observer update T(k_d + lambda_max(Lambda)) < 2 (warning above 1); "
         "zero-order-hold velocity loop T lambda_max(H^-1 (K_R + D)) < 2"]
    L += [f"warning: {w}" for w in sug.warnings]
    return "\n".join(L)


def save_report(rep: GainReport, path: str | Path, suggestion: GainSuggestion | None = None) -> Path:
    """Write the report (and a suggestion) as JSON."""
    from .results import _jsonable

    d = rep.to_dict()
    if suggestion is not None:
        d["suggestion"] = asdict(suggestion)
    p = Path(path)
    p.write_text(json.dumps(_jsonable(d), indent=2))
    return p
