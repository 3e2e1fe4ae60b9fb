"""The frozen-pose linearisation of (24), (30), and the two sample-time figures (the checks that decide in practice)."""
from __future__ import annotations

import math
from typing import Sequence
import numpy as np
import scipy.linalg


#: the conditions behind :attr:`GainReport.practical_holds`
PRACTICAL_KEYS = ("practical_reference", "frozen", "sample_time", "sample_time_velocity")


#: explicit-Euler stability bound of the observer's injection loop: T·(k_d + λ_max(Λ)) < 2
EULER_BOUND = 2.0


#: warning level, half the bound (the Euler pole 1 − T(k_d + λ_max(Λ)) becomes negative: oscillatory)
EULER_WARN = 1.0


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

