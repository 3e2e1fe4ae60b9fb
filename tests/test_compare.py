"""`forcectl compare`: every controller on one scenario, one table."""
from __future__ import annotations

import csv
import math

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
