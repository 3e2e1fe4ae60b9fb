"""Rigid-body inertial parameters and their pseudo-inertia matrix (physical consistency).

Pinocchio orders the ten inertial parameters of a body (``Inertia.toDynamicParameters``) as
π = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz), the inertia I taken about the
body frame's origin. The pseudo-inertia matrix

    J(π) = [[Σ, h], [hᵀ, m]],   Σ = ½ tr(I) 1 − I,   h = m c

is linear in π, and J ≻ 0 is exactly physical consistency: a positive mass whose distribution has
a positive-definite inertia obeying the triangle inequalities (Wensing, Kim & Slotine, "Linear
matrix inequalities for physically consistent inertial parameter identification", IEEE RA-L 2018).
Used by the adaptive controller's projection (:mod:`forcectl.control.adaptive`) and by the
identification (:mod:`forcectl.ident.fit`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["N_INERTIAL", "INERTIAL_NAMES", "pseudo_inertia", "from_pseudo_inertia", "pseudo_inertia_map"]

#: per body: m, h (3), I about the body frame's origin (6)
N_INERTIAL = 10
#: the names of the ten parameters, Pinocchio's order
INERTIAL_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
_IDX = {(0, 0): 4, (0, 1): 5, (1, 1): 6, (0, 2): 7, (1, 2): 8, (2, 2): 9}  # Pinocchio's order of I entries


def pseudo_inertia(theta: np.ndarray) -> np.ndarray:
    """J = [[Σ, h], [hᵀ, m]], Σ = ½tr(I)·1 − I, of inertial parameters (…, 10) in Pinocchio's order.

    Linear in θ; J ≻ 0 ⇔ the parameters are physically consistent (a positive mass distribution).
    Works on stacks (…, 10) → (…, 4, 4).
    """
    th = np.asarray(theta, dtype=float)
    I = np.empty(th.shape[:-1] + (3, 3))
    for (a, b), k in _IDX.items():
        I[..., a, b] = th[..., k]
        I[..., b, a] = th[..., k]
    tr = I[..., 0, 0] + I[..., 1, 1] + I[..., 2, 2]
    J = np.zeros(th.shape[:-1] + (4, 4))
    J[..., :3, :3] = 0.5 * tr[..., None, None] * np.eye(3) - I
    J[..., :3, 3] = th[..., 1:4]
    J[..., 3, :3] = th[..., 1:4]
    J[..., 3, 3] = th[..., 0]
    return J


def from_pseudo_inertia(J: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pseudo_inertia`: I = tr(Σ)·1 − Σ."""
    J = np.asarray(J, dtype=float)
    S = J[..., :3, :3]
    trS = S[..., 0, 0] + S[..., 1, 1] + S[..., 2, 2]
    I = trS[..., None, None] * np.eye(3) - S
    th = np.empty(J.shape[:-2] + (10,))
    th[..., 0] = J[..., 3, 3]
    th[..., 1:4] = J[..., :3, 3]
    for (a, b), k in _IDX.items():
        th[..., k] = I[..., a, b]
    return th


def pseudo_inertia_map() -> np.ndarray:
    """P (16 × 10) with vec(J(θ)) = Pθ."""
    return np.stack([pseudo_inertia(e).reshape(16) for e in np.eye(N_INERTIAL)], axis=1)
