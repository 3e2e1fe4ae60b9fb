"""Shared fixtures: the built-in A465, a 2-DOF planar arm written here, and their constraints."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.model.robot import RobotModel, load_robot
from forcectl.task.surfaces import Constraint, Plane

PLANAR_URDF = """<?xml version="1.0"?>
<robot name="planar2">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="100" velocity="5"/>
  </joint>
  <link name="l1">
    <inertial><origin xyz="0 0 0.2"/><mass value="2.0"/>
      <inertia ixx="0.03" iyy="0.03" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2.8" upper="2.8" effort="100" velocity="5"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="0 0 0.15"/><mass value="1.0"/>
      <inertia ixx="0.008" iyy="0.008" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="l2"/><child link="tip"/><origin xyz="0 0 0.3"/>
  </joint>
  <link name="tip"/>
</robot>
"""


@pytest.fixture(scope="session")
def planar_urdf(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("planar") / "planar2.urdf"
    p.write_text(PLANAR_URDF)
    return str(p)


def make_planar(path: str) -> RobotModel:
    return RobotModel.from_urdf(
        path, "tip", armature=[0.05, 0.05], damping=[1.0, 1.0],
        branches={"elbow_up": {"seed": [0.3, 1.2], "joint": "j2", "sign": 1}}, default_branch="elbow_up",
    )


@pytest.fixture
def planar(planar_urdf) -> RobotModel:
    return make_planar(planar_urdf)


@pytest.fixture
def a465() -> RobotModel:
    return load_robot("a465_3dof")


@pytest.fixture
def paper_plane() -> Plane:
    return Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0])


@pytest.fixture
def a465_constraint(a465, paper_plane) -> Constraint:
    return Constraint(a465, paper_plane)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_config(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    return lo + (hi - lo) * rng.random(robot.n)


@pytest.fixture(autouse=True)
def _code_allowed(monkeypatch):
    """The plug-in tests load their own surface classes: scenarios may run Python code here (the tests of
    the refusal take it back with ``monkeypatch.delenv("FORCECTL_ALLOW_CODE")``)."""
    monkeypatch.setenv("FORCECTL_ALLOW_CODE", "1")
