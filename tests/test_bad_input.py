"""Bad input to the commands added since the first round (issue 23): each a clear message naming the cause,
the documented exit status (forcectl.errors.EXIT_STATUS_TABLE), and nothing lost or mixed."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from forcectl.cli.main import main
from forcectl.errors import ModelError, ScenarioError, StudyError
from forcectl.scenario import load_scenario
from forcectl.util import outdir

SHORT = ["--set", "timing.t_end=15.035"]
TINY_STUDY = {"name": "tiny", "base": "a465-paper", "set": ["timing.t_end=15.035"],
              "axes": {"controller.k_d": {"values": [40.0, 60.0]}}}
ENV = {**os.environ, "PYTHONWARNINGS": "ignore"}


def _study(tmp_path, fname="tiny.yaml", **changes) -> Path:
    doc = {**TINY_STUDY, **changes}
    p = tmp_path / fname
    p.write_text(yaml.safe_dump(doc))
    return p


def _sweep(path, *extra) -> int:
    return main(["sweep", str(path), "--workers", "1", "-q", "--no-figures", *extra])


# ------------------------------------------------------------------ sweep folders: checked, locked, not mixed
def test_sweep_refuses_a_run_folder_and_a_changed_study(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "a465-paper", *SHORT, "--out", str(run), "-q", "--no-figures"]) == 0
    before = sorted(p.name for p in run.iterdir())
    st = _study(tmp_path)
    assert _sweep(st, "--out", str(run)) == 3
    assert "holds another forcectl run (written by forcectl run)" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == before  # nothing mixed into the run folder
    out = tmp_path / "study"
    assert _sweep(st, "--out", str(out)) == 0
    parts = sorted(p.name for p in (out / "parts").iterdir())
    assert len(parts) == 2
    assert _sweep(st, "--out", str(out)) == 0  # the same study again: resumes, keeps its parts
    assert "0 computed now, 2 kept from before" in capsys.readouterr().out
    changed = _study(tmp_path, axes={"controller.k_d": {"values": [40.0, 90.0]}})
    assert _sweep(changed, "--out", str(out)) == 3
    err = capsys.readouterr().err
    assert "an earlier forcectl sweep with other input: a changed study" in err and "--overwrite" in err
    assert sorted(p.name for p in (out / "parts").iterdir()) == parts  # nothing replaced
    assert yaml.safe_load((out / "study.yaml").read_text())["axes"]["controller.k_d"]["values"] == [40.0, 60.0]
    assert _sweep(changed, "--out", str(out), "--overwrite") == 0  # afresh: no stale part of the old study
    keys = set(__import__("pandas").read_parquet(out / "runs.parquet")["key"])
    assert {p.stem for p in (out / "parts").iterdir()} == keys and len(keys) == 2 and keys != {p[:-8] for p in parts}


def test_sweep_default_folder_and_set_variant(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    st = _study(tmp_path)
    assert _sweep(st) == 0 and (tmp_path / "runs" / "tiny" / "runs.parquet").is_file()
    assert _sweep(st, "--set", "seed=3") == 0  # a --set variant gets its own folder (runs/<name>-set-<hash>)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir())[1].startswith("tiny-set-")


def test_sweep_folder_locked_against_a_second_sweep(tmp_path):
    st = _study(tmp_path)
    out = tmp_path / "locked"
    outdir.prepare(out, key="holder", command="forcectl sweep", resume=True)  # another sweep holds it
    try:
        p = subprocess.run([sys.executable, "-m", "forcectl", "sweep", str(st), "--out", str(out), "--workers", "1",
                            "-q", "--no-figures"], capture_output=True, text=True, env=ENV, timeout=300)
        assert p.returncode == 3, p.stderr
        assert "in use by another forcectl process" in p.stderr
        assert sorted(x.name for x in out.iterdir()) == [".forcectl-run.json"]
    finally:
        outdir.release(out)


@pytest.mark.parametrize("changes, words", [
    ({"name": ""}, "name: must not be empty"),
    ({"name": "../x"}, "not a valid name"),
    ({"samples": 1e8, "axes": {"controller.k_d": {"uniform": [30.0, 90.0]}}}, "1e+08 runs"),
    ({"axes": {"controller.k_d": {"linspace": [1.0, 2.0, 1e9]}}}, "num = 1e+09 values"),
    ({"axes": {"controller.k_d": {"linspace": [1.0, 2.0, float("inf")]}}}, "three finite numbers"),
    ({"axes": {"controller.k_d": {"range": [1.0, 2.0, 1e-300]}}}, "range: 1e+300 values"),
    ({"samples": 1000, "axes": {"controller.k_d": {"range": [1.0, 2.0, 0.001]}}},
     "controller.k_d: 1,000 values x samples: 1,000"),
])
def test_bad_studies_are_refused_at_once(tmp_path, capsys, changes, words):
    st = _study(tmp_path, **changes)
    t0 = time.perf_counter()
    assert _sweep(st, "--out", str(tmp_path / "o")) == 2
    assert time.perf_counter() - t0 < 30  # refused before any run is generated: no hang, no MemoryError
    err = capsys.readouterr().err
    assert err.startswith("error: invalid study") and words in err, err
    assert not (tmp_path / "o").exists()  # refused before the folder was touched


def test_binary_and_duplicated_study_files(tmp_path, capsys):
    b = tmp_path / "bin.yaml"
    b.write_bytes(bytes(range(256)) * 3)
    assert _sweep(b) == 2
    assert "not a study file (binary content)" in capsys.readouterr().err
    d = tmp_path / "dup.yaml"
    d.write_text("name: a\nname: b\nbase: a465-paper\naxes: {controller.k_d: {values: [1.0]}}\n")
    with pytest.raises(StudyError, match="key 'name' given twice: on line 1 and on line 2"):
        __import__("forcectl.studies.study", fromlist=["load_study"]).load_study(str(d))


def test_large_study_prints_its_estimate_first(tmp_path, capsys):
    from forcectl.studies.study import LARGE_RUNS, load_study, study_size

    st = load_study(str(_study(tmp_path)))
    size = study_size(st.spec.model_copy(update={"samples": 600}), st.base)
    assert size.runs == 1200 > LARGE_RUNS and size.samples_per_run == 6
    line = size.describe(workers=2)
    assert "1,200 runs of 6 samples" in line and "on 2 workers" in line and "MB of memory" in line
    seen = []
    load_study(str(_study(tmp_path)), announce=seen.append)
    assert seen and seen[0].runs == 2  # called before the runs are generated


@pytest.mark.parametrize("argv", [
    ["sweep", "a465-robustness", "--workers", "-2"],
    ["sweep", "a465-robustness", "--workers", "0"],
    ["compare", "a465-paper", "--workers", "-1"],
])
def test_workers_below_one_are_usage_errors(argv, capsys):
    assert main(argv) == 2
    assert "must be >= 1" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["sweep", "TINY", "--scheduler", "garbage"],
    ["compare", "a465-paper", *SHORT, "--controllers", "full_state", "--scheduler", "garbage"],
    ["gains", "map", "a465-paper", "--grid", "K_R=10", "--grid", "k_d=10", "--scheduler", "garbage"],
    ["gains", "map", "a465-paper", "--grid", "K_R=10", "--grid", "k_d=10", "--scheduler", "nowhere.json"],
])
def test_scheduler_garbage_is_bad_input(tmp_path, capsys, argv):
    argv = [str(_study(tmp_path)) if a == "TINY" else a for a in argv] + ["--out", str(tmp_path / "o"), "-q"][:2]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --scheduler") and "internal error" not in err, err
    assert "scheduler address" in err or "no such scheduler file" in err


# ------------------------------------------------------------------ serve / deploy: ports and addresses
@pytest.mark.parametrize("argv, words", [
    (["serve", "a465-paper", "--port", "70000"], "--port: must be a UDP port in 0..65535"),
    (["serve", "a465-paper", "--port", "-1"], "--port: must be a UDP port in 0..65535"),
    (["serve", "a465-paper", "--host", "1.2.3.4:5"], "--host: must be a host name or an IP address"),
    (["deploy", "a465-paper", "--robot", "udp://127.0.0.1:70000"], "the port of 'udp://127.0.0.1:70000' is missing or out of range"),
    (["deploy", "a465-paper", "--robot", "udp://127.0.0.1:0"], "out of range"),
    (["deploy", "a465-paper", "--robot", "udp://[::1]:99999"], "out of range"),
    (["deploy", "a465-paper", "--robot", "udp://127.0.0.1"], "missing or out of range"),
    (["deploy", "a465-paper", "--robot", "tcp://host:5"], "expected udp://HOST:PORT"),
])
def test_ports_and_addresses_are_usage_errors(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and "internal error" not in err, err


# ------------------------------------------------------------------ a scenario that names Python code
EVIL = {"name": "evil", "surface": {"type": "custom", "class": "subprocess:Popen",
                                    "params": {"args": ["touch", "PWNED"]}},
        "reference": {"t_i": 0.0, "t_f": 1.0, "path": {"type": "point", "point": [0.6, 0.0, 0.5]},
                      "force": {"type": "constant", "value": 10.0}},
        "timing": {"t_start": 0.0, "t_end": 1.0}}


def test_code_runs_only_when_allowed(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("FORCECTL_ALLOW_CODE")
    monkeypatch.chdir(tmp_path)
    f = tmp_path / "evil.yaml"
    f.write_text(yaml.safe_dump(EVIL))
    plug = tmp_path / "side_effect.py"
    plug.write_text("open('IMPORTED', 'w').close()\nclass S:\n    flat = True\n"
                    "    def value(self, x):\n        return [x[0] - 0.6]\n"
                    "    def gradient(self, x):\n        return [[1.0, 0.0, 0.0]]\n")
    g = tmp_path / "plug.yaml"
    g.write_text(yaml.safe_dump({**EVIL, "surface": {"type": "custom", "class": "side_effect.py:S"}}))
    for spec in (f, g):
        for argv in (["gains", "check", str(spec)], ["run", str(spec), "--out", str(tmp_path / "o"), "-q"]):
            assert main(argv) == 2
            err = capsys.readouterr().err
            assert "surface.class" in err and "this scenario runs Python code" in err and "--allow-code" in err, err
    assert not (tmp_path / "PWNED").exists() and not (tmp_path / "IMPORTED").exists()
    # allowed: the module is imported, but Popen is not a surface class and is never called
    assert main(["gains", "check", str(f), "--allow-code"]) == 2
    assert "the surface class needs a method value(x)" in capsys.readouterr().err
    assert not (tmp_path / "PWNED").exists()
    from forcectl.task.surfaces import allow_code, code_allowed, load_plugin

    assert not code_allowed()
    allow_code()
    try:
        assert code_allowed() and load_plugin("side_effect.py:S", tmp_path).__name__ == "S"
        assert (tmp_path / "IMPORTED").exists()
    finally:
        allow_code(False)
    assert not code_allowed()


# ------------------------------------------------------------------ scenarios: misleading values refused
@pytest.mark.parametrize("overrides, key, words", [
    (["reference.force.mean=-5"], "reference.force.mean", "lambda_d reaches -35 N"),
    (["reference.force={type: constant, value: -1.0}"], "reference.force.value", "pulling force"),
    (["timing.t_end=15.001"], "timing.t_end", "shorter than one sample of timing.T = 0.007 s"),
    (["reference.path.u=[0, 1, 0]", "reference.path.v=[0, 2, 0]"], "reference.path.v", "are parallel"),
    (["reference.path.u=[0, 0, 0]"], "reference.path.u", "non-zero vector"),
])
def test_misleading_scenarios_are_refused(overrides, key, words):
    with pytest.raises(ScenarioError) as ei:
        load_scenario("a465-paper", overrides)
    assert any(k == key and words in m for k, m in ei.value.problems), ei.value.problems


def test_pulling_force_is_allowed_on_a_unilateral_plant():
    sc = load_scenario("a465-paper", ["plant.type=compliant", "reference.force.mean=-5"])
    assert sc.plant.type == "compliant"


def test_set_type_drops_the_old_types_keys():
    sc = load_scenario("a465-paper", ["plant.type=compliant"])
    assert sc.plant.type == "compliant" and sc.plant.h == 0.001  # the shared step kept, baumgarte dropped
    sc = load_scenario("a465-paper", ["controller.type=impedance"])
    assert sc.controller.type == "impedance"
    sc = load_scenario("a465-paper", ["controller.type=impedance", "controller.type=hybrid_observer"])
    assert sc.controller.k_d == load_scenario("a465-paper").controller.k_d or sc.controller.k_d > 0
    with pytest.raises(ScenarioError, match="plant.baumgarte: unknown key"):  # a key set after the switch still counts
        load_scenario("a465-paper", ["plant.type=compliant", "plant.baumgarte=3"])


def test_study_axis_over_a_type_drops_the_old_keys(tmp_path):
    from forcectl.studies.study import load_study

    st = load_study(str(_study(tmp_path, axes={"plant.type": {"values": ["rigid", "compliant"]}})))
    assert [r.scenario["plant"]["type"] for r in st.runs] == ["rigid", "compliant"]
    assert "baumgarte" not in st.runs[1].scenario["plant"]


def test_negative_mass_and_inertia_in_a_urdf(tmp_path, planar_urdf):
    from forcectl.model.robot import RobotModel

    text = Path(planar_urdf).read_text()
    for bad, words in ((text.replace('<mass value="2.0"/>', '<mass value="-2.0"/>'), "has mass -2 kg"),
                       (text.replace('ixx="0.03"', 'ixx="-0.03"'), "negative principal moment")):
        p = tmp_path / "bad.urdf"
        p.write_text(bad)
        with pytest.raises(ModelError, match=words) as ei:
            RobotModel.from_urdf(p, "tip")
        assert "joint 'j1'" in str(ei.value)


def test_reproduce_with_set_is_not_the_exact_model(tmp_path, capsys):
    assert main(["reproduce", *SHORT, "--out", str(tmp_path / "r"), "-q", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "exact model" not in out
    assert "simulated with --set timing.t_end=15.035 (not the paper's exact setting)" in out


# ------------------------------------------------------------------ report: damaged folders
@pytest.mark.parametrize("damage, words", [
    (lambda d: (d / "metrics.json").write_text("[1, 2]"), "metrics.json: damaged"),
    (lambda d: (d / "metrics.json").write_bytes(b"\xff\xfe\x00bin"), "metrics.json: unreadable"),
    (lambda d: (d / "scenario.yaml").write_bytes(b"\x99\x01garbage"), "scenario.yaml: not a run folder's scenario.yaml"),
    (lambda d: (d / "scenario.yaml").write_text("name: x\n"), "scenario.yaml: damaged"),
])
def test_damaged_run_folders(tmp_path, capsys, damage, words):
    d = tmp_path / "r"
    assert main(["run", "a465-paper", *SHORT, "--out", str(d), "-q", "--no-figures"]) == 0
    damage(d)
    assert main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert words in err and "internal error" not in err, err


def test_damaged_study_and_compare_folders(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "s"
    assert _sweep(_study(tmp_path), "--out", str(out)) == 0
    pd.DataFrame({"x": [1]}).to_parquet(out / "runs.parquet")
    assert main(["report", str(out)]) == 2
    assert "runs.parquet: damaged" in capsys.readouterr().err
    c = tmp_path / "c"
    c.mkdir()
    (c / "compare.csv").write_bytes(b"\xff\xfe\x00\x01")
    assert main(["report", str(c)]) == 2
    assert "compare.csv: damaged" in capsys.readouterr().err


# ------------------------------------------------------------------ a failed or killed attempt reuses its folder
def test_unfinished_attempt_of_the_same_command_is_reused(tmp_path, capsys):
    out = tmp_path / "o"
    # a refused attempt: the folder prepared, then the scenario refused (the path unreachable)
    assert main(["run", "a465-paper", *SHORT, "--set", "reference.path.radius=5.0", "--out", str(out), "-q"]) == 2
    assert json.loads((out / outdir.MARKER).read_text())["state"] == "running"
    capsys.readouterr()
    assert main(["run", "a465-paper", *SHORT, "--out", str(out), "-q", "--no-figures"]) == 0  # corrected: reused
    assert json.loads((out / outdir.MARKER).read_text())["state"] == "done"
    # a finished run is protected from another command's input
    assert main(["run", "a465-paper", "--set", "timing.t_end=15.042", "--out", str(out), "-q"]) == 3
    assert "holds another forcectl run" in capsys.readouterr().err
    # a killed attempt (marker running, lock free) of another kind of command is not reused
    outdir.prepare(tmp_path / "k", key="x", command="forcectl compare")
    outdir.release(tmp_path / "k")
    assert main(["run", "a465-paper", *SHORT, "--out", str(tmp_path / "k"), "-q"]) == 3


def test_killed_run_is_reused_by_the_corrected_command(tmp_path):
    out = tmp_path / "killed"
    p = subprocess.Popen([sys.executable, "-m", "forcectl", "run", "a465-paper", "--set", "timing.t_end=200",
                          "--out", str(out), "-q", "--no-figures"], env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (out / outdir.MARKER).is_file():
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        p.kill()
        p.wait(30)
    assert json.loads((out / outdir.MARKER).read_text())["state"] == "running"
    assert main(["run", "a465-paper", *SHORT, "--out", str(out), "-q", "--no-figures"]) == 0


# ------------------------------------------------------------------ signals (real processes)
def test_sigint_during_the_imports_is_one_line(tmp_path):
    for delay in (0.3, 0.8):
        p = subprocess.Popen([sys.executable, "-m", "forcectl", "run", "a465-paper", "--out", str(tmp_path / "o"),
                              "-q"], env=ENV, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        if p.returncode == 130 and "before the command started" in err:
            assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
            assert not (tmp_path / "o").exists()
            return
    pytest.fail(f"no SIGINT landed in the imports: {p.returncode} {err}")


def test_sigint_to_compares_main_process(tmp_path):
    out = tmp_path / "c"
    p = subprocess.Popen([sys.executable, "-m", "forcectl", "compare", "a465-paper", "--set", "timing.t_end=60",
                          "--controllers", "hybrid_observer,full_state", "--workers", "2", "--out", str(out), "-q",
                          "--no-figures"], env=ENV, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (out / "full_state" / outdir.MARKER).is_file():
        time.sleep(0.2)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)  # the main process only: it tells the workers
    _, err = p.communicate(timeout=240)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "CommClosedError" not in err, err
    if (out / "compare.csv").is_file():
        assert "compare.csv and the figures" in err
        assert all(r.split(",")[-1] for r in (out / "compare.csv").read_text().splitlines()[1:])
    else:
        assert "no compare.csv written" in err and "compare.csv and the figures" not in err, err


# ------------------------------------------------------------------ memory flat in the number of samples
def test_chunked_path_check_equals_the_whole(a465):
    from forcectl.task.reference import check_path_on_surface, make_path
    from forcectl.task.surfaces import Sphere
    from forcectl.task.workpiece import Workpiece, verify_path_chunks

    surface = Sphere([0.6, 0.0, 0.3], 0.2)
    path = make_path({"type": "circle", "center": [0.6, 0.0, 0.5], "radius": 0.05, "u": [0, 1, 0],
                      "v": [0, 0, 1], "turns": 1.0}, 0.0, 1.0)
    times = 0.013 * np.arange(200)
    whole = check_path_on_surface(path, surface, times)
    work = Workpiece(surface=surface, path=path, force=None)
    sc = load_scenario("a465-paper", ["reference.path_tolerance=1.0"])
    for size in (1, 7, 64, 200):
        got = verify_path_chunks(work, sc, ((times[a:a + size], None) for a in range(0, 200, size)))
        assert (got.max_abs_phi, got.time, got.constraint, got.samples) == (
            whole.max_abs_phi, whole.time, whole.constraint, whole.samples)
        assert np.array_equal(got.point, whole.point)


def test_time_pieces_are_the_sample_times():
    from forcectl.sim.experiment import _first_at_or_after, _time_chunks, sample_count, sample_times

    for t0, t1, T, ti in ((15.0, 55.0, 0.007, 25.0), (0.0, 1.0, 0.001, 0.3), (0.1, 0.4, 0.1, 0.3)):
        full = sample_times(t0, t1, T)
        N = sample_count(t0, t1, T)
        assert N == len(full)
        assert np.array_equal(np.concatenate(list(_time_chunks(t0, T, 0, N, 1000))), full)
        k = _first_at_or_after(t0, T, N, ti - 1e-12)
        assert k == int(np.argmax(full >= ti - 1e-12)) and np.array_equal(full[k:], full[full >= ti - 1e-12])


def test_reference_cache_key_does_not_copy_the_times(a465):
    import tracemalloc

    from forcectl.task import refcache
    from forcectl.task.reference import JointReference, make_path

    path = make_path({"type": "point", "point": [0.626, 0.0, 0.535]}, 0.0, 1.0)
    ref = JointReference(a465, path)
    times = 0.007 * np.arange(2_000_000)  # 16 MB
    tracemalloc.start()
    key = refcache.fingerprint(ref, times)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert key is not None and peak < 2e6, peak
    assert key == refcache.fingerprint(ref, times.copy()) and key != refcache.fingerprint(ref, times[:-1])


def test_preflight_names_every_per_joint_list_of_the_wrong_length():
    from forcectl.sim.preflight import preflight

    cases = {
        "initial.observation_error=[0.1, 0.2]": ("initial.observation_error", "1 or 3"),
        "initial.velocity_estimate=[0.1, 0.2, 0.3, 0.4]": ("initial.velocity_estimate", "1 or 3"),
        "controller.Lambda=[1, 2]": ("controller.Lambda", "1 or 3"),
        "controller.K_R=[1, 2]": ("controller.K_R", "1 or 3"),
        "sensors.encoder.resolution=[1e-5, 1e-5]": ("sensors.encoder.resolution", "1 or 3"),
        "sensors.encoder.noise=[1e-5, 1e-5]": ("sensors.encoder.noise", "1 or 3"),
        "actuators={torque_limits: [10, 10]}": ("actuators.torque_limits", "3"),
    }
    for side in ("plant", "controller"):
        for q in ("mass", "inertia", "com", "armature", "damping", "coulomb"):
            cases[f"model_error={{{side}: {{{q}: [1.1, 1.0]}}}}"] = (f"model_error.{side}.{q}", "1 or 3")
    for override, (key, want) in cases.items():
        n_given = override.split("[")[-1].count(",") + 1
        with pytest.raises(ScenarioError) as exc:
            preflight(load_scenario("a465-paper", [override]), quiet=True)
        assert exc.value.problems == [(key, f"{n_given} values given, {want} expected (the robot has 3 joints)")], override
    # one value for all joints, or n, pass; all the problems of a scenario are named at once
    for ok in ("initial.observation_error=[0.1]", "initial.velocity_estimate=[0.1, 0.2, 0.3]", "controller.K_R=[5]",
               "actuators={torque_limits: [10, 10, 10]}", "model_error={plant: {mass: [1.1]}}"):
        preflight(load_scenario("a465-paper", [ok]), quiet=True)
    with pytest.raises(ScenarioError) as exc:
        preflight(load_scenario("a465-paper", ["initial.observation_error=[0.1, 0.2]", "controller.Lambda=[1, 2]"]))
    assert [k for k, _ in exc.value.problems] == ["initial.observation_error", "controller.Lambda"]
    # the approach's home pose has exactly n values; a robot that does not load is named robot.model
    with pytest.raises(ScenarioError) as exc:
        preflight(load_scenario("a465-testbed", ["approach={home: [0.1, 0.2], duration: 1.0}"]), quiet=True)
    assert exc.value.problems == [("approach.home", "2 values given, 3 expected (the robot has 3 joints)")]
    with pytest.raises(ScenarioError) as exc:
        preflight(load_scenario("a465-paper", ["robot.model=no_such_robot"]), quiet=True)
    assert exc.value.problems[0][0] == "robot.model" and "no_such_robot" in exc.value.problems[0][1]


def test_run_size_is_the_documented_estimate_and_a_large_run_says_so():
    """samples = ⌊(t_end − t_start)/T⌋ + 1; columns 1 + 7n + 4m + 10; 18 bytes a value on disk; memory: two chunk
    buffers of (columns + 8) float64 plus 40 MB; 1.2e-4 s a sample, times n/3 above three joints."""
    import io

    from forcectl.sim.loop import CHUNK_ROWS
    from forcectl.sim.preflight import LARGE_SAMPLES, preflight, run_size

    sc = load_scenario("a465-paper")  # 15 s to 55 s at 7 ms
    size = preflight(sc, quiet=True)
    samples = int(40.0 / 0.007) + 1
    assert size.samples == samples == 5715 and size.columns == 1 + 21 + 4 + 10
    assert size.disk_bytes == samples * 36 * 18.0
    assert size.memory_bytes == min(samples, CHUNK_ROWS) * 44 * 16.0 + 40e6
    assert size.seconds == pytest.approx(samples * 1.2e-4, rel=1e-15)
    seven = run_size(sc, 7, 2)
    assert seven.columns == 1 + 49 + 8 + 10 and seven.seconds == pytest.approx(samples * 1.2e-4 * 7 / 3, rel=1e-15)
    assert run_size(sc, 2, 1).seconds == pytest.approx(samples * 1.2e-4, rel=1e-15)  # never below one sample's cost
    corner = load_scenario("a465-paper", ["surface={type: planes, normals: [[-1, 0, 0], [0, 0, -1]], "
                                          "points: [[0.626, 0, 0], [0, 0, 0.5]]}"])
    assert preflight(corner, quiet=True).columns == 36 + 4
    for surface in ("{type: sphere, center: [0.8, 0, 0.5], radius: 0.2}",
                    "{type: cylinder, point: [0.8, 0, 0], axis: [0, 0, 1], radius: 0.2}"):
        assert preflight(load_scenario("a465-paper", [f"surface={surface}"]), quiet=True).columns == 36
    # LARGE_SAMPLES samples: quiet; one more: the note with the estimate
    T = 0.007
    at = load_scenario("a465-paper", [f"timing.t_end={15.0 + (LARGE_SAMPLES - 1) * T}"])
    out = io.StringIO()
    assert preflight(at, stream=out).samples == LARGE_SAMPLES and out.getvalue() == ""
    big = load_scenario("a465-paper", [f"timing.t_end={15.0 + LARGE_SAMPLES * T}"])
    size = preflight(big, stream=out)
    assert size.samples == LARGE_SAMPLES + 1
    assert out.getvalue() == f"note: a large run: {size.describe()}\n"
    assert size.describe() == (f"1,000,001 samples: timeseries.csv about {size.disk_bytes / 1e6:,.0f} MB on disk, "
                               f"memory about {size.memory_bytes / 1e6:,.0f} MB above the program's own (the time "
                               f"series streams to disk), about {size.seconds / 60:.0f} min of wall time")
    quiet = io.StringIO()
    preflight(big, quiet=True, stream=quiet)
    assert quiet.getvalue() == ""


def test_per_joint_values_and_sample_times_at_their_edges():
    from forcectl.sim.experiment import _first_at_or_after, _time_chunks, per_joint, sample_count, sample_times

    assert per_joint(2, 3, "k").tolist() == [2.0, 2.0, 2.0] and per_joint([2], 3, "k").dtype == float
    a = [1, 2, 3]
    out = per_joint(a, 3, "k")
    assert out.tolist() == [1.0, 2.0, 3.0] and out.dtype == float
    src = np.array([1.0, 2.0, 3.0])
    assert per_joint(src, 3, "k") is not src
    with pytest.raises(ScenarioError) as exc:
        per_joint([1, 2], 3, "controller.K_R")
    assert exc.value.problems == [("controller.K_R", "2 values given, the robot has 3 joints (give one number or 3)")]
    # t_end on a sample (up to rounding) is included, just before it is not
    assert sample_count(0.0, 1.0, 0.1) == 11 and sample_count(0.0, 0.999, 0.1) == 10 and sample_count(0, 0, 0.1) == 1
    np.testing.assert_allclose(sample_times(1.0, 1.3, 0.1), [1.0, 1.1, 1.2, 1.3], rtol=0, atol=1e-15)
    chunks = list(_time_chunks(2.0, 0.5, 3, 10, size=3))
    assert [c.tolist() for c in chunks] == [[3.5, 4.0, 4.5], [5.0, 5.5, 6.0], [6.5]]
    assert list(_time_chunks(0.0, 0.5, 4, 4)) == []
    N = 10
    times = 2.0 + 0.5 * np.arange(N)
    for t in (-5.0, 2.0, 2.0 + 1e-12, 3.25, 3.5, 6.5, 6.5 + 1e-9, 99.0):
        k = _first_at_or_after(2.0, 0.5, N, t)
        assert k == (int(np.argmax(times >= t)) if np.any(times >= t) else N), t


def test_run_size_text_rounds_to_whole_megabytes_and_names_the_duration():
    from forcectl.sim.preflight import RunSize

    s = RunSize(samples=1234567, columns=3, disk_bytes=1.5e6, memory_bytes=3.5e6, seconds=7200.0)
    assert s.describe() == ("1,234,567 samples: timeseries.csv about 2 MB on disk, memory about 4 MB above the "
                            "program's own (the time series streams to disk), about 2.0 h of wall time")
    assert RunSize(1, 1, 2.6e9, 1.2e7, 30.0).describe().endswith("about 2,600 MB on disk, memory about 12 MB above "
                                                                 "the program's own (the time series streams to "
                                                                 "disk), about 30 s of wall time")
