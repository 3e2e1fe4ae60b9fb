"""User surfaces for the plug-in tests (``surface: {type: custom, class: "plugin_surfaces:..."}``).

They do not subclass forcectl's Surface: the plug-in protocol is duck-typed.
"""
from __future__ import annotations

import numpy as np


class Ellipsoid:
    """Outside of the ellipsoid Σ((x_i − c_i)/a_i)² = 1, ψ = (‖D(x − c)‖ − 1)/s (not a signed distance).

    Gives only ``hessian_vector`` (the term of J̇_φ); the full Hessian is derived by forcectl.
    """

    m = 1

    def __init__(self, center, axes, scale: float = 1.0) -> None:
        self.c = np.asarray(center, dtype=float)
        self.Dinv2 = 1.0 / np.asarray(axes, dtype=float) ** 2
        self.s = float(scale)

    def _r(self, x):
        d = np.asarray(x, dtype=float) - self.c
        return d, float(np.sqrt(d @ (self.Dinv2 * d)))

    def value(self, x):
        return [(self._r(x)[1] - 1.0) * self.s]

    def gradient(self, x):
        d, r = self._r(x)
        return [self.s * self.Dinv2 * d / r]

    def hessian_vector(self, x, v):
        d, r = self._r(x)
        g = self.Dinv2 * d / r
        return [self.s * (self.Dinv2 * v / r - g * (g @ v) / r)]


class TwoPlanesFull:
    """Two planes as a custom, curved-declared surface with a full ``hessian`` (zero): m = 2."""

    m = 2

    def __init__(self, normals, offsets) -> None:
        self.N = np.asarray(normals, dtype=float)
        self.b = np.asarray(offsets, dtype=float)

    def value(self, x):
        return self.N @ x - self.b

    def gradient(self, x):
        return self.N

    def hessian(self, x):
        return np.zeros((2, 3, 3))


class WrongGradient(Ellipsoid):
    """A mistake a user can make: the gradient's sign flipped."""

    def gradient(self, x):
        return [-g for g in super().gradient(x)]
