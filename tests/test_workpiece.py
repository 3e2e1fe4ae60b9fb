"""Surfaces (ψ, ∇ψ, ∇²ψ[v] and J_φ, J̇_φ by finite differences), paths on them, the whole-path check,
force references for any m, and the errors a user meets (key paths, never a traceback)."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.errors import ModelError, ScenarioError
from forcectl.task.reference import (EdgePath, PolylinePath, RasterPath, SegmentPath, SineForce, ConstantForce,
                                check_path_on_surface, make_force)
from forcectl.scenario import Scenario, load_scenario
from forcectl.task.surfaces import Constraint, Cylinder, CustomSurface, Plane, PlaneSet, Sphere, make_surface

from conftest import random_config

EPS = 1e-6
SURFACES = {
    "plane": lambda: Plane([0.3, -1.0, 0.2], [0.6, 0.0, 0.4]),
    "ball": lambda: Sphere([0.9, 0.1, 0.6], 0.2),
    "bowl": lambda: Sphere([0.5, 0.0, 0.6], 0.3, outside=False),
    "post": lambda: Cylinder([0.7, 0.0, 0.0], [0.1, 0.2, 1.0], 0.08),
    "bore": lambda: Cylinder([0.5, 0.1, 0.5], [1.0, 0.0, 0.3], 0.4, outside=False),
    "planes": lambda: PlaneSet([[-1, 0, -1], [-1, 0, 1]], [[0.6, 0, 0.5], [0.6, 0, 0.5]]),
    "custom-hv": lambda: CustomSurface("plugin_surfaces:Ellipsoid",
                                       {"center": [0.8, 0.0, 0.5], "axes": [0.2, 0.3, 0.1], "scale": 0.5}),
    "custom-h": lambda: CustomSurface("plugin_surfaces:TwoPlanesFull",
                                      {"normals": [[-1, 0, 0], [0, 0, -1]], "offsets": [-0.6, -0.55]}),
}


def _fd(f, x, h=EPS):
    return np.stack([(np.asarray(f(x + h * e)) - np.asarray(f(x - h * e))) / (2 * h) for e in np.eye(len(x))],
                    axis=-1)


@pytest.fixture(params=sorted(SURFACES))
def surface(request):
    return SURFACES[request.param]()


def test_gradient_hessian_and_hessian_vector_against_finite_differences(surface, rng):
    """∇ψ = FD of ψ, ∇²ψ = FD of ∇ψ, ∇²ψ[v] = FD of ∇ψ along v (independent of the analytic forms)."""
    for _ in range(6):
        x = np.array([0.55, 0.05, 0.45]) + 0.2 * rng.normal(size=3)
        G = surface.gradient(x)
        assert G.shape == (surface.m, 3)
        assert np.abs(G - _fd(surface.value, x)).max() < 1e-8
        H = surface.hessian(x)
        assert H.shape == (surface.m, 3, 3)
        assert np.abs(H - _fd(surface.gradient, x)).max() < 1e-6
        assert np.abs(H - np.swapaxes(H, 1, 2)).max() < 1e-12  # symmetric
        v = rng.normal(size=3)
        Hv = surface.hessian_vector(x, v)
        fd = (surface.gradient(x + EPS * v) - surface.gradient(x - EPS * v)) / (2 * EPS)
        assert np.abs(Hv - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
        assert np.abs(Hv - H @ v).max() < 1e-12 * max(1.0, np.abs(Hv).max())
        if surface.flat:
            assert np.abs(H).max() == 0


@pytest.mark.parametrize("name", ["ball", "bowl", "post", "bore", "plane"])
def test_signed_distance_surfaces(name, rng):
    """ψ is the signed distance: |∇ψ| = 1 and ψ(x + s∇ψ) = ψ(x) + s (the free side has ψ > 0)."""
    s = SURFACES[name]()
    for _ in range(5):
        x = np.array([0.55, 0.05, 0.45]) + 0.15 * rng.normal(size=3)
        g = s.gradient(x)[0]
        assert np.linalg.norm(g) == pytest.approx(1.0, abs=1e-12)
        assert s.value(x + 0.01 * g)[0] == pytest.approx(s.value(x)[0] + 0.01, abs=1e-10)


def test_bowl_and_bore_keep_the_robot_inside():
    bowl = Sphere([0, 0, 0], 0.3, outside=False)
    assert bowl.value(np.zeros(3))[0] == pytest.approx(0.3) and bowl.value(np.array([0.4, 0, 0]))[0] < 0
    assert np.allclose(bowl.gradient(np.array([0.3, 0, 0])), [[-1, 0, 0]])  # toward the centre: the free side
    bore = Cylinder([0, 0, 0], [0, 0, 2], 0.3, outside=False)
    assert bore.value(np.array([0.0, 0.1, 5.0]))[0] == pytest.approx(0.2)  # distance along the axis is free


@pytest.fixture(params=["a465-post", "a465-bowl", "a465-custom", "a465-custom-m2", "planar-bore"])
def constraint(request, a465, planar):
    if request.param == "planar-bore":
        return Constraint(planar, Cylinder([0.3, 0, 0.3], [0, 1, 0], 0.5, outside=False))
    name = {"a465-post": "post", "a465-bowl": "bowl", "a465-custom": "custom-hv", "a465-custom-m2": "custom-h"}
    return Constraint(a465, SURFACES[name[request.param]]())


def test_constraint_jacobian_and_jacobian_dot_against_finite_differences(constraint, rng):
    """J_φ = FD of φ(q); J̇_φ[w] = FD of J_φ along w (so the Hessian term of J̇_φ is right)."""
    r = constraint.robot
    for _ in range(6):
        q, w = random_config(r, rng), rng.normal(size=r.n)
        Jfd = _fd(constraint.phi, q)
        assert np.abs(constraint.jacobian(q) - Jfd).max() < 1e-8
        fd = (constraint.jacobian(q + EPS * w) - constraint.jacobian(q - EPS * w)) / (2 * EPS)
        assert np.abs(constraint.jacobian_dot(q, w) - fd).max() < 1e-7
        t = constraint.terms(q, w)
        assert np.allclose(t.Jdot, constraint.jacobian_dot(q, w), atol=1e-14)


def test_custom_surface_errors_name_the_class(tmp_path):
    with pytest.raises(ModelError, match="no class 'Nope'"):
        CustomSurface("plugin_surfaces:Nope")
    with pytest.raises(ModelError, match="cannot import module 'no_such_mod'"):
        CustomSurface("no_such_mod:X")
    with pytest.raises(ModelError, match="module:Class"):
        CustomSurface("plugin_surfaces.Ellipsoid")
    with pytest.raises(ModelError, match=r"Ellipsoid\(\*\*params\) failed"):
        CustomSurface("plugin_surfaces:Ellipsoid", {"radius": 1})
    bad = CustomSurface("plugin_surfaces:WrongGradient", {"center": [0.8, 0, 0.5], "axes": [0.2, 0.3, 0.1]})
    with pytest.raises(ModelError, match="gradient.*disagrees"):
        bad.check(np.array([0.6, 0.0, 0.5]))
    f = tmp_path / "my_shape.py"
    f.write_text("class Flat:\n    flat = True\n    def value(self, x):\n        return [x[2] - 0.1]\n"
                 "    def gradient(self, x):\n        return [[0.0, 0.0, 1.0]]\n")
    s = CustomSurface("my_shape.py:Flat", base_dir=tmp_path)
    assert s.flat and s.value(np.array([0, 0, 0.3]))[0] == pytest.approx(0.2)
    assert np.all(s.hessian(np.zeros(3)) == 0)
    s.check(np.array([0.1, 0.2, 0.3]))
    g = tmp_path / "curved.py"
    g.write_text("class C:\n    def value(self, x):\n        return [x[2]]\n    def gradient(self, x):\n"
                 "        return [[0, 0, 1.0]]\n")
    with pytest.raises(ModelError, match="needs hessian"):
        CustomSurface("curved.py:C", base_dir=tmp_path)


# --------------------------------------------------------------------------- paths
def _check_derivatives(path, times, h=1e-5):
    for t in times:
        x, xd, xdd = path.sample(t)
        assert np.allclose(xd, (path.sample(t + h)[0] - path.sample(t - h)[0]) / (2 * h), atol=1e-8)
        assert np.allclose(xdd, (path.sample(t + h)[1] - path.sample(t - h)[1]) / (2 * h), atol=1e-6)


def test_polyline_visits_the_waypoints_at_rest_and_is_smooth():
    W = [[0.6, -0.05, 0.5], [0.6, 0.05, 0.5], [0.6, 0.05, 0.55]]
    p = PolylinePath(W, 1.0, 4.0, closed=True)
    L = np.array([0.1, 0.05, np.hypot(0.1, 0.05)])
    assert np.allclose(p.times, 1.0 + 3.0 * np.concatenate([[0], np.cumsum(L) / L.sum()]))
    for tk, wk in zip(p.times, W + [W[0]]):
        x, xd, xdd = p.sample(float(tk))
        assert np.allclose(x, wk, atol=1e-15) and np.allclose(xd, 0, atol=1e-15) and np.allclose(xdd, 0, atol=1e-12)
    _check_derivatives(p, np.linspace(1.1, 3.9, 13))
    assert np.allclose(p.sample(0.0)[0], W[0]) and np.allclose(p.sample(9.0)[0], W[0])
    with pytest.raises(ModelError, match="coincide"):
        PolylinePath([W[0], W[0]], 0, 1)


def test_raster_pattern_on_a_plane():
    table = Plane([0, 0, 1], [0, 0, 0.1])
    r = RasterPath([0.4, -0.1, 0.1], [0, 2, 0], [1, 0, 0], length=0.2, spacing=0.02, passes=4, t_i=0.0, t_f=8.0)
    P = np.array(r.waypoints)
    assert P.shape == (8, 3)
    assert np.allclose(P[:4], [[0.4, -0.1, 0.1], [0.4, 0.1, 0.1], [0.42, 0.1, 0.1], [0.42, -0.1, 0.1]])
    assert r.length == pytest.approx(4 * 0.2 + 3 * 0.02)
    chk = check_path_on_surface(r, table, np.arange(0, 8.0, 0.007))
    assert chk.max_abs_phi < 1e-15
    _check_derivatives(r, np.linspace(0.05, 7.95, 17))
    with pytest.raises(ModelError, match="perpendicular"):
        RasterPath([0, 0, 0], [1, 0, 0], [1, 1, 0], 0.1, 0.01, 2, 0.0, 1.0)


def test_edge_path_stays_on_both_planes():
    groove = PlaneSet([[-1, 0, -1], [-1, 0, 1]], [[0.626, 0, 0.535], [0.626, 0, 0.535]])
    e = EdgePath(groove, [0.62, -0.05, 0.54], 0.1, 0.0, 10.0, back=True)
    assert np.allclose(e.edge_direction, [0, 1, 0])
    assert np.allclose(e.sample(0.0)[0], [0.626, -0.05, 0.535]) and np.allclose(e.sample(5.0)[0], [0.626, 0.05, 0.535])
    chk = check_path_on_surface(e, groove, np.linspace(0, 10, 500))
    assert chk.max_abs_phi < 1e-15
    with pytest.raises(ModelError, match="two planes"):
        EdgePath(Plane([1, 0, 0], [0, 0, 0]), [0, 0, 0], 0.1, 0, 1)
    with pytest.raises(ModelError, match="parallel"):
        EdgePath(PlaneSet([[1, 0, 0], [-1, 0, 0]], [[0, 0, 0], [0.1, 0, 0]]), [0, 0, 0], 0.1, 0, 1)


def test_whole_path_check_finds_the_worst_time():
    """A circle starting on the wall, tilted 10° into it: max |φ| = 2r sin 10° at the bottom, t = 35 s."""
    from forcectl.task.reference import CirclePath

    wall = Plane([-1, 0, 0], [0.626, 0, 0])
    a = np.radians(10)
    v = np.array([-np.sin(a), 0, np.cos(a)])
    c = CirclePath(np.array([0.626, 0, 0.585]) - 0.05 * v, 0.05, [0, 1, 0], v, 15.0, 55.0)
    chk = check_path_on_surface(c, wall, 15.0 + 0.007 * np.arange(5715))
    assert abs(wall.value(c.sample(15.0)[0])[0]) < 1e-15  # the old check (t_start only) passed it
    assert chk.max_abs_phi == pytest.approx(0.1 * np.sin(a), rel=1e-6)
    assert chk.time == pytest.approx(35.0, abs=0.007)
    assert f"t = {chk.time:.4f} s" in chk.message(1e-6) and "0.0174 m" in chk.message(1e-6)


# --------------------------------------------------------------------------- forces
def test_force_references_for_any_m():
    f = make_force({"type": "constant", "value": 20.0}, 0.0, m=2)
    assert np.array_equal(f(3.0), [20.0, 20.0])
    f = make_force({"type": "sine", "mean": [30, 20], "amplitude": 10, "period": [20, 10]}, 1.0, m=2)
    t = 3.5
    assert np.allclose(f(t), [30 + 10 * np.sin(2 * np.pi * 2.5 / 20), 20 + 10 * np.sin(2 * np.pi * 2.5 / 10)],
                       rtol=0, atol=1e-12)
    assert f(t).shape == (2,)
    with pytest.raises(ModelError, match="mean: 3 values given for m = 2"):
        make_force({"type": "sine", "mean": [1, 2, 3], "amplitude": 0, "period": 1}, 0.0, m=2)
    with pytest.raises(ModelError, match="value: 2 values given for m = 3"):
        ConstantForce([1.0, 2.0], m=3)
    # m = 1: eq. (55) bit for bit (math.sin on floats)
    s = SineForce(45.0, 30.0, 40.0, 15.0, m=1)
    import math
    assert s(20.0)[0] == 45.0 + 30.0 * math.sin(2.0 * math.pi * (20.0 - 15.0) / 40.0)


# --------------------------------------------------------------------------- scenarios
def _groove(**path):
    return {
        "robot": {"model": "a465_3dof", "branch": "elbow_up"},
        "surface": {"type": "planes", "normals": [[-1, 0, -1], [-1, 0, 1]],
                    "points": [[0.626, 0, 0.535], [0.626, 0, 0.535]]},
        "reference": {"t_i": 0.0, "t_f": 2.0, "path": path or {"type": "edge", "start": [0.626, -0.02, 0.535],
                                                               "length": 0.04},
                      "force": {"type": "constant", "value": 20.0}},
        "timing": {"t_start": 0.0, "t_end": 2.0},
    }


def test_scenario_errors_name_the_key():
    from forcectl.sim.experiment import build

    d = _groove()
    d["reference"]["force"] = {"type": "sine", "mean": [1, 2, 3], "amplitude": 1.0, "period": 2.0}
    with pytest.raises(ScenarioError, match=r"reference\.force\.mean: 3 values given for m = 2"):
        Scenario.from_dict(d)
    d = _groove()
    d["surface"] = {"type": "plane", "normal": [-1, 0, 0], "point": [0.626, 0, 0]}
    with pytest.raises(ScenarioError, match=r"reference\.path: an edge path .* two planes"):
        Scenario.from_dict(d)
    d = _groove()
    d["surface"] = {"type": "cylinder", "point": [0.7, 0, 0], "axis": [0, 0, 0], "radius": 0.1}
    with pytest.raises(ScenarioError, match=r"surface\.axis: .*non-zero"):
        Scenario.from_dict(d)
    d = _groove(type="segment", start=[0.626, -0.02, 0.535], end=[0.63, 0.02, 0.535])
    with pytest.raises(ScenarioError, match=r"reference\.path: the path leaves the surface: \|phi\(x_d\(t\)\)\| "
                                            r"reaches 0\.00283 m at t = 1\.9950 s, x_d = \[0\.63, 0\.02, 0\.535\]"):
        build(Scenario.from_dict(d))
    d = _groove()
    d["surface"] = {"type": "custom", "class": "plugin_surfaces:WrongGradient",
                    "params": {"center": [0.9, 0, 0.535], "axes": [0.274, 0.3, 0.2]}}
    d["reference"]["path"] = {"type": "point", "point": [0.626, 0, 0.535]}
    with pytest.raises(ScenarioError, match=r"surface\.class: .*gradient\(x\) disagrees"):
        build(Scenario.from_dict(d))


def test_tilted_circle_is_refused_naming_time_point_value():
    """The issue's case: a circle tilted into the wall used to run "ok" (only t_start was checked)."""
    from forcectl.sim.experiment import build

    sa, ca = np.sin(np.radians(10)), np.cos(np.radians(10))
    sc = load_scenario("a465-paper", [f"reference.path.v=[{-sa}, 0, {ca}]",
                                      f"reference.path.center=[{0.626 + 0.05 * sa}, 0, {0.585 - 0.05 * ca}]"])
    with pytest.raises(ScenarioError, match=r"reference\.path: the path leaves the surface: \|phi\(x_d\(t\)\)\| "
                                            r"reaches 0\.0174 m at t = 3[45]\.\d+ s"):
        build(sc)


def test_custom_surface_round_trips_through_yaml():
    d = _groove(type="point", point=[0.626, 0, 0.535])
    d["surface"] = {"type": "custom", "class": "plugin_surfaces:Ellipsoid",
                    "params": {"center": [0.9, 0, 0.535], "axes": [0.274, 0.3, 0.2]}}
    sc = Scenario.from_dict(d)
    assert sc.surface.class_ == "plugin_surfaces:Ellipsoid"
    again = Scenario.from_yaml(sc.to_yaml())
    assert again.to_dict()["surface"]["class"] == "plugin_surfaces:Ellipsoid"
    s = make_surface(again.surface.model_dump())
    assert s.value(np.array([0.626, 0, 0.535]))[0] == pytest.approx(0.0, abs=1e-12)


def test_custom_surface_file_is_relative_to_the_scenario_file(tmp_path, monkeypatch):
    """``file.py:Class`` resolves against the scenario file's folder and is saved absolute."""
    import yaml

    from forcectl.sim.experiment import build

    (tmp_path / "shapes.py").write_text("class Wall:\n    flat = True\n    def value(self, x):\n"
                                        "        return [0.626 - x[0]]\n    def gradient(self, x):\n"
                                        "        return [[-1.0, 0.0, 0.0]]\n")
    d = _groove(type="segment", start=[0.626, -0.02, 0.535], end=[0.626, 0.02, 0.535])
    d["surface"] = {"type": "custom", "class": "shapes.py:Wall"}
    (tmp_path / "sc.yaml").write_text(yaml.safe_dump(d))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(str(tmp_path / "sc.yaml"))
    assert sc.surface.class_ == f"{tmp_path / 'shapes.py'}:Wall"
    exp = build(sc)
    assert exp.surface.m == 1 and exp.meta["path_on_surface"]["max_abs_phi"] < 1e-15


# ------------------------------------------------------------------ an edge of two planes not at right angles
_TILTED = PlaneSet([[-1.0, 0.0, -0.3], [-1.0, 0.4, 1.0]], [[0.626, 0.0, 0.535], [0.626, 0.0, 0.535]])


def test_edge_of_planes_not_at_right_angles_starts_at_the_closest_point_of_their_line():
    """Normals 63° apart (not orthogonal: the Gram matrix N Nᵀ is not diagonal). The start is the point of
    the planes' line nearest the given point — on both planes, and x₀ − p ⊥ e — and the path runs along
    e = n₁ × n₂/‖n₁ × n₂‖ for ``length`` m, on both planes at every sample."""
    n = _TILTED._G
    assert abs(n[0] @ n[1]) > 0.4  # 63° apart, not at right angles
    x0 = np.array([0.60, -0.04, 0.58])
    e = EdgePath(_TILTED, x0, -0.08, 0.0, 4.0)
    d = np.cross([-1.0, 0.0, -0.3], [-1.0, 0.4, 1.0])
    assert np.allclose(e.edge_direction, d / np.linalg.norm(d), rtol=0, atol=1e-15)
    p = e.sample(0.0)[0]
    assert np.allclose(_TILTED.value(p), 0.0, atol=1e-14)
    assert abs((x0 - p) @ e.edge_direction) < 1e-14
    # the closest point, found here by minimising over the line: p + s e for the s nearest to x0
    s = np.linspace(-0.2, 0.2, 40001)
    line = p + s[:, None] * e.edge_direction
    assert np.argmin(np.linalg.norm(line - x0, axis=1)) == 20000
    end = e.sample(4.0)[0]
    assert np.allclose(end - p, -0.08 * e.edge_direction, rtol=0, atol=1e-15)
    chk = check_path_on_surface(e, _TILTED, np.linspace(0.0, 4.0, 401))
    assert chk.max_abs_phi < 1e-14
    # velocity and acceleration of the samples against central differences
    h = 1e-5
    for t in (0.7, 2.0, 3.1):
        x_m, x_p = e.sample(t - h)[0], e.sample(t + h)[0]
        _, xd, xdd = e.sample(t)
        assert np.allclose(xd, (x_p - x_m) / (2 * h), rtol=1e-6, atol=1e-9)
        assert np.allclose(xdd, (x_p - 2 * e.sample(t)[0] + x_m) / h ** 2, rtol=1e-4, atol=1e-5)
        assert abs(np.cross(xd, e.edge_direction)).max() < 1e-12  # along the edge


def test_a465_pushes_on_both_faces_of_a_groove_not_at_right_angles():
    """a465-groove with its faces turned to 65° apart: in closed loop both contact forces follow λ_d
    (each measured along its own normal of the non-orthogonal pair) and the tip stays on both faces."""
    sets = ["surface.normals=[[-1.0, 0.0, -0.5], [-1.0, 0.0, 0.8]]", "timing.t_end=3.0",
            "reference.force={type: constant, value: [30.0, 20.0]}", "metrics.transient=1.5"]
    from forcectl.sim.experiment import run

    res = run(scenario=load_scenario("a465-groove", sets), figures=False)
    n1, n2 = np.array([-1.0, 0.0, -0.5]), np.array([-1.0, 0.0, 0.8])
    assert abs(n1 @ n2 / np.linalg.norm(n1) / np.linalg.norm(n2)) > 0.4  # 65° apart
    late = res.t >= 2.0
    lam = res["lambda"][late]
    assert np.allclose(lam.mean(axis=0), [30.0, 20.0], atol=0.5)
    assert np.abs(res["phi"][late]).max() < 1e-4


# ------------------------------------------------------------------ build_workpiece and its errors, key by key
def _edit(sc, part, **fields):
    """``sc`` with fields of one section changed without validation (what build_workpiece gets from a caller
    that skipped the scenario's own checks)."""
    if part.startswith("reference."):
        sub = part.split(".")[1]
        ref = sc.reference.model_copy(update={sub: getattr(sc.reference, sub).model_copy(update=fields)})
        return sc.model_copy(update={"reference": ref})
    return sc.model_copy(update={part: getattr(sc, part).model_copy(update=fields)})


def test_force_length_problem_and_surface_rows():
    from forcectl.task.workpiece import force_length_problem, surface_rows

    assert force_length_problem({"type": "constant", "value": [1.0, 2.0, 3.0]}, 2) == (
        "value", "3 values given for m = 2 constraints (give one number for all, or 2)")
    assert force_length_problem({"type": "constant", "value": (1.0, 2.0)}, 1) == (
        "value", "2 values given for m = 1 constraint (give one number for all, or 1)")
    for key in ("mean", "amplitude", "period"):
        spec = {"type": "sine", "mean": 1.0, "amplitude": 1.0, "period": 1.0, key: [1.0, 2.0]}
        assert force_length_problem(spec, 3) == (key, "2 values given for m = 3 constraints (give one number for all, "
                                                      "or 3)")
    # one number for all, or m of them; the keys of the other profile are not read
    assert force_length_problem({"type": "constant", "value": [5.0]}, 3) is None
    assert force_length_problem({"type": "constant", "value": [5.0, 6.0, 7.0]}, 3) is None
    assert force_length_problem({"type": "constant", "value": 5.0, "mean": [1, 2, 3, 4]}, 2) is None
    assert force_length_problem({"type": "sine", "mean": [1.0], "amplitude": 0.0, "period": [2.0, 3.0],
                                 "value": [1, 2, 3, 4]}, 2) is None
    assert surface_rows({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}) == 3
    assert surface_rows({"type": "planes"}) == 0
    assert [surface_rows({"type": t}) for t in ("plane", "sphere", "cylinder")] == [1, 1, 1]
    assert surface_rows({}) == 1 and surface_rows({"type": "custom", "class": "m:C"}) is None


def test_build_workpiece_names_the_key_of_each_refusal(tmp_path, monkeypatch):
    from forcectl.task.workpiece import build_workpiece, verify_path

    sc = load_scenario("a465-paper")
    times = 15.0 + 0.007 * np.arange(100)
    work = build_workpiece(sc, times, check=False)
    assert work.check is None and work.surface.m == 1
    checked = build_workpiece(sc, times)
    assert checked.check is not None and checked.check.samples == 100 and checked.check.max_abs_phi < 1e-15
    # verify_path, from the path itself and from positions sampled before (the worst one named)
    chk = verify_path(work, sc, times)
    assert work.check is chk and chk.samples == 100
    xs = np.array([work.path.sample(float(t))[0] for t in times])
    xs[40, 0] += 2e-6  # off the wall x = 0.626 by 2 µm at the 41st sample: over the 1e-6 m tolerance
    with pytest.raises(ScenarioError) as exc:
        verify_path(work, sc, times, xs)
    assert exc.value.problems[0][0] == "reference.path"
    assert f"t = {times[40]:.4f} s" in exc.value.problems[0][1]

    def problems(s, **kw):
        with pytest.raises(ScenarioError) as exc:
            build_workpiece(s, times, **kw)
        return exc.value.problems

    assert problems(_edit(sc, "surface", normal=[0.0, 0.0, 0.0])) == [("surface", "plane normal must be non-zero")]
    constant = load_scenario("a465-paper", ["reference.force={type: constant, value: 20.0}"])
    assert problems(_edit(constant, "reference.force", value=[1.0, 2.0])) == [
        ("reference.force.value", "2 values given for m = 1 constraint (give one number for all, or 1)")]
    assert problems(_edit(sc, "reference.force", type="triangle")) == [
        ("reference.force", "unknown force profile 'triangle'; known: sine, constant")]
    assert problems(_edit(sc, "reference.path", type="spiral")) == [
        ("reference.path", "unknown path type 'spiral'; known: circle, point, segment, polyline, raster, edge")]
    # a custom surface: its class is resolved against base_dir, and its failures are named surface.class
    (tmp_path / "walls.py").write_text(
        "class Wall:\n    flat = True\n    def value(self, x):\n        return [0.626 - x[0]]\n"
        "    def gradient(self, x):\n        return [[-1.0, 0.0, 0.0]]\n"
        "class Broken(Wall):\n    def gradient(self, x):\n        return [[-1.0 / 0.0, 0.0, 0.0]]\n")
    spec = Scenario.from_dict({**sc.to_dict(), "surface": {"type": "custom", "class": f"{tmp_path}/walls.py:Wall"}})
    custom = _edit(spec, "surface", class_="walls.py:Wall")  # relative: resolved against base_dir
    monkeypatch.chdir(tmp_path / "..")
    assert build_workpiece(custom, times, base_dir=tmp_path).surface.m == 1
    (key, msg), = problems(custom)  # not found from the working folder
    assert key == "surface.class" and "walls" in msg
    broken = _edit(custom, "surface", class_="walls.py:Broken")
    (key, msg), = problems(broken, base_dir=tmp_path)
    x0 = work.path.sample(float(times[0]))[0]
    assert (key, msg) == ("surface.class", f"'walls.py:Broken' failed at x = {x0.tolist()}: "
                                           "ZeroDivisionError: float division by zero")


def test_path_check_over_pieces_sums_samples_names_the_first_worst_and_stops_at_a_non_finite_value(tmp_path):
    """verify_path_chunks: the samples of every piece counted; of two equally bad pieces the first named; the first
    non-finite ψ named and the rest not evaluated; the tolerance itself passes; no piece, or a surface that fails,
    refused under reference.path."""
    from forcectl.task.workpiece import Workpiece, build_workpiece, verify_path_chunks

    sc = load_scenario("a465-paper")
    times = 15.0 + 0.007 * np.arange(60)
    work = build_workpiece(sc, times, check=False)
    xs = np.array([work.path.sample(float(t))[0] for t in times])
    xs[[10, 40], 0] -= 5e-7  # the same error at two samples, one in each piece
    chk = verify_path_chunks(work, sc, [(times[:30], xs[:30]), (times[30:], xs[30:])])
    assert chk.samples == 60 and chk.time == times[10] and work.check is chk
    assert chk.max_abs_phi == pytest.approx(5e-7, rel=1e-6)
    exact = sc.model_copy(update={"reference": sc.reference.model_copy(update={"path_tolerance": chk.max_abs_phi})})
    assert verify_path_chunks(work, exact, [(times, xs)]).max_abs_phi == chk.max_abs_phi  # at the tolerance: passes
    with pytest.raises(ScenarioError) as exc:
        verify_path_chunks(work, sc, [])
    assert exc.value.problems == [("reference.path", "no sample times to check the path at")]
    # a custom surface that is NaN past x = 0.62 and raises past x = 0.7
    (tmp_path / "odd.py").write_text(
        "import math\nclass Odd:\n    flat = False\n    def value(self, x):\n"
        "        if x[0] > 0.7:\n            raise RuntimeError('no value here')\n"
        "        return [math.nan if x[0] > 0.62 else 0.0]\n"
        "    def gradient(self, x):\n        return [[1.0, 0.0, 0.0]]\n"
        "    def hessian(self, x):\n        return [[[0.0] * 3] * 3]\n")
    from forcectl.task.surfaces import CustomSurface

    odd = Workpiece(surface=CustomSurface("odd.py:Odd", base_dir=tmp_path), path=work.path, force=work.force)
    ok_x = np.tile([0.6, 0.0, 0.5], (30, 1))
    nan_x = ok_x.copy()
    nan_x[7, 0] = 0.65
    boom = ok_x.copy()
    boom[0, 0] = 0.8
    with pytest.raises(ScenarioError) as exc:  # the NaN piece is named; the piece after it is never evaluated
        verify_path_chunks(odd, sc, [(times[:30], ok_x), (times[30:], nan_x), (times[:30], boom)])
    ((key, msg),) = exc.value.problems
    assert key == "reference.path" and f"t = {times[37]:.4f} s" in msg
    assert odd.check.time == times[37] and odd.check.samples == 30 and not np.isfinite(odd.check.max_abs_phi)
    with pytest.raises(ScenarioError) as exc:
        verify_path_chunks(odd, sc, [(times[:30], boom)])
    assert exc.value.problems == [("reference.path", "cannot evaluate the surface along the path: "
                                                     "RuntimeError: no value here")]


def test_build_workpiece_gives_the_force_for_every_constraint_and_the_edge_its_planes():
    """On the groove (m = 2) one number of λ_d is each plane's; an edge path is built on the scenario's two planes;
    the paper's sine λ_d(t) = 45 + 30 sin(2π(t − t_i)/40) starts its phase at t_i."""
    import math

    from forcectl.task.workpiece import build_workpiece

    times = np.linspace(0.0, 2.0, 50)
    work = build_workpiece(Scenario.from_dict(_groove()), times)
    assert np.array_equal(work.force(1.0), [20.0, 20.0])
    assert work.check.max_abs_phi < 1e-15 and work.check.samples == 50
    np.testing.assert_allclose(work.path.sample(0.0)[0], [0.626, -0.02, 0.535], atol=1e-15)
    paper = load_scenario("a465-paper")
    f = build_workpiece(paper, 15.0 + 0.007 * np.arange(10)).force
    t_i = paper.reference.t_i
    for t in (15.0, 20.0, 33.3):
        assert f(t)[0] == pytest.approx(45.0 + 30.0 * math.sin(2.0 * math.pi * (t - t_i) / 40.0), rel=1e-15)
