"""The identification model: the joint-torque regressor with friction, and its base parameters.

The plant of the conventions, with the joint friction of forcectl's plants,

    H(q) q̈ + C(q, q̇) q̇ + g(q) + D q̇ + F_c tanh(q̇ / v_c) = τ + J_φᵀ(q) λ,

is linear in the standard parameter vector π (p = 13 n entries)::

    τ + J_φᵀλ = Y(q, q̇, q̈) π,   Y = [Y_rb | diag(q̈) | diag(q̇) | diag(tanh(q̇ / v_c))]

Y_rb (n × 10 n) is Pinocchio's ``computeJointTorqueRegressor`` (per body the ten parameters of
:mod:`forcectl.model.inertia`, about the joint frame's origin); the next columns carry the
armature J_m (reflected motor inertia, on the diagonal of H), the viscous coefficients D and the
Coulomb levels F_c of each joint. H includes the armature exactly as :class:`~forcectl.model.robot.RobotModel`
does.

Base parameters
---------------
Not every column of Y is independent: a body's parameters that no motion of the joints below it
can reveal give zero columns, others enter only in fixed combinations (Gautier & Khalil). The
identifiable combinations are found numerically (Gautier, "Numerical calculation of the base
inertial parameters of robots", J. Robotic Systems 1991): W, Y stacked at random (q, q̇, q̈),
is factored by QR with column pivoting, W P = Q R; its rank r is the number of diagonal entries of
R above a relative tolerance, the first r pivoted columns are the *base columns* W₁ and the others
W₂ = W₁ K with K = R₁₁⁻¹ R₁₂. Then

    Y π = Y₁ β,   β = π₁ + K π₂            (the base parameters: each an identifiable combination)

for every (q, q̇, q̈). The factorisation uses random samples, not the data, so the base parameters
depend on the robot's structure only (the data decide how well they are conditioned).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.linalg

from forcectl.errors import ModelError
from forcectl.model.inertia import INERTIAL_NAMES, N_INERTIAL
from forcectl.model.robot import RobotModel

__all__ = ["N_FRICTION", "parameter_names", "parameter_vector", "regressor", "stacked_regressor", "BaseParameters",
           "base_parameters", "DEFAULT_COULOMB_VELOCITY"]

#: per joint: armature, viscous, Coulomb
N_FRICTION = 3
#: v_c (rad/s) of the Coulomb column tanh(q̇ / v_c): the plants' default regularisation
DEFAULT_COULOMB_VELOCITY = 1e-3


def parameter_names(robot: RobotModel) -> list[str]:
    """Names of π's entries: ``m_1, mcx_1, ... Izz_n, armature_1 ... coulomb_n`` (joints numbered from 1)."""
    n = robot.n
    names = [f"{k}_{i + 1}" for i in range(n) for k in INERTIAL_NAMES]
    for kind in ("armature", "viscous", "coulomb"):
        names += [f"{kind}_{i + 1}" for i in range(n)]
    return names


def parameter_vector(robot: RobotModel) -> np.ndarray:
    """π of a model: its bodies' inertial parameters, armature, viscous D and Coulomb F_c (13 n)."""
    m = robot.model
    _check(robot)
    inertial = np.concatenate([m.inertias[i].toDynamicParameters() for i in range(1, m.njoints)])
    return np.concatenate([inertial, np.array(m.armature, float), np.array(robot.damping, float),
                           np.array(robot.coulomb_friction, float)])


def _check(robot: RobotModel) -> None:
    m = robot.model
    if m.njoints - 1 != robot.n or m.nq != robot.n:
        raise ModelError(f"{robot.name}: identification needs one 1-DOF joint per body (nq = nv = n)")


def regressor(robot: RobotModel, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
              coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY, data: pin.Data | None = None) -> np.ndarray:
    """Y(q, q̇, q̈) (n × 13 n) with Y π = H q̈ + C q̇ + g + D q̇ + F_c tanh(q̇ / v_c)."""
    d = data if data is not None else robot.model.createData()
    Yrb = pin.computeJointTorqueRegressor(robot.model, d, q, qdot, qddot)
    return np.hstack([Yrb, np.diag(qddot), np.diag(qdot), np.diag(np.tanh(qdot / coulomb_velocity))])


def stacked_regressor(robot: RobotModel, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                      coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY) -> np.ndarray:
    """W (N n × 13 n): :func:`regressor` at N samples (rows of ``q``, ``qdot``, ``qddot``), stacked
    sample by sample (rows k n … k n + n − 1 are sample k)."""
    _check(robot)
    q, qdot, qddot = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qdot, qddot))
    N, n = q.shape
    if n != robot.n or qdot.shape != q.shape or qddot.shape != q.shape:
        raise ModelError(f"regressor: q, q̇, q̈ must be N × {robot.n} arrays of the same shape "
                         f"(got {q.shape}, {qdot.shape}, {qddot.shape})")
    if not coulomb_velocity > 0:
        raise ModelError(f"coulomb_velocity must be > 0 (got {coulomb_velocity})")
    d = robot.model.createData()
    p = (N_INERTIAL + N_FRICTION) * n
    W = np.empty((N * n, p))
    for k in range(N):
        W[k * n:(k + 1) * n] = regressor(robot, q[k], qdot[k], qddot[k], coulomb_velocity, d)
    return W


@dataclass(frozen=True)
class BaseParameters:
    """The identifiable combinations β = π₁ + K π₂ of a robot's standard parameters π.

    Attributes
    ----------
    independent
        Indices of π's base columns (π₁), in the order of β.
    dependent
        Indices of the other columns (π₂), including the structurally zero ones.
    K
        r × (p − r) matrix with W₂ = W₁ K.
    names
        π's names.
    """

    independent: np.ndarray
    dependent: np.ndarray
    K: np.ndarray
    names: tuple[str, ...]

    @property
    def r(self) -> int:
        """The number of base parameters."""
        return int(self.independent.size)

    @property
    def p(self) -> int:
        """The number of standard parameters."""
        return len(self.names)

    @property
    def matrix(self) -> np.ndarray:
        """B (r × p) with β = B π."""
        B = np.zeros((self.r, self.p))
        B[np.arange(self.r), self.independent] = 1.0
        B[:, self.dependent] = self.K
        return B

    def extended(self, name: str) -> "BaseParameters":
        """The base parameters of π with one more, independent entry ``name`` appended (a column of its own,
        e.g. the surface's friction coefficient)."""
        p = self.p
        K = np.vstack([self.K, np.zeros((1, self.K.shape[1]))])
        return BaseParameters(independent=np.append(self.independent, p), dependent=self.dependent, K=K,
                              names=self.names + (name,))

    def beta(self, pi: np.ndarray) -> np.ndarray:
        """β = π₁ + K π₂."""
        pi = np.asarray(pi, dtype=float)
        return pi[self.independent] + self.K @ pi[self.dependent]

    def columns(self, W: np.ndarray) -> np.ndarray:
        """W₁: the base columns of a stacked regressor (W π = W₁ β)."""
        return np.asarray(W)[:, self.independent]

    def combinations(self, tol: float = 1e-9) -> list[str]:
        """β's entries in words: ``"Izz_1 + armature_1"``, ``"mcx_2 + 0.45 m_3"``, ... (coefficients of K
        below ``tol`` relative left out)."""
        out = []
        scale = max(1.0, float(np.max(np.abs(self.K)))) if self.K.size else 1.0
        for i, j in enumerate(self.independent):
            terms = [self.names[j]]
            for c, k in zip(self.K[i], self.dependent):
                if abs(c) > tol * scale:
                    sign = "+" if c > 0 else "-"
                    a = abs(c)
                    terms.append(f"{sign} {self.names[k]}" if abs(a - 1.0) < 1e-12 else f"{sign} {a:.6g} {self.names[k]}")
            out.append(" ".join(terms))
        return out


def base_parameters(robot: RobotModel, samples: int = 40, seed: int = 0, tol: float = 1e-8,
                    coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY) -> BaseParameters:
    """The base parameters of ``robot`` (module docstring): QR with column pivoting of W at random states.

    Parameters
    ----------
    robot
        The model (its structure matters, not its parameter values).
    samples
        Random states (q uniform in the joint limits, or in [−π, π] where a joint has none; q̇, q̈
        standard normal).
    seed
        Seed of the random states.
    tol
        Rank tolerance relative to the largest diagonal entry of R.

    Raises
    ------
    ModelError
        For a robot that is not one 1-DOF joint per body.
    """
    _check(robot)
    rng = np.random.default_rng(seed)
    n = robot.n
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    q = rng.uniform(lo, hi, size=(samples, n))
    W = stacked_regressor(robot, q, rng.standard_normal((samples, n)), rng.standard_normal((samples, n)),
                          coulomb_velocity)
    # columns scaled to unit norm first: the rank decision should not depend on the units of π
    norms = np.linalg.norm(W, axis=0)
    nz = norms > 1e-12 * max(norms.max(), 1.0)
    Ws = np.where(nz, W / np.where(nz, norms, 1.0), 0.0)
    _, R, piv = scipy.linalg.qr(Ws, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    r = int(np.sum(diag > tol * diag[0]))
    ind, dep = piv[:r], piv[r:]
    # K of the unscaled columns: least squares W₁ K = W₂ (exact up to round-off)
    K = np.linalg.lstsq(W[:, ind], W[:, dep], rcond=None)[0]
    K[np.abs(K) < 1e-10 * max(1.0, float(np.abs(K).max()) if K.size else 1.0)] = 0.0
    order = np.argsort(ind)  # β in the order of π
    return BaseParameters(independent=ind[order], dependent=np.sort(dep), K=_reorder(K[order], dep),
                          names=tuple(parameter_names(robot)))


def _reorder(K: np.ndarray, dep: np.ndarray) -> np.ndarray:
    return K[:, np.argsort(dep)]
