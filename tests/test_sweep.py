"""Studies (issue 10): design, strict validation, the Parquet table, resuming, a real Dask cluster.

Every run here is tiny (20 samples of the A465 reference, t_end = 15.14 s) so that the whole file
stays within a few tens of seconds on 2 loaded cores.
"""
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
    lu = AxisSpec(log_uniform=[1.0, 100.0]).from_unit(u)
    assert lu == pytest.approx([1.0, math.sqrt(10.0), 10.0, 100.0], rel=1e-12)
    ints = AxisSpec(integers=[3, 7]).from_unit(np.array([0.0, 0.2499, 0.25, 0.9999, 1.0]))
    assert ints.tolist() == [3, 3, 4, 6, 6] and ints.dtype == np.int64


def test_axis_columns_name_each_entry_of_a_vector_axis():
    spec = StudySpec.model_validate({"base": "a465-paper", "axes": {
        "controller.k_d": {"values": [1.0]}, "model_error.plant.mass": {"uniform": [0.9, 1.1], "size": 3},
        "sensors.seed": {"integers": [0, 9]}}})
    assert spec.axis_columns() == ["controller.k_d", "model_error.plant.mass[0]", "model_error.plant.mass[1]",
                                   "model_error.plant.mass[2]", "sensors.seed"]
