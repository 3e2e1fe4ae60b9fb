"""Offline zero-phase filtering and differentiation of logged encoder readings and torques.

No velocity sensor: q̇ and q̈ come from the encoder readings q_k (quantised) after the run. A
causal filter would delay them against the torque; offline, a zero-phase filter does not:

1. **Low-pass, forward and backward** (``scipy.signal.filtfilt``) with a Butterworth filter of
   order ``order`` and cut-off ``cutoff`` (Hz): the squared magnitude of the Butterworth response,
   no phase, so q_f(t_k) has no delay (the edges are padded by reflection; the first and last
   ``trim`` seconds are dropped by the identification anyway).
2. **Differentiate** q_f with second-order central differences (``numpy.gradient``: zero phase,
   exact for quadratics), twice.
3. **The torques are filtered with the same filter** ("parallel filtering", Gautier): the model
   is linear in the torque, so filtering both sides alike keeps them consistent; what the low-pass
   removes from the motion it removes from the torque too.

The torque is held over each sample [t_k, t_k + T) (zero-order hold), so τ_k is the mean torque
of [t_k, t_k + T), centred at t_k + T/2; the torque centred at t_k is (τ_{k−1} + τ_k)/2
(:func:`centre_held`), the half-sample shift that would otherwise bias the inertial parameters.

Choose ``cutoff`` well above the excitation's highest harmonic and below the Nyquist frequency
1/(2T). The motion under feedback is not only the excitation's band: each Coulomb reversal and the
controller's response to the quantised encoders put content at several hertz into q and τ alike,
and a cut-off that removes it from both sides leaves a residual where the model is nonlinear (the
friction). The noise that encoder quantisation puts into q̈ grows with the cut-off (squared and
more), but at ρ = 1.571e-5 rad it stays far below the torque residual: measured on the A465 test
bed's excitation, the residual per joint is 0.25–0.5 N·m at 2–3 Hz and 0.01–0.03 N·m at 10–15 Hz
(reversals left out). ``forcectl identify`` uses 15 Hz by default.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from forcectl.errors import ModelError

__all__ = ["ZeroPhaseFilter", "centre_held"]


@dataclass(frozen=True)
class ZeroPhaseFilter:
    """Butterworth low-pass applied forward and backward, and central differences.

    Parameters
    ----------
    cutoff
        Cut-off frequency (Hz) of the Butterworth filter (−3 dB of one pass; the forward-backward
        pair is −6 dB there).
    order
        Order of the Butterworth filter (the pair has twice its roll-off).
    """

    cutoff: float = 15.0
    order: int = 4

    def _coefficients(self, T: float) -> tuple[np.ndarray, np.ndarray]:
        nyq = 0.5 / T
        if not (np.isfinite(self.cutoff) and 0 < self.cutoff < nyq):
            raise ModelError(f"filter cutoff {self.cutoff} Hz must be in (0, {nyq:.4g}) Hz (the Nyquist frequency "
                             f"of T = {T:g} s)")
        if not (isinstance(self.order, (int, np.integer)) and 1 <= self.order <= 10):
            raise ModelError(f"filter order must be an integer in [1, 10] (got {self.order})")
        return scipy.signal.butter(int(self.order), self.cutoff / nyq)

    def lowpass(self, x: np.ndarray, T: float) -> np.ndarray:
        """x filtered forward and backward along axis 0 (zero phase)."""
        x = np.asarray(x, dtype=float)
        b, a = self._coefficients(T)
        pad = 3 * max(len(a), len(b))
        if x.shape[0] <= pad:
            raise ModelError(f"{x.shape[0]} samples are too few for the zero-phase filter (needs > {pad})")
        return scipy.signal.filtfilt(b, a, x, axis=0, padtype="odd")

    def derivatives(self, q: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_f, q̇, q̈): the filtered positions and their first and second central differences."""
        qf = self.lowpass(q, T)
        qd = np.gradient(qf, T, axis=0)
        qdd = np.gradient(qd, T, axis=0)
        return qf, qd, qdd


def centre_held(tau: np.ndarray) -> np.ndarray:
    """(τ_{k−1} + τ_k)/2: the zero-order-held torque averaged over [t_k − T/2, t_k + T/2] (τ_0 kept)."""
    tau = np.asarray(tau, dtype=float)
    out = tau.copy()
    out[1:] = 0.5 * (tau[1:] + tau[:-1])
    return out
