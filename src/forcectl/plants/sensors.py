"""Sensor and actuator models of a real test bed: encoders, a wrist force sensor, torque limits.

The controller of the paper sees, at each sample t_k = t_start + kT, the encoder readings and the
normal contact force; it never reads the plant. This module sits between the two, inside the
loop's ``sensors`` hook (:func:`forcectl.sim.loop.simulate`), so that any plant (rigid, compliant,
MuJoCo) goes through the same models:

* :class:`EncoderModel` — q_meas = ρ·round((q + n_q)/ρ): quantisation to the resolution ρ
  (A465: 400 000 counts per joint revolution, ρ = 2π/400 000 = 1.571e-5 rad) of the true angle
  plus optional white noise n_q ~ N(0, σ_q²).
* :class:`ForceSensorModel` — a 3-axis force sensor (axes of the world frame) measuring the force
  F the robot exerts on the surface: F_meas = quantise(y_{k−d} + b + n_F), with y the output of a
  first-order low-pass y_k = y_{k−1} + α(F_k − y_{k−1}), α = 1 − exp(−2π f_c T) (the exact
  sampled response of 1/(1 + s/(2π f_c)) to a step held from t_k, i.e. no extra delay), a delay
  of d whole samples, a constant bias b, white noise n_F ~ N(0, σ²I) and quantisation to the
  resolution. The controller gets the normal component(s) λ_meas = −(GGᵀ)⁻¹G F_meas with
  G = ∇ψ(x)ᵀ at the contact point (for the paper's wall, λ_meas = F_meas,x); the tangential
  components are kept (``last_tangential``) for figures and analysis.
* :class:`ActuatorModel` — torque saturation at the robot's limits, |τᵢ| ≤ τ_max,i; the
  saturated samples are recorded and reported as saturated time (s) in the run's metrics.

:class:`SensorSuite` bundles them into the one object the loop takes (``measure(t, meas,
truth)`` and ``actuate(t, tau)``). All randomness comes from one seed through independent
streams (``numpy.random.SeedSequence(seed).spawn``): the same seed gives the same run.
"""
from __future__ import annotations

from array import array

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from forcectl.errors import ModelError
from forcectl.plants.base import Measurement, PlantState
from forcectl.task.surfaces import Surface

__all__ = [
    "EncoderModel",
    "FirstOrderLowPass",
    "ForceSensorModel",
    "ActuatorModel",
    "SensorSuite",
    "delay_samples",
    "make_sensor_suite",
]


def _vector(v: Any, size: int, what: str, *, minimum: float = 0.0, strict: bool = False) -> np.ndarray:
    """A per-channel vector from a number or a list; checks the size and the sign."""
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(size, float(a[0]))
    if a.size != size:
        raise ModelError(f"{what}: {a.size} values given, {size} expected")
    bad = ~np.isfinite(a) | ((a <= minimum) if strict else (a < minimum))
    if bad.any():
        raise ModelError(f"{what}: must be {'>' if strict else '≥'} {minimum:g} (got {a.tolist()})")
    return a


def delay_samples(delay: float, T: float) -> int:
    """The delay in whole samples d = delay/T.

    Raises
    ------
    ModelError
        When ``delay`` is negative or not a whole number of samples of T (within 1e-9 relative).
    """
    if not np.isfinite(delay) or delay < 0:
        raise ModelError(f"delay = {delay} s must be ≥ 0")
    k = delay / T
    d = int(round(k))
    if abs(k - d) > 1e-9 * max(1.0, k):
        raise ModelError(f"delay = {delay:g} s is not a whole number of samples of T = {T:g} s "
                         f"({k:.4g} samples; use {math.floor(k) * T:g} or {math.ceil(k) * T:g} s)")
    return d


def _quantise(x: np.ndarray, resolution: np.ndarray, every: bool = False) -> np.ndarray:
    """ρ·round(x/ρ) where ρ > 0; x unchanged where ρ = 0 (``every``: the caller knows ρ > 0 everywhere,
    the same operations without the mask)."""
    if every:
        return resolution * (np.asarray(x, dtype=float) / resolution).round()
    out = np.array(x, dtype=float)
    nz = resolution > 0
    if nz.any():
        out[nz] = resolution[nz] * np.round(out[nz] / resolution[nz])
    return out


class _NoiseBlocks:
    """Standard normal draws of ``size`` values per sample, taken from ``rng`` a block of samples at a time.

    ``next()`` returns the same numbers, in the same order, as ``rng.standard_normal(size)`` called
    once per sample (a :class:`numpy.random.Generator` fills a (B, size) request value after value
    from its stream, exactly as B requests of ``size``); one request per :data:`BLOCK` samples costs
    far less than one per sample. Any other generator is asked once per sample.
    """

    #: samples drawn per request
    BLOCK = 512

    def __init__(self, rng: Any, size: int) -> None:
        self.rng, self.size = rng, int(size)
        self._block = isinstance(rng, np.random.Generator)
        self._rows: np.ndarray = np.zeros((0, self.size))
        self._i = 0

    def next(self) -> np.ndarray:
        if not self._block:
            return self.rng.standard_normal(self.size)
        i = self._i
        if i == len(self._rows):
            self._rows = self.rng.standard_normal((self.BLOCK, self.size))
            i = 0
        self._i = i + 1
        return self._rows[i]

    def take(self, count: int) -> np.ndarray:
        """The draws of the next ``count`` samples, (count, size): the rows ``next()`` would return."""
        if not self._block:
            return np.array([self.rng.standard_normal(self.size) for _ in range(count)]).reshape(count, self.size)
        rows, i = self._rows, self._i
        if len(rows) - i < count:  # the rest of this block, then whole new blocks
            more = -(-(count - (len(rows) - i)) // self.BLOCK) * self.BLOCK
            rows = self._rows = np.concatenate([rows[i:], self.rng.standard_normal((more, self.size))])
            i = 0
        self._i = i + count
        return rows[i:i + count]

    def unread(self, count: int) -> None:
        """Give back the last ``count`` rows of :meth:`take` (samples that were not run): ``next`` returns them again."""
        if count and not self._block:
            raise ValueError("draws of this generator cannot be given back")
        self._i -= count


# ---------------------------------------------------------------------- encoders
class EncoderModel:
    """Joint encoders: q_meas = ρ·round((q + n_q)/ρ), n_q ~ N(0, σ_q²) per joint.

    Parameters
    ----------
    n
        Number of joints.
    resolution
        ρ (rad), one per joint or one for all; 0 = no quantisation.
    noise
        σ_q (rad), one per joint or one for all; 0 = noiseless.
    rng
        Random generator of the noise.
    """

    def __init__(self, n: int, resolution: Any = 0.0, noise: Any = 0.0,
                 rng: np.random.Generator | None = None) -> None:
        self.n = int(n)
        self.resolution = _vector(resolution, self.n, "encoder resolution")
        self.noise = _vector(noise, self.n, "encoder noise")
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._noisy = bool(np.any(self.noise > 0))
        self._every = bool(np.all(self.resolution > 0))  # every joint quantised: no mask per sample
        self._draws = _NoiseBlocks(self.rng, self.n)

    def read(self, q: np.ndarray) -> np.ndarray:
        """The encoder reading of the true joint angles q (rad)."""
        x = np.asarray(q, dtype=float)
        if self._noisy:
            x = x + self.noise * self._draws.next()
        if self._every:  # _quantise(x, ρ, every=True), inline
            res = self.resolution
            return res * (x / res).round()
        return _quantise(x, self.resolution, False)

    def describe(self) -> dict[str, Any]:
        return {"resolution": self.resolution.tolist(), "noise": self.noise.tolist()}


# ---------------------------------------------------------------------- force sensor
class FirstOrderLowPass:
    """Sampled first-order low-pass y_k = y_{k−1} + α(u_k − y_{k−1}), α = 1 − exp(−2π f_c T).

    The step response at sample k after a unit step at sample 0 is 1 − exp(−2π f_c kT) exactly, the
    continuous filter 1/(1 + s/(2πf_c)) sampled; the state starts at the first input (a sensor
    that has been on before the run).

    Parameters
    ----------
    cutoff
        f_c (Hz), > 0.
    T
        Sample time (s).
    """

    def __init__(self, cutoff: float, T: float) -> None:
        if not (np.isfinite(cutoff) and cutoff > 0):
            raise ModelError(f"cutoff = {cutoff} Hz must be > 0")
        self.cutoff = float(cutoff)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff * float(T))
        self.y: np.ndarray | None = None

    def __call__(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.y is None:
            self.y = u.copy()
        else:
            self.y = self.y + self.alpha * (u - self.y)
        return self.y.copy()


class ForceSensorModel:
    """A 3-axis force sensor (world axes) and its normal-force output for the controller.

    Reading at sample k: F_meas,k = quantise(y_{k−d} + b + n_F), y = low-pass of the true force F on
    the surface, n_F ~ N(0, σ²I); λ_meas = −(GGᵀ)⁻¹G F_meas with G = ∇ψ(x)ᵀ (m×3) at the contact
    point (the normal component(s), ≥ 0 when pushing, docs/method.md §1).

    Parameters
    ----------
    surface
        The surface whose normal(s) define the component(s) the controller gets.
    T
        Sample time (s).
    noise
        σ (N) per axis, ≥ 0.
    resolution
        Quantisation step (N) per axis, ≥ 0 (0 = none).
    bias
        Constant offset b (N): one number for all three axes or three values (world axes).
    cutoff
        Low-pass cut-off f_c (Hz); ``None`` = no filter.
    delay
        Whole number of samples d ≥ 0.
    rng
        Random generator of the noise.
    """

    def __init__(self, surface: Surface, T: float, *, noise: float = 0.0, resolution: float = 0.0,
                 bias: Any = 0.0, cutoff: float | None = None, delay: int = 0,
                 rng: np.random.Generator | None = None) -> None:
        if not (np.isfinite(noise) and noise >= 0):
            raise ModelError(f"force sensor noise = {noise} N must be ≥ 0")
        if not (np.isfinite(resolution) and resolution >= 0):
            raise ModelError(f"force sensor resolution = {resolution} N must be ≥ 0")
        if int(delay) != delay or delay < 0:
            raise ModelError(f"force sensor delay = {delay} must be a whole number of samples ≥ 0")
        self.surface = surface
        self.T = float(T)
        self.noise = float(noise)
        self.resolution = np.full(3, float(resolution))
        self.bias = _vector(bias, 3, "force sensor bias", minimum=-np.inf)
        self.filter = FirstOrderLowPass(cutoff, T) if cutoff is not None else None
        self.delay = int(delay)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._buffer: deque[np.ndarray] = deque(maxlen=self.delay + 1)
        self.last_force = np.zeros(3)
        self.last_tangential = np.zeros(3)
        self._every = bool(self.resolution[0] > 0)
        self._draws = _NoiseBlocks(self.rng, 3)
        # a flat surface: ∇ψ is one constant row (m = 1): λ = −g·F/(g·g) with g·g computed once
        G = surface.gradient(np.zeros(3)) if getattr(surface, "flat", False) else None
        self._g = np.array(G[0], dtype=float) if G is not None and np.shape(G)[0] == 1 else None
        self._gg = float(self._g @ self._g) if self._g is not None else 0.0
        #: no filter and no delay: F_meas = quantise(F + b + n_F) (read takes a shorter path to the same numbers)
        self._direct = self.filter is None and self.delay == 0

    def read_vector(self, force: np.ndarray) -> np.ndarray:
        """F_meas at this sample from the true force vector (N, world frame); advances the filter and delay."""
        y = np.asarray(force, dtype=float).reshape(3)
        if self.filter is not None:
            y = self.filter(y)
        if self.delay == 0:  # the buffer would hand back this sample's y
            out = y + self.bias
        else:
            if not self._buffer:
                self._buffer.extend([y.copy()] * (self.delay + 1))
            else:
                self._buffer.append(y.copy())
            out = self._buffer[0] + self.bias
        if self.noise > 0:
            out = out + self.noise * self._draws.next()
        return _quantise(out, self.resolution, self._every)

    def normal_components(self, F: np.ndarray, x: np.ndarray) -> np.ndarray:
        """λ = −(GGᵀ)⁻¹G F with G = ∇ψ(x)ᵀ: the push along the surface normal(s)."""
        G = self.surface.gradient(x)
        if G.shape[0] == 1:
            g = G[0]
            return np.array([-(g @ F) / (g @ g)])
        return -np.linalg.solve(G @ G.T, G @ F)

    def read(self, force: np.ndarray, x: np.ndarray) -> np.ndarray:
        """λ_meas (m) for the controller; keeps F_meas and its tangential part as attributes."""
        g = self._g
        if g is not None and self._direct and self._every:
            # flat, m = 1, no filter, no delay, quantised: read_vector's operations, inline
            out = np.asarray(force, dtype=float).reshape(3) + self.bias
            if self.noise > 0:
                out = out + self.noise * self._draws.next()
            res = self.resolution
            F = res * (out / res).round()
        else:
            F = self.read_vector(force)
        if g is not None:  # flat, m = 1: the same operations with ∇ψ and g·g computed once
            lam = np.array([-(g @ F) / self._gg])
            self.last_force = F
            self.last_tangential = F + g * lam[0]
            return lam
        lam = self.normal_components(F, x)
        G = self.surface.gradient(x)
        self.last_force = F
        self.last_tangential = F + G.T @ lam  # F − (−Gᵀλ): the part orthogonal to the normal(s)
        return lam

    def describe(self) -> dict[str, Any]:
        return {"noise": self.noise, "resolution": float(self.resolution[0]), "bias": self.bias.tolist(),
                "cutoff": None if self.filter is None else self.filter.cutoff, "delay_samples": self.delay,
                "delay": self.delay * self.T}


# ---------------------------------------------------------------------- actuators
class ActuatorModel:
    """Torque saturation τ_applied = clip(τ, −τ_max, τ_max); every sample's saturation is recorded.

    Parameters
    ----------
    limits
        τ_max (N·m) per joint; ``inf`` = no limit.
    T
        Sample time (s): a saturated sample counts T seconds (the torque is held over it).
    """

    def __init__(self, limits: Any, T: float) -> None:
        lim = np.asarray(limits, dtype=float).reshape(-1)
        if np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ModelError(f"torque limits must be > 0 (got {lim.tolist()})")
        self.limits = lim
        self.T = float(T)
        # compact per-sample record (8 bytes of time + one byte per joint): a long run stays small
        self.times = array("d")
        self._flags = bytearray()

    @property
    def saturated(self) -> np.ndarray:
        """(samples, n) booleans: which joints saturated at each sample."""
        return np.frombuffer(bytes(self._flags), dtype=np.uint8).reshape(-1, self.limits.size).astype(bool)

    def apply(self, t: float, tau: np.ndarray) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        sat = np.abs(tau) > self.limits
        self.times.append(float(t))
        self._flags += sat.astype(np.uint8).tobytes()
        return np.clip(tau, -self.limits, self.limits) if sat.any() else tau

    def report(self, t_from: float | None = None) -> dict[str, Any]:
        """Saturated time over the run and after ``t_from`` (s), total and per joint."""
        n = self.limits.size
        t = np.frombuffer(self.times, dtype=float) if len(self.times) else np.zeros(0)
        S = self.saturated.reshape(-1, n)
        out: dict[str, Any] = {
            "saturated_time": float(S.any(axis=1).sum() * self.T),
            "saturated_time_per_joint": (S.sum(axis=0) * self.T).tolist(),
        }
        if t_from is not None:
            sel = t >= t_from - 1e-12
            Ss = S[sel]
            out["saturated_time_after_transient"] = float(Ss.any(axis=1).sum() * self.T)
            out["saturated_fraction_after_transient"] = float(Ss.any(axis=1).mean()) if len(Ss) else 0.0
        if S.any():
            k = int(np.flatnonzero(S.any(axis=1))[0])
            out["first_saturation"] = {"t": float(t[k]), "joints": (np.flatnonzero(S[k]) + 1).tolist()}
        return out

    def describe(self) -> dict[str, Any]:
        return {"torque_limits": [float(x) for x in self.limits]}


# ---------------------------------------------------------------------- the loop's hook
@dataclass
class SensorSuite:
    """Encoders, force sensor and actuators as one ``sensors=`` object for :func:`forcectl.sim.loop.simulate`.

    Any of the three may be ``None`` (ideal). ``measure`` replaces the plant's ideal measurement,
    ``actuate`` saturates the commanded torque.
    """

    encoder: EncoderModel | None = None
    force: ForceSensorModel | None = None
    actuator: ActuatorModel | None = None
    seed: int | None = None

    def measure(self, t: float, meas: Measurement, truth: PlantState) -> Measurement:
        """What the controller gets at sample t: encoder readings and λ_meas."""
        q = self.encoder.read(meas.q) if self.encoder is not None else meas.q
        if self.force is not None:
            lam = self.force.read(truth.force, truth.x)
        else:
            lam = meas.force
        return Measurement(q=q, force=lam)

    def actuate(self, t: float, tau: np.ndarray) -> np.ndarray:
        """The torque the motors apply for the command τ."""
        return self.actuator.apply(t, tau) if self.actuator is not None else tau

    def metrics(self, t_from: float | None = None) -> dict[str, Any]:
        """Actuator saturation statistics for the run's metrics (empty without an actuator model)."""
        return self.actuator.report(t_from) if self.actuator is not None else {}

    def describe(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "encoder": None if self.encoder is None else self.encoder.describe(),
            "force": None if self.force is None else self.force.describe(),
            "actuator": None if self.actuator is None else self.actuator.describe(),
        }


def make_sensor_suite(sensors: Any, actuators: Any, *, n: int, T: float, surface: Surface,
                      torque_limits: np.ndarray) -> SensorSuite:
    """Build the suite from the scenario's ``sensors`` and ``actuators`` sections (either may be None).

    Parameters
    ----------
    sensors
        A ``SensorsSpec`` (``seed``, ``encoder``, ``force``) or None.
    actuators
        An ``ActuatorsSpec`` (``saturate``, ``torque_limits``) or None.
    n
        Number of joints.
    T
        Controller sample time (s).
    surface
        The real surface (its normals give the normal component of the force).
    torque_limits
        The robot's limits (used when ``actuators.torque_limits`` is not given).

    Raises
    ------
    forcectl.errors.ScenarioError
        Naming the key (``sensors.force.delay``, ``sensors.encoder.resolution``, ...).
    """
    from forcectl.errors import ScenarioError

    enc = frc = act = None
    seed = None
    if sensors is not None:
        seed = int(sensors.seed)
        s_enc, s_frc = np.random.SeedSequence(seed).spawn(2)
        e = sensors.encoder
        try:
            enc = EncoderModel(n, e.resolution, e.noise, np.random.default_rng(s_enc))
        except ModelError as exc:
            raise ScenarioError([("sensors.encoder", str(exc))]) from None
        f = sensors.force
        try:
            d = delay_samples(f.delay, T)
        except ModelError as exc:
            raise ScenarioError([("sensors.force.delay", str(exc))]) from None
        try:
            frc = ForceSensorModel(surface, T, noise=f.noise, resolution=f.resolution, bias=f.bias,
                                   cutoff=f.cutoff, delay=d, rng=np.random.default_rng(s_frc))
        except ModelError as exc:
            raise ScenarioError([("sensors.force", str(exc))]) from None
    if actuators is not None and actuators.saturate:
        lim = actuators.torque_limits if actuators.torque_limits is not None else torque_limits
        try:
            act = ActuatorModel(_vector(lim, n, "torque limits", strict=True, minimum=0.0), T)
        except ModelError as exc:
            raise ScenarioError([("actuators.torque_limits", str(exc))]) from None
    return SensorSuite(encoder=enc, force=frc, actuator=act, seed=seed)
