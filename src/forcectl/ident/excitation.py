"""The excitation trajectory: a periodic Fourier series in joint space, optimised for identification.

Trajectory (Swevers, Ganseman, Tükel, De Schutter & Van Brussel, "Optimal robot excitation and
identification", IEEE T-RA 1997): per joint j, with the fundamental ω_f = 2π f_f and L harmonics,

    q_j(t)  = q_0,j + Σ_l [ a_jl/(ω_f l) sin(ω_f l t') − b_jl/(ω_f l) cos(ω_f l t') ]
    q̇_j(t)  = Σ_l [ a_jl cos(ω_f l t') + b_jl sin(ω_f l t') ]
    q̈_j(t)  = Σ_l ω_f l [ −a_jl sin(ω_f l t') + b_jl cos(ω_f l t') ]          t' = t − t_0

periodic with period 1/f_f, so that periods can be averaged and its spectrum is known (the
zero-phase filter's cut-off goes above its highest harmonic L f_f). The run starts at rest:
the first harmonic's coefficients are fixed by the others, a_j1 = −Σ_{l≥2} a_jl (q̇(0) = 0) and
b_j1 = −Σ_{l≥2} l b_jl (q̈(0) = 0); then q, q̇, q̈ are continuous from the held start pose.

Design (:func:`design_excitation`): the free coefficients (q_0, a_jl, b_jl for l ≥ 2) minimise
log cond(W₁), W₁ the base regressor (:mod:`forcectl.ident.regressor`) stacked at ``grid`` samples
of one period, subject at every grid sample to

* joint limits with a margin: lower + margin ≤ q ≤ upper − margin;
* velocity: |q̇_j| ≤ velocity_fraction · the URDF's velocity limit (and ≤ ``max_velocity``);
* torque: |τ_j| ≤ torque_fraction · the actuator limit, τ = H q̈ + C q̇ + g + D q̇ + F_c sgn q̇ on the
  nominal model (the fraction leaves room for the model error and the feedback of the controller
  that tracks it);
* free space: with a surface, φ(q) ≥ clearance (only the contact point is checked; no other
  collision model exists in forcectl);

solved by SciPy's SLSQP. The limits are then checked on a fine grid (every controller sample) by
:func:`check_excitation`, and the amplitudes are shrunk (all a, b by the same factor, which keeps
the start at rest) until they hold there too.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
import scipy.optimize

from forcectl.errors import ModelError
from forcectl.ident.regressor import DEFAULT_COULOMB_VELOCITY, BaseParameters, base_parameters, stacked_regressor
from forcectl.model.robot import RobotModel

__all__ = ["FourierTrajectory", "ExcitationLimits", "ExcitationDesign", "design_excitation", "check_excitation",
           "regressor_condition"]


@dataclass
class FourierTrajectory:
    """q(t) of the module docstring.

    Parameters
    ----------
    frequency
        Fundamental f_f (Hz).
    offset
        q_0 (n,) (rad).
    a, b
        Coefficients (n × L) (rad/s); a[:, 0] and b[:, 0] must be such that the start is at rest
        (:meth:`at_rest` builds them so).
    t0
        Time at which the series starts (s).
    """

    frequency: float
    offset: np.ndarray
    a: np.ndarray
    b: np.ndarray
    t0: float = 0.0

    def __post_init__(self) -> None:
        self.offset = np.asarray(self.offset, dtype=float).reshape(-1)
        self.a = np.atleast_2d(np.asarray(self.a, dtype=float))
        self.b = np.atleast_2d(np.asarray(self.b, dtype=float))
        n = self.offset.size
        if self.a.shape != self.b.shape or self.a.shape[0] != n or self.a.shape[1] < 1:
            raise ModelError(f"excitation: a and b must both be n × L with n = {n} joints (got {self.a.shape}, "
                             f"{self.b.shape})")
        if not (np.isfinite(self.frequency) and self.frequency > 0):
            raise ModelError(f"excitation.frequency must be > 0 Hz (got {self.frequency})")
        for name in ("offset", "a", "b"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ModelError(f"excitation.{name} must be finite")

    @classmethod
    def at_rest(cls, frequency: float, offset: np.ndarray, a_free: np.ndarray, b_free: np.ndarray,
                t0: float = 0.0) -> "FourierTrajectory":
        """The series with harmonics 2..L given and the first chosen so that q̇(t_0) = q̈(t_0) = 0."""
        a_free = np.atleast_2d(np.asarray(a_free, dtype=float))
        b_free = np.atleast_2d(np.asarray(b_free, dtype=float))
        ls = np.arange(2, a_free.shape[1] + 2)
        a1 = -a_free.sum(axis=1, keepdims=True)
        b1 = -(b_free * ls).sum(axis=1, keepdims=True)
        return cls(frequency, offset, np.hstack([a1, a_free]), np.hstack([b1, b_free]), t0)

    @property
    def n(self) -> int:
        return int(self.offset.size)

    @property
    def harmonics(self) -> int:
        return int(self.a.shape[1])

    @property
    def period(self) -> float:
        return 1.0 / self.frequency

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈) at the times ``t`` (each N × n; for a scalar t, n-vectors)."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=float)) - self.t0
        w = 2.0 * np.pi * self.frequency
        ls = np.arange(1, self.harmonics + 1)
        ph = w * tt[:, None] * ls[None, :]  # N × L
        s, c = np.sin(ph), np.cos(ph)
        wl = w * ls
        q = self.offset + s @ (self.a / wl).T - c @ (self.b / wl).T
        qd = c @ self.a.T + s @ self.b.T
        qdd = -s @ (self.a * wl).T + c @ (self.b * wl).T
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, q̇_d, q̈_d) at time t: the joint reference interface of the controllers."""
        return self.sample(float(t))

    def to_dict(self) -> dict[str, Any]:
        """The scenario's ``excitation`` section (without ``periods``)."""
        return {"frequency": float(self.frequency), "offset": self.offset.tolist(), "a": self.a.tolist(),
                "b": self.b.tolist()}


@dataclass(frozen=True)
class ExcitationLimits:
    """What the excitation must respect (module docstring)."""

    position_margin: float = 0.1
    velocity_fraction: float = 0.5
    max_velocity: float = 2.0
    torque_fraction: float = 0.6
    clearance: float = 0.05

    def velocity_limits(self, robot: RobotModel) -> np.ndarray:
        v = np.array(robot.model.velocityLimit, dtype=float)
        v = np.where((v > 0) & np.isfinite(v), v * self.velocity_fraction, np.inf)
        return np.minimum(v, self.max_velocity)

    def position_limits(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        lo = np.where(np.isfinite(robot.lower), robot.lower + self.position_margin, -np.inf)
        hi = np.where(np.isfinite(robot.upper), robot.upper - self.position_margin, np.inf)
        return lo, hi

    def torque_limits(self, robot: RobotModel) -> np.ndarray:
        return np.asarray(robot.torque_limits, dtype=float) * self.torque_fraction


def _torques(robot: RobotModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    d = robot.model.createData()
    tau = np.array([pin.rnea(robot.model, d, q[k], qd[k], qdd[k]) for k in range(len(q))])
    return tau + robot.damping * qd + robot.coulomb_friction * np.tanh(qd / DEFAULT_COULOMB_VELOCITY)


def check_excitation(robot: RobotModel, trajectory: FourierTrajectory, limits: ExcitationLimits,
                     times: np.ndarray, constraint: Any = None) -> dict[str, Any]:
    """How much of every limit the trajectory uses at ``times`` (the nominal model's torque).

    Returns
    -------
    dict
        ``position`` (largest excursion beyond the margin-reduced limits, rad; ≤ 0 inside),
        ``velocity`` / ``torque`` (largest ratio |q̇|/limit, |τ|/limit per joint), ``clearance``
        (smallest φ, m; None without a surface) and ``ok``.
    """
    q, qd, qdd = trajectory.sample(times)
    lo, hi = limits.position_limits(robot)
    pos = float(np.max(np.maximum(lo - q, q - hi)))
    vlim = limits.velocity_limits(robot)
    vel = np.max(np.abs(qd), axis=0) / vlim
    tlim = limits.torque_limits(robot)
    tau = _torques(robot, q, qd, qdd)
    trq = np.max(np.abs(tau), axis=0) / tlim
    phi_min = None
    if constraint is not None:
        phi_min = float(min(np.min(constraint.phi(qk)) for qk in q))
    ok = pos <= 0.0 and bool(np.all(vel <= 1.0)) and bool(np.all(trq <= 1.0)) and (
        phi_min is None or phi_min >= limits.clearance)
    return {"position": pos, "velocity": vel.tolist(), "torque": trq.tolist(), "clearance": phi_min, "ok": ok,
            "peak_torque": np.max(np.abs(tau), axis=0).tolist(), "peak_velocity": np.max(np.abs(qd), axis=0).tolist()}


def regressor_condition(robot: RobotModel, trajectory: FourierTrajectory, times: np.ndarray,
                        base: BaseParameters | None = None,
                        coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY) -> float:
    """cond(W₁): the condition number of the base regressor stacked at ``times``."""
    base = base or base_parameters(robot, coulomb_velocity=coulomb_velocity)
    q, qd, qdd = trajectory.sample(times)
    W1 = base.columns(stacked_regressor(robot, q, qd, qdd, coulomb_velocity))
    return float(np.linalg.cond(W1))


@dataclass
class ExcitationDesign:
    """The result of :func:`design_excitation`."""

    trajectory: FourierTrajectory
    condition: float
    condition_start: float
    check: dict[str, Any]
    shrink: float
    iterations: int
    message: str
    base: BaseParameters = field(repr=False)


def design_excitation(robot: RobotModel, *, frequency: float = 0.1, harmonics: int = 5,
                      offset: np.ndarray | None = None, limits: ExcitationLimits = ExcitationLimits(),
                      constraint: Any = None, grid: int = 60, check_step: float = 0.007, seed: int = 0,
                      maxiter: int = 150, coulomb_velocity: float = DEFAULT_COULOMB_VELOCITY) -> ExcitationDesign:
    """An excitation trajectory of ``robot`` that makes the identification well conditioned.

    Parameters
    ----------
    robot
        The nominal model (torques and the regressor are evaluated on it).
    frequency, harmonics
        f_f (Hz) and L ≥ 2.
    offset
        Initial guess of q_0 (default: the robot's reference posture); it is optimised too.
    limits
        :class:`ExcitationLimits`.
    constraint
        A :class:`~forcectl.task.surfaces.Constraint` whose φ(q) must stay ≥ ``limits.clearance``
        (None: no surface).
    grid
        Samples per period at which the cost and the limits are evaluated in the optimisation.
    check_step
        Step (s) of the final check of every limit (the controller's sample time).
    seed
        Seed of the random initial coefficients.
    maxiter
        SLSQP iterations.

    Raises
    ------
    ModelError
        Bad arguments, or no trajectory within the limits found (the message names the limit).
    """
    if int(harmonics) < 2:
        raise ModelError(f"excitation needs at least 2 harmonics (got {harmonics})")
    L = int(harmonics)
    n = robot.n
    base = base_parameters(robot, coulomb_velocity=coulomb_velocity)
    q_start = robot.reference_posture() if offset is None else np.asarray(offset, dtype=float).reshape(-1)
    if q_start.size != n:
        raise ModelError(f"excitation offset: {q_start.size} values given, the robot has {n} joints")
    lo, hi = limits.position_limits(robot)
    if np.any(q_start < lo) or np.any(q_start > hi):
        raise ModelError(f"excitation offset {np.round(q_start, 4).tolist()} rad is not inside the joint limits "
                         f"less the margin of {limits.position_margin} rad")
    vlim, tlim = limits.velocity_limits(robot), limits.torque_limits(robot)
    times = np.arange(grid) / (grid * frequency)
    nf = 2 * n * (L - 1)

    def unpack(x: np.ndarray) -> FourierTrajectory:
        q0 = x[:n]
        ab = x[n:].reshape(2, n, L - 1)
        return FourierTrajectory.at_rest(frequency, q0, ab[0], ab[1])

    def cost(x: np.ndarray) -> float:
        tr = unpack(x)
        q, qd, qdd = tr.sample(times)
        W1 = base.columns(stacked_regressor(robot, q, qd, qdd, coulomb_velocity))
        s = np.linalg.svd(W1, compute_uv=False)
        return float(np.log(s[0] / max(s[-1], 1e-300)))

    def cons(x: np.ndarray) -> np.ndarray:
        tr = unpack(x)
        q, qd, qdd = tr.sample(times)
        out = [(q - lo)[:, np.isfinite(lo)].ravel(), (hi - q)[:, np.isfinite(hi)].ravel(),
               (1.0 - np.abs(qd) / vlim).ravel()]
        tau = _torques(robot, q, qd, qdd)
        out.append((1.0 - np.abs(tau) / tlim).ravel())
        if constraint is not None:
            out.append(np.array([np.min(constraint.phi(qk)) for qk in q]) - limits.clearance)
        return np.concatenate(out)

    rng = np.random.default_rng(seed)
    # initial amplitudes: a small fraction of the velocity limits, so that the start is near feasible
    amp = 0.15 * np.where(np.isfinite(vlim), vlim, 1.0)
    x0 = np.concatenate([q_start, (rng.standard_normal((2, n, L - 1)) * amp[None, :, None] / L).ravel()])
    cond0 = float(np.exp(cost(x0)))
    res = scipy.optimize.minimize(cost, x0, method="SLSQP", constraints=[{"type": "ineq", "fun": cons}],
                                  options={"maxiter": int(maxiter), "ftol": 1e-6})
    x = res.x if np.all(np.isfinite(res.x)) else x0
    tr = unpack(x)
    # the final check at every controller sample; shrink the amplitudes about q_0 until it holds
    fine = np.arange(0.0, tr.period, check_step)
    shrink = 1.0
    chk = check_excitation(robot, tr, limits, fine, constraint)
    while not chk["ok"] and shrink > 0.05:
        shrink *= 0.95
        tr = FourierTrajectory(frequency, tr.offset, unpack(x).a * shrink, unpack(x).b * shrink)
        chk = check_excitation(robot, tr, limits, fine, constraint)
    if not chk["ok"]:
        raise ModelError(_violation(chk, limits))
    cond = regressor_condition(robot, tr, times, base, coulomb_velocity)
    return ExcitationDesign(trajectory=tr, condition=cond, condition_start=cond0, check=chk, shrink=shrink,
                            iterations=int(getattr(res, "nit", 0)), message=str(res.message), base=base)


def _violation(chk: dict[str, Any], limits: ExcitationLimits) -> str:
    what = []
    if chk["position"] > 0:
        what.append(f"joint limits (by {chk['position']:.3g} rad)")
    if max(chk["velocity"]) > 1:
        what.append(f"velocity ({max(chk['velocity']):.3g} × the limit)")
    if max(chk["torque"]) > 1:
        what.append(f"torque ({max(chk['torque']):.3g} × {limits.torque_fraction} of the limit)")
    if chk["clearance"] is not None and chk["clearance"] < limits.clearance:
        what.append(f"clearance from the surface ({chk['clearance']:.3g} m < {limits.clearance} m)")
    return "no excitation trajectory within the limits was found: it violates " + ", ".join(what) + \
        " (try another offset, fewer harmonics or a lower frequency)"


# ---------------------------------------------------------------------- the excitation scenario
#: the scenario sections an excitation run takes over from its source (the rest is the excitation's own)
KEPT_SECTIONS = ("robot", "surface", "reference", "controller", "plant", "initial", "limits", "sensors", "actuators",
                 "model_error", "safety")

#: the scenario of ``forcectl excite ROBOT`` without a scenario: no surface within reach (a plane 10 m below
#: the base), the compliant plant with the robot's joint Coulomb friction, ideal sensors
ROBOT_TEMPLATE: dict[str, Any] = {
    "surface": {"type": "plane", "normal": [0.0, 0.0, 1.0], "point": [0.0, 0.0, -10.0]},
    "reference": {"t_i": 0.0, "t_f": 1.0, "path": {"type": "point", "point": [0.0, 0.0, -10.0]},
                  "force": {"type": "constant", "value": 0.0}},
    "controller": {"type": "hybrid_observer"},
    "plant": {"type": "compliant", "coulomb": True},
}


def excitation_scenario(source: dict[str, Any], design: ExcitationDesign, *, periods: float, T: float,
                        name: str, transient: float) -> dict[str, Any]:
    """The scenario mapping of an excitation run of ``design`` on the set-up of ``source``.

    Parameters
    ----------
    source
        The source scenario's mapping (``Scenario.to_dict()``), or ``{"robot": {...}}`` plus
        :data:`ROBOT_TEMPLATE` for a bare robot. Its robot, surface, controller gains, plant,
        sensors, actuators, model error, limits and safety are kept; its approach is dropped; its
        reference stays (the schema needs one) but is not used.
    design
        :func:`design_excitation`'s result.
    periods
        Number of periods to run (the run lasts periods / f_f).
    T
        Controller sample time (s).
    name
        The scenario's name.
    transient
        ``metrics.transient`` (s): the metrics leave out the start.
    """
    tr = design.trajectory
    out: dict[str, Any] = {"name": name,
                           "description": (f"Excitation for identification (forcectl excite): a {tr.harmonics}-harmonic "
                                           f"Fourier joint trajectory at {tr.frequency:g} Hz, {periods:g} periods, in "
                                           f"free space; cond(W1) = {design.condition:.4g}. Identify with forcectl "
                                           f"identify RUN_DIR --robot FILE.")}
    for key in KEPT_SECTIONS:
        if key in source and source[key] is not None:
            out[key] = source[key]
    ctrl = dict(out.get("controller") or {"type": "hybrid_observer"})
    if ctrl.get("type", "hybrid_observer") not in ("hybrid_observer", "hybrid_observer_adaptive"):
        ctrl = {"type": "hybrid_observer"}
    if ctrl.get("type") == "hybrid_observer_adaptive":  # identify from a controller that does not change its model
        ctrl = {k: v for k, v in ctrl.items() if k != "adaptation"}
        ctrl["type"] = "hybrid_observer"
    ctrl.pop("force_source", None)
    ctrl.pop("force_estimator", None)
    out["controller"] = ctrl
    out["timing"] = {"T": float(T), "t_start": 0.0, "t_end": float(periods) / tr.frequency}
    out["metrics"] = {"transient": float(transient)}
    out["excitation"] = {**tr.to_dict(), "condition": float(design.condition)}
    return out
