"""What the command modules share: loading a scenario with ``--set``/``--plant``, the checked run
folder, one run with its progress bar and closing lines, the metrics table.

Every command that writes files ends with one line of one format, :func:`closing_line`:
``written: WHERE (ITEM, ITEM, ...)``. Messages for the user beyond the command's result go
through the standard :mod:`logging` (logger ``forcectl``; ``-q`` shows warnings only, ``-v``
adds debug messages: :func:`configure_logging`).
"""
from __future__ import annotations

import logging
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from forcectl.errors import DivergenceError, Interrupted, exit_status

__all__ = ["format_metrics_table", "report_after", "closing_line", "configure_logging"]

log = logging.getLogger("forcectl.cli")


class _StderrHandler(logging.Handler):
    """Writes to the current ``sys.stderr`` (so that a replaced stderr, e.g. a test's, gets the lines)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging never raises
            self.handleError(record)


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.levelno == logging.INFO:
            return msg
        return f"{record.levelname.lower()}: {msg}"


def configure_logging(verbose: int = 0, quiet: bool = False) -> None:
    """The ``forcectl`` logger on stderr: INFO by default (messages as they are), WARNING with
    ``quiet``, DEBUG with ``verbose`` (``warning: …``, ``debug: …``)."""
    root = logging.getLogger("forcectl")
    for h in list(root.handlers):
        if isinstance(h, _StderrHandler):
            root.removeHandler(h)
    h = _StderrHandler()
    h.setFormatter(_Formatter())
    root.addHandler(h)
    root.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    root.propagate = False


def closing_line(where: str | Path | Sequence[str | Path], items: Sequence[str] = ()) -> str:
    """The last line of every command that writes files: ``written: WHERE (ITEM, ITEM, ...)``.

    ``where`` is a folder or a file, or several (joined with "and"); ``items`` what they hold."""
    if isinstance(where, (list, tuple)):
        place = " and ".join(str(w) for w in where)
    else:
        place = str(where)
    return f"written: {place}" + (f" ({', '.join(items)})" if items else "")

_TABLE_ROWS = [
    ("rms_q_tilde", "RMS q~ [rad]"),
    ("max_q_tilde", "max |q~| [rad]"),
    ("rms_z", "RMS z [rad]"),
    ("max_z", "max |z| [rad]"),
    ("rms_cartesian_error", "RMS |x - x_d| [m]"),
    ("max_cartesian_error", "max |x - x_d| [m]"),
    ("rms_delta_lambda", "RMS d_lambda [N]"),
    ("max_delta_lambda", "max |d_lambda| [N]"),
    ("max_abs_phi", "max |phi| [m]"),
    ("rms_velocity_error", "RMS qdot - qdot_o [rad/s]"),
    ("peak_torque", "peak |tau| [N m]"),
    ("saturated_time", "saturated time [s]"),
]


def format_metrics_table(columns: dict[str, dict[str, Any]], title: str = "") -> str:
    """A plain-text table: one row per metric, one column per run."""
    names = list(columns)
    w0 = max(len(lbl) for _, lbl in _TABLE_ROWS) + 2
    w = max(14, *(len(n) + 2 for n in names))
    lines = []
    if title:
        lines.append(title)
    first = next(iter(columns.values()), {})
    if "t_from" in first:
        lines.append(f"(after the transient: t >= {first['t_from']:g} s)")
    lines.append("metric".ljust(w0) + "".join(n.rjust(w) for n in names))
    lines.append("-" * (w0 + w * len(names)))
    for key, label in _TABLE_ROWS:
        if not any(key in c for c in columns.values()):
            continue
        cells = []
        for n in names:
            v = columns[n].get(key)
            cells.append(("-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3e}").rjust(w))
        lines.append(label.ljust(w0) + "".join(cells))
    lines.append("status".ljust(w0) + "".join(str(columns[n].get("status", "?")).rjust(w) for n in names))
    return "\n".join(lines)


def _progress(args, total: float):
    from forcectl.sim.loop import Progress

    return Progress(total, enabled=not getattr(args, "quiet", False))


def _run_one(args, scenario, out: Path | None) -> tuple[Any, int]:
    from forcectl.sim.experiment import run

    figures = not getattr(args, "no_figures", False)
    drawer = None
    if figures and out is not None:  # Matplotlib imported in a child while this process simulates
        from forcectl.results.drawer import FigureDrawer

        drawer = FigureDrawer.start()
    try:
        return _run_with(args, scenario, out, figures, drawer)
    finally:
        if drawer is not None:  # not used (no result, an error): the child leaves without drawing
            drawer.close()


def _run_with(args, scenario, out: Path | None, figures: bool, drawer: Any) -> tuple[Any, int]:
    from forcectl.sim.experiment import run

    prog = _progress(args, scenario.timing.t_end - scenario.timing.t_start)
    t0 = time.perf_counter()
    try:
        result = run(scenario=scenario, out=out, progress=prog, figures=figures, drawer=drawer)
        code = 0
    except DivergenceError as exc:
        prog.close()
        print(f"error: {exc}", file=sys.stderr)
        if out is not None:
            print(f"partial results up to t = {exc.time:.4f} s written to {out}", file=sys.stderr)
        return exc.result, 1
    except Interrupted as exc:
        prog.close()
        _report_interrupt(exc, out)
        return exc.result, exit_status(exc)
    prog.close()
    if not args.quiet:
        log.info(f"{scenario.name}: simulated {scenario.timing.t_end - scenario.timing.t_start:g} s "
                 f"in {time.perf_counter() - t0:.2f} s wall")
    return result, code


def _report_interrupt(exc: Interrupted, out: Path | None) -> None:
    res = exc.result
    if res is not None and len(res.t):
        where = f" written to {out}" if out is not None else ""
        print(f"{exc}: stopped at t = {res.t[-1]:.4f} s; everything computed so far{where} "
              f"(status: interrupted)", file=sys.stderr)
    else:
        print(f"{exc} before the simulation started" + (f" (scenario written to {out})" if out else ""),
              file=sys.stderr)


def _out_folder(args, name: str, command: str, *, root: str | Path = "runs") -> Path:
    """The run folder of a command, checked, locked and emptied of an earlier run before anything is
    simulated (:func:`forcectl.util.outdir.prepare`). Default ``runs/<name>`` (``runs/<name>-set-<hash>``
    with ``--set`` overrides); an explicit ``--out`` holding other files needs ``--overwrite``."""
    from forcectl.util import outdir

    explicit = bool(getattr(args, "out", None))
    folder = Path(args.out) if explicit else outdir.default_folder(root, name, getattr(args, "set", []) or [])
    key = outdir.command_key(command, getattr(args, "scenario", ""), *(getattr(args, "set", []) or []),
                             getattr(args, "plant", None), getattr(args, "controllers", None))
    return outdir.prepare(folder, key=key, command=f"forcectl {command}", explicit=explicit,
                          overwrite=getattr(args, "overwrite", False))


def _load(args, spec: str):
    """The scenario ``spec`` with the ``--set`` overrides; with ``--plant TYPE`` on that plant
    (:func:`~forcectl.scenario.replace_plant`), the overrides then applying to the new plant."""
    from forcectl.scenario import as_scenario, load_scenario, replace_plant

    from forcectl.sim.preflight import preflight

    kind = getattr(args, "plant", None)
    if not kind:
        sc = load_scenario(spec, args.set)
    else:
        sc = as_scenario(replace_plant(load_scenario(spec), kind), args.set)
    preflight(sc, quiet=getattr(args, "quiet", False))
    return sc


def _report(args, *folders: Path) -> None:
    """``--report``: the HTML report of each written run folder (:func:`report_after`)."""
    if getattr(args, "report", False):
        for folder in folders:
            report_after(folder, quiet=False)


def _written_names(folder: Path) -> list[str]:
    """The files of a run folder as written (figures only when drawn), data first: for the closing line."""
    first = ("timeseries.csv", "metrics.json", "scenario.yaml")
    names = sorted(p.name for p in Path(folder).iterdir() if p.is_file() and not p.name.startswith("."))
    return [n for n in first if n in names] + [n for n in names if n not in first]


def _written(folder: Path) -> str:
    """:func:`_written_names` as one string."""
    return ", ".join(_written_names(folder))


def report_after(folder: str | Path | None, quiet: bool = False, *, rerun=None) -> Path | None:
    """Hook for ``--report`` on ``run``/``reproduce``/``compare``/``sweep``: the report of ``folder``, or
    ``None`` when the folder was not written. Prints the path on stderr unless ``quiet``."""
    if folder is None or not Path(folder).is_dir():
        return None
    from forcectl.report import report

    path = report(folder, rerun=rerun)
    if not quiet:
        print(closing_line(path, [f"{path.stat().st_size / 1e6:.1f} MB"]), file=sys.stderr)
    return path


def whole_number(lo: int, hi: int | None = None, *, not_int: str = "must be a whole number",
                 out_of_range: str = "must be >= {lo}") -> Callable[[str], int]:
    """An argparse ``type`` for an integer option in ``lo..hi``: ``"{not_int}, got 'TEXT'"`` for a value that
    is not an integer, ``out_of_range`` (formatted with ``lo``, ``hi``) + ``", got V"`` outside the range."""
    import argparse

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{not_int}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{out_of_range.format(lo=lo, hi=hi)}, got {v}")
        return v

    return parse
