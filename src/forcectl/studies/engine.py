"""The one execution engine of every multi-run command: Dask (``dask.distributed``).

``forcectl sweep``, ``forcectl gains map`` and ``forcectl compare`` hand their runs to
:class:`Engine`. By default it starts a :class:`distributed.LocalCluster` of one single-threaded
worker process per local core; with ``scheduler`` (``--scheduler ADDRESS``, or Dask's own
configuration key ``scheduler-address``, e.g. the environment variable ``DASK_SCHEDULER_ADDRESS``)
it connects to an existing cluster instead. ``workers=1`` without a scheduler runs the tasks in
this process, one after another (no cluster: debugging, tiny jobs, tests of the pipeline itself).

Fault tolerance is Dask's: a task whose worker dies is rescheduled on another worker (up to
``distributed.scheduler.allowed-failures`` times, then reported here as failed). A lost scheduler
is not a task failure: :meth:`Engine.as_completed` raises :class:`SchedulerLost` (what finished
has been delivered; the caller keeps it and can run the rest again). Results are
delivered as they complete (:meth:`Engine.as_completed`); callers that need task order sort by the
task index they get back, so the outcome does not depend on the number of workers.

Interruption (:mod:`forcectl.util.interrupt`): while :meth:`Engine.as_completed` waits, a SIGINT /
SIGTERM of this process is only recorded. The engine then tells the workers to stop this command's
tasks: a running simulation stops at its next sample and returns its partial result (marked
``interrupted`` by the task function), a task that has not started is not run (it is not yielded),
and the iteration ends once every task has answered. Worker processes of the local cluster record
a Ctrl-C of the terminal (SIGINT to the whole process group) the same way instead of dying. The
caller finds the signal in ``interrupt.received`` (and :attr:`Engine.interrupted`).
"""
from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
import time
import uuid
from typing import Any, Callable, Iterator, Sequence

from forcectl.errors import DependencyError, ForcectlError

__all__ = ["Engine", "run_tasks", "Progress", "scheduler_address", "SchedulerLost", "SchedulerError"]


class SchedulerError(ForcectlError):
    """A scheduler address that is not one (``--scheduler garbage``), or a scheduler that cannot be
    reached when the command starts (exit status 2: nothing has run)."""


class SchedulerLost(ForcectlError):
    """The client lost its Dask scheduler (killed, crashed, unreachable) before every task finished.

    The tasks that had not finished are not failures of their own: a study keeps what finished and
    runs the rest when the same command is given again.
    """


def _lost(exc: BaseException, client: Any) -> bool:
    """True when a task's error means the scheduler went away, not that the task failed."""
    import asyncio
    import concurrent.futures

    try:
        from distributed.comm.core import CommClosedError
    except ImportError:  # pragma: no cover
        CommClosedError = OSError  # noqa: N806
    if isinstance(exc, (concurrent.futures.CancelledError, asyncio.CancelledError, CommClosedError)):
        return True
    return getattr(client, "status", "running") not in ("running", "connecting", "newly-created")

# --------------------------------------------------------------- interruption, on the worker side
#: commands (tokens) whose tasks must stop, in this (worker) process: token -> signal number
_stopped: dict[str, int] = {}
#: tasks running in this process, per command token
_running: dict[str, int] = {}
#: reentrant: the SIGINT handler (:func:`_record_sigint`) runs in the worker's main thread, which is also the
#: thread that runs :func:`_stop_tasks` (``Client.run``); a Ctrl-C while it holds the lock must not deadlock
_lock = threading.RLock()
_NOT_RUN = "forcectl-engine: not run (interrupted)"


class _Task:
    """``fn`` as one task of one command (``token``): not started once that command was interrupted."""

    def __init__(self, fn: Callable[[Any], Any], token: str) -> None:
        self.fn, self.token = fn, token

    def __call__(self, task: Any) -> tuple[str, Any]:
        from forcectl.util import interrupt

        with _lock:
            if self.token in _stopped:
                return _NOT_RUN, None
            if interrupt.received is not None and not any(t in _stopped for t in _running):
                interrupt.reset()  # left over from an earlier command on this worker
            _running[self.token] = _running.get(self.token, 0) + 1
        try:
            return "ran", self.fn(task)
        finally:
            with _lock:
                _running[self.token] -= 1
                if not _running[self.token]:
                    del _running[self.token]


def _stop_tasks(token: str, signum: int) -> bool:
    """On a worker (``Client.run``): stop the tasks of command ``token``: the running ones at their
    next sample (``interrupt.received``), the others before they start. True if one was running."""
    from forcectl.util import interrupt

    with _lock:
        _stopped[token] = signum
        running = token in _running
        if running and interrupt.received is None:  # the first signal names the stop (interrupt.received)
            interrupt.received = signum
    return running


def _record_sigint(signum, frame) -> None:  # noqa: ARG001
    from forcectl.util import interrupt

    with _lock:
        if _running and interrupt.received is None:
            interrupt.received = signum


def dask_setup(worker: Any = None) -> None:  # noqa: ARG001
    """Worker preload of the local cluster: a Ctrl-C of the terminal (SIGINT to the process group)
    stops the running simulation at its next sample instead of killing the worker (the parent then
    collects the partial result). SIGTERM keeps Dask's meaning (the nanny stops workers with it)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _record_sigint)


def scheduler_address(scheduler: str | None) -> str | None:
    """The scheduler to use: the argument, else Dask's ``scheduler-address`` configuration, else None."""
    if scheduler:
        return scheduler
    try:
        import dask
    except ImportError:
        return None
    return dask.config.get("scheduler-address", None) or None


def _import_distributed():
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - dask is a dependency
        raise DependencyError("multi-run commands need Dask: pip install 'dask[distributed]'") from exc
    return distributed


class Engine:
    """A context manager over a Dask client (or the in-process path).

    Parameters
    ----------
    scheduler
        Address of an existing scheduler (``tcp://host:8786``) or a scheduler file (``*.json``);
        None: Dask's configured ``scheduler-address``, else a local cluster.
    workers
        Local worker processes (default: the number of cores); 1 without a scheduler: in-process.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        self.address = scheduler_address(scheduler)
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ForcectlError(f"workers must be a whole number >= 1 (1: in this process), got {workers!r}")
        self.workers = workers
        self.client: Any = None
        self.cluster: Any = None
        self.inprocess = self.address is None and workers == 1
        #: the signal that stopped the last :meth:`as_completed` (None: it ran to the end)
        self.interrupted: int | None = None

    def __enter__(self) -> "Engine":
        if self.inprocess:
            return self
        distributed = _import_distributed()
        if self.address is not None:
            self.client = self._connect(distributed, self.address)
        else:
            n = self.workers or os.cpu_count() or 1
            self.cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                                    dashboard_address=":0", silence_logs=logging.ERROR,
                                                    preload=["forcectl.studies.engine"])
            self.client = distributed.Client(self.cluster)
        return self

    @staticmethod
    def _connect(distributed: Any, address: str) -> Any:
        """A client of the scheduler ``address`` (or scheduler file); :class:`SchedulerError` if it is not one."""
        what = ("a Dask scheduler address (tcp://host:8786, or host:port) or an existing scheduler file (*.json; "
                "written by dask scheduler --scheduler-file)")
        if address.endswith(".json") and not os.path.isfile(address):
            raise SchedulerError(f"--scheduler {address!r}: no such scheduler file (expected {what})")
        try:
            if address.endswith(".json"):
                return distributed.Client(scheduler_file=address, timeout="30s")
            return distributed.Client(address, timeout="30s")
        except (ValueError, TypeError, KeyError) as exc:  # distributed's address parser
            raise SchedulerError(f"--scheduler {address!r} is not {what}: {exc}") from None
        except (OSError, TimeoutError) as exc:  # refused, unreachable, timed out
            raise SchedulerError(f"cannot connect to the Dask scheduler {address!r}: {type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else 'no answer'}") from None

    def __exit__(self, *exc: Any) -> None:
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # pragma: no cover - shutting down
                    pass
        self.client = self.cluster = None

    def describe(self) -> str:
        if self.inprocess:
            return "in this process"
        if self.cluster is not None:
            return f"local Dask cluster, {len(self.cluster.workers)} worker processes"
        return f"Dask scheduler {self.address}"

    def as_completed(self, fn: Callable[[Any], Any], tasks: Sequence[Any],
                     keys: Sequence[str] | None = None) -> Iterator[tuple[int, Any, BaseException | None]]:
        """Run ``fn`` on every task; yield ``(index, result, error)`` as each one finishes.

        ``error`` is the exception a task raised (or Dask's ``KilledWorker`` when its workers kept
        dying); ``result`` is then None. ``keys`` name the Dask tasks (unique per task).
        A SIGINT / SIGTERM while this runs (see the module docstring) stops the running tasks at
        their next sample and skips the others; the iteration then ends and :attr:`interrupted`
        holds the signal. Closing the iterator early (Ctrl-C through the Python API) stops and
        cancels what has not finished.
        """
        from forcectl.util import interrupt

        self.interrupted = None
        if self.inprocess:
            with interrupt.deferred():  # a signal stops the running task at its next sample
                for i, t in enumerate(tasks):
                    if interrupt.received is not None:  # the remaining tasks are not run
                        self.interrupted = interrupt.received
                        return
                    try:
                        res, err = fn(t), None
                    except Exception as exc:  # reported, as a cluster would
                        res, err = None, exc
                    yield i, res, err
            self.interrupted = interrupt.received
            return
        distributed = _import_distributed()
        token = uuid.uuid4().hex
        job = _Task(fn, token)
        if keys is None:
            futures = self.client.map(job, list(tasks), pure=False,
                                      key=[f"forcectl-{token}-{i}" for i in range(len(tasks))])
        else:
            futures = [self.client.submit(job, t, key=k, pure=False) for t, k in zip(tasks, keys)]
        index = {f.key: i for i, f in enumerate(futures)}
        ac = distributed.as_completed(futures)
        told = gone = False
        try:
            with interrupt.deferred():  # a signal is recorded here, then passed on to the workers
                while not ac.is_empty():
                    if interrupt.received is not None and not told:
                        told = True
                        self.interrupted = interrupt.received
                        self._stop(token, interrupt.received)
                    if not ac.has_ready():
                        time.sleep(0.05)
                        continue
                    for fut in ac.next_batch(block=False):
                        i = index[fut.key]
                        try:
                            tag, res = fut.result()
                            err = None
                        except Exception as exc:
                            if _lost(exc, self.client):
                                gone = True
                                raise SchedulerLost(f"lost the Dask scheduler {self.address or '(local cluster)'} "
                                                    f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
                            tag, res, err = "ran", None, exc
                        fut.release()
                        if tag != _NOT_RUN:
                            yield i, res, err
            if interrupt.received is not None:  # arrived with the last result
                self.interrupted = interrupt.received
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                if not told and not gone:  # closed early (Ctrl-C through the API): stop the running ones too
                    self._stop(token, int(signal.SIGINT))
                try:
                    self.client.cancel(pending)
                except Exception:  # the scheduler is gone: nothing to cancel there
                    pass

    def _stop(self, token: str, signum: int) -> None:
        """Tell every worker to stop the tasks of ``token`` (see :func:`_stop_tasks`)."""
        try:
            self.client.run(_stop_tasks, token, signum, on_error="ignore")
        except Exception:  # pragma: no cover - a worker gone: its tasks are cancelled anyway
            pass


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], *, scheduler: str | None = None,
              workers: int | None = None, progress: "Progress | None" = None) -> list[Any]:
    """Results of ``fn`` on every task, in task order (a task that raised re-raises here).

    After a SIGINT / SIGTERM (``interrupt.received`` set) the tasks that were not run are None."""
    tasks = list(tasks)
    out: list[Any] = [None] * len(tasks)
    if not tasks:
        return out
    if workers is None and scheduler_address(scheduler) is None:
        workers = max(1, min(os.cpu_count() or 1, len(tasks)))
    with Engine(scheduler, workers) as eng:  # interrupted: the tasks that did not run stay None
        for i, res, err in eng.as_completed(fn, tasks):
            if err is not None:
                raise err
            out[i] = res
            if progress is not None:
                progress.update("ok")
    if progress is not None:
        progress.close()
    return out


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class Progress:
    """Live progress of a multi-run command on stderr: done, ok/diverged/failed, rate, ETA.

    In a notebook or on a terminal a tqdm bar (:func:`forcectl.util.progress.bar`) with the counts;
    otherwise (a log file) a line is printed at every 10 % of the runs (and at the end). ``skipped``
    runs (resumed) count as done but not in the rate.
    """

    def __init__(self, total: int, label: str = "runs", skipped: int = 0, stream: Any = None,
                 enabled: bool = True) -> None:
        from forcectl.util.progress import bar

        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.total, self.label, self.skipped = total, label, skipped
        self.counts = {"ok": 0, "diverged": 0, "failed": 0}
        self.t0 = time.perf_counter()
        self._next_pct = 10
        self._bar = bar(total, label, unit="runs", stream=self.stream, initial=skipped) if enabled else None
        self.tty = self._bar is not None

    @property
    def done(self) -> int:
        return self.skipped + sum(self.counts.values())

    def line(self) -> str:
        new = sum(self.counts.values())
        el = time.perf_counter() - self.t0
        rate = new / el if el > 0 else 0.0
        left = self.total - self.done
        eta = left / rate if rate > 0 else math.inf
        c = self.counts
        skip = f", {self.skipped} kept from before" if self.skipped else ""
        return (f"{self.label}: {self.done}/{self.total} done (ok {c['ok']}, diverged {c['diverged']}, "
                f"failed {c['failed']}{skip}), {rate:.2f} runs/s, elapsed {_fmt_s(el)}, ETA {_fmt_s(eta if left else 0)}")

    def update(self, status: str) -> None:
        self.counts[status if status in self.counts else "failed"] += 1
        if not self.enabled:
            return
        if self._bar is not None:
            c = self.counts
            self._bar.set_postfix_str(f"ok {c['ok']}, diverged {c['diverged']}, failed {c['failed']}", refresh=False)
            self._bar.update(1)
        else:
            pct = 100 * self.done / max(self.total, 1)
            if pct >= self._next_pct or self.done == self.total:
                while self._next_pct <= pct:
                    self._next_pct += 10
                self.stream.write(self.line() + "\n")
                self.stream.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
