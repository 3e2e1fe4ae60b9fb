"""Studies (issue 10): design, strict validation, the Parquet table, resuming, a real Dask cluster.

Every run here is tiny (20 samples of the A465 reference, t_end = 15.14 s) so that the whole file
stays within a few tens of seconds on 2 loaded cores.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from forcectl.errors import StudyError, StudyInterrupted
from forcectl.studies.study import StudySpec, build_study, load_study, scenario_key
from forcectl.studies.sweep import _read_parts, read_table, run_study

TINY = ["timing.t_end=15.14"]
_VOLATILE = ["wall_s", "computed_in"]  # the only columns allowed to differ between executions


def _study(tmp_path: Path, samples: int = 4, name: str = "tiny", extra_axes: str = "",
           set_: list[str] = TINY) -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"""
name: {name}
base: a465-paper
set: {json.dumps(set_)}
design: lhs
samples: {samples}
seed: 7
axes:
  controller.k_d: {{values: [40.0, 60.0]}}
  model_error.plant.mass: {{uniform: [0.8, 1.2], size: 3}}
  sensors.seed: {{integers: [0, 1000]}}
{extra_axes}""")
    return p


def _same_table(a, b) -> None:
    """Equal tables apart from the volatile columns: same rows, same order, same numbers (exactly)."""
    a, b = a.drop(columns=_VOLATILE), b.drop(columns=_VOLATILE)
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for c in a.columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), c
        else:
            assert list(x) == list(y), c


# ---------------------------------------------------------------------------------- design
def test_design_grid_times_lhs_samples(tmp_path):
    """2 grid values × 4 LHS samples = 8 runs; per grid point every stratum of every drawn
    dimension holds exactly one draw; integers fall in [lo, hi); the same seed gives the same runs."""
    st = load_study(_study(tmp_path, samples=4))
    assert len(st.runs) == 8
    assert [r.values["controller.k_d"] for r in st.runs] == [40.0] * 4 + [60.0] * 4
    for g in range(2):
        runs = st.runs[4 * g: 4 * g + 4]
        masses = np.array([r.values["model_error.plant.mass"] for r in runs])  # (4 samples, 3 links)
        strata = np.floor((masses - 0.8) / 0.4 * 4).astype(int)
        for j in range(3):
            assert sorted(strata[:, j]) == [0, 1, 2, 3]
        seeds = [r.values["sensors.seed"] for r in runs]
        assert all(isinstance(s, int) and 0 <= s < 1000 for s in seeds)
        assert sorted(np.floor(np.array(seeds) / 250).astype(int)) == [0, 1, 2, 3]
    again = load_study(_study(tmp_path, samples=4))
    assert [r.key for r in again.runs] == [r.key for r in st.runs]
    # each run is the base scenario with exactly its axis values set
    r = st.runs[5]
    assert r.scenario["controller"]["k_d"] == 60.0
    assert r.scenario["model_error"]["plant"]["mass"] == r.values["model_error.plant.mass"]
    assert r.scenario["sensors"]["seed"] == r.values["sensors.seed"]
    assert r.scenario["timing"]["t_end"] == 15.14
    assert r.key == scenario_key(r.scenario)


def test_random_draws_follow_their_distributions():
    """600 independent draws: uniform mean and variance, normal mean and std, the log of a log-uniform
    draw uniform (each tolerance at least 5 standard errors)."""
    spec = StudySpec.model_validate({
        "base": "a465-paper", "samples": 600, "seed": 3,
        "axes": {"controller.k_d": {"uniform": [40.0, 80.0]}, "controller.K_R": {"normal": [20.0, 2.0]},
                 "controller.beta": {"log_uniform": [1.0, 100.0]}}})
    st = build_study(spec)
    kd = np.array([r.values["controller.k_d"] for r in st.runs])
    kr = np.array([r.values["controller.K_R"] for r in st.runs])
    be = np.array([r.values["controller.beta"] for r in st.runs])
    n = len(kd)
    assert abs(kd.mean() - 60.0) < 5 * (40 / np.sqrt(12)) / np.sqrt(n)
    assert kd.var() == pytest.approx(40.0 ** 2 / 12, rel=0.2)  # rel. std error of the variance 0.036
    assert abs(kr.mean() - 20.0) < 5 * 2.0 / np.sqrt(n)
    assert kr.std() == pytest.approx(2.0, rel=0.15)  # rel. std error 0.029
    lb = np.log(be)  # U(0, ln 100): mean ln 10, std ln(100)/sqrt(12)
    assert abs(lb.mean() - np.log(10.0)) < 5 * np.log(100.0) / np.sqrt(12 * n)
    assert be.min() >= 1.0 and be.max() <= 100.0


def test_unknown_key_path_is_an_error_naming_it(tmp_path):
    with pytest.raises(StudyError, match=r"axes\.controller\.kd: unknown key path.*'controller\.kd'"):
        load_study(_study(tmp_path, extra_axes="  controller.kd: {values: [1.0]}\n"))
    with pytest.raises(StudyError, match=r"axes\.sensors\.force\.nosie: unknown key path"):
        load_study(_study(tmp_path, extra_axes="  sensors.force.nosie: {values: [1.0]}\n"))
    with pytest.raises(StudyError, match=r"axes\.controller\.K_R.*exactly one of"):
        load_study(_study(tmp_path, extra_axes="  controller.K_R: {uniform: [1, 2], normal: [1, 1]}\n"))
    with pytest.raises(StudyError, match=r"samples.*greater than or equal to 1"):
        load_study(_study(tmp_path, samples=0))
    # a value drawn for a run that the scenario rejects names the run and the key
    with pytest.raises(StudyError, match=r"run 0 .*controller\.K_R: must be > 0"):
        load_study(_study(tmp_path, extra_axes="  controller.K_R: {values: [-1.0]}\n"))
    with pytest.raises(StudyError, match=r"unknown key"):
        load_study(_study(tmp_path), ["axez={}"])


# ---------------------------------------------------------------------------------- table, re-run, resume
def test_table_rows_and_a_row_rerun_alone(tmp_path):
    """One row per run with axes, status, wall time and metrics; a row's saved scenario re-run alone
    (as ``forcectl run FILE`` loads and runs it) gives the row's metrics exactly; a second invocation
    computes nothing."""
    from forcectl.sim.experiment import run
    from forcectl.scenario import load_scenario

    st = load_study(_study(tmp_path, samples=2))
    res = run_study(st, out=tmp_path / "s", workers=1, progress=False)
    df = read_table(tmp_path / "s")
    assert list(df["run"]) == list(range(4)) and set(df["status"]) == {"ok"}
    assert {"controller.k_d", "model_error.plant.mass[2]", "sensors.seed", "rms_delta_lambda", "wall_s",
            "divergence_time", "error", "scenario"} <= set(df.columns)
    assert (df["wall_s"] > 0).all()
    _same_table(df, res.table)
    row = df.iloc[3]
    m = run(scenario=load_scenario(tmp_path / "s" / row["scenario_file"]), figures=False).metrics
    assert m["rms_delta_lambda"] == row["rms_delta_lambda"]
    assert m["rms_cartesian_error"] == row["rms_cartesian_error"]
    again = run_study(st, out=tmp_path / "s", workers=1, progress=False)
    assert again.computed == 0 and again.kept == 4
    _same_table(again.table, df)


def test_diverged_and_failed_runs_are_rows(tmp_path):
    """k_d = 8 with K_R = 70 (the paper's pair) diverges: status, time and cause in its row."""
    p = tmp_path / "div.yaml"
    p.write_text("base: a465-paper\nname: div\nset: [timing.t_end=15.3]\n"
                 "axes:\n  controller.k_d: {values: [8.0, 60.0]}\n  controller.K_R: {values: [70.0]}\n")
    res = run_study(load_study(p), out=tmp_path / "d", workers=1, progress=False)
    df = res.table
    bad, good = df.iloc[0], df.iloc[1]
    assert bad["status"] == "diverged" and good["status"] == "ok"
    assert 15.0 < bad["divergence_time"] < 15.3 and "qdot_o" in bad["divergence_quantity"]
    assert bad["divergence_hint"]
    assert np.isnan(good["divergence_time"])


def test_ctrl_c_marks_the_study_interrupted_and_resumes(tmp_path):
    st = load_study(_study(tmp_path, samples=2))
    calls = []

    def stop_after_two(row):
        calls.append(row["key"])
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(StudyInterrupted, match="2 of 4 runs finished"):
        run_study(st, out=tmp_path / "i", workers=1, progress=False, on_result=stop_after_two)
    doc = json.loads((tmp_path / "i" / "study.json").read_text())
    assert doc["status"] == "interrupted" and doc["counts"]["pending"] == 2
    assert list(read_table(tmp_path / "i")["status"]) == ["ok", "ok", "pending", "pending"]
    rest = []
    res = run_study(st, out=tmp_path / "i", workers=1, progress=False, on_result=lambda r: rest.append(r["key"]))
    assert sorted(rest) == sorted(r.key for r in st.runs[2:]) and res.kept == 2
    assert set(res.table["status"]) == {"ok"}


def test_killed_study_resumes_without_recomputing(tmp_path):
    """SIGKILL a running ``forcectl sweep`` once 3 runs are finished, run the same command again:
    the finished runs are not recomputed (their part files untouched, their session id kept),
    every other run is computed once, and no row is missing."""
    # 8 runs of 60 s simulated (≈ 0.3–0.5 s each on the compiled loop): long enough that the kill lands
    # while runs are still pending, however fast the machine (TINY's 20-sample runs all finished first)
    study = _study(tmp_path, samples=4, set_=["timing.t_end=75.0"])
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "forcectl", "sweep", str(study), "--out", str(out), "--workers", "1", "-q",
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600  # generous: a loaded machine
    try:
        while len(list((out / "parts").glob("*.parquet"))) < 3:
            assert proc.poll() is None, "the study ended before it could be killed"
            assert time.time() < deadline
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = _read_parts(out)
    mtimes = {k: (out / "parts" / f"{k}.parquet").stat().st_mtime_ns for k in before}
    assert 3 <= len(before) < 8
    assert not (out / "runs.parquet").exists()  # killed: no table was written
    st = load_study(study)
    computed = []
    res = run_study(st, out=out, workers=1, progress=False, on_result=lambda r: computed.append(r["key"]))
    assert set(computed).isdisjoint(before)
    assert sorted(set(computed) | set(before)) == sorted(r.key for r in st.runs)
    assert len(computed) == len(set(computed)) == 8 - len(before)
    assert {k: (out / "parts" / f"{k}.parquet").stat().st_mtime_ns for k in before} == mtimes
    df = read_table(out)
    # over 60 s some draws of this design diverge (k_d = 40 with the mass error): a finished result too
    assert len(df) == 8 and set(df["status"]) <= {"ok", "diverged"} and "ok" in set(df["status"])
    sessions = dict(zip(df["key"], df["computed_in"]))
    assert {sessions[k] for k in before} == {before[k]["computed_in"] for k in before}
    assert len({sessions[k] for k in computed}) == 1 and not set(sessions[k] for k in computed) & {
        before[k]["computed_in"] for k in before}


# ---------------------------------------------------------------------------------- a real cluster
def _dask_cli() -> str:
    exe = Path(sys.executable).parent / "dask"
    if not exe.exists():
        pytest.skip("the dask command line is not installed beside this interpreter")
    return str(exe)


class _Cluster:
    """A real Dask scheduler and worker processes on localhost (``dask scheduler``, ``dask worker``),
    each in its own process group; :meth:`stop` ends them all."""

    def __init__(self, tmp_path: Path) -> None:
        self.dask = _dask_cli()
        self.tmp = tmp_path
        self.sched_file = tmp_path / "scheduler.json"
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", DASK_DISTRIBUTED__WORKER__DAEMON="False")
        self.procs: list[subprocess.Popen] = []
        self.log = open(tmp_path / "cluster.log", "a")
        self.scheduler: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []

    def _start(self, args: list[str]) -> subprocess.Popen:
        p = subprocess.Popen([self.dask, *args], stdout=self.log, stderr=subprocess.STDOUT, env=self.env,
                             start_new_session=True, cwd=self.tmp)
        self.procs.append(p)
        return p

    def start(self, n_workers: int = 2) -> str:
        """Start a scheduler (writing the scheduler file) and ``n_workers`` workers; its address."""
        import distributed

        self.sched_file.unlink(missing_ok=True)
        self.scheduler = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(self.sched_file)])
        deadline = time.time() + 60
        while not self.sched_file.exists():
            assert time.time() < deadline, "the scheduler did not start"
            time.sleep(0.1)
        self.workers = [self._start(["worker", "--scheduler-file", str(self.sched_file), "--nthreads", "1",
                                     "--no-nanny", "--no-dashboard", "--name", f"w{len(self.procs)}-{i}"])
                        for i in range(n_workers)]
        with distributed.Client(scheduler_file=str(self.sched_file), timeout="60s") as c:
            c.wait_for_workers(n_workers, timeout=90)
            return c.scheduler.address

    def kill(self, p: subprocess.Popen) -> None:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)

    def stop(self) -> None:
        for p in self.procs[::-1]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        self.log.close()


def test_real_cluster_survives_a_killed_worker(tmp_path):
    """A real scheduler and two worker processes on localhost (``dask scheduler``, ``dask worker``);
    the study goes through ``--scheduler``; one worker is killed (SIGKILL) after the first result;
    the study completes, and its table equals the in-process one (run order, every number)."""
    cluster = _Cluster(tmp_path)
    try:
        address = cluster.start(2)
        study = _study(tmp_path, samples=5)  # 10 runs
        killed = []

        def kill_one(row):
            if not killed:
                os.killpg(cluster.workers[0].pid, signal.SIGKILL)
                killed.append(row["key"])

        from forcectl.cli.main import main  # the CLI path: --scheduler ADDRESS
        st = load_study(study)
        res = run_study(st, out=tmp_path / "cluster", scheduler=address, progress=False, on_result=kill_one)
        assert killed and cluster.workers[0].wait(10) is not None
        assert res.computed == 10 and set(res.table["status"]) == {"ok"}
        assert "Dask scheduler" in res.engine
        # the same command through the CLI on the same cluster: nothing left to compute
        assert main(["sweep", str(study), "--out", str(tmp_path / "cluster"), "--scheduler", address, "-q",
                     "--no-figures"]) == 0
        assert json.loads((tmp_path / "cluster" / "study.json").read_text())["computed_this_session"] == 0
    finally:
        cluster.stop()
    local = run_study(load_study(study), out=tmp_path / "local", workers=1, progress=False)
    _same_table(read_table(tmp_path / "cluster"), local.table)


def test_a_killed_scheduler_then_the_same_command_again(tmp_path):
    """``forcectl sweep STUDY --scheduler FILE`` on a real cluster; the scheduler itself is killed
    (SIGKILL) after the second finished run: the command stops with exit status 1 and a message,
    writes no failed row for the runs it lost (they are pending in the table, study.json says
    interrupted and why). The same command again, once a scheduler is up under the same scheduler
    file, computes exactly the pending runs (the finished ones untouched: same file, same session)
    and the table equals an in-process run of the study."""
    cluster = _Cluster(tmp_path)
    study = _study(tmp_path, samples=6, name="sk")  # 12 runs
    study.write_text(study.read_text().replace("15.14", "20.0"))  # 715 samples each: a study still running
    out = tmp_path / "sk"
    cmd = [sys.executable, "-m", "forcectl", "sweep", str(study), "--out", str(out), "--scheduler",
           str(cluster.sched_file), "-q", "--no-figures"]
    try:
        cluster.start(2)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 600
        while len(list((out / "parts").glob("*.parquet"))) < 2:
            assert proc.poll() is None, "the study ended before the scheduler could be killed"
            assert time.time() < deadline
            time.sleep(0.02)
        cluster.kill(cluster.scheduler)
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 1, err
        assert "lost the Dask scheduler" in err and "run the same command again" in err
        before = _read_parts(out)
        assert 2 <= len(before) < 12
        assert {r["status"] for r in before.values()} == {"ok"}  # nothing lost was written as failed
        df = read_table(out)
        assert len(df) == 12 and (df["status"] == "pending").sum() == 12 - len(before)
        doc = json.loads((out / "study.json").read_text())
        assert doc["status"] == "interrupted" and "lost the Dask scheduler" in doc["reason"]
        mtimes = {k: (out / "parts" / f"{k}.parquet").stat().st_mtime_ns for k in before}
        for w in cluster.workers:
            cluster.kill(w)
        cluster.start(2)  # a new scheduler (another port) under the same scheduler file
        again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert again.returncode == 0, again.stderr
    finally:
        cluster.stop()
    doc = json.loads((out / "study.json").read_text())
    assert doc["status"] == "complete" and doc["computed_this_session"] == 12 - len(before)
    assert doc["kept_from_before"] == len(before)
    assert {k: (out / "parts" / f"{k}.parquet").stat().st_mtime_ns for k in before} == mtimes
    df = read_table(out)
    sessions = dict(zip(df["key"], df["computed_in"]))
    assert all(sessions[k] == before[k]["computed_in"] for k in before)
    local = run_study(load_study(study), out=tmp_path / "local", workers=1, progress=False)
    _same_table(df, local.table)


# ---------------------------------------------------------------------------------- axes, by their definitions
_AXIS_KINDS = "values, linspace, logspace, range, uniform, normal, log_uniform, integers"


@pytest.mark.parametrize("spec, message", [
    ({}, f"give exactly one of {_AXIS_KINDS} (got none)"),
    ({"values": [1], "linspace": [1, 2, 3]}, f"give exactly one of {_AXIS_KINDS} (got ['values', 'linspace'])"),
    ({"linspace": [1, 2]}, "linspace is [start, stop, num], three finite numbers (got [1.0, 2.0])"),
    ({"logspace": [1, 2, float("inf")]}, "logspace is [start, stop, num], three finite numbers (got [1.0, 2.0, inf])"),
    ({"range": [0, float("nan"), 1]}, "range is [start, stop, step], three finite numbers (got [0.0, nan, 1.0])"),
    ({"linspace": [1, 2, 0]}, "linspace is [start, stop, num] with a whole num >= 1 (got [1.0, 2.0, 0.0])"),
    ({"logspace": [1, 2, 2.5]}, "logspace is [start, stop, num] with a whole num >= 1 (got [1.0, 2.0, 2.5])"),
    ({"linspace": [1, 2, 100_001]}, "linspace: num = 100001 values; a study has at most 100,000 runs"),
    ({"logspace": [0, 2, 3]}, "logspace needs positive start and stop (got [0.0, 2.0, 3.0])"),
    ({"logspace": [1, -2, 3]}, "logspace needs positive start and stop (got [1.0, -2.0, 3.0])"),
    ({"range": [0, 1, 0]}, "range is [start, stop, step] with a step toward stop (got [0.0, 1.0, 0.0])"),
    ({"range": [0, 1, -0.1]}, "range is [start, stop, step] with a step toward stop (got [0.0, 1.0, -0.1])"),
    ({"range": [1, 1, 0.5]}, "range is [start, stop, step] with a step toward stop (got [1.0, 1.0, 0.5])"),
    ({"range": [0, 100_000.5, 1]}, "range: 100001 values; a study has at most 100,000 runs"),
    ({"range": [-1e308, 1e308, 1e-300]}, "range: inf values; a study has at most 100,000 runs"),
    ({"uniform": [1]}, "uniform takes two finite numbers (got [1.0])"),
    ({"normal": [1, 2, 3]}, "normal takes two finite numbers (got [1.0, 2.0, 3.0])"),
    ({"log_uniform": [1, float("nan")]}, "log_uniform takes two finite numbers (got [1.0, nan])"),
    ({"normal": [0, -1e-9]}, "normal is [mean, std] with std >= 0 (got [0.0, -1e-09])"),
    ({"uniform": [2, 2]}, "uniform is [lo, hi] with hi > lo (got [2.0, 2.0])"),
    ({"integers": [3, 1]}, "integers is [lo, hi] with hi > lo (got [3, 1])"),
    ({"log_uniform": [0, 1]}, "log_uniform is [lo, hi] with 0 < lo < hi (got [0.0, 1.0])"),
    ({"log_uniform": [2, 2]}, "log_uniform is [lo, hi] with 0 < lo < hi (got [2.0, 2.0])"),
    ({"values": [1, 2], "size": 2}, "size applies to drawn axes only (a grid axis lists its values)"),
    ({"range": [0, 3, 1], "size": 1}, "size applies to drawn axes only (a grid axis lists its values)"),
])
def test_a_malformed_axis_is_refused_with_its_whole_message(spec, message):
    from pydantic import ValidationError

    from forcectl.studies.study import AxisSpec

    with pytest.raises(ValidationError) as ei:
        AxisSpec.model_validate(spec)
    assert [e["msg"] for e in ei.value.errors()] == ["Value error, " + message]


def test_grid_axes_at_their_bounds_and_their_values():
    """Each grid kind from its definition (stop excluded for range, a step toward stop, floating steps
    that do not divide exactly), the bounds that are allowed (num = 1, num = MAX_RUNS, std = 0, a range
    of exactly MAX_RUNS values), and the count computed without the values."""
    from forcectl.studies.study import MAX_RUNS, AxisSpec

    def ax(**kw):
        return AxisSpec.model_validate(kw)

    cases = [({"values": [3, "a", 1.5]}, [3, "a", 1.5]), ({"linspace": [10, 40, 4]}, [10.0, 20.0, 30.0, 40.0]),
             ({"linspace": [2, 9, 1]}, [2.0]), ({"logspace": [1, 100, 3]}, [1.0, 10.0, 100.0]),
             ({"range": [0, 1, 0.25]}, [0.0, 0.25, 0.5, 0.75]), ({"range": [1, 0, -0.5]}, [1.0, 0.5]),
             ({"range": [0, 0.3, 0.1]}, [0.0, 0.1, 0.2]), ({"range": [0, 1.05, 0.5]}, [0.0, 0.5, 1.0])]
    for kw, want in cases:
        a = ax(**kw)
        got = a.grid_values()
        assert a.is_grid and a.dims == 0 and a.kind == next(iter(kw))
        assert len(got) == len(want) and a.grid_count() == len(want), kw
        for g, w in zip(got, want):
            assert (g == w if isinstance(w, str) else g == pytest.approx(w, rel=1e-12, abs=1e-15)), kw
            assert type(g) is type(w), kw
    assert ax(linspace=[0, 1, MAX_RUNS]).grid_count() == MAX_RUNS
    assert ax(range=[0, MAX_RUNS, 1]).grid_count() == MAX_RUNS
    assert ax(range=[0, MAX_RUNS - 0.5, 1]).grid_count() == MAX_RUNS
    assert ax(normal=[1.0, 0.0]).dims == 1 and ax(uniform=[0, 1], size=3).dims == 3
    assert ax(uniform=[0, 1]).grid_count() == 1.0 and not ax(integers=[0, 2]).is_grid
    assert ax(log_uniform=[1e-3, 1]).kind == "log_uniform"


def test_draws_are_the_inverse_cdf_of_their_distribution_at_chosen_points():
    """u ↦ value at hand-picked u: uniform a + (b − a)u; normal mean + std Φ⁻¹(u) (u = Φ(1) gives one
    std, u = 0 and 1 stay finite); log-uniform the geometric interpolation; integers ⌊a + (b − a)u⌋
    in [a, b), the top stratum (u → 1) giving b − 1, also at u = 1 exactly."""
    import math

    from forcectl.studies.study import AxisSpec

    u = np.array([0.0, 0.25, 0.5, 1.0])
    assert np.allclose(AxisSpec(uniform=[2.0, 6.0]).from_unit(u), [2.0, 3.0, 4.0, 6.0], rtol=1e-15)
    phi1 = 0.5 * (1 + math.erf(1 / math.sqrt(2)))
    nrm = AxisSpec(normal=[10.0, 2.0]).from_unit(np.array([0.5, phi1, 1 - phi1, 0.0, 1.0]))
    assert nrm[:3] == pytest.approx([10.0, 12.0, 8.0], rel=1e-12)
    assert np.all(np.isfinite(nrm)) and nrm[3] < 10.0 - 2.0 * 8 and nrm[4] > 10.0 + 2.0 * 8
    lu = AxisSpec(log_uniform=[2.0, 200.0]).from_unit(u)
    assert lu == pytest.approx([2.0, 2.0 * math.sqrt(10.0), 20.0, 200.0], rel=1e-12)
    ints = AxisSpec(integers=[3, 7]).from_unit(np.array([0.0, 0.2499, 0.25, 0.9999, 1.0]))
    assert ints.tolist() == [3, 3, 4, 6, 6] and ints.dtype == np.int64


def test_axis_columns_name_each_entry_of_a_vector_axis():
    spec = StudySpec.model_validate({"base": "a465-paper", "axes": {
        "controller.k_d": {"values": [1.0]}, "model_error.plant.mass": {"uniform": [0.9, 1.1], "size": 3},
        "sensors.seed": {"integers": [0, 9]}}})
    assert spec.axis_columns() == ["controller.k_d", "model_error.plant.mass[0]", "model_error.plant.mass[1]",
                                   "model_error.plant.mass[2]", "sensors.seed"]


def test_study_size_from_its_definitions_and_the_cap():
    """runs = samples × the product of the grid sizes (drawn axes count once); samples per run from the
    base's timing, (t_end − t_start)/T + 1; CPU, memory, disk and build time per run and sample from the
    module's constants; the text whole; a study past MAX_RUNS refused, naming every grid and samples."""
    from forcectl.errors import StudyError
    from forcectl.scenario import load_scenario
    from forcectl.studies import study as S

    base = load_scenario("a465-paper", ["timing.t_end=16.0"])  # T = 7 ms from 15 s: 1/0.007 + 1 = 143 samples
    spec = StudySpec.model_validate({"base": "a465-paper", "samples": 3, "axes": {
        "controller.k_d": {"values": [1.0, 2.0]}, "controller.K_R": {"linspace": [1, 2, 5]},
        "sensors.seed": {"integers": [0, 5]}}})
    s = S.study_size(spec, base)
    assert (s.runs, s.samples_per_run) == (30, 143) and isinstance(s.runs, int)
    assert s.cpu_seconds == pytest.approx(30 * 143 * S._SECONDS_PER_SAMPLE, rel=1e-12)
    assert (s.memory_bytes, s.disk_bytes) == pytest.approx((30 * S._BYTES_PER_RUN, 30 * S._DISK_PER_RUN))
    assert s.build_seconds == pytest.approx(30 * S._SECONDS_PER_RUN_BUILD)
    big = S.StudySize(runs=12_345, samples_per_run=2_001, cpu_seconds=7_200.0, memory_bytes=1.2e12,
                      disk_bytes=3.4e12, build_seconds=150.0)  # MB = 1e6 bytes (1.2e12 / 1e6, not 1.2e12 / 1000001)
    assert big.describe() == ("12,345 runs of 2,001 samples: about 2.0 h of CPU time; generating the runs takes "
                              "about 2 min and 1,200,000 MB of memory; about 3,400,000 MB in the study folder")
    assert big.describe(workers=4) == ("12,345 runs of 2,001 samples: about 2.0 h of CPU time (about 30 min on 4 "
                                       "workers); generating the runs takes about 2 min and 1,200,000 MB of memory; "
                                       "about 3,400,000 MB in the study folder")
    at_cap = StudySpec.model_validate({"base": "a465-paper", "samples": 4, "axes": {
        "controller.k_d": {"linspace": [1, 2, 250]}, "controller.K_R": {"range": [0, 100, 1]}}})
    assert S.study_size(at_cap, base).runs == S.MAX_RUNS  # 4 × 250 × 100: allowed
    over = at_cap.model_copy(update={"samples": 5})
    msg = ("the study would have 1.25e+05 runs (controller.k_d: 250 values x controller.K_R: 100 values x "
           "samples: 5); at most 100,000 are allowed (split it into several studies)")
    with pytest.raises(StudyError) as ei:
        S.study_size(over, base)
    assert ei.value.problems == [("", msg)]
    with pytest.raises(StudyError) as ei:  # build_study names the study file, before generating anything
        S.build_study(over, source="big.yaml", announce=lambda size: pytest.fail("announced"))
    assert ei.value.problems == [("big.yaml", msg)]
    with pytest.raises(StudyError) as ei:
        S.build_study(over)
    assert ei.value.problems == [("study", msg)]  # a study made in Python: "study"
    sizes = []
    small = StudySpec.model_validate({"base": "a465-paper", "set": ["timing.t_end=16.0"], "samples": 2,
                                      "axes": {"controller.k_d": {"values": [1.0, 2.0]}}})
    st = S.build_study(small, announce=sizes.append)
    assert sizes == [S.study_size(small, base)] and st.source == "study" and len(st.runs) == 4


def test_an_axis_path_is_checked_against_the_sections_of_the_base():
    """A path's every name must be a field of the scenario's section it is in, the section's member of a
    union chosen by the base's ``type`` (a compliant plant has a stiffness, a rigid one does not); under
    a free-form mapping anything goes; empty names are refused. Each message whole."""
    from forcectl.errors import StudyError
    from forcectl.scenario import load_scenario
    from forcectl.studies.study import _check_path

    def problems(path, sets=()):
        try:
            _check_path(load_scenario("a465-paper", list(sets)).to_dict(), path)
        except StudyError as exc:
            return exc.problems
        return []

    for bad in ("controller.", ".x", "", "a..b"):
        assert problems(bad) == [(f"axes.{bad}", "a key path looks like section.key (dots between names)")]
    hybrid = ("type, Lambda, K_R, k_f, xi, beta, k_d, coulomb_compensation, coulomb_velocity, contact_friction, "
              "force_source, force_estimator")
    assert problems("controller.kd") == [("axes.controller.kd", "unknown key path: 'controller.kd' is not a "
                                          f"scenario key (known here: {hybrid})")]
    assert problems("timimg.T")[0][1].startswith("unknown key path: 'timimg' is not a scenario key (known here: name, ")
    assert problems("sensors.force.nosie") == [("axes.sensors.force.nosie", "unknown key path: 'sensors.force.nosie' "
                                                "is not a scenario key (known here: noise, resolution, bias, cutoff, delay)")]
    assert problems("plant.stiffness") == [("axes.plant.stiffness", "unknown key path: 'plant.stiffness' is not a "
                                            "scenario key (known here: type, h, baumgarte, coulomb, coulomb_velocity)")]
    assert problems("plant.stiffness", ["plant.type=compliant"]) == []
    assert problems("controller.cutoff_hz") and problems("controller.cutoff_hz", ["controller.type=dirty_derivative"]) == []
    assert problems("controller.k_d", ["controller.type=dirty_derivative"])[0][1].endswith(
        "(known here: type, Lambda, K_R, k_f, xi, beta, cutoff_hz)")
    for ok in ("controller.k_d", "model_error.plant.mass", "compare.overrides.anything.x", "sensors.force.noise"):
        assert problems(ok) == [], ok


def test_a_study_file_every_message_whole_and_its_base_beside_it(tmp_path, monkeypatch):
    """The study file's problems, each with its location: not a mapping, an unknown key, a figures axis
    that is not an axis, a name that cannot name a folder, a key given twice, an unknown base or study;
    overrides apply to the study mapping; a base file is found beside the study file, wherever the
    command runs."""
    from forcectl.scenario import load_scenario

    p = tmp_path / "s.yaml"

    def problems(text, overrides=None):
        p.write_text(text)
        with pytest.raises(StudyError) as ei:
            load_study(p, overrides)
        return ei.value.problems

    ax = "axes: {controller.k_d: {values: [1.0]}}\n"
    assert problems("- 1\n- 2\n") == [("", f"{p}: a study must be a mapping (got list)")]
    assert problems("base: a465-paper\n" + ax + "bogus: 1\n") == [(f"{p}: bogus", "unknown key")]
    assert problems("base: a465-paper\n" + ax + "figures: {axes: [controller.k_d, controller.K_R]}\n") == [
        (str(p), "figures.axes: 'controller.K_R' is not an axis of this study (controller.k_d)")]
    assert problems("base: a465-paper\nname: ''\n" + ax) == [
        (f"{p}: name", "must not be empty (it names the study folder runs/<name>)")]
    assert problems("base: a465-paper\n" + ax + ax) == [("", f"{p}: key 'axes' given twice: on line 2 and on line 3")]
    assert problems("base: a465-paper\nset: [controller.kd=3]\n" + ax) == [("base a465-paper.controller.kd", "unknown key")]
    assert problems("base: nosuch\n" + ax)[0][0] == "base nosuch"
    with pytest.raises(StudyError) as ei:
        load_study("nosuch-study")
    assert ei.value.problems == [("", "no study file 'nosuch-study' and no built-in study of that name "
                                      "(built-ins: a465-robustness)")]
    # a vector figures axis names its path; overrides of the study mapping
    p.write_text("base: a465-paper\nsamples: 2\naxes: {controller.k_d: {values: [1.0]}, "
                 "model_error.plant.mass: {uniform: [0.9, 1.1], size: 3}}\n"
                 "figures: {axes: [controller.k_d, 'model_error.plant.mass[1]']}\n")
    st = load_study(p, ["samples=3", "name=ov"])
    assert (len(st.runs), st.name, st.source) == (3, "ov", str(p))
    # the base beside the study file, the command run elsewhere
    (tmp_path / "mine.yaml").write_text(load_scenario("a465-paper", ["controller.k_d=77.0"]).to_yaml())
    p.write_text("base: mine.yaml\n" + ax.replace("controller.k_d", "controller.K_R"))
    monkeypatch.chdir(tmp_path.parent)
    st = load_study(p)
    assert st.base.controller.k_d == 77.0 and st.runs[0].scenario["controller"]["k_d"] == 77.0


# ---------------------------------------------------------------------------------- one run, the table, the folder
def test_scalar_metrics_keep_numbers_and_flags_as_floats_only():
    from forcectl.studies.sweep import _scalar_metrics

    m = {"rms": 0.25, "n": 3, "flag": True, "off": np.bool_(False), "i64": np.int64(7), "f32": np.float32(0.5),
         "status": 1.0, "samples": 20, "note": "text", "list": [1.0], "map": {"a": 1.0}, "pair": (1.0, 2.0),
         "none": None}
    got = _scalar_metrics(m)
    assert got == {"rms": 0.25, "n": 3.0, "flag": 1.0, "off": 0.0, "i64": 7.0, "f32": 0.5}
    assert all(type(v) is float for v in got.values())


def test_run_one_never_raises_a_failure_is_its_result(monkeypatch):
    """A run that cannot be built is a failed row naming the error (no source location for the package's
    own errors); a crash of another kind names the file and line it came from; a divergence keeps its
    time, quantity, value and hint; a signal marks the run interrupted (the next session runs it)."""
    import forcectl.sim.experiment as experiment
    from forcectl.errors import DivergenceError, Interrupted
    from forcectl.scenario import load_scenario
    from forcectl.studies.sweep import run_one

    good = load_scenario("a465-paper", TINY).to_dict()
    bad = run_one({"key": "k1", "scenario": {**good, "timing": {"T": -1.0}}})
    assert bad["status"] == "failed" and bad["key"] == "k1" and bad["error"].startswith("ScenarioError: ")
    assert "(at " not in bad["error"] and bad["metrics"] == {} and bad["wall_s"] >= 0
    assert math.isnan(bad["divergence_time"]) and math.isnan(bad["divergence_value"])
    assert bad["divergence_quantity"] is None and bad["divergence_hint"] is None and bad["timeseries"] is None
    notmap = run_one({"key": "k2", "scenario": [1, 2]})
    assert notmap["status"] == "failed" and notmap["error"] == (
        "ScenarioError: invalid scenario:\n  k2: a scenario must be a mapping, got list")

    def deep():
        raise ZeroDivisionError("boom")

    def crash(**kw):
        deep()

    monkeypatch.setattr(experiment, "run", crash)
    out = run_one({"key": "k3", "scenario": good})
    line = deep.__code__.co_firstlineno + 1  # the innermost frame: where it was raised
    assert out["status"] == "failed" and out["error"] == f"ZeroDivisionError: boom (at test_sweep.py:{line})"
    from forcectl.errors import UnreachableError

    for exc in (UnreachableError("point out of reach"), StudyError([("axes.x", "bad")])):
        def raises(exc=exc, **kw):
            raise exc

        monkeypatch.setattr(experiment, "run", raises)
        out = run_one({"key": "k3", "scenario": good})
        assert out["error"] == f"{type(exc).__name__}: {exc}".strip() and "(at " not in out["error"]

    def stopped(**kw):
        raise Interrupted(15)

    monkeypatch.setattr(experiment, "run", stopped)
    t0 = time.perf_counter()
    out = run_one({"key": "k4", "scenario": good})
    assert out["status"] == "interrupted" and out["error"] == str(Interrupted(15))
    assert 0 <= out["wall_s"] <= time.perf_counter() - t0
    monkeypatch.undo()
    res = experiment.run(scenario=load_scenario("a465-paper", TINY), figures=False)

    def diverges(**kw):
        raise DivergenceError(15.125, "qdot_o", 1.5e3, "lower k_d", res)

    monkeypatch.setattr(experiment, "run", diverges)
    out = run_one({"key": "k5", "scenario": good, "timeseries": True})
    assert (out["status"], out["divergence_time"], out["divergence_quantity"], out["divergence_value"],
            out["divergence_hint"], out["error"]) == ("diverged", 15.125, "qdot_o", 1500.0, "lower k_d", None)
    assert out["metrics"]["rms_delta_lambda"] == res.metrics["rms_delta_lambda"]
    assert set(out["timeseries"]) == set(res.columns()) and np.array_equal(out["timeseries"]["t"], res.t)
    monkeypatch.undo()
    t0 = time.perf_counter()
    ok = run_one({"key": "k6", "scenario": good})
    assert 0 < ok["wall_s"] <= time.perf_counter() - t0
    assert ok["status"] == "ok" and ok["error"] is None and ok["timeseries"] is None
    assert ok["metrics"]["rms_delta_lambda"] == res.metrics["rms_delta_lambda"]  # the same run, the same numbers


def test_a_study_computes_each_content_once_and_writes_its_folder(tmp_path, capsys):
    """Two grid values, each repeated twice (no drawn axis: the same content): 4 rows, 2 runs computed,
    their part files the only results; the table's columns in order, every metric of a row the one in
    its part file; the folder holds the study file as given, each run's scenario, the time series when
    asked, a study.json that counts what happened, and a marker keyed by the runs' keys (another study
    is refused there, the same one resumes and computes nothing)."""
    import pyarrow.parquet as pq

    from forcectl.errors import OutputError
    from forcectl.studies.sweep import RESULT_COLUMNS, study_key
    from forcectl.util import outdir

    p = tmp_path / "dup.yaml"
    p.write_text("name: dup\nbase: a465-paper\nset: [timing.t_end=15.02]\nsamples: 2\ntimeseries: true\n"
                 "axes:\n  controller.k_d: {values: [50.0, 60.0]}\n")
    st = load_study(p)
    keys = [r.key for r in st.runs]
    assert len(keys) == 4 and keys[0] == keys[1] and keys[2] == keys[3] and keys[0] != keys[2]
    out = tmp_path / "out"
    seen = []
    t0 = time.perf_counter()
    res = run_study(st, out=out, workers=1, on_result=seen.append)  # progress on by default
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert res.study is st and 0 < res.wall_s <= elapsed and res.folder == out
    assert f"sweep dup: 4 runs (0 finished before, 2 to compute) on in this process; results in {out}" in err
    assert "sweep dup: 2/2 done (ok 2, diverged 0, failed 0), " in err  # the progress line of a log
    assert (res.computed, res.kept, res.engine, res.counts) == (2, 0, "in this process",
                                                                {"ok": 4, "diverged": 0, "failed": 0, "interrupted": 0,
                                                                 "pending": 0})
    assert sorted(r["key"] for r in seen) == sorted({keys[0], keys[2]})
    assert sorted(x.stem for x in (out / "parts").iterdir()) == sorted({keys[0], keys[2]})
    assert (out / "study.yaml").read_text() == p.read_text()
    for r in st.runs:  # the scenario file of a content is its first run's
        assert (out / "scenarios" / f"{r.key}.yaml").read_text() == st.runs[keys.index(r.key)].yaml
        assert pq.read_table(out / "timeseries" / f"{r.key}.parquet").num_rows == 3  # 15.0, 15.007, 15.014
    df = read_table(out)
    metrics = [c for c in json.loads(next(iter(_read_parts(out).values()))["metrics_json"])]
    assert list(df.columns) == ["run", "key", "controller.k_d", *RESULT_COLUMNS, *metrics, "scenario_file", "scenario"]
    assert list(df["run"]) == [0, 1, 2, 3] and list(df["key"]) == keys
    assert list(df["controller.k_d"]) == [50.0, 50.0, 60.0, 60.0]
    parts = _read_parts(out)
    for _, row in df.iterrows():
        part = parts[row["key"]]
        for name, v in json.loads(part["metrics_json"]).items():
            assert row[name] == v, name
        for c in RESULT_COLUMNS:
            x, y = part[c], row[c]
            assert y == x or (x is None or x != x) and (y is None or y != y), c  # None / NaN alike
        assert row["scenario_file"] == f"scenarios/{row['key']}.yaml"
        assert row["scenario"] == st.runs[row["run"]].yaml
    assert df["wall_s"].dtype == float and df["divergence_time"].dtype == float
    doc = json.loads((out / "study.json").read_text())
    assert {k: doc[k] for k in ("study", "status", "runs", "counts", "computed_this_session", "kept_from_before",
                                "engine")} == {"study": "dup", "status": "complete", "runs": 4, "counts": res.counts,
                                               "computed_this_session": 2, "kept_from_before": 0,
                                               "engine": "in this process"}
    assert 0 < doc["wall_s"] <= elapsed and "signal" not in doc and "reason" not in doc
    assert (out / "study.json").read_text().startswith('{\n  "study": "dup",\n  "status": "complete",\n')
    assert pq.read_table(out / "runs.parquet").column_names == list(df.columns)  # no index column
    assert set(df["computed_in"]) == {doc["session"]}
    assert len(doc["session"]) == 22 and doc["session"][8] == "T" and doc["session"][15] == "-"
    marker = json.loads((out / outdir.MARKER).read_text())
    assert marker == {"command": "forcectl sweep", "key": outdir.command_key("sweep", *keys), "state": "done"}
    assert study_key(st) == marker["key"] and not outdir.held(out)
    again = run_study(st, out=out, workers=1, progress=False)
    assert (again.computed, again.kept, again.engine) == (0, 2, "nothing to run")
    assert json.loads((out / "study.json").read_text())["engine"] == "nothing to run"
    (out / "parts" / f"{keys[2]}.parquet").unlink()  # one content lost: computed again, the other kept
    capsys.readouterr()
    again = run_study(st, out=out, workers=1)
    assert (again.computed, again.kept) == (1, 1)
    err = capsys.readouterr().err
    assert "sweep dup: 4 runs (1 finished before, 1 to compute)" in err
    assert "sweep dup: 2/2 done (ok 1, diverged 0, failed 0, 1 kept from before), " in err
    other = load_study(p, ["samples=1"])
    with pytest.raises(OutputError, match="an earlier forcectl sweep with other input"):
        run_study(other, out=out, workers=1, progress=False)
    assert not outdir.held(out)


def test_the_table_marks_runs_stopped_part_way_interrupted_and_the_others_pending(tmp_path):
    """A run stopped by a signal is ``interrupted``, one never started ``pending``; a run whose part lacks a
    metric the others have gets NaN there, and the metric columns come in the runs' order."""
    from forcectl.studies.study import build_study
    from forcectl.studies.sweep import _table, _write_part

    spec = StudySpec(name="three", base="a465-paper", set=["timing.t_end=15.02"],
                     axes={"controller.k_d": {"values": [50.0, 60.0, 70.0]},
                           "model_error.plant.mass": {"uniform": [0.9, 1.1], "size": 2}})
    st = build_study(spec)
    k = [r.key for r in st.runs]
    (tmp_path / "parts").mkdir()
    base = {"status": "ok", "divergence_time": math.nan, "divergence_value": math.nan, "wall_s": 0.5}
    _write_part(tmp_path, {**base, "key": k[2], "metrics": {"b": 2.0, "a": 1.0}}, "s")
    _write_part(tmp_path, {**base, "key": k[0], "metrics": {"c": 3.0, "a": 4.0}}, "s")
    df = _table(st, _read_parts(tmp_path), tmp_path, frozenset({k[1]}))
    assert list(df["status"]) == ["ok", "interrupted", "ok"]
    assert list(df.columns[:5]) == ["run", "key", "controller.k_d", "model_error.plant.mass[0]",
                                    "model_error.plant.mass[1]"]
    for i, r in enumerate(st.runs):  # a vector axis: one column per entry, the run's own values
        assert [df["model_error.plant.mass[0]"].iloc[i], df["model_error.plant.mass[1]"].iloc[i]] == \
            r.values["model_error.plant.mass"]
    assert list(df.columns[-5:]) == ["c", "a", "b", "scenario_file", "scenario"]  # each metric once, runs' order
    assert df["c"].iloc[0] == 3.0 and np.isnan(df["c"].iloc[2]) and df["a"].iloc[2] == 1.0 and df["a"].iloc[0] == 4.0
    assert df["wall_s"].iloc[1] != df["wall_s"].iloc[1]  # NaN, as a float column
    assert df["error"].iloc[1] is None and df["key"].iloc[1] == k[1]
    df = _table(st, _read_parts(tmp_path), tmp_path)
    assert list(df["status"]) == ["ok", "pending", "ok"]
    # nothing finished: the number columns are still float columns (NaN), not columns of None
    df = _table(st, {}, tmp_path)
    assert list(df["status"]) == ["pending"] * 3
    for c in ("divergence_time", "divergence_value", "wall_s"):
        assert df[c].dtype == np.float64 and df[c].isna().all(), c
    # a part without metrics (written by an older session): its row has none
    df = _table(st, {k[0]: {"key": k[0], "status": "ok"}}, tmp_path)
    assert df["status"].iloc[0] == "ok" and list(df.columns[-2:]) == ["scenario_file", "scenario"]


def test_rerun_series_is_the_run_of_the_saved_scenario_partial_when_it_diverges(tmp_path):
    """A study report's worst run drawn without kept series: rerun_series of a scenario file gives the
    columns of the same run made directly, the partial series up to the divergence when it diverges."""
    from forcectl.errors import DivergenceError
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import run
    from forcectl.studies.sweep import rerun_series

    for sets in (["timing.t_end=15.03"], ["timing.t_end=15.3", "controller.k_d=8.0", "controller.K_R=70.0"]):
        sc = load_scenario("a465-paper", sets)
        f = tmp_path / "run.yaml"
        f.write_text(sc.to_yaml())
        try:
            want = run(scenario=sc, figures=False).columns()
        except DivergenceError as exc:
            want = exc.result.columns()
            assert want["t"][-1] < 15.3 - 0.007
        got = rerun_series(f)
        assert list(got) == list(want)
        for k in want:
            assert np.array_equal(np.asarray(got[k]), np.asarray(want[k]), equal_nan=True), k


def test_the_default_folder_the_scheduler_and_the_time_series_of_run_study(tmp_path, monkeypatch, capsys):
    """Without ``out`` the study goes to runs/<name>, which (a default location) may hold forcectl's own files;
    a folder given explicitly holding them is refused; ``timeseries=False`` overrides the study's ``true``;
    a scheduler that is not one is an error after which the folder is free; the study releases its own folder
    only."""
    from forcectl.errors import OutputError
    from forcectl.studies.engine import SchedulerError
    from forcectl.util import outdir

    p = tmp_path / "deflt.yaml"
    p.write_text("name: deflt\nbase: a465-paper\nset: [timing.t_end=15.02]\ntimeseries: true\n"
                 "axes:\n  controller.k_d: {values: [50.0]}\n")
    st = load_study(p)
    explicit = tmp_path / "given"
    explicit.mkdir()
    (explicit / "metrics.json").write_text("{}")
    with pytest.raises(OutputError, match="holds other files"):
        run_study(st, out=explicit, workers=1, progress=False)
    assert not outdir.held(explicit) and (explicit / "metrics.json").is_file()
    with pytest.raises(SchedulerError, match="no such scheduler file"):
        run_study(st, out=tmp_path / "s", scheduler=str(tmp_path / "nowhere.json"), workers=1, progress=False)
    assert not outdir.held(tmp_path / "s")
    work = tmp_path / "cwd"
    (work / "runs" / "deflt").mkdir(parents=True)
    (work / "runs" / "deflt" / "metrics.json").write_text("{}")
    monkeypatch.chdir(work)
    other = outdir.prepare(tmp_path / "held", key="k")
    capsys.readouterr()
    try:
        res = run_study(st, workers=1, progress=False, timeseries=False)
        assert outdir.held(other)  # not released by the study, nor marked finished
        assert json.loads((other / outdir.MARKER).read_text())["state"] == "running"
    finally:
        outdir.release(other)
    assert capsys.readouterr().err == ""  # progress=False: nothing on stderr
    assert res.folder == Path("runs") / "deflt" and res.computed == 1
    assert (work / "runs" / "deflt" / "runs.parquet").is_file() and not (work / "runs" / "deflt" / "timeseries").exists()
    assert not (work / "runs" / "deflt" / "metrics.json").exists()


def test_a_study_made_in_python_writes_a_study_file_that_makes_the_same_runs(tmp_path):
    """A study built from a StudySpec (no study file) leaves a study.yaml holding the spec in its field order;
    loading it gives the same runs (the same keys); ``timeseries=True`` keeps the series the spec does not."""
    import yaml

    from forcectl.studies.study import build_study

    spec = StudySpec(name="py", base="a465-paper", set=["timing.t_end=15.02"],
                     axes={"controller.k_d": {"values": [50.0]}})
    st = build_study(spec)
    res = run_study(st, out=tmp_path / "py", workers=1, progress=False, timeseries=True)
    text = (tmp_path / "py" / "study.yaml").read_text()
    doc = yaml.safe_load(text)
    assert doc == spec.model_dump(mode="json") and list(doc) == list(StudySpec.model_fields)
    assert [r.key for r in load_study(tmp_path / "py" / "study.yaml").runs] == [r.key for r in st.runs]
    assert [p.stem for p in (tmp_path / "py" / "timeseries").iterdir()] == [st.runs[0].key] and res.computed == 1


# ---------------------------------------------------------------------------------- the engine, in this process
def test_engine_durations_and_the_progress_line_of_a_log_file():
    """The progress of a multi-run command written to a log (not a terminal): a line at every 10 % of the
    runs and at the end, with the counts, the kept runs, the rate over the new runs and the ETA."""
    import io

    from forcectl.studies.engine import Progress, _fmt_s

    assert [_fmt_s(s) for s in (0, 59.4, 59.6, 61, 3599.4, 3600, 7322, math.inf, math.nan)] == [
        "0s", "59s", "1m00s", "1m01s", "59m59s", "1h00m", "2h02m", "?", "?"]
    s = io.StringIO()
    p = Progress(20, label="sweep x", skipped=10, stream=s)
    assert not p.tty and p.done == 10 and p.counts == {"ok": 0, "diverged": 0, "failed": 0}
    p.t0 = time.perf_counter() - 100.0  # 100 s ago
    for st in ("ok", "diverged", "failed", "weird", "ok"):
        p.update(st)
    lines = s.getvalue().splitlines()
    # 10 kept + 5 new of 20: a line when a 10 % mark is reached: 11/20 (marks 10..50), 12/20 (60), 14/20 (70)
    assert len(lines) == 3
    assert lines[-1].startswith("sweep x: 14/20 done (ok 1, diverged 1, failed 2, 10 kept from before), 0.04 runs/s, "
                                "elapsed 1m40s, ETA 2m30s")
    for _ in range(6):
        p.update("ok")
    last = s.getvalue().splitlines()[-1]
    assert last.startswith("sweep x: 20/20 done (ok 7, diverged 1, failed 2, 10 kept from before)") and last.endswith(
        "ETA 0s")
    fresh = Progress(4, stream=io.StringIO())
    assert fresh.line().startswith("runs: 0/4 done (ok 0, diverged 0, failed 0), 0.00 runs/s") and \
        fresh.line().endswith("ETA ?")
    quiet = io.StringIO()
    off = Progress(2, stream=quiet, enabled=False)
    off.update("ok")
    off.close()
    assert quiet.getvalue() == "" and off.counts["ok"] == 1


def test_engine_in_this_process_order_errors_and_a_signal():
    """workers=1 without a scheduler runs the tasks here, in order; a task that raises is reported, not
    raised (run_tasks raises it); a signal stops the tasks not yet started; the workers argument is
    checked; the scheduler is the argument, else Dask's configuration."""
    import dask

    from forcectl.errors import ForcectlError
    from forcectl.studies import engine as E
    from forcectl.util import interrupt

    for bad in (0, -1, True, 1.5, "2"):
        with pytest.raises(ForcectlError) as ei:
            E.Engine(None, bad)
        assert str(ei.value) == f"workers must be a whole number >= 1 (1: in this process), got {bad!r}"
    with dask.config.set({"scheduler-address": None}):
        eng = E.Engine(None, 1)
        assert eng.inprocess and eng.describe() == "in this process" and eng.address is None
        assert not E.Engine(None, 2).inprocess and not E.Engine(None, None).inprocess
        assert E.scheduler_address(None) is None and E.scheduler_address("tcp://a:1") == "tcp://a:1"
    with dask.config.set({"scheduler-address": "tcp://cfg:8786"}):
        assert E.scheduler_address(None) == "tcp://cfg:8786" and E.scheduler_address("tcp://a:1") == "tcp://a:1"
        eng = E.Engine(None, 1)
        assert not eng.inprocess and eng.describe() == "Dask scheduler tcp://cfg:8786"
    with dask.config.set({"scheduler-address": ""}):
        assert E.scheduler_address(None) is None

    def f(x):
        if x == 2:
            raise ValueError("two")
        return 10 * x

    with dask.config.set({"scheduler-address": None}):
        with E.Engine(None, 1) as eng:
            got = list(eng.as_completed(f, [1, 2, 3]))
        assert [(i, r) for i, r, _ in got] == [(0, 10), (1, None), (2, 30)]
        assert got[0][2] is None and isinstance(got[1][2], ValueError) and eng.interrupted is None
        assert E.run_tasks(f, [3, 1], workers=1) == [30, 10] and E.run_tasks(f, []) == []
        assert E.run_tasks(f, [4]) == [40]  # one task: in this process by default
        with pytest.raises(ValueError, match="two"):
            E.run_tasks(f, [1, 2, 3], workers=1)
        p = E.Progress(2, enabled=False)
        assert E.run_tasks(f, [1, 3], workers=1, progress=p) == [10, 30] and p.counts["ok"] == 2

        def g(x):
            if x == 2:
                interrupt.received = 15
            return x

        interrupt.reset()
        try:
            with E.Engine(None, 1) as eng:
                got = list(eng.as_completed(g, [1, 2, 3, 4]))
            assert [r for _, r, _ in got] == [1, 2] and eng.interrupted == 15
            interrupt.reset()
            interrupt.received = 2
            assert E.run_tasks(g, [5, 6], workers=1) == [None, None]
        finally:
            interrupt.reset()


def test_a_task_of_a_stopped_command_is_not_started_and_a_lost_scheduler_is_told_apart():
    import asyncio
    import concurrent.futures

    from distributed.comm.core import CommClosedError

    from forcectl.studies import engine as E
    from forcectl.util import interrupt

    seen = []

    def fn(x):
        seen.append(dict(E._running))
        return x + 1

    interrupt.reset()
    try:
        assert E._Task(fn, "tok")(1) == ("ran", 2) and seen == [{"tok": 1}] and "tok" not in E._running
        E._running["other"] = 1
        E._Task(fn, "tok")(1)
        assert seen[-1] == {"other": 1, "tok": 1} and E._running == {"other": 1}
        del E._running["other"]
        interrupt.received = 2  # left over from an earlier command on this worker: cleared
        assert E._Task(fn, "tok")(5) == ("ran", 6) and interrupt.received is None
        E._stopped["tok"] = 15
        assert E._Task(fn, "tok")(1) == (E._NOT_RUN, None) and len(seen) == 3
        E._running["tok"] = 1
        interrupt.received = 2  # a stopped command still running here: the signal stays
        assert E._Task(fn, "new")(1) == ("ran", 2) and interrupt.received == 2
    finally:
        E._stopped.pop("tok", None)
        E._running.pop("tok", None)
        interrupt.reset()
    interrupt.reset()
    E._record_sigint(2, None)  # nothing running: not recorded
    assert interrupt.received is None
    running = SimpleNamespace(status="running")
    for exc in (concurrent.futures.CancelledError(), asyncio.CancelledError(), CommClosedError("x")):
        assert E._lost(exc, running)
    assert not E._lost(ValueError("task"), running) and not E._lost(ValueError("task"), object())
    for status in ("connecting", "newly-created"):
        assert not E._lost(ValueError("task"), SimpleNamespace(status=status))
    assert E._lost(ValueError("task"), SimpleNamespace(status="closed"))


def _three(tmp_path, name="three"):
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"name: {name}\nbase: a465-paper\nset: [timing.t_end=15.02]\n"
                 "axes:\n  controller.k_d: {values: [50.0, 60.0, 70.0]}\n")
    return load_study(p)


def test_a_signal_during_a_study_keeps_what_finished_and_names_the_stopped_run(tmp_path, monkeypatch):
    """A SIGTERM while the second run simulates: that run returns interrupted (not kept: no part file), the
    third is not started; the table says ok / interrupted / pending, study.json interrupted by SIGTERM, and
    StudyInterrupted carries the counts and the signal. The same command then computes the other two."""
    import forcectl.sim.experiment as experiment
    from forcectl.errors import Interrupted
    from forcectl.util import interrupt

    st = _three(tmp_path)
    real = experiment.run
    calls = []

    def second_is_stopped(**kw):
        calls.append(kw["scenario"].controller.k_d)
        if len(calls) == 2:
            interrupt.received = 15
            raise Interrupted(15)
        return real(**kw)

    monkeypatch.setattr(experiment, "run", second_is_stopped)
    out = tmp_path / "sig"
    interrupt.reset()
    try:
        with pytest.raises(StudyInterrupted) as ei:
            run_study(st, out=out, workers=1, progress=False)
    finally:
        interrupt.reset()
    assert calls == [50.0, 60.0] and (ei.value.done, ei.value.total, ei.value.signum) == (1, 3, 15)
    assert ei.value.folder == out
    assert list(read_table(out)["status"]) == ["ok", "interrupted", "pending"]
    assert sorted(p.stem for p in (out / "parts").iterdir()) == [st.runs[0].key]
    doc = json.loads((out / "study.json").read_text())
    assert (doc["status"], doc["signal"], doc["computed_this_session"]) == ("interrupted", "SIGTERM", 1)
    assert doc["counts"] == {"ok": 1, "diverged": 0, "failed": 0, "interrupted": 1, "pending": 1}
    monkeypatch.setattr(experiment, "run", real)
    res = run_study(st, out=out, workers=1, progress=False)
    assert (res.computed, res.kept) == (2, 1) and list(res.table["status"]) == ["ok"] * 3


def test_a_run_the_engine_could_not_run_is_a_failed_row_and_the_default_workers(tmp_path, monkeypatch):
    """A task the engine reports as an error (a cluster's KilledWorker; here the task function raising) is a
    failed row naming the error, its numbers NaN, kept like any result; by default a study runs on
    min(cores, runs to compute) local workers (one: in this process), or as many as the scheduler has."""
    from forcectl.studies import engine, sweep

    st = _three(tmp_path)
    real_run_one = sweep.run_one

    def third_kills_its_worker(task):
        if task["key"] == st.runs[2].key:
            raise RuntimeError("worker died")
        return real_run_one(task)

    monkeypatch.setattr(sweep, "run_one", third_kills_its_worker)
    seen = []

    class Spy(engine.Engine):
        def __init__(self, scheduler=None, workers=None):
            seen.append((scheduler, workers))
            super().__init__(None, 1)

    monkeypatch.setattr(engine, "Engine", Spy)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    res = run_study(st, out=tmp_path / "f", progress=False)
    assert seen == [(None, 2)]  # 2 cores, 3 runs
    assert list(res.table["status"]) == ["ok", "ok", "failed"] and res.computed == 3
    row = res.table.iloc[2]
    assert row["error"] == "RuntimeError: worker died" and row["key"] == st.runs[2].key
    assert all(np.isnan(row[c]) for c in ("divergence_time", "divergence_value", "wall_s", "rms_delta_lambda"))
    part = _read_parts(tmp_path / "f")[st.runs[2].key]
    assert (part["status"], part["error"], part["metrics_json"]) == ("failed", "RuntimeError: worker died", "{}")
    import dataclasses

    for cores, n_runs, want in ((8, 1, 1), (None, 2, 1), (1, 3, 1), (4, 3, 3)):
        seen.clear()
        monkeypatch.setattr(os, "cpu_count", lambda: cores)
        sub = dataclasses.replace(st, runs=st.runs[:n_runs])
        run_study(sub, out=tmp_path / f"o{cores}{n_runs}", progress=False)
        assert seen == [(None, want)], (cores, n_runs)
    seen.clear()
    run_study(dataclasses.replace(st, runs=st.runs[:2]), out=tmp_path / "os", scheduler="tcp://127.0.0.1:9",
              progress=False)
    assert seen == [("tcp://127.0.0.1:9", None)]  # the scheduler's workers: not counted here


def test_the_draws_come_from_the_seeded_generator_in_their_documented_order():
    """design: random — at every grid point, in grid order, S rows of independent U(0, 1) numbers from
    numpy.random.default_rng(seed), one column per drawn dimension in axis order, mapped by each axis;
    design: lhs — every stratum once, with an offset of its own inside it. Each run's description names its
    values; the axes are checked on the base's own sections (a compliant base has a stiffness)."""
    spec = StudySpec.model_validate({
        "name": "draws", "base": "a465-paper", "samples": 3, "seed": 11,
        "axes": {"controller.K_R": {"values": [20.0, 30.0]}, "controller.k_d": {"uniform": [40.0, 80.0]},
                 "model_error.plant.mass": {"uniform": [0.5, 1.5], "size": 2}, "controller.beta": {"uniform": [1.0, 2.0]}}})
    st = build_study(spec)
    rng = np.random.default_rng(11)
    for g in range(2):
        U = rng.random((3, 4))
        for s in range(3):
            v = st.runs[3 * g + s].values
            assert v["controller.K_R"] == [20.0, 30.0][g]
            assert v["controller.k_d"] == pytest.approx(40.0 + 40.0 * U[s, 0], rel=1e-15)
            assert v["model_error.plant.mass"] == pytest.approx(list(0.5 + U[s, 1:3]), rel=1e-15)
            assert v["controller.beta"] == pytest.approx(1.0 + U[s, 3], rel=1e-15)
    r = st.runs[4]
    assert r.scenario["name"] == "draws-00004"
    assert r.scenario["description"] == ("run 4 of study draws: " + ", ".join(f"{k}={v}" for k, v in r.values.items()))
    assert ", controller.k_d=" in r.scenario["description"]
    lhs = build_study(StudySpec.model_validate({"base": "a465-paper", "samples": 4, "design": "lhs", "seed": 2,
                                                "axes": {"model_error.plant.mass": {"uniform": [1.0, 5.0], "size": 2}}}))
    x = np.array([r.values["model_error.plant.mass"] for r in lhs.runs]) - 1.0  # (4 samples, 2 dims), strata 1 wide
    for j in range(2):
        assert sorted(np.floor(x[:, j]).astype(int)) == [0, 1, 2, 3]
    offsets = (x - np.floor(x)).ravel()
    assert len(set(np.round(offsets, 12))) == 8  # each draw its own place in its stratum
    compliant = build_study(StudySpec(base="a465-paper", set=["plant.type=compliant"],
                                      axes={"plant.stiffness": {"values": [2.0e5]}}))
    assert compliant.runs[0].scenario["plant"]["stiffness"] == 2.0e5


def test_a_value_the_scenario_cannot_take_names_the_run_and_every_value():
    with pytest.raises(StudyError) as ei:
        build_study(StudySpec(base="a465-paper", axes={"controller.k_d.x": {"values": [1.0]}}))
    assert ei.value.problems == [("axes.controller.k_d.x", "is not a mapping (60.0), cannot set controller.k_d.x")]
    with pytest.raises(StudyError) as ei:
        build_study(StudySpec(base="a465-paper", axes={"controller.k_d": {"values": [50.0]},
                                                        "controller.K_R": {"values": [-1.0]}}))
    assert [k for k, _ in ei.value.problems] == ["axes: run 0 (controller.k_d=50.0, controller.K_R=-1.0): controller.K_R"]


def test_a_second_signal_and_a_lost_scheduler_stop_a_study_keeping_what_finished(tmp_path, monkeypatch):
    """A second signal (forcectl.util.interrupt raises Interrupted wherever the process is, here while a
    result is handed on) stops the study with that signal; a scheduler lost after the first result raises
    SchedulerLost naming what was kept and how to go on, study.json saying why, the rest pending."""
    from forcectl.errors import Interrupted
    from forcectl.studies import engine

    st = _three(tmp_path)

    def second_signal(row):
        raise Interrupted(15)

    with pytest.raises(StudyInterrupted) as ei:
        run_study(st, out=tmp_path / "a", workers=1, progress=False, on_result=second_signal)
    assert (ei.value.done, ei.value.signum) == (1, 15)
    assert json.loads((tmp_path / "a" / "study.json").read_text())["signal"] == "SIGTERM"

    class Lost(engine.Engine):
        def __init__(self, scheduler=None, workers=None):
            super().__init__(None, 1)

        def as_completed(self, fn, tasks, keys=None):
            yield 0, fn(tasks[0]), None
            raise engine.SchedulerLost("lost the Dask scheduler tcp://x:1 (CommClosedError: gone)")

    monkeypatch.setattr(engine, "Engine", Lost)
    out = tmp_path / "b"
    with pytest.raises(engine.SchedulerLost) as ei:
        run_study(st, out=out, progress=False)
    assert str(ei.value) == (f"lost the Dask scheduler tcp://x:1 (CommClosedError: gone): 1 of 3 runs finished and kept "
                             f"in {out}; run the same command again (with a scheduler that is up) to continue")
    doc = json.loads((out / "study.json").read_text())
    assert (doc["status"], doc["reason"]) == ("interrupted", "lost the Dask scheduler tcp://x:1 (CommClosedError: gone)")
    assert "signal" not in doc and list(read_table(out)["status"]) == ["ok", "pending", "pending"]
