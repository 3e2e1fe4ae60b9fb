"""Outputs that follow the surface: the CSV's force columns, its precision, and the force figures.

The normals are computed here from the surface's geometry (sphere: (x − c)/‖x − c‖; corner: the
plane normals as given), independently of :mod:`forcectl.task.forces`.
"""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.results import figures
from forcectl.sim.experiment import run
from forcectl.task.forces import split_forces
from forcectl.results.result import CSV_LAYOUT, Result
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Sphere

C, RHO = np.array([0.8, 0.0, 0.535]), 0.174
D_AXIS = float(np.sqrt(RHO ** 2 - 0.05 ** 2))  # a circle of radius 5 cm on the sphere, about its x axis
SPHERE = ["surface={type: sphere, center: [0.8, 0.0, 0.535], radius: 0.174}",
          f"reference.path={{type: circle, center: [{0.8 - D_AXIS!r}, 0.0, 0.535], radius: 0.05, "
          "u: [0.0, 1.0, 0.0], v: [0.0, 0.0, 1.0]}",
          "reference.t_f=19.0", "timing.t_end=19.0"]
CORNER = ["surface={type: planes, normals: [[-1, 0, 0], [0, 0, 1]], points: [[0.626, 0, 0], [0, 0, 0.55]]}",
          "reference.path={type: point, point: [0.626, 0.0, 0.55]}",
          "reference.force={type: constant, value: [20.0, 10.0]}", "timing.t_end=16.5"]


@pytest.fixture(scope="module")
def sphere_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sphere")
    return run(scenario=load_scenario("a465-paper", SPHERE), out=out, figures=False), out


def _lines(ax):
    return {ln.get_label(): np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines()}


def test_csv_round_trips_every_value_exactly(sphere_run):
    """17 significant digits: every column read back is the float computed (z = q − q̂ included)."""
    res, out = sphere_run
    back = Result.from_csv(out / "timeseries.csv")
    assert np.array_equal(back.t, res.t)
    for sig, _ in CSV_LAYOUT:
        if sig in res.signals:
            a = res[sig].reshape(len(res.t), -1)
            b = back[sig].reshape(len(res.t), -1)
            assert np.array_equal(a, b, equal_nan=True), sig
    assert np.array_equal(back.z, res.z)
    assert np.abs(res.z[-1]).max() < 1e-5  # small, so 10 digits would have lost half of it
    with_10 = np.array([float(f"{v:.10g}") for v in res["qhat"][-1]])
    assert np.any(with_10 != res["qhat"][-1])  # the old format was not exact: the test can fail


def test_forces_on_a_sphere_follow_the_current_normal(sphere_run):
    """On a sphere F = −λn(x) and F_d = −λ_d n(x) with the normal at the current contact point; the
    figures plot exactly these (the normal frozen at the start would be off by up to λ_d·0.58)."""
    res, _ = sphere_run
    x, F, Fd = res["x"], res["F"], res["F_d"]
    n = (x - C) / np.linalg.norm(x - C, axis=1, keepdims=True)
    lam, lam_d = res["lambda"][:, 0], res["lambda_d"][:, 0]
    assert np.abs(Fd + lam_d[:, None] * n).max() < 1e-12 * lam_d.max()
    assert np.abs(F + lam[:, None] * n).max() < 1e-9 * lam.max()  # rigid plant: no friction
    assert res["F_t"].max() < 1e-9 * lam.max()
    # the normal really turns: the frozen start normal would misstate the desired force by > 10 N
    frozen = -lam_d[:, None] * n[0]
    assert np.abs(frozen - Fd).max() > 10.0
    # fig3's desired lines are F_d (world axes); the force figure's lines are λ and λ_d
    sel = (res.t >= res.meta["plot_window"][0] - 1e-9) & (res.t <= res.meta["plot_window"][1] + 1e-9)
    fig = figures.fig3(res)
    right = [ax for ax in fig.axes if ax.get_title(loc="left").startswith(("d)", "e)", "f)"))]
    assert len(right) == 3
    for i, ax in enumerate(right):
        ln = _lines(ax)
        assert np.abs(ln["desired"] - (-lam_d * n[:, i])[sel]).max() < 1e-12 * lam_d.max()
        assert np.abs(ln["measured"] - (-lam * n[:, i])[sel]).max() < 1e-9 * lam.max()
    fig = figures.forces(res)
    ax0 = fig.axes[0]
    assert "sphere (outside)" in ax0.get_title(loc="left") and "radius 0.174" in ax0.get_title(loc="left")
    ln = _lines(ax0)
    assert np.abs(ln["desired"] - lam_d[sel]).max() == 0.0
    assert np.abs(ln["measured"] - lam[sel]).max() == 0.0
    assert np.abs(lam - lam_d)[res.t > 17.0].max() < 1e-2 * lam_d.max()  # λ follows λ_d along the ball


def test_corner_second_constraint_has_its_own_desired_force(tmp_path):
    """m = 2: columns lambda1, lambda2, lambda_d1, lambda_d2; F_d = −(20 n₁ + 10 n₂) = (20, 0, −10) N,
    the second plane's desired force is not 0, and the force figure has one panel per plane."""
    res = run(scenario=load_scenario("a465-paper", CORNER), out=tmp_path, figures=False)
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in ("lambda1", "lambda2", "lambda_d1", "lambda_d2", "Fx", "Fy", "Fz", "F_t", "Fdx", "Fdy", "Fdz"):
        assert col in header, col
    assert "lambda" not in header and "lambda_d" not in header
    assert np.abs(res["F_d"] - [20.0, 0.0, -10.0]).max() < 1e-12
    n1, n2 = np.array([-1.0, 0, 0]), np.array([0, 0, 1.0])
    assert np.abs(res["F"][-1] + res["lambda"][-1, 0] * n1 + res["lambda"][-1, 1] * n2).max() < 1e-9
    assert np.abs(res["lambda"][-1] - [20.0, 10.0]).max() < 1e-2
    fig = figures.forces(res)
    assert len(fig.axes) == 3  # λ1, λ2, F_t
    assert "plane 2, normal (0, 0, 1)" in fig.axes[1].get_title(loc="left")
    assert np.all(_lines(fig.axes[1])["desired"] == 10.0)
    fz_desired = _lines([ax for ax in figures.fig3(res).axes if ax.get_title(loc="left").startswith("f)")][0])["desired"]
    assert np.all(fz_desired == -10.0)


def test_tangential_force_is_the_friction(sphere_run):
    """split_forces on a made-up force: a component along the normal is not tangential, one across it is."""
    res, _ = sphere_run
    sph = Sphere(C, RHO)
    x = res["x"][:3]
    n = (x - C) / np.linalg.norm(x - C, axis=1, keepdims=True)
    t1 = np.cross(n, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    F = -30.0 * n + 4.0 * t1
    Fd, Ft = split_forces(sph, x, F, np.full((3, 1), 30.0))
    assert np.abs(Ft - 4.0).max() < 1e-12
    assert np.abs(Fd + 30.0 * n).max() < 1e-12


def test_compliant_friction_is_logged_as_tangential_force(tmp_path):
    """On the compliant wall with contact friction μ = 0.1 the tangential force is real while sliding, within
    the cone (F_t ≤ μλ), and F_t = ‖(F_y, F_z)‖ on the wall x = b."""
    sc = load_scenario("a465-paper", ["plant={type: compliant, stiffness: 1.0e7, damping: 5000.0, friction: 0.1}",
                                      "timing.t_end=16.0"])
    res = run(scenario=sc, figures=False)
    F, Ft, lam = res["F"], res["F_t"], res["lambda"][:, 0]
    assert np.abs(Ft - np.hypot(F[:, 1], F[:, 2])).max() < 1e-9 * np.abs(F).max()
    sliding = res.t > 15.5
    assert np.all(Ft[sliding] <= 0.1 * lam[sliding] * (1 + 1e-9))
    assert np.median(Ft[sliding]) > 1.0  # N: friction is logged, not zero


def test_constraint_labels_name_each_surface():
    labels = figures.constraint_labels
    assert labels({"type": "cylinder", "point": [0, 0, 0.5], "axis": [0, 0, 1], "radius": 0.1, "outside": False},
                  1) == ["cylinder (inside), axis (0, 0, 1) through (0, 0, 0.5), radius 0.1"]
    assert labels({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0]], "points": [[0, 0, 0], [0, 0.2, 0]]}, 2)[1] \
        == "plane 2, normal (0, 1, 0) through (0, 0.2, 0)"
    assert labels(None, 2) == ["constraint 1", "constraint 2"]
