"""6- and 7-joint arms for the tests: the UR5 and the Panda of ``example-robot-data`` (URDFs as shipped;
the Panda's two finger joints removed), each with a parameter file written here.

Armature and viscous friction are assumptions of these tests (the URDFs carry none): reflected
motor inertias of the order of harmonic-drive arms of this size.
"""
from __future__ import annotations

import importlib.metadata
import re
from pathlib import Path

import pytest


def erd_root() -> Path:
    """The robots folder of the installed ``example-robot-data`` package (skips the test when missing)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not root.is_dir():
        pytest.skip("example-robot-data has no robots folder")
    return root


def ur5_params(folder: Path) -> Path:
    urdf = erd_root() / "ur_description/urdf/ur5_robot.urdf"
    p = folder / "ur5.yaml"
    p.write_text(f"urdf: {urdf}\ncontact_frame: tool0\n"
                 "armature: [0.4, 0.4, 0.2, 0.05, 0.05, 0.05]\ndamping: [2.0, 2.0, 2.0, 0.5, 0.5, 0.5]\n"
                 "branches:\n  down: {seed: [0.0, -1.2, 1.6, -1.97, -1.57, 0.0]}\ndefault_branch: down\n")
    return p


def panda_params(folder: Path) -> Path:
    text = (erd_root() / "panda_description/urdf/panda.urdf").read_text()
    # drop the two prismatic finger joints and their links (a 7-joint arm with the hand fixed)
    text = re.sub(r'<joint name="panda_finger_joint[12]".*?</joint>', "", text, flags=re.S)
    text = re.sub(r'<link name="panda_(left|right)finger">.*?</link>', "", text, flags=re.S)
    urdf = folder / "panda7.urdf"
    urdf.write_text(text)
    p = folder / "panda.yaml"
    p.write_text("urdf: panda7.urdf\ncontact_frame: panda_hand_tcp\n"
                 "armature: [0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1]\ndamping: [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]\n"
                 "branches:\n  ready: {seed: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785]}\ndefault_branch: ready\n")
    return p
