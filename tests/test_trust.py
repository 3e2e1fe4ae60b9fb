"""Runs you can trust: exit statuses, bad inputs, output folders and the lock (issue 9).

Every check here is of the user-visible contract: the exit status, a message naming the key or
file, and what is (or is not) on disk afterwards.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from forcectl.util import outdir
from forcectl.cli.main import main
from forcectl.errors import EXIT_STATUS_TABLE, OutputError
from forcectl.scenario import builtin_scenario_text

SHORT = ["--set", "timing.t_end=15.05"]


def _paper() -> dict:
    return yaml.safe_load(builtin_scenario_text("a465-paper"))


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


# ---------------------------------------------------------------------- bad input: exit 2, named
@pytest.mark.parametrize("override, needle", [
    ("controller.k_d=true", "controller.k_d: Input should be a valid number (got True, a boolean)"),
    ("controller.k_d='5'", "controller.k_d: Input should be a valid number (got '5', a string)"),
    ("initial.hold_torque=1", "initial.hold_torque: Input should be a valid boolean"),
    ("reference.force.mean=.nan", "reference.force.mean: Input should be a finite number"),
    ("surface.point=[0.626, 0, .inf]", "surface.point.2: Input should be a finite number"),
    ("initial.observation_error=[0.01, 0.02]", "initial.observation_error: 2 values given"),
    ("timing.t_end=.inf", "timing.t_end: Input should be a finite number"),
    ("timing.t_end=1e12", "timing.t_end: the run would have 1.43e+14 samples"),
    ("name=../../x", "name: '../../x' is not a valid name"),
    ("name=/abs", "name: '/abs' is not a valid name"),
    ("name=''", "name: must not be empty"),
    ("controller.k_d.x=1", "controller.k_d: is not a mapping"),
])
def test_bad_values_exit_2_naming_the_key(override, needle, tmp_path, capsys):
    code = main(["run", "a465-paper", "--set", override, "--out", str(tmp_path / "o"), "-q"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err
    assert "Traceback" not in err
    assert not (tmp_path / "o").exists()  # rejected before the output folder is touched


def test_yaml_1e_notation_is_a_number():
    from forcectl.scenario import load_scenario

    sc = load_scenario("a465-paper", ["plant.h=1e-3", "timing.t_end=2E1"])
    assert sc.plant.h == 1e-3 and sc.timing.t_end == 20.0


def test_duplicated_key_names_both_lines(tmp_path, capsys):
    text = builtin_scenario_text("a465-paper").replace("metrics: {transient: 2.0}",
                                                      "metrics: {transient: 2.0}\nmetrics: {transient: 3.0}")
    f = _write(tmp_path, text)
    lines = text.splitlines()
    first = next(i for i, s in enumerate(lines) if s.startswith("metrics:")) + 1
    assert main(["run", str(f), "-q", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"key 'metrics' given twice: on line {first} and on line {first + 1}" in err


@pytest.mark.parametrize("content, needle", [
    (b"\x7fELF\x02\x01\x01\x00\x00", "not a scenario file (binary content)"),
    (b"\xff\xfe t_end: 1", "not a scenario file (not UTF-8 text"),
    (b"- 1\n- 2\n", "a scenario must be a mapping, got list"),
    (b"a: [1, 2\n", "not valid YAML"),
])
def test_unparsable_scenario_file_names_the_file(content, needle, tmp_path, capsys):
    f = tmp_path / "broken.yaml"
    f.write_bytes(content)
    assert main(["run", str(f), "-q"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "broken.yaml" in err and "Traceback" not in err


@pytest.mark.parametrize("robot_yaml, needle", [
    ("urdf: [1\n", "not valid YAML"),
    ("- a\n", "must be a mapping"),
    ("contact_frame: tool_tip\n", "needs a 'urdf' key"),
    ("urdf: {u}\ncontact_frame: tool_tip\nfoo: 1\n", "unknown keys ['foo']"),
    ("urdf: {u}\ncontact_frame: tool_tip\narmature: [0.3, 0.3]\n", "armature has 2 entries, the robot has 3 joints"),
    ("urdf: {u}\ncontact_frame: tool_tip\nbranches: {{up: 3}}\n", "malformed robot parameter file"),
    ("urdf: {bad}\ncontact_frame: tool_tip\n", "cannot parse URDF"),
])
def test_malformed_robot_file_names_the_file(robot_yaml, needle, tmp_path, capsys):
    from importlib import resources

    urdf = Path(str(resources.files("forcectl") / "robots" / "a465_3dof.urdf"))
    bad = _write(tmp_path, "<robot name='x'><link name='a'/><joint", "bad.urdf")
    r = _write(tmp_path, robot_yaml.format(u=urdf, bad=bad), "robot.yaml")
    assert main(["run", "a465-paper", "--set", f"robot.model={r}", "-q", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "robot" in err and "Traceback" not in err


@pytest.mark.parametrize("argv, needle", [
    (["compare", "a465-paper", "--controllers", ""], "names no controller"),
    (["compare", "a465-paper", "--controllers", " , "], "names no controller"),
    (["gains", "map", "a465-paper", "--grid", "K_R=10", "--grid", "k_d=8", "--jobs", "0"], "--jobs: must be >= 1"),
    (["gains", "map", "a465-paper", "--grid", "K_R=10", "--grid", "k_d=8", "--t-end", "nan"], "must be finite"),
    (["gains", "check", "a465-paper", "--radius", "-1"], "must be > 0"),
])
def test_cli_options_validated(argv, needle, capsys):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and needle in err


def test_exit_status_table_in_help_and_readme(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for line in EXIT_STATUS_TABLE.splitlines()[1:]:
        assert line.strip() in " ".join(out.split()) or " ".join(line.split()) in " ".join(out.split())
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    for code in ("130/143", "| 3 ", "| 4 "):
        assert code in readme


def test_internal_error_says_so_and_where_to_report(monkeypatch, capsys, tmp_path):
    import forcectl.sim.experiment as experiment

    def boom(*a, **k):
        raise ZeroDivisionError("synthetic")

    monkeypatch.setattr(experiment, "build", boom)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert main(["run", "a465-paper", *SHORT, "-q", "--out", str(tmp_path / "o")]) == 5  # EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "internal error (a bug in forcectl" in err and "issue tracker" in err and "Traceback" not in err
    logs = list(tmp_path.glob("forcectl-internal-error-*.txt"))
    assert len(logs) == 1 and "ZeroDivisionError: synthetic" in logs[0].read_text()


# ---------------------------------------------------------------------- output folders
def test_output_problems_exit_3_before_any_simulation(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    t0 = time.perf_counter()
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub", Path("/proc/forcectl-never")):
        assert main(["run", "a465-paper", "--out", str(out), "-q"]) == 3
        err = capsys.readouterr().err
        assert "error:" in err and str(out).split("/")[1] in err and "Traceback" not in err
    assert time.perf_counter() - t0 < 20  # the 40 s scenario was not simulated three times
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["run", "a465-paper", "--out", str(other), "-q"]) == 3
    assert "holds other files; pass --overwrite" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"


def test_same_command_twice_and_overwrite(tmp_path, capsys):
    out = tmp_path / "o"
    argv = ["run", "a465-paper", *SHORT, "--out", str(out), "-q"]
    assert main(argv) == 0
    first = sorted(p.name for p in out.iterdir())
    assert {".forcectl-run.json", "fig2.png", "fig3.png", "metrics.json", "scenario.yaml", "timeseries.csv"} <= set(first)
    (out / "stale.png").write_bytes(b"old")
    (out / "sub").mkdir()
    assert main(argv) == 0  # the same command again: replaces its own earlier output as a whole
    assert sorted(p.name for p in out.iterdir()) == first  # no stale file or folder survives
    other = ["run", "a465-paper", "--set", "timing.t_end=15.1", "--out", str(out), "-q"]
    assert main(other) == 3  # another run into that folder needs --overwrite
    assert "holds another forcectl run" in capsys.readouterr().err
    assert main([*other, "--overwrite"]) == 0
    assert yaml.safe_load((out / "scenario.yaml").read_text())["timing"]["t_end"] == 15.1


def test_default_location_of_overrides_differs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "a465-paper", *SHORT, "-q"]) == 0
    out1 = capsys.readouterr().out
    assert main(["run", "a465-paper", "--set", "timing.t_end=15.1", "-q"]) == 0
    out2 = capsys.readouterr().out
    folders = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all(f.startswith("a465-paper-set-") for f in folders)
    assert folders[0] in out1 + out2 and folders[1] in out1 + out2
    assert outdir.default_folder("runs", "a465-paper") == Path("runs/a465-paper")


def test_lock_detects_a_second_process(tmp_path):
    out = tmp_path / "locked"
    outdir.prepare(out, key="holder", command="test")  # this process holds the folder
    outdir.finish(out)  # and its command finished (an unfinished attempt of the same command is reused)
    try:
        env = {**os.environ, "PYTHONWARNINGS": "ignore"}
        p = subprocess.run([sys.executable, "-m", "forcectl", "run", "a465-paper", *SHORT, "--out", str(out), "-q"],
                           capture_output=True, text=True, env=env, timeout=120)
        assert p.returncode == 3, p.stderr
        assert "in use by another forcectl process" in p.stderr
        assert sorted(x.name for x in out.iterdir()) == [".forcectl-run.json"]
    finally:
        outdir.release(out)
    with pytest.raises(OutputError, match="holds another forcectl run"):
        outdir.prepare(out, key="someone else", command="test")  # released; a different command still refused
    outdir.prepare(out, key="holder", command="test")  # the same one may replace it
    outdir.release(out)


_FORKED_HOLDER = r"""
import os, signal, sys, time
from forcectl.util import outdir
from forcectl.util.forked import enter_child
outdir.prepare(sys.argv[1], key="holder", command="test")
parent = os.getpid()
pid = os.fork()
if pid == 0:
    if sys.argv[2] == "enter":
        enter_child(parent)
    time.sleep(60)  # a helper still at work when its parent dies
    os._exit(0)
with open(sys.argv[3], "w") as f:
    f.write(str(pid))
time.sleep(0.5)  # the child is past enter_child
os.kill(parent, signal.SIGKILL)  # the parent dies as `kill -9` leaves it: no cleanup, no release
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork helpers and PR_SET_PDEATHSIG are Linux-only")
@pytest.mark.parametrize("mode", ["enter", "bare"])
def test_a_forked_helper_neither_outlives_a_killed_parent_nor_keeps_its_folder_locked(mode, tmp_path):
    """A process holding an output folder forks a helper and is killed with SIGKILL. With ``enter_child`` the
    helper dies with it and the folder is free at once; without it (the control) the helper lives on and the
    folder stays locked — so the test tells the two apart."""
    out = tmp_path / "held"
    pidfile = tmp_path / "child.pid"
    subprocess.run([sys.executable, "-c", _FORKED_HOLDER, str(out), mode, str(pidfile)], stdin=subprocess.DEVNULL,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60)  # no pipe the helper could hold
    child = int(pidfile.read_text())
    try:
        deadline = time.time() + 5
        while _alive(child) and time.time() < deadline:
            time.sleep(0.05)
        if mode == "enter":
            assert not _alive(child)
            outdir.prepare(out, key="holder", command="test")  # free: the unfinished attempt is reused
            outdir.release(out)
        else:
            assert _alive(child)
            with pytest.raises(OutputError, match="in use by another forcectl process"):
                outdir.prepare(out, key="holder", command="test")
    finally:
        if _alive(child):
            os.kill(child, 9)
