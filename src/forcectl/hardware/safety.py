"""The safety supervisor between the controller and the robot (``safety`` section of a scenario).

Every cycle of :func:`forcectl.hardware.deploy.deploy`, :meth:`SafetySupervisor.check_measurement`
first screens the measurement the robot sent (rule ``measurement``, before the controller sees it);
after the controller computed τ_k from it and before τ_k is sent, :meth:`SafetySupervisor.check`
applies the other rules below in this order; the first that fails is a :class:`Trip`:

===================  ===========================================================================
rule                 trips when
===================  ===========================================================================
``measurement``      the measurement is garbage (always on): q or λ_meas of the wrong size or not
                     finite; its time t is not t_start + seq·T; its sample number seq is behind
                     the expected k, past the run, or more than ``max_misses`` ahead without the
                     robot reporting its safe mode (a robot that held that long would have braked)
``non_finite``       τ_k has a NaN or infinite entry (always on)
``watchdog``         the controller's compute time of the cycle > ``watchdog`` (s)
``torque``           |τ_k,i| > ``torque_limit``_i (N·m) for some joint i
``torque_rate``      |τ_k,i − τ_k−1,i| / T > ``torque_rate_limit``_i (N·m/s), τ_k−1 the previous command
``max_normal_force`` max λ_meas > ``max_normal_force`` (N)
``contact_loss``     in force control (the controller has m > 0 and t ≥ reference.t_i), λ_meas
                     < ``contact_loss.threshold`` (N) on every channel for ≥ ``contact_loss.duration`` s
``workspace``        the contact point x(q_meas) (controller's model, world frame, m) leaves the box
                     [``workspace.min``, ``workspace.max``]
===================  ===========================================================================

The safe action (``action: brake``, the only one): τ_k is **not** sent; the robot is told to enter its
safe mode (the brake: zero-velocity hold), the run ends, the trip is logged (time, rule, value,
limit) in ``metrics.json`` and ``events``, and ``forcectl deploy`` exits with status 4. A controller
that hangs and never returns is not seen by the watchdog (it checks after the update): the robot's
own missed-command rule brakes then.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Trip", "SafetySupervisor", "RULES"]

RULES = ("measurement", "non_finite", "watchdog", "torque", "torque_rate", "max_normal_force", "contact_loss", "workspace")


@dataclass(frozen=True)
class Trip:
    """One supervisor trip: when, which rule, the value and the limit it crossed."""

    t: float
    rule: str
    value: float
    limit: float
    detail: str
    action: str = "brake"

    def message(self) -> str:
        return (f"safety trip at t = {self.t:.4f} s: {self.rule}: {self.detail} "
                f"(value {self.value:.6g}, limit {self.limit:.6g}); action: {self.action} (robot safe mode)")

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "rule": self.rule, "value": self.value, "limit": self.limit, "detail": self.detail,
                "action": self.action}


def _vec(v: Any, n: int) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(-1)
    return np.full(n, float(a[0])) if a.size == 1 else a


class SafetySupervisor:
    """The rules of the module docstring for one run.

    Parameters
    ----------
    spec
        The scenario's ``safety`` section (a ``SafetySpec``) or None (only ``non_finite``).
    n
        Number of joints.
    T
        Sample time (s).
    robot
        The controller's robot model (forward kinematics of the workspace rule).
    t_force
        Time from which the controller is in force control (reference.t_i).
    """

    def __init__(self, spec: Any, *, n: int, T: float, robot: Any, t_force: float) -> None:
        self.spec = spec
        self.n = n
        self.T = float(T)
        self.robot = robot
        self.t_force = float(t_force)
        s = spec
        self.watchdog = None if s is None else s.watchdog
        self.torque_limit = None if s is None else _vec(s.torque_limit, n)
        self.torque_rate_limit = None if s is None else _vec(s.torque_rate_limit, n)
        self.max_normal_force = None if s is None else s.max_normal_force
        self.contact_loss = None if s is None else s.contact_loss
        ws = None if s is None else s.workspace
        self.box = None if ws is None else (np.asarray(ws.min, float), np.asarray(ws.max, float))
        self.action = "brake" if s is None else s.action
        self._tau_prev: np.ndarray | None = None
        self._below_since: float | None = None

    def describe(self) -> dict[str, Any]:
        return {"rules": [r for r in RULES if self._enabled(r)], "action": self.action,
                "spec": None if self.spec is None else self.spec.model_dump(mode="json")}

    def _enabled(self, rule: str) -> bool:
        return {"measurement": True, "non_finite": True, "watchdog": self.watchdog is not None, "torque": self.torque_limit is not None,
                "torque_rate": self.torque_rate_limit is not None,
                "max_normal_force": self.max_normal_force is not None,
                "contact_loss": self.contact_loss is not None, "workspace": self.box is not None}[rule]

    def check_measurement(self, meas: Any, k: int, *, m: int, t_start: float, N: int, max_misses: int) -> Trip | None:
        """Rule ``measurement`` for the measurement ``meas`` received when sample ``k`` was expected."""
        t = t_start + k * self.T
        a = self.action

        def bad(value: float, limit: float, detail: str) -> Trip:
            return Trip(t, "measurement", float(value), float(limit), detail, a)

        q = np.asarray(meas.q, dtype=float)
        lam = np.asarray(meas.force, dtype=float)
        if q.shape != (self.n,) or lam.shape != (m,):
            return bad(q.size, self.n, f"sample {meas.seq}: q has shape {q.shape}, force {lam.shape}; expected "
                                       f"({self.n},) and ({m},)")
        for name, v in (("q", q), ("lambda_meas", lam)):
            if not np.all(np.isfinite(v)):
                i = int(np.flatnonzero(~np.isfinite(v))[0])
                return bad(v[i], float("inf"), f"sample {meas.seq}: {name}{i + 1} = {v[i]} is not finite")
        seq = int(meas.seq)
        if seq < k or seq >= N + max_misses:
            return bad(seq, k, f"sample number {seq} where {k} was expected (the run has {N} samples)")
        if seq - k > max_misses and not meas.safe_mode:
            return bad(seq - k, max_misses, f"the robot's sample number jumped from {k - 1} to {seq}: {seq - k} "
                                             f"samples without a measurement, more than the {max_misses} the robot "
                                             f"may hold a torque for, yet it reports no safe mode")
        t_seq = t_start + seq * self.T
        if not (abs(float(meas.t) - t_seq) <= 1e-6 * self.T):
            return bad(meas.t, t_seq, f"sample {seq} stamped t = {meas.t!r} s, expected {t_seq:.6f} s")
        return None

    def check(self, t: float, tau: np.ndarray, q_meas: np.ndarray, force_meas: np.ndarray, compute_time: float,
              force_control: bool) -> Trip | None:
        """The first rule that fails for the command τ_k of sample t, else None (τ_k is then remembered
        as the previous command of the rate rule)."""
        tau = np.asarray(tau, dtype=float)
        trip = self._first(t, tau, q_meas, np.asarray(force_meas, float), compute_time, force_control)
        if trip is None:
            self._tau_prev = tau.copy()
        return trip

    def _first(self, t, tau, q, lam, compute_time, force_control) -> Trip | None:
        a = self.action
        if not np.all(np.isfinite(tau)):
            i = int(np.flatnonzero(~np.isfinite(tau))[0])
            return Trip(t, "non_finite", float(tau[i]), float("inf"), f"tau{i + 1} = {tau[i]} is not finite", a)
        if self.watchdog is not None and compute_time > self.watchdog:
            return Trip(t, "watchdog", compute_time, self.watchdog,
                        f"the controller took {1e3 * compute_time:.3f} ms", a)
        if self.torque_limit is not None:
            r = np.abs(tau) / self.torque_limit
            i = int(np.argmax(r))
            if r[i] > 1.0:
                return Trip(t, "torque", float(tau[i]), float(self.torque_limit[i]),
                            f"|tau{i + 1}| = {abs(tau[i]):.6g} N m", a)
        if self.torque_rate_limit is not None and self._tau_prev is not None:
            rate = np.abs(tau - self._tau_prev) / self.T
            r = rate / self.torque_rate_limit
            i = int(np.argmax(r))
            if r[i] > 1.0:
                return Trip(t, "torque_rate", float(rate[i]), float(self.torque_rate_limit[i]),
                            f"|d tau{i + 1}/dt| = {rate[i]:.6g} N m/s", a)
        if self.max_normal_force is not None and lam.size:
            i = int(np.argmax(lam))
            if lam[i] > self.max_normal_force:
                return Trip(t, "max_normal_force", float(lam[i]), float(self.max_normal_force),
                            f"lambda_meas{i + 1} = {lam[i]:.6g} N", a)
        if self.contact_loss is not None:
            cl = self.contact_loss
            if force_control and lam.size and bool(np.all(lam < cl.threshold)):
                if self._below_since is None:
                    self._below_since = t
                if t - self._below_since >= cl.duration - 1e-12:
                    return Trip(t, "contact_loss", float(np.max(lam)), float(cl.threshold),
                                f"lambda_meas below {cl.threshold:g} N since t = {self._below_since:.4f} s "
                                f"in force control (duration limit {cl.duration:g} s)", a)
            else:
                self._below_since = None
        if self.box is not None:
            x = np.asarray(self.robot.contact_point(q), float)
            lo, hi = self.box
            out = np.maximum(lo - x, x - hi)
            i = int(np.argmax(out))
            if out[i] > 0:
                return Trip(t, "workspace", float(x[i]), float(lo[i] if x[i] < lo[i] else hi[i]),
                            f"contact point {'xyz'[i]} = {x[i]:.6g} m outside [{lo[i]:g}, {hi[i]:g}] m", a)
        return None
