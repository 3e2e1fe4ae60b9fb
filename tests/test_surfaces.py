"""Constraint quantities of docs/method.md §1 and Property 2.5 against finite differences and identities."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task.surfaces import Constraint, Plane, Sphere

from conftest import random_config

EPS = 1e-6


def _cases(request):
    return request.getfixturevalue("a465"), request.getfixturevalue("planar")


@pytest.fixture(params=["a465-plane", "a465-sphere", "planar-line", "a465-two-planes"])
def constraint(request, a465, planar):
    if request.param == "a465-plane":
        return Constraint(a465, Plane([-1, 0, 0], [0.626, 0, 0]))
    if request.param == "a465-sphere":
        return Constraint(a465, Sphere([0.9, 0.1, 0.6], 0.2))
    if request.param == "a465-two-planes":
        return Constraint(a465, _TwoPlanes())
    return Constraint(planar, Plane([-1, 0, 0], [0.5, 0, 0]))


class _TwoPlanes(Plane):
    """An m = 2 surface (a corner line) to exercise the general-m code paths."""

    m = 2
    flat = True

    def __init__(self):
        super().__init__([-1, 0, 0], [0.6, 0, 0])
        self._G = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        self._off = np.array([-0.6, -0.55])
        self._Hs = np.zeros((2, 3, 3))

    def value(self, x):
        return self._G @ x - self._off

    def gradient(self, x):
        return self._G

    def hessian(self, x):
        return self._Hs


def test_plane_signed_distance_convention():
    """ψ = b − x for the paper's wall: > 0 on the robot's side x < b, ∇ψ toward the robot."""
    p = Plane([-1, 0, 0], [0.626, 0, 0])
    assert p.value(np.array([0.5, 0.3, 0.2]))[0] == pytest.approx(0.126)
    assert p.value(np.array([0.7, 0, 0]))[0] < 0
    assert np.allclose(p.gradient(np.zeros(3)), [[-1, 0, 0]])
    t = p.tangent_basis()
    assert np.allclose(t @ p.normal, 0) and np.allclose(t @ t.T, np.eye(2))


def test_surface_gradients_against_finite_differences(rng):
    s = Sphere([0.2, -0.1, 0.4], 0.3)
    x = np.array([0.5, 0.1, 0.2])
    g = np.array([(s.value(x + EPS * e) - s.value(x - EPS * e))[0] / (2 * EPS) for e in np.eye(3)])
    assert np.allclose(s.gradient(x)[0], g, atol=1e-8)
    Hfd = np.column_stack([(s.gradient(x + EPS * e) - s.gradient(x - EPS * e))[0] / (2 * EPS) for e in np.eye(3)])
    assert np.allclose(s.hessian(x)[0], Hfd, atol=1e-7)


def test_jacobian_against_finite_differences(constraint, rng):
    r = constraint.robot
    for _ in range(8):
        q = random_config(r, rng)
        Jfd = np.column_stack([(constraint.phi(q + EPS * e) - constraint.phi(q - EPS * e)) / (2 * EPS)
                               for e in np.eye(r.n)])
        assert np.abs(constraint.jacobian(q) - Jfd).max() < 1e-8


def test_jacobian_dot_against_finite_differences(constraint, rng):
    r = constraint.robot
    for _ in range(8):
        q, w = random_config(r, rng), rng.normal(size=r.n)
        fd = (constraint.jacobian(q + EPS * w) - constraint.jacobian(q - EPS * w)) / (2 * EPS)
        assert np.abs(constraint.jacobian_dot(q, w) - fd).max() < 1e-7


def test_projector_identities(constraint, rng):
    """Q J⁺ = 0, J_φ Q = 0, rank Q = n − m, Q idempotent and symmetric, J_φ J⁺ = I."""
    r, m = constraint.robot, constraint.m
    for _ in range(8):
        q = random_config(r, rng)
        J, Jp, Q = constraint.jacobian(q), constraint.pinv(q), constraint.projector(q)
        assert np.abs(Q @ Jp).max() < 1e-12
        assert np.abs(J @ Q).max() < 1e-12
        assert np.abs(J @ Jp - np.eye(m)).max() < 1e-12
        assert np.abs(Q @ Q - Q).max() < 1e-12 and np.abs(Q - Q.T).max() < 1e-12
        assert np.linalg.matrix_rank(Q, tol=1e-9) == r.n - m


def test_pinv_dot_and_projector_dot_against_finite_differences(constraint, rng):
    r = constraint.robot
    for _ in range(8):
        q, w = random_config(r, rng), rng.normal(size=r.n)
        fd_p = (constraint.pinv(q + EPS * w) - constraint.pinv(q - EPS * w)) / (2 * EPS)
        fd_q = (constraint.projector(q + EPS * w) - constraint.projector(q - EPS * w)) / (2 * EPS)
        assert np.abs(constraint.pinv_dot(q, w) - fd_p).max() < 1e-6
        assert np.abs(constraint.projector_dot(q, w) - fd_q).max() < 1e-6


def test_terms_agree_with_single_quantities(constraint, rng):
    r = constraint.robot
    q, w = random_config(r, rng), rng.normal(size=r.n)
    t = constraint.terms(q, w)
    assert np.allclose(t.phi, constraint.phi(q)) and np.allclose(t.J, constraint.jacobian(q))
    assert np.allclose(t.Jdot, constraint.jacobian_dot(q, w)) and np.allclose(t.Jpinv, constraint.pinv(q))
