"""The ``forcectl`` command line.

    forcectl reproduce [--out DIR] [--quiet]          the paper's experiment (a465-paper)
    forcectl run FILE|NAME [--out DIR] [--set k=v]    any scenario
    forcectl scenario list | show NAME                built-in scenarios as YAML

Exit status (:data:`forcectl.errors.EXIT_STATUS_TABLE`): 0 ok, 1 a simulation diverged (its
partial results are still written) or a checked condition failed, 2 bad input (malformed scenario,
unreachable target, bad option, robot file), 3 an output folder or file that cannot be written,
4 `deploy` stopped for safety, 5 an internal error, 130/143 interrupted by SIGINT/SIGTERM (everything computed so far written).
"""
from __future__ import annotations

import argparse
import importlib
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from .errors import EXIT_STATUS_TABLE, DivergenceError, ForcectlError, Interrupted, exit_status

__all__ = ["main", "format_metrics_table"]

#: modules adding sub-commands: each has ``register(subparsers)`` and sets ``func`` on its parsers
_EXTENSIONS: list[str] = ["forcectl.compare", "forcectl.gains_cli", "forcectl.report", "forcectl.sweep_cli",
                         "forcectl.hardware.cli"]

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
    from .loop import Progress

    return Progress(total, enabled=not getattr(args, "quiet", False))


def _run_one(args, scenario, out: Path | None) -> tuple[Any, int]:
    from .experiment import run

    prog = _progress(args, scenario.timing.t_end - scenario.timing.t_start)
    t0 = time.perf_counter()
    try:
        result = run(scenario=scenario, out=out, progress=prog, figures=not getattr(args, "no_figures", False))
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
        print(f"{scenario.name}: simulated {scenario.timing.t_end - scenario.timing.t_start:g} s "
              f"in {time.perf_counter() - t0:.2f} s wall", file=sys.stderr)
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
    simulated (:func:`forcectl.outdir.prepare`). Default ``runs/<name>`` (``runs/<name>-set-<hash>``
    with ``--set`` overrides); an explicit ``--out`` holding other files needs ``--overwrite``."""
    from . import outdir

    explicit = bool(getattr(args, "out", None))
    folder = Path(args.out) if explicit else outdir.default_folder(root, name, getattr(args, "set", []) or [])
    key = outdir.command_key(command, getattr(args, "scenario", ""), *(getattr(args, "set", []) or []),
                             getattr(args, "plant", None), getattr(args, "controllers", None))
    return outdir.prepare(folder, key=key, command=f"forcectl {command}", explicit=explicit,
                          overwrite=getattr(args, "overwrite", False))


def _load(args, spec: str):
    """The scenario ``spec`` with the ``--set`` overrides; with ``--plant TYPE`` on that plant
    (:func:`~forcectl.scenario.replace_plant`), the overrides then applying to the new plant."""
    from .scenario import as_scenario, load_scenario, replace_plant

    from .preflight import preflight

    kind = getattr(args, "plant", None)
    if not kind:
        sc = load_scenario(spec, args.set)
    else:
        sc = as_scenario(replace_plant(load_scenario(spec), kind), args.set)
    preflight(sc, quiet=getattr(args, "quiet", False))
    return sc


def _cmd_run(args) -> int:
    sc = _load(args, args.scenario)
    out = _out_folder(args, sc.name, "run")
    result, code = _run_one(args, sc, out)
    if result is not None and result.metrics:
        print(format_metrics_table({sc.name: result.metrics}, title=f"scenario {sc.name}"))
        print(f"results in {out}")
    _report(args, out)
    return code


def _report(args, *folders: Path) -> None:
    """``--report``: the HTML report of each written run folder (:func:`forcectl.report.report_after`)."""
    if getattr(args, "report", False):
        from .report import report_after

        for folder in folders:
            report_after(folder, quiet=False)


def _cmd_reproduce(args) -> int:
    sc = _load(args, "a465-paper")
    if getattr(args, "testbed", False):
        return _reproduce_testbed(args, sc)
    out = _out_folder(args, sc.name, "reproduce")
    result, code = _run_one(args, sc, out)
    if result is not None and result.metrics:
        print(format_metrics_table({sc.name: result.metrics},
                                   title="Gudino-Lau & Arteaga, Section 4, simulated (exact model)"))
        print(f"results in {out}: {_written(out)}")
    _report(args, out)
    return code


def _written(folder: Path) -> str:
    """The files of a run folder as written (figures only when drawn), data first: for the closing line."""
    first = ("timeseries.csv", "metrics.json", "scenario.yaml")
    names = sorted(p.name for p in Path(folder).iterdir() if p.is_file() and not p.name.startswith("."))
    return ", ".join([n for n in first if n in names] + [n for n in names if n not in first])


def _reproduce_testbed(args, paper) -> int:
    """``reproduce --testbed``: the exact-model reference and the A465 test bed, metrics side by side.

    Both runs go to ``<out>/<scenario name>`` (default ``runs/a465-paper`` and ``runs/a465-testbed``)
    with the same files and figures; ``--set`` and ``--plant`` apply to both.
    """
    from . import outdir

    testbed = _load(args, "a465-testbed")
    if args.out:
        root = _out_folder(args, "reproduce-testbed", "reproduce --testbed")
        folders = [outdir.prepare(root / sc.name, key="testbed-part", command="forcectl reproduce --testbed")
                   for sc in (paper, testbed)]
    else:
        root = Path("runs")
        folders = [_out_folder(args, sc.name, "reproduce --testbed") for sc in (paper, testbed)]
    columns: dict[str, dict[str, Any]] = {}
    code = 0
    for sc, folder in zip((paper, testbed), folders):
        result, c = _run_one(args, sc, folder)
        code = max(code, c)
        if result is not None and result.metrics:
            columns[sc.name] = result.metrics
        if c >= 128:  # interrupted: do not start the next run
            break
    if columns:
        print(format_metrics_table(columns, title="Gudino-Lau & Arteaga, Section 4: exact-model reference vs the "
                                                  "A465 test bed (sensors, model error, friction, compliant wall)"))
        print(f"results in {folders[0]} and {folders[1]}: {_written(folders[0])}")
    _report(args, root / paper.name, root / testbed.name)
    return code


def _cmd_scenario(args) -> int:
    from .scenario import builtin_scenario_text, builtin_scenarios, load_scenario

    if args.action == "list":
        for name in builtin_scenarios():
            sc = load_scenario(name)
            first = sc.description.split(". ")[0].strip()
            print(f"{name:24s} {first[:90]}")
        return 0
    if not args.name:
        print("error: scenario show needs a NAME", file=sys.stderr)
        return 2
    print(builtin_scenario_text(args.name), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forcectl", description="Hybrid force/position control with a velocity observer.",
                                epilog=EXIT_STATUS_TABLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--out", help="output folder (default runs/<scenario name>, or runs/<name>-set-<hash> with "
                                      "--set; replaced as a whole by the next run of the same command)")
        sp.add_argument("--overwrite", action="store_true",
                        help="allow --out to be a folder holding other files or another run (they are removed first)")
        sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set controller.k_d=80 (repeatable)")
        sp.add_argument("--quiet", "-q", action="store_true", help="no progress bar or timing line")
        sp.add_argument("--no-figures", action="store_true", dest="no_figures",
                        help="write the time series, metrics and scenario but no figures")
        sp.add_argument("--plant", choices=["rigid", "compliant", "mujoco"], default=None,
                        help="run on this plant instead of the scenario's, keeping its step h (mujoco needs "
                             "pip install 'forcectl[mujoco]'); the run is named <scenario>-<plant>")
        sp.add_argument("--report", action="store_true",
                        help="also write <out>/report.html, the self-contained HTML report (forcectl report)")

    sp = sub.add_parser("reproduce", help="run the paper's experiment (scenario a465-paper)")
    common(sp)
    sp.add_argument("--testbed", action="store_true",
                    help="also run the A465 test bed (scenario a465-testbed: sensors, model error, friction, "
                         "compliant wall, approach from home) and print both metrics side by side; --out is "
                         "then the folder holding both run folders")
    sp.set_defaults(func=_cmd_reproduce)

    sp = sub.add_parser("run", help="run a scenario file (or a built-in by name)")
    sp.add_argument("scenario", help="YAML file or built-in scenario name")
    common(sp)
    sp.set_defaults(func=_cmd_run)

    for module in _EXTENSIONS:
        importlib.import_module(module).register(sub)

    sp = sub.add_parser("scenario", help="list or show built-in scenarios")
    sp.add_argument("action", choices=["list", "show"])
    sp.add_argument("name", nargs="?")
    sp.set_defaults(func=_cmd_scenario)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (see :data:`forcectl.errors.EXIT_STATUS_TABLE`)."""
    from . import interrupt, outdir
    from .errors import EXIT_OUTPUT

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error, already printed (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    with interrupt.handlers():
        try:
            return int(args.func(args) or 0)
        except Interrupted as exc:
            if exc.result is None:
                print(f"{exc}", file=sys.stderr)
            return exit_status(exc)
        except KeyboardInterrupt:  # a signal handler that could not be installed (not the main thread)
            print("interrupted", file=sys.stderr)
            return 130
        except ForcectlError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return exit_status(exc)
        except BrokenPipeError:  # stdout closed early (e.g. piped into head): nothing more to say
            return EXIT_OUTPUT
        except OSError as exc:  # a file forcectl could not read or write, outside the checked paths
            name = f" {exc.filename}" if getattr(exc, "filename", None) else ""
            print(f"error: I/O failure on{name}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_OUTPUT
        except Exception as exc:  # noqa: BLE001 - never a bare traceback for the user
            return _internal_error(exc, argv)
        finally:
            outdir.release()


def _internal_error(exc: BaseException, argv: Sequence[str] | None) -> int:
    """Say that this is a bug, save the traceback to a file and say where to report it."""
    import os
    import tempfile
    import traceback

    from .errors import EXIT_INTERNAL

    text = "".join(traceback.format_exception(exc))
    cmd = " ".join(["forcectl", *(sys.argv[1:] if argv is None else list(argv))])
    log = None
    try:
        fd, log = tempfile.mkstemp(prefix="forcectl-internal-error-", suffix=".txt")
        with os.fdopen(fd, "w") as fh:
            fh.write(f"command: {cmd}\n\n{text}")
    except OSError:
        log = None
    print(f"internal error (a bug in forcectl, not in your input): {type(exc).__name__}: {exc}", file=sys.stderr)
    print("please report it on the forcectl project's issue tracker with the command line"
          + (f" and the traceback saved in {log}" if log else f" and this traceback:\n{text}"), file=sys.stderr)
    if os.environ.get("FORCECTL_DEBUG"):
        print(text, file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
