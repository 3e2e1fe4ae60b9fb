"""The gallery of built-in scenarios, each run SHORT (a few simulated seconds) with error bounds.

The bounds are a few times what the short runs measure (exact model, rigid contact), far below
what a wrong surface term, a path off the surface or a mis-sized force would give (mm, N). The
README's numbers come from the full-length runs.
"""
from __future__ import annotations

import pytest

from forcectl.errors import ScenarioError
from forcectl.sim.experiment import build, run
from forcectl.scenario import builtin_scenarios, load_scenario

#: scenario → (seconds simulated, bound on RMS ‖x − x_d‖ (m), bound on RMS Δλ (N)) after a 1 s transient;
#: the bounds are about 4× the measured values (comments)
GALLERY = {
    "a465-raster": (3.0, 2e-5, 2e-3),   # measured 4.7e-6 m, 3.6e-4 N
    "a465-groove": (3.0, 2e-5, 1e-2),   # 5.4e-6 m, 1.9e-3 N
    "a465-pipe": (3.0, 2e-6, 2e-3),     # 1.1e-7 m, 3.6e-4 N (the arc has barely started)
    "a465-bowl": (3.0, 3e-5, 2e-3),     # 7.8e-6 m, 4.4e-4 N
    "ur5-table-raster": (3.0, 4e-5, 2e-3),  # 1.0e-5 m, 4.1e-4 N
    "panda-ball": (3.0, 5e-4, 1e-3),    # 1.4e-4 m (the z(0) transient at K_R = 10), 2.6e-4 N
}
#: what runs on MuJoCo, 2 s (its stiff wall; measured within 20 % of the rigid plant's errors)
MUJOCO = {"a465-raster": (2e-5, 2e-3), "a465-groove": (2e-5, 1e-2), "a465-pipe": (2e-6, 2e-3),
          "ur5-table-raster": (4e-5, 2e-3)}


def _short(name: str, seconds: float, *extra: str):
    sc = load_scenario(name)
    t0 = sc.timing.t_start
    return load_scenario(name, [f"timing.t_end={t0 + seconds}", "metrics.transient=1.0", *extra])


def test_gallery_is_built_in():
    assert set(GALLERY) <= set(builtin_scenarios())


@pytest.mark.parametrize("name", sorted(GALLERY))
def test_gallery_scenario_converges(name):
    seconds, tol_x, tol_f = GALLERY[name]
    res = run(scenario=_short(name, seconds), figures=False)
    m = res.metrics
    assert m["status"] == "ok"
    assert m["rms_cartesian_error"] < tol_x, m["rms_cartesian_error"]
    assert m["rms_delta_lambda"] < tol_f, m["rms_delta_lambda"]
    assert m["max_abs_phi"] < 1e-9
    assert res.meta["path_on_surface"]["max_abs_phi"] < 1e-12  # the reference lies on the surface


@pytest.mark.parametrize("name", sorted(MUJOCO))
def test_gallery_on_mujoco(name):
    pytest.importorskip("mujoco")
    tol_x, tol_f = MUJOCO[name]
    res = run(scenario=_short(name, 2.0, "plant={type: mujoco}"), figures=False)
    m = res.metrics
    assert m["status"] == "ok"
    assert m["rms_cartesian_error"] < tol_x, m["rms_cartesian_error"]
    assert m["rms_delta_lambda"] < tol_f, m["rms_delta_lambda"]


def test_bowl_is_refused_by_mujoco_naming_why():
    pytest.importorskip("mujoco")
    with pytest.raises(ScenarioError, match=r"plant: the MuJoCo plant cannot represent a sphere with the robot "
                                            r"inside \(a bowl\)"):
        build(_short("a465-bowl", 1.0, "plant={type: mujoco}"))
