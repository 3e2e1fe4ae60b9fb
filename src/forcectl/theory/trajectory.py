"""What the reference asks of the robot: speeds, normal inertia and constraint derivatives along it."""
from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import scipy.linalg
from forcectl.task.reference import JointReference
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.theory.bounds import tensor_norm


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

