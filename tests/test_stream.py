"""The time series streamed to disk (memory flat in the run length) and interruption by a real signal."""
from __future__ import annotations

import errno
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


# ---------------------------------------------------------------------- the writer on hand-written chunks
#: the columns of timeseries.csv for n = 3 joints and m = 1 constraint, written out by hand
_HEADER_N3_M1 = ("t q1 q2 q3 qd1 qd2 qd3 qhat1 qhat2 qhat3 qdot1 qdot2 qdot3 qdot_o1 qdot_o2 qdot_o3 x y z xd yd zd "
                 "lambda lambda_d phi tau1 tau2 tau3 lambda_meas Fx Fy Fz F_t Fdx Fdy Fdz q_meas1 q_meas2 q_meas3 "
                 "V norm_x").split()


def _hand_run(N, n=3, m=1, seed=0, T=0.01, t0=0.0):
    """A run of N samples with every signal of the CSV, random values (V a positive random walk)."""
    rng = np.random.default_rng(seed)
    t = t0 + T * np.arange(N)
    q = rng.normal(size=(N, n))
    sig = {"q": q, "qd": q + 0.01 * rng.normal(size=(N, n)), "qhat": q + 0.001 * rng.normal(size=(N, n)),
           "qdot": rng.normal(size=(N, n)), "x": rng.normal(size=(N, 3)), "tau": 10 * rng.normal(size=(N, n)),
           "lambda": 40 + rng.normal(size=(N, m)), "lambda_d": np.full((N, m), 40.0),
           "phi": 1e-5 * rng.normal(size=(N, m)), "lambda_meas": 40 + rng.normal(size=(N, m)),
           "F": rng.normal(size=(N, 3)), "F_t": np.abs(rng.normal(size=N)), "F_d": rng.normal(size=(N, 3)),
           "q_meas": q + 1e-4 * rng.normal(size=(N, n)),
           "V": np.exp(np.cumsum(rng.normal(-0.01, 0.03, size=N))), "norm_x": np.abs(rng.normal(size=N))}
    sig["qdot_o"] = sig["qdot"] + 0.01 * rng.normal(size=(N, n))
    sig["xd"] = sig["x"] + 0.001 * rng.normal(size=(N, 3))
    return t, sig


def _chunks(t, sig, borders):
    """The run cut at ``borders`` (row indices), as the loop hands it over."""
    edges = [0, *borders, len(t)]
    for a, b in zip(edges[:-1], edges[1:]):
        yield t[a:b], {k: v[a:b] for k, v in sig.items()}


def _csv_rows(path):
    import csv

    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(c) for c in r] for r in rows[1:]]


def _expected_rows(t, sig, n=3):
    """Row k of timeseries.csv for n = 3, m = 1, built column by column from the signals."""
    out = []
    for k in range(len(t)):
        s = {a: np.atleast_1d(v[k]) for a, v in sig.items()}
        out.append([t[k], *s["q"], *s["qd"], *s["qhat"], *s["qdot"], *s["qdot_o"], *s["x"], *s["xd"], *s["lambda"],
                    *s["lambda_d"], *s["phi"], *s["tau"], *s["lambda_meas"], *s["F"], *s["F_t"], *s["F_d"],
                    *s["q_meas"], *s["V"], *s["norm_x"]])
    return [[float(v) for v in r] for r in out]


def test_writer_streams_every_row_exactly_and_flushes_each_chunk(tmp_path):
    """Each chunk is on disk (flushed) when ``append`` returns, under the temporary name, with the header of the
    CSV layout and every value exact (read back with the csv module); ``finish`` renames it into place."""
    t, sig = _hand_run(23)
    path = tmp_path / "out" / "run" / "timeseries.csv"  # folders made as needed
    w = stream.TimeSeriesWriter(path, planned_rows=23)
    assert w.tmp.name == f".timeseries.tmp-{os.getpid()}.csv" and w.tmp.parent == path.parent
    expected = _expected_rows(t, sig)
    done = 0
    for tc, sc in _chunks(t, sig, [5, 6, 17]):
        w.append(tc, sc, {})
        done += len(tc)
        assert w.rows == done
        header, rows = _csv_rows(w.tmp)  # another reader sees the chunk now, not at close
        assert header == _HEADER_N3_M1 and rows == expected[:done]
        assert not path.exists()
    res = w.finish({"status": "interrupted"}, [{"t": 0.05, "kind": "contact"}], {})
    assert path.is_file() and not w.tmp.exists()
    assert _csv_rows(path) == (_HEADER_N3_M1, expected)
    # the number format of the CSV written at once (17 significant digits), byte for byte
    Result(t=t, signals=sig).to_csv(tmp_path / "whole.csv")
    assert path.read_bytes() == (tmp_path / "whole.csv").read_bytes()
    # a short run (stride 1) is the ordinary result, whole in memory, and says where its file is
    assert type(res) is Result and res.timeseries_path == path and res.status == "interrupted"
    assert res.events == [{"t": 0.05, "kind": "contact"}]
    np.testing.assert_array_equal(res.t, t)
    for k, v in sig.items():
        np.testing.assert_array_equal(res[k], v)
    w.abort()  # nothing open any more: no error


def test_writer_copies_the_loops_arrays(tmp_path):
    """The loop reuses its chunk buffers: what was appended stays as it was."""
    t, sig = _hand_run(6)
    keep_t, keep = t.copy(), {k: v.copy() for k, v in sig.items()}
    w = stream.TimeSeriesWriter(tmp_path / "ts.csv", planned_rows=6)
    w.append(t, sig, {})
    t[:] = -1.0
    for v in sig.values():
        v[...] = -1.0
    res = w.finish({}, [], {})
    np.testing.assert_array_equal(res.t, keep_t)
    for k in keep:
        np.testing.assert_array_equal(res[k], keep[k])


def test_rows_written_before_a_kill_9_are_in_the_file(tmp_path):
    """``direct=True`` (forcectl deploy): a process killed by SIGKILL right after an ``append`` leaves every
    row appended so far in ``timeseries.csv`` itself, exact."""
    t, sig = _hand_run(30, seed=3)
    path = tmp_path / "timeseries.csv"
    w = stream.TimeSeriesWriter(path, planned_rows=1000, direct=True)
    w.append(t[:7], {k: v[:7] for k, v in sig.items()}, {})
    pid = os.fork()
    if pid == 0:  # the child goes on with the same writer, then is killed without any clean-up
        try:
            w.append(t[7:20], {k: v[7:20] for k, v in sig.items()}, {})
        finally:
            os.kill(os.getpid(), signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
    header, rows = _csv_rows(path)
    assert header == _HEADER_N3_M1 and rows == _expected_rows(t[:20], {k: v[:20] for k, v in sig.items()})
    assert list(tmp_path.iterdir()) == [path]  # direct: no temporary name
    w.abort()


def test_long_run_keeps_every_strideth_row_and_streams_its_metrics(tmp_path, monkeypatch):
    """Past KEEP_ROWS samples the result keeps rows 0, s, 2s, … (s = ⌈N / KEEP_ROWS⌉, across chunk borders),
    reads the full arrays back from the file, and its metrics equal ``compute_metrics`` of the whole run."""
    monkeypatch.setattr(stream, "KEEP_ROWS", 10)
    N = 47
    t, sig = _hand_run(N, seed=1)
    meta = {"metrics_from": float(t[12]), "plot_window": (float(t[9]), float(t[-1])), "status": "ok"}
    w = stream.TimeSeriesWriter(tmp_path / "ts.csv", planned_rows=N, v_tolerance=0.02)
    assert w.stride == 5
    for tc, sc in _chunks(t, sig, [3, 11, 12, 31]):
        w.append(tc, sc, meta)
    events = [{"t": 0.1, "kind": "force_control"}]
    res = w.finish(dict(meta), events, {})
    assert isinstance(res, stream.StreamedResult) and res.path == tmp_path / "ts.csv"
    assert res.events == events and res.preview.events == events and res.preview.meta is res.meta
    assert res.preview.status == "ok" and res.metrics["status"] == "ok"
    assert res.meta["samples"] == N and res.meta["preview_stride"] == 5 and res.timeseries_path == res.path
    np.testing.assert_array_equal(res.preview.t, t[::5])
    for k, v in sig.items():
        np.testing.assert_array_equal(res.preview[k], v[::5])
    assert res._full is None  # nothing read back yet
    np.testing.assert_array_equal(res.t, t)
    np.testing.assert_array_equal(res["tau"], sig["tau"])
    assert res.signals["V"].shape == (N,)
    assert repr(res) == f"StreamedResult({res.path}, status='ok', samples={N})"
    ref = compute_metrics(Result(t=t, signals=sig, meta=meta), v_tolerance=0.02)
    assert set(res.metrics) == set(ref)
    for k, v in ref.items():
        assert _close(v, res.metrics[k]), (k, v, res.metrics[k])
    assert res.metrics["V_increase_tolerance"] == "dV > 0.02*max(V,1e-12) + 1e-15"
    assert 0 < res.metrics["V_increase_fraction"] < 1 and 0 < res.metrics["V_transient_increase_fraction"] < 1


@pytest.mark.parametrize("seed", range(6))
def test_streaming_metrics_equal_compute_metrics_for_any_chunking(seed):
    """A property over generated runs: random length, joints, constraints (m = 0, 1, 2), transient end, force
    window, chunk borders, NaN in q̇_o or V: every key and value of ``compute_metrics``, also with the
    window of the metrics at the first sample (no transient) or past the force window's start."""
    rng = np.random.default_rng(100 + seed)
    N, n, m = int(rng.integers(8, 60)), int(rng.integers(1, 4)), int(seed % 3)
    t, sig = _hand_run(N, n=n, m=m, seed=seed, t0=float(rng.uniform(-1, 1)))
    if seed == 1:
        sig["qdot_o"][N // 2, 0] = np.nan  # the velocity error is then not reported
    if seed == 4:
        sig["V"][N - 2] = np.inf  # nor the V figures
    if seed == 5:
        sig["phi"][: N // 3, 0] = np.nan  # rows of φ that are NaN are left out of max |φ|
    i_from = 0 if seed == 2 else int(rng.integers(1, N - 2))
    i_force = int(rng.integers(0, N - 1))
    meta = {"metrics_from": float(t[i_from]) if seed != 3 else None, "plot_window": (float(t[i_force]), 99.0)}
    if seed == 3:
        del meta["metrics_from"], meta["plot_window"]  # the defaults: the first sample
    borders = sorted(set(rng.integers(1, N, size=int(rng.integers(0, 6))).tolist()))
    sm = stream.StreamingMetrics(meta, v_tolerance=0.01)
    for tc, sc in _chunks(t, sig, borders):
        sm.update(tc, sc)
    sm.update(t[:0], {k: v[:0] for k, v in sig.items()})  # an empty chunk changes nothing
    got = sm.result("ok")
    ref = compute_metrics(Result(t=t, signals=sig, meta={**meta, "status": "ok"}), v_tolerance=0.01)
    if seed == 3:
        ref = compute_metrics(Result(t=t, signals=sig, meta={"status": "ok"}), v_tolerance=0.01)
    assert set(got) == set(ref), set(got) ^ set(ref)
    for k, v in ref.items():
        assert _close(v, got[k]), (k, v, got[k])


def test_metrics_streamed_per_sample_against_their_definitions():
    """Two joints, one constraint, rows of one sample each: the values by hand."""
    t = np.array([0.0, 1.0, 2.0, 3.0])
    z = np.zeros((4, 2))
    sig = {"q": np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 3.0], [1.0, 1.0]]), "qd": z, "qhat": z, "qdot": z,
           "qdot_o": np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
           "x": np.zeros((4, 3)), "xd": np.array([[0, 0, 0], [0, 0, 0], [3.0, 4.0, 0], [0, 0, 0]]),
           "lambda": np.array([[1.0], [2.0], [5.0], [3.0]]), "lambda_d": np.full((4, 1), 3.0),
           "phi": np.array([[-9.0], [0.5], [-0.25], [0.1]]),
           "tau": np.array([[1.0, -1.0], [-2.0, 0.0], [4.0, 0.0], [0.0, -6.0]]),
           "V": np.array([8.0, 4.0, 4.5, 2.0])}
    sm = stream.StreamingMetrics({"metrics_from": 1.0, "plot_window": (1.0, 3.0)}, v_tolerance=0.1)
    for k in range(4):
        sm.update(t[k:k + 1], {a: v[k:k + 1] for a, v in sig.items()})
    got = sm.result("diverged")
    # samples 1, 2, 3: q̃ = q, z = q (q̂ = 0)
    assert got["t_from"] == 1.0 and got["samples"] == 3 and got["status"] == "diverged"
    assert got["rms_q_tilde"] == pytest.approx(math.sqrt((4 + 9 + 1 + 1) / 6))
    assert got["max_q_tilde"] == 3.0 and got["max_z"] == 3.0
    assert got["rms_q_tilde_per_joint"] == pytest.approx([math.sqrt(5 / 3), math.sqrt(10 / 3)])
    assert got["rms_z_per_joint"] == pytest.approx([math.sqrt(5 / 3), math.sqrt(10 / 3)])
    assert got["rms_cartesian_error"] == pytest.approx(math.sqrt(25 / 3)) and got["max_cartesian_error"] == 5.0
    assert got["rms_cartesian_error_xyz"] == pytest.approx([math.sqrt(3.0), math.sqrt(16 / 3), 0.0])
    assert got["rms_velocity_error"] == pytest.approx(math.sqrt(2 / 6))
    assert got["rms_delta_lambda"] == pytest.approx(math.sqrt((1 + 4 + 0) / 3)) and got["max_delta_lambda"] == 2.0
    assert got["max_abs_phi"] == 0.5  # from t = 1 on: the −9 before force control is left out
    assert got["peak_torque"] == 6.0
    assert got["torque_variation_per_s"] == pytest.approx((6 + 0 + 4 + 6) / 2.0)  # |Δτ| of rows 1→2→3 over 2 s
    assert got["V_increase_fraction"] == pytest.approx(1 / 2)  # 4 → 4.5 (> 0.1·4), 4.5 → 2
    assert got["V_max_increase"] == 0.5 and got["V_max_relative_increase"] == pytest.approx(0.125)
    assert got["V_final"] == 2.0 and got["V_decay"] == pytest.approx(4.5 / 8.0)
    assert "V_transient_increase_fraction" not in got  # one sample before t = 1: no pair


def test_streaming_metrics_of_no_sample_after_the_transient_and_metrics_of():
    """A run stopped before ``metrics_from``: the streamed metrics say so; ``metrics_of`` then reads the
    file back and reports the whole run (as ``compute_metrics``), with the result's status."""
    t, sig = _hand_run(9, seed=7)
    sm = stream.StreamingMetrics({"metrics_from": 50.0})
    sm.update(t, sig)
    assert sm.result("interrupted") == {"t_from": 50.0, "samples": 0, "note": "no samples after the transient",
                                        "status": "interrupted"}
    assert stream.StreamingMetrics({}).result("ok") == {"t_from": 0.0, "samples": 0,
                                                        "note": "no samples after the transient", "status": "ok"}


def test_metrics_of_a_streamed_and_an_ordinary_result(tmp_path, monkeypatch):
    monkeypatch.setattr(stream, "KEEP_ROWS", 4)
    t, sig = _hand_run(9, seed=8)
    # stopped before its metrics window: the streamed metrics are empty, metrics_of computes them from the file
    meta = {"metrics_from": 50.0, "status": "interrupted"}
    w = stream.TimeSeriesWriter(tmp_path / "a.csv", planned_rows=100)
    w.append(t, sig, meta)
    res = w.finish(dict(meta), [], {})
    assert res.metrics["samples"] == 0
    m = stream.metrics_of(res, v_tolerance=0.05)
    ref = compute_metrics(Result(t=t, signals=sig, meta=dict(meta)), v_tolerance=0.05)
    assert m["samples"] == 9 and set(m) == set(ref) and all(_close(ref[k], m[k]) for k in ref)
    assert m["status"] == "interrupted"
    # a streamed result with metrics: those, with the status of its meta now
    w = stream.TimeSeriesWriter(tmp_path / "b.csv", planned_rows=100)
    w.append(t, sig, {})
    res = w.finish({"status": "ok"}, [], {})
    res.meta["status"] = "diverged"
    m = stream.metrics_of(res)
    assert m["status"] == "diverged" and m["samples"] == 9 and m["rms_z"] == res.metrics["rms_z"]
    assert res.metrics["status"] == "ok"  # a copy: the result's own dict is not changed
    # an ordinary result: compute_metrics with the tolerance given
    r = Result(t=t, signals=sig, meta={"metrics_from": float(t[2])})
    assert stream.metrics_of(r, v_tolerance=0.3) == compute_metrics(r, v_tolerance=0.3)


def test_a_run_with_no_row_leaves_a_header_only_file(tmp_path, monkeypatch):
    """``finish`` before any chunk: the header of the signals' widths, and an empty result of those widths."""
    widths = {"q": (3,), "qd": (3,), "qhat": (3,), "qdot": (3,), "qdot_o": (3,), "x": (3,), "xd": (3,),
              "lambda": (1,), "lambda_d": (1,), "phi": (1,), "tau": (3,), "lambda_meas": (1,), "F": (3,),
              "F_t": (), "F_d": (3,), "q_meas": (3,), "V": (), "norm_x": ()}
    w = stream.TimeSeriesWriter(tmp_path / "ts.csv", planned_rows=10)
    res = w.finish({"status": "interrupted"}, [], widths)
    assert (tmp_path / "ts.csv").read_text() == ",".join(_HEADER_N3_M1) + "\n"
    assert len(res.t) == 0 and res["q"].shape == (0, 3) and res["V"].shape == (0,)
    # the long-run path too (stride > 1): an empty preview and metrics that say there was no sample
    monkeypatch.setattr(stream, "KEEP_ROWS", 2)
    w = stream.TimeSeriesWriter(tmp_path / "ts2.csv", planned_rows=10)
    res = w.finish({"status": "interrupted"}, [], widths)
    assert isinstance(res, stream.StreamedResult) and res.meta["samples"] == 0
    assert res.metrics == {"t_from": 0.0, "samples": 0, "note": "no samples after the transient",
                           "status": "interrupted"}
    assert len(res.preview.t) == 0 and res.preview["tau"].shape == (0, 3)
    assert (tmp_path / "ts2.csv").read_text() == ",".join(_HEADER_N3_M1) + "\n"
    w.abort()  # the file of the empty run is closed: nothing to do


def test_a_file_that_cannot_be_written_is_an_output_error_naming_it(tmp_path):
    from forcectl.errors import OutputError

    t, sig = _hand_run(3)
    (tmp_path / "file").write_text("x")
    path = tmp_path / "file" / "ts.csv"  # under a file: the folder cannot be made
    w = stream.TimeSeriesWriter(path, planned_rows=3)
    with pytest.raises(OutputError) as info:
        w.append(t, sig, {})
    assert str(info.value) == f"cannot write {path}: {os.strerror(errno.EEXIST)}" and info.value.path == path
    # the rename into place fails: a folder is where the file goes
    path = tmp_path / "d" / "ts.csv"
    w = stream.TimeSeriesWriter(path, planned_rows=3)
    w.append(t, sig, {})
    path.mkdir()
    (path / "x").write_text("keep")
    with pytest.raises(OutputError) as info:
        w.finish({}, [], {})
    assert str(info.value) == f"cannot write {path}: {os.strerror(errno.EISDIR)}" and info.value.path == path
    assert w.tmp.is_file()  # the rows are kept under the temporary name


def test_abort_closes_the_file_and_keeps_its_rows(tmp_path):
    t, sig = _hand_run(4)
    w = stream.TimeSeriesWriter(tmp_path / "ts.csv", planned_rows=4)
    w.append(t, sig, {})
    fh = w._fh
    w.abort()
    assert fh.closed and w._fh is None
    assert _csv_rows(w.tmp)[1] == _expected_rows(t, sig)


def test_stride_two_keeps_every_other_row_and_a_missing_status_is_ok(tmp_path, monkeypatch):
    monkeypatch.setattr(stream, "KEEP_ROWS", 10)
    t, sig = _hand_run(20, seed=4)
    w = stream.TimeSeriesWriter(tmp_path / "ts.csv", planned_rows=20)
    assert w.stride == 2
    for tc, sc in _chunks(t, sig, [5, 9]):
        w.append(tc, sc, {})
    res = w.finish({"scenario": "x"}, [], {})
    np.testing.assert_array_equal(res.preview.t, t[::2])
    assert res.metrics["status"] == "ok" and res.metrics["samples"] == 20 and res.status == "ok"
    assert stream.TimeSeriesWriter(tmp_path / "u.csv", planned_rows=21).stride == 3
    assert stream.TimeSeriesWriter(tmp_path / "u.csv", planned_rows=10).stride == 1
    assert stream.TimeSeriesWriter(tmp_path / "u.csv", planned_rows=0).stride == 1


def test_streamed_metrics_at_the_ties_of_their_windows_and_tolerances():
    """Samples at t_from − 1e-12 and at plot_window[0] − 1e-12 exactly are inside their windows; an increase
    of V by exactly its tolerance is not counted; under V = 1e-12 the tolerance is that of 1e-12; each step's
    tolerance follows its own V (V far from 1); for any chunk borders — by hand and as compute_metrics."""
    tf = 0.5 + 1e-12
    assert tf - 1e-12 == 0.5
    tol = 0.5 * 1e-12 + 1e-15  # the tolerance at V = 0 (v_tolerance 0.5)
    t = np.round(np.arange(14) * 0.1, 12)
    N = len(t)
    _, sig = _hand_run(N, seed=5)
    # transient t = 0 … 0.4: 0 → tol (not), tol → 1e-6 (counted), 1e-6 → 4 (counted), 4 → 5 (not: 1 < 0.5·4)
    # from t = 0.5 on: 4e3 → 6e3 and 6e3 → 9e3 exactly at 0.5·V (not), 9e3 → 9e3, 9e3 → 20e3 (counted),
    # 20e3 → 0, 0 → tol (not), tol → 5e2 (counted), 5e2 → 5e2
    sig["V"] = np.array([0.0, tol, 1e-6, 4.0, 5.0, 4e3, 6e3, 9e3, 9e3, 20e3, 0.0, tol, 5e2, 5e2])
    sig["phi"][:, 0] = [5.0, 5.0, 5.0, 5.0, 7e-4, 1e-4, 2e-4, -3e-4, 0, 0, 0, 0, 0, 0]
    meta = {"metrics_from": tf, "plot_window": (0.4 + 1e-12, 2.0)}
    assert meta["plot_window"][0] - 1e-12 == 0.4
    for borders in ([], [5], [1, 2, 3, 4, 8], list(range(1, N))):
        sm = stream.StreamingMetrics(meta, v_tolerance=0.5)
        for tc, sc in _chunks(t, sig, borders):
            sm.update(tc, sc)
        got = sm.result("ok")
        ref = compute_metrics(Result(t=t, signals=sig, meta=meta), v_tolerance=0.5)
        assert set(got) == set(ref) and all(_close(ref[k], got[k]) for k in ref), borders
        assert got["samples"] == 9 and got["t_from"] == tf
        assert got["V_transient_increase_fraction"] == 2 / 4
        assert got["V_increase_fraction"] == 2 / 8
        assert got["max_abs_phi"] == 7e-4  # t = 0.4 is in the force window, t = 0.3 not
        assert got["V_max_increase"] == 11e3 and got["V_final"] == 5e2
        assert "V_decay" not in got  # V = 0 at the first sample: no decay ratio


def test_non_finite_values_in_a_later_chunk_drop_their_metrics():
    t, sig = _hand_run(30, seed=6)
    sig["V"][25] = np.nan
    sig["qdot_o"][27, 1] = np.inf
    sm = stream.StreamingMetrics({"metrics_from": float(t[5])})
    for tc, sc in _chunks(t, sig, [10, 20]):
        sm.update(tc, sc)
    got = sm.result("ok")
    ref = compute_metrics(Result(t=t, signals=sig, meta={"metrics_from": float(t[5])}))
    assert "V_increase_fraction" not in got and "V_final" not in got and "rms_velocity_error" not in got
    assert set(got) == set(ref)


def test_metrics_of_a_streamed_result_reads_the_file_only_when_it_must(tmp_path):
    """Its metrics are in memory: with the file gone they are still there; a streamed result without metrics
    but with samples has them computed from the file; one with neither reports what it has."""
    t, sig = _hand_run(12, seed=9)
    path = tmp_path / "ts.csv"
    Result(t=t, signals=sig).to_csv(path)
    preview = Result(t=t[::3], signals={k: v[::3] for k, v in sig.items()})
    res = stream.StreamedResult(path, {"samples": 12, "status": "ok"}, [], {}, preview)
    m = stream.metrics_of(res, v_tolerance=0.1)
    ref = compute_metrics(Result(t=t, signals=sig), v_tolerance=0.1)
    assert set(m) == set(ref) and all(_close(ref[k], m[k]) for k in ref)
    kept = {"samples": 4, "rms_z": 1.5, "status": "running"}
    res = stream.StreamedResult(path, {"samples": 12, "status": "ok"}, [], kept, preview)
    path.unlink()
    assert stream.metrics_of(res) == {"samples": 4, "rms_z": 1.5, "status": "ok"}
    empty = {"t_from": 0.0, "samples": 0, "note": "no samples after the transient", "status": "x"}
    res = stream.StreamedResult(path, {"status": "interrupted"}, [], empty, preview)
    assert stream.metrics_of(res) == {**empty, "status": "interrupted"}


def test_streamed_metrics_of_few_samples_and_runs_that_start_or_end_at_zero():
    """Two samples after the transient: TV(τ)/s and the V figures are reported, one: neither; a run starting or
    ending at t = 0 has its span from its own times; one transient pair gives the transient fraction; a first V
    that is not finite gives no decay ratio; φ NaN on every row of the force window: max |φ| is NaN — all as
    compute_metrics of the same run, for any chunk borders."""
    cases = []
    _, sig = _hand_run(6, seed=11)
    t = np.array([-0.5, -0.4, -0.3, -0.2, -0.1, 0.0])  # the last sample at t = 0
    cases.append((t, sig, {"metrics_from": -0.2}))
    t, sig = _hand_run(6, seed=12)  # from t = 0, no transient
    cases.append((t, sig, {"metrics_from": 0.0}))
    t, sig = _hand_run(5, seed=13)  # three transient samples, the first V not finite (one pair), two after
    sig["V"][0] = np.inf
    cases.append((t, sig, {"metrics_from": float(t[3])}))
    t, sig = _hand_run(5, seed=14)  # one sample after the transient
    cases.append((t, sig, {"metrics_from": float(t[4])}))
    t, sig = _hand_run(7, seed=15)
    sig["phi"][:] = np.nan
    cases.append((t, sig, {"metrics_from": float(t[1]), "plot_window": (float(t[3]), 1.0)}))
    t, sig = _hand_run(7, seed=16)  # the force window after the run: no φ row at all
    cases.append((t, sig, {"metrics_from": float(t[1]), "plot_window": (5.0, 6.0)}))
    for i, (t, sig, meta) in enumerate(cases):
        ref = compute_metrics(Result(t=t, signals=sig, meta=meta))
        for borders in ([], [1], list(range(1, len(t)))):
            sm = stream.StreamingMetrics(meta)
            for tc, sc in _chunks(t, sig, borders):
                sm.update(tc, sc)
            got = sm.result("ok")
            assert set(got) == set(ref), (i, set(got) ^ set(ref))
            assert all(_close(ref[k], got[k]) for k in ref), (i, borders)
        if i in (0, 1):
            span = float(t[-1] - max(t[0], meta["metrics_from"]))
            sel = t >= meta["metrics_from"] - 1e-12
            assert got["torque_variation_per_s"] == pytest.approx(np.abs(np.diff(sig["tau"][sel], axis=0)).sum() / span)
        if i == 2:
            assert "V_decay" not in got and got["V_transient_increase_fraction"] in (0.0, 1.0)
            assert "torque_variation_per_s" in got and "V_increase_fraction" in got
        if i == 3:
            assert got["samples"] == 1 and "torque_variation_per_s" not in got and "V_increase_fraction" not in got
        if i in (4, 5):
            assert math.isnan(got["max_abs_phi"])
