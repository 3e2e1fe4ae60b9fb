"""``forcectl reproduce`` (the paper's experiment, optionally with the A465 test bed) and ``forcectl run``."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from forcectl.cli.common import (_load, _out_folder, _report, _run_one, _written, _written_names,  # noqa: F401
                                 closing_line, format_metrics_table)


def _cmd_run(args) -> int:
    sc = _load(args, args.scenario)
    out = _out_folder(args, sc.name, "run")
    result, code = _run_one(args, sc, out)
    if result is not None and result.metrics:
        print(format_metrics_table({sc.name: result.metrics}, title=f"scenario {sc.name}"))
        print(closing_line(out, _written_names(out)))
    _report(args, out)
    return code


def _cmd_reproduce(args) -> int:
    sc = _load(args, "a465-paper")
    if getattr(args, "testbed", False):
        return _reproduce_testbed(args, sc)
    out = _out_folder(args, sc.name, "reproduce")
    result, code = _run_one(args, sc, out)
    if result is not None and result.metrics:
        print(format_metrics_table({sc.name: result.metrics}, title=_reproduce_title(args, sc)))
        print(closing_line(out, _written_names(out)))
    _report(args, out)
    return code


def _reproduce_title(args, sc) -> str:
    """The title of ``reproduce``'s table: the paper's exact model only when nothing was changed."""
    changes = [f"--set {o}" for o in (getattr(args, "set", None) or [])]
    if getattr(args, "plant", None) and sc.name != "a465-paper":  # (the same plant type changes nothing)
        changes.insert(0, f"--plant {args.plant}")
    if not changes:
        return "Gudino-Lau & Arteaga, Section 4, simulated (exact model)"
    return f"Gudino-Lau & Arteaga, Section 4, simulated with {', '.join(changes)} (not the paper's exact setting)"


def _reproduce_testbed(args, paper) -> int:
    """``reproduce --testbed``: the exact-model reference and the A465 test bed, metrics side by side.

    Both runs go to ``<out>/<scenario name>`` (default ``runs/a465-paper`` and ``runs/a465-testbed``)
    with the same files and figures; ``--set`` and ``--plant`` apply to both.
    """
    from forcectl.util import outdir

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
        print(closing_line(folders, _written_names(folders[0])))
    _report(args, root / paper.name, root / testbed.name)
    return code


def register(sub) -> None:
    """Add ``forcectl reproduce`` and ``forcectl run``."""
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
