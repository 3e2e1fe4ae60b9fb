"""The scenario's robot section: paths relative to the scenario file, saved scenarios runnable anywhere,
the robot's default gains, start seed and posture."""
from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from forcectl import load_scenario, run
from forcectl.errors import ScenarioError
from forcectl.sim.experiment import build
from forcectl.scenario import Scenario, builtin_scenario_text


def _a465_copy(root: Path) -> None:
    """The built-in A465 as a user's own files: robots/a465.yaml naming urdf/a465.urdf relatively."""
    pkg = resources.files("forcectl") / "robots"
    (root / "robots").mkdir()
    (root / "urdf").mkdir()
    shutil.copyfile(str(pkg / "a465_3dof.urdf"), root / "urdf" / "a465.urdf")
    params = yaml.safe_load((pkg / "a465_3dof.yaml").read_text())
    params["urdf"] = "../urdf/a465.urdf"
    (root / "robots" / "a465.yaml").write_text(yaml.safe_dump(params))


def test_paths_resolve_against_the_scenario_file_and_saved_scenario_runs_elsewhere(tmp_path, monkeypatch):
    _a465_copy(tmp_path)
    data = yaml.safe_load(builtin_scenario_text("a465-paper"))
    data["robot"] = {"model": "../robots/a465.yaml"}
    data["timing"]["t_end"] = data["timing"]["t_start"] + 0.35
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "mine.yaml").write_text(yaml.safe_dump(data))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(str(tmp_path / "scenarios" / "mine.yaml"))
    assert Path(sc.robot.model) == (tmp_path / "robots" / "a465.yaml").resolve()
    res = run(scenario=sc, out=elsewhere / "out", figures=False)
    saved = (elsewhere / "out" / "scenario.yaml").read_text()
    assert str((tmp_path / "robots" / "a465.yaml").resolve()) in saved
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.chdir(other)
    again = run(scenario=load_scenario(str(elsewhere / "out" / "scenario.yaml")), figures=False)
    assert np.array_equal(again.to_pandas()["lambda"].to_numpy(), res.to_pandas()["lambda"].to_numpy())
    # a relative path that does not exist next to the scenario: a clear error naming the key
    data["robot"] = {"model": "no_such_robot.yaml"}
    (tmp_path / "scenarios" / "bad.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match=r"robot\.model.*no_such_robot\.yaml"):
        build(load_scenario(str(tmp_path / "scenarios" / "bad.yaml")))


def _ur5_data(**robot) -> dict:
    return {"name": "ur5-table", "robot": {"model": "ur5", **robot},
            "surface": {"type": "plane", "normal": [0, 0, 1], "point": [0, 0, 0.309]},
            "reference": {"t_i": 0.0, "t_f": 1.0, "force": {"type": "constant", "value": 10.0},
                          "path": {"type": "circle", "center": [0.40, 0.11, 0.309], "radius": 0.05,
                                   "u": [1, 0, 0], "v": [0, 1, 0]}},
            "timing": {"T": 0.007, "t_start": 0.0, "t_end": 1.0}}


def test_robot_default_gains_fill_only_what_the_scenario_leaves_unset():
    sc = Scenario.from_dict(_ur5_data())
    assert (sc.controller.K_R, sc.controller.k_d, sc.controller.Lambda) == (10.0, 150.0, 20.0)
    d = _ur5_data()
    d["controller"] = {"k_d": 99.0}
    sc = Scenario.from_dict(d)
    assert sc.controller.k_d == 99.0 and sc.controller.K_R == 10.0
    assert "K_R: 10.0" in sc.to_yaml()  # the saved scenario says what ran
    a = load_scenario("a465-paper")
    assert (a.controller.K_R, a.controller.k_d) == (20.0, 60.0)  # the A465 has no gains entry: unchanged


def test_seed_posture_and_their_errors():
    d = _ur5_data(seed=[0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0])
    exp = build(Scenario.from_dict(d))
    q0 = exp.reference.joint(0.0)[0]
    assert np.linalg.norm(exp.controller_robot.contact_point(q0) - [0.40, 0.16, 0.309]) < 1e-10
    with pytest.raises(ScenarioError, match=r"robot\.seed: 3 joint values given, the robot has 6"):
        build(Scenario.from_dict(_ur5_data(seed=[0.0, 0.0, 0.0])))
    with pytest.raises(ScenarioError, match=r"robot\.posture"):
        build(Scenario.from_dict(_ur5_data(posture=[0.0])))
    d = _ur5_data()
    d["robot"]["tool"] = {"translation": [0, 0, 0.15]}
    exp = build(Scenario.from_dict(d))
    assert exp.controller_robot.tool["translation"] == [0, 0, 0.15]


def test_panda_with_locked_fingers_and_the_ur5_tool_on_mujoco(rng):
    """MuJoCo's model of the locked Panda (fingers removed from MuJoCo too) and of the UR5 with its tool
    agrees with Pinocchio's: contact point and mass matrix at poses other than the start."""
    mujoco = pytest.importorskip("mujoco")
    from conftest import random_config

    for name, z in (("panda", 0.487), ("ur5", 0.309)):
        d = _ur5_data()
        d["robot"] = {"model": name}
        d["surface"]["point"] = [0, 0, z]
        d["reference"]["path"]["center"] = [0.40, 0.0 if name == "panda" else 0.11, z]
        d["plant"] = {"type": "mujoco"}
        exp = build(Scenario.from_dict(d))
        plant, robot = exp.plant, exp.plant_robot
        assert plant.model.nq == robot.n
        for _ in range(3):
            q = random_config(robot, rng)
            plant.data.qpos[plant._adr] = q
            mujoco.mj_forward(plant.model, plant.data)
            assert np.allclose(plant.data.geom_xpos[plant._tip], robot.contact_point(q), atol=1e-12)
            assert np.allclose(plant.mass_matrix(), robot.inertia(q), atol=1e-10)
