"""Property 2.1 and 2.4 as numbers: λ_h, λ_H and k_c over the joint box and the visited region (branch and bound)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Sequence
import numpy as np
from forcectl.model.robot import RobotModel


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

