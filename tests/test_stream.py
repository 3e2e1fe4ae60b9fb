"""The time series streamed to disk (memory flat in the run length) and interruption by a real signal."""
from __future__ import annotations

import filecmp
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forcectl.sim import loop

from forcectl.results import stream
from forcectl.errors import DivergenceError
from forcectl.sim.experiment import run
from forcectl.results.result import Result, compute_metrics
from forcectl.scenario import load_scenario


def _close(a, b, rel=1e-12):
    if isinstance(a, list):
        return all(_close(x, y, rel) for x, y in zip(a, b)) and len(a) == len(b)
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= rel * max(abs(a), 1e-300)
    return a == b


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 50 rows and a preview of at most 120: a 5 s run takes the long-run path."""
    monkeypatch.setattr(loop, "CHUNK_ROWS", 50)
    monkeypatch.setattr(stream, "KEEP_ROWS", 120)


def test_streamed_csv_and_metrics_equal_the_in_memory_run(tmp_path, small_chunks):
    sc = load_scenario("a465-paper", ["timing.t_end=20"])
    mem = run(scenario=sc)  # no folder: the whole run in memory, metrics by compute_metrics
    mem.to_csv(tmp_path / "mem.csv")
    st = run(scenario=sc, out=tmp_path / "s", figures=True)
    assert isinstance(st, stream.StreamedResult) and st.meta["preview_stride"] == math.ceil(715 / 120)
    # the file written in 50-row chunks is the file written at once, byte for byte
    assert filecmp.cmp(tmp_path / "s" / "timeseries.csv", tmp_path / "mem.csv", shallow=False)
    # metrics computed on the chunks as they streamed: every key, equal to rounding
    assert set(st.metrics) == set(mem.metrics)
    for k, v in mem.metrics.items():
        assert _close(v, st.metrics[k]), (k, v, st.metrics[k])
    assert json.loads((tmp_path / "s" / "metrics.json").read_text())["metrics"]["samples"] == mem.metrics["samples"]
    # the arrays come back from the file on demand, exactly
    np.testing.assert_array_equal(st.t, mem.t)
    np.testing.assert_array_equal(st["tau"], mem["tau"])
    assert len(st.preview.t) == len(range(0, 715, st.meta["preview_stride"]))
    assert (tmp_path / "s" / "fig2.png").stat().st_size > 10_000


def test_short_run_keeps_ordinary_result(tmp_path):
    sc = load_scenario("a465-paper", ["timing.t_end=15.5"])
    res = run(scenario=sc, out=tmp_path / "o", figures=False)
    assert type(res) is Result
    ref = compute_metrics(res, v_tolerance=sc.metrics.v_tolerance)
    assert all(_close(ref[k], res.metrics[k]) for k in ref)
    assert not list((tmp_path / "o").glob(".*tmp-*"))  # no temporary file left


def test_diverged_streamed_run_keeps_a_complete_file(tmp_path, small_chunks):
    sc = load_scenario("a465-paper-gains", ["timing.t_end=16"])
    with pytest.raises(DivergenceError) as info:
        run(scenario=sc, out=tmp_path / "d", figures=False)
    res = info.value.result
    back = Result.from_csv(tmp_path / "d" / "timeseries.csv")
    assert len(back.t) == len(res.t) and back.t[-1] == pytest.approx(info.value.time)
    assert json.loads((tmp_path / "d" / "metrics.json").read_text())["meta"]["status"] == "diverged"


def test_actuator_record_is_compact():
    from forcectl.plants.sensors import ActuatorModel

    act = ActuatorModel([1.0, 2.0], T=0.01)
    for k in range(10):
        act.apply(0.01 * k, np.array([1.5 if k % 2 else 0.5, 0.0]))
    rep = act.report(t_from=0.045)
    assert rep["saturated_time"] == pytest.approx(5 * 0.01)
    assert rep["saturated_time_after_transient"] == pytest.approx(3 * 0.01)  # k = 5, 7, 9
    assert rep["first_saturation"] == {"t": pytest.approx(0.01), "joints": [1]}


# ---------------------------------------------------------------------- a real signal
def _wait_for(pattern_dir: Path, glob: str, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    t0 = time.monotonic()
    while not list(pattern_dir.glob(glob)):
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before the signal: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("the simulation did not start in time")
        time.sleep(0.05)


def _proc_state(pid: int) -> tuple[str, int]:
    """(state letter, process group) of ``pid`` from /proc (the command name may hold spaces)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return fields[0], int(fields[2])


def _pause_writer(folder: Path, glob: str, proc: subprocess.Popen, timeout: float = 60.0) -> int | None:
    """SIGSTOP the process of ``proc``'s group that holds the file matching ``glob`` open and wait until it
    is stopped; its pid. None without /proc (the run then goes on: the test relies on its length)."""
    if not os.path.isdir("/proc/self/fd"):
        return None
    end = time.monotonic() + timeout
    while True:
        files = {os.path.realpath(p) for p in folder.glob(glob)}
        for pid in (int(d) for d in os.listdir("/proc") if d.isdigit()):
            try:
                if _proc_state(pid)[1] != proc.pid:
                    continue
                fds = os.listdir(f"/proc/{pid}/fd")
                if any(os.readlink(f"/proc/{pid}/fd/{fd}") in files for fd in fds):
                    os.kill(pid, signal.SIGSTOP)
                    while _proc_state(pid)[0] not in "Tt":
                        assert time.monotonic() < end, f"process {pid} did not stop"
                        time.sleep(0.005)
                    return pid
            except (OSError, IndexError, ValueError):  # gone, or not ours to look at
                continue
        assert files, f"the run in {folder} ended before it could be paused"
        assert time.monotonic() < end, f"no process of the group holds {sorted(files)} open"
        time.sleep(0.02)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_the_run_and_keeps_everything(tmp_path, sig, code):
    out = tmp_path / "run"
    env = {**os.environ, "FORCECTL_STREAM_CHUNK": "200"}
    proc = subprocess.Popen([sys.executable, "-m", "forcectl", "run", "a465-paper", "--out", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    _wait_for(out, ".timeseries.tmp-*.csv", proc)  # the first chunk is on disk: the loop is running
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and f"interrupted by {sig.name}" in stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["meta"]["status"] == "interrupted" and doc["metrics"]["status"] == "interrupted"
    assert doc["meta"]["interrupted"]["signal"] == sig.name
    back = Result.from_csv(out / "timeseries.csv")  # complete and readable
    t_stop = doc["meta"]["interrupted"]["time"]
    assert 15.0 + 200 * 0.007 <= back.t[-1] < 55.0 and back.t[-1] == pytest.approx(t_stop)
    assert np.all(np.isfinite(back["q"]))
    assert np.allclose(np.diff(back.t), 0.007)  # no row lost or repeated
    assert (out / "scenario.yaml").is_file() and (out / "fig2.png").stat().st_size > 10_000
    assert not list(out.glob(".*tmp-*"))
    assert "status" in stdout and "interrupted" in stdout


def test_interrupted_compare_keeps_finished_runs_and_marks_the_last(tmp_path, monkeypatch, capsys):
    """One controller after another in this process (--workers 1)."""
    from forcectl.cli.main import main

    monkeypatch.setattr(loop, "CHUNK_ROWS", 200)
    out = tmp_path / "cmp"
    # the first controller runs to the end (10 s simulated); the second gets a real SIGINT from this process
    # as its first chunk reaches the disk (from within that write, not a watcher thread that a loaded machine
    # can leave asleep until the short run has ended)
    real_append = stream.TimeSeriesWriter.append
    sent = []

    def append_then_signal(self, *args, **kwargs):
        real_append(self, *args, **kwargs)
        if not sent and self.tmp.parent.name == "backward_difference":
            sent.append(self.tmp)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(stream.TimeSeriesWriter, "append", append_then_signal)
    code = main(["compare", "a465-paper", "--controllers", "full_state,backward_difference", "--set",
                 "timing.t_end=25", "--out", str(out), "-q", "--workers", "1"])
    assert len(sent) == 1 and sent[0].name.startswith(".timeseries.tmp-")
    err = capsys.readouterr().err
    assert code == 130, err
    assert "Traceback" not in err and "interrupted by SIGINT" in err
    import csv

    with open(out / "compare.csv") as f:
        rows = {r["controller"]: r for r in csv.DictReader(f)}
    assert rows["full_state"]["status"] == "ok"
    assert rows["backward_difference"]["status"] == "interrupted"
    doc = json.loads((out / "backward_difference" / "metrics.json").read_text())
    assert doc["meta"]["status"] == "interrupted"
    assert len(Result.from_csv(out / "backward_difference" / "timeseries.csv").t) >= 200
    assert (out / "compare_force_error.png").stat().st_size > 10_000


def _check_partial_runs(out: Path, names: list[str]) -> dict[str, str]:
    """compare.csv's status of every run; each run folder complete and agreeing with it."""
    import csv

    with open(out / "compare.csv") as f:
        rows = {r["controller"]: r["status"] for r in csv.DictReader(f)}
    assert sorted(rows) == sorted(names)
    for name, status in rows.items():
        assert status in ("ok", "interrupted")
        doc = json.loads((out / name / "metrics.json").read_text())
        assert doc["meta"]["status"] == status
        back = Result.from_csv(out / name / "timeseries.csv")
        assert np.allclose(np.diff(back.t), 0.007)  # complete, no row lost (none at all: stopped at once)
        if status == "interrupted" and len(back.t):
            assert back.t[-1] == pytest.approx(doc["meta"]["interrupted"]["time"])
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    return rows


def test_ctrl_c_of_the_terminal_reaches_the_workers_too(tmp_path):
    """compare on its default engine (a local Dask cluster). Ctrl-C sends SIGINT to the whole process
    group, the Dask workers included: they record it instead of dying, the parent tells them to stop,
    and the partial runs come back and are tabulated, marked interrupted; exit 130."""
    out = tmp_path / "cmp"
    env = {**os.environ, "FORCECTL_STREAM_CHUNK": "200"}
    names = ["full_state", "backward_difference"]
    proc = subprocess.Popen([sys.executable, "-m", "forcectl", "compare", "a465-paper", "--controllers",
                             ",".join(names), "--set", "timing.t_end=100", "--workers", "2", "--no-figures",
                             "-q", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=True)
    # each run is paused (SIGSTOP) once its first chunk is on disk, so that the one that started first cannot
    # finish while the other is still starting (a 100 s run takes about 2 s; a loaded machine can start the
    # two workers further apart than that); Ctrl-C then reaches both in their loops, whatever the load
    paused: dict[str, int | None] = {}
    try:
        end = time.monotonic() + 240
        while len(paused) < len(names):  # in the order the runs start
            for name in names:
                if name not in paused and list((out / name).glob(".timeseries.tmp-*.csv")):
                    paused[name] = _pause_writer(out / name, ".timeseries.tmp-*.csv", proc)
                elif name not in paused:
                    assert not (out / name / "metrics.json").exists(), f"{name} ended before it could be paused"
            if proc.poll() is not None:
                raise AssertionError(f"the command ended before the signal: {proc.communicate()}")
            assert time.monotonic() < end, f"the runs did not start in time (paused: {sorted(paused)})"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)  # pending in the paused workers until they go on
    finally:
        for pid in paused.values():
            if pid is not None:
                os.kill(pid, signal.SIGCONT)
    try:
        stdout, stderr = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted by SIGINT" in stderr
    assert _check_partial_runs(out, names) == {n: "interrupted" for n in names}
    for name in names:  # each was stopped once its first chunk was on disk
        assert len(Result.from_csv(out / name / "timeseries.csv").t) >= 200


def test_a_ctrl_c_while_a_worker_handles_a_stop_request_does_not_hang_it():
    """A Dask worker runs a stop request (``Client.run``) in its main thread, where its SIGINT handler runs
    too: a Ctrl-C (a second one, say) arriving while the request holds the engine's lock re-enters it
    from the same thread. The handler must record the signal and return, not wait for itself."""
    import threading

    from forcectl.studies import engine

    from forcectl.util import interrupt

    interrupt.reset()
    done = threading.Event()

    def stop_request_interrupted():
        with engine._lock:  # inside _stop_tasks: the signal arrives here
            engine._running["a-command"] = 1
            engine._record_sigint(int(signal.SIGINT), None)
        done.set()

    th = threading.Thread(target=stop_request_interrupted, daemon=True)
    try:
        th.start()
        assert done.wait(5), "the SIGINT handler deadlocked on the lock its own thread holds"
        assert interrupt.received == signal.SIGINT  # recorded: the running simulation stops at its next sample
    finally:
        engine._running.pop("a-command", None)
        engine._stopped.pop("a-command", None)
        interrupt.reset()


def test_a_stop_request_after_a_workers_own_ctrl_c_keeps_the_first_signal():
    """A Ctrl-C reaches a worker first, then the parent (sent SIGTERM) asks it to stop: the partial run
    was stopped by the SIGINT and must say so (``interrupt.received`` holds the first signal); a stop
    request on a worker that received nothing names the parent's signal; a command not running on
    this worker is only marked stopped."""
    from forcectl.studies import engine
    from forcectl.util import interrupt

    interrupt.reset()
    try:
        engine._running["a-command"] = 1
        engine._record_sigint(int(signal.SIGINT), None)
        assert engine._stop_tasks("a-command", int(signal.SIGTERM)) is True
        assert interrupt.received == signal.SIGINT
        assert engine._stopped["a-command"] == signal.SIGTERM
        interrupt.reset()
        assert engine._stop_tasks("a-command", int(signal.SIGTERM)) is True
        assert interrupt.received == signal.SIGTERM
        interrupt.reset()
        assert engine._stop_tasks("another-command", int(signal.SIGINT)) is False
        assert interrupt.received is None and engine._stopped["another-command"] == signal.SIGINT
    finally:
        engine._running.pop("a-command", None)
        for token in ("a-command", "another-command"):
            engine._stopped.pop(token, None)
        interrupt.reset()


def test_interrupted_sweep_on_the_engine_keeps_finished_runs_and_resumes(tmp_path):
    """A SIGTERM to this process only (``kill PID``): the engine tells the Dask workers to stop; the runs
    that finished are kept, the stopped ones are not (the same command computes them again)."""
    from forcectl.util import interrupt
    from forcectl.errors import StudyInterrupted, exit_status
    from forcectl.studies.study import load_study
    from forcectl.studies.sweep import read_table, run_study

    p = tmp_path / "s.yaml"
    # runs long enough (45 s simulated, a few tenths of a second each on the compiled loop) that the
    # others are still running or waiting when the first one arrives
    p.write_text("name: s\nbase: a465-paper\nset: ['timing.t_end=60']\n"
                 "axes:\n  controller.k_d: {values: [40.0, 50.0, 60.0, 70.0, 80.0, 90.0]}\n")
    st = load_study(p)
    first = []

    def stop(row):  # SIGTERM as the first run arrives
        first.append(row["key"])
        if len(first) == 1:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(StudyInterrupted) as info, interrupt.handlers():
        run_study(st, out=tmp_path / "s", workers=2, progress=False, on_result=stop)
    assert exit_status(info.value) == 143
    doc = json.loads((tmp_path / "s" / "study.json").read_text())
    assert doc["status"] == "interrupted" and doc["signal"] == "SIGTERM"
    status = list(read_table(tmp_path / "s")["status"])
    done = status.count("ok")
    assert 1 <= done < 6 and set(status) <= {"ok", "interrupted", "pending"}
    assert len(list((tmp_path / "s" / "parts").glob("*.parquet"))) == done  # only finished runs are kept
    res = run_study(st, out=tmp_path / "s", workers=1, progress=False)
    assert res.kept == done and res.computed == 6 - done and set(res.table["status"]) == {"ok"}


def test_interrupted_gains_map_keeps_finished_cells(tmp_path, monkeypatch, capsys):
    from forcectl.studies import gain_map as gm_mod
    from forcectl.cli.main import main

    real = gm_mod.simulate_cell
    calls = []

    def cell_then_signal(task):  # the signal arrives while the second cell runs
        calls.append(task)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(task)

    monkeypatch.setattr(gm_mod, "simulate_cell", cell_then_signal)
    out = tmp_path / "map"
    code = main(["gains", "map", "a465-paper", "--grid", "K_R=20", "--grid", "k_d=60,80,100", "--t-end", "15.5",
                 "--jobs", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 143, err
    import csv

    with open(out / "gains_map.csv") as f:
        status = [r["status"] for r in csv.DictReader(f)]
    assert status[0] in ("converged", "bounded") and status[1:] == ["interrupted", "interrupted"]
    assert len(calls) == 2  # the third cell was never started
    assert "1 of 3 cells finished" in err


def test_a_run_stopped_before_its_first_sample_writes_a_readable_folder(tmp_path, monkeypatch):
    from forcectl.util import interrupt
    from forcectl.errors import Interrupted

    monkeypatch.setattr(interrupt, "received", int(signal.SIGTERM))  # as if it arrived in the reference IK
    with pytest.raises(Interrupted) as info:
        run(scenario=load_scenario("a465-paper", ["timing.t_end=15.5"]), out=tmp_path / "r", figures=False)
    assert len(info.value.result.t) == 0 and info.value.result.status == "interrupted"
    back = Result.from_csv(tmp_path / "r" / "timeseries.csv")  # the header only
    assert len(back.t) == 0 and back["q"].shape == (0, 3)
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["meta"]["status"] == "interrupted"


def test_a_signal_does_not_outlive_its_command(tmp_path):
    """After a command was interrupted, the next run in the same process is not."""
    from forcectl.util import interrupt

    from forcectl.errors import Interrupted

    with pytest.raises(Interrupted), interrupt.handlers():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # the handler raises here (outside a deferred region)
    assert interrupt.received is None
    res = run(scenario=load_scenario("a465-paper", ["timing.t_end=15.1"]))
    assert res.status == "ok" and len(res.t) == 15
