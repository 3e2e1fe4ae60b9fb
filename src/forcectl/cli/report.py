"""``forcectl report``: the self-contained HTML report of a run, compare or study folder
(:func:`forcectl.report.report`)."""
from __future__ import annotations

from forcectl.report import report


def register(subparsers) -> None:
    """Add ``forcectl report`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser(
        "report", help="write one self-contained HTML report (3D view, plots, metrics) of a run or compare folder",
        description="Write RUN_DIR/report.html: the robot, surface, path and force vectors animated over the run, "
                    "interactive plots of the paper's figures and the Lyapunov function with a time cursor, events, "
                    "the metrics and the resolved scenario. A compare folder (compare.csv) gets the controllers "
                    "overlaid. Opens from disk; needs no network or server.")
    sp.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (timeseries.csv, metrics.json, scenario.yaml), "
                                                        "a compare folder (compare.csv) or a study folder of "
                                                        "`forcectl sweep` (runs.parquet: the study's figures)")
    sp.add_argument("--out", help="output file (default RUN_DIR/report.html)")
    sp.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from forcectl.studies.sweep import rerun_series

    from forcectl.cli.common import closing_line

    path = report(args.run_dir, args.out, rerun=rerun_series)
    print(closing_line(path, [f"{path.stat().st_size / 1e6:.1f} MB"]))
    return 0
