"""Scenario validation (errors name the key path) and the command line."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from forcectl.cli.main import main
from forcectl.errors import ScenarioError, UnreachableError
from forcectl.sim.experiment import build
from forcectl.scenario import Scenario, builtin_scenario_text, builtin_scenarios, load_scenario


def _paper() -> dict:
    return yaml.safe_load(builtin_scenario_text("a465-paper"))


def test_builtins_load_and_round_trip():
    assert {"a465-paper", "a465-paper-gains"} <= set(builtin_scenarios())
    sc = load_scenario("a465-paper")
    assert sc.timing.T == 0.007 and sc.reference.t_i == 15.0 and sc.reference.t_f == 55.0
    assert sc.controller.Lambda == 20.0 and sc.controller.k_f == 10.0 and sc.controller.xi == 0.001
    assert Scenario.from_yaml(sc.to_yaml()) == sc
    pg = load_scenario("a465-paper-gains")
    assert pg.controller.K_R == 70.0 and pg.controller.k_d == 8.0


def test_unknown_key_is_named():
    d = _paper()
    d["controller"]["K_r"] = 5.0
    with pytest.raises(ScenarioError, match=r"controller\.K_r: unknown key"):
        Scenario.from_dict(d)


def test_negative_gain_is_named():
    d = _paper()
    d["controller"]["K_R"] = [20.0, -1.0, 20.0]
    with pytest.raises(ScenarioError, match=r"controller\.K_R: .*must be > 0"):
        Scenario.from_dict(d)
    d = _paper()
    d["controller"]["k_d"] = 0
    with pytest.raises(ScenarioError, match=r"controller\.k_d"):
        Scenario.from_dict(d)


def test_sample_time_not_multiple_of_plant_step():
    with pytest.raises(ScenarioError, match=r"timing\.T = 0\.0075 s is not a whole multiple of plant\.h = 0\.001 s"):
        load_scenario("a465-paper", ["timing.T=0.0075"])


def test_bad_values_and_types_are_named():
    with pytest.raises(ScenarioError, match=r"timing\.t_end"):
        load_scenario("a465-paper", ["timing.t_end=10"])
    with pytest.raises(ScenarioError, match=r"surface\.normal"):
        load_scenario("a465-paper", ["surface.normal=[0, 0]"])
    with pytest.raises(ScenarioError, match=r"plant\.h"):
        load_scenario("a465-paper", ["plant.h=-0.001"])
    with pytest.raises(ScenarioError, match="no scenario file"):
        load_scenario("does-not-exist.yaml")


def test_unreachable_circle_names_time_and_point():
    sc = load_scenario("a465-paper", ["reference.path.radius=0.5"])
    with pytest.raises(UnreachableError) as exc:
        build(sc)
    e = exc.value
    assert e.time is not None and 15.0 <= e.time <= 55.0
    assert "t = " in str(e) and "m" in str(e)
    assert np.isclose(np.linalg.norm(e.point - np.array([0.626, 0.0, 0.535])), 0.5)


def test_cli_scenario_list_and_show(capsys, tmp_path):
    assert main(["scenario", "list"]) == 0
    out = capsys.readouterr().out
    assert "a465-paper" in out and "a465-paper-gains" in out
    assert main(["scenario", "show", "a465-paper"]) == 0
    text = capsys.readouterr().out
    f = tmp_path / "mine.yaml"
    f.write_text(text.replace("t_end: 55.0", "t_end: 15.5"))
    assert main(["run", str(f), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "RMS z [rad]" in out
    assert (tmp_path / "run" / "fig2.png").is_file()
    assert yaml.safe_load((tmp_path / "run" / "scenario.yaml").read_text())["timing"]["t_end"] == 15.5


def test_cli_bad_input_exit_code(capsys, tmp_path):
    f = tmp_path / "bad.yaml"
    d = _paper()
    d["plant"]["stiffnes"] = 1.0
    f.write_text(yaml.safe_dump(d))
    assert main(["run", str(f), "--quiet"]) == 2
    assert "plant.stiffnes: unknown key" in capsys.readouterr().err


def test_cli_paper_gains_exit_nonzero_and_keeps_results(capsys, tmp_path):
    assert main(["run", "a465-paper-gains", "--out", str(tmp_path), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "diverged at t = 15." in err and "failed r_dynamics" in err and "partial results" in err
    assert (tmp_path / "timeseries.csv").is_file() and (tmp_path / "fig2.png").is_file()


def test_progress_bar_silent_when_not_a_terminal(capsys, tmp_path):
    assert main(["run", "a465-paper", "--set", "timing.t_end=15.2", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "simulating [" not in err


def test_error_paths_keep_keys_named_like_union_tags():
    """`point` is both a path type and a key of the plane: the key must stay in the message."""
    with pytest.raises(ScenarioError, match=r"surface\.point: "):
        load_scenario("a465-paper", ["surface.point=[1, 2]"])
    with pytest.raises(ScenarioError, match=r"reference\.path\.radius: "):
        load_scenario("a465-paper", ["reference.path.radius=-1"])
