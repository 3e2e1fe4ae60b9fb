"""Identification of a robot's dynamic parameters from its logs: base parameters, consistency, report.

Data
----
From each run folder (``timeseries.csv`` and ``scenario.yaml``): the encoder readings ``q_meas``,
the applied torques ``tau`` and the force-sensor readings ``lambda_meas``; nothing else (no true
velocity, no true force). q̇ and q̈ come from the zero-phase filter of :mod:`forcectl.ident.filtering`;
the torques are centred on the samples (zero-order hold) and filtered alike. In contact the
surface of the run's scenario gives J_φ(q), and the measured force enters the model:

    y = τ + J_φᵀ(q) λ_meas = Y(q, q̇, q̈) π               (:mod:`forcectl.ident.regressor`)

(in free space λ_meas is the sensor's noise about zero). When a run is in contact (λ_meas above
``contact_threshold``) the surface's Coulomb friction, whose tangential force the normal force
sensor does not measure, enters as one more parameter, its coefficient μ, with the column

    c = λ_meas J_xᵀ t̂,   t̂ = v_t / √(‖v_t‖² + v_ε²),   v_t = (I − P_G) J_x q̇

(the plants' regularised friction f_t = −μλ t̂ on the robot, P_G the projection on the surface
normals, v_ε = ``contact_velocity``): y = Yπ + μ c. The first and last ``trim`` seconds are
dropped (the filter's edges), and every ``decimate``-th sample is kept: after a low-pass at f_c,
samples 1/(2 f_c) apart are close to independent, which the standard deviations below assume.
Joint j's equation at a sample where |q̇_j| < ``reversal_velocity`` is left out: there the Coulomb
friction switches within a millisecond, faster than the filter passes, and the filtered torque and
the regressor's tanh(q̇_j / v_c) disagree for the filter's settling time.

Estimates
---------
1. **Base parameters by weighted least squares.** β̂ = argmin ‖Σ^{-1/2}(y − W₁β)‖², W₁ the base
   columns, Σ = diag(σ_j²) the per-joint residual variances of an ordinary least-squares pass
   (σ_j² = ‖r_j‖²/(N − r/n)). Their covariance is (W₁ᵀΣ⁻¹W₁)⁻¹: the standard deviation of each
   base parameter is the square root of its diagonal (Gautier & Khalil). These are the
   identifiable combinations; on noise-free data they are the true ones to round-off.
2. **Physically consistent standard parameters.** π̂ minimises

       ½‖Σ^{-1/2}(y − Wπ)‖² + γ [ Σ_i d(J_i(π) ‖ J_i(π₀)) + Σ_k d(x_k ‖ x_k,0) ]

   with d(J ‖ J₀) = −log det(J₀⁻¹J) + tr(J₀⁻¹J) − 4 the LogDet (Bregman) divergence of each body's
   pseudo-inertia J_i (:mod:`forcectl.model.inertia`) from the prior model's, and d(x ‖ x₀) =
   x/x₀ − log(x/x₀) − 1 its one-dimensional form for each armature, viscous and Coulomb coefficient
   (Lee, Wensing & Park, "Geometric robot dynamic identification: a convex programming approach",
   IEEE T-RO 2020). The divergences are barriers: they are finite only for J_i ≻ 0 and x_k > 0, so
   every iterate is physically consistent — the constraint is part of the problem, nothing is
   clipped afterwards. The problem is convex; it is solved by Newton's method with a
   backtracking line search that stays inside the cone, for γ decreasing from 10⁻² to ``gamma``
   (relative to the mean diagonal of WᵀΣ⁻¹W). With a small γ the data fix the base parameters
   and the divergence only chooses, among the standard parameters that give them, those nearest
   the prior (the data cannot tell them apart).
3. **Report**: per joint the RMS of the residual y − Wπ̂ on the fit data and on a validation run
   not used for the fit, the condition number of W₁, and per base parameter its value (WLS and
   consistent), standard deviation and, when the true model is known (a simulation), the true
   value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pinocchio as pin

from forcectl.errors import IdentificationError, ModelError
from forcectl.ident.filtering import ZeroPhaseFilter, centre_held
from forcectl.ident.regressor import (DEFAULT_COULOMB_VELOCITY, BaseParameters, base_parameters, parameter_names,
                                      parameter_vector, stacked_regressor)
from forcectl.model.inertia import N_INERTIAL, pseudo_inertia, pseudo_inertia_map
from forcectl.model.robot import RobotModel
from forcectl.task.forces import tangent_direction

#: λ (N) above which a run counts as in contact (its contact-friction column is identified)
CONTACT_THRESHOLD = 1.0
#: the prior of the contact-friction coefficient μ (matters only when the consistency constraint is active)
CONTACT_PRIOR = 0.05

__all__ = ["RunData", "run_data", "load_run", "Identification", "identify", "consistent_fit", "nearest_consistent", "apply_parameters",
           "identified_parameters", "prediction", "nominal"]


@dataclass
class RunData:
    """Filtered, aligned samples of one run: y = τ + J_φᵀλ_meas and the motion, for identification."""

    name: str
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    y: np.ndarray
    T: float
    mask: np.ndarray | None = None
    contact: np.ndarray | None = None
    force: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.mask is None:
            self.mask = np.ones(self.q.shape, dtype=bool)

    def __len__(self) -> int:
        return int(self.t.size)

    def segment(self, keep: np.ndarray, name: str | None = None) -> "RunData":
        """The samples where ``keep`` (a boolean mask or indices) is true."""
        return RunData(name or self.name, self.t[keep], self.q[keep], self.qdot[keep], self.qddot[keep], self.y[keep],
                       self.T, self.mask[keep], None if self.contact is None else self.contact[keep],
                       None if self.force is None else self.force[keep])

    @property
    def in_contact(self) -> bool:
        """Whether the run pushes on its surface (its contact column matters)."""
        return self.contact is not None and bool(np.any(self.force > CONTACT_THRESHOLD))


def run_data(robot: RobotModel, t: np.ndarray, q_meas: np.ndarray, tau: np.ndarray, T: float, *,
             lambda_meas: np.ndarray | None = None, constraint: Any = None,
             filt: ZeroPhaseFilter = ZeroPhaseFilter(), trim: float = 1.0, decimate: int | None = None,
             reversal_velocity: float = 0.1, contact_velocity: float = 1e-3, name: str = "run") -> RunData:
    """The identification samples of one run (module docstring) from its logged arrays.

    Parameters
    ----------
    robot
        The model whose kinematics give J_φ.
    t, q_meas, tau
        Sample instants (s), encoder readings (N × n, rad), applied torques held over each sample (N × n).
    T
        The sample time (s).
    lambda_meas, constraint
        The force sensor's readings (N × m) and the run's constraint (J_φ); both or neither.
    filt
        The zero-phase filter.
    trim
        Seconds dropped at each end.
    decimate
        Keep every ``decimate``-th sample (default: the samples 1/(2 f_c) apart).
    reversal_velocity
        Joint j's equation is left out where |q̇_j| is below this (rad/s; 0: never).
    contact_velocity
        v_ε (m/s) of the contact-friction column's t̂ (the plants' ``friction_velocity``).

    Raises
    ------
    ModelError
        Mismatched shapes, non-finite readings, or too few samples left.
    """
    t = np.asarray(t, dtype=float)
    q_meas = np.asarray(q_meas, dtype=float)
    tau = np.asarray(tau, dtype=float)
    N = t.size
    if q_meas.shape != (N, robot.n) or tau.shape != (N, robot.n):
        raise ModelError(f"{name}: q_meas and tau must be {N} × {robot.n} (got {q_meas.shape}, {tau.shape})")
    for what, a in (("q_meas", q_meas), ("tau", tau)):
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            raise ModelError(f"{name}: {what} is not finite at t = {t[np.argmax(bad)]:.4f} s")
    qf, qd, qdd = filt.derivatives(q_meas, T)
    y = centre_held(tau)
    if lambda_meas is not None and constraint is not None:
        lam = np.asarray(lambda_meas, dtype=float).reshape(N, -1)
        if not np.all(np.isfinite(lam)):
            raise ModelError(f"{name}: lambda_meas is not finite at t = {t[np.argmax(~np.all(np.isfinite(lam), 1))]:.4f} s")
        ext = np.array([constraint.jacobian(qk).T @ lk for qk, lk in zip(q_meas, lam)])
        y = y + ext
    y = filt.lowpass(y, T)
    contact = force = None
    if lambda_meas is not None and constraint is not None:
        lam_f = filt.lowpass(lam, T).sum(axis=1)
        robot_c = constraint.robot
        contact = np.zeros_like(qf)
        for k in range(N):
            Jx = robot_c.contact_jacobian(qf[k])
            G = constraint.surface.gradient(robot_c.contact_point(qf[k]))
            contact[k] = lam_f[k] * (Jx.T @ tangent_direction(G, Jx @ qd[k], contact_velocity))
        force = lam_f
    step = decimate if decimate is not None else max(1, int(round(1.0 / (2.0 * filt.cutoff * T))))
    keep = np.nonzero((t >= t[0] + trim) & (t <= t[-1] - trim))[0][::max(1, int(step))]
    if keep.size * robot.n < 4 * (N_INERTIAL + 3) * robot.n // 3:
        raise ModelError(f"{name}: only {keep.size} samples left after trimming {trim} s at each end and keeping "
                         f"every {step}-th; the run is too short to identify {13 * robot.n} parameters")
    mask = np.abs(qd[keep]) >= reversal_velocity
    return RunData(name, t[keep], qf[keep], qd[keep], qdd[keep], y[keep], float(T), mask,
                   None if contact is None else contact[keep], None if force is None else force[keep])


def load_run(folder: str | Path, robot: RobotModel, *, filt: ZeroPhaseFilter = ZeroPhaseFilter(),
             trim: float = 1.0, decimate: int | None = None, reversal_velocity: float = 0.1,
             with_force: bool = True) -> RunData:
    """:func:`run_data` of a run folder (``timeseries.csv`` + ``scenario.yaml``).

    Raises
    ------
    IdentificationError
        A folder without its time series or scenario, or without the columns needed.
    ModelError
        The robot does not match the run (number of joints), or bad data.
    """
    import yaml

    from forcectl.results.result import Result
    from forcectl.task.surfaces import Constraint, make_surface

    folder = Path(folder)
    ts, scn = folder / "timeseries.csv", folder / "scenario.yaml"
    for f in (ts, scn):
        if not f.is_file():
            raise IdentificationError(f"{folder}: no {f.name} (not a run folder of forcectl run or deploy)")
    try:
        sc = yaml.safe_load(scn.read_text()) or {}
        T = float(sc["timing"]["T"])
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise IdentificationError(f"{scn}: cannot read timing.T: {exc}") from None
    res = Result.from_csv(ts)
    for sig in ("q_meas", "tau"):
        if sig not in res.signals:
            raise IdentificationError(f"{ts}: no {sig} columns")
    if res.signals["q_meas"].shape[1] != robot.n:
        raise ModelError(f"{folder}: the run has {res.signals['q_meas'].shape[1]} joints, the robot "
                         f"{robot.name!r} has {robot.n}")
    lam, constraint = None, None
    if with_force and "lambda_meas" in res.signals and "surface" in sc:
        lam = np.nan_to_num(res.signals["lambda_meas"])
        constraint = Constraint(robot, make_surface(sc["surface"], base_dir=folder))
    return run_data(robot, res.t, res.signals["q_meas"], res.signals["tau"], T, lambda_meas=lam,
                    constraint=constraint, filt=filt, trim=trim, decimate=decimate,
                    reversal_velocity=reversal_velocity, name=folder.name)


def _stack(robot: RobotModel, runs: Sequence[RunData], vc: float,
           contact: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """W (with the contact-friction column last when ``contact``), y and the joint of each row, of the rows the
    runs' masks keep."""
    blocks = []
    for r in runs:
        Wr = stacked_regressor(robot, r.q, r.qdot, r.qddot, vc)
        if contact:
            col = np.zeros(Wr.shape[0]) if r.contact is None else r.contact.reshape(-1)
            Wr = np.hstack([Wr, col[:, None]])
        blocks.append(Wr)
    W = np.vstack(blocks)
    y = np.concatenate([r.y.reshape(-1) for r in runs])
    keep = np.concatenate([r.mask.reshape(-1) for r in runs])
    joint = np.tile(np.arange(robot.n), W.shape[0] // robot.n)
    return W[keep], y[keep], joint[keep]


# ---------------------------------------------------------------------- the consistent fit
_P = pseudo_inertia_map().T.reshape(N_INERTIAL, 4, 4)  # P_k: ∂J/∂π_k


def _divergence(pi: np.ndarray, pi0: np.ndarray, n: int) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Σ LogDet divergences, gradient and Hessian; None outside the domain (a J_i or x_k not positive)."""
    k = N_INERTIAL * n
    p = pi.size
    g = np.zeros(p)
    H = np.zeros((p, p))
    val = 0.0
    J = pseudo_inertia(pi[:k].reshape(n, N_INERTIAL))
    J0 = pseudo_inertia(pi0[:k].reshape(n, N_INERTIAL))
    for i in range(n):
        try:
            L = np.linalg.cholesky(J[i])
        except np.linalg.LinAlgError:
            return None
        J0inv = np.linalg.inv(J0[i])
        Jinv = np.linalg.inv(J[i])
        logdet = 2.0 * np.sum(np.log(np.diag(L))) - np.linalg.slogdet(J0[i])[1]
        val += -logdet + np.trace(J0inv @ J[i]) - 4.0
        s = slice(i * N_INERTIAL, (i + 1) * N_INERTIAL)
        g[s] = np.einsum("ab,kba->k", J0inv - Jinv, _P)
        M = np.einsum("ab,kbc->kac", Jinv, _P)
        H[s, s] = np.einsum("kab,lba->kl", M, M)
    x, x0 = pi[k:], pi0[k:]
    if np.any(x <= 0):
        return None
    val += float(np.sum(x / x0 - np.log(x / x0) - 1.0))
    g[k:] = 1.0 / x0 - 1.0 / x
    H[k:, k:] = np.diag(1.0 / x ** 2)
    return val, g, H


def consistent_fit(W: np.ndarray, y: np.ndarray, weights: np.ndarray, prior: np.ndarray, n: int, *,
                   gamma: float = 1e-7, start: np.ndarray | None = None, tol: float = 1e-12,
                   max_newton: int = 100) -> tuple[np.ndarray, dict[str, Any]]:
    """π̂ of step 2 of the module docstring (a physically consistent least-squares fit).

    Parameters
    ----------
    W, y
        Stacked regressor (N n × 13 n) and measurements (N n).
    weights
        Row weights 1/σ (N n).
    prior
        π₀, a physically consistent model (the divergence's centre); armature, viscous and Coulomb
        entries below 1e-6 are raised to 1e-6 there.
    n
        Number of joints (bodies).
    gamma
        Final weight of the divergence, relative to the mean diagonal of WᵀΣ⁻¹W.
    start
        The first iterate (default: the prior); must be consistent.

    Returns
    -------
    (π̂, info)
        ``info``: the final γ, Newton iterations, the data misfit and the smallest pseudo-inertia
        eigenvalue per body.

    Raises
    ------
    ModelError
        When the prior is not physically consistent.
    """
    pi0 = np.array(prior, dtype=float)
    k = N_INERTIAL * n
    pi0[k:] = np.maximum(pi0[k:], 1e-6)
    if _divergence(pi0, pi0, n) is None:
        raise ModelError("the prior model is not physically consistent (a pseudo-inertia is not positive definite)")
    Ws = W * weights[:, None]
    ys = y * weights
    A = Ws.T @ Ws
    b = Ws.T @ ys
    scale = float(np.trace(A)) / A.shape[0]
    pi = pi0.copy() if start is None else np.array(start, dtype=float)
    if _divergence(pi, pi0, n) is None:
        pi = pi0.copy()

    def objective(x: np.ndarray, gam: float):
        d = _divergence(x, pi0, n)
        if d is None:
            return None
        r = Ws @ x - ys
        return 0.5 * float(r @ r) + gam * d[0], A @ x - b + gam * d[1], A + gam * d[2]

    iters = 0
    gam_rel = 1e-2
    while True:
        gam = max(gam_rel, gamma) * scale
        for _ in range(max_newton):
            f, g, H = objective(pi, gam)
            try:
                step = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                step = -np.linalg.lstsq(H, g, rcond=None)[0]
            dec = -float(g @ step)  # the Newton decrement squared
            iters += 1
            if dec <= tol * max(1.0, abs(f)):
                break
            alpha = 1.0
            while alpha > 1e-12:
                trial = objective(pi + alpha * step, gam)
                if trial is not None and trial[0] <= f - 0.25 * alpha * dec:
                    break
                alpha *= 0.5
            if alpha <= 1e-12:
                break
            pi = pi + alpha * step
        if gam_rel <= gamma:
            break
        gam_rel /= 10.0
    eig = np.linalg.eigvalsh(pseudo_inertia(pi[:k].reshape(n, N_INERTIAL)))[:, 0]
    r = Ws @ pi - ys
    return pi, {"gamma": gamma, "newton_iterations": iters, "misfit": float(r @ r),
                "min_pseudo_inertia_eigenvalue": eig.tolist()}


def nearest_consistent(B: np.ndarray, beta: np.ndarray, prior: np.ndarray, n: int, start: np.ndarray, *,
                       tol: float = 1e-13, max_newton: int = 200) -> np.ndarray | None:
    """argmin Σ d(π ‖ π₀) subject to B π = β (the consistent π nearest the prior with base parameters β).

    Newton's method with an infeasible start (Boyd & Vandenberghe §10.3) from the consistent ``start``,
    every iterate inside the cone. Returns None when β is not reached (then no consistent π has
    these base parameters, or none was found: the constraint is active and the penalised fit is the
    answer).
    """
    pi0 = np.array(prior, dtype=float)
    k = N_INERTIAL * n
    pi0[k:] = np.maximum(pi0[k:], 1e-6)
    pi = np.array(start, dtype=float)
    r_b = B.shape[0]
    nu = np.zeros(r_b)
    bscale = max(1.0, float(np.max(np.abs(beta))))

    def residual(x: np.ndarray, w: np.ndarray):
        d = _divergence(x, pi0, n)
        if d is None:
            return None
        return np.concatenate([d[1] + B.T @ w, B @ x - beta]), d

    cur = residual(pi, nu)
    if cur is None:
        return None
    for _ in range(max_newton):
        rv, d = cur
        p = pi.size
        KKT = np.block([[d[2], B.T], [B, np.zeros((r_b, r_b))]])
        try:
            step = np.linalg.solve(KKT, -rv)
        except np.linalg.LinAlgError:
            return None
        dx, dnu = step[:p], step[p:]
        norm0 = float(np.linalg.norm(rv))
        alpha = 1.0
        while alpha > 1e-10:
            trial = residual(pi + alpha * dx, nu + alpha * dnu)
            if trial is not None and np.linalg.norm(trial[0]) <= (1 - 0.01 * alpha) * norm0:
                break
            alpha *= 0.5
        if alpha <= 1e-10:
            break
        pi, nu, cur = pi + alpha * dx, nu + alpha * dnu, trial
        if np.max(np.abs(B @ pi - beta)) <= tol * bscale and np.linalg.norm(cur[0][:p]) <= 1e-9 * max(
                1.0, float(np.linalg.norm(d[1]))):
            break
    if np.max(np.abs(B @ pi - beta)) > 1e-10 * bscale:
        return None
    return pi


# ---------------------------------------------------------------------- identification
@dataclass
class Identification:
    """The result of :func:`identify` (module docstring)."""

    robot_name: str
    base: BaseParameters
    beta_wls: np.ndarray
    beta_std: np.ndarray
    pi: np.ndarray
    beta: np.ndarray
    sigma: np.ndarray
    condition: float
    residual_rms: np.ndarray
    torque_rms: np.ndarray
    validation: dict[str, Any] | None
    fit_info: dict[str, Any]
    runs: list[str]
    samples: int
    coulomb_velocity: float
    prior: np.ndarray
    truth: np.ndarray | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return list(self.base.names)

    @property
    def contact_friction(self) -> tuple[float, float] | None:
        """(μ̂, σ) of the surface's friction coefficient, when the runs were in contact."""
        if self.base.names[-1] != "contact_friction":
            return None
        return float(self.pi[-1]), float(self.beta_std[-1])

    @property
    def robot_parameters(self) -> np.ndarray:
        """π̂ of the robot alone (13 n: without the surface's friction)."""
        return self.pi[:13 * self.residual_rms.size]

    def table(self) -> list[dict[str, Any]]:
        """One row per base parameter: combination, consistent and WLS estimates, σ, prior, truth."""
        combos = self.base.combinations()
        prior_b = self.base.beta(self.prior)
        true_b = None if self.truth is None else self.base.beta(self.truth)
        rows = []
        for i, c in enumerate(combos):
            row = {"parameter": c, "estimate": float(self.beta[i]), "wls": float(self.beta_wls[i]),
                   "std": float(self.beta_std[i]), "prior": float(prior_b[i])}
            if true_b is not None:
                row["true"] = float(true_b[i])
                row["error_in_std"] = float((self.beta_wls[i] - true_b[i]) / self.beta_std[i]) if self.beta_std[i] > 0 else math.inf
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        """A plain-data fit report (``identify.json``)."""
        n = self.residual_rms.size
        doc: dict[str, Any] = {
            "robot": self.robot_name, "runs": self.runs, "samples": self.samples,
            "base_parameters": self.base.r, "standard_parameters": self.base.p,
            "condition_number": self.condition, "coulomb_velocity": self.coulomb_velocity,
            "residual_rms": self.residual_rms.tolist(), "torque_rms": self.torque_rms.tolist(),
            "residual_relative": (self.residual_rms / np.maximum(self.torque_rms, 1e-300)).tolist(),
            "sigma": self.sigma.tolist(), "validation": self.validation, "fit": self.fit_info,
            "settings": self.settings, "table": self.table(),
            "standard": {name: float(v) for name, v in zip(self.names, self.pi)},
            "joints": n,
            "contact_friction": None if self.contact_friction is None else
            {"estimate": self.contact_friction[0], "std": self.contact_friction[1]},
        }
        return doc


def nominal(prior: np.ndarray) -> np.ndarray:
    """The prior as the nominal model predicts with it: no surface friction (μ = 0) when π has that entry."""
    out = np.array(prior, dtype=float)
    if out.size % 13:
        out[-1] = 0.0
    return out


def prediction(robot: RobotModel, pi: np.ndarray, data: RunData, vc: float) -> np.ndarray:
    """Y π (+ μ c in contact, when π has the contact-friction entry) at every sample of ``data`` (N × n)."""
    n = robot.n
    p = 13 * n
    out = (stacked_regressor(robot, data.q, data.qdot, data.qddot, vc) @ pi[:p]).reshape(len(data), n)
    if pi.size > p and data.contact is not None:
        out = out + pi[p] * data.contact
    return out


def identify(robot: RobotModel, runs: Sequence[RunData], *, validation: RunData | None = None,
             coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY, gamma: float = 1e-7,
             truth: RobotModel | None = None, truth_contact_friction: float | None = None) -> Identification:
    """Identify ``robot``'s base parameters and a physically consistent model from ``runs``.

    Parameters
    ----------
    robot
        The nominal model: its kinematics are taken as right, its parameters are the prior.
    runs
        The fit data (:func:`run_data` / :func:`load_run`).
    validation
        Data not used for the fit, on which the residual is reported.
    coulomb_velocity
        v_c (rad/s) of the Coulomb column tanh(q̇/v_c).
    gamma
        The divergence's relative weight (:func:`consistent_fit`).
    truth
        The true model when it is known (simulation): its base parameters go into the table.
    truth_contact_friction
        The surface's true friction coefficient (with ``truth``, when the runs are in contact).

    Raises
    ------
    ModelError
        No data, or data that leave base parameters unexcited (rank-deficient W₁).
    """
    if not runs:
        raise ModelError("identify: no runs given")
    base = base_parameters(robot, coulomb_velocity=coulomb_velocity)
    n = robot.n
    contact = any(r.in_contact for r in runs)
    if contact:  # μ of the surface's friction, a parameter of its own (module docstring)
        base = base.extended("contact_friction")
    W, y, joint = _stack(robot, runs, coulomb_velocity, contact)
    W1 = base.columns(W)
    s = np.linalg.svd(W1, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    if not (s[-1] > 1e-10 * s[0]):
        raise IdentificationError(f"identify: the data do not excite every base parameter (cond(W1) = {cond:.3g}); "
                                  f"run an excitation trajectory (forcectl excite)")
    counts = np.bincount(joint, minlength=n)
    if np.any(counts == 0):
        raise IdentificationError(f"identify: no usable samples of joint {int(np.argmin(counts)) + 1} (it never moves "
                                  f"faster than the reversal velocity)")
    N = int(counts.max())

    def joint_sigma(res: np.ndarray) -> np.ndarray:
        ss = np.bincount(joint, weights=res ** 2, minlength=n)
        dof = np.maximum(counts - base.r / n, 1.0)
        ms = np.bincount(joint, weights=y ** 2, minlength=n) / counts
        floor = 1e-12 * np.sqrt(ms) + 1e-300  # noise-free data: σ = 0
        return np.sqrt(np.maximum(ss / dof, floor ** 2))

    # 1. OLS, per-joint variances, WLS and its covariance
    beta_ols = np.linalg.lstsq(W1, y, rcond=None)[0]
    sigma = joint_sigma(y - W1 @ beta_ols)
    w = 1.0 / sigma[joint]
    beta_wls = np.linalg.lstsq(W1 * w[:, None], y * w, rcond=None)[0]
    sigma = joint_sigma(y - W1 @ beta_wls)
    w = 1.0 / sigma[joint]
    Aw = W1 * w[:, None]
    cov = np.linalg.inv(Aw.T @ Aw)
    std = np.sqrt(np.diag(cov))
    # 2. the physically consistent standard parameters
    prior = parameter_vector(robot)
    if contact:
        prior = np.append(prior, CONTACT_PRIOR)
    pi, info = consistent_fit(W, y, w, prior, n, gamma=gamma)
    # the unconstrained optimum is physically consistent when some consistent π has β̂ as its base parameters:
    # then that π (the one nearest the prior) is the constrained optimum itself, without the penalty's bias
    exact = nearest_consistent(base.matrix, beta_wls, prior, n, pi)
    info["constraint_active"] = exact is None
    if exact is not None:
        pi = exact
    beta = base.beta(pi)
    res = y - W @ pi
    resid = np.sqrt(np.bincount(joint, weights=res ** 2, minlength=n) / counts)
    trms = np.sqrt(np.bincount(joint, weights=y ** 2, minlength=n) / counts)
    val = None
    if validation is not None:
        Wv, yv, jv = _stack(robot, [validation], coulomb_velocity, contact)
        cv = np.bincount(jv, minlength=n)

        def per_joint_rms(e: np.ndarray) -> list[float]:
            """RMS per joint; NaN for a joint without usable samples (never faster than the reversal velocity)."""
            ss = np.bincount(jv, weights=e ** 2, minlength=n)
            return np.where(cv > 0, np.sqrt(ss / np.maximum(cv, 1)), np.nan).tolist()

        val = {"run": validation.name, "samples": len(validation), "equations": cv.tolist(), "residual_rms": per_joint_rms(yv - Wv @ pi),
               "torque_rms": per_joint_rms(yv), "prior_residual_rms": per_joint_rms(yv - Wv @ nominal(prior))}
    return Identification(robot_name=robot.name, base=base, beta_wls=beta_wls, beta_std=std, pi=pi, beta=beta,
                          sigma=sigma, condition=cond, residual_rms=resid, torque_rms=trms, validation=val,
                          fit_info=info, runs=[r.name for r in runs], samples=int(y.size), coulomb_velocity=coulomb_velocity,
                          prior=prior, truth=None if truth is None else _truth(truth, truth_contact_friction, contact))


def _truth(truth: RobotModel, mu: float | None, contact: bool) -> np.ndarray:
    pi = parameter_vector(truth)
    if contact:
        if mu is None:
            raise ModelError("identify: the runs are in contact; the true model needs truth_contact_friction too")
        pi = np.append(pi, float(mu))
    return pi


# ---------------------------------------------------------------------- the identified model
def apply_parameters(robot: RobotModel, pi: np.ndarray) -> RobotModel:
    """A copy of ``robot`` with the standard parameters π (inertias, armature, viscous, Coulomb)."""
    n = robot.n
    k = N_INERTIAL * n
    pi = np.asarray(pi, dtype=float)
    if pi.size != 13 * n:
        raise ModelError(f"π has {pi.size} entries, the robot needs {13 * n}")
    new = robot.copy()
    m = new.model
    for i in range(n):
        m.inertias[i + 1] = pin.Inertia.FromDynamicParameters(pi[i * N_INERTIAL:(i + 1) * N_INERTIAL])
    m.armature[:] = pi[k:k + n]
    new.damping = pi[k + n:k + 2 * n].copy()
    new.D = np.diag(new.damping)
    new.coulomb_friction = pi[k + 2 * n:].copy()
    new.data = m.createData()
    return new


def identified_parameters(params: dict[str, Any], robot: RobotModel, ident: Identification) -> dict[str, Any]:
    """A robot parameter file's mapping: ``params`` (the nominal file's) with the identified values.

    The link inertias go into ``inertias`` (per joint: mass, centre of mass and the 3 × 3 inertia
    about it, in the joint frame), the joint friction into ``armature``, ``damping`` and
    ``coulomb_friction``; everything else (URDF, contact frame, tool, limits, branches, gains) is
    the nominal file's.
    """
    out = dict(params)
    n = robot.n
    k = N_INERTIAL * n
    pi = ident.robot_parameters
    inertias = {}
    for i, jn in enumerate(robot.joint_names):
        Y = pin.Inertia.FromDynamicParameters(pi[i * N_INERTIAL:(i + 1) * N_INERTIAL])
        inertias[jn] = {"mass": float(Y.mass), "com": [float(c) for c in Y.lever],
                        "inertia": np.asarray(Y.inertia, dtype=float).tolist()}
    out["inertias"] = inertias
    out["armature"] = [float(v) for v in pi[k:k + n]]
    out["damping"] = [float(v) for v in pi[k + n:k + 2 * n]]
    out["coulomb_friction"] = [float(v) for v in pi[k + 2 * n:]]
    out["name"] = f"{params.get('name', robot.name)}-identified"
    out["notes"] = (f"identified by forcectl identify from {', '.join(ident.runs)}: {ident.base.r} base parameters "
                    f"(cond(W1) = {ident.condition:.4g}), physically consistent standard parameters (LogDet-regularised "
                    f"fit towards the nominal model); Coulomb friction as F_c tanh(qdot / {ident.coulomb_velocity:g})"
                    + ("" if ident.contact_friction is None else
                       f"; the surface's friction coefficient (not a robot parameter: controller.contact_friction) "
                       f"{ident.contact_friction[0]:.4g} +- {ident.contact_friction[1]:.2g}"))
    return out


def parameter_labels(robot: RobotModel) -> list[str]:
    """π's names (for reports)."""
    return parameter_names(robot)
