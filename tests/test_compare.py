"""`forcectl compare`: every controller on one scenario, one table."""
from __future__ import annotations

import csv
import math
import os

import numpy as np
import pytest

from forcectl.cli.main import main
from forcectl.studies.compare import COMPARE_METRICS, UnknownControllerError, compare, controller_spec
from forcectl.scenario import COMPARE_ENTRIES, CONTROLLER_TYPES, load_scenario

SHORT = ["timing.t_end=16.5", "metrics.transient=0.5"]


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    """All six controllers on 1.5 s of the exact-model reference (no per-run figures, for speed)."""
    out = tmp_path_factory.mktemp("cmp")
    sc = load_scenario("a465-paper", SHORT)
    return compare(scenario=sc, out=out, figures=False), out


def test_table_has_every_metric_for_every_controller(comparison):
    cmp, out = comparison
    assert cmp.controllers == list(COMPARE_ENTRIES)  # default: the paper's, all baselines and the extensions
    with open(out / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == list(COMPARE_ENTRIES)
    assert list(rows[0]) == ["controller"] + [k for k, _ in COMPARE_METRICS]
    for r in rows:
        assert r["diverged"] == "false"
        assert r["diverged_at"] == ""
        assert r["status"] == "ok"
        for key, _ in COMPARE_METRICS:
            if key in ("diverged", "diverged_at", "status"):
                continue
            assert r[key] != "", (r["controller"], key)
            assert math.isfinite(float(r[key])), (r["controller"], key)
        assert float(r["saturated_time"]) == 0.0  # no actuator model in a465-paper
    # each run has its folder, with the controller it ran recorded in its scenario.yaml
    for name in COMPARE_ENTRIES:
        assert (out / name / "timeseries.csv").is_file()
        text = (out / name / "scenario.yaml").read_text()
        assert f"type: {name.split('+')[0]}" in text
        assert ("force_source: estimated" in text) == name.endswith("+estimated_force")
    text = cmp.table()
    for _, label in COMPARE_METRICS:
        assert label in text


def test_same_plant_sensors_and_reference_for_all(comparison):
    """Same scenario apart from the controller: same samples, same reference, same start."""
    cmp, _ = comparison
    ref = cmp.results["hybrid_observer"]
    for name, res in cmp.results.items():
        assert res.t.shape == ref.t.shape and (res.t == ref.t).all()
        assert (res["xd"] == ref["xd"]).all() and (res["lambda_d"] == ref["lambda_d"]).all()
        assert (res["q"][0] == ref["q"][0]).all()
    # the full-state row is exact in velocity; 1 s after the start the paper's controller is still
    # settling from its 0.01 rad initial observation error, yet already within issue 2's bounds
    assert cmp.row("full_state")["rms_velocity_error"] == 0.0
    paper = cmp.row("hybrid_observer")
    assert paper["rms_delta_lambda"] < 0.05
    assert paper["rms_cartesian_error"] < 1e-4


def test_baselines_inherit_the_scenarios_gains():
    sc = load_scenario("a465-paper", ["controller.K_R=[25, 26, 27]", "controller.beta=12",
                                      "compare.overrides.dirty_derivative.cutoff_hz=33"])
    for name in ("full_state", "backward_difference", "dirty_derivative"):
        spec = controller_spec(sc, name)
        assert spec.K_R == [25, 26, 27] and spec.beta == 12 and spec.Lambda == sc.controller.Lambda
    assert controller_spec(sc, "dirty_derivative").cutoff_hz == 33
    assert controller_spec(sc, "hybrid_observer") == sc.controller
    assert controller_spec(sc, "impedance").stiffness == 1000.0  # nothing in common: its own defaults


def test_unknown_controller_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(UnknownControllerError) as exc:
        compare(scenario="a465-paper", controllers=["hybrid_observer", "pid"], out=tmp_path)
    msg = str(exc.value)
    assert "'pid'" in msg
    for name in CONTROLLER_TYPES:
        assert name in msg
    assert not any(tmp_path.iterdir())  # nothing ran
    code = main(["compare", "a465-paper", "--controllers", "full_state,bogus", "--out", str(tmp_path / "x"), "-q"])
    assert code == 2
    err = capsys.readouterr().err
    assert "unknown controller 'bogus'" in err and "backward_difference" in err


def test_a_diverged_run_is_a_row_not_a_crash(tmp_path, capsys):
    """The paper's literal gains diverge on this model; the full-state law with the same K_R does not."""
    code = main(["compare", "a465-paper-gains", "--controllers", "hybrid_observer,full_state",
                 "--set", "timing.t_end=15.5", "--out", str(tmp_path), "-q"])
    assert code == 1  # everything written, and the exit status (and the last line) say that a run diverged
    with open(tmp_path / "compare.csv") as f:
        rows = {r["controller"]: r for r in csv.DictReader(f)}
    assert rows["hybrid_observer"]["diverged"] == "true"
    assert 15.0 < float(rows["hybrid_observer"]["diverged_at"]) < 15.5
    assert rows["full_state"]["diverged"] == "false"
    out = capsys.readouterr()
    assert "hybrid_observer" in out.out and "diverged" in out.out
    last = out.out.strip().splitlines()[-1]
    assert last.startswith("diverged: 1 of 2 controllers: hybrid_observer at t = 15.") and str(tmp_path) in last
    for stem in ("compare_force_error", "compare_tracking_error", "compare_velocity_error", "compare_torque"):
        assert (tmp_path / f"{stem}.png").stat().st_size > 1000
    assert (tmp_path / "hybrid_observer" / "metrics.json").is_file()


def test_plant_option_runs_every_controller_on_that_plant(tmp_path):
    code = main(["compare", "a465-paper", "--plant", "compliant", "--controllers", "backward_difference,parallel",
                 "--set", "timing.t_end=15.3", "--out", str(tmp_path), "-q"])
    assert code == 0
    for name in ("backward_difference", "parallel"):
        assert "type: compliant" in (tmp_path / name / "scenario.yaml").read_text()


def test_each_runs_own_figures_only_with_run_figures(tmp_path):
    """By default compare draws the four overlays and no per-run figure (about a CPU second each);
    --run-figures adds each run's fig2/fig3/forces/lyapunov to its folder; --no-figures draws none."""
    base = ["compare", "a465-paper", "--controllers", "full_state", "--set", "timing.t_end=15.3", "-q",
            "--workers", "1"]
    overlays = ["compare_force_error.png", "compare_tracking_error.png", "compare_velocity_error.png",
                "compare_torque.png"]
    assert main(base + ["--out", str(tmp_path / "default")]) == 0
    assert all((tmp_path / "default" / f).stat().st_size > 1000 for f in overlays)
    assert not list((tmp_path / "default" / "full_state").glob("*.png"))
    assert main(base + ["--out", str(tmp_path / "all"), "--run-figures"]) == 0
    assert all((tmp_path / "all" / f).is_file() for f in overlays)
    assert sorted(p.name for p in (tmp_path / "all" / "full_state").glob("*.png")) == [
        "fig2.png", "fig3.png", "forces.png", "lyapunov.png"]
    assert main(base + ["--out", str(tmp_path / "none"), "--no-figures", "--run-figures"]) == 0
    assert not list((tmp_path / "none").rglob("*.png"))


# ---------------------------------------------------------------------- the table's cells, rows and text
def test_cells_of_the_csv_and_of_the_text_table():
    from forcectl.studies.compare import _csv_cell, _text_cell

    cases = [(None, "", "-"), (math.nan, "", "-"), (math.inf, "", "-"), (-math.inf, "", "-"), (True, "true", "yes"),
             (False, "false", "no"), (0.000123456789, "0.000123457", "1.235e-04"), (2.0, "2", "2.000e+00"),
             (1234567.0, "1.23457e+06", "1.235e+06"), (3, "3", "3"), ("ok", "ok", "ok")]
    for v, csv_text, text in cases:
        assert (_csv_cell(v), _text_cell(v)) == (csv_text, text), v


def _result(t, metrics, status="ok", **signals):
    from forcectl.results.result import Result

    r = Result(t=np.asarray(t, dtype=float), signals={k: np.asarray(v) for k, v in signals.items()},
               meta={"status": status, "T": 0.01})
    r.metrics = dict(metrics)
    return r


def test_saturated_time_after_the_transient_from_the_actuators_or_the_flags():
    """The actuator model's figure when the metrics have it (after the transient first); else the samples
    at or after t_from with any joint saturated, times T; 0 without actuators or samples."""
    from forcectl.studies.compare import _saturated_time

    t = [0.0, 0.01, 0.02, 0.03, 0.04]
    flags = [[1, 0], [0, 0], [0, 1], [1, 1], [0, 0]]
    assert _saturated_time(_result(t, {"saturated_time_after_transient": 0.5, "saturated_time": 0.7})) == 0.5
    assert _saturated_time(_result(t, {"saturated_time_after_transient": None, "saturated_time": 0.7})) == 0.7
    assert _saturated_time(_result(t, {"t_from": 0.02}, saturated=flags)) == pytest.approx(0.02)  # 0.02, 0.03
    assert _saturated_time(_result(t, {"t_from": 0.02 + 1e-13}, saturated=flags)) == pytest.approx(0.02)
    assert _saturated_time(_result(t, {}, saturated=flags)) == pytest.approx(0.03)  # from the first sample
    assert _saturated_time(_result(t, {"t_from": 0.0}, saturated=[[0.4, 0], [0.6, 0], [0.5, 0], [0, 0], [0, 0]])) == \
        pytest.approx(0.01)  # a flag is set above one half
    assert _saturated_time(_result(t, {})) == 0.0 and _saturated_time(_result([], {}, saturated=[])) == 0.0
    assert isinstance(_saturated_time(_result(t, {"saturated_time": 1})), float)


def test_a_row_holds_every_metric_nan_when_missing_and_the_divergence():
    from forcectl.errors import DivergenceError
    from forcectl.studies.compare import _row

    m = {k: float(i) + 0.5 for i, (k, _) in enumerate(COMPARE_METRICS)}
    m["peak_torque"] = 7  # an int is a number
    m["rms_velocity_error"] = "n/a"  # not a number
    del m["max_cartesian_error"]
    r = _row("full_state", _result([0.0, 0.01], m, status="diverged"), DivergenceError(15.25, "q", 1.0, ""))
    assert list(r) == ["controller"] + [k for k, _ in COMPARE_METRICS if k not in (
        "saturated_time", "diverged", "diverged_at", "status")] + ["saturated_time", "diverged", "diverged_at", "status"]
    assert r["controller"] == "full_state" and r["rms_delta_lambda"] == 0.5 and r["peak_torque"] == 7.0
    assert math.isnan(r["max_cartesian_error"]) and math.isnan(r["rms_velocity_error"])
    assert (r["diverged"], r["diverged_at"], r["status"]) == (True, 15.25, "diverged")
    assert r["saturated_time"] == m["saturated_time"]  # from the metrics of the actuators
    ok = _row("x", _result([0.0], {}), None)
    assert ok["diverged"] is False and math.isnan(ok["diverged_at"]) and ok["status"] == "ok"


def test_the_comparison_csv_and_text_table_whole(tmp_path):
    from forcectl.studies.compare import ComparisonResult

    def row(name, base, diverged):
        r = {"controller": name}
        for i, (k, _) in enumerate(COMPARE_METRICS):
            r[k] = base * (i + 1)
        r.update(diverged=diverged, diverged_at=15.5 if diverged else math.nan, status="diverged" if diverged else "ok")
        return r

    rows = [row("hybrid_observer", 0.001, False), row("dirty_derivative", 2.0, True)]
    res = {"hybrid_observer": _result([15.0, 15.01], {"t_from": 15.5}), "dirty_derivative": _result([15.0], {})}
    cmp = ComparisonResult(scenario="s1", rows=rows, results=res)
    assert cmp.controllers == ["hybrid_observer", "dirty_derivative"]
    assert cmp.columns == ["controller"] + [k for k, _ in COMPARE_METRICS]
    assert cmp.row("dirty_derivative") is rows[1]
    with pytest.raises(KeyError, match=r"no row for controller 'pid'; rows: \['hybrid_observer', 'dirty_derivative'\]"):
        cmp.row("pid")
    cmp.to_csv(tmp_path / "c.csv")
    head = ",".join(cmp.columns)
    assert (tmp_path / "c.csv").read_text().splitlines() == [
        head, "hybrid_observer,0.001,0.002,0.003,0.004,0.005,0.006,0.007,0.008,false,,ok",
        "dirty_derivative,2,4,6,8,10,12,14,16,true,15.5,diverged"]
    df = cmp.to_pandas()
    assert list(df.index) == cmp.controllers and list(df.columns) == cmp.columns[1:]
    partial = ComparisonResult(scenario="s", rows=[{"controller": "a", "status": "ok"}], results={})
    assert list(partial.to_pandas().columns) == cmp.columns[1:]  # every column, NaN where a row has none
    assert df.loc["dirty_derivative", "peak_torque"] == 14.0
    w0 = max(len(lbl) for _, lbl in COMPARE_METRICS) + 2
    w = len("dirty_derivative") + 2  # the widest name + 2
    lines = cmp.table().splitlines()
    assert lines[:4] == ["scenario s1: comparison", "(after the transient: t >= 15.5 s)",
                         "metric".ljust(w0) + "hybrid_observer".rjust(w) + "dirty_derivative".rjust(w),
                         "-" * (w0 + 2 * w)]
    assert lines[4] == "RMS |d_lambda| [N]".ljust(w0) + "1.000e-03".rjust(w) + "2.000e+00".rjust(w)
    assert lines[-3] == "diverged".ljust(w0) + "no".rjust(w) + "yes".rjust(w)
    assert lines[-2] == "diverged at t [s]".ljust(w0) + "-".rjust(w) + "1.550e+01".rjust(w)
    assert len(lines) == 4 + len(COMPARE_METRICS)
    # no metrics window known (every run without samples after it): no such line; narrow names: 13 wide
    short = ComparisonResult(scenario="s2", rows=[row("a", 1.0, False)],
                             results={"a": _result([15.0], {"t_from": 15.0, "note": "no samples"})})
    lines = short.table().splitlines()
    assert lines[1] == "metric".ljust(w0) + "a".rjust(13) and len(lines) == 3 + len(COMPARE_METRICS)


def test_controller_specs_of_the_extensions_and_unknown_names():
    """``+estimated_force`` is the controller without its force sensor; ``+nominal_model`` without friction
    compensation (for the types that have it); the scenario's own type keeps every setting and takes
    compare.overrides on top; an unknown name is refused naming the known ones."""
    sc = load_scenario("a465-paper", ["controller.k_d=61.0", "compare.overrides.hybrid_observer.beta=13.0",
                                      "controller.coulomb_compensation=true"])
    own = controller_spec(sc, "hybrid_observer")
    assert own.k_d == 61.0 and own.beta == 13.0 and own.coulomb_compensation is True
    est = controller_spec(sc, "hybrid_observer+estimated_force")
    assert est.force_source == "estimated" and est.k_d == 61.0 and est.beta == 13.0
    assert controller_spec(sc, "hybrid_observer").force_source != "estimated"
    nom = controller_spec(sc, "hybrid_observer+nominal_model")
    assert nom.coulomb_compensation is False and nom.contact_friction == 0.0 and nom.k_d == 61.0
    both = controller_spec(sc, "hybrid_observer+estimated_force+nominal_model")
    assert both.force_source == "estimated" and both.coulomb_compensation is False
    fs = controller_spec(sc, "full_state+nominal_model")  # no friction settings: only the type
    assert fs.type == "full_state" and not hasattr(fs, "coulomb_compensation")
    assert controller_spec(sc, "full_state").K_R == sc.controller.K_R
    assert controller_spec(sc, "full_state").beta == sc.controller.beta  # shared: the scenario's, not the override
    with pytest.raises(UnknownControllerError) as ei:
        controller_spec(sc, "pid")
    assert str(ei.value) == f"unknown controller 'pid'; known controllers: {', '.join(COMPARE_ENTRIES)}"
    assert ei.value.name == "pid" and ei.value.known == list(COMPARE_ENTRIES) and isinstance(ei.value, ValueError)


def test_compare_in_this_process_rows_from_each_runs_metrics(tmp_path):
    """Two controllers on 20 ms: the rows in the order asked, each the run's own metrics; the csv the rows;
    the specs those of controller_spec; a progress display per run, with the run's duration, closed."""
    from forcectl.errors import ForcectlError
    from forcectl.studies.compare import _row

    sc = load_scenario("a465-paper", ["timing.t_end=15.02"])
    with pytest.raises(ForcectlError, match=r"^no controllers to compare; known controllers: hybrid_observer, "):
        compare(scenario=sc, controllers=[])
    with pytest.raises(ForcectlError, match=r"^controller listed twice in \['full_state', 'full_state'\]$"):
        compare(scenario=sc, controllers=["full_state", "full_state"])
    with pytest.raises(UnknownControllerError, match="'nope'"):
        compare(scenario=sc, controllers=["full_state", "nope"], out=tmp_path / "never")
    assert not (tmp_path / "never").exists()
    shown = []

    class Bar:
        def __init__(self, name, duration):
            shown.append([name, duration, False])

        def __call__(self, done):
            shown[-1].append(done)

        def close(self):
            shown[-1][2] = True

    names = ["full_state", "hybrid_observer"]
    cmp = compare(scenario=sc, controllers=names, out=tmp_path / "c", figures=False, progress=Bar)
    assert cmp.controllers == names and set(cmp.results) == set(names) and set(cmp.wall_time) == set(names)
    assert [s[0] for s in shown] == names and all(s[2] for s in shown)
    assert all(len(s) > 3 for s in shown)  # each display was told how far its run got
    assert all(s[1] == pytest.approx(0.02, abs=1e-12) for s in shown)
    for name in names:
        want = _row(name, cmp.results[name], None)
        got = cmp.row(name)
        assert list(got) == list(want)
        for k in want:
            assert got[k] == want[k] or (got[k] != got[k] and want[k] != want[k]), k
        assert cmp.specs[name] == controller_spec(sc, name).model_dump(mode="json")
        assert cmp.results[name].metrics["rms_delta_lambda"] == got["rms_delta_lambda"]
    with open(tmp_path / "c" / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == names
    assert float(rows[1]["rms_delta_lambda"]) == pytest.approx(cmp.row("hybrid_observer")["rms_delta_lambda"], rel=1e-5)
    assert not list((tmp_path / "c").glob("*.png"))  # figures=False
    assert cmp.out == tmp_path / "c" and cmp.scenario == sc.name


def test_an_interrupted_compare_keeps_the_finished_runs_and_the_partial_one(tmp_path, monkeypatch):
    import forcectl.sim.experiment as experiment
    from forcectl.errors import Interrupted

    sc = load_scenario("a465-paper", ["timing.t_end=15.02"])
    real = experiment.run
    calls = []

    def second_stops(**kw):
        calls.append(kw["scenario"].controller.type)
        res = real(**kw)
        if len(calls) == 2:
            raise Interrupted(2, res)
        return res

    monkeypatch.setattr(experiment, "run", second_stops)
    with pytest.raises(Interrupted) as ei:
        compare(scenario=sc, controllers=["full_state", "backward_difference", "hybrid_observer"], out=tmp_path,
                figures=False)
    assert calls == ["full_state", "backward_difference"]  # the third never started
    cmp = ei.value.result
    assert cmp.controllers == ["full_state", "backward_difference"]
    with open(tmp_path / "compare.csv") as f:
        assert [r["controller"] for r in csv.DictReader(f)] == ["full_state", "backward_difference"]


def test_the_overlaid_figures_draw_each_run_over_its_plot_window():
    """Force error (the whole window, and after the transient), the tracking and velocity errors as norms
    (the exact full-state estimate drawn at 1e-12 and labelled so), one torque panel per joint; each line
    the run's own numbers."""
    from forcectl.studies.compare import comparison_figures

    sc = load_scenario("a465-paper", ["timing.t_end=15.05", "metrics.transient=0.02"])
    cmp = compare(scenario=sc, controllers=["full_state", "hybrid_observer"])
    figs = comparison_figures(cmp)
    assert list(figs) == ["compare_force_error", "compare_tracking_error", "compare_velocity_error", "compare_torque"]
    r = cmp.results["hybrid_observer"]
    lo, hi = r.meta["plot_window"]
    sel = (r.t >= lo - 1e-9) & (r.t <= hi + 1e-9)
    ax_all, ax_after = figs["compare_force_error"].axes
    assert [ln.get_label() for ln in ax_all.get_lines()] == ["full_state", "hybrid_observer"]
    ln = ax_all.get_lines()[1]
    assert np.array_equal(ln.get_xdata(), r.t[sel]) and np.array_equal(ln.get_ydata(), r.delta_lambda[sel, 0])
    after = sel & (r.t >= r.metrics["t_from"] - 1e-12)
    assert after.sum() < sel.sum()
    assert np.array_equal(ax_after.get_lines()[1].get_xdata(), r.t[after])
    assert ax_all.get_ylabel() == "λ − λ_d [N]" and ax_after.get_xlabel() == "t [s]"
    assert ax_all.get_title() == f"{sc.name}: force error (true normal force)"
    ax = figs["compare_tracking_error"].axes[0]
    assert ax.get_yscale() == "log" and ax.get_title() == f"{sc.name}: Cartesian tracking error"
    assert np.array_equal(ax.get_lines()[1].get_ydata(), np.maximum(np.linalg.norm(r.x_tilde[sel], axis=1), 1e-12))
    ax = figs["compare_velocity_error"].axes[0]
    assert [ln.get_label() for ln in ax.get_lines()] == ["full_state (exact, drawn at 1e-12)", "hybrid_observer"]
    err = np.linalg.norm(r["qdot"][sel] - r["qdot_o"][sel], axis=1)
    assert np.array_equal(ax.get_lines()[1].get_ydata(), np.maximum(err, 1e-12))
    assert np.all(ax.get_lines()[0].get_ydata() == 1e-12) and ax.get_ylabel() == "‖q̇ − q̇_o‖ [rad/s]"
    assert ax_after.get_title(loc="left") == "after the transient (the metrics window)"
    assert [ln.get_label() for ln in ax_after.get_lines()] == ["full_state", "hybrid_observer"]
    assert [t.get_text() for t in ax_all.get_legend().get_texts()] == ["full_state", "hybrid_observer"]
    for stem, title, ylabel in (("compare_tracking_error", "Cartesian tracking error", "‖x − x_d‖ [m]"),
                                ("compare_velocity_error", "velocity estimation error", "‖q̇ − q̇_o‖ [rad/s]")):
        a = figs[stem].axes[0]
        assert (a.get_title(), a.get_xlabel(), a.get_ylabel(), a.get_yscale()) == (f"{sc.name}: {title}", "t [s]",
                                                                                   ylabel, "log")
        assert np.array_equal(a.get_lines()[1].get_xdata(), r.t[sel]) and a.get_legend() is not None
    axes = figs["compare_torque"].axes
    assert [ln.get_label() for ln in axes[1].get_lines()] == ["full_state", "hybrid_observer"]
    assert np.array_equal(axes[1].get_lines()[1].get_xdata(), r.t[sel]) and axes[0].get_legend() is not None
    assert len(axes) == 3 and [a.get_ylabel() for a in axes] == ["τ1 [N·m]", "τ2 [N·m]", "τ3 [N·m]"]
    assert np.array_equal(axes[2].get_lines()[1].get_ydata(), r["tau"][sel, 2])
    assert axes[-1].get_xlabel() == "t [s]" and figs["compare_torque"]._suptitle.get_text() == (
        f"{sc.name}: applied joint torques")


def test_a_controllers_run_as_an_engine_task_from_its_mapping(tmp_path, monkeypatch):
    """On an engine worker the task carries the scenario as a mapping: the run is that scenario's (the same
    numbers as run here), its folder written where the task says (figures only when asked); a divergence
    keeps its partial run and (time, quantity, value, hint); a signal there gives the partial run back."""
    import forcectl.sim.experiment as experiment
    from forcectl.errors import DivergenceError, Interrupted
    from forcectl.studies.compare import _compare_task, _scenario_for

    sc = _scenario_for(load_scenario("a465-paper", ["timing.t_end=15.02"]), "full_state")
    here = experiment.run(scenario=sc, figures=False)
    task = {"name": "full_state", "scenario": sc.to_dict(), "out": str(tmp_path / "fs"), "figures": False}
    got = _compare_task(task)
    assert got["divergence"] is None and got["wall_s"] > 0
    assert np.array_equal(got["result"]["tau"], here["tau"]) and got["result"].meta["scenario"] == sc.name
    assert (tmp_path / "fs" / "timeseries.csv").is_file() and not list((tmp_path / "fs").glob("*.png"))
    _compare_task({**task, "out": str(tmp_path / "fig"), "figures": True})
    assert list((tmp_path / "fig").glob("*.png"))
    bad = _scenario_for(load_scenario("a465-paper-gains", ["timing.t_end=15.3"]), "hybrid_observer")
    with pytest.raises(DivergenceError) as ei:
        experiment.run(scenario=bad, figures=False)
    got = _compare_task({"name": "hybrid_observer", "scenario": bad.to_dict(), "out": None, "figures": False})
    e = ei.value
    assert got["divergence"] == (e.time, e.quantity, e.value, e.hint)
    assert np.array_equal(got["result"].t, e.result.t)

    def stopped(**kw):
        raise Interrupted(2, here)

    monkeypatch.setattr(experiment, "run", stopped)
    assert _compare_task({**task, "out": None})["result"] is here
    with pytest.raises(Interrupted):  # in this process the caller keeps it
        _compare_task(task, sc)


def test_the_plot_window_of_a_run_with_its_tolerance():
    """The samples inside the run's plot window, each end included to 1e-9 s; the whole run without one."""
    from forcectl.studies.compare import _window

    t = [0.1, 0.2, 0.3 - 5e-10, 0.4, 0.5 + 5e-10, 0.6]
    r = _result(t, {})
    r.meta["plot_window"] = [0.3, 0.5]
    assert _window(r).tolist() == [False, False, True, True, True, False]
    r.meta["plot_window"] = [0.3 + 2e-9, 0.5 - 2e-9]
    assert _window(r).tolist() == [False, False, False, True, False, False]
    assert _window(_result(t, {})).tolist() == [True] * 6
    assert _window(_result([], {})).tolist() == []


def test_compare_on_the_engine_rows_in_order_the_workers_and_its_progress(tmp_path, monkeypatch, capsys):
    """workers other than 1 hand the runs to the engine (here one that runs them in this process): as many
    workers as runs or cores, the scheduler passed on, the rows in the order asked whatever the order of
    completion, a diverged run its row with the time; a progress request shows the runs-done line; a
    signal reported by the engine raises Interrupted with the rows of the runs that finished."""
    from forcectl.errors import Interrupted
    from forcectl.studies import engine

    seen = []

    class Here(engine.Engine):
        def __init__(self, scheduler=None, workers=None):
            seen.append((scheduler, workers))
            super().__init__(None, 1)

        def as_completed(self, fn, tasks, keys=None):
            done = list(super().as_completed(fn, tasks, keys))
            yield from reversed(done)  # the last one first

    monkeypatch.setattr(engine, "Engine", Here)
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    sc = load_scenario("a465-paper-gains", ["timing.t_end=15.3"])
    names = ["hybrid_observer", "full_state"]
    cmp = compare(scenario=sc, controllers=names, workers=None, progress=lambda name, duration: None)
    assert seen == [(None, 2)] and cmp.controllers == names
    assert cmp.row("hybrid_observer")["diverged"] is True and 15.0 < cmp.row("hybrid_observer")["diverged_at"] < 15.3
    assert cmp.row("full_state")["diverged"] is False and set(cmp.wall_time) == set(names)
    assert "compare a465-paper-gains: 2/2 done (ok 1, diverged 1, failed 0)" in capsys.readouterr().err
    seen.clear()
    short = load_scenario("a465-paper", ["timing.t_end=15.02"])
    compare(scenario=short, controllers=["full_state"], workers=3, scheduler="tcp://s:1")
    assert seen == [("tcp://s:1", 3)] and capsys.readouterr().err == ""  # no progress asked: none shown

    class Stopped(Here):
        def as_completed(self, fn, tasks, keys=None):
            yield 0, fn(tasks[0]), None
            self.interrupted = 15

    monkeypatch.setattr(engine, "Engine", Stopped)
    with pytest.raises(Interrupted) as ei:
        compare(scenario=short, controllers=["full_state", "backward_difference"], workers=2, out=tmp_path / "s",
                figures=False)
    assert ei.value.signum == 15 and ei.value.result.controllers == ["full_state"]
