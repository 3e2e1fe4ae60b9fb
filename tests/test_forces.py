"""The contact force split along the surface (task/forces.py): F_d = −Gᵀλ_d, the tangential part F_t and the
regularised sliding direction t̂, each against a statement written here without a projector: the component of
F across a unit normal n is n × F; across two planes it is the part along their common line e = n₁ × n₂."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task.forces import ForceSplit, normals, split_forces, tangent_direction
from forcectl.task.surfaces import Cylinder, CustomSurface, Plane, PlaneSet, Sphere

#: two planes 60° apart (a groove whose faces are not at right angles), through the same line
GROOVE = PlaneSet([[0.0, 0.0, 1.0], [0.0, np.sin(np.radians(60.0)), np.cos(np.radians(60.0))]],
                  [[0.5, 0.0, 0.2], [0.5, 0.0, 0.2]])


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def test_flat_split_on_a_tilted_plane_is_the_cross_product():
    plane = Plane([0.3, -1.0, 0.2], [0.6, 0.0, 0.4])
    n = _unit([0.3, -1.0, 0.2])
    split = ForceSplit(plane)
    rng = np.random.default_rng(7)
    for _ in range(5):
        x, F, lam = rng.normal(size=3), rng.normal(scale=20.0, size=3), rng.uniform(1.0, 50.0, 1)
        F_d, F_t = split(x, F, lam)
        np.testing.assert_allclose(F_d, -lam[0] * n, rtol=0, atol=1e-12)
        assert F_t == pytest.approx(np.linalg.norm(np.cross(n, F)), rel=1e-12, abs=1e-12)
        assert isinstance(F_t, float)
    # a force along the normal has no tangential part; one across it only that
    assert split(np.zeros(3), -30.0 * n, np.array([30.0]))[1] < 1e-12
    t = _unit(np.cross(n, [0.0, 0.0, 1.0]))
    assert split(np.zeros(3), 4.0 * t - 30.0 * n, np.array([30.0]))[1] == pytest.approx(4.0, rel=1e-12)


def test_flat_split_on_two_planes_not_at_right_angles_keeps_the_part_along_their_line():
    n1, n2 = GROOVE.planes[0].normal, GROOVE.planes[1].normal
    assert abs(n1 @ n2 - 0.5) < 1e-12  # 60°: G Gᵀ is not the identity
    e = _unit(np.cross(n1, n2))  # the groove's line: the only tangential direction of m = 2
    split = ForceSplit(GROOVE)
    rng = np.random.default_rng(8)
    for _ in range(5):
        x, F, lam = rng.normal(size=3), rng.normal(scale=20.0, size=3), rng.uniform(1.0, 50.0, 2)
        F_d, F_t = split(x, F, lam)
        np.testing.assert_allclose(F_d, -(lam[0] * n1 + lam[1] * n2), rtol=0, atol=1e-12)
        assert F_t == pytest.approx(abs(F @ e), rel=1e-12, abs=1e-12)
    # any combination of the two normals is normal force only
    assert split(np.zeros(3), -12.0 * n1 - 7.0 * n2, np.array([12.0, 7.0]))[1] < 1e-12


@pytest.mark.parametrize("surface, normal", [
    (Sphere([0.5, 0.1, 0.3], 0.2), lambda x: _unit(x - np.array([0.5, 0.1, 0.3]))),
    (Sphere([0.5, 0.1, 0.3], 0.2, outside=False), lambda x: -_unit(x - np.array([0.5, 0.1, 0.3]))),
    (Cylinder([0.6, 0.0, 0.3], [0.0, 0.0, 1.0], 0.1),
     lambda x: _unit(np.array([x[0] - 0.6, x[1], 0.0]))),
], ids=["ball", "bowl", "post"])
def test_curved_split_follows_the_normal_at_the_contact_point(surface, normal):
    """On a sphere or a cylinder the normal turns with x: F_d = −λ_d n(x), F_t = ‖n(x) × F‖."""
    split = ForceSplit(surface)
    rng = np.random.default_rng(9)
    for _ in range(5):
        x = np.array([0.5, 0.1, 0.3]) + rng.normal(scale=0.2, size=3)
        F, lam = rng.normal(scale=20.0, size=3), rng.uniform(1.0, 50.0, 1)
        n = normal(x)
        F_d, F_t = split(x, F, lam)
        np.testing.assert_allclose(F_d, -lam[0] * n, rtol=0, atol=1e-12)
        assert F_t == pytest.approx(np.linalg.norm(np.cross(n, F)), rel=1e-10, abs=1e-12)


def test_split_with_a_gradient_that_is_not_unit_length():
    """ψ of the plug-in ellipsoid is not a signed distance (‖∇ψ‖ ≠ 1): F_d = −λ_d∇ψ as given, F_t still the part of
    F across the unit normal."""
    ell = CustomSurface("plugin_surfaces:Ellipsoid", {"center": [0.8, 0.0, 0.5], "axes": [0.2, 0.3, 0.1],
                                                      "scale": 0.5})
    split = ForceSplit(ell)
    for x in ([1.05, 0.1, 0.52], [0.8, 0.35, 0.6], [0.7, -0.1, 0.3]):
        x = np.array(x)
        d = x - np.array([0.8, 0.0, 0.5])
        D2 = 1.0 / np.array([0.2, 0.3, 0.1]) ** 2
        g = 0.5 * D2 * d / np.sqrt(d @ (D2 * d))  # ∇ψ written out
        assert abs(np.linalg.norm(g) - 1.0) > 0.5
        F, lam = np.array([3.0, -20.0, 7.0]), np.array([25.0])
        F_d, F_t = split(x, F, lam)
        np.testing.assert_allclose(F_d, -25.0 * g, rtol=1e-12)
        assert F_t == pytest.approx(np.linalg.norm(np.cross(_unit(g), F)), rel=1e-10)
        nrm = normals(ell, x)
        assert nrm.shape == (1, 1, 3)
        np.testing.assert_allclose(nrm[0, 0], _unit(g), rtol=1e-12)


def test_split_forces_of_arrays_is_the_split_of_each_sample():
    rng = np.random.default_rng(10)
    N = 6
    x, F, lam = rng.normal(size=(N, 3)), rng.normal(scale=20.0, size=(N, 3)), rng.uniform(1.0, 50.0, (N, 2))
    F_d, F_t = split_forces(GROOVE, x, F, lam)
    assert F_d.shape == (N, 3) and F_t.shape == (N,)
    e = _unit(np.cross(GROOVE.planes[0].normal, GROOVE.planes[1].normal))
    np.testing.assert_allclose(F_d, -(lam[:, :1] * GROOVE.planes[0].normal + lam[:, 1:] * GROOVE.planes[1].normal),
                               atol=1e-12)
    np.testing.assert_allclose(F_t, np.abs(F @ e), atol=1e-12)
    # m = 1 with λ_d as a flat vector of N values, on a curved surface
    ball = Sphere([0.0, 0.0, 0.0], 1.0)
    F_d, F_t = split_forces(ball, x, F, lam[:, 0])
    n = x / np.linalg.norm(x, axis=1, keepdims=True)
    np.testing.assert_allclose(F_d, -lam[:, :1] * n, atol=1e-12)
    np.testing.assert_allclose(F_t, np.linalg.norm(np.cross(n, F), axis=1), atol=1e-12)
    # the normals of every sample: (N, m, 3), unit rows
    nrm = normals(GROOVE, x)
    assert nrm.shape == (N, 2, 3)
    np.testing.assert_allclose(nrm[:, 0], np.broadcast_to(GROOVE.planes[0].normal, (N, 3)), atol=1e-15)
    np.testing.assert_allclose(nrm[:, 1], np.broadcast_to(GROOVE.planes[1].normal, (N, 3)), atol=1e-15)


def test_tangent_direction_is_the_regularised_unit_sliding_direction():
    """t̂ = v_t / √(‖v_t‖² + v_ε²) with v_t the velocity minus its normal part, for a normal of any length."""
    n = _unit([0.2, -0.4, 1.0])
    v = np.array([0.03, 0.01, -0.02])
    v_t = v - (v @ n) * n
    eps = 1e-3
    for G in (n, 2.5 * n, [2.5 * n]):  # a 1-D row, a row of length 2.5, a 1 × 3 matrix
        t_hat = tangent_direction(np.asarray(G), v, eps)
        np.testing.assert_allclose(t_hat, v_t / np.sqrt(v_t @ v_t + eps ** 2), rtol=0, atol=1e-12)
    # at rest on the surface or moving along the normal: no direction
    np.testing.assert_allclose(tangent_direction(n, 0.05 * n, eps), 0.0, atol=1e-12)
    # sliding fast compared with v_ε: a unit vector; slowly: ‖t̂‖ ≈ ‖v_t‖/v_ε
    assert np.linalg.norm(tangent_direction(n, v, 1e-9)) == pytest.approx(1.0, rel=1e-12)
    slow = 1e-6 * v
    assert np.linalg.norm(tangent_direction(n, slow, eps)) == pytest.approx(1e-6 * np.linalg.norm(v_t) / eps,
                                                                           rel=1e-6)
    # two planes at 60°: only the part along their line is left
    G = np.vstack([GROOVE.planes[0].normal, 3.0 * GROOVE.planes[1].normal])
    e = _unit(np.cross(G[0], G[1]))
    v_t = (v @ e) * e
    np.testing.assert_allclose(tangent_direction(G, v, eps), v_t / np.sqrt(v_t @ v_t + eps ** 2), rtol=0, atol=1e-12)
