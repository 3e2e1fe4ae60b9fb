"""The contact force split along the surface: desired force vector and tangential (friction) part.

The force the robot exerts on the surface, in world axes, is F = −Gᵀλ − f_t with G = ∇ψ(x)ᵀ ∈ Rᵐˣ³
the constraint gradients at the contact point (rows; unit rows for a signed-distance surface),
λ ≥ 0 the normal forces (the plant's J_φᵀλ = J_xᵀGᵀλ, docs/method.md §1) and f_t the friction force,
orthogonal to every row of G. Hence

    F_d = −Gᵀλ_d                          the desired force along the *current* normals
    F_t = ‖(I − Gᵀ(GGᵀ)⁻¹G) F‖            the tangential (friction) force magnitude

(on a rigid frictionless plant F_t = 0 up to rounding). Both follow the surface: on a sphere the
normal turns with the contact point, on a corner (m = 2) each plane has its own λ_d.
:class:`ForceSplit` evaluates them per sample (the loop's logger) and :func:`split_forces` for
whole arrays (analysis, figures).
"""
from __future__ import annotations

import math

import numpy as np

from forcectl.task.surfaces import Surface

__all__ = ["ForceSplit", "split_forces", "normals", "tangent_direction"]


class ForceSplit:
    """Per-sample F_d and F_t for one surface (a flat surface's projector is formed once).

    Parameters
    ----------
    surface
        The surface ψ (its ``gradient`` gives G at the contact point).
    """

    def __init__(self, surface: Surface) -> None:
        self.surface = surface
        self.m = int(surface.m)
        self._flat = bool(getattr(surface, "flat", False))
        if self._flat:
            G = np.asarray(surface.gradient(np.zeros(3)), dtype=float).reshape(self.m, 3)
            self._G = G
            self._N = np.eye(3) - _projector(G)  # tangential projector, constant

    def __call__(self, x: np.ndarray, F: np.ndarray, lam_d: np.ndarray) -> tuple[np.ndarray, float]:
        """(F_d, F_t) at contact point ``x`` for the world force ``F`` and the desired normal forces λ_d."""
        if self._flat:
            G, N = self._G, self._N
        else:
            G = np.asarray(self.surface.gradient(x), dtype=float).reshape(self.m, 3)
            N = np.eye(3) - _projector(G)
        F_d = -(G.T @ lam_d)
        v = N @ F
        return F_d, math.sqrt(v.dot(v))  # np.linalg.norm(v) of a vector: the same sqrt(v·v), without its wrapper


def _projector(G: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto the span of the rows of G (3×3)."""
    return G.T @ np.linalg.solve(G @ G.T, G)


def normals(surface: Surface, x: np.ndarray) -> np.ndarray:
    """Unit normals ∇ψᵢ/‖∇ψᵢ‖ at every contact point: shape (N, m, 3) for x of shape (N, 3)."""
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    G = np.stack([np.asarray(surface.gradient(p), dtype=float).reshape(surface.m, 3) for p in x])
    return G / np.linalg.norm(G, axis=2, keepdims=True)


def split_forces(surface: Surface, x: np.ndarray, F: np.ndarray, lam_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F_d, F_t) for arrays: x, F of shape (N, 3), λ_d of shape (N, m); F_d (N, 3), F_t (N,)."""
    s = ForceSplit(surface)
    x, F = np.asarray(x, float).reshape(-1, 3), np.asarray(F, float).reshape(-1, 3)
    lam_d = np.asarray(lam_d, float).reshape(len(x), -1)
    out = [s(xi, Fi, li) for xi, Fi, li in zip(x, F, lam_d)]
    return np.array([o[0] for o in out]).reshape(-1, 3), np.array([o[1] for o in out])


def tangent_direction(G: np.ndarray, v: np.ndarray, v_eps: float) -> np.ndarray:
    """t̂ = v_t / √(‖v_t‖² + v_ε²), v_t = v − Gᵀ(GGᵀ)⁻¹G v: the regularised unit sliding direction of a
    contact-point velocity v on a surface with constraint gradients G (rows), as the plants' contact
    friction f_t = −μλ t̂ uses it (v_ε > 0 keeps it continuous at a stop)."""
    G = np.atleast_2d(np.asarray(G, dtype=float))
    v = np.asarray(v, dtype=float)
    vt = v - G.T @ np.linalg.solve(G @ G.T, G @ v)
    return vt / math.sqrt(float(vt @ vt) + v_eps * v_eps)
