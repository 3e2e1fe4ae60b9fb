"""Outputs that follow the surface: the CSV's force columns, its precision, and the force figures.

The normals are computed here from the surface's geometry (sphere: (x − c)/‖x − c‖; corner: the
plane normals as given), independently of :mod:`forcectl.task.forces`.
"""
from __future__ import annotations

import os
import signal
import tempfile
from pathlib import Path
import struct
import time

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


# ---------------------------------------------------------------------- the figures' data, on a hand-made run
def _figure_run(N=40, n=3, m=1, window=(0.1, 0.3), title=None, seed=0, with_fd=True, with_ft=True):
    """t = 0, 0.01, …; random signals; the plot window in ``meta`` (a title if given)."""
    rng = np.random.default_rng(seed)
    t = 0.01 * np.arange(N)
    sig = {"q": rng.normal(size=(N, n)), "qd": rng.normal(size=(N, n)), "qhat": rng.normal(size=(N, n)),
           "x": rng.normal(size=(N, 3)), "xd": rng.normal(size=(N, 3)), "F": rng.normal(size=(N, 3)),
           "lambda": rng.normal(size=(N, m)), "lambda_d": rng.normal(size=(N, m)),
           "V": np.exp(rng.normal(size=N)), "norm_x": np.exp(rng.normal(size=N))}
    if with_fd:
        sig["F_d"] = rng.normal(size=(N, 3))
    if with_ft:
        sig["F_t"] = np.abs(rng.normal(size=N))
    meta = {"plot_window": window} if window is not None else {}
    if title:
        meta["title"] = title
    return Result(t=t, signals=sig, meta=meta)


def _by_title(fig):
    return {ax.get_title(loc="left"): ax for ax in fig.axes}


def _only_line(ax):
    (ln,) = ax.get_lines()
    return np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)


def test_fig2_plots_q_tilde_and_z_of_every_joint_over_the_plot_window():
    """Panel a)–c): q̃ᵢ = qᵢ − q_d,ᵢ; d)–f): zᵢ = qᵢ − q̂ᵢ; t ∈ [0.1, 0.3] both ends included (to 1e-9, the
    ties included: 0.1 = (0.1 + 1e-9) − 1e-9 in floating point)."""
    assert (0.1 + 1e-9) - 1e-9 == 0.01 * 10 and (0.3 - 1e-9) + 1e-9 == 0.01 * 30
    r = _figure_run(window=(0.1 + 1e-9, 0.3 - 1e-9))
    sel = slice(10, 31)
    fig = figures.fig2(r)
    axes = _by_title(fig)
    assert list(axes) == ["a) tracking error q̃1", "d) observation error z1", "b) tracking error q̃2",
                          "e) observation error z2", "c) tracking error q̃3", "f) observation error z3"]
    for i in range(3):
        x, y = _only_line(axes[f"{'abc'[i]}) tracking error q̃{i + 1}"])
        assert np.array_equal(x, r.t[sel]) and np.array_equal(y, (r["q"] - r["qd"])[sel, i])
        assert axes[f"{'abc'[i]}) tracking error q̃{i + 1}"].get_ylabel() == f"q̃{i + 1} [rad]"
        x, y = _only_line(axes[f"{'def'[i]}) observation error z{i + 1}"])
        assert np.array_equal(x, r.t[sel]) and np.array_equal(y, (r["q"] - r["qhat"])[sel, i])
        assert axes[f"{'def'[i]}) observation error z{i + 1}"].get_ylabel() == f"z{i + 1} [rad]"
    assert [ax.get_xlabel() for ax in fig.axes[-2:]] == ["t [s]", "t [s]"]
    assert fig._suptitle.get_text() == "Tracking and observation errors in joint coordinates"
    assert figures.fig2(_figure_run(title="my run"))._suptitle.get_text() == "my run"
    # without a plot window: the whole run
    x, _ = _only_line(figures.fig2(_figure_run(window=None, n=1)).axes[0])
    assert np.array_equal(x, 0.01 * np.arange(40))


def test_fig3_plots_the_cartesian_errors_and_the_measured_and_desired_force():
    r = _figure_run()
    sel = slice(10, 31)
    fig = figures.fig3(r)
    axes = _by_title(fig)
    assert sorted(axes) == [f"{'abc'[i]}) tracking error {c}\u0303" for i, c in enumerate("xyz")] + \
        ["d) force Fx", "e) force Fy", "f) force Fz"]
    for i, c in enumerate("xyz"):
        ax = axes[f"{'abc'[i]}) tracking error {c}\u0303"]
        x, y = _only_line(ax)
        assert np.array_equal(x, r.t[sel]) and np.array_equal(y, (r["x"] - r["xd"])[sel, i])
        assert ax.get_ylabel() == f"{c}\u0303 [m]"
        ax = axes[f"{'def'[i]}) force F{c}"]
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        assert sorted(lines) == ["desired", "measured"] and ax.get_ylabel() == f"F{c} [N]"
        assert np.array_equal(lines["measured"].get_ydata(), r["F"][sel, i])
        assert np.array_equal(lines["desired"].get_ydata(), r["F_d"][sel, i])
        assert np.array_equal(lines["desired"].get_xdata(), r.t[sel])
        assert lines["measured"].get_linestyle() == "-" and lines["desired"].get_linestyle() == "--"
    legend = axes["d) force Fx"].get_legend()
    assert [tx.get_text() for tx in legend.get_texts()] == ["measured", "desired"]
    assert [ax.get_xlabel() for ax in fig.axes[-2:]] == ["t [s]", "t [s]"]
    assert fig._suptitle.get_text() == "Tracking errors in Cartesian coordinates and contact forces"
    assert figures.fig3(_figure_run(title="run 7"))._suptitle.get_text() == "run 7"
    # a run logged before F_d existed: the desired force is not drawn (NaN), the measured one is
    ax = _by_title(figures.fig3(_figure_run(with_fd=False)))["e) force Fy"]
    lines = {ln.get_label(): np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()}
    assert np.all(np.isnan(lines["desired"])) and len(lines["desired"]) == 21
    assert np.array_equal(lines["measured"], r["F"][sel, 1])


def test_force_figure_plots_each_constraints_lambda_and_the_tangential_force():
    """m = 2: panels a) λ1, b) λ2 (measured vs desired), c) |F_t| against 0; the labels name the planes."""
    r = _figure_run(m=2, title="corner")
    r.meta["surface"] = {"type": "planes", "normals": [[1, 0, 0], [0, 0, 1]], "points": [[0.5, 0, 0], [0, 0, 0.25]]}
    sel = slice(10, 31)
    fig = figures.forces(r)
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert titles == ["a) normal force λ1: plane 1, normal (1, 0, 0) through (0.5, 0, 0)",
                      "b) normal force λ2: plane 2, normal (0, 0, 1) through (0, 0, 0.25)",
                      "c) tangential (friction) force |F_t|"]
    for i in range(2):
        lines = {ln.get_label(): ln for ln in fig.axes[i].get_lines()}
        assert np.array_equal(lines["measured"].get_ydata(), r["lambda"][sel, i])
        assert np.array_equal(lines["desired"].get_ydata(), r["lambda_d"][sel, i])
        assert np.array_equal(lines["measured"].get_xdata(), r.t[sel])
        assert fig.axes[i].get_ylabel() == f"λ{i + 1} [N]"
    lines = {ln.get_label(): ln for ln in fig.axes[2].get_lines()}
    assert np.array_equal(lines["measured"].get_ydata(), r["F_t"][sel])
    assert np.array_equal(lines["desired"].get_ydata(), np.zeros(21))
    assert np.array_equal(lines["desired"].get_xdata(), r.t[sel])
    assert fig.axes[2].get_ylabel() == "F_t [N]" and fig.axes[2].get_xlabel() == "t [s]"
    assert [tx.get_text() for tx in fig.axes[0].get_legend().get_texts()] == ["measured", "desired"]
    assert fig._suptitle.get_text() == "corner"
    # m = 1: "λ" without an index, the default title, no F_t logged: NaN
    fig = figures.forces(_figure_run(with_ft=False))
    assert fig.axes[0].get_title(loc="left") == "a) normal force λ: constraint 1" and fig.axes[0].get_ylabel() == "λ [N]"
    assert fig.axes[1].get_title(loc="left") == "b) tangential (friction) force |F_t|"
    assert np.all(np.isnan(np.asarray(fig.axes[1].get_lines()[0].get_ydata(), float)))
    assert fig._suptitle.get_text() == "Normal force per constraint and tangential force"


def test_lyapunov_figure_plots_v_and_the_state_norm_on_a_log_scale():
    """Over the whole run (not the plot window); values ≤ 0 are not drawn (NaN) on the log axis."""
    r = _figure_run()
    r.signals["V"][[3, 7]] = [0.0, -1.0]
    r.signals["norm_x"][5] = 0.0
    fig = figures.lyapunov(r)
    ax1, ax2 = fig.axes
    x, y = _only_line(ax1)
    expect = r["V"].copy()
    expect[[3, 7]] = np.nan
    assert np.array_equal(x, r.t) and np.array_equal(y, expect, equal_nan=True)
    x, y = _only_line(ax2)
    expect = r["norm_x"].copy()
    expect[5] = np.nan
    assert np.array_equal(x, r.t) and np.array_equal(y, expect, equal_nan=True)
    assert ax1.get_yscale() == "log" and ax2.get_yscale() == "log"
    assert ax1.get_ylabel() == "V(x)" and ax2.get_ylabel() == "‖x‖" and ax2.get_xlabel() == "t [s]"
    assert ax1.get_title(loc="left") == "Lyapunov function (37), true q̇"
    assert ax2.get_title(loc="left") == "state norm (32), x = (s, r, ΔF)"


def test_figure_panels_are_placed_by_fixed_margins():
    """The panels are placed by margins in inches, whatever the figure's size: 0.85 left (tick labels, the y
    label, a ×10ⁿ offset), 0.2 right, 0.5 below (the x label), 0.35 above plus 0.3 for a suptitle; 0.95 between
    columns and 0.55 between rows; the panels share the rest equally."""
    r = _figure_run(m=2)
    for fig, rows, cols, title in ((figures.fig2(r), 3, 2, True), (figures.fig3(r), 3, 2, True),
                                   (figures.forces(r), 3, 1, True), (figures.lyapunov(r), 2, 1, False)):
        w, h = fig.get_size_inches()
        boxes = [ax.get_position() for ax in fig.axes]
        assert len(boxes) == rows * cols
        top = 0.35 + (0.3 if title else 0.0)
        pw = (w - 0.85 - 0.2 - (cols - 1) * 0.95) / cols
        ph = (h - 0.5 - top - (rows - 1) * 0.55) / rows
        for k, b in enumerate(boxes):  # row-major
            i, j = divmod(k, cols)
            assert b.x0 * w == pytest.approx(0.85 + j * (pw + 0.95)) and b.width * w == pytest.approx(pw)
            assert (1 - b.y1) * h == pytest.approx(top + i * (ph + 0.55)) and b.height * h == pytest.approx(ph)
        assert min(b.y0 for b in boxes) * h == pytest.approx(0.5)
        assert (1 - max(b.x1 for b in boxes)) * w == pytest.approx(0.2)


def test_constraint_labels_of_every_surface_kind():
    labels = figures.constraint_labels
    assert labels({"type": "plane", "normal": [-1, 0, 0], "point": [0.62612345, 0, 0]}, 1) == \
        ["plane, normal (-1, 0, 0) through (0.6261, 0, 0)"]
    assert labels({"type": "sphere", "center": [0.8, 0, 0.5], "radius": 0.174}, 1) == \
        ["sphere (outside), centre (0.8, 0, 0.5), radius 0.174"]
    assert labels({"type": "sphere", "center": [0, 0, 0], "radius": 2, "outside": False}, 1) == \
        ["sphere (inside), centre (0, 0, 0), radius 2"]
    assert labels({"type": "cylinder", "point": [0, 0, 0], "axis": [0, 0, 1], "radius": 0.1}, 1) == \
        ["cylinder (outside), axis (0, 0, 1) through (0, 0, 0), radius 0.1"]
    assert labels({"type": "planes", "normals": [[1, 0, 0], [0, 1, 0]], "points": [[0, 0, 0], [0, 0.2, 0]]}, 2) == \
        ["plane 1, normal (1, 0, 0) through (0, 0, 0)", "plane 2, normal (0, 1, 0) through (0, 0.2, 0)"]
    assert labels({"type": "custom", "class": "pkg.Bowl"}, 1) == ["user surface pkg.Bowl"]
    assert labels({"type": "custom", "class": "pkg.Edge"}, 2) == ["user surface pkg.Edge, constraint 1",
                                                                  "user surface pkg.Edge, constraint 2"]
    assert labels({"type": "custom"}, 1) == ["user surface "]
    assert labels({"type": "torus", "R": 1, "r": 0.2}, 1) == ["torus (R 1, r 0.2)"]
    assert labels({"type": "wedge"}, 2) == ["wedge, constraint 1", "wedge, constraint 2"]
    assert labels({"normal": [1, 0, 0]}, 1) == ["surface (normal [1, 0, 0])"]
    assert labels({}, 1) == ["constraint 1"]


def test_figure_jobs_from_the_argument_the_environment_and_the_machine(monkeypatch):
    fj = figures.figure_jobs
    assert fj(3, 4) == 3 and fj(9, 4) == 4 and fj(0, 4) == 1 and fj(-2, 4) == 1 and fj(2, 1) == 1
    monkeypatch.setenv("FORCECTL_FIGURE_JOBS", " 2 ")
    assert fj(None, 4) == 2 and fj(3, 4) == 3  # an argument wins over the environment
    monkeypatch.setenv("FORCECTL_FIGURE_JOBS", "two")
    with pytest.raises(ValueError, match=r"^FORCECTL_FIGURE_JOBS must be an integer, got 'two'$"):
        fj(None, 4)
    monkeypatch.delenv("FORCECTL_FIGURE_JOBS")
    monkeypatch.setattr(figures.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(figures.threading, "active_count", lambda: 1)
    monkeypatch.setattr(figures.sys, "platform", "linux")
    assert fj(None, 4) == 4  # one process per figure
    monkeypatch.setattr(figures.threading, "active_count", lambda: 2)
    assert fj(None, 4) == 1  # another thread: no fork
    monkeypatch.setattr(figures.threading, "active_count", lambda: 1)
    monkeypatch.setattr(figures.os, "sched_getaffinity", lambda pid: {0})
    assert fj(None, 4) == 1  # one core
    monkeypatch.setattr(figures.os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(figures.sys, "platform", "darwin")
    assert fj(None, 4) == 1
    monkeypatch.setattr(figures.sys, "platform", "linux")
    monkeypatch.setenv("FORCECTL_FIGURE_JOBS", "   ")  # blank: as if unset
    assert fj(None, 4) == 4


def test_save_all_writes_the_figures_of_the_run_forked_or_not(tmp_path, monkeypatch):
    """fig2, fig3, forces (m > 0), lyapunov (a finite V): each file drawn once, from this run, at the dpi
    asked; with jobs > 1 by that many processes (forked children that ignore SIGINT/SIGTERM — the parent
    finishes the folder — and never come back from save_all), the same files either way; the figures of a
    child that fails are drawn here afterwards."""
    log = tmp_path / "log"
    log.mkdir()

    def fake(name):
        def draw(r):
            from matplotlib.figure import Figure

            if os.environ.get("KILL_THE_DRAWER") and os.getpid() != parent:
                os._exit(3)
            if os.environ.get("SIGNAL_THE_DRAWER") and os.getpid() != parent:
                os.kill(os.getpid(), signal.SIGTERM)  # a Ctrl-C or kill reaching the child: it draws on
                os.kill(os.getpid(), signal.SIGINT)
            with open(log / f"{name}.{os.getpid()}.{time.monotonic_ns()}", "w") as f:
                f.write(str(r.meta.get("title")))
            fig = Figure(figsize=(1, 1))
            fig.text(0.5, 0.5, name)
            return fig
        return draw

    def drawn():
        """figure → [(process, title of the run it was drawn from)]; the log emptied."""
        out = {}
        for p in sorted(log.iterdir()):
            name, pid, _ = p.name.split(".")
            out.setdefault(name, []).append((int(pid), p.read_text()))
            p.unlink()
        return out

    for name in ("fig2", "fig3", "forces", "lyapunov"):
        monkeypatch.setattr(figures, name, fake(name))
    parent = os.getpid()
    r = _figure_run(title="this run")
    for d in "abcdef":
        (tmp_path / d).mkdir()
    names = ["fig2.png", "fig3.png", "forces.png", "lyapunov.png"]
    paths = figures.save_all(r, tmp_path / "a", dpi=20, jobs=1)
    assert paths == [tmp_path / "a" / n for n in names]
    assert drawn() == {n[:-4]: [(parent, "this run")] for n in names}
    w, h = struct.unpack(">II", (tmp_path / "a" / "fig2.png").read_bytes()[16:24])
    assert (w, h) == (20, 20)  # 1 × 1 in at 20 dpi
    for jobs, env in ((3, None), (2, "1")):
        if env:
            monkeypatch.setenv("SIGNAL_THE_DRAWER", env)
        out = tmp_path / ("b" if jobs == 3 else "c")
        paths = figures.save_all(r, out, dpi=20, jobs=jobs)
        if os.getpid() != parent:  # a child that came back from save_all: end it (the parent then sees it fail)
            os._exit(99)
        assert paths == [out / n for n in names]
        for n in names:
            assert (out / n).read_bytes() == (tmp_path / "a" / n).read_bytes()
        got = drawn()
        assert sorted(got) == [n[:-4] for n in names] and all(len(v) == 1 for v in got.values()), got
        assert {v[0][1] for v in got.values()} == {"this run"}
        procs = {v[0][0] for v in got.values()}
        assert len(procs) == jobs and parent in procs  # one share here, the others in children
        assert got["fig2"][0][0] == parent and got["fig3"][0][0] != parent  # share 0 is this process's
    monkeypatch.delenv("SIGNAL_THE_DRAWER")
    # no constraint: no force figure; V never finite: no Lyapunov figure
    r0 = _figure_run(m=0)
    r0.signals["V"][:] = np.nan
    assert figures.save_all(r0, tmp_path / "d", jobs=1) == [tmp_path / "d" / "fig2.png", tmp_path / "d" / "fig3.png"]
    r1 = _figure_run()
    del r1.signals["V"]
    assert [p.name for p in figures.save_all(r1, tmp_path / "e", jobs=1)] == ["fig2.png", "fig3.png", "forces.png"]
    drawn()
    # a child that dies: its figures are drawn here afterwards
    monkeypatch.setenv("KILL_THE_DRAWER", "1")  # every child dies before it draws anything
    figures.save_all(r, tmp_path / "f", dpi=20, jobs=2)
    for n in names:
        assert (tmp_path / "f" / n).read_bytes() == (tmp_path / "a" / n).read_bytes()
    assert {k: [p for p, _ in v] for k, v in drawn().items()} == {n[:-4]: [parent] for n in names}


def test_figures_are_black_and_white_at_their_sizes():
    """The paper's style: every data line black, 0.8 pt, measured solid and desired dashed; titles at the left
    of each panel in 9 pt; a light grid (the log axes' also at their minor ticks); the error axes in scientific
    notation outside 10⁻² … 10²; the sizes (inches): fig2 9 × (2.2n + 0.6), fig3 9 × 7.2, forces
    9 × (2.2(m + 1) + 0.6), lyapunov 8 × 5; each figure's panels share their time axis; a suptitle gets room
    above the panels, the Lyapunov plot has none."""
    import matplotlib.colors as mcolors

    r = _figure_run(m=2)
    figs = {"fig2": figures.fig2(r), "fig3": figures.fig3(r), "forces": figures.forces(r), "lyapunov": figures.lyapunov(r)}
    sizes = {"fig2": (9, 2.2 * 3 + 0.6), "fig3": (9, 7.2), "forces": (9, 2.2 * 3 + 0.6), "lyapunov": (8, 5)}
    for name, fig in figs.items():
        assert tuple(fig.get_size_inches()) == pytest.approx(sizes[name]), name
        for ax in fig.axes:
            for ln in ax.get_lines():
                t_plot = r.t if name == "lyapunov" else r.t[10:31]  # the plot window (0.1, 0.3)
                assert np.array_equal(np.asarray(ln.get_xdata(), float), t_plot), (name, ln)
                assert mcolors.to_hex(ln.get_color()) == "#000000" and ln.get_linewidth() == 0.8, (name, ln)
                assert ln.get_linestyle() == ("--" if ln.get_label() == "desired" else "-"), (name, ln.get_label())
            assert ax._left_title.get_text() and ax._left_title.get_fontsize() == 9 and not ax.title.get_text()
            grid = ax.get_xgridlines()[0]
            assert grid.get_visible() and grid.get_linewidth() == 0.3
            assert ax.yaxis._minor_tick_kw.get("gridOn", False) is (name == "lyapunov"), name
            assert ax.get_shared_x_axes().joined(ax, fig.axes[0]), name
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        assert len(legends) == (0 if name in ("fig2", "lyapunov") else 1)
        for lg in legends:  # small, where it hides the least data
            assert lg._loc == 0 and lg.get_texts()[0].get_fontsize() == 8
        w, h = fig.get_size_inches()
        top = max(ax.get_position().y1 for ax in fig.axes)
        if name == "lyapunov":
            assert fig._suptitle is None and (1 - top) * h == pytest.approx(0.35)
        else:
            assert fig._suptitle.get_fontsize() == 10 and (1 - top) * h == pytest.approx(0.65)
    # scientific notation (×10ⁿ) on the error axes, from |values| outside 10⁻² … 10²; not on the forces
    for axes in (figs["fig2"].axes, figs["fig3"].axes[0::2]):
        for ax in axes:
            fmt = ax.yaxis.get_major_formatter()
            assert fmt._scientific and tuple(fmt._powerlimits) == (-2, 2)
            assert tuple(ax.xaxis.get_major_formatter()._powerlimits) != (-2, 2)  # the time axis: plain
    for ax in (*figs["fig3"].axes[1::2], *figs["forces"].axes):
        assert tuple(ax.yaxis.get_major_formatter()._powerlimits) != (-2, 2)


def test_save_all_returns_in_the_calling_process_only():
    """With forked children, save_all returns in the process that called it (and only there): run in a
    helper process, the helper comes back from it, its children never do."""
    r = _figure_run()
    marks = Path(tempfile.mkdtemp())
    here = Path(tempfile.mkdtemp())
    assert len(figures.save_all(r, here, dpi=10, jobs=1)) == 4  # here too (one process: no fork)
    pid = os.fork()
    if pid == 0:  # the helper: save_all with two processes, then say that it came back and leave
        code = 1
        try:
            figures.save_all(r, marks, dpi=10, jobs=2)
            (marks / f"returned-{os.getpid()}").write_text("")
            code = 7
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 7
    assert [p.name for p in marks.glob("returned-*")] == [f"returned-{pid}"]
    assert sorted(p.name for p in marks.glob("*.png")) == ["fig2.png", "fig3.png", "forces.png", "lyapunov.png"]
