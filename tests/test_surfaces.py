"""Constraint quantities of docs/method.md §1 and Property 2.5 against finite differences and identities."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.task.surfaces import Constraint, Plane, Sphere

from conftest import random_config
from forcectl.errors import ModelError
from forcectl.task.surfaces import PlaneSet, make_surface
import re
import sys
import plugin_surfaces
from forcectl.task.surfaces import Cylinder, CustomSurface, load_plugin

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


# --------------------------- planes, spheres, plane sets and the constraint's terms, value by value
Q0 = np.array([0.1, 0.55, 1.0])


# ------------------------------------------------------------------------------------ surfaces
def test_plane_normalises_its_normal_and_keeps_its_point():
    p = Plane([-2.0, 0.0, 0.0], [0.626, 0.1, -0.2])
    assert np.allclose(p.normal, [-1, 0, 0], rtol=0, atol=1e-15)
    assert p.value(np.array([0.5, 3.0, 4.0]))[0] == pytest.approx(0.126, rel=1e-14)
    assert np.array_equal(p.point, [0.626, 0.1, -0.2]) and p.offset == pytest.approx(-0.626)
    assert p.gradient(np.zeros(3)).shape == (1, 3) and p.hessian(np.zeros(3)).shape == (1, 3, 3)
    assert not p.hessian(np.zeros(3)).any()
    with pytest.raises(ModelError, match=r"^plane normal must be non-zero$"):
        Plane([1e-13, 0, 0], [0, 0, 0])
    Plane([1e-11, 0, 0], [0, 0, 0])  # small but not degenerate: normalised
    with pytest.raises(Exception):
        Plane([1.0, 0.0], [0, 0, 0])  # not a 3-vector


@pytest.mark.parametrize("normal", [[-1, 0, 0], [0, 0, 1], [0.1, 0.2, -0.97], [0.3, -0.5, 0.4], [0, 1, 0]])
def test_plane_tangent_basis_is_orthonormal_and_right_handed(normal):
    p = Plane(normal, [0, 0, 0])
    t = p.tangent_basis()
    assert t.shape == (2, 3)
    assert np.allclose(t @ t.T, np.eye(2), atol=1e-14)
    assert np.allclose(t @ p.normal, 0, atol=1e-14)
    assert np.allclose(np.cross(t[0], t[1]), p.normal, atol=1e-14)  # (t1, t2, n) right-handed


def test_sphere_sign_value_gradient_hessian():
    c = np.array([0.8, 0.1, 0.6])
    out, inn = Sphere(c, 0.2), Sphere(c, 0.2, outside=False)
    x = c + np.array([0.3, 0.0, 0.4])  # distance 0.5
    assert out.value(x)[0] == pytest.approx(0.3) and inn.value(x)[0] == pytest.approx(-0.3)
    assert np.allclose(out.gradient(x), [[0.6, 0, 0.8]]) and np.allclose(inn.gradient(x), [[-0.6, 0, -0.8]])
    Hs = out.hessian(x)[0]
    assert np.allclose(Hs, (np.eye(3) - np.outer([0.6, 0, 0.8], [0.6, 0, 0.8])) / 0.5)
    assert np.allclose(inn.hessian(x)[0], -Hs)
    assert out.radius == 0.2 and np.array_equal(out.center, c) and not out.flat
    with pytest.raises(ModelError, match=r"^sphere radius must be positive$"):
        Sphere(c, 0.0)
    with pytest.raises(ModelError, match=r"^sphere radius must be positive$"):
        Sphere(c, -0.1)


def test_plane_set_rows_and_errors():
    s = PlaneSet([[-2, 0, 0], [0, 0, -1]], [[0.6, 0, 0], [0, 0, 0.55]])
    assert s.m == 2 and s.flat
    x = np.array([0.5, 0.2, 0.5])
    assert np.allclose(s.value(x), [0.1, 0.05])
    assert np.allclose(s.gradient(x), [[-1, 0, 0], [0, 0, -1]])
    assert s.hessian(x).shape == (2, 3, 3) and not s.hessian(x).any()
    with pytest.raises(ModelError, match=r"^plane set: give as many points as normals \(at least one\)$"):
        PlaneSet([[-1, 0, 0]], [[0.6, 0, 0], [0, 0, 0.5]])
    with pytest.raises(ModelError, match=r"^plane set: give as many points as normals \(at least one\)$"):
        PlaneSet([], [])


@pytest.mark.parametrize("surface", [Plane([-0.9, 0.2, 0.1], [0.6, 0.0, 0.0]),
                                     Sphere([0.8, 0.1, 0.6], 0.2), Sphere([0.8, 0.1, 0.6], 0.2, outside=False),
                                     PlaneSet([[-1, 0, 0], [0, 0, -1]], [[0.6, 0, 0], [0, 0, 0.55]])],
                         ids=["plane", "sphere", "sphere-inside", "planes"])
def test_describe_round_trips_through_make_surface(surface):
    d = surface.describe()
    s2 = make_surface(d)
    assert type(s2) is type(surface) and s2.describe() == d and s2.m == surface.m
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.uniform(-1, 1, 3)
        assert np.allclose(s2.value(x), surface.value(x), rtol=0, atol=1e-15)
        assert np.allclose(s2.gradient(x), surface.gradient(x), rtol=0, atol=1e-15)
    expected_keys = {"plane": {"type", "normal", "point"}, "sphere": {"type", "center", "radius", "outside"},
                     "planes": {"type", "normals", "points"}}[d["type"]]
    assert set(d) == expected_keys


def test_make_surface_literal_specs_and_unknown_type():
    p = make_surface({"normal": [-1, 0, 0], "point": [0.626, 0, 0]})  # type defaults to plane
    assert isinstance(p, Plane) and p.value(np.zeros(3))[0] == pytest.approx(0.626)
    s = make_surface({"type": "sphere", "center": [0, 0, 0], "radius": 1.0})
    assert isinstance(s, Sphere) and s.sign == 1.0
    s = make_surface({"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "outside": False})
    assert s.sign == -1.0
    ps = make_surface({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0]], "points": [[0, 0, 0], [0, 1, 0]]})
    assert isinstance(ps, PlaneSet) and ps.m == 2
    with pytest.raises(ModelError, match=r"^unknown surface type 'cube'; known: "):
        make_surface({"type": "cube"})


def test_constraint_terms_agree_with_single_quantities(a465):
    for surf in (Sphere([0.85, 0.05, 0.58], 0.22), PlaneSet([[-1, 0.1, 0], [0.15, -0.05, -1]],
                                                           [[0.62, 0, 0], [0, 0, 0.6]])):
        con = Constraint(a465, surf)
        w = np.array([0.3, -0.7, 0.2])
        t = con.terms(Q0, w)
        assert np.allclose(t.x, a465.contact_point(Q0)) and np.allclose(t.Jx, a465.contact_jacobian(Q0))
        assert np.allclose(t.phi, con.phi(Q0)) and np.allclose(t.J, con.jacobian(Q0))
        assert np.allclose(t.Jdot, con.jacobian_dot(Q0, w))
        assert np.allclose(t.Ainv, np.linalg.inv(t.J @ t.J.T)) and np.allclose(t.Jpinv, con.pinv(Q0))
        assert np.allclose(con.projector(Q0) @ con.pinv(Q0), 0, atol=1e-12)


def test_surface_parameters_are_float_3_vectors_whatever_the_input():
    """Integer or nested (1×3) input gives float 3-vectors (the reshape(3) and dtype=float of the constructors)."""
    p = Plane([[-1, 0, 0]], [[1, 2, 3]])
    assert p.normal.shape == (3,) and p.point.shape == (3,) and p.point.dtype == float
    assert p.value(np.zeros(3)).shape == (1,)
    s = Sphere([[1, 2, 3]], 1)
    assert s.center.shape == (3,) and s.center.dtype == float and s.value(np.zeros(3)).shape == (1,)



# ------------------------------------------ the cylinder, the plug-in loader and the custom surface
def _err(fn, message: str):
    with pytest.raises(ModelError, match="^" + re.escape(message) + "$"):
        fn()


# --------------------------------------------------------------------------- cylinder
def test_cylinder_at_a_3_4_5_point():
    """Axis z through (1, 2, 0) (given as (0, 0, 2), not unit), radius 2: at x = (4, 6, 7) the radial part is
    d⊥ = (3, 4, 0), |d⊥| = 5, u = (0.6, 0.8, 0); ψ = ±(5 − 2), ∇ψ = ±u, ∇²ψ = ±(P − uuᵀ)/5 with P = diag(1, 1, 0)."""
    post = Cylinder([1, 2, 0], [0, 0, 2], 2)
    bore = Cylinder([1, 2, 0], [0, 0, 2], 2, outside=False)
    assert post.axis.tolist() == [0.0, 0.0, 1.0] and post.point.tolist() == [1.0, 2.0, 0.0]
    assert post.point.dtype == float and type(post.radius) is float and post.radius == 2.0
    assert post.sign == 1.0 and bore.sign == -1.0
    assert np.array_equal(post._P, np.diag([1.0, 1.0, 0.0]))
    x = np.array([4, 6, 7])
    H = np.array([[0.128, -0.096, 0.0], [-0.096, 0.072, 0.0], [0.0, 0.0, 0.0]])  # ((1, 1, 0) − uuᵀ)/5
    Hv = np.array([-0.064, 0.048, 0.0])  # v = (1, 2, 3): (Pv − u(u·v))/5 = ((1, 2, 0) − 2.2u)/5
    for s, surf in ((1.0, post), (-1.0, bore)):
        assert surf.value(x).shape == (1,) and surf.value(x)[0] == pytest.approx(s * 3.0, abs=1e-15)
        assert surf.gradient(x).shape == (1, 3)
        assert np.abs(surf.gradient(x) - s * np.array([[0.6, 0.8, 0.0]])).max() < 1e-15
        assert surf.hessian(x).shape == (1, 3, 3) and np.abs(surf.hessian(x)[0] - s * H).max() < 1e-15
        v = np.array([1, 2, 3])
        assert surf.hessian_vector(x, v).shape == (1, 3)
        assert np.abs(surf.hessian_vector(x, v)[0] - s * Hv).max() < 1e-15
    # a tilted axis: the distance along the axis does not count
    tilted = Cylinder([0, 0, 0], [1, 0, 1], 0.5)
    a = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    y = 3.0 * a + np.array([0.0, 2.0, 0.0])
    assert tilted.value(y)[0] == pytest.approx(1.5, abs=1e-14)
    assert np.abs(tilted.gradient(y)[0] - [0.0, 1.0, 0.0]).max() < 1e-14
    assert tilted.describe() == {"type": "cylinder", "point": [0.0, 0.0, 0.0], "axis": pytest.approx(a.tolist()),
                                 "radius": 0.5, "outside": True}
    assert bore.describe() == {"type": "cylinder", "point": [1.0, 2.0, 0.0], "axis": [0.0, 0.0, 1.0],
                               "radius": 2.0, "outside": False}


def test_cylinder_errors_and_make_surface():
    _err(lambda: Cylinder([0, 0, 0], [0, 0, 0], 1.0), "cylinder axis must be non-zero")
    _err(lambda: Cylinder([0, 0, 0], [0, 0, 1e-13], 1.0), "cylinder axis must be non-zero")
    assert Cylinder([0, 0, 0], [0, 0, 1e-11], 1.0).axis.tolist() == [0.0, 0.0, 1.0]
    for r in (0.0, -1.0, float("nan")):
        _err(lambda r=r: Cylinder([0, 0, 0], [0, 0, 1], r), "cylinder radius must be positive")
    spec = {"type": "cylinder", "point": [1.0, 2.0, 0.0], "axis": [0.0, 0.0, 1.0], "radius": 2.0}
    c = make_surface(spec)
    assert isinstance(c, Cylinder) and c.describe() == {**spec, "outside": True}  # outside by default
    c = make_surface({**spec, "outside": False})
    assert c.describe() == {**spec, "outside": False}
    assert make_surface(c.describe()).describe() == c.describe()
    _err(lambda: make_surface({"type": "torus"}),
         "unknown surface type 'torus'; known: plane, sphere, planes, cylinder, custom")
    assert isinstance(make_surface({"normal": [1, 0, 0], "point": [0, 0, 0]}), Plane)  # type defaults to plane
    s = make_surface({"type": "sphere", "center": [0, 0, 0], "radius": 1.0})
    assert isinstance(s, Sphere) and s.describe()["outside"] is True
    assert isinstance(make_surface({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0]],
                                    "points": [[0, 0, 0], [0, 0, 0]]}), PlaneSet)


# --------------------------------------------------------------------------- the plug-in loader
def test_load_plugin_names_and_files(tmp_path, monkeypatch):
    assert load_plugin("plugin_surfaces:Ellipsoid") is plugin_surfaces.Ellipsoid
    assert load_plugin("  plugin_surfaces : Ellipsoid ") is plugin_surfaces.Ellipsoid  # spaces stripped
    for bad in ("plugin_surfaces.Ellipsoid", ":Ellipsoid", "plugin_surfaces:", " : "):
        _err(lambda bad=bad: load_plugin(bad), f"{bad!r}: give the class as 'module:Class' or 'file.py:Class'")
    _err(lambda: load_plugin(5), "5: give the class as 'module:Class' or 'file.py:Class'")
    _err(lambda: load_plugin("plugin_surfaces:Nope"), "'plugin_surfaces:Nope': module 'plugin_surfaces' has no class 'Nope'")
    _err(lambda: load_plugin("plugin_surfaces:np"), "'plugin_surfaces:np': module 'plugin_surfaces' has no class 'np'")
    _err(lambda: load_plugin("no_such_mod_k:X"), "'no_such_mod_k:X': cannot import module 'no_such_mod_k' (No module "
                                                 "named 'no_such_mod_k'); is it on PYTHONPATH?")
    (tmp_path / "boom_mod_k.py").write_text("raise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    _err(lambda: load_plugin("boom_mod_k:X"), "'boom_mod_k:X': importing 'boom_mod_k' failed: RuntimeError: boom")
    sys.modules.pop("boom_mod_k", None)
    # files: relative to base_dir, else to the working directory; absolute as given
    sub = tmp_path / "shapes"
    sub.mkdir()
    (sub / "wall_k.py").write_text("class Wall:\n    flat = True\n    k = 1\n")
    (sub / "bad_k.py").write_text("x = 1 / 0\n")
    assert load_plugin("wall_k.py:Wall", sub).k == 1
    assert load_plugin(f"{sub / 'wall_k.py'}:Wall", tmp_path / "elsewhere").k == 1
    monkeypatch.chdir(sub)
    assert load_plugin("wall_k.py:Wall").k == 1
    monkeypatch.chdir(tmp_path)
    _err(lambda: load_plugin("wall_k.py:Wall"), "'wall_k.py:Wall': no file 'wall_k.py'")
    _err(lambda: load_plugin("wall_k.py:Wall", tmp_path / "nowhere"),
         f"'wall_k.py:Wall': no file {str(tmp_path / 'nowhere' / 'wall_k.py')!r}")
    _err(lambda: load_plugin("bad_k.py:X", sub),
         f"'bad_k.py:X': importing {str(sub / 'bad_k.py')!r} failed: ZeroDivisionError: division by zero")
    _err(lambda: load_plugin("wall_k.py:Door", sub), "'wall_k.py:Door': module 'wall_k.py' has no class 'Door'")
    # two files of the same name in two folders are two modules
    other = tmp_path / "other"
    other.mkdir()
    (other / "wall_k.py").write_text("class Wall:\n    k = 2\n")
    assert load_plugin("wall_k.py:Wall", other).k == 2 and load_plugin("wall_k.py:Wall", sub).k == 1


# --------------------------------------------------------------------------- the custom surface
class _Skew:
    """Only ∇²ψ[v] = M v with a non-symmetric M (not a real Hessian: it tells the stacking axis)."""

    M = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]])

    def value(self, x):
        return [float(x[0])]

    def gradient(self, x):
        return [[1.0, 0.0, 0.0]]

    def hessian_vector(self, x, v):
        return [self.M @ v]


class _FullH:
    m = 2

    def value(self, x):
        return [x[0] ** 2, x[1]]

    def gradient(self, x):
        return [[2 * x[0], 0, 0], [0, 1, 0]]

    def hessian(self, x):
        return [[[2, 0, 0], [0, 0, 0], [0, 0, 0]], np.zeros((3, 3))]


def _plugin(tmp_path, text: str, name: str = "user_k") -> str:
    (tmp_path / f"{name}.py").write_text(text)
    return f"{name}.py"


def test_custom_surface_construction_errors(tmp_path):
    with pytest.raises(ModelError) as ei:
        CustomSurface("plugin_surfaces:Ellipsoid", {"radius": 1, "axes": 2})
    try:
        plugin_surfaces.Ellipsoid(radius=1, axes=2)
    except TypeError as exc:
        why = f"TypeError: {exc}"
    assert str(ei.value) == f"'plugin_surfaces:Ellipsoid': Ellipsoid(**params) failed with params ['axes', 'radius']: {why}"
    f = _plugin(tmp_path, "class NoValue:\n    def gradient(self, x):\n        return [[0, 0, 1]]\n"
                          "class NoGrad:\n    gradient = 3\n    def value(self, x):\n        return [0]\n"
                          "class Curved:\n    def value(self, x):\n        return [x[2]]\n"
                          "    def gradient(self, x):\n        return [[0, 0, 1]]\n"
                          "class M0(Curved):\n    flat = True\n    m = 0\n"
                          "class MBool(M0):\n    m = True\n"
                          "class MFloat(M0):\n    m = 2.0\n"
                          "class MStr(M0):\n    m = '2'\n"
                          "class MNp(M0):\n    import numpy\n    m = numpy.int64(2)\n")
    _err(lambda: CustomSurface(f + ":NoValue", base_dir=tmp_path),
         f"'{f}:NoValue': the surface class needs a method value(x)")
    _err(lambda: CustomSurface(f + ":NoGrad", base_dir=tmp_path),
         f"'{f}:NoGrad': the surface class needs a method gradient(x)")
    _err(lambda: CustomSurface(f + ":Curved", base_dir=tmp_path),
         f"'{f}:Curved': a curved surface needs hessian(x) or hessian_vector(x, v) (or declare flat = True)")
    for cls, shown in (("M0", "0"), ("MBool", "True"), ("MFloat", "2.0"), ("MStr", "'2'")):
        _err(lambda cls=cls: CustomSurface(f"{f}:{cls}", base_dir=tmp_path),
             f"'{f}:{cls}': m must be a positive integer (got {shown})")
    s = CustomSurface(f + ":MNp", base_dir=tmp_path)
    assert s.m == 2 and type(s.m) is int and s._zH.shape == (2, 3, 3)
    assert s.flat is True and s.target == f + ":MNp" and s.params == {}


def test_custom_surface_derives_the_missing_hessian_form():
    params = {"center": [0.8, 0.0, 0.5], "axes": [0.2, 0.3, 0.1], "scale": 0.5}
    s = CustomSurface("plugin_surfaces:Ellipsoid", params)
    params["scale"] = 9.0  # the caller's dict is copied
    assert s.params == {"center": [0.8, 0.0, 0.5], "axes": [0.2, 0.3, 0.1], "scale": 0.5}
    assert s.describe() == {"type": "custom", "class": "plugin_surfaces:Ellipsoid", "params": s.params}
    assert isinstance(s.obj, plugin_surfaces.Ellipsoid) and s.m == 1 and s.flat is False
    assert s._has_hv and not s._has_h
    # hessian from hessian_vector: H[:, :, j] = ∇²ψ e_j, read on a non-symmetric M
    import types

    mod = types.ModuleType("skew_k")
    mod.Skew, mod.FullH = _Skew, _FullH
    sys.modules["skew_k"] = mod
    try:
        k = CustomSurface("skew_k:Skew")
        x = np.array([0.1, 0.2, 0.3])
        assert k.hessian(x).shape == (1, 3, 3) and np.array_equal(k.hessian(x)[0], _Skew.M)
        assert np.array_equal(k.hessian_vector(x, [1, 0, 0])[0], [1.0, 4.0, 7.0])
        assert k.value(x).dtype == float and k.value(x).shape == (1,)
        assert k.gradient(x).shape == (1, 3) and k.gradient(x).dtype == float
        h = CustomSurface("skew_k:FullH")
        assert h._has_h and not h._has_hv and h.m == 2
        H = h.hessian(x)
        assert H.shape == (2, 3, 3) and H.dtype == float and H[0, 0, 0] == 2.0 and np.abs(H).sum() == 2.0
        hv = h.hessian_vector(x, [3, 1, 1])  # from the full Hessian: H v, v as floats
        assert hv.shape == (2, 3) and hv.tolist() == [[6.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        assert h.value(x).tolist() == pytest.approx([0.01, 0.2]) and h.gradient(x).shape == (2, 3)
    finally:
        del sys.modules["skew_k"]


def test_custom_surface_shapes_flatness_and_check(tmp_path):
    f = _plugin(tmp_path, "import numpy as np\n"
                          "class Flat:\n    flat = True\n    def value(self, x):\n        return [x[2] - 0.1]\n"
                          "    def gradient(self, x):\n        return [[0.0, 0.0, 1.0]]\n"
                          "class BadShape(Flat):\n    def value(self, x):\n        return [1.0, 2.0]\n"
                          "class Text(Flat):\n    def gradient(self, x):\n        return 'abc'\n"
                          "class NotFlat(Flat):\n    def value(self, x):\n        return [x[2] ** 2]\n"
                          "    def gradient(self, x):\n        return [[0.0, 0.0, 2 * x[2]]]\n"
                          "class Off(Flat):\n    scale = 1.0\n    def gradient(self, x):\n"
                          "        return [[0.0, 0.0, self.scale]]\n"
                          "class NaN(Flat):\n    def value(self, x):\n        return [float('nan')]\n"
                          "class Ball:\n    d = 0.0\n    def value(self, x):\n        return [x @ x]\n"
                          "    def gradient(self, x):\n        return [2 * x]\n"
                          "    def hessian_vector(self, x, v):\n        return [(2 + self.d) * np.asarray(v)]\n"
                          "class InfH(Ball):\n    def hessian_vector(self, x, v):\n        return [[np.inf, 0, 0]]\n")
    x = np.array([0.1, 0.2, 0.3])
    flat = CustomSurface(f + ":Flat", base_dir=tmp_path)
    assert flat.hessian(x) is flat._zH and np.array_equal(flat.hessian(x), np.zeros((1, 3, 3)))
    assert np.array_equal(flat.hessian_vector(x, [1, 2, 3]), np.zeros((1, 3)))
    flat.check(x)
    _err(lambda: CustomSurface(f + ":BadShape", base_dir=tmp_path).value(x),
         f"'{f}:BadShape': value(x) returned (2,), expected shape (1,)")
    _err(lambda: CustomSurface(f + ":Text", base_dir=tmp_path).gradient(x),
         f"'{f}:Text': gradient(x) returned (), expected shape (1, 3)")
    _err(lambda: CustomSurface(f + ":NaN", base_dir=tmp_path).check(x),
         f"'{f}:NaN': non-finite value or gradient at x = [0.1, 0.2, 0.3]")
    _err(lambda: CustomSurface(f + ":NotFlat", base_dir=tmp_path).check(x),
         f"'{f}:NotFlat': flat = True, but gradient(x) varies: ∇²ψ[v] disagrees with central differences of "
         f"gradient(x) at x = [0.1, 0.2, 0.3] by 1.28")  # |2 v₃| = 2·0.64
    off = CustomSurface(f + ":Off", base_dir=tmp_path)
    off.obj.scale = 2.0
    _err(lambda: off.check(x), f"'{f}:Off': gradient(x) disagrees with central differences of value(x) at "
                               f"x = [0.1, 0.2, 0.3] by 1 (gradient [[0.0, 0.0, 2.0]], differences [[0.0, 0.0, 1.0]])")
    off.check(x, rtol=1.01)  # err 1 ≤ rtol·max(1, |G|) = 2.02
    off.obj.scale = 1.0 + 5e-6  # just inside rtol = 1e-5 (relative to max(1, |G|))
    off.check(x)
    off.obj.scale = 1.0 + 2e-5  # just outside
    with pytest.raises(ModelError, match="gradient\\(x\\) disagrees"):
        off.check(x)
    ball = CustomSurface(f + ":Ball", base_dir=tmp_path)
    ball.check(x)
    ball.check(x, step=1e-3)  # ψ quadratic: central differences exact for any step
    ball.obj.d = 2e-3 * 0.99  # the Hessian term's tolerance is 1e2·rtol = 1e-3 relative to max(1, |∇²ψ[v]|) ≈ 1.28
    ball.check(x)
    ball.obj.d = 2e-3 * 1.5
    with pytest.raises(ModelError, match=re.escape(f"'{f}:Ball': the Hessian term: ∇²ψ[v] disagrees with central "
                                                   f"differences of gradient(x) at x = [0.1, 0.2, 0.3] by ")):
        ball.check(x)
    ball.check(x, rtol=1e-4)
    with pytest.raises(ModelError, match="the Hessian term"):
        CustomSurface(f + ":InfH", base_dir=tmp_path).check(x)
    # make_surface: params None means none, base_dir reaches the loader
    s = make_surface({"type": "custom", "class": f + ":Flat", "params": None}, base_dir=tmp_path)
    assert s.params == {} and s.describe() == {"type": "custom", "class": f + ":Flat", "params": {}}
    s = make_surface({"type": "custom", "class": "plugin_surfaces:Ellipsoid",
                      "params": {"center": [0, 0, 0], "axes": [1, 1, 1]}})
    assert s.value(np.array([2.0, 0.0, 0.0]))[0] == pytest.approx(1.0)


def test_cylinder_takes_nested_vectors():
    c = Cylinder([[1, 2, 0]], [[0, 0, 2]], 2)
    assert c.point.shape == (3,) and c.axis.shape == (3,)
    assert c.describe() == {"type": "cylinder", "point": [1.0, 2.0, 0.0], "axis": [0.0, 0.0, 1.0], "radius": 2.0,
                            "outside": True}


def test_load_plugin_file_in_a_folder_with_a_colon(tmp_path):
    d = tmp_path / "a:b"
    d.mkdir()
    (d / "wall_c.py").write_text("class Wall:\n    k = 3\n")
    assert load_plugin(f"{d / 'wall_c.py'}:Wall").k == 3  # the class is after the last colon


_USER = """import numpy as np
class IntFlat:
    flat = True
    def value(self, x):
        return [1]
    def gradient(self, x):
        return [[0, 0, 1]]
class FlatH:
    m = 2
    def value(self, x):
        return [x[0] ** 2, x[1] ** 2 * x[2]]
    def gradient(self, x):
        return [[2 * x[0], 0, 0], [0, 2 * x[1] * x[2], x[1] ** 2]]
    def hessian(self, x):  # given flat, 18 numbers, and depending on x
        return [2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2 * x[2], 2 * x[1], 0, 2 * x[1], 0]
class FlatHv:
    def value(self, x):
        return [x[0] ** 3]
    def gradient(self, x):
        return [[3 * x[0] ** 2, 0, 0]]
    def hessian_vector(self, x, v):  # flat and depending on x
        return [6 * x[0] * v[0], 0, 0]
class BadH(FlatH):
    def hessian(self, x):
        return [[1, 2], [3, 4]]
class BadHv(FlatHv):
    def hessian_vector(self, x, v):
        return [1, 2]
class Lean:
    d = 0.0
    def value(self, x):
        return [x @ x]
    def gradient(self, x):
        return [2 * x]
    def hessian_vector(self, x, v):  # an error d (v_x + v_y) in the first component
        return [2 * np.asarray(v) + [self.d * (v[0] + v[1]), 0.0, 0.0]]
class Half:
    flat = True
    def value(self, x):
        return [0.5 * x[2]]
    def gradient(self, x):
        return [[0.0, 0.0, 1.0]]
class Seventh:
    flat = True
    def value(self, x):
        return [0.1234567 * x[2]]
    def gradient(self, x):
        return [[0.0, 0.0, 1.0]]
class Near:
    flat = True
    g = 1.0
    def value(self, x):
        return [x[2]]
    def gradient(self, x):
        return [[0.0, 0.0, self.g]]
"""


def test_custom_surface_flat_returns_shapes_and_messages(tmp_path):
    f = _plugin(tmp_path, _USER, "user_more_k")
    x = np.array([0.1, 0.2, 0.3])
    s = CustomSurface(f + ":IntFlat", base_dir=tmp_path)
    assert s.value(x).dtype == float and s.gradient(x).dtype == float  # integers from the user become floats
    h = CustomSurface(f + ":FlatH", base_dir=tmp_path)
    H = h.hessian(x)
    assert H.shape == (2, 3, 3) and H.dtype == float
    assert H[0].tolist() == [[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    assert H[1].tolist() == [[0.0, 0.0, 0.0], [0.0, 0.6, 0.4], [0.0, 0.4, 0.0]]
    assert np.abs(h.hessian_vector(x, [1, 2, 3])[1] - [0.0, 2.4, 0.8]).max() < 1e-15  # H v with H at this x
    h.check(x)
    hv = CustomSurface(f + ":FlatHv", base_dir=tmp_path)
    assert hv.hessian_vector(x, [2, 0, 0]).shape == (1, 3)
    assert np.abs(hv.hessian_vector(x, [2, 0, 0])[0] - [1.2, 0.0, 0.0]).max() < 1e-15
    assert np.abs(hv.hessian(x)[0] - np.diag([0.6, 0.0, 0.0])).max() < 1e-15
    hv.check(x)  # ψ = x₀³: central differences with a step of 1e-6 are within the tolerance …
    with pytest.raises(ModelError, match="gradient\\(x\\) disagrees"):
        hv.check(np.array([0.1, 0.2, 0.3]), step=1.0)  # … with a step of 1 they are off by step²ψ'''/6 = 1
    _err(lambda: CustomSurface(f + ":BadH", base_dir=tmp_path).hessian(x),
         f"'{f}:BadH': hessian(x) returned (2, 2), expected shape (2, 3, 3)")
    _err(lambda: CustomSurface(f + ":BadHv", base_dir=tmp_path).hessian_vector(x, [1, 0, 0]),
         f"'{f}:BadHv': hessian_vector(x, v) returned (2,), expected shape (1, 3)")


def test_custom_surface_check_messages_and_bounds(tmp_path):
    f = _plugin(tmp_path, _USER, "user_check_k")
    # the direction of the Hessian check is v = (0.6, −0.48, 0.64): an error d (v_x + v_y) = 0.12 d shows in it
    lean = CustomSurface(f + ":Lean", base_dir=tmp_path)
    lean.obj.d = 0.5
    x = np.array([0.1234567, 0.2, 0.3])
    _err(lambda: lean.check(x), f"'{f}:Lean': the Hessian term: ∇²ψ[v] disagrees with central differences of "
                                f"gradient(x) at x = [0.123457, 0.2, 0.3] by 0.06")
    _err(lambda: lean.check([[0, 1, 2]]), f"'{f}:Lean': the Hessian term: ∇²ψ[v] disagrees with central differences "
                                          f"of gradient(x) at x = [0.0, 1.0, 2.0] by 0.06")
    # at the tolerance 1e2·rtol relative to max(1, |∇²ψ[v]|) = 1.28: d·0.12/1.28 just above and below 1e-3
    for ratio, fails in ((1.005e-3, True), (0.995e-3, False)):
        lean.obj.d = ratio * 1.28 / 0.12  # |∇²ψ[v]| stays 2·0.64 (the first component is 1.2 + 0.12 d < 1.28)
        if fails:
            with pytest.raises(ModelError, match="the Hessian term"):
                lean.check(x)
        else:
            lean.check(x)
    half = CustomSurface(f + ":Half", base_dir=tmp_path)
    _err(lambda: half.check(x), f"'{f}:Half': gradient(x) disagrees with central differences of value(x) at "
                                f"x = [0.123457, 0.2, 0.3] by 0.5 (gradient [[0.0, 0.0, 1.0]], differences "
                                f"[[0.0, 0.0, 0.5]])")
    with pytest.raises(ModelError, match=re.escape("differences [[0.0, 0.0, 0.123457]])") + "$"):  # to 6 digits
        CustomSurface(f + ":Seventh", base_dir=tmp_path).check(x)
    near = CustomSurface(f + ":Near", base_dir=tmp_path)
    near.obj.g = 1.0 + 1.5e-5  # off by 1.5e-5 > rtol·max(1, |G|) ≈ 1e-5 (and < 2e-5)
    with pytest.raises(ModelError, match="gradient\\(x\\) disagrees"):
        near.check(x)
