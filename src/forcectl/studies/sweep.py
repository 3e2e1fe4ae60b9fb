"""Run a :class:`~forcectl.studies.study.Study` on the engine; one Parquet table, resumable.

Folder layout of a study (``runs/<study name>/`` by default)::

    study.yaml             the study file as given
    runs.parquet           one row per run (below), in run order
    scenarios/<key>.yaml   every run's fully resolved scenario (``forcectl run`` re-runs it alone)
    parts/<key>.parquet    every finished run's result, written as it arrives (the resume state)
    timeseries/<key>.parquet   with ``timeseries: true``: the run's time series, columnar
    study.json             status (complete / interrupted), counts, wall time, engine

Columns of ``runs.parquet``: ``run`` (index), ``key`` (content hash of the resolved scenario),
one column per axis (``path[i]`` for a vector axis), ``status`` (ok | diverged | failed |
interrupted | pending; interrupted: stopped by a signal part-way, computed again by the next
session), ``divergence_time``, ``divergence_quantity``, ``divergence_value``, ``divergence_hint``
(diverged runs: when, what and the likely cause), ``error`` (failed runs: the exception), ``wall_s``
(the run's own wall time on its worker), ``computed_in`` (the session id of the invocation that
computed it), every scalar metric of :func:`~forcectl.results.result.compute_metrics`, ``scenario_file``
and ``scenario`` (the YAML text).

Resuming: the finished runs are those with a readable ``parts/<key>.parquet`` (written to a
temporary name and renamed, so a killed study never leaves a half-written one). Running the same
command again submits only the others; runs with the same content are computed once. The table
is rebuilt from the parts in run order, so it is the same whatever the number of workers and
however often the study was interrupted (``wall_s`` and ``computed_in`` aside).
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from forcectl.errors import DivergenceError, Interrupted, StudyInterrupted
from forcectl.studies.study import Study, read_table  # noqa: F401  (read_table: re-exported)

__all__ = ["run_study", "run_one", "study_key", "StudyResult", "read_table", "rerun_series", "RESULT_COLUMNS"]

#: result columns after the axis columns, before the metrics
RESULT_COLUMNS = ["status", "divergence_time", "divergence_quantity", "divergence_value", "divergence_hint",
                  "error", "wall_s", "computed_in"]
_SKIP_METRICS = {"status", "samples"}


def _scalar_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in metrics.items():
        if k in _SKIP_METRICS or isinstance(v, (str, list, dict, tuple)) or v is None:
            continue
        if isinstance(v, (bool, np.bool_)):
            out[k] = float(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[k] = float(v)
    return out


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Simulate one run on a worker: ``task`` holds ``key``, ``scenario`` (a resolved mapping) and
    ``timeseries`` (bool). Never raises for a run that fails: the failure is its result."""
    from forcectl.sim.experiment import run
    from forcectl.scenario import Scenario

    t0 = time.perf_counter()
    out: dict[str, Any] = {"key": task["key"], "status": "ok", "divergence_time": math.nan,
                           "divergence_quantity": None, "divergence_value": math.nan, "divergence_hint": None,
                           "error": None, "metrics": {}, "timeseries": None}
    res = None
    try:
        sc = Scenario.from_dict(task["scenario"], task["key"])
        try:
            res = run(scenario=sc, figures=False)
        except DivergenceError as exc:
            res = exc.result
            out.update(status="diverged", divergence_time=float(exc.time), divergence_quantity=str(exc.quantity),
                       divergence_value=float(exc.value), divergence_hint=str(exc.hint))
    except Interrupted as exc:  # SIGINT / SIGTERM: not finished, so not kept (the next session runs it again)
        out.update(status="interrupted", error=str(exc), wall_s=time.perf_counter() - t0)
        return out
    except Exception as exc:  # a run that cannot be built or crashes is a row, not a dead study
        out.update(status="failed", error=f"{type(exc).__name__}: {exc}".strip())
        tb = traceback.extract_tb(exc.__traceback__)
        if tb and not out["error"].startswith(("ScenarioError", "UnreachableError", "StudyError")):
            f = tb[-1]
            out["error"] += f" (at {Path(f.filename).name}:{f.lineno})"
        res = None
    if res is not None:
        out["metrics"] = _scalar_metrics(res.metrics)
        if task.get("timeseries"):
            out["timeseries"] = {k: np.asarray(v) for k, v in res.columns().items()}
    out["wall_s"] = time.perf_counter() - t0
    return out


@dataclass
class StudyResult:
    """What :func:`run_study` did: the table, the folder and the counts."""

    study: Study
    folder: Path
    table: Any  # pandas.DataFrame
    computed: int
    kept: int
    wall_s: float
    engine: str
    interrupted: bool = False
    counts: dict[str, int] = field(default_factory=dict)

    def to_pandas(self):
        return self.table


def _atomic_write_table(table: Any, path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def _write_part(folder: Path, res: dict[str, Any], session: str) -> dict[str, Any]:
    import pyarrow as pa

    row = {"key": res["key"]}
    for c in RESULT_COLUMNS:
        row[c] = res.get(c)
    row["computed_in"] = session
    row["metrics_json"] = json.dumps(res.get("metrics") or {})
    schema = pa.schema([("key", pa.string()), ("status", pa.string()), ("divergence_time", pa.float64()),
                        ("divergence_quantity", pa.string()), ("divergence_value", pa.float64()),
                        ("divergence_hint", pa.string()), ("error", pa.string()), ("wall_s", pa.float64()),
                        ("computed_in", pa.string()), ("metrics_json", pa.string())])
    _atomic_write_table(pa.Table.from_pylist([row], schema=schema), folder / "parts" / f"{res['key']}.parquet")
    ts = res.get("timeseries")
    if ts:
        _atomic_write_table(pa.table({k: pa.array(v) for k, v in ts.items()}),
                            folder / "timeseries" / f"{res['key']}.parquet")
    return row


def _read_parts(folder: Path) -> dict[str, dict[str, Any]]:
    import pyarrow.parquet as pq

    done: dict[str, dict[str, Any]] = {}
    d = folder / "parts"
    if not d.is_dir():
        return done
    for p in sorted(d.glob("*.parquet")):
        try:
            rows = pq.read_table(p).to_pylist()
        except Exception:  # unreadable: computed again
            continue
        if rows and rows[0].get("key") == p.stem:
            done[p.stem] = rows[0]
    return done


def _table(study: Study, parts: dict[str, dict[str, Any]], folder: Path, stopped: frozenset[str] = frozenset()):
    import pandas as pd

    rows = []
    metric_names: list[str] = []
    seen: set[str] = set()
    decoded: dict[str, dict[str, float]] = {}
    for k, part in parts.items():
        m = json.loads(part.get("metrics_json") or "{}")
        decoded[k] = m
    for run in study.runs:
        for name in decoded.get(run.key, {}):
            if name not in seen:
                seen.add(name)
                metric_names.append(name)
    for run in study.runs:
        row: dict[str, Any] = {"run": run.index, "key": run.key}
        row.update(study.axis_row(run))
        part = parts.get(run.key)
        if part is None:
            row.update({c: None for c in RESULT_COLUMNS})
            row["status"] = "interrupted" if run.key in stopped else "pending"
        else:
            row.update({c: part.get(c) for c in RESULT_COLUMNS})
        m = decoded.get(run.key, {})
        for name in metric_names:
            row[name] = m.get(name, math.nan)
        row["scenario_file"] = f"scenarios/{run.key}.yaml"
        row["scenario"] = run.yaml
        rows.append(row)
    df = pd.DataFrame(rows)
    for c in ("divergence_time", "divergence_value", "wall_s", *metric_names):
        if c in df:
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    return df


def run_study(study: Study, *, out: str | Path | None = None, scheduler: str | None = None,
              workers: int | None = None, timeseries: bool | None = None, progress: bool = True,
              on_result: Callable[[dict[str, Any]], None] | None = None) -> StudyResult:
    """Run every run of ``study`` not already finished in ``out``; write the table.

    Parameters
    ----------
    study
        A :class:`~forcectl.studies.study.Study` (:func:`~forcectl.studies.study.load_study`).
    out
        The study folder (default ``runs/<study name>``); finished runs found there are kept.
    scheduler, workers
        Passed to :class:`~forcectl.studies.engine.Engine` (default: a local cluster on every core).
    timeseries
        Keep each run's time series (default: the study's ``timeseries``).
    progress
        Live progress on stderr.
    on_result
        Called with every finished run's part row, in completion order (tests, custom displays).

    Raises
    ------
    OutputError
        The folder cannot be used: a file, not writable, in use by another process, or holding
        anything but this study (another command's output, a study with other runs, other files).
    StudyInterrupted
        On SIGINT / SIGTERM (or Ctrl-C through the API), after writing the table (the stopped runs
        ``interrupted``, the ones not started ``pending``) and ``study.json``; ``signum`` holds the signal.
    """
    from forcectl.util import outdir

    folder = Path(out) if out is not None else Path("runs") / study.name
    owned = not outdir.held(folder)
    if owned:  # checked and locked (the command line has done it already): this study resumes, nothing else mixes in
        outdir.prepare(folder, key=study_key(study), command="forcectl sweep", explicit=out is not None,
                       resume=True)
    try:
        return _run_study(study, folder, scheduler, workers, timeseries, progress, on_result, owned)
    finally:
        if owned:
            outdir.release(folder)


def study_key(study: Study) -> str:
    """The key of a study folder's marker (:mod:`forcectl.util.outdir`): the content keys of its runs, in
    order. The same study resumes in its folder; a study with other runs is another study."""
    from forcectl.util import outdir

    return outdir.command_key("sweep", *(r.key for r in study.runs))


def _run_study(study: Study, folder: Path, scheduler: str | None, workers: int | None, timeseries: bool | None,
               progress: bool, on_result: Callable[[dict[str, Any]], None] | None, owned: bool) -> StudyResult:
    from forcectl.studies.engine import Engine, Progress, SchedulerLost

    (folder / "parts").mkdir(parents=True, exist_ok=True)
    (folder / "scenarios").mkdir(exist_ok=True)
    keep_ts = study.spec.timeseries if timeseries is None else bool(timeseries)
    if keep_ts:
        (folder / "timeseries").mkdir(exist_ok=True)
    if study.source and Path(study.source).is_file():
        (folder / "study.yaml").write_text(Path(study.source).read_text())
    else:
        import yaml

        (folder / "study.yaml").write_text(yaml.safe_dump(study.spec.model_dump(mode="json"), sort_keys=False))
    for run in study.runs:
        p = folder / "scenarios" / f"{run.key}.yaml"
        if not p.exists():
            p.write_text(run.yaml)
    parts = _read_parts(folder)
    todo: dict[str, dict[str, Any]] = {}
    for run in study.runs:
        if run.key not in parts and run.key not in todo:
            todo[run.key] = {"key": run.key, "scenario": run.scenario, "timeseries": keep_ts}
    n_keys = len({r.key for r in study.runs})
    kept = n_keys - len(todo)
    session = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
    prog = Progress(n_keys, label=f"sweep {study.name}", skipped=kept, enabled=progress)
    t0 = time.perf_counter()
    interrupted: int | None = None  # the signal (SIGINT: Ctrl-C through the API) that stopped the study
    stopped: set[str] = set()  # runs stopped part-way (not kept: the next session computes them)
    lost: Exception | None = None
    engine_desc = "nothing to run"
    computed = 0
    if todo:
        tasks = list(todo.values())
        eng = Engine(scheduler, workers if workers is not None else (None if scheduler else
                                                                       min(os.cpu_count() or 1, len(tasks))))
        try:
            with eng:
                engine_desc = eng.describe()
                prog.t0 = time.perf_counter()  # the rate and ETA count from the first submission
                if progress:
                    import sys

                    print(f"sweep {study.name}: {len(study.runs)} runs ({kept} finished before, {len(tasks)} to "
                          f"compute) on {engine_desc}; results in {folder}", file=sys.stderr)
                it = eng.as_completed(run_one, tasks, keys=[f"forcectl-run-{t['key']}" for t in tasks])
                try:
                    for i, res, err in it:
                        if err is None and res["status"] == "interrupted":
                            stopped.add(res["key"])
                            continue
                        if err is not None:  # the engine could not run it (its workers kept dying)
                            res = {"key": tasks[i]["key"], "status": "failed", "error": f"{type(err).__name__}: {err}",
                                   "divergence_time": math.nan, "divergence_value": math.nan, "wall_s": math.nan,
                                   "metrics": {}}
                        row = _write_part(folder, res, session)
                        parts[res["key"]] = row
                        computed += 1
                        prog.update(res["status"])
                        if on_result is not None:
                            on_result(row)
                finally:
                    it.close()
                interrupted = eng.interrupted
        except KeyboardInterrupt:
            interrupted = int(signal.SIGINT)
        except Interrupted as exc:  # a second signal, or one while the cluster started
            interrupted = exc.signum
        except SchedulerLost as exc:  # not the runs' fault: they stay pending and the same command runs them
            lost = exc
    prog.close()
    wall = time.perf_counter() - t0
    from forcectl.util import interrupt

    with interrupt.deferred():  # the table and study.json are written whatever arrives now
        parts = _read_parts(folder)
        table = _table(study, parts, folder, frozenset(stopped))
        import pyarrow as pa

        _atomic_write_table(pa.Table.from_pandas(table, preserve_index=False), folder / "runs.parquet")
        counts = {s: int((table["status"] == s).sum()) for s in ("ok", "diverged", "failed", "interrupted", "pending")}
        doc = {"study": study.name, "status": "interrupted" if interrupted or lost else "complete",
               "runs": len(study.runs), "counts": counts, "computed_this_session": computed, "kept_from_before": kept,
               "session": session, "wall_s": wall, "engine": engine_desc}
        if interrupted:
            doc["signal"] = interrupt.signal_name(interrupted)
        if lost is not None:
            doc["reason"] = str(lost)
        from forcectl.util.atomic import write_text

        write_text(folder / "study.json", json.dumps(doc, indent=2))
    if lost is not None:
        done = len(study.runs) - counts["pending"] - counts["interrupted"]
        raise SchedulerLost(f"{lost}: {done} of {len(study.runs)} runs finished and kept in {folder}; "
                            f"run the same command again (with a scheduler that is up) to continue")
    if interrupted:
        raise StudyInterrupted(len(study.runs) - counts["pending"] - counts["interrupted"], len(study.runs), folder,
                               signum=interrupted)
    if owned:
        from forcectl.util import outdir

        outdir.finish(folder)
    return StudyResult(study=study, folder=folder, table=table, computed=computed, kept=kept, wall_s=wall,
                       engine=engine_desc, counts=counts)


def rerun_series(scenario_file: str | Path) -> dict[str, np.ndarray]:
    """The time series of a study's run computed again from its saved scenario file (the partial
    series of a run that diverges): what a study report draws for a worst run whose series was not kept."""
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import run

    sc = load_scenario(Path(scenario_file))
    try:
        r = run(scenario=sc, figures=False)
    except DivergenceError as exc:
        r = exc.result
    return r.columns()
