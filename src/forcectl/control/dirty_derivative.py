"""Dirty-derivative baseline: the hybrid law (22) with a first-order filtered derivative of q.

The "dirty derivative" is the derivative through a first-order low-pass,
G(s) = ω_c s / (s + ω_c), ω_c = 2π f_c. Discretised at the sample time T by matching the pole
(z = e^{−ω_c T}), it is the backward difference passed through a discrete first-order filter::

    α    = exp(−ω_c T)
    v_k  = α v_{k−1} + (1 − α) (q_k − q_{k−1}) / T          (v_0 = the initial estimate)

It has unit gain on ramps (a constant velocity is estimated exactly once the filter has
settled), reduces to the backward difference as f_c → ∞, and trades the quantisation noise
δ/T of the backward difference for a lag of about 1/ω_c. v_k takes the place of q̇_o and q̇̂ in
(9), (19), (22) with q̂ = q (see :mod:`forcectl.control.hybrid_law`).

Parameters: Λ, K_R, k_f, ξ, β as :class:`~forcectl.control.hybrid_law.HybridGains` (the
scenario's paper gains under ``forcectl compare``) and the cut-off f_c. Default f_c = 10 Hz,
tuned on the A465 reference at T = 7 ms (Nyquist 71 Hz): the filter's lag 1/ω_c = 16 ms is a
third of the law's time constant 1/Λ = 50 ms, and the A465's encoder quantisation (1.571e-5 rad)
is attenuated. Measured on ``a465-paper`` (15–25 s, quantised encoders) the choice trades
tracking against chatter: f_c = 5 / 10 / 20 / 40 Hz gave RMS ‖x − x_d‖ = 4.4 / 3.2 / 2.7 /
2.7 µm and torque variation 3.8 / 6.0 / 10.0 / 14.8 N·m/s; on the exact model all converge.

:class:`DirtyDerivative` is also the velocity estimator of the impedance and parallel baselines.
"""
from __future__ import annotations

import math

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.hybrid_law import ForceRef, GivenVelocityHybridController, HybridGains, JointRef

__all__ = ["DEFAULT_CUTOFF_HZ", "DirtyDerivative", "DirtyDerivativeController"]

#: default cut-off (Hz), tuned on the A465 reference (``a465-paper``, T = 7 ms)
DEFAULT_CUTOFF_HZ = 10.0


class DirtyDerivative:
    """Filtered derivative v_k = α v_{k−1} + (1 − α)(q_k − q_{k−1})/T, α = exp(−2π f_c T).

    Parameters
    ----------
    T
        Sample time (s).
    cutoff_hz
        Cut-off frequency f_c of the first-order filter (Hz).
    v0
        Estimate at the first sample (rad/s); it is also the filter's initial state.
    """

    def __init__(self, T: float, cutoff_hz: float, v0: np.ndarray) -> None:
        if not (T > 0 and math.isfinite(T)):
            raise ModelError(f"sample time T must be positive, got {T}")
        if not (cutoff_hz > 0 and math.isfinite(cutoff_hz)):
            raise ModelError(f"dirty-derivative cut-off must be a positive frequency in Hz, got {cutoff_hz}")
        self.T = float(T)
        self.cutoff_hz = float(cutoff_hz)
        self.alpha = math.exp(-2.0 * math.pi * self.cutoff_hz * self.T)
        self._v = np.array(v0, dtype=float)
        self._q_prev: np.ndarray | None = None

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.array(q, dtype=float)
        if self._q_prev is not None:
            self._v = self.alpha * self._v + (1.0 - self.alpha) * (q - self._q_prev) / self.T
        self._q_prev = q
        return self._v.copy()


class DirtyDerivativeController(GivenVelocityHybridController):
    """The hybrid law (22) with q̂ = q and q̇_o = q̇̂ = the dirty derivative of q.

    Parameters
    ----------
    robot, constraint, joint_reference, force_reference, gains, T
        As for :class:`~forcectl.control.hybrid_law.GivenVelocityHybridController`.
    cutoff_hz
        Cut-off f_c of the filtered derivative (Hz); default :data:`DEFAULT_CUTOFF_HZ`.
    qdot0
        Initial velocity estimate (default 0: the robot starts at rest).
    """

    name = "dirty_derivative"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        joint_reference: JointRef,
        force_reference: ForceRef | None,
        gains: HybridGains,
        T: float,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        qdot0: np.ndarray | None = None,
    ) -> None:
        super().__init__(robot, constraint, joint_reference, force_reference, gains, T)
        self.estimator = DirtyDerivative(self.T, cutoff_hz, np.zeros(self.n) if qdot0 is None else qdot0)

    def _velocity(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        return self.estimator(q_measured)
